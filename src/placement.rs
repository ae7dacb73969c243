//! Tools for scenario plugins: spawning root cells with their identity and
//! initial growth rate, and relaxing overlaps while cells grow (pre-growth).

use crate::components::{CellId, GrowthRate, Length, Orientation, Population, Position};
use crate::engine::Workers;
use crate::growth::{Birth, Births, RunSeed, Stream, cell_rng, draw_rate};
use crate::mechanics::{ContactForces, ContactLaw};
use crate::neighbours::{CellState, NeighbourGrid};
use crate::params::{Physics, Populations};
use bevy_ecs::prelude::*;
use glam::DVec2;

/// The next root index to hand out (see [`CellId::root_id`]).
#[derive(Resource, Default, Debug, Clone, Copy)]
pub struct RootIds(pub u64);

/// Most root cells a run may place (24 bits of the id).
pub const MAX_ROOTS: u64 = 1 << 23;

/// A cell to place, with an identity of its own (a restart) or a fresh one.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CellSpec {
    /// Centre.
    pub pos: DVec2,
    /// Axis angle.
    pub theta: f64,
    /// Tip-to-tip length.
    pub len: f64,
    /// Population index.
    pub pop: u16,
    /// Identity kept from elsewhere (e.g. a snapshot): id and parent. `None`:
    /// a fresh root id.
    pub identity: Option<(u64, Option<u64>)>,
    /// Elongation rate; `None` draws one (for a growing population).
    pub rate: Option<f64>,
}

/// Spawn a root cell (no parent, born at `t = 0`) of population `pop`.
/// A growing population's cell gets a [`GrowthRate`] drawn from
/// `[g/2, 3g/2]` by its own generator; a passive one gets none.
pub fn spawn_root(
    world: &mut World,
    pos: DVec2,
    theta: f64,
    len: f64,
    pop: u16,
) -> Result<Entity, String> {
    spawn_cell(
        world,
        CellSpec {
            pos,
            theta,
            len,
            pop,
            identity: None,
            rate: None,
        },
    )
}

/// Spawn the cell `spec`, born at `t = 0`. With an identity, later fresh
/// root ids start above its root. A growing population's cell gets its given
/// rate or one drawn from `[g/2, 3g/2]`; a passive one never gets a
/// [`GrowthRate`].
pub fn spawn_cell(world: &mut World, spec: CellSpec) -> Result<Entity, String> {
    let mut roots = world.get_resource_or_insert_with(RootIds::default);
    let (id, parent) = match spec.identity {
        Some((id, parent)) => {
            let root = (id >> crate::components::PATH_BITS).saturating_sub(1);
            if id >> crate::components::PATH_BITS == 0 {
                return Err(format!(
                    "id {id} is not a colony cell id (its root part is 0)"
                ));
            }
            roots.0 = roots.0.max(root + 1);
            (id, parent)
        }
        None => {
            if roots.0 >= MAX_ROOTS {
                return Err(format!("a run can place at most {MAX_ROOTS} cells"));
            }
            let id = CellId::root_id(roots.0);
            roots.0 += 1;
            (id, None)
        }
    };
    let seed = world.resource::<RunSeed>().0;
    let mean = world.resource::<Populations>().get(spec.pop).mean_rate;
    let cell = (
        Position(spec.pos),
        Orientation(spec.theta),
        Length(spec.len),
        Population(spec.pop),
        CellId {
            id,
            parent,
            born: 0.0,
        },
    );
    let entity = match mean {
        Some(g) => {
            let rate = spec
                .rate
                .unwrap_or_else(|| draw_rate(&mut cell_rng(seed, id, Stream::InitialRate), g));
            world.spawn((cell, GrowthRate(rate))).id()
        }
        None => world.spawn(cell).id(),
    };
    world.resource_mut::<Births>().0.push(Birth {
        id,
        parent,
        population: spec.pop,
        born: 0.0,
    });
    Ok(entity)
}

/// Every cell in `world`, packed (lengths and positions; rates left 0).
pub fn pack_world(world: &mut World) -> CellState {
    let mut state = CellState::default();
    let mut q = world.query::<(Entity, &Position, &Orientation, &Length, &Population)>();
    for (e, p, o, l, pop) in q.iter(world) {
        state.push(e, p.0, o.0, l.0, 0.0, pop.0);
    }
    state
}

/// Every pair of cells in `world` that overlaps by more than `tolerance`
/// (in `d`), as `(entity, entity, overlap)`, deepest first.
pub fn overlapping_pairs(world: &mut World, tolerance: f64) -> Vec<(Entity, Entity, f64)> {
    let physics = world.resource::<Physics>().clone();
    let law = ContactLaw::from_physics(&physics);
    let state = pack_world(world);
    let mut grid = NeighbourGrid::default();
    if grid.rebuild(&state, physics.width).is_err() {
        return Vec::new();
    }
    let mut pairs = Vec::new();
    crate::mechanics::for_each_contact(&grid, &law, |i, j, c| {
        if c.overlap > tolerance {
            pairs.push((state.entity[i], state.entity[j], c.overlap));
        }
    });
    pairs.sort_by(|x, y| y.2.total_cmp(&x.2));
    pairs
}

/// Settings of a relaxation with growth.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Relaxation {
    /// Step size of each relaxation step.
    pub dt: f64,
    /// Largest displacement of any point of a rod in one step, in `d`.
    pub max_displacement: f64,
}

/// Relax every cell in `world` by overdamped steps (forward Euler with each
/// rod's move capped at `max_displacement`) while `grow` lengthens them,
/// until `grow` returns `false`. Returns the number of steps taken.
///
/// `grow(entities, lengths)` is called after every step with the packed
/// entities and their lengths; it changes the lengths it wants to and says
/// whether to continue.
pub fn relax_while_growing(
    world: &mut World,
    settings: Relaxation,
    mut grow: impl FnMut(&[Entity], &mut [f64]) -> bool,
    max_steps: usize,
) -> Result<usize, String> {
    let physics = world.resource::<Physics>().clone();
    let law = ContactLaw::from_physics(&physics);
    let mut state = pack_world(world);
    let mut grid = NeighbourGrid::default();
    let mut forces = ContactForces::default();
    let workers = world.resource::<Workers>();
    let cap = settings.max_displacement * physics.width;
    let mut steps = 0;
    while steps < max_steps {
        grid.rebuild(&state, physics.width)
            .map_err(|e| e.to_string())?;
        forces.compute(&grid, &law, workers.pool.as_ref());
        for i in 0..state.len() {
            let l = state.len[i];
            let (v, w) =
                crate::integrate::motion(forces.force[i], forces.torque[i], l, physics.friction);
            let mut dr = settings.dt * v;
            if dr.length() > cap {
                dr *= cap / dr.length();
            }
            let mut dth = settings.dt * w;
            let tip = 0.5 * l * dth.abs();
            if tip > cap {
                dth *= cap / tip;
            }
            state.pos[i] += dr;
            state.theta[i] += dth;
        }
        steps += 1;
        if !grow(&state.entity, &mut state.len) {
            break;
        }
    }
    let mut q = world.query::<(&mut Position, &mut Orientation, &mut Length)>();
    for i in 0..state.len() {
        if let Ok((mut p, mut o, mut l)) = q.get_mut(world, state.entity[i]) {
            p.0 = state.pos[i];
            o.0 = state.theta[i];
            l.0 = state.len[i];
        }
    }
    Ok(steps)
}
