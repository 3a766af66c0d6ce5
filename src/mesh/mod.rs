//! Mesh import: OBJ (through tobj) and glTF 2.0 (through gltf) into one polygon soup in world
//! space, with the node transforms applied. Polygons are kept as they are (quads stay quads, for
//! `vtex map`); `triangles()` fan-splits them for the voxelizer.
//!
//! Every input problem becomes an `Error::Input` naming the file and the line (OBJ) or the
//! accessor / node (glTF); non-finite coordinates are refused. This module does no terminal I/O:
//! warnings (skipped points and lines, a missing material library) come back in `Mesh::warnings`.

mod accessor;
pub mod animation;
mod decode;
mod gltf_import;
pub mod gltf_scene;
mod obj;
pub mod texture;

use crate::error::{Error, Result};
use glam::{DVec3, Vec2, Vec3};
use std::path::Path;

/// "No attribute" in `Corner::normal` and `Corner::uv`.
pub const NONE: u32 = u32::MAX;

/// One corner of a polygon: indices into the mesh's attribute arrays.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Corner {
    pub position: u32,
    pub normal: u32,
    pub uv: u32,
    /// Index into `Mesh::colors` (glTF `COLOR_0`), or `NONE`.
    pub color: u32,
}

/// A polygon: `count` corners from `first` in `Mesh::corners`, and its material.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Face {
    pub first: u32,
    pub count: u32,
    pub material: u32,
    /// Index into `Mesh::groups`: the glTF node that placed the face, or the OBJ object.
    pub group: u32,
}

/// A material as far as vtex uses it: a linear diffuse colour and alpha, optionally textured,
/// and how alpha becomes coverage.
#[derive(Debug, Clone, PartialEq)]
pub struct Material {
    pub name: String,
    /// Linear base colour (glTF `baseColorFactor`, OBJ `Kd`); multiplies the texture.
    pub color: [f32; 3],
    /// Alpha factor (glTF `baseColorFactor[3]`, OBJ `d`); multiplies the texture's alpha.
    pub alpha: f32,
    pub alpha_mode: AlphaMode,
    /// Base colour texture (glTF `baseColorTexture`, OBJ `map_Kd`); its alpha is the coverage.
    pub color_texture: Option<texture::Texture>,
    /// A separate alpha texture (OBJ `map_d`: its alpha channel, or its first channel when the
    /// image is opaque).
    pub alpha_texture: Option<texture::Texture>,
}

/// How a surface's alpha becomes the covered fraction of its area.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AlphaMode {
    /// Alpha is ignored: the surface covers all of its area.
    Opaque,
    /// Covered where alpha is at or above the cutoff (glTF `MASK`, `alphaCutoff`, default 0.5).
    Mask(f32),
    /// Covered in proportion to alpha (glTF `BLEND`; OBJ `d` and `map_d`).
    Blend,
}

impl AlphaMode {
    /// The covered fraction of a surface element of alpha `a`.
    pub fn coverage(self, a: f32) -> f32 {
        match self {
            AlphaMode::Opaque => 1.0,
            AlphaMode::Mask(cutoff) => (a >= cutoff) as u8 as f32,
            AlphaMode::Blend => a.clamp(0.0, 1.0),
        }
    }
}

impl Material {
    /// Whether the material's colour or coverage varies over a surface (textures, or the mesh's
    /// vertex colours), so that the voxelizer must sample it over each piece.
    pub fn varies(&self) -> bool {
        let alpha_matters = self.alpha_mode != AlphaMode::Opaque;
        self.color_texture.is_some() || (alpha_matters && self.alpha_texture.is_some())
    }

    /// Linear colour and coverage at one point, given the UV there (if any) and the vertex
    /// colour there (`[1; 4]` without one).
    pub fn at(
        &self,
        images: &[texture::Image],
        uv: Option<Vec2>,
        vertex: [f32; 4],
    ) -> ([f32; 3], f32) {
        let mut c = [
            self.color[0] * vertex[0],
            self.color[1] * vertex[1],
            self.color[2] * vertex[2],
        ];
        let mut a = self.alpha * vertex[3];
        if let Some(uv) = uv {
            if let Some(t) = &self.color_texture {
                let s = t.sample(&images[t.image as usize], uv);
                for k in 0..3 {
                    c[k] *= s[k];
                }
                a *= s[3];
            }
            if let Some(t) = &self.alpha_texture {
                let image = &images[t.image as usize];
                let s = t.sample(image, uv);
                a *= if image.opaque { s[0] } else { s[3] };
            }
        }
        (c, self.alpha_mode.coverage(a))
    }
}

/// A polygon mesh in world space.
#[derive(Debug, Clone, Default)]
pub struct Mesh {
    pub positions: Vec<Vec3>,
    pub normals: Vec<Vec3>,
    pub uvs: Vec<Vec2>,
    /// Linear RGBA vertex colours (glTF `COLOR_0`).
    pub colors: Vec<[f32; 4]>,
    pub corners: Vec<Corner>,
    pub faces: Vec<Face>,
    /// Always holds at least one material (index 0 is a neutral grey default where none is given).
    pub materials: Vec<Material>,
    /// The decoded images the materials' textures look up.
    pub images: Vec<texture::Image>,
    /// The names of the faces' groups: per placed glTF node its node's name, per OBJ object
    /// (`o`, or `g` where the file has no `o`) its name; "" where the file names none.
    pub groups: Vec<String>,
    pub warnings: Vec<String>,
    /// Every file the import read, the mesh file first (material libraries, buffers): what a
    /// build hashes and `render --depfile` lists.
    pub files: Vec<std::path::PathBuf>,
}

impl Mesh {
    pub(crate) fn new() -> Mesh {
        Mesh {
            materials: vec![default_material()],
            ..Mesh::default()
        }
    }

    /// A mesh of polygons over `positions` (each polygon a list of position indices), one material.
    pub fn from_polygons(positions: Vec<Vec3>, polygons: &[Vec<u32>]) -> Mesh {
        let mut mesh = Mesh::new();
        mesh.positions = positions;
        mesh.groups.push(String::new());
        for poly in polygons {
            let corners: Vec<Corner> = poly
                .iter()
                .map(|&p| Corner {
                    position: p,
                    normal: NONE,
                    uv: NONE,
                    color: NONE,
                })
                .collect();
            mesh.push_face(&corners, 0, 0);
        }
        mesh
    }

    /// Number of triangles after fan-splitting every polygon (n-gon: n - 2).
    pub fn triangle_count(&self) -> usize {
        self.faces
            .iter()
            .map(|f| f.count.saturating_sub(2) as usize)
            .sum()
    }

    /// The fan-split triangles as `[position index; 3]` with their material.
    pub fn triangles(&self) -> Vec<([u32; 3], u32)> {
        let mut out = Vec::with_capacity(self.triangle_count());
        for f in &self.faces {
            let c = &self.corners[f.first as usize..(f.first + f.count) as usize];
            for i in 1..c.len().saturating_sub(1) {
                out.push((
                    [c[0].position, c[i].position, c[i + 1].position],
                    f.material,
                ));
            }
        }
        out
    }

    /// The fan-split triangles as their corners, with their material.
    pub fn triangle_corners(&self) -> Vec<([Corner; 3], u32)> {
        let mut out = Vec::with_capacity(self.triangle_count());
        for f in &self.faces {
            let c = &self.corners[f.first as usize..(f.first + f.count) as usize];
            for i in 1..c.len().saturating_sub(1) {
                out.push(([c[0], c[i], c[i + 1]], f.material));
            }
        }
        out
    }

    /// The axis-aligned bounds of the positions used by faces, or `None` for an empty mesh.
    pub fn bounds(&self) -> Option<(DVec3, DVec3)> {
        let mut lo = DVec3::splat(f64::INFINITY);
        let mut hi = DVec3::splat(f64::NEG_INFINITY);
        for c in &self.corners {
            let p = self.positions[c.position as usize].as_dvec3();
            lo = lo.min(p);
            hi = hi.max(p);
        }
        (lo.x <= hi.x).then_some((lo, hi))
    }

    /// Edges used by exactly one polygon, after welding vertices with bit-identical positions:
    /// 0 for a closed mesh.
    pub fn boundary_edges(&self) -> usize {
        use std::collections::HashMap;
        let mut weld: HashMap<[u32; 3], u32> = HashMap::new();
        let ids: Vec<u32> = self
            .positions
            .iter()
            .map(|p| {
                let n = weld.len() as u32;
                *weld.entry(p.to_array().map(f32::to_bits)).or_insert(n)
            })
            .collect();
        let mut edges: HashMap<(u32, u32), u32> = HashMap::new();
        for f in &self.faces {
            let c = &self.corners[f.first as usize..(f.first + f.count) as usize];
            for i in 0..c.len() {
                let a = ids[c[i].position as usize];
                let b = ids[c[(i + 1) % c.len()].position as usize];
                if a != b {
                    *edges.entry((a.min(b), a.max(b))).or_insert(0) += 1;
                }
            }
        }
        edges.values().filter(|&&k| k == 1).count()
    }

    /// Total area of the fan-split triangles, in f64.
    pub fn area(&self) -> f64 {
        self.triangles()
            .iter()
            .map(|(t, _)| {
                let [a, b, c] = t.map(|i| self.positions[i as usize].as_dvec3());
                0.5 * (b - a).cross(c - a).length()
            })
            .sum()
    }

    /// Which faces a `material` and a `node` name select (both when both are given; every face
    /// when neither is): the faces whose material has that name, and whose group (glTF node,
    /// OBJ object) has that name. A name no face carries is an error naming those there are.
    pub fn select(
        &self,
        material: Option<&str>,
        node: Option<&str>,
    ) -> std::result::Result<Vec<bool>, String> {
        let list = |names: Vec<&str>| {
            let mut names: Vec<String> = names
                .into_iter()
                .map(|n| format!("{:?}", crate::text::shown_str(n)))
                .collect();
            names.sort();
            names.dedup();
            names.join(", ")
        };
        if let Some(m) = material
            && !self.materials.iter().any(|x| x.name == m)
        {
            return Err(format!(
                "no material named {:?} (the mesh's materials: {})",
                crate::text::shown_str(m),
                list(self.materials.iter().map(|x| x.name.as_str()).collect())
            ));
        }
        if let Some(n) = node
            && !self.groups.iter().any(|g| g == n)
        {
            return Err(format!(
                "no node or object named {:?} (the mesh's: {})",
                crate::text::shown_str(n),
                list(self.groups.iter().map(|g| g.as_str()).collect())
            ));
        }
        let keep: Vec<bool> = self
            .faces
            .iter()
            .map(|f| {
                material.is_none_or(|m| self.materials[f.material as usize].name == m)
                    && node.is_none_or(|n| self.groups[f.group as usize] == n)
            })
            .collect();
        if !keep.contains(&true) {
            return Err("no face has both that material and that node".into());
        }
        Ok(keep)
    }

    /// Keep only the faces `keep` marks (the attributes stay, so vertex identities and the
    /// seeds drawn from them are those of the whole mesh).
    pub fn retain_faces(&mut self, keep: &[bool]) {
        let mut i = 0;
        self.faces.retain(|_| {
            i += 1;
            keep[i - 1]
        });
    }

    /// Append a polygon; corners must index existing attributes (checked by importers).
    pub(crate) fn push_face(&mut self, corners: &[Corner], material: u32, group: u32) {
        if corners.len() < 3 {
            return;
        }
        self.faces.push(Face {
            first: self.corners.len() as u32,
            count: corners.len() as u32,
            material,
            group,
        });
        self.corners.extend_from_slice(corners);
    }

    /// Refuse non-finite attributes: one message naming the first offender.
    pub(crate) fn check_finite(&self, path: &Path) -> Result<()> {
        if let Some(i) = self.positions.iter().position(|p| !p.is_finite()) {
            return Err(Error::input(
                path,
                None,
                format!(
                    "vertex {} has a non-finite coordinate {:?}",
                    i + 1,
                    self.positions[i]
                ),
            ));
        }
        if let Some(i) = self.normals.iter().position(|n| !n.is_finite()) {
            return Err(Error::input(
                path,
                None,
                format!("normal {} is not finite: {:?}", i + 1, self.normals[i]),
            ));
        }
        Ok(())
    }
}

/// A file of `../shared/assets` beside the checkout; a missing one fails the test that asks.
#[cfg(test)]
pub(crate) fn shared_asset(name: &str) -> std::path::PathBuf {
    let p = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/assets")
        .join(name);
    assert!(
        p.is_file(),
        "missing test asset {} (the tests need ../shared/assets beside the checkout)",
        p.display()
    );
    p
}

pub fn default_material() -> Material {
    Material {
        name: "default".into(),
        color: [0.8, 0.8, 0.8],
        alpha: 1.0,
        alpha_mode: AlphaMode::Opaque,
        color_texture: None,
        alpha_texture: None,
    }
}

/// The mesh formats vtex reads, by file extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MeshFormat {
    Obj,
    Gltf,
    Glb,
}

impl MeshFormat {
    pub fn from_path(path: &Path) -> Result<MeshFormat> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase());
        match ext.as_deref() {
            Some("obj") => Ok(MeshFormat::Obj),
            Some("gltf") => Ok(MeshFormat::Gltf),
            Some("glb") => Ok(MeshFormat::Glb),
            other => Err(Error::input(
                path,
                None,
                format!(
                    "unknown mesh extension {:?}: expected .obj, .gltf or .glb",
                    other.unwrap_or("")
                ),
            )),
        }
    }
}

/// Load a mesh file (OBJ, glTF or GLB, chosen by extension) into world space.
pub fn load(path: &Path) -> Result<Mesh> {
    MeshFormat::from_path(path)?;
    let bytes = crate::io::read_input(path)?;
    from_bytes(path, &bytes)
}

/// A mesh from the bytes of the file `path` (its format by extension; material libraries and
/// buffers it names resolve from its folder).
pub fn from_bytes(path: &Path, bytes: &[u8]) -> Result<Mesh> {
    from_bytes_posed(path, bytes, None)
}

/// Load a mesh file in a pose (`animation::Pose`): a glTF file's nodes animated by the pose's
/// clip at its time, skins and morph targets applied. The same topology, corners and UVs as
/// `load` at every pose, so what is mapped on one pose maps the same way on the next. An OBJ
/// file has no animations: any clip is refused, and the rest pose is `load`'s mesh.
pub fn load_posed(path: &Path, pose: &animation::Pose) -> Result<Mesh> {
    MeshFormat::from_path(path)?;
    let bytes = crate::io::read_input(path)?;
    from_bytes_posed(path, &bytes, Some(pose))
}

/// Whether `pose` can be taken by the file `path`: its clip exists and its time is inside the
/// clip or wraps (a build checks a map step's pose so before any step runs). No clip: yes.
pub fn check_pose(path: &Path, pose: &animation::Pose) -> Result<()> {
    let Some(clip) = &pose.clip else {
        return Ok(());
    };
    if MeshFormat::from_path(path)? == MeshFormat::Obj {
        return Err(Error::input(
            path,
            None,
            "an OBJ file has no animations (animation = ... needs a glTF or GLB file)",
        ));
    }
    let bytes = crate::io::read_input(path)?;
    let gltf = gltf_import::document(path, &bytes)?;
    let base = path.parent().unwrap_or(Path::new("."));
    let buffers = gltf_import::load_buffers(path, base, &gltf, &mut Vec::new())?;
    let clips = animation::clips(path, &gltf.document, &buffers)?;
    let clip = animation::find_clip(path, &clips, clip)?;
    animation::clip_time(path, clip, pose).map(drop)
}

/// `from_bytes`, in a pose where one is given (`load_posed`).
pub fn from_bytes_posed(path: &Path, bytes: &[u8], pose: Option<&animation::Pose>) -> Result<Mesh> {
    let format = MeshFormat::from_path(path)?;
    let mut files = vec![path.to_path_buf()];
    let mut mesh = match format {
        MeshFormat::Obj if pose.is_some_and(|p| p.clip.is_some()) => {
            return Err(Error::input(
                path,
                None,
                "an OBJ file has no animations (animation = ... needs a glTF or GLB file)",
            ));
        }
        MeshFormat::Obj => obj::parse(path, bytes, &mut files)?,
        MeshFormat::Gltf | MeshFormat::Glb => gltf_import::parse(path, bytes, &mut files, pose)?,
    };
    mesh.files = files;
    mesh.check_finite(path)?;
    if mesh.faces.is_empty() {
        return Err(Error::input(path, None, "the mesh has no faces"));
    }
    Ok(mesh)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    /// A shared asset; missing, the test fails (the assets are `../shared/assets`).
    fn asset(name: &str) -> PathBuf {
        super::shared_asset(name)
    }

    /// The triangle counts are those in `../shared/assets/LICENSES.md` ("scene tris").
    #[test]
    fn shared_assets_import_with_listed_triangle_counts() {
        let cases = [
            ("spot_quadrangulated.obj", 5856),
            ("animal-fox.obj", 568),
            ("craft_miner.obj", 384),
            ("GlassVaseFlowers.glb", 14036),
            ("OrientationTest.gltf", 524),
            ("Box.gltf", 12),
        ];
        for (name, tris) in cases {
            let path = asset(name);
            let mesh = load(&path).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(mesh.triangle_count(), tris, "{name}");
        }
    }

    #[test]
    fn box_gltf_is_the_unit_cube() {
        let path = asset("Box.gltf");
        let mesh = load(&path).expect("Box.gltf loads");
        // A closed unit cube: exact area 6; bounds [-0.5, 0.5]^3 after the -90 degree X rotation.
        assert!((mesh.area() - 6.0).abs() < 1e-5);
        let (lo, hi) = mesh.bounds().expect("non-empty");
        assert!((lo + DVec3::splat(0.5)).length() < 1e-6, "{lo}");
        assert!((hi - DVec3::splat(0.5)).length() < 1e-6, "{hi}");
    }

    #[test]
    fn gltf_strips_mirrors_and_skipped_points() {
        // One mesh: a triangle strip over a unit square, and a points primitive; placed by two
        // nodes, one mirrored in x. Strips give n - 2 triangles, points are skipped with a
        // warning, and the mirrored copy's winding is flipped so its normals still face +z.
        let dir = tempfile::tempdir().expect("tempdir");
        let square: [f32; 12] = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0];
        let bin: Vec<u8> = square.iter().flat_map(|f| f.to_le_bytes()).collect();
        std::fs::write(dir.path().join("sq.bin"), &bin).expect("writes");
        let gltf = r#"{
  "asset": {"version": "2.0"},
  "buffers": [{"uri": "sq.bin", "byteLength": 48}],
  "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 48}],
  "accessors": [{"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3",
                 "min": [0, 0, 0], "max": [1, 1, 0]}],
  "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "mode": 5},
                             {"attributes": {"POSITION": 0}, "mode": 0}]}],
  "nodes": [{"mesh": 0, "translation": [0, 0, 1]}, {"mesh": 0, "scale": [-1, 1, 1]}],
  "scenes": [{"nodes": [0, 1]}],
  "scene": 0
}"#;
        let path = dir.path().join("sq.gltf");
        std::fs::write(&path, gltf).expect("writes");
        let mesh = load(&path).expect("loads");
        assert_eq!(mesh.triangle_count(), 4);
        assert!(
            mesh.warnings
                .iter()
                .any(|w| w.contains("skipped 2 point or line")),
            "{:?}",
            mesh.warnings
        );
        for (t, _) in mesh.triangles() {
            let [a, b, c] = t.map(|i| mesh.positions[i as usize].as_dvec3());
            assert!((b - a).cross(c - a).z > 0.0, "a triangle faces -z");
        }
        assert!((mesh.area() - 2.0).abs() < 1e-6);
        let (lo, hi) = mesh.bounds().expect("non-empty");
        assert_eq!((lo.x, hi.x, hi.z), (-1.0, 1.0, 1.0));
    }

    #[test]
    fn unknown_extension_is_refused() {
        let e = load(Path::new("mesh.stl")).unwrap_err();
        assert_eq!(e.exit_code(), 2);
        assert!(e.message().contains("mesh.stl"), "{e}");
    }
}
