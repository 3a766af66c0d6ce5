//! The cameras and the lights (`KHR_lights_punctual`) a glTF scene places, each with its node's
//! world matrix: what `vtex render` takes from a `[camera] gltf = ...` or a
//! `[[light]] gltf = ...` table. The file is parsed and checked as for its geometry
//! (`gltf_import::document`), and its nodes walked the same way, so a camera sits where the
//! mesh's own nodes put it.

use super::gltf_import;
use crate::error::{Error, Result};
use glam::DVec3;
use std::path::Path;

/// A camera of the file as a node places it.
#[derive(Debug, Clone, PartialEq)]
pub struct GltfCamera {
    /// Its index among the file's cameras.
    pub index: usize,
    /// The camera's name, and its node's.
    pub name: String,
    pub node_name: String,
    /// The node: eye at its origin, looking along its -z, +y up (glTF's convention).
    pub eye: DVec3,
    pub forward: DVec3,
    pub up: DVec3,
    pub projection: GltfProjection,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GltfProjection {
    /// `yfov` in radians (vertical); `aspect_ratio` as the file gives it.
    Perspective {
        yfov: f64,
        aspect_ratio: Option<f64>,
    },
    /// Half the view's width and height in world units.
    Orthographic { xmag: f64, ymag: f64 },
}

/// A light of the file as a node places it.
#[derive(Debug, Clone, PartialEq)]
pub struct GltfLight {
    /// Its index among the file's lights, and its name.
    pub index: usize,
    pub name: String,
    /// Linear RGB, and the intensity: lux for a directional light, candela for a point or a
    /// spot light.
    pub color: [f64; 3],
    pub intensity: f64,
    /// Where a point or spot light's intensity ends (`None`: nowhere).
    pub range: Option<f64>,
    /// The node's origin, and the unit direction the light shines along (its -z).
    pub position: DVec3,
    pub direction: DVec3,
    pub kind: GltfLightKind,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GltfLightKind {
    Directional,
    Point,
    /// Cone half angles in radians.
    Spot {
        inner: f64,
        outer: f64,
    },
}

/// What a glTF file's scene places besides geometry.
#[derive(Debug, Clone, Default)]
pub struct GltfScene {
    /// In the order the walk meets their nodes (a camera on several nodes appears once each).
    pub cameras: Vec<GltfCamera>,
    pub lights: Vec<GltfLight>,
}

/// The cameras and lights of the glTF or GLB `bytes` read from `path`. Values the
/// specification forbids (a non-positive `yfov`, `ymag` of zero, a negative intensity, cone
/// angles outside `0 <= inner < outer <= pi/2`, a node matrix that does not keep a view frame)
/// are refused with their place.
pub fn parse(path: &Path, bytes: &[u8]) -> Result<GltfScene> {
    parse_posed(path, bytes, None, &mut Vec::new())
}

/// `parse` with the nodes in a pose (`animation::Pose`): cameras and lights on animated nodes
/// follow the clip. The buffers the pose reads join `files`.
pub fn parse_posed(
    path: &Path,
    bytes: &[u8],
    pose: Option<&super::animation::Pose>,
    files: &mut Vec<std::path::PathBuf>,
) -> Result<GltfScene> {
    let gltf = gltf_import::document(path, bytes)?;
    let posed = match pose {
        Some(p) => {
            let base = path.parent().unwrap_or(Path::new("."));
            let buffers = gltf_import::load_buffers(path, base, &gltf, files)?;
            Some(super::animation::node_pose(
                path,
                &gltf.document,
                &buffers,
                p,
            )?)
        }
        None => None,
    };
    let locals = posed.as_ref().map(|p| &p.local[..]);
    let mut scene = GltfScene::default();
    gltf_import::walk(path, &gltf.document, locals, |node, world| {
        let node_place = format!("node {}", node.index());
        let frame = |what: &str| -> Result<(DVec3, DVec3, DVec3)> {
            let position = world.transform_point3(DVec3::ZERO);
            let forward = world.transform_vector3(DVec3::NEG_Z).normalize_or_zero();
            let up = world.transform_vector3(DVec3::Y).normalize_or_zero();
            if !position.is_finite()
                || forward == DVec3::ZERO
                || forward.cross(up).length_squared() < 1e-12
            {
                return Err(Error::input(
                    path,
                    Some(&node_place),
                    format!("the node's matrix gives its {what} no view direction"),
                ));
            }
            Ok((position, forward, up))
        };
        if let Some(c) = node.camera() {
            let projection = projection(path, &c)?;
            let (eye, forward, up) = frame("camera")?;
            scene.cameras.push(GltfCamera {
                index: c.index(),
                name: c.name().unwrap_or("").to_string(),
                node_name: node.name().unwrap_or("").to_string(),
                eye,
                forward,
                up,
                projection,
            });
        }
        if let Some(l) = node.light() {
            let (color, intensity, range, kind) = light_values(path, &l)?;
            let (position, direction, _) = frame("light")?;
            scene.lights.push(GltfLight {
                index: l.index(),
                name: l.name().unwrap_or("").to_string(),
                color,
                intensity,
                range,
                position,
                direction,
                kind,
            });
        }
        Ok(())
    })?;
    Ok(scene)
}

/// A camera's projection, the values the specification forbids refused.
fn projection(path: &Path, c: &gltf::Camera) -> Result<GltfProjection> {
    let place = format!("camera {}", c.index());
    let bad = |why: String| Error::input(path, Some(&place), why);
    Ok(match c.projection() {
        gltf::camera::Projection::Perspective(p) => {
            let yfov = p.yfov() as f64;
            if !(yfov > 0.0 && yfov < std::f64::consts::PI) {
                return Err(bad(format!("yfov {yfov}: expected radians in (0, pi)")));
            }
            let aspect_ratio = p.aspect_ratio().map(f64::from);
            if aspect_ratio.is_some_and(|a| !(a > 0.0 && a.is_finite())) {
                return Err(bad(format!(
                    "aspectRatio {:?}: expected a positive number",
                    aspect_ratio.unwrap_or(0.0)
                )));
            }
            GltfProjection::Perspective { yfov, aspect_ratio }
        }
        gltf::camera::Projection::Orthographic(o) => {
            let (xmag, ymag) = (o.xmag() as f64, o.ymag() as f64);
            if !(xmag.is_finite() && ymag.is_finite() && xmag != 0.0 && ymag != 0.0) {
                return Err(bad(format!(
                    "xmag {xmag}, ymag {ymag}: expected finite, non-zero"
                )));
            }
            GltfProjection::Orthographic {
                xmag: xmag.abs(),
                ymag: ymag.abs(),
            }
        }
    })
}

/// A light's colour, intensity, range and kind, the values the specification forbids refused.
fn light_values(
    path: &Path,
    l: &gltf::khr_lights_punctual::Light,
) -> Result<([f64; 3], f64, Option<f64>, GltfLightKind)> {
    use gltf::khr_lights_punctual::Kind;
    let place = format!("light {}", l.index());
    let bad = |why: String| Error::input(path, Some(&place), why);
    let color = l.color().map(f64::from);
    let intensity = l.intensity() as f64;
    if !(color.iter().all(|c| c.is_finite() && *c >= 0.0)
        && intensity.is_finite()
        && intensity >= 0.0)
    {
        return Err(bad(format!(
            "color {color:?}, intensity {intensity}: expected finite, not negative"
        )));
    }
    let range = l.range().map(f64::from);
    if range.is_some_and(|r| r <= 0.0 || r.is_nan()) {
        return Err(bad(format!("range {}: expected > 0", range.unwrap_or(0.0))));
    }
    let kind = match l.kind() {
        Kind::Directional => GltfLightKind::Directional,
        Kind::Point => GltfLightKind::Point,
        Kind::Spot {
            inner_cone_angle,
            outer_cone_angle,
        } => {
            let (inner, outer) = (inner_cone_angle as f64, outer_cone_angle as f64);
            if !(0.0 <= inner && inner < outer && outer <= std::f64::consts::FRAC_PI_2) {
                return Err(bad(format!(
                    "cone angles {inner}, {outer}: expected 0 <= inner < outer <= pi/2"
                )));
            }
            GltfLightKind::Spot { inner, outer }
        }
    };
    Ok((color, intensity, range, kind))
}

/// The cameras and lights of the glTF or GLB file `path`.
pub fn load(path: &Path) -> Result<GltfScene> {
    load_posed(path, None, &mut Vec::new())
}

/// The cameras and lights of the glTF or GLB file `path` in a pose; the files read (the file,
/// and with a pose its buffers) join `files`.
pub fn load_posed(
    path: &Path,
    pose: Option<&super::animation::Pose>,
    files: &mut Vec<std::path::PathBuf>,
) -> Result<GltfScene> {
    match super::MeshFormat::from_path(path)? {
        super::MeshFormat::Gltf | super::MeshFormat::Glb => {}
        super::MeshFormat::Obj => {
            return Err(Error::input(
                path,
                None,
                "an OBJ file has no cameras or lights: expected a .gltf or .glb file",
            ));
        }
    }
    files.push(path.to_path_buf());
    parse_posed(path, &crate::io::read_input(path)?, pose, files)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene(json: &str) -> Result<GltfScene> {
        parse(Path::new("t.gltf"), json.as_bytes())
    }

    #[test]
    fn the_shared_cameras_file_places_its_two_cameras() {
        let path = super::super::shared_asset("Cameras.gltf");
        let s = load(&path).expect("Cameras.gltf loads");
        assert_eq!(s.cameras.len(), 2, "{:?}", s.cameras);
        assert!(
            s.cameras
                .iter()
                .any(|c| matches!(c.projection, GltfProjection::Perspective { .. }))
                && s.cameras
                    .iter()
                    .any(|c| matches!(c.projection, GltfProjection::Orthographic { .. })),
            "{:?}",
            s.cameras
        );
        for c in &s.cameras {
            assert!((c.forward.length() - 1.0).abs() < 1e-9);
            assert!(c.forward.dot(c.up).abs() < 1e-6, "the frame is orthogonal");
        }
    }

    #[test]
    fn a_node_transform_moves_and_turns_camera_and_light() {
        // A node turned 90 degrees about +y (quaternion [0, sin 45, 0, cos 45]) and moved to
        // (1, 2, 3): its -z becomes -x, its +y stays +y.
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let json = format!(
            r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],
            "nodes":[{{"camera":0,"translation":[1,2,3],"rotation":[0,{h},0,{h}],"children":[1]}},
                     {{"extensions":{{"KHR_lights_punctual":{{"light":0}}}},"translation":[0,0,-1]}}],
            "cameras":[{{"type":"perspective","perspective":{{"yfov":0.5,"znear":0.1}}}}],
            "extensionsUsed":["KHR_lights_punctual"],
            "extensions":{{"KHR_lights_punctual":{{"lights":[{{"type":"spot","intensity":2,
                "spot":{{"innerConeAngle":0.1,"outerConeAngle":0.4}},"range":5}}]}}}}}}"#
        );
        let s = scene(&json).expect("parses");
        let c = &s.cameras[0];
        assert!((c.eye - DVec3::new(1.0, 2.0, 3.0)).length() < 1e-6, "{c:?}");
        assert!((c.forward - DVec3::NEG_X).length() < 1e-6, "{c:?}");
        assert!((c.up - DVec3::Y).length() < 1e-6, "{c:?}");
        let l = &s.lights[0];
        // The child one unit along the parent's -z, which is world -x.
        assert!(
            (l.position - DVec3::new(0.0, 2.0, 3.0)).length() < 1e-6,
            "{l:?}"
        );
        assert!((l.direction - DVec3::NEG_X).length() < 1e-6, "{l:?}");
        assert_eq!(l.range, Some(5.0));
        assert_eq!(l.color, [1.0; 3], "the specification's default colour");
        assert!(matches!(l.kind, GltfLightKind::Spot { inner, outer }
            if (inner - 0.1).abs() < 1e-6 && (outer - 0.4).abs() < 1e-6));
    }

    #[test]
    fn bad_cameras_and_lights_are_refused_with_their_place() {
        let base = |nodes: &str, cameras: &str, lights: &str| {
            format!(
                r#"{{"asset":{{"version":"2.0"}},"nodes":[{nodes}],"cameras":[{cameras}],
                "extensions":{{"KHR_lights_punctual":{{"lights":[{lights}]}}}}}}"#
            )
        };
        let persp = r#"{"type":"perspective","perspective":{"yfov":0.5,"znear":0.1}}"#;
        let point = r#"{"type":"point"}"#;
        for (json, want) in [
            (
                base(r#"{"camera":3}"#, persp, point),
                "camera 3 does not exist",
            ),
            (
                base(
                    r#"{"extensions":{"KHR_lights_punctual":{"light":7}}}"#,
                    persp,
                    point,
                ),
                "light 7 does not exist",
            ),
            (
                base(
                    r#"{"camera":0}"#,
                    r#"{"type":"perspective","perspective":{"yfov":-1,"znear":0.1}}"#,
                    point,
                ),
                "yfov -1",
            ),
            (
                base(
                    r#"{"extensions":{"KHR_lights_punctual":{"light":0}}}"#,
                    persp,
                    r#"{"type":"spot","spot":{"innerConeAngle":0.5,"outerConeAngle":0.4}}"#,
                ),
                "cone angles",
            ),
            (
                base(r#"{"camera":0,"scale":[0,0,0]}"#, persp, point),
                "no view direction",
            ),
        ] {
            let e = scene(&json).expect_err(want).to_string();
            assert!(e.contains(want), "{e} lacks {want}");
        }
    }
}
