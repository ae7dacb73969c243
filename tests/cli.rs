//! The `colony` command line, run as a separate process: output files, determinism
//! across thread counts, refusal of bad input and of overwriting.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};

const BIN: &str = env!("CARGO_BIN_EXE_colony");
const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// The stop condition of `scenarios/smoke.ron`: `stop: (cells: 40, time: 3.0)`.
const SMOKE_STOP_CELLS: u64 = 40;
const SMOKE_STOP_TIME: f64 = 3.0;

fn command<I, S>(args: I) -> Command
where
    I: IntoIterator<Item = S>,
    S: AsRef<OsStr>,
{
    let mut c = Command::new(BIN);
    c.args(args).current_dir(ROOT);
    c
}

/// Run `colony` with `args` from the package root.
fn colony<I, S>(args: I) -> Output
where
    I: IntoIterator<Item = S>,
    S: AsRef<OsStr>,
{
    command(args).output().expect("starting colony")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Assert that `o` exited 0, showing its stderr otherwise.
fn assert_success(o: &Output, what: &str) {
    assert_eq!(
        o.status.code(),
        Some(0),
        "{what}: expected exit 0; stderr:\n{}",
        stderr(o)
    );
}

/// Run `scenarios/smoke.ron` quietly into `out` (plus `extra` arguments).
fn run_smoke(out: &Path, extra: &[&str]) -> Output {
    let mut args: Vec<&OsStr> = vec![
        "--scenario".as_ref(),
        "scenarios/smoke.ron".as_ref(),
        "--out".as_ref(),
        out.as_os_str(),
        "-q".as_ref(),
    ];
    args.extend(extra.iter().map(OsStr::new));
    colony(args)
}

/// `scenarios/smoke.ron` with the top-level `field` (`name: value`) added,
/// written into `dir` and run into `dir/out` with `extra` options.
fn run_smoke_with(field: &str, dir: &Path, extra: &[&str]) -> Output {
    let text = read(&Path::new(ROOT).join("scenarios/smoke.ron"))
        .replace("    plugins: [", &format!("    {field},\n    plugins: ["));
    let path = dir.join("smoke_with.ron");
    std::fs::write(&path, text).unwrap();
    let mut args: Vec<&OsStr> = vec!["--scenario".as_ref(), path.as_os_str(), "--out".as_ref()];
    let out = dir.join("out");
    args.push(out.as_os_str());
    args.push("-q".as_ref());
    args.extend(extra.iter().map(OsStr::new));
    colony(args)
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()))
}

/// Every snapshot of a run: file name → bytes.
fn snapshots(out: &Path) -> BTreeMap<String, Vec<u8>> {
    let dir = out.join("snapshots");
    std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("listing {}: {e}", dir.display()))
        .map(|entry| {
            let entry = entry.unwrap();
            let name = entry.file_name().to_string_lossy().into_owned();
            (name, std::fs::read(entry.path()).unwrap())
        })
        .collect()
}

/// A CSV file without quoting: header and rows of fields.
struct Csv {
    header: Vec<String>,
    rows: Vec<Vec<String>>,
}

impl Csv {
    fn read(path: &Path) -> Self {
        let text = read(path);
        assert!(
            text.ends_with('\n'),
            "{}: no newline at the end",
            path.display()
        );
        Self::parse(&path.display().to_string(), &text)
    }

    /// The table in `text` (from `what`, for the messages).
    fn parse(what: &str, text: &str) -> Self {
        let mut lines = text.lines();
        let header: Vec<String> = lines
            .next()
            .unwrap_or_else(|| panic!("{what}: empty"))
            .split(',')
            .map(str::to_owned)
            .collect();
        let rows: Vec<Vec<String>> = lines
            .map(|l| l.split(',').map(str::to_owned).collect())
            .collect();
        for (k, r) in rows.iter().enumerate() {
            assert_eq!(
                r.len(),
                header.len(),
                "{what} row {}: {} fields under a header of {}",
                k + 1,
                r.len(),
                header.len()
            );
        }
        Self { header, rows }
    }

    fn col(&self, name: &str) -> usize {
        self.header
            .iter()
            .position(|h| h == name)
            .unwrap_or_else(|| panic!("no column {name:?} in {:?}", self.header))
    }

    fn int(&self, row: usize, name: &str) -> u64 {
        let v = &self.rows[row][self.col(name)];
        v.parse()
            .unwrap_or_else(|_| panic!("row {row} column {name}: {v:?} is not an integer"))
    }

    fn float(&self, row: usize, name: &str) -> f64 {
        let v = &self.rows[row][self.col(name)];
        v.parse()
            .unwrap_or_else(|_| panic!("row {row} column {name}: {v:?} is not a number"))
    }
}

/// No field of a CSV file is a non-finite number.
fn assert_all_finite(path: &Path) {
    let text = read(path);
    let lower = text.to_ascii_lowercase();
    assert!(
        !lower.contains("nan") && !lower.contains("inf"),
        "{} contains NaN or inf",
        path.display()
    );
}

// ---------------------------------------------------------------- end to end

#[test]
fn smoke_run_writes_every_output_file() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("smoke");
    let o = run_smoke(&out, &[]);
    assert_success(&o, "smoke run");
    assert!(
        o.stdout.is_empty() && o.stderr.is_empty(),
        "-q should print nothing; stdout {:?}, stderr {:?}",
        String::from_utf8_lossy(&o.stdout),
        stderr(&o)
    );

    // observables.csv
    let obs = Csv::read(&out.join("observables.csv"));
    let header = obs.header.join(",");
    assert!(
        header.starts_with("frame,step,t_over_T,n_cells,n_A,n_B,"),
        "observables header: {header}"
    );
    for c in [
        "radius",
        "radial_order",
        "radial_order_A",
        "radial_order_B",
        "heterozygosity",
        "max_overlap",
        "mean_overlap",
    ] {
        assert!(obs.header.iter().any(|h| h == c), "no column {c}: {header}");
    }
    assert!(obs.rows.len() >= 2, "only {} frames", obs.rows.len());
    for r in 0..obs.rows.len() {
        assert_eq!(obs.int(r, "frame"), r as u64, "frames are numbered 0, 1, …");
        assert_eq!(
            obs.int(r, "n_A") + obs.int(r, "n_B"),
            obs.int(r, "n_cells"),
            "row {r}: n_A + n_B != n_cells"
        );
        if r > 0 {
            assert!(obs.float(r, "t_over_T") > obs.float(r - 1, "t_over_T"));
            assert!(obs.int(r, "step") > obs.int(r - 1, "step"));
            assert!(obs.int(r, "n_cells") >= obs.int(r - 1, "n_cells"));
        }
    }
    assert_eq!(obs.float(0, "t_over_T"), 0.0);
    let last = obs.rows.len() - 1;
    let (n_last, t_last) = (obs.int(last, "n_cells"), obs.float(last, "t_over_T"));
    assert!(
        n_last >= SMOKE_STOP_CELLS || t_last >= SMOKE_STOP_TIME - 1e-9,
        "the run ended at n = {n_last}, t/T = {t_last}, before its stop condition"
    );
    let (n_prev, t_prev) = (
        obs.int(last - 1, "n_cells"),
        obs.float(last - 1, "t_over_T"),
    );
    assert!(
        n_prev < SMOKE_STOP_CELLS && t_prev < SMOKE_STOP_TIME,
        "the run went on past its stop condition (frame {} has n = {n_prev}, t/T = {t_prev})",
        last - 1
    );

    // timing.csv
    let timing = Csv::read(&out.join("timing.csv"));
    assert_eq!(
        &timing.header[..4],
        ["frame", "step", "t_over_T", "n_cells"],
        "timing header {:?}",
        timing.header
    );
    assert_eq!(
        timing.rows.len(),
        obs.rows.len(),
        "one timing row per frame"
    );
    // Euler's fixed step: none shortened for an event, none by the guard.
    // The neighbour list's upkeep is part of the frame's wall time.
    for r in 0..timing.rows.len() {
        assert_eq!(
            (timing.int(r, "landed_steps"), timing.int(r, "guard_steps")),
            (0, 0),
            "timing row {r}"
        );
        let list = [
            timing.float(r, "list_rebuild_s"),
            timing.float(r, "list_patch_s"),
        ];
        assert!(
            list.iter().all(|&s| s >= 0.0) && list[0] + list[1] <= timing.float(r, "wall_s"),
            "timing row {r}: {list:?}"
        );
    }
    let rebuilt: f64 = (0..timing.rows.len())
        .map(|r| timing.float(r, "list_rebuild_s"))
        .sum();
    assert!(rebuilt > 0.0, "the list was built at least once");

    // lineage.csv
    let lineage = Csv::read(&out.join("lineage.csv"));
    assert_eq!(
        lineage.header.join(","),
        "id,parent,population,birth_t_over_T"
    );
    let mut seen = BTreeSet::new();
    let mut children: HashMap<String, usize> = HashMap::new();
    let mut roots = BTreeSet::new();
    for (k, r) in lineage.rows.iter().enumerate() {
        let (id, parent, pop) = (&r[0], &r[1], &r[2]);
        assert!(id.parse::<u64>().is_ok(), "lineage row {k}: id {id:?}");
        assert!(
            pop == "A" || pop == "B",
            "lineage row {k}: population {pop:?}"
        );
        let born: f64 = r[3].parse().unwrap();
        if parent.is_empty() {
            assert_eq!(born, 0.0, "root {id} born at t/T = {born}");
            roots.insert(id.clone());
        } else {
            assert!(
                seen.contains(parent),
                "lineage row {k}: parent {parent} of {id} does not appear earlier"
            );
            *children.entry(parent.clone()).or_default() += 1;
        }
        assert!(seen.insert(id.clone()), "lineage: id {id} appears twice");
    }
    let divisions = children.len();
    for (parent, n) in &children {
        assert_eq!(*n, 2, "cell {parent} has {n} daughters");
    }
    assert_eq!(roots.len() as u64, obs.int(0, "n_cells"), "initial cells");
    assert_eq!(
        lineage.rows.len(),
        roots.len() + 2 * divisions,
        "lineage rows = initial cells + 2 × divisions"
    );
    assert_eq!(
        roots.len() + divisions,
        n_last as usize,
        "every division adds one cell: initial + divisions = final count"
    );

    // snapshots
    let snaps = snapshots(&out);
    let first = format!("frame_{:05}.csv", 0);
    let final_ = format!("frame_{:05}.csv", obs.int(last, "frame"));
    assert!(snaps.contains_key(&first), "no {first}: {:?}", snaps.keys());
    assert!(
        snaps.contains_key(&final_),
        "no {final_}: {:?}",
        snaps.keys()
    );
    for (name, expected_n, frame) in [(&first, obs.int(0, "n_cells"), 0), (&final_, n_last, last)] {
        let s = Csv::read(&out.join("snapshots").join(name));
        assert_eq!(
            s.header.join(","),
            "id,parent,population,x,y,theta,length,growth_rate,s_r,h0",
            "{name}: the base columns, then the default measurements' per-cell columns"
        );
        assert_eq!(s.rows.len() as u64, expected_n, "{name}: one row per cell");
        let n_a = s.rows.iter().filter(|r| r[2] == "A").count() as u64;
        assert_eq!(n_a, obs.int(frame, "n_A"), "{name}: cells of A");
        for r in &s.rows {
            assert!(seen.contains(&r[0]), "{name}: cell {} not in lineage", r[0]);
        }
        if frame == 0 {
            let ids: BTreeSet<String> = s.rows.iter().map(|r| r[0].clone()).collect();
            assert_eq!(ids, roots, "{name}: the cells of frame 0 are the roots");
        }
    }

    // run.ron
    let run_ron = read(&out.join("run.ron"));
    assert!(run_ron.contains("droplet("), "run.ron: {run_ron}");

    // No NaN or inf anywhere.
    for f in ["observables.csv", "timing.csv", "lineage.csv"] {
        assert_all_finite(&out.join(f));
    }
    for name in snaps.keys() {
        assert_all_finite(&out.join("snapshots").join(name));
    }
    for word in run_ron.split(|c: char| !c.is_ascii_alphanumeric()) {
        assert!(
            !["NaN", "nan", "inf", "Infinity"].contains(&word),
            "run.ron holds {word}:\n{run_ron}"
        );
    }

    // run.ron is a scenario that repeats the run exactly.
    let again = tmp.path().join("again");
    let o = colony([
        OsStr::new("--scenario"),
        out.join("run.ron").as_os_str(),
        OsStr::new("--out"),
        again.as_os_str(),
        OsStr::new("-q"),
    ]);
    assert_success(&o, "running run.ron");
    for f in ["observables.csv", "lineage.csv", "run.ron"] {
        assert!(
            std::fs::read(out.join(f)).unwrap() == std::fs::read(again.join(f)).unwrap(),
            "{f} differs between the run and the rerun of its run.ron"
        );
    }
    assert!(
        snaps == snapshots(&again),
        "snapshots differ between the run and the rerun of its run.ron"
    );
}

// --------------------------------------------------------------- determinism

#[test]
fn results_do_not_depend_on_threads_and_do_depend_on_seed() {
    let tmp = tempfile::tempdir().unwrap();
    let rkc = ["--stepper", "adaptive-rkc", "--tolerance", "1e-2"];
    let be = [
        "--stepper",
        "adaptive-backward-euler",
        "--tolerance",
        "1e-2",
    ];
    let runs: [(&str, &[&str]); 9] = [
        ("t1", &["--threads", "1"]),
        ("t2", &["--threads", "2"]),
        ("t2again", &["--threads", "2"]),
        ("seed", &["--threads", "2", "--seed", "12"]),
        // The adaptive stepper's own passes (RKC stages) on the pool too.
        ("rkc1", &["--threads", "1", rkc[0], rkc[1], rkc[2], rkc[3]]),
        ("rkc2", &["--threads", "2", rkc[0], rkc[1], rkc[2], rkc[3]]),
        // The contact kernel on 2 lanes (SSE2) instead of the machine's widest.
        ("lanes2", &["--threads", "2"]),
        // The implicit stepper: its kernel evaluations on the pool, its
        // Newton and conjugate-gradient passes in a fixed order.
        ("be1", &["--threads", "1", be[0], be[1], be[2], be[3]]),
        ("be2", &["--threads", "2", be[0], be[1], be[2], be[3]]),
    ];
    // Started together: the runs also see each other's load.
    let children: Vec<(PathBuf, Child)> = runs
        .iter()
        .map(|(name, extra)| {
            let out = tmp.path().join(name);
            let mut args: Vec<&OsStr> = vec![
                "--scenario".as_ref(),
                "scenarios/determinism.ron".as_ref(),
                "--out".as_ref(),
                out.as_os_str(),
                "-q".as_ref(),
            ];
            args.extend(extra.iter().map(OsStr::new));
            // Use the threads from 64 cells on, so the colony (up to 300
            // cells, two kernel chunks) really runs the parallel kernel.
            let mut cmd = command(args);
            if *name == "lanes2" {
                cmd.env("COLONY_VECTOR_WIDTH", "2");
            }
            let child = cmd
                .env("COLONY_PARALLEL_MIN_CELLS", "64")
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .expect("starting colony");
            (out, child)
        })
        .collect();
    let outs: Vec<PathBuf> = children
        .into_iter()
        .map(|(out, child)| {
            let o = child.wait_with_output().unwrap();
            assert_success(&o, &format!("determinism run into {}", out.display()));
            assert!(out.join("timing.csv").is_file(), "no timing.csv");
            out
        })
        .collect();

    let base = &outs[0];
    let obs = Csv::read(&base.join("observables.csv"));
    let n_last = obs.int(obs.rows.len() - 1, "n_cells");
    assert!(
        n_last >= 300,
        "the determinism run stopped at {n_last} cells"
    );
    let base_snaps = snapshots(base);
    assert!(
        base_snaps.len() >= 3,
        "only {} snapshots: {:?}",
        base_snaps.len(),
        base_snaps.keys()
    );
    let same_files = |base: &PathBuf, other: &PathBuf| {
        for f in ["observables.csv", "lineage.csv"] {
            assert!(
                std::fs::read(base.join(f)).unwrap() == std::fs::read(other.join(f)).unwrap(),
                "{f} differs between {} and {}",
                base.display(),
                other.display()
            );
        }
        let (base_snaps, snaps) = (snapshots(base), snapshots(other));
        assert_eq!(
            base_snaps.keys().collect::<Vec<_>>(),
            snaps.keys().collect::<Vec<_>>(),
            "different snapshot files in {}",
            other.display()
        );
        for (name, bytes) in &base_snaps {
            assert!(
                &snaps[name] == bytes,
                "snapshots/{name} differs between {} and {}",
                base.display(),
                other.display()
            );
        }
    };
    for other in &outs[1..3] {
        same_files(base, other);
    }
    same_files(&outs[4], &outs[5]);
    same_files(base, &outs[6]);
    same_files(&outs[7], &outs[8]);

    let seeded = &outs[3];
    let same_lineage = std::fs::read(base.join("lineage.csv")).unwrap()
        == std::fs::read(seeded.join("lineage.csv")).unwrap();
    let same_first = base_snaps.get("frame_00000.csv") == snapshots(seeded).get("frame_00000.csv");
    assert!(
        !same_lineage && !same_first,
        "--seed 12 gave the same lineage.csv ({same_lineage}) or the same first snapshot ({same_first}) as seed 11"
    );
    let run_ron = read(&seeded.join("run.ron"));
    assert!(
        run_ron.contains("seed: 12,"),
        "--seed is not recorded in run.ron:\n{run_ron}"
    );
}

// ----------------------------------------------------------------- bad input

/// Assert `o` is a bad-input failure: exit 2 and a one-paragraph message
/// starting `colony: error:` that contains every one of `needles`.
fn assert_input_error(o: &Output, needles: &[&str]) {
    let err = stderr(o);
    assert_eq!(o.status.code(), Some(2), "exit code; stderr:\n{err}");
    assert!(
        err.starts_with("colony: error:"),
        "stderr does not start with `colony: error:`:\n{err}"
    );
    let lower = err.to_lowercase();
    assert!(
        !lower.contains("panicked") && !lower.contains("backtrace"),
        "stderr shows a panic:\n{err}"
    );
    assert!(
        !err.trim_end().contains("\n\n"),
        "stderr is more than one paragraph:\n{err}"
    );
    assert_eq!(
        err.matches("colony: error:").count(),
        1,
        "more than one error:\n{err}"
    );
    for n in needles {
        assert!(err.contains(n), "stderr does not mention {n:?}:\n{err}");
    }
}

/// Write `text` as a scenario file in a fresh temp dir and run it; return
/// the output, the scenario's path as the messages name it, and the temp dir.
fn run_bad(text: &str) -> (Output, String, tempfile::TempDir) {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("bad.ron");
    std::fs::write(&path, text).unwrap();
    let out = tmp.path().join("out");
    let o = colony([
        OsStr::new("--scenario"),
        path.as_os_str(),
        OsStr::new("--out"),
        out.as_os_str(),
        OsStr::new("-q"),
    ]);
    assert!(
        !out.exists(),
        "bad input still created the output folder; stderr:\n{}",
        stderr(&o)
    );
    (o, path.display().to_string(), tmp)
}

#[test]
fn missing_scenario_file() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("no_such_scenario.ron");
    let o = colony([
        OsStr::new("--scenario"),
        path.as_os_str(),
        OsStr::new("--out"),
        tmp.path().join("out").as_os_str(),
        OsStr::new("-q"),
    ]);
    assert_input_error(&o, &[&path.display().to_string(), "cannot read"]);
}

#[test]
fn ron_syntax_error_names_line_and_column() {
    // Line 4 lacks the comma after `0.25`.
    let (o, path, _tmp) = run_bad(
        "(
    seed: 1,
    stop: (cells: 10),
    output: (frame_interval: 0.25 snapshot_interval: 0.5),
    plugins: [droplet(counts: {\"A\": 1})],
)
",
    );
    assert_input_error(&o, &[&format!("{path}:4:35:"), "comma"]);
}

#[test]
fn unknown_top_level_field() {
    let (o, path, _tmp) = run_bad(
        "(
    seed: 1,
    colour: 3,
    plugins: [droplet(counts: {\"A\": 1})],
)
",
    );
    assert_input_error(&o, &[&format!("{path}:3:5:"), "`colour`"]);
}

#[test]
fn unknown_plugin_field_on_the_plugins_line() {
    let (o, path, _tmp) = run_bad(
        "(
    stop: (cells: 10),
    plugins: [
        droplet(countz: {\"A\": 1}),
    ],
)
",
    );
    assert_input_error(&o, &[&format!("{path}:4:17:"), "`countz`", "`counts`"]);
}

#[test]
fn unknown_plugin_field_on_a_later_line() {
    let (o, path, _tmp) = run_bad(
        "(
    stop: (cells: 10),
    plugins: [
        droplet(
            counts: {\"A\": 1},
            countz: {\"A\": 1},
        ),
    ],
)
",
    );
    assert_input_error(&o, &[&format!("{path}:6:13:"), "`countz`"]);
}

#[test]
fn unknown_plugin_field_after_a_commented_out_copy() {
    let (o, path, _tmp) = run_bad(
        "// Was: droplet(countz: {\"A\": 1}),
(
    stop: (cells: 10),
    plugins: [
        droplet(countz: {\"A\": 1}),
    ],
)
",
    );
    assert_input_error(&o, &[&format!("{path}:5:17:"), "`countz`"]);
}

#[test]
fn unknown_plugin_name() {
    let (o, path, _tmp) = run_bad(
        "(
    stop: (cells: 10),
    plugins: [
        puddle(counts: {\"A\": 1}),
    ],
)
",
    );
    assert_input_error(
        &o,
        &[
            &format!("{path}:4:9:"),
            "unknown plugin `puddle`",
            "`droplet`",
        ],
    );
}

#[test]
fn negative_width() {
    let (o, path, _tmp) =
        run_bad("(physics: (width: -1), plugins: [droplet(counts: {\"A\": 1})])\n");
    assert_input_error(&o, &[&path, "physics.width", "> 0", "got -1"]);
}

#[test]
fn zero_width() {
    let (o, path, _tmp) =
        run_bad("(physics: (width: 0), plugins: [droplet(counts: {\"A\": 1})])\n");
    assert_input_error(&o, &[&path, "physics.width", "> 0", "got 0"]);
}

#[test]
fn aspect_ratio_below_one() {
    let (o, path, _tmp) = run_bad(
        "(
    populations: [(name: \"A\", aspect_ratio: 0.5)],
    plugins: [droplet(counts: {\"A\": 1})],
)
",
    );
    assert_input_error(
        &o,
        &[&path, "populations[0].aspect_ratio", "≥ 1", "got 0.5"],
    );
}

#[test]
fn nan_stiffness() {
    let (o, path, _tmp) =
        run_bad("(physics: (stiffness: NaN), plugins: [droplet(counts: {\"A\": 1})])\n");
    assert_input_error(&o, &[&path, "physics.stiffness", "finite", "got NaN"]);
}

#[test]
fn droplet_of_zero_cells() {
    let (o, path, _tmp) = run_bad("(plugins: [droplet(counts: {\"A\": 0, \"B\": 0})])\n");
    assert_input_error(&o, &[&path, "droplet", "counts", "zero cells"]);
}

#[test]
fn no_plugin_places_zero_cells() {
    let (o, path, _tmp) = run_bad("(stop: (cells: 10))\n");
    assert_input_error(&o, &[&path, "zero cells", "droplet"]);
}

#[test]
fn stop_cells_below_the_initial_count() {
    let (o, path, _tmp) =
        run_bad("(stop: (cells: 5), plugins: [droplet(counts: {\"A\": 4, \"B\": 4})])\n");
    assert_input_error(&o, &[&path, "stop.cells = 5", "never", "8 cells"]);
}

#[test]
fn no_stop_condition() {
    let (o, path, _tmp) = run_bad(
        "(stop: (cells: None, time: None), plugins: [droplet(counts: {\"A\": 4, \"B\": 4})])\n",
    );
    assert_input_error(&o, &[&path, "stop", "cell count or a time"]);
}

#[test]
fn droplet_names_an_undefined_population() {
    let (o, path, _tmp) = run_bad("(plugins: [droplet(counts: {\"A\": 4, \"C\": 4})])\n");
    assert_input_error(&o, &[&path, "droplet", "\"C\"", "does not define"]);
}

#[test]
fn negative_until_time_with_equals() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let o = run_smoke(&out, &["--until-time=-1"]);
    assert_input_error(&o, &["scenarios/smoke.ron", "stop.time", "> 0", "got -1"]);
    assert!(!out.exists(), "bad input still created the output folder");
}

#[test]
fn negative_until_time() {
    let tmp = tempfile::tempdir().unwrap();
    let o = run_smoke(&tmp.path().join("out"), &["--until-time", "-1"]);
    assert_input_error(&o, &["stop.time", "got -1"]);
}

// ------------------------------------------------------------------ overwrite

#[test]
fn refuses_to_overwrite_without_force() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("run");
    assert_success(&run_smoke(&out, &[]), "first run");
    let obs_path = out.join("observables.csv");
    let before = std::fs::read(&obs_path).unwrap();
    let mtime = std::fs::metadata(&obs_path).unwrap().modified().unwrap();
    let run_ron = std::fs::read(out.join("run.ron")).unwrap();

    let o = run_smoke(&out, &[]);
    assert_input_error(&o, &["--force", &out.display().to_string(), "not empty"]);
    assert!(
        std::fs::read(&obs_path).unwrap() == before,
        "observables.csv was rewritten"
    );
    assert_eq!(
        std::fs::metadata(&obs_path).unwrap().modified().unwrap(),
        mtime,
        "observables.csv was touched"
    );
    assert!(
        std::fs::read(out.join("run.ron")).unwrap() == run_ron,
        "run.ron was rewritten"
    );

    // With --force the folder is rewritten, and no stale snapshot survives.
    let stale = out.join("snapshots").join("frame_99999.csv");
    std::fs::write(&stale, "stale\n").unwrap();
    let o = run_smoke(&out, &["--force"]);
    assert_success(&o, "run with --force");
    assert!(!stale.exists(), "a stale snapshot survived --force");
    assert!(
        std::fs::read(&obs_path).unwrap() == before,
        "the forced rerun gave a different observables.csv"
    );
}

/// Run `colony accuracy` on `scenarios/smoke.ron` into `out` (plus `extra` arguments).
fn accuracy_smoke(out: &Path, extra: &[&str]) -> Output {
    let mut args: Vec<&OsStr> = vec![
        "accuracy".as_ref(),
        "--scenario".as_ref(),
        "scenarios/smoke.ron".as_ref(),
        "--out".as_ref(),
        out.as_os_str(),
    ];
    args.extend(extra.iter().map(OsStr::new));
    colony(args)
}

// ----------------------------------------------------------------------- help

#[test]
fn help_lists_every_option() {
    let o = colony(["--help"]);
    assert_success(&o, "--help");
    let text = String::from_utf8_lossy(&o.stdout);
    for opt in [
        "--scenario",
        "--out",
        "--seed",
        "--threads",
        "--until-cells",
        "--until-time",
        "--force",
    ] {
        assert!(text.contains(opt), "--help does not mention {opt}:\n{text}");
    }
    assert!(text.contains("Exit codes"), "--help: {text}");
    // Every stepper is listed with its line (wherever clap breaks the lines).
    let words = text.split_whitespace().collect::<Vec<_>>().join(" ");
    for (name, line) in colony::scenario::StepperSpec::NAMES {
        assert!(
            words.contains(&format!("- {name}: {line}")),
            "--help does not describe the stepper {name}:\n{text}"
        );
    }
}

// ---------------------------------------------------------------- steppers

#[test]
fn euler_past_its_stability_limit_fails_loudly_and_keeps_finite_files() {
    // smoke.ron's cells relax at ~30 per time unit: Euler is stable below
    // dt ≈ 0.06; dt = 0.5 is far past it.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let o = run_smoke(&out, &["--dt", "0.5"]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(3), "stderr:\n{err}");
    assert!(err.starts_with("colony: error:"), "{err}");
    assert!(
        err.contains("unstable") && err.contains("step") && err.contains("t/T"),
        "{err}"
    );
    assert!(err.contains("Remedy") && err.contains("dt"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    // Everything written so far is kept, with a last frame, and is finite.
    let obs = read(&out.join("observables.csv"));
    assert!(
        obs.lines().count() >= 3,
        "header, frame 0 and the last frame:\n{obs}"
    );
    // The last frame is the step the message says the run stopped after:
    // steps whose write-back waited are named, and not in the output.
    let kept: u64 = (err.split("stopped after step ").nth(1))
        .and_then(|r| r.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no step in: {err}"));
    let last_step = obs.lines().last().unwrap().split(',').nth(1).unwrap();
    assert_eq!(last_step, kept.to_string(), "{err}\n{obs}");
    // (Here steps 1 to 4 divided no cell and wrote no frame.)
    assert!(
        err.contains(&format!(
            "were not written back to the cells; the output ends with step {kept})"
        )),
        "{err}"
    );
    for f in ["observables.csv", "lineage.csv", "timing.csv"] {
        assert_all_finite(&out.join(f));
    }
    for name in snapshots(&out).keys() {
        assert_all_finite(&out.join("snapshots").join(name));
    }
    // RKC at the same step stays stable (more stages, not smaller steps).
    let out = dir.path().join("rkc");
    let o = run_smoke(&out, &["--stepper", "rkc", "--dt", "0.5"]);
    assert_success(&o, "rkc at dt = 0.5");
    let last = read(&out.join("observables.csv"))
        .lines()
        .last()
        .unwrap()
        .to_string();
    let n: u64 = last.split(',').nth(3).unwrap().parse().unwrap();
    assert!(n >= SMOKE_STOP_CELLS, "rkc run stopped early: {last}");
    // Backward Euler at the same step is stable and completes too; at four
    // times the step, with the guard at half its default, its moves break
    // the guard, and it says that this is the guard's limit, not an
    // instability.
    let out = dir.path().join("implicit");
    let o = run_smoke(&out, &["--stepper", "backward-euler", "--dt", "0.5"]);
    assert_success(&o, "backward-euler at dt = 0.5");
    let tight = dir.path().join("tight_guard");
    std::fs::create_dir(&tight).unwrap();
    let o = run_smoke_with(
        "guard: (max_displacement: 0.05)",
        &tight,
        &["--stepper", "backward-euler", "--dt", "2"],
    );
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(3), "stderr:\n{err}");
    assert!(
        err.contains("guard") && err.contains("stable at any step") && !err.contains("unstable"),
        "{err}"
    );
    // Fixed-step RKC under the same guard: its stages keep the step
    // stable, so it too is reported as the guard's limit, with its own
    // remedy (not forward Euler's stability bound).
    let o = run_smoke_with(
        "guard: (max_displacement: 0.05)",
        &tight,
        &["--stepper", "rkc", "--dt", "2", "--force"],
    );
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(3), "stderr:\n{err}");
    assert!(
        err.contains("broke the guard")
            && err.contains("adaptive-rkc")
            && !err.contains("unstable")
            && !err.contains("forward Euler"),
        "{err}"
    );
    // The adaptive method, started at the same step, shrinks it and completes.
    let out = dir.path().join("adaptive");
    let o = run_smoke(
        &out,
        &[
            "--stepper",
            "adaptive-heun",
            "--dt",
            "0.5",
            "--tolerance",
            "1e-4",
        ],
    );
    assert_success(&o, "adaptive-heun from dt = 0.5");
    let last = read(&out.join("observables.csv"))
        .lines()
        .last()
        .unwrap()
        .to_string();
    let n: u64 = last.split(',').nth(3).unwrap().parse().unwrap();
    assert!(n >= SMOKE_STOP_CELLS, "adaptive run stopped early: {last}");
}

#[test]
fn adaptive_rkc_rejects_a_first_step_that_breaks_the_guard_and_completes() {
    // A first step of 50 time units (half a division time of smoke.ron):
    // the trial moves rods past the guard's 0.1 d, so it is rejected and
    // retried smaller; the run completes and counts its rejections.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("adaptive-rkc");
    let o = run_smoke(&out, &["--stepper", "adaptive-rkc", "--dt", "50"]);
    assert_success(&o, "adaptive-rkc from dt = 50");
    let last = read(&out.join("observables.csv"))
        .lines()
        .last()
        .unwrap()
        .to_string();
    let n: u64 = last.split(',').nth(3).unwrap().parse().unwrap();
    assert!(
        n >= SMOKE_STOP_CELLS,
        "adaptive-rkc run stopped early: {last}"
    );
    let timing = Csv::read(&out.join("timing.csv"));
    let rejected: u64 = (0..timing.rows.len())
        .map(|r| timing.int(r, "rejected_steps"))
        .sum();
    assert!(rejected >= 1, "no step was rejected");
    // The steps that ended on a frame or a division, and those the guard
    // sized, are counted apart from the rest.
    let sum = |name| -> u64 { (0..timing.rows.len()).map(|r| timing.int(r, name)).sum() };
    let (steps, landed, guard) = (sum("steps"), sum("landed_steps"), sum("guard_steps"));
    let divisions = n - timing.int(0, "n_cells");
    assert!(
        landed >= divisions.min(5) && landed + guard <= steps,
        "{landed} landed and {guard} guarded of {steps} steps ({divisions} divisions)"
    );
    // The file's run.ron names the method and its tolerance.
    let ron = read(&out.join("run.ron"));
    assert!(
        ron.contains("AdaptiveRkc") && ron.contains("tolerance"),
        "{ron}"
    );
}

#[test]
fn the_lineage_tree_is_the_same_for_every_method() {
    let dir = tempfile::tempdir().unwrap();
    let ids = |text: &str| -> BTreeSet<(String, String, String)> {
        text.lines()
            .skip(1)
            .map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                (f[0].to_string(), f[1].to_string(), f[2].to_string())
            })
            .collect()
    };
    let births = |text: &str| -> HashMap<String, f64> {
        text.lines()
            .skip(1)
            .map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                (f[0].to_string(), f[3].parse().unwrap())
            })
            .collect()
    };
    let mut runs = Vec::new();
    for (name, extra) in [
        ("euler", vec!["--stepper", "euler"]),
        ("heun", vec!["--stepper", "heun"]),
        ("euler-half", vec!["--stepper", "euler", "--dt", "0.025"]),
        (
            "adaptive",
            vec!["--stepper", "adaptive-heun", "--tolerance", "1e-4"],
        ),
        ("rkc", vec!["--stepper", "rkc"]),
        ("adaptive-rkc", vec!["--stepper", "adaptive-rkc"]),
        // Steps over divisions: cells divide as of their exact times.
        (
            "implicit",
            vec![
                "--stepper",
                "adaptive-backward-euler",
                "--tolerance",
                "1e-3",
            ],
        ),
    ] {
        let out = dir.path().join(name);
        let mut args = extra.clone();
        // A fixed time, so every run holds the same divisions.
        args.extend(["--until-time", "2.5"]);
        let o = run_smoke(&out, &args);
        assert_success(&o, name);
        runs.push(read(&out.join("lineage.csv")));
    }
    // Same step: byte-identical lineage (growth is exact, divisions land on
    // the same steps). Another step: the same tree, birth times within a step.
    assert_eq!(runs[0], runs[1], "euler and heun lineages differ");
    assert_eq!(ids(&runs[0]), ids(&runs[2]), "the tree depends on dt");
    assert_eq!(ids(&runs[0]), ids(&runs[3]), "the adaptive tree differs");
    assert_eq!(
        runs[0], runs[4],
        "euler and rkc lineages differ at the same step"
    );
    assert_eq!(
        ids(&runs[0]),
        ids(&runs[5]),
        "the adaptive-rkc tree differs"
    );
    assert!(ids(&runs[0]).len() > 20, "too few cells to tell");
    assert_eq!(
        ids(&runs[0]),
        ids(&runs[6]),
        "the adaptive-backward-euler tree differs"
    );
    // Rows in order of birth, though one of its steps passes several.
    let born: Vec<f64> = runs[6]
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(3).unwrap().parse().unwrap())
        .collect();
    assert!(
        born.windows(2).all(|w| w[0] <= w[1]),
        "lineage.csv out of order"
    );
    // Its steps end anywhere between divisions, yet every birth time is the
    // exact division time that the landing adaptive-rkc run records.
    let (exact, implicit) = (births(&runs[5]), births(&runs[6]));
    for (id, t) in &exact {
        assert!(
            (t - implicit[id]).abs() <= 1e-6,
            "cell {id}: born {t} (adaptive-rkc) vs {} (implicit)",
            implicit[id]
        );
    }
    let (a, b) = (births(&runs[0]), births(&runs[2]));
    // dt = 0.05 with T = 100 is 5e-4 in t/T.
    for (id, t) in &a {
        assert!(
            (t - b[id]).abs() <= 5e-4 + 1e-12,
            "cell {id}: born {t} vs {}",
            b[id]
        );
    }
}

// ---------------------------------------------------------------- progress

#[test]
fn progress_to_a_pipe_is_plain_lines_without_escape_codes() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let o = command([
        "--scenario",
        "scenarios/smoke.ron",
        "--out",
        out.to_str().unwrap(),
    ])
    .env("COLONY_PROGRESS_SECONDS", "0")
    .output()
    .unwrap();
    assert_success(&o, "smoke with progress");
    let err = stderr(&o);
    assert!(
        !err.contains('\x1b'),
        "escape codes in piped progress:\n{err:?}"
    );
    assert!(
        err.contains("colony: t/T = ") && err.contains("steps/s"),
        "{err}"
    );
    assert!(
        err.contains("T per wall minute") && err.contains("left"),
        "{err}"
    );
    let last = err.lines().last().unwrap();
    assert!(last.starts_with("colony: done at t/T = "), "{err}");
    // Euler's fixed step: the closing line names no step limits.
    assert!(!last.contains("held to the step guard"), "{last}");
    // An adaptive step lands on the divisions: the line gives the shares.
    let o = command([
        "--scenario",
        "scenarios/smoke.ron",
        "--out",
        dir.path().join("adaptive").to_str().unwrap(),
        "--stepper",
        "adaptive-rkc1",
        "--tolerance",
        "1e-2",
    ])
    .output()
    .unwrap();
    assert_success(&o, "adaptive smoke");
    let err = stderr(&o);
    let last = err.lines().last().unwrap();
    let landed: f64 = last
        .split(" % ended on a division or frame")
        .next()
        .and_then(|head| head.rsplit('(').next())
        .and_then(|x| x.parse().ok())
        .unwrap_or_else(|| panic!("no share of landed steps: {last}"));
    assert!(
        landed > 0.0 && landed <= 100.0 && last.contains(" % held to the step guard)"),
        "{last}"
    );
    // --quiet prints nothing at all.
    let o = run_smoke(&dir.path().join("quiet"), &[]);
    assert_success(&o, "quiet smoke");
    assert!(o.stderr.is_empty(), "{}", stderr(&o));
}

// ----------------------------------------------------------------- measurement selection

/// `scenarios/smoke.ron` with `measurements` set to `spec`, run into a temp dir.
fn run_smoke_measuring(spec: &str) -> (Output, tempfile::TempDir) {
    let tmp = tempfile::tempdir().unwrap();
    let o = run_smoke_with(&format!("measurements: {spec}"), tmp.path(), &[]);
    (o, tmp)
}

#[test]
fn a_scenario_measures_only_what_it_lists() {
    // Nothing listed: the core columns only, no per-cell columns, no tables.
    let (o, tmp) = run_smoke_measuring("()");
    assert_success(&o, "measurements: ()");
    let out = tmp.path().join("out");
    let obs = Csv::read(&out.join("observables.csv"));
    assert_eq!(
        obs.header.join(","),
        "frame,step,t_over_T,n_cells,n_A,n_B,area,com_x,com_y,radius,contacts,max_overlap,mean_overlap,dt"
    );
    for (name, _) in snapshots(&out) {
        let s = Csv::read(&out.join("snapshots").join(name));
        assert_eq!(
            s.header.join(","),
            "id,parent,population,x,y,theta,length,growth_rate"
        );
    }
    let folders: BTreeSet<String> = std::fs::read_dir(&out)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.path().is_dir())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(folders, BTreeSet::from(["snapshots".to_string()]));

    // Periphery every frame, nematic every second frame, correlation at the end.
    let (o, tmp) = run_smoke_measuring(
        "(periphery: (extra_widths: [10]), nematic: (at: Every(2)), correlation: (at: Last))",
    );
    assert_success(&o, "periphery + nematic + correlation");
    let out = tmp.path().join("out");
    let obs = Csv::read(&out.join("observables.csv"));
    for c in [
        "periphery_fraction_A",
        "periphery_fraction_B_w10",
        "nematic_order",
        "correlation_length",
    ] {
        obs.col(c);
    }
    for c in ["radial_order", "heterozygosity", "tracer_depth"] {
        assert!(!obs.header.iter().any(|h| h == c), "{c} was not asked for");
    }
    let last = obs.rows.len() - 1;
    assert!(last >= 3, "the smoke run has several frames");
    for row in 0..=last {
        let frame = obs.int(row, "frame");
        let field = |c: &str| obs.rows[row][obs.col(c)].clone();
        let fa = obs.float(row, "periphery_fraction_A");
        assert!((fa + obs.float(row, "periphery_fraction_B") - 1.0).abs() < 1e-12);
        assert_eq!(
            !field("nematic_order").is_empty(),
            frame.is_multiple_of(2) || row == last,
            "frame {frame}: nematic_order {:?}",
            field("nematic_order")
        );
        assert_eq!(
            out.join("nematic")
                .join(format!("frame_{frame:05}.csv"))
                .exists(),
            frame.is_multiple_of(2) || row == last
        );
        assert_eq!(
            out.join("correlation")
                .join(format!("frame_{frame:05}.csv"))
                .exists(),
            row == last
        );
    }
    let final_ = Csv::read(
        &out.join("snapshots")
            .join(format!("frame_{:05}.csv", obs.int(last, "frame"))),
    );
    assert!(
        final_
            .header
            .ends_with(&["peripheral".to_string(), "boundary_distance".to_string()])
    );
    let flagged = final_
        .rows
        .iter()
        .filter(|r| r[final_.col("peripheral")] == "1")
        .count() as u64;
    assert_eq!(flagged, obs.int(last, "periphery_cells"));
}

/// With `sample_pairs`, `C` comes from pairs drawn at random, written with
/// its standard error; counting every pair leaves that column empty.
#[test]
fn sampled_correlation_is_written_with_its_standard_error() {
    let last_table = |spec: &str| {
        let (o, tmp) = run_smoke_measuring(spec);
        assert_success(&o, spec);
        let out = tmp.path().join("out");
        let obs = Csv::read(&out.join("observables.csv"));
        let frame = obs.int(obs.rows.len() - 1, "frame");
        let n = obs.int(obs.rows.len() - 1, "n_cells");
        let table = out
            .join("correlation")
            .join(format!("frame_{frame:05}.csv"));
        (Csv::read(&table), n)
    };
    let (drawn, n) = last_table("(correlation: (at: Last, sample_pairs: Some(300)))");
    assert!(n * (n - 1) / 2 > 300, "{n} cells");
    assert_eq!(
        drawn.header.join(","),
        "r_over_R_low,r_over_R_high,pairs,C,C_stderr"
    );
    let pairs: u64 = (0..drawn.rows.len()).map(|r| drawn.int(r, "pairs")).sum();
    assert!(pairs > 0 && pairs <= 300, "{pairs} pairs drawn");
    for r in 0..drawn.rows.len() {
        let c = &drawn.rows[r][drawn.col("C")];
        let se = &drawn.rows[r][drawn.col("C_stderr")];
        assert_eq!(c.is_empty(), se.is_empty(), "row {r}");
        if !se.is_empty() {
            assert!(drawn.float(r, "C_stderr") >= 0.0);
        }
    }
    let (every, _) = last_table("(correlation: (at: Last))");
    let all: u64 = (0..every.rows.len()).map(|r| every.int(r, "pairs")).sum();
    assert!(all > pairs && all <= n * (n - 1) / 2, "{all} of the pairs");
    assert!(
        every
            .rows
            .iter()
            .all(|row| row[every.col("C_stderr")].is_empty())
    );
}

#[test]
fn bad_measurement_settings_are_refused() {
    let (o, tmp) = run_smoke_measuring("(periphry: ())");
    let path = tmp.path().join("smoke_with.ron").display().to_string();
    assert_input_error(&o, &[&format!("{path}:11:20:"), "periphry"]);
    let (o, _tmp) = run_smoke_measuring("(tracer_depth: ())");
    assert_input_error(&o, &["measurements.tracer_depth", "passive"]);
    let (o, _tmp) = run_smoke_measuring("(correlation: (bins: 1))");
    assert_input_error(&o, &["measurements.correlation.bins"]);
    let (o, _tmp) = run_smoke_measuring("(correlation: (sample_pairs: Some(0)))");
    assert_input_error(&o, &["measurements.correlation.sample_pairs"]);
    let (o, _tmp) = run_smoke_measuring("(periphery: (extra_widths: [2, -1]))");
    assert_input_error(&o, &["measurements.periphery.extra_widths[1]"]);
    let (o, _tmp) = run_smoke_measuring("(nematic: (at: Every(0)))");
    assert_input_error(&o, &["measurements.nematic.at"]);
}

// ----------------------------------------------------------------- lineage

#[test]
fn lineage_analysis_agrees_with_the_run_and_its_lineage() {
    // Snapshots every frame, periphery measured in the run for the cross-check.
    let tmp = tempfile::tempdir().unwrap();
    let text = read(&Path::new(ROOT).join("scenarios/smoke.ron"))
        .replace("snapshot_interval: 1.0", "snapshot_interval: 0.25")
        .replace(
            "    plugins: [",
            "    measurements: (periphery: (width: 2)),\n    plugins: [",
        );
    let scenario = tmp.path().join("lineage.ron");
    std::fs::write(&scenario, text).unwrap();
    let out = tmp.path().join("out");
    let o = colony([
        OsStr::new("--scenario"),
        scenario.as_os_str(),
        OsStr::new("--out"),
        out.as_os_str(),
        OsStr::new("-q"),
    ]);
    assert_success(&o, "the run");
    let o = colony([
        OsStr::new("lineage"),
        out.as_os_str(),
        OsStr::new("--sample"),
        OsStr::new("1000"),
        OsStr::new("--window"),
        OsStr::new("0.5"),
        OsStr::new("--threshold"),
        OsStr::new("0.3"),
        OsStr::new("--keep-initial-periphery"),
    ]);
    assert_success(&o, "colony lineage");
    let traj = Csv::read(&out.join("lineage/trajectories.csv"));
    let parents: HashMap<String, String> = Csv::read(&out.join("lineage.csv"))
        .rows
        .into_iter()
        .map(|r| (r[0].clone(), r[1].clone()))
        .collect();
    let is_ancestor = |a: &str, id: &str| {
        let mut id = id.to_string();
        loop {
            if id == a {
                return true;
            }
            match parents.get(&id) {
                Some(p) if !p.is_empty() => id = p.clone(),
                _ => return false,
            }
        }
    };
    // Each traced cell: one row per snapshot frame, its ancestor at that time,
    // with the run's own peripheral flag and boundary distance.
    let n_snaps = snapshots(&out).len();
    let mut by_cell: BTreeMap<String, Vec<usize>> = BTreeMap::new();
    for (k, r) in traj.rows.iter().enumerate() {
        by_cell
            .entry(r[traj.col("final_id")].clone())
            .or_default()
            .push(k);
    }
    let obs = Csv::read(&out.join("observables.csv"));
    let last = obs.rows.len() - 1;
    let final_snap = Csv::read(
        &out.join("snapshots")
            .join(format!("frame_{:05}.csv", obs.int(last, "frame"))),
    );
    assert_eq!(
        by_cell.len(),
        final_snap.rows.len(),
        "--sample 1000 traces every cell"
    );
    let mut radial = [0usize; 2];
    let mut cells = [0usize; 2];
    for (id, rows) in &by_cell {
        assert_eq!(rows.len(), n_snaps, "cell {id}");
        let mut previous = String::new();
        let mut samples = Vec::new();
        for &k in rows {
            let r = &traj.rows[k];
            let ancestor = &r[traj.col("ancestor_id")];
            assert!(
                is_ancestor(ancestor, id),
                "{ancestor} is not an ancestor of {id}"
            );
            if !previous.is_empty() {
                assert!(is_ancestor(&previous, ancestor), "ancestors out of order");
            }
            previous = ancestor.clone();
            let frame: u64 = r[traj.col("frame")].parse().unwrap();
            let snap = Csv::read(&out.join("snapshots").join(format!("frame_{frame:05}.csv")));
            let row = snap
                .rows
                .iter()
                .find(|s| s[0] == *ancestor)
                .expect("the ancestor is in the snapshot");
            assert_eq!(r[traj.col("peripheral")], row[snap.col("peripheral")]);
            let (a, b): (f64, f64) = (
                r[traj.col("boundary_distance")].parse().unwrap(),
                row[snap.col("boundary_distance")].parse().unwrap(),
            );
            assert!((a - b).abs() < 1e-9, "{a} vs {b}");
            samples.push((
                r[traj.col("t_over_T")].parse::<f64>().unwrap(),
                r[traj.col("s_r")].parse::<f64>().unwrap(),
            ));
        }
        let group = usize::from(traj.rows[rows[0]][traj.col("final_group")] == "bulk");
        cells[group] += 1;
        radial[group] += usize::from(colony::lineage::sustained_above(&samples, 0.3, 0.5));
    }
    // The radial history counts the same lineages.
    let hist = Csv::read(&out.join("lineage/radial_history.csv"));
    for (g, name) in ["periphery", "bulk"].iter().enumerate() {
        let row = hist
            .rows
            .iter()
            .find(|r| r[0] == *name && r[1] == "all")
            .unwrap();
        assert_eq!(row[2].parse::<usize>().unwrap(), cells[g], "{name} cells");
        assert_eq!(
            row[3].parse::<usize>().unwrap(),
            radial[g],
            "{name} radial lineages"
        );
    }
    assert!(cells[0] > 0 && cells[1] > 0);

    // An id that is not in the last snapshot is bad input.
    let o = colony([
        OsStr::new("lineage"),
        out.as_os_str(),
        OsStr::new("--cells"),
        OsStr::new("12345"),
    ]);
    assert_input_error(&o, &["12345", "last snapshot"]);
}

// ----------------------------------------------------------------- accuracy and stability

#[test]
fn accuracy_compares_every_method_with_a_checked_reference() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("acc");
    let o = accuracy_smoke(
        &out,
        &[
            "--until-time",
            "0.5",
            "--band-seeds",
            "2",
            "--euler-dt",
            "0.025,0.05,0.1,0.8",
            "--heun-dt",
            "0.1",
            "--rkc-dt",
            "0.5",
            "--adaptive-tolerance",
            "1e-4",
            "--rkc-tolerance",
            "1e-2",
            "--rkc1-tolerance",
            "1e-2",
            "-q",
        ],
    );
    assert_success(&o, "colony accuracy");
    let acc = Csv::read(&out.join("accuracy.csv"));
    let row = |role: &str, method: &str, dt: &str| {
        acc.rows
            .iter()
            .position(|r| r[0] == role && r[1] == method && r[2] == dt)
            .unwrap_or_else(|| panic!("no row {role} {method} {dt}"))
    };
    // The reference matches itself; the check (twice its step) differs a little.
    let r = row("reference", "heun", "0.05");
    assert_eq!(acc.float(r, "position_rms"), 0.0);
    let c = row("reference-check", "heun", "0.1");
    let check = acc.float(c, "position_rms");
    assert!(check > 0.0 && check < 0.01, "{check}");
    // Euler converges at first order towards the reference.
    let e1 = acc.float(row("ladder", "euler", "0.025"), "position_rms");
    let e2 = acc.float(row("ladder", "euler", "0.05"), "position_rms");
    let e4 = acc.float(row("ladder", "euler", "0.1"), "position_rms");
    assert!(e1 < e2 && e2 < e4, "{e1} {e2} {e4}");
    assert!(e4 / e2 > 1.4 && e4 / e2 < 3.0, "ratio {}", e4 / e2);
    // Every cell is matched by id, and the cost columns are filled in.
    let k = row("ladder", "euler", "0.05");
    assert_eq!(acc.int(k, "matched_cells"), acc.int(k, "cells"));
    assert_eq!(acc.int(k, "force_evaluations"), acc.int(k, "steps"));
    let h = row("ladder", "heun", "0.1");
    assert_eq!(acc.int(h, "force_evaluations"), 2 * acc.int(h, "steps"));
    // Euler at 0.8 breaks down: recorded as unstable, without errors.
    let u = row("ladder", "euler", "0.8");
    assert_eq!(acc.int(u, "stable"), 0);
    assert_eq!(acc.rows[u][acc.col("position_rms")], "");
    // Adaptive Heun reports its rejections' column.
    let a = acc
        .rows
        .iter()
        .position(|r| r[1] == "adaptive-heun" && r[3] == "0.0001")
        .expect("the adaptive row");
    acc.int(a, "rejected_steps");
    // So does adaptive RKC, with more evaluations than steps (stages).
    let k = acc
        .rows
        .iter()
        .position(|r| r[1] == "adaptive-rkc" && r[3] == "0.01")
        .expect("the adaptive-rkc row");
    assert_eq!(acc.int(k, "stable"), 1);
    acc.int(k, "rejected_steps");
    assert!(acc.int(k, "force_evaluations") > 2 * acc.int(k, "steps"));
    assert!(acc.float(k, "position_rms").is_finite());
    // adaptive-rkc1, the recommended stepper, is in the default ladder.
    let k = row("ladder", "adaptive-rkc1", "0.05");
    assert_eq!(acc.float(k, "tolerance"), 1e-2);
    assert!(acc.float(k, "position_rms").is_finite());
    // Observables and their errors for the scenario's default measurements.
    acc.col("radial_order_error");
    acc.col("heterozygosity_balanced_error");
    let band = Csv::read(&out.join("band.csv"));
    assert!(
        band.rows
            .iter()
            .any(|r| r[0] == "radial_order" && r[3] == "2")
    );
    // The charts: error against cost, and each observable against its band.
    for stem in [
        "accuracy",
        "accuracy_radial_order",
        "accuracy_heterozygosity_balanced",
    ] {
        assert_chart(
            &out,
            stem,
            &["euler", "rkc", "adaptive-rkc", "adaptive-rkc1"],
        );
    }
}

#[test]
fn accuracy_ensembles_compare_mean_observables_with_the_reference_ensemble() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("ens");
    let o = accuracy_smoke(
        &out,
        &[
            "--until-time",
            "0.5",
            "--seed",
            "7",
            "--band-seeds",
            "3",
            "--ladder-seeds",
            "3",
            "--methods",
            "euler,rkc",
            "--euler-dt",
            "0.05,0.8",
            "--rkc-dt",
            "0.5",
        ],
    );
    assert_success(&o, "colony accuracy --ladder-seeds 3");
    assert!(stderr(&o).contains("ensemble bias"), "{}", stderr(&o));
    let ens = Csv::read(&out.join("ensemble.csv"));
    assert_eq!(ens.rows.len(), 3);
    let last = |dir: &str, name: &str| {
        let obs = Csv::read(&out.join("runs").join(dir).join("observables.csv"));
        obs.float(obs.rows.len() - 1, name)
    };
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let reference: Vec<f64> = [
        "reference_heun_dt0.05_seed7",
        "band_heun_dt0.05_seed8",
        "band_heun_dt0.05_seed9",
    ]
    .iter()
    .map(|d| last(d, "radial_order"))
    .collect();
    for (r, row) in ens.rows.iter().enumerate() {
        let (method, dt) = (row[0].as_str(), row[1].as_str());
        assert_eq!(ens.int(r, "seeds"), 3);
        if (method, dt) == ("euler", "0.8") {
            // Unstable at every seed: no means, never inside the band.
            assert_eq!(ens.int(r, "stable_seeds"), 0);
            assert_eq!(ens.int(r, "within_band"), 0);
            continue;
        }
        assert_eq!(ens.int(r, "stable_seeds"), 3, "{method} {dt}");
        // The bias is the difference of the two ensembles' means, run by run.
        let runs: Vec<f64> = (7..10)
            .map(|seed| last(&format!("{method}_dt{dt}_seed{seed}"), "radial_order"))
            .collect();
        let bias = ens.float(r, "radial_order_bias");
        assert!(
            (bias - (mean(&runs) - mean(&reference))).abs() < 1e-12,
            "{bias}"
        );
        assert!((ens.float(r, "radial_order_mean") - mean(&runs)).abs() < 1e-12);
        assert!(ens.float(r, "radial_order_bias_se") > 0.0);
        // The paired standard error: of the seed-by-seed differences.
        let diffs: Vec<f64> = runs.iter().zip(&reference).map(|(a, b)| a - b).collect();
        let m = mean(&diffs);
        let sd = (diffs.iter().map(|d| (d - m).powi(2)).sum::<f64>() / 2.0).sqrt();
        let paired = ens.float(r, "radial_order_paired_se");
        assert!((paired - sd / 3f64.sqrt()).abs() < 1e-12, "{paired}");
        // Euler at the reference's step is inside the band.
        if (method, dt) == ("euler", "0.05") {
            assert_eq!(ens.int(r, "within_band"), 1, "{:?}", row);
        }
    }
    // More ladder seeds than band seeds is refused.
    let o = accuracy_smoke(
        &tmp.path().join("bad"),
        &["--band-seeds", "2", "--ladder-seeds", "3"],
    );
    assert_input_error(&o, &["--ladder-seeds", "--band-seeds"]);
}

/// The one ladder rung of the comparison in `acc`: its method in
/// `accuracy.csv` and its run folder under `runs/` (the reference's, the
/// check's and the band's left out).
fn single_ladder_run(acc: &Path) -> (String, String) {
    let csv = Csv::read(&acc.join("accuracy.csv"));
    let rows: Vec<&Vec<String>> = csv.rows.iter().filter(|r| r[0] == "ladder").collect();
    assert_eq!(rows.len(), 1, "{rows:?}");
    let dirs: Vec<String> = std::fs::read_dir(acc.join("runs"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| {
            !["reference_", "check_", "band_"]
                .iter()
                .any(|p| n.starts_with(p))
        })
        .collect();
    assert_eq!(dirs.len(), 1, "{dirs:?}");
    (rows[0][1].clone(), dirs[0].clone())
}

/// A short comparison (to t = 0.3, two band seeds) of the one rung that
/// `rung` (flags naming the method, its tolerance and any norm) gives:
/// its method name in `accuracy.csv` and its run folder's name.
fn one_rung_comparison(acc: &Path, rung: &[&str]) -> (String, String) {
    let mut flags = vec!["--until-time", "0.3", "--band-seeds", "2"];
    flags.extend_from_slice(rung);
    let o = accuracy_smoke(acc, &flags);
    assert_success(&o, &format!("accuracy {rung:?}"));
    single_ladder_run(acc)
}

#[test]
fn error_norm_sets_adaptive_rkc_norm_and_refuses_other_steppers() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("max");
    let o = run_smoke(
        &out,
        &[
            "--stepper",
            "adaptive-rkc",
            "--tolerance",
            "1e-2",
            "--error-norm",
            "max",
        ],
    );
    assert_success(&o, "adaptive-rkc with --error-norm max");
    let ron = read(&out.join("run.ron"));
    assert!(ron.contains("error_norm: Max"), "{ron}");
    assert!(ron.contains("tolerance: 0.01"), "{ron}");
    let out = tmp.path().join("population");
    let args = [
        "--stepper",
        "adaptive-rkc1",
        "--error-norm",
        "population-rms",
    ];
    let o = run_smoke(&out, &args);
    assert_success(&o, "adaptive-rkc1 with --error-norm population-rms");
    let ron = read(&out.join("run.ron"));
    assert!(ron.contains("error_norm: PopulationRms"), "{ron}");
    let o = run_smoke(&tmp.path().join("euler"), &["--error-norm", "max"]);
    assert_input_error(&o, &["--error-norm", "adaptive-rkc1 only", "euler"]);
    let o = run_smoke(
        &tmp.path().join("bad"),
        &["--stepper", "adaptive-rkc", "--error-norm", "l2"],
    );
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));

    // In a comparison, --rkc-error-norm max runs the adaptive-rkc rungs with
    // it, under their own name.
    let acc = tmp.path().join("acc");
    let (method, dir) = one_rung_comparison(
        &acc,
        &[
            "--methods",
            "adaptive-rkc",
            "--rkc-tolerance",
            "1e-2",
            "--rkc-error-norm",
            "max",
        ],
    );
    assert_eq!(method, "adaptive-rkc-max");
    assert!(dir.starts_with("adaptive-rkc-max_tol1e-2_seed"), "{dir}");
    let ron = read(&acc.join("runs").join(&dir).join("run.ron"));
    assert!(ron.contains("error_norm: Max"), "{ron}");

    // And --rkc-error-norm population-rms the adaptive-rkc1 rungs.
    let acc = tmp.path().join("acc_population");
    let (method, dir) = one_rung_comparison(
        &acc,
        &[
            "--methods",
            "adaptive-rkc1",
            "--rkc1-tolerance",
            "1e-2",
            "--rkc-error-norm",
            "population-rms",
        ],
    );
    assert_eq!(method, "adaptive-rkc1-population-rms");
    assert!(
        dir.starts_with("adaptive-rkc1-population-rms_tol1e-2_seed"),
        "{dir}"
    );
    let ron = read(&acc.join("runs").join(&dir).join("run.ron"));
    assert!(ron.contains("stepper: AdaptiveRkc1("), "{ron}");
    assert!(ron.contains("error_norm: PopulationRms"), "{ron}");
}

#[test]
fn adaptive_rkc1_runs_from_the_command_line_a_file_and_a_comparison() {
    let tmp = tempfile::tempdir().unwrap();
    // From the command line, with the stepper's own name and fields.
    let out = tmp.path().join("cli");
    let o = run_smoke(&out, &["--stepper", "adaptive-rkc1", "--tolerance", "1e-2"]);
    assert_success(&o, "--stepper adaptive-rkc1");
    let ron = read(&out.join("run.ron"));
    assert!(ron.contains("AdaptiveRkc1("), "{ron}");
    assert!(ron.contains("tolerance: 0.01"), "{ron}");
    let timing = Csv::read(&out.join("timing.csv"));
    let steps: u64 = (0..timing.rows.len()).map(|r| timing.int(r, "steps")).sum();
    assert!(steps > 0, "no steps taken");

    // From a file: the command line's tolerance keeps the file's other fields.
    let scenario = tmp.path().join("rkc1.ron");
    std::fs::write(
        &scenario,
        read(&Path::new(ROOT).join("scenarios/smoke.ron")).replace(
            "stepper: Euler(dt: 0.05)",
            "stepper: AdaptiveRkc1(tolerance: 1e-3, error_norm: Max)",
        ),
    )
    .unwrap();
    let out = tmp.path().join("file");
    let o = colony([
        "--scenario".as_ref(),
        scenario.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
        "--tolerance".as_ref(),
        "2e-3".as_ref(),
        "-q".as_ref(),
    ]);
    assert_success(&o, "a file with AdaptiveRkc1");
    let ron = read(&out.join("run.ron"));
    assert!(ron.contains("AdaptiveRkc1("), "{ron}");
    assert!(ron.contains("error_norm: Max"), "{ron}");
    assert!(ron.contains("tolerance: 0.002"), "{ron}");
    let o = colony([
        "--scenario".as_ref(),
        scenario.as_os_str(),
        "--out".as_ref(),
        tmp.path().join("bad").as_os_str(),
        "--tolerance=-1".as_ref(),
    ]);
    assert_input_error(&o, &["stepper.tolerance"]);

    // In a comparison, under its own name.
    let acc = tmp.path().join("acc");
    let (method, dir) = one_rung_comparison(
        &acc,
        &["--methods", "adaptive-rkc1", "--rkc1-tolerance", "1e-2"],
    );
    assert_eq!(method, "adaptive-rkc1");
    assert!(dir.starts_with("adaptive-rkc1_tol1e-2_seed"), "{dir}");
}

#[test]
fn accuracy_resume_reads_back_completed_runs_and_runs_the_rest() {
    // A comparison extended with another seed: the completed runs are read
    // back (wall times included), a run cut short is run again, and only
    // the new seed's runs are new.
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("resume");
    let args = |seeds: &'static str| {
        vec![
            "--until-time",
            "0.3",
            "--seed",
            "3",
            "--reference",
            "euler",
            "--reference-dt",
            "0.05",
            "--band-seeds",
            seeds,
            "--ladder-seeds",
            seeds,
            "--methods",
            "euler",
            "--euler-dt",
            "0.1",
        ]
    };
    let first = accuracy_smoke(&out, &args("2"));
    assert_success(&first, "the first comparison");
    let wall = |csv: &Csv, role: &str, seed: &str| {
        let r = (0..csv.rows.len())
            .find(|&r| csv.rows[r][0] == role && csv.rows[r][4] == seed)
            .unwrap_or_else(|| panic!("no {role} row at seed {seed}"));
        csv.float(r, "wall_s")
    };
    let before = Csv::read(&out.join("accuracy.csv"));
    // Cut the ladder's run at seed 4 short, as Ctrl-C or a crash would:
    // drop its last frame from timing.csv.
    let cut = out.join("runs/euler_dt0.1_seed4/timing.csv");
    let text = std::fs::read_to_string(&cut).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    lines.pop();
    std::fs::write(&cut, lines.join("\n") + "\n").unwrap();
    // And give the check run other settings than the comparison asks for.
    let ron = out.join("runs/check_euler_dt0.1_seed3/run.ron");
    let text = std::fs::read_to_string(&ron).unwrap();
    assert!(text.contains("parallel_window: 1.0"), "{text}");
    std::fs::write(
        &ron,
        text.replace("parallel_window: 1.0", "parallel_window: 0.5"),
    )
    .unwrap();

    let again = accuracy_smoke(&out, &[&args("3")[..], &["--resume"]].concat());
    assert_success(&again, "the resumed comparison");
    let err = stderr(&again);
    for done in [
        "reference_euler_dt0.05 seed 3",
        "band_euler_dt0.05 seed 4",
        " euler_dt0.1 seed 3",
    ] {
        let line = err
            .lines()
            .find(|l| l.contains(&format!("{done}:")))
            .unwrap_or_else(|| panic!("no line for {done}: {err}"));
        assert!(line.ends_with("(read back from the earlier run)"), "{line}");
    }
    for new in [
        "check_euler_dt0.1 seed 3",
        " euler_dt0.1 seed 4",
        "band_euler_dt0.05 seed 5",
        " euler_dt0.1 seed 5",
    ] {
        let line = err
            .lines()
            .find(|l| l.contains(&format!("{new}:")))
            .unwrap_or_else(|| panic!("no line for {new}: {err}"));
        assert!(!line.contains("read back"), "{line}");
    }
    let after = Csv::read(&out.join("accuracy.csv"));
    assert_eq!(
        wall(&after, "reference", "3"),
        wall(&before, "reference", "3")
    );
    assert_eq!(
        after.float(0, "radial_order"),
        before.float(0, "radial_order")
    );
    let ens = Csv::read(&out.join("ensemble.csv"));
    assert_eq!(ens.int(0, "seeds"), 3);
    assert_eq!(ens.int(0, "stable_seeds"), 3);

    // --resume and --force contradict each other.
    let both = accuracy_smoke(&out, &[&args("3")[..], &["--resume", "--force"]].concat());
    assert_eq!(both.status.code(), Some(2), "{}", stderr(&both));
}

#[test]
fn accuracy_resume_reads_back_runs_whose_plugins_derive_settings() {
    // The tracer ring writes into run.ron the centre it takes from the
    // droplet inside it, which the scenario file leaves out: a resumed
    // comparison still recognises its completed runs.
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("ring");
    let args = [
        "accuracy",
        "--scenario",
        "scenarios/tracer_ring.ron",
        "--out",
        out.to_str().unwrap(),
        "--until-time",
        "0.05",
        "--reference",
        "euler",
        "--reference-dt",
        "0.05",
        "--band-seeds",
        "2",
        "--methods",
        "euler",
        "--euler-dt",
        "0.1",
    ];
    assert_success(&colony(args), "the first comparison");
    let ron = read(&out.join("runs/reference_euler_dt0.05_seed1/run.ron"));
    assert!(
        ron.contains("tracer_ring(") && ron.contains("centre:("),
        "{ron}"
    );
    let again = colony(args.iter().copied().chain(["--resume"]));
    assert_success(&again, "the resumed comparison");
    let err = stderr(&again);
    let runs: Vec<&str> = err.lines().filter(|l| l.contains(" seed ")).collect();
    assert_eq!(runs.len(), 4, "{err}");
    for line in runs {
        assert!(line.ends_with("(read back from the earlier run)"), "{line}");
    }
}

#[test]
fn accuracy_reuses_the_reference_runs_for_a_rung_that_is_the_reference() {
    // Euler at the reference's own step is the reference, bit for bit: its
    // runs are not repeated but taken from the reference and the band.
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("reuse");
    let o = accuracy_smoke(
        &out,
        &[
            "--until-time",
            "0.3",
            "--seed",
            "3",
            "--reference",
            "euler",
            "--reference-dt",
            "0.05",
            "--band-seeds",
            "2",
            "--ladder-seeds",
            "2",
            "--methods",
            "euler",
            "--euler-dt",
            "0.05,0.1",
        ],
    );
    assert_success(&o, "colony accuracy with euler as reference and rung");
    let err = stderr(&o);
    for seed in [3, 4] {
        assert!(
            err.contains(&format!(
                "euler_dt0.05 seed {seed}: the reference's run, reused"
            )),
            "{err}"
        );
        assert!(
            !out.join("runs")
                .join(format!("euler_dt0.05_seed{seed}"))
                .exists()
        );
        assert!(
            out.join("runs")
                .join(format!("euler_dt0.1_seed{seed}"))
                .exists()
        );
    }
    let acc = Csv::read(&out.join("accuracy.csv"));
    let row = |role: &str, dt: &str| {
        (0..acc.rows.len())
            .find(|&r| acc.rows[r][0] == role && acc.rows[r][2] == dt)
            .unwrap_or_else(|| panic!("no {role} row at dt {dt}"))
    };
    let (reference, rung) = (row("reference", "0.05"), row("ladder", "0.05"));
    assert_eq!(acc.float(rung, "wall_s"), acc.float(reference, "wall_s"));
    assert_eq!(acc.float(rung, "position_rms"), 0.0);
    let ens = Csv::read(&out.join("ensemble.csv"));
    assert_eq!(ens.rows[0][1], "0.05");
    assert_eq!(ens.float(0, "radial_order_bias"), 0.0);
    assert_eq!(ens.float(0, "radial_order_paired_se"), 0.0);
    assert_eq!(ens.int(0, "within_band"), 1);
}

/// `DIR/STEM.png` is a PNG and `DIR/STEM.svg` parses and names every one of `names`.
fn assert_chart(dir: &Path, stem: &str, names: &[&str]) {
    let png = std::fs::read(dir.join(format!("{stem}.png"))).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "{stem}.png");
    let svg = read(&dir.join(format!("{stem}.svg")));
    let doc = roxmltree::Document::parse(&svg).unwrap_or_else(|e| panic!("{stem}.svg: {e}"));
    let text: String = doc.descendants().filter_map(|n| n.text()).collect();
    for n in names {
        assert!(text.contains(n), "{stem}.svg does not name {n}");
    }
}

#[test]
fn stability_finds_where_euler_breaks_down_and_rkc_does_not() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("st");
    let o = colony([
        OsStr::new("stability"),
        OsStr::new("--out"),
        out.as_os_str(),
        OsStr::new("--aspect-ratios"),
        OsStr::new("5"),
        OsStr::new("--sizes"),
        OsStr::new("60"),
        OsStr::new("--methods"),
        OsStr::new("euler,rkc,adaptive-rkc"),
        OsStr::new("--probe-steps"),
        OsStr::new("20"),
        OsStr::new("-q"),
    ]);
    assert_success(&o, "colony stability");
    let s = Csv::read(&out.join("stability.csv"));
    assert_eq!(s.rows.len(), 3);
    // The adaptive method completes at every tolerance of its ladder (up
    // to 10 d per step): it shrinks its step instead of failing.
    let a = s.rows.iter().position(|r| r[0] == "adaptive-rkc").unwrap();
    assert_eq!(s.float(a, "largest_stable"), 10.0);
    assert_eq!(s.rows[a][s.col("first_unstable")], "");
    assert_chart(&out, "stability_adaptive", &["adaptive-rkc, 60 cells"]);
    let euler = s.rows.iter().position(|r| r[0] == "euler").unwrap();
    let rkc = s.rows.iter().position(|r| r[0] == "rkc").unwrap();
    let stable = s.float(euler, "largest_stable");
    let unstable = s.float(euler, "first_unstable");
    assert!(
        stable >= 0.005 && unstable == 2.0 * stable,
        "{stable} {unstable}"
    );
    assert!(
        s.rows[euler][s.col("failure")].contains("overlap")
            || s.rows[euler][s.col("failure")].contains("move")
    );
    assert!(s.float(rkc, "largest_stable") >= 10.0 * stable);
    assert!(s.int(euler, "cells") >= 60);
    assert_chart(&out, "stability", &["euler, 60 cells", "rkc, 60 cells"]);
}

// ----------------------------------------------------------------- benchmark smoke

#[test]
fn bench_smoke_times_every_stepper_and_thread_count() {
    // A two-step bench of 60 cells, with `extra`.
    let short = |extra: &[&str]| {
        let base = ["bench", "--cells", "60", "--min-steps", "2"];
        colony(base.iter().chain(&["--min-seconds", "0"]).chain(extra))
    };
    let o = short(&[
        "--threads",
        "1,2",
        "--steppers",
        "euler:0.005,rkc:0.2,adaptive-rkc:0.005:1e-2",
    ]);
    assert_success(&o, "colony bench");
    let said = String::from_utf8(o.stderr).unwrap();
    assert!(said.contains("lanes of f64"), "{said}");
    let text = String::from_utf8(o.stdout).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |c: &str| header.iter().position(|h| *h == c).unwrap();
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 6, "{text}");
    for r in &rows {
        assert_eq!(r.len(), header.len());
        assert!(r[col("cell_steps_per_s")].parse::<f64>().unwrap() > 0.0);
        assert!(r[col("cells")].parse::<usize>().unwrap() >= 60);
        let evals: f64 = r[col("evaluations_per_step")].parse().unwrap();
        let mean_dt: f64 = r[col("mean_dt")].parse().unwrap();
        match r[col("stepper")] {
            "euler:0.005" => {
                assert_eq!(evals, 1.0);
                assert!((mean_dt - 0.005).abs() < 1e-12, "{mean_dt}");
            }
            "rkc:0.2" => assert!(evals >= 2.0, "{evals}"),
            "adaptive-rkc:0.005:1e-2" => assert!(evals >= 2.0, "{evals}"),
            other => panic!("unexpected stepper {other}"),
        }
    }
    // A quiet two-step bench of 60 cells on one thread, with `extra`.
    let quick = |extra: &[&str]| {
        let base = ["-q", "bench", "--cells", "60", "--threads", "1"];
        let short = ["--min-steps", "2", "--min-seconds", "0"];
        colony(base.iter().chain(&short).chain(extra))
    };
    let quiet = quick(&[]);
    assert_success(&quiet, "colony -q bench");
    assert!(
        quiet.stderr.is_empty(),
        "-q bench printed: {}",
        String::from_utf8_lossy(&quiet.stderr)
    );
    // Both orders of the cells' rows, one row each, labelled.
    let orders = quick(&["--cell-order", "spatial,spawn"]);
    assert_success(&orders, "colony bench --cell-order spatial,spawn");
    let text = String::from_utf8(orders.stdout).unwrap();
    let labels: Vec<(String, u64)> = text
        .lines()
        .skip(1)
        .map(|l| {
            let r: Vec<&str> = l.split(',').collect();
            (
                r[col("cell_order")].to_string(),
                r[col("reorders")].parse().unwrap(),
            )
        })
        .collect();
    // 60 cells are below the size the engine reorders from.
    assert_eq!(
        labels,
        [("spatial".to_string(), 0), ("spawn".to_string(), 0)],
        "{text}"
    );
    let o = colony(["bench", "--cells", "60", "--cell-order", "sideways"]);
    assert_input_error(&o, &["--cell-order", "sideways"]);
    // Warm and cold caches, one row each, labelled, both timed.
    let caches = short(&["--threads", "1,2", "--caches", "warm,cold"]);
    assert_success(&caches, "colony bench --caches warm,cold");
    let text = String::from_utf8(caches.stdout).unwrap();
    let rows: Vec<(String, usize, f64, f64)> = text
        .lines()
        .skip(1)
        .map(|l| {
            let r: Vec<&str> = l.split(',').collect();
            assert_eq!(r.len(), header.len(), "{l}");
            (
                r[col("caches")].to_string(),
                r[col("threads")].parse().unwrap(),
                r[col("cell_steps_per_s")].parse().unwrap(),
                r[col("kernel_s")].parse().unwrap(),
            )
        })
        .collect();
    let labels: Vec<(&str, usize)> = rows.iter().map(|r| (r.0.as_str(), r.1)).collect();
    assert_eq!(
        labels,
        [("warm", 1), ("cold", 1), ("warm", 2), ("cold", 2)],
        "{text}"
    );
    assert!(rows.iter().all(|r| r.2 > 0.0 && r.3 > 0.0), "{text}");
    let o = colony(["bench", "--cells", "60", "--caches", "hot"]);
    assert_input_error(&o, &["--caches", "hot"]);
    for bad in [
        "euler",
        "euler:0.005:1e-2",
        "adaptive-rkc:0.005:-1",
        "adaptive-rkc:0.005:1e-2:3",
    ] {
        let o = colony(["bench", "--cells", "60", "--steppers", bad]);
        assert_input_error(&o, &["--steppers", "name:dt"]);
    }
}

/// `bench --speedup`: the rows on two threads carry the speed-up over one
/// thread's steps timed between theirs (and the bare kernel's), and
/// everything else they report
/// leaves those steps out (Euler's mean step stays its step; the stage
/// shares of the row's own wall time sum to at most 1).
/// The shares of the timed steps that the neighbour list spent rebuilding
/// and patching: there when it did, zero when it did not.
#[test]
fn bench_reports_the_neighbour_lists_upkeep() {
    let o = colony([
        "-q",
        "bench",
        "--cells",
        "60",
        "--threads",
        "1",
        "--min-steps",
        "300",
        "--min-seconds",
        "0",
        "--steppers",
        "euler:0.005,adaptive-rkc1:0.005:1e-2",
    ]);
    assert_success(&o, "colony bench");
    let text = String::from_utf8(o.stdout).unwrap();
    let table = Csv::parse("colony bench", &text);
    let mut rebuilt = 0;
    for r in 0..table.rows.len() {
        let get = |c: &str| table.float(r, c);
        let (rebuild, patch) = (get("rebuild_share"), get("patch_share"));
        assert!(
            rebuild >= 0.0 && patch >= 0.0 && rebuild + patch <= 1.0,
            "{text}"
        );
        assert_eq!(rebuild > 0.0, get("rebuilds") > 0.0, "row {r}: {text}");
        if get("relisted") > 0.0 {
            assert!(patch > 0.0, "row {r}: {text}");
        }
        rebuilt += usize::from(rebuild > 0.0);
    }
    // The adaptive stepper's colony grows and moves: the list is rebuilt.
    assert_eq!(rebuilt, 1, "{text}");
}

#[test]
fn bench_speedup_times_one_thread_between_the_rows_steps() {
    let o = colony([
        "-q",
        "bench",
        "--cells",
        "60",
        "--threads",
        "1,2",
        "--min-steps",
        "24",
        "--min-seconds",
        "0",
        "--steppers",
        "euler:0.005,adaptive-rkc1:0.1:1e-2",
        "--speedup",
    ]);
    assert_success(&o, "colony bench --speedup");
    let text = String::from_utf8(o.stdout).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |c: &str| header.iter().position(|h| *h == c).unwrap();
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 4, "{text}");
    for r in &rows {
        assert_eq!(r.len(), header.len(), "{text}");
        let (speedup, kernel) = (r[col("speedup")], r[col("kernel_speedup")]);
        if r[col("threads")] == "1" {
            assert_eq!((speedup, kernel), ("", ""), "{text}");
            continue;
        }
        for x in [speedup, kernel] {
            let x: f64 = x.parse().unwrap();
            assert!(x.is_finite() && x > 0.0, "{text}");
        }
        assert_eq!(r[col("steps")], "24", "{text}");
        let shares: f64 = ["grid", "forces", "integrate", "divide", "measure"]
            .iter()
            .map(|c| r[col(c)].parse::<f64>().unwrap())
            .sum();
        assert!(shares <= 1.003, "stage shares {shares}: {text}");
        if r[col("stepper")] == "euler:0.005" {
            let mean_dt: f64 = r[col("mean_dt")].parse().unwrap();
            assert!((mean_dt - 0.005).abs() < 1e-12, "{mean_dt}");
            assert_eq!(r[col("evaluations_per_step")], "1.00", "{text}");
        }
    }
}

#[test]
fn bench_from_a_run_times_its_snapshots_and_the_bare_kernel() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    assert_success(&run_smoke(&out, &[]), "smoke run");
    let snaps: Vec<_> = std::fs::read_dir(out.join("snapshots")).unwrap().collect();
    assert!(!snaps.is_empty());
    // `colony bench --from <the run> <extra>`.
    let bench_from = |extra: &[&str]| {
        let mut args: Vec<&OsStr> = vec!["bench".as_ref(), "--from".as_ref(), out.as_os_str()];
        args.extend(extra.iter().map(OsStr::new));
        colony(args)
    };
    let quick = [
        "--cells",
        "20",
        "--threads",
        "1",
        "--min-steps",
        "3",
        "--min-seconds",
        "0",
    ];
    let o = bench_from(&quick);
    assert_success(&o, "colony bench --from");
    let text = String::from_utf8(o.stdout).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |c: &str| header.iter().position(|h| *h == c).unwrap();
    let row: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert!(row[col("cells")].parse::<usize>().unwrap() >= 20);
    // The colony at the start of the timed steps, no larger than at their end.
    let start: usize = row[col("cells_start")].parse().unwrap();
    assert!(
        (20..=row[col("cells")].parse::<usize>().unwrap()).contains(&start),
        "{text}"
    );
    let kernel: f64 = row[col("kernel_s")].parse().unwrap();
    let ratio: f64 = row[col("full_over_kernel")].parse().unwrap();
    // Both are timed and reported. (That a full step costs more than the
    // kernel is a timing, not a test: on 20 cells, with other tests
    // running, the ratio has come out below 1.)
    assert!(kernel > 0.0 && ratio.is_finite() && ratio > 0.0, "{text}");
    // A run's colony is stepped under a run's guard: RKC at dt = 5 moves
    // its cells by more than 0.1 d a step, which would stop the run, and
    // stops the benchmark too (a grown colony's guard is opened to 5 d).
    let o = bench_from(&[&quick[..], &["--steppers", "rkc:5"]].concat());
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("guard.max_displacement = 0.1 d"),
        "{}",
        stderr(&o)
    );
    // A size beyond every snapshot is refused, naming the largest.
    let o = bench_from(&["--cells", "100000"]);
    assert_input_error(&o, &["no snapshot", "the largest has", "--tile"]);
    // --tile reaches it with copies of the largest snapshot.
    let o = bench_from(&[
        "--tile",
        "--cells",
        "100",
        "--min-steps",
        "2",
        "--min-seconds",
        "0",
        "--threads",
        "1",
    ]);
    assert_success(&o, "colony bench --from --tile");
    assert!(stderr(&o).contains("copies of the"), "{}", stderr(&o));
    let text = String::from_utf8(o.stdout).unwrap();
    let row: Vec<&str> = text.lines().nth(1).unwrap().split(',').collect();
    let cells: usize = row[col("cells")].parse().unwrap();
    assert!((100..200).contains(&cells), "{cells} cells");
}
