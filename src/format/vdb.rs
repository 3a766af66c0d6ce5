//! OpenVDB files (`formats/vdb.md`), written uncompressed: file format 224 (OpenVDB 6 to 12
//! read it), one `Tree_float_5_4_3` or `Tree_vec3s_5_4_3` grid per channel, a root with one
//! 4096^3 internal node per occupied region, 128^3 internal nodes below it and 8^3 leaves; no
//! tiles, background zero, every stored voxel active. No Rust crate writes VDB, so this module
//! does, from the format as OpenVDB's `io` writes it (`Archive::writeGrid`, `RootNode`,
//! `InternalNode` and `LeafNode::writeTopology/writeBuffers`, `writeCompressedValues` with no
//! compression: one metadata byte 6, "all values", then the raw values).

use glam::DVec3;
use std::collections::BTreeMap;

/// OpenVDB's magic number, file format version and the library version written.
pub const MAGIC: u64 = 0x5644_4220;
pub const FILE_VERSION: u32 = 224;
pub const LIBRARY_VERSION: (u32, u32) = (10, 0);

/// A voxel value type OpenVDB knows.
pub trait Value: Copy + PartialEq {
    /// The tree type name (`Tree_float_5_4_3`).
    const TREE: &'static str;
    const ZERO: Self;
    fn put(&self, out: &mut Vec<u8>);
}

impl Value for f32 {
    const TREE: &'static str = "Tree_float_5_4_3";
    const ZERO: f32 = 0.0;
    fn put(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.to_le_bytes());
    }
}

impl Value for [f32; 3] {
    const TREE: &'static str = "Tree_vec3s_5_4_3";
    const ZERO: [f32; 3] = [0.0; 3];
    fn put(&self, out: &mut Vec<u8>) {
        for c in self {
            out.extend_from_slice(&c.to_le_bytes());
        }
    }
}

/// One grid: active voxels at non-negative integer coordinates (below 2^30), and the index to
/// world map `world = translation + voxel_size * ijk` (voxel centres at integer `ijk`).
pub struct Grid<V: Value> {
    pub name: String,
    /// OpenVDB's grid class: `fog volume` for densities, `unknown` otherwise.
    pub class: &'static str,
    pub voxels: Vec<([u32; 3], V)>,
    pub voxel_size: DVec3,
    pub translation: DVec3,
}

/// A grid of either value type, for a file holding both.
pub enum AnyGrid {
    Float(Grid<f32>),
    Vec3(Grid<[f32; 3]>),
}

/// Leaves of one 128^3 node, by their index in it.
type Node4<V> = BTreeMap<u32, Box<[Option<V>; 512]>>;
/// 128^3 nodes of one 4096^3 node, by index; the 4096^3 nodes by origin.
type Tree<V> = BTreeMap<[i32; 3], BTreeMap<u32, Node4<V>>>;

fn tree<V: Value>(voxels: &[([u32; 3], V)]) -> Tree<V> {
    let mut t: Tree<V> = BTreeMap::new();
    for &(c, v) in voxels {
        let origin = c.map(|x| (x & !4095) as i32);
        let n4 = ((c[0] & 4095) >> 7) << 10 | ((c[1] & 4095) >> 7) << 5 | ((c[2] & 4095) >> 7);
        let leaf = ((c[0] & 127) >> 3) << 8 | ((c[1] & 127) >> 3) << 4 | ((c[2] & 127) >> 3);
        let voxel = (c[0] & 7) << 6 | (c[1] & 7) << 3 | (c[2] & 7);
        let leaves = t.entry(origin).or_default().entry(n4).or_default();
        leaves.entry(leaf).or_insert_with(|| Box::new([None; 512]))[voxel as usize] = Some(v);
    }
    t
}

fn put_u32(out: &mut Vec<u8>, v: u32) {
    out.extend_from_slice(&v.to_le_bytes());
}

fn put_string(out: &mut Vec<u8>, s: &str) {
    put_u32(out, s.len() as u32);
    out.extend_from_slice(s.as_bytes());
}

fn put_dvec3(out: &mut Vec<u8>, v: DVec3) {
    for c in v.to_array() {
        out.extend_from_slice(&c.to_le_bytes());
    }
}

/// A bit mask of `bits` bits from the set indices, as OpenVDB's `NodeMask::save` writes it
/// (64-bit words, least significant bit first).
fn put_mask(out: &mut Vec<u8>, bits: usize, on: impl Iterator<Item = u32>) {
    let mut words = vec![0u64; bits / 64];
    for i in on {
        words[i as usize / 64] |= 1 << (i % 64);
    }
    for w in words {
        out.extend_from_slice(&w.to_le_bytes());
    }
}

/// Metadata values, each with its type name and its size-prefixed bytes.
enum Meta<'a> {
    Str(&'a str),
    Bool(bool),
    Int64(i64),
    Vec3i([i32; 3]),
}

fn put_metadata(out: &mut Vec<u8>, entries: &[(&str, Meta)]) {
    put_u32(out, entries.len() as u32);
    // OpenVDB keeps metadata in a map sorted by name.
    let mut sorted: Vec<&(&str, Meta)> = entries.iter().collect();
    sorted.sort_by_key(|(name, _)| *name);
    for (name, value) in sorted {
        put_string(out, name);
        match value {
            Meta::Str(s) => {
                put_string(out, "string");
                put_string(out, s);
            }
            Meta::Bool(b) => {
                put_string(out, "bool");
                put_u32(out, 1);
                out.push(*b as u8);
            }
            Meta::Int64(v) => {
                put_string(out, "int64");
                put_u32(out, 8);
                out.extend_from_slice(&v.to_le_bytes());
            }
            Meta::Vec3i(v) => {
                put_string(out, "vec3i");
                put_u32(out, 12);
                for c in v {
                    out.extend_from_slice(&c.to_le_bytes());
                }
            }
        }
    }
}

/// "All values follow, uncompressed" (OpenVDB's `NO_MASK_AND_ALL_VALS`).
const ALL_VALUES: u8 = 6;

fn put_values<V: Value>(out: &mut Vec<u8>, count: usize, value: impl Fn(usize) -> V) {
    out.push(ALL_VALUES);
    for i in 0..count {
        value(i).put(out);
    }
}

/// Append one grid (its descriptor, then the grid) at the end of `out`, the file so far.
fn put_grid<V: Value>(out: &mut Vec<u8>, g: &Grid<V>) {
    put_string(out, &g.name);
    put_string(out, V::TREE);
    put_string(out, ""); // no instance parent
    let positions = out.len();
    out.extend_from_slice(&[0u8; 24]);
    let grid_pos = out.len() as u64;
    put_u32(out, 0); // compression: none

    let (lo, hi) = g
        .voxels
        .iter()
        .fold(([i32::MAX; 3], [i32::MIN; 3]), |(lo, hi), (c, _)| {
            let c = c.map(|x| x as i32);
            (
                [lo[0].min(c[0]), lo[1].min(c[1]), lo[2].min(c[2])],
                [hi[0].max(c[0]), hi[1].max(c[1]), hi[2].max(c[2])],
            )
        });
    let (lo, hi) = if g.voxels.is_empty() {
        ([0; 3], [0; 3])
    } else {
        (lo, hi)
    };
    let mut meta = vec![
        ("class", Meta::Str(g.class)),
        ("file_bbox_min", Meta::Vec3i(lo)),
        ("file_bbox_max", Meta::Vec3i(hi)),
        ("file_voxel_count", Meta::Int64(g.voxels.len() as i64)),
        ("is_saved_as_half_float", Meta::Bool(false)),
        ("name", Meta::Str(&g.name)),
    ];
    if V::TREE.contains("vec3") {
        meta.push(("vector_type", Meta::Str("invariant")));
    }
    put_metadata(out, &meta);

    put_string(out, "ScaleTranslateMap");
    let s = g.voxel_size;
    put_dvec3(out, g.translation);
    put_dvec3(out, s);
    put_dvec3(out, s);
    put_dvec3(out, DVec3::ONE / s);
    put_dvec3(out, DVec3::ONE / (s * s));
    put_dvec3(out, DVec3::ONE / (2.0 * s));

    // Topology: one buffer, the root (background, no tiles), then the internal nodes with
    // their (all zero) tile values and the leaves' masks.
    let t = tree(&g.voxels);
    put_u32(out, 1);
    V::ZERO.put(out);
    put_u32(out, 0);
    put_u32(out, t.len() as u32);
    for (origin, n5) in &t {
        for c in origin {
            out.extend_from_slice(&c.to_le_bytes());
        }
        put_mask(out, 32768, n5.keys().copied());
        put_mask(out, 32768, std::iter::empty());
        put_values(out, 32768, |_| V::ZERO);
        for n4 in n5.values() {
            put_mask(out, 4096, n4.keys().copied());
            put_mask(out, 4096, std::iter::empty());
            put_values(out, 4096, |_| V::ZERO);
            for leaf in n4.values() {
                put_mask(out, 512, active(leaf));
            }
        }
    }
    let block_pos = out.len() as u64;
    for n5 in t.values() {
        for n4 in n5.values() {
            for leaf in n4.values() {
                put_mask(out, 512, active(leaf));
                put_values(out, 512, |i| leaf[i].unwrap_or(V::ZERO));
            }
        }
    }
    let end_pos = out.len() as u64;
    for (k, p) in [grid_pos, block_pos, end_pos].into_iter().enumerate() {
        out[positions + 8 * k..positions + 8 * k + 8].copy_from_slice(&p.to_le_bytes());
    }
}

fn active<V>(leaf: &[Option<V>; 512]) -> impl Iterator<Item = u32> + '_ {
    (0..512u32).filter(|&i| leaf[i as usize].is_some())
}

/// The bytes of a VDB file holding `grids`; `uuid` is the file's 36-character identifier
/// (derive it from the content so that the same inputs give the same bytes).
pub fn encode(grids: &[AnyGrid], uuid: &str, creator: &str) -> Vec<u8> {
    let mut out = Vec::new();
    out.extend_from_slice(&MAGIC.to_le_bytes());
    put_u32(&mut out, FILE_VERSION);
    put_u32(&mut out, LIBRARY_VERSION.0);
    put_u32(&mut out, LIBRARY_VERSION.1);
    out.push(1); // grid offsets follow each descriptor
    debug_assert_eq!(uuid.len(), 36);
    out.extend_from_slice(uuid.as_bytes());
    put_metadata(&mut out, &[("creator", Meta::Str(creator))]);
    put_u32(&mut out, grids.len() as u32);
    for g in grids {
        match g {
            AnyGrid::Float(g) => put_grid(&mut out, g),
            AnyGrid::Vec3(g) => put_grid(&mut out, g),
        }
    }
    out
}

/// A UUID-shaped string (8-4-4-4-12 hex digits) from 16 bytes.
pub fn uuid_from(bytes: &[u8; 16]) -> String {
    let hex: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
    format!(
        "{}-{}-{}-{}-{}",
        &hex[0..8],
        &hex[8..12],
        &hex[12..16],
        &hex[16..20],
        &hex[20..32]
    )
}
