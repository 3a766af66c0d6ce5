//! The texel as a medium for the tracer: the octree in a layout for the walk, and the one
//! question the integrator asks of it (as in pbrt's media) — the constant segments along a
//! straight texture-space path, each at the octree level whose voxel matches the cone's
//! footprint there, blended between the two nearest levels.
//!
//! Texture space is the texel's reference volume repeated with period 1 in `s` and `t` (tiles);
//! `w` in [0, 1] is height. Octree cell `(x, y, z)` of level `m` covers
//! `[x, x + 1] / 2^m` in `s`, `y` in `t`, `z` in `w` (of its tile).

use crate::format::vtex::Texel;
use crate::math::Sym3;
use crate::render::shading::PhongParams;
use crate::voxelize::SourceTriangle;
use glam::DVec3;
use rayon::prelude::*;
use std::f64::consts::PI;

/// Where an octree node's children are: the descent reads only these, so they are kept apart
/// from the nodes' contents (8 bytes a node: the walk's cache misses are on these).
#[derive(Debug, Clone, Copy)]
pub struct Topo {
    pub first_child: u32,
    pub mask: u8,
}

/// One octree node's contents, ready for the walk (one cache line: `rho` and `sggx`, all that
/// extinction reads, share it).
#[derive(Debug, Clone, Copy)]
#[repr(C, align(64))]
pub struct RNode {
    pub rho: f32,
    /// The normalised SGGX matrix `S` (upper triangle `xx yy zz xy xz yz`): `sigma(w) = pi sqrt(w^T S w)`.
    pub sggx: [f32; 6],
    /// The node's own shape for shading, in the form its filter rule averages: the normalised
    /// SGGX matrix of its ellipsoid (the `sggx` rules; not the calibrated extinction), or the
    /// normalised `Q^-1 = R L^2 R^T` (the paper's rule). See `RenderTexel::shape_is_sggx`.
    pub shape: [f32; 6],
    pub albedo: [f32; 3],
}

const _: () = assert!(std::mem::size_of::<RNode>() == 64);

impl RNode {
    /// `rho sigma(w)` along unit `w` (texture space), before the scene's `tau`.
    #[inline]
    pub fn extinction(&self, w: DVec3) -> f64 {
        let s = &self.sggx;
        let q = s[0] as f64 * w.x * w.x
            + s[1] as f64 * w.y * w.y
            + s[2] as f64 * w.z * w.z
            + 2.0 * (s[3] as f64 * w.x * w.y + s[4] as f64 * w.x * w.z + s[5] as f64 * w.y * w.z);
        self.rho as f64 * PI * q.max(0.0).sqrt()
    }

    pub fn shape(&self) -> Sym3 {
        Sym3(self.shape.map(|x| x as f64))
    }
}

/// A texel loaded for rendering.
#[derive(Debug, Clone)]
pub struct RenderTexel {
    pub topo: Vec<Topo>,
    pub nodes: Vec<RNode>,
    /// `log2 N`: the leaf level.
    pub depth: u32,
    pub phong: PhongParams,
    pub source: Vec<SourceTriangle>,
    /// Whether `RNode::shape` holds SGGX matrices (blended as the `sggx` rules filter: the
    /// mean of `S`, whose adjugate is the blend's `Q^-1`) rather than `Q^-1` (the paper's rule,
    /// blended as it filters: the mean of `Q^-1`).
    pub shape_is_sggx: bool,
}

/// One constant segment of the walk: fractions `f0..f1` of the path, and the nodes of the
/// coarse (`floor`) and fine (`ceil`) levels with the fine level's weight. `None` is empty space.
#[derive(Debug, Clone, Copy)]
pub struct Step {
    pub f0: f64,
    pub f1: f64,
    pub coarse: Option<u32>,
    pub fine: Option<u32>,
    pub w_fine: f64,
    /// The fine (`ceil`) level wanted at the step's start.
    pub level: u32,
}

impl RenderTexel {
    pub fn from_texel(texel: &Texel) -> RenderTexel {
        let t = &texel.octree;
        let shape_is_sggx = t.rule != crate::octree::FilterRule::Neyret;
        // Node by node in parallel (each on its own, collected in order: the same bytes at any
        // thread count); a calibrated node's `E` found by binary search.
        let nodes = t
            .nodes
            .par_iter()
            .enumerate()
            .map(|(i, v)| {
                let e = v.ellipsoid.to_ellipsoid();
                // The calibrated extinction, or the filtered one with its occlusion factor.
                let (rho, sggx) = t.extinction_given(i, &e);
                RNode {
                    rho: rho as f32,
                    sggx: sggx.0.map(|x| x as f32),
                    shape: if shape_is_sggx { e.sggx() } else { e.q_inv() }
                        .0
                        .map(|x| x as f32),
                    albedo: v.albedo,
                }
            })
            .collect();
        let topo = (t.first_child.iter().zip(&t.masks))
            .map(|(&first_child, &mask)| Topo { first_child, mask })
            .collect();
        RenderTexel {
            topo,
            nodes,
            depth: t.resolution.trailing_zeros(),
            phong: PhongParams {
                kd: texel.phong.kd as f64,
                ks: texel.phong.ks as f64,
                shininess: texel.phong.shininess as f64,
            },
            source: t.source.clone(),
            shape_is_sggx,
        }
    }

    /// Walk the straight path `a -> b` (texture space). `level(f)` gives the wanted fractional
    /// level at fraction `f` of the path (clamped to `[0, depth]` here). `visit` returns `false`
    /// to stop. Returns the number of cells visited.
    pub fn walk(
        &self,
        a: DVec3,
        b: DVec3,
        level: impl Fn(f64) -> f64,
        mut visit: impl FnMut(&Step) -> bool,
    ) -> u64 {
        let dir = b - a;
        // Only the part of the path inside the slab 0 <= w <= 1 holds cells: clip to it (a path
        // that grazes outside would otherwise creep along it in tiny steps).
        let (mut f, f_end) = if dir.z.abs() > 0.0 {
            let (f0, f1) = ((0.0 - a.z) / dir.z, (1.0 - a.z) / dir.z);
            (f0.min(f1).max(0.0), f0.max(f1).min(1.0))
        } else if (0.0..=1.0).contains(&a.z) {
            (0.0, 1.0)
        } else {
            (1.0, 1.0)
        };
        let mut steps = 0u64;
        let depth = self.depth as f64;
        // A step always advances by at least 1e-9 in texture space (a thousandth of a leaf at
        // N = 1024) and 1e-12 of the path: no stalls on cell faces, whatever the path's length.
        let tiny = (1e-9 / dir.length().max(1e-300)).max(1e-12);
        // The nodes of the last descent, level by level, valid down to `known`, with the leaf
        // coordinates they were found for: the next step starts from the deepest ancestor the
        // two cells share (usually a level or two up), not from the root.
        let dmax = self.depth;
        let full = 1u64 << dmax;
        let inv_dir = DVec3::ONE / dir;
        let mut path = [0u32; 16];
        let mut known: u32 = 0;
        let mut last: Option<((i64, i64), u64, u64, u64)> = None;
        // Every step leaves its cell (at the leaf level at worst), except a tiny step off a face
        // it starts on: so a path crosses at most `2 * (|d|_1 N + 3)` steps. More is a bug, and
        // it stops the render with an internal error rather than a quietly cut path.
        let bound = 2.0 * ((dir.x.abs() + dir.y.abs() + dir.z.abs()) * full as f64 + 3.0) + 16.0;
        let max_steps = if bound < u64::MAX as f64 {
            bound as u64
        } else {
            u64::MAX
        };
        while f < f_end {
            assert!(
                steps <= max_steps,
                "octree walk exceeded its bound of {max_steps} steps"
            );
            let probe = (f + tiny).min(f_end);
            let p = a + dir * probe;
            let lambda = level(probe).clamp(0.0, depth);
            let (lf, lc) = (lambda.floor() as u32, lambda.ceil() as u32);
            let w_fine = lambda - lf as f64;
            let tile = (p.x.floor() as i64, p.y.floor() as i64);
            let leaf = |x: f64| ((x * full as f64).max(0.0) as u64).min(full - 1);
            let (x, y, z) = (
                leaf(p.x - tile.0 as f64),
                leaf(p.y - tile.1 as f64),
                leaf(p.z.clamp(0.0, 1.0)),
            );
            let mut m = match last {
                Some((t, lx, ly, lz)) if t == tile => {
                    let diff = (x ^ lx) | (y ^ ly) | (z ^ lz);
                    if diff == 0 {
                        known
                    } else {
                        known.min(dmax - (64 - diff.leading_zeros()))
                    }
                }
                _ => 0,
            };
            last = Some((tile, x, y, z));
            // Descend to the fine level (or a terminal node, or an empty octant).
            let mut empty = false;
            while m < lc {
                let n = &self.topo[path[m as usize] as usize];
                if n.mask == 0 {
                    break;
                }
                let shift = dmax - (m + 1);
                let octant =
                    ((x >> shift) & 1) | (((y >> shift) & 1) << 1) | (((z >> shift) & 1) << 2);
                if n.mask & (1 << octant) == 0 {
                    empty = true;
                    break;
                }
                let before = (n.mask & ((1u8 << octant) - 1)).count_ones();
                path[m as usize + 1] = n.first_child + before;
                m += 1;
            }
            known = m;
            // The cell the step covers: at the level the descent reached (one below the last
            // node when the octant there is empty).
            let reached = if empty { m + 1 } else { m };
            let shift = dmax - reached;
            let idx = (
                (x >> shift) as u32,
                (y >> shift) as u32,
                (z >> shift) as u32,
            );
            let size = 1.0 / (1u64 << reached) as f64;
            let lo = DVec3::new(
                tile.0 as f64 + idx.0 as f64 * size,
                tile.1 as f64 + idx.1 as f64 * size,
                idx.2 as f64 * size,
            );
            let hi = lo + DVec3::splat(size);
            // The cell's exit: the nearest face ahead of the probe. A face at or behind the probe
            // is a rounding artefact (the probe lies on it, moving along it by a negligible
            // amount): it is not the way out, and taking it would creep in tiny steps.
            let mut exit = 1.0f64;
            for k in 0..3 {
                let e = if dir[k] > 0.0 {
                    (hi[k] - a[k]) * inv_dir[k]
                } else if dir[k] < 0.0 {
                    (lo[k] - a[k]) * inv_dir[k]
                } else {
                    continue;
                };
                if e > probe {
                    exit = exit.min(e);
                }
            }
            let next = exit.max(f + tiny).min(f_end);
            steps += 1;
            // Coarse: the node at `lf`, or the terminal node that stands for it; fine: the node
            // found, unless the octant was empty.
            let coarse = if lf <= known {
                Some(path[lf as usize])
            } else if empty {
                None
            } else {
                Some(path[known as usize])
            };
            let fine = (!empty).then_some(path[known as usize]);
            if coarse.is_some() || fine.is_some() {
                let step = Step {
                    f0: f,
                    f1: next,
                    coarse,
                    fine,
                    w_fine,
                    level: lc,
                };
                if !visit(&step) {
                    return steps;
                }
            }
            f = next;
        }
        steps
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::format::vtex::Phong;
    use crate::octree::{BuildOptions, bake};
    use crate::voxelize::VoxelizeOptions;
    use std::path::Path;

    fn lawn() -> RenderTexel {
        lawn_with_octree().0
    }

    fn lawn_with_octree() -> (RenderTexel, crate::octree::Octree) {
        let mesh = crate::mesh::load(
            &Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/samples/lawn.obj"),
        )
        .expect("loads");
        let options = VoxelizeOptions {
            resolution: 32,
            cyclic: true,
            bounds: Some((DVec3::ZERO, DVec3::ONE)),
            ..Default::default()
        };
        let (octree, _) = bake(&mesh, &options, &BuildOptions::default()).expect("bakes");
        let texel = Texel {
            octree,
            phong: Phong::default(),
        };
        (RenderTexel::from_texel(&texel), texel.octree)
    }

    /// Regression: a path lying on a tile's side (x = 12 exactly) that drifts off it by a
    /// rounding error (dx = -2e-15) crept along the side in tiny steps until a silent step cap
    /// cut it (velvet on the torus, fig. 7). It must cross its cells and reach its end.
    #[test]
    fn a_path_along_a_cell_face_is_walked_to_its_end_in_few_steps() {
        let texel = lawn();
        let a = DVec3::new(12.0, 5.353064210880273, 1.0);
        let b = DVec3::new(11.999999999999998, 5.220151750040786, 0.0);
        let steps = texel.walk(a, b, |_| 5.0, |_| true);
        let cells = ((b - a).abs().element_sum() * 32.0).ceil() as u64 + 3;
        assert!(steps <= 2 * cells, "{steps} steps for {cells} cells");
        // Paths that start or run outside the slab 0 <= w <= 1 walk only its inside.
        let steps = texel.walk(
            DVec3::new(0.3, 0.3, 1.5),
            DVec3::new(0.6, 0.3, 1.2),
            |_| 5.0,
            |_| true,
        );
        assert_eq!(steps, 0);
    }

    #[test]
    fn walk_covers_the_path_without_gaps_and_integrates_like_point_sampling() {
        // Optical depth along random paths at the leaf level, by the walk and by dense point
        // lookups of the leaf under each sample: they agree to the sampling error.
        let texel = lawn();
        let mut rng = crate::math::Rng::new(71);
        for _ in 0..50 {
            let a = DVec3::new(
                rng.range(-2.0, 3.0),
                rng.range(-2.0, 3.0),
                rng.range(0.0, 1.0),
            );
            let b = DVec3::new(
                rng.range(-2.0, 3.0),
                rng.range(-2.0, 3.0),
                rng.range(0.0, 1.0),
            );
            let w = (b - a).normalize();
            let len = (b - a).length();
            let mut covered = 0.0;
            let mut depth_walk = 0.0;
            let mut last = 0.0;
            texel.walk(
                a,
                b,
                |_| 5.0,
                |s| {
                    assert!(s.f0 >= last - 1e-12, "steps go forward");
                    last = s.f1;
                    covered += s.f1 - s.f0;
                    if let Some(n) = s.fine {
                        depth_walk += texel.nodes[n as usize].extinction(w) * (s.f1 - s.f0) * len;
                    }
                    true
                },
            );
            let samples = 20000;
            let mut depth_points = 0.0;
            for k in 0..samples {
                let f = (k as f64 + 0.5) / samples as f64;
                let mut hit = None;
                texel.walk(
                    a + (b - a) * f,
                    a + (b - a) * f + w * 1e-9,
                    |_| 5.0,
                    |s| {
                        hit = s.fine;
                        false
                    },
                );
                if let Some(n) = hit {
                    depth_points += texel.nodes[n as usize].extinction(w) * len / samples as f64;
                }
            }
            assert!(covered <= 1.0 + 1e-9);
            assert!(
                (depth_walk - depth_points).abs() <= 0.02 * depth_points.max(1.0),
                "{depth_walk} vs {depth_points}"
            );
        }
    }

    #[test]
    fn root_extinction_is_the_mean_over_the_leaf_cells() {
        // Filtering conserves the direction-mean extinction `rho mean_w sigma(w)`: its mean over
        // the leaf nodes the walk finds at the centre of every leaf cell equals the root's.
        // (Leaves have occlusion factor 1, so the walk's leaf densities are the stored ones.)
        let (texel, octree) = lawn_with_octree();
        let extinction = |n: &RNode| {
            let s = Sym3(n.sggx.map(|v| v as f64));
            n.rho as f64 * std::f64::consts::PI * s.sphere_mean_sqrt()
        };
        let r = &octree.nodes[0];
        let root = r.rho as f64 * r.ellipsoid.to_ellipsoid().mean_projected_area();
        let mut sum = 0.0;
        let n = 32;
        for z in 0..n {
            for y in 0..n {
                for x in 0..n {
                    let p = DVec3::new(
                        (x as f64 + 0.5) / n as f64,
                        (y as f64 + 0.5) / n as f64,
                        (z as f64 + 0.5) / n as f64,
                    );
                    texel.walk(
                        p,
                        p + DVec3::X * 1e-9,
                        |_| 5.0,
                        |s| {
                            if let Some(f) = s.fine {
                                sum += extinction(&texel.nodes[f as usize]);
                            }
                            false
                        },
                    );
                }
            }
        }
        let mean = sum / (n * n * n) as f64;
        assert!((mean - root).abs() < 1e-4 * root, "{mean} vs {root}");
    }
}
