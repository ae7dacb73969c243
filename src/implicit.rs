//! Backward (implicit) Euler for the stiff contact mechanics.
//!
//! Overdamped mechanics is a gradient flow: with `q_i = (x_i, y_i, θ_i)` and
//! the friction matrix `D_i = diag(ζ l, ζ l, ζ l³/12)`, the equations of motion
//! are `D q̇ = F(q)`, `F = −∇U` the generalized contact forces of the Hertz
//! energy `U = Σ (2/5) F0 √d h^{5/2}`. One backward-Euler step of size `h`
//! solves
//!
//! ```text
//! R(q) = D (q − q_n) / h − F(q) = 0        (lengths at t_n + h: growth is linear)
//! ```
//!
//! for `q_{n+1}` (for a conservative law, the minimum of
//! `|q − q_n|²_D / (2h) + U(q)`). The step is stable at any size, so its
//! size is set by accuracy and by Newton's convergence, not by the contacts'
//! stiffness, which limits every explicit method (MODEL.md §4).
//!
//! `R = 0` is solved by Newton's method. Its Jacobian is `D/h + Σ_c K_c`,
//! with `K_c` the contact law's own derivative for contact `c`, by central
//! differences (`linearize_pair`), symmetrized and projected onto its
//! positive semi-definite part (`psd_part`): the negative stiffness of a
//! compressed contact and the law's non-conservative part (the near-parallel
//! rule) would make the matrix indefinite at long steps. Each correction is
//! found by conjugate gradients with the 3×3 block-Jacobi preconditioner; a
//! per-cell trust region and a halving of a cell's corrections when they
//! turn back (the law's kinks) keep the iteration from diverging. The
//! contacts are linearized on the pool in fixed chunks and the solve runs in
//! a fixed order, so the result is the same for any number of threads.
//!
//! With a tolerance, the step size is adaptive: the local error of backward
//! Euler, `h²/(h + h_prev) |q̇_{n+1} − q̇_n|` from the velocities of this step
//! and the last, is measured at rod points (`|Δr| + |Δθ| (l − d)/2` per
//! cell: a round cell's angle moves no point of it), reduced by the root
//! mean square over the cells, and kept below the tolerance. A cell that
//! divided at the last step's end is left out (the division is a
//! discontinuity of its motion). A step above the tolerance, one whose
//! Newton iteration does not converge, or one that breaks the guard's move
//! limit is rejected and retried smaller. Steps end on output frames but
//! not at divisions: a cell that passed its division length during a step
//! divides at the step's end as of its exact division time
//! ([`crate::growth::as_of_division`]).

use crate::integrate::{
    Dynamics, MethodKind, StepError, StepLimit, StepReport, Stepper, motion, outline_move,
};
use crate::mechanics::{ContactLaw, contact};
use crate::neighbours::{CellState, Rod};
use glam::DVec2;

/// One contact, linearized: `k[r][c] = −∂f_r/∂q_c` for the generalized
/// forces `f = (F_x, F_y, τ_a, τ_b)` (the force on `a`, `b` takes `−F`, and
/// the two torques) and the coordinates `q = (x_a, y_a, θ_a, θ_b)`. Moving
/// `b` by `δ` is moving `a` by `−δ`, so `b`'s position needs no columns of
/// its own.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Link {
    a: u32,
    b: u32,
    k: [[f64; 4]; 4],
}

/// Step of the finite differences of [`pair_forces`] (in `d` and radians).
const FD_STEP: f64 = 1e-7;

/// `(F_x, F_y, τ_a, τ_b)` of the contact of rods `a` and `b` (zero apart).
fn pair_forces(a: &Rod, b: &Rod, law: &ContactLaw) -> [f64; 4] {
    contact(a, b, law).map_or([0.0; 4], |c| {
        [
            c.force.x,
            c.force.y,
            (c.point - a.c).perp_dot(c.force),
            -(c.other_point - b.c).perp_dot(c.force),
        ]
    })
}

/// The linearization of the contact of rods `a` and `b`, by central
/// differences: the derivative of the contact law itself, including how
/// steeply the point where the force acts moves with the angle of two nearly
/// parallel rods (the near-parallel rule of [`crate::mechanics::contact`]);
/// without that term Newton's method overshoots such a pair's angle and
/// oscillates. Central, not forward, differences: the overlap of two
/// parallel rods has a kink in their angle (either end may come closer), and
/// a one-sided difference there would turn rods that lie side by side.
#[allow(clippy::needless_range_loop)]
fn linearize_pair(a: &Rod, b: &Rod, law: &ContactLaw) -> [[f64; 4]; 4] {
    let e = FD_STEP;
    let turn = |r: &Rod, by: f64| {
        let (s, c) = (r.u.y, r.u.x);
        let (se, ce) = by.sin_cos();
        Rod {
            u: DVec2::new(c * ce - s * se, s * ce + c * se),
            ..*r
        }
    };
    let shift = |r: &Rod, by: DVec2| Rod { c: r.c + by, ..*r };
    let mut k = [[0.0; 4]; 4];
    for c in 0..4 {
        let at = |sign: f64| match c {
            0 => pair_forces(&shift(a, DVec2::new(sign * e, 0.0)), b, law),
            1 => pair_forces(&shift(a, DVec2::new(0.0, sign * e)), b, law),
            2 => pair_forces(&turn(a, sign * e), b, law),
            _ => pair_forces(a, &turn(b, sign * e), law),
        };
        let (plus, minus) = (at(1.0), at(-1.0));
        for r in 0..4 {
            k[r][c] = -(plus[r] - minus[r]) / (2.0 * e);
        }
    }
    k
}

/// Three generalized coordinates (or forces) of one cell: `x`, `y`, `θ`.
type Dof = [f64; 3];

/// How many Newton corrections a step may take before it is rejected.
pub const DEFAULT_MAX_NEWTON: u32 = 12;

/// Newton's tolerance as a fraction of the step's error tolerance.
const NEWTON_FRACTION: f64 = 0.3;

/// Backward Euler with Newton–CG; adaptive when it has a tolerance.
#[derive(Debug, Clone)]
pub struct BackwardEuler {
    /// Largest local error per step (root mean square over the cells, in
    /// `d`); `None`: fixed steps of `dt`.
    pub tolerance: Option<f64>,
    /// Next step to try (the step, when fixed).
    pub dt: f64,
    /// Smallest step before failing.
    pub dt_min: f64,
    /// Largest move of a rod's outline per step
    /// ([`crate::integrate::outline_move`]), in `d` (the guard's limit).
    pub max_move: f64,
    /// Newton stops when its correction moves rod points by less than this
    /// (root mean square over the cells, in `d`).
    pub newton_tolerance: f64,
    /// Newton corrections allowed per step.
    pub max_newton: u32,
    /// Conjugate-gradient iterations stop when the preconditioned residual
    /// fell by this factor.
    pub cg_tolerance: f64,
    /// Newton corrections of the last accepted step.
    pub last_newton: u32,
    /// Conjugate-gradient iterations of the last accepted step, all
    /// corrections together.
    pub last_cg: u32,
    /// The last accepted step's error, relative to the tolerance (0 when fixed).
    pub last_error: f64,
    /// Conjugate-gradient iterations since the stepper was built.
    pub total_cg: u64,
    start: CellState,
    v0: Vec<Dof>,
    /// Whether each cell has a velocity in `v0` from the previous step.
    known: Vec<bool>,
    /// The last accepted step: its size, cells and velocities `Δq / h`.
    previous: Option<Previous>,
    /// What set `dt`, the next trial's size.
    dt_limit: StepLimit,
    /// Per cell, the factor on its Newton corrections, and its last correction.
    damp: Vec<f64>,
    last_x: Vec<Dof>,
    links: Vec<Link>,
    force: Vec<Dof>,
    /// The Newton system's right-hand side, `−R`.
    rhs: Vec<Dof>,
    work: Cg,
}

/// What the error estimate needs of the last accepted step.
#[derive(Debug, Clone, Default)]
struct Previous {
    h: f64,
    entity: Vec<bevy_ecs::entity::Entity>,
    velocity: Vec<Dof>,
    len: Vec<f64>,
}

/// The conjugate-gradient solver's vectors, kept between steps.
#[derive(Debug, Clone, Default)]
struct Cg {
    /// Friction over the step, `D_i / h`.
    mass: Vec<Dof>,
    x: Vec<Dof>,
    r: Vec<Dof>,
    z: Vec<Dof>,
    p: Vec<Dof>,
    q: Vec<Dof>,
    /// Inverses of each cell's diagonal block of `D/h + K`.
    blocks: Vec<[[f64; 3]; 3]>,
}

fn dot(a: &[Dof], b: &[Dof]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(a, b)| a[0] * b[0] + a[1] * b[1] + a[2] * b[2])
        .sum()
}

/// The positive semi-definite part of the symmetric part of `k`: its
/// eigenvalues below zero set to zero (cyclic Jacobi rotations).
#[allow(clippy::needless_range_loop)] // matrix indices read best as indices
fn psd_part(k: &[[f64; 4]; 4]) -> [[f64; 4]; 4] {
    let mut a = [[0.0; 4]; 4];
    for r in 0..4 {
        for c in 0..4 {
            a[r][c] = 0.5 * (k[r][c] + k[c][r]);
        }
    }
    let scale: f64 = (0..4).map(|i| a[i][i].abs()).sum::<f64>();
    let mut v = [[0.0; 4]; 4];
    for (i, row) in v.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for _sweep in 0..12 {
        let off: f64 = (0..4)
            .flat_map(|r| (0..4).map(move |c| (r, c)))
            .filter(|(r, c)| r != c)
            .map(|(r, c)| a[r][c] * a[r][c])
            .sum();
        if off.is_nan() || off <= 1e-30 * scale * scale {
            break;
        }
        for p in 0..3 {
            for q in p + 1..4 {
                if a[p][q] == 0.0 {
                    continue;
                }
                let theta = 0.5 * (a[q][q] - a[p][p]) / a[p][q];
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for row in a.iter_mut() {
                    let (x, y) = (row[p], row[q]);
                    row[p] = c * x - s * y;
                    row[q] = s * x + c * y;
                }
                for col in 0..4 {
                    let (x, y) = (a[p][col], a[q][col]);
                    a[p][col] = c * x - s * y;
                    a[q][col] = s * x + c * y;
                }
                for row in v.iter_mut() {
                    let (x, y) = (row[p], row[q]);
                    row[p] = c * x - s * y;
                    row[q] = s * x + c * y;
                }
            }
        }
    }
    let mut out = [[0.0; 4]; 4];
    for e in 0..4 {
        let lambda = a[e][e];
        if lambda > 0.0 {
            for r in 0..4 {
                for c in 0..4 {
                    out[r][c] += lambda * v[r][e] * v[c][e];
                }
            }
        }
    }
    out
}

/// `out = (D/h + K) v`, `K = Σ_c K_c` the contacts' stiffness.
fn apply(mass: &[Dof], links: &[Link], v: &[Dof], out: &mut [Dof]) {
    for ((o, m), v) in out.iter_mut().zip(mass).zip(v) {
        *o = [m[0] * v[0], m[1] * v[1], m[2] * v[2]];
    }
    for l in links {
        let (a, b) = (l.a as usize, l.b as usize);
        let (va, vb) = (v[a], v[b]);
        let q = [va[0] - vb[0], va[1] - vb[1], va[2], vb[2]];
        let w =
            l.k.map(|row| row[0] * q[0] + row[1] * q[1] + row[2] * q[2] + row[3] * q[3]);
        let oa = &mut out[a];
        oa[0] += w[0];
        oa[1] += w[1];
        oa[2] += w[2];
        let ob = &mut out[b];
        ob[0] -= w[0];
        ob[1] -= w[1];
        ob[2] += w[3];
    }
}

/// The inverse of a symmetric positive definite 3×3 matrix (rows), or
/// the inverse of its diagonal if it is not numerically positive definite.
fn inverse3(m: [[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let c00 = m[1][1] * m[2][2] - m[1][2] * m[2][1];
    let c01 = m[1][2] * m[2][0] - m[1][0] * m[2][2];
    let c02 = m[1][0] * m[2][1] - m[1][1] * m[2][0];
    let det = m[0][0] * c00 + m[0][1] * c01 + m[0][2] * c02;
    let trace_scale = m[0][0] * m[1][1] * m[2][2];
    if det.is_nan() || det <= 1e-12 * trace_scale {
        let mut out = [[0.0; 3]; 3];
        for i in 0..3 {
            out[i][i] = 1.0 / m[i][i];
        }
        return out;
    }
    let inv = 1.0 / det;
    [
        [
            c00 * inv,
            (m[0][2] * m[2][1] - m[0][1] * m[2][2]) * inv,
            (m[0][1] * m[1][2] - m[0][2] * m[1][1]) * inv,
        ],
        [
            c01 * inv,
            (m[0][0] * m[2][2] - m[0][2] * m[2][0]) * inv,
            (m[0][2] * m[1][0] - m[0][0] * m[1][2]) * inv,
        ],
        [
            c02 * inv,
            (m[0][1] * m[2][0] - m[0][0] * m[2][1]) * inv,
            (m[0][0] * m[1][1] - m[0][1] * m[1][0]) * inv,
        ],
    ]
}

fn mul3(m: &[[f64; 3]; 3], v: &Dof) -> Dof {
    m.map(|row| row[0] * v[0] + row[1] * v[1] + row[2] * v[2])
}

impl Cg {
    /// The block-Jacobi preconditioner of `D/h + K`: each cell's own 3×3
    /// block, inverted.
    fn precondition(&mut self, links: &[Link]) {
        self.blocks.clear();
        self.blocks.extend(
            self.mass
                .iter()
                .map(|m| [[m[0], 0.0, 0.0], [0.0, m[1], 0.0], [0.0, 0.0, m[2]]]),
        );
        for l in links {
            let k = &l.k;
            let ba = &mut self.blocks[l.a as usize];
            for r in 0..3 {
                for c in 0..3 {
                    ba[r][c] += k[r][c];
                }
            }
            // b's coordinates enter as (−x_b, −y_b, θ_b) at columns 0, 1, 3.
            let idx = [0, 1, 3];
            let sign = [-1.0, -1.0, 1.0];
            let bb = &mut self.blocks[l.b as usize];
            for r in 0..3 {
                for c in 0..3 {
                    bb[r][c] += sign[r] * sign[c] * k[idx[r]][idx[c]];
                }
            }
        }
        for b in &mut self.blocks {
            *b = inverse3(*b);
        }
    }

    /// Solve `(D/h + K) x = rhs` (`K` symmetric positive semi-definite) by
    /// conjugate gradients with the block-Jacobi preconditioner set by
    /// [`Self::precondition`], to relative tolerance `tol` in the
    /// preconditioned norm, at most `max_iter` iterations; returns the
    /// iterations used and whether it converged.
    fn solve(&mut self, links: &[Link], rhs: &[Dof], tol: f64, max_iter: u32) -> (u32, bool) {
        let n = rhs.len();
        for v in [
            &mut self.x,
            &mut self.r,
            &mut self.z,
            &mut self.p,
            &mut self.q,
        ] {
            v.clear();
            v.resize(n, [0.0; 3]);
        }
        self.r.copy_from_slice(rhs);
        for ((z, r), m) in self.z.iter_mut().zip(&self.r).zip(&self.blocks) {
            *z = mul3(m, r);
        }
        self.p.copy_from_slice(&self.z);
        let mut rz = dot(&self.r, &self.z);
        let stop = rz * tol * tol;
        let mut iterations = 0;
        while rz > stop && rz > 0.0 {
            if iterations == max_iter {
                return (iterations, false);
            }
            iterations += 1;
            apply(&self.mass, links, &self.p, &mut self.q);
            let pq = dot(&self.p, &self.q);
            if pq.is_nan() || pq <= 0.0 {
                return (iterations, false);
            }
            let alpha = rz / pq;
            for i in 0..n {
                for c in 0..3 {
                    self.x[i][c] += alpha * self.p[i][c];
                    self.r[i][c] -= alpha * self.q[i][c];
                }
                self.z[i] = mul3(&self.blocks[i], &self.r[i]);
            }
            let rz_new = dot(&self.r, &self.z);
            let beta = rz_new / rz;
            rz = rz_new;
            for (p, z) in self.p.iter_mut().zip(&self.z) {
                for c in 0..3 {
                    p[c] = z[c] + beta * p[c];
                }
            }
        }
        (iterations, true)
    }
}

/// Largest move of a rod point per Newton correction, in `d`.
const MAX_CORRECTION: f64 = 0.25;
/// Largest turn per Newton correction, in radians.
const MAX_TURN: f64 = 0.3;

/// Conjugate-gradient iterations allowed per Newton correction.
const MAX_CG: u32 = 2000;

impl BackwardEuler {
    /// Backward Euler with fixed step `dt` (`tolerance` `None`) or adaptive
    /// steps from first step `dt` down to `dt_min`, with largest move per
    /// step `max_move`.
    pub fn new(tolerance: Option<f64>, dt: f64, dt_min: f64, max_move: f64) -> Self {
        Self {
            tolerance,
            dt,
            dt_min,
            max_move,
            newton_tolerance: tolerance.map_or(1e-4, |t| NEWTON_FRACTION * t),
            max_newton: DEFAULT_MAX_NEWTON,
            cg_tolerance: 1e-2,
            last_newton: 0,
            last_cg: 0,
            last_error: 0.0,
            total_cg: 0,
            start: CellState::default(),
            v0: Vec::new(),
            known: Vec::new(),
            previous: None,
            dt_limit: StepLimit::Method,
            damp: Vec::new(),
            last_x: Vec::new(),
            links: Vec::new(),
            force: Vec::new(),
            rhs: Vec::new(),
            work: Cg::default(),
        }
    }

    /// The contacts of `state` as links, and the preconditioner.
    fn linearize(
        &mut self,
        state: &CellState,
        dynamics: &mut Dynamics<'_>,
    ) -> Result<(), StepError> {
        let law = *dynamics.law;
        let width = law.width;
        let rod = |i: usize| Rod::new(state.pos[i], state.theta[i], state.len[i], width);
        self.links = dynamics.collect_contacts(state, |a, b, _| {
            Some(Link {
                a: a as u32,
                b: b as u32,
                k: psd_part(&linearize_pair(&rod(a), &rod(b), &law)),
            })
        })?;
        self.work.precondition(&self.links);
        Ok(())
    }

    /// The generalized contact forces of `state` into `self.force` (the force kernel).
    fn forces(&mut self, state: &CellState, dynamics: &mut Dynamics<'_>) -> Result<(), StepError> {
        let f = dynamics.forces_at(state)?;
        self.force.clear();
        self.force
            .extend(f.force.iter().zip(&f.torque).map(|(f, &t)| [f.x, f.y, t]));
        Ok(())
    }

    /// Solve one backward-Euler step of size `h` from `self.start` into
    /// `state`; `Ok(Some((newton, cg)))` when Newton converged.
    fn solve_step(
        &mut self,
        state: &mut CellState,
        dynamics: &mut Dynamics<'_>,
        h: f64,
    ) -> Result<Option<(u32, u32)>, StepError> {
        let friction = dynamics.physics.friction;
        let width = dynamics.physics.width;
        let arm = |l: f64| 0.5 * (l - width).max(0.0);
        let n = state.len();
        // Lengths at the end of the step; positions and angles start at q_n.
        state.clone_from(&self.start);
        for i in 0..n {
            state.len[i] = self.start.len[i] + h * self.start.rate[i];
        }
        self.work.mass.clear();
        self.work.mass.extend(state.len.iter().map(|&l| {
            let t = friction * l / h;
            [t, t, t * l * l / 12.0]
        }));
        let mut cg_total = 0;
        let mut best = f64::INFINITY;
        self.damp.clear();
        self.damp.resize(n, 1.0);
        self.last_x.clear();
        self.last_x.resize(n, [0.0; 3]);
        for newton in 1..=self.max_newton {
            // Cells flung too far apart for the grid: far too large a step.
            // (Reusing the Jacobian over a step's corrections converges so
            // much more slowly on the contacts that it costs more.)
            if self.linearize(state, dynamics).is_err() || self.forces(state, dynamics).is_err() {
                return Ok(None);
            }
            // −R = F − D (q − q_n) / h.
            let mut rhs = std::mem::take(&mut self.rhs);
            rhs.clear();
            rhs.extend((0..n).map(|i| {
                let (m, f) = (self.work.mass[i], self.force[i]);
                let dp = state.pos[i] - self.start.pos[i];
                let dt = state.theta[i] - self.start.theta[i];
                [f[0] - m[0] * dp.x, f[1] - m[1] * dp.y, f[2] - m[2] * dt]
            }));
            let (iterations, _) = self
                .work
                .solve(&self.links, &rhs, self.cg_tolerance, MAX_CG);
            self.rhs = rhs;
            cg_total += iterations;
            let mut sum_sq = 0.0;
            let mut finite = true;
            for i in 0..n {
                let x = self.work.x[i];
                let m = DVec2::new(x[0], x[1]).length() + x[2].abs() * arm(state.len[i]);
                finite &= m.is_finite();
                sum_sq += m * m;
                // A cell whose correction turned back has stepped over a
                // kink of the contact law (where the closest point leaves a
                // rod's end, or the near-parallel rule sets in): halve its
                // steps until they stop turning back.
                let a = arm(state.len[i]);
                let y = self.last_x[i];
                let turned = x[0] * y[0] + x[1] * y[1] + x[2] * y[2] * a * a < 0.0;
                self.damp[i] = if turned {
                    0.5 * self.damp[i]
                } else {
                    (2.0 * self.damp[i]).min(1.0)
                };
                self.last_x[i] = x;
                // And a trust region per cell: the linearization holds over
                // a fraction of d (a nearly round cell's angle, hardly held
                // by its contacts, would otherwise swing by radians).
                let scale = (MAX_CORRECTION / m).min(MAX_TURN / x[2].abs()).min(1.0) * self.damp[i];
                state.pos[i] += scale * DVec2::new(x[0], x[1]);
                state.theta[i] += scale * x[2];
            }
            let rms = (sum_sq / n.max(1) as f64).sqrt();
            // Diverging (or not finite): give up on this step size.
            if !finite || rms > 4.0 * best {
                return Ok(None);
            }
            best = best.min(rms);
            if rms <= self.newton_tolerance {
                return Ok(Some((newton, cg_total)));
            }
        }
        Ok(None)
    }
}

impl BackwardEuler {
    /// Each cell's velocity over the last accepted step into `self.v0`
    /// (`self.known[i]` false for a cell born since); returns that step's
    /// size. Without one (the first step), the velocities under the forces
    /// at the start of this step, and the step size 0.
    fn previous_velocities(&mut self, state: &CellState, dynamics: &Dynamics<'_>) -> f64 {
        let n = state.len();
        self.v0.clear();
        self.known.clear();
        let Some(prev) = &self.previous else {
            let friction = dynamics.physics.friction;
            self.v0.extend((0..n).map(|i| {
                let (v, w) = motion(
                    dynamics.forces.force[i],
                    dynamics.forces.torque[i],
                    state.len[i],
                    friction,
                );
                [v.x, v.y, w]
            }));
            self.known.resize(n, true);
            return 0.0;
        };
        // Cells keep their packed order between steps, newborns come after;
        // look up by entity only where that fails.
        let mut lookup: Option<std::collections::HashMap<_, usize>> = None;
        for i in 0..n {
            let e = state.entity[i];
            let k = if prev.entity.get(i) == Some(&e) {
                Some(i)
            } else {
                lookup
                    .get_or_insert_with(|| {
                        prev.entity
                            .iter()
                            .enumerate()
                            .map(|(k, &e)| (e, k))
                            .collect()
                    })
                    .get(&e)
                    .copied()
            };
            // A cell that divided since (shorter than at the step's end) has
            // no velocity to compare with: division is a discontinuity of the
            // equations of motion, and the mother's velocity is not the
            // daughter's.
            let k = k.filter(|&k| state.len[i] >= prev.len[k]);
            self.known.push(k.is_some());
            self.v0.push(k.map_or([0.0; 3], |k| prev.velocity[k]));
        }
        prev.h
    }
}

impl Stepper for BackwardEuler {
    fn name(&self) -> &'static str {
        if self.tolerance.is_some() {
            "adaptive-backward-euler"
        } else {
            "backward-euler"
        }
    }

    fn lands_on_events(&self) -> bool {
        true
    }

    fn lands_on_divisions(&self) -> bool {
        false
    }

    fn kind(&self) -> MethodKind {
        MethodKind::Implicit {
            adaptive: self.tolerance.is_some(),
        }
    }

    fn step(
        &mut self,
        state: &mut CellState,
        dynamics: &mut Dynamics<'_>,
        max_dt: f64,
    ) -> Result<StepReport, StepError> {
        self.start.clone_from(state);
        let n = state.len();
        let width = dynamics.physics.width;
        let arm = |l: f64| 0.5 * (l - width).max(0.0);
        let h_prev = self.previous_velocities(state, dynamics);
        let mut rejected = 0;
        loop {
            let h = self.dt.min(max_dt);
            if self.tolerance.is_some() && h < self.dt_min {
                return Err(StepError::new(format!(
                    "the implicit step fell below dt_min = {} ({rejected} rejections in this step)",
                    self.dt_min
                )));
            }
            let solved = self.solve_step(state, dynamics, h)?;
            let mut max_move: f64 = 0.0;
            let mut sum_sq = 0.0;
            for i in 0..n {
                let dp = state.pos[i] - self.start.pos[i];
                let dt = state.theta[i] - self.start.theta[i];
                let l = self.start.len[i];
                max_move = max_move.max(outline_move(dp.length(), dt, l, width));
                let arm = arm(l);
                // Backward Euler's local error, h²/2 q̈ with q̈ from the
                // divided differences: h²/(h + h_prev) |q̇_{n+1} − q̇_n|.
                if self.known[i] {
                    let v = self.v0[i];
                    let e =
                        (dp - h * DVec2::new(v[0], v[1])).length() + (dt - h * v[2]).abs() * arm;
                    let e = e * h / (h + if h_prev > 0.0 { h_prev } else { h });
                    sum_sq += e * e;
                }
            }
            let error = (sum_sq / n.max(1) as f64).sqrt();
            let converged = solved.is_some() && max_move.is_finite() && error.is_finite();
            let err = self.tolerance.map_or(0.0, |t| error / t);
            let accept = if self.tolerance.is_some() {
                err <= 1.0 && max_move <= self.max_move
            } else {
                true
            };
            if converged && accept {
                let limit = StepLimit::of_step(h, self.dt, self.dt_limit);
                let (newton, cg) = solved.unwrap_or_default();
                let previous = self.previous.get_or_insert_with(Previous::default);
                previous.h = h;
                previous.entity.clone_from(&state.entity);
                previous.len.clone_from(&state.len);
                previous.velocity.clear();
                previous.velocity.extend((0..n).map(|i| {
                    let dp = (state.pos[i] - self.start.pos[i]) / h;
                    [dp.x, dp.y, (state.theta[i] - self.start.theta[i]) / h]
                }));
                self.last_newton = newton;
                self.last_cg = cg;
                self.total_cg += cg as u64;
                self.last_error = err;
                if self.tolerance.is_some() {
                    let mut factor = if err > 0.0 {
                        (0.9 / err.sqrt()).clamp(0.2, 2.0)
                    } else {
                        2.0
                    };
                    // Newton's method was near its limit, or this step
                    // size already failed it once: don't grow.
                    if newton > self.max_newton / 2 || rejected > 0 {
                        factor = factor.min(1.0);
                    }
                    // A step shortened to land on a frame does not shrink the next one.
                    if h == self.dt || factor < 1.0 {
                        self.dt = (h * factor).max(self.dt_min);
                        self.dt_limit = StepLimit::Method;
                    }
                }
                return Ok(StepReport {
                    dt: h,
                    evaluations: dynamics.evaluations,
                    rejected,
                    max_move,
                    forces_at_end: false,
                    checked_finite: false,
                    limit,
                });
            }
            // A fixed step is accepted whenever Newton converged (a move past
            // the guard's limit is the engine's to report); here it did not.
            if self.tolerance.is_none() {
                return Err(StepError::new(format!(
                    "Newton's method did not converge in {} corrections at dt = {h} (backward-euler, fixed step). Remedy: a smaller dt, or adaptive-backward-euler",
                    self.max_newton
                )));
            }
            rejected += 1;
            let mut shrink: f64 = 0.5;
            if converged && err > 1.0 {
                shrink = shrink.min((0.9 / err.sqrt()).max(0.2));
            }
            self.dt_limit = StepLimit::Method;
            if converged && max_move > self.max_move {
                let guarded = (0.9 * self.max_move / max_move).max(0.1);
                if guarded < shrink || err <= 1.0 {
                    shrink = shrink.min(guarded);
                    self.dt_limit = StepLimit::Guard;
                }
            }
            self.dt = h * shrink;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::integrate::{ForwardEuler, Heun};
    use crate::mechanics::ContactForces;
    use crate::neighbour_list::NeighbourList;
    use crate::params::Physics;
    use bevy_ecs::entity::Entity;
    use rand::{RngExt, SeedableRng};

    /// Parallel rods of different lengths stacked along y, unevenly
    /// compressed: the contacts stay on and torque-free, so the right-hand
    /// side is smooth.
    fn stack() -> CellState {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(21);
        let mut state = CellState::default();
        let mut y = 0.0;
        for _ in 0..12 {
            y += rng.random_range(0.8..0.9);
            let len = rng.random_range(2.5..5.0);
            state.push(Entity::PLACEHOLDER, DVec2::new(0.0, y), 0.0, len, 0.0, 0);
        }
        state
    }

    /// Steps of `stepper` from `state` until `t_end` (landing on it); the
    /// state, and the largest overlap before each step.
    fn relax(
        stepper: &mut dyn Stepper,
        state: CellState,
        t_end: f64,
    ) -> Result<(CellState, Vec<f64>), StepError> {
        relax_moves(stepper, state, t_end).map(|(s, o, _)| (s, o))
    }

    /// [`relax`], with the largest move of each step too.
    #[allow(clippy::type_complexity)]
    fn relax_moves(
        stepper: &mut dyn Stepper,
        mut state: CellState,
        t_end: f64,
    ) -> Result<(CellState, Vec<f64>, Vec<f64>), StepError> {
        let physics = Physics::default();
        let law = ContactLaw::new(physics.width, physics.stiffness);
        let mut list = NeighbourList::default();
        let mut forces = ContactForces::default();
        let mut overlaps = Vec::new();
        let mut moves = Vec::new();
        let mut t = 0.0;
        while t < t_end * (1.0 - 1e-12) {
            list.forces(&state, &law, None, &mut forces)
                .map_err(|e| StepError::new(e.to_string()))?;
            overlaps.push(forces.max_overlap);
            let mut dynamics = Dynamics::new(&physics, &law, None, &forces).with_list(&mut list);
            let report = stepper.step(&mut state, &mut dynamics, t_end - t)?;
            t += report.dt;
            moves.push(report.max_move);
            if overlaps.len() > 100_000 {
                return Err(StepError::new("too many steps"));
            }
        }
        Ok((state, overlaps, moves))
    }

    fn rms(a: &CellState, b: &CellState) -> f64 {
        let n = a.len() as f64;
        let sum: f64 = a
            .pos
            .iter()
            .zip(&b.pos)
            .map(|(p, q)| (*p - *q).length_squared())
            .sum();
        (sum / n).sqrt()
    }

    fn fixed(dt: f64) -> BackwardEuler {
        let mut be = BackwardEuler::new(None, dt, dt, f64::INFINITY);
        be.newton_tolerance = 1e-10;
        be.max_newton = 100;
        be.cg_tolerance = 1e-10;
        be
    }

    #[test]
    fn backward_euler_is_first_order() {
        let t_end = 0.2;
        let (reference, _) = relax(&mut Heun::new(2e-4), stack(), t_end).unwrap();
        let moved = rms(&reference, &stack());
        let errors = [0.02, 0.01, 0.005].map(|dt| {
            rms(
                &reference,
                &relax(&mut fixed(dt), stack(), t_end).unwrap().0,
            )
        });
        assert!(moved > 2e-2, "the stack barely moved: {moved}");
        assert!(
            errors[0] < 0.2 * moved,
            "{errors:?} against a move of {moved}"
        );
        for k in 0..2 {
            let ratio = errors[k] / errors[k + 1];
            assert!(
                (1.7..2.3).contains(&ratio),
                "error ratio {ratio} ({errors:?})"
            );
        }
    }

    #[test]
    fn backward_euler_is_stable_where_forward_euler_blows_up() {
        // 50 times forward Euler's stable step (~0.02 on this stack).
        let dt = 1.0;
        // Forward Euler flings the rods: a step moves them many times the
        // overlap it relaxes (the step guard's signature of instability).
        let (_, overlaps, moves) =
            relax_moves(&mut ForwardEuler { dt }, stack(), 10.0 * dt).unwrap();
        assert!(
            overlaps[1] > overlaps[0] && moves.iter().any(|&m| m > 1.0),
            "{moves:?}, {overlaps:?}"
        );
        let mut be = BackwardEuler::new(None, dt, dt, f64::INFINITY);
        let (state, overlaps, moves) = relax_moves(&mut be, stack(), 10.0 * dt).unwrap();
        assert!(state.pos.iter().all(|p| p.is_finite()));
        assert!(moves.iter().all(|&m| m < 1.0), "{moves:?}, {overlaps:?}");
        // A gradient flow: the overlaps only relax, step after step.
        assert!(overlaps[0] > 0.05, "{overlaps:?}");
        for w in overlaps.windows(2) {
            assert!(w[1] <= w[0] * (1.0 + 1e-9), "overlap grew: {overlaps:?}");
        }
        assert!(
            overlaps.last().unwrap() < &(0.5 * overlaps[0]),
            "{overlaps:?}"
        );
    }

    #[test]
    fn adaptive_backward_euler_meets_the_two_rod_separation_law() {
        // MODEL.md: h(t) = (h0^(-1/2) + F0 √d t / (ζ l))^(-2).
        let physics = Physics::default();
        let (l, h0, t_end) = (4.0, 0.2, 0.05);
        let mut state = CellState::default();
        for y in [0.0, 1.0 - h0] {
            state.push(Entity::PLACEHOLDER, DVec2::new(0.3, y), 0.2, l, 0.0, 0);
        }
        // Rotate the pair's line so that the rods lie side by side at 0.2 rad.
        let axis = DVec2::new(0.2f64.cos(), 0.2f64.sin()).perp();
        state.pos[1] = state.pos[0] + (1.0 - h0) * axis;
        let mut be = BackwardEuler::new(Some(1e-4), 0.005, 1e-9, f64::INFINITY);
        let (end, _) = relax(&mut be, state, t_end).unwrap();
        let exact = (h0.powf(-0.5) + physics.stiffness * t_end / (physics.friction * l)).powi(-2);
        let h = 1.0 - (end.pos[1] - end.pos[0]).length();
        assert!(
            (h - exact).abs() < 0.05 * exact,
            "overlap {h}, exact {exact}"
        );
        // Side by side: no spin.
        assert!((end.theta[0] - 0.2).abs() < 1e-6 && (end.theta[1] - 0.2).abs() < 1e-6);
    }

    #[test]
    fn the_psd_part_drops_negative_eigenvalues_only() {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(5);
        // A random orthogonal basis from Gram–Schmidt.
        let mut q = [[0.0; 4]; 4];
        for i in 0..4 {
            let mut v: [f64; 4] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
            for qj in q.iter().take(i) {
                let d: f64 = (0..4).map(|k| v[k] * qj[k]).sum();
                for k in 0..4 {
                    v[k] -= d * qj[k];
                }
            }
            let n = v.iter().map(|x| x * x).sum::<f64>().sqrt();
            q[i] = v.map(|x| x / n);
        }
        let build = |lambda: [f64; 4]| {
            let mut m = [[0.0; 4]; 4];
            for e in 0..4 {
                for r in 0..4 {
                    for c in 0..4 {
                        m[r][c] += lambda[e] * q[e][r] * q[e][c];
                    }
                }
            }
            m
        };
        let close = |a: [[f64; 4]; 4], b: [[f64; 4]; 4]| {
            (0..16).all(|i| (a[i / 4][i % 4] - b[i / 4][i % 4]).abs() < 1e-10)
        };
        let psd = build([3.0, 0.5, 2.0, 1e-3]);
        assert!(close(psd_part(&psd), psd));
        assert!(close(
            psd_part(&build([3.0, -0.5, 2.0, -4.0])),
            build([3.0, 0.0, 2.0, 0.0])
        ));
        // Only the symmetric part counts.
        let mut skew = psd;
        skew[0][1] += 0.7;
        skew[1][0] -= 0.7;
        assert!(close(psd_part(&skew), psd));
    }

    #[test]
    fn the_linearization_is_the_hertz_stiffness_of_two_rods_side_by_side() {
        let physics = Physics::default();
        let law = ContactLaw::new(physics.width, physics.stiffness);
        let h = 0.04;
        let a = Rod::new(DVec2::new(0.0, 1.0 - h), 0.0, 4.0, 1.0);
        let b = Rod::new(DVec2::ZERO, 0.0, 4.0, 1.0);
        let k = linearize_pair(&a, &b, &law);
        let hertz = 1.5 * law.prefactor * h.sqrt();
        // Pushing a towards b (−y) raises the force along +y at the Hertz rate.
        assert!(
            (k[1][1] - hertz).abs() < 1e-4 * hertz,
            "{k:?} against {hertz}"
        );
        // Sliding along the axes changes nothing; neither rod is turned.
        assert!(k[0][0].abs() < 1e-4 * hertz && k[2][1].abs() < 1e-4 * hertz);
    }

    #[test]
    fn a_step_newton_cannot_solve_is_rejected_and_the_run_fails_loudly_at_dt_min() {
        let mut be = BackwardEuler::new(Some(1e-3), 1.0, 0.1, f64::INFINITY);
        be.max_newton = 1;
        be.newton_tolerance = 1e-14;
        let err = relax(&mut be, stack(), 1.0).unwrap_err();
        assert!(err.message.contains("dt_min"), "{}", err.message);
        let mut fixed_step = fixed(1.0);
        fixed_step.max_newton = 1;
        let err = relax(&mut fixed_step, stack(), 1.0).unwrap_err();
        assert!(err.message.contains("did not converge"), "{}", err.message);
    }
}
