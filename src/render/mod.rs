//! `vtex render`: the compact cone tracer for texel scenes (paper §2.1, §3, §3.2).

pub mod bvh;
pub mod image;
pub mod medium;
pub mod scene;
pub mod shading;
pub mod trace;
