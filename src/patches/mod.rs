//! A patch set: the base surface as bilinear patches, each carrying a shell of height `h` along
//! its corner normals and a quad of texel coordinates (paper §2.1, §3; DESIGN.md, "Mapping onto
//! meshes"). The geometry of one patch and its shell is in `patch`, the merge of affine patches
//! into larger ones in `merge`; `crate::map` makes a patch set from a mesh, `format::vpatch`
//! holds its bytes.

pub mod merge;
pub mod patch;

use crate::error::{Error, Result};
use glam::{DVec2, DVec3};
use patch::Patch;

#[derive(Debug, Clone, PartialEq)]
pub struct MapOptions {
    /// Shell height `h`, in the base mesh's units.
    pub height: f64,
    /// Texel repeats per unit of texture coordinate (with UVs) or per patch (without).
    pub tiles: DVec2,
    /// Normal perturbation: each welded vertex's normals move by up to this much (a random
    /// vector of this length is added, then the normal is renormalised).
    pub jitter: f64,
    /// Comb direction: normals are bent toward it (`N' = normalize(N + comb)`).
    pub comb: Option<DVec3>,
    /// Relative height variation per vertex: `h_v = h (1 + height_var * r)`, `r` in [-1, 1].
    pub height_var: f64,
    pub seed: u64,
    /// Crease angle for computed normals, degrees.
    pub crease_degrees: f64,
}

impl Default for MapOptions {
    fn default() -> Self {
        MapOptions {
            height: 0.1,
            tiles: DVec2::ONE,
            jitter: 0.0,
            comb: None,
            height_var: 0.0,
            seed: 0,
            crease_degrees: 60.0,
        }
    }
}

impl MapOptions {
    /// Check the options before any file is read.
    pub fn check(&self) -> Result<()> {
        let finite_pos = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(Error::usage(format!(
                    "--{name} {v}: expected a finite number > 0"
                )))
            }
        };
        finite_pos("height", self.height)?;
        finite_pos("tiles", self.tiles.x)?;
        finite_pos("tiles", self.tiles.y)?;
        // f32 in the file; beyond these a patch set is not geometry but a CPU bomb.
        if self.height > MAX_COORDINATE {
            return Err(Error::usage(format!(
                "--height {:e}: at most {MAX_COORDINATE:e}",
                self.height
            )));
        }
        if self.tiles.max_element() > MAX_TILES {
            return Err(Error::usage(format!(
                "--tiles {:e},{:e}: at most {MAX_TILES:e} per unit",
                self.tiles.x, self.tiles.y
            )));
        }
        if !(self.jitter >= 0.0 && self.jitter.is_finite()) {
            return Err(Error::usage(format!(
                "--jitter {}: expected a finite number >= 0",
                self.jitter
            )));
        }
        if !(0.0..1.0).contains(&self.height_var) {
            return Err(Error::usage(format!(
                "--height-var {}: expected a number in [0, 1)",
                self.height_var
            )));
        }
        if let Some(c) = self.comb.filter(|c| !c.is_finite()) {
            return Err(Error::usage(format!("--comb {c}: expected finite numbers")));
        }
        if !(self.crease_degrees >= 0.0 && self.crease_degrees <= 180.0) {
            return Err(Error::usage(format!(
                "--crease {}: expected degrees in [0, 180]",
                self.crease_degrees
            )));
        }
        Ok(())
    }
}

/// The largest coordinate or height a patch set holds.
pub const MAX_COORDINATE: f64 = 1e9;
/// The most texel tiles per unit of texture coordinate.
pub const MAX_TILES: f64 = 1e6;
/// The most texel tiles one patch may span along s or t: the work of a ray through a shell
/// grows with the tiles it crosses.
pub const MAX_TILE_SPAN: f64 = 4096.0;

/// Per-patch flags.
pub const FLAG_DEGENERATE: u8 = 1;
pub const FLAG_FOLDED: u8 = 2;

/// The patches of a base mesh, before the texel they carry is attached.
#[derive(Debug, Clone, PartialEq)]
pub struct Patches {
    /// Every value is exactly representable in f32 (it is stored so).
    pub patches: Vec<Patch>,
    /// The input face each patch came from.
    pub faces: Vec<u32>,
    pub flags: Vec<u8>,
    pub input_faces: usize,
    /// Whether texel coordinates came from the mesh's UVs.
    pub uses_uvs: bool,
    /// Per patch, the base mesh's own UVs at its corners, where every corner of the mesh has
    /// one (empty otherwise): what a tint reads. A `.vpatch` carries them (section `BUVS`)
    /// with its base's material.
    pub base_uvs: Vec<[glam::DVec2; 4]>,
}
