//! Times the quadruped: one control step (5 physics steps of 0.01 s) of one robot on one
//! core (the median over many steps, under uniform random commands and under zero
//! commands), and random-action data collection on rayon pools of 1 and 2 threads.
//!
//! ```sh
//! cargo run --release -p smcd-sim --example ant_step_timing            # defaults
//! cargo run --release -p smcd-sim --example ant_step_timing -- 4000 16 # steps, episodes
//! ```
//!
//! Timings on a shared machine are noisy: compare medians, and note the load.

use std::time::Instant;

use smcd_core::rng::Rng;
use smcd_sim::ant::{ACTION_DIM, AntConfig, AntEnv, CollectConfig, collect};
use smcd_sim::no_progress;

/// CPU time used so far by all threads of this process, in seconds (Linux: the sum over
/// `/proc/self/task/*/schedstat`), or `None` elsewhere.
fn process_cpu_s() -> Option<f64> {
    let mut ns = 0u64;
    for task in std::fs::read_dir("/proc/self/task").ok()? {
        let stat = std::fs::read_to_string(task.ok()?.path().join("schedstat")).ok()?;
        ns += stat.split_whitespace().next()?.parse::<u64>().ok()?;
    }
    Some(ns as f64 * 1e-9)
}

fn median(xs: &mut [f64]) -> f64 {
    xs.sort_by(f64::total_cmp);
    xs[xs.len() / 2]
}

/// Median and 10th/90th percentile of the wall time of one control step, in ms. The
/// environment is reset every `episode` steps, as in data collection.
fn time_steps(steps: usize, episode: usize, random: bool) -> (f64, f64, f64) {
    let mut env = AntEnv::new(AntConfig::default(), 1).expect("default config");
    let mut rng = Rng::from_seed(2);
    let mut times = Vec::with_capacity(steps);
    for t in 0..steps {
        if t % episode == 0 {
            env.reset();
        }
        let a: [f32; ACTION_DIM] = if random {
            std::array::from_fn(|_| (2.0 * rng.uniform() - 1.0) as f32)
        } else {
            [0.0; ACTION_DIM]
        };
        let start = Instant::now();
        env.step(&a).expect("finite commands");
        times.push(start.elapsed().as_secs_f64() * 1e3);
    }
    let mut sorted = times.clone();
    sorted.sort_by(f64::total_cmp);
    let q = |p: f64| sorted[((sorted.len() - 1) as f64 * p) as usize];
    (q(0.5), q(0.1), q(0.9))
}

fn main() {
    let mut args = std::env::args().skip(1);
    let steps: usize = args.next().map_or(3000, |s| s.parse().expect("steps"));
    let episodes: usize = args.next().map_or(16, |s| s.parse().expect("episodes"));
    let episode_steps = smcd_sim::ant::data::DEFAULT_EPISODE_STEPS;

    println!("one robot, one core, {steps} control steps (reset every {episode_steps}):");
    for (label, random) in [("uniform random commands", true), ("zero commands", false)] {
        let (m, p10, p90) = time_steps(steps, episode_steps, random);
        println!("  {label:24} median {m:.3} ms/step (p10 {p10:.3}, p90 {p90:.3})");
    }

    let mut env = AntEnv::new(AntConfig::default(), 3).expect("default config");
    let mut resets: Vec<f64> = (0..200)
        .map(|_| {
            let start = Instant::now();
            env.reset();
            start.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    println!(
        "  reset (a fresh world)    median {:.3} ms",
        median(&mut resets)
    );

    let config = CollectConfig {
        episodes,
        steps_per_episode: episode_steps,
        ..Default::default()
    };
    println!(
        "collection of {episodes} episodes x {episode_steps} steps = {} transitions (median of 3):",
        config.transitions()
    );
    let mut rates = Vec::new();
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("a rayon pool");
        let (mut secs, mut cpu): (Vec<f64>, Vec<f64>) = (0..3)
            .map(|_| {
                let (start, cpu0) = (Instant::now(), process_cpu_s());
                let data = pool
                    .install(|| collect(&config, &no_progress))
                    .expect("collect");
                let (wall, cpu1) = (start.elapsed().as_secs_f64(), process_cpu_s());
                assert_eq!(data.len(), config.transitions());
                (wall, cpu1.zip(cpu0).map_or(f64::NAN, |(b, a)| b - a))
            })
            .unzip();
        let s = median(&mut secs);
        let c = median(&mut cpu);
        let rate = config.transitions() as f64 / s;
        rates.push(rate);
        // On a busy machine the wall time says little; the CPU time says whether the work
        // itself grows with the number of threads.
        println!(
            "  {threads} thread(s): {s:.2} s wall, {rate:.0} transitions/s; {c:.2} CPU-s, {:.0} transitions per CPU-s",
            config.transitions() as f64 / c
        );
    }
    println!("  speed-up 2 vs 1 threads: {:.2}x", rates[1] / rates[0]);
}
