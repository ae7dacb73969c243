//! Sweeps: expansion of a sweep file into members, local runs with resume,
//! `collect` on members with known values, and a job array on a real Slurm
//! cluster (when one is up: `.ci/slurm-up`).

use colony::collect::collect;
use colony::sweep::{MARKER, Sweep, member_dir};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_colony");
const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn smoke_scenario() -> PathBuf {
    Path::new(ROOT).join("scenarios/smoke.ron")
}

/// Write a sweep file over `scenarios/smoke.ron` with the given `vary` and
/// `seeds` (RON text) into `dir`.
fn write_sweep(dir: &Path, name: &str, body: &str) -> PathBuf {
    let path = dir.join(name);
    let text = format!(
        "(\n    scenario: {:?},\n{body}\n)\n",
        smoke_scenario().display().to_string()
    );
    std::fs::write(&path, text).unwrap();
    path
}

const THREE_BY_TWO: &str = r#"    seeds: [1, 2],
    set: {"stop.cells": 30},
    vary: [(path: "populations.1.aspect_ratio", name: "a_B", values: [3, 4, 5])],"#;

fn colony(args: &[&str]) -> Output {
    Command::new(BIN)
        .args(args)
        .current_dir(ROOT)
        .output()
        .expect("starting colony")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn assert_success(o: &Output, what: &str) {
    assert_eq!(o.status.code(), Some(0), "{what}: stderr:\n{}", stderr(o));
}

#[test]
fn expansion_gives_one_member_per_combination_and_seed() {
    let tmp = tempfile::tempdir().unwrap();
    let file = write_sweep(tmp.path(), "s.ron", THREE_BY_TWO);
    let registry = colony::plugins::registry();
    let sweep = Sweep::load(&file, &registry).unwrap();
    assert_eq!(sweep.members.len(), 6);
    assert_eq!(sweep.params.len(), 1);
    assert_eq!(sweep.params[0].name, "a_B");
    let expect = [(3.0, 1), (3.0, 2), (4.0, 1), (4.0, 2), (5.0, 1), (5.0, 2)];
    let plan = sweep.plan();
    let mut folders = std::collections::BTreeSet::new();
    for (k, &(a_b, seed)) in expect.iter().enumerate() {
        let s = sweep.scenario(k, &registry).unwrap();
        let st = &s.settings;
        assert_eq!(st.populations[1].aspect_ratio, a_b, "member {k}");
        assert_eq!(
            st.populations[0].aspect_ratio, 2.0,
            "member {k}: A untouched"
        );
        assert_eq!(st.seed, seed, "member {k}");
        assert_eq!(st.stop.cells, Some(30), "member {k}: `set` applies");
        assert_eq!(st.stop.time, Some(3.0), "member {k}: the rest of smoke.ron");
        assert_eq!(st.physics.division_time, 100.0);
        assert_eq!(s.plugins.len(), 1);
        assert_eq!(s.plugins[0].name, "droplet");
        assert_eq!(sweep.members[k].values, vec![format!("{}", a_b as i64)]);
        assert!(folders.insert(plan.members[k].folder.clone()));
        assert!(folders.insert(member_dir(Path::new("x"), k).display().to_string()));
        // The resolved scenario carries the member's settings.
        assert!(
            s.resolved_ron().contains(&format!("aspect_ratio: {a_b:?}")),
            "member {k}"
        );
    }
    // A range gives the same members as the list.
    let file2 = write_sweep(
        tmp.path(),
        "r.ron",
        r#"    seeds: 2, set: {"stop.cells": 30},
    vary: [(path: "populations.B.aspect_ratio", name: "a_B", range: (from: 3, to: 5, step: 1))],"#,
    );
    let sweep2 = Sweep::load(&file2, &registry).unwrap();
    let texts = |s: &Sweep| s.members.iter().map(|m| m.text.clone()).collect::<Vec<_>>();
    assert_eq!(texts(&sweep), texts(&sweep2));
    // Two parameters: a grid, the first outermost; plugin and enum paths.
    let file3 = write_sweep(
        tmp.path(),
        "g.ron",
        r#"    vary: [
        (path: "plugins.0.droplet.counts.A", values: [3, 6]),
        (path: "stepper", values: [Euler(dt: 0.05), Heun(dt: 0.04)]),
    ],"#,
    );
    let sweep3 = Sweep::load(&file3, &registry).unwrap();
    assert_eq!(sweep3.members.len(), 4);
    let s = sweep3.scenario(3, &registry).unwrap();
    assert_eq!(s.settings.stepper.name(), "heun");
    assert!(
        s.resolved_ron().contains(r#"counts:{"A":6,"B":4}"#),
        "{}",
        s.resolved_ron()
    );
    assert_eq!(s.settings.seed, 1, "the scenario's seed without `seeds`");
}

#[test]
fn bad_sweep_files_name_the_file_and_the_path() {
    let tmp = tempfile::tempdir().unwrap();
    let registry = colony::plugins::registry();
    let cases = [
        (
            r#"vary: [(path: "populations.1.aspect_rato", values: [3])],"#,
            "no field `aspect_rato`",
        ),
        (
            r#"vary: [(path: "populations.2.aspect_ratio", values: [3])],"#,
            "`populations` has 2 entries",
        ),
        (
            r#"vary: [(path: "populations.1.aspect_ratio", values: ["long"])],"#,
            "`populations.1.aspect_ratio` is a number",
        ),
        (
            r#"vary: [(path: "stop.cells", values: [2.5])],"#,
            "`stop.cells` is an integer",
        ),
        (
            r#"vary: [(path: "populations.1.aspect_ratio", values: [0.5])],"#,
            "populations[1].aspect_ratio must be a finite number ≥ 1",
        ),
        (
            r#"vary: [(path: "plugins.ring.radius", values: [3])],"#,
            "no entry `ring`",
        ),
        (
            r#"vary: [(path: "stop.cells", values: [3], range: (from: 1, to: 2, step: 1))],"#,
            "give either `values",
        ),
        (r#"seeds: 0,"#, "seeds: at least 1"),
        (r#"sweeps: 3,"#, "sweeps"),
    ];
    for (i, (body, needle)) in cases.iter().enumerate() {
        let file = write_sweep(tmp.path(), &format!("bad{i}.ron"), body);
        let e = Sweep::load(&file, &registry).unwrap_err().0;
        assert!(e.contains(&format!("bad{i}.ron")), "case {i}: {e}");
        assert!(e.contains(needle), "case {i}: expected {needle:?} in: {e}");
    }
    // On the command line: exit code 2 and the same message.
    let file = tmp.path().join("bad0.ron");
    let o = colony(&["sweep", file.to_str().unwrap(), "--list"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("no field `aspect_rato`"),
        "{}",
        stderr(&o)
    );
}

fn marker(out: &Path, k: usize) -> PathBuf {
    member_dir(out, k).join(MARKER)
}

#[test]
fn local_run_with_two_jobs_then_resume_reruns_only_the_unfinished_member() {
    let tmp = tempfile::tempdir().unwrap();
    let file = write_sweep(tmp.path(), "s.ron", THREE_BY_TWO);
    let out = tmp.path().join("out");
    let (f, o) = (file.to_str().unwrap(), out.to_str().unwrap());
    let run = colony(&["sweep", f, "--out", o, "--jobs", "2"]);
    assert_success(&run, "first run");
    assert!(
        stderr(&run).contains("6 ran now, 0 were complete"),
        "{}",
        stderr(&run)
    );
    for k in 0..6 {
        assert!(marker(&out, k).is_file(), "member {k} has its marker");
        let obs = std::fs::read_to_string(member_dir(&out, k).join("observables.csv")).unwrap();
        assert!(obs.lines().count() > 2, "member {k} wrote frames");
        let ron = std::fs::read_to_string(member_dir(&out, k).join("run.ron")).unwrap();
        let a_b = [3.0, 3.0, 4.0, 4.0, 5.0, 5.0][k];
        assert!(
            ron.contains(&format!("aspect_ratio: {a_b:?}")),
            "member {k}: {ron}"
        );
        assert!(ron.contains(&format!("seed: {},", 1 + k % 2)), "member {k}");
    }
    // Mark every folder; drop member 4's marker and leave a stale file.
    for k in 0..6 {
        std::fs::write(member_dir(&out, k).join("sentinel"), "x").unwrap();
    }
    std::fs::remove_file(marker(&out, 4)).unwrap();
    let stamps: Vec<_> = (0..6)
        .map(|k| {
            std::fs::metadata(marker(&out, k))
                .ok()
                .map(|m| m.modified().unwrap())
        })
        .collect();
    let again = colony(&["sweep", f, "--out", o, "--jobs", "2"]);
    assert_success(&again, "resume");
    let text = stderr(&again);
    assert!(
        text.contains("5 complete from an earlier start, 1 to run"),
        "{text}"
    );
    assert!(text.contains("member 4 (a_B = 5, seed = 1) done"), "{text}");
    assert!(!text.contains("member 3 (a_B"), "{text}");
    for (k, stamp) in stamps.iter().enumerate() {
        assert!(marker(&out, k).is_file(), "member {k}");
        let sentinel = member_dir(&out, k).join("sentinel").exists();
        if k == 4 {
            assert!(!sentinel, "member 4's old output was cleared");
            assert!(member_dir(&out, k).join("observables.csv").is_file());
        } else {
            assert!(sentinel, "member {k} was not touched");
            let now = std::fs::metadata(marker(&out, k))
                .unwrap()
                .modified()
                .unwrap();
            assert_eq!(Some(now), *stamp, "member {k}'s marker is the old one");
        }
    }
    // A Slurm array task runs exactly its member.
    std::fs::remove_file(marker(&out, 1)).unwrap();
    std::fs::remove_file(marker(&out, 2)).unwrap();
    let task = Command::new(BIN)
        .args(["sweep", f, "--out", o, "--array-task", "-q"])
        .env("SLURM_ARRAY_TASK_ID", "2")
        .output()
        .unwrap();
    assert_success(&task, "array task 2");
    assert!(marker(&out, 2).is_file());
    assert!(!marker(&out, 1).exists(), "task 2 ran only member 2");
    // The same folder refuses a different sweep.
    let other = write_sweep(
        tmp.path(),
        "other.ron",
        &THREE_BY_TWO.replace("[3, 4, 5]", "[3, 4, 6]"),
    );
    let refused = colony(&["sweep", other.to_str().unwrap(), "--out", o]);
    assert_eq!(refused.status.code(), Some(2), "{}", stderr(&refused));
    assert!(
        stderr(&refused).contains("holds another sweep"),
        "{}",
        stderr(&refused)
    );
    // collect reads the real members: 3 parameter sets of 2 seeds (member 1
    // is unfinished and skipped with a note).
    let collected = tmp.path().join("collected");
    let report = collect(&out, &collected, None).unwrap();
    assert_eq!((report.members, report.groups), (5, 3));
    assert!(
        report
            .notes
            .iter()
            .any(|n| n.contains("skipped 1 unfinished members"))
    );
    let ts = read_csv(&collected.join("final.csv"));
    assert_eq!(ts.len(), 3);
    assert_eq!(get(&ts[0], "members"), "1");
    assert_eq!(get(&ts[1], "members"), "2");
    assert_eq!(get(&ts[1], "n_cells_mean"), "30");
}

/// Rows of a CSV file as (header, value) pairs.
fn read_csv(path: &Path) -> Vec<Vec<(String, String)>> {
    let mut r = csv::Reader::from_path(path).unwrap();
    let h: Vec<String> = r.headers().unwrap().iter().map(str::to_string).collect();
    r.records()
        .map(|rec| {
            let rec = rec.unwrap();
            h.iter()
                .cloned()
                .zip(rec.iter().map(str::to_string))
                .collect()
        })
        .collect()
}

fn get<'a>(row: &'a [(String, String)], col: &str) -> &'a str {
    &row.iter()
        .find(|(h, _)| h == col)
        .unwrap_or_else(|| panic!("no column {col} in {row:?}"))
        .1
}

fn num(row: &[(String, String)], col: &str) -> f64 {
    get(row, col)
        .parse()
        .unwrap_or_else(|_| panic!("{col} = {:?}", get(row, col)))
}

fn close(a: f64, b: f64, what: &str) {
    assert!(
        (a - b).abs() < 1e-12 * b.abs().max(1.0),
        "{what}: {a} != {b}"
    );
}

/// A synthetic member: run.ron with B's aspect ratio, frame interval 0.5,
/// and observables.csv rows `(frame, t, x, periphery_fraction_B, n_B)`.
fn synthetic_member(dir: &Path, a_b: f64, rows: &[(u64, f64, &str, f64, u64)], complete: bool) {
    std::fs::create_dir_all(dir).unwrap();
    std::fs::write(
        dir.join("run.ron"),
        format!(
            "// written by the test\n(populations: [(name: \"A\", aspect_ratio: 10.0), (name: \"B\", aspect_ratio: {a_b:?})], output: (frame_interval: 0.5))\n"
        ),
    )
    .unwrap();
    let mut text =
        String::from("frame,step,t_over_T,n_cells,n_B,x,periphery_fraction_B,correlation_length\n");
    for &(f, t, x, phi, n_b) in rows {
        text.push_str(&format!(
            "{f},{},{t},100,{n_b},{x},{phi},{}\n",
            f * 10,
            0.2 * a_b
        ));
    }
    std::fs::write(dir.join("observables.csv"), text).unwrap();
    if complete {
        std::fs::write(dir.join(MARKER), "done").unwrap();
    }
}

#[test]
fn collect_gives_means_standard_errors_and_the_periphery_fit() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    std::fs::write(
        dir.join("params.csv"),
        "name,path\na_B,populations.1.aspect_ratio\n",
    )
    .unwrap();
    let mut members = String::from("member,folder,seed,a_B\n");
    // Two parameter sets × three seeds, plus a fourth, unfinished seed.
    let sets = [2.0, 6.0];
    let mut k = 0;
    for &a in &sets {
        for seed in 1..=4u64 {
            let folder = format!("members/{k:04}");
            members.push_str(&format!("{k},{folder},{seed},{a}\n"));
            // x at frame f: seed-dependent values 1, 2, 4 (+ 10·f); member
            // with seed 2 leaves x empty at frame 1. periphery_fraction_B =
            // 0.05 + 0.1·a_B + (−0.01, 0, +0.01) by seed at the last frame.
            let noise = [-0.01, 0.0, 0.01, 0.5][seed as usize - 1];
            let base = [1.0, 2.0, 4.0, 100.0][seed as usize - 1];
            let x1 = if seed == 2 {
                String::new()
            } else {
                format!("{}", base + 10.0)
            };
            let rows = [
                (0, 0.0, format!("{base}"), 0.5, 50),
                (1, 0.5 + 0.001 * seed as f64, x1, 0.5, 50),
                (2, 1.0, format!("{}", base + 20.0), 0.4, 50),
                // The stop, off the grid (before t = 1.5).
                (
                    3,
                    1.2,
                    format!("{}", base + 30.0),
                    0.05 + 0.1 * a + noise,
                    40 + seed,
                ),
            ];
            let rows: Vec<_> = rows
                .iter()
                .map(|(f, t, x, p, n)| (*f, *t, x.as_str(), *p, *n))
                .collect();
            synthetic_member(&dir.join(&folder), a, &rows, seed <= 3);
            k += 1;
        }
    }
    std::fs::write(dir.join("members.csv"), members).unwrap();
    let out = dir.join("collected");
    let report = collect(dir, &out, None).unwrap();
    assert_eq!((report.members, report.groups), (6, 2));
    assert!(
        report
            .notes
            .iter()
            .any(|n| n.contains("skipped 2 unfinished members (no `done` marker): 3, 7")),
        "{:?}",
        report.notes
    );
    assert!(
        report
            .notes
            .iter()
            .any(|n| n.contains("no tracer_depth.csv")),
        "{:?}",
        report.notes
    );

    // Three seeds with x = 1, 2, 4: mean 7/3, sample sd √(7/3), se = sd/√3.
    let se3 = ((1.0f64 - 7.0 / 3.0).powi(2)
        + (2.0f64 - 7.0 / 3.0).powi(2)
        + (4.0f64 - 7.0 / 3.0).powi(2))
        / 2.0;
    let se3 = (se3 / 3.0).sqrt();
    let ts = read_csv(&out.join("timeseries.csv"));
    assert_eq!(
        ts.len(),
        2 * 3,
        "3 grid frames per set; the off-grid stop is not one"
    );
    for (i, &a) in sets.iter().enumerate() {
        let rows = &ts[3 * i..3 * i + 3];
        for (f, row) in rows.iter().enumerate() {
            assert_eq!(num(row, "a_B"), a);
            close(num(row, "t_over_T"), 0.5 * f as f64, "grid time");
            assert_eq!(get(row, "members"), "3");
            close(num(row, "step_mean"), 10.0 * f as f64, "step");
            assert_eq!(get(row, "step_se"), "0");
        }
        close(num(&rows[0], "x_mean"), 7.0 / 3.0, "x at frame 0");
        close(num(&rows[0], "x_se"), se3, "se at frame 0");
        // Frame 1: seed 2's x is empty, so the mean is over 11 and 14.
        close(num(&rows[1], "x_mean"), 12.5, "x at frame 1");
        close(num(&rows[1], "x_se"), 1.5, "se at frame 1");
        close(num(&rows[2], "x_mean"), 20.0 + 7.0 / 3.0, "x at frame 2");
        assert!(!ts[0].iter().any(|(h, _)| h == "t_over_T_mean"));
    }
    // The last frame of each member: the off-grid stop.
    let fin = read_csv(&out.join("final.csv"));
    assert_eq!(fin.len(), 2);
    close(num(&fin[0], "x_mean"), 30.0 + 7.0 / 3.0, "final x");
    close(num(&fin[0], "t_over_T_mean"), 1.2, "final t");
    close(
        num(&fin[1], "periphery_fraction_B_mean"),
        0.65,
        "final φ_B at a_B = 6",
    );
    close(
        num(&fin[1], "periphery_fraction_B_se"),
        0.01 / 3f64.sqrt(),
        "se of φ_B",
    );
    // Derived: φ_B − n_B/n_cells with n_B = 41, 42, 43 of 100.
    close(
        num(&fin[0], "periphery_excess_B_mean"),
        0.25 - 0.42,
        "periphery excess",
    );
    // The fit of φ_B against a_B through (2, 0.25) and (6, 0.65).
    let fit = read_csv(&out.join("periphery_fit.csv"));
    assert_eq!(fit.len(), 1, "{fit:?}");
    assert_eq!(get(&fit[0], "population"), "B");
    assert_eq!(get(&fit[0], "column"), "periphery_fraction_B");
    assert_eq!(get(&fit[0], "points"), "2");
    close(num(&fit[0], "slope"), 0.1, "slope");
    close(num(&fit[0], "intercept"), 0.05, "intercept");
    close(num(&fit[0], "r2"), 1.0, "R²");
    let pts = read_csv(&out.join("periphery_vs_aspect.csv"));
    assert_eq!(pts.len(), 2);
    close(num(&pts[0], "aspect_ratio"), 2.0, "x of the first point");
    close(num(&pts[0], "mean"), 0.25, "y of the first point");
    // At a chosen time instead of the last frame: φ_B = 0.4 everywhere at t = 1.
    let at = dir.join("at1");
    collect(dir, &at, Some(1.1)).unwrap();
    let fit = read_csv(&at.join("periphery_fit.csv"));
    close(num(&fit[0], "slope"), 0.0, "flat at t = 1");
    assert_eq!(get(&fit[0], "r2"), "", "R² undefined for a flat line");
    // Correlation length table: 0.2·a_B exactly, no spread.
    let cl = read_csv(&out.join("correlation_length.csv"));
    close(num(&cl[1], "mean"), 1.2, "λ at a_B = 6");
    assert_eq!(get(&cl[1], "se"), "0");
    // A plot for each: PNG files, listed in the report.
    for plot in [
        "periphery_fit_B.png",
        "correlation_length.png",
        "timeseries_periphery_fraction_B.png",
        "timeseries_periphery_excess_B.png",
    ] {
        let bytes = std::fs::read(out.join(plot)).unwrap_or_else(|e| panic!("{plot}: {e}"));
        assert_eq!(&bytes[1..4], b"PNG", "{plot}");
        assert!(
            report.files.iter().any(|f| f == plot),
            "{plot} in {:?}",
            report.files
        );
    }
    assert!(
        !out.join("heterozygosity.png").exists(),
        "no column, no plot"
    );
}

/// Whether a Slurm cluster answers here (`.ci/slurm-up` starts one).
fn slurm_available() -> Result<(), String> {
    match Command::new("sinfo").args(["-h", "-o", "%T"]).output() {
        Err(e) => Err(format!("sinfo not found ({e})")),
        Ok(o) if !o.status.success() => Err(format!(
            "sinfo failed: {}",
            String::from_utf8_lossy(&o.stderr).trim()
        )),
        Ok(o) if String::from_utf8_lossy(&o.stdout).trim().is_empty() => {
            Err("sinfo lists no node".into())
        }
        Ok(_) => Ok(()),
    }
}

#[test]
fn slurm_job_array_runs_every_member() {
    if let Err(why) = slurm_available() {
        if std::env::var("CI").is_ok_and(|v| v == "true") {
            panic!("CI=true but no Slurm cluster: {why} (.ci/run starts one with .ci/slurm-up)");
        }
        // Written to stderr itself, not through `eprintln!`, which the test
        // harness captures: the skip must show in `cargo test`'s output.
        use std::io::Write as _;
        let why = why.lines().next().unwrap_or("").to_string();
        let _ = writeln!(
            std::io::stderr(),
            "SKIPPED sweep::slurm_job_array_runs_every_member: no Slurm cluster here ({why}); start one with .ci/slurm-up and export SLURM_CONF"
        );
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let file = write_sweep(tmp.path(), "s.ron", THREE_BY_TWO);
    let out = tmp.path().join("out");
    let (f, o) = (file.to_str().unwrap(), out.to_str().unwrap());
    let sub = colony(&[
        "sweep",
        f,
        "--out",
        o,
        "--slurm",
        "--submit",
        "--time",
        "00:05:00",
        "--job-name",
        "colony-test",
    ]);
    assert_success(&sub, "submit");
    let id = String::from_utf8_lossy(&sub.stdout).trim().to_string();
    assert!(id.parse::<u64>().is_ok(), "job id {id:?}");
    let script = std::fs::read_to_string(out.join("sweep.sbatch")).unwrap();
    assert!(script.contains("#SBATCH --array=0-5\n"), "{script}");
    assert!(script.contains("#SBATCH --time=00:05:00\n"), "{script}");
    let start = Instant::now();
    while !(0..6).all(|k| marker(&out, k).is_file()) {
        if start.elapsed() > Duration::from_secs(180) {
            let q = Command::new("squeue")
                .args(["-h", "-j", &id])
                .output()
                .unwrap();
            panic!(
                "job array {id} did not finish in 180 s; squeue: {}; logs: {:?}",
                String::from_utf8_lossy(&q.stdout),
                std::fs::read_dir(out.join("logs")).map(|d| d.count())
            );
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    // Wait for the array to leave the queue, then check the tasks' logs.
    while Command::new("squeue")
        .args(["-h", "-j", &id])
        .output()
        .is_ok_and(|q| !q.stdout.is_empty())
    {
        assert!(
            start.elapsed() < Duration::from_secs(240),
            "job {id} stays in the queue"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    let logs: Vec<_> = std::fs::read_dir(out.join("logs"))
        .unwrap()
        .flatten()
        .collect();
    assert_eq!(logs.len(), 6, "one Slurm log per array task");
    let collected = tmp.path().join("collected");
    let report = collect(&out, &collected, None).unwrap();
    assert_eq!((report.members, report.groups), (6, 3));
    for row in read_csv(&collected.join("final.csv")) {
        assert_eq!(get(&row, "members"), "2");
        assert_eq!(get(&row, "n_cells_mean"), "30");
    }
    // After a lost member, the script lists only it.
    std::fs::remove_file(marker(&out, 4)).unwrap();
    let again = colony(&["sweep", f, "--out", o, "--slurm"]);
    assert_success(&again, "rewrite the script");
    let script = std::fs::read_to_string(out.join("sweep.sbatch")).unwrap();
    assert!(script.contains("#SBATCH --array=4\n"), "{script}");
}
