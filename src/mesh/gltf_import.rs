//! glTF 2.0 import (`.gltf` with external or base64 buffers, `.glb`) through the gltf crate.
//!
//! Geometry only: `Gltf::from_slice` plus `import_buffers`, never `gltf::import`, which decodes
//! every image and fails the whole load on one it cannot read. The default scene (or the first,
//! or every root node when the file has no scene) is walked with each node's TRS or matrix; a mesh
//! used by several nodes is placed once per node. Negative-determinant transforms flip the winding.
//! Every accessor is bounds-checked here before the gltf crate reads it, because its readers
//! index slices with unchecked arithmetic on counts from the file.

use super::accessor::{check_accessor, read_accessor};
use super::animation::{self, Pose};
use super::texture::{self, Image, Texture, Wrap};
use super::{AlphaMode, Corner, Material, Mesh, NONE};
use crate::error::{Error, Result};
use glam::{DMat3, DMat4, DVec3, Vec2};
use gltf::mesh::Mode;
use std::path::{Path, PathBuf};

/// At most this many triangles and node instances may be placed from one glTF file: a file
/// that lists the same child many times over expands exponentially, so the count is taken over
/// the node graph (memoised per node) before anything is placed.
pub const MAX_PLACED_TRIANGLES: u64 = 20_000_000;
pub const MAX_PLACED_NODES: u64 = 1_000_000;

/// Parse the glTF or GLB `bytes` of `path` (its buffers resolve from `path`'s folder). With
/// a `pose`, nodes take their animated transforms, skinned meshes are skinned and morph targets
/// applied (`animation`); without, every node keeps its own transform and skins and morph
/// targets are left out (the bind pose as the file stores it).
pub(super) fn parse(
    path: &Path,
    bytes: &[u8],
    files: &mut Vec<PathBuf>,
    pose: Option<&Pose>,
) -> Result<Mesh> {
    let gltf = document(path, bytes)?;
    let base = path.parent().unwrap_or(Path::new("."));
    let buffers = load_buffers(path, base, &gltf, files)?;
    let posed = match pose {
        Some(p) => Some(animation::node_pose(path, &gltf.document, &buffers, p)?),
        None => None,
    };
    let locals = posed.as_ref().map(|p| &p.local[..]);
    // Every node's world matrix, for the joints of skins.
    let mut worlds = vec![DMat4::IDENTITY; gltf.document.nodes().len()];
    if posed.is_some() {
        walk(path, &gltf.document, locals, |node, world| {
            worlds[node.index()] = *world;
            Ok(())
        })?;
    }

    let mut mesh = Mesh::new();
    let mut decoded: Vec<Option<u32>> = vec![None; gltf.document.images().len()];
    for m in gltf.document.materials() {
        let pbr = m.pbr_metallic_roughness();
        let c = pbr.base_color_factor();
        let color_texture = match pbr.base_color_texture() {
            Some(info) => Some(texture_of(
                path,
                base,
                &info,
                &buffers,
                &mut mesh,
                &mut decoded,
                files,
            )?),
            None => None,
        };
        mesh.materials.push(Material {
            name: m.name().unwrap_or("").to_string(),
            color: [c[0], c[1], c[2]],
            alpha: c[3],
            alpha_mode: match m.alpha_mode() {
                gltf::material::AlphaMode::Opaque => AlphaMode::Opaque,
                gltf::material::AlphaMode::Mask => AlphaMode::Mask(m.alpha_cutoff().unwrap_or(0.5)),
                gltf::material::AlphaMode::Blend => AlphaMode::Blend,
            },
            color_texture,
            alpha_texture: None,
        });
    }

    let mut skipped = 0usize;
    walk(path, &gltf.document, locals, |node, world| {
        if let Some(m) = node.mesh() {
            mesh.groups.push(node.name().unwrap_or("").to_string());
            let deform = match &posed {
                Some(p) => Some(Deform {
                    weights: &p.weights[node.index()],
                    joints: match node.skin() {
                        Some(skin) => Some(joint_matrices(path, &skin, &worlds, &buffers)?),
                        None => None,
                    },
                }),
                None => None,
            };
            for prim in m.primitives() {
                let place = format!("mesh {} primitive {}", m.index(), prim.index());
                skipped += add_primitive(
                    path,
                    &place,
                    &mut mesh,
                    &prim,
                    &buffers,
                    world,
                    deform.as_ref(),
                )?;
            }
        }
        Ok(())
    })?;
    if skipped > 0 {
        mesh.warnings.push(format!(
            "{}: skipped {skipped} point or line primitive(s)",
            path.display()
        ));
    }
    Ok(mesh)
}

/// The glTF or GLB `bytes` of `path` parsed and validated: the indices the gltf crate reads
/// unchecked (attribute accessors, node cameras and lights) are checked first, because its
/// validation and its accessors index lists with them unchecked (a panic on a bad file).
pub(super) fn document(path: &Path, bytes: &[u8]) -> Result<gltf::Gltf> {
    check_glb_header(path, bytes)?;
    let raw = gltf::Gltf::from_slice_without_validation(bytes)
        .map_err(|e| Error::input(path, None, format!("not a valid glTF file: {e}")))?;
    let blob = raw.blob;
    let json = raw.document.into_json();
    check_indices(path, &json)?;
    let document = gltf::Document::from_json(json)
        .map_err(|e| Error::input(path, None, format!("not a valid glTF file: {e}")))?;
    Ok(gltf::Gltf { document, blob })
}

/// Visit every node the scene places, depth first in file order, with its world matrix: the
/// default scene's nodes (or the first scene's, or every root node when the file has no
/// scene). The placed count is bounded first (`check_expansion`); a hierarchy deeper than 256
/// levels (a cycle) is refused.
pub(super) fn walk(
    path: &Path,
    doc: &gltf::Document,
    locals: Option<&[DMat4]>,
    mut visit: impl FnMut(&gltf::Node, &DMat4) -> Result<()>,
) -> Result<()> {
    let roots: Vec<gltf::Node> = match doc.default_scene().or_else(|| doc.scenes().next()) {
        Some(scene) => scene.nodes().collect(),
        None => {
            let mut is_child = vec![false; doc.nodes().len()];
            for n in doc.nodes() {
                for c in n.children() {
                    is_child[c.index()] = true;
                }
            }
            doc.nodes().filter(|n| !is_child[n.index()]).collect()
        }
    };
    check_expansion(path, doc, &roots)?;
    // Depth-first walk with an explicit stack; the depth guard refuses cyclic hierarchies.
    let mut stack: Vec<(gltf::Node, DMat4, usize)> = roots
        .into_iter()
        .rev()
        .map(|n| (n, DMat4::IDENTITY, 0))
        .collect();
    while let Some((node, parent, depth)) = stack.pop() {
        if depth > 256 {
            return Err(Error::input(
                path,
                Some(&format!("node {}", node.index())),
                "node hierarchy deeper than 256 levels (a cycle?)",
            ));
        }
        let local = match locals {
            Some(l) => l[node.index()],
            None => DMat4::from_cols_array_2d(&node.transform().matrix().map(|c| c.map(f64::from))),
        };
        let world = parent * local;
        visit(&node, &world)?;
        for child in node.children().collect::<Vec<_>>().into_iter().rev() {
            stack.push((child, world, depth + 1));
        }
    }
    Ok(())
}

/// The base colour texture of a material: its image decoded once (by `png` or `zune-jpeg`, from
/// bytes read here: a buffer view, a `data:` URI or a file inside the asset folder), its
/// sampler's wrap modes and its `KHR_texture_transform`.
fn texture_of(
    path: &Path,
    base: &Path,
    info: &gltf::texture::Info,
    buffers: &[Vec<u8>],
    mesh: &mut Mesh,
    decoded: &mut [Option<u32>],
    files: &mut Vec<PathBuf>,
) -> Result<Texture> {
    let tex = info.texture();
    let image = tex.source();
    let place = format!("image {}", image.index());
    let index = match decoded[image.index()] {
        Some(i) => i,
        None => {
            let bad = |why: String| Error::input(path, Some(&place), why);
            let bytes: Vec<u8> = match image.source() {
                gltf::image::Source::View { view, .. } => {
                    let data = &buffers[view.buffer().index()];
                    let (start, len) = (view.offset(), view.length());
                    data.get(start..start.saturating_add(len))
                        .ok_or_else(|| {
                            bad(format!(
                                "its buffer view {} runs past the buffer's {} bytes",
                                view.index(),
                                data.len()
                            ))
                        })?
                        .to_vec()
                }
                gltf::image::Source::Uri { uri, .. } => load_uri(path, &place, base, uri, files)?,
            };
            let spent = mesh.images.iter().map(Image::bytes).sum();
            let decoded_image = Image::decode(path, Some(&place), &bytes, spent)?;
            mesh.images.push(decoded_image);
            let i = (mesh.images.len() - 1) as u32;
            decoded[image.index()] = Some(i);
            i
        }
    };
    let wrap = |w: gltf::texture::WrappingMode| match w {
        gltf::texture::WrappingMode::Repeat => Wrap::Repeat,
        gltf::texture::WrappingMode::ClampToEdge => Wrap::Clamp,
        gltf::texture::WrappingMode::MirroredRepeat => Wrap::Mirror,
    };
    let sampler = tex.sampler();
    let mut t = Texture::of(index);
    t.wrap = [wrap(sampler.wrap_s()), wrap(sampler.wrap_t())];
    if let Some(tt) = info.texture_transform() {
        t.transform = texture::transform_from(tt.offset(), tt.rotation(), tt.scale());
    }
    Ok(t)
}

/// The UV set a material's base colour texture reads (`texCoord`, or the transform's override).
fn uv_set(material: &gltf::Material) -> u32 {
    match material.pbr_metallic_roughness().base_color_texture() {
        Some(info) => info
            .texture_transform()
            .and_then(|t| t.tex_coord())
            .unwrap_or(info.tex_coord()),
        None => 0,
    }
}

/// A GLB's declared length must cover its 12-byte header (the gltf crate subtracts unchecked).
fn check_glb_header(path: &Path, bytes: &[u8]) -> Result<()> {
    if bytes.starts_with(b"glTF") {
        if bytes.len() < 12 {
            return Err(Error::input(
                path,
                Some("offset 0x0"),
                "GLB header truncated: expected 12 bytes",
            ));
        }
        let length = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize;
        if length < 12 || length > bytes.len() {
            return Err(Error::input(
                path,
                Some("offset 0x8"),
                format!(
                    "GLB declares length {length}; the file has {} bytes",
                    bytes.len()
                ),
            ));
        }
    }
    Ok(())
}

/// What an attribute or index accessor may hold (glTF 2.0, 3.7.2.1 and 3.7.2.2): the gltf crate
/// reads any other kind by panicking, so `check_kind` refuses it first.
enum Kind {
    Positions,
    Normals,
    TexCoords,
    Colors,
    Indices,
}

/// Refuse an accessor whose type and component type are not ones `kind` allows.
fn check_kind(path: &Path, place: &str, kind: Kind, a: &gltf::Accessor) -> Result<()> {
    use gltf::accessor::{DataType as T, Dimensions as D};
    let (name, ok, allowed) = match kind {
        Kind::Positions => (
            "POSITION",
            a.dimensions() == D::Vec3 && a.data_type() == T::F32,
            "VEC3 of FLOAT",
        ),
        Kind::Normals => (
            "NORMAL",
            a.dimensions() == D::Vec3 && a.data_type() == T::F32,
            "VEC3 of FLOAT",
        ),
        Kind::TexCoords => (
            "TEXCOORD",
            a.dimensions() == D::Vec2 && matches!(a.data_type(), T::F32 | T::U8 | T::U16),
            "VEC2 of FLOAT, UNSIGNED_BYTE or UNSIGNED_SHORT",
        ),
        Kind::Colors => (
            "COLOR_0",
            matches!(a.dimensions(), D::Vec3 | D::Vec4)
                && matches!(a.data_type(), T::F32 | T::U8 | T::U16),
            "VEC3 or VEC4 of FLOAT, UNSIGNED_BYTE or UNSIGNED_SHORT",
        ),
        Kind::Indices => (
            "indices",
            a.dimensions() == D::Scalar && matches!(a.data_type(), T::U8 | T::U16 | T::U32),
            "SCALAR of UNSIGNED_BYTE, UNSIGNED_SHORT or UNSIGNED_INT",
        ),
    };
    if ok {
        return Ok(());
    }
    Err(Error::input(
        path,
        Some(&format!("{place}, accessor {}", a.index())),
        format!(
            "{name} accessor is {:?} of {:?}; it must be {allowed}",
            a.dimensions(),
            a.data_type()
        ),
    ))
}

/// How a posed node deforms its mesh: its morph weights, and for a skinned node its joint
/// matrices (each joint's world matrix times its inverse bind matrix).
struct Deform<'a> {
    weights: &'a [f64],
    joints: Option<Vec<DMat4>>,
}

/// The joint matrices of `skin` under the nodes' world matrices `worlds`: `world(joint) *
/// inverse_bind` (glTF 2.0 section 3.7.3; identity where the skin gives no inverse binds).
fn joint_matrices(
    path: &Path,
    skin: &gltf::Skin,
    worlds: &[DMat4],
    buffers: &[Vec<u8>],
) -> Result<Vec<DMat4>> {
    use gltf::accessor::{DataType as T, Dimensions as D};
    let place = format!("skin {}", skin.index());
    let joints: Vec<usize> = skin.joints().map(|n| n.index()).collect();
    let inverse = match skin.inverse_bind_matrices() {
        Some(a) => {
            if a.dimensions() != D::Mat4 || a.data_type() != T::F32 {
                return Err(Error::input(
                    path,
                    Some(&format!("{place}, accessor {}", a.index())),
                    format!(
                        "inverse bind matrices are {:?} of {:?}; they must be MAT4 of FLOAT",
                        a.dimensions(),
                        a.data_type()
                    ),
                ));
            }
            let v = read_accessor(path, &place, &a, buffers)?;
            if v.len() != 16 * joints.len() {
                return Err(Error::input(
                    path,
                    Some(&place),
                    format!(
                        "{} joints need {} inverse bind matrices; accessor {} has {}",
                        joints.len(),
                        joints.len(),
                        a.index(),
                        v.len() / 16
                    ),
                ));
            }
            v.chunks_exact(16).map(DMat4::from_cols_slice).collect()
        }
        None => vec![DMat4::IDENTITY; joints.len()],
    };
    Ok(joints
        .iter()
        .zip(inverse)
        .map(|(&j, ibm)| worlds[j] * ibm)
        .collect())
}

/// Append one primitive in world space; returns 1 if it was skipped (points or lines). A
/// `deform` adds the morph targets' deltas by their weights, then for a skinned node places
/// each vertex by its joints' blended matrix instead of the node's world matrix (which glTF
/// ignores for skinned meshes).
fn add_primitive(
    path: &Path,
    place: &str,
    mesh: &mut Mesh,
    prim: &gltf::Primitive,
    buffers: &[Vec<u8>],
    world: &DMat4,
    deform: Option<&Deform>,
) -> Result<usize> {
    let mode = prim.mode();
    if !matches!(
        mode,
        Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan
    ) {
        return Ok(1);
    }
    let bad = |why: &str| Error::input(path, Some(place), why);
    let Attributes {
        positions,
        normals,
        uvs,
        colors,
        indices,
    } = read_attributes(path, place, prim, buffers)?;
    // Place the vertices; normals go through the inverse transpose.
    let linear = DMat3::from_mat4(*world);
    let normal_m = linear.inverse().transpose();
    let mut flip = vec![linear.determinant() < 0.0];
    let (mut placed, mut turned): (Vec<DVec3>, Option<Vec<DVec3>>) = (
        positions
            .iter()
            .map(|p| world.transform_point3(DVec3::from_array(p.map(f64::from))))
            .collect(),
        normals.as_ref().map(|ns| {
            ns.iter()
                .map(|n| normal_m * DVec3::from_array(n.map(f64::from)))
                .collect()
        }),
    );
    if let Some(d) = deform {
        (placed, turned, flip) =
            deformed(path, place, prim, buffers, world, d, &positions, &normals)?;
    }
    let pos_base = mesh.positions.len() as u32;
    let nrm_base = mesh.normals.len() as u32;
    let uv_base = mesh.uvs.len() as u32;
    let color_base = mesh.colors.len() as u32;
    if let Some(cs) = &colors {
        if let Some(i) = cs.iter().position(|c| !c.iter().all(|x| x.is_finite())) {
            return Err(bad(&format!("COLOR_0 {i} is not finite")));
        }
        mesh.colors.extend_from_slice(cs);
    }
    mesh.positions.extend(placed.iter().map(|p| p.as_vec3()));
    if let Some(ns) = &turned {
        mesh.normals
            .extend(ns.iter().map(|n| n.normalize_or_zero().as_vec3()));
    }
    if let Some(ts) = &uvs {
        mesh.uvs.extend(ts.iter().map(|t| Vec2::new(t[0], t[1])));
    }
    let corner = |i: u32| Corner {
        position: pos_base + i,
        normal: if normals.is_some() {
            nrm_base + i
        } else {
            NONE
        },
        uv: if uvs.is_some() { uv_base + i } else { NONE },
        color: if colors.is_some() {
            color_base + i
        } else {
            NONE
        },
    };
    let material = prim.material().index().map(|i| i as u32 + 1).unwrap_or(0);
    // The node just placed (`parse` names it before its primitives).
    let group = mesh.groups.len() as u32 - 1;
    let push = |a: u32, b: u32, c: u32| {
        // One flag for the primitive, or one per vertex (skinned): a triangle turns with its
        // first corner's matrix.
        let tri = if flip[(a as usize).min(flip.len() - 1)] {
            [corner(a), corner(c), corner(b)]
        } else {
            [corner(a), corner(b), corner(c)]
        };
        mesh.push_face(&tri, material, group);
    };
    for_each_triangle(mode, &indices, push);
    Ok(0)
}

/// A posed primitive's vertices, normals and per-vertex winding flips: the morph targets'
/// deltas added by `d.weights` (glTF 2.0 section 3.7.2.2), then placed by the node's `world`
/// matrix, or for a skinned node by each vertex's blend of joint matrices, `sum w_i J_i` over
/// `JOINTS_0`/`WEIGHTS_0` and `JOINTS_1`/`WEIGHTS_1`, the weights normalised to sum 1.
#[allow(clippy::too_many_arguments, clippy::type_complexity)]
fn deformed(
    path: &Path,
    place: &str,
    prim: &gltf::Primitive,
    buffers: &[Vec<u8>],
    world: &DMat4,
    d: &Deform,
    positions: &[[f32; 3]],
    normals: &Option<Vec<[f32; 3]>>,
) -> Result<(Vec<DVec3>, Option<Vec<DVec3>>, Vec<bool>)> {
    let n = positions.len();
    let mut p: Vec<DVec3> = positions
        .iter()
        .map(|v| DVec3::from_array(v.map(f64::from)))
        .collect();
    let mut nm: Option<Vec<DVec3>> = normals.as_ref().map(|ns| {
        ns.iter()
            .map(|v| DVec3::from_array(v.map(f64::from)))
            .collect()
    });
    morph(
        path,
        place,
        prim,
        buffers,
        d.weights,
        &mut p,
        nm.as_deref_mut(),
    )?;
    let Some(joints) = &d.joints else {
        let linear = DMat3::from_mat4(*world);
        let normal_m = linear.inverse().transpose();
        return Ok((
            p.iter().map(|q| world.transform_point3(*q)).collect(),
            nm.map(|ns| ns.iter().map(|q| normal_m * *q).collect()),
            vec![linear.determinant() < 0.0],
        ));
    };
    let blend = skin_blends(path, place, prim, buffers, joints, n)?;
    let mut flips = Vec::with_capacity(n);
    for (v, &m) in blend.iter().enumerate() {
        p[v] = m.transform_point3(p[v]);
        let linear = DMat3::from_mat4(m);
        if let Some(ns) = nm.as_mut() {
            ns[v] = linear.inverse().transpose() * ns[v];
        }
        flips.push(linear.determinant() < 0.0);
    }
    Ok((p, nm, flips))
}

/// Add the morph targets' deltas by their `weights` (glTF 2.0 section 3.7.2.2) to the
/// positions `p` and, where given, the normals `nm`.
fn morph(
    path: &Path,
    place: &str,
    prim: &gltf::Primitive,
    buffers: &[Vec<u8>],
    weights: &[f64],
    p: &mut [DVec3],
    mut nm: Option<&mut [DVec3]>,
) -> Result<()> {
    use gltf::accessor::{DataType as T, Dimensions as D};
    let n = p.len();
    let bad = |why: String| Error::input(path, Some(place), why);
    let read_vec3s = |a: gltf::Accessor, what: &str| -> Result<Vec<DVec3>> {
        let float = a.data_type() == T::F32 || a.normalized();
        if a.dimensions() != D::Vec3 || !float {
            return Err(bad(format!(
                "morph target {what} (accessor {}) is {:?} of {:?}; it must be VEC3 of FLOAT or a normalized integer",
                a.index(),
                a.dimensions(),
                a.data_type()
            )));
        }
        let v = read_accessor(path, place, &a, buffers)?;
        if v.len() != 3 * n {
            return Err(bad(format!(
                "morph target {what} has {} elements; POSITION has {n}",
                v.len() / 3
            )));
        }
        Ok(v.chunks_exact(3).map(DVec3::from_slice).collect())
    };
    for (k, target) in prim.morph_targets().enumerate() {
        let w = weights.get(k).copied().unwrap_or(0.0);
        if w == 0.0 {
            continue;
        }
        if let Some(a) = target.positions() {
            for (q, dq) in p.iter_mut().zip(read_vec3s(a, "POSITION")?) {
                *q += w * dq;
            }
        }
        if let (Some(a), Some(ns)) = (target.normals(), nm.as_deref_mut()) {
            for (q, dq) in ns.iter_mut().zip(read_vec3s(a, "NORMAL")?) {
                *q += w * dq;
            }
        }
    }
    Ok(())
}

/// Each vertex's skinning matrix: the blend `sum w_i J_i` of its joints' matrices over
/// `JOINTS_0`/`WEIGHTS_0` and `JOINTS_1`/`WEIGHTS_1`, the weights normalised to sum 1.
fn skin_blends(
    path: &Path,
    place: &str,
    prim: &gltf::Primitive,
    buffers: &[Vec<u8>],
    joints: &[DMat4],
    n: usize,
) -> Result<Vec<DMat4>> {
    use gltf::accessor::{DataType as T, Dimensions as D};
    let bad = |why: String| Error::input(path, Some(place), why);
    let mut blend = vec![DMat4::ZERO; n];
    let mut total = vec![0.0f64; n];
    for set in 0..2u32 {
        let (ja, wa) = (
            prim.get(&gltf::Semantic::Joints(set)),
            prim.get(&gltf::Semantic::Weights(set)),
        );
        let (ja, wa) = match (ja, wa) {
            (Some(j), Some(w)) => (j, w),
            (None, None) => continue,
            _ => {
                return Err(bad(format!(
                    "JOINTS_{set} and WEIGHTS_{set} must come together"
                )));
            }
        };
        if ja.dimensions() != D::Vec4
            || !matches!(ja.data_type(), T::U8 | T::U16)
            || ja.normalized()
        {
            return Err(bad(format!(
                "JOINTS_{set} (accessor {}) is {:?} of {:?}; it must be VEC4 of UNSIGNED_BYTE or UNSIGNED_SHORT",
                ja.index(),
                ja.dimensions(),
                ja.data_type()
            )));
        }
        let float = wa.data_type() == T::F32
            || (wa.normalized() && matches!(wa.data_type(), T::U8 | T::U16));
        if wa.dimensions() != D::Vec4 || !float {
            return Err(bad(format!(
                "WEIGHTS_{set} (accessor {}) is {:?} of {:?}; it must be VEC4 of FLOAT or normalized UNSIGNED_BYTE or UNSIGNED_SHORT",
                wa.index(),
                wa.dimensions(),
                wa.data_type()
            )));
        }
        let js = read_accessor(path, place, &ja, buffers)?;
        let ws = read_accessor(path, place, &wa, buffers)?;
        if js.len() != 4 * n || ws.len() != 4 * n {
            return Err(bad(format!(
                "JOINTS_{set} and WEIGHTS_{set} must have one element per vertex ({n})"
            )));
        }
        for v in 0..n {
            for c in 0..4 {
                let w = ws[4 * v + c];
                if w == 0.0 {
                    continue;
                }
                let j = js[4 * v + c] as usize;
                let m = joints.get(j).ok_or_else(|| {
                    bad(format!(
                        "vertex {v} names joint {j}; the skin has {}",
                        joints.len()
                    ))
                })?;
                blend[v] += *m * w;
                total[v] += w;
            }
        }
    }
    blend
        .iter()
        .zip(&total)
        .enumerate()
        .map(|(v, (m, &t))| {
            if t <= 0.0 {
                return Err(bad(format!("vertex {v} has no joint weight")));
            }
            Ok(*m * (1.0 / t))
        })
        .collect()
}

/// A primitive's vertex attributes, checked, and its indices (`0..n` where it has none).
struct Attributes {
    positions: Vec<[f32; 3]>,
    normals: Option<Vec<[f32; 3]>>,
    uvs: Option<Vec<[f32; 2]>>,
    colors: Option<Vec<[f32; 4]>>,
    indices: Vec<u32>,
}

/// Read a primitive's attributes through the accessors' checks; every index in range and
/// every attribute as long as `POSITION`.
fn read_attributes(
    path: &Path,
    place: &str,
    prim: &gltf::Primitive,
    buffers: &[Vec<u8>],
) -> Result<Attributes> {
    let bad = |why: &str| Error::input(path, Some(place), why);
    let get = |b: gltf::Buffer| buffers.get(b.index()).map(|d| &d[..]);
    let reader = prim.reader(get);

    let pos_acc = prim
        .get(&gltf::Semantic::Positions)
        .ok_or_else(|| bad("primitive has no POSITION attribute"))?;
    check_kind(path, place, Kind::Positions, &pos_acc)?;
    check_accessor(path, place, &pos_acc, buffers)?;
    let positions: Vec<[f32; 3]> = reader
        .read_positions()
        .ok_or_else(|| bad("POSITION data is missing"))?
        .collect();
    let normals: Option<Vec<[f32; 3]>> = match prim.get(&gltf::Semantic::Normals) {
        Some(acc) => {
            check_kind(path, place, Kind::Normals, &acc)?;
            check_accessor(path, place, &acc, buffers)?;
            reader.read_normals().map(|it| it.collect())
        }
        None => None,
    };
    let set = uv_set(&prim.material());
    let uvs: Option<Vec<[f32; 2]>> = match prim.get(&gltf::Semantic::TexCoords(set)) {
        Some(acc) => {
            check_kind(path, place, Kind::TexCoords, &acc)?;
            check_accessor(path, place, &acc, buffers)?;
            reader
                .read_tex_coords(set)
                .map(|it| it.into_f32().collect())
        }
        None => None,
    };
    let colors: Option<Vec<[f32; 4]>> = match prim.get(&gltf::Semantic::Colors(0)) {
        Some(acc) => {
            check_kind(path, place, Kind::Colors, &acc)?;
            check_accessor(path, place, &acc, buffers)?;
            reader.read_colors(0).map(|it| it.into_rgba_f32().collect())
        }
        None => None,
    };
    let indices: Vec<u32> = match prim.indices() {
        Some(acc) => {
            check_kind(path, place, Kind::Indices, &acc)?;
            check_accessor(path, place, &acc, buffers)?;
            reader
                .read_indices()
                .ok_or_else(|| bad("index data is missing"))?
                .into_u32()
                .collect()
        }
        None => (0..positions.len() as u32).collect(),
    };
    let n = positions.len() as u32;
    if let Some(&i) = indices.iter().find(|&&i| i >= n) {
        return Err(bad(&format!(
            "index {i} out of range: the primitive has {n} vertices"
        )));
    }
    if normals.as_ref().is_some_and(|v| v.len() != positions.len())
        || uvs.as_ref().is_some_and(|v| v.len() != positions.len())
        || colors.as_ref().is_some_and(|v| v.len() != positions.len())
    {
        return Err(bad("attribute counts differ from the POSITION count"));
    }

    Ok(Attributes {
        positions,
        normals,
        uvs,
        colors,
        indices,
    })
}

/// The triangles of a triangle list, strip or fan, as index triples in winding order.
fn for_each_triangle(mode: Mode, indices: &[u32], mut push: impl FnMut(u32, u32, u32)) {
    let k = indices.len();
    match mode {
        Mode::Triangles => {
            for t in indices.chunks_exact(3) {
                push(t[0], t[1], t[2]);
            }
        }
        Mode::TriangleStrip => {
            for i in 0..k.saturating_sub(2) {
                if i % 2 == 0 {
                    push(indices[i], indices[i + 1], indices[i + 2]);
                } else {
                    push(indices[i + 1], indices[i], indices[i + 2]);
                }
            }
        }
        Mode::TriangleFan => {
            for i in 1..k.saturating_sub(1) {
                push(indices[0], indices[i], indices[i + 1]);
            }
        }
        _ => {}
    }
}

/// Indices the gltf crate reads unchecked: every primitive attribute's accessor, every node's
/// camera and light.
fn check_indices(path: &Path, json: &gltf::json::Root) -> Result<()> {
    let accessors = json.accessors.len();
    for (m, mesh) in json.meshes.iter().enumerate() {
        for (p, prim) in mesh.primitives.iter().enumerate() {
            for (semantic, index) in &prim.attributes {
                if index.value() >= accessors {
                    let name = match semantic {
                        gltf::json::validation::Checked::Valid(s) => s.to_string(),
                        gltf::json::validation::Checked::Invalid => "an attribute".to_string(),
                    };
                    return Err(Error::input(
                        path,
                        Some(&format!("mesh {m} primitive {p}")),
                        format!(
                            "{} accessor {} does not exist (the file has {accessors})",
                            crate::text::shown_str(&name),
                            index.value()
                        ),
                    ));
                }
            }
        }
    }
    // The crate's validation leaves animation channels out: their target node and path.
    for (a, animation) in json.animations.iter().enumerate() {
        for (c, channel) in animation.channels.iter().enumerate() {
            let place = format!("animation {a} channel {c}");
            if channel.target.node.value() >= json.nodes.len() {
                return Err(Error::input(
                    path,
                    Some(&place),
                    format!(
                        "target node {} does not exist (the file has {})",
                        channel.target.node.value(),
                        json.nodes.len()
                    ),
                ));
            }
            if matches!(
                channel.target.path,
                gltf::json::validation::Checked::Invalid
            ) {
                return Err(Error::input(
                    path,
                    Some(&place),
                    "target path is not translation, rotation, scale or weights",
                ));
            }
        }
    }
    let cameras = json.cameras.len();
    let lights = json
        .extensions
        .as_ref()
        .and_then(|e| e.khr_lights_punctual.as_ref())
        .map_or(0, |l| l.lights.len());
    for (n, node) in json.nodes.iter().enumerate() {
        let place = format!("node {n}");
        if let Some(c) = node.camera
            && c.value() >= cameras
        {
            return Err(Error::input(
                path,
                Some(&place),
                format!(
                    "camera {} does not exist (the file has {cameras})",
                    c.value()
                ),
            ));
        }
        if let Some(l) = node
            .extensions
            .as_ref()
            .and_then(|e| e.khr_lights_punctual.as_ref())
            && l.light.value() >= lights
        {
            return Err(Error::input(
                path,
                Some(&place),
                format!(
                    "KHR_lights_punctual light {} does not exist (the file has {lights})",
                    l.light.value()
                ),
            ));
        }
    }
    Ok(())
}

/// Refuse a node graph that would place more than `MAX_PLACED_NODES` nodes or
/// `MAX_PLACED_TRIANGLES` triangles, counted per node once (memoised), so a file that repeats
/// a child at every level is refused in time linear in its size; a cycle is refused too.
fn check_expansion(path: &Path, doc: &gltf::Document, roots: &[gltf::Node]) -> Result<()> {
    #[derive(Clone, Copy)]
    enum Count {
        Unseen,
        Open,
        Done(u64, u64),
    }
    let tris_of = |node: &gltf::Node| -> u64 {
        node.mesh().map_or(0, |m| {
            m.primitives()
                .map(|p| {
                    let n = p
                        .indices()
                        .map(|a| a.count())
                        .or_else(|| p.get(&gltf::Semantic::Positions).map(|a| a.count()))
                        .unwrap_or(0) as u64;
                    n / 3 + n.saturating_sub(2) * u64::from(p.mode() != Mode::Triangles)
                })
                .sum()
        })
    };
    let mut memo = vec![Count::Unseen; doc.nodes().len()];
    // Post-order over an explicit stack: (node, children pushed?).
    let mut total = (0u64, 0u64);
    for root in roots {
        let mut stack = vec![(root.clone(), false)];
        while let Some((node, expanded)) = stack.pop() {
            let i = node.index();
            match (memo[i], expanded) {
                (Count::Done(..), _) => continue,
                (Count::Open, false) => {
                    return Err(Error::input(
                        path,
                        Some(&format!("node {i}")),
                        "the node hierarchy has a cycle",
                    ));
                }
                (Count::Unseen, _) => {
                    memo[i] = Count::Open;
                    stack.push((node.clone(), true));
                    for c in node.children() {
                        stack.push((c, false));
                    }
                }
                (Count::Open, true) => {
                    let (mut nodes, mut tris) = (1u64, tris_of(&node));
                    for c in node.children() {
                        if let Count::Done(n, t) = memo[c.index()] {
                            nodes = nodes.saturating_add(n);
                            tris = tris.saturating_add(t);
                        }
                    }
                    memo[i] = Count::Done(nodes, tris);
                }
            }
        }
        if let Count::Done(n, t) = memo[root.index()] {
            total = (total.0.saturating_add(n), total.1.saturating_add(t));
        }
    }
    if total.0 > MAX_PLACED_NODES || total.1 > MAX_PLACED_TRIANGLES {
        return Err(Error::input(
            path,
            None,
            format!(
                "the node hierarchy places {} nodes and {} triangles: more than the limits of {MAX_PLACED_NODES} nodes and {MAX_PLACED_TRIANGLES} triangles",
                total.0, total.1
            ),
        ));
    }
    Ok(())
}

/// The bytes of every buffer, loaded here rather than by the gltf crate (whose URI decoding
/// unwraps): the GLB binary chunk, a base64 `data:` URI, or a file that must lie inside the
/// asset's own folder tree (no absolute path, no `..` above it) and be a regular file.
pub(super) fn load_buffers(
    path: &Path,
    base: &Path,
    gltf: &gltf::Gltf,
    files: &mut Vec<PathBuf>,
) -> Result<Vec<Vec<u8>>> {
    let mut out = Vec::new();
    for b in gltf.document.buffers() {
        let place = format!("buffer {}", b.index());
        let bad = |why: String| Error::input(path, Some(&place), why);
        let data = match b.source() {
            gltf::buffer::Source::Bin => gltf
                .blob
                .clone()
                .ok_or_else(|| bad("refers to the GLB binary chunk, which is missing".into()))?,
            gltf::buffer::Source::Uri(uri) => load_uri(path, &place, base, uri, files)?,
        };
        if data.len() < b.length() {
            return Err(bad(format!(
                "{} bytes; the file declares byteLength {}",
                data.len(),
                b.length()
            )));
        }
        out.push(data);
    }
    Ok(out)
}

/// The bytes a buffer's or image's URI names: a base64 `data:` URI, or a file inside the asset
/// folder (see `resolve_uri`), which joins `files`.
fn load_uri(
    path: &Path,
    place: &str,
    base: &Path,
    uri: &str,
    files: &mut Vec<PathBuf>,
) -> Result<Vec<u8>> {
    let bad = |why: String| Error::input(path, Some(place), why);
    if let Some(rest) = uri.strip_prefix("data:") {
        let (_, payload) = rest
            .split_once(";base64,")
            .ok_or_else(|| bad("a data: URI that is not base64".into()))?;
        base64::decode(payload).map_err(|e| bad(format!("invalid base64 in its data: URI: {e}")))
    } else {
        let file = resolve_uri(path, place, base, uri)?;
        let bytes = crate::io::read_input(&file).map_err(|e| bad(format!("cannot load: {e}")))?;
        files.push(file);
        Ok(bytes)
    }
}

/// A relative URI (percent-decoded) as a path under `base`; other schemes, and paths that
/// leave `base` (absolute, `..` above it, or a link on the way: `io::asset_file`) are refused.
pub(super) fn resolve_uri(path: &Path, place: &str, base: &Path, uri: &str) -> Result<PathBuf> {
    let bad = |why: String| Error::input(path, Some(place), why);
    let decoded = percent_decode(uri).ok_or_else(|| {
        bad(format!(
            "URI {:?} has invalid percent-encoding",
            crate::text::shown_str(uri)
        ))
    })?;
    if decoded.contains(':') && !decoded.starts_with("./") {
        let scheme = decoded.split(':').next().unwrap_or("");
        if !scheme.contains('/') && scheme.len() > 1 {
            return Err(bad(format!(
                "URI {:?}: only relative file paths and data: URIs are read",
                crate::text::shown_str(&decoded)
            )));
        }
    }
    crate::io::asset_file(base, &decoded).map_err(|why| bad(format!("URI {why}")))
}

/// RFC 3986 percent-decoding into UTF-8; `None` for a bad escape or invalid UTF-8.
fn percent_decode(s: &str) -> Option<String> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' {
            let hex = std::str::from_utf8(b.get(i + 1..i + 3)?).ok()?;
            out.push(u8::from_str_radix(hex, 16).ok()?);
            i += 3;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    String::from_utf8(out).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uris_stay_inside_the_asset_folder() {
        let p = Path::new("a.gltf");
        let base = Path::new("assets");
        let ok = resolve_uri(p, "buffer 0", base, "sub/x%20y.bin").expect("relative");
        assert_eq!(ok, Path::new("assets/sub/x y.bin"));
        resolve_uri(p, "buffer 0", base, "sub/../x.bin").expect("stays inside");
        for bad in [
            "/etc/passwd",
            "../x.bin",
            "sub/../../x.bin",
            "%zz",
            "%e9",
            "file:///etc/passwd",
        ] {
            let e = resolve_uri(p, "buffer 0", base, bad).expect_err(bad);
            assert_eq!(e.exit_code(), 2, "{e}");
            assert!(e.to_string().starts_with("a.gltf:buffer 0: "), "{e}");
        }
    }
}
