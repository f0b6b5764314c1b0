//! The phase label agrees with the flown trajectory: in every landing the label is
//! approach, then descent, changing at most once; for the two-phase strategies
//! (vertical and stepped descent) of skilled pilots it changes exactly once, within
//! 1 s of the pilot's own start down, while the drone is still at its cruise height.

use smcd_core::rng::Rng;
use smcd_sim::drone::{
    EnvConfig, Flight, LabelConfig, OperatorParams, Phase, Pilot, ScenarioConfig, Strategy,
    StyleParams, fly,
};

fn flight(strategy: Strategy, level: f32, i: u64) -> (Flight, OperatorParams) {
    let mut draw = Rng::from_seed(300 + i);
    let scenario = ScenarioConfig::default().sample(&mut draw);
    let style = StyleParams::sample(&mut draw);
    let operator = OperatorParams::at_level(strategy, level, style);
    let env = EnvConfig::default();
    let pilot = Pilot::new(operator, &env, Rng::from_seed(700 + i)).unwrap();
    let f = fly(&env, &scenario, pilot, &LabelConfig::default()).unwrap();
    (f, operator)
}

fn changes(phase: &[Phase]) -> usize {
    phase.windows(2).filter(|w| w[0] != w[1]).count()
}

#[test]
fn two_phase_landings_change_phase_once_where_the_descent_starts() {
    let control_dt_s = EnvConfig::default().control_dt_s();
    let one_second = (1.0 / control_dt_s).round() as usize;
    for strategy in Strategy::ALL.into_iter().filter(|s| s.is_two_phase()) {
        for level in [1.0, 0.75] {
            for i in 0..8 {
                let (f, op) = flight(strategy, level, i);
                assert!(f.success, "{strategy} {level} #{i} did not land");
                assert_eq!(changes(&f.phase), 1, "{strategy} {level} #{i}");
                assert_eq!(f.phase[0], Phase::Approach);
                assert_eq!(*f.phase.last().unwrap(), Phase::Descent);
                let change = f.phase.iter().position(|&p| p == Phase::Descent).unwrap();
                let pilot = f.pilot_descent_step.expect("the pilot started down");
                assert!(
                    change + one_second >= pilot && change <= pilot + one_second,
                    "{strategy} {level} #{i}: label at step {change}, pilot at {pilot}"
                );
                // Still at the cruise height: the approach was flown at altitude.
                let top = f.scenario.platform.height_m;
                let z = f.pose(change).position_m[2];
                let hz = EnvConfig::default().airframe.collider_half_extents_m[2];
                let cruise = op.style.cruise_height_m;
                assert!(
                    (z - hz - top - cruise).abs() < 0.25 * cruise,
                    "{strategy} {level} #{i}: height {} at the change, cruise {cruise}",
                    z - hz - top
                );
            }
        }
    }
}

#[test]
fn every_landing_is_approach_then_descent() {
    for strategy in Strategy::ALL {
        for level in [1.0, 0.5, 0.0] {
            for i in 0..4 {
                let (f, _) = flight(strategy, level, 100 + i);
                assert!(changes(&f.phase) <= 1, "{strategy} {level} #{i}");
                assert_eq!(
                    *f.phase.last().unwrap(),
                    Phase::Descent,
                    "the last step is over the landing spot"
                );
                if changes(&f.phase) == 1 {
                    assert_eq!(f.phase[0], Phase::Approach);
                }
            }
        }
    }
}
