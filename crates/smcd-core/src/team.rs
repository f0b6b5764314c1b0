//! The threads of one filter step, kept together for the whole step.
//!
//! A step alternates short sequential parts (tens of microseconds) with parallel parts. Run
//! as separate rayon regions, each parallel part pays for waking the other workers, which
//! fall asleep after a few microseconds without work; on a virtual machine a wake-up was
//! measured at 60–80 µs, as long as the parallel part itself. A [`Team`] instead joins the
//! pool's other workers once per step: they stay in [`Team::help`], spinning through the
//! sequential parts, and take items of each parallel part ([`Team::run`]) as it is
//! published. A worker that arrives late simply helps with what is left; items go to
//! whichever thread claims them, so results depend only on the items, never on the threads.

use std::marker::PhantomData;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicPtr, AtomicU64, AtomicUsize, Ordering};

type Payload = Box<dyn std::any::Any + Send>;

/// One published parallel part: `work(i)` for the items `i < total`.
struct Job<'a> {
    work: &'a (dyn Fn(usize) + Sync),
}

/// Shared state of the threads of one step.
pub(crate) struct Team {
    /// `generation << 32 | next unclaimed item` of the current part.
    ticket: AtomicU64,
    total: AtomicUsize,
    done: AtomicUsize,
    job: AtomicPtr<Job<'static>>,
    finished: AtomicBool,
    /// The driver's count of published parts.
    generation: AtomicU64,
    panic: Mutex<Option<Payload>>,
}

/// Spins before a waiting thread starts yielding its core (about 100 µs).
const SPINS_BEFORE_YIELD: u32 = 1 << 14;

impl Team {
    fn new() -> Self {
        Team {
            ticket: AtomicU64::new(0),
            total: AtomicUsize::new(0),
            done: AtomicUsize::new(0),
            job: AtomicPtr::new(std::ptr::null_mut()),
            finished: AtomicBool::new(false),
            generation: AtomicU64::new(0),
            panic: Mutex::new(None),
        }
    }

    /// Run `work(i)` for every `i < n` on the team, returning once all are done.
    pub(crate) fn run(&self, n: usize, work: &(dyn Fn(usize) + Sync)) {
        if n == 0 {
            return;
        }
        let job = Job { work };
        // SAFETY (lifetime): helpers dereference the job only after claiming an item of
        // this generation, and this call returns only when every claimed item is done.
        let ptr = &job as *const Job<'_> as *mut Job<'static>;
        let generation = self.generation.fetch_add(1, Ordering::Relaxed) + 1;
        // Close the ticket before touching the job: a helper that read the previous
        // ticket (with the new job and total) must fail its claim, not run an item of
        // the new part that the fresh ticket would hand out again.
        self.ticket
            .store(generation << 32 | u64::from(u32::MAX), Ordering::Relaxed);
        self.job.store(ptr, Ordering::Release);
        self.total.store(n, Ordering::Release);
        self.done.store(0, Ordering::Relaxed);
        self.ticket.store(generation << 32, Ordering::Release);
        while self.claim_and_run(generation) {}
        let mut spins = 0u32;
        while self.done.load(Ordering::Acquire) < n {
            wait(&mut spins);
        }
        if let Some(payload) = self.panic.lock().unwrap_or_else(|e| e.into_inner()).take() {
            std::panic::resume_unwind(payload);
        }
    }

    /// Claim and run one item of the current part; false when there is none to claim.
    /// `only` restricts claims to one generation (the driver's own part).
    fn claim_and_run(&self, only: u64) -> bool {
        let t = self.ticket.load(Ordering::Acquire);
        let (generation, item) = (t >> 32, (t & u64::from(u32::MAX)) as usize);
        if generation == 0 || (only != 0 && generation != only) {
            return false;
        }
        // Both were written before the ticket was published, and are rewritten only after
        // the ticket is closed; if either was rewritten since the ticket load above, the
        // claim below fails (acquiring them orders that closing store before the claim).
        let total = self.total.load(Ordering::Acquire);
        let job = self.job.load(Ordering::Acquire);
        if item >= total {
            return false;
        }
        if self
            .ticket
            .compare_exchange(t, t + 1, Ordering::AcqRel, Ordering::Acquire)
            .is_err()
        {
            return true;
        }
        // SAFETY: the claim succeeded, so the part is still running and its job alive.
        let work = unsafe { (*job).work };
        let outer = IN_ITEM.replace(true);
        if let Err(payload) = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| work(item)))
        {
            *self.panic.lock().unwrap_or_else(|e| e.into_inner()) = Some(payload);
        }
        IN_ITEM.set(outer);
        self.done.fetch_add(1, Ordering::Release);
        true
    }

    /// A helper's loop: take items of each part as it appears, until the driver finishes.
    #[cfg_attr(not(feature = "parallel"), allow(dead_code))]
    fn help(&self) {
        let mut spins = 0u32;
        while !self.finished.load(Ordering::Acquire) {
            if self.claim_and_run(0) {
                spins = 0;
            } else {
                wait(&mut spins);
            }
        }
    }
}

thread_local! {
    /// Whether this thread is running an item of a team's part.
    static IN_ITEM: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Whether the calling thread is inside an item of a [`Team::run`]. Such an item must not
/// hand work to rayon: the team's other threads spin in [`Team::help`] and take no rayon
/// jobs, so the work would run on this thread anyway, or, from a thread outside the pool,
/// wait for a worker that is serving the team.
#[cfg_attr(not(feature = "parallel"), allow(dead_code))]
pub(crate) fn in_team_item() -> bool {
    IN_ITEM.get()
}

/// Per-thread buffers: one for each thread of the current pool, and one for a caller
/// outside it (see [`lock_slot`]).
pub(crate) fn slot_count() -> usize {
    #[cfg(feature = "parallel")]
    return rayon::current_num_threads().max(1) + 1;
    #[cfg(not(feature = "parallel"))]
    1
}

/// This thread's buffer among `slots` (the last one for a thread outside the pool). A
/// thread runs one item at a time and items never call back into rayon, so its slot is
/// free; poisoning only follows a panic (a bug).
pub(crate) fn lock_slot<T>(slots: &[Mutex<T>]) -> std::sync::MutexGuard<'_, T> {
    #[cfg(feature = "parallel")]
    let i = rayon::current_thread_index().unwrap_or(slots.len() - 1) % slots.len();
    #[cfg(not(feature = "parallel"))]
    let i = 0;
    slots[i].lock().unwrap_or_else(|e| e.into_inner())
}

fn wait(spins: &mut u32) {
    if *spins < SPINS_BEFORE_YIELD {
        *spins += 1;
        std::hint::spin_loop();
    } else {
        std::thread::yield_now();
    }
}

/// Sets `finished` when the driver returns or unwinds, so helpers never spin forever.
struct FinishOnDrop<'a>(&'a Team);

impl Drop for FinishOnDrop<'_> {
    fn drop(&mut self) {
        self.0.finished.store(true, Ordering::Release);
    }
}

/// Run `driver` with a team made of the calling worker and the other workers of the
/// current rayon pool (none without the `parallel` feature). Allocates nothing.
pub(crate) fn with_team<R: Send>(driver: impl FnOnce(&Team) -> R + Send) -> R {
    let team = Team::new();
    #[cfg(feature = "parallel")]
    let helpers = rayon::current_num_threads().saturating_sub(1);
    #[cfg(not(feature = "parallel"))]
    let helpers = 0;
    join_helpers(&team, helpers, driver)
}

/// Run `driver` with a team of this thread and the pool's workers: [`with_team`] inside
/// a pool, [`with_external_team`] outside one (when the pool has more than one thread),
/// else a team of this thread alone.
pub(crate) fn run_team<R: Send>(driver: impl FnOnce(&Team) -> R + Send) -> R {
    #[cfg(feature = "parallel")]
    if rayon::current_thread_index().is_none() && rayon::current_num_threads() > 1 {
        return with_external_team(driver);
    }
    with_team(driver)
}

fn join_helpers<R: Send>(team: &Team, k: usize, driver: impl FnOnce(&Team) -> R + Send) -> R {
    if k == 0 {
        let _finish = FinishOnDrop(team);
        return driver(team);
    }
    #[cfg(feature = "parallel")]
    {
        rayon::join(|| join_helpers(team, k - 1, driver), || team.help()).0
    }
    #[cfg(not(feature = "parallel"))]
    unreachable!("no helpers without the parallel feature")
}

/// How a parallel part runs, chosen by the caller and passed in (as faer's `Par`): in
/// order on this thread, over rayon's current pool, or on the step's [`Team`].
#[derive(Clone, Copy)]
pub(crate) enum Threads<'t> {
    /// In order on this thread.
    Seq,
    /// Over rayon's current pool (in order without the `parallel` feature).
    Pool,
    /// On a team whose threads are already awake.
    Team(&'t Team),
}

impl<'t> Threads<'t> {
    /// The team when there is one, else rayon's pool.
    pub(crate) fn team_or_pool(team: Option<&'t Team>) -> Self {
        team.map_or(Threads::Pool, Threads::Team)
    }

    /// [`Threads::Seq`] in place of [`Threads::Pool`] unless the work is `large`: waking
    /// rayon's sleeping workers costs tens of µs. A team's threads are awake, so a team
    /// stays.
    pub(crate) fn pool_only_if(self, large: bool) -> Self {
        match self {
            Threads::Pool if !large => Threads::Seq,
            other => other,
        }
    }
}

/// Run `work(i)` for every `i < n`, each exactly once, as `threads` says.
fn run_items(threads: Threads<'_>, n: usize, work: &(dyn Fn(usize) + Sync)) {
    match threads {
        Threads::Team(team) => team.run(n, work),
        #[cfg(feature = "parallel")]
        Threads::Pool if n > 1 => {
            use rayon::prelude::*;
            (0..n).into_par_iter().for_each(work);
        }
        _ => (0..n).for_each(work),
    }
}

/// A mutable slice cut into consecutive chunks of `len` elements (the last one may be
/// shorter), for [`for_each_chunk_mut`]. Made by [`chunks_mut`].
pub(crate) struct ChunksMut<'a, T> {
    ptr: *mut T,
    total: usize,
    len: usize,
    _slice: PhantomData<&'a mut [T]>,
}

// SAFETY: the slice is borrowed mutably for `'a` and only reached through `chunk`, which
// `for_each_chunk_mut` calls once per index (so no two live chunks overlap); `T: Send`
// lets a chunk be written on another thread.
unsafe impl<T: Send> Sync for ChunksMut<'_, T> {}

/// `slice` in chunks of `len` elements for [`for_each_chunk_mut`].
pub(crate) fn chunks_mut<T>(slice: &mut [T], len: usize) -> ChunksMut<'_, T> {
    assert!(len > 0, "chunks of zero elements");
    ChunksMut {
        ptr: slice.as_mut_ptr(),
        total: slice.len(),
        len,
        _slice: PhantomData,
    }
}

/// The start and length of piece `i` of `total` elements cut into pieces of `len` (the
/// last one may be shorter); panics past the end.
fn piece(i: usize, len: usize, total: usize, what: &str) -> (usize, usize) {
    let start = i * len;
    assert!(
        start < total,
        "{what} {i} of {total} elements in pieces of {len}"
    );
    (start, len.min(total - start))
}

/// Slices cut into the same number of chunks: one [`ChunksMut`] or a tuple of them.
pub(crate) trait Chunked: Sync {
    /// What item `i` receives: chunk `i` of each slice.
    type Chunk;
    /// The number of chunks (the same for every slice, or a panic).
    fn count(&self) -> usize;
    /// Chunk `i`; panics when `i` is not below [`Chunked::count`].
    ///
    /// # Safety
    /// No other chunk `i` of the same value may be alive.
    unsafe fn chunk(&self, i: usize) -> Self::Chunk;
}

impl<'a, T: Send> Chunked for ChunksMut<'a, T> {
    type Chunk = &'a mut [T];

    fn count(&self) -> usize {
        self.total.div_ceil(self.len)
    }

    unsafe fn chunk(&self, i: usize) -> &'a mut [T] {
        let (start, len) = piece(i, self.len, self.total, "chunk");
        // SAFETY: in bounds by the assertion; exclusive by the caller's contract (chunks
        // of distinct indices do not overlap).
        unsafe { std::slice::from_raw_parts_mut(self.ptr.add(start), len) }
    }
}

/// A mutable slice of rows of `row_len` elements cut across them, for
/// [`for_each_chunk_mut`]: item `b` gets elements `b·width .. min((b + 1)·width, row_len)`
/// of every row (a [`ColumnBlock`]). Made by [`column_blocks_mut`].
pub(crate) struct ColumnBlocksMut<'a, T> {
    ptr: *mut T,
    rows: usize,
    row_len: usize,
    width: usize,
    _slice: PhantomData<&'a mut [T]>,
}

// SAFETY: as for `ChunksMut`: the slice is borrowed mutably for `'a` and only reached
// through `chunk`, once per index; distinct indices' column ranges are disjoint in every
// row, so no two live blocks overlap.
unsafe impl<T: Send> Sync for ColumnBlocksMut<'_, T> {}

/// `slice`, whole rows of `row_len` elements, in blocks of `width` columns for
/// [`for_each_chunk_mut`].
pub(crate) fn column_blocks_mut<T>(
    slice: &mut [T],
    row_len: usize,
    width: usize,
) -> ColumnBlocksMut<'_, T> {
    assert!(
        row_len > 0 && width > 0,
        "blocks of {width} columns of rows of {row_len}"
    );
    assert!(
        slice.len().is_multiple_of(row_len),
        "a slice of {} is not whole rows of {row_len}",
        slice.len()
    );
    ColumnBlocksMut {
        ptr: slice.as_mut_ptr(),
        rows: slice.len() / row_len,
        row_len,
        width,
        _slice: PhantomData,
    }
}

/// One item's columns of every row of a [`ColumnBlocksMut`].
pub(crate) struct ColumnBlock<'a, T> {
    ptr: *mut T,
    rows: usize,
    row_len: usize,
    start: usize,
    len: usize,
    _slice: PhantomData<&'a mut [T]>,
}

impl<T> ColumnBlock<'_, T> {
    /// The block's columns.
    pub(crate) fn columns(&self) -> std::ops::Range<usize> {
        self.start..self.start + self.len
    }

    /// Number of rows.
    pub(crate) fn rows(&self) -> usize {
        self.rows
    }

    /// Row `src`'s elements in the block's columns to read, and row `dst`'s to write
    /// (two distinct rows).
    pub(crate) fn rows_pair(&mut self, src: usize, dst: usize) -> (&[T], &mut [T]) {
        assert!(
            src != dst && src < self.rows && dst < self.rows,
            "rows {src} and {dst} of {}",
            self.rows
        );
        // SAFETY: both in bounds, as in `row`; distinct rows do not overlap, and `&mut
        // self` keeps no other row borrowed.
        unsafe {
            (
                std::slice::from_raw_parts(self.ptr.add(src * self.row_len + self.start), self.len),
                std::slice::from_raw_parts_mut(
                    self.ptr.add(dst * self.row_len + self.start),
                    self.len,
                ),
            )
        }
    }

    /// Row `r`'s elements in the block's columns.
    pub(crate) fn row(&mut self, r: usize) -> &mut [T] {
        assert!(r < self.rows, "row {r} of {}", self.rows);
        // SAFETY: in bounds (`r < rows`, `start + len <= row_len`); the block's columns
        // belong to this block alone, and `&mut self` keeps one row borrowed at a time.
        unsafe {
            std::slice::from_raw_parts_mut(self.ptr.add(r * self.row_len + self.start), self.len)
        }
    }
}

impl<'a, T: Send> Chunked for ColumnBlocksMut<'a, T> {
    type Chunk = ColumnBlock<'a, T>;

    fn count(&self) -> usize {
        self.row_len.div_ceil(self.width)
    }

    unsafe fn chunk(&self, i: usize) -> ColumnBlock<'a, T> {
        let (start, len) = piece(i, self.width, self.row_len, "block");
        ColumnBlock {
            ptr: self.ptr,
            rows: self.rows,
            row_len: self.row_len,
            start,
            len,
            _slice: PhantomData,
        }
    }
}

macro_rules! chunked_tuple {
    ($($name:ident $index:tt),+) => {
        impl<$($name: Chunked),+> Chunked for ($($name,)+) {
            type Chunk = ($($name::Chunk,)+);

            fn count(&self) -> usize {
                let counts = [$(self.$index.count()),+];
                assert!(
                    counts.iter().all(|&c| c == counts[0]),
                    "slices cut into different numbers of chunks: {counts:?}"
                );
                counts[0]
            }

            unsafe fn chunk(&self, i: usize) -> Self::Chunk {
                // SAFETY: the caller's contract, passed on to each slice.
                unsafe { ($(self.$index.chunk(i),)+) }
            }
        }
    };
}

chunked_tuple!(A 0, B 1);
chunked_tuple!(A 0, B 1, C 2);
chunked_tuple!(A 0, B 1, C 2, D 3);
chunked_tuple!(A 0, B 1, C 2, D 3, E 4, F 5);

/// Run `work(i, chunk i of every slice)` for each chunk as `threads` says: the one way the
/// crate writes disjoint parts of its buffers in parallel. Every slice must be cut into
/// the same number of chunks (a panic otherwise, before any work), and each item gets its
/// own `&mut` chunks.
pub(crate) fn for_each_chunk_mut<C: Chunked>(
    threads: Threads<'_>,
    chunks: C,
    work: impl Fn(usize, C::Chunk) + Sync,
) {
    let n = chunks.count();
    run_items(threads, n, &|i| {
        // SAFETY: `run_items` runs each `i < n` exactly once (for a team, the claim on
        // its ticket; `each_item_runs_exactly_once` stresses it), so chunk `i` is handed
        // out once.
        work(i, unsafe { chunks.chunk(i) })
    });
}

/// [`for_each_chunk_mut`] with one more item, `also`, after the chunks': work that needs
/// none of them (and none of it them) runs in the same parallel part, on whichever thread
/// claims it, instead of alone on the calling thread before or after the part.
pub(crate) fn for_each_chunk_mut_also<C: Chunked>(
    threads: Threads<'_>,
    chunks: C,
    work: impl Fn(usize, C::Chunk) + Sync,
    also: impl FnOnce() + Send,
) {
    let n = chunks.count();
    let also = Mutex::new(Some(also));
    run_items(threads, n + 1, &|i| {
        if i == n {
            // Item `n` runs once, so the closure is there to take.
            let f = also.lock().unwrap_or_else(|e| e.into_inner()).take();
            if let Some(f) = f {
                f();
            }
            return;
        }
        // SAFETY: as in `for_each_chunk_mut`: each `i < n` runs exactly once.
        work(i, unsafe { chunks.chunk(i) })
    });
}

#[cfg(all(test, feature = "parallel"))]
mod tests {
    use super::*;

    /// Every item of every part runs exactly once, whatever the threads do: 8 workers on a
    /// machine with fewer cores (so helpers are descheduled mid-claim), 20 000 parts of
    /// varying size back to back.
    #[test]
    fn each_item_runs_exactly_once() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(8)
            .build()
            .unwrap();
        pool.install(|| {
            let counts: Vec<AtomicUsize> = (0..64).map(|_| AtomicUsize::new(0)).collect();
            with_team(|team| {
                for part in 0..20_000usize {
                    let n = 1 + part % 64;
                    team.run(n, &|i| {
                        counts[i].fetch_add(1, Ordering::Relaxed);
                    });
                    for (i, c) in counts.iter().enumerate() {
                        let seen = c.swap(0, Ordering::Relaxed);
                        assert_eq!(seen, usize::from(i < n), "part {part}, item {i}");
                    }
                }
            });
        });
    }

    /// The extra item of [`for_each_chunk_mut_also`] runs once, beside every chunk once,
    /// in order, over rayon's pool and on a team of 8 workers over fewer cores.
    #[test]
    fn the_extra_item_runs_once_beside_the_chunks() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(8)
            .build()
            .unwrap();
        pool.install(|| {
            let check = |threads: Threads<'_>, part: usize| {
                let len = 1 + part % 50;
                let mut v = vec![0u32; len * 3];
                let mut extra = 0u32;
                for_each_chunk_mut_also(
                    threads,
                    chunks_mut(&mut v, 3),
                    |i, c| c.iter_mut().for_each(|x| *x += i as u32 + 1),
                    || extra += 1,
                );
                assert_eq!(extra, 1, "part {part}");
                for (j, &x) in v.iter().enumerate() {
                    assert_eq!(x, (j / 3) as u32 + 1, "part {part}, element {j}");
                }
            };
            for part in 0..200 {
                check(Threads::Seq, part);
                check(Threads::Pool, part);
            }
            with_team(|team| {
                for part in 0..5000 {
                    check(Threads::Team(team), part);
                }
            });
        });
    }

    #[test]
    fn a_panicking_item_reaches_the_driver() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        let r = pool.install(|| {
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                with_team(|team| team.run(16, &|i| assert_ne!(i, 7, "item seven")))
            }))
        });
        assert!(r.is_err());
    }

    /// On a team of 8 threads, every element of every slice is written by the item of its
    /// chunk, exactly once, the last chunks shorter.
    #[test]
    fn chunks_cover_every_element_once() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(8)
            .build()
            .unwrap();
        let (mut a, mut b) = (vec![0u32; 1000], vec![0u8; 250]);
        pool.install(|| {
            with_team(|team| {
                for_each_chunk_mut(
                    Threads::Team(team),
                    (chunks_mut(&mut a, 64), chunks_mut(&mut b, 16)),
                    |c, (a, b)| {
                        assert_eq!(
                            (a.len(), b.len()),
                            if c == 15 { (40, 10) } else { (64, 16) }
                        );
                        a.iter_mut().for_each(|v| *v += c as u32 + 1);
                        b.iter_mut().for_each(|v| *v += 1);
                    },
                )
            })
        });
        assert!(a.iter().enumerate().all(|(i, &v)| v == (i / 64) as u32 + 1));
        assert!(b.iter().all(|&v| v == 1));
    }

    /// On a team of 8 threads, every element of rows of 100 cut into blocks of 32 columns
    /// (the last of 4) is written once, by the item of its block; a ragged slice panics.
    #[test]
    fn column_blocks_cover_every_element_once() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(8)
            .build()
            .unwrap();
        let mut a = vec![0u32; 100 * 37];
        pool.install(|| {
            with_team(|team| {
                for_each_chunk_mut(
                    Threads::Team(team),
                    column_blocks_mut(&mut a, 100, 32),
                    |b, mut block| {
                        assert_eq!(block.rows(), 37);
                        let cols = block.columns();
                        for r in 0..block.rows() {
                            for (c, v) in cols.clone().zip(block.row(r).iter_mut()) {
                                *v += (b * 1000 + c) as u32 + 1;
                            }
                        }
                    },
                )
            })
        });
        for (i, &v) in a.iter().enumerate() {
            let c = i % 100;
            assert_eq!(v, ((c / 32) * 1000 + c) as u32 + 1, "element {i}");
        }
        // A pair of rows: row 3's block read, row 5's written.
        let blocks = column_blocks_mut(&mut a, 100, 32);
        // SAFETY: the only live block of index 1.
        let mut block = unsafe { blocks.chunk(1) };
        let (src, dst) = block.rows_pair(3, 5);
        let src = src.to_vec();
        dst.copy_from_slice(&src);
        assert_eq!(&a[500 + 32..500 + 64], &a[300 + 32..300 + 64]);
        let ragged = std::panic::catch_unwind(|| {
            let mut v = vec![0u8; 250];
            column_blocks_mut(&mut v, 100, 32).count()
        });
        assert!(ragged.is_err());
    }
}

/// [`with_team`] for a caller outside any rayon pool (a plain thread, Python): the caller
/// itself drives, and a *server* job on the global pool helps.
///
/// Handing the whole step to a pool worker (`rayon::scope`) costs a worker's wake-up and
/// then the caller's, per step (tens of µs here). Instead the first call spawns a server
/// job that spins waiting for published teams and helps each; it keeps waiting for
/// [`SERVER_IDLE`] after a team finishes, so a loop of steps is served without any
/// wake-up. The caller drives on its own thread, so only one pool worker is used (the
/// other workers stay free for anything else). One caller is served at a time (others
/// wait their turn); a call after the server has retired spawns it again (one small
/// allocation).
#[cfg(feature = "parallel")]
pub(crate) fn with_external_team<R>(driver: impl FnOnce(&Team) -> R) -> R {
    use std::sync::atomic::AtomicBool as Flag;
    use std::time::Instant;

    /// The team being served (null when none), and a count of publications.
    static PUBLISHED: AtomicPtr<Team> = AtomicPtr::new(std::ptr::null_mut());
    static GENERATION: AtomicU64 = AtomicU64::new(0);
    /// Whether a server job is alive.
    static SERVER: Flag = Flag::new(false);
    /// Servers inside a published team's `help`.
    static ACTIVE: AtomicUsize = AtomicUsize::new(0);
    static CALLERS: Mutex<()> = Mutex::new(());

    fn serve() {
        let mut served = 0u64;
        let mut idle_since = Instant::now();
        let mut spins = 0u32;
        loop {
            let generation = GENERATION.load(Ordering::SeqCst);
            let team = PUBLISHED.load(Ordering::SeqCst);
            if !team.is_null() && generation != served {
                ACTIVE.fetch_add(1, Ordering::SeqCst);
                // Still the same publication? Then the caller waits for ACTIVE to drop
                // before its team goes away.
                if PUBLISHED.load(Ordering::SeqCst) == team
                    && GENERATION.load(Ordering::SeqCst) == generation
                {
                    // SAFETY: published and counted in ACTIVE, so the team is alive.
                    unsafe { (*team).help() };
                }
                ACTIVE.fetch_sub(1, Ordering::SeqCst);
                served = generation;
                idle_since = Instant::now();
                spins = 0;
                continue;
            }
            // Between teams, the server also runs the pool's other jobs (the parallel parts
            // of a Jacobian or prediction the caller asks for after a step), which would
            // otherwise find one of the pool's workers busy spinning here.
            if spins.is_multiple_of(64) && rayon::yield_now() == Some(rayon::Yield::Executed) {
                continue;
            }
            if idle_since.elapsed() > SERVER_IDLE {
                SERVER.store(false, Ordering::SeqCst);
                // A caller that published after the check above and found the server
                // alive did not spawn one: take the work back if so.
                if PUBLISHED.load(Ordering::SeqCst).is_null() || SERVER.swap(true, Ordering::SeqCst)
                {
                    return;
                }
                idle_since = Instant::now();
                continue;
            }
            wait(&mut spins);
        }
    }

    let _turn = CALLERS.lock().unwrap_or_else(|e| e.into_inner());
    let team = Team::new();
    PUBLISHED.store(&team as *const Team as *mut Team, Ordering::SeqCst);
    GENERATION.fetch_add(1, Ordering::SeqCst);
    if !SERVER.swap(true, Ordering::SeqCst) {
        rayon::spawn(serve);
    }
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| driver(&team)));
    team.finished.store(true, Ordering::Release);
    PUBLISHED.store(std::ptr::null_mut(), Ordering::SeqCst);
    let mut spins = 0u32;
    while ACTIVE.load(Ordering::SeqCst) != 0 {
        wait(&mut spins);
    }
    match result {
        Ok(r) => r,
        Err(payload) => std::panic::resume_unwind(payload),
    }
}

/// How long the server of [`with_external_team`] waits for the next team before retiring.
#[cfg(feature = "parallel")]
const SERVER_IDLE: std::time::Duration = std::time::Duration::from_millis(2);

#[cfg(test)]
mod chunk_tests {
    use super::*;

    #[test]
    fn chunks_in_order_without_threads() {
        let mut v = vec![0usize; 10];
        for_each_chunk_mut(Threads::Seq, chunks_mut(&mut v, 4), |c, chunk| {
            chunk.fill(c + 1);
        });
        assert_eq!(v, [1, 1, 1, 1, 2, 2, 2, 2, 3, 3]);
    }

    #[test]
    #[should_panic(expected = "different numbers of chunks: [3, 2]")]
    fn slices_with_different_chunk_counts_panic() {
        let (mut a, mut b) = (vec![0u8; 10], vec![0u8; 10]);
        for_each_chunk_mut(
            Threads::Seq,
            (chunks_mut(&mut a, 4), chunks_mut(&mut b, 5)),
            |_, _| {},
        );
    }

    #[test]
    #[should_panic(expected = "chunk 3 of 10 elements in pieces of 4")]
    fn a_chunk_past_the_end_panics() {
        let mut v = vec![0u8; 10];
        let chunks = chunks_mut(&mut v, 4);
        // SAFETY: no other chunk is alive.
        let _ = unsafe { chunks.chunk(3) };
    }
}
