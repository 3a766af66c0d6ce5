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
//! Source triangles are opaque here (alpha is not stored with them), so texels that alpha cut
//! (`Leaves::alpha_cut`) are not calibrated at all (`octree::build` skips them). Solid texels (their inside has no triangles) and nodes that too few rays hit are left
//! uncalibrated (the renderer falls back to `k rho sigma(w)`).
//!
//! Deterministic: ray offsets come from a hash of (direction, ray), nodes are independent,
//! and the work is split by rayon over nodes, so the result does not depend on the thread count.

use crate::math::Sym3;
use crate::octree::{Octree, hemisphere_directions};
use glam::DVec3;
use rayon::prelude::*;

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
/// per unit length of the reference volume), and the fit per level.
pub fn calibrate(octree: &Octree) -> (Vec<(u32, [f32; 6])>, Vec<LevelFit>) {
    let mut out = Vec::new();
    let depth = octree.levels() - 1;
    if octree.source.is_empty() || octree.solid || depth == 0 {
        return (out, Vec::new());
    }
    let tris = triangles(octree);
    let (coarse_rays, fine_rays) = (RaySet::new(RAYS), RaySet::new(RAYS_FINE));
    let per_level = cells(octree, &tris, |level, node, lo, hi, list| {
        let rays = if level + 2 >= depth {
            &fine_rays
        } else {
            &coarse_rays
        };
        calibrate_node(octree, node, lo, hi, &tris, list, rays)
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

/// Every internal node with children, level by level above the leaves, with its cell
/// `[lo, hi]` and the triangles of `tris` that overlap it: `per_node(level, node, lo, hi,
/// list)` in parallel over each level's nodes, its `Some` results kept by increasing node.
pub fn cells<R: Send>(
    octree: &Octree,
    tris: &[[DVec3; 3]],
    per_node: impl Fn(usize, usize, DVec3, DVec3, &[u32]) -> Option<R> + Sync,
) -> Vec<Vec<(u32, R)>> {
    let depth = octree.levels() - 1;
    // Breadth first: (node, cell coordinates at its level, triangles overlapping the cell).
    let mut frontier: Vec<Frontier> = vec![(0, [0, 0, 0], (0..tris.len() as u32).collect())];
    let mut out = Vec::new();
    for level in 0..depth {
        let h = 1.0 / (1u64 << level) as f64;
        let results: Vec<(Option<R>, Vec<Frontier>)> = frontier
            .par_iter()
            .map(|(node, cell, list)| {
                let lo = DVec3::new(cell[0] as f64, cell[1] as f64, cell[2] as f64) * h;
                let hi = lo + DVec3::splat(h);
                let r = if octree.masks[*node] != 0 {
                    per_node(level, *node, lo, hi, list)
                } else {
                    None
                };
                // The last level's children are leaves, which nothing visits.
                let kids = if level + 1 < depth {
                    children(octree, *node, *cell, lo, h, tris, list)
                } else {
                    Vec::new()
                };
                (r, kids)
            })
            .collect();
        let mut kept = Vec::new();
        let mut next = Vec::new();
        for ((node, _, _), (r, kids)) in frontier.iter().zip(results) {
            if let Some(r) = r {
                kept.push((*node as u32, r));
            }
            next.extend(kids);
        }
        out.push(kept);
        frontier = next;
    }
    out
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
    /// Effective extinction times the cell's side, by the number of rays through.
    table: Vec<f64>,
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
                let mut chords = Vec::new();
                for i in 0..side {
                    for j in 0..side {
                        let (ju, jv) = jitter(d as u64, (i * side + j) as u64);
                        let a = ((i as f64 + ju) / side as f64 * 2.0 - 1.0) * ru;
                        let b = ((j as f64 + jv) / side as f64 * 2.0 - 1.0) * rv;
                        let o = u * a + v * b;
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
                Direction {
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
    let cell_of = |x: f64, r: f64| ((x / r + 1.0) / 2.0 * side as f64).floor();
    for (d, dir) in rays.dirs.iter().enumerate() {
        blocked.fill(false);
        // Triangle by triangle, only the rays of the grid cells its shadow's bounding box
        // covers, and only those not blocked yet.
        for &k in list {
            let t = &tris[k as usize];
            // The triangle in the cell's unit frame.
            let q = t.map(|p| (p - center) / h);
            let pa = q.map(|p| p.dot(dir.u));
            let pb = q.map(|p| p.dot(dir.v));
            let span = |p: [f64; 3], r: f64| {
                let lo = cell_of(p[0].min(p[1]).min(p[2]), r).max(0.0);
                let hi = cell_of(p[0].max(p[1]).max(p[2]), r).min(side as f64 - 1.0);
                (lo <= hi).then_some((lo as usize, hi as usize))
            };
            let (Some((i0, i1)), Some((j0, j1))) = (span(pa, dir.ru), span(pb, dir.rv)) else {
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

/// `(E, residual, filtered error)` of one node, or `None` where too few rays are blocked.
fn calibrate_node(
    octree: &Octree,
    node: usize,
    lo: DVec3,
    hi: DVec3,
    tris: &[[DVec3; 3]],
    list: &[u32],
    rays: &RaySet,
) -> Option<([f32; 6], f64, f64)> {
    if list.is_empty() {
        return None;
    }
    let (measured, hits_total) = measure(rays, lo, hi, tris, list);
    if hits_total < MIN_HITS {
        return None;
    }
    let dirs = &rays.ws;
    let e = fit(dirs, &measured)?;
    let voxel = &octree.nodes[node];
    let k = octree.occlusion.get(node).copied().unwrap_or(1.0) as f64;
    let ellipsoid = voxel.ellipsoid.to_ellipsoid();
    let (mut res, mut filt, mut total) = (0.0, 0.0, 0.0);
    for (d, &w) in dirs.iter().enumerate() {
        let got = e.quad(w).max(0.0).sqrt();
        let filtered = k * voxel.rho as f64 * ellipsoid.projected_area(w);
        res += (got - measured[d]).abs();
        filt += (filtered - measured[d]).abs();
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
    let n = chords.len();
    if n == 0 || through >= n {
        return 0.0;
    }
    let target = (through as f64).max(0.5);
    let mut e = 0.0f64;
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
        e -= step;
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

    /// Brute force: the geometry's mean transmittance over 2,048 random rays per direction
    /// (uniform over the cell's shadow) against the calibrated medium's over the same rays,
    /// on the fixture lawn's and bush's internal nodes, in 32 directions that the calibration
    /// did not use.
    #[test]
    fn calibrated_nodes_transmit_like_their_triangles() {
        for (name, cyclic, bound) in [("lawn.obj", true, 0.05), ("bush.obj", false, 0.06)] {
            let leaves = crate::voxelize::fixture_leaves(name, 32, cyclic);
            let octree = crate::octree::build(&leaves, &Default::default()).expect("builds");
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
}
