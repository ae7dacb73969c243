//! The paper's measurements on hand-built configurations with known answers.
#![allow(clippy::needless_range_loop)] // cells are indexed across several parallel arrays

use bevy_ecs::entity::Entity;
use colony::correlation::{Correlation, correlation, correlation_on, correlation_sampled};
use colony::measure::{
    boundary_distances, cell_radial_order, colony_shape, contacts, local_heterozygosity,
    local_mean, means_by_population, periphery_fractions, radial_profile, tracer_depth,
};
use colony::mechanics::ContactLaw;
use colony::neighbours::{CellState, NeighbourGrid};
use colony::nematic::nematic_field;
use colony::periphery::{alpha_boundary, rod_tips};
use glam::DVec2;
use rand::{RngExt, SeedableRng};
use std::f64::consts::{FRAC_PI_2, PI, TAU};

fn state_of(cells: impl IntoIterator<Item = (DVec2, f64, f64, u16)>) -> CellState {
    let mut s = CellState::default();
    for (p, th, l, pop) in cells {
        s.push(Entity::PLACEHOLDER, p, th, l, 0.0, pop);
    }
    s
}

/// Centres of a hexagonal lattice of spacing `a` inside the disk of radius `r`.
fn hex_disk(r: f64, a: f64) -> Vec<DVec2> {
    let mut out = Vec::new();
    let rows = (r / (a * 0.75f64.sqrt())).ceil() as i64;
    for j in -rows..=rows {
        let y = j as f64 * a * 0.75f64.sqrt();
        let shift = if j.rem_euclid(2) == 1 { 0.5 * a } else { 0.0 };
        let cols = (r / a).ceil() as i64 + 1;
        for i in -cols..=cols {
            let p = DVec2::new(i as f64 * a + shift, y);
            if p.length() <= r {
                out.push(p);
            }
        }
    }
    out
}

fn contacts_of(s: &CellState) -> Vec<(u32, u32)> {
    let mut grid = NeighbourGrid::default();
    grid.rebuild(s, 1.0).unwrap();
    contacts(&grid, &ContactLaw::new(1.0, 100.0)).pairs
}

// ---------------------------------------------------------------- radial order

#[test]
fn radial_rods_give_one_and_tangential_rings_minus_one() {
    // Rods of length 3 along rays at radii 5, 9, 13, …; 24 rays.
    let mut radial = Vec::new();
    let mut tangential = Vec::new();
    for ring in 0..6 {
        let r = 5.0 + 4.0 * ring as f64;
        let n = (TAU * r / 1.2) as usize;
        for k in 0..24 {
            let phi = TAU * k as f64 / 24.0;
            radial.push((r * DVec2::from_angle(phi), phi, 3.0, 0));
        }
        for k in 0..n {
            let phi = TAU * k as f64 / n as f64;
            tangential.push((r * DVec2::from_angle(phi), phi + FRAC_PI_2, 1.0, 0));
        }
    }
    for (cells, expected) in [(radial, 1.0), (tangential, -1.0)] {
        let s = state_of(cells);
        let shape = colony_shape(&s, 1.0, 1);
        assert!(shape.centre.length() < 1e-9, "{:?}", shape.centre);
        let sr = cell_radial_order(&s.pos, &s.theta, shape.centre);
        for v in &sr {
            assert!((v - expected).abs() < 1e-9, "{v} vs {expected}");
        }
        // The local value (mean over the cell and its contacts) agrees.
        let local = local_mean(&sr, &contacts_of(&s));
        assert!(local.iter().all(|v| (v - expected).abs() < 1e-9));
        // So does every bin of the profile that holds cells.
        let profile = radial_profile(&s.pos, &sr, shape.centre, shape.radius, 10);
        assert!(profile.iter().any(|b| b.cells > 0));
        for b in profile.iter().filter(|b| b.cells > 0) {
            assert!((b.mean.unwrap() - expected).abs() < 1e-9);
        }
    }
}

#[test]
fn isotropic_rods_have_no_radial_order_within_the_error() {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
    let n = 20_000;
    let cells: Vec<_> = (0..n)
        .map(|_| {
            let r = 50.0 * rng.random::<f64>().sqrt();
            let phi = TAU * rng.random::<f64>();
            (r * DVec2::from_angle(phi), PI * rng.random::<f64>(), 2.0, 0)
        })
        .collect();
    let s = state_of(cells);
    let shape = colony_shape(&s, 1.0, 1);
    let sr = cell_radial_order(&s.pos, &s.theta, shape.centre);
    let mean = sr.iter().sum::<f64>() / n as f64;
    // cos 2(θ − φ) of a uniform angle has variance 1/2.
    let err = (0.5 / n as f64).sqrt();
    assert!(mean.abs() < 4.0 * err, "mean {mean}, error {err}");
    // And it is not trivially zero: a single cell's value spans [−1, 1].
    assert!(sr.iter().any(|&v| v > 0.9) && sr.iter().any(|&v| v < -0.9));
}

// ---------------------------------------------------------------- heterozygosity

/// Disks of diameter 1 on a hexagonal lattice of spacing 0.95 (each touches its six neighbours).
fn lattice_state(label: impl Fn(DVec2, usize) -> u16) -> CellState {
    state_of(
        hex_disk(20.0, 0.95)
            .into_iter()
            .enumerate()
            .map(|(k, p)| (p, 0.0, 1.0, label(p, k))),
    )
}

#[test]
fn two_half_disks_mix_only_at_their_interface() {
    // A below the row y = 0, B from it up: the interface runs along a lattice row.
    let s = lattice_state(|p, _| u16::from(p.y > -0.1));
    let pairs = contacts_of(&s);
    let h0 = local_heterozygosity(&s.pop, &pairs);
    let row = 0.95 * 0.75f64.sqrt();
    let mut interface_sum = 0.0;
    let mut interface_cells = 0;
    for (i, h) in h0.iter().enumerate() {
        let h = h.expect("every lattice cell has contacts");
        let y = s.pos[i].y;
        // The two rows next to the interface (y = −row and y = 0).
        let at_interface = (y + row).abs() < 0.01 || y.abs() < 0.01;
        if at_interface {
            interface_cells += 1;
            interface_sum += h;
            // Inside the disk a cell of those rows touches two of the other type out of six.
            if s.pos[i].length() < 18.0 {
                assert!((h - 1.0 / 3.0).abs() < 1e-12, "{h} at {:?}", s.pos[i]);
            }
        } else {
            assert_eq!(h, 0.0, "cell at {:?} is far from the interface", s.pos[i]);
        }
    }
    assert!(interface_cells > 60);
    let (mean, _) = means_by_population(&h0, &s.pop, 2);
    // The mean is the interface cells' share of the colony times their H0.
    let expected = interface_sum / s.len() as f64;
    assert!((mean.unwrap() - expected).abs() < 1e-12);
    assert!(mean.unwrap() < 0.05 && mean.unwrap() > 0.01);
}

#[test]
fn the_radius_rule_sees_the_neighbours_within_its_radius() {
    // On the 0.95 lattice the six touching neighbours are at 0.95 and the
    // next ones at 1.65: a radius of 1 finds exactly the contacts, 2 finds
    // the second shell too.
    use colony::measure::pairs_within;
    let s = lattice_state(|p, _| u16::from(p.y > -0.1));
    let mut by_contact: Vec<(u32, u32)> = contacts_of(&s)
        .into_iter()
        .map(|(i, j)| (i.min(j), i.max(j)))
        .collect();
    by_contact.sort_unstable();
    let within = pairs_within(&s.pos, 1.0);
    assert!(
        within == by_contact,
        "{} pairs within 1 d, {} contacts",
        within.len(),
        by_contact.len()
    );
    let wide = pairs_within(&s.pos, 2.0);
    assert!(wide.len() > 2 * by_contact.len());
    // Wider neighbourhoods see more of the other half near the interface.
    let h_wide = local_heterozygosity(&s.pop, &wide);
    let h_contact = local_heterozygosity(&s.pop, &by_contact);
    let mean = |h: &[Option<f64>]| means_by_population(h, &s.pop, 2).0.unwrap();
    assert!(mean(&h_wide) > mean(&h_contact));
}

#[test]
fn alternating_rows_mix_highly() {
    // Rows alternate A, B: a cell's four neighbours in the rows above and below are of the other type.
    let row = 0.95 * 0.75f64.sqrt();
    let s = lattice_state(|p, _| ((p.y / row).round() as i64).rem_euclid(2) as u16);
    let h0 = local_heterozygosity(&s.pop, &contacts_of(&s));
    for (i, h) in h0.iter().enumerate() {
        if s.pos[i].length() < 18.0 {
            assert!((h.unwrap() - 2.0 / 3.0).abs() < 1e-12);
        }
    }
    let (mean, by_pop) = means_by_population(&h0, &s.pop, 2);
    assert!(mean.unwrap() > 0.6, "{mean:?}");
    assert!(by_pop.iter().all(|h| h.unwrap() > 0.6));
}

// ---------------------------------------------------------------- periphery

/// Short rods (length 1.5, random angles) on a hexagonal lattice in a disk of radius 40,
/// minus the cells `remove` picks.
fn rod_disk(remove: impl Fn(DVec2) -> bool) -> CellState {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(3);
    state_of(
        hex_disk(40.0, 1.2)
            .into_iter()
            .filter(|&p| !remove(p))
            .map(|p| (p, PI * rng.random::<f64>(), 1.5, u16::from(p.x > 0.0)))
            .collect::<Vec<_>>(),
    )
}

#[test]
fn peripheral_cells_of_a_dense_disk_are_those_near_the_rim() {
    let s = rod_disk(|_| false);
    let tips = rod_tips(&s.pos, &s.theta, &s.len);
    let b = alpha_boundary(&tips, 7.69);
    assert_eq!((b.pieces, b.holes), (1, 0));
    // Every boundary vertex lies on the rim.
    assert!(
        b.vertices.iter().all(|v| v.length() > 39.0),
        "an inner vertex"
    );
    let rim = tips.iter().map(|t| t.length()).fold(0.0, f64::max);
    let dist = boundary_distances(&s, &b, 1.0);
    let w = 5.0;
    let (mut agree, mut undecided) = (0, 0);
    for i in 0..s.len() {
        // The direct rule: distance of the rod's axis points to the rim circle.
        let (sn, c) = s.theta[i].sin_cos();
        let half = 0.25 * DVec2::new(c, sn);
        let to_circle = rim - (s.pos[i] + half).length().max((s.pos[i] - half).length());
        // Vertex spacing on the rim is about a cell width: allow one d around w.
        if (to_circle - w).abs() < 1.0 {
            undecided += 1;
            continue;
        }
        assert_eq!(
            dist[i] <= w,
            to_circle <= w,
            "cell at {:?}: {} from the vertices, {} from the circle",
            s.pos[i],
            dist[i],
            to_circle
        );
        agree += 1;
    }
    assert!(agree > 5 * undecided, "{agree} decided, {undecided} not");
    // The fractions: the disk is split evenly between A (x ≤ 0) and B.
    let (n, fractions) = periphery_fractions(&dist, &s.pop, 2, w);
    assert!(n > 500);
    assert!((fractions[0].unwrap() - 0.5).abs() < 0.03, "{fractions:?}");
    assert!((fractions[0].unwrap() + fractions[1].unwrap() - 1.0).abs() < 1e-12);
}

#[test]
fn a_notch_stays_in_the_boundary_for_a_small_alpha_radius() {
    // A slot 8 d wide from the centre to the rim along +x.
    let s = rod_disk(|p| p.x > 0.0 && p.y.abs() < 4.0);
    let tips = rod_tips(&s.pos, &s.theta, &s.len);
    let deep = |b: &colony::periphery::Boundary| {
        b.vertices
            .iter()
            .filter(|v| v.x > 0.0 && v.x < 20.0 && v.y.abs() < 6.0)
            .count()
    };
    // r_α = 3 d: the slot (half-width 4 d minus the rods' reach) is not bridged.
    let small = alpha_boundary(&tips, 3.0);
    assert!(deep(&small) > 10, "the notch is lost");
    // The slot's bottom cells, 1–2 d from it, are peripheral.
    let dist = boundary_distances(&s, &small, 1.0);
    for i in 0..s.len() {
        if s.pos[i].x > 0.0 && s.pos[i].x < 15.0 && s.pos[i].y.abs() < 6.0 {
            assert!(dist[i] <= 5.0, "{:?} at {}", s.pos[i], dist[i]);
        }
    }
    // A huge r_α is the convex hull: the slot is bridged.
    let hull = alpha_boundary(&tips, 1e6);
    assert_eq!(deep(&hull), 0);
    assert!(hull.vertices.iter().all(|v| v.length() > 35.0));
}

#[test]
fn holes_and_loose_pieces_do_not_count_as_the_outer_boundary() {
    // A hole of radius 10 at the centre.
    let s = rod_disk(|p| p.length() < 10.0);
    let tips = rod_tips(&s.pos, &s.theta, &s.len);
    let b = alpha_boundary(&tips, 3.0);
    assert_eq!(b.pieces, 1);
    assert_eq!(b.holes, 1);
    assert!(b.vertices.iter().all(|v| v.length() > 35.0));
    let dist = boundary_distances(&s, &b, 1.0);
    for i in 0..s.len() {
        if s.pos[i].length() < 20.0 {
            assert!(dist[i] > 15.0, "cell by the hole counted peripheral");
        }
    }
    // A second, smaller colony far away: the boundary is the larger one's.
    let mut two = rod_disk(|p| p.length() > 20.0);
    for p in hex_disk(8.0, 1.2) {
        two.push(
            Entity::PLACEHOLDER,
            p + DVec2::new(100.0, 0.0),
            0.0,
            1.5,
            0.0,
            0,
        );
    }
    let tips = rod_tips(&two.pos, &two.theta, &two.len);
    let b = alpha_boundary(&tips, 7.69);
    assert_eq!(b.pieces, 2);
    assert!(b.vertices.iter().all(|v| v.length() < 22.0));
}

#[test]
fn tracer_depth_is_the_boundary_radius_minus_the_tracers_radius() {
    // Tracers (population 1) on a ring of radius 20 inside a disk of radius 40.
    let mut s = rod_disk(|p| (p.length() - 20.0).abs() < 1.0);
    for k in 0..60 {
        let phi = TAU * k as f64 / 60.0;
        s.push(
            Entity::PLACEHOLDER,
            20.0 * DVec2::from_angle(phi),
            phi + FRAC_PI_2,
            1.5,
            0.0,
            2,
        );
    }
    let tips = rod_tips(&s.pos, &s.theta, &s.len);
    let b = alpha_boundary(&tips, 7.69);
    let rc = b.mean_radius(DVec2::ZERO).unwrap();
    assert!(rc > 39.5 && rc < 41.0, "{rc}");
    let depth = tracer_depth(&s.pos, |i| s.pop[i] == 2, DVec2::ZERO, &b).unwrap();
    assert!((depth - (rc - 20.0)).abs() < 1e-9, "{depth}");
    // Without tracers there is no depth.
    assert_eq!(tracer_depth(&s.pos, |_| false, DVec2::ZERO, &b), None);
}

// ---------------------------------------------------------------- nematic order

#[test]
fn an_aligned_field_has_order_one() {
    let pts = hex_disk(20.0, 1.0);
    let theta = vec![0.3; pts.len()];
    let f = nematic_field(&pts, &theta, 3.0, 1.5, 3);
    assert!(f.order.iter().flatten().count() > 300);
    for (s, psi) in f.order.iter().zip(&f.director) {
        if let Some(s) = s {
            assert!((s - 1.0).abs() < 1e-12);
            assert!((psi - 0.3).abs() < 1e-12);
        }
    }
    assert!((f.mean_order().unwrap() - 1.0).abs() < 1e-12);
    assert!(f.defects().is_empty());
    // Isotropic random orientations: low order.
    let mut rng = rand_pcg::Pcg64::seed_from_u64(1);
    let random: Vec<f64> = pts.iter().map(|_| PI * rng.random::<f64>()).collect();
    let f = nematic_field(&pts, &random, 3.0, 1.5, 3);
    assert!(f.mean_order().unwrap() < 0.3, "{:?}", f.mean_order());
}

#[test]
fn a_plus_and_minus_half_pair_is_found_where_it_was_built() {
    // θ = ½ arg(r − a) − ½ arg(r − b): +1/2 at a, −1/2 at b.
    let (a, b) = (DVec2::new(-8.3, 0.4), DVec2::new(8.6, -0.3));
    let mut pts = Vec::new();
    for j in -60..=60 {
        for i in -60..=60 {
            pts.push(DVec2::new(i as f64, j as f64) * 0.4);
        }
    }
    let theta: Vec<f64> = pts
        .iter()
        .map(|&p| {
            let (u, v) = (p - a, p - b);
            0.5 * u.y.atan2(u.x) - 0.5 * v.y.atan2(v.x)
        })
        .collect();
    let f = nematic_field(&pts, &theta, 1.0, 1.0, 3);
    let defects = f.defects();
    assert_eq!(defects.len(), 2, "{defects:?}");
    let plus = defects.iter().find(|d| d.charge == 0.5).expect("a +1/2");
    let minus = defects.iter().find(|d| d.charge == -0.5).expect("a −1/2");
    // Each lies in the grid plaquette around its core (spacing 1).
    assert!((plus.pos - a).abs().max_element() < 1.0, "{:?}", plus.pos);
    assert!((minus.pos - b).abs().max_element() < 1.0, "{:?}", minus.pos);
    // Order drops at the cores.
    let near = |p: DVec2| {
        let k = ((p - f.origin) / f.spacing).round();
        f.order[k.x as usize + f.nx * k.y as usize].unwrap()
    };
    assert!(near(a) < 0.7 && near(DVec2::new(0.0, 8.0)) > 0.9);
}

// ---------------------------------------------------------------- correlation

#[test]
fn correlation_counts_are_the_same_on_any_number_of_threads() {
    // Enough cells for the pool (4,096) and for an odd number of row blocks.
    let mut rng = rand_pcg::Pcg64::seed_from_u64(8);
    let pts: Vec<DVec2> = (0..5_000)
        .map(|_| DVec2::new(rng.random::<f64>(), rng.random::<f64>()) * 80.0)
        .collect();
    let pop: Vec<u16> = (0..pts.len()).map(|_| rng.random_range(0..2u16)).collect();
    let (radius, bins) = (50.0, 50);
    let mut expected = Correlation::empty(bins);
    for i in 0..pts.len() {
        for j in i + 1..pts.len() {
            let r = (pts[j] - pts[i]).length();
            if r < radius {
                let k = ((r * bins as f64 / radius) as usize).min(bins - 1);
                expected.pairs[k] += 1;
                expected.same[k] += u64::from(pop[i] == pop[j]);
            }
        }
    }
    assert_eq!(correlation(&pts, &pop, radius, bins), expected);
    for threads in [2, 3] {
        let pool = colony::parallel::Team::new(threads);
        let c = correlation_on(&pts, &pop, radius, bins, Some(&pool));
        assert_eq!(c, expected, "{threads} threads");
    }
}

/// Pairs drawn at random give the same counts on any number of threads,
/// from the seed alone; as many draws as pairs count every pair once.
#[test]
fn sampled_correlation_is_the_same_on_any_number_of_threads() {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(9);
    let pts: Vec<DVec2> = (0..5_000)
        .map(|_| DVec2::new(rng.random::<f64>(), rng.random::<f64>()) * 80.0)
        .collect();
    let pop: Vec<u16> = (0..pts.len()).map(|_| rng.random_range(0..2u16)).collect();
    let (radius, bins, draws) = (50.0, 50, 300_000);
    let serial = correlation_sampled(&pts, &pop, radius, bins, draws, 7, None);
    let counted: u64 = serial.pairs.iter().sum();
    assert!(
        counted > draws / 2 && counted <= draws,
        "{counted} of {draws}"
    );
    for threads in [2, 3] {
        let pool = colony::parallel::Team::new(threads);
        let c = correlation_sampled(&pts, &pop, radius, bins, draws, 7, Some(&pool));
        assert_eq!(c, serial, "{threads} threads");
    }
    assert_ne!(
        correlation_sampled(&pts, &pop, radius, bins, draws, 8, None),
        serial
    );
    // Distinct cells only: 50 cells 2 apart, so no pair is in the first
    // bin (`r < 2`), and every draw counts.
    let line: Vec<DVec2> = (0..50).map(|k| DVec2::new(2.0 * k as f64, 0.0)).collect();
    let c = correlation_sampled(&line, &[0; 50], 200.0, 100, 1_000, 3, None);
    assert_eq!((c.pairs[0], c.pairs.iter().sum::<u64>()), (0, 1_000));
    let all = correlation(&pts, &pop, radius, bins);
    let every = 5_000 * 4_999 / 2;
    assert_eq!(
        correlation_sampled(&pts, &pop, radius, bins, every, 7, None),
        all
    );
}

/// Drawn pairs estimate `C(r/R)` within their standard error: stripes of
/// the two populations 6 units wide, so that `C` decays over the first
/// bins and turns negative; the deviations from the exact count, in
/// standard errors, spread as the error says, and the correlation length
/// comes back.
#[test]
fn sampled_correlation_estimates_the_exact_one_within_its_standard_error() {
    let mut rng = rand_pcg::Pcg64::seed_from_u64(10);
    let pts: Vec<DVec2> = (0..8_000)
        .map(|_| {
            let (r, a) = (40.0 * rng.random::<f64>().sqrt(), TAU * rng.random::<f64>());
            DVec2::new(r * a.cos(), r * a.sin())
        })
        .collect();
    let pop: Vec<u16> = pts
        .iter()
        .map(|p| u16::from((p.x / 6.0).floor().rem_euclid(2.0) == 1.0))
        .collect();
    let exact = correlation(&pts, &pop, 40.0, 50);
    assert!(exact.value(0).unwrap() > 0.5 && exact.value(8).unwrap() < 0.0);
    let mut z2 = Vec::new();
    for seed in 0..4 {
        let sampled = correlation_sampled(&pts, &pop, 40.0, 50, 2_000_000, seed, None);
        for k in 0..50 {
            let (a, b, se) = (exact.value(k), sampled.value(k), sampled.sampling_stderr(k));
            if let (Some(a), Some(b), Some(se)) = (a, b, se) {
                let z = (b - a) / se;
                assert!(
                    z.abs() < 4.5,
                    "seed {seed}, bin {k}: {b} against {a} ± {se}"
                );
                z2.push(z * z);
            }
        }
        let (a, b) = (
            exact.length(0.0, 0.1).unwrap(),
            sampled.length(0.0, 0.1).unwrap(),
        );
        assert!((a - b).abs() < 0.05 * a, "lambda {a} exact, {b} sampled");
    }
    let rms = (z2.iter().sum::<f64>() / z2.len() as f64).sqrt();
    assert!(
        (0.7..1.3).contains(&rms),
        "deviations of {rms} standard errors"
    );
}

#[test]
fn correlation_of_known_configurations() {
    let pts = hex_disk(20.0, 1.0);
    // One population: C = 1 in every bin with pairs; no decay to fit.
    let same = correlation(&pts, &vec![0; pts.len()], 20.0, 50);
    for k in 0..50 {
        if same.pairs[k] > 0 {
            assert_eq!(same.value(k), Some(1.0));
        }
    }
    assert_eq!(same.length(0.1, 0.3), None);
    // Every pair closer than R is counted once, in the bin of its distance
    // (random points: no pair sits exactly on a bin edge).
    let mut rng = rand_pcg::Pcg64::seed_from_u64(5);
    let cloud: Vec<DVec2> = (0..500)
        .map(|_| DVec2::new(rng.random::<f64>(), rng.random::<f64>()) * 30.0)
        .collect();
    let mut expected = vec![0u64; 50];
    for i in 0..cloud.len() {
        for j in i + 1..cloud.len() {
            let r = (cloud[i] - cloud[j]).length();
            if r < 20.0 {
                expected[(r / 20.0 * 50.0) as usize] += 1;
            }
        }
    }
    let counted = correlation(&cloud, &vec![0; cloud.len()], 20.0, 50);
    assert_eq!(counted.pairs, expected);
    assert!(expected.iter().sum::<u64>() < 500 * 499 / 2);
    // Two halves: correlated at short range, anti-correlated across the colony.
    let halves: Vec<u16> = pts.iter().map(|p| u16::from(p.x > 0.0)).collect();
    let c = correlation(&pts, &halves, 20.0, 50);
    let first = (0..50).find(|&k| c.pairs[k] > 0).unwrap();
    assert!(c.value(first).unwrap() > 0.9, "{:?}", c.value(first));
    assert!(c.value(49).unwrap() < 0.0, "{:?}", c.value(49));
    // An exact exponential C = e^{−r/0.2} gives back λ = 0.2.
    let bins = 50;
    let pairs = vec![1u64 << 40; bins];
    let same: Vec<u64> = (0..bins)
        .map(|k| {
            let c = (-(k as f64 + 0.5) / bins as f64 / 0.2).exp();
            ((1.0 + c) / 2.0 * (1u64 << 40) as f64).round() as u64
        })
        .collect();
    let exp = Correlation { pairs, same };
    assert!((exp.length(0.1, 0.3).unwrap() - 0.2).abs() < 1e-6);
}
