//! Physical parameters and the population table, as resources.
//!
//! | symbol | field | default | meaning |
//! |---|---|---|---|
//! | `d` | [`Physics::width`] | 1 | cell width, the length unit |
//! | `F0` | [`Physics::stiffness`] | 100 | contact stiffness in `F0·d^½·h^{3/2}` |
//! | `ζ` | [`Physics::friction`] | 1 | friction per unit length |
//! | `T` | [`Physics::division_time`] | 1e4 | division time, the unit of every `t/T` |
//! | `k` | [`Physics::parallel_window`] | 1 | near-parallel window, in units of a contact's overlap |

use bevy_ecs::prelude::*;
use serde::{Deserialize, Serialize};

/// The mechanical and growth constants of a run. Every field's default is the paper's value.
#[derive(Resource, Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Physics {
    /// Cell width `d` (default 1): the length unit of every output.
    pub width: f64,
    /// Hertz contact stiffness `F0` (default 100): force `F0·d^½·h^{3/2}` at overlap `h`.
    pub stiffness: f64,
    /// Friction per unit length `ζ` (default 1): a rod of length `l` has drag `ζ l`.
    pub friction: f64,
    /// Division time `T` in time units (default 1e4 = the paper's 2e6 steps of 0.005).
    pub division_time: f64,
    /// Near-parallel window `k` (default [`DEFAULT_PARALLEL_WINDOW`]): two
    /// rods in contact with overlap `h` count as nearly parallel while the
    /// gap between their axes changes by less than `k h` along their shared
    /// stretch, and there the force acts towards the middle of that stretch
    /// (MODEL.md's rule for parallel axes, made continuous; see
    /// [`crate::mechanics::contact`]). 0 gives the exact closest point.
    pub parallel_window: f64,
}

/// The default near-parallel window `k`, in units of the contact's overlap.
pub const DEFAULT_PARALLEL_WINDOW: f64 = 1.0;

impl Default for Physics {
    fn default() -> Self {
        Self {
            width: 1.0,
            stiffness: 100.0,
            friction: 1.0,
            division_time: 1e4,
            parallel_window: DEFAULT_PARALLEL_WINDOW,
        }
    }
}

impl Physics {
    /// The equal-division-time elongation rate `g = L / (2T)` for division length `L`.
    pub fn rate_for_division_length(&self, division_length: f64) -> f64 {
        division_length / (2.0 * self.division_time)
    }

    /// The paper's dimensionless group `g ζ / (F0 L)` for a cell with rate `g` and division length `L`.
    pub fn growth_to_relaxation(&self, rate: f64, division_length: f64) -> f64 {
        rate * self.friction / (self.stiffness * division_length)
    }
}

/// One population: its name, its division length and, when it grows, its mean rate.
#[derive(Clone, Debug, PartialEq)]
pub struct PopulationInfo {
    /// Name used in column names (`n_A`, `radial_order_A`, …).
    pub name: String,
    /// Division length `L_X` (`a_X · d`); for a passive population, its rods' length.
    pub division_length: f64,
    /// Mean elongation rate `g_X`; `None` for passive rods that never grow.
    pub mean_rate: Option<f64>,
}

/// How daughters get their elongation rates at division.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum RateRedraw {
    /// Both daughters draw a new rate from `[g/2, 3g/2]` (the paper's text; default).
    #[default]
    BothDaughters,
    /// Only the second daughter draws; the first keeps the mother's rate (the authors' code).
    OneDaughter,
}

/// The population table, indexed by [`crate::components::Population`].
#[derive(Resource, Clone, Debug, Default)]
pub struct Populations {
    /// The populations in scenario order.
    pub list: Vec<PopulationInfo>,
    /// The rate-redraw rule applied at every division.
    pub redraw: RateRedraw,
}

impl Populations {
    /// The population at `index`.
    pub fn get(&self, index: u16) -> &PopulationInfo {
        &self.list[index as usize]
    }

    /// Index of the population called `name`.
    pub fn index_of(&self, name: &str) -> Option<u16> {
        self.list
            .iter()
            .position(|p| p.name == name)
            .map(|i| i as u16)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_reproduce_the_papers_dimensionless_group() {
        let p = Physics::default();
        for aspect in [2.0, 5.0, 10.0, 15.0] {
            let l = aspect * p.width;
            let g = p.rate_for_division_length(l);
            let group = p.growth_to_relaxation(g, l);
            assert!((group - 5e-7).abs() < 1e-18, "aspect {aspect}: {group}");
        }
    }
}
