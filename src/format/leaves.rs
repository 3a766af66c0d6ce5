//! The leaves file (`.vleaf`, spec: `formats/vleaf.md`): the sparse output of `vtex voxelize`,
//! one column section per leaf field, on the shared container.

use super::columns::{get_sorted_u32, get_triangles, put_f32, put_sorted_u32, put_triangles};
use super::container::{Reader, Writer};
use crate::ellipsoid::StoredEllipsoid;
use crate::error::{Error, Result};
use crate::texel::leaves::{DensityMode, Leaf, Leaves, check_resolution};
use glam::DVec3;
use std::path::Path;

pub const MAGIC: [u8; 8] = *b"VTEXLEAF";
/// Version 1 ("leaves-1"): the first release.
pub const VERSION: u32 = 1;
pub const HISTORY: &str = "1 = leaves-1, the first";
pub const FIXED_BYTES: usize = 4 + 8 + 48 + 4 + 4;

pub use super::{FLAG_CYCLIC, FLAG_SOLID};

const KEYS: [u8; 4] = *b"KEYS";
const RHO: [u8; 4] = *b"RHO ";
const AREA: [u8; 4] = *b"AREA";
const ALBEDO: [u8; 4] = *b"ALBD";
const ROTATION: [u8; 4] = *b"ROTN";
const LENGTHS: [u8; 4] = *b"LENS";
/// Optional: the sample's triangles, for reference renders.
pub const SOURCE: [u8; 4] = *b"SRCT";

/// The bytes of a leaves file.
pub fn encode(leaves: &Leaves) -> Result<Vec<u8>> {
    let l = &leaves.leaves;
    let keys = put_sorted_u32(&l.iter().map(|x| x.key).collect::<Vec<_>>());
    let rho = put_f32(&l.iter().map(|x| x.rho).collect::<Vec<_>>());
    let area = put_f32(&l.iter().map(|x| x.area).collect::<Vec<_>>());
    let albedo = put_f32(&l.iter().flat_map(|x| x.albedo).collect::<Vec<_>>());
    let rotation = put_f32(
        &l.iter()
            .flat_map(|x| x.ellipsoid.rotation)
            .collect::<Vec<_>>(),
    );
    let lengths = put_f32(
        &l.iter()
            .flat_map(|x| x.ellipsoid.lengths)
            .collect::<Vec<_>>(),
    );
    let source = put_triangles(&leaves.source);
    let mut fixed = Vec::with_capacity(FIXED_BYTES);
    fixed.extend_from_slice(&leaves.resolution.to_le_bytes());
    fixed.extend_from_slice(&(l.len() as u64).to_le_bytes());
    for v in [leaves.bounds.0, leaves.bounds.1] {
        for a in 0..3 {
            fixed.extend_from_slice(&v[a].to_le_bytes());
        }
    }
    let density = match leaves.density {
        DensityMode::Area => 0u32,
        DensityMode::Coverage => 1,
    };
    fixed.extend_from_slice(&density.to_le_bytes());
    fixed.extend_from_slice(&0u32.to_le_bytes());
    let flags = super::texel_flags(leaves.cyclic, leaves.solid)
        | if leaves.alpha_cut {
            super::FLAG_ALPHA_CUT
        } else {
            0
        };
    Writer {
        magic: MAGIC,
        version: VERSION,
        flags,
        fixed,
        sections: vec![
            (KEYS, &keys),
            (RHO, &rho),
            (AREA, &area),
            (ALBEDO, &albedo),
            (ROTATION, &rotation),
            (LENGTHS, &lengths),
            (SOURCE, &source),
        ],
    }
    .to_bytes()
}

/// The header of a leaves file, without its sections.
pub struct LeavesHeader<'a> {
    pub reader: Reader<'a>,
    pub resolution: u32,
    pub count: u64,
    pub bounds: (DVec3, DVec3),
    pub density: DensityMode,
}

fn f64_at(b: &[u8], at: usize) -> f64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[at..at + 8]);
    f64::from_le_bytes(a)
}

/// Read and check the header of a leaves file.
pub fn open<'a>(path: &'a Path, bytes: &'a [u8]) -> Result<LeavesHeader<'a>> {
    let reader = Reader::open(
        path,
        bytes,
        &MAGIC,
        "vtex leaves",
        VERSION,
        HISTORY,
        FIXED_BYTES,
    )?;
    let f = reader.fixed;
    let bad = |at: usize, why: String| {
        Error::input(
            path,
            Some(&format!(
                "header, offset {:#x}",
                super::container::PREAMBLE_BYTES + at
            )),
            why,
        )
    };
    let resolution = u32::from_le_bytes([f[0], f[1], f[2], f[3]]);
    check_resolution(resolution).map_err(|e| bad(0, e.to_string()))?;
    let count = u64::from_le_bytes([f[4], f[5], f[6], f[7], f[8], f[9], f[10], f[11]]);
    let cells = (resolution as u64).pow(3);
    if count > cells {
        return Err(bad(
            4,
            format!("{count} leaves in a {resolution}^3 grid of {cells} voxels"),
        ));
    }
    // Decoding holds per leaf its key, five columns (12 f32) and the decoded leaf.
    if let Some(why) = crate::limits::memory_exceeded("leaves", count, 120) {
        return Err(bad(4, why));
    }
    let lo = DVec3::new(f64_at(f, 12), f64_at(f, 20), f64_at(f, 28));
    let hi = DVec3::new(f64_at(f, 36), f64_at(f, 44), f64_at(f, 52));
    if !(lo.is_finite() && hi.is_finite() && lo.cmplt(hi).all()) {
        return Err(bad(12, format!("bounds {lo} .. {hi} are not a box")));
    }
    let density = match u32::from_le_bytes([f[60], f[61], f[62], f[63]]) {
        0 => DensityMode::Area,
        1 => DensityMode::Coverage,
        d => return Err(bad(60, format!("unknown density mode {d}"))),
    };
    Ok(LeavesHeader {
        reader,
        resolution,
        count,
        bounds: (lo, hi),
        density,
    })
}

/// Read a whole leaves file, every field checked.
pub fn decode(path: &Path, bytes: &[u8]) -> Result<Leaves> {
    decode_sections(&open(path, bytes)?)
}

/// Read the sections of a file whose header `open` has checked.
pub fn decode_sections(h: &LeavesHeader) -> Result<Leaves> {
    let r = &h.reader;
    let n = h.count as usize;
    // A key is a varint of at most 5 bytes.
    let keys_raw = r.section_within(&KEYS, 5 * n as u64)?;
    let keys = get_sorted_u32(&keys_raw, n)
        .map_err(|(at, why)| r.section_error(&KEYS, format!("byte {at} of the data: {why}")))?;
    let column = |id: &[u8; 4], width: usize| r.f32_column(id, n, width, "leaves");
    let rho = column(&RHO, 1)?;
    let area = column(&AREA, 1)?;
    let albedo = column(&ALBEDO, 3)?;
    let rotation = column(&ROTATION, 4)?;
    let lengths = column(&LENGTHS, 3)?;
    let limit = (h.resolution as u64).pow(3);
    let mut leaves = Vec::with_capacity(n);
    for i in 0..n {
        let (x, y, z) = crate::texel::leaves::morton_decode(keys[i]);
        if (x.max(y).max(z) as u64) >= h.resolution as u64 || keys[i] as u64 >= limit {
            return Err(
                r.section_error(&KEYS, format!("leaf {i}: key {} outside the grid", keys[i]))
            );
        }
        let e = StoredEllipsoid {
            rotation: [
                rotation[4 * i],
                rotation[4 * i + 1],
                rotation[4 * i + 2],
                rotation[4 * i + 3],
            ],
            lengths: [lengths[3 * i], lengths[3 * i + 1], lengths[3 * i + 2]],
        };
        if !e.is_valid() {
            return Err(r.section_error(&ROTATION, format!("leaf {i}: invalid ellipsoid {e:?}")));
        }
        if !(rho[i].is_finite() && rho[i] >= 0.0) {
            return Err(r.section_error(
                &RHO,
                format!("leaf {i}: density {} is not finite and >= 0", rho[i]),
            ));
        }
        leaves.push(Leaf {
            key: keys[i],
            rho: rho[i],
            area: area[i],
            albedo: [albedo[3 * i], albedo[3 * i + 1], albedo[3 * i + 2]],
            ellipsoid: e,
        });
    }
    Ok(Leaves {
        resolution: h.resolution,
        bounds: h.bounds,
        cyclic: r.flags & FLAG_CYCLIC != 0,
        solid: r.flags & FLAG_SOLID != 0,
        alpha_cut: r.flags & super::FLAG_ALPHA_CUT != 0,
        density: h.density,
        leaves,
        source: read_source(r, &SOURCE)?,
    })
}

/// The optional source-triangle section: empty when absent.
pub fn read_source(r: &Reader, id: &[u8; 4]) -> Result<Vec<crate::texel::leaves::SourceTriangle>> {
    if !r.sections.iter().any(|s| &s.id == id) {
        return Ok(Vec::new());
    }
    // 48 bytes a triangle, within the memory budget.
    let raw = r.section_within(id, crate::limits::max_memory() / 2)?;
    get_triangles(&raw)
        .ok_or_else(|| r.section_error(id, "not a whole number of finite triangles (12 f32 each)"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::progress::Silent;
    use crate::voxelize::{VoxelizeOptions, voxelize};

    #[test]
    fn round_trip_is_exact_and_corruption_is_caught() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/samples/lawn.obj");
        let mesh = crate::mesh::load(&path).expect("fixture loads");
        let options = VoxelizeOptions {
            resolution: 32,
            cyclic: true,
            ..Default::default()
        };
        let (leaves, _) = voxelize(&mesh, &options, &Silent).expect("voxelizes");
        let bytes = encode(&leaves).expect("encodes");
        let name = Path::new("t.vleaf");
        assert_eq!(decode(name, &bytes).expect("decodes"), leaves);
        let step = (bytes.len() / 150).max(1);
        for at in (0..bytes.len()).step_by(step) {
            let e = decode(name, &bytes[..at]).expect_err("truncated file decoded");
            assert_eq!(e.exit_code(), 2);
            let mut b = bytes.clone();
            b[at] ^= 0x21;
            let e = decode(name, &b).expect_err("flipped file decoded");
            assert!(e.to_string().contains("offset"), "flip at {at}: {e}");
        }
    }
}
