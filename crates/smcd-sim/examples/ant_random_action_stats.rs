//! Posture statistics of the quadruped under uniform random commands (or zero commands):
//! per episode the torso height, the torso's up vector (`z` of its `z` axis: 1 upright, −1
//! on its back), when it first turned over, the distance walked and the return; then the
//! pooled numbers. This is the fidelity check against MuJoCo's gym ant quoted in the
//! module docs of `smcd_sim::ant`.
//!
//! ```sh
//! cargo run --release -p smcd-sim --example ant_random_action_stats -- random 40 1000
//! cargo run --release -p smcd-sim --example ant_random_action_stats -- zero 20 200
//! ```

use smcd_core::rng::Rng;
use smcd_sim::ant::{ACTION_DIM, AntConfig, AntEnv};

fn percentile(sorted: &[f32], p: f64) -> f32 {
    sorted[((sorted.len() - 1) as f64 * p) as usize]
}

fn main() {
    let mut args = std::env::args().skip(1);
    let mode = args.next().unwrap_or_else(|| "random".into());
    let random = match mode.as_str() {
        "random" => true,
        "zero" => false,
        other => panic!("mode is random or zero, got {other:?}"),
    };
    let episodes: usize = args.next().map_or(20, |s| s.parse().expect("episodes"));
    let steps: usize = args.next().map_or(1000, |s| s.parse().expect("steps"));

    let mut env = AntEnv::new(AntConfig::default(), 1).expect("default config");
    let mut rng = Rng::from_seed(5);
    let (mut heights, mut ups, mut returns, mut first_flips) = (vec![], vec![], vec![], vec![]);
    for ep in 0..episodes {
        if ep > 0 {
            env.reset();
        }
        let (mut h, mut u) = (Vec::with_capacity(steps), Vec::with_capacity(steps));
        let (mut ret, mut first_flip) = (0.0, None);
        let x0 = env.torso_com_m()[0];
        for t in 0..steps {
            let a: [f32; ACTION_DIM] = if random {
                std::array::from_fn(|_| (2.0 * rng.uniform() - 1.0) as f32)
            } else {
                [0.0; ACTION_DIM]
            };
            ret += env.step(&a).expect("finite commands").reward;
            let up = env.torso_up()[2];
            if up < 0.0 && first_flip.is_none() {
                first_flip = Some(t);
            }
            h.push(env.torso_height_m());
            u.push(up);
        }
        let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
        let min = |v: &[f32]| v.iter().copied().fold(f32::INFINITY, f32::min);
        let max = |v: &[f32]| v.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        println!(
            "episode {ep:3}: height mean {:.3} min {:.3} max {:.3} m; up.z mean {:+.3} min {:+.3}; \
             first turned over at step {}; walked {:+.2} m; return {ret:.1}",
            mean(&h),
            min(&h),
            max(&h),
            mean(&u),
            min(&u),
            first_flip.map_or("never".to_string(), |t| t.to_string()),
            env.torso_com_m()[0] - x0,
        );
        first_flips.push(first_flip);
        heights.extend(h);
        ups.extend(u);
        returns.push(ret);
    }
    let n = heights.len() as f32;
    heights.sort_by(f32::total_cmp);
    let frac = |pred: &dyn Fn(f32) -> bool| ups.iter().filter(|&&u| pred(u)).count() as f32 / n;
    let mut flip_times: Vec<usize> = first_flips.iter().flatten().copied().collect();
    flip_times.sort_unstable();
    let turned = flip_times.len();
    println!(
        "{mode} commands, {episodes} episodes x {steps} steps: turned over in {turned}/{episodes} \
         (median first step {}); height mean {:.3} m (p5 {:.3}, p95 {:.3}); up.z mean {:+.3}, \
         time upside down (up.z < 0) {:.1} %, tilted past 60° (up.z < 0.5) {:.1} %; mean return {:.1}",
        flip_times
            .get(turned / 2)
            .map_or("-".to_string(), |t| t.to_string()),
        heights.iter().sum::<f32>() / n,
        percentile(&heights, 0.05),
        percentile(&heights, 0.95),
        ups.iter().sum::<f32>() / n,
        100.0 * frac(&|u| u < 0.0),
        100.0 * frac(&|u| u < 0.5),
        returns.iter().sum::<f64>() / returns.len() as f64,
    );
}
