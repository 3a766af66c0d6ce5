//! Filtering the leaves up the octree (paper §3.3; DESIGN.md, "Filtering up the octree"), and
//! the bake of a mesh (voxelize, then filter). The structure it fills is `texel::octree`.
//!
//! Parent from its 8 children: ellipsoid by a `FilterRule`, normalised; density such that the
//! parent's extinction averaged over all directions is the children's mean (empty children
//! count as 0); albedo the density-weighted mean. Subtrees that are empty are not stored;
//! subtrees that are uniform collapse into one terminal node (exactly by default, or within a
//! stated tolerance, see `BuildOptions::tolerance`). Coarse nodes' extinction is then
//! calibrated against the source triangles (`calibrate`).

pub mod calibrate;

use crate::ellipsoid::Ellipsoid;
use crate::error::{Error, Result};
use crate::math::Sym3;
use crate::texel::leaves::Leaves;
use crate::texel::octree::{FilterRule, Octree, Voxel, first_children};
use glam::{DVec3, Vec3};
use rayon::prelude::*;
use std::f64::consts::PI;

/// Combine weighted ellipsoids by `rule`. Not normalised: for unit-area inputs the result's
/// apparent surface is the rule's estimate of the weighted mean apparent surface.
pub fn combine(rule: FilterRule, children: &[(f64, Ellipsoid)]) -> Ellipsoid {
    let total: f64 = children.iter().map(|c| c.0).sum();
    if total.is_nan() || total <= 0.0 {
        return Ellipsoid::sphere();
    }
    let mean = |f: &dyn Fn(&Ellipsoid) -> Sym3| {
        let mut m = Sym3::ZERO;
        for (w, e) in children {
            m.add_scaled(&f(e), *w / total);
        }
        m
    };
    match rule {
        FilterRule::Neyret => Ellipsoid::from_q_inv(&mean(&|e| e.q_inv())),
        FilterRule::Sggx => Ellipsoid::from_sggx(&mean(&|e| e.sggx())),
        FilterRule::SggxReproject => {
            let s = mean(&|e| e.sggx());
            let (_, basis) = s.eigen();
            let mut p = DVec3::ZERO;
            for (w, e) in children {
                for i in 0..3 {
                    p[i] += w / total * e.projected_area(basis.col(i)) / PI;
                }
            }
            Ellipsoid::from_axis_areas(basis, p)
        }
    }
}

/// The parent of up to 8 children (absent ones count as empty).
pub fn filter(rule: FilterRule, children: &[Voxel]) -> Voxel {
    let mut rho = 0.0f64;
    let mut albedo = DVec3::ZERO;
    let mut weighted = Vec::with_capacity(children.len());
    for c in children {
        let w = c.rho as f64;
        rho += w;
        albedo += Vec3::from_array(c.albedo).as_dvec3() * w;
        weighted.push((w, c.ellipsoid.to_ellipsoid()));
    }
    let combined = combine(rule, &weighted);
    let ellipsoid = combined.normalised();
    // Conserve the direction-mean extinction: the normalisation (mean over the parent's own
    // axes) is not rotation invariant, so the parent's density carries the ratio of the
    // children's mean apparent surface over all directions to the parent's.
    let conserve = if rho > 0.0 {
        let children: f64 = weighted
            .iter()
            .map(|(w, e)| w * e.mean_projected_area())
            .sum();
        children / rho / ellipsoid.mean_projected_area()
    } else {
        1.0
    };
    Voxel {
        rho: (rho * conserve / 8.0) as f32,
        albedo: if rho > 0.0 {
            (albedo / rho).as_vec3().to_array()
        } else {
            [0.0; 3]
        },
        ellipsoid: ellipsoid.to_stored(),
    }
}

/// The ranges of leaf values a terminal node stands for (for the lossy merge's bound).
#[derive(Debug, Clone, Copy)]
struct Spread {
    rho: (f32, f32),
    albedo: ([f32; 3], [f32; 3]),
    /// Upper bound of `|| S_leaf^1/2 - S_node^1/2 ||_F` over the leaves below.
    sggx: f64,
}

impl Spread {
    fn exact(v: &Voxel) -> Spread {
        Spread {
            rho: (v.rho, v.rho),
            albedo: (v.albedo, v.albedo),
            sggx: 0.0,
        }
    }
}

#[derive(Debug, Clone, Copy)]
pub struct BuildOptions {
    pub rule: FilterRule,
    /// 0 merges only identical subtrees. `t > 0` merges a subtree into one node when every leaf
    /// below keeps density within a relative `t`, albedo within `t` per channel, and apparent
    /// surface `sigma(w)` within `t` in every direction `w` of the stored node's.
    pub tolerance: f64,
    /// Calibrate internal nodes' extinction against the source triangles (`calibrate`).
    pub calibrate: bool,
    /// Against the chains of cells through each node, not its own cell alone
    /// (`calibrate::calibrate_with`).
    pub chains: bool,
}

impl Default for BuildOptions {
    fn default() -> Self {
        BuildOptions {
            rule: FilterRule::SggxReproject,
            tolerance: 0.0,
            calibrate: true,
            chains: false,
        }
    }
}

/// Per node during the build: its key at its level, payload, and whether it is terminal.
#[derive(Clone, Copy)]
struct Work {
    key: u32,
    voxel: Voxel,
    terminal: bool,
    spread: Spread,
    /// Child range in the level below (empty for leaves).
    children: (u32, u32),
    kept: bool,
    /// Occlusion factor (see `Octree::occlusion`).
    k: f32,
}

/// Filter the leaves up to the root.
pub fn build(leaves: &Leaves, options: &BuildOptions) -> Result<Octree> {
    if !(options.tolerance >= 0.0 && options.tolerance.is_finite()) {
        return Err(Error::usage(format!(
            "--tolerance {} must be a finite number >= 0",
            options.tolerance
        )));
    }
    let depth = leaves.resolution.trailing_zeros() as usize;
    let mut levels: Vec<Vec<Work>> = vec![Vec::new(); depth + 1];
    levels[depth] = leaves
        .leaves
        .iter()
        .map(|l| {
            let v = Voxel::from_leaf(l);
            Work {
                key: l.key,
                voxel: v,
                terminal: true,
                spread: Spread::exact(&v),
                children: (0, 0),
                kept: true,
                k: 1.0,
            }
        })
        .collect();

    // Filter level by level, from the leaves up.
    for level in (0..depth).rev() {
        let (upper, lower) = levels.split_at_mut(level + 1);
        let children = &mut lower[0];
        let mut starts = Vec::new();
        for (i, c) in children.iter().enumerate() {
            if i == 0 || children[i - 1].key >> 3 != c.key >> 3 {
                starts.push(i as u32);
            }
        }
        starts.push(children.len() as u32);
        let parents: Vec<Work> = starts
            .par_windows(2)
            .map(|w| {
                let child_size = 1.0 / (1u64 << (level + 1)) as f64;
                parent_of(
                    &children[w[0] as usize..w[1] as usize],
                    w[0],
                    child_size,
                    options,
                )
            })
            .collect();
        for p in &parents {
            if p.terminal {
                for c in &mut children[p.children.0 as usize..p.children.1 as usize] {
                    c.kept = false;
                }
            }
        }
        upper[level] = parents;
    }

    // A texel with no leaves still has a root: empty and terminal.
    if levels[0].is_empty() {
        let empty = Voxel {
            rho: 0.0,
            albedo: [0.0; 3],
            ellipsoid: Ellipsoid::sphere().to_stored(),
        };
        levels[0].push(Work {
            key: 0,
            voxel: empty,
            terminal: true,
            spread: Spread::exact(&empty),
            children: (0, 0),
            kept: true,
            k: 1.0,
        });
    }

    // Emit the kept nodes level by level; a kept node's children are all kept unless it is
    // terminal, so the order within a level stays Morton order.
    let mut octree = Octree {
        resolution: leaves.resolution,
        cyclic: leaves.cyclic,
        solid: leaves.solid,
        bounds: leaves.bounds,
        rule: options.rule,
        tolerance: options.tolerance,
        leaf_count: leaves.leaves.len() as u64,
        level_counts: Vec::with_capacity(depth + 1),
        masks: Vec::new(),
        nodes: Vec::new(),
        first_child: Vec::new(),
        source: leaves.source.clone(),
        occlusion: Vec::new(),
        extinction: Vec::new(),
    };
    for level in 0..=depth {
        let below = levels.get(level + 1);
        let mut count = 0u32;
        for w in levels[level].iter().filter(|w| w.kept) {
            let mut mask = 0u8;
            if let (false, Some(below)) = (w.terminal, below) {
                for c in &below[w.children.0 as usize..w.children.1 as usize] {
                    mask |= 1 << (c.key & 7);
                }
            }
            octree.masks.push(mask);
            octree.nodes.push(w.voxel);
            octree.occlusion.push(w.k);
            count += 1;
        }
        octree.level_counts.push(count);
    }
    octree.first_child = first_children(&octree.masks);
    if options.calibrate && !leaves.alpha_cut {
        octree.extinction = crate::filter::calibrate::calibrate_with(&octree, options.chains).0;
    }
    Ok(octree)
}

/// Voxelize a mesh and filter the leaves: `vtex bake` in memory.
pub fn bake(
    mesh: &crate::mesh::Mesh,
    voxel: &crate::voxelize::VoxelizeOptions,
    options: &BuildOptions,
) -> Result<(Octree, crate::voxelize::VoxelizeStats)> {
    let (leaves, stats) = crate::voxelize::voxelize(mesh, voxel, &crate::progress::Silent)?;
    Ok((build(&leaves, options)?, stats))
}

/// The parent of one group of siblings (all with the same `key >> 3`).
fn parent_of(group: &[Work], first: u32, child_size: f64, options: &BuildOptions) -> Work {
    let voxels: Vec<Voxel> = group.iter().map(|c| c.voxel).collect();
    let full = group.len() == 8 && group.iter().all(|c| c.terminal);
    let mut work = Work {
        key: group[0].key >> 3,
        voxel: voxels[0],
        terminal: false,
        spread: Spread::exact(&voxels[0]),
        children: (first, first + group.len() as u32),
        kept: true,
        k: group[0].k,
    };
    // Identical terminal children: the parent is the child itself, exactly.
    if full
        && group
            .iter()
            .all(|c| c.voxel.same_bits(&group[0].voxel) && c.k == group[0].k)
    {
        work.terminal = true;
        work.spread = union_spread(group, &work.voxel);
        return work;
    }
    work.voxel = filter(options.rule, &voxels);
    work.k = occlusion_factor(group, child_size);
    if full && options.tolerance > 0.0 {
        work.spread = match merged_spread(group, &work.voxel, options.tolerance) {
            Some(spread) => {
                work.terminal = true;
                spread
            }
            None => work.spread,
        };
    }
    work
}

/// The factor `k <= 1` by which a parent's mean density must be scaled so that its optical
/// depth across the cell along each axis, `k rho sigma L`, gives the children's mean
/// transmittance rather than their mean optical depth (by Jensen's inequality the mean of
/// `exp(-d)` exceeds `exp(-mean d)`: averaging densities over-occludes, most for opaque voxels
/// beside empty ones). Along axis `a` the cell is 4 columns of 2 children; the children's own
/// factors `k_c` are used, so the correction composes up the levels. `k = sum_a D_a / sum_a M_a`
/// with `D_a = -ln(mean over columns of exp(-column depth))` and `M_a` the mean column depth.
fn occlusion_factor(group: &[Work], child_size: f64) -> f32 {
    let mut depth = [[0.0f64; 8]; 3];
    for c in group {
        let e = c.voxel.ellipsoid.to_ellipsoid();
        for (a, axis) in [DVec3::X, DVec3::Y, DVec3::Z].into_iter().enumerate() {
            depth[a][(c.key & 7) as usize] =
                c.k as f64 * c.voxel.rho as f64 * e.projected_area(axis) * child_size;
        }
    }
    let (mut d_sum, mut m_sum) = (0.0, 0.0);
    for (a, d) in depth.iter().enumerate() {
        let bit = 1usize << a;
        // Mean opacity 1 - exp(-d) by expm1, so thin media keep their precision.
        let mut mean_opacity = 0.0;
        let mut mean_d = 0.0;
        for o in (0..8).filter(|o| o & bit == 0) {
            let column = d[o] + d[o | bit];
            mean_opacity += -(-column).exp_m1() / 4.0;
            mean_d += column / 4.0;
        }
        d_sum += -(-mean_opacity.min(1.0 - 1e-300)).ln_1p();
        m_sum += mean_d;
    }
    if m_sum > 0.0 {
        (d_sum / m_sum).clamp(1e-6, 1.0) as f32
    } else {
        1.0
    }
}

/// The spread of the leaves below `group` once merged into `parent`.
fn union_spread(group: &[Work], parent: &Voxel) -> Spread {
    let mut s = Spread::exact(parent);
    // sigma(w) = pi |S^1/2 w|, so |sigma_a(w) - sigma_b(w)| <= pi || S_a^1/2 - S_b^1/2 ||_2 for
    // every w; the Frobenius norm bounds that and obeys the triangle inequality across levels.
    let sp = sqrt_sggx(&parent.ellipsoid.to_ellipsoid());
    for c in group {
        s.rho.0 = s.rho.0.min(c.spread.rho.0);
        s.rho.1 = s.rho.1.max(c.spread.rho.1);
        for i in 0..3 {
            s.albedo.0[i] = s.albedo.0[i].min(c.spread.albedo.0[i]);
            s.albedo.1[i] = s.albedo.1[i].max(c.spread.albedo.1[i]);
        }
        let d = sqrt_sggx(&c.voxel.ellipsoid.to_ellipsoid());
        let mut frob = 0.0;
        for (i, (a, b)) in d.0.iter().zip(sp.0.iter()).enumerate() {
            let w = if i < 3 { 1.0 } else { 2.0 };
            frob += w * (a - b) * (a - b);
        }
        let dev = if c.voxel.same_bits(parent) {
            0.0
        } else {
            frob.sqrt()
        };
        s.sggx = s.sggx.max(c.spread.sggx + dev);
    }
    s
}

/// The spread of a merge of `group` into `parent`, if it stays within `t`.
fn merged_spread(group: &[Work], parent: &Voxel, t: f64) -> Option<Spread> {
    let s = union_spread(group, parent);
    let rho = parent.rho as f64;
    let rho_ok = (s.rho.1 as f64 - rho).max(rho - s.rho.0 as f64) <= t * rho;
    let albedo_ok = (0..3).all(|i| {
        let a = parent.albedo[i] as f64;
        (s.albedo.1[i] as f64 - a).max(a - s.albedo.0[i] as f64) <= t
    });
    (rho_ok && albedo_ok && s.sggx <= t / PI).then_some(s)
}

/// `S^1/2 = R diag(l2 l3, l1 l3, l1 l2) R^T`.
fn sqrt_sggx(e: &Ellipsoid) -> Sym3 {
    Sym3::from_eigen(&e.basis, e.axis_areas())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Rng;
    use crate::math::hemisphere_directions;
    use crate::texel::leaves::Leaf;
    use crate::texel::leaves::{DensityMode, morton_encode};
    use glam::DMat3;

    fn random_voxel(rng: &mut Rng) -> Voxel {
        let a = rng.unit_vector();
        let b = (rng.unit_vector().cross(a)).normalize();
        let basis = DMat3::from_cols(a, b, a.cross(b));
        let p = DVec3::new(
            rng.range(0.01, 1.0),
            rng.range(0.01, 1.0),
            rng.range(0.01, 1.0),
        );
        Voxel {
            rho: rng.range(0.1, 50.0) as f32,
            albedo: [
                rng.next_f64() as f32,
                rng.next_f64() as f32,
                rng.next_f64() as f32,
            ],
            ellipsoid: Ellipsoid::from_axis_areas(basis, p)
                .normalised()
                .to_stored(),
        }
    }

    fn disk(n: DVec3) -> Ellipsoid {
        let t = n.any_orthonormal_vector();
        Ellipsoid {
            basis: DMat3::from_cols(n, t, n.cross(t)),
            lengths: DVec3::new(1e-7, 1.0, 1.0),
        }
    }

    #[test]
    fn identical_children_filter_to_themselves_under_every_rule() {
        let mut rng = Rng::new(21);
        for _ in 0..200 {
            let v = random_voxel(&mut rng);
            let e = v.ellipsoid.to_ellipsoid();
            for rule in FilterRule::all() {
                for count in [1usize, 3, 8] {
                    let p = filter(rule, &vec![v; count]);
                    let pe = p.ellipsoid.to_ellipsoid();
                    for _ in 0..8 {
                        let w = rng.unit_vector();
                        let (a, b) = (e.projected_area(w), pe.projected_area(w));
                        assert!((a - b).abs() < 1e-6 * a.max(1.0), "{rule:?}: {a} vs {b}");
                    }
                    for i in 0..3 {
                        assert!((p.albedo[i] - v.albedo[i]).abs() < 1e-6);
                    }
                }
            }
        }
    }

    /// `rho` times the apparent surface averaged over all directions.
    fn mean_extinction(v: &Voxel) -> f64 {
        v.rho as f64 * v.ellipsoid.to_ellipsoid().mean_projected_area()
    }

    #[test]
    fn parents_keep_the_childrens_mean_extinction_over_all_directions() {
        // 1 to 8 random children (empty ones count as 0), every rule: the parent's extinction
        // averaged over the sphere is the children's sum over 8, to f32 precision. The old
        // plain-mean density lost a third of it on randomly oriented discs.
        let mut rng = Rng::new(22);
        for _ in 0..50 {
            for count in 1..=8 {
                let kids: Vec<Voxel> = (0..count).map(|_| random_voxel(&mut rng)).collect();
                let want = kids.iter().map(mean_extinction).sum::<f64>() / 8.0;
                for rule in FilterRule::all() {
                    let got = mean_extinction(&filter(rule, &kids));
                    assert!(
                        (got - want).abs() < 1e-5 * want,
                        "{rule:?}: {got} vs {want}"
                    );
                }
            }
        }
    }

    #[test]
    fn albedo_is_the_density_weighted_mean_of_the_children() {
        let mut rng = Rng::new(23);
        for count in 1..=8 {
            let kids: Vec<Voxel> = (0..count).map(|_| random_voxel(&mut rng)).collect();
            let total: f64 = kids.iter().map(|k| k.rho as f64).sum();
            for rule in FilterRule::all() {
                let p = filter(rule, &kids);
                for c in 0..3 {
                    let want: f64 = kids
                        .iter()
                        .map(|k| k.rho as f64 * k.albedo[c] as f64)
                        .sum::<f64>()
                        / total;
                    assert!((p.albedo[c] as f64 - want).abs() < 1e-6, "{rule:?}");
                }
            }
        }
    }

    #[test]
    fn parents_follow_the_leaves_extinction_in_every_direction_on_fixtures() {
        // Per direction (64 over the hemisphere), the default rule's parents against the exact
        // mean of the leaves below: the mean relative L1 error at every level within 0.03 (what
        // `formats/vtex.md` states; measured 0.002-0.027 at N = 64).
        let dirs = hemisphere_directions(64);
        for (name, cyclic) in [("lawn.obj", true), ("hair.obj", true), ("bush.obj", false)] {
            let leaves = crate::voxelize::fixture_leaves(name, 32, cyclic);
            for e in rule_error(&leaves, FilterRule::SggxReproject, &dirs) {
                assert!(e.mean <= 0.03, "{name} L{}: {}", e.level, e.mean);
            }
        }
    }

    #[test]
    fn two_perpendicular_disks_give_design_numbers() {
        // DESIGN.md: mean projected area / pi along (x, y, z) of two unit disks with normals x, y:
        // true (0.5, 0.5, 0); mean S (0.71, 0.71, 0); mean Q^-1 (0.71, 0.71, 0.5).
        let kids = [(1.0, disk(DVec3::X)), (1.0, disk(DVec3::Y))];
        let s2 = std::f64::consts::FRAC_1_SQRT_2;
        let cases = [
            (FilterRule::Neyret, [s2, s2, 0.5]),
            (FilterRule::Sggx, [s2, s2, 0.0]),
            (FilterRule::SggxReproject, [0.5, 0.5, 0.0]),
        ];
        for (rule, want) in cases {
            let e = combine(rule, &kids);
            for (axis, w) in [DVec3::X, DVec3::Y, DVec3::Z].into_iter().zip(want) {
                let got = e.projected_area(axis) / PI;
                // The disks are 1e-7 thick and the floor keeps areas >= 1e-3 of the largest.
                assert!(
                    (got - w).abs() < 2e-3,
                    "{rule:?} along {axis}: {got} vs {w}"
                );
            }
        }
    }

    fn leaves_of(voxels: &[(u32, u32, u32, Voxel)], n: u32) -> Leaves {
        let mut leaves: Vec<Leaf> = voxels
            .iter()
            .map(|&(x, y, z, v)| Leaf {
                key: morton_encode(x, y, z),
                rho: v.rho,
                area: 0.0,
                albedo: v.albedo,
                ellipsoid: v.ellipsoid,
            })
            .collect();
        leaves.sort_by_key(|l| l.key);
        Leaves {
            resolution: n,
            bounds: (DVec3::ZERO, DVec3::ONE),
            cyclic: false,
            solid: false,
            alpha_cut: false,
            density: DensityMode::Coverage,
            leaves,
            source: Vec::new(),
        }
    }

    #[test]
    fn uniform_and_empty_subtrees_collapse() {
        let mut rng = Rng::new(23);
        let v = random_voxel(&mut rng);
        // A full uniform 8^3 grid collapses to one root node.
        let mut all = Vec::new();
        for z in 0..8 {
            for y in 0..8 {
                for x in 0..8 {
                    all.push((x, y, z, v));
                }
            }
        }
        let t = build(&leaves_of(&all, 8), &BuildOptions::default()).expect("builds");
        assert_eq!(t.stored_nodes(), 1);
        assert_eq!(t.masks[0], 0);
        assert!(t.nodes[0].same_bits(&v));
        // One non-uniform voxel keeps exactly its path: root + 7 siblings' uniform subtrees...
        all[0].3 = random_voxel(&mut rng);
        let t = build(&leaves_of(&all, 8), &BuildOptions::default()).expect("builds");
        // Root (1) + level 1: 8 nodes, 7 uniform + 1 internal; level 2: 8, 7 uniform + 1
        // internal; level 3: 8 leaves.
        assert_eq!(t.level_counts, vec![1, 8, 8, 8]);
        // A single leaf in an empty 16^3 grid: one node per level.
        let t = build(&leaves_of(&[(3, 9, 14, v)], 16), &BuildOptions::default()).expect("builds");
        assert_eq!(t.level_counts, vec![1, 1, 1, 1, 1]);
        let (node, level) = t.lookup(4, 3, 9, 14).expect("stored");
        assert_eq!(level, 4);
        assert!(t.nodes[node].same_bits(&v));
        assert!(t.lookup(4, 3, 9, 13).is_none());
        assert_eq!(t.nodes[0].rho, (v.rho as f64 / 8f64.powi(4)) as f32);
    }

    #[test]
    fn lookup_finds_every_leaf() {
        let mut rng = Rng::new(24);
        let n = 32;
        let mut vox = Vec::new();
        for _ in 0..2000 {
            let (x, y, z) = (
                (rng.next_u64() % n as u64) as u32,
                (rng.next_u64() % n as u64) as u32,
                (rng.next_u64() % n as u64) as u32,
            );
            vox.push((x, y, z, random_voxel(&mut rng)));
        }
        vox.sort_by_key(|v| morton_encode(v.0, v.1, v.2));
        vox.dedup_by_key(|v| morton_encode(v.0, v.1, v.2));
        let t = build(&leaves_of(&vox, n), &BuildOptions::default()).expect("builds");
        for (x, y, z, v) in &vox {
            let (node, level) = t.lookup(5, *x, *y, *z).expect("stored");
            assert_eq!(level, 5);
            assert!(t.nodes[node].same_bits(v));
        }
    }

    #[test]
    fn lossy_merge_respects_its_bound() {
        // A grid of voxels that vary slightly: with tolerance t every leaf is represented by its
        // terminal node within the stated bounds, and more nodes collapse than with t = 0.
        let mut rng = Rng::new(25);
        let base = random_voxel(&mut rng);
        let e = base.ellipsoid.to_ellipsoid();
        let n = 16;
        let mut vox = Vec::new();
        for z in 0..n {
            for y in 0..n {
                for x in 0..n {
                    let mut v = base;
                    v.rho *= 1.0 + 0.004 * rng.range(-1.0, 1.0) as f32;
                    v.albedo[0] =
                        (v.albedo[0] + 0.002 * rng.range(-1.0, 1.0) as f32).clamp(0.0, 1.0);
                    let p = e.axis_areas() * DVec3::new(1.0 + 0.003 * rng.next_f64(), 1.0, 1.0);
                    v.ellipsoid = Ellipsoid::from_axis_areas(e.basis, p)
                        .normalised()
                        .to_stored();
                    vox.push((x, y, z, v));
                }
            }
        }
        let leaves = leaves_of(&vox, n);
        let exact = build(&leaves, &BuildOptions::default()).expect("builds");
        let t = 0.02;
        let lossy = build(
            &leaves,
            &BuildOptions {
                tolerance: t,
                ..Default::default()
            },
        )
        .expect("builds");
        assert!(
            lossy.stored_nodes() < exact.stored_nodes() / 10,
            "{} vs {}",
            lossy.stored_nodes(),
            exact.stored_nodes()
        );
        for (x, y, z, v) in &vox {
            let (node, _) = lossy.lookup(4, *x, *y, *z).expect("covered");
            let s = lossy.nodes[node];
            assert!(((v.rho - s.rho) as f64).abs() <= t * s.rho as f64 + 1e-6);
            for i in 0..3 {
                assert!(((v.albedo[i] - s.albedo[i]) as f64).abs() <= t + 1e-6);
            }
            let (a, b) = (v.ellipsoid.to_ellipsoid(), s.ellipsoid.to_ellipsoid());
            for _ in 0..16 {
                let w = rng.unit_vector();
                assert!((a.projected_area(w) - b.projected_area(w)).abs() <= t + 1e-5);
            }
        }
    }

    #[test]
    fn occlusion_factor_restores_mean_transmittance() {
        // One isotropic (sphere) child of density rho in an otherwise empty 2^3 block: along any
        // axis one column of four holds it, so the mean transmittance across the block is
        // (3 + exp(-rho h)) / 4 with h the child size; the parent's k rho_p sigma 2h must give it.
        let sphere = Ellipsoid::sphere();
        let v = Voxel {
            rho: 40.0,
            albedo: [0.5; 3],
            ellipsoid: sphere.to_stored(),
        };
        let t = build(&leaves_of(&[(0, 0, 0, v)], 2), &BuildOptions::default()).expect("builds");
        let h = 0.5;
        let want_t = (3.0 + (-(40.0f64) * h).exp()) / 4.0;
        let (k, rho) = (t.occlusion[0] as f64, t.nodes[0].rho as f64);
        let sigma = t.nodes[0].ellipsoid.to_ellipsoid().projected_area(DVec3::X);
        let got_t = (-k * rho * sigma * 2.0 * h).exp();
        assert!((got_t - want_t).abs() < 1e-6, "{got_t} vs {want_t}");
        assert!(k < 1.0 && t.occlusion[1] == 1.0, "leaves keep k = 1");
        // A uniform block is linear: k stays 1.
        let mut all = Vec::new();
        for z in 0..4 {
            for y in 0..4 {
                for x in 0..4 {
                    all.push((x, y, z, v));
                }
            }
        }
        let u = build(&leaves_of(&all, 4), &BuildOptions::default()).expect("builds");
        assert_eq!(u.occlusion, vec![1.0]);
    }

    #[test]
    fn first_children_follow_the_masks() {
        // Root with children in octants 0 and 5; first of those with octants 1, 2, 3.
        let masks = [0b0010_0001u8, 0b0000_1110, 0, 0, 0, 0];
        assert_eq!(first_children(&masks), vec![1, 3, 6, 6, 6, 6]);
    }
}

/// How well a rule's parents reproduce the true extinction of the leaves below them.
#[derive(Debug, Clone, PartialEq)]
pub struct RuleError {
    pub level: usize,
    pub parents: usize,
    /// Mean over parents of `sum_w |approx(w) - exact(w)| / sum_w exact(w)`.
    pub mean: f64,
    /// The worst parent's value of the same.
    pub max: f64,
}

/// Measure `rule` against the exact answer, level by level: the exact extinction of a node
/// along `w` is the mean over the leaves below it of `rho sigma(w)` (empty leaves count 0);
/// the rule's is the parent's `rho sigma_parent(w)`, filtered from its children as `build` does
/// (without collapsing, so every parent counts).
pub fn rule_error(leaves: &Leaves, rule: FilterRule, directions: &[DVec3]) -> Vec<RuleError> {
    let depth = leaves.resolution.trailing_zeros() as usize;
    let d = directions.len();
    let extinction = |v: &Voxel| -> Vec<f32> {
        let e = v.ellipsoid.to_ellipsoid();
        directions
            .iter()
            .map(|&w| (v.rho as f64 * e.projected_area(w)) as f32)
            .collect()
    };
    let mut keys: Vec<u32> = leaves.leaves.iter().map(|l| l.key).collect();
    let mut voxels: Vec<Voxel> = leaves.leaves.iter().map(Voxel::from_leaf).collect();
    let mut exact: Vec<f32> = voxels.par_iter().flat_map_iter(extinction).collect();
    let mut out = Vec::new();
    for level in (0..depth).rev() {
        let mut starts = Vec::new();
        for i in 0..keys.len() {
            if i == 0 || keys[i - 1] >> 3 != keys[i] >> 3 {
                starts.push(i);
            }
        }
        starts.push(keys.len());
        let parents: Vec<(u32, Voxel, Vec<f32>, f64)> = starts
            .par_windows(2)
            .map(|w| {
                let p = filter(rule, &voxels[w[0]..w[1]]);
                let mut ex = vec![0f32; d];
                for c in w[0]..w[1] {
                    for k in 0..d {
                        ex[k] += exact[c * d + k] / 8.0;
                    }
                }
                let approx = extinction(&p);
                let num: f64 = approx
                    .iter()
                    .zip(&ex)
                    .map(|(a, b)| (a - b).abs() as f64)
                    .sum();
                let den: f64 = ex.iter().map(|&x| x as f64).sum();
                (
                    keys[w[0]] >> 3,
                    p,
                    ex,
                    if den > 0.0 { num / den } else { 0.0 },
                )
            })
            .collect();
        let errs: Vec<f64> = parents.iter().map(|p| p.3).collect();
        out.push(RuleError {
            level,
            parents: parents.len(),
            mean: errs.iter().sum::<f64>() / errs.len().max(1) as f64,
            max: errs.iter().fold(0.0, |a, &b| a.max(b)),
        });
        keys = parents.iter().map(|p| p.0).collect();
        voxels = parents.iter().map(|p| p.1).collect();
        exact = parents.into_iter().flat_map(|p| p.2).collect();
    }
    out
}
