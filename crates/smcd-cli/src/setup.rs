//! From command-line options to smcd-sim settings, and the two experiments as the commands
//! run them: settings checked before any work, a progress bar, the typed output.
//!
//! The methods and how each is built are smcd-sim's ([`ArmMethod`], [`ArmMethodFactory`]);
//! here they are only chosen: those of the models given.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Result, bail};
use smcd_core::{FilterConfig, GdConfig, MaskedMlp};
use smcd_sim::control::ControlConfig;
use smcd_sim::experiments::{self, ControlExperimentConfig, LookaheadConfig};
use smcd_sim::methods::{AdaptationConfig, ArmMethod, ArmMethodFactory, Models};
use smcd_sim::oracle::OraclePfConfig;
use smcd_sim::protocol::NoObserver;

use crate::cli::{FilterArgs, GdArgs, ModelArgs};
use crate::models::{load_model, load_vrnn};
use crate::progress::Reporter;
use crate::recording::{Recorder, Recording};
use crate::results::{
    ControlOutput, ControlRecord, ModelRecord, ModelsRecord, PredictOutput, PredictRecord,
    VrnnRecord, version,
};

/// The models of an experiment and the files they came from.
#[derive(Debug, Clone, Default)]
pub struct LoadedModels {
    /// The models.
    pub models: Models,
    /// Their files (multi-task, Reptile).
    pub paths: (Option<PathBuf>, Option<PathBuf>),
    /// The latent-variable model's file.
    pub vrnn_path: Option<PathBuf>,
}

impl LoadedModels {
    /// Load the models named on the command line (`lv`: the latent-variable model, which
    /// only `smcd predict` takes); at least one is required, and each must map the arm's 2
    /// joint angles to its 2 end-effector coordinates.
    pub fn load(args: &ModelArgs, lv: Option<&Path>) -> Result<Self> {
        if args.multitask.is_none() && args.reptile.is_none() && lv.is_none() {
            bail!(
                "give at least one model: --multitask M.safetensors and/or --reptile R.safetensors (smcd predict also takes --lv LV.safetensors)"
            );
        }
        let load = |p: &Option<PathBuf>| -> Result<Option<Arc<MaskedMlp>>> {
            p.as_deref()
                .map(|p| load_model(p).map(Arc::new))
                .transpose()
        };
        let models = Models {
            multitask: load(&args.multitask)?,
            reptile: load(&args.reptile)?,
            vrnn: lv.map(|p| load_vrnn(p).map(Arc::new)).transpose()?,
        };
        if let Some(v) = &models.vrnn
            && (v.n_in() != 2 || v.n_out() != 2)
        {
            bail!(
                "the latent-variable model maps {} inputs to {} outputs; the two-link arm needs 2 → 2",
                v.n_in(),
                v.n_out()
            );
        }
        for training in models.trainings() {
            let m = models.get(training).expect("present");
            if m.n_in() != 2 || m.n_out() != 2 {
                bail!(
                    "the {training} model maps {} inputs to {} outputs; the two-link arm needs 2 → 2",
                    m.n_in(),
                    m.n_out()
                );
            }
        }
        Ok(LoadedModels {
            models,
            paths: (args.multitask.clone(), args.reptile.clone()),
            vrnn_path: lv.map(Path::to_path_buf),
        })
    }

    /// Their description in a configuration record.
    pub fn record(&self) -> ModelsRecord {
        let one = |m: &Option<Arc<MaskedMlp>>, p: &Option<PathBuf>| {
            m.as_ref().map(|m| ModelRecord::new(m, p.as_deref()))
        };
        ModelsRecord {
            multitask: one(&self.models.multitask, &self.paths.0),
            reptile: one(&self.models.reptile, &self.paths.1),
            vrnn: self
                .models
                .vrnn
                .as_ref()
                .map(|v| VrnnRecord::new(v, self.vrnn_path.as_deref())),
        }
    }
}

/// SMCD and gradient-descent settings of the command line. The filter's seed is mixed
/// with each task's / repetition's seed by smcd-sim.
pub fn adaptation_config(filter: &FilterArgs, gd: &GdArgs, seed: u64) -> AdaptationConfig {
    AdaptationConfig {
        filter: FilterConfig {
            n_particles: filter.particles,
            flip_prob: filter.flip_prob,
            sigma_obs: filter.sigma_obs.into(),
            resampling: filter.resampling,
            ess_threshold: filter.ess_threshold,
            seed,
            ..Default::default()
        },
        predict_mode: filter.predict_mode,
        gd: GdConfig {
            lr: gd.gd_lr,
            steps: gd.gd_steps,
            window: gd.gd_window,
            optimizer: gd.gd_optimizer,
            layers: gd.gd_layers,
        },
        latent_estimate: Default::default(),
    }
}

/// Oracle+PF settings of the command line.
pub fn oracle_pf_config(particles: usize, walk_std_m: f64, seed: u64) -> OraclePfConfig {
    OraclePfConfig {
        n_particles: particles,
        walk_std_m,
        seed,
        ..Default::default()
    }
}

/// Everything one look-ahead experiment needs.
#[derive(Debug, Clone)]
pub struct PredictSetup {
    /// The grid.
    pub grid: LookaheadConfig,
    /// SMCD and gradient-descent settings.
    pub adaptation: AdaptationConfig,
}

impl PredictSetup {
    /// Run the grid for the look-ahead methods of the models given, with a progress bar.
    /// Bad settings fail before any work.
    pub fn run(&self, models: &LoadedModels, reporter: &Reporter) -> Result<PredictOutput> {
        let methods = models.models.lookahead_methods();
        let factory = ArmMethodFactory {
            models: models.models.clone(),
            adaptation: self.adaptation.clone(),
            oracle_pf: OraclePfConfig::default(),
        };
        self.grid.validate()?;
        factory.check(&methods)?;
        let stage = reporter.bar("look-ahead", (methods.len() * self.grid.n_tasks) as u64);
        let result =
            experiments::lookahead_grid(&methods, &factory, &self.grid, &stage.callback())?;
        stage.finish(format!(
            "{} methods × {} held-out arms",
            methods.len(),
            self.grid.n_tasks
        ));
        let record = PredictRecord {
            command: "predict".into(),
            version: version().into(),
            seed: self.grid.seed,
            lookahead: result.config.clone(),
            filter: self.adaptation.filter.clone(),
            predict_mode: self.adaptation.predict_mode,
            gd: self.adaptation.gd.clone(),
            lv_estimate: self.adaptation.latent_estimate,
            models: models.record(),
        };
        Ok(PredictOutput::new(&result, record))
    }
}

/// Everything one control experiment needs.
#[derive(Debug, Clone)]
pub struct ControlSetup {
    /// Task, repetitions, seed.
    pub experiment: ControlExperimentConfig,
    /// SMCD and gradient-descent settings.
    pub adaptation: AdaptationConfig,
    /// Oracle+PF settings.
    pub oracle_pf: OraclePfConfig,
}

impl ControlSetup {
    /// The control task of the command line: `steps` steps, time step `dt_s`, target
    /// speed `target_speed_rad_s`, `feedback`, else the defaults.
    pub fn task(
        steps: usize,
        dt_s: f64,
        target_speed_rad_s: f64,
        feedback: smcd_sim::control::Feedback,
    ) -> ControlConfig {
        ControlConfig {
            n_steps: steps,
            dt_s,
            target_speed_rad_s,
            feedback,
            ..Default::default()
        }
    }

    /// Run the experiment for the control methods of the models given, with a progress
    /// bar; with `record`, repetition 0 of every method is recorded as it runs. Bad
    /// settings fail before any work.
    pub fn run(
        &self,
        models: &LoadedModels,
        record: bool,
        reporter: &Reporter,
    ) -> Result<(ControlOutput, Option<Recording>)> {
        let methods = ArmMethod::control_methods(&models.models.trainings());
        let factory = ArmMethodFactory {
            models: models.models.clone(),
            adaptation: self.adaptation.clone(),
            oracle_pf: self.oracle_pf.clone(),
        };
        self.experiment.validate()?;
        factory.check(&methods)?;
        let control = &self.experiment.control;
        reporter.note(format!(
            "control task: dt = {} s, target speed {} rad/s, {} steps",
            control.dt_s, control.target_speed_rad_s, control.n_steps
        ));
        let reps = self.experiment.repetitions;
        let stage = reporter.bar("control", (methods.len() * reps) as u64);
        let recorder = Recorder::default();
        let result = experiments::control_experiment(
            &methods,
            &factory,
            &self.experiment,
            &stage.callback(),
            if record { &recorder } else { &NoObserver },
        )?;
        stage.finish(format!("{} methods × {reps} repetitions", methods.len()));
        let record_ = ControlRecord {
            command: "control".into(),
            version: version().into(),
            seed: self.experiment.seed,
            dt_s: control.dt_s,
            target_speed_rad_s: control.target_speed_rad_s,
            experiment: self.experiment.clone(),
            filter: self.adaptation.filter.clone(),
            predict_mode: self.adaptation.predict_mode,
            gd: self.adaptation.gd.clone(),
            oracle_pf: self.oracle_pf.clone(),
            // LV+N is a look-ahead method only: the control experiment does not use it.
            models: ModelsRecord {
                vrnn: None,
                ..models.record()
            },
        };
        let recording = record.then(|| recorder.into_recording());
        Ok((ControlOutput::new(&result, record_), recording))
    }
}

#[cfg(test)]
mod tests {
    use smcd_core::train::init_mlp;
    use smcd_core::{Activation, MaskSpec, PredictMode};
    use smcd_sim::methods::Training;

    use super::*;

    fn tiny_models() -> LoadedModels {
        let m = init_mlp(&[2, 16, 16, 2], Activation::Relu, 0.5, MaskSpec::Last, 1).unwrap();
        let r = init_mlp(&[2, 16, 16, 2], Activation::Relu, 0.5, MaskSpec::Last, 2).unwrap();
        LoadedModels {
            models: Models::new(Arc::new(m), Arc::new(r)),
            paths: (None, None),
            vrnn_path: None,
        }
    }

    fn setup(repetitions: usize) -> ControlSetup {
        ControlSetup {
            experiment: ControlExperimentConfig {
                control: ControlConfig {
                    n_steps: 15,
                    ..Default::default()
                },
                repetitions,
                seed: 9,
            },
            adaptation: AdaptationConfig {
                filter: FilterConfig {
                    n_particles: 20,
                    seed: 4,
                    ..Default::default()
                },
                predict_mode: PredictMode::Mmse,
                gd: GdConfig::default(),
                ..Default::default()
            },
            oracle_pf: OraclePfConfig {
                n_particles: 20,
                seed: 5,
                ..Default::default()
            },
        }
    }

    /// The recording is repetition 0 of the experiment itself: with one repetition its
    /// errors are the reported means, and recording changes no number.
    #[test]
    fn recording_is_repetition_zero_of_the_run() {
        let models = tiny_models();
        let reporter = Reporter::new(true);
        let (out, rec) = setup(1).run(&models, true, &reporter).unwrap();
        let rec = rec.unwrap();
        assert_eq!(rec.traces.len(), 8);
        for trace in &rec.traces {
            let means: Vec<f64> = out
                .series(&trace.method)
                .iter()
                .map(|r| r.mean_error_m)
                .collect();
            assert_eq!(trace.error_m, means, "{}", trace.method);
        }
        for label in ["M+SMCD", "R+SMCD"] {
            let f = &rec.filters[label];
            assert_eq!(f.len(), 15);
            assert!(
                f.iter()
                    .all(|s| s.mmse_mask.len() == 16 && s.ess >= 1.0 && s.ess <= 20.0 + 1e-9)
            );
        }
        assert_eq!(rec.filters.len(), 2);
        assert_eq!(rec.links["Oracle+PF"].len(), 15);
        let (plain, none) = setup(3).run(&models, false, &reporter).unwrap();
        let (recorded, _) = setup(3).run(&models, true, &reporter).unwrap();
        assert!(none.is_none());
        assert_eq!(plain, recorded);
    }

    #[test]
    fn methods_follow_the_models_given() {
        let mut models = tiny_models();
        models.models.reptile = None;
        let reporter = Reporter::new(true);
        let (out, _) = setup(1).run(&models, false, &reporter).unwrap();
        assert_eq!(
            out.methods(),
            ["Oracle", "Oracle+PF", "M+None", "M+GD", "M+SMCD"]
        );
        assert_eq!(models.models.trainings(), [Training::Multitask]);
        assert!(models.record().reptile.is_none());
    }
}
