//! The two-point cell-type correlation `C(r/R)` and its correlation length
//! (MODEL.md section 2, "Cell-type correlation").
//!
//! `C` in a bin is the mean of `σ_i σ_j` (+1 same population, −1 different)
//! over all pairs of cells whose centre distance `r`, in units of the
//! colony radius `R`, falls in the bin (bins of equal width on `[0, 1]`).
//! Every pair is visited (`O(N²)`, about a second at 25,000 cells on one
//! thread, which is why the measurement runs at snapshot frames by
//! default), the rows spread over the run's threads; the counts are
//! integers, so the result is exact and the same for any number of threads.
//! (A tree that counts far node pairs wholesale does not help here: the
//! spread of distances between two nodes is their size, whatever their
//! separation, so with the default 50 bins only nodes of about one cell fit
//! in one bin.)
//!
//! For large colonies the pairs can be drawn at random instead
//! ([`correlation_sampled`], `correlation: (sample_pairs: Some(M))`): `M`
//! pairs of distinct cells, uniformly and independently, so that `C` in a
//! bin is an unbiased estimate with a standard error of
//! `√((1 − C²) / pairs)` ([`Correlation::sampling_stderr`]) at `O(M)`.
//! (Pairing a sample of cells with every other cell is not the same: the
//! pairs around one cell share its domain, and at 25,000 cells 3,000 such
//! cells put the correlation length 43 % off at one frame; BENCHMARKS.md,
//! session 37.)
//!
//! The correlation length `λ` (in units of `R`) comes from a least-squares
//! fit of `ln C = c₀ − (r/R)/λ` over the bins whose centres lie in the fit
//! range (the paper's `0.1 < r/R < 0.3`) and whose `C` is positive.

use crate::mechanics::pool_for;
use crate::parallel::Team;
use crate::parallel::map_items;
use glam::DVec2;
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// `C(r/R)` of one frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Correlation {
    /// Pairs in each bin.
    pub pairs: Vec<u64>,
    /// Same-population pairs in each bin.
    pub same: Vec<u64>,
}

impl Correlation {
    /// No pairs in `bins` bins.
    pub fn empty(bins: usize) -> Self {
        Self {
            pairs: vec![0; bins],
            same: vec![0; bins],
        }
    }

    /// Add `other`'s counts (the same bins) to these.
    fn add(&mut self, other: &Self) {
        for (k, (&pairs, &same)) in other.pairs.iter().zip(&other.same).enumerate() {
            self.pairs[k] += pairs;
            self.same[k] += same;
        }
    }

    /// Number of bins.
    pub fn bins(&self) -> usize {
        self.pairs.len()
    }

    /// Centre of bin `k` in units of `R`.
    pub fn centre(&self, k: usize) -> f64 {
        (k as f64 + 0.5) / self.bins() as f64
    }

    /// `C` in bin `k`; `None` for an empty bin.
    pub fn value(&self, k: usize) -> Option<f64> {
        let n = self.pairs[k];
        (n > 0).then(|| (2.0 * self.same[k] as f64 - n as f64) / n as f64)
    }

    /// For counts of pairs drawn at random ([`correlation_sampled`]): the
    /// standard error of `C` in bin `k`, `√((1 − C²) / pairs)` (the
    /// spread of `σ_i σ_j = ±1` over the bin's pairs, over the root of the
    /// draws that fell in it); `None` for an empty bin.
    pub fn sampling_stderr(&self, k: usize) -> Option<f64> {
        let c = self.value(k)?;
        Some(((1.0 - c * c).max(0.0) / self.pairs[k] as f64).sqrt())
    }

    /// Correlation length in units of `R` from the fit of `ln C` over bin
    /// centres in `(from, to)`; `None` with fewer than two usable bins or a
    /// slope that is not negative.
    pub fn length(&self, from: f64, to: f64) -> Option<f64> {
        let pts: Vec<(f64, f64)> = (0..self.bins())
            .filter(|&k| self.centre(k) > from && self.centre(k) < to)
            .filter_map(|k| {
                self.value(k)
                    .filter(|&c| c > 0.0)
                    .map(|c| (self.centre(k), c.ln()))
            })
            .collect();
        let slope = crate::chart::linear_fit(&pts)?.slope;
        (slope < 0.0).then(|| -1.0 / slope)
    }
}

/// `C(r/R)` of cells at `pos` in populations `pop`, with `bins` bins on `[0, 1]`.
pub fn correlation(pos: &[DVec2], pop: &[u16], radius: f64, bins: usize) -> Correlation {
    correlation_on(pos, pop, radius, bins, None)
}

/// Rows of the pair count per work item: items pair a block of early rows
/// (long) with one of late rows (short), so they cost about the same.
const ROWS: usize = 256;

/// [`correlation`] with its rows spread over `pool` (the same counts for
/// any number of threads).
pub fn correlation_on(
    pos: &[DVec2],
    pop: &[u16],
    radius: f64,
    bins: usize,
    pool: Option<&Team>,
) -> Correlation {
    let mut c = Correlation::empty(bins);
    if !(radius > 0.0 && bins > 0) {
        return c;
    }
    let n = pos.len();
    let blocks = n.div_ceil(ROWS);
    let items = (0..blocks.div_ceil(2)).map(|b| (b, blocks - 1 - b));
    let parts = map_items(pool_for(pool, n), items, |(first, last)| {
        let mut part = Correlation::empty(bins);
        rows(pos, pop, radius, first, &mut part);
        if last != first {
            rows(pos, pop, radius, last, &mut part);
        }
        part
    });
    for part in &parts {
        c.add(part);
    }
    c
}

/// Fewest pairs drawn per work item of [`correlation_sampled`].
const DRAWS_PER_ITEM: u64 = 1 << 16;
/// Most work items of [`correlation_sampled`].
const MAX_ITEMS: u64 = 1 << 12;

/// [`correlation_on`] estimated from `draws` pairs of distinct cells drawn
/// uniformly at random, with replacement: those closer than `radius` are
/// binned as [`correlation_on`] bins every pair. The draws are independent
/// samples of the colony's pairs, so `C` in a bin is an unbiased estimate
/// of the exact bin's mean of `σ_i σ_j`, with the standard error
/// [`Correlation::sampling_stderr`], whatever the colony's domains. They
/// come from `seed` in items of 65,536 draws or more (at most 4,096
/// items), each with a stream of its own: the same counts for any number
/// of threads. With `draws` at least the number of pairs, this is
/// [`correlation_on`] (exact, and no more work).
pub fn correlation_sampled(
    pos: &[DVec2],
    pop: &[u16],
    radius: f64,
    bins: usize,
    draws: u64,
    seed: u64,
    pool: Option<&Team>,
) -> Correlation {
    let n = pos.len();
    if !(draws_fewer_than_pairs(n, draws) && radius > 0.0 && bins > 0) {
        return correlation_on(pos, pop, radius, bins, pool);
    }
    let scale = bins as f64 / radius;
    let limit = radius * radius;
    // At least DRAWS_PER_ITEM draws an item, and at most MAX_ITEMS items.
    let per_item = DRAWS_PER_ITEM.max(draws.div_ceil(MAX_ITEMS));
    let items = (0..draws.div_ceil(per_item)).map(|k| {
        let lo = k * per_item;
        (k, (draws - lo).min(per_item))
    });
    let parts = map_items(pool_for(pool, n), items, |(k, count)| {
        let mut rng = Pcg64Mcg::seed_from_u64(mix(seed ^ mix(k)));
        let mut part = Correlation::empty(bins);
        for _ in 0..count {
            let i = rng.random_range(0..n);
            let mut j = rng.random_range(0..n - 1);
            j += usize::from(j >= i);
            let r2 = (pos[j] - pos[i]).length_squared();
            if r2 < limit {
                let b = ((r2.sqrt() * scale) as usize).min(bins - 1);
                part.pairs[b] += 1;
                part.same[b] += u64::from(pop[i] == pop[j]);
            }
        }
        part
    });
    let mut c = Correlation::empty(bins);
    for part in &parts {
        c.add(part);
    }
    c
}

/// Whether `draws` are fewer than the pairs of `n` cells, so that
/// [`correlation_sampled`] draws them rather than counting every pair.
pub fn draws_fewer_than_pairs(n: usize, draws: u64) -> bool {
    draws < (n as u64).saturating_mul(n.saturating_sub(1) as u64) / 2
}

/// SplitMix64's finaliser: every input bit moves every output bit.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The pairs `(i, j > i)` of the rows `i` of block `block` into `out`.
fn rows(pos: &[DVec2], pop: &[u16], radius: f64, block: usize, out: &mut Correlation) {
    let (pairs, same) = (&mut out.pairs[..], &mut out.same[..]);
    let bins = pairs.len();
    let scale = bins as f64 / radius;
    let limit = radius * radius;
    for i in block * ROWS..((block + 1) * ROWS).min(pos.len()) {
        let (p, a) = (pos[i], pop[i]);
        for (&q, &b) in pos[i + 1..].iter().zip(&pop[i + 1..]) {
            let r2 = (q - p).length_squared();
            if r2 < limit {
                let k = ((r2.sqrt() * scale) as usize).min(bins - 1);
                pairs[k] += 1;
                same[k] += u64::from(b == a);
            }
        }
    }
}
