//! Does any dropout mask of a trained dynamics model know the crippled leg? For random
//! masks drawn from the dropout prior, score each on random-action transitions of the
//! robot with leg `LEG` crippled: pick masks on the first half of the episodes, then
//! test them on the second half, beside eval mode. If even the best of many masks,
//! chosen with hundreds of transitions, predicts the held-out half no better than eval
//! mode, no posterior over those masks (SMCD's) can make the model fit the crippled robot
//! better.
//!
//! `cargo run --release -p smcd-sim --features parallel --example ant_mask_oracle -- MODEL [LEG [MASKS]]`
//!
//! Errors are mean squared, in standardised target units, over all 41 outputs and over
//! the crippled leg's two joint angles and two joint velocities.

use rayon::prelude::*;
use smcd_core::rng::Rng;
use smcd_core::{Mask, MaskedMlp};
use smcd_sim::ant::{AntConfig, CollectConfig, Leg, collect, parse_leg_or_none};

/// The crippled leg's joint-angle and joint-velocity outputs: angles at 7 + 2i, 8 + 2i
/// and velocities at 21 + 2i, 22 + 2i for the leg's joint pair i (observation layout of
/// `smcd_sim::ant::observation`).
fn leg_outputs(leg: Leg) -> [usize; 4] {
    let i = leg.index();
    [7 + 2 * i, 8 + 2 * i, 21 + 2 * i, 22 + 2 * i]
}

struct Scored {
    all: f64,
    leg: f64,
}

fn score(model: &MaskedMlp, x: &[f32], z: &[f32], mask: Mask<'_>, leg: &[usize]) -> Scored {
    let n = z.len() / 41;
    let y = model
        .forward(x, n, mask)
        .expect("shapes checked by construction");
    let std = model
        .standardization()
        .expect("ant models are standardised")
        .out_std();
    let (mut all, mut on_leg) = (0.0f64, 0.0f64);
    for r in 0..n {
        for o in 0..41 {
            let d = f64::from((y[r * 41 + o] - z[r * 41 + o]) / std[o]);
            all += d * d;
            if leg.contains(&o) {
                on_leg += d * d;
            }
        }
    }
    Scored {
        all: all / (n * 41) as f64,
        leg: on_leg / (n * leg.len().max(1)) as f64,
    }
}

fn main() -> smcd_core::Result<()> {
    let mut args = std::env::args().skip(1);
    let path = args.next().expect("usage: MODEL [LEG [MASKS]]");
    let cripple = parse_leg_or_none(&args.next().unwrap_or_else(|| "3".into()))?;
    let k: usize = args.next().map_or(400, |s| s.parse().expect("MASKS"));
    let model = MaskedMlp::load(&path)?;
    let data = collect(
        &CollectConfig {
            episodes: 8,
            steps_per_episode: 150,
            seed: 2000,
            env: AntConfig {
                cripple,
                ..AntConfig::default()
            },
            ..CollectConfig::default()
        },
        &|_, _| {},
    )?;
    let x = data.model_inputs();
    let z = data.deltas();
    let half = data.len() / 2;
    let (x_sel, x_test) = x.split_at(half * 49);
    let (z_sel, z_test) = z.split_at(half * 41);
    let leg: Vec<usize> = cripple.map_or(Vec::new(), |l| leg_outputs(l).to_vec());

    let d = model.mask_dim();
    let keep = 1.0 - f64::from(model.dropout());
    let masks: Vec<Vec<f32>> = (0..k)
        .map(|i| {
            let mut rng = Rng::from_seed(0x5eed ^ i as u64);
            (0..d)
                .map(|_| if rng.uniform() < keep { 1.0 } else { 0.0 })
                .collect()
        })
        .collect();
    let scored: Vec<(Scored, Scored)> = masks
        .par_iter()
        .map(|m| {
            (
                score(&model, x_sel, z_sel, Mask::Shared(m), &leg),
                score(&model, x_test, z_test, Mask::Shared(m), &leg),
            )
        })
        .collect();
    let eval_sel = score(&model, x_sel, z_sel, Mask::Eval, &leg);
    let eval_test = score(&model, x_test, z_test, Mask::Eval, &leg);
    let mut order: Vec<usize> = (0..k).collect();
    order.sort_by(|&a, &b| scored[a].0.all.total_cmp(&scored[b].0.all));
    let mean = |f: &dyn Fn(&(Scored, Scored)) -> f64| scored.iter().map(f).sum::<f64>() / k as f64;
    let top_mean = |top: usize| {
        let mut m = vec![0.0f32; d];
        for &i in &order[..top] {
            for (a, &b) in m.iter_mut().zip(&masks[i]) {
                *a += b;
            }
        }
        for a in &mut m {
            *a /= top as f32;
        }
        score(&model, x_test, z_test, Mask::Shared(&m), &leg)
    };
    let name = cripple.map_or("intact".to_string(), |l| format!("leg {l} crippled"));
    println!(
        "{name}: {} transitions ({half} to choose masks, {} to test), {k} masks of {d} bits at p {}",
        data.len(),
        data.len() - half,
        model.dropout()
    );
    println!("                              choose-half MSE   test-half MSE   test MSE on the leg");
    println!(
        "  eval mode                     {:>10.4}        {:>10.4}      {:>10.4}",
        eval_sel.all, eval_test.all, eval_test.leg
    );
    println!(
        "  a random mask (mean)          {:>10.4}        {:>10.4}      {:>10.4}",
        mean(&|s| s.0.all),
        mean(&|s| s.1.all),
        mean(&|s| s.1.leg)
    );
    let best = &scored[order[0]];
    println!(
        "  the best mask on choose-half  {:>10.4}        {:>10.4}      {:>10.4}",
        best.0.all, best.1.all, best.1.leg
    );
    for top in [10, 50, 200] {
        let t = top_mean(top.min(k));
        println!(
            "  mean of the {top:>2} best masks                         {:>10.4}      {:>10.4}",
            t.all, t.leg
        );
    }
    let best_test = scored.iter().map(|s| s.1.all).fold(f64::INFINITY, f64::min);
    println!("  best mask on test-half itself (hindsight)       {best_test:>10.4}");
    Ok(())
}
