//! The contact law of [`crate::mechanics::contact`], evaluated for a batch
//! of pairs at once in the vector registers.
//!
//! The scalar [`contact`] is a chain of dependent divisions, square roots
//! and data-dependent branches (clamps, the near-parallel window, the early
//! rejections), so one pair at a time it runs at the latency of that chain
//! and at the cost of its mispredicted branches. Here the same arithmetic
//! runs branch-free over [`BATCH`] pairs laid out as separate arrays, every
//! branch turned into a select between values that are both computed, so
//! the compiler vectorises the loop (2 lanes of `f64` with SSE2 or NEON, 4
//! with AVX2 and 8 with AVX-512, chosen when the process starts).
//!
//! Every operation is the one [`contact`] does, in the same order, and no
//! operation is fused (Rust never contracts `a * b + c`), so each lane's
//! result is bit-identical to [`contact`]'s for the same pair of finite
//! rods on any machine and with any lane width. (A non-finite rod is a
//! pair apart here, where the scalar law would return a non-finite
//! contact; the neighbour list refuses non-finite states before any force
//! is evaluated, so the kernel never sees one.) The two cases that take other formulas
//! there, exactly parallel axes (`|u_a × u_b| <` [`PARALLEL_EPS`]) and
//! crossing axes (`δ ≤` [`CROSSING_EPS`]` d`), are rare; such a pair is
//! marked and evaluated by [`contact`] itself.
//!
//! The same lanes answer the neighbour list's question at a rebuild,
//! whether two axes are closer than `d + skin` ([`PairBatch::within`]),
//! with the closest points of [`closest_points_segments`].

use crate::geometry::{PARALLEL_EPS, closest_points_segments, skew_params};
use crate::mechanics::{CROSSING_EPS, Contact, ContactLaw, contact, near_parallel_shift};
use crate::neighbours::Rod;
use glam::DVec2;

/// Pairs per batch.
pub const BATCH: usize = 64;

/// What [`PairBatch::evaluate`] (or [`PairBatch::within`]) found for one
/// pair.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
#[repr(u8)]
enum Outcome {
    /// The rods do not overlap.
    #[default]
    Apart = 0,
    /// The rods overlap (the lane's outputs hold the contact), or for
    /// `within` the axes are closer than the limit.
    Touch = 1,
    /// Parallel or crossing axes: left to the scalar routine.
    Scalar = 2,
}

/// Up to [`BATCH`] pairs of rods and their contacts, as separate arrays.
#[derive(Clone, Debug)]
pub struct PairBatch {
    len: usize,
    /// The pair's indices, as given to [`PairBatch::push`].
    pub first: [u32; BATCH],
    /// The second rod's index.
    pub second: [u32; BATCH],
    a: RodLanes,
    b: RodLanes,
    fx: [f64; BATCH],
    fy: [f64; BATCH],
    torque_a: [f64; BATCH],
    torque_b: [f64; BATCH],
    overlap: [f64; BATCH],
    outcome: [Outcome; BATCH],
}

/// One side of the batch's pairs, a coordinate per array.
#[derive(Clone, Debug)]
struct RodLanes {
    cx: [f64; BATCH],
    cy: [f64; BATCH],
    ux: [f64; BATCH],
    uy: [f64; BATCH],
    h: [f64; BATCH],
}

impl Default for RodLanes {
    fn default() -> Self {
        // Padding lanes hold two unit rods far apart: finite, and apart.
        Self {
            cx: [0.0; BATCH],
            cy: [0.0; BATCH],
            ux: [1.0; BATCH],
            uy: [0.0; BATCH],
            h: [0.0; BATCH],
        }
    }
}

impl RodLanes {
    #[inline]
    fn set(&mut self, p: usize, r: &Rod) {
        self.cx[p] = r.c.x;
        self.cy[p] = r.c.y;
        self.ux[p] = r.u.x;
        self.uy[p] = r.u.y;
        self.h[p] = r.h;
    }
}

impl Default for PairBatch {
    fn default() -> Self {
        let b = RodLanes {
            cx: [1e6; BATCH],
            ..RodLanes::default()
        };
        Self {
            len: 0,
            first: [0; BATCH],
            second: [0; BATCH],
            a: RodLanes::default(),
            b,
            fx: [0.0; BATCH],
            fy: [0.0; BATCH],
            torque_a: [0.0; BATCH],
            torque_b: [0.0; BATCH],
            overlap: [0.0; BATCH],
            outcome: [Outcome::Apart; BATCH],
        }
    }
}

/// One evaluated pair of a batch: its indices and, when the rods overlap,
/// the contact with the torques it exerts on each rod.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PairContact {
    /// The first rod's index.
    pub first: u32,
    /// The second rod's index.
    pub second: u32,
    /// Force on the first rod (the second takes its negative).
    pub force: DVec2,
    /// Torque of `force` on the first rod, `(p_a − c_a) × F`.
    pub torque_first: f64,
    /// Torque of `−force` on the second rod, `(p_b − c_b) × (−F)`.
    pub torque_second: f64,
    /// Overlap `h = d − δ > 0`.
    pub overlap: f64,
}

impl PairContact {
    fn from_contact(first: u32, second: u32, a: &Rod, b: &Rod, c: Contact) -> Self {
        Self {
            first,
            second,
            force: c.force,
            torque_first: (c.point - a.c).perp_dot(c.force),
            torque_second: (c.other_point - b.c).perp_dot(-c.force),
            overlap: c.overlap,
        }
    }
}

impl PairBatch {
    /// Whether the batch holds [`BATCH`] pairs.
    #[inline]
    pub fn is_full(&self) -> bool {
        self.len == BATCH
    }

    /// Whether the batch holds no pairs.
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Add the pair of rods `rods[first]` and `rods[second]`; the batch
    /// must not be full.
    #[inline]
    pub fn push(&mut self, rods: &[Rod], first: u32, second: u32) {
        let p = self.len;
        self.first[p] = first;
        self.second[p] = second;
        self.a.set(p, &rods[first as usize]);
        self.b.set(p, &rods[second as usize]);
        self.len = p + 1;
    }

    /// Add the pairs `rods[first[t]]` and `rods[second[t]]` in order (as
    /// many [`Self::push`]es), fetching ahead the rod `ahead(t)` names
    /// ([`prefetch`](crate::neighbours::prefetch)), if any; the batch must
    /// have room for them. The length is set once, after the loop: in the
    /// loop it stays in a register.
    #[inline]
    pub fn push_run(
        &mut self,
        rods: &[Rod],
        first: &[u32],
        second: &[u32],
        ahead: impl Fn(usize) -> Option<u32>,
    ) {
        let p0 = self.len;
        let n = second.len();
        assert!(first.len() == n && n <= BATCH - p0);
        #[allow(unused_mut)]
        let mut done = 0;
        #[cfg(target_arch = "x86_64")]
        if n >= GROUP && transposes() {
            // SAFETY: the CPU supports AVX-512F (`transposes` checked it).
            done = unsafe { transpose_groups(self, rods, first, second, &ahead) };
        }
        for t in done..n {
            if let Some(m) = ahead(t) {
                crate::neighbours::prefetch(&rods[m as usize]);
            }
            let (i, j) = (first[t], second[t]);
            let p = p0 + t;
            self.first[p] = i;
            self.second[p] = j;
            self.a.set(p, &rods[i as usize]);
            self.b.set(p, &rods[j as usize]);
        }
        self.len = p0 + n;
    }

    /// Number of pairs in the batch.
    #[inline]
    pub fn len(&self) -> usize {
        self.len
    }

    /// Evaluate the batch's pairs with the widest vector unit the machine
    /// has; then [`PairBatch::contact`] reads the results.
    #[inline]
    pub fn evaluate(&mut self, law: &ContactLaw) {
        self.evaluate_with(vector_width(), law);
    }

    fn evaluate_with(&mut self, width: usize, law: &ContactLaw) {
        if self.len > 0 {
            evaluate(width, self, Job::Contacts(law));
        }
    }

    /// For each pair in the batch, whether the axes are closer than
    /// `limit`, exactly as [`closest_points_segments`] measures them (the
    /// neighbour list's criterion); then [`PairBatch::is_within`] reads the
    /// answers. `rods` is the slice the pairs were pushed from.
    #[inline]
    pub fn within(&mut self, rods: &[Rod], limit: f64) {
        self.within_with(vector_width(), rods, limit);
    }

    fn within_with(&mut self, width: usize, rods: &[Rod], limit: f64) {
        if self.len == 0 {
            return;
        }
        evaluate(width, self, Job::Within(limit));
        for p in 0..self.len {
            if self.outcome[p] == Outcome::Scalar {
                let (a, b) = (
                    &rods[self.first[p] as usize],
                    &rods[self.second[p] as usize],
                );
                let cp = closest_points_segments(a.c, a.u, a.h, b.c, b.u, b.h);
                self.outcome[p] = if (cp.on_a - cp.on_b).length_squared() < limit * limit {
                    Outcome::Touch
                } else {
                    Outcome::Apart
                };
            }
        }
    }

    /// After [`PairBatch::within`]: whether pair `p`'s axes are closer than
    /// the limit.
    #[inline(always)]
    pub fn is_within(&self, p: usize) -> bool {
        self.outcome[p] == Outcome::Touch
    }

    /// The contact of evaluated pair `p`, `None` when its rods do not touch.
    /// `rods` is the slice the pairs were pushed from (a pair of parallel or
    /// crossing axes is evaluated here, by [`contact`]).
    #[inline(always)]
    pub fn contact(&self, p: usize, rods: &[Rod], law: &ContactLaw) -> Option<PairContact> {
        match self.outcome[p] {
            Outcome::Apart => None,
            Outcome::Touch => Some(PairContact {
                first: self.first[p],
                second: self.second[p],
                force: DVec2::new(self.fx[p], self.fy[p]),
                torque_first: self.torque_a[p],
                torque_second: self.torque_b[p],
                overlap: self.overlap[p],
            }),
            Outcome::Scalar => {
                let (i, j) = (self.first[p], self.second[p]);
                let (a, b) = (&rods[i as usize], &rods[j as usize]);
                contact(a, b, law).map(|c| PairContact::from_contact(i, j, a, b, c))
            }
        }
    }

    /// Empty the batch. The lanes from [`PairBatch::len`] on are evaluated
    /// too (the loop has a fixed length) and ignored: they hold the finite
    /// rods of an earlier batch, or the defaults.
    #[inline]
    pub fn clear(&mut self) {
        self.len = 0;
    }
}

/// Pairs per group of [`transpose_groups`]: one AVX-512 register of `f64`.
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
const GROUP: usize = 8;

/// Whether [`PairBatch::push_run`] fills its lanes with the AVX-512
/// transpose of [`transpose_groups`]: when the batch kernel runs with 8
/// lanes ([`vector_width`], so `COLONY_VECTOR_WIDTH` below 8 turns it off
/// too).
#[cfg(target_arch = "x86_64")]
fn transposes() -> bool {
    vector_width() == 8
}

// A rod is five `f64`s, in the order the transpose reads them.
const _: () = {
    assert!(std::mem::size_of::<Rod>() == 5 * std::mem::size_of::<f64>());
    assert!(std::mem::offset_of!(Rod, c) == 0);
    assert!(std::mem::offset_of!(Rod, u) == 16);
    assert!(std::mem::offset_of!(Rod, h) == 32);
};

/// [`PairBatch::push_run`]'s copies for the whole groups of [`GROUP`]
/// pairs at the start of the run: each side's eight rods loaded whole (a
/// rod is five `f64`s) and transposed into the five coordinate lanes with
/// nineteen shuffles, instead of forty scalar loads and stores per side.
/// The kernel takes about 0.9× the time with it (BENCHMARKS.md, session
/// 38); AVX-512 gathers, eight rods' coordinate per instruction, were no
/// faster than the scalar copy. Returns how many pairs it pushed;
/// [`PairBatch::push_run`] copies the rest and sets the length. The lanes
/// hold the same bits as the scalar copy's.
///
/// # Safety
/// The CPU must support AVX-512F; `first` and `second` must be of equal
/// length, with room for them in the batch.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn transpose_groups(
    batch: &mut PairBatch,
    rods: &[Rod],
    first: &[u32],
    second: &[u32],
    ahead: &impl Fn(usize) -> Option<u32>,
) -> usize {
    use std::arch::x86_64::{
        __m512d, __m512i, _mm512_maskz_loadu_pd, _mm512_permutex2var_pd, _mm512_setzero_pd,
        _mm512_storeu_pd, _mm512_unpackhi_pd, _mm512_unpacklo_pd,
    };
    let p0 = batch.len;
    let groups = second.len() / GROUP;
    assert!(first.len() == second.len() && p0 + groups * GROUP <= BATCH);
    let lanes = |k: [i64; 8]| -> __m512i {
        // SAFETY: eight i64 are the 512 bits of a __m512i.
        unsafe { std::mem::transmute::<[i64; 8], __m512i>(k) }
    };
    let (pairs_lo, pairs_hi) = (
        lanes([0, 1, 8, 9, 2, 3, 10, 11]),
        lanes([4, 5, 12, 13, 4, 5, 12, 13]),
    );
    let (halves_lo, halves_hi) = (
        lanes([0, 1, 2, 3, 8, 9, 10, 11]),
        lanes([4, 5, 6, 7, 12, 13, 14, 15]),
    );
    let load = |i: u32| -> __m512d {
        // Bounds-checked: the rod is inside `rods`.
        let rod: *const Rod = &rods[i as usize];
        // SAFETY: the mask reads the rod's five `f64`s only (a masked-off
        // lane neither reads nor faults).
        unsafe { _mm512_maskz_loadu_pd(0x1f, rod.cast::<f64>()) }
    };
    let store = |out: &mut [f64; BATCH], p: usize, v: __m512d| {
        assert!(p + GROUP <= BATCH);
        // SAFETY: lanes p..p + 8 lie inside the array.
        unsafe { _mm512_storeu_pd(out.as_mut_ptr().add(p), v) }
    };
    for g in 0..groups {
        let t0 = g * GROUP;
        for t in t0..t0 + GROUP {
            if let Some(m) = ahead(t) {
                crate::neighbours::prefetch(&rods[m as usize]);
            }
        }
        let p = p0 + t0;
        batch.first[p..p + GROUP].copy_from_slice(&first[t0..t0 + GROUP]);
        batch.second[p..p + GROUP].copy_from_slice(&second[t0..t0 + GROUP]);
        for (out, index) in [
            (&mut batch.a, &first[t0..t0 + GROUP]),
            (&mut batch.b, &second[t0..t0 + GROUP]),
        ] {
            // Rod k as (cx, cy, ux, uy, h, 0, 0, 0). Unpacking two rods
            // gives (cx, cx', ux, ux', h, h', 0, 0) and (cy, cy', uy, uy',
            // 0, 0, 0, 0); two such pairs give the four rods' (cx, ux) and
            // (cy, uy) halves and their h; two fours give the eight.
            let mut lo = [_mm512_setzero_pd(); 4];
            let mut hi = lo;
            for m in 0..4 {
                let (a, b) = (load(index[2 * m]), load(index[2 * m + 1]));
                lo[m] = _mm512_unpacklo_pd(a, b);
                hi[m] = _mm512_unpackhi_pd(a, b);
            }
            let four = |q: usize| {
                let (a, b) = (lo[2 * q], lo[2 * q + 1]);
                (
                    _mm512_permutex2var_pd(a, pairs_lo, b),
                    _mm512_permutex2var_pd(hi[2 * q], pairs_lo, hi[2 * q + 1]),
                    _mm512_permutex2var_pd(a, pairs_hi, b),
                )
            };
            let ((xu0, yu0, h0), (xu1, yu1, h1)) = (four(0), four(1));
            store(&mut out.cx, p, _mm512_permutex2var_pd(xu0, halves_lo, xu1));
            store(&mut out.ux, p, _mm512_permutex2var_pd(xu0, halves_hi, xu1));
            store(&mut out.cy, p, _mm512_permutex2var_pd(yu0, halves_lo, yu1));
            store(&mut out.uy, p, _mm512_permutex2var_pd(yu0, halves_hi, yu1));
            store(&mut out.h, p, _mm512_permutex2var_pd(h0, halves_lo, h1));
        }
    }
    groups * GROUP
}

/// Evaluates every lane, compiled for `width` lanes (at most
/// [`vector_width`]).
fn evaluate(width: usize, batch: &mut PairBatch, job: Job) {
    assert!(width <= vector_width(), "{width} lanes are not available");
    #[cfg(target_arch = "x86_64")]
    {
        if width == 8 {
            // SAFETY: the CPU supports AVX-512F (`vector_width` checked it).
            unsafe { evaluate_avx512(batch, job) };
            return;
        }
        if width == 4 {
            // SAFETY: the CPU supports AVX2 (`vector_width` checked it).
            unsafe { evaluate_avx2(batch, job) };
            return;
        }
    }
    run_lanes(batch, job);
}

/// What the lanes compute.
#[derive(Clone, Copy)]
enum Job<'a> {
    /// The contact law.
    Contacts(&'a ContactLaw),
    /// Whether the axes are closer than this distance.
    Within(f64),
}

#[inline(always)]
fn run_lanes(batch: &mut PairBatch, job: Job) {
    match job {
        Job::Contacts(law) => evaluate_lanes(batch, law),
        Job::Within(limit) => within_lanes(batch, limit),
    }
}

/// Lanes of `f64` the batch kernel uses on this machine: 8 (AVX-512F), 4
/// (AVX2) or 2 (SSE2, and other architectures' defaults). The results do
/// not depend on it. `COLONY_VECTOR_WIDTH=2|4|8` lowers it, for tests.
pub fn vector_width() -> usize {
    static WIDTH: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    *WIDTH.get_or_init(|| {
        let mut width = 2;
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") {
                width = 4;
            }
            if std::arch::is_x86_feature_detected!("avx512f") {
                width = 8;
            }
        }
        match std::env::var("COLONY_VECTOR_WIDTH")
            .ok()
            .and_then(|s| s.parse().ok())
        {
            Some(w @ (2 | 4 | 8)) => width.min(w),
            _ => width,
        }
    })
}

/// `f()`, compiled for the widest vector unit of [`vector_width`]: a pass
/// over the packed arrays written as a plain loop over slices of equal
/// length vectorizes with 8 lanes of `f64` (AVX-512F), 4 (AVX2) or 2. `f`
/// must be `#[inline(always)]` for that (a closure that is not inlined is
/// compiled for the baseline). No operation is fused or reordered, so the
/// results are the same bits at any width.
#[inline(always)]
pub fn on_widest<R>(f: impl FnOnce() -> R) -> R {
    on_width(vector_width(), f)
}

/// [`on_widest`] for `width` lanes (2, 4 or 8, at most [`vector_width`]),
/// for tests that compare the widths.
#[inline(always)]
pub fn on_width<R>(width: usize, f: impl FnOnce() -> R) -> R {
    assert!(width <= vector_width(), "{width} lanes are not available");
    #[cfg(target_arch = "x86_64")]
    {
        if width == 8 {
            // SAFETY: the CPU supports AVX-512F (`vector_width` checked it).
            return unsafe { on_avx512(f) };
        }
        if width == 4 {
            // SAFETY: the CPU supports AVX2 (`vector_width` checked it).
            return unsafe { on_avx2(f) };
        }
    }
    f()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn on_avx512<R>(f: impl FnOnce() -> R) -> R {
    f()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn on_avx2<R>(f: impl FnOnce() -> R) -> R {
    f()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn evaluate_avx512(batch: &mut PairBatch, job: Job) {
    run_lanes(batch, job);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn evaluate_avx2(batch: &mut PairBatch, job: Job) {
    run_lanes(batch, job);
}

/// [`crate::mechanics`]'s `near_parallel_point` for one lane: rod `a`
/// (centre `ac`, axis `au`, half-length `ah`) against rod `b`.
#[inline(always)]
fn near_parallel_point(
    (acx, acy, aux, auy, ah): (f64, f64, f64, f64, f64),
    (bcx, bcy, bux, buy, bh): (f64, f64, f64, f64, f64),
    s: f64,
    sin: f64,
    window: f64,
) -> f64 {
    let s0 = aux * (bcx - acx) + auy * (bcy - acy);
    let half = bh * (aux * bux + auy * buy).abs();
    near_parallel_shift(s0, half, ah, s, sin, window)
}

/// One lane's closest points, as [`closest_points_segments`] computes
/// them for non-parallel axes.
struct Closest {
    /// Position of the closest point along `a`'s axis.
    s: f64,
    /// The same along `b`'s.
    t: f64,
    /// Parallel axes: [`closest_points_segments`] takes another formula.
    parallel: bool,
    pa: (f64, f64),
    pb: (f64, f64),
    gap: (f64, f64),
    dist2: f64,
}

#[inline(always)]
fn closest(
    (acx, acy, aux, auy, ah): (f64, f64, f64, f64, f64),
    (bcx, bcy, bux, buy, bh): (f64, f64, f64, f64, f64),
) -> Closest {
    let (sx, sy) = (acx - bcx, acy - bcy);
    let cos = aux * bux + auy * buy;
    let c = aux * sx + auy * sy;
    let f = bux * sx + buy * sy;
    let cross = aux * buy - auy * bux;
    let parallel = cross.abs() < PARALLEL_EPS;
    let (s, t) = skew_params(bux * sy - buy * sx, cross, c, f, cos, ah, bh);
    let (pax, pay) = (acx + s * aux, acy + s * auy);
    let (pbx, pby) = (bcx + t * bux, bcy + t * buy);
    let (gx, gy) = (pax - pbx, pay - pby);
    Closest {
        s,
        t,
        parallel,
        pa: (pax, pay),
        pb: (pbx, pby),
        gap: (gx, gy),
        dist2: gx * gx + gy * gy,
    }
}

/// Whether each lane's axes are closer than `limit`; parallel lanes are
/// left to the scalar [`closest_points_segments`].
#[inline(always)]
fn within_lanes(batch: &mut PairBatch, limit: f64) {
    let limit2 = limit * limit;
    let (a, b) = (&batch.a, &batch.b);
    for p in 0..BATCH {
        let rod_a = (a.cx[p], a.cy[p], a.ux[p], a.uy[p], a.h[p]);
        let rod_b = (b.cx[p], b.cy[p], b.ux[p], b.uy[p], b.h[p]);
        let cp = closest(rod_a, rod_b);
        batch.outcome[p] = if cp.parallel {
            Outcome::Scalar
        } else if cp.dist2 < limit2 {
            Outcome::Touch
        } else {
            Outcome::Apart
        };
    }
}

/// The branch-free contact law over all [`BATCH`] lanes. Inlined into the
/// `target_feature` wrappers, so each is compiled for its vector width.
#[inline(always)]
fn evaluate_lanes(batch: &mut PairBatch, law: &ContactLaw) {
    let d = law.width;
    let prefactor = law.prefactor;
    let window_per_overlap = law.parallel_window;
    let (a, b) = (&batch.a, &batch.b);
    for p in 0..BATCH {
        let (acx, acy, aux, auy, ah) = (a.cx[p], a.cy[p], a.ux[p], a.uy[p], a.h[p]);
        let (bcx, bcy, bux, buy, bh) = (b.cx[p], b.cy[p], b.ux[p], b.uy[p], b.h[p]);
        // The early rejections of `contact`, as a mask.
        let reach = ah + bh + d;
        let (sx, sy) = (acx - bcx, acy - bcy);
        let near = sx * sx + sy * sy < reach * reach;
        let sin = (aux * buy - auy * bux).abs();
        let separated = (aux * sy - auy * sx).abs() - bh * sin >= d
            || (bux * sy - buy * sx).abs() - ah * sin >= d;
        let rod_a = (acx, acy, aux, auy, ah);
        let rod_b = (bcx, bcy, bux, buy, bh);
        let Closest {
            s,
            t,
            parallel,
            pa: (pax, pay),
            pb: (pbx, pby),
            gap: (gx, gy),
            dist2,
        } = closest(rod_a, rod_b);
        let touching = dist2 < d * d;
        let dist = dist2.sqrt();
        // Not crossing (and not NaN): the normal is the gap's direction.
        let apart_axes = dist > CROSSING_EPS * d;
        let (nx, ny) = (gx / dist, gy / dist);
        let overlap = d - dist;
        let magnitude = prefactor * overlap * overlap.sqrt();
        let window = window_per_overlap * overlap;
        let s_a = near_parallel_point(rod_a, rod_b, s, sin, window);
        let s_b = near_parallel_point(rod_b, rod_a, t, sin, window);
        let exact = s_a == s && s_b == t;
        let mx = 0.5 * ((acx + s_a * aux) + (bcx + s_b * bux));
        let my = 0.5 * ((acy + s_a * auy) + (bcy + s_b * buy));
        let half = 0.5 * dist;
        let (hx, hy) = (half * nx, half * ny);
        let (px, py) = if exact {
            (pax, pay)
        } else {
            (mx + hx, my + hy)
        };
        let (qx, qy) = if exact {
            (pbx, pby)
        } else {
            (mx - hx, my - hy)
        };
        let (fx, fy) = (magnitude * nx, magnitude * ny);
        batch.fx[p] = fx;
        batch.fy[p] = fy;
        batch.torque_a[p] = (px - acx) * fy - (py - acy) * fx;
        batch.torque_b[p] = (qx - bcx) * -fy - (qy - bcy) * -fx;
        batch.overlap[p] = overlap;
        let candidate = near && !separated;
        batch.outcome[p] = if candidate && (parallel || !apart_axes) {
            Outcome::Scalar
        } else if candidate && touching {
            Outcome::Touch
        } else {
            Outcome::Apart
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    fn random_rod(rng: &mut Pcg64Mcg) -> Rod {
        let c = DVec2::new(rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0));
        // Some exactly parallel and some point-like rods among the rest.
        let theta = match rng.random_range(0..6) {
            0 => 0.0,
            1 => std::f64::consts::PI,
            _ => rng.random_range(-3.2..3.2),
        };
        let l = if rng.random_range(0..8) == 0 {
            0.7
        } else {
            rng.random_range(1.0..5.0)
        };
        Rod::new(c, theta, l, 1.0)
    }

    /// The lanes of one side, for comparing bits.
    fn side_bits(lanes: &RodLanes, len: usize) -> Vec<[u64; 5]> {
        (0..len)
            .map(|p| {
                [
                    lanes.cx[p],
                    lanes.cy[p],
                    lanes.ux[p],
                    lanes.uy[p],
                    lanes.h[p],
                ]
                .map(f64::to_bits)
            })
            .collect()
    }

    /// `push_run` (whose whole groups of eight pairs the AVX-512 transpose
    /// copies, on a machine that has it) fills the same lanes and indices,
    /// bit for bit, as a `push` per pair, for runs of every length from
    /// every starting length of the batch, and fetches ahead the rods it is
    /// told to.
    #[test]
    fn a_run_of_pairs_fills_the_lanes_a_push_per_pair_fills() {
        let mut rng = Pcg64Mcg::seed_from_u64(5);
        let rods: Vec<Rod> = (0..300).map(|_| random_rod(&mut rng)).collect();
        let (mut runs, mut batch) = (PairBatch::default(), PairBatch::default());
        let mut grouped = 0;
        for round in 0..400 {
            let start = rng.random_range(0..BATCH);
            let n = rng.random_range(0..=BATCH - start);
            let pick = |rng: &mut Pcg64Mcg| rng.random_range(0..rods.len() as u32);
            // The pairs before the run, pushed one at a time into both.
            for _ in 0..start {
                let (i, j) = (pick(&mut rng), pick(&mut rng));
                runs.push(&rods, i, j);
                batch.push(&rods, i, j);
            }
            let first: Vec<u32> = (0..n).map(|_| pick(&mut rng)).collect();
            // Runs of pairs share their first rod, as the list's do.
            let first: Vec<u32> = first.iter().map(|&i| i - i % (1 + round % 4)).collect();
            let second: Vec<u32> = (0..n).map(|_| pick(&mut rng)).collect();
            let fetched = std::cell::Cell::new(0);
            runs.push_run(&rods, &first, &second, |t| {
                fetched.set(fetched.get() + 1);
                (t % 3 == 0).then_some(second[t])
            });
            assert_eq!(fetched.get(), n, "one look ahead per pair");
            for (&i, &j) in first.iter().zip(&second) {
                batch.push(&rods, i, j);
            }
            let len = start + n;
            assert_eq!(runs.len(), len);
            assert_eq!(runs.first[..len], batch.first[..len]);
            assert_eq!(runs.second[..len], batch.second[..len]);
            assert_eq!(side_bits(&runs.a, len), side_bits(&batch.a, len));
            assert_eq!(side_bits(&runs.b, len), side_bits(&batch.b, len));
            grouped += usize::from(n >= GROUP);
            runs.clear();
            batch.clear();
        }
        assert!(grouped > 100, "only {grouped} runs had a whole group");
    }

    /// The list's criterion, lane by lane, equals the scalar closest points.
    #[test]
    fn within_equals_the_scalar_closest_points() {
        let mut rng = Pcg64Mcg::seed_from_u64(11);
        let mut batch = PairBatch::default();
        let (mut inside, mut total) = (0, 0);
        for round in 0..300 {
            let width = [2, 4, 8]
                .into_iter()
                .filter(|&w| w <= vector_width())
                .nth(round % 3)
                .unwrap_or(2);
            let rods: Vec<Rod> = (0..2 * BATCH).map(|_| random_rod(&mut rng)).collect();
            for p in 0..BATCH as u32 {
                batch.push(&rods, 2 * p, 2 * p + 1);
            }
            let limit = 1.2;
            batch.within_with(width, &rods, limit);
            for p in 0..BATCH {
                let (a, b) = (&rods[2 * p], &rods[2 * p + 1]);
                let cp = closest_points_segments(a.c, a.u, a.h, b.c, b.u, b.h);
                let want = (cp.on_a - cp.on_b).length_squared() < limit * limit;
                assert_eq!(batch.is_within(p), want, "{width} lanes: {a:?} {b:?}");
                inside += usize::from(want);
                total += 1;
            }
            batch.clear();
        }
        assert!(inside > total / 5 && inside < total, "{inside} of {total}");
    }

    /// Every lane equals the scalar law bit for bit, for random pairs that
    /// include parallel, crossing, point-like and distant ones, at every
    /// vector width the machine has.
    #[test]
    fn batch_equals_the_scalar_contact_bit_for_bit() {
        let law = ContactLaw::new(1.0, 100.0);
        let widths: Vec<usize> = [2, 4, 8]
            .into_iter()
            .filter(|&w| w <= vector_width())
            .collect();
        let mut rng = Pcg64Mcg::seed_from_u64(7);
        let mut batch = PairBatch::default();
        let (mut touching, mut total, mut scalar) = (0, 0, 0);
        for round in 0..600 {
            let n = if round % 5 == 0 { 17 } else { BATCH };
            let mut rods = Vec::new();
            for p in 0..n {
                let a = random_rod(&mut rng);
                let mut b = random_rod(&mut rng);
                if p % 9 == 0 {
                    // Crossing axes: b's centre on a's axis.
                    b.c = a.c + 0.3 * a.h * a.u;
                }
                rods.extend([a, b]);
            }
            for p in 0..n as u32 {
                batch.push(&rods, 2 * p, 2 * p + 1);
            }
            let width = widths[round % widths.len()];
            batch.evaluate_with(width, &law);
            let got: Vec<PairContact> = (0..batch.len())
                .filter_map(|p| batch.contact(p, &rods, &law))
                .collect();
            scalar += batch.outcome[..n]
                .iter()
                .filter(|&&o| o == Outcome::Scalar)
                .count();
            batch.clear();
            let want: Vec<PairContact> = (0..n as u32)
                .filter_map(|p| {
                    let (a, b) = (&rods[2 * p as usize], &rods[2 * p as usize + 1]);
                    contact(a, b, &law)
                        .map(|c| PairContact::from_contact(2 * p, 2 * p + 1, a, b, c))
                })
                .collect();
            assert_eq!(got.len(), want.len(), "round {round}, {width} lanes");
            for (g, w) in got.iter().zip(&want) {
                let bits = |c: &PairContact| {
                    [
                        c.force.x,
                        c.force.y,
                        c.torque_first,
                        c.torque_second,
                        c.overlap,
                    ]
                    .map(f64::to_bits)
                };
                assert_eq!((g.first, g.second), (w.first, w.second));
                assert_eq!(bits(g), bits(w), "{width} lanes: {g:?} against {w:?}");
            }
            touching += want.len();
            total += n;
        }
        // The test means something only if many pairs touch.
        assert!(touching > total / 5, "{touching} of {total}");
        // ... and some of them take the scalar law's other formulas.
        assert!(scalar > total / 100, "{scalar} of {total}");
    }
}
