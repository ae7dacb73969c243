//! A single founder cell: the colony grows from one cell of one population.
//! Written only against the public plugin interface (see `plugins/README.md`).

use crate::placement::spawn_root;
use crate::scenario::{ScenarioContext, ScenarioPlugin};
use bevy_ecs::prelude::*;
use glam::DVec2;
use serde::{Deserialize, Serialize};

/// Settings of the single founder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SingleFounder {
    /// Population of the founder (default: the scenario's first growing population).
    pub population: Option<String>,
    /// Centre in `d` (default the origin).
    pub position: (f64, f64),
    /// Axis angle in radians (default 0).
    pub angle: f64,
    /// Length in `d` (default half the division length, a newborn).
    pub length: Option<f64>,
}

impl Default for SingleFounder {
    fn default() -> Self {
        Self {
            population: None,
            position: (0.0, 0.0),
            angle: 0.0,
            length: None,
        }
    }
}

impl ScenarioPlugin for SingleFounder {
    fn resolve(&mut self, ctx: &ScenarioContext) -> Result<(), String> {
        let pops = ctx.populations;
        let name = match &self.population {
            Some(n) => n.clone(),
            None => pops
                .list
                .iter()
                .find(|p| p.mean_rate.is_some())
                .map(|p| p.name.clone())
                .ok_or("the scenario has no growing population")?,
        };
        let index = pops
            .index_of(&name)
            .ok_or_else(|| format!("population {name:?} is not defined"))?;
        let info = pops.get(index);
        if info.mean_rate.is_none() {
            return Err(format!(
                "population {name:?} is passive; a founder must grow"
            ));
        }
        let l = *self.length.get_or_insert(0.5 * info.division_length);
        if !(l.is_finite() && l > 0.0 && l < info.division_length) {
            return Err(format!(
                "length must be in (0, {}) (got {l})",
                info.division_length
            ));
        }
        if !(self.position.0.is_finite() && self.position.1.is_finite() && self.angle.is_finite()) {
            return Err("position and angle must be finite".into());
        }
        self.population = Some(name);
        Ok(())
    }

    fn place(&mut self, world: &mut World, ctx: &ScenarioContext) -> Result<(), String> {
        let name = self
            .population
            .as_deref()
            .ok_or("population was not resolved")?;
        let index = ctx.populations.index_of(name).ok_or("unknown population")?;
        let pos = DVec2::new(self.position.0, self.position.1);
        spawn_root(world, pos, self.angle, self.length.unwrap_or(1.0), index)?;
        Ok(())
    }
}
