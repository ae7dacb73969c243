//! Nematic order on a grid and its ±1/2 defects (MODEL.md section 2,
//! "Nematic order").
//!
//! At each point of a square grid, `S = |⟨e^{2iθ}⟩|` over the cells whose
//! centres lie within the cutoff radius (the largest eigenvalue of the 2D
//! tensor `Q = ⟨2 n̂ n̂ − I⟩`, written with the correct off-diagonal, not the
//! authors' code's factor-2 slip), and the director `ψ = arg⟨e^{2iθ}⟩ / 2`.
//! A grid point is *valid* when at least `min_cells` centres lie in its
//! disk; elsewhere the field is undefined.
//!
//! Defects: around every grid plaquette whose four corners are valid, the
//! director's winding (the sum of the four angle steps, each wrapped into
//! `(−π/2, π/2]`) is `2π·q`; a plaquette with `q = ±1/2` holds a defect of
//! that charge at its centre.

use glam::DVec2;
use std::f64::consts::{FRAC_PI_2, PI};

/// The nematic field of one frame on a square grid.
#[derive(Clone, Debug, Default)]
pub struct NematicField {
    /// Position of grid point `(0, 0)`.
    pub origin: DVec2,
    /// Grid spacing.
    pub spacing: f64,
    /// Grid points along x.
    pub nx: usize,
    /// Grid points along y.
    pub ny: usize,
    /// Cells in each point's disk (row-major, `i + nx·j`).
    pub cells: Vec<u32>,
    /// `S` at each point; `None` where fewer than `min_cells` cells are in the disk.
    pub order: Vec<Option<f64>>,
    /// Director angle `ψ ∈ (−π/2, π/2]` at each point (meaningful where `order` is `Some`).
    pub director: Vec<f64>,
}

/// A ±1/2 defect.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Defect {
    /// Centre of the plaquette that winds.
    pub pos: DVec2,
    /// `+0.5` or `−0.5`.
    pub charge: f64,
}

impl NematicField {
    /// Position of grid point `(i, j)`.
    pub fn point(&self, i: usize, j: usize) -> DVec2 {
        self.origin + self.spacing * DVec2::new(i as f64, j as f64)
    }

    /// Mean `S` over valid points; `None` when no point is valid.
    pub fn mean_order(&self) -> Option<f64> {
        let valid: Vec<f64> = self.order.iter().flatten().copied().collect();
        (!valid.is_empty()).then(|| valid.iter().sum::<f64>() / valid.len() as f64)
    }

    /// The ±1/2 defects, ordered by plaquette (row-major).
    pub fn defects(&self) -> Vec<Defect> {
        let mut out = Vec::new();
        if self.nx < 2 || self.ny < 2 {
            return out;
        }
        let wrap = |a: f64| {
            let mut d = a.rem_euclid(PI);
            if d > FRAC_PI_2 {
                d -= PI;
            }
            d
        };
        for j in 0..self.ny - 1 {
            for i in 0..self.nx - 1 {
                let corners = [
                    i + self.nx * j,
                    i + 1 + self.nx * j,
                    i + 1 + self.nx * (j + 1),
                    i + self.nx * (j + 1),
                ];
                if corners.iter().any(|&k| self.order[k].is_none()) {
                    continue;
                }
                let winding: f64 = (0..4)
                    .map(|k| wrap(self.director[corners[(k + 1) % 4]] - self.director[corners[k]]))
                    .sum();
                let q = (winding / PI).round() / 2.0;
                if q != 0.0 {
                    out.push(Defect {
                        pos: self.point(i, j) + DVec2::splat(0.5 * self.spacing),
                        charge: q,
                    });
                }
            }
        }
        out
    }
}

/// The nematic field of cells at `pos` with angles `theta` on a grid of
/// `spacing` covering their centres' bounding box, averaging over disks of
/// `radius`.
pub fn nematic_field(
    pos: &[DVec2],
    theta: &[f64],
    radius: f64,
    spacing: f64,
    min_cells: u32,
) -> NematicField {
    let mut field = NematicField {
        spacing,
        ..Default::default()
    };
    if pos.is_empty() {
        return field;
    }
    let (mut lo, mut hi) = (pos[0], pos[0]);
    for &p in pos {
        lo = lo.min(p);
        hi = hi.max(p);
    }
    field.origin = lo;
    field.nx = ((hi.x - lo.x) / spacing).floor() as usize + 1;
    field.ny = ((hi.y - lo.y) / spacing).floor() as usize + 1;
    // Bin the cells into squares of side `radius`: a disk touches at most 3 × 3.
    let bx = ((hi.x - lo.x) / radius).floor() as usize + 1;
    let by = ((hi.y - lo.y) / radius).floor() as usize + 1;
    let bin_of = |p: DVec2| {
        let q = (p - lo) / radius;
        ((q.x as usize).min(bx - 1), (q.y as usize).min(by - 1))
    };
    let mut start = vec![0usize; bx * by + 1];
    for &p in pos {
        let (x, y) = bin_of(p);
        start[x + bx * y + 1] += 1;
    }
    for k in 1..start.len() {
        start[k] += start[k - 1];
    }
    let mut fill = start.clone();
    let mut members = vec![0usize; pos.len()];
    for (c, &p) in pos.iter().enumerate() {
        let (x, y) = bin_of(p);
        members[fill[x + bx * y]] = c;
        fill[x + bx * y] += 1;
    }
    let doubled: Vec<DVec2> = theta
        .iter()
        .map(|t| {
            let (s, c) = (2.0 * t).sin_cos();
            DVec2::new(c, s)
        })
        .collect();
    let r2 = radius * radius;
    let n = field.nx * field.ny;
    field.cells = vec![0; n];
    field.order = vec![None; n];
    field.director = vec![0.0; n];
    for j in 0..field.ny {
        for i in 0..field.nx {
            let g = field.point(i, j);
            let (cx, cy) = bin_of(g);
            let mut sum = DVec2::ZERO;
            let mut count = 0u32;
            for y in cy.saturating_sub(1)..(cy + 2).min(by) {
                for x in cx.saturating_sub(1)..(cx + 2).min(bx) {
                    for &c in &members[start[x + bx * y]..start[x + bx * y + 1]] {
                        if (pos[c] - g).length_squared() <= r2 {
                            sum += doubled[c];
                            count += 1;
                        }
                    }
                }
            }
            let k = i + field.nx * j;
            field.cells[k] = count;
            if count >= min_cells.max(1) {
                let mean = sum / count as f64;
                field.order[k] = Some(mean.length().min(1.0));
                field.director[k] = 0.5 * mean.y.atan2(mean.x);
            }
        }
    }
    field
}
