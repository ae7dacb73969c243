//! Lineage analyses of a finished run (`colony lineage OUT_DIR`), from its
//! snapshots, `lineage.csv` and `run.ron` (paper Figs. 3C–D and 4G).
//!
//! At every snapshot frame the analysis recomputes, from the positions
//! alone, each cell's distance to the boundary (the alpha shape of
//! [`crate::periphery`], with the run's periphery settings or the paper's),
//! its peripheral flag and its local radial order `s_r` (the mean of
//! `cos 2(θ − φ)` over the cell and its contacts). So it works for any
//! run, whatever the run measured. Its time resolution is the snapshot
//! interval: for Fig. 4G, write snapshots at least every `T/2`.
//!
//! - **Ancestor trajectories** (`trajectories.csv`): for chosen final cells
//!   (`--cells`, or `--sample` random peripheral and bulk cells each), the
//!   ancestor alive at each snapshot frame: position, distance to the
//!   boundary, peripheral flag and local `s_r`.
//! - **Radial history** (`radial_history.csv`, Fig. 4G): the probability
//!   that a final peripheral (bulk) cell descends from a lineage with
//!   `s_r > threshold` (0.8) over `window` (2) division times in a row:
//!   consecutive snapshot frames spanning at least `window · T`, all above
//!   the threshold. As in the paper, descendants of cells that were
//!   peripheral at the first snapshot are excluded, and at most
//!   `--bulk-sample` (1000) bulk cells are drawn at random.

use crate::measure::{
    DEFAULT_ALPHA_RADIUS, boundary_distances, cell_radial_order, colony_shape, contacts_of,
    local_mean,
};
use crate::mechanics::ContactLaw;
use crate::neighbours::CellState;
use crate::periphery::{alpha_boundary_of, rod_tips};
use crate::run::RunError;
use crate::scenario::{ScenarioSettings, ron_options};
use bevy_ecs::entity::Entity;
use glam::DVec2;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use std::collections::{BTreeMap, HashMap, HashSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// What to analyse and how.
#[derive(Clone, Debug)]
pub struct LineageOptions {
    /// Final cells to trace; empty: a random sample.
    pub cells: Vec<u64>,
    /// Random final cells to trace per group (peripheral, bulk) when `cells` is empty.
    pub sample: usize,
    /// Seed of the random draws.
    pub seed: u64,
    /// `s_r` threshold of a radially aligned lineage.
    pub threshold: f64,
    /// How long (in `T`) the lineage must stay above the threshold.
    pub window: f64,
    /// Most bulk cells in the radial history.
    pub bulk_sample: usize,
    /// Periphery width in `d`; `None`: the run's, or 5.
    pub width: Option<f64>,
    /// Alpha radius in `d`; `None`: the run's, or 7.69.
    pub alpha_radius: Option<f64>,
    /// Output folder; `None`: `<run>/lineage`.
    pub out: Option<PathBuf>,
    /// Keep descendants of cells peripheral at the first snapshot in the
    /// radial history (the paper excludes them; in a 50-cell droplet that
    /// is nearly every cell).
    pub keep_initial_periphery: bool,
}

impl Default for LineageOptions {
    fn default() -> Self {
        Self {
            cells: Vec::new(),
            sample: 10,
            seed: 1,
            threshold: 0.8,
            window: 2.0,
            bulk_sample: 1000,
            width: None,
            alpha_radius: None,
            out: None,
            keep_initial_periphery: false,
        }
    }
}

/// One cell of a snapshot, with the values the analysis derives.
#[derive(Clone, Debug)]
struct Cell {
    population: String,
    pos: DVec2,
    distance: f64,
    peripheral: bool,
    s_r: f64,
}

/// `(id, parent)` of every cell of a snapshot.
type ParentLinks = Vec<(u64, Option<u64>)>;

/// One snapshot frame.
struct Frame {
    index: u64,
    t: f64,
    cells: HashMap<u64, Cell>,
}

/// What the analysis wrote.
#[derive(Debug)]
pub struct LineageSummary {
    /// Output folder.
    pub out: PathBuf,
    /// Snapshot frames used.
    pub frames: usize,
    /// Final cells traced in `trajectories.csv`.
    pub traced: usize,
    /// `(group, cells, radial lineages)` of the radial history, all populations.
    pub radial: Vec<(String, usize, usize)>,
    /// Final cells left out of the radial history as descendants of
    /// initially peripheral cells.
    pub excluded: usize,
}

fn io(path: &Path, e: impl std::fmt::Display) -> RunError {
    RunError::Input(format!("{}: {e}", path.display()))
}

fn read_frame(
    path: &Path,
    index: u64,
    t: f64,
    d: f64,
    r_alpha: f64,
    width: f64,
) -> Result<(Frame, ParentLinks), RunError> {
    let snap = crate::snapshot::Frame::read(path)?;
    let bad = |e: &crate::snapshot::FrameError| RunError::Input(e.in_file(path));
    let ids = snap.required_ids().map_err(|e| bad(&e))?;
    let parent_of = snap
        .parent()
        .map_err(bad)?
        .ok_or_else(|| io(path, "missing column `parent`"))?;
    let mut names: Vec<String> = Vec::new();
    let mut pops = Vec::with_capacity(snap.len());
    let mut state = CellState::default();
    for k in 0..snap.len() {
        let name = &snap.population[k];
        let pop = match names.iter().position(|n| n == name) {
            Some(p) => p,
            None => {
                names.push(name.clone());
                names.len() - 1
            }
        };
        state.push(
            Entity::PLACEHOLDER,
            DVec2::new(snap.x[k], snap.y[k]),
            snap.theta[k],
            snap.length[k],
            0.0,
            pop as u16,
        );
        pops.push(pop);
    }
    let parents: ParentLinks = ids.iter().copied().zip(parent_of.iter().copied()).collect();
    let s = &state;
    let law = ContactLaw::new(d, 1.0);
    let pairs = contacts_of(s, &law)
        .map_err(|e| io(path, format!("cannot index the cells: {e}")))?
        .pairs;
    let shape = colony_shape(s, d, names.len().max(1));
    let sr = local_mean(&cell_radial_order(&s.pos, &s.theta, shape.centre), &pairs);
    let tips = rod_tips(&s.pos, &s.theta, &s.len);
    let boundary = alpha_boundary_of(tips, r_alpha * d);
    let dist = boundary_distances(s, &boundary, d);
    let mut cells = HashMap::with_capacity(ids.len());
    for (k, &id) in ids.iter().enumerate() {
        cells.insert(
            id,
            Cell {
                population: names[pops[k]].clone(),
                pos: s.pos[k] / d,
                distance: dist[k],
                peripheral: dist[k] <= width,
                s_r: sr[k],
            },
        );
    }
    Ok((Frame { index, t, cells }, parents))
}

/// `t/T` of every frame in `observables.csv`.
fn frame_times(path: &Path) -> Result<HashMap<u64, f64>, RunError> {
    let mut reader = csv::Reader::from_path(path).map_err(|e| io(path, e))?;
    let headers = reader.headers().map_err(|e| io(path, e))?.clone();
    let find = |c: &str| {
        headers
            .iter()
            .position(|h| h == c)
            .ok_or_else(|| io(path, format!("missing column `{c}`")))
    };
    let (cf, ct) = (find("frame")?, find("t_over_T")?);
    let mut out = HashMap::new();
    for rec in reader.records() {
        let rec = rec.map_err(|e| io(path, e))?;
        if let (Ok(f), Ok(t)) = (rec[cf].parse::<u64>(), rec[ct].parse::<f64>()) {
            out.insert(f, t);
        }
    }
    Ok(out)
}

/// Whether the values `(t, s_r)` (in time order) stay above `threshold`
/// over a run of consecutive samples spanning at least `window`.
pub fn sustained_above(samples: &[(f64, f64)], threshold: f64, window: f64) -> bool {
    let mut start: Option<f64> = None;
    for &(t, v) in samples {
        if v > threshold {
            let s = *start.get_or_insert(t);
            if t - s >= window - 1e-9 {
                return true;
            }
        } else {
            start = None;
        }
    }
    false
}

/// Run the lineage analyses on the run in `run_dir`.
pub fn analyse(run_dir: &Path, opts: &LineageOptions) -> Result<LineageSummary, RunError> {
    let run_ron = run_dir.join("run.ron");
    let text = std::fs::read_to_string(&run_ron).map_err(|e| {
        io(
            &run_ron,
            format!("cannot read the run's resolved scenario: {e}"),
        )
    })?;
    let settings: ScenarioSettings = ron_options().from_str(&text).map_err(|e| io(&run_ron, e))?;
    let d = settings.physics.width;
    let periphery = settings.measurements.periphery.clone().unwrap_or_default();
    let width = opts.width.unwrap_or(periphery.width);
    let r_alpha = opts
        .alpha_radius
        .unwrap_or(if settings.measurements.periphery.is_some() {
            periphery.alpha_radius
        } else {
            DEFAULT_ALPHA_RADIUS
        });
    for (v, name) in [
        (width, "--width"),
        (r_alpha, "--alpha-radius"),
        (opts.window, "--window"),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(RunError::Input(format!(
                "lineage: {name} must be a finite number > 0 (got {v})"
            )));
        }
    }
    let times = frame_times(&run_dir.join("observables.csv"))?;
    let snap_dir = run_dir.join("snapshots");
    let snaps = crate::render::snapshot_files(run_dir)?;
    if snaps.len() < 2 {
        return Err(RunError::Input(format!(
            "{}: lineage needs at least two snapshots (found {}); set output.snapshot_interval",
            snap_dir.display(),
            snaps.len()
        )));
    }
    let mut parent: HashMap<u64, u64> = HashMap::new();
    let lineage_csv = run_dir.join("lineage.csv");
    if lineage_csv.exists() {
        let mut reader = csv::Reader::from_path(&lineage_csv).map_err(|e| io(&lineage_csv, e))?;
        for rec in reader.records() {
            let rec = rec.map_err(|e| io(&lineage_csv, e))?;
            if let (Ok(id), Ok(p)) = (rec[0].parse::<u64>(), rec[1].parse::<u64>()) {
                parent.insert(id, p);
            }
        }
    }
    let mut frames = Vec::with_capacity(snaps.len());
    for (k, path) in &snaps {
        let t = *times.get(k).ok_or_else(|| {
            io(
                &run_dir.join("observables.csv"),
                format!("no row for frame {k}"),
            )
        })?;
        let (frame, parents) = read_frame(path, *k, t, d, r_alpha, width)?;
        for (id, p) in parents {
            if let Some(p) = p {
                parent.insert(id, p);
            }
        }
        frames.push(frame);
    }
    let ancestors = |id: u64| {
        let mut chain = vec![id];
        let mut seen = HashSet::from([id]);
        let mut cur = id;
        while let Some(&p) = parent.get(&cur) {
            if !seen.insert(p) {
                break;
            }
            chain.push(p);
            cur = p;
        }
        chain
    };
    let first = &frames[0];
    let last = frames.last().expect("two frames");
    let initially_peripheral: HashSet<u64> = first
        .cells
        .iter()
        .filter(|(_, c)| c.peripheral)
        .map(|(&id, _)| id)
        .collect();
    let mut final_ids: Vec<u64> = last.cells.keys().copied().collect();
    final_ids.sort_unstable();
    // The ancestor of `id` present in each frame, by frame position.
    let history = |id: u64| -> Vec<Option<(u64, &Cell)>> {
        let chain = ancestors(id);
        frames
            .iter()
            .map(|f| chain.iter().find_map(|a| f.cells.get(a).map(|c| (*a, c))))
            .collect()
    };
    let mut rng = rand_pcg::Pcg64::seed_from_u64(opts.seed);
    let (mut periph, mut bulk): (Vec<u64>, Vec<u64>) =
        final_ids.iter().partition(|id| last.cells[id].peripheral);
    // Trajectories.
    let traced: Vec<(u64, &str)> = if opts.cells.is_empty() {
        let mut p = periph.clone();
        let mut b = bulk.clone();
        p.shuffle(&mut rng);
        b.shuffle(&mut rng);
        p.truncate(opts.sample);
        b.truncate(opts.sample);
        p.sort_unstable();
        b.sort_unstable();
        p.into_iter()
            .map(|id| (id, "periphery"))
            .chain(b.into_iter().map(|id| (id, "bulk")))
            .collect()
    } else {
        let mut out = Vec::new();
        for &id in &opts.cells {
            let c = last.cells.get(&id).ok_or_else(|| {
                RunError::Input(format!(
                    "lineage: cell {id} is not in the last snapshot (frame {})",
                    last.index
                ))
            })?;
            out.push((id, if c.peripheral { "periphery" } else { "bulk" }));
        }
        out
    };
    let out_dir = opts.out.clone().unwrap_or_else(|| run_dir.join("lineage"));
    std::fs::create_dir_all(&out_dir)
        .map_err(|e| RunError::Io(format!("{}: {e}", out_dir.display())))?;
    let mut text = String::from(
        "final_id,final_group,frame,t_over_T,ancestor_id,population,x,y,boundary_distance,peripheral,s_r\n",
    );
    for &(id, group) in &traced {
        for (f, h) in frames.iter().zip(history(id)) {
            if let Some((a, c)) = h {
                let _ = writeln!(
                    text,
                    "{id},{group},{},{},{a},{},{},{},{},{},{}",
                    f.index,
                    f.t,
                    c.population,
                    c.pos.x,
                    c.pos.y,
                    c.distance,
                    u8::from(c.peripheral),
                    c.s_r
                );
            }
        }
    }
    let write = |name: &str, text: &str| {
        let path = out_dir.join(name);
        std::fs::write(&path, text).map_err(|e| RunError::Io(format!("{}: {e}", path.display())))
    };
    write("trajectories.csv", &text)?;
    // Radial history.
    let excluded = |id: u64| {
        !opts.keep_initial_periphery
            && ancestors(id)
                .iter()
                .any(|a| initially_peripheral.contains(a))
    };
    let before = periph.len() + bulk.len();
    periph.retain(|&id| !excluded(id));
    bulk.retain(|&id| !excluded(id));
    let excluded_cells = before - periph.len() - bulk.len();
    bulk.shuffle(&mut rng);
    bulk.truncate(opts.bulk_sample);
    bulk.sort_unstable();
    let radial = |id: u64| {
        let samples: Vec<(f64, f64)> = frames
            .iter()
            .zip(history(id))
            .filter_map(|(f, h)| h.map(|(_, c)| (f.t, c.s_r)))
            .collect();
        sustained_above(&samples, opts.threshold, opts.window)
    };
    let mut populations: Vec<String> = last.cells.values().map(|c| c.population.clone()).collect();
    populations.sort();
    populations.dedup();
    let mut text = String::from("group,population,cells,radial_lineages,probability,stderr\n");
    let mut summary = Vec::new();
    for (group, ids) in [("periphery", &periph), ("bulk", &bulk)] {
        let flags: Vec<(bool, &str)> = ids
            .iter()
            .map(|&id| (radial(id), last.cells[&id].population.as_str()))
            .collect();
        let mut rows: BTreeMap<usize, (String, usize, usize)> = BTreeMap::new();
        rows.insert(
            0,
            (
                "all".into(),
                flags.len(),
                flags.iter().filter(|f| f.0).count(),
            ),
        );
        for (k, p) in populations.iter().enumerate() {
            let of: Vec<_> = flags.iter().filter(|f| f.1 == p).collect();
            rows.insert(
                k + 1,
                (p.clone(), of.len(), of.iter().filter(|f| f.0).count()),
            );
        }
        for (pop, n, r) in rows.values() {
            let (p, se) = if *n > 0 {
                let p = *r as f64 / *n as f64;
                (
                    format!("{p}"),
                    format!("{}", (p * (1.0 - p) / *n as f64).sqrt()),
                )
            } else {
                (String::new(), String::new())
            };
            let _ = writeln!(text, "{group},{pop},{n},{r},{p},{se}");
        }
        summary.push((
            group.to_string(),
            flags.len(),
            flags.iter().filter(|f| f.0).count(),
        ));
    }
    write("radial_history.csv", &text)?;
    Ok(LineageSummary {
        out: out_dir,
        frames: frames.len(),
        traced: traced.len(),
        radial: summary,
        excluded: excluded_cells,
    })
}

#[cfg(test)]
mod tests {
    use super::sustained_above;

    #[test]
    fn a_lineage_must_stay_above_the_threshold_for_the_whole_window() {
        let s = |v: &[f64]| -> Vec<(f64, f64)> {
            v.iter()
                .enumerate()
                .map(|(k, &x)| (k as f64 * 0.5, x))
                .collect()
        };
        // Samples every T/2: a window of 2 T needs five in a row.
        assert!(sustained_above(&s(&[0.9, 0.9, 0.9, 0.9, 0.9]), 0.8, 2.0));
        assert!(!sustained_above(&s(&[0.9, 0.9, 0.9, 0.9, 0.7]), 0.8, 2.0));
        assert!(!sustained_above(
            &s(&[0.9, 0.9, 0.7, 0.9, 0.9, 0.9]),
            0.8,
            2.0
        ));
        assert!(sustained_above(
            &s(&[0.1, 0.9, 0.9, 0.9, 0.9, 0.9]),
            0.8,
            2.0
        ));
        assert!(!sustained_above(&[], 0.8, 2.0));
    }
}
