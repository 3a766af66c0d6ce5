//! Loading a scene (`formats/scene.md`): camera, lights, background, optical-depth scale, opaque
//! meshes, and texel surfaces — patch sets from `vtex map`, or a base mesh and a texel mapped on
//! the fly, or a sample mesh baked on the fly. Relative paths resolve from the scene's folder.
//! Loading reads every file the scene names, runs what the scene asks to bake or map, and hands
//! `render` a `Scene`; tracing reads nothing.

mod desc;

use crate::error::{Error, Result};
use crate::patches::patch::Patch;
use crate::patches::{FLAG_DEGENERATE, MapOptions, Patches};
use crate::render::camera::{Camera, Projection};
use crate::render::scene::{
    Content, Light, LightKind, Looks, Material, Scene, Surfaces, Tint, Triangle,
};
use crate::render::settings::RenderSettings;
use crate::render::shading::PhongParams;
use crate::texel::Texel;
use desc::{CameraDesc, LightDesc, MeshDesc, SceneFile, TexelDesc, at_frame};
use glam::{DVec2, DVec3, Vec3};
use serde::Deserialize;
use std::path::{Path, PathBuf};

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
    /// What loading noticed and went on with (a glTF camera's aspect ratio overridden).
    pub warnings: Vec<String>,
}

/// Load a scene file and everything it names.
pub fn load(path: &Path) -> Result<Scene> {
    Ok(load_source(&Source::file(path))?.scene)
}

/// The `@NAME` build-step references a scene table makes (its texels', meshes', and glTF
/// cameras' and lights' paths).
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
        ("light", &["gltf"][..]),
    ] {
        if let Some(items) = table.get(list).and_then(|v| v.as_array()) {
            for item in items {
                strings(item, keys, &mut out);
            }
        }
    }
    if let Some(camera) = table.get("camera") {
        strings(camera, &["gltf"], &mut out);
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
    let gltf_files = desc
        .camera
        .gltf
        .iter()
        .chain(desc.light.iter().filter_map(|l| l.gltf.as_ref()));
    for g in gltf_files {
        files.push(rel(g)?);
    }
    // A posed camera's or light's file reads its buffers too.
    let posed = desc
        .camera
        .gltf
        .iter()
        .filter(|_| desc.camera.animation.is_some())
        .chain(
            desc.light
                .iter()
                .filter(|l| l.animation.is_some())
                .filter_map(|l| l.gltf.as_ref()),
        );
    for g in posed {
        // Any pose reads every buffer: the rest pose lists them without decoding a mesh.
        let rest = crate::mesh::animation::Pose::rest();
        crate::mesh::gltf_scene::load_posed(&rel(g)?, Some(&rest), &mut files)?;
    }
    for t in &desc.texel {
        if let Some(p) = &t.patches {
            let file = rel(p)?;
            let set = crate::format::vpatch::decode(&file, &crate::io::read_input(&file)?)?;
            files.push(crate::io::parent_dir(&file).join(&set.texel.path));
            // A tinted set reads its base mesh and what that names.
            if let (Some("base"), Some(b)) = (t.tint.as_deref(), &set.base) {
                let base = crate::io::parent_dir(&file).join(&b.file.path);
                files.extend(crate::mesh::load(&base)?.files);
            }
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
    let (mut desc, text) = read_desc(source, &mut files)?;
    let at = Place { path, text: &text };
    if let Some(f) = source.frame {
        at_frame(&mut desc, f as f64)
            .map_err(|(table, index, why)| at.error(&table, index, why))?;
    }
    let mut gltf = GltfFiles::default();
    let (camera, mut warnings) = camera(&desc.camera, source, &at, &mut gltf)?;
    let lights = lights(&desc.light, source, &at, &mut gltf)?;
    let mut read = gltf.files;
    read.sort();
    read.dedup();
    files.extend(read);
    let settings = settings(&desc, source.frame, path)?;
    let (mut materials, mut triangles, mut looks) =
        opaque_meshes(&desc.mesh, source, &mut files, &at)?;
    let mut surfaces = Surfaces::default();
    let mut claims = std::collections::BTreeMap::new();
    for (i, t) in desc.texel.iter().enumerate() {
        let base = t.base.unwrap_or(true).then(|| {
            materials.push(Material {
                color: v3(t.base_color.unwrap_or([0.25, 0.22, 0.18])),
                phong: PhongParams::MATTE,
                look: None,
            });
            materials.len() as u32 - 1
        });
        let where_ = |why: String| at.error("texel", Some(i), format!("texel {i}: {why}"));
        let found = texel_surface(t, source, &mut files, &mut claims, &mut looks, &where_)?;
        let (mut patches, texel, tint, folded) = found;
        // A pose can fold shells a rest pose does not (a bent elbow): say so per frame.
        if folded > 0 && t.animation.is_some() {
            warnings.push(format!(
                "{}: texel {i}: {folded} of {} shells fold over themselves in frame {}'s pose (height {} too large for the bend)",
                crate::text::shown(path),
                patches.len(),
                source.frame.unwrap_or(1),
                t.height.unwrap_or(0.0)
            ));
        }
        if let Some(w) = &t.wind {
            let wind = w.wind();
            wind.check().map_err(where_)?;
            let time = desc::frame_time(t.fps, source.frame).map_err(where_)?;
            wind.bend(&mut patches, time);
        }
        // A tinted texel's base shows the base's colours, unless `base_color` says otherwise.
        if let (Some(b), Some((tint, _)), None) = (base, &tint, t.base_color) {
            materials[b as usize].look = Some(tint.look);
        }
        surfaces.add(
            patches,
            &texel,
            base,
            tint,
            desc.merge_shells.unwrap_or(true),
            settings.shell_lod,
        );
    }
    // What the texel tables left of their meshes renders as the meshes' own opaque surfaces.
    for (file, claim) in std::mem::take(&mut claims) {
        let rest: Vec<bool> = claim.claimed.iter().map(|c| !c).collect();
        let scene = (&mut materials, &mut triangles, &mut looks);
        add_opaque(
            (&file, &claim.mesh),
            Some(&rest),
            None,
            PhongParams::MATTE,
            scene,
        );
    }
    let background = v3(desc.background.unwrap_or([0.0; 3]));
    let ambient = v3(desc.ambient.unwrap_or([0.0; 3]));
    let tau = desc.tau.unwrap_or(1.0);
    check_finite(
        path,
        "background, ambient, tau",
        &[background.to_array(), ambient.to_array(), [tau; 3]].concat(),
    )?;
    if tau < 0.0 {
        return Err(Error::input(
            path,
            None,
            format!("tau {tau}: expected >= 0"),
        ));
    }
    let content = Content {
        camera,
        lights,
        background,
        ambient,
        tau,
        materials,
        triangles,
        looks,
        surfaces,
    };
    Ok(Loaded {
        scene: Scene::assemble(content, settings),
        files,
        warnings,
    })
}

/// Where a semantic error of a scene points: the scene, and its table's line in the file.
struct Place<'a> {
    path: &'a Path,
    /// The file's text (empty for an inline scene: errors then have no line).
    text: &'a str,
}

impl Place<'_> {
    /// An error about `table` (the `index`th of an array of tables, if given).
    fn error(&self, table: &str, index: Option<usize>, why: String) -> Error {
        let line = crate::error::toml_table_line(self.text, table, index).map(|l| l.to_string());
        Error::input(self.path, line.as_deref(), why)
    }
}

/// The glTF files a scene's camera and lights read, each read and parsed once per pose.
#[derive(Default)]
struct GltfFiles {
    scenes: std::collections::BTreeMap<(PathBuf, String), crate::mesh::gltf_scene::GltfScene>,
    /// Every file read: the glTF files, and a posed one's buffers.
    files: Vec<PathBuf>,
}

impl GltfFiles {
    fn read(
        &mut self,
        path: &Path,
        pose: Option<&crate::mesh::animation::Pose>,
    ) -> Result<&crate::mesh::gltf_scene::GltfScene> {
        let key = (path.to_path_buf(), format!("{pose:?}"));
        if !self.scenes.contains_key(&key) {
            let scene = crate::mesh::gltf_scene::load_posed(path, pose, &mut self.files)?;
            self.scenes.insert(key.clone(), scene);
        }
        Ok(&self.scenes[&key])
    }
}

/// The camera a `[camera]` table describes, checked: written out (`eye`, `target`, `up`,
/// `fov`), or a glTF file's (`gltf`, with `name` or `index`); with any warnings (a glTF
/// camera's aspect ratio that the image's size overrides).
fn camera(
    c: &CameraDesc,
    source: &Source,
    at: &Place,
    gltf: &mut GltfFiles,
) -> Result<(Camera, Vec<String>)> {
    let width = c.width.unwrap_or(444);
    let height = c.height.unwrap_or(444);
    crate::render::camera::check_size(width, height)
        .map_err(|why| at.error("camera", None, format!("camera size {why}")))?;
    let refuse = |why: String| Err(at.error("camera", None, format!("camera: {why}")));
    if let Some(file) = &c.gltf {
        if let Some(key) = first_given(&[
            ("eye", c.eye.is_some()),
            ("target", c.target.is_some()),
            ("up", c.up.is_some()),
            ("fov", c.fov.is_some()),
            ("[[camera.key]]", !c.key.is_empty()),
        ]) {
            return refuse(format!(
                "`{key}` with `gltf`: a glTF camera takes its place and lens from the file"
            ));
        }
        let path = source.resolve(file)?;
        let pose = c
            .motion()
            .pose(source.frame)
            .map_err(|why| at.error("camera", None, format!("camera: {why}")))?;
        let found = gltf
            .read(&path, pose.as_ref())
            .map_err(|e| posed_error(e, &pose, |why| at.error("camera", None, why)))?;
        return gltf_camera(&found.cameras, c, &path, width, height, at);
    }
    if c.name.is_some() || c.index.is_some() {
        return refuse(
            "`name` and `index` pick a camera of a `gltf` file, and none is given".into(),
        );
    }
    if c.animation.is_some() || c.fps.is_some() || c.looping.is_some() {
        return refuse(
            "`animation`, `fps` and `loop` pose a `gltf` file's camera, and none is given (keys move a written-out camera: [[camera.key]])".into(),
        );
    }
    let (Some(eye), Some(target)) = (c.eye, c.target) else {
        return refuse("expected `eye` and `target` (or `gltf`)".into());
    };
    let up = c.up.unwrap_or([0.0, 0.0, 1.0]);
    check_finite(at.path, "camera", &[eye, target, up].concat())?;
    let fov = c.fov.unwrap_or(40.0);
    if !(fov > 0.0 && fov < 179.0) {
        return Err(at.error(
            "camera",
            None,
            format!("camera fov {fov}: expected degrees in (0, 179)"),
        ));
    }
    let projection = Projection::Perspective {
        tan_half_fov: (fov.to_radians() / 2.0).tan(),
    };
    let frame = view_frame(v3(eye), v3(target) - v3(eye), v3(up)).ok_or_else(|| {
        at.error(
            "camera",
            None,
            "camera: eye equals target, or up is parallel to the view".into(),
        )
    })?;
    Ok((frame(projection, width, height), Vec::new()))
}

/// The first of `keys` that the table gives (`(name, given)`): a key a glTF camera or light
/// would take from its file instead.
fn first_given<'k>(keys: &[(&'k str, bool)]) -> Option<&'k str> {
    keys.iter().find(|(_, given)| *given).map(|(k, _)| *k)
}

/// A camera at `eye` looking along `view` with `up` toward the image's top, orthonormalised
/// (`None` when the view is zero or along `up`); its projection and size come after.
fn view_frame(
    eye: DVec3,
    view: DVec3,
    up: DVec3,
) -> Option<impl Fn(Projection, u32, u32) -> Camera> {
    let forward = view.normalize_or_zero();
    let right = forward.cross(up).normalize_or_zero();
    if forward == DVec3::ZERO || right == DVec3::ZERO {
        return None;
    }
    Some(move |projection, width, height| Camera {
        eye,
        forward,
        right,
        up: right.cross(forward),
        projection,
        width,
        height,
    })
}

/// The camera `c` picks among a glTF file's: by camera (or node) name, by camera index, or
/// the first the scene places. The image's size wins over the file's aspect ratio (a warning
/// says so when they differ by more than 0.1%).
fn gltf_camera(
    cameras: &[crate::mesh::gltf_scene::GltfCamera],
    c: &CameraDesc,
    path: &Path,
    width: u32,
    height: u32,
    at: &Place,
) -> Result<(Camera, Vec<String>)> {
    use crate::mesh::gltf_scene::GltfProjection;
    let refuse = |why: String| Err(at.error("camera", None, format!("camera: {why}")));
    let shown = |s: &str| crate::text::shown_str(s).to_string();
    let picked = match (&c.name, c.index) {
        (Some(_), Some(_)) => return refuse("`name` or `index`, not both".into()),
        (Some(n), None) => cameras
            .iter()
            .find(|g| &g.name == n)
            .or_else(|| cameras.iter().find(|g| &g.node_name == n)),
        (None, Some(i)) => cameras.iter().find(|g| g.index == i),
        (None, None) => cameras.first(),
    };
    let Some(g) = picked else {
        let names: Vec<String> = cameras
            .iter()
            .map(|g| format!("{} {:?}", g.index, shown(&g.name)))
            .collect();
        return refuse(format!(
            "{} places no camera {}(its scene places: {})",
            crate::text::shown(path),
            match (&c.name, c.index) {
                (Some(n), _) => format!("named {:?} ", shown(n)),
                (_, Some(i)) => format!("{i} "),
                _ => String::new(),
            },
            if names.is_empty() {
                "none".to_string()
            } else {
                names.join(", ")
            }
        ));
    };
    let aspect = width as f64 / height as f64;
    let (projection, file_aspect) = match g.projection {
        GltfProjection::Perspective { yfov, aspect_ratio } => (
            Projection::Perspective {
                tan_half_fov: (yfov / 2.0).tan(),
            },
            aspect_ratio,
        ),
        GltfProjection::Orthographic { xmag, ymag } => (
            Projection::Orthographic { half_height: ymag },
            Some(xmag / ymag),
        ),
    };
    let mut warnings = Vec::new();
    if let Some(a) = file_aspect
        && (a - aspect).abs() > 1e-3 * aspect
    {
        warnings.push(format!(
            "{}: camera {}: its aspect ratio {a:.4} differs from the image's {width} x {height} ({aspect:.4}); the image's size wins",
            crate::text::shown(path),
            g.index
        ));
    }
    let frame = view_frame(g.eye, g.forward, g.up).ok_or_else(|| {
        at.error(
            "camera",
            None,
            format!("camera: glTF camera {} has no view frame", g.index),
        )
    })?;
    Ok((frame(projection, width, height), warnings))
}

/// The lights of the `[[light]]` tables, checked; a directional light stored as the direction
/// toward it. A table with `gltf` brings every light the file's scene places.
fn lights(
    descs: &[LightDesc],
    source: &Source,
    at: &Place,
    gltf: &mut GltfFiles,
) -> Result<Vec<Light>> {
    let mut lights = Vec::new();
    for (i, l) in descs.iter().enumerate() {
        let intensity = l.intensity.unwrap_or(1.0);
        let refuse = |why: String| Err(at.error("light", Some(i), format!("light {i}: {why}")));
        if let Some(file) = &l.gltf {
            if let Some(key) = first_given(&[
                ("kind", l.kind.is_some()),
                ("direction", l.direction.is_some()),
                ("position", l.position.is_some()),
                ("color", l.color.is_some()),
                ("[[light.key]]", !l.key.is_empty()),
            ]) {
                return refuse(format!(
                    "`{key}` with `gltf`: glTF lights come as the file gives them (`intensity` scales them)"
                ));
            }
            check_finite(at.path, &format!("light {i}"), &[intensity])?;
            let pose = l
                .motion()
                .pose(source.frame)
                .map_err(|why| at.error("light", Some(i), format!("light {i}: {why}")))?;
            let found = gltf
                .read(&source.resolve(file)?, pose.as_ref())
                .map_err(|e| posed_error(e, &pose, |why| at.error("light", Some(i), why)))?;
            lights.extend(found.lights.iter().map(|g| gltf_light(g, intensity)));
            continue;
        }
        if l.animation.is_some() || l.fps.is_some() || l.looping.is_some() {
            return refuse(
                "`animation`, `fps` and `loop` pose a `gltf` file's lights, and none is given (keys move a written-out light: [[light.key]])".into(),
            );
        }
        let color = v3(l.color.unwrap_or([1.0; 3]));
        check_finite(
            at.path,
            &format!("light {i}"),
            &[color.x, color.y, color.z, intensity],
        )?;
        let kind = match (l.kind.as_deref().unwrap_or(""), l.direction, l.position) {
            ("directional", Some(d), _) => {
                check_finite(at.path, &format!("light {i} direction"), &d)?;
                let d = v3(d).normalize_or_zero();
                if d == DVec3::ZERO {
                    return refuse("direction is zero".into());
                }
                // The file gives the direction the light travels; store the way toward it.
                LightKind::Directional(-d)
            }
            ("point", _, Some(p)) => {
                check_finite(at.path, &format!("light {i} position"), &p)?;
                LightKind::Point(v3(p))
            }
            ("directional", None, _) => {
                return refuse("a directional light needs `direction`".into());
            }
            ("point", _, None) => return refuse("a point light needs `position`".into()),
            (k, _, _) => {
                return refuse(format!(
                    "unknown kind {:?}: expected \"directional\" or \"point\" (or `gltf`)",
                    crate::text::shown_str(k)
                ));
            }
        };
        lights.push(Light {
            kind,
            radiance: color * intensity,
            range: None,
        });
    }
    Ok(lights)
}

/// A glTF light in vtex's terms, its intensity times `scale`: a directional light's lux are
/// the irradiance it gives a surface facing it, a point or spot light's candela its intensity
/// (irradiance `I / d^2`), as KHR_lights_punctual defines them; a spot's cone gets the
/// specification's smooth falloff.
fn gltf_light(g: &crate::mesh::gltf_scene::GltfLight, scale: f64) -> Light {
    use crate::mesh::gltf_scene::GltfLightKind;
    let kind = match g.kind {
        GltfLightKind::Directional => LightKind::Directional(-g.direction),
        GltfLightKind::Point => LightKind::Point(g.position),
        GltfLightKind::Spot { inner, outer } => {
            let scale = 1.0 / (inner.cos() - outer.cos()).max(0.001);
            LightKind::Spot {
                position: g.position,
                axis: g.direction,
                scale,
                offset: -outer.cos() * scale,
            }
        }
    };
    Light {
        kind,
        radiance: v3(g.color) * (g.intensity * scale),
        range: match g.kind {
            GltfLightKind::Directional => None,
            _ => g.range,
        },
    }
}

/// The render settings the scene gives, defaults elsewhere, checked; a frame gets its own
/// noise, the same wherever and in whatever order it is rendered.
fn settings(desc: &SceneFile, frame: Option<i64>, path: &Path) -> Result<RenderSettings> {
    let d = RenderSettings::default();
    let seed = desc.seed.unwrap_or(d.seed);
    let settings = RenderSettings {
        spp: desc.camera.spp.or(desc.spp).unwrap_or(d.spp),
        seed: match frame {
            Some(f) if desc.frame_seed.unwrap_or(true) => {
                seed ^ (f as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            }
            _ => seed,
        },
        lod_bias: desc.lod_bias.unwrap_or(d.lod_bias),
        max_level: desc.max_level.unwrap_or(d.max_level),
        shadows: desc.shadows.unwrap_or(d.shadows),
        shadow_tables: desc.shadow_tables.unwrap_or(d.shadow_tables),
        shadow_lod_bias: desc.shadow_lod_bias.unwrap_or(d.shadow_lod_bias),
        shadow_skip: desc.shadow_skip.unwrap_or(d.shadow_skip),
        lookup: desc.lookup.unwrap_or(d.lookup),
        shadow_lookup: desc.shadow_lookup.unwrap_or(d.shadow_lookup),
        shadow_footprint: desc.shadow_footprint.unwrap_or(d.shadow_footprint),
        shell_lod: desc.shell_lod.unwrap_or(d.shell_lod),
        tail_lod: desc.tail_lod.unwrap_or(d.tail_lod),
        hot_spot: desc.hot_spot.unwrap_or(d.hot_spot),
    };
    settings.check(path)?;
    Ok(settings)
}

/// The opaque meshes' materials and triangles (faces fanned into triangles; vertex normals
/// where the mesh has them, the face's elsewhere).
fn opaque_meshes(
    descs: &[MeshDesc],
    source: &Source,
    files: &mut Vec<PathBuf>,
    at: &Place,
) -> Result<(Vec<Material>, Vec<Triangle>, Looks)> {
    let mut materials = Vec::new();
    let mut triangles = Vec::new();
    let mut looks = Looks::default();
    for (i, m) in descs.iter().enumerate() {
        let path = source.resolve(&m.path)?;
        let pose = m
            .motion()
            .pose(source.frame)
            .map_err(|why| at.error("mesh", Some(i), format!("mesh {i}: {why}")))?;
        let mesh = load_mesh(&path, pose.as_ref())
            .map_err(|e| posed_error(e, &pose, |why| at.error("mesh", Some(i), why)))?;
        files.extend(mesh.files.iter().cloned());
        let keep = match (&m.material, &m.node) {
            (None, None) => None,
            (material, node) => Some(
                mesh.select(material.as_deref(), node.as_deref())
                    .map_err(|why| at.error("mesh", Some(i), format!("mesh {i}: {why}")))?,
            ),
        };
        let matte = PhongParams::MATTE;
        let phong = PhongParams {
            kd: m.kd.unwrap_or(matte.kd),
            ks: m.ks.unwrap_or(matte.ks),
            shininess: m.shininess.unwrap_or(matte.shininess),
        };
        let color = m.color.map(v3);
        let scene = (&mut materials, &mut triangles, &mut looks);
        add_opaque((&path, &mesh), keep.as_deref(), color, phong, scene);
    }
    Ok((materials, triangles, looks))
}

/// The faces of `mesh` that `keep` marks (all without it) as opaque triangles (fanned; vertex
/// normals where the mesh has them, the face's elsewhere), with the mesh's materials appended
/// to the scene's: flat colours (`color` where given, which replaces the file's), or looks
/// where the file's material is textured, the mesh vertex-coloured or alpha not opaque.
fn add_opaque(
    (file, mesh): (&Path, &crate::mesh::Mesh),
    keep: Option<&[bool]>,
    color: Option<DVec3>,
    phong: PhongParams,
    (materials, triangles, looks): (&mut Vec<Material>, &mut Vec<Triangle>, &mut Looks),
) {
    use crate::render::texture::{TriangleLook, needs_look};
    let base = materials.len() as u32;
    let looked: Vec<bool> = mesh
        .materials
        .iter()
        .map(|mat| color.is_none() && needs_look(mesh, mat))
        .collect();
    let pyramid = looked
        .contains(&true)
        .then(|| looks.pyramid_for(file, mesh));
    for (k, mat) in mesh.materials.iter().enumerate() {
        let flat = color.unwrap_or(Vec3::from_array(mat.color).as_dvec3());
        let look = pyramid.filter(|_| looked[k]).map(|pyramid| {
            looks.alpha_tested |= mat.alpha_mode != crate::mesh::AlphaMode::Opaque;
            looks.materials.push((mat.clone(), pyramid));
            looks.materials.len() as u32 - 1
        });
        materials.push(Material {
            color: flat,
            phong,
            look,
        });
    }
    for (fi, f) in mesh.faces.iter().enumerate() {
        if keep.is_some_and(|k| !k[fi]) {
            continue;
        }
        let first = f.first as usize;
        let cs = &mesh.corners[first..first + f.count as usize];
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
            if looked[f.material as usize] {
                let look = TriangleLook::of(
                    mesh,
                    [first, first + k, first + k + 1],
                    &mesh.materials[f.material as usize],
                );
                looks.set(triangles.len(), look);
            }
            triangles.push(Triangle {
                v,
                n,
                material: base + f.material,
            });
        }
    }
}

/// An error of a posed mesh's load at its table's line (the file's own place inside the
/// message): the table's `animation` or `fps` is the likely culprit. Unposed, as it came.
fn posed_error(
    e: Error,
    pose: &Option<crate::mesh::animation::Pose>,
    at_table: impl Fn(String) -> Error,
) -> Error {
    match (pose, &e) {
        (Some(_), Error::Input { .. }) => at_table(e.to_string()),
        _ => e,
    }
}

/// A scene's mesh: as the file has it, or posed.
fn load_mesh(
    path: &Path,
    pose: Option<&crate::mesh::animation::Pose>,
) -> Result<crate::mesh::Mesh> {
    match pose {
        Some(p) => crate::mesh::load_posed(path, p),
        None => crate::mesh::load(path),
    }
}

/// The faces of one base mesh that `[[texel]]` tables with `material` or `node` claimed: what
/// is left of it renders opaque.
struct Claimed {
    mesh: crate::mesh::Mesh,
    claimed: Vec<bool>,
}

/// The patches of a set that are not degenerate.
fn live(patches: &Patches) -> Vec<Patch> {
    live_of(&patches.patches, &patches.flags)
}

/// Of per-patch `items` (none where `items` is empty), those of the patches whose `flags` do
/// not mark them degenerate.
fn live_of<T: Copy>(items: &[T], flags: &[u8]) -> Vec<T> {
    items
        .iter()
        .zip(flags)
        .filter(|(_, f)| **f & FLAG_DEGENERATE == 0)
        .map(|(x, _)| *x)
        .collect()
}

/// A patch set from `vtex map` and its texel, checked against the hash it was mapped with;
/// both files join `files`.
fn patch_set(
    file: &Path,
    files: &mut Vec<PathBuf>,
) -> Result<(crate::format::vpatch::PatchSet, Texel)> {
    let bytes = crate::io::read_input(file)?;
    let set = crate::format::vpatch::decode(file, &bytes)?;
    files.push(file.to_path_buf());
    let texel_path = crate::io::parent_dir(file).join(&set.texel.path);
    let tb = crate::io::read_input(&texel_path)
        .map_err(|e| Error::input(file, Some("section TEXL"), format!("its texel: {e}")))?;
    files.push(texel_path.clone());
    if *blake3::hash(&tb).as_bytes() != set.texel.hash {
        return Err(Error::input(
            file,
            Some("section TEXL"),
            format!(
                "texel {} changed since it was mapped (content hash differs): map again",
                texel_path.display()
            ),
        ));
    }
    let texel = crate::format::vtex::decode(&texel_path, &tb)?;
    Ok((set, texel))
}

/// The tint a patch set's base gives its texel (`tint = "base"` on a `patches` table): the
/// base mesh the set names (checked against the hash it was mapped with; its files join
/// `files`), the material and texture level the map recorded.
fn patch_set_tint(
    file: &Path,
    set: &crate::format::vpatch::PatchSet,
    files: &mut Vec<PathBuf>,
    looks: &mut Looks,
) -> std::result::Result<Tint, String> {
    let Some(base) = &set.base else {
        return Err("`tint = \"base\"` needs the base's material, which this patch set does not carry: its base has no UVs at every corner, or its mapped faces use several materials (map one with `vtex map --material`), or it was mapped by a vtex before patch sets carried them (map again)".into());
    };
    let mesh_file = crate::io::parent_dir(file).join(&base.file.path);
    let bytes = crate::io::read_input(&mesh_file).map_err(|e| format!("its base mesh: {e}"))?;
    if *blake3::hash(&bytes).as_bytes() != base.file.hash {
        return Err(format!(
            "base mesh {} changed since it was mapped (content hash differs): map again",
            crate::text::shown(&mesh_file)
        ));
    }
    let mesh = crate::mesh::from_bytes(&mesh_file, &bytes).map_err(|e| e.to_string())?;
    files.extend(mesh.files.iter().cloned());
    let material = mesh.materials.get(base.material as usize).ok_or_else(|| {
        format!(
            "base material {} does not exist: {} has {}",
            base.material,
            crate::text::shown(&mesh_file),
            mesh.materials.len()
        )
    })?;
    let pyramid = looks.pyramid_for(&mesh_file, &mesh);
    looks.materials.push((material.clone(), pyramid));
    Ok(Tint {
        look: looks.materials.len() as u32 - 1,
        lod: base.lod,
    })
}

/// A texel surface as loaded: its live patches, its texel, and its tint with the base UVs at
/// each live patch's corners (empty where the base has no UVs).
/// And how many of the patches fold (mapped here; 0 for a patch set).
type TexelSurface = (Vec<Patch>, Texel, Option<(Tint, Vec<[DVec2; 4]>)>, usize);

/// One `[[texel]]` table's live patches and texel: a patch set (its texel checked against the
/// hash it was mapped with), or a base mesh mapped on the fly with a texel read or a sample
/// baked on the fly. `where_` makes the table's errors.
fn texel_surface(
    t: &TexelDesc,
    source: &Source,
    files: &mut Vec<PathBuf>,
    claims: &mut std::collections::BTreeMap<PathBuf, Claimed>,
    looks: &mut Looks,
    where_: &dyn Fn(String) -> Error,
) -> Result<TexelSurface> {
    let tinted = match t.tint.as_deref() {
        None | Some("none") => false,
        Some("base") => true,
        Some(other) => {
            return Err(where_(format!(
                "tint {:?}: expected \"base\" or \"none\"",
                crate::text::shown_str(other)
            )));
        }
    };
    if let Some(p) = &t.patches {
        if t.material.is_some() || t.node.is_some() {
            return Err(where_(
                "`material` and `node` pick faces of a `mesh` (a patch set was mapped already: `vtex map --material`)".into(),
            ));
        }
        if t.animation.is_some() {
            return Err(where_(
                "`animation` poses a `mesh` (a patch set was mapped in one pose: `vtex map --animation`)".into(),
            ));
        }
        let file = source.resolve(p)?;
        let (set, texel) = patch_set(&file, files)?;
        let tint = if tinted {
            let tint = patch_set_tint(&file, &set, files, looks).map_err(where_)?;
            Some((tint, live_of(&set.patches.base_uvs, &set.patches.flags)))
        } else {
            None
        };
        return Ok((live(&set.patches), texel, tint, 0));
    }
    let Some(m) = &t.mesh else {
        return Err(where_(
            "needs `patches` (a .vpatch), or `mesh` with `texel` or `sample`".into(),
        ));
    };
    let texel = if let Some(tx) = &t.texel {
        let file = source.resolve(tx)?;
        let bytes = crate::io::read_input(&file)?;
        files.push(file.clone());
        crate::format::vtex::decode(&file, &bytes)?
    } else if let Some(s) = &t.sample {
        crate::texel::leaves::check_resolution(t.resolution.unwrap_or(64))
            .map_err(|e| where_(e.to_string()))?;
        let (texel, sample_files) = bake_sample(&source.resolve(s)?, t)?;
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
    let path = source.resolve(m)?;
    let pose = t.motion().pose(source.frame).map_err(where_)?;
    // A mesh another table claimed faces of is read once (in that table's pose).
    let mut mesh = match claims.get(&path) {
        Some(claim) => claim.mesh.clone(),
        None => load_mesh(&path, pose.as_ref()).map_err(|e| posed_error(e, &pose, where_))?,
    };
    files.extend(mesh.files.iter().cloned());
    if t.material.is_some() || t.node.is_some() {
        let keep = mesh
            .select(t.material.as_deref(), t.node.as_deref())
            .map_err(where_)?;
        let claim = claims.entry(path.clone()).or_insert_with(|| Claimed {
            claimed: vec![false; mesh.faces.len()],
            mesh: mesh.clone(),
        });
        for (c, k) in claim.claimed.iter_mut().zip(&keep) {
            *c |= *k;
        }
        mesh.retain_faces(&keep);
    }
    let tint = if tinted {
        Some(base_tint((&path, &mesh), looks).map_err(where_)?)
    } else {
        None
    };
    let placement = t.placement.unwrap_or_default();
    let (set, stats) = crate::map::build_patches_placed(&mesh, &options, placement)?;
    // The base UVs of the live patches, for the tint.
    let tint = tint.map(|t| (t, live_of(&set.base_uvs, &set.flags)));
    Ok((live(&set), texel, tint, stats.folded))
}

/// The tint a base mesh gives the texel mapped on it (`tint = "base"`): its one material's
/// look (the faces must share one), read through the mesh's own UVs (none: the material's flat
/// colour), with the texture's mean density over the faces.
fn base_tint(
    (file, mesh): (&Path, &crate::mesh::Mesh),
    looks: &mut Looks,
) -> std::result::Result<Tint, String> {
    let (material, lod) = tint_source(mesh)?;
    let pyramid = looks.pyramid_for(file, mesh);
    looks
        .materials
        .push((mesh.materials[material as usize].clone(), pyramid));
    Ok(Tint {
        look: looks.materials.len() as u32 - 1,
        lod,
    })
}

/// What a base mesh tints a texel with: the one material its faces share (its index), and
/// `log2` of that material's texture texels per world unit over the faces (0 without a
/// texture or UVs); an error naming the materials where the faces use several.
pub fn tint_source(mesh: &crate::mesh::Mesh) -> std::result::Result<(u32, f32), String> {
    let mut used: Vec<u32> = mesh.faces.iter().map(|f| f.material).collect();
    used.sort_unstable();
    used.dedup();
    if used.len() != 1 {
        let names: Vec<String> = used
            .iter()
            .map(|&m| {
                format!(
                    "{:?}",
                    crate::text::shown_str(&mesh.materials[m as usize].name)
                )
            })
            .collect();
        return Err(format!(
            "`tint = \"base\"` needs the mapped faces to share one material; they use {} ({}): pick one with `material`",
            used.len(),
            names.join(", ")
        ));
    }
    let m = &mesh.materials[used[0] as usize];
    // The same rule as the map's: the base UVs count when every corner has one.
    let uses_uvs =
        !mesh.corners.is_empty() && mesh.corners.iter().all(|c| c.uv != crate::mesh::NONE);
    let mut lod = 0.0;
    if let (true, Some(t)) = (uses_uvs, m.color_texture) {
        let (mut uv_area, mut world) = (0.0, 0.0);
        for f in &mesh.faces {
            let cs = &mesh.corners[f.first as usize..(f.first + f.count) as usize];
            for k in 1..cs.len().saturating_sub(1) {
                let c = [cs[0], cs[k], cs[k + 1]];
                let p = c.map(|c| mesh.positions[c.position as usize].as_dvec3());
                let q = c.map(|c| mesh.uvs[c.uv as usize].as_dvec2());
                world += 0.5 * (p[1] - p[0]).cross(p[2] - p[0]).length();
                uv_area += 0.5 * (q[1] - q[0]).perp_dot(q[2] - q[0]).abs();
            }
        }
        lod = crate::render::texture::texel_lod(uv_area, world, &mesh.images[t.image as usize]);
    }
    Ok((used[0], lod))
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
}
