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
//! The correlation length `λ` (in units of `R`) comes from a least-squares
//! fit of `ln C = c₀ − (r/R)/λ` over the bins whose centres lie in the fit
//! range (the paper's `0.1 < r/R < 0.3`) and whose `C` is positive.

use crate::mechanics::pool_for;
use crate::parallel::Team;
use crate::parallel::map_items;
use glam::DVec2;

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
    for part in parts {
        for k in 0..bins {
            c.pairs[k] += part.pairs[k];
            c.same[k] += part.same[k];
        }
    }
    c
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
