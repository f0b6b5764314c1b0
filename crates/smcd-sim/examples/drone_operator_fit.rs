//! How much a per-operator model predicts of the pilots' commands that the pooled one does
//! not: generate the drone study's data, train the multi-task network, fine-tune a copy on
//! each known operator's own training landings and compare held-out MSEs
//! ([`per_operator_fit`]). A large reduction means adaptation has something to find.
//!
//! ```text
//! cargo run --release -p smcd-sim --example drone_operator_fit [-- --epochs N] [--fine-tune EPOCHS:LR,...]
//! ```

use std::time::Instant;

use smcd_sim::drone::{
    DroneDataset, DroneStudyConfig, OperatorFitConfig, per_operator_fit, train_models,
};

fn main() -> smcd_core::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let mut config = DroneStudyConfig::default();
    if let Some(e) = args
        .iter()
        .position(|a| a == "--epochs")
        .and_then(|i| args.get(i + 1))
    {
        let e: usize = e.parse().expect("--epochs N");
        config.models.multitask.epochs = e;
        config.models.reptile.epochs = 1;
    }
    let t = Instant::now();
    let data = DroneDataset::generate(&config.dataset, &|_, _| {})?;
    println!(
        "data: {} trajectories, {} steps in {:.1} s",
        data.trajectories().len(),
        data.n_steps(),
        t.elapsed().as_secs_f64()
    );
    let t = Instant::now();
    let (models, report) = train_models(&data, &config.models, &mut |_, _| {})?;
    println!(
        "M: eval MSE train {:.5}, known held-out {:.5} in {:.1} s",
        report.multitask.train_mse,
        report.multitask.heldout_mse,
        t.elapsed().as_secs_f64()
    );
    // `--fine-tune EPOCHS:LR,...`: the fine-tuning settings to try (default: the library's).
    let tries: Vec<OperatorFitConfig> = match args
        .iter()
        .position(|a| a == "--fine-tune")
        .and_then(|i| args.get(i + 1))
    {
        Some(list) => list
            .split(',')
            .map(|e| {
                let (ep, lr) = e.split_once(':').expect("EPOCHS:LR");
                let mut c = OperatorFitConfig::default();
                c.training.epochs = ep.parse().expect("epochs");
                c.training.lr = lr.parse().expect("lr");
                c
            })
            .collect(),
        None => vec![OperatorFitConfig::default()],
    };
    for fit_config in &tries {
        let t = Instant::now();
        let fit = per_operator_fit(&models, &data, fit_config, &|_, _| {})?;
        println!(
            "fine-tuning {} epochs at lr {}: pooled MSE {:.5}, own {:.5}, reduction {:.1} % (on another operator of the strategy {:.1} %) in {:.1} s",
            fit_config.training.epochs,
            fit_config.training.lr,
            fit.pooled_mse,
            fit.own_mse,
            100.0 * fit.reduction,
            100.0 * fit.cross_reduction.unwrap_or(f64::NAN),
            t.elapsed().as_secs_f64()
        );
    }
    // Per command: the variance of the commands and the pooled residual.
    let c = data.commands();
    let n = c.len() / 4;
    for (j, name) in smcd_sim::drone::COMMAND_NAMES.iter().enumerate() {
        let m = (0..n).map(|i| f64::from(c[4 * i + j])).sum::<f64>() / n as f64;
        let v = (0..n)
            .map(|i| (f64::from(c[4 * i + j]) - m).powi(2))
            .sum::<f64>()
            / n as f64;
        println!("command {name:8}: mean {m:+.4}, variance {v:.5}");
    }
    Ok(())
}
