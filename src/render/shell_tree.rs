//! A level-of-detail hierarchy over grids of shells, so that a ray's cost follows its footprint,
//! not the number of patches it passes (issue 14). A grid of neighbour patches (a rectangle of
//! `patches::merge::rectangles` whose texel coordinates continue across it up to whole tiles) gets
//! a quadtree: each inner node is one bilinear shell through the corners of the patches below
//! it, with texel coordinates spanning their tiles, and the bound `error` (world units) of how
//! far its shell map is from theirs at the same shell coordinates. A ray whose cone has radius
//! `r(t)` at `t` crosses the coarsest node with `error <= LOD * r(t)`: far away one shell where
//! it crossed hundreds; near, the patches themselves.
//!
//! The bound is exact for the geometry: both maps are bilinear in `(u, v)` over each patch's part
//! of the node and linear in `w`, so their difference is largest at a patch corner, at `w = 0`
//! or `1`; texel coordinates likewise (counted as the world distance of their offset, in the
//! node's tile size). Errors grow up the tree (a node's is at least its children's), so along a
//! ray the nodes' ranges of `t` nest: every point of the surface is crossed once at every `t`,
//! by one node. Where a ray changes node the two shells differ by at most the error, a fraction
//! of the footprint.

use crate::patches::patch::Patch;
use glam::{DVec2, DVec3};

/// A node stands for its patches where its error is at most this fraction of the cone's radius
/// (the scene's `shell_lod`, default).
pub const DEFAULT_LOD: f64 = 0.25;

/// One node of a tree: a shell (an inner node's own, appended to the scene's shells, or a
/// leaf's patch) and the box over it and everything below.
#[derive(Debug, Clone, Copy)]
pub struct LodNode {
    pub shell: u32,
    /// World distance bound between this shell and the patches below (0 for a leaf; infinite
    /// where the merged shell folds or is degenerate, so it is never used).
    pub error: f64,
    pub lo: glam::Vec3,
    pub hi: glam::Vec3,
    /// Children `first .. first + count` in the node list (0 for a leaf).
    pub first: u32,
    pub count: u32,
}

/// The shell a node's patches stand for: corners from the grid's corner patches, texel
/// coordinates shifted by whole tiles so that they continue.
fn node_patch(
    cell: &dyn Fn(usize, usize) -> (Patch, DVec2),
    (i0, i1, j0, j1): (usize, usize, usize, usize),
) -> Patch {
    let corner = |i: usize, j: usize, c: usize| {
        let (q, shift) = cell(i, j);
        (q.p[c], q.n[c], q.h[c], q.st[c] + shift)
    };
    let cs = [
        corner(i0, j0, 0),
        corner(i1 - 1, j0, 1),
        corner(i1 - 1, j1 - 1, 2),
        corner(i0, j1 - 1, 3),
    ];
    Patch {
        p: cs.map(|c| c.0),
        n: cs.map(|c| c.1),
        h: cs.map(|c| c.2),
        st: cs.map(|c| c.3),
    }
}

/// The error bound of node patch `m` over the cells `(i0..i1) x (j0..j1)` (see the module).
fn node_error(
    m: &Patch,
    cell: &dyn Fn(usize, usize) -> (Patch, DVec2),
    (i0, i1, j0, j1): (usize, usize, usize, usize),
) -> f64 {
    if m.degenerate() || m.folds() {
        return f64::INFINITY;
    }
    // World length per tile along the node's sides.
    let per_tile = |a: usize, b: usize| {
        let st = (m.st[b] - m.st[a]).length();
        if st > 0.0 {
            (m.p[b] - m.p[a]).length() / st
        } else {
            f64::INFINITY
        }
    };
    let tile = per_tile(0, 1)
        .max(per_tile(0, 3))
        .max(per_tile(3, 2))
        .max(per_tile(1, 2));
    let (k, l) = ((i1 - i0) as f64, (j1 - j0) as f64);
    let uv = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)];
    let mut err = 0.0f64;
    for j in j0..j1 {
        for i in i0..i1 {
            let (q, shift) = cell(i, j);
            for (c, (du, dv)) in uv.iter().enumerate() {
                let u = ((i - i0) as f64 + du) / k;
                let v = ((j - j0) as f64 + dv) / l;
                let mut e = 0.0f64;
                for w in [0.0, 1.0] {
                    e = e.max((q.corner(c, w) - m.map(u, v, w)).length());
                }
                let tex = (q.st[c] + shift - m.texel_st(u, v)).length();
                err = err.max(e + if tex > 0.0 { tex * tile } else { 0.0 });
            }
        }
    }
    if err.is_finite() { err } else { f64::INFINITY }
}

/// The trees over one texel surface's shells.
pub struct Trees {
    /// The roots (indices into the node list).
    pub roots: Vec<u32>,
    /// The inner nodes' shells, to be appended after the surface's own.
    pub patches: Vec<Patch>,
    /// Per shell of the surface, whether a tree holds it.
    pub in_tree: Vec<bool>,
}

impl Trees {
    /// No trees over `n` shells.
    pub fn none(n: usize) -> Trees {
        Trees {
            roots: Vec::new(),
            patches: Vec::new(),
            in_tree: vec![false; n],
        }
    }
}

/// Trees over every grid among the shells `patches` of one texel surface (scene shells
/// `first_shell ..`): rectangles of neighbour patches whose texel coordinates continue across
/// their sides up to whole tiles (the same whole shift at both shared corners). Nodes go into
/// `nodes`; the inner nodes' shells will be `first_shell + patches.len() ..`.
pub fn build_trees(patches: &[Patch], first_shell: u32, nodes: &mut Vec<LodNode>) -> Trees {
    let mut trees = Trees::none(patches.len());
    let all = vec![true; patches.len()];
    // `a` meets `b` and `c` meets `e` (texel coordinates at the two shared corners).
    let continues = |a: DVec2, b: DVec2, c: DVec2, e: DVec2| {
        let (d1, d2) = (a - b, c - e);
        let tol = 1e-6 * (1.0 + a.abs().max_element());
        (d1 - d1.round()).abs().max_element() < tol && (d1 - d2).abs().max_element() < tol
    };
    let grids = crate::patches::merge::rectangles(
        patches,
        &all,
        |a, b| continues(a.st[1], b.st[0], a.st[2], b.st[3]),
        |a, b| continues(a.st[3], b.st[0], a.st[2], b.st[1]),
    );
    let base = first_shell + patches.len() as u32;
    for g in &grids {
        if let Some(root) = build_tree(patches, g, first_shell, base, &mut trees.patches, nodes) {
            trees.roots.push(root);
            for &q in g.iter().flatten() {
                trees.in_tree[q] = true;
            }
        }
    }
    trees
}

/// Build the tree over one grid (`rows[j][i]`: indices into `patches`, whose scene shells are
/// `first_shell + index`; texel coordinates continuing across every shared side up to the same
/// whole tiles at both its corners, as `build_trees` links them) into `nodes`, appending inner
/// nodes' patches to `new_patches` (their shells will be `shell_base + position` there). `None`
/// when the grid is too small to gain. Returns the root.
fn build_tree(
    patches: &[Patch],
    rows: &[Vec<usize>],
    first_shell: u32,
    shell_base: u32,
    new_patches: &mut Vec<Patch>,
    nodes: &mut Vec<LodNode>,
) -> Option<u32> {
    let (k, l) = (rows[0].len(), rows.len());
    if k * l < 4 {
        return None;
    }
    // Whole-tile shifts making the texel coordinates continue from cell (0, 0). (Around every
    // inner vertex the four sides' shifts sum to zero, so any path gives the same shift.)
    let at = |i: usize, j: usize| &patches[rows[j][i]];
    let mut shift = vec![DVec2::ZERO; k * l];
    for j in 0..l {
        for i in 0..k {
            shift[j * k + i] = if i > 0 {
                shift[j * k + i - 1] + (at(i - 1, j).st[1] - at(i, j).st[0]).round()
            } else if j > 0 {
                shift[(j - 1) * k] + (at(0, j - 1).st[3] - at(0, j).st[0]).round()
            } else {
                DVec2::ZERO
            };
        }
    }
    let cell = |i: usize, j: usize| (*at(i, j), shift[j * k + i]);
    let root = nodes.len();
    nodes.push(EMPTY);
    let shell_of = |i: usize, j: usize| first_shell + rows[j][i] as u32;
    build_node(
        root,
        &cell,
        (0, k, 0, l),
        &shell_of,
        shell_base,
        new_patches,
        nodes,
    );
    Some(root as u32)
}

/// Fill `nodes[slot]` with the node over the cells `range`, and its subtree after the end of
/// `nodes` (a node's children are contiguous).
fn build_node(
    slot: usize,
    cell: &dyn Fn(usize, usize) -> (Patch, DVec2),
    range: (usize, usize, usize, usize),
    shell_of: &dyn Fn(usize, usize) -> u32,
    shell_base: u32,
    new_patches: &mut Vec<Patch>,
    nodes: &mut Vec<LodNode>,
) {
    let (i0, i1, j0, j1) = range;
    let bounds = |q: &Patch| {
        let (lo, hi) = q.bounds();
        let e = (hi - lo).max_element() * 1e-6 + 1e-9;
        (
            (lo - DVec3::splat(e)).as_vec3(),
            (hi + DVec3::splat(e)).as_vec3(),
        )
    };
    if i1 - i0 == 1 && j1 - j0 == 1 {
        let (lo, hi) = bounds(&cell(i0, j0).0);
        nodes[slot] = LodNode {
            shell: shell_of(i0, j0),
            error: 0.0,
            lo,
            hi,
            first: 0,
            count: 0,
        };
        return;
    }
    let m = node_patch(cell, range);
    let shell = shell_base + new_patches.len() as u32;
    new_patches.push(m);
    let parts = quarters(range);
    let first = nodes.len();
    nodes.extend(std::iter::repeat_n(EMPTY, parts.len()));
    let (mut lo, mut hi) = bounds(&m);
    let mut err = node_error(&m, cell, range);
    for (n, part) in parts.iter().enumerate() {
        build_node(
            first + n,
            cell,
            *part,
            shell_of,
            shell_base,
            new_patches,
            nodes,
        );
        let child = nodes[first + n];
        lo = lo.min(child.lo);
        hi = hi.max(child.hi);
        err = err.max(child.error);
    }
    nodes[slot] = LodNode {
        shell,
        error: err,
        lo,
        hi,
        first: first as u32,
        count: parts.len() as u32,
    };
}

/// A node's children: the cells `(i0, i1, j0, j1)` halved along each side longer than one
/// patch, rows of children bottom to top.
fn quarters((i0, i1, j0, j1): (usize, usize, usize, usize)) -> Vec<(usize, usize, usize, usize)> {
    let halves = |a: usize, b: usize| {
        if b - a > 1 {
            vec![(a, (a + b) / 2), ((a + b) / 2, b)]
        } else {
            vec![(a, b)]
        }
    };
    halves(j0, j1)
        .into_iter()
        .flat_map(|(a, b)| halves(i0, i1).into_iter().map(move |(c, d)| (c, d, a, b)))
        .collect()
}

/// The shells a ray crosses under the tree at `root`, within `(0, t_max)`: `cross(shell, t_from,
/// t_to)` for each node's own shell over the part of the ray where its error is within `lod` of
/// the cone's radius `r0 + slope t` and no ancestor's is; its children before that. Leaves are
/// their patches (error 0); `lod = 0` never uses an inner node. `inv` is `1 / d`.
#[allow(clippy::too_many_arguments)]
pub fn cross(
    nodes: &[LodNode],
    root: u32,
    o: glam::Vec3,
    inv: glam::Vec3,
    t_max: f64,
    (r0, slope): (f64, f64),
    lod: f64,
    mut cross: impl FnMut(u32, f64, f64),
) -> u64 {
    // Depth is at most 33 for u32 cell counts: 3 per level plus 4 fits.
    let mut stack = [(0u32, 0.0f64); 128];
    stack[0] = (root, t_max);
    let mut sp = 1;
    let mut visited = 0;
    while sp > 0 {
        sp -= 1;
        visited += 1;
        let (n, t_hi) = stack[sp];
        let node = &nodes[n as usize];
        let (near, far) = crate::render::bvh::box_range(node.lo, node.hi, o, inv);
        let (near, far) = (near.max(0.0) as f64, (far as f64).min(t_hi));
        if near > far * (1.0 + 4.0 * f32::EPSILON as f64) {
            continue;
        }
        // From `switch` on, the node's own shell.
        let need = node.error / lod;
        let switch = if node.count == 0 || r0 >= need {
            f64::NEG_INFINITY
        } else if lod > 0.0 && need.is_finite() && slope > 0.0 {
            (need - r0) / slope
        } else {
            f64::INFINITY
        };
        if switch < far {
            cross(node.shell, switch.max(0.0), t_hi);
        }
        if switch > near {
            for c in node.first..node.first + node.count {
                stack[sp] = (c, t_hi.min(switch));
                sp += 1;
            }
        }
    }
    visited
}

const EMPTY: LodNode = LodNode {
    shell: 0,
    error: 0.0,
    lo: glam::Vec3::ZERO,
    hi: glam::Vec3::ZERO,
    first: 0,
    count: 0,
};

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::{build_patches, quad_grid_mesh};
    use crate::math::Rng;
    use crate::patches::MapOptions;

    /// A grid of `nx * ny` quads over a smooth hill, `tiles` per patch.
    fn hill(nx: u32, ny: u32, tiles: f64) -> Vec<Patch> {
        let mesh = quad_grid_mesh(nx, ny, (4.0, 3.0), |x, y| {
            0.4 * (1.3 * x).sin() * (0.9 * y).cos()
        });
        let options = MapOptions {
            height: 0.1,
            tiles: DVec2::splat(tiles),
            ..Default::default()
        };
        build_patches(&mesh, &options).unwrap().0.patches
    }

    /// The one tree over `patches` (a grid): its nodes, inner shells and root.
    fn tree_of(patches: &[Patch]) -> (Vec<LodNode>, Vec<Patch>, u32) {
        let mut nodes = Vec::new();
        let trees = build_trees(patches, 0, &mut nodes);
        assert_eq!(trees.roots.len(), 1, "one tree");
        assert!(trees.in_tree.iter().all(|&t| t));
        (nodes, trees.patches, trees.roots[0])
    }

    #[test]
    fn every_node_is_within_its_error_of_the_patches_below_it() {
        // Random points of random patches under each node: the node's shell at the same shell
        // coordinates is within the node's error (the corner bound holds inside), texel
        // coordinates included; errors grow up the tree; the leaves are the patches, once each.
        let patches = hill(24, 17, 1.0);
        let (nodes, extra, root) = tree_of(&patches);
        let shell = |i: u32| {
            if (i as usize) < patches.len() {
                patches[i as usize]
            } else {
                extra[i as usize - patches.len()]
            }
        };
        let mut rng = Rng::new(9);
        let mut leaves = vec![0u32; patches.len()];
        // (node, cells i0..i1 x j0..j1) down the tree, in the grid's cell coordinates.
        let mut stack = vec![(root, (0usize, 24usize, 0usize, 17usize))];
        let mut checked = 0;
        while let Some((n, (i0, i1, j0, j1))) = stack.pop() {
            let node = nodes[n as usize];
            if node.count == 0 {
                assert_eq!((i1 - i0, j1 - j0), (1, 1));
                leaves[node.shell as usize] += 1;
                assert_eq!(node.shell as usize, j0 * 24 + i0, "leaf order");
                continue;
            }
            let m = shell(node.shell);
            let (k, l) = ((i1 - i0) as f64, (j1 - j0) as f64);
            let tile = (m.p[1] - m.p[0]).length() / (m.st[1] - m.st[0]).length();
            for _ in 0..64 {
                let i = i0 + (rng.range(0.0, 1.0) * k) as usize;
                let j = j0 + (rng.range(0.0, 1.0) * l) as usize;
                let q = &patches[j * 24 + i];
                let (u, v, w) = (
                    rng.range(0.0, 1.0),
                    rng.range(0.0, 1.0),
                    rng.range(0.0, 1.0),
                );
                let (uu, vv) = (((i - i0) as f64 + u) / k, ((j - j0) as f64 + v) / l);
                let e = (q.map(u, v, w) - m.map(uu, vv, w)).length();
                assert!(
                    e <= node.error * (1.0 + 1e-9) + 1e-12,
                    "{e} > {}",
                    node.error
                );
                // Texel coordinates up to whole tiles (no UVs: one tile per patch, shifted).
                let d = q.texel_st(u, v) - m.texel_st(uu, vv);
                let d = d - d.round();
                assert!(d.length() * tile <= node.error + 1e-9, "texel offset {d}");
                checked += 1;
            }
            let child_ranges = quarters((i0, i1, j0, j1));
            assert_eq!(child_ranges.len(), node.count as usize);
            for (c, range) in (node.first..node.first + node.count).zip(child_ranges) {
                let child = nodes[c as usize];
                assert!(child.error <= node.error, "errors grow up the tree");
                assert!(
                    child.lo.cmpge(node.lo).all() && child.hi.cmple(node.hi).all(),
                    "boxes nest"
                );
                stack.push((c, range));
            }
        }
        assert!(checked > 1000);
        assert!(leaves.iter().all(|&n| n == 1), "every patch is one leaf");
        // The hill is curved: the root's error is a real bound, not zero.
        assert!(nodes[root as usize].error > 0.01);
    }

    #[test]
    fn texel_coordinates_that_do_not_continue_give_no_tree() {
        // Without UVs, 1.5 tiles per patch: each patch restarts the texel, so no node could
        // carry it across them.
        let mut patches = hill(6, 5, 1.0);
        for q in &mut patches {
            q.st = [
                DVec2::ZERO,
                DVec2::new(1.5, 0.0),
                DVec2::new(1.5, 1.5),
                DVec2::new(0.0, 1.5),
            ];
        }
        let mut nodes = Vec::new();
        let none = build_trees(&patches, 0, &mut nodes);
        assert!(none.roots.is_empty() && none.in_tree.iter().all(|&t| !t) && nodes.is_empty());
        // Whole tiles per patch restart it too, but up to whole tiles it continues.
        for q in &mut patches {
            q.st = [
                DVec2::ZERO,
                DVec2::new(2.0, 0.0),
                DVec2::new(2.0, 1.0),
                DVec2::new(0.0, 1.0),
            ];
        }
        assert_eq!(build_trees(&patches, 0, &mut nodes).roots.len(), 1);
    }
}
