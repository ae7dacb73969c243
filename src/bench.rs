//! `colony bench`: cell-steps per second of a full step at several colony
//! sizes and thread counts, with the time split by stage.
//!
//! The colonies come from one of two places:
//! - grown here: a colony of the paper's kind (aspect ratios 2 and 10,
//!   well-mixed droplet) is grown once with a 40× shorter division time and
//!   the RKC stepper (so it takes minutes, not days), and its cells are saved
//!   at each requested size. Fast growth over-compresses colonies beyond
//!   about 1,000 cells;
//! - a finished run's snapshots (`--from RUN_DIR`): for each requested size
//!   the first snapshot with at least that many cells. A run grown at the
//!   paper's rate gives the paper's contact density at every size.
//!
//! Each colony is then stepped with the real parameters and each stepper,
//! a run's snapshot under a run's default step guard (so an adaptive
//! stepper's steps are cut by the move limit as in the run), a colony
//! grown here under an opened one.
//! Between blocks of timed steps, the bare force kernel (only the contact
//! loop over the neighbour list's packed pairs) is timed on the same data,
//! [`KERNEL_BLOCK`] evaluations after every [`KERNEL_BLOCK`] steps, so the
//! table shows what the rest of the step costs on top of it, with both
//! timed through the same seconds of a shared, noisy machine.

use crate::components::{Length, Orientation, Population, Position};
use crate::engine::{CellCount, SimStep, StageTimes};
use crate::growth::SimClock;
use crate::placement::spawn_root;
use crate::run::{RunError, build_app};
use crate::scenario::{PluginRegistry, Scenario, ScenarioContext, ScenarioPlugin};
use bevy_ecs::prelude::*;
use glam::DVec2;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// A saved cell: position, angle, length, population.
type SavedCell = (f64, f64, f64, f64, u16);

/// Places saved cells (roots with fresh ids and rates).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
struct SavedCells {
    cells: Vec<SavedCell>,
}

impl ScenarioPlugin for SavedCells {
    fn place(&mut self, world: &mut World, _ctx: &ScenarioContext) -> Result<(), String> {
        for &(x, y, th, l, pop) in &self.cells {
            spawn_root(world, DVec2::new(x, y), th, l, pop)?;
        }
        Ok(())
    }
}

/// Where a benchmark colony's cells come from.
#[derive(Clone, Debug)]
pub enum Colony {
    /// Cells saved while growing.
    Saved(Vec<SavedCell>),
    /// A snapshot file of a run.
    Snapshot(std::path::PathBuf),
}

/// The step guard of a colony grown here: fast growth piles cells onto
/// each other (overlaps up to d, fast separating moves), which is not a
/// numerical instability, so the guard is opened.
const OPEN_GUARD: &str = "(max_overlap: 2.0, max_displacement: 5.0)";

impl Colony {
    /// The step guard its timed steps run under: a run's snapshot keeps a
    /// run's default guard, so that the adaptive steppers' move limit cuts
    /// their steps as it does in the run; a colony grown here, fast, has
    /// it opened ([`OPEN_GUARD`]).
    fn guard(&self) -> &'static str {
        match self {
            Colony::Saved(_) => OPEN_GUARD,
            Colony::Snapshot(_) => "()",
        }
    }

    fn plugin(&self) -> String {
        match self {
            Colony::Saved(cells) => {
                format!("saved_cells(cells: {})", crate::scenario::to_ron(cells))
            }
            // The run wrote these cells, so its overlaps are the colony's own
            // (up to 0.17 d in the droplet at 25,000 cells): no limit below
            // the step guard's.
            Colony::Snapshot(path) => format!(
                "cells_from_file(path: {}, keep_ids: false, max_overlap: 2.0)",
                crate::scenario::to_ron(&path.display().to_string())
            ),
        }
    }
}

/// The colonies of `run_dir`'s snapshots for `sizes`, each with a line
/// saying where it came from: for each size the first snapshot (by frame)
/// with at least that many cells. A size beyond every snapshot is an error,
/// or with `tile`, copies of the largest snapshot side by side (separate
/// colonies 10 d apart, each the real one), as many as the size needs.
pub fn colonies_from(
    run_dir: &std::path::Path,
    sizes: &[usize],
    tile: bool,
) -> Result<Vec<(Colony, String)>, RunError> {
    let dir = run_dir.join("snapshots");
    // Absolute, since the benchmark's scenario has no folder of its own.
    let dir = dir.canonicalize().unwrap_or(dir);
    let entries = std::fs::read_dir(&dir).map_err(|e| {
        RunError::Input(format!(
            "bench --from: cannot read {}: {e} (give a run's output folder)",
            dir.display()
        ))
    })?;
    let mut files: Vec<std::path::PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "csv"))
        .collect();
    files.sort();
    let mut counted = Vec::new();
    for f in files {
        let text = std::fs::read_to_string(&f)
            .map_err(|e| RunError::Input(format!("bench --from: {}: {e}", f.display())))?;
        let n = text.lines().count().saturating_sub(1);
        counted.push((f, n));
    }
    let largest = counted.iter().max_by_key(|c| c.1).cloned();
    sizes
        .iter()
        .map(|&n| {
            if let Some((path, count)) = counted.iter().find(|(_, c)| *c >= n) {
                return Ok((
                    Colony::Snapshot(path.clone()),
                    format!("{count} cells from {}", path.display()),
                ));
            }
            match &largest {
                Some((path, count)) if tile && *count > 0 => {
                    let copies = n.div_ceil(*count);
                    Ok((
                        tiled(path, copies)?,
                        format!(
                            "{} cells: {copies} copies of the {count} of {}",
                            copies * count,
                            path.display()
                        ),
                    ))
                }
                _ => Err(RunError::Input(format!(
                    "bench --from: no snapshot of {} has {n} cells (the largest has {}; --tile reaches larger sizes with copies of it)",
                    run_dir.display(),
                    largest.as_ref().map_or(0, |c| c.1)
                ))),
            }
        })
        .collect()
}

/// `copies` copies of the cells of snapshot `path` on a square lattice,
/// 10 d apart, read as `cells_from_file` reads them (populations matched by
/// name to the benchmark's A and B).
pub fn tiled(path: &std::path::Path, copies: usize) -> Result<Colony, RunError> {
    let s = load(&scenario_text(1e4, "Euler(dt: 0.005)", "", OPEN_GUARD))?;
    let populations = s.settings.population_table();
    let ctx = s.settings.context(&populations, std::path::Path::new("."));
    let cells = crate::plugins::from_file::read_snapshot(path, &ctx, false)
        .map_err(|e| RunError::Input(format!("bench --tile: {e}")))?;
    let (mut lo, mut hi) = (DVec2::splat(f64::INFINITY), DVec2::splat(f64::NEG_INFINITY));
    for c in &cells {
        let half = DVec2::splat(0.5 * c.len + 1.0);
        lo = lo.min(c.pos - half);
        hi = hi.max(c.pos + half);
    }
    let pitch = (hi - lo).max_element() + 10.0;
    let side = (copies as f64).sqrt().ceil() as usize;
    let mut out = Vec::with_capacity(cells.len() * copies);
    for k in 0..copies {
        let shift = pitch * DVec2::new((k % side) as f64, (k / side) as f64);
        out.extend(cells.iter().map(|c| {
            let p = c.pos + shift;
            (p.x, p.y, c.theta, c.len, c.pop)
        }));
    }
    Ok(Colony::Saved(out))
}

/// One benchmark measurement.
#[derive(Clone, Debug, PartialEq)]
pub struct BenchRow {
    /// The stepper, `name:dt` (`name:dt:tolerance` for an adaptive one).
    pub stepper: String,
    /// Force evaluations per step.
    pub evaluations_per_step: f64,
    /// Cells at the end of the timed steps (an adaptive stepper's colony
    /// grows while it is timed; see `cells_start`).
    pub cells: usize,
    /// Cells at the start of the timed steps.
    pub cells_start: usize,
    /// Threads.
    pub threads: usize,
    /// Timed steps.
    pub steps: u64,
    /// Wall seconds of the timed steps (their sum: with `cold` caches the
    /// emptying between them is not counted).
    pub wall_s: f64,
    /// Cell-steps per second of the full step.
    pub cell_steps_per_s: f64,
    /// Stage shares of the wall time: grid, forces, integrate, divide, measure (the per-step stop check).
    pub stages: [f64; 5],
    /// Wall seconds of one output frame's measurements and files at this size.
    pub frame_s: f64,
    /// Mean number of neighbours per cell that pass the centre-distance
    /// test and get the full contact test.
    pub near_per_cell: f64,
    /// Mean number of overlapping neighbours per cell.
    pub contacts_per_cell: f64,
    /// Mean and largest overlap at the end of the timed steps, in `d`.
    pub overlap: (f64, f64),
    /// Mean number of neighbour-list partners per cell (pairs closer than `d + skin`, both sides).
    pub listed_per_cell: f64,
    /// Neighbour-list rebuilds during the timed steps.
    pub rebuilds: u64,
    /// Cells the neighbour list listed again on their own during the timed
    /// steps (instead of rebuilding).
    pub relisted: u64,
    /// Wall seconds of one bare force-kernel evaluation on the same packed
    /// data and threads (the contact loop over the listed pairs only).
    pub kernel_s: f64,
    /// The full steps' wall time over the bare kernel's for the same
    /// cell-evaluations ([`full_over_kernel`]; 1 would mean everything but
    /// the contact loop is free).
    pub full_over_kernel: f64,
    /// Mean simulated time per step (time units): with `cell_steps_per_s`,
    /// what compares steppers whose steps differ (cell-time per wall
    /// second is their product).
    pub mean_dt: f64,
    /// Whether the cells were kept in the neighbour list's order
    /// ([`crate::order`]): `spatial`, or `spawn` with that off.
    pub cell_order: &'static str,
    /// Reorders of the cells in the ECS tables during the timed steps.
    pub reorders: u64,
    /// What the caches held at each timed step's start ([`Caches`]):
    /// `warm` or `cold`.
    pub caches: &'static str,
    /// With `bench --speedup` on more than one thread: the row's
    /// cell-steps per second over those of one thread on the same colony,
    /// timed in blocks between the row's steps, `OneThread`.
    pub speedup: Option<f64>,
    /// With `bench --speedup` on more than one thread: the bare kernel's
    /// time per cell on one thread, timed after each block of one-thread
    /// steps, over its time per cell on the row's threads.
    pub kernel_speedup: Option<f64>,
    /// Shares of `wall_s` the neighbour list spent rebuilding, and
    /// patching instead (taking divisions in, listing cells again).
    pub list_shares: (f64, f64),
}

fn scenario_text(division_time: f64, stepper: &str, extra: &str, guard: &str) -> String {
    format!(
        r#"(
            populations: [(name: "A", aspect_ratio: 2), (name: "B", aspect_ratio: 10)],
            physics: (division_time: {division_time}),
            stepper: {stepper},
            guard: {guard},
            stop: (cells: None, time: 1e9),
            output: (frame_interval: 1e9, snapshot_interval: None),
            plugins: [{extra}],
        )"#
    )
}

fn registry() -> PluginRegistry {
    let mut r = crate::plugins::registry();
    r.register::<SavedCells>("saved_cells", "cells saved by the benchmark");
    r
}

fn load(text: &str) -> Result<Scenario, RunError> {
    let mut s = Scenario::parse(text, "bench", &registry())?;
    s.resolve()?;
    Ok(s)
}

/// Division time of the fast-growing colony the benchmark grows (the real
/// one is 1e4). Faster growth compresses the colony far beyond the paper's
/// (at 400× the overlaps reach d); at 40× a 1,000-cell colony has the
/// paper's contact density, larger ones are still over-compressed.
const FAST_DIVISION_TIME: f64 = 250.0;

/// The stepper that grows the benchmark colony: RKC, stable at ten times
/// Euler's step.
const GROWTH_STEPPER: &str = "Rkc(dt: 0.05)";

/// Grow a droplet colony (fast growth) and save its cells at each size in `sizes` (ascending).
pub fn grow_colonies(
    sizes: &[usize],
    threads: usize,
    log: impl Fn(&str),
) -> Result<Vec<Colony>, RunError> {
    grow_colonies_with(sizes, threads, true, log).map(|(colonies, _)| colonies)
}

/// [`grow_colonies`], with the write-back deferred as in a run (`defer`)
/// or after every step (the same colonies either way), and the number of
/// steps whose write-back was deferred.
fn grow_colonies_with(
    sizes: &[usize],
    threads: usize,
    defer: bool,
    log: impl Fn(&str),
) -> Result<(Vec<Colony>, u64), RunError> {
    let mut s = load(&scenario_text(
        FAST_DIVISION_TIME,
        GROWTH_STEPPER,
        "droplet()",
        OPEN_GUARD,
    ))?;
    let mut app = build_app(&mut s, threads)?;
    if defer {
        crate::engine::defer_write_back(&mut app);
    }
    let world = app.world_mut();
    let mut saved = Vec::new();
    let start = Instant::now();
    let mut q = world.query::<(&Position, &Orientation, &Length, &Population)>();
    for &n in sizes {
        while world.resource::<CellCount>().0 < n {
            world.run_schedule(SimStep);
            if let Some(e) = world.resource::<crate::growth::SimFailure>().0.clone() {
                return Err(RunError::Simulation(e));
            }
        }
        // The count rises only at a division, whose stage writes the
        // components back first, so they are current here; the sync keeps
        // the read right if that ever changes.
        world
            .run_system_cached(crate::engine::sync_cells)
            .expect("sync_cells runs on any world the engine built");
        let cells: Vec<SavedCell> = q
            .iter(world)
            .map(|(p, o, l, pop)| (p.0.x, p.0.y, o.0, l.0, pop.0))
            .collect();
        log(&format!(
            "grew {} cells in {:.1} s (t/T = {:.2} at the fast rate)",
            cells.len(),
            start.elapsed().as_secs_f64(),
            world.resource::<SimClock>().t / FAST_DIVISION_TIME
        ));
        saved.push(Colony::Saved(cells));
    }
    let deferred = world.resource::<crate::engine::WriteBackPolicy>().deferred;
    Ok((saved, deferred))
}

/// Time `min_seconds` (at least `min_steps` steps) of full steps from
/// `cells` on `threads` threads, with the cells kept in the neighbour
/// list's order (`spatial`, the default of a run) or in spawn order, and
/// each step finding the caches as the last one left them or emptied
/// ([`Caches`]). With `speedup` and more than one thread, blocks of steps
/// on one thread alternate with the row's own on the same colony
/// (`OneThread`), for [`BenchRow::speedup`].
pub fn time_steps(
    colony: &Colony,
    stepper: &crate::scenario::StepperSpec,
    threads: usize,
    (spatial, caches, speedup): (bool, Caches, bool),
    (min_steps, min_seconds): (u64, f64),
) -> Result<BenchRow, RunError> {
    let text = scenario_text(
        1e4,
        &crate::scenario::to_ron(stepper),
        &colony.plugin(),
        colony.guard(),
    );
    let mut s = load(&text)?;
    let mut app = build_app(&mut s, threads)?;
    // As in a run.
    crate::engine::defer_write_back(&mut app);
    let world = app.world_mut();
    world.resource_mut::<crate::order::CellOrder>().spatial = spatial;
    // Warm up (first run builds the schedule and sizes the buffers; with
    // `spatial`, the first step reorders the cells).
    for _ in 0..3 {
        world.run_schedule(SimStep);
    }
    *world.resource_mut::<StageTimes>() = StageTimes::default();
    let counts_before = Counts::of(world);
    let t_start = world.resource::<SimClock>().t;
    let mut evictor = (caches == Caches::Cold).then(|| Evictor::new(threads));
    let start = Instant::now();
    let mut steps = 0;
    let mut cell_steps = 0u64;
    // Each step's force evaluations times the cells they covered.
    let mut cell_evaluations = 0.0;
    let mut wall = 0.0;
    let mut kernel = KernelTimer::default();
    let mut one = (speedup && threads > 1).then(OneThread::default);
    let cells_start = world.resource::<CellCount>().0;
    while steps < min_steps || start.elapsed().as_secs_f64() < min_seconds {
        let cells = world.resource::<CellCount>().0;
        cell_steps += cells as u64;
        let evaluations_before = world.resource::<StageTimes>().evaluations;
        if let Some(e) = &mut evictor {
            e.run(world.resource::<crate::engine::Workers>().pool.as_ref());
        }
        let step = Instant::now();
        world.run_schedule(SimStep);
        wall += step.elapsed().as_secs_f64();
        steps += 1;
        let evaluations = world.resource::<StageTimes>().evaluations - evaluations_before;
        cell_evaluations += (evaluations as f64) * cells as f64;
        if steps % KERNEL_BLOCK == 0 {
            kernel.time(world, KERNEL_BLOCK, evictor.as_mut());
            if let Some(one) = &mut one {
                one.time(world, KERNEL_BLOCK, evictor.as_mut());
            }
        }
    }
    if kernel.evaluations == 0 {
        kernel.time(world, KERNEL_BLOCK, evictor.as_mut());
    }
    let one = one.unwrap_or_default();
    let mean_dt = (world.resource::<SimClock>().t - t_start - one.time) / steps.max(1) as f64;
    if let Some(e) = world.resource::<crate::growth::SimFailure>().0.clone() {
        return Err(RunError::Simulation(e));
    }
    let t = world.resource::<StageTimes>().clone();
    let share = |d: std::time::Duration| d.as_secs_f64() / wall;
    let n_cells = world.resource::<CellCount>().0;
    // One frame's measurements on this colony, timed on its own (its files
    // go to a scratch folder).
    let scratch = std::env::temp_dir().join(format!("colony-bench-{}", std::process::id()));
    let out =
        crate::output::RunOutput::create(&scratch).map_err(|e| RunError::Io(e.to_string()))?;
    world.insert_resource(out);
    let frame_start = Instant::now();
    world.run_schedule(crate::engine::Observe);
    let frame_s = frame_start.elapsed().as_secs_f64();
    world.remove_resource::<crate::output::RunOutput>();
    let _ = std::fs::remove_dir_all(&scratch);
    let column = |name: &str| {
        world
            .resource::<crate::output::FrameRecord>()
            .columns
            .iter()
            .find(|c| c.0 == name)
            .and_then(|c| match c.1 {
                crate::output::Value::Float(x) => Some(x),
                _ => None,
            })
            .unwrap_or(f64::NAN)
    };
    let overlap = (column("mean_overlap"), column("max_overlap"));
    let mut grid = crate::neighbours::NeighbourGrid::default();
    grid.rebuild(world.resource::<crate::neighbours::CellState>(), 1.0)
        .map_err(|e| RunError::Simulation(e.to_string()))?;
    let grid = &grid;
    let listed = world
        .resource::<crate::neighbour_list::NeighbourList>()
        .pairs();
    // The row's own: those of the one-thread steps between taken out.
    let counts = Counts::of(world).since(counts_before).since(one.counts);
    let mut buf = Vec::new();
    let near: usize = (0..grid.rods.len())
        .map(|k| grid.near_pairs(k, 0, &mut buf))
        .sum();
    let n = grid.rods.len().max(1) as f64;
    let law = world.resource::<crate::engine::Law>().0;
    let mut contacts = 0usize;
    crate::mechanics::for_each_contact(grid, &law, |_, _, _| contacts += 2);
    Ok(BenchRow {
        stepper: match stepper.tolerance() {
            Some(tol) => format!("{}:{}:{tol:e}", stepper.name(), stepper.dt()),
            None => format!("{}:{}", stepper.name(), stepper.dt()),
        },
        evaluations_per_step: t.evaluations as f64 / t.steps.max(1) as f64,
        cells: n_cells,
        cells_start,
        threads,
        steps,
        wall_s: wall,
        cell_steps_per_s: cell_steps as f64 / wall,
        stages: [
            share(t.grid),
            share(t.forces),
            share(t.integrate),
            share(t.divide),
            share(t.measure),
        ],
        frame_s,
        near_per_cell: near as f64 / n,
        contacts_per_cell: contacts as f64 / n,
        overlap,
        listed_per_cell: 2.0 * listed as f64 / n,
        rebuilds: counts.rebuilds,
        relisted: counts.relisted,
        kernel_s: kernel.spent / kernel.evaluations as f64,
        full_over_kernel: full_over_kernel(wall, kernel.per_cell(), cell_evaluations),
        mean_dt,
        cell_order: if spatial { "spatial" } else { "spawn" },
        reorders: counts.reorders,
        caches: caches.name(),
        speedup: (one.wall > 0.0)
            .then(|| (cell_steps as f64 / wall) / (one.cell_steps as f64 / one.wall)),
        kernel_speedup: (one.kernel.evaluations > 0)
            .then(|| one.kernel.per_cell() / kernel.per_cell()),
        list_shares: (counts.rebuild_s / wall, counts.patch_s / wall),
    })
}

/// The full steps' `wall` seconds over the bare kernel's time for the
/// steps' `cell_evaluations` (each force evaluation times the cells it
/// covered): the kernel's time per cell evaluation, `kernel_per_cell`,
/// times them. A colony that grows while it is timed (an adaptive
/// stepper's) is weighed by the cells each evaluation covered, so a
/// fixed count gives `wall / evaluations / kernel_s`.
pub fn full_over_kernel(wall: f64, kernel_per_cell: f64, cell_evaluations: f64) -> f64 {
    wall / (kernel_per_cell * cell_evaluations.max(1.0))
}

/// Bare force-kernel evaluations and steps alternate in blocks of this
/// many.
pub const KERNEL_BLOCK: u64 = 8;

/// The bare force kernel's time, summed over blocks of evaluations timed
/// between blocks of steps: the run's neighbour list, as the last step
/// left it, evaluated over and over on the run's threads, each after
/// emptying the caches with the evictor if given (not timed).
#[derive(Default)]
struct KernelTimer {
    /// Seconds spent in the evaluations.
    spent: f64,
    /// Evaluations timed.
    evaluations: u64,
    /// Evaluations times the cells each covered.
    cell_evaluations: f64,
    out: crate::mechanics::ContactForces,
}

impl KernelTimer {
    /// Time `evaluations` more on `world`'s list as it is now.
    fn time(&mut self, world: &World, evaluations: u64, mut evictor: Option<&mut Evictor>) {
        let law = world.resource::<crate::engine::Law>().0;
        let list = world.resource::<crate::neighbour_list::NeighbourList>();
        let cells = world.resource::<crate::neighbours::CellState>().len();
        let pool = world.resource::<crate::engine::Workers>().pool.as_ref();
        if self.evaluations == 0 {
            // Sizes the buffers.
            list.evaluate(&law, pool, &mut self.out);
        }
        for _ in 0..evaluations {
            if let Some(e) = evictor.as_deref_mut() {
                e.run(pool);
            }
            let one = Instant::now();
            list.evaluate(&law, pool, &mut self.out);
            self.spent += one.elapsed().as_secs_f64();
            std::hint::black_box(&self.out);
        }
        self.evaluations += evaluations;
        self.cell_evaluations += (evaluations * cells as u64) as f64;
    }

    /// Seconds per cell evaluation.
    fn per_cell(&self) -> f64 {
        self.spent / self.cell_evaluations.max(1.0)
    }
}

/// Steps on one thread timed in blocks between a row's own on more
/// threads: the row's colony stepped on, with the world's [`Workers`]
/// swapped for one thread's for the block (a run's results do not depend on
/// its threads, so the row's steps go on from where these left the
/// colony). Everything the row reports but the speed-up leaves these steps
/// out: the stage times are put back after each block, and the rebuilds,
/// relists, reorders and simulated time they took are subtracted.
///
/// [`Workers`]: crate::engine::Workers
#[derive(Default)]
struct OneThread {
    /// Wall seconds of the steps.
    wall: f64,
    /// Their cells summed over the steps.
    cell_steps: u64,
    /// Simulated time they advanced.
    time: f64,
    /// The list's rebuilds and relists and the cells' reorders they took.
    counts: Counts,
    /// The bare kernel on one thread, timed after each block of steps.
    kernel: KernelTimer,
}

impl OneThread {
    /// Time `steps` more steps on one thread, then as many bare kernel
    /// evaluations.
    fn time(&mut self, world: &mut World, steps: u64, mut evictor: Option<&mut Evictor>) {
        use crate::engine::Workers;
        let mut workers = Workers::new(1);
        std::mem::swap(&mut *world.resource_mut::<Workers>(), &mut workers);
        let times = world.resource::<StageTimes>().clone();
        let t = world.resource::<SimClock>().t;
        let before = Counts::of(world);
        for _ in 0..steps {
            if world.resource::<crate::growth::SimFailure>().0.is_some() {
                break;
            }
            self.cell_steps += world.resource::<CellCount>().0 as u64;
            if let Some(e) = evictor.as_deref_mut() {
                e.run(None);
            }
            let step = Instant::now();
            world.run_schedule(SimStep);
            self.wall += step.elapsed().as_secs_f64();
        }
        self.counts = self.counts.plus(Counts::of(world).since(before));
        self.time += world.resource::<SimClock>().t - t;
        self.kernel.time(world, steps, evictor);
        *world.resource_mut::<StageTimes>() = times;
        std::mem::swap(&mut *world.resource_mut::<Workers>(), &mut workers);
    }
}

/// The neighbour list's rebuilds and cells listed again, and the reorders
/// of the cells in the ECS tables: running totals, or those of some steps.
#[derive(Clone, Copy, Default)]
struct Counts {
    rebuilds: u64,
    relisted: u64,
    reorders: u64,
    /// Wall seconds of the list's rebuilds, and of its patches.
    rebuild_s: f64,
    patch_s: f64,
}

impl Counts {
    /// `world`'s totals so far.
    fn of(world: &World) -> Self {
        let list = world.resource::<crate::neighbour_list::NeighbourList>();
        Self {
            rebuilds: list.rebuilds,
            relisted: list.relisted,
            reorders: world.resource::<crate::order::CellOrder>().reorders,
            rebuild_s: list.rebuild_seconds,
            patch_s: list.patch_seconds,
        }
    }

    /// These less `earlier`'s.
    fn since(self, earlier: Self) -> Self {
        Self {
            rebuilds: self.rebuilds - earlier.rebuilds,
            relisted: self.relisted - earlier.relisted,
            reorders: self.reorders - earlier.reorders,
            rebuild_s: self.rebuild_s - earlier.rebuild_s,
            patch_s: self.patch_s - earlier.patch_s,
        }
    }

    /// These and `more`.
    fn plus(self, more: Self) -> Self {
        Self {
            rebuilds: self.rebuilds + more.rebuilds,
            relisted: self.relisted + more.relisted,
            reorders: self.reorders + more.reorders,
            rebuild_s: self.rebuild_s + more.rebuild_s,
            patch_s: self.patch_s + more.patch_s,
        }
    }
}

/// What the caches hold when a timed step (or bare kernel evaluation)
/// starts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Caches {
    /// What the step before left there, as in a run.
    Warm,
    /// Nothing of the colony's: every thread has just read and written a
    /// buffer of twice the last-level cache (not timed), so the step reads
    /// its data from memory at any colony size. Timed so, the cost per
    /// cell-step against N shows the work's growth without the small
    /// colonies' advantage of fitting in cache.
    Cold,
}

impl Caches {
    /// Name in the table and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Caches::Warm => "warm",
            Caches::Cold => "cold",
        }
    }
}

/// Empties the caches of every thread of a run: one buffer per thread of
/// twice the last-level cache ([`last_level_cache_bytes`]), each read and
/// written in full by its thread.
struct Evictor {
    buffers: Vec<std::sync::Mutex<Vec<u64>>>,
    round: u64,
}

impl Evictor {
    fn new(threads: usize) -> Self {
        Self::with_words(threads, 2 * last_level_cache_bytes() / 8)
    }

    fn with_words(threads: usize, words: usize) -> Self {
        Self {
            buffers: (0..threads.max(1))
                .map(|_| std::sync::Mutex::new(vec![0u64; words]))
                .collect(),
            round: 0,
        }
    }

    /// Every thread of `pool` (the calling thread alone without one) reads
    /// and writes its buffer. A read-modify-write, not a fill: a large
    /// `memset` may bypass the caches.
    fn run(&mut self, pool: Option<&crate::parallel::Team>) {
        use std::sync::atomic::{AtomicBool, Ordering};
        self.round += 1;
        let round = self.round;
        let buffers = &self.buffers;
        let touch = |k: usize| {
            let mut buffer = buffers[k].lock().unwrap_or_else(|e| e.into_inner());
            for (i, x) in buffer.iter_mut().enumerate() {
                *x = x.wrapping_add(round ^ i as u64);
            }
            std::hint::black_box(&buffer[..]);
        };
        let Some(team) = pool.filter(|t| t.threads() > 1) else {
            return touch(0);
        };
        // The pass stays open to workers while the caller is inside it
        // (see `Team::run`): the caller waits there until every worker has
        // joined and done its part (for at most a few seconds: a team busy
        // elsewhere runs the pass on the caller alone).
        let threads = team.threads().min(buffers.len());
        let done: Vec<AtomicBool> = (0..threads).map(|_| AtomicBool::new(false)).collect();
        team.run(threads - 1, &|k| {
            if k >= threads {
                return;
            }
            touch(k);
            done[k].store(true, Ordering::Release);
            if k == 0 {
                let start = Instant::now();
                while !done.iter().all(|d| d.load(Ordering::Acquire))
                    && start.elapsed().as_secs() < 5
                {
                    std::thread::yield_now();
                }
            }
        });
    }
}

/// Size in bytes of the largest cache `/sys` reports for CPU 0 (Linux), or
/// 32 MiB where it reports none.
fn last_level_cache_bytes() -> usize {
    let dir = std::path::Path::new("/sys/devices/system/cpu/cpu0/cache");
    std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|entry| std::fs::read_to_string(entry.path().join("size")).ok())
        .filter_map(|text| cache_size(&text))
        .max()
        .unwrap_or(32 << 20)
}

/// A cache size as `/sys` writes it (`48K`, `32768K`, `1M`), in bytes.
fn cache_size(text: &str) -> Option<usize> {
    let text = text.trim();
    let (digits, unit) = text.split_at(text.find(|c: char| !c.is_ascii_digit())?);
    let scale = match unit {
        "K" => 1 << 10,
        "M" => 1 << 20,
        "G" => 1 << 30,
        _ => return None,
    };
    digits.parse::<usize>().ok()?.checked_mul(scale)
}

/// Header of the benchmark table.
pub const BENCH_HEADER: &str = "stepper,evaluations_per_step,cells,threads,steps,wall_s,cell_steps_per_s,grid,forces,integrate,divide,measure,frame_s,near_per_cell,listed_per_cell,contacts_per_cell,mean_overlap,max_overlap,rebuilds,kernel_s,full_over_kernel,mean_dt,relisted,cell_order,reorders,caches,cells_start,speedup,kernel_speedup,rebuild_share,patch_share";

impl BenchRow {
    /// The row as CSV.
    pub fn csv(&self) -> String {
        let s = self.stages;
        format!(
            "{},{:.2},{},{},{},{:.3},{:.4e},{:.3},{:.3},{:.3},{:.3},{:.3},{:.4},{:.2},{:.2},{:.2},{:.4},{:.4},{},{:.4e},{:.3},{:.4e},{},{},{},{},{},{},{},{:.4},{:.4}",
            self.stepper,
            self.evaluations_per_step,
            self.cells,
            self.threads,
            self.steps,
            self.wall_s,
            self.cell_steps_per_s,
            s[0],
            s[1],
            s[2],
            s[3],
            s[4],
            self.frame_s,
            self.near_per_cell,
            self.listed_per_cell,
            self.contacts_per_cell,
            self.overlap.0,
            self.overlap.1,
            self.rebuilds,
            self.kernel_s,
            self.full_over_kernel,
            self.mean_dt,
            self.relisted,
            self.cell_order,
            self.reorders,
            self.caches,
            self.cells_start,
            self.speedup.map_or(String::new(), |x| format!("{x:.3}")),
            self.kernel_speedup
                .map_or(String::new(), |x| format!("{x:.3}")),
            self.list_shares.0,
            self.list_shares.1
        )
    }
}

#[cfg(test)]
mod tests {
    use super::{Evictor, cache_size, full_over_kernel};
    use crate::parallel::Team;

    /// The kernel's time scales with the cells each evaluation covered:
    /// with a fixed colony the ratio is the full step's time per
    /// evaluation over the kernel's; for steps on half the cells the
    /// kernel was timed on (an adaptive stepper's colony, grown while
    /// timed) it reads the same, where the time per evaluation over the
    /// kernel's at the larger size would read half.
    #[test]
    fn full_over_kernel_weighs_the_kernel_by_the_cells_evaluated() {
        // 10 evaluations of 1,000 cells in 0.013 s, the kernel 1 ms on them.
        let fixed = full_over_kernel(0.013, 1e-3 / 1000.0, 10.0 * 1000.0);
        assert!((fixed - 1.3).abs() < 1e-12, "{fixed}");
        // The same wall time, the kernel timed on 2,000 cells (2 ms, once
        // the colony had grown), the evaluations over 1,000 cells.
        let grown = full_over_kernel(0.013, 2e-3 / 2000.0, 10.0 * 1000.0);
        assert!((grown - 1.3).abs() < 1e-12, "{grown}");
        // Per evaluation at the end's size it would have read 0.65.
        assert!((0.013_f64 / 10.0 / 2e-3 - 0.65).abs() < 1e-12);
    }

    /// The benchmark grows its colonies with the write-back deferred, as a
    /// run does: the cells it saves are those of a world written back
    /// after every step, bit for bit.
    #[test]
    fn colonies_grown_with_the_write_back_deferred_are_the_same() {
        let grow = |defer| {
            let (colonies, deferred) =
                super::grow_colonies_with(&[60, 150], 2, defer, |_| {}).unwrap();
            let bits = colonies.iter().map(|c| match c {
                super::Colony::Saved(cells) => cells
                    .iter()
                    .map(|&(x, y, th, l, p)| {
                        (x.to_bits(), y.to_bits(), th.to_bits(), l.to_bits(), p)
                    })
                    .collect::<Vec<_>>(),
                super::Colony::Snapshot(_) => unreachable!("grown colonies are saved cells"),
            });
            (bits.collect::<Vec<_>>(), deferred)
        };
        let ((deferred, steps), (immediate, none)) = (grow(true), grow(false));
        // Some steps' write-back waited (else this compares nothing).
        assert!(steps > 0 && none == 0, "{steps} {none}");
        assert!(deferred[1].len() >= 150);
        assert_eq!(deferred, immediate);
    }

    #[test]
    fn cache_sizes_read_as_sys_writes_them() {
        assert_eq!(cache_size("48K\n"), Some(48 << 10));
        assert_eq!(cache_size("32768K"), Some(32 << 20));
        assert_eq!(cache_size("1M"), Some(1 << 20));
        assert_eq!(cache_size("2G"), Some(2 << 30));
        for bad in ["", "K", "32", "32KB", "-1K", "99999999999999999999K"] {
            assert_eq!(cache_size(bad), None, "{bad:?}");
        }
    }

    #[test]
    fn the_evictor_has_every_thread_write_its_whole_buffer() {
        let words = 1 << 12;
        for threads in [1, 2, 3] {
            let team = Team::new(threads);
            let mut e = Evictor::with_words(threads, words);
            for round in 1..=20u64 {
                e.run((threads > 1).then_some(&team));
                // Round r adds r ^ i to word i: after rounds 1..=r each word
                // holds the sum, whichever thread wrote it.
                for (k, b) in e.buffers.iter().enumerate() {
                    let b = b.lock().unwrap();
                    for i in [0, 1, words / 2, words - 1] {
                        let want = (1..=round).fold(0u64, |s, r| s.wrapping_add(r ^ i as u64));
                        assert_eq!(b[i], want, "{threads} threads, buffer {k}, round {round}");
                    }
                }
            }
        }
    }
}
