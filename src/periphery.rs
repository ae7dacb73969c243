//! The colony's boundary as the paper computes it (MODEL.md section 2,
//! "Periphery"): an alpha shape of the rod tips, its outer boundary, and a
//! KD-tree of the boundary's vertices for distances.
//!
//! - Points: both tips `r ± (l/2) n̂` of every rod (caps included).
//! - Delaunay triangulation ([`delaunator`], robust orientation predicates);
//!   a triangle is kept when its circumradius is below `r_α`.
//! - The kept triangles' union may fall apart into pieces (a rod that broke
//!   away) and may have holes. The boundary is the **outer boundary of the
//!   largest piece by area**: the boundary edges of that piece that are
//!   connected (through shared vertices) to its leftmost vertex, which always
//!   lies on the outer boundary. A hole touching the outer boundary at a
//!   single vertex counts as part of it; other holes and other pieces are
//!   ignored and reported in [`Boundary::holes`] and [`Boundary::pieces`].
//! - Distance of a cell to the boundary: the smallest distance from one of 5
//!   evenly spaced points on its axis segment (tip to tip of the segment,
//!   `r ± ((l−d)/2) n̂`, both ends included) to the nearest boundary vertex
//!   (a [`kiddo`] KD-tree, as the paper does).

use delaunator::{EMPTY, Point, next_halfedge, triangulate};
use glam::DVec2;
use kiddo::{ImmutableKdTree, SquaredEuclidean};

/// The outer boundary of a colony's alpha shape.
pub struct Boundary {
    /// The boundary's vertices (rod tips), in no particular order.
    pub vertices: Vec<DVec2>,
    /// Connected pieces of the alpha shape (1 for a compact colony).
    pub pieces: usize,
    /// Closed boundary curves of the largest piece other than its outer one
    /// (its holes, counted by the connected sets of boundary edges).
    pub holes: usize,
    tree: Option<ImmutableKdTree<f64, 2>>,
}

impl Boundary {
    /// Distance from `p` to the nearest boundary vertex (∞ without vertices).
    pub fn distance(&self, p: DVec2) -> f64 {
        match &self.tree {
            Some(tree) => tree
                .query(&[p.x, p.y])
                .nearest_one::<SquaredEuclidean<f64>>()
                .execute()
                .distance
                .sqrt(),
            None => f64::INFINITY,
        }
    }

    /// Distance of a rod (centre `pos`, angle `theta`, tip-to-tip length
    /// `len`, width `d`) to the boundary: the least distance over 5 evenly
    /// spaced points on its axis segment.
    pub fn rod_distance(&self, pos: DVec2, theta: f64, len: f64, d: f64) -> f64 {
        let (s, c) = theta.sin_cos();
        let half = 0.5 * (len - d).max(0.0) * DVec2::new(c, s);
        (0..5)
            .map(|k| self.distance(pos + half * (k as f64 * 0.5 - 1.0)))
            .fold(f64::INFINITY, f64::min)
    }

    /// Mean distance of the boundary vertices from `centre` (the paper's
    /// `r_c`); `None` without vertices.
    pub fn mean_radius(&self, centre: DVec2) -> Option<f64> {
        (!self.vertices.is_empty()).then(|| {
            self.vertices
                .iter()
                .map(|v| (*v - centre).length())
                .sum::<f64>()
                / self.vertices.len() as f64
        })
    }
}

/// Both tips `r ± (l/2) n̂` of every rod.
pub fn rod_tips(pos: &[DVec2], theta: &[f64], len: &[f64]) -> Vec<DVec2> {
    let mut tips = Vec::with_capacity(2 * pos.len());
    for ((&p, &th), &l) in pos.iter().zip(theta).zip(len) {
        let (s, c) = th.sin_cos();
        let h = 0.5 * l * DVec2::new(c, s);
        tips.push(p + h);
        tips.push(p - h);
    }
    tips
}

fn find(parent: &mut [u32], mut i: usize) -> usize {
    while parent[i] as usize != i {
        parent[i] = parent[parent[i] as usize];
        i = parent[i] as usize;
    }
    i
}

fn union(parent: &mut [u32], a: usize, b: usize) {
    let (ra, rb) = (find(parent, a), find(parent, b));
    if ra != rb {
        // The smaller root wins, so the result does not depend on the order of unions.
        let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
        parent[hi] = lo as u32;
    }
}

/// Circumradius of triangle `abc` (∞ when degenerate).
fn circumradius(a: DVec2, b: DVec2, c: DVec2) -> f64 {
    let (ab, bc, ca) = ((b - a).length(), (c - b).length(), (a - c).length());
    let cross = (b - a).perp_dot(c - a).abs();
    if cross == 0.0 {
        f64::INFINITY
    } else {
        ab * bc * ca / (2.0 * cross)
    }
}

/// The outer boundary of the alpha shape of `points` with circumradius
/// limit `r_alpha`. With fewer than three points, or when no triangle is
/// kept, every point is a boundary vertex.
pub fn alpha_boundary(points: &[DVec2], r_alpha: f64) -> Boundary {
    alpha_boundary_of(points.to_vec(), r_alpha)
}

/// [`alpha_boundary`] of points it may reuse the memory of (a colony's
/// tips are the largest array of the measurement: 3.2 MB at 10⁵ cells).
pub fn alpha_boundary_of(points: Vec<DVec2>, r_alpha: f64) -> Boundary {
    let all = |points: Vec<DVec2>, pieces| Boundary {
        tree: build_tree(&points),
        vertices: points,
        pieces,
        holes: 0,
    };
    if points.len() < 3 {
        let pieces = usize::from(!points.is_empty());
        return all(points, pieces);
    }
    // The same memory, as delaunator's points (an in-place collect).
    let pts: Vec<Point> = points
        .into_iter()
        .map(|p| Point { x: p.x, y: p.y })
        .collect();
    let point = |i: usize| DVec2::new(pts[i].x, pts[i].y);
    let tri = triangulate(&pts);
    let n_tri = tri.triangles.len() / 3;
    let corner = |e: usize| point(tri.triangles[e]);
    let kept: Vec<bool> = (0..n_tri)
        .map(|t| circumradius(corner(3 * t), corner(3 * t + 1), corner(3 * t + 2)) < r_alpha)
        .collect();
    if !kept.iter().any(|&k| k) {
        return all(pts.iter().map(|p| DVec2::new(p.x, p.y)).collect(), 0);
    }
    // Pieces: kept triangles joined across shared edges (u32 indices: a
    // triangulation has fewer than 2 n triangles).
    let mut piece: Vec<u32> = (0..n_tri as u32).collect();
    for e in 0..tri.halfedges.len() {
        let o = tri.halfedges[e];
        if o != EMPTY && kept[e / 3] && kept[o / 3] {
            union(&mut piece, e / 3, o / 3);
        }
    }
    // Area of each piece, by its root.
    let mut area = std::collections::BTreeMap::<usize, f64>::new();
    for t in (0..n_tri).filter(|&t| kept[t]) {
        let r = find(&mut piece, t);
        *area.entry(r).or_default() += 0.5
            * (corner(3 * t + 1) - corner(3 * t))
                .perp_dot(corner(3 * t + 2) - corner(3 * t))
                .abs();
    }
    // Largest by area; ties go to the lowest root, so the choice is deterministic.
    let largest = area
        .iter()
        .max_by(|a, b| a.1.total_cmp(b.1).then(b.0.cmp(a.0)))
        .map(|(&root, _)| root)
        .expect("a kept triangle");
    // Boundary edges of the largest piece.
    let mut edges = Vec::new();
    for e in 0..tri.halfedges.len() {
        let t = e / 3;
        if !kept[t] || find(&mut piece, t) != largest {
            continue;
        }
        let o = tri.halfedges[e];
        if o == EMPTY || !kept[o / 3] {
            edges.push((tri.triangles[e], tri.triangles[next_halfedge(e)]));
        }
    }
    drop((kept, piece));
    // Connected sets of boundary edges; the outer one holds the leftmost vertex.
    let mut joined: Vec<u32> = (0..pts.len() as u32).collect();
    for &(a, b) in &edges {
        union(&mut joined, a, b);
    }
    let leftmost = edges
        .iter()
        .map(|e| e.0)
        .min_by(|&a, &b| {
            (pts[a].x, pts[a].y)
                .partial_cmp(&(pts[b].x, pts[b].y))
                .unwrap_or(std::cmp::Ordering::Equal)
                .then(a.cmp(&b))
        })
        .expect("a piece has boundary edges");
    let outer = find(&mut joined, leftmost);
    let mut on_boundary = vec![false; pts.len()];
    let mut loops = std::collections::BTreeSet::new();
    for &(a, b) in &edges {
        let r = find(&mut joined, a);
        loops.insert(r);
        if r == outer {
            on_boundary[a] = true;
            on_boundary[b] = true;
        }
    }
    let vertices: Vec<DVec2> = (0..pts.len())
        .filter(|&i| on_boundary[i])
        .map(point)
        .collect();
    Boundary {
        tree: build_tree(&vertices),
        vertices,
        pieces: area.len(),
        holes: loops.len() - 1,
    }
}

fn build_tree(points: &[DVec2]) -> Option<ImmutableKdTree<f64, 2>> {
    if points.is_empty() {
        return None;
    }
    let coords: Vec<[f64; 2]> = points.iter().map(|p| [p.x, p.y]).collect();
    ImmutableKdTree::new_from_slice(&coords).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn square_lattice_boundary_is_its_rim() {
        // A 10 × 10 lattice of spacing 1: with r_α = 1 every cell of the
        // lattice is kept (circumradius √2/2), the boundary is the rim.
        let pts: Vec<DVec2> = (0..100)
            .map(|k| DVec2::new((k % 10) as f64, (k / 10) as f64))
            .collect();
        let b = alpha_boundary(&pts, 1.0);
        assert_eq!(b.pieces, 1);
        assert_eq!(b.holes, 0);
        assert_eq!(b.vertices.len(), 36);
        assert!(
            b.vertices
                .iter()
                .all(|v| v.x == 0.0 || v.y == 0.0 || v.x == 9.0 || v.y == 9.0)
        );
        assert_eq!(b.distance(DVec2::new(4.0, 4.0)), 4.0);
    }
}
