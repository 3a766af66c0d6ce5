//! The `.vtex` file (spec: `formats/vtex.md`): a filtered octree, bincode (2.0, fixed-width
//! little-endian integers) inside zstd sections on the shared container. Ellipsoids and albedo
//! are quantised to 16 bits (the bound is measured in the tests and stated in the spec); density
//! stays f32 so that filtered means are exact.

use super::container::{PREAMBLE_BYTES, Reader, Writer};
use crate::ellipsoid::{Ellipsoid, StoredEllipsoid};
use crate::error::{Error, Result};
use crate::texel::leaves::check_resolution;
use crate::texel::octree::{FilterRule, Octree, Voxel, first_children};
use crate::texel::{Phong, Texel};
use bincode::{Decode, Encode};
use glam::{DMat3, DQuat, DVec3};
use std::f64::consts::PI;
use std::path::Path;

pub const MAGIC: [u8; 8] = *b"VTEXOCTR";
/// Version 1 ("octree-1"): the first release.
pub const VERSION: u32 = 1;
pub const HISTORY: &str = "1 = octree-1, the first";
pub const FIXED_BYTES: usize = 100;

pub use super::{FLAG_CYCLIC, FLAG_SOLID};

pub const LEVELS: [u8; 4] = *b"LVLS";
pub const MASKS: [u8; 4] = *b"MASK";
pub const RHO: [u8; 4] = *b"RHO ";
pub const ALBEDO: [u8; 4] = *b"ALBD";
pub const ROTATION: [u8; 4] = *b"ROTN";
pub const SIGMA: [u8; 4] = *b"SIGM";
/// Optional: the sample's triangles, for reference renders.
pub const SOURCE: [u8; 4] = *b"SRCT";
/// Optional: per-node occlusion factors (1 where absent).
pub const OCCLUSION: [u8; 4] = *b"KOCC";
/// Optional: per-node calibrated extinction `E` (6 x f32, all zero where not calibrated).
pub const EXTINCTION: [u8; 4] = *b"KEXT";

/// Raw bytes one stored node costs in the sections vtex writes (mask 1, rho 4, albedo 6,
/// rotation 8, sigma 6, occlusion factor 4).
pub const NODE_BYTES: usize = 29;
/// Largest apparent surface along a principal axis of a normalised ellipsoid (mean of 3 is 1).
const SIGMA_MAX: f64 = 3.0;

fn config() -> impl bincode::config::Config {
    bincode::config::standard()
        .with_little_endian()
        .with_fixed_int_encoding()
        .with_limit::<{ 1 << 33 }>()
}

fn encode_vec<T: Encode>(v: &[T]) -> Result<Vec<u8>> {
    bincode::encode_to_vec(v, config()).map_err(|e| Error::failure(format!("bincode: {e}")))
}

/// Decode a bincode `Vec<T>` of exactly `count` elements of `elem_bytes` each. The length prefix
/// is checked against `count` (already validated) before bincode sees it, so no allocation is
/// sized from the file.
fn decode_vec<T: Decode<()>>(
    r: &Reader,
    id: &[u8; 4],
    count: usize,
    elem_bytes: usize,
) -> Result<Vec<T>> {
    let want = 8 + count * elem_bytes;
    let bytes = r.section_within(id, want as u64)?;
    if bytes.len() != want {
        return Err(r.section_error(
            id,
            format!("{} bytes; expected {want} for {count} values", bytes.len()),
        ));
    }
    let mut prefix = [0u8; 8];
    prefix.copy_from_slice(&bytes[..8]);
    let len = u64::from_le_bytes(prefix);
    if len != count as u64 {
        return Err(r.section_error(id, format!("holds {len} values; expected {count}")));
    }
    let (v, used): (Vec<T>, usize) = bincode::decode_from_slice(&bytes, config())
        .map_err(|e| r.section_error(id, format!("bincode: {e}")))?;
    if used != bytes.len() {
        return Err(r.section_error(id, "trailing bytes"));
    }
    Ok(v)
}

/// The `KEXT` section: at most `n` (node, `E`) pairs of 28 bytes, nodes strictly increasing and
/// below `n`, `E` finite with a non-negative diagonal. The count is checked against the section's
/// size and `n` before anything is allocated.
fn decode_calibrated(r: &Reader, n: usize) -> Result<Vec<(u32, [f32; 6])>> {
    const ELEM: usize = 28;
    let bytes = r.section_within(&EXTINCTION, (8 + n * ELEM) as u64)?;
    if bytes.len() < 8 || (bytes.len() - 8) % ELEM != 0 {
        return Err(r.section_error(
            &EXTINCTION,
            format!("{} bytes: not 8 + 28 x entries", bytes.len()),
        ));
    }
    let count = (bytes.len() - 8) / ELEM;
    let e: Vec<(u32, [f32; 6])> = decode_vec(r, &EXTINCTION, count, ELEM)?;
    for (k, (node, m)) in e.iter().enumerate() {
        if *node as usize >= n || (k > 0 && e[k - 1].0 >= *node) {
            return Err(r.section_error(
                &EXTINCTION,
                format!("entry {k}: node {node} is not increasing and below {n}"),
            ));
        }
        if !(m.iter().all(|x| x.is_finite()) && m[..3].iter().all(|&d| d >= 0.0)) {
            return Err(r.section_error(
                &EXTINCTION,
                format!("node {node}: extinction {m:?} is not a finite matrix with a non-negative diagonal"),
            ));
        }
    }
    Ok(e)
}

fn unorm16(x: f64, max: f64) -> u16 {
    ((x / max).clamp(0.0, 1.0) * 65535.0).round() as u16
}

fn snorm16(x: f64) -> i16 {
    (x.clamp(-1.0, 1.0) * 32767.0).round() as i16
}

/// The quantised ellipsoid: rotation as snorm16 quaternion (w >= 0), and the apparent surfaces
/// along the axes (mean 1, in [0, 3]) as unorm16.
pub fn quantise_ellipsoid(e: &StoredEllipsoid) -> ([i16; 4], [u16; 3]) {
    let el = e.to_ellipsoid();
    let q = DQuat::from_mat3(&el.basis).normalize();
    let q = if q.w < 0.0 { -q } else { q };
    let sigma = el.normalised().axis_areas() * PI;
    (
        [snorm16(q.x), snorm16(q.y), snorm16(q.z), snorm16(q.w)],
        [
            unorm16(sigma.x, SIGMA_MAX),
            unorm16(sigma.y, SIGMA_MAX),
            unorm16(sigma.z, SIGMA_MAX),
        ],
    )
}

pub fn dequantise_ellipsoid(rot: [i16; 4], sigma: [u16; 3]) -> Option<StoredEllipsoid> {
    let q = DQuat::from_xyzw(
        rot[0] as f64 / 32767.0,
        rot[1] as f64 / 32767.0,
        rot[2] as f64 / 32767.0,
        rot[3] as f64 / 32767.0,
    );
    if q.length() < 0.5 {
        return None;
    }
    let basis = DMat3::from_quat(q.normalize());
    let p =
        DVec3::new(sigma[0] as f64, sigma[1] as f64, sigma[2] as f64) * (SIGMA_MAX / 65535.0 / PI);
    if p.max_element() <= 0.0 {
        return None;
    }
    Some(
        Ellipsoid::from_axis_areas(basis, p)
            .normalised()
            .to_stored(),
    )
}

/// The bytes of a `.vtex` file.
pub fn encode(texel: &Texel) -> Result<Vec<u8>> {
    let t = &texel.octree;
    let n = t.nodes.len();
    let mut albedo = Vec::with_capacity(3 * n);
    let mut rotation = Vec::with_capacity(4 * n);
    let mut sigma = Vec::with_capacity(3 * n);
    for v in &t.nodes {
        albedo.extend(v.albedo.map(|a| unorm16(a as f64, 1.0)));
        let (r, s) = quantise_ellipsoid(&v.ellipsoid);
        rotation.extend(r);
        sigma.extend(s);
    }
    let rho: Vec<f32> = t.nodes.iter().map(|v| v.rho).collect();
    let levels = encode_vec(&t.level_counts)?;
    let masks = encode_vec(&t.masks)?;
    let rho = encode_vec(&rho)?;
    let albedo = encode_vec(&albedo)?;
    let rotation = encode_vec(&rotation)?;
    let sigma = encode_vec(&sigma)?;
    let source = super::columns::put_triangles(&t.source);
    let occlusion = encode_vec(&t.occlusion)?;
    let extinction = encode_vec(&t.extinction)?;

    let mut fixed = Vec::with_capacity(FIXED_BYTES);
    fixed.extend_from_slice(&t.resolution.to_le_bytes());
    fixed.extend_from_slice(&(t.levels() as u32).to_le_bytes());
    fixed.extend_from_slice(&(n as u64).to_le_bytes());
    fixed.extend_from_slice(&t.leaf_count.to_le_bytes());
    for v in [t.bounds.0, t.bounds.1] {
        for a in 0..3 {
            fixed.extend_from_slice(&v[a].to_le_bytes());
        }
    }
    fixed.extend_from_slice(&t.rule.code().to_le_bytes());
    fixed.extend_from_slice(&t.tolerance.to_le_bytes());
    for c in [texel.phong.kd, texel.phong.ks, texel.phong.shininess] {
        fixed.extend_from_slice(&c.to_le_bytes());
    }
    fixed.extend_from_slice(&0u32.to_le_bytes());
    debug_assert_eq!(fixed.len(), FIXED_BYTES);
    let flags = super::texel_flags(t.cyclic, t.solid);
    let mut sections: Vec<([u8; 4], &[u8])> = vec![
        (LEVELS, &levels),
        (MASKS, &masks),
        (RHO, &rho),
        (ALBEDO, &albedo),
        (ROTATION, &rotation),
        (SIGMA, &sigma),
        (SOURCE, &source),
        (OCCLUSION, &occlusion),
    ];
    if !t.extinction.is_empty() {
        sections.push((EXTINCTION, &extinction));
    }
    Writer {
        magic: MAGIC,
        version: VERSION,
        flags,
        fixed,
        sections,
    }
    .to_bytes()
}

/// The header fields of a `.vtex` file.
pub struct VtexHeader<'a> {
    pub reader: Reader<'a>,
    pub resolution: u32,
    pub levels: u32,
    pub node_count: u64,
    pub leaf_count: u64,
    pub bounds: (DVec3, DVec3),
    pub rule: FilterRule,
    pub tolerance: f64,
    pub phong: Phong,
}

fn le<const K: usize>(b: &[u8], at: usize) -> [u8; K] {
    let mut a = [0u8; K];
    a.copy_from_slice(&b[at..at + K]);
    a
}

/// Read and check the header of a `.vtex` file.
pub fn open<'a>(path: &'a Path, bytes: &'a [u8]) -> Result<VtexHeader<'a>> {
    let reader = Reader::open(
        path,
        bytes,
        &MAGIC,
        "vtex texel",
        VERSION,
        HISTORY,
        FIXED_BYTES,
    )?;
    let f = reader.fixed;
    let bad = |at: usize, why: String| {
        Error::input(
            path,
            Some(&format!("header, offset {:#x}", PREAMBLE_BYTES + at)),
            why,
        )
    };
    let resolution = u32::from_le_bytes(le(f, 0));
    check_resolution(resolution).map_err(|e| bad(0, e.to_string()))?;
    let levels = u32::from_le_bytes(le(f, 4));
    let want_levels = resolution.trailing_zeros() + 1;
    if levels != want_levels {
        return Err(bad(
            4,
            format!("{levels} levels; a {resolution}^3 texel has {want_levels}"),
        ));
    }
    let node_count = u64::from_le_bytes(le(f, 8));
    let leaf_count = u64::from_le_bytes(le(f, 16));
    let cells = (resolution as u64).pow(3);
    // A full octree of N^3 leaves has fewer than N^3 * 8 / 7 + 1 nodes.
    if node_count == 0 || node_count > cells / 7 * 8 + 2 {
        return Err(bad(
            8,
            format!("{node_count} nodes is impossible for a {resolution}^3 texel"),
        ));
    }
    if leaf_count > cells {
        return Err(bad(
            16,
            format!("{leaf_count} leaves in a {resolution}^3 grid"),
        ));
    }
    // What decoding and rendering hold per node: the decoded voxel, its mask, first-child and
    // occlusion entries, and the renderer's 64-byte node with its 8-byte topology.
    if let Some(why) = crate::limits::memory_exceeded("nodes", node_count, 160) {
        return Err(bad(8, why));
    }
    let lo = DVec3::from_array([0, 8, 16].map(|k| f64::from_le_bytes(le(f, 24 + k))));
    let hi = DVec3::from_array([0, 8, 16].map(|k| f64::from_le_bytes(le(f, 48 + k))));
    if !(lo.is_finite() && hi.is_finite() && lo.cmplt(hi).all()) {
        return Err(bad(24, format!("bounds {lo} .. {hi} are not a box")));
    }
    let code = u32::from_le_bytes(le(f, 72));
    let rule = FilterRule::from_code(code)
        .ok_or_else(|| bad(72, format!("unknown filter rule {code}")))?;
    let tolerance = f64::from_le_bytes(le(f, 76));
    if !(tolerance >= 0.0 && tolerance.is_finite()) {
        return Err(bad(
            76,
            format!("tolerance {tolerance} is not a finite number >= 0"),
        ));
    }
    let phong = Phong {
        kd: f32::from_le_bytes(le(f, 84)),
        ks: f32::from_le_bytes(le(f, 88)),
        shininess: f32::from_le_bytes(le(f, 92)),
    };
    if ![phong.kd, phong.ks, phong.shininess]
        .iter()
        .all(|c| c.is_finite() && *c >= 0.0)
    {
        return Err(bad(
            84,
            format!("Phong coefficients {phong:?} must be finite and >= 0"),
        ));
    }
    Ok(VtexHeader {
        reader,
        resolution,
        levels,
        node_count,
        leaf_count,
        bounds: (lo, hi),
        rule,
        tolerance,
        phong,
    })
}

/// Read a whole `.vtex` file, every field checked.
pub fn decode(path: &Path, bytes: &[u8]) -> Result<Texel> {
    decode_sections(&open(path, bytes)?)
}

/// Read the sections of a file whose header `open` has checked.
pub fn decode_sections(h: &VtexHeader) -> Result<Texel> {
    let r = &h.reader;
    let n = h.node_count as usize;
    let level_counts: Vec<u32> = decode_vec(r, &LEVELS, h.levels as usize, 4)?;
    let total: u64 = level_counts.iter().map(|&c| c as u64).sum();
    if total != h.node_count || level_counts[0] != 1 {
        return Err(r.section_error(
            &LEVELS,
            format!(
                "level counts {level_counts:?} do not add up to {} nodes with one root",
                h.node_count
            ),
        ));
    }
    let masks: Vec<u8> = decode_vec(r, &MASKS, n, 1)?;
    // Each level's masks must announce exactly the next level's nodes; leaves have none.
    let mut start = 0usize;
    for (l, &c) in level_counts.iter().enumerate() {
        let end = start + c as usize;
        let children: u64 = masks[start..end]
            .iter()
            .map(|m| m.count_ones() as u64)
            .sum();
        let want = level_counts.get(l + 1).copied().unwrap_or(0) as u64;
        if children != want {
            return Err(r.section_error(
                &MASKS,
                format!(
                    "level {l} masks announce {children} children; level {} has {want}",
                    l + 1
                ),
            ));
        }
        start = end;
    }
    let rho: Vec<f32> = decode_vec(r, &RHO, n, 4)?;
    let albedo: Vec<u16> = decode_vec(r, &ALBEDO, 3 * n, 2)?;
    let rotation: Vec<i16> = decode_vec(r, &ROTATION, 4 * n, 2)?;
    let sigma: Vec<u16> = decode_vec(r, &SIGMA, 3 * n, 2)?;
    let mut nodes = Vec::with_capacity(n);
    for i in 0..n {
        if !(rho[i].is_finite() && rho[i] >= 0.0) {
            return Err(r.section_error(
                &RHO,
                format!("node {i}: density {} is not finite and >= 0", rho[i]),
            ));
        }
        let e = dequantise_ellipsoid(
            [
                rotation[4 * i],
                rotation[4 * i + 1],
                rotation[4 * i + 2],
                rotation[4 * i + 3],
            ],
            [sigma[3 * i], sigma[3 * i + 1], sigma[3 * i + 2]],
        )
        .ok_or_else(|| r.section_error(&ROTATION, format!("node {i}: degenerate ellipsoid")))?;
        nodes.push(Voxel {
            rho: rho[i],
            albedo: [0, 1, 2].map(|k| albedo[3 * i + k] as f32 / 65535.0),
            ellipsoid: e,
        });
    }
    let first_child = first_children(&masks);
    let occlusion: Vec<f32> = if r.sections.iter().any(|s| s.id == OCCLUSION) {
        let k: Vec<f32> = decode_vec(r, &OCCLUSION, n, 4)?;
        if let Some(i) = k.iter().position(|x| !(*x > 0.0 && *x <= 1.0)) {
            return Err(r.section_error(
                &OCCLUSION,
                format!("node {i}: occlusion factor {} is not in (0, 1]", k[i]),
            ));
        }
        k
    } else {
        vec![1.0; n]
    };
    let extinction = if r.sections.iter().any(|s| s.id == EXTINCTION) {
        decode_calibrated(r, n)?
    } else {
        Vec::new()
    };
    Ok(Texel {
        octree: Octree {
            resolution: h.resolution,
            cyclic: r.flags & FLAG_CYCLIC != 0,
            solid: r.flags & FLAG_SOLID != 0,
            bounds: h.bounds,
            rule: h.rule,
            tolerance: h.tolerance,
            leaf_count: h.leaf_count,
            level_counts,
            masks,
            nodes,
            first_child,
            source: super::leaves::read_source(r, &SOURCE)?,
            occlusion,
            extinction,
        },
        phong: h.phong,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Rng;

    /// The quantisation bound stated in `formats/vtex.md`: apparent surface within 1e-3 in every
    /// direction (measured worst over these 40,000 samples: 1.4e-4, from the snorm16 rotation,
    /// ~3e-5 rad, times the largest apparent surface, 3, plus the unorm16 step of 4.6e-5).
    #[test]
    fn ellipsoid_quantisation_error_is_bounded() {
        let mut rng = Rng::new(31);
        let mut worst = 0.0f64;
        for k in 0..5000 {
            let a = rng.unit_vector();
            let b = rng.unit_vector().cross(a).normalize();
            let basis = DMat3::from_cols(a, b, a.cross(b));
            // Include extreme discs and needles (ratio up to the 1e-3 floor).
            let p = if k % 3 == 0 {
                DVec3::new(1.0, 1e-3, 1e-3)
            } else if k % 3 == 1 {
                DVec3::new(1.0, 1.0, 1e-3)
            } else {
                DVec3::new(
                    rng.range(1e-3, 1.0),
                    rng.range(1e-3, 1.0),
                    rng.range(1e-3, 1.0),
                )
            };
            let e = Ellipsoid::from_axis_areas(basis, p).normalised();
            let (r, s) = quantise_ellipsoid(&e.to_stored());
            let back = dequantise_ellipsoid(r, s).expect("valid").to_ellipsoid();
            for _ in 0..8 {
                let w = rng.unit_vector();
                worst = worst.max((e.projected_area(w) - back.projected_area(w)).abs());
            }
        }
        assert!(worst < 1e-3, "worst apparent-surface error {worst}");
    }
}

#[cfg(test)]
mod corruption {
    use super::*;
    use crate::filter::{BuildOptions, bake};
    use crate::voxelize::VoxelizeOptions;

    fn texel_bytes() -> (Texel, Vec<u8>) {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/samples/buildings.obj");
        let mesh = crate::mesh::load(&path).expect("fixture loads");
        let options = VoxelizeOptions {
            resolution: 16,
            ..Default::default()
        };
        let (octree, _) = bake(&mesh, &options, &BuildOptions::default()).expect("bakes");
        let texel = Texel {
            octree,
            phong: Phong::default(),
        };
        let bytes = encode(&texel).expect("encodes");
        (texel, bytes)
    }

    /// Recompute the header checksum after editing a header field, so the field's own check
    /// is what answers.
    fn reseal(bytes: &mut [u8]) {
        let header = u32::from_le_bytes(bytes[12..16].try_into().expect("4 bytes")) as usize;
        let sum = blake3::hash(&bytes[..header - 16]);
        bytes[header - 16..header].copy_from_slice(&sum.as_bytes()[..16]);
    }

    fn error_of(bytes: &[u8]) -> String {
        match decode(Path::new("t.vtex"), bytes) {
            Ok(_) => panic!("corrupt file decoded"),
            Err(e) => {
                assert_eq!(e.exit_code(), 2);
                e.to_string()
            }
        }
    }

    #[test]
    fn round_trip_is_within_the_quantisation_bound() {
        let (texel, bytes) = texel_bytes();
        let back = decode(Path::new("t.vtex"), &bytes).expect("decodes");
        let (a, b) = (&texel.octree, &back.octree);
        assert_eq!(a.level_counts, b.level_counts);
        assert_eq!(a.masks, b.masks);
        assert_eq!(a.first_child, b.first_child);
        assert_eq!(
            (a.resolution, a.rule, a.leaf_count, a.bounds),
            (b.resolution, b.rule, b.leaf_count, b.bounds)
        );
        assert_eq!(texel.phong, back.phong);
        let dirs = crate::math::hemisphere_directions(16);
        for (x, y) in a.nodes.iter().zip(&b.nodes) {
            assert_eq!(
                x.rho.to_bits(),
                y.rho.to_bits(),
                "density is stored exactly"
            );
            for i in 0..3 {
                assert!((x.albedo[i] - y.albedo[i]).abs() <= 0.5 / 65535.0 + 1e-7);
            }
            let (ex, ey) = (x.ellipsoid.to_ellipsoid(), y.ellipsoid.to_ellipsoid());
            for &w in &dirs {
                assert!((ex.projected_area(w) - ey.projected_area(w)).abs() < 1e-3);
            }
        }
        // Deterministic bytes.
        assert_eq!(encode(&texel).expect("encodes"), bytes);
    }

    #[test]
    fn truncation_at_any_length_is_an_error() {
        let (_, bytes) = texel_bytes();
        let step = (bytes.len() / 97).max(1);
        for len in (0..bytes.len())
            .step_by(step)
            .chain([7, 27, 100, bytes.len() - 1])
        {
            let e = error_of(&bytes[..len]);
            assert!(e.starts_with("t.vtex:"), "{e}");
        }
    }

    #[test]
    fn flipped_bytes_anywhere_are_errors_naming_a_place() {
        let (_, bytes) = texel_bytes();
        let step = (bytes.len() / 211).max(1);
        for at in (0..bytes.len()).step_by(step) {
            let mut b = bytes.clone();
            b[at] ^= 0x5a;
            let e = error_of(&b);
            assert!(e.contains("offset"), "flip at {at}: {e}");
        }
    }

    #[test]
    fn wrong_magic_and_version_are_named() {
        let (_, bytes) = texel_bytes();
        let mut b = bytes.clone();
        b[..8].copy_from_slice(b"VTEXLEAF");
        assert!(error_of(&b).contains("expected magic"), "{}", error_of(&b));
        let mut b = bytes.clone();
        b[8..12].copy_from_slice(&7u32.to_le_bytes());
        let e = error_of(&b);
        assert!(
            e.contains("version 7 is not supported") && e.contains("reads version 1"),
            "{e}"
        );
    }

    #[test]
    fn absurd_header_counts_are_refused_before_allocation() {
        let (_, bytes) = texel_bytes();
        // node count at fixed offset 8 (file offset 36), resealed so the count itself is checked.
        for count in [0u64, u64::MAX, 1 << 40] {
            let mut b = bytes.clone();
            b[36..44].copy_from_slice(&count.to_le_bytes());
            reseal(&mut b);
            let e = error_of(&b);
            assert!(e.contains("nodes is impossible"), "{e}");
        }
        // A plausible but wrong count: the sections' sizes disagree with it.
        let mut b = bytes.clone();
        let n = u64::from_le_bytes(b[36..44].try_into().expect("8 bytes"));
        b[36..44].copy_from_slice(&(n + 1).to_le_bytes());
        reseal(&mut b);
        assert!(error_of(&b).contains("section"), "{}", error_of(&b));
        // Section count and sizes.
        let mut b = bytes.clone();
        b[20..24].copy_from_slice(&1000u32.to_le_bytes());
        assert!(error_of(&b).contains("sections"));
        let mut b = bytes.clone();
        let raw_len_at = 28 + FIXED_BYTES + 24; // first section's raw_len
        b[raw_len_at..raw_len_at + 8].copy_from_slice(&u64::MAX.to_le_bytes());
        reseal(&mut b);
        assert!(
            error_of(&b).contains("implausible section size"),
            "{}",
            error_of(&b)
        );
        let mut b = bytes.clone();
        b[28..32].copy_from_slice(&12u32.to_le_bytes()); // resolution 12
        reseal(&mut b);
        assert!(error_of(&b).contains("power of two"), "{}", error_of(&b));
    }
}
