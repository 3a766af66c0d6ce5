//! The patch-set file (`.vpatch`, spec: `formats/vpatch.md`): the bilinear patches of a base
//! mesh with their shells, and the texel they carry by path and content hash.

use super::columns::{get_u32, put_f32, put_u32};
use super::container::{PREAMBLE_BYTES, Reader, Writer};
use crate::error::{Error, Result};
use crate::patches::patch::Patch;
use crate::patches::{MAX_COORDINATE, MAX_TILE_SPAN, MapOptions, Patches};
use glam::{DVec2, DVec3};
use std::path::Path;

pub const MAGIC: [u8; 8] = *b"VTEXPTCH";
/// Version 2 ("patches-2"): optional sections `BUVS` and `BASE`, the base mesh's own UVs at
/// each corner and its material, so that a patch set can be tinted by its base. Version 1
/// ("patches-1", the first release) is still read.
pub const VERSION: u32 = 2;
pub const HISTORY: &str = "1 = patches-1, the first; 2 = patches-2, the base's UVs and material";
pub const FIXED_BYTES: usize = 96;

pub const FLAG_UVS: u32 = 1;
/// The most patches with the same four corners a patch set may hold.
pub const MAX_COINCIDENT: u32 = 16;
pub const FLAG_COMB: u32 = 2;

const POSITIONS: [u8; 4] = *b"POSN";
const NORMALS: [u8; 4] = *b"NORM";
const HEIGHTS: [u8; 4] = *b"HGHT";
const TEXCOORDS: [u8; 4] = *b"TEXC";
const FACES: [u8; 4] = *b"FACE";
const PATCH_FLAGS: [u8; 4] = *b"FLAG";
const TEXEL: [u8; 4] = *b"TEXL";
const BASE_UVS: [u8; 4] = *b"BUVS";
const BASE: [u8; 4] = *b"BASE";

/// The texel a patch set carries: its path (relative to the patch file's folder where it could
/// be made so) and the BLAKE3 hash of its bytes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TexelRef {
    pub path: String,
    pub hash: [u8; 32],
}

/// The base mesh a patch set was mapped from, for a tint: its file (by path and hash, as the
/// texel), the one material its mapped faces share (an index into the materials vtex imports
/// from it), and `log2` of that material's texture texels per world unit over the faces.
#[derive(Debug, Clone, PartialEq)]
pub struct BaseRef {
    pub file: TexelRef,
    pub material: u32,
    pub lod: f32,
}

/// A patch set as stored. `base` and `patches.base_uvs` are written together, where the base
/// has UVs at every corner and its mapped faces share one material.
#[derive(Debug, Clone, PartialEq)]
pub struct PatchSet {
    pub patches: Patches,
    pub options: MapOptions,
    pub texel: TexelRef,
    pub base: Option<BaseRef>,
}

/// The bytes of a `.vpatch` file.
pub fn encode(set: &PatchSet) -> Result<Vec<u8>> {
    let p = &set.patches.patches;
    let f32s = |f: &dyn Fn(&Patch) -> Vec<f64>| -> Vec<u8> {
        put_f32(&p.iter().flat_map(f).map(|v| v as f32).collect::<Vec<_>>())
    };
    let positions = f32s(&|x| x.p.iter().flat_map(|v| v.to_array()).collect());
    let normals = f32s(&|x| x.n.iter().flat_map(|v| v.to_array()).collect());
    let heights = f32s(&|x| x.h.to_vec());
    let texcoords = f32s(&|x| x.st.iter().flat_map(|v| v.to_array()).collect());
    let faces = put_u32(&set.patches.faces);
    let flags = set.patches.flags.clone();
    let mut texel = set.texel.hash.to_vec();
    texel.extend_from_slice(set.texel.path.as_bytes());
    let base_uvs = put_f32(
        &set.patches
            .base_uvs
            .iter()
            .flat_map(|c| c.iter().flat_map(|v| v.to_array()))
            .map(|v| v as f32)
            .collect::<Vec<_>>(),
    );
    let base = set.base.as_ref().map(|b| {
        let mut out = b.file.hash.to_vec();
        out.extend_from_slice(&b.material.to_le_bytes());
        out.extend_from_slice(&b.lod.to_le_bytes());
        out.extend_from_slice(b.file.path.as_bytes());
        out
    });
    if set.base.is_some() && set.patches.base_uvs.len() != p.len() {
        return Err(Error::failure(
            "a patch set's base is written with its base UVs, one per patch (a bug)",
        ));
    }

    let o = &set.options;
    let mut fixed = Vec::with_capacity(FIXED_BYTES);
    fixed.extend_from_slice(&(p.len() as u64).to_le_bytes());
    fixed.extend_from_slice(&(set.patches.input_faces as u64).to_le_bytes());
    let comb = o.comb.unwrap_or(DVec3::ZERO);
    for v in [
        o.height,
        o.tiles.x,
        o.tiles.y,
        o.jitter,
        comb.x,
        comb.y,
        comb.z,
        o.height_var,
        o.crease_degrees,
    ] {
        fixed.extend_from_slice(&v.to_le_bytes());
    }
    fixed.extend_from_slice(&o.seed.to_le_bytes());
    debug_assert_eq!(fixed.len(), FIXED_BYTES);
    let mut flag_bits = 0;
    if set.patches.uses_uvs {
        flag_bits |= FLAG_UVS;
    }
    if o.comb.is_some() {
        flag_bits |= FLAG_COMB;
    }
    let mut sections: Vec<([u8; 4], &[u8])> = vec![
        (POSITIONS, &positions),
        (NORMALS, &normals),
        (HEIGHTS, &heights),
        (TEXCOORDS, &texcoords),
        (FACES, &faces),
        (PATCH_FLAGS, &flags),
        (TEXEL, &texel),
    ];
    if let Some(b) = &base {
        sections.push((BASE_UVS, &base_uvs));
        sections.push((BASE, b));
    }
    Writer {
        magic: MAGIC,
        version: VERSION,
        flags: flag_bits,
        fixed,
        sections,
    }
    .to_bytes()
}

fn le<const K: usize>(b: &[u8], at: usize) -> [u8; K] {
    let mut a = [0u8; K];
    a.copy_from_slice(&b[at..at + K]);
    a
}

/// Read a whole `.vpatch` file, every field checked.
pub fn decode(path: &Path, bytes: &[u8]) -> Result<PatchSet> {
    // Version 1 files are read as they are (they have no base sections).
    let version = match bytes.get(8..12) {
        Some(v) if v == 1u32.to_le_bytes() => 1,
        _ => VERSION,
    };
    let r = Reader::open(
        path,
        bytes,
        &MAGIC,
        "vtex patch set",
        version,
        HISTORY,
        FIXED_BYTES,
    )?;
    let f = r.fixed;
    let bad = |at: usize, why: String| {
        Error::input(
            path,
            Some(&format!("header, offset {:#x}", PREAMBLE_BYTES + at)),
            why,
        )
    };
    let n = u64::from_le_bytes(le(f, 0));
    let input_faces = u64::from_le_bytes(le(f, 8));
    // Every patch has 36 f32 values: the file must be able to hold them.
    if n > (bytes.len() as u64) * 64 || n > u32::MAX as u64 {
        return Err(bad(
            0,
            format!("{n} patches cannot fit in a file of {} bytes", bytes.len()),
        ));
    }
    // Decoding holds per patch its 36 f32 columns and the decoded patch (f64).
    if let Some(why) = crate::limits::memory_exceeded("patches", n, 500) {
        return Err(bad(0, why));
    }
    let n = n as usize;
    let g = |k: usize| f64::from_le_bytes(le(f, 16 + 8 * k));
    let comb = DVec3::new(g(4), g(5), g(6));
    let options = MapOptions {
        height: g(0),
        tiles: DVec2::new(g(1), g(2)),
        jitter: g(3),
        comb: (r.flags & FLAG_COMB != 0).then_some(comb),
        height_var: g(7),
        crease_degrees: g(8),
        seed: u64::from_le_bytes(le(f, 88)),
    };
    options.check().map_err(|e| bad(16, e.to_string()))?;
    let column = |id: &[u8; 4], width: usize| r.f32_column(id, n, width, "patches");
    let pos = column(&POSITIONS, 12)?;
    let nrm = column(&NORMALS, 12)?;
    let hgt = column(&HEIGHTS, 4)?;
    let tex = column(&TEXCOORDS, 8)?;
    let faces_raw = r.section(&FACES)?;
    let faces = get_u32(&faces_raw)
        .filter(|v| v.len() == n)
        .ok_or_else(|| r.section_error(&FACES, format!("expected {n} face indices")))?;
    if let Some(i) = faces.iter().position(|&x| x as u64 >= input_faces) {
        return Err(r.section_error(
            &FACES,
            format!("patch {i}: face {} >= {input_faces} input faces", faces[i]),
        ));
    }
    let flags = r.section(&PATCH_FLAGS)?;
    if flags.len() != n {
        return Err(r.section_error(&PATCH_FLAGS, format!("{} flags; expected {n}", flags.len())));
    }
    let texel = r.section(&TEXEL)?;
    if texel.len() < 32 {
        return Err(r.section_error(&TEXEL, "shorter than its 32-byte hash"));
    }
    let texel_path = std::str::from_utf8(&texel[32..])
        .map_err(|_| r.section_error(&TEXEL, "texel path is not UTF-8"))?;
    let columns = Columns {
        pos: &pos,
        nrm: &nrm,
        hgt: &hgt,
        tex: &tex,
    };
    let patches = (0..n)
        .map(|i| read_patch(&r, &columns, i))
        .collect::<Result<Vec<_>>>()?;
    check_coincident(&r, &patches)?;
    let mut hash = [0u8; 32];
    hash.copy_from_slice(&texel[..32]);
    let (base, base_uvs) = read_base(&r, n)?;
    Ok(PatchSet {
        patches: Patches {
            patches,
            faces,
            flags,
            input_faces: input_faces as usize,
            uses_uvs: r.flags & FLAG_UVS != 0,
            base_uvs,
        },
        options,
        texel: TexelRef {
            path: texel_path.to_string(),
            hash,
        },
        base,
    })
}

/// The optional base sections (version 2): both or neither, the UVs finite and bounded, the
/// level of detail finite.
fn read_base(r: &Reader, n: usize) -> Result<(Option<BaseRef>, Vec<[DVec2; 4]>)> {
    let has = |id: &[u8; 4]| r.sections.iter().any(|s| &s.id == id);
    match (has(&BASE_UVS), has(&BASE)) {
        (false, false) => return Ok((None, Vec::new())),
        (true, true) => {}
        _ => {
            return Err(r.section_error(
                &BASE,
                "sections BUVS and BASE come together: the file has one of them",
            ));
        }
    }
    let uvs = r.f32_column(&BASE_UVS, n, 8, "patches")?;
    if let Some(i) = uvs
        .iter()
        .position(|v| !v.is_finite() || v.abs() > MAX_COORDINATE as f32)
    {
        return Err(r.section_error(
            &BASE_UVS,
            format!(
                "patch {}: a base UV is not finite or beyond {MAX_COORDINATE:e}",
                i / 8
            ),
        ));
    }
    let base_uvs = uvs
        .chunks_exact(8)
        .map(|c| [0, 1, 2, 3].map(|k| DVec2::new(c[2 * k] as f64, c[2 * k + 1] as f64)))
        .collect();
    let raw = r.section(&BASE)?;
    if raw.len() < 40 {
        return Err(r.section_error(
            &BASE,
            "shorter than its 40 bytes of hash, material and level",
        ));
    }
    let material = u32::from_le_bytes(le(&raw, 32));
    let lod = f32::from_le_bytes(le(&raw, 36));
    if !lod.is_finite() {
        return Err(r.section_error(&BASE, format!("level of detail {lod} is not finite")));
    }
    let file = std::str::from_utf8(&raw[40..])
        .map_err(|_| r.section_error(&BASE, "base mesh path is not UTF-8"))?;
    let mut hash = [0u8; 32];
    hash.copy_from_slice(&raw[..32]);
    Ok((
        Some(BaseRef {
            file: TexelRef {
                path: file.to_string(),
                hash,
            },
            material,
            lod,
        }),
        base_uvs,
    ))
}

/// The decoded columns of a patch set: per patch 12 position, 12 normal, 4 height and 8
/// texture-coordinate values.
struct Columns<'a> {
    pos: &'a [f32],
    nrm: &'a [f32],
    hgt: &'a [f32],
    tex: &'a [f32],
}

/// Patch `i` of the columns, every value checked (unit normals, heights and coordinates in
/// range, at most `MAX_TILE_SPAN` tiles across).
fn read_patch(r: &Reader, c: &Columns, i: usize) -> Result<Patch> {
    let (pos, nrm, hgt, tex) = (c.pos, c.nrm, c.hgt, c.tex);
    let v3 =
        |c: &[f32], k: usize| DVec3::new(c[3 * k] as f64, c[3 * k + 1] as f64, c[3 * k + 2] as f64);
    let pc = &pos[12 * i..12 * i + 12];
    let nc = &nrm[12 * i..12 * i + 12];
    let normals = [0, 1, 2, 3].map(|k| v3(nc, k));
    if normals.iter().any(|n| (n.length() - 1.0).abs() > 1e-3) {
        return Err(r.section_error(
            &NORMALS,
            format!("patch {i}: a corner normal is not unit length"),
        ));
    }
    let h = [0, 1, 2, 3].map(|k| hgt[4 * i + k] as f64);
    if h.iter().any(|&x| !(0.0..=MAX_COORDINATE).contains(&x)) {
        return Err(r.section_error(
            &HEIGHTS,
            format!("patch {i}: a height is negative or above {MAX_COORDINATE:e}"),
        ));
    }
    let p = [0, 1, 2, 3].map(|k| v3(pc, k));
    if p.iter().any(|v| v.abs().max_element() > MAX_COORDINATE) {
        return Err(r.section_error(
            &POSITIONS,
            format!("patch {i}: a coordinate is above {MAX_COORDINATE:e}"),
        ));
    }
    let st =
        [0, 1, 2, 3].map(|k| DVec2::new(tex[8 * i + 2 * k] as f64, tex[8 * i + 2 * k + 1] as f64));
    let (lo, hi) = st
        .iter()
        .fold((st[0], st[0]), |(lo, hi), v| (lo.min(*v), hi.max(*v)));
    if lo.abs().max_element().max(hi.abs().max_element()) > MAX_COORDINATE
        || (hi - lo).max_element() > MAX_TILE_SPAN
    {
        return Err(r.section_error(
            &TEXCOORDS,
            format!(
                "patch {i}: texture coordinates {lo} .. {hi} span more than {MAX_TILE_SPAN} tiles"
            ),
        ));
    }
    Ok(Patch {
        p,
        n: normals,
        h,
        st,
    })
}

/// Coincident shells multiply the work of every ray through them (8100 copies of one patch
/// made a 24 x 24 render take 24 s): more than a few copies is not a surface.
fn check_coincident(r: &Reader, patches: &[Patch]) -> Result<()> {
    let mut copies: std::collections::HashMap<[u32; 12], u32> = std::collections::HashMap::new();
    for (i, p) in patches.iter().enumerate() {
        let key: [u32; 12] = std::array::from_fn(|k| (p.p[k / 3][k % 3] as f32).to_bits());
        let c = copies.entry(key).or_insert(0);
        *c += 1;
        if *c > MAX_COINCIDENT {
            return Err(r.section_error(
                &POSITIONS,
                format!("patch {i}: more than {MAX_COINCIDENT} patches have the same corners"),
            ));
        }
    }
    Ok(())
}

/// The path of `target` as seen from the folder `from_dir`, when both resolve; else `target`
/// as given.
pub fn relative_path(target: &Path, from_dir: &Path) -> String {
    let (Ok(t), Ok(f)) = (target.canonicalize(), from_dir.canonicalize()) else {
        return target.display().to_string();
    };
    let tc: Vec<_> = t.components().collect();
    let fc: Vec<_> = f.components().collect();
    let common = tc.iter().zip(&fc).take_while(|(a, b)| a == b).count();
    let mut out = std::path::PathBuf::new();
    for _ in common..fc.len() {
        out.push("..");
    }
    for c in &tc[common..] {
        out.push(c);
    }
    out.display().to_string()
}

/// The reference to a texel file for a patch set written at `output`: the texel is read and
/// decoded whole (every checksum and field checked), so a patch set never names a file that is
/// not a sound texel.
pub fn texel_ref(texel: &Path, output: &Path) -> Result<TexelRef> {
    let bytes = crate::io::read_input(texel)?;
    super::vtex::decode(texel, &bytes)?;
    Ok(file_ref(texel, &bytes, output))
}

/// A file named from the patch set `output`: its path relative to the patch set's folder
/// where it can be made so, and the BLAKE3 hash of its `bytes`.
pub fn file_ref(file: &Path, bytes: &[u8], output: &Path) -> TexelRef {
    let out_dir = match output.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    TexelRef {
        path: relative_path(file, out_dir),
        hash: *blake3::hash(bytes).as_bytes(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::build_patches;

    #[test]
    fn round_trip_is_exact_and_corruption_is_caught() {
        let mesh = crate::mesh::load(
            &Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/bases/torus.obj"),
        )
        .expect("loads");
        let options = MapOptions {
            height: 0.05,
            jitter: 0.1,
            comb: Some(DVec3::X),
            seed: 3,
            ..Default::default()
        };
        let (patches, _) = build_patches(&mesh, &options).expect("maps");
        assert!(!patches.base_uvs.is_empty(), "the torus has UVs");
        let mut set = PatchSet {
            patches,
            options,
            texel: TexelRef {
                path: "../lawn.vtex".into(),
                hash: [7; 32],
            },
            base: Some(BaseRef {
                file: TexelRef {
                    path: "torus.obj".into(),
                    hash: [9; 32],
                },
                material: 0,
                lod: 3.25,
            }),
        };
        let bytes = encode(&set).expect("encodes");
        let name = Path::new("t.vpatch");
        assert_eq!(decode(name, &bytes).expect("decodes"), set);
        // Without a base the base UVs are not written: they come back empty.
        let mut plain = set.clone();
        plain.base = None;
        let read = decode(name, &encode(&plain).expect("encodes")).expect("decodes");
        set.base = None;
        set.patches.base_uvs.clear();
        assert_eq!(read, set);
        let step = (bytes.len() / 120).max(1);
        for at in (0..bytes.len()).step_by(step) {
            assert_eq!(
                decode(name, &bytes[..at])
                    .expect_err("truncated")
                    .exit_code(),
                2
            );
            let mut b = bytes.clone();
            b[at] ^= 0x11;
            let e = decode(name, &b).expect_err("flipped");
            assert!(e.to_string().contains("offset"), "flip at {at}: {e}");
        }
    }

    #[test]
    fn relative_paths_walk_up_and_down() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let rel = relative_path(&root.join("fixtures/bases/hill.obj"), &root.join("formats"));
        assert_eq!(rel, "../fixtures/bases/hill.obj");
        assert_eq!(
            relative_path(Path::new("/no/such/file"), root),
            "/no/such/file"
        );
    }
}
