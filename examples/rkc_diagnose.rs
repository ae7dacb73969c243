//! Why does fixed-step RKC trip the step guard? A diagnostic, not part of
//! the simulator (BENCHMARKS.md, "Why fixed-step RKC trips the guard"):
//!
//! ```sh
//! cargo run --release --features diagnose --example rkc_diagnose -- MODE SCENARIO [DT] [TOL] [NORM] [RHO]
//! ```
//!
//! - `first SCENARIO [DT]`: analyse the first step of the scenario's colony
//!   (a `cells_from_file` restart): the Gershgorin bound against the
//!   spectral radius from a long power iteration, the stage count, the
//!   cell that moves most in one RKC step, that step with more stages, the
//!   stages of that cell and its contacts, and a forward-Euler reference
//!   over the same interval.
//! - `relax SCENARIO [DT]`: relax the colony with Euler at 0.005, printing
//!   the distribution of the cells' speeds, then take fixed RKC steps.
//! - `history SCENARIO [DT]`: run fixed-step RKC until the guard trips (or
//!   the scenario's stop) and print the last steps' largest moves; the
//!   failing step is analysed as in `first`.
//! - `adaptive SCENARIO 0 TOL [rms|max] [power|gersh]`: run adaptive RKC to
//!   the scenario's stop and summarise its steps: sizes, stages, which cell
//!   had the largest error and whether it touches a near-parallel partner.
#![allow(clippy::needless_range_loop, clippy::type_complexity)]

use colony::engine::SimStep;
use colony::growth::SimFailure;
use colony::integrate::{
    ActiveStepper, Dynamics, Rkc, StepError, StepReport, Stepper, rkc_stability_interval, slopes,
};
use colony::mechanics::{ContactLaw, for_each_contact};
use colony::neighbours::{CellState, NeighbourGrid};
use colony::scenario::Scenario;
use glam::DVec2;
use std::sync::{Arc, Mutex};

type Slopes = Vec<(DVec2, f64)>;

fn slopes_at(dynamics: &mut Dynamics<'_>, y: &CellState) -> Result<Slopes, StepError> {
    let friction = dynamics.physics.friction;
    let f = dynamics.forces_at(y)?;
    let mut out = Vec::new();
    slopes(y, f, friction, &mut out);
    Ok(out)
}

/// Weights of the inner product in which the Jacobian is self-adjoint
/// (inverse mobilities over ζ): `l` for translation, `l³/12` for rotation.
fn weights(y: &CellState) -> Vec<(f64, f64)> {
    y.len.iter().map(|&l| (l, l * l * l / 12.0)).collect()
}

fn wnorm(v: &[(DVec2, f64)], w: &[(f64, f64)]) -> f64 {
    v.iter()
        .zip(w)
        .map(|(&(p, t), &(wp, wt))| wp * p.length_squared() + wt * t * t)
        .sum::<f64>()
        .sqrt()
}

fn pseudo_random(n: usize, seed: u64) -> Slopes {
    let mut z = seed;
    let mut next = || {
        z = colony::growth::mix64(z.wrapping_add(0x9E37_79B9_7F4A_7C15));
        (z >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    (0..n)
        .map(|_| (DVec2::new(next(), next()), next()))
        .collect()
}

/// Power iteration on the Jacobian of the slopes at `y` (finite
/// differences, `f0` the slopes at `y`), `iters` iterations from `v`
/// (returned updated). Returns |Jv|/|v| after each iteration.
fn power(
    dynamics: &mut Dynamics<'_>,
    y: &CellState,
    f0: &[(DVec2, f64)],
    v: &mut Slopes,
    iters: usize,
) -> Result<Vec<f64>, StepError> {
    let w = weights(y);
    let mut history = Vec::new();
    let mut probe = y.clone();
    for _ in 0..iters {
        // Scale v so that its largest rod-point move is 1e-7 d.
        let big = v
            .iter()
            .zip(&y.len)
            .map(|(&(p, t), &l)| p.length() + 0.5 * t.abs() * l)
            .fold(0.0, f64::max);
        let eps = 1e-7 / big;
        assert!(eps.is_finite() && eps > 0.0, "big = {big}");
        for i in 0..y.len() {
            probe.pos[i] = y.pos[i] + eps * v[i].0;
            probe.theta[i] = y.theta[i] + eps * v[i].1;
        }
        let f1 = slopes_at(dynamics, &probe)?;
        let jv: Slopes = f1
            .iter()
            .zip(f0)
            .map(|(a, b)| ((a.0 - b.0) / eps, (a.1 - b.1) / eps))
            .collect();
        let (nj, nv) = (wnorm(&jv, &w), wnorm(v, &w));
        history.push(nj / nv);
        *v = jv.iter().map(|&(p, t)| (p / nj, t / nj)).collect();
    }
    Ok(history)
}

fn row_bounds(y: &CellState, law: &ContactLaw, f0: f64, friction: f64) -> Vec<f64> {
    let mut grid = NeighbourGrid::default();
    grid.rebuild(y, law.width).unwrap();
    let mut k = vec![0.0; y.len()];
    for_each_contact(&grid, law, |a, b, c| {
        let kc = 1.5 * f0 * (law.width * c.overlap).sqrt();
        k[a] += kc;
        k[b] += kc;
    });
    k.iter()
        .zip(&y.len)
        .map(|(k, l)| 8.0 * k / (friction * l))
        .collect()
}

fn contacts_of(y: &CellState, law: &ContactLaw, i: usize) -> Vec<(usize, f64)> {
    let mut grid = NeighbourGrid::default();
    grid.rebuild(y, law.width).unwrap();
    let mut out = Vec::new();
    for_each_contact(&grid, law, |a, b, c| {
        if a == i {
            out.push((b, c.overlap));
        } else if b == i {
            out.push((a, c.overlap));
        }
    });
    out
}

/// Per partner: overlap, contact point on i's axis as a fraction of its
/// half-axis, and the relative angle (degrees, mod 180, in (-90, 90]).
fn contact_details(y: &CellState, law: &ContactLaw, i: usize, partners: &[usize]) -> String {
    use colony::neighbours::Rod;
    let ri = Rod::new(y.pos[i], y.theta[i], y.len[i], law.width);
    let mut out = String::new();
    for &j in partners {
        let rj = Rod::new(y.pos[j], y.theta[j], y.len[j], law.width);
        let cp = colony::geometry::closest_points_segments(ri.c, ri.u, ri.h, rj.c, rj.u, rj.h);
        let h = law.width - (cp.on_a - cp.on_b).length();
        let mut rel = (y.theta[j] - y.theta[i]).to_degrees() % 180.0;
        if rel > 90.0 {
            rel -= 180.0
        }
        if rel <= -90.0 {
            rel += 180.0
        }
        out += &format!(
            " [{j}: h {h:.4}, s/h_i {:+.2}, s_j/h_j {:+.2}, angle {rel:+.2}°]",
            cp.s_a / ri.h,
            cp.s_b / rj.h
        );
    }
    out
}

fn moves(a: &CellState, b: &CellState) -> Vec<f64> {
    (0..a.len())
        .map(|i| (b.pos[i] - a.pos[i]).length() + 0.5 * (b.theta[i] - a.theta[i]).abs() * a.len[i])
        .collect()
}

fn argmax(v: &[f64]) -> (usize, f64) {
    v.iter()
        .copied()
        .enumerate()
        .fold((0, f64::MIN), |m, (i, x)| if x > m.1 { (i, x) } else { m })
}

/// The RKC2 recursion of [`colony::integrate::RkcStages::advance`], printing
/// cell `i`'s stage states (centre move, angle change, its contacts' overlaps).
fn trace_stages(
    y0: &CellState,
    f0: &[(DVec2, f64)],
    dynamics: &mut Dynamics<'_>,
    h: f64,
    s: usize,
    i: usize,
) -> Result<(), StepError> {
    let law = *dynamics.law;
    let eps = 2.0 / 13.0;
    let w0 = 1.0 + eps / (s * s) as f64;
    let (mut t, mut t1, mut t2) = (vec![1.0, w0], vec![0.0, 1.0], vec![0.0, 0.0]);
    for j in 2..=s {
        t.push(2.0 * w0 * t[j - 1] - t[j - 2]);
        t1.push(2.0 * t[j - 1] + 2.0 * w0 * t1[j - 1] - t1[j - 2]);
        t2.push(4.0 * t1[j - 1] + 2.0 * w0 * t2[j - 1] - t2[j - 2]);
    }
    let w1 = t1[s] / t2[s];
    let b: Vec<f64> = (0..=s)
        .map(|j| {
            let j = j.max(2);
            t2[j] / (t1[j] * t1[j])
        })
        .collect();
    let a = |j: usize| 1.0 - b[j] * t[j];
    let n = y0.len();
    let mut prev2 = y0.clone();
    let mut prev = y0.clone();
    let mu1 = b[1] * w1;
    for k in 0..n {
        prev.pos[k] += mu1 * h * f0[k].0;
        prev.theta[k] += mu1 * h * f0[k].1;
    }
    // c_j = T'_s(w0) T''_j(w0) / (T''_s(w0) T'_j(w0)) ≈ j²/s²
    let partners: Vec<usize> = contacts_of(y0, &law, i).iter().map(|x| x.0).collect();
    let show = |j: usize, y: &CellState| {
        let c = contact_details(y, &law, i, &partners);
        let cj = if j < 2 {
            mu1
        } else {
            t1[s] * t2[j] / (t2[s] * t1[j])
        };
        println!(
            "    stage {j:>2} (c = {cj:.3}): Δr = {:.4}, Δθ l/2 = {:.4},{}",
            (y.pos[i] - y0.pos[i]).length(),
            (y.theta[i] - y0.theta[i]) * 0.5 * y0.len[i],
            c
        );
    };
    show(1, &prev);
    for j in 2..=s {
        let mu = 2.0 * b[j] * w0 / b[j - 1];
        let nu = -b[j] / b[j - 2];
        let mu_t = 2.0 * b[j] * w1 / b[j - 1];
        let gamma_t = -a(j - 1) * mu_t;
        let fj = slopes_at(dynamics, &prev)?;
        let c0 = 1.0 - mu - nu;
        let mut next = prev.clone();
        for k in 0..n {
            next.pos[k] = c0 * y0.pos[k]
                + mu * prev.pos[k]
                + nu * prev2.pos[k]
                + mu_t * h * fj[k].0
                + gamma_t * h * f0[k].0;
            next.theta[k] = c0 * y0.theta[k]
                + mu * prev.theta[k]
                + nu * prev2.theta[k]
                + mu_t * h * fj[k].1
                + gamma_t * h * f0[k].1;
        }
        prev2 = prev;
        prev = next;
        show(j, &prev);
    }
    Ok(())
}

/// Analyse one step from `y0` at `h` (the state the engine gives the stepper).
fn analyse(y0: &CellState, dynamics: &mut Dynamics<'_>, h: f64) -> Result<(), StepError> {
    let physics = dynamics.physics.clone();
    let law = *dynamics.law;
    let friction = physics.friction;
    let mut f0 = Vec::new();
    slopes(y0, dynamics.forces, friction, &mut f0);
    let n = y0.len();
    let rho_g = dynamics.stiffness_bound(y0)?;
    let s = Rkc::stages_for(h, rho_g);
    println!(
        "cells {n}, max overlap {:.4} d; Gershgorin bound ρ_G = {rho_g:.1}; h = {h}: h ρ_G = {:.1}, s = {s}, β(s) = {:.1}",
        dynamics.forces.max_overlap,
        h * rho_g,
        rkc_stability_interval(s)
    );
    let mut v = pseudo_random(n, 7);
    let hist = power(dynamics, y0, &f0, &mut v, 3000)?;
    for k in [1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 2000, 3000] {
        println!(
            "  power iteration {k:>4}: |Jv|/|v| = {:.2}  ({:.3} of ρ_G)",
            hist[k - 1],
            hist[k - 1] / rho_g
        );
    }
    let rho = hist.iter().copied().fold(0.0, f64::max);
    let w = weights(y0);
    let mut weight: Vec<(f64, usize)> = (0..n)
        .map(|i| {
            (
                (w[i].0 * v[i].0.length_squared() + w[i].1 * v[i].1 * v[i].1).sqrt(),
                i,
            )
        })
        .collect();
    weight.sort_by(|a, b| b.0.total_cmp(&a.0));
    let total: f64 = weight.iter().map(|x| x.0 * x.0).sum();
    let rows = row_bounds(y0, &law, physics.stiffness, friction);
    println!(
        "  spectral radius ρ ≈ {rho:.1} = {:.3} ρ_G; h ρ = {:.1} vs β(s) = {:.1}",
        rho / rho_g,
        h * rho,
        rkc_stability_interval(s)
    );
    println!("  dominant eigenvector: top cells (share of |v|², length, Gershgorin row):");
    for &(x, i) in weight.iter().take(5) {
        println!(
            "    cell {i}: {:.3}, l = {:.2}, row = {:.1}, pop {}",
            x * x / total,
            y0.len[i],
            rows[i],
            y0.pop[i]
        );
    }
    // The RKC step at several stage counts.
    let mut rkc = Rkc::new(h);
    let mut failed_cell = None;
    for mult in [1.0, 1.5, 2.0, 3.0] {
        let ss = ((s as f64) * mult).round() as usize;
        let mut y = y0.clone();
        let max_move = rkc.step_with_stages(&mut y, dynamics, h, ss)?;
        let m = moves(y0, &y);
        let (i, mi) = argmax(&m);
        let fc = *failed_cell.get_or_insert(i);
        println!(
            "  RKC s = {ss} (β = {:.0}): max move {max_move:.4} d at cell {i} ({mi:.4}); cell {fc} moved {:.4}",
            rkc_stability_interval(ss),
            m[fc]
        );
        if mult == 1.0 {
            let mut y1 = y.clone();
            let f1 = slopes_at(dynamics, &y1)?;
            let mut v1 = v.clone();
            let hist1 = power(dynamics, &y1, &f1, &mut v1, 500)?;
            let rho1 = hist1.iter().copied().fold(0.0, f64::max);
            println!(
                "    at the step's end: ρ_G = {:.1}, ρ ≈ {rho1:.1}",
                dynamics.stiffness_bound(&y1)?
            );
            y1.clone_from(y0);
        }
    }
    let i = failed_cell.unwrap();
    let c0 = contacts_of(y0, &law, i);
    println!(
        "  cell {i}: pop {}, l = {:.3}, growth {:.2e}, |v0| h = {:.5} d, |ω0| h l/2 = {:.5} d, Gershgorin row {:.1}, eigvec rank {}",
        y0.pop[i],
        y0.len[i],
        y0.rate[i],
        f0[i].0.length() * h,
        f0[i].1.abs() * h * 0.5 * y0.len[i],
        rows[i],
        weight.iter().position(|x| x.1 == i).unwrap()
    );
    println!("    contacts at start (partner, overlap): {c0:?}");
    let mut speed: Vec<(f64, usize)> = (0..n)
        .map(|k| (f0[k].0.length() + 0.5 * f0[k].1.abs() * y0.len[k], k))
        .collect();
    speed.sort_by(|a, b| b.0.total_cmp(&a.0));
    let median = speed[n / 2].0;
    println!(
        "  fastest cells at the start (|v| + |ω| l/2 in d per time unit; median {median:.2e}):"
    );
    for &(sp, k) in speed.iter().take(6) {
        println!(
            "    cell {k}: {sp:.4} (l = {:.2}, pop {}, contacts {})",
            y0.len[k],
            y0.pop[k],
            contacts_of(y0, &law, k).len()
        );
    }
    println!("  RKC stages of cell {i} at s = {s}:");
    trace_stages(y0, &f0, dynamics, h, s, i)?;
    // Forward Euler reference over the same interval.
    for dt in [0.005, 0.001] {
        let steps = (h / dt).round() as usize;
        let mut y = y0.clone();
        let mut biggest: f64 = 0.0;
        let mut path: Vec<f64> = Vec::new();
        for _ in 0..steps {
            let f = slopes_at(dynamics, &y)?;
            let before = y.clone();
            for k in 0..n {
                y.pos[k] += dt * f[k].0;
                y.theta[k] += dt * f[k].1;
                y.len[k] += dt * y.rate[k];
            }
            biggest = biggest.max(argmax(&moves(&before, &y)).1);
            path.push(moves(y0, &y)[i]);
            let k = path.len();
            if dt == 0.005 && (k <= 6 || k.is_multiple_of(40)) {
                let partners: Vec<usize> = contacts_of(y0, &law, i).iter().map(|x| x.0).collect();
                println!(
                    "    Euler t = {:.3}: Δθ l/2 = {:+.5},{}",
                    k as f64 * dt,
                    (y.theta[i] - y0.theta[i]) * 0.5 * y0.len[i],
                    contact_details(&y, &law, i, &partners[..1])
                );
            }
        }
        let m = moves(y0, &y);
        let (j, mj) = argmax(&m);
        println!(
            "  Euler dt {dt} over {h}: cell {i} moved {:.5} d (at h/4 {:.5}, h/2 {:.5}); largest move {mj:.5} d (cell {j}); largest per-substep move {biggest:.2e}",
            m[i],
            path[steps / 4 - 1],
            path[steps / 2 - 1]
        );
        let c1 = contacts_of(&y, &law, i);
        println!("    contacts at end: {c1:?}");
    }
    Ok(())
}

fn speeds(y: &CellState, f: &[(DVec2, f64)]) -> (f64, f64, f64) {
    let mut v: Vec<f64> = (0..y.len())
        .map(|k| f[k].0.length() + 0.5 * f[k].1.abs() * y.len[k])
        .collect();
    v.sort_by(f64::total_cmp);
    (v[v.len() / 2], v[v.len() * 99 / 100], v[v.len() - 1])
}

/// Relax the state with Euler at 0.005 for a while (printing the speed
/// distribution), then take fixed RKC steps from the relaxed state.
fn relax_then_rkc(y0: &CellState, dynamics: &mut Dynamics<'_>, h: f64) -> Result<(), StepError> {
    let n = y0.len();
    let mut y = y0.clone();
    let dt = 0.005;
    let f = slopes_at(dynamics, &y)?;
    let (m, p99, mx) = speeds(&y, &f);
    println!(
        "start: speed median {m:.2e}, 99th percentile {p99:.2e}, max {mx:.2e} d per time unit"
    );
    let mut t = 0.0;
    for target in [0.1, 0.5, 2.0, 10.0] {
        while t < target - 1e-9 {
            let f = slopes_at(dynamics, &y)?;
            for k in 0..n {
                y.pos[k] += dt * f[k].0;
                y.theta[k] += dt * f[k].1;
                y.len[k] += dt * y.rate[k];
            }
            t += dt;
        }
        let f = slopes_at(dynamics, &y)?;
        let (m, p99, mx) = speeds(&y, &f);
        println!(
            "Euler 0.005 after t = {t:.1}: speed median {m:.2e}, 99th percentile {p99:.2e}, max {mx:.2e}"
        );
    }
    // Euler reference over one more h from the relaxed state.
    let mut e = y.clone();
    for _ in 0..(h / dt).round() as usize {
        let f = slopes_at(dynamics, &e)?;
        for k in 0..n {
            e.pos[k] += dt * f[k].0;
            e.theta[k] += dt * f[k].1;
            e.len[k] += dt * e.rate[k];
        }
    }
    println!(
        "Euler over h = {h} from the relaxed state: largest move {:.5} d",
        argmax(&moves(&y, &e)).1
    );
    for step in 1..=60 {
        let before = y.clone();
        let f = slopes_at(dynamics, &y)?;
        let rho = dynamics.stiffness_bound(&y)?;
        let s = Rkc::stages_for(h, rho);
        // step_with_stages reads dynamics.forces: emulate with a fresh evaluation.
        let mut stages = colony::integrate::RkcStages::default();
        stages.y0.clone_from(&y);
        stages.f0 = f.clone();
        let mv = stages.advance(&mut y, dynamics, h, s)?;
        let f1 = slopes_at(dynamics, &y)?;
        let (m, p99, mx) = speeds(&y, &f1);
        let (i, _) = argmax(&moves(&before, &y));
        if step <= 10 || step % 5 == 0 || mv > 0.05 {
            println!(
                "RKC step {step:>2} (s = {s}): largest move {mv:.5} d (cell {i}, l {:.2}); after it speed median {m:.2e}, 99th {p99:.2e}, max {mx:.2e}",
                before.len[i]
            );
        }
    }
    Ok(())
}

/// Adaptive RKC, logging every accepted step.
struct AdaptiveProbe {
    inner: colony::integrate::AdaptiveRkc,
    t: f64,
    rows: Arc<Mutex<Vec<Row>>>,
}

type Row = (f64, f64, usize, u32, f64, usize, f64, f64, f64);

impl Stepper for AdaptiveProbe {
    fn name(&self) -> &'static str {
        "adaptive-rkc"
    }
    fn lands_on_events(&self) -> bool {
        true
    }
    fn step(
        &mut self,
        state: &mut CellState,
        dynamics: &mut Dynamics<'_>,
        max_dt: f64,
    ) -> Result<StepReport, StepError> {
        let y0 = state.clone();
        let law = *dynamics.law;
        let r = self.inner.step(state, dynamics, max_dt)?;
        let i = self.inner.last_error_cell;
        // The smallest relative angle of the worst cell to a contact partner.
        let mut grid = NeighbourGrid::default();
        grid.rebuild(&y0, law.width).unwrap();
        let mut min_angle: f64 = 90.0;
        for_each_contact(&grid, &law, |a, b, _| {
            if a == i || b == i {
                let j = if a == i { b } else { a };
                let mut rel = (y0.theta[j] - y0.theta[i]).to_degrees() % 180.0;
                if rel > 90.0 {
                    rel -= 180.0
                }
                if rel <= -90.0 {
                    rel += 180.0
                }
                min_angle = min_angle.min(rel.abs());
            }
        });
        self.rows.lock().unwrap().push((
            self.t,
            r.dt,
            self.inner.last_stages,
            r.rejected,
            self.inner.last_error,
            i,
            y0.len[i],
            min_angle,
            max_dt,
        ));
        self.t += r.dt;
        Ok(r)
    }
}

/// A stepper that records or analyses, wrapping fixed-step RKC.
struct Probe {
    mode: &'static str,
    rkc: Rkc,
    log: Arc<Mutex<Vec<String>>>,
    t: f64,
}

impl Stepper for Probe {
    fn name(&self) -> &'static str {
        "rkc"
    }
    fn step(
        &mut self,
        state: &mut CellState,
        dynamics: &mut Dynamics<'_>,
        max_dt: f64,
    ) -> Result<StepReport, StepError> {
        let h = self.rkc.dt;
        if self.mode == "relax" {
            relax_then_rkc(state, dynamics, h)?;
            return Err(StepError::new("analysed"));
        }
        if self.mode == "first" {
            analyse(state, dynamics, h)?;
            return Err(StepError::new("analysed"));
        }
        let y0 = state.clone();
        let report = self.rkc.step(state, dynamics, max_dt)?;
        let m = moves(&y0, state);
        let (i, mi) = argmax(&m);
        let line = format!(
            "t {:.1} n {} s {} rho_G {:.1} max_move {:.5} cell {} (l {:.2}, pop {}) overlap {:.4}",
            self.t,
            state.len(),
            self.rkc.last_stages,
            self.rkc.last_rho,
            mi,
            i,
            y0.len[i],
            y0.pop[i],
            dynamics.forces.max_overlap
        );
        self.t += h;
        let mut log = self.log.lock().unwrap();
        log.push(line);
        if mi > 0.1 {
            drop(log);
            // Re-run the failing step's analysis from its start.
            println!("=== the step that trips the guard, from its start ===");
            analyse(&y0, dynamics, h)?;
        }
        Ok(report)
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let mode = args.get(1).map(String::as_str).unwrap_or("first");
    let registry = colony::plugins::registry();
    let path = std::path::PathBuf::from(&args[2]);
    let mut scenario = Scenario::load(&path, &registry).expect("scenario");
    scenario.resolve().expect("resolve");
    let h: f64 = args.get(3).map_or(0.8, |s| s.parse().unwrap());
    let mut app = colony::run::build_app(&mut scenario, 1).expect("app");
    let log = Arc::new(Mutex::new(Vec::new()));
    if mode == "adaptive" {
        let tol: f64 = args.get(4).map_or(1e-2, |s| s.parse().unwrap());
        let mut app = colony::run::build_app(&mut scenario, 1).expect("app");
        let rows = Arc::new(Mutex::new(Vec::new()));
        app.world_mut()
            .insert_resource(ActiveStepper(Box::new(AdaptiveProbe {
                inner: {
                    let mut a = colony::integrate::AdaptiveRkc::new(tol, 0.005, 1e-9, 0.1);
                    if args.get(5).map(String::as_str) == Some("max") {
                        a.norm = colony::integrate::ErrorNorm::Max;
                    }
                    if args.get(6).map(String::as_str) == Some("gersh") {
                        a.estimate = colony::integrate::SpectralEstimate::Gershgorin;
                    }
                    a
                },
                t: 0.0,
                rows: rows.clone(),
            })));
        let t_end = scenario.settings.stop.time.unwrap() * scenario.settings.physics.division_time;
        let mut steps = 0;
        loop {
            let world = app.world_mut();
            world.run_schedule(SimStep);
            steps += 1;
            let t = world.resource::<colony::growth::SimClock>().t;
            if let Some(e) = world.resource::<SimFailure>().0.clone() {
                println!("failed: {e}");
                break;
            }
            if t >= t_end * (1.0 - 1e-12) {
                break;
            }
        }
        let rows = rows.lock().unwrap();
        println!("steps {steps}");
        let n = rows.len() as f64;
        let truncated = rows.iter().filter(|r| r.1 >= r.8 * 0.999999).count();
        let parallel = rows.iter().filter(|r| r.7 < 1.0).count();
        let rej: u32 = rows.iter().map(|r| r.3).sum();
        let mut dts: Vec<f64> = rows.iter().map(|r| r.1).collect();
        dts.sort_by(f64::total_cmp);
        let q = |p: f64| dts[((n - 1.0) * p) as usize];
        println!(
            "accepted {n}, rejected {rej}, truncated to an event {truncated}; dt quantiles 10% {:.3} 50% {:.3} 90% {:.3} max {:.3}; mean stages {:.1}",
            q(0.1),
            q(0.5),
            q(0.9),
            q(1.0),
            rows.iter().map(|r| r.2 as f64).sum::<f64>() / n
        );
        println!(
            "worst cell has a contact within 1 degree of parallel in {parallel} of {n} steps; short cells (l < 2.5) worst in {}",
            rows.iter().filter(|r| r.6 < 2.5).count()
        );
        for r in rows.iter().skip(rows.len().saturating_sub(15)) {
            println!(
                "  t {:.2} dt {:.4} s {} rej {} err {:.2} cell {} l {:.2} min angle {:.3}°",
                r.0, r.1, r.2, r.3, r.4, r.5, r.6, r.7
            );
        }
        return;
    }
    let mode: &'static str = match mode {
        "first" => "first",
        "relax" => "relax",
        _ => "history",
    };
    app.world_mut()
        .insert_resource(ActiveStepper(Box::new(Probe {
            mode,
            rkc: Rkc::new(h),
            log: log.clone(),
            t: 0.0,
        })));
    let t_end = scenario.settings.stop.time.unwrap_or(f64::INFINITY)
        * scenario.settings.physics.division_time;
    let mut steps = 0u64;
    loop {
        let world = app.world_mut();
        world.run_schedule(SimStep);
        steps += 1;
        if let Some(e) = world.resource::<SimFailure>().0.clone() {
            println!("stopped after {steps} steps: {e}");
            break;
        }
        if steps as f64 * h >= t_end {
            println!("reached the end after {steps} steps");
            break;
        }
    }
    let log = log.lock().unwrap();
    let k = log.len();
    for line in &log[k.saturating_sub(40)..] {
        println!("{line}");
    }
    // Summary of the history: steps whose largest move exceeded thresholds.
    for thr in [0.01, 0.03, 0.05, 0.1] {
        let c = log
            .iter()
            .filter(|l| {
                l.split("max_move ")
                    .nth(1)
                    .unwrap()
                    .split(' ')
                    .next()
                    .unwrap()
                    .parse::<f64>()
                    .unwrap()
                    > thr
            })
            .count();
        println!("steps with max move > {thr}: {c} of {k}");
    }
}
