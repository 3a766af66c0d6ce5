//! The texel as a medium for the tracer: the octree in a layout for the walk, and the one
//! question the integrator asks of it (as in pbrt's media) — the constant segments along a
//! straight texture-space path, each at the octree level whose voxel matches the cone's
//! footprint there, blended between the two nearest levels — and what a sample reads there: the
//! nearest cells (`Taps::nearest`) or a trilinear interpolation of 8 cells per level
//! (`RenderTexel::trilinear`), clamped to the occupied cells or, for `walk_filtered`, reaching
//! half a voxel into empty ones.
//!
//! Texture space is the texel's reference volume repeated with period 1 in `s` and `t` (tiles);
//! `w` in [0, 1] is height. Octree cell `(x, y, z)` of level `m` covers
//! `[x, x + 1] / 2^m` in `s`, `y` in `t`, `z` in `w` (of its tile).

use crate::math::{Sym3, ceil, floor};
use crate::render::shading::PhongParams;
use crate::texel::Texel;
use crate::texel::leaves::SourceTriangle;
use glam::{DVec3, Vec3};
use rayon::prelude::*;
use serde::Deserialize;
use std::f64::consts::PI;

/// Where an octree node's children are: the descent reads only these, so they are kept apart
/// from the nodes' contents (8 bytes a node: the walk's cache misses are on these).
#[derive(Debug, Clone, Copy)]
pub struct Topo {
    pub first_child: u32,
    pub mask: u8,
}

/// Bits set in each byte (a table: the default target has no `popcnt` instruction, and the
/// descent counts a mask's lower octants at every level).
const POPCOUNT: [u8; 256] = {
    let mut t = [0u8; 256];
    let mut i = 0;
    while i < 256 {
        t[i] = (i as u32).count_ones() as u8;
        i += 1;
    }
    t
};

impl Topo {
    /// The child in `octant`, or `None` where it is empty (the node is not terminal).
    #[inline]
    fn child(&self, octant: u64) -> Option<u32> {
        (self.mask & (1 << octant) != 0).then(|| {
            self.first_child + POPCOUNT[(self.mask & ((1u8 << octant) - 1)) as usize] as u32
        })
    }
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

    /// `extinction` in f32 (the precision the node is stored in).
    #[inline]
    pub fn extinction_f32(&self, w: glam::Vec3) -> f32 {
        let s = &self.sggx;
        let q = s[0] * w.x * w.x
            + s[1] * w.y * w.y
            + s[2] * w.z * w.z
            + 2.0 * (s[3] * w.x * w.y + s[4] * w.x * w.z + s[5] * w.y * w.z);
        self.rho * std::f32::consts::PI * q.max(0.0).sqrt()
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
    /// The fine (`ceil`) level wanted at the step's start (0 for the blocks of tiles below).
    pub level: u32,
    /// The texture-space size of the step's fine cell: `2^-level`, or for a footprint wider
    /// than a tile the side of the block of tiles the step crosses (`2^m` for level `-m`).
    pub voxel: f64,
}

/// The coarsest block of tiles a walk step crosses: `2^MAX_BLOCK_LEVEL` tiles on a side.
const MAX_BLOCK_LEVEL: f64 = 30.0;

/// The fraction of the path `a + dir f` at which it leaves the box `lo..hi`: the nearest face
/// ahead of `probe` (1 if none). A face at or behind the probe is a rounding artefact (the probe
/// lies on it, moving along it by a negligible amount): it is not the way out, and taking it
/// would creep in tiny steps.
#[inline]
fn exit_of(a: DVec3, dir: DVec3, inv_dir: DVec3, lo: DVec3, hi: DVec3, probe: f64) -> f64 {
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
    exit
}

/// "No node" (empty space) among a sample's taps.
pub const NO_NODE: u32 = u32::MAX;

/// The nodes a sample of the medium reads and their weights (summing to 1): the two levels'
/// cells (nearest lookup), or each level's 8 trilinear corners (a node at several corners
/// once).
#[derive(Debug, Clone, Copy)]
pub struct Taps {
    pub len: usize,
    pub node: [u32; 16],
    pub weight: [f64; 16],
}

impl Taps {
    pub const fn new() -> Taps {
        Taps {
            len: 0,
            node: [NO_NODE; 16],
            weight: [0.0; 16],
        }
    }

    /// A step's coarse and fine nodes, weighted by the level blend.
    pub fn nearest(s: &Step) -> Taps {
        let mut t = Taps::new();
        for (n, w) in [(s.coarse, 1.0 - s.w_fine), (s.fine, s.w_fine)] {
            if let Some(n) = n.filter(|_| w > 0.0) {
                t.node[t.len] = n;
                t.weight[t.len] = w;
                t.len += 1;
            }
        }
        t
    }

    pub fn iter(&self) -> impl Iterator<Item = (u32, f64)> + '_ {
        (0..self.len).map(|k| (self.node[k], self.weight[k]))
    }
}

impl Default for Taps {
    fn default() -> Taps {
        Taps::new()
    }
}

/// `octant = x&1 | (y&1)<<1 | (z&1)<<2` of cell `c` at bit `shift`.
#[inline]
fn octant_of(c: [u64; 3], shift: u32) -> u64 {
    ((c[0] >> shift) & 1) | (((c[1] >> shift) & 1) << 1) | (((c[2] >> shift) & 1) << 2)
}

/// The last descent to a cell of one level, kept so that the next one (a neighbouring cell,
/// along a ray) starts from the deepest ancestor the two share instead of the root.
#[derive(Debug, Clone, Copy)]
pub struct Finder {
    cell: [u64; 3],
    /// The level the descent reached (below `level` at a terminal node or an empty octant).
    reached: u32,
    empty: bool,
    valid: bool,
    /// Nodes from the root down, valid to `reached`.
    path: [u32; 17],
    /// The last 8 cells a trilinear sample read (`find_corners`), from cell `corners_of`.
    corners: [u32; 8],
    corners_of: [i64; 3],
    corners_valid: bool,
}

impl Finder {
    const NONE: Finder = Finder {
        cell: [0; 3],
        reached: 0,
        empty: false,
        valid: false,
        path: [0; 17],
        corners: [NO_NODE; 8],
        corners_of: [0; 3],
        corners_valid: false,
    };

    /// Descend to cell `c` of `level` of `texel`: the level reached and whether the octant
    /// below it is empty (`path` holds the nodes).
    #[inline]
    fn find(&mut self, texel: &RenderTexel, level: u32, c: [u64; 3]) -> (u32, bool) {
        let diff = (c[0] ^ self.cell[0]) | (c[1] ^ self.cell[1]) | (c[2] ^ self.cell[2]);
        let mut m = if !self.valid {
            0
        } else if diff == 0 {
            return (self.reached, self.empty);
        } else {
            self.reached.min(level - (64 - diff.leading_zeros()))
        };
        self.cell = c;
        self.valid = true;
        self.empty = false;
        while m < level {
            let t = &texel.topo[self.path[m as usize] as usize];
            if t.mask == 0 {
                break;
            }
            let octant = octant_of(c, level - m - 1);
            let Some(child) = t.child(octant) else {
                self.empty = true;
                break;
            };
            self.path[m as usize + 1] = child;
            m += 1;
        }
        self.reached = m;
        (m, self.empty)
    }
}

/// One `Finder` per level, for the walk of one texel (reset for another texel).
#[derive(Debug, Clone, Copy)]
pub struct Finders(pub [Finder; 17]);

impl Finders {
    pub const fn new() -> Finders {
        Finders([Finder::NONE; 17])
    }

    /// Forget every level's last descent (for another texel or path), as `new` but in place.
    pub fn reset(&mut self) {
        for f in &mut self.0 {
            f.valid = false;
            f.corners_valid = false;
        }
    }
}

impl Default for Finders {
    fn default() -> Finders {
        Finders::new()
    }
}

impl RenderTexel {
    pub fn from_texel(texel: &Texel) -> RenderTexel {
        let t = &texel.octree;
        let shape_is_sggx = t.rule != crate::texel::octree::FilterRule::Neyret;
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

    /// Append to `taps` the 8 cells whose trilinear interpolation gives level `level` at texture
    /// point `p`, each weighted by `scale` times its trilinear weight (cells whose octant is empty
    /// are left out: they weigh zero). Cell centres are the sample points; `s` and `t` wrap with
    /// the tiles, `w` is clamped to the slab (the end cells extend to its faces). A terminal node
    /// above `level` stands for all its cells. An empty cell takes node `own` instead (`NO_NODE`:
    /// it is left out). A node that several corners share is pushed once, with their summed
    /// weight. `finder` keeps the last descent of this level.
    pub fn push_trilinear(
        &self,
        level: u32,
        p: DVec3,
        scale: f64,
        own: u32,
        finder: &mut Finder,
        taps: &mut Taps,
    ) {
        let n = 1i64 << level;
        let q = p * n as f64 - DVec3::splat(0.5);
        let i = DVec3::new(floor(q.x), floor(q.y), floor(q.z));
        let f = q - i;
        let i = (i.x as i64, i.y as i64, i.z as i64);
        let wx = [1.0 - f.x, f.x];
        let wy = [1.0 - f.y, f.y];
        let wz = [1.0 - f.z, f.z];
        // Successive samples along a ray often fall among the same 8 cells.
        if !(finder.corners_valid && finder.corners_of == [i.0, i.1, i.2]) {
            self.find_corners(level, i, finder);
        }
        // A node at several corners (a terminal node above the level, or `own` for empty
        // ones) is one tap with their summed weight: read once.
        let first = taps.len;
        for k in 0..8usize {
            let w = wx[k & 1] * wy[(k >> 1) & 1] * wz[(k >> 2) & 1] * scale;
            let node = match finder.corners[k] {
                NO_NODE => own,
                node => node,
            };
            if w > 0.0 && node != NO_NODE {
                match taps.node[first..taps.len].iter().position(|&n| n == node) {
                    Some(j) => taps.weight[first + j] += w,
                    None => {
                        taps.node[taps.len] = node;
                        taps.weight[taps.len] = w;
                        taps.len += 1;
                    }
                }
            }
        }
    }

    /// The nodes of the 8 cells from cell `i` (of `level`, unwrapped) to `i + (1, 1, 1)` into
    /// `finder.corners` (`NO_NODE` where empty).
    fn find_corners(&self, level: u32, i: (i64, i64, i64), finder: &mut Finder) {
        let n = 1i64 << level;
        // The two cells along each axis, and the deepest level at which they share an ancestor.
        let pair = |lo: u64, hi: u64| -> ([u64; 2], u32) {
            let diff = lo ^ hi;
            let share = if diff == 0 {
                level
            } else {
                level - (64 - diff.leading_zeros())
            };
            ([lo, hi], share)
        };
        // (`& (n - 1)` is `rem_euclid(n)` for the power of two `n`, without a division.)
        let wrap = |c: i64| (c & (n - 1)) as u64;
        let (cx, sx) = pair(wrap(i.0), wrap(i.0 + 1));
        let (cy, sy) = pair(wrap(i.1), wrap(i.1 + 1));
        let (cz, sz) = pair(i.2.clamp(0, n - 1) as u64, (i.2 + 1).clamp(0, n - 1) as u64);
        // Corner 0 from the last descent; every other corner from the deepest node it shares
        // with corner 0.
        let (r0, empty0) = finder.find(self, level, [cx[0], cy[0], cz[0]]);
        for k in 0..8usize {
            let (dx, dy, dz) = (k & 1, (k >> 1) & 1, (k >> 2) & 1);
            let mut share = level;
            for (d, s) in [(dx, sx), (dy, sy), (dz, sz)] {
                if d == 1 {
                    share = share.min(s);
                }
            }
            finder.corners[k] = if share > r0 || (share == r0 && !empty0) {
                if empty0 {
                    NO_NODE
                } else {
                    finder.path[r0 as usize]
                }
            } else {
                self.descend_from(
                    finder.path[share as usize],
                    share,
                    level,
                    [cx[dx], cy[dy], cz[dz]],
                )
            };
        }
        finder.corners_of = [i.0, i.1, i.2];
        finder.corners_valid = true;
    }

    /// The node holding cell `c` of `level` below `node` (of level `from`): the terminal node
    /// above it, or `NO_NODE` where its octant is empty.
    #[inline]
    fn descend_from(&self, mut node: u32, from: u32, level: u32, c: [u64; 3]) -> u32 {
        for m in from..level {
            let t = &self.topo[node as usize];
            if t.mask == 0 {
                return node;
            }
            let octant = octant_of(c, level - m - 1);
            let Some(child) = t.child(octant) else {
                return NO_NODE;
            };
            node = child;
        }
        node
    }

    /// The taps of a trilinear sample at `p` with a step's level blend: its fine level weighted
    /// `w_fine`, the one above `1 - w_fine`. `clamped`: the medium stays inside the cells that
    /// are not empty (an empty corner takes the value of the step's own cell on that level, and
    /// a level whose own cell is empty adds nothing), so it needs only `walk`'s steps; otherwise
    /// empty corners weigh zero and the medium reaches into empty cells (`walk_filtered`).
    pub fn trilinear(&self, p: DVec3, step: &Step, clamped: bool, finders: &mut Finders) -> Taps {
        let (lc, w_fine) = (step.level.min(self.depth), step.w_fine);
        let lf = if w_fine > 0.0 { lc - 1 } else { lc };
        let mut taps = Taps::new();
        let mut push = |level: u32, weight: f64, own: Option<u32>| {
            let own = match (clamped, own) {
                (false, _) => NO_NODE,
                (true, Some(n)) => n,
                (true, None) => return,
            };
            if level == 0 {
                // One cell per tile, every tile the root: its 8 corners are the root.
                taps.node[taps.len] = 0;
                taps.weight[taps.len] = weight;
                taps.len += 1;
                return;
            }
            self.push_trilinear(
                level,
                p,
                weight,
                own,
                &mut finders.0[level as usize],
                &mut taps,
            )
        };
        if lf == lc || w_fine <= 0.0 {
            push(lf, 1.0, step.coarse);
        } else if w_fine >= 1.0 {
            push(lc, 1.0, step.fine);
        } else {
            push(lf, 1.0 - w_fine, step.coarse);
            push(lc, w_fine, step.fine);
        }
        taps
    }

    /// Walk the straight path `a -> b` (texture space). `level(f)` gives the wanted fractional
    /// level at fraction `f` of the path (clamped to `[0, depth]` here). `visit` returns `false`
    /// to stop. Returns the number of cells visited. Steps cover the path where the nearest-cell
    /// medium is not empty.
    pub fn walk(
        &self,
        a: DVec3,
        b: DVec3,
        level: impl Fn(f64) -> f64,
        visit: impl FnMut(&Step) -> bool,
    ) -> u64 {
        self.walk_impl::<false>(a, b, level, visit)
    }

    /// `walk` for a trilinear medium (`trilinear`), which reaches half a voxel of the coarse
    /// level (one fine voxel) into empty or uniform cells: steps cover the path wherever it may
    /// be non-zero, empty cells of the fine level included, and a cell larger than the fine
    /// voxel (empty or terminal) is crossed as its inside shrunk by a fine voxel (one step) and
    /// its rim of fine cells (a step each). Every step is at most a fine cell, but for the
    /// shrunk insides, where the interpolated medium is the cell's own.
    pub fn walk_filtered(
        &self,
        a: DVec3,
        b: DVec3,
        level: impl Fn(f64) -> f64,
        visit: impl FnMut(&Step) -> bool,
    ) -> u64 {
        self.walk_impl::<true>(a, b, level, visit)
    }

    /// One piece on purpose (190 lines): the 3D-DDA over the octree's cells keeps its position,
    /// level, cell and exit distances in locals across iterations of one loop, the walk every ray
    /// and shadow ray of a render makes; `BLEED` selects the filtered variant at compile time.
    fn walk_impl<const BLEED: bool>(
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
            let wanted = level(probe);
            // A footprint wider than a tile: every tile is the same texel, so the medium
            // averaged over a block of `2^m` by `2^m` tiles (level `-m`) is the root's, and
            // trilinear lookups at level 0 are the root too. One step crosses the block.
            let block = (-ceil(wanted)).min(MAX_BLOCK_LEVEL);
            if block >= 1.0 {
                let size = block.exp2();
                let lo = DVec3::new(floor(p.x / size) * size, floor(p.y / size) * size, 0.0);
                let hi = lo + DVec3::new(size, size, 1.0);
                let next = exit_of(a, dir, inv_dir, lo, hi, probe)
                    .max(f + tiny)
                    .min(f_end);
                steps += 1;
                let step = Step {
                    f0: f,
                    f1: next,
                    coarse: Some(0),
                    fine: Some(0),
                    w_fine: 0.0,
                    level: 0,
                    voxel: size,
                };
                if !visit(&step) {
                    return steps;
                }
                f = next;
                continue;
            }
            let lambda = wanted.clamp(0.0, depth);
            let (lf, lc) = (floor(lambda) as u32, ceil(lambda) as u32);
            let w_fine = lambda - lf as f64;
            let tile = (floor(p.x) as i64, floor(p.y) as i64);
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
                let Some(child) = n.child(octant_of([x, y, z], dmax - (m + 1))) else {
                    empty = true;
                    break;
                };
                path[m as usize + 1] = child;
                m += 1;
            }
            known = m;
            // The cell the step covers: at the level the descent reached (one below the last
            // node when the octant there is empty).
            let mut reached = if empty { m + 1 } else { m };
            // Trilinear: a cell above the fine level is crossed as its rim of fine cells and
            // its inside shrunk by a fine voxel. (Its faces on the slab's floor and top have no
            // rim: the medium is clamped there.)
            let mut inset = 0.0;
            let mut rim = false;
            if BLEED && reached < lc {
                let (span, shift) = (1u64 << (lc - reached), dmax - lc);
                let last = (1u64 << lc) - 1;
                let on_rim = |c: u64, clamp: bool| {
                    let r = c & (span - 1);
                    (r == 0 && !(clamp && c == 0)) || (r == span - 1 && !(clamp && c == last))
                };
                if on_rim(x >> shift, false)
                    || on_rim(y >> shift, false)
                    || on_rim(z >> shift, true)
                {
                    reached = lc;
                    rim = true;
                } else {
                    inset = 1.0 / (1u64 << lc) as f64;
                }
            }
            let shift = dmax - reached;
            let idx = (
                (x >> shift) as u32,
                (y >> shift) as u32,
                (z >> shift) as u32,
            );
            let size = 1.0 / (1u64 << reached) as f64;
            let mut lo = DVec3::new(
                tile.0 as f64 + idx.0 as f64 * size,
                tile.1 as f64 + idx.1 as f64 * size,
                idx.2 as f64 * size,
            );
            let mut hi = lo + DVec3::splat(size);
            if inset > 0.0 {
                // Shrink but along `w` at the slab's faces (no rim there).
                let keep_lo_z = idx.2 == 0;
                let keep_hi_z = (idx.2 as u64 + 1) << shift == full;
                lo += DVec3::new(inset, inset, if keep_lo_z { 0.0 } else { inset });
                hi -= DVec3::new(inset, inset, if keep_hi_z { 0.0 } else { inset });
            }
            let next = exit_of(a, dir, inv_dir, lo, hi, probe)
                .max(f + tiny)
                .min(f_end);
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
            if coarse.is_some() || fine.is_some() || (BLEED && (rim || reached == lc)) {
                let step = Step {
                    f0: f,
                    f1: next,
                    coarse,
                    fine,
                    w_fine,
                    level: lc,
                    voxel: 1.0 / (1u64 << lc) as f64,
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

/// `rho sigma(w)` of step `s` of the path `a -> b`, read once as `lookup` reads the medium:
/// the step's nearest cells, or trilinear at the step's middle (clamped to the occupied cells
/// for `trilinear`). `finders` serves the interpolated reads; `None` (kept for `nearest`, which
/// needs none) reads the nearest cells.
#[inline]
pub fn step_extinction(
    texel: &RenderTexel,
    lookup: Lookup,
    s: &Step,
    a: DVec3,
    b: DVec3,
    w: DVec3,
    finders: Option<&mut Finders>,
) -> f64 {
    match (lookup, finders) {
        (Lookup::Nearest, _) | (_, None) => blend_extinction(texel, s, w),
        (Lookup::Trilinear | Lookup::Smooth, Some(finders)) => {
            let p = a + (b - a) * (0.5 * (s.f0 + s.f1));
            let clamped = lookup == Lookup::Trilinear;
            taps_extinction(texel, &texel.trilinear(p, s, clamped, finders), w)
        }
    }
}

/// Walk `a -> b` as a `lookup` reads the medium: `smooth` reaches into empty cells
/// (`walk_filtered`), the others stay inside the cells that are not empty (`walk`).
pub fn walk_as(
    texel: &RenderTexel,
    lookup: Lookup,
    a: DVec3,
    b: DVec3,
    level: impl Fn(f64) -> f64,
    visit: impl FnMut(&Step) -> bool,
) -> u64 {
    match lookup {
        Lookup::Smooth => texel.walk_filtered(a, b, level, visit),
        Lookup::Nearest | Lookup::Trilinear => texel.walk(a, b, level, visit),
    }
}

/// The SGGX matrix of a step, its levels weighted by density (for `slab_factor`).
#[inline]
pub fn blend_sggx(texel: &RenderTexel, s: &Step) -> Sym3 {
    let mut a = Sym3::ZERO;
    for (n, weight) in [(s.coarse, 1.0 - s.w_fine), (s.fine, s.w_fine)] {
        if let Some(i) = n {
            let node = &texel.nodes[i as usize];
            a.add_scaled(&Sym3(node.sggx.map(|x| x as f64)), weight * node.rho as f64);
        }
    }
    a
}

/// `rho sigma(w)` of a step, blended between its coarse and fine nodes.
#[inline]
pub fn blend_extinction(texel: &RenderTexel, s: &Step, w: DVec3) -> f64 {
    let e = |n: Option<u32>| n.map_or(0.0, |i| texel.nodes[i as usize].extinction(w));
    match (s.coarse, s.fine) {
        (c, f) if c == f || s.w_fine <= 0.0 => e(c),
        (_, f) if s.w_fine >= 1.0 => e(f),
        (c, f) => (1.0 - s.w_fine) * e(c) + s.w_fine * e(f),
    }
}

/// `rho sigma(w)` of a sample's taps, before the scene's `tau`.
#[inline]
pub fn taps_extinction(texel: &RenderTexel, taps: &Taps, w: DVec3) -> f64 {
    taps.iter()
        .map(|(n, weight)| weight * texel.nodes[n as usize].extinction(w))
        .sum()
}

/// What a sample of the medium reads from its taps, along unit texture direction `w`.
pub struct Blend {
    /// `rho sigma(w)`, before the scene's `tau`.
    pub ext: f64,
    /// The shape (`Q^-1` up to scale): the taps' shapes averaged as the texel's filter rule
    /// averages children (`S` for the `sggx` rules, `Q^-1` for the paper's), each weighted by
    /// its share of the extinction along `w`.
    pub q_inv: Sym3,
    /// Albedo, weighted likewise.
    pub albedo: DVec3,
}

#[inline]
pub fn blend(texel: &RenderTexel, taps: &Taps, w: DVec3) -> Blend {
    // In f32, as the nodes are stored: up to 16 taps a step, each read once.
    let w = w.as_vec3();
    let mut shape = [0f32; 6];
    let mut albedo = [0f32; 3];
    let mut total = 0f32;
    for (i, weight) in taps.iter() {
        let node = &texel.nodes[i as usize];
        let k = weight as f32 * node.extinction_f32(w);
        if k > 0.0 {
            for (a, s) in shape.iter_mut().zip(node.shape) {
                *a += k * s;
            }
            for (a, s) in albedo.iter_mut().zip(node.albedo) {
                *a += k * s;
            }
            total += k;
        }
    }
    if total > 0.0 {
        let a = Sym3(shape.map(|x| (x / total) as f64));
        Blend {
            ext: total as f64,
            q_inv: if texel.shape_is_sggx { a.adjugate() } else { a },
            albedo: Vec3::from_array(albedo).as_dvec3() / total as f64,
        }
    } else {
        Blend {
            ext: 0.0,
            q_inv: Sym3::IDENTITY,
            albedo: DVec3::ZERO,
        }
    }
}

/// How view rays read a level of the octree (formats/scene.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Lookup {
    /// Trilinear interpolation between the 8 cells around the sample point, kept inside the
    /// cells that are not empty.
    Trilinear,
    /// Trilinear interpolation everywhere, empty cells counting as zero: continuous across
    /// the borders of empty space too, at 2-3 times the cost.
    Smooth,
    /// The cell holding the sample point.
    Nearest,
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::filter::{BuildOptions, bake};
    use crate::texel::Phong;
    use crate::voxelize::VoxelizeOptions;
    use std::path::Path;

    /// A point in texture space over a 5 x 5 block of tiles, inside the slab.
    fn random_point(rng: &mut crate::math::Rng) -> DVec3 {
        DVec3::new(
            rng.range(-2.0, 3.0),
            rng.range(-2.0, 3.0),
            rng.range(0.0, 1.0),
        )
    }

    /// The lawn sample baked at 32^3, cyclic (also for the light-depth tables' tests).
    pub(crate) fn lawn() -> RenderTexel {
        lawn_with_octree().0
    }

    fn lawn_with_octree() -> (RenderTexel, crate::texel::octree::Octree) {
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
    fn a_footprint_wider_than_a_tile_walks_blocks_of_tiles_at_the_root() {
        // Level -m: one step per aligned block of 2^m x 2^m tiles (the whole slab), reading the
        // root, and the steps cover the path without gaps; between levels 0 and -1 (ceil 0)
        // steps are single tiles, as before.
        let texel = lawn();
        let mut rng = crate::math::Rng::new(72);
        for _ in 0..40 {
            let a = DVec3::new(
                rng.range(-50.0, 50.0),
                rng.range(-50.0, 50.0),
                rng.range(0.0, 1.0),
            );
            let b = DVec3::new(
                rng.range(-50.0, 50.0),
                rng.range(-50.0, 50.0),
                rng.range(0.0, 1.0),
            );
            for (lambda, side) in [(-3.3, 8.0), (-1.0, 2.0), (-5.0, 32.0), (-0.4, 1.0)] {
                let mut last = 0.0;
                let mut n = 0u64;
                let steps = texel.walk(
                    a,
                    b,
                    |_| lambda,
                    |s| {
                        assert!((s.f0 - last).abs() < 1e-12, "a gap at {last} .. {}", s.f0);
                        last = s.f1;
                        n += 1;
                        // Both ends and the middle in one block of `side` tiles.
                        let block = |f: f64| {
                            let p = a + (b - a) * f;
                            ((p.x / side).floor(), (p.y / side).floor())
                        };
                        let mid = block(0.5 * (s.f0 + s.f1));
                        let inset = 1e-9;
                        assert_eq!(block(s.f0 + inset), mid);
                        assert_eq!(block(s.f1 - inset), mid);
                        assert_eq!(s.voxel, side);
                        if side > 1.0 {
                            assert_eq!((s.coarse, s.fine, s.level), (Some(0), Some(0), 0));
                        }
                        true
                    },
                );
                assert!((last - 1.0).abs() < 1e-12, "the path ends at {last}");
                assert_eq!(steps, n);
                // At most one step per block line crossed, plus the first.
                let lines = ((a.x / side).floor() - (b.x / side).floor()).abs()
                    + ((a.y / side).floor() - (b.y / side).floor()).abs();
                if side > 1.0 {
                    assert!(n as f64 <= lines + 1.0, "{n} steps for {lines} block lines");
                }
            }
        }
    }

    #[test]
    fn walk_covers_the_path_without_gaps_and_integrates_like_point_sampling() {
        // Optical depth along random paths at the leaf level, by the walk and by dense point
        // lookups of the leaf under each sample: they agree to the sampling error.
        let texel = lawn();
        let mut rng = crate::math::Rng::new(71);
        for _ in 0..50 {
            let a = random_point(&mut rng);
            let b = random_point(&mut rng);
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

    /// The node holding cell `(x, y, z)` of `level` by a plain descent from the root (`s`, `t`
    /// wrapped, `w` clamped), or the terminal node above it; `NO_NODE` where empty.
    fn lookup(texel: &RenderTexel, level: u32, x: i64, y: i64, z: i64) -> u32 {
        let n = 1i64 << level;
        let c = [x.rem_euclid(n), y.rem_euclid(n), z.clamp(0, n - 1)].map(|v| v as u64);
        let mut node = 0u32;
        for m in 0..level {
            let t = &texel.topo[node as usize];
            if t.mask == 0 {
                return node;
            }
            let shift = level - m - 1;
            let octant = (c[0] >> shift & 1) | (c[1] >> shift & 1) << 1 | (c[2] >> shift & 1) << 2;
            if t.mask & (1 << octant) == 0 {
                return NO_NODE;
            }
            node = t.first_child + (t.mask & ((1u8 << octant) - 1)).count_ones();
        }
        node
    }

    /// Trilinear extinction along `w` at `p` on `level` by the textbook formula over `lookup`,
    /// empty cells taking `own`'s value (or zero for `NO_NODE`).
    fn trilinear_reference(texel: &RenderTexel, level: u32, p: DVec3, own: u32, w: DVec3) -> f64 {
        let n = (1u64 << level) as f64;
        let q = p * n - DVec3::splat(0.5);
        let (i, f) = (q.floor(), q - q.floor());
        let mut sum = 0.0;
        for dz in 0..2 {
            for dy in 0..2 {
                for dx in 0..2 {
                    let weight = (if dx == 1 { f.x } else { 1.0 - f.x })
                        * (if dy == 1 { f.y } else { 1.0 - f.y })
                        * (if dz == 1 { f.z } else { 1.0 - f.z });
                    let node = lookup(
                        texel,
                        level,
                        i.x as i64 + dx,
                        i.y as i64 + dy,
                        i.z as i64 + dz,
                    );
                    let node = if node == NO_NODE { own } else { node };
                    if node != NO_NODE {
                        sum += weight * texel.nodes[node as usize].extinction(w);
                    }
                }
            }
        }
        sum
    }

    /// A step of `level` blended by `w_fine` (the nodes matter only to clamped lookups).
    fn step_at(level: u32, w_fine: f64) -> Step {
        Step {
            f0: 0.0,
            f1: 1.0,
            coarse: None,
            fine: None,
            w_fine,
            level,
            voxel: 1.0 / (1u64 << level) as f64,
        }
    }

    #[test]
    fn trilinear_taps_match_the_textbook_formula_over_plain_lookups() {
        // Points along random lines (consecutive lookups reuse the finder's path) and random
        // jumps, every level, unclamped and clamped to a random node: the taps give the same
        // extinction as 8 independent descents from the root.
        let texel = lawn();
        let mut rng = crate::math::Rng::new(5);
        let mut finders = Finders::new();
        let w = DVec3::new(0.3, -0.5, 0.8).normalize();
        let mut checked = 0;
        for _ in 0..40 {
            let a = DVec3::new(
                rng.range(-2.0, 3.0),
                rng.range(-2.0, 3.0),
                rng.range(-0.1, 1.1),
            );
            let d = DVec3::new(
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
            );
            for k in 0..200 {
                let p = a + d * (k as f64 / 200.0);
                for level in 0..=texel.depth {
                    let own = if k % 3 == 0 {
                        (rng.next_u64() % texel.nodes.len() as u64) as u32
                    } else {
                        NO_NODE
                    };
                    let mut taps = Taps::new();
                    let finder = &mut finders.0[level as usize];
                    texel.push_trilinear(level, p, 1.0, own, finder, &mut taps);
                    let got = crate::render::medium::taps_extinction(&texel, &taps, w);
                    let want = trilinear_reference(&texel, level, p, own, w);
                    assert!(
                        (got - want).abs() <= 1e-9 * want.max(1.0),
                        "level {level} at {p}: {got} vs {want}"
                    );
                    checked += (want > 0.0) as usize;
                }
            }
        }
        assert!(checked > 10_000, "only {checked} non-empty samples");
    }

    #[test]
    fn trilinear_lookups_are_continuous_across_voxel_and_level_boundaries() {
        let texel = lawn();
        let mut rng = crate::math::Rng::new(9);
        let w = DVec3::new(0.6, 0.1, -0.7).normalize();
        let mut finders = Finders::new();
        let mut sample = |p: DVec3, step: &Step| {
            crate::render::medium::taps_extinction(
                &texel,
                &texel.trilinear(p, step, false, &mut finders),
                w,
            )
        };
        // The steepest a trilinear function of values in [0, vmax] can change: `vmax` per voxel
        // along each axis.
        let vmax = texel
            .nodes
            .iter()
            .map(|n| n.extinction(w))
            .fold(0.0, f64::max);
        let eps = 1e-7;
        let mut jumps = 0.0f64;
        for _ in 0..3000 {
            let level = 1 + (rng.next_u64() % texel.depth as u64) as u32;
            let n = (1u64 << level) as f64;
            // A point on a voxel face of `level` (a sample point's cell boundary: a half-integer
            // in cell-centre coordinates, where nearest lookups jump), crossed along each axis.
            let mut p = DVec3::new(
                rng.range(0.0, 4.0),
                rng.range(0.0, 4.0),
                rng.range(0.05, 0.95),
            );
            let axis = (rng.next_u64() % 3) as usize;
            p[axis] = (p[axis] * n).round() / n;
            let mut e = DVec3::ZERO;
            e[axis] = eps;
            let step = step_at(level, 0.0);
            let jump = (sample(p + e, &step) - sample(p - e, &step)).abs();
            assert!(
                jump <= 2.0 * eps * n * vmax * 1.01 + 1e-12,
                "voxel face: {jump}"
            );
            jumps = jumps.max(jump);
            // Across a level boundary: level `level` at full weight is the limit of the blend
            // from above (level + 1 at weight -> 0) and from below (level at weight -> 1).
            let at = sample(p, &step_at(level, 0.0));
            let above = sample(p, &step_at(level, 1.0 - 1e-9));
            assert!((at - above).abs() <= 1e-8 * vmax, "{at} vs {above}");
            if level < texel.depth {
                let below = sample(p, &step_at(level + 1, 1e-9));
                assert!((at - below).abs() <= 1e-8 * vmax, "{at} vs {below}");
            }
        }
        // The nearest-cell lookup does jump there (the test can see a discontinuity).
        let (mut found, mut rng) = (false, crate::math::Rng::new(3));
        for _ in 0..200 {
            let p = DVec3::new(
                rng.range(0.0, 1.0),
                rng.range(0.0, 1.0),
                rng.range(0.1, 0.5),
            );
            let p = DVec3::new((p.x * 32.0).round() / 32.0, p.y, p.z);
            let near = |q: DVec3| {
                trilinear_reference(
                    &texel,
                    5,
                    (q * 32.0).floor() / 32.0 + DVec3::splat(0.5 / 32.0),
                    NO_NODE,
                    w,
                )
            };
            if (near(p + DVec3::X * eps) - near(p - DVec3::X * eps)).abs()
                > 100.0 * eps * 32.0 * vmax
            {
                found = true;
                break;
            }
        }
        assert!(found, "no nearest-cell jump found");
        assert!(jumps > 0.0);
    }

    #[test]
    fn smooth_walk_covers_where_the_trilinear_medium_is_not_empty() {
        // Optical depth of the unclamped trilinear medium along random paths at a fixed level:
        // dense samples within each of `walk_filtered`'s steps add up to dense samples along
        // the whole path (the walk reaches into empty cells where the medium bleeds into them;
        // `walk`'s steps miss that part). The render's one sample at each step's middle agrees
        // over many paths: within a step the medium is linear across the ray, but along it the
        // middle stands for the step (`nearest` along the ray, exact on average).
        let texel = lawn();
        let mut rng = crate::math::Rng::new(17);
        let (mut missed, mut total, mut middles) = (0.0, 0.0, 0.0);
        for level in [3u32, 5] {
            for _ in 0..25 {
                let a = random_point(&mut rng);
                let b = random_point(&mut rng);
                let (w, len) = ((b - a).normalize(), (b - a).length());
                let dense = |f0: f64, f1: f64, samples: usize| -> f64 {
                    (0..samples)
                        .map(|k| {
                            let f = f0 + (f1 - f0) * (k as f64 + 0.5) / samples as f64;
                            trilinear_reference(&texel, level, a + (b - a) * f, NO_NODE, w)
                        })
                        .sum::<f64>()
                        * (f1 - f0)
                        * len
                        / samples as f64
                };
                let mut finders = Finders::new();
                let (mut walked, mut middle) = (0.0, 0.0);
                texel.walk_filtered(
                    a,
                    b,
                    |_| level as f64,
                    |s| {
                        walked += dense(s.f0, s.f1, 64);
                        let p = a + (b - a) * (0.5 * (s.f0 + s.f1));
                        let taps = texel.trilinear(p, s, false, &mut finders);
                        middle += crate::render::medium::taps_extinction(&texel, &taps, w)
                            * (s.f1 - s.f0)
                            * len;
                        true
                    },
                );
                let mut plain = 0.0;
                texel.walk(
                    a,
                    b,
                    |_| level as f64,
                    |s| {
                        plain += dense(s.f0, s.f1, 64);
                        true
                    },
                );
                let along = dense(0.0, 1.0, 20000);
                assert!(
                    (walked - along).abs() <= 0.01 * along + 1e-3,
                    "level {level}: steps {walked} vs path {along}"
                );
                missed += along - plain;
                total += along;
                middles += middle;
            }
        }
        assert!(
            missed > 0.01 * total,
            "plain walk missed only {missed} of {total}"
        );
        assert!(
            (middles - total).abs() <= 0.03 * total,
            "middles {middles} vs {total}"
        );
    }
}
