//! The core observables of a frame: counts, radius, radial order,
//! contact-based heterozygosity and overlaps (MODEL.md section 2).

use crate::mechanics::{ContactLaw, for_each_contact};
use crate::neighbours::{CellState, NeighbourGrid};
use glam::DVec2;

/// Area of a spherocylinder of width `d` and tip-to-tip length `l`.
#[inline]
pub fn rod_area(l: f64, d: f64) -> f64 {
    d * (l - d).max(0.0) + std::f64::consts::FRAC_PI_4 * d * d
}

/// Observables of one frame. `None` marks a value that is undefined for this
/// frame (e.g. heterozygosity of a colony with no contacts).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CoreMeasures {
    /// Cells per population.
    pub count: Vec<usize>,
    /// Total cell area in `d²`.
    pub area: f64,
    /// Area-weighted centre of mass.
    pub centre: DVec2,
    /// Radius `R` of the circle about the centre of mass enclosing every cell.
    pub radius: f64,
    /// Mean radial order `s̄_r = ⟨cos 2(θ_i − φ_i)⟩`.
    pub radial_order: Option<f64>,
    /// Mean radial order per population.
    pub radial_order_by_pop: Vec<Option<f64>>,
    /// Colony mean of the contact-based local heterozygosity `H0`, over cells with a contact.
    pub heterozygosity: Option<f64>,
    /// Mean `H0` per population (`H̄0_X`), over its cells with a contact.
    pub heterozygosity_by_pop: Vec<Option<f64>>,
    /// The balanced heterozygosity: the mean of the populations' `H̄0_X`
    /// (`(H̄0_A + H̄0_B)/2` for two), over populations with a defined mean.
    pub heterozygosity_balanced: Option<f64>,
    /// Largest overlap `h` over contacting pairs, in `d` (0 without contacts).
    pub max_overlap: f64,
    /// Mean overlap over contacting pairs, in `d` (0 without contacts).
    pub mean_overlap: f64,
    /// Number of contacting pairs.
    pub contacts: usize,
}

fn mean(sum: f64, n: usize) -> Option<f64> {
    (n > 0).then(|| sum / n as f64)
}

/// Measure `state` (with `grid` built on it) for `n_pops` populations.
pub fn measure_core(
    state: &CellState,
    grid: &NeighbourGrid,
    law: &ContactLaw,
    n_pops: usize,
) -> CoreMeasures {
    let d = law.width;
    let n = state.len();
    let mut m = CoreMeasures {
        count: vec![0; n_pops],
        radial_order_by_pop: vec![None; n_pops],
        heterozygosity_by_pop: vec![None; n_pops],
        ..Default::default()
    };
    if n == 0 {
        return m;
    }
    let mut weighted = DVec2::ZERO;
    for i in 0..n {
        let a = rod_area(state.len[i], d);
        m.area += a;
        weighted += a * state.pos[i];
        m.count[state.pop[i] as usize] += 1;
    }
    m.centre = weighted / m.area;

    let mut radius: f64 = 0.0;
    let mut sr_sum = 0.0;
    let mut sr_pop = vec![0.0; n_pops];
    for i in 0..n {
        let (s, c) = state.theta[i].sin_cos();
        let u = DVec2::new(c, s);
        let h = 0.5 * (state.len[i] - d).max(0.0);
        let rel = state.pos[i] - m.centre;
        radius = radius
            .max((rel + h * u).length())
            .max((rel - h * u).length());
        // cos 2(θ − φ) = (cos²θ−sin²θ)(cos²φ−sin²φ) + 4 sinθcosθ sinφcosφ,
        // computed from unit vectors; a cell at the centre counts as 0.
        let r2 = rel.length_squared();
        let sr = if r2 > 0.0 {
            let (cp, sp) = (rel.x, rel.y);
            ((c * c - s * s) * (cp * cp - sp * sp) + 4.0 * s * c * sp * cp) / r2
        } else {
            0.0
        };
        sr_sum += sr;
        sr_pop[state.pop[i] as usize] += sr;
    }
    m.radius = radius + 0.5 * d;
    m.radial_order = mean(sr_sum, n);
    for (p, slot) in m.radial_order_by_pop.iter_mut().enumerate() {
        *slot = mean(sr_pop[p], m.count[p]);
    }

    // Contacts: every pair once (sorted index m > k).
    let mut same = vec![0u32; n];
    let mut other = vec![0u32; n];
    let mut overlap_sum = 0.0;
    for_each_contact(grid, law, |i, j, c| {
        m.contacts += 1;
        overlap_sum += c.overlap;
        m.max_overlap = m.max_overlap.max(c.overlap);
        if state.pop[i] == state.pop[j] {
            same[i] += 1;
            same[j] += 1;
        } else {
            other[i] += 1;
            other[j] += 1;
        }
    });
    m.mean_overlap = if m.contacts > 0 {
        overlap_sum / m.contacts as f64
    } else {
        0.0
    };
    let mut h_sum = 0.0;
    let mut h_n = 0;
    let mut pop_sum = vec![0.0; n_pops];
    let mut pop_n = vec![0usize; n_pops];
    for i in 0..n {
        let total = same[i] + other[i];
        if total > 0 {
            let h0 = other[i] as f64 / total as f64;
            h_sum += h0;
            h_n += 1;
            pop_sum[state.pop[i] as usize] += h0;
            pop_n[state.pop[i] as usize] += 1;
        }
    }
    m.heterozygosity = mean(h_sum, h_n);
    for (p, slot) in m.heterozygosity_by_pop.iter_mut().enumerate() {
        *slot = mean(pop_sum[p], pop_n[p]);
    }
    let defined: Vec<f64> = m.heterozygosity_by_pop.iter().flatten().copied().collect();
    m.heterozygosity_balanced = mean(defined.iter().sum(), defined.len());
    m
}

/// Push the core observables of the frame into its record.
pub fn record_core_observables(
    frame: bevy_ecs::prelude::Res<crate::engine::FrameCells>,
    law: bevy_ecs::prelude::Res<crate::engine::Law>,
    populations: bevy_ecs::prelude::Res<crate::params::Populations>,
    clock: bevy_ecs::prelude::Res<crate::growth::SimClock>,
    mut record: bevy_ecs::prelude::ResMut<crate::output::FrameRecord>,
) {
    let pops = &populations.list;
    let m = measure_core(&frame.state, &frame.grid, &law.0, pops.len());
    record.push("n_cells", frame.state.len());
    for (p, &c) in pops.iter().zip(&m.count) {
        record.push(format!("n_{}", p.name), c);
    }
    record.push("area", m.area);
    record.push("com_x", m.centre.x);
    record.push("com_y", m.centre.y);
    record.push("radius", m.radius);
    record.push("radial_order", m.radial_order);
    for (p, &s) in pops.iter().zip(&m.radial_order_by_pop) {
        record.push(format!("radial_order_{}", p.name), s);
    }
    record.push("heterozygosity", m.heterozygosity);
    for (p, &h) in pops.iter().zip(&m.heterozygosity_by_pop) {
        record.push(format!("heterozygosity_{}", p.name), h);
    }
    record.push("heterozygosity_balanced", m.heterozygosity_balanced);
    record.push("contacts", m.contacts);
    record.push("max_overlap", m.max_overlap);
    record.push("mean_overlap", m.mean_overlap);
    record.push("dt", (clock.step > 0).then_some(clock.last_dt));
}

#[cfg(test)]
mod tests {
    use super::*;
    use bevy_ecs::entity::Entity;

    fn state_of(cells: &[(DVec2, f64, f64, u16)]) -> CellState {
        let mut s = CellState::default();
        for &(p, th, l, pop) in cells {
            s.push(Entity::PLACEHOLDER, p, th, l, 0.0, pop);
        }
        s
    }

    #[test]
    fn radial_and_tangential_rods() {
        let law = ContactLaw::new(1.0, 100.0);
        // Four rods on a cross, pointing away from the centre: s_r = +1.
        let radial = state_of(&[
            (DVec2::new(10.0, 0.0), 0.0, 4.0, 0),
            (DVec2::new(-10.0, 0.0), 0.0, 4.0, 0),
            (DVec2::new(0.0, 10.0), std::f64::consts::FRAC_PI_2, 4.0, 1),
            (DVec2::new(0.0, -10.0), std::f64::consts::FRAC_PI_2, 4.0, 1),
        ]);
        let mut grid = NeighbourGrid::default();
        grid.rebuild(&radial, 1.0).unwrap();
        let m = measure_core(&radial, &grid, &law, 2);
        assert!((m.radial_order.unwrap() - 1.0).abs() < 1e-12);
        assert!(m.centre.length() < 1e-12);
        assert!((m.radius - 12.0).abs() < 1e-12);
        assert_eq!(m.count, vec![2, 2]);
        assert_eq!(m.contacts, 0);
        assert_eq!(m.heterozygosity, None);
        // Rotated by 90°: tangential, s_r = −1.
        let mut tangential = radial.clone();
        for t in &mut tangential.theta {
            *t += std::f64::consts::FRAC_PI_2;
        }
        grid.rebuild(&tangential, 1.0).unwrap();
        let m = measure_core(&tangential, &grid, &law, 2);
        assert!((m.radial_order.unwrap() + 1.0).abs() < 1e-12);
    }

    #[test]
    fn heterozygosity_counts_other_type_contacts() {
        let law = ContactLaw::new(1.0, 100.0);
        // A row of three touching disks A B B (overlap 0.1 each).
        let s = state_of(&[
            (DVec2::new(0.0, 0.0), 0.0, 1.0, 0),
            (DVec2::new(0.9, 0.0), 0.0, 1.0, 1),
            (DVec2::new(1.8, 0.0), 0.0, 1.0, 1),
        ]);
        let mut grid = NeighbourGrid::default();
        grid.rebuild(&s, 1.0).unwrap();
        let m = measure_core(&s, &grid, &law, 2);
        assert_eq!(m.contacts, 2);
        // H0: A = 1 (its one contact is B), middle B = 1/2, last B = 0.
        assert!((m.heterozygosity.unwrap() - 0.5).abs() < 1e-12);
        // Per population: A = 1, B = (1/2 + 0)/2; balanced = (1 + 1/4)/2.
        assert_eq!(m.heterozygosity_by_pop, vec![Some(1.0), Some(0.25)]);
        assert!((m.heterozygosity_balanced.unwrap() - 0.625).abs() < 1e-12);
        assert!((m.max_overlap - 0.1).abs() < 1e-12);
        assert!((m.mean_overlap - 0.1).abs() < 1e-12);
    }
}
