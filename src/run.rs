//! Running a scenario headless: build the app, place the cells, step until
//! the stop condition, write every frame.

use crate::engine::{
    FrameClock, InterruptFlag, Law, ObserveSystems, RunStatus, SimStep, SimulationPlugin, StopRule,
    write_frame,
};
use crate::growth::{RunSeed, SimClock, SimFailure};
use crate::integrate::ActiveStepper;
use crate::mechanics::ContactLaw;
use crate::output::{
    FrameRecord, RunOutput, begin_frame_record, write_frame_files, write_timing_row,
};
use crate::scenario::{InputError, Scenario, StepperSpec};
use bevy_app::App;
use bevy_ecs::prelude::*;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Command-line overrides of a scenario.
#[derive(Clone, Debug, Default)]
pub struct Overrides {
    /// Replace the seed.
    pub seed: Option<u64>,
    /// Stop at this many cells (replaces the file's stop condition, together with `until_time`).
    pub until_cells: Option<usize>,
    /// Stop at this `t/T` (replaces the file's stop condition, together with `until_cells`).
    pub until_time: Option<f64>,
    /// Replace the stepper (a name of [`StepperSpec::NAMES`]), keeping the file's `dt` unless `dt` is given.
    pub stepper: Option<String>,
    /// Replace the stepper's step size.
    pub dt: Option<f64>,
    /// Replace an adaptive stepper's tolerance (without it, the file's when
    /// the method is the file's, else the method's default).
    pub tolerance: Option<f64>,
    /// Replace adaptive-rkc's error norm.
    pub error_norm: Option<crate::integrate::ErrorNorm>,
}

impl Overrides {
    /// Apply to `scenario` and re-validate.
    pub fn apply(&self, scenario: &mut Scenario) -> Result<(), InputError> {
        let s = &mut scenario.settings;
        if let Some(seed) = self.seed {
            s.seed = seed;
        }
        if self.until_cells.is_some() || self.until_time.is_some() {
            s.stop.cells = self.until_cells;
            s.stop.time = self.until_time;
        }
        if self.stepper.is_some() || self.dt.is_some() || self.tolerance.is_some() {
            let name = self.stepper.as_deref().unwrap_or(s.stepper.name());
            let dt = self.dt.unwrap_or(s.stepper.dt());
            // The file's tolerance is its method's: another method takes its
            // own default (a tolerance means another error in each).
            let same_method = name == s.stepper.name();
            let tolerance = self
                .tolerance
                .or(s.stepper.tolerance().filter(|_| same_method));
            let spec = StepperSpec::from_name(name, dt, tolerance).ok_or_else(|| {
                let names: Vec<_> = StepperSpec::NAMES.iter().map(|n| n.0).collect();
                InputError(format!(
                    "--stepper {name}: unknown stepper; choose one of {names:?}"
                ))
            })?;
            if self.tolerance.is_some() && spec.tolerance().is_none() {
                return Err(InputError(format!(
                    "--tolerance applies to adaptive steppers only; {name} has a fixed step (give --dt)"
                )));
            }
            // Keep settings the command line does not name (e.g. dt_min).
            s.stepper = match (s.stepper, spec) {
                (
                    StepperSpec::AdaptiveHeun { dt_min, .. },
                    StepperSpec::AdaptiveHeun { tolerance, dt, .. },
                ) => StepperSpec::AdaptiveHeun {
                    tolerance,
                    dt,
                    dt_min,
                },
                (
                    StepperSpec::AdaptiveRkc {
                        dt_min,
                        spectral_radius,
                        error_norm,
                        ..
                    },
                    StepperSpec::AdaptiveRkc { tolerance, dt, .. },
                ) => StepperSpec::AdaptiveRkc {
                    tolerance,
                    dt,
                    dt_min,
                    spectral_radius,
                    error_norm,
                },
                (
                    StepperSpec::AdaptiveRkc1 {
                        dt_min,
                        spectral_radius,
                        error_norm,
                        ..
                    },
                    StepperSpec::AdaptiveRkc1 { tolerance, dt, .. },
                ) => StepperSpec::AdaptiveRkc1 {
                    tolerance,
                    dt,
                    dt_min,
                    spectral_radius,
                    error_norm,
                },
                (_, spec) => spec,
            };
        }
        if let Some(norm) = self.error_norm {
            match &mut s.stepper {
                StepperSpec::AdaptiveRkc { error_norm, .. }
                | StepperSpec::AdaptiveRkc1 { error_norm, .. } => *error_norm = norm,
                other => {
                    return Err(InputError(format!(
                        "--error-norm applies to adaptive-rkc and adaptive-rkc1 only; the stepper is {}",
                        other.name()
                    )));
                }
            }
        }
        s.validate().map_err(|e| {
            InputError(format!(
                "{} (with command-line overrides): {e}",
                scenario.source
            ))
        })
    }
}

/// How a run ended badly.
#[derive(Debug)]
pub enum RunError {
    /// Bad input (exit code 2).
    Input(String),
    /// The simulation could not go on (exit code 3); output up to the failure is kept.
    Simulation(String),
    /// Reading or writing files failed (exit code 1).
    Io(String),
}

impl RunError {
    /// The process exit code for this error.
    pub fn exit_code(&self) -> i32 {
        match self {
            RunError::Input(_) => 2,
            RunError::Simulation(_) => 3,
            RunError::Io(_) => 1,
        }
    }
}

impl std::fmt::Display for RunError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RunError::Input(m) | RunError::Simulation(m) | RunError::Io(m) => f.write_str(m),
        }
    }
}

impl From<InputError> for RunError {
    fn from(e: InputError) -> Self {
        RunError::Input(e.0)
    }
}

/// How a run went.
#[derive(Debug, Clone)]
pub struct RunSummary {
    /// Output folder.
    pub out: PathBuf,
    /// Steps taken.
    pub steps: u64,
    /// Final `t/T`.
    pub t_over_t: f64,
    /// Final cell count.
    pub cells: usize,
    /// Cell-steps taken.
    pub cell_steps: u64,
    /// Steps by what set their length (landed on an event, held to the
    /// guard; the rest the method's).
    pub step_counts: crate::engine::StepCounts,
    /// Wall time of the stepping loop.
    pub wall: Duration,
    /// Whether the user interrupted the run.
    pub interrupted: bool,
}

/// Options of [`run`] that do not change results.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// Output folder.
    pub out: PathBuf,
    /// Allow writing into a non-empty output folder.
    pub force: bool,
    /// Force-kernel threads.
    pub threads: usize,
    /// How progress is shown on stderr.
    pub progress: crate::progress::ProgressMode,
    /// Set to stop the run early (e.g. on Ctrl-C); the last frame is written.
    pub interrupt: InterruptFlag,
}

/// Refuse a non-empty output folder unless `force`; create it.
pub fn prepare_output_dir(dir: &Path, force: bool) -> Result<(), RunError> {
    if dir.exists() {
        if !dir.is_dir() {
            return Err(RunError::Input(format!(
                "--out {}: exists and is not a folder",
                dir.display()
            )));
        }
        let non_empty = std::fs::read_dir(dir)
            .map_err(|e| RunError::Io(format!("reading {}: {e}", dir.display())))?
            .next()
            .is_some();
        if non_empty && !force {
            return Err(RunError::Input(format!(
                "--out {}: the folder is not empty (an earlier run?); choose another folder or pass --force to overwrite",
                dir.display()
            )));
        }
        if non_empty {
            // Remove the files a run writes, so no stale snapshot survives.
            for f in ["observables.csv", "timing.csv", "lineage.csv", "run.ron"] {
                let _ = std::fs::remove_file(dir.join(f));
            }
            for sub in ["snapshots", "pictures", "plots", "movie"] {
                let _ = std::fs::remove_dir_all(dir.join(sub));
            }
        }
    }
    std::fs::create_dir_all(dir)
        .map_err(|e| RunError::Io(format!("creating {}: {e}", dir.display())))
}

/// Build the app for `scenario`: engine, resources, plugins' systems, and
/// the cells placed. The output files are not opened.
pub fn build_app(scenario: &mut Scenario, threads: usize) -> Result<App, RunError> {
    let s = &scenario.settings;
    let populations = s.population_table();
    let mut app = App::empty();
    app.add_plugins(SimulationPlugin { threads });
    let stepper = s.stepper.build(s.guard.max_displacement);
    let snapshot_every = s
        .output
        .snapshot_interval
        .map_or(0, |si| (si / s.output.frame_interval).round() as u64);
    app.insert_resource(s.physics.clone())
        .insert_resource(populations.clone())
        .insert_resource(RunSeed(s.seed))
        .insert_resource(Law(ContactLaw::from_physics(&s.physics)))
        .insert_resource(ActiveStepper(stepper))
        .insert_resource(crate::engine::StepGuard(s.guard))
        .insert_resource(StopRule {
            cells: s.stop.cells,
            time: s.stop.time.map(|t| t * s.physics.division_time),
        })
        .insert_resource(FrameClock {
            interval: s.frame_interval_time(),
            next: 0,
            snapshot_every,
        })
        .init_resource::<FrameRecord>()
        .add_systems(
            crate::engine::Observe,
            (
                begin_frame_record
                    .in_set(ObserveSystems::Begin)
                    .after(crate::engine::pack_frame_cells),
                write_frame_files.in_set(ObserveSystems::Write),
            ),
        );
    crate::measure::add_measurements(&mut app, &s.measurements);
    for entry in &scenario.plugins {
        entry.plugin.build(&mut app);
    }
    app.finish();
    app.cleanup();
    let world = app.world_mut();
    let ctx = s.context(&populations, &scenario.base_dir);
    // Which plugin placed each cell, to report overlaps between plugins.
    let mut placed_by: std::collections::HashMap<Entity, usize> = Default::default();
    for (i, entry) in scenario.plugins.iter_mut().enumerate() {
        entry.plugin.place(world, &ctx).map_err(|e| {
            RunError::Input(format!(
                "{}: plugins[{i}] ({}): {e}",
                scenario.source, entry.name
            ))
        })?;
        let mut q = world.query_filtered::<Entity, With<crate::components::CellId>>();
        for e in q.iter(world) {
            placed_by.entry(e).or_insert(i);
        }
    }
    if scenario.plugins.len() > 1 {
        check_plugins_do_not_overlap(world, scenario, &placed_by, &populations)?;
    }
    let n = world
        .query::<&crate::components::Position>()
        .iter(world)
        .count();
    world.resource_mut::<crate::engine::CellCount>().0 = n;
    if n == 0 {
        return Err(RunError::Input(format!(
            "{}: the scenario places zero cells (add a plugin such as `droplet(…)` to `plugins`)",
            scenario.source
        )));
    }
    let growing = world
        .query_filtered::<(), With<crate::components::GrowthRate>>()
        .iter(world)
        .count();
    if let Some(c) = s.stop.cells {
        if c <= n {
            return Err(RunError::Input(format!(
                "{}: stop.cells = {c} can never be reached by growth: the colony starts with {n} cells",
                scenario.source
            )));
        }
        if growing == 0 && s.stop.time.is_none() {
            return Err(RunError::Input(format!(
                "{}: stop.cells = {c} can never be reached: no cell grows",
                scenario.source
            )));
        }
    }
    Ok(app)
}

/// Overlap (in `d`) above which cells placed by two different plugins are an error.
pub const PLUGIN_OVERLAP_TOLERANCE: f64 = 1e-9;

fn check_plugins_do_not_overlap(
    world: &mut World,
    scenario: &Scenario,
    placed_by: &std::collections::HashMap<Entity, usize>,
    populations: &crate::params::Populations,
) -> Result<(), RunError> {
    let pairs = crate::placement::overlapping_pairs(world, PLUGIN_OVERLAP_TOLERANCE);
    let clash = pairs
        .iter()
        .find(|(a, b, _)| placed_by.get(a) != placed_by.get(b));
    if let Some(&(a, b, h)) = clash {
        let describe = |e: Entity| {
            let i = placed_by.get(&e).copied().unwrap_or(0);
            let p = world
                .get::<crate::components::Position>(e)
                .map_or(glam::DVec2::ZERO, |p| p.0);
            let pop = world
                .get::<crate::components::Population>(e)
                .map_or("?".to_string(), |p| populations.get(p.0).name.clone());
            (
                i,
                format!("a cell of population {pop} at ({:.2}, {:.2})", p.x, p.y),
            )
        };
        let ((i, da), (j, db)) = (describe(a), describe(b));
        let (first, second) = (i.min(j), i.max(j));
        return Err(RunError::Input(format!(
            "{}: plugins[{first}] ({}) and plugins[{second}] ({}) place overlapping cells: {da} and {db} overlap by {h:.3} d; give the later plugin room (e.g. a larger radius or another centre)",
            scenario.source, scenario.plugins[first].name, scenario.plugins[second].name
        )));
    }
    Ok(())
}

/// Run `scenario` (already loaded, resolved and validated) to its stop condition.
pub fn run(scenario: &mut Scenario, opts: &RunOptions) -> Result<RunSummary, RunError> {
    let mut app = build_app(scenario, opts.threads)?;
    // Nothing but the engine steps the cells here.
    crate::engine::defer_write_back(&mut app);
    prepare_output_dir(&opts.out, opts.force)?;
    let provenance = format!(
        "// The fully resolved scenario of this run: `colony --scenario run.ron` repeats it.\n// colony {} (commit {})\n",
        env!("CARGO_PKG_VERSION"),
        option_env!("COLONY_GIT_COMMIT").unwrap_or("unknown")
    );
    std::fs::write(
        opts.out.join("run.ron"),
        provenance + &scenario.resolved_ron() + "\n",
    )
    .map_err(|e| {
        RunError::Io(format!(
            "writing {}: {e}",
            opts.out.join("run.ron").display()
        ))
    })?;
    let output = RunOutput::create(&opts.out)
        .map_err(|e| RunError::Io(format!("creating output in {}: {e}", opts.out.display())))?;
    let world = app.world_mut();
    world.insert_resource(output);
    world.insert_resource(opts.interrupt.clone());
    if let Some(spec) = &scenario.settings.output.pictures {
        let run =
            crate::render::RunInfo::from_settings(&scenario.settings).map_err(RunError::Input)?;
        world.insert_resource(crate::render::AutoPictures {
            spec: spec.clone(),
            run,
        });
    }
    write_frame(world, false);
    write_timing_row(world);

    let start = Instant::now();
    let mut cell_steps: u64 = 0;
    let t_unit = scenario.settings.physics.division_time;
    let n0 = world.resource::<crate::engine::CellCount>().0;
    let mut progress = crate::progress::Progress::new(opts.progress, scenario.settings.stop, n0);
    loop {
        let world = app.world_mut();
        let n = world.resource::<crate::engine::CellCount>().0;
        world.run_schedule(SimStep);
        cell_steps += n as u64;
        if let Some(e) = world
            .get_resource::<RunOutput>()
            .and_then(|o| o.error.clone())
        {
            return Err(RunError::Io(e));
        }
        if let Some(e) = world.resource::<SimFailure>().0.clone() {
            progress.finish();
            let clock = *world.resource::<SimClock>();
            return Err(RunError::Simulation(format!(
                "the simulation stopped after step {} (t/T = {:.6}): {e}; output up to that step is in {}",
                clock.step,
                clock.t / t_unit,
                opts.out.display()
            )));
        }
        let status = *world.resource::<RunStatus>();
        let clock = *world.resource::<SimClock>();
        progress.update(
            clock.t / t_unit,
            world.resource::<crate::engine::CellCount>().0,
            clock.step,
        );
        if status != RunStatus::Running {
            progress.finish();
            return Ok(RunSummary {
                out: opts.out.clone(),
                steps: clock.step,
                t_over_t: clock.t / t_unit,
                cells: world.resource::<crate::engine::CellCount>().0,
                cell_steps,
                step_counts: *world.resource::<crate::engine::StepCounts>(),
                wall: start.elapsed(),
                interrupted: status == RunStatus::Interrupted,
            });
        }
    }
}
