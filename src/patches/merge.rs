//! Merging shells that together are one: a run of neighbour patches whose shell maps are the
//! same affine map (flat parallelograms of equal size and orientation, equal corner normals and
//! heights, texel coordinates continuing across them up to whole tiles) is one shell whose
//! texel coordinates span the run's tiles. A ray then crosses one pair of faces where it
//! crossed one per patch, so a field of small shells costs what one shell of many tiles costs.
//!
//! The merge is exact: an affine map restricted to a sub-parallelogram is the sub-patch's own
//! map, and a straight world ray stays straight in texture space in both, so the walk sees the
//! same medium (up to the rounding of the corners, at most `REL_TOL` of the coordinates).
//! Curved or perturbed patch sets keep their patches; merging them would need an approximate
//! shell hierarchy chosen by footprint (not built).

use super::patch::Patch;
use glam::{DVec2, DVec3};
use std::collections::HashMap;

/// Tolerance on positions and texel coordinates, relative to their magnitude: 8 f32 roundings.
/// Neighbour corners of a regular grid stored in f32 differ from exact arithmetic by that much.
const REL_TOL: f64 = 1e-6;

/// The most tiles a merged shell spans along each side (a ray's walk through one shell
/// crosses every tile it passes; see `map::MAX_TILE_SPAN`).
const MAX_SPAN: f64 = super::MAX_TILE_SPAN;

type Key = ([u64; 3], [u64; 3]);

fn key(a: DVec3, b: DVec3) -> Key {
    (
        a.to_array().map(f64::to_bits),
        b.to_array().map(f64::to_bits),
    )
}

fn close3(a: DVec3, b: DVec3, tol: f64) -> bool {
    (a - b).abs().max_element() <= tol
}

fn close2(a: DVec2, b: DVec2, tol: f64) -> bool {
    (a - b).abs().max_element() <= tol
}

/// Whether `d` is a whole number of tiles (both coordinates), within `tol`.
fn whole(d: DVec2, tol: f64) -> bool {
    (d - d.round()).abs().max_element() <= tol
}

/// Tolerances for a patch set: positions and texel coordinates.
struct Tol {
    p: f64,
    st: f64,
}

/// Whether the patch's shell map is affine: a parallelogram base, one normal and one height at
/// every corner, and a parallelogram of texel coordinates.
fn affine(q: &Patch, tol: &Tol) -> bool {
    let n_bits = |i: usize| q.n[i].to_array().map(f64::to_bits);
    (1..4).all(|i| n_bits(i) == n_bits(0) && q.h[i].to_bits() == q.h[0].to_bits())
        && close3(q.p[0] + q.p[2], q.p[1] + q.p[3], 2.0 * tol.p)
        && close2(q.st[0] + q.st[2], q.st[1] + q.st[3], 2.0 * tol.st)
}

/// Whether a shell map is affine within rounding (a flat parallelogram base, one normal and
/// height, a parallelogram of texel coordinates): its Jacobian is the same everywhere.
pub fn is_affine(q: &Patch) -> bool {
    let (mut p_mag, mut st_mag) = (0.0f64, 0.0f64);
    for c in 0..4 {
        p_mag = p_mag.max(q.p[c].abs().max_element());
        st_mag = st_mag.max(q.st[c].abs().max_element());
    }
    affine(q, &tolerances(p_mag, st_mag))
}

fn tolerances(p_mag: f64, st_mag: f64) -> Tol {
    Tol {
        p: REL_TOL * p_mag.max(1e-30),
        st: REL_TOL * st_mag.max(1.0),
    }
}

/// Whether `b`, which shares its side `from_b` with `a`'s side `from_a`, continues `a`'s affine
/// map: the same normal and height, the same edge vectors, texel coordinates continuing up to
/// whole tiles.
fn continues(a: &Patch, b: &Patch, tol: &Tol, shared: (usize, usize)) -> bool {
    let (ia, ib) = shared;
    a.n[0].to_array().map(f64::to_bits) == b.n[0].to_array().map(f64::to_bits)
        && a.h[0].to_bits() == b.h[0].to_bits()
        && close3(a.p[1] - a.p[0], b.p[1] - b.p[0], 2.0 * tol.p)
        && close3(a.p[3] - a.p[0], b.p[3] - b.p[0], 2.0 * tol.p)
        && close2(a.st[1] - a.st[0], b.st[1] - b.st[0], 2.0 * tol.st)
        && close2(a.st[3] - a.st[0], b.st[3] - b.st[0], 2.0 * tol.st)
        && whole(b.st[ib] - a.st[ia], 2.0 * tol.st)
}

/// The patch over `k` by `l` copies of `first` laid along its `u` and `v` edges: corners from
/// the run's extreme patches, texel coordinates from `first`'s edges.
fn spanning(first: &Patch, p: [DVec3; 4], k: usize, l: usize) -> Patch {
    let (su, sv) = (first.st[1] - first.st[0], first.st[3] - first.st[0]);
    let s0 = first.st[0];
    let (ku, lv) = (su * k as f64, sv * l as f64);
    Patch {
        p,
        n: first.n,
        h: first.h,
        st: [s0, s0 + ku, s0 + ku + lv, s0 + lv],
    }
}

/// Whether every corner of `part`, the patch at `(i, j)` of a `k` by `l` merge, lies on `m`'s
/// map within the tolerance (its texel coordinates up to whole tiles).
fn fits(
    m: &Patch,
    part: &Patch,
    (i, j): (usize, usize),
    (k, l): (usize, usize),
    tol: &Tol,
) -> bool {
    let uv = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)];
    (0..4).all(|c| {
        let u = (i as f64 + uv[c].0) / k as f64;
        let v = (j as f64 + uv[c].1) / l as f64;
        close3(m.map(u, v, 0.0), part.p[c], 4.0 * tol.p)
            && whole(m.texel_st(u, v) - part.st[c], 4.0 * tol.st)
    })
}

/// Chains over `items` by a successor relation: each chain starts at an item no other item
/// leads to and follows `next` while `fits_more` allows, in the order of the chains' first items.
/// Items on no chain (cycles) come as chains of one.
fn chains(
    n: usize,
    next: &[Option<usize>],
    mut fits_more: impl FnMut(&[usize], usize) -> bool,
) -> Vec<Vec<usize>> {
    let mut led = vec![false; n];
    for j in next.iter().flatten() {
        led[*j] = true;
    }
    let mut taken = vec![false; n];
    let mut out = Vec::new();
    for start in 0..n {
        if led[start] || taken[start] {
            continue;
        }
        let mut chain = vec![start];
        taken[start] = true;
        let mut at = start;
        while let Some(j) = next[at] {
            if taken[j] || !fits_more(&chain, j) {
                break;
            }
            taken[j] = true;
            chain.push(j);
            at = j;
        }
        out.push(chain);
    }
    for (i, t) in taken.iter().enumerate() {
        if !t {
            out.push(vec![i]);
        }
    }
    out.sort_by_key(|c| c[0]);
    out
}

/// Maximal rectangles of neighbour patches: rows along `u` (patch `b` follows `a` when `b`'s
/// side 0-3 is `a`'s side 1-2, bitwise, and `link_u(a, b)`), then rows of equal length along `v`
/// (row `s` follows row `r` when each of its patches' side 0-1 is the one below's side 3-2 and
/// `link_v(below, above)`), at most `MAX_SPAN` tiles along each side. Each rectangle is its rows
/// bottom to top, each row its patches along `u`, in the order of their first patch; every
/// patch is in one rectangle (a patch on its own is a 1 x 1 rectangle). Only `eligible`
/// patches are linked.
pub fn rectangles(
    patches: &[Patch],
    eligible: &[bool],
    link_u: impl Fn(&Patch, &Patch) -> bool,
    link_v: impl Fn(&Patch, &Patch) -> bool,
) -> Vec<Vec<Vec<usize>>> {
    let mut by_left: HashMap<Key, usize> = HashMap::new();
    for (i, q) in patches.iter().enumerate() {
        if eligible[i] {
            by_left.entry(key(q.p[0], q.p[3])).or_insert(i);
        }
    }
    let next_u: Vec<Option<usize>> = patches
        .iter()
        .enumerate()
        .map(|(i, a)| {
            let j = *by_left.get(&key(a.p[1], a.p[2]))?;
            (eligible[i] && j != i && link_u(a, &patches[j])).then_some(j)
        })
        .collect();
    let span = |q: &Patch, k: usize, uv: usize| (q.st[uv] - q.st[0]).abs().max_element() * k as f64;
    let rows = chains(patches.len(), &next_u, |chain, _| {
        span(&patches[chain[0]], chain.len() + 1, 1) <= MAX_SPAN
    });
    let mut by_bottom: HashMap<Key, usize> = HashMap::new();
    for (r, row) in rows.iter().enumerate() {
        let q = &patches[row[0]];
        if eligible[row[0]] {
            by_bottom.entry(key(q.p[0], q.p[1])).or_insert(r);
        }
    }
    let next_v: Vec<Option<usize>> = rows
        .iter()
        .enumerate()
        .map(|(r, row)| {
            let q = &patches[row[0]];
            let s = *by_bottom.get(&key(q.p[3], q.p[2]))?;
            let above = &rows[s];
            let joined = s != r
                && above.len() == row.len()
                && row.iter().zip(above).all(|(&a, &b)| {
                    let (a, b) = (&patches[a], &patches[b]);
                    key(a.p[3], a.p[2]) == key(b.p[0], b.p[1]) && link_v(a, b)
                });
            joined.then_some(s)
        })
        .collect();
    let blocks = chains(rows.len(), &next_v, |chain, _| {
        span(&patches[rows[chain[0]][0]], chain.len() + 1, 3) <= MAX_SPAN
    });
    blocks
        .into_iter()
        .map(|b| b.into_iter().map(|r| rows[r].clone()).collect())
        .collect()
}

/// Merge the patches of one texel surface: every maximal rectangle of neighbour patches that
/// share one affine shell map (rows along `u` first, then rows of equal length along `v`)
/// becomes one patch. The others are kept as they are. The result covers the same shells with
/// the same texel coordinates (up to whole tiles), in the order of each merge's first patch.
pub fn merge_affine(patches: &[Patch]) -> Vec<Patch> {
    if patches.len() < 2 {
        return patches.to_vec();
    }
    let tol = tolerance_of(patches);
    let flat: Vec<bool> = patches.iter().map(|q| affine(q, &tol)).collect();
    let blocks = rectangles(
        patches,
        &flat,
        |a, b| continues(a, b, &tol, (1, 0)),
        |a, b| continues(a, b, &tol, (3, 0)),
    );
    let mut out: Vec<(usize, Patch)> = Vec::with_capacity(blocks.len());
    for b in &blocks {
        let (k, l) = (b[0].len(), b.len());
        let first = &patches[b[0][0]];
        let (bl, br) = (&patches[b[0][0]], &patches[b[0][k - 1]]);
        let (tl, tr) = (&patches[b[l - 1][0]], &patches[b[l - 1][k - 1]]);
        let m = spanning(first, [bl.p[0], br.p[1], tr.p[2], tl.p[3]], k, l);
        let exact = (k, l) == (1, 1)
            || b.iter().enumerate().all(|(j, row)| {
                row.iter()
                    .enumerate()
                    .all(|(i, &q)| fits(&m, &patches[q], (i, j), (k, l), &tol))
            });
        if exact {
            out.push((b[0][0], if (k, l) == (1, 1) { *first } else { m }));
        } else {
            // A run that drifts off its own map (unequal spacing within the tolerance per
            // patch): keep its patches.
            for row in b {
                out.extend(row.iter().map(|&q| (q, patches[q])));
            }
        }
    }
    out.sort_by_key(|(first, _)| *first);
    out.into_iter().map(|(_, q)| q).collect()
}

/// The tolerances for a patch set, from the magnitude of its coordinates.
fn tolerance_of(patches: &[Patch]) -> Tol {
    let (mut p_mag, mut st_mag) = (0.0f64, 0.0f64);
    for q in patches {
        for c in 0..4 {
            p_mag = p_mag.max(q.p[c].abs().max_element());
            st_mag = st_mag.max(q.st[c].abs().max_element());
        }
    }
    tolerances(p_mag, st_mag)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::{build_patches, quad_grid_mesh};
    use crate::math::Rng;
    use crate::mesh::Mesh;
    use crate::patches::MapOptions;

    fn patches_of(mesh: &Mesh, tiles: f64) -> Vec<Patch> {
        let options = MapOptions {
            height: 0.3,
            tiles: DVec2::splat(tiles),
            ..Default::default()
        };
        build_patches(mesh, &options).unwrap().0.patches
    }

    /// Every point of every original shell is the same point of some merged shell, with the
    /// same texel coordinates up to whole tiles (found by the merged shell's own inverse map).
    fn assert_same_shells(original: &[Patch], merged: &[Patch], rng: &mut Rng) {
        for q in original {
            for _ in 0..8 {
                let (u, v, w) = (
                    rng.range(0.0, 1.0),
                    rng.range(0.0, 1.0),
                    rng.range(0.0, 1.0),
                );
                let x = q.map(u, v, w);
                let st = q.texel_st(u, v);
                let found = merged.iter().find_map(|m| {
                    let uvw = m.inverse(x)?;
                    let inside = uvw.cmpge(DVec3::splat(-1e-9)).all()
                        && uvw.cmple(DVec3::splat(1.0 + 1e-9)).all();
                    (inside && close3(m.map(uvw.x, uvw.y, uvw.z), x, 1e-9)).then_some((m, uvw))
                });
                let (m, uvw) = found.unwrap_or_else(|| panic!("{x} is in no merged shell"));
                assert!((uvw.z - w).abs() < 1e-9, "height {} vs {w}", uvw.z);
                // The corners are f32: the grids' vertices are off exact arithmetic by half an
                // ulp (5e-7 at 10 units), a few 1e-6 of a 0.2-unit tile, a thousandth of a
                // leaf voxel at N = 128 at most.
                let d = m.texel_st(uvw.x, uvw.y) - st;
                assert!(whole(d, 2e-5), "texel coordinates differ by {d}");
            }
        }
    }

    #[test]
    fn a_flat_grid_merges_into_one_shell_with_the_same_map() {
        let mut rng = Rng::new(5);
        for (nx, ny, sx, sy) in [
            (50u32, 40u32, 10.0f32, 8.0f32),
            (7, 3, 0.7, 100.0),
            (1, 9, 3.0, 3.0),
        ] {
            let original = patches_of(&quad_grid_mesh(nx, ny, (sx, sy), |_, _| 0.0), 1.0);
            assert_eq!(original.len(), (nx * ny) as usize);
            let merged = merge_affine(&original);
            assert_eq!(merged.len(), 1, "{nx} x {ny}");
            let m = &merged[0];
            // Its texel coordinates span one tile per patch.
            let span = m.st[2] - m.st[0];
            assert!(
                close2(span, DVec2::new(nx as f64, ny as f64), 1e-9),
                "{span}"
            );
            assert_same_shells(&original, &merged, &mut rng);
        }
    }

    #[test]
    fn curved_parts_and_broken_tilings_keep_their_patches() {
        let mut rng = Rng::new(6);
        // A bump at one vertex: the four quads around it are not flat, nor (by their normals)
        // are their neighbours; the rest still merges into rectangles.
        let bumped = patches_of(
            // (vertex (5, 4) of 12 x 10 quads over 6 x 5)
            &quad_grid_mesh(12, 10, (6.0, 5.0), |x, y| {
                if (x, y) == (2.5, 2.0) { 0.4 } else { 0.0 }
            }),
            1.0,
        );
        let merged = merge_affine(&bumped);
        assert!(
            merged.len() > 4 && merged.len() < bumped.len() / 4,
            "{} of {}",
            merged.len(),
            bumped.len()
        );
        assert_same_shells(&bumped, &merged, &mut rng);
        // Every bent patch is kept as it was.
        let tol = Tol {
            p: 1e-6 * 6.0,
            st: 1e-6,
        };
        for q in bumped.iter().filter(|q| !affine(q, &tol)) {
            assert!(merged.contains(q), "a bent patch was merged");
        }
        // Non-whole tiles per patch: the texel does not continue across the patches' sides
        // (each patch restarts it), so nothing merges.
        let broken = patches_of(&quad_grid_mesh(6, 6, (3.0, 3.0), |_, _| 0.0), 1.5);
        assert_eq!(merge_affine(&broken), broken);
        // Whole tiles per patch merge, spanning them.
        let two = patches_of(&quad_grid_mesh(6, 6, (3.0, 3.0), |_, _| 0.0), 2.0);
        let merged = merge_affine(&two);
        assert_eq!(merged.len(), 1);
        assert!(close2(
            merged[0].st[2] - merged[0].st[0],
            DVec2::splat(12.0),
            1e-9
        ));
    }

    #[test]
    fn an_l_shaped_region_merges_into_rectangles_covering_it_once() {
        let mut rng = Rng::new(7);
        // A 6 x 6 grid without its top-right 3 x 3 quarter.
        let full = patches_of(&quad_grid_mesh(6, 6, (6.0, 6.0), |_, _| 0.0), 1.0);
        let l: Vec<Patch> = full
            .into_iter()
            .filter(|q| !(q.p[0].x >= 2.9 && q.p[0].y >= 2.9))
            .collect();
        assert_eq!(l.len(), 27);
        let merged = merge_affine(&l);
        assert_eq!(merged.len(), 2, "{merged:?}");
        let area: f64 = merged.iter().map(|m| m.base_area()).sum();
        assert!((area - 27.0).abs() < 1e-9, "area {area}");
        assert_same_shells(&l, &merged, &mut rng);
    }
}
