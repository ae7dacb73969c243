//! Time stepping: the [`Stepper`] interface and forward Euler.
//!
//! The equations of motion (overdamped, no noise) for cell `i` are
//! `dr_i/dt = F_i / (ζ l_i)`, `dθ_i/dt = 12 τ_i / (ζ l_i³)` and
//! `dl_i/dt = g_i`. A stepper advances the packed [`CellState`] by one step;
//! it receives the contact forces at the start of the step and may evaluate
//! more through [`Dynamics::forces_at`] (multi-stage methods).

use crate::mechanics::{ContactForces, ContactLaw};
use crate::neighbours::{CellState, NeighbourGrid};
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
    grid: NeighbourGrid,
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
            grid: NeighbourGrid::default(),
            scratch: ContactForces::default(),
        }
    }

    /// Contact forces at an intermediate `state` (rebuilds a grid for it).
    pub fn forces_at(&mut self, state: &CellState) -> Result<&ContactForces, StepError> {
        self.grid
            .rebuild(state, self.physics.width)
            .map_err(|e| StepError::new(e.to_string()))?;
        self.scratch.compute(&self.grid, self.law, self.pool);
        self.evaluations += 1;
        Ok(&self.scratch)
    }

    /// Translational velocity `F / (ζ l)` of cell `i` under `forces`.
    #[inline]
    pub fn velocity(&self, state: &CellState, forces: &ContactForces, i: usize) -> DVec2 {
        forces.force[i] / (self.physics.friction * state.len[i])
    }

    /// Angular velocity `12 τ / (ζ l³)` of cell `i` under `forces`.
    #[inline]
    pub fn angular_velocity(&self, state: &CellState, forces: &ContactForces, i: usize) -> f64 {
        let l = state.len[i];
        12.0 * forces.torque[i] / (self.physics.friction * l * l * l)
    }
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
}

/// A time-stepping method. Implementations advance `state` in place.
pub trait Stepper: Send + Sync + 'static {
    /// Name as used in scenario files and on the command line.
    fn name(&self) -> &'static str;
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

/// Advance `state` by `dt` along the rates given by `forces` (one Euler update).
pub fn euler_update(
    state: &mut CellState,
    dynamics: &Dynamics<'_>,
    forces: &ContactForces,
    dt: f64,
) {
    for i in 0..state.len() {
        let v = dynamics.velocity(state, forces, i);
        let w = dynamics.angular_velocity(state, forces, i);
        state.pos[i] += dt * v;
        state.theta[i] += dt * w;
        state.len[i] += dt * state.rate[i];
    }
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
        euler_update(state, dynamics, forces, self.dt);
        Ok(StepReport {
            dt: self.dt,
            evaluations: dynamics.evaluations,
            rejected: 0,
        })
    }
}

/// The run's stepper, as a resource.
#[derive(Resource)]
pub struct ActiveStepper(pub Box<dyn Stepper>);
