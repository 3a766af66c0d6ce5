//! What a scene file says (`formats/scene.md`), as read: every key optional where the format
//! gives a default, unknown keys refused; and keyed values taken at a frame.

use crate::mesh::animation::{ClipRef, PastEnd, Pose};
use crate::render::medium::Lookup;
use crate::render::settings::Footprint;
use serde::Deserialize;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneFile {
    pub camera: CameraDesc,
    #[serde(default)]
    pub light: Vec<LightDesc>,
    #[serde(default)]
    pub mesh: Vec<MeshDesc>,
    #[serde(default)]
    pub texel: Vec<TexelDesc>,
    pub background: Option<[f64; 3]>,
    pub ambient: Option<[f64; 3]>,
    pub tau: Option<f64>,
    pub spp: Option<u32>,
    pub seed: Option<u64>,
    /// Whether the frame mixes into the sampling seed (default true: every frame its own
    /// noise); `false` keeps one seed for every frame, so noise above 1 spp does not flicker.
    pub frame_seed: Option<bool>,
    pub lod_bias: Option<f64>,
    pub max_level: Option<f64>,
    pub shadow_lod_bias: Option<f64>,
    pub shadow_skip: Option<f64>,
    pub shadows: Option<bool>,
    pub shadow_tables: Option<bool>,
    pub lookup: Option<Lookup>,
    pub shadow_lookup: Option<Lookup>,
    pub shadow_footprint: Option<Footprint>,
    pub merge_shells: Option<bool>,
    pub shell_lod: Option<f64>,
    pub tail_lod: Option<f64>,
    pub hot_spot: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraDesc {
    /// A camera of a glTF file (`name` or `index` picks it; the first placed one otherwise)
    /// instead of `eye`, `target`, `up` and `fov`.
    pub gltf: Option<String>,
    pub name: Option<String>,
    pub index: Option<usize>,
    pub eye: Option<[f64; 3]>,
    pub target: Option<[f64; 3]>,
    pub up: Option<[f64; 3]>,
    pub fov: Option<f64>,
    pub width: Option<u32>,
    pub height: Option<u32>,
    pub spp: Option<u32>,
    /// Keyframes: at `frame`, these values (each interpolated linearly between the keys that
    /// set it, held before the first and after the last).
    #[serde(default)]
    pub key: Vec<CameraKey>,
    /// With `gltf`: the file's nodes posed per frame (`Motion`), so a camera on an animated
    /// node follows it.
    pub animation: Option<ClipKey>,
    pub fps: Option<f64>,
    #[serde(rename = "loop")]
    pub looping: Option<bool>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraKey {
    pub frame: f64,
    pub eye: Option<[f64; 3]>,
    pub target: Option<[f64; 3]>,
    pub up: Option<[f64; 3]>,
    pub fov: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LightDesc {
    /// Every KHR_lights_punctual light a glTF file's scene places, instead of `kind`,
    /// `direction`, `position` and `color` (`intensity` then scales them).
    pub gltf: Option<String>,
    pub kind: Option<String>,
    pub direction: Option<[f64; 3]>,
    pub position: Option<[f64; 3]>,
    pub color: Option<[f64; 3]>,
    pub intensity: Option<f64>,
    #[serde(default)]
    pub key: Vec<LightKey>,
    /// With `gltf`: the file's nodes posed per frame (`Motion`).
    pub animation: Option<ClipKey>,
    pub fps: Option<f64>,
    #[serde(rename = "loop")]
    pub looping: Option<bool>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LightKey {
    pub frame: f64,
    pub direction: Option<[f64; 3]>,
    pub position: Option<[f64; 3]>,
    pub color: Option<[f64; 3]>,
    pub intensity: Option<f64>,
}

/// The value at `frame` of a field set by some keys: linear between the two keys around it,
/// the nearest key's outside them, `base` where no key sets it.
pub fn keyed<const K: usize>(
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
pub fn check_keys(frames: &[f64]) -> std::result::Result<(), String> {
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
pub fn at_frame(
    desc: &mut SceneFile,
    frame: f64,
) -> std::result::Result<(), (String, Option<usize>, String)> {
    let c = &mut desc.camera;
    let frames: Vec<f64> = c.key.iter().map(|k| k.frame).collect();
    check_keys(&frames).map_err(|e| ("camera".to_string(), None, format!("camera {e}")))?;
    let k3 = |get: &dyn Fn(&CameraKey) -> Option<[f64; 3]>| -> Vec<(f64, Option<[f64; 3]>)> {
        c.key.iter().map(|k| (k.frame, get(k))).collect()
    };
    let eye = keyed(c.eye, &k3(&|k| k.eye), frame);
    let target = keyed(c.target, &k3(&|k| k.target), frame);
    let up = keyed(c.up, &k3(&|k| k.up), frame);
    let fovs: Vec<(f64, Option<[f64; 1]>)> = c
        .key
        .iter()
        .map(|k| (k.frame, k.fov.map(|f| [f])))
        .collect();
    let fov = keyed(c.fov.map(|f| [f]), &fovs, frame);
    c.eye = eye;
    c.target = target;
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
pub struct MeshDesc {
    pub path: String,
    /// Only the faces of this material, and of this glTF node or OBJ object.
    pub material: Option<String>,
    pub node: Option<String>,
    pub color: Option<[f64; 3]>,
    pub kd: Option<f64>,
    pub ks: Option<f64>,
    pub shininess: Option<f64>,
    /// A glTF mesh posed per frame (`Motion`).
    pub animation: Option<ClipKey>,
    pub fps: Option<f64>,
    #[serde(rename = "loop")]
    pub looping: Option<bool>,
}

/// `wind = { direction = [x, y, z], strength = s, wavelength = l, speed = v, gust = g, seed =
/// n }`: wavelength 1, speed 1, gust 0 and seed 0 unless given.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WindDesc {
    pub direction: [f64; 3],
    pub strength: f64,
    pub wavelength: Option<f64>,
    pub speed: Option<f64>,
    pub gust: Option<f64>,
    pub seed: Option<u64>,
}

impl WindDesc {
    pub fn wind(&self) -> crate::map::wind::Wind {
        crate::map::wind::Wind {
            direction: glam::DVec3::from_array(self.direction),
            strength: self.strength,
            wavelength: self.wavelength.unwrap_or(1.0),
            speed: self.speed.unwrap_or(1.0),
            gust: self.gust.unwrap_or(0.0),
            seed: self.seed.unwrap_or(0),
        }
    }
}

/// The seconds frame `frame` (1 without one) stands for at `fps` frames a second (24 without
/// one): `(frame - 1) / fps`; `fps` must be above 0 and frames count from 1.
pub fn frame_time(fps: Option<f64>, frame: Option<i64>) -> std::result::Result<f64, String> {
    let fps = fps.unwrap_or(24.0);
    if !(fps.is_finite() && fps > 0.0) {
        return Err(format!("fps = {fps}: expected frames per second above 0"));
    }
    let frame = frame.unwrap_or(1);
    if frame < 1 {
        return Err(format!(
            "frame {frame}: an animated table's frames count from 1 (frame 1 is time 0)"
        ));
    }
    Ok((frame - 1) as f64 / fps)
}

/// An animation clip as a scene names it: `animation = "Walk"` or `animation = 0`.
#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
pub enum ClipKey {
    Index(usize),
    Name(String),
}

/// A glTF base posed per frame: `animation` (a clip's name or index), `fps` (default 24) and
/// `loop` (default false: past the clip's end its last pose holds). Frame F (`--frame`, 1
/// without one) is at `(F - 1) / fps` seconds.
pub struct Motion<'a> {
    pub animation: &'a Option<ClipKey>,
    pub fps: Option<f64>,
    pub looping: Option<bool>,
    /// Whether something else on the table runs on the frame's time (a wind), so that `fps`
    /// has a use without an animation.
    pub timed: bool,
}

/// `motion()` of the tables that pose a glTF file (their `animation`, `fps` and `loop`), and
/// whether something else on the table runs on the frame's time.
macro_rules! motion_of {
    ($($table:ty => $timed:expr),* $(,)?) => {$(
        impl $table {
            pub fn motion(&self) -> Motion<'_> {
                let timed: fn(&$table) -> bool = $timed;
                Motion {
                    animation: &self.animation,
                    fps: self.fps,
                    looping: self.looping,
                    timed: timed(self),
                }
            }
        }
    )*};
}

motion_of! {
    CameraDesc => |_| false,
    LightDesc => |_| false,
    MeshDesc => |_| false,
    TexelDesc => |t| t.wind.is_some(),
}

impl Motion<'_> {
    /// The pose at `frame` (1 without one); `None` without an animation. `fps` must be a
    /// positive number, frames count from 1, and `fps` and `loop` need `animation`.
    pub fn pose(&self, frame: Option<i64>) -> std::result::Result<Option<Pose>, String> {
        let Some(animation) = self.animation else {
            if (self.fps.is_some() && !self.timed) || self.looping.is_some() {
                return Err("`fps` and `loop` pose an animation: name it with `animation`".into());
            }
            return Ok(None);
        };
        Ok(Some(Pose {
            clip: Some(match animation {
                ClipKey::Index(i) => ClipRef::Index(*i),
                ClipKey::Name(n) => ClipRef::parse(n),
            }),
            time: frame_time(self.fps, frame)?,
            past_end: if self.looping.unwrap_or(false) {
                PastEnd::Wrap
            } else {
                PastEnd::Hold
            },
        }))
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TexelDesc {
    /// A patch set from `vtex map`.
    pub patches: Option<String>,
    /// Or: a base mesh, mapped on the fly with `height` and `tiles`...
    pub mesh: Option<String>,
    /// ... carrying this `.vtex` ...
    pub texel: Option<String>,
    /// ... or a sample mesh baked on the fly at `resolution`, with `cyclic` and `bounds`.
    pub sample: Option<String>,
    pub resolution: Option<u32>,
    pub cyclic: Option<bool>,
    pub solid: Option<bool>,
    /// `coverage` (default) or `area`, as `vtex voxelize --density`.
    pub density: Option<String>,
    pub bounds: Option<[f64; 6]>,
    pub height: Option<f64>,
    pub tiles: Option<[f64; 2]>,
    pub jitter: Option<f64>,
    pub comb: Option<[f64; 3]>,
    pub height_var: Option<f64>,
    pub seed: Option<u64>,
    /// With `mesh`: only the faces of this material, and of this glTF node or OBJ object,
    /// carry the texel; the mesh's faces no such table claims render opaque.
    pub material: Option<String>,
    pub node: Option<String>,
    /// `"base"`: the texel's albedo times the base's colour under each point (`"none"`, the
    /// default: the texel's own).
    pub tint: Option<String>,
    /// The shells leaning in a travelling wind, per frame (`map::wind`; time as `Motion`'s).
    pub wind: Option<WindDesc>,
    /// With `mesh`: the base posed per frame (`Motion`).
    pub animation: Option<ClipKey>,
    pub fps: Option<f64>,
    #[serde(rename = "loop")]
    pub looping: Option<bool>,
    /// `"uv"` (default): `tiles` per unit of the mesh's UVs; `"patch"`: whole tiles per patch.
    pub placement: Option<crate::map::Placement>,
    /// Render the base surface under the shells as opaque geometry (default true).
    pub base: Option<bool>,
    pub base_color: Option<[f64; 3]>,
}

#[cfg(test)]
mod tests {
    use super::*;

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
