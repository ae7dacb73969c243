//! Parallel passes over the packed arrays with results that do not depend
//! on the number of threads.
//!
//! Work is cut into fixed items by the caller (a kernel chunk, a range of
//! cells); this module only decides which thread runs which items. Items go
//! to tasks in contiguous groups, a few tasks per thread (spawning one task
//! per item costs microseconds each, which is a few per cent of a step at
//! 25,000 cells), and results come back in item order, so any reduction the
//! caller does over them is the same for one thread or many.

use bevy_tasks::TaskPool;

/// Tasks per thread: enough to even out a thread that is descheduled on a
/// shared machine, few enough that spawning stays cheap.
const TASKS_PER_THREAD: usize = 4;

/// Cells per item of the O(N) passes (packing rods, checks, updates).
pub const PASS_CHUNK: usize = 2048;

/// `f` of every item, in item order: on `pool`'s threads (the calling
/// thread included) when given and there is more than one item, else here.
pub fn map_items<T: Send, R: Send + 'static>(
    pool: Option<&TaskPool>,
    items: impl IntoIterator<Item = T>,
    f: impl Fn(T) -> R + Sync,
) -> Vec<R> {
    let items: Vec<T> = items.into_iter().collect();
    let Some(pool) = pool.filter(|_| items.len() > 1) else {
        return items.into_iter().map(f).collect();
    };
    let tasks = ((pool.thread_num() + 1) * TASKS_PER_THREAD).min(items.len());
    let per_task = items.len().div_ceil(tasks);
    let mut groups: Vec<Vec<T>> = Vec::with_capacity(tasks);
    let mut rest = items.into_iter();
    loop {
        let group: Vec<T> = rest.by_ref().take(per_task).collect();
        if group.is_empty() {
            break;
        }
        groups.push(group);
    }
    let f = &f;
    pool.scope(|s| {
        for group in groups {
            s.spawn(async move { group.into_iter().map(f).collect::<Vec<R>>() });
        }
    })
    .into_iter()
    .flatten()
    .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use bevy_tasks::TaskPoolBuilder;

    #[test]
    fn results_come_back_in_item_order_on_any_pool() {
        let pool = TaskPoolBuilder::new().num_threads(3).build();
        let expected: Vec<usize> = (0..1000).map(|i| i * i).collect();
        for p in [None, Some(&pool)] {
            assert_eq!(map_items(p, 0..1000usize, |i| i * i), expected);
            assert_eq!(map_items(p, 0..1usize, |i| i + 1), vec![1]);
            assert!(map_items(p, 0..0usize, |i| i).is_empty());
        }
    }

    #[test]
    fn items_may_borrow_disjoint_slices_mutably() {
        let pool = TaskPoolBuilder::new().num_threads(2).build();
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
}
