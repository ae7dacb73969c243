//! Contact mechanics: the Hertz contact between two rods and the force
//! kernel that sums every cell's contacts.
//!
//! For cells `i`, `j` with closest axis points `p_i`, `p_j` at distance `δ`,
//! the overlap is `h = d − δ` and, when `h > 0`,
//! `F_ij = F0 · d^½ · h^{3/2} · n̂_ij` with `n̂_ij = (p_i − p_j)/δ`, acting at
//! `p_i`; its torque on `i` is `(p_i − r_i) × F_ij`. Axes that cross
//! (`δ = 0`) push along the normal of the other axis, towards the cell's own
//! centre.
//!
//! The kernel evaluates each pair once, in fixed chunks of the grid's sorted
//! order, and adds the results in a fixed order, so the forces are
//! bit-identical for any number of threads. Within a chunk the pairs go
//! through [`crate::contact_batch`] 64 at a time, which computes
//! [`contact`] in the vector registers with the same result to the bit.

use crate::contact_batch::{BATCH as BATCH_PAIRS, PairBatch};
use crate::geometry::closest_points_segments;
use crate::neighbours::{NeighbourGrid, PREFETCH_MIN_CELLS, Rod, prefetch};
use crate::parallel::{PASS_CHUNK, Team};
use bevy_ecs::prelude::*;
use glam::DVec2;

/// The contact law's constants, derived from [`crate::params::Physics`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContactLaw {
    /// Width `d`.
    pub width: f64,
    /// `F0 · d^½`.
    pub prefactor: f64,
    /// The near-parallel window `k`: a contact of overlap `h` counts as
    /// nearly parallel while the gap changes by less than `k h` along the
    /// rods' shared stretch; see [`contact`].
    pub parallel_window: f64,
}

impl ContactLaw {
    /// The law for width `d` and stiffness `F0`, with the default
    /// near-parallel window ([`crate::params::DEFAULT_PARALLEL_WINDOW`]).
    pub fn new(width: f64, stiffness: f64) -> Self {
        Self {
            width,
            prefactor: stiffness * width.sqrt(),
            parallel_window: crate::params::DEFAULT_PARALLEL_WINDOW,
        }
    }

    /// The law of a run's physics.
    pub fn from_physics(physics: &crate::params::Physics) -> Self {
        Self {
            parallel_window: physics.parallel_window,
            ..Self::new(physics.width, physics.stiffness)
        }
    }
}

/// Where the contact force acts on two nearly parallel rods: the exact
/// closest point moved towards the middle of the overlap of the two axes'
/// projections (see [`contact`]). `s` is the exact closest point's position
/// along `a`'s axis, `sin` is `|u_a × u_b|`; returns the new position.
#[inline]
fn near_parallel_point(a: &Rod, b: &Rod, s: f64, sin: f64, window: f64) -> f64 {
    // b's axis projected onto a's: centre s0, half-extent h_b |cos|.
    let s0 = a.u.dot(b.c - a.c);
    let half = b.h * a.u.dot(b.u).abs();
    near_parallel_shift(s0, half, a.h, s, sin, window)
}

/// [`near_parallel_point`] from the projection of `b`'s axis on `a`'s
/// (centre `s0`, half-extent `half`) and `a`'s half-length `ha`; branch-free,
/// so that the vector kernel ([`crate::contact_batch`]) shares it.
#[inline(always)]
pub(crate) fn near_parallel_shift(
    s0: f64,
    half: f64,
    ha: f64,
    s: f64,
    sin: f64,
    window: f64,
) -> f64 {
    let lo = (-ha).max(s0 - half);
    let hi = ha.min(s0 + half);
    let overlap = hi - lo;
    // x = how far the gap changes along the overlap, in windows.
    let x = overlap * sin;
    let keep = overlap <= 0.0 || x >= window || window <= 0.0;
    let x = x / window;
    // Smoothstep weight: 1 (the middle) for parallel axes, 0 (the exact
    // point) from one window on, with zero slope at both ends.
    let w = (1.0 - x) * (1.0 - x) * (1.0 + 2.0 * x);
    let moved = s + w * (0.5 * (lo + hi) - s);
    if keep { s } else { moved }
}

/// One contact as seen from cell `a`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Contact {
    /// Force on `a` (the force on `b` is its negative).
    pub force: DVec2,
    /// Where the force on `a` acts: the closest point `p_a` on `a`'s axis,
    /// moved for nearly parallel axes (see [`contact`]).
    pub point: DVec2,
    /// Where the reaction `−force` on `b` acts (`p_b`, moved alike); on the
    /// line through `point` along `force`.
    pub other_point: DVec2,
    /// Overlap `h = d − δ > 0`.
    pub overlap: f64,
}

/// Below this axis distance (in units of `d`) two axes count as crossing.
pub const CROSSING_EPS: f64 = 1e-12;

/// Whether `a`'s axis sets the normal of a crossing with `b`: the longer
/// rod's does (ties broken by centre coordinates), the same from either side.
#[inline]
fn sets_crossing_normal(a: &Rod, b: &Rod) -> bool {
    (a.h, a.c.x, a.c.y) > (b.h, b.c.x, b.c.y)
}

/// The unit normal of `axis_rod`'s axis that points from `point` towards `centre`.
#[inline]
fn normal_towards(axis_rod: &Rod, point: DVec2, centre: DVec2, fallback: DVec2) -> DVec2 {
    let n = axis_rod.u.perp();
    let towards = if (centre - point).dot(n) != 0.0 {
        centre - point
    } else {
        fallback
    };
    if n.dot(towards) < 0.0 { -n } else { n }
}

/// Normal of the force on `a` when the axes of `a` and `b` cross at `point`.
///
/// MODEL.md: push along the normal of the other cell's axis, towards the
/// cell's own centre. Applied as written to both rods, the two forces would
/// not be equal and opposite; so the rule is applied to the shorter rod of
/// the pair (it is pushed along the longer rod's normal, towards its own
/// centre), and the longer rod takes the reaction. Newton's third law holds
/// and crossed rods still always separate.
#[inline]
fn crossing_normal(a: &Rod, b: &Rod, point: DVec2) -> DVec2 {
    if sets_crossing_normal(b, a) {
        normal_towards(b, point, a.c, a.c - b.c)
    } else {
        -normal_towards(a, point, b.c, b.c - a.c)
    }
}

/// The contact of rod `a` with rod `b`, or `None` when they do not overlap.
///
/// The overlap and the normal come from the exact closest points of the two
/// axes. Where the force acts follows MODEL.md's rule for parallel *or nearly
/// parallel* axes, "take the middle of the overlapping interval". Nearly
/// parallel here means that the rods overlap along their whole shared
/// stretch: the gap between the axes changes by less than the overlap `h`
/// along the overlap `L_o` of one axis's projection on the other
/// (`L_o |u_a × u_b| < k h`, `k` = [`ContactLaw::parallel_window`], default 1).
/// There the point on each axis moves from the exact closest point towards
/// the middle of `L_o`, all the way for parallel axes, by the smoothstep
/// weight `(1 − x)²(1 + 2x)` of `x = L_o |u_a × u_b| / (k h)`; from `x = 1`
/// on it is the exact closest point. So the torque is continuous in the rods'
/// angle. With the exact point alone it jumps from one end of the overlap to
/// the other as two rods lying side by side pass through parallel: the spin
/// MODEL.md warns against, which also throws a large step of any explicit
/// method across the jump (BENCHMARKS.md). The force (overlap and normal)
/// is the exact one, and both rods' forces act on one line along the normal
/// (through the middle of the two moved points), so they exert no net
/// torque. `k = 0` is the exact closest point (exactly parallel axes still
/// take the middle).
#[inline]
pub fn contact(a: &Rod, b: &Rod, law: &ContactLaw) -> Option<Contact> {
    let d = law.width;
    let reach = a.h + b.h + d;
    let sep = a.c - b.c;
    if sep.length_squared() >= reach * reach {
        return None;
    }
    // Separating-axis checks, cheaper than closest points: every point of b
    // lies at least |u_a × r| − h_b |u_a × u_b| from a's axis line (and the
    // same with a and b swapped); no overlap if that exceeds d.
    let sin = a.u.perp_dot(b.u).abs();
    if a.u.perp_dot(sep).abs() - b.h * sin >= d || b.u.perp_dot(sep).abs() - a.h * sin >= d {
        return None;
    }
    let cp = closest_points_segments(a.c, a.u, a.h, b.c, b.u, b.h);
    let gap = cp.on_a - cp.on_b;
    let dist2 = gap.length_squared();
    if dist2 >= d * d {
        return None;
    }
    let dist = dist2.sqrt();
    let normal = if dist > CROSSING_EPS * d {
        gap / dist
    } else {
        crossing_normal(a, b, cp.on_a)
    };
    let overlap = d - dist;
    let magnitude = law.prefactor * overlap * overlap.sqrt();
    let w = law.parallel_window * overlap;
    let s_a = near_parallel_point(a, b, cp.s_a, sin, w);
    let s_b = near_parallel_point(b, a, cp.s_b, sin, w);
    let (point, other_point) = if s_a == cp.s_a && s_b == cp.s_b {
        (cp.on_a, cp.on_b)
    } else {
        // One line of action for both rods, through the middle of the two
        // moved points along the exact normal: the forces stay equal and
        // opposite on a common line (no net torque), and the result is the
        // same from either side of the pair.
        let middle = 0.5 * ((a.c + s_a * a.u) + (b.c + s_b * b.u));
        let half = 0.5 * dist * normal;
        (middle + half, middle - half)
    };
    Some(Contact {
        force: magnitude * normal,
        point,
        other_point,
        overlap,
    })
}

/// Call `f(i, j, contact)` once for every overlapping pair of cells on
/// `grid`, with `i`, `j` their packed ([`crate::neighbours::CellState`])
/// indices and `contact` as seen from `i`, in the grid's fixed order. For
/// measurements and checks; the force kernel has its own parallel loop.
pub fn for_each_contact(
    grid: &NeighbourGrid,
    law: &ContactLaw,
    f: impl FnMut(usize, usize, Contact),
) {
    for_each_contact_in(&grid.rods, &grid.source, Partners::Grid(grid), law, f);
}

/// [`for_each_contact`] over `rods` (sorted order, `source` mapping each to
/// its packed index) with the partners given by `partners`.
pub fn for_each_contact_in(
    rods: &[Rod],
    source: &[u32],
    partners: Partners<'_>,
    law: &ContactLaw,
    f: impl FnMut(usize, usize, Contact),
) {
    for_each_contact_from(rods, source, &partners, law, 0..rods.len(), f);
}

/// [`for_each_contact_in`] for the pairs whose first rod (in sorted order)
/// is in `first`: a fixed chunk of the visit, for passes on the pool.
pub fn for_each_contact_from(
    rods: &[Rod],
    source: &[u32],
    partners: &Partners<'_>,
    law: &ContactLaw,
    first: std::ops::Range<usize>,
    mut f: impl FnMut(usize, usize, Contact),
) {
    let mut near = Vec::new();
    for k in first {
        for &m in partners.of(k, &mut near) {
            if let Some(c) = contact(&rods[k], &rods[m as usize], law) {
                f(source[k] as usize, source[m as usize] as usize, c);
            }
        }
    }
}

/// Net contact force and torque on every cell, in packed ([`crate::neighbours::CellState`]) order.
#[derive(Resource, Default, Clone, Debug)]
pub struct ContactForces {
    /// Net force `F_i`.
    pub force: Vec<DVec2>,
    /// Net torque `τ_i` (z component).
    pub torque: Vec<f64>,
    /// Largest overlap of any contact, in `d` (0 without contacts).
    pub max_overlap: f64,
    sorted: Vec<(DVec2, f64)>,
    chunks: Vec<ChunkScratch>,
    /// For each chunk, the (chunk, start, end) of the earlier chunks'
    /// [`ChunkScratch::far_runs`] that land on it, in chunk order.
    incoming: Vec<Vec<(u32, u32, u32)>>,
    /// Colony size from which the kernel and the gather back fetch ahead
    /// (`None`: [`PREFETCH_MIN_CELLS`]); tests set it to compare the bits.
    prefetch_from: Option<usize>,
    /// Rods and whether the chunks' far reactions were sorted by chunk
    /// (on the pool) at the last evaluation from a list, which
    /// [`ContactForces::patch`] follows on from; `None` after any other.
    listed: Option<(usize, bool)>,
    /// The version of the neighbour list that made the last evaluation
    /// (set by the list, see
    /// [`crate::neighbour_list::NeighbourList::patch_forces`]).
    pub(crate) list_version: Option<u64>,
}

/// A reaction on a rod outside the chunk that evaluated it: (sorted
/// index, place in the chunk's list in evaluation order, force, torque).
/// The place orders [`ChunkScratch::remote`]'s sort; the padding after the
/// index would take its room anyway.
type Reaction = (u32, u32, DVec2, f64);
const _: () = assert!(std::mem::size_of::<Reaction>() == 32);

/// Per-chunk scratch of the force kernel, kept between steps.
#[derive(Clone, Debug, Default)]
struct ChunkScratch {
    /// Candidate buffer of [`NeighbourGrid::near_pairs`].
    near: Vec<u32>,
    /// Reactions on rods of the next chunk, in evaluation order. Most reactions that leave a chunk go there
    /// (the rods of one row of a strip, see
    /// [`crate::neighbours::STRIP`]); each chunk adds its own share on the
    /// pool.
    next: Vec<Reaction>,
    /// Reactions on rods further on (across strips, and on rods appended
    /// by divisions). On the pool they are sorted by the chunk they land
    /// on, in evaluation order within each.
    remote: Vec<Reaction>,
    /// After that sort, each run of `remote` that lands on one chunk:
    /// (chunk, start, end).
    far_runs: Vec<(u32, u32, u32)>,
    /// Largest overlap in the chunk's pairs.
    max_overlap: f64,
}

thread_local! {
    /// Each thread's batch of pairs waiting to be evaluated (one per
    /// thread, not per chunk: 8 KB each).
    static BATCH: std::cell::RefCell<PairBatch> = std::cell::RefCell::new(PairBatch::default());
}

/// Rods per task of the force kernel. Fixed, so that the work of every
/// chunk, and the order in which results are added, is the same for any
/// number of threads.
pub const KERNEL_CHUNK: usize = 256;

/// Smallest number of rods the force kernel (and the light passes, see
/// [`pool_for`]) spreads across threads. On a [`Team`] a forward-Euler step
/// of 516 cells ran 1.18× faster on two threads than on one, and one of 270
/// cells 0.94× (BENCHMARKS.md, "Session 9"); below this size everything
/// stays on the calling thread. (bevy_tasks' pool needed 4,096.)
pub const PARALLEL_MIN_CELLS: usize = 2 * KERNEL_CHUNK;

/// The size from which the kernel uses threads: `COLONY_PARALLEL_MIN_CELLS`
/// if set (tests use it to run the parallel path on small colonies), else
/// [`PARALLEL_MIN_CELLS`]. Results never depend on it.
pub fn parallel_min_cells() -> usize {
    static MIN: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    *MIN.get_or_init(|| {
        std::env::var("COLONY_PARALLEL_MIN_CELLS")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(PARALLEL_MIN_CELLS)
    })
}

/// `pool` for a pass over `n` cells: `None` below [`parallel_min_cells`],
/// where a second thread costs more than it saves. The kernel and the
/// light passes (packing, the list's check and rod fill, an Euler update,
/// an RKC stage's combination, the write-back) share it: on a [`Team`] a
/// hand-over costs about a microsecond, so a light pass of a few ns per
/// cell gains from about the same size as the kernel. (On bevy_tasks'
/// pool, which wakes a sleeping thread for every pass, light passes needed
/// 12 times as many cells.)
pub fn pool_for(pool: Option<&Team>, n: usize) -> Option<&Team> {
    pool.filter(|_| n >= parallel_min_cells())
}

/// Where the force kernel finds each rod's partners: a scan of the grid,
/// or a neighbour list (see [`crate::neighbour_list::NeighbourList`]).
#[derive(Clone, Copy)]
pub enum Partners<'a> {
    /// Scan the grid's block around each rod.
    Grid(&'a NeighbourGrid),
    /// Rod `k`'s partners are `partners[start[k]..start[k + 1]]` (sorted
    /// indices above `k`).
    List {
        /// CSR offsets, one per rod plus one.
        start: &'a [u32],
        /// Partner indices.
        partners: &'a [u32],
        /// Each pair's first rod: `k` for the pairs `start[k]..start[k + 1]`.
        first: &'a [u32],
    },
}

impl<'a> Partners<'a> {
    /// The partners of sorted rod `k` that come after it (`near` is scratch
    /// space for a grid scan).
    #[inline]
    pub fn of<'b>(&self, k: usize, near: &'b mut Vec<u32>) -> &'b [u32]
    where
        'a: 'b,
    {
        match *self {
            Partners::Grid(grid) => {
                let count = grid.near_pairs(k, k + 1, near);
                &near[..count]
            }
            Partners::List {
                start, partners, ..
            } => &partners[start[k] as usize..start[k + 1] as usize],
        }
    }
}

/// Contacts of the rods of one chunk (sorted indices `base..base + out.len()`)
/// with every partner after them in sorted order: each pair is evaluated
/// once, in batches ([`crate::contact_batch`]). Actions and reactions on
/// rods inside the chunk go into `out`; reactions on rods after the chunk
/// go into `scratch.next` and `scratch.remote`, in evaluation order. With
/// `by_chunk`, `scratch.remote` is then sorted into runs by the chunk they
/// land on (`scratch.far_runs`).
fn chunk_contacts(
    rods: &[Rod],
    partners: Partners<'_>,
    law: &ContactLaw,
    base: usize,
    out: &mut [(DVec2, f64)],
    scratch: &mut ChunkScratch,
    Pass { by_chunk, ahead }: Pass,
) {
    let end = base + out.len();
    out.fill((DVec2::ZERO, 0.0));
    let ChunkScratch {
        near,
        next,
        remote,
        far_runs,
        max_overlap,
    } = scratch;
    next.clear();
    remote.clear();
    far_runs.clear();
    *max_overlap = 0.0;
    let mut sink = ChunkSink {
        base,
        end,
        out,
        next,
        remote,
        max_overlap: 0.0,
    };
    BATCH.with_borrow_mut(|batch| {
        batch.clear();
        match partners {
            // The chunk's listed pairs in one flat loop, a batch's room at
            // a time, each with its first rod from the list's `first`: a
            // loop per rod (about three pairs) ended at a mispredicted
            // branch for nearly every rod. The partners are known ahead: in
            // a large colony the rod [`AHEAD_PAIRS`] pairs on is fetched
            // while these are copied.
            Partners::List {
                start,
                partners,
                first,
            } => {
                let (lo, hi) = (start[base] as usize, start[end] as usize);
                let (first, second) = (&first[lo..hi], &partners[lo..hi]);
                let mut j = 0;
                while j < second.len() {
                    let take = (BATCH_PAIRS - batch.len()).min(second.len() - j);
                    let fetch = |t: usize| {
                        ahead
                            .then(|| partners.get(lo + j + t + AHEAD_PAIRS).copied())
                            .flatten()
                    };
                    batch.push_run(rods, &first[j..j + take], &second[j..j + take], fetch);
                    j += take;
                    if batch.is_full() {
                        sink.add_full(batch, rods, law);
                    }
                }
            }
            _ => {
                for k in base..end {
                    for &m in partners.of(k, near) {
                        batch.push(rods, k as u32, m);
                        if batch.is_full() {
                            sink.add_full(batch, rods, law);
                        }
                    }
                }
            }
        }
        sink.add(batch, rods, law);
    });
    *max_overlap = sink.max_overlap;
    if by_chunk {
        // By chunk, then by place: the order is total, so an unstable sort
        // (in place) keeps each run in evaluation order.
        let chunk_of = |e: &Reaction| e.0 / KERNEL_CHUNK as u32;
        remote.sort_unstable_by_key(|e| (u64::from(chunk_of(e)) << 32) | u64::from(e.1));
        for (i, e) in remote.iter().enumerate() {
            let (t, i) = (chunk_of(e), i as u32);
            match far_runs.last_mut() {
                Some(run) if run.0 == t => run.2 = i + 1,
                _ => far_runs.push((t, i, i + 1)),
            }
        }
    }
}

/// How [`chunk_contacts`] runs.
#[derive(Clone, Copy)]
struct Pass {
    /// Sort the reactions on later chunks by the chunk they land on.
    by_chunk: bool,
    /// Fetch the partner rods ahead ([`prefetch`]).
    ahead: bool,
}

/// How many listed pairs ahead [`chunk_contacts`] fetches a partner rod (in
/// colonies of [`PREFETCH_MIN_CELLS`] or more). 16 to 64 did as well at 10⁵
/// cells; 8 less well.
const AHEAD_PAIRS: usize = 32;

/// How many cells ahead the forces' gather back to packed order fetches
/// a sorted rod's force (in colonies of [`PREFETCH_MIN_CELLS`] or more).
const AHEAD_CELLS: usize = 16;

/// Where [`chunk_contacts`] adds its contacts.
struct ChunkSink<'a> {
    base: usize,
    end: usize,
    out: &'a mut [(DVec2, f64)],
    next: &'a mut Vec<Reaction>,
    remote: &'a mut Vec<Reaction>,
    max_overlap: f64,
}

impl ChunkSink<'_> {
    /// [`Self::add`] out of line, for a full batch in the pair loop: the
    /// loop that fills the batch then keeps its few values in registers.
    #[inline(never)]
    fn add_full(&mut self, batch: &mut PairBatch, rods: &[Rod], law: &ContactLaw) {
        self.add(batch, rods, law);
    }

    /// Evaluate `batch` and add its contacts in the order its pairs were
    /// pushed; then empty it.
    #[inline(always)]
    fn add(&mut self, batch: &mut PairBatch, rods: &[Rod], law: &ContactLaw) {
        batch.evaluate(law);
        let mut max_overlap = self.max_overlap;
        for p in 0..batch.len() {
            let Some(c) = batch.contact(p, rods, law) else {
                continue;
            };
            if c.overlap > max_overlap {
                max_overlap = c.overlap;
            }
            let (k, m) = (c.first as usize, c.second as usize);
            let slot = &mut self.out[k - self.base];
            slot.0 += c.force;
            slot.1 += c.torque_first;
            let reaction = -c.force;
            if m < self.end {
                let slot = &mut self.out[m - self.base];
                slot.0 += reaction;
                slot.1 += c.torque_second;
            } else {
                let list = if m < self.end + KERNEL_CHUNK {
                    &mut *self.next
                } else {
                    &mut *self.remote
                };
                list.push((c.second, list.len() as u32, reaction, c.torque_second));
            }
        }
        self.max_overlap = max_overlap;
        batch.clear();
    }
}

impl ContactForces {
    /// Evaluate every cell's contacts on `grid`, using `pool` when given.
    /// The result is bit-identical with or without a pool and for any
    /// number of threads: chunks are fixed, and reactions across chunks are
    /// added afterwards in chunk order.
    pub fn compute(&mut self, grid: &NeighbourGrid, law: &ContactLaw, pool: Option<&Team>) {
        let rank = ranks_of(&grid.source);
        self.compute_with(&grid.rods, &rank, Partners::Grid(grid), law, pool);
    }

    /// Evaluate the contacts of `rods` (in sorted order; `rank[i]` is the
    /// sorted index of packed cell `i`, see [`ranks_of`]) with the partners
    /// given by `partners`.
    pub fn compute_with(
        &mut self,
        rods: &[Rod],
        rank: &[u32],
        partners: Partners<'_>,
        law: &ContactLaw,
        pool: Option<&Team>,
    ) {
        let n = rods.len();
        self.list_version = None;
        self.listed = match partners {
            Partners::List { .. } => Some((n, pool_for(pool, n).is_some())),
            Partners::Grid(_) => None,
        };
        // Each chunk zeroes its own part before adding into it.
        self.sorted.resize(n, (DVec2::ZERO, 0.0));
        let chunks = n.div_ceil(KERNEL_CHUNK);
        if self.chunks.len() < chunks {
            self.chunks.resize_with(chunks, ChunkScratch::default);
        }
        let pool = pool_for(pool, n);
        let ahead = n >= self.prefetch_from.unwrap_or(PREFETCH_MIN_CELLS);
        self.evaluate_chunks(rods, partners, law, pool, ahead, None);
        // The reactions across chunks, added in chunk order and each
        // chunk's in evaluation order, as one serial loop over every chunk's
        // lists would add them. A rod of chunk t gets such reactions from
        // chunk t − 1's `next` and from the `remote` of earlier chunks
        // only, so on the pool each chunk adds, in its own task, the runs
        // of earlier chunks' `remote` that land on it, in chunk order, and
        // then chunk t − 1's `next`: every rod's additions in their order.
        self.max_overlap = 0.0;
        for scratch in &self.chunks[..chunks] {
            self.max_overlap = self.max_overlap.max(scratch.max_overlap);
        }
        let add = |sorted: &mut [(DVec2, f64)], base: usize, list: &[Reaction]| {
            for &(m, _, f, t) in list {
                let slot = &mut sorted[m as usize - base];
                slot.0 += f;
                slot.1 += t;
            }
        };
        if pool.is_none() {
            for scratch in &self.chunks[..chunks] {
                add(&mut self.sorted, 0, &scratch.remote);
                add(&mut self.sorted, 0, &scratch.next);
            }
        } else {
            self.incoming.resize_with(chunks, Vec::new);
            for runs in &mut self.incoming[..chunks] {
                runs.clear();
            }
            for (c, scratch) in self.chunks[..chunks].iter().enumerate() {
                for &(t, lo, hi) in &scratch.far_runs {
                    self.incoming[t as usize].push((c as u32, lo, hi));
                }
            }
            let (from, incoming) = (&self.chunks, &self.incoming);
            let work = self.sorted.chunks_mut(KERNEL_CHUNK).enumerate();
            crate::parallel::map_items(pool, work, |(t, part)| {
                let base = t * KERNEL_CHUNK;
                for &(c, lo, hi) in &incoming[t] {
                    add(
                        part,
                        base,
                        &from[c as usize].remote[lo as usize..hi as usize],
                    );
                }
                if t > 0 {
                    add(part, base, &from[t - 1].next);
                }
            });
        }
        self.gather(rank, pool, ahead);
    }

    /// The forces after divisions, from those of the evaluation just
    /// before them, when the list took the divisions in and nothing else
    /// changed (see [`crate::neighbour_list::NeighbourList::patch_forces`]): `rods`
    /// and `partners` are the list's now, and `touched` the sorted indices
    /// whose geometry or partners changed (the mothers, every partner of
    /// theirs, the daughters). Only the chunks that hold a touched rod, and
    /// those their reactions land on (before or after), are evaluated
    /// again; every other chunk's sums are the same bits as before, so the
    /// result is bit for bit a full evaluation's ([`Self::compute_with`]).
    /// Returns false, changing nothing, when the last evaluation was not
    /// one of this list with the same use of the pool, or the colony
    /// shrank; then evaluate in full.
    pub(crate) fn patch(
        &mut self,
        rods: &[Rod],
        rank: &[u32],
        partners: Partners<'_>,
        law: &ContactLaw,
        pool: Option<&Team>,
        touched: &[u32],
    ) -> bool {
        let n = rods.len();
        let pool = pool_for(pool, n);
        let by_chunk = pool.is_some();
        let Some((old, was_by_chunk)) = self.listed else {
            return false;
        };
        if !matches!(partners, Partners::List { .. })
            || was_by_chunk != by_chunk
            || n < old
            || self.sorted.len() != old
            || rank.len() != n
        {
            return false;
        }
        let chunk_of = |k: usize| k / KERNEL_CHUNK;
        let (old_chunks, chunks) = (old.div_ceil(KERNEL_CHUNK), n.div_ceil(KERNEL_CHUNK));
        // Chunks whose pairs or rods changed: the touched rods' and every
        // one with appended rods.
        let mut dirty = vec![false; chunks];
        for &k in touched {
            dirty[chunk_of(k as usize)] = true;
        }
        for d in &mut dirty[chunk_of(old.min(n.saturating_sub(1)))..] {
            *d = true;
        }
        // Where their reactions landed before (their lists are about to be
        // replaced) and land now.
        let lands_on = |scratch: &ChunkScratch, c: usize, on: &mut [bool]| {
            if !scratch.next.is_empty() && c + 1 < on.len() {
                on[c + 1] = true;
            }
            for e in &scratch.remote {
                if let Some(t) = on.get_mut(chunk_of(e.0 as usize)) {
                    *t = true;
                }
            }
        };
        let mut again = dirty.clone();
        for c in (0..old_chunks).filter(|&c| dirty[c]) {
            lands_on(&self.chunks[c], c, &mut again);
        }
        self.sorted.resize(n, (DVec2::ZERO, 0.0));
        if self.chunks.len() < chunks {
            self.chunks.resize_with(chunks, ChunkScratch::default);
        }
        let ahead = n >= self.prefetch_from.unwrap_or(PREFETCH_MIN_CELLS);
        self.evaluate_chunks(rods, partners, law, pool, ahead, Some(&again));
        // A dirty chunk's reactions may land on a chunk they missed before.
        let mut more = vec![false; chunks];
        for c in (0..chunks).filter(|&c| dirty[c]) {
            lands_on(&self.chunks[c], c, &mut more);
        }
        for (m, a) in more.iter_mut().zip(&again) {
            *m &= !*a;
        }
        if more.contains(&true) {
            self.evaluate_chunks(rods, partners, law, pool, ahead, Some(&more));
            for (a, m) in again.iter_mut().zip(&more) {
                *a |= *m;
            }
        }
        // Every chunk evaluated again adds what lands on it, from the
        // earlier chunks' lists in chunk order and then chunk t − 1's
        // `next`, as [`Self::compute_with`] adds them; the others hold
        // their sums from before.
        let from = &self.chunks;
        let work = self
            .sorted
            .chunks_mut(KERNEL_CHUNK)
            .enumerate()
            .filter(|(t, _)| again[*t]);
        crate::parallel::map_items(pool, work, |(t, part)| {
            let base = t * KERNEL_CHUNK;
            let mut add = |list: &[Reaction]| {
                for &(m, _, f, torque) in list {
                    if chunk_of(m as usize) == t {
                        let slot = &mut part[m as usize - base];
                        slot.0 += f;
                        slot.1 += torque;
                    }
                }
            };
            for earlier in &from[..t] {
                add(&earlier.remote);
            }
            if t > 0 {
                add(&from[t - 1].next);
            }
        });
        self.max_overlap = 0.0;
        for scratch in &self.chunks[..chunks] {
            self.max_overlap = self.max_overlap.max(scratch.max_overlap);
        }
        self.listed = Some((n, by_chunk));
        self.gather(rank, pool, ahead);
        true
    }

    /// Evaluate the kernel chunks of `rods` that `which` marks (every
    /// chunk with `None`) on `pool`, each into its part of the sorted sums
    /// and its scratch; the chunks must be allocated. Chunks go to tasks in
    /// contiguous groups (crate::parallel), so a task's rods are near each
    /// other in the sorted order.
    fn evaluate_chunks(
        &mut self,
        rods: &[Rod],
        partners: Partners<'_>,
        law: &ContactLaw,
        pool: Option<&Team>,
        ahead: bool,
        which: Option<&[bool]>,
    ) {
        let how = Pass {
            by_chunk: pool.is_some(),
            ahead,
        };
        let work = self
            .sorted
            .chunks_mut(KERNEL_CHUNK)
            .zip(self.chunks.iter_mut())
            .enumerate()
            .filter(|(c, _)| which.is_none_or(|which| which[*c]));
        crate::parallel::map_items(pool, work, |(c, (out, scratch))| {
            chunk_contacts(rods, partners, law, c * KERNEL_CHUNK, out, scratch, how);
        });
    }

    /// The summed forces, in sorted order, back to packed order: a gather
    /// through the ranks, so it splits into independent ranges of cells.
    /// Every entry is written (`rank` is a permutation).
    fn gather(&mut self, rank: &[u32], pool: Option<&Team>, ahead: bool) {
        let n = rank.len();
        self.force.resize(n, DVec2::ZERO);
        self.torque.resize(n, 0.0);
        let sorted = &self.sorted;
        let items = self
            .force
            .chunks_mut(PASS_CHUNK)
            .zip(self.torque.chunks_mut(PASS_CHUNK))
            .zip(rank.chunks(PASS_CHUNK));
        crate::parallel::map_items(pool_for(pool, n), items, |((force, torque), rank)| {
            for (j, ((f, t), &k)) in force
                .iter_mut()
                .zip(torque.iter_mut())
                .zip(rank)
                .enumerate()
            {
                if ahead && let Some(&a) = rank.get(j + AHEAD_CELLS) {
                    prefetch(&sorted[a as usize]);
                }
                (*f, *t) = sorted[k as usize];
            }
        });
    }
}

/// The inverse of a sorted order: `rank[source[k]] = k`.
pub fn ranks_of(source: &[u32]) -> Vec<u32> {
    let mut rank = vec![0u32; source.len()];
    for (k, &i) in source.iter().enumerate() {
        rank[i as usize] = k as u32;
    }
    rank
}

/// The exact two-rod law of MODEL.md, for the steppers' tests: two
/// identical parallel rods of length `L` side by side, overlapping by `H0`,
/// separate as `h(t) = (h0^-1/2 + F0 √d t / (ζ l))^-2`.
#[cfg(test)]
pub(crate) mod two_rods {
    use super::{ContactForces, ContactLaw};
    use crate::integrate::{Dynamics, Stepper};
    use crate::neighbours::{CellState, NeighbourGrid};
    use crate::params::Physics;
    use bevy_ecs::entity::Entity;
    use glam::DVec2;

    /// Rod length, in `d`.
    pub const L: f64 = 5.0;
    /// Initial overlap, in `d`.
    pub const H0: f64 = 0.1;

    /// How a stepper followed the law.
    pub struct Relaxation {
        /// Largest relative error of the overlap at a step end.
        pub worst_relative: f64,
        /// Largest absolute error, in `d`.
        pub worst_absolute: f64,
        /// Steps taken.
        pub steps: usize,
        /// Time reached.
        pub t: f64,
        /// Overlap at the end.
        pub h_end: f64,
    }

    /// Relax the pair with `stepper` (named `label` in failures) to `t_end`
    /// at the default physics, checking at every step that the rods neither
    /// turn nor slide, and calling `after_step(stepper, Gershgorin bound at
    /// the step's start, step number from 1)`.
    pub fn relax<S: Stepper + ?Sized>(
        label: &str,
        stepper: &mut S,
        t_end: f64,
        mut after_step: impl FnMut(&S, f64, usize),
    ) -> Relaxation {
        let physics = Physics::default();
        let law = ContactLaw::new(physics.width, physics.stiffness);
        let mut state = CellState::default();
        state.push(Entity::PLACEHOLDER, DVec2::new(0.0, 0.0), 0.0, L, 0.0, 0);
        state.push(
            Entity::PLACEHOLDER,
            DVec2::new(0.0, 1.0 - H0),
            0.0,
            L,
            0.0,
            0,
        );
        let mut grid = NeighbourGrid::default();
        let mut forces = ContactForces::default();
        let (mut t, mut steps) = (0.0, 0);
        let (mut worst_relative, mut worst_absolute) = (0.0f64, 0.0f64);
        while t < t_end - 1e-9 {
            grid.rebuild(&state, 1.0).unwrap();
            forces.compute(&grid, &law, None);
            let mut dynamics = Dynamics::new(&physics, &law, None, &forces);
            let bound = dynamics.stiffness_bound(&state).unwrap();
            t += stepper
                .step(&mut state, &mut dynamics, t_end - t)
                .unwrap()
                .dt;
            steps += 1;
            after_step(stepper, bound, steps);
            let h = 1.0 - (state.pos[1].y - state.pos[0].y);
            let exact = (H0.powf(-0.5) + physics.stiffness * t / (physics.friction * L)).powi(-2);
            worst_relative = worst_relative.max((h - exact).abs() / exact);
            worst_absolute = worst_absolute.max((h - exact).abs());
            // Side by side: no torque, no sliding along the axis. Exactly,
            // for the explicit methods (sums of zero torques); an implicit
            // method's iterative solve leaves rounding noise of its
            // finite-difference Jacobian, far below its Newton tolerance.
            let slack = if label.contains("backward-euler") {
                1e-6
            } else {
                0.0
            };
            for v in [
                state.theta[0],
                state.theta[1],
                state.pos[0].x,
                state.pos[1].x,
            ] {
                assert!(v.abs() <= slack, "{label}, step {steps}: {v}");
            }
        }
        Relaxation {
            worst_relative,
            worst_absolute,
            steps,
            t,
            h_end: 1.0 - (state.pos[1].y - state.pos[0].y),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::neighbours::CellState;
    use bevy_ecs::entity::Entity;
    use rand::{RngExt, SeedableRng};

    fn law() -> ContactLaw {
        ContactLaw::new(1.0, 100.0)
    }

    #[test]
    fn every_stepper_at_its_defaults_meets_the_exact_two_rod_law() {
        // Two identical rods of length l, parallel, overlapping by h0:
        // h(t) = (h0^-1/2 + F0 √d t / (ζ l))^-2 (MODEL.md). Every method at
        // its defaults, at the paper's step where it takes one, follows it
        // to 5 % relative over 2 time units, while the overlap falls 200×
        // (Euler at the paper's step, the reference method, is off by 3.5 %;
        // adaptive-rkc's default tolerance, 1e-5 d per step, by 4.4 %).
        let guard = crate::scenario::GuardSpec::default();
        for (name, _) in crate::scenario::StepperSpec::NAMES {
            let spec = crate::scenario::StepperSpec::from_name(name, 0.005, None).unwrap();
            let mut stepper = spec.build(guard.max_displacement);
            let r = two_rods::relax(name, &mut *stepper, 2.0, |_, _, _| {});
            assert!((r.t - 2.0).abs() < 1e-12, "{name}: ended at {}", r.t);
            assert!(
                r.h_end < 0.5 * two_rods::H0,
                "rods barely separated: h = {}",
                r.h_end
            );
            eprintln!(
                "{name} ({spec:?}): relative error {:.4} in {} steps",
                r.worst_relative, r.steps
            );
            assert!(
                r.worst_relative < 0.05,
                "{name} ({spec:?}): relative error {} in {} steps",
                r.worst_relative,
                r.steps
            );
        }
    }

    #[test]
    fn crossed_rods_are_pushed_apart() {
        let a = Rod::new(DVec2::new(0.0, 0.3), 0.0, 6.0, 1.0);
        let b = Rod::new(DVec2::ZERO, std::f64::consts::FRAC_PI_2, 6.0, 1.0);
        // Equal lengths: the tie is broken by centre, so a (centre y = 0.3)
        // sets the normal: b is pushed along a's normal (−y), away from a's centre.
        let c = contact(&a, &b, &law()).unwrap();
        assert!((c.overlap - 1.0).abs() < 1e-12);
        assert!(c.force.is_finite() && c.force.y > 0.0 && c.force.x.abs() < 1e-12);
        let c2 = contact(&b, &a, &law()).unwrap();
        assert_eq!(c2.force, -c.force);
        // A shorter rod crossing a longer one is pushed along the longer one's
        // normal, towards its own centre.
        let short = Rod::new(DVec2::new(0.5, 1.0), std::f64::consts::FRAC_PI_2, 3.0, 1.0);
        let long = Rod::new(DVec2::ZERO, 0.0, 8.0, 1.0);
        let c = contact(&short, &long, &law()).unwrap();
        assert!(c.force.y > 0.0 && c.force.x.abs() < 1e-12);
        assert_eq!(contact(&long, &short, &law()).unwrap().force, -c.force);
    }

    #[test]
    fn t_contact_turns_the_touched_rod() {
        // Rod a horizontal at the origin; rod b vertical, its lower tip pressing on a's right half.
        let a = Rod::new(DVec2::ZERO, 0.0, 6.0, 1.0);
        let b = Rod::new(DVec2::new(1.5, 3.4), std::f64::consts::FRAC_PI_2, 6.0, 1.0);
        let c = contact(&a, &b, &law()).unwrap();
        assert!((c.overlap - 0.1).abs() < 1e-12);
        assert!(c.force.y < 0.0, "a is pushed down");
        let torque = (c.point - a.c).perp_dot(c.force);
        assert!(
            torque < 0.0,
            "pushing down right of centre turns a clockwise"
        );
    }

    /// The torque of `b`'s contact on `a`, about `a`'s centre.
    fn torque_on(a: &Rod, b: &Rod, law: &ContactLaw) -> f64 {
        let c = contact(a, b, law).unwrap();
        (c.point - a.c).perp_dot(c.force)
    }

    #[test]
    fn torque_is_continuous_as_side_by_side_rods_pass_through_parallel() {
        // b (length 4) lies beside a (length 6), shifted along it, and turns
        // through parallel. With the exact closest point the force jumps from
        // one end of the overlap to the other: the torque on a flips. With the
        // near-parallel window it passes smoothly through the parallel value.
        let a = Rod::new(DVec2::ZERO, 0.0, 6.0, 1.0);
        let b_at = |angle: f64| Rod::new(DVec2::new(1.0, 0.95), angle, 4.0, 1.0);
        let exact = ContactLaw {
            parallel_window: 0.0,
            ..law()
        };
        let parallel = torque_on(&a, &b_at(0.0), &law());
        assert_eq!(parallel, torque_on(&a, &b_at(0.0), &exact));
        let force = contact(&a, &b_at(0.0), &law()).unwrap().force.length();
        for angle in [1e-9, 1e-6, 1e-4] {
            let jump = torque_on(&a, &b_at(angle), &exact) - torque_on(&a, &b_at(-angle), &exact);
            // The points sit at the two ends of the 3 d overlap.
            assert!(jump.abs() > 2.5 * force, "angle {angle}: jump {jump}");
            for side in [angle, -angle] {
                let t = torque_on(&a, &b_at(side), &law());
                // The overlap (0.05 d at parallel) changes by up to 1.5 d ×
                // angle, so the force by 1.5 × that / 0.05; the lever arm
                // moves from the middle by at most 3 d × 3 (3 d angle / h)².
                assert!(
                    (t - parallel).abs() < force * (50.0 * angle + 9.0 * (60.0 * angle).powi(2)),
                    "angle {side}: torque {t} against {parallel} at parallel"
                );
            }
        }
        // From one window on (3 d × sin > h, the overlap at the nearer end,
        // 0.05 d + 1.5 d × sin), the exact point again.
        for angle in [0.05_f64, 0.1, -0.06] {
            assert_eq!(
                contact(&a, &b_at(angle), &law()),
                contact(&a, &b_at(angle), &exact)
            );
        }
    }

    #[test]
    fn the_window_moves_only_where_the_force_acts() {
        // Random overlapping pairs, many of them nearly parallel: the force
        // and overlap are the exact ones, both points lie on one line along
        // the force, the pair seen from b mirrors it, and the points differ
        // from the exact closest points only inside the window.
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(17);
        let exact = ContactLaw {
            parallel_window: 0.0,
            ..law()
        };
        let (mut moved, mut checked) = (0, 0);
        while checked < 5000 {
            let angle = rng.random_range(0.0..6.3);
            let turn = match checked % 3 {
                0 => rng.random_range(-1e-3..1e-3),
                1 => rng.random_range(-0.05..0.05),
                _ => rng.random_range(0.0..6.3),
            };
            let a = Rod::new(DVec2::ZERO, angle, rng.random_range(1.0..10.0), 1.0);
            let b = Rod::new(
                DVec2::new(rng.random_range(-5.0..5.0), rng.random_range(-1.5..1.5)),
                angle + turn,
                rng.random_range(1.0..10.0),
                1.0,
            );
            let (Some(c), Some(e)) = (contact(&a, &b, &law()), contact(&a, &b, &exact)) else {
                assert!(contact(&a, &b, &law()).is_none() && contact(&a, &b, &exact).is_none());
                continue;
            };
            checked += 1;
            assert_eq!((c.force, c.overlap), (e.force, e.overlap));
            let line = (c.point - c.other_point).perp_dot(c.force);
            assert!(
                line.abs() < 1e-12 * c.force.length().max(1e-300),
                "off the line: {line}"
            );
            let mirror = contact(&b, &a, &law()).unwrap();
            assert!((mirror.force + c.force).length() < 1e-12 * c.force.length());
            assert!((mirror.point - c.other_point).length() < 1e-12);
            assert!((mirror.other_point - c.point).length() < 1e-12);
            if c != e {
                moved += 1;
                // The overlap of one axis's projection on the other, seen
                // from either rod.
                let overlap_len = |p: &Rod, q: &Rod| {
                    let (s0, half) = (p.u.dot(q.c - p.c), q.h * p.u.dot(q.u).abs());
                    p.h.min(s0 + half) - (-p.h).max(s0 - half)
                };
                let sin = a.u.perp_dot(b.u).abs();
                let inside = overlap_len(&a, &b).min(overlap_len(&b, &a)) * sin;
                assert!(inside < c.overlap, "moved outside the window ({inside})");
            }
        }
        assert!(moved > 500, "only {moved} pairs inside the window");
    }

    #[test]
    fn forces_obey_newtons_third_law_in_a_random_cluster() {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(11);
        let mut state = CellState::default();
        for _ in 0..300 {
            let p = DVec2::new(rng.random_range(0.0..20.0), rng.random_range(0.0..20.0));
            let l = rng.random_range(0.5..8.0);
            state.push(
                Entity::PLACEHOLDER,
                p,
                rng.random_range(0.0..6.3),
                l,
                0.0,
                0,
            );
        }
        let mut grid = NeighbourGrid::default();
        grid.rebuild(&state, 1.0).unwrap();
        let mut forces = ContactForces::default();
        forces.compute(&grid, &law(), None);
        let total: DVec2 = forces.force.iter().sum();
        let scale: f64 = forces.force.iter().map(|f| f.length()).sum();
        assert!(
            scale > 100.0,
            "the cluster must be in contact (scale {scale})"
        );
        assert!(
            total.length() < 1e-12 * scale,
            "net force {total} of {scale}"
        );
        // Angular momentum: total torque about the origin vanishes, because
        // each pair's forces are equal, opposite and along p_i − p_j.
        let about_origin: f64 = (0..state.len())
            .map(|i| forces.torque[i] + state.pos[i].perp_dot(forces.force[i]))
            .sum();
        let tscale: f64 = forces.torque.iter().map(|t| t.abs()).sum();
        assert!(
            about_origin.abs() < 1e-10 * tscale.max(1.0),
            "net torque {about_origin}"
        );
    }

    #[test]
    fn kernel_forces_are_the_sum_of_every_pairs_contact() {
        // The batched, chunked kernel against the scalar law summed over
        // every pair of a dense cluster, found by brute force.
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(12);
        let mut state = CellState::default();
        for _ in 0..400 {
            let p = DVec2::new(rng.random_range(0.0..25.0), rng.random_range(0.0..25.0));
            let (theta, len) = (rng.random_range(0.0..6.3), rng.random_range(1.0..7.0));
            state.push(Entity::PLACEHOLDER, p, theta, len, 0.0, 0);
        }
        let rods: Vec<Rod> = (0..state.len())
            .map(|i| Rod::new(state.pos[i], state.theta[i], state.len[i], 1.0))
            .collect();
        let (mut force, mut torque) = (vec![DVec2::ZERO; rods.len()], vec![0.0; rods.len()]);
        let mut pairs = 0;
        for i in 0..rods.len() {
            for j in i + 1..rods.len() {
                if let Some(c) = contact(&rods[i], &rods[j], &law()) {
                    force[i] += c.force;
                    force[j] -= c.force;
                    torque[i] += (c.point - rods[i].c).perp_dot(c.force);
                    torque[j] += (c.other_point - rods[j].c).perp_dot(-c.force);
                    pairs += 1;
                }
            }
        }
        assert!(pairs > 1000, "only {pairs} contacts");
        let mut grid = NeighbourGrid::default();
        grid.rebuild(&state, 1.0).unwrap();
        let pool = crate::parallel::Team::new(2);
        for pool in [None, Some(&pool)] {
            let mut kernel = ContactForces::default();
            kernel.compute(&grid, &law(), pool);
            for i in 0..rods.len() {
                let scale = 1e-12 * (1.0 + force[i].length() + torque[i].abs());
                assert!(
                    (kernel.force[i] - force[i]).length() < scale
                        && (kernel.torque[i] - torque[i]).abs() < scale,
                    "cell {i}: {} {} against {} {}",
                    kernel.force[i],
                    kernel.torque[i],
                    force[i],
                    torque[i]
                );
            }
        }
    }

    #[test]
    fn parallel_kernel_is_bit_identical_to_serial() {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(5);
        let mut state = CellState::default();
        for _ in 0..6000 {
            let p = DVec2::new(rng.random_range(0.0..100.0), rng.random_range(0.0..100.0));
            state.push(
                Entity::PLACEHOLDER,
                p,
                rng.random_range(0.0..6.3),
                rng.random_range(1.0..6.0),
                0.0,
                0,
            );
        }
        let mut grid = NeighbourGrid::default();
        grid.rebuild(&state, 1.0).unwrap();
        let mut serial = ContactForces::default();
        serial.compute(&grid, &law(), None);
        for threads in [2, 3, 4] {
            let pool = crate::parallel::Team::new(threads);
            let mut parallel = ContactForces::default();
            parallel.compute(&grid, &law(), Some(&pool));
            assert_eq!(serial.force, parallel.force);
            assert_eq!(serial.torque, parallel.torque);
        }
    }

    #[test]
    fn fetching_ahead_changes_no_bit() {
        let mut list = crate::neighbour_list::NeighbourList::default();
        let state = {
            let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(8);
            let mut state = CellState::default();
            for _ in 0..3000 {
                let p = DVec2::new(rng.random_range(0.0..70.0), rng.random_range(0.0..70.0));
                let (theta, len) = (rng.random_range(0.0..6.3), rng.random_range(1.0..6.0));
                state.push(Entity::PLACEHOLDER, p, theta, len, 0.0, 0);
            }
            state
        };
        let pool = crate::parallel::Team::new(2);
        for pool in [None, Some(&pool)] {
            let mut plain = ContactForces {
                prefetch_from: Some(usize::MAX),
                ..Default::default()
            };
            list.forces(&state, &law(), pool, &mut plain).unwrap();
            let mut ahead = ContactForces {
                prefetch_from: Some(0),
                ..Default::default()
            };
            list.forces(&state, &law(), pool, &mut ahead).unwrap();
            assert!(plain.force.iter().any(|f| *f != DVec2::ZERO));
            assert_eq!(plain.force, ahead.force);
            assert_eq!(plain.torque, ahead.torque);
            assert_eq!(plain.max_overlap, ahead.max_overlap);
        }
    }
}
