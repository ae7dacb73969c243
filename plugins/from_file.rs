//! Cells from a snapshot file: restart from any frame of a run, or start
//! from an initial condition made in another tool.
//!
//! The file is a CSV in the schema `colony` writes to
//! `snapshots/frame_NNNNN.csv`. Required columns: `x, y, theta, length,
//! population` (lengths in `d`, `theta` in radians, `population` a name the
//! scenario defines). Optional: `id` and `parent` (kept, so a restart keeps
//! its lineage; later plugins' cells get ids above them) and `growth_rate`
//! (kept for growing populations; an empty, `NaN` or absent one is drawn). Other
//! columns are ignored. A relative `path` is relative to the scenario file's
//! folder. The restarted run's clock starts again at `t = 0`.

use crate::mechanics::{ContactLaw, for_each_contact};
use crate::neighbours::{CellState, NeighbourGrid};
use crate::placement::{CellSpec, spawn_cell};
use crate::scenario::{ScenarioContext, ScenarioPlugin};
use crate::snapshot::{Frame, FrameError};
use bevy_ecs::prelude::*;
use glam::DVec2;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Settings of `cells_from_file`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CellsFromFile {
    /// The snapshot CSV (required).
    pub path: String,
    /// Keep the file's `id` and `parent` columns when present (default true).
    pub keep_ids: bool,
    /// Largest overlap between two cells of the file, in `d` (default: the
    /// scenario's `guard.max_overlap`, 0.5 unless set; a run never writes a
    /// state past its own guard). A run's own snapshots overlap by up to
    /// ~0.2 d at 25,000 cells (the droplet, forward Euler at the paper's
    /// step); overlaps deeper than the guard allows mean a broken input,
    /// or one the run's first step would refuse.
    pub max_overlap: Option<f64>,
    #[serde(skip)]
    cells: Vec<CellSpec>,
}

impl Default for CellsFromFile {
    fn default() -> Self {
        Self {
            path: String::new(),
            keep_ids: true,
            max_overlap: None,
            cells: Vec::new(),
        }
    }
}

/// Read the cells of snapshot `path` for the scenario's populations.
pub fn read_snapshot(
    path: &Path,
    ctx: &ScenarioContext,
    keep_ids: bool,
) -> Result<Vec<CellSpec>, String> {
    read_cells(path, ctx, keep_ids).map(|(cells, _)| cells)
}

/// [`read_snapshot`], with the file's line of each cell.
fn read_cells(
    path: &Path,
    ctx: &ScenarioContext,
    keep_ids: bool,
) -> Result<(Vec<CellSpec>, Vec<u64>), String> {
    let name = path.display();
    let frame = Frame::read(path).map_err(|e| e.to_string())?;
    let in_file = |e: &FrameError| e.in_file(path);
    let rates = frame.number_column("growth_rate").map_err(in_file)?;
    let (ids, parents) = if keep_ids {
        (
            frame.id().map_err(in_file)?,
            frame.parent().map_err(in_file)?,
        )
    } else {
        (None, None)
    };
    let mut cells = Vec::with_capacity(frame.len());
    let mut seen = std::collections::HashSet::new();
    for k in 0..frame.len() {
        let line = frame.lines[k];
        let len = frame.length[k];
        if len <= 0.0 {
            return Err(format!("{name}:{line}: column `length`: {len} must be > 0"));
        }
        let pop_name = &frame.population[k];
        let pop = ctx.populations.index_of(pop_name).ok_or_else(|| {
            let known: Vec<_> = ctx
                .populations
                .list
                .iter()
                .map(|p| p.name.as_str())
                .collect();
            format!("{name}:{line}: population {pop_name:?} is not one of the scenario's {known:?}")
        })?;
        let identity = match ids.and_then(|ids| ids[k]) {
            Some(id) => {
                if !seen.insert(id) {
                    return Err(format!("{name}:{line}: id {id} appears twice"));
                }
                Some((id, parents.and_then(|p| p[k])))
            }
            None => None,
        };
        // An empty rate (NaN) is drawn.
        let rate = match rates.map(|r| r[k]) {
            Some(g) if g.is_nan() => None,
            None => None,
            Some(g) if !g.is_finite() => {
                return Err(format!(
                    "{name}:{line}: column `growth_rate`: {g} is not finite"
                ));
            }
            Some(g) if g < 0.0 => {
                return Err(format!(
                    "{name}:{line}: column `growth_rate`: {g} must be ≥ 0"
                ));
            }
            Some(g) => Some(g),
        };
        cells.push(CellSpec {
            pos: DVec2::new(frame.x[k], frame.y[k]),
            theta: frame.theta[k],
            len,
            pop,
            identity,
            rate,
        });
    }
    if cells.is_empty() {
        return Err(format!("{name}: the file holds zero cells"));
    }
    Ok((cells, frame.lines))
}

/// The deepest overlap between two of `cells`, with their indices, if any exceeds `limit`.
fn deepest_overlap(
    cells: &[CellSpec],
    ctx: &ScenarioContext,
    limit: f64,
) -> Option<(usize, usize, f64)> {
    let d = ctx.physics.width;
    let mut state = CellState::default();
    for c in cells {
        state.push(Entity::PLACEHOLDER, c.pos, c.theta, c.len, 0.0, c.pop);
    }
    let mut grid = NeighbourGrid::default();
    grid.rebuild(&state, d).ok()?;
    let law = ContactLaw::from_physics(ctx.physics);
    let mut worst: Option<(usize, usize, f64)> = None;
    for_each_contact(&grid, &law, |i, j, c| {
        if c.overlap > limit && worst.is_none_or(|w| c.overlap > w.2) {
            worst = Some((i.min(j), i.max(j), c.overlap));
        }
    });
    worst
}

impl ScenarioPlugin for CellsFromFile {
    fn resolve(&mut self, ctx: &ScenarioContext) -> Result<(), String> {
        if self.path.is_empty() {
            return Err("path must name a snapshot CSV file".into());
        }
        let from_guard = self.max_overlap.is_none();
        let max_overlap = *self.max_overlap.get_or_insert(ctx.guard.max_overlap);
        if !(max_overlap.is_finite() && max_overlap >= 0.0) {
            return Err(format!(
                "max_overlap must be a finite number ≥ 0 (got {max_overlap})"
            ));
        }
        let path = ctx.base_dir.join(&self.path);
        // Record where the file really is, so run.ron works from anywhere.
        let path = std::fs::canonicalize(&path)
            .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
        self.path = path.display().to_string();
        let (cells, lines) = read_cells(&path, ctx, self.keep_ids)?;
        self.cells = cells;
        if let Some((i, j, h)) = deepest_overlap(&self.cells, ctx, max_overlap) {
            return Err(format!(
                "{}: the cells on lines {} and {} overlap by {h:.3} d, more than max_overlap = {max_overlap} d{}",
                self.path,
                lines[i],
                lines[j],
                if from_guard {
                    " (by default the scenario's guard.max_overlap)"
                } else {
                    ""
                }
            ));
        }
        Ok(())
    }

    fn place(&mut self, world: &mut World, _ctx: &ScenarioContext) -> Result<(), String> {
        // The cells are placed once; their copy here would only hold memory
        // (80 B per cell) for the whole run.
        for spec in std::mem::take(&mut self.cells) {
            spawn_cell(world, spec)?;
        }
        Ok(())
    }
}
