//! Merging a sweep's members (`colony collect`): per parameter set, the
//! mean and standard error over seeds of every numeric column of the
//! members' `observables.csv`, at each output time and at the last frame,
//! and the paper's summary tables and fits.
//!
//! Everything is generic over column names: a column the members do not
//! have is simply absent, and a fit whose columns are missing is skipped
//! with a note saying which column it needs.
//!
//! Frames are matched by time: frame `k` of a member is written at the first
//! step at or after `t = k·Δ` (`Δ` the member's `output.frame_interval`), so
//! rows of equal `k` are the same `t/T` up to one step. A run that stops at a
//! cell count writes one more, earlier-than-grid frame at its stop; that row
//! is not on the grid and enters only the last-frame table (`final.csv`).

use crate::run::RunError;
use crate::scenario::{ScenarioSettings, ron_options};
use crate::sweep::{MARKER, Plan};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// What `collect` did.
#[derive(Clone, Debug, Default)]
pub struct CollectReport {
    /// Members merged.
    pub members: usize,
    /// Parameter sets.
    pub groups: usize,
    /// Files written (names within the output folder).
    pub files: Vec<String>,
    /// Notes for the user: skipped members and fits.
    pub notes: Vec<String>,
}

/// A member's `observables.csv`: column names and rows (`None`: empty or not a number).
#[derive(Clone, Debug, Default)]
pub struct Table {
    /// Column names.
    pub columns: Vec<String>,
    /// Rows.
    pub rows: Vec<Vec<Option<f64>>>,
}

impl Table {
    /// Read a CSV file of numbers.
    pub fn read(path: &Path) -> Result<Self, RunError> {
        let mut r = csv::Reader::from_path(path)
            .map_err(|e| RunError::Io(format!("{}: {e}", path.display())))?;
        let columns: Vec<String> = r
            .headers()
            .map_err(|e| RunError::Input(format!("{}: {e}", path.display())))?
            .iter()
            .map(str::to_string)
            .collect();
        let mut rows = Vec::new();
        for rec in r.records() {
            let rec = rec.map_err(|e| RunError::Input(format!("{}: {e}", path.display())))?;
            rows.push(
                rec.iter()
                    .map(|f| f.trim().parse::<f64>().ok().filter(|x| x.is_finite()))
                    .collect(),
            );
        }
        Ok(Self { columns, rows })
    }

    fn col(&self, name: &str) -> Option<usize> {
        self.columns.iter().position(|c| c == name)
    }
}

/// Mean and standard error of the mean (sample standard deviation over
/// `√n`; `None` below two values) of `xs`.
pub fn mean_se(xs: &[f64]) -> (Option<f64>, Option<f64>) {
    let n = xs.len();
    if n == 0 {
        return (None, None);
    }
    let m = xs.iter().sum::<f64>() / n as f64;
    if n < 2 {
        return (Some(m), None);
    }
    let var = xs.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (n - 1) as f64;
    (Some(m), Some((var / n as f64).sqrt()))
}

/// Least-squares line `y = slope·x + intercept` and its `R²`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LineFit {
    /// Slope.
    pub slope: f64,
    /// Intercept.
    pub intercept: f64,
    /// Coefficient of determination (`None` when every `y` is equal).
    pub r2: Option<f64>,
}

/// Fit a line through `points` (at least two distinct `x`).
pub fn fit_line(points: &[(f64, f64)]) -> Option<LineFit> {
    let n = points.len() as f64;
    if points.len() < 2 {
        return None;
    }
    let mx = points.iter().map(|p| p.0).sum::<f64>() / n;
    let my = points.iter().map(|p| p.1).sum::<f64>() / n;
    let sxx: f64 = points.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = points.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let syy: f64 = points.iter().map(|p| (p.1 - my).powi(2)).sum();
    if sxx <= 0.0 {
        return None;
    }
    let slope = sxy / sxx;
    let intercept = my - slope * mx;
    let ss_res: f64 = points
        .iter()
        .map(|p| (p.1 - (slope * p.0 + intercept)).powi(2))
        .sum();
    Some(LineFit {
        slope,
        intercept,
        r2: (syy > 0.0).then(|| 1.0 - ss_res / syy),
    })
}

struct MemberData {
    values: Vec<String>,
    interval: f64,
    populations: Vec<(String, f64)>,
    table: Table,
}

/// One parameter set: its values and its members (indices into the member list).
struct Group {
    values: Vec<String>,
    members: Vec<usize>,
}

fn fmt(x: Option<f64>) -> String {
    x.map_or(String::new(), |x| format!("{x}"))
}

fn writer(out: &Path, name: &str) -> Result<(csv::Writer<std::fs::File>, PathBuf), RunError> {
    let p = out.join(name);
    let w =
        csv::Writer::from_path(&p).map_err(|e| RunError::Io(format!("{}: {e}", p.display())))?;
    Ok((w, p))
}

fn put(w: &mut csv::Writer<std::fs::File>, p: &Path, rec: &[String]) -> Result<(), RunError> {
    w.write_record(rec)
        .map_err(|e| RunError::Io(format!("{}: {e}", p.display())))
}

fn done(mut w: csv::Writer<std::fs::File>, p: &Path) -> Result<(), RunError> {
    w.flush()
        .map_err(|e| RunError::Io(format!("{}: {e}", p.display())))
}

/// Add derived columns to a member's table: `periphery_excess_<pop>` =
/// `periphery_fraction_<pop> − n_<pop>/n_cells`, the over-representation of
/// a population at the periphery relative to its share of all cells
/// (Fig. 7E), where those columns exist.
fn add_derived(t: &mut Table, pops: &[(String, f64)]) {
    let Some(n) = t.col("n_cells") else { return };
    for (name, _) in pops {
        let (Some(phi), Some(nx)) = (
            t.col(&format!("periphery_fraction_{name}")),
            t.col(&format!("n_{name}")),
        ) else {
            continue;
        };
        t.columns.push(format!("periphery_excess_{name}"));
        for row in &mut t.rows {
            let v = match (row[phi], row[nx], row[n]) {
                (Some(p), Some(a), Some(b)) if b > 0.0 => Some(p - a / b),
                _ => None,
            };
            row.push(v);
        }
    }
}

/// Merge the members of the sweep in `dir` into CSV files in `out`;
/// `at` picks the time (t/T) of the periphery fit (default: the last frame).
pub fn collect(dir: &Path, out: &Path, at: Option<f64>) -> Result<CollectReport, RunError> {
    let plan = Plan::read(dir)?;
    let mut report = CollectReport::default();
    let mut members: Vec<MemberData> = Vec::new();
    let mut unfinished = Vec::new();
    for row in &plan.members {
        let folder = dir.join(&row.folder);
        if !folder.join(MARKER).is_file() {
            unfinished.push(row.member);
            continue;
        }
        let run_ron = folder.join("run.ron");
        let text = std::fs::read_to_string(&run_ron)
            .map_err(|e| RunError::Io(format!("{}: {e}", run_ron.display())))?;
        let settings: ScenarioSettings = ron_options()
            .from_str(&text)
            .map_err(|e| RunError::Input(format!("{}: {e}", run_ron.display())))?;
        let populations: Vec<(String, f64)> = settings
            .populations
            .iter()
            .map(|p| (p.name.clone(), p.aspect_ratio))
            .collect();
        let mut table = Table::read(&folder.join("observables.csv"))?;
        for needed in ["frame", "t_over_T"] {
            if table.col(needed).is_none() {
                return Err(RunError::Input(format!(
                    "{}: no column {needed}",
                    folder.join("observables.csv").display()
                )));
            }
        }
        add_derived(&mut table, &populations);
        members.push(MemberData {
            values: row.values.clone(),
            interval: settings.output.frame_interval,
            populations,
            table,
        });
    }
    if !unfinished.is_empty() {
        let list: Vec<String> = unfinished.iter().take(20).map(|k| k.to_string()).collect();
        report.notes.push(format!(
            "skipped {} unfinished members (no `{MARKER}` marker): {}{}",
            unfinished.len(),
            list.join(", "),
            if unfinished.len() > 20 { ", …" } else { "" }
        ));
    }
    if members.is_empty() {
        return Err(RunError::Input(format!(
            "{}: no complete member to collect (run `colony sweep` first)",
            dir.display()
        )));
    }
    std::fs::create_dir_all(out)
        .map_err(|e| RunError::Io(format!("creating {}: {e}", out.display())))?;
    let mut groups: Vec<Group> = Vec::new();
    for (i, m) in members.iter().enumerate() {
        match groups.iter_mut().find(|g| g.values == m.values) {
            Some(g) => g.members.push(i),
            None => groups.push(Group {
                values: m.values.clone(),
                members: vec![i],
            }),
        }
    }
    // Every column, in order of first appearance, without the frame index.
    let mut columns: Vec<String> = Vec::new();
    for m in &members {
        for c in &m.table.columns {
            if c != "frame" && !columns.contains(c) {
                columns.push(c.clone());
            }
        }
    }
    let param_names: Vec<String> = plan.params.iter().map(|p| p.0.clone()).collect();
    let stats_header = |lead: &[&str]| {
        let mut h: Vec<String> = param_names.clone();
        h.extend(lead.iter().map(|s| s.to_string()));
        for c in &columns {
            h.push(format!("{c}_mean"));
            h.push(format!("{c}_se"));
        }
        h
    };
    let stats = |rows: &[(&MemberData, usize)]| -> Vec<String> {
        let mut rec = Vec::new();
        for c in &columns {
            let xs: Vec<f64> = rows
                .iter()
                .filter_map(|(m, r)| m.table.col(c).and_then(|j| m.table.rows[*r][j]))
                .collect();
            let (mean, se) = mean_se(&xs);
            rec.push(fmt(mean));
            rec.push(fmt(se));
        }
        rec
    };

    // timeseries.csv: per group and grid time.
    let (mut w, p) = writer(out, "timeseries.csv")?;
    let mut header = stats_header(&["t_over_T", "members"]);
    // The grid time replaces the per-row mean of t_over_T.
    let tpos = columns.iter().position(|c| c == "t_over_T");
    if let Some(tp) = tpos {
        let at = param_names.len() + 2 + 2 * tp;
        header.drain(at..at + 2);
    }
    put(&mut w, &p, &header)?;
    // Grid rows by group: frame index -> (member, row).
    let mut grid: Vec<BTreeMap<u64, Vec<(usize, usize)>>> = Vec::new();
    for g in &groups {
        let mut by_frame: BTreeMap<u64, Vec<(usize, usize)>> = BTreeMap::new();
        for &i in &g.members {
            let m = &members[i];
            let (fc, tc) = (
                m.table.col("frame").unwrap_or(0),
                m.table.col("t_over_T").unwrap_or(0),
            );
            for (r, row) in m.table.rows.iter().enumerate() {
                let (Some(f), Some(t)) = (row[fc], row[tc]) else {
                    continue;
                };
                let nominal = f * m.interval;
                if t >= nominal - 1e-9 * nominal.abs().max(1.0) {
                    by_frame.entry(f as u64).or_default().push((i, r));
                }
            }
        }
        grid.push(by_frame);
    }
    for (g, by_frame) in groups.iter().zip(&grid) {
        for (&f, rows) in by_frame {
            let interval = members[rows[0].0].interval;
            let pairs: Vec<(&MemberData, usize)> =
                rows.iter().map(|&(i, r)| (&members[i], r)).collect();
            let mut rec = g.values.clone();
            rec.push(crate::sweep::tidy_number(f as f64 * interval));
            rec.push(rows.len().to_string());
            let mut s = stats(&pairs);
            if let Some(tp) = tpos {
                s.drain(2 * tp..2 * tp + 2);
            }
            rec.extend(s);
            put(&mut w, &p, &rec)?;
        }
    }
    done(w, &p)?;
    report.files.push("timeseries.csv".into());

    // final.csv: per group, over each member's last row.
    let (mut w, p) = writer(out, "final.csv")?;
    put(&mut w, &p, &stats_header(&["members"]))?;
    for g in &groups {
        let pairs: Vec<(&MemberData, usize)> = g
            .members
            .iter()
            .filter(|&&i| !members[i].table.rows.is_empty())
            .map(|&i| (&members[i], members[i].table.rows.len() - 1))
            .collect();
        let mut rec = g.values.clone();
        rec.push(pairs.len().to_string());
        rec.extend(stats(&pairs));
        put(&mut w, &p, &rec)?;
    }
    done(w, &p)?;
    report.files.push("final.csv".into());

    // The value of column `c` per group: at the last frame, or at grid time `at`.
    let value_at = |gi: usize, c: &str, at: Option<f64>| -> (Option<f64>, Option<f64>, usize) {
        let g = &groups[gi];
        let xs: Vec<f64> = match at {
            None => g
                .members
                .iter()
                .filter_map(|&i| {
                    let t = &members[i].table;
                    t.col(c).and_then(|j| t.rows.last().and_then(|r| r[j]))
                })
                .collect(),
            Some(at) => {
                let best = grid[gi].iter().min_by(|a, b| {
                    let ta = *a.0 as f64 * members[a.1[0].0].interval;
                    let tb = *b.0 as f64 * members[b.1[0].0].interval;
                    (ta - at).abs().total_cmp(&(tb - at).abs())
                });
                match best {
                    Some((&f, rows))
                        if (f as f64 * members[rows[0].0].interval - at).abs()
                            <= 0.5 * members[rows[0].0].interval + 1e-9 =>
                    {
                        rows.iter()
                            .filter_map(|&(i, r)| {
                                let t = &members[i].table;
                                t.col(c).and_then(|j| t.rows[r][j])
                            })
                            .collect()
                    }
                    _ => Vec::new(),
                }
            }
        };
        let (m, se) = mean_se(&xs);
        (m, se, xs.len())
    };

    // Tables of one final-time observable per parameter set (Figs. 5D, 5G, 6B).
    for (column, file, figure) in [
        ("heterozygosity", "heterozygosity.csv", "Fig. 5D"),
        ("correlation_length", "correlation_length.csv", "Fig. 5G"),
        ("tracer_depth", "tracer_depth.csv", "Fig. 6B"),
    ] {
        if !columns.iter().any(|c| c == column) {
            report.notes.push(format!(
                "no {file} ({figure}): the members' observables.csv has no column `{column}`"
            ));
            continue;
        }
        let (mut w, p) = writer(out, file)?;
        let mut h = param_names.clone();
        h.extend(["members", "mean", "se"].map(String::from));
        put(&mut w, &p, &h)?;
        for (gi, g) in groups.iter().enumerate() {
            let (m, se, n) = value_at(gi, column, None);
            let mut rec = g.values.clone();
            rec.extend([n.to_string(), fmt(m), fmt(se)]);
            put(&mut w, &p, &rec)?;
        }
        done(w, &p)?;
        report.files.push(file.into());
    }

    // Periphery share against aspect ratio, with a linear fit (Fig. 3B).
    let pops = members[0].populations.clone();
    let mut fit_rows: Vec<Vec<String>> = Vec::new();
    let mut point_rows: Vec<Vec<String>> = Vec::new();
    let mut any_periphery = false;
    for (pi, (pop, _)) in pops.iter().enumerate() {
        let prefix = format!("periphery_fraction_{pop}");
        let cols: Vec<&String> = columns
            .iter()
            .filter(|c| **c == prefix || c.starts_with(&format!("{prefix}_")))
            .collect();
        if cols.is_empty() {
            continue;
        }
        any_periphery = true;
        let drives = |path: &str| {
            path == format!("populations.{pi}.aspect_ratio")
                || path == format!("populations.{pop}.aspect_ratio")
        };
        let Some(x_param) = plan.params.iter().position(|(_, path)| drives(path)) else {
            report.notes.push(format!(
                "no periphery fit for {pop}: no parameter of the sweep varies its aspect ratio (populations.{pi}.aspect_ratio)"
            ));
            continue;
        };
        // Families: parameter sets equal in every other parameter.
        let mut families: Vec<(Vec<String>, Vec<usize>)> = Vec::new();
        for (gi, g) in groups.iter().enumerate() {
            let key: Vec<String> = g
                .values
                .iter()
                .enumerate()
                .filter(|(k, _)| *k != x_param)
                .map(|(k, v)| format!("{}={v}", param_names[k]))
                .collect();
            match families.iter_mut().find(|f| f.0 == key) {
                Some(f) => f.1.push(gi),
                None => families.push((key, vec![gi])),
            }
        }
        for col in cols {
            for (key, gis) in &families {
                let mut pts = Vec::new();
                for &gi in gis {
                    let a = members[groups[gi].members[0]].populations[pi].1;
                    let (m, se, n) = value_at(gi, col, at);
                    let mut rec = key.clone();
                    rec.extend([
                        pop.clone(),
                        col.clone(),
                        at.map_or("final".into(), |t| format!("{t}")),
                        format!("{a}"),
                        n.to_string(),
                        fmt(m),
                        fmt(se),
                    ]);
                    point_rows.push(rec);
                    if let Some(m) = m {
                        pts.push((a, m));
                    }
                }
                let fit = fit_line(&pts);
                let mut rec = key.clone();
                rec.extend([
                    pop.clone(),
                    col.clone(),
                    at.map_or("final".into(), |t| format!("{t}")),
                    pts.len().to_string(),
                    fmt(fit.map(|f| f.slope)),
                    fmt(fit.map(|f| f.intercept)),
                    fmt(fit.and_then(|f| f.r2)),
                ]);
                fit_rows.push(rec);
            }
        }
    }
    if !any_periphery {
        report.notes.push(
            "no periphery fit (Fig. 3B): the members' observables.csv has no column `periphery_fraction_<population>`".into(),
        );
    }
    if !fit_rows.is_empty() {
        for (file, lead, rows) in [
            (
                "periphery_vs_aspect.csv",
                vec![
                    "population",
                    "column",
                    "t_over_T",
                    "aspect_ratio",
                    "members",
                    "mean",
                    "se",
                ],
                &point_rows,
            ),
            (
                "periphery_fit.csv",
                vec![
                    "population",
                    "column",
                    "t_over_T",
                    "points",
                    "slope",
                    "intercept",
                    "r2",
                ],
                &fit_rows,
            ),
        ] {
            // The family (every parameter but the fitted aspect ratio, which
            // differs between populations) is one `others` column of
            // `name=value` pairs.
            let (mut w, p) = writer(out, file)?;
            let mut h = vec!["others".to_string()];
            h.extend(lead.iter().map(|s| s.to_string()));
            put(&mut w, &p, &h)?;
            for r in rows {
                let nlead = lead.len();
                let key = &r[..r.len() - nlead];
                let rest = &r[r.len() - nlead..];
                let mut rec = vec![key.join("; ")];
                rec.extend(rest.iter().cloned());
                put(&mut w, &p, &rec)?;
            }
            done(w, &p)?;
            report.files.push(file.into());
        }
    }
    report.members = members.len();
    report.groups = groups.len();
    Ok(report)
}
