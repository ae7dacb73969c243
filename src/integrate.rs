//! Time stepping: the [`Stepper`] interface and forward Euler.
//!
//! The equations of motion (overdamped, no noise) for cell `i` are
//! `dr_i/dt = F_i / (ζ l_i)`, `dθ_i/dt = 12 τ_i / (ζ l_i³)` and
//! `dl_i/dt = g_i`. A stepper advances the packed [`CellState`] by one step;
//! it receives the contact forces at the start of the step and may evaluate
//! more through [`Dynamics::forces_at`] (multi-stage methods).

use crate::contact_batch::on_widest;
use crate::mechanics::{ContactForces, ContactLaw};
use crate::neighbour_list::{NeighbourList, RodChunk, RodStamp, RodWriter, Written};
use crate::neighbours::CellState;
use crate::parallel::Team;
use crate::parallel::{PASS_CHUNK, map_items};
use crate::params::Physics;
use bevy_ecs::prelude::*;
use glam::DVec2;

/// What a stepper can use to evaluate the right-hand side during a step.
pub struct Dynamics<'a> {
    /// Mechanical constants.
    pub physics: &'a Physics,
    /// Contact law.
    pub law: &'a ContactLaw,
    /// Worker threads for the force kernel, if more than one.
    pub pool: Option<&'a Team>,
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
        pool: Option<&'a Team>,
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

    /// Evaluate intermediate states into `scratch`, whose buffers are
    /// reused (a fresh one allocates them again, every step).
    pub fn with_scratch(mut self, scratch: ContactForces) -> Self {
        self.scratch = scratch;
        self
    }

    /// The forces of the last [`Self::forces_at`], taken out (an empty
    /// buffer is left): the run keeps them for the next step's buffer, or,
    /// when the step reports [`StepReport::forces_at_end`], as the next
    /// step's starting forces.
    pub fn take_scratch(&mut self) -> ContactForces {
        std::mem::take(&mut self.scratch)
    }

    fn list(&mut self) -> &mut NeighbourList {
        match &mut self.shared_list {
            Some(list) => list,
            None => &mut self.own_list,
        }
    }

    /// Contact forces at an intermediate `state`.
    pub fn forces_at(&mut self, state: &CellState) -> Result<&ContactForces, StepError> {
        self.forces_at_written(state, None)
    }

    /// The forces of the last evaluation (which the pass that computes the
    /// next state may read) and, if `write`, a writer of the rods of that
    /// state, whose `n` cells [`Self::forces_at_written`] is to evaluate
    /// next ([`NeighbourList::rod_writer`]).
    pub fn forces_and_rod_writer(
        &mut self,
        n: usize,
        write: bool,
    ) -> (&ContactForces, Option<RodWriter<'_>>) {
        let width = self.law.width;
        // Not `Self::list`: the forces are borrowed beside the list.
        let list = match &mut self.shared_list {
            Some(list) => &mut **list,
            None => &mut self.own_list,
        };
        let writer = if write {
            list.rod_writer(n, width)
        } else {
            None
        };
        (&self.scratch, writer)
    }

    /// Contact forces at an intermediate `state` whose rods a writer of
    /// [`Self::forces_and_rod_writer`] wrote (`written`; with `None` the
    /// update reads them from `state`, as [`Self::forces_at`]).
    pub fn forces_at_written(
        &mut self,
        state: &CellState,
        written: Option<Written>,
    ) -> Result<&ContactForces, StepError> {
        let (law, pool) = (self.law, self.pool);
        let mut scratch = std::mem::take(&mut self.scratch);
        let result = self
            .list()
            .forces_written(state, law, pool, written, &mut scratch);
        self.scratch = scratch;
        result.map_err(|e| StepError::new(e.to_string()))?;
        self.evaluations += 1;
        Ok(&self.scratch)
    }

    /// The forces of the last evaluation ([`Self::forces_at`] or
    /// [`Self::forces_at_written`]).
    pub fn last_forces(&self) -> &ContactForces {
        &self.scratch
    }

    /// `f(i, j, contact)` of every contact of an intermediate `state` where
    /// it is `Some`, in a fixed order, computed on the pool; counts as one
    /// evaluation.
    pub fn collect_contacts<T: Send + 'static>(
        &mut self,
        state: &CellState,
        f: impl Fn(usize, usize, crate::mechanics::Contact) -> Option<T> + Sync,
    ) -> Result<Vec<T>, StepError> {
        let (law, pool) = (self.law, self.pool);
        let out = self
            .list()
            .collect_contacts(state, law, pool, f)
            .map_err(|e| StepError::new(e.to_string()))?;
        self.evaluations += 1;
        Ok(out)
    }

    /// An upper bound on the spectral radius of the mechanics' Jacobian at
    /// `state` (Gershgorin): for each cell, `8 Σ_c k_c / (ζ l)` over its
    /// contacts, with `k_c = 1.5 F0 √(d h_c)` the Hertz stiffness of contact
    /// `c` (2 for the cell and its partner, ×4 for rotation, whose lever
    /// arm is at most `l/2`: `12 (l/2)² / l² = 3`, plus translation).
    pub fn stiffness_bound(&mut self, state: &CellState) -> Result<f64, StepError> {
        let mut k = vec![0.0; state.len()];
        let (f0, d) = (self.physics.stiffness, self.physics.width);
        let (law, pool) = (self.law, self.pool);
        // The contacts' stiffnesses on the pool, in the serial visit's
        // order, then summed per cell in that order.
        let stiffness = self
            .list()
            .collect_overlaps(state, law, pool, |a, b, overlap| {
                Some((a as u32, b as u32, 1.5 * f0 * (d * overlap).sqrt()))
            })
            .map_err(|e| StepError::new(e.to_string()))?;
        for (a, b, kc) in stiffness {
            k[a as usize] += kc;
            k[b as usize] += kc;
        }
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

/// How far a rod's outline moves when its centre moves by `dr` and its
/// axis turns by `dtheta`: `dr + |dθ| (l − d)/2`, the move of its axis
/// segment's ends. A rod is its axis swept by a disk of diameter `d`, so no
/// point of the outline moves further than the farthest axis point, and a
/// disk-like rod (`l ≈ d`) that spins moves nothing. This is the move the
/// step guard ([`crate::scenario::GuardSpec::max_displacement`]) and the
/// adaptive steppers' move limit bound.
#[inline(always)]
pub fn outline_move(dr: f64, dtheta: f64, len: f64, width: f64) -> f64 {
    dr + 0.5 * dtheta.abs() * (len - width).max(0.0)
}

/// The slopes `(dr/dt, dθ/dt)` of every cell of `state` under `forces`.
pub fn slopes(
    state: &CellState,
    forces: &ContactForces,
    friction: f64,
    out: &mut Vec<(DVec2, f64)>,
) {
    slopes_on(state, forces, friction, out, None);
}

/// [`slopes`] in ranges of [`PASS_CHUNK`] cells on `pool`'s threads.
pub fn slopes_on(
    state: &CellState,
    forces: &ContactForces,
    friction: f64,
    out: &mut Vec<(DVec2, f64)>,
    pool: Option<&Team>,
) {
    let n = state.len();
    out.resize(n, (DVec2::ZERO, 0.0));
    let items = out.chunks_mut(PASS_CHUNK).enumerate();
    map_items(crate::mechanics::pool_for(pool, n), items, |(c, part)| {
        on_widest(
            #[inline(always)]
            || {
                // Every slice cut to the range: no bounds checks in the loop.
                let (lo, m) = (c * PASS_CHUNK, part.len());
                let force = &forces.force[lo..lo + m];
                let (torque, len) = (&forces.torque[lo..lo + m], &state.len[lo..lo + m]);
                for k in 0..m {
                    part[k] = motion(force[k], torque[k], len[k], friction);
                }
            },
        );
    });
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
    /// Largest move of a rod's outline in this step, `|Δr| + |Δθ| (l − d)/2`
    /// ([`outline_move`]), in `d`.
    pub max_move: f64,
    /// Whether the step's last force evaluation ([`Dynamics::forces_at`])
    /// was at its result, exactly as written back: then the next step
    /// starts from those forces if nothing changed the cells in between
    /// (see [`Dynamics::take_scratch`]).
    pub forces_at_end: bool,
    /// Whether the step found every position, angle and length it wrote
    /// finite (forward Euler checks in its update's pass; adaptive RKC's
    /// evaluation at the result rejects a trial with a non-finite value);
    /// the engine checks the result itself otherwise, before writing it
    /// back.
    pub checked_finite: bool,
    /// What set the length of the step ([`StepLimit`]).
    pub limit: StepLimit,
}

/// What set the length of an accepted step: counted per frame in
/// `timing.csv` (`landed_steps`, `guard_steps`), so a run shows which
/// constraint its adaptive steps are held to.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum StepLimit {
    /// The method: a fixed step, or an adaptive step's error control (the
    /// size its last error estimate proposed, a rejection's cut, or the
    /// first step's `dt`).
    #[default]
    Method,
    /// Shortened to end on an output frame or just past a division.
    Landed,
    /// Sized to keep the largest move of a rod's outline below the step
    /// guard's limit (an adaptive step whose error control allowed more).
    Guard,
}

impl StepLimit {
    /// What set an accepted adaptive step of length `h`, tried where the
    /// method proposed `proposal` (its `dt`, set by `set_by`): shorter, it
    /// was cut to land on an event.
    pub fn of_step(h: f64, proposal: f64, set_by: StepLimit) -> StepLimit {
        if h < proposal {
            StepLimit::Landed
        } else {
            set_by
        }
    }
}

/// How a method chooses its steps, as far as a step that broke the run's
/// guard is concerned ([`Stepper::kind`]): whether such a step is a sign of
/// instability, and what to change.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MethodKind {
    /// An explicit method at a fixed step (forward Euler, Heun): stable
    /// only below a step set by the stiffest contact, so a step that breaks
    /// the guard is most likely past it.
    FixedExplicit,
    /// Fixed-step RKC: as many stages as the step's stiffness needs, so
    /// the step stays stable and the guard caught a long move.
    FixedStages,
    /// An adaptive explicit method: its error control accepted the step.
    Adaptive,
    /// An implicit method (stable at any step), with error control
    /// (`adaptive`) or at a fixed step.
    Implicit {
        /// Whether the method controls its error and retries steps.
        adaptive: bool,
    },
}

/// A time-stepping method. Implementations advance `state` in place.
pub trait Stepper: Send + Sync + 'static {
    /// Name as used in scenario files and on the command line.
    fn name(&self) -> &'static str;
    /// Whether the stepper wants `max_dt` to end steps on output frames and
    /// just past the next division (the adaptive methods and backward Euler
    /// do; the explicit fixed steps ignore it).
    fn lands_on_events(&self) -> bool {
        false
    }
    /// Whether steps that land on events also land just past divisions
    /// (only with [`Self::lands_on_events`]). A method that steps over them
    /// lets cells divide at the step's end, as of their exact division time.
    fn lands_on_divisions(&self) -> bool {
        true
    }
    /// What a step that broke the run's guard says about the method, for
    /// the run's error message: by default, that of an explicit method
    /// with a fixed step (past its stability limit).
    fn kind(&self) -> MethodKind {
        MethodKind::FixedExplicit
    }
    /// Advance `state` by one step of at most `max_dt`.
    fn step(
        &mut self,
        state: &mut CellState,
        dynamics: &mut Dynamics<'_>,
        max_dt: f64,
    ) -> Result<StepReport, StepError>;
    /// The packed order changed between steps ([`crate::order`]):
    /// `new_of_old[i]` is the new index of the cell at index `i`. A
    /// stepper that keeps per-cell values from one step to the next puts
    /// them in the new order.
    fn renumber(&mut self, _new_of_old: &[u32]) {}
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
/// update); returns the largest move of a rod's outline ([`outline_move`]),
/// or infinity if some position, angle or length it wrote is not finite.
pub fn euler_update(
    state: &mut CellState,
    dynamics: &Dynamics<'_>,
    forces: &ContactForces,
    dt: f64,
) -> f64 {
    let (friction, width) = (dynamics.physics.friction, dynamics.physics.width);
    let n = state.len();
    let items = state.chunks_mut(PASS_CHUNK).zip(
        forces
            .force
            .chunks(PASS_CHUNK)
            .zip(forces.torque.chunks(PASS_CHUNK)),
    );
    let pool = crate::mechanics::pool_for(dynamics.pool, n);
    map_items(pool, items, |((pos, theta, len, rate), (f, t))| {
        on_widest(
            #[inline(always)]
            || euler_cells(pos, theta, len, rate, f, t, dt, friction, width),
        )
    })
    .into_iter()
    .fold(0.0, f64::max)
}

/// [`euler_update`] on one range of cells (all slices of one length, cut
/// so the loop has no bounds checks and vectorizes); the largest move, or
/// infinity for a non-finite result.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn euler_cells(
    pos: &mut [DVec2],
    theta: &mut [f64],
    len: &mut [f64],
    rate: &[f64],
    f: &[DVec2],
    t: &[f64],
    dt: f64,
    friction: f64,
    width: f64,
) -> f64 {
    let n = pos.len();
    let (theta, len, rate, f, t) = (&mut theta[..n], &mut len[..n], &rate[..n], &f[..n], &t[..n]);
    largest_of(
        n,
        #[inline(always)]
        |i| {
            let (v, w) = motion(f[i], t[i], len[i], friction);
            let moved = dt * outline_move(v.length(), w, len[i], width);
            let (p, th, l) = (pos[i] + dt * v, theta[i] + dt * w, len[i] + dt * rate[i]);
            (pos[i], theta[i], len[i]) = (p, th, l);
            // The sum of the new values is NaN or infinite if one of them
            // is (or, harmlessly, if it overflows: the engine then looks and
            // finds every value finite).
            let s = p.x + p.y + th + l;
            if s.is_finite() { moved } else { f64::INFINITY }
        },
    )
}

/// The largest of `cell(i)` over `0..n` (0 for none; NaNs are dropped, as
/// `f64::max` does), calling `cell` in order. The values go to a buffer a
/// block at a time and their largest is taken in eight lanes, so a loop
/// that also writes each cell's values still vectorizes (a running maximum
/// keeps it from that). A maximum is the same in any order.
#[inline(always)]
pub fn largest_of(n: usize, mut cell: impl FnMut(usize) -> f64) -> f64 {
    const BLOCK: usize = 256;
    let mut values = [0.0f64; BLOCK];
    let mut most = [0.0f64; 8];
    for start in (0..n).step_by(BLOCK) {
        let m = BLOCK.min(n - start);
        for (j, value) in values[..m].iter_mut().enumerate() {
            *value = cell(start + j);
        }
        let mut blocks = values[..m].chunks_exact(8);
        for block in &mut blocks {
            for (most, &x) in most.iter_mut().zip(block) {
                *most = most.max(x);
            }
        }
        most[0] = blocks
            .remainder()
            .iter()
            .fold(most[0], |m: f64, &x| m.max(x));
    }
    most.into_iter().fold(0.0, f64::max)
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
            forces_at_end: false,
            checked_finite: max_move.is_finite(),
            limit: StepLimit::Method,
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
        let (friction, width) = (dynamics.physics.friction, dynamics.physics.width);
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
                max_move = max_move.max(dt * outline_move(v.length(), w, state.len[i], width));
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
            forces_at_end: false,
            checked_finite: false,
            limit: StepLimit::Method,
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
    /// Largest move of a rod's outline per step ([`outline_move`]), in `d`
    /// (the guard's limit).
    pub max_move: f64,
    heun: Heun,
    start: CellState,
    /// What set `dt`, the next trial's size.
    dt_limit: StepLimit,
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
            dt_limit: StepLimit::Method,
        }
    }
}

impl Stepper for AdaptiveHeun {
    fn name(&self) -> &'static str {
        "adaptive-heun"
    }

    fn kind(&self) -> MethodKind {
        MethodKind::Adaptive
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
                let limit = StepLimit::of_step(dt, self.dt, self.dt_limit);
                // Don't let a step shortened to land on a frame or a
                // division shrink the next one.
                if dt == self.dt || factor < 1.0 {
                    self.dt = dt * factor;
                    self.dt_limit = StepLimit::Method;
                }
                return Ok(StepReport {
                    dt,
                    evaluations: dynamics.evaluations,
                    rejected,
                    max_move: report.max_move,
                    forces_at_end: false,
                    checked_finite: false,
                    limit,
                });
            }
            rejected += 1;
            state.clone_from(&self.start);
            self.dt = dt * if finite { factor.min(0.5) } else { 0.2 };
            // Cut for the guard alone: the error would have allowed more.
            self.dt_limit = if finite && error <= self.tolerance {
                StepLimit::Guard
            } else {
                StepLimit::Method
            };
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
    /// The last step's bound on the spectral radius.
    pub last_rho: f64,
    stages: RkcStages,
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

/// First-order RKC's damping (that of Verwer, Hundsdorfer & Sommeijer's RKC1).
const RKC1_DAMPING: f64 = 0.05;

/// The order of an RKC step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum RkcOrder {
    /// Damped Chebyshev, first order: the stability interval is about
    /// 1.93 s² ([`rkc1_stability_interval`]), so about 0.58× the stages of
    /// second order for the same step.
    First,
    /// RKC2 (the default): about 0.653 s².
    #[default]
    Second,
}

/// Length of the real stability interval of `s`-stage first-order RKC with
/// damping 0.05: `β(s) = (1 + w0) T'_s(w0) / T_s(w0)` (≈ 1.93 s²).
pub fn rkc1_stability_interval(s: usize) -> f64 {
    let s = s.max(1);
    let w0 = 1.0 + RKC1_DAMPING / (s * s) as f64;
    let (t, t1, _) = chebyshev(s, w0);
    (1.0 + w0) * t1[s] / t[s]
}

/// Length of the real stability interval of `s`-stage RKC2 with damping
/// ε = 2/13: `β(s) = (w0 + 1) T''_s(w0) / T'_s(w0)` (≈ 0.653 s² for large `s`).
pub fn rkc_stability_interval(s: usize) -> f64 {
    let s = s.max(2);
    let w0 = 1.0 + RKC_DAMPING / (s * s) as f64;
    let (_, t1, t2) = chebyshev(s, w0);
    (w0 + 1.0) * t2[s] / t1[s]
}

/// The stage recursion of second-order RKC, shared by [`Rkc`] and
/// [`AdaptiveRkc`]: the step's start state and slopes, and the two stage
/// states the three-term recursion needs.
#[derive(Debug, Clone, Default)]
pub struct RkcStages {
    /// The state at the step's start.
    pub y0: CellState,
    /// The slopes `(dr/dt, dθ/dt)` at the step's start.
    pub f0: Vec<(DVec2, f64)>,
    prev: CellState,
    prev2: CellState,
}

/// `to = from.clone()`, in ranges of [`PASS_CHUNK`] cells on `pool`'s
/// threads (from [`crate::mechanics::PARALLEL_MIN_CELLS`] cells).
fn copy_state(to: &mut CellState, from: &CellState, pool: Option<&Team>) {
    let n = from.len();
    to.resize(n);
    let items = to.slices_mut().chunks(PASS_CHUNK).into_iter().enumerate();
    map_items(crate::mechanics::pool_for(pool, n), items, |(c, mut to)| {
        copy_cells(&mut to, from, c * PASS_CHUNK);
    });
}

/// Cells `lo..lo + to.len()` of `from` into `to`.
fn copy_cells(to: &mut crate::neighbours::CellSlicesMut<'_>, from: &CellState, lo: usize) {
    let hi = lo + to.len();
    to.entity.copy_from_slice(&from.entity[lo..hi]);
    to.pos.copy_from_slice(&from.pos[lo..hi]);
    to.theta.copy_from_slice(&from.theta[lo..hi]);
    to.len.copy_from_slice(&from.len[lo..hi]);
    to.rate.copy_from_slice(&from.rate[lo..hi]);
    to.pop.copy_from_slice(&from.pop[lo..hi]);
}

/// A rod writer's stamp and chunks, one per [`PASS_CHUNK`] cells, for a
/// pass to zip with its own chunks; without a writer, `None` for each.
fn rod_chunks(
    writer: Option<RodWriter<'_>>,
) -> (Option<RodStamp>, impl Iterator<Item = Option<RodChunk<'_>>>) {
    let (stamp, chunks) = match writer {
        Some(writer) => {
            let (stamp, chunks) = writer.into_chunks();
            (Some(stamp), chunks)
        }
        None => (None, Vec::new()),
    };
    let chunks = chunks.into_iter().map(Some);
    (stamp, chunks.chain(std::iter::repeat_with(|| None)))
}

/// One RKC stage's combination (see [`RkcStages::advance`]).
struct Stage {
    c0: f64,
    mu: f64,
    nu: f64,
    mu_t: f64,
    gamma_t: f64,
    h: f64,
    friction: f64,
    /// First-order stages: `c0` and `gamma_t` are zero, so the terms of
    /// `Y0` and `F0` are left out (they add only zeros) and their arrays
    /// are not read.
    first: bool,
}

impl Stage {
    /// The stage for `cells`, written over the stage before last (`two`),
    /// from the step's start `y0` (slopes `f0`) and the last stage `one`
    /// (forces `forces`), in vector lanes ([`on_widest`]): the same
    /// operations in the same order per cell, so the same bits on any
    /// machine.
    #[inline]
    fn apply(
        &self,
        two: (&mut [DVec2], &mut [f64], &mut [f64]),
        y0: &CellState,
        one: &CellState,
        forces: &ContactForces,
        f0: &[(DVec2, f64)],
        lo: usize,
    ) {
        on_widest(
            #[inline(always)]
            || self.apply_lanes(two, y0, one, forces, f0, lo),
        );
    }

    /// Cells `lo..` as many as `two` holds. Every slice is cut to that
    /// range first, so the loop has no bounds checks and vectorizes.
    #[inline(always)]
    fn apply_lanes(
        &self,
        (pos2, theta2, len2): (&mut [DVec2], &mut [f64], &mut [f64]),
        y0: &CellState,
        one: &CellState,
        forces: &ContactForces,
        f0: &[(DVec2, f64)],
        lo: usize,
    ) {
        let Self {
            c0,
            mu,
            nu,
            mu_t,
            gamma_t,
            h,
            friction,
            first,
        } = *self;
        let (n, hi) = (pos2.len(), lo + pos2.len());
        let (theta2, len2) = (&mut theta2[..n], &mut len2[..n]);
        let y0_rate = &y0.rate[lo..hi];
        let (one_pos, one_theta, one_len) =
            (&one.pos[lo..hi], &one.theta[lo..hi], &one.len[lo..hi]);
        let (force, torque) = (&forces.force[lo..hi], &forces.torque[lo..hi]);
        if first {
            for k in 0..n {
                let (fv, fw) = motion(force[k], torque[k], one_len[k], friction);
                pos2[k] = mu * one_pos[k] + nu * pos2[k] + mu_t * h * fv;
                theta2[k] = mu * one_theta[k] + nu * theta2[k] + mu_t * h * fw;
                len2[k] = mu * one_len[k] + nu * len2[k] + mu_t * h * y0_rate[k];
            }
            return;
        }
        let (y0_pos, y0_theta, y0_len) = (&y0.pos[lo..hi], &y0.theta[lo..hi], &y0.len[lo..hi]);
        let f0 = &f0[lo..hi];
        for k in 0..n {
            let (fv, fw) = motion(force[k], torque[k], one_len[k], friction);
            let (gv, gw) = f0[k];
            pos2[k] =
                c0 * y0_pos[k] + mu * one_pos[k] + nu * pos2[k] + mu_t * h * fv + gamma_t * h * gv;
            theta2[k] = c0 * y0_theta[k]
                + mu * one_theta[k]
                + nu * theta2[k]
                + mu_t * h * fw
                + gamma_t * h * gw;
            len2[k] =
                c0 * y0_len[k] + mu * one_len[k] + nu * len2[k] + (mu_t + gamma_t) * h * y0_rate[k];
        }
    }
}

impl RkcStages {
    /// Take `state`, with contact forces `forces`, as the step's start
    /// (copied on `pool`'s threads when given).
    pub fn start(
        &mut self,
        state: &CellState,
        forces: &ContactForces,
        friction: f64,
        pool: Option<&Team>,
    ) {
        copy_state(&mut self.y0, state, pool);
        slopes_on(state, forces, friction, &mut self.f0, pool);
    }

    /// One RKC2 step of size `h` with `s ≥ 2` stages from the start: writes
    /// the result into `state` (positions and angles from the stages,
    /// lengths exactly `l0 + h g`) and returns the largest move of a rod
    /// point, `|Δr| + |Δθ| l/2`, in `d`. Costs `s − 1` force evaluations.
    pub fn advance(
        &mut self,
        state: &mut CellState,
        dynamics: &mut Dynamics<'_>,
        h: f64,
        s: usize,
    ) -> Result<f64, StepError> {
        self.advance_order(state, dynamics, h, s, RkcOrder::Second)
    }

    /// One step as [`Self::advance`] of the given order: first-order RKC
    /// (damped Chebyshev, `s ≥ 1`, [`rkc1_stability_interval`]) takes the
    /// same recursion with `b_j = 1 / T_j(w0)`, `w1 = T_s(w0) / T'_s(w0)`,
    /// no `Y0` and no `F0` terms after the first stage.
    pub fn advance_order(
        &mut self,
        state: &mut CellState,
        dynamics: &mut Dynamics<'_>,
        h: f64,
        s: usize,
        order: RkcOrder,
    ) -> Result<f64, StepError> {
        self.advance_with(state, dynamics, h, s, order, false)
            .map(|(max_move, _)| max_move)
    }

    /// [`Self::advance_order`], and with `evaluate_result` the result's
    /// rods written into the list on the way: the caller is to evaluate the
    /// forces at `state` next, with [`Dynamics::forces_at_written`] given
    /// what this returns.
    fn advance_with(
        &mut self,
        state: &mut CellState,
        dynamics: &mut Dynamics<'_>,
        h: f64,
        s: usize,
        order: RkcOrder,
        evaluate_result: bool,
    ) -> Result<(f64, Option<Written>), StepError> {
        let first = order == RkcOrder::First;
        let s = if first { s.max(1) } else { s.max(2) };
        let (friction, width) = (dynamics.physics.friction, dynamics.physics.width);
        let damping = if first { RKC1_DAMPING } else { RKC_DAMPING };
        let w0 = 1.0 + damping / (s * s) as f64;
        let (t, t1, t2) = chebyshev(s, w0);
        let (w1, b): (f64, Vec<f64>) = if first {
            (t[s] / t1[s], t.iter().map(|&tj| 1.0 / tj).collect())
        } else {
            let b = (0..=s)
                .map(|j| {
                    let j = j.max(2);
                    t2[j] / (t1[j] * t1[j])
                })
                .collect();
            (t1[s] / t2[s], b)
        };
        let a = |j: usize| if first { 0.0 } else { 1.0 - b[j] * t[j] };
        let RkcStages {
            y0,
            f0,
            prev,
            prev2,
        } = self;
        let n = y0.len();
        let pool = crate::mechanics::pool_for(dynamics.pool, n);
        // Y1 = Y0 + μ̃1 h F0 (lengths follow at their own linear rate), and
        // Y0 as the stage before it: one pass on the pool.
        let mu1 = b[1] * w1;
        prev.resize(n);
        prev2.resize(n);
        // Each pass that computes a state to evaluate writes its rods into
        // the list on the way (`RodWriter`), while the values are at hand.
        let mut written = {
            // With one stage this state is the result's, not evaluated.
            let writer = dynamics.forces_and_rod_writer(n, s >= 2).1;
            let (stamp, rods) = rod_chunks(writer);
            let items = prev
                .slices_mut()
                .chunks(PASS_CHUNK)
                .into_iter()
                .zip(prev2.slices_mut().chunks(PASS_CHUNK))
                .enumerate()
                .zip(rods);
            let (y0, f0) = (&*y0, &*f0);
            let parts = map_items(pool, items, |((c, (one, mut two)), rods)| {
                let lo = c * PASS_CHUNK;
                copy_cells(&mut two, y0, lo);
                let (m, hi) = (one.len(), lo + one.len());
                // Positions, angles and lengths are written below.
                one.entity.copy_from_slice(&y0.entity[lo..hi]);
                one.rate.copy_from_slice(&y0.rate[lo..hi]);
                one.pop.copy_from_slice(&y0.pop[lo..hi]);
                on_widest(
                    #[inline(always)]
                    || {
                        let (pos, theta, len) =
                            (&mut one.pos[..m], &mut one.theta[..m], &mut one.len[..m]);
                        let (y0_pos, y0_theta) = (&y0.pos[lo..hi], &y0.theta[lo..hi]);
                        let (y0_len, y0_rate) = (&y0.len[lo..hi], &y0.rate[lo..hi]);
                        let f0 = &f0[lo..hi];
                        for k in 0..m {
                            let (v, w) = f0[k];
                            pos[k] = y0_pos[k] + mu1 * h * v;
                            theta[k] = y0_theta[k] + mu1 * h * w;
                            len[k] = y0_len[k] + mu1 * h * y0_rate[k];
                        }
                    },
                );
                rods.map(|rods| rods.write(one.entity, one.pos, one.theta, one.len))
            });
            stamp.map(|stamp| stamp.seal(parts.into_iter().flatten()))
        };
        for j in 2..=s {
            let mu = 2.0 * b[j] * w0 / b[j - 1];
            let nu = -b[j] / b[j - 2];
            let mu_t = 2.0 * b[j] * w1 / b[j - 1];
            let gamma_t = -a(j - 1) * mu_t;
            dynamics.forces_at_written(prev, written.take())?;
            // The last stage's lengths are replaced below: its rods are
            // written there.
            let (forces, writer) = dynamics.forces_and_rod_writer(n, j < s);
            let (stamp, rods) = rod_chunks(writer);
            let c0 = if first { 0.0 } else { 1.0 - mu - nu };
            // Cell by cell, in fixed chunks on the pool: the same
            // arithmetic for any number of threads. The stage's slopes are
            // taken from its forces on the way (as `slopes_on` would), and
            // the next stage overwrites the one before last, which it no
            // longer needs: then the two swap.
            let items = prev2
                .slices_mut()
                .chunks(PASS_CHUNK)
                .into_iter()
                .enumerate()
                .zip(rods);
            let (y0, f0, one) = (&*y0, &*f0, &*prev);
            let stage = Stage {
                c0,
                mu,
                nu,
                mu_t,
                gamma_t,
                h,
                friction,
                first,
            };
            let parts = map_items(pool, items, |((c, two), rods)| {
                let lo = c * PASS_CHUNK;
                stage.apply(
                    (&mut *two.pos, &mut *two.theta, &mut *two.len),
                    y0,
                    one,
                    forces,
                    f0,
                    lo,
                );
                // The list's last update was at this step's last stage,
                // whose cells these are.
                rods.map(|rods| rods.write_same_cells(two.entity, two.pos, two.theta, two.len))
            });
            written = stamp.map(|stamp| stamp.seal(parts.into_iter().flatten()));
            std::mem::swap(prev, prev2);
        }
        // The last stage's positions and angles become the result (the
        // buffers trade places: the next trial writes all of `prev`).
        assert_eq!(state.len(), n, "the step's cells are its start's");
        std::mem::swap(&mut state.pos, &mut prev.pos);
        std::mem::swap(&mut state.theta, &mut prev.theta);
        let y0 = &*y0;
        let writer = dynamics.forces_and_rod_writer(n, evaluate_result).1;
        let (stamp, rods) = rod_chunks(writer);
        let items = state
            .slices_mut()
            .chunks(PASS_CHUNK)
            .into_iter()
            .enumerate()
            .zip(rods);
        let parts = map_items(pool, items, |((c, cells), rods)| {
            let (lo, m) = (c * PASS_CHUNK, cells.pos.len());
            let hi = lo + m;
            let moved = on_widest(
                #[inline(always)]
                || {
                    let (pos, theta) = (&cells.pos[..m], &cells.theta[..m]);
                    let len = &mut cells.len[..m];
                    let (y0_pos, y0_theta) = (&y0.pos[lo..hi], &y0.theta[lo..hi]);
                    let (y0_len, y0_rate) = (&y0.len[lo..hi], &y0.rate[lo..hi]);
                    largest_of(m, |k| {
                        let dr = (pos[k] - y0_pos[k]).length();
                        let dth = (theta[k] - y0_theta[k]).abs();
                        // Growth is linear: exact, whatever the stages did with rounding.
                        len[k] = y0_len[k] + h * y0_rate[k];
                        outline_move(dr, dth, y0_len[k], width)
                    })
                },
            );
            // With two stages or more the list's last update was at one of
            // this step's stages, whose cells these are.
            let rods = rods.map(|rods| match s {
                1 => rods.write(cells.entity, cells.pos, cells.theta, cells.len),
                _ => rods.write_same_cells(cells.entity, cells.pos, cells.theta, cells.len),
            });
            (moved, rods)
        });
        let max_move = parts.iter().map(|p| p.0).fold(0.0, f64::max);
        let written = stamp.map(|stamp| stamp.seal(parts.into_iter().filter_map(|p| p.1)));
        Ok((max_move, written))
    }

    /// Put `state` back to the step's start.
    pub fn restore(&self, state: &mut CellState, pool: Option<&Team>) {
        copy_state(state, &self.y0, pool);
    }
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
    /// interval `β(s)` (≈ 0.653 s² for ε = 2/13, but only 1.96 at `s = 2`
    /// and 5.23 at `s = 3`, [`rkc_stability_interval`]) must cover `dt ρ`,
    /// with 10 % to spare; at least 2.
    pub fn stages_for(dt: f64, rho: f64) -> usize {
        let target = 1.1 * dt * rho;
        let mut s = ((target / 0.653).sqrt().ceil() as usize).clamp(2, 10_000);
        while s < 10_000 && rkc_stability_interval(s) < target {
            s += 1;
        }
        s
    }

    /// [`Self::stages_for`] for a step of `order`: first order needs
    /// `β1(s) ≈ 1.93 s²` ([`rkc1_stability_interval`]) to cover `1.1 dt ρ`,
    /// and at least 1 stage.
    pub fn stages_for_order(dt: f64, rho: f64, order: RkcOrder) -> usize {
        if order == RkcOrder::Second {
            return Self::stages_for(dt, rho);
        }
        let target = 1.1 * dt * rho;
        let mut s = ((target / 1.93).sqrt().floor() as usize).clamp(1, 10_000);
        while s < 10_000 && rkc1_stability_interval(s) < target {
            s += 1;
        }
        s
    }

    /// One step of size `h` with exactly `s` stages from `state` (whose
    /// contact forces are `dynamics.forces`), whatever the stiffness.
    pub fn step_with_stages(
        &mut self,
        state: &mut CellState,
        dynamics: &mut Dynamics<'_>,
        h: f64,
        s: usize,
    ) -> Result<f64, StepError> {
        self.stages.start(
            state,
            dynamics.forces,
            dynamics.physics.friction,
            dynamics.pool,
        );
        self.stages.advance(state, dynamics, h, s)
    }
}

impl Stepper for Rkc {
    fn name(&self) -> &'static str {
        "rkc"
    }

    fn kind(&self) -> MethodKind {
        MethodKind::FixedStages
    }

    fn step(
        &mut self,
        state: &mut CellState,
        dynamics: &mut Dynamics<'_>,
        _max_dt: f64,
    ) -> Result<StepReport, StepError> {
        let h = self.dt;
        let rho = dynamics.stiffness_bound(state)?;
        let s = Self::stages_for(h, rho);
        self.last_stages = s;
        self.last_rho = rho;
        let max_move = self.step_with_stages(state, dynamics, h, s)?;
        Ok(StepReport {
            dt: h,
            evaluations: dynamics.evaluations,
            rejected: 0,
            max_move,
            forces_at_end: false,
            checked_finite: false,
            limit: StepLimit::Method,
        })
    }
}

/// The spectral radius of the mechanics' Jacobian `J = ∂(dr/dt, dθ/dt)/∂(r, θ)`
/// by a nonlinear power iteration, as in the RKC code of Sommeijer, Shampine
/// & Verwer: `J v ≈ (F(y + ε v) − F(y)) / ε` from force evaluations, with
/// `v` warm-started from the last estimate's eigenvector.
///
/// Contact mechanics is a gradient flow with a diagonal mobility `M`
/// (`J = −M H`, `H` the Hessian of the contact energy), so `J` is
/// self-adjoint in the inner product weighted by `M⁻¹` (`ζ l` for
/// translation, `ζ l³/12` for rotation). In that norm every ratio
/// `|J v| / |v|` is a lower bound of the spectral radius and the iteration
/// climbs to it; a small pseudo-random part is mixed into the warm start each
/// time, so that a mode that became the stiffest elsewhere in the colony
/// is found too.
#[derive(Debug, Clone, Default)]
pub struct PowerIteration {
    /// Iterations (force evaluations) of the last estimate.
    pub last_iterations: usize,
    v: Vec<(DVec2, f64)>,
    probe: CellState,
    seed: u64,
}

impl PowerIteration {
    /// Largest rod-point displacement of a probe `y + ε v`, in `d`: small
    /// enough for a linear response (overlaps are ~1e-2 d), large enough
    /// for 7 digits of the force difference.
    const PROBE: f64 = 1e-7;

    /// Put the warm start in a new packed order (see [`Stepper::renumber`]);
    /// cells beyond it (born since the last estimate) start from zero.
    pub fn renumber(&mut self, new_of_old: &[u32]) {
        let mut v = vec![(DVec2::ZERO, 0.0); new_of_old.len()];
        for (&j, &x) in new_of_old.iter().zip(&self.v) {
            v[j as usize] = x;
        }
        self.v = v;
    }

    /// Start the next estimate from `v` (e.g. a rejected step's error,
    /// which an unstable mode dominates) instead of the last eigenvector.
    pub fn seed(&mut self, v: impl Iterator<Item = (DVec2, f64)>) {
        self.v.clear();
        self.v.extend(v);
    }

    /// Estimate the spectral radius at `state`, whose slopes are `f0`: at
    /// most `max_iterations` iterations, stopping when two successive ratios
    /// agree to `rel_tol`. Returns the largest ratio seen (a lower bound
    /// that converges to the spectral radius).
    pub fn estimate(
        &mut self,
        state: &CellState,
        f0: &[(DVec2, f64)],
        dynamics: &mut Dynamics<'_>,
        max_iterations: usize,
        rel_tol: f64,
    ) -> Result<f64, StepError> {
        let n = state.len();
        let friction = dynamics.physics.friction;
        let w = |i: usize| {
            let l = state.len[i];
            (l, l * l * l / 12.0)
        };
        let norm = |v: &[(DVec2, f64)]| {
            v.iter()
                .enumerate()
                .map(|(i, &(p, t))| {
                    let (wp, wt) = w(i);
                    wp * p.length_squared() + wt * t * t
                })
                .sum::<f64>()
                .sqrt()
        };
        // Warm start, resized to the colony (daughters are appended) and
        // mixed with 1 % of a pseudo-random vector.
        self.v.resize(n, (DVec2::ZERO, 0.0));
        let scale = {
            let nv = norm(&self.v);
            if nv > 0.0 && nv.is_finite() {
                0.01 * nv / (n as f64).sqrt()
            } else {
                1.0
            }
        };
        self.seed = self.seed.wrapping_add(1);
        let mut z = crate::growth::mix64(self.seed);
        let mut next = || {
            z = crate::growth::mix64(z);
            (z >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        for i in 0..n {
            let (wp, wt) = w(i);
            let r = DVec2::new(next(), next()) / wp.sqrt();
            let t = next() / wt.sqrt();
            self.v[i].0 += scale * r;
            self.v[i].1 += scale * t;
        }
        self.probe.clone_from(state);
        let mut sigma: f64 = 0.0;
        let mut last = 0.0;
        let mut stage = Vec::with_capacity(n);
        let mut terms = vec![0.0; n];
        self.last_iterations = 0;
        // The passes over the cells run in ranges on the pool; only the
        // norm's sum runs in cell order, as a serial sum of the same terms
        // (so the estimate has the same bits for any number of threads).
        let team = dynamics.pool;
        let pool = crate::mechanics::pool_for(team, n);
        let mut nv = norm(&self.v);
        for k in 0..max_iterations {
            let items = self.v.chunks(PASS_CHUNK).zip(state.len.chunks(PASS_CHUNK));
            let big = map_items(pool, items, |(v, len)| {
                v.iter()
                    .zip(len)
                    .map(|(&(p, t), &l)| p.length() + 0.5 * t.abs() * l)
                    .fold(0.0, f64::max)
            })
            .into_iter()
            .fold(0.0, f64::max);
            if !(big > 0.0 && big.is_finite()) {
                break;
            }
            let eps = Self::PROBE / big;
            let items = self
                .probe
                .pos
                .chunks_mut(PASS_CHUNK)
                .zip(self.probe.theta.chunks_mut(PASS_CHUNK))
                .enumerate();
            let v = &self.v;
            map_items(pool, items, |(c, (pos, theta))| {
                let lo = c * PASS_CHUNK;
                for (k, (pos, theta)) in pos.iter_mut().zip(theta.iter_mut()).enumerate() {
                    *pos = state.pos[lo + k] + eps * v[lo + k].0;
                    *theta = state.theta[lo + k] + eps * v[lo + k].1;
                }
            });
            let forces = dynamics.forces_at(&self.probe)?;
            slopes_on(&self.probe, forces, friction, &mut stage, team);
            self.last_iterations = k + 1;
            let items = self
                .v
                .chunks_mut(PASS_CHUNK)
                .zip(terms.chunks_mut(PASS_CHUNK))
                .enumerate();
            let stage = &stage;
            map_items(pool, items, |(c, (v, terms))| {
                let lo = c * PASS_CHUNK;
                for (k, (v, term)) in v.iter_mut().zip(terms.iter_mut()).enumerate() {
                    let i = lo + k;
                    *v = ((stage[i].0 - f0[i].0) / eps, (stage[i].1 - f0[i].1) / eps);
                    let (wp, wt) = w(i);
                    *term = wp * v.0.length_squared() + wt * v.1 * v.1;
                }
            });
            let next = terms.iter().sum::<f64>().sqrt();
            let ratio = next / nv;
            nv = next;
            if !ratio.is_finite() {
                break;
            }
            sigma = sigma.max(ratio);
            if k >= 2 && (ratio - last).abs() <= rel_tol * ratio {
                break;
            }
            last = ratio;
        }
        Ok(sigma)
    }
}

/// How [`AdaptiveRkc`] bounds the spectral radius that sets its stage count.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum SpectralEstimate {
    /// Power iteration ([`PowerIteration`]) every 25 accepted steps and
    /// after a rejection, times 1.2, capped by the Gershgorin bound.
    #[default]
    PowerIteration,
    /// The Gershgorin bound ([`Dynamics::stiffness_bound`]) at every step.
    Gershgorin,
}

/// How [`AdaptiveRkc`] reduces the cells' local errors to one number.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum ErrorNorm {
    /// Root mean square over the cells (the RKC code's norm).
    #[default]
    Rms,
    /// The largest over the cells.
    Max,
    /// The root mean square over each population's cells, the largest of
    /// them: a small population (the tracer ring's 25 passive rods among a
    /// thousand growing cells) is held to the tolerance as the others are,
    /// where the colony's mean hardly sees it.
    PopulationRms,
}

impl ErrorNorm {
    /// Every norm, the default first.
    pub const ALL: [ErrorNorm; 3] = [ErrorNorm::Rms, ErrorNorm::Max, ErrorNorm::PopulationRms];

    /// Their names ([`Self::name`]), in that order.
    pub const NAMES: [&'static str; 3] = [
        ErrorNorm::Rms.name(),
        ErrorNorm::Max.name(),
        ErrorNorm::PopulationRms.name(),
    ];

    /// The norm's name on the command line (`--error-norm`) and in a
    /// comparison's rung names.
    pub const fn name(self) -> &'static str {
        match self {
            ErrorNorm::Rms => "rms",
            ErrorNorm::Max => "max",
            ErrorNorm::PopulationRms => "population-rms",
        }
    }

    /// The norm named `name` ([`Self::name`]), if any.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|n| n.name() == name)
    }
}

/// [`ErrorNorm::PopulationRms`] of the cells' `errors`, `pop` their
/// populations.
fn population_rms(errors: &[f64], pop: &[u16]) -> f64 {
    let mut sums: Vec<(f64, usize)> = Vec::new();
    for (&e, &p) in errors.iter().zip(pop) {
        let p = p as usize;
        if p >= sums.len() {
            sums.resize(p + 1, (0.0, 0));
        }
        sums[p].0 += e * e;
        sums[p].1 += 1;
    }
    (sums.iter().filter(|s| s.1 > 0))
        .map(|&(sq, k)| (sq / k as f64).sqrt())
        .fold(0.0, f64::max)
}

/// Second-order RKC with the embedded error estimate and step-size control
/// of Sommeijer, Shampine & Verwer (1998).
///
/// Each trial step of size `h` takes `s` stages, with `s` from the
/// spectral radius `ρ` (`0.653 s² ≥ 1.1 h ρ`, [`Rkc::stages_for`]), then
/// evaluates the forces at the result and estimates the local error as
/// `est = 0.8 (y_n − y_{n+1}) + 0.4 h (F_n + F_{n+1})`, measured like
/// [`AdaptiveHeun`]'s at rod points, `|est_r| + |est_θ| l/2` in `d` per cell
/// and per step, and reduced over the cells by [`ErrorNorm`] (default the
/// RKC code's root mean square). A step with error above `tolerance`, a move
/// above `max_move` (the guard's limit) or a non-finite value is rejected and
/// retried smaller (`0.8 (tol/err)^⅓`, at least ×0.1); after an accepted
/// step the next is sized by the SSV98 predictive controller
/// (`h · 0.8 (h/h_old) (err_old/err)^⅓ / err^⅓`, at most ×10), and no
/// longer than would move a rod's outline `0.8 max_move` if moves grow with the
/// step (in a colony it is mostly that guard, not the error, that bounds
/// the steps which do not end on a division). Steps end on
/// output frames and just past the next division (`max_dt`), and a step
/// shortened to land there does not shrink the next one. Rejected trials
/// are undone completely (lengths are recomputed from the step's start),
/// so a division is never skipped or taken twice. The run fails only when
/// the step would fall below `dt_min`.
///
/// `ρ` is by default a power iteration ([`PowerIteration`]) warm-started
/// from its last eigenvector, redone every 25 accepted steps and after a
/// rejection by more than twice the tolerance (then started from the
/// rejected step's error, which an unstable mode dominates; see
/// `SUSPECT_ERROR`), with the RKC code's safety factor 1.2 and never
/// above the Gershgorin bound. On the droplet's colonies the bound is 8.4×
/// the spectral radius, so the iteration needs ~2.9× fewer stages
/// (BENCHMARKS.md).
///
/// With first-order stages ([`AdaptiveRkc::with_order`], `adaptive-rkc1`)
/// the stages are damped Chebyshev (damping 0.05, `β1(s) ≈ 1.93 s²`, about
/// 0.58× the stages for the same step), the error is measured against the
/// trapezoidal rule, `est = (y_n − y_{n+1}) + h/2 (F_n + F_{n+1})`, and the
/// controller's exponents are a first-order method's (`1/2` for `1/3`).
///
/// Contacts make the right-hand side non-smooth: two touching rods that
/// pass through parallel swap the end of closest approach, so the torque
/// jumps, and such pairs sit pinned at parallel while every evaluation
/// sees the full torque of one side. The error estimate, which compares
/// with the trapezoidal rule, sees that as an error of order `h` at those
/// cells; the root mean square over the colony keeps the step set by the
/// colony, the largest (`ErrorNorm::Max`) by its worst pinned pair.
#[derive(Debug, Clone)]
pub struct AdaptiveRkc {
    /// Largest local error per step, in `d`.
    pub tolerance: f64,
    /// Next step to try.
    pub dt: f64,
    /// Smallest step before failing.
    pub dt_min: f64,
    /// Largest move of a rod's outline per step ([`outline_move`]), in `d`
    /// (the guard's limit).
    pub max_move: f64,
    /// How the spectral radius is bounded.
    pub estimate: SpectralEstimate,
    /// How the cells' errors are reduced to one.
    pub norm: ErrorNorm,
    /// First- or second-order stages.
    pub order: RkcOrder,
    /// The spectral radius the stage count uses (safety factor included).
    pub rho: f64,
    /// Stages of the last accepted step.
    pub last_stages: usize,
    /// The last accepted step's error, relative to the tolerance.
    pub last_error: f64,
    /// The cell (packed index) with the largest error in the last trial step.
    pub last_error_cell: usize,
    stages: RkcStages,
    power: PowerIteration,
    /// Accepted steps since `rho` was estimated (`None`: never).
    rho_age: Option<u32>,
    previous: Option<(f64, f64)>,
    /// What set `dt`, the next trial's size.
    dt_limit: StepLimit,
    est: Vec<(DVec2, f64)>,
    /// Each cell's error of the last trial step, in `d`.
    cell_error: Vec<f64>,
}

/// Accepted steps between spectral-radius estimates (the RKC code's 25).
const RHO_REFRESH: u32 = 25;
/// Safety factor on the power-iteration estimate (the RKC code's 1.2).
const RHO_SAFETY: f64 = 1.2;
/// A rejected trial's error (relative to the tolerance) above which
/// [`AdaptiveRkc`] estimates the spectral radius again before the retry:
/// too few stages let a stiff mode grow by orders of magnitude, while the
/// step control's overshoot lands just above 1. In the default droplet to
/// 13,000 cells, 1,406 of 2,148 rejections were by at most 2×, and each
/// estimate after one cost about ten evaluations, 4.5 % of the run's
/// (BENCHMARKS.md, session 38).
const SUSPECT_ERROR: f64 = 2.0;
/// The largest move of the next step, as a fraction of the guard's limit,
/// that [`AdaptiveRkc`] sizes it for (moves taken as proportional to the
/// step).
const MOVE_SAFETY: f64 = 0.8;

impl AdaptiveRkc {
    /// The method with `tolerance` (d per step), first step `dt`, smallest
    /// step `dt_min` and largest move per step `max_move`.
    pub fn new(tolerance: f64, dt: f64, dt_min: f64, max_move: f64) -> Self {
        Self {
            tolerance,
            dt,
            dt_min,
            max_move,
            estimate: SpectralEstimate::default(),
            norm: ErrorNorm::default(),
            order: RkcOrder::default(),
            rho: 0.0,
            last_stages: 0,
            last_error: 0.0,
            last_error_cell: 0,
            stages: RkcStages::default(),
            power: PowerIteration::default(),
            rho_age: None,
            previous: None,
            dt_limit: StepLimit::Method,
            est: Vec::new(),
            cell_error: Vec::new(),
        }
    }

    /// The same with the spectral radius bounded by `estimate`.
    pub fn with_estimate(mut self, estimate: SpectralEstimate) -> Self {
        self.estimate = estimate;
        self
    }

    /// The same with the cells' errors reduced by `norm`.
    pub fn with_norm(mut self, norm: ErrorNorm) -> Self {
        self.norm = norm;
        self
    }

    /// The same with stages of `order`.
    pub fn with_order(mut self, order: RkcOrder) -> Self {
        self.order = order;
        self
    }

    fn update_rho(
        &mut self,
        state: &CellState,
        dynamics: &mut Dynamics<'_>,
    ) -> Result<(), StepError> {
        let bound = dynamics.stiffness_bound(state)?;
        self.rho = match self.estimate {
            SpectralEstimate::Gershgorin => bound,
            SpectralEstimate::PowerIteration => {
                // From a cold start the iteration needs ~20–50 iterations; warm, a few.
                let sigma = self
                    .power
                    .estimate(state, &self.stages.f0, dynamics, 50, 0.01)?;
                (RHO_SAFETY * sigma).min(bound)
            }
        };
        self.rho_age = Some(0);
        Ok(())
    }
}

impl Stepper for AdaptiveRkc {
    fn name(&self) -> &'static str {
        match self.order {
            RkcOrder::First => "adaptive-rkc1",
            RkcOrder::Second => "adaptive-rkc",
        }
    }

    fn kind(&self) -> MethodKind {
        MethodKind::Adaptive
    }

    fn lands_on_events(&self) -> bool {
        true
    }

    fn renumber(&mut self, new_of_old: &[u32]) {
        self.power.renumber(new_of_old);
    }

    fn step(
        &mut self,
        state: &mut CellState,
        dynamics: &mut Dynamics<'_>,
        max_dt: f64,
    ) -> Result<StepReport, StepError> {
        let friction = dynamics.physics.friction;
        self.stages
            .start(state, dynamics.forces, friction, dynamics.pool);
        let stale = match self.estimate {
            SpectralEstimate::Gershgorin => true,
            SpectralEstimate::PowerIteration => self.rho_age.is_none_or(|a| a >= RHO_REFRESH),
        };
        if stale {
            self.update_rho(state, dynamics)?;
        }
        let mut rejected = 0;
        let mut fresh_after_rejection = false;
        loop {
            let h = self.dt.min(max_dt);
            if h < self.dt_min {
                return Err(StepError::new(format!(
                    "the adaptive step fell below dt_min = {} (tolerance {} d per step, {rejected} rejections in this step)",
                    self.dt_min, self.tolerance
                )));
            }
            let s = Rkc::stages_for_order(h, self.rho, self.order);
            let trial = self
                .stages
                .advance_with(state, dynamics, h, s, self.order, true)
                .and_then(|(max_move, written)| {
                    dynamics.forces_at_written(state, written)?;
                    Ok(max_move)
                });
            let Ok(max_move) = trial else {
                // A stage left the finite range: far too large a step.
                rejected += 1;
                self.stages.restore(state, dynamics.pool);
                self.dt = h * 0.1;
                self.dt_limit = StepLimit::Method;
                continue;
            };
            // SSV98: est = 0.8 (y_n − y_{n+1}) + 0.4 h (F_n + F_{n+1}), at rod points.
            let (y0, f0) = (&self.stages.y0, &self.stages.f0);
            // The result's slopes F_{n+1} from its forces, on the way.
            let forces = dynamics.last_forces();
            let first = self.order == RkcOrder::First;
            // First order: against the trapezoidal rule, (y_n − y_{n+1}) + h/2 (F_n + F_{n+1}).
            let (ca, cb) = if first { (1.0, 0.5) } else { (0.8, 0.4) };
            // Each cell's error in ranges on the pool, then the reduction in
            // cell order (the same bits for any number of threads).
            let n = state.len();
            self.est.resize(n, (DVec2::ZERO, 0.0));
            self.cell_error.resize(n, 0.0);
            let items = self
                .est
                .chunks_mut(PASS_CHUNK)
                .zip(self.cell_error.chunks_mut(PASS_CHUNK))
                .enumerate();
            let state_now = &*state;
            map_items(
                crate::mechanics::pool_for(dynamics.pool, n),
                items,
                |(c, (est, cell_error))| {
                    let (lo, m) = (c * PASS_CHUNK, est.len());
                    let hi = lo + m;
                    // Every slice cut to the range: no bounds checks.
                    let cell_error = &mut cell_error[..m];
                    let (f0, force, torque) =
                        (&f0[lo..hi], &forces.force[lo..hi], &forces.torque[lo..hi]);
                    let (pos, theta, len) = (
                        &state_now.pos[lo..hi],
                        &state_now.theta[lo..hi],
                        &state_now.len[lo..hi],
                    );
                    let (y0_pos, y0_theta, y0_len) =
                        (&y0.pos[lo..hi], &y0.theta[lo..hi], &y0.len[lo..hi]);
                    for k in 0..m {
                        let (v0, w0) = f0[k];
                        let (v1, w1) = motion(force[k], torque[k], len[k], friction);
                        let er = ca * (y0_pos[k] - pos[k]) + cb * h * (v0 + v1);
                        let et = ca * (y0_theta[k] - theta[k]) + cb * h * (w0 + w1);
                        est[k] = (er, et);
                        cell_error[k] = er.length() + 0.5 * et.abs() * y0_len[k];
                    }
                },
            );
            let mut error: f64 = 0.0;
            let mut sum_sq = 0.0;
            for (i, &e) in self.cell_error.iter().enumerate() {
                sum_sq += e * e;
                if e > error {
                    error = e;
                    self.last_error_cell = i;
                }
            }
            match self.norm {
                ErrorNorm::Rms => error = (sum_sq / state.len().max(1) as f64).sqrt(),
                ErrorNorm::Max => {}
                ErrorNorm::PopulationRms => error = population_rms(&self.cell_error, &state.pop),
            }
            let err = error / self.tolerance;
            let finite = err.is_finite() && max_move.is_finite();
            if finite && err <= 1.0 && max_move <= self.max_move {
                let mut factor = 10.0;
                if err > 0.0 {
                    factor = match (self.previous, first) {
                        (Some((h_old, err_old)), false) if err_old > 0.0 => {
                            0.8 * h * err_old.cbrt() / (h_old * err.powf(2.0 / 3.0))
                        }
                        (Some((h_old, err_old)), true) if err_old > 0.0 => {
                            0.8 * h * err_old.sqrt() / (h_old * err)
                        }
                        (_, false) => 0.8 / err.cbrt(),
                        (_, true) => 0.8 / err.sqrt(),
                    }
                    .min(10.0);
                }
                let factor = factor.max(0.1);
                let limit = StepLimit::of_step(h, self.dt, self.dt_limit);
                // A step shortened to land on a frame or a division does not
                // shrink the next one.
                if h == self.dt || factor < 1.0 {
                    self.dt = (h * factor).max(self.dt_min);
                    self.dt_limit = StepLimit::Method;
                }
                // Moves grow with the step: the next one is sized to stay
                // below the guard's limit rather than tried and rejected.
                if max_move > 0.0 {
                    let guarded = (h * MOVE_SAFETY * self.max_move / max_move).max(self.dt_min);
                    if guarded < self.dt {
                        self.dt = guarded;
                        self.dt_limit = StepLimit::Guard;
                    }
                }
                self.previous = Some((h, err));
                self.last_stages = s;
                self.last_error = err;
                self.rho_age = self.rho_age.map(|a| a + 1);
                return Ok(StepReport {
                    dt: h,
                    evaluations: dynamics.evaluations,
                    rejected,
                    max_move,
                    forces_at_end: true,
                    // The evaluation at the result checked every value
                    // (a non-finite one rejected the trial).
                    checked_finite: true,
                    limit,
                });
            }
            rejected += 1;
            self.stages.restore(state, dynamics.pool);
            self.dt = if !finite {
                h * 0.1
            } else if err > 1.0 {
                h * (0.8 / if first { err.sqrt() } else { err.cbrt() }).max(0.1)
            } else {
                h * 0.5
            };
            self.dt_limit = StepLimit::Method;
            if max_move > self.max_move && finite {
                let guarded = h * (0.5 * self.max_move / max_move).max(0.1);
                if guarded < self.dt || err <= 1.0 {
                    self.dt = self.dt.min(guarded);
                    self.dt_limit = StepLimit::Guard;
                }
            }
            // The spectral radius may have been too low: estimate it again,
            // once per step (the RKC code's `newspc`), from the rejected
            // step's error, which an unstable mode dominates; but not after
            // the step control's overshoot (`SUSPECT_ERROR`).
            if !fresh_after_rejection
                && self.estimate == SpectralEstimate::PowerIteration
                && finite
                && err > SUSPECT_ERROR
                && self.est.len() == state.len()
            {
                fresh_after_rejection = true;
                self.power.seed(self.est.iter().copied());
                self.update_rho(state, dynamics)?;
            }
        }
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

    /// Every norm is found by its name, and the names are distinct.
    #[test]
    fn every_error_norm_is_found_by_its_name() {
        for norm in ErrorNorm::ALL {
            assert_eq!(ErrorNorm::from_name(norm.name()), Some(norm));
        }
        assert_eq!(ErrorNorm::NAMES, ErrorNorm::ALL.map(ErrorNorm::name));
        assert_eq!(ErrorNorm::ALL[0], ErrorNorm::default());
        assert_eq!(ErrorNorm::from_name("l2"), None);
    }

    /// The largest population's root mean square, over the populations
    /// that have cells; a small population's errors are not diluted by a
    /// large one's.
    #[test]
    fn the_population_norm_is_the_largest_populations_root_mean_square() {
        // Population 0: errors 3 and 4 (rms 3.536); population 2: one
        // error of 1; population 1 has no cells.
        let rms = super::population_rms(&[3.0, 1.0, 4.0], &[0, 2, 0]);
        assert!((rms - (12.5f64).sqrt()).abs() < 1e-15, "{rms}");
        // A few large errors among many small ones: the colony's mean
        // hides them, their own population's does not.
        let mut errors = vec![1e-4; 1000];
        let mut pop = vec![0u16; 1000];
        errors.extend([1e-2; 25]);
        pop.extend([1u16; 25]);
        let colony = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
        assert!(colony < 2e-3, "{colony}");
        assert_eq!(super::population_rms(&errors, &pop), 1e-2);
        assert_eq!(super::population_rms(&[], &[]), 0.0);
    }

    /// A step's move is its outline's: a turn moves a rod by the turn times
    /// its axis half-length `(l − d)/2`, so a disk (`l = d`) that spins does
    /// not move, and a centre's move counts in full.
    #[test]
    fn a_step_moves_a_rod_as_far_as_its_outline_moves() {
        let (width, friction, dt) = (1.0, 1.0, 0.01);
        let one = |len: f64, force: DVec2, torque: f64| {
            let (mut pos, mut theta, mut len) = (vec![DVec2::ZERO], vec![0.0], vec![len]);
            let moved = euler_cells(
                &mut pos,
                &mut theta,
                &mut len,
                &[0.0],
                &[force],
                &[torque],
                dt,
                friction,
                width,
            );
            (moved, theta[0], pos[0])
        };
        // A spinning disk: it turns, but its outline stays where it was.
        let (moved, turned, _) = one(1.0, DVec2::ZERO, 0.5);
        assert!(turned > 0.0);
        assert_eq!(moved, 0.0);
        // A rod of l = 5 turning by dθ moves its axis ends by 2 dθ, not 2.5 dθ.
        let (moved, turned, _) = one(5.0, DVec2::ZERO, 3.0);
        assert!((moved - 2.0 * turned).abs() < 1e-15, "{moved} {turned}");
        // A push moves the whole outline by the centre's move.
        let (moved, _, at) = one(3.0, DVec2::new(0.3, 0.4), 0.0);
        assert!((moved - at.length()).abs() < 1e-15 && moved > 0.0);
        assert_eq!(outline_move(0.25, -0.5, 3.0, 1.0), 0.75);
        assert_eq!(outline_move(0.25, 0.5, 0.8, 1.0), 0.25);
    }

    /// The per-cell passes compiled for each vector width the machine has
    /// give the same bits as with two lanes: Euler's update and its largest
    /// move, and an RKC stage's combination.
    #[test]
    fn the_cell_passes_give_the_same_bits_at_every_vector_width() {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(5);
        // Not a multiple of any lane count or block.
        let n = 2 * 256 + 37;
        let mut cells = |scale: f64| {
            let mut s = CellState::default();
            for _ in 0..n {
                let p = DVec2::new(rng.random_range(-9.0..9.0), rng.random_range(-9.0..9.0));
                s.push(
                    Entity::PLACEHOLDER,
                    scale * p,
                    rng.random_range(-3.2..3.2),
                    rng.random_range(1.0..5.0),
                    rng.random_range(0.0..1e-2),
                    0,
                );
            }
            s
        };
        let (y0, one, two) = (cells(1.0), cells(1.01), cells(0.99));
        let mut forces = ContactForces::default();
        forces.force = (0..n)
            .map(|_| DVec2::new(rng.random_range(-50.0..50.0), rng.random_range(-50.0..50.0)))
            .collect();
        forces.torque = (0..n).map(|_| rng.random_range(-30.0..30.0)).collect();
        let f0: Vec<(DVec2, f64)> = (0..n)
            .map(|_| {
                (
                    DVec2::new(rng.random_range(-1.0..1.0), 0.5),
                    rng.random_range(-1.0..1.0),
                )
            })
            .collect();
        let stage = Stage {
            c0: 0.1,
            mu: 1.3,
            nu: -0.4,
            mu_t: 0.7,
            gamma_t: -0.2,
            h: 0.03,
            friction: 1.0,
            first: false,
        };
        let run = |width: usize| {
            let mut euler = y0.clone();
            let moved = crate::contact_batch::on_width(width, || {
                let (pos, theta, len, rate) = euler.chunks_mut(n).next().unwrap();
                euler_cells(
                    pos,
                    theta,
                    len,
                    rate,
                    &forces.force,
                    &forces.torque,
                    0.01,
                    1.0,
                    1.0,
                )
            });
            let mut next = two.clone();
            let (pos, theta, len, _) = next.chunks_mut(n).next().unwrap();
            crate::contact_batch::on_width(width, || {
                stage.apply_lanes((pos, theta, len), &y0, &one, &forces, &f0, 0)
            });
            let bits = |s: &CellState| -> Vec<u64> {
                (s.pos.iter().flat_map(|p| [p.x, p.y]))
                    .chain(s.theta.iter().copied())
                    .chain(s.len.iter().copied())
                    .map(f64::to_bits)
                    .collect()
            };
            (moved.to_bits(), bits(&euler), bits(&next))
        };
        let two_lanes = run(2);
        assert!(f64::from_bits(two_lanes.0) > 0.0);
        for width in [4, 8] {
            if width <= crate::contact_batch::vector_width() {
                assert!(run(width) == two_lanes, "{width} lanes differ from 2");
            }
        }
        // A first-order stage leaves out the Y0 and F0 terms, whose
        // coefficients are zero: the same bits as the whole combination.
        let combine = |stage: &Stage, width: usize| {
            let mut next = two.clone();
            let (pos, theta, len, _) = next.chunks_mut(n).next().unwrap();
            crate::contact_batch::on_width(width, || {
                stage.apply_lanes((pos, theta, len), &y0, &one, &forces, &f0, 0)
            });
            (next.pos, next.theta, next.len)
        };
        let whole = Stage {
            c0: 0.0,
            gamma_t: -0.0 * stage.mu_t,
            ..stage
        };
        let first = Stage {
            first: true,
            ..whole
        };
        for width in [2, 4, 8] {
            if width <= crate::contact_batch::vector_width() {
                let (a, b) = (combine(&whole, width), combine(&first, width));
                assert!(
                    a.0.iter()
                        .zip(&b.0)
                        .all(|(p, q)| p.x.to_bits() == q.x.to_bits()
                            && p.y.to_bits() == q.y.to_bits())
                );
                assert!(
                    a.1.iter()
                        .zip(&b.1)
                        .all(|(p, q)| p.to_bits() == q.to_bits())
                );
                assert!(
                    a.2.iter()
                        .zip(&b.2)
                        .all(|(p, q)| p.to_bits() == q.to_bits())
                );
                assert_ne!(a.1, two.theta, "the stage changed nothing");
            }
        }
        // The largest move is the largest of the cells' own, NaNs dropped.
        let values: Vec<f64> = (0..n).map(|i| ((i * 7919) % 1000) as f64).collect();
        assert_eq!(largest_of(n, |i| values[i]), 999.0);
        assert_eq!(largest_of(0, |_| 1.0), 0.0);
        assert_eq!(
            largest_of(9, |i| if i == 3 { f64::NAN } else { i as f64 }),
            8.0
        );
    }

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
    fn euler_reports_a_non_finite_result_so_the_engine_looks_for_it() {
        let physics = Physics::default();
        let law = ContactLaw::new(physics.width, physics.stiffness);
        let stepped = |bad: Option<(usize, f64)>| {
            let mut state = relax(&mut ForwardEuler { dt: 1.0 }, 1.0, 0.0);
            state.rate.fill(1e-3);
            if let Some((i, rate)) = bad {
                state.rate[i] = rate;
            }
            let mut grid = crate::neighbours::NeighbourGrid::default();
            grid.rebuild(&state, 1.0).unwrap();
            let mut forces = ContactForces::default();
            forces.compute(&grid, &law, None);
            let mut dynamics = Dynamics::new(&physics, &law, None, &forces);
            let r = ForwardEuler { dt: 0.005 }
                .step(&mut state, &mut dynamics, f64::INFINITY)
                .unwrap();
            (r, state)
        };
        let (fine, state) = stepped(None);
        assert!(fine.checked_finite && fine.max_move > 0.0 && fine.max_move < 0.1);
        assert!((0..state.len()).all(|i| state.is_finite_at(i)));
        for rate in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let (r, state) = stepped(Some((7, rate)));
            assert!(
                !r.checked_finite && r.max_move == f64::INFINITY,
                "{rate}: {r:?}"
            );
            assert!(!state.is_finite_at(7) && (0..7).all(|i| state.is_finite_at(i)));
        }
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

    /// `relax` for an adaptive stepper: steps until `t_end`, landing on it.
    fn relax_adaptive(stepper: &mut dyn Stepper, t_end: f64) -> (CellState, StepTotals) {
        relax_capped(stepper, t_end, f64::INFINITY)
    }

    /// [`relax_adaptive`] with every step's `max_dt` at most `cap`, as if
    /// events came every `cap`.
    fn relax_capped(stepper: &mut dyn Stepper, t_end: f64, cap: f64) -> (CellState, StepTotals) {
        let physics = Physics::default();
        let law = ContactLaw::new(physics.width, physics.stiffness);
        let mut state = relax(&mut ForwardEuler { dt: 1.0 }, 1.0, 0.0);
        let mut grid = crate::neighbours::NeighbourGrid::default();
        let mut forces = ContactForces::default();
        let mut totals = StepTotals::default();
        let mut t = 0.0;
        while t < t_end * (1.0 - 1e-12) {
            grid.rebuild(&state, 1.0).unwrap();
            forces.compute(&grid, &law, None);
            let mut dynamics = Dynamics::new(&physics, &law, None, &forces);
            let r = stepper
                .step(&mut state, &mut dynamics, (t_end - t).min(cap))
                .unwrap();
            // The engine skips its own search for non-finite values after
            // a step that says it checked them.
            if r.checked_finite {
                assert!((0..state.len()).all(|i| state.is_finite_at(i)));
            }
            t += r.dt;
            totals.steps += 1;
            totals.rejected += r.rejected as u64;
            totals.evaluations += r.evaluations as u64;
            totals.max_move = totals.max_move.max(r.max_move);
            totals.limits.count(r.limit);
        }
        assert!((t - t_end).abs() < 1e-12, "landed at {t}, not {t_end}");
        (state, totals)
    }

    /// The spectral estimates (the Gershgorin bound and the power
    /// iteration) and an adaptive-rkc1 step, whose error is reduced over
    /// the cells, give the same bits on one thread and on two, in a colony
    /// of several passes' ranges.
    #[test]
    fn the_spectral_estimates_and_an_adaptive_step_have_the_same_bits_on_any_number_of_threads() {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(17);
        let mut state = CellState::default();
        let n = 2 * PASS_CHUNK + 611;
        for _ in 0..n {
            let p = DVec2::new(rng.random_range(0.0..95.0), rng.random_range(0.0..95.0));
            state.push(
                Entity::PLACEHOLDER,
                p,
                rng.random_range(-3.2..3.2),
                rng.random_range(1.0..4.0),
                1e-3,
                0,
            );
        }
        let physics = Physics::default();
        let law = ContactLaw::new(physics.width, physics.stiffness);
        let team = Team::new(2);
        let run = |pool: Option<&Team>| {
            let mut grid = crate::neighbours::NeighbourGrid::default();
            grid.rebuild(&state, 1.0).unwrap();
            let mut forces = ContactForces::default();
            forces.compute(&grid, &law, pool);
            let mut dynamics = Dynamics::new(&physics, &law, pool, &forces);
            let bound = dynamics.stiffness_bound(&state).unwrap();
            let mut f0 = Vec::new();
            slopes(&state, &forces, physics.friction, &mut f0);
            let mut power = PowerIteration::default();
            let sigma = power
                .estimate(&state, &f0, &mut dynamics, 50, 0.01)
                .unwrap();
            let mut stepper = AdaptiveRkc::new(1e-2, 0.05, 1e-9, 0.1).with_order(RkcOrder::First);
            let mut next = state.clone();
            let report = stepper.step(&mut next, &mut dynamics, 1.0).unwrap();
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            let xy: Vec<f64> = next.pos.iter().flat_map(|p| [p.x, p.y]).collect();
            (
                (bound.to_bits(), sigma.to_bits(), power.last_iterations),
                (report.dt.to_bits(), report.rejected, report.evaluations),
                (stepper.last_error.to_bits(), stepper.last_error_cell),
                (bits(&xy), bits(&next.theta)),
            )
        };
        let serial = run(None);
        assert!(
            serial.0.2 >= 3,
            "the iteration stopped after {} passes",
            serial.0.2
        );
        let (bound, sigma) = (f64::from_bits(serial.0.0), f64::from_bits(serial.0.1));
        assert!(
            bound > 0.0 && sigma > 0.0 && serial.1.2 > 1,
            "{bound} {sigma}"
        );
        assert_eq!(serial, run(Some(&team)));
    }

    /// Adaptive-rkc1 steps whose passes write the rods of the states they
    /// compute into the neighbour list (`RodWriter`) give the bits of steps
    /// whose evaluations read every state back, and they do write them:
    /// over a few steps of a colony of several passes' chunks, some with
    /// cells listed again.
    #[test]
    fn rods_written_by_the_stages_give_the_steps_of_rods_read_back() {
        // Rods of length 2 in rows, pressed a little together end to end
        // and side by side, slightly turned: steps of several stages in
        // which few cells move far.
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(23);
        let mut start = CellState::default();
        let (columns, rows) = (40, 2 * PASS_CHUNK / 40 + 9);
        for k in 0..columns * rows {
            let (c, r) = ((k % columns) as f64, (k / columns) as f64);
            start.push(
                Entity::from_raw_u32(k as u32 + 1).unwrap(),
                DVec2::new(1.96 * c + 0.5 * (r % 2.0), 0.97 * r),
                rng.random_range(-0.03..0.03),
                2.0,
                1e-3,
                0,
            );
        }
        let physics = Physics::default();
        let law = ContactLaw::new(physics.width, physics.stiffness);
        let team = Team::new(2);
        let run = |refuse: bool| {
            let mut list = NeighbourList::default();
            list.refuse_writers = refuse;
            let mut state = start.clone();
            let mut forces = ContactForces::default();
            let mut stepper = AdaptiveRkc::new(1e-2, 0.05, 1e-9, 0.1).with_order(RkcOrder::First);
            let mut stages = Vec::new();
            for _ in 0..10 {
                list.forces(&state, &law, Some(&team), &mut forces).unwrap();
                let mut dynamics =
                    Dynamics::new(&physics, &law, Some(&team), &forces).with_list(&mut list);
                let report = stepper.step(&mut state, &mut dynamics, 1.0).unwrap();
                stages.push((report.dt.to_bits(), report.evaluations, report.rejected));
            }
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            let xy: Vec<f64> = state.pos.iter().flat_map(|p| [p.x, p.y]).collect();
            let result = (stages, bits(&xy), bits(&state.theta), bits(&state.len));
            (result, list.written, list.relisted)
        };
        let (read_back, written_then, _) = run(true);
        let (written, written_now, relisted) = run(false);
        assert_eq!(written_then, 0);
        let evaluations: u32 = written.0.iter().map(|s| s.1).sum();
        assert!(
            written_now > 20 && relisted > 0,
            "{written_now} of {evaluations} evaluations took written rods, {relisted} cells listed again"
        );
        assert_eq!(read_back, written);
    }

    #[derive(Default, Debug)]
    struct StepTotals {
        steps: u64,
        rejected: u64,
        evaluations: u64,
        max_move: f64,
        /// Steps by what set them (landed on `max_dt`, or sized by the guard).
        limits: crate::engine::StepCounts,
    }

    /// Each adaptive method says what set its steps: its error control
    /// when the guard is loose and no event is near, the guard when it is
    /// tight, and the events when they come more often than the error
    /// control would step. The fixed steps report the method.
    #[test]
    fn every_adaptive_method_says_what_set_its_steps() {
        type Make = fn(f64, f64) -> Box<dyn Stepper>;
        let makers: [(&str, Make); 4] = [
            ("adaptive-heun", |tol, guard| {
                Box::new(AdaptiveHeun::new(tol, 1e-4, 1e-12, guard))
            }),
            ("adaptive-rkc", |tol, guard| {
                Box::new(AdaptiveRkc::new(tol, 1e-4, 1e-12, guard))
            }),
            ("adaptive-rkc1", |tol, guard| {
                Box::new(AdaptiveRkc::new(tol, 1e-4, 1e-12, guard).with_order(RkcOrder::First))
            }),
            ("adaptive-backward-euler", |tol, guard| {
                Box::new(crate::implicit::BackwardEuler::new(
                    Some(tol),
                    1e-4,
                    1e-12,
                    guard,
                ))
            }),
        ];
        for (name, make) in makers {
            // The error control alone (a tolerance the first steps meet and
            // grow from; the guard far away): only the last step may be
            // shortened, to end at t_end.
            let (_, free) = relax_adaptive(&mut *make(1e-6, 10.0), 0.02);
            assert!(free.steps >= 5, "{name}: {free:?}");
            assert_eq!(free.limits.guard_limited, 0, "{name}: {free:?}");
            assert!(free.limits.landed <= 1, "{name}: {free:?}");
            // A tight guard and a loose tolerance: the guard sets the steps
            // (backward Euler's every other step: it does not size a step
            // to the guard ahead, so its error control grows the next one
            // past it, which is rejected and cut to the guard again).
            let (_, tight) = relax_adaptive(&mut *make(1.0, 1e-3), 0.5);
            let share = if name == "adaptive-backward-euler" {
                4
            } else {
                9
            };
            assert!(tight.max_move <= 1e-3, "{name}: {tight:?}");
            assert!(
                tight.limits.guard_limited * 10 >= tight.steps * share && tight.steps >= 20,
                "{name}: {tight:?}"
            );
            // Events every 1e-4 while the error control would take longer
            // steps: the steps land on them (a step that follows a
            // rejection may be shorter than the event).
            let (_, capped) = relax_capped(&mut *make(1e-3, 10.0), 0.02, 1e-4);
            assert!(capped.steps >= 200, "{name}: {capped:?}");
            assert!(
                capped.limits.landed * 10 >= capped.steps * 9,
                "{name}: {capped:?}"
            );
        }
        let (_, fixed) = relax_capped(&mut ForwardEuler { dt: 1e-3 }, 0.02, 1e-4);
        assert_eq!(
            fixed.limits,
            crate::engine::StepCounts::default(),
            "{fixed:?}"
        );
    }

    #[test]
    fn rkc_stability_interval_is_about_0_653_s_squared() {
        // β(2) = 2 − 4ε/3 + … for ε = 2/13 (53/27 exactly).
        assert!((rkc_stability_interval(2) - 53.0 / 27.0).abs() < 1e-12);
        for s in [5, 10, 28, 100] {
            let ratio = rkc_stability_interval(s) / (s * s) as f64;
            assert!((0.62..0.654).contains(&ratio), "s = {s}: β/s² = {ratio}");
        }
        // stages_for covers dt ρ with 10 % to spare, with no stage to spare
        // beyond that, at every size (the small ones fall short of 0.653 s²).
        for target in [1.0, 1.9, 2.2, 5.0, 5.3, 10.0, 100.0, 511.0, 5000.0] {
            let s = Rkc::stages_for(1.0, target / 1.1);
            assert!(
                rkc_stability_interval(s) >= target,
                "target {target}: s = {s}"
            );
            if s > 2 {
                assert!(
                    rkc_stability_interval(s - 1) < target,
                    "target {target}: s = {s}"
                );
            }
        }
    }

    #[test]
    fn rkc1_stability_interval_is_about_1_93_s_squared() {
        // s = 1 is forward Euler, damped: (1 + w0) / w0 with w0 = 1.05.
        assert!((rkc1_stability_interval(1) - 2.05 / 1.05).abs() < 1e-12);
        for s in [5, 10, 28, 100] {
            let ratio = rkc1_stability_interval(s) / (s * s) as f64;
            assert!((1.9..1.94).contains(&ratio), "s = {s}: β1/s² = {ratio}");
        }
        for target in [0.5, 1.0, 1.9, 2.2, 5.0, 7.7, 10.0, 100.0, 511.0, 5000.0] {
            let s = Rkc::stages_for_order(1.0, target / 1.1, RkcOrder::First);
            assert!(
                rkc1_stability_interval(s) >= target,
                "target {target}: s = {s}"
            );
            if s > 1 {
                assert!(
                    rkc1_stability_interval(s - 1) < target,
                    "target {target}: s = {s}"
                );
            }
            // About 0.58× the stages of second order, whose count is unchanged.
            let s2 = Rkc::stages_for_order(1.0, target / 1.1, RkcOrder::Second);
            assert_eq!(s2, Rkc::stages_for(1.0, target / 1.1));
            assert!(s <= s2, "target {target}: {s} > {s2}");
        }
    }

    /// Fixed-step first-order RKC with `stages` stages, or the fewest that
    /// are stable when `None`.
    struct Rkc1Fixed {
        dt: f64,
        stages: Option<usize>,
        inner: RkcStages,
    }

    impl Stepper for Rkc1Fixed {
        fn name(&self) -> &'static str {
            "rkc1-fixed"
        }

        fn step(
            &mut self,
            state: &mut CellState,
            dynamics: &mut Dynamics<'_>,
            _max_dt: f64,
        ) -> Result<StepReport, StepError> {
            let rho = dynamics.stiffness_bound(state)?;
            let s = self
                .stages
                .unwrap_or_else(|| Rkc::stages_for_order(self.dt, rho, RkcOrder::First));
            let friction = dynamics.physics.friction;
            self.inner
                .start(state, dynamics.forces, friction, dynamics.pool);
            let max_move =
                self.inner
                    .advance_order(state, dynamics, self.dt, s, RkcOrder::First)?;
            Ok(StepReport {
                dt: self.dt,
                evaluations: dynamics.evaluations,
                rejected: 0,
                max_move,
                forces_at_end: false,
                checked_finite: false,
                limit: StepLimit::Method,
            })
        }
    }

    #[test]
    fn first_order_rkc_is_first_order_and_stable_far_past_euler() {
        let t_end = 0.02;
        let reference = relax(&mut Heun::new(1e-5), 1e-5, t_end);
        let rkc1 = |dt: f64, stages: Option<usize>| {
            let mut m = Rkc1Fixed {
                dt,
                stages,
                inner: RkcStages::default(),
            };
            rms(&reference, &relax(&mut m, dt, t_end))
        };
        for stages in [Some(1), Some(4), Some(9)] {
            let e = [1e-3, 5e-4, 2.5e-4].map(|dt| rkc1(dt, stages));
            let euler = rms(
                &reference,
                &relax(&mut ForwardEuler { dt: 1e-3 }, 1e-3, t_end),
            );
            // The error constant is Euler's or smaller (1/2 − 1/6 for many stages).
            assert!(
                e[0] <= 1.01 * euler,
                "{stages:?}: {e:?} against Euler's {euler}"
            );
            for k in 0..2 {
                let r = e[k] / e[k + 1];
                assert!((1.6..2.4).contains(&r), "{stages:?}: ratio {r} ({e:?})");
            }
        }
        // Forward Euler blows up at 40× the step; first-order RKC, with the
        // stages its stability interval asks for, stays within its error.
        // Forward Euler is unstable at a step of 0.1 here (its error ends
        // at several d); first-order RKC, with the stages its stability
        // interval asks for, stays close to the converged solution.
        let (dt, t_end) = (0.1, 2.0);
        let fine = relax(&mut Heun::new(1e-4), 1e-4, t_end);
        let euler = rms(&fine, &relax(&mut ForwardEuler { dt }, dt, t_end));
        let mut m = Rkc1Fixed {
            dt,
            stages: None,
            inner: RkcStages::default(),
        };
        let e = rms(&fine, &relax(&mut m, dt, t_end));
        assert!(
            euler > 1.0,
            "Euler at {dt} should be unstable here: error {euler}"
        );
        assert!(e < 0.02, "first-order RKC at {dt}: error {e}");
    }

    /// Eigenvalues of the symmetric matrix `a` (Jacobi rotations).
    #[allow(clippy::needless_range_loop)]
    fn symmetric_eigenvalues(mut a: Vec<Vec<f64>>) -> Vec<f64> {
        let n = a.len();
        for _ in 0..100 {
            let off: f64 = (0..n)
                .flat_map(|i| (0..n).filter(move |&j| j != i).map(move |j| (i, j)))
                .map(|(i, j)| a[i][j] * a[i][j])
                .sum();
            if off < 1e-24 {
                break;
            }
            for p in 0..n {
                for q in p + 1..n {
                    if a[p][q].abs() < 1e-300 {
                        continue;
                    }
                    let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                    let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                    let t = if theta == 0.0 { 1.0 } else { t };
                    let (c, s) = (1.0 / (t * t + 1.0).sqrt(), t / (t * t + 1.0).sqrt());
                    for k in 0..n {
                        let (akp, akq) = (a[k][p], a[k][q]);
                        a[k][p] = c * akp - s * akq;
                        a[k][q] = s * akp + c * akq;
                    }
                    for k in 0..n {
                        let (apk, aqk) = (a[p][k], a[q][k]);
                        a[p][k] = c * apk - s * aqk;
                        a[q][k] = s * apk + c * aqk;
                    }
                }
            }
        }
        (0..n).map(|i| a[i][i]).collect()
    }

    #[test]
    #[allow(clippy::needless_range_loop)]
    fn power_iteration_finds_the_spectral_radius_below_the_gershgorin_bound() {
        // Four rods pressed together at generic angles (no pair parallel,
        // where the torque jumps): the spectral radius of the dense
        // finite-difference Jacobian, symmetrised in the mobility-weighted
        // norm, against the power iteration and the Gershgorin bound.
        let physics = Physics::default();
        let law = ContactLaw::new(physics.width, physics.stiffness);
        let mut state = CellState::default();
        for (x, y, theta, l) in [
            (0.0, 0.0, 0.1, 4.0),
            (0.3, 0.95, 0.5, 3.0),
            (-0.4, -0.93, -0.3, 5.0),
            (2.2, 0.2, 1.4, 2.0),
        ] {
            state.push(Entity::PLACEHOLDER, DVec2::new(x, y), theta, l, 0.0, 0);
        }
        let mut grid = crate::neighbours::NeighbourGrid::default();
        grid.rebuild(&state, 1.0).unwrap();
        let mut forces = ContactForces::default();
        forces.compute(&grid, &law, None);
        assert!(forces.max_overlap > 0.02, "the rods barely touch");
        let mut dynamics = Dynamics::new(&physics, &law, None, &forces);
        let mut f0 = Vec::new();
        slopes(&state, &forces, physics.friction, &mut f0);
        let n = state.len();
        // Dense Jacobian, variables (x, y, θ) per rod, scaled by √weight.
        let w: Vec<f64> = (0..n)
            .flat_map(|i| {
                let l = state.len[i];
                [l, l, l * l * l / 12.0]
            })
            .collect();
        let flat = |f: &[(DVec2, f64)]| -> Vec<f64> {
            f.iter().flat_map(|&(v, o)| [v.x, v.y, o]).collect()
        };
        let eps = 1e-7;
        let base = flat(&f0);
        let mut jac = vec![vec![0.0; 3 * n]; 3 * n];
        for col in 0..3 * n {
            let mut probe = state.clone();
            let (i, k) = (col / 3, col % 3);
            match k {
                0 => probe.pos[i].x += eps,
                1 => probe.pos[i].y += eps,
                _ => probe.theta[i] += eps,
            }
            let mut f = Vec::new();
            slopes(
                &probe,
                dynamics.forces_at(&probe).unwrap(),
                physics.friction,
                &mut f,
            );
            for (row, v) in flat(&f).iter().enumerate() {
                jac[row][col] = (v - base[row]) / eps;
            }
        }
        let sym: Vec<Vec<f64>> = (0..3 * n)
            .map(|r| {
                (0..3 * n)
                    .map(|c| {
                        let a = jac[r][c] * (w[r] / w[c]).sqrt();
                        let b = jac[c][r] * (w[c] / w[r]).sqrt();
                        0.5 * (a + b)
                    })
                    .collect()
            })
            .collect();
        let rho = symmetric_eigenvalues(sym)
            .iter()
            .fold(0.0f64, |m, e| m.max(e.abs()));
        let bound = dynamics.stiffness_bound(&state).unwrap();
        let mut power = PowerIteration::default();
        let sigma = power
            .estimate(&state, &f0, &mut dynamics, 500, 1e-8)
            .unwrap();
        assert!(rho > 10.0 && rho < bound, "ρ = {rho}, bound {bound}");
        assert!(
            (sigma - rho).abs() < 1e-3 * rho,
            "power {sigma} vs dense {rho}"
        );
        // Warm-started, it converges again in a few iterations.
        let again = power
            .estimate(&state, &f0, &mut dynamics, 50, 1e-3)
            .unwrap();
        assert!((again - rho).abs() < 1e-2 * rho, "{again} vs {rho}");
        assert!(
            power.last_iterations <= 5,
            "{} iterations",
            power.last_iterations
        );
    }

    #[test]
    fn adaptive_rkc_meets_the_two_rod_separation_law_at_its_defaults() {
        // The law of mechanics.rs's every_stepper_at_its_defaults_meets_the_exact_two_rod_law:
        // h(t) = (h0^-1/2 + F0 √d t / (ζ l))^-2, here with both spectral-radius
        // estimates. The tolerance is absolute, in d per step: at the default
        // (1e-5) the law is met to 5 % relative; at the colonies' fast
        // setting (1e-2) the overlap is right to within about the tolerance
        // (7e-3 d), but once it has relaxed to a few 1e-4 d that is a large
        // relative error (×7 at t = 2).
        let default_tolerance =
            match crate::scenario::StepperSpec::from_name("adaptive-rkc", 0.005, None) {
                Some(crate::scenario::StepperSpec::AdaptiveRkc { tolerance, .. }) => tolerance,
                other => panic!("{other:?}"),
            };
        assert_eq!(default_tolerance, 1e-5);
        for (tol, relative) in [(default_tolerance, 0.05), (1e-2, f64::INFINITY)] {
            for estimate in [
                SpectralEstimate::PowerIteration,
                SpectralEstimate::Gershgorin,
            ] {
                let mut stepper = AdaptiveRkc::new(tol, 0.005, 1e-9, 0.1).with_estimate(estimate);
                let r = crate::mechanics::two_rods::relax(
                    &format!("tolerance {tol}, {estimate:?}"),
                    &mut stepper,
                    2.0,
                    |s, bound, k| {
                        if k == 1 {
                            // Exactly parallel rods: the torque jumps at any tilt,
                            // so a finite difference sees a huge slope; the
                            // estimate is capped by the Gershgorin bound.
                            assert!(s.rho <= bound, "ρ {} above the bound {bound}", s.rho);
                        }
                    },
                );
                assert!((r.t - 2.0).abs() < 1e-12, "{estimate:?}: ended at {}", r.t);
                assert!(
                    r.h_end < 0.5 * crate::mechanics::two_rods::H0,
                    "rods barely separated: h = {}",
                    r.h_end
                );
                assert!(
                    r.worst_absolute < 10.0 * tol && r.worst_relative < relative,
                    "tolerance {tol}, {estimate:?}: error {} d, relative {} in {} steps",
                    r.worst_absolute,
                    r.worst_relative,
                    r.steps
                );
            }
        }
    }

    #[test]
    fn adaptive_rkc_converges_as_the_tolerance_shrinks() {
        let t_end = 0.02;
        let reference = relax(&mut Heun::new(1e-5), 1e-5, t_end);
        let moved = rms(&reference, &relax(&mut ForwardEuler { dt: 1.0 }, 1.0, 0.0));
        assert!(moved > 1e-2, "the cluster barely moved: {moved}");
        // Errors fall with the tolerance, by about tol^(2/3) per decade for
        // a second-order method with a per-step tolerance (×4.6) and
        // tol^(1/2) for first order (×3.2), and the cost rises.
        for (order, name, last) in [
            (RkcOrder::Second, "adaptive-rkc", 1e-4),
            (RkcOrder::First, "adaptive-rkc1", 1e-3),
        ] {
            let mut errors = Vec::new();
            let mut costs = Vec::new();
            for tol in [1e-4, 1e-5, 1e-6, 1e-7] {
                let mut stepper = AdaptiveRkc::new(tol, 1e-4, 1e-12, 0.1).with_order(order);
                assert_eq!(stepper.name(), name);
                let (state, totals) = relax_adaptive(&mut stepper, t_end);
                errors.push(rms(&reference, &state));
                costs.push(totals.evaluations);
            }
            for k in 0..3 {
                let ratio = errors[k] / errors[k + 1];
                assert!(ratio > 2.0, "{name}, tolerance step {k}: errors {errors:?}");
                assert!(costs[k] < costs[k + 1], "{name}: costs {costs:?}");
            }
            assert!(
                errors[0] < 0.1 * moved,
                "{name}: errors {errors:?} against a move of {moved}"
            );
            assert!(errors[3] < last * moved, "{name}: errors {errors:?}");
        }
    }

    #[test]
    fn adaptive_rkc_rejects_a_step_that_would_break_the_guard_and_goes_on() {
        // First step 1.0 from a compressed stack: the trial moves rods far
        // more than the guard's 1e-3 d, so it is rejected and retried
        // smaller; every accepted step stays within the guard.
        let mut stepper = AdaptiveRkc::new(1.0, 1.0, 1e-12, 1e-3);
        let (_, totals) = relax_adaptive(&mut stepper, 0.05);
        assert!(totals.rejected >= 1, "{totals:?}");
        assert!(totals.max_move <= 1e-3, "{totals:?}");
        // The maximum norm is the stricter.
        let mut rms_stepper = AdaptiveRkc::new(1e-5, 1e-4, 1e-12, 0.1);
        let mut max_stepper = AdaptiveRkc::new(1e-5, 1e-4, 1e-12, 0.1).with_norm(ErrorNorm::Max);
        let (_, by_rms) = relax_adaptive(&mut rms_stepper, 0.02);
        let (_, by_max) = relax_adaptive(&mut max_stepper, 0.02);
        assert!(by_max.steps > by_rms.steps, "{by_max:?} {by_rms:?}");
    }

    #[test]
    fn adaptive_rkc_sizes_its_steps_to_the_guard_instead_of_trying_and_rejecting() {
        // A loose tolerance and a tight guard: the guard sets the steps.
        let mut stepper = AdaptiveRkc::new(1.0, 1e-3, 1e-12, 1e-3);
        let (_, totals) = relax_adaptive(&mut stepper, 2.0);
        // 799 steps, 1 rejected, 2,497 evaluations; sized by the error
        // alone, every one of 1,261 steps was first tried too long and
        // rejected (19,893 evaluations).
        assert!(totals.steps > 200, "{totals:?}");
        assert!(totals.rejected <= 2, "{totals:?}");
        assert!(totals.max_move <= 1e-3, "{totals:?}");
    }

    /// After a rejected trial, adaptive-rkc1 estimates the spectral radius
    /// again only when the error exceeded the tolerance by more than
    /// `SUSPECT_ERROR` (as too few stages would make it), not after an
    /// overshoot of the step control.
    #[test]
    fn the_spectral_radius_is_estimated_again_only_after_a_suspect_rejection() {
        let physics = Physics::default();
        let law = ContactLaw::new(physics.width, physics.stiffness);
        let one_step = |stepper: &mut AdaptiveRkc, state: &mut CellState| {
            let mut grid = crate::neighbours::NeighbourGrid::default();
            grid.rebuild(state, 1.0).unwrap();
            let mut forces = ContactForces::default();
            forces.compute(&grid, &law, None);
            let mut dynamics = Dynamics::new(&physics, &law, None, &forces);
            stepper.step(state, &mut dynamics, f64::INFINITY).unwrap()
        };
        let mut state = relax(&mut ForwardEuler { dt: 1.0 }, 1.0, 0.0);
        let tolerance = 1e-6;
        let mut stepper =
            AdaptiveRkc::new(tolerance, 1e-4, 1e-12, 10.0).with_order(RkcOrder::First);
        for _ in 0..5 {
            one_step(&mut stepper, &mut state);
        }
        let age = stepper.rho_age.expect("estimated");
        assert!((1..RHO_REFRESH - 1).contains(&age), "age {age}");
        // The error of a trial of `h` relative to the tolerance: the same
        // trial, accepted under a tolerance 10⁶ times looser.
        let error_of = |h: f64| {
            let (mut loose, mut at) = (stepper.clone(), state.clone());
            (loose.tolerance, loose.dt) = (tolerance * 1e6, h);
            let report = one_step(&mut loose, &mut at);
            assert_eq!((report.rejected, report.dt), (0, h));
            loose.last_error * 1e6
        };
        let steps: Vec<(f64, f64)> = (0..60)
            .map(|k| stepper.dt * 1.15f64.powi(k))
            .map(|h| (h, error_of(h)))
            .collect();
        let find = |lo: f64, hi: f64| {
            let found = steps.iter().find(|&&(_, e)| e > lo && e < hi);
            found
                .unwrap_or_else(|| panic!("no trial with error in ({lo}, {hi}): {steps:?}"))
                .0
        };
        let trial = |h: f64| {
            let (mut tried, mut at) = (stepper.clone(), state.clone());
            tried.dt = h;
            let report = one_step(&mut tried, &mut at);
            assert!(report.rejected >= 1, "a trial of {h} was accepted");
            tried
        };
        // An overshoot: no new estimate, the same radius.
        let overshot = trial(find(1.1, 0.9 * SUSPECT_ERROR));
        assert_eq!(overshot.rho_age, Some(age + 1));
        assert_eq!(overshot.rho.to_bits(), stepper.rho.to_bits());
        // Far over: estimated again before the retry, which was accepted.
        let suspect = trial(find(3.0 * SUSPECT_ERROR, f64::INFINITY));
        assert_eq!(suspect.rho_age, Some(1));
    }

    #[test]
    fn adaptive_rkc_fails_only_below_dt_min() {
        let physics = Physics::default();
        let law = ContactLaw::new(physics.width, physics.stiffness);
        let mut state = relax(&mut ForwardEuler { dt: 1.0 }, 1.0, 0.0);
        let mut grid = crate::neighbours::NeighbourGrid::default();
        grid.rebuild(&state, 1.0).unwrap();
        let mut forces = ContactForces::default();
        forces.compute(&grid, &law, None);
        let start = state.clone();
        let mut dynamics = Dynamics::new(&physics, &law, None, &forces);
        // A tolerance no step can meet above dt_min.
        let mut stepper = AdaptiveRkc::new(1e-30, 1e-3, 1e-6, 0.1);
        let e = stepper.step(&mut state, &mut dynamics, 1.0).unwrap_err();
        assert!(e.message.contains("dt_min"), "{}", e.message);
        // The state is left as it was at the start of the step.
        assert_eq!(state.pos, start.pos);
        assert_eq!(state.theta, start.theta);
        assert_eq!(state.len, start.len);
    }
}
