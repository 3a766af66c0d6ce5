//! OBJ import through tobj, polygons kept whole. tobj reports errors without a place, so the
//! reader is wrapped to count the lines it has consumed: the line number of an error is the line
//! tobj was parsing when it failed.

use super::texture::{Image, Texture, Wrap};
use super::{AlphaMode, Corner, Material, Mesh, NONE};
use crate::error::{Error, Result};
use glam::{Vec2, Vec3};
use std::cell::Cell;
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::rc::Rc;

/// A `BufRead` that counts the newlines it hands out.
struct LineCounter<R> {
    inner: R,
    lines: Rc<Cell<usize>>,
}

impl<R: BufRead> Read for LineCounter<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.lines
            .set(self.lines.get() + buf[..n].iter().filter(|&&b| b == b'\n').count());
        Ok(n)
    }
}

impl<R: BufRead> BufRead for LineCounter<R> {
    fn fill_buf(&mut self) -> std::io::Result<&[u8]> {
        self.inner.fill_buf()
    }
    fn consume(&mut self, amt: usize) {
        if let Ok(buf) = self.inner.fill_buf() {
            let n = buf[..amt.min(buf.len())]
                .iter()
                .filter(|&&b| b == b'\n')
                .count();
            self.lines.set(self.lines.get() + n);
        }
        self.inner.consume(amt);
    }
}

/// Refuse an element index (`f`, `l`, `p` lines: `v`, `v/vt`, `v//vn`, `v/vt/vn`) that tobj
/// would turn into a panic: one past 2^32 in magnitude (vtex's meshes index with u32, and tobj
/// checks indices as `i * 3 + 2 < len`, which overflows near `usize::MAX`), or a relative
/// (negative) one reaching before the first element of its kind, which tobj wraps to such a
/// number. Other out-of-range indices tobj refuses itself.
fn check_element_indices(path: &Path, bytes: &[u8]) -> Result<()> {
    let limit = u64::from(u32::MAX);
    // Positions, texture coordinates and normals so far.
    let mut counts = [0u64; 3];
    for (n, line) in bytes.split(|&b| b == b'\n').enumerate() {
        let line = line.trim_ascii_start();
        let keyword = line
            .split(|b| b.is_ascii_whitespace())
            .next()
            .unwrap_or(b"");
        match keyword {
            b"v" => counts[0] += 1,
            b"vt" => counts[1] += 1,
            b"vn" => counts[2] += 1,
            b"f" | b"l" | b"p" => {}
            _ => continue,
        }
        if keyword.len() != 1 || keyword == b"v" {
            continue;
        }
        let bad = |part: &[u8], why: String| {
            Error::input(
                path,
                Some(&(n + 1).to_string()),
                format!(
                    "element index {} {why}",
                    crate::text::shown_str(&String::from_utf8_lossy(part))
                ),
            )
        };
        for token in line[1..].split(|b| b.is_ascii_whitespace()) {
            for (kind, part) in token.split(|&b| b == b'/').enumerate().take(3) {
                let (negative, digits) = match part.strip_prefix(b"-") {
                    Some(d) => (true, d),
                    None => (false, part.strip_prefix(b"+").unwrap_or(part)),
                };
                if digits.is_empty() || !digits.iter().all(u8::is_ascii_digit) {
                    continue;
                }
                let value = std::str::from_utf8(digits)
                    .ok()
                    .and_then(|s| s.parse::<u64>().ok())
                    .filter(|&v| v <= limit)
                    .ok_or_else(|| bad(part, format!("is out of range (at most {limit})")))?;
                if negative && value > counts[kind] {
                    let name = ["v", "vt", "vn"][kind];
                    return Err(bad(
                        part,
                        format!(
                            "reaches before the first {name} (only {} so far)",
                            counts[kind]
                        ),
                    ));
                }
            }
        }
    }
    Ok(())
}

/// Parse the OBJ text `bytes` of `path` (its material libraries resolve from `path`'s folder).
pub(super) fn parse(path: &Path, bytes: &[u8], files: &mut Vec<PathBuf>) -> Result<Mesh> {
    check_element_indices(path, bytes)?;
    let lines = Rc::new(Cell::new(0usize));
    let mut reader = LineCounter {
        inner: BufReader::new(std::io::Cursor::new(bytes)),
        lines: lines.clone(),
    };
    let options = tobj::LoadOptions {
        triangulate: false,
        single_index: false,
        ignore_points: true,
        ignore_lines: true,
    };
    let dir = path.parent().unwrap_or(Path::new(".")).to_path_buf();
    let mtl_warnings = std::cell::RefCell::new(Vec::new());
    let mtl_files = std::cell::RefCell::new(Vec::new());
    let refused = std::cell::RefCell::new(None);
    let result = tobj::load_obj_buf(&mut reader, &options, |mtl: &Path| {
        // A library outside the asset's folder is refused (not read, and not a default-colour
        // warning: the asset is wrong, or hostile).
        let mtl_path = match crate::io::asset_file(&dir, &mtl.to_string_lossy()) {
            Ok(p) => p,
            Err(why) => {
                refused.borrow_mut().get_or_insert(Error::input(
                    path,
                    Some(&lines.get().max(1).to_string()),
                    format!("mtllib {why}"),
                ));
                return Err(tobj::LoadError::OpenFileFailed);
            }
        };
        // Read through the same rules as every input (a regular file, bounded), then parse.
        let r = match crate::io::read_input(&mtl_path) {
            Ok(bytes) => {
                let r = tobj::load_mtl_buf(&mut BufReader::new(std::io::Cursor::new(bytes)))
                    .map_err(|e| e.to_string());
                if let Ok((m, _)) = &r {
                    mtl_files.borrow_mut().push((mtl_path.clone(), m.len()));
                }
                r
            }
            Err(e) => Err(e.to_string()),
        };
        r.map_err(|e| {
            mtl_warnings.borrow_mut().push(format!(
                "{}: material library {}: {e}; using default colours",
                crate::text::shown(path),
                crate::text::shown(&mtl_path)
            ));
            tobj::LoadError::OpenFileFailed
        })
    });
    if let Some(e) = refused.into_inner() {
        return Err(e);
    }
    let libraries = mtl_files.into_inner();
    files.extend(libraries.iter().map(|(p, _)| p.clone()));
    let (models, materials) = match result {
        Ok(r) => r,
        Err(tobj::LoadError::ReadError) => {
            return Err(Error::input(
                path,
                Some(&lines.get().max(1).to_string()),
                "read error (not UTF-8 text?)",
            ));
        }
        Err(e) => {
            // The failing line was consumed with its newline, unless it was the last line.
            let line = lines.get().max(1);
            return Err(Error::input(path, Some(&line.to_string()), e));
        }
    };

    let mut mesh = Mesh::new();
    mesh.warnings = mtl_warnings.into_inner();
    let materials = materials.unwrap_or_default();
    let material_base = mesh.materials.len() as u32;
    // Each material's library, for its texture paths (libraries hand out materials in order).
    let mut library = libraries
        .iter()
        .flat_map(|(p, n)| std::iter::repeat_n(p, *n));
    for m in &materials {
        let lib = library.next().map(|p| p.as_path()).unwrap_or(path);
        mesh.materials
            .push(material(lib, m, &mut mesh.images, files)?);
    }
    for model in &models {
        add_model(&mut mesh, model, material_base, materials.len(), path)?;
    }
    Ok(mesh)
}

/// One OBJ object's vertices and faces into `mesh` (its material index offset by
/// `material_base`, of `materials` read; 0 where it names none).
fn add_model(
    mesh: &mut Mesh,
    model: &tobj::Model,
    material_base: u32,
    materials: usize,
    path: &Path,
) -> Result<()> {
    let m = &model.mesh;
    let group = mesh.groups.len() as u32;
    mesh.groups.push(model.name.clone());
    let pos_base = mesh.positions.len() as u32;
    let nrm_base = mesh.normals.len() as u32;
    let uv_base = mesh.uvs.len() as u32;
    mesh.positions.extend(
        m.positions
            .chunks_exact(3)
            .map(|p| Vec3::new(p[0], p[1], p[2])),
    );
    mesh.normals.extend(
        m.normals
            .chunks_exact(3)
            .map(|n| Vec3::new(n[0], n[1], n[2])),
    );
    mesh.uvs
        .extend(m.texcoords.chunks_exact(2).map(|t| Vec2::new(t[0], t[1])));
    let material = match m.material_id {
        Some(id) if id < materials => material_base + id as u32,
        _ => 0,
    };
    let n_pos = (m.positions.len() / 3) as u32;
    let arities: Vec<u32> = if m.face_arities.is_empty() {
        vec![3; m.indices.len() / 3]
    } else {
        m.face_arities.clone()
    };
    let has_n = m.normal_indices.len() == m.indices.len();
    let has_t = m.texcoord_indices.len() == m.indices.len();
    let mut start = 0usize;
    let mut corners = Vec::new();
    for &arity in &arities {
        let end = start + arity as usize;
        if end > m.indices.len() {
            return Err(Error::input(
                path,
                None,
                format!("object {:?}: face list is truncated", model.name),
            ));
        }
        corners.clear();
        for k in start..end {
            let p = m.indices[k];
            if p >= n_pos {
                return Err(Error::input(
                    path,
                    None,
                    format!(
                        "object {:?}: face vertex index {} out of range (the object has {} vertices)",
                        model.name,
                        p + 1,
                        n_pos
                    ),
                ));
            }
            corners.push(Corner {
                position: pos_base + p,
                normal: if has_n {
                    nrm_base + m.normal_indices[k]
                } else {
                    NONE
                },
                uv: if has_t {
                    uv_base + m.texcoord_indices[k]
                } else {
                    NONE
                },
                color: NONE,
            });
        }
        mesh.push_face(&corners, material, group);
        start = end;
    }
    Ok(())
}

/// One MTL material: `Kd` and `map_Kd` (sRGB), `d` (or `Tr`) and `map_d` (linear) as coverage
/// by alpha; texture paths resolve from the library's folder.
fn material(
    lib: &Path,
    m: &tobj::Material,
    images: &mut Vec<Image>,
    files: &mut Vec<PathBuf>,
) -> Result<Material> {
    let place = format!("material {}", crate::text::shown_str(&m.name));
    let mut load = |statement: &str, srgb: bool| -> Result<Texture> {
        let (name, mut t) =
            texture_statement(statement).map_err(|why| Error::input(lib, Some(&place), why))?;
        let file = crate::io::asset_file(lib.parent().unwrap_or(Path::new(".")), &name)
            .map_err(|why| Error::input(lib, Some(&place), format!("texture {why}")))?;
        let bytes = crate::io::read_input(&file)
            .map_err(|e| Error::input(lib, Some(&place), format!("texture: {e}")))?;
        let spent = images.iter().map(Image::bytes).sum();
        images.push(Image::decode(&file, None, &bytes, spent)?);
        files.push(file);
        t.image = (images.len() - 1) as u32;
        t.srgb = srgb;
        Ok(t)
    };
    let color_texture = match &m.diffuse_texture {
        Some(s) => Some(load(s, true)?),
        None => None,
    };
    let alpha_texture = match &m.dissolve_texture {
        Some(s) => Some(load(s, false)?),
        None => None,
    };
    let transparency = m
        .unknown_param
        .get("Tr")
        .and_then(|v| v.trim().parse::<f32>().ok())
        .map(|tr| 1.0 - tr);
    let alpha = m.dissolve.or(transparency).unwrap_or(1.0);
    if !alpha.is_finite() || !(0.0..=1.0).contains(&alpha) {
        return Err(Error::input(
            lib,
            Some(&place),
            format!("d {alpha} is outside 0..1"),
        ));
    }
    let blended = alpha < 1.0 || alpha_texture.is_some();
    Ok(Material {
        name: m.name.clone(),
        color: m.diffuse.unwrap_or(super::default_material().color),
        alpha,
        alpha_mode: if blended {
            AlphaMode::Blend
        } else {
            AlphaMode::Opaque
        },
        color_texture,
        alpha_texture,
    })
}

/// A texture statement's file name and options (`-clamp on|off`, `-o`, `-s`; the others
/// skipped with their arguments), as MTL writes them before the name.
fn texture_statement(s: &str) -> std::result::Result<(String, Texture), String> {
    let mut t = Texture::of(0);
    t.v_up = true;
    let words: Vec<&str> = s.split_whitespace().collect();
    let mut i = 0;
    let numbers = |i: &mut usize, most: usize| -> Vec<f32> {
        let mut v = Vec::new();
        while v.len() < most {
            match words.get(*i).and_then(|w| w.parse::<f32>().ok()) {
                Some(x) if x.is_finite() => {
                    v.push(x);
                    *i += 1;
                }
                _ => break,
            }
        }
        v
    };
    let (mut offset, mut scale) = ([0.0f32; 2], [1.0f32; 2]);
    while i < words.len() && words[i].starts_with('-') {
        let option = words[i];
        i += 1;
        match option {
            "-clamp" => {
                let on = words.get(i) == Some(&"on");
                i += 1;
                t.wrap = [if on { Wrap::Clamp } else { Wrap::Repeat }; 2];
            }
            "-o" | "-s" => {
                let v = numbers(&mut i, 3);
                if v.is_empty() {
                    return Err(format!("{option} needs a number"));
                }
                let uv = [v[0], *v.get(1).unwrap_or(&v[0])];
                if option == "-o" {
                    offset = uv;
                } else {
                    scale = uv;
                }
            }
            "-blendu" | "-blendv" | "-cc" | "-imfchan" | "-type" | "-texres" | "-bm" | "-boost" => {
                i += 1
            }
            "-mm" => i += 2,
            "-t" => {
                numbers(&mut i, 3);
            }
            _ => {
                return Err(format!(
                    "unknown texture option {}",
                    crate::text::shown_str(option)
                ));
            }
        }
    }
    let name = words.get(i..).unwrap_or(&[]).join(" ");
    if name.is_empty() {
        return Err("a texture statement without a file name".into());
    }
    t.transform = [scale[0], 0.0, offset[0], 0.0, scale[1], offset[1]];
    Ok((name, t))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Found by the seeded fuzz run: tobj's bounds check `vn * 3 + 2` overflowed (a panic) on a
    /// normal index near `usize::MAX / 3`; such indices are refused first, with their line.
    #[test]
    fn element_indices_too_large_for_any_file_are_refused_not_panicked_on() {
        for face in [
            "f 1//6148914691236517206 2//1 3//1",
            "f 1/9223372036854775807 2 3",
            "f -99999999999999999999 2 3",
            "l 1 4294967296",
            "f 1//-5 2//1 3//1",
            "f -4 2 3",
        ] {
            let text = format!("v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nvt 0 0\n{face}\n");
            let e = parse(Path::new("big.obj"), text.as_bytes(), &mut Vec::new())
                .err()
                .unwrap_or_else(|| panic!("{face}: accepted"))
                .to_string();
            assert!(
                e.contains("big.obj:6:") && e.contains("element index"),
                "{face}: {e}"
            );
        }
        // Indices up to the line count are tobj's to check (and these are fine).
        let ok = "v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 3//1\nf -3 -2 -1\n";
        assert!(parse(Path::new("ok.obj"), ok.as_bytes(), &mut Vec::new()).is_ok());
    }
}
