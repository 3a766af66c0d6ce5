//! The integrator: one thin cone per pixel sample, front-to-back compositing through the texel
//! shells a ray crosses, shadow rays through texels and opaque geometry (single scattering), and
//! the `--reference` mode that traces the texel's source triangles through the same mapping.
//!
//! Per shell interval the path is straight in texture space between the entry and exit points
//! (paper §2.1). Each step of the octree walk is sampled once, at its middle (by the scene's
//! `lookup`: trilinear by default, formats/scene.md), and contributes
//! `alpha = 1 - exp(-tau rho sigma(w_t) dL_t)` with `w_t`, `dL_t` the texture-space direction and
//! length: optical depth is that of the deformed sample geometry, whatever the mapping's scale
//! (it equals `tau rho' sigma dL` in world lengths with `rho' = rho dL_t / dL`). Local light is
//! light x shadow transmittance x ellipsoid reflectance x albedo; the shadow ray starts at the
//! shading point but leaves out its first `shadow_skip` leaf voxels (default 2) times the slab
//! factor (1 / |n . l| for a flat primitive, up to 4): the surface the light leaves is smeared
//! over a voxel or two, a grazing ray stays in that smear longer, and the surface's own occlusion
//! is the ellipsoid's self-shadowing (paper §3.2). Beyond that it walks at the level of the
//! shading point's cone. Measured against `--reference` (bench fidelity): a distance, not the
//! exit of the cell the point is in (whose distance jumps from cell to cell and hatches lit
//! blades and their shadows); in leaf voxels, not in voxels of the shading level (those skip the
//! occlusion between separate leaves in a coarse cell: bush 60% worse); the slab factor takes the
//! 16-spp error from 0.038 to 0.031 on the bush field's middle view.
//!
//! Determinism: every pixel is computed on its own, with sub-pixel positions from a hash of
//! (pixel, sample, seed); the image does not depend on the thread count.

use crate::error::{Error, Result};
use crate::math::{Rng, Sym3};
use crate::patches::patch::{Crossing, Face, Patch, inside_intervals};
use crate::progress::Progress;
use crate::render::bvh::Bvh;
use crate::render::camera::Camera;
use crate::render::image::Image;
use crate::render::medium::{
    Blend, Finders, Lookup, RenderTexel, Step, Taps, blend, blend_sggx, step_extinction, walk_as,
};
use crate::render::scene::{LightKind, Opaque, Scene, ShellItem, Triangle};
use crate::render::settings::Footprint;
use crate::render::shading::{PhongParams, phong, reflectance_fast};
use crate::render::shadow_table::{self, DepthTable};
use glam::{DMat3, DVec2, DVec3, Vec3};
use rayon::prelude::*;
use std::cell::Cell;

/// The longest a shadow ray's left-out start may grow for grazing light, in `shadow_skip`s
/// (4 and 8 measured the same on the fidelity views).
const SLAB_MAX: f64 = 4.0;

/// `sqrt 3`: the diagonal of a unit cube, the longest chord through a voxel.
const SQRT_3: f64 = 1.732_050_807_568_877_2;

/// Transmittance under which a primary path stops.
const T_MIN: f64 = 1e-3;
/// A shading part whose weight `T alpha` is below this reuses the last shadow transmittance
/// (and reflectance) computed along the same primary ray (per light) instead of tracing a new
/// shadow ray. Fitted
/// on the four fitted fidelity views with trilinear lookups: 0.03 against 0.01 changes their
/// 1-spp RMSE by -0.0001 to +0.0005 and lowers FLIP on three, with 44% fewer shadow rays on the
/// peer benchmark's near bush field (16% less time); 0.05 and 0.1 cost the bush views (0.1: bush
/// middle RMSE 0.037 to 0.059).
const SHADOW_REUSE_BELOW: f64 = 0.03;
/// Lights whose shadows can be reused that way (further lights always trace).
const REUSE_LIGHTS: usize = 8;
/// Light-depth tables a render builds at most (texel and light direction pairs; shells and
/// lights beyond walk their shadow rays).
const MAX_TABLES: usize = 16;
/// Where a shadow ray from a texel point may read a light-depth table: past the world
/// distance at which the hot spot's weight `1 - exp(-k s)` is within `exp(-HOT_SPOT_END)`
/// (0.1%) of 1, since the tables hold the unweighted depth.
const HOT_SPOT_END: f64 = 6.9;
/// Optical depth over which a shadow ray counts as blocked (transmittance under 0.7%: on the
/// figure 4 bush this cuts 11% of the voxel steps and changes the image by RMSE 0.0002).
const SHADOW_DEPTH_MAX: f64 = 5.0;

/// How many levels coarser a view ray walks where its transmittance `t` is under `tail`: one per
/// decade below it (0 at `tail`, continuous, 2 at the cut-off `T_MIN` for the default 0.1).
/// What is left there adds at most `t` times the brightest light to the pixel, so its error
/// scales with `t` too; the walk's cost then follows what the pixel still shows.
fn tail_coarsening(t: f64, tail: f64) -> f64 {
    if t < tail { (tail / t).log10() } else { 0.0 }
}

/// The hot spot: the share of a shadow ray's extinction between world distances `s0` and `s1`
/// from a texel point that the view ray, which reached the point through a gap, has not
/// already shown to be empty. Near the point the two paths are closer than the medium's
/// correlation length `ell` (leaves block both or neither); they part as `s sin(theta)`, so
/// the shadow's extinction counts with weight `1 - exp(-k s)`, `k = sin(theta) / ell`,
/// averaged over the step. `k` infinite: weight 1; light from the viewer (`k = 0`): weight 0,
/// every point seen is lit, as with opaque leaves.
fn hot_spot_weight(k: f64, s0: f64, s1: f64) -> f64 {
    // Past 40 correlation lengths `exp(-k s)` is under 5e-18: the weight is 1 to f64's
    // precision, without the two exponentials (most steps of a shadow ray).
    if k.is_infinite() || k * s0 > 40.0 {
        return 1.0;
    }
    let kd = k * (s1 - s0);
    if kd > 1e-9 {
        1.0 - ((-k * s0).exp() - (-k * s1).exp()) / kd
    } else {
        1.0 - (-k * s0).exp()
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Volumetric texels (the paper's renderer).
    Volume,
    /// The texels' source triangles through the same mapping: the ground truth. Each ray
    /// crosses a shell along the straight texture-space chord between its entry and exit, the
    /// path the volume walks, so the truth differs from the volume by the volume's own error.
    Reference,
    /// The same triangles pushed through each shell's trilinear map (`--reference --world`):
    /// a world-straight ray follows its curved texture-space path (a polyline within
    /// `WORLD_PATH_TOL` of it), so the volume's mapping and curvature errors count too.
    /// On an affine shell the path is the chord and the two references agree.
    ReferenceWorld,
}

impl Mode {
    /// The mode of `vtex render`'s flags (`--reference`, `--world`, which needs it).
    pub fn of(reference: bool, world: bool) -> Mode {
        match (reference, world) {
            (true, true) => Mode::ReferenceWorld,
            (true, false) => Mode::Reference,
            (false, _) => Mode::Volume,
        }
    }

    pub fn is_reference(self) -> bool {
        self != Mode::Volume
    }

    /// Its name in `--json` (`"mode"`).
    pub fn name(self) -> &'static str {
        match self {
            Mode::Volume => "volume",
            Mode::Reference => "reference",
            Mode::ReferenceWorld => "reference-world",
        }
    }
}

/// How far (texture units: tiles, the slab's height) the world reference's polyline may stray
/// from a ray's curved texture-space path, measured at each chord's middle: an eighth of a
/// leaf voxel at N = 128.
const WORLD_PATH_TOL: f64 = 1e-3;

/// The most halvings of a chord for the world reference (4096 pieces).
const WORLD_PATH_DEPTH: u32 = 12;

#[derive(Debug, Clone, Copy)]
pub struct RenderOptions {
    pub width: Option<u32>,
    pub height: Option<u32>,
    pub spp: Option<u32>,
    pub mode: Mode,
    /// Render only rows `start..end` of the image (a farm's band); every pixel's samples are
    /// seeded by its position in the whole image, so bands join into the unsplit image.
    pub rows: Option<(u32, u32)>,
    /// A shift of every sample position, in pixels (a camera moved by a sub-pixel amount).
    pub offset: (f64, f64),
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RenderStats {
    pub primary_rays: u64,
    pub shadow_rays: u64,
    /// Octree steps of every walk, view and shadow rays together.
    pub voxel_steps: u64,
    /// Of those, the shadow rays' steps.
    pub shadow_steps: u64,
    /// Shadow rays that finished by reading a light-depth table (`shadow_table`).
    pub shadow_lookups: u64,
    /// Points of the medium shaded (each with its lights' shadow and reflectance, computed or
    /// reused from the ray's last).
    pub shading_points: u64,
    /// Bounding-volume nodes visited: the opaque meshes', the shells' and (in the references)
    /// the texels' source triangles'.
    pub bvh_nodes: u64,
    /// Shell intervals found along view and shadow rays.
    pub intervals: u64,
    /// Curved shells crossed by a ray's bounding boxes, each tested against its bilinear faces.
    pub curved_tests: u64,
    /// The pilot's counts scaled to the whole render (`pilot`): what `cost` prices before the
    /// render runs. Zero in the statistics of a part of the render.
    pub estimate: [u64; 9],
}

impl RenderStats {
    /// The work counters in the order of `cost::COUNTERS`.
    pub fn counts(&self) -> [u64; 9] {
        [
            self.primary_rays,
            self.shadow_rays,
            self.voxel_steps,
            self.shadow_steps,
            self.shadow_lookups,
            self.shading_points,
            self.bvh_nodes,
            self.intervals,
            self.curved_tests,
        ]
    }

    fn add(&mut self, o: &RenderStats) {
        self.primary_rays += o.primary_rays;
        self.shadow_rays += o.shadow_rays;
        self.voxel_steps += o.voxel_steps;
        self.shadow_steps += o.shadow_steps;
        self.shadow_lookups += o.shadow_lookups;
        self.shading_points += o.shading_points;
        self.bvh_nodes += o.bvh_nodes;
        self.intervals += o.intervals;
        self.curved_tests += o.curved_tests;
    }
}

/// A stretch of a ray inside one shell: world `t`, shell coordinates at both ends.
#[derive(Debug, Clone, Copy)]
struct Interval {
    t0: f64,
    t1: f64,
    uvw0: DVec3,
    uvw1: DVec3,
    shell: u32,
}

/// The source triangles of a texel in one tile, with copies of those that cross a side shifted
/// into the tile, under a BVH (reference mode).
struct SourceSet {
    tris: Vec<[DVec3; 4]>, // 3 vertices and the albedo
    bvh: Bvh,
}

impl SourceSet {
    fn new(texel: &RenderTexel) -> SourceSet {
        let mut tris = Vec::new();
        for t in &texel.source {
            let v = t.v.map(|p| Vec3::from_array(p).as_dvec3());
            let lo = v[0].min(v[1]).min(v[2]);
            let hi = v[0].max(v[1]).max(v[2]);
            // Copies shifted by whole tiles so every tile sees what overlaps it.
            for dx in -1i32..=1 {
                for dy in -1i32..=1 {
                    let shift = DVec3::new(dx as f64, dy as f64, 0.0);
                    let (a, b) = (lo + shift, hi + shift);
                    if a.x < 1.0 && b.x > 0.0 && a.y < 1.0 && b.y > 0.0 {
                        let albedo = Vec3::from_array(t.albedo).as_dvec3();
                        tris.push([v[0] + shift, v[1] + shift, v[2] + shift, albedo]);
                    }
                }
            }
        }
        let boxes: Vec<(Vec3, Vec3)> = tris
            .iter()
            .map(|t| {
                let e = 1e-6;
                (
                    (t[0].min(t[1]).min(t[2]) - DVec3::splat(e)).as_vec3(),
                    (t[0].max(t[1]).max(t[2]) + DVec3::splat(e)).as_vec3(),
                )
            })
            .collect();
        SourceSet {
            bvh: Bvh::build(&boxes),
            tris,
        }
    }
}

/// What the closest opaque hit is.
enum Surface {
    Triangle(u32, f64, f64),
    Base(u32, f64, f64),
}

/// A shadow ray: from `x` along unit `l` to a light at `dist`, with the cone radius `r` that
/// sets its octree level, and the shell and shell coordinates it starts in (texel points).
#[derive(Clone, Copy)]
struct ShadowRay {
    x: DVec3,
    l: DVec3,
    dist: f64,
    r: f64,
    origin: Option<(u32, DVec3)>,
    /// The left-out start's length in `shadow_skip` leaf voxels (`slab_factor`).
    slab: f64,
    /// Texel points: the unit direction to the viewer there, for the hot spot (`hot_spot_weight`).
    view: Option<DVec3>,
    /// The light's index in the scene (for its light-depth tables).
    light: usize,
    /// Reference mode: the source triangle (index in the tile set) the ray starts on, which
    /// it cannot hit again; testing it would only find the start point's rounding error.
    skip: Option<usize>,
}

/// An opaque surface point: position, unit normal facing the viewer, unit direction to the
/// viewer, colour, Phong coefficients, and the cone radius there.
#[derive(Clone, Copy)]
struct SurfaceHit {
    x: DVec3,
    n: DVec3,
    v: DVec3,
    color: DVec3,
    phong: PhongParams,
    r: f64,
    /// Reference hits on source triangles: the shell and shell coordinates of the point, and
    /// the triangle, so that the shadow ray starts exactly there.
    origin: Option<(u32, DVec3)>,
    skip: Option<usize>,
}

struct Scratch {
    primary: Vec<Interval>,
    shadow: ShadowScratch,
    /// The trilinear lookups' last descents, reset per interval (not rebuilt: 2.7 kB).
    finders: Finders,
}

impl Scratch {
    fn new() -> Scratch {
        Scratch {
            primary: Vec::with_capacity(64),
            shadow: ShadowScratch {
                intervals: Vec::with_capacity(64),
                finders: Finders::new(),
            },
            finders: Finders::new(),
        }
    }
}

/// What a shadow ray reuses: its intervals and its trilinear lookups' descents.
struct ShadowScratch {
    intervals: Vec<Interval>,
    finders: Finders,
}

pub struct Tracer<'a> {
    scene: &'a Scene,
    mode: Mode,
    sources: Vec<SourceSet>,
    /// Per shell, for an affine one (`Shell::inverse`): its texture Jacobian, the same
    /// everywhere, computed once rather than at every shadow ray and shading point.
    frames: Vec<Option<Frame>>,
    /// Light-depth tables (`shadow_tables`), and per shell and light (`shell * lights +
    /// light`) the one its shadow rays read, if any.
    tables: Vec<Option<DepthTable>>,
    table_of: Vec<Option<u32>>,
}

/// The constant texture-space frame of an affine shell: world-per-texture Jacobian `j`, its
/// inverse, and `|det j|`.
#[derive(Clone, Copy)]
struct Frame {
    j: DMat3,
    j_inv: DMat3,
    det: f64,
}

impl Frame {
    fn new(j: DMat3) -> Frame {
        Frame {
            j,
            j_inv: j.inverse(),
            det: j.determinant().abs(),
        }
    }

    /// Texture length per world length, `|det J|^(-1/3)`: the volume-preserving mean of the
    /// anisotropic footprint (the length of a leaf voxel in world units for the shadow skip).
    fn scale(&self) -> f64 {
        self.det.powf(-1.0 / 3.0)
    }
}

/// World-per-texture Jacobian of a shell at `uvw`: columns `dX/ds, dX/dt, dX/dw`.
fn texture_jacobian(p: &Patch, uvw: DVec3) -> DMat3 {
    let j = p.jacobian(uvw.x, uvw.y, uvw.z);
    let (u, v) = (uvw.x, uvw.y);
    let st = &p.st;
    let ds_du = (st[1] - st[0]) * (1.0 - v) + (st[2] - st[3]) * v;
    let ds_dv = (st[3] - st[0]) * (1.0 - u) + (st[2] - st[1]) * u;
    let det = ds_du.x * ds_dv.y - ds_dv.x * ds_du.y;
    if det.abs() < 1e-300 {
        return j;
    }
    // Inverse of G = [ds_du ds_dv] (columns), applied to the (u, v) columns of J.
    let g_inv = [
        [ds_dv.y / det, -ds_dv.x / det],
        [-ds_du.y / det, ds_du.x / det],
    ];
    let col_s = j.x_axis * g_inv[0][0] + j.y_axis * g_inv[1][0];
    let col_t = j.x_axis * g_inv[0][1] + j.y_axis * g_inv[1][1];
    DMat3::from_cols(col_s, col_t, j.z_axis)
}

/// The shell's frame at `uvw`: its constant one (affine shells) or the Jacobian there.
#[inline]
fn frame_at(frame: Option<&Frame>, p: &Patch, uvw: DVec3) -> Frame {
    match frame {
        Some(f) => *f,
        None => Frame::new(texture_jacobian(p, uvw)),
    }
}

/// Texture length per world length across a ray along unit world `d` in a shell whose
/// world-per-texture Jacobian is `j`: the square root of the texture-space area of the ray
/// tube's cross-section per unit world area. A world disc perpendicular to `d` maps to an
/// ellipse through `J^-1`; the ray's texture-space tube is that ellipse swept along
/// `w_t = J^-1 d`, and its cross-section (the ellipse projected along `w_t`) has area
/// `|det J^-1| / |J^-1 d|` per unit disc area (`(J^-1 a) x (J^-1 b) = det J^-1 J^T (a x b)`, and
/// `J^T d . J^-1 d = 1`). Unlike `|det J|^(-1/3)` it leaves out the stretch along the ray, which
/// the walk integrates rather than filters: a shell stretched in height seen from above has
/// the footprint of its `s, t` scale alone.
fn footprint_scale(f: &Frame, d: DVec3) -> f64 {
    let along = (f.j_inv * d).length();
    let det = f.det;
    if det > 0.0 && along > 0.0 && along.is_finite() {
        1.0 / (det * along).sqrt()
    } else {
        det.powf(-1.0 / 3.0)
    }
}

fn texture_point(p: &Patch, uvw: DVec3) -> DVec3 {
    let st: DVec2 = p.texel_st(uvw.x, uvw.y);
    DVec3::new(st.x, st.y, uvw.z)
}

impl<'a> Tracer<'a> {
    pub fn new(scene: &'a Scene, mode: Mode) -> Result<Tracer<'a>> {
        let mut sources = Vec::new();
        if mode.is_reference() {
            for (i, t) in scene.texels.iter().enumerate() {
                if t.source.is_empty() {
                    return Err(Error::usage(format!(
                        "--reference: texel {i} carries no source triangles (bake it again with this vtex)"
                    )));
                }
                sources.push(SourceSet::new(t));
            }
        }
        let frames = scene
            .shells
            .iter()
            .map(|sh| {
                let j = texture_jacobian(&sh.patch, DVec3::splat(0.5));
                let ok = sh.inverse.is_some() && j.determinant().abs() > 0.0;
                ok.then(|| Frame::new(j))
            })
            .collect();
        Ok(Tracer {
            scene,
            mode,
            sources,
            frames,
            tables: Vec::new(),
            table_of: Vec::new(),
        })
    }

    /// Light-depth tables for the shadow rays of a render of `samples` pixel samples: one per
    /// texel and texture-space light direction met on affine shells (directional lights; the
    /// first `MAX_TABLES` such pairs), levels within `shadow_table::max_level`'s budget.
    fn with_shadow_tables(mut self, samples: u64) -> Tracer<'a> {
        let s = self.scene;
        if self.mode != Mode::Volume || !s.settings.shadows || !s.settings.shadow_tables {
            return self;
        }
        let lights = s.lights.len();
        let mut keys: Vec<(u32, [u64; 3])> = Vec::new();
        let mut table_of = vec![None; s.shells.len() * lights];
        for (i, shell) in s.shells.iter().enumerate() {
            let Some(frame) = &self.frames[i] else {
                continue;
            };
            for (li, light) in s.lights.iter().enumerate() {
                let LightKind::Directional(l) = light.kind else {
                    continue;
                };
                let w = (frame.j_inv * l).normalize_or_zero();
                let key = (shell.texel, w.to_array().map(f64::to_bits));
                let k = match keys.iter().position(|k| *k == key) {
                    Some(k) => k,
                    None if keys.len() < MAX_TABLES => {
                        keys.push(key);
                        keys.len() - 1
                    }
                    None => continue,
                };
                table_of[i * lights + li] = Some(k as u32);
            }
        }
        let max_level = shadow_table::max_level(samples, keys.len());
        self.tables = keys
            .iter()
            .map(|&(texel, w)| {
                let w = DVec3::from_array(w.map(f64::from_bits));
                DepthTable::new(&s.texels[texel as usize], w, max_level)
            })
            .collect();
        self.table_of = table_of;
        self
    }

    /// The closest opaque hit along the ray within `(t_min, t_max)`.
    fn closest_opaque(
        &self,
        o: DVec3,
        d: DVec3,
        t_min: f64,
        t_max: f64,
        stats: &mut RenderStats,
    ) -> Option<(f64, Surface)> {
        let s = self.scene;
        let mut best: Option<(f64, Surface)> = None;
        let tm = if t_max.is_finite() {
            t_max as f32
        } else {
            f32::INFINITY
        };
        stats.bvh_nodes += s.opaque_bvh.walk(o.as_vec3(), d.as_vec3(), tm, |i, _| {
            let limit = best.as_ref().map_or(t_max, |b| b.0);
            match s.opaque[i as usize] {
                Opaque::Triangle(k) => {
                    let t = &s.triangles[k as usize];
                    if let Some((th, b1, b2)) =
                        crate::math::triangle_hit(t.v.map(|v| v.as_dvec3()), o, d, t_min, limit)
                        && self.covered(k, b1, b2, o + d * th)
                    {
                        best = Some((th, Surface::Triangle(k, b1, b2)));
                    }
                }
                Opaque::Base(k) => {
                    let bottom = s.shells[k as usize].patch.face(Face::Bottom);
                    let (hits, n) = bottom.intersect(o, d, t_min, limit, 1e-9);
                    if n > 0 {
                        best = Some((hits[0].t, Surface::Base(k, hits[0].u, hits[0].v)));
                    }
                }
            }
            Some(best.as_ref().map_or(tm, |b| (b.0 as f32) * (1.0 + 1e-6)))
        });
        best
    }

    /// Whether triangle `k`'s surface is there at barycentric `(b1, b2)` (point `x`): always,
    /// unless its material's alpha says otherwise, read at the texture's finest level. A
    /// `MASK` is there where alpha reaches the cutoff; a `BLEND` covers its alpha's fraction of
    /// the surface: a point is there when its alpha exceeds a hash of the point's position
    /// (the same point the same answer from every ray, so shadows match what the eye sees).
    #[inline]
    fn covered(&self, k: u32, b1: f64, b2: f64, x: DVec3) -> bool {
        let s = self.scene;
        if !s.looks.alpha_tested {
            return true;
        }
        let Some(look) = s.materials[s.triangles[k as usize].material as usize].look else {
            return true;
        };
        let (m, _) = &s.looks.materials[look as usize];
        if m.alpha_mode == crate::mesh::AlphaMode::Opaque {
            return true;
        }
        let (_, coverage) = s.looks.at(look, k, b1, b2, 0.0);
        match m.alpha_mode {
            crate::mesh::AlphaMode::Blend => {
                let p = x.as_vec3();
                let mut h = (k as u64) ^ 0x9E37_79B9_7F4A_7C15;
                for c in [p.x, p.y, p.z] {
                    h = (h ^ c.to_bits() as u64).wrapping_mul(0xD134_2543_DE82_EF95);
                    h ^= h >> 29;
                }
                coverage > (h >> 40) as f32 / (1u64 << 24) as f32
            }
            _ => coverage > 0.5,
        }
    }

    /// Whether anything opaque lies on the ray within `(t_min, t_max)`.
    fn any_opaque(
        &self,
        o: DVec3,
        d: DVec3,
        t_min: f64,
        t_max: f64,
        stats: &mut RenderStats,
    ) -> bool {
        let s = self.scene;
        let mut hit = false;
        let tm = if t_max.is_finite() {
            (t_max as f32) * (1.0 + 1e-6)
        } else {
            f32::INFINITY
        };
        stats.bvh_nodes += s.opaque_bvh.walk(o.as_vec3(), d.as_vec3(), tm, |i, limit| {
            hit = match s.opaque[i as usize] {
                Opaque::Triangle(k) => crate::math::triangle_hit(
                    s.triangles[k as usize].v.map(|v| v.as_dvec3()),
                    o,
                    d,
                    t_min,
                    t_max,
                )
                .is_some_and(|(th, b1, b2)| self.covered(k, b1, b2, o + d * th)),
                Opaque::Base(k) => {
                    s.shells[k as usize]
                        .patch
                        .face(Face::Bottom)
                        .intersect(o, d, t_min, t_max, 1e-9)
                        .1
                        > 0
                }
            };
            (!hit).then_some(limit)
        });
        hit
    }

    /// The shell intervals along the ray within `(0, t_max)`, sorted by entry. For the shell
    /// `origin.0` the point `t = 0` has shell coordinates `origin.1` (the ray starts inside it).
    /// `radius = (r0, slope)`: the cone's radius at `t` is `r0 + slope t`, which picks the
    /// level of detail of grids of shells (`lod`).
    #[allow(clippy::too_many_arguments)]
    fn intervals(
        &self,
        o: DVec3,
        d: DVec3,
        t_max: f64,
        origin: Option<(u32, DVec3)>,
        radius: (f64, f64),
        out: &mut Vec<Interval>,
        stats: &mut RenderStats,
    ) {
        out.clear();
        let s = self.scene;
        let tm = if t_max.is_finite() {
            (t_max as f32) * (1.0 + 1e-6)
        } else {
            f32::INFINITY
        };
        let lod = if self.mode.is_reference() {
            0.0
        } else {
            s.settings.shell_lod
        };
        let (of, inv) = (o.as_vec3(), Vec3::ONE / d.as_vec3());
        let (mut tree_nodes, mut curved) = (0, 0);
        stats.bvh_nodes += s.shell_bvh.walk(of, d.as_vec3(), tm, |item, limit| {
            match s.shell_items[item as usize] {
                ShellItem::Shell(i) => curved += self.push_shell(i, o, d, 0.0, t_max, origin, out),
                ShellItem::Tree(root) => {
                    tree_nodes += crate::render::shell_tree::cross(
                        &s.lod,
                        root,
                        of,
                        inv,
                        t_max,
                        radius,
                        lod,
                        |i, a, b| curved += self.push_shell(i, o, d, a, b, origin, out),
                    )
                }
            }
            Some(limit)
        });
        out.sort_by(|a, b| a.t0.total_cmp(&b.t0).then(a.shell.cmp(&b.shell)));
        stats.bvh_nodes += tree_nodes;
        stats.curved_tests += curved;
        stats.intervals += out.len() as u64;
    }

    /// Push the intervals of shell `i` along the ray clipped to `(t_from, t_to)`. Returns 1
    /// where that took a curved shell's crossings (the dear test), else 0.
    #[allow(clippy::too_many_arguments)]
    fn push_shell(
        &self,
        i: u32,
        o: DVec3,
        d: DVec3,
        t_from: f64,
        t_to: f64,
        origin: Option<(u32, DVec3)>,
        out: &mut Vec<Interval>,
    ) -> u64 {
        let shell = &self.scene.shells[i as usize];
        if shell.inverse.is_some() {
            let Some((ta, tb, a, b)) = shell.affine_interval(o, d) else {
                return 0;
            };
            let (t0, t1) = (ta.max(t_from), tb.min(t_to));
            if t1 <= t0 {
                return 0;
            }
            let at = |t: f64| (a + b * t).clamp(DVec3::ZERO, DVec3::ONE);
            let uvw0 = match origin {
                Some((sh, uvw)) if sh == i && ta < 0.0 && t0 == 0.0 => uvw,
                _ => at(t0),
            };
            out.push(Interval {
                t0,
                t1,
                uvw0,
                uvw1: at(t1),
                shell: i,
            });
            return 0;
        }
        let mut c = [Crossing::NONE; 12];
        let n = shell.patch.crossings_with(&shell.faces, o, d, &mut c);
        for (ca, cb) in inside_intervals(&c[..n]) {
            let (ta, tb) = (ca.t, cb.t);
            if tb <= t_from || ta >= t_to || tb <= ta {
                continue;
            }
            // A ray that starts inside: its shell coordinates at t = 0 are given for the
            // origin shell, else found by the inverse map (or, failing that, the exit's).
            let (ta, ua) = if ta.is_finite() {
                (ta, ca.uvw)
            } else {
                let at_origin = match origin {
                    Some((sh, uvw)) if sh == i => uvw,
                    _ => shell
                        .patch
                        .inverse(o)
                        .map_or(cb.uvw, |u| u.clamp(DVec3::ZERO, DVec3::ONE)),
                };
                (0.0, at_origin)
            };
            let ub = cb.uvw;
            // Clip to (t_from, t_to), moving straight in shell coordinates.
            let lerp = |t: f64| ua + (ub - ua) * ((t - ta) / (tb - ta));
            let (t0, uvw0) = if ta < t_from {
                (t_from, lerp(t_from))
            } else {
                (ta, ua)
            };
            let (t1, uvw1) = if tb > t_to {
                (t_to, lerp(t_to))
            } else {
                (tb, ub)
            };
            out.push(Interval {
                t0,
                t1,
                uvw0,
                uvw1,
                shell: i,
            });
        }
        1
    }

    /// The fractional octree level for a cone of world radius `r` in a shell whose texture
    /// space has scale `kappa` (texture length per world length).
    fn level(&self, r: f64, kappa: f64) -> f64 {
        (-(2.0 * r * kappa).max(1e-300).log2() + self.scene.settings.lod_bias)
            .min(self.scene.settings.max_level)
    }

    /// Transmittance from `q.x` toward a light at distance `q.dist` along `q.l`.
    ///
    /// One piece on purpose (138 lines), as `trace`: its walk's visitor accumulates optical
    /// depth, the hot-spot weight and the early exit in locals, per step of every shadow ray
    /// (29-41% of a render's time on the near bush field).
    fn shadow(&self, q: &ShadowRay, scratch: &mut ShadowScratch, stats: &mut RenderStats) -> f64 {
        if !self.scene.settings.shadows {
            return 1.0;
        }
        let ShadowRay {
            x,
            l,
            dist,
            r,
            origin,
            skip,
            slab,
            view,
            light,
        } = *q;
        stats.shadow_rays += 1;
        let eps = 1e-7 * self.scene.scale;
        if self.any_opaque(x, l, eps, dist, stats) {
            return 0.0;
        }
        self.intervals(x, l, dist, origin, (r, 0.0), &mut scratch.intervals, stats);
        let (intervals, finders) = (&scratch.intervals, &mut scratch.finders);
        // Shadow rays from opaque points (the ground's shadow of the canopy, seen sharply) read
        // a level as `shadow_lookup` says; from texel points the nearest cells (trilinear there
        // cost the bush views 40-90% for 1-2% of RMSE, formats/scene.md).
        let lookup = match view {
            Some(_) => Lookup::Nearest,
            None => self.scene.settings.shadow_lookup,
        };
        // The world distance the ray leaves out: `shadow_skip` leaf voxels times the slab
        // factor, so that the surface the light leaves, smeared over a voxel or two by the
        // voxelization, does not shadow itself.
        // And the hot spot's rate: `sin(view, light)` over the correlation length, `hot_spot`
        // leaf voxels (infinite: none).
        let (skip_t, hot) = match origin {
            Some((sh, uvw)) if self.mode == Mode::Volume => {
                let shell = &self.scene.shells[sh as usize];
                let leaf = 1.0 / (1u64 << self.scene.texels[shell.texel as usize].depth) as f64;
                let scale = frame_at(self.frames[sh as usize].as_ref(), &shell.patch, uvw).scale();
                let ell = self.scene.settings.hot_spot * leaf / scale;
                let hot = match view {
                    Some(v) if ell > 0.0 => l.cross(v).length() / ell,
                    _ => f64::INFINITY,
                };
                (self.scene.settings.shadow_skip * slab * leaf / scale, hot)
            }
            _ => (0.0, f64::INFINITY),
        };
        let mut depth = 0.0;
        for iv in intervals {
            let shell = &self.scene.shells[iv.shell as usize];
            let a = texture_point(&shell.patch, iv.uvw0);
            let b = texture_point(&shell.patch, iv.uvw1);
            let len = (b - a).length();
            if len <= 0.0 {
                continue;
            }
            if self.mode.is_reference() {
                let skip = match origin {
                    Some((sh, _)) if sh == iv.shell && iv.t0 == 0.0 => skip,
                    _ => None,
                };
                if self.reference_hit(iv, x, l, skip, stats).is_some() {
                    return 0.0;
                }
                continue;
            }
            let texel = &self.scene.texels[shell.texel as usize];
            let w = (b - a) / len;
            let mid = (iv.uvw0 + iv.uvw1) * 0.5;
            let frame = frame_at(self.frames[iv.shell as usize].as_ref(), &shell.patch, mid);
            let kappa = footprint_scale(&frame, l);
            let lambda = self.level(r, kappa) + self.scene.settings.shadow_lod_bias;
            // Leave out the first `skip_t` of the ray (the shading point's own surface).
            let start = if iv.t1 <= skip_t {
                1.0
            } else if iv.t0 < skip_t {
                (skip_t - iv.t0) / (iv.t1 - iv.t0)
            } else {
                0.0
            };
            if start >= 1.0 {
                continue;
            }
            let a = a + (b - a) * start;
            let len = len * (1.0 - start);
            let tau = self.scene.tau;
            // The path's world distance from the ray's start at fraction `f`.
            let at = |f: f64| iv.t0 + (iv.t1 - iv.t0) * (start + (1.0 - start) * f);
            // Past the hot spot, a path that leaves its shell through the slab's face toward
            // the light reads the rest from its light-depth table: the walk stops there.
            let (end, table_depth) = match self.table(iv.shell, light) {
                Some(table) if exits_through_face(b, table.w) => {
                    let hot_end = if hot.is_infinite() {
                        0.0
                    } else {
                        HOT_SPOT_END / hot
                    };
                    let f_end = ((hot_end - at(0.0)) / (at(1.0) - at(0.0))).max(0.0);
                    if f_end < 1.0 {
                        let p = a + (b - a) * f_end;
                        table
                            .depth(texel, p, lambda)
                            .map_or((1.0, None), |d| (f_end, Some(d)))
                    } else {
                        (1.0, None)
                    }
                }
                _ => (1.0, None),
            };
            if let Some(d) = table_depth {
                stats.shadow_lookups += 1;
                depth += tau * d;
            }
            let nsteps = if end > 0.0 && depth < SHADOW_DEPTH_MAX {
                let b = if end < 1.0 { a + (b - a) * end } else { b };
                let len = len * end;
                finders.reset();
                let visit = |s: &Step| {
                    // The step's world distances from the shading point, for the hot spot.
                    let seen = hot_spot_weight(hot, at(s.f0 * end), at(s.f1 * end));
                    // The medium at the step's middle.
                    let ext = step_extinction(texel, lookup, s, a, b, w, Some(&mut *finders));
                    depth += seen * tau * ext * (s.f1 - s.f0) * len;
                    depth < SHADOW_DEPTH_MAX
                };
                walk_as(texel, lookup, a, b, |_| lambda, visit)
            } else {
                0
            };
            stats.voxel_steps += nsteps;
            stats.shadow_steps += nsteps;
            if depth >= SHADOW_DEPTH_MAX {
                return 0.0;
            }
        }
        (-depth).exp()
    }

    /// The light-depth table the shadow rays toward `light` read in shell `shell`, if it has
    /// one (of the shell's texel: tables are keyed by it).
    #[inline]
    fn table(&self, shell: u32, light: usize) -> Option<&DepthTable> {
        let lights = self.scene.lights.len();
        let k = (*self.table_of.get(shell as usize * lights + light)?)?;
        self.tables[k as usize].as_ref()
    }

    /// Reference modes: the first hit of the ray `o + d t` inside interval `iv` with its
    /// shell's source triangles, never the triangle `skip` of the start tile: `(t, shell
    /// coordinates, texture-space normal, albedo, triangle)`.
    fn reference_hit(
        &self,
        iv: &Interval,
        o: DVec3,
        d: DVec3,
        skip: Option<usize>,
        stats: &mut RenderStats,
    ) -> Option<(f64, DVec3, DVec3, DVec3, usize)> {
        let shell = &self.scene.shells[iv.shell as usize];
        let curved = self.mode == Mode::ReferenceWorld && shell.inverse.is_none();
        self.path_hit(
            shell,
            o,
            d,
            (iv.t0, iv.uvw0),
            (iv.t1, iv.uvw1),
            skip,
            if curved { WORLD_PATH_DEPTH } else { 0 },
            stats,
        )
    }

    /// `reference_hit` on the piece `a..b` (ray parameter and shell coordinates) of the path:
    /// the chord between them, or while `depth` allows and the path's point at the middle
    /// parameter (the shell's inverse map of the world point) is further than `WORLD_PATH_TOL`
    /// from the chord's middle, its two halves in order.
    #[allow(clippy::too_many_arguments)]
    fn path_hit(
        &self,
        shell: &crate::render::scene::Shell,
        o: DVec3,
        d: DVec3,
        a: (f64, DVec3),
        b: (f64, DVec3),
        skip: Option<usize>,
        depth: u32,
        stats: &mut RenderStats,
    ) -> Option<(f64, DVec3, DVec3, DVec3, usize)> {
        let (pa, pb) = (
            texture_point(&shell.patch, a.1),
            texture_point(&shell.patch, b.1),
        );
        if depth > 0 {
            let tm = 0.5 * (a.0 + b.0);
            let guess = 0.5 * (a.1 + b.1);
            if let Some(um) = shell.patch.inverse_near(o + d * tm, guess) {
                let um = um.clamp(DVec3::ZERO, DVec3::ONE);
                let off = texture_point(&shell.patch, um) - 0.5 * (pa + pb);
                if off.length() > WORLD_PATH_TOL {
                    let m = (tm, um);
                    if let Some(hit) = self.path_hit(shell, o, d, a, m, skip, depth - 1, stats) {
                        return Some(hit);
                    }
                    return self.path_hit(shell, o, d, m, b, None, depth - 1, stats);
                }
            }
        }
        if (pb - pa).length() <= 0.0 {
            return None;
        }
        let (f, n_t, albedo, tri) = self.source_hit(shell.texel, pa, pb, skip, stats)?;
        Some((
            a.0 + (b.0 - a.0) * f,
            a.1 + (b.1 - a.1) * f,
            n_t,
            albedo,
            tri,
        ))
    }

    /// First hit of the texture-space segment `a -> b` with the texel's source triangles:
    /// `(fraction, texture-space normal, albedo, triangle)`, never the triangle `skip`.
    fn source_hit(
        &self,
        texel: u32,
        a: DVec3,
        b: DVec3,
        skip: Option<usize>,
        stats: &mut RenderStats,
    ) -> Option<(f64, DVec3, DVec3, usize)> {
        let set = &self.sources[texel as usize];
        let dir = b - a;
        // Tile by tile along the segment: a 2D DDA over integer tile indices in (s, t), so each
        // pass moves to a neighbouring tile whatever the rounding (a position-based search
        // stalled on a segment starting exactly on a tile's side and moving away from it by
        // almost nothing). At most |ds| + |dt| + 2 passes.
        let mut cell = [0.0f64; 2];
        let mut step = [0.0f64; 2];
        for k in 0..2 {
            cell[k] = a[k].floor();
            step[k] = if dir[k] > 0.0 {
                1.0
            } else if dir[k] < 0.0 {
                if cell[k] == a[k] {
                    cell[k] -= 1.0;
                }
                -1.0
            } else {
                0.0
            };
        }
        let next_exit = |cell: &[f64; 2], k: usize| -> f64 {
            match step[k] {
                s if s > 0.0 => (cell[k] + 1.0 - a[k]) / dir[k],
                s if s < 0.0 => (cell[k] - a[k]) / dir[k],
                _ => f64::INFINITY,
            }
        };
        let mut f = 0.0;
        loop {
            let (ex, ey) = (next_exit(&cell, 0), next_exit(&cell, 1));
            let exit = ex.min(ey).clamp(f, 1.0);
            let tile = DVec3::new(cell[0], cell[1], 0.0);
            let k = if ex <= ey { 0 } else { 1 };
            cell[k] += step[k];
            let o = a - tile;
            // The triangle to leave out is one of the start tile's.
            let skip_here = if f == 0.0 { skip } else { None };
            let mut best: Option<(f64, usize)> = None;
            stats.bvh_nodes += set.bvh.walk(
                o.as_vec3(),
                dir.as_vec3(),
                exit as f32 * (1.0 + 1e-6),
                |i, limit| {
                    let t = &set.tris[i as usize];
                    let hi = best.map_or(exit, |b| b.0);
                    if skip_here == Some(i as usize) {
                        return Some(limit);
                    }
                    if let Some((th, _, _)) =
                        crate::math::triangle_hit([t[0], t[1], t[2]], o, dir, f, hi)
                    {
                        best = Some((th, i as usize));
                    }
                    Some(best.map_or(limit, |b| b.0 as f32 * (1.0 + 1e-6)))
                },
            );
            if let Some((th, i)) = best {
                let t = &set.tris[i];
                let n = (t[1] - t[0]).cross(t[2] - t[0]).normalize_or_zero();
                return Some((th, n, t[3], i));
            }
            if exit >= 1.0 {
                return None;
            }
            f = exit;
        }
    }

    /// Light leaving an opaque surface point toward the viewer, Phong with shadows.
    fn shade_opaque(
        &self,
        h: &SurfaceHit,
        scratch: &mut ShadowScratch,
        stats: &mut RenderStats,
    ) -> DVec3 {
        let SurfaceHit {
            x,
            n,
            v,
            color,
            phong: p,
            r,
            origin,
            skip,
        } = *h;
        let mut out = self.scene.ambient * color;
        let x = x + n * (1e-6 * self.scene.scale);
        for (li, light) in self.scene.lights.iter().enumerate() {
            let (l, e, dist) = light.toward(x);
            if n.dot(l) <= 0.0 {
                continue;
            }
            let ts = self.shadow(
                &ShadowRay {
                    x,
                    l,
                    dist,
                    r: match self.scene.settings.shadow_footprint {
                        // (`n . v` above 0.01: a footprint at most 100 times the cone's area)
                        Footprint::Surface => r * (n.dot(l) / n.dot(v).max(1e-2)).sqrt(),
                        Footprint::Cone => r,
                    },
                    origin,
                    skip,
                    slab: 1.0,
                    view: None,
                    light: li,
                },
                scratch,
                stats,
            );
            if ts > 0.0 {
                out += e * color * (ts * phong(n, v, l, &p));
            }
        }
        out
    }

    /// Radiance along a ray whose cone has radius `r0 + slope t`.
    ///
    /// One piece on purpose (233 lines): the medium walk's visitor closes over the ray's running
    /// transmittance, radiance, reflectance reuse and shading-point state, which it updates per
    /// step in the hottest loop of the renderer. Split, that state would travel through `&mut`
    /// structs between functions; not tried, because this restructuring had to keep the render
    /// benchmark within 5% (issue 28), and the integrator's own redesign is issue 34's.
    fn trace(
        &self,
        o: DVec3,
        d: DVec3,
        (r0, slope): (f64, f64),
        scratch: &mut Scratch,
        stats: &mut RenderStats,
    ) -> DVec3 {
        stats.primary_rays += 1;
        let s = self.scene;
        let hit = self.closest_opaque(o, d, 0.0, f64::INFINITY, stats);
        let t_opaque = hit.as_ref().map_or(f64::INFINITY, |h| h.0);
        let mut primary = std::mem::take(&mut scratch.primary);
        self.intervals(o, d, t_opaque, None, (r0, slope), &mut primary, stats);
        let mut radiance = DVec3::ZERO;
        let mut transmittance = 1.0;
        let v = -d;
        let mut last_shadow = [None::<f64>; REUSE_LIGHTS];
        let mut last_refl = [None::<f64>; REUSE_LIGHTS];
        'intervals: for iv in &primary {
            if transmittance < T_MIN {
                break;
            }
            let shell = &s.shells[iv.shell as usize];
            let texel = &s.texels[shell.texel as usize];
            let a = texture_point(&shell.patch, iv.uvw0);
            let b = texture_point(&shell.patch, iv.uvw1);
            let len = (b - a).length();
            if len <= 0.0 {
                continue;
            }
            let w = (b - a) / len;
            if self.mode.is_reference() {
                if let Some((t, uvw, n_t, albedo, tri)) = self.reference_hit(iv, o, d, None, stats)
                {
                    let x = o + d * t;
                    let jt = texture_jacobian(&shell.patch, uvw);
                    let mut n = (jt.inverse().transpose() * n_t).normalize_or_zero();
                    if n.dot(v) < 0.0 {
                        n = -n;
                    }
                    let tint = s.tints[shell.texel as usize].as_ref();
                    let color = tint.map_or(albedo, |t| {
                        let corners = s.base_uvs.get(iv.shell as usize).and_then(|c| c.as_ref());
                        albedo * s.looks.tint_at(t, corners, uvw.x, uvw.y, 0.0)
                    });
                    let hit = SurfaceHit {
                        x,
                        n,
                        v,
                        color,
                        phong: texel.phong,
                        r: 0.0,
                        origin: Some((iv.shell, uvw)),
                        skip: Some(tri),
                    };
                    radiance += self.shade_opaque(&hit, &mut scratch.shadow, stats) * transmittance;
                    transmittance = 0.0;
                    break 'intervals;
                }
                continue;
            }
            let mid = (iv.uvw0 + iv.uvw1) * 0.5;
            let tint = s.tints[shell.texel as usize].as_ref();
            // An affine shell (one merged from a flat grid, or any flat parallelogram) has one
            // Jacobian everywhere.
            let frame = self.frames[iv.shell as usize];
            let kappa = footprint_scale(&frame_at(frame.as_ref(), &shell.patch, mid), d);
            let dt = iv.t1 - iv.t0;
            let tau = s.tau;
            let shadow_scratch = &mut scratch.shadow;
            let lookup = s.settings.lookup;
            let finders = &mut scratch.finders;
            finders.reset();
            // The ray's tail (under `tail_lod` of the light left) is walked coarser, by a level
            // set as the transmittance falls (read by `level`, below).
            let tail = s.settings.tail_lod;
            let coarser = Cell::new(tail_coarsening(transmittance, tail));
            let visit = |step: &Step| {
                // The medium at the step's middle: the nearest cells, or trilinear (but in the
                // ray's tail, where a tenth of the difference at most reaches the pixel).
                let taps = match lookup {
                    Lookup::Nearest => Taps::nearest(step),
                    _ if transmittance < tail => Taps::nearest(step),
                    Lookup::Trilinear | Lookup::Smooth => {
                        let p = a + (b - a) * (0.5 * (step.f0 + step.f1));
                        texel.trilinear(p, step, lookup == Lookup::Trilinear, finders)
                    }
                };
                let Blend { ext, q_inv, albedo } = blend(texel, &taps, w);
                let ext = tau * ext;
                if ext <= 0.0 {
                    return true;
                }
                // Tinted by the base's colour under the step's middle, at its footprint.
                let albedo = match tint {
                    Some(t) => {
                        let f = 0.5 * (step.f0 + step.f1);
                        let p = iv.uvw0 + (iv.uvw1 - iv.uvw0) * f;
                        let r = r0 + slope * (iv.t0 + dt * f);
                        let corners = s.base_uvs.get(iv.shell as usize).and_then(|c| c.as_ref());
                        albedo * s.looks.tint_at(t, corners, p.x, p.y, r)
                    }
                    None => albedo,
                };
                // A step through a uniform (collapsed) cell larger than the wanted voxel is
                // shaded in parts, so lighting can vary along it.
                let parts = shading_parts((step.f1 - step.f0) * len, step.voxel);
                // The step's SGGX matrix, for its shadow rays' slab factor (only if it has any;
                // from its nearest cells: the factor is a clamped estimate anyway).
                let mut s_tex: Option<Sym3> = None;
                for k in 0..parts {
                    let f0 = step.f0 + (step.f1 - step.f0) * k as f64 / parts as f64;
                    let f1 = step.f0 + (step.f1 - step.f0) * (k + 1) as f64 / parts as f64;
                    let tau_part = ext * (f1 - f0) * len;
                    let e = (-tau_part).exp();
                    let alpha = 1.0 - e;
                    if transmittance * alpha < 1e-5 {
                        transmittance *= 1.0 - alpha;
                        continue;
                    }
                    // Shade where the light scatters on average within the part: the
                    // T-alpha weighted mean depth, 1/2 for thin parts, near the front of
                    // dense ones.
                    let g = if tau_part < 1e-4 {
                        0.5
                    } else {
                        ((1.0 - (1.0 + tau_part) * e) / (tau_part * (1.0 - e))).clamp(0.0, 0.5)
                    };
                    let fm = f0 + (f1 - f0) * g;
                    let uvw = iv.uvw0 + (iv.uvw1 - iv.uvw0) * fm;
                    let t = iv.t0 + dt * fm;
                    let x = o + d * t;
                    // The Jacobian and the world-space matrix only where a shadow ray or a
                    // reflectance is computed, not where both are reused.
                    let mut frame_here: Option<Frame> = frame;
                    let mut jt = || {
                        *frame_here
                            .get_or_insert_with(|| Frame::new(texture_jacobian(&shell.patch, uvw)))
                    };
                    let mut a_world: Option<Sym3> = None;
                    let r = r0 + slope * t;
                    let mut local = s.ambient * albedo;
                    // Parts that add little light reuse the last shadow and reflectance
                    // computed along this ray for the light (nearby, so nearly the same;
                    // reflectance too: fitted views' RMSE within 0.0001, held out within
                    // 0.0009, 18% less time on the peer benchmark's near bush field).
                    let cheap = transmittance * alpha < SHADOW_REUSE_BELOW;
                    stats.shading_points += 1;
                    for (li, light) in s.lights.iter().enumerate() {
                        let (l, e, dist) = light.toward(x);
                        let reuse = last_shadow.get(li).copied().flatten().filter(|_| cheap);
                        let ts = match reuse {
                            Some(ts) => ts,
                            None => {
                                let ray = ShadowRay {
                                    x,
                                    l,
                                    dist,
                                    r,
                                    origin: Some((iv.shell, uvw)),
                                    skip: None,
                                    view: Some(v),
                                    light: li,
                                    slab: slab_factor(
                                        s_tex.get_or_insert_with(|| blend_sggx(texel, step)),
                                        &jt().j_inv,
                                        l,
                                    ),
                                };
                                let ts = self.shadow(&ray, shadow_scratch, stats);
                                if let Some(slot) = last_shadow.get_mut(li) {
                                    *slot = Some(ts);
                                }
                                ts
                            }
                        };
                        if ts > 0.0 {
                            let f = match last_refl.get(li).copied().flatten().filter(|_| cheap) {
                                Some(f) => f,
                                None => {
                                    let a_world = a_world.get_or_insert_with(|| {
                                        let jt = jt().j;
                                        Sym3::from_mat(&(jt * q_inv.to_mat() * jt.transpose()))
                                    });
                                    let f = reflectance_fast(a_world, v, l, &texel.phong);
                                    if let Some(slot) = last_refl.get_mut(li) {
                                        *slot = Some(f);
                                    }
                                    f
                                }
                            };
                            local += e * albedo * (ts * f);
                        }
                    }
                    radiance += local * (transmittance * alpha);
                    transmittance *= 1.0 - alpha;
                    if transmittance < T_MIN {
                        return false;
                    }
                }
                coarser.set(tail_coarsening(transmittance, tail));
                true
            };
            let level = |f| self.level(r0 + slope * (iv.t0 + dt * f), kappa) - coarser.get();
            stats.voxel_steps += walk_as(texel, lookup, a, b, level, visit);
        }
        scratch.primary = primary;
        if transmittance >= T_MIN {
            let behind = match hit {
                Some((t, surface)) => {
                    let x = o + d * t;
                    let (mut n, material) = match surface {
                        Surface::Triangle(i, b1, b2) => {
                            let tri: &Triangle = &s.triangles[i as usize];
                            let n = tri.n[0].as_dvec3() * (1.0 - b1 - b2)
                                + tri.n[1].as_dvec3() * b1
                                + tri.n[2].as_dvec3() * b2;
                            (n.normalize_or_zero(), tri.material)
                        }
                        Surface::Base(i, u, w) => {
                            let sh = &s.shells[i as usize];
                            let j = sh.patch.jacobian(u, w, 0.0);
                            (
                                j.x_axis.cross(j.y_axis).normalize_or_zero(),
                                sh.base.unwrap_or(0),
                            )
                        }
                    };
                    if n.dot(v) < 0.0 {
                        n = -n;
                    }
                    let m = &s.materials[material as usize];
                    let r = r0 + slope * t;
                    let color = match (m.look, surface) {
                        (Some(look), Surface::Triangle(i, b1, b2)) => {
                            Vec3::from_array(s.looks.at(look, i, b1, b2, r).0).as_dvec3()
                        }
                        // A tinted texel's base shows the base's own colours.
                        (Some(_), Surface::Base(i, u, w)) => {
                            let sh = &s.shells[i as usize];
                            match &s.tints[sh.texel as usize] {
                                Some(t) => {
                                    let corners =
                                        s.base_uvs.get(i as usize).and_then(|c| c.as_ref());
                                    s.looks.tint_at(t, corners, u, w, r)
                                }
                                None => m.color,
                            }
                        }
                        _ => m.color,
                    };
                    let hit = SurfaceHit {
                        x,
                        n,
                        v,
                        color,
                        phong: m.phong,
                        r,
                        origin: None,
                        skip: None,
                    };
                    self.shade_opaque(&hit, &mut scratch.shadow, stats)
                }
                None => s.background,
            };
            radiance += behind * transmittance;
        }
        radiance
    }
}

/// How many shading points a step of texture length `span` through cells of side `voxel` (the
/// wanted one) gets: one per voxel diagonal of its length, the longest chord a voxel has, so
/// that a step through one wanted voxel is shaded once however it crosses it, and one through
/// a larger uniform cell about once per wanted voxel it passes (at most 64).
fn shading_parts(span: f64, voxel: f64) -> usize {
    (crate::math::ceil(span / (voxel * SQRT_3)) as usize).clamp(1, 64)
}

/// Whether a path inside a shell that ends at texture point `b` ends on the slab's face toward
/// `w` (so that a light-depth table holds the rest of its way): `w = 1` going up, `w = 0` going
/// down, not a side of the shell.
#[inline]
fn exits_through_face(b: DVec3, w: DVec3) -> bool {
    if w.z > 0.0 {
        b.z >= 1.0 - 1e-9
    } else {
        b.z <= 1e-9
    }
}

/// How much longer than its thickness a shadow ray along world `l` stays inside the surface a
/// texel point lies on: `sqrt(tr S / (l_t^T S l_t))` with `S` the SGGX matrix there and `l_t` the
/// texture-space direction, clamped to [1, SLAB_MAX]. For a flat primitive (`S ~ n n^T`) it is
/// `1 / |n . l_t|`, the slab's exit distance; for a round one about 1.7.
fn slab_factor(s: &Sym3, j_inv: &DMat3, l: DVec3) -> f64 {
    let lt = (*j_inv * l).normalize_or_zero();
    let q = lt.dot(s.to_mat() * lt);
    let tr = s.0[0] + s.0[1] + s.0[2];
    if q > 0.0 && tr > 0.0 {
        (tr / q).sqrt().clamp(1.0, SLAB_MAX)
    } else {
        SLAB_MAX
    }
}

/// The camera and samples per pixel of a render: the scene's, or the options' overrides,
/// checked as the scene's own are.
pub fn resolve(scene: &Scene, options: &RenderOptions) -> Result<(Camera, u32)> {
    let mut camera = scene.camera;
    if let Some(w) = options.width {
        camera.width = w;
    }
    if let Some(h) = options.height {
        camera.height = h;
    }
    crate::render::camera::check_size(camera.width, camera.height)
        .map_err(|why| Error::usage(format!("image size {why}")))?;
    let spp = options.spp.unwrap_or(scene.settings.spp);
    crate::render::settings::check_spp(spp).map_err(Error::usage)?;
    Ok((camera, spp))
}

/// Pixels along each side of the pilot's grid (`pilot`).
const PILOT_SIDE: u32 = 32;

/// What the pilot traced: per pilot pixel `(x, y)` the radiance of its centre ray and the work
/// it took, which a 1-spp render uses for those pixels instead of tracing them again (the same
/// ray, cone and tables: the same value to the bit).
type PilotRays = std::collections::BTreeMap<(u32, u32), (DVec3, RenderStats)>;

/// The work of a render of `samples` samples over rows `y0..y1`, estimated before it runs:
/// one ray through the centre of a pixel in each cell of a grid of up to `PILOT_SIDE` x
/// `PILOT_SIDE`, traced with the render's own cone and tables, its counts scaled by samples
/// over rays. Returns the pilot's rays, the scaled counts (`RenderStats::counts` order) and the
/// rays themselves. Deterministic: the same scene and options give the same counts at any
/// thread count.
fn pilot(
    tracer: &Tracer,
    camera: &Camera,
    (y0, y1): (u32, u32),
    (ox, oy): (f64, f64),
    cone: (f64, f64),
    samples: u64,
) -> (u64, [u64; 9], PilotRays) {
    let gx = camera.width.min(PILOT_SIDE);
    let gy = (y1 - y0).min(PILOT_SIDE);
    // The pixel of cell k of `g` across `n` pixels (distinct cells, distinct pixels: n >= g).
    let pixel = |k: u32, g: u32, n: u32| ((k as u64 * 2 + 1) * n as u64 / (2 * g as u64)) as u32;
    type Traced = ((u32, u32), (DVec3, RenderStats));
    let rows: Vec<Vec<Traced>> = (0..gy)
        .into_par_iter()
        .map_init(Scratch::new, |scratch, j| {
            let y = y0 + pixel(j, gy, y1 - y0);
            (0..gx)
                .map(|i| {
                    let x = pixel(i, gx, camera.width);
                    let mut stats = RenderStats::default();
                    // As the render's 1-spp sample of the pixel: its centre.
                    let (o, d) = camera.ray(x as f64 + 0.5 + ox, y as f64 + 0.5 + oy);
                    let c = tracer.trace(o, d, cone, scratch, &mut stats);
                    ((x, y), (c, stats))
                })
                .collect()
        })
        .collect();
    let mut total = RenderStats::default();
    let mut traced = PilotRays::new();
    for (at, (c, s)) in rows.into_iter().flatten() {
        total.add(&s);
        traced.insert(at, (c, s));
    }
    let rays = (gx as u64 * gy as u64).max(1);
    let scaled = total
        .counts()
        .map(|n| (n as u128 * samples as u128 / rays as u128).min(u64::MAX as u128) as u64);
    (rays, scaled, traced)
}

/// Render the scene.
pub fn render(
    scene: &Scene,
    options: &RenderOptions,
    progress: &dyn Progress,
) -> Result<(Image, RenderStats)> {
    let (camera, spp) = resolve(scene, options)?;
    let (width, height) = (camera.width, camera.height);
    let (y0, y1) = options.rows.unwrap_or((0, height));
    if y0 >= y1 || y1 > height {
        return Err(Error::usage(format!(
            "rows {y0}..{y1}: outside the image's {height} rows"
        )));
    }
    let samples = width as u64 * (y1 - y0) as u64 * spp as u64;
    if samples > crate::limits::max_samples() {
        return Err(Error::usage(format!(
            "{width}x{height} at {spp} spp is {samples} samples, more than the limit of {} (raise it with --max-samples N)",
            crate::limits::max_samples()
        )));
    }
    let tracer = Tracer::new(scene, options.mode)?.with_shadow_tables(samples);
    let cone = match options.mode {
        // Each sample's cone covers its share of the pixel.
        Mode::Volume => {
            let (r0, slope) = camera.footprint();
            let share = (spp as f64).sqrt();
            (r0 / share, slope / share)
        }
        Mode::Reference | Mode::ReferenceWorld => (0.0, 0.0),
    };
    let (pilot_rays, estimate, traced) =
        pilot(&tracer, &camera, (y0, y1), options.offset, cone, samples);
    // At 1 spp the pilot's rays are the render's own for their pixels.
    let reuse = (spp == 1).then_some(&traced);
    let price = crate::render::cost::core_seconds(&estimate);
    if price > crate::limits::max_core_seconds() {
        return Err(Error::usage(format!(
            "{width}x{height} at {spp} spp is estimated at {price:.0} core-seconds (a pilot of {pilot_rays} rays, priced by `vtex bench cost`), more than the limit of {} (raise it with --max-core-seconds S)",
            crate::limits::max_core_seconds()
        )));
    }
    progress.start("render", (y1 - y0) as u64);
    let rows: Vec<(Vec<[f32; 3]>, RenderStats)> = (y0..y1)
        .into_par_iter()
        .map_init(Scratch::new, |scratch, y| {
            let mut stats = RenderStats::default();
            let mut row = Vec::with_capacity(width as usize);
            for x in 0..width {
                let mut sum = DVec3::ZERO;
                let pixel = y as u64 * width as u64 + x as u64;
                let mut rng =
                    Rng::new(scene.settings.seed ^ pixel.wrapping_mul(0xD134_2543_DE82_EF95));
                // A 1-spp render takes the pilot's ray where the pilot traced the pixel.
                if let Some((c, s)) = reuse.and_then(|r| r.get(&(x, y))) {
                    sum += *c;
                    stats.add(s);
                } else {
                    for k in 0..spp {
                        let (jx, jy) = if spp == 1 {
                            (0.5, 0.5)
                        } else {
                            // Stratified over a sqrt(spp) grid where spp is a square, jittered.
                            let (r1, r2) = (rng.next_f64(), rng.next_f64());
                            let g = (spp as f64).sqrt().round() as u32;
                            if g * g == spp {
                                (
                                    ((k % g) as f64 + r1) / g as f64,
                                    ((k / g) as f64 + r2) / g as f64,
                                )
                            } else {
                                (r1, r2)
                            }
                        };
                        let (ox, oy) = options.offset;
                        let (o, d) = camera.ray(x as f64 + jx + ox, y as f64 + jy + oy);
                        sum += tracer.trace(o, d, cone, scratch, &mut stats);
                    }
                }
                let c = sum / spp as f64;
                row.push([c.x as f32, c.y as f32, c.z as f32]);
            }
            progress.advance(1);
            (row, stats)
        })
        .collect();
    progress.finish();
    let mut stats = RenderStats {
        estimate,
        ..RenderStats::default()
    };
    let mut pixels = Vec::with_capacity((width * (y1 - y0)) as usize);
    for (row, s) in rows {
        pixels.extend(row);
        stats.add(&s);
    }
    Ok((
        Image {
            width,
            height: y1 - y0,
            pixels,
        },
        stats,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_hot_spot_weight_is_the_mean_of_one_minus_the_paths_correlation() {
        // Against a midpoint rule over the step, for steps near and far from the start.
        for (k, s0, s1) in [
            (3.0, 0.0, 0.1),
            (3.0, 0.2, 0.9),
            (50.0, 0.0, 1e-3),
            (0.5, 1.0, 1.0 + 1e-12),
        ] {
            let n = 100_000;
            let brute = (0..n)
                .map(|i| 1.0 - (-k * (s0 + (s1 - s0) * (i as f64 + 0.5) / n as f64)).exp())
                .sum::<f64>()
                / n as f64;
            let got = hot_spot_weight(k, s0, s1);
            assert!(
                (got - brute).abs() < 1e-6,
                "k {k} [{s0}, {s1}]: {got} vs {brute}"
            );
        }
        assert_eq!(hot_spot_weight(f64::INFINITY, 0.0, 0.1), 1.0);
        assert_eq!(hot_spot_weight(0.0, 0.0, 0.1), 0.0);
    }

    #[test]
    fn the_world_reference_hits_the_surface_the_shell_map_bends_the_triangles_into() {
        // One horizontal square at w = 0.5 in the texel, on a strongly bent patch: its world
        // image is the surface map(u, v, 0.5). Every world-reference hit of a camera ray lies on
        // it (its inverse-mapped w is 0.5 to within the path's tolerance), while the straight
        // texture-space chord's hits leave it by far more; on a flat patch the two agree.
        // (Measured: 0.0009 against the chord's 0.12.)
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        std::fs::write(
            d.join("square.obj"),
            "v 0 0 0.5\nv 1 0 0.5\nv 1 1 0.5\nv 0 1 0.5\nf 1 2 3 4\n",
        )
        .unwrap();
        std::fs::write(
            d.join("bent.obj"),
            "v 0 0 0\nv 2 0 0.8\nv 2 1 0\nv 0 1 0.8\nf 1 2 3 4\n",
        )
        .unwrap();
        std::fs::write(
            d.join("flat.obj"),
            "v 0 0 0\nv 2 0 0\nv 2 1 0\nv 0 1 0\nf 1 2 3 4\n",
        )
        .unwrap();
        let worst = |mesh: &str, mode: Mode| -> (f64, usize) {
            let text = format!(
                "[camera]\neye = [1.0, -1.2, 1.6]\ntarget = [1.0, 0.5, 0.2]\nwidth = 24\nheight = 16\n[[texel]]\nmesh = \"{}\"\nsample = \"{}\"\nresolution = 8\ncyclic = true\nbounds = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]\nheight = 0.5\ntiles = [1.0, 1.0]\nbase = false\n",
                d.join(mesh).display(),
                d.join("square.obj").display()
            );
            std::fs::write(d.join("s.toml"), text).unwrap();
            let scene = crate::load::load(&d.join("s.toml")).expect("loads");
            let tracer = Tracer::new(&scene, mode).expect("tracer");
            let (mut worst, mut hits) = (0f64, 0);
            let mut ivs = Vec::new();
            let mut stats = RenderStats::default();
            for y in 0..16 {
                for x in 0..24 {
                    let (o, dir) = scene.camera.ray(x as f64 + 0.5, y as f64 + 0.5);
                    let s = &mut stats;
                    tracer.intervals(o, dir, f64::INFINITY, None, (0.0, 0.0), &mut ivs, s);
                    let Some((t, uvw, ..)) = ivs
                        .iter()
                        .find_map(|iv| tracer.reference_hit(iv, o, dir, None, s))
                    else {
                        continue;
                    };
                    let shell = &scene.shells[0];
                    let found = shell.patch.inverse(o + dir * t).expect("inverts");
                    assert!((found - uvw).length() < 0.05 || mode == Mode::Reference);
                    worst = worst.max((found.z - 0.5).abs());
                    hits += 1;
                }
            }
            (worst, hits)
        };
        let (world, n) = worst("bent.obj", Mode::ReferenceWorld);
        let (chord, m) = worst("bent.obj", Mode::Reference);
        assert!(n > 100 && m > 100, "{n} and {m} rays hit the square");
        assert!(
            world < 2.0 * WORLD_PATH_TOL,
            "world reference off the surface by {world}"
        );
        assert!(
            chord > 20.0 * world,
            "chord {chord} against world {world}: no curvature seen"
        );
        let (flat_world, _) = worst("flat.obj", Mode::ReferenceWorld);
        let (flat_chord, _) = worst("flat.obj", Mode::Reference);
        assert!(
            flat_world < 1e-9 && flat_chord < 1e-9,
            "{flat_world} {flat_chord}"
        );
    }

    #[test]
    fn footprint_scale_is_the_ray_tubes_cross_section() {
        // Brute force: the texture-space images of a unit world disc perpendicular to d, projected
        // along the texture-space ray direction, have area pi kappa^2, for random Jacobians and
        // directions; and an axis-aligned stretch seen along an axis keeps only the other two.
        let mut rng = Rng::new(11);
        for _ in 0..100 {
            let mut col = || {
                DVec3::new(
                    rng.range(-1.0, 1.0),
                    rng.range(-1.0, 1.0),
                    rng.range(-1.0, 1.0),
                )
            };
            let j = DMat3::from_cols(col(), col(), col());
            if j.determinant().abs() < 0.05 {
                continue;
            }
            let d = col().normalize();
            let (e1, e2) = d.any_orthonormal_pair();
            let ji = j.inverse();
            let w = (ji * d).normalize();
            let project = |v: DVec3| v - w * v.dot(w);
            let (a, b) = (project(ji * e1), project(ji * e2));
            let area = a.cross(b).length();
            let kappa = footprint_scale(&Frame::new(j), d);
            assert!(
                (kappa * kappa - area).abs() < 1e-9 * area,
                "{kappa} vs {area}"
            );
        }
        let j = DMat3::from_diagonal(DVec3::new(0.5, 0.5, 0.05));
        assert!((footprint_scale(&Frame::new(j), DVec3::Z) - 2.0).abs() < 1e-12);
        assert!(
            (footprint_scale(&Frame::new(j), DVec3::X) - (0.5f64 * 0.05).powf(-0.5)).abs() < 1e-9
        );
    }

    #[test]
    fn a_step_through_one_voxel_is_shaded_once_and_a_larger_cell_once_per_voxel_it_passes() {
        let mut rng = Rng::new(11);
        let voxel = 1.0 / 64.0;
        // Chords of a voxel between two random points inside it, in every direction: one
        // part, up to the diagonal itself.
        for _ in 0..10_000 {
            let p = DVec3::new(rng.next_f64(), rng.next_f64(), rng.next_f64()) * voxel;
            let q = DVec3::new(rng.next_f64(), rng.next_f64(), rng.next_f64()) * voxel;
            assert_eq!(shading_parts((q - p).length(), voxel), 1, "{p} {q}");
        }
        assert_eq!(shading_parts(voxel * SQRT_3, voxel), 1);
        // A uniform cell of 4 x 4 x 4 voxels: crossed along an axis (4 voxels), 3 parts; along
        // its diagonal (4 voxel diagonals), 4; a long step is capped.
        assert_eq!(shading_parts(4.0 * voxel, voxel), 3);
        assert_eq!(shading_parts(4.0 * voxel * SQRT_3, voxel), 4);
        assert_eq!(shading_parts(1000.0 * voxel, voxel), 64);
        assert_eq!(shading_parts(0.0, voxel), 1);
    }

    #[test]
    fn slab_factor_is_the_exit_distance_of_a_flat_primitive() {
        // S = n n^T (a disc of normal n): 1 / |n . l| up to the cap; a sphere (S = I): sqrt(3);
        // a shell that stretches texture space by 2 along x halves the texture-space x of l.
        let n = DVec3::new(0.0, 0.6, 0.8);
        let disc = Sym3::from_mat(&DMat3::from_cols(n * n.x, n * n.y, n * n.z));
        let mut rng = Rng::new(5);
        for _ in 0..200 {
            let l = DVec3::new(
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
            )
            .normalize();
            let want = (1.0 / n.dot(l).abs()).clamp(1.0, SLAB_MAX);
            let got = slab_factor(&disc, &DMat3::IDENTITY, l);
            assert!((got - want).abs() < 1e-9 * want, "{got} vs {want}");
        }
        let l = DVec3::new(0.3, -0.5, 0.8).normalize();
        assert!((slab_factor(&Sym3::IDENTITY, &DMat3::IDENTITY, l) - 3f64.sqrt()).abs() < 1e-12);
        let stretch = DMat3::from_diagonal(DVec3::new(2.0, 1.0, 1.0));
        let x_disc = Sym3::from_mat(&DMat3::from_diagonal(DVec3::X));
        let l = DVec3::new(1.0, 1.0, 0.0).normalize();
        // l_t = normalize(0.5, 1, 0): |n . l_t| = 0.5 / sqrt(1.25).
        let want = 1.25f64.sqrt() / 0.5;
        assert!((slab_factor(&x_disc, &stretch.inverse(), l) - want).abs() < 1e-12);
    }
}
