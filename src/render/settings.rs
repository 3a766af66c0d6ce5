//! How a scene is rendered, apart from what it shows: samples, levels of detail, shadows and the
//! integrator's knobs (formats/scene.md), with their defaults, checked once when a scene loads.

use crate::error::{Error, Result};
use crate::render::medium::Lookup;
use serde::Deserialize;
use std::path::Path;

/// The default `lod_bias`: `log2 sqrt 3`, a voxel of `1 / sqrt 3` of the footprint. A view ray
/// reads level `L` by trilinear interpolation, which filters the leaves with the voxel's box
/// convolved with a tent of one voxel each side: per axis a variance of `v^2 / 12 + v^2 / 6 =
/// v^2 / 4` for voxels of size `v`. The pixel the truth averages is a box of the footprint's
/// width `P` (variance `P^2 / 12`); the two agree at `v = P / sqrt 3`, i.e. `log2 sqrt 3` levels
/// finer than the footprint (derived, not fitted: `formats/scene.md`).
pub const LOD_BIAS: f64 = 0.792_481_250_360_578;

/// The scene's `tail_lod` by default: where less than a tenth of the light is left along a view
/// ray, the rest of it is read coarser (`render::trace`).
pub const DEFAULT_TAIL_LOD: f64 = 0.1;

/// The scene's `hot_spot` by default: the correlation length of the view and light paths, in
/// leaf voxels (fitted on the four fitted `bench fidelity` views at 1 and 16 spp among 2, 3, 4,
/// 6 and 16; formats/scene.md).
pub const DEFAULT_HOT_SPOT: f64 = 3.0;

/// The most samples per pixel.
pub const MAX_SPP: u32 = 65536;

/// A sample count a render may take: 1 to `MAX_SPP` (the error's text).
pub fn check_spp(spp: u32) -> std::result::Result<(), String> {
    if spp == 0 || spp > MAX_SPP {
        return Err(format!("spp {spp}: expected 1..{MAX_SPP}"));
    }
    Ok(())
}

/// The integrator's settings of one render.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderSettings {
    /// Samples per pixel, 1 to 65,536.
    pub spp: u32,
    /// The sampling seed (a frame's number joins it: `load`).
    pub seed: u64,
    /// Added to the octree level of view rays (default `LOD_BIAS`, formats/scene.md).
    pub lod_bias: f64,
    /// The finest octree level any ray uses (default: the leaves); a preview of level `L`
    /// renders the texel as its `2^L` cube of voxels (the paper's figure 4).
    pub max_level: f64,
    /// Whether lights are shadowed (default true; false gives a fast preview).
    pub shadows: bool,
    /// Whether shadow rays toward directional lights read light-depth tables on affine
    /// shells (`render::shadow_table`; default true; false walks every shadow ray).
    pub shadow_tables: bool,
    /// Added to the level of shadow rays (default 0; negative is coarser: faster, blurrier).
    pub shadow_lod_bias: f64,
    /// Leaf voxels a shadow ray from a texel point leaves out at its start (default 2).
    pub shadow_skip: f64,
    /// How view rays read the octree inside a level (default trilinear).
    pub lookup: Lookup,
    /// How shadow rays from opaque points (the ground) read it (default trilinear); texel
    /// points' shadow rays read the nearest cells (`Tracer::shadow`).
    pub shadow_lookup: Lookup,
    /// The footprint a shadow ray from an opaque point stands for (default the surface's).
    pub shadow_footprint: Footprint,
    /// A tree node stands for its shells where its error is at most this fraction of the cone's
    /// radius (0: never; default `render::shell_tree::DEFAULT_LOD`).
    pub shell_lod: f64,
    /// Where a view ray's transmittance is under this, it reads the nearest cells and walks
    /// one level coarser per decade below it (0: never; `trace::tail_coarsening`).
    pub tail_lod: f64,
    /// The correlation length of a texel point's view and light paths, in leaf voxels
    /// (`trace::hot_spot_weight`; 0: none).
    pub hot_spot: f64,
}

impl Default for RenderSettings {
    fn default() -> Self {
        RenderSettings {
            spp: 1,
            seed: 0,
            lod_bias: LOD_BIAS,
            max_level: f64::INFINITY,
            shadows: true,
            shadow_tables: true,
            shadow_lod_bias: 0.0,
            shadow_skip: 2.0,
            lookup: Lookup::Trilinear,
            shadow_lookup: Lookup::Trilinear,
            shadow_footprint: Footprint::Surface,
            shell_lod: crate::render::shell_tree::DEFAULT_LOD,
            tail_lod: DEFAULT_TAIL_LOD,
            hot_spot: DEFAULT_HOT_SPOT,
        }
    }
}

impl RenderSettings {
    /// Check every setting's range; errors name `path` (the scene).
    pub fn check(&self, path: &Path) -> Result<()> {
        let bad = |why: String| Err(Error::input(path, None, why));
        check_spp(self.spp).or_else(bad)?;
        if !(self.shell_lod.is_finite() && self.shell_lod >= 0.0) {
            return bad(format!(
                "shell_lod {}: expected a finite number >= 0",
                self.shell_lod
            ));
        }
        if self.max_level.is_nan() || self.max_level < 0.0 {
            return bad(format!(
                "max_level {}: expected a level >= 0",
                self.max_level
            ));
        }
        if !(0.0..=1.0).contains(&self.tail_lod) {
            return bad(format!(
                "tail_lod {}: expected a transmittance in [0, 1]",
                self.tail_lod
            ));
        }
        for (name, value, min) in [
            ("lod_bias", self.lod_bias, f64::NEG_INFINITY),
            ("shadow_lod_bias", self.shadow_lod_bias, f64::NEG_INFINITY),
            ("shadow_skip", self.shadow_skip, 0.0),
            ("hot_spot", self.hot_spot, 0.0),
        ] {
            if !value.is_finite() {
                return bad(format!("{name} {value}: expected a finite number"));
            }
            if value < min {
                return bad(format!("{name} {value}: expected >= 0"));
            }
        }
        Ok(())
    }
}

/// What a shadow ray from an opaque point (the ground, a triangle) stands for (formats/scene.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Footprint {
    /// The pixel's footprint on the surface seen from the light: the view cone's radius `r`
    /// times `sqrt(|n . l| / |n . v|)` (the same area, `pi r^2 / |n . v|` on the surface,
    /// across the light's direction).
    Surface,
    /// The view cone's radius where it meets the surface (before 2026-12-16).
    Cone,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_lod_bias_filters_as_wide_as_the_pixel_box() {
        // Brute force, in one dimension: a leaf at `y` reaches a read at `x` through the voxel
        // (size `v`) holding it, whose value the read interpolates linearly between voxel
        // centres. Averaged over the read's place in its voxel, the spread of that kernel must
        // be the pixel box's, `P^2 / 12`, for the voxel the default bias picks, `P 2^-LOD_BIAS`.
        let p = 1.0;
        let v = p * (-LOD_BIAS).exp2();
        let n = 1000;
        let (mut mass, mut second) = (0.0, 0.0);
        for i in 0..n {
            let x = (i as f64 + 0.5) / n as f64 * v;
            for j in 0..8 * n {
                let y = x + ((j as f64 + 0.5) / (8 * n) as f64 - 0.5) * 8.0 * v;
                let centre = ((y / v).floor() + 0.5) * v;
                let weight = (1.0 - (x - centre).abs() / v).max(0.0);
                mass += weight;
                second += weight * (y - x) * (y - x);
            }
        }
        let variance = second / mass;
        assert!(
            (variance - p * p / 12.0).abs() < 1e-4,
            "{variance} against {}",
            p * p / 12.0
        );
    }
}
