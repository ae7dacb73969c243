//! Parallel passes over the packed arrays with results that do not depend
//! on the number of threads.
//!
//! Work is cut into fixed items by the caller (a kernel chunk, a range of
//! cells); this module only decides which thread runs which items, on a
//! [`Team`] of threads that spin between passes. Results come back in item
//! order, so any reduction the caller does over them is the same for one
//! thread or many.

use std::any::Any;
use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex, TryLockError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Cells per item of the O(N) passes (packing rods, checks, updates).
pub const PASS_CHUNK: usize = 2048;

/// How long an idle worker spins for the next pass before it sleeps. The
/// passes of a step follow each other within microseconds to a fraction of
/// a millisecond; waking a sleeping thread costs 20–45 µs on a 2-vCPU
/// virtual machine, as much as a light pass over 25,000 cells.
const SPIN: Duration = Duration::from_millis(2);

/// The bits of [`Shared::state`]: the job's number above bit 32, then
/// whether it is closed to newcomers, then how many workers have joined it
/// (those that left included, so a job takes no more than it asked for in
/// all, however soon its first workers leave).
const EPOCH_SHIFT: u32 = 32;
const CLOSED: u64 = 1 << 31;
const JOINED: u64 = CLOSED - 1;

/// A job as the workers see it: the caller's closure, its lifetime erased.
/// [`Team::run`] keeps the closure alive until every worker that joined has left it.
#[derive(Clone, Copy)]
struct Job(*const (dyn Fn(usize) + Sync + 'static));

// SAFETY: the pointee is `Sync`, and it outlives every use (see `Job`).
unsafe impl Send for Job {}

struct Shared {
    state: AtomicU64,
    /// Most workers the open job takes (see [`Team::run`]).
    wanted: AtomicU64,
    /// Workers that have left the job, which the caller waits for.
    left: AtomicU64,
    job: Mutex<Option<Job>>,
    sleepers: AtomicUsize,
    sleep: Mutex<()>,
    wake: Condvar,
    shutdown: AtomicBool,
    panic: Mutex<Option<Box<dyn Any + Send>>>,
}

/// A fixed team of worker threads that run one pass at a time with the
/// calling thread.
///
/// Between passes the workers spin for a while (`SPIN`) instead of
/// sleeping, so handing a pass over costs about a microsecond instead of a
/// thread wake-up. bevy_tasks' `TaskPool::scope` cost 20–45 µs per pass on
/// the 2-vCPU machine, and two halves of 34 µs of work took 105 µs in it
/// against 35 µs here (BENCHMARKS.md, "Session 9").
///
/// A pass is open to workers until the caller has run out of work: a
/// worker that wakes late (descheduled on a shared machine) finds it closed
/// and is not waited for.
pub struct Team {
    shared: Arc<Shared>,
    workers: Vec<JoinHandle<()>>,
    caller: Mutex<()>,
}

impl Team {
    /// A team of `threads` threads in all: the caller and `threads − 1`
    /// workers.
    pub fn new(threads: usize) -> Self {
        let shared = Arc::new(Shared {
            state: AtomicU64::new(CLOSED),
            wanted: AtomicU64::new(0),
            left: AtomicU64::new(0),
            job: Mutex::new(None),
            sleepers: AtomicUsize::new(0),
            sleep: Mutex::new(()),
            wake: Condvar::new(),
            shutdown: AtomicBool::new(false),
            panic: Mutex::new(None),
        });
        let workers = (1..threads.max(1))
            .map(|k| {
                let shared = Arc::clone(&shared);
                std::thread::Builder::new()
                    .name(format!("colony-worker-{k}"))
                    .spawn(move || work(&shared, k))
                    .expect("start a worker thread")
            })
            .collect();
        Self {
            shared,
            workers,
            caller: Mutex::new(()),
        }
    }

    /// Threads in the team, the caller included.
    pub fn threads(&self) -> usize {
        self.workers.len() + 1
    }

    /// Run `f` on the calling thread and on at most `helpers` workers that
    /// join before the caller's `f` returns; return once no worker is
    /// inside `f`. Each call of `f` is given its thread's place in the team:
    /// 0 for the caller, `k` for worker `k` (`1..threads()`), the same for
    /// every pass, so a pass can give each thread the part of the data it
    /// had the pass before. `f` shares its work out itself (see
    /// [`map_items`]): a pass of `k` work items has no use for more than
    /// `k − 1` helpers, and on a machine with many cores the others would
    /// only contend for the items. A panic in any thread's `f` is resumed here. A nested or
    /// concurrent call runs `f` on the calling thread alone.
    pub fn run(&self, helpers: usize, f: &(dyn Fn(usize) + Sync)) {
        if helpers == 0 {
            return f(0);
        }
        let _caller = match self.caller.try_lock() {
            Ok(guard) => guard,
            Err(TryLockError::Poisoned(e)) => e.into_inner(),
            Err(TryLockError::WouldBlock) => return f(0),
        };
        let shared = &*self.shared;
        // SAFETY: only the lifetime changes; the workers call the closure
        // only between joining this job and leaving it, and this function
        // waits for every worker that joined to leave before it returns or
        // unwinds.
        let job = unsafe {
            std::mem::transmute::<
                *const (dyn Fn(usize) + Sync + '_),
                *const (dyn Fn(usize) + Sync + 'static),
            >(f)
        };
        *lock(&shared.job) = Some(Job(job));
        shared
            .wanted
            .store(helpers.min(JOINED as usize) as u64, Ordering::Relaxed);
        // No worker is in a job now: the last call waited for all of them.
        shared.left.store(0, Ordering::Relaxed);
        let epoch = (shared.state.load(Ordering::Acquire) >> EPOCH_SHIFT).wrapping_add(1);
        shared.state.store(epoch << EPOCH_SHIFT, Ordering::SeqCst);
        if shared.sleepers.load(Ordering::SeqCst) > 0 {
            let _sleep = lock(&shared.sleep);
            shared.wake.notify_all();
        }
        let mine = catch_unwind(AssertUnwindSafe(|| f(0)));
        // Closed, no worker can join, so those that joined are all there are.
        let joined = shared.state.fetch_or(CLOSED, Ordering::AcqRel) & JOINED;
        let mut spins = 0u32;
        while shared.left.load(Ordering::Acquire) < joined {
            spins = spins.wrapping_add(1);
            if spins.is_multiple_of(1024) {
                std::thread::yield_now();
            } else {
                std::hint::spin_loop();
            }
        }
        *lock(&shared.job) = None;
        if let Some(panic) = lock(&shared.panic).take() {
            resume_unwind(panic);
        }
        if let Err(panic) = mine {
            resume_unwind(panic);
        }
    }
}

impl Drop for Team {
    fn drop(&mut self) {
        self.shared.shutdown.store(true, Ordering::SeqCst);
        {
            let _sleep = lock(&self.shared.sleep);
            self.shared.wake.notify_all();
        }
        for worker in self.workers.drain(..) {
            let _ = worker.join();
        }
    }
}

/// The mutex's data, whether or not a panicking thread poisoned it (every
/// use here leaves the data consistent).
fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// A worker's life (worker `me` of the team): join each job while it is
/// open, spin between jobs, sleep after [`SPIN`] without one.
fn work(shared: &Shared, me: usize) {
    // The team starts at job 0, closed; a worker that starts late must not
    // take a job posted before it ran for one it has seen.
    let mut seen = 0;
    let mut idle_since = Instant::now();
    let mut spins = 0u32;
    loop {
        if shared.shutdown.load(Ordering::Acquire) {
            return;
        }
        let state = shared.state.load(Ordering::Acquire);
        let epoch = state >> EPOCH_SHIFT;
        if epoch != seen {
            if state & CLOSED != 0 || state & JOINED >= shared.wanted.load(Ordering::Relaxed) {
                seen = epoch;
                continue;
            }
            if shared
                .state
                .compare_exchange_weak(state, state + 1, Ordering::AcqRel, Ordering::Acquire)
                .is_err()
            {
                continue;
            }
            seen = epoch;
            let job = lock(&shared.job).expect("an open job has a closure");
            // SAFETY: see `Job` and `Team::run`: the caller waits for this
            // worker to leave before the closure goes.
            let outcome = catch_unwind(AssertUnwindSafe(|| unsafe { (*job.0)(me) }));
            if let Err(panic) = outcome {
                lock(&shared.panic).get_or_insert(panic);
            }
            shared.left.fetch_add(1, Ordering::AcqRel);
            idle_since = Instant::now();
            spins = 0;
            continue;
        }
        spins = spins.wrapping_add(1);
        if !spins.is_multiple_of(64) {
            std::hint::spin_loop();
            continue;
        }
        if idle_since.elapsed() < SPIN {
            if spins.is_multiple_of(4096) {
                std::thread::yield_now();
            }
            continue;
        }
        let mut guard = lock(&shared.sleep);
        shared.sleepers.fetch_add(1, Ordering::SeqCst);
        while shared.state.load(Ordering::SeqCst) >> EPOCH_SHIFT == seen
            && !shared.shutdown.load(Ordering::SeqCst)
        {
            guard = shared.wake.wait(guard).unwrap_or_else(|e| e.into_inner());
        }
        shared.sleepers.fetch_sub(1, Ordering::SeqCst);
        drop(guard);
        idle_since = Instant::now();
    }
}

/// `f` of every item, in item order: on `team`'s threads (the calling
/// thread included) when given and there is more than one item, else here.
///
/// The items are cut into one contiguous range per thread, and each thread
/// starts on its own range (the same one every pass, so the cells it had
/// last pass are still in its core's cache), taking items one at a time
/// from the front. A thread that finishes its range takes items from the
/// backs of the others' (all but the last, which is left to a thread
/// that has started on its range: see `Range::take`), so a thread that
/// the machine descheduled holds up at most two items. Each item's result
/// is its own, so any reduction the caller does over them is the same for
/// one thread or many.
pub fn map_items<T: Send, R: Send>(
    team: Option<&Team>,
    items: impl IntoIterator<Item = T>,
    f: impl Fn(T) -> R + Sync,
) -> Vec<R> {
    let items: Vec<T> = items.into_iter().collect();
    let Some(team) = team.filter(|t| t.threads() > 1 && items.len() > 1) else {
        return items.into_iter().map(f).collect();
    };
    let n = items.len();
    let parts = team.threads().min(n);
    let ranges: Vec<Range> = (0..parts)
        .map(|r| Range::new(r * n / parts, (r + 1) * n / parts))
        .collect();
    let inputs: Vec<Mutex<Option<T>>> = items.into_iter().map(|t| Mutex::new(Some(t))).collect();
    let outputs: Vec<Mutex<Option<R>>> = (0..n).map(|_| Mutex::new(None)).collect();
    team.run(parts - 1, &|me| {
        let home = me % parts;
        for r in (home..parts).chain(0..home) {
            while let Some(i) = ranges[r].take(r == home) {
                let item = lock(&inputs[i]).take().expect("each item is taken once");
                let result = f(item);
                *lock(&outputs[i]) = Some(result);
            }
        }
    });
    outputs
        .into_iter()
        .map(|m| {
            m.into_inner()
                .unwrap_or_else(|e| e.into_inner())
                .expect("every item ran")
        })
        .collect()
}

/// The items of one thread's range not yet taken, `front..back`, taken
/// from the front by the thread it belongs to and from the back by the
/// others. On a cache line of its own.
#[repr(align(64))]
struct Range {
    /// `back << 32 | front`.
    bounds: AtomicU64,
    /// The range's first item.
    first: u64,
}

impl Range {
    fn new(front: usize, back: usize) -> Self {
        let (front, back) = (
            u32::try_from(front).expect("fewer than 2^32 items"),
            u32::try_from(back).expect("fewer than 2^32 items"),
        );
        Self {
            bounds: AtomicU64::new(u64::from(back) << 32 | u64::from(front)),
            first: u64::from(front),
        }
    }

    /// The next item from the front (or the back), if any is left. From
    /// the back, the last item is left to the range's own thread once
    /// that thread has started on the range: it is at work on an item of
    /// its own and takes the last one next, and the cells of an item taken
    /// from it would be in the other core's cache in the next pass
    /// (taking one item of a step's 13 from the back in nearly every pass
    /// kept 8–13 % of each pass's cells moving between the cores).
    fn take(&self, front: bool) -> Option<usize> {
        let mut bounds = self.bounds.load(Ordering::Relaxed);
        loop {
            let (lo, hi) = (bounds & u64::from(u32::MAX), bounds >> 32);
            if lo >= hi || !front && hi - lo < 2 && lo != self.first {
                return None;
            }
            let (next, item) = if front {
                (bounds + 1, lo)
            } else {
                (bounds - (1 << 32), hi - 1)
            };
            match self.bounds.compare_exchange_weak(
                bounds,
                next,
                Ordering::Relaxed,
                Ordering::Relaxed,
            ) {
                Ok(_) => return Some(item as usize),
                Err(now) => bounds = now,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn results_come_back_in_item_order_on_any_pool() {
        let pool = Team::new(4);
        let expected: Vec<usize> = (0..1000).map(|i| i * i).collect();
        for p in [None, Some(&pool)] {
            assert_eq!(map_items(p, 0..1000usize, |i| i * i), expected);
            assert_eq!(map_items(p, 0..1usize, |i| i + 1), vec![1]);
            assert!(map_items(p, 0..0usize, |i| i).is_empty());
        }
    }

    #[test]
    fn items_may_borrow_disjoint_slices_mutably() {
        let pool = Team::new(3);
        let mut data = vec![0u64; 10_000];
        let sums = map_items(
            Some(&pool),
            data.chunks_mut(PASS_CHUNK).enumerate(),
            |(c, part)| {
                for (k, x) in part.iter_mut().enumerate() {
                    *x = (c * PASS_CHUNK + k) as u64;
                }
                part.iter().sum::<u64>()
            },
        );
        assert_eq!(sums.len(), 10_000usize.div_ceil(PASS_CHUNK));
        assert!(data.iter().enumerate().all(|(i, &x)| x == i as u64));
        assert_eq!(sums.iter().sum::<u64>(), (0..10_000u64).sum());
    }

    #[test]
    fn a_panic_on_any_thread_reaches_the_caller_and_the_team_goes_on() {
        let team = Team::new(3);
        for bad in [0usize, 7, 63] {
            let outcome = std::panic::catch_unwind(AssertUnwindSafe(|| {
                map_items(Some(&team), 0..64usize, |i| {
                    if i == bad {
                        panic!("item {i} failed");
                    }
                    std::thread::sleep(Duration::from_micros(50));
                    i
                })
            }));
            let message = outcome.expect_err("the panic comes back");
            let text = message
                .downcast_ref::<String>()
                .cloned()
                .unwrap_or_default();
            assert_eq!(text, format!("item {bad} failed"));
            let again = map_items(Some(&team), 0..100usize, |i| i + 1);
            assert_eq!(again, (1..101).collect::<Vec<_>>());
        }
    }

    #[test]
    fn workers_share_the_items_and_wake_after_sleeping() {
        let team = Team::new(2);
        for round in 0..3 {
            // Each item waits long enough that the caller cannot run them
            // all before the worker joins in.
            let threads = map_items(Some(&team), 0..16usize, |_| {
                std::thread::sleep(Duration::from_millis(2));
                std::thread::current().id()
            });
            let caller = std::thread::current().id();
            assert!(threads.contains(&caller), "round {round}");
            assert!(
                threads.iter().any(|&t| t != caller),
                "round {round}: the worker ran nothing"
            );
            // Longer than SPIN: the worker goes to sleep before the next round.
            std::thread::sleep(SPIN * 3);
        }
    }

    #[test]
    fn each_thread_starts_on_its_own_range_and_takes_others_from_the_back() {
        // Two threads, 16 items: the caller's range is 0..8, the worker's
        // 8..16. Each thread runs its own range front to back, then what is
        // left of the other's from the back, whatever the timing.
        let team = Team::new(2);
        let caller = std::thread::current().id();
        let mut worker_ran = false;
        for _ in 0..40 {
            let order = AtomicUsize::new(0);
            let runs = map_items(Some(&team), 0..16usize, |i| {
                std::thread::sleep(Duration::from_micros(300));
                (
                    std::thread::current().id(),
                    order.fetch_add(1, Ordering::SeqCst),
                    i,
                )
            });
            for (who, home) in [(true, 0usize), (false, 8)] {
                let mut mine: Vec<(usize, usize)> = runs
                    .iter()
                    .filter(|r| (r.0 == caller) == who)
                    .map(|r| (r.1, r.2))
                    .collect();
                mine.sort();
                let items: Vec<usize> = mine.iter().map(|m| m.1).collect();
                let Some(&first) = items.first() else {
                    assert!(!who, "the caller ran nothing");
                    continue;
                };
                assert_eq!(first, home, "{items:?}");
                // An ascending run from home, then a descending run.
                let turn = items.windows(2).position(|w| w[1] != w[0] + 1);
                if let Some(t) = turn {
                    assert!(
                        items[t + 1..].windows(2).all(|w| w[1] + 1 == w[0]),
                        "{items:?}"
                    );
                }
                worker_ran |= !who;
            }
        }
        assert!(worker_ran, "the worker never joined");
    }

    #[test]
    fn a_range_gives_each_item_once_from_either_end() {
        let range = Range::new(3, 1003);
        let taken: Vec<Vec<usize>> = std::thread::scope(|s| {
            let handles: Vec<_> = (0..4)
                .map(|t| {
                    let range = &range;
                    s.spawn(move || std::iter::from_fn(|| range.take(t % 2 == 0)).collect())
                })
                .collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        });
        let mut all: Vec<usize> = taken.concat();
        all.sort();
        assert_eq!(all, (3..1003).collect::<Vec<_>>());
        for (t, items) in taken.iter().enumerate() {
            let ordered = if t % 2 == 0 {
                items.windows(2).all(|w| w[0] < w[1])
            } else {
                items.windows(2).all(|w| w[0] > w[1])
            };
            assert!(ordered, "thread {t}");
        }
        assert_eq!(Range::new(5, 5).take(true), None);
    }

    #[test]
    fn the_last_item_is_left_to_a_range_whose_thread_has_started_on_it() {
        // Its thread has not started: the others may take it all (that
        // thread may never join the pass).
        let untouched = Range::new(4, 6);
        assert_eq!(untouched.take(false), Some(5));
        assert_eq!(untouched.take(false), Some(4));
        assert_eq!(untouched.take(false), None);
        // Once it has, the others leave it its last item.
        let started = Range::new(4, 7);
        assert_eq!(started.take(true), Some(4));
        assert_eq!(started.take(false), Some(6));
        assert_eq!(started.take(false), None);
        assert_eq!(started.take(true), Some(5));
        assert_eq!(started.take(true), None);
    }

    #[test]
    fn a_pass_takes_no_more_workers_than_it_asks_for() {
        let team = Team::new(4);
        // The caller stays long enough (5 ms) for every worker to join,
        // waking from sleep if need be, while a worker leaves at once (so
        // a limit on the workers inside at a time would let them all in,
        // one after another); count the threads that entered.
        let entered = |helpers: usize| {
            let count = AtomicUsize::new(0);
            team.run(helpers, &|me| {
                count.fetch_add(1, Ordering::SeqCst);
                if me == 0 {
                    std::thread::sleep(Duration::from_millis(5));
                }
            });
            count.into_inner()
        };
        // Without a limit more than one worker joins, sooner or later (the
        // test threads around may keep them from their cores for a while).
        let unlimited: Vec<usize> = (0..40)
            .map(|_| entered(usize::MAX))
            .take_while(|&k| k <= 2)
            .collect();
        assert!(unlimited.len() < 40, "{unlimited:?}");
        for helpers in [0, 1, 2] {
            for _ in 0..5 {
                let k = entered(helpers);
                assert!(
                    (1..=helpers + 1).contains(&k),
                    "{helpers} helpers: {k} threads"
                );
            }
        }
    }

    #[test]
    fn a_nested_pass_runs_on_the_calling_thread() {
        let team = Team::new(2);
        let sums = map_items(Some(&team), 0..8u64, |i| {
            map_items(Some(&team), 0..100u64, |j| i * j)
                .into_iter()
                .sum::<u64>()
        });
        let expected: Vec<u64> = (0..8u64).map(|i| i * 4950).collect();
        assert_eq!(sums, expected);
    }
}
