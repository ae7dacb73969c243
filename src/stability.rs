//! Where each stepper stops being stable (`colony stability`): the largest
//! stable step (loosest tolerance for the adaptive method) against aspect
//! ratio and colony size.
//!
//! For each aspect ratio, a one-population colony is grown from the paper's
//! droplet of 50 cells with RKC (a robust method; its step is `--grow-dt`),
//! with a snapshot every 0.05 T. For each colony size the first snapshot
//! with at least that many cells is the probe's starting state: a real
//! growing colony, with the overlaps its own growth pressure sustains
//! (a freshly relaxed packing would be softer and flatter the picture).
//!
//! A probe restarts from that snapshot (`cells_from_file`) and runs one
//! method for `--probe-steps` steps of a fixed `dt` (for the adaptive method
//! a fixed time of `probe-steps × 0.005`). It is **unstable** when the step
//! guard trips: a non-finite value, an overlap above 0.5 d, or a rod's
//! outline moving more than 1 d in one step (looser than a normal run's 0.1 d, so
//! that only a breakdown counts, not a merely inaccurate step). Steps go up
//! by factors of 2 from the low end of each method's range until the first
//! unstable one; the largest stable step before it is reported.

use crate::run::{RunError, RunOptions, run};
use crate::scenario::{PluginRegistry, Scenario};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// What `colony stability` does.
#[derive(Clone, Debug)]
pub struct StabilityOptions {
    /// Output folder.
    pub out: PathBuf,
    /// Replace an earlier result in `out`.
    pub force: bool,
    /// Aspect ratios of the colonies.
    pub aspect_ratios: Vec<f64>,
    /// Colony sizes (cells) at which to probe.
    pub sizes: Vec<usize>,
    /// Methods to probe.
    pub methods: Vec<String>,
    /// Steps per probe.
    pub probe_steps: u64,
    /// RKC step used to grow the colonies.
    pub grow_dt: f64,
    /// Threads per run.
    pub threads: usize,
    /// Print a line per probe.
    pub verbose: bool,
}

/// One row of `stability.csv`.
#[derive(Clone, Debug, PartialEq)]
pub struct StabilityRow {
    /// Method.
    pub method: String,
    /// Aspect ratio.
    pub aspect_ratio: f64,
    /// The requested colony size.
    pub size: usize,
    /// Cells at the probe's start (the first snapshot with at least `size`).
    pub cells: usize,
    /// Largest stable step (tolerance for the adaptive method) on the ladder.
    pub largest_stable: Option<f64>,
    /// The first unstable one above it (`None`: stable up to the ladder's top).
    pub first_unstable: Option<f64>,
    /// What broke at `first_unstable`.
    pub failure: Option<String>,
}

/// The ladder of a method: `(dt, tolerance)` values from the low end up.
fn ladder(method: &str) -> Vec<(f64, Option<f64>)> {
    let geometric = |lo: f64, n: i32| (0..n).map(move |k| lo * 2f64.powi(k));
    match method {
        "euler" | "heun" => geometric(0.005, 12).map(|d| (d, None)).collect(),
        "rkc" | "backward-euler" => geometric(0.05, 14).map(|d| (d, None)).collect(),
        _ => (0..8)
            .map(|k| (0.005, format!("1e{}", k - 6).parse().ok()))
            .collect(),
    }
}

fn scenario_text(a: f64, stepper: &str, stop: &str, extra: &str, plugins: &str) -> String {
    format!(
        "(\n    populations: [(name: \"A\", aspect_ratio: {a})],\n    stepper: {stepper},\n    stop: {stop},\n    measurements: (),\n{extra}    plugins: [{plugins}],\n)\n"
    )
}

fn stepper_ron(method: &str, dt: f64, tol: Option<f64>) -> String {
    match method {
        "euler" => format!("Euler(dt: {dt})"),
        "heun" => format!("Heun(dt: {dt})"),
        "rkc" => format!("Rkc(dt: {dt})"),
        "adaptive-rkc" => format!("AdaptiveRkc(tolerance: {}, dt: {dt})", tol.unwrap_or(1e-2)),
        "adaptive-rkc1" => format!("AdaptiveRkc1(tolerance: {}, dt: {dt})", tol.unwrap_or(1e-2)),
        "backward-euler" => format!("BackwardEuler(dt: {dt})"),
        "adaptive-backward-euler" => format!(
            "AdaptiveBackwardEuler(tolerance: {}, dt: {dt})",
            tol.unwrap_or(1e-2)
        ),
        _ => format!("AdaptiveHeun(tolerance: {}, dt: {dt})", tol.unwrap_or(1e-6)),
    }
}

fn run_file(
    path: &Path,
    registry: &PluginRegistry,
    out: &Path,
    opts: &StabilityOptions,
) -> Result<Option<String>, RunError> {
    let mut scenario = Scenario::load(path, registry)?;
    scenario.resolve()?;
    let ro = RunOptions {
        out: out.to_path_buf(),
        force: true,
        threads: opts.threads,
        progress: crate::progress::ProgressMode::Quiet,
        interrupt: Default::default(),
    };
    match run(&mut scenario, &ro) {
        Ok(_) => Ok(None),
        Err(RunError::Simulation(m)) => Ok(Some(m)),
        Err(e) => Err(e),
    }
}

fn snapshot_with(dir: &Path, cells: usize) -> Option<(PathBuf, usize)> {
    for (_, f) in crate::render::snapshot_files(dir).ok()? {
        let n = std::fs::read_to_string(&f)
            .ok()?
            .lines()
            .count()
            .saturating_sub(1);
        if n >= cells {
            return Some((f, n));
        }
    }
    None
}

/// Grow the colonies, probe every method, and write `stability.csv`.
pub fn probe(
    registry: &PluginRegistry,
    opts: &StabilityOptions,
) -> Result<Vec<StabilityRow>, RunError> {
    if opts
        .aspect_ratios
        .iter()
        .any(|a| !(a.is_finite() && *a >= 1.0))
        || opts.sizes.iter().any(|&n| n <= 50)
        || opts.aspect_ratios.is_empty()
        || opts.sizes.is_empty()
    {
        return Err(RunError::Input(
            "stability: --aspect-ratios must be numbers ≥ 1 and --sizes cell counts above 50 (the droplet's start)".into(),
        ));
    }
    crate::run::prepare_output_dir(&opts.out, opts.force)?;
    let io = |p: &Path, e: std::io::Error| RunError::Io(format!("{}: {e}", p.display()));
    let max_size = *opts.sizes.iter().max().expect("non-empty");
    let mut rows = Vec::new();
    for &a in &opts.aspect_ratios {
        let dir = opts.out.join(format!("colony_a{a}"));
        std::fs::create_dir_all(&dir).map_err(|e| io(&dir, e))?;
        let grow = dir.join("grow.ron");
        std::fs::write(
            &grow,
            scenario_text(
                a,
                &stepper_ron("rkc", opts.grow_dt, None),
                &format!("(cells: {max_size})"),
                "    output: (frame_interval: 0.05, snapshot_interval: 0.05),\n",
                "droplet(counts: {\"A\": 50})",
            ),
        )
        .map_err(|e| io(&grow, e))?;
        if let Some(f) = run_file(&grow, registry, &dir.join("run"), opts)? {
            return Err(RunError::Simulation(format!(
                "stability: growing the a = {a} colony with rkc at dt = {} failed ({f}); try a smaller --grow-dt",
                opts.grow_dt
            )));
        }
        for &size in &opts.sizes {
            let (snap, cells) = snapshot_with(&dir.join("run"), size).ok_or_else(|| {
                RunError::Simulation(format!(
                    "stability: the a = {a} colony never reached {size} cells"
                ))
            })?;
            let snap = snap.canonicalize().map_err(|e| io(&snap, e))?;
            for method in &opts.methods {
                let mut row = StabilityRow {
                    method: method.clone(),
                    aspect_ratio: a,
                    size,
                    cells,
                    largest_stable: None,
                    first_unstable: None,
                    failure: None,
                };
                for (dt, tol) in ladder(method) {
                    let span = opts.probe_steps as f64 * dt
                        / crate::params::Physics::default().division_time;
                    let name = format!("probe_{size}_{method}_{}", tol.unwrap_or(dt));
                    let path = dir.join(format!("{name}.ron"));
                    std::fs::write(
                        &path,
                        scenario_text(
                            a,
                            &stepper_ron(method, dt, tol),
                            &format!("(time: {span})"),
                            &format!(
                                "    guard: (max_overlap: 0.5, max_displacement: 1.0),\n    output: (frame_interval: {span}, snapshot_interval: None),\n"
                            ),
                            &format!("cells_from_file(path: {:?})", snap.display().to_string()),
                        ),
                    )
                    .map_err(|e| io(&path, e))?;
                    let failed = run_file(&path, registry, &dir.join(&name), opts)?;
                    let _ = std::fs::remove_dir_all(dir.join(&name));
                    let value = tol.unwrap_or(dt);
                    if opts.verbose {
                        eprintln!(
                            "colony stability: a = {a}, {cells} cells, {method} {} {value}: {}",
                            if tol.is_some() { "tolerance" } else { "dt" },
                            if failed.is_some() {
                                "unstable"
                            } else {
                                "stable"
                            }
                        );
                    }
                    match failed {
                        None => row.largest_stable = Some(value),
                        Some(f) => {
                            row.first_unstable = Some(value);
                            // The probe's folder is gone: drop the pointer to it.
                            let f = f.split("; output up to").next().unwrap_or(&f).to_string();
                            row.failure = Some(f);
                            break;
                        }
                    }
                }
                rows.push(row);
            }
        }
    }
    let mut text =
        String::from("method,aspect_ratio,size,cells,largest_stable,first_unstable,failure\n");
    for r in &rows {
        let f = |v: Option<f64>| v.map(|x| x.to_string()).unwrap_or_default();
        let failure = r
            .failure
            .as_deref()
            .unwrap_or("")
            .replace(['"', '\n'], " ")
            .replace(',', ";");
        let _ = writeln!(
            text,
            "{},{},{},{},{},{},{failure}",
            r.method,
            r.aspect_ratio,
            r.size,
            r.cells,
            f(r.largest_stable),
            f(r.first_unstable)
        );
    }
    let path = opts.out.join("stability.csv");
    std::fs::write(&path, text).map_err(|e| io(&path, e))?;
    write_charts(&rows, opts)?;
    Ok(rows)
}

/// `stability.png`/`.svg`: largest stable step against aspect ratio, a line
/// per method and size; `stability_adaptive.png`/`.svg` for the tolerance.
fn write_charts(rows: &[StabilityRow], opts: &StabilityOptions) -> Result<(), RunError> {
    use crate::chart::{Chart, Marker, PALETTE, Scale, Series};
    let mut sizes: Vec<usize> = opts.sizes.clone();
    sizes.sort_unstable();
    let chart_for = |methods: &[&String], title: &str, y: &str| {
        let mut chart = Chart::new(title)
            .x_axis("aspect ratio", Scale::Linear)
            .y_axis(y, Scale::Log);
        for (k, m) in methods.iter().enumerate() {
            for (j, &size) in sizes.iter().enumerate() {
                let mut pts: Vec<(f64, f64)> = rows
                    .iter()
                    .filter(|r| &r.method == *m && r.size == size)
                    .filter_map(|r| r.largest_stable.map(|v| (r.aspect_ratio, v)))
                    .collect();
                pts.sort_by(|a, b| a.0.total_cmp(&b.0));
                let mut s = Series::line(format!("{m}, {size} cells"), pts)
                    .with_marker(Marker::ALL[j % Marker::ALL.len()])
                    .with_color(PALETTE[k % PALETTE.len()]);
                if j > 0 {
                    s = s.dashed();
                }
                chart = chart.series(s);
            }
        }
        chart
    };
    let save = |chart: &Chart, stem: &str| -> Result<(), RunError> {
        for ext in ["png", "svg"] {
            let path = opts.out.join(format!("{stem}.{ext}"));
            chart
                .save(&path)
                .map_err(|e| RunError::Io(format!("{}: {e}", path.display())))?;
        }
        Ok(())
    };
    let fixed: Vec<&String> = opts
        .methods
        .iter()
        .filter(|m| !m.starts_with("adaptive-"))
        .collect();
    if !fixed.is_empty() {
        save(
            &chart_for(
                &fixed,
                "Largest stable step",
                "dt (time units; the paper's is 0.005)",
            ),
            "stability",
        )?;
    }
    let adaptive: Vec<&String> = opts
        .methods
        .iter()
        .filter(|m| m.starts_with("adaptive-"))
        .collect();
    if !adaptive.is_empty() {
        save(
            &chart_for(
                &adaptive,
                "Loosest tolerance that completes",
                "tolerance (d per step)",
            ),
            "stability_adaptive",
        )?;
    }
    Ok(())
}
