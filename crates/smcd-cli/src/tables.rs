//! The summary tables on stdout, from the results.

use std::fmt::Write;

use smcd_sim::drone::{Label, OperatorGroup};

use crate::results::{ControlOutput, DroneOutput, InterpretOutput, PredictOutput};

/// The look-ahead grid as a table: one row per (method, BS), one column per LS.
pub fn lookahead(out: &PredictOutput) -> String {
    let (bss, lss) = out.axes();
    let tasks = out.config.lookahead.n_tasks;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "look-ahead MSE (m²), mean ± std over {tasks} held-out arms; BS = burn-in steps, LS = look-ahead steps"
    );
    let _ = write!(s, "{:<8} {:>4}", "method", "BS");
    for ls in &lss {
        let _ = write!(s, " {:>17}", format!("LS={ls}"));
    }
    s.push('\n');
    for m in out.methods() {
        for &bs in &bss {
            let _ = write!(s, "{m:<8} {bs:>4}");
            for &ls in &lss {
                match out.cell(&m, bs, ls) {
                    Some(c) => {
                        let _ = write!(s, " {:>17}", format!("{:.4} ± {:.4}", c.mse, c.mse_std));
                    }
                    None => {
                        let _ = write!(s, " {:>17}", "-");
                    }
                }
            }
            s.push('\n');
        }
    }
    s
}

/// The steps the control table shows.
pub fn control_steps(n_steps: usize) -> Vec<usize> {
    let mut v: Vec<usize> = [0, 10, 20, 50]
        .into_iter()
        .filter(|&k| k < n_steps)
        .collect();
    if n_steps > 0 && !v.contains(&(n_steps - 1)) {
        v.push(n_steps - 1);
    }
    v
}

/// The control experiment as a table: one row per method, mean ± std at a few steps.
pub fn control(out: &ControlOutput) -> String {
    let reps = out.config.experiment.repetitions;
    let (dt, speed) = (out.config.dt_s, out.config.target_speed_rad_s);
    let steps = control_steps(out.config.experiment.control.n_steps);
    let mut s = String::new();
    let _ = writeln!(
        s,
        "control: end-effector error (m), mean ± std over {reps} repetitions; time step dt = {dt} s, target speed {speed} rad/s"
    );
    let _ = write!(s, "{:<10}", "method");
    for &k in &steps {
        let _ = write!(s, " {:>15}", format!("k={k} ({:.2} s)", k as f64 * dt));
    }
    s.push('\n');
    for m in out.methods() {
        let _ = write!(s, "{m:<10}");
        for &k in &steps {
            match out.at(&m, k) {
                Some(r) => {
                    let _ = write!(
                        s,
                        " {:>15}",
                        format!("{:.3} ± {:.3}", r.mean_error_m, r.std_error_m)
                    );
                }
                None => {
                    let _ = write!(s, " {:>15}", "-");
                }
            }
        }
        s.push('\n');
    }
    s
}

/// The drone study's data, models, selection and diagnostic in a few lines.
pub fn drone_summary(out: &DroneOutput) -> String {
    let mut s = String::new();
    let d = &out.data;
    let split = |name: &str| d.splits.get(name).copied().unwrap_or([0, 0]);
    let (tr, kh, un) = (split("train"), split("known_heldout"), split("unknown"));
    let _ = writeln!(
        s,
        "data: {} landings, {} steps; landed train {}/{}, known held-out {}/{}, unknown {}/{}",
        d.n_trajectories, d.n_steps, tr[1], tr[0], kh[1], kh[0], un[1], un[0]
    );
    let t = &out.training;
    for (name, r) in [("M", &t.multitask), ("R", &t.reptile)] {
        let _ = writeln!(
            s,
            "model {name}: {} samples, {} operators, {} epochs; eval MSE train {:.5}, known held-out {:.5} (stick units²)",
            t.samples,
            t.tasks,
            r.train.epoch_losses.len(),
            r.train_mse,
            r.heldout_mse
        );
    }
    let a = &out.config.adaptation;
    let _ = writeln!(
        s,
        "chosen on known held-out landings: SMCD {} particles, flip {}, sigma {:?} sticks; GD lr {}",
        a.filter.n_particles, a.filter.flip_prob, a.filter.sigma_obs, a.gd.lr
    );
    let f = &out.operator_fit;
    let _ = writeln!(
        s,
        "per-operator fine-tuning: held-out MSE {:.5} pooled → {:.5} own ({:.1} % lower; {} on another operator of the same strategy)",
        f.pooled_mse,
        f.own_mse,
        100.0 * f.reduction,
        f.cross_reduction
            .map_or("no partner".to_string(), |c| format!(
                "{:+.1} %",
                -100.0 * c
            ))
    );
    s
}

/// The drone look-ahead grid: per group, one row per method (best first), one column per
/// (burn-in, horizon) cell, and the mean.
pub fn drone_lookahead(out: &DroneOutput) -> String {
    let (bs, hs) = out.axes();
    let mut s = String::new();
    for group in OperatorGroup::ALL {
        let n = out
            .lookahead
            .iter()
            .find(|r| r.operators == group)
            .map_or(0, |r| r.n_trajectories);
        let _ = writeln!(
            s,
            "look-ahead command RMSE (sticks), {} operators, mean ± std over {n} landings; columns burn-in/horizon ratio",
            group.name()
        );
        let _ = write!(s, "{:<6}", "method");
        for b in &bs {
            for h in hs.iter() {
                let _ = write!(s, " {:>15}", format!("{b}/{h}"));
            }
        }
        let _ = writeln!(s, " {:>8}", "mean");
        for (m, mean) in out.ranking(group) {
            let _ = write!(s, "{m:<6}");
            for &b in &bs {
                for &h in &hs {
                    match out.cell(&m, group, b, h) {
                        Some(c) => {
                            let _ =
                                write!(s, " {:>15}", format!("{:.4} ± {:.4}", c.rmse, c.rmse_std));
                        }
                        None => {
                            let _ = write!(s, " {:>15}", "-");
                        }
                    }
                }
            }
            let _ = writeln!(s, " {mean:>8.4}");
        }
        if group == OperatorGroup::Known {
            s.push('\n');
        }
    }
    s
}

/// What the masks know: one row per (group, label, burn-in) with the mask vote's
/// accuracy beside chance and the state baselines.
pub fn drone_interpret(out: &DroneOutput) -> String {
    let mut s = String::new();
    let k = out.config.study.interpret.k;
    let _ = writeln!(
        s,
        "what the masks know: vote of the {k} nearest masks among all other landings, beside chance (majority class) and the same vote on the states"
    );
    let _ = writeln!(
        s,
        "{:<8} {:<8} {:>8} {:>8} {:>8} {:>8} {:>8}",
        "group", "label", "burn-in", "mask", "chance", "state", "mean st"
    );
    for group in OperatorGroup::ALL {
        for label in Label::ALL {
            for b in out.interpret_ratios() {
                if let Some(r) = out.interpret_row(label, group, b) {
                    let _ = writeln!(
                        s,
                        "{:<8} {:<8} {:>8} {:>8.3} {:>8.3} {:>8.3} {:>8.3}",
                        group.name(),
                        label.name(),
                        b,
                        r.accuracy,
                        r.chance,
                        r.state_baseline,
                        r.mean_state_baseline
                    );
                }
            }
        }
    }
    s
}

/// The A.5 study: one row per latent width, one column per `k`, chance last.
pub fn link_masks(out: &InterpretOutput) -> String {
    let mut s = String::new();
    let n = out.config.study.n_arms;
    let _ = writeln!(
        s,
        "top-k accuracy: share of {n} held-out arms whose nearest arm in link-length space is among their k nearest in mask space"
    );
    let ks: Vec<usize> = out
        .latents()
        .first()
        .map(|&l| out.series(l).iter().map(|r| r.k).collect())
        .unwrap_or_default();
    let _ = write!(s, "{:<8}", "latent");
    for k in &ks {
        let _ = write!(s, " {:>6}", format!("k={k}"));
    }
    s.push('\n');
    for latent in out.latents() {
        let _ = write!(s, "{latent:<8}");
        for r in out.series(latent) {
            let _ = write!(s, " {:>6.3}", r.accuracy);
        }
        s.push('\n');
    }
    let _ = write!(s, "{:<8}", "chance");
    if let Some(&l) = out.latents().first() {
        for r in out.series(l) {
            let _ = write!(s, " {:>6.3}", r.chance);
        }
    }
    s.push('\n');
    s
}

#[cfg(test)]
mod tests {
    use super::control_steps;

    #[test]
    fn control_steps_cover_start_and_end() {
        assert_eq!(control_steps(101), vec![0, 10, 20, 50, 100]);
        assert_eq!(control_steps(15), vec![0, 10, 14]);
        assert_eq!(control_steps(1), vec![0]);
    }
}
