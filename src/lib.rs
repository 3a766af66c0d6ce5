//! vtex: volumetric texels after Neyret, *A General and Multiscale Model for Volumetric Textures*
//! (Graphics Interface 1995). Each stage is a module that takes data and returns data:
//! `mesh` (import), `voxelize` (triangles into density + ellipsoid leaves), `format` (the bytes of
//! every file), `samples` (the paper's sample geometry, generated). The command line in
//! `bin/vtex.rs` only parses flags, calls one library function and prints.

pub mod bench;
pub mod build;
pub mod ellipsoid;
pub mod error;
pub mod export;
pub mod filter;
pub mod format;
pub mod fuzz;
pub mod inspect;
pub mod io;
pub mod limits;
pub mod load;
pub mod map;
pub mod math;
pub mod mesh;
pub mod patches;
pub mod progress;
pub mod render;
pub mod samples;
pub mod steps;
pub mod texel;
pub mod text;
pub mod version;
pub mod voxelize;

pub use error::{Error, Result};
