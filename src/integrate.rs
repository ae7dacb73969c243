//! Time stepping: the [`Stepper`] interface and forward Euler.
//!
//! The equations of motion (overdamped, no noise) for cell `i` are
//! `dr_i/dt = F_i / (ζ l_i)`, `dθ_i/dt = 12 τ_i / (ζ l_i³)` and
//! `dl_i/dt = g_i`. A stepper advances the packed [`CellState`] by one step;
//! it receives the contact forces at the start of the step and may evaluate
//! more through [`Dynamics::forces_at`] (multi-stage methods).

use crate::mechanics::{ContactForces, ContactLaw};
use crate::neighbour_list::NeighbourList;
use crate::neighbours::CellState;
use crate::params::Physics;
use bevy_ecs::prelude::*;
use bevy_tasks::TaskPool;
use glam::DVec2;

/// What a stepper can use to evaluate the right-hand side during a step.
pub struct Dynamics<'a> {
    /// Mechanical constants.
    pub physics: &'a Physics,
    /// Contact law.
    pub law: &'a ContactLaw,
    /// Worker threads for the force kernel, if more than one.
    pub pool: Option<&'a TaskPool>,
    /// Forces at the state at the start of the step.
    pub forces: &'a ContactForces,
    /// Force evaluations made so far in this step (the one at the start counts as 1).
    pub evaluations: u32,
    own_list: NeighbourList,
    shared_list: Option<&'a mut NeighbourList>,
    scratch: ContactForces,
}

impl<'a> Dynamics<'a> {
    /// Bundle what a stepper needs.
    pub fn new(
        physics: &'a Physics,
        law: &'a ContactLaw,
        pool: Option<&'a TaskPool>,
        forces: &'a ContactForces,
    ) -> Self {
        Self {
            physics,
            law,
            pool,
            forces,
            evaluations: 1,
            own_list: NeighbourList::default(),
            shared_list: None,
            scratch: ContactForces::default(),
        }
    }

    /// Use `list` (the run's neighbour list) for evaluations within the
    /// step: intermediate states stay close to the step's start, so the list
    /// is rarely rebuilt.
    pub fn with_list(mut self, list: &'a mut NeighbourList) -> Self {
        self.shared_list = Some(list);
        self
    }

    fn list(&mut self) -> &mut NeighbourList {
        match &mut self.shared_list {
            Some(list) => list,
            None => &mut self.own_list,
        }
    }

    /// Contact forces at an intermediate `state`.
    pub fn forces_at(&mut self, state: &CellState) -> Result<&ContactForces, StepError> {
        let (law, pool) = (self.law, self.pool);
        let mut scratch = std::mem::take(&mut self.scratch);
        let result = self.list().forces(state, law, pool, &mut scratch);
        self.scratch = scratch;
        result.map_err(|e| StepError::new(e.to_string()))?;
        self.evaluations += 1;
        Ok(&self.scratch)
    }

    /// An upper bound on the spectral radius of the mechanics' Jacobian at
    /// `state` (Gershgorin): for each cell, `8 Σ_c k_c / (ζ l)` over its
    /// contacts, with `k_c = 1.5 F0 √(d h_c)` the Hertz stiffness of contact
    /// `c` (2 for the cell and its partner, ×4 for rotation, whose lever
    /// arm is at most `l/2`: `12 (l/2)² / l² = 3`, plus translation).
    pub fn stiffness_bound(&mut self, state: &CellState) -> Result<f64, StepError> {
        let mut k = vec![0.0; state.len()];
        let (f0, d) = (self.physics.stiffness, self.physics.width);
        let law = self.law;
        self.list()
            .for_each_contact(state, law, |a, b, c| {
                let kc = 1.5 * f0 * (d * c.overlap).sqrt();
                k[a] += kc;
                k[b] += kc;
            })
            .map_err(|e| StepError::new(e.to_string()))?;
        Ok(k.iter()
            .zip(&state.len)
            .map(|(k, l)| 8.0 * k / (self.physics.friction * l))
            .fold(0.0, f64::max))
    }
}

/// The equations of motion of one rod under its net contact force and
/// torque: `dr/dt = F / (ζ l)` and `dθ/dt = 12 τ / (ζ l³)`.
#[inline]
pub fn motion(force: DVec2, torque: f64, len: f64, friction: f64) -> (DVec2, f64) {
    (
        force / (friction * len),
        12.0 * torque / (friction * len * len * len),
    )
}

/// The slopes `(dr/dt, dθ/dt)` of every cell of `state` under `forces`.
pub fn slopes(
    state: &CellState,
    forces: &ContactForces,
    friction: f64,
    out: &mut Vec<(DVec2, f64)>,
) {
    out.clear();
    out.extend(
        (0..state.len()).map(|i| motion(forces.force[i], forces.torque[i], state.len[i], friction)),
    );
}

/// A failed step.
#[derive(Debug, Clone, PartialEq)]
pub struct StepError {
    /// What went wrong.
    pub message: String,
}

impl StepError {
    /// An error with `message`.
    pub fn new(message: impl Into<String>) -> Self {
        Self {
            message: message.into(),
        }
    }
}

/// What one step did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepReport {
    /// The step size taken.
    pub dt: f64,
    /// Force evaluations used (including the one at the start of the step).
    pub evaluations: u32,
    /// Rejected trial steps (adaptive methods).
    pub rejected: u32,
    /// Largest move of any point of a rod in this step, `|Δr| + |Δθ| l/2`, in `d`.
    pub max_move: f64,
}

/// A time-stepping method. Implementations advance `state` in place.
pub trait Stepper: Send + Sync + 'static {
    /// Name as used in scenario files and on the command line.
    fn name(&self) -> &'static str;
    /// Whether the stepper wants `max_dt` to end steps on output frames and
    /// just past the next division (adaptive methods do; fixed steps ignore it).
    fn lands_on_events(&self) -> bool {
        false
    }
    /// Advance `state` by one step of at most `max_dt`.
    fn step(
        &mut self,
        state: &mut CellState,
        dynamics: &mut Dynamics<'_>,
        max_dt: f64,
    ) -> Result<StepReport, StepError>;
}

/// Forward Euler with a fixed step: the authors' method.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForwardEuler {
    /// Step size in time units (default 0.005, the paper's).
    pub dt: f64,
}

impl Default for ForwardEuler {
    fn default() -> Self {
        Self { dt: 0.005 }
    }
}

/// Advance `state` by `dt` along the rates given by `forces` (one Euler
/// update); returns the largest move of a rod point, `|Δr| + |Δθ| l/2`.
pub fn euler_update(
    state: &mut CellState,
    dynamics: &Dynamics<'_>,
    forces: &ContactForces,
    dt: f64,
) -> f64 {
    let friction = dynamics.physics.friction;
    let n = state.len();
    let chunk = crate::parallel::PASS_CHUNK;
    let items = state
        .pos
        .chunks_mut(chunk)
        .zip(state.theta.chunks_mut(chunk))
        .zip(state.len.chunks_mut(chunk))
        .zip(state.rate.chunks(chunk))
        .zip(forces.force.chunks(chunk).zip(forces.torque.chunks(chunk)));
    let pool = dynamics
        .pool
        .filter(|_| n >= crate::mechanics::parallel_min_cells());
    crate::parallel::map_items(pool, items, |((((pos, theta), len), rate), (f, t))| {
        let mut max_move: f64 = 0.0;
        for i in 0..pos.len() {
            let (v, w) = motion(f[i], t[i], len[i], friction);
            max_move = max_move.max(dt * (v.length() + 0.5 * w.abs() * len[i]));
            pos[i] += dt * v;
            theta[i] += dt * w;
            len[i] += dt * rate[i];
        }
        max_move
    })
    .into_iter()
    .fold(0.0, f64::max)
}

impl Stepper for ForwardEuler {
    fn name(&self) -> &'static str {
        "euler"
    }

    fn step(
        &mut self,
        state: &mut CellState,
        dynamics: &mut Dynamics<'_>,
        _max_dt: f64,
    ) -> Result<StepReport, StepError> {
        let forces = dynamics.forces;
        let max_move = euler_update(state, dynamics, forces, self.dt);
        Ok(StepReport {
            dt: self.dt,
            evaluations: dynamics.evaluations,
            rejected: 0,
            max_move,
        })
    }
}

/// Heun's method (explicit trapezoidal rule, RK2) with a fixed step:
/// predict with Euler, evaluate the forces there, and advance with the mean
/// of the two slopes. Lengths grow linearly, so they are exact either way.
#[derive(Debug, Clone, Default)]
pub struct Heun {
    /// Step size in time units.
    pub dt: f64,
    /// The last step's error estimate: the largest difference between the
    /// Heun and the Euler result at any rod point, in `d`.
    pub last_error: f64,
    predicted: CellState,
    slope: Vec<(DVec2, f64)>,
}

impl Heun {
    /// Heun's method with step `dt`.
    pub fn new(dt: f64) -> Self {
        Self {
            dt,
            ..Default::default()
        }
    }
}

impl Stepper for Heun {
    fn name(&self) -> &'static str {
        "heun"
    }

    fn step(
        &mut self,
        state: &mut CellState,
        dynamics: &mut Dynamics<'_>,
        _max_dt: f64,
    ) -> Result<StepReport, StepError> {
        let dt = self.dt;
        let n = state.len();
        let friction = dynamics.physics.friction;
        slopes(state, dynamics.forces, friction, &mut self.slope);
        self.predicted.clone_from(state);
        let p = &mut self.predicted;
        for (i, &(v, w)) in self.slope.iter().enumerate() {
            p.pos[i] += dt * v;
            p.theta[i] += dt * w;
            p.len[i] += dt * p.rate[i];
        }
        let predicted = std::mem::take(&mut self.predicted);
        let mut error: f64 = 0.0;
        let result = dynamics.forces_at(&predicted).map(|f2| {
            let mut max_move: f64 = 0.0;
            for i in 0..n {
                let (v2, w2) = motion(f2.force[i], f2.torque[i], predicted.len[i], friction);
                let (v1, w1) = self.slope[i];
                let (v, w) = (0.5 * (v1 + v2), 0.5 * (w1 + w2));
                error = error
                    .max(0.5 * dt * ((v2 - v1).length() + 0.5 * (w2 - w1).abs() * state.len[i]));
                max_move = max_move.max(dt * (v.length() + 0.5 * w.abs() * state.len[i]));
                state.pos[i] += dt * v;
                state.theta[i] += dt * w;
                state.len[i] = predicted.len[i];
            }
            max_move
        });
        self.predicted = predicted;
        let max_move = result?;
        self.last_error = error;
        Ok(StepReport {
            dt,
            evaluations: dynamics.evaluations,
            rejected: 0,
            max_move,
        })
    }
}

/// Heun's method with an embedded forward-Euler error estimate and
/// step-size control. The local error of a step is estimated as the largest
/// difference between the Heun and Euler results over every rod point,
/// `dt/2 · (|Δv| + |Δω| l/2)`, in `d`; a step with error above `tolerance`
/// (or a move above `max_move`) is rejected and retried with a smaller step,
/// and the next step is sized from the error (`0.9 √(tol/err)`, within
/// ×0.2…×2). Explicit, so still bound by the stiff contacts' stability
/// limit: the error estimate grows when a step approaches it, and the
/// controller keeps the step near it.
#[derive(Debug, Clone)]
pub struct AdaptiveHeun {
    /// Largest local error per step, in `d`.
    pub tolerance: f64,
    /// Next step to try.
    pub dt: f64,
    /// Smallest step before failing.
    pub dt_min: f64,
    /// Largest move of a rod point per step, in `d` (the guard's limit).
    pub max_move: f64,
    heun: Heun,
    start: CellState,
}

impl AdaptiveHeun {
    /// The method with `tolerance`, first step `dt`, smallest step `dt_min`
    /// and largest move per step `max_move`.
    pub fn new(tolerance: f64, dt: f64, dt_min: f64, max_move: f64) -> Self {
        Self {
            tolerance,
            dt,
            dt_min,
            max_move,
            heun: Heun::default(),
            start: CellState::default(),
        }
    }
}

impl Stepper for AdaptiveHeun {
    fn name(&self) -> &'static str {
        "adaptive-heun"
    }

    fn lands_on_events(&self) -> bool {
        true
    }

    fn step(
        &mut self,
        state: &mut CellState,
        dynamics: &mut Dynamics<'_>,
        max_dt: f64,
    ) -> Result<StepReport, StepError> {
        self.start.clone_from(state);
        let mut rejected = 0;
        loop {
            let dt = self.dt.min(max_dt);
            if dt < self.dt_min {
                return Err(StepError::new(format!(
                    "the adaptive step fell below dt_min = {} (tolerance {} d per step, {rejected} rejections in this step)",
                    self.dt_min, self.tolerance
                )));
            }
            self.heun.dt = dt;
            let Ok(report) = self.heun.step(state, dynamics, max_dt) else {
                // The predictor left the finite range: far too large a step.
                rejected += 1;
                state.clone_from(&self.start);
                self.dt = dt * 0.2;
                continue;
            };
            // Heun minus Euler: dt/2 (k2 − k1), measured at rod points.
            let error = self.heun.last_error;
            let factor = if error > 0.0 {
                (0.9 * (self.tolerance / error).sqrt()).clamp(0.2, 2.0)
            } else {
                2.0
            };
            let finite = report.max_move.is_finite() && error.is_finite();
            if finite && error <= self.tolerance && report.max_move <= self.max_move {
                // Don't let a step shortened to land on a frame or a
                // division shrink the next one.
                if dt == self.dt || factor < 1.0 {
                    self.dt = dt * factor;
                }
                return Ok(StepReport {
                    dt,
                    evaluations: dynamics.evaluations,
                    rejected,
                    max_move: report.max_move,
                });
            }
            rejected += 1;
            state.clone_from(&self.start);
            self.dt = dt * if finite { factor.min(0.5) } else { 0.2 };
        }
    }
}

/// Second-order Runge–Kutta–Chebyshev (Sommeijer, Shampine & Verwer 1998)
/// with a fixed step: a stabilized explicit method whose `s` stages stretch
/// the stable interval on the negative real axis to about `0.65 s²/dt`.
/// Overdamped contact mechanics is a gradient flow, so its Jacobian's
/// spectrum is real and non-positive: the case RKC is made for. Each step
/// picks `s` from a bound on the spectral radius ([`Dynamics::stiffness_bound`]),
/// so a step `dt` far past forward Euler's limit stays stable at a cost of
/// `s` force evaluations instead of `dt / dt_Euler` steps.
#[derive(Debug, Clone, Default)]
pub struct Rkc {
    /// Step size in time units.
    pub dt: f64,
    /// Stages of the last step.
    pub last_stages: usize,
    y0: CellState,
    prev: CellState,
    prev2: CellState,
    f0: Vec<(DVec2, f64)>,
}

/// RKC's damping parameter ε (the standard 2/13).
const RKC_DAMPING: f64 = 2.0 / 13.0;

/// Chebyshev values `T_j`, `T'_j`, `T''_j` at `w0` for `j = 0..=s`.
fn chebyshev(s: usize, w0: f64) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let (mut t, mut t1, mut t2) = (vec![1.0, w0], vec![0.0, 1.0], vec![0.0, 0.0]);
    for j in 2..=s {
        t.push(2.0 * w0 * t[j - 1] - t[j - 2]);
        t1.push(2.0 * t[j - 1] + 2.0 * w0 * t1[j - 1] - t1[j - 2]);
        t2.push(4.0 * t1[j - 1] + 2.0 * w0 * t2[j - 1] - t2[j - 2]);
    }
    (t, t1, t2)
}

impl Rkc {
    /// RKC with step `dt`.
    pub fn new(dt: f64) -> Self {
        Self {
            dt,
            ..Default::default()
        }
    }

    /// Stages needed for spectral radius `rho` at step `dt`: the stable
    /// interval `β(s) ≈ 0.653 s²` (for ε = 2/13) must cover `dt ρ`, with 10 %
    /// to spare; at least 2.
    pub fn stages_for(dt: f64, rho: f64) -> usize {
        let s = (1.1 * dt * rho / 0.653).sqrt().ceil() as usize;
        s.clamp(2, 10_000)
    }
}

impl Stepper for Rkc {
    fn name(&self) -> &'static str {
        "rkc"
    }

    fn step(
        &mut self,
        state: &mut CellState,
        dynamics: &mut Dynamics<'_>,
        _max_dt: f64,
    ) -> Result<StepReport, StepError> {
        let h = self.dt;
        let friction = dynamics.physics.friction;
        let rho = dynamics.stiffness_bound(state)?;
        let s = Self::stages_for(h, rho);
        self.last_stages = s;
        let w0 = 1.0 + RKC_DAMPING / (s * s) as f64;
        let (t, t1, t2) = chebyshev(s, w0);
        let w1 = t1[s] / t2[s];
        let b: Vec<f64> = (0..=s)
            .map(|j| {
                let j = j.max(2);
                t2[j] / (t1[j] * t1[j])
            })
            .collect();
        let a = |j: usize| 1.0 - b[j] * t[j];
        self.y0.clone_from(state);
        slopes(state, dynamics.forces, friction, &mut self.f0);
        let n = state.len();
        // Y1 = Y0 + μ̃1 h F0 (lengths follow at their own linear rate).
        let mu1 = b[1] * w1;
        self.prev2.clone_from(&self.y0);
        self.prev.clone_from(&self.y0);
        for i in 0..n {
            self.prev.pos[i] += mu1 * h * self.f0[i].0;
            self.prev.theta[i] += mu1 * h * self.f0[i].1;
            self.prev.len[i] += mu1 * h * self.y0.rate[i];
        }
        let mut stage_slopes = Vec::with_capacity(n);
        for j in 2..=s {
            let mu = 2.0 * b[j] * w0 / b[j - 1];
            let nu = -b[j] / b[j - 2];
            let mu_t = 2.0 * b[j] * w1 / b[j - 1];
            let gamma_t = -a(j - 1) * mu_t;
            let forces = dynamics.forces_at(&self.prev)?;
            slopes(&self.prev, forces, friction, &mut stage_slopes);
            let c0 = 1.0 - mu - nu;
            for (i, &(fv, fw)) in stage_slopes.iter().enumerate() {
                let (gv, gw) = self.f0[i];
                let y0 = &self.y0;
                let next_pos = c0 * y0.pos[i]
                    + mu * self.prev.pos[i]
                    + nu * self.prev2.pos[i]
                    + mu_t * h * fv
                    + gamma_t * h * gv;
                let next_theta = c0 * y0.theta[i]
                    + mu * self.prev.theta[i]
                    + nu * self.prev2.theta[i]
                    + mu_t * h * fw
                    + gamma_t * h * gw;
                let next_len = c0 * y0.len[i]
                    + mu * self.prev.len[i]
                    + nu * self.prev2.len[i]
                    + (mu_t + gamma_t) * h * y0.rate[i];
                // Shift: prev2 <- prev, prev <- next.
                self.prev2.pos[i] = self.prev.pos[i];
                self.prev2.theta[i] = self.prev.theta[i];
                self.prev2.len[i] = self.prev.len[i];
                self.prev.pos[i] = next_pos;
                self.prev.theta[i] = next_theta;
                self.prev.len[i] = next_len;
            }
        }
        let mut max_move: f64 = 0.0;
        for i in 0..n {
            let dr = (self.prev.pos[i] - self.y0.pos[i]).length();
            let dth = (self.prev.theta[i] - self.y0.theta[i]).abs();
            max_move = max_move.max(dr + 0.5 * dth * self.y0.len[i]);
            state.pos[i] = self.prev.pos[i];
            state.theta[i] = self.prev.theta[i];
            // Growth is linear: exact, whatever the stages did with rounding.
            state.len[i] = self.y0.len[i] + h * self.y0.rate[i];
        }
        Ok(StepReport {
            dt: h,
            evaluations: dynamics.evaluations,
            rejected: 0,
            max_move,
        })
    }
}

/// The run's stepper, as a resource.
#[derive(Resource)]
pub struct ActiveStepper(pub Box<dyn Stepper>);

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mechanics::ContactLaw;
    use bevy_ecs::entity::Entity;
    use rand::{RngExt, SeedableRng};

    /// A compressed stack of rods (no growth) relaxing for `t_end` with `stepper`.
    fn relax(stepper: &mut dyn Stepper, dt: f64, t_end: f64) -> CellState {
        let physics = Physics::default();
        let law = ContactLaw::new(physics.width, physics.stiffness);
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(21);
        let mut state = CellState::default();
        // Parallel rods of different lengths, centred on one line, unevenly
        // compressed: every contact stays on and torque-free, so the
        // right-hand side is smooth. (Rods that rotate through parallel swap
        // the end of closest approach, a jump in the contact point, and
        // contacts that open or close make the force only C¹: both limit any
        // method to about first order on a real colony.)
        let mut y = 0.0;
        for _ in 0..12 {
            y += rng.random_range(0.8..0.9);
            let p = DVec2::new(0.0, y);
            state.push(
                Entity::PLACEHOLDER,
                p,
                0.0,
                rng.random_range(2.5..5.0),
                0.0,
                0,
            );
        }
        let mut grid = crate::neighbours::NeighbourGrid::default();
        let mut forces = ContactForces::default();
        let steps = (t_end / dt).round() as usize;
        for _ in 0..steps {
            grid.rebuild(&state, 1.0).unwrap();
            forces.compute(&grid, &law, None);
            let mut dynamics = Dynamics::new(&physics, &law, None, &forces);
            stepper
                .step(&mut state, &mut dynamics, f64::INFINITY)
                .unwrap();
        }
        state
    }

    fn rms(a: &CellState, b: &CellState) -> f64 {
        let n = a.len() as f64;
        (a.pos
            .iter()
            .zip(&b.pos)
            .map(|(p, q)| (*p - *q).length_squared())
            .sum::<f64>()
            / n)
            .sqrt()
    }

    #[test]
    fn euler_is_first_order_and_heun_second_order() {
        let t_end = 0.02;
        let reference = relax(&mut Heun::new(1e-5), 1e-5, t_end);
        let moved = rms(
            &reference,
            &relax(&mut ForwardEuler { dt: t_end }, t_end, 0.0),
        );
        let errors = |make: &dyn Fn(f64) -> Box<dyn Stepper>| {
            [1e-3, 5e-4, 2.5e-4].map(|dt| rms(&reference, &relax(make(dt).as_mut(), dt, t_end)))
        };
        let euler = errors(&|dt| Box::new(ForwardEuler { dt }));
        let heun = errors(&|dt| Box::new(Heun::new(dt)));
        // The cluster really moves, and errors are far below the motion.
        assert!(moved > 1e-2, "cluster barely moved: {moved}");
        assert!(euler[0] < 0.1 * moved && heun[0] < euler[0]);
        // Halving dt: error ratio ≈ 2 for Euler, ≈ 4 for Heun (±20 %).
        for k in 0..2 {
            let (re, rh) = (euler[k] / euler[k + 1], heun[k] / heun[k + 1]);
            assert!((1.6..2.4).contains(&re), "Euler ratio {re} ({euler:?})");
            assert!((3.2..4.8).contains(&rh), "Heun ratio {rh} ({heun:?})");
        }
    }
}
