//! The well-mixed droplet (paper, Methods): `N_X` cells of each population
//! at uniformly random positions in a disk, with uniformly random
//! orientations and a tiny initial length, then grown with contact forces
//! (no division) until each reaches half its division length `L_X/2`. That
//! moment is `t = 0`.
//!
//! The disk's area is `Σ_X N_X d L_X / 2` (the paper's `50 d (L_A+L_B)/4` for
//! 25 + 25 cells, read as an area: we use the radius of a disk of that
//! area). Pre-growth lengthens every cell by `L_X · growth_per_step` per
//! relaxation step (the authors' `L_X/5000`), about 2,500 steps. Then
//! `settle_steps` (2000) more relaxation steps without growth leave the
//! droplet relaxed at `t = 0` (pre-growth is 5,000 times faster than real
//! growth, so it ends compressed: without settling, the first steps of a
//! run move cells by up to 0.16 d per step at `dt = 0.8`, and a large-step
//! method trips the per-step move guard before it has begun).
//!
//! A relaxation step is a forward-Euler step of `pregrowth_dt` whose moves
//! are capped at `max_displacement` (in `d`) per rod: the randomly placed
//! cells start with deep overlaps and a tiny length (so a huge mobility
//! `1/(ζ l)`), and an uncapped step would fling them out of the droplet.

use crate::placement::{Relaxation, RootIds, relax_while_growing, spawn_root};
use crate::scenario::{ScenarioContext, ScenarioPlugin};
use bevy_ecs::prelude::*;
use glam::DVec2;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};

/// Settings of the well-mixed droplet.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Droplet {
    /// Cells per population name (default: 25 of every growing population).
    pub counts: BTreeMap<String, usize>,
    /// Centre of the disk in `d` (default the origin).
    pub centre: (f64, f64),
    /// Disk radius in `d` (default `√(Σ N_X d L_X / (2π))`).
    pub radius: Option<f64>,
    /// Length of each cell when placed, in `d` (default 0.01).
    pub initial_length: f64,
    /// Growth per relaxation step as a fraction of `L_X` (default 1/5000).
    pub growth_per_step: f64,
    /// Step of each relaxation step, in time units (default 0.005).
    pub pregrowth_dt: f64,
    /// Largest move of any point of a rod per relaxation step, in `d` (default 0.05).
    pub max_displacement: f64,
    /// Relaxation steps without growth after pre-growth (default 2000, 10
    /// time units, several relaxation times of the contacts), so that `t = 0`
    /// is a relaxed droplet; 0 is the paper's procedure to the letter.
    pub settle_steps: usize,
}

impl Default for Droplet {
    fn default() -> Self {
        Self {
            counts: BTreeMap::new(),
            centre: (0.0, 0.0),
            radius: None,
            initial_length: 0.01,
            growth_per_step: 1.0 / 5000.0,
            pregrowth_dt: 0.005,
            max_displacement: 0.05,
            settle_steps: 2000,
        }
    }
}

/// Stream of the droplet's placement generator (distinct from cells' streams).
const PLACEMENT_STREAM: u64 = 0x0D20_91E7;

impl ScenarioPlugin for Droplet {
    fn resolve(&mut self, ctx: &ScenarioContext) -> Result<(), String> {
        let pops = &ctx.populations.list;
        if self.counts.is_empty() {
            for p in pops.iter().filter(|p| p.mean_rate.is_some()) {
                self.counts.insert(p.name.clone(), 25);
            }
        }
        let mut area = 0.0;
        for (name, &n) in &self.counts {
            let Some(i) = ctx.populations.index_of(name) else {
                let known: Vec<_> = pops.iter().map(|p| p.name.as_str()).collect();
                return Err(format!(
                    "counts names population {name:?}, which the scenario does not define (it has {known:?})"
                ));
            };
            let info = ctx.populations.get(i);
            if info.mean_rate.is_none() {
                return Err(format!(
                    "counts names passive population {name:?}; a droplet holds growing cells"
                ));
            }
            area += n as f64 * ctx.physics.width * info.division_length / 2.0;
        }
        if self.counts.values().sum::<usize>() == 0 {
            return Err("counts must place at least one cell (got zero cells)".into());
        }
        let finite = |x: f64| x.is_finite();
        if !(finite(self.centre.0) && finite(self.centre.1)) {
            return Err(format!("centre must be finite (got {:?})", self.centre));
        }
        let radius = *self
            .radius
            .get_or_insert((area / std::f64::consts::PI).sqrt());
        if !(radius.is_finite() && radius > 0.0) {
            return Err(format!("radius must be a finite number > 0 (got {radius})"));
        }
        if !(self.initial_length.is_finite() && self.initial_length > 0.0) {
            return Err(format!(
                "initial_length must be a finite number > 0 (got {})",
                self.initial_length
            ));
        }
        if !(self.growth_per_step.is_finite()
            && self.growth_per_step > 0.0
            && self.growth_per_step <= 0.5)
        {
            return Err(format!(
                "growth_per_step must be in (0, 0.5] (got {})",
                self.growth_per_step
            ));
        }
        if !(self.pregrowth_dt.is_finite() && self.pregrowth_dt > 0.0) {
            return Err(format!(
                "pregrowth_dt must be a finite number > 0 (got {})",
                self.pregrowth_dt
            ));
        }
        if !(self.max_displacement.is_finite() && self.max_displacement > 0.0) {
            return Err(format!(
                "max_displacement must be a finite number > 0 (got {})",
                self.max_displacement
            ));
        }
        for name in self.counts.keys() {
            let l = ctx
                .populations
                .get(ctx.populations.index_of(name).unwrap_or(0))
                .division_length;
            if self.initial_length > l / 2.0 {
                return Err(format!(
                    "initial_length {} exceeds half the division length of population {name:?} ({})",
                    self.initial_length,
                    l / 2.0
                ));
            }
        }
        Ok(())
    }

    fn place(&mut self, world: &mut World, ctx: &ScenarioContext) -> Result<(), String> {
        let pops = ctx.populations;
        let radius = self.radius.ok_or("radius was not resolved")?;
        let centre = DVec2::new(self.centre.0, self.centre.1);
        // Seeded by the run seed and the first root index this droplet hands
        // out, so two droplets in one scenario get different placements.
        let first_root = world.get_resource::<RootIds>().map_or(0, |r| r.0);
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(crate::growth::mix64(
            crate::growth::mix64(ctx.seed ^ PLACEMENT_STREAM) ^ first_root,
        ));
        // Place in the population table's order (deterministic, unlike a map's).
        let mut targets: HashMap<Entity, (f64, f64)> = HashMap::new();
        for (index, info) in pops.list.iter().enumerate() {
            let n = self.counts.get(&info.name).copied().unwrap_or(0);
            for _ in 0..n {
                let r = radius * rng.random::<f64>().sqrt();
                let phi = std::f64::consts::TAU * rng.random::<f64>();
                let theta = std::f64::consts::PI * rng.random::<f64>();
                let pos = centre + r * DVec2::new(phi.cos(), phi.sin());
                let e = spawn_root(world, pos, theta, self.initial_length, index as u16)?;
                let l = info.division_length;
                targets.insert(e, (0.5 * l, l * self.growth_per_step));
            }
        }
        let max_steps = targets
            .values()
            .map(|&(target, per)| ((target - self.initial_length) / per).ceil() as usize + 1)
            .max()
            .unwrap_or(0)
            + self.settle_steps;
        let mut settle_left = self.settle_steps;
        relax_while_growing(
            world,
            Relaxation {
                dt: self.pregrowth_dt,
                max_displacement: self.max_displacement,
            },
            |entities, lengths| {
                let mut growing = false;
                for (e, l) in entities.iter().zip(lengths.iter_mut()) {
                    if let Some(&(target, per)) = targets.get(e)
                        && *l < target
                    {
                        *l = (*l + per).min(target);
                        growing = true;
                    }
                }
                if growing {
                    return true;
                }
                // Grown: settle, then stop.
                settle_left = settle_left.saturating_sub(1);
                settle_left > 0
            },
            max_steps,
        )?;
        Ok(())
    }
}
