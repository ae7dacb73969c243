//! The speed–accuracy comparison of the steppers (`colony accuracy`).
//!
//! For one scenario and seed, every run stops at the same `t/T`:
//!
//! 1. **Reference**: the reference method (default Heun, second order, at the
//!    scenario's own step, the paper's 0.005). **Convergence check**: the
//!    reference method again at twice its step. Heun's error at `dt` is a
//!    third of the difference between the two (second order), so the
//!    `reference-check` row of `accuracy.csv` bounds how exact the reference
//!    is: errors of the ladder below that row's are not resolved.
//! 2. **Seed band**: the reference method at further seeds. The spread
//!    (sample standard deviation over seeds) of each observable at the end
//!    is what the science cannot distinguish: a method whose error is below
//!    it is as good as exact for that observable.
//! 3. **Ladder**: every method over its step sizes (tolerances for the
//!    adaptive method). A run that fails (the step guard of the scenario
//!    trips, exit code 3 in a normal run) is recorded as unstable.
//!
//! 4. **Ensembles** (`ladder_seeds` > 1): every rung of the ladder also runs
//!    at the band's seeds (`seed + 1, …`, so each of its runs starts from the
//!    same cells as one reference run). Over a few division times a
//!    colony's mechanics is chaotic: two runs of one method at two steps
//!    end as far apart as two seeds, so one run's observable error is about
//!    one seed-to-seed spread for every method, the reference's own check
//!    included. What can still be compared is the *bias*: the difference of
//!    a rung's ensemble mean from the reference ensemble's mean, with its
//!    standard error (and the paired one, of the seed-by-seed differences).
//!    `ensemble.csv` gives them per observable, and whether
//!    the bias lies inside the seed-to-seed spread; with few seeds the
//!    standard error is a large part of the spread, so read the two together.
//!
//! Errors are measured on the last frame (every run writes a snapshot
//! there): cells are matched by id (ids are structural, so the same cells
//! exist in every run, up to divisions that fall between the step ends of
//! two methods), `position_rms` is the RMS distance between matched cells'
//! centres in `d`, `orientation_rms` the RMS of their axis-angle difference
//! (nematic: wrapped into `(−π/2, π/2]`), and each observable's error is the
//! absolute difference of its last value from the reference's.

use crate::engine::InterruptFlag;
use crate::progress::ProgressMode;
use crate::run::{Overrides, RunError, RunOptions, run};
use crate::scenario::{PluginRegistry, Scenario};
use std::collections::{BTreeMap, HashMap};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// One run of the comparison: a method and its step or tolerance.
#[derive(Clone, Debug, PartialEq)]
pub struct Rung {
    /// Stepper name (`euler`, `heun`, `rkc`, `adaptive-heun`, `adaptive-rkc`,
    /// `backward-euler`, `adaptive-backward-euler`), or one of [`NORMED_METHODS`]
    /// with a norm's suffix ([`normed_method`], e.g. [`ADAPTIVE_RKC_MAX`]).
    pub method: String,
    /// Fixed step, or an adaptive method's first step (time units).
    pub dt: Option<f64>,
    /// Tolerance of an adaptive method.
    pub tolerance: Option<f64>,
}

/// The method name of adaptive-rkc with the max error norm (every cell's
/// error bounded) in a ladder, its tables and its run folders.
pub const ADAPTIVE_RKC_MAX: &str = "adaptive-rkc-max";

/// The adaptive methods whose error norm a ladder can set. A rung named
/// with a norm's suffix ([`normed_method`]), such as
/// `adaptive-rkc1-population-rms`, runs adaptive-rkc1 with
/// [`ErrorNorm::PopulationRms`](crate::integrate::ErrorNorm::PopulationRms),
/// under that name in the tables, charts and run folders.
pub const NORMED_METHODS: [&str; 2] = ["adaptive-rkc", "adaptive-rkc1"];

/// The method name of a rung that runs `method` with `norm`: the method's
/// own name for the default (rms), else the method and the norm's name
/// ([`ErrorNorm::name`](crate::integrate::ErrorNorm::name)).
pub fn normed_method(method: &str, norm: crate::integrate::ErrorNorm) -> String {
    if norm == crate::integrate::ErrorNorm::default() {
        method.to_string()
    } else {
        format!("{method}-{}", norm.name())
    }
}

impl Rung {
    /// The stepper to run and the error norm to impose, if any.
    fn stepper(&self) -> (String, Option<crate::integrate::ErrorNorm>) {
        use crate::integrate::ErrorNorm;
        for method in NORMED_METHODS {
            for norm in ErrorNorm::ALL
                .into_iter()
                .filter(|&n| n != ErrorNorm::default())
            {
                if self.method == normed_method(method, norm) {
                    return (method.into(), Some(norm));
                }
            }
        }
        (self.method.clone(), None)
    }

    fn label(&self) -> String {
        let mut s = self.method.clone();
        if let Some(t) = self.tolerance {
            let _ = write!(s, "_tol{t:e}");
        } else if let Some(dt) = self.dt {
            let _ = write!(s, "_dt{dt}");
        }
        s
    }
}

/// The default ladder for a scenario whose own step is `dt0`.
pub fn default_ladder(dt0: f64) -> Vec<Rung> {
    let fixed = |m: &str, factors: &[f64]| {
        factors
            .iter()
            .map(|f| Rung {
                method: m.into(),
                dt: Some(dt0 * f),
                tolerance: None,
            })
            .collect::<Vec<_>>()
    };
    let mut out = fixed("euler", &[1.0, 2.0, 4.0, 8.0]);
    out.extend(fixed("heun", &[2.0, 4.0, 8.0]));
    out.extend(fixed("rkc", &[10.0, 40.0, 160.0, 640.0]));
    out.extend([1e-3, 1e-4, 1e-5].iter().map(|&t| Rung {
        method: "adaptive-heun".into(),
        dt: Some(dt0),
        tolerance: Some(t),
    }));
    out.extend([3e-2, 1e-2, 1e-3, 1e-5].iter().map(|&t| Rung {
        method: "adaptive-rkc".into(),
        dt: Some(dt0),
        tolerance: Some(t),
    }));
    out.extend([3e-2, 1e-2, 1e-3].iter().map(|&t| Rung {
        method: "adaptive-rkc1".into(),
        dt: Some(dt0),
        tolerance: Some(t),
    }));
    out.extend(fixed("backward-euler", &[400.0, 1600.0]));
    out.extend([1e-2, 1e-3].iter().map(|&t| Rung {
        method: "adaptive-backward-euler".into(),
        dt: Some(dt0),
        tolerance: Some(t),
    }));
    out
}

/// What `colony accuracy` does.
#[derive(Clone, Debug)]
pub struct AccuracyOptions {
    /// Output folder.
    pub out: PathBuf,
    /// Replace an earlier comparison in `out`.
    pub force: bool,
    /// Go on with an earlier comparison in `out`: read back each run whose
    /// folder holds a completed run with the same resolved settings
    /// ([`is_completed_run`]), and run the rest.
    pub resume: bool,
    /// `t/T` at which every run stops and is compared.
    pub until_time: f64,
    /// The seed of the comparison; the band adds `seed + 1, …`.
    pub seed: Option<u64>,
    /// Seeds of the band, the comparison's own included (at least 2).
    pub band_seeds: usize,
    /// Seeds of each ladder rung (1: the comparison's seed only; more: the
    /// band's seeds too, at most `band_seeds`), for `ensemble.csv`.
    pub ladder_seeds: usize,
    /// Reference method and step (`None`: Heun at the scenario's step).
    pub reference: Option<Rung>,
    /// The ladder (`None`: [`default_ladder`]).
    pub ladder: Option<Vec<Rung>>,
    /// Force-kernel threads of each run.
    pub threads: usize,
    /// Print a line per run on stderr.
    pub verbose: bool,
    /// Set to stop early (Ctrl-C).
    pub interrupt: InterruptFlag,
}

/// The outcome of one run.
#[derive(Clone, Debug)]
pub struct RunResult {
    /// What ran.
    pub rung: Rung,
    /// Its seed.
    pub seed: u64,
    /// `None` when it completed; the failure otherwise.
    pub failure: Option<String>,
    /// Wall seconds of the stepping loop (the sum over the frames of
    /// `timing.csv`).
    pub wall: Duration,
    /// Steps taken.
    pub steps: u64,
    /// Force evaluations (sum of `timing.csv`).
    pub evaluations: u64,
    /// Rejected trial steps.
    pub rejected: u64,
    /// Last frame: id → (x, y, theta).
    pub cells: HashMap<u64, (f64, f64, f64)>,
    /// Last row of `observables.csv`: the compared observables.
    pub observables: BTreeMap<String, f64>,
    /// Read back from an earlier comparison (`resume`) instead of run.
    pub reused: bool,
}

/// Observables the comparison reports (columns of `observables.csv` whose
/// names start with one of these).
pub const COMPARED: [&str; 6] = [
    "radial_order",
    "heterozygosity",
    "periphery_fraction",
    "nematic_order",
    "correlation_length",
    "tracer_depth",
];

fn last_snapshot(dir: &Path) -> Option<PathBuf> {
    crate::render::snapshot_files(dir)
        .ok()?
        .pop()
        .map(|(_, p)| p)
}

fn read_cells(path: &Path) -> Result<HashMap<u64, (f64, f64, f64)>, RunError> {
    let snap = crate::snapshot::Frame::read(path)?;
    let ids = snap
        .required_ids()
        .map_err(|e| RunError::Input(e.in_file(path)))?;
    Ok(ids
        .into_iter()
        .enumerate()
        .map(|(k, id)| (id, (snap.x[k], snap.y[k], snap.theta[k])))
        .collect())
}

fn last_observables(path: &Path) -> BTreeMap<String, f64> {
    let mut out = BTreeMap::new();
    let Ok(mut r) = csv::Reader::from_path(path) else {
        return out;
    };
    let Ok(h) = r.headers().cloned() else {
        return out;
    };
    let Some(last) = r.records().flatten().last() else {
        return out;
    };
    for (k, name) in h.iter().enumerate() {
        if COMPARED.iter().any(|c| name.starts_with(c))
            && let Ok(v) = last[k].parse::<f64>()
        {
            out.insert(name.to_string(), v);
        }
    }
    out
}

/// Run `rung` at `seed` into `dir`.
fn run_one(
    path: &Path,
    registry: &PluginRegistry,
    rung: &Rung,
    seed: Option<u64>,
    dir: &Path,
    opts: &AccuracyOptions,
) -> Result<RunResult, RunError> {
    let (stepper, error_norm) = rung.stepper();
    let prepared = || -> Result<Scenario, RunError> {
        let mut scenario = Scenario::load(path, registry)?;
        Overrides {
            seed,
            until_cells: None,
            until_time: Some(opts.until_time),
            stepper: Some(stepper.clone()),
            dt: rung.dt,
            tolerance: rung.tolerance,
            error_norm,
        }
        .apply(&mut scenario)?;
        scenario.resolve()?;
        Ok(scenario)
    };
    let mut scenario = prepared()?;
    let seed = scenario.settings.seed;
    // `run.ron` records what the plugins derive as the app is built (a
    // tracer ring's centre from the droplet inside it), so the earlier run
    // is compared with a scenario built the same way (placement and
    // pre-growth only: a small cost against a run).
    let reused = opts.resume && {
        let mut built = prepared()?;
        crate::run::build_app(&mut built, 1).is_ok()
            && is_completed_run(dir, &built.resolved_ron(), opts.until_time)
    };
    let failure = if reused {
        None
    } else {
        let run_opts = RunOptions {
            out: dir.to_path_buf(),
            force: opts.force || opts.resume,
            threads: opts.threads,
            progress: ProgressMode::Quiet,
            interrupt: opts.interrupt.clone(),
        };
        match run(&mut scenario, &run_opts) {
            Ok(s) if s.interrupted => return Err(RunError::Input("interrupted".into())),
            Ok(_) => None,
            Err(RunError::Simulation(m)) => Some(m),
            Err(e) => return Err(e),
        }
    };
    // Wall time and steps from the frames the run wrote (up to the failure,
    // for one that failed), whether it ran now or in an earlier comparison.
    let timing = read_timing(dir).unwrap_or_default();
    let (wall, steps) = (timing.wall, timing.steps);
    let wall = Duration::from_secs_f64(if wall.is_finite() { wall.max(0.0) } else { 0.0 });
    let (evaluations, rejected) = (timing.evaluations, timing.rejected);
    let cells = match (&failure, last_snapshot(dir)) {
        (None, Some(p)) => read_cells(&p)?,
        _ => HashMap::new(),
    };
    let observables = if failure.is_none() {
        last_observables(&dir.join("observables.csv"))
    } else {
        BTreeMap::new()
    };
    Ok(RunResult {
        rung: rung.clone(),
        seed,
        failure,
        wall,
        steps,
        evaluations,
        rejected,
        cells,
        observables,
        reused,
    })
}

/// How far a run got and what it cost, from its `timing.csv`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Timing {
    /// Wall seconds of the stepping loop (the sum over frames).
    wall: f64,
    /// Steps to the last frame.
    steps: u64,
    /// The last frame's `t/T`.
    t: f64,
    /// Force evaluations and rejected steps, summed over frames (0 where
    /// the file has no such column).
    evaluations: u64,
    rejected: u64,
}

/// The run in `dir`'s [`Timing`], read in one pass over its `timing.csv`;
/// `None` without the file, a frame, or a readable wall, step or time.
fn read_timing(dir: &Path) -> Option<Timing> {
    let mut r = csv::Reader::from_path(dir.join("timing.csv")).ok()?;
    let h = r.headers().ok()?.clone();
    let col = |c: &str| h.iter().position(|x| x == c);
    let (ct, cw, cs) = (col("t_over_T")?, col("wall_s")?, col("step")?);
    let (ce, cr) = (col("force_evaluations"), col("rejected_steps"));
    let count = |rec: &csv::StringRecord, c: Option<usize>| {
        c.and_then(|c| rec[c].parse::<u64>().ok()).unwrap_or(0)
    };
    let mut out = Timing::default();
    let mut frames = 0;
    for rec in r.records() {
        let rec = rec.ok()?;
        out.wall += rec[cw].parse::<f64>().ok()?;
        out.t = rec[ct].parse::<f64>().ok()?;
        out.steps = rec[cs].parse::<u64>().ok()?;
        out.evaluations += count(&rec, ce);
        out.rejected += count(&rec, cr);
        frames += 1;
    }
    (frames > 0).then_some(out)
}

/// Whether `dir` holds a completed run of the scenario whose resolved
/// settings are `resolved` (its `run.ron` without the comment lines, which
/// name the build) that reached `until_time`; when not (no run, other
/// settings, or a run that failed or was interrupted before `until_time`),
/// it must be run again.
pub fn is_completed_run(dir: &Path, resolved: &str, until_time: f64) -> bool {
    let strip = |s: &str| -> String {
        s.lines()
            .filter(|l| !l.trim_start().starts_with("//"))
            .map(str::trim_end)
            .collect::<Vec<_>>()
            .join("\n")
            .trim()
            .to_string()
    };
    let Ok(earlier) = std::fs::read_to_string(dir.join("run.ron")) else {
        return false;
    };
    // The last frame of a completed run is the stop itself; one that failed
    // or was interrupted ends earlier. Frames are written with full
    // precision, so a relative slack of 1e-9 only absorbs rounding.
    strip(&earlier) == strip(resolved)
        && read_timing(dir).is_some_and(|t| {
            t.wall.is_finite() && t.wall >= 0.0 && t.t >= until_time * (1.0 - 1e-9)
        })
        && last_snapshot(dir).is_some()
        && !last_observables(&dir.join("observables.csv")).is_empty()
}

/// RMS position and orientation differences of the cells both runs have,
/// and how many matched.
pub fn trajectory_error(
    a: &HashMap<u64, (f64, f64, f64)>,
    b: &HashMap<u64, (f64, f64, f64)>,
) -> (Option<f64>, Option<f64>, usize) {
    let (mut p, mut o, mut n) = (0.0, 0.0, 0usize);
    for (id, &(x, y, t)) in a {
        if let Some(&(x2, y2, t2)) = b.get(id) {
            p += (x - x2).powi(2) + (y - y2).powi(2);
            let mut d = (t - t2).rem_euclid(std::f64::consts::PI);
            if d > std::f64::consts::FRAC_PI_2 {
                d -= std::f64::consts::PI;
            }
            o += d * d;
            n += 1;
        }
    }
    if n == 0 {
        (None, None, 0)
    } else {
        (Some((p / n as f64).sqrt()), Some((o / n as f64).sqrt()), n)
    }
}

/// The outcome of the comparison.
#[derive(Clone, Debug)]
pub struct AccuracyReport {
    /// The reference run.
    pub reference: RunResult,
    /// The convergence check (reference method at twice its step).
    pub check: RunResult,
    /// Band runs (other seeds).
    pub band: Vec<RunResult>,
    /// The ladder.
    pub ladder: Vec<RunResult>,
    /// Each ladder rung's runs at the further seeds (empty with one seed).
    pub ensembles: Vec<Vec<RunResult>>,
    /// Seed-to-seed spread of each observable: (mean, standard deviation, seeds).
    pub spread: BTreeMap<String, (f64, f64, usize)>,
}

/// Run the comparison for the scenario at `path` and write `accuracy.csv`
/// and `band.csv` into `opts.out`.
pub fn compare(
    path: &Path,
    registry: &PluginRegistry,
    opts: &AccuracyOptions,
) -> Result<AccuracyReport, RunError> {
    if !(opts.until_time.is_finite() && opts.until_time > 0.0) {
        return Err(RunError::Input(format!(
            "accuracy: --until-time must be a finite number > 0 (got {})",
            opts.until_time
        )));
    }
    if opts.band_seeds < 2 {
        return Err(RunError::Input(
            "accuracy: --band-seeds must be at least 2 (a spread needs two seeds)".into(),
        ));
    }
    if opts.ladder_seeds < 1 || opts.ladder_seeds > opts.band_seeds {
        return Err(RunError::Input(format!(
            "accuracy: --ladder-seeds must be between 1 and --band-seeds = {} (the rungs run at the band's seeds; got {})",
            opts.band_seeds, opts.ladder_seeds
        )));
    }
    crate::run::prepare_output_dir(&opts.out, opts.force || opts.resume)?;
    let base = Scenario::load(path, registry)?;
    let dt0 = base.settings.stepper.dt();
    let seed0 = opts.seed.unwrap_or(base.settings.seed);
    let d = base.settings.physics.width;
    let reference = opts.reference.clone().unwrap_or(Rung {
        method: "heun".into(),
        dt: Some(dt0),
        tolerance: None,
    });
    let ladder = opts.ladder.clone().unwrap_or_else(|| default_ladder(dt0));
    let runs = opts.out.join("runs");
    let say = |m: &str| {
        if opts.verbose {
            eprintln!("colony accuracy: {m}");
        }
    };
    let go = |rung: &Rung, seed: u64, tag: &str| -> Result<RunResult, RunError> {
        let dir = runs.join(format!("{tag}{}_seed{seed}", rung.label()));
        let r = run_one(path, registry, rung, Some(seed), &dir, opts)?;
        say(&format!(
            "{tag}{} seed {seed}: {} in {:.1} s, {} steps{}",
            rung.label(),
            r.failure.as_deref().map_or("done", |_| "FAILED"),
            r.wall.as_secs_f64(),
            r.steps,
            if r.reused {
                " (read back from the earlier run)"
            } else {
                ""
            }
        ));
        Ok(r)
    };
    let reference_run = go(&reference, seed0, "reference_")?;
    if let Some(f) = &reference_run.failure {
        return Err(RunError::Simulation(format!(
            "accuracy: the reference run ({}) failed: {f}",
            reference.label()
        )));
    }
    let check_rung = Rung {
        dt: reference.dt.map(|dt| 2.0 * dt),
        tolerance: reference.tolerance.map(|t| 4.0 * t),
        ..reference.clone()
    };
    let check = go(&check_rung, seed0, "check_")?;
    let mut band = Vec::new();
    for k in 1..opts.band_seeds as u64 {
        band.push(go(&reference, seed0 + k, "band_")?);
    }
    let mut ladder_runs = Vec::new();
    let mut ensembles = Vec::new();
    for rung in &ladder {
        // A rung that is the reference itself (e.g. euler at the paper's step
        // as both) would repeat the reference's runs bit for bit: reuse them.
        let at = |k: u64| -> Result<RunResult, RunError> {
            if *rung == reference {
                say(&format!(
                    "{} seed {}: the reference's run, reused",
                    rung.label(),
                    seed0 + k
                ));
                Ok(if k == 0 {
                    reference_run.clone()
                } else {
                    band[k as usize - 1].clone()
                })
            } else {
                go(rung, seed0 + k, "")
            }
        };
        ladder_runs.push(at(0)?);
        let mut more = Vec::new();
        for k in 1..opts.ladder_seeds as u64 {
            more.push(at(k)?);
        }
        ensembles.push(more);
    }
    // Spread over seeds of each observable.
    let mut spread = BTreeMap::new();
    for name in reference_run.observables.keys() {
        let vals: Vec<f64> = std::iter::once(&reference_run)
            .chain(band.iter())
            .filter_map(|r| r.observables.get(name).copied())
            .collect();
        if vals.len() >= 2 {
            let (mean, sd) = mean_sd(&vals);
            spread.insert(name.clone(), (mean, sd, vals.len()));
        }
    }
    let report = AccuracyReport {
        reference: reference_run,
        check,
        band,
        ladder: ladder_runs,
        ensembles,
        spread,
    };
    write_tables(&report, d, &opts.out)?;
    if opts.ladder_seeds > 1 {
        let rows = ensemble_rows(&report);
        write_ensemble(&rows, &opts.out)?;
        say(&ensemble_verdict(&rows));
    }
    write_charts(&report, d, &opts.out)?;
    Ok(report)
}

/// The observables charted against cost, when the runs measured them.
pub const CHARTED: [&str; 6] = [
    "radial_order",
    "heterozygosity_balanced",
    "periphery_fraction_A",
    "periphery_fraction_B",
    "nematic_order",
    "correlation_length",
];

/// `accuracy.png`/`.svg` (trajectory error against wall time) and
/// `accuracy_<observable>.png`/`.svg` (each observable's error, with its
/// seed-to-seed spread as a band).
fn write_charts(report: &AccuracyReport, d: f64, out: &Path) -> Result<(), RunError> {
    use crate::chart::{Chart, Marker, Scale, Series};
    let mut methods: Vec<&str> = Vec::new();
    for r in &report.ladder {
        if !methods.contains(&r.rung.method.as_str()) {
            methods.push(&r.rung.method);
        }
    }
    let save = |chart: &Chart, stem: &str| -> Result<(), RunError> {
        for ext in ["png", "svg"] {
            let path = out.join(format!("{stem}.{ext}"));
            chart
                .save(&path)
                .map_err(|e| RunError::Io(format!("{}: {e}", path.display())))?;
        }
        Ok(())
    };
    let points = |method: &str, y: &dyn Fn(&RunResult) -> Option<f64>| -> Vec<(f64, f64)> {
        let mut pts: Vec<(f64, f64)> = report
            .ladder
            .iter()
            .filter(|r| r.rung.method == method && r.failure.is_none())
            .filter_map(|r| y(r).map(|v| (r.wall.as_secs_f64(), v)))
            .collect();
        pts.sort_by(|a, b| a.0.total_cmp(&b.0));
        pts
    };
    let (check, _, _) = trajectory_error(&report.check.cells, &report.reference.cells);
    let mut chart = Chart::new("Trajectory error against cost")
        .x_axis("wall seconds", Scale::Log)
        .y_axis("RMS position error at the end (d)", Scale::Log);
    for (k, m) in methods.iter().enumerate() {
        let pts = points(m, &|r| {
            trajectory_error(&r.cells, &report.reference.cells)
                .0
                .map(|p| p / d)
        });
        chart = chart.series(Series::line(*m, pts).with_marker(Marker::ALL[k % Marker::ALL.len()]));
    }
    if let Some(c) = check.map(|c| c / d).filter(|c| *c > 0.0) {
        chart = chart.band("below the reference check (not resolved)", c * 1e-3, c);
    }
    save(&chart, "accuracy")?;
    for name in CHARTED {
        let Some(&(_, spread, seeds)) = report.spread.get(name) else {
            continue;
        };
        if spread <= 0.0 {
            continue;
        }
        // Errors of exactly 0 (a discrete observable that came out the same)
        // cannot sit on a log axis: they are drawn at the floor.
        let floor = spread * 1e-4;
        let reference = report.reference.observables.get(name).copied();
        let mut chart = Chart::new(format!("{name}: error against cost"))
            .x_axis("wall seconds", Scale::Log)
            .y_axis(
                format!(
                    "|error| at the end (0 drawn at {})",
                    crate::chart::format_tick(floor)
                ),
                Scale::Log,
            )
            .band(
                format!("seed-to-seed spread ({seeds} seeds)"),
                floor,
                spread,
            );
        for (k, m) in methods.iter().enumerate() {
            let pts = points(m, &|r| {
                let v = r.observables.get(name)?;
                Some((v - reference?).abs().max(floor))
            });
            chart =
                chart.series(Series::line(*m, pts).with_marker(Marker::ALL[k % Marker::ALL.len()]));
        }
        save(&chart, &format!("accuracy_{name}"))?;
    }
    Ok(())
}

/// One ladder rung over its seeds, against the reference ensemble.
#[derive(Clone, Debug, PartialEq)]
pub struct EnsembleRow {
    /// What ran.
    pub rung: Rung,
    /// Seeds run, and how many of them completed.
    pub seeds: usize,
    /// Seeds that completed.
    pub stable: usize,
    /// Mean wall seconds of the completed runs.
    pub mean_wall_s: f64,
    /// Per observable: (ensemble mean, bias against the reference ensemble's
    /// mean, standard error of the bias, seed-to-seed spread of the reference).
    pub observables: BTreeMap<String, (f64, f64, f64, f64)>,
    /// Per observable, the paired standard error: of the mean difference
    /// between the rung's and the reference's run at the same seed, over
    /// the seeds both completed (NaN below two). Runs at one seed start
    /// from the same cells, and their observables stay correlated for
    /// several division times, so this is often much smaller than the
    /// unpaired standard error; a bias many paired standard errors from 0 is
    /// the method's, even when it is inside the band.
    pub paired_se: BTreeMap<String, f64>,
}

impl EnsembleRow {
    /// Whether every observable's bias lies inside its seed-to-seed spread
    /// (and every seed completed).
    pub fn within_band(&self) -> bool {
        self.stable == self.seeds
            && !self.observables.is_empty()
            && self
                .observables
                .values()
                .all(|&(_, bias, _, spread)| bias.abs() <= spread)
    }
}

fn mean_sd(vals: &[f64]) -> (f64, f64) {
    let n = vals.len() as f64;
    let mean = vals.iter().sum::<f64>() / n;
    let var = if vals.len() > 1 {
        vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (mean, var.sqrt())
}

/// The ensemble of each rung against the reference's (the reference run and
/// the band, whose mean and spread [`AccuracyReport::spread`] holds),
/// observable by observable.
pub fn ensemble_rows(report: &AccuracyReport) -> Vec<EnsembleRow> {
    report
        .ladder
        .iter()
        .zip(&report.ensembles)
        .map(|(first, more)| {
            let runs: Vec<&RunResult> = std::iter::once(first).chain(more.iter()).collect();
            let done: Vec<&&RunResult> = runs.iter().filter(|r| r.failure.is_none()).collect();
            let walls: Vec<f64> = done.iter().map(|r| r.wall.as_secs_f64()).collect();
            let reference_at = |seed: u64| {
                std::iter::once(&report.reference)
                    .chain(report.band.iter())
                    .find(|r| r.seed == seed && r.failure.is_none())
            };
            let mut observables = BTreeMap::new();
            let mut paired_se = BTreeMap::new();
            for (name, &(mr, sdr, nr)) in &report.spread {
                let diffs: Vec<f64> = done
                    .iter()
                    .filter_map(|r| {
                        let own = r.observables.get(name)?;
                        let other = reference_at(r.seed)?.observables.get(name)?;
                        Some(own - other)
                    })
                    .collect();
                let se = if diffs.len() >= 2 {
                    mean_sd(&diffs).1 / (diffs.len() as f64).sqrt()
                } else {
                    f64::NAN
                };
                paired_se.insert(name.clone(), se);
                let vals: Vec<f64> = done
                    .iter()
                    .filter_map(|r| r.observables.get(name).copied())
                    .collect();
                if vals.is_empty() {
                    continue;
                }
                let (m, sd) = mean_sd(&vals);
                let se = (sd * sd / vals.len() as f64 + sdr * sdr / nr as f64).sqrt();
                observables.insert(name.clone(), (m, m - mr, se, sdr));
            }
            EnsembleRow {
                rung: first.rung.clone(),
                seeds: runs.len(),
                stable: done.len(),
                mean_wall_s: if walls.is_empty() {
                    f64::NAN
                } else {
                    walls.iter().sum::<f64>() / walls.len() as f64
                },
                observables,
                paired_se,
            }
        })
        .collect()
}

/// The line that names the fastest rung whose ensemble biases all lie
/// inside the band, with its speed against the first `euler` rung.
pub fn ensemble_verdict(rows: &[EnsembleRow]) -> String {
    let euler = rows
        .iter()
        .find(|r| r.rung.method == "euler" && r.stable == r.seeds);
    let best = rows
        .iter()
        .filter(|r| r.within_band())
        .min_by(|a, b| a.mean_wall_s.total_cmp(&b.mean_wall_s));
    match (best, euler) {
        (None, _) => {
            "no rung has every observable's ensemble bias inside the seed-to-seed band".into()
        }
        (Some(b), Some(e)) => format!(
            "fastest rung with every ensemble bias inside the band: {} ({:.1} s per run), {:.1}x faster than {} ({:.1} s)",
            b.rung.label(),
            b.mean_wall_s,
            e.mean_wall_s / b.mean_wall_s,
            e.rung.label(),
            e.mean_wall_s
        ),
        (Some(b), None) => format!(
            "fastest rung with every ensemble bias inside the band: {} ({:.1} s per run)",
            b.rung.label(),
            b.mean_wall_s
        ),
    }
}

/// Write `ensemble.csv`.
fn write_ensemble(rows: &[EnsembleRow], out: &Path) -> Result<(), RunError> {
    let names: Vec<&String> = rows
        .iter()
        .flat_map(|r| r.observables.keys())
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    let mut text = String::from("method,dt,tolerance,seeds,stable_seeds,mean_wall_s,within_band");
    for n in &names {
        let _ = write!(
            text,
            ",{n}_mean,{n}_bias,{n}_bias_se,{n}_spread,{n}_paired_se"
        );
    }
    text.push('\n');
    for r in rows {
        let _ = write!(
            text,
            "{},{},{},{},{},{},{}",
            r.rung.method,
            fmt_opt(r.rung.dt),
            fmt_opt(r.rung.tolerance),
            r.seeds,
            r.stable,
            fmt_opt(Some(r.mean_wall_s)),
            u8::from(r.within_band())
        );
        for n in &names {
            match r.observables.get(*n) {
                Some(&(m, b, se, sp)) => {
                    let paired = fmt_opt(r.paired_se.get(*n).copied());
                    let _ = write!(text, ",{m},{b},{se},{sp},{paired}");
                }
                None => text.push_str(",,,,,"),
            }
        }
        text.push('\n');
    }
    let path = out.join("ensemble.csv");
    std::fs::write(&path, text).map_err(|e| RunError::Io(format!("{}: {e}", path.display())))
}

fn fmt_opt(v: Option<f64>) -> String {
    v.filter(|x| x.is_finite())
        .map(|x| x.to_string())
        .unwrap_or_default()
}

/// Write `accuracy.csv` and `band.csv`.
fn write_tables(report: &AccuracyReport, d: f64, out: &Path) -> Result<(), RunError> {
    let names: Vec<&String> = report.reference.observables.keys().collect();
    let mut text = String::from(
        "role,method,dt,tolerance,seed,stable,wall_s,force_evaluations,steps,rejected_steps,cells,matched_cells,position_rms,orientation_rms",
    );
    for n in &names {
        let _ = write!(text, ",{n},{n}_error");
    }
    text.push('\n');
    let reference = &report.reference;
    let rows = std::iter::once(("reference", reference))
        .chain(std::iter::once(("reference-check", &report.check)))
        .chain(report.ladder.iter().map(|r| ("ladder", r)));
    for (role, r) in rows {
        let (pos, ori, matched) = trajectory_error(&r.cells, &reference.cells);
        let stable = r.failure.is_none();
        let _ = write!(
            text,
            "{role},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            r.rung.method,
            fmt_opt(r.rung.dt),
            fmt_opt(r.rung.tolerance),
            r.seed,
            u8::from(stable),
            if stable {
                r.wall.as_secs_f64().to_string()
            } else {
                String::new()
            },
            r.evaluations,
            r.steps,
            r.rejected,
            r.cells.len(),
            matched,
            fmt_opt(pos.map(|p| p / d)),
            fmt_opt(ori),
        );
        for n in &names {
            let v = r.observables.get(*n).copied();
            let e = v.map(|v| (v - reference.observables[*n]).abs());
            let _ = write!(text, ",{},{}", fmt_opt(v), fmt_opt(e));
        }
        text.push('\n');
    }
    let path = out.join("accuracy.csv");
    std::fs::write(&path, text).map_err(|e| RunError::Io(format!("{}: {e}", path.display())))?;
    let mut text = String::from("observable,mean,spread,seeds\n");
    for (n, (m, s, k)) in &report.spread {
        let _ = writeln!(text, "{n},{m},{s},{k}");
    }
    let path = out.join("band.csv");
    std::fs::write(&path, text).map_err(|e| RunError::Io(format!("{}: {e}", path.display())))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::{ADAPTIVE_RKC_MAX, Rung, normed_method};
    use crate::integrate::ErrorNorm;

    fn rung(method: &str) -> Rung {
        Rung {
            method: method.into(),
            dt: Some(0.005),
            tolerance: Some(1e-2),
        }
    }

    /// A rung named with a norm runs its method with that norm; the
    /// method's own name is its default norm, and other names are steppers
    /// as they stand.
    #[test]
    fn a_rung_named_with_a_norm_runs_its_method_with_it() {
        assert_eq!(
            normed_method("adaptive-rkc", ErrorNorm::Max),
            ADAPTIVE_RKC_MAX
        );
        assert_eq!(
            normed_method("adaptive-rkc1", ErrorNorm::Rms),
            "adaptive-rkc1"
        );
        for method in ["adaptive-rkc", "adaptive-rkc1"] {
            for norm in [ErrorNorm::Max, ErrorNorm::PopulationRms] {
                let named = normed_method(method, norm);
                assert_ne!(named, method);
                assert_eq!(rung(&named).stepper(), (method.to_string(), Some(norm)));
            }
            assert_eq!(rung(method).stepper(), (method.to_string(), None));
        }
        assert_eq!(
            rung("adaptive-rkc1-population-rms").stepper(),
            ("adaptive-rkc1".to_string(), Some(ErrorNorm::PopulationRms))
        );
        assert_eq!(rung("euler").stepper(), ("euler".to_string(), None));
        // Not a norm's suffix: passed on, for the stepper's parser to refuse.
        assert_eq!(
            rung("adaptive-rkc-l2").stepper(),
            ("adaptive-rkc-l2".to_string(), None)
        );
    }
}
