//! Segment–segment closest points in double precision for 2D rod-shaped bacteria.
//!
//! A rod axis is a segment given by its centre `c`, unit direction `u` and
//! half-length `h >= 0`; the segment is `{ c + s u : s in [-h, h] }`, and
//! `h == 0` is a single point (its `u` is then ignored and may even be zero).
//!
//! * Non-parallel segments get the exact closest pair (Ericson, *Real-Time
//!   Collision Detection*, 5.1.9: clamp one parameter, recompute and clamp the
//!   other, and re-clamp the first if the second was clamped). In 2D the
//!   unconstrained optimum is the line intersection, computed with a single
//!   division by `cross(ua, ub)`.
//! * Parallel and anti-parallel segments (`|cross(ua, ub)| < PARALLEL_EPS`)
//!   take the middle of the overlap of their projections (no spurious torque
//!   for rods lying side by side), or the nearest endpoints when the
//!   projections are disjoint.
//!
//! The routine allocates nothing, never panics and involves no randomness.

use glam::DVec2;

/// Closest points between two segments, each given as centre `c`, unit direction `u` and half-length `h >= 0` (h == 0: a point).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClosestPoints {
    /// Point on segment A (in world coordinates).
    pub on_a: DVec2,
    /// Point on segment B.
    pub on_b: DVec2,
    /// Signed position of `on_a` along A's axis relative to A's centre, in [-ha, ha].
    pub s_a: f64,
    /// Same for B, in [-hb, hb].
    pub s_b: f64,
}

/// Relative tolerance below which |cross(ua, ub)| counts as parallel.
///
/// For unit directions `cross(ua, ub)` is the sine of the angle between them,
/// so this is already relative to the direction magnitudes. Treating such a
/// pair as parallel moves the distance by at most about
/// `PARALLEL_EPS * (ha + hb)`.
pub const PARALLEL_EPS: f64 = 1e-9;

/// Clamps `x` to `[-h, h]` without the panics of `f64::clamp` (e.g. for `h < 0`).
#[inline(always)]
fn clamp_sym(x: f64, h: f64) -> f64 {
    if x > h {
        h
    } else if x < -h {
        -h
    } else {
        x
    }
}

/// The closest points' positions `(s_a, s_b)` along two axes that are not
/// parallel, from `ub × r` (`r = ca − cb`), `cross = ua × ub`, `c = ua · r`,
/// `f = ub · r` and `cos = ua · ub`: the non-parallel branch of
/// [`closest_points_segments`], shared with the vector kernel
/// ([`crate::contact_batch`]) so that both compute it alike.
#[inline(always)]
pub(crate) fn skew_params(
    ub_cross_r: f64,
    cross: f64,
    c: f64,
    f: f64,
    cos: f64,
    ha: f64,
    hb: f64,
) -> (f64, f64) {
    let s = clamp_sym(ub_cross_r / cross, ha);
    let t_free = f + s * cos;
    let t = clamp_sym(t_free, hb);
    if t == t_free {
        (s, t)
    } else {
        (clamp_sym(t * cos - c, ha), t)
    }
}

/// Closest points between segment A (`ca`, `ua`, `ha`) and segment B (`cb`, `ub`, `hb`); see [`ClosestPoints`].
#[inline]
pub fn closest_points_segments(
    ca: DVec2,
    ua: DVec2,
    ha: f64,
    cb: DVec2,
    ub: DVec2,
    hb: f64,
) -> ClosestPoints {
    let r = ca - cb;
    let d = ua.dot(ub); // cos of the angle between the axes
    let c = ua.dot(r); // -(B's centre on A's axis)
    let f = ub.dot(r); // A's centre on B's axis
    let cross = ua.perp_dot(ub);

    let (s_a, s_b) = if cross.abs() < PARALLEL_EPS {
        // Parallel / anti-parallel / collinear (also any pair with a zero
        // direction). On A's axis, A is [-ha, ha] and B is [-c - hb, -c + hb];
        // on B's axis, B is [-hb, hb] and A is [f - ha, f + ha]. The middle of
        // the overlap [lo, hi] is the answer; when the projections are
        // disjoint (lo > hi) that middle lies beyond the end of the segment
        // facing the other one, so clamping yields the nearest endpoint. The
        // two formulas are mirror images, so swapping A and B swaps the result
        // exactly.
        let lo_a = (-ha).max(-c - hb);
        let hi_a = ha.min(-c + hb);
        let lo_b = (-hb).max(f - ha);
        let hi_b = hb.min(f + ha);
        (
            clamp_sym(0.5 * (lo_a + hi_a), ha),
            clamp_sym(0.5 * (lo_b + hi_b), hb),
        )
    } else {
        // Line intersection ca + s ua = cb + t ub gives s = cross(ub, r) / cross;
        // clamp it, take the best t for that s, and if t had to be clamped take
        // the best (clamped) s for that t. |cross| >= PARALLEL_EPS, so the
        // division is finite; h == 0 collapses the clamps to 0.
        skew_params(ub.perp_dot(r), cross, c, f, d, ha, hb)
    };

    ClosestPoints {
        on_a: ca + s_a * ua,
        on_b: cb + s_b * ub,
        s_a,
        s_b,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    fn dir(angle: f64) -> DVec2 {
        DVec2::new(angle.cos(), angle.sin())
    }

    /// Exact distance from `q` to segment [p0, p1] (independent of the routine).
    fn point_seg_dist(q: DVec2, p0: DVec2, p1: DVec2) -> f64 {
        let e = p1 - p0;
        let len2 = e.length_squared();
        let t = if len2 > 0.0 {
            ((q - p0).dot(e) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (q - (p0 + t * e)).length()
    }

    /// Exact 2D segment distance: 0 on a proper crossing, else the minimum of
    /// the four endpoint-to-segment distances (touching is covered by those).
    fn brute_dist(a0: DVec2, a1: DVec2, b0: DVec2, b1: DVec2) -> f64 {
        let o1 = (a1 - a0).perp_dot(b0 - a0);
        let o2 = (a1 - a0).perp_dot(b1 - a0);
        let o3 = (b1 - b0).perp_dot(a0 - b0);
        let o4 = (b1 - b0).perp_dot(a1 - b0);
        if o1 * o2 < 0.0 && o3 * o4 < 0.0 {
            return 0.0;
        }
        point_seg_dist(a0, b0, b1)
            .min(point_seg_dist(a1, b0, b1))
            .min(point_seg_dist(b0, a0, a1))
            .min(point_seg_dist(b1, a0, a1))
    }

    fn ends(c: DVec2, u: DVec2, h: f64) -> (DVec2, DVec2) {
        (c - h * u, c + h * u)
    }

    fn assert_close(a: f64, b: f64, tol: f64, what: &str) {
        assert!((a - b).abs() <= tol, "{what}: {a} vs {b} (tol {tol})");
    }

    fn assert_vclose(a: DVec2, b: DVec2, tol: f64, what: &str) {
        assert!((a - b).length() <= tol, "{what}: {a} vs {b} (tol {tol})");
    }

    fn assert_consistent(
        p: &ClosestPoints,
        ca: DVec2,
        ua: DVec2,
        ha: f64,
        cb: DVec2,
        ub: DVec2,
        hb: f64,
    ) {
        for v in [p.on_a, p.on_b] {
            assert!(v.is_finite(), "non-finite point {p:?}");
        }
        assert!(
            p.s_a.abs() <= ha && p.s_b.abs() <= hb,
            "param out of range {p:?}"
        );
        assert_vclose(p.on_a, ca + p.s_a * ua, 1e-12, "on_a vs s_a");
        assert_vclose(p.on_b, cb + p.s_b * ub, 1e-12, "on_b vs s_b");
    }

    #[test]
    fn random_segments_match_brute_force() {
        let mut rng = Pcg64Mcg::seed_from_u64(0x5EED_2D0D);
        let (mut n_par, mut n_zero, mut n_cross) = (0, 0, 0);
        for i in 0..4000 {
            let ca = DVec2::new(rng.random_range(0.0..10.0), rng.random_range(0.0..10.0));
            let cb = DVec2::new(rng.random_range(0.0..10.0), rng.random_range(0.0..10.0));
            let ua = dir(rng.random_range(0.0..std::f64::consts::TAU));
            let mut ub = dir(rng.random_range(0.0..std::f64::consts::TAU));
            let mut ha = 0.5 * rng.random_range(0.0..10.0);
            let mut hb = 0.5 * rng.random_range(0.0..10.0);
            match i % 10 {
                0 => ub = ua,
                1 => ub = -ua,
                2 => ha = 0.0,
                3 => hb = 0.0,
                4 if i % 20 == 4 => (ha, hb) = (0.0, 0.0),
                _ => {}
            }
            if ua.perp_dot(ub).abs() < PARALLEL_EPS {
                n_par += 1;
            }
            if ha == 0.0 || hb == 0.0 {
                n_zero += 1;
            }
            let p = closest_points_segments(ca, ua, ha, cb, ub, hb);
            assert_consistent(&p, ca, ua, ha, cb, ub, hb);

            let (a0, a1) = ends(ca, ua, ha);
            let (b0, b1) = ends(cb, ub, hb);
            let exact = brute_dist(a0, a1, b0, b1);
            if exact == 0.0 {
                n_cross += 1;
            }
            let dist = (p.on_a - p.on_b).length();
            let tol = 1e-9 * (1.0 + exact);
            assert_close(dist, exact, tol, &format!("case {i}: {p:?}"));

            // Swapped arguments give the same distance.
            let q = closest_points_segments(cb, ub, hb, ca, ua, ha);
            assert_close((q.on_a - q.on_b).length(), exact, tol, "swapped");

            // Dense sampling sanity check of the brute force itself.
            let mut sampled = f64::INFINITY;
            for k in 0..=64 {
                let x = a0 + (k as f64 / 64.0) * (a1 - a0);
                sampled = sampled.min(point_seg_dist(x, b0, b1));
            }
            assert!(
                exact <= sampled + 1e-12,
                "brute {exact} > sampled {sampled}"
            );
            assert!(
                dist <= sampled + tol,
                "case {i}: dist {dist} > sampled {sampled}"
            );
        }
        // The generator must actually exercise every branch.
        assert!(n_par >= 700 && n_zero >= 700 && n_cross >= 100);
    }

    #[test]
    fn parallel_overlap_takes_midpoint() {
        // A: x in [0, 4] on y = 0; B: x in [1, 6] on y = 0.8. Overlap [1, 4].
        let (ca, ha) = (DVec2::new(2.0, 0.0), 2.0);
        let (cb, hb) = (DVec2::new(3.5, 0.8), 2.5);
        let ua = DVec2::X;
        for (ub, s_b) in [(DVec2::X, -1.0), (-DVec2::X, 1.0)] {
            let p = closest_points_segments(ca, ua, ha, cb, ub, hb);
            assert_close(p.s_a, 0.5, 1e-14, "s_a");
            assert_close(p.s_b, s_b, 1e-14, "s_b");
            assert_vclose(p.on_a, DVec2::new(2.5, 0.0), 1e-14, "on_a");
            assert_vclose(p.on_b, DVec2::new(2.5, 0.8), 1e-14, "on_b");
            // Exact mirror symmetry.
            let q = closest_points_segments(cb, ub, hb, ca, ua, ha);
            assert_eq!(
                (q.on_a, q.on_b, q.s_a, q.s_b),
                (p.on_b, p.on_a, p.s_b, p.s_a)
            );
        }

        // Containment: B inside A, then A inside B (B x in [1, 2], y = -0.3).
        let p = closest_points_segments(ca, ua, ha, DVec2::new(1.5, -0.3), DVec2::X, 0.5);
        assert_close(p.s_a, -0.5, 1e-14, "B inside A");
        assert_close(p.s_b, 0.0, 1e-14, "B inside A");
        let p = closest_points_segments(DVec2::new(1.5, -0.3), DVec2::X, 0.5, ca, ua, ha);
        assert_close(p.s_a, 0.0, 1e-14, "A inside B");
        assert_close(p.s_b, -0.5, 1e-14, "A inside B");

        // Same configuration rotated and translated by random rigid motions.
        let mut rng = Pcg64Mcg::seed_from_u64(2);
        for _ in 0..200 {
            let rot = dir(rng.random_range(0.0..std::f64::consts::TAU));
            let shift = DVec2::new(rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0));
            let m = |v: DVec2| rot.rotate(v) + shift;
            let ua = rot;
            let ub = if rng.random_bool(0.5) { ua } else { -ua };
            let p = closest_points_segments(m(ca), ua, ha, m(cb), ub, hb);
            assert_close(p.s_a, 0.5, 1e-12, "rotated s_a");
            assert_vclose(p.on_a, m(DVec2::new(2.5, 0.0)), 1e-12, "rotated on_a");
            assert_vclose(p.on_b, m(DVec2::new(2.5, 0.8)), 1e-12, "rotated on_b");
        }
    }

    #[test]
    fn parallel_disjoint_and_collinear() {
        let (ca, ua, ha) = (DVec2::new(2.0, 0.0), DVec2::X, 2.0); // x in [0, 4]
        // B: x in [5, 7] on y = 1, both orientations: ends (4,0) and (5,1).
        for (ub, s_b) in [(DVec2::X, -1.0), (-DVec2::X, 1.0)] {
            let p = closest_points_segments(ca, ua, ha, DVec2::new(6.0, 1.0), ub, 1.0);
            assert_close(p.s_a, 2.0, 0.0, "s_a");
            assert_close(p.s_b, s_b, 0.0, "s_b");
            assert_vclose(p.on_b, DVec2::new(5.0, 1.0), 1e-15, "on_b");
        }
        // B on the other side: x in [-3, -1] on y = -2.
        let p = closest_points_segments(ca, ua, ha, DVec2::new(-2.0, -2.0), DVec2::X, 1.0);
        assert_eq!((p.s_a, p.s_b), (-2.0, 1.0));

        // Collinear, touching end to end: B x in [4, 6].
        for ub in [DVec2::X, -DVec2::X] {
            let p = closest_points_segments(ca, ua, ha, DVec2::new(5.0, 0.0), ub, 1.0);
            assert_vclose(p.on_a, DVec2::new(4.0, 0.0), 1e-15, "touch on_a");
            assert_vclose(p.on_b, DVec2::new(4.0, 0.0), 1e-15, "touch on_b");
        }
        // Collinear with a gap: B x in [5, 6].
        let p = closest_points_segments(ca, ua, ha, DVec2::new(5.5, 0.0), -DVec2::X, 0.5);
        assert_vclose(p.on_a, DVec2::new(4.0, 0.0), 1e-15, "gap on_a");
        assert_vclose(p.on_b, DVec2::new(5.0, 0.0), 1e-15, "gap on_b");
        assert_close(p.s_b, 0.5, 0.0, "gap s_b");
        // Collinear overlapping: B x in [3, 6] -> middle of [3, 4].
        let p = closest_points_segments(ca, ua, ha, DVec2::new(4.5, 0.0), DVec2::X, 1.5);
        assert_vclose(p.on_a, DVec2::new(3.5, 0.0), 1e-15, "overlap on_a");
        assert_vclose(p.on_b, DVec2::new(3.5, 0.0), 1e-15, "overlap on_b");
    }

    #[test]
    fn crossing_segments_meet() {
        // A: x-axis [-2, 2]; B through (0.5, 0.3) along (1, 2): meets y = 0 at x = 0.35.
        let ub = DVec2::new(1.0, 2.0).normalize();
        let p = closest_points_segments(DVec2::ZERO, DVec2::X, 2.0, DVec2::new(0.5, 0.3), ub, 1.0);
        assert_vclose(p.on_a, DVec2::new(0.35, 0.0), 1e-14, "on_a");
        assert_vclose(p.on_b, DVec2::new(0.35, 0.0), 1e-14, "on_b");
        assert_close(p.s_a, 0.35, 1e-14, "s_a");

        // Random X crossings through a known point x with known parameters.
        let mut rng = Pcg64Mcg::seed_from_u64(4);
        for _ in 0..1000 {
            let x = DVec2::new(rng.random_range(0.0..10.0), rng.random_range(0.0..10.0));
            let ua = dir(rng.random_range(0.0..std::f64::consts::TAU));
            let ub = dir(rng.random_range(0.0..std::f64::consts::TAU));
            if ua.perp_dot(ub).abs() < 1e-2 {
                continue; // ill-conditioned crossing point; covered by test 6
            }
            let (ha, hb) = (rng.random_range(0.1..5.0), rng.random_range(0.1..5.0));
            let (sa, sb) = (rng.random_range(-ha..ha), rng.random_range(-hb..hb));
            let (ca, cb) = (x - sa * ua, x - sb * ub);
            let p = closest_points_segments(ca, ua, ha, cb, ub, hb);
            assert_vclose(p.on_a, x, 1e-11, "random on_a");
            assert_vclose(p.on_b, x, 1e-11, "random on_b");
            assert_close(p.s_a, sa, 1e-11, "random s_a");
            assert_close(p.s_b, sb, 1e-11, "random s_b");
        }
    }

    #[test]
    fn zero_length_segments() {
        let (ca, ua, ha) = (DVec2::new(2.0, 0.0), DVec2::X, 2.0); // x in [0, 4]
        let q = DVec2::new(3.0, 1.5);
        // Point vs segment (projection inside), any direction for the point,
        // including a zero vector, in both argument orders.
        for u in [DVec2::Y, dir(0.7), DVec2::X, DVec2::ZERO] {
            let p = closest_points_segments(ca, ua, ha, q, u, 0.0);
            assert_eq!((p.on_b, p.s_b), (q, 0.0));
            assert_vclose(p.on_a, DVec2::new(3.0, 0.0), 1e-15, "point B");
            let p = closest_points_segments(q, u, 0.0, ca, ua, ha);
            assert_eq!(p.on_a, q);
            assert_close(p.s_a, 0.0, 0.0, "s_a of point");
            assert_close(p.s_b, 1.0, 1e-15, "point A");
        }
        // Point beyond the end of the segment.
        let p = closest_points_segments(ca, ua, ha, DVec2::new(7.0, -1.0), DVec2::Y, 0.0);
        assert_eq!(p.s_a, 2.0);
        // Point exactly on the segment.
        let on = DVec2::new(1.25, 0.0);
        let p = closest_points_segments(ca, ua, ha, on, DVec2::Y, 0.0);
        assert_vclose(p.on_a, on, 1e-15, "on segment");
        assert_eq!(p.on_b, on);
        // Point vs point.
        let r = DVec2::new(-1.0, 4.0);
        for (u, v) in [
            (DVec2::X, DVec2::Y),
            (DVec2::ZERO, DVec2::ZERO),
            (DVec2::X, DVec2::X),
        ] {
            let p = closest_points_segments(q, u, 0.0, r, v, 0.0);
            assert_eq!(
                p,
                ClosestPoints {
                    on_a: q,
                    on_b: r,
                    s_a: 0.0,
                    s_b: 0.0
                }
            );
        }
    }

    #[test]
    fn nearly_parallel_threshold() {
        // A: x in [0, 4]; B: centre (3.5, 0.8), half-length 2.5, rotated by `angle`.
        let (ca, ua, ha) = (DVec2::new(2.0, 0.0), DVec2::X, 2.0);
        let (cb, hb) = (DVec2::new(3.5, 0.8), 2.5);
        let par = closest_points_segments(ca, ua, ha, cb, DVec2::X, hb);

        // 1e-12: treated as parallel, same as the exactly parallel result.
        for ub in [dir(1e-12), dir(-1e-12), -dir(1e-12)] {
            let p = closest_points_segments(ca, ua, ha, cb, ub, hb);
            let sign = ub.x.signum();
            assert_close(p.s_a, par.s_a, 1e-9, "s_a");
            assert_close(p.s_b, sign * par.s_b, 1e-9, "s_b");
            assert_vclose(p.on_a, par.on_a, 1e-9, "on_a");
            assert_vclose(p.on_b, par.on_b, 1e-9, "on_b");
        }

        // 1e-3: the exact closest pair is B's lower-left end and its foot on A.
        let ub = dir(1e-3);
        let p = closest_points_segments(ca, ua, ha, cb, ub, hb);
        let b_end = cb - hb * ub;
        assert_close(p.s_b, -hb, 0.0, "s_b");
        assert_vclose(p.on_b, b_end, 1e-15, "on_b");
        assert_vclose(p.on_a, DVec2::new(b_end.x, 0.0), 1e-14, "on_a");
        let (b0, b1) = ends(cb, ub, hb);
        let exact = brute_dist(DVec2::ZERO, DVec2::new(4.0, 0.0), b0, b1);
        assert_close((p.on_a - p.on_b).length(), exact, 1e-14, "distance");

        // Sweep of angles across the threshold: distances match the exact one
        // tightly above it and within PARALLEL_EPS * (ha + hb) below it.
        for k in 0..=44 {
            let angle = 10f64.powf(-12.0 + k as f64 * 0.25);
            for ub in [dir(angle), dir(-angle), -dir(angle)] {
                let p = closest_points_segments(ca, ua, ha, cb, ub, hb);
                let (b0, b1) = ends(cb, ub, hb);
                let exact = brute_dist(DVec2::ZERO, DVec2::new(4.0, 0.0), b0, b1);
                let tol = if ua.perp_dot(ub).abs() < PARALLEL_EPS {
                    PARALLEL_EPS * (ha + hb)
                } else {
                    1e-12
                };
                assert_close((p.on_a - p.on_b).length(), exact, tol, "sweep");
            }
        }
    }
}
