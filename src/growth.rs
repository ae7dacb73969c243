//! Growth and division.
//!
//! A cell of population `X` divides when `l ≥ L_X` into two daughters of
//! length `l/2` centred at `r ∓ (l/4) n̂`, with the parent's orientation, so
//! they touch cap to cap and total length is conserved. Daughter rates are
//! drawn uniformly from `[g_X/2, 3g_X/2]` by a generator seeded from the run
//! seed and the parent's id alone ([`cell_rng`]), so the lineage tree does
//! not depend on threads, step size or method.

use crate::components::{CellId, GrowthRate, Length, Orientation, Population, Position};
use crate::parallel::{PASS_CHUNK, map_items};
use crate::params::{Populations, RateRedraw};
use bevy_ecs::prelude::*;
use glam::DVec2;
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// The run's seed, as a resource.
#[derive(Resource, Clone, Copy, Debug, PartialEq, Eq)]
pub struct RunSeed(pub u64);

/// Random streams of a cell's generator.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u64)]
pub enum Stream {
    /// The initial elongation rate of a cell placed by a scenario.
    InitialRate = 1,
    /// The daughters' rates at the cell's division.
    Division = 2,
}

/// SplitMix64 finaliser: a bijective mix of 64 bits.
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The generator for `stream` of the cell with `id` in a run seeded with `seed`.
pub fn cell_rng(seed: u64, id: u64, stream: Stream) -> Pcg64Mcg {
    Pcg64Mcg::seed_from_u64(mix64(mix64(seed ^ mix64(id)) ^ stream as u64))
}

/// A rate drawn uniformly from `[g/2, 3g/2]`.
pub fn draw_rate(rng: &mut Pcg64Mcg, mean: f64) -> f64 {
    mean * rng.random_range(0.5..1.5)
}

/// One daughter of a division.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Daughter {
    /// Id (see [`CellId`]).
    pub id: u64,
    /// Centre.
    pub pos: DVec2,
    /// Length `l/2`.
    pub len: f64,
    /// Elongation rate.
    pub rate: f64,
}

/// Why a cell could not divide.
#[derive(Debug, Clone, PartialEq)]
pub struct DivisionError(pub String);

/// A cell about to divide.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mother {
    /// Id (see [`CellId`]).
    pub id: u64,
    /// Centre.
    pub pos: DVec2,
    /// Axis angle.
    pub theta: f64,
    /// Length `l`.
    pub len: f64,
    /// Elongation rate.
    pub rate: f64,
}

/// The two daughters of `mother`, whose population has mean rate `mean_rate`.
pub fn divide(
    seed: u64,
    mother: &Mother,
    mean_rate: f64,
    redraw: RateRedraw,
) -> Result<[Daughter; 2], DivisionError> {
    let Mother {
        id,
        pos,
        theta,
        len,
        rate,
    } = *mother;
    let (id0, id1) = CellId::daughter_ids(id).ok_or_else(|| {
        DivisionError(format!(
            "cell {id} reached the lineage depth limit of {} generations below its root",
            crate::components::PATH_BITS - 1
        ))
    })?;
    let mut rng = cell_rng(seed, id, Stream::Division);
    let (r0, r1) = match redraw {
        RateRedraw::BothDaughters => {
            let a = draw_rate(&mut rng, mean_rate);
            (a, draw_rate(&mut rng, mean_rate))
        }
        RateRedraw::OneDaughter => (rate, draw_rate(&mut rng, mean_rate)),
    };
    let axis = DVec2::new(theta.cos(), theta.sin());
    let offset = 0.25 * len * axis;
    let half = 0.5 * len;
    Ok([
        Daughter {
            id: id0,
            pos: pos - offset,
            len: half,
            rate: r0,
        },
        Daughter {
            id: id1,
            pos: pos + offset,
            len: half,
            rate: r1,
        },
    ])
}

/// The daughters of a mother that reached its division length `division_length`
/// some time before the step's end (a step that does not land on divisions):
/// returns them as if the mother had divided at that exact time, `τ = (l − L)
/// / g` ago, and `τ`. Each daughter has length `L/2 + g_k τ` (grown at its
/// own rate since) and shares a tip with the mother, so both are where
/// `divide` would have put them, up to the growth since. With `τ = 0` they are
/// `daughters` unchanged.
pub fn as_of_division(
    mother: &Mother,
    mut daughters: [Daughter; 2],
    division_length: f64,
) -> ([Daughter; 2], f64) {
    let tau = if mother.rate > 0.0 && mother.len > division_length {
        (mother.len - division_length) / mother.rate
    } else {
        0.0
    };
    if tau > 0.0 {
        let axis = DVec2::new(mother.theta.cos(), mother.theta.sin());
        let half = 0.5 * mother.len;
        for (k, d) in daughters.iter_mut().enumerate() {
            d.len = 0.5 * division_length + d.rate * tau;
            let side = if k == 0 { -1.0 } else { 1.0 };
            d.pos = mother.pos + side * (half - 0.5 * d.len) * axis;
        }
    }
    (daughters, tau)
}

/// A cell born during the run, waiting to be written to `lineage.csv`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Birth {
    /// The cell's id.
    pub id: u64,
    /// Its parent's id (`None` for a root).
    pub parent: Option<u64>,
    /// Its population.
    pub population: u16,
    /// Birth time in time units.
    pub born: f64,
}

/// Births not yet written out.
#[derive(Resource, Default, Debug)]
pub struct Births(pub Vec<Birth>);

/// Set when a system hits an error the run cannot continue past.
#[derive(Resource, Default, Debug)]
pub struct SimFailure(pub Option<String>);

/// The simulation clock.
#[derive(Resource, Default, Clone, Copy, Debug, PartialEq)]
pub struct SimClock {
    /// Time in time units since `t = 0`.
    pub t: f64,
    /// Steps taken.
    pub step: u64,
    /// Size of the last step.
    pub last_dt: f64,
    /// Compensation term of the Kahan–Babuška sum of step sizes in `t`.
    pub t_compensation: f64,
}

impl SimClock {
    /// Advance by one step of `dt`, summing times with compensation so that
    /// `t` after `k` steps of `dt` is the correctly rounded `k · dt`.
    pub fn advance(&mut self, dt: f64) {
        let sum = self.t + dt;
        if self.t.abs() >= dt.abs() {
            self.t_compensation += (self.t - sum) + dt;
        } else {
            self.t_compensation += (dt - sum) + self.t;
        }
        self.t = sum;
        // Fold the compensation in, keeping t the best estimate.
        let corrected = self.t + self.t_compensation;
        self.t_compensation -= corrected - self.t;
        self.t = corrected;
        self.step += 1;
        self.last_dt = dt;
    }
}

/// Divide every growing cell that reached its population's division length.
/// The mother's entity becomes the first daughter; the second is spawned.
/// A cell that passed its division length during the step divides as of its
/// exact division time ([`as_of_division`]): that is its daughters' birth
/// time, and they have grown since. So lengths and birth times are those of
/// the exact division times for every stepper, landing on divisions or not.
#[allow(clippy::type_complexity, clippy::too_many_arguments)]
pub fn divide_cells(
    mut commands: Commands,
    mut cells: Query<(
        Entity,
        &mut Position,
        &Orientation,
        &mut Length,
        &mut GrowthRate,
        &Population,
        &mut CellId,
    )>,
    populations: Res<Populations>,
    seed: Res<RunSeed>,
    clock: Res<SimClock>,
    mut births: ResMut<Births>,
    mut failure: ResMut<SimFailure>,
    mut count: ResMut<crate::engine::CellCount>,
    mut divisions: ResMut<crate::neighbour_list::NewDivisions>,
    workers: Res<crate::engine::Workers>,
    packed: Res<crate::neighbours::CellState>,
    policy: Res<crate::engine::WriteBackPolicy>,
) {
    // A failed step did not advance the cells; nothing divides in it.
    // Components left behind the packed state mean that no cell is due
    // (the division stage writes them back first when one is).
    if failure.0.is_some() || policy.behind {
        return;
    }
    // Most steps divide no cell, and the rest a few: find them from the
    // lengths' slices (in query order, table by table), and wrap only
    // those cells' components for writing.
    // The scan runs in ranges on the team (in query order either way).
    let mut ranges = Vec::new();
    let mut index = 0;
    for (entity, _, _, len, _, pop, _) in cells
        .contiguous_iter()
        .expect("the growth components are stored in tables")
    {
        for lo in (0..entity.len()).step_by(PASS_CHUNK) {
            let hi = (lo + PASS_CHUNK).min(entity.len());
            ranges.push((index + lo, &entity[lo..hi], &len[lo..hi], &pop[lo..hi]));
        }
        index += entity.len();
    }
    // The packed order puts the cells without a growth rate first
    // (`crate::engine::in_packed_order`): the growing cells' packed
    // indices start after them.
    let offset = packed.len().saturating_sub(index);
    let pool = crate::mechanics::pool_for(workers.pool.as_ref(), index);
    let due: Vec<(usize, Entity)> = map_items(pool, ranges, |(from, entity, len, pop)| {
        let mut due = Vec::new();
        for (k, (l, p)) in len.iter().zip(pop).enumerate() {
            if l.0 >= populations.get(p.0).division_length {
                due.push((from + k, entity[k]));
            }
        }
        due
    })
    .into_iter()
    .flatten()
    .collect();
    for (index, entity) in due {
        let Ok((entity, mut pos, theta, mut len, mut rate, pop, mut id)) = cells.get_mut(entity)
        else {
            unreachable!("a cell found in the query's tables is in the query");
        };
        let info = populations.get(pop.0);
        let mean = info.mean_rate.unwrap_or(rate.0);
        let mother = Mother {
            id: id.id,
            pos: pos.0,
            theta: theta.0,
            len: len.0,
            rate: rate.0,
        };
        let daughters = match divide(seed.0, &mother, mean, populations.redraw) {
            Ok(d) => d,
            Err(e) => {
                failure.0.get_or_insert(e.0);
                return;
            }
        };
        let (daughters, tau) = as_of_division(&mother, daughters, info.division_length);
        let born = clock.t - tau;
        let parent = id.id;
        let [d0, d1] = daughters;
        pos.0 = d0.pos;
        len.0 = d0.len;
        rate.0 = d0.rate;
        *id = CellId {
            id: d0.id,
            parent: Some(parent),
            born,
        };
        let daughter = commands
            .spawn((
                Position(d1.pos),
                Orientation(theta.0),
                Length(d1.len),
                GrowthRate(d1.rate),
                *pop,
                CellId {
                    id: d1.id,
                    parent: Some(parent),
                    born,
                },
            ))
            .id();
        divisions.0.push(crate::neighbour_list::Division {
            mother: entity,
            mother_hint: offset + index,
            daughter,
        });
        count.0 += 1;
        for d in [d0, d1] {
            births.0.push(Birth {
                id: d.id,
                parent: Some(parent),
                population: pop.0,
                born,
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn division_conserves_length_and_daughters_touch() {
        let id = CellId::root_id(0);
        let (pos, theta, len) = (DVec2::new(3.0, -2.0), 0.7, 10.0003);
        let m = Mother {
            id,
            pos,
            theta,
            len,
            rate: 5e-4,
        };
        let [a, b] = divide(9, &m, 5e-4, RateRedraw::BothDaughters).unwrap();
        assert_eq!(a.len + b.len, len);
        let axis = DVec2::new(theta.cos(), theta.sin());
        // Tips facing each other: a's front tip and b's back tip coincide at r.
        let a_front = a.pos + 0.5 * a.len * axis;
        let b_back = b.pos - 0.5 * b.len * axis;
        assert!((a_front - pos).length() < 1e-12);
        assert!((b_back - pos).length() < 1e-12);
        for r in [a.rate, b.rate] {
            assert!((2.5e-4..7.5e-4).contains(&r));
        }
        assert_ne!(a.rate, b.rate);
    }

    #[test]
    fn a_late_division_is_dated_and_grown_from_the_exact_division_time() {
        let (pos, theta, rate) = (DVec2::new(1.0, 2.0), 0.3, 5e-4);
        let (big_l, tau) = (10.0, 40.0);
        let m = Mother {
            id: CellId::root_id(2),
            pos,
            theta,
            len: big_l + rate * tau,
            rate,
        };
        let halves = divide(3, &m, rate, RateRedraw::BothDaughters).unwrap();
        let ([a, b], late) = as_of_division(&m, halves, big_l);
        assert!((late - tau).abs() < 1e-9 * tau);
        for (d, h) in [(a, halves[0]), (b, halves[1])] {
            assert_eq!(d.rate, h.rate);
            assert!((d.len - (0.5 * big_l + d.rate * tau)).abs() < 1e-12);
        }
        // The daughters keep the mother's outer tips.
        let axis = DVec2::new(theta.cos(), theta.sin());
        assert!((a.pos - 0.5 * a.len * axis - (pos - 0.5 * m.len * axis)).length() < 1e-12);
        assert!((b.pos + 0.5 * b.len * axis - (pos + 0.5 * m.len * axis)).length() < 1e-12);
        // On time, nothing changes.
        let exact = Mother { len: big_l, ..m };
        let halves = divide(3, &exact, rate, RateRedraw::BothDaughters).unwrap();
        assert_eq!(as_of_division(&exact, halves, big_l), (halves, 0.0));
    }

    #[test]
    fn draws_depend_only_on_seed_and_id() {
        let id = CellId::root_id(4);
        let m = Mother {
            id,
            pos: DVec2::ZERO,
            theta: 0.0,
            len: 2.0,
            rate: 0.8,
        };
        let run = |seed| divide(seed, &m, 1.0, RateRedraw::BothDaughters).unwrap();
        assert_eq!(run(1), run(1));
        assert_ne!(run(1)[0].rate, run(2)[0].rate);
        let one = divide(1, &m, 1.0, RateRedraw::OneDaughter).unwrap();
        assert_eq!(one[0].rate, 0.8);
        assert!((0.5..1.5).contains(&one[1].rate));
    }
}

#[cfg(test)]
mod clock_tests {
    use super::*;

    #[test]
    fn compensated_time_is_the_rounded_product() {
        let mut c = SimClock::default();
        for _ in 0..5000 {
            c.advance(0.05);
        }
        assert_eq!(c.t, 250.0);
        assert_eq!(c.step, 5000);
    }
}
