//! Export: one octree level of a texel as the volumes other renderers read (`vtex export`):
//! OpenVDB grids and Mitsuba 3 grid volumes with a scene that renders them (`formats/vdb.md`,
//! `formats/mitsuba.md`).
//!
//! What is exported, per voxel of the level, in the texel's own (input) units and axes:
//! - `density`: the mean over all directions of the extinction coefficient, per unit length.
//!   A texel's extinction along `w` is `rho sigma(w)` per unit of the reference volume; mapped
//!   through the box's scale `D = diag(extent)` it is `rho pi sqrt(d^T M d)` per world unit
//!   along unit `d`, with `M = D^-1 S D^-1` (`S` the ellipsoid's SGGX matrix): a linear map keeps
//!   the SGGX form. Coarse levels export what the renderer uses: the calibrated extinction where
//!   the node has one, else the occlusion factor times the density (`Octree::extinction_of`).
//! - `sggx`: `M` scaled so that the mean of `sqrt(w^T S w)` over directions is 1. Then
//!   `density * sqrt(w^T S w)` is the exact directional extinction (the SGGX convention), and a
//!   renderer whose extinction is isotropic (Mitsuba 3) gets its mean.
//! - `albedo`: the voxel's albedo times the texel's `kd`, clamped to [0, 1].
//!
//! Merged subtrees (the octree stores a uniform region as one node) are expanded to the voxels
//! of the level they stand for.

use crate::error::{Error, Result};
use crate::math::Sym3;
use crate::texel::Texel;
use glam::{DMat3, DVec3};

/// One exported voxel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Voxel {
    pub at: [u32; 3],
    pub density: f32,
    /// `[xx, yy, zz, xy, xz, yz]`.
    pub sggx: [f32; 6],
    pub albedo: [f32; 3],
}

/// The voxels of one level.
#[derive(Debug, Clone, PartialEq)]
pub struct Level {
    pub level: usize,
    /// Voxels per side: `2^level`.
    pub resolution: u32,
    /// The texel's box in its input units.
    pub bounds: (DVec3, DVec3),
    /// Sorted by `(x, y, z)`.
    pub voxels: Vec<Voxel>,
}

impl Level {
    pub fn voxel_size(&self) -> DVec3 {
        (self.bounds.1 - self.bounds.0) / self.resolution as f64
    }
}

/// Smallest eigenvalue of an exported SGGX matrix, relative to its largest.
const MIN_EIGEN_RATIO: f64 = 1e-6;

/// The exported voxel of a node: see the module documentation.
/// `rho pi sqrt(w^T s w)` is the node's extinction per unit of the reference volume (see
/// `Octree::extinction_of`).
fn convert(rho: f64, s: &Sym3, inv_extent: DVec3) -> (f32, [f32; 6]) {
    let d = DMat3::from_diagonal(inv_extent);
    let m = Sym3::from_mat(&(d * s.to_mat() * d));
    // Keep S positive definite in f32 (a flat primitive's smallest eigenvalue can round below
    // zero, which a renderer's SGGX sampling turns into negative radiance): eigenvalues floored
    // at 1e-6 of the largest, 0.1% of the largest projected area.
    let (l, basis) = m.eigen();
    let m = Sym3::from_eigen(
        &basis,
        l.max(DVec3::splat(l.max_element() * MIN_EIGEN_RATIO)),
    );
    let mean = m.sphere_mean_sqrt();
    if !(mean > 0.0 && mean.is_finite()) {
        return (0.0, [1.0, 1.0, 1.0, 0.0, 0.0, 0.0]);
    }
    let density = rho * std::f64::consts::PI * mean;
    let sggx = m.scale(1.0 / (mean * mean)).0.map(|x| x as f32);
    (density as f32, sggx)
}

/// The voxels of `level` (0 the root, `levels - 1` the leaves), refused before anything is
/// allocated when they would exceed `max_voxels`.
pub fn level(texel: &Texel, level: usize, max_voxels: u64) -> Result<Level> {
    let o = &texel.octree;
    if level >= o.levels() {
        return Err(Error::usage(format!(
            "--level {level}: the texel has levels 0 to {}",
            o.levels() - 1
        )));
    }
    // Walk to the level, counting first: a merged node high up stands for many voxels.
    let mut stack = vec![(0usize, 0usize, [0u32; 3])];
    let mut found: Vec<(usize, usize, [u32; 3])> = Vec::new();
    let mut count = 0u64;
    while let Some((node, l, at)) = stack.pop() {
        if l == level || o.masks[node] == 0 {
            count += 1u64 << (3 * (level - l));
            if count > max_voxels {
                return Err(Error::usage(format!(
                    "level {level} holds more than {max_voxels} voxels: export a coarser --level or raise --max-voxels"
                )));
            }
            found.push((node, l, at));
            continue;
        }
        let m = o.masks[node];
        let mut child = o.first_child[node] as usize;
        for octant in 0..8u32 {
            if m & (1 << octant) != 0 {
                let c = [
                    at[0] * 2 + (octant & 1),
                    at[1] * 2 + ((octant >> 1) & 1),
                    at[2] * 2 + ((octant >> 2) & 1),
                ];
                stack.push((child, l + 1, c));
                child += 1;
            }
        }
    }
    let inv_extent = DVec3::ONE / (o.bounds.1 - o.bounds.0);
    let kd = texel.phong.kd;
    let mut voxels = Vec::with_capacity(count as usize);
    for (node, l, at) in found {
        let n = &o.nodes[node];
        let (rho, s) = o.extinction_of(node);
        let (density, sggx) = convert(rho, &s, inv_extent);
        let albedo = n.albedo.map(|a| (a * kd).clamp(0.0, 1.0));
        let span = 1u32 << (level - l);
        for x in 0..span {
            for y in 0..span {
                for z in 0..span {
                    voxels.push(Voxel {
                        at: [at[0] * span + x, at[1] * span + y, at[2] * span + z],
                        density,
                        sggx,
                        albedo,
                    });
                }
            }
        }
    }
    voxels.sort_unstable_by_key(|v| v.at);
    Ok(Level {
        level,
        resolution: 1 << level,
        bounds: o.bounds,
        voxels,
    })
}

/// The VDB grids of a level: `density`, `sggx_xx` ... `sggx_yz`, `albedo`.
pub fn vdb_bytes(l: &Level, uuid_seed: &[u8]) -> Vec<u8> {
    use crate::format::vdb::{AnyGrid, Grid};
    let vs = l.voxel_size();
    let translation = l.bounds.0 + 0.5 * vs;
    let float = |name: &str, class, f: &dyn Fn(&Voxel) -> f32| {
        AnyGrid::Float(Grid {
            name: name.to_string(),
            class,
            voxels: l.voxels.iter().map(|v| (v.at, f(v))).collect(),
            voxel_size: vs,
            translation,
        })
    };
    let mut grids = vec![float("density", "fog volume", &|v| v.density)];
    for (i, name) in SGGX_NAMES.iter().enumerate() {
        grids.push(float(name, "unknown", &|v| v.sggx[i]));
    }
    grids.push(AnyGrid::Vec3(Grid {
        name: "albedo".into(),
        class: "unknown",
        voxels: l.voxels.iter().map(|v| (v.at, v.albedo)).collect(),
        voxel_size: vs,
        translation,
    }));
    let hash = blake3::hash(uuid_seed);
    let mut id = [0u8; 16];
    id.copy_from_slice(&hash.as_bytes()[..16]);
    crate::format::vdb::encode(
        &grids,
        &crate::format::vdb::uuid_from(&id),
        crate::version::VERSION,
    )
}

/// The names of the six SGGX grids, in Mitsuba's channel order.
pub const SGGX_NAMES: [&str; 6] = [
    "sggx_xx", "sggx_yy", "sggx_zz", "sggx_xy", "sggx_xz", "sggx_yz",
];

/// The three dense Mitsuba grids of a level: `density.vol` (1 channel), `albedo.vol` (3),
/// `sggx.vol` (6), x fastest.
pub fn mitsuba_grids(l: &Level) -> [(&'static str, Vec<u8>); 3] {
    let n = l.resolution as usize;
    let mut density = vec![0.0f32; n * n * n];
    let mut albedo = vec![0.0f32; 3 * n * n * n];
    // Empty voxels get the isotropic matrix: any interpolation stays a valid SGGX matrix.
    let mut sggx: Vec<f32> = (0..n * n * n)
        .flat_map(|_| [1.0, 1.0, 1.0, 0.0, 0.0, 0.0])
        .collect();
    for v in &l.voxels {
        let i = (v.at[2] as usize * n + v.at[1] as usize) * n + v.at[0] as usize;
        density[i] = v.density;
        albedo[3 * i..3 * i + 3].copy_from_slice(&v.albedo);
        sggx[6 * i..6 * i + 6].copy_from_slice(&v.sggx);
    }
    let bbox = (
        l.bounds.0.as_vec3().to_array(),
        l.bounds.1.as_vec3().to_array(),
    );
    let res = [l.resolution; 3];
    [
        (
            "density.vol",
            crate::format::vol::encode(res, 1, bbox, &density),
        ),
        (
            "albedo.vol",
            crate::format::vol::encode(res, 3, bbox, &albedo),
        ),
        ("sggx.vol", crate::format::vol::encode(res, 6, bbox, &sggx)),
    ]
}

/// A Mitsuba 3 scene rendering the exported grids: a `heterogeneous` medium (`sigma_t` the
/// density, `albedo`, the `sggx` phase function with `S`) inside a null-BSDF cube on the
/// texel's box, lit by a directional light and a constant environment, seen by a camera that
/// frames the box; `volpath` integrator. Nearest-voxel lookups, as vtex's.
pub fn mitsuba_scene(l: &Level, spp: u32, size: u32) -> String {
    let (lo, hi) = l.bounds;
    let ext = hi - lo;
    let centre = 0.5 * (lo + hi);
    let radius = 0.5 * ext.length();
    let eye = centre + DVec3::new(0.9, -2.2, 1.3).normalize() * radius * 3.2;
    let v = |p: DVec3| format!("{:.6}, {:.6}, {:.6}", p.x, p.y, p.z);
    let grid = |name: &str, file: &str| {
        format!(
            r#"<volume type="gridvolume" name="{name}">
            <string name="filename" value="{file}"/>
            <string name="filter_type" value="nearest"/>
            <transform name="to_world">
                <scale value="{ext}"/>
                <translate value="{lo}"/>
            </transform>
        </volume>"#,
            ext = v(ext),
            lo = v(lo)
        )
    };
    format!(
        r#"<?xml version="1.0" encoding="utf-8"?>
<!-- Written by vtex {version} (vtex export --to mitsuba): level {level} of a texel, {res}^3
     voxels. Render with `mitsuba scene.xml` or `mi.render(mi.load_file("scene.xml"))`. -->
<scene version="3.0.0">
    <integrator type="volpath">
        <integer name="max_depth" value="64"/>
    </integrator>
    <sensor type="perspective">
        <float name="fov" value="30"/>
        <string name="fov_axis" value="y"/>
        <transform name="to_world">
            <lookat origin="{eye}" target="{centre}" up="0, 0, 1"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="{spp}"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="{size}"/>
            <integer name="height" value="{size}"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    <emitter type="directional">
        <vector name="direction" value="-0.4, 0.6, -1.0"/>
        <rgb name="irradiance" value="2.5, 2.43, 2.25"/>
    </emitter>
    <emitter type="constant">
        <rgb name="radiance" value="0.12, 0.14, 0.18"/>
    </emitter>
    <medium type="heterogeneous" id="texel">
        {density}
        {albedo}
        <float name="scale" value="1"/>
        <phase type="sggx">
            {sggx}
        </phase>
    </medium>
    <shape type="cube">
        <transform name="to_world">
            <scale value="{half}"/>
            <translate value="{centre}"/>
        </transform>
        <bsdf type="null"/>
        <ref name="interior" id="texel"/>
    </shape>
</scene>
"#,
        version = crate::version::VERSION,
        level = l.level,
        res = l.resolution,
        eye = v(eye),
        centre = v(centre),
        half = v(0.5 * ext),
        density = grid("sigma_t", "density.vol"),
        albedo = grid("albedo", "albedo.vol"),
        sggx = grid("S", "sggx.vol"),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_projected_area_of_a_sphere_and_a_disc() {
        // A sphere: sqrt(d^T I d) = 1 everywhere.
        assert!((Sym3::IDENTITY.sphere_mean_sqrt() - 1.0).abs() < 1e-12);
        // A flat disc seen along d: |d.z|, whose mean over the sphere is 1/2.
        let disc = Sym3([0.0, 0.0, 1.0, 0.0, 0.0, 0.0]);
        let m = disc.sphere_mean_sqrt();
        assert!((m - 0.5).abs() < 1e-12, "{m}");
        // A needle along x: sqrt(1 - x^2), mean pi/4; the kink at the poles costs accuracy.
        let needle = Sym3([0.0, 1.0, 1.0, 0.0, 0.0, 0.0]);
        let m = needle.sphere_mean_sqrt();
        assert!((m - std::f64::consts::FRAC_PI_4).abs() < 1e-12, "{m}");
        // Rotation invariant: a rotated disc has the same mean.
        let r = DMat3::from_rotation_y(0.7) * DMat3::from_rotation_z(1.1);
        let rotated = Sym3::from_mat(&(r * disc.to_mat() * r.transpose()));
        let r = rotated.sphere_mean_sqrt();
        assert!((r - 0.5).abs() < 1e-12, "{r}");
    }

    /// The exported density and SGGX matrix give the texel's own directional extinction in
    /// world units: `density sqrt(d^T S d) = rho sigma(w) |D^-1 d|` with `w` the direction
    /// `D^-1 d` takes in the reference volume, on random ellipsoids in a non-cubic box.
    #[test]
    fn exported_extinction_is_the_texels_in_world_units() {
        let mut rng = crate::math::Rng::new(7);
        let extent = DVec3::new(0.3, 2.0, 0.7);
        for _ in 0..50 {
            let a = rng.unit_vector();
            let b = rng.unit_vector().cross(a).normalize();
            let basis = DMat3::from_cols(a, b, a.cross(b));
            let p = DVec3::new(
                rng.range(0.01, 1.0),
                rng.range(0.01, 1.0),
                rng.range(0.01, 1.0),
            );
            let e = crate::ellipsoid::Ellipsoid::from_axis_areas(basis, p).normalised();
            let node = crate::texel::octree::Voxel {
                rho: rng.range(0.5, 40.0) as f32,
                albedo: [0.5; 3],
                ellipsoid: e.to_stored(),
            };
            let stored = node.ellipsoid.to_ellipsoid();
            let (density, s) = convert(node.rho as f64, &stored.sggx(), DVec3::ONE / extent);
            let s = Sym3(s.map(f64::from));
            let mut mean = 0.0;
            let dirs = crate::math::hemisphere_directions(4000);
            for d in &dirs {
                let exported = density as f64 * s.quad(*d).max(0.0).sqrt();
                let r = *d / extent;
                let want = node.rho as f64 * stored.projected_area(r.normalize()) * r.length();
                assert!(
                    (exported - want).abs() <= 1e-4 * want.max(1e-3),
                    "{exported} vs {want}"
                );
                mean += s.quad(*d).max(0.0).sqrt() / dirs.len() as f64;
            }
            // S is scaled so that its mean projected area over the sphere is 1.
            assert!((mean - 1.0).abs() < 2e-3, "{mean}");
        }
    }
}
