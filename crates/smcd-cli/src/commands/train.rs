//! `smcd train`: a dropout MLP of the two-link arm, trained on motor-babbling data with
//! multi-task Adam or Reptile, or the VRNN of the latent-variable baseline LV+N trained on
//! the ELBO; written as safetensors with a JSON sidecar (see `models`).

use anyhow::Result;
use serde_json::json;
use smcd_sim::methods::Training;
use smcd_sim::two_link::babbling_dataset;

use crate::cli::{TrainArgs, TrainMethod};
use crate::models::{TrainSpec, VrnnSpec, save_model, sidecar_path, train_model, train_vrnn_model};
use crate::progress::{Reporter, with_threads};

/// Run `smcd train`.
pub fn run(args: &TrainArgs) -> Result<()> {
    match args.method {
        TrainMethod::Mlp(training) => run_mlp(args, training),
        TrainMethod::Vrnn => run_vrnn(args),
    }
}

fn run_mlp(args: &TrainArgs, training: Training) -> Result<()> {
    let reporter = Reporter::new(args.common.quiet);
    let spec = TrainSpec::new(args.task, training, &args.train, args.common.seed)?;
    let (model, summary) = with_threads(args.common.threads, || {
        let data = babbling_dataset(&spec.data)?;
        train_model(&spec, &data, &reporter)
    })?;
    save_model(&args.out, &model, &spec, &summary)?;
    if args.json {
        let out = json!({
            "model": args.out,
            "sidecar": sidecar_path(&args.out),
            "spec": spec,
            "summary": summary,
        });
        println!("{out}");
        return Ok(());
    }
    let last = summary.epoch_losses.last().copied().unwrap_or(f32::NAN);
    println!(
        "smcd train  task=two-link method={} widths={:?} dropout={} masked={}",
        spec.method, spec.widths, spec.dropout, spec.masked,
    );
    println!("  samples                 {:>10}", summary.samples);
    println!("  parameters              {:>10}", summary.n_params);
    println!("  mask dimension          {:>10}", summary.mask_dim);
    println!(
        "  epochs                  {:>10}",
        summary.epoch_losses.len()
    );
    println!("  final training loss     {last:>10.5}");
    println!("  held-out MSE (eval)     {:>10.5}", summary.heldout_mse);
    println!(
        "  samples per second      {:>10.0}  (median epoch after the first, as train_peer.py times)",
        summary.steady_samples_per_s
    );
    println!(
        "  samples per second, all {:>10.0}  (every epoch, including the first)",
        summary.samples_per_s
    );
    println!("  wall time               {:>10.1} s", summary.seconds);
    println!("  wrote                   {}", args.out.display());
    Ok(())
}

fn run_vrnn(args: &TrainArgs) -> Result<()> {
    let reporter = Reporter::new(args.common.quiet);
    let spec = VrnnSpec::new(args.task, &args.train, args.common.seed)?;
    let (model, summary) = with_threads(args.common.threads, || {
        let data = babbling_dataset(&spec.data)?;
        train_vrnn_model(&spec, &data, &reporter)
    })?;
    save_model(&args.out, &model, &spec, &summary)?;
    if args.json {
        let out = json!({
            "model": args.out,
            "sidecar": sidecar_path(&args.out),
            "spec": spec,
            "summary": summary,
        });
        println!("{out}");
        return Ok(());
    }
    let last = |v: &[f32]| v.last().copied().unwrap_or(f32::NAN);
    let c = &spec.config;
    println!(
        "smcd train  task=two-link method=vrnn latent={} state={} features={} heads={}×{} seq_len={}",
        c.latent_dim,
        c.state_dim,
        c.feature_dim,
        c.hidden_layers,
        c.hidden_width,
        spec.training.seq_len
    );
    println!("  samples                 {:>10}", summary.samples);
    println!("  parameters              {:>10}", summary.n_params);
    println!(
        "  epochs                  {:>10}",
        summary.epoch_losses.len()
    );
    println!(
        "  final -ELBO per step    {:>10.5}",
        last(&summary.epoch_losses)
    );
    println!(
        "  final KL per step       {:>10.5}",
        last(&summary.epoch_kl)
    );
    println!(
        "  held-out -ELBO per step {:>10.5}",
        summary.heldout.neg_elbo
    );
    println!(
        "  held-out recon. MSE     {:>10.5}  (at the encoder's mean)",
        summary.heldout.recon_mse
    );
    println!("  window steps per second {:>10.0}", summary.samples_per_s);
    println!("  wall time               {:>10.1} s", summary.seconds);
    println!("  wrote                   {}", args.out.display());
    Ok(())
}
