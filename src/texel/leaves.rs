//! A texel's leaves: the sparse voxels of its finest level, each a density, a colour and an
//! ellipsoid micro-primitive (paper §3.1), sorted by Morton key, with the sample's triangles.

use crate::ellipsoid::StoredEllipsoid;
use crate::error::{Error, Result};
use glam::DVec3;

/// Largest leaf resolution accepted.
pub const MAX_RESOLUTION: u32 = 1024;

/// How the density of a voxel is derived from its clipped area.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DensityMode {
    /// Microflake extinction: area per volume times mean projected area per unit area.
    Area,
    /// Area density raised so that transmittance across the voxel is `1 - coverage`.
    Coverage,
}

/// One occupied leaf voxel.
#[derive(Debug, Clone, Copy, PartialEq, bincode::Encode, bincode::Decode)]
pub struct Leaf {
    /// Morton code of the voxel's `(x, y, z)` (see `morton_encode`).
    pub key: u32,
    /// Density `rho`, per unit length of the reference volume.
    pub rho: f32,
    /// Clipped surface area inside the voxel, in the input's own units (0 for solid fill).
    pub area: f32,
    /// Linear RGB albedo.
    pub albedo: [f32; 3],
    pub ellipsoid: StoredEllipsoid,
}

/// The sparse leaves of a texel, sorted by Morton key.
#[derive(Debug, Clone, PartialEq)]
pub struct Leaves {
    pub resolution: u32,
    /// The box of the input mapped to the unit reference volume.
    pub bounds: (DVec3, DVec3),
    pub cyclic: bool,
    /// Whether `--solid` filled the inside.
    pub solid: bool,
    /// Whether alpha cut the surface (covered area below the triangles' area): the source
    /// triangles are then not the geometry, and `filter::build` does not calibrate against them.
    pub alpha_cut: bool,
    pub density: DensityMode,
    pub leaves: Vec<Leaf>,
    /// The sample's triangles in reference-volume coordinates, kept for `vtex render
    /// --reference` (the ground truth the texel replaces).
    pub source: Vec<SourceTriangle>,
}

/// One triangle of the sample geometry in reference-volume coordinates, with its colour.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SourceTriangle {
    pub v: [[f32; 3]; 3],
    pub albedo: [f32; 3],
}

/// Interleave the low 10 bits of `x, y, z` (x in the lowest bit).
pub fn morton_encode(x: u32, y: u32, z: u32) -> u32 {
    fn spread(v: u32) -> u32 {
        let mut v = v & 0x3ff;
        v = (v | (v << 16)) & 0x030000ff;
        v = (v | (v << 8)) & 0x0300f00f;
        v = (v | (v << 4)) & 0x030c30c3;
        v = (v | (v << 2)) & 0x09249249;
        v
    }
    spread(x) | (spread(y) << 1) | (spread(z) << 2)
}

pub fn morton_decode(key: u32) -> (u32, u32, u32) {
    fn compact(v: u32) -> u32 {
        let mut v = v & 0x09249249;
        v = (v | (v >> 2)) & 0x030c30c3;
        v = (v | (v >> 4)) & 0x0300f00f;
        v = (v | (v >> 8)) & 0x030000ff;
        v = (v | (v >> 16)) & 0x3ff;
        v
    }
    (compact(key), compact(key >> 1), compact(key >> 2))
}

/// Check a leaf resolution: a power of two from 1 to `MAX_RESOLUTION`.
pub fn check_resolution(n: u32) -> Result<()> {
    if n == 0 || !n.is_power_of_two() || n > MAX_RESOLUTION {
        return Err(Error::usage(format!(
            "resolution {n} is not a power of two from 1 to {MAX_RESOLUTION}"
        )));
    }
    Ok(())
}
