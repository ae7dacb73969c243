//! The annulus of the paper's Fig. 6C–D: a well-mixed droplet of `N` cells
//! of one population inside a tangential ring of growing cells of another,
//! of radius `r = 3 √(N d² a_inner / π)`.
//!
//! It is exactly a [`Droplet`] of the inner population centred on `centre`
//! followed by a [`Ring`] of the outer one at this radius centred on the
//! same point (a plain `ring` after a `droplet` would instead centre on the
//! droplet's mean cell position, a fraction of `d` away).

use super::droplet::Droplet;
use super::ring::Ring;
use crate::scenario::{ScenarioContext, ScenarioPlugin};
use bevy_ecs::prelude::*;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Settings of the annulus.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Annulus {
    /// Population of the droplet inside (default `"A"`).
    pub inner: String,
    /// Population of the ring (default `"B"`).
    pub outer: String,
    /// Cells in the droplet (default 50).
    pub inner_count: usize,
    /// Ring radius in `d` (default `3 √(N d² a_inner / π)`).
    pub radius: Option<f64>,
    /// Centre of droplet and ring (default the origin).
    pub centre: (f64, f64),
}

impl Default for Annulus {
    fn default() -> Self {
        Self {
            inner: "A".into(),
            outer: "B".into(),
            inner_count: 50,
            radius: None,
            centre: (0.0, 0.0),
        }
    }
}

impl Annulus {
    fn parts(&self) -> (Droplet, Ring) {
        let droplet = Droplet {
            counts: [(self.inner.clone(), self.inner_count)].into(),
            centre: self.centre,
            ..Droplet::default()
        };
        let ring = Ring {
            population: Some(self.outer.clone()),
            radius: self.radius,
            centre: Some(self.centre),
            ..Ring::default()
        };
        (droplet, ring)
    }
}

impl ScenarioPlugin for Annulus {
    fn resolve(&mut self, ctx: &ScenarioContext) -> Result<(), String> {
        if self.inner == self.outer {
            return Err(format!(
                "inner and outer must be different populations (both are {:?})",
                self.inner
            ));
        }
        if self.inner_count == 0 {
            return Err("inner_count must be at least 1 (got zero cells)".into());
        }
        let inner = ctx
            .populations
            .index_of(&self.inner)
            .ok_or_else(|| format!("inner population {:?} is not defined", self.inner))?;
        if ctx.populations.get(inner).mean_rate.is_none() {
            return Err(format!(
                "inner population {:?} is passive; the droplet must grow",
                self.inner
            ));
        }
        let a_inner = ctx.populations.get(inner).division_length / ctx.physics.width;
        let d = ctx.physics.width;
        self.radius
            .get_or_insert(3.0 * (self.inner_count as f64 * d * d * a_inner / PI).sqrt());
        let (mut droplet, mut ring) = self.parts();
        droplet.resolve(ctx)?;
        ring.resolve(ctx)
    }

    fn place(&mut self, world: &mut World, ctx: &ScenarioContext) -> Result<(), String> {
        let (mut droplet, mut ring) = self.parts();
        droplet.resolve(ctx)?;
        ring.resolve(ctx)?;
        droplet.place(world, ctx)?;
        ring.place(world, ctx)
    }
}
