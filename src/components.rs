//! The components of a cell entity.
//!
//! A growing cell carries [`Position`], [`Orientation`], [`Length`],
//! [`GrowthRate`], [`Population`] and [`CellId`]. A passive rod (a tracer)
//! is the same entity without [`GrowthRate`]: systems that grow or divide
//! cells simply do not match it.
//!
//! A system may change a cell's [`Position`], [`Orientation`] or [`Length`]
//! between steps through Bevy's change detection (a `Mut`, as any query
//! for `&mut Position` gives): each step reads back only the cells whose
//! values changed since the step before wrote them
//! ([`crate::engine::WrittenBack`]). A write that bypasses change detection
//! (`bypass_change_detection`) is not seen.
//!
//! A run may leave a step's write-back to the next reader
//! ([`crate::engine::WriteBackPolicy`]); it does so only while no system
//! but the engine's is in the step schedule, so such a system always sees
//! current components. Code that steps a world after
//! [`crate::engine::defer_write_back`] and then reads or writes the
//! components runs [`crate::engine::sync_cells`] first.

use bevy_ecs::prelude::*;
use glam::DVec2;

/// Centre of the rod, in units of the cell width `d`.
#[derive(Component, Clone, Copy, Debug, PartialEq)]
pub struct Position(pub DVec2);

/// Axis angle `θ` in radians. Nematic: `θ` and `θ + π` are the same rod.
#[derive(Component, Clone, Copy, Debug, PartialEq)]
pub struct Orientation(pub f64);

/// Tip-to-tip length `l` (caps included), in units of `d`.
#[derive(Component, Clone, Copy, Debug, PartialEq)]
pub struct Length(pub f64);

/// Elongation rate `g_i = dl/dt`, in `d` per time unit. Absent on passive rods.
#[derive(Component, Clone, Copy, Debug, PartialEq)]
pub struct GrowthRate(pub f64);

/// Index of the cell's population in [`crate::params::Populations`].
#[derive(Component, Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Population(pub u16);

/// Number of bits of a [`CellId`] that hold the path below the root cell.
pub const PATH_BITS: u32 = 40;

/// Stable identity of a cell, its parent and its birth time.
///
/// Ids are structural, so the lineage tree does not depend on the order in
/// which simultaneous divisions are processed: a root cell `r` (a cell placed
/// by a scenario) has id `r · 2^40 + 1`; the daughters of a cell with id
/// `k` have ids `2k` and `2k + 1` (same root, one more bit of path). A root
/// therefore has at most 39 generations below it, which is far beyond any
/// colony that fits in memory (a run stops with an error if it is reached).
#[derive(Component, Clone, Copy, Debug, PartialEq)]
pub struct CellId {
    /// This cell's id.
    pub id: u64,
    /// The parent's id; `None` for cells placed by a scenario.
    pub parent: Option<u64>,
    /// Birth time in time units (not `t/T`); 0 for cells placed at the start.
    pub born: f64,
}

impl CellId {
    /// The id of root cell number `root` (0-based, below `2^24`).
    pub fn root_id(root: u64) -> u64 {
        ((root + 1) << PATH_BITS) | 1
    }

    /// Depth below the root (0 for a root cell).
    pub fn generation(id: u64) -> u32 {
        let path = id & ((1u64 << PATH_BITS) - 1);
        63 - path.leading_zeros()
    }

    /// Ids of the two daughters, or `None` when the path bits are exhausted.
    pub fn daughter_ids(id: u64) -> Option<(u64, u64)> {
        if Self::generation(id) + 1 >= PATH_BITS {
            return None;
        }
        let root = id >> PATH_BITS;
        let path = id & ((1u64 << PATH_BITS) - 1);
        let base = (root << PATH_BITS) | (path << 1);
        Some((base, base | 1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn daughter_ids_are_unique_and_keep_the_root() {
        let r = CellId::root_id(7);
        assert_eq!(CellId::generation(r), 0);
        let (a, b) = CellId::daughter_ids(r).unwrap();
        assert_ne!(a, b);
        assert_eq!(a >> PATH_BITS, r >> PATH_BITS);
        assert_eq!(CellId::generation(a), 1);
        let (c, _) = CellId::daughter_ids(b).unwrap();
        assert_eq!(CellId::generation(c), 2);
        // A different root never collides.
        let r2 = CellId::root_id(8);
        assert_ne!(CellId::daughter_ids(r2).unwrap().0, a);
        // Exhaustion is reported, not wrapped.
        let mut id = r;
        let mut depth = 0;
        while let Some((d0, _)) = CellId::daughter_ids(id) {
            id = d0;
            depth += 1;
        }
        assert_eq!(depth, PATH_BITS - 1);
    }
}
