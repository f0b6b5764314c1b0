//! What every experiment protocol shares: progress callbacks, the parallel map over
//! independent units (a unit is one method on one task, repetition or episode), the
//! statistics over units, and the [`Observer`] that watches chosen units as they run.
//!
//! A protocol splits its work into units that share nothing, runs them with `map_units`
//! (in parallel with the `parallel` feature) and reduces their results in unit order, so
//! its numbers do not depend on the thread count. A log of what happened inside a unit is
//! taken by an [`Observer`] during that same run: the protocol asks it once per unit
//! whether it watches the unit and, if so, hands it every step together with the adapter
//! that took it.

use std::sync::atomic::{AtomicUsize, Ordering};

use smcd_core::Result;

/// A progress callback: `(done, total)` work units, called from worker threads.
pub type Progress<'a> = &'a (dyn Fn(usize, usize) + Sync);

/// A progress callback that does nothing.
pub fn no_progress(_done: usize, _total: usize) {}

/// One unit of a protocol: the `method`-th method of the list the protocol was given, on
/// its `index`-th task, repetition or episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Unit {
    /// Position of the method in the protocol's method list.
    pub method: usize,
    /// The task, repetition or episode.
    pub index: usize,
}

/// Watches chosen units of a protocol while they run (to log them), step by step.
///
/// `Step` is the protocol's record of one step (e.g. [`crate::control::ControlStep`]),
/// `A` the adapter type the protocol runs. Both methods are called from the worker thread
/// that runs the unit; one unit's steps arrive in order, different units' concurrently.
pub trait Observer<Step: ?Sized, A: ?Sized>: Sync {
    /// Whether to watch `unit` (asked once, before the unit runs).
    fn watches(&self, unit: Unit) -> bool;
    /// Step `step` of a watched unit, after `adapter` has taken it.
    fn step(&self, unit: Unit, step: &Step, adapter: &A);
}

/// An observer that watches nothing.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoObserver;

impl<S: ?Sized, A: ?Sized> Observer<S, A> for NoObserver {
    fn watches(&self, _unit: Unit) -> bool {
        false
    }
    fn step(&self, _unit: Unit, _step: &S, _adapter: &A) {}
}

/// Run `f(0..n)` (in parallel with the `parallel` feature), keeping index order, calling
/// `progress` after each unit.
pub(crate) fn map_units<T: Send>(
    n: usize,
    progress: Progress<'_>,
    f: impl Fn(usize) -> Result<T> + Sync,
) -> Result<Vec<T>> {
    let done = AtomicUsize::new(0);
    let unit = |i: usize| {
        let r = f(i);
        progress(done.fetch_add(1, Ordering::Relaxed) + 1, n);
        r
    };
    #[cfg(feature = "parallel")]
    {
        use rayon::prelude::*;
        (0..n).into_par_iter().map(unit).collect()
    }
    #[cfg(not(feature = "parallel"))]
    {
        (0..n).map(unit).collect()
    }
}

/// The upper median of `xs` (sorted in place; 0 for none).
pub(crate) fn median(xs: &mut [f64]) -> f64 {
    xs.sort_by(f64::total_cmp);
    xs.get(xs.len() / 2).copied().unwrap_or(0.0)
}

/// Mean and population standard deviation, summed in order.
pub(crate) fn mean_std(xs: impl Iterator<Item = f64> + Clone) -> (f64, f64) {
    let n = xs.clone().count().max(1) as f64;
    let mean = xs.clone().sum::<f64>() / n;
    let var = xs.map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
    (mean, var.sqrt())
}
