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
    let mut roots = world.get_resource_or_insert_with(RootIds::default);
    if roots.0 >= MAX_ROOTS {
        return Err(format!("a run can place at most {MAX_ROOTS} cells"));
    }
    let id = CellId::root_id(roots.0);
    roots.0 += 1;
    let seed = world.resource::<RunSeed>().0;
    let mean = world.resource::<Populations>().get(pop).mean_rate;
    let cell = (
        Position(pos),
        Orientation(theta),
        Length(len),
        Population(pop),
        CellId {
            id,
            parent: None,
            born: 0.0,
        },
    );
    let entity = match mean {
        Some(g) => {
            let rate = draw_rate(&mut cell_rng(seed, id, Stream::InitialRate), g);
            world.spawn((cell, GrowthRate(rate))).id()
        }
        None => world.spawn(cell).id(),
    };
    world.resource_mut::<Births>().0.push(Birth {
        id,
        parent: None,
        population: pop,
        born: 0.0,
    });
    Ok(entity)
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
    let law = ContactLaw::new(physics.width, physics.stiffness);
    let mut state = CellState::default();
    let mut q = world.query::<(Entity, &Position, &Orientation, &Length, &Population)>();
    for (e, p, o, l, pop) in q.iter(world) {
        state.push(e, p.0, o.0, l.0, 0.0, pop.0);
    }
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
            let mut dr = settings.dt * forces.force[i] / (physics.friction * l);
            if dr.length() > cap {
                dr *= cap / dr.length();
            }
            let mut dth = settings.dt * 12.0 * forces.torque[i] / (physics.friction * l * l * l);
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
