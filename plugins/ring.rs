//! Rings of tangential rods around whatever the plugins before them placed:
//! the passive tracer ring of the paper's Fig. 6A–B (`tracer_ring`) and the
//! growing ring of the annulus, Fig. 6C–D (`ring`).
//!
//! The rods' centres lie on a circle of radius `r`, each rod tangential,
//! evenly spaced and end to end without overlaps. By default `r` is the
//! paper's rule `r = 3 √(N d² ā / π)`, with `N` the cells already placed and
//! `ā` their mean aspect ratio (for a droplet of one population, the annulus
//! rule `3 √(N d² a_inner / π)`), centred on the mean of their centres; and
//! the ring holds as many rods as fit.

use crate::components::{Population, Position};
use crate::geometry::closest_points_segments;
use crate::placement::spawn_root;
use crate::scenario::{ScenarioContext, ScenarioPlugin};
use bevy_ecs::prelude::*;
use glam::DVec2;
use serde::{Deserialize, Serialize};
use std::f64::consts::{FRAC_PI_2, PI, TAU};

/// A ring of tangential rods of one population.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Ring {
    /// Population of the rods (required for `ring`; `tracer_ring` defaults to
    /// the scenario's first passive population).
    pub population: Option<String>,
    /// Radius of the circle through the rods' centres, in `d` (default: the
    /// paper's rule `3 √(N d² ā / π)` of the cells placed before).
    pub radius: Option<f64>,
    /// Centre (default: the mean centre of the cells placed before, or the origin).
    pub centre: Option<(f64, f64)>,
    /// Number of rods (default: as many as fit end to end).
    pub count: Option<usize>,
    /// Rod length in `d` (default: `L_X` for a passive population, `L_X/2`,
    /// a newborn's length, for a growing one).
    pub length: Option<f64>,
}

/// The most rods of length `l` (width `d`) that fit tangentially on a circle
/// of radius `r` without overlapping, by checking neighbouring rods' axes.
pub fn ring_capacity(r: f64, l: f64, d: f64) -> usize {
    let h = 0.5 * (l - d).max(0.0);
    let fits = |n: usize| {
        if n < 2 {
            return true;
        }
        let step = TAU / n as f64;
        let rod = |phi: f64| {
            (
                r * DVec2::new(phi.cos(), phi.sin()),
                DVec2::new(-phi.sin(), phi.cos()),
            )
        };
        let (c0, u0) = rod(0.0);
        let (c1, u1) = rod(step);
        let cp = closest_points_segments(c0, u0, h, c1, u1, h);
        (cp.on_a - cp.on_b).length() >= d * (1.0 + 1e-9)
    };
    let mut n = ((TAU * r / l.max(d)).floor() as usize).saturating_add(1);
    while n > 0 && !fits(n) {
        n -= 1;
    }
    n
}

impl Ring {
    fn resolve_population(
        &mut self,
        ctx: &ScenarioContext,
        passive_only: bool,
    ) -> Result<u16, String> {
        let pops = ctx.populations;
        if self.population.is_none() && passive_only {
            self.population = pops
                .list
                .iter()
                .find(|p| p.mean_rate.is_none())
                .map(|p| p.name.clone());
        }
        let name = self.population.clone().ok_or_else(|| {
            if passive_only {
                "the scenario has no passive population for the tracers: add one, e.g. (name: \"P\", aspect_ratio: 6, passive: true)".to_string()
            } else {
                "population must name the ring's population".to_string()
            }
        })?;
        let index = pops.index_of(&name).ok_or_else(|| {
            let known: Vec<_> = pops.list.iter().map(|p| p.name.as_str()).collect();
            format!("population {name:?} is not defined (the scenario has {known:?})")
        })?;
        if passive_only && pops.get(index).mean_rate.is_some() {
            return Err(format!(
                "population {name:?} grows; tracers must be a passive population (passive: true), or use `ring` for a growing ring"
            ));
        }
        Ok(index)
    }

    fn check(&self, ctx: &ScenarioContext, index: u16) -> Result<(), String> {
        let info = ctx.populations.get(index);
        if let Some(r) = self.radius
            && !(r.is_finite() && r > 0.0)
        {
            return Err(format!("radius must be a finite number > 0 (got {r})"));
        }
        if let Some(l) = self.length
            && !(l.is_finite() && l > 0.0 && l <= info.division_length)
        {
            return Err(format!(
                "length must be in (0, {}] (the population's division length; got {l})",
                info.division_length
            ));
        }
        if let Some(c) = self.centre
            && !(c.0.is_finite() && c.1.is_finite())
        {
            return Err(format!("centre must be finite (got {c:?})"));
        }
        if self.count == Some(0) {
            return Err("count must be at least 1".into());
        }
        Ok(())
    }

    /// Fill in every default from the cells already in `world` and spawn the ring.
    pub fn place_ring(&mut self, world: &mut World, ctx: &ScenarioContext) -> Result<(), String> {
        let index = ctx
            .populations
            .index_of(self.population.as_deref().unwrap_or(""))
            .ok_or("population was not resolved")?;
        let info = ctx.populations.get(index).clone();
        let d = ctx.physics.width;
        let mut placed = world.query::<(&Position, &Population)>();
        let (mut n, mut sum, mut aspect) = (0usize, DVec2::ZERO, 0.0);
        for (p, pop) in placed.iter(world) {
            n += 1;
            sum += p.0;
            aspect += ctx.populations.get(pop.0).division_length / d;
        }
        let centre = *self.centre.get_or_insert_with(|| {
            let c = if n > 0 { sum / n as f64 } else { DVec2::ZERO };
            (c.x, c.y)
        });
        let radius = match self.radius {
            Some(r) => r,
            None if n > 0 => {
                let r = 3.0 * (n as f64 * d * d * (aspect / n as f64) / PI).sqrt();
                *self.radius.insert(r)
            }
            None => {
                return Err(
                    "no cells were placed before the ring, so its radius must be given".into(),
                );
            }
        };
        let length = *self.length.get_or_insert(match info.mean_rate {
            None => info.division_length,
            Some(_) => 0.5 * info.division_length,
        });
        let fit = ring_capacity(radius, length, d);
        let count = *self.count.get_or_insert(fit);
        if fit < 3 || count > fit {
            return Err(format!(
                "a ring of radius {radius:.3} d is too small for {} rods of length {length} d: at most {fit} fit end to end without overlapping{}",
                if count > fit {
                    count.to_string()
                } else {
                    "3 or more".into()
                },
                if fit < 3 {
                    "; give a larger radius"
                } else {
                    ""
                }
            ));
        }
        let c = DVec2::new(centre.0, centre.1);
        for k in 0..count {
            let phi = TAU * k as f64 / count as f64;
            let pos = c + radius * DVec2::new(phi.cos(), phi.sin());
            spawn_root(world, pos, (phi + FRAC_PI_2).rem_euclid(PI), length, index)?;
        }
        Ok(())
    }
}

impl ScenarioPlugin for Ring {
    fn resolve(&mut self, ctx: &ScenarioContext) -> Result<(), String> {
        let index = self.resolve_population(ctx, false)?;
        self.check(ctx, index)
    }

    fn place(&mut self, world: &mut World, ctx: &ScenarioContext) -> Result<(), String> {
        self.place_ring(world, ctx)
    }
}

/// The paper's ring of passive tracers (Fig. 6A–B): a [`Ring`] whose
/// population must be passive (default: the first passive population) and
/// whose rods have that population's length. Tracers carry no growth components.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct TracerRing(pub Ring);

impl ScenarioPlugin for TracerRing {
    fn resolve(&mut self, ctx: &ScenarioContext) -> Result<(), String> {
        let index = self.0.resolve_population(ctx, true)?;
        self.0.check(ctx, index)
    }

    fn place(&mut self, world: &mut World, ctx: &ScenarioContext) -> Result<(), String> {
        self.0.place_ring(world, ctx)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn capacity_packs_rods_end_to_end() {
        // Disks (l = d) on a big circle: about 2πr/d of them.
        let n = ring_capacity(100.0, 1.0, 1.0);
        assert!((625..=629).contains(&n), "{n}");
        // Rods of length 6 on r = 20: about 2π·20/6 ≈ 20.9. The capacity is
        // exact: neighbours just clear each other at n and overlap at n + 1
        // (distance of sampled axis points).
        let n = ring_capacity(20.0, 6.0, 1.0);
        assert!((19..=21).contains(&n), "{n}");
        let gap = |n: usize| {
            let step = TAU / n as f64;
            let axis = |phi: f64, s: f64| {
                20.0 * DVec2::new(phi.cos(), phi.sin()) + s * DVec2::new(-phi.sin(), phi.cos())
            };
            let samples: Vec<f64> = (0..=400).map(|k| -2.5 + 5.0 * k as f64 / 400.0).collect();
            samples
                .iter()
                .flat_map(|&s| {
                    samples
                        .iter()
                        .map(move |&t| (axis(0.0, s) - axis(step, t)).length())
                })
                .fold(f64::INFINITY, f64::min)
        };
        assert!(gap(n) >= 1.0 - 1e-3, "{n} rods: gap {}", gap(n));
        assert!(gap(n + 1) < 1.0, "{} rods: gap {}", n + 1, gap(n + 1));
        // Too small a circle holds fewer than 3.
        assert!(ring_capacity(1.0, 6.0, 1.0) < 3);
    }
}
