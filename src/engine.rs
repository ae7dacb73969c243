//! The simulation pipeline: schedules, system sets, the engine's resources
//! and systems, and [`SimulationPlugin`] that wires them together.
//!
//! One step of [`SimStep`] runs, in this order (declared once, in
//! [`SimulationPlugin`]):
//! [`RebuildNeighbours`](SimulationSystems::RebuildNeighbours) →
//! [`ContactForces`](SimulationSystems::ContactForces) →
//! [`Integrate`](SimulationSystems::Integrate) →
//! [`Divide`](SimulationSystems::Divide) →
//! [`Measure`](SimulationSystems::Measure).
//! The measure stage runs the [`Observe`] schedule at output frames only.

use crate::components::{GrowthRate, Length, Orientation, Population, Position};
use crate::growth::{SimClock, SimFailure, divide_cells};
use crate::integrate::{ActiveStepper, Dynamics, MethodKind};
use crate::mechanics::pool_for;
use crate::mechanics::{ContactForces, ContactLaw};
use crate::neighbour_list::NeighbourList;
use crate::neighbours::{CellSlicesMut, CellState};
use crate::parallel::{PASS_CHUNK, Team, map_items};
use crate::params::Physics;
use bevy_app::{App, Plugin};
use bevy_ecs::change_detection::{ContiguousMut, Tick};
use bevy_ecs::prelude::*;
use bevy_ecs::schedule::IntoScheduleConfigs;
use bevy_ecs::schedule::{LogLevel, ScheduleBuildSettings, ScheduleLabel, SingleThreadedExecutor};
use bevy_ecs::system::ScheduleSystem;
use bevy_ecs::system::SystemChangeTick;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// One simulation step.
#[derive(ScheduleLabel, Debug, Clone, PartialEq, Eq, Hash)]
pub struct SimStep;

/// One output frame: measurements and writing. Run by the measure stage when a frame is due.
#[derive(ScheduleLabel, Debug, Clone, PartialEq, Eq, Hash)]
pub struct Observe;

/// The stages of a step, in order.
#[derive(SystemSet, Debug, Clone, PartialEq, Eq, Hash)]
pub enum SimulationSystems {
    /// Pack the cells and refresh the neighbour list (rebuilt from a fresh
    /// grid when cells divided or moved more than half its skin).
    RebuildNeighbours,
    /// Evaluate the contact forces and torques.
    ContactForces,
    /// Advance positions, angles and lengths by one step.
    Integrate,
    /// Divide cells that reached their division length.
    Divide,
    /// Check the stop condition and run [`Observe`] at output frames.
    Measure,
}

/// The stages of an output frame, in order.
#[derive(SystemSet, Debug, Clone, PartialEq, Eq, Hash)]
pub enum ObserveSystems {
    /// Pack the frame's cells and start the frame's record.
    Begin,
    /// Compute measurements into the frame's record.
    Compute,
    /// Write the record, snapshots and lineage.
    Write,
}

/// One measurement's place in the order of [`ObserveSystems::Compute`]:
/// measurements write their columns in slot order (slot 0 is the core
/// observables), so the columns of `observables.csv` come in a fixed order.
#[derive(SystemSet, Debug, Clone, PartialEq, Eq, Hash)]
pub struct MeasurementSlot(pub u32);

/// How many measurement slots are in use.
#[derive(Resource, Default, Debug, Clone, Copy)]
struct MeasurementSlots(u32);

/// Add `system` as a measurement of each output frame: it runs in
/// [`ObserveSystems::Compute`] after every measurement added before it, and
/// may read [`FrameCells`] and push columns into
/// [`crate::output::FrameRecord`].
pub fn add_measurement<M>(app: &mut App, system: impl IntoScheduleConfigs<ScheduleSystem, M>) {
    let world = app.world_mut();
    let slot = world
        .get_resource_or_insert_with(MeasurementSlots::default)
        .0;
    world.resource_mut::<MeasurementSlots>().0 = slot + 1;
    let set = MeasurementSlot(slot);
    if slot > 0 {
        app.configure_sets(Observe, set.clone().after(MeasurementSlot(slot - 1)));
    }
    app.configure_sets(Observe, set.clone().in_set(ObserveSystems::Compute));
    app.add_systems(Observe, system.in_set(set));
}

/// Worker threads for the force kernel.
#[derive(Resource)]
pub struct Workers {
    /// The pool; `None` when running on one thread.
    pub pool: Option<Team>,
    /// Total threads, the calling thread included.
    pub threads: usize,
}

impl Workers {
    /// Workers for `threads` threads in total (the calling thread helps, so the pool has one fewer).
    pub fn new(threads: usize) -> Self {
        let threads = threads.max(1);
        let pool = (threads > 1).then(|| Team::new(threads));
        Self { pool, threads }
    }
}

/// The run's per-step stability limits, as a resource.
#[derive(Resource, Clone, Copy, Debug, Default)]
pub struct StepGuard(pub crate::scenario::GuardSpec);

/// The contact law of the run, as a resource.
#[derive(Resource, Clone, Copy, Debug)]
pub struct Law(pub ContactLaw);

/// Wall time spent in each stage since the last frame.
#[derive(Resource, Default, Clone, Debug)]
pub struct StageTimes {
    /// Packing and the neighbour list (its check, and its rebuild when due).
    pub grid: Duration,
    /// Force kernel.
    pub forces: Duration,
    /// Integration and write-back.
    pub integrate: Duration,
    /// Division.
    pub divide: Duration,
    /// Measurement and output.
    pub measure: Duration,
    /// Steps since the last frame.
    pub steps: u64,
    /// Cell-steps since the last frame.
    pub cell_steps: u64,
    /// Force evaluations since the last frame.
    pub evaluations: u64,
    /// Rejected trial steps since the last frame (adaptive steppers).
    pub rejected: u64,
    /// Steps since the last frame by what set their length.
    pub limits: StepCounts,
}

/// Steps by what set their length ([`crate::integrate::StepLimit`]). As a
/// resource, the run's since it started, for its closing summary
/// ([`SimClock::step`] counts them all); [`StageTimes::limits`] holds a
/// frame's, for `timing.csv`.
#[derive(Resource, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StepCounts {
    /// Steps shortened to land on a frame or a division.
    pub landed: u64,
    /// Steps sized by the step guard.
    pub guard_limited: u64,
}

impl StepCounts {
    /// Count a step that `limit` set.
    pub fn count(&mut self, limit: crate::integrate::StepLimit) {
        match limit {
            crate::integrate::StepLimit::Landed => self.landed += 1,
            crate::integrate::StepLimit::Guard => self.guard_limited += 1,
            crate::integrate::StepLimit::Method => {}
        }
    }
}

/// When to stop.
#[derive(Resource, Clone, Copy, Debug, Default, PartialEq)]
pub struct StopRule {
    /// Stop once the colony has at least this many cells.
    pub cells: Option<usize>,
    /// Stop once `t` (time units) reaches this.
    pub time: Option<f64>,
}

/// Output frame timing.
#[derive(Resource, Clone, Copy, Debug, PartialEq)]
pub struct FrameClock {
    /// Time between frames, in time units.
    pub interval: f64,
    /// Index of the next frame to write.
    pub next: u64,
    /// A snapshot is written every this many frames (0: only the last frame).
    pub snapshot_every: u64,
}

impl FrameClock {
    /// Time of frame `k`.
    pub fn time_of(&self, k: u64) -> f64 {
        k as f64 * self.interval
    }
}

/// Run state as the runner sees it.
#[derive(Resource, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum RunStatus {
    /// Keep stepping.
    #[default]
    Running,
    /// The stop condition was reached (the last frame has been written).
    Finished,
    /// Interrupted by the user (the last frame has been written).
    Interrupted,
}

/// Set from a signal handler to ask the run to stop after the current step.
#[derive(Resource, Clone, Default, Debug)]
pub struct InterruptFlag(pub Arc<AtomicBool>);

/// What the current frame is.
#[derive(Resource, Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameInfo {
    /// Frame index (0-based).
    pub index: u64,
    /// Whether this frame writes a snapshot.
    pub snapshot: bool,
    /// Whether this is the run's last frame.
    pub last: bool,
}

/// The frame's cells, packed, with what every measurement of the frame
/// uses. (The grid that finds the contacts lives only for that search: at
/// 10⁵ cells it is 7.6 MB, which the periphery's triangulation can use.)
#[derive(Resource, Default)]
pub struct FrameCells {
    /// Packed cells in ECS order.
    pub state: CellState,
    /// Counts, area, centre of mass and radius.
    pub shape: crate::measure::ColonyShape,
    /// Contacting pairs and overlaps.
    pub contacts: crate::measure::Contacts,
}

/// Number of cells after the current step's divisions.
#[derive(Resource, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CellCount(pub usize);

/// The components the neighbour stage packs, as a query (with the ticks
/// of the last change of each position, angle and length).
pub type PackQuery<'w, 's> = Query<
    'w,
    's,
    (
        Entity,
        Ref<'static, Position>,
        Ref<'static, Orientation>,
        Ref<'static, Length>,
        Option<&'static GrowthRate>,
        &'static Population,
    ),
>;

/// One table's cells as [`PackQuery`] reads them, a slice per component.
pub(crate) struct PackTable<'a> {
    /// The cells.
    pub entity: &'a [Entity],
    pos: &'a [Position],
    theta: &'a [Orientation],
    len: &'a [Length],
    rate: Option<&'a [GrowthRate]>,
    pop: &'a [Population],
    /// When each cell's position, angle and length last changed.
    changed: [&'a [Tick]; 3],
}

/// The tables of `cells`, in [`in_packed_order`].
pub(crate) fn pack_tables<'a>(cells: &'a PackQuery) -> Vec<PackTable<'a>> {
    let tables = (cells.contiguous_iter())
        .expect("the packed components are stored in tables")
        .map(|(entity, pos, theta, len, rate, pop)| PackTable {
            entity,
            changed: [
                pos.changed_ticks_slice(),
                theta.changed_ticks_slice(),
                len.changed_ticks_slice(),
            ],
            pos: pos.into_inner(),
            theta: theta.into_inner(),
            len: len.into_inner(),
            rate,
            pop,
        });
    in_packed_order(tables, |t| t.rate.is_some())
}

/// The change tick at which [`integrate_cells`] last wrote the stepped
/// positions, angles and lengths back to the cells (`None` before the
/// first write, and from the moment a step changes the packed state until
/// it writes it back). A cell whose three change ticks are still this one
/// holds what the packed state holds for it, so the next packing copies
/// only the others ([`pack_cells`]).
#[derive(Resource, Clone, Copy, Debug, Default)]
pub struct WrittenBack(pub Option<Tick>);

/// Whether a step writes the stepped cells back to their components at
/// once, or leaves them in the packed state until something reads the
/// components. Off by default: a world driven step by step through
/// [`SimStep`] has current components after every step. A run and the
/// benchmark turn it on with [`defer_write_back`] when the step schedule
/// holds the engine's systems only; then a step writes nothing to the
/// components, for up to [`MAX_DEFERRED_STEPS`] steps in a row, and
/// while they are behind, a step's packing reads nothing from them. They
/// are brought up to date ([`sync_cells`]) before
/// every output frame (the first system of [`Observe`]), before a
/// division (the division stage), and before the cells are put in the
/// list's order ([`crate::order`]); code that drives the world itself
/// runs [`sync_cells`] before it reads or writes a cell between steps (a
/// write made while they are behind is not seen). The packed state and
/// its arithmetic are the same either way, so a run's output is the same
/// bytes.
#[derive(Resource, Clone, Copy, Debug, Default)]
pub struct WriteBackPolicy {
    /// Steps may leave the write-back to the next reader.
    pub defer: bool,
    /// The components are behind the packed state now.
    pub behind: bool,
    /// Steps whose write-back waited, so far.
    pub deferred: u64,
    /// Steps since the last write-back (at most [`MAX_DEFERRED_STEPS`]).
    since: u32,
    /// While the components are behind: no cell reaches its division
    /// length before this time (`sync_for_divisions`).
    due_after: f64,
    /// The clock of the components' state: set at the start of each
    /// step that finds them current.
    written_at: SimClock,
}

impl WriteBackPolicy {
    /// The components were just written back.
    fn caught_up(&mut self) {
        self.behind = false;
        self.since = 0;
        self.due_after = f64::NEG_INFINITY;
    }
}

/// Most steps in a row whose write-back waits: when a step fails, the
/// run ends with the cells as the last written-back step left them, so
/// this bounds the steps its output may lack.
pub const MAX_DEFERRED_STEPS: u32 = 16;

/// The number of systems [`SimulationPlugin`] puts in [`SimStep`], recorded
/// when it builds, for [`defer_write_back`].
#[derive(Resource, Clone, Copy, Debug)]
struct EngineStepSystems(usize);

/// Let steps leave the write-back to the next reader
/// ([`WriteBackPolicy`]) if the step schedule holds only the engine's own
/// systems; returns whether it does. A system added to [`SimStep`] (a
/// plugin's that moves cells between steps, say) may read or write the
/// components at any step, so with one the write-back stays immediate.
/// Call it once the app is built, before the first step.
pub fn defer_write_back(app: &mut App) -> bool {
    let engine = app.world().get_resource::<EngineStepSystems>().map(|e| e.0);
    let now = app.get_schedule(SimStep).map(Schedule::systems_len);
    let alone = engine.is_some() && engine == now;
    app.world_mut().resource_mut::<WriteBackPolicy>().defer = alone;
    alone
}

/// Bring the cells' positions, angles and lengths up to the packed state
/// when a step left them behind ([`WriteBackPolicy`]); otherwise nothing.
/// Call it (`world.run_system_cached(sync_cells)`) before reading the
/// components of a world stepped with the write-back deferred.
pub fn sync_cells(
    mut cells: WriteBackQuery,
    state: Res<CellState>,
    (workers, failure): (Res<Workers>, Res<SimFailure>),
    (mut policy, mut written): (ResMut<WriteBackPolicy>, ResMut<WrittenBack>),
    tick: SystemChangeTick,
) {
    // A failed step's state is never written back ([`fail`]).
    if !policy.behind || failure.0.is_some() {
        return;
    }
    write_back(&mut cells, &state, workers.pool.as_ref());
    written.0 = Some(tick.this_run());
    policy.caught_up();
}

/// [`sync_cells`] when a cell is due to divide: [`divide_cells`] reads the
/// components. Growth only lengthens a cell, so when none is due in the
/// packed state, none is due and the components may stay behind (and
/// [`divide_cells`] has nothing to do). Lengths grow at constant rates, so
/// a scan that finds none due also finds how long none can be
/// ([`WriteBackPolicy`]'s `due_after`), and the steps until then scan
/// nothing. The cells without a growth rate, first in the packed order,
/// never divide.
fn sync_for_divisions(
    (cells, growing): (
        WriteBackQuery,
        Query<(), With<crate::components::GrowthRate>>,
    ),
    state: Res<CellState>,
    (workers, clock, failure): (Res<Workers>, Res<SimClock>, Res<SimFailure>),
    populations: Res<crate::params::Populations>,
    (mut policy, written): (ResMut<WriteBackPolicy>, ResMut<WrittenBack>),
    tick: SystemChangeTick,
) {
    if !policy.behind || failure.0.is_some() || clock.t < policy.due_after {
        return;
    }
    let n = state.len();
    let first = n.saturating_sub(growing.iter().len());
    let starts = (first..n).step_by(PASS_CHUNK);
    // The least time until a cell reaches its division length, short by a
    // margin (a billionth of the length) far above the rounding of the
    // lengths' sums over the steps it covers; 0 for a cell due now (at any
    // rate), infinite for one that does not grow.
    let slack = map_items(pool_for(workers.pool.as_ref(), n), starts, |lo| {
        let mut slack = f64::INFINITY;
        for i in lo..(lo + PASS_CHUNK).min(n) {
            let (len, rate) = (state.len[i], state.rate[i]);
            let due = populations.get(state.pop[i]).division_length * (1.0 - 1e-9);
            if len >= due {
                slack = 0.0;
            } else if rate > 0.0 {
                slack = slack.min((due - len) / rate);
            }
        }
        slack
    });
    let slack = slack.into_iter().fold(f64::INFINITY, f64::min);
    if slack > 0.0 {
        policy.due_after = clock.t + slack;
    } else {
        sync_cells(cells, state, (workers, failure), (policy, written), tick);
    }
}

/// `tables` (in ECS query order) in the packed order: those without a growth rate (passive
/// cells) first, then the growing ones, each group in ECS query order.
/// Daughters are spawned at the end of their mother's table, so with one
/// table of growing cells (every shipped scenario) they come after every
/// packed cell, as the neighbour list's division patch needs
/// ([`NeighbourList::note_divisions`]). `grows` says whether a table's
/// cells have a growth rate.
pub fn in_packed_order<T>(
    tables: impl IntoIterator<Item = T>,
    grows: impl Fn(&T) -> bool,
) -> Vec<T> {
    let mut tables: Vec<T> = tables.into_iter().collect();
    // A stable sort: each group stays in ECS query order.
    tables.sort_by_key(|t| grows(t));
    tables
}

/// Most cells whose values [`pack_cells`] reports as changed; with more it
/// reports only that something changed.
pub const MAX_CHANGED: usize = 64;

/// Pack every cell into `state`, table by table in [`in_packed_order`]
/// (each table in row order), each cut into ranges of [`PASS_CHUNK`]
/// cells that `pool`'s threads copy (from 512 cells, see [`pool_for`]).
/// With `compare`, and when the cells that were in `state` are still its
/// first ones (the same entities, in order; others may follow), returns
/// the packed indices of those whose position, angle or length changed
/// (bit for bit), in order, up to [`MAX_CHANGED`]; otherwise `None`.
///
/// With `written` ([`WrittenBack`]: `state` is what was last written back
/// to the cells, at that tick), a cell still in its place whose position,
/// angle and length have not changed since (their change ticks are
/// `written`) is not read: `state` holds its values already. This is
/// Bevy's change detection: a system that writes a cell's position,
/// angle or length bypassing it (`bypass_change_detection`) is not seen.
pub fn pack_cells(
    cells: &PackQuery,
    state: &mut CellState,
    pool: Option<&Team>,
    compare: bool,
    written: Option<Tick>,
) -> Option<Vec<usize>> {
    let tables = pack_tables(cells);
    let n = tables.iter().map(|t| t.entity.len()).sum();
    let old = state.len();
    let compare = compare && old <= n;
    state.resize(n);
    let mut rest = state.slices_mut();
    let mut items = Vec::new();
    let mut at = 0;
    for table in &tables {
        let (mut here, tail) = rest.split_at(table.entity.len());
        rest = tail;
        let mut from = 0;
        while !here.is_empty() {
            let size = PASS_CHUNK.min(here.len());
            let (piece, tail) = here.split_at(size);
            here = tail;
            items.push((piece, table, from, at));
            from += PASS_CHUNK;
            at += size;
        }
    }
    let changed = map_items(pool_for(pool, n), items, |(mut to, table, from, at)| {
        // The part of this range that held cells before.
        let kept = to.len().min(old.saturating_sub(at));
        let same =
            crate::neighbours::same_entities(&to.entity[..kept], &table.entity[from..from + kept]);
        match written {
            Some(tick) if same => pack_written(&mut to, table, from, kept, at, tick, compare),
            _ => pack_range(&mut to, table, from, kept, at, compare && same),
        }
    });
    if !compare {
        return None;
    }
    let mut all = Vec::new();
    for c in changed {
        all.extend(c?);
        if all.len() > MAX_CHANGED {
            return None;
        }
    }
    Some(all)
}

/// For [`pack_cells`]: copy the cells of `table` from row `from` into
/// range `to` (packed from `at`); with `compare` (the first `kept` are
/// the same entities as before), first the packed indices of those of
/// them whose values differ, bit for bit ([`changed_cells`]).
fn pack_range(
    to: &mut CellSlicesMut<'_>,
    table: &PackTable,
    from: usize,
    kept: usize,
    at: usize,
    compare: bool,
) -> Option<Vec<usize>> {
    let changed = compare
        .then(|| changed_cells(to, table, from, 0..kept, at))
        .flatten();
    copy_cells(to, table, from, 0..to.len());
    copy_rates(to, table, from..from + to.len());
    changed
}

/// [`pack_range`] for a range whose first `kept` cells are the same
/// entities as when `state` was written back at `tick`: of those, only the
/// cells changed since (by their change ticks) are compared and copied,
/// and the cells after `kept` (new ones) copied. The growth rates and
/// populations are copied in full (no stage writes them each step).
fn pack_written(
    to: &mut CellSlicesMut<'_>,
    table: &PackTable,
    from: usize,
    kept: usize,
    at: usize,
    tick: Tick,
    compare: bool,
) -> Option<Vec<usize>> {
    let [pos_t, theta_t, len_t] = table.changed.map(|t| &t[from..from + kept]);
    let dirty = |k: usize| (pos_t[k] != tick) | (theta_t[k] != tick) | (len_t[k] != tick);
    // One branch-free pass over the ticks; nearly always none changed.
    let mut any = false;
    for k in 0..kept {
        any |= dirty(k);
    }
    let dirty_cells = || (0..kept).filter(|&k| dirty(k));
    let mut changed = compare.then(Vec::new);
    if any {
        if compare {
            changed = changed_cells(to, table, from, dirty_cells(), at);
        }
        for k in dirty_cells() {
            copy_cells(to, table, from, k..k + 1);
        }
    }
    // The cells after `kept` are new to `state`.
    copy_cells(to, table, from, kept..to.len());
    copy_rates(to, table, from..from + to.len());
    changed
}

/// Copy the entities, positions, angles and lengths of the cells `cells`
/// of range `to` (indices into it) from `table`'s rows from `from`.
fn copy_cells(
    to: &mut CellSlicesMut<'_>,
    table: &PackTable,
    from: usize,
    cells: std::ops::Range<usize>,
) {
    let rows = from + cells.start..from + cells.end;
    to.entity[cells.clone()].copy_from_slice(&table.entity[rows.clone()]);
    for (x, p) in to.pos[cells.clone()]
        .iter_mut()
        .zip(&table.pos[rows.clone()])
    {
        *x = p.0;
    }
    for (x, o) in to.theta[cells.clone()]
        .iter_mut()
        .zip(&table.theta[rows.clone()])
    {
        *x = o.0;
    }
    for (x, l) in to.len[cells].iter_mut().zip(&table.len[rows]) {
        *x = l.0;
    }
}

/// Copy the growth rates (0 for a table without them) and populations of
/// `table`'s rows `range` into `to`.
fn copy_rates(to: &mut CellSlicesMut<'_>, table: &PackTable, range: std::ops::Range<usize>) {
    match table.rate {
        Some(rate) => {
            for (x, g) in to.rate.iter_mut().zip(&rate[range.clone()]) {
                *x = g.0;
            }
        }
        None => to.rate.fill(0.0),
    }
    for (x, p) in to.pop.iter_mut().zip(&table.pop[range]) {
        *x = p.0;
    }
}

/// For [`pack_cells`]: the packed indices (from `at`) of the cells `cells`
/// of range `to` (indices into it, in order, the same entities as the
/// table's rows from `from`) whose position, angle or length differ from
/// the table's, bit for bit; `None` when more than [`MAX_CHANGED`] cells do.
fn changed_cells(
    to: &CellSlicesMut<'_>,
    table: &PackTable,
    from: usize,
    cells: impl IntoIterator<Item = usize>,
    at: usize,
) -> Option<Vec<usize>> {
    let same_bits = |a: f64, b: f64| a.to_bits() == b.to_bits();
    let mut changed = Vec::new();
    for k in cells {
        let (p, q) = (to.pos[k], table.pos[from + k].0);
        let same = same_bits(p.x, q.x)
            && same_bits(p.y, q.y)
            && same_bits(to.theta[k], table.theta[from + k].0)
            && same_bits(to.len[k], table.len[from + k].0);
        if !same {
            changed.push(at + k);
            if changed.len() > MAX_CHANGED {
                return None;
            }
        }
    }
    Some(changed)
}

/// The first cell whose position, angle or length is not finite, found in
/// ranges of [`PASS_CHUNK`] cells on `pool`'s threads.
fn first_non_finite(state: &CellState, pool: Option<&Team>) -> Option<usize> {
    let n = state.len();
    let starts = (0..n).step_by(PASS_CHUNK);
    map_items(pool_for(pool, n), starts, |lo| {
        let hi = (lo + PASS_CHUNK).min(n);
        if !state.any_non_finite(lo..hi) {
            return None;
        }
        (lo..hi).find(|&i| !state.is_finite_at(i))
    })
    .into_iter()
    .flatten()
    .next()
}

/// Forces carried from one step to the next ("first same as last"). When a
/// stepper's last evaluation was at the state it wrote back (adaptive-rkc's
/// error estimate, [`crate::integrate::StepReport::forces_at_end`]), those
/// forces become the [`ContactForces`] resource; if nothing changed the
/// cells before the next step (no division, no other system writing their
/// positions, angles or lengths: the packing compares every bit) nor the
/// contact law, that step starts from them instead of evaluating them again. They are the same
/// bits: the list that evaluated them is the one the step would use.
#[derive(Resource, Default)]
pub struct CarriedForces {
    /// The [`ContactForces`] resource holds the forces at the cells as the
    /// last step wrote them back.
    carried: bool,
    /// This step starts from them.
    reused: bool,
    /// This step starts from them brought past the divisions since
    /// ([`NeighbourList::patch_forces`]): only the cells that divided
    /// changed.
    patch: bool,
    /// The contact law they were evaluated with (a system that changed
    /// the [`Law`] resource since makes the next step evaluate afresh).
    law: Option<ContactLaw>,
    /// Steps that started from carried forces, so far.
    pub reuses: u64,
    /// Steps that started from carried forces brought past divisions, so
    /// far.
    pub patches: u64,
    /// The buffer the stepper evaluates intermediate states into, kept
    /// between steps.
    spare: ContactForces,
}

/// The query [`integrate_cells`] writes the stepped state back through
/// (the growth rate only to put the tables in the packed order).
type WriteBackQuery<'w, 's> = Query<
    'w,
    's,
    (
        Entity,
        &'static mut Position,
        &'static mut Orientation,
        &'static mut Length,
        Option<&'static GrowthRate>,
    ),
>;

/// Write the positions, angles and lengths of `state` back to the cells.
/// The tables, taken in [`in_packed_order`], hold the cells in the
/// order they were packed, so this copies ranges of cells (on `pool`'s
/// threads from 512 cells), each range after checking that its entities
/// are the packed ones; a mismatch (never expected) falls back to lookups
/// for every cell.
fn write_back(cells: &mut WriteBackQuery, state: &CellState, pool: Option<&Team>) {
    let packed: usize = cells
        .contiguous_iter()
        .expect("the stepped components are stored in tables")
        .map(|(entity, ..)| entity.len())
        .sum();
    let mut in_order = packed == state.len();
    if in_order {
        let tables = in_packed_order(
            cells
                .contiguous_iter_mut()
                .expect("the stepped components are stored in tables"),
            |t| t.4.is_some(),
        );
        // Change detection as `ContiguousMut::split` does it (every cell
        // changed now), but each range's ticks set with its values on
        // the team: `split` marks a whole column on this thread.
        let mut columns = Vec::new();
        for (entity, pos, theta, len, _) in tables {
            let (pos, pos_ticks) = ContiguousMut::bypass_change_detection_split(pos);
            let (theta, theta_ticks) = ContiguousMut::bypass_change_detection_split(theta);
            let (len, len_ticks) = ContiguousMut::bypass_change_detection_split(len);
            columns.push((entity, pos, theta, len, [pos_ticks, theta_ticks, len_ticks]));
        }
        let mut items = Vec::new();
        let mut from = 0;
        for (entity, pos, theta, len, ticks) in &mut columns {
            let now = ticks[0].this_run();
            for t in ticks.iter_mut() {
                // The column's summary tick (no cell's: the range is empty).
                t.reborrow().slice(0..0).mark_all_as_changed();
                if let Some(by) = t.changed_by_mut().into_option() {
                    by.fill(std::panic::Location::caller());
                }
            }
            let [pos_ticks, theta_ticks, len_ticks] = ticks;
            for (((((entity, pos), theta), len), pos_ticks), (theta_ticks, len_ticks)) in entity
                .chunks(PASS_CHUNK)
                .zip(pos.chunks_mut(PASS_CHUNK))
                .zip(theta.chunks_mut(PASS_CHUNK))
                .zip(len.chunks_mut(PASS_CHUNK))
                .zip(pos_ticks.changed_mut().chunks_mut(PASS_CHUNK))
                .zip(
                    (theta_ticks.changed_mut().chunks_mut(PASS_CHUNK))
                        .zip(len_ticks.changed_mut().chunks_mut(PASS_CHUNK)),
                )
            {
                let size = pos.len();
                let ticks = [pos_ticks, theta_ticks, len_ticks];
                items.push((from, entity, pos, theta, len, ticks, now));
                from += size;
            }
        }
        let same = map_items(
            pool_for(pool, packed),
            items,
            |(from, entity, pos, theta, len, ticks, now)| {
                let range = from..from + pos.len();
                for t in ticks {
                    t.fill(now);
                }
                if state.entity[range.clone()] != *entity {
                    return false;
                }
                for (p, x) in pos.iter_mut().zip(&state.pos[range.clone()]) {
                    p.0 = *x;
                }
                for (o, x) in theta.iter_mut().zip(&state.theta[range.clone()]) {
                    o.0 = *x;
                }
                for (l, x) in len.iter_mut().zip(&state.len[range]) {
                    l.0 = *x;
                }
                true
            },
        );
        in_order = same.into_iter().all(|s| s);
    }
    if !in_order {
        for i in 0..state.len() {
            if let Ok((_, mut p, mut o, mut l, _)) = cells.get_mut(state.entity[i]) {
                p.0 = state.pos[i];
                o.0 = state.theta[i];
                l.0 = state.len[i];
            }
        }
    }
}

/// Pack the cells and bring the neighbour list up to date: it is rebuilt
/// from a fresh grid when some rod point moved more than half its skin
/// since the last rebuild, or the cells changed other than by the divisions
/// of the last step (those it takes in, see [`NeighbourList::note_divisions`]).
pub fn rebuild_neighbour_grid(
    cells: PackQuery,
    mut state: ResMut<CellState>,
    (mut list, mut divisions): (
        ResMut<NeighbourList>,
        ResMut<crate::neighbour_list::NewDivisions>,
    ),
    (physics, workers, law): (Res<Physics>, Res<Workers>, Res<Law>),
    (mut times, mut failure): (ResMut<StageTimes>, ResMut<SimFailure>),
    (mut count, mut carry): (ResMut<CellCount>, ResMut<CarriedForces>),
    (written, policy, mut clock): (Res<WrittenBack>, Res<WriteBackPolicy>, ResMut<SimClock>),
) {
    let start = Instant::now();
    let carried = std::mem::take(&mut carry.carried);
    let old = state.len();
    let pool = workers.pool.as_ref();
    let changed = if policy.behind {
        // The last step left the components behind, and nothing but the
        // engine's systems ran since ([`WriteBackPolicy`]): no cell changed
        // or came, and the packed state is the cells'.
        carried.then(Vec::new)
    } else {
        pack_cells(&cells, &mut state, pool, carried, written.0)
    };
    count.0 = state.len();
    let same_law = carry.law == Some(law.0);
    // The list evaluated the carried forces at these very cells, so it is
    // valid for them as it stands.
    carry.reused = same_law
        && divisions.0.is_empty()
        && state.len() == old
        && changed.as_ref().is_some_and(Vec::is_empty);
    // Or at these cells but the mothers, which the divisions changed.
    carry.patch = false;
    if carry.reused {
        carry.reuses += 1;
    } else {
        let only_mothers = same_law
            && changed.as_ref().is_some_and(|changed| {
                changed.iter().all(|&i| {
                    let e = state.entity[i];
                    divisions.0.iter().any(|d| d.mother == e)
                })
            });
        list.note_divisions(divisions.0.drain(..));
        // The list's last update was at the cells as carried (the step's
        // result): only the changed cells and the new ones need a look.
        let known = changed.as_deref().filter(|_| same_law);
        if policy.behind {
            // The packing read nothing: the cells are the last update's.
            list.vouch_same_cells();
        }
        if let Err(e) = list.update_known(&state, physics.width, pool, known) {
            fail(&mut failure, &mut clock, &policy, e.to_string());
        }
        carry.patch = only_mothers;
    }
    times.grid += start.elapsed();
}

/// Evaluate the contact forces of the listed pairs.
pub fn apply_contact_forces(
    list: Res<NeighbourList>,
    law: Res<Law>,
    workers: Res<Workers>,
    mut forces: ResMut<ContactForces>,
    mut times: ResMut<StageTimes>,
    mut carry: ResMut<CarriedForces>,
) {
    if carry.reused {
        return;
    }
    let start = Instant::now();
    let pool = workers.pool.as_ref();
    if carry.patch && list.patch_forces(&law.0, pool, &mut forces) {
        carry.patches += 1;
    } else {
        list.evaluate(&law.0, pool, &mut forces);
    }
    times.forces += start.elapsed();
}

/// Time from `t` to the next output frame or, with `divisions`, just past
/// the next division (growth is linear, so division times are known in
/// advance).
pub fn time_to_next_event(
    state: &CellState,
    populations: &crate::params::Populations,
    frames: &FrameClock,
    t: f64,
    divisions: bool,
    pool: Option<&Team>,
) -> f64 {
    let mut next = frames.time_of(frames.next) - t;
    if next <= 0.0 {
        next = f64::INFINITY;
    }
    if !divisions {
        return next;
    }
    // The smallest over ranges of cells on `pool`'s threads: a minimum is
    // the same in any order.
    let n = state.len();
    let starts = (0..n).step_by(PASS_CHUNK);
    map_items(pool_for(pool, n), starts, |lo| {
        let mut next = f64::INFINITY;
        for i in lo..(lo + PASS_CHUNK).min(n) {
            if state.rate[i] > 0.0 {
                let to_go =
                    (populations.get(state.pop[i]).division_length - state.len[i]) / state.rate[i];
                if to_go > 0.0 {
                    // Just past it, so the length is at or beyond L when the step ends.
                    next = next.min(to_go * (1.0 + 1e-9) + 1e-12);
                }
            }
        }
        next
    })
    .into_iter()
    .fold(next, f64::min)
}

/// Advance the packed state with the run's stepper and write it back to the cells.
#[allow(clippy::too_many_arguments)]
pub fn integrate_cells(
    mut state: ResMut<CellState>,
    mut forces: ResMut<ContactForces>,
    physics: Res<Physics>,
    law: Res<Law>,
    workers: Res<Workers>,
    mut stepper: ResMut<ActiveStepper>,
    mut list: ResMut<NeighbourList>,
    mut clock: ResMut<SimClock>,
    mut cells: WriteBackQuery,
    mut times: ResMut<StageTimes>,
    mut failure: ResMut<SimFailure>,
    guard: Option<Res<StepGuard>>,
    (populations, frames, mut carry, mut counts): (
        Res<crate::params::Populations>,
        Res<FrameClock>,
        ResMut<CarriedForces>,
        ResMut<StepCounts>,
    ),
    (mut written, mut policy, tick): (
        ResMut<WrittenBack>,
        ResMut<WriteBackPolicy>,
        SystemChangeTick,
    ),
) {
    let guard = guard.map_or_else(StepGuard::default, |g| *g);
    let reused = std::mem::take(&mut carry.reused);
    if failure.0.is_some() {
        return;
    }
    let start = Instant::now();
    let spare = std::mem::take(&mut carry.spare);
    let mut dynamics = Dynamics::new(&physics, &law.0, workers.pool.as_ref(), &forces)
        .with_list(&mut list)
        .with_scratch(spare);
    // Carried forces cost this step nothing.
    dynamics.evaluations = u32::from(!reused);
    let max_dt = if stepper.0.lands_on_events() {
        time_to_next_event(
            &state,
            &populations,
            &frames,
            clock.t,
            stepper.0.lands_on_divisions(),
            workers.pool.as_ref(),
        )
    } else {
        f64::INFINITY
    };
    if !policy.behind {
        policy.written_at = *clock;
    }
    // From here until it is written back, the packed state may differ
    // from the cells'.
    written.0 = None;
    let result = stepper.0.step(&mut state, &mut dynamics, max_dt);
    carry.spare = dynamics.take_scratch();
    drop(dynamics);
    let report = match result {
        Ok(r) => r,
        Err(e) => {
            fail(&mut failure, &mut clock, &policy, e.message);
            return;
        }
    };
    // Loud failure: the state of a step that broke a limit is not written
    // back, so every file keeps finite, sane values.
    let remedy = |what: String, non_finite: bool| {
        guard_failure(
            stepper.0.kind(),
            stepper.0.name(),
            &what,
            non_finite,
            clock.step + 1,
            report.dt,
        )
    };
    let broken = if !report.checked_finite
        && let Some(i) = first_non_finite(&state, workers.pool.as_ref())
    {
        Some(remedy(
            format!("cell {i}'s position, angle or length became non-finite"),
            true,
        ))
    } else if forces.max_overlap > guard.0.max_overlap {
        Some(remedy(
            format!(
                "two cells overlap by {:.3} d, more than guard.max_overlap = {} d",
                forces.max_overlap, guard.0.max_overlap
            ),
            false,
        ))
    } else if report.max_move > guard.0.max_displacement {
        Some(remedy(
            format!(
                "a cell moved {:.3} d in one step, more than guard.max_displacement = {} d",
                report.max_move, guard.0.max_displacement
            ),
            false,
        ))
    } else {
        None
    };
    if let Some(message) = broken {
        fail(&mut failure, &mut clock, &policy, message);
        return;
    }
    clock.advance(report.dt);
    if policy.defer && policy.since < MAX_DEFERRED_STEPS {
        // The next reader brings the components up ([`WriteBackPolicy`]);
        // until then the packing reads nothing from them, and they hold
        // the colony as the step of the last write-back ended (its
        // divisions included): a whole state of it, for a failure's output.
        policy.behind = true;
        policy.since += 1;
        policy.deferred += 1;
    } else {
        write_back(&mut cells, &state, workers.pool.as_ref());
        // Every cell's three ticks are this run's now (`write_back` and the
        // `Mut`s of its fallback both mark them so).
        written.0 = Some(tick.this_run());
        policy.caught_up();
    }
    if report.forces_at_end {
        std::mem::swap(&mut *forces, &mut carry.spare);
        carry.carried = true;
        carry.law = Some(law.0);
    }
    times.steps += 1;
    times.cell_steps += state.len() as u64;
    times.evaluations += report.evaluations as u64;
    times.rejected += report.rejected as u64;
    times.limits.count(report.limit);
    counts.count(report.limit);
    times.integrate += start.elapsed();
}

/// Stop the run with `message` (unless it stopped already). When the
/// cells' components are behind the packed state ([`WriteBackPolicy`]),
/// the run ends at the step they were last written back after: the clock
/// goes back to it, so the last frame and the run's message name the step
/// the files hold.
fn fail(
    failure: &mut SimFailure,
    clock: &mut SimClock,
    policy: &WriteBackPolicy,
    mut message: String,
) {
    if failure.0.is_some() {
        return;
    }
    if policy.behind {
        let (kept, last) = (policy.written_at.step, clock.step);
        message += &format!(
            " (steps {} to {last} were not written back to the cells; the output ends with step {kept})",
            kept + 1
        );
        *clock = policy.written_at;
    }
    failure.0 = Some(message);
}

/// The run's error for a step of method `name` (of `kind`), step number
/// `step` of length `dt`, that broke the guard: `what` happened, and
/// `non_finite` says whether the state left the finite range. Only an
/// explicit method's step is called unstable (forward Euler's and Heun's
/// whenever they break the guard, RKC's and an adaptive method's when the
/// state became non-finite); the remedy is the method's.
pub fn guard_failure(
    kind: MethodKind,
    name: &str,
    what: &str,
    non_finite: bool,
    step: u64,
    dt: f64,
) -> String {
    const GUARD: &str =
        "the guard limits how far one step may move a cell and how deep two cells may overlap";
    let (headline, why, remedy) = match kind {
        MethodKind::FixedExplicit => {
            let who = if name == "heun" {
                "Heun, like forward Euler, is"
            } else {
                "forward Euler is"
            };
            (
                "the run is unstable",
                String::new(),
                format!(
                    "a smaller stepper dt ({who} stable below about 2 / (1.5 F0 √(d h) / (ζ l)) for overlap h and length l; the paper uses 0.005), or an adaptive stepper such as adaptive-rkc1, which shortens such a step"
                ),
            )
        }
        MethodKind::FixedStages if non_finite => (
            "the run is unstable",
            "RKC's stages did not cover the step's stiffness. ".to_string(),
            "a smaller dt, or adaptive-rkc (which retries such a step smaller)".to_string(),
        ),
        MethodKind::FixedStages => (
            "the step broke the guard",
            format!(
                "RKC takes as many stages as the step's stiffness needs, so the step is stable; {GUARD}. "
            ),
            "a smaller dt, a larger guard limit, or adaptive-rkc (which retries such a step smaller)"
                .to_string(),
        ),
        MethodKind::Adaptive if non_finite => (
            "the run is unstable",
            "The error control accepted a step that left the finite range. ".to_string(),
            "a smaller tolerance".to_string(),
        ),
        MethodKind::Adaptive => (
            "the step broke the guard",
            format!("The error control accepted the step; {GUARD}. "),
            "a smaller tolerance or a larger guard limit".to_string(),
        ),
        MethodKind::Implicit { adaptive } if non_finite => (
            "the step failed",
            "The implicit solve left the finite range. ".to_string(),
            if adaptive {
                "a smaller tolerance".to_string()
            } else {
                "a smaller dt, or adaptive-backward-euler (which retries such a step smaller)"
                    .to_string()
            },
        ),
        MethodKind::Implicit { adaptive } => (
            "the step broke the guard",
            format!("Backward Euler is stable at any step; {GUARD}. "),
            if adaptive {
                "a smaller tolerance or a larger guard limit".to_string()
            } else {
                "a smaller dt, a larger guard limit, or adaptive-backward-euler (which retries such a step smaller)".to_string()
            },
        ),
    };
    format!("{headline}: {what} in step {step} ({name} at dt = {dt}). {why}Remedy: {remedy}")
}

/// Time the division stage (wraps [`divide_cells`]'s cost into [`StageTimes`]).
fn start_divide_timer(mut timer: ResMut<DivideTimer>) {
    timer.0 = Some(Instant::now());
}

fn stop_divide_timer(mut timer: ResMut<DivideTimer>, mut times: ResMut<StageTimes>) {
    if let Some(t) = timer.0.take() {
        times.divide += t.elapsed();
    }
}

#[derive(Resource, Default)]
struct DivideTimer(Option<Instant>);

/// Decide whether the run stops and whether this step writes a frame; run [`Observe`] if so.
pub fn run_observers(world: &mut World) {
    let start = Instant::now();
    let clock = *world.resource::<SimClock>();
    let stop = *world.resource::<StopRule>();
    let frames = *world.resource::<FrameClock>();
    let failed = world.resource::<SimFailure>().0.is_some();
    let interrupted = world.resource::<InterruptFlag>().0.load(Ordering::Relaxed);
    let n_now = world.resource::<CellCount>().0;
    let reached = stop.cells.is_some_and(|c| n_now >= c)
        || stop.time.is_some_and(|t| clock.t >= t * (1.0 - 1e-12));
    let last = reached || interrupted || failed;
    let due = clock.t >= frames.time_of(frames.next) * (1.0 - 1e-12) - 1e-12;
    if due || last {
        world.resource_mut::<StageTimes>().measure += start.elapsed();
        let start = Instant::now();
        write_frame(world, last);
        world.resource_mut::<StageTimes>().measure += start.elapsed();
        crate::output::write_timing_row(world);
    } else {
        world.resource_mut::<StageTimes>().measure += start.elapsed();
    }
    if reached {
        *world.resource_mut::<RunStatus>() = RunStatus::Finished;
    } else if interrupted {
        *world.resource_mut::<RunStatus>() = RunStatus::Interrupted;
    }
}

/// Run [`Observe`] for the next frame now (`last`: the run's final frame).
pub fn write_frame(world: &mut World, last: bool) {
    let mut frames = world.resource_mut::<FrameClock>();
    let index = frames.next;
    frames.next += 1;
    let snapshot =
        last || (frames.snapshot_every > 0 && index.is_multiple_of(frames.snapshot_every));
    *world.resource_mut::<FrameInfo>() = FrameInfo {
        index,
        snapshot,
        last,
    };
    world.run_schedule(Observe);
}

/// Pack the frame's cells and find their shape and contacts.
pub fn pack_frame_cells(
    cells: PackQuery,
    mut frame: ResMut<FrameCells>,
    law: Res<Law>,
    populations: Res<crate::params::Populations>,
    mut failure: ResMut<SimFailure>,
) {
    let frame = &mut *frame;
    pack_cells(&cells, &mut frame.state, None, false, None);
    if let Err(e) = crate::measure::fill_frame(frame, &law, populations.list.len()) {
        failure.0.get_or_insert(e.to_string());
    }
}

/// The end of a step is the end of a frame in Bevy's terms: the world's
/// trackers are cleared, as `App::update` does after each frame. Removal
/// messages ([`RemovedComponents`]) then last two steps instead of piling
/// up for the whole run: [`crate::order`] removes a marker from every cell
/// it moves, which would otherwise keep 16 bytes per move.
pub fn end_step(world: &mut World) {
    world.clear_trackers();
}

/// The engine: resources, the step schedule and the observe schedule.
pub struct SimulationPlugin {
    /// Total worker threads for the force kernel.
    pub threads: usize,
}

impl Default for SimulationPlugin {
    fn default() -> Self {
        Self { threads: 1 }
    }
}

/// Schedule settings that make any ambiguous system order an error.
pub fn strict_settings() -> ScheduleBuildSettings {
    ScheduleBuildSettings {
        ambiguity_detection: LogLevel::Error,
        ..Default::default()
    }
}

impl Plugin for SimulationPlugin {
    fn build(&self, app: &mut App) {
        // The stages run in a chain, so a multi-threaded executor would only
        // add wake-ups; parallelism lives inside the force kernel instead.
        let mut step = Schedule::new(SimStep);
        step.set_build_settings(strict_settings())
            .set_executor(SingleThreadedExecutor::new());
        let mut observe = Schedule::new(Observe);
        observe
            .set_build_settings(strict_settings())
            .set_executor(SingleThreadedExecutor::new());
        app.add_schedule(step)
            .add_schedule(observe)
            .insert_resource(Workers::new(self.threads))
            .init_resource::<CellState>()
            .init_resource::<WrittenBack>()
            .init_resource::<WriteBackPolicy>()
            .init_resource::<NeighbourList>()
            .init_resource::<crate::neighbour_list::NewDivisions>()
            .init_resource::<ContactForces>()
            .init_resource::<CarriedForces>()
            .init_resource::<SimClock>()
            .init_resource::<SimFailure>()
            .init_resource::<StageTimes>()
            .init_resource::<StepCounts>()
            .init_resource::<RunStatus>()
            .init_resource::<InterruptFlag>()
            .init_resource::<FrameInfo>()
            .init_resource::<FrameCells>()
            .init_resource::<crate::measure::CellColumns>()
            .init_resource::<crate::measure::FrameTables>()
            .init_resource::<DivideTimer>()
            .init_resource::<CellCount>()
            .init_resource::<crate::growth::Births>()
            .init_resource::<crate::order::CellOrder>()
            .configure_sets(
                SimStep,
                (
                    SimulationSystems::RebuildNeighbours,
                    SimulationSystems::ContactForces,
                    SimulationSystems::Integrate,
                    SimulationSystems::Divide,
                    SimulationSystems::Measure,
                )
                    .chain(),
            )
            .configure_sets(
                Observe,
                (
                    ObserveSystems::Begin,
                    ObserveSystems::Compute,
                    ObserveSystems::Write,
                )
                    .chain(),
            )
            .add_systems(
                SimStep,
                (
                    (rebuild_neighbour_grid, crate::order::reorder_cells)
                        .chain()
                        .in_set(SimulationSystems::RebuildNeighbours),
                    apply_contact_forces.in_set(SimulationSystems::ContactForces),
                    integrate_cells.in_set(SimulationSystems::Integrate),
                    (
                        start_divide_timer,
                        sync_for_divisions,
                        divide_cells,
                        stop_divide_timer,
                    )
                        .chain()
                        .in_set(SimulationSystems::Divide),
                    (run_observers, end_step)
                        .chain()
                        .in_set(SimulationSystems::Measure),
                ),
            )
            .add_systems(
                Observe,
                (
                    sync_cells,
                    pack_frame_cells,
                    crate::measure::clear_frame_outputs,
                )
                    .chain()
                    .in_set(ObserveSystems::Begin),
            );
        let engine = app.get_schedule(SimStep).map_or(0, Schedule::systems_len);
        app.insert_resource(EngineStepSystems(engine));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_broken_guard_is_called_unstable_only_for_explicit_steps_past_their_limit() {
        let msg = |kind, name, non_finite| {
            guard_failure(kind, name, "a cell moved 1 d", non_finite, 7, 0.5)
        };
        for (kind, name, non_finite, unstable, remedy) in [
            (
                MethodKind::FixedExplicit,
                "euler",
                false,
                true,
                "forward Euler is stable",
            ),
            (
                MethodKind::FixedExplicit,
                "heun",
                false,
                true,
                "Heun, like forward Euler",
            ),
            (MethodKind::FixedStages, "rkc", false, false, "adaptive-rkc"),
            (MethodKind::FixedStages, "rkc", true, true, "adaptive-rkc"),
            (
                MethodKind::Adaptive,
                "adaptive-rkc1",
                false,
                false,
                "a smaller tolerance or a larger guard limit",
            ),
            (
                MethodKind::Adaptive,
                "adaptive-heun",
                true,
                true,
                "a smaller tolerance",
            ),
            (
                MethodKind::Implicit { adaptive: false },
                "backward-euler",
                false,
                false,
                "adaptive-backward-euler",
            ),
            (
                MethodKind::Implicit { adaptive: true },
                "adaptive-backward-euler",
                false,
                false,
                "a smaller tolerance or a larger guard limit",
            ),
            (
                MethodKind::Implicit { adaptive: false },
                "backward-euler",
                true,
                false,
                "a smaller dt",
            ),
            (
                MethodKind::Implicit { adaptive: true },
                "adaptive-backward-euler",
                true,
                false,
                "Remedy: a smaller tolerance",
            ),
        ] {
            let m = msg(kind, name, non_finite);
            assert_eq!(m.contains("unstable"), unstable, "{m}");
            assert!(m.contains(remedy), "{m}");
            assert!(m.contains("a cell moved 1 d in step 7"), "{m}");
            assert!(m.contains(&format!("({name} at dt = 0.5)")), "{m}");
            // Only the fixed explicit steps are pointed at Euler's bound.
            assert_eq!(
                m.contains("stable below"),
                kind == MethodKind::FixedExplicit,
                "{m}"
            );
        }
    }
}
