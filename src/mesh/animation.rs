//! glTF animation sampled at a time: every node's local transform and morph weights under one
//! clip (`node_pose`), which `gltf_import` places meshes with, skinning and morphing their
//! vertices. Channels drive a node's translation, rotation and scale and its morph weights,
//! with `STEP`, `LINEAR` (rotations by quaternion slerp along the shorter arc) and `CUBICSPLINE`
//! (Hermite, glTF 2.0 specification appendix C; rotations normalised after) interpolation.
//! Before a channel's first key it holds the first value, after its last the last.
//!
//! A clip's time runs from 0 to its end (the latest key of its channels); past the end a
//! looping clip wraps, a held one keeps its last pose. Every accessor is checked (kind, bounds,
//! finiteness, increasing key times) before it is read, and read here byte by byte rather than
//! through the gltf crate's readers.

use super::accessor::read_accessor;
use crate::error::{Error, Result};
use glam::{DMat4, DQuat, DVec3};
use gltf::animation::{Interpolation, Property};
use std::path::Path;

/// A clip as the user names it: by its name in the file, or by its index.
#[derive(Debug, Clone, PartialEq)]
pub enum ClipRef {
    Name(String),
    Index(usize),
}

impl ClipRef {
    /// A number is an index, anything else a name.
    pub fn parse(s: &str) -> ClipRef {
        match s.parse::<usize>() {
            Ok(i) => ClipRef::Index(i),
            Err(_) => ClipRef::Name(s.to_string()),
        }
    }
}

/// The pose to place a glTF file's meshes in: a clip (or none: the file's rest pose, skins and
/// default morph weights applied) at `time` seconds, and what a time past the clip's end means.
#[derive(Debug, Clone, PartialEq)]
pub struct Pose {
    pub clip: Option<ClipRef>,
    pub time: f64,
    pub past_end: PastEnd,
}

/// What a time past a clip's end gives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PastEnd {
    /// An error: the time was asked for, and the clip does not reach it (`vtex map --time`).
    Refuse,
    /// The clip loops: the time wraps (`loop = true`, `--loop`).
    Wrap,
    /// The clip's last pose (a scene's frames past a clip that does not loop).
    Hold,
}

impl Pose {
    /// The rest pose: no clip.
    pub fn rest() -> Pose {
        Pose {
            clip: None,
            time: 0.0,
            past_end: PastEnd::Refuse,
        }
    }
}

/// A clip of the file: its index, name and end time in seconds.
#[derive(Debug, Clone, PartialEq)]
pub struct Clip {
    pub index: usize,
    pub name: String,
    pub end: f64,
}

/// Every node's local matrix and, where its mesh has morph targets, weights, at one pose.
pub(super) struct NodePose {
    pub local: Vec<DMat4>,
    pub weights: Vec<Vec<f64>>,
}

/// One channel's keys, read and checked: times, and `width` values per key (three times as
/// many for `CUBICSPLINE`: in-tangent, value, out-tangent).
struct Keys {
    times: Vec<f64>,
    values: Vec<f64>,
    width: usize,
    interpolation: Interpolation,
}

impl Keys {
    /// The value at `t` (`width` components).
    fn at(&self, t: f64, rotation: bool) -> Vec<f64> {
        let w = self.width;
        let cubic = self.interpolation == Interpolation::CubicSpline;
        let value = |k: usize| {
            let at = if cubic { (3 * k + 1) * w } else { k * w };
            &self.values[at..at + w]
        };
        let n = self.times.len();
        let last = n - 1;
        if t <= self.times[0] || n == 1 {
            return value(0).to_vec();
        }
        if t >= self.times[last] {
            return value(last).to_vec();
        }
        // The key interval holding t: times[k] <= t < times[k + 1].
        let k = self.times.partition_point(|&x| x <= t) - 1;
        let (t0, t1) = (self.times[k], self.times[k + 1]);
        let dt = t1 - t0;
        let u = if dt > 0.0 { (t - t0) / dt } else { 0.0 };
        let out = match self.interpolation {
            Interpolation::Step => value(k).to_vec(),
            Interpolation::Linear if rotation => {
                let q = |v: &[f64]| DQuat::from_xyzw(v[0], v[1], v[2], v[3]).normalize();
                let r = slerp(q(value(k)), q(value(k + 1)), u);
                return vec![r.x, r.y, r.z, r.w];
            }
            Interpolation::Linear => value(k)
                .iter()
                .zip(value(k + 1))
                .map(|(a, b)| a + (b - a) * u)
                .collect(),
            Interpolation::CubicSpline => {
                // p(u) = (2u^3 - 3u^2 + 1) v_k + (u^3 - 2u^2 + u) dt b_k
                //      + (-2u^3 + 3u^2) v_k+1 + (u^3 - u^2) dt a_k+1
                let (u2, u3) = (u * u, u * u * u);
                let out_tangent = &self.values[(3 * k + 2) * w..(3 * k + 3) * w];
                let in_tangent = &self.values[(3 * (k + 1)) * w..(3 * (k + 1) + 1) * w];
                (0..w)
                    .map(|c| {
                        (2.0 * u3 - 3.0 * u2 + 1.0) * value(k)[c]
                            + (u3 - 2.0 * u2 + u) * dt * out_tangent[c]
                            + (-2.0 * u3 + 3.0 * u2) * value(k + 1)[c]
                            + (u3 - u2) * dt * in_tangent[c]
                    })
                    .collect()
            }
        };
        if rotation {
            let r = DQuat::from_xyzw(out[0], out[1], out[2], out[3]).normalize();
            return vec![r.x, r.y, r.z, r.w];
        }
        out
    }
}

/// Spherical linear interpolation along the shorter arc, exact at every angle (glam's `slerp`
/// turns to a normalised lerp for close rotations, off by up to 1e-5 there):
/// `sin((1 - u) a) / sin a q0 + sin(u a) / sin a q1`, `cos a = |q0 . q1|`.
fn slerp(q0: DQuat, q1: DQuat, u: f64) -> DQuat {
    let mut dot = q0.dot(q1);
    let q1 = if dot < 0.0 {
        dot = -dot;
        -q1
    } else {
        q1
    };
    let angle = dot.min(1.0).acos();
    let s = angle.sin();
    if s < 1e-12 {
        return q0;
    }
    let (w0, w1) = (((1.0 - u) * angle).sin() / s, (u * angle).sin() / s);
    (q0 * w0 + q1 * w1).normalize()
}

/// The clips of a document, with their end times (their channels' keys read and checked).
pub(super) fn clips(path: &Path, doc: &gltf::Document, buffers: &[Vec<u8>]) -> Result<Vec<Clip>> {
    doc.animations()
        .map(|a| {
            let mut end: f64 = 0.0;
            for c in a.channels() {
                let keys = read_keys(path, &c, buffers)?;
                end = end.max(*keys.times.last().unwrap_or(&0.0));
            }
            Ok(Clip {
                index: a.index(),
                name: a.name().unwrap_or("").to_string(),
                end,
            })
        })
        .collect()
}

/// The clip `r` names, or an error that lists the file's clips.
pub(super) fn find_clip<'a>(path: &Path, clips: &'a [Clip], r: &ClipRef) -> Result<&'a Clip> {
    let found = match r {
        ClipRef::Index(i) => clips.get(*i),
        ClipRef::Name(n) => clips.iter().find(|c| &c.name == n),
    };
    found.ok_or_else(|| {
        let list: Vec<String> = clips
            .iter()
            .map(|c| match c.name.as_str() {
                "" => format!("{} (unnamed)", c.index),
                name => format!("{} {}", c.index, crate::text::shown_str(name)),
            })
            .collect();
        let wanted = match r {
            ClipRef::Index(i) => format!("animation {i}"),
            ClipRef::Name(n) => format!("animation {}", crate::text::shown_str(n)),
        };
        Error::input(
            path,
            None,
            if list.is_empty() {
                format!("{wanted}: the file has no animations")
            } else {
                format!("{wanted} does not exist; the file has {}", list.join(", "))
            },
        )
    })
}

/// The clip time `pose` stands for in `clip`: wrapped or held past its end; a negative time, or
/// a time past the end of a clip that does not loop, is refused.
pub fn clip_time(path: &Path, clip: &Clip, pose: &Pose) -> Result<f64> {
    let t = pose.time;
    if !t.is_finite() || t < 0.0 {
        return Err(Error::input(
            path,
            Some(&format!("animation {}", clip.index)),
            format!("time {t} is not a time from 0 on"),
        ));
    }
    if t <= clip.end {
        return Ok(t);
    }
    match pose.past_end {
        PastEnd::Wrap if clip.end > 0.0 => return Ok(t.rem_euclid(clip.end)),
        PastEnd::Wrap => return Ok(0.0),
        PastEnd::Hold => return Ok(clip.end),
        PastEnd::Refuse => {}
    }
    Err(Error::input(
        path,
        Some(&format!("animation {}", clip.index)),
        format!(
            "time {t} s is past the end of the clip ({} s) and it does not loop (loop = true wraps it)",
            clip.end
        ),
    ))
}

/// Every node's local matrix and morph weights at `pose`. Nodes no channel drives keep their
/// own matrix (exactly as the static import reads it); driven ones are `T * R * S` from their
/// own values with the driven ones replaced, stored as f32 and composed as the static import
/// composes a node's TRS: so a pose is exactly the file with those values written in.
pub(super) fn node_pose(
    path: &Path,
    doc: &gltf::Document,
    buffers: &[Vec<u8>],
    pose: &Pose,
) -> Result<NodePose> {
    let nodes = doc.nodes().len();
    let mut trs: Vec<Option<(DVec3, DQuat, DVec3)>> = vec![None; nodes];
    let mut weights: Vec<Vec<f64>> = doc
        .nodes()
        .map(|n| {
            let given = n.weights().or_else(|| n.mesh().and_then(|m| m.weights()));
            let targets = n
                .mesh()
                .and_then(|m| m.primitives().map(|p| p.morph_targets().len()).max())
                .unwrap_or(0);
            (0..targets)
                .map(|k| given.and_then(|w| w.get(k)).map_or(0.0, |&x| f64::from(x)))
                .collect()
        })
        .collect();
    if let Some(r) = &pose.clip {
        let clips = clips(path, doc, buffers)?;
        let clip = find_clip(path, &clips, r)?;
        let t = clip_time(path, clip, pose)?;
        let animation = doc
            .animations()
            .nth(clip.index)
            .expect("find_clip returns a clip of the document");
        for c in animation.channels() {
            let node = c.target().node();
            let keys = read_keys(path, &c, buffers)?;
            let (tr, ro, sc) = trs[node.index()].unwrap_or_else(|| {
                let (t, r, s) = node.transform().decomposed();
                (
                    DVec3::from_array(t.map(f64::from)),
                    DQuat::from_array(r.map(f64::from)),
                    DVec3::from_array(s.map(f64::from)),
                )
            });
            match c.target().property() {
                Property::Translation => {
                    let v = keys.at(t, false);
                    trs[node.index()] = Some((DVec3::new(v[0], v[1], v[2]), ro, sc));
                }
                Property::Rotation => {
                    let v = keys.at(t, true);
                    trs[node.index()] = Some((tr, DQuat::from_xyzw(v[0], v[1], v[2], v[3]), sc));
                }
                Property::Scale => {
                    let v = keys.at(t, false);
                    trs[node.index()] = Some((tr, ro, DVec3::new(v[0], v[1], v[2])));
                }
                Property::MorphTargetWeights => weights[node.index()] = keys.at(t, false),
            }
        }
    }
    let local = doc
        .nodes()
        .map(|n| {
            let transform = match trs[n.index()] {
                Some((t, r, s)) => gltf::scene::Transform::Decomposed {
                    translation: t.as_vec3().to_array(),
                    rotation: r.as_quat().to_array(),
                    scale: s.as_vec3().to_array(),
                },
                None => n.transform(),
            };
            DMat4::from_cols_array_2d(&transform.matrix().map(|c| c.map(f64::from)))
        })
        .collect();
    Ok(NodePose { local, weights })
}

/// A channel's keys, checked: `SCALAR` `FLOAT` times, finite and increasing; values of the
/// width its property needs (3, 4, or the target mesh's morph target count), as many as the
/// keys (three times as many for `CUBICSPLINE`), finite.
fn read_keys(path: &Path, c: &gltf::animation::Channel, buffers: &[Vec<u8>]) -> Result<Keys> {
    use gltf::accessor::{DataType as T, Dimensions as D};
    let place = format!("animation {} channel {}", c.animation().index(), c.index());
    let bad = |why: String| Error::input(path, Some(&place), why);
    let sampler = c.sampler();
    let (input, output) = (sampler.input(), sampler.output());
    if input.dimensions() != D::Scalar || input.data_type() != T::F32 {
        return Err(bad(format!(
            "key times (accessor {}) are {:?} of {:?}; they must be SCALAR of FLOAT",
            input.index(),
            input.dimensions(),
            input.data_type()
        )));
    }
    let times = read_accessor(path, &place, &input, buffers)?;
    if let Some(k) = (1..times.len()).find(|&k| times[k] <= times[k - 1]) {
        return Err(bad(format!(
            "key times must increase: key {k} is at {} after {}",
            times[k],
            times[k - 1]
        )));
    }
    let property = c.target().property();
    let node = c.target().node();
    let (dims, width) = match property {
        Property::Translation | Property::Scale => (D::Vec3, 3),
        Property::Rotation => (D::Vec4, 4),
        Property::MorphTargetWeights => {
            let targets = node
                .mesh()
                .and_then(|m| m.primitives().map(|p| p.morph_targets().len()).max())
                .unwrap_or(0);
            if targets == 0 {
                return Err(bad(format!(
                    "drives the morph weights of node {}, whose mesh has no morph targets",
                    node.index()
                )));
            }
            (D::Scalar, targets)
        }
    };
    let float_or_normalized = output.data_type() == T::F32
        || (output.normalized()
            && property != Property::Translation
            && property != Property::Scale);
    if output.dimensions() != dims || !float_or_normalized {
        return Err(bad(format!(
            "values (accessor {}) are {:?} of {:?}; {:?} needs {dims:?} of FLOAT{}",
            output.index(),
            output.dimensions(),
            output.data_type(),
            property,
            if matches!(property, Property::Translation | Property::Scale) {
                ""
            } else {
                " or a normalized integer"
            }
        )));
    }
    let values = read_accessor(path, &place, &output, buffers)?;
    let interpolation = sampler.interpolation();
    let per_key = if interpolation == Interpolation::CubicSpline {
        3
    } else {
        1
    };
    if values.len() != times.len() * per_key * width {
        return Err(bad(format!(
            "{} key times need {} values of {width} components ({:?}); accessor {} has {}",
            times.len(),
            times.len() * per_key,
            interpolation,
            output.index(),
            values.len() / width.max(1)
        )));
    }
    Ok(Keys {
        times,
        values,
        width,
        interpolation,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn keys(times: &[f64], values: &[f64], width: usize, interpolation: Interpolation) -> Keys {
        Keys {
            times: times.to_vec(),
            values: values.to_vec(),
            width,
            interpolation,
        }
    }

    #[test]
    fn linear_and_step_keys_interpolate_and_hold_outside() {
        let k = keys(
            &[1.0, 3.0],
            &[0.0, 10.0, 4.0, 20.0],
            2,
            Interpolation::Linear,
        );
        assert_eq!(k.at(0.0, false), vec![0.0, 10.0]);
        assert_eq!(k.at(2.0, false), vec![2.0, 15.0]);
        assert_eq!(k.at(5.0, false), vec![4.0, 20.0]);
        let s = keys(&[1.0, 3.0], &[0.0, 10.0, 4.0, 20.0], 2, Interpolation::Step);
        assert_eq!(s.at(2.9, false), vec![0.0, 10.0]);
        assert_eq!(s.at(3.0, false), vec![4.0, 20.0]);
    }

    /// Slerp between two rotations about z keeps the axis and splits the angle.
    #[test]
    fn rotations_slerp_along_the_shorter_arc() {
        let a = DQuat::from_rotation_z(0.2);
        let b = DQuat::from_rotation_z(1.4);
        // The second key stored negated: the same rotation, the other hemisphere.
        let k = keys(
            &[0.0, 1.0],
            &[a.x, a.y, a.z, a.w, -b.x, -b.y, -b.z, -b.w],
            4,
            Interpolation::Linear,
        );
        let v = k.at(0.25, true);
        let got = DQuat::from_xyzw(v[0], v[1], v[2], v[3]);
        let want = DQuat::from_rotation_z(0.2 + 0.25 * 1.2);
        assert!(got.dot(want).abs() > 1.0 - 1e-12, "{got:?} vs {want:?}");
    }

    /// A cubic spline through keys whose tangents are a cubic's own derivatives reproduces the
    /// cubic between them.
    #[test]
    fn cubic_splines_reproduce_a_cubic_from_its_derivatives() {
        let f = |t: f64| 0.5 * t * t * t - t * t + 3.0;
        let df = |t: f64| 1.5 * t * t - 2.0 * t;
        let times = [0.0, 0.7, 2.0];
        let values: Vec<f64> = times.iter().flat_map(|&t| [df(t), f(t), df(t)]).collect();
        let k = keys(&times, &values, 1, Interpolation::CubicSpline);
        for t in [0.1, 0.35, 0.69, 0.71, 1.3, 1.99] {
            assert!((k.at(t, false)[0] - f(t)).abs() < 1e-12, "t {t}");
        }
        assert_eq!(k.at(-1.0, false), vec![f(0.0)]);
        assert_eq!(k.at(9.0, false), vec![f(2.0)]);
    }

    #[test]
    fn clip_time_wraps_holds_or_refuses() {
        let clip = Clip {
            index: 0,
            name: "Walk".into(),
            end: 2.0,
        };
        let p = Path::new("a.glb");
        let at = |time: f64, past_end: PastEnd| {
            clip_time(
                p,
                &clip,
                &Pose {
                    clip: Some(ClipRef::Index(0)),
                    time,
                    past_end,
                },
            )
        };
        assert_eq!(at(1.5, PastEnd::Refuse).unwrap(), 1.5);
        assert_eq!(at(2.0, PastEnd::Refuse).unwrap(), 2.0);
        assert!((at(5.5, PastEnd::Wrap).unwrap() - 1.5).abs() < 1e-12);
        assert_eq!(at(5.5, PastEnd::Hold).unwrap(), 2.0);
        let e = at(2.5, PastEnd::Refuse).unwrap_err().to_string();
        assert!(e.contains("past the end"), "{e}");
        assert!(at(-0.1, PastEnd::Wrap).is_err());
    }
}
