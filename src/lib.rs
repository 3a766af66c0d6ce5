//! vtex: volumetric texels after Neyret, *A General and Multiscale Model for Volumetric Textures*
//! (Graphics Interface 1995). Each stage is a module that takes data and returns data:
//! `mesh` (import), `voxelize` (triangles into density + ellipsoid leaves), `format` (the bytes of
//! every file). The command line in `bin/vtex.rs` only parses flags and prints.

pub mod ellipsoid;
pub mod error;
pub mod math;
pub mod mesh;

pub use error::{Error, Result};
