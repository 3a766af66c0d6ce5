//! Light-depth tables: texture-space deep shadow maps of a tiled texel.
//!
//! On an affine shell every tile holds the same texel and a directional light has one
//! texture-space direction `w`, so the optical depth a shadow ray walks from a point to the
//! slab's face toward the light (`w = 1` for a light above) depends only on where the point
//! lies in its tile and on the walk's level: the same integral, tile after tile. A table per
//! level holds it at the level's cell centres and on the slab's two faces (walked once, by the
//! same walk as a shadow ray), and a shadow ray that would leave its shell through that face
//! reads it by trilinear interpolation instead of walking the rest of its way (Lokovic and
//! Veach's deep shadow maps, 2000, in the texel's own space, where the tiling makes one map
//! serve every tile).
//!
//! The tables are walked before the render, in parallel (cell by cell, collected in order: the
//! same bytes at any thread count), and only for levels whose cell count is within the
//! render's budget (`max_level`): a level of `8^L` cells is worth walking only if many more
//! shadow rays read it.

use crate::math::floor;
use crate::render::medium::Lookup;
use crate::render::medium::{Finders, RenderTexel, Step};
use crate::render::medium::{step_extinction, walk_as};
use glam::DVec3;
use rayon::prelude::*;

/// The finest level a table is ever built for (`128^2 x 130` nodes, 8.5 MB).
pub const MAX_TABLE_LEVEL: u32 = 7;

/// A light direction whose texture-space slope is under this never gets a table: its walks to
/// the slab's face would cross hundreds of tiles each.
const MIN_SLOPE: f64 = 0.05;

/// The optical depth toward one light from every point of one texel's tile, level by level.
#[derive(Debug)]
pub struct DepthTable {
    /// Unit texture-space direction toward the light.
    pub w: DVec3,
    /// `rho sigma(w)` of the root (levels at or above the tile: the medium is uniform there).
    root: f64,
    /// Levels `1..=max_level` (index `L - 1`): the depth from each node (`build`).
    levels: Vec<Vec<f32>>,
}

impl DepthTable {
    /// A table of `texel` toward texture direction `w` (unit) with levels up to `max_level`,
    /// or `None` where `w` is too flat to the slab.
    pub fn new(texel: &RenderTexel, w: DVec3, max_level: u32) -> Option<Self> {
        if w.z.abs() < MIN_SLOPE || !w.is_finite() {
            return None;
        }
        let max_level = max_level.min(texel.depth).min(MAX_TABLE_LEVEL);
        let levels = (1..=max_level)
            .map(|level| build(texel, w, level))
            .collect();
        Some(DepthTable {
            w,
            root: texel.nodes[0].extinction(w),
            levels,
        })
    }

    /// `∫ rho sigma(w) dl` (texture length, before the scene's `tau`) from texture point `p`
    /// to the slab's face along `w`, at the walk's fractional level `lambda` (clamped to the
    /// texel's levels as the walk clamps it), or `None` if `lambda` needs a level above the
    /// table's finest.
    pub fn depth(&self, texel: &RenderTexel, p: DVec3, lambda: f64) -> Option<f64> {
        let lambda = lambda.clamp(0.0, texel.depth as f64);
        let lc = crate::math::ceil(lambda) as u32;
        if lc as usize > self.levels.len() {
            return None;
        }
        let lf = floor(lambda) as u32;
        let w_fine = lambda - lf as f64;
        let at = |level: u32| -> f64 {
            if level == 0 {
                self.root * to_face(p, self.w)
            } else {
                self.lookup(level, p)
            }
        };
        Some(if lc == lf || w_fine <= 0.0 {
            at(lf)
        } else {
            (1.0 - w_fine) * at(lf) + w_fine * at(lc)
        })
    }

    /// Trilinear interpolation of `level`'s table at `p`: cell centres wrap with the tiles in
    /// `s` and `t`; along `w` the planes are the slab's two faces and the centres between.
    fn lookup(&self, level: u32, p: DVec3) -> f64 {
        let table = &self.levels[level as usize - 1];
        let n = 1i64 << level;
        let qx = (p.x - floor(p.x)) * n as f64 - 0.5;
        let qy = (p.y - floor(p.y)) * n as f64 - 0.5;
        let (ix, iy) = (floor(qx), floor(qy));
        let (fx, fy) = (qx - ix, qy - iy);
        let (ix, iy) = (ix as i64, iy as i64);
        let xs = [ix & (n - 1), (ix + 1) & (n - 1)];
        let ys = [iy & (n - 1), (iy + 1) & (n - 1)];
        let (kz, fz) = plane_of(p.z, n);
        let mut sum = 0.0;
        for (z, wz) in [(kz, 1.0 - fz), (kz + 1, fz)] {
            if wz <= 0.0 {
                continue;
            }
            let mut layer = 0.0;
            for (y, wy) in ys.iter().zip([1.0 - fy, fy]) {
                let row = &table[(n * (y + n * z)) as usize..][..n as usize];
                layer += wy
                    * ((1.0 - fx) * row[xs[0] as usize] as f64 + fx * row[xs[1] as usize] as f64);
            }
            sum += wz * layer;
        }
        sum
    }
}

/// The planes of a level of `n` cells along `w`: the slab's floor (plane 0), the cell centres
/// (planes `1..=n`), its top (plane `n + 1`), at these heights.
fn plane_height(k: i64, n: i64) -> f64 {
    if k == 0 {
        0.0
    } else if k > n {
        1.0
    } else {
        (k as f64 - 0.5) / n as f64
    }
}

/// The plane `k` at or below height `z` and the fraction of the way to plane `k + 1`.
fn plane_of(z: f64, n: i64) -> (i64, f64) {
    let t = (z * n as f64).clamp(0.0, n as f64);
    if t < 0.5 {
        (0, t / 0.5)
    } else if t >= n as f64 - 0.5 {
        (n, ((t - (n as f64 - 0.5)) / 0.5).min(1.0))
    } else {
        let u = t - 0.5;
        let k = floor(u);
        (k as i64 + 1, u - k)
    }
}

/// Texture length from `p` to the slab's face along `w`.
fn to_face(p: DVec3, w: DVec3) -> f64 {
    let face = if w.z > 0.0 { 1.0 } else { 0.0 };
    ((face - p.z) / w.z).max(0.0)
}

/// The depth toward `w` from each node of `level` (cell centres across, `plane_height` up;
/// index `x + n (y + n k)`), walked in parallel.
fn build(texel: &RenderTexel, w: DVec3, level: u32) -> Vec<f32> {
    let n = 1usize << level;
    (0..n * n * (n + 2))
        .into_par_iter()
        .map(|i| {
            let (x, y, k) = (i % n, (i / n) % n, i / (n * n));
            let c = DVec3::new(
                (x as f64 + 0.5) / n as f64,
                (y as f64 + 0.5) / n as f64,
                plane_height(k as i64, n as i64),
            );
            walk_depth(texel, c, w, to_face(c, w), level as f64, Lookup::Nearest) as f32
        })
        .collect()
}

/// What a shadow ray's walk integrates from texture point `a` along unit `w` for texture
/// length `len` at level `lambda`: `∫ rho sigma(w) dl`, the medium read once per step as
/// `lookup` reads it (at the step's middle for the interpolated lookups).
pub fn walk_depth(
    texel: &RenderTexel,
    a: DVec3,
    w: DVec3,
    len: f64,
    lambda: f64,
    lookup: Lookup,
) -> f64 {
    if len <= 0.0 {
        return 0.0;
    }
    let b = a + w * len;
    let mut depth = 0.0;
    // The interpolated reads' descents (none for `nearest`: the tables walk millions of these).
    let mut finders = (lookup != Lookup::Nearest).then(Finders::new);
    walk_as(
        texel,
        lookup,
        a,
        b,
        |_| lambda,
        |s: &Step| {
            depth +=
                step_extinction(texel, lookup, s, a, b, w, finders.as_mut()) * (s.f1 - s.f0) * len;
            true
        },
    );
    depth
}

/// The finest table level a render of `samples` pixel samples builds for `tables` tables: a
/// level's `8^L` cells at most a quarter of the samples over all tables, so that walking the
/// tables costs a fraction of the shadow rays they replace.
pub fn max_level(samples: u64, tables: usize) -> u32 {
    let budget = samples / 4 / tables.max(1) as u64;
    let mut level = 0;
    while level < MAX_TABLE_LEVEL && 8u64.pow(level + 1) <= budget {
        level += 1;
    }
    level
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::medium::tests::lawn;

    #[test]
    fn a_table_holds_the_shadow_walk_at_its_cell_centres_in_every_tile() {
        // At a cell centre of any tile (the same place shifted by whole tiles) the table reads
        // the walk from there to the slab's top, at integer and blended levels, and at the
        // root the uniform medium's exact depth.
        let texel = lawn();
        let w = DVec3::new(0.3, -0.5, 0.8).normalize();
        let table = DepthTable::new(&texel, w, 4).expect("steep enough");
        for level in 1..=4u32 {
            let n = 1u32 << level;
            for (i, j, k) in [
                (0, 0, 0),
                (1, n - 1, 2),
                (n - 1, 3 % n, n - 1),
                (n / 2, 1, 0),
            ] {
                let c = (DVec3::new(i as f64, j as f64, k as f64) + 0.5) / n as f64;
                let walked = walk_depth(
                    &texel,
                    c,
                    w,
                    (1.0 - c.z) / w.z,
                    level as f64,
                    Lookup::Nearest,
                );
                for shift in [DVec3::ZERO, DVec3::new(7.0, -3.0, 0.0)] {
                    let got = table.depth(&texel, c + shift, level as f64).unwrap();
                    assert!(
                        (got - walked).abs() <= 1e-5 * walked.max(1.0),
                        "level {level} cell {i},{j},{k} shift {shift}: table {got} walk {walked}"
                    );
                }
            }
        }
        let p = DVec3::new(2.3, 0.7, 0.25);
        let root = table.depth(&texel, p, 0.0).unwrap();
        let exact = texel.nodes[0].extinction(w) * 0.75 / w.z;
        assert!((root - exact).abs() < 1e-12 * exact.max(1.0));
        // A blended level is the blend of its two levels' tables, as the walk blends them.
        let c = DVec3::new(0.5, 0.5, 0.5) / 4.0 + DVec3::new(0.25, 0.0, 0.5);
        let blended = table.depth(&texel, c, 2.25).unwrap();
        let parts = 0.75 * table.depth(&texel, c, 2.0).unwrap()
            + 0.25 * table.depth(&texel, c, 3.0).unwrap();
        assert!((blended - parts).abs() < 1e-12);
        assert!(
            table.depth(&texel, c, 4.5).is_none(),
            "level 5 is past the table"
        );
    }

    #[test]
    fn between_nodes_the_table_is_the_trilinear_blend_of_the_nodes_walks() {
        // At random points (every tile, the half-cells at both slab faces included) the table
        // reads the textbook trilinear interpolation of the walks from the 8 surrounding nodes:
        // cell centres wrapped along s and t; along w the floor, the centres and the top.
        let texel = lawn();
        let w = DVec3::new(-0.4, 0.2, 0.9).normalize();
        let table = DepthTable::new(&texel, w, 3).expect("steep enough");
        let mut rng = crate::math::Rng::new(11);
        let n = 8.0;
        // Heights of the nodes along w: the floor, the 8 centres, the top.
        let heights: Vec<f64> = std::iter::once(0.0)
            .chain((0..8).map(|k| (k as f64 + 0.5) / n))
            .chain(std::iter::once(1.0))
            .collect();
        let walked = |x: f64, y: f64, z: f64| -> f64 {
            let c = DVec3::new((x.rem_euclid(n) + 0.5) / n, (y.rem_euclid(n) + 0.5) / n, z);
            walk_depth(&texel, c, w, (1.0 - c.z) / w.z, 3.0, Lookup::Nearest)
        };
        for _ in 0..300 {
            let p = DVec3::new(rng.range(-3.0, 3.0), rng.range(-3.0, 3.0), rng.next_f64());
            let got = table.depth(&texel, p, 3.0).unwrap();
            let q = DVec3::new(p.x.rem_euclid(1.0), p.y.rem_euclid(1.0), p.z) * n - 0.5;
            let (i, f) = (q.floor(), q - q.floor());
            let k = heights.windows(2).position(|h| p.z <= h[1]).unwrap();
            let fz = (p.z - heights[k]) / (heights[k + 1] - heights[k]);
            let mut want = 0.0;
            for c in 0..8 {
                let (dx, dy, dz) = ((c & 1) as f64, ((c >> 1) & 1) as f64, (c >> 2) & 1);
                let weight = (dx * f.x + (1.0 - dx) * (1.0 - f.x))
                    * (dy * f.y + (1.0 - dy) * (1.0 - f.y))
                    * if dz == 1 { fz } else { 1.0 - fz };
                want += weight * walked(i.x + dx, i.y + dy, heights[k + dz]);
            }
            assert!(
                (got - want).abs() <= 1e-5 * want.max(1.0),
                "{p}: table {got}, trilinear walks {want}"
            );
        }
    }

    #[test]
    fn in_a_uniform_medium_the_table_is_exact_everywhere() {
        // One terminal root: the same medium at every level, so the depth to the top is
        // `rho sigma(w) (1 - z) / w_z`, linear along w and constant across, which the
        // interpolation (faces included) reproduces at every point, level and direction.
        let mut texel = lawn();
        texel.topo = vec![texel.topo[0]];
        texel.topo[0].mask = 0;
        texel.nodes.truncate(1);
        let mut rng = crate::math::Rng::new(5);
        for w in [
            DVec3::new(0.2, 0.1, 1.0),
            DVec3::new(-0.7, 0.4, 0.3),
            DVec3::new(0.3, 0.3, -0.8),
        ] {
            let w = w.normalize();
            let table = DepthTable::new(&texel, w, 4).expect("steep enough");
            let sigma = texel.nodes[0].extinction(w);
            for _ in 0..100 {
                let p = DVec3::new(rng.range(-5.0, 5.0), rng.range(-5.0, 5.0), rng.next_f64());
                let exact = sigma * to_face(p, w);
                for lambda in [0.0, 1.0, 2.6, 4.0] {
                    let got = table.depth(&texel, p, lambda).unwrap();
                    assert!(
                        (got - exact).abs() <= 1e-5 * exact.max(1.0),
                        "w {w} level {lambda} at {p}: {got} vs {exact}"
                    );
                }
            }
        }
    }

    #[test]
    fn the_table_budget_is_a_quarter_of_the_samples() {
        assert_eq!(max_level(444 * 444, 1), 5); // 8^5 = 32768 <= 49284
        assert_eq!(max_level(160 * 160, 1), 4);
        assert_eq!(max_level(160 * 160, 3), 3);
        assert_eq!(max_level(1, 1), 0);
        assert_eq!(max_level(u64::MAX, 1), MAX_TABLE_LEVEL);
    }
}
