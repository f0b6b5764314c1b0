//! `ant.mcap` of `smcd ant run`: one crippled episode per adaptation, side by side under
//! `/ant/<planner+adaptation>/…` (through [`robot_log`](crate::robot_log)): the robot's
//! collision shapes in 3D with the crippled leg in red, the ground, the torso's trail,
//! the commands the motors received and the reward, SMCD's ESS and log evidence, and the
//! planner's predicted torso path at every step.

use anyhow::Result;
use smcd_sim::ant::experiment::{Cell, ExperimentConfig, StepRecord};
use smcd_sim::ant::{CONTROL_DT_S, Leg};
use smcd_sim::methods::LabelStyle;

use crate::mcap_log::McapLog;
use crate::results::ConfigRecord;
use crate::robot_log::{ant_bodies, ant_command_names, ant_episode, ant_poses, write_ant_episodes};
use crate::scene_log::{EpisodeFrames, FilterStats, StepFrame};

/// A recorded episode: its cell, its crippled leg and its steps.
pub struct RecordedEpisode {
    /// Planner, adaptation, setting.
    pub cell: Cell,
    /// The crippled leg (`None` on the intact robot).
    pub cripple: Option<Leg>,
    /// Every step.
    pub steps: Vec<StepRecord>,
}

impl ConfigRecord for ExperimentConfig {
    fn seed(&self) -> u64 {
        self.seed
    }
    fn control_task(&self) -> Option<(f64, f64)> {
        None
    }
}

/// One step as a frame; the label names the crippled leg (wall times stay out of the log,
/// so a run's file depends only on its settings).
fn frame(r: &StepRecord, n_particles: usize, cripple: Option<Leg>) -> StepFrame {
    StepFrame {
        poses: ant_poses(&r.geoms),
        command: r.commands.iter().map(|&c| f64::from(c)).collect(),
        reward: Some(r.reward),
        filter: r
            .ess
            .zip(r.log_evidence)
            .map(|(ess, log_evidence)| FilterStats {
                ess,
                n_particles,
                log_evidence,
            }),
        phase: None,
        predicted_path_m: r
            .predicted_torso_m
            .iter()
            .map(|p| p.map(f64::from))
            .collect(),
        note: cripple.map_or_else(String::new, |leg| format!("leg {leg} crippled")),
        trail_rgba: None,
    }
}

/// Write `episodes` (each non-empty) to `path`, with `config` in the metadata.
pub fn write_experiment(
    path: &std::path::Path,
    config: &ExperimentConfig,
    episodes: &[RecordedEpisode],
) -> Result<()> {
    let frames: Vec<EpisodeFrames> = episodes
        .iter()
        .filter(|e| !e.steps.is_empty())
        .map(|e| {
            let name = format!(
                "{}+{}",
                e.cell.planner.name().to_uppercase(),
                e.cell.adaptation.label(LabelStyle::Long)
            );
            EpisodeFrames {
                episode: ant_episode(
                    &name,
                    CONTROL_DT_S,
                    ant_bodies(&e.steps[0].geoms, e.cripple),
                    ant_command_names(),
                ),
                steps: e
                    .steps
                    .iter()
                    .map(|r| frame(r, config.adaptation.filter.n_particles, e.cripple))
                    .collect(),
            }
        })
        .collect();
    let log = McapLog::create(Some(path), config, None)?;
    write_ant_episodes(&log, &frames)?;
    log.finish()
}
