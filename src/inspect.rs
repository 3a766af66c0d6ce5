//! `vtex inspect`: statistics of a leaves file or a `.vtex` texel, per level like OpenVDB's
//! `vdb_print -l` — stored, uniform and empty nodes, mean density and anisotropy, bytes — and a
//! summary of a `.vpatch` patch set.

use crate::error::{Error, Result};
use crate::format::{leaves, vpatch, vtex};
use crate::texel::octree::{Octree, Voxel};
use serde::Serialize;
use std::path::Path;

#[derive(Debug, Clone, Serialize)]
pub struct LevelStats {
    pub level: usize,
    pub resolution: u32,
    /// Nodes stored at this level.
    pub nodes: u64,
    /// Stored terminal nodes above the leaf level: each stands for a uniform subtree.
    pub uniform: u64,
    /// Child slots of the level above that are empty (not stored).
    pub empty: u64,
    pub mean_density: f64,
    /// Mean ratio of longest to shortest ellipsoid half-length.
    pub mean_anisotropy: f64,
    /// Uncompressed bytes of this level's nodes in the sections.
    pub bytes: u64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub file: String,
    /// `leaves` or `texel`.
    pub kind: &'static str,
    pub version: u32,
    pub resolution: u32,
    pub levels: Vec<LevelStats>,
    pub stored_nodes: u64,
    /// `1 - stored nodes / N^3`, the paper's count.
    pub compression: f64,
    pub file_bytes: u64,
    /// Section bytes before and after zstd.
    pub raw_bytes: u64,
    pub stored_bytes: u64,
    /// Bytes per stored node of the node sections (the source triangles, kept for reference
    /// renders, are counted apart in `source_bytes`), before and after zstd.
    pub bytes_per_node_raw: f64,
    pub bytes_per_node_stored: f64,
    /// Stored bytes of the sample's triangles (section SRCT), and their count.
    pub source_bytes: u64,
    pub source_triangles: u64,
    pub leaf_count: u64,
    /// The box of the input mapped to the unit reference volume, `[[x0, y0, z0], [x1, y1, z1]]`.
    pub bounds: [[f64; 3]; 2],
    pub cyclic: bool,
    pub solid: bool,
    /// The filter rule (texels only).
    pub rule: Option<&'static str>,
    pub tolerance: Option<f64>,
    /// Nodes whose extinction is calibrated against the source triangles (texels only).
    pub calibrated_nodes: Option<u64>,
}

/// The statistics of a patch set.
#[derive(Debug, Clone, Serialize)]
pub struct PatchReport {
    pub file: String,
    /// `patches`.
    pub kind: &'static str,
    pub version: u32,
    pub patches: u64,
    pub input_faces: u64,
    pub folded: u64,
    pub degenerate: u64,
    pub height: f64,
    pub tiles: [f64; 2],
    pub uses_uvs: bool,
    /// The texel's path as stored (relative to the patch set's folder) and its BLAKE3 hash.
    pub texel: String,
    pub texel_blake3: String,
    /// `ok` (present, unchanged, a sound texel), `missing`, `changed` (its bytes differ from the
    /// hash recorded when it was mapped) or `corrupt` (same hash but unreadable: never expected).
    pub texel_status: &'static str,
    pub file_bytes: u64,
}

impl PatchReport {
    pub fn summary(&self) -> String {
        format!(
            "{}: patches, {} patches from {} faces ({} folded, {} degenerate), height {}, tiles {}x{}{}, texel {} (blake3 {}, {}), {} bytes",
            self.file,
            self.patches,
            self.input_faces,
            self.folded,
            self.degenerate,
            self.height,
            self.tiles[0],
            self.tiles[1],
            if self.uses_uvs {
                " per UV unit"
            } else {
                " per patch"
            },
            self.texel,
            &self.texel_blake3[..16],
            self.texel_status,
            self.file_bytes
        )
    }
}

/// What `inspect` found.
#[derive(Debug, Clone, Serialize)]
#[serde(untagged)]
pub enum Inspected {
    Texel(Report),
    Patches(PatchReport),
}

impl Inspected {
    pub fn summary(&self) -> String {
        match self {
            Inspected::Texel(r) => r.summary(),
            Inspected::Patches(p) => p.summary(),
        }
    }

    /// The per-level table (empty for patch sets).
    pub fn table(&self) -> String {
        match self {
            Inspected::Texel(r) => r.table(),
            Inspected::Patches(_) => String::new(),
        }
    }
}

/// Inspect a `.vleaf`, `.vtex` or `.vpatch` file, chosen by its magic.
pub fn inspect(path: &Path) -> Result<Inspected> {
    let bytes = crate::io::read_input(path)?;
    if bytes.starts_with(&vpatch::MAGIC) {
        let set = vpatch::decode(path, &bytes)?;
        let count = |flag: u8| set.patches.flags.iter().filter(|&&f| f & flag != 0).count() as u64;
        return Ok(Inspected::Patches(PatchReport {
            file: path.display().to_string(),
            kind: "patches",
            version: vpatch::VERSION,
            patches: set.patches.patches.len() as u64,
            input_faces: set.patches.input_faces as u64,
            folded: count(crate::patches::FLAG_FOLDED),
            degenerate: count(crate::patches::FLAG_DEGENERATE),
            height: set.options.height,
            tiles: set.options.tiles.to_array(),
            uses_uvs: set.patches.uses_uvs,
            texel: set.texel.path.clone(),
            texel_blake3: set.texel.hash.iter().map(|b| format!("{b:02x}")).collect(),
            texel_status: texel_status(path, &set.texel),
            file_bytes: bytes.len() as u64,
        }));
    }
    texel_report(path, &bytes).map(Inspected::Texel)
}

/// Whether a patch set's texel is still there and still the file it was mapped with.
fn texel_status(patches: &Path, texel: &vpatch::TexelRef) -> &'static str {
    let file = crate::io::parent_dir(patches).join(&texel.path);
    match crate::io::read_input(&file) {
        Err(_) => "missing",
        Ok(b) if *blake3::hash(&b).as_bytes() != texel.hash => "changed",
        Ok(b) if vtex::decode(&file, &b).is_err() => "corrupt",
        Ok(_) => "ok",
    }
}

fn mean(values: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = values.fold((0.0, 0u64), |(s, n), v| (s + v, n + 1));
    if n == 0 { 0.0 } else { s / n as f64 }
}

fn level_stats(
    level: usize,
    resolution: u32,
    voxels: &[Voxel],
    terminal: u64,
    empty: u64,
    bytes: u64,
) -> LevelStats {
    LevelStats {
        level,
        resolution,
        nodes: voxels.len() as u64,
        uniform: terminal,
        empty,
        mean_density: mean(voxels.iter().map(|v| v.rho as f64)),
        mean_anisotropy: mean(
            voxels
                .iter()
                .map(|v| v.ellipsoid.to_ellipsoid().anisotropy()),
        ),
        bytes,
    }
}

/// Per-level statistics of an octree.
pub fn octree_levels(t: &Octree) -> Vec<LevelStats> {
    let mut out = Vec::new();
    let mut start = 0usize;
    let depth = t.levels() - 1;
    let mut parents_internal = 0u64;
    for (l, &c) in t.level_counts.iter().enumerate() {
        let end = start + c as usize;
        let masks = &t.masks[start..end];
        let terminal = if l < depth {
            masks.iter().filter(|&&m| m == 0).count() as u64
        } else {
            0
        };
        let empty = if l == 0 {
            0
        } else {
            8 * parents_internal - c as u64
        };
        out.push(level_stats(
            l,
            1 << l,
            &t.nodes[start..end],
            terminal,
            empty,
            c as u64 * vtex::NODE_BYTES as u64,
        ));
        parents_internal = masks.iter().filter(|&&m| m != 0).count() as u64;
        start = end;
    }
    out
}

/// Raw and stored bytes of the node sections, and stored bytes of the source triangles.
fn node_bytes(r: &crate::format::container::Reader) -> (u64, u64, u64) {
    let (mut raw, mut stored, mut source) = (0, 0, 0);
    for s in &r.sections {
        if &s.id == b"SRCT" {
            source += s.stored_len;
        } else {
            raw += s.raw_len;
            stored += s.stored_len;
        }
    }
    (raw, stored, source)
}

/// The report of a `.vleaf` or `.vtex` file's bytes.
fn texel_report(path: &Path, bytes: &[u8]) -> Result<Report> {
    let file = path.display().to_string();
    if bytes.starts_with(&leaves::MAGIC) {
        let h = leaves::open(path, bytes)?;
        let l = leaves::decode_sections(&h)?;
        let voxels: Vec<Voxel> = l.leaves.iter().map(Voxel::from_leaf).collect();
        let (raw, stored, source_bytes) = node_bytes(&h.reader);
        let n = voxels.len() as u64;
        let k = l.resolution.trailing_zeros() as usize;
        let cells = (l.resolution as u64).pow(3);
        Ok(Report {
            file,
            kind: "leaves",
            version: h.reader.version,
            resolution: l.resolution,
            levels: vec![level_stats(k, l.resolution, &voxels, 0, cells - n, raw)],
            stored_nodes: n,
            compression: 1.0 - n as f64 / cells as f64,
            file_bytes: bytes.len() as u64,
            raw_bytes: raw,
            stored_bytes: stored,
            bytes_per_node_raw: raw as f64 / n.max(1) as f64,
            bytes_per_node_stored: stored as f64 / n.max(1) as f64,
            source_bytes,
            source_triangles: l.source.len() as u64,
            leaf_count: n,
            bounds: [l.bounds.0.to_array(), l.bounds.1.to_array()],
            cyclic: l.cyclic,
            solid: l.solid,
            rule: None,
            tolerance: None,
            calibrated_nodes: None,
        })
    } else if bytes.starts_with(&vtex::MAGIC) {
        let h = vtex::open(path, bytes)?;
        let texel = vtex::decode_sections(&h)?;
        let t = &texel.octree;
        let n = t.stored_nodes() as u64;
        let (raw, stored, source_bytes) = node_bytes(&h.reader);
        Ok(Report {
            file,
            kind: "texel",
            version: h.reader.version,
            resolution: t.resolution,
            levels: octree_levels(t),
            stored_nodes: n,
            compression: t.compression(),
            file_bytes: bytes.len() as u64,
            raw_bytes: raw,
            stored_bytes: stored,
            bytes_per_node_raw: raw as f64 / n as f64,
            bytes_per_node_stored: stored as f64 / n as f64,
            source_bytes,
            source_triangles: t.source.len() as u64,
            leaf_count: t.leaf_count,
            bounds: [t.bounds.0.to_array(), t.bounds.1.to_array()],
            cyclic: t.cyclic,
            solid: t.solid,
            rule: Some(t.rule.name()),
            tolerance: Some(t.tolerance),
            calibrated_nodes: Some(t.extinction.len() as u64),
        })
    } else {
        let got: Vec<u8> = bytes.iter().take(8).copied().collect();
        Err(Error::input(
            path,
            Some("offset 0x0"),
            format!(
                "not a vtex file: magic {:?}, expected {:?}, {:?} or {:?}",
                String::from_utf8_lossy(&got),
                String::from_utf8_lossy(&leaves::MAGIC),
                String::from_utf8_lossy(&vtex::MAGIC),
                String::from_utf8_lossy(&vpatch::MAGIC)
            ),
        ))
    }
}

impl Report {
    /// The one-line summary.
    pub fn summary(&self) -> String {
        format!(
            "{}: {} {}^3, {} levels, {} stored nodes, compression {:.2}%, {} bytes ({:.1} B/node raw, {:.2} B/node after zstd; {} source triangles in {} bytes)",
            self.file,
            self.kind,
            self.resolution,
            self.levels.len(),
            self.stored_nodes,
            100.0 * self.compression,
            self.file_bytes,
            self.bytes_per_node_raw,
            self.bytes_per_node_stored,
            self.source_triangles,
            self.source_bytes
        )
    }

    /// The per-level table of `-l`.
    pub fn table(&self) -> String {
        let mut s = format!(
            "{:>5} {:>6} {:>10} {:>10} {:>10} {:>12} {:>10} {:>12}\n",
            "level", "res", "nodes", "uniform", "empty", "mean rho", "mean aniso", "bytes"
        );
        for l in &self.levels {
            s += &format!(
                "{:>5} {:>6} {:>10} {:>10} {:>10} {:>12.4} {:>10.2} {:>12}\n",
                l.level,
                l.resolution,
                l.nodes,
                l.uniform,
                l.empty,
                l.mean_density,
                l.mean_anisotropy,
                l.bytes
            );
        }
        s
    }
}
