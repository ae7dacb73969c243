//! Contact mechanics: the Hertz contact between two rods and the force
//! kernel that sums every cell's contacts.
//!
//! For cells `i`, `j` with closest axis points `p_i`, `p_j` at distance `δ`,
//! the overlap is `h = d − δ` and, when `h > 0`,
//! `F_ij = F0 · d^½ · h^{3/2} · n̂_ij` with `n̂_ij = (p_i − p_j)/δ`, acting at
//! `p_i`; its torque on `i` is `(p_i − r_i) × F_ij`. Axes that cross
//! (`δ = 0`) push along the normal of the other axis, towards the cell's own
//! centre.
//!
//! The kernel computes every pair from both sides: each cell sums its own
//! contacts in the grid's fixed order, so the result is bit-identical for any
//! number of threads.

use crate::geometry::closest_points_segments;
use crate::neighbours::{NeighbourGrid, Rod};
use bevy_ecs::prelude::*;
use bevy_tasks::TaskPool;
use glam::DVec2;

/// The contact law's constants, derived from [`crate::params::Physics`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContactLaw {
    /// Width `d`.
    pub width: f64,
    /// `F0 · d^½`.
    pub prefactor: f64,
}

impl ContactLaw {
    /// The law for width `d` and stiffness `F0`.
    pub fn new(width: f64, stiffness: f64) -> Self {
        Self {
            width,
            prefactor: stiffness * width.sqrt(),
        }
    }
}

/// One contact as seen from cell `a`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Contact {
    /// Force on `a` (the force on `b` is its negative).
    pub force: DVec2,
    /// Contact point on `a`'s axis, `p_a`.
    pub point: DVec2,
    /// Overlap `h = d − δ > 0`.
    pub overlap: f64,
}

/// Below this axis distance (in units of `d`) two axes count as crossing.
pub const CROSSING_EPS: f64 = 1e-12;

/// The contact of rod `a` with rod `b`, or `None` when they do not overlap.
#[inline]
pub fn contact(a: &Rod, b: &Rod, law: &ContactLaw) -> Option<Contact> {
    let d = law.width;
    let reach = a.h + b.h + d;
    let sep = a.c - b.c;
    if sep.length_squared() >= reach * reach {
        return None;
    }
    let cp = closest_points_segments(a.c, a.u, a.h, b.c, b.u, b.h);
    let gap = cp.on_a - cp.on_b;
    let dist2 = gap.length_squared();
    if dist2 >= d * d {
        return None;
    }
    let dist = dist2.sqrt();
    let normal = if dist > CROSSING_EPS * d {
        gap / dist
    } else {
        // Crossed axes: push along the other axis' normal, towards our centre.
        let n = if b.h > 0.0 { b.u.perp() } else { a.u.perp() };
        let towards = if (a.c - cp.on_a).length_squared() > 0.0 {
            a.c - cp.on_a
        } else {
            sep
        };
        if n.dot(towards) < 0.0 { -n } else { n }
    };
    let overlap = d - dist;
    let magnitude = law.prefactor * overlap * overlap.sqrt();
    Some(Contact {
        force: magnitude * normal,
        point: cp.on_a,
        overlap,
    })
}

/// Net contact force and torque on every cell, in packed ([`crate::neighbours::CellState`]) order.
#[derive(Resource, Default, Clone, Debug)]
pub struct ContactForces {
    /// Net force `F_i`.
    pub force: Vec<DVec2>,
    /// Net torque `τ_i` (z component).
    pub torque: Vec<f64>,
    sorted: Vec<(DVec2, f64)>,
}

/// Cells per parallel task in the force kernel.
pub const KERNEL_CHUNK: usize = 512;

/// Sum the contact force and torque of sorted rod `k` over its grid neighbours.
#[inline]
fn sum_contacts(grid: &NeighbourGrid, k: usize, law: &ContactLaw) -> (DVec2, f64) {
    let a = &grid.rods[k];
    let mut f = DVec2::ZERO;
    let mut tau = 0.0;
    grid.for_each_candidate(grid.cell_of[k], |m| {
        if m != k
            && let Some(c) = contact(a, &grid.rods[m], law)
        {
            f += c.force;
            tau += (c.point - a.c).perp_dot(c.force);
        }
    });
    (f, tau)
}

impl ContactForces {
    /// Evaluate every cell's contacts on `grid`, using `pool` when given
    /// (the result does not depend on it).
    pub fn compute(&mut self, grid: &NeighbourGrid, law: &ContactLaw, pool: Option<&TaskPool>) {
        let n = grid.rods.len();
        self.sorted.clear();
        self.sorted.resize(n, (DVec2::ZERO, 0.0));
        match pool {
            Some(pool) if n > KERNEL_CHUNK => {
                pool.scope(|s| {
                    for (chunk, out) in self.sorted.chunks_mut(KERNEL_CHUNK).enumerate() {
                        s.spawn(async move {
                            let base = chunk * KERNEL_CHUNK;
                            for (o, slot) in out.iter_mut().enumerate() {
                                *slot = sum_contacts(grid, base + o, law);
                            }
                        });
                    }
                });
            }
            _ => {
                for (k, slot) in self.sorted.iter_mut().enumerate() {
                    *slot = sum_contacts(grid, k, law);
                }
            }
        }
        self.force.clear();
        self.force.resize(n, DVec2::ZERO);
        self.torque.clear();
        self.torque.resize(n, 0.0);
        for (k, &(f, t)) in self.sorted.iter().enumerate() {
            let i = grid.source[k] as usize;
            self.force[i] = f;
            self.torque[i] = t;
        }
    }
}
