//! The paper's measurements (MODEL.md section 2), chosen per scenario.
//!
//! Every frame measures the *core* columns (counts, area, centre of mass,
//! radius, contacts, overlaps, step size). The scenario's `measurements`
//! field switches on the others and says how often each runs
//! ([`Cadence`]); nothing that is not asked for is computed. On frames a
//! measurement skips, its columns are empty.
//!
//! | measurement | columns of `observables.csv` | per-cell snapshot columns | per-frame files |
//! |---|---|---|---|
//! | core (always) | `n_cells`, `n_<pop>`, `area`, `com_x`, `com_y`, `radius`, `contacts`, `max_overlap`, `mean_overlap`, `dt` | | |
//! | `radial_order` | `radial_order`, `radial_order_<pop>` | `s_r` (local) | `radial_profile/` |
//! | `heterozygosity` | `heterozygosity`, `heterozygosity_<pop>`, `heterozygosity_balanced` | `h0` | |
//! | `periphery` | `periphery_cells`, `periphery_fraction_<pop>`, `periphery_fraction_<pop>_w<W>`, `boundary_radius`, `boundary_vertices`, `boundary_pieces`, `boundary_holes` | `peripheral`, `boundary_distance` | |
//! | `tracer_depth` | `tracer_depth` | | |
//! | `nematic` | `nematic_order`, `defects_plus`, `defects_minus` | | `nematic/`, `defects/` |
//! | `correlation` | `correlation_length`, `correlation_length_d` | | `correlation/` |

use crate::correlation::{correlation_on, correlation_sampled, draws_fewer_than_pairs};
use crate::engine::{FrameCells, FrameInfo, Law, add_measurement};
use crate::growth::SimClock;
use crate::mechanics::{ContactLaw, for_each_contact};
use crate::neighbours::{CellState, GridError, NeighbourGrid};
use crate::nematic::nematic_field;
use crate::output::{FrameRecord, Value};
use crate::params::{Physics, Populations};
use crate::periphery::{Boundary, alpha_boundary_of, rod_tips};
use bevy_app::App;
use bevy_ecs::prelude::*;
use glam::DVec2;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;

/// Area of a spherocylinder of width `d` and tip-to-tip length `l`.
#[inline]
pub fn rod_area(l: f64, d: f64) -> f64 {
    d * (l - d).max(0.0) + std::f64::consts::FRAC_PI_4 * d * d
}

// ---------------------------------------------------------------------------
// What a scenario asks for.

/// How often a measurement runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum Cadence {
    /// Every output frame.
    #[default]
    EveryFrame,
    /// Frames that write a snapshot (and the last frame).
    Snapshots,
    /// The last frame only.
    Last,
    /// Every `k`-th frame (frame 0, k, 2k, …) and the last frame.
    Every(u64),
}

impl Cadence {
    /// Whether the measurement runs at `frame`.
    pub fn due(&self, frame: &FrameInfo) -> bool {
        match *self {
            Cadence::EveryFrame => true,
            Cadence::Snapshots => frame.snapshot || frame.last,
            Cadence::Last => frame.last,
            Cadence::Every(k) => frame.last || frame.index.is_multiple_of(k.max(1)),
        }
    }
}

/// Which cells count as a cell's neighbours for the local heterozygosity.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub enum Neighbours {
    /// Cells in contact (overlapping), as MODEL.md defines `H0`.
    #[default]
    Contacts,
    /// Cells whose centres lie within this distance (in `d`).
    Within(f64),
    /// The authors' code: centres within `3(L_A+L_B)/16` (the mean division
    /// length of all populations times 3/8).
    AuthorsRadius,
}

impl Neighbours {
    /// The centre-distance radius in `d` (`None` for contacts), given the
    /// mean division length of all populations in `d`.
    pub fn radius(&self, mean_length: f64) -> Option<f64> {
        match *self {
            Neighbours::Contacts => None,
            Neighbours::Within(r) => Some(r),
            Neighbours::AuthorsRadius => Some(0.375 * mean_length),
        }
    }
}

/// The mean division length of all populations, in units of `d`.
pub fn mean_length(populations: &Populations, d: f64) -> f64 {
    let list = &populations.list;
    list.iter().map(|p| p.division_length).sum::<f64>() / list.len().max(1) as f64 / d
}

/// `radial_order`: global, per population, local `s_r` and the profile.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RadialOrderSpec {
    /// How often (default every frame).
    pub at: Cadence,
    /// Bins of `r/R` on `[0, 1]` of the azimuthal profile `⟨s_r⟩_θ(r/R)`
    /// (default 20); 0 writes no profile.
    pub profile_bins: usize,
}

impl Default for RadialOrderSpec {
    fn default() -> Self {
        Self {
            at: Cadence::EveryFrame,
            profile_bins: 20,
        }
    }
}

/// `heterozygosity`: local `H0`, colony mean, per population and balanced.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HeterozygositySpec {
    /// How often (default every frame).
    pub at: Cadence,
    /// Neighbour rule (default `Contacts`).
    pub neighbours: Neighbours,
}

/// `periphery`: the alpha-shape boundary and the periphery fractions.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PeripherySpec {
    /// How often (default every frame).
    pub at: Cadence,
    /// Periphery width `w_p` in `d` (default 5): columns `periphery_fraction_<pop>`.
    pub width: f64,
    /// More widths in `d`, each giving columns `periphery_fraction_<pop>_w<W>`
    /// (the paper's SI uses 1, 2, 3, 10, 20).
    pub extra_widths: Vec<f64>,
    /// Circumradius limit `r_α` of the alpha shape in `d` (default 7.69, the
    /// paper's `alpha = 1.3` at `d = 0.1`).
    pub alpha_radius: f64,
}

impl Default for PeripherySpec {
    fn default() -> Self {
        Self {
            at: Cadence::EveryFrame,
            width: 5.0,
            extra_widths: Vec::new(),
            alpha_radius: DEFAULT_ALPHA_RADIUS,
        }
    }
}

/// The paper's alpha radius, in `d`.
pub const DEFAULT_ALPHA_RADIUS: f64 = 7.69;

/// `tracer_depth`: how far passive tracers sit inside the boundary.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TracerDepthSpec {
    /// How often (default every frame).
    pub at: Cadence,
    /// Circumradius limit of the alpha shape in `d` (default 7.69).
    pub alpha_radius: f64,
}

impl Default for TracerDepthSpec {
    fn default() -> Self {
        Self {
            at: Cadence::EveryFrame,
            alpha_radius: DEFAULT_ALPHA_RADIUS,
        }
    }
}

/// `nematic`: the grid field of `S`, its mean and the ±1/2 defects.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NematicSpec {
    /// How often (default at snapshots).
    pub at: Cadence,
    /// Cutoff radius in `d`; `None`: `3(L_A+L_B)/8` (3/4 of the mean
    /// division length of all populations), filled in when the scenario resolves.
    pub radius: Option<f64>,
    /// Grid spacing in `d`; `None`: half the cutoff radius.
    pub spacing: Option<f64>,
    /// Least number of cell centres in a grid point's disk for `S` to be defined (default 3).
    pub min_cells: u32,
    /// Find and write the ±1/2 defects (default true).
    pub defects: bool,
}

impl Default for NematicSpec {
    fn default() -> Self {
        Self {
            at: Cadence::Snapshots,
            radius: None,
            spacing: None,
            min_cells: 3,
            defects: true,
        }
    }
}

/// `correlation`: `C(r/R)` and the correlation length.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CorrelationSpec {
    /// How often (default at snapshots: the pair count is `O(N²)`, 0.6 s at
    /// 25,000 cells on two threads).
    pub at: Cadence,
    /// Bins on `r/R ∈ [0, 1]` (default 50).
    pub bins: usize,
    /// Fit range of `ln C` in `r/R` (default `(0.1, 0.3)`).
    pub fit: (f64, f64),
    /// `Some(M)`: estimate `C` from `M` pairs of cells drawn at random
    /// (`O(M)`, see [`crate::correlation::correlation_sampled`]), instead
    /// of counting every pair (`O(N²)`); default `None` (every pair).
    pub sample_pairs: Option<u64>,
}

impl Default for CorrelationSpec {
    fn default() -> Self {
        Self {
            at: Cadence::Snapshots,
            bins: 50,
            fit: (0.1, 0.3),
            sample_pairs: None,
        }
    }
}

/// The measurements a scenario asks for; each absent one is not computed.
/// Written in a scenario as e.g.
/// `measurements: (radial_order: (), periphery: (extra_widths: [10, 20]))`.
/// A scenario without the field gets `radial_order` and `heterozygosity`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MeasurementsSpec {
    /// Radial order.
    pub radial_order: Option<RadialOrderSpec>,
    /// Local heterozygosity.
    pub heterozygosity: Option<HeterozygositySpec>,
    /// Periphery by alpha shape.
    pub periphery: Option<PeripherySpec>,
    /// Tracer displacement (needs a passive population).
    pub tracer_depth: Option<TracerDepthSpec>,
    /// Nematic order and defects.
    pub nematic: Option<NematicSpec>,
    /// Cell-type correlation.
    pub correlation: Option<CorrelationSpec>,
}

impl MeasurementsSpec {
    /// What a scenario without a `measurements` field measures.
    pub fn scenario_default() -> Self {
        Self {
            radial_order: Some(RadialOrderSpec::default()),
            heterozygosity: Some(HeterozygositySpec::default()),
            ..Self::default()
        }
    }

    /// Check the settings; `passive`: whether some population is passive.
    pub fn validate(&self, passive: bool) -> Result<(), String> {
        let cadence = |c: &Cadence, field: &str| match c {
            Cadence::Every(0) => Err(format!("measurements.{field}.at: Every(k) needs k ≥ 1")),
            _ => Ok(()),
        };
        let positive = |x: f64, field: &str| {
            if x.is_finite() && x > 0.0 {
                Ok(())
            } else {
                Err(format!(
                    "measurements.{field} must be a finite number > 0 (got {x})"
                ))
            }
        };
        if let Some(s) = &self.radial_order {
            cadence(&s.at, "radial_order")?;
        }
        if let Some(s) = &self.heterozygosity {
            cadence(&s.at, "heterozygosity")?;
            if let Neighbours::Within(r) = s.neighbours {
                positive(r, "heterozygosity.neighbours Within(r): r")?;
            }
        }
        if let Some(s) = &self.periphery {
            cadence(&s.at, "periphery")?;
            positive(s.width, "periphery.width")?;
            positive(s.alpha_radius, "periphery.alpha_radius")?;
            for (k, &w) in s.extra_widths.iter().enumerate() {
                positive(w, &format!("periphery.extra_widths[{k}]"))?;
            }
        }
        if let Some(s) = &self.tracer_depth {
            cadence(&s.at, "tracer_depth")?;
            positive(s.alpha_radius, "tracer_depth.alpha_radius")?;
            if !passive {
                return Err(
                    "measurements.tracer_depth needs a passive population (`passive: true`) to be the tracers"
                        .into(),
                );
            }
        }
        if let Some(s) = &self.nematic {
            cadence(&s.at, "nematic")?;
            if let Some(r) = s.radius {
                positive(r, "nematic.radius")?;
            }
            if let Some(h) = s.spacing {
                positive(h, "nematic.spacing")?;
            }
        }
        if let Some(s) = &self.correlation {
            cadence(&s.at, "correlation")?;
            if s.bins < 2 {
                return Err(format!(
                    "measurements.correlation.bins must be at least 2 (got {})",
                    s.bins
                ));
            }
            let (a, b) = s.fit;
            if !(a.is_finite() && b.is_finite() && 0.0 <= a && a < b && b <= 1.0) {
                return Err(format!(
                    "measurements.correlation.fit must be (from, to) with 0 ≤ from < to ≤ 1 (got ({a}, {b}))"
                ));
            }
            if s.sample_pairs == Some(0) {
                return Err(
                    "measurements.correlation.sample_pairs must be at least 1 (or None: every pair)"
                        .into(),
                );
            }
        }
        Ok(())
    }

    /// Fill in defaults that depend on the populations (`mean_length`:
    /// the mean division length of all populations, in `d`).
    pub fn resolve(&mut self, mean_length: f64) {
        if let Some(n) = &mut self.nematic {
            let r = *n.radius.get_or_insert(0.75 * mean_length);
            n.spacing.get_or_insert(0.5 * r);
        }
        if let Some(h) = &mut self.heterozygosity
            && let Some(r) = h.neighbours.radius(mean_length)
        {
            h.neighbours = Neighbours::Within(r);
        }
    }
}

/// The list of measurements with their columns, for `--help` and the README.
pub const MEASUREMENTS_HELP: &str = "\
Measurements (the scenario's `measurements` field; absent: radial_order and heterozygosity):
  core (always)   n_cells n_<pop> area com_x com_y radius contacts max_overlap mean_overlap dt
  radial_order    radial_order radial_order_<pop>; snapshot column s_r; radial_profile/frame_K.csv
  heterozygosity  heterozygosity heterozygosity_<pop> heterozygosity_balanced; snapshot column h0
  periphery       periphery_cells periphery_fraction_<pop> periphery_fraction_<pop>_w<W> boundary_radius
                  boundary_vertices boundary_pieces boundary_holes; snapshot columns peripheral boundary_distance
  tracer_depth    tracer_depth
  nematic         nematic_order defects_plus defects_minus; nematic/frame_K.csv defects/frame_K.csv
  correlation     correlation_length correlation_length_d; correlation/frame_K.csv";

// ---------------------------------------------------------------------------
// The frame's shared data: shape and contacts.

/// Counts, area, centre of mass and radius of a frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ColonyShape {
    /// Cells per population.
    pub count: Vec<usize>,
    /// Total cell area.
    pub area: f64,
    /// Area-weighted centre of mass.
    pub centre: DVec2,
    /// Radius `R` of the circle about the centre of mass enclosing every cell.
    pub radius: f64,
}

/// The shape of the colony in `state` (rod width `d`, `n_pops` populations).
pub fn colony_shape(state: &CellState, d: f64, n_pops: usize) -> ColonyShape {
    let mut m = ColonyShape {
        count: vec![0; n_pops],
        ..Default::default()
    };
    if state.is_empty() {
        return m;
    }
    let mut weighted = DVec2::ZERO;
    for i in 0..state.len() {
        let a = rod_area(state.len[i], d);
        m.area += a;
        weighted += a * state.pos[i];
        m.count[state.pop[i] as usize] += 1;
    }
    m.centre = weighted / m.area;
    let mut radius: f64 = 0.0;
    for i in 0..state.len() {
        let (s, c) = state.theta[i].sin_cos();
        let h = 0.5 * (state.len[i] - d).max(0.0) * DVec2::new(c, s);
        let rel = state.pos[i] - m.centre;
        radius = radius.max((rel + h).length()).max((rel - h).length());
    }
    m.radius = radius + 0.5 * d;
    m
}

/// The contacting pairs of a frame and their overlaps.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Contacts {
    /// Every contacting pair once, `(i, j)` packed indices.
    pub pairs: Vec<(u32, u32)>,
    /// Largest overlap, 0 without contacts.
    pub max_overlap: f64,
    /// Mean overlap, 0 without contacts.
    pub mean_overlap: f64,
}

/// The contacts of the cells `grid` was built on.
pub fn contacts(grid: &NeighbourGrid, law: &ContactLaw) -> Contacts {
    let mut c = Contacts::default();
    let mut sum = 0.0;
    for_each_contact(grid, law, |i, j, k| {
        c.pairs.push((i as u32, j as u32));
        sum += k.overlap;
        c.max_overlap = c.max_overlap.max(k.overlap);
    });
    if !c.pairs.is_empty() {
        c.mean_overlap = sum / c.pairs.len() as f64;
    }
    c
}

/// The contacts of the cells of `state`, found with a grid that is dropped
/// afterwards.
pub fn contacts_of(state: &CellState, law: &ContactLaw) -> Result<Contacts, GridError> {
    let mut grid = NeighbourGrid::default();
    grid.rebuild(state, law.width)?;
    Ok(contacts(&grid, law))
}

/// Pairs of cells whose centres are within `r` of each other, each once.
pub fn pairs_within(pos: &[DVec2], r: f64) -> Vec<(u32, u32)> {
    let mut out = Vec::new();
    if pos.is_empty() {
        return out;
    }
    let coords: Vec<[f64; 2]> = pos.iter().map(|p| [p.x, p.y]).collect();
    let Ok(tree) = kiddo::ImmutableKdTree::<f64, 2>::new_from_slice(&coords) else {
        return out;
    };
    for (i, p) in coords.iter().enumerate() {
        let mut near: Vec<u32> = tree
            .query(p)
            .within::<kiddo::SquaredEuclidean<f64>>(r * r)
            .unsorted()
            .execute()
            .into_iter()
            .map(|n| n.item)
            .filter(|&j| j as usize > i)
            .collect();
        near.sort_unstable();
        out.extend(near.into_iter().map(|j| (i as u32, j)));
    }
    out
}

// ---------------------------------------------------------------------------
// Radial order and heterozygosity.

/// `s_r = cos 2(θ_i − φ_i)` of every cell, `φ_i` the azimuth of its centre
/// about `centre`; a cell at the centre has 0.
pub fn cell_radial_order(pos: &[DVec2], theta: &[f64], centre: DVec2) -> Vec<f64> {
    pos.iter()
        .zip(theta)
        .map(|(&p, &th)| {
            let rel = p - centre;
            let r2 = rel.length_squared();
            if r2 > 0.0 {
                let (s, c) = th.sin_cos();
                // cos 2(θ − φ) from the unit vectors, no atan2.
                ((c * c - s * s) * (rel.x * rel.x - rel.y * rel.y) + 4.0 * s * c * rel.x * rel.y)
                    / r2
            } else {
                0.0
            }
        })
        .collect()
}

/// The mean of `values` over each cell and its neighbours in `pairs`.
pub fn local_mean(values: &[f64], pairs: &[(u32, u32)]) -> Vec<f64> {
    let mut sum = values.to_vec();
    let mut n = vec![1u32; values.len()];
    for &(i, j) in pairs {
        let (i, j) = (i as usize, j as usize);
        sum[i] += values[j];
        sum[j] += values[i];
        n[i] += 1;
        n[j] += 1;
    }
    sum.iter().zip(&n).map(|(s, &k)| s / k as f64).collect()
}

/// Local heterozygosity of every cell: the fraction of its neighbours in
/// `pairs` that belong to another population; `None` without neighbours.
pub fn local_heterozygosity(pop: &[u16], pairs: &[(u32, u32)]) -> Vec<Option<f64>> {
    let mut other = vec![0u32; pop.len()];
    let mut total = vec![0u32; pop.len()];
    for &(i, j) in pairs {
        let (i, j) = (i as usize, j as usize);
        let diff = u32::from(pop[i] != pop[j]);
        other[i] += diff;
        other[j] += diff;
        total[i] += 1;
        total[j] += 1;
    }
    other
        .iter()
        .zip(&total)
        .map(|(&o, &t)| (t > 0).then(|| o as f64 / t as f64))
        .collect()
}

fn mean_of(sum: f64, n: usize) -> Option<f64> {
    (n > 0).then(|| sum / n as f64)
}

/// Mean of `values` over all cells and per population (`None` for an empty set).
pub fn means_by_population(
    values: &[Option<f64>],
    pop: &[u16],
    n_pops: usize,
) -> (Option<f64>, Vec<Option<f64>>) {
    let (mut s, mut n) = (0.0, 0);
    let mut ps = vec![0.0; n_pops];
    let mut pn = vec![0usize; n_pops];
    for (v, &p) in values.iter().zip(pop) {
        if let Some(v) = *v {
            s += v;
            n += 1;
            ps[p as usize] += v;
            pn[p as usize] += 1;
        }
    }
    (
        mean_of(s, n),
        ps.iter().zip(&pn).map(|(&s, &n)| mean_of(s, n)).collect(),
    )
}

/// One bin of the azimuthal profile `⟨s_r⟩_θ(r/R)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProfileBin {
    /// Cells whose centre falls in the bin.
    pub cells: usize,
    /// Their mean `s_r`.
    pub mean: Option<f64>,
    /// Standard error of that mean (`None` below two cells).
    pub stderr: Option<f64>,
}

/// `⟨s_r⟩_θ` in `bins` bins of `|r − centre| / radius` on `[0, 1]`.
pub fn radial_profile(
    pos: &[DVec2],
    sr: &[f64],
    centre: DVec2,
    radius: f64,
    bins: usize,
) -> Vec<ProfileBin> {
    let mut sum = vec![0.0; bins];
    let mut sq = vec![0.0; bins];
    let mut n = vec![0usize; bins];
    if radius > 0.0 {
        for (&p, &s) in pos.iter().zip(sr) {
            let k = (((p - centre).length() / radius * bins as f64) as usize).min(bins - 1);
            sum[k] += s;
            sq[k] += s * s;
            n[k] += 1;
        }
    }
    (0..bins)
        .map(|k| {
            let mean = mean_of(sum[k], n[k]);
            let stderr = (n[k] > 1).then(|| {
                let m = sum[k] / n[k] as f64;
                let var = ((sq[k] - n[k] as f64 * m * m) / (n[k] - 1) as f64).max(0.0);
                (var / n[k] as f64).sqrt()
            });
            ProfileBin {
                cells: n[k],
                mean,
                stderr,
            }
        })
        .collect()
}

// ---------------------------------------------------------------------------
// What a frame's measurements hand to the writer.

/// Per-cell values for the frame's snapshot, by packed index of [`FrameCells`].
#[derive(Resource, Default, Debug, Clone)]
pub struct CellColumns {
    /// `(column, value per packed cell)`, in column order.
    pub columns: Vec<(String, Vec<Value>)>,
}

/// Tables a frame's measurements write to files of their own:
/// `(folder, CSV text)`, written to `<out>/<folder>/frame_NNNNN.csv`.
#[derive(Resource, Default, Debug, Clone)]
pub struct FrameTables {
    /// The tables, in the order the measurements ran.
    pub tables: Vec<(String, String)>,
}

/// The boundary computed for a frame, shared by the measurements that need it.
#[derive(Resource, Default)]
pub struct FrameBoundary {
    /// `(frame, r_α)` it was computed for, and the boundary.
    pub cached: Option<((u64, f64), Boundary)>,
}

impl FrameBoundary {
    /// The boundary of `cells` at `frame` for alpha radius `r_alpha`
    /// (absolute units), computed once per frame and radius.
    pub fn get(&mut self, frame: u64, r_alpha: f64, cells: &CellState) -> &Boundary {
        let key = (frame, r_alpha);
        if self.cached.as_ref().map(|c| c.0) != Some(key) {
            let tips = rod_tips(&cells.pos, &cells.theta, &cells.len);
            self.cached = Some((key, alpha_boundary_of(tips, r_alpha)));
        }
        &self.cached.as_ref().expect("just computed").1
    }
}

/// Clear the per-frame hand-overs at the start of a frame.
pub fn clear_frame_outputs(mut cells: ResMut<CellColumns>, mut tables: ResMut<FrameTables>) {
    cells.columns.clear();
    tables.tables.clear();
}

// ---------------------------------------------------------------------------
// The measurement systems.

/// Push the core observables of the frame into its record.
pub fn record_core_observables(
    frame: Res<FrameCells>,
    populations: Res<Populations>,
    clock: Res<SimClock>,
    mut record: ResMut<FrameRecord>,
) {
    let shape = &frame.shape;
    record.push("n_cells", frame.state.len());
    for (p, &c) in populations.list.iter().zip(&shape.count) {
        record.push(format!("n_{}", p.name), c);
    }
    record.push("area", shape.area);
    record.push("com_x", shape.centre.x);
    record.push("com_y", shape.centre.y);
    record.push("radius", shape.radius);
    record.push("contacts", frame.contacts.pairs.len());
    record.push("max_overlap", frame.contacts.max_overlap);
    record.push("mean_overlap", frame.contacts.mean_overlap);
    record.push("dt", (clock.step > 0).then_some(clock.last_dt));
}

/// The resolved measurement settings of the run.
#[derive(Resource, Clone, Debug)]
pub struct ActiveMeasurements(pub MeasurementsSpec);

fn radial_order_system(
    spec: Res<ActiveMeasurements>,
    frame: Res<FrameCells>,
    info: Res<FrameInfo>,
    populations: Res<Populations>,
    mut record: ResMut<FrameRecord>,
    mut cols: ResMut<CellColumns>,
    mut tables: ResMut<FrameTables>,
) {
    let spec = spec.0.radial_order.as_ref().expect("added with its spec");
    let pops = &populations.list;
    if !spec.at.due(&info) {
        record.push_missing(
            std::iter::once("radial_order".to_string())
                .chain(pops.iter().map(|p| format!("radial_order_{}", p.name))),
        );
        return;
    }
    let s = &frame.state;
    let sr = cell_radial_order(&s.pos, &s.theta, frame.shape.centre);
    let wrapped: Vec<Option<f64>> = sr.iter().map(|&v| Some(v)).collect();
    let (all, by_pop) = means_by_population(&wrapped, &s.pop, pops.len());
    record.push("radial_order", all);
    for (p, v) in pops.iter().zip(by_pop) {
        record.push(format!("radial_order_{}", p.name), v);
    }
    if info.snapshot {
        let local = local_mean(&sr, &frame.contacts.pairs);
        cols.columns
            .push(("s_r".into(), local.into_iter().map(Value::Float).collect()));
    }
    if spec.profile_bins > 0 {
        let bins = radial_profile(
            &s.pos,
            &sr,
            frame.shape.centre,
            frame.shape.radius,
            spec.profile_bins,
        );
        let mut text = String::from("r_over_R_low,r_over_R_high,cells,s_r,s_r_stderr\n");
        let nb = bins.len() as f64;
        for (k, b) in bins.iter().enumerate() {
            let _ = writeln!(
                text,
                "{},{},{},{},{}",
                Value::Float(k as f64 / nb),
                Value::Float((k + 1) as f64 / nb),
                b.cells,
                Value::from(b.mean),
                Value::from(b.stderr)
            );
        }
        tables.tables.push(("radial_profile".into(), text));
    }
}

fn heterozygosity_system(
    spec: Res<ActiveMeasurements>,
    frame: Res<FrameCells>,
    info: Res<FrameInfo>,
    populations: Res<Populations>,
    physics: Res<Physics>,
    mut record: ResMut<FrameRecord>,
    mut cols: ResMut<CellColumns>,
) {
    let spec = spec.0.heterozygosity.as_ref().expect("added with its spec");
    let pops = &populations.list;
    let push = |record: &mut FrameRecord, all, by_pop: &[Option<f64>], balanced| {
        record.push("heterozygosity", Value::from(all));
        for (p, &v) in pops.iter().zip(by_pop) {
            record.push(format!("heterozygosity_{}", p.name), Value::from(v));
        }
        record.push("heterozygosity_balanced", Value::from(balanced));
    };
    if !spec.at.due(&info) {
        push(&mut record, None, &vec![None; pops.len()], None);
        return;
    }
    let s = &frame.state;
    let d = physics.width;
    let within;
    let pairs = match spec.neighbours.radius(mean_length(&populations, d)) {
        None => &frame.contacts.pairs,
        Some(r) => {
            within = pairs_within(&s.pos, r * d);
            &within
        }
    };
    let h0 = local_heterozygosity(&s.pop, pairs);
    let (all, by_pop) = means_by_population(&h0, &s.pop, pops.len());
    let defined: Vec<f64> = by_pop.iter().flatten().copied().collect();
    let balanced = mean_of(defined.iter().sum(), defined.len());
    push(&mut record, all, &by_pop, balanced);
    if info.snapshot {
        cols.columns
            .push(("h0".into(), h0.into_iter().map(Value::from).collect()));
    }
}

/// Distance of every cell of `s` to `boundary`, in units of `d`.
pub fn boundary_distances(s: &CellState, boundary: &Boundary, d: f64) -> Vec<f64> {
    (0..s.len())
        .map(|i| boundary.rod_distance(s.pos[i], s.theta[i], s.len[i], d) / d)
        .collect()
}

/// Peripheral cells (distance ≤ `width`): their number and the fraction of
/// them in each population (`None` without peripheral cells).
pub fn periphery_fractions(
    distance: &[f64],
    pop: &[u16],
    n_pops: usize,
    width: f64,
) -> (usize, Vec<Option<f64>>) {
    let mut per_pop = vec![0usize; n_pops];
    for (&dd, &p) in distance.iter().zip(pop) {
        if dd <= width {
            per_pop[p as usize] += 1;
        }
    }
    let total: usize = per_pop.iter().sum();
    let fractions = per_pop
        .iter()
        .map(|&c| (total > 0).then(|| c as f64 / total as f64))
        .collect();
    (total, fractions)
}

/// The paper's tracer displacement: the mean over tracers of
/// `r_c − |r_k − centre|`, `r_c` the boundary's mean radius about `centre`.
pub fn tracer_depth(
    pos: &[DVec2],
    is_tracer: impl Fn(usize) -> bool,
    centre: DVec2,
    boundary: &Boundary,
) -> Option<f64> {
    let rc = boundary.mean_radius(centre)?;
    let depths: Vec<f64> = (0..pos.len())
        .filter(|&i| is_tracer(i))
        .map(|i| rc - (pos[i] - centre).length())
        .collect();
    mean_of(depths.iter().sum(), depths.len())
}

/// Column suffix of an extra periphery width: `_w10`, `_w2.5`.
pub fn width_suffix(w: f64) -> String {
    format!("_w{w}")
}

#[allow(clippy::too_many_arguments)]
fn periphery_system(
    spec: Res<ActiveMeasurements>,
    frame: Res<FrameCells>,
    info: Res<FrameInfo>,
    populations: Res<Populations>,
    physics: Res<Physics>,
    mut boundary: ResMut<FrameBoundary>,
    mut record: ResMut<FrameRecord>,
    mut cols: ResMut<CellColumns>,
) {
    let spec = spec.0.periphery.as_ref().expect("added with its spec");
    let pops = &populations.list;
    let d = physics.width;
    let widths: Vec<f64> = std::iter::once(spec.width)
        .chain(spec.extra_widths.iter().copied())
        .collect();
    let due = spec.at.due(&info) && !frame.state.is_empty();
    let s = &frame.state;
    let (b, dist) = if due {
        let b = boundary.get(info.index, spec.alpha_radius * d, s);
        let dist = boundary_distances(s, b, d);
        (Some(b), dist)
    } else {
        (None, Vec::new())
    };
    for (k, &w) in widths.iter().enumerate() {
        let suffix = if k == 0 {
            String::new()
        } else {
            width_suffix(w)
        };
        let (total, fractions) = if due {
            periphery_fractions(&dist, &s.pop, pops.len(), w)
        } else {
            (0, vec![None; pops.len()])
        };
        if k == 0 {
            record.push(
                "periphery_cells",
                if due {
                    Value::from(total)
                } else {
                    Value::Missing
                },
            );
        }
        for (p, v) in pops.iter().zip(fractions) {
            record.push(format!("periphery_fraction_{}{suffix}", p.name), v);
        }
    }
    let b = b.map(|b| {
        (
            b.mean_radius(frame.shape.centre).map(|r| r / d),
            b.vertices.len(),
            b.pieces,
            b.holes,
        )
    });
    record.push("boundary_radius", b.and_then(|b| b.0));
    let int = |v: Option<usize>| v.map_or(Value::Missing, Value::from);
    record.push("boundary_vertices", int(b.map(|b| b.1)));
    record.push("boundary_pieces", int(b.map(|b| b.2)));
    record.push("boundary_holes", int(b.map(|b| b.3)));
    if due && info.snapshot {
        cols.columns.push((
            "peripheral".into(),
            dist.iter()
                .map(|&dd| Value::Int(u64::from(dd <= spec.width)))
                .collect(),
        ));
        cols.columns.push((
            "boundary_distance".into(),
            dist.into_iter().map(Value::Float).collect(),
        ));
    }
}

fn tracer_depth_system(
    spec: Res<ActiveMeasurements>,
    frame: Res<FrameCells>,
    info: Res<FrameInfo>,
    populations: Res<Populations>,
    physics: Res<Physics>,
    mut boundary: ResMut<FrameBoundary>,
    mut record: ResMut<FrameRecord>,
) {
    let spec = spec.0.tracer_depth.as_ref().expect("added with its spec");
    let s = &frame.state;
    let d = physics.width;
    let value = (spec.at.due(&info) && !s.is_empty())
        .then(|| {
            let b = boundary.get(info.index, spec.alpha_radius * d, s);
            let tracer = |i: usize| populations.get(s.pop[i]).mean_rate.is_none();
            tracer_depth(&s.pos, tracer, frame.shape.centre, b).map(|v| v / d)
        })
        .flatten();
    record.push("tracer_depth", value);
}

fn nematic_system(
    spec: Res<ActiveMeasurements>,
    frame: Res<FrameCells>,
    info: Res<FrameInfo>,
    physics: Res<Physics>,
    populations: Res<Populations>,
    mut record: ResMut<FrameRecord>,
    mut tables: ResMut<FrameTables>,
) {
    let spec = spec.0.nematic.as_ref().expect("added with its spec");
    if !spec.at.due(&info) || frame.state.is_empty() {
        record.push_missing(["nematic_order", "defects_plus", "defects_minus"]);
        return;
    }
    let d = physics.width;
    // The defaults `MeasurementsSpec::resolve` writes into run.ron.
    let radius = spec.radius.unwrap_or(0.75 * mean_length(&populations, d)) * d;
    let spacing = spec.spacing.map_or(0.5 * radius, |h| h * d);
    let s = &frame.state;
    let field = nematic_field(&s.pos, &s.theta, radius, spacing, spec.min_cells);
    record.push("nematic_order", field.mean_order());
    let mut text = String::from("x,y,cells,S,director\n");
    for j in 0..field.ny {
        for i in 0..field.nx {
            let k = i + field.nx * j;
            if let Some(order) = field.order[k] {
                let p = field.point(i, j) / d;
                let _ = writeln!(
                    text,
                    "{},{},{},{},{}",
                    Value::Float(p.x),
                    Value::Float(p.y),
                    field.cells[k],
                    Value::Float(order),
                    Value::Float(field.director[k])
                );
            }
        }
    }
    tables.tables.push(("nematic".into(), text));
    if spec.defects {
        let defects = field.defects();
        let plus = defects.iter().filter(|x| x.charge > 0.0).count();
        record.push("defects_plus", plus);
        record.push("defects_minus", defects.len() - plus);
        let mut text = String::from("x,y,charge\n");
        for x in &defects {
            let _ = writeln!(
                text,
                "{},{},{}",
                Value::Float(x.pos.x / d),
                Value::Float(x.pos.y / d),
                Value::Float(x.charge)
            );
        }
        tables.tables.push(("defects".into(), text));
    } else {
        record.push_missing(["defects_plus", "defects_minus"]);
    }
}

fn correlation_system(
    spec: Res<ActiveMeasurements>,
    workers: Res<crate::engine::Workers>,
    frame: Res<FrameCells>,
    (info, seed): (Res<FrameInfo>, Option<Res<crate::growth::RunSeed>>),
    physics: Res<Physics>,
    mut record: ResMut<FrameRecord>,
    mut tables: ResMut<FrameTables>,
) {
    let spec = spec.0.correlation.as_ref().expect("added with its spec");
    if !spec.at.due(&info) || frame.state.is_empty() {
        record.push_missing(["correlation_length", "correlation_length_d"]);
        return;
    }
    let s = &frame.state;
    let radius = frame.shape.radius;
    let pool = workers.pool.as_ref();
    // Each frame's draws from a stream of their own, set by the run's seed.
    let c = match spec.sample_pairs {
        Some(m) => {
            let seed = seed.map_or(0, |s| s.0) ^ info.index.wrapping_mul(0x2545_f491_4f6c_dd1d);
            correlation_sampled(&s.pos, &s.pop, radius, spec.bins, m, seed, pool)
        }
        None => correlation_on(&s.pos, &s.pop, radius, spec.bins, pool),
    };
    let lambda = c.length(spec.fit.0, spec.fit.1);
    record.push("correlation_length", lambda);
    record.push(
        "correlation_length_d",
        lambda.map(|l| l * radius / physics.width),
    );
    let mut text = String::from("r_over_R_low,r_over_R_high,pairs,C,C_stderr\n");
    let nb = c.bins() as f64;
    // Every pair counted: no sampling error (an empty column).
    let sampled = spec
        .sample_pairs
        .is_some_and(|m| draws_fewer_than_pairs(s.len(), m));
    for k in 0..c.bins() {
        let _ = writeln!(
            text,
            "{},{},{},{},{}",
            Value::Float(k as f64 / nb),
            Value::Float((k + 1) as f64 / nb),
            c.pairs[k],
            Value::from(c.value(k)),
            Value::from(c.sampling_stderr(k).filter(|_| sampled))
        );
    }
    tables.tables.push(("correlation".into(), text));
}

/// Add the core observables and every measurement `spec` asks for, in the
/// column order of the table in this module's documentation.
pub fn add_measurements(app: &mut App, spec: &MeasurementsSpec) {
    app.insert_resource(ActiveMeasurements(spec.clone()))
        .init_resource::<FrameBoundary>();
    add_measurement(app, record_core_observables);
    if spec.radial_order.is_some() {
        add_measurement(app, radial_order_system);
    }
    if spec.heterozygosity.is_some() {
        add_measurement(app, heterozygosity_system);
    }
    if spec.periphery.is_some() {
        add_measurement(app, periphery_system);
    }
    if spec.tracer_depth.is_some() {
        add_measurement(app, tracer_depth_system);
    }
    if spec.nematic.is_some() {
        add_measurement(app, nematic_system);
    }
    if spec.correlation.is_some() {
        add_measurement(app, correlation_system);
    }
}

/// Everything [`FrameCells`] needs besides the packed state: used by the
/// engine when it packs a frame.
pub fn fill_frame(frame: &mut FrameCells, law: &Law, n_pops: usize) -> Result<(), GridError> {
    frame.shape = colony_shape(&frame.state, law.0.width, n_pops);
    // A grid that cannot be built leaves no contacts, not the last frame's.
    frame.contacts = Contacts::default();
    frame.contacts = contacts_of(&frame.state, &law.0)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use bevy_ecs::entity::Entity;

    fn state_of(cells: &[(DVec2, f64, f64, u16)]) -> CellState {
        let mut s = CellState::default();
        for &(p, th, l, pop) in cells {
            s.push(Entity::PLACEHOLDER, p, th, l, 0.0, pop);
        }
        s
    }

    #[test]
    fn shape_and_radial_order_of_a_cross() {
        // Four rods on a cross, pointing away from the centre: s_r = +1.
        let radial = state_of(&[
            (DVec2::new(10.0, 0.0), 0.0, 4.0, 0),
            (DVec2::new(-10.0, 0.0), 0.0, 4.0, 0),
            (DVec2::new(0.0, 10.0), std::f64::consts::FRAC_PI_2, 4.0, 1),
            (DVec2::new(0.0, -10.0), std::f64::consts::FRAC_PI_2, 4.0, 1),
        ]);
        let m = colony_shape(&radial, 1.0, 2);
        assert!(m.centre.length() < 1e-12);
        assert!((m.radius - 12.0).abs() < 1e-12);
        assert_eq!(m.count, vec![2, 2]);
        let sr = cell_radial_order(&radial.pos, &radial.theta, m.centre);
        assert!(sr.iter().all(|v| (v - 1.0).abs() < 1e-12));
        let turned: Vec<f64> = radial
            .theta
            .iter()
            .map(|t| t + std::f64::consts::FRAC_PI_2)
            .collect();
        let sr = cell_radial_order(&radial.pos, &turned, m.centre);
        assert!(sr.iter().all(|v| (v + 1.0).abs() < 1e-12));
    }

    #[test]
    fn heterozygosity_counts_other_type_contacts() {
        let law = ContactLaw::new(1.0, 100.0);
        // A row of three touching disks A B B (overlap 0.1 each).
        let s = state_of(&[
            (DVec2::new(0.0, 0.0), 0.0, 1.0, 0),
            (DVec2::new(0.9, 0.0), 0.0, 1.0, 1),
            (DVec2::new(1.8, 0.0), 0.0, 1.0, 1),
        ]);
        let mut grid = NeighbourGrid::default();
        grid.rebuild(&s, 1.0).unwrap();
        let c = contacts(&grid, &law);
        assert_eq!(c.pairs.len(), 2);
        assert!((c.max_overlap - 0.1).abs() < 1e-12);
        assert!((c.mean_overlap - 0.1).abs() < 1e-12);
        // H0: A = 1 (its one contact is B), middle B = 1/2, last B = 0.
        let h0 = local_heterozygosity(&s.pop, &c.pairs);
        assert_eq!(h0, vec![Some(1.0), Some(0.5), Some(0.0)]);
        let (all, by_pop) = means_by_population(&h0, &s.pop, 2);
        assert!((all.unwrap() - 0.5).abs() < 1e-12);
        assert_eq!(by_pop, vec![Some(1.0), Some(0.25)]);
        // The centre-distance rule finds the same pairs at r = 1.
        assert_eq!(pairs_within(&s.pos, 1.0), c.pairs);
    }
}
