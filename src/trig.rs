//! `sin` and `cos` of the rods' angles, a whole slice at a time in the
//! machine's vector lanes, with the same bits in every lane width and in
//! the scalar [`sin_cos`].
//!
//! Every force evaluation turns each rod's angle into its axis `(cos θ,
//! sin θ)`. With the C library's `sincos` one rod at a time that was 10 %
//! of a forward-Euler step at 25,000 cells (`perf`, BENCHMARKS.md). Here
//! the reduction and the polynomials are musl's (`__rem_pio2`'s
//! Cody–Waite reduction by π/2 in three parts, the kernels `__sin` and
//! `__cos`, under 1 ulp), written without branches so that a loop over a
//! slice runs in vector lanes. Only additions, subtractions and products
//! are used, never a fused multiply–add, so the result does not depend on
//! the CPU either: the C library picks a different `sincos` on machines
//! with and without FMA, this does not.
//!
//! Angles of magnitude [`REDUCED_BELOW`] or more (a cell that turned about
//! 10⁵ times), and non-finite ones, go to the standard library's
//! `sin_cos`.

/// Angles below this magnitude are reduced here (the reduction's
/// quotient `n` stays below 2²⁰, so `n · π/2`'s first part is exact).
pub const REDUCED_BELOW: f64 = 1.0e6;

// musl's constants, by their bits: 2/π, π/2 in three parts of 33 bits
// and a tail, and the kernels' polynomial coefficients.
const TOINT: f64 = 1.5 / f64::EPSILON;
const INV_PIO2: f64 = f64::from_bits(0x3FE45F30_6DC9C883);
const PIO2_1: f64 = f64::from_bits(0x3FF921FB_54400000);
const PIO2_2: f64 = f64::from_bits(0x3DD0B461_1A600000);
const PIO2_3: f64 = f64::from_bits(0x3BA3198A_2E000000);
const PIO2_3T: f64 = f64::from_bits(0x397B839A_252049C1);

const S1: f64 = f64::from_bits(0xBFC55555_55555549);
const S2: f64 = f64::from_bits(0x3F811111_1110F8A6);
const S3: f64 = f64::from_bits(0xBF2A01A0_19C161D5);
const S4: f64 = f64::from_bits(0x3EC71DE3_57B1FE7D);
const S5: f64 = f64::from_bits(0xBE5AE5E6_8A2B9CEB);
const S6: f64 = f64::from_bits(0x3DE5D93A_5ACFD57C);

const C1: f64 = f64::from_bits(0x3FA55555_5555554C);
const C2: f64 = f64::from_bits(0xBF56C16C_16C15177);
const C3: f64 = f64::from_bits(0x3EFA01A0_19CB1590);
const C4: f64 = f64::from_bits(0xBE927E4F_809C52AD);
const C5: f64 = f64::from_bits(0x3E21EE9E_BDB4B1C4);
const C6: f64 = f64::from_bits(0xBDA8FAE9_BE8838D4);

/// `(sin x, cos x)` by the reduction and kernels, for `|x| < REDUCED_BELOW`
/// (garbage otherwise: the callers replace it).
#[inline(always)]
fn reduced(x: f64) -> (f64, f64) {
    // n = round(x · 2/π) and its last two bits.
    let shifted = x * INV_PIO2 + TOINT;
    let quadrant = shifted.to_bits() & 3;
    let n = shifted - TOINT;
    // r = x − n π/2 in three rounds (musl's, always all three), as a head y0 and a tail y1.
    // (Each round's part replaces the last one's tail: PIO2_1's tail is
    // PIO2_2 plus a tail of 2.02e-21, which is PIO2_3 + PIO2_3T.)
    let r = x - n * PIO2_1;
    let t = r;
    let w2 = n * PIO2_2;
    let r = t - w2;
    let t = r;
    let w3 = n * PIO2_3;
    let r = t - w3;
    let w = n * PIO2_3T - ((t - r) - w3);
    let y0 = r - w;
    let y1 = (r - y0) - w;
    // The kernels on [−π/4, π/4].
    let z = y0 * y0;
    let zz = z * z;
    let rs = S2 + z * (S3 + z * S4) + z * zz * (S5 + z * S6);
    let v = z * y0;
    let s = y0 - ((z * (0.5 * y1 - v * rs) - y1) - v * S1);
    let rc = z * (C1 + z * (C2 + z * C3)) + zz * zz * (C4 + z * (C5 + z * C6));
    let hz = 0.5 * z;
    let one_minus = 1.0 - hz;
    let c = one_minus + (((1.0 - one_minus) - hz) + (z * rc - y0 * y1));
    // Quadrant n mod 4: (s, c), (c, −s), (−s, −c), (−c, s).
    let odd = quadrant & 1 == 1;
    let (sin, cos) = if odd { (c, s) } else { (s, c) };
    let sin_sign = (quadrant >> 1) << 63;
    let cos_sign = (((quadrant + 1) >> 1) & 1) << 63;
    (
        f64::from_bits(sin.to_bits() ^ sin_sign),
        f64::from_bits(cos.to_bits() ^ cos_sign),
    )
}

/// `(sin x, cos x)`, the same bits as [`sin_cos_slice`] gives for `x`.
#[inline]
pub fn sin_cos(x: f64) -> (f64, f64) {
    if unreduced(x) {
        x.sin_cos()
    } else {
        reduced(x)
    }
}

/// `sin[k], cos[k] = sin_cos(x[k])` for every `k` (the slices have equal
/// lengths), in the widest vector lanes the machine has.
pub fn sin_cos_slice(x: &[f64], sin: &mut [f64], cos: &mut [f64]) {
    assert!(x.len() == sin.len() && x.len() == cos.len());
    #[cfg(target_arch = "x86_64")]
    {
        let width = crate::contact_batch::vector_width();
        if width == 8 {
            // SAFETY: the CPU supports AVX-512F (`vector_width` checked it).
            unsafe { lanes_avx512(x, sin, cos) };
            return;
        }
        if width == 4 {
            // SAFETY: the CPU supports AVX2 (`vector_width` checked it).
            unsafe { lanes_avx2(x, sin, cos) };
            return;
        }
    }
    lanes(x, sin, cos);
}

/// Whether `x` is left to the standard library (large or not finite).
#[inline(always)]
fn unreduced(x: f64) -> bool {
    x.abs() >= REDUCED_BELOW || x.is_nan()
}

#[inline(always)]
fn lanes(x: &[f64], sin: &mut [f64], cos: &mut [f64]) {
    let mut wide = false;
    for ((&x, s), c) in x.iter().zip(sin.iter_mut()).zip(cos.iter_mut()) {
        (*s, *c) = reduced(x);
        wide |= unreduced(x);
    }
    if wide {
        for ((&x, s), c) in x.iter().zip(sin.iter_mut()).zip(cos.iter_mut()) {
            if unreduced(x) {
                (*s, *c) = x.sin_cos();
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn lanes_avx512(x: &[f64], sin: &mut [f64], cos: &mut [f64]) {
    lanes(x, sin, cos);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn lanes_avx2(x: &[f64], sin: &mut [f64], cos: &mut [f64]) {
    lanes(x, sin, cos);
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

    /// Distance in units of the last place of `exact` (at least the
    /// smallest normal's, so that values near a zero are judged on an
    /// absolute scale of 2⁻⁵³).
    fn ulps(got: f64, exact: f64) -> f64 {
        let ulp = (exact.abs().max(0.5) * f64::EPSILON).max(f64::MIN_POSITIVE);
        (got - exact).abs() / ulp
    }

    fn samples() -> Vec<f64> {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(7);
        let mut x: Vec<f64> = (0..20_000).map(|_| rng.random_range(-10.0..10.0)).collect();
        x.extend((0..5_000).map(|_| rng.random_range(-1e5..1e5)));
        x.extend((0..2_000).map(|_| rng.random_range(-1e-3..1e-3)));
        // Multiples of π/4 and π/2 (the reduction's and the quadrants' edges).
        for k in -64..=64 {
            let q = k as f64 * std::f64::consts::FRAC_PI_4;
            x.extend([q, q.next_up(), q.next_down()]);
        }
        x.extend([
            0.0,
            -0.0,
            1e-300,
            REDUCED_BELOW * 0.999_999,
            3e6,
            -7e8,
            1e300,
        ]);
        x
    }

    #[test]
    fn agrees_with_the_standard_library_within_an_ulp() {
        let mut worst = 0.0f64;
        for x in samples() {
            let (s, c) = sin_cos(x);
            let (es, ec) = x.sin_cos();
            worst = worst.max(ulps(s, es)).max(ulps(c, ec));
        }
        assert!(worst <= 1.0, "worst error {worst} ulp");
        assert!(
            worst > 0.0,
            "identical to the library everywhere: not exercised"
        );
    }

    #[test]
    fn unit_axes_and_exact_values() {
        for x in samples() {
            let (s, c) = sin_cos(x);
            assert!((s * s + c * c - 1.0).abs() < 4.0 * f64::EPSILON, "x = {x}");
        }
        assert_eq!(sin_cos(0.0), (0.0, 1.0));
        let (s, c) = sin_cos(std::f64::consts::FRAC_PI_2);
        assert_eq!(s, 1.0);
        assert!(c > 0.0 && c < 1e-16, "{c}");
        let (s, c) = sin_cos(std::f64::consts::PI);
        assert_eq!(c, -1.0);
        assert!(s > 0.0 && s < 1e-15, "{s}");
    }

    #[test]
    fn the_slice_gives_the_scalar_bits_in_every_lane_width() {
        let x = samples();
        let scalar: Vec<(u64, u64)> = x
            .iter()
            .map(|&x| {
                let (s, c) = sin_cos(x);
                (s.to_bits(), c.to_bits())
            })
            .collect();
        type Slices<'a> = &'a dyn Fn(&[f64], &mut [f64], &mut [f64]);
        let check = |f: Slices, label: &str| {
            // Odd lengths and offsets, so the loops' tails run too.
            for (lo, hi) in [(0, x.len()), (3, 1_000), (5, 12), (0, 1)] {
                let (mut s, mut c) = (vec![0.0; hi - lo], vec![0.0; hi - lo]);
                f(&x[lo..hi], &mut s, &mut c);
                for k in 0..hi - lo {
                    assert_eq!(
                        (s[k].to_bits(), c[k].to_bits()),
                        scalar[lo + k],
                        "{label}: x = {}",
                        x[lo + k]
                    );
                }
            }
        };
        check(&|x, s, c| sin_cos_slice(x, s, c), "widest");
        check(&|x, s, c| lanes(x, s, c), "scalar loop");
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") {
                check(&|x, s, c| unsafe { lanes_avx2(x, s, c) }, "avx2");
            }
            if std::arch::is_x86_feature_detected!("avx512f") {
                check(&|x, s, c| unsafe { lanes_avx512(x, s, c) }, "avx512");
            }
        }
    }

    #[test]
    fn non_finite_angles_give_nan() {
        for x in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let (s, c) = sin_cos(x);
            assert!(s.is_nan() && c.is_nan(), "{x}");
            let (mut s, mut c) = ([0.0; 3], [0.0; 3]);
            sin_cos_slice(&[1.0, x, 2.0], &mut s, &mut c);
            assert!(s[1].is_nan() && c[1].is_nan());
            assert_eq!((s[0], c[2]), (sin_cos(1.0).0, sin_cos(2.0).1));
        }
    }
}
