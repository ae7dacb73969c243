//! Engine tests through the public API: the schedule's order is unambiguous,
//! a free-growing colony grows at the rate the division rule implies, and
//! the live neighbour list misses no contact as cells divide.

use bevy_app::App;
use bevy_ecs::prelude::*;
use bevy_ecs::schedule::ScheduleLabel;
use colony::components::{CellId, GrowthRate, Position};
use colony::engine::{Observe, SimStep};
use colony::placement::spawn_root;
use colony::run::build_app;
use colony::scenario::{PluginRegistry, Scenario, ScenarioContext, ScenarioPlugin};
use glam::DVec2;
use serde::{Deserialize, Serialize};

/// A test plugin: root cells on a square lattice, far apart (so colonies
/// grow without touching each other for a while).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct Lattice {
    side: usize,
    spacing: f64,
}

impl ScenarioPlugin for Lattice {
    fn place(&mut self, world: &mut World, ctx: &ScenarioContext) -> Result<(), String> {
        let l = ctx.populations.get(0).division_length;
        for i in 0..self.side * self.side {
            let p = DVec2::new((i % self.side) as f64, (i / self.side) as f64) * self.spacing;
            spawn_root(world, p, 0.0, 0.5 * l, 0)?;
        }
        Ok(())
    }
}

fn registry() -> PluginRegistry {
    let mut r = colony::plugins::registry();
    r.register::<Lattice>("lattice", "test lattice");
    r
}

fn scenario(text: &str) -> Scenario {
    let mut s = Scenario::parse(text, "test.ron", &registry()).unwrap();
    s.resolve().unwrap();
    s
}

#[test]
fn schedules_have_no_ambiguous_system_order() {
    let mut s = scenario(include_str!("../scenarios/smoke.ron"));
    let mut app = build_app(&mut s, 1).unwrap();
    let world = app.world_mut();
    world.resource_scope(|world, mut schedules: Mut<Schedules>| {
        for label in [SimStep.intern(), Observe.intern()] {
            let schedule = schedules.get_mut(label).unwrap();
            schedule
                .initialize(world)
                .unwrap_or_else(|e| panic!("{label:?}: {e:?}"));
        }
    });
    // The check is live: a system that writes cell positions, unordered
    // against the integrator, makes the step schedule fail to build.
    fn unordered(mut q: Query<&mut Position>) {
        for mut p in &mut q {
            p.0.x += 0.0;
        }
    }
    let mut app = build_app(&mut s, 1).unwrap();
    app.add_systems(SimStep, unordered);
    let world = app.world_mut();
    world.resource_scope(|world, mut schedules: Mut<Schedules>| {
        let result = schedules.get_mut(SimStep).unwrap().initialize(world);
        assert!(result.is_err(), "an ambiguous order must be rejected");
    });
}

/// The asymptotic growth rate λ of a colony whose cells divide after
/// `τ = T/u`, `u ~ U[1/2, 3/2]` (a newborn of length L/2 grows to L at rate
/// `g u` with `g = L/(2T)`), each daughter drawing independently: the root of
/// the Euler–Lotka equation `2 E[exp(−λτ)] = 1`, solved by bisection with
/// midpoint quadrature.
fn expected_growth_rate(division_time: f64) -> f64 {
    let lotka = |lambda: f64| {
        let n = 20_000;
        let mean: f64 = (0..n)
            .map(|k| {
                let u = 0.5 + (k as f64 + 0.5) / n as f64;
                (-lambda * division_time / u).exp()
            })
            .sum::<f64>()
            / n as f64;
        2.0 * mean - 1.0
    };
    let (mut lo, mut hi) = (0.0, 2.0 / division_time);
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if lotka(mid) > 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

#[test]
fn free_colony_grows_at_the_rate_the_division_rule_implies() {
    // Soft contacts (F0 = 1) keep Euler stable at a coarse step; growth does
    // not depend on mechanics, so this changes nothing about the rate.
    let mut s = scenario(
        r#"(
            populations: [(name: "A", aspect_ratio: 4)],
            physics: (division_time: 100, stiffness: 1),
            stepper: Euler(dt: 0.25),
            // Soft contacts and a coarse step let cells overlap deeply and
            // jump: mechanics is not what this test measures.
            guard: (max_overlap: 5.0, max_displacement: 2.0),
            stop: (cells: None, time: 5.5),
            output: (frame_interval: 5.5, snapshot_interval: None),
            plugins: [lattice(side: 20, spacing: 40)],
        )"#,
    );
    let mut app = build_app(&mut s, 2).unwrap();
    let world = app.world_mut();
    let t_unit = 100.0;
    let mut samples = Vec::new();
    let mut cells = world.query::<&CellId>();
    let mut rates = world.query::<&GrowthRate>();
    // Initial rates are uniform on [g/2, 3g/2], g = L/(2T) = 0.02.
    let r: Vec<f64> = rates.iter(world).map(|g| g.0).collect();
    assert_eq!(r.len(), 400);
    assert!(r.iter().all(|&g| (0.01..0.03).contains(&g)));
    let mean = r.iter().sum::<f64>() / r.len() as f64;
    assert!(
        (mean - 0.02).abs() < 0.02 * 0.06,
        "mean initial rate {mean}"
    );
    while world.resource::<colony::growth::SimClock>().t < 5.5 * t_unit {
        world.run_schedule(SimStep);
        if let Some(e) = &world.resource::<colony::growth::SimFailure>().0 {
            panic!("simulation failure: {e}");
        }
        let t = world.resource::<colony::growth::SimClock>().t;
        samples.push((t, cells.iter(world).count() as f64));
    }
    // Fit ln N against t over the last 3 generations (the first ones carry the
    // initial condition's synchronised ages).
    let fit: Vec<(f64, f64)> = samples
        .iter()
        .filter(|(t, _)| *t >= 2.5 * t_unit)
        .map(|&(t, n)| (t, n.ln()))
        .collect();
    let k = fit.len() as f64;
    let (mt, my) = fit
        .iter()
        .fold((0.0, 0.0), |a, &(t, y)| (a.0 + t / k, a.1 + y / k));
    let slope = fit.iter().map(|&(t, y)| (t - mt) * (y - my)).sum::<f64>()
        / fit.iter().map(|&(t, _)| (t - mt).powi(2)).sum::<f64>();
    let expected = expected_growth_rate(t_unit);
    let naive = std::f64::consts::LN_2 / t_unit;
    // The rule's rate is 5.6 % below ln 2 / T; the fit must tell them apart.
    assert!(
        (expected / naive - 0.9435).abs() < 1e-3,
        "λT = {}",
        expected * t_unit
    );
    let n_end = samples.last().unwrap().1;
    eprintln!(
        "growth rate: fitted/expected = {:.4}, fitted/(ln2/T) = {:.4}, N = {n_end}",
        slope / expected,
        slope / naive
    );
    assert!(n_end > 5000.0, "colony too small to fit: {n_end}");
    assert!(
        (slope / expected - 1.0).abs() < 0.02,
        "growth rate {slope:.6e} vs expected {expected:.6e} (ln2/T = {naive:.6e}), N = {n_end}"
    );
}

#[test]
fn the_live_neighbour_list_holds_every_contact_through_divisions() {
    // A droplet grown fast (division time 100) with adaptive RKC: cells
    // divide every few steps, and the list takes many of the divisions in
    // without a rebuild (here cells also move far enough to rebuild it about
    // every other step). After every step the list's forces on the packed state are
    // the grid's, which scans every candidate pair afresh.
    let mut s = scenario(
        r#"(
            populations: [(name: "A", aspect_ratio: 2), (name: "B", aspect_ratio: 6)],
            stepper: AdaptiveRkc(tolerance: 0.01),
            physics: (division_time: 100),
            stop: (cells: 300, time: 1000.0),
            output: (frame_interval: 1000.0, snapshot_interval: None),
            plugins: [droplet(counts: {"A": 20, "B": 20})],
        )"#,
    );
    let mut app = build_app(&mut s, 2).unwrap();
    let world = app.world_mut();
    let law = world.resource::<colony::engine::Law>().0;
    let (mut by_list, mut by_grid) = (
        colony::mechanics::ContactForces::default(),
        colony::mechanics::ContactForces::default(),
    );
    let mut grid = colony::neighbours::NeighbourGrid::default();
    let mut steps = 0;
    while world.resource::<colony::engine::CellCount>().0 < 300 {
        world.run_schedule(SimStep);
        if let Some(e) = &world.resource::<colony::growth::SimFailure>().0 {
            panic!("simulation failure: {e}");
        }
        steps += 1;
        let state = world.resource::<colony::neighbours::CellState>().clone();
        let mut list = world
            .resource::<colony::neighbour_list::NeighbourList>()
            .clone();
        let rebuilds = list.rebuilds;
        if list.is_valid_for(&state, law.width) {
            list.forces(&state, &law, None, &mut by_list).unwrap();
            assert_eq!(list.rebuilds, rebuilds, "the list was valid");
            grid.rebuild(&state, law.width).unwrap();
            by_grid.compute(&grid, &law, None);
            let scale: f64 = by_grid.force.iter().map(|f| f.length()).sum();
            for i in 0..state.len() {
                let df = (by_list.force[i] - by_grid.force[i]).length();
                let dt = (by_list.torque[i] - by_grid.torque[i]).abs();
                assert!(
                    df <= 1e-12 * scale && dt <= 1e-12 * scale,
                    "step {steps}, cell {i}: {df} {dt}"
                );
            }
        }
    }
    let list = world.resource::<colony::neighbour_list::NeighbourList>();
    assert!(
        list.patched > 100,
        "{} divisions taken in, {} rebuilds, {steps} steps",
        list.patched,
        list.rebuilds
    );
}

/// A droplet with adaptive RKC, grown fast enough that cells divide every
/// few steps, with the steps in between left to the error control.
fn carrying_app() -> bevy_app::App {
    let mut s = scenario(
        r#"(
            populations: [(name: "A", aspect_ratio: 2), (name: "B", aspect_ratio: 6)],
            stepper: AdaptiveRkc(tolerance: 0.01),
            physics: (division_time: 300),
            stop: (cells: 200, time: 10000.0),
            output: (frame_interval: 10000.0, snapshot_interval: None),
            plugins: [droplet(counts: {"A": 20, "B": 20})],
        )"#,
    );
    build_app(&mut s, 2).unwrap()
}

#[test]
fn a_step_starts_from_the_last_steps_forces_only_when_they_are_a_fresh_evaluations() {
    use colony::engine::CarriedForces;
    use colony::mechanics::ContactForces;
    use colony::neighbour_list::NeighbourList;
    use colony::neighbours::CellState;
    let mut app = carrying_app();
    let world = app.world_mut();
    let (mut steps, mut reused, mut moved) = (0, 0, 0);
    while world.resource::<colony::engine::CellCount>().0 < 200 {
        // Every fifth step, another system moves a cell a little first:
        // bits the carried forces were not evaluated at.
        let nudge = steps % 5 == 4;
        if nudge {
            let mut q = world.query::<&mut Position>();
            q.iter_mut(world).nth(7).unwrap().0.x += 1e-9;
        }
        // Every seventh, another system stiffens the contact law a little.
        let relaw = steps % 7 == 3;
        if relaw {
            world.resource_mut::<colony::engine::Law>().0.prefactor *= 1.0 + 1e-9;
        }
        let law = world.resource::<colony::engine::Law>().0;
        let forces = world.resource::<ContactForces>().clone();
        let state = world.resource::<CellState>().clone();
        let mut list = world.resource::<NeighbourList>().clone();
        let reuses = world.resource::<CarriedForces>().reuses;
        world.run_schedule(SimStep);
        if let Some(e) = &world.resource::<colony::growth::SimFailure>().0 {
            panic!("simulation failure: {e}");
        }
        steps += 1;
        let reuse = world.resource::<CarriedForces>().reuses > reuses;
        if reuse {
            assert!(!nudge, "step {steps} reused forces after a cell was moved");
            assert!(!relaw, "step {steps} reused forces after the law changed");
            reused += 1;
            // The forces it started from are what the list gives afresh
            // at the cells it started from, bit for bit.
            let mut fresh = ContactForces::default();
            list.forces(&state, &law, None, &mut fresh).unwrap();
            let bits = |v: &[glam::DVec2]| {
                v.iter()
                    .map(|f| (f.x.to_bits(), f.y.to_bits()))
                    .collect::<Vec<_>>()
            };
            assert_eq!(bits(&fresh.force), bits(&forces.force), "step {steps}");
            let tbits = |v: &[f64]| v.iter().map(|t| t.to_bits()).collect::<Vec<_>>();
            assert_eq!(tbits(&fresh.torque), tbits(&forces.torque), "step {steps}");
            assert_eq!(fresh.max_overlap.to_bits(), forces.max_overlap.to_bits());
        } else if nudge {
            moved += 1;
        }
    }
    assert!(
        reused > steps / 3 && moved > steps / 10,
        "{reused} of {steps} steps reused the last forces, {moved} nudged"
    );
}

/// What a system between the force stage and the integration found, step
/// by step: whether the forces the step starts from are a fresh
/// evaluation's bits.
#[derive(Resource, Default)]
struct FreshForces {
    steps: usize,
    differ: Vec<String>,
}

fn compare_with_a_fresh_evaluation(
    list: Res<colony::neighbour_list::NeighbourList>,
    law: Res<colony::engine::Law>,
    forces: Res<colony::mechanics::ContactForces>,
    mut seen: ResMut<FreshForces>,
) {
    let mut fresh = colony::mechanics::ContactForces::default();
    list.evaluate(&law.0, None, &mut fresh);
    let bits = |v: &[DVec2]| {
        v.iter()
            .map(|f| (f.x.to_bits(), f.y.to_bits()))
            .collect::<Vec<_>>()
    };
    let tbits = |v: &[f64]| v.iter().map(|t| t.to_bits()).collect::<Vec<_>>();
    seen.steps += 1;
    if bits(&fresh.force) != bits(&forces.force)
        || tbits(&fresh.torque) != tbits(&forces.torque)
        || fresh.max_overlap.to_bits() != forces.max_overlap.to_bits()
    {
        let step = seen.steps;
        seen.differ
            .push(format!("step {step}, {} cells", forces.force.len()));
    }
}

#[test]
fn after_divisions_a_step_evaluates_again_only_where_cells_divided_to_the_same_bits() {
    use colony::engine::{CarriedForces, SimulationSystems};
    use colony::neighbour_list::NewDivisions;
    let mut ends = Vec::new();
    for threads in [1, 2] {
        // Past 512 cells (the pool's threshold) and several kernel chunks,
        // with a division every few steps.
        let mut s = scenario(
            r#"(
                populations: [(name: "A", aspect_ratio: 2), (name: "B", aspect_ratio: 8)],
                stepper: AdaptiveRkc1(tolerance: 0.01),
                physics: (division_time: 300),
                stop: (cells: 900, time: 10000.0),
                output: (frame_interval: 10000.0, snapshot_interval: None),
                plugins: [droplet(counts: {"A": 20, "B": 20})],
            )"#,
        );
        let mut app = build_app(&mut s, threads).unwrap();
        app.init_resource::<FreshForces>().add_systems(
            SimStep,
            compare_with_a_fresh_evaluation
                .after(SimulationSystems::ContactForces)
                .before(SimulationSystems::Integrate),
        );
        let world = app.world_mut();
        let (mut steps, mut patched, mut nudged) = (0, 0, 0);
        while world.resource::<colony::engine::CellCount>().0 < 900 {
            // Every fifth step another system moves a cell (not a mother)
            // a little first: then the step must evaluate in full.
            let nudge = steps % 5 == 4;
            if nudge {
                let mothers: Vec<Entity> = (world.resource::<NewDivisions>().0.iter())
                    .map(|d| d.mother)
                    .collect();
                let mut q = world.query::<(Entity, &mut Position)>();
                let (_, mut p) = (q.iter_mut(world))
                    .find(|(e, _)| !mothers.contains(e))
                    .unwrap();
                p.0.x += 1e-9;
            }
            let patches = world.resource::<CarriedForces>().patches;
            world.run_schedule(SimStep);
            if let Some(e) = &world.resource::<colony::growth::SimFailure>().0 {
                panic!("simulation failure: {e}");
            }
            steps += 1;
            if world.resource::<CarriedForces>().patches > patches {
                assert!(!nudge, "step {steps} patched the forces of a moved cell");
                patched += 1;
            } else if nudge {
                nudged += 1;
            }
        }
        let seen = world.resource::<FreshForces>();
        assert_eq!(seen.steps, steps);
        assert!(
            seen.differ.is_empty(),
            "{threads} threads: {:?}",
            seen.differ
        );
        assert!(
            patched > steps / 4 && nudged > steps / 10,
            "{threads} threads: {patched} of {steps} steps patched, {nudged} nudged"
        );
        ends.push(cells_by_id(world));
    }
    assert!(ends[0] == ends[1], "the thread count changed the colony");
}

/// A test plugin: `side × side` rods on a lattice where each touches its
/// neighbours (rows 0.98 d apart), of lengths between half and all of the
/// division length (so cells divide from the first steps), spawned in a
/// scrambled order: the ECS order is far from space order. Every
/// `passive_every`-th cell (if not 0) is of population 1 (passive: no
/// growth rate, so a table of its own).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct Scrambled {
    side: usize,
    passive_every: usize,
}

impl ScenarioPlugin for Scrambled {
    fn place(&mut self, world: &mut World, ctx: &ScenarioContext) -> Result<(), String> {
        let l = ctx.populations.get(0).division_length;
        let n = self.side * self.side;
        for k in 0..n {
            let i = (k * 7919) % n;
            let (row, col) = (i / self.side, i % self.side);
            let len = l * (0.5 + 0.49 * ((i as f64 * 0.618_034).fract()));
            let p = DVec2::new(col as f64 * (l + 0.05), row as f64 * 0.98);
            let pop = u16::from(self.passive_every > 0 && i.is_multiple_of(self.passive_every));
            spawn_root(world, p, 0.0, len, pop)?;
        }
        Ok(())
    }
}

/// Position, angle, length and growth rate of every cell by id.
fn cells_by_id(world: &mut World) -> Vec<(u64, [u64; 5])> {
    use colony::components::{Length, Orientation};
    let mut q = world.query::<(
        &CellId,
        &Position,
        &Orientation,
        &Length,
        Option<&GrowthRate>,
    )>();
    let mut cells: Vec<_> = q
        .iter(world)
        .map(|(id, p, o, l, g)| {
            let rate = g.map_or(-1.0, |g| g.0);
            let bits = [p.0.x, p.0.y, o.0, l.0, rate].map(f64::to_bits);
            (id.id, bits)
        })
        .collect();
    cells.sort_unstable_by_key(|c| c.0);
    cells
}

#[test]
fn cells_kept_in_the_lists_order_change_no_step_and_no_thread_count_changes_them() {
    use colony::neighbour_list::NeighbourList;
    use colony::neighbours::CellState;
    use colony::order::CellOrder;
    let mut registry = registry();
    registry.register::<Scrambled>("scrambled", "test lattice, scrambled");
    let run_with = |threads: usize, spatial: bool, stepper: &str| {
        let text = r#"(
                populations: [
                    (name: "A", aspect_ratio: 4),
                    (name: "P", aspect_ratio: 4, passive: true),
                ],
                physics: (division_time: 20),
                stepper: STEPPER,
                stop: (cells: None, time: 1000.0),
                output: (frame_interval: 1000.0, snapshot_interval: None),
                plugins: [scrambled(side: 40, passive_every: 9)],
            )"#
        .replace("STEPPER", stepper);
        let mut s = Scenario::parse(&text, "test.ron", &registry).unwrap();
        s.resolve().unwrap();
        let mut app = build_app(&mut s, threads).unwrap();
        let world = app.world_mut();
        world.resource_mut::<CellOrder>().spatial = spatial;
        let mut reordered_steps = Vec::new();
        for step in 0..400 {
            if step == 150 {
                // A cell spawned by some other system: it comes after
                // every cell, and the list rebuilds for it.
                spawn_root(world, DVec2::new(-3.0, 20.0), 0.0, 3.0, 0).unwrap();
            }
            let reorders = world.resource::<CellOrder>().reorders;
            world.run_schedule(SimStep);
            if let Some(e) = &world.resource::<colony::growth::SimFailure>().0 {
                panic!("simulation failure: {e}");
            }
            if world.resource::<CellOrder>().reorders > reorders {
                reordered_steps.push(step);
                // Each table's rows, and so the packed cells (as of this
                // step's start: daughters of its divisions come after), are
                // in the list's order: one table's cells (the growing or the
                // passive ones), then the other's.
                let list = world.resource::<NeighbourList>();
                let state = world.resource::<CellState>();
                let grows = |e: &Entity| world.get::<GrowthRate>(*e).is_some();
                let first = grows(&state.entity[0]);
                let split = state.entity.iter().position(|e| grows(e) != first).unwrap();
                assert!(state.entity[split..].iter().all(|e| grows(e) != first));
                let tables = [split, state.len() - split];
                assert_eq!(
                    colony::order::disorder(&tables, list.source()),
                    0.0,
                    "step {step}"
                );
                let (head, tail): (Vec<Entity>, Vec<Entity>) = list
                    .sorted_entities()
                    .into_iter()
                    .partition(|e| grows(e) == first);
                assert_eq!([head, tail].concat(), state.entity, "step {step}");
            }
        }
        // The moves' removal messages do not pile up (the end of each
        // step clears them as a Bevy frame does): at most the last two
        // steps' worth.
        let marker = world.component_id::<colony::order::Ordered>();
        let kept = marker
            .and_then(|id| world.removed_components().get(id))
            .map_or(0, |m| m.len());
        assert!(kept <= 2 * 1800, "{kept} removal messages kept");
        let o = world.resource::<CellOrder>();
        let list = world.resource::<NeighbourList>();
        let counts = (o.reorders, list.rebuilds, list.patched);
        (cells_by_id(world), counts, reordered_steps)
    };
    let run = |threads, spatial| run_with(threads, spatial, "Euler(dt: 0.005)");
    let (one, (reorders, rebuilds, patched), steps_with) = run(1, true);
    let (two, counts_two, steps_two) = run(2, true);
    let (spawn, (no_reorders, spawn_rebuilds, spawn_patched), ..) = run(2, false);
    eprintln!(
        "{} cells; spatial: reorders at steps {steps_with:?}, {rebuilds} rebuilds, {patched} divisions patched; spawn order: {spawn_rebuilds} rebuilds, {spawn_patched} patched",
        one.len()
    );
    assert_eq!(one.len(), spawn.len());
    assert!(one.len() > 1600 + 40, "only {} cells", one.len());
    // The first step reorders the scrambled cells; divisions disorder them
    // again and later rebuilds reorder them.
    assert!(reorders >= 2 && steps_with.len() as u64 == reorders);
    assert!(steps_with[0] == 0, "the first step did not reorder");
    assert!(steps_with.iter().any(|&s| s > 150));
    assert_eq!(no_reorders, 0);
    // Daughters of reordered cells come after every cell, so the list
    // still takes divisions in without a rebuild.
    assert!(
        patched > 40 && patched + 8 >= spawn_patched,
        "{patched} patched"
    );
    assert!(rebuilds <= spawn_rebuilds + 2, "{rebuilds} rebuilds");
    // The same run on one thread and on two, bit for bit.
    assert_eq!(
        (counts_two, steps_two),
        ((reorders, rebuilds, patched), steps_with)
    );
    assert!(one == two, "one and two threads differ");
    // The adaptive stepper, whose power iteration's warm start follows the
    // reorders: the same on one thread and on two, bit for bit.
    let rkc = "AdaptiveRkc1(tolerance: 0.01)";
    let (rkc_one, rkc_counts, rkc_steps) = run_with(1, true, rkc);
    assert!(rkc_steps.len() >= 2, "adaptive: reorders at {rkc_steps:?}");
    let (rkc_two, rkc_counts_two, _) = run_with(2, true, rkc);
    assert_eq!(rkc_counts, rkc_counts_two);
    assert!(rkc_one == rkc_two, "adaptive: one and two threads differ");
    // Against the cells left in spawn order: the same cells, ids and
    // growth rates, and the same state up to rounding (sums in another
    // order).
    for ((id, a), (id_b, b)) in one.iter().zip(&spawn) {
        assert_eq!(id, id_b);
        assert_eq!(a[4], b[4], "cell {id}'s growth rate");
        for k in 0..4 {
            let (x, y) = (f64::from_bits(a[k]), f64::from_bits(b[k]));
            assert!((x - y).abs() < 1e-9, "cell {id}, value {k}: {x} vs {y}");
        }
    }
}

#[test]
fn divisions_beside_passive_cells_placed_after_them_need_no_rebuild() {
    // Tracers placed after the growing cells have a table created after
    // theirs; the packing puts the tracers' table first anyway, so the
    // daughters still come after every packed cell and the list takes
    // the divisions in. (It rebuilt at every division before.)
    let mut s = scenario(
        r#"(
            populations: [
                (name: "A", aspect_ratio: 4),
                (name: "P", aspect_ratio: 6, passive: true),
            ],
            stepper: AdaptiveRkc1(tolerance: 0.01),
            physics: (division_time: 300),
            stop: (cells: 400, time: 100000.0),
            output: (frame_interval: 100000.0, snapshot_interval: None),
            plugins: [droplet(counts: {"A": 30}), tracer_ring(population: "P")],
        )"#,
    );
    let mut app = build_app(&mut s, 2).unwrap();
    let world = app.world_mut();
    let start = world.resource::<colony::engine::CellCount>().0;
    while world.resource::<colony::engine::CellCount>().0 < 400 {
        world.run_schedule(SimStep);
        if let Some(e) = &world.resource::<colony::growth::SimFailure>().0 {
            panic!("simulation failure: {e}");
        }
    }
    let divisions = (world.resource::<colony::engine::CellCount>().0 - start) as u64;
    let list = world.resource::<colony::neighbour_list::NeighbourList>();
    assert!(
        list.patched * 2 > divisions && list.rebuilds < divisions,
        "{divisions} divisions: {} taken in, {} rebuilds",
        list.patched,
        list.rebuilds
    );
}

/// Cells whose position, angle and length a system after the integration
/// sees changed, per step, and the cells there are.
#[derive(Resource, Default)]
struct ChangedSeen(Vec<[usize; 4]>);

fn count_changed(
    pos: Query<(), Changed<Position>>,
    theta: Query<(), Changed<colony::components::Orientation>>,
    len: Query<(), Changed<colony::components::Length>>,
    all: Query<(), With<Position>>,
    mut seen: ResMut<ChangedSeen>,
) {
    seen.0
        .push([pos.count(), theta.count(), len.count(), all.count()]);
}

#[test]
fn every_stepped_cell_is_changed_for_the_systems_after_the_integration() {
    use colony::engine::SimulationSystems;
    let mut registry = registry();
    registry.register::<Scrambled>("scrambled", "test lattice, scrambled");
    for threads in [1, 2] {
        // Two tables (the passive cells), each more than one range of
        // the write-back's passes.
        let text = r#"(
                populations: [
                    (name: "A", aspect_ratio: 4),
                    (name: "P", aspect_ratio: 4, passive: true),
                ],
                physics: (division_time: 20),
                stop: (cells: None, time: 1000.0),
                output: (frame_interval: 1000.0, snapshot_interval: None),
                plugins: [scrambled(side: 80, passive_every: 3)],
            )"#;
        let mut s = Scenario::parse(text, "test.ron", &registry).unwrap();
        s.resolve().unwrap();
        let mut app = build_app(&mut s, threads).unwrap();
        app.init_resource::<ChangedSeen>().add_systems(
            SimStep,
            count_changed
                .after(SimulationSystems::Integrate)
                .before(SimulationSystems::Divide),
        );
        let world = app.world_mut();
        for _ in 0..5 {
            world.run_schedule(SimStep);
        }
        let seen = &world.resource::<ChangedSeen>().0;
        assert_eq!(seen.len(), 5);
        for counts in seen {
            assert_eq!(counts[3], 6400, "{counts:?}");
            assert!(
                counts.iter().all(|&c| c == counts[3]),
                "{threads} threads: {counts:?}"
            );
        }
    }
}

#[test]
fn a_non_finite_growth_rate_stops_the_run_before_the_write_back() {
    use colony::components::Length;
    let mut s = scenario(
        r#"(
            populations: [(name: "A", aspect_ratio: 4)],
            stop: (cells: None, time: 1000.0),
            output: (frame_interval: 1000.0, snapshot_interval: None),
            plugins: [lattice(side: 30, spacing: 3.0)],
        )"#,
    );
    for threads in [1, 2] {
        let mut app = build_app(&mut s, threads).unwrap();
        let world = app.world_mut();
        world.run_schedule(SimStep);
        let mut q = world.query::<(&mut GrowthRate, &Length)>();
        let (mut rate, len) = q.iter_mut(world).nth(700).unwrap();
        let before = len.0;
        rate.0 = f64::NAN;
        world.run_schedule(SimStep);
        let failure = world.resource::<colony::growth::SimFailure>().0.clone();
        let message = failure.expect("the step did not fail");
        assert!(message.contains("became non-finite"), "{message}");
        let mut q = world.query::<(&GrowthRate, &Length)>();
        let (_, len) = q.iter(world).nth(700).unwrap();
        assert_eq!(len.0, before, "the failed step was written back");
        assert!(q.iter(world).all(|(_, l)| l.0.is_finite()));
    }
}

/// What [`compare_with_a_fresh_packing`] saw.
#[derive(Resource, Default)]
struct FreshPacking {
    steps: usize,
    differ: Vec<String>,
}

/// After the neighbour stage: the packed state it left against a full
/// packing of the cells, bit for bit.
fn compare_with_a_fresh_packing(
    cells: colony::engine::PackQuery,
    state: Res<colony::neighbours::CellState>,
    mut seen: ResMut<FreshPacking>,
) {
    let mut fresh = colony::neighbours::CellState::default();
    colony::engine::pack_cells(&cells, &mut fresh, None, false, None);
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let pos = |v: &[DVec2]| {
        v.iter()
            .map(|p| (p.x.to_bits(), p.y.to_bits()))
            .collect::<Vec<_>>()
    };
    seen.steps += 1;
    let same = fresh.entity == state.entity
        && pos(&fresh.pos) == pos(&state.pos)
        && bits(&fresh.theta) == bits(&state.theta)
        && bits(&fresh.len) == bits(&state.len)
        && bits(&fresh.rate) == bits(&state.rate)
        && fresh.pop == state.pop;
    if !same {
        let step = seen.steps;
        seen.differ
            .push(format!("step {step}, {} cells", state.len()));
    }
}

#[test]
fn the_packed_state_is_the_cells_though_a_step_reads_only_those_changed_since_its_write_back() {
    use colony::components::{Length, Orientation};
    use colony::engine::SimulationSystems;
    // With carried forces (adaptive-rkc1 compares the cells' bits) and
    // without (Euler), past 512 cells (the pool's threshold) on two threads;
    // adaptive-rkc1 past 1,024, where the tables are put in the list's
    // order after rebuilds (`colony::order`).
    for (stepper, division_time, cells) in [
        ("AdaptiveRkc1(tolerance: 0.01)", 300, 1400),
        ("Euler(dt: 0.005)", 15, 560),
    ] {
        let mut s = scenario(&format!(
            r#"(
                populations: [(name: "A", aspect_ratio: 2), (name: "B", aspect_ratio: 8)],
                stepper: {stepper},
                physics: (division_time: {division_time}),
                stop: (cells: {cells}, time: 10000.0),
                output: (frame_interval: 10000.0, snapshot_interval: None),
                plugins: [droplet(counts: {{"A": 20, "B": 20}})],
            )"#
        ));
        let mut app = build_app(&mut s, 2).unwrap();
        app.init_resource::<FreshPacking>().add_systems(
            SimStep,
            compare_with_a_fresh_packing
                .after(SimulationSystems::RebuildNeighbours)
                .before(SimulationSystems::ContactForces),
        );
        let world = app.world_mut();
        let mut steps = 0;
        while world.resource::<colony::engine::CellCount>().0 < cells {
            // Between steps, other systems change cells a little: a
            // position, an angle, a length, a growth rate, in turn.
            let k = steps * 37;
            match steps % 5 {
                0 => {
                    let mut q = world.query::<&mut Position>();
                    let n = q.iter(world).len();
                    q.iter_mut(world).nth(k % n).unwrap().0.x += 1e-9;
                }
                1 => {
                    let mut q = world.query::<&mut Orientation>();
                    let n = q.iter(world).len();
                    q.iter_mut(world).nth(k % n).unwrap().0 += 1e-9;
                }
                2 => {
                    let mut q = world.query::<&mut Length>();
                    let n = q.iter(world).len();
                    q.iter_mut(world).nth(k % n).unwrap().0 *= 1.0 - 1e-9;
                }
                3 => {
                    let mut q = world.query::<&mut GrowthRate>();
                    let n = q.iter(world).len();
                    q.iter_mut(world).nth(k % n).unwrap().0 *= 1.0 + 1e-6;
                }
                _ => {}
            }
            world.run_schedule(SimStep);
            if let Some(e) = &world.resource::<colony::growth::SimFailure>().0 {
                panic!("{stepper}: simulation failure: {e}");
            }
            steps += 1;
        }
        let seen = world.resource::<FreshPacking>();
        assert_eq!(seen.steps, steps);
        assert!(seen.differ.is_empty(), "{stepper}: {:?}", seen.differ);
        assert!(steps > 100, "{stepper}: {steps} steps");
        let reorders = world.resource::<colony::order::CellOrder>().reorders;
        assert!(cells < 1024 || reorders > 0, "{stepper}: no reorder");
    }
}

/// A step that leaves the write-back to the next reader
/// ([`colony::engine::WriteBackPolicy`], as a run does) steps the same
/// bits as one that writes every step back, through divisions, output
/// frames, reorders of the tables and two threads: the cells as read after
/// [`colony::engine::sync_cells`], each frame's record, the packed state
/// and the clock.
#[test]
fn a_deferred_write_back_changes_no_bit() {
    for (stepper, division_time) in [
        ("Euler(dt: 0.005)", 60),
        ("AdaptiveRkc1(tolerance: 0.01)", 300),
    ] {
        deferred_and_immediate_write_back_agree(stepper, division_time);
    }
    // A system of another's in the step schedule may read or write the
    // cells at any step: with one, every step writes back.
    let mut s = scenario(include_str!("../scenarios/smoke.ron"));
    let mut app = build_app(&mut s, 1).unwrap();
    app.add_systems(
        SimStep,
        (|q: Query<&Position>| assert!(q.iter().count() > 0))
            .after(colony::engine::SimulationSystems::RebuildNeighbours)
            .before(colony::engine::SimulationSystems::ContactForces),
    );
    assert!(!colony::engine::defer_write_back(&mut app));
    let world = app.world_mut();
    for _ in 0..20 {
        world.run_schedule(SimStep);
    }
    let policy = world.resource::<colony::engine::WriteBackPolicy>();
    assert!(!policy.defer && !policy.behind && policy.deferred == 0);
}

fn deferred_and_immediate_write_back_agree(stepper: &str, division_time: u32) {
    use colony::engine::{WriteBackPolicy, defer_write_back, sync_cells};
    let text = format!(
        r#"(
        seed: 5,
        populations: [(name: "A", aspect_ratio: 2), (name: "B", aspect_ratio: 6)],
        physics: (division_time: {division_time}),
        stepper: {stepper},
        stop: (cells: 1400),
        output: (frame_interval: 0.25, snapshot_interval: None),
        plugins: [droplet(counts: {{"A": 40, "B": 40}})],
    )"#
    );
    let mut apps: Vec<App> = [false, true]
        .map(|defer| {
            let mut app = build_app(&mut scenario(&text), 2).unwrap();
            assert!(defer_write_back(&mut app), "the engine's systems alone");
            if !defer {
                app.world_mut().resource_mut::<WriteBackPolicy>().defer = false;
            }
            app
        })
        .into();
    let frame = |world: &World| {
        let info = *world.resource::<colony::engine::FrameInfo>();
        let record = &world.resource::<colony::output::FrameRecord>().columns;
        format!("{info:?} {record:?}")
    };
    let mut steps = 0;
    let mut checks = 0;
    while apps[0].world().resource::<colony::engine::CellCount>().0 < 1400 {
        let mut seen = Vec::new();
        for app in &mut apps {
            let world = app.world_mut();
            world.run_schedule(SimStep);
            if let Some(e) = &world.resource::<colony::growth::SimFailure>().0 {
                panic!("{stepper}: simulation failure: {e}");
            }
            seen.push(frame(world));
        }
        assert_eq!(
            seen[0], seen[1],
            "{stepper}, step {steps}: the frames differ"
        );
        steps += 1;
        if steps % 313 == 0 {
            let ends: Vec<_> = (apps.iter_mut())
                .map(|app| {
                    let world = app.world_mut();
                    world.run_system_cached(sync_cells).unwrap();
                    let clock = *world.resource::<colony::growth::SimClock>();
                    (cells_by_id(world), clock)
                })
                .collect();
            assert!(
                ends[0] == ends[1],
                "{stepper}, step {steps}: the cells differ"
            );
            checks += 1;
        }
    }
    let policies: Vec<WriteBackPolicy> = (apps.iter())
        .map(|app| *app.world().resource::<WriteBackPolicy>())
        .collect();
    assert_eq!(policies[0].deferred, 0);
    assert!(
        policies[1].deferred > steps / 2,
        "{stepper}: {} of {steps} steps deferred",
        policies[1].deferred
    );
    let reorders: Vec<u64> = (apps.iter())
        .map(|app| app.world().resource::<colony::order::CellOrder>().reorders)
        .collect();
    assert!(
        reorders[0] > 0 && reorders[0] == reorders[1],
        "{stepper}: {reorders:?}"
    );
    let packed: Vec<_> = (apps.iter())
        .map(|app| {
            let s = app.world().resource::<colony::neighbours::CellState>();
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            let pos: Vec<[u64; 2]> = s.pos.iter().map(|p| [p.x, p.y].map(f64::to_bits)).collect();
            (s.entity.clone(), pos, bits(&s.theta), bits(&s.len))
        })
        .collect();
    assert!(
        packed[0] == packed[1],
        "{stepper}: the packed states differ"
    );
    assert!(checks > 3, "{stepper}: {checks} checks in {steps} steps");
}

/// A growing cell due to divide with a growth rate of 0 (a cell from a
/// file, or a library's) divides at the first step with the write-back
/// deferred, as without: the division stage's scan of the packed state
/// does not count only on growth.
#[test]
fn a_due_cell_that_does_not_grow_divides_at_once_with_the_write_back_deferred() {
    use colony::components::Length;
    use colony::engine::{WriteBackPolicy, defer_write_back, sync_cells};
    let ends: Vec<_> = [false, true]
        .map(|defer| {
            let mut app =
                build_app(&mut scenario(include_str!("../scenarios/smoke.ron")), 1).unwrap();
            defer_write_back(&mut app);
            app.world_mut().resource_mut::<WriteBackPolicy>().defer = defer;
            let world = app.world_mut();
            let division = world
                .resource::<colony::params::Populations>()
                .get(0)
                .division_length;
            let mut q = world.query::<(
                &colony::components::Population,
                &mut Length,
                &mut GrowthRate,
            )>();
            let (_, mut len, mut rate) = q.iter_mut(world).find(|c| c.0.0 == 0).unwrap();
            (len.0, rate.0) = (division + 0.01, 0.0);
            let n0 = world.resource::<colony::engine::CellCount>().0;
            world.run_schedule(SimStep);
            assert!(world.resource::<colony::growth::SimFailure>().0.is_none());
            let n = world.resource::<colony::engine::CellCount>().0;
            assert_eq!(n, n0 + 1, "defer {defer}: the first step divides it");
            for _ in 0..3 {
                world.run_schedule(SimStep);
            }
            world.run_system_cached(sync_cells).unwrap();
            (cells_by_id(world), *world.resource::<WriteBackPolicy>())
        })
        .into();
    assert!(ends[1].1.deferred > 0, "the steps deferred");
    assert!(ends[0].0 == ends[1].0, "the cells differ");
}
