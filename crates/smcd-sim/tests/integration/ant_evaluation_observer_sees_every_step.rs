//! `evaluate_observed` shows every step of every episode in order, with the environment as
//! the evaluation left it: its rewards are the result's, the actions it reports replay on a
//! fresh environment of the episode's seed to the same state bit for bit, the crippled
//! leg's applied commands are zero, and the result equals `evaluate`'s.

use smcd_sim::ant::{
    AntConfig, AntEnv, EvalConfig, Leg, OBS_DIM, PlannerKind, evaluate, evaluate_observed,
};

/// What the observer saw at one step.
struct Seen {
    episode: usize,
    step: usize,
    reward: f64,
    action: [f32; 8],
    applied: [f32; 8],
    observation: [f32; OBS_DIM],
}

#[test]
fn the_observer_sees_every_step() {
    let config = EvalConfig {
        planner: PlannerKind::Random,
        episodes: 2,
        steps: 15,
        seed: 11,
        horizon: 5,
        cripple: Some(Leg::BackLeft),
        ..EvalConfig::default()
    };
    let mut seen: Vec<Seen> = Vec::new();
    let result = evaluate_observed(None, &config, &mut |s| {
        seen.push(Seen {
            episode: s.episode,
            step: s.step,
            reward: s.reward,
            action: *s.action,
            applied: s.env.last_commands(),
            observation: s.env.observation(),
        });
    })
    .unwrap();
    let order: Vec<(usize, usize)> = seen.iter().map(|s| (s.episode, s.step)).collect();
    let want: Vec<(usize, usize)> = (0..2).flat_map(|e| (0..15).map(move |t| (e, t))).collect();
    assert_eq!(order, want);
    let plain = evaluate(None, &config, &mut |_, _| {}).unwrap();
    assert_eq!(result, plain);
    let env_config = AntConfig {
        cripple: config.cripple,
        ..AntConfig::default()
    };
    for e in 0..2 {
        let steps: Vec<_> = seen.iter().filter(|s| s.episode == e).collect();
        let rewards: Vec<f64> = steps.iter().map(|s| s.reward).collect();
        assert_eq!(rewards, result.episodes[e].rewards);
        let mut replay = AntEnv::new(env_config.clone(), config.seed + e as u64).unwrap();
        replay.reset();
        for s in &steps {
            for i in Leg::BackLeft.action_indices() {
                assert_eq!(s.applied[i], 0.0, "crippled leg's command {i}");
            }
            assert_ne!(s.action, s.applied, "random actions reach the crippled leg");
            // The applied commands replay the step as well as the action does.
            let step = replay.step(&s.applied).unwrap();
            assert_eq!(step.reward, s.reward);
            assert_eq!(step.observation, s.observation);
        }
    }
}
