//! Skill classes are the bottom 10 % / middle 80 % / top 10 % of operators by their skill
//! score, the mean landing quality of their trajectories; every trajectory carries its
//! operator's class; and the measured classes follow the latent skill (experts were
//! drawn more skilled than novices).

use smcd_sim::drone::{DatasetConfig, DroneDataset, SkillClass};

#[test]
fn classes_split_the_population_by_score() {
    let config = DatasetConfig {
        n_known_operators: 20,
        n_unknown_operators: 10,
        train_per_operator: 3,
        heldout_per_operator: 1,
        unknown_per_operator: 4,
        seed: 5,
        ..Default::default()
    };
    let data = DroneDataset::generate(&config, &|_, _| {}).unwrap();
    let ops = data.operators();
    assert_eq!(ops.len(), 30);
    let count = |c| ops.iter().filter(|o| o.skill_class == c).count();
    assert_eq!(
        (
            count(SkillClass::Novice),
            count(SkillClass::Intermediate),
            count(SkillClass::Expert)
        ),
        (3, 24, 3)
    );

    // The score is the mean landing quality over all of the operator's trajectories.
    for o in ops {
        let mine: Vec<_> = data
            .trajectories()
            .iter()
            .filter(|t| t.operator_id == o.id)
            .collect();
        assert_eq!(mine.len(), 4);
        let mean = mine
            .iter()
            .map(|t| f64::from(t.landing_quality))
            .sum::<f64>()
            / 4.0;
        assert!(
            (f64::from(o.skill_score) - mean).abs() < 1e-6,
            "operator {}",
            o.id
        );
        assert!(
            mine.iter()
                .all(|t| t.skill_class == o.skill_class && t.strategy == o.params.strategy)
        );
    }
    // Classes are ordered by score.
    let scores = |c| {
        ops.iter()
            .filter(move |o| o.skill_class == c)
            .map(|o| o.skill_score)
    };
    let max_novice = scores(SkillClass::Novice).fold(f32::MIN, f32::max);
    let min_mid = scores(SkillClass::Intermediate).fold(f32::MAX, f32::min);
    let max_mid = scores(SkillClass::Intermediate).fold(f32::MIN, f32::max);
    let min_expert = scores(SkillClass::Expert).fold(f32::MAX, f32::min);
    assert!(max_novice <= min_mid && max_mid <= min_expert);
    assert!(max_novice < min_expert, "the scores separate the classes");

    let level = |c| {
        let v: Vec<f32> = ops
            .iter()
            .filter(|o| o.skill_class == c)
            .map(|o| o.params.skill_level)
            .collect();
        v.iter().sum::<f32>() / v.len() as f32
    };
    assert!(
        level(SkillClass::Expert) > level(SkillClass::Novice) + 0.2,
        "experts {} vs novices {}",
        level(SkillClass::Expert),
        level(SkillClass::Novice)
    );
}
