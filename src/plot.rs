//! Time-series plots of a run from its `observables.csv`, against t/T:
//! the colony size N (log axis), periphery fractions, radial order,
//! heterozygosity, nematic order and the tracers' depth — each plot drawn
//! when its columns exist.
//! A column with empty fields (a measurement taken only at some frames) is
//! drawn through the frames that have a value, with a marker on each.
//! Built with [`crate::chart`].

use crate::chart::{Chart, Marker, Scale, Series};
use crate::draw::{Format, Rgba};
use crate::render::RunInfo;
use crate::run::RunError;
use std::path::{Path, PathBuf};

/// A CSV table of numbers by column (an empty or non-numeric field is NaN).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Table {
    /// Column names, in order.
    pub names: Vec<String>,
    /// Columns, in the order of `names`.
    pub columns: Vec<Vec<f64>>,
}

impl Table {
    /// Read a CSV file with a header.
    pub fn read(path: &Path) -> Result<Self, RunError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| RunError::Input(format!("{}: cannot read ({e})", path.display())))?;
        Self::parse(&text).map_err(|e| RunError::Input(format!("{}: {e}", path.display())))
    }

    /// Parse CSV text with a header.
    pub fn parse(text: &str) -> Result<Self, String> {
        let mut rdr = csv::ReaderBuilder::new().from_reader(text.as_bytes());
        let names: Vec<String> = rdr
            .headers()
            .map_err(|e| e.to_string())?
            .iter()
            .map(str::to_string)
            .collect();
        let mut columns = vec![Vec::new(); names.len()];
        for rec in rdr.records() {
            let rec = rec.map_err(|e| e.to_string())?;
            for (k, col) in columns.iter_mut().enumerate() {
                col.push(rec.get(k).and_then(|f| f.parse().ok()).unwrap_or(f64::NAN));
            }
        }
        Ok(Self { names, columns })
    }

    /// The column called `name`.
    pub fn column(&self, name: &str) -> Option<&[f64]> {
        self.names
            .iter()
            .position(|n| n == name)
            .map(|k| self.columns[k].as_slice())
    }
}

/// One plot: a file stem, a title, a y label and scale, an optional fixed y
/// range, and which columns it shows.
struct PlotSpec {
    stem: &'static str,
    prefix: &'static str,
    title: &'static str,
    y_label: &'static str,
    scale: Scale,
    y_range: Option<(f64, f64)>,
    columns: Vec<String>,
    /// The legend name of the column named `prefix` itself.
    whole: &'static str,
}

/// The plots for the columns of `table`: N(t) (`n_cells`, `n_<pop>`), the
/// periphery fractions (`periphery_fraction…`), radial order
/// (`radial_order`, `radial_order_<pop>`), heterozygosity
/// (`heterozygosity…`), nematic order (`nematic_order…`) and the passive
/// cells' depth inside the boundary (`tracer_depth`).
fn plot_specs(table: &Table, populations: &[String]) -> Vec<PlotSpec> {
    let has_data = |n: &String| {
        table
            .column(n)
            .is_some_and(|c| c.iter().any(|v| v.is_finite()))
    };
    let with_prefix = |p: &str| -> Vec<String> {
        table
            .names
            .iter()
            .filter(|n| n.as_str() == p || n.starts_with(&format!("{p}_")))
            .filter(|n| has_data(n))
            .cloned()
            .collect()
    };
    let counts: Vec<String> = std::iter::once("n_cells".to_string())
        .chain(populations.iter().map(|p| format!("n_{p}")))
        .filter(|n| has_data(n))
        .collect();
    vec![
        PlotSpec {
            stem: "cells",
            prefix: "n",
            title: "Colony size",
            y_label: "number of cells N",
            scale: Scale::Log,
            y_range: None,
            columns: counts,
            whole: "all cells",
        },
        PlotSpec {
            stem: "periphery",
            prefix: "periphery_fraction",
            title: "Periphery fractions",
            y_label: "fraction of the periphery φ",
            scale: Scale::Linear,
            y_range: Some((0.0, 1.0)),
            columns: with_prefix("periphery_fraction"),
            whole: "all cells",
        },
        PlotSpec {
            stem: "radial_order",
            prefix: "radial_order",
            title: "Radial order",
            y_label: "mean radial order s̄_r",
            scale: Scale::Linear,
            y_range: None,
            columns: with_prefix("radial_order"),
            whole: "all cells",
        },
        PlotSpec {
            stem: "heterozygosity",
            prefix: "heterozygosity",
            title: "Local heterozygosity",
            y_label: "mean local heterozygosity H̄₀",
            scale: Scale::Linear,
            y_range: None,
            columns: with_prefix("heterozygosity"),
            whole: "all cells",
        },
        PlotSpec {
            stem: "nematic_order",
            prefix: "nematic_order",
            title: "Nematic order",
            y_label: "nematic order S",
            scale: Scale::Linear,
            y_range: Some((0.0, 1.0)),
            columns: with_prefix("nematic_order"),
            whole: "all cells",
        },
        PlotSpec {
            stem: "tracer_depth",
            prefix: "tracer_depth",
            title: "Tracer depth",
            y_label: "mean depth of the passive cells inside the boundary (d)",
            scale: Scale::Linear,
            y_range: None,
            columns: with_prefix("tracer_depth"),
            whole: "passive cells",
        },
    ]
}

/// The series style of `column`: a population's colour for `…_<pop>`
/// columns, black for the colony-wide one, dashed grey for `…_balanced`.
fn styled(series: Series, column: &str, run: Option<&RunInfo>) -> Series {
    if column.ends_with("_balanced") {
        return series.with_color(Rgba::rgb(0x60, 0x60, 0x60)).dashed();
    }
    if let Some(run) = run {
        for (name, _) in &run.populations {
            if column.ends_with(&format!("_{name}")) {
                return series.with_color(run.color_of(name));
            }
            if column.contains(&format!("_{name}_w")) {
                // Another periphery width: the population's colour, thinner and dashed.
                return series
                    .with_color(run.color_of(name))
                    .with_width(1.2)
                    .dashed();
            }
        }
    }
    series.with_color(Rgba::rgb(0x20, 0x20, 0x20))
}

/// The legend name of `column` in a plot of `prefix…` columns: `whole`
/// for the column `prefix` itself (and `n_cells`), the population for
/// `prefix_<pop>`, the population and periphery width for
/// `prefix_<pop>_w<W>`, the rest of the name otherwise (`balanced`).
fn legend_name(column: &str, prefix: &str, whole: &str, populations: &[String]) -> String {
    if column == prefix || column == "n_cells" {
        return whole.into();
    }
    let rest = column
        .strip_prefix(prefix)
        .map_or(column, |r| r.trim_start_matches('_'));
    for p in populations {
        if rest == p {
            return p.clone();
        }
        if let Some(w) = rest.strip_prefix(&format!("{p}_w")) {
            return format!("{p}, w_p = {w} d");
        }
    }
    rest.replace('_', " ")
}

/// Write the time-series plots of the run in `dir` into `out` (default
/// `DIR/plots`), in each of `formats`. Returns the files written.
pub fn plot_run(
    dir: &Path,
    out: Option<&Path>,
    formats: &[Format],
) -> Result<Vec<PathBuf>, RunError> {
    let table = Table::read(&dir.join("observables.csv"))?;
    let run = RunInfo::read(dir).ok();
    let t = table.column("t_over_T").ok_or_else(|| {
        RunError::Input(format!(
            "{}: no t_over_T column",
            dir.join("observables.csv").display()
        ))
    })?;
    let populations: Vec<String> = match &run {
        Some(r) => r.populations.iter().map(|p| p.0.clone()).collect(),
        None => table
            .names
            .iter()
            .filter_map(|n| n.strip_prefix("n_"))
            .filter(|n| *n != "cells")
            .map(str::to_string)
            .collect(),
    };
    let out_dir = out.map_or_else(|| dir.join("plots"), Path::to_path_buf);
    std::fs::create_dir_all(&out_dir)
        .map_err(|e| RunError::Io(format!("creating {}: {e}", out_dir.display())))?;
    let mut written = Vec::new();
    for spec in plot_specs(&table, &populations) {
        if spec.columns.is_empty() {
            continue;
        }
        let mut chart = Chart::new(spec.title)
            .x_axis("time t/T", Scale::Linear)
            .y_axis(spec.y_label, spec.scale);
        if let Some((lo, hi)) = spec.y_range {
            chart = chart.y_range(lo, hi);
        }
        for c in &spec.columns {
            let ys = table.column(c).expect("listed columns exist");
            // A measurement taken only at some frames (`at: Snapshots`)
            // has empty fields between: join its points and mark them.
            let all = t.len();
            let pts: Vec<(f64, f64)> = t
                .iter()
                .copied()
                .zip(ys.iter().copied())
                .filter(|(x, y)| x.is_finite() && y.is_finite())
                .collect();
            let sparse = pts.len() < all;
            let name = legend_name(c, spec.prefix, spec.whole, &populations);
            let mut series = styled(Series::line(name, pts), c, run.as_ref());
            if sparse {
                series = series.with_marker(Marker::Circle);
            }
            chart = chart.series(series);
        }
        let drawing = chart
            .to_drawing()
            .map_err(|e| RunError::Input(format!("{}: {e}", spec.stem)))?;
        for f in formats {
            let path = out_dir.join(format!("{}.{}", spec.stem, f.extension()));
            drawing.save(&path).map_err(RunError::Io)?;
            written.push(path);
        }
    }
    Ok(written)
}
