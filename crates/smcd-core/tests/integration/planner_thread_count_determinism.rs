//! Three planning calls through a model rollout under a shared real-valued mask give
//! bit-identical solutions on rayon pools of 1, 2 and 8 threads, for each planner, with
//! the population split into several chunks, and with one chunk whose products are split
//! into blocks of output columns; in f32 and, where the CPU has AVX-512 BF16, in bf16.

use crate::common;

use common::{normals, random_model};
use smcd_core::plan::{
    ActionBounds, LinearDeltaReward, Method, ModelRollout, PlanScratch, Planner, Precision,
};
use smcd_core::rng::Rng;
use smcd_core::{Activation, Mask, MaskSpec};

const S: usize = 6;
const A: usize = 3;

fn run(
    threads: usize,
    method: Method,
    chunk: usize,
    split: usize,
    precision: Precision,
) -> Vec<u32> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let model = random_model(3, &[S + A, 64, 64, S], MaskSpec::All, 0.5, Activation::Relu);
        let mut rng = Rng::from_seed(4);
        let mask: Vec<f32> = (0..model.mask_dim())
            .map(|_| rng.uniform() as f32)
            .collect();
        let reward = LinearDeltaReward::coordinate(S, 0, 1.0, 0.05).unwrap();
        let mut planner = Planner::new(method, 12, ActionBounds::symmetric(A, 1.0).unwrap(), 9)
            .unwrap()
            .with_chunk_size(chunk)
            .unwrap();
        let mut scratch = PlanScratch::default();
        let mut state = normals(5, S);
        let mut bits = Vec::new();
        for _ in 0..3 {
            let objective = ModelRollout::new(&model, Mask::Shared(&mask), &state, &reward)
                .unwrap()
                .with_product_split(split)
                .unwrap()
                .with_precision(precision)
                .unwrap();
            let action = planner.plan(&objective, &mut scratch).unwrap().to_vec();
            bits.extend(planner.solution().iter().map(|v| v.to_bits()));
            // Move the state so that each call plans from somewhere new.
            for (j, s) in state.iter_mut().enumerate() {
                *s += 0.1 * action[j % A];
            }
        }
        bits
    })
}

fn check(method: Method) {
    let mut precisions = vec![Precision::F32];
    if Precision::bf16_available() {
        precisions.push(Precision::Bf16);
    } else {
        eprintln!("this CPU has no AVX-512 BF16: f32 only");
    }
    // Several chunks of candidates; one chunk with its products split in three.
    for p in precisions {
        for (chunk, split) in [(48, 1), (1000, 3)] {
            let one = run(1, method.clone(), chunk, split, p);
            let what = format!("{method} {p}, chunks of {chunk}, products split in {split}");
            assert_eq!(
                one,
                run(2, method.clone(), chunk, split, p),
                "{what}: 1 vs 2 threads"
            );
            assert_eq!(
                one,
                run(8, method.clone(), chunk, split, p),
                "{what}: 1 vs 8 threads"
            );
        }
    }
}

#[test]
fn cem_is_bit_identical_on_1_2_and_8_threads() {
    check(Method::cem());
}

#[test]
fn mppi_is_bit_identical_on_1_2_and_8_threads() {
    check(Method::mppi());
}

#[test]
fn random_shooting_is_bit_identical_on_1_2_and_8_threads() {
    check(Method::random_shooting());
}
