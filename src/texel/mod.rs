//! The texel: what the pipeline is about (paper §3). Its leaves (`leaves`), the filtered octree
//! over them (`octree`, filled by `crate::filter`), and its shading defaults. The bytes of its
//! files are in `crate::format`.

pub mod leaves;
pub mod octree;

use octree::Octree;

/// The per-texel shading defaults stored in the header (paper §3: Phong per texel).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Phong {
    pub kd: f32,
    pub ks: f32,
    pub shininess: f32,
}

impl Default for Phong {
    fn default() -> Self {
        Phong {
            kd: 1.0,
            ks: 0.0,
            shininess: 20.0,
        }
    }
}

/// A texel as stored: the octree and its shading defaults.
#[derive(Debug, Clone, PartialEq)]
pub struct Texel {
    pub octree: Octree,
    pub phong: Phong,
}
