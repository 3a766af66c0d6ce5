//! The bytes of every file vtex writes, one submodule per format, all on one container
//! (`container`): magic, named version, little-endian fixed header, a table of zstd-compressed
//! sections with a checksum each. The specs are in `formats/` at the repository root.
//!
//! Files are read and written through `crate::io` (regular files only, atomic writes).

pub mod columns;
pub mod container;
pub mod leaves;
pub mod vdb;
pub mod vol;
pub mod vpatch;
pub mod vtex;

/// Header flag bits shared by `.vleaf` and `.vtex`: bit 0 cyclic, bit 1 solid.
pub const FLAG_CYCLIC: u32 = 1;
pub const FLAG_SOLID: u32 = 2;
/// `.vleaf` only: alpha cut the surface (`Leaves::alpha_cut`).
pub const FLAG_ALPHA_CUT: u32 = 4;

/// The shared flag word of a texel's files.
pub fn texel_flags(cyclic: bool, solid: bool) -> u32 {
    (if cyclic { FLAG_CYCLIC } else { 0 }) | (if solid { FLAG_SOLID } else { 0 })
}
