//! The two-point cell-type correlation `C(r/R)` and its correlation length
//! (MODEL.md section 2, "Cell-type correlation").
//!
//! `C` in a bin is the mean of `σ_i σ_j` (+1 same population, −1 different)
//! over all pairs of cells whose centre distance `r`, in units of the
//! colony radius `R`, falls in the bin (bins of equal width on `[0, 1]`).
//! Every pair is visited (`O(N²)`, about a second at 25,000 cells, which
//! is why the measurement runs at snapshot frames by default); the counts
//! are integers, so the result is exact and independent of the order.
//!
//! The correlation length `λ` (in units of `R`) comes from a least-squares
//! fit of `ln C = c₀ − (r/R)/λ` over the bins whose centres lie in the fit
//! range (the paper's `0.1 < r/R < 0.3`) and whose `C` is positive.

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
    let mut pairs = vec![0u64; bins];
    let mut same = vec![0u64; bins];
    if radius > 0.0 && bins > 0 {
        let scale = bins as f64 / radius;
        let limit = radius * radius;
        for i in 0..pos.len() {
            let (p, a) = (pos[i], pop[i]);
            for j in i + 1..pos.len() {
                let r2 = (pos[j] - p).length_squared();
                if r2 < limit {
                    let k = ((r2.sqrt() * scale) as usize).min(bins - 1);
                    pairs[k] += 1;
                    same[k] += u64::from(pop[j] == a);
                }
            }
        }
    }
    Correlation { pairs, same }
}
