//! Charts for reports: named series of points drawn as lines and/or markers
//! on linear or logarithmic axes, optional shaded horizontal bands, axis
//! labels, a title and a legend, saved as PNG or SVG.
//!
//! The time-series plots of a run ([`crate::plot`]) are built with it; so can
//! be an error-against-cost chart (log–log, one line per method, a band per
//! observable's tolerance), a stability chart or a scatter plot with a fitted
//! line:
//!
//! ```
//! use colony::chart::{Chart, Scale, Series, Marker, linear_fit};
//! let cost = [1e3, 1e4, 1e5];
//! let chart = Chart::new("Error against cost")
//!     .x_axis("force evaluations", Scale::Log)
//!     .y_axis("error in φ_B", Scale::Log)
//!     .series(Series::line("euler", cost.iter().map(|&c| (c, 10.0 / c)).collect())
//!         .with_marker(Marker::Circle))
//!     .series(Series::line("heun", cost.iter().map(|&c| (c, 1e3 / (c * c))).collect())
//!         .with_marker(Marker::Square))
//!     .band("tolerance", 1e-4, 1e-3);
//! let svg = chart.to_drawing().unwrap().to_svg();
//! assert!(svg.contains("euler"));
//!
//! // A scatter with its least-squares line.
//! let pts = vec![(1.0, 2.1), (2.0, 3.9), (3.0, 6.2)];
//! let fit = linear_fit(&pts).unwrap();
//! let chart = Chart::new("φ_B against a_B")
//!     .series(Series::scatter("runs", pts))
//!     .series(Series::line("fit", fit.points(1.0, 3.0, 2)));
//! assert!(chart.to_drawing().is_ok());
//! ```

use crate::draw::{Anchor, Drawing, Item, Layer, PathData, Rgba, Stroke, Text};
use std::path::Path;

/// How an axis maps values.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Scale {
    /// Linear.
    Linear,
    /// Base-10 logarithmic: values ≤ 0 are left out.
    Log,
}

/// One axis: its label, scale and (optional) fixed range.
#[derive(Clone, Debug, PartialEq)]
pub struct Axis {
    /// Label under (x) or beside (y) the axis.
    pub label: String,
    /// Linear or logarithmic.
    pub scale: Scale,
    /// Fixed `(low, high)`; `None` fits the data (and bands) with a margin.
    pub range: Option<(f64, f64)>,
}

impl Default for Axis {
    fn default() -> Self {
        Self {
            label: String::new(),
            scale: Scale::Linear,
            range: None,
        }
    }
}

/// Marker shapes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Marker {
    /// A filled circle.
    Circle,
    /// A filled square.
    Square,
    /// A filled triangle, point up.
    Triangle,
    /// A filled diamond.
    Diamond,
    /// A cross (×).
    Cross,
}

impl Marker {
    /// Markers in the order series get them by default.
    pub const ALL: [Marker; 5] = [
        Marker::Circle,
        Marker::Square,
        Marker::Triangle,
        Marker::Diamond,
        Marker::Cross,
    ];
}

/// A named series of `(x, y)` points. Non-finite points (and, on a log axis,
/// non-positive ones) break the line.
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    /// Legend name.
    pub name: String,
    /// The points, in drawing order.
    pub points: Vec<(f64, f64)>,
    /// Join the points with a line.
    pub line: bool,
    /// Draw a marker at each point.
    pub marker: Option<Marker>,
    /// Colour; `None` takes the next colour of [`PALETTE`].
    pub color: Option<Rgba>,
    /// Dashed line.
    pub dashed: bool,
    /// Line width in pixels (default 2).
    pub width: f32,
}

impl Series {
    /// Points joined by a line, no markers.
    pub fn line(name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self {
            name: name.into(),
            points,
            line: true,
            marker: None,
            color: None,
            dashed: false,
            width: 2.0,
        }
    }

    /// Markers only (a scatter plot), circles.
    pub fn scatter(name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self {
            line: false,
            marker: Some(Marker::Circle),
            ..Self::line(name, points)
        }
    }

    /// Draw `marker` at each point.
    pub fn with_marker(mut self, marker: Marker) -> Self {
        self.marker = Some(marker);
        self
    }

    /// Use colour `color`.
    pub fn with_color(mut self, color: Rgba) -> Self {
        self.color = Some(color);
        self
    }

    /// Dash the line.
    pub fn dashed(mut self) -> Self {
        self.dashed = true;
        self
    }

    /// Line width in pixels.
    pub fn with_width(mut self, width: f32) -> Self {
        self.width = width;
        self
    }

    /// Markers only, no line.
    pub fn without_line(mut self) -> Self {
        self.line = false;
        self
    }
}

/// A horizontal shaded band from `lo` to `hi` on the y axis (e.g. an
/// observable's tolerance), across the whole plot, listed in the legend.
#[derive(Clone, Debug, PartialEq)]
pub struct Band {
    /// Legend name (empty: not listed).
    pub label: String,
    /// Lower edge.
    pub lo: f64,
    /// Upper edge.
    pub hi: f64,
    /// Colour (drawn at 20 % opacity); `None` takes the next colour of [`PALETTE`].
    pub color: Option<Rgba>,
}

/// Series and band colours, in order (Tableau 10).
pub const PALETTE: [Rgba; 10] = [
    Rgba::rgb(0x1f, 0x77, 0xb4),
    Rgba::rgb(0xff, 0x7f, 0x0e),
    Rgba::rgb(0x2c, 0xa0, 0x2c),
    Rgba::rgb(0xd6, 0x27, 0x28),
    Rgba::rgb(0x94, 0x67, 0xbd),
    Rgba::rgb(0x8c, 0x56, 0x4b),
    Rgba::rgb(0xe3, 0x77, 0xc2),
    Rgba::rgb(0x7f, 0x7f, 0x7f),
    Rgba::rgb(0xbc, 0xbd, 0x22),
    Rgba::rgb(0x17, 0xbe, 0xcf),
];

/// A chart: build with the methods, then [`Chart::to_drawing`] or [`Chart::save`].
#[derive(Clone, Debug, PartialEq)]
pub struct Chart {
    /// Title above the plot.
    pub title: String,
    /// The x axis.
    pub x: Axis,
    /// The y axis.
    pub y: Axis,
    /// The series, drawn in order.
    pub series: Vec<Series>,
    /// Shaded horizontal bands, drawn under the series.
    pub bands: Vec<Band>,
    /// Width in pixels (default 900).
    pub width: u32,
    /// Height in pixels (default 560).
    pub height: u32,
}

/// A least-squares line `y = slope·x + intercept`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fit {
    /// Slope.
    pub slope: f64,
    /// Intercept at x = 0.
    pub intercept: f64,
    /// Coefficient of determination R² (1 for points on a line; NaN when all y are equal).
    pub r2: f64,
}

impl Fit {
    /// The fitted value at `x`.
    pub fn at(&self, x: f64) -> f64 {
        self.slope * x + self.intercept
    }

    /// `n ≥ 2` points of the line evenly spaced from `x0` to `x1`.
    pub fn points(&self, x0: f64, x1: f64, n: usize) -> Vec<(f64, f64)> {
        let n = n.max(2);
        (0..n)
            .map(|k| {
                let x = x0 + (x1 - x0) * k as f64 / (n - 1) as f64;
                (x, self.at(x))
            })
            .collect()
    }
}

/// Least-squares line through the finite `points`; `None` with fewer than
/// two distinct x values.
pub fn linear_fit(points: &[(f64, f64)]) -> Option<Fit> {
    let pts: Vec<(f64, f64)> = points
        .iter()
        .copied()
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .collect();
    let n = pts.len() as f64;
    if pts.len() < 2 {
        return None;
    }
    let mx = pts.iter().map(|p| p.0).sum::<f64>() / n;
    let my = pts.iter().map(|p| p.1).sum::<f64>() / n;
    let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let syy: f64 = pts.iter().map(|p| (p.1 - my).powi(2)).sum();
    if sxx <= 0.0 {
        return None;
    }
    let slope = sxy / sxx;
    let intercept = my - slope * mx;
    let r2 = if syy > 0.0 {
        sxy * sxy / (sxx * syy)
    } else {
        f64::NAN
    };
    Some(Fit {
        slope,
        intercept,
        r2,
    })
}

/// About `target` round tick values (1, 2 or 5 × 10^k apart) within `[lo, hi]`.
pub fn nice_ticks(lo: f64, hi: f64, target: usize) -> Vec<f64> {
    if !(lo.is_finite() && hi.is_finite()) || hi <= lo {
        return vec![lo];
    }
    let raw = (hi - lo) / target.max(1) as f64;
    let k = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * k)
        .find(|&s| s >= raw)
        .unwrap_or(10.0 * k);
    let first = (lo / step - 1e-9).ceil() as i64;
    let last = (hi / step + 1e-9).floor() as i64;
    (first..=last).map(|i| i as f64 * step).collect()
}

/// Tick values of a log axis over `[lo, hi]` (both > 0): the decades, or
/// 1-2-5 steps when the range holds fewer than two decades.
pub fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    if !(lo > 0.0 && hi > lo) {
        return vec![lo];
    }
    let (e0, e1) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
    let in_range = |v: f64| v >= lo * (1.0 - 1e-9) && v <= hi * (1.0 + 1e-9);
    let decades: Vec<f64> = (e0..=e1)
        .map(|e| 10f64.powi(e))
        .filter(|&v| in_range(v))
        .collect();
    if decades.len() >= 2 {
        let step = decades.len().div_ceil(8);
        return decades.into_iter().step_by(step).collect();
    }
    let ticks: Vec<f64> = (e0..=e1)
        .flat_map(|e| [1.0, 2.0, 5.0].map(|m| m * 10f64.powi(e)))
        .filter(|&v| in_range(v))
        .collect();
    if ticks.len() >= 2 {
        ticks
    } else {
        nice_ticks(lo, hi, 4)
            .into_iter()
            .filter(|&v| v > 0.0)
            .collect()
    }
}

fn superscript(n: i32) -> String {
    n.to_string()
        .chars()
        .map(|c| match c {
            '-' => '⁻',
            '0' => '⁰',
            '1' => '¹',
            '2' => '²',
            '3' => '³',
            '4' => '⁴',
            '5' => '⁵',
            '6' => '⁶',
            '7' => '⁷',
            '8' => '⁸',
            '9' => '⁹',
            c => c,
        })
        .collect()
}

/// A tick label: plain decimals from 0.001 to 99,999, powers of ten (10⁵,
/// 2×10⁻⁴) outside; a true minus sign.
pub fn format_tick(v: f64) -> String {
    if !v.is_finite() {
        return String::new();
    }
    let a = v.abs();
    let s = if a == 0.0 || a < 1e-12 {
        "0".to_string()
    } else if !(1e-3..1e5).contains(&a) {
        let e = a.log10().floor() as i32;
        let m = v / 10f64.powi(e);
        let ms = trim(format!("{m:.2}"));
        if ms == "1" {
            format!("10{}", superscript(e))
        } else if ms == "-1" {
            format!("-10{}", superscript(e))
        } else {
            format!("{ms}×10{}", superscript(e))
        }
    } else {
        trim(format!("{v:.6}"))
    };
    s.replace('-', "−").replace("10−", "10⁻")
}

fn trim(s: String) -> String {
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

impl Chart {
    /// An empty chart titled `title`, 900 × 560 pixels, linear axes.
    pub fn new(title: impl Into<String>) -> Self {
        Self {
            title: title.into(),
            x: Axis::default(),
            y: Axis::default(),
            series: Vec::new(),
            bands: Vec::new(),
            width: 900,
            height: 560,
        }
    }

    /// Label and scale of the x axis.
    pub fn x_axis(mut self, label: impl Into<String>, scale: Scale) -> Self {
        self.x.label = label.into();
        self.x.scale = scale;
        self
    }

    /// Label and scale of the y axis.
    pub fn y_axis(mut self, label: impl Into<String>, scale: Scale) -> Self {
        self.y.label = label.into();
        self.y.scale = scale;
        self
    }

    /// Fix the x range.
    pub fn x_range(mut self, lo: f64, hi: f64) -> Self {
        self.x.range = Some((lo, hi));
        self
    }

    /// Fix the y range.
    pub fn y_range(mut self, lo: f64, hi: f64) -> Self {
        self.y.range = Some((lo, hi));
        self
    }

    /// Size in pixels.
    pub fn size(mut self, width: u32, height: u32) -> Self {
        self.width = width;
        self.height = height;
        self
    }

    /// Add a series.
    pub fn series(mut self, s: Series) -> Self {
        self.series.push(s);
        self
    }

    /// Add a shaded horizontal band from `lo` to `hi`.
    pub fn band(mut self, label: impl Into<String>, lo: f64, hi: f64) -> Self {
        self.bands.push(Band {
            label: label.into(),
            lo,
            hi,
            color: None,
        });
        self
    }

    /// Add a band with its own colour (or other settings).
    pub fn add_band(mut self, band: Band) -> Self {
        self.bands.push(band);
        self
    }

    /// Save as PNG or SVG, by `path`'s extension.
    pub fn save(&self, path: &Path) -> Result<(), String> {
        self.to_drawing()?.save(path)
    }

    /// The chart as a drawing. Errors: no point to draw, a bad fixed range.
    pub fn to_drawing(&self) -> Result<Drawing, String> {
        if self.width < 200 || self.height < 150 || self.width > 16_384 || self.height > 16_384 {
            return Err(format!(
                "chart size {}×{}: at least 200×150 and at most 16,384 pixels a side",
                self.width, self.height
            ));
        }
        let usable = |s: Scale, v: f64| v.is_finite() && (s == Scale::Linear || v > 0.0);
        let xs: Vec<f64> = self
            .series
            .iter()
            .flat_map(|s| s.points.iter())
            .filter(|p| usable(self.x.scale, p.0) && usable(self.y.scale, p.1))
            .map(|p| p.0)
            .collect();
        let mut ys: Vec<f64> = self
            .series
            .iter()
            .flat_map(|s| s.points.iter())
            .filter(|p| usable(self.x.scale, p.0) && usable(self.y.scale, p.1))
            .map(|p| p.1)
            .collect();
        for b in &self.bands {
            ys.extend(
                [b.lo, b.hi]
                    .into_iter()
                    .filter(|&v| usable(self.y.scale, v)),
            );
        }
        if xs.is_empty() && self.x.range.is_none() {
            return Err(format!(
                "chart {:?}: no point to draw (every value is missing{})",
                self.title,
                if self.x.scale == Scale::Log || self.y.scale == Scale::Log {
                    ", or not positive on a log axis"
                } else {
                    ""
                }
            ));
        }
        let xr = axis_range(&self.x, &xs)?;
        let yr = axis_range(&self.y, &ys)?;

        let (w, h) = (self.width as f32, self.height as f32);
        let font = (0.027 * w.min(h)).clamp(10.0, 32.0);
        let tick_font = 0.85 * font;
        let ink = Rgba::rgb(0x20, 0x20, 0x20);
        let x_ticks = ticks(self.x.scale, xr);
        let y_ticks = ticks(self.y.scale, yr);
        let y_label_w = y_ticks
            .iter()
            .map(|&t| crate::draw::text_width(&format_tick(t), tick_font))
            .fold(0.0, f32::max);
        let legend: Vec<(String, LegendMark)> = self
            .bands
            .iter()
            .enumerate()
            .filter(|(_, b)| !b.label.is_empty())
            .map(|(i, b)| (b.label.clone(), LegendMark::Band(self.band_color(i, b))))
            .chain(self.series.iter().enumerate().map(|(i, s)| {
                (
                    s.name.clone(),
                    LegendMark::Series(self.series_color(i, s), s.clone()),
                )
            }))
            .filter(|(n, _)| !n.is_empty())
            .collect();
        let legend_w = legend
            .iter()
            .map(|(n, _)| crate::draw::text_width(n, tick_font))
            .fold(0.0, f32::max);
        let legend_w = if legend.is_empty() {
            0.0
        } else {
            (legend_w + 3.6 * font).min(0.45 * w)
        };
        let left = 0.8 * font
            + if self.y.label.is_empty() {
                0.0
            } else {
                1.4 * font
            }
            + y_label_w
            + 0.6 * font;
        let right = legend_w + 1.0 * font;
        let top = if self.title.is_empty() {
            1.0 * font
        } else {
            2.4 * font
        };
        let bottom = 1.2 * font
            + tick_font
            + if self.x.label.is_empty() {
                0.6 * font
            } else {
                2.0 * font
            };
        let plot = (
            left,
            top,
            (w - left - right).max(10.0),
            (h - top - bottom).max(10.0),
        );
        let map = Mapper {
            plot,
            x: (self.x.scale, xr),
            y: (self.y.scale, yr),
        };

        let mut d = Drawing::new(self.width, self.height, Rgba::WHITE);
        // Grid.
        let grid = d.layer("grid");
        let grey = Rgba::rgb(0xe4, 0xe4, 0xe4);
        for &t in &x_ticks {
            let px = map.px(t);
            grid.stroke(
                PathData::polyline(&[(px, plot.1), (px, plot.1 + plot.3)]),
                Stroke::solid(grey, 1.0),
            );
        }
        for &t in &y_ticks {
            let py = map.py(t);
            grid.stroke(
                PathData::polyline(&[(plot.0, py), (plot.0 + plot.2, py)]),
                Stroke::solid(grey, 1.0),
            );
        }
        // Bands.
        let bands = d.layer("bands");
        bands.clip = Some(plot);
        for (i, b) in self.bands.iter().enumerate() {
            let (lo, hi) = (
                clamp_log(self.y.scale, b.lo, yr),
                clamp_log(self.y.scale, b.hi, yr),
            );
            let (y0, y1) = (map.py(lo), map.py(hi));
            bands.fill(
                PathData::rect(plot.0, y0.min(y1), plot.2, (y1 - y0).abs().max(1.0)),
                self.band_color(i, b).with_alpha(51),
            );
        }
        // Series.
        let lines = d.layer("series");
        lines.clip = Some((plot.0 - 6.0, plot.1 - 6.0, plot.2 + 12.0, plot.3 + 12.0));
        for (i, s) in self.series.iter().enumerate() {
            let color = self.series_color(i, s);
            if s.line {
                let mut run: Vec<(f32, f32)> = Vec::new();
                let flush = |run: &mut Vec<(f32, f32)>, layer: &mut Layer| {
                    if run.len() >= 2 {
                        layer.stroke(PathData::polyline(run), line_stroke(s, color));
                    }
                    run.clear();
                };
                for &(x, y) in &s.points {
                    if usable(self.x.scale, x) && usable(self.y.scale, y) {
                        run.push((map.px(x), map.py(y)));
                    } else {
                        flush(&mut run, lines);
                    }
                }
                flush(&mut run, lines);
            }
            if let Some(m) = s.marker {
                for &(x, y) in &s.points {
                    if usable(self.x.scale, x) && usable(self.y.scale, y) {
                        let (px, py) = (map.px(x), map.py(y));
                        if px >= plot.0 - 1.0
                            && px <= plot.0 + plot.2 + 1.0
                            && py >= plot.1 - 1.0
                            && py <= plot.1 + plot.3 + 1.0
                        {
                            marker(lines, m, px, py, 0.3 * font, color);
                        }
                    }
                }
            }
        }
        // Frame, ticks and labels.
        let axes = d.layer("axes");
        axes.stroke(
            PathData::rect(plot.0, plot.1, plot.2, plot.3),
            Stroke::solid(ink, 1.2),
        );
        for &t in &x_ticks {
            let px = map.px(t);
            axes.stroke(
                PathData::polyline(&[(px, plot.1 + plot.3), (px, plot.1 + plot.3 + 0.35 * font)]),
                Stroke::solid(ink, 1.0),
            );
            axes.text(
                px,
                plot.1 + plot.3 + 0.5 * font + tick_font,
                format_tick(t),
                tick_font,
                ink,
                Anchor::Middle,
            );
        }
        for &t in &y_ticks {
            let py = map.py(t);
            axes.stroke(
                PathData::polyline(&[(plot.0 - 0.35 * font, py), (plot.0, py)]),
                Stroke::solid(ink, 1.0),
            );
            axes.text(
                plot.0 - 0.5 * font,
                py + 0.35 * tick_font,
                format_tick(t),
                tick_font,
                ink,
                Anchor::End,
            );
        }
        for t in minor_ticks(self.x.scale, xr, &x_ticks) {
            let px = map.px(t);
            axes.stroke(
                PathData::polyline(&[(px, plot.1 + plot.3), (px, plot.1 + plot.3 + 0.2 * font)]),
                Stroke::solid(ink, 0.8),
            );
        }
        for t in minor_ticks(self.y.scale, yr, &y_ticks) {
            let py = map.py(t);
            axes.stroke(
                PathData::polyline(&[(plot.0 - 0.2 * font, py), (plot.0, py)]),
                Stroke::solid(ink, 0.8),
            );
        }
        if !self.x.label.is_empty() {
            axes.text(
                plot.0 + plot.2 / 2.0,
                h - 0.7 * font,
                self.x.label.clone(),
                font,
                ink,
                Anchor::Middle,
            );
        }
        if !self.y.label.is_empty() {
            axes.items.push(Item::Text(Text {
                x: 0.6 * font + 0.8 * font,
                y: plot.1 + plot.3 / 2.0,
                text: self.y.label.clone(),
                size: font,
                color: ink,
                anchor: Anchor::Middle,
                vertical: true,
            }));
        }
        if !self.title.is_empty() {
            axes.text(
                plot.0 + plot.2 / 2.0,
                1.5 * font,
                self.title.clone(),
                1.1 * font,
                ink,
                Anchor::Middle,
            );
        }
        // Legend.
        let lg = d.layer("legend");
        let lx = plot.0 + plot.2 + 1.0 * font;
        let mut ly = plot.1 + 0.8 * font;
        for (name, mark) in legend {
            match mark {
                LegendMark::Band(c) => {
                    lg.fill(
                        PathData::rect(lx, ly - 0.45 * font, 2.2 * font, 0.9 * font),
                        c.with_alpha(51),
                    );
                }
                LegendMark::Series(c, s) => {
                    if s.line {
                        lg.stroke(
                            PathData::polyline(&[(lx, ly), (lx + 2.2 * font, ly)]),
                            line_stroke(&s, c),
                        );
                    }
                    if let Some(m) = s.marker {
                        marker(lg, m, lx + 1.1 * font, ly, 0.3 * font, c);
                    }
                }
            }
            lg.text(
                lx + 2.8 * font,
                ly + 0.33 * tick_font,
                name,
                tick_font,
                ink,
                Anchor::Start,
            );
            ly += 1.35 * font;
        }
        Ok(d)
    }

    fn series_color(&self, i: usize, s: &Series) -> Rgba {
        s.color.unwrap_or(PALETTE[i % PALETTE.len()])
    }

    fn band_color(&self, i: usize, b: &Band) -> Rgba {
        b.color
            .unwrap_or(PALETTE[(PALETTE.len() - 1 - i % PALETTE.len()) % PALETTE.len()])
    }
}

enum LegendMark {
    Band(Rgba),
    Series(Rgba, Series),
}

fn line_stroke(s: &Series, color: Rgba) -> Stroke {
    Stroke {
        color,
        width: s.width,
        dash: s.dashed.then(|| vec![3.0 * s.width, 2.5 * s.width]),
    }
}

fn marker(layer: &mut Layer, m: Marker, x: f32, y: f32, r: f32, c: Rgba) {
    match m {
        Marker::Circle => layer.fill(PathData::circle(x, y, r), c),
        Marker::Square => layer.fill(
            PathData::rect(x - 0.85 * r, y - 0.85 * r, 1.7 * r, 1.7 * r),
            c,
        ),
        Marker::Triangle => layer.fill(
            PathData::polygon(&[
                (x, y - 1.15 * r),
                (x + r, y + 0.6 * r),
                (x - r, y + 0.6 * r),
            ]),
            c,
        ),
        Marker::Diamond => layer.fill(
            PathData::polygon(&[(x, y - 1.2 * r), (x + r, y), (x, y + 1.2 * r), (x - r, y)]),
            c,
        ),
        Marker::Cross => {
            let s = Stroke::solid(c, 0.45 * r);
            layer.stroke(
                PathData::polyline(&[(x - r, y - r), (x + r, y + r)]),
                s.clone(),
            );
            layer.stroke(PathData::polyline(&[(x - r, y + r), (x + r, y - r)]), s);
        }
    }
}

fn clamp_log(scale: Scale, v: f64, r: (f64, f64)) -> f64 {
    match scale {
        Scale::Linear => v.clamp(r.0 - (r.1 - r.0), r.1 + (r.1 - r.0)),
        Scale::Log => {
            if v > 0.0 {
                v.clamp(r.0 / 10.0, r.1 * 10.0)
            } else {
                r.0 / 10.0
            }
        }
    }
}

/// Unlabelled minor ticks of a log axis: 2–9 × 10^k inside `r`, when the
/// labelled ticks are decades of at most five.
fn minor_ticks(scale: Scale, r: (f64, f64), major: &[f64]) -> Vec<f64> {
    let decades = major.len() >= 2
        && major
            .windows(2)
            .all(|w| ((w[1] / w[0]).log10() - 1.0).abs() < 1e-9);
    if scale != Scale::Log || !decades || major.len() > 5 {
        return Vec::new();
    }
    let (e0, e1) = (r.0.log10().floor() as i32, r.1.log10().ceil() as i32);
    (e0..=e1)
        .flat_map(|e| (2..=9).map(move |m| m as f64 * 10f64.powi(e)))
        .filter(|&v| v >= r.0 && v <= r.1)
        .collect()
}

fn ticks(scale: Scale, r: (f64, f64)) -> Vec<f64> {
    match scale {
        Scale::Linear => nice_ticks(r.0, r.1, 6),
        Scale::Log => log_ticks(r.0, r.1),
    }
}

/// The range of an axis: its fixed one, or the data's with a 4 % margin.
fn axis_range(axis: &Axis, values: &[f64]) -> Result<(f64, f64), String> {
    if let Some((lo, hi)) = axis.range {
        let ok = lo.is_finite()
            && hi.is_finite()
            && hi > lo
            && (axis.scale == Scale::Linear || lo > 0.0);
        if !ok {
            return Err(format!(
                "axis {:?}: the range must have low < high{} (got {lo}, {hi})",
                axis.label,
                if axis.scale == Scale::Log {
                    " and low > 0 on a log axis"
                } else {
                    ""
                }
            ));
        }
        return Ok((lo, hi));
    }
    let (lo, hi) = values
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    if !lo.is_finite() {
        return Ok(match axis.scale {
            Scale::Linear => (0.0, 1.0),
            Scale::Log => (1.0, 10.0),
        });
    }
    Ok(match axis.scale {
        Scale::Linear => {
            if hi - lo <= 1e-12 * lo.abs().max(1e-300) {
                let pad = if lo == 0.0 { 1.0 } else { 0.1 * lo.abs() };
                (lo - pad, hi + pad)
            } else {
                let pad = 0.04 * (hi - lo);
                (lo - pad, hi + pad)
            }
        }
        Scale::Log => {
            let (l0, l1) = (lo.log10(), hi.log10());
            if l1 - l0 < 1e-9 {
                (lo / 2.0, hi * 2.0)
            } else {
                let pad = 0.04 * (l1 - l0);
                (10f64.powf(l0 - pad), 10f64.powf(l1 + pad))
            }
        }
    })
}

struct Mapper {
    plot: (f32, f32, f32, f32),
    x: (Scale, (f64, f64)),
    y: (Scale, (f64, f64)),
}

fn frac(scale: Scale, r: (f64, f64), v: f64) -> f64 {
    match scale {
        Scale::Linear => (v - r.0) / (r.1 - r.0),
        Scale::Log => (v.log10() - r.0.log10()) / (r.1.log10() - r.0.log10()),
    }
}

impl Mapper {
    fn px(&self, x: f64) -> f32 {
        self.plot.0 + (frac(self.x.0, self.x.1, x) * self.plot.2 as f64) as f32
    }
    fn py(&self, y: f64) -> f32 {
        self.plot.1 + self.plot.3 - (frac(self.y.0, self.y.1, y) * self.plot.3 as f64) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_inside() {
        assert_eq!(
            nice_ticks(0.0, 1.0, 5),
            vec![0.0, 0.2, 0.4, 0.6000000000000001, 0.8, 1.0]
        );
        let t = nice_ticks(-1.0, 1.0, 4);
        assert_eq!(t.first(), Some(&-1.0));
        assert_eq!(t.last(), Some(&1.0));
        assert_eq!(log_ticks(0.5, 2000.0), vec![1.0, 10.0, 100.0, 1000.0]);
        assert_eq!(log_ticks(1.5, 30.0), vec![2.0, 5.0, 10.0, 20.0]);
    }

    #[test]
    fn tick_labels() {
        assert_eq!(format_tick(0.6000000000000001), "0.6");
        assert_eq!(format_tick(-0.5), "−0.5");
        assert_eq!(format_tick(1e5), "10⁵");
        assert_eq!(format_tick(1e-4), "10⁻⁴");
        assert_eq!(format_tick(2e-4), "2×10⁻⁴");
        assert_eq!(format_tick(25000.0), "25000");
    }

    #[test]
    fn fit_recovers_a_line() {
        let f = linear_fit(&[(0.0, 1.0), (1.0, 3.0), (2.0, 5.0)]).unwrap();
        assert!((f.slope - 2.0).abs() < 1e-12 && (f.intercept - 1.0).abs() < 1e-12);
        assert!((f.r2 - 1.0).abs() < 1e-12);
        assert!(linear_fit(&[(1.0, 1.0), (1.0, 2.0)]).is_none());
    }

    #[test]
    fn points_land_where_the_axes_say() {
        // One red marker at (10, 100) on log–log axes fixed to [1, 100] and
        // [1, 10^4]: it sits at the middle of the plot area.
        let c = Chart::new("")
            .x_axis("", Scale::Log)
            .y_axis("", Scale::Log)
            .x_range(1.0, 100.0)
            .y_range(1.0, 1e4)
            .series(Series::scatter("", vec![(10.0, 100.0)]).with_color(Rgba::rgb(255, 0, 0)));
        let d = c.to_drawing().unwrap();
        let pm = d.to_pixmap().unwrap();
        let red: Vec<(u32, u32)> = (0..pm.height())
            .flat_map(|y| (0..pm.width()).map(move |x| (x, y)))
            .filter(|&(x, y)| {
                let p = pm.pixel(x, y).unwrap();
                p.red() > 200 && p.green() < 60 && p.blue() < 60
            })
            .collect();
        assert!(!red.is_empty());
        let mx = red.iter().map(|p| p.0 as f64).sum::<f64>() / red.len() as f64;
        let my = red.iter().map(|p| p.1 as f64).sum::<f64>() / red.len() as f64;
        let axes = &d.layers.iter().find(|l| l.id == "axes").unwrap().items[0];
        let Item::Path { path, .. } = axes else {
            panic!()
        };
        let crate::draw::Seg::Move(x0, y0) = path.segs[0] else {
            panic!()
        };
        let crate::draw::Seg::Line(x1, _) = path.segs[1] else {
            panic!()
        };
        let crate::draw::Seg::Line(_, y1) = path.segs[2] else {
            panic!()
        };
        assert!(
            (mx - (x0 + x1) as f64 / 2.0).abs() < 1.5,
            "{mx} vs {x0}..{x1}"
        );
        assert!(
            (my - (y0 + y1) as f64 / 2.0).abs() < 1.5,
            "{my} vs {y0}..{y1}"
        );
    }

    #[test]
    fn nothing_to_draw_is_an_error() {
        let c = Chart::new("empty")
            .y_axis("N", Scale::Log)
            .series(Series::line("n", vec![(0.0, 0.0), (1.0, -1.0)]));
        assert!(
            c.to_drawing()
                .unwrap_err()
                .contains("not positive on a log axis")
        );
    }
}
