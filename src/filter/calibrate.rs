//! Coarse nodes' extinction calibrated against the geometry they stand for (beyond the paper;
//! the correlation effect of Loubet & Neyret 2017 and Vicini et al. 2021).
//!
//! Filtering keeps a node's mean *optical depth*; what a renderer needs is its mean
//! *transmittance*. Correlated geometry inside a cell (a blade, a leaf, a façade) blocks less
//! light than the same density spread uniformly, by a factor that depends on the direction. So,
//! for every internal node above the leaves, parallel rays are cast through the node's cell in
//! `DIRECTIONS` directions against the source triangles that overlap it: along `w` the fraction
//! of rays that get through is the geometry's mean transmittance `T(w)`, and the effective
//! extinction `e(w)` is what makes a uniform medium in the cell transmit as much on average over
//! the same rays, `mean_i exp(-e(w) L_i) = T(w)` (`L_i` the rays' chords). The node stores the
//! SGGX-shaped fit `e(w) = sqrt(w^T E w)` (6 numbers, least squares in relative `e^2`), which the
//! renderer uses as the node's extinction in place of `rho sigma(w)`.
//!
//! With chains (`--calibrate-chains`) each node's `e(w)` is then scaled against the chains
//! of cells through it: the same rays extended by `CHAIN` cells either side, the triangles'
//! transmittance along them against the renderer's trilinear read of the level with every cell
//! at its own value (`LevelGrid`); formats/vtex.md has the method and its measurements.
//!
//! Source triangles are opaque here (alpha is not stored with them), so texels that alpha cut
//! (`Leaves::alpha_cut`) are not calibrated at all (`filter::build` skips them). Solid texels (their inside has no triangles) and nodes that too few rays hit are left
//! uncalibrated (the renderer falls back to `k rho sigma(w)`).
//!
//! Deterministic: ray offsets come from a hash of (direction, ray), nodes are independent,
//! and the work is split by rayon over nodes, so the result does not depend on the thread count.

use crate::math::Sym3;
use crate::math::hemisphere_directions;
use crate::texel::octree::Octree;
use glam::DVec3;
use rayon::prelude::*;
use std::collections::HashMap;

/// One node to calibrate: its index, cell coordinates at its level, overlapping triangles.
type Frontier = (usize, [u32; 3], Vec<u32>);

/// Directions over the hemisphere (transmittance along a line is the same both ways).
pub const DIRECTIONS: usize = 16;
/// Rays per side of the grid laid over the cell's shadow, per direction: `RAYS_FINE` on the two
/// levels above the leaves (most of the nodes), `RAYS` above them. The measured transmittance is
/// a fraction of rays, so its noise falls as one over the side (the fit's residual halves from 8
/// to 16).
pub const RAYS: usize = 16;
pub const RAYS_FINE: usize = 8;
/// Cells on either side of a node, along each direction, in the chains it is calibrated against.
const CHAIN: f64 = 1.0;
/// Fewest blocked rays (over all directions) for a node to be calibrated.
const MIN_HITS: usize = 8;

/// The calibration's fit, level by level.
#[derive(Debug, Clone, PartialEq)]
pub struct LevelFit {
    pub level: usize,
    /// Nodes calibrated at this level.
    pub nodes: usize,
    /// Mean over those nodes of `sum_w |sqrt(w^T E w) - e(w)| / sum_w e(w)`: what the 6-number
    /// form misses of the measured directional extinction.
    pub residual: f64,
    /// Mean over those nodes of the same relative L1 distance between the filtered
    /// `k rho sigma(w)` and the measured `e(w)`: what calibrating changes.
    pub filtered_error: f64,
}

/// The calibrated nodes by increasing index with their `E` (upper triangle `xx yy zz xy xz yz`,
/// per unit length of the reference volume), and the fit per level: each cell on its own, the
/// default (`calibrate_with` for the chains).
pub fn calibrate(octree: &Octree) -> (Vec<(u32, [f32; 6])>, Vec<LevelFit>) {
    calibrate_with(octree, false)
}

/// `calibrate`, each node against the chains of cells through it where `chains`
/// (`--calibrate-chains`), else each cell on its own.
pub fn calibrate_with(octree: &Octree, chains: bool) -> (Vec<(u32, [f32; 6])>, Vec<LevelFit>) {
    let mut out = Vec::new();
    let depth = octree.levels() - 1;
    if octree.source.is_empty() || octree.solid || depth == 0 {
        return (out, Vec::new());
    }
    let tris = triangles(octree);
    let (coarse_rays, fine_rays) = (RaySet::new(RAYS), RaySet::new(RAYS_FINE));
    let per_level = levels(octree, &tris, |level, frontier| {
        let rays = if level + 2 >= depth {
            &fine_rays
        } else {
            &coarse_rays
        };
        // First every cell on its own: what the geometry inside it blocks, where enough of
        // it does.
        let own: Vec<Option<[f64; DIRECTIONS]>> = frontier
            .par_iter()
            .map(|(node, cell, list)| {
                if octree.masks[*node] == 0 || list.is_empty() {
                    return None;
                }
                let (lo, hi) = cell_box(level, *cell);
                let (measured, hits) = measure(rays, lo, hi, &tris, list);
                (hits >= MIN_HITS).then_some(measured)
            })
            .collect();
        if !chains {
            return frontier
                .par_iter()
                .zip(&own)
                .map(|((node, _, _), o)| finish(octree, *node, rays, o.as_ref()?))
                .collect();
        }
        // Then each node against the chains of cells through it: scaled so that the
        // renderer's reads of the level, every cell at its own value (the filtered one where
        // it is not calibrated), transmit along them what the triangles do.
        let values: Vec<[f64; DIRECTIONS]> = frontier
            .par_iter()
            .zip(&own)
            .map(|((node, _, _), o)| {
                o.unwrap_or_else(|| filtered_extinction(octree, *node, &rays.ws))
            })
            .collect();
        let grid = LevelGrid::new(level, octree.cyclic, frontier);
        frontier
            .par_iter()
            .zip(&own)
            .enumerate()
            .map(|(i, ((node, cell, _), o))| {
                o.as_ref()?;
                let through = grid.chain_through(rays, *cell, &tris);
                let chained = grid.chained(rays, *cell, &values, i, &through);
                finish(octree, *node, rays, &chained)
            })
            .collect()
    });
    let mut fits = Vec::new();
    for (level, nodes) in per_level.into_iter().enumerate() {
        let mut level_fit = LevelFit {
            level,
            nodes: nodes.len(),
            residual: 0.0,
            filtered_error: 0.0,
        };
        for (node, (e, residual, filtered)) in nodes {
            out.push((node, e));
            level_fit.residual += residual;
            level_fit.filtered_error += filtered;
        }
        if level_fit.nodes > 0 {
            level_fit.residual /= level_fit.nodes as f64;
            level_fit.filtered_error /= level_fit.nodes as f64;
        }
        fits.push(level_fit);
    }
    // Breadth first keeps each level's nodes in index order, and levels follow each other.
    debug_assert!(out.windows(2).all(|w| w[0].0 < w[1].0));
    (out, fits)
}

/// The cell `[lo, hi]` of a node at `level` with cell coordinates `cell`.
fn cell_box(level: usize, cell: [u32; 3]) -> (DVec3, DVec3) {
    let h = 1.0 / (1u64 << level) as f64;
    let lo = DVec3::new(cell[0] as f64, cell[1] as f64, cell[2] as f64) * h;
    (lo, lo + DVec3::splat(h))
}

/// Every internal node, level by level above the leaves, with its cell coordinates and the
/// triangles of `tris` that overlap its cell: `per_level(level, frontier)` returns one result
/// per frontier entry, and the `Some` ones are kept by increasing node.
fn levels<R: Send>(
    octree: &Octree,
    tris: &[[DVec3; 3]],
    per_level: impl Fn(usize, &[Frontier]) -> Vec<Option<R>>,
) -> Vec<Vec<(u32, R)>> {
    let depth = octree.levels() - 1;
    // Breadth first: (node, cell coordinates at its level, triangles overlapping the cell).
    let mut frontier: Vec<Frontier> = vec![(0, [0, 0, 0], (0..tris.len() as u32).collect())];
    let mut out = Vec::new();
    for level in 0..depth {
        let h = 1.0 / (1u64 << level) as f64;
        let results = per_level(level, &frontier);
        debug_assert_eq!(results.len(), frontier.len());
        // The last level's children are leaves, which nothing visits.
        let next: Vec<Frontier> = if level + 1 < depth {
            frontier
                .par_iter()
                .flat_map_iter(|(node, cell, list)| {
                    let (lo, _) = cell_box(level, *cell);
                    children(octree, *node, *cell, lo, h, tris, list)
                })
                .collect()
        } else {
            Vec::new()
        };
        let kept = frontier
            .iter()
            .zip(results)
            .filter_map(|((node, _, _), r)| r.map(|r| (*node as u32, r)))
            .collect();
        out.push(kept);
        frontier = next;
    }
    out
}

/// The frontier's index of each cell of one level, by cell coordinates: a dense table where
/// it is small, a hash map otherwise.
enum CellIndex {
    Dense(Vec<u32>),
    Sparse(HashMap<[u32; 3], u32>),
}

/// One level's cells by coordinates, with their triangles: the chains of cells a ray crosses.
struct LevelGrid<'a> {
    level: usize,
    cyclic: bool,
    frontier: &'a [Frontier],
    index: CellIndex,
}

impl<'a> LevelGrid<'a> {
    fn new(level: usize, cyclic: bool, frontier: &'a [Frontier]) -> LevelGrid<'a> {
        let n = 1usize << level;
        let index = if level <= 7 {
            let mut dense = vec![u32::MAX; n * n * n];
            for (i, (_, c, _)) in frontier.iter().enumerate() {
                dense[(c[2] as usize * n + c[1] as usize) * n + c[0] as usize] = i as u32;
            }
            CellIndex::Dense(dense)
        } else {
            CellIndex::Sparse(
                frontier
                    .iter()
                    .enumerate()
                    .map(|(i, (_, c, _))| (*c, i as u32))
                    .collect(),
            )
        };
        LevelGrid {
            level,
            cyclic,
            frontier,
            index,
        }
    }

    /// The frontier entry of the cell at integer coordinates `c` (wrapped in `x`, `y` for a
    /// cyclic texel) and the shift, in cells, from the wrapped cell to `c`.
    fn at(&self, c: [i64; 3]) -> Option<(usize, [i64; 2])> {
        let n = 1i64 << self.level;
        if c[2] < 0 || c[2] >= n {
            return None;
        }
        let mut w = c;
        if self.cyclic {
            w[0] = c[0].rem_euclid(n);
            w[1] = c[1].rem_euclid(n);
        } else if c[0] < 0 || c[0] >= n || c[1] < 0 || c[1] >= n {
            return None;
        }
        let i = match &self.index {
            CellIndex::Dense(d) => d[((w[2] * n + w[1]) * n + w[0]) as usize],
            CellIndex::Sparse(m) => *m.get(&w.map(|x| x as u32))?,
        };
        (i != u32::MAX).then_some((i as usize, [c[0] - w[0], c[1] - w[1]]))
    }

    /// Per direction, how many of the node's rays, each extended by `CHAIN` cells on either
    /// side, no triangle blocks: the triangles of the 3 x 3 x 3 cells around the node (all
    /// that such a segment can reach), each tested only against the rays its shadow covers.
    fn chain_through(
        &self,
        rays: &RaySet,
        cell: [u32; 3],
        tris: &[[DVec3; 3]],
    ) -> [u32; DIRECTIONS] {
        let h = 1.0 / (1u64 << self.level) as f64;
        let c = cell.map(|x| x as i64);
        let mut near: Vec<(u32, [i64; 2])> = Vec::new();
        for dz in -1..=1 {
            for dy in -1..=1 {
                for dx in -1..=1 {
                    if let Some((i, shift)) = self.at([c[0] + dx, c[1] + dy, c[2] + dz]) {
                        near.extend(self.frontier[i].2.iter().map(|&k| (k, shift)));
                    }
                }
            }
        }
        near.sort_unstable();
        near.dedup();
        // The triangles in the node's unit frame (its centre at the origin, side 1).
        let centre = (DVec3::new(c[0] as f64, c[1] as f64, c[2] as f64) + 0.5) * h;
        let local: Vec<[DVec3; 3]> = near
            .iter()
            .map(|&(k, shift)| {
                let d = DVec3::new(shift[0] as f64, shift[1] as f64, 0.0) * h;
                tris[k as usize].map(|p| (p + d - centre) / h)
            })
            .collect();
        let spheres: Vec<(DVec3, f64)> = local
            .iter()
            .map(|q| {
                let c = (q[0] + q[1] + q[2]) / 3.0;
                let r = q.iter().map(|p| p.distance(c)).fold(0.0, f64::max);
                (c, r)
            })
            .collect();
        let side = rays.side;
        let reach = CHAIN + 1.0;
        let mut blocked = vec![false; side * side];
        let mut out = [0u32; DIRECTIONS];
        for (d, dir) in rays.dirs.iter().enumerate() {
            blocked.fill(false);
            for (q, &(c, r)) in local.iter().zip(&spheres) {
                // Only triangles within reach of the extended segments: first their bounding
                // spheres against the bundle's box, then their vertices along it.
                if c.dot(dir.w).abs() > reach + r
                    || c.dot(dir.u).abs() > dir.ru + r
                    || c.dot(dir.v).abs() > dir.rv + r
                    || q.iter().all(|p| p.dot(dir.w) > reach)
                    || q.iter().all(|p| p.dot(dir.w) < -reach)
                {
                    continue;
                }
                let Some((pa, pb, (i0, i1), (j0, j1))) = dir.shadow(side, q) else {
                    continue;
                };
                // The rays are `a u + b v + t w`: in the (u, v) plane a point-in-triangle test by
                // edge functions, and the hit's `t` interpolates the vertices' `w`.
                let area = (pa[1] - pa[0]) * (pb[2] - pb[0]) - (pa[2] - pa[0]) * (pb[1] - pb[0]);
                if area.abs() < 1e-300 {
                    continue;
                }
                let pw = q.map(|p| p.dot(dir.w));
                let inv = 1.0 / area;
                for i in i0..=i1 {
                    let row = i * side + j0..=i * side + j1;
                    for ((b, ray), &(ra, rb)) in blocked[row.clone()]
                        .iter_mut()
                        .zip(&dir.rays[row.clone()])
                        .zip(&dir.ab[row])
                    {
                        let (false, Some((_, t0, t1))) = (*b, *ray) else {
                            continue;
                        };
                        let l1 = ((pa[2] - pa[0]) * (rb - pb[0]) - (ra - pa[0]) * (pb[2] - pb[0]))
                            * -inv;
                        let l2 =
                            ((pa[1] - pa[0]) * (rb - pb[0]) - (ra - pa[0]) * (pb[1] - pb[0])) * inv;
                        let l0 = 1.0 - l1 - l2;
                        if l0 >= 0.0 && l1 >= 0.0 && l2 >= 0.0 {
                            let t = l0 * pw[0] + l1 * pw[1] + l2 * pw[2];
                            *b = t > t0 - CHAIN && t < t1 + CHAIN;
                        }
                    }
                }
            }
            out[d] = dir
                .rays
                .iter()
                .zip(&blocked)
                .filter(|(r, b)| r.is_some() && !**b)
                .count() as u32;
        }
        out
    }

    /// Entry `i`'s extinction per direction, scaled so that the renderer's reads of the level
    /// (`values`, per entry and direction, all scaled alike) transmit along the node's
    /// extended rays on average what the triangles do (`through` of them per direction).
    fn chained(
        &self,
        rays: &RaySet,
        cell: [u32; 3],
        values: &[[f64; DIRECTIONS]],
        i: usize,
        through: &[u32; DIRECTIONS],
    ) -> [f64; DIRECTIONS] {
        let h = 1.0 / (1u64 << self.level) as f64;
        let n = 1i64 << self.level;
        // The cells around the node: as a point's own cell (none outside the slab), and as a
        // trilinear corner (clamped to the slab, as the renderer's reads are).
        let mut own = [u32::MAX; BLOCK];
        let mut corner = [u32::MAX; BLOCK];
        for z in 0..5i64 {
            for y in 0..5i64 {
                for x in 0..5i64 {
                    let c = [
                        cell[0] as i64 + x - 2,
                        cell[1] as i64 + y - 2,
                        cell[2] as i64 + z - 2,
                    ];
                    let j = (x + 5 * y + 25 * z) as usize;
                    if let Some((e, _)) = self.at(c) {
                        own[j] = e as u32;
                    }
                    if let Some((e, _)) = self.at([c[0], c[1], c[2].clamp(0, n - 1)]) {
                        corner[j] = e as u32;
                    }
                }
            }
        }
        let mut out = values[i];
        let mut depths = Vec::with_capacity(rays.side * rays.side);
        let mut block = [0.0f64; BLOCK];
        for (d, dir) in rays.dirs.iter().enumerate() {
            if out[d] <= 0.0 {
                continue;
            }
            for (b, &e) in block.iter_mut().zip(&corner) {
                *b = if e == u32::MAX {
                    f64::NAN
                } else {
                    values[e as usize][d]
                };
            }
            depths.clear();
            let mut start = 0;
            for &end in &dir.chain_ends {
                let mut depth = 0.0;
                for piece in &dir.pieces[start..end as usize] {
                    let o = own[piece.own as usize];
                    if o == u32::MAX {
                        continue;
                    }
                    let own_value = values[o as usize][d];
                    let base = block_index(piece.base);
                    for (k, wk) in piece.weight.iter().enumerate() {
                        let v = block[base + (k & 1) + 5 * (k >> 1 & 1) + 25 * (k >> 2 & 1)];
                        depth += wk * if v.is_nan() { own_value } else { v };
                    }
                }
                depths.push(depth * h);
                start = end as usize;
            }
            // sum_r exp(-c depth_r) = through: the same equation as a cell's own.
            out[d] *= effective_extinction_from(&depths, through[d] as usize, 1.0);
        }
        out
    }
}

/// A node's filtered extinction `k rho sigma(w)` in each of `dirs` (per unit length of the
/// reference volume): what the renderer reads where a node is not calibrated.
fn filtered_extinction(octree: &Octree, node: usize, dirs: &[DVec3]) -> [f64; DIRECTIONS] {
    let voxel = &octree.nodes[node];
    let k = octree.occlusion.get(node).copied().unwrap_or(1.0) as f64;
    let ellipsoid = voxel.ellipsoid.to_ellipsoid();
    let mut out = [0.0; DIRECTIONS];
    for (o, &w) in out.iter_mut().zip(dirs) {
        *o = k * voxel.rho as f64 * ellipsoid.projected_area(w);
    }
    out
}

/// The parts `[ta, tb]` of the segment `p + t w`, `a <= t <= b`, inside each unit cell it
/// crosses (coordinates in cells), in order.
fn grid_walk(p: DVec3, w: DVec3, a: f64, b: f64, mut visit: impl FnMut(f64, f64)) {
    let q = p + w * a;
    // Each axis's next face crossing and the distance between crossings.
    let mut next = [f64::INFINITY; 3];
    let mut delta = [f64::INFINITY; 3];
    for k in 0..3 {
        let c = q[k].floor();
        if w[k] > 1e-12 {
            delta[k] = 1.0 / w[k];
            next[k] = a + (c + 1.0 - q[k]) / w[k];
        } else if w[k] < -1e-12 {
            delta[k] = -1.0 / w[k];
            next[k] = a + (c - q[k]) / w[k];
        }
    }
    let mut t = a;
    while t < b {
        let k = if next[0] <= next[1] && next[0] <= next[2] {
            0
        } else if next[1] <= next[2] {
            1
        } else {
            2
        };
        let t_end = next[k].min(b);
        if t_end > t {
            visit(t, t_end);
        }
        t = t_end;
        next[k] += delta[k];
    }
}

/// The source triangles in reference-volume coordinates; for a cyclic texel with the copies
/// shifted by one tile in `x`, `y` that reach into the unit square.
pub fn triangles(octree: &Octree) -> Vec<[DVec3; 3]> {
    let mut out = Vec::with_capacity(octree.source.len());
    for t in &octree.source {
        let v = t.v.map(|p| DVec3::from_array(p.map(|x| x as f64)));
        let lo = v[0].min(v[1]).min(v[2]);
        let hi = v[0].max(v[1]).max(v[2]);
        let shifts: &[f64] = if octree.cyclic {
            &[-1.0, 0.0, 1.0]
        } else {
            &[0.0]
        };
        for &dx in shifts {
            for &dy in shifts {
                let d = DVec3::new(dx, dy, 0.0);
                let (a, b) = (lo + d, hi + d);
                if a.x <= 1.0 && b.x >= 0.0 && a.y <= 1.0 && b.y >= 0.0 {
                    out.push(v.map(|p| p + d));
                }
            }
        }
    }
    out
}

/// The stored children of `node` with the triangles of `list` whose bounding box meets theirs.
fn children(
    octree: &Octree,
    node: usize,
    cell: [u32; 3],
    lo: DVec3,
    h: f64,
    tris: &[[DVec3; 3]],
    list: &[u32],
) -> Vec<(usize, [u32; 3], Vec<u32>)> {
    let mask = octree.masks[node];
    let mut out = Vec::with_capacity(mask.count_ones() as usize);
    let mut child = octree.first_child[node] as usize;
    let half = h / 2.0;
    for o in 0..8u32 {
        if mask & (1 << o) == 0 {
            continue;
        }
        let bits = [o & 1, (o >> 1) & 1, (o >> 2) & 1];
        let c_lo = lo + DVec3::new(bits[0] as f64, bits[1] as f64, bits[2] as f64) * half;
        let c_hi = c_lo + DVec3::splat(half);
        let kept: Vec<u32> = list
            .iter()
            .copied()
            .filter(|&i| overlaps(&tris[i as usize], c_lo, c_hi))
            .collect();
        out.push((child, [0, 1, 2].map(|k| 2 * cell[k] + bits[k]), kept));
        child += 1;
    }
    out
}

/// Whether the triangle meets the box (closed, grown by 1e-9): the separating axis test over
/// the box's 3 axes, the triangle's normal and the 9 edge cross products (Akenine-Moller).
pub fn overlaps(t: &[DVec3; 3], lo: DVec3, hi: DVec3) -> bool {
    let c = (lo + hi) / 2.0;
    let r = (hi - lo) / 2.0 + DVec3::splat(1e-9);
    let v = t.map(|p| p - c);
    let separated = |axis: DVec3| {
        if axis.length_squared() < 1e-30 {
            return false;
        }
        let p = v.map(|q| q.dot(axis));
        let radius = r.x * axis.x.abs() + r.y * axis.y.abs() + r.z * axis.z.abs();
        p[0].min(p[1]).min(p[2]) > radius || p[0].max(p[1]).max(p[2]) < -radius
    };
    let edges = [v[1] - v[0], v[2] - v[1], v[0] - v[2]];
    if [DVec3::X, DVec3::Y, DVec3::Z].into_iter().any(separated) {
        return false;
    }
    if separated(edges[0].cross(edges[1])) {
        return false;
    }
    for e in edges {
        for a in [DVec3::X, DVec3::Y, DVec3::Z] {
            if separated(e.cross(a)) {
                return false;
            }
        }
    }
    true
}

/// The rays cast through every cell, in units of the cell (its centre at the origin, side 1):
/// the same pattern for every node (a jittered grid over the cell's shadow), so the chords and
/// the table from "rays through" to effective extinction are computed once.
pub struct RaySet {
    side: usize,
    dirs: Vec<Direction>,
    /// The directions alone, for the fit.
    ws: Vec<DVec3>,
}

struct Direction {
    w: DVec3,
    u: DVec3,
    v: DVec3,
    /// Half-extents of the unit cell's shadow along `u` and `v`.
    ru: f64,
    rv: f64,
    /// Per grid cell `i * side + j`: the ray's origin and chord `[t0, t1]`, if it meets the cell.
    rays: Vec<Option<(DVec3, f64, f64)>>,
    /// Per grid cell: the ray's origin's coordinates along `u` and `v`.
    ab: Vec<(f64, f64)>,
    /// Effective extinction times the cell's side, by the number of rays through.
    table: Vec<f64>,
    /// Per ray that meets the cell, in order: the end of its pieces in `pieces`.
    chain_ends: Vec<u32>,
    /// The pieces of the rays extended by `CHAIN` cells on either side (see `Piece`).
    pieces: Vec<Piece>,
}

/// A piece of an extended ray inside one cell of a level, read as the renderer reads a step
/// of its walk (`Lookup::Trilinear`): once, at the piece's middle, trilinear between the 8
/// cells whose centres surround that point. The cell it lies in and the first of the 8, as
/// offsets from the node's cell plus 2 (0 to 4), and the piece's length (in cells) times each
/// of the 8 trilinear weights.
#[derive(Clone, Copy)]
struct Piece {
    own: u8,
    base: [u8; 3],
    weight: [f64; 8],
}

/// The 5 x 5 x 5 cells around a node, `(x + 2) + 5 (y + 2) + 25 (z + 2)`.
const BLOCK: usize = 125;

fn block_index(c: [u8; 3]) -> usize {
    c[0] as usize + 5 * c[1] as usize + 25 * c[2] as usize
}

/// The pieces of `p + t w`, `a <= t <= b` (in cells of the node, which is `[0, 1]^3`).
fn pieces(p: DVec3, w: DVec3, a: f64, b: f64, out: &mut Vec<Piece>) {
    grid_walk(p, w, a, b, |ta, tb| {
        let mid = p + w * ((ta + tb) / 2.0);
        let own = [mid.x, mid.y, mid.z].map(|x| (x.floor() + 2.0) as u8);
        let base = [mid.x, mid.y, mid.z].map(|x| ((x - 0.5).floor() + 2.0) as u8);
        let f = [0, 1, 2].map(|k| mid[k] - 0.5 - (base[k] as f64 - 2.0));
        let mut weight = [0.0; 8];
        for (k, wk) in weight.iter_mut().enumerate() {
            let mut v = tb - ta;
            for (axis, fa) in f.iter().enumerate() {
                v *= if k >> axis & 1 == 1 { *fa } else { 1.0 - fa };
            }
            *wk = v;
        }
        out.push(Piece {
            own: block_index(own) as u8,
            base,
            weight,
        });
    });
}

impl Direction {
    /// A triangle `q` in a cell's unit frame seen along `w`: its vertices' coordinates along
    /// `u` and `v`, and the rows and columns of the `side` x `side` grid of rays that its
    /// shadow's bounding box covers, if any.
    #[allow(clippy::type_complexity)]
    fn shadow(
        &self,
        side: usize,
        q: &[DVec3; 3],
    ) -> Option<([f64; 3], [f64; 3], (usize, usize), (usize, usize))> {
        let pa = q.map(|p| p.dot(self.u));
        let pb = q.map(|p| p.dot(self.v));
        let cell_of = |x: f64, r: f64| ((x / r + 1.0) / 2.0 * side as f64).floor();
        let span = |p: [f64; 3], r: f64| {
            let lo = cell_of(p[0].min(p[1]).min(p[2]), r).max(0.0);
            let hi = cell_of(p[0].max(p[1]).max(p[2]), r).min(side as f64 - 1.0);
            (lo <= hi).then_some((lo as usize, hi as usize))
        };
        Some((pa, pb, span(pa, self.ru)?, span(pb, self.rv)?))
    }
}

impl RaySet {
    /// `side` x `side` rays per direction.
    pub fn new(side: usize) -> RaySet {
        let half = DVec3::splat(0.5);
        let dirs = hemisphere_directions(DIRECTIONS)
            .into_iter()
            .enumerate()
            .map(|(d, w)| {
                let u = w.any_orthonormal_vector();
                let v = w.cross(u);
                let ru = (u.x.abs() + u.y.abs() + u.z.abs()) / 2.0;
                let rv = (v.x.abs() + v.y.abs() + v.z.abs()) / 2.0;
                let mut rays = Vec::with_capacity(side * side);
                let mut ab = Vec::with_capacity(side * side);
                let mut chords = Vec::new();
                for i in 0..side {
                    for j in 0..side {
                        let (ju, jv) = jitter(d as u64, (i * side + j) as u64);
                        let a = ((i as f64 + ju) / side as f64 * 2.0 - 1.0) * ru;
                        let b = ((j as f64 + jv) / side as f64 * 2.0 - 1.0) * rv;
                        let o = u * a + v * b;
                        ab.push((a, b));
                        let ray = slab(o, w, -half, half).map(|(t0, t1)| (o, t0, t1));
                        if let Some((_, t0, t1)) = ray {
                            chords.push(t1 - t0);
                        }
                        rays.push(ray);
                    }
                }
                let table = (0..=chords.len())
                    .map(|through| effective_extinction(&chords, through))
                    .collect();
                let (mut chain_ends, mut chain_pieces) = (Vec::new(), Vec::new());
                for &(o, t0, t1) in rays.iter().flatten() {
                    pieces(o + half, w, t0 - CHAIN, t1 + CHAIN, &mut chain_pieces);
                    chain_ends.push(chain_pieces.len() as u32);
                }
                Direction {
                    ab,
                    chain_ends,
                    pieces: chain_pieces,
                    w,
                    u,
                    v,
                    ru,
                    rv,
                    rays,
                    table,
                }
            })
            .collect::<Vec<Direction>>();
        let ws = dirs.iter().map(|d| d.w).collect();
        RaySet { side, dirs, ws }
    }
}

/// The measured effective extinction of the cell `[lo, hi]` against the triangles of `list`,
/// per direction of `rays`, and the number of blocked rays over all directions.
pub fn measure(
    rays: &RaySet,
    lo: DVec3,
    hi: DVec3,
    tris: &[[DVec3; 3]],
    list: &[u32],
) -> ([f64; DIRECTIONS], usize) {
    let center = (lo + hi) / 2.0;
    let h = hi.x - lo.x;
    let mut measured = [0.0f64; DIRECTIONS];
    let mut blocked_total = 0;
    let side = rays.side;
    let mut blocked = vec![false; side * side];
    for (d, dir) in rays.dirs.iter().enumerate() {
        blocked.fill(false);
        // Triangle by triangle, only the rays of the grid cells its shadow's bounding box
        // covers, and only those not blocked yet.
        for &k in list {
            let t = &tris[k as usize];
            // The triangle in the cell's unit frame.
            let q = t.map(|p| (p - center) / h);
            let Some((_, _, (i0, i1), (j0, j1))) = dir.shadow(side, &q) else {
                continue;
            };
            for i in i0..=i1 {
                let row = i * side + j0..=i * side + j1;
                for (b, ray) in blocked[row.clone()].iter_mut().zip(&dir.rays[row]) {
                    if let (false, Some((o, t0, t1))) = (*b, *ray) {
                        *b = hits(&q, o, dir.w, t0, t1);
                    }
                }
            }
        }
        let (mut inside, mut through) = (0usize, 0usize);
        for (g, r) in dir.rays.iter().enumerate() {
            if r.is_some() {
                inside += 1;
                if blocked[g] {
                    blocked_total += 1;
                } else {
                    through += 1;
                }
            }
        }
        debug_assert!(through <= inside);
        measured[d] = dir.table[through] / h;
    }
    (measured, blocked_total)
}

/// `(E, residual, filtered error)` of one node from its measured effective extinction.
fn finish(
    octree: &Octree,
    node: usize,
    rays: &RaySet,
    measured: &[f64; DIRECTIONS],
) -> Option<([f32; 6], f64, f64)> {
    let dirs = &rays.ws;
    let e = fit(dirs, measured)?;
    let filtered = filtered_extinction(octree, node, dirs);
    let (mut res, mut filt, mut total) = (0.0, 0.0, 0.0);
    for (d, &w) in dirs.iter().enumerate() {
        let got = e.quad(w).max(0.0).sqrt();
        res += (got - measured[d]).abs();
        filt += (filtered[d] - measured[d]).abs();
        total += measured[d];
    }
    let total = total.max(1e-300);
    Some((e.0.map(|x| x as f32), res / total, filt / total))
}

/// Two offsets in [0, 1) from a hash of the direction and ray (SplitMix64 finaliser).
fn jitter(dir: u64, ray: u64) -> (f64, f64) {
    let mix = |mut z: u64| {
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    let z = mix(mix(dir << 32 | ray));
    let f = |x: u64| (x >> 11) as f64 / (1u64 << 53) as f64;
    (f(z), f(mix(z)))
}

/// The part `[t0, t1]` of the line `o + t w` inside the box, if any.
pub fn slab(o: DVec3, w: DVec3, lo: DVec3, hi: DVec3) -> Option<(f64, f64)> {
    let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
    for k in 0..3 {
        if w[k].abs() < 1e-300 {
            if o[k] < lo[k] || o[k] > hi[k] {
                return None;
            }
            continue;
        }
        let (a, b) = ((lo[k] - o[k]) / w[k], (hi[k] - o[k]) / w[k]);
        t0 = t0.max(a.min(b));
        t1 = t1.min(a.max(b));
    }
    (t1 > t0).then_some((t0, t1))
}

/// Whether the line `o + t w` meets the triangle for `t0 < t < t1`.
pub fn hits(t: &[DVec3; 3], o: DVec3, w: DVec3, t0: f64, t1: f64) -> bool {
    crate::math::triangle_hit(*t, o, w, t0, t1).is_some()
}

/// The `e` with `sum_i exp(-e L_i) = through` (Newton from 0: the left side is convex and
/// decreasing in `e`, so the iterates rise monotonically to the root). All rays blocked counts
/// as half a ray through, so `e` stays finite.
pub fn effective_extinction(chords: &[f64], through: usize) -> f64 {
    effective_extinction_from(chords, through, 0.0)
}

/// `effective_extinction` by Newton from `guess`: from the right of the root the first step
/// lands left of it (the left side is convex), or at 0, and the iterates then rise to it.
fn effective_extinction_from(chords: &[f64], through: usize, guess: f64) -> f64 {
    let n = chords.len();
    if n == 0 || through >= n {
        return 0.0;
    }
    let target = (through as f64).max(0.5);
    let mut e = guess.max(0.0);
    for _ in 0..100 {
        let (mut g, mut dg) = (-target, 0.0);
        for &l in chords {
            let x = (-e * l).exp();
            g += x;
            dg -= l * x;
        }
        if dg >= 0.0 {
            break;
        }
        let step = g / dg;
        e = (e - step).max(0.0);
        if step.abs() <= 1e-12 * e.abs() {
            break;
        }
    }
    e.max(0.0)
}

/// The positive semi-definite `E` whose `sqrt(w^T E w)` fits `e` over `dirs`: least squares on
/// `w^T E w = e^2`, each equation divided by `max(e^2, 0.05 max e^2)` (relative error, floored),
/// then eigenvalues clamped to `[1e-6 max, inf)`.
pub fn fit(dirs: &[DVec3], e: &[f64]) -> Option<Sym3> {
    let emax = e.iter().fold(0.0f64, |a, &b| a.max(b));
    if emax <= 0.0 {
        return None;
    }
    let mut ata = [[0.0f64; 6]; 6];
    let mut atb = [0.0f64; 6];
    for (&w, &ed) in dirs.iter().zip(e) {
        let row = [
            w.x * w.x,
            w.y * w.y,
            w.z * w.z,
            2.0 * w.x * w.y,
            2.0 * w.x * w.z,
            2.0 * w.y * w.z,
        ];
        let scale = 1.0 / (ed * ed).max(0.05 * emax * emax);
        for r in 0..6 {
            for c in 0..6 {
                ata[r][c] += row[r] * row[c] * scale * scale;
            }
            atb[r] += row[r] * ed * ed * scale * scale;
        }
    }
    let x = solve6(ata, atb)?;
    let (l, basis) = Sym3(x).eigen();
    let top = l.max_element();
    if !(top > 0.0 && top.is_finite()) {
        return None;
    }
    Some(Sym3::from_eigen(&basis, l.max(DVec3::splat(1e-6 * top))))
}

/// Gaussian elimination with partial pivoting; `None` if singular.
fn solve6(mut a: [[f64; 6]; 6], mut b: [f64; 6]) -> Option<[f64; 6]> {
    for c in 0..6 {
        let p = (c..6).max_by(|&i, &j| a[i][c].abs().total_cmp(&a[j][c].abs()))?;
        if a[p][c].abs() < 1e-300 {
            return None;
        }
        a.swap(c, p);
        b.swap(c, p);
        for r in c + 1..6 {
            let f = a[r][c] / a[c][c];
            let pivot = a[c];
            for (x, p) in a[r][c..].iter_mut().zip(&pivot[c..]) {
                *x -= f * p;
            }
            b[r] -= f * b[c];
        }
    }
    let mut x = [0.0; 6];
    for r in (0..6).rev() {
        let s: f64 = (r + 1..6).map(|k| a[r][k] * x[k]).sum();
        x[r] = (b[r] - s) / a[r][r];
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Rng;

    #[test]
    fn effective_extinction_solves_its_equation() {
        let chords = [0.2, 0.5, 1.0, 1.0, 0.9, 0.3, 0.05];
        for through in 1..chords.len() {
            let e = effective_extinction(&chords, through);
            let sum: f64 = chords.iter().map(|l| (-e * l).exp()).sum();
            assert!((sum - through as f64).abs() < 1e-9, "{through}: {sum}");
        }
        assert_eq!(effective_extinction(&chords, chords.len()), 0.0);
        // All blocked: half a ray through, finite.
        let e = effective_extinction(&chords, 0);
        let sum: f64 = chords.iter().map(|l| (-e * l).exp()).sum();
        assert!((sum - 0.5).abs() < 1e-9);
    }

    #[test]
    fn fit_recovers_an_sggx_shaped_extinction() {
        let mut rng = Rng::new(5);
        let dirs = hemisphere_directions(DIRECTIONS);
        for _ in 0..100 {
            let a = rng.unit_vector();
            let b = rng.unit_vector().cross(a).normalize();
            let basis = glam::DMat3::from_cols(a, b, a.cross(b));
            let l = DVec3::new(
                rng.range(0.1, 50.0),
                rng.range(0.1, 50.0),
                rng.range(0.1, 50.0),
            );
            let want = Sym3::from_eigen(&basis, l);
            let e: Vec<f64> = dirs.iter().map(|&w| want.quad(w).sqrt()).collect();
            let got = fit(&dirs, &e).unwrap();
            for (g, w) in got.0.iter().zip(want.0) {
                assert!(
                    (g - w).abs() < 1e-6 * l.max_element(),
                    "{got:?} vs {want:?}"
                );
            }
        }
    }

    #[test]
    fn triangle_box_overlap_agrees_with_points_on_the_triangle() {
        // Any sampled point of the triangle inside the box means overlap; a reported overlap
        // means the triangle meets the box grown by a little (checked on a fine sampling).
        let mut rng = Rng::new(6);
        let (lo, hi) = (DVec3::splat(0.3), DVec3::splat(0.7));
        let mut both = [0usize; 2];
        for _ in 0..3000 {
            let c = DVec3::new(rng.next_f64(), rng.next_f64(), rng.next_f64());
            let t = [0; 3].map(|_| c + (rng.unit_vector() * rng.range(0.01, 0.3)));
            let inside = |grow: f64| {
                (0..=60).any(|i| {
                    (0..=60 - i).any(|j| {
                        let (a, b) = (i as f64 / 60.0, j as f64 / 60.0);
                        let p = t[0] + (t[1] - t[0]) * a + (t[2] - t[0]) * b;
                        p.cmpge(lo - grow).all() && p.cmple(hi + grow).all()
                    })
                })
            };
            let o = overlaps(&t, lo, hi);
            if inside(0.0) {
                assert!(o, "{t:?}");
            }
            if o {
                // Sample spacing: at most 0.6 / 60 = 0.01 along an edge.
                assert!(inside(0.011), "{t:?}");
            }
            both[o as usize] += 1;
        }
        assert!(both[0] > 200 && both[1] > 200, "{both:?}");
    }

    /// Brute force, each cell on its own: the geometry's mean transmittance over 2,048 random
    /// rays per direction (uniform over the cell's shadow) against the per-cell calibrated
    /// medium's over the same rays, on the fixture lawn's and bush's internal nodes, in 32
    /// directions that the calibration did not use.
    #[test]
    fn calibrated_nodes_transmit_like_their_triangles() {
        for (name, cyclic, bound) in [("lawn.obj", true, 0.05), ("bush.obj", false, 0.06)] {
            let leaves = crate::voxelize::fixture_leaves(name, 32, cyclic);
            let options = crate::filter::BuildOptions {
                calibrate: false,
                ..Default::default()
            };
            let mut octree = crate::filter::build(&leaves, &options).expect("builds");
            octree.extinction = calibrate_with(&octree, false).0;
            assert!(!octree.extinction.is_empty(), "{name}: nothing calibrated");
            let tris = triangles(&octree);
            let mut rng = Rng::new(8);
            // Internal nodes of levels 1..3 with their cells: walk down by Morton keys.
            let mut checked = 0;
            let (mut err_sum, mut filtered_sum) = (0.0, 0.0);
            let mut stack = vec![(0usize, 0usize, [0u32; 3])];
            while let Some((node, level, cell)) = stack.pop() {
                let mask = octree.masks[node];
                let h = 1.0 / (1u64 << level) as f64;
                let lo = DVec3::new(cell[0] as f64, cell[1] as f64, cell[2] as f64) * h;
                let hi = lo + DVec3::splat(h);
                let e = octree.calibrated(node);
                if let (true, Some(e)) = (level >= 1 && checked < 12, e) {
                    let e = Sym3(e.map(|x| x as f64));
                    let near: Vec<&[DVec3; 3]> =
                        tris.iter().filter(|t| overlaps(t, lo, hi)).collect();
                    let (mut err, mut err_filtered) = (0.0, 0.0);
                    let dirs = 32;
                    for _ in 0..dirs {
                        let mut w = rng.unit_vector();
                        if w.z < 0.0 {
                            w = -w;
                        }
                        let u = w.any_orthonormal_vector();
                        let v = w.cross(u);
                        let c = (lo + hi) / 2.0;
                        let (mut geo, mut vol, mut n) = (0.0, 0.0, 0.0);
                        let voxel = &octree.nodes[node];
                        let filtered = octree.occlusion[node] as f64
                            * voxel.rho as f64
                            * voxel.ellipsoid.to_ellipsoid().projected_area(w);
                        let mut vol_filtered = 0.0;
                        while n < 2048.0 {
                            let o = c + (u * rng.range(-1.0, 1.0) + v * rng.range(-1.0, 1.0)) * h;
                            let Some((t0, t1)) = slab(o, w, lo, hi) else {
                                continue;
                            };
                            let blocked = near.iter().any(|t| hits(t, o, w, t0, t1));
                            geo += if blocked { 0.0 } else { 1.0 };
                            vol += (-e.quad(w).max(0.0).sqrt() * (t1 - t0)).exp();
                            vol_filtered += (-filtered * (t1 - t0)).exp();
                            n += 1.0;
                        }
                        err += (geo - vol).abs() / n;
                        err_filtered += (geo - vol_filtered).abs() / n;
                    }
                    err_sum += err / dirs as f64;
                    filtered_sum += err_filtered / dirs as f64;
                    checked += 1;
                }
                if mask != 0 && level < 3 {
                    let mut child = octree.first_child[node] as usize;
                    for o in 0..8u32 {
                        if mask & (1 << o) != 0 {
                            let c = [0, 1, 2].map(|k| 2 * cell[k] + ((o >> k) & 1));
                            stack.push((child, level + 1, c));
                            child += 1;
                        }
                    }
                }
            }
            assert!(checked >= 8, "{name}: {checked} nodes checked");
            let mean = err_sum / checked as f64;
            let before = filtered_sum / checked as f64;
            eprintln!(
                "{name}: {checked} nodes, mean |T_geometry - T| calibrated {mean:.4}, filtered {before:.4}"
            );
            assert!(
                mean < bound,
                "{name}: mean |T_geometry - T_calibrated| {mean}"
            );
            assert!(
                mean < before,
                "{name}: calibrated {mean}, filtered {before}"
            );
        }
    }

    /// Brute force along chains of cells: random segments three cells of a level long (as a
    /// node's chains are) inside the texel, in 16 random directions the calibration did not
    /// use, 1,500 per direction; the fraction that no triangle blocks (all triangles tested)
    /// against the renderer's own trilinear reads of the level (`shadow_table::walk_depth`, trilinear), per
    /// direction, for the texel calibrated against chains, per cell, and filtered.
    #[test]
    fn chain_calibrated_levels_transmit_like_their_triangles_along_chains() {
        use crate::render::medium::RenderTexel;
        use crate::texel::Texel;
        for (name, cyclic) in [("lawn.obj", true), ("bush.obj", false)] {
            let leaves = crate::voxelize::fixture_leaves(name, 32, cyclic);
            let options = crate::filter::BuildOptions {
                calibrate: false,
                ..Default::default()
            };
            let filtered = crate::filter::build(&leaves, &options).expect("builds");
            let tris = triangles(&filtered);
            // The triangles under a BVH (boxes padded a little: the exact test below decides),
            // so a segment tests the few it may meet, not all of them.
            let boxes: Vec<(glam::Vec3, glam::Vec3)> = tris
                .iter()
                .map(|t| {
                    let pad = DVec3::splat(1e-5);
                    let lo = t[0].min(t[1]).min(t[2]) - pad;
                    let hi = t[0].max(t[1]).max(t[2]) + pad;
                    (lo.as_vec3(), hi.as_vec3())
                })
                .collect();
            let bvh = crate::render::bvh::Bvh::build(&boxes);
            let mut chains = filtered.clone();
            chains.extinction = calibrate_with(&filtered, true).0;
            let mut cells = filtered.clone();
            cells.extinction = calibrate_with(&filtered, false).0;
            let media = [chains, cells, filtered].map(|octree| {
                RenderTexel::from_texel(&Texel {
                    octree,
                    phong: Default::default(),
                })
            });
            let mut rng = Rng::new(11);
            let mut totals = [0.0f64; 2];
            for level in [2usize, 3, 4] {
                let len = 3.0 / (1u64 << level) as f64;
                let mut err = [0.0f64; 3];
                let dirs = 16;
                for _ in 0..dirs {
                    let w = rng.unit_vector();
                    let (mut geo, mut model, mut n) = (0.0, [0.0f64; 3], 0usize);
                    while n < 1500 {
                        let a = DVec3::new(rng.next_f64(), rng.next_f64(), rng.next_f64());
                        let b = a + w * len;
                        if b.cmplt(DVec3::ZERO).any() || b.cmpgt(DVec3::ONE).any() {
                            continue;
                        }
                        let mut blocked = false;
                        bvh.walk(
                            a.as_vec3(),
                            w.as_vec3(),
                            (len * 1.001) as f32,
                            |i, limit| {
                                blocked = hits(&tris[i as usize], a, w, 0.0, len);
                                (!blocked).then_some(limit)
                            },
                        );
                        geo += if blocked { 0.0 } else { 1.0 };
                        for (m, medium) in model.iter_mut().zip(&media) {
                            let depth = crate::render::shadow_table::walk_depth(
                                medium,
                                a,
                                w,
                                len,
                                level as f64,
                                crate::render::medium::Lookup::Trilinear,
                            );
                            *m += (-depth).exp();
                        }
                        n += 1;
                    }
                    for (e, m) in err.iter_mut().zip(model) {
                        *e += (geo - m).abs() / n as f64 / dirs as f64;
                    }
                }
                eprintln!(
                    "{name} level {level}: mean |T_triangles - T| chains {:.4}, cells {:.4}, filtered {:.4}",
                    err[0], err[1], err[2]
                );
                // Not worse than each cell on its own beyond the geometry's sampling noise (the
                // mean of 24,000 lines' 0-or-1 has a standard deviation under 0.0033), and better
                // than the filtered medium.
                assert!(
                    err[0] < err[1] + 0.0033 && err[0] < err[2],
                    "{name} level {level}: chains, cells, filtered {err:?}"
                );
                totals[0] += err[0];
                totals[1] += err[1];
            }
            // The bush's leaves, small and clustered, are where a cell's neighbours matter:
            // there the chains must take most of the per-cell error away (measured: 0.046
            // against 0.095 over the three levels).
            if name == "bush.obj" {
                assert!(totals[0] < 0.6 * totals[1], "{name}: {totals:?}");
            }
        }
    }
}
