//! The drone study end to end (appendix B.3, B.4): generate the operators' landings, train
//! the multi-task (M) and Reptile (R) behaviour-cloning networks, choose the filter and GD
//! settings on the known operators' held-out trajectories, then the look-ahead RMSE grid of
//! M+S, M+N, M+G, R+S, R+N, R+G and the label accuracies of the nearest-mask vote.
//!
//! ```text
//! cargo run --release -p smcd-sim --example drone_protocols [-- --paper] [--config c.json] [--json out.json]
//! ```
//!
//! The default takes 3–4 minutes on 2 busy cores. `--paper` runs the appendix's sizes
//! (hours), `--config` a [`DroneStudyConfig`] from a
//! JSON file (the `config` of a `--json` output is one); `--json` writes every result.

use std::time::Instant;

use smcd_sim::drone::{
    DroneDataset, DroneMethodFactory, DroneStudyConfig, Label, OperatorGroup, Split,
    drone_interpret, drone_lookahead, select_adaptation, train_models,
};
use smcd_sim::methods::{LearnedMethod, Training};

fn main() -> smcd_core::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let paper = args.iter().any(|a| a == "--paper");
    let json = args
        .iter()
        .position(|a| a == "--json")
        .and_then(|i| args.get(i + 1));
    let file = args
        .iter()
        .position(|a| a == "--config")
        .and_then(|i| args.get(i + 1));
    let config = match file {
        Some(path) => {
            let text = std::fs::read_to_string(path).map_err(|source| smcd_core::Error::Io {
                path: path.into(),
                source,
            })?;
            serde_json::from_str(&text).map_err(|e| smcd_core::Error::InvalidArgument {
                name: "--config",
                reason: format!("{path}: {e}"),
            })?
        }
        None if paper => DroneStudyConfig::paper(),
        None => DroneStudyConfig::default(),
    };
    config.validate()?;
    let threads = rayon::current_num_threads();
    let profile = match (file, paper) {
        (Some(path), _) => path.as_str(),
        (None, true) => "paper",
        (None, false) => "default",
    };
    println!("drone study ({profile} profile), {threads} threads");
    let start = Instant::now();
    let mut times = Vec::new();

    let t = Instant::now();
    let data = DroneDataset::generate(&config.dataset, &|_, _| {})?;
    times.push(("data", t.elapsed().as_secs_f64()));
    let success = |s: Split| {
        let idx = data.indices(s);
        let ok = idx
            .iter()
            .filter(|&&i| data.trajectories()[i].success)
            .count();
        format!("{}/{}", ok, idx.len())
    };
    println!(
        "data: {} trajectories, {} steps; successes train {}, known held-out {}, unknown {}",
        data.trajectories().len(),
        data.n_steps(),
        success(Split::Train),
        success(Split::KnownHeldout),
        success(Split::Unknown)
    );

    let t = Instant::now();
    let (models, report) = train_models(&data, &config.models, &mut |_, _| {})?;
    times.push(("train M and R", t.elapsed().as_secs_f64()));
    for (name, r) in [("M", &report.multitask), ("R", &report.reptile)] {
        println!(
            "train {name}: {} samples, {} tasks, {} epochs in {:.1} s; last loss {:.4}, eval MSE train {:.4}, known held-out {:.4}",
            report.samples,
            report.tasks,
            r.train.epoch_losses.len(),
            r.seconds,
            r.train.epoch_losses.last().copied().unwrap_or(f32::NAN),
            r.train_mse,
            r.heldout_mse
        );
    }

    let t = Instant::now();
    let selection = select_adaptation(
        &models,
        &data,
        &config.selection,
        &config.lookahead,
        &|_, _| {},
    )?;
    times.push(("selection", t.elapsed().as_secs_f64()));
    println!(
        "selection on {} known held-out trajectories (mean RMSE over the grid):",
        selection.n_trajectories
    );
    for f in &selection.filters {
        println!(
            "  M+S  N {:4}  flip {:<6}  sigma {:<5}  {:.4}",
            f.n_particles, f.flip_prob, f.sigma_obs, f.rmse
        );
    }
    for g in &selection.gd {
        println!("  M+G  lr {:<8}  {:.4}", g.lr, g.rmse);
    }
    let chosen = &selection.chosen;
    println!(
        "  chosen: N {}, flip {}, sigma {:?}; GD lr {}",
        chosen.filter.n_particles, chosen.filter.flip_prob, chosen.filter.sigma_obs, chosen.gd.lr
    );

    let t = Instant::now();
    let methods = LearnedMethod::lookahead_methods(&Training::ALL);
    let factory = DroneMethodFactory::new(&models, chosen.clone());
    let look = drone_lookahead(&methods, &factory, &data, &config.lookahead, &|_, _| {})?;
    times.push(("look-ahead", t.elapsed().as_secs_f64()));
    let (bs, hs) = (&look.config.burn_in_ratios, &look.config.horizon_ratios);
    for group in OperatorGroup::ALL {
        let n = look
            .cells
            .iter()
            .find(|c| c.operators == group)
            .map_or(0, |c| c.n_trajectories);
        println!(
            "\nlook-ahead RMSE (sticks), {} operators, {n} trajectories: mean ± std over trajectories",
            group.name()
        );
        print!("{:6}", "BI/H");
        for b in bs {
            for h in hs {
                print!(" {:>14}", format!("{b}/{h}"));
            }
        }
        println!(" {:>8}", "mean");
        for m in &look.methods {
            print!("{m:6}");
            for &b in bs {
                for &h in hs {
                    let c = look.cell(m, group, b, h).expect("every cell");
                    print!(" {:>14}", format!("{:.4}±{:.4}", c.rmse, c.rmse_std));
                }
            }
            println!(" {:>8.4}", look.mean_rmse(m, group).unwrap_or(f64::NAN));
        }
        let mut ranked: Vec<(&String, f64)> = look
            .methods
            .iter()
            .map(|m| (m, look.mean_rmse(m, group).unwrap_or(f64::NAN)))
            .collect();
        ranked.sort_by(|a, b| a.1.total_cmp(&b.1));
        println!(
            "ranking: {}",
            ranked
                .iter()
                .map(|(m, _)| m.as_str())
                .collect::<Vec<_>>()
                .join(" < ")
        );
    }

    let t = Instant::now();
    let interp = drone_interpret(
        &models,
        &chosen.filter,
        &data,
        &config.interpret,
        &|_, _| {},
    )?;
    times.push(("interpret", t.elapsed().as_secs_f64()));
    println!(
        "\nwhat the masks know: vote of the {} nearest masks (dimension {}) among all other trajectories",
        interp.config.k, interp.mask_dim
    );
    println!(
        "{:8} {:8} {:>5} {:>6} {:>6} {:>6} {:>6} {:>6}  per class (n: mask accuracy / confidence / state accuracy)",
        "label", "group", "BI", "mask", "chance", "state", "mean", "conf"
    );
    for group in OperatorGroup::ALL {
        for label in Label::ALL {
            for &b in &interp.config.burn_in_ratios {
                let r = interp.row(label, group, b).expect("every row");
                let per: Vec<String> = r
                    .per_class
                    .iter()
                    .map(|c| {
                        format!(
                            "{} {}: {:.2}/{:.2}/{:.2}",
                            c.class, c.n_trajectories, c.accuracy, c.confidence, c.state_baseline
                        )
                    })
                    .collect();
                println!(
                    "{:8} {:8} {:>5} {:>6.3} {:>6.3} {:>6.3} {:>6.3} {:>6.3}  {}",
                    label.name(),
                    group.name(),
                    b,
                    r.accuracy,
                    r.chance,
                    r.state_baseline,
                    r.mean_state_baseline,
                    r.confidence,
                    per.join(", ")
                );
            }
        }
    }

    println!();
    for (stage, s) in &times {
        println!("time {stage:14} {s:7.1} s");
    }
    println!(
        "time {:14} {:7.1} s",
        "total",
        start.elapsed().as_secs_f64()
    );
    if let Some(path) = json {
        let out = serde_json::json!({
            "config": config,
            "training": report,
            "selection": selection,
            "lookahead": look,
            "interpret": interp,
            "times_s": times.iter().map(|(s, t)| (s.to_string(), *t)).collect::<std::collections::BTreeMap<_, _>>(),
        });
        std::fs::write(
            path,
            serde_json::to_string_pretty(&out).expect("serialisable"),
        )
        .map_err(|source| smcd_core::Error::Io {
            path: path.into(),
            source,
        })?;
        println!("wrote {path}");
    }
    Ok(())
}
