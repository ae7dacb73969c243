//! Pictures: a known two-cell frame drawn as PNG and SVG, colour-by errors,
//! and `colony render`, `colony plot` and `colony movie` on a tiny run.

use colony::draw::Rgba;
use colony::render::{
    Caption, ColorBy, ColorMap, Frame, Layout, RenderSettings, RunInfo, fit_view, frame_drawing,
};
use colony::scenario::PopulationSpec;
use std::path::Path;
use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_colony");
const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// Two cells: a rod of population A along x (length 3 tip to tip, so its
/// axis runs from x = -1 to 1), and a disk of B (length 1 = d) at (6, 2).
const TWO_CELLS: &str = "id,parent,population,x,y,theta,length,growth_rate
1099511627777,,A,0,0,0,3,0.0001
2199023255553,,B,6,2,1.5707963267948966,1,0.0005
";

fn run_info() -> RunInfo {
    let pop = |name: &str, a: f64| PopulationSpec {
        name: name.into(),
        aspect_ratio: a,
        passive: false,
        protocol: None,
    };
    RunInfo::new(1.0, &[pop("A", 2.0), pop("B", 10.0)])
}

fn settings(width: u32, height: u32, by: &str) -> RenderSettings {
    RenderSettings {
        width,
        height,
        color_by: ColorBy::parse(by),
        ..RenderSettings::default()
    }
}

/// Decode a PNG into (width, height, RGB bytes).
fn decode(png_bytes: &[u8]) -> (u32, u32, Vec<u8>) {
    let dec = png::Decoder::new(std::io::Cursor::new(png_bytes));
    let mut reader = dec.read_info().expect("a PNG");
    let mut buf = vec![0; reader.output_buffer_size().expect("size")];
    let info = reader.next_frame(&mut buf).expect("a frame");
    assert_eq!(
        info.color_type,
        png::ColorType::Rgb,
        "opaque pictures are RGB"
    );
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

fn pixel(img: &(u32, u32, Vec<u8>), (x, y): (f32, f32)) -> Rgba {
    let (w, _, data) = img;
    let (x, y) = (x.floor() as usize, y.floor() as usize);
    let k = 3 * (y * *w as usize + x);
    Rgba::rgb(data[k], data[k + 1], data[k + 2])
}

#[test]
fn a_two_cell_frame_renders_each_cell_in_its_colour_on_the_background() {
    let frame = Frame::parse(TWO_CELLS).unwrap();
    let run = run_info();
    let (w, h) = (400, 300);
    let caption = Caption {
        t_over_t: Some(1.5),
        cells: 2,
    };
    let png = frame_drawing(&frame, &run, caption, &settings(w, h, "population"))
        .unwrap()
        .to_png()
        .unwrap();
    let img = decode(&png);
    assert_eq!((img.0, img.1), (w, h));
    let view = fit_view(&frame, 1.0, Layout::new(w, h).area);
    assert!(view.scale > 20.0, "cells too small to test: {view:?}");
    let (blue, brown) = (run.color_of("A"), run.color_of("B"));
    assert_ne!(blue, brown);
    assert_eq!(pixel(&img, view.to_pixel(0.0, 0.0)), blue);
    assert_eq!(pixel(&img, view.to_pixel(6.0, 2.0)), brown);
    // The rod's true length, caps included: inside near the tip at x = 1.3,
    // background beyond the tip at x = 1.7; width d: y = ±0.3 inside, ±0.7 out.
    assert_eq!(pixel(&img, view.to_pixel(1.3, 0.0)), blue);
    assert_eq!(pixel(&img, view.to_pixel(0.0, 0.3)), blue);
    for p in [
        (1.7, 0.0),
        (0.0, 0.7),
        (0.0, -0.7),
        (5.0, -0.2),
        (0.0, 2.0),
        (6.0, 2.7),
    ] {
        assert_eq!(
            pixel(&img, view.to_pixel(p.0, p.1)),
            Rgba::WHITE,
            "background expected at {p:?}"
        );
    }
}

#[test]
fn the_svg_parses_and_has_one_shape_per_cell() {
    let frame = Frame::parse(TWO_CELLS).unwrap();
    let svg = frame_drawing(
        &frame,
        &run_info(),
        Caption {
            t_over_t: Some(0.5),
            cells: 2,
        },
        &settings(500, 500, "population"),
    )
    .unwrap()
    .to_svg();
    let doc = roxmltree::Document::parse(&svg).expect("the SVG is well-formed XML");
    let root = doc.root_element();
    assert_eq!(root.tag_name().name(), "svg");
    assert_eq!(root.attribute("width"), Some("500"));
    let cells = root
        .descendants()
        .find(|n| n.attribute("id") == Some("cells"))
        .expect("a group of cells");
    let shapes: Vec<_> = cells.children().filter(|n| n.is_element()).collect();
    assert_eq!(shapes.len(), 2);
    let fills: Vec<&str> = shapes.iter().filter_map(|n| n.attribute("fill")).collect();
    assert_eq!(
        fills,
        [
            run_info().color_of("A").to_hex(),
            run_info().color_of("B").to_hex()
        ]
    );
    // The caption says t/T and N.
    let texts: Vec<String> = root
        .descendants()
        .filter(|n| n.has_tag_name("text"))
        .filter_map(|n| n.text().map(str::to_string))
        .collect();
    assert!(
        texts
            .iter()
            .any(|t| t.contains("t/T = 0.50") && t.contains("N = 2")),
        "{texts:?}"
    );
}

#[test]
fn colour_by_a_missing_column_names_the_columns_there_are() {
    let frame = Frame::parse(TWO_CELLS).unwrap();
    let caption = Caption {
        t_over_t: None,
        cells: 2,
    };
    let e = frame_drawing(&frame, &run_info(), caption, &settings(200, 200, "s_r")).unwrap_err();
    assert!(e.contains("`s_r`"), "{e}");
    assert!(e.contains("growth_rate") && e.contains("length"), "{e}");
}

#[test]
fn colour_by_an_appended_column_uses_its_map() {
    // s_r = -1 (tangential, blue end) and +1 (radial, red end), and h0.
    let text = "id,parent,population,x,y,theta,length,growth_rate,peripheral,h0,s_r
1099511627777,,A,0,0,0,3,0.0001,0,0.25,-1
2199023255553,,B,6,2,1.5707963267948966,1,0.0005,1,,1
";
    let frame = Frame::parse(text).unwrap();
    let (w, h) = (400, 300);
    let view = fit_view(&frame, 1.0, Layout::new(w, h).area);
    let caption = Caption {
        t_over_t: None,
        cells: 2,
    };
    let draw = |by: &str| {
        decode(
            &frame_drawing(&frame, &run_info(), caption, &settings(w, h, by))
                .unwrap()
                .to_png()
                .unwrap(),
        )
    };
    let img = draw("s_r");
    assert_eq!(
        pixel(&img, view.to_pixel(0.0, 0.0)),
        ColorMap::BlueRed.sample(0.0)
    );
    assert_eq!(
        pixel(&img, view.to_pixel(6.0, 2.0)),
        ColorMap::BlueRed.sample(1.0)
    );
    let img = draw("h0");
    assert_eq!(
        pixel(&img, view.to_pixel(0.0, 0.0)),
        ColorMap::Viridis.sample(0.25)
    );
    assert_eq!(
        pixel(&img, view.to_pixel(6.0, 2.0)),
        colony::render::MISSING_COLOR
    );
    let img = draw("peripheral");
    assert_eq!(
        pixel(&img, view.to_pixel(0.0, 0.0)),
        colony::render::PERIPHERAL_COLORS[0]
    );
    assert_eq!(
        pixel(&img, view.to_pixel(6.0, 2.0)),
        colony::render::PERIPHERAL_COLORS[1]
    );
}

// ---------------------------------------------------------------- commands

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

fn png_size(path: &Path) -> (u32, u32) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let d = decode(&bytes);
    (d.0, d.1)
}

/// A smoke run with pictures at every snapshot and plots at the end.
fn smoke_with_pictures(dir: &Path) -> std::path::PathBuf {
    let text = std::fs::read_to_string(Path::new(ROOT).join("scenarios/smoke.ron")).unwrap();
    let text = text.replace(
        "output: (frame_interval: 0.25, snapshot_interval: 1.0),",
        r##"output: (frame_interval: 0.25, snapshot_interval: 1.0,
            pictures: (color_by: ["population", "growth_rate"], size: 240, svg: true,
                       colors: {"B": "#00ff00"}),
            plots: true),"##,
    );
    assert!(text.contains("pictures"), "smoke.ron changed: {text}");
    let scenario = dir.join("smoke_pictures.ron");
    std::fs::write(&scenario, text).unwrap();
    let out = dir.join("run");
    let o = colony(&[
        "--scenario",
        scenario.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "-q",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    out
}

#[test]
fn a_run_draws_pictures_and_plots_and_the_commands_redraw_them() {
    let tmp = tempfile::tempdir().unwrap();
    let out = smoke_with_pictures(tmp.path());
    let snaps = colony::render::snapshot_files(&out).unwrap();
    assert!(snaps.len() >= 2);
    for (k, _) in &snaps {
        for by in ["population", "growth_rate"] {
            let png = out.join(format!("pictures/frame_{k:05}_{by}.png"));
            assert_eq!(png_size(&png), (240, 240));
            let svg = std::fs::read_to_string(png.with_extension("svg")).unwrap();
            roxmltree::Document::parse(&svg).expect("SVG parses");
        }
    }
    // The scenario's colour for B is used.
    let last = snaps.last().unwrap().0;
    let svg = std::fs::read_to_string(out.join(format!("pictures/frame_{last:05}_population.svg")))
        .unwrap();
    assert!(svg.contains("fill=\"#00ff00\""));
    for stem in ["cells", "radial_order", "heterozygosity"] {
        assert_eq!(png_size(&out.join(format!("plots/{stem}.png"))), (900, 560));
        let svg = std::fs::read_to_string(out.join(format!("plots/{stem}.svg"))).unwrap();
        roxmltree::Document::parse(&svg).expect("plot SVG parses");
    }

    // colony render: the last frame by default, inside the run folder.
    std::fs::remove_dir_all(out.join("pictures")).unwrap();
    let o = colony(&["render", out.to_str().unwrap(), "--size", "320"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let default = out.join(format!("pictures/frame_{last:05}_population.png"));
    assert_eq!(png_size(&default), (320, 320));
    assert!(
        stderr(&o).contains(default.to_str().unwrap()),
        "{}",
        stderr(&o)
    );
    // A given frame and file, as SVG with one shape per cell.
    let svg_path = tmp.path().join("first.svg");
    let o = colony(&[
        "render",
        out.to_str().unwrap(),
        "--frame",
        "0",
        "--out",
        svg_path.to_str().unwrap(),
        "-q",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(o.stderr.is_empty());
    let svg = std::fs::read_to_string(&svg_path).unwrap();
    let doc = roxmltree::Document::parse(&svg).unwrap();
    let cells = doc
        .descendants()
        .find(|n| n.attribute("id") == Some("cells"))
        .unwrap();
    let n0 = Frame::read(&snaps[0].1).unwrap().len();
    assert_eq!(cells.children().filter(|n| n.is_element()).count(), n0);
    // Errors: a missing column, a missing frame, a bad extension.
    // (the smoke scenario measures no periphery, so its snapshots have no `peripheral`).
    let o = colony(&["render", out.to_str().unwrap(), "--color-by", "peripheral"]);
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(
        e.contains("no numeric column `peripheral`") && e.contains("growth_rate"),
        "{e}"
    );
    let o = colony(&["render", out.to_str().unwrap(), "--frame", "999"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("snapshots exist for frames 0, "),
        "{}",
        stderr(&o)
    );
    let o = colony(&["render", out.to_str().unwrap(), "--out", "x.jpg"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains(".png or .svg"), "{}", stderr(&o));

    // colony plot into another folder.
    let plots = tmp.path().join("plots");
    let o = colony(&[
        "plot",
        out.to_str().unwrap(),
        "--out",
        plots.to_str().unwrap(),
        "--format",
        "png",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert_eq!(png_size(&plots.join("cells.png")), (900, 560));
    assert!(!plots.join("cells.svg").exists());
    // No periphery or nematic columns in this run: no such plots.
    assert!(!plots.join("periphery.png").exists());

    // colony movie without ffmpeg on the PATH: frames and a note.
    let o = Command::new(BIN)
        .args(["movie", out.to_str().unwrap(), "--size", "120"])
        .env("PATH", "")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(
        e.contains("ffmpeg is not on the PATH") && e.contains("-framerate 10"),
        "{e}"
    );
    for k in 0..snaps.len() {
        let f = out.join(format!("movie/population/frame_{k:05}.png"));
        assert_eq!(png_size(&f), (120, 120));
    }
    assert!(
        !out.join(format!("movie/population/frame_{:05}.png", snaps.len()))
            .exists()
    );
}

#[test]
fn a_bad_pictures_field_is_refused_with_its_name() {
    let tmp = tempfile::tempdir().unwrap();
    let scenario = tmp.path().join("bad.ron");
    std::fs::write(
        &scenario,
        r##"(populations: [(name: "A", aspect_ratio: 2)], stop: (cells: 10),
            output: (pictures: (colors: {"Z": "#ff0000"})),
            plugins: [single_founder()])"##,
    )
    .unwrap();
    let o = colony(&[
        "--scenario",
        scenario.to_str().unwrap(),
        "--out",
        tmp.path().join("o").to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("output.pictures.colors"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn an_error_against_cost_chart_has_its_series_band_and_legend() {
    use colony::chart::{Band, Chart, Marker, Scale, Series};
    let cost = [1e3, 1e4, 1e5, 1e6];
    let chart = Chart::new("Error against cost")
        .x_axis("force evaluations", Scale::Log)
        .y_axis("error", Scale::Log)
        .series(
            Series::line("euler", cost.iter().map(|&c| (c, 10.0 / c)).collect())
                .with_marker(Marker::Circle),
        )
        .series(
            Series::line("rkc", cost.iter().map(|&c| (c, 1e3 / (c * c))).collect())
                .with_marker(Marker::Square)
                .dashed(),
        )
        .add_band(Band {
            label: "seed-to-seed spread".into(),
            lo: 1e-4,
            hi: 1e-3,
            color: Some(Rgba::rgb(0, 128, 0)),
        });
    let drawing = chart.to_drawing().unwrap();
    let svg = drawing.to_svg();
    let doc = roxmltree::Document::parse(&svg).unwrap();
    let group = |id: &str| {
        doc.descendants()
            .find(|n| n.attribute("id") == Some(id))
            .unwrap_or_else(|| panic!("no group {id}"))
    };
    // One band, two lines plus 4 + 4 markers.
    assert_eq!(
        group("bands").children().filter(|n| n.is_element()).count(),
        1
    );
    assert_eq!(
        group("series")
            .children()
            .filter(|n| n.is_element())
            .count(),
        2 + 8
    );
    let legend: Vec<&str> = group("legend")
        .descendants()
        .filter(|n| n.has_tag_name("text"))
        .filter_map(|n| n.text())
        .collect();
    assert_eq!(legend, ["seed-to-seed spread", "euler", "rkc"]);
    // Decade ticks on both log axes.
    let labels: Vec<&str> = group("axes")
        .descendants()
        .filter(|n| n.has_tag_name("text"))
        .filter_map(|n| n.text())
        .collect();
    for t in ["10³", "10⁵", "10⁶", "10⁻⁴"] {
        assert!(labels.contains(&t), "{t} missing from {labels:?}");
    }
    // The PNG has the chart's size.
    let img = decode(&drawing.to_png().unwrap());
    assert_eq!((img.0, img.1), (900, 560));
}

/// The series names in the legend of the plot SVG at `path`.
fn legend_names(path: &Path) -> Vec<String> {
    let svg = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let doc = roxmltree::Document::parse(&svg).unwrap();
    let legend = doc
        .descendants()
        .find(|n| n.attribute("id") == Some("legend"))
        .unwrap();
    legend
        .descendants()
        .filter(|n| n.has_tag_name("text"))
        .filter_map(|n| n.text().map(str::to_string))
        .collect()
}

#[test]
fn measured_columns_colour_pictures_and_fill_every_plot() {
    let tmp = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(Path::new(ROOT).join("scenarios/smoke.ron")).unwrap();
    let text = text.replace(
        "output: (frame_interval: 0.25, snapshot_interval: 1.0),",
        r#"output: (frame_interval: 0.25, snapshot_interval: 1.0,
            pictures: (color_by: ["s_r", "h0", "peripheral"], size: 200), plots: true),
        measurements: (radial_order: (), heterozygosity: (),
            periphery: (extra_widths: [2]), nematic: ()),"#,
    );
    assert!(text.contains("measurements"), "smoke.ron changed: {text}");
    let scenario = tmp.path().join("measured.ron");
    std::fs::write(&scenario, text).unwrap();
    let out = tmp.path().join("run");
    let o = colony(&[
        "--scenario",
        scenario.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "-q",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let snaps = colony::render::snapshot_files(&out).unwrap();
    for (k, _) in &snaps {
        for by in ["s_r", "h0", "peripheral"] {
            let png = out.join(format!("pictures/frame_{k:05}_{by}.png"));
            assert_eq!(png_size(&png), (200, 200));
        }
    }
    let texts = |stem: &str| legend_names(&out.join(format!("plots/{stem}.svg")));
    assert_eq!(
        texts("periphery"),
        ["A", "B", "A, w_p = 2 d", "B, w_p = 2 d"]
    );
    assert_eq!(texts("nematic_order"), ["all cells"]);
    // Nematic order is measured at snapshots only: its points are joined
    // through the empty frames and marked, one marker per snapshot.
    let svg = std::fs::read_to_string(out.join("plots/nematic_order.svg")).unwrap();
    let doc = roxmltree::Document::parse(&svg).unwrap();
    let series = doc
        .descendants()
        .find(|n| n.attribute("id") == Some("series"))
        .unwrap();
    let shapes = series.children().filter(|n| n.is_element()).count();
    assert_eq!(shapes, 1 + snaps.len(), "a line and a marker per snapshot");
}

#[test]
fn a_tracer_run_plots_the_tracers_depth() {
    // The tracer ring for a few coarse steps: its `tracer_depth` column
    // gets a plot of its own, its one curve named for the passive cells.
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("ring");
    let scenario = Path::new(ROOT).join("scenarios/tracer_ring.ron");
    let o = colony(&[
        "--scenario",
        scenario.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--stepper",
        "euler",
        "--dt",
        "0.02",
        "--until-time",
        "0.2",
        "-q",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let o = colony(&["plot", out.to_str().unwrap(), "--format", "svg", "-q"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let plot = out.join("plots/tracer_depth.svg");
    let svg = std::fs::read_to_string(&plot).unwrap();
    assert!(svg.contains(">Tracer depth<"), "no title:\n{svg}");
    assert_eq!(legend_names(&plot), ["passive cells"]);
    // The radial order plot names the tracers' population beside the rest.
    let svg = std::fs::read_to_string(out.join("plots/radial_order.svg")).unwrap();
    assert!(svg.contains(">P<"), "no curve for the tracers:\n{svg}");
}
