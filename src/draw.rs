//! Two-dimensional drawings with two outputs: an anti-aliased PNG
//! (rasterised by `tiny-skia`) and an SVG (written here, by hand).
//!
//! A [`Drawing`] is a display list in pixel coordinates (origin top left, `y`
//! down): layers of filled or stroked paths, capsules and text. The snapshot
//! pictures ([`crate::render`]) and the charts ([`crate::chart`]) build one
//! and save it as either format, so both formats always show the same thing.
//!
//! Text uses DejaVu Sans, embedded in the binary (`assets/fonts/`, with its
//! licence): the PNG draws the font's glyph outlines, so pictures have text
//! on a machine with no fonts installed; the SVG writes `<text>` elements
//! that name the same font (with fallbacks) so that text stays editable.

use ab_glyph::{Font, FontRef, OutlineCurve};
use std::fmt::Write as _;
use std::path::Path;
use std::sync::OnceLock;

/// The embedded font, DejaVu Sans (Bitstream Vera licence, see `assets/fonts/LICENSE-DejaVu.txt`).
pub static FONT_BYTES: &[u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");

/// The font family written into SVG text elements.
pub const SVG_FONT_FAMILY: &str = "DejaVu Sans, Bitstream Vera Sans, Verdana, Arial, sans-serif";

fn font() -> &'static FontRef<'static> {
    static FONT: OnceLock<FontRef<'static>> = OnceLock::new();
    FONT.get_or_init(|| FontRef::try_from_slice(FONT_BYTES).expect("the embedded font parses"))
}

/// An 8-bit sRGB colour with alpha.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Rgba {
    /// Red.
    pub r: u8,
    /// Green.
    pub g: u8,
    /// Blue.
    pub b: u8,
    /// Opacity (255 opaque).
    pub a: u8,
}

impl Rgba {
    /// Opaque white.
    pub const WHITE: Rgba = Rgba::rgb(255, 255, 255);
    /// Opaque black.
    pub const BLACK: Rgba = Rgba::rgb(0, 0, 0);

    /// An opaque colour.
    pub const fn rgb(r: u8, g: u8, b: u8) -> Self {
        Self { r, g, b, a: 255 }
    }

    /// The same colour with opacity `a` (0–255).
    pub const fn with_alpha(self, a: u8) -> Self {
        Self { a, ..self }
    }

    /// Parse `#rrggbb` or `#rrggbbaa` (the `#` is optional).
    pub fn hex(s: &str) -> Result<Self, String> {
        let h = s.trim().trim_start_matches('#');
        let byte = |i: usize| u8::from_str_radix(&h[i..i + 2], 16);
        let bad = || format!("{s:?} is not a colour: write it #rrggbb (e.g. #1f77b4)");
        if !h.is_ascii() || (h.len() != 6 && h.len() != 8) {
            return Err(bad());
        }
        let (r, g, b) = (
            byte(0).map_err(|_| bad())?,
            byte(2).map_err(|_| bad())?,
            byte(4).map_err(|_| bad())?,
        );
        let a = if h.len() == 8 {
            byte(6).map_err(|_| bad())?
        } else {
            255
        };
        Ok(Self { r, g, b, a })
    }

    /// `#rrggbb` (opacity is written separately in SVG).
    pub fn to_hex(self) -> String {
        format!("#{:02x}{:02x}{:02x}", self.r, self.g, self.b)
    }

    /// This colour scaled towards black by `f` (0 black, 1 unchanged).
    pub fn darker(self, f: f64) -> Self {
        let s = |c: u8| (c as f64 * f).round().clamp(0.0, 255.0) as u8;
        Self {
            r: s(self.r),
            g: s(self.g),
            b: s(self.b),
            a: self.a,
        }
    }

    /// Linear interpolation between `a` (t = 0) and `b` (t = 1) in sRGB.
    pub fn lerp(a: Rgba, b: Rgba, t: f64) -> Self {
        let t = t.clamp(0.0, 1.0);
        let m = |x: u8, y: u8| (x as f64 + (y as f64 - x as f64) * t).round() as u8;
        Self {
            r: m(a.r, b.r),
            g: m(a.g, b.g),
            b: m(a.b, b.b),
            a: m(a.a, b.a),
        }
    }

    fn skia(self) -> tiny_skia::Color {
        tiny_skia::Color::from_rgba8(self.r, self.g, self.b, self.a)
    }
}

/// One step of a [`PathData`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Seg {
    /// Start a new contour at a point.
    Move(f32, f32),
    /// Straight line to a point.
    Line(f32, f32),
    /// Cubic Bézier curve: two control points, then the end point.
    Cubic(f32, f32, f32, f32, f32, f32),
    /// Close the contour.
    Close,
}

/// A path in pixel coordinates.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PathData {
    /// Its steps.
    pub segs: Vec<Seg>,
}

impl PathData {
    /// An empty path.
    pub fn new() -> Self {
        Self::default()
    }

    /// Start a contour at `(x, y)`.
    pub fn move_to(&mut self, x: f32, y: f32) -> &mut Self {
        self.segs.push(Seg::Move(x, y));
        self
    }

    /// Line to `(x, y)`.
    pub fn line_to(&mut self, x: f32, y: f32) -> &mut Self {
        self.segs.push(Seg::Line(x, y));
        self
    }

    /// Close the contour.
    pub fn close(&mut self) -> &mut Self {
        self.segs.push(Seg::Close);
        self
    }

    /// A rectangle with top-left corner `(x, y)`.
    pub fn rect(x: f32, y: f32, w: f32, h: f32) -> Self {
        let mut p = Self::new();
        p.move_to(x, y)
            .line_to(x + w, y)
            .line_to(x + w, y + h)
            .line_to(x, y + h)
            .close();
        p
    }

    /// A polyline through `points` (open).
    pub fn polyline(points: &[(f32, f32)]) -> Self {
        let mut p = Self::new();
        for (k, &(x, y)) in points.iter().enumerate() {
            if k == 0 {
                p.move_to(x, y);
            } else {
                p.line_to(x, y);
            }
        }
        p
    }

    /// A closed polygon through `points`.
    pub fn polygon(points: &[(f32, f32)]) -> Self {
        let mut p = Self::polyline(points);
        p.close();
        p
    }

    /// A circle of radius `r` about `(cx, cy)` (four cubic arcs).
    pub fn circle(cx: f32, cy: f32, r: f32) -> Self {
        Self::capsule((cx, cy), (cx, cy), r)
    }

    /// A capsule (stadium): the points within `r` of the segment `a`–`b`.
    /// Its half-circle caps are two cubic arcs each (error below 3e-4 r).
    pub fn capsule(a: (f32, f32), b: (f32, f32), r: f32) -> Self {
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let len = (dx * dx + dy * dy).sqrt();
        let (ux, uy) = if len > 1e-6 * r.max(1e-12) {
            (dx / len, dy / len)
        } else {
            (1.0, 0.0)
        };
        let (nx, ny) = (-uy, ux);
        // Control distance of a quarter circle.
        let k = 0.552_284_8 * r;
        let mut p = Self::new();
        let pt = |c: (f32, f32), u: f32, n: f32| (c.0 + ux * u + nx * n, c.1 + uy * u + ny * n);
        let quarter = |p: &mut PathData, c: (f32, f32), from: (f32, f32), to: (f32, f32)| {
            // from/to are (u, n) offsets of unit length times r.
            let c1 = pt(c, from.0 * r + to.0 * k, from.1 * r + to.1 * k);
            let c2 = pt(c, to.0 * r + from.0 * k, to.1 * r + from.1 * k);
            let e = pt(c, to.0 * r, to.1 * r);
            p.segs.push(Seg::Cubic(c1.0, c1.1, c2.0, c2.1, e.0, e.1));
        };
        let s = pt(a, 0.0, r);
        p.move_to(s.0, s.1);
        let e = pt(b, 0.0, r);
        p.line_to(e.0, e.1);
        quarter(&mut p, b, (0.0, 1.0), (1.0, 0.0));
        quarter(&mut p, b, (1.0, 0.0), (0.0, -1.0));
        let e = pt(a, 0.0, -r);
        p.line_to(e.0, e.1);
        quarter(&mut p, a, (0.0, -1.0), (-1.0, 0.0));
        quarter(&mut p, a, (-1.0, 0.0), (0.0, 1.0));
        p.close();
        p
    }

    fn skia(&self) -> Option<tiny_skia::Path> {
        let mut b = tiny_skia::PathBuilder::with_capacity(self.segs.len(), 3 * self.segs.len());
        for s in &self.segs {
            match *s {
                Seg::Move(x, y) => b.move_to(x, y),
                Seg::Line(x, y) => b.line_to(x, y),
                Seg::Cubic(a, c, d, e, f, g) => b.cubic_to(a, c, d, e, f, g),
                Seg::Close => b.close(),
            }
        }
        b.finish()
    }

    fn svg_d(&self, out: &mut String) {
        for s in &self.segs {
            match *s {
                Seg::Move(x, y) => {
                    let _ = write!(out, "M{} {}", num(x), num(y));
                }
                Seg::Line(x, y) => {
                    let _ = write!(out, "L{} {}", num(x), num(y));
                }
                Seg::Cubic(a, b, c, d, e, f) => {
                    let _ = write!(
                        out,
                        "C{} {} {} {} {} {}",
                        num(a),
                        num(b),
                        num(c),
                        num(d),
                        num(e),
                        num(f)
                    );
                }
                Seg::Close => out.push('Z'),
            }
        }
    }
}

/// How a path's outline is drawn.
#[derive(Clone, Debug, PartialEq)]
pub struct Stroke {
    /// Colour.
    pub color: Rgba,
    /// Width in pixels.
    pub width: f32,
    /// Dash pattern (on, off, … in pixels); `None` solid.
    pub dash: Option<Vec<f32>>,
}

impl Stroke {
    /// A solid stroke.
    pub fn solid(color: Rgba, width: f32) -> Self {
        Self {
            color,
            width,
            dash: None,
        }
    }
}

/// Horizontal placement of text relative to its anchor point.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Anchor {
    /// The text starts at the point.
    Start,
    /// The text is centred on the point.
    Middle,
    /// The text ends at the point.
    End,
}

/// A line of text.
#[derive(Clone, Debug, PartialEq)]
pub struct Text {
    /// Anchor point, x.
    pub x: f32,
    /// Anchor point, y: the baseline.
    pub y: f32,
    /// The text (one line).
    pub text: String,
    /// Font size in pixels (the em square).
    pub size: f32,
    /// Colour.
    pub color: Rgba,
    /// Horizontal placement.
    pub anchor: Anchor,
    /// Rotated 90° counter-clockwise about the anchor (a y-axis label).
    pub vertical: bool,
}

/// One element of a layer.
#[derive(Clone, Debug, PartialEq)]
pub enum Item {
    /// A path, filled and/or stroked.
    Path {
        /// The geometry.
        path: PathData,
        /// Fill colour (non-zero winding), or none.
        fill: Option<Rgba>,
        /// Outline, or none.
        stroke: Option<Stroke>,
    },
    /// A capsule of radius `r` around the segment `a`–`b` (a cell). In SVG
    /// it is one rounded `<rect>`.
    Capsule {
        /// One end of the axis.
        a: (f32, f32),
        /// The other end of the axis.
        b: (f32, f32),
        /// Radius (half the width).
        r: f32,
        /// Fill colour.
        fill: Rgba,
        /// Outline, or none.
        stroke: Option<Stroke>,
    },
    /// Text.
    Text(Text),
}

/// A named group of items, optionally clipped to a rectangle.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Layer {
    /// Name (the SVG group's `id`).
    pub id: String,
    /// Clip rectangle `(x, y, width, height)`, or none.
    pub clip: Option<(f32, f32, f32, f32)>,
    /// The items, drawn in order.
    pub items: Vec<Item>,
}

impl Layer {
    /// Add a filled path.
    pub fn fill(&mut self, path: PathData, color: Rgba) {
        self.items.push(Item::Path {
            path,
            fill: Some(color),
            stroke: None,
        });
    }

    /// Add a stroked path.
    pub fn stroke(&mut self, path: PathData, stroke: Stroke) {
        self.items.push(Item::Path {
            path,
            fill: None,
            stroke: Some(stroke),
        });
    }

    /// Add a line of text.
    #[allow(clippy::too_many_arguments)]
    pub fn text(
        &mut self,
        x: f32,
        y: f32,
        text: impl Into<String>,
        size: f32,
        color: Rgba,
        anchor: Anchor,
    ) {
        self.items.push(Item::Text(Text {
            x,
            y,
            text: text.into(),
            size,
            color,
            anchor,
            vertical: false,
        }));
    }
}

/// A picture: a size, a background and layers drawn in order.
#[derive(Clone, Debug, PartialEq)]
pub struct Drawing {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Background colour.
    pub background: Rgba,
    /// The layers, bottom first.
    pub layers: Vec<Layer>,
}

/// Image formats a [`Drawing`] can be saved as.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// PNG (raster, anti-aliased).
    Png,
    /// SVG (vector).
    Svg,
}

impl Format {
    /// The format named by `path`'s extension (`.png` or `.svg`).
    pub fn of_path(path: &Path) -> Result<Self, String> {
        match path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase)
            .as_deref()
        {
            Some("png") => Ok(Format::Png),
            Some("svg") => Ok(Format::Svg),
            _ => Err(format!(
                "{}: the picture's name must end in .png or .svg",
                path.display()
            )),
        }
    }

    /// The file extension, without the dot.
    pub fn extension(self) -> &'static str {
        match self {
            Format::Png => "png",
            Format::Svg => "svg",
        }
    }
}

impl Drawing {
    /// An empty drawing.
    pub fn new(width: u32, height: u32, background: Rgba) -> Self {
        Self {
            width,
            height,
            background,
            layers: Vec::new(),
        }
    }

    /// Add a layer named `id` on top and return it.
    pub fn layer(&mut self, id: impl Into<String>) -> &mut Layer {
        self.layers.push(Layer {
            id: id.into(),
            ..Layer::default()
        });
        self.layers.last_mut().expect("just pushed")
    }

    /// Rasterise (anti-aliased).
    pub fn to_pixmap(&self) -> Result<tiny_skia::Pixmap, String> {
        let mut pm = tiny_skia::Pixmap::new(self.width, self.height).ok_or_else(|| {
            format!(
                "a {}×{} picture cannot be allocated (each side must be 1 to 16,384 pixels)",
                self.width, self.height
            )
        })?;
        pm.fill(self.background.skia());
        let mut paint = tiny_skia::Paint {
            anti_alias: true,
            ..Default::default()
        };
        let id = tiny_skia::Transform::identity();
        for layer in &self.layers {
            let mask = layer.clip.and_then(|(x, y, w, h)| {
                let mut m = tiny_skia::Mask::new(self.width, self.height)?;
                let r = PathData::rect(x, y, w, h).skia()?;
                m.fill_path(&r, tiny_skia::FillRule::Winding, false, id);
                Some(m)
            });
            let mask = mask.as_ref();
            for item in &layer.items {
                match item {
                    Item::Path { path, fill, stroke } => {
                        let Some(p) = path.skia() else { continue };
                        if let Some(c) = fill {
                            paint.set_color(c.skia());
                            pm.fill_path(&p, &paint, tiny_skia::FillRule::Winding, id, mask);
                        }
                        if let Some(s) = stroke {
                            paint.set_color(s.color.skia());
                            pm.stroke_path(&p, &paint, &skia_stroke(s), id, mask);
                        }
                    }
                    Item::Capsule {
                        a,
                        b,
                        r,
                        fill,
                        stroke,
                    } => {
                        let Some(p) = PathData::capsule(*a, *b, *r).skia() else {
                            continue;
                        };
                        paint.set_color(fill.skia());
                        pm.fill_path(&p, &paint, tiny_skia::FillRule::Winding, id, mask);
                        if let Some(s) = stroke {
                            paint.set_color(s.color.skia());
                            pm.stroke_path(&p, &paint, &skia_stroke(s), id, mask);
                        }
                    }
                    Item::Text(t) => {
                        let Some(p) = text_path(&t.text, t.size).skia() else {
                            continue;
                        };
                        let dx = match t.anchor {
                            Anchor::Start => 0.0,
                            Anchor::Middle => -text_width(&t.text, t.size) / 2.0,
                            Anchor::End => -text_width(&t.text, t.size),
                        };
                        let tr = if t.vertical {
                            tiny_skia::Transform::from_row(0.0, -1.0, 1.0, 0.0, t.x, t.y)
                                .pre_translate(dx, 0.0)
                        } else {
                            tiny_skia::Transform::from_translate(t.x + dx, t.y)
                        };
                        paint.set_color(t.color.skia());
                        pm.fill_path(&p, &paint, tiny_skia::FillRule::Winding, tr, mask);
                    }
                }
            }
        }
        Ok(pm)
    }

    /// The picture as PNG bytes (8-bit RGB, or RGBA when the background is
    /// not opaque).
    pub fn to_png(&self) -> Result<Vec<u8>, String> {
        let pm = self.to_pixmap()?;
        encode_png(&pm, self.background.a == 255)
    }

    /// The picture as an SVG document.
    pub fn to_svg(&self) -> String {
        let mut s = String::with_capacity(1024 + 64 * self.item_count());
        let _ = writeln!(
            s,
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}">"#,
            w = self.width,
            h = self.height
        );
        let _ = writeln!(
            s,
            r#"<rect id="background" x="0" y="0" width="{}" height="{}" {}/>"#,
            self.width,
            self.height,
            fill_attr(self.background)
        );
        for (k, layer) in self.layers.iter().enumerate() {
            if let Some((x, y, w, h)) = layer.clip {
                let _ = writeln!(
                    s,
                    r#"<clipPath id="clip{k}"><rect x="{}" y="{}" width="{}" height="{}"/></clipPath>"#,
                    num(x),
                    num(y),
                    num(w),
                    num(h)
                );
                let _ = writeln!(
                    s,
                    r#"<g id="{}" clip-path="url(#clip{k})">"#,
                    escape(&layer.id)
                );
            } else {
                let _ = writeln!(s, r#"<g id="{}">"#, escape(&layer.id));
            }
            for item in &layer.items {
                svg_item(&mut s, item);
            }
            s.push_str("</g>\n");
        }
        s.push_str("</svg>\n");
        s
    }

    /// Save as PNG or SVG, chosen by `path`'s extension.
    pub fn save(&self, path: &Path) -> Result<(), String> {
        let bytes = match Format::of_path(path)? {
            Format::Png => self.to_png()?,
            Format::Svg => self.to_svg().into_bytes(),
        };
        std::fs::write(path, bytes).map_err(|e| format!("writing {}: {e}", path.display()))
    }

    fn item_count(&self) -> usize {
        self.layers.iter().map(|l| l.items.len()).sum()
    }
}

fn skia_stroke(s: &Stroke) -> tiny_skia::Stroke {
    tiny_skia::Stroke {
        width: s.width,
        line_cap: tiny_skia::LineCap::Round,
        line_join: tiny_skia::LineJoin::Round,
        dash: s
            .dash
            .as_ref()
            .and_then(|d| tiny_skia::StrokeDash::new(d.clone(), 0.0)),
        ..Default::default()
    }
}

/// PNG bytes of `pm`: RGB when `opaque` (every pixel is), RGBA otherwise.
fn encode_png(pm: &tiny_skia::Pixmap, opaque: bool) -> Result<Vec<u8>, String> {
    let (w, h) = (pm.width(), pm.height());
    let data: Vec<u8> = if opaque {
        pm.pixels()
            .iter()
            .flat_map(|p| {
                let c = p.demultiply();
                [c.red(), c.green(), c.blue()]
            })
            .collect()
    } else {
        pm.pixels()
            .iter()
            .flat_map(|p| {
                let c = p.demultiply();
                [c.red(), c.green(), c.blue(), c.alpha()]
            })
            .collect()
    };
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, w, h);
        enc.set_color(if opaque {
            png::ColorType::Rgb
        } else {
            png::ColorType::Rgba
        });
        enc.set_depth(png::BitDepth::Eight);
        enc.set_compression(png::Compression::Fast);
        let mut writer = enc.write_header().map_err(|e| e.to_string())?;
        writer.write_image_data(&data).map_err(|e| e.to_string())?;
    }
    Ok(out)
}

fn svg_item(s: &mut String, item: &Item) {
    match item {
        Item::Path { path, fill, stroke } => {
            s.push_str("<path d=\"");
            path.svg_d(s);
            s.push_str("\" ");
            match fill {
                Some(c) => s.push_str(&fill_attr(*c)),
                None => s.push_str(r#"fill="none""#),
            }
            if let Some(st) = stroke {
                s.push(' ');
                s.push_str(&stroke_attr(st));
            }
            s.push_str("/>\n");
        }
        Item::Capsule {
            a,
            b,
            r,
            fill,
            stroke,
        } => {
            let (cx, cy) = ((a.0 + b.0) / 2.0, (a.1 + b.1) / 2.0);
            let (dx, dy) = (b.0 - a.0, b.1 - a.1);
            let len = (dx * dx + dy * dy).sqrt();
            let deg = dy.atan2(dx).to_degrees();
            let _ = write!(
                s,
                r#"<rect x="{}" y="{}" width="{}" height="{}" rx="{}" transform="translate({} {}) rotate({})" {}"#,
                num(-len / 2.0 - r),
                num(-r),
                num(len + 2.0 * r),
                num(2.0 * r),
                num(*r),
                num(cx),
                num(cy),
                num(deg),
                fill_attr(*fill)
            );
            if let Some(st) = stroke {
                s.push(' ');
                s.push_str(&stroke_attr(st));
            }
            s.push_str("/>\n");
        }
        Item::Text(t) => {
            let anchor = match t.anchor {
                Anchor::Start => "start",
                Anchor::Middle => "middle",
                Anchor::End => "end",
            };
            let rot = if t.vertical {
                format!(r#" transform="rotate(-90 {} {})""#, num(t.x), num(t.y))
            } else {
                String::new()
            };
            let _ = writeln!(
                s,
                r#"<text x="{}" y="{}" font-family="{SVG_FONT_FAMILY}" font-size="{}" text-anchor="{anchor}" xml:space="preserve" {}{rot}>{}</text>"#,
                num(t.x),
                num(t.y),
                num(t.size),
                fill_attr(t.color),
                escape(&t.text)
            );
        }
    }
}

fn fill_attr(c: Rgba) -> String {
    if c.a == 255 {
        format!(r#"fill="{}""#, c.to_hex())
    } else {
        format!(
            r#"fill="{}" fill-opacity="{}""#,
            c.to_hex(),
            num(c.a as f32 / 255.0)
        )
    }
}

fn stroke_attr(st: &Stroke) -> String {
    let mut a = format!(
        r#"stroke="{}" stroke-width="{}" stroke-linecap="round" stroke-linejoin="round""#,
        st.color.to_hex(),
        num(st.width)
    );
    if st.color.a != 255 {
        let _ = write!(a, r#" stroke-opacity="{}""#, num(st.color.a as f32 / 255.0));
    }
    if let Some(d) = &st.dash {
        let d: Vec<String> = d.iter().map(|x| num(*x)).collect();
        let _ = write!(a, r#" stroke-dasharray="{}""#, d.join(" "));
    }
    a
}

/// A number for SVG: at most two decimals, no trailing zeros.
fn num(x: f32) -> String {
    if !x.is_finite() {
        return "0".into();
    }
    let s = format!("{x:.2}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" || s.is_empty() {
        "0".into()
    } else {
        s.to_string()
    }
}

/// `text` with XML's special characters escaped.
pub fn escape(text: &str) -> String {
    let mut s = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => s.push_str("&amp;"),
            '<' => s.push_str("&lt;"),
            '>' => s.push_str("&gt;"),
            '"' => s.push_str("&quot;"),
            '\'' => s.push_str("&apos;"),
            c => s.push(c),
        }
    }
    s
}

/// Width in pixels of `text` set in the embedded font at `size` pixels.
pub fn text_width(text: &str, size: f32) -> f32 {
    let f = font();
    let scale = size / f.units_per_em().unwrap_or(2048.0);
    let mut w = 0.0;
    let mut prev = None;
    for c in text.chars() {
        let g = f.glyph_id(c);
        if let Some(p) = prev {
            w += f.kern_unscaled(p, g);
        }
        w += f.h_advance_unscaled(g);
        prev = Some(g);
    }
    w * scale
}

/// The outline of `text` at `size` pixels, baseline at y = 0, starting at x = 0.
fn text_path(text: &str, size: f32) -> PathData {
    let f = font();
    let scale = size / f.units_per_em().unwrap_or(2048.0);
    let mut p = PathData::new();
    let mut x0 = 0.0f32;
    let mut prev = None;
    for c in text.chars() {
        let g = f.glyph_id(c);
        if let Some(pg) = prev {
            x0 += f.kern_unscaled(pg, g) * scale;
        }
        if let Some(outline) = f.outline(g) {
            let tp = |q: ab_glyph::Point| (x0 + q.x * scale, -q.y * scale);
            let mut last: Option<(f32, f32)> = None;
            for curve in &outline.curves {
                let (start, segs) = match *curve {
                    OutlineCurve::Line(a, b) => {
                        let e = tp(b);
                        (tp(a), Seg::Line(e.0, e.1))
                    }
                    OutlineCurve::Quad(a, c, b) => {
                        // The quadratic as a cubic: controls at 2/3 towards c.
                        let (a, c, b) = (tp(a), tp(c), tp(b));
                        let c1 = (a.0 + 2.0 / 3.0 * (c.0 - a.0), a.1 + 2.0 / 3.0 * (c.1 - a.1));
                        let c2 = (b.0 + 2.0 / 3.0 * (c.0 - b.0), b.1 + 2.0 / 3.0 * (c.1 - b.1));
                        (a, Seg::Cubic(c1.0, c1.1, c2.0, c2.1, b.0, b.1))
                    }
                    OutlineCurve::Cubic(a, c1, c2, b) => {
                        let (a, c1, c2, b) = (tp(a), tp(c1), tp(c2), tp(b));
                        (a, Seg::Cubic(c1.0, c1.1, c2.0, c2.1, b.0, b.1))
                    }
                };
                let joined =
                    last.is_some_and(|l| (l.0 - start.0).abs() + (l.1 - start.1).abs() < 1e-4);
                if !joined {
                    if last.is_some() {
                        p.close();
                    }
                    p.move_to(start.0, start.1);
                }
                p.segs.push(segs);
                last = Some(match segs {
                    Seg::Line(x, y) | Seg::Cubic(_, _, _, _, x, y) => (x, y),
                    _ => start,
                });
            }
            if last.is_some() {
                p.close();
            }
        }
        x0 += f.h_advance_unscaled(g) * scale;
        prev = Some(g);
    }
    p
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hex_colours_round_trip_and_bad_ones_are_refused() {
        let c = Rgba::hex("#1f77b4").unwrap();
        assert_eq!(c, Rgba::rgb(0x1f, 0x77, 0xb4));
        assert_eq!(c.to_hex(), "#1f77b4");
        assert!(Rgba::hex("blue").is_err());
        assert!(Rgba::hex("#12345").is_err());
    }

    #[test]
    fn text_has_ink_and_width() {
        let w = text_width("t/T = 1.00", 20.0);
        assert!(w > 50.0 && w < 150.0, "{w}");
        assert!(text_width("WW", 20.0) > text_width("ii", 20.0));
        let mut d = Drawing::new(120, 40, Rgba::WHITE);
        d.layer("t")
            .text(5.0, 30.0, "N = 25", 24.0, Rgba::BLACK, Anchor::Start);
        let pm = d.to_pixmap().unwrap();
        let dark = pm.pixels().iter().filter(|p| p.red() < 128).count();
        assert!(dark > 40, "{dark} dark pixels: the text did not render");
    }

    #[test]
    fn numbers_are_short() {
        assert_eq!(num(1.0), "1");
        assert_eq!(num(1.256), "1.26");
        assert_eq!(num(-0.001), "0");
    }
}
