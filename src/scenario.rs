//! Scenario files: the RON format, defaults, validation and the registry of
//! scenario plugins.
//!
//! A scenario file states only what differs from the paper's defaults:
//!
//! ```ron
//! (
//!     seed: 7,
//!     populations: [(name: "A", aspect_ratio: 2), (name: "B", aspect_ratio: 10)],
//!     stop: (cells: 25000),
//!     plugins: [droplet(counts: {"A": 25, "B": 25})],
//! )
//! ```
//!
//! Each entry of `plugins` is `name(settings…)`; the name picks a plugin from
//! the [`PluginRegistry`] and the parenthesised part is that plugin's
//! settings. Unknown fields are errors, and every error names the file, line
//! and column.

use crate::params::{Physics, PopulationInfo, Populations, RateRedraw};
use bevy_app::App;
use bevy_ecs::prelude::*;
use ron::value::RawValue;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One population of the scenario.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PopulationSpec {
    /// Name, used in column names: letters, digits and `_`.
    pub name: String,
    /// Aspect ratio `a = L/d` at division (≥ 1); the length of a passive rod.
    pub aspect_ratio: f64,
    /// Passive rods never grow or divide (tracers); default `false`.
    #[serde(default)]
    pub passive: bool,
    /// This population's growth protocol, overriding the scenario's `protocol`.
    #[serde(default)]
    pub protocol: Option<GrowthProtocol>,
}

/// How the mean elongation rates of the populations are set.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub enum GrowthProtocol {
    /// Equal division time `T`: `g_X = L_X / (2T)` (the paper's main protocol).
    #[default]
    EqualDivisionTime,
    /// Equal elongation rate `g` for every population; default `g = L_long / (2T)`
    /// with `L_long` the longest growing population's division length.
    EqualElongationRate {
        /// The common rate in `d` per time unit; `None` for the default.
        #[serde(default)]
        rate: Option<f64>,
    },
}

/// The time-stepping method.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum StepperSpec {
    /// Forward Euler with a fixed step `dt` (time units; the paper's 0.005).
    Euler {
        /// Step size.
        dt: f64,
    },
    /// Heun's method (explicit trapezoidal RK2) with a fixed step `dt`:
    /// two force evaluations per step, second-order accurate.
    Heun {
        /// Step size.
        dt: f64,
    },
    /// Second-order Runge–Kutta–Chebyshev, fixed step `dt`: stabilized
    /// explicit, with as many stages per step as the contacts' stiffness
    /// needs for stability (`s ≈ √(dt ρ / 0.65)`).
    Rkc {
        /// Step size.
        dt: f64,
    },
    /// Heun with an embedded Euler error estimate and step-size control:
    /// each step's local error (the largest difference between the Heun and
    /// Euler positions of any rod point, in `d`, per step) is kept below
    /// `tolerance`; a step above it, or one that breaks the guard's move
    /// limit, is rejected and retried smaller. Steps end exactly on output
    /// frames and just past the next division.
    AdaptiveHeun {
        /// Largest local error per step, in `d` (default 1e-6: on the exact
        /// two-rod law that is as accurate as Euler at dt = 1e-4).
        #[serde(default = "default_tolerance")]
        tolerance: f64,
        /// First step size (default 0.005).
        #[serde(default = "default_dt")]
        dt: f64,
        /// Smallest step before the run fails (default 1e-9).
        #[serde(default = "default_dt_min")]
        dt_min: f64,
    },
    /// Second-order RKC with the embedded error estimate and step-size
    /// control of Sommeijer, Shampine & Verwer (1998): each step's local
    /// error `0.8 (y_n − y_{n+1}) + 0.4 h (F_n + F_{n+1})`, measured at rod
    /// points in `d` (`|Δr| + |Δθ| l/2` per cell) and reduced over the cells
    /// by `error_norm`, is kept below `tolerance` per step; a step above it,
    /// or one that breaks the guard's move limit, is rejected and retried
    /// smaller. The stage count follows the spectral radius of the contact
    /// mechanics (`spectral_radius`). Steps end exactly on output frames
    /// and just past the next division.
    AdaptiveRkc {
        /// Largest local error per step, in `d` (default 1e-5: the exact
        /// two-rod law to 4.4 %, about as close as Euler at the paper's step,
        /// 3.5 %. Colonies tolerate far more: at 1e-2 the droplet's
        /// observables to 2,000 cells stay inside the seed-to-seed band at
        /// 3.8× less cost than 1e-5, BENCHMARKS.md).
        #[serde(default = "default_rkc_tolerance")]
        tolerance: f64,
        /// First step size (default 0.005).
        #[serde(default = "default_dt")]
        dt: f64,
        /// Smallest step before the run fails (default 1e-9).
        #[serde(default = "default_dt_min")]
        dt_min: f64,
        /// How the spectral radius that sets the stage count is bounded:
        /// `PowerIteration` (default: a warm-started power iteration every
        /// 25 accepted steps and after a rejection, ×1.2, capped by the
        /// Gershgorin bound) or `Gershgorin` (the bound at every step).
        #[serde(default)]
        spectral_radius: crate::integrate::SpectralEstimate,
        /// How the cells' errors become one number: `Rms` (default, the
        /// RKC code's root mean square over the cells), `Max` (the
        /// largest, as adaptive-heun; the contacts' torque jumps make it
        /// take very small steps on large colonies, BENCHMARKS.md) or
        /// `PopulationRms` (each population's root mean square, the
        /// largest: a small population, such as passive tracers, counts
        /// as much as a large one).
        #[serde(default)]
        error_norm: crate::integrate::ErrorNorm,
    },
    /// First-order RKC (damped Chebyshev stages, damping 0.05) with the
    /// same step-size control as `AdaptiveRkc`: its stability interval is
    /// about 1.93 s² against RKC2's 0.653 s², so a step takes about 0.58×
    /// the stages. Each step's local error is measured against the
    /// trapezoidal rule, `(y_n − y_{n+1}) + h/2 (F_n + F_{n+1})`, at rod
    /// points in `d`, and kept below `tolerance` per step (the controller's
    /// exponents are those of a first-order method). Steps end exactly on
    /// output frames and just past the next division.
    AdaptiveRkc1 {
        /// Largest local error per step, in `d` (default 1e-6, which meets
        /// the exact two-rod law to 4.2 %; colonies tolerate far more:
        /// "Choosing a stepper" in README.md).
        #[serde(default = "default_tolerance")]
        tolerance: f64,
        /// First step size (default 0.005).
        #[serde(default = "default_dt")]
        dt: f64,
        /// Smallest step before the run fails (default 1e-9).
        #[serde(default = "default_dt_min")]
        dt_min: f64,
        /// As `AdaptiveRkc`'s.
        #[serde(default)]
        spectral_radius: crate::integrate::SpectralEstimate,
        /// As `AdaptiveRkc`'s.
        #[serde(default)]
        error_norm: crate::integrate::ErrorNorm,
    },
    /// Backward (implicit) Euler with a fixed step `dt`: each step solves
    /// the implicit equations by Newton's method with conjugate gradients
    /// (`crate::implicit`). Stable at any step, so `dt` is set by accuracy,
    /// not by the contacts' stiffness; first-order accurate.
    BackwardEuler {
        /// Step size.
        dt: f64,
    },
    /// Backward Euler with step-size control: each step's local error
    /// `h²/(h + h_prev) |q̇_{n+1} − q̇_n|` (this step's and the last one's
    /// velocities), at rod points in `d`, root mean square over the cells,
    /// is kept below `tolerance`; a step above it, one whose Newton
    /// iteration fails or one that breaks the guard's move limit is
    /// rejected and retried smaller. Steps end on output frames, not at
    /// divisions (cells divide as of their exact division time).
    AdaptiveBackwardEuler {
        /// Largest local error per step, in `d` (default 1e-6: the exact
        /// two-rod law to 4.4 %, as close as Euler at the paper's step.
        /// Colonies are run at 1e-3 to 1e-2; BENCHMARKS.md charts its cost
        /// against the explicit methods).
        #[serde(default = "default_implicit_tolerance")]
        tolerance: f64,
        /// First step size (default 0.005).
        #[serde(default = "default_dt")]
        dt: f64,
        /// Smallest step before the run fails (default 1e-9).
        #[serde(default = "default_dt_min")]
        dt_min: f64,
    },
}

fn default_implicit_tolerance() -> f64 {
    1e-6
}

fn default_tolerance() -> f64 {
    1e-6
}

fn default_rkc_tolerance() -> f64 {
    1e-5
}

fn default_dt() -> f64 {
    0.005
}

fn default_dt_min() -> f64 {
    1e-9
}

impl StepperSpec {
    /// Names accepted by `--stepper`, with a line on each.
    pub const NAMES: [(&'static str, &'static str); 8] = [
        ("euler", "forward Euler, fixed step (the paper's method)"),
        ("heun", "Heun / explicit trapezoidal RK2, fixed step"),
        (
            "rkc",
            "Runge-Kutta-Chebyshev (RKC2), stabilized explicit, fixed step",
        ),
        (
            "adaptive-heun",
            "Heun with an embedded Euler error estimate, adaptive step",
        ),
        (
            "adaptive-rkc",
            "RKC2 with the SSV98 embedded error estimate, adaptive step and stages",
        ),
        (
            "adaptive-rkc1",
            "first-order RKC (damped Chebyshev) with an error estimate against the trapezoidal rule, adaptive step and stages",
        ),
        (
            "backward-euler",
            "implicit Euler by Newton-CG, fixed step, stable at any step",
        ),
        (
            "adaptive-backward-euler",
            "implicit Euler by Newton-CG with a local error estimate, adaptive step",
        ),
    ];

    /// The method called `name` (see [`Self::NAMES`]) with step (or first
    /// step) `dt` and, for an adaptive one, `tolerance` (default when `None`).
    pub fn from_name(name: &str, dt: f64, tolerance: Option<f64>) -> Option<Self> {
        match name {
            "euler" => Some(StepperSpec::Euler { dt }),
            "heun" => Some(StepperSpec::Heun { dt }),
            "rkc" => Some(StepperSpec::Rkc { dt }),
            "adaptive-heun" => Some(StepperSpec::AdaptiveHeun {
                tolerance: tolerance.unwrap_or_else(default_tolerance),
                dt,
                dt_min: default_dt_min(),
            }),
            "adaptive-rkc" => Some(StepperSpec::AdaptiveRkc {
                tolerance: tolerance.unwrap_or_else(default_rkc_tolerance),
                dt,
                dt_min: default_dt_min(),
                spectral_radius: Default::default(),
                error_norm: Default::default(),
            }),
            "adaptive-rkc1" => Some(StepperSpec::AdaptiveRkc1 {
                tolerance: tolerance.unwrap_or_else(default_tolerance),
                dt,
                dt_min: default_dt_min(),
                spectral_radius: Default::default(),
                error_norm: Default::default(),
            }),
            "backward-euler" => Some(StepperSpec::BackwardEuler { dt }),
            "adaptive-backward-euler" => Some(StepperSpec::AdaptiveBackwardEuler {
                tolerance: tolerance.unwrap_or_else(default_implicit_tolerance),
                dt,
                dt_min: default_dt_min(),
            }),
            _ => None,
        }
    }

    /// The stepper this spec describes; `max_move` is the step guard's move
    /// limit, which the adaptive methods treat as an error and retry smaller.
    pub fn build(&self, max_move: f64) -> Box<dyn crate::integrate::Stepper> {
        use crate::implicit::BackwardEuler;
        use crate::integrate::{AdaptiveHeun, AdaptiveRkc, ForwardEuler, Heun, Rkc};
        match *self {
            StepperSpec::Euler { dt } => Box::new(ForwardEuler { dt }),
            StepperSpec::Heun { dt } => Box::new(Heun::new(dt)),
            StepperSpec::Rkc { dt } => Box::new(Rkc::new(dt)),
            StepperSpec::AdaptiveHeun {
                tolerance,
                dt,
                dt_min,
            } => Box::new(AdaptiveHeun::new(tolerance, dt, dt_min, max_move)),
            StepperSpec::AdaptiveRkc {
                tolerance,
                dt,
                dt_min,
                spectral_radius,
                error_norm,
            } => Box::new(
                AdaptiveRkc::new(tolerance, dt, dt_min, max_move)
                    .with_estimate(spectral_radius)
                    .with_norm(error_norm),
            ),
            StepperSpec::AdaptiveRkc1 {
                tolerance,
                dt,
                dt_min,
                spectral_radius,
                error_norm,
            } => Box::new(
                AdaptiveRkc::new(tolerance, dt, dt_min, max_move)
                    .with_estimate(spectral_radius)
                    .with_norm(error_norm)
                    .with_order(crate::integrate::RkcOrder::First),
            ),
            StepperSpec::BackwardEuler { dt } => {
                Box::new(BackwardEuler::new(None, dt, dt, max_move))
            }
            StepperSpec::AdaptiveBackwardEuler {
                tolerance,
                dt,
                dt_min,
            } => Box::new(BackwardEuler::new(Some(tolerance), dt, dt_min, max_move)),
        }
    }

    /// The step size (the first one, for an adaptive method).
    pub fn dt(&self) -> f64 {
        match *self {
            StepperSpec::Euler { dt }
            | StepperSpec::Heun { dt }
            | StepperSpec::Rkc { dt }
            | StepperSpec::AdaptiveHeun { dt, .. }
            | StepperSpec::AdaptiveRkc { dt, .. }
            | StepperSpec::AdaptiveRkc1 { dt, .. }
            | StepperSpec::BackwardEuler { dt }
            | StepperSpec::AdaptiveBackwardEuler { dt, .. } => dt,
        }
    }

    /// The error tolerance of an adaptive method.
    pub fn tolerance(&self) -> Option<f64> {
        match *self {
            StepperSpec::AdaptiveHeun { tolerance, .. }
            | StepperSpec::AdaptiveRkc { tolerance, .. }
            | StepperSpec::AdaptiveRkc1 { tolerance, .. }
            | StepperSpec::AdaptiveBackwardEuler { tolerance, .. } => Some(tolerance),
            _ => None,
        }
    }

    /// The name used by `--stepper`.
    pub fn name(&self) -> &'static str {
        match self {
            StepperSpec::Euler { .. } => "euler",
            StepperSpec::Heun { .. } => "heun",
            StepperSpec::Rkc { .. } => "rkc",
            StepperSpec::AdaptiveHeun { .. } => "adaptive-heun",
            StepperSpec::AdaptiveRkc { .. } => "adaptive-rkc",
            StepperSpec::AdaptiveRkc1 { .. } => "adaptive-rkc1",
            StepperSpec::BackwardEuler { .. } => "backward-euler",
            StepperSpec::AdaptiveBackwardEuler { .. } => "adaptive-backward-euler",
        }
    }
}

/// Per-step stability checks: a step that breaks one stops the run with an
/// error (exit code 3) instead of writing nonsense.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GuardSpec {
    /// Largest overlap between two cells, in `d` (default 0.5; the droplet
    /// at the paper's step reaches 0.15–0.18 d at 25,000 cells).
    pub max_overlap: f64,
    /// Largest move of a rod's outline in one step, in `d`: its centre's
    /// move plus its turn times `(l − d)/2` (a disk-like rod that spins
    /// moves nothing; [`crate::integrate::outline_move`]). Default 0.1; at
    /// the paper's step cells move ~1e-6 d per step.
    pub max_displacement: f64,
}

impl Default for GuardSpec {
    fn default() -> Self {
        Self {
            max_overlap: 0.5,
            max_displacement: 0.1,
        }
    }
}

impl Default for StepperSpec {
    fn default() -> Self {
        StepperSpec::Euler { dt: 0.005 }
    }
}

/// When to stop: whichever condition is reached first.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StopSpec {
    /// Stop once the colony has this many cells (default 25,000).
    pub cells: Option<usize>,
    /// Stop at this time in units of `T` (default: none).
    pub time: Option<f64>,
}

impl Default for StopSpec {
    fn default() -> Self {
        Self {
            cells: Some(25_000),
            time: None,
        }
    }
}

/// What is written and how often.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OutputSpec {
    /// Time between rows of `observables.csv`, in units of `T` (default 0.1).
    pub frame_interval: f64,
    /// Time between snapshots, in units of `T`, a multiple of `frame_interval`
    /// (default 1.0); `None`: only the last frame. The last frame always has one.
    pub snapshot_interval: Option<f64>,
    /// Pictures drawn at every snapshot into `pictures/` (default `None`:
    /// none; `pictures: ()` draws the population picture, 1600 px).
    pub pictures: Option<crate::render::PictureSpec>,
    /// Write the time-series plots into `plots/` at the end of the run
    /// (default `false`; `colony plot DIR` draws them later).
    pub plots: bool,
}

impl Default for OutputSpec {
    fn default() -> Self {
        Self {
            frame_interval: 0.1,
            snapshot_interval: Some(1.0),
            pictures: None,
            plots: false,
        }
    }
}

/// A scenario's settings as written in its file (plugins still unparsed).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScenarioSettings {
    /// Run seed (default 1): every random draw of the run derives from it.
    pub seed: u64,
    /// Mechanical constants.
    pub physics: Physics,
    /// Populations (default: A with aspect ratio 2, B with 10).
    pub populations: Vec<PopulationSpec>,
    /// Growth protocol (default equal division time).
    pub protocol: GrowthProtocol,
    /// Daughter rate rule (default both daughters redraw).
    pub redraw: RateRedraw,
    /// Time stepping (default forward Euler, `dt = 0.005`).
    pub stepper: StepperSpec,
    /// Per-step stability limits.
    pub guard: GuardSpec,
    /// Stop condition (default 25,000 cells).
    pub stop: StopSpec,
    /// Output rates.
    pub output: OutputSpec,
    /// Measurements beyond the core columns, each with its cadence
    /// (default: radial order and heterozygosity every frame).
    pub measurements: crate::measure::MeasurementsSpec,
    /// Scenario plugins in placement order, each `name(settings…)`.
    pub plugins: Vec<Box<RawValue>>,
}

impl Default for ScenarioSettings {
    fn default() -> Self {
        Self {
            seed: 1,
            physics: Physics::default(),
            populations: vec![
                PopulationSpec {
                    name: "A".into(),
                    aspect_ratio: 2.0,
                    passive: false,
                    protocol: None,
                },
                PopulationSpec {
                    name: "B".into(),
                    aspect_ratio: 10.0,
                    passive: false,
                    protocol: None,
                },
            ],
            protocol: GrowthProtocol::default(),
            redraw: RateRedraw::default(),
            stepper: StepperSpec::default(),
            guard: GuardSpec::default(),
            stop: StopSpec::default(),
            output: OutputSpec::default(),
            measurements: crate::measure::MeasurementsSpec::scenario_default(),
            plugins: Vec::new(),
        }
    }
}

/// Bad input: a message naming the file and the field or position.
#[derive(Debug, Clone, PartialEq)]
pub struct InputError(pub String);

impl std::fmt::Display for InputError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for InputError {}

/// The RON options every scenario is read with (`implicit_some` on, so
/// `cells: 25000` means `Some(25000)`).
pub fn ron_options() -> ron::Options {
    ron::Options::default().with_default_extension(ron::extensions::Extensions::IMPLICIT_SOME)
}

/// RON of `value`, pretty-printed.
pub fn to_ron<T: Serialize + ?Sized>(value: &T) -> String {
    let pretty = ron::ser::PrettyConfig::new()
        .depth_limit(4)
        .struct_names(false);
    ron_options()
        .to_string_pretty(value, pretty)
        .unwrap_or_else(|e| format!("/* not serialisable: {e} */"))
}

/// Serialising a plugin's settings back to RON (implemented for every `Serialize` type).
pub trait PluginSettings {
    /// The settings as RON, every default filled in.
    fn settings_ron(&self) -> String;
}

impl<T: Serialize> PluginSettings for T {
    fn settings_ron(&self) -> String {
        ron_options()
            .to_string(self)
            .unwrap_or_else(|e| format!("/* not serialisable: {e} */"))
    }
}

/// What a plugin sees of the scenario when it resolves its settings and places cells.
pub struct ScenarioContext<'a> {
    /// Mechanical constants.
    pub physics: &'a Physics,
    /// The population table.
    pub populations: &'a Populations,
    /// The run seed.
    pub seed: u64,
    /// Folder of the scenario file: relative paths in plugin settings start here.
    pub base_dir: &'a Path,
    /// The run's per-step limits: a plugin that reads cells from elsewhere
    /// can hold them to the overlap the run itself allows.
    pub guard: &'a GuardSpec,
}

/// A scenario plugin: settings read from the scenario file, cells placed
/// into the world before the run, and optionally systems of its own.
pub trait ScenarioPlugin: PluginSettings + Send + Sync + 'static {
    /// Fill in defaults that depend on the scenario and check the settings
    /// (e.g. that named populations exist). Errors name the field.
    fn resolve(&mut self, _ctx: &ScenarioContext) -> Result<(), String> {
        Ok(())
    }
    /// Place cells into `world` (placement runs in the order the file lists
    /// plugins). Settings that depend on what was placed before (a ring's
    /// radius around a droplet) are filled in here, so that the resolved
    /// scenario written to `run.ron` repeats the run exactly.
    fn place(&mut self, world: &mut World, ctx: &ScenarioContext) -> Result<(), String>;
    /// Add systems or resources of the plugin's own (measurements, forces…).
    fn build(&self, _app: &mut App) {}
}

/// Builds a plugin from the RON text of its settings.
pub type PluginFactory = fn(&str) -> Result<Box<dyn ScenarioPlugin>, ron::error::SpannedError>;

fn make_plugin<T: ScenarioPlugin + DeserializeOwned>(
    src: &str,
) -> Result<Box<dyn ScenarioPlugin>, ron::error::SpannedError> {
    Ok(Box::new(ron_options().from_str::<T>(src)?))
}

/// The scenario plugins a scenario file may name.
#[derive(Default, Clone)]
pub struct PluginRegistry {
    entries: Vec<(&'static str, &'static str, PluginFactory)>,
}

impl PluginRegistry {
    /// Register plugin type `T` under `name`, with a one-line description.
    pub fn register<T: ScenarioPlugin + DeserializeOwned>(
        &mut self,
        name: &'static str,
        about: &'static str,
    ) -> &mut Self {
        self.entries.retain(|e| e.0 != name);
        self.entries.push((name, about, make_plugin::<T>));
        self
    }

    /// `(name, description)` of every registered plugin.
    pub fn list(&self) -> impl Iterator<Item = (&'static str, &'static str)> + '_ {
        self.entries.iter().map(|e| (e.0, e.1))
    }

    fn factory(&self, name: &str) -> Option<PluginFactory> {
        self.entries.iter().find(|e| e.0 == name).map(|e| e.2)
    }
}

/// A plugin named in a scenario, with its parsed settings.
pub struct PluginEntry {
    /// Registered name.
    pub name: String,
    /// The plugin.
    pub plugin: Box<dyn ScenarioPlugin>,
}

/// A loaded and validated scenario.
pub struct Scenario {
    /// Where it was read from (for messages).
    pub source: String,
    /// Folder relative paths in the scenario are resolved against.
    pub base_dir: std::path::PathBuf,
    /// Its settings.
    pub settings: ScenarioSettings,
    /// Its plugins, in placement order.
    pub plugins: Vec<PluginEntry>,
}

/// Line and column (1-based) of byte `offset` in `src`.
fn line_col(src: &str, offset: usize) -> (usize, usize) {
    let before = &src[..offset.min(src.len())];
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, col)
}

fn spanned(source: &str, e: &ron::error::SpannedError, base: (usize, usize)) -> InputError {
    let p = e.span.start;
    let (line, col) = if p.line <= 1 {
        (base.0, base.1 + p.col.saturating_sub(1))
    } else {
        (base.0 + p.line - 1, p.col)
    };
    InputError(format!("{source}:{line}:{col}: {}", e.code))
}

/// A field check: `Ok` or a message naming the field.
fn check(ok: bool, field: &str, rule: &str, got: impl std::fmt::Display) -> Result<(), String> {
    if ok {
        Ok(())
    } else {
        Err(format!("{field} must be {rule} (got {got})"))
    }
}

fn positive(x: f64, field: &str) -> Result<(), String> {
    check(x.is_finite() && x > 0.0, field, "a finite number > 0", x)
}

impl ScenarioSettings {
    /// What a plugin sees of these settings, with the population table
    /// `populations` (built from them) and the scenario file's folder.
    pub fn context<'a>(
        &'a self,
        populations: &'a Populations,
        base_dir: &'a Path,
    ) -> ScenarioContext<'a> {
        ScenarioContext {
            physics: &self.physics,
            populations,
            seed: self.seed,
            base_dir,
            guard: &self.guard,
        }
    }

    /// Check every field; the message names the offending one and its allowed range.
    pub fn validate(&self) -> Result<(), String> {
        let p = &self.physics;
        positive(p.width, "physics.width")?;
        positive(p.stiffness, "physics.stiffness")?;
        positive(p.friction, "physics.friction")?;
        positive(p.division_time, "physics.division_time")?;
        check(
            p.parallel_window.is_finite() && (0.0..=10.0).contains(&p.parallel_window),
            "physics.parallel_window",
            "a number in [0, 10] (in units of the contact's overlap)",
            p.parallel_window,
        )?;
        check(
            !self.populations.is_empty(),
            "populations",
            "a non-empty list",
            "[]",
        )?;
        for (i, pop) in self.populations.iter().enumerate() {
            let f = format!("populations[{i}]");
            check(
                !pop.name.is_empty()
                    && pop
                        .name
                        .chars()
                        .all(|c| c.is_ascii_alphanumeric() || c == '_'),
                &format!("{f}.name"),
                "non-empty letters, digits or `_`",
                format!("{:?}", pop.name),
            )?;
            check(
                pop.aspect_ratio.is_finite() && pop.aspect_ratio >= 1.0,
                &format!("{f}.aspect_ratio"),
                "a finite number ≥ 1",
                pop.aspect_ratio,
            )?;
            if self.populations[..i].iter().any(|q| q.name == pop.name) {
                return Err(format!("{f}.name {:?} is used twice", pop.name));
            }
        }
        check(
            self.populations.len() <= u16::MAX as usize,
            "populations",
            "at most 65535 entries",
            self.populations.len(),
        )?;
        if let GrowthProtocol::EqualElongationRate { rate: Some(g) } = self.protocol {
            positive(g, "protocol.rate")?;
        }
        for (i, pop) in self.populations.iter().enumerate() {
            if let Some(GrowthProtocol::EqualElongationRate { rate: Some(g) }) = pop.protocol {
                positive(g, &format!("populations[{i}].protocol.rate"))?;
            }
        }
        positive(self.stepper.dt(), "stepper.dt")?;
        if let StepperSpec::AdaptiveHeun {
            tolerance,
            dt,
            dt_min,
        }
        | StepperSpec::AdaptiveRkc {
            tolerance,
            dt,
            dt_min,
            ..
        }
        | StepperSpec::AdaptiveRkc1 {
            tolerance,
            dt,
            dt_min,
            ..
        }
        | StepperSpec::AdaptiveBackwardEuler {
            tolerance,
            dt,
            dt_min,
        } = self.stepper
        {
            positive(tolerance, "stepper.tolerance")?;
            positive(dt_min, "stepper.dt_min")?;
            check(dt_min < dt, "stepper.dt_min", "below stepper.dt", dt_min)?;
        }
        positive(self.guard.max_overlap, "guard.max_overlap")?;
        positive(self.guard.max_displacement, "guard.max_displacement")?;
        let s = &self.stop;
        check(
            s.cells.is_some() || s.time.is_some(),
            "stop",
            "given a cell count or a time",
            "neither",
        )?;
        if let Some(c) = s.cells {
            check(c >= 1, "stop.cells", "at least 1", c)?;
        }
        if let Some(t) = s.time {
            positive(t, "stop.time")?;
        }
        let o = &self.output;
        positive(o.frame_interval, "output.frame_interval")?;
        if let Some(si) = o.snapshot_interval {
            positive(si, "output.snapshot_interval")?;
            let k = si / o.frame_interval;
            check(
                k.round() >= 1.0 && (k - k.round()).abs() < 1e-9 * k.max(1.0),
                "output.snapshot_interval",
                &format!(
                    "a whole multiple of output.frame_interval ({})",
                    o.frame_interval
                ),
                si,
            )?;
        }
        if let Some(p) = &o.pictures {
            p.validate(&self.populations)?;
        }
        self.measurements
            .validate(self.populations.iter().any(|p| p.passive))?;
        Ok(())
    }

    /// The population table implied by the populations and their protocols.
    pub fn population_table(&self) -> Populations {
        let d = self.physics.width;
        let longest = self
            .populations
            .iter()
            .filter(|p| !p.passive)
            .map(|p| p.aspect_ratio * d)
            .fold(0.0, f64::max);
        let rate = |p: &PopulationSpec| {
            let l = p.aspect_ratio * d;
            match p.protocol.unwrap_or(self.protocol) {
                GrowthProtocol::EqualDivisionTime => self.physics.rate_for_division_length(l),
                GrowthProtocol::EqualElongationRate { rate } => {
                    rate.unwrap_or_else(|| self.physics.rate_for_division_length(longest))
                }
            }
        };
        Populations {
            list: self
                .populations
                .iter()
                .map(|p| PopulationInfo {
                    name: p.name.clone(),
                    division_length: p.aspect_ratio * d,
                    mean_rate: (!p.passive).then(|| rate(p)),
                })
                .collect(),
            redraw: self.redraw,
        }
    }

    /// Time between output frames in time units.
    pub fn frame_interval_time(&self) -> f64 {
        self.output.frame_interval * self.physics.division_time
    }
}

impl Scenario {
    /// Read and validate the scenario file at `path`.
    pub fn load(path: &Path, registry: &PluginRegistry) -> Result<Self, InputError> {
        let source = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| InputError(format!("{source}: cannot read the scenario file: {e}")))?;
        let mut scenario = Self::parse(&text, &source, registry)?;
        scenario.base_dir = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .map_or_else(|| ".".into(), Path::to_path_buf);
        Ok(scenario)
    }

    /// Parse and validate scenario `text` (named `source` in messages).
    pub fn parse(text: &str, source: &str, registry: &PluginRegistry) -> Result<Self, InputError> {
        let settings: ScenarioSettings = ron_options()
            .from_str(text)
            .map_err(|e| spanned(source, &e, (1, 1)))?;
        settings
            .validate()
            .map_err(|e| InputError(format!("{source}: {e}")))?;
        // The plugins' exact places in the file, from a second, borrowing
        // pass over it (the first pass only keeps their text).
        #[derive(Deserialize)]
        struct PluginPlaces<'a> {
            #[serde(borrow, default)]
            plugins: Vec<&'a RawValue>,
        }
        let places: PluginPlaces = ron_options()
            .from_str(text)
            .map_err(|e| spanned(source, &e, (1, 1)))?;
        let mut plugins = Vec::new();
        for (raw, place) in settings.plugins.iter().zip(&places.plugins) {
            let body = raw.get_ron().trim();
            let placed = place.get_ron();
            let lead = placed.len() - placed.trim_start().len();
            let offset = (placed.as_ptr() as usize)
                .checked_sub(text.as_ptr() as usize)
                .filter(|&o| o <= text.len())
                .map_or(0, |o| o + lead);
            let name_len = body
                .find(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
                .unwrap_or(body.len());
            let name = &body[..name_len];
            let (line, col) = line_col(text, offset);
            let known = || {
                registry
                    .list()
                    .map(|(n, _)| format!("`{n}`"))
                    .collect::<Vec<_>>()
                    .join(", ")
            };
            if name.is_empty() {
                return Err(InputError(format!(
                    "{source}:{line}:{col}: a plugin entry must be written `name(settings…)`; known plugins: {}",
                    known()
                )));
            }
            let factory = registry.factory(name).ok_or_else(|| {
                InputError(format!(
                    "{source}:{line}:{col}: unknown plugin `{name}`; known plugins: {}",
                    known()
                ))
            })?;
            let rest = body[name_len..].trim_start();
            let skipped = body.len() - name_len - rest.len();
            let settings_src = if rest.is_empty() { "()" } else { rest };
            let base = line_col(text, offset + name_len + skipped);
            let plugin = factory(settings_src).map_err(|e| spanned(source, &e, base))?;
            plugins.push(PluginEntry {
                name: name.to_string(),
                plugin,
            });
        }
        Ok(Self {
            source: source.to_string(),
            base_dir: ".".into(),
            settings,
            plugins,
        })
    }

    /// Let every plugin fill in its defaults and check itself against the scenario.
    pub fn resolve(&mut self) -> Result<(), InputError> {
        let pops = &self.settings.populations;
        let mean_length = pops.iter().map(|p| p.aspect_ratio).sum::<f64>() / pops.len() as f64;
        self.settings.measurements.resolve(mean_length);
        let populations = self.settings.population_table();
        let ctx = self.settings.context(&populations, &self.base_dir);
        for (i, entry) in self.plugins.iter_mut().enumerate() {
            entry.plugin.resolve(&ctx).map_err(|e| {
                InputError(format!(
                    "{}: plugins[{i}] ({}): {e}",
                    self.source, entry.name
                ))
            })?;
        }
        Ok(())
    }

    /// The fully resolved scenario as RON: every default filled in, plugins
    /// with their resolved settings. Reading it back gives the same run.
    pub fn resolved_ron(&self) -> String {
        let mut settings = self.settings.clone();
        settings.plugins = self
            .plugins
            .iter()
            .filter_map(|p| {
                RawValue::from_boxed_ron(format!("{}{}", p.name, p.plugin.settings_ron()).into())
                    .ok()
            })
            .collect();
        to_ron(&settings)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings(text: &str) -> ScenarioSettings {
        ron_options().from_str(text).unwrap()
    }

    #[test]
    fn growth_protocols_set_the_mean_rates() {
        // Equal division time: g_X = L_X / (2T), so both divide after T.
        let s = settings(
            "(populations: [(name: \"A\", aspect_ratio: 2), (name: \"B\", aspect_ratio: 10)])",
        );
        let t = s.population_table();
        assert_eq!(t.list[0].mean_rate, Some(2.0 / 2e4));
        assert_eq!(t.list[1].mean_rate, Some(10.0 / 2e4));
        // Equal elongation rate: the longer type's rate for both by default...
        let s = settings(
            "(populations: [(name: \"A\", aspect_ratio: 2), (name: \"B\", aspect_ratio: 10)], protocol: EqualElongationRate())",
        );
        let t = s.population_table();
        assert_eq!(t.list[0].mean_rate, Some(10.0 / 2e4));
        assert_eq!(t.list[1].mean_rate, Some(10.0 / 2e4));
        // ...or a given one; passive populations never grow.
        let s = settings(
            "(populations: [(name: \"A\", aspect_ratio: 2), (name: \"P\", aspect_ratio: 6, passive: true)], protocol: EqualElongationRate(rate: 0.003))",
        );
        let t = s.population_table();
        assert_eq!(t.list[0].mean_rate, Some(0.003));
        assert_eq!(t.list[1].mean_rate, None);
        assert_eq!(t.list[1].division_length, 6.0);
    }

    #[test]
    fn defaults_are_the_papers() {
        let s = settings("()");
        assert_eq!(s.physics, Physics::default());
        assert_eq!(s.stepper, StepperSpec::Euler { dt: 0.005 });
        assert_eq!(s.stop.cells, Some(25_000));
        assert_eq!(s.redraw, RateRedraw::BothDaughters);
        assert!(s.validate().is_ok());
    }

    #[test]
    fn validation_names_the_field() {
        let mut s = settings("()");
        s.output.snapshot_interval = Some(0.25);
        s.output.frame_interval = 0.1;
        let e = s.validate().unwrap_err();
        assert!(e.contains("output.snapshot_interval"), "{e}");
        let mut s = settings("()");
        s.populations[1].name = "B C".into();
        assert!(s.validate().unwrap_err().contains("populations[1].name"));
        for bad in [-0.5, f64::NAN, 11.0] {
            let s = settings(&format!("(physics: (parallel_window: {bad:?}))"));
            let e = s.validate().unwrap_err();
            assert!(e.contains("physics.parallel_window"), "{e}");
        }
        let s = settings("(physics: (parallel_window: 0))");
        assert_eq!(s.physics.parallel_window, 0.0);
        assert!(s.validate().is_ok());
    }

    #[test]
    fn adaptive_rkc_parses_with_defaults_and_is_validated() {
        let s = settings("(stepper: AdaptiveRkc())");
        assert_eq!(
            s.stepper,
            StepperSpec::AdaptiveRkc {
                tolerance: 1e-5,
                dt: 0.005,
                dt_min: 1e-9,
                spectral_radius: crate::integrate::SpectralEstimate::PowerIteration,
                error_norm: crate::integrate::ErrorNorm::Rms,
            }
        );
        assert_eq!(s.stepper.name(), "adaptive-rkc");
        assert_eq!(s.stepper.tolerance(), Some(1e-5));
        assert_eq!(
            StepperSpec::from_name("adaptive-rkc", 0.005, None),
            Some(s.stepper)
        );
        let s = settings(
            "(stepper: AdaptiveRkc(tolerance: 1e-3, spectral_radius: Gershgorin, error_norm: Max))",
        );
        assert!(s.validate().is_ok());
        assert!(matches!(
            s.stepper,
            StepperSpec::AdaptiveRkc {
                spectral_radius: crate::integrate::SpectralEstimate::Gershgorin,
                error_norm: crate::integrate::ErrorNorm::Max,
                ..
            }
        ));
        let s = settings("(stepper: AdaptiveRkc1(error_norm: PopulationRms))");
        assert!(matches!(
            s.stepper,
            StepperSpec::AdaptiveRkc1 {
                error_norm: crate::integrate::ErrorNorm::PopulationRms,
                ..
            }
        ));
        let s = settings("(stepper: AdaptiveRkc(tolerance: -1))");
        assert!(s.validate().unwrap_err().contains("stepper.tolerance"));
        let s = settings("(stepper: AdaptiveRkc(dt: 1e-3, dt_min: 1e-2))");
        assert!(s.validate().unwrap_err().contains("stepper.dt_min"));
        assert!(StepperSpec::NAMES.iter().any(|n| n.0 == "adaptive-rkc"));
    }
}
