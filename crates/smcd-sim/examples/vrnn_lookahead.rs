//! A measurement, not a test: train the LV+N baseline (a VRNN, appendix A.3) and the
//! multi-task model (M) on the two-link babbling data of `smcd run`, and print the
//! look-ahead MSE of LV+N (each latent estimate) beside M+N (no adaptation), M+S (SMCD
//! with `smcd run`'s filter: 200 particles, flip 0.01, σ 0.05) and a constant prediction
//! (the data's mean end effector) on the held-out grid of `smcd run`.
//!
//! ```text
//! cargo run --release -p smcd-sim --example vrnn_lookahead -- [--key value ...]
//! ```
//!
//! Keys (defaults in brackets, the data and M as in `smcd run`): `tasks` [200],
//! `episodes` [50], `steps` [10], `m-epochs` [20], `m-lr` [1e-3], `width` [256],
//! `epochs` [200] (the VRNN's), `lr` [1e-3], `batch` [64], `seq-len` [2], `latent` [8],
//! `state` [64], `feature` [32], `hidden` [64], `layers` [2], `heldout` [100],
//! `seed` [0], `save` [none] (a path to save the trained VRNN to), `load` [none] (a
//! VRNN to evaluate instead of training one).

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Instant;

use smcd_core::vrnn::{LatentEstimate, Vrnn, VrnnConfig, VrnnTrainConfig, train_vrnn};
use smcd_core::{
    Activation, Adapter, FilterConfig, MaskSpec, MultiTaskConfig, PredictMode, Result, train,
};
use smcd_sim::two_link::heldout_trajectory;
use smcd_sim::{
    Adaptation, AdaptationConfig, ArmMethod, ArmMethodFactory, BabblingConfig, LearnedMethod,
    LookaheadConfig, Models, Training, babbling_dataset, lookahead_grid, no_progress,
};

/// Always the same prediction.
struct Constant([f32; 2]);

impl Adapter for Constant {
    fn name(&self) -> &str {
        "const"
    }
    fn n_in(&self) -> usize {
        2
    }
    fn n_out(&self) -> usize {
        2
    }
    fn observe(&mut self, _x: &[f32], _z: &[f32]) -> Result<()> {
        Ok(())
    }
    fn predict_into(&mut self, _x: &[f32], out: &mut [f32]) -> Result<()> {
        out.copy_from_slice(&self.0);
        Ok(())
    }
    fn jacobian_into(&mut self, _x: &[f32], out: &mut [f32]) -> Result<()> {
        out.fill(0.0);
        Ok(())
    }
    fn reset(&mut self) -> Result<()> {
        Ok(())
    }
}

/// `(mean, std)` of the look-ahead MSE per (BS, LS) of `grid` (BS outer), over its
/// held-out tasks, by the protocol of [`lookahead_grid`] (the same trajectories, the
/// same error): for the constant, which is no method of the arm-method registry.
fn lookahead_cells(adapter: &mut dyn Adapter, grid: &LookaheadConfig) -> Result<Vec<(f64, f64)>> {
    let (bss, lss) = (&grid.burn_in_steps, &grid.lookahead_steps);
    let max_ls = *lss.iter().max().unwrap_or(&1);
    let len = bss.iter().max().copied().unwrap_or(0) + max_ls;
    let mut per_task = Vec::with_capacity(grid.n_tasks);
    for t in 0..grid.n_tasks {
        let traj = heldout_trajectory(
            grid.seed,
            t,
            &grid.tasks,
            len,
            grid.step_std_rad,
            grid.obs_noise_std_m,
        )?;
        adapter.reset()?;
        let mut seen = 0;
        let mut row = Vec::with_capacity(bss.len() * lss.len());
        let mut pred = [0.0f32; 2];
        for &bs in bss {
            while seen < bs {
                adapter.observe(traj.q(seen), traj.obs(seen))?;
                seen += 1;
            }
            let mut sq = vec![0.0f64; max_ls];
            for (s, e) in sq.iter_mut().enumerate() {
                adapter.predict_into(traj.q(bs + s), &mut pred)?;
                let truth = traj.truth(bs + s);
                *e = (0..2)
                    .map(|i| f64::from(pred[i] - truth[i]).powi(2))
                    .sum::<f64>()
                    / 2.0;
            }
            for &ls in lss {
                row.push(sq[..ls].iter().sum::<f64>() / ls as f64);
            }
        }
        per_task.push(row);
    }
    let n = per_task.len().max(1) as f64;
    Ok((0..bss.len() * lss.len())
        .map(|c| {
            let mean = per_task.iter().map(|r| r[c]).sum::<f64>() / n;
            let var = per_task.iter().map(|r| (r[c] - mean).powi(2)).sum::<f64>() / n;
            (mean, var.sqrt())
        })
        .collect())
}

fn main() -> std::result::Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut kv = HashMap::new();
    for pair in args.chunks(2) {
        let key = pair[0].trim_start_matches("--").to_string();
        let value = pair
            .get(1)
            .ok_or_else(|| format!("--{key} needs a value"))?
            .clone();
        kv.insert(key, value);
    }
    let get = |k: &str, d: &str| kv.get(k).cloned().unwrap_or_else(|| d.to_string());
    let seed: u64 = get("seed", "0").parse()?;
    let babbling = BabblingConfig {
        n_tasks: get("tasks", "200").parse()?,
        episodes_per_task: get("episodes", "50").parse()?,
        steps_per_episode: get("steps", "10").parse()?,
        seed,
        ..Default::default()
    };
    let width: usize = get("width", "256").parse()?;
    let mt = MultiTaskConfig {
        epochs: get("m-epochs", "20").parse()?,
        lr: get("m-lr", "1e-3").parse()?,
        batch_size: 64,
        seed,
    };
    let vrnn_config = VrnnConfig {
        latent_dim: get("latent", "8").parse()?,
        state_dim: get("state", "64").parse()?,
        feature_dim: get("feature", "32").parse()?,
        hidden_width: get("hidden", "64").parse()?,
        hidden_layers: get("layers", "2").parse()?,
        ..Default::default()
    };
    let vt = VrnnTrainConfig {
        epochs: get("epochs", "200").parse()?,
        lr: get("lr", "1e-3").parse()?,
        batch_size: get("batch", "64").parse()?,
        seq_len: get("seq-len", "2").parse()?,
        seed,
    };
    let heldout: usize = get("heldout", "100").parse()?;
    eprintln!("threads: {}", rayon::current_num_threads());

    let data = babbling_dataset(&babbling)?;
    let n = data.len();
    let mean = [0, 1].map(|j| {
        (data
            .y()
            .iter()
            .skip(j)
            .step_by(2)
            .map(|&v| f64::from(v))
            .sum::<f64>()
            / n as f64) as f32
    });
    println!("data: {n} samples, {} tasks", data.n_tasks());

    let t = Instant::now();
    let mut m = train::init_mlp(
        &[2, width, width, 2],
        Activation::Relu,
        0.5,
        MaskSpec::Last,
        seed,
    )?;
    train::train_multitask(&mut m, &data, &mt, &mut |_| {})?;
    println!(
        "M: 2-{width}-{width}-2, {} parameters, {} epochs, train MSE {:.4}, {:.0} s",
        m.n_params(),
        mt.epochs,
        train::evaluate_mse(&m, &data, 0..n)?,
        t.elapsed().as_secs_f64()
    );

    let vrnn = match kv.get("load") {
        Some(path) => {
            let vrnn = Vrnn::load(path)?;
            println!("LV+N: VRNN {:?} loaded from {path}", vrnn.config());
            vrnn
        }
        None => {
            let t = Instant::now();
            let mut vrnn = Vrnn::init(vrnn_config.clone(), seed)?;
            let mut last_epoch = usize::MAX;
            let report = train_vrnn(&mut vrnn, &data, &vt, &mut |p| {
                if p.done == p.per_epoch && p.epoch != last_epoch {
                    last_epoch = p.epoch;
                    if p.epoch % 10 == 9 || p.epoch + 1 == p.epochs {
                        eprintln!(
                            "vrnn epoch {}/{}: -ELBO/step {:.4}",
                            p.epoch + 1,
                            p.epochs,
                            p.loss
                        );
                    }
                }
            })?;
            let last = |v: &[f32]| v.last().copied().unwrap_or(f32::NAN);
            println!(
                "LV+N: VRNN {vrnn_config:?}, {} parameters, {} epochs of length-{} windows: -ELBO/step {:.4}, KL/step {:.4}, recon MSE {:.5}, sigma_y {:?}, {:.0} s ({:.0} steps/s)",
                vrnn.n_params(),
                vt.epochs,
                vt.seq_len,
                last(&report.epoch_losses),
                last(&report.epoch_kl),
                last(&report.epoch_mse),
                vrnn.sigma_y(),
                t.elapsed().as_secs_f64(),
                report.samples_per_s,
            );
            if let Some(path) = kv.get("save") {
                vrnn.save(path)?;
            }
            vrnn
        }
    };

    let filter = FilterConfig {
        n_particles: 200,
        flip_prob: 0.01,
        sigma_obs: 0.05.into(),
        seed,
        ..Default::default()
    };
    let factory = ArmMethodFactory {
        models: Models {
            multitask: Some(Arc::new(m)),
            reptile: None,
            vrnn: Some(Arc::new(vrnn)),
        },
        adaptation: AdaptationConfig {
            filter,
            predict_mode: PredictMode::Mmse,
            ..Default::default()
        },
        ..Default::default()
    };
    let grid = LookaheadConfig {
        n_tasks: heldout,
        burn_in_steps: vec![0, 1, 5, 10, 20],
        lookahead_steps: vec![1, 5, 10, 20],
        seed: seed + 1,
        ..Default::default()
    };
    let learned = [Adaptation::None, Adaptation::Smcd]
        .map(|a| ArmMethod::Learned(LearnedMethod::new(Training::Multitask, a)));
    let look = lookahead_grid(&learned, &factory, &grid, &no_progress)?;
    // One row of cells per (label, BS): (mean, std) per LS.
    let mut rows: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    let (bss, lss) = (&look.config.burn_in_steps, &look.config.lookahead_steps);
    for method in &look.methods {
        for &bs in bss {
            let cells = lss
                .iter()
                .map(|&ls| {
                    let c = look.cell(method, bs, ls).expect("cell");
                    (c.mse, c.mse_std)
                })
                .collect();
            rows.push((format!("{method} {bs:>2}"), cells));
        }
    }
    // LV+N through the registry, once per latent estimate.
    let recent = LatentEstimate::RecentPriorMean {
        observations: vt.seq_len.saturating_sub(1).max(1),
    };
    for (label, estimate) in [
        ("LV+N", LatentEstimate::PosteriorMean),
        ("LV+N prior", LatentEstimate::PriorMean),
        ("LV+N recent", recent),
    ] {
        let mut factory = factory.clone();
        factory.adaptation.latent_estimate = estimate;
        let lv = lookahead_grid(&[ArmMethod::LatentVariable], &factory, &grid, &no_progress)?;
        for &bs in bss {
            let cells = lss
                .iter()
                .map(|&ls| {
                    let c = lv.cell("LV+N", bs, ls).expect("cell");
                    (c.mse, c.mse_std)
                })
                .collect();
            rows.push((format!("{label} {bs:>2}"), cells));
        }
    }
    let mut others: Vec<(&str, Box<dyn Adapter>)> = vec![("const", Box::new(Constant(mean)))];
    for (label, adapter) in &mut others {
        let cells = lookahead_cells(adapter.as_mut(), &look.config)?;
        for (bi, &bs) in bss.iter().enumerate() {
            let row = cells[bi * lss.len()..(bi + 1) * lss.len()].to_vec();
            rows.push((format!("{label} {bs:>2}"), row));
        }
    }
    println!(
        "\nlook-ahead MSE (mean ± std over {heldout} held-out tasks; LV+N: posterior mean at the last observation; LV+N prior: prior mean for the next step; LV+N recent: the same from the last seq_len - 1 observations only)"
    );
    print!("{:>15}", "method BS");
    for ls in lss {
        print!("{:>18}", format!("LS={ls}"));
    }
    println!();
    for (label, cells) in rows {
        print!("{label:>15}");
        for (mse, std) in cells {
            print!("{:>18}", format!("{mse:.4} ± {std:.4}"));
        }
        println!();
    }
    Ok(())
}
