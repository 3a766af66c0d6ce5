//! glTF 2.0 import (`.gltf` with external or base64 buffers, `.glb`) through the gltf crate.
//!
//! Geometry only: `Gltf::from_slice` plus `import_buffers`, never `gltf::import`, which decodes
//! every image and fails the whole load on one it cannot read. The default scene (or the first,
//! or every root node when the file has no scene) is walked with each node's TRS or matrix; a mesh
//! used by several nodes is placed once per node. Negative-determinant transforms flip the winding.
//! Every accessor is bounds-checked here before the gltf crate reads it, because its readers
//! index slices with unchecked arithmetic on counts from the file.

use super::{Corner, Material, Mesh, NONE};
use crate::error::{Error, Result};
use glam::{DMat3, DMat4, Vec2};
use gltf::mesh::Mode;
use std::path::Path;

pub(super) fn load(path: &Path) -> Result<Mesh> {
    let bytes = std::fs::read(path).map_err(|e| Error::input(path, None, e))?;
    check_glb_header(path, &bytes)?;
    let gltf = gltf::Gltf::from_slice(&bytes)
        .map_err(|e| Error::input(path, None, format!("not a valid glTF file: {e}")))?;
    let base = path.parent().unwrap_or(Path::new("."));
    let buffers = gltf::import_buffers(&gltf.document, Some(base), gltf.blob.clone())
        .map_err(|e| Error::input(path, None, format!("cannot load buffers: {e}")))?;

    let mut mesh = Mesh::new();
    for m in gltf.document.materials() {
        let c = m.pbr_metallic_roughness().base_color_factor();
        mesh.materials.push(Material {
            name: m.name().unwrap_or("").to_string(),
            color: [c[0], c[1], c[2]],
        });
    }

    let doc = &gltf.document;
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
    // Depth-first walk with an explicit stack; the depth guard refuses cyclic hierarchies.
    let mut stack: Vec<(gltf::Node, DMat4, usize)> = roots
        .into_iter()
        .rev()
        .map(|n| (n, DMat4::IDENTITY, 0))
        .collect();
    let mut skipped = 0usize;
    while let Some((node, parent, depth)) = stack.pop() {
        if depth > 256 {
            return Err(Error::input(
                path,
                Some(&format!("node {}", node.index())),
                "node hierarchy deeper than 256 levels (a cycle?)",
            ));
        }
        let local = DMat4::from_cols_array_2d(&node.transform().matrix().map(|c| c.map(f64::from)));
        let world = parent * local;
        if let Some(m) = node.mesh() {
            for prim in m.primitives() {
                let place = format!("mesh {} primitive {}", m.index(), prim.index());
                skipped += add_primitive(path, &place, &mut mesh, &prim, &buffers, &world)?;
            }
        }
        for child in node.children().collect::<Vec<_>>().into_iter().rev() {
            stack.push((child, world, depth + 1));
        }
    }
    if skipped > 0 {
        mesh.warnings.push(format!(
            "{}: skipped {skipped} point or line primitive(s)",
            path.display()
        ));
    }
    Ok(mesh)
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

/// Check that an accessor's elements lie inside its view and the view inside its buffer.
fn check_accessor(
    path: &Path,
    place: &str,
    a: &gltf::Accessor,
    buffers: &[gltf::buffer::Data],
) -> Result<()> {
    let bad =
        |why: String| Error::input(path, Some(&format!("{place}, accessor {}", a.index())), why);
    if a.sparse().is_some() {
        return Err(bad("sparse accessors are not supported".into()));
    }
    let Some(view) = a.view() else {
        return Err(bad("accessor has no buffer view".into()));
    };
    if a.count() == 0 {
        return Err(bad("accessor has count 0".into()));
    }
    let size = a.size();
    let stride = view.stride().unwrap_or(size);
    if stride < size {
        return Err(bad(format!(
            "byteStride {stride} is smaller than the element size {size}"
        )));
    }
    let end = (a.count() - 1)
        .checked_mul(stride)
        .and_then(|x| x.checked_add(size))
        .and_then(|x| x.checked_add(a.offset()));
    let buffer_len = buffers
        .get(view.buffer().index())
        .map(|b| b.0.len())
        .unwrap_or(0);
    let view_end = view.offset().checked_add(view.length());
    match (end, view_end) {
        (Some(end), Some(view_end)) if end <= view.length() && view_end <= buffer_len => Ok(()),
        _ => Err(bad(format!(
            "{} elements of {size} bytes (stride {stride}) at offset {} overrun buffer view {} ({} bytes)",
            a.count(),
            a.offset(),
            view.index(),
            view.length()
        ))),
    }
}

/// Append one primitive in world space; returns 1 if it was skipped (points or lines).
fn add_primitive(
    path: &Path,
    place: &str,
    mesh: &mut Mesh,
    prim: &gltf::Primitive,
    buffers: &[gltf::buffer::Data],
    world: &DMat4,
) -> Result<usize> {
    let mode = prim.mode();
    if !matches!(
        mode,
        Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan
    ) {
        return Ok(1);
    }
    let bad = |why: &str| Error::input(path, Some(place), why);
    let get = |b: gltf::Buffer| buffers.get(b.index()).map(|d| &d.0[..]);
    let reader = prim.reader(get);

    let pos_acc = prim
        .get(&gltf::Semantic::Positions)
        .ok_or_else(|| bad("primitive has no POSITION attribute"))?;
    check_accessor(path, place, &pos_acc, buffers)?;
    let positions: Vec<[f32; 3]> = reader
        .read_positions()
        .ok_or_else(|| bad("POSITION data is missing"))?
        .collect();
    let normals: Option<Vec<[f32; 3]>> = match prim.get(&gltf::Semantic::Normals) {
        Some(acc) => {
            check_accessor(path, place, &acc, buffers)?;
            reader.read_normals().map(|it| it.collect())
        }
        None => None,
    };
    let uvs: Option<Vec<[f32; 2]>> = match prim.get(&gltf::Semantic::TexCoords(0)) {
        Some(acc) => {
            check_accessor(path, place, &acc, buffers)?;
            reader.read_tex_coords(0).map(|it| it.into_f32().collect())
        }
        None => None,
    };
    let indices: Vec<u32> = match prim.indices() {
        Some(acc) => {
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
    {
        return Err(bad("attribute counts differ from the POSITION count"));
    }

    // Place the vertices; normals go through the inverse transpose.
    let linear = DMat3::from_mat4(*world);
    let normal_m = linear.inverse().transpose();
    let flip = linear.determinant() < 0.0;
    let pos_base = mesh.positions.len() as u32;
    let nrm_base = mesh.normals.len() as u32;
    let uv_base = mesh.uvs.len() as u32;
    for p in &positions {
        let p = world.transform_point3(glam::DVec3::from_array(p.map(f64::from)));
        mesh.positions.push(p.as_vec3());
    }
    if let Some(ns) = &normals {
        for nv in ns {
            let v = normal_m * glam::DVec3::from_array(nv.map(f64::from));
            mesh.normals.push(v.normalize_or_zero().as_vec3());
        }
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
    };
    let material = prim.material().index().map(|i| i as u32 + 1).unwrap_or(0);
    let mut push = |a: u32, b: u32, c: u32| {
        let tri = if flip {
            [corner(a), corner(c), corner(b)]
        } else {
            [corner(a), corner(b), corner(c)]
        };
        mesh.push_face(&tri, material);
    };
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
    Ok(0)
}
