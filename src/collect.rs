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

use crate::chart::{Chart, Fit, Marker, PALETTE, Scale, Series, linear_fit};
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
    let mut fits: Vec<FitPlot> = Vec::new();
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
                let mut shown = Vec::new();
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
                        shown.push((a, m, se));
                    }
                }
                let fit = linear_fit(&pts);
                if *col == prefix {
                    fits.push(FitPlot {
                        x_name: plan.params[x_param].0.clone(),
                        family: key.join(", "),
                        pop: pop.clone(),
                        points: shown,
                        fit,
                    });
                }
                let mut rec = key.clone();
                rec.extend([
                    pop.clone(),
                    col.clone(),
                    at.map_or("final".into(), |t| format!("{t}")),
                    pts.len().to_string(),
                    fmt(fit.map(|f| f.slope)),
                    fmt(fit.map(|f| f.intercept)),
                    fmt(fit.map(|f| f.r2).filter(|r| r.is_finite())),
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
    // Plots: the fits, the final-time tables and a few time series.
    let label = |values: &[String], skip: Option<usize>| -> String {
        let parts: Vec<String> = param_names
            .iter()
            .zip(values)
            .enumerate()
            .filter(|(k, _)| Some(*k) != skip)
            .map(|(_, (n, v))| format!("{n}={v}"))
            .collect();
        if parts.is_empty() {
            "mean ± SE".into()
        } else {
            parts.join(", ")
        }
    };
    for pop in pops.iter().map(|p| &p.0) {
        let mine: Vec<&FitPlot> = fits.iter().filter(|f| &f.pop == pop).collect();
        if mine.is_empty() {
            continue;
        }
        let x_name = &mine[0].x_name;
        let mut chart = Chart::new(format!(
            "periphery_fraction_{pop} against {x_name} ({})",
            at.map_or("last frame".into(), |t| format!("t/T = {t}"))
        ))
        .x_axis(format!("aspect ratio of {pop} ({x_name})"), Scale::Linear)
        .y_axis(format!("periphery fraction of {pop}"), Scale::Linear);
        for (i, f) in mine.iter().enumerate() {
            let color = PALETTE[i % PALETTE.len()];
            let name = if f.family.is_empty() {
                "mean ± SE".to_string()
            } else {
                f.family.clone()
            };
            chart = with_errors(chart, &name, &f.points, color, Marker::ALL[i % 5], false);
            if let Some(fit) = f.fit {
                let (x0, x1) = f
                    .points
                    .iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
                        (a.min(p.0), b.max(p.0))
                    });
                chart = chart.series(
                    Series::line(fit_label(&fit), fit.points(x0, x1, 2))
                        .with_color(color)
                        .dashed(),
                );
            }
        }
        save_chart(
            &chart,
            out,
            &format!("periphery_fit_{pop}.png"),
            &mut report,
        );
    }
    let numeric_param =
        (0..param_names.len()).find(|&k| groups.iter().all(|g| numeric(&g.values[k]).is_some()));
    for (column, figure) in [
        ("heterozygosity", "Fig. 5D–E"),
        ("correlation_length", "Fig. 5G"),
        ("tracer_depth", "Fig. 6B"),
    ] {
        if !columns.iter().any(|c| c == column) {
            continue;
        }
        let Some(xk) = numeric_param else {
            report.notes.push(format!(
                "no plot of {column}: no parameter with numeric values for its x axis"
            ));
            continue;
        };
        let mut lines: Vec<(String, Vec<Point>)> = Vec::new();
        for (gi, g) in groups.iter().enumerate() {
            let (Some(m), se, _) = value_at(gi, column, None) else {
                continue;
            };
            let x = numeric(&g.values[xk]).unwrap_or(f64::NAN);
            let name = label(&g.values, Some(xk));
            match lines.iter_mut().find(|l| l.0 == name) {
                Some(l) => l.1.push((x, m, se)),
                None => lines.push((name, vec![(x, m, se)])),
            }
        }
        if lines.is_empty() {
            continue;
        }
        let mut chart = Chart::new(format!("{column} at the last frame ({figure})"))
            .x_axis(param_names[xk].clone(), Scale::Linear)
            .y_axis(column, Scale::Linear);
        for (i, (name, pts)) in lines.iter_mut().enumerate() {
            pts.sort_by(|a, b| a.0.total_cmp(&b.0));
            chart = with_errors(
                chart,
                name,
                pts,
                PALETTE[i % PALETTE.len()],
                Marker::ALL[i % 5],
                true,
            );
        }
        save_chart(&chart, out, &format!("{column}.png"), &mut report);
    }
    let mut series_columns: Vec<String> = Vec::new();
    for (pop, _) in &pops {
        series_columns.push(format!("periphery_fraction_{pop}"));
        series_columns.push(format!("periphery_excess_{pop}"));
    }
    series_columns.extend(["radial_order".to_string(), "heterozygosity".to_string()]);
    series_columns.retain(|c| columns.contains(c));
    if groups.len() > MAX_LINES {
        report.notes.push(format!(
            "no time-series plots: {} parameter sets are more lines than a plot can show ({MAX_LINES}); timeseries.csv has them",
            groups.len()
        ));
    } else {
        for column in &series_columns {
            let mut chart = Chart::new(format!("{column}, mean over seeds"))
                .x_axis("t/T", Scale::Linear)
                .y_axis(column.clone(), Scale::Linear);
            let mut any = false;
            for (gi, (g, by_frame)) in groups.iter().zip(&grid).enumerate() {
                let pts: Vec<(f64, f64)> = by_frame
                    .iter()
                    .filter_map(|(&f, rows)| {
                        let xs: Vec<f64> = rows
                            .iter()
                            .filter_map(|&(i, r)| {
                                let t = &members[i].table;
                                t.col(column).and_then(|j| t.rows[r][j])
                            })
                            .collect();
                        let (m, _) = mean_se(&xs);
                        m.map(|m| (f as f64 * members[rows[0].0].interval, m))
                    })
                    .collect();
                any |= !pts.is_empty();
                chart = chart.series(
                    Series::line(label(&g.values, None).replace("mean ± SE", "mean"), pts)
                        .with_color(PALETTE[gi % PALETTE.len()]),
                );
            }
            if any {
                save_chart(
                    &chart,
                    out,
                    &format!("timeseries_{column}.png"),
                    &mut report,
                );
            }
        }
    }
    report.members = members.len();
    report.groups = groups.len();
    Ok(report)
}

/// Most lines in one time-series plot.
const MAX_LINES: usize = 10;

/// A plotted mean: `(x, mean, standard error)`.
type Point = (f64, f64, Option<f64>);

/// One fitted family of points for the periphery plot.
struct FitPlot {
    /// The parameter on the x axis.
    x_name: String,
    /// The other parameters' values.
    family: String,
    pop: String,
    /// `(aspect ratio, mean, standard error)`.
    points: Vec<Point>,
    fit: Option<Fit>,
}

/// The number a parameter value (RON text) stands for.
fn numeric(v: &str) -> Option<f64> {
    crate::sweep::tree::parse_value(v)
        .ok()
        .and_then(|n| n.as_f64())
}

fn fit_label(f: &Fit) -> String {
    let r2 = if f.r2.is_finite() {
        format!(", R² = {:.3}", f.r2)
    } else {
        String::new()
    };
    format!("fit: {:.4} a + {:.4}{r2}", f.slope, f.intercept)
}

/// Add the means `(x, mean, se)` as a series with markers, and their
/// standard errors as bars (one unnamed series, broken between bars).
fn with_errors(
    chart: Chart,
    name: &str,
    points: &[Point],
    color: crate::draw::Rgba,
    marker: Marker,
    line: bool,
) -> Chart {
    let means: Vec<(f64, f64)> = points.iter().map(|p| (p.0, p.1)).collect();
    let s = Series::line(name, means)
        .with_marker(marker)
        .with_color(color);
    let chart = chart.series(if line { s } else { s.without_line() });
    let mut bars = Vec::new();
    for &(x, m, se) in points {
        if let Some(se) = se.filter(|se| *se > 0.0) {
            bars.extend([(x, m - se), (x, m + se), (f64::NAN, f64::NAN)]);
        }
    }
    if bars.is_empty() {
        chart
    } else {
        chart.series(Series::line("", bars).with_color(color).with_width(1.5))
    }
}

fn save_chart(chart: &Chart, out: &Path, name: &str, report: &mut CollectReport) {
    match chart.save(&out.join(name)) {
        Ok(()) => report.files.push(name.to_string()),
        Err(e) => report.notes.push(format!("plot {name} not drawn: {e}")),
    }
}
