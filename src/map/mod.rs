//! Mapping texels onto meshes (DESIGN.md, "Mapping onto meshes"; paper §2.1, §3): a base mesh
//! becomes a set of bilinear patches, each carrying a shell of height `h` along its corner
//! normals and a rectangle (in general a bilinear quad) of texel coordinates.
//!
//! Shared vertices are welded by exact position. Quads stay quads; a triangle or n-gon with `n`
//! corners becomes `n` quads (corner, next edge midpoint, centroid, previous edge midpoint), so a
//! mesh of `T` triangles gives `3T` patches. Corner normals are the file's where it has them;
//! otherwise the area-weighted average of the faces around the vertex that lie within the crease
//! angle of the face's own normal, so hard edges stay hard. Per-vertex perturbations (jitter,
//! height variation) are seeded by the welded vertex index, so the corners that meet at a vertex
//! stay together and the shells stay joined. This module reads no files (see `format::vpatch`).

pub mod wind;

use crate::error::Result;
use crate::math::Rng;
use crate::mesh::{Mesh, NONE};
use crate::patches::patch::Patch;
use crate::patches::{FLAG_DEGENERATE, FLAG_FOLDED, MapOptions, Patches};
use glam::{DVec2, DVec3};
use rayon::prelude::*;
use std::collections::HashMap;

#[derive(Debug, Clone, PartialEq)]
pub struct MapStats {
    pub patches: usize,
    pub input_faces: usize,
    pub quads: usize,
    pub split_faces: usize,
    pub folded: usize,
    pub degenerate: usize,
    pub welded_vertices: usize,
    pub warnings: Vec<String>,
}

/// One patch corner before rounding: position, normal, height, texel coordinates.
#[derive(Clone, Copy)]
struct CornerData {
    p: DVec3,
    n: DVec3,
    h: f64,
    st: DVec2,
    /// The base mesh's own UV (zero where it has none).
    uv: DVec2,
}

fn mid(a: &CornerData, b: &CornerData) -> CornerData {
    // Commutative in floating point, so both faces that share the edge get the same midpoint.
    CornerData {
        p: (a.p + b.p) * 0.5,
        n: (a.n + b.n).normalize_or(a.n),
        h: (a.h + b.h) * 0.5,
        st: (a.st + b.st) * 0.5,
        uv: (a.uv + b.uv) * 0.5,
    }
}

/// A patch and the base mesh's UVs at its corners.
type PatchUv = (Patch, [DVec2; 4]);

fn round32(v: DVec3) -> DVec3 {
    v.as_vec3().as_dvec3()
}

fn patch_of(c: [CornerData; 4]) -> Patch {
    Patch {
        p: c.map(|k| round32(k.p)),
        n: c.map(|k| round32(k.n)),
        h: c.map(|k| k.h as f32 as f64),
        st: c.map(|k| k.st.as_vec2().as_dvec2()),
    }
}

/// Build the patches of a base mesh: the texel placed by the mesh's UVs where every corner has
/// one, whole tiles per patch elsewhere.
pub fn build_patches(mesh: &Mesh, options: &MapOptions) -> Result<(Patches, MapStats)> {
    build_patches_placed(mesh, options, Placement::Uv)
}

/// How the texel is placed over a base mesh that has UVs.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum Placement {
    /// `tiles` repeats per unit of the mesh's UVs (the default; whole tiles per patch where
    /// the mesh has no UVs).
    #[default]
    Uv,
    /// Whole tiles per patch whatever the UVs say (a texture atlas's UVs are not a layout for
    /// the texel); the UVs stay the base's own, for a tint.
    Patch,
}

/// `build_patches` with the placement chosen.
pub fn build_patches_placed(
    mesh: &Mesh,
    options: &MapOptions,
    placement: Placement,
) -> Result<(Patches, MapStats)> {
    options.check()?;
    let topo = Topology::of(mesh);
    let cos_crease = options.crease_degrees.to_radians().cos();
    let base_uvs = !mesh.corners.is_empty() && mesh.corners.iter().all(|c| c.uv != NONE);
    let has_uvs = base_uvs && placement == Placement::Uv;

    // Per welded vertex perturbations, seeded by (seed, vertex).
    let perturb = |v: u32| -> (DVec3, f64) {
        let mut rng = Rng::new(options.seed ^ (v as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let j = rng.unit_vector() * options.jitter;
        let r = rng.range(-1.0, 1.0);
        (j, options.height * (1.0 + options.height_var * r))
    };

    let per_face: Vec<Vec<(PatchUv, u32)>> = mesh
        .faces
        .par_iter()
        .enumerate()
        .map(|(fi, f)| {
            let c = &mesh.corners[f.first as usize..(f.first + f.count) as usize];
            let own = topo.face_normal[fi].normalize_or_zero();
            let data: Vec<CornerData> = c
                .iter()
                .enumerate()
                .map(|(k, corner)| {
                    let v = topo.ids[corner.position as usize];
                    let file_n = (corner.normal != NONE)
                        .then(|| mesh.normals[corner.normal as usize].as_dvec3())
                        .filter(|n| n.length() > 0.0);
                    let n = file_n
                        .map(|n| n.normalize())
                        .unwrap_or_else(|| topo.smooth_normal(v, own, cos_crease));
                    let (j, h) = perturb(v);
                    let mut n = (n + j).normalize_or(n);
                    if let Some(comb) = options.comb {
                        n = (n + comb).normalize_or(n);
                    }
                    let st = if has_uvs {
                        mesh.uvs[corner.uv as usize].as_dvec2() * options.tiles
                    } else {
                        // Whole tiles per patch; set per patch in `face_patches`.
                        DVec2::new(k as f64, 0.0)
                    };
                    let uv = if base_uvs {
                        mesh.uvs[corner.uv as usize].as_dvec2()
                    } else {
                        DVec2::ZERO
                    };
                    CornerData {
                        p: topo.welded[v as usize],
                        n,
                        h,
                        st,
                        uv,
                    }
                })
                .collect();
            let whole = (!has_uvs).then_some(options.tiles);
            face_patches(&data, own, whole)
                .into_iter()
                .map(|p| (p, fi as u32))
                .collect()
        })
        .collect();

    let mut patches = Vec::new();
    let mut faces = Vec::new();
    let mut uvs = Vec::new();
    for list in per_face {
        for ((p, uv), f) in list {
            patches.push(p);
            faces.push(f);
            if base_uvs {
                // Stored as f32, as every value of a patch set is: the same in a scene as in
                // a `.vpatch`.
                uvs.push(uv.map(|v| v.as_vec2().as_dvec2()));
            }
        }
    }
    let flags: Vec<u8> = patches
        .par_iter()
        .map(|p| {
            if p.degenerate() {
                FLAG_DEGENERATE
            } else if p.folds() {
                FLAG_FOLDED
            } else {
                0
            }
        })
        .collect();
    let stats = map_stats(mesh, &flags, topo.welded.len(), options.height);
    Ok((
        Patches {
            patches,
            faces,
            flags,
            input_faces: mesh.faces.len(),
            uses_uvs: has_uvs,
            base_uvs: uvs,
        },
        stats,
    ))
}

/// A base mesh's vertices welded by exact position, its faces' area vectors, and the faces
/// around each welded vertex.
struct Topology {
    welded: Vec<DVec3>,
    /// Welded vertex of each position.
    ids: Vec<u32>,
    /// Area vector of each face (Newell).
    face_normal: Vec<DVec3>,
    /// The faces around welded vertex `v`: `around[start[v]..start[v + 1]]`.
    start: Vec<u32>,
    around: Vec<u32>,
}

impl Topology {
    fn of(mesh: &Mesh) -> Topology {
        // Weld positions by their bits.
        let mut weld: HashMap<[u32; 3], u32> = HashMap::with_capacity(mesh.positions.len());
        let mut welded: Vec<DVec3> = Vec::new();
        let ids: Vec<u32> = mesh
            .positions
            .iter()
            .map(|p| {
                *weld
                    .entry(p.to_array().map(f32::to_bits))
                    .or_insert_with(|| {
                        welded.push(p.as_dvec3());
                        welded.len() as u32 - 1
                    })
            })
            .collect();
        let corner_vertex = |c: &crate::mesh::Corner| ids[c.position as usize];
        let face_normal: Vec<DVec3> = mesh
            .faces
            .par_iter()
            .map(|f| {
                let c = &mesh.corners[f.first as usize..(f.first + f.count) as usize];
                let mut a = DVec3::ZERO;
                for i in 0..c.len() {
                    let p = welded[corner_vertex(&c[i]) as usize];
                    let q = welded[corner_vertex(&c[(i + 1) % c.len()]) as usize];
                    a += p.cross(q);
                }
                a * 0.5
            })
            .collect();
        let mut start = vec![0u32; welded.len() + 1];
        for c in &mesh.corners {
            start[corner_vertex(c) as usize + 1] += 1;
        }
        for i in 0..welded.len() {
            start[i + 1] += start[i];
        }
        let mut fill = start.clone();
        let mut around = vec![0u32; mesh.corners.len()];
        for (fi, f) in mesh.faces.iter().enumerate() {
            for c in &mesh.corners[f.first as usize..(f.first + f.count) as usize] {
                let v = corner_vertex(c) as usize;
                around[fill[v] as usize] = fi as u32;
                fill[v] += 1;
            }
        }
        Topology {
            welded,
            ids,
            face_normal,
            start,
            around,
        }
    }

    /// The computed normal of welded vertex `v` seen from a face of unit normal `own`: the
    /// area-weighted sum of the faces around it within the crease angle of `own`.
    fn smooth_normal(&self, v: u32, own: DVec3, cos_crease: f64) -> DVec3 {
        let mut sum = DVec3::ZERO;
        for &g in &self.around[self.start[v as usize] as usize..self.start[v as usize + 1] as usize]
        {
            let fa = self.face_normal[g as usize];
            if fa.normalize_or_zero().dot(own) >= cos_crease - 1e-12 {
                sum += fa;
            }
        }
        sum.normalize_or(own)
    }
}

/// The patches of one face of corners `data` (unit normal `own`): a quad stays one patch, a
/// triangle or n-gon becomes `n` (corner, next edge midpoint, centroid, previous edge
/// midpoint). Without UVs (`whole` the tiles per patch) each patch gets the whole tile range.
fn face_patches(data: &[CornerData], own: DVec3, whole: Option<DVec2>) -> Vec<(Patch, [DVec2; 4])> {
    let whole_st = |q: &mut [CornerData; 4]| {
        if let Some(t) = whole {
            let corners = [DVec2::ZERO, DVec2::new(t.x, 0.0), t, DVec2::new(0.0, t.y)];
            for (k, s) in corners.iter().enumerate() {
                q[k].st = *s;
            }
        }
    };
    let mut out = Vec::new();
    if data.len() == 4 {
        let mut q = [data[0], data[1], data[2], data[3]];
        whole_st(&mut q);
        out.push((patch_of(q), q.map(|c| c.uv)));
    } else if data.len() >= 3 {
        let n = data.len();
        let mut centre = CornerData {
            p: DVec3::ZERO,
            n: DVec3::ZERO,
            h: 0.0,
            st: DVec2::ZERO,
            uv: DVec2::ZERO,
        };
        for d in data {
            centre.p += d.p;
            centre.n += d.n;
            centre.h += d.h;
            centre.st += d.st;
            centre.uv += d.uv;
        }
        centre.p /= n as f64;
        centre.n = centre.n.normalize_or(own);
        centre.h /= n as f64;
        centre.st /= n as f64;
        centre.uv /= n as f64;
        for i in 0..n {
            let next = mid(&data[i], &data[(i + 1) % n]);
            let prev = mid(&data[(i + n - 1) % n], &data[i]);
            let mut q = [data[i], next, centre, prev];
            whole_st(&mut q);
            out.push((patch_of(q), q.map(|c| c.uv)));
        }
    }
    out
}

/// The statistics and warnings of a patch set of `flags` from `mesh`.
fn map_stats(mesh: &Mesh, flags: &[u8], welded_vertices: usize, height: f64) -> MapStats {
    let folded = flags.iter().filter(|&&f| f & FLAG_FOLDED != 0).count();
    let degenerate = flags.iter().filter(|&&f| f & FLAG_DEGENERATE != 0).count();
    let quads = mesh.faces.iter().filter(|f| f.count == 4).count();
    let mut warnings = Vec::new();
    if folded > 0 {
        warnings.push(format!(
            "{folded} of {} shells fold over themselves (height {height} too large for the curvature, or crossing normals)",
            flags.len(),
        ));
    }
    if degenerate > 0 {
        warnings.push(format!(
            "{degenerate} of {} patches are degenerate (no area); they render as nothing",
            flags.len()
        ));
    }
    MapStats {
        patches: flags.len(),
        input_faces: mesh.faces.len(),
        quads,
        split_faces: mesh.faces.len() - quads,
        folded,
        degenerate,
        welded_vertices,
        warnings,
    }
}

/// The `(nx + 1) * (ny + 1)` vertices of a grid over `[0, sx] x [0, sy]` at heights `z(x, y)`,
/// row by row, and the index of vertex `(i, j)`.
fn grid_vertices(
    nx: u32,
    ny: u32,
    (sx, sy): (f32, f32),
    z: impl Fn(f32, f32) -> f32,
) -> (Vec<glam::Vec3>, impl Fn(u32, u32) -> u32) {
    let mut pos = Vec::new();
    for j in 0..=ny {
        for i in 0..=nx {
            let (x, y) = (i as f32 * sx / nx as f32, j as f32 * sy / ny as f32);
            pos.push(glam::Vec3::new(x, y, z(x, y)));
        }
    }
    (pos, move |i: u32, j: u32| j * (nx + 1) + i)
}

/// A regular grid mesh of `nx * ny * 2` triangles over a gentle height field, for benchmarks.
pub fn grid_mesh(nx: u32, ny: u32) -> Mesh {
    let (pos, id) = grid_vertices(nx, ny, (1.0, 1.0), |x, y| {
        0.05 * (6.0 * x).sin() * (5.0 * y).cos()
    });
    let mut polys = Vec::new();
    for j in 0..ny {
        for i in 0..nx {
            polys.push(vec![id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
            polys.push(vec![id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
        }
    }
    Mesh::from_polygons(pos, &polys)
}

/// A grid of `nx * ny` quads over `[0, sx] x [0, sy]` at heights `z(x, y)`, without UVs (one
/// tile per patch when mapped).
pub fn quad_grid_mesh(nx: u32, ny: u32, size: (f32, f32), z: impl Fn(f32, f32) -> f32) -> Mesh {
    let (pos, id) = grid_vertices(nx, ny, size, z);
    let mut polys = Vec::new();
    for j in 0..ny {
        for i in 0..nx {
            polys.push(vec![id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1)]);
        }
    }
    Mesh::from_polygons(pos, &polys)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn fixture(rel: &str) -> Mesh {
        crate::mesh::load(
            &Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("fixtures")
                .join(rel),
        )
        .expect("fixture loads")
    }

    #[test]
    fn torus_gives_240_patches_and_triangles_give_three_each() {
        let (p, s) = build_patches(
            &fixture("bases/torus.obj"),
            &MapOptions {
                height: 0.05,
                ..Default::default()
            },
        )
        .expect("maps");
        assert_eq!(
            (p.patches.len(), s.input_faces, s.folded, s.degenerate),
            (240, 240, 0, 0)
        );
        let grid = grid_mesh(7, 5);
        let (p, s) = build_patches(&grid, &MapOptions::default()).expect("maps");
        assert_eq!(p.patches.len(), 3 * grid.triangle_count());
        assert_eq!(s.split_faces, 70);
    }

    #[test]
    fn neighbour_shells_share_their_side_faces() {
        // Smooth normals from welding: every interior edge of the hill is shared bitwise.
        let (p, _) = build_patches(
            &fixture("bases/hill.obj"),
            &MapOptions {
                height: 0.05,
                ..Default::default()
            },
        )
        .expect("maps");
        let mut sides: HashMap<[u64; 12], usize> = HashMap::new();
        for patch in &p.patches {
            for k in 0..4 {
                let b = patch.face(crate::patches::patch::Face::Side(k));
                let key: Vec<u64> =
                    b.q.iter()
                        .flat_map(|v| v.to_array().map(f64::to_bits))
                        .collect();
                *sides.entry(key.try_into().expect("12 values")).or_insert(0) += 1;
            }
        }
        let shared = sides.values().filter(|&&c| c == 2).count();
        // A 34 x 17 grid has 33 * 17 + 34 * 16 interior edges.
        assert_eq!(shared, 33 * 17 + 34 * 16);
    }

    #[test]
    fn uv_placement_tiles_a_cyclic_texel_without_seams() {
        // Along every shared edge of the hill, both patches give the same texel coordinates
        // (mod 1, since the texel repeats), sampled at points of the edge.
        let opts = MapOptions {
            height: 0.05,
            tiles: DVec2::new(3.0, 2.0),
            ..Default::default()
        };
        let (p, _) = build_patches(&fixture("bases/hill.obj"), &opts).expect("maps");
        assert!(p.uses_uvs);
        let mut edges: HashMap<[u64; 6], Vec<(usize, usize)>> = HashMap::new();
        for (i, patch) in p.patches.iter().enumerate() {
            for k in 0..4 {
                let (a, b) = (patch.p[k], patch.p[(k + 1) % 4]);
                let (a, b) = if a.to_array().map(f64::to_bits) <= b.to_array().map(f64::to_bits) {
                    (a, b)
                } else {
                    (b, a)
                };
                let key: Vec<u64> = [a, b]
                    .iter()
                    .flat_map(|v| v.to_array().map(f64::to_bits))
                    .collect();
                edges
                    .entry(key.try_into().expect("6"))
                    .or_default()
                    .push((i, k));
            }
        }
        let uv_at = |i: usize, k: usize, s: f64| {
            let patch = &p.patches[i];
            let (u, v) = match k {
                0 => (s, 0.0),
                1 => (1.0, s),
                2 => (1.0 - s, 1.0),
                _ => (0.0, 1.0 - s),
            };
            (patch.map(u, v, 0.0), patch.texel_st(u, v))
        };
        let mut checked = 0;
        for list in edges.values().filter(|l| l.len() == 2) {
            for s in [0.0, 0.3, 0.5, 1.0] {
                let (pa, ta) = uv_at(list[0].0, list[0].1, s);
                // The same world point on the other patch's edge.
                let other = (0..=100)
                    .map(|k| uv_at(list[1].0, list[1].1, k as f64 / 100.0))
                    .min_by(|x, y| (x.0 - pa).length().total_cmp(&(y.0 - pa).length()))
                    .expect("samples");
                if (other.0 - pa).length() < 1e-9 {
                    let d = ta - other.1;
                    let wrapped = d - d.round();
                    assert!(wrapped.length() < 1e-5, "seam: {ta} vs {}", other.1);
                    checked += 1;
                }
            }
        }
        assert!(checked > 1000, "{checked}");
    }

    #[test]
    fn hard_edges_stay_hard_and_jitter_keeps_shells_joined() {
        // The cubes' edges are 90 degrees: corners on a cube edge keep their own face normals.
        let (p, s) = build_patches(
            &fixture("bases/cubes.obj"),
            &MapOptions {
                height: 0.05,
                ..Default::default()
            },
        )
        .expect("maps");
        assert_eq!((p.patches.len(), s.folded), (81, 0));
        for patch in &p.patches {
            let own = patch.jacobian(0.5, 0.5, 0.0);
            let fnorm = own.x_axis.cross(own.y_axis).normalize();
            for n in patch.n {
                assert!(n.dot(fnorm) > 0.999, "{n} vs {fnorm}");
            }
        }
        // Jitter, comb and height variation: corners at one welded vertex stay equal.
        let opts = MapOptions {
            height: 0.05,
            jitter: 0.3,
            height_var: 0.5,
            comb: Some(DVec3::new(0.2, 0.0, 0.0)),
            seed: 9,
            ..Default::default()
        };
        let (p, _) = build_patches(&fixture("bases/hill.obj"), &opts).expect("maps");
        let mut at: HashMap<[u64; 3], (DVec3, f64)> = HashMap::new();
        let mut varied = false;
        for patch in &p.patches {
            for k in 0..4 {
                let key = patch.p[k].to_array().map(f64::to_bits);
                let e = at.entry(key).or_insert((patch.n[k], patch.h[k]));
                assert_eq!(*e, (patch.n[k], patch.h[k]));
                varied |= (patch.h[k] - 0.05).abs() > 1e-3;
            }
        }
        assert!(varied);
        let (again, _) = build_patches(&fixture("bases/hill.obj"), &opts).expect("maps");
        assert_eq!(again, p, "seeded: the same options give the same patches");
    }
}
