//! The multiscale texel: an octree over the leaves, every level kept, like a mip-map of the
//! volume (paper §3, §3.3; DESIGN.md, "Filtering up the octree"). Structure and filtering only;
//! the bytes are in `format::vtex`.
//!
//! Parent from its 8 children: ellipsoid by a `FilterRule`, normalised; density such that the
//! parent's extinction averaged over all directions is the children's mean (empty children
//! count as 0); albedo the density-weighted mean. Subtrees that are empty are not stored;
//! subtrees that are uniform collapse into one terminal node (exactly by default, or within a
//! stated tolerance, see `BuildOptions::tolerance`).
//!
//! Layout: nodes level by level (level 0 is the root, level `k = log2 N` the leaves), each
//! level in Morton order; the children of a node are contiguous, in octant order, and a node's
//! 8-bit mask says which octants are stored (`octant = x&1 | (y&1)<<1 | (z&1)<<2`). A node with
//! mask 0 is terminal: above the leaf level it stands for a uniform subtree.

use crate::ellipsoid::{Ellipsoid, StoredEllipsoid};
use crate::math::Sym3;
use crate::texel::leaves::{Leaf, SourceTriangle};
use glam::DVec3;
use std::f64::consts::PI;

/// How a parent's ellipsoid is made from its children's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FilterRule {
    /// The paper's rule: density-weighted mean of the normalised `Q^-1`, eigen-decomposed back.
    Neyret,
    /// Density-weighted mean of the SGGX matrices `S` (Heitz et al. 2015).
    Sggx,
    /// Mean `S` for the axes, then along each axis the true mean projected area of the children.
    SggxReproject,
}

impl FilterRule {
    pub fn name(self) -> &'static str {
        match self {
            FilterRule::Neyret => "neyret",
            FilterRule::Sggx => "sggx",
            FilterRule::SggxReproject => "sggx-reproject",
        }
    }

    pub fn all() -> [FilterRule; 3] {
        [
            FilterRule::Neyret,
            FilterRule::Sggx,
            FilterRule::SggxReproject,
        ]
    }

    pub fn from_code(code: u32) -> Option<FilterRule> {
        FilterRule::all().into_iter().find(|r| r.code() == code)
    }

    pub fn code(self) -> u32 {
        match self {
            FilterRule::Neyret => 0,
            FilterRule::Sggx => 1,
            FilterRule::SggxReproject => 2,
        }
    }
}

/// What a node stores: density, albedo and the (normalised) ellipsoid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Voxel {
    pub rho: f32,
    pub albedo: [f32; 3],
    pub ellipsoid: StoredEllipsoid,
}

impl Voxel {
    pub fn from_leaf(l: &Leaf) -> Voxel {
        Voxel {
            rho: l.rho,
            albedo: l.albedo,
            ellipsoid: l.ellipsoid,
        }
    }

    /// Bitwise equality (so that -0.0 and 0.0, or two NaNs, are not confused).
    pub fn same_bits(&self, o: &Voxel) -> bool {
        let bits = |v: &Voxel| {
            let mut out = [0u32; 11];
            out[0] = v.rho.to_bits();
            for i in 0..3 {
                out[1 + i] = v.albedo[i].to_bits();
                out[8 + i] = v.ellipsoid.lengths[i].to_bits();
            }
            for i in 0..4 {
                out[4 + i] = v.ellipsoid.rotation[i].to_bits();
            }
            out
        };
        bits(self) == bits(o)
    }
}

/// The filtered octree of a texel.
#[derive(Debug, Clone, PartialEq)]
pub struct Octree {
    pub resolution: u32,
    pub cyclic: bool,
    pub solid: bool,
    pub bounds: (DVec3, DVec3),
    pub rule: FilterRule,
    pub tolerance: f64,
    /// Number of leaves the octree was built from.
    pub leaf_count: u64,
    /// Nodes per level, root level first; `levels() = log2(N) + 1` entries.
    pub level_counts: Vec<u32>,
    /// Child mask of each node (0: terminal).
    pub masks: Vec<u8>,
    pub nodes: Vec<Voxel>,
    /// Index of each node's first child (meaningless for terminal nodes); derived from `masks`.
    pub first_child: Vec<u32>,
    /// The sample's triangles (reference volume coordinates), for reference renders.
    pub source: Vec<SourceTriangle>,
    /// Per node, the occlusion factor `k` in (0, 1]: a renderer that wants a coarse node to
    /// block light like the leaves below it on average (mean transmittance, not mean optical
    /// depth) uses `k rho` as its density. 1 at the leaves and in uniform regions. `rho` itself
    /// stays the exact mean.
    pub occlusion: Vec<f32>,
    /// The nodes whose extinction is calibrated against the source triangles (`calibrate`),
    /// by increasing node index, with their `E`: `sqrt(w^T E w)` is the extinction along `w`
    /// (upper triangle `xx yy zz xy xz yz`). Leaves and terminal nodes are never in it.
    pub extinction: Vec<(u32, [f32; 6])>,
}

/// Index of each node's first child, from the masks in level order: children of consecutive
/// internal nodes follow one another, starting after the root.
pub fn first_children(masks: &[u8]) -> Vec<u32> {
    let mut out = Vec::with_capacity(masks.len());
    let mut next = 1u64;
    for &m in masks {
        out.push(next.min(u32::MAX as u64) as u32);
        next += m.count_ones() as u64;
    }
    out
}

impl Octree {
    /// What a renderer uses for node `i`'s extinction: `(rho', S')` with extinction
    /// `rho' pi sqrt(w^T S' w)` along unit `w` (before the scene's `tau`), `S'` normalised like
    /// an ellipsoid's SGGX matrix. The calibrated `E` where the node has one (`S' = E / (pi
    /// rho')^2`, `rho'` the mean of `sqrt` of its eigenvalues), else `k rho` and the ellipsoid's.
    pub fn extinction_of(&self, i: usize) -> (f64, Sym3) {
        self.extinction_given(i, &self.nodes[i].ellipsoid.to_ellipsoid())
    }

    /// The calibrated `E` of node `i`, if it has one.
    pub fn calibrated(&self, i: usize) -> Option<[f32; 6]> {
        self.extinction
            .binary_search_by_key(&(i as u32), |e| e.0)
            .ok()
            .map(|k| self.extinction[k].1)
    }

    /// `extinction_of` given node `i`'s ellipsoid already decoded (`ellipsoid`).
    pub fn extinction_given(&self, i: usize, ellipsoid: &Ellipsoid) -> (f64, Sym3) {
        if let Some(e) = self.calibrated(i) {
            let e = Sym3(e.map(|x| x as f64));
            let (l, _) = e.eigen();
            let rho = (l.x.max(0.0).sqrt() + l.y.max(0.0).sqrt() + l.z.max(0.0).sqrt()) / 3.0;
            if rho > 0.0 && rho.is_finite() {
                return (rho, e.scale(1.0 / (PI * rho).powi(2)));
            }
        }
        let v = &self.nodes[i];
        let k = self.occlusion.get(i).copied().unwrap_or(1.0) as f64;
        (k * v.rho as f64, ellipsoid.sggx())
    }

    pub fn levels(&self) -> usize {
        self.level_counts.len()
    }

    pub fn stored_nodes(&self) -> usize {
        self.nodes.len()
    }

    /// The paper's compression: `1 - stored nodes / dense leaf voxels (N^3)`.
    pub fn compression(&self) -> f64 {
        1.0 - self.nodes.len() as f64 / (self.resolution as f64).powi(3)
    }

    /// The node that holds voxel `(x, y, z)` of `level` (or the terminal node above it), with the
    /// level it sits at; `None` where the volume is empty.
    pub fn lookup(&self, level: usize, x: u32, y: u32, z: u32) -> Option<(usize, usize)> {
        let mut node = 0usize;
        for l in 0..level {
            let m = self.masks[node];
            if m == 0 {
                return Some((node, l));
            }
            let shift = level - l - 1;
            let octant = ((x >> shift) & 1) | (((y >> shift) & 1) << 1) | (((z >> shift) & 1) << 2);
            if m & (1 << octant) == 0 {
                return None;
            }
            let before = (m & ((1u8 << octant) - 1)).count_ones() as usize;
            node = self.first_child[node] as usize + before;
        }
        Some((node, level))
    }
}
