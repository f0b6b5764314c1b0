//! `smcd bench`: the workloads of `../shared/bench/smcd_peers.py` (the random one, or one it
//! exported with `--export DIR`) and the planning call of `../shared/bench/plan_peer.py`,
//! timed.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result, anyhow, bail};
use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatRef, Par};
use safetensors::{Dtype, SafeTensors};
use serde_json::json;
use smcd_core::plan::{Method, PeerWorkload, bench_plan};
use smcd_core::rng::Rng;
use smcd_core::{
    Activation, FilterConfig, Layer, MaskSpec, MaskedMlp, Resampling, SmcdFilter, StepPhases,
};

use crate::cli::BenchArgs;

/// The peers' network: in=2 → d → d → out=2, weights N(0, 1/in), biases N(0, 0.1²).
pub fn peer_model(d: usize, masked: &MaskSpec, seed: u64) -> Result<MaskedMlp> {
    let mut rng = Rng::from_seed(seed);
    let shapes = [(d, 2), (d, d), (2, d)];
    let mut layers = Vec::new();
    for (o, i) in shapes {
        let s = 1.0 / (i as f64).sqrt();
        let w = (0..o * i).map(|_| (rng.normal() * s) as f32).collect();
        let b = (0..o).map(|_| (rng.normal() * 0.1) as f32).collect();
        layers.push(Layer::new(w, b, o, i)?);
    }
    Ok(MaskedMlp::new(
        layers,
        Activation::Relu,
        0.5,
        masked.clone(),
    )?)
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Peak resident set size of this process in MiB (Linux), if known.
pub fn peak_rss_mib() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// Untimed steps before the timed ones (the first steps warm caches and wake the pool).
const WARM_UP_STEPS: usize = 3;

/// What the filter runs: a model, its observations in order, and the filter's noise.
struct Workload {
    /// The folder it came from, or `"random"`.
    label: String,
    model: MaskedMlp,
    /// `rows × n_in` inputs, row-major.
    x: Vec<f32>,
    /// `rows × n_out` observations, row-major.
    y: Vec<f32>,
    rows: usize,
    sigma_obs: f64,
    flip_prob: f64,
}

/// The first benchmark's workload: the peers' 2 → d → d → 2 network (or `--weights`),
/// observations drawn N(0, 1) independently of it, σ 0.1, flip probability 0.01.
fn random_workload(args: &BenchArgs) -> Result<Workload> {
    let model = match &args.weights {
        Some(path) => MaskedMlp::load(path)
            .with_context(|| format!("loading --weights {}", path.display()))?,
        None => peer_model(args.hidden, &args.masked, args.seed)?,
    };
    if model.n_in() != 2 || model.n_out() != 2 {
        bail!(
            "--weights must be a 2-input, 2-output network (the peer workload), got {} -> {}",
            model.n_in(),
            model.n_out()
        );
    }
    let rows = args.steps + WARM_UP_STEPS;
    let mut rng = Rng::from_seed(args.seed.wrapping_add(2));
    let mut x = Vec::with_capacity(2 * rows);
    let mut y = Vec::with_capacity(2 * rows);
    for _ in 0..rows {
        let s: [f32; 4] = std::array::from_fn(|_| rng.normal() as f32);
        x.extend_from_slice(&s[..2]);
        y.extend_from_slice(&s[2..]);
    }
    Ok(Workload {
        label: "random".into(),
        model,
        x,
        y,
        rows,
        sigma_obs: 0.1,
        flip_prob: 0.01,
    })
}

/// A 2-D f32 tensor of an observations file, as `(rows, columns, values)`.
fn matrix(st: &SafeTensors<'_>, name: &str, path: &Path) -> Result<(usize, usize, Vec<f32>)> {
    let view = st
        .tensor(name)
        .map_err(|_| anyhow!("{} has no tensor {name:?}", path.display()))?;
    if view.dtype() != Dtype::F32 || view.shape().len() != 2 {
        bail!(
            "{}: {name} must be a 2-D F32 tensor [T, width], got {:?} of shape {:?}",
            path.display(),
            view.dtype(),
            view.shape()
        );
    }
    let values = view
        .data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    Ok((view.shape()[0], view.shape()[1], values))
}

/// A number in an observations file's metadata.
fn metadata_number(meta: Option<&HashMap<String, String>>, key: &str, path: &Path) -> Result<f64> {
    let text = meta
        .and_then(|m| m.get(key))
        .ok_or_else(|| anyhow!("{} has no metadata {key:?}", path.display()))?;
    text.parse().map_err(|_| {
        anyhow!(
            "{}: metadata {key} = {text:?} is not a number",
            path.display()
        )
    })
}

/// The workload `smcd_peers.py --export DIR` wrote, checked against `--steps`.
fn exported_workload(dir: &Path, steps: usize) -> Result<Workload> {
    let model_path = dir.join("model.safetensors");
    let obs_path = dir.join("observations.safetensors");
    for path in [&model_path, &obs_path] {
        if !path.is_file() {
            bail!(
                "{} does not exist (write the workload with smcd_peers.py --export {})",
                path.display(),
                dir.display()
            );
        }
    }
    let model = MaskedMlp::load(&model_path)
        .with_context(|| format!("loading {}", model_path.display()))?;
    let bytes =
        std::fs::read(&obs_path).with_context(|| format!("reading {}", obs_path.display()))?;
    let (_, header) = SafeTensors::read_metadata(&bytes)
        .map_err(|e| anyhow!("{} is not a safetensors file: {e}", obs_path.display()))?;
    let st = SafeTensors::deserialize(&bytes)
        .map_err(|e| anyhow!("{} is not a safetensors file: {e}", obs_path.display()))?;
    let (rows, n_in, x) = matrix(&st, "x", &obs_path)?;
    let (rows_y, n_out, y) = matrix(&st, "y", &obs_path)?;
    if n_in != model.n_in() || n_out != model.n_out() {
        bail!(
            "{}: x is [{rows}, {n_in}] and y [{rows_y}, {n_out}], but the model maps {} inputs to {} outputs",
            obs_path.display(),
            model.n_in(),
            model.n_out()
        );
    }
    if rows != rows_y {
        bail!(
            "{}: x has {rows} rows but y has {rows_y}",
            obs_path.display()
        );
    }
    let meta = header.metadata().as_ref();
    let sigma_obs = metadata_number(meta, "sigma_obs", &obs_path)?;
    let flip_prob = metadata_number(meta, "flip_prob", &obs_path)?;
    if steps + WARM_UP_STEPS > rows {
        bail!(
            "--steps {steps} needs {} observations ({WARM_UP_STEPS} warm-up steps first), but {} has {rows}: at most --steps {}",
            steps + WARM_UP_STEPS,
            obs_path.display(),
            rows.saturating_sub(WARM_UP_STEPS)
        );
    }
    Ok(Workload {
        label: dir.display().to_string(),
        model,
        x,
        y,
        rows,
        sigma_obs,
        flip_prob,
    })
}

/// `all`, `last`, or the masked hidden activations' indices.
fn masked_name(model: &MaskedMlp) -> String {
    let masked = model.layout().layers();
    let hidden = model.layers().len() - 1;
    if masked.len() == hidden && masked.iter().enumerate().all(|(i, &l)| i == l) {
        "all".into()
    } else if masked == [hidden - 1] {
        "last".into()
    } else {
        let names: Vec<String> = masked.iter().map(|l| l.to_string()).collect();
        names.join(",")
    }
}

struct Timings {
    /// Peak resident memory after the filter steps, before the GEMM-only buffers exist.
    filter_peak_rss_mib: Option<f64>,
    /// The steps back to back, as the peers time theirs.
    step_ms: f64,
    /// The same steps, each after the previous step's Jacobian (whose weight reads leave
    /// little of the step's data in the caches).
    step_after_jacobian_ms: f64,
    jacobian_ms: f64,
    step_plus_jacobian_ms: f64,
    gemm_ms: f64,
    /// Each phase's median over the back-to-back steps (`SmcdFilter::last_step_phases`),
    /// in the order of `StepPhases::NAMES`.
    phases_ms: [f64; 6],
    ess_median: f64,
    distinct_ancestors_median: f64,
    /// Bases a step evaluated in full: the related families' roots, every family, or
    /// every particle (see `SmcdFilter::evaluated_family_bases`).
    evaluated_bases_median: f64,
}

fn measure(args: &BenchArgs, workload: Workload, threads: usize) -> Result<Timings> {
    let n = args.particles;
    let (n_in, n_out) = (workload.model.n_in(), workload.model.n_out());
    let config = FilterConfig {
        n_particles: n,
        flip_prob: workload.flip_prob,
        sigma_obs: workload.sigma_obs.into(),
        resampling: Resampling::Systematic,
        ess_threshold: 1.0,
        seed: args.seed.wrapping_add(1),
        precision: args.precision.parse()?,
        ..Default::default()
    };
    let model = Arc::new(workload.model);
    let total = args.steps + WARM_UP_STEPS;
    let (mut step_t, mut jac_t, mut both_t) = (Vec::new(), Vec::new(), Vec::new());
    let mut after_jac_t = Vec::new();
    let (mut ess, mut ancestors, mut evaluated) = (Vec::new(), Vec::new(), Vec::new());
    let mut jac = vec![0.0f32; n_out * n_in];
    let obs = |i: usize| {
        (
            &workload.x[i * n_in..(i + 1) * n_in],
            &workload.y[i * n_out..(i + 1) * n_out],
        )
    };
    // The steps back to back, as the peers time theirs (with their phases, which cost
    // seven clock reads a step).
    let mut phases: [Vec<f64>; 6] = Default::default();
    let mut filter = SmcdFilter::new(Arc::clone(&model), config.clone())?;
    filter.set_phase_timing(true);
    for i in 0..total.min(workload.rows) {
        let (x, z) = obs(i);
        let t0 = Instant::now();
        let report = filter.step(x, z)?;
        if i >= WARM_UP_STEPS {
            step_t.push(t0.elapsed().as_secs_f64() * 1e3);
            if let Some(p) = filter.last_step_phases() {
                for (v, d) in phases.iter_mut().zip(p.durations()) {
                    v.push(d.as_secs_f64() * 1e3);
                }
            }
            ess.push(report.ess);
            ancestors.push(filter.n_families() as f64);
            evaluated.push(filter.evaluated_family_bases().unwrap_or(n) as f64);
        }
    }
    let filter_peak_rss_mib = peak_rss_mib();
    // Again from the start (the same steps: the filter is deterministic), each followed
    // by the Jacobian under the MMSE mask, as a control loop asks for them.
    drop(filter);
    let mut filter = SmcdFilter::new(Arc::clone(&model), config)?;
    for i in 0..total.min(workload.rows) {
        let (x, z) = obs(i);
        let t0 = Instant::now();
        filter.step(x, z)?;
        let t1 = Instant::now();
        filter.jacobian_into(x, &mut jac)?;
        let t2 = Instant::now();
        if i >= WARM_UP_STEPS {
            after_jac_t.push((t1 - t0).as_secs_f64() * 1e3);
            jac_t.push((t2 - t1).as_secs_f64() * 1e3);
            both_t.push((t2 - t0).as_secs_f64() * 1e3);
        }
    }
    // The dense products a masked implementation multiplies per particle, at the model's
    // shapes: every layer after the first masked activation (the layers before it see
    // one shared input).
    let par = if threads > 1 {
        Par::rayon(threads)
    } else {
        Par::Seq
    };
    let first_masked = model.layout().layers()[0];
    let layers = &model.layers()[first_masked + 1..];
    let mut acts: Vec<Mat<f32>> = vec![Mat::<f32>::from_fn(layers[0].n_in(), n, |i, j| {
        ((i * 31 + j * 17) % 7) as f32 * 0.1
    })];
    acts.extend(layers.iter().map(|l| Mat::<f32>::zeros(l.n_out(), n)));
    let mut gemm_t = Vec::with_capacity(args.steps);
    for i in 0..total {
        let t0 = Instant::now();
        for (l, layer) in layers.iter().enumerate() {
            let (src, dst) = acts.split_at_mut(l + 1);
            let w = MatRef::from_row_major_slice(layer.weight(), layer.n_out(), layer.n_in());
            matmul(
                dst[0].as_mut(),
                Accum::Replace,
                w,
                src[l].as_ref(),
                1.0,
                par,
            );
        }
        if i >= WARM_UP_STEPS {
            gemm_t.push(t0.elapsed().as_secs_f64() * 1e3);
        }
    }
    std::hint::black_box(&acts);
    Ok(Timings {
        filter_peak_rss_mib,
        step_ms: median(&mut step_t),
        phases_ms: phases.map(|mut v| median(&mut v)),
        step_after_jacobian_ms: median(&mut after_jac_t),
        jacobian_ms: median(&mut jac_t),
        step_plus_jacobian_ms: median(&mut both_t),
        gemm_ms: median(&mut gemm_t),
        ess_median: median(&mut ess),
        distinct_ancestors_median: median(&mut ancestors),
        evaluated_bases_median: median(&mut evaluated),
    })
}

fn run_peer(args: &BenchArgs, imp: &str, threads: usize) -> Result<f64> {
    if !matches!(args.masked, MaskSpec::All | MaskSpec::Last) {
        bail!("the peers run --masked all or last, not {}", args.masked);
    }
    let masked = args.masked.to_string();
    let out = std::process::Command::new(&args.python)
        .arg(&args.peer_script)
        .args(["--impl", imp])
        .args(["--particles", &args.particles.to_string()])
        .args(["--hidden", &args.hidden.to_string()])
        .args(["--masked", &masked])
        .args(["--steps", &args.steps.to_string()])
        .args(["--threads", &threads.to_string()])
        .output()
        .with_context(|| format!("running peer {imp} with {}", args.python))?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() {
        bail!(
            "peer {imp} failed: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    let ms = stdout
        .split_whitespace()
        .find_map(|w| w.strip_prefix("median_ms="))
        .with_context(|| format!("peer {imp} printed no median_ms=: {stdout:?}"))?;
    Ok(ms.parse()?)
}

/// `--plan`: one planning call on `plan_peer.py`'s workload, timed.
fn run_plan(args: &BenchArgs, planner: &str, threads: usize) -> Result<()> {
    let method: Method = planner.parse()?;
    if args.calls == 0 {
        bail!("--calls must be at least 1");
    }
    if !args.peers.is_empty() {
        bail!(
            "--peers times filter steps; for --plan run ../shared/bench/plan_peer.py beside it (bench/compare.sh does)"
        );
    }
    let workload = PeerWorkload {
        calls: args.calls,
        seed: args.seed,
        precision: args.precision.parse()?,
        ..Default::default()
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?;
    let report = pool.install(|| bench_plan(method, &workload))?;
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
        return Ok(());
    }
    println!(
        "smcd bench --plan {}  precision={} population={} iterations={} horizon={} state={} action={} {} x {} threads={threads} calls={}",
        report.method,
        workload.precision,
        report.population,
        report.iterations,
        workload.horizon,
        workload.state_dim,
        workload.action_dim,
        workload.layers,
        workload.hidden,
        workload.calls
    );
    println!(
        "  median planning call      {:>10.1} ms",
        report.median_plan_ms
    );
    println!(
        "  dense products alone      {:>10.1} ms  ({:.2} GFLOP per call, call / products = {:.2})",
        report.gemm_only_ms,
        report.gflop_per_call,
        report.median_plan_ms / report.gemm_only_ms
    );
    Ok(())
}

/// Run the benchmark and print a table or JSON.
pub fn run(args: &BenchArgs) -> Result<()> {
    let threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    if threads == 0 {
        bail!("--threads must be at least 1");
    }
    if let Some(planner) = &args.plan {
        return run_plan(args, planner, threads);
    }
    if args.particles == 0 || args.hidden == 0 || args.steps == 0 {
        bail!("--particles, --hidden and --steps must be at least 1");
    }
    let workload = match &args.workload {
        Some(dir) => {
            if !args.peers.is_empty() {
                bail!(
                    "--peers runs the random workload; with --workload run smcd_peers.py beside smcd bench (bench/compare.sh does)"
                );
            }
            exported_workload(dir, args.steps)?
        }
        None => random_workload(args)?,
    };
    let label = workload.label.clone();
    let masked = masked_name(&workload.model);
    let hidden = workload.model.layers()[0].n_out();
    let shape: Vec<usize> = std::iter::once(workload.model.n_in())
        .chain(workload.model.layers().iter().map(|l| l.n_out()))
        .collect();
    // Up to two threads, the steps are driven from this thread with one worker of the
    // global pool helping, as a Python caller or a control loop's own thread is served
    // (`SmcdFilter::step`); with more, from inside a pool of that many, every worker
    // joining each step.
    let from_caller = threads <= 2
        && rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build_global()
            .is_ok();
    let t = if from_caller {
        measure(args, workload, threads)?
    } else {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()?;
        pool.install(|| measure(args, workload, threads))?
    };
    let mut peers = serde_json::Map::new();
    for imp in &args.peers {
        let ms = run_peer(args, imp, threads)?;
        peers.insert(
            imp.clone(),
            json!({"median_ms": ms, "speedup": ms / t.step_ms}),
        );
    }
    let rss = peak_rss_mib();
    let out = json!({
        "workload": label,
        "particles": args.particles,
        "hidden": hidden,
        "widths": shape,
        "masked": masked,
        "precision": args.precision,
        "threads": threads,
        "steps": args.steps,
        "median_step_ms": t.step_ms,
        "median_step_after_jacobian_ms": t.step_after_jacobian_ms,
        "median_phase_ms": StepPhases::NAMES.iter().zip(t.phases_ms).map(|(k, v)| (k.to_string(), json!(v))).collect::<serde_json::Map<_, _>>(),
        "particle_steps_per_s": args.particles as f64 / (t.step_ms * 1e-3),
        "ess_median": t.ess_median,
        "distinct_ancestors_median": t.distinct_ancestors_median,
        "evaluated_bases_median": t.evaluated_bases_median,
        "median_jacobian_ms": t.jacobian_ms,
        "median_step_plus_jacobian_ms": t.step_plus_jacobian_ms,
        "gemm_only_ms": t.gemm_ms,
        "step_over_gemm": t.step_ms / t.gemm_ms,
        "peak_rss_mib": rss,
        "filter_peak_rss_mib": t.filter_peak_rss_mib,
        "peers": peers,
    });
    if args.json {
        println!("{out}");
        return Ok(());
    }
    let widths: Vec<String> = shape.iter().map(|w| w.to_string()).collect();
    println!(
        "smcd bench  workload={label} N={} widths={} masked={masked} precision={} threads={threads} steps={}",
        args.particles,
        widths.join("-"),
        args.precision,
        args.steps
    );
    println!("  median step               {:>10.3} ms", t.step_ms);
    println!(
        "  particle-steps per second {:>10.3e}",
        args.particles as f64 / (t.step_ms * 1e-3)
    );
    println!(
        "  median ESS before resampling {:>7.1}   distinct ancestors after {:>6.0}",
        t.ess_median, t.distinct_ancestors_median
    );
    println!(
        "  median bases evaluated in full {:>5.0}   (the rest corrected from a relative's)",
        t.evaluated_bases_median
    );
    let phases: Vec<String> = StepPhases::NAMES
        .iter()
        .zip(t.phases_ms)
        .map(|(k, v)| format!("{k} {v:.3}"))
        .collect();
    println!("  median phases (ms)        {}", phases.join(", "));
    println!(
        "  median step after a Jacobian {:>7.3} ms  (each after the last one's Jacobian)",
        t.step_after_jacobian_ms
    );
    println!("  median Jacobian (MMSE)    {:>10.4} ms", t.jacobian_ms);
    println!(
        "  median step + Jacobian    {:>10.4} ms",
        t.step_plus_jacobian_ms
    );
    println!(
        "  masked GEMMs alone        {:>10.3} ms  (step / GEMM = {:.2})",
        t.gemm_ms,
        t.step_ms / t.gemm_ms
    );
    if let (Some(r), Some(f)) = (rss, t.filter_peak_rss_mib) {
        println!(
            "  peak resident memory      {r:>10.1} MiB  ({f:.1} MiB before the GEMM-only buffers)"
        );
    }
    for (imp, v) in &peers {
        println!(
            "  peer {imp:<6} median step   {:>10.3} ms  (smcd is {:.1}x faster)",
            v["median_ms"].as_f64().unwrap_or(f64::NAN),
            v["speedup"].as_f64().unwrap_or(f64::NAN)
        );
    }
    Ok(())
}
