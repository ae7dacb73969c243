//! The neighbour stage: pack the cells into contiguous arrays and build a
//! uniform cell list (grid) over them.
//!
//! The packed arrays ([`CellState`]) are in ECS query order, which is
//! deterministic: spawn order, kept close to the neighbour list's spatial
//! order by [`crate::order`]. The grid sorts a copy of the rods by grid
//! cell ([`NeighbourGrid::rods`]) so that the force kernel reads neighbours
//! from contiguous memory; [`NeighbourGrid::source`] maps each sorted rod back
//! to its packed index.

use bevy_ecs::prelude::*;
use glam::DVec2;

/// The cells' integrable state in packed arrays, in ECS query order.
#[derive(Resource, Default, Clone, Debug)]
pub struct CellState {
    /// The entity of each packed cell.
    pub entity: Vec<Entity>,
    /// Centres `r_i` in `d`.
    pub pos: Vec<DVec2>,
    /// Axis angles `θ_i` in radians.
    pub theta: Vec<f64>,
    /// Tip-to-tip lengths `l_i` in `d`.
    pub len: Vec<f64>,
    /// Elongation rates `g_i`; 0 for cells without a [`crate::components::GrowthRate`].
    pub rate: Vec<f64>,
    /// Population indices.
    pub pop: Vec<u16>,
}

impl CellState {
    /// Number of packed cells.
    pub fn len(&self) -> usize {
        self.pos.len()
    }

    /// Whether no cell is packed.
    pub fn is_empty(&self) -> bool {
        self.pos.is_empty()
    }

    /// Whether cell `i`'s position, angle and length are all finite.
    #[inline(always)]
    pub fn is_finite_at(&self, i: usize) -> bool {
        self.pos[i].is_finite() & self.theta[i].is_finite() & self.len[i].is_finite()
    }

    /// Whether some cell of `range` has a non-finite position, angle or
    /// length: [`Self::is_finite_at`] without branches, in vector lanes.
    #[inline(always)]
    pub fn any_non_finite(&self, range: std::ops::Range<usize>) -> bool {
        let (pos, theta, len) = (
            &self.pos[range.clone()],
            &self.theta[range.clone()],
            &self.len[range],
        );
        crate::contact_batch::on_widest(
            #[inline(always)]
            || {
                let (theta, len) = (&theta[..pos.len()], &len[..pos.len()]);
                let mut bad = false;
                for i in 0..pos.len() {
                    bad |= !(pos[i].x.is_finite()
                        & pos[i].y.is_finite()
                        & theta[i].is_finite()
                        & len[i].is_finite());
                }
                bad
            },
        )
    }

    /// Empty every array, keeping their capacity.
    pub fn clear(&mut self) {
        self.entity.clear();
        self.pos.clear();
        self.theta.clear();
        self.len.clear();
        self.rate.clear();
        self.pop.clear();
    }

    /// `n` cells: the arrays keep their first `n` entries, and new ones are
    /// placeholders to be overwritten (see [`Self::slices_mut`]).
    pub fn resize(&mut self, n: usize) {
        self.entity.resize(n, Entity::PLACEHOLDER);
        self.pos.resize(n, DVec2::ZERO);
        self.theta.resize(n, 0.0);
        self.len.resize(n, 0.0);
        self.rate.resize(n, 0.0);
        self.pop.resize(n, 0);
    }

    /// Every array, mutable, to be cut into disjoint ranges.
    pub fn slices_mut(&mut self) -> CellSlicesMut<'_> {
        CellSlicesMut {
            entity: &mut self.entity,
            pos: &mut self.pos,
            theta: &mut self.theta,
            len: &mut self.len,
            rate: &mut self.rate,
            pop: &mut self.pop,
        }
    }

    /// The positions, angles and lengths (mutable) and the elongation rates
    /// in fixed chunks of `chunk` cells, for the passes on the pool.
    #[allow(clippy::type_complexity)]
    pub fn chunks_mut(
        &mut self,
        chunk: usize,
    ) -> impl Iterator<Item = (&mut [DVec2], &mut [f64], &mut [f64], &[f64])> {
        self.pos
            .chunks_mut(chunk)
            .zip(self.theta.chunks_mut(chunk))
            .zip(self.len.chunks_mut(chunk))
            .zip(self.rate.chunks(chunk))
            .map(|(((pos, theta), len), rate)| (pos, theta, len, rate))
    }

    /// Append one cell.
    #[inline]
    pub fn push(&mut self, entity: Entity, pos: DVec2, theta: f64, len: f64, rate: f64, pop: u16) {
        self.entity.push(entity);
        self.pos.push(pos);
        self.theta.push(theta);
        self.len.push(len);
        self.rate.push(rate);
        self.pop.push(pop);
    }
}

/// A range of [`CellState`]'s cells: its arrays, mutable.
pub struct CellSlicesMut<'a> {
    /// See [`CellState::entity`].
    pub entity: &'a mut [Entity],
    /// See [`CellState::pos`].
    pub pos: &'a mut [DVec2],
    /// See [`CellState::theta`].
    pub theta: &'a mut [f64],
    /// See [`CellState::len`].
    pub len: &'a mut [f64],
    /// See [`CellState::rate`].
    pub rate: &'a mut [f64],
    /// See [`CellState::pop`].
    pub pop: &'a mut [u16],
}

impl<'a> CellSlicesMut<'a> {
    /// Cells in the range.
    pub fn len(&self) -> usize {
        self.pos.len()
    }

    /// Whether the range is empty.
    pub fn is_empty(&self) -> bool {
        self.pos.is_empty()
    }

    /// The first `mid` cells and the rest.
    pub fn split_at(self, mid: usize) -> (Self, Self) {
        let (entity, entity_rest) = self.entity.split_at_mut(mid);
        let (pos, pos_rest) = self.pos.split_at_mut(mid);
        let (theta, theta_rest) = self.theta.split_at_mut(mid);
        let (len, len_rest) = self.len.split_at_mut(mid);
        let (rate, rate_rest) = self.rate.split_at_mut(mid);
        let (pop, pop_rest) = self.pop.split_at_mut(mid);
        (
            Self {
                entity,
                pos,
                theta,
                len,
                rate,
                pop,
            },
            Self {
                entity: entity_rest,
                pos: pos_rest,
                theta: theta_rest,
                len: len_rest,
                rate: rate_rest,
                pop: pop_rest,
            },
        )
    }

    /// The range cut into pieces of `size` cells (the last may be shorter).
    pub fn chunks(self, size: usize) -> Vec<Self> {
        let mut pieces = Vec::with_capacity(self.len().div_ceil(size.max(1)));
        let mut rest = self;
        while rest.len() > size {
            let (piece, tail) = rest.split_at(size);
            pieces.push(piece);
            rest = tail;
        }
        if !rest.is_empty() {
            pieces.push(rest);
        }
        pieces
    }
}

/// A rod as the contact kernel sees it: centre, unit axis, axis
/// half-length (40 bytes: every pass that fills or reads the rods moves
/// no more than the kernel needs).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Rod {
    /// Centre.
    pub c: DVec2,
    /// Unit axis direction.
    pub u: DVec2,
    /// Half-length of the axis segment, `max(l − d, 0) / 2` for a cell of
    /// tip-to-tip length `l`.
    pub h: f64,
}
const _: () = assert!(std::mem::size_of::<Rod>() == 40);

impl Rod {
    /// The rod of a cell of length `l` at `c` with angle `theta`, for width
    /// `d` (the axis by [`crate::trig::sin_cos`], the same bits as
    /// [`fill_rods`] gives).
    #[inline]
    pub fn new(c: DVec2, theta: f64, l: f64, d: f64) -> Self {
        let (s, co) = crate::trig::sin_cos(theta);
        Self::with_axis(c, DVec2::new(co, s), l, d)
    }

    /// The rod with unit axis `u`.
    #[inline(always)]
    fn with_axis(c: DVec2, u: DVec2, l: f64, d: f64) -> Self {
        Self {
            c,
            u,
            h: 0.5 * (l - d).max(0.0),
        }
    }
}

/// Colony size from which the passes that read cells in another order
/// than they are stored (the rod fill through the list's sorted order, the
/// force kernel's partners, the forces' gather back to packed order) ask
/// for what they will read a few items ahead ([`prefetch`]). Below it
/// what they read stays in cache and the hints only cost: the list's update
/// (its check and the rod fill) at 1,800 cells took 10 % longer with them.
/// At 25,000 cells they took 15 % off that update's median on one thread,
/// and at 10⁵ cells 8 % off the kernel's (BENCHMARKS.md, "Session 13").
pub const PREFETCH_MIN_CELLS: usize = 16_384;

/// Whether `a` and `b` hold the same entities in the same order: `a == b`,
/// without the element loop's early exit, so it runs in vector lanes
/// (the slices' `==` compares one entity at a time, a branch each; over a
/// colony's cells at every check that cost a percent of a step).
#[inline]
pub fn same_entities(a: &[Entity], b: &[Entity]) -> bool {
    a.len() == b.len()
        && a.chunks(256).zip(b.chunks(256)).all(|(a, b)| {
            a.iter()
                .zip(b)
                .fold(0u64, |diff, (x, y)| diff | (x.to_bits() ^ y.to_bits()))
                == 0
        })
}

/// Ask the processor to fetch `x` (both cache lines when it straddles two)
/// into cache ahead of its use. A hint: it reads nothing, cannot fault, and
/// no result depends on it. Elsewhere than on x86-64 it does nothing.
#[inline(always)]
pub fn prefetch<T>(x: &T) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        let p = (x as *const T).cast::<i8>();
        // SAFETY: a prefetch is a hint that accesses no memory; both
        // addresses lie inside `x`.
        unsafe {
            _mm_prefetch::<_MM_HINT_T0>(p);
            _mm_prefetch::<_MM_HINT_T0>(p.add(std::mem::size_of::<T>().max(1) - 1));
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = x;
}

/// `rods[k] = Rod::new(..)` of cell `cell(k)` of `state`, bit for bit, with
/// the axes' sines and cosines computed a batch at a time in vector lanes
/// ([`crate::trig::sin_cos_slice`]). With `ahead`, the cells' values are
/// fetched ahead of their use ([`prefetch`], for large colonies read out of
/// order).
#[inline]
pub fn fill_rods(
    rods: &mut [Rod],
    cell: impl Fn(usize) -> usize,
    state: &CellState,
    width: f64,
    ahead: bool,
) {
    const BATCH: usize = 256;
    /// Cells ahead whose angle, position and length are fetched.
    const AHEAD: usize = 16;
    let mut theta = [0.0; BATCH];
    let (mut pos, mut len) = ([DVec2::ZERO; BATCH], [0.0; BATCH]);
    for (b, rods) in rods.chunks_mut(BATCH).enumerate() {
        let m = rods.len();
        // The batch's cells gathered once, then the rods built from
        // contiguous copies (no second lookup through `cell`).
        for j in 0..m {
            if ahead && j + AHEAD < m {
                let a = cell(b * BATCH + j + AHEAD);
                prefetch(&state.theta[a]);
                prefetch(&state.pos[a]);
                prefetch(&state.len[a]);
            }
            let i = cell(b * BATCH + j);
            theta[j] = state.theta[i];
            pos[j] = state.pos[i];
            len[j] = state.len[i];
        }
        build_rods(&pos[..m], &theta[..m], &len[..m], width, |j, rod| {
            rods[j] = rod
        });
    }
}

/// `put(j, Rod::new(pos[j], theta[j], len[j], width))` for every `j` in
/// order (the slices have equal lengths), bit for bit, with the axes'
/// sines and cosines computed a batch at a time in vector lanes
/// ([`crate::trig::sin_cos_slice`]): [`fill_rods`]'s rods, for cells whose
/// values lie in contiguous slices already (a pass that has just computed
/// them, see [`crate::neighbour_list::RodWriter`]).
#[inline]
pub fn build_rods(
    pos: &[DVec2],
    theta: &[f64],
    len: &[f64],
    width: f64,
    mut put: impl FnMut(usize, Rod),
) {
    const BATCH: usize = 256;
    let n = pos.len();
    assert!(theta.len() == n && len.len() == n);
    let (mut sin, mut cos) = ([0.0; BATCH], [0.0; BATCH]);
    for start in (0..n).step_by(BATCH) {
        let m = BATCH.min(n - start);
        crate::trig::sin_cos_slice(&theta[start..start + m], &mut sin[..m], &mut cos[..m]);
        let (pos, len) = (&pos[start..start + m], &len[start..start + m]);
        let (sin, cos) = (&sin[..m], &cos[..m]);
        for j in 0..m {
            put(
                start + j,
                Rod::with_axis(pos[j], DVec2::new(cos[j], sin[j]), len[j], width),
            );
        }
    }
}

/// Columns per strip of the grid's order: the rods are sorted by vertical
/// strips of this many grid columns, then by row, then by column. A rod's
/// partners then lie a strip row's worth of rods away in the sorted order
/// (about 16 × 1.5 rods at the paper's density), not a whole row's (which
/// grows as √N): the force kernel's partner rods stay in the L1 cache, and
/// most reactions stay inside the kernel's chunk.
pub const STRIP: usize = 16;

/// Largest number of grid cells the grid may allocate; a colony spread wider
/// than this (cells flung far apart by an unstable step) is an error.
pub const MAX_GRID_CELLS: usize = 1 << 26;

/// Why a grid could not be built.
#[derive(Debug, Clone, PartialEq)]
pub enum GridError {
    /// A position is not finite.
    NonFinite {
        /// Packed index of the offending cell.
        index: usize,
    },
    /// The cells span more grid cells than [`MAX_GRID_CELLS`].
    TooSpread {
        /// Width of the bounding box in `d`.
        width: f64,
        /// Height of the bounding box in `d`.
        height: f64,
    },
}

impl std::fmt::Display for GridError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            GridError::NonFinite { index } => write!(f, "cell {index} has a non-finite position"),
            GridError::TooSpread { width, height } => write!(
                f,
                "cells are spread over {width:.3e} d × {height:.3e} d, too wide for the neighbour grid"
            ),
        }
    }
}

/// A uniform cell list over the rods, sized to the largest interaction range.
#[derive(Resource, Default, Clone, Debug)]
pub struct NeighbourGrid {
    /// Rods sorted by grid cell (in [`NeighbourGrid::cell_index`] order), stable within a cell.
    pub rods: Vec<Rod>,
    /// Centre x of each sorted rod (a packed copy for the candidate scan).
    pub cx: Vec<f64>,
    /// Centre y of each sorted rod.
    pub cy: Vec<f64>,
    /// `h + d/2` of each sorted rod: two rods can touch only if their
    /// centres are closer than the sum of their `radius` values.
    pub radius: Vec<f64>,
    /// Packed index (into [`CellState`]) of each sorted rod.
    pub source: Vec<u32>,
    /// `cell_start[c]..cell_start[c + 1]` are the sorted rods in grid cell
    /// `c` (numbered by [`Self::cell_index`]).
    pub cell_start: Vec<u32>,
    /// Grid columns.
    pub nx: usize,
    /// Grid rows.
    pub ny: usize,
    /// Side of a grid cell in `d`.
    pub cell_size: f64,
    /// Lower-left corner of the grid.
    pub origin: DVec2,
    /// Largest axis half-length (plus half the skin): the reach of a rod `i`
    /// is `h_i + hmax + d`.
    pub hmax: f64,
    /// Width `d` the grid was built for.
    pub width: f64,
    scratch_cell: Vec<u32>,
}

/// Extra margin added to the reach of every rod, in `d`, so that candidate
/// pairs stay valid for the small moves within one step.
pub const GRID_SKIN: f64 = 0.1;

impl NeighbourGrid {
    /// Rebuild from packed state: O(N) counting sort by grid cell.
    pub fn rebuild(&mut self, state: &CellState, width: f64) -> Result<(), GridError> {
        self.rebuild_with_margin(state, width, 0.0)
    }

    /// Rebuild so that [`Self::near_pairs`] finds every pair whose centres
    /// are closer than `h_i + h_j + d + margin`.
    pub fn rebuild_with_margin(
        &mut self,
        state: &CellState,
        width: f64,
        margin: f64,
    ) -> Result<(), GridError> {
        let n = state.len();
        self.rods.clear();
        self.cx.clear();
        self.cy.clear();
        self.radius.clear();
        self.source.clear();
        self.cell_start.clear();
        self.scratch_cell.clear();
        if n == 0 {
            self.nx = 0;
            self.ny = 0;
            self.cell_start.push(0);
            return Ok(());
        }
        let mut lo = DVec2::splat(f64::INFINITY);
        let mut hi = DVec2::splat(f64::NEG_INFINITY);
        let mut lmax: f64 = width;
        for (i, (&p, &l)) in state.pos.iter().zip(&state.len).enumerate() {
            if !p.is_finite() || !l.is_finite() {
                return Err(GridError::NonFinite { index: i });
            }
            lo = lo.min(p);
            hi = hi.max(p);
            lmax = lmax.max(l);
        }
        // Two rods interact only if their centres are closer than
        // h_i + h_j + d <= h_i + h_max + d. Grid cells are a quarter of the
        // longest rod (at least d); each rod scans the block of cells that
        // covers its own reach, so short rods scan far fewer candidates.
        let size = (0.25 * lmax).max(width);
        let hmax = 0.5 * (lmax - width).max(0.0);
        self.hmax = hmax + 0.5 * GRID_SKIN * width + margin;
        let span = hi - lo;
        let nx = (span.x / size).floor() as usize + 1;
        let ny = (span.y / size).floor() as usize + 1;
        let strips = nx.div_ceil(STRIP);
        let cells = strips.saturating_mul(STRIP).saturating_mul(ny);
        if cells > MAX_GRID_CELLS {
            return Err(GridError::TooSpread {
                width: span.x,
                height: span.y,
            });
        }
        self.nx = nx;
        self.ny = ny;
        self.cell_size = size;
        self.origin = lo;
        self.width = width;
        let inv = 1.0 / size;
        self.cell_start.resize(cells + 1, 0);
        for &p in &state.pos {
            let cx = (((p.x - lo.x) * inv) as usize).min(nx - 1);
            let cy = (((p.y - lo.y) * inv) as usize).min(ny - 1);
            let c = self.cell_index(cx, cy) as u32;
            self.scratch_cell.push(c);
            self.cell_start[c as usize + 1] += 1;
        }
        for c in 0..cells {
            self.cell_start[c + 1] += self.cell_start[c];
        }
        self.rods.resize(n, Rod::default());
        self.cx.resize(n, 0.0);
        self.cy.resize(n, 0.0);
        self.radius.resize(n, 0.0);
        self.source.resize(n, 0);
        // Fill with a running cursor per cell (reuse the start array shifted by one).
        let mut cursor: Vec<u32> = self.cell_start[..cells].to_vec();
        for i in 0..n {
            let c = self.scratch_cell[i] as usize;
            let k = cursor[c] as usize;
            cursor[c] += 1;
            self.source[k] = i as u32;
        }
        fill_rods(
            &mut self.rods,
            |k| self.source[k] as usize,
            state,
            width,
            n >= PREFETCH_MIN_CELLS,
        );
        for (k, rod) in self.rods.iter().enumerate() {
            self.cx[k] = rod.c.x;
            self.cy[k] = rod.c.y;
            self.radius[k] = rod.h + 0.5 * (width + margin);
        }
        Ok(())
    }

    /// Call `f(a, b)` for each strip and row of the block of grid cells
    /// covering sorted rod `i`'s reach `h_i + hmax + d`: the rods `a..b` (in
    /// sorted order) have their centres in that row's part of the block in
    /// that strip. Strips go left to right and rows bottom to top, so the
    /// candidates come in a fixed order, ascending; `i` itself is among them.
    #[inline]
    pub fn for_each_candidate_run(&self, i: usize, mut f: impl FnMut(usize, usize)) {
        let rod = &self.rods[i];
        let reach = rod.h + self.hmax + self.width;
        let inv = 1.0 / self.cell_size;
        let rel = rod.c - self.origin;
        let cell = |v: f64, n: usize| ((v * inv).max(0.0) as usize).min(n - 1);
        let x0 = cell(rel.x - reach, self.nx);
        let x1 = cell(rel.x + reach, self.nx);
        let y0 = cell(rel.y - reach, self.ny);
        let y1 = cell(rel.y + reach, self.ny);
        for strip in x0 / STRIP..=x1 / STRIP {
            // The block's columns in this strip, of one row, are contiguous
            // in the sorted order.
            let (from, to) = (x0.max(strip * STRIP), x1.min(strip * STRIP + STRIP - 1));
            for y in y0..=y1 {
                let a = self.cell_start[self.cell_index(from, y)] as usize;
                let b = self.cell_start[self.cell_index(to, y) + 1] as usize;
                f(a, b);
            }
        }
    }

    /// Number of grid cell (`cx`, `cy`) in the sorted order: by strip of
    /// [`STRIP`] columns, then row, then column. The last strip is padded
    /// with empty columns.
    #[inline(always)]
    pub fn cell_index(&self, cx: usize, cy: usize) -> usize {
        (cx / STRIP * self.ny + cy) * STRIP + cx % STRIP
    }

    /// Collect every sorted rod `m != i`, `m >= first`, whose centre is
    /// closer to `i`'s than the sum of their radii (`h + d/2`), the pairs
    /// that can touch, into `buf[..count]` in a fixed order, and return
    /// `count`. A branch-free scan over packed coordinates; `buf` only grows.
    #[inline]
    pub fn near_pairs(&self, i: usize, first: usize, buf: &mut Vec<u32>) -> usize {
        let (x, y, r) = (self.cx[i], self.cy[i], self.radius[i]);
        let mut n = 0;
        self.for_each_candidate_run(i, |a, b| {
            let a = a.max(first);
            if a >= b {
                return;
            }
            if buf.len() < n + (b - a) {
                buf.resize(2 * (n + (b - a)), 0);
            }
            for m in a..b {
                let dx = x - self.cx[m];
                let dy = y - self.cy[m];
                let reach = r + self.radius[m];
                let keep = (dx * dx + dy * dy < reach * reach) & (m != i);
                // Always written; kept only if `n` advances.
                buf[n] = m as u32;
                n += keep as usize;
            }
        });
        n
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

    #[test]
    fn cell_slices_cut_into_chunks_cover_every_cell_once() {
        let mut state = CellState::default();
        for k in 0..10u32 {
            state.push(
                Entity::from_raw_u32(k + 1).unwrap(),
                DVec2::new(k as f64, 0.0),
                0.1 * k as f64,
                1.0 + k as f64,
                0.5,
                (k % 2) as u16,
            );
        }
        for (size, lens) in [(4, vec![4, 4, 2]), (5, vec![5, 5]), (20, vec![10])] {
            let pieces = state.slices_mut().chunks(size);
            assert_eq!(pieces.iter().map(|p| p.len()).collect::<Vec<_>>(), lens);
            for (c, piece) in pieces.into_iter().enumerate() {
                for k in 0..piece.len() {
                    let i = c * size + k;
                    assert_eq!(piece.pos[k].x, i as f64);
                    assert_eq!(piece.entity[k], Entity::from_raw_u32(i as u32 + 1).unwrap());
                    piece.len[k] = -1.0;
                }
            }
            assert!(state.len.iter().all(|&l| l == -1.0));
            state
                .len
                .iter_mut()
                .enumerate()
                .for_each(|(k, l)| *l = 1.0 + k as f64);
        }
        assert!(CellState::default().slices_mut().chunks(4).is_empty());
    }

    #[test]
    fn grid_finds_every_pair_within_range() {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(3);
        let mut state = CellState::default();
        for _ in 0..400 {
            let p = DVec2::new(rng.random_range(0.0..40.0), rng.random_range(0.0..25.0));
            state.push(
                Entity::PLACEHOLDER,
                p,
                rng.random_range(0.0..6.3),
                rng.random_range(0.5..6.0),
                0.0,
                0,
            );
        }
        let mut grid = NeighbourGrid::default();
        grid.rebuild(&state, 1.0).unwrap();
        let n = state.len();
        for k in 0..n {
            let i = grid.source[k] as usize;
            let mut found = vec![false; n];
            let mut near = Vec::new();
            let count = grid.near_pairs(k, 0, &mut near);
            for &m in &near[..count] {
                found[grid.source[m as usize] as usize] = true;
            }
            for (j, &seen) in found.iter().enumerate() {
                let reach =
                    0.5 * (state.len[i] - 1.0).max(0.0) + 0.5 * (state.len[j] - 1.0).max(0.0) + 1.0;
                if i != j && (state.pos[i] - state.pos[j]).length() < reach {
                    assert!(seen, "pair {i},{j} missed");
                }
            }
        }
    }

    #[test]
    fn fill_rods_gives_rod_new_bit_for_bit() {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(11);
        let mut state = CellState::default();
        for _ in 0..1000 {
            let p = DVec2::new(rng.random_range(-50.0..50.0), rng.random_range(-50.0..50.0));
            let theta = rng.random_range(-300.0..300.0);
            state.push(
                Entity::PLACEHOLDER,
                p,
                theta,
                rng.random_range(0.5..9.0),
                0.0,
                0,
            );
        }
        // In a scrambled order, over more than one of its batches.
        let order: Vec<usize> = (0..state.len()).map(|k| (k * 617) % state.len()).collect();
        for ahead in [false, true] {
            let mut rods = vec![Rod::default(); order.len()];
            fill_rods(&mut rods, |k| order[k], &state, 1.0, ahead);
            for (rod, &i) in rods.iter().zip(&order) {
                let want = Rod::new(state.pos[i], state.theta[i], state.len[i], 1.0);
                assert_eq!(
                    (rod.c, rod.u.x.to_bits(), rod.u.y.to_bits(), rod.h),
                    (want.c, want.u.x.to_bits(), want.u.y.to_bits(), want.h)
                );
            }
        }
    }

    #[test]
    fn non_finite_positions_are_reported() {
        let mut state = CellState::default();
        state.push(
            Entity::PLACEHOLDER,
            DVec2::new(f64::NAN, 0.0),
            0.0,
            1.0,
            0.0,
            0,
        );
        let mut grid = NeighbourGrid::default();
        assert_eq!(
            grid.rebuild(&state, 1.0),
            Err(GridError::NonFinite { index: 0 })
        );
    }
}
