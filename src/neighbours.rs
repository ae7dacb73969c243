//! The neighbour stage: pack the cells into contiguous arrays and build a
//! uniform cell list (grid) over them.
//!
//! The packed arrays ([`CellState`]) are in ECS query order, which is
//! deterministic (spawn order). The grid sorts a copy of the rods by grid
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

    /// Empty every array, keeping their capacity.
    pub fn clear(&mut self) {
        self.entity.clear();
        self.pos.clear();
        self.theta.clear();
        self.len.clear();
        self.rate.clear();
        self.pop.clear();
    }

    /// Append one cell.
    pub fn push(&mut self, entity: Entity, pos: DVec2, theta: f64, len: f64, rate: f64, pop: u16) {
        self.entity.push(entity);
        self.pos.push(pos);
        self.theta.push(theta);
        self.len.push(len);
        self.rate.push(rate);
        self.pop.push(pop);
    }
}

/// A rod as the contact kernel sees it: centre, unit axis, axis half-length.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Rod {
    /// Centre.
    pub c: DVec2,
    /// Unit axis direction.
    pub u: DVec2,
    /// Half-length of the axis segment, `max(l − d, 0) / 2`.
    pub h: f64,
    /// Tip-to-tip length `l`.
    pub l: f64,
}

impl Rod {
    /// The rod of a cell of length `l` at `c` with angle `theta`, for width `d`.
    #[inline]
    pub fn new(c: DVec2, theta: f64, l: f64, d: f64) -> Self {
        let (s, co) = theta.sin_cos();
        Self {
            c,
            u: DVec2::new(co, s),
            h: 0.5 * (l - d).max(0.0),
            l,
        }
    }
}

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
    /// Rods sorted by grid cell (row-major), stable within a cell.
    pub rods: Vec<Rod>,
    /// Packed index (into [`CellState`]) of each sorted rod.
    pub source: Vec<u32>,
    /// Grid cell of each sorted rod.
    pub cell_of: Vec<u32>,
    /// `cell_start[c]..cell_start[c + 1]` are the sorted rods in grid cell `c`.
    pub cell_start: Vec<u32>,
    /// Grid columns.
    pub nx: usize,
    /// Grid rows.
    pub ny: usize,
    /// Side of a grid cell in `d`.
    pub cell_size: f64,
    /// Lower-left corner of the grid.
    pub origin: DVec2,
    scratch_cell: Vec<u32>,
}

/// Extra margin added to the grid cell size beyond the longest rod, in `d`,
/// so that candidate pairs stay valid for the small moves within one step.
pub const GRID_SKIN: f64 = 0.1;

impl NeighbourGrid {
    /// Rebuild from packed state: O(N) counting sort by grid cell.
    pub fn rebuild(&mut self, state: &CellState, width: f64) -> Result<(), GridError> {
        let n = state.len();
        self.rods.clear();
        self.source.clear();
        self.cell_of.clear();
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
        // h_i + h_j + d <= l_max, so 3x3 neighbourhoods of cells of side
        // >= l_max hold every candidate.
        let size = lmax + GRID_SKIN * width;
        let span = hi - lo;
        let nx = (span.x / size).floor() as usize + 1;
        let ny = (span.y / size).floor() as usize + 1;
        if nx.saturating_mul(ny) > MAX_GRID_CELLS {
            return Err(GridError::TooSpread {
                width: span.x,
                height: span.y,
            });
        }
        self.nx = nx;
        self.ny = ny;
        self.cell_size = size;
        self.origin = lo;
        let inv = 1.0 / size;
        self.cell_start.resize(nx * ny + 1, 0);
        for &p in &state.pos {
            let cx = (((p.x - lo.x) * inv) as usize).min(nx - 1);
            let cy = (((p.y - lo.y) * inv) as usize).min(ny - 1);
            let c = (cy * nx + cx) as u32;
            self.scratch_cell.push(c);
            self.cell_start[c as usize + 1] += 1;
        }
        for c in 0..nx * ny {
            self.cell_start[c + 1] += self.cell_start[c];
        }
        self.rods.resize(n, Rod::default());
        self.source.resize(n, 0);
        self.cell_of.resize(n, 0);
        // Fill with a running cursor per cell (reuse the start array shifted by one).
        let mut cursor: Vec<u32> = self.cell_start[..nx * ny].to_vec();
        for i in 0..n {
            let c = self.scratch_cell[i] as usize;
            let k = cursor[c] as usize;
            cursor[c] += 1;
            self.rods[k] = Rod::new(state.pos[i], state.theta[i], state.len[i], width);
            self.source[k] = i as u32;
            self.cell_of[k] = c as u32;
        }
        Ok(())
    }

    /// Call `f(k)` for every sorted rod `k` in the 3x3 block of grid cells around grid cell `cell`,
    /// in a fixed order (rows bottom to top, columns left to right, rods in sorted order).
    #[inline]
    pub fn for_each_candidate(&self, cell: u32, mut f: impl FnMut(usize)) {
        let cell = cell as usize;
        let cx = cell % self.nx;
        let cy = cell / self.nx;
        let x0 = cx.saturating_sub(1);
        let x1 = (cx + 1).min(self.nx - 1);
        let y0 = cy.saturating_sub(1);
        let y1 = (cy + 1).min(self.ny - 1);
        for y in y0..=y1 {
            // Cells x0..=x1 of one row are contiguous in the sorted order.
            let a = self.cell_start[y * self.nx + x0] as usize;
            let b = self.cell_start[y * self.nx + x1 + 1] as usize;
            for k in a..b {
                f(k);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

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
            grid.for_each_candidate(grid.cell_of[k], |m| found[grid.source[m] as usize] = true);
            for (j, &seen) in found.iter().enumerate() {
                let reach =
                    0.5 * (state.len[i] - 1.0).max(0.0) + 0.5 * (state.len[j] - 1.0).max(0.0) + 1.0;
                if (state.pos[i] - state.pos[j]).length() < reach {
                    assert!(seen, "pair {i},{j} missed");
                }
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
