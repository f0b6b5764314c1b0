//! Does adaptation fit a crippled robot better, one step ahead? For a trained dynamics
//! model, collect random-action episodes with each leg crippled in turn and score None,
//! SMCD and GD as `smcd ant run` tunes them (each transition predicted before it is
//! observed, standardised units; SMCD's log evidence), beside the intact robot's held-out
//! episodes.
//!
//! `cargo run --release -p smcd-sim --features parallel --example ant_adaptation_on_crippled_data -- MODEL [EPISODES [mmse|binarized|mixture [PARTICLES]]]`
//!
//! The last argument is what SMCD predicts with (default `mmse`, the mask the planners
//! use; `mixture` averages the particles' predictions, which no single-mask rollout can).

use std::sync::Arc;

use smcd_core::MaskedMlp;
use smcd_sim::ant::experiment::default_adaptation;
use smcd_sim::ant::{AntConfig, CollectConfig, Leg, collect, tune_on_holdout};

fn main() -> smcd_core::Result<()> {
    let mut args = std::env::args().skip(1);
    let path = args
        .next()
        .expect("usage: MODEL [EPISODES [mmse|binarized|mixture [PARTICLES]]]");
    let episodes: usize = args.next().map_or(8, |s| s.parse().expect("EPISODES"));
    let model = Arc::new(MaskedMlp::load(&path)?);
    let mut base = default_adaptation();
    if let Some(mode) = args.next() {
        base.predict_mode = mode.parse()?;
    }
    if let Some(n) = args.next() {
        base.filter.n_particles = n.parse().expect("PARTICLES");
    }
    let settings: Vec<Option<Leg>> = std::iter::once(None).chain(Leg::ALL.map(Some)).collect();
    for cripple in settings {
        let data = collect(
            &CollectConfig {
                episodes,
                steps_per_episode: 150,
                seed: 1000,
                env: AntConfig {
                    cripple,
                    ..AntConfig::default()
                },
                ..CollectConfig::default()
            },
            &|_, _| {},
        )?;
        let report = tune_on_holdout(&model, &data, episodes, &base, &|_, _| {})?;
        let name = cripple.map_or("intact".to_string(), |l| format!("crippled {l}"));
        println!("{name}: {} transitions", report.transitions);
        for r in &report.rows {
            println!(
                "  {:<5} sigma {:<5} q {:<6} lr {:<7} mse {:.4}  log-evidence/step {}",
                r.adaptation.name(),
                r.sigma_obs.map_or("-".into(), |v| v.to_string()),
                r.flip_prob.map_or("-".into(), |v| v.to_string()),
                r.lr.map_or("-".into(), |v| v.to_string()),
                r.mse_standardized,
                r.log_evidence_per_step
                    .map_or("-".into(), |v| format!("{v:.2}"))
            );
        }
    }
    Ok(())
}
