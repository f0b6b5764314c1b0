//! A measurement, not a test: train a multi-task (M) and a Reptile (R) model on two-link
//! motor babbling, run the look-ahead grid and the control experiment, print the numbers
//! and wall times (a quick check: d = 256, 200 tasks, 20 epochs, lr 1e-3,
//! N = 200, flip 0.01, σ = 0.05, 20 burn-in, 20 ahead).
//!
//! ```text
//! cargo run --release -p smcd-sim --example quick_check -- [--key value ...] [--json out.json]
//! ```
//!
//! Keys (defaults in brackets): `width` [256], `tasks` [200], `episodes` [50], `steps` [10],
//! `epochs` [20], `lr` [1e-3], `reptile-epochs` [20], `particles` [200], `flip` [0.01],
//! `sigma` [0.05], `heldout` [100], `reps` [200], `seed` [0], `feedback` [measured],
//! `first-link` [1.0] (the control arm's fixed first link).

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Instant;

use smcd_core::{
    Activation, FilterConfig, GdConfig, MaskSpec, MultiTaskConfig, ReptileConfig, train,
};
use smcd_sim::experiments::{self, ControlExperimentConfig, LookaheadConfig};
use smcd_sim::{
    AdaptationConfig, ArmMethod, ArmMethodFactory, BabblingConfig, Feedback, Models, NoObserver,
    OraclePfConfig, Training, babbling_dataset, no_progress,
};

fn main() -> Result<(), Box<dyn std::error::Error>> {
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
    let width: usize = get("width", "256").parse()?;
    let seed: u64 = get("seed", "0").parse()?;
    let babbling = BabblingConfig {
        n_tasks: get("tasks", "200").parse()?,
        episodes_per_task: get("episodes", "50").parse()?,
        steps_per_episode: get("steps", "10").parse()?,
        seed,
        ..Default::default()
    };
    let mt = MultiTaskConfig {
        epochs: get("epochs", "20").parse()?,
        lr: get("lr", "1e-3").parse()?,
        batch_size: 64,
        seed,
    };
    let rep = ReptileConfig {
        epochs: get("reptile-epochs", "20").parse()?,
        seed,
        ..Default::default()
    };
    let filter = FilterConfig {
        n_particles: get("particles", "200").parse()?,
        flip_prob: get("flip", "0.01").parse()?,
        sigma_obs: get("sigma", "0.05").parse::<f64>()?.into(),
        seed,
        ..Default::default()
    };
    let gd = GdConfig::default();
    let pf = OraclePfConfig::default();
    let heldout: usize = get("heldout", "100").parse()?;
    let reps: usize = get("reps", "200").parse()?;
    let feedback: Feedback = get("feedback", "measured").parse()?;
    eprintln!("threads: {}", rayon::current_num_threads());

    let t = Instant::now();
    let data = babbling_dataset(&babbling)?;
    eprintln!(
        "dataset: {} samples, {} tasks, {:.2} s",
        data.len(),
        data.n_tasks(),
        t.elapsed().as_secs_f64()
    );

    let widths = [2, width, width, 2];
    let t = Instant::now();
    let mut m = train::init_mlp(&widths, Activation::Relu, 0.5, MaskSpec::Last, seed)?;
    let report = train::train_multitask(&mut m, &data, &mt, &mut |_| {})?;
    let m_secs = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let mut r = train::init_mlp(&widths, Activation::Relu, 0.5, MaskSpec::Last, seed)?;
    let r_report = train::train_reptile(&mut r, &data, &rep, &mut |_| {})?;
    let r_secs = t.elapsed().as_secs_f64();
    println!(
        "train M: {} epochs, final loss {:.4}, eval MSE {:.4}, {:.1} s",
        mt.epochs,
        report.epoch_losses.last().copied().unwrap_or(f32::NAN),
        train::evaluate_mse(&m, &data, 0..data.len())?,
        m_secs
    );
    println!(
        "train R: {} epochs, final loss {:.4}, eval MSE {:.4}, {:.1} s",
        rep.epochs,
        r_report.epoch_losses.last().copied().unwrap_or(f32::NAN),
        train::evaluate_mse(&r, &data, 0..data.len())?,
        r_secs
    );
    let factory = ArmMethodFactory {
        models: Models::new(Arc::new(m), Arc::new(r)),
        adaptation: AdaptationConfig {
            filter,
            predict_mode: Default::default(),
            gd,
            ..Default::default()
        },
        oracle_pf: pf,
    };

    let grid = LookaheadConfig {
        n_tasks: heldout,
        burn_in_steps: vec![0, 5, 10, 20],
        lookahead_steps: vec![1, 5, 10, 20],
        seed: seed + 1,
        ..Default::default()
    };
    let methods = ArmMethod::lookahead_methods(&Training::ALL);
    let t = Instant::now();
    let look = experiments::lookahead_grid(&methods, &factory, &grid, &no_progress)?;
    let look_secs = t.elapsed().as_secs_f64();
    println!("\nlook-ahead MSE (mean ± std over {heldout} held-out tasks), {look_secs:.1} s");
    print!("{:>8}", "BS/LS");
    for ls in &grid.lookahead_steps {
        print!("{:>18}", format!("LS={ls}"));
    }
    println!();
    for method in &look.methods {
        for &bs in &look.config.burn_in_steps {
            print!("{:>5} {bs:>2}", method);
            for &ls in &look.config.lookahead_steps {
                let c = look.cell(method, bs, ls).expect("cell");
                print!("{:>18}", format!("{:.4} ± {:.4}", c.mse, c.mse_std));
            }
            println!();
        }
    }

    let mut ctl = ControlExperimentConfig {
        repetitions: reps,
        seed: seed + 2,
        ..Default::default()
    };
    ctl.control.feedback = feedback;
    ctl.control.first_link_m = get("first-link", "1.0").parse()?;
    let methods = ArmMethod::control_methods(&Training::ALL);
    let t = Instant::now();
    let control =
        experiments::control_experiment(&methods, &factory, &ctl, &no_progress, &NoObserver)?;
    let ctl_secs = t.elapsed().as_secs_f64();
    println!(
        "\ncontrol error |x - x_g| (mean ± std over {reps} runs, dt {} s, target {} rad/s, feedback {:?}), {ctl_secs:.1} s",
        ctl.control.dt_s, ctl.control.target_speed_rad_s, ctl.control.feedback
    );
    let ks = [0usize, 5, 10, 20, 50, 100];
    print!("{:>10}", "method");
    for k in ks {
        print!("{:>16}", format!("k={k}"));
    }
    println!("{:>10}", "mean");
    for mr in &control.methods {
        print!("{:>10}", mr.method);
        for k in ks {
            if k < mr.mean_error_m.len() {
                print!(
                    "{:>16}",
                    format!("{:.3} ± {:.3}", mr.mean_error_m[k], mr.std_error_m[k])
                );
            }
        }
        let avg = mr.mean_error_m.iter().sum::<f64>() / mr.mean_error_m.len() as f64;
        println!("{avg:>10.3}");
    }
    if let Some(path) = kv.get("json") {
        let out = serde_json::json!({ "lookahead": look, "control": control });
        std::fs::write(path, serde_json::to_string_pretty(&out)?)?;
    }
    Ok(())
}
