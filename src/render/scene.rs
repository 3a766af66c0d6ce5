//! What a scene is once loaded (`crate::load` reads it from its file): camera, lights, opaque
//! triangles with their materials, texel shells over bilinear patches with their level-of-detail
//! trees, the texels, and the BVHs over them; with the settings of its render. Tracing reads
//! nothing else.

use crate::patches::merge::{is_affine, merge_affine};
use crate::patches::patch::Patch;
use crate::render::bvh::Bvh;
use crate::render::camera::Camera;
use crate::render::medium::RenderTexel;
use crate::render::settings::RenderSettings;
use crate::render::shading::PhongParams;
use crate::render::shell_tree::{self, LodNode};
use crate::render::texture::{Pyramid, TriangleLook};
use crate::texel::Texel;
use glam::{DVec2, DVec3, Vec3};

#[derive(Debug, Clone, Copy)]
pub enum LightKind {
    /// Unit direction toward the light.
    Directional(DVec3),
    Point(DVec3),
    /// A spot light at `position` shining along the unit `axis`, with KHR_lights_punctual's
    /// cone falloff: `clamp(cos(angle to the axis) * scale + offset, 0, 1)^2`, where
    /// `scale = 1 / max(0.001, cos inner - cos outer)` and `offset = -cos outer * scale`.
    Spot {
        position: DVec3,
        axis: DVec3,
        scale: f64,
        offset: f64,
    },
}

#[derive(Debug, Clone, Copy)]
pub struct Light {
    pub kind: LightKind,
    /// colour x intensity: irradiance on a surface facing a directional light; intensity
    /// (irradiance times squared distance) of a point or spot light.
    pub radiance: DVec3,
    /// A point or spot light's range: its irradiance windowed to zero there by
    /// `clamp(1 - (d / range)^4, 0, 1)` (KHR_lights_punctual's recommendation); `None`: no end.
    pub range: Option<f64>,
}

impl Light {
    /// Direction toward the light from `x`, the irradiance scale there, and the distance.
    #[inline]
    pub fn toward(&self, x: DVec3) -> (DVec3, DVec3, f64) {
        let at = |p: DVec3| {
            let v = p - x;
            let d2 = v.length_squared().max(1e-300);
            let d = d2.sqrt();
            let window = self
                .range
                .map_or(1.0, |r| (1.0 - (d / r).powi(4)).clamp(0.0, 1.0));
            (v / d, d2, d, window)
        };
        match self.kind {
            LightKind::Directional(d) => (d, self.radiance, f64::INFINITY),
            LightKind::Point(p) => {
                let (l, d2, d, window) = at(p);
                if self.range.is_none() {
                    return (l, self.radiance / d2, d);
                }
                (l, self.radiance * (window / d2), d)
            }
            LightKind::Spot {
                position,
                axis,
                scale,
                offset,
            } => {
                let (l, d2, d, window) = at(position);
                let cone = ((-l).dot(axis) * scale + offset).clamp(0.0, 1.0);
                (l, self.radiance * (window * cone * cone / d2), d)
            }
        }
    }
}

#[derive(Debug, Clone, Copy)]
pub struct Material {
    pub color: DVec3,
    pub phong: PhongParams,
    /// Index into `Looks::materials` where the surface is textured, vertex-coloured or
    /// alpha-tested (`color` then stands for nothing).
    pub look: Option<u32>,
}

/// What textured, vertex-coloured and alpha-tested opaque triangles look like.
#[derive(Debug, Clone, Default)]
pub struct Looks {
    /// A mesh's own material, and the index of the pyramid of its mesh's images.
    pub materials: Vec<(crate::mesh::Material, u32)>,
    pub pyramids: Vec<Pyramid>,
    /// Per opaque triangle, once any has a look (empty otherwise).
    pub triangles: Vec<Option<TriangleLook>>,
    /// Whether some look's alpha mode is not opaque (hits must then be tested).
    pub alpha_tested: bool,
    /// Which pyramid each mesh file's images became (one per file, however many tables read it).
    pub pyramid_of: std::collections::BTreeMap<std::path::PathBuf, u32>,
}

/// How a texel surface takes its base's colours (`tint = "base"`): the base material's look,
/// read at the base's UV under a texel point (the UVs of each shell's patch corners,
/// `Scene::base_uvs`, bilinear between them), at the level the footprint covers there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tint {
    pub look: u32,
    /// `log2` of the base texture's texels per world unit over the mapped faces.
    pub lod: f32,
}

impl Looks {
    /// The pyramid of the images of `mesh`, read from `file`: built the first time it is asked.
    pub fn pyramid_for(&mut self, file: &std::path::Path, mesh: &crate::mesh::Mesh) -> u32 {
        if let Some(&k) = self.pyramid_of.get(file) {
            return k;
        }
        self.pyramids.push(Pyramid::of_mesh(mesh));
        let k = self.pyramids.len() as u32 - 1;
        self.pyramid_of.insert(file.to_path_buf(), k);
        k
    }

    /// Colour of look `look` at `uv` (no vertex colour), read at the pyramid level a footprint
    /// of radius `r` covers where the texture has `2^lod` texels per world unit.
    pub fn material_at(&self, look: u32, uv: Option<glam::Vec2>, r: f64, lod: f32) -> DVec3 {
        let (m, pyramid) = &self.materials[look as usize];
        let level = (2.0 * r).max(1e-30).log2() as f32 + lod;
        let (c, _) = self.pyramids[*pyramid as usize].at(m, uv, [1.0; 4], level);
        Vec3::from_array(c).as_dvec3()
    }

    /// The colour tint `t` gives the point at patch coordinates `(u, v)` of a shell whose
    /// patch corners have the base UVs `corners` (`None`: the base has no UVs, its flat colour).
    pub fn tint_at(
        &self,
        t: &Tint,
        corners: Option<&[glam::Vec2; 4]>,
        u: f64,
        v: f64,
        r: f64,
    ) -> DVec3 {
        let uv = corners.map(|c| {
            let (u, v) = (u as f32, v as f32);
            c[0] * ((1.0 - u) * (1.0 - v))
                + c[1] * (u * (1.0 - v))
                + c[2] * (u * v)
                + c[3] * ((1.0 - u) * v)
        });
        self.material_at(t.look, uv, r, t.lod)
    }

    /// Give triangle `i` its look.
    pub fn set(&mut self, i: usize, look: TriangleLook) {
        if self.triangles.len() <= i {
            self.triangles.resize(i + 1, None);
        }
        self.triangles[i] = Some(look);
    }

    /// Colour and coverage of triangle `i` (of material `look`) at barycentric `(b1, b2)`,
    /// read at the pyramid level a footprint of radius `r` covers.
    pub fn at(&self, look: u32, i: u32, b1: f64, b2: f64, r: f64) -> ([f32; 3], f32) {
        let (m, pyramid) = &self.materials[look as usize];
        let Some(Some(t)) = self.triangles.get(i as usize) else {
            return m.at(&[], None, [1.0; 4]);
        };
        let (uv, vertex) = t.at(b1, b2);
        let level = (2.0 * r).max(1e-30).log2() as f32 + t.lod;
        self.pyramids[*pyramid as usize].at(m, uv, vertex, level)
    }
}

/// An opaque triangle: vertices, vertex normals (face normal where the mesh has none).
#[derive(Debug, Clone, Copy)]
pub struct Triangle {
    pub v: [Vec3; 3],
    pub n: [Vec3; 3],
    pub material: u32,
}

/// A texel shell in the scene.
#[derive(Debug, Clone, Copy)]
pub struct Shell {
    pub patch: Patch,
    /// The patch's six faces, built once at load.
    pub faces: crate::patches::patch::ShellFaces,
    pub texel: u32,
    /// The material of the opaque base surface, if rendered.
    pub base: Option<u32>,
    /// For an affine shell (`patches::merge::is_affine`, not degenerate), its inverse map
    /// `uvw = m (x - origin)`: `(m, origin)`. Its Jacobian is the same everywhere, and a ray's
    /// interval is a slab test in shell coordinates, not six ray/patch crossings.
    pub inverse: Option<(glam::DMat3, DVec3)>,
}

impl Shell {
    pub fn new(patch: Patch, texel: u32, base: Option<u32>) -> Shell {
        let inverse = is_affine(&patch)
            .then(|| {
                let j = patch.jacobian(0.5, 0.5, 0.5);
                let det = j.determinant();
                let scale = j.x_axis.length() * j.y_axis.length() * j.z_axis.length();
                (det.abs() > 1e-9 * scale && det.is_finite()).then(|| (j.inverse(), patch.p[0]))
            })
            .flatten();
        Shell {
            faces: patch.faces(),
            patch,
            texel,
            base,
            inverse,
        }
    }

    /// An affine shell's stretch of the ray `o + t d`: `(t_in, t_out, a, b)` with shell
    /// coordinates `a + b t` along it (the shell is the unit cube there, the ray straight), or
    /// `None` where it misses (or the shell is not affine). A ray with a zero component on a
    /// face of the cube counts as inside that slab.
    pub fn affine_interval(&self, o: DVec3, d: DVec3) -> Option<(f64, f64, DVec3, DVec3)> {
        let (m, origin) = self.inverse?;
        let (a, b) = (m * (o - origin), m * d);
        let (mut ta, mut tb) = (f64::NEG_INFINITY, f64::INFINITY);
        for k in 0..3 {
            if b[k] != 0.0 {
                let (e0, e1) = (-a[k] / b[k], (1.0 - a[k]) / b[k]);
                ta = ta.max(e0.min(e1));
                tb = tb.min(e0.max(e1));
            } else if !(0.0..=1.0).contains(&a[k]) {
                return None;
            }
        }
        (tb > ta).then_some((ta, tb, a, b))
    }
}

/// What the shell BVH holds: a shell, or the root of a level-of-detail tree over a grid of
/// shells (`render::shell_tree`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ShellItem {
    Shell(u32),
    Tree(u32),
}

/// An opaque primitive under the opaque BVH.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Opaque {
    Triangle(u32),
    /// The base (bottom face) of a shell.
    Base(u32),
}

/// Everything the tracer needs, loaded.
pub struct Scene {
    pub camera: Camera,
    pub settings: RenderSettings,
    pub lights: Vec<Light>,
    pub background: DVec3,
    pub ambient: DVec3,
    pub tau: f64,
    pub materials: Vec<Material>,
    pub triangles: Vec<Triangle>,
    pub looks: Looks,
    /// The shells rendered: the patches read, neighbours on one affine map merged, and the
    /// inner nodes of the level-of-detail trees.
    pub shells: Vec<Shell>,
    /// The patches read (live ones), before merging.
    pub patches: usize,
    pub texels: Vec<RenderTexel>,
    /// Per texel (as `texels`), its tint by its base's colours.
    pub tints: Vec<Option<Tint>>,
    /// Per shell (or empty), the base UVs at its patch's corners (`Surfaces::base_uvs`).
    pub base_uvs: Vec<Option<[glam::Vec2; 4]>>,
    /// The opaque primitives: triangles and the shells' bases where rendered.
    pub opaque: Vec<Opaque>,
    pub opaque_bvh: Bvh,
    /// Over `shell_items`.
    pub shell_bvh: Bvh,
    pub shell_items: Vec<ShellItem>,
    /// The nodes of every level-of-detail tree.
    pub lod: Vec<LodNode>,
    /// A length scale of the scene (its bounding box diagonal), for ray offsets.
    pub scale: f64,
}

/// What a scene shows, before its BVHs: the input of `Scene::assemble`.
pub struct Content {
    pub camera: Camera,
    pub lights: Vec<Light>,
    pub background: DVec3,
    pub ambient: DVec3,
    pub tau: f64,
    pub materials: Vec<Material>,
    pub triangles: Vec<Triangle>,
    pub looks: Looks,
    pub surfaces: Surfaces,
}

/// The texel surfaces of a scene as they are added: shells, the level-of-detail trees over them
/// and the texels they carry.
#[derive(Default)]
pub struct Surfaces {
    pub shells: Vec<Shell>,
    pub shell_items: Vec<ShellItem>,
    pub lod: Vec<LodNode>,
    pub texels: Vec<RenderTexel>,
    /// Per texel surface (as `texels`), the tint by its base's colours, if any.
    pub tints: Vec<Option<Tint>>,
    /// Per shell (as `shells`, once a tinted surface is added; empty before), the base UVs at
    /// its patch's corners.
    pub base_uvs: Vec<Option<[glam::Vec2; 4]>>,
    /// The live patches added, before merging.
    pub patches: usize,
}

impl Surfaces {
    /// Add one texel surface: `texel` tiled over `patches` (live ones), its base rendered with
    /// material `base` where given. Neighbour patches that share one affine shell map become one
    /// shell where `merge` (`patches::merge`): a ray crosses its faces once, not once per patch.
    /// Level-of-detail trees are built over the grids among them where `shell_lod > 0`.
    pub fn add(
        &mut self,
        patches: Vec<Patch>,
        texel: &Texel,
        base: Option<u32>,
        tint: Option<(Tint, Vec<[DVec2; 4]>)>,
        merge: bool,
        shell_lod: f64,
    ) {
        let index = self.texels.len() as u32;
        self.texels.push(RenderTexel::from_texel(texel));
        // A tinted surface's shells are its patches one for one (each with its base UVs): not
        // merged, no level-of-detail tree.
        let (merge, shell_lod) = match &tint {
            Some(_) => (false, 0.0),
            None => (merge, shell_lod),
        };
        let base_uvs = tint.as_ref().map(|(_, uvs)| uvs.clone());
        self.tints.push(tint.map(|(t, _)| t));
        self.patches += patches.len();
        let merged = if merge {
            merge_affine(&patches)
        } else {
            patches
        };
        // The trees' inner nodes' shells follow this texel's own.
        let first = self.shells.len() as u32;
        let trees = if shell_lod > 0.0 {
            shell_tree::build_trees(&merged, first, &mut self.lod)
        } else {
            shell_tree::Trees::none(merged.len())
        };
        self.shell_items
            .extend(trees.roots.iter().map(|&r| ShellItem::Tree(r)));
        for (q, inside) in trees.in_tree.iter().enumerate() {
            if !inside {
                self.shell_items.push(ShellItem::Shell(first + q as u32));
            }
        }
        // The tree nodes' shells have no base: the patches' bases are the opaque surface.
        let with_base = merged.into_iter().map(|q| (q, base));
        let nodes = trees.patches.into_iter().map(|q| (q, None));
        self.shells.extend(
            with_base
                .chain(nodes)
                .map(|(patch, base)| Shell::new(patch, index, base)),
        );
        // Once a surface is tinted, `base_uvs` runs along `shells` (`None` where untinted).
        if base_uvs.is_some() || !self.base_uvs.is_empty() {
            self.base_uvs.resize(first as usize, None);
            let uvs = base_uvs.unwrap_or_default();
            self.base_uvs
                .extend(uvs.iter().map(|c| Some(c.map(|x| x.as_vec2()))));
            self.base_uvs.resize(self.shells.len(), None);
        }
    }
}

impl Scene {
    /// The scene of `content` rendered with `settings`: the BVHs built (opaque triangles then
    /// shell bases; shells and trees by their bounds) and the scene's scale measured.
    pub fn assemble(content: Content, settings: RenderSettings) -> Scene {
        let Content {
            camera,
            lights,
            background,
            ambient,
            tau,
            materials,
            triangles,
            mut looks,
            surfaces,
        } = content;
        if !looks.triangles.is_empty() {
            looks.triangles.resize(triangles.len(), None);
        }
        let Surfaces {
            shells,
            shell_items,
            lod,
            texels,
            tints,
            base_uvs,
            patches,
        } = surfaces;
        let mut opaque_boxes: Vec<(Vec3, Vec3)> = triangles
            .iter()
            .map(|t| {
                (
                    t.v[0].min(t.v[1]).min(t.v[2]),
                    t.v[0].max(t.v[1]).max(t.v[2]),
                )
            })
            .collect();
        let mut lo = DVec3::splat(f64::INFINITY);
        let mut hi = DVec3::splat(f64::NEG_INFINITY);
        for b in &opaque_boxes {
            lo = lo.min(b.0.as_dvec3());
            hi = hi.max(b.1.as_dvec3());
        }
        let pad = |(a, b): (DVec3, DVec3)| {
            let e = (b - a).max_element() * 1e-6 + 1e-9;
            (
                (a - DVec3::splat(e)).as_vec3(),
                (b + DVec3::splat(e)).as_vec3(),
            )
        };
        let shell_boxes: Vec<(Vec3, Vec3)> = shells.iter().map(|s| pad(s.patch.bounds())).collect();
        let mut opaque: Vec<Opaque> = (0..triangles.len() as u32).map(Opaque::Triangle).collect();
        for (i, (s, b)) in shells.iter().zip(&shell_boxes).enumerate() {
            lo = lo.min(b.0.as_dvec3());
            hi = hi.max(b.1.as_dvec3());
            if s.base.is_some() {
                let mut blo = DVec3::splat(f64::INFINITY);
                let mut bhi = DVec3::splat(f64::NEG_INFINITY);
                for p in s.patch.p {
                    blo = blo.min(p);
                    bhi = bhi.max(p);
                }
                opaque_boxes.push(pad((blo, bhi)));
                opaque.push(Opaque::Base(i as u32));
            }
        }
        let scale = if lo.x <= hi.x {
            (hi - lo).length().max(1e-6)
        } else {
            1.0
        };
        // The opaque BVH first, then the shells': the order (and so the allocations) of before
        // the loader moved out of render/.
        let opaque_bvh = Bvh::build(&opaque_boxes);
        let shell_bvh = Bvh::build(
            &shell_items
                .iter()
                .map(|item| match *item {
                    ShellItem::Shell(i) => shell_boxes[i as usize],
                    ShellItem::Tree(root) => (lod[root as usize].lo, lod[root as usize].hi),
                })
                .collect::<Vec<_>>(),
        );
        Scene {
            camera,
            settings,
            lights,
            background,
            ambient,
            tau,
            materials,
            opaque,
            opaque_bvh,
            shell_bvh,
            shell_items,
            lod,
            triangles,
            looks,
            shells,
            patches,
            texels,
            tints,
            base_uvs,
            scale,
        }
    }

    /// How many of `shells` are the level-of-detail trees' inner nodes (one shell each).
    pub fn lod_shells(&self) -> usize {
        self.lod.iter().filter(|n| n.count > 0).count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::patches::patch::{Crossing, inside_intervals};
    use glam::DVec2;

    #[test]
    fn an_affine_shells_slab_interval_is_its_face_crossings_interval() {
        // Random sheared parallelepipeds (a parallelogram base, one oblique normal and height):
        // the slab test in shell coordinates gives the interval, and the shell coordinates at
        // its ends, that the six ray/patch crossings give.
        let mut rng = crate::math::Rng::new(11);
        let mut hits = 0;
        for _ in 0..2000 {
            let p0 = DVec3::new(
                rng.range(-2.0, 2.0),
                rng.range(-2.0, 2.0),
                rng.range(-1.0, 1.0),
            );
            let du = DVec3::new(
                rng.range(0.5, 2.0),
                rng.range(-0.3, 0.3),
                rng.range(-0.2, 0.2),
            );
            let dv = DVec3::new(
                rng.range(-0.3, 0.3),
                rng.range(0.5, 2.0),
                rng.range(-0.2, 0.2),
            );
            let n = (du.cross(dv).normalize() + rng.unit_vector() * 0.3).normalize();
            let h = rng.range(0.05, 0.5);
            let patch = Patch {
                p: [p0, p0 + du, p0 + du + dv, p0 + dv],
                n: [n; 4],
                h: [h; 4],
                st: [DVec2::ZERO, DVec2::X, DVec2::ONE, DVec2::Y],
            };
            let shell = Shell::new(patch, 0, None);
            assert!(shell.inverse.is_some(), "a parallelepiped is affine");
            // Rays from outside and from inside, toward random points of the shell.
            let target = patch.map(
                rng.range(0.0, 1.0),
                rng.range(0.0, 1.0),
                rng.range(0.0, 1.0),
            );
            let o = if rng.range(0.0, 1.0) < 0.7 {
                target + rng.unit_vector() * rng.range(0.5, 4.0)
            } else {
                patch.map(
                    rng.range(0.1, 0.9),
                    rng.range(0.1, 0.9),
                    rng.range(0.1, 0.9),
                )
            };
            let d = (target - o + rng.unit_vector() * 0.3).normalize();
            let mut c = [Crossing::NONE; 12];
            let k = patch.crossings_with(&shell.faces, o, d, &mut c);
            let bilinear: Vec<_> = inside_intervals(&c[..k]).collect();
            match (shell.affine_interval(o, d), bilinear.as_slice()) {
                (None, []) => {}
                (Some((ta, tb, a, b)), [(ca, cb)]) => {
                    hits += 1;
                    assert!((tb - cb.t).abs() < 1e-9, "exit {tb} vs {}", cb.t);
                    assert!((a + b * tb - cb.uvw).length() < 1e-7);
                    if ca.t.is_finite() {
                        assert!((ta - ca.t).abs() < 1e-9, "entry {ta} vs {}", ca.t);
                        assert!((a + b * ta - ca.uvw).length() < 1e-7);
                    } else {
                        assert!(ta < 0.0, "starts inside");
                    }
                }
                (slab, faces) => {
                    // A ray that only grazes an edge or corner may be counted by one and not
                    // the other: its stretch inside is a rounding error long.
                    let len = slab.map_or(0.0, |(a, b, _, _)| b - a)
                        + faces.iter().map(|(a, b)| b.t - a.t.max(-1e9)).sum::<f64>();
                    assert!(len < 1e-6, "slab {slab:?} vs crossings {faces:?}");
                }
            }
        }
        assert!(hits > 1000, "{hits}");
    }
}
