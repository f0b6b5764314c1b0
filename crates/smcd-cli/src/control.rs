//! `smcd control`: online adaptation during control (appendix A.4) for Oracle, Oracle+PF and
//! M/R × None/GD/SMCD; mean ± 1σ end-effector error per time step over the repetitions.
//!
//! With `--log`, repetition 0 of every method is run once more with adapters that record
//! their internal state (SMCD: ESS, log evidence, MMSE mask; Oracle+PF: the link-length
//! estimate) and written to MCAP together with the arm, the target and a 3D scene.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use anyhow::{Result, bail};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use smcd_core::rng::splitmix64;
use smcd_core::{Adapter, FilterConfig, GdConfig, PredictMode, SmcdAdapter, SmcdFilter};
use smcd_sim::control::{ControlConfig, ControlTrace, Feedback};
use smcd_sim::experiments::{self, ControlExperimentConfig, ControlResult, Method};
use smcd_sim::oracle::{ArmAdapter, OraclePf, OraclePfConfig};
use smcd_sim::two_link::LinkLengths;

use crate::cli::{ControlArgs, FeedbackArg};
use crate::mcap_log::McapLog;
use crate::methods::{self, Models};
use crate::progress::{Reporter, with_threads};

/// One (method, step) row of the JSON output.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControlRow {
    /// Method label (`Oracle`, `Oracle+PF`, `M+None`, …).
    pub method: String,
    /// Control step k.
    pub step: usize,
    /// Time k · dt.
    pub time_s: f64,
    /// Mean end-effector error over repetitions.
    pub mean_error_m: f64,
    /// Its standard deviation over repetitions.
    pub std_error_m: f64,
}

/// The JSON output: `{"results": [...], "config": {...}}`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ControlOutput {
    /// Rows, methods in order, then steps.
    pub results: Vec<ControlRow>,
    /// Everything that produced them.
    pub config: Value,
}

impl ControlOutput {
    /// Method labels in their order.
    pub fn methods(&self) -> Vec<String> {
        crate::methods::labels_in_order(self.results.iter().map(|r| r.method.as_str()))
    }

    /// The rows of one method, in step order.
    pub fn series(&self, method: &str) -> Vec<&ControlRow> {
        self.results.iter().filter(|r| r.method == method).collect()
    }

    /// The row of `(method, step)`.
    pub fn at(&self, method: &str, step: usize) -> Option<&ControlRow> {
        self.results
            .iter()
            .find(|r| r.method == method && r.step == step)
    }
}

/// Everything one control experiment needs.
#[derive(Debug, Clone)]
pub struct ControlSetup {
    /// Task, repetitions, seed.
    pub experiment: ControlExperimentConfig,
    /// SMCD filter settings.
    pub filter: FilterConfig,
    /// SMCD prediction mode.
    pub mode: PredictMode,
    /// Online gradient descent settings.
    pub gd: GdConfig,
    /// Oracle+PF settings.
    pub pf: OraclePfConfig,
}

impl ControlSetup {
    /// The configuration record.
    pub fn describe(&self, models: &Models) -> Value {
        json!({
            "command": "control",
            "version": methods::version(),
            "seed": self.experiment.seed,
            "dt_s": self.experiment.control.dt_s,
            "target_speed_rad_s": self.experiment.control.target_speed_rad_s,
            "experiment": self.experiment,
            "filter": self.filter,
            "predict_mode": self.mode,
            "gd": self.gd,
            "oracle_pf": self.pf,
            "models": models.describe(),
        })
    }

    fn methods(&self, models: &Models) -> Vec<Method> {
        methods::control_methods(models, &self.filter, self.mode, &self.gd, &self.pf)
    }
}

/// One step of an SMCD filter, as logged.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FilterSample {
    /// Effective sample size after the update (before resampling).
    pub ess: f64,
    /// ESS / N.
    pub ess_fraction: f64,
    /// Particles N.
    pub n_particles: usize,
    /// Accumulated log evidence log p(z_1..k).
    pub log_evidence: f64,
    /// This step's increment log p(z_k | z_1..k-1).
    pub log_evidence_increment: f64,
    /// Largest particle log-likelihood of this step.
    pub max_log_likelihood: f64,
    /// Whether the particles were resampled.
    pub resampled: bool,
    /// Mean of the MMSE mask (fraction of units kept).
    pub mask_mean: f64,
    /// The MMSE mask Σ w_i m_i.
    pub mmse_mask: Vec<f32>,
}

/// One step of Oracle+PF, as logged.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LinkSample {
    /// The filter's weighted-mean link lengths.
    pub estimate: LinkLengths,
    /// The arm's true link lengths.
    pub truth: LinkLengths,
}

type Sink<T> = Arc<Mutex<Vec<T>>>;

/// SMCD that records its filter state after every observation.
struct RecordedSmcd {
    inner: SmcdAdapter,
    sink: Sink<FilterSample>,
}

impl Adapter for RecordedSmcd {
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn n_in(&self) -> usize {
        self.inner.n_in()
    }
    fn n_out(&self) -> usize {
        self.inner.n_out()
    }
    fn observe(&mut self, x: &[f32], z: &[f32]) -> smcd_core::Result<()> {
        // Exactly what SmcdAdapter::observe does, keeping the step's report.
        let filter = self.inner.filter_mut();
        let report = filter.step(x, z)?;
        let mask = filter.mmse_mask();
        let n = filter.n_particles();
        let sample = FilterSample {
            ess: report.ess,
            ess_fraction: report.ess / n as f64,
            n_particles: n,
            log_evidence: filter.log_evidence(),
            log_evidence_increment: report.log_evidence_increment,
            max_log_likelihood: report.max_log_likelihood,
            resampled: report.resampled,
            mask_mean: mask.iter().map(|&m| f64::from(m)).sum::<f64>() / mask.len().max(1) as f64,
            mmse_mask: mask.to_vec(),
        };
        self.sink.lock().expect("sink lock").push(sample);
        Ok(())
    }
    fn predict_into(&mut self, x: &[f32], out: &mut [f32]) -> smcd_core::Result<()> {
        self.inner.predict_into(x, out)
    }
    fn jacobian_into(&mut self, x: &[f32], out: &mut [f32]) -> smcd_core::Result<()> {
        self.inner.jacobian_into(x, out)
    }
    fn reset(&mut self) -> smcd_core::Result<()> {
        self.inner.reset()
    }
}

impl ArmAdapter for RecordedSmcd {}

/// Oracle+PF that records its estimate after every observation.
struct RecordedPf {
    inner: OraclePf,
    truth: LinkLengths,
    sink: Sink<LinkSample>,
}

impl Adapter for RecordedPf {
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn n_in(&self) -> usize {
        self.inner.n_in()
    }
    fn n_out(&self) -> usize {
        self.inner.n_out()
    }
    fn observe(&mut self, x: &[f32], z: &[f32]) -> smcd_core::Result<()> {
        self.inner.observe(x, z)?;
        self.sink.lock().expect("sink lock").push(LinkSample {
            estimate: self.inner.estimate(),
            truth: self.truth,
        });
        Ok(())
    }
    fn predict_into(&mut self, x: &[f32], out: &mut [f32]) -> smcd_core::Result<()> {
        self.inner.predict_into(x, out)
    }
    fn jacobian_into(&mut self, x: &[f32], out: &mut [f32]) -> smcd_core::Result<()> {
        self.inner.jacobian_into(x, out)
    }
    fn reset(&mut self) -> smcd_core::Result<()> {
        self.inner.reset()
    }
}

impl ArmAdapter for RecordedPf {
    fn set_link_lengths(&mut self, truth: LinkLengths) {
        self.truth = truth;
        self.inner.set_link_lengths(truth);
    }
}

/// smcd-sim's derivation of a unit's adapter seed from the method's base seed
/// (`experiments::mix`, private there): the recorded rerun must use the same seeds as
/// repetition 0 of the experiment. `run` checks that the two runs agree.
fn mix(base: u64, seed: u64) -> u64 {
    splitmix64(base ^ splitmix64(seed))
}

fn take<T>(sink: &Sink<T>) -> Vec<T> {
    std::mem::take(&mut *sink.lock().expect("sink lock"))
}

/// Repetition 0 of every method with its internal state.
#[derive(Debug, Clone, Default)]
pub struct Recording {
    /// The full traces, methods in order.
    pub traces: Vec<ControlTrace>,
    /// SMCD filter states per step, by method label.
    pub filters: BTreeMap<String, Vec<FilterSample>>,
    /// Oracle+PF estimates per step, by method label.
    pub links: BTreeMap<String, Vec<LinkSample>>,
}

/// Run repetition 0 of every method once more with recording adapters.
pub fn record_repetition0(models: &Models, setup: &ControlSetup) -> Result<Recording> {
    let mut methods: Vec<Method> = Vec::new();
    let mut filter_sinks: Vec<(String, Sink<FilterSample>)> = Vec::new();
    let mut link_sinks: Vec<(String, Sink<LinkSample>)> = Vec::new();
    methods.push(Method::oracle("Oracle"));
    {
        let label = "Oracle+PF".to_string();
        let sink: Sink<LinkSample> = Arc::default();
        link_sinks.push((label.clone(), Arc::clone(&sink)));
        let pf = setup.pf.clone();
        let name = label.clone();
        methods.push(Method::new(label, move |seed| {
            let cfg = OraclePfConfig {
                seed: mix(pf.seed, seed),
                ..pf.clone()
            };
            Ok(Box::new(RecordedPf {
                inner: OraclePf::new(cfg)?.with_label(name.clone()),
                truth: LinkLengths::NOMINAL,
                sink: Arc::clone(&sink),
            }) as Box<dyn ArmAdapter>)
        }));
    }
    for (p, model) in models.each() {
        methods.push(Method::none(format!("{p}+None"), Arc::clone(model)));
        methods.push(Method::gd(
            format!("{p}+GD"),
            Arc::clone(model),
            setup.gd.clone(),
        ));
        let label = format!("{p}+SMCD");
        let sink: Sink<FilterSample> = Arc::default();
        filter_sinks.push((label.clone(), Arc::clone(&sink)));
        let (model, filter, mode, name) = (
            Arc::clone(model),
            setup.filter.clone(),
            setup.mode,
            label.clone(),
        );
        methods.push(Method::new(label, move |seed| {
            let cfg = FilterConfig {
                seed: mix(filter.seed, seed),
                ..filter.clone()
            };
            let f = SmcdFilter::new(Arc::clone(&model), cfg)?;
            Ok(Box::new(RecordedSmcd {
                inner: SmcdAdapter::new(f, mode).with_label(name.clone()),
                sink: Arc::clone(&sink),
            }) as Box<dyn ArmAdapter>)
        }));
    }
    let config = ControlExperimentConfig {
        repetitions: 1,
        record_trace: true,
        ..setup.experiment.clone()
    };
    let result = experiments::control_experiment(&methods, &config, &experiments::no_progress)?;
    let traces = result
        .methods
        .into_iter()
        .map(|m| m.trace)
        .collect::<Option<Vec<_>>>()
        .ok_or_else(|| anyhow::anyhow!("smcd-sim returned no trace for the logged repetition"))?;
    Ok(Recording {
        traces,
        filters: filter_sinks
            .iter()
            .map(|(l, s)| (l.clone(), take(s)))
            .collect(),
        links: link_sinks
            .iter()
            .map(|(l, s)| (l.clone(), take(s)))
            .collect(),
    })
}

/// Run the experiment with a progress bar (keeping repetition 0's traces if `keep_traces`).
pub fn run_experiment(
    models: &Models,
    setup: &ControlSetup,
    keep_traces: bool,
    reporter: &Reporter,
) -> Result<ControlResult> {
    let methods = setup.methods(models);
    // Bad settings fail here, before any output.
    for m in &methods {
        m.make(0)?;
    }
    let control = &setup.experiment.control;
    reporter.note(format!(
        "control task: dt = {} s, target speed {} rad/s, {} steps",
        control.dt_s, control.target_speed_rad_s, control.n_steps
    ));
    let reps = setup.experiment.repetitions;
    let stage = reporter.bar("control", (methods.len() * reps) as u64);
    let config = ControlExperimentConfig {
        record_trace: keep_traces,
        ..setup.experiment.clone()
    };
    let result = experiments::control_experiment(&methods, &config, &stage.callback())?;
    stage.finish(format!("{} methods × {reps} repetitions", methods.len()));
    Ok(result)
}

/// The experiment and, if asked for, the recorded repetition 0, checked against each other.
pub fn run_with_recording(
    models: &Models,
    setup: &ControlSetup,
    record: bool,
    reporter: &Reporter,
) -> Result<(ControlResult, Option<Recording>)> {
    let result = run_experiment(models, setup, record, reporter)?;
    if !record {
        return Ok((result, None));
    }
    let rec = record_repetition0(models, setup)?;
    for label in mismatches(&result, &rec) {
        reporter.note(format!(
            "warning: the logged run of {label} differs from repetition 0 of the experiment \
             (smcd-sim's seed derivation changed?)"
        ));
    }
    Ok((result, Some(rec)))
}

/// Methods whose recorded run differs from repetition 0 of `result` (which must have been
/// run with `record_trace`).
pub fn mismatches(result: &ControlResult, rec: &Recording) -> Vec<String> {
    result
        .methods
        .iter()
        .zip(&rec.traces)
        .filter(|(m, t)| m.trace.as_ref() != Some(t))
        .map(|(m, _)| m.method.clone())
        .collect()
}

/// The JSON output of an experiment.
pub fn output(result: &ControlResult, config: Value) -> ControlOutput {
    let dt = result.config.control.dt_s;
    let mut results = Vec::new();
    for m in &result.methods {
        for (k, (&mean, &std)) in m.mean_error_m.iter().zip(&m.std_error_m).enumerate() {
            results.push(ControlRow {
                method: m.method.clone(),
                step: k,
                time_s: k as f64 * dt,
                mean_error_m: mean,
                std_error_m: std,
            });
        }
    }
    ControlOutput { results, config }
}

/// The steps a summary table shows.
pub fn table_steps(n_steps: usize) -> Vec<usize> {
    let mut v: Vec<usize> = [0, 10, 20, 50]
        .into_iter()
        .filter(|&k| k < n_steps)
        .collect();
    if n_steps > 0 && !v.contains(&(n_steps - 1)) {
        v.push(n_steps - 1);
    }
    v
}

/// The experiment as a table: one row per method, mean ± std at a few steps.
pub fn table(out: &ControlOutput) -> String {
    use std::fmt::Write;
    let reps = out.config["experiment"]["repetitions"]
        .as_u64()
        .unwrap_or(0);
    let dt = out.config["dt_s"].as_f64().unwrap_or(f64::NAN);
    let speed = out.config["target_speed_rad_s"]
        .as_f64()
        .unwrap_or(f64::NAN);
    let n_steps = out.config["experiment"]["control"]["n_steps"]
        .as_u64()
        .unwrap_or(0) as usize;
    let steps = table_steps(n_steps);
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

/// The control task of the command line.
pub fn control_config(steps: usize, feedback: FeedbackArg) -> Result<ControlConfig> {
    if steps == 0 {
        bail!("--steps must be at least 1");
    }
    Ok(ControlConfig {
        n_steps: steps,
        feedback: match feedback {
            FeedbackArg::Measured => Feedback::Measured,
            FeedbackArg::Predicted => Feedback::Predicted,
        },
        ..Default::default()
    })
}

/// Oracle+PF settings of the command line.
pub fn pf_config(particles: usize, walk_std_m: f64, seed: u64) -> Result<OraclePfConfig> {
    if particles == 0 {
        bail!("--pf-particles must be at least 1");
    }
    Ok(OraclePfConfig {
        n_particles: particles,
        walk_std_m,
        seed,
        ..Default::default()
    })
}

/// Run `smcd control`.
pub fn run(args: &ControlArgs) -> Result<()> {
    let reporter = Reporter::new(args.common.quiet);
    let models = Models::load(&args.models)?;
    let seed = args.common.seed;
    if args.repetitions == 0 {
        bail!("--repetitions must be at least 1");
    }
    let setup = ControlSetup {
        experiment: ControlExperimentConfig {
            control: control_config(args.steps, args.feedback)?,
            repetitions: args.repetitions,
            seed,
            record_trace: false,
        },
        filter: methods::filter_config(&args.filter, seed)?,
        mode: methods::predict_mode(&args.filter),
        gd: methods::gd_config(&args.gd),
        pf: pf_config(args.pf_particles, args.pf_walk_std, seed)?,
    };
    let (result, rec) = with_threads(args.common.threads, || {
        run_with_recording(&models, &setup, args.log.is_some(), &reporter)
    })?;
    let out = output(&result, setup.describe(&models));
    if let (Some(path), Some(rec)) = (&args.log, &rec) {
        let mut log = McapLog::create(path, &out.config)?;
        log.control(&out, rec, &setup.experiment.control)?;
        log.finish()?;
        reporter.note(format!("wrote {}", path.display()));
    }
    if args.json {
        println!("{}", serde_json::to_string(&out)?);
    } else {
        print!("{}", table(&out));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use smcd_core::train::init_mlp;
    use smcd_core::{Activation, MaskSpec};

    fn tiny_models() -> Models {
        let m = init_mlp(&[2, 16, 16, 2], Activation::Relu, 0.5, MaskSpec::Last, 1).unwrap();
        let r = init_mlp(&[2, 16, 16, 2], Activation::Relu, 0.5, MaskSpec::Last, 2).unwrap();
        Models {
            multitask: Some(Arc::new(m)),
            reptile: Some(Arc::new(r)),
            paths: (None, None),
        }
    }

    #[test]
    fn recorded_rerun_matches_repetition_zero() {
        let models = tiny_models();
        let setup = ControlSetup {
            experiment: ControlExperimentConfig {
                control: ControlConfig {
                    n_steps: 15,
                    ..Default::default()
                },
                repetitions: 3,
                seed: 9,
                record_trace: false,
            },
            filter: FilterConfig {
                n_particles: 20,
                seed: 4,
                ..Default::default()
            },
            mode: PredictMode::Mmse,
            gd: GdConfig::default(),
            pf: OraclePfConfig {
                n_particles: 20,
                seed: 5,
                ..Default::default()
            },
        };
        let reporter = Reporter::new(true);
        let (result, rec) = run_with_recording(&models, &setup, true, &reporter).unwrap();
        let rec = rec.unwrap();
        assert_eq!(mismatches(&result, &rec), Vec::<String>::new());
        assert_eq!(rec.traces.len(), 8);
        for label in ["M+SMCD", "R+SMCD"] {
            let f = &rec.filters[label];
            assert_eq!(f.len(), 15);
            assert!(
                f.iter()
                    .all(|s| s.mmse_mask.len() == 16 && s.ess >= 1.0 && s.ess <= 20.0 + 1e-9)
            );
        }
        assert_eq!(rec.links["Oracle+PF"].len(), 15);
    }

    #[test]
    fn table_steps_cover_start_and_end() {
        assert_eq!(table_steps(101), vec![0, 10, 20, 50, 100]);
        assert_eq!(table_steps(15), vec![0, 10, 14]);
        assert_eq!(table_steps(1), vec![0]);
    }
}
