//! A counting global allocator shows zero heap allocations over 100 steady-state steps
//! (with predictions and Jacobians, as a control loop makes them), on a multi-threaded
//! pool and single-threaded, for both mask layouts, on a two-input network and on a wide
//! one (49 → 3 hidden → 41, the quadruped model's shape), in f32 and, where the CPU has
//! it, bf16. Only the threads of the pool under test
//! are counted: other threads of the test process (another pool's workers starting up or
//! exiting, the harness) allocate on their own schedule. A thread's first matrix product
//! allocates faer's thread-local packing buffer once; the pool's workers make one before
//! counting starts, as a long-running control loop's threads would have.

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use common::{normals, random_model};
use smcd_core::plan::Precision;
use smcd_core::{Activation, FilterConfig, Mask, MaskSpec, PredictMode, SmcdFilter};

struct Counting;

static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    /// Set on the threads of the pool under test.
    static IN_TEST_POOL: Cell<bool> = const { Cell::new(false) };
}

fn counted() -> bool {
    COUNTING.load(Ordering::SeqCst) && IN_TEST_POOL.try_with(Cell::get).unwrap_or(false)
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if counted() {
            ALLOCS.fetch_add(1, Ordering::SeqCst);
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if counted() {
            ALLOCS.fetch_add(1, Ordering::SeqCst);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn count_allocations(
    pool: &rayon::ThreadPool,
    widths: &[usize],
    spec: MaskSpec,
    precision: Precision,
) -> usize {
    // Every worker has started (it runs this), has made one matrix product (a thread's
    // first one allocates faer's thread-local packing buffer, once per thread) and is
    // marked as counted.
    pool.broadcast(|_| {
        let m = random_model(1, &[2, 128, 128, 2], MaskSpec::All, 0.5, Activation::Relu);
        std::hint::black_box(m.forward(&normals(3, 2 * 256), 256, Mask::Eval).unwrap());
        IN_TEST_POOL.with(|c| c.set(true));
    });
    let n = pool.install(|| {
        let model = random_model(9, widths, spec, 0.5, Activation::Relu);
        let (n_in, n_out) = (model.n_in(), model.n_out());
        let cfg = FilterConfig {
            n_particles: 600,
            sigma_obs: 2.0.into(),
            precision,
            ..Default::default()
        };
        let mut f = SmcdFilter::new(model, cfg).unwrap();
        let xs = normals(1, 110 * n_in);
        let zs = normals(2, 110 * n_out);
        let mut y = vec![0.0f32; n_out];
        let mut jac = vec![0.0f32; n_out * n_in];
        let mut run = |f: &mut SmcdFilter, t: usize| {
            let x = &xs[n_in * t..n_in * (t + 1)];
            f.step(x, &zs[n_out * t..n_out * (t + 1)]).unwrap();
            f.predict_into(x, PredictMode::Mmse, &mut y).unwrap();
            f.predict_into(x, PredictMode::Mixture, &mut y).unwrap();
            f.jacobian_into(x, &mut jac).unwrap();
        };
        for t in 0..10 {
            run(&mut f, t);
        }
        ALLOCS.store(0, Ordering::SeqCst);
        COUNTING.store(true, Ordering::SeqCst);
        for t in 10..110 {
            run(&mut f, t);
        }
        COUNTING.store(false, Ordering::SeqCst);
        ALLOCS.load(Ordering::SeqCst)
    });
    pool.broadcast(|_| IN_TEST_POOL.with(|c| c.set(false)));
    n
}

#[test]
fn no_allocation_in_steady_state() {
    // Every pool lives until the end: a pool's threads freeing their thread-locals as
    // they exit would otherwise be counted against another pool's run.
    let pools: Vec<rayon::ThreadPool> = [1, 2]
        .iter()
        .map(|&t| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .unwrap()
        })
        .collect();
    for pool in &pools {
        let threads = pool.current_num_threads();
        let mut precisions = vec![Precision::F32];
        if Precision::bf16_available() {
            precisions.push(Precision::Bf16);
        }
        for widths in [&[2, 128, 128, 2][..], &[49, 96, 96, 96, 41]] {
            for &precision in &precisions {
                for spec in [MaskSpec::Last, MaskSpec::All] {
                    let n = count_allocations(pool, widths, spec.clone(), precision);
                    assert_eq!(
                        n, 0,
                        "{threads} threads, {widths:?} {spec:?} {precision}: {n} allocations in 100 steps"
                    );
                }
            }
        }
    }
}
