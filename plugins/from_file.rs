//! Cells from a snapshot file: restart from any frame of a run, or start
//! from an initial condition made in another tool.
//!
//! The file is a CSV in the schema `colony` writes to
//! `snapshots/frame_NNNNN.csv`. Required columns: `x, y, theta, length,
//! population` (lengths in `d`, `theta` in radians, `population` a name the
//! scenario defines). Optional: `id` and `parent` (kept, so a restart keeps
//! its lineage; later plugins' cells get ids above them) and `growth_rate`
//! (kept for growing populations; an empty or absent one is drawn). Other
//! columns are ignored. A relative `path` is relative to the scenario file's
//! folder. The restarted run's clock starts again at `t = 0`.

use crate::mechanics::{ContactLaw, for_each_contact};
use crate::neighbours::{CellState, NeighbourGrid};
use crate::placement::{CellSpec, spawn_cell};
use crate::scenario::{ScenarioContext, ScenarioPlugin};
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
    let name = path.display();
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_path(path)
        .map_err(|e| format!("cannot read {name}: {e}"))?;
    let headers = reader
        .headers()
        .map_err(|e| format!("{name}: {e}"))?
        .clone();
    let column = |c: &str| headers.iter().position(|h| h == c);
    let mut required = [0usize; 5];
    for (slot, c) in required
        .iter_mut()
        .zip(["x", "y", "theta", "length", "population"])
    {
        *slot = column(c).ok_or_else(|| {
            format!(
                "{name}: missing column `{c}` (the file has: {}; needed: x, y, theta, length, population)",
                headers.iter().collect::<Vec<_>>().join(", ")
            )
        })?;
    }
    let (id_col, parent_col, rate_col) = (column("id"), column("parent"), column("growth_rate"));
    let mut cells = Vec::new();
    let mut seen = std::collections::HashSet::new();
    for record in reader.records() {
        let record = record.map_err(|e| format!("{name}: {e}"))?;
        let line = record.position().map_or(0, |p| p.line());
        let field = |i: usize| record.get(i).unwrap_or("");
        let number = |i: usize, c: &str| -> Result<f64, String> {
            let v: f64 = field(i).parse().map_err(|_| {
                format!(
                    "{name}:{line}: column `{c}`: {:?} is not a number",
                    field(i)
                )
            })?;
            if v.is_finite() {
                Ok(v)
            } else {
                Err(format!("{name}:{line}: column `{c}`: {v} is not finite"))
            }
        };
        let [xc, yc, tc, lc, pc] = required;
        let (x, y, theta, len) = (
            number(xc, "x")?,
            number(yc, "y")?,
            number(tc, "theta")?,
            number(lc, "length")?,
        );
        if len <= 0.0 {
            return Err(format!("{name}:{line}: column `length`: {len} must be > 0"));
        }
        let pop_name = field(pc);
        let pop = ctx.populations.index_of(pop_name).ok_or_else(|| {
            let known: Vec<_> = ctx
                .populations
                .list
                .iter()
                .map(|p| p.name.as_str())
                .collect();
            format!("{name}:{line}: population {pop_name:?} is not one of the scenario's {known:?}")
        })?;
        let int = |i: Option<usize>, c: &str| -> Result<Option<u64>, String> {
            match i.map(field) {
                None | Some("") => Ok(None),
                Some(v) => v
                    .parse()
                    .map(Some)
                    .map_err(|_| format!("{name}:{line}: column `{c}`: {v:?} is not a cell id")),
            }
        };
        let identity = if keep_ids {
            match int(id_col, "id")? {
                Some(id) => {
                    if !seen.insert(id) {
                        return Err(format!("{name}:{line}: id {id} appears twice"));
                    }
                    Some((id, int(parent_col, "parent")?))
                }
                None => None,
            }
        } else {
            None
        };
        let rate = match rate_col.map(field) {
            None | Some("") => None,
            Some(_) => {
                let g = number(rate_col.unwrap_or(0), "growth_rate")?;
                if g < 0.0 {
                    return Err(format!(
                        "{name}:{line}: column `growth_rate`: {g} must be ≥ 0"
                    ));
                }
                Some(g)
            }
        };
        cells.push(CellSpec {
            pos: DVec2::new(x, y),
            theta,
            len,
            pop,
            identity,
            rate,
        });
    }
    if cells.is_empty() {
        return Err(format!("{name}: the file holds zero cells"));
    }
    Ok(cells)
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
        self.cells = read_snapshot(&path, ctx, self.keep_ids)?;
        if let Some((i, j, h)) = deepest_overlap(&self.cells, ctx, max_overlap) {
            // Data rows start on line 2.
            return Err(format!(
                "{}: the cells on lines {} and {} overlap by {h:.3} d, more than max_overlap = {max_overlap} d{}",
                self.path,
                i + 2,
                j + 2,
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
