//! Scenario plugins through the public API: every shipped scenario builds
//! and steps; the tracer ring, the growing ring, the annulus, the single
//! founder and `cells_from_file` place exactly the cells their documentation
//! promises; plugins compose; bad combinations and bad inputs are refused
//! with messages that name the problem.

use bevy_app::App;
use colony::components::{CellId, GrowthRate, Length, Orientation, Population, Position};
use colony::engine::SimStep;
use colony::growth::SimFailure;
use colony::placement::overlapping_pairs;
use colony::plugins::ring::ring_capacity;
use colony::run::{RunError, build_app};
use colony::scenario::{InputError, Scenario};
use glam::DVec2;
use std::collections::BTreeMap;
use std::f64::consts::PI;
use std::path::{Path, PathBuf};
use std::process::Command;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");
const BIN: &str = env!("CARGO_BIN_EXE_colony");

/// One cell as the world holds it.
#[derive(Clone, Debug, PartialEq)]
struct Cell {
    id: u64,
    parent: Option<u64>,
    pop: u16,
    pos: DVec2,
    theta: f64,
    len: f64,
    rate: Option<f64>,
}

fn parse(text: &str) -> Result<Scenario, InputError> {
    let mut s = Scenario::parse(text, "test.ron", &colony::plugins::registry())?;
    s.resolve()?;
    Ok(s)
}

fn scenario(text: &str) -> Scenario {
    parse(text).unwrap_or_else(|e| panic!("{e}"))
}

fn load(path: &Path) -> Scenario {
    let mut s =
        Scenario::load(path, &colony::plugins::registry()).unwrap_or_else(|e| panic!("{e}"));
    s.resolve().unwrap_or_else(|e| panic!("{e}"));
    s
}

fn scenario_file(name: &str) -> PathBuf {
    Path::new(ROOT).join("scenarios").join(name)
}

fn app(s: &mut Scenario) -> App {
    build_app(s, 2).unwrap_or_else(|e| panic!("{}: {e}", s.source))
}

/// The error `build_app` gives for `text` (which must resolve).
fn build_error(text: &str) -> String {
    let mut s = scenario(text);
    match build_app(&mut s, 1) {
        Ok(_) => panic!("expected an input error for {text}"),
        Err(RunError::Input(m)) => m,
        Err(e) => panic!("expected RunError::Input, got {e:?}"),
    }
}

/// Every cell, sorted by id.
fn cells(app: &mut App) -> Vec<Cell> {
    let world = app.world_mut();
    let mut q = world.query::<(
        &CellId,
        &Position,
        &Orientation,
        &Length,
        &Population,
        Option<&GrowthRate>,
    )>();
    let mut v: Vec<Cell> = q
        .iter(world)
        .map(|(id, p, o, l, pop, g)| Cell {
            id: id.id,
            parent: id.parent,
            pop: pop.0,
            pos: p.0,
            theta: o.0,
            len: l.0,
            rate: g.map(|g| g.0),
        })
        .collect();
    v.sort_by_key(|c| c.id);
    v
}

/// Take `n` steps, failing on a simulation failure.
fn step(app: &mut App, n: usize) {
    let world = app.world_mut();
    for k in 0..n {
        world.run_schedule(SimStep);
        if let Some(e) = &world.resource::<SimFailure>().0 {
            panic!("step {k}: simulation failure: {e}");
        }
    }
}

/// `got` and `want` hold the same cells (compared field by field, exactly);
/// the message shows the first difference only.
fn assert_same_cells(got: &[Cell], want: &[Cell], what: &str) {
    for (k, (g, w)) in got.iter().zip(want).enumerate() {
        assert_eq!(g, w, "{what}: cell #{k} (sorted by id) differs");
    }
    assert_eq!(got.len(), want.len(), "{what}: cell counts differ");
}

fn mean(points: impl Iterator<Item = DVec2>) -> DVec2 {
    let (n, s) = points.fold((0usize, DVec2::ZERO), |(n, s), p| (n + 1, s + p));
    assert!(n > 0, "mean of no points");
    s / n as f64
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs()
}

/// Every cell of `ring` lies at `radius` from `centre` and is tangential.
fn assert_tangential_ring(ring: &[Cell], centre: DVec2, radius: f64, what: &str) {
    for c in ring {
        let r = c.pos - centre;
        assert!(
            rel(r.length(), radius) < 1e-9,
            "{what}: cell {} at distance {} from the centre, expected {radius}",
            c.id,
            r.length()
        );
        let phi = r.y.atan2(r.x);
        assert!(
            (c.theta - phi).cos().abs() < 1e-9,
            "{what}: cell {} not tangential: theta {}, azimuth {phi}",
            c.id,
            c.theta
        );
    }
}

/// No overlap deeper than 1e-9 d between a cell of `a` and one of `b`
/// (given by population index).
fn assert_no_overlap_between(app: &mut App, a: u16, b: u16, what: &str) {
    let world = app.world_mut();
    let pairs = overlapping_pairs(world, 1e-9);
    for (x, y, h) in pairs {
        let px = world.get::<Population>(x).unwrap().0;
        let py = world.get::<Population>(y).unwrap().0;
        assert!(
            !((px == a && py == b) || (px == b && py == a)),
            "{what}: cells of populations {px} and {py} overlap by {h}"
        );
    }
}

/// No two cells of population `p` touch at all.
fn assert_no_contact_within(app: &mut App, p: u16, what: &str) {
    let world = app.world_mut();
    let pairs = overlapping_pairs(world, 0.0);
    for (x, y, h) in pairs {
        let px = world.get::<Population>(x).unwrap().0;
        let py = world.get::<Population>(y).unwrap().0;
        assert!(
            !(px == p && py == p),
            "{what}: two cells of population {p} overlap by {h}"
        );
    }
}

// ---------------------------------------------------------------- 1

#[test]
fn every_shipped_scenario_builds_and_steps() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios");
    let mut seen = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().and_then(|e| e.to_str()) != Some("ron") {
            continue;
        }
        let mut s = load(&path);
        assert_eq!(s.base_dir, Path::new(dir), "{}", path.display());
        let mut app = app(&mut s);
        let before = cells(&mut app).len();
        assert!(
            (8..=400).contains(&before),
            "{}: {before} cells",
            path.display()
        );
        step(&mut app, 5);
        let world = app.world_mut();
        assert_eq!(world.resource::<SimFailure>().0, None, "{}", path.display());
        assert_eq!(world.resource::<colony::growth::SimClock>().step, 5);
        assert!(cells(&mut app).len() >= before);
        seen.push(path.file_name().unwrap().to_string_lossy().into_owned());
    }
    seen.sort();
    for must in [
        "annulus.ron",
        "annulus_inverted.ron",
        "droplet.ron",
        "smoke.ron",
        "tracer_ring.ron",
    ] {
        assert!(seen.iter().any(|s| s == must), "{must} not in {seen:?}");
    }
}

/// The paper's droplet steps with the method and tolerance README's
/// "Choosing a stepper" checked against Euler's ensembles, and
/// `--stepper euler` gives back the paper's own method at the authors' step
/// (what the file's comment and README promise).
#[test]
fn the_droplet_and_the_tracer_ring_step_with_adaptive_rkc1_and_euler_is_one_flag_away() {
    use colony::run::Overrides;
    use colony::scenario::StepperSpec;
    let s = load(&scenario_file("droplet.ron"));
    assert!(
        matches!(
            s.settings.stepper,
            StepperSpec::AdaptiveRkc1 { tolerance, dt, .. } if tolerance == 1e-2 && dt == 0.005
        ),
        "{:?}",
        s.settings.stepper
    );
    // `--stepper euler` on a file.
    let paper = |file: &str| {
        let mut s = load(&scenario_file(file));
        Overrides {
            stepper: Some("euler".into()),
            ..Overrides::default()
        }
        .apply(&mut s)
        .unwrap();
        s.settings.stepper
    };
    assert_eq!(paper("droplet.ron"), StepperSpec::Euler { dt: 0.005 });
    // Another adaptive method takes its own default tolerance, not the
    // file's 1e-2 (which is adaptive-rkc1's); a tolerance alone keeps the
    // file's method.
    let with = |stepper: Option<&str>, tolerance: Option<f64>| {
        let mut s = load(&scenario_file("droplet.ron"));
        Overrides {
            stepper: stepper.map(Into::into),
            tolerance,
            ..Overrides::default()
        }
        .apply(&mut s)
        .unwrap();
        s.settings.stepper
    };
    assert_eq!(with(Some("adaptive-heun"), None).tolerance(), Some(1e-6));
    assert_eq!(with(Some("adaptive-rkc"), None).tolerance(), Some(1e-5));
    assert_eq!(with(Some("adaptive-rkc1"), None).tolerance(), Some(1e-2));
    let looser = with(None, Some(3e-2));
    assert_eq!(
        (looser.name(), looser.tolerance()),
        ("adaptive-rkc1", Some(3e-2))
    );
    // The tracer ring steps with adaptive-rkc1 too, at 1e-4 and with the
    // error norm per population (README, "adaptive-rkc1 in the other
    // scenarios"); `--stepper euler` gives back the paper's method there
    // as well.
    let ring = load(&scenario_file("tracer_ring.ron"));
    assert!(
        matches!(
            ring.settings.stepper,
            StepperSpec::AdaptiveRkc1 { tolerance, dt, error_norm, .. }
                if tolerance == 1e-4
                    && dt == 0.005
                    && error_norm == colony::integrate::ErrorNorm::PopulationRms
        ),
        "{:?}",
        ring.settings.stepper
    );
    assert_eq!(paper("tracer_ring.ron"), StepperSpec::Euler { dt: 0.005 });
    // Every other scenario file of the paper's figures names no stepper:
    // the paper's Euler.
    for file in [
        "annulus.ron",
        "annulus_inverted.ron",
        "equal_elongation.ron",
    ] {
        let s = load(&scenario_file(file));
        assert_eq!(
            s.settings.stepper,
            StepperSpec::Euler { dt: 0.005 },
            "{file}"
        );
    }
}

// ---------------------------------------------------------------- 2

#[test]
fn tracer_ring_is_a_passive_tangential_ring_at_the_papers_radius() {
    let mut s = load(&scenario_file("tracer_ring.ron"));
    let mut app = app(&mut s);
    let all = cells(&mut app);
    // Populations: A (index 0, aspect 4), P (index 1, aspect 6, passive).
    let (droplet, tracers): (Vec<_>, Vec<_>) = all.iter().cloned().partition(|c| c.pop == 0);
    assert_eq!(droplet.len(), 50);
    assert!(
        droplet.iter().all(|c| c.rate.is_some()),
        "droplet cells grow"
    );
    assert!(droplet.iter().all(|c| c.len == 2.0), "droplet cells at L/2");
    assert!(tracers.iter().all(|c| c.pop == 1));
    assert!(
        tracers.iter().all(|c| c.rate.is_none()),
        "tracers have no GrowthRate"
    );
    assert!(tracers.iter().all(|c| c.len == 6.0), "tracer length 6 d");
    let radius = 3.0 * (50.0 * 1.0 * 4.0 / PI).sqrt();
    let n = ring_capacity(radius, 6.0, 1.0);
    assert!(n >= 20, "capacity {n}");
    assert_eq!(tracers.len(), n);
    // Centred on the droplet's mean centre.
    let centre = mean(tracers.iter().map(|c| c.pos));
    let dc = mean(droplet.iter().map(|c| c.pos));
    assert!(
        (centre - dc).length() < 1e-9,
        "ring centre {centre} vs droplet {dc}"
    );
    assert_tangential_ring(&tracers, centre, radius, "tracer ring");
    assert_no_overlap_between(&mut app, 0, 1, "tracer ring");
    assert_no_contact_within(&mut app, 1, "tracer ring");
    // The contact check is live: the relaxed droplet's cells do touch.
    let world = app.world_mut();
    let touching = overlapping_pairs(world, 0.0)
        .iter()
        .filter(|(a, b, _)| {
            world.get::<Population>(*a).unwrap().0 == 0
                && world.get::<Population>(*b).unwrap().0 == 0
        })
        .count();
    assert!(touching > 10, "{touching} touching droplet pairs");
    // The tracers are end to end: neighbours on the ring nearly touch (the
    // ring holds as many as fit, so the gaps sum to less than one rod).
    let gap_total = 2.0 * PI * radius - 6.0 * n as f64;
    assert!((0.0..6.0).contains(&gap_total), "{gap_total}");
}

// ---------------------------------------------------------------- 3

const TRACER_POPS: &str = r#"populations: [(name: "A", aspect_ratio: 4), (name: "P", aspect_ratio: 6, passive: true)], stop: (cells: 10000)"#;
const AB_POPS: &str = r#"populations: [(name: "A", aspect_ratio: 2), (name: "B", aspect_ratio: 10)], stop: (cells: 25000)"#;

fn cells_of(text: &str) -> Vec<Cell> {
    cells(&mut app(&mut scenario(text)))
}

#[test]
fn droplet_plus_tracer_ring_is_the_tracer_scenario() {
    let file = cells(&mut app(&mut load(&scenario_file("tracer_ring.ron"))));
    assert!(file.len() > 50);
    let written = cells_of(&format!(
        r#"({TRACER_POPS}, plugins: [droplet(counts: {{"A": 50}}), tracer_ring(population: "P")])"#
    ));
    assert_same_cells(&written, &file, "droplet + tracer_ring(population: P)");
    // tracer_ring's default population is the first passive one, and a
    // `ring` of a passive population is the same ring.
    let default_pop = cells_of(&format!(
        r#"({TRACER_POPS}, plugins: [droplet(counts: {{"A": 50}}), tracer_ring()])"#
    ));
    assert_same_cells(&default_pop, &file, "droplet + tracer_ring()");
    let plain_ring = cells_of(&format!(
        r#"({TRACER_POPS}, plugins: [droplet(counts: {{"A": 50}}), ring(population: "P")])"#
    ));
    assert_same_cells(&plain_ring, &file, "droplet + ring(population: P)");
    // The seed matters (the check is live).
    let other_seed = cells_of(&format!(
        r#"(seed: 2, {TRACER_POPS}, plugins: [droplet(counts: {{"A": 50}}), tracer_ring(population: "P")])"#
    ));
    assert_ne!(other_seed, file);
}

#[test]
fn annulus_is_a_droplet_then_a_ring_centred_on_the_origin() {
    let annulus = cells_of(&format!(
        r#"({AB_POPS}, plugins: [annulus(inner: "A", outer: "B", inner_count: 50)])"#
    ));
    assert_eq!(
        annulus.len(),
        50 + annulus.iter().filter(|c| c.pop == 1).count()
    );
    // The annulus centres droplet and ring on its `centre` (the origin).
    let explicit = cells_of(&format!(
        r#"({AB_POPS}, plugins: [droplet(counts: {{"A": 50}}), ring(population: "B", centre: (0, 0))])"#
    ));
    assert_same_cells(&explicit, &annulus, "droplet + ring(centre: (0, 0))");
}

#[test]
fn overlapping_plugins_are_refused_naming_both() {
    // A ring of radius 3 inside a 50-cell droplet of radius √(50·2/π) ≈ 5.6.
    let m = build_error(&format!(
        r#"({TRACER_POPS}, plugins: [droplet(counts: {{"A": 50}}), ring(population: "A", radius: 3)])"#
    ));
    assert!(
        m.contains("plugins[0] (droplet) and plugins[1] (ring)"),
        "{m}"
    );
    assert!(m.contains("overlap"), "{m}");
    assert!(m.starts_with("test.ron: "), "{m}");
}

#[test]
fn too_small_a_ring_is_refused() {
    // Rods of B (aspect 10, length 5 d) on a circle of radius 1.5.
    let m = build_error(&format!(
        r#"({AB_POPS}, plugins: [droplet(counts: {{"A": 50}}), ring(population: "B", radius: 1.5)])"#
    ));
    assert!(m.contains("plugins[1] (ring)"), "{m}");
    assert!(m.contains("too small"), "{m}");
    // More rods than fit on the default circle.
    let r = 3.0 * (50.0 * 2.0 / PI).sqrt();
    let fit = ring_capacity(r, 5.0, 1.0);
    let m = build_error(&format!(
        r#"({AB_POPS}, plugins: [droplet(counts: {{"A": 50}}), ring(population: "B", count: {})])"#,
        fit + 1
    ));
    assert!(m.contains("too small"), "{m}");
    assert!(m.contains(&format!("at most {fit} fit")), "{m}");
    // Exactly as many as fit is fine.
    let ok = cells_of(&format!(
        r#"({AB_POPS}, plugins: [droplet(counts: {{"A": 50}}), ring(population: "B", count: {fit})])"#
    ));
    assert_eq!(ok.iter().filter(|c| c.pop == 1).count(), fit);
}

#[test]
fn tracers_must_be_passive() {
    let e = parse(&format!(
        r#"({TRACER_POPS}, plugins: [droplet(counts: {{"A": 50}}), tracer_ring(population: "A")])"#
    ))
    .err()
    .expect("a growing tracer population must be refused");
    assert!(e.0.contains("plugins[1] (tracer_ring)"), "{e}");
    assert!(e.0.contains("tracers must be a passive population"), "{e}");
    // No passive population at all: the default has nothing to pick.
    let e = parse(&format!(
        r#"({AB_POPS}, plugins: [droplet(counts: {{"A": 50}}), tracer_ring()])"#
    ))
    .err()
    .expect("no passive population");
    assert!(e.0.contains("no passive population"), "{e}");
}

// ---------------------------------------------------------------- 4

fn check_annulus(file: &str, inner: u16, a_inner: f64, outer_len: f64) {
    let mut s = load(&scenario_file(file));
    let mut app = app(&mut s);
    let all = cells(&mut app);
    let (inside, ring): (Vec<_>, Vec<_>) = all.iter().cloned().partition(|c| c.pop == inner);
    assert_eq!(inside.len(), 50, "{file}");
    let radius = 3.0 * (50.0 * a_inner / PI).sqrt();
    assert_eq!(ring.len(), ring_capacity(radius, outer_len, 1.0), "{file}");
    assert!(ring.len() >= 3);
    assert_tangential_ring(&ring, DVec2::ZERO, radius, file);
    assert!(
        all.iter().all(|c| c.rate.is_some()),
        "{file}: every cell grows"
    );
    assert!(
        ring.iter().all(|c| c.len == outer_len),
        "{file}: ring at L/2"
    );
    assert!(
        inside.iter().all(|c| c.len == a_inner / 2.0),
        "{file}: droplet at L/2"
    );
    assert_no_overlap_between(&mut app, 0, 1, file);
    assert_no_contact_within(&mut app, 1 - inner, file);
}

#[test]
fn annulus_short_inside_long() {
    // 50 A (aspect 2) inside a ring of B at 3·√(50·2/π) ≈ 16.9, rods 5 d.
    check_annulus("annulus.ron", 0, 2.0, 5.0);
}

#[test]
fn annulus_long_inside_short() {
    // 50 B (aspect 10) inside a ring of A at 3·√(50·10/π) ≈ 37.8, rods 1 d.
    check_annulus("annulus_inverted.ron", 1, 10.0, 1.0);
}

// ---------------------------------------------------------------- 5

#[test]
fn growing_colony_pushes_the_tracers_out() {
    let mut s = scenario(
        r#"(
            populations: [(name: "A", aspect_ratio: 4), (name: "P", aspect_ratio: 6, passive: true)],
            physics: (division_time: 50),
            stepper: Euler(dt: 0.02),
            stop: (cells: 100000),
            plugins: [droplet(counts: {"A": 30}), tracer_ring(radius: 12)],
        )"#,
    );
    let mut app = app(&mut s);
    let start = cells(&mut app);
    let tracers0: Vec<_> = start.iter().filter(|c| c.pop == 1).cloned().collect();
    assert_eq!(tracers0.len(), ring_capacity(12.0, 6.0, 1.0));
    let centre0 = mean(start.iter().filter(|c| c.pop == 0).map(|c| c.pos));
    let d0 = tracers0
        .iter()
        .map(|c| (c.pos - centre0).length())
        .sum::<f64>()
        / tracers0.len() as f64;
    assert!(rel(d0, 12.0) < 1e-9, "{d0}");
    // Grow until the growing cells number ≥ 200 (6.7× the start; measured:
    // 8,750 steps, the tracers' mean distance then 14.65 d). While the
    // colony is still small (≤ 45 cells, ~2,000 steps) the ring has not moved.
    let mean_distance = |v: &[Cell]| {
        let centre = mean(v.iter().filter(|c| c.pop == 0).map(|c| c.pos));
        let t: Vec<_> = v.iter().filter(|c| c.pop == 1).collect();
        t.iter().map(|c| (c.pos - centre).length()).sum::<f64>() / t.len() as f64
    };
    let mut steps = 0;
    let mut checked_early = false;
    let now = loop {
        step(&mut app, 250);
        steps += 250;
        let now = cells(&mut app);
        let growing = now.iter().filter(|c| c.pop == 0).count();
        if growing >= 200 {
            break now;
        }
        if growing <= 45 && growing > 30 {
            let d = mean_distance(&now);
            assert!(
                (d - d0).abs() < 0.05,
                "ring moved before the colony reached it: {d}"
            );
            checked_early = true;
        }
        assert!(steps < 20_000, "colony did not grow: {growing} cells");
    };
    assert!(checked_early, "never sampled the small colony");
    let tracers: Vec<_> = now.iter().filter(|c| c.pop == 1).cloned().collect();
    let ids = |v: &[Cell]| v.iter().map(|c| c.id).collect::<Vec<_>>();
    assert_eq!(
        ids(&tracers),
        ids(&tracers0),
        "tracers neither divide nor vanish"
    );
    assert!(
        tracers.iter().all(|c| c.len == 6.0),
        "tracer lengths stay 6"
    );
    assert!(
        tracers.iter().all(|c| c.rate.is_none()),
        "tracers never get a rate"
    );
    let centre = mean(now.iter().filter(|c| c.pop == 0).map(|c| c.pos));
    let d = tracers
        .iter()
        .map(|c| (c.pos - centre).length())
        .sum::<f64>()
        / tracers.len() as f64;
    eprintln!(
        "tracer ring: mean distance {d0:.3} -> {d:.3} after {steps} steps ({} growing cells)",
        now.len() - tracers.len()
    );
    assert!(
        d > d0 + 1.5,
        "tracers were not pushed 1.5 d out: {d0} -> {d}"
    );
}

// ---------------------------------------------------------------- 6

const FOUNDER_POPS: &str = r#"populations: [(name: "A", aspect_ratio: 2), (name: "B", aspect_ratio: 10)], physics: (division_time: 50), stepper: Euler(dt: 0.02)"#;

#[test]
fn single_founder_places_one_newborn() {
    let mut s = scenario(&format!(
        r#"({FOUNDER_POPS}, plugins: [single_founder(population: "B", position: (3.5, -2.25), angle: 0.7)])"#
    ));
    let mut app = app(&mut s);
    let c = cells(&mut app);
    assert_eq!(c.len(), 1);
    let c0 = &c[0];
    assert_eq!(c0.pop, 1);
    assert_eq!(c0.len, 5.0);
    assert_eq!(c0.pos, DVec2::new(3.5, -2.25));
    assert_eq!(c0.theta, 0.7);
    assert_eq!(c0.parent, None);
    assert_eq!(c0.id, CellId::root_id(0));
    let g = c0.rate.expect("a founder grows");
    // g ∈ [ḡ/2, 3ḡ/2] with ḡ = L/(2T) = 10/100.
    assert!((0.05..=0.15).contains(&g), "{g}");
    // It divides within 2T / (1 − …): T/u ≤ 2T = 5000 steps.
    let mut steps = 0;
    while cells(&mut app).len() < 2 {
        step(&mut app, 100);
        steps += 100;
        assert!(steps <= 5100, "no division after {steps} steps");
    }
    let c = cells(&mut app);
    assert_eq!(c.len(), 2);
    assert!(c.iter().all(|d| d.parent == Some(c0.id) && d.pop == 1));

    // Defaults: the first growing population, at the origin, angle 0, L/2;
    // an explicit length is kept.
    let c = cells_of(&format!("({FOUNDER_POPS}, plugins: [single_founder()])"));
    assert_eq!(c.len(), 1);
    assert_eq!(
        (c[0].pop, c[0].len, c[0].pos, c[0].theta),
        (0, 1.0, DVec2::ZERO, 0.0)
    );
    let c = cells_of(&format!(
        r#"({FOUNDER_POPS}, plugins: [single_founder(population: "B", length: 7.5)])"#
    ));
    assert_eq!(c[0].len, 7.5);
    // A passive founder is refused.
    let e = parse(
        r#"(populations: [(name: "A", aspect_ratio: 2), (name: "P", aspect_ratio: 6, passive: true)], plugins: [single_founder(population: "P")])"#,
    )
    .err()
    .expect("a passive founder");
    assert!(
        e.0.contains("plugins[0] (single_founder)") && e.0.contains("passive"),
        "{e}"
    );
}

// ---------------------------------------------------------------- 7

/// A snapshot's rows by id: (parent, population, x, y, theta, length, growth_rate).
type Row = (Option<u64>, String, f64, f64, f64, f64, Option<f64>);

fn read_snapshot(path: &Path) -> BTreeMap<u64, Row> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let header = lines.next().unwrap_or_default();
    assert!(
        header.starts_with("id,parent,population,x,y,theta,length,growth_rate"),
        "{header}"
    );
    let f = |s: &str| -> f64 { s.parse().unwrap_or_else(|_| panic!("{s:?}")) };
    let opt = |s: &str| (!s.is_empty()).then(|| f(s));
    let mut rows = BTreeMap::new();
    for l in lines {
        let v: Vec<&str> = l.split(',').collect();
        assert_eq!(v.len(), header.split(',').count(), "{l}");
        let parent = (!v[1].is_empty()).then(|| v[1].parse().unwrap());
        let row = (
            parent,
            v[2].to_string(),
            f(v[3]),
            f(v[4]),
            f(v[5]),
            f(v[6]),
            opt(v[7]),
        );
        assert!(
            rows.insert(v[0].parse().unwrap(), row).is_none(),
            "duplicate id"
        );
    }
    rows
}

fn run_colony(args: &[&std::ffi::OsStr]) {
    let o = Command::new(BIN)
        .args(args)
        .current_dir(ROOT)
        .output()
        .expect("starting colony");
    assert_eq!(
        o.status.code(),
        Some(0),
        "colony {args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn restart_from_the_last_snapshot_keeps_every_cell() {
    let tmp = tempfile::tempdir().unwrap();
    let first = tmp.path().join("first");
    run_colony(&[
        "--scenario".as_ref(),
        "scenarios/smoke.ron".as_ref(),
        "--out".as_ref(),
        first.as_os_str(),
        "-q".as_ref(),
    ]);
    let (last, name) = std::fs::read_dir(first.join("snapshots"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter_map(|n| {
            let k: u64 = n
                .strip_prefix("frame_")?
                .strip_suffix(".csv")?
                .parse()
                .ok()?;
            Some((k, n))
        })
        .max()
        .expect("no snapshot");
    assert!(last > 0, "only frame 0");
    let snap = first.join("snapshots").join(&name);
    let expected = read_snapshot(&snap);
    // The smoke run grew and divided: the lineage is not trivial.
    assert!(expected.len() > 8, "{} cells", expected.len());
    assert!(expected.values().any(|r| r.0.is_some()));

    let head = r#"populations: [(name: "A", aspect_ratio: 2), (name: "B", aspect_ratio: 5)],
    stepper: Euler(dt: 0.05),
    physics: (division_time: 100),
    stop: (cells: 100000, time: 3.0),
    output: (frame_interval: 0.25, snapshot_interval: 1.0)"#;
    let restart = tmp.path().join("restart.ron");
    std::fs::write(
        &restart,
        format!(
            "({head}, plugins: [cells_from_file(path: {:?})])",
            snap.display().to_string()
        ),
    )
    .unwrap();
    let second = tmp.path().join("second");
    run_colony(&[
        "--scenario".as_ref(),
        restart.as_os_str(),
        "--out".as_ref(),
        second.as_os_str(),
        "-q".as_ref(),
        "--until-time".as_ref(),
        "0.001".as_ref(),
    ]);
    let got = read_snapshot(&second.join("snapshots/frame_00000.csv"));
    assert_eq!(got, expected);

    // A relative path is relative to the scenario file's folder (not the
    // working directory, the package root here).
    let sub = tmp.path().join("sub");
    std::fs::create_dir(&sub).unwrap();
    let relative = sub.join("relative.ron");
    std::fs::write(
        &relative,
        format!("({head}, plugins: [cells_from_file(path: \"../first/snapshots/{name}\")])"),
    )
    .unwrap();
    let mut s = load(&relative);
    let mut app = app(&mut s);
    let world_cells = cells(&mut app);
    let names = ["A", "B"];
    let from_world: BTreeMap<u64, Row> = world_cells
        .iter()
        .map(|c| {
            (
                c.id,
                (
                    c.parent,
                    names[c.pop as usize].to_string(),
                    c.pos.x,
                    c.pos.y,
                    c.theta,
                    c.len,
                    c.rate,
                ),
            )
        })
        .collect();
    assert_eq!(from_world, expected);
    // A later plugin's fresh ids start above the file's roots.
    let with_founder = sub.join("founder.ron");
    std::fs::write(
        &with_founder,
        format!(
            "({head}, plugins: [cells_from_file(path: \"../first/snapshots/{name}\"), single_founder(position: (500, 500))])"
        ),
    )
    .unwrap();
    let c = cells(&mut app_of(&with_founder));
    assert_eq!(c.len(), expected.len() + 1);
    let max_root = expected.keys().map(|id| id >> 40).max().unwrap();
    let founder = c
        .iter()
        .find(|c| c.pos == DVec2::new(500.0, 500.0))
        .unwrap();
    assert_eq!(founder.id, CellId::root_id(max_root));
}

fn app_of(path: &Path) -> App {
    app(&mut load(path))
}

// ---------------------------------------------------------------- 8

/// `csv` read by `cells_from_file` (written to a temp file) in a scenario
/// of populations A (aspect ratio 2) and B (5) with `extra` fields and the
/// plugin's own `settings`: the resolved scenario's error, if any.
fn resolve_file(csv: &str, extra: &str, settings: &str) -> Result<(), String> {
    let tmp = tempfile::tempdir().unwrap();
    std::fs::write(tmp.path().join("cells.csv"), csv).unwrap();
    std::fs::write(
        tmp.path().join("s.ron"),
        format!(
            r#"(populations: [(name: "A", aspect_ratio: 2), (name: "B", aspect_ratio: 5)], {extra} plugins: [cells_from_file(path: "cells.csv"{settings})])"#
        ),
    )
    .unwrap();
    let mut s =
        Scenario::load(&tmp.path().join("s.ron"), &colony::plugins::registry()).map_err(|e| e.0)?;
    s.resolve().map_err(|e| e.0)
}

/// The error of a scenario reading `csv` (written to a temp file).
fn file_error(csv: &str) -> String {
    match resolve_file(csv, "", "") {
        Ok(()) => panic!("expected an error for\n{csv}"),
        Err(e) => e,
    }
}

const HEADER: &str = "id,parent,population,x,y,theta,length,growth_rate";

#[test]
fn cells_from_file_accepts_a_good_file() {
    // The same machinery as the failing cases below, with a good file.
    let tmp = tempfile::tempdir().unwrap();
    std::fs::write(
        tmp.path().join("cells.csv"),
        format!("{HEADER}\n1099511627777,,A,0,0,0.5,1.5,0.001\n2199023255553,,B,10,0,0,3,\n"),
    )
    .unwrap();
    std::fs::write(
        tmp.path().join("s.ron"),
        r#"(populations: [(name: "A", aspect_ratio: 2), (name: "B", aspect_ratio: 5)], plugins: [cells_from_file(path: "cells.csv")])"#,
    )
    .unwrap();
    let c = cells(&mut app_of(&tmp.path().join("s.ron")));
    assert_eq!(c.len(), 2);
    assert_eq!(
        c[0],
        Cell {
            id: 1099511627777,
            parent: None,
            pop: 0,
            pos: DVec2::ZERO,
            theta: 0.5,
            len: 1.5,
            rate: Some(0.001),
        }
    );
    // An empty growth_rate is drawn from [ḡ/2, 3ḡ/2], ḡ = 5/(2·10⁴).
    let g = c[1].rate.unwrap();
    assert!((1.25e-4..=3.75e-4).contains(&g), "{g}");
    assert_eq!(
        (c[1].pop, c[1].pos, c[1].len),
        (1, DVec2::new(10.0, 0.0), 3.0)
    );
}

#[test]
fn cells_from_file_takes_overlaps_up_to_the_runs_guard() {
    // Two disks (l = d) whose centres are `gap` apart overlap by 1 − gap.
    let pair =
        |gap: f64| format!("{HEADER}\n1099511627777,,A,0,0,0,1,\n2199023255553,,A,{gap},0,0,1,\n");
    // A 25,000-cell droplet at the paper's step overlaps by ~0.18 d: a
    // restart from its snapshot needs no setting.
    resolve_file(&pair(0.82), "", "").expect("an overlap of 0.18 d is under the default guard");
    // Deeper than the guard's 0.5 d: refused, naming the limit and its source.
    let m = resolve_file(&pair(0.4), "", "").unwrap_err();
    assert!(m.contains("lines 2 and 3 overlap by 0.600 d"), "{m}");
    // The lines are the file's, whatever stands between the rows.
    let apart = format!(
        "{HEADER}\n1099511627777,,A,0,0,0,1,\n\n3298534883329,,A,30,0,0,1,\n2199023255553,,A,0.4,0,0,1,\n"
    );
    let m = resolve_file(&apart, "", "").unwrap_err();
    assert!(m.contains("lines 2 and 5 overlap by 0.600 d"), "{m}");
    assert!(
        m.contains("max_overlap = 0.5 d (by default the scenario's guard.max_overlap)"),
        "{m}"
    );
    // The limit follows the scenario's guard…
    let m = resolve_file(&pair(0.82), "guard: (max_overlap: 0.1),", "").unwrap_err();
    assert!(
        m.contains("more than max_overlap = 0.1 d (by default the scenario's guard"),
        "{m}"
    );
    resolve_file(&pair(0.4), "guard: (max_overlap: 0.7),", "").expect("under a 0.7 d guard");
    // …unless the plugin sets its own.
    resolve_file(
        &pair(0.82),
        "guard: (max_overlap: 0.1),",
        ", max_overlap: 0.2",
    )
    .expect("under the plugin's own 0.2 d");
    let m = resolve_file(&pair(0.82), "", ", max_overlap: 0.1").unwrap_err();
    assert!(m.ends_with("more than max_overlap = 0.1 d"), "{m}");
    let m = resolve_file(&pair(0.82), "", ", max_overlap: -1").unwrap_err();
    assert!(
        m.contains("max_overlap must be a finite number ≥ 0 (got -1)"),
        "{m}"
    );
}

#[test]
fn cells_from_file_refuses_bad_files() {
    // Missing column: named, with what the file has.
    let m = file_error("id,parent,population,x,y,length,growth_rate\n1099511627777,,A,0,0,1,\n");
    assert!(m.contains("missing column `theta`"), "{m}");
    assert!(m.contains("plugins[0] (cells_from_file)"), "{m}");
    // A bad number: line (header is line 1) and column.
    let m = file_error(&format!(
        "{HEADER}\n1099511627777,,A,0,0,0,1,\n2199023255553,,A,5,0,0,1,\n3298534883329,,A,abc,0,0,1,\n"
    ));
    assert!(m.contains("cells.csv:4: column `x`"), "{m}");
    assert!(m.contains("\"abc\" is not a number"), "{m}");
    // NaN (which Rust parses) and infinities are rejected.
    let m = file_error(&format!("{HEADER}\n1099511627777,,A,0,NaN,0,1,\n"));
    assert!(
        m.contains("cells.csv:2: column `y`") && m.contains("NaN is not finite"),
        "{m}"
    );
    let m = file_error(&format!("{HEADER}\n1099511627777,,A,0,0,inf,1,\n"));
    assert!(
        m.contains("column `theta`") && m.contains("not finite"),
        "{m}"
    );
    // Unknown population.
    let m = file_error(&format!("{HEADER}\n1099511627777,,Z,0,0,0,1,\n"));
    assert!(m.contains("cells.csv:2: population \"Z\""), "{m}");
    assert!(m.contains("[\"A\", \"B\"]"), "{m}");
    // Two identical cells under different ids overlap by a whole width.
    let m = file_error(&format!(
        "{HEADER}\n1099511627777,,A,-20,0,0,1,\n2199023255553,,B,0,0,0.3,4,\n3298534883329,,B,0,0,0.3,4,\n"
    ));
    assert!(m.contains("overlap"), "{m}");
    assert!(
        m.contains("lines 3 and 4") || m.contains("lines 4 and 3"),
        "{m}"
    );
    // The same id twice.
    let m = file_error(&format!(
        "{HEADER}\n1099511627777,,A,0,0,0,1,\n1099511627777,,A,10,0,0,1,\n"
    ));
    assert!(
        m.contains("cells.csv:3: id 1099511627777 appears twice"),
        "{m}"
    );
    // A non-positive length, a negative rate.
    let m = file_error(&format!("{HEADER}\n1099511627777,,A,0,0,0,0,\n"));
    assert!(m.contains("column `length`"), "{m}");
    let m = file_error(&format!("{HEADER}\n1099511627777,,A,0,0,0,1,-0.5\n"));
    assert!(m.contains("column `growth_rate`"), "{m}");
    let m = file_error(&format!(
        "{HEADER}\n1099511627777,,A,0,0,0,1,\n2199023255553,,A,5,0,0,1,fast\n"
    ));
    assert!(
        m.contains("cells.csv:3: column `growth_rate`: \"fast\" is not a number"),
        "{m}"
    );
    // Ids that are not ids: refused when kept, ignored when not.
    let labels = format!("{HEADER}\ncell-1,,A,0,0,0,1,\ncell-2,cell-1,A,5,0,0,1,\n");
    let m = file_error(&labels);
    assert!(
        m.contains("cells.csv:2: column `id`: \"cell-1\" is not a cell id"),
        "{m}"
    );
    resolve_file(&labels, "", ", keep_ids: false").expect("ids are ignored");
    // No cells.
    let m = file_error(&format!("{HEADER}\n"));
    assert!(m.contains("zero cells"), "{m}");

    // A missing file: the path is named.
    let tmp = tempfile::tempdir().unwrap();
    let missing = tmp.path().join("nowhere").join("cells.csv");
    let e = parse(&format!(
        "(plugins: [cells_from_file(path: {:?})])",
        missing.display().to_string()
    ))
    .err()
    .expect("a missing file");
    assert!(e.0.contains(&missing.display().to_string()), "{e}");
    assert!(e.0.contains("cannot read"), "{e}");
}
