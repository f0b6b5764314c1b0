//! Every strategy lands at its best skill and fails sometimes at its worst: over the same
//! 16 seeded scenarios and styles, an operator at skill level 1 lands all 16, one at
//! level 0 fails at least 2 and lands farther from the centre on average.

use smcd_core::rng::Rng;
use smcd_sim::drone::{
    EnvConfig, Flight, LabelConfig, OperatorParams, Pilot, ScenarioConfig, Strategy, StyleParams,
    fly,
};

const TRIALS: u64 = 16;

fn flights(strategy: Strategy, level: f32) -> Vec<Flight> {
    let env = EnvConfig::default();
    (0..TRIALS)
        .map(|i| {
            let mut draw = Rng::from_seed(500 + i);
            let scenario = ScenarioConfig::default().sample(&mut draw);
            let style = StyleParams::sample(&mut draw);
            let operator = OperatorParams::at_level(strategy, level, style);
            let pilot = Pilot::new(operator, &env, Rng::from_seed(900 + i)).unwrap();
            fly(&env, &scenario, pilot, &LabelConfig::default()).unwrap()
        })
        .collect()
}

fn mean_error(f: &[Flight]) -> f32 {
    f.iter().map(|x| x.landing_error_m).sum::<f32>() / f.len() as f32
}

#[test]
fn each_strategy_lands_when_expert_and_fails_sometimes_when_novice() {
    for strategy in Strategy::ALL {
        let best = flights(strategy, 1.0);
        let worst = flights(strategy, 0.0);
        let landed = |f: &[Flight]| f.iter().filter(|x| x.success).count();
        assert_eq!(
            landed(&best),
            TRIALS as usize,
            "{strategy} at its best: {:?}",
            best.iter()
                .map(|x| (x.end, x.landing_error_m))
                .collect::<Vec<_>>()
        );
        let failed = TRIALS as usize - landed(&worst);
        assert!(
            failed >= 2,
            "{strategy} at its worst failed only {failed} of {TRIALS}"
        );
        assert!(
            mean_error(&worst) > 2.0 * mean_error(&best),
            "{strategy}: errors {} vs {}",
            mean_error(&worst),
            mean_error(&best)
        );
    }
}
