//! Pictures of snapshot frames, like the paper's figures: every cell a
//! capsule of its true width `d` and length, coloured by population (the
//! paper's blue and brown by default) or by a per-cell column of the
//! snapshot (`s_r` on a diverging blue–red map over [-1, 1], `h0` over
//! [0, 1], the `peripheral` flag as two colours, any other numeric column
//! over its range), with a colour bar or legend, a scale bar in units of `d`,
//! and t/T and N in the top corner.
//!
//! A picture is a [`Drawing`], saved as PNG or SVG. [`frame_drawing`] draws
//! one from a [`Frame`] read from `snapshots/frame_NNNNN.csv`; the run's
//! `run.ron` gives the width `d` and the populations ([`RunInfo`]). Runs
//! draw pictures at every snapshot when their scenario has
//! `output.pictures` ([`PictureSpec`], [`AutoPictures`]); `colony render`
//! and `colony movie` draw them from a finished run.

use crate::chart::{format_tick, nice_ticks};
use crate::draw::{Anchor, Drawing, Format, Item, Rgba, Stroke};
use crate::plot::Table;
use crate::run::RunError;
use crate::scenario::{PopulationSpec, ScenarioSettings};
use bevy_ecs::prelude::Resource;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// The paper's population colours: A blue, B brown; then further colours for
/// further populations.
pub const POPULATION_PALETTE: [Rgba; 8] = [
    Rgba::rgb(0x4f, 0x8f, 0xd0), // blue (A)
    Rgba::rgb(0x8c, 0x56, 0x2d), // brown (B)
    Rgba::rgb(0x3a, 0xa0, 0x4a), // green
    Rgba::rgb(0x94, 0x67, 0xbd), // purple
    Rgba::rgb(0xe3, 0x77, 0xc2), // pink
    Rgba::rgb(0x7f, 0x7f, 0x7f), // grey
    Rgba::rgb(0xbc, 0xbd, 0x22), // olive
    Rgba::rgb(0x17, 0xbe, 0xcf), // cyan
];

/// Colour of cells whose colour-by value is missing (an empty field).
pub const MISSING_COLOR: Rgba = Rgba::rgb(0x40, 0x40, 0x40);
/// Colours of the `peripheral` flag: bulk (0) and periphery (1).
pub const PERIPHERAL_COLORS: [Rgba; 2] = [Rgba::rgb(0xc8, 0xc8, 0xc8), Rgba::rgb(0xd6, 0x27, 0x28)];

pub use crate::snapshot::{Frame, snapshot_files};

// ------------------------------------------------------------------ the run

/// What a picture needs to know about the run: the rod width and the populations.
#[derive(Clone, Debug, PartialEq)]
pub struct RunInfo {
    /// Rod width `d` (the physics width).
    pub width: f64,
    /// Populations in order: name and aspect ratio.
    pub populations: Vec<(String, f64)>,
    /// Colour of each population by name.
    pub colors: BTreeMap<String, Rgba>,
}

impl RunInfo {
    /// From a scenario's settings (colours: the palette, then `output.pictures.colors`).
    pub fn from_settings(s: &ScenarioSettings) -> Result<Self, String> {
        let mut info = Self::new(s.physics.width, &s.populations);
        if let Some(p) = &s.output.pictures {
            for (name, c) in &p.colors {
                info.colors.insert(name.clone(), Rgba::hex(c)?);
            }
        }
        Ok(info)
    }

    /// Width `d` and populations, with the default colours.
    pub fn new(width: f64, populations: &[PopulationSpec]) -> Self {
        let populations: Vec<(String, f64)> = populations
            .iter()
            .map(|p| (p.name.clone(), p.aspect_ratio))
            .collect();
        let colors = populations
            .iter()
            .enumerate()
            .map(|(i, p)| {
                (
                    p.0.clone(),
                    POPULATION_PALETTE[i % POPULATION_PALETTE.len()],
                )
            })
            .collect();
        Self {
            width,
            populations,
            colors,
        }
    }

    /// Read `dir/run.ron`, the resolved scenario every run writes.
    pub fn read(dir: &Path) -> Result<Self, RunError> {
        let path = dir.join("run.ron");
        let text = std::fs::read_to_string(&path).map_err(|e| {
            RunError::Input(format!(
                "{}: cannot read ({e}); is {} the output folder of a run?",
                path.display(),
                dir.display()
            ))
        })?;
        let settings: ScenarioSettings = crate::scenario::ron_options()
            .from_str(&text)
            .map_err(|e| RunError::Input(format!("{}: {e}", path.display())))?;
        Self::from_settings(&settings)
            .map_err(|e| RunError::Input(format!("{}: {e}", path.display())))
    }

    /// The colour of population `name` (grey for one the run does not list).
    pub fn color_of(&self, name: &str) -> Rgba {
        self.colors
            .get(name)
            .copied()
            .unwrap_or(POPULATION_PALETTE[5])
    }
}

// ------------------------------------------------------------------ colours

/// A continuous colour map.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ColorMap {
    /// Diverging blue (low) – light grey – red (high), ColorBrewer's RdBu
    /// reversed, as the paper colours `s_r` (red radial, blue tangential).
    BlueRed,
    /// Viridis (dark purple low, yellow high), perceptually uniform.
    Viridis,
}

const BLUE_RED: [u32; 11] = [
    0x053061, 0x2166ac, 0x4393c3, 0x92c5de, 0xd1e5f0, 0xe8e8e8, 0xfddbc7, 0xf4a582, 0xd6604d,
    0xb2182b, 0x67001f,
];
const VIRIDIS: [u32; 11] = [
    0x440154, 0x482475, 0x414487, 0x355f8d, 0x2a788e, 0x21918c, 0x22a884, 0x44bf70, 0x7ad151,
    0xbddf26, 0xfde725,
];

impl ColorMap {
    /// The colour at `t` in [0, 1] (clamped).
    pub fn sample(self, t: f64) -> Rgba {
        let stops = match self {
            ColorMap::BlueRed => &BLUE_RED,
            ColorMap::Viridis => &VIRIDIS,
        };
        let hex = |c: u32| Rgba::rgb((c >> 16) as u8, (c >> 8) as u8, c as u8);
        let t = if t.is_finite() {
            t.clamp(0.0, 1.0)
        } else {
            0.0
        };
        let f = t * (stops.len() - 1) as f64;
        let i = (f.floor() as usize).min(stops.len() - 2);
        Rgba::lerp(hex(stops[i]), hex(stops[i + 1]), f - i as f64)
    }
}

/// What cells are coloured by.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ColorBy {
    /// Population, with the run's population colours.
    Population,
    /// A numeric snapshot column.
    Column(String),
}

impl ColorBy {
    /// `population` or a column name.
    pub fn parse(name: &str) -> Self {
        if name == "population" {
            ColorBy::Population
        } else {
            ColorBy::Column(name.to_string())
        }
    }

    /// The name as written on the command line and in file names.
    pub fn name(&self) -> &str {
        match self {
            ColorBy::Population => "population",
            ColorBy::Column(c) => c,
        }
    }

    /// A caption for the picture.
    pub fn caption(&self) -> String {
        match self.name() {
            "population" => "colour: population".into(),
            "s_r" => "colour: local radial order s_r".into(),
            "h0" => "colour: local heterozygosity H₀".into(),
            "peripheral" => "colour: periphery".into(),
            c => format!("colour: {c}"),
        }
    }
}

/// How the colours of a picture are explained.
#[derive(Clone, Debug, PartialEq)]
pub enum Key {
    /// Named swatches.
    Legend(Vec<(String, Rgba)>),
    /// A colour bar over `[lo, hi]`, and whether some cells had no value.
    Bar {
        /// The map.
        map: ColorMap,
        /// Value at the bottom.
        lo: f64,
        /// Value at the top.
        hi: f64,
        /// Some cells had no value (drawn in [`MISSING_COLOR`]).
        missing: bool,
    },
}

/// Every cell's colour and the key that explains them.
pub fn cell_colors(
    frame: &Frame,
    run: &RunInfo,
    by: &ColorBy,
    range: Option<(f64, f64)>,
) -> Result<(Vec<Rgba>, Key), String> {
    let column = match by {
        ColorBy::Population => {
            let colors = frame.population.iter().map(|p| run.color_of(p)).collect();
            let mut legend: Vec<(String, Rgba)> = run
                .populations
                .iter()
                .map(|(n, a)| (format!("{n} (a = {})", format_tick(*a)), run.color_of(n)))
                .collect();
            for p in &frame.population {
                if !run.populations.iter().any(|q| &q.0 == p) && !legend.iter().any(|l| &l.0 == p) {
                    legend.push((p.clone(), run.color_of(p)));
                }
            }
            return Ok((colors, Key::Legend(legend)));
        }
        ColorBy::Column(c) => c,
    };
    let values = frame.numeric.get(column).ok_or_else(|| {
        let numeric: Vec<&str> = frame
            .columns
            .iter()
            .filter(|c| frame.numeric.contains_key(*c))
            .map(String::as_str)
            .collect();
        format!(
            "no numeric column `{column}` in this snapshot; colour by `population` or one of: {} (the columns `peripheral`, `h0` and `s_r` are written when the scenario measures them)",
            numeric.join(", ")
        )
    })?;
    let missing = values.iter().any(|v| !v.is_finite());
    if column == "peripheral" {
        let colors = values
            .iter()
            .map(|&v| {
                if !v.is_finite() {
                    MISSING_COLOR
                } else if v >= 0.5 {
                    PERIPHERAL_COLORS[1]
                } else {
                    PERIPHERAL_COLORS[0]
                }
            })
            .collect();
        let mut legend = vec![
            ("bulk".to_string(), PERIPHERAL_COLORS[0]),
            ("periphery".to_string(), PERIPHERAL_COLORS[1]),
        ];
        if missing {
            legend.push(("no value".into(), MISSING_COLOR));
        }
        return Ok((colors, Key::Legend(legend)));
    }
    let (map, default_range) = match column.as_str() {
        "s_r" => (ColorMap::BlueRed, Some((-1.0, 1.0))),
        "h0" => (ColorMap::Viridis, Some((0.0, 1.0))),
        _ => (ColorMap::Viridis, None),
    };
    let (lo, hi) = range.or(default_range).unwrap_or_else(|| {
        let (lo, hi) = values
            .iter()
            .filter(|v| v.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        if !lo.is_finite() {
            (0.0, 1.0)
        } else if hi - lo <= 1e-12 * lo.abs().max(1e-300) {
            (lo - 0.5, lo + 0.5)
        } else {
            (lo, hi)
        }
    });
    if !(lo.is_finite() && hi.is_finite() && hi > lo) {
        return Err(format!(
            "the colour range must have low < high (got {lo}, {hi})"
        ));
    }
    let colors = values
        .iter()
        .map(|&v| {
            if v.is_finite() {
                map.sample((v - lo) / (hi - lo))
            } else {
                MISSING_COLOR
            }
        })
        .collect();
    Ok((
        colors,
        Key::Bar {
            map,
            lo,
            hi,
            missing,
        },
    ))
}

// ------------------------------------------------------------------ layout

/// How simulation coordinates map to pixels: `y` points up in the picture,
/// as in the simulation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct View {
    /// The simulation point drawn at `pixel_centre`.
    pub centre: (f64, f64),
    /// Pixels per unit length.
    pub scale: f64,
    /// Pixel position of `centre`.
    pub pixel_centre: (f64, f64),
}

impl View {
    /// Pixel coordinates of the simulation point `(x, y)`.
    pub fn to_pixel(&self, x: f64, y: f64) -> (f32, f32) {
        (
            (self.pixel_centre.0 + (x - self.centre.0) * self.scale) as f32,
            (self.pixel_centre.1 - (y - self.centre.1) * self.scale) as f32,
        )
    }
}

/// Where the parts of a picture go.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Layout {
    /// Font size of the captions in pixels.
    pub font: f32,
    /// The colony's area `(x, y, width, height)` in pixels.
    pub area: (f32, f32, f32, f32),
    /// Left edge of the key panel on the right.
    pub panel_x: f32,
}

impl Layout {
    /// The layout of a `width` × `height` picture: captions on top, the
    /// scale bar below, the key on the right, the colony in between.
    pub fn new(width: u32, height: u32) -> Self {
        let (w, h) = (width as f32, height as f32);
        let font = (0.022 * w.min(h)).clamp(9.0, 48.0);
        let margin = 0.6 * font;
        let panel = (0.15 * w).max(7.5 * font).min(0.4 * w);
        let top = 2.2 * font;
        let bottom = 2.6 * font;
        Self {
            font,
            area: (
                margin,
                top,
                (w - panel - 2.0 * margin).max(1.0),
                (h - top - bottom).max(1.0),
            ),
            panel_x: w - panel,
        }
    }
}

/// The view that fits every cell of `frame` (rods of width `d`) into `area`.
pub fn fit_view(frame: &Frame, d: f64, area: (f32, f32, f32, f32)) -> View {
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for i in 0..frame.len() {
        let h = (frame.length[i] - d).max(0.0) / 2.0;
        let (s, c) = frame.theta[i].sin_cos();
        let (ex, ey) = (c.abs() * h + d / 2.0, s.abs() * h + d / 2.0);
        x0 = x0.min(frame.x[i] - ex);
        x1 = x1.max(frame.x[i] + ex);
        y0 = y0.min(frame.y[i] - ey);
        y1 = y1.max(frame.y[i] + ey);
    }
    let (aw, ah) = (area.2 as f64, area.3 as f64);
    let pixel_centre = (area.0 as f64 + aw / 2.0, area.1 as f64 + ah / 2.0);
    if !x0.is_finite() {
        return View {
            centre: (0.0, 0.0),
            scale: 10.0,
            pixel_centre,
        };
    }
    let (bw, bh) = ((x1 - x0).max(d), (y1 - y0).max(d));
    View {
        centre: ((x0 + x1) / 2.0, (y0 + y1) / 2.0),
        scale: (aw / bw).min(ah / bh),
        pixel_centre,
    }
}

/// Settings of one picture.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderSettings {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// What cells are coloured by.
    pub color_by: ColorBy,
    /// Colour range of a numeric column (default: [-1, 1] for `s_r`, [0, 1]
    /// for `h0`, the data's range otherwise).
    pub range: Option<(f64, f64)>,
    /// A fixed view (a movie's frames share one); `None` fits the frame.
    pub view: Option<View>,
}

impl Default for RenderSettings {
    fn default() -> Self {
        Self {
            width: DEFAULT_SIZE,
            height: DEFAULT_SIZE,
            color_by: ColorBy::Population,
            range: None,
            view: None,
        }
    }
}

/// Default picture size in pixels (width and height).
pub const DEFAULT_SIZE: u32 = 1600;

/// What the corner caption says: `t/T` (if known) and `N`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Caption {
    /// Time in units of the division time, if known.
    pub t_over_t: Option<f64>,
    /// Number of cells.
    pub cells: usize,
}

/// `n` with thousands separators.
fn thousands(n: usize) -> String {
    let s = n.to_string();
    let mut out = String::new();
    for (k, c) in s.chars().enumerate() {
        if k > 0 && (s.len() - k).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

/// The picture of `frame`. Errors name what is wrong (a missing column).
pub fn frame_drawing(
    frame: &Frame,
    run: &RunInfo,
    caption: Caption,
    settings: &RenderSettings,
) -> Result<Drawing, String> {
    if !(16..=16_384).contains(&settings.width) || !(16..=16_384).contains(&settings.height) {
        return Err(format!(
            "picture size {}×{}: each side must be 16 to 16,384 pixels",
            settings.width, settings.height
        ));
    }
    let (colors, key) = cell_colors(frame, run, &settings.color_by, settings.range)?;
    let layout = Layout::new(settings.width, settings.height);
    let d = run.width;
    let view = settings
        .view
        .unwrap_or_else(|| fit_view(frame, d, layout.area));
    let mut dr = Drawing::new(settings.width, settings.height, Rgba::WHITE);

    // The cells: one capsule each, outlined in a darker shade where the
    // outline is wide enough to see.
    let r = (d / 2.0 * view.scale) as f32;
    let outline = (0.08 * d * view.scale) as f32;
    let cells = dr.layer("cells");
    cells.items.reserve(frame.len());
    for (i, &fill) in colors.iter().enumerate() {
        let h = (frame.length[i] - d).max(0.0) / 2.0;
        let (s, c) = frame.theta[i].sin_cos();
        let a = view.to_pixel(frame.x[i] - h * c, frame.y[i] - h * s);
        let b = view.to_pixel(frame.x[i] + h * c, frame.y[i] + h * s);
        cells.items.push(Item::Capsule {
            a,
            b,
            r,
            fill,
            stroke: (outline >= 0.25).then(|| Stroke::solid(fill.darker(0.6), outline.min(3.0))),
        });
    }

    let f = layout.font;
    let ink = Rgba::rgb(0x20, 0x20, 0x20);
    let labels = dr.layer("captions");
    let mut top = format!("N = {}", thousands(caption.cells));
    if let Some(t) = caption.t_over_t {
        top = format!("t/T = {t:.2}    {top}");
    }
    labels.text(layout.area.0, 1.45 * f, top, f, ink, Anchor::Start);
    labels.text(
        settings.width as f32 - 0.6 * f,
        1.45 * f,
        settings.color_by.caption(),
        0.8 * f,
        ink,
        Anchor::End,
    );

    // Scale bar: a round length near a fifth of the colony's area.
    let raw = 0.2 * layout.area.2 as f64 / view.scale;
    let k = 10f64.powf(raw.log10().floor());
    let len_d = [5.0, 2.0, 1.0]
        .iter()
        .map(|m| m * k)
        .find(|&v| v <= raw)
        .unwrap_or(k);
    let bar_px = (len_d * view.scale) as f32;
    let y = settings.height as f32 - 1.3 * f;
    let x0 = layout.area.0 + 0.2 * f;
    let bar = dr.layer("scale-bar");
    bar.fill(
        crate::draw::PathData::rect(x0, y - 0.2 * f, bar_px, 0.4 * f),
        ink,
    );
    bar.text(
        x0 + bar_px + 0.5 * f,
        y + 0.35 * f,
        format!("{} d", format_tick(len_d)),
        0.9 * f,
        ink,
        Anchor::Start,
    );

    let keyl = dr.layer("key");
    let kx = layout.panel_x + 0.4 * f;
    let mut ky = layout.area.1 + 1.0 * f;
    let swatch = |keyl: &mut crate::draw::Layer, x: f32, y: f32, c: Rgba| {
        keyl.items.push(Item::Capsule {
            a: (x + 0.35 * f, y),
            b: (x + 1.45 * f, y),
            r: 0.35 * f,
            fill: c,
            stroke: Some(Stroke::solid(c.darker(0.6), 0.06 * f)),
        });
    };
    match key {
        Key::Legend(entries) => {
            for (name, c) in entries {
                swatch(keyl, kx, ky, c);
                keyl.text(
                    kx + 2.1 * f,
                    ky + 0.3 * f,
                    name,
                    0.8 * f,
                    ink,
                    Anchor::Start,
                );
                ky += 1.4 * f;
            }
        }
        Key::Bar {
            map,
            lo,
            hi,
            missing,
        } => {
            let (bw, bh) = (1.0 * f, 0.5 * layout.area.3);
            let slices = 128;
            for s in 0..slices {
                let t0 = s as f32 / slices as f32;
                let y0 = ky + bh * (1.0 - t0 - 1.0 / slices as f32);
                keyl.fill(
                    crate::draw::PathData::rect(kx, y0, bw, bh / slices as f32 + 1.5),
                    map.sample((s as f64 + 0.5) / slices as f64),
                );
            }
            keyl.stroke(
                crate::draw::PathData::rect(kx, ky, bw, bh),
                Stroke::solid(ink, 1.0),
            );
            for t in nice_ticks(lo, hi, 6) {
                let ty = ky + bh * (1.0 - ((t - lo) / (hi - lo)) as f32);
                keyl.stroke(
                    crate::draw::PathData::polyline(&[(kx + bw, ty), (kx + bw + 0.3 * f, ty)]),
                    Stroke::solid(ink, 1.0),
                );
                keyl.text(
                    kx + bw + 0.5 * f,
                    ty + 0.28 * f,
                    format_tick(t),
                    0.8 * f,
                    ink,
                    Anchor::Start,
                );
            }
            if missing {
                let y = ky + bh + 1.5 * f;
                swatch(keyl, kx, y, MISSING_COLOR);
                keyl.text(
                    kx + 2.1 * f,
                    y + 0.3 * f,
                    "no value",
                    0.8 * f,
                    ink,
                    Anchor::Start,
                );
            }
        }
    }
    Ok(dr)
}

/// `t/T` of each frame, from `observables.csv` in `dir` (empty if absent).
pub fn frame_times(dir: &Path) -> HashMap<u64, f64> {
    let Ok(table) = Table::read(&dir.join("observables.csv")) else {
        return HashMap::new();
    };
    let (Some(f), Some(t)) = (table.column("frame"), table.column("t_over_T")) else {
        return HashMap::new();
    };
    f.iter()
        .zip(t)
        .filter(|(f, t)| f.is_finite() && t.is_finite())
        .map(|(f, t)| (*f as u64, *t))
        .collect()
}

// ------------------------------------------------------------------ scenario field

/// `output.pictures` of a scenario: pictures drawn at every snapshot frame
/// into `pictures/frame_NNNNN_<colour-by>.png`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PictureSpec {
    /// What to colour by, one picture each: `population` or a numeric
    /// snapshot column (`s_r`, `h0`, `peripheral`, …). Default `["population"]`.
    pub color_by: Vec<String>,
    /// Width and height in pixels (default 1600).
    pub size: u32,
    /// Also write an SVG beside each PNG (default false; an SVG of 25,000
    /// cells is about 3 MB).
    pub svg: bool,
    /// Population colours by name, `"#rrggbb"` (default: the paper's blue
    /// for the first population, brown for the second, then a fixed palette).
    pub colors: BTreeMap<String, String>,
}

impl Default for PictureSpec {
    fn default() -> Self {
        Self {
            color_by: vec!["population".into()],
            size: DEFAULT_SIZE,
            svg: false,
            colors: BTreeMap::new(),
        }
    }
}

impl PictureSpec {
    /// Check the settings; the message names the field.
    pub fn validate(&self, populations: &[PopulationSpec]) -> Result<(), String> {
        if !(16..=16_384).contains(&self.size) {
            return Err(format!(
                "output.pictures.size must be 16 to 16384 pixels (got {})",
                self.size
            ));
        }
        if self.color_by.is_empty() || self.color_by.iter().any(|c| c.is_empty()) {
            return Err("output.pictures.color_by must list `population` or column names".into());
        }
        for (name, c) in &self.colors {
            if !populations.iter().any(|p| &p.name == name) {
                return Err(format!(
                    "output.pictures.colors: there is no population {name:?}"
                ));
            }
            Rgba::hex(c).map_err(|e| format!("output.pictures.colors[{name:?}]: {e}"))?;
        }
        Ok(())
    }
}

/// The pictures a run draws at its snapshot frames.
#[derive(Resource, Clone, Debug)]
pub struct AutoPictures {
    /// The scenario's `output.pictures`.
    pub spec: PictureSpec,
    /// Width and populations.
    pub run: RunInfo,
}

/// Path of the picture of frame `index` coloured by `by`, inside run folder `dir`.
pub fn picture_path(dir: &Path, index: u64, by: &ColorBy, format: Format) -> PathBuf {
    dir.join("pictures").join(format!(
        "frame_{index:05}_{}.{}",
        by.name(),
        format.extension()
    ))
}

/// Draw the pictures of snapshot `index` just written into run folder `dir`.
pub fn write_auto_pictures(
    pics: &AutoPictures,
    dir: &Path,
    index: u64,
    t_over_t: Option<f64>,
) -> Result<(), String> {
    let snap = dir.join("snapshots").join(format!("frame_{index:05}.csv"));
    let frame = Frame::read(&snap).map_err(|e| e.to_string())?;
    std::fs::create_dir_all(dir.join("pictures"))
        .map_err(|e| format!("creating {}: {e}", dir.join("pictures").display()))?;
    for by in &pics.spec.color_by {
        let by = ColorBy::parse(by);
        let settings = RenderSettings {
            width: pics.spec.size,
            height: pics.spec.size,
            color_by: by.clone(),
            ..RenderSettings::default()
        };
        let caption = Caption {
            t_over_t,
            cells: frame.len(),
        };
        let drawing = frame_drawing(&frame, &pics.run, caption, &settings)
            .map_err(|e| format!("output.pictures (frame {index}): {e}"))?;
        drawing.save(&picture_path(dir, index, &by, Format::Png))?;
        if pics.spec.svg {
            drawing.save(&picture_path(dir, index, &by, Format::Svg))?;
        }
    }
    Ok(())
}

// ------------------------------------------------------------------ commands

/// Options of `colony render` and `colony movie`.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderOptions {
    /// Colour by.
    pub color_by: ColorBy,
    /// Width and height in pixels.
    pub size: u32,
    /// Population colours replacing the run's.
    pub colors: Vec<(String, Rgba)>,
    /// Colour range of a numeric column.
    pub range: Option<(f64, f64)>,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            color_by: ColorBy::Population,
            size: DEFAULT_SIZE,
            colors: Vec::new(),
            range: None,
        }
    }
}

fn run_info_with(dir: &Path, colors: &[(String, Rgba)]) -> Result<RunInfo, RunError> {
    let mut run = RunInfo::read(dir)?;
    for (name, c) in colors {
        if !run.populations.iter().any(|p| &p.0 == name) {
            let names: Vec<&str> = run.populations.iter().map(|p| p.0.as_str()).collect();
            return Err(RunError::Input(format!(
                "--colors: the run has no population {name:?} (it has {})",
                names.join(", ")
            )));
        }
        run.colors.insert(name.clone(), *c);
    }
    Ok(run)
}

/// Parse `A=#1f77b4,B=#8c564b`.
pub fn parse_colors(s: &str) -> Result<Vec<(String, Rgba)>, String> {
    s.split(',')
        .filter(|p| !p.trim().is_empty())
        .map(|p| {
            let (n, c) = p
                .split_once('=')
                .ok_or_else(|| format!("{p:?}: write POPULATION=#rrggbb"))?;
            Ok((n.trim().to_string(), Rgba::hex(c)?))
        })
        .collect()
}

/// `colony render DIR`: draw snapshot `frame` (default: the last) of the
/// run in `dir` to `out` (default `DIR/pictures/frame_NNNNN_<colour>.png`).
/// Returns the file written.
pub fn render_command(
    dir: &Path,
    frame: Option<u64>,
    out: Option<&Path>,
    opts: &RenderOptions,
) -> Result<PathBuf, RunError> {
    let run = run_info_with(dir, &opts.colors)?;
    let files = snapshot_files(dir)?;
    let (index, path) = match frame {
        None => files
            .last()
            .cloned()
            .expect("snapshot_files is never empty"),
        Some(k) => files.iter().find(|f| f.0 == k).cloned().ok_or_else(|| {
            let have: Vec<String> = files.iter().map(|f| f.0.to_string()).collect();
            RunError::Input(format!(
                "--frame {k}: {} has no snapshot of frame {k}; snapshots exist for frames {}",
                dir.display(),
                have.join(", ")
            ))
        })?,
    };
    let target = match out {
        Some(p) => {
            Format::of_path(p).map_err(RunError::Input)?;
            p.to_path_buf()
        }
        None => picture_path(dir, index, &opts.color_by, Format::Png),
    };
    let frame_data = Frame::read(&path)?;
    let caption = Caption {
        t_over_t: frame_times(dir).get(&index).copied(),
        cells: frame_data.len(),
    };
    let settings = RenderSettings {
        width: opts.size,
        height: opts.size,
        color_by: opts.color_by.clone(),
        range: opts.range,
        view: None,
    };
    let drawing = frame_drawing(&frame_data, &run, caption, &settings)
        .map_err(|e| RunError::Input(format!("{}: {e}", path.display())))?;
    if let Some(parent) = target.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .map_err(|e| RunError::Io(format!("creating {}: {e}", parent.display())))?;
    }
    drawing.save(&target).map_err(RunError::Io)?;
    Ok(target)
}

/// What `colony movie` made.
#[derive(Clone, Debug, PartialEq)]
pub struct Movie {
    /// The folder of numbered PNGs (`frame_00000.png`, …).
    pub frames_dir: PathBuf,
    /// Number of frames.
    pub frames: usize,
    /// The MP4, if `ffmpeg` made one.
    pub mp4: Option<PathBuf>,
    /// A line on how to make the MP4 when ffmpeg is not on the PATH.
    pub note: Option<String>,
}

/// `colony movie DIR`: every snapshot of the run in `dir` as a numbered PNG
/// in `DIR/movie/<colour-by>/`, and `DIR/movie/<colour-by>.mp4` when
/// `ffmpeg` is on the PATH. With `fixed_view` every frame uses the last
/// frame's view (the colony grows on screen); otherwise each frame fills the
/// picture.
pub fn movie_command(
    dir: &Path,
    opts: &RenderOptions,
    fps: u32,
    fixed_view: bool,
) -> Result<Movie, RunError> {
    let run = run_info_with(dir, &opts.colors)?;
    let files = snapshot_files(dir)?;
    let times = frame_times(dir);
    // ffmpeg's yuv420p needs even sides.
    let size = opts.size + opts.size % 2;
    let frames_dir = dir.join("movie").join(opts.color_by.name());
    if frames_dir.exists() {
        std::fs::remove_dir_all(&frames_dir)
            .map_err(|e| RunError::Io(format!("clearing {}: {e}", frames_dir.display())))?;
    }
    std::fs::create_dir_all(&frames_dir)
        .map_err(|e| RunError::Io(format!("creating {}: {e}", frames_dir.display())))?;
    let view = if fixed_view {
        let last = Frame::read(&files.last().expect("non-empty").1)?;
        Some(fit_view(&last, run.width, Layout::new(size, size).area))
    } else {
        None
    };
    for (k, (index, path)) in files.iter().enumerate() {
        let frame = Frame::read(path)?;
        let settings = RenderSettings {
            width: size,
            height: size,
            color_by: opts.color_by.clone(),
            range: opts.range,
            view,
        };
        let caption = Caption {
            t_over_t: times.get(index).copied(),
            cells: frame.len(),
        };
        let drawing = frame_drawing(&frame, &run, caption, &settings)
            .map_err(|e| RunError::Input(format!("{}: {e}", path.display())))?;
        drawing
            .save(&frames_dir.join(format!("frame_{k:05}.png")))
            .map_err(RunError::Io)?;
    }
    let mp4 = dir
        .join("movie")
        .join(format!("{}.mp4", opts.color_by.name()));
    let pattern = frames_dir.join("frame_%05d.png");
    let args = [
        "-y".to_string(),
        "-loglevel".into(),
        "error".into(),
        "-framerate".into(),
        fps.to_string(),
        "-i".into(),
        pattern.display().to_string(),
        "-pix_fmt".into(),
        "yuv420p".into(),
        mp4.display().to_string(),
    ];
    let made = match std::process::Command::new("ffmpeg").args(&args).output() {
        Ok(o) if o.status.success() => Some(mp4.clone()),
        Ok(o) => {
            return Err(RunError::Io(format!(
                "ffmpeg failed making {}: {}",
                mp4.display(),
                String::from_utf8_lossy(&o.stderr).trim()
            )));
        }
        Err(_) => None,
    };
    let note = made.is_none().then(|| {
        format!(
            "ffmpeg is not on the PATH; to make an MP4 run: ffmpeg -framerate {fps} -i {} -pix_fmt yuv420p {}",
            pattern.display(),
            mp4.display()
        )
    });
    Ok(Movie {
        frames_dir,
        frames: files.len(),
        mp4: made,
        note,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colour_maps_run_from_blue_to_red_and_dark_to_light() {
        let lo = ColorMap::BlueRed.sample(0.0);
        let hi = ColorMap::BlueRed.sample(1.0);
        assert!(lo.b > lo.r && hi.r > hi.b, "{lo:?} {hi:?}");
        let mid = ColorMap::BlueRed.sample(0.5);
        assert_eq!(mid, Rgba::rgb(0xe8, 0xe8, 0xe8));
        let v0 = ColorMap::Viridis.sample(0.0);
        let v1 = ColorMap::Viridis.sample(1.0);
        assert!((v1.r as u32 + v1.g as u32) > (v0.r as u32 + v0.g as u32));
    }

    #[test]
    fn thousands_separators() {
        assert_eq!(thousands(25000), "25,000");
        assert_eq!(thousands(999), "999");
        assert_eq!(thousands(1_234_567), "1,234,567");
    }

    #[test]
    fn colors_parse() {
        let c = parse_colors("A=#ff0000, B=#00ff00").unwrap();
        assert_eq!(c[1], ("B".into(), Rgba::rgb(0, 255, 0)));
        assert!(parse_colors("A:red").is_err());
    }
}
