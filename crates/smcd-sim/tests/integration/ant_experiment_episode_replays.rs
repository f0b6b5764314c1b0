//! One recorded episode of the crippled-leg experiment: the crippled leg's motors receive
//! nothing whatever the planner commands; the recorded actions replayed on a fresh robot
//! give the recorded observations bit for bit; a fresh filter fed the recorded transitions
//! reaches the recorded log evidence at every step (so the adapter in the loop saw exactly
//! the transitions the robot produced); recording changes nothing of the run.

use crate::common;

use smcd_core::Adapter;
use smcd_sim::ant::experiment::{StepRecord, crippled_leg, run_episode};
use smcd_sim::ant::{AntConfig, AntEnv, Cell, OBS_DIM, PlannerKind, Setting, run_experiment};
use smcd_sim::methods::{Adaptation, LearnedAdapter};

#[test]
fn crippled_episode_replays_and_the_filter_saw_its_transitions() {
    let (model, _) = common::tiny_ant_model();
    let mut config = common::tiny_ant_experiment();
    config.steps = 12;
    let episode = 1;
    let cell = Cell {
        planner: PlannerKind::Cem,
        adaptation: Adaptation::Smcd,
        setting: Setting::Crippled,
    };
    let mut records: Vec<StepRecord> = Vec::new();
    let outcome = run_episode(
        &model,
        &config,
        cell,
        episode,
        Some(&mut |r| records.push(r.clone())),
    )
    .unwrap();
    assert_eq!(records.len(), config.steps);
    let leg = crippled_leg(config.seed, episode, &config.crippled_legs);
    assert_eq!(outcome.cripple, Some(leg));

    // The crippled leg gets no command; the others get the planner's.
    let dead = leg.action_indices();
    let mut commanded_dead = 0.0f32;
    for r in &records {
        for (i, (&a, &c)) in r.action.iter().zip(&r.commands).enumerate() {
            if dead.contains(&i) {
                assert_eq!(c, 0.0, "step {} motor {i}", r.step);
                commanded_dead = commanded_dead.max(a.abs());
            } else {
                assert_eq!(c, a, "step {} motor {i}", r.step);
            }
        }
        assert_eq!(r.predicted_torso_m.len(), config.horizon + 1);
        assert_eq!(
            r.predicted_torso_m[0],
            [r.observation[0], r.observation[1], r.observation[2]]
        );
        assert!(r.ess.is_some() && r.log_evidence.is_some());
    }
    assert!(
        commanded_dead > 0.05,
        "the planner commanded the dead leg: {commanded_dead}"
    );

    // Replay on a fresh robot.
    let mut env = AntEnv::new(
        AntConfig {
            cripple: Some(leg),
            ..AntConfig::default()
        },
        config.seed + episode as u64,
    )
    .unwrap();
    let mut obs = env.reset();
    for r in &records {
        assert_eq!(obs, r.observation, "step {}", r.step);
        let step = env.step(&r.action).unwrap();
        assert_eq!(step.observation, r.next_observation, "step {}", r.step);
        assert_eq!(step.reward, r.reward, "step {}", r.step);
        obs = step.observation;
    }
    assert_eq!(
        outcome.rewards,
        records.iter().map(|r| r.reward).collect::<Vec<_>>()
    );

    // A fresh filter of the same seed fed the recorded transitions.
    let mut filter = LearnedAdapter::new(
        Adaptation::Smcd,
        &model,
        &config.adaptation,
        config.seed + episode as u64,
    )
    .unwrap();
    for r in &records {
        let mut x = r.observation.to_vec();
        x.extend_from_slice(&r.action);
        let z: Vec<f32> = (0..OBS_DIM)
            .map(|j| r.next_observation[j] - r.observation[j])
            .collect();
        filter.observe(&x, &z).unwrap();
        let (f, report) = filter.smcd().unwrap();
        assert_eq!(Some(f.log_evidence()), r.log_evidence, "step {}", r.step);
        assert_eq!(report.map(|s| s.ess), r.ess, "step {}", r.step);
    }

    // Recording changes nothing: the protocol's own run of this episode has these rewards.
    config.planners = vec![PlannerKind::Cem];
    config.adaptations = vec![Adaptation::Smcd];
    config.settings = vec![Setting::Crippled];
    let result = run_experiment(&model, &config, &|_, _| {}).unwrap();
    assert_eq!(result.results[0].returns[episode], outcome.return_sum);
}
