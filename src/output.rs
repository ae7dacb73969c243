//! Output files: `observables.csv`, `timing.csv`, `lineage.csv` and
//! `snapshots/frame_NNNNN.csv` (plus `<measurement>/frame_NNNNN.csv` for
//! measurements with tables of their own), written and flushed frame by frame so that a
//! crash or an interrupt loses at most the frame in progress.
//!
//! Numbers are written in Rust's shortest round-trip form, so two runs with
//! the same seed give byte-identical files (except `timing.csv`, which holds
//! wall-clock times). An undefined value is an empty field, never `NaN`.

use crate::components::{CellId, GrowthRate, Length, Orientation, Population, Position};
use crate::engine::{FrameCells, FrameInfo, StageTimes, Workers};
use crate::growth::{Births, SimClock};
use crate::measure::{CellColumns, FrameTables};
use crate::params::{Physics, Populations};
use bevy_ecs::prelude::*;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// One value of a CSV row.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Value {
    /// An integer.
    Int(u64),
    /// A real number (written empty if not finite).
    Float(f64),
    /// Undefined for this frame: an empty field.
    Missing,
}

impl From<Option<f64>> for Value {
    fn from(v: Option<f64>) -> Self {
        v.map_or(Value::Missing, Value::Float)
    }
}

impl std::fmt::Display for Value {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            Value::Int(i) => write!(f, "{i}"),
            Value::Float(x) if x.is_finite() => write!(f, "{x}"),
            Value::Float(_) | Value::Missing => Ok(()),
        }
    }
}

/// The columns of the current frame's row of `observables.csv`, in order.
#[derive(Resource, Default, Debug, Clone)]
pub struct FrameRecord {
    /// `(column, value)` pairs.
    pub columns: Vec<(String, Value)>,
}

impl FrameRecord {
    /// Append a column.
    pub fn push(&mut self, name: impl Into<String>, value: impl Into<Value>) {
        self.columns.push((name.into(), value.into()));
    }

    /// Append empty columns: a measurement that does not run this frame.
    pub fn push_missing<S: Into<String>>(&mut self, names: impl IntoIterator<Item = S>) {
        for n in names {
            self.push(n, Value::Missing);
        }
    }
}

impl From<f64> for Value {
    fn from(v: f64) -> Self {
        Value::Float(v)
    }
}

impl From<u64> for Value {
    fn from(v: u64) -> Self {
        Value::Int(v)
    }
}

impl From<usize> for Value {
    fn from(v: usize) -> Self {
        Value::Int(v as u64)
    }
}

/// A CSV file written row by row and flushed after each frame.
pub struct CsvFile {
    path: PathBuf,
    out: BufWriter<File>,
    header: Option<Vec<String>>,
}

impl CsvFile {
    /// Create (truncate) `path`.
    pub fn create(path: &Path) -> std::io::Result<Self> {
        Ok(Self {
            path: path.to_path_buf(),
            out: BufWriter::new(File::create(path)?),
            header: None,
        })
    }

    /// Write a row of `columns`, writing the header first if this is the
    /// first row; later rows must have the same columns.
    pub fn write_row(&mut self, columns: &[(String, Value)]) -> Result<(), String> {
        match &self.header {
            None => {
                let names: Vec<String> = columns.iter().map(|(n, _)| n.clone()).collect();
                writeln!(self.out, "{}", names.join(",")).map_err(|e| self.io_error(e))?;
                self.header = Some(names);
            }
            Some(h) => {
                if h.len() != columns.len() || h.iter().zip(columns).any(|(a, (b, _))| a != b) {
                    return Err(format!(
                        "{}: the columns changed between frames",
                        self.path.display()
                    ));
                }
            }
        }
        let mut line = String::new();
        for (k, (_, v)) in columns.iter().enumerate() {
            if k > 0 {
                line.push(',');
            }
            line.push_str(&v.to_string());
        }
        writeln!(self.out, "{line}").map_err(|e| self.io_error(e))
    }

    /// Write a line as is (for files with a fixed layout).
    pub fn write_line(&mut self, line: &str) -> Result<(), String> {
        writeln!(self.out, "{line}").map_err(|e| self.io_error(e))
    }

    /// Flush to the operating system.
    pub fn flush(&mut self) -> Result<(), String> {
        self.out.flush().map_err(|e| self.io_error(e))
    }

    fn io_error(&self, e: std::io::Error) -> String {
        format!("writing {}: {e}", self.path.display())
    }
}

/// The run's open output files.
#[derive(Resource)]
pub struct RunOutput {
    /// Output folder.
    pub dir: PathBuf,
    /// `observables.csv`.
    pub observables: CsvFile,
    /// `timing.csv`.
    pub timing: CsvFile,
    /// `lineage.csv`.
    pub lineage: CsvFile,
    /// Set when writing failed; the run stops with this message.
    pub error: Option<String>,
    last_frame: Instant,
    /// The neighbour list's rebuild and patch seconds at the last frame.
    last_list: (f64, f64),
}

/// Header of `lineage.csv`.
pub const LINEAGE_HEADER: &str = "id,parent,population,birth_t_over_T";
/// Header of every snapshot file.
pub const SNAPSHOT_HEADER: &str = "id,parent,population,x,y,theta,length,growth_rate";

impl RunOutput {
    /// Create the files in `dir` (which must exist).
    pub fn create(dir: &Path) -> std::io::Result<Self> {
        std::fs::create_dir_all(dir.join("snapshots"))?;
        let mut lineage = CsvFile::create(&dir.join("lineage.csv"))?;
        lineage
            .write_line(LINEAGE_HEADER)
            .map_err(std::io::Error::other)?;
        Ok(Self {
            dir: dir.to_path_buf(),
            observables: CsvFile::create(&dir.join("observables.csv"))?,
            timing: CsvFile::create(&dir.join("timing.csv"))?,
            lineage,
            error: None,
            last_frame: Instant::now(),
            last_list: (0.0, 0.0),
        })
    }

    /// Path of the snapshot of frame `index`.
    pub fn snapshot_path(&self, index: u64) -> PathBuf {
        self.dir
            .join("snapshots")
            .join(format!("frame_{index:05}.csv"))
    }
}

/// Start the frame's record with the frame, step and time columns.
pub fn begin_frame_record(
    mut record: ResMut<FrameRecord>,
    frame: Res<FrameInfo>,
    clock: Res<SimClock>,
    physics: Res<Physics>,
) {
    record.columns.clear();
    record.push("frame", frame.index);
    record.push("step", clock.step);
    record.push("t_over_T", clock.t / physics.division_time);
}

/// The components a snapshot row holds, as a query.
pub type SnapshotQuery<'w, 's> = Query<
    'w,
    's,
    (
        Entity,
        &'static CellId,
        &'static Position,
        &'static Orientation,
        &'static Length,
        Option<&'static GrowthRate>,
        &'static Population,
    ),
>;

fn write_snapshot(
    path: &Path,
    cells: &SnapshotQuery,
    populations: &Populations,
    extra: &CellColumns,
    packed: &FrameCells,
) -> Result<(), String> {
    let mut rows: Vec<_> = cells.iter().collect();
    rows.sort_by_key(|r| r.1.id);
    let mut f = CsvFile::create(path).map_err(|e| format!("creating {}: {e}", path.display()))?;
    let mut header = SNAPSHOT_HEADER.to_string();
    for (name, _) in &extra.columns {
        header.push(',');
        header.push_str(name);
    }
    f.write_line(&header)?;
    // Packed index of each entity, for the measurements' per-cell columns.
    let index: std::collections::HashMap<Entity, usize> = if extra.columns.is_empty() {
        Default::default()
    } else {
        packed
            .state
            .entity
            .iter()
            .enumerate()
            .map(|(k, &e)| (e, k))
            .collect()
    };
    let mut line = String::new();
    for (entity, id, p, o, l, g, pop) in rows {
        line.clear();
        use std::fmt::Write as _;
        let parent = id.parent.map(|p| p.to_string()).unwrap_or_default();
        let rate = g.map(|g| Value::Float(g.0)).unwrap_or(Value::Missing);
        let _ = write!(
            line,
            "{},{},{},{},{},{},{},{}",
            id.id,
            parent,
            populations.get(pop.0).name,
            Value::Float(p.0.x),
            Value::Float(p.0.y),
            Value::Float(o.0),
            Value::Float(l.0),
            rate
        );
        if !extra.columns.is_empty() {
            let k = index.get(&entity).copied();
            for (_, values) in &extra.columns {
                let v = k
                    .and_then(|k| values.get(k))
                    .copied()
                    .unwrap_or(Value::Missing);
                let _ = write!(line, ",{v}");
            }
        }
        f.write_line(&line)?;
    }
    f.flush()
}

/// Write the frame: its observables row, new lineage rows and (when due)
/// its snapshot. A world without [`RunOutput`] (a test or a benchmark)
/// measures but writes nothing.
#[allow(clippy::too_many_arguments)]
pub fn write_frame_files(
    out: Option<ResMut<RunOutput>>,
    record: Res<FrameRecord>,
    frame: Res<FrameInfo>,
    physics: Res<Physics>,
    populations: Res<Populations>,
    mut births: ResMut<Births>,
    cells: SnapshotQuery,
    extra: Res<CellColumns>,
    tables: Res<FrameTables>,
    packed: Res<FrameCells>,
    pictures: Option<Res<crate::render::AutoPictures>>,
) {
    let Some(mut out) = out else {
        births.0.clear();
        return;
    };
    let out = &mut *out;
    if out.error.is_some() {
        return;
    }
    let t_unit = physics.division_time;
    let result = (|| -> Result<(), String> {
        out.observables.write_row(&record.columns)?;
        out.observables.flush()?;
        // In order of birth: a step that passed several division times
        // divides its cells in query order, each as of its own time.
        births.0.sort_by(|a, b| a.born.total_cmp(&b.born));
        for b in births.0.drain(..) {
            let parent = b.parent.map(|p| p.to_string()).unwrap_or_default();
            out.lineage.write_line(&format!(
                "{},{},{},{}",
                b.id,
                parent,
                populations.get(b.population).name,
                Value::Float(b.born / t_unit)
            ))?;
        }
        out.lineage.flush()?;
        if frame.snapshot {
            write_snapshot(
                &out.snapshot_path(frame.index),
                &cells,
                &populations,
                &extra,
                &packed,
            )?;
            if let Some(p) = &pictures {
                let t = record.columns.iter().find_map(|(n, v)| match v {
                    Value::Float(t) if n == "t_over_T" => Some(*t),
                    _ => None,
                });
                crate::render::write_auto_pictures(p, &out.dir, frame.index, t)?;
            }
        }
        for (folder, text) in &tables.tables {
            let dir = out.dir.join(folder);
            std::fs::create_dir_all(&dir)
                .map_err(|e| format!("creating {}: {e}", dir.display()))?;
            let path = dir.join(format!("frame_{:05}.csv", frame.index));
            std::fs::write(&path, text).map_err(|e| format!("writing {}: {e}", path.display()))?;
        }
        Ok(())
    })();
    if let Err(e) = result {
        out.error = Some(e);
    }
}

/// Append the frame's row to `timing.csv` and reset the stage timers.
/// Called after the frame's measurements, so `measure_s` includes them.
pub fn write_timing_row(world: &mut World) {
    let frame = *world.resource::<FrameInfo>();
    let clock = *world.resource::<SimClock>();
    let t_unit = world.resource::<Physics>().division_time;
    let threads = world.resource::<Workers>().threads;
    let n = world.resource::<crate::engine::CellCount>().0;
    let times = std::mem::take(&mut *world.resource_mut::<StageTimes>());
    let list = world
        .get_resource::<crate::neighbour_list::NeighbourList>()
        .map_or((0.0, 0.0), |l| (l.rebuild_seconds, l.patch_seconds));
    let Some(mut out) = world.get_resource_mut::<RunOutput>() else {
        return;
    };
    if out.error.is_some() {
        return;
    }
    let wall = out.last_frame.elapsed().as_secs_f64();
    out.last_frame = Instant::now();
    let (rebuild, patch) = (list.0 - out.last_list.0, list.1 - out.last_list.1);
    out.last_list = list;
    let per_s = |x: u64| if wall > 0.0 { x as f64 / wall } else { 0.0 };
    let secs = |d: std::time::Duration| Value::Float(d.as_secs_f64());
    let row: Vec<(String, Value)> = vec![
        ("frame".into(), Value::Int(frame.index)),
        ("step".into(), Value::Int(clock.step)),
        ("t_over_T".into(), Value::Float(clock.t / t_unit)),
        ("n_cells".into(), Value::Int(n as u64)),
        ("threads".into(), Value::Int(threads as u64)),
        ("wall_s".into(), Value::Float(wall)),
        ("steps".into(), Value::Int(times.steps)),
        ("force_evaluations".into(), Value::Int(times.evaluations)),
        ("rejected_steps".into(), Value::Int(times.rejected)),
        ("landed_steps".into(), Value::Int(times.limits.landed)),
        ("guard_steps".into(), Value::Int(times.limits.guard_limited)),
        ("steps_per_s".into(), Value::Float(per_s(times.steps))),
        (
            "cell_steps_per_s".into(),
            Value::Float(per_s(times.cell_steps)),
        ),
        ("grid_s".into(), secs(times.grid)),
        ("forces_s".into(), secs(times.forces)),
        ("integrate_s".into(), secs(times.integrate)),
        ("divide_s".into(), secs(times.divide)),
        ("measure_s".into(), secs(times.measure)),
        ("list_rebuild_s".into(), Value::Float(rebuild)),
        ("list_patch_s".into(), Value::Float(patch)),
    ];
    let result = out.timing.write_row(&row).and_then(|_| out.timing.flush());
    if let Err(e) = result {
        out.error = Some(e);
    }
}
