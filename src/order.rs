//! The cells kept in space order in the ECS tables.
//!
//! The packed arrays ([`CellState`]) are copied from the ECS tables and
//! back every step, in table order, and the force kernel works in the
//! neighbour list's spatial order. A team's threads each take a block of
//! both orders, so when they are unrelated (Bevy keeps a table in the order
//! its entities arrived: spawn order) half of what each gather between
//! them reads was last written by the other core. On two threads that
//! traffic cost the passes around the kernel all their gain (BENCHMARKS.md,
//! session 20).
//!
//! So after a rebuild of the list from a fresh grid that finds the two
//! orders far apart ([`disorder`] above [`MAX_DISORDER`]),
//! [`reorder_cells`] puts the rows of every table in the list's order.
//! Bevy has no call that reorders a table, but a cell that takes a marker
//! component ([`Ordered`]) and drops it at once leaves its table for the
//! marked twin and comes back as the last row, and the table fills the
//! row it left with its last row: the move swaps a row with the last one.
//! [`plan_moves`] sorts each table with such swaps, one cycle of the
//! permutation at a time (one move per misplaced cell, plus one per
//! cycle). The twin never holds more than one cell, so it costs no
//! memory. Entities, components and change ticks are kept; only the order
//! of the rows changes. The packed arrays, the list and the stepper are
//! then renumbered to the new order, so nothing is evaluated again.
//!
//! Daughters are spawned after every cell of their mother's table, as the
//! list's division patch expects; between reorders they are what drifts
//! the packed order from the list's.
//!
//! What it changes in results: sums over the packed order (the adaptive
//! steppers' error norms, some measurements' totals) add the same terms in
//! another order, so runs differ from runs without reordering in the last
//! bits, and from there on as any two runs with different roundings do.
//! The decision depends on the cells only, so a run is still the same on
//! any number of threads.

use crate::engine::{PackQuery, StageTimes, Workers, WriteBackPolicy, pack_cells, sync_cells};
use crate::growth::SimFailure;
use crate::integrate::ActiveStepper;
use crate::neighbour_list::NeighbourList;
use crate::neighbours::CellState;
use bevy_ecs::prelude::*;
use bevy_ecs::system::SystemState;
use std::time::Instant;

/// Reorder when more than this fraction of the cells lie in another block
/// of the packed order than they would after a reorder ([`disorder`]).
/// Divisions append daughters to the packed order and shift the cells
/// after their place in the list's; a growing colony passes this after
/// about n / 70 divisions, about when the list rebuilds for its appended
/// daughters anyway (n / 64).
pub const MAX_DISORDER: f64 = 1.0 / 16.0;

/// Blocks of [`disorder`].
pub const ORDER_BLOCKS: usize = 8;

/// How far the packed order is from the one a reorder would give: the
/// fraction of cells whose packed index lies in another of
/// [`ORDER_BLOCKS`] equal blocks of the cells than the index the reorder
/// would give them. `tables` are the tables' sizes in packed order, and
/// `source` the packed index of each rod in the list's order: a reorder
/// sorts each table's rows by the list's order, so with one table the
/// target is the list's index, and cells of several tables (tracers
/// without a growth rate have their own) are compared with their places in
/// their own table. A team's threads each take a block of the cells in
/// both orders, so this is about the fraction of cells a thread reads that
/// another wrote; it depends on the cells only, not on the number of
/// threads.
pub fn disorder(tables: &[usize], source: &[u32]) -> f64 {
    let n = source.len();
    if n == 0 || tables.iter().sum::<usize>() != n {
        return if n == 0 { 0.0 } else { 1.0 };
    }
    let mut starts = Vec::with_capacity(tables.len() + 1);
    let mut next: Vec<usize> = Vec::with_capacity(tables.len());
    let mut lo = 0;
    for &m in tables {
        starts.push(lo);
        next.push(lo);
        lo += m;
    }
    starts.push(n);
    let block = |k: usize| k * ORDER_BLOCKS / n;
    let mut apart = 0usize;
    for &i in source {
        let i = i as usize;
        // The table of packed index i (the last table starting at or before it).
        let t = starts.partition_point(|&s| s <= i) - 1;
        let target = next[t];
        next[t] += 1;
        apart += usize::from(block(target) != block(i));
    }
    apart as f64 / n as f64
}

/// Colonies smaller than this are not reordered: their cells fit in a
/// core's cache, and the passes split them into few ranges
/// ([`crate::parallel::PASS_CHUNK`]).
pub const MIN_CELLS: usize = 1024;

/// The marker a cell takes and drops at once to move to the end of its
/// table (see the module's notes).
#[derive(Component, Clone, Copy, Debug, Default)]
pub struct Ordered;

/// Whether the cells are kept in the list's order.
#[derive(Resource, Clone, Debug)]
pub struct CellOrder {
    /// Keep the cells in the list's order (on by default; off, they stay
    /// in the order they were spawned, as before session 21).
    pub spatial: bool,
    /// The list's rebuild count at the last check.
    seen_rebuilds: u64,
    /// Reorders so far.
    pub reorders: u64,
}

impl Default for CellOrder {
    fn default() -> Self {
        Self {
            spatial: true,
            seen_rebuilds: 0,
            reorders: 0,
        }
    }
}

/// After a fresh rebuild of the neighbour list that finds the packed order
/// far from the list's, put the cells of every ECS table in the list's
/// order and renumber the packed state, the list and the stepper.
pub fn reorder_cells(world: &mut World, pack: &mut SystemState<PackQuery<'static, 'static>>) {
    let start = Instant::now();
    let rebuilds = world.resource::<NeighbourList>().rebuilds;
    let mut o = world.resource_mut::<CellOrder>();
    let rebuilt = std::mem::replace(&mut o.seen_rebuilds, rebuilds) != rebuilds;
    let spatial = o.spatial;
    let (list, state) = (
        world.resource::<NeighbourList>(),
        world.resource::<CellState>(),
    );
    let due = spatial
        && rebuilt
        && world.resource::<SimFailure>().0.is_none()
        && state.len() >= MIN_CELLS
        && list.is_fresh();
    if !due {
        return;
    }
    let tables = packed_tables(&pack.get(world).expect("the pack query is valid"));
    if disorder(&tables, list.source()) <= MAX_DISORDER {
        world.resource_mut::<StageTimes>().grid += start.elapsed();
        return;
    }
    let old = state.entity.clone();
    let moves = plan_moves(&tables, list.rank());
    // The moves re-read every cell from its components below: bring them
    // up to the packed state first.
    if world.resource::<WriteBackPolicy>().behind {
        world
            .run_system_cached(sync_cells)
            .expect("the write-back system runs");
    }
    for &i in &moves {
        let mut cell = world.entity_mut(old[i as usize]);
        cell.insert(Ordered);
        cell.remove::<Ordered>();
    }
    let mut o = world.resource_mut::<CellOrder>();
    o.reorders += 1;
    // The packed state in the new order, and where each cell went.
    world.resource_scope(|world, mut state: Mut<CellState>| {
        let cells = pack.get(world).expect("the pack query is valid");
        let pool = world.resource::<Workers>().pool.as_ref();
        pack_cells(&cells, &mut state, pool, false, None);
    });
    let state = world.resource::<CellState>();
    let top = old.iter().map(|e| e.index_u32()).max().unwrap_or(0) as usize;
    let mut new_index = vec![u32::MAX; top + 1];
    for (j, e) in state.entity.iter().enumerate() {
        if let Some(slot) = new_index.get_mut(e.index_u32() as usize) {
            *slot = j as u32;
        }
    }
    let new_of_old: Vec<u32> = old
        .iter()
        .map(|e| new_index[e.index_u32() as usize])
        .collect();
    debug_assert!(
        (new_of_old.iter().zip(&old)).all(|(&j, &e)| state.entity.get(j as usize) == Some(&e))
    );
    world.resource_scope(|world, mut list: Mut<NeighbourList>| {
        list.renumber(&new_of_old, world.resource::<CellState>());
    });
    world
        .resource_mut::<ActiveStepper>()
        .0
        .renumber(&new_of_old);
    world.resource_mut::<StageTimes>().grid += start.elapsed();
}

/// The sizes of the tables the packed cells come from, in packed order
/// (the tables' rows one table after the other, the tables in
/// [`crate::engine::in_packed_order`]).
pub fn packed_tables(cells: &PackQuery) -> Vec<usize> {
    (crate::engine::pack_tables(cells).iter())
        .map(|t| t.entity.len())
        .collect()
}

/// The cells to move to the end of their table, in turn, so that each
/// table's rows come in the order of `rank` (the list's index of each
/// packed cell; `tables` are the tables' sizes, in packed order). Moving
/// the cell of row `r` out of a table fills row `r` with the table's last
/// row, and the cell comes back as the last row: it swaps rows `r` and
/// last. Each table's permutation is undone one cycle at a time through
/// the last row: one move per misplaced cell and one per cycle that does
/// not hold the last row.
pub fn plan_moves(tables: &[usize], rank: &[u32]) -> Vec<u32> {
    let mut moves = Vec::new();
    let mut lo = 0;
    for &m in tables {
        if m < 2 {
            lo += m;
            continue;
        }
        // `at[r]`: packed index of the cell in row r now; `want[r]`: of
        // the cell that belongs there; `home[k]`: the row cell lo + k
        // belongs in.
        let mut at: Vec<u32> = (lo as u32..(lo + m) as u32).collect();
        let mut want = at.clone();
        want.sort_unstable_by_key(|&i| rank[i as usize]);
        let mut home = vec![0u32; m];
        for (r, &i) in want.iter().enumerate() {
            home[i as usize - lo] = r as u32;
        }
        let last = m - 1;
        let mut swap = |at: &mut Vec<u32>, r: usize| {
            moves.push(at[r]);
            at.swap(r, last);
        };
        let mut next = 0;
        loop {
            // Put the last row's cell home until the last row's own arrives.
            while at[last] != want[last] {
                let r = home[at[last] as usize - lo] as usize;
                swap(&mut at, r);
            }
            while next < last && at[next] == want[next] {
                next += 1;
            }
            if next >= last {
                break;
            }
            // A cycle without the last row: through it.
            swap(&mut at, next);
        }
        lo += m;
    }
    moves
}

#[cfg(test)]
mod tests {
    use super::plan_moves;
    use rand::seq::SliceRandom;
    use rand::{RngExt, SeedableRng};

    /// Play `moves` on `tables` as Bevy does: the moved cell's row takes
    /// the table's last row, and the cell becomes the last row.
    fn play(tables: &[usize], moves: &[u32]) -> Vec<Vec<u32>> {
        let mut rows: Vec<Vec<u32>> = Vec::new();
        let mut lo = 0u32;
        for &m in tables {
            rows.push((lo..lo + m as u32).collect());
            lo += m as u32;
        }
        for &i in moves {
            let t = rows.iter().position(|r| r.contains(&i)).unwrap();
            let r = rows[t].iter().position(|&x| x == i).unwrap();
            let cell = rows[t].swap_remove(r);
            rows[t].push(cell);
        }
        rows
    }

    #[test]
    fn planned_moves_sort_every_table_by_rank() {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(3);
        for case in 0..200 {
            let tables: Vec<usize> = (0..rng.random_range(1..4))
                .map(|_| rng.random_range(0..40))
                .collect();
            let n: usize = tables.iter().sum();
            let mut rank: Vec<u32> = (0..n as u32).collect();
            match case % 3 {
                0 => rank.shuffle(&mut rng),
                // Nearly in order: a few cells out of place.
                1 => {
                    for _ in 0..3.min(n / 2) {
                        let (a, b) = (rng.random_range(0..n), rng.random_range(0..n));
                        rank.swap(a, b);
                    }
                }
                _ => {}
            }
            let moves = plan_moves(&tables, &rank);
            let rows = play(&tables, &moves);
            for (t, rows) in rows.iter().enumerate() {
                assert_eq!(rows.len(), tables[t]);
                assert!(
                    rows.windows(2)
                        .all(|w| rank[w[0] as usize] < rank[w[1] as usize]),
                    "case {case}, table {t}: {rows:?}"
                );
            }
            // At most one move per cell out of place and one per cycle.
            let misplaced = {
                let mut lo = 0;
                let mut count = 0;
                for &m in &tables {
                    let mut want: Vec<u32> = (lo as u32..(lo + m) as u32).collect();
                    want.sort_unstable_by_key(|&i| rank[i as usize]);
                    count += (want.iter().enumerate())
                        .filter(|&(r, &i)| i as usize != lo + r)
                        .count();
                    lo += m;
                }
                count
            };
            assert!(moves.len() <= misplaced + misplaced / 2 + 1, "case {case}");
            if misplaced == 0 {
                assert!(moves.is_empty());
            }
        }
    }
}
