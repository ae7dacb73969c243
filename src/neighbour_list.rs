//! A neighbour list with a skin (Verlet list): the pairs of rods whose axes
//! are closer than `d + skin`, found with the grid and kept until some rod
//! point has moved more than `skin / 2` (or cells divided). Between rebuilds
//! the force kernel evaluates only those pairs, instead of scanning every
//! grid candidate each step.
//!
//! Why it is exact: the distance between two axes changes by at most the
//! sum of the largest moves of their points (`|Δr| + |Δθ| l/2 + Δl/2`); with
//! every rod's move at most `skin/2`, a pair that was `d + skin` or more
//! apart cannot have come closer than `d`.

use crate::geometry::closest_points_segments;
use crate::mechanics::{Contact, ContactForces, ContactLaw, Partners, for_each_contact_in};
use crate::neighbours::{CellState, GridError, NeighbourGrid, Rod};
use bevy_ecs::prelude::*;
use bevy_tasks::TaskPool;

/// Default skin of the neighbour list, in `d`.
pub const DEFAULT_SKIN: f64 = 0.2;

/// The neighbour list, as a resource of the step pipeline.
#[derive(Resource, Debug, Clone)]
pub struct NeighbourList {
    /// Skin in `d`: pairs closer than `d + skin` are listed.
    pub skin: f64,
    /// Rebuilds so far.
    pub rebuilds: u64,
    grid: NeighbourGrid,
    entities: Vec<Entity>,
    reference: CellState,
    start: Vec<u32>,
    partners: Vec<u32>,
    rods: Vec<Rod>,
    near: Vec<u32>,
}

impl Default for NeighbourList {
    fn default() -> Self {
        Self::new(DEFAULT_SKIN)
    }
}

impl NeighbourList {
    /// An empty list with `skin` (in `d`).
    pub fn new(skin: f64) -> Self {
        Self {
            skin,
            rebuilds: 0,
            grid: NeighbourGrid::default(),
            entities: Vec::new(),
            reference: CellState::default(),
            start: Vec::new(),
            partners: Vec::new(),
            rods: Vec::new(),
            near: Vec::new(),
        }
    }

    /// Whether the list still holds every pair that can touch in `state`.
    pub fn is_valid_for(&self, state: &CellState, width: f64) -> bool {
        if self.entities != state.entity || self.reference.len() != state.len() {
            return false;
        }
        let limit = 0.5 * self.skin * width;
        let r = &self.reference;
        (0..state.len()).all(|i| {
            let moved = (state.pos[i] - r.pos[i]).length()
                + 0.5 * (state.theta[i] - r.theta[i]).abs() * state.len[i].max(r.len[i])
                + 0.5 * (state.len[i] - r.len[i]).abs();
            moved <= limit
        })
    }

    /// Rebuild the list for `state`.
    pub fn rebuild(&mut self, state: &CellState, width: f64) -> Result<(), GridError> {
        let margin = self.skin * width;
        self.grid.rebuild_with_margin(state, width, margin)?;
        self.entities.clone_from(&state.entity);
        self.reference.clone_from(state);
        self.start.clear();
        self.partners.clear();
        let reach = width + margin;
        for k in 0..self.grid.rods.len() {
            self.start.push(self.partners.len() as u32);
            let a = self.grid.rods[k];
            let count = self.grid.near_pairs(k, k + 1, &mut self.near);
            for &m in &self.near[..count] {
                let b = &self.grid.rods[m as usize];
                let cp = closest_points_segments(a.c, a.u, a.h, b.c, b.u, b.h);
                if (cp.on_a - cp.on_b).length_squared() < reach * reach {
                    self.partners.push(m);
                }
            }
        }
        self.start.push(self.partners.len() as u32);
        self.rebuilds += 1;
        Ok(())
    }

    /// Make the list valid for `state` (rebuilding if needed) and set the
    /// rods to `state`'s geometry, in the list's order.
    pub fn update(&mut self, state: &CellState, width: f64) -> Result<(), GridError> {
        if let Some(i) = (0..state.len()).find(|&i| {
            !(state.pos[i].is_finite() && state.theta[i].is_finite() && state.len[i].is_finite())
        }) {
            return Err(GridError::NonFinite { index: i });
        }
        if !self.is_valid_for(state, width) {
            self.rebuild(state, width)?;
        }
        self.rods.clear();
        for &i in &self.grid.source {
            let i = i as usize;
            self.rods
                .push(Rod::new(state.pos[i], state.theta[i], state.len[i], width));
        }
        Ok(())
    }

    /// Listed pairs.
    pub fn pairs(&self) -> usize {
        self.partners.len()
    }

    /// Contact forces of `state` into `out`.
    pub fn forces(
        &mut self,
        state: &CellState,
        law: &ContactLaw,
        pool: Option<&TaskPool>,
        out: &mut ContactForces,
    ) -> Result<(), GridError> {
        self.update(state, law.width)?;
        self.evaluate(law, pool, out);
        Ok(())
    }

    /// Contact forces of the state of the last [`Self::update`] into `out`.
    pub fn evaluate(&self, law: &ContactLaw, pool: Option<&TaskPool>, out: &mut ContactForces) {
        out.compute_with(
            &self.rods,
            &self.grid.source,
            self.partners_list(),
            law,
            pool,
        );
    }

    fn partners_list(&self) -> Partners<'_> {
        Partners::List {
            start: &self.start,
            partners: &self.partners,
        }
    }

    /// Call `f(i, j, contact)` for every overlapping pair of `state` (packed
    /// indices), in a fixed order.
    pub fn for_each_contact(
        &mut self,
        state: &CellState,
        law: &ContactLaw,
        f: impl FnMut(usize, usize, Contact),
    ) -> Result<(), GridError> {
        self.update(state, law.width)?;
        for_each_contact_in(&self.rods, &self.grid.source, self.partners_list(), law, f);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec2;
    use rand::{RngExt, SeedableRng};

    fn cluster(seed: u64, n: usize) -> CellState {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
        let mut s = CellState::default();
        for _ in 0..n {
            let p = DVec2::new(rng.random_range(0.0..30.0), rng.random_range(0.0..30.0));
            s.push(
                Entity::from_raw_u32(s.len() as u32 + 1).unwrap(),
                p,
                rng.random_range(0.0..6.3),
                rng.random_range(1.0..8.0),
                1e-3,
                0,
            );
        }
        s
    }

    #[test]
    fn list_forces_equal_grid_forces_and_survive_small_moves() {
        let law = ContactLaw::new(1.0, 100.0);
        let mut state = cluster(4, 400);
        let mut list = NeighbourList::new(0.2);
        let (mut by_list, mut by_grid) = (ContactForces::default(), ContactForces::default());
        let mut grid = NeighbourGrid::default();
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(9);
        for round in 0..20 {
            list.forces(&state, &law, None, &mut by_list).unwrap();
            grid.rebuild(&state, 1.0).unwrap();
            by_grid.compute(&grid, &law, None);
            let scale: f64 = by_grid.force.iter().map(|f| f.length()).sum();
            assert!(scale > 0.0);
            for i in 0..state.len() {
                let df = (by_list.force[i] - by_grid.force[i]).length();
                let dt = (by_list.torque[i] - by_grid.torque[i]).abs();
                assert!(
                    df <= 1e-12 * scale && dt <= 1e-12 * scale,
                    "round {round}, cell {i}: {df} {dt}"
                );
            }
            // Small moves: a drift of 0.015 d per round in a direction of
            // each cell's own, plus jitter and a little rotation.
            for i in 0..state.len() {
                let dir = i as f64;
                state.pos[i] += 0.015 * DVec2::new(dir.cos(), dir.sin())
                    + DVec2::new(
                        rng.random_range(-0.005..0.005),
                        rng.random_range(-0.005..0.005),
                    );
                state.theta[i] += rng.random_range(-0.002..0.002);
                state.len[i] += 1e-3;
            }
        }
        // Drifts of 0.3 d in total, half the skin (0.1 d) at a time: the list
        // was rebuilt several times, but far from every round.
        assert!(
            list.rebuilds >= 2 && list.rebuilds < 20,
            "{} rebuilds",
            list.rebuilds
        );
    }

    #[test]
    fn a_change_of_cells_rebuilds_the_list() {
        let law = ContactLaw::new(1.0, 100.0);
        let mut state = cluster(5, 50);
        let mut list = NeighbourList::new(0.2);
        let mut out = ContactForces::default();
        list.forces(&state, &law, None, &mut out).unwrap();
        list.forces(&state, &law, None, &mut out).unwrap();
        assert_eq!(list.rebuilds, 1);
        state.push(
            Entity::from_raw_u32(999).unwrap(),
            DVec2::new(5.0, 5.0),
            0.0,
            2.0,
            0.0,
            0,
        );
        list.forces(&state, &law, None, &mut out).unwrap();
        assert_eq!(list.rebuilds, 2);
        assert_eq!(out.force.len(), 51);
    }
}
