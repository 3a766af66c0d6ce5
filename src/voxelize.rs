//! Voxelization: triangles into sparse leaves of density + ellipsoid (DESIGN.md, "Voxelizing
//! geometry into leaves").
//!
//! The mesh's box (or the user's) is mapped to the unit reference volume, scaled to the leaf grid
//! `N^3`. Each triangle is cut exactly by the grid planes — first into slabs along x, each slab
//! along y, each bar along z — so that every piece lies in one voxel and the work follows the
//! number of voxels a triangle touches, not its bounding box. Per voxel the pieces give:
//! - the clipped area (input units, for reporting, and texture units, for the model),
//! - the area-weighted second moment of the normal `M = sum a n n^T` (two-sided), whose
//!   eigenvectors are the ellipsoid's axes `e_i`,
//! - the exact projected area per unit area along each axis, `p_i = sum a |n . e_i| / sum a`,
//!   which sets the ellipsoid's lengths (its apparent surface along `e_i` is proportional to `p_i`),
//! - the area-weighted albedo from the material colours, textures and vertex colours,
//! - coverage from alpha: a piece counts only its covered part. Where a material varies (a base
//!   colour or alpha texture, vertex colours), each piece is integrated by sub-sampling: its fan
//!   triangles are cut into `k^2` equal sub-triangles, `k` chosen so that a sample covers about
//!   one texel, and each centroid gives colour and coverage (`AlphaMode`: opaque 1, mask a step
//!   at the cutoff, blend alpha). The piece's area and area vector are scaled by its covered
//!   fraction (a piece is planar, so its moments scale the same way) and its albedo is the
//!   coverage-weighted mean.
//!
//! Density (`rho`, per unit length of the reference volume) is chosen so that `rho sigma(w)` is the
//! extinction of the pieces along `w`: `rho = A / V * mean(p_i)` (`DensityMode::Area`, the
//! microflake value). `DensityMode::Coverage` (the default) then raises it so that the voxel's
//! transmittance along its most-covered axis is `1 - coverage` (coverage capped at 0.99): an
//! opaque surface crossing a voxel blocks 99% of the light across it, not the `1 - 1/e` that the
//! area value gives.
//!
//! Determinism: pieces are sorted by (voxel, triangle) before they are summed, so the result does
//! not depend on how rayon split the work.

use crate::ellipsoid::Ellipsoid;
use crate::error::{Error, Result};
use crate::math::Sym3;
use crate::mesh::{Corner, Material, Mesh, NONE};
use crate::progress::Progress;
use crate::texel::leaves::{
    DensityMode, Leaf, Leaves, SourceTriangle, check_resolution, morton_encode,
};
use glam::{DVec3, Vec3};
use rayon::prelude::*;
use std::sync::atomic::{AtomicU64, Ordering};

/// Default cap on stored leaves (and on clipped pieces held at once). A bake peaks at about
/// 170 bytes per leaf (measured: spot at 512^3 `--solid`, 35.7 M leaves, 6.1 GB), so 40 M
/// leaves stay under 7 GB: two jobs fit this project's 24 GB machines with room to spare.
pub const DEFAULT_MAX_VOXELS: u64 = 40_000_000;
/// Coverage at which `DensityMode::Coverage` stops raising the density (transmittance 1%).
pub const MAX_COVERAGE: f64 = 0.99;

#[derive(Debug, Clone)]
pub struct VoxelizeOptions {
    /// Leaf resolution `N`, a power of two in `1..=1024`.
    pub resolution: u32,
    /// The box mapped to the reference volume; the mesh's bounds when `None`.
    pub bounds: Option<(DVec3, DVec3)>,
    /// Fill the inside of closed meshes.
    pub solid: bool,
    /// Wrap geometry across the `u` and `v` sides so the texel tiles.
    pub cyclic: bool,
    pub density: DensityMode,
    pub max_voxels: u64,
    /// Every material opaque (alpha does not cut the surface).
    pub ignore_alpha: bool,
}

impl Default for VoxelizeOptions {
    fn default() -> Self {
        VoxelizeOptions {
            resolution: 64,
            bounds: None,
            solid: false,
            cyclic: false,
            density: DensityMode::Coverage,
            max_voxels: DEFAULT_MAX_VOXELS,
            ignore_alpha: false,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct VoxelizeStats {
    pub triangles: usize,
    pub voxels: usize,
    /// Voxels filled as inside by `--solid` without surface in them.
    pub solid_voxels: usize,
    /// Total clipped area that alpha covers, input units.
    pub area: f64,
    /// Total clipped area of the triangles themselves (inside the box), input units.
    pub geometric_area: f64,
    pub pieces: usize,
    pub warnings: Vec<String>,
}

/// Check a user-given box: finite, with `x0 < x1`, `y0 < y1`, `z0 < z1`.
pub fn check_bounds(lo: DVec3, hi: DVec3) -> Result<()> {
    if !(lo.is_finite() && hi.is_finite() && lo.cmplt(hi).all()) {
        return Err(Error::usage(format!(
            "--bounds {lo} .. {hi} is not a box: expected x0 < x1, y0 < y1, z0 < z1"
        )));
    }
    Ok(())
}

/// The box mapped to the reference volume: the given one, or the mesh's bounds with any flat
/// axis widened to the largest extent (centred), so that a flat sample still has a volume.
pub fn reference_box(mesh: &Mesh, bounds: Option<(DVec3, DVec3)>) -> Result<(DVec3, DVec3)> {
    if let Some((lo, hi)) = bounds {
        check_bounds(lo, hi)?;
        return Ok((lo, hi));
    }
    let (lo, hi) = mesh
        .bounds()
        .ok_or_else(|| Error::usage("the mesh has no vertices"))?;
    let ext = hi - lo;
    let max = ext.max_element();
    if max.is_nan() || max <= 0.0 {
        return Err(Error::usage("the mesh's bounding box has no extent"));
    }
    let mut lo2 = lo;
    let mut hi2 = hi;
    for a in 0..3 {
        if ext[a] <= max * 1e-6 {
            let c = 0.5 * (lo[a] + hi[a]);
            lo2[a] = c - 0.5 * max;
            hi2[a] = c + 0.5 * max;
        }
    }
    Ok((lo2, hi2))
}

/// A convex polygon with a fixed capacity: a triangle cut by six planes has at most 9 corners.
#[derive(Clone, Copy)]
struct Poly {
    v: [DVec3; 12],
    n: usize,
}

impl Poly {
    const EMPTY: Poly = Poly {
        v: [DVec3::ZERO; 12],
        n: 0,
    };

    fn push(&mut self, p: DVec3) {
        if self.n < self.v.len() {
            self.v[self.n] = p;
            self.n += 1;
        }
    }

    fn range(&self, axis: usize) -> (f64, f64) {
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        for p in &self.v[..self.n] {
            lo = lo.min(p[axis]);
            hi = hi.max(p[axis]);
        }
        (lo, hi)
    }

    /// Split by the plane `p[axis] = c` into the parts below and above (Sutherland–Hodgman).
    fn split(&self, axis: usize, c: f64) -> (Poly, Poly) {
        let mut below = Poly::EMPTY;
        let mut above = Poly::EMPTY;
        for i in 0..self.n {
            let a = self.v[i];
            let b = self.v[(i + 1) % self.n];
            let da = a[axis] - c;
            let db = b[axis] - c;
            if da <= 0.0 {
                below.push(a);
            }
            if da >= 0.0 {
                above.push(a);
            }
            if (da < 0.0 && db > 0.0) || (da > 0.0 && db < 0.0) {
                let t = da / (da - db);
                let mut p = a + (b - a) * t;
                p[axis] = c;
                below.push(p);
                above.push(p);
            }
        }
        (below, above)
    }

    /// The area vector `1/2 sum (v_i - v_0) x (v_i+1 - v_0)`.
    fn area_vector(&self) -> DVec3 {
        let mut a = DVec3::ZERO;
        for i in 1..self.n.saturating_sub(1) {
            a += (self.v[i] - self.v[0]).cross(self.v[i + 1] - self.v[0]);
        }
        0.5 * a
    }
}

/// One triangle's part inside one voxel.
#[derive(Clone, Copy)]
struct Piece {
    key: u32,
    triangle: u32,
    /// Covered area in input units.
    area_in: f32,
    /// Covered area vector in texture units (its length is the area).
    area_vec: Vec3,
    /// Linear albedo averaged over the covered part.
    albedo: [f32; 3],
}

/// The covered fraction of a piece and the albedo over its covered part.
#[derive(Clone, Copy)]
struct Look {
    coverage: f64,
    albedo: [f32; 3],
}

/// How one triangle's surface is looked up over its pieces.
struct Shader<'a> {
    material: &'a Material,
    images: &'a [crate::mesh::texture::Image],
    /// Grid-space corners.
    p: [DVec3; 3],
    uv: Option<[glam::Vec2; 3]>,
    vertex: [[f32; 4]; 3],
    /// Texels per unit of UV area (the largest of the material's textures), for the sample count.
    texel_density: f64,
    /// The look of the whole triangle when nothing varies over it.
    constant: Option<Look>,
}

/// Most sub-divisions of a fan triangle's sides when sampling a piece: 32^2 samples.
const MAX_SUBDIVISION: usize = 32;

impl<'a> Shader<'a> {
    fn new(
        mesh: &'a Mesh,
        materials: &'a [Material],
        corners: &[Corner; 3],
        material: u32,
        p: [DVec3; 3],
    ) -> Shader<'a> {
        let material = &materials[material as usize];
        let uv = corners
            .iter()
            .all(|c| c.uv != NONE)
            .then(|| corners.map(|c| mesh.uvs[c.uv as usize]));
        let vertex = corners.map(|c| {
            if c.color == NONE {
                [1.0; 4]
            } else {
                mesh.colors[c.color as usize]
            }
        });
        let textured = material.varies() && uv.is_some();
        let coloured = vertex != [[1.0; 4]; 3];
        let mut texel_density: f64 = 0.0;
        for t in [&material.color_texture, &material.alpha_texture]
            .into_iter()
            .flatten()
        {
            let image = &mesh.images[t.image as usize];
            let m = &t.transform;
            let det = (m[0] * m[4] - m[1] * m[3]).abs() as f64;
            texel_density = texel_density.max(image.width as f64 * image.height as f64 * det);
        }
        let constant = (!textured && !coloured).then(|| {
            let (albedo, coverage) = material.at(&mesh.images, None, [1.0; 4]);
            Look {
                coverage: coverage as f64,
                albedo,
            }
        });
        Shader {
            material,
            images: &mesh.images,
            p,
            uv: if textured { uv } else { None },
            vertex,
            texel_density,
            constant,
        }
    }

    /// Barycentric coordinates of a point of the triangle's plane.
    fn barycentric(&self, q: DVec3) -> DVec3 {
        let [a, b, c] = self.p;
        let (v0, v1, v2) = (b - a, c - a, q - a);
        let (d00, d01, d11) = (v0.dot(v0), v0.dot(v1), v1.dot(v1));
        let (d20, d21) = (v2.dot(v0), v2.dot(v1));
        let denom = d00 * d11 - d01 * d01;
        if denom.abs() <= f64::EPSILON * d00 * d11 || denom == 0.0 {
            return DVec3::splat(1.0 / 3.0);
        }
        let l1 = (d11 * d20 - d01 * d21) / denom;
        let l2 = (d00 * d21 - d01 * d20) / denom;
        DVec3::new(1.0 - l1 - l2, l1, l2)
    }

    fn at(&self, l: DVec3) -> ([f32; 3], f32) {
        let w = l.as_vec3();
        let uv = self.uv.map(|t| t[0] * w.x + t[1] * w.y + t[2] * w.z);
        let mut vertex = [0.0f32; 4];
        for (k, v) in vertex.iter_mut().enumerate() {
            *v = self.vertex[0][k] * w.x + self.vertex[1][k] * w.y + self.vertex[2][k] * w.z;
        }
        self.material.at(self.images, uv, vertex)
    }

    /// Coverage and albedo of a piece, integrated over its area.
    fn look(&self, poly: &Poly) -> Look {
        if let Some(c) = self.constant {
            return c;
        }
        let mut bary = [DVec3::ZERO; 12];
        for (b, &q) in bary.iter_mut().zip(&poly.v[..poly.n]) {
            *b = self.barycentric(q);
        }
        let mut total = 0.0f64;
        let mut covered = 0.0f64;
        let mut colour = DVec3::ZERO;
        for i in 1..poly.n - 1 {
            let area = 0.5
                * (poly.v[i] - poly.v[0])
                    .cross(poly.v[i + 1] - poly.v[0])
                    .length();
            if area <= 0.0 {
                continue;
            }
            let (l0, l1, l2) = (bary[0], bary[i], bary[i + 1]);
            // The fan triangle's footprint in texels sets the subdivision.
            let k = match self.uv {
                Some(t) => {
                    let uv = |l: DVec3| {
                        t[0].as_dvec2() * l.x + t[1].as_dvec2() * l.y + t[2].as_dvec2() * l.z
                    };
                    let (a, b, c) = (uv(l0), uv(l1), uv(l2));
                    let texels = 0.5 * (b - a).perp_dot(c - a).abs() * self.texel_density;
                    (texels.sqrt().ceil() as usize).clamp(1, MAX_SUBDIVISION)
                }
                None => 4,
            };
            let (mut c_sum, mut w_sum) = (DVec3::ZERO, 0.0f64);
            let kf = k as f64;
            let mut sample = |s: f64, t: f64| {
                let l = l0 * (1.0 - s - t) + l1 * s + l2 * t;
                let (c, w) = self.at(l);
                w_sum += w as f64;
                c_sum += Vec3::from_array(c).as_dvec3() * w as f64;
            };
            for i in 0..k {
                for j in 0..k - i {
                    let (fi, fj) = (i as f64, j as f64);
                    sample((fi + 1.0 / 3.0) / kf, (fj + 1.0 / 3.0) / kf);
                    if i + j + 1 < k {
                        sample((fi + 2.0 / 3.0) / kf, (fj + 2.0 / 3.0) / kf);
                    }
                }
            }
            let samples = kf * kf;
            total += area;
            covered += area * w_sum / samples;
            colour += c_sum * (area / samples);
        }
        if covered <= 0.0 || total <= 0.0 {
            return Look {
                coverage: 0.0,
                albedo: self.material.color,
            };
        }
        Look {
            coverage: (covered / total).min(1.0),
            albedo: (colour / covered).as_vec3().to_array(),
        }
    }
}

/// Pieces of area below this (grid units, a voxel face is 1) are rounding noise from cuts
/// through vertices and edges; dropping them loses at most 1e-9 of a voxel face each.
const MIN_PIECE_AREA: f64 = 1e-9;

struct Grid {
    n: u32,
    lo: DVec3,
    ext: DVec3,
    cyclic: bool,
}

impl Grid {
    fn to_grid(&self, p: DVec3) -> DVec3 {
        (p - self.lo) / self.ext * self.n as f64
    }

    /// The voxel index along an axis, wrapped (cyclic u, v) or `None` when outside.
    fn cell(&self, i: i64, axis: usize) -> Option<u32> {
        let n = self.n as i64;
        if self.cyclic && axis < 2 {
            Some(i.rem_euclid(n) as u32)
        } else if (0..n).contains(&i) {
            Some(i as u32)
        } else {
            None
        }
    }

    /// Integer slab range `[lo, hi]` a polygon spans along `axis`. A polygon lying flat on the
    /// box's far side (a closed mesh's face on its own bounds) belongs to the last slab, not to
    /// the one outside.
    fn slabs(&self, poly: &Poly, axis: usize) -> (i64, i64) {
        let (a, b) = poly.range(axis);
        let n = self.n as f64;
        if a == b && a == n && !(self.cyclic && axis < 2) {
            return (self.n as i64 - 1, self.n as i64 - 1);
        }
        let lo = a.floor() as i64;
        let hi = (b.ceil() as i64 - 1).max(lo);
        (lo, hi)
    }

    /// Cut one triangle (grid coordinates) into per-voxel pieces, each scaled to its covered
    /// part; returns the triangle's clipped area inside the box (input units) before coverage.
    fn clip(&self, shader: &Shader, index: u32, out: &mut Vec<Piece>) -> f64 {
        let mut poly = Poly::EMPTY;
        for p in shader.p {
            poly.push(p);
        }
        let mut geometric = 0.0f64;
        let n2 = (self.n as f64) * (self.n as f64);
        let cof = DVec3::new(
            self.ext.y * self.ext.z,
            self.ext.x * self.ext.z,
            self.ext.x * self.ext.y,
        ) / n2;
        self.for_each_cell(poly, 0, [0; 3], &mut |cell, piece| {
            let a = piece.area_vector();
            if a.length() < MIN_PIECE_AREA {
                return;
            }
            let area_in = (a * cof).length();
            geometric += area_in;
            let look = shader.look(piece);
            let f = look.coverage;
            if f <= 0.0 || f * a.length() < MIN_PIECE_AREA {
                return;
            }
            out.push(Piece {
                key: morton_encode(cell[0], cell[1], cell[2]),
                triangle: index,
                area_in: (area_in * f) as f32,
                area_vec: (a * (f / n2)).as_vec3(),
                albedo: look.albedo,
            });
        });
        geometric
    }

    fn for_each_cell(
        &self,
        poly: Poly,
        axis: usize,
        mut cell: [u32; 3],
        f: &mut impl FnMut([u32; 3], &Poly),
    ) {
        let (lo, hi) = self.slabs(&poly, axis);
        let mut rest = poly;
        for i in lo..=hi {
            let piece = if i < hi {
                let (below, above) = rest.split(axis, (i + 1) as f64);
                rest = above;
                below
            } else {
                rest
            };
            if piece.n < 3 {
                continue;
            }
            let Some(c) = self.cell(i, axis) else {
                continue;
            };
            cell[axis] = c;
            if axis == 2 {
                f(cell, &piece);
            } else {
                self.for_each_cell(piece, axis + 1, cell, f);
            }
        }
    }
}

/// Voxelize a mesh into sparse leaves.
pub fn voxelize(
    mesh: &Mesh,
    options: &VoxelizeOptions,
    progress: &dyn Progress,
) -> Result<(Leaves, VoxelizeStats)> {
    check_resolution(options.resolution)?;
    let (lo, hi) = reference_box(mesh, options.bounds)?;
    let grid = Grid {
        n: options.resolution,
        lo,
        ext: hi - lo,
        cyclic: options.cyclic,
    };
    let corners = mesh.triangle_corners();
    let mut materials = mesh.materials.clone();
    if options.ignore_alpha {
        for m in &mut materials {
            m.alpha_mode = crate::mesh::AlphaMode::Opaque;
        }
    }
    let triangles: Vec<([u32; 3], u32)> = corners
        .iter()
        .map(|(c, m)| (c.map(|c| c.position), *m))
        .collect();

    let (mut pieces, source_albedo, geometric_area) =
        clip_all(mesh, &materials, &corners, &grid, options, progress)?;
    let piece_count = pieces.len();

    // Sum the pieces of each voxel in (voxel, triangle) order: deterministic at any thread count.
    pieces.par_sort_unstable_by_key(|p| ((p.key as u64) << 32) | p.triangle as u64);
    let n = options.resolution as f64;
    let colors: Vec<[f32; 3]> = mesh.materials.iter().map(|m| m.color).collect();
    let mut leaves: Vec<Leaf> = pieces
        .par_chunk_by(|a, b| a.key == b.key)
        .map(|group| surface_leaf(group, n, options.density))
        .collect();
    drop(pieces);
    let area: f64 = leaves.iter().map(|l| l.area as f64).sum();
    let surface_voxels = leaves.len();

    let mut solid_voxels = 0;
    let mut warnings = Vec::new();
    if options.solid {
        let open = mesh.boundary_edges();
        if open > 0 {
            warnings.push(format!(
                "--solid: the mesh has {open} boundary edge(s), so it is not closed; the inside is filled by winding number and may leak"
            ));
        }
        let interior = fill_interior(mesh, &triangles, &grid, &colors, options, &leaves)?;
        solid_voxels = interior.len();
        leaves.extend(interior);
        leaves.par_sort_unstable_by_key(|l| l.key);
    }
    let stats = VoxelizeStats {
        triangles: triangles.len(),
        voxels: leaves.len(),
        solid_voxels,
        area,
        geometric_area,
        pieces: piece_count,
        warnings,
    };
    debug_assert_eq!(surface_voxels + solid_voxels, leaves.len());
    Ok((
        Leaves {
            resolution: options.resolution,
            bounds: (lo, hi),
            cyclic: options.cyclic,
            solid: options.solid,
            alpha_cut: area < geometric_area * (1.0 - 1e-6),
            density: options.density,
            leaves,
            source: triangles
                .iter()
                .zip(source_albedo)
                .map(|((t, _), albedo)| SourceTriangle {
                    v: t.map(|i| {
                        (grid.to_grid(mesh.positions[i as usize].as_dvec3()) / grid.n as f64)
                            .as_vec3()
                            .to_array()
                    }),
                    albedo,
                })
                .collect(),
        },
        stats,
    ))
}

/// Cut every triangle into pieces (their voxel, area, shape and colour), in parallel, keeping
/// the chunks in order; with each triangle's albedo over its covered part (for the source
/// triangles) and the triangles' total clipped area. Refused past `max_voxels` pieces held.
fn clip_all(
    mesh: &Mesh,
    materials: &[Material],
    corners: &[([Corner; 3], u32)],
    grid: &Grid,
    options: &VoxelizeOptions,
    progress: &dyn Progress,
) -> Result<(Vec<Piece>, Vec<[f32; 3]>, f64)> {
    const CHUNK: usize = 256;
    progress.start("clipping", corners.len() as u64);
    let held = AtomicU64::new(0);
    type Chunk = (Vec<Piece>, Vec<[f32; 3]>, f64);
    let chunks: Vec<Result<Chunk>> = corners
        .par_chunks(CHUNK)
        .enumerate()
        .map(|(c, tris)| {
            let mut out = Vec::new();
            let mut albedo = Vec::with_capacity(tris.len());
            let mut geometric = 0.0;
            for (k, (t, material)) in tris.iter().enumerate() {
                let p = t.map(|c| grid.to_grid(mesh.positions[c.position as usize].as_dvec3()));
                let shader = Shader::new(mesh, materials, t, *material, p);
                let first = out.len();
                geometric += grid.clip(&shader, (c * CHUNK + k) as u32, &mut out);
                albedo.push(mean_albedo(&out[first..], shader.material.color));
            }
            let total = held.fetch_add(out.len() as u64, Ordering::Relaxed) + out.len() as u64;
            progress.advance(tris.len() as u64);
            if total > options.max_voxels {
                return Err(too_many(total, options.max_voxels));
            }
            Ok((out, albedo, geometric))
        })
        .collect();
    progress.finish();
    let mut pieces = Vec::with_capacity(held.load(Ordering::Relaxed) as usize);
    let mut source_albedo = Vec::with_capacity(corners.len());
    let mut geometric_area = 0.0;
    for c in chunks {
        let (p, a, g) = c?;
        pieces.extend(p);
        source_albedo.extend(a);
        geometric_area += g;
    }
    Ok((pieces, source_albedo, geometric_area))
}

fn too_many(count: u64, cap: u64) -> Error {
    Error::usage(format!(
        "the texel needs more than {count} voxels, over the cap of {cap}: lower -r or raise --max-voxels"
    ))
}

/// The covered-area-weighted albedo of a triangle's pieces (`fallback` when none is covered).
fn mean_albedo(pieces: &[Piece], fallback: [f32; 3]) -> [f32; 3] {
    let mut sum = DVec3::ZERO;
    let mut area = 0.0f64;
    for p in pieces {
        let a = p.area_in as f64;
        sum += Vec3::from_array(p.albedo).as_dvec3() * a;
        area += a;
    }
    if area > 0.0 {
        (sum / area).as_vec3().to_array()
    } else {
        fallback
    }
}

/// The leaf of one voxel from its pieces (all with the same key, sorted by triangle).
fn surface_leaf(group: &[Piece], n: f64, density: DensityMode) -> Leaf {
    let mut area_t = 0.0f64;
    let mut area_in = 0.0f64;
    let mut moment = Sym3::ZERO;
    let mut albedo = DVec3::ZERO;
    for p in group {
        let a = p.area_vec.as_dvec3();
        let len = a.length();
        area_t += len;
        area_in += p.area_in as f64;
        // a n n^T = (a_vec a_vec^T) / |a_vec|
        moment.add_scaled(&Sym3::outer(a), 1.0 / len);
        albedo += Vec3::from_array(p.albedo).as_dvec3() * len;
    }
    let (_, basis) = moment.eigen();
    // Exact projected area per unit area along each principal axis (two-sided pieces).
    let mut p = DVec3::ZERO;
    for piece in group {
        let a = piece.area_vec.as_dvec3();
        for i in 0..3 {
            p[i] += a.dot(basis.col(i)).abs();
        }
    }
    p /= area_t;
    let ellipsoid = Ellipsoid::from_axis_areas(basis, p).normalised();
    let mean_p = (p.x + p.y + p.z) / 3.0;
    let mut rho = area_t * n * n * n * mean_p;
    if density == DensityMode::Coverage {
        // Optical depth across the voxel along its most-covered axis is the coverage c there.
        let c = area_t * n * n * p.max_element();
        let depth = -(1.0 - c.min(MAX_COVERAGE)).ln();
        if c > 0.0 {
            rho *= (depth / c).max(1.0);
        }
    }
    Leaf {
        key: group[0].key,
        rho: rho as f32,
        area: area_in as f32,
        albedo: (albedo / area_t).as_vec3().to_array(),
        ellipsoid: ellipsoid.to_stored(),
    }
}

/// Density of a voxel filled as inside: transmittance `1 - MAX_COVERAGE` across one voxel.
pub fn solid_density(resolution: u32) -> f32 {
    (-(1.0 - MAX_COVERAGE).ln() * resolution as f64) as f32
}

/// Interior voxels of a closed mesh that hold no surface: a voxel is inside when the winding
/// number of the mesh around its centre, counted along the +z column through it, is non-zero.
fn fill_interior(
    mesh: &Mesh,
    triangles: &[([u32; 3], u32)],
    grid: &Grid,
    colors: &[[f32; 3]],
    options: &VoxelizeOptions,
    surface: &[Leaf],
) -> Result<Vec<Leaf>> {
    let n = grid.n as usize;
    // Crossings of each column (i, j) through voxel centres: (z in grid units, +1/-1, material).
    let crossings: Vec<Vec<(u32, f64, i32, u32)>> = triangles
        .par_chunks(1024)
        .map(|tris| {
            let mut out = Vec::new();
            for (t, material) in tris {
                let p = t.map(|i| grid.to_grid(mesh.positions[i as usize].as_dvec3()));
                column_crossings(&p, grid, *material, &mut out);
            }
            out
        })
        .collect();
    let mut by_column: Vec<(u32, f64, i32, u32)> = crossings.into_iter().flatten().collect();
    by_column
        .par_sort_unstable_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)).then(a.2.cmp(&b.2)));

    // Count first, so the cap refuses before anything is allocated for the fill.
    let mut runs: Vec<(u32, u32, u32, u32)> = Vec::new(); // (column, z0, z1, material)
    let mut count = 0u64;
    for col in by_column.chunk_by(|a, b| a.0 == b.0) {
        let mut winding = 0;
        for w in col.windows(2) {
            winding += w[0].2;
            if winding != 0 {
                // Voxel centres k + 0.5 in (z0, z1).
                let z0 = (w[0].1 - 0.5).ceil().max(0.0) as u32;
                let z1 = ((w[1].1 - 0.5).floor() as i64 + 1).clamp(0, n as i64) as u32;
                if z1 > z0 {
                    runs.push((w[0].0, z0, z1, w[0].3));
                    count += (z1 - z0) as u64;
                }
            }
        }
    }
    if count + surface.len() as u64 > options.max_voxels {
        return Err(too_many(count + surface.len() as u64, options.max_voxels));
    }
    let rho = solid_density(grid.n);
    let sphere = Ellipsoid::sphere().to_stored();
    let mut out = Vec::with_capacity(count as usize);
    for (col, z0, z1, material) in runs {
        let (i, j) = (col % n as u32, col / n as u32);
        for k in z0..z1 {
            let key = morton_encode(i, j, k);
            if surface.binary_search_by_key(&key, |l| l.key).is_ok() {
                continue;
            }
            out.push(Leaf {
                key,
                rho,
                area: 0.0,
                albedo: colors[material as usize],
                ellipsoid: sphere,
            });
        }
    }
    Ok(out)
}

/// Where a triangle crosses the vertical lines through voxel centres `(i + .5, j + .5)`.
/// Edges use a half-open rule (a centre on an edge belongs to one side only) so that a column
/// through a shared edge of a closed mesh counts exactly one crossing.
fn column_crossings(
    p: &[DVec3; 3],
    grid: &Grid,
    material: u32,
    out: &mut Vec<(u32, f64, i32, u32)>,
) {
    let n = grid.n as i64;
    let area2 = (p[1].x - p[0].x) * (p[2].y - p[0].y) - (p[2].x - p[0].x) * (p[1].y - p[0].y);
    if area2 == 0.0 {
        return;
    }
    let sign = if area2 > 0.0 { 1 } else { -1 };
    let (xmin, xmax) = (
        p[0].x.min(p[1].x).min(p[2].x),
        p[0].x.max(p[1].x).max(p[2].x),
    );
    let (ymin, ymax) = (
        p[0].y.min(p[1].y).min(p[2].y),
        p[0].y.max(p[1].y).max(p[2].y),
    );
    let i0 = ((xmin - 0.5).ceil() as i64).max(0);
    let i1 = ((xmax - 0.5).floor() as i64).min(n - 1);
    let j0 = ((ymin - 0.5).ceil() as i64).max(0);
    let j1 = ((ymax - 0.5).floor() as i64).min(n - 1);
    // Edge function with a top-left style tie rule, oriented so the inside is positive.
    let edge = |a: DVec3, b: DVec3, x: f64, y: f64| -> bool {
        let (ex, ey) = ((b.x - a.x) * sign as f64, (b.y - a.y) * sign as f64);
        let w = ex * (y - a.y) - ey * (x - a.x);
        w > 0.0 || (w == 0.0 && (ey < 0.0 || (ey == 0.0 && ex > 0.0)))
    };
    for j in j0..=j1 {
        let y = j as f64 + 0.5;
        for i in i0..=i1 {
            let x = i as f64 + 0.5;
            if edge(p[0], p[1], x, y) && edge(p[1], p[2], x, y) && edge(p[2], p[0], x, y) {
                // Barycentric height of the plane at (x, y).
                let l1 =
                    ((x - p[0].x) * (p[2].y - p[0].y) - (p[2].x - p[0].x) * (y - p[0].y)) / area2;
                let l2 =
                    ((p[1].x - p[0].x) * (y - p[0].y) - (x - p[0].x) * (p[1].y - p[0].y)) / area2;
                let z = p[0].z + l1 * (p[1].z - p[0].z) + l2 * (p[2].z - p[0].z);
                // Facing -z means the column enters the solid here (outward normals).
                out.push(((j * n + i) as u32, z, -sign, material));
            }
        }
    }
}

/// The leaves of a committed sample (`fixtures/samples/NAME`) at resolution `n`, in the unit box
/// when cyclic: for tests.
#[cfg(test)]
pub fn fixture_leaves(name: &str, n: u32, cyclic: bool) -> Leaves {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/samples")
        .join(name);
    let mesh = crate::mesh::load(&path).expect("the committed fixtures/samples load");
    let options = VoxelizeOptions {
        resolution: n,
        cyclic,
        bounds: cyclic.then_some((DVec3::ZERO, DVec3::ONE)),
        ..Default::default()
    };
    voxelize(&mesh, &options, &crate::progress::Silent)
        .expect("voxelizes")
        .0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::progress::Silent;
    use crate::texel::leaves::morton_decode;
    use glam::{DMat3, Vec3};

    fn quad(corners: [DVec3; 4]) -> Mesh {
        Mesh::from_polygons(
            corners.iter().map(|p| p.as_vec3()).collect(),
            &[vec![0, 1, 2, 3]],
        )
    }

    fn run(mesh: &Mesh, options: &VoxelizeOptions) -> (Leaves, VoxelizeStats) {
        voxelize(mesh, options, &Silent).expect("voxelize succeeds")
    }

    /// The ellipsoid axis with the shortest (or longest) length, and the length ratio.
    fn axes(l: &Leaf) -> (DVec3, DVec3, f64) {
        let e = l.ellipsoid.to_ellipsoid();
        let (mut imin, mut imax) = (0, 0);
        for i in 0..3 {
            if e.lengths[i] < e.lengths[imin] {
                imin = i;
            }
            if e.lengths[i] > e.lengths[imax] {
                imax = i;
            }
        }
        (e.basis.col(imin), e.basis.col(imax), e.anisotropy())
    }

    /// A closed UV sphere mesh.
    fn sphere_mesh(c: DVec3, r: f64, seg: u32, stacks: u32) -> Mesh {
        let mut pos = vec![(c - DVec3::Z * r).as_vec3()];
        for k in 1..stacks {
            let th = PI_F * k as f64 / stacks as f64;
            for s in 0..seg {
                let ph = std::f64::consts::TAU * s as f64 / seg as f64;
                pos.push(
                    (c + DVec3::new(th.sin() * ph.cos(), th.sin() * ph.sin(), -th.cos()) * r)
                        .as_vec3(),
                );
            }
        }
        pos.push((c + DVec3::Z * r).as_vec3());
        let top = pos.len() as u32 - 1;
        let ring = |k: u32, s: u32| 1 + k * seg + (s % seg);
        let mut polys = Vec::new();
        for s in 0..seg {
            polys.push(vec![0, ring(0, s + 1), ring(0, s)]);
            for k in 0..stacks - 2 {
                polys.push(vec![
                    ring(k, s),
                    ring(k, s + 1),
                    ring(k + 1, s + 1),
                    ring(k + 1, s),
                ]);
            }
            polys.push(vec![ring(stacks - 2, s), ring(stacks - 2, s + 1), top]);
        }
        Mesh::from_polygons(pos, &polys)
    }
    const PI_F: f64 = std::f64::consts::PI;

    #[test]
    fn morton_round_trips() {
        for (x, y, z) in [(0, 0, 0), (1, 2, 3), (1023, 0, 511), (1023, 1023, 1023)] {
            assert_eq!(morton_decode(morton_encode(x, y, z)), (x, y, z));
        }
        assert!(morton_encode(1, 0, 0) < morton_encode(0, 1, 0));
    }

    #[test]
    fn unit_square_gives_flat_voxels_with_unit_total_area() {
        let mesh = quad([
            DVec3::new(0.0, 0.0, 0.0),
            DVec3::new(1.0, 0.0, 0.0),
            DVec3::new(1.0, 1.0, 0.0),
            DVec3::new(0.0, 1.0, 0.0),
        ]);
        let (leaves, stats) = run(
            &mesh,
            &VoxelizeOptions {
                resolution: 64,
                ..Default::default()
            },
        );
        let n = leaves.leaves.len() as f64;
        assert!((n - 4096.0).abs() <= 0.01 * 4096.0, "{n} voxels");
        let area: f64 = leaves.leaves.iter().map(|l| l.area as f64).sum();
        assert!((area - 1.0).abs() < 1e-6, "area {area}");
        assert!((stats.area - 1.0).abs() < 1e-6);
        for l in &leaves.leaves {
            let (short, _, ratio) = axes(l);
            assert!(short.dot(DVec3::Z).abs() > 0.9999, "short axis {short}");
            assert!(ratio >= 10.0, "ratio {ratio}");
        }
    }

    #[test]
    fn tilted_square_area_is_exact_at_odd_angles() {
        // A square of side 0.7 tilted about two axes: its area (0.49) is independent of the grid.
        let r = DMat3::from_rotation_x(0.3) * DMat3::from_rotation_y(0.7);
        let c = DVec3::splat(0.5);
        let pts = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
            .map(|(x, y)| c + r * DVec3::new(x * 0.35, y * 0.35, 0.0));
        let bounds = Some((DVec3::ZERO, DVec3::ONE));
        for n in [8, 32, 128] {
            let (_, stats) = run(
                &quad(pts),
                &VoxelizeOptions {
                    resolution: n,
                    bounds,
                    ..Default::default()
                },
            );
            assert!(
                (stats.area - 0.49).abs() < 1e-6,
                "N={n}: area {}",
                stats.area
            );
        }
    }

    #[test]
    fn thin_cylinder_walls_give_needles_along_the_axis() {
        // An open 16-sided tube along z of radius 0.02 inside the unit box: each voxel holds
        // several facets whose normals span the xy plane, so the ellipsoid is a needle along z.
        let sides = 16;
        let mut pos = Vec::new();
        for z in [0.1f32, 0.9] {
            for s in 0..sides {
                let a = std::f32::consts::TAU * s as f32 / sides as f32;
                pos.push(Vec3::new(0.5 + 0.02 * a.cos(), 0.5 + 0.02 * a.sin(), z));
            }
        }
        let polys: Vec<Vec<u32>> = (0..sides)
            .map(|s| vec![s, (s + 1) % sides, sides + (s + 1) % sides, sides + s])
            .collect();
        let mesh = Mesh::from_polygons(pos, &polys);
        let opts = VoxelizeOptions {
            resolution: 16,
            bounds: Some((DVec3::ZERO, DVec3::ONE)),
            ..Default::default()
        };
        let (leaves, _) = run(&mesh, &opts);
        assert!(!leaves.leaves.is_empty());
        for l in &leaves.leaves {
            let (_, long, ratio) = axes(l);
            assert!(long.dot(DVec3::Z).abs() > 0.999, "long axis {long}");
            assert!(ratio >= 10.0, "ratio {ratio}");
        }
    }

    #[test]
    fn sphere_clipped_areas_sum_to_the_mesh_area() {
        let mesh = sphere_mesh(DVec3::splat(0.5), 0.37, 24, 12);
        let want = mesh.area();
        for n in [16, 64] {
            let (leaves, stats) = run(
                &mesh,
                &VoxelizeOptions {
                    resolution: n,
                    bounds: Some((DVec3::ZERO, DVec3::ONE)),
                    ..Default::default()
                },
            );
            let sum: f64 = leaves.leaves.iter().map(|l| l.area as f64).sum();
            // f32 storage of each leaf's area: relative error below 1e-7 each.
            assert!((sum - want).abs() < 1e-6 * want, "N={n}: {sum} vs {want}");
            assert!((stats.area - want).abs() < 1e-6 * want);
        }
    }

    #[test]
    fn rotating_the_input_rotates_the_ellipsoids() {
        // A square through the centre of a cube-shaped box, then the same square rotated about
        // the box centre: every leaf's short axis follows the rotated normal.
        let c = DVec3::splat(0.5);
        let pts = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
            .map(|(x, y)| DVec3::new(x * 0.3, y * 0.3, 0.013));
        let bounds = Some((DVec3::ZERO, DVec3::ONE));
        let opts = VoxelizeOptions {
            resolution: 32,
            bounds,
            ..Default::default()
        };
        for r in [
            DMat3::from_rotation_x(0.5),
            DMat3::from_rotation_y(-1.1) * DMat3::from_rotation_z(0.4),
        ] {
            let (leaves, stats) = run(&quad(pts.map(|p| c + r * p)), &opts);
            let normal = r * DVec3::Z;
            assert!((stats.area - 0.36).abs() < 1e-6);
            for l in &leaves.leaves {
                let (short, _, _) = axes(l);
                assert!(
                    short.dot(normal).abs() > 0.9999,
                    "short {short} vs normal {normal}"
                );
            }
        }
    }

    #[test]
    fn cyclic_texels_wrap_without_a_seam() {
        // A vertical strip crossing the x = 1 side: cyclic keeps all its area, and shifting the
        // geometry by whole voxels shifts the leaves cyclically, with nothing lost at the side.
        let n = 16u32;
        let strip = |x0: f64| {
            quad([
                DVec3::new(x0, 0.3, 0.1),
                DVec3::new(x0 + 0.4, 0.5, 0.1),
                DVec3::new(x0 + 0.4, 0.5, 0.8),
                DVec3::new(x0, 0.3, 0.8),
            ])
        };
        let bounds = Some((DVec3::ZERO, DVec3::ONE));
        let cyc = VoxelizeOptions {
            resolution: n,
            bounds,
            cyclic: true,
            ..Default::default()
        };
        let flat = VoxelizeOptions {
            cyclic: false,
            ..cyc.clone()
        };
        let full = strip(0.1).area();
        let (a, sa) = run(&strip(0.8), &cyc);
        let (_, sb) = run(&strip(0.8), &flat);
        assert!(
            (sa.area - full).abs() < 1e-6,
            "cyclic keeps the area: {} vs {full}",
            sa.area
        );
        assert!(sb.area < full * 0.6, "non-cyclic crops at the side");
        // Shift by 5 voxels in x (0.8 -> 0.8 + 5/16 wraps past the side).
        let (b, _) = run(&strip(0.8 + 5.0 / n as f64), &cyc);
        assert_eq!(a.leaves.len(), b.leaves.len());
        let mut shifted: Vec<(u32, f32)> = a
            .leaves
            .iter()
            .map(|l| {
                let (x, y, z) = morton_decode(l.key);
                (morton_encode((x + 5) % n, y, z), l.area)
            })
            .collect();
        shifted.sort_by_key(|s| s.0);
        for (s, l) in shifted.iter().zip(&b.leaves) {
            assert_eq!(s.0, l.key);
            assert!(
                (s.1 - l.area).abs() < 1e-6 * full as f32,
                "{} vs {}",
                s.1,
                l.area
            );
        }
    }

    #[test]
    fn solid_fill_matches_the_box_volume() {
        // A closed cube [0.2, 0.8]^3 in the unit box at N = 32 spans grid [6.4, 25.6]: voxel
        // centres k + 0.5 for k = 6..=25 lie inside, 20 per axis, 20^3 in all.
        let lo = DVec3::splat(0.2);
        let hi = DVec3::splat(0.8);
        let c = |i: usize| {
            DVec3::new(
                if i & 1 != 0 { hi.x } else { lo.x },
                if i & 2 != 0 { hi.y } else { lo.y },
                if i & 4 != 0 { hi.z } else { lo.z },
            )
        };
        let pos: Vec<Vec3> = (0..8).map(|i| c(i).as_vec3()).collect();
        let faces = [
            [0, 2, 3, 1],
            [4, 5, 7, 6],
            [0, 1, 5, 4],
            [2, 6, 7, 3],
            [0, 4, 6, 2],
            [1, 3, 7, 5],
        ];
        let mesh = Mesh::from_polygons(pos, &faces.map(|f| f.to_vec()));
        let opts = VoxelizeOptions {
            resolution: 32,
            bounds: Some((DVec3::ZERO, DVec3::ONE)),
            solid: true,
            ..Default::default()
        };
        let (leaves, stats) = run(&mesh, &opts);
        // Count voxels with centres strictly inside by brute force.
        let inside = |k: u32| {
            let x = (k as f64 + 0.5) / 32.0;
            x > 0.2 && x < 0.8
        };
        let mut want = 0;
        for z in 0..32 {
            for y in 0..32 {
                for x in 0..32 {
                    if inside(x) && inside(y) && inside(z) {
                        let key = morton_encode(x, y, z);
                        if leaves.leaves.binary_search_by_key(&key, |l| l.key).is_err() {
                            panic!("voxel {x},{y},{z} inside but not filled");
                        }
                        want += 1;
                    }
                }
            }
        }
        assert_eq!(want, 20 * 20 * 20);
        assert!(stats.solid_voxels > 0 && stats.voxels >= want);
        assert!(leaves.leaves.windows(2).all(|w| w[0].key < w[1].key));
    }

    #[test]
    fn output_is_identical_at_one_and_two_threads() {
        let mesh = sphere_mesh(DVec3::new(0.4, 0.5, 0.55), 0.33, 32, 16);
        let opts = VoxelizeOptions {
            resolution: 64,
            ..Default::default()
        };
        let bytes = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("pool");
            pool.install(|| crate::format::leaves::encode(&run(&mesh, &opts).0).expect("encode"))
        };
        assert_eq!(bytes(1), bytes(2));
    }

    #[test]
    fn voxel_cap_is_enforced() {
        let mesh = sphere_mesh(DVec3::splat(0.5), 0.4, 16, 8);
        let opts = VoxelizeOptions {
            resolution: 128,
            max_voxels: 1000,
            ..Default::default()
        };
        let err = voxelize(&mesh, &opts, &Silent).unwrap_err();
        assert_eq!(err.exit_code(), 2);
        assert!(err.message().contains("cap"), "{err}");
    }

    #[test]
    fn opaque_surface_blocks_most_light_across_its_voxel() {
        let mesh = quad([
            DVec3::new(0.0, 0.0, 0.5),
            DVec3::new(1.0, 0.0, 0.5),
            DVec3::new(1.0, 1.0, 0.5),
            DVec3::new(0.0, 1.0, 0.5),
        ]);
        let bounds = Some((DVec3::ZERO, DVec3::ONE));
        let n = 16;
        for (mode, want) in [
            (DensityMode::Coverage, 1.0 - MAX_COVERAGE),
            (DensityMode::Area, (-1.0f64).exp()),
        ] {
            let (leaves, _) = run(
                &mesh,
                &VoxelizeOptions {
                    resolution: n,
                    bounds,
                    density: mode,
                    ..Default::default()
                },
            );
            for l in &leaves.leaves {
                // Transmittance across one voxel along the normal: exp(-rho sigma(z) / N).
                let sigma = l.ellipsoid.to_ellipsoid().projected_area(DVec3::Z);
                let t = (-(l.rho as f64) * sigma / n as f64).exp();
                assert!(
                    (t - want).abs() < 1e-3,
                    "{mode:?}: transmittance {t}, want {want}"
                );
            }
        }
    }

    /// The faces of `mesh` with material `m` whose corners satisfy `keep`, as a mesh of their own.
    fn select(mesh: &Mesh, m: u32, keep: impl Fn(Vec3) -> bool) -> Mesh {
        let mut out = mesh.clone();
        out.faces.retain(|f| {
            f.material == m
                && mesh.corners[f.first as usize..(f.first + f.count) as usize]
                    .iter()
                    .all(|c| keep(mesh.positions[c.position as usize]))
        });
        out
    }

    /// Brute-force reference, independent of the voxelizer's clipping and sub-sampling: every
    /// triangle sampled on a fine barycentric grid, nearest-texel lookup, sRGB by its formula;
    /// returns per voxel of an `n^3` grid over `box_` the covered area and the
    /// covered-area-weighted colour sum.
    fn reference(
        mesh: &Mesh,
        box_: (DVec3, DVec3),
        n: u32,
        grid: usize,
    ) -> std::collections::HashMap<u32, (f64, DVec3)> {
        let mut out = std::collections::HashMap::new();
        let srgb = |c: u8| {
            let c = c as f64 / 255.0;
            if c <= 0.04045 {
                c / 12.92
            } else {
                ((c + 0.055) / 1.055).powf(2.4)
            }
        };
        for (c, m) in mesh.triangle_corners() {
            let mat = &mesh.materials[m as usize];
            let p = c.map(|c| mesh.positions[c.position as usize].as_dvec3());
            let uv = c.map(|c| mesh.uvs[c.uv as usize].as_dvec2());
            let area = 0.5 * (p[1] - p[0]).cross(p[2] - p[0]).length();
            let per = area / (grid * grid) as f64;
            for i in 0..grid {
                for j in 0..grid - i {
                    for (a, b) in [(1.0 / 3.0, 1.0 / 3.0), (2.0 / 3.0, 2.0 / 3.0)] {
                        if a > 0.5 && i + j + 1 >= grid {
                            continue;
                        }
                        let (s, t) = ((i as f64 + a) / grid as f64, (j as f64 + b) / grid as f64);
                        let q = p[0] * (1.0 - s - t) + p[1] * s + p[2] * t;
                        let w = uv[0] * (1.0 - s - t) + uv[1] * s + uv[2] * t;
                        let tex = mat.color_texture.as_ref().expect("a textured material");
                        let img = &mesh.images[tex.image as usize];
                        let mut v = w.y;
                        if tex.v_up {
                            v = 1.0 - v;
                        }
                        let x = ((w.x * img.width as f64).floor() as i64)
                            .rem_euclid(img.width as i64) as usize;
                        let y = ((v * img.height as f64).floor() as i64)
                            .rem_euclid(img.height as i64) as usize;
                        let px = img.texels[y * img.width as usize + x];
                        let cov = match mat.alpha_mode {
                            crate::mesh::AlphaMode::Opaque => 1.0,
                            crate::mesh::AlphaMode::Blend => px[3] as f64 / 255.0,
                            crate::mesh::AlphaMode::Mask(c) => {
                                ((px[3] as f32 / 255.0) >= c) as u8 as f64
                            }
                        };
                        let cell = ((q - box_.0) / (box_.1 - box_.0) * n as f64)
                            .floor()
                            .clamp(DVec3::ZERO, DVec3::splat(n as f64 - 1.0));
                        let key = morton_encode(cell.x as u32, cell.y as u32, cell.z as u32);
                        let colour = DVec3::new(srgb(px[0]), srgb(px[1]), srgb(px[2]))
                            * DVec3::from_array(mat.color.map(f64::from));
                        let e = out.entry(key).or_insert((0.0, DVec3::ZERO));
                        e.0 += per * cov;
                        e.1 += colour * per * cov;
                    }
                }
            }
        }
        out
    }

    /// `AlphaBlendModeTest.glb`: five quads with the same alpha ramp, OPAQUE, BLEND and MASK at
    /// 0.25, 0.5, 0.75. Each quad's covered area, voxel by voxel, matches the brute-force
    /// reference; the totals follow the modes (OPAQUE all of it, BLEND the mean alpha, MASK
    /// less as the cutoff rises).
    #[test]
    fn alpha_modes_cover_what_the_texture_says() {
        let mesh = crate::mesh::load(&crate::mesh::shared_asset("AlphaBlendModeTest.glb"))
            .expect("the asset imports");
        let mut fractions = std::collections::HashMap::new();
        for name in [
            "MatOpaque",
            "MatBlend",
            "MatCutoff25",
            "MatCutoffDefault",
            "MatCutoff75",
        ] {
            let m = mesh
                .materials
                .iter()
                .position(|m| m.name == name)
                .expect(name) as u32;
            // The test quads stand at z = 0, y >= 0.1 (the arrows and decals lie elsewhere).
            let quad = select(&mesh, m, |p| p.z == 0.0 && p.y > 0.05);
            assert_eq!(quad.faces.len(), 2, "{name}: one quad");
            let (lo, hi) = quad.bounds().unwrap();
            let box_ = (
                lo - DVec3::new(0.0, 0.0, 0.5),
                hi + DVec3::new(0.0, 0.0, 0.5),
            );
            let n = 16;
            let (leaves, stats) = run(
                &quad,
                &VoxelizeOptions {
                    resolution: n,
                    bounds: Some(box_),
                    ..Default::default()
                },
            );
            let want = reference(&quad, box_, n, 1500);
            let geometric = quad.area();
            assert!((stats.geometric_area - geometric).abs() < 1e-6 * geometric);
            let covered_ref: f64 = want.values().map(|v| v.0).sum();
            let mut diff = 0.0;
            for l in &leaves.leaves {
                diff += (l.area as f64 - want.get(&l.key).map_or(0.0, |v| v.0)).abs();
            }
            for (k, v) in &want {
                if leaves.leaves.binary_search_by_key(k, |l| l.key).is_err() {
                    diff += v.0;
                }
            }
            // Bilinear against nearest-texel lookups differ within half a texel of each alpha
            // edge: about 1% of the quad here (the ramp's steps and the labels' outlines).
            assert!(
                diff <= 0.015 * geometric,
                "{name}: per-voxel covered area off by {diff} of {geometric}"
            );
            let f = stats.area / stats.geometric_area;
            assert!(
                (f - covered_ref / geometric).abs() < 0.01,
                "{name}: covered fraction {f}, reference {}",
                covered_ref / geometric
            );
            fractions.insert(name, f);
        }
        assert!((fractions["MatOpaque"] - 1.0).abs() < 1e-6);
        assert!(fractions["MatBlend"] < 0.9 && fractions["MatBlend"] > 0.3);
        assert!(fractions["MatCutoff25"] > fractions["MatCutoffDefault"] + 0.05);
        assert!(fractions["MatCutoffDefault"] > fractions["MatCutoff75"] + 0.05);
    }

    /// `GlassVaseFlowers.glb`: the flower and leaf cards (alpha MASK) cover what the
    /// brute-force reference says, less than their own area; `ignore_alpha` gives the whole
    /// cards back.
    #[test]
    fn alpha_masked_cards_cover_less_than_their_area() {
        let mesh = crate::mesh::load(&crate::mesh::shared_asset("GlassVaseFlowers.glb"))
            .expect("the asset imports");
        let m = mesh
            .materials
            .iter()
            .position(|m| m.name == "Flowers")
            .unwrap() as u32;
        let flowers = select(&mesh, m, |_| true);
        let options = VoxelizeOptions {
            resolution: 64,
            ..Default::default()
        };
        let (_, masked) = run(&flowers, &options);
        let (_, whole) = run(
            &flowers,
            &VoxelizeOptions {
                ignore_alpha: true,
                ..options.clone()
            },
        );
        let f = masked.area / masked.geometric_area;
        let box_ = reference_box(&flowers, None).unwrap();
        let r: f64 = reference(&flowers, box_, 64, 40)
            .values()
            .map(|v| v.0)
            .sum();
        let want = r / flowers.area();
        assert!(
            (f - want).abs() < 0.01,
            "covered fraction {f}, reference {want}"
        );
        // The cards are cut close to the leaves' outlines: alpha trims about 5% more.
        assert!(f < 0.97, "covered fraction {f}");
        assert!((whole.area - whole.geometric_area).abs() < 1e-9 * whole.area);
        assert!((whole.geometric_area - flowers.area()).abs() < 1e-4 * flowers.area());
        assert!(masked.voxels < whole.voxels);
    }

    /// `animal-fox.obj`: the albedo comes from `map_Kd` (times `Kd` white), not from the
    /// material's white: the area-weighted mean albedo matches the brute-force reference, and
    /// the leaves' colours differ from one another.
    #[test]
    fn map_kd_gives_the_albedo() {
        let mesh = crate::mesh::load(&crate::mesh::shared_asset("animal-fox.obj"))
            .expect("the asset imports");
        assert!(mesh.materials.iter().any(|m| m.color_texture.is_some()));
        let box_ = crate::voxelize::reference_box(&mesh, None).unwrap();
        let n = 32;
        let (leaves, stats) = run(
            &mesh,
            &VoxelizeOptions {
                resolution: n,
                bounds: Some(box_),
                ..Default::default()
            },
        );
        let want = reference(&mesh, box_, n, 64);
        let (a, c) = want
            .values()
            .fold((0.0, DVec3::ZERO), |(a, c), v| (a + v.0, c + v.1));
        let want_mean = c / a;
        let mut mean = DVec3::ZERO;
        for l in &leaves.leaves {
            mean += Vec3::from_array(l.albedo).as_dvec3() * l.area as f64;
        }
        mean /= stats.area;
        assert!(
            (mean - want_mean).abs().max_element() < 0.01,
            "mean albedo {mean}, reference {want_mean}"
        );
        assert!(mean.max_element() < 0.9, "not the material's white: {mean}");
        let spread = leaves
            .leaves
            .iter()
            .map(|l| (Vec3::from_array(l.albedo).as_dvec3() - mean).length())
            .fold(0.0, f64::max);
        assert!(spread > 0.2, "the texture's colours vary: {spread}");
    }

    /// glTF `COLOR_0` times `baseColorFactor`: a square whose vertex colours run from red
    /// (x = 0) to green (x = 1), factor 0.5; each voxel column's albedo is the mean of the linear
    /// gradient over it, exactly (the sub-sampling integrates linear functions exactly).
    #[test]
    fn vertex_colours_multiply_the_base_colour() {
        let dir = tempfile::tempdir().expect("tempdir");
        let pos: [f32; 12] = [0.0, 0.0, 0.5, 1.0, 0.0, 0.5, 1.0, 1.0, 0.5, 0.0, 1.0, 0.5];
        let col: [f32; 16] = [
            1.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0, 0.0, 1.0,
        ];
        let idx: [u16; 6] = [0, 1, 2, 0, 2, 3];
        let mut bin: Vec<u8> = pos.iter().flat_map(|f| f.to_le_bytes()).collect();
        bin.extend(col.iter().flat_map(|f| f.to_le_bytes()));
        bin.extend(idx.iter().flat_map(|i| i.to_le_bytes()));
        std::fs::write(dir.path().join("q.bin"), &bin).expect("write");
        let gltf = r#"{
  "asset": {"version": "2.0"},
  "buffers": [{"uri": "q.bin", "byteLength": 124}],
  "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 48},
                  {"buffer": 0, "byteOffset": 48, "byteLength": 64},
                  {"buffer": 0, "byteOffset": 112, "byteLength": 12}],
  "accessors": [{"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3",
                 "min": [0, 0, 0.5], "max": [1, 1, 0.5]},
                {"bufferView": 1, "componentType": 5126, "count": 4, "type": "VEC4"},
                {"bufferView": 2, "componentType": 5123, "count": 6, "type": "SCALAR"}],
  "materials": [{"pbrMetallicRoughness": {"baseColorFactor": [0.5, 0.5, 0.5, 1.0]}}],
  "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "COLOR_0": 1}, "indices": 2,
                              "material": 0}]}],
  "nodes": [{"mesh": 0}],
  "scenes": [{"nodes": [0]}]
}"#;
        let path = dir.path().join("q.gltf");
        std::fs::write(&path, gltf).expect("write");
        let mesh = crate::mesh::load(&path).expect("loads");
        assert_eq!(mesh.colors.len(), 4);
        let (leaves, _) = run(
            &mesh,
            &VoxelizeOptions {
                resolution: 4,
                bounds: Some((DVec3::ZERO, DVec3::ONE)),
                ..Default::default()
            },
        );
        assert_eq!(leaves.leaves.len(), 16);
        for l in &leaves.leaves {
            let (x, _, _) = morton_decode(l.key);
            let g = (x as f32 + 0.5) / 4.0;
            let want = [0.5 * (1.0 - g), 0.5 * g, 0.0];
            for k in 0..3 {
                assert!(
                    (l.albedo[k] - want[k]).abs() < 1e-4,
                    "{:?} vs {want:?}",
                    l.albedo
                );
            }
        }
    }
}
