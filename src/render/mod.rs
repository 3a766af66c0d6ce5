//! `vtex render`: the compact cone tracer for texel scenes (paper §2.1, §3, §3.2).

pub mod bvh;
pub mod medium;
pub mod shading;
