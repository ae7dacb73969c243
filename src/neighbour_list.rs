//! A neighbour list with a skin (Verlet list): the pairs of rods whose axes
//! are closer than `d + skin`, found with the grid and kept until some rod
//! point has moved more than `skin / 2` (or cells divided). Between rebuilds
//! the force kernel evaluates only those pairs, instead of scanning every
//! grid candidate each step.
//!
//! Why it is exact: the distance between two axes changes by at most the
//! sum of the largest moves of their points. A point at `s` along an axis
//! of half-length `h = max(l − d, 0)/2` moves by at most
//! `|Δr| + |Δθ| max(h, h₀) + |h − h₀|` (a grown axis's new points are within
//! `h − h₀` of the old tip). With every rod's move at most `skin/2`, a pair
//! that was `d + skin` or more apart cannot have come closer than `d`.
//!
//! Nor does a cell that moved far while the rest did not (a short cell
//! turning, one squeezed out of a jam): when at most [`MAX_RELISTED`] cells
//! are past half the skin, each is listed again on its own
//! ([`NeighbourList::update`]): its reference becomes its present geometry,
//! and it is listed with every cell whose reference axis lies within
//! `d + skin` of its axis now (plus that cell's slack, below), those listed
//! again with it included. A full rebuild costs about ten force
//! evaluations at 25,000 cells (5 ms on two threads); this is one pass over
//! the references for all of the update's cells.
//!
//! A division does not need a rebuild ([`NeighbourList::note_divisions`]).
//! Both daughters lie inside the mother's capsule, so every rod that can
//! touch a daughter is one the mother was listed with: the second daughter
//! is appended to the sorted order with the mother's partners and her
//! sister, and the first keeps the mother's. Each daughter's reference
//! becomes her own geometry, and the farthest her axis lies from the
//! mother's reference axis is charged to her as slack: a rod is within the
//! skin while its move plus its slack is at most `skin/2`.
//!
//! Every update reads the state twice, once to check it against the skin
//! and once to fill the rods (their axes from the angles' sines and
//! cosines) in the list's order. A stepper's stage computes the state the
//! list is evaluated at next, so it can do both on the way, while the
//! values are at hand ([`NeighbourList::rod_writer`]): each of the stage's
//! chunks of cells writes its rods at their places in the list's order
//! ([`RodChunk::write`]) and flags a cell past half the skin, and the update
//! ([`NeighbourList::update_written`]) then reads nothing unless a chunk
//! flagged one. The rods and the list end the same as a full update's, bit
//! for bit.

use crate::contact_batch::{PairBatch, on_widest};
use crate::mechanics::{
    Contact, ContactForces, ContactLaw, KERNEL_CHUNK, Partners, for_each_contact_from,
    for_each_contact_in, pool_for,
};
use crate::neighbours::{
    CellState, GridError, NeighbourGrid, PREFETCH_MIN_CELLS, Rod, build_rods, fill_rods,
    same_entities,
};
use crate::parallel::Team;
use crate::parallel::{PASS_CHUNK, map_items};
use bevy_ecs::prelude::*;

/// Default skin of the neighbour list, in `d`.
pub const DEFAULT_SKIN: f64 = 0.2;

/// The neighbour list, as a resource of the step pipeline.
#[derive(Resource, Debug, Clone)]
pub struct NeighbourList {
    /// Skin in `d`: pairs closer than `d + skin` are listed.
    pub skin: f64,
    /// Rebuilds so far.
    pub rebuilds: u64,
    /// Divisions taken in without a rebuild so far.
    pub patched: u64,
    /// Cells listed again on their own, without a rebuild, so far (see
    /// [`Self::update`]).
    pub relisted: u64,
    /// Updates that found every rod already written, by the pass that
    /// computed the state ([`Self::update_written`]), so far.
    pub written: u64,
    /// Wall seconds the updates spent rebuilding the list, so far.
    pub rebuild_seconds: f64,
    /// Wall seconds the updates spent patching it instead: taking
    /// divisions in and listing cells again, so far.
    pub patch_seconds: f64,
    /// Cells listed again since the last rebuild.
    moved_out: usize,
    /// Divisions noted for the next update (see [`Self::note_divisions`]).
    pending: Vec<Division>,
    /// Rods appended to the sorted order by divisions since the last
    /// rebuild.
    appended: usize,
    /// Packed index of each rod in the list's (the grid's sorted) order.
    source: Vec<u32>,
    /// Sorted index of each packed cell (the inverse of `source`).
    rank: Vec<u32>,
    /// The cells at the last rebuild, and their positions, angles and
    /// lengths: moves are measured from these.
    entities: Vec<Entity>,
    reference: Reference,
    start: Vec<u32>,
    partners: Vec<u32>,
    /// Each pair's first rod (the rod whose segment of `partners` holds
    /// it), so the force kernel runs over the pairs in one flat loop.
    first: Vec<u32>,
    rods: Vec<Rod>,
    /// Changes of the pairs (or of the whole list) so far.
    version: u64,
    /// Whether the packed order is far from the list's ([`scattered`]):
    /// then the rod fill fetches the cells ahead in large colonies.
    scattered: bool,
    /// After an update that changed nothing but take divisions in: the
    /// version before it and the sorted indices whose partners or
    /// geometry changed (see [`Self::patch_forces`]); `None` after any
    /// other update.
    divided: Option<(u64, Vec<u32>)>,
    /// [`Self::vouch_same_cells`] was called for the next update.
    vouched: bool,
    /// Changes of the packed order followed so far ([`Self::renumber`]):
    /// with `version`, what a [`RodWriter`]'s rods were written for.
    renumbers: u64,
    /// A [`RodWriter`] has written rods since the last update: the rods
    /// are no longer that update's until the next one fills them.
    rods_dirty: bool,
    /// Tests: [`Self::rod_writer`] refuses, as for a list that cannot take
    /// written rods.
    #[cfg(test)]
    pub(crate) refuse_writers: bool,
}

/// The geometry of the cells at the last rebuild (or, for daughters, at
/// the update that took their division in), and each cell's slack.
#[derive(Debug, Clone, Default)]
struct Reference {
    pos: Vec<glam::DVec2>,
    theta: Vec<f64>,
    len: Vec<f64>,
    /// How far, at most, a point of the cell's axis at its reference lies
    /// from the axes the list's pairs were found for (0 after a rebuild).
    slack: Vec<f64>,
}

/// Most cells that moved past half the skin that an update lists again on
/// their own ([`NeighbourList::update`]); more rebuild the list.
pub const MAX_RELISTED: usize = 8;

/// What a check found.
struct Verdict {
    /// The cells are the list's (no division or other change since).
    same_cells: bool,
    /// The first cells, up to `MAX_RELISTED + 1`, that moved past half the
    /// skin (packed indices, in order); empty unless `same_cells`.
    over: Vec<u32>,
}

/// A division, as the stage that spawned the second daughter saw it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Division {
    /// The mother, which is the first daughter now.
    pub mother: Entity,
    /// Where the mother probably is in the packed order (her index in the
    /// dividing stage's query, after the cells without a growth rate;
    /// checked, and searched for if wrong).
    pub mother_hint: usize,
    /// The second daughter, spawned after every cell the list knows.
    pub daughter: Entity,
}

/// The divisions of the last step, for the neighbour list (a resource the
/// division stage fills and the neighbour stage empties).
#[derive(Resource, Debug, Clone, Default)]
pub struct NewDivisions(pub Vec<Division>);

/// Most divisions an update takes in by looking for each mother's
/// partners on her own ([`NeighbourList::partners_of_few`]); more are
/// found in one pass over every pair.
const FEW_MOTHERS: usize = 8;

/// Most rods appended by divisions before the list is rebuilt anyway: the
/// appended rods sit at the end of the sorted order, away from their
/// partners in memory.
fn max_appended(n: usize) -> usize {
    16 + n / 64
}

impl Default for NeighbourList {
    fn default() -> Self {
        Self::new(DEFAULT_SKIN)
    }
}

impl NeighbourList {
    /// An empty list with `skin` (in `d`).
    pub fn new(skin: f64) -> Self {
        Self {
            skin,
            rebuilds: 0,
            patched: 0,
            relisted: 0,
            written: 0,
            rebuild_seconds: 0.0,
            patch_seconds: 0.0,
            moved_out: 0,
            pending: Vec::new(),
            appended: 0,
            source: Vec::new(),
            rank: Vec::new(),
            entities: Vec::new(),
            reference: Reference::default(),
            start: Vec::new(),
            partners: Vec::new(),
            first: Vec::new(),
            rods: Vec::new(),
            version: 0,
            scattered: false,
            divided: None,
            vouched: false,
            renumbers: 0,
            rods_dirty: false,
            #[cfg(test)]
            refuse_writers: false,
        }
    }

    /// The caller vouches that the next [`Self::update_known`]'s state holds
    /// the same cells in the same order as the last update's (the engine
    /// does when the packing read nothing, [`crate::engine::WriteBackPolicy`]):
    /// its check then skips the comparison of the entities.
    pub fn vouch_same_cells(&mut self) {
        self.vouched = true;
    }

    /// Whether the list still holds every pair that can touch in `state`.
    pub fn is_valid_for(&self, state: &CellState, width: f64) -> bool {
        self.check(state, width, None, false)
            .is_ok_and(|v| v.same_cells && v.over.is_empty())
    }

    /// One pass over `state`: [`GridError::NonFinite`] for the first cell
    /// with a non-finite value, else whether its cells are the list's and which
    /// of them (packed indices, the first [`MAX_RELISTED`]` + 1`) moved
    /// past half the skin.
    fn check(
        &self,
        state: &CellState,
        width: f64,
        pool: Option<&Team>,
        vouched: bool,
    ) -> Result<Verdict, GridError> {
        let n = state.len();
        // Whether the cells are the list's is decided chunk by chunk, in
        // the same pass (a comparison of every entity is not free).
        let same_count = self.entities.len() == n && self.reference.pos.len() == n;
        let limit = 0.5 * self.skin * width;
        let starts = (0..n).step_by(PASS_CHUNK);
        let parts = map_items(pool_for(pool, n), starts, |lo| {
            let hi = (lo + PASS_CHUNK).min(n);
            let same = same_count
                && (vouched || same_entities(&self.entities[lo..hi], &state.entity[lo..hi]));
            // Nearly always every value is finite and no cell is past the
            // limit: a branch-free pass in vector lanes says so, and only a
            // chunk where it does not runs the loop below, which finds the
            // cells.
            let flagged = |state: &CellState| {
                let (pos, theta, len) =
                    (&state.pos[lo..hi], &state.theta[lo..hi], &state.len[lo..hi]);
                any_over_or_non_finite(&self.reference, lo, (pos, theta, len), limit, width)
            };
            if !(same && flagged(state) || !same && state.any_non_finite(lo..hi)) {
                return Ok((same, Vec::new()));
            }
            let mut over = Vec::new();
            for i in lo..hi {
                if !state.is_finite_at(i) {
                    return Err(GridError::NonFinite { index: i });
                }
                if same && over.len() <= MAX_RELISTED && self.is_past_half_skin(state, width, i) {
                    over.push(i as u32);
                }
            }
            Ok((same, over))
        });
        let mut same_cells = same_count;
        let mut over = Vec::new();
        for part in parts {
            let (same, part) = part?;
            same_cells &= same;
            over.extend(part);
        }
        if !same_cells {
            over.clear();
        }
        over.truncate(MAX_RELISTED + 1);
        Ok(Verdict { same_cells, over })
    }

    /// Rebuild the list for `state`.
    pub fn rebuild(&mut self, state: &CellState, width: f64) -> Result<(), GridError> {
        self.rebuild_on(state, width, None)
    }

    /// Rebuild the list for `state`, with the rods' pair searches spread
    /// over `pool` (the list is the same for any number of threads).
    pub fn rebuild_on(
        &mut self,
        state: &CellState,
        width: f64,
        pool: Option<&Team>,
    ) -> Result<(), GridError> {
        self.version += 1;
        self.divided = None;
        let margin = self.skin * width;
        // The grid lives only for the rebuild: between rebuilds the list
        // needs its sorted order (`source`) and nothing else of it.
        let mut grid = NeighbourGrid::default();
        grid.rebuild_with_margin(state, width, margin)?;
        self.entities.clone_from(&state.entity);
        self.reference.pos.clone_from(&state.pos);
        self.reference.theta.clone_from(&state.theta);
        self.reference.len.clone_from(&state.len);
        self.reference.slack.clear();
        self.reference.slack.resize(state.len(), 0.0);
        self.appended = 0;
        self.moved_out = 0;
        let reach = width + margin;
        let n = grid.rods.len();
        let grid = &grid;
        let starts = (0..n).step_by(KERNEL_CHUNK);
        let parts = map_items(pool_for(pool, n), starts, |lo| {
            let hi = (lo + KERNEL_CHUNK).min(n);
            let (mut counts, mut partners, mut near) =
                (vec![0u32; hi - lo], Vec::new(), Vec::new());
            let mut batch = PairBatch::default();
            // Candidates in (rod, partner) order, measured a batch at a time.
            let flush = |batch: &mut PairBatch, partners: &mut Vec<u32>, counts: &mut [u32]| {
                batch.within(&grid.rods, reach);
                for p in 0..batch.len() {
                    if batch.is_within(p) {
                        partners.push(batch.second[p]);
                        counts[batch.first[p] as usize - lo] += 1;
                    }
                }
                batch.clear();
            };
            for k in lo..hi {
                let count = grid.near_pairs(k, k + 1, &mut near);
                for &m in &near[..count] {
                    batch.push(&grid.rods, k as u32, m);
                    if batch.is_full() {
                        flush(&mut batch, &mut partners, &mut counts);
                    }
                }
            }
            flush(&mut batch, &mut partners, &mut counts);
            (counts, partners)
        });
        self.start.clear();
        self.partners.clear();
        for (counts, partners) in parts {
            let mut from = 0;
            for c in counts {
                self.start.push(self.partners.len() as u32);
                let to = from + c as usize;
                self.partners.extend_from_slice(&partners[from..to]);
                from = to;
            }
        }
        self.start.push(self.partners.len() as u32);
        self.first = firsts(&self.start);
        self.source.clone_from(&grid.source);
        self.rank = crate::mechanics::ranks_of(&self.source);
        self.scattered = scattered(&self.source);
        self.rebuilds += 1;
        Ok(())
    }

    /// Make the list valid for `state` and set the rods to `state`'s
    /// geometry, in the list's order. Noted divisions are taken in, and up
    /// to [`MAX_RELISTED`] cells that moved past half the skin are listed
    /// again on their own; anything else that invalidates the list
    /// rebuilds it.
    pub fn update(&mut self, state: &CellState, width: f64) -> Result<(), GridError> {
        self.update_on(state, width, None)
    }

    /// [`Self::update`] with its passes spread over `pool`.
    pub fn update_on(
        &mut self,
        state: &CellState,
        width: f64,
        pool: Option<&Team>,
    ) -> Result<(), GridError> {
        self.update_known(state, width, pool, None)
    }

    /// [`Self::update_on`], told what changed since the last update:
    /// with `Some(changed)`, the caller vouches that the cells the list
    /// holds are `state`'s first ones, with the values of the last update
    /// but for the packed indices `changed`, and that any cells after them
    /// are new (the engine knows it after a step that ended with an
    /// evaluation at its result, see [`crate::engine::pack_cells`]). Then
    /// only those cells are checked and only their rods filled again (the
    /// same rods, verdicts and pairs as a full update). `None` is a full
    /// update.
    pub fn update_known(
        &mut self,
        state: &CellState,
        width: f64,
        pool: Option<&Team>,
        changed: Option<&[usize]>,
    ) -> Result<(), GridError> {
        self.update_with(state, width, pool, changed, None)
    }

    /// [`Self::update_known`] (with `changed`) or [`Self::update_written`]
    /// (with `written`).
    fn update_with(
        &mut self,
        state: &CellState,
        width: f64,
        pool: Option<&Team>,
        changed: Option<&[usize]>,
        written: Option<Written>,
    ) -> Result<(), GridError> {
        // Rods written for `state` by chunks that found its cells to be the
        // list's, for the list as it is: they stand unless the list is
        // rebuilt (a cell listed again keeps its place in the sorted order).
        let stamp = self.rod_stamp(state.len(), width);
        let written =
            written.filter(|w| w.same_cells && w.stamp == stamp && self.pending.is_empty());
        self.divided = None;
        let version = self.version;
        let old = self.entities.len();
        let n = state.len();
        // The cells to look at when the caller says what changed, in
        // packed order: the changed ones, then the new ones.
        let known: Option<Vec<usize>> = changed
            .filter(|c| {
                n >= old
                    && self.rods.len() == old
                    && self.reference.pos.len() == old
                    && c.windows(2).all(|w| w[0] < w[1])
                    && c.last().is_none_or(|&i| i < old)
                    && !self.rods_dirty
            })
            .map(|c| c.iter().copied().chain(old..n).collect())
            .filter(|_| written.is_none());
        // Written chunks vouch for the cells, and for a state within the
        // skin when none flagged a cell.
        let vouched = std::mem::take(&mut self.vouched) || written.is_some();
        let check = |list: &Self, vouched| match &known {
            Some(cells) => list.check_cells(state, width, cells),
            None => list.check(state, width, pool, vouched),
        };
        let mut verdict = match &written {
            Some(w) if !w.flagged => Verdict {
                same_cells: true,
                over: Vec::new(),
            },
            _ => check(self, vouched)?,
        };
        let pending = std::mem::take(&mut self.pending);
        let mut divided = Some(Vec::new());
        let mut rebuilt = false;
        if !(verdict.same_cells && verdict.over.is_empty()) {
            let patch = std::time::Instant::now();
            let mut kept = true;
            if !verdict.same_cells {
                kept = match self.take_divisions(state, width, &pending, pool) {
                    Some(touched) => {
                        divided = Some(touched);
                        true
                    }
                    None => false,
                };
                if kept {
                    verdict = check(self, false)?;
                    kept = verdict.same_cells;
                }
            }
            if kept && !verdict.over.is_empty() {
                divided = None;
                kept = self.relist(state, width, &verdict.over, pool);
            }
            self.patch_seconds += patch.elapsed().as_secs_f64();
            if !kept {
                divided = None;
                let rebuild = std::time::Instant::now();
                self.rebuild_on(state, width, pool)?;
                self.rebuild_seconds += rebuild.elapsed().as_secs_f64();
                rebuilt = true;
            }
        }
        self.rods
            .resize(n, Rod::new(glam::DVec2::ZERO, 0.0, width, width));
        if written.is_some() && !rebuilt {
            self.written += 1;
        } else if let Some(cells) = known.filter(|_| !rebuilt) {
            // The other rods are the last update's, at the same values.
            for i in cells {
                let k = self.rank[i] as usize;
                self.rods[k] = Rod::new(state.pos[i], state.theta[i], state.len[i], width);
            }
        } else {
            let (source, ahead) = (&self.source, self.scattered && n >= PREFETCH_MIN_CELLS);
            let items = self
                .rods
                .chunks_mut(PASS_CHUNK)
                .zip(source.chunks(PASS_CHUNK));
            map_items(pool_for(pool, n), items, |(rods, source)| {
                fill_rods(rods, |k| source[k] as usize, state, width, ahead);
            });
        }
        self.rods_dirty = false;
        self.divided = divided.map(|touched| (version, touched));
        Ok(())
    }

    /// [`Self::check`] for a state that differs from the last update's
    /// only at `cells` (packed indices, ascending; cells the list does not
    /// hold yet come last): the others were finite and within half the
    /// skin then, and are the same now.
    fn check_cells(
        &self,
        state: &CellState,
        width: f64,
        cells: &[usize],
    ) -> Result<Verdict, GridError> {
        let n = state.len();
        if let Some(&i) = cells.iter().filter(|&&i| !state.is_finite_at(i)).min() {
            return Err(GridError::NonFinite { index: i });
        }
        let same_cells = self.entities.len() == n && self.reference.pos.len() == n;
        let mut over = Vec::new();
        if same_cells {
            // `cells` ascend, so these are the first ones in packed order.
            for &i in cells {
                if over.len() <= MAX_RELISTED && self.is_past_half_skin(state, width, i) {
                    over.push(i as u32);
                }
            }
        }
        Ok(Verdict { same_cells, over })
    }

    /// Whether cell `i`'s axis moved, with its slack, past half the skin
    /// since its reference ([`Self::check`]'s test, one cell at a time).
    #[inline]
    fn is_past_half_skin(&self, state: &CellState, width: f64, i: usize) -> bool {
        let r = &self.reference;
        let moved = axis_move(
            (state.pos[i], state.theta[i], state.len[i]),
            (r.pos[i], r.theta[i], r.len[i]),
            width,
        );
        moved + r.slack[i] > 0.5 * self.skin * width
    }

    /// Note the divisions since the last update: if they are what changed
    /// the cells, the next update takes them in without a rebuild (see the
    /// module's notes); otherwise it rebuilds, as for any change of cells.
    pub fn note_divisions(&mut self, divisions: impl IntoIterator<Item = Division>) {
        self.pending.extend(divisions);
    }

    /// List again the few cells `over` (packed indices, in order) that
    /// moved past half the skin, instead of rebuilding for all: each
    /// one's reference becomes its geometry in `state`, and it is listed
    /// with every cell whose reference axis lies closer to its axis than
    /// `d + skin` plus that cell's slack (the pairs it had stay listed).
    /// Returns false, changing nothing, for more than [`MAX_RELISTED`]
    /// cells or when enough cells have been listed again since the last
    /// rebuild (their sorted places no longer follow the grid); the caller
    /// then rebuilds.
    fn relist(&mut self, state: &CellState, width: f64, over: &[u32], pool: Option<&Team>) -> bool {
        let n = state.len();
        if over.len() > MAX_RELISTED || self.moved_out + over.len() > max_appended(n) {
            return false;
        }
        let reach = width + self.skin * width;
        // Every cell's reference becomes its present geometry first, so
        // the cells are listed against each other's new references.
        let rods: Vec<(usize, Rod)> = over
            .iter()
            .map(|&i| {
                let i = i as usize;
                let r = &mut self.reference;
                r.pos[i] = state.pos[i];
                r.theta[i] = state.theta[i];
                r.len[i] = state.len[i];
                r.slack[i] = 0.0;
                (
                    i,
                    Rod::new(state.pos[i], state.theta[i], state.len[i], width),
                )
            })
            .collect();
        // Then one pass over the references, in ranges on the team, finds
        // every reference near any of them (the pairs are sorted below, so
        // their order is not kept), rather than a pass for each cell.
        let (r, rank) = (&self.reference, &self.rank);
        let starts = (0..n).step_by(PASS_CHUNK);
        let found = map_items(pool_for(pool, n), starts, |lo| {
            let mut found = Vec::new();
            let hi = (lo + PASS_CHUNK).min(n);
            let mut near = [false; PASS_CHUNK];
            for &(i, rod) in &rods {
                near_centres(&mut near[..hi - lo], r, lo, &rod, reach, width);
                for j in (lo..hi).filter(|j| near[j - lo]) {
                    let h = 0.5 * (r.len[j] - width).max(0.0);
                    let within = reach + r.slack[j];
                    if j == i || (r.pos[j] - rod.c).length() >= rod.h + h + within {
                        continue;
                    }
                    let other = Rod::new(r.pos[j], r.theta[j], r.len[j], width);
                    let cp = crate::geometry::closest_points_segments(
                        rod.c, rod.u, rod.h, other.c, other.u, other.h,
                    );
                    if (cp.on_a - cp.on_b).length() < within {
                        let (a, b) = (rank[i], rank[j]);
                        found.push((a.min(b), a.max(b)));
                    }
                }
            }
            found
        });
        let mut extra: Vec<(u32, u32)> = found.into_iter().flatten().collect();
        extra.sort_unstable();
        extra.dedup();
        extra.retain(|&(k, m)| {
            !self.partners[self.start[k as usize] as usize..self.start[k as usize + 1] as usize]
                .contains(&m)
        });
        self.add_pairs(n, &extra);
        self.moved_out += over.len();
        self.relisted += over.len() as u64;
        true
    }

    /// The list's pairs for `n` rods with `extra` (sorted, new) merged in.
    fn add_pairs(&mut self, n: usize, extra: &[(u32, u32)]) {
        self.version += 1;
        let old = self.start.len() - 1;
        assert!(old <= n, "the list's rods are more than the state's");
        let end = self.partners.len();
        // Rods appended since the list was built: no partners yet.
        self.start.resize(n + 1, end as u32);
        if extra.is_empty() {
            return;
        }
        // In place, from the back, a block of segments at a time (one
        // move each): the rods after the last rod with new pairs move up by
        // all of them, that rod takes its own after its old ones, and so
        // on down to the first. Rods before the first keep their segments
        // where they are.
        let (start, partners, first) = (&mut self.start, &mut self.partners, &mut self.first);
        partners.resize(end + extra.len(), 0);
        first.resize(end + extra.len(), 0);
        // `e` new pairs are not placed yet: those of rods up to `extra[e - 1].0`.
        let mut e = extra.len();
        // The block is rods `g + 1..hi`, whose segments were `from..to`.
        let (mut hi, mut to) = (n, end);
        while e > 0 {
            let g = extra[e - 1].0 as usize;
            let count = extra[..e]
                .iter()
                .rev()
                .take_while(|p| p.0 as usize == g)
                .count();
            let from = start[g + 1] as usize;
            partners.copy_within(from..to, from + e);
            first.copy_within(from..to, from + e);
            for s in &mut start[g + 1..hi] {
                *s += e as u32;
            }
            let at = from + e - count;
            for (slot, &(_, m)) in partners[at..from + e].iter_mut().zip(&extra[e - count..e]) {
                *slot = m;
            }
            first[at..from + e].fill(g as u32);
            e -= count;
            (hi, to) = (g + 1, from);
        }
        start[n] = partners.len() as u32;
    }

    /// Each of the rods `mothers` (sorted indices, at most
    /// [`FEW_MOTHERS`]) with its partners both ways: those after it are its
    /// own segment; those before it list it in theirs, which lie before
    /// its own, so each mother's value is looked for there, a block of
    /// pairs at a time in vector lanes (on `pool`'s threads), and the rod of
    /// each hit is the hit pair's first rod. `None` if a rod is a
    /// mother twice.
    fn partners_of_few(&self, mothers: &[u32], pool: Option<&Team>) -> Option<Vec<Vec<u32>>> {
        const BLOCK: usize = 4096;
        let mut unique = mothers.to_vec();
        unique.sort_unstable();
        unique.dedup();
        if unique.len() != mothers.len() {
            return None;
        }
        let (start, partners) = (&self.start, &self.partners);
        let near = mothers
            .iter()
            .map(|&r| {
                let before = start[r as usize] as usize;
                let blocks = (0..before).step_by(BLOCK);
                let hits = map_items(pool_for(pool, before / 8), blocks, |lo| {
                    let block = &partners[lo..(lo + BLOCK).min(before)];
                    let any = on_widest(
                        #[inline(always)]
                        || block.iter().fold(false, |any, &m| any | (m == r)),
                    );
                    let mut hits = Vec::new();
                    if any {
                        hits.extend(
                            (block.iter().enumerate())
                                .filter(|p| *p.1 == r)
                                .map(|p| lo + p.0),
                        );
                    }
                    hits
                });
                let mut near: Vec<u32> = (hits.into_iter().flatten())
                    .map(|j| self.first[j])
                    .collect();
                near.extend_from_slice(&partners[before..start[r as usize + 1] as usize]);
                near
            })
            .collect();
        Some(near)
    }

    /// [`Self::partners_of_few`] for any number of mothers, in one pass
    /// over every pair (on `pool`'s threads).
    fn partners_of_many(&self, mothers: &[u32], pool: Option<&Team>) -> Option<Vec<Vec<u32>>> {
        let old = self.start.len() - 1;
        let mut slot = vec![u32::MAX; old];
        for (t, &m) in mothers.iter().enumerate() {
            if slot[m as usize] != u32::MAX {
                return None;
            }
            slot[m as usize] = t as u32;
        }
        let mut near: Vec<Vec<u32>> = vec![Vec::new(); mothers.len()];
        let (start, partners, slot) = (&self.start, &self.partners, &slot);
        let starts = (0..old).step_by(PASS_CHUNK);
        let found = map_items(pool_for(pool, old), starts, |lo| {
            let mut found: Vec<(u32, u32)> = Vec::new();
            for k in lo..(lo + PASS_CHUNK).min(old) {
                let pairs = &partners[start[k] as usize..start[k + 1] as usize];
                if slot[k] != u32::MAX {
                    found.extend(pairs.iter().map(|&m| (slot[k], m)));
                }
                for &m in pairs {
                    if slot[m as usize] != u32::MAX {
                        found.push((slot[m as usize], k as u32));
                    }
                }
            }
            found
        });
        for (t, m) in found.into_iter().flatten() {
            near[t as usize].push(m);
        }
        Some(near)
    }

    /// Take `divisions` into the list for `state`, whose cells are the
    /// list's followed by the second daughters in order, and return the
    /// sorted indices whose rods or partners this changed. Returns `None`,
    /// changing nothing, when `state` is not that or the list has appended
    /// enough rods; the caller then rebuilds.
    fn take_divisions(
        &mut self,
        state: &CellState,
        width: f64,
        divisions: &[Division],
        pool: Option<&Team>,
    ) -> Option<Vec<u32>> {
        let old = self.entities.len();
        let n = state.len();
        let added = divisions.len();
        if added == 0
            || n != old + added
            || self.appended + added > max_appended(n)
            || self.reference.pos.len() != old
            || !same_entities(&state.entity[..old], &self.entities)
            || divisions
                .iter()
                .zip(&state.entity[old..])
                .any(|(d, &e)| d.daughter != e)
        {
            return None;
        }
        // The mothers' packed and sorted indices.
        let mut mothers = Vec::with_capacity(added);
        for d in divisions {
            let i = if state.entity.get(d.mother_hint) == Some(&d.mother) && d.mother_hint < old {
                d.mother_hint
            } else {
                state.entity[..old].iter().position(|&e| e == d.mother)?
            };
            mothers.push(i);
        }
        let sorted_mother: Vec<u32> = mothers.iter().map(|&i| self.rank[i]).collect();
        let near = if added <= FEW_MOTHERS {
            self.partners_of_few(&sorted_mother, pool)?
        } else {
            self.partners_of_many(&sorted_mother, pool)?
        };
        // New pairs (lower sorted index, higher): each second daughter with
        // her mother's partners and her sister; two second daughters whose
        // mothers were partners.
        let mut extra: Vec<(u32, u32)> = Vec::new();
        for t in 0..added {
            let s = (old + t) as u32;
            extra.push((sorted_mother[t], s));
            extra.extend(near[t].iter().map(|&k| (k, s)));
            for (u, m) in sorted_mother.iter().enumerate().skip(t + 1) {
                if near[t].contains(m) {
                    extra.push((s, (old + u) as u32));
                }
            }
        }
        extra.sort_unstable();
        self.add_pairs(n, &extra);
        // The daughters' references and slack, from the mother's reference.
        let r = &mut self.reference;
        for (t, &i) in mothers.iter().enumerate() {
            let mother = Rod::new(r.pos[i], r.theta[i], r.len[i], width);
            let slack = r.slack[i];
            let j = old + t;
            for d in [i, j] {
                let rod = Rod::new(state.pos[d], state.theta[d], state.len[d], width);
                let far = [rod.c + rod.h * rod.u, rod.c - rod.h * rod.u]
                    .into_iter()
                    .map(|p| distance_to_axis(&mother, p))
                    .fold(0.0, f64::max);
                if d == i {
                    r.pos[i] = state.pos[i];
                    r.theta[i] = state.theta[i];
                    r.len[i] = state.len[i];
                    r.slack[i] = slack + far;
                } else {
                    r.pos.push(state.pos[j]);
                    r.theta.push(state.theta[j]);
                    r.len.push(state.len[j]);
                    r.slack.push(slack + far);
                }
            }
        }
        self.entities.extend_from_slice(&state.entity[old..]);
        self.source.extend((old..n).map(|j| j as u32));
        self.rank.extend((old..n).map(|j| j as u32));
        self.appended += added;
        self.patched += added as u64;
        // What changed for the force kernel: the mothers' and daughters'
        // rods, and the pairs of every rod listed with a daughter.
        let mut touched: Vec<u32> = sorted_mother;
        touched.extend(near.into_iter().flatten());
        touched.extend((old..n).map(|j| j as u32));
        touched.sort_unstable();
        touched.dedup();
        Some(touched)
    }

    /// Whether the last update rebuilt the list from a fresh grid: its
    /// sorted order is then the grid's, with no appended rod.
    pub fn is_fresh(&self) -> bool {
        self.appended == 0 && self.moved_out == 0 && !self.entities.is_empty()
    }

    /// The sorted index of each packed cell.
    pub fn rank(&self) -> &[u32] {
        &self.rank
    }

    /// The listed cells' entities in the list's (sorted) order.
    pub fn sorted_entities(&self) -> Vec<Entity> {
        self.source
            .iter()
            .map(|&i| self.entities[i as usize])
            .collect()
    }

    /// The packed index of each rod in the list's (sorted) order.
    pub fn source(&self) -> &[u32] {
        &self.source
    }

    /// Follow a change of the packed order only: `new_of_old[i]` is the
    /// new packed index of the cell at packed index `i`, and `state` is
    /// packed in the new order (the same cells, the same values). The pairs
    /// and the rods, which are in the list's own order, do not change.
    pub fn renumber(&mut self, new_of_old: &[u32], state: &CellState) {
        let n = new_of_old.len();
        assert!(
            n == self.entities.len() && n == state.len() && self.pending.is_empty(),
            "renumber: the list is not the state's"
        );
        self.renumbers += 1;
        let old_of_new = crate::mechanics::ranks_of(new_of_old);
        fn permute<T: Copy>(v: &mut Vec<T>, old_of_new: &[u32]) {
            *v = old_of_new.iter().map(|&i| v[i as usize]).collect();
        }
        let r = &mut self.reference;
        permute(&mut r.pos, &old_of_new);
        permute(&mut r.theta, &old_of_new);
        permute(&mut r.len, &old_of_new);
        permute(&mut r.slack, &old_of_new);
        self.entities.clone_from(&state.entity);
        for i in &mut self.source {
            *i = new_of_old[*i as usize];
        }
        self.rank = crate::mechanics::ranks_of(&self.source);
        self.scattered = scattered(&self.source);
    }

    /// A writer of the rods of the state the list is updated for next, to
    /// be handed to the pass that computes that state (a stepper's stage),
    /// chunk by chunk of [`PASS_CHUNK`] cells ([`RodWriter::into_chunks`]):
    /// each chunk writes its cells' rods in the list's order and checks
    /// them against the skin while their values are at hand, and
    /// [`Self::update_written`] then has nothing left to read. `None`
    /// when the list does not hold `n` cells or has divisions to take in
    /// (then update as usual).
    pub fn rod_writer(&mut self, n: usize, width: f64) -> Option<RodWriter<'_>> {
        let holds = self.pending.is_empty()
            && self.rods.len() == n
            && self.rank.len() == n
            && self.entities.len() == n
            && self.reference.pos.len() == n;
        #[cfg(test)]
        let holds = holds && !self.refuse_writers;
        if !holds {
            return None;
        }
        self.rods_dirty = true;
        let stamp = self.rod_stamp(n, width);
        Some(RodWriter {
            rods: self.rods.as_mut_ptr(),
            rank: &self.rank,
            entities: &self.entities,
            reference: &self.reference,
            limit: 0.5 * self.skin * width,
            stamp,
            _rods: std::marker::PhantomData,
        })
    }

    /// What rods written now for `cells` cells of `width` are written for:
    /// the list as it is.
    fn rod_stamp(&self, cells: usize, width: f64) -> RodStamp {
        RodStamp {
            version: self.version,
            renumbers: self.renumbers,
            cells,
            width,
        }
    }

    /// [`Self::update_on`] for a state whose rods a [`RodWriter`] of this
    /// list wrote (`written`, sealed by [`RodStamp::seal`]) from its
    /// values. When every chunk wrote its cells and found them the list's,
    /// and the list has not changed since the writer was made, the rods
    /// are the ones the update would fill: nothing is read unless a chunk
    /// found a cell past half the skin (or a non-finite value), and then
    /// only the check runs, and the cells are listed again as usual; the
    /// rods are filled again only if the list is rebuilt. Otherwise it is
    /// [`Self::update_on`]. Either way the list and its rods end as
    /// [`Self::update_on`] leaves them.
    pub fn update_written(
        &mut self,
        state: &CellState,
        width: f64,
        pool: Option<&Team>,
        written: Option<Written>,
    ) -> Result<(), GridError> {
        self.update_with(state, width, pool, None, written)
    }

    /// [`Self::forces`] for a state whose rods `written` are
    /// ([`Self::update_written`]).
    pub fn forces_written(
        &mut self,
        state: &CellState,
        law: &ContactLaw,
        pool: Option<&Team>,
        written: Option<Written>,
        out: &mut ContactForces,
    ) -> Result<(), GridError> {
        self.update_written(state, law.width, pool, written)?;
        self.evaluate(law, pool, out);
        Ok(())
    }

    /// Listed pairs.
    pub fn pairs(&self) -> usize {
        self.partners.len()
    }

    /// Contact forces of `state` into `out`.
    pub fn forces(
        &mut self,
        state: &CellState,
        law: &ContactLaw,
        pool: Option<&Team>,
        out: &mut ContactForces,
    ) -> Result<(), GridError> {
        self.forces_written(state, law, pool, None, out)
    }

    /// When the last [`Self::update`] changed nothing but take divisions
    /// in, and `out` holds the forces this list evaluated just before
    /// (with the same law, at the same cells but the mothers), bring `out`
    /// to the new state by evaluating again only the part of the colony
    /// the divisions touched (`ContactForces::patch`): the same bits as
    /// [`Self::evaluate`]. Returns false, with `out` unchanged, when the
    /// update did anything else; then evaluate.
    pub fn patch_forces(
        &self,
        law: &ContactLaw,
        pool: Option<&Team>,
        out: &mut ContactForces,
    ) -> bool {
        let Some((version, touched)) = &self.divided else {
            return false;
        };
        if self.rods_dirty {
            return false;
        }
        // `out` is this list's last evaluation, before the divisions.
        if out.list_version != Some(*version) {
            return false;
        }
        let done = out.patch(
            &self.rods,
            &self.rank,
            self.partners_list(),
            law,
            pool,
            touched,
        );
        if done {
            out.list_version = Some(self.version);
        }
        done
    }

    /// Contact forces of the state of the last [`Self::update`] into `out`.
    pub fn evaluate(&self, law: &ContactLaw, pool: Option<&Team>, out: &mut ContactForces) {
        assert!(!self.rods_dirty, "the rods are not the last update's");
        out.compute_with(&self.rods, &self.rank, self.partners_list(), law, pool);
        out.list_version = Some(self.version);
    }

    fn partners_list(&self) -> Partners<'_> {
        Partners::List {
            start: &self.start,
            partners: &self.partners,
            first: &self.first,
        }
    }

    /// `f(i, j, contact)` for every overlapping pair of `state` (packed
    /// indices) where it is `Some`, collected in the order of
    /// [`Self::for_each_contact`]; the pairs are visited in fixed chunks on
    /// `pool`, so the result does not depend on the number of threads.
    pub fn collect_contacts<T: Send + 'static>(
        &mut self,
        state: &CellState,
        law: &ContactLaw,
        pool: Option<&Team>,
        f: impl Fn(usize, usize, Contact) -> Option<T> + Sync,
    ) -> Result<Vec<T>, GridError> {
        let parts = self.collect_by_chunk(state, law, pool, |list, range, out| {
            let (rods, source, partners) = (&list.rods, &list.source, list.partners_list());
            for_each_contact_from(rods, source, &partners, law, range, |i, j, c| {
                out.extend(f(i, j, c))
            });
        })?;
        let mut all = Vec::with_capacity(parts.iter().map(Vec::len).sum());
        for part in parts {
            all.extend(part);
        }
        Ok(all)
    }

    /// `f(i, j, overlap)` of every overlapping pair of `state` (packed
    /// indices, the overlap in `d`) where it is `Some`, in the order of
    /// [`Self::collect_contacts`], with the same overlaps to the bit: the
    /// pairs go through the force kernel's vector lanes
    /// ([`crate::contact_batch`]) instead of the scalar law one at a time.
    /// The results come chunk by chunk, not copied into one buffer.
    pub fn collect_overlaps<T: Send + 'static>(
        &mut self,
        state: &CellState,
        law: &ContactLaw,
        pool: Option<&Team>,
        f: impl Fn(usize, usize, f64) -> Option<T> + Sync,
    ) -> Result<std::iter::Flatten<std::vec::IntoIter<Vec<T>>>, GridError> {
        let parts = self.collect_by_chunk(state, law, pool, |list, range, out| {
            let (rods, source) = (&list.rods, &list.source);
            let mut batch = PairBatch::default();
            let flush = |batch: &mut PairBatch, out: &mut Vec<T>| {
                batch.evaluate(law);
                for p in 0..batch.len() {
                    if let Some(c) = batch.contact(p, rods, law) {
                        let (i, j) = (source[c.first as usize], source[c.second as usize]);
                        out.extend(f(i as usize, j as usize, c.overlap));
                    }
                }
                batch.clear();
            };
            for k in range {
                for &m in &list.partners[list.start[k] as usize..list.start[k + 1] as usize] {
                    batch.push(rods, k as u32, m);
                    if batch.is_full() {
                        flush(&mut batch, out);
                    }
                }
            }
            flush(&mut batch, out);
        })?;
        Ok(parts.into_iter().flatten())
    }

    /// The list made valid for `state`, then `visit(list, rods, out)` for
    /// fixed chunks of its rods (sorted indices) on `pool`: each chunk's
    /// results, in chunk order (the visit's order, whatever the number of
    /// threads). A chunk's buffer has room for a result per listed pair, so
    /// it is never reallocated.
    fn collect_by_chunk<T: Send>(
        &mut self,
        state: &CellState,
        law: &ContactLaw,
        pool: Option<&Team>,
        visit: impl Fn(&Self, std::ops::Range<usize>, &mut Vec<T>) + Sync,
    ) -> Result<Vec<Vec<T>>, GridError> {
        self.update_on(state, law.width, pool)?;
        let n = self.rods.len();
        let list = &*self;
        let chunks = (0..n.div_ceil(KERNEL_CHUNK))
            .map(|c| c * KERNEL_CHUNK..((c + 1) * KERNEL_CHUNK).min(n));
        Ok(map_items(pool_for(pool, n), chunks, |range| {
            let listed = (list.start[range.end] - list.start[range.start]) as usize;
            let mut out = Vec::with_capacity(listed);
            visit(list, range, &mut out);
            out
        }))
    }

    /// Call `f(i, j, contact)` for every overlapping pair of `state` (packed
    /// indices), in a fixed order.
    pub fn for_each_contact(
        &mut self,
        state: &CellState,
        law: &ContactLaw,
        f: impl FnMut(usize, usize, Contact),
    ) -> Result<(), GridError> {
        self.update(state, law.width)?;
        for_each_contact_in(&self.rods, &self.source, self.partners_list(), law, f);
        Ok(())
    }
}

/// What a [`RodWriter`]'s rods were written for: the list as it was (its
/// version and packed order), the number of cells and the width.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RodStamp {
    version: u64,
    renumbers: u64,
    cells: usize,
    width: f64,
}

/// The rods of a state written into the list by the pass that computed the
/// state ([`NeighbourList::rod_writer`]), split into the pass's chunks.
pub struct RodWriter<'a> {
    /// The list's rods, `rank.len()` of them, written through this pointer
    /// at `rank[i]` by the chunk of cell `i` only.
    rods: *mut Rod,
    rank: &'a [u32],
    entities: &'a [Entity],
    reference: &'a Reference,
    limit: f64,
    stamp: RodStamp,
    _rods: std::marker::PhantomData<&'a mut [Rod]>,
}

impl<'a> RodWriter<'a> {
    /// The writer's chunks, one for each [`PASS_CHUNK`] cells of the packed
    /// order in order (cells `c·PASS_CHUNK..`), each to write its own
    /// cells' rods once, and the stamp that seals their results.
    pub fn into_chunks(self) -> (RodStamp, Vec<RodChunk<'a>>) {
        let n = self.rank.len();
        let chunks = (0..n.div_ceil(PASS_CHUNK))
            .map(|c| {
                let lo = c * PASS_CHUNK;
                RodChunk {
                    rods: self.rods,
                    cells: n,
                    lo,
                    rank: &self.rank[lo..(lo + PASS_CHUNK).min(n)],
                    entities: self.entities,
                    reference: self.reference,
                    limit: self.limit,
                    width: self.stamp.width,
                }
            })
            .collect();
        (self.stamp, chunks)
    }
}

/// One chunk of a [`RodWriter`]: the rods of its cells, written once.
pub struct RodChunk<'a> {
    rods: *mut Rod,
    cells: usize,
    lo: usize,
    rank: &'a [u32],
    entities: &'a [Entity],
    reference: &'a Reference,
    limit: f64,
    width: f64,
}

// SAFETY: a chunk writes only the rods at the ranks of its own cells, and
// no two chunks of a writer share a cell; the ranks are a permutation (the
// inverse of the list's sorted order), so no two chunks share a rod. The
// writer borrows the list mutably for as long as any chunk lives.
unsafe impl Send for RodChunk<'_> {}

/// A [`RodChunk`]'s result: whether its cells were the list's, finite and
/// within the skin.
#[derive(Debug, Clone, Copy)]
pub struct ChunkWritten {
    lo: usize,
    same_cells: bool,
    flagged: bool,
}

impl RodChunk<'_> {
    /// Write the rods of this chunk's cells from their values in the state
    /// the list will be updated for (`entity`, `pos`, `theta`, `len`:
    /// one per cell of the chunk, in packed order), and check them as the
    /// update would.
    pub fn write(
        self,
        entity: &[Entity],
        pos: &[glam::DVec2],
        theta: &[f64],
        len: &[f64],
    ) -> ChunkWritten {
        self.write_cells(entity, false, pos, theta, len)
    }

    /// [`Self::write`] for cells the caller vouches are those of the state
    /// of the list's last update, in the same order (as a stepper knows
    /// between the evaluations of one step, whose states all hold the
    /// cells of its start): the entities are compared only in debug and
    /// test builds, where a wrong voucher panics.
    pub fn write_same_cells(
        self,
        entity: &[Entity],
        pos: &[glam::DVec2],
        theta: &[f64],
        len: &[f64],
    ) -> ChunkWritten {
        self.write_cells(entity, true, pos, theta, len)
    }

    fn write_cells(
        self,
        entity: &[Entity],
        vouched: bool,
        pos: &[glam::DVec2],
        theta: &[f64],
        len: &[f64],
    ) -> ChunkWritten {
        let (lo, m) = (self.lo, self.rank.len());
        assert!(
            entity.len() == m && pos.len() == m && theta.len() == m && len.len() == m,
            "a chunk's values are its cells'"
        );
        let same = if vouched && !cfg!(any(test, debug_assertions)) {
            true
        } else {
            let same = same_entities(entity, &self.entities[lo..lo + m]);
            assert!(same || !vouched, "the cells vouched for are the list's");
            same
        };
        let flagged = any_over_or_non_finite(
            self.reference,
            lo,
            (pos, theta, len),
            self.limit,
            self.width,
        );
        let (rods, cells, rank) = (self.rods, self.cells, self.rank);
        build_rods(pos, theta, len, self.width, |j, rod| {
            let k = rank[j] as usize;
            assert!(k < cells);
            // SAFETY: `k` is in bounds, and no other chunk writes rod `k`
            // (see `RodChunk`'s `Send`); the list is borrowed mutably by
            // the writer, so nothing reads it meanwhile.
            unsafe { rods.add(k).write(rod) };
        });
        ChunkWritten {
            lo,
            same_cells: same,
            flagged,
        }
    }
}

/// The sealed results of every chunk of a [`RodWriter`], for
/// [`NeighbourList::update_written`].
#[derive(Debug)]
pub struct Written {
    stamp: RodStamp,
    /// Every chunk wrote its cells, each found them the list's.
    same_cells: bool,
    /// Some chunk found a cell with a non-finite value or past half the
    /// skin.
    flagged: bool,
}

impl RodStamp {
    /// Seal the chunks' results: clean when every chunk of the writer wrote
    /// its cells (each once, in order) and found them clean.
    pub fn seal(self, parts: impl IntoIterator<Item = ChunkWritten>) -> Written {
        let (mut expected, mut same_cells, mut flagged) = (0, true, false);
        for part in parts {
            same_cells &= part.same_cells && part.lo == expected;
            flagged |= part.flagged;
            expected += PASS_CHUNK;
        }
        same_cells &= expected == self.cells.div_ceil(PASS_CHUNK) * PASS_CHUNK;
        Written {
            stamp: self,
            same_cells,
            flagged,
        }
    }
}

/// How far, at most, a point of the axis of a rod at `now` (centre, angle,
/// length) lies from the axis at `reference`: `|Δr| + |Δθ| max(h, h₀) +
/// |h − h₀|`, with the axis' half-lengths `h = max(l − d, 0)/2` (the list's
/// pairs are of axes, so only axis points count; see the module's notes).
#[inline(always)]
fn axis_move(now: (glam::DVec2, f64, f64), reference: (glam::DVec2, f64, f64), width: f64) -> f64 {
    let ((p, th, l), (p0, th0, l0)) = (now, reference);
    let h = 0.5 * (l - width).max(0.0);
    let h0 = 0.5 * (l0 - width).max(0.0);
    (p - p0).length() + (th - th0).abs() * h.max(h0) + (h - h0).abs()
}

/// Whether some cell `lo + k` with the values `pos[k]`, `theta[k]`,
/// `len[k]` has a non-finite value or an axis that moved, with its slack,
/// more than `limit` from its reference in `r`: the list's check of a range
/// of cells ([`NeighbourList::check`], [`RodChunk::write`]) without
/// branches, in vector lanes.
#[inline(always)]
fn any_over_or_non_finite(
    r: &Reference,
    lo: usize,
    (pos, theta, len): (&[glam::DVec2], &[f64], &[f64]),
    limit: f64,
    width: f64,
) -> bool {
    let n = pos.len();
    let (pos0, theta0, len0, slack) = (
        &r.pos[lo..lo + n],
        &r.theta[lo..lo + n],
        &r.len[lo..lo + n],
        &r.slack[lo..lo + n],
    );
    // Every slice cut to one length: no bounds checks, and the loop runs in
    // the widest vector lanes.
    on_widest(
        #[inline(always)]
        || {
            let (theta, len) = (&theta[..n], &len[..n]);
            let mut flagged = false;
            for i in 0..n {
                let l = len[i];
                let moved = axis_move((pos[i], theta[i], l), (pos0[i], theta0[i], len0[i]), width);
                // A non-finite value makes `moved` NaN or infinite, except
                // a NaN length, which `max` drops.
                flagged |= (moved + slack[i] > limit) | moved.is_nan() | !l.is_finite();
            }
            flagged
        },
    )
}

/// Distance from `p` to `rod`'s axis segment.
fn distance_to_axis(rod: &Rod, p: glam::DVec2) -> f64 {
    let s = (p - rod.c).dot(rod.u).clamp(-rod.h, rod.h);
    (p - (rod.c + s * rod.u)).length()
}

/// Each pair's first rod for CSR offsets `start`: rod `k` for the
/// pairs `start[k]..start[k + 1]`.
fn firsts(start: &[u32]) -> Vec<u32> {
    let mut first = vec![0; start.last().map_or(0, |&e| e as usize)];
    for (k, w) in start.windows(2).enumerate() {
        first[w[0] as usize..w[1] as usize].fill(k as u32);
    }
    first
}

/// Whether the list's order (`source`: the packed index of each rod) reads
/// the packed cells out of turn: more than one rod in 16 not the packed
/// successor of the rod before it. Kept in the list's order
/// ([`crate::order`]) the cells are read in runs, and the processor fetches
/// them ahead on its own; asking for them too cost the step's packing,
/// list check and rod fill together about a tenth at 25,000 cells
/// (BENCHMARKS.md, session 23). Read in another order (spawn order), the
/// hints pay (session 13).
fn scattered(source: &[u32]) -> bool {
    let breaks = source.windows(2).filter(|w| w[1] != w[0] + 1).count();
    breaks > source.len() / 16
}

/// [`NeighbourList::relist`]'s first test, whether the centres of `rod`
/// and of each reference `lo..lo + near.len()` are closer than the two
/// half-axes plus `reach` and the reference's slack, in one pass in vector
/// lanes ([`on_widest`]): squared, and with a margin far above rounding,
/// so every reference that test keeps is kept here (the test then runs as
/// it stands on those) and nearly every one it rejects is rejected.
fn near_centres(near: &mut [bool], r: &Reference, lo: usize, rod: &Rod, reach: f64, width: f64) {
    let m = near.len();
    let (pos, len, slack) = (&r.pos[lo..lo + m], &r.len[lo..lo + m], &r.slack[lo..lo + m]);
    on_widest(
        #[inline(always)]
        || {
            for k in 0..m {
                let h = 0.5 * (len[k] - width).max(0.0);
                let bound = rod.h + h + reach + slack[k];
                let (x, y) = (pos[k].x - rod.c.x, pos[k].y - rod.c.y);
                near[k] = x * x + y * y <= bound * bound * (1.0 + 1e-9);
            }
        },
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec2;
    use rand::{RngExt, SeedableRng};

    fn cluster(seed: u64, n: usize) -> CellState {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
        let mut s = CellState::default();
        for _ in 0..n {
            let p = DVec2::new(rng.random_range(0.0..30.0), rng.random_range(0.0..30.0));
            s.push(
                Entity::from_raw_u32(s.len() as u32 + 1).unwrap(),
                p,
                rng.random_range(0.0..6.3),
                rng.random_range(1.0..8.0),
                1e-3,
                0,
            );
        }
        s
    }

    #[test]
    fn list_forces_equal_grid_forces_and_survive_small_moves() {
        let law = ContactLaw::new(1.0, 100.0);
        let mut state = cluster(4, 400);
        let mut list = NeighbourList::new(0.2);
        let mut by_list = ContactForces::default();
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(9);
        for round in 0..20 {
            list.forces(&state, &law, None, &mut by_list).unwrap();
            assert_forces_match_a_grid(&state, &by_list, &format!("round {round}"));
            // Small moves: a drift of 0.015 d per round in a direction of
            // each cell's own, plus jitter and a little rotation.
            for i in 0..state.len() {
                let dir = i as f64;
                state.pos[i] += 0.015 * DVec2::new(dir.cos(), dir.sin())
                    + DVec2::new(
                        rng.random_range(-0.005..0.005),
                        rng.random_range(-0.005..0.005),
                    );
                state.theta[i] += rng.random_range(-0.002..0.002);
                state.len[i] += 1e-3;
            }
        }
        // Drifts of 0.3 d in total, half the skin (0.1 d) at a time: the list
        // was rebuilt several times, but far from every round.
        assert!(
            list.rebuilds >= 2 && list.rebuilds < 20,
            "{} rebuilds",
            list.rebuilds
        );
    }

    #[test]
    fn a_renumbered_list_gives_the_same_forces_in_the_new_order_and_stays_exact() {
        let law = ContactLaw::new(1.0, 100.0);
        let state = cluster(6, 500);
        let mut list = NeighbourList::new(0.2);
        let mut before = ContactForces::default();
        list.forces(&state, &law, None, &mut before).unwrap();
        let rebuilds = list.rebuilds;
        assert!(list.is_fresh());
        // The cluster is packed in random order: far from the list's.
        let disorder = |list: &NeighbourList| crate::order::disorder(&[500], list.source());
        assert!(disorder(&list) > 0.5, "disorder {}", disorder(&list));
        // Pack the cells in the list's order, as `crate::order` does.
        let order = list.sorted_entities();
        let old_index = |e: Entity| state.entity.iter().position(|&x| x == e).unwrap();
        let mut sorted = CellState::default();
        for &e in &order {
            let i = old_index(e);
            sorted.push(
                e,
                state.pos[i],
                state.theta[i],
                state.len[i],
                state.rate[i],
                state.pop[i],
            );
        }
        let mut new_of_old = vec![0u32; state.len()];
        for (j, &e) in order.iter().enumerate() {
            new_of_old[old_index(e)] = j as u32;
        }
        list.renumber(&new_of_old, &sorted);
        assert_eq!(disorder(&list), 0.0);
        assert_eq!(list.sorted_entities(), sorted.entity);
        // Valid as it stands, and the same forces bit for bit, cell by cell.
        let mut after = ContactForces::default();
        list.forces(&sorted, &law, None, &mut after).unwrap();
        assert_eq!(list.rebuilds, rebuilds, "renumbering rebuilt the list");
        for (i, &j) in new_of_old.iter().enumerate() {
            let (a, b) = (before.force[i], after.force[j as usize]);
            assert_eq!(
                (a.x.to_bits(), a.y.to_bits()),
                (b.x.to_bits(), b.y.to_bits())
            );
            assert_eq!(
                before.torque[i].to_bits(),
                after.torque[j as usize].to_bits()
            );
        }
        // The references moved with their cells: moves are measured from
        // the right ones, so small moves keep the list exact and one past
        // half the skin is found.
        let mut moved = sorted.clone();
        for i in 0..moved.len() {
            moved.pos[i].x += 0.04;
        }
        list.forces(&moved, &law, None, &mut after).unwrap();
        assert_eq!(list.rebuilds, rebuilds, "moves within the skin rebuilt");
        assert_forces_match_a_grid(&moved, &after, "after small moves");
        let k = 17;
        moved.pos[k].y += 0.5;
        list.forces(&moved, &law, None, &mut after).unwrap();
        assert_eq!(list.relisted, 1, "the cell past the skin was not found");
        assert_forces_match_a_grid(&moved, &after, "after one far move");
    }

    /// Divide cell `i` of `state` in two along its axis, as the division
    /// stage does: the first daughter keeps the entity and the index, the
    /// second is appended with a new entity.
    fn divide(state: &mut CellState, i: usize, next_entity: u32) -> Division {
        let (p, th, l) = (state.pos[i], state.theta[i], state.len[i]);
        let u = DVec2::new(th.cos(), th.sin());
        state.pos[i] = p - 0.25 * l * u;
        state.len[i] = 0.5 * l;
        let daughter = Entity::from_raw_u32(next_entity).unwrap();
        state.push(
            daughter,
            p + 0.25 * l * u,
            th,
            0.5 * l,
            state.rate[i],
            state.pop[i],
        );
        Division {
            mother: state.entity[i],
            mother_hint: i,
            daughter,
        }
    }

    fn assert_forces_match_a_grid(state: &CellState, by_list: &ContactForces, what: &str) {
        let law = ContactLaw::new(1.0, 100.0);
        let mut grid = NeighbourGrid::default();
        grid.rebuild(state, 1.0).unwrap();
        let mut by_grid = ContactForces::default();
        by_grid.compute(&grid, &law, None);
        let scale: f64 = by_grid.force.iter().map(|f| f.length()).sum();
        assert!(scale > 0.0);
        for i in 0..state.len() {
            let df = (by_list.force[i] - by_grid.force[i]).length();
            let dt = (by_list.torque[i] - by_grid.torque[i]).abs();
            assert!(
                df <= 1e-12 * scale && dt <= 1e-12 * scale,
                "{what}, cell {i}: {df} {dt}"
            );
        }
    }

    /// An update told which cells changed (and which are new) leaves the
    /// list exactly as a full update does, whether it takes divisions in,
    /// lists cells again or rebuilds, and reports the same non-finite cell.
    #[test]
    fn an_update_told_what_changed_is_a_full_update() {
        let law = ContactLaw::new(1.0, 100.0);
        let mut state = cluster(9, 600);
        let mut full = NeighbourList::new(0.2);
        full.update(&state, 1.0).unwrap();
        let mut known = full.clone();
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(33);
        let mut next = 20_000;
        let (mut relisted, mut rebuilt) = (false, false);
        for round in 0..60 {
            let old = state.len();
            let mut changed = Vec::new();
            let mut divisions = Vec::new();
            if round % 2 == 0 {
                for _ in 0..rng.random_range(1..4) {
                    let i = rng.random_range(0..old);
                    if state.len[i] < 2.0 || changed.contains(&i) {
                        continue;
                    }
                    divisions.push(divide(&mut state, i, next));
                    next += 1;
                    changed.push(i);
                }
            }
            // A few cells moved: most a little, some past half the skin;
            // now and then more than can be listed again.
            let moved = if round % 7 == 6 {
                3 * MAX_RELISTED
            } else {
                rng.random_range(0..4)
            };
            for _ in 0..moved {
                let i = rng.random_range(0..old);
                let far = if rng.random_range(0..3) == 0 {
                    0.4
                } else {
                    0.02
                };
                state.pos[i] +=
                    DVec2::new(rng.random_range(-far..far), rng.random_range(-far..far));
                state.theta[i] += rng.random_range(-0.01..0.01);
                if !changed.contains(&i) {
                    changed.push(i);
                }
            }
            changed.sort_unstable();
            full.note_divisions(divisions.clone());
            known.note_divisions(divisions);
            let (a, b) = (full.rebuilds, full.relisted);
            full.update(&state, 1.0).unwrap();
            known
                .update_known(&state, 1.0, None, Some(&changed))
                .unwrap();
            relisted |= full.relisted > b;
            rebuilt |= full.rebuilds > a;
            let what = format!("round {round}");
            assert_eq!(known.rods, full.rods, "{what}: rods");
            assert_eq!(
                (&known.start, &known.partners, &known.source, &known.rank),
                (&full.start, &full.partners, &full.source, &full.rank),
                "{what}: pairs"
            );
            assert_eq!(known.entities, full.entities, "{what}");
            let bits = |r: &Reference| -> Vec<u64> {
                (r.pos.iter().flat_map(|p| [p.x, p.y]))
                    .chain(r.theta.iter().chain(&r.len).chain(&r.slack).copied())
                    .map(f64::to_bits)
                    .collect()
            };
            assert_eq!(
                bits(&known.reference),
                bits(&full.reference),
                "{what}: references"
            );
            assert_eq!(
                (
                    known.rebuilds,
                    known.relisted,
                    known.patched,
                    &known.divided
                ),
                (full.rebuilds, full.relisted, full.patched, &full.divided),
                "{what}"
            );
            let mut by_list = ContactForces::default();
            known.evaluate(&law, None, &mut by_list);
            assert_forces_match_a_grid(&state, &by_list, &what);
        }
        assert!(
            relisted && rebuilt,
            "relisted {relisted}, rebuilt {rebuilt}"
        );
        // A non-finite value among the changed cells: the same error.
        let i = state.len() / 2;
        state.theta[i] = f64::NAN;
        let e = full.clone().update(&state, 1.0).unwrap_err();
        assert_eq!(
            known
                .update_known(&state, 1.0, None, Some(&[i]))
                .unwrap_err(),
            e
        );
        assert_eq!(e, GridError::NonFinite { index: i });
    }

    #[test]
    fn divisions_are_taken_in_without_a_rebuild_and_lose_no_contact() {
        let law = ContactLaw::new(1.0, 100.0);
        let mut state = cluster(5, 300);
        let mut list = NeighbourList::new(0.2);
        let mut by_list = ContactForces::default();
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(21);
        let mut next = 10_000;
        for round in 0..30 {
            list.forces(&state, &law, None, &mut by_list).unwrap();
            assert_forces_match_a_grid(&state, &by_list, &format!("round {round}"));
            // Two or three divisions, some with a wrong index hint, then
            // moves of up to 0.03 d and a little rotation: the slack of
            // daughters of much-moved mothers forces rebuilds now and then.
            let mut divisions = Vec::new();
            for _ in 0..rng.random_range(2..4) {
                let i = rng.random_range(0..state.len());
                if state.len[i] < 2.0
                    || divisions
                        .iter()
                        .any(|d: &Division| d.mother == state.entity[i])
                {
                    continue;
                }
                let mut d = divide(&mut state, i, next);
                next += 1;
                if rng.random_range(0..3) == 0 {
                    d.mother_hint = rng.random_range(0..state.len());
                }
                divisions.push(d);
            }
            for i in 0..state.len() {
                state.pos[i] += DVec2::new(
                    rng.random_range(-0.015..0.015),
                    rng.random_range(-0.015..0.015),
                );
                state.theta[i] += rng.random_range(-0.002..0.002);
                state.len[i] += 1e-3;
            }
            list.note_divisions(divisions);
        }
        list.forces(&state, &law, None, &mut by_list).unwrap();
        assert_forces_match_a_grid(&state, &by_list, "last round");
        assert!(
            list.patched >= 20 && list.rebuilds >= 2,
            "{} divisions taken in, {} rebuilds",
            list.patched,
            list.rebuilds
        );
    }

    #[test]
    fn a_daughter_carries_her_mothers_move() {
        // B lies just outside the list's reach of A (1.21 d against 1.2).
        // A moves 0.09 d towards it, divides, and her first daughter moves
        // 0.09 d more, while B moves 0.09 d towards them: every move is
        // within half the skin (0.1 d), yet the two now overlap. Only the
        // slack the daughter took over from her mother catches it.
        let law = ContactLaw::new(1.0, 100.0);
        let mut state = CellState::default();
        for (k, y) in [(1, 0.0), (2, 1.21)] {
            let e = Entity::from_raw_u32(k).unwrap();
            state.push(e, DVec2::new(0.0, y), 0.0, 6.0, 1.0, 0);
        }
        let mut list = NeighbourList::new(0.2);
        let mut by_list = ContactForces::default();
        list.forces(&state, &law, None, &mut by_list).unwrap();
        assert_eq!(list.pairs(), 0);
        state.pos[0].y += 0.09;
        list.forces(&state, &law, None, &mut by_list).unwrap();
        let d = divide(&mut state, 0, 3);
        list.note_divisions([d]);
        state.pos[0].y += 0.09;
        state.pos[1].y -= 0.09;
        list.forces(&state, &law, None, &mut by_list).unwrap();
        assert!(
            by_list.force[1].y > 0.0,
            "B is pushed away from A's daughter"
        );
        assert_forces_match_a_grid(&state, &by_list, "after the division");
        // The daughter is listed again on her own, without a rebuild.
        assert_eq!(list.rebuilds, 1);
        assert!(list.relisted >= 1);
    }

    #[test]
    fn a_rods_move_is_its_axis_points_move() {
        let law = ContactLaw::new(1.0, 100.0);
        let cell = |k: u32| Entity::from_raw_u32(k).unwrap();
        // A short rod (l = 1.2 d: an axis of half-length 0.1 d) on a long
        // one. Turning it by 0.9 rad moves no axis point more than 0.09 d,
        // within half the skin: the list stays, and stays exact.
        let mut state = CellState::default();
        state.push(cell(1), DVec2::ZERO, 0.0, 5.0, 1.0, 0);
        state.push(cell(2), DVec2::new(0.0, 0.95), 0.0, 1.2, 1.0, 0);
        let mut list = NeighbourList::new(0.2);
        let mut by_list = ContactForces::default();
        list.forces(&state, &law, None, &mut by_list).unwrap();
        state.theta[1] += 0.9;
        list.forces(&state, &law, None, &mut by_list).unwrap();
        assert_eq!(
            (list.rebuilds, list.relisted),
            (1, 0),
            "the short rod's turn counted as a move past half the skin"
        );
        assert_forces_match_a_grid(&state, &by_list, "after the turn");
        // The same rod end-on to a third, 1.21 d from axis to axis: not
        // listed. Growing by 0.4 d moves its tip 0.2 d towards the third,
        // which moves 0.09 d towards it: they overlap, and only the growth
        // counted as a move catches it.
        let mut state = CellState::default();
        state.push(cell(1), DVec2::ZERO, 0.0, 1.2, 1.0, 0);
        state.push(cell(2), DVec2::new(0.1 + 1.21 + 1.0, 0.0), 0.0, 3.0, 1.0, 0);
        let mut list = NeighbourList::new(0.2);
        list.forces(&state, &law, None, &mut by_list).unwrap();
        assert_eq!(list.pairs(), 0);
        state.len[0] += 0.4;
        state.pos[1].x -= 0.09;
        list.forces(&state, &law, None, &mut by_list).unwrap();
        assert!(by_list.force[1].x > 0.0, "the third is pushed away");
        assert_forces_match_a_grid(&state, &by_list, "after the growth");
        assert_eq!((list.rebuilds, list.relisted), (1, 1));
    }

    #[test]
    fn a_few_cells_that_moved_far_are_listed_again_and_many_rebuild_the_list() {
        let law = ContactLaw::new(1.0, 100.0);
        let mut state = cluster(8, 300);
        let mut list = NeighbourList::new(0.2);
        let mut by_list = ContactForces::default();
        list.forces(&state, &law, None, &mut by_list).unwrap();
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(3);
        // Rounds of a few cells jumping up to 0.6 d and turning, into
        // partners they were never listed with, while the rest drift.
        for round in 0..20 {
            for _ in 0..rng.random_range(1..=MAX_RELISTED) {
                let i = rng.random_range(0..state.len());
                state.pos[i] +=
                    DVec2::new(rng.random_range(-0.6..0.6), rng.random_range(-0.6..0.6));
                state.theta[i] += rng.random_range(-0.3..0.3);
            }
            for i in 0..state.len() {
                state.pos[i] += DVec2::new(rng.random_range(-0.002..0.002), 0.0);
            }
            list.forces(&state, &law, None, &mut by_list).unwrap();
            assert_forces_match_a_grid(&state, &by_list, &format!("round {round}"));
        }
        // Rebuilds come only when the cells listed again since the last one
        // reach `max_appended` (20 here, against about 90 moved).
        assert!(list.relisted >= 20, "{} listed again", list.relisted);
        let rebuilds = list.rebuilds;
        assert!(rebuilds <= 10, "{rebuilds} rebuilds in 20 rounds");
        // More than MAX_RELISTED cells past half the skin: a rebuild.
        for i in 0..=MAX_RELISTED {
            state.pos[i].x += 0.3;
        }
        list.forces(&state, &law, None, &mut by_list).unwrap();
        assert_forces_match_a_grid(&state, &by_list, "many moved");
        assert_eq!(list.rebuilds, rebuilds + 1);
    }

    /// Cells listed again in the same update are listed against each
    /// other's new references: two rods that were never listed together
    /// (their axes 1.9 d apart, past `d + skin`) and both move 0.5 d, into
    /// each other, touch in the list too, though each one's new axis is
    /// still past `d + skin` from the other's old one.
    #[test]
    fn cells_listed_again_together_find_each_other() {
        let law = ContactLaw::new(1.0, 100.0);
        let mut state = cluster(9, 200);
        let (a, b) = (state.len(), state.len() + 1);
        for (k, y) in [0.0, 1.9].into_iter().enumerate() {
            let e = Entity::from_raw_u32(1000 + k as u32).unwrap();
            state.push(e, DVec2::new(60.0, y), 0.0, 4.0, 1e-3, 0);
        }
        let mut list = NeighbourList::new(0.2);
        let mut by_list = ContactForces::default();
        list.forces(&state, &law, None, &mut by_list).unwrap();
        assert_eq!(by_list.force[a], DVec2::ZERO);
        let (rebuilds, relisted) = (list.rebuilds, list.relisted);
        state.pos[a].y += 0.5;
        state.pos[b].y -= 0.5;
        list.forces(&state, &law, None, &mut by_list).unwrap();
        assert_eq!((list.rebuilds, list.relisted), (rebuilds, relisted + 2));
        assert!(by_list.force[a].y < 0.0 && by_list.force[b].y > 0.0);
        assert_forces_match_a_grid(&state, &by_list, "the two moved");
    }

    #[test]
    fn divisions_that_do_not_explain_the_cells_rebuild_the_list() {
        let law = ContactLaw::new(1.0, 100.0);
        let mut state = cluster(6, 200);
        let mut list = NeighbourList::new(0.2);
        let mut by_list = ContactForces::default();
        list.forces(&state, &law, None, &mut by_list).unwrap();
        let i = (0..state.len()).find(|&i| state.len[i] > 2.0).unwrap();
        let mut d = divide(&mut state, i, 5_000);
        d.daughter = Entity::from_raw_u32(5_001).unwrap();
        list.note_divisions([d]);
        list.forces(&state, &law, None, &mut by_list).unwrap();
        assert_eq!((list.rebuilds, list.patched), (2, 0));
        assert_forces_match_a_grid(&state, &by_list, "a wrong daughter");
        // Unnoted divisions rebuild too; noted ones do not.
        let j = (0..state.len()).find(|&j| state.len[j] > 2.0).unwrap();
        divide(&mut state, j, 5_002);
        list.forces(&state, &law, None, &mut by_list).unwrap();
        assert_eq!((list.rebuilds, list.patched), (3, 0));
        let k = (0..state.len()).find(|&k| state.len[k] > 2.0).unwrap();
        let d = divide(&mut state, k, 5_003);
        list.note_divisions([d]);
        list.forces(&state, &law, None, &mut by_list).unwrap();
        assert_eq!((list.rebuilds, list.patched), (3, 1));
        assert_forces_match_a_grid(&state, &by_list, "a noted division");
    }

    #[test]
    fn threads_change_nothing_in_the_list_or_the_forces() {
        // Large enough for the parallel kernel and light passes, and
        // several items of each.
        let n = crate::mechanics::PARALLEL_MIN_CELLS + 3 * PASS_CHUNK;
        let side = 180.0 * (n as f64 / 10_240.0).sqrt();
        let mut state = CellState::default();
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(11);
        for _ in 0..n {
            let p = DVec2::new(rng.random_range(0.0..side), rng.random_range(0.0..side));
            state.push(
                Entity::from_raw_u32(state.len() as u32 + 1).unwrap(),
                p,
                rng.random_range(0.0..6.3),
                rng.random_range(1.0..8.0),
                1e-3,
                0,
            );
        }
        let law = ContactLaw::new(1.0, 100.0);
        let pool = Team::new(3);
        let (mut one, mut many) = (NeighbourList::new(0.2), NeighbourList::new(0.2));
        let (mut f1, mut f2) = (ContactForces::default(), ContactForces::default());
        for round in 0..4 {
            one.forces(&state, &law, None, &mut f1).unwrap();
            many.forces(&state, &law, Some(&pool), &mut f2).unwrap();
            assert_eq!(one.start, many.start, "round {round}");
            assert_eq!(one.partners, many.partners, "round {round}");
            assert!(one.pairs() > n, "{} pairs", one.pairs());
            assert_eq!(f1.force, f2.force, "round {round}");
            assert_eq!(f1.torque, f2.torque, "round {round}");
            assert_eq!(f1.max_overlap, f2.max_overlap);
            // Moves past the skin: of one cell (both list it again), or
            // of more than MAX_RELISTED (both rebuild).
            let moved = if round == 1 { 1 } else { MAX_RELISTED + 1 };
            for i in 0..moved {
                state.pos[round * 100 + i] += DVec2::new(0.3, 0.0);
            }
        }
        assert_eq!((one.rebuilds, one.relisted), (3, 1));
        assert_eq!((many.rebuilds, many.relisted), (3, 1));
        // Contacts collected on the pool: those of the serial visit, in its order.
        let mut serial = Vec::new();
        one.for_each_contact(&state, &law, |i, j, c| serial.push((i, j, c)))
            .unwrap();
        let collected = many
            .collect_contacts(&state, &law, Some(&pool), |i, j, c| Some((i, j, c)))
            .unwrap();
        assert!(serial.len() > n / 2, "{} contacts", serial.len());
        assert_eq!(serial, collected);
        let odd = many
            .collect_contacts(&state, &law, Some(&pool), |i, j, _| {
                (i % 2 == 1).then_some((i, j))
            })
            .unwrap();
        let expected: Vec<_> = serial
            .iter()
            .filter(|c| c.0 % 2 == 1)
            .map(|c| (c.0, c.1))
            .collect();
        assert_eq!(odd, expected);
        // A non-finite value is reported with its index, by either.
        state.theta[n - 5] = f64::NAN;
        let e = many.forces(&state, &law, Some(&pool), &mut f2).unwrap_err();
        assert_eq!(e, GridError::NonFinite { index: n - 5 });
    }

    #[test]
    fn every_non_finite_value_is_reported_with_its_index() {
        let law = ContactLaw::new(1.0, 100.0);
        let mut base = cluster(7, 3 * PASS_CHUNK / 2);
        let n = base.len();
        // Short cells: a NaN length read as an axis of 0 is then no move
        // past the skin, which would hide it.
        for i in n - 6..n {
            base.len[i] = 1.1;
        }
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            for field in 0..4 {
                // With the list's cells (the move test's pass) and with a
                // changed cell (the finiteness pass alone).
                for changed in [false, true] {
                    let mut list = NeighbourList::new(0.2);
                    let mut out = ContactForces::default();
                    list.forces(&base, &law, None, &mut out).unwrap();
                    let mut state = base.clone();
                    let i = n - 3 - field;
                    match field {
                        0 => state.pos[i].x = bad,
                        1 => state.pos[i].y = bad,
                        2 => state.theta[i] = bad,
                        _ => state.len[i] = bad,
                    }
                    if changed {
                        state.entity[0] = Entity::from_raw_u32(99_999).unwrap();
                    }
                    let e = list.forces(&state, &law, None, &mut out).unwrap_err();
                    assert_eq!(
                        e,
                        GridError::NonFinite { index: i },
                        "{bad} in field {field}, changed {changed}"
                    );
                }
            }
        }
    }

    #[test]
    fn a_change_of_cells_rebuilds_the_list() {
        let law = ContactLaw::new(1.0, 100.0);
        let mut state = cluster(5, 50);
        let mut list = NeighbourList::new(0.2);
        let mut out = ContactForces::default();
        list.forces(&state, &law, None, &mut out).unwrap();
        list.forces(&state, &law, None, &mut out).unwrap();
        assert_eq!(list.rebuilds, 1);
        state.push(
            Entity::from_raw_u32(999).unwrap(),
            DVec2::new(5.0, 5.0),
            0.0,
            2.0,
            0.0,
            0,
        );
        list.forces(&state, &law, None, &mut out).unwrap();
        assert_eq!(list.rebuilds, 2);
        assert_eq!(out.force.len(), 51);
        // Another cell in one's place, with its values: as many cells, at
        // the same places, but not the list's.
        list.forces(&state, &law, None, &mut out).unwrap();
        assert_eq!(list.rebuilds, 2);
        state.entity[7] = Entity::from_raw_u32(1000).unwrap();
        list.forces(&state, &law, None, &mut out).unwrap();
        assert_eq!(list.rebuilds, 3);
    }

    /// `n` cells spread over a square of side `side`.
    fn spread(seed: u64, n: usize, side: f64) -> CellState {
        let mut s = cluster(seed, n);
        for p in &mut s.pos {
            *p *= side / 30.0;
        }
        s
    }

    /// The rods of `state` written by a pass, chunk by chunk, with the
    /// chunks `skip` leaves out: what the update is given.
    fn write_rods(list: &mut NeighbourList, state: &CellState, skip: Option<usize>) -> Written {
        let writer = list.rod_writer(state.len(), 1.0).expect("a writer");
        let (stamp, chunks) = writer.into_chunks();
        let parts = chunks
            .into_iter()
            .enumerate()
            .filter(|&(c, _)| Some(c) != skip)
            .map(|(c, chunk)| {
                let (lo, hi) = (c * PASS_CHUNK, ((c + 1) * PASS_CHUNK).min(state.len()));
                chunk.write(
                    &state.entity[lo..hi],
                    &state.pos[lo..hi],
                    &state.theta[lo..hi],
                    &state.len[lo..hi],
                )
            })
            .collect::<Vec<_>>();
        stamp.seal(parts)
    }

    /// Rods written by the pass that computed a state leave the list, its
    /// rods and its forces exactly as a full update of that state does;
    /// whatever the writer could not vouch for (a cell past half the
    /// skin, a non-finite value, a chunk left out, a list changed since)
    /// is a full update; and rods written but not taken in are never
    /// taken for the last update's.
    #[test]
    fn rods_written_by_the_pass_that_computed_a_state_are_the_updates_own() {
        let law = ContactLaw::new(1.0, 100.0);
        let team = Team::new(2);
        let start = spread(8, 5000, 140.0);
        let mut list = NeighbourList::new(0.2);
        list.update(&start, 1.0).unwrap();
        let moved = |by: f64, cell: Option<(usize, f64)>| {
            let mut s = start.clone();
            for i in 0..s.len() {
                let dir = i as f64;
                s.pos[i] += by * DVec2::new(dir.cos(), dir.sin());
                s.theta[i] += 0.1 * by;
                s.len[i] += 1e-3;
            }
            if let Some((i, far)) = cell {
                s.pos[i].x += far;
            }
            s
        };
        // What a full update leaves, and its forces.
        let full = |list: &NeighbourList, state: &CellState| {
            let mut list = list.clone();
            list.update_on(state, 1.0, Some(&team)).unwrap();
            let mut out = ContactForces::default();
            list.evaluate(&law, Some(&team), &mut out);
            (list, out)
        };
        let same = |list: &NeighbourList, (want, want_forces): &(NeighbourList, ContactForces)| {
            assert_eq!(list.rods, want.rods);
            assert_eq!(list.partners, want.partners);
            assert_eq!(list.source, want.source);
            assert_eq!(list.reference.pos, want.reference.pos);
            let mut out = ContactForces::default();
            list.evaluate(&law, Some(&team), &mut out);
            assert_eq!(out.force, want_forces.force);
            assert_eq!(out.torque, want_forces.torque);
        };
        // Small moves in every cell: taken in as written.
        let state = moved(0.02, None);
        let want = full(&list, &state);
        let written = write_rods(&mut list, &state, None);
        list.update_written(&state, 1.0, Some(&team), Some(written))
            .unwrap();
        assert_eq!((list.written, list.rebuilds, list.relisted), (1, 1, 0));
        same(&list, &want);
        // One cell past half the skin: listed again, as a full update
        // does, and the written rods stand (its place in the list's order
        // is kept).
        let state = moved(0.03, Some((4321, 0.3)));
        let want = full(&list, &state);
        let written = write_rods(&mut list, &state, None);
        list.update_written(&state, 1.0, Some(&team), Some(written))
            .unwrap();
        assert_eq!((list.written, list.rebuilds, list.relisted), (2, 1, 1));
        same(&list, &want);
        // A chunk left out: a full update.
        let state = moved(0.035, Some((4321, 0.3)));
        let want = full(&list, &state);
        let written = write_rods(&mut list, &state, Some(1));
        list.update_written(&state, 1.0, Some(&team), Some(written))
            .unwrap();
        assert_eq!(list.written, 2);
        same(&list, &want);
        // Rods written for a state, then a rebuild: the stamp no longer
        // holds.
        let state = moved(0.04, Some((4321, 0.3)));
        let written = write_rods(&mut list, &state, None);
        list.rebuild(&state, 1.0).unwrap();
        let want = full(&list, &state);
        list.update_written(&state, 1.0, Some(&team), Some(written))
            .unwrap();
        assert_eq!(list.written, 2);
        same(&list, &want);
        // Rods written for a state that is not evaluated, then an update
        // told that nothing changed since the last one: the rods are
        // filled again, not taken for that update's.
        let last = state.clone();
        let want = full(&list, &last);
        let _ = write_rods(&mut list, &moved(0.045, Some((4321, 0.3))), None);
        list.update_known(&last, 1.0, Some(&team), Some(&[]))
            .unwrap();
        same(&list, &want);
        // A non-finite value: the full update's error.
        let mut state = moved(0.05, Some((4321, 0.3)));
        state.theta[3000] = f64::NAN;
        let error = full_error(&list, &state);
        let written = write_rods(&mut list, &state, None);
        assert_eq!(
            list.update_written(&state, 1.0, Some(&team), Some(written)),
            Err(error)
        );
    }

    fn full_error(list: &NeighbourList, state: &CellState) -> GridError {
        list.clone().update(state, 1.0).unwrap_err()
    }

    /// New pairs merged into the list's segments in place are where a
    /// fresh merge puts them: each rod's old partners, then its new ones.
    #[test]
    fn new_pairs_are_merged_into_the_segments_in_place() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(5);
        for round in 0..200 {
            let old = rng.random_range(1..40usize);
            let n = old + rng.random_range(0..4usize);
            let mut list = NeighbourList::new(0.2);
            let mut segments: Vec<Vec<u32>> = (0..old)
                .map(|k| {
                    (k as u32 + 1..old as u32)
                        .filter(|_| rng.random_range(0..4) == 0)
                        .collect()
                })
                .collect();
            list.start = vec![0];
            for seg in &segments {
                list.partners.extend(seg);
                list.start.push(list.partners.len() as u32);
            }
            list.first = firsts(&list.start);
            segments.resize(n, Vec::new());
            let mut extra = Vec::new();
            for (k, seg) in segments.iter().enumerate() {
                for m in k as u32 + 1..n as u32 {
                    if !seg.contains(&m) && rng.random_range(0..(2 + round % 20)) == 0 {
                        extra.push((k as u32, m));
                    }
                }
            }
            list.add_pairs(n, &extra);
            for &(k, m) in &extra {
                segments[k as usize].push(m);
            }
            assert_eq!(list.start.len(), n + 1, "round {round}");
            for (k, seg) in segments.iter().enumerate() {
                let got = &list.partners[list.start[k] as usize..list.start[k + 1] as usize];
                assert_eq!(got, &seg[..], "round {round}, rod {k}");
            }
            assert_eq!(list.start[n] as usize, list.partners.len());
            assert_eq!(list.first, firsts(&list.start), "round {round}");
        }
    }

    /// A few mothers' partners found on their own are those of the pass
    /// over every pair, and a rod given twice is refused by both.
    #[test]
    fn a_few_mothers_partners_are_those_of_the_pass_over_every_pair() {
        let law = ContactLaw::new(1.0, 100.0);
        let state = cluster(8, 3000);
        let mut list = NeighbourList::new(0.2);
        let mut out = ContactForces::default();
        list.forces(&state, &law, None, &mut out).unwrap();
        let team = crate::parallel::Team::new(2);
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(3);
        let mut found = 0;
        for round in 0..40 {
            let count = 1 + round % FEW_MOTHERS;
            let mothers: Vec<u32> = (0..count)
                .map(|_| rng.random_range(0..state.len() as u32))
                .collect();
            let pool = (round % 2 == 1).then_some(&team);
            let few = list.partners_of_few(&mothers, pool);
            let many = list.partners_of_many(&mothers, pool);
            let sorted = |v: Option<Vec<Vec<u32>>>| {
                v.map(|v| {
                    v.into_iter()
                        .map(|mut p| {
                            p.sort_unstable();
                            p
                        })
                        .collect::<Vec<_>>()
                })
            };
            let (few, many) = (sorted(few), sorted(many));
            assert_eq!(few, many, "round {round}: {mothers:?}");
            found += few.map_or(0, |f| f.iter().map(Vec::len).sum::<usize>());
        }
        assert!(found > 40 * 4, "{found} partners found");
        assert!(list.partners_of_few(&[5, 9, 5], None).is_none());
    }

    /// Runs of packed cells (a few insertions) are read in turn; a
    /// scrambled order is not.
    #[test]
    fn the_rod_fill_fetches_ahead_only_for_a_scrambled_order() {
        let n = 10_000u32;
        let identity: Vec<u32> = (0..n).collect();
        assert!(!scattered(&identity));
        // n / 64 daughters (as many as the list appends before it
        // rebuilds) in their places: runs, with a shift after each.
        let mut shifted: Vec<u32> = (0..n - 156).collect();
        for t in 0..156 {
            shifted.insert((t * 61) as usize, n - 156 + t);
        }
        assert!(!scattered(&shifted));
        let scrambled: Vec<u32> = (0..n).map(|k| (k * 617) % n).collect();
        assert!(scattered(&scrambled));
        assert!(!scattered(&[]));
    }

    /// The overlaps through the vector lanes are the scalar law's, pair
    /// for pair, in the same order, on one thread and two.
    #[test]
    fn overlaps_in_lanes_are_the_scalar_laws_in_the_same_order() {
        let law = ContactLaw::new(1.0, 100.0);
        let state = cluster(12, 2000);
        let mut list = NeighbourList::new(0.2);
        let team = crate::parallel::Team::new(2);
        for pool in [None, Some(&team)] {
            let scalar = list
                .collect_contacts(&state, &law, pool, |i, j, c| {
                    Some((i, j, c.overlap.to_bits()))
                })
                .unwrap();
            let lanes = list
                .collect_overlaps(&state, &law, pool, |i, j, h| Some((i, j, h.to_bits())))
                .unwrap()
                .collect::<Vec<_>>();
            assert!(scalar.len() > 2000, "{} contacts", scalar.len());
            assert_eq!(lanes, scalar);
        }
    }
}
