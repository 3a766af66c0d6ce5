//! The scene file (`formats/scene.md`): camera, lights, background, optical-depth scale, opaque
//! meshes, and texel surfaces — patch sets from `vtex map`, or a base mesh and a texel mapped on
//! the fly, or a sample mesh baked on the fly. Relative paths resolve from the scene's folder.
//! Loading reads every file the scene names and builds the BVHs; tracing reads nothing.

use crate::error::{Error, Result};
use crate::map::build_patches;
use crate::patches::merge::{is_affine, merge_affine};
use crate::patches::patch::Patch;
use crate::patches::{FLAG_DEGENERATE, MapOptions};
use crate::render::bvh::Bvh;
use crate::render::medium::RenderTexel;
use crate::render::shading::PhongParams;
use crate::texel::Texel;
use glam::{DVec2, DVec3, Vec3};
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// The default `lod_bias`: `log2 sqrt 3`, a voxel of `1 / sqrt 3` of the footprint. A view ray
/// reads level `L` by trilinear interpolation, which filters the leaves with the voxel's box
/// convolved with a tent of one voxel each side: per axis a variance of `v^2 / 12 + v^2 / 6 =
/// v^2 / 4` for voxels of size `v`. The pixel the truth averages is a box of the footprint's
/// width `P` (variance `P^2 / 12`); the two agree at `v = P / sqrt 3`, i.e. `log2 sqrt 3` levels
/// finer than the footprint (derived, not fitted: `formats/scene.md`).
pub const LOD_BIAS: f64 = 0.792_481_250_360_578;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SceneFile {
    camera: CameraDesc,
    #[serde(default)]
    light: Vec<LightDesc>,
    #[serde(default)]
    mesh: Vec<MeshDesc>,
    #[serde(default)]
    texel: Vec<TexelDesc>,
    background: Option<[f64; 3]>,
    ambient: Option<[f64; 3]>,
    tau: Option<f64>,
    spp: Option<u32>,
    seed: Option<u64>,
    lod_bias: Option<f64>,
    max_level: Option<f64>,
    shadow_lod_bias: Option<f64>,
    shadow_skip: Option<f64>,
    shadows: Option<bool>,
    shadow_tables: Option<bool>,
    lookup: Option<Lookup>,
    shadow_lookup: Option<Lookup>,
    shadow_footprint: Option<Footprint>,
    merge_shells: Option<bool>,
    shell_lod: Option<f64>,
    tail_lod: Option<f64>,
    hot_spot: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CameraDesc {
    eye: [f64; 3],
    target: [f64; 3],
    up: Option<[f64; 3]>,
    fov: Option<f64>,
    width: Option<u32>,
    height: Option<u32>,
    spp: Option<u32>,
    /// Keyframes: at `frame`, these values (each interpolated linearly between the keys that
    /// set it, held before the first and after the last).
    #[serde(default)]
    key: Vec<CameraKey>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CameraKey {
    frame: f64,
    eye: Option<[f64; 3]>,
    target: Option<[f64; 3]>,
    up: Option<[f64; 3]>,
    fov: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct LightDesc {
    kind: String,
    direction: Option<[f64; 3]>,
    position: Option<[f64; 3]>,
    color: Option<[f64; 3]>,
    intensity: Option<f64>,
    #[serde(default)]
    key: Vec<LightKey>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct LightKey {
    frame: f64,
    direction: Option<[f64; 3]>,
    position: Option<[f64; 3]>,
    color: Option<[f64; 3]>,
    intensity: Option<f64>,
}

/// The value at `frame` of a field set by some keys: linear between the two keys around it,
/// the nearest key's outside them, `base` where no key sets it.
fn keyed<const K: usize>(
    base: Option<[f64; K]>,
    keys: &[(f64, Option<[f64; K]>)],
    frame: f64,
) -> Option<[f64; K]> {
    let set: Vec<(f64, [f64; K])> = keys
        .iter()
        .filter_map(|(f, v)| v.map(|v| (*f, v)))
        .collect();
    let (first, last) = match (set.first(), set.last()) {
        (Some(a), Some(b)) => (*a, *b),
        _ => return base,
    };
    if frame <= first.0 {
        return Some(first.1);
    }
    if frame >= last.0 {
        return Some(last.1);
    }
    let i = set
        .iter()
        .position(|(f, _)| *f > frame)
        .unwrap_or(set.len() - 1);
    let ((f0, a), (f1, b)) = (set[i - 1], set[i]);
    let t = (frame - f0) / (f1 - f0);
    Some(std::array::from_fn(|k| a[k] + (b[k] - a[k]) * t))
}

/// Key frames must be finite and strictly increasing.
fn check_keys(frames: &[f64]) -> std::result::Result<(), String> {
    for (i, f) in frames.iter().enumerate() {
        if !f.is_finite() {
            return Err(format!("key {i}: frame {f} is not finite"));
        }
        if i > 0 && *f <= frames[i - 1] {
            return Err(format!(
                "key {i}: frame {f} does not follow frame {} (keys go in increasing frame order)",
                frames[i - 1]
            ));
        }
    }
    Ok(())
}

/// The scene description at `frame`: keyed values replaced by their interpolation.
fn at_frame(
    desc: &mut SceneFile,
    frame: f64,
) -> std::result::Result<(), (String, Option<usize>, String)> {
    let c = &mut desc.camera;
    let frames: Vec<f64> = c.key.iter().map(|k| k.frame).collect();
    check_keys(&frames).map_err(|e| ("camera".to_string(), None, format!("camera {e}")))?;
    let k3 = |get: &dyn Fn(&CameraKey) -> Option<[f64; 3]>| -> Vec<(f64, Option<[f64; 3]>)> {
        c.key.iter().map(|k| (k.frame, get(k))).collect()
    };
    let eye = keyed(Some(c.eye), &k3(&|k| k.eye), frame);
    let target = keyed(Some(c.target), &k3(&|k| k.target), frame);
    let up = keyed(c.up, &k3(&|k| k.up), frame);
    let fovs: Vec<(f64, Option<[f64; 1]>)> = c
        .key
        .iter()
        .map(|k| (k.frame, k.fov.map(|f| [f])))
        .collect();
    let fov = keyed(c.fov.map(|f| [f]), &fovs, frame);
    c.eye = eye.unwrap_or(c.eye);
    c.target = target.unwrap_or(c.target);
    c.up = up;
    c.fov = fov.map(|f| f[0]);
    for (i, l) in desc.light.iter_mut().enumerate() {
        let frames: Vec<f64> = l.key.iter().map(|k| k.frame).collect();
        check_keys(&frames)
            .map_err(|e| ("light".to_string(), Some(i), format!("light {i} {e}")))?;
        let k3 = |get: &dyn Fn(&LightKey) -> Option<[f64; 3]>| -> Vec<(f64, Option<[f64; 3]>)> {
            l.key.iter().map(|k| (k.frame, get(k))).collect()
        };
        l.direction = keyed(l.direction, &k3(&|k| k.direction), frame);
        l.position = keyed(l.position, &k3(&|k| k.position), frame);
        l.color = keyed(l.color, &k3(&|k| k.color), frame);
        let ints: Vec<(f64, Option<[f64; 1]>)> = l
            .key
            .iter()
            .map(|k| (k.frame, k.intensity.map(|f| [f])))
            .collect();
        l.intensity = keyed(l.intensity.map(|f| [f]), &ints, frame).map(|f| f[0]);
    }
    Ok(())
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct MeshDesc {
    path: String,
    color: Option<[f64; 3]>,
    kd: Option<f64>,
    ks: Option<f64>,
    shininess: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TexelDesc {
    /// A patch set from `vtex map`.
    patches: Option<String>,
    /// Or: a base mesh, mapped on the fly with `height` and `tiles`...
    mesh: Option<String>,
    /// ... carrying this `.vtex` ...
    texel: Option<String>,
    /// ... or a sample mesh baked on the fly at `resolution`, with `cyclic` and `bounds`.
    sample: Option<String>,
    resolution: Option<u32>,
    cyclic: Option<bool>,
    solid: Option<bool>,
    /// `coverage` (default) or `area`, as `vtex voxelize --density`.
    density: Option<String>,
    bounds: Option<[f64; 6]>,
    height: Option<f64>,
    tiles: Option<[f64; 2]>,
    jitter: Option<f64>,
    comb: Option<[f64; 3]>,
    height_var: Option<f64>,
    seed: Option<u64>,
    /// Render the base surface under the shells as opaque geometry (default true).
    base: Option<bool>,
    base_color: Option<[f64; 3]>,
}

/// A pinhole camera with an orthonormal frame.
#[derive(Debug, Clone, Copy)]
pub struct Camera {
    pub eye: DVec3,
    pub forward: DVec3,
    pub right: DVec3,
    pub up: DVec3,
    pub tan_half_fov: f64,
    pub width: u32,
    pub height: u32,
}

impl Camera {
    /// The unit direction through image point `(x, y)` in pixels (0,0 top left).
    pub fn direction(&self, x: f64, y: f64) -> DVec3 {
        let aspect = self.width as f64 / self.height as f64;
        let px = (2.0 * x / self.width as f64 - 1.0) * self.tan_half_fov * aspect;
        let py = (1.0 - 2.0 * y / self.height as f64) * self.tan_half_fov;
        (self.forward + self.right * px + self.up * py).normalize()
    }

    /// The cone's radius growth: half a pixel's width at unit distance.
    pub fn pixel_half_angle(&self) -> f64 {
        self.tan_half_fov / self.height as f64
    }
}

#[derive(Debug, Clone, Copy)]
pub enum LightKind {
    /// Unit direction toward the light.
    Directional(DVec3),
    Point(DVec3),
}

#[derive(Debug, Clone, Copy)]
pub struct Light {
    pub kind: LightKind,
    /// colour x intensity.
    pub radiance: DVec3,
}

impl Light {
    /// Direction toward the light from `x`, the irradiance scale there, and the distance.
    #[inline]
    pub fn toward(&self, x: DVec3) -> (DVec3, DVec3, f64) {
        match self.kind {
            LightKind::Directional(d) => (d, self.radiance, f64::INFINITY),
            LightKind::Point(p) => {
                let v = p - x;
                let d2 = v.length_squared().max(1e-300);
                let d = d2.sqrt();
                (v / d, self.radiance / d2, d)
            }
        }
    }
}

#[derive(Debug, Clone, Copy)]
pub struct Material {
    pub color: DVec3,
    pub phong: PhongParams,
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
    /// For an affine shell (`map::merge::is_affine`, not degenerate), its inverse map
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
/// shells (`render::lod`).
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

/// What a shadow ray from an opaque point (the ground, a triangle) stands for (formats/scene.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Footprint {
    /// The pixel's footprint on the surface seen from the light: the view cone's radius `r`
    /// times `sqrt(|n . l| / |n . v|)` (the same area, `pi r^2 / |n . v|` on the surface,
    /// across the light's direction).
    Surface,
    /// The view cone's radius where it meets the surface (before 2026-12-16).
    Cone,
}

/// Everything the tracer needs, loaded.
pub struct Scene {
    pub camera: Camera,
    pub spp: u32,
    pub seed: u64,
    pub lights: Vec<Light>,
    pub background: DVec3,
    pub ambient: DVec3,
    pub tau: f64,
    /// Added to the octree level of view rays (default `LOD_BIAS`, formats/scene.md).
    pub lod_bias: f64,
    /// The finest octree level any ray uses (default: the leaves); a preview of level `L`
    /// renders the texel as its `2^L` cube of voxels (the paper's figure 4).
    pub max_level: f64,
    /// Whether lights are shadowed (default true; false gives a fast preview).
    pub shadows: bool,
    /// Whether shadow rays toward directional lights read light-depth tables on affine
    /// shells (`render::shadow_table`; default true; false walks every shadow ray).
    pub shadow_tables: bool,
    /// Added to the level of shadow rays (default 0; negative is coarser: faster, blurrier).
    pub shadow_lod_bias: f64,
    /// Leaf voxels a shadow ray from a texel point leaves out at its start (default 2).
    pub shadow_skip: f64,
    /// How view rays read the octree inside a level (default trilinear).
    pub lookup: Lookup,
    /// How shadow rays from opaque points (the ground) read it (default trilinear); texel
    /// points' shadow rays read the nearest cells (`Tracer::shadow`).
    pub shadow_lookup: Lookup,
    /// The footprint a shadow ray from an opaque point stands for (default the surface's).
    pub shadow_footprint: Footprint,
    pub materials: Vec<Material>,
    pub triangles: Vec<Triangle>,
    /// The shells rendered: the patches read, neighbours on one affine map merged, and the
    /// inner nodes of the level-of-detail trees.
    pub shells: Vec<Shell>,
    /// The patches read (live ones), before merging.
    pub patches: usize,
    pub texels: Vec<RenderTexel>,
    /// The opaque primitives: triangles and the shells' bases where rendered.
    pub opaque: Vec<Opaque>,
    pub opaque_bvh: Bvh,
    /// Over `shell_items`.
    pub shell_bvh: Bvh,
    pub shell_items: Vec<ShellItem>,
    /// The nodes of every level-of-detail tree.
    pub lod: Vec<crate::render::lod::LodNode>,
    /// A tree node stands for its shells where its error is at most this fraction of the cone's
    /// radius (0: never).
    pub shell_lod: f64,
    /// Where a view ray's transmittance is under this, it reads the nearest cells and walks
    /// one level coarser per decade below it (0: never; `trace::tail_coarsening`).
    pub tail_lod: f64,
    /// The correlation length of a texel point's view and light paths, in leaf voxels
    /// (`trace::hot_spot_weight`; 0: none).
    pub hot_spot: f64,
    /// A length scale of the scene (its bounding box diagonal), for ray offsets.
    pub scale: f64,
}

impl Scene {
    /// How many of `shells` are the level-of-detail trees' inner nodes (one shell each).
    pub fn lod_shells(&self) -> usize {
        self.lod.iter().filter(|n| n.count > 0).count()
    }
}

fn v3(a: [f64; 3]) -> DVec3 {
    DVec3::from_array(a)
}

fn check_finite(path: &Path, what: &str, values: &[f64]) -> Result<()> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(Error::input(
            path,
            None,
            format!("{what}: expected finite numbers, got {values:?}"),
        ))
    }
}

/// Where a scene comes from: a scene file, or a scene table inside a build manifest. Relative
/// paths resolve from `dir`; a path written `@NAME` is the output of build step `NAME`, looked up
/// in `outputs` (empty outside `vtex build`).
#[derive(Debug, Clone)]
pub struct Source {
    /// The file that holds the scene (named in messages).
    pub origin: PathBuf,
    /// The scene table when it is inline in a manifest; `None` reads `origin`.
    pub inline: Option<toml::Table>,
    pub dir: PathBuf,
    pub outputs: std::collections::BTreeMap<String, PathBuf>,
    /// The frame to render: keyframed camera and light values are taken at it, and it joins
    /// the sampling seed. `None`: the values the scene gives outside its keys.
    pub frame: Option<i64>,
}

impl Source {
    /// A scene file, its paths relative to its own folder.
    pub fn file(path: &Path) -> Source {
        Source {
            origin: path.to_path_buf(),
            inline: None,
            dir: crate::io::parent_dir(path).to_path_buf(),
            outputs: Default::default(),
            frame: None,
        }
    }

    pub fn origin(&self) -> &Path {
        &self.origin
    }

    /// A path the scene names, resolved.
    fn resolve(&self, p: &str) -> Result<PathBuf> {
        match p.strip_prefix('@') {
            Some(name) => self.outputs.get(name).cloned().ok_or_else(|| {
                Error::input(
                    &self.origin,
                    None,
                    format!(
                        "{:?} names the output of build step {:?}, which only `vtex build` knows",
                        crate::text::shown_str(p),
                        crate::text::shown_str(name)
                    ),
                )
            }),
            None => Ok(self.dir.join(p)),
        }
    }
}

/// A loaded scene and every file that loading it read (the scene file, meshes and their
/// material libraries and buffers, patch sets, texels, samples): what `render --depfile`
/// lists and what `vtex build` hashes.
pub struct Loaded {
    pub scene: Scene,
    pub files: Vec<PathBuf>,
}

/// Load a scene file and everything it names.
pub fn load(path: &Path) -> Result<Scene> {
    Ok(load_source(&Source::file(path))?.scene)
}

/// The `@NAME` build-step references a scene table makes (its texels' and meshes' paths).
pub fn step_references(table: &toml::Table) -> Vec<String> {
    let mut out = Vec::new();
    let strings = |v: &toml::Value, keys: &[&str], out: &mut Vec<String>| {
        if let Some(t) = v.as_table() {
            for k in keys {
                if let Some(name) = t
                    .get(*k)
                    .and_then(|x| x.as_str())
                    .and_then(|x| x.strip_prefix('@'))
                {
                    out.push(name.to_string());
                }
            }
        }
    };
    for (list, keys) in [
        ("texel", &["patches", "mesh", "texel", "sample"][..]),
        ("mesh", &["path"][..]),
    ] {
        if let Some(items) = table.get(list).and_then(|v| v.as_array()) {
            for item in items {
                strings(item, keys, &mut out);
            }
        }
    }
    out
}

/// A scene's description, and its file's text (empty for an inline scene: errors then have no
/// line); the file joins `files`.
fn read_desc(source: &Source, files: &mut Vec<PathBuf>) -> Result<(SceneFile, String)> {
    let path = source.origin();
    match &source.inline {
        Some(table) => Ok((
            SceneFile::deserialize(toml::Value::Table(table.clone()))
                .map_err(|e| Error::input(path, None, format!("scene: {}", e.message().trim())))?,
            String::new(),
        )),
        None => {
            let text = crate::io::read_input_text(path)?;
            files.push(path.to_path_buf());
            let parsed =
                toml::from_str(&text).map_err(|e| crate::error::toml_error(path, &text, &e))?;
            Ok((parsed, text))
        }
    }
}

/// Check an inline scene table's keys and their types as loading it would, without reading
/// anything it names (`vtex build` refuses a bad one before any step runs).
pub fn check_table(table: &toml::Table) -> std::result::Result<(), String> {
    SceneFile::deserialize(toml::Value::Table(table.clone()))
        .map(drop)
        .map_err(|e| format!("scene: {}", e.message().trim()))
}

/// Every file that loading the scene reads (what `Loaded::files` lists once it has loaded),
/// found without loading texels or baking samples: the scene file, the meshes it names with
/// their material libraries, textures and buffers, its patch sets with the texel each names,
/// and its texels. What `vtex build` may hash when a cache entry lists a scene's reads.
pub fn named_files(source: &Source) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    let (desc, _) = read_desc(source, &mut files)?;
    let rel = |p: &str| source.resolve(p);
    let mesh = |p: &str, files: &mut Vec<PathBuf>| -> Result<()> {
        files.extend(crate::mesh::load(&rel(p)?)?.files);
        Ok(())
    };
    for m in &desc.mesh {
        mesh(&m.path, &mut files)?;
    }
    for t in &desc.texel {
        if let Some(p) = &t.patches {
            let file = rel(p)?;
            let set = crate::format::vpatch::decode(&file, &crate::io::read_input(&file)?)?;
            files.push(crate::io::parent_dir(&file).join(&set.texel.path));
            files.push(file);
        }
        if let Some(m) = &t.mesh {
            mesh(m, &mut files)?;
        }
        if let Some(tx) = &t.texel {
            files.push(rel(tx)?);
        }
        if let Some(s) = &t.sample {
            mesh(s, &mut files)?;
        }
    }
    Ok(files)
}

/// Load a scene from its source, with everything it names.
pub fn load_source(source: &Source) -> Result<Loaded> {
    let path = source.origin();
    let mut files = Vec::new();
    // The file's text, to give semantic errors a line (empty for an inline scene).
    let (mut desc, scene_text) = read_desc(source, &mut files)?;
    let rel = |p: &str| source.resolve(p);
    let at = |table: &str, index: Option<usize>, why: String| {
        let line = crate::error::toml_table_line(&scene_text, table, index).map(|l| l.to_string());
        Error::input(path, line.as_deref(), why)
    };

    if let Some(f) = source.frame {
        at_frame(&mut desc, f as f64).map_err(|(table, index, why)| at(&table, index, why))?;
    }

    // Camera.
    let c = &desc.camera;
    let up = c.up.unwrap_or([0.0, 0.0, 1.0]);
    check_finite(path, "camera", &[c.eye, c.target, up].concat())?;
    let fov = c.fov.unwrap_or(40.0);
    if !(fov > 0.0 && fov < 179.0) {
        return Err(at(
            "camera",
            None,
            format!("camera fov {fov}: expected degrees in (0, 179)"),
        ));
    }
    let forward = (v3(c.target) - v3(c.eye)).normalize_or_zero();
    let right = forward.cross(v3(up)).normalize_or_zero();
    if forward == DVec3::ZERO || right == DVec3::ZERO {
        return Err(at(
            "camera",
            None,
            "camera: eye equals target, or up is parallel to the view".into(),
        ));
    }
    let width = c.width.unwrap_or(444);
    let height = c.height.unwrap_or(444);
    if width == 0 || height == 0 || width > 16384 || height > 16384 {
        return Err(at(
            "camera",
            None,
            format!("camera size {width}x{height}: expected 1..16384 each"),
        ));
    }
    let camera = Camera {
        eye: v3(c.eye),
        forward,
        right,
        up: right.cross(forward),
        tan_half_fov: (fov.to_radians() / 2.0).tan(),
        width,
        height,
    };
    let spp = c.spp.or(desc.spp).unwrap_or(1);
    if spp == 0 || spp > 65536 {
        return Err(Error::input(
            path,
            None,
            format!("spp {spp}: expected 1..65536"),
        ));
    }

    // Lights.
    let mut lights = Vec::new();
    for (i, l) in desc.light.iter().enumerate() {
        let color = v3(l.color.unwrap_or([1.0; 3]));
        let intensity = l.intensity.unwrap_or(1.0);
        check_finite(
            path,
            &format!("light {i}"),
            &[color.x, color.y, color.z, intensity],
        )?;
        let kind = match (l.kind.as_str(), l.direction, l.position) {
            ("directional", Some(d), _) => {
                check_finite(path, &format!("light {i} direction"), &d)?;
                let d = v3(d).normalize_or_zero();
                if d == DVec3::ZERO {
                    return Err(at(
                        "light",
                        Some(i),
                        format!("light {i}: direction is zero"),
                    ));
                }
                // The file gives the direction the light travels; store the way toward it.
                LightKind::Directional(-d)
            }
            ("point", _, Some(p)) => {
                check_finite(path, &format!("light {i} position"), &p)?;
                LightKind::Point(v3(p))
            }
            ("directional", None, _) => {
                return Err(at(
                    "light",
                    Some(i),
                    format!("light {i}: a directional light needs `direction`"),
                ));
            }
            ("point", _, None) => {
                return Err(at(
                    "light",
                    Some(i),
                    format!("light {i}: a point light needs `position`"),
                ));
            }
            (k, _, _) => {
                return Err(at(
                    "light",
                    Some(i),
                    format!(
                        "light {i}: unknown kind {:?}: expected \"directional\" or \"point\"",
                        crate::text::shown_str(k)
                    ),
                ));
            }
        };
        lights.push(Light {
            kind,
            radiance: color * intensity,
        });
    }

    // Opaque meshes.
    let mut materials = Vec::new();
    let mut triangles = Vec::new();
    for m in &desc.mesh {
        let mesh = crate::mesh::load(&rel(&m.path)?)?;
        files.extend(mesh.files.iter().cloned());
        let phong = PhongParams {
            kd: m.kd.unwrap_or(1.0),
            ks: m.ks.unwrap_or(0.0),
            shininess: m.shininess.unwrap_or(20.0),
        };
        let base = materials.len() as u32;
        for mat in &mesh.materials {
            let color = m
                .color
                .map(v3)
                .unwrap_or(Vec3::from_array(mat.color).as_dvec3());
            materials.push(Material { color, phong });
        }
        for f in &mesh.faces {
            let cs = &mesh.corners[f.first as usize..(f.first + f.count) as usize];
            for k in 1..cs.len().saturating_sub(1) {
                let idx = [cs[0], cs[k], cs[k + 1]];
                let v = idx.map(|c| mesh.positions[c.position as usize]);
                let face_n = (v[1] - v[0]).cross(v[2] - v[0]).normalize_or_zero();
                let n = idx.map(|c| {
                    if c.normal != crate::mesh::NONE {
                        mesh.normals[c.normal as usize].normalize_or(face_n)
                    } else {
                        face_n
                    }
                });
                triangles.push(Triangle {
                    v,
                    n,
                    material: base + f.material,
                });
            }
        }
    }

    // Texel surfaces.
    let mut shells = Vec::new();
    let mut patch_count = 0usize;
    let mut shell_items = Vec::new();
    let mut lod = Vec::new();
    let shell_lod = desc.shell_lod.unwrap_or(crate::render::lod::DEFAULT_LOD);
    if !(shell_lod.is_finite() && shell_lod >= 0.0) {
        return Err(Error::input(
            path,
            None,
            format!("shell_lod {shell_lod}: expected a finite number >= 0"),
        ));
    }
    let mut texels = Vec::new();
    for (i, t) in desc.texel.iter().enumerate() {
        let where_ = |why: String| at("texel", Some(i), format!("texel {i}: {why}"));
        let base_material = if t.base.unwrap_or(true) {
            materials.push(Material {
                color: v3(t.base_color.unwrap_or([0.25, 0.22, 0.18])),
                phong: PhongParams {
                    kd: 1.0,
                    ks: 0.0,
                    shininess: 20.0,
                },
            });
            Some(materials.len() as u32 - 1)
        } else {
            None
        };
        let (patches, texel): (Vec<Patch>, Texel) = if let Some(p) = &t.patches {
            let file = rel(p)?;
            let bytes = crate::io::read_input(&file)?;
            let set = crate::format::vpatch::decode(&file, &bytes)?;
            files.push(file.clone());
            let texel_path = crate::io::parent_dir(&file).join(&set.texel.path);
            let tb = crate::io::read_input(&texel_path).map_err(|e| {
                Error::input(&file, Some("section TEXL"), format!("its texel: {e}"))
            })?;
            files.push(texel_path.clone());
            if *blake3::hash(&tb).as_bytes() != set.texel.hash {
                return Err(Error::input(
                    &file,
                    Some("section TEXL"),
                    format!(
                        "texel {} changed since it was mapped (content hash differs): map again",
                        texel_path.display()
                    ),
                ));
            }
            let texel = crate::format::vtex::decode(&texel_path, &tb)?;
            let live: Vec<Patch> = set
                .patches
                .patches
                .iter()
                .zip(&set.patches.flags)
                .filter(|(_, f)| **f & FLAG_DEGENERATE == 0)
                .map(|(p, _)| *p)
                .collect();
            (live, texel)
        } else if let Some(m) = &t.mesh {
            let texel = if let Some(tx) = &t.texel {
                let file = rel(tx)?;
                let bytes = crate::io::read_input(&file)?;
                files.push(file.clone());
                crate::format::vtex::decode(&file, &bytes)?
            } else if let Some(s) = &t.sample {
                crate::texel::leaves::check_resolution(t.resolution.unwrap_or(64))
                    .map_err(|e| where_(e.to_string()))?;
                let (texel, sample_files) = bake_sample(&rel(s)?, t)?;
                files.extend(sample_files);
                texel
            } else {
                return Err(where_(
                    "`mesh` needs `texel` (a .vtex) or `sample` (a mesh to bake)".into(),
                ));
            };
            let options = MapOptions {
                height: t
                    .height
                    .ok_or_else(|| where_("`mesh` needs `height`".into()))?,
                tiles: DVec2::from_array(t.tiles.unwrap_or([1.0, 1.0])),
                jitter: t.jitter.unwrap_or(0.0),
                comb: t.comb.map(v3),
                height_var: t.height_var.unwrap_or(0.0),
                seed: t.seed.unwrap_or(0),
                ..Default::default()
            };
            options.check().map_err(|e| where_(e.to_string()))?;
            let mesh = crate::mesh::load(&rel(m)?)?;
            files.extend(mesh.files.iter().cloned());
            let (set, _) = build_patches(&mesh, &options)?;
            let live = set
                .patches
                .iter()
                .zip(&set.flags)
                .filter(|(_, f)| **f & FLAG_DEGENERATE == 0)
                .map(|(p, _)| *p)
                .collect();
            (live, texel)
        } else {
            return Err(where_(
                "needs `patches` (a .vpatch), or `mesh` with `texel` or `sample`".into(),
            ));
        };
        let index = texels.len() as u32;
        texels.push(RenderTexel::from_texel(&texel));
        // Neighbour patches that share one affine shell map become one shell (`map::merge`):
        // a ray crosses its faces once, not once per patch.
        patch_count += patches.len();
        let merged = if desc.merge_shells.unwrap_or(true) {
            merge_affine(&patches)
        } else {
            patches
        };
        // Level-of-detail trees over the grids among them; their inner nodes' shells follow
        // this texel's own.
        let first = shells.len() as u32;
        let trees = if shell_lod > 0.0 {
            crate::render::lod::build_trees(&merged, first, &mut lod)
        } else {
            crate::render::lod::Trees::none(merged.len())
        };
        shell_items.extend(trees.roots.iter().map(|&r| ShellItem::Tree(r)));
        for (q, inside) in trees.in_tree.iter().enumerate() {
            if !inside {
                shell_items.push(ShellItem::Shell(first + q as u32));
            }
        }
        // The tree nodes' shells have no base: the patches' bases are the opaque surface.
        let with_base = merged.into_iter().map(|q| (q, base_material));
        let nodes = trees.patches.into_iter().map(|q| (q, None));
        shells.extend(
            with_base
                .chain(nodes)
                .map(|(patch, base)| Shell::new(patch, index, base)),
        );
    }

    let background = v3(desc.background.unwrap_or([0.0; 3]));
    let ambient = v3(desc.ambient.unwrap_or([0.0; 3]));
    let tau = desc.tau.unwrap_or(1.0);
    let lod_bias = desc.lod_bias.unwrap_or(LOD_BIAS);
    let max_level = desc.max_level.unwrap_or(f64::INFINITY);
    if max_level.is_nan() || max_level < 0.0 {
        return Err(Error::input(
            path,
            None,
            format!("max_level {max_level}: expected a level >= 0"),
        ));
    }
    let tail_lod = desc
        .tail_lod
        .unwrap_or(crate::render::trace::DEFAULT_TAIL_LOD);
    if !(0.0..=1.0).contains(&tail_lod) {
        return Err(Error::input(
            path,
            None,
            format!("tail_lod {tail_lod}: expected a transmittance in [0, 1]"),
        ));
    }
    let hot_spot = desc
        .hot_spot
        .unwrap_or(crate::render::trace::DEFAULT_HOT_SPOT);
    let shadow_lod_bias = desc.shadow_lod_bias.unwrap_or(0.0);
    let shadow_skip = desc.shadow_skip.unwrap_or(2.0);
    check_finite(
        path,
        "background, ambient, tau, lod_bias, shadow_lod_bias, shadow_skip, hot_spot",
        &[
            background.x,
            background.y,
            background.z,
            ambient.x,
            ambient.y,
            ambient.z,
            tau,
            lod_bias,
            shadow_lod_bias,
            shadow_skip,
            hot_spot,
        ],
    )?;
    for (name, value) in [
        ("tau", tau),
        ("shadow_skip", shadow_skip),
        ("hot_spot", hot_spot),
    ] {
        if value < 0.0 {
            return Err(Error::input(
                path,
                None,
                format!("{name} {value}: expected >= 0"),
            ));
        }
    }

    // BVHs: opaque triangles then shell bases; shells by their bounds.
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
    let scene = Scene {
        camera,
        spp,
        // A frame gets its own noise, the same wherever and in whatever order it is rendered.
        seed: match source.frame {
            Some(f) => desc.seed.unwrap_or(0) ^ (f as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
            None => desc.seed.unwrap_or(0),
        },
        lights,
        background,
        ambient,
        tau,
        lod_bias,
        max_level,
        shadow_lod_bias,
        shadow_skip,
        shadows: desc.shadows.unwrap_or(true),
        shadow_tables: desc.shadow_tables.unwrap_or(true),
        lookup: desc.lookup.unwrap_or(Lookup::Trilinear),
        shadow_lookup: desc.shadow_lookup.unwrap_or(Lookup::Trilinear),
        shadow_footprint: desc.shadow_footprint.unwrap_or(Footprint::Surface),
        materials,
        opaque,
        opaque_bvh: Bvh::build(&opaque_boxes),
        shell_bvh: Bvh::build(
            &shell_items
                .iter()
                .map(|item| match *item {
                    ShellItem::Shell(i) => shell_boxes[i as usize],
                    ShellItem::Tree(root) => (lod[root as usize].lo, lod[root as usize].hi),
                })
                .collect::<Vec<_>>(),
        ),
        shell_items,
        lod,
        shell_lod,
        tail_lod,
        hot_spot,
        triangles,
        shells,
        patches: patch_count,
        texels,
        scale,
    };
    Ok(Loaded { scene, files })
}

/// Bake a sample mesh into a texel in memory (voxelize + filter with default rules).
fn bake_sample(sample: &Path, t: &TexelDesc) -> Result<(Texel, Vec<PathBuf>)> {
    let mesh = crate::mesh::load(sample)?;
    let bounds = t
        .bounds
        .map(|b| (DVec3::new(b[0], b[1], b[2]), DVec3::new(b[3], b[4], b[5])));
    if let Some((lo, hi)) = bounds {
        crate::voxelize::check_bounds(lo, hi)?;
    }
    let density = match t.density.as_deref() {
        None | Some("coverage") => crate::texel::leaves::DensityMode::Coverage,
        Some("area") => crate::texel::leaves::DensityMode::Area,
        Some(other) => {
            return Err(Error::usage(format!(
                "texel density {other:?}: expected \"coverage\" or \"area\""
            )));
        }
    };
    let options = crate::voxelize::VoxelizeOptions {
        density,
        resolution: t.resolution.unwrap_or(64),
        bounds,
        cyclic: t.cyclic.unwrap_or(false),
        solid: t.solid.unwrap_or(false),
        ..Default::default()
    };
    let (octree, _) = crate::filter::bake(&mesh, &options, &Default::default())?;
    Ok((
        Texel {
            octree,
            phong: Default::default(),
        },
        mesh.files,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::patches::patch::{Crossing, inside_intervals};

    #[test]
    fn named_files_are_the_files_loading_reads() {
        // A scene over every kind of reference: an opaque mesh, a patch set (and the texel it
        // names), a texel mapped on the fly, a sample baked on the fly (with its library).
        let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures");
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let silent = &crate::progress::Silent;
        let voxel = crate::steps::VoxelParams {
            resolution: 8,
            ..Default::default()
        };
        let lawn = fixtures.join("samples/lawn.obj");
        crate::steps::bake(
            &lawn,
            &d.join("t.vtex"),
            &voxel,
            &Default::default(),
            silent,
        )
        .expect("bake");
        let map: crate::steps::MapParams = toml::from_str("height = 0.1").expect("params");
        let plane = fixtures.join("bases/plane.obj");
        crate::steps::map(&plane, &d.join("t.vtex"), &d.join("p.vpatch"), &map).expect("map");
        let text = format!(
            "[camera]\neye = [0.5, -1.0, 1.0]\ntarget = [0.5, 0.5, 0.0]\nwidth = 4\nheight = 4\n\
             [[mesh]]\npath = {hill:?}\n\
             [[texel]]\npatches = \"p.vpatch\"\n\
             [[texel]]\nmesh = {plane:?}\ntexel = \"t.vtex\"\nheight = 0.1\n\
             [[texel]]\nmesh = {plane:?}\nsample = {lawn:?}\nresolution = 8\nheight = 0.1\n",
            hill = fixtures.join("bases/hill.obj"),
        );
        std::fs::write(d.join("s.toml"), text).expect("write");
        let source = Source::file(&d.join("s.toml"));
        let set = |v: Vec<PathBuf>| v.into_iter().collect::<std::collections::BTreeSet<_>>();
        let named = set(named_files(&source).expect("named"));
        let read = set(load_source(&source).expect("loads").files);
        assert_eq!(named, read);
        assert!(named.iter().any(|p| p.ends_with("lawn.mtl")), "{named:?}");
        assert_eq!(named.len(), 7, "{named:?}");
    }

    #[test]
    fn the_default_lod_bias_filters_as_wide_as_the_pixel_box() {
        // Brute force, in one dimension: a leaf at `y` reaches a read at `x` through the voxel
        // (size `v`) holding it, whose value the read interpolates linearly between voxel
        // centres. Averaged over the read's place in its voxel, the spread of that kernel must
        // be the pixel box's, `P^2 / 12`, for the voxel the default bias picks, `P 2^-LOD_BIAS`.
        let p = 1.0;
        let v = p * (-LOD_BIAS).exp2();
        let n = 1000;
        let (mut mass, mut second) = (0.0, 0.0);
        for i in 0..n {
            let x = (i as f64 + 0.5) / n as f64 * v;
            for j in 0..8 * n {
                let y = x + ((j as f64 + 0.5) / (8 * n) as f64 - 0.5) * 8.0 * v;
                let centre = ((y / v).floor() + 0.5) * v;
                let weight = (1.0 - (x - centre).abs() / v).max(0.0);
                mass += weight;
                second += weight * (y - x) * (y - x);
            }
        }
        let variance = second / mass;
        assert!(
            (variance - p * p / 12.0).abs() < 1e-4,
            "{variance} against {}",
            p * p / 12.0
        );
    }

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

    #[test]
    fn keyed_values_interpolate_between_keys_and_hold_outside() {
        let keys = [
            (1.0, Some([0.0, 10.0])),
            (5.0, None),
            (11.0, Some([6.0, 4.0])),
        ];
        assert_eq!(keyed(Some([9.0, 9.0]), &keys, -3.0), Some([0.0, 10.0]));
        assert_eq!(keyed(Some([9.0, 9.0]), &keys, 1.0), Some([0.0, 10.0]));
        // A key that leaves the field unset does not count for it: 1 -> 11 is linear.
        assert_eq!(keyed(Some([9.0, 9.0]), &keys, 6.0), Some([3.0, 7.0]));
        assert_eq!(keyed(Some([9.0, 9.0]), &keys, 11.0), Some([6.0, 4.0]));
        assert_eq!(keyed(Some([9.0, 9.0]), &keys, 99.0), Some([6.0, 4.0]));
        // No key sets it: the base value.
        assert_eq!(
            keyed(Some([9.0, 9.0]), &[(1.0, None)], 3.0),
            Some([9.0, 9.0])
        );
        assert_eq!(keyed::<1>(None, &[], 3.0), None);
        assert!(check_keys(&[1.0, 2.0, 2.0]).is_err());
        assert!(check_keys(&[1.0, f64::NAN]).is_err());
        assert!(check_keys(&[-4.0, 0.5, 7.0]).is_ok());
    }
}
