//! The pipeline's steps as library functions: each takes its parameters and its input and output
//! paths, checks every output before any work (extension, folder, not an input), reads and
//! verifies its inputs, writes its outputs atomically, and returns its statistics and the files
//! it read. `bin/vtex.rs` parses flags into these parameter structs and calls one function;
//! `vtex build` (`crate::build`) deserialises the same structs from a manifest and calls the
//! very same functions, so a step built either way gives the same bytes.
//!
//! The parameter structs are both clap argument groups and serde records: the flag names of the
//! command line are the keys of a manifest, with the same defaults.

use crate::error::{Error, Result};
use crate::progress::Progress;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What a step did: its JSON statistics (the subcommand's `--json` object), its one-line
/// summary, its warnings, the files it read (every one, for depfiles and build keys) and the
/// files it wrote.
#[derive(Debug, Clone)]
pub struct Outcome {
    pub json: Value,
    pub line: String,
    pub warnings: Vec<String>,
    pub reads: Vec<PathBuf>,
    pub writes: Vec<PathBuf>,
}

/// `K` comma-separated finite numbers on the command line, an array of `K` numbers in a manifest.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Floats<const K: usize>(pub [f64; K]);

impl<const K: usize> std::str::FromStr for Floats<K> {
    type Err = String;
    fn from_str(text: &str) -> std::result::Result<Self, String> {
        let parts: Vec<&str> = text.split(',').map(str::trim).collect();
        if parts.len() != K {
            return Err(format!(
                "expected {K} comma-separated numbers, got {}",
                parts.len()
            ));
        }
        let mut out = [0.0; K];
        for (o, p) in out.iter_mut().zip(&parts) {
            *o = p
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| format!("{p:?} is not a finite number"))?;
        }
        Ok(Floats(out))
    }
}

impl<const K: usize> Serialize for Floats<K> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        self.0.as_slice().serialize(s)
    }
}

impl<'de, const K: usize> Deserialize<'de> for Floats<K> {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        let v = Vec::<f64>::deserialize(d)?;
        let got = v.len();
        let a: [f64; K] = v.try_into().map_err(|_| {
            serde::de::Error::custom(format!("expected an array of {K} numbers, got {got}"))
        })?;
        if a.iter().any(|x| !x.is_finite()) {
            return Err(serde::de::Error::custom("expected finite numbers"));
        }
        Ok(Floats(a))
    }
}

/// Band `k` (1-based) of `n` horizontal bands of an image: `--tile K/N`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tile {
    pub k: u32,
    pub n: u32,
}

impl Tile {
    /// Rows `start..end` of an image `height` rows tall: `floor((k-1) h / n) .. floor(k h / n)`.
    pub fn rows(&self, height: u32) -> (u32, u32) {
        let h = height as u64;
        (
            ((self.k as u64 - 1) * h / self.n as u64) as u32,
            (self.k as u64 * h / self.n as u64) as u32,
        )
    }
}

impl std::str::FromStr for Tile {
    type Err = String;
    fn from_str(text: &str) -> std::result::Result<Self, String> {
        let (k, n) = text
            .split_once('/')
            .ok_or_else(|| format!("{text:?}: expected K/N, e.g. 2/7"))?;
        let parse = |t: &str| {
            t.trim()
                .parse::<u32>()
                .map_err(|_| format!("{text:?}: expected K/N, e.g. 2/7"))
        };
        let (k, n) = (parse(k)?, parse(n)?);
        if n == 0 || k == 0 || k > n {
            return Err(format!("{text:?}: expected 1 <= K <= N"));
        }
        Ok(Tile { k, n })
    }
}

/// An inclusive frame range `A..B` (`--frames 1..240`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameRange {
    pub first: i64,
    pub last: i64,
}

/// The most frames one `--frames` range may name.
pub const MAX_FRAMES: i64 = 1_000_000;

impl std::str::FromStr for FrameRange {
    type Err = String;
    fn from_str(text: &str) -> std::result::Result<Self, String> {
        let bad = || format!("{text:?}: expected A..B, e.g. 1..240");
        let (a, b) = text.split_once("..").ok_or_else(bad)?;
        let first = a.trim().parse::<i64>().map_err(|_| bad())?;
        let last = b.trim().parse::<i64>().map_err(|_| bad())?;
        if last < first {
            return Err(format!("{text:?}: the last frame comes before the first"));
        }
        if last - first >= MAX_FRAMES {
            return Err(format!("{text:?}: more than {MAX_FRAMES} frames"));
        }
        Ok(FrameRange { first, last })
    }
}

/// A sub-pixel shift of every sample position, in pixels: `--pixel-offset DX,DY`, each in
/// `[-1, 1]` (a camera moved by less than a pixel: what the shift-variance measure renders).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PixelOffset {
    pub dx: f64,
    pub dy: f64,
}

impl std::str::FromStr for PixelOffset {
    type Err = String;
    fn from_str(text: &str) -> std::result::Result<Self, String> {
        let bad = || format!("{text:?}: expected DX,DY in pixels, each in [-1, 1], e.g. 0.25,-0.5");
        let (a, b) = text.split_once(',').ok_or_else(bad)?;
        let parse = |t: &str| {
            t.trim()
                .parse::<f64>()
                .ok()
                .filter(|v| (-1.0..=1.0).contains(v))
                .ok_or_else(bad)
        };
        Ok(PixelOffset {
            dx: parse(a)?,
            dy: parse(b)?,
        })
    }
}

/// Both serialize as the text the command line takes.
macro_rules! text_serde {
    ($t:ty, $fmt:expr) => {
        impl Serialize for $t {
            fn serialize<S: serde::Serializer>(
                &self,
                s: S,
            ) -> std::result::Result<S::Ok, S::Error> {
                let f: fn(&$t) -> String = $fmt;
                f(self).serialize(s)
            }
        }
        impl<'de> Deserialize<'de> for $t {
            fn deserialize<D: serde::Deserializer<'de>>(
                d: D,
            ) -> std::result::Result<Self, D::Error> {
                String::deserialize(d)?
                    .parse()
                    .map_err(serde::de::Error::custom)
            }
        }
    };
}
text_serde!(Tile, |t| format!("{}/{}", t.k, t.n));
text_serde!(FrameRange, |r| format!("{}..{}", r.first, r.last));
text_serde!(PixelOffset, |o| format!("{},{}", o.dx, o.dy));

/// `path` with its last run of `#` replaced by `frame`, zero-padded to the run's length (the
/// render farm convention: `out.####.exr` and frame 7 give `out.0007.exr`).
pub fn frame_path(path: &Path, frame: i64) -> Option<PathBuf> {
    let text = path.to_str()?;
    let end = text.rfind('#')? + 1;
    let start = text[..end].rfind(|c| c != '#').map_or(0, |i| i + 1);
    let width = end - start;
    let number = if frame < 0 {
        format!("-{:0width$}", -frame, width = width.saturating_sub(1))
    } else {
        format!("{frame:0width$}")
    };
    Some(PathBuf::from(format!(
        "{}{}{}",
        &text[..start],
        number,
        &text[end..]
    )))
}

fn default_resolution() -> u32 {
    64
}
fn default_max_voxels() -> u64 {
    crate::voxelize::DEFAULT_MAX_VOXELS
}
fn one() -> f32 {
    1.0
}
fn twenty() -> f32 {
    20.0
}
fn default_tiles() -> Floats<2> {
    Floats([1.0, 1.0])
}
fn default_crease() -> f64 {
    60.0
}
fn default_diff_scale() -> f64 {
    4.0
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum DensityArg {
    Coverage,
    Area,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum RuleArg {
    SggxReproject,
    Sggx,
    Neyret,
}

/// The voxelization parameters (`vtex voxelize`, `vtex bake`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, clap::Args)]
#[serde(deny_unknown_fields)]
pub struct VoxelParams {
    /// Leaf resolution N (a power of two, 1 to 1024).
    #[arg(short, long, default_value_t = 64)]
    #[serde(default = "default_resolution")]
    pub resolution: u32,
    /// Box mapped to the reference volume, `x0,y0,z0,x1,y1,z1` (default: the mesh's bounds).
    #[arg(long, allow_hyphen_values = true)]
    #[serde(default)]
    pub bounds: Option<Floats<6>>,
    /// Fill the inside of closed meshes.
    #[arg(long)]
    #[serde(default)]
    pub solid: bool,
    /// Make the texel tile in u and v: geometry crossing a side wraps to the other.
    #[arg(long)]
    #[serde(default)]
    pub cyclic: bool,
    /// Density from clipped area: `coverage` (an opaque surface blocks 99% across its voxel) or
    /// `area` (microflake extinction).
    #[arg(long, value_enum, default_value_t = DensityArg::Coverage)]
    #[serde(default = "coverage")]
    pub density: DensityArg,
    /// Refuse a texel that needs more voxels than this.
    #[arg(long, default_value_t = crate::voxelize::DEFAULT_MAX_VOXELS)]
    #[serde(default = "default_max_voxels")]
    pub max_voxels: u64,
    /// Treat every material as opaque: texture alpha, `alphaMode` and OBJ `d`/`map_d` do not
    /// cut the surface (textures still give the colour).
    #[arg(long)]
    #[serde(default)]
    pub ignore_alpha: bool,
}

fn coverage() -> DensityArg {
    DensityArg::Coverage
}

impl Default for VoxelParams {
    fn default() -> Self {
        VoxelParams {
            resolution: 64,
            bounds: None,
            solid: false,
            cyclic: false,
            density: DensityArg::Coverage,
            max_voxels: crate::voxelize::DEFAULT_MAX_VOXELS,
            ignore_alpha: false,
        }
    }
}

impl VoxelParams {
    /// Validate (before any file is read) and build the options.
    pub fn options(&self) -> Result<crate::voxelize::VoxelizeOptions> {
        crate::texel::leaves::check_resolution(self.resolution)
            .map_err(|e| Error::usage(format!("--{e}")))?;
        let bounds = match self.bounds {
            Some(Floats(v)) => {
                let lo = glam::DVec3::new(v[0], v[1], v[2]);
                let hi = glam::DVec3::new(v[3], v[4], v[5]);
                crate::voxelize::check_bounds(lo, hi)?;
                Some((lo, hi))
            }
            None => None,
        };
        Ok(crate::voxelize::VoxelizeOptions {
            resolution: self.resolution,
            bounds,
            solid: self.solid,
            cyclic: self.cyclic,
            density: match self.density {
                DensityArg::Coverage => crate::texel::leaves::DensityMode::Coverage,
                DensityArg::Area => crate::texel::leaves::DensityMode::Area,
            },
            max_voxels: self.max_voxels,
            ignore_alpha: self.ignore_alpha,
        })
    }
}

/// The filtering parameters (`vtex filter`, `vtex bake`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, clap::Args)]
#[serde(deny_unknown_fields)]
pub struct FilterParams {
    /// How a parent's ellipsoid is made from its children's (see formats/vtex.md for the
    /// measured errors): `sggx-reproject` (default, the most accurate), `sggx`, `neyret` (the
    /// paper's).
    #[arg(long, value_enum, default_value_t = RuleArg::SggxReproject)]
    #[serde(default = "default_rule")]
    pub rule: RuleArg,
    /// Merge a subtree into one node when every leaf below stays within this bound: density
    /// within a relative T, albedo within T, apparent surface within T in every direction.
    /// 0 (default) merges only identical subtrees.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    #[serde(default)]
    pub tolerance: f64,
    /// Diffuse Phong coefficient stored in the texel.
    #[arg(long, default_value_t = 1.0, allow_hyphen_values = true)]
    #[serde(default = "one")]
    pub kd: f32,
    /// Specular Phong coefficient stored in the texel.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    #[serde(default)]
    pub ks: f32,
    /// Phong exponent stored in the texel.
    #[arg(long, default_value_t = 20.0, allow_hyphen_values = true)]
    #[serde(default = "twenty")]
    pub shininess: f32,
    /// Keep the filtered extinction of coarse nodes instead of calibrating it against the
    /// source triangles (for alpha-cut texels: calibration sees whole triangles). Manifest key
    /// `calibrate = false`.
    #[arg(long = "no-calibrate", action = clap::ArgAction::SetFalse)]
    #[serde(default = "yes")]
    pub calibrate: bool,
    /// Calibrate each coarse node against the chains of cells through it (its rays extended by
    /// a cell either side, read trilinearly as the renderer reads them) instead of its own cell
    /// alone: coverage right within 3-5% at every level instead of 7-14% short on the lawn,
    /// at about 3x the filtering time; images measured in formats/vtex.md. Manifest key
    /// `calibrate_chains = true`.
    #[arg(long)]
    #[serde(default)]
    pub calibrate_chains: bool,
}

fn yes() -> bool {
    true
}

fn default_rule() -> RuleArg {
    RuleArg::SggxReproject
}

impl Default for FilterParams {
    fn default() -> Self {
        FilterParams {
            rule: RuleArg::SggxReproject,
            tolerance: 0.0,
            kd: 1.0,
            ks: 0.0,
            shininess: 20.0,
            calibrate: true,
            calibrate_chains: false,
        }
    }
}

impl FilterParams {
    /// Validate and build the options and shading defaults.
    pub fn options(&self) -> Result<(crate::filter::BuildOptions, crate::texel::Phong)> {
        use crate::texel::octree::FilterRule;
        if !(self.tolerance >= 0.0 && self.tolerance.is_finite()) {
            return Err(Error::usage(format!(
                "--tolerance {}: expected a finite number >= 0",
                self.tolerance
            )));
        }
        for (name, v) in [
            ("kd", self.kd),
            ("ks", self.ks),
            ("shininess", self.shininess),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(Error::usage(format!(
                    "--{name} {v}: expected a finite number >= 0"
                )));
            }
        }
        let rule = match self.rule {
            RuleArg::SggxReproject => FilterRule::SggxReproject,
            RuleArg::Sggx => FilterRule::Sggx,
            RuleArg::Neyret => FilterRule::Neyret,
        };
        Ok((
            crate::filter::BuildOptions {
                rule,
                tolerance: self.tolerance,
                calibrate: self.calibrate,
                chains: self.calibrate_chains,
            },
            crate::texel::Phong {
                kd: self.kd,
                ks: self.ks,
                shininess: self.shininess,
            },
        ))
    }
}

/// The mapping parameters (`vtex map`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, clap::Args)]
#[serde(deny_unknown_fields)]
pub struct MapParams {
    /// Shell height, in the base mesh's units.
    #[arg(long, allow_hyphen_values = true)]
    pub height: f64,
    /// Texel repeats `U,V`: per unit of UV where the mesh has texture coordinates, else per patch.
    #[arg(long, default_value = "1,1", allow_hyphen_values = true)]
    #[serde(default = "default_tiles")]
    pub tiles: Floats<2>,
    /// Perturb each vertex's normals by a random vector of this length (seeded).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    #[serde(default)]
    pub jitter: f64,
    /// Bend the normals toward `X,Y,Z` (combed hair): N' = normalize(N + comb).
    #[arg(long, allow_hyphen_values = true)]
    #[serde(default)]
    pub comb: Option<Floats<3>>,
    /// Vary the height per vertex by up to this fraction (seeded), in [0, 1).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    #[serde(default)]
    pub height_var: f64,
    /// Seed for --jitter and --height-var.
    #[arg(long, default_value_t = 0)]
    #[serde(default)]
    pub seed: u64,
    /// Crease angle in degrees for computed normals: sharper edges stay hard.
    #[arg(long, default_value_t = 60.0, allow_hyphen_values = true)]
    #[serde(default = "default_crease")]
    pub crease: f64,
    /// Map only the faces of this material (a glTF material's or OBJ `newmtl` name).
    #[arg(long)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub material: Option<String>,
    /// Map only the faces of this glTF node or OBJ object (`o`, or `g`).
    #[arg(long)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub node: Option<String>,
    /// How --tiles places the texel on a mesh with UVs: per UV unit, or whole tiles per patch
    /// (a texture atlas's UVs are no layout for a texel).
    #[arg(long, value_enum, default_value_t)]
    #[serde(default, skip_serializing_if = "is_uv_placement")]
    pub placement: crate::map::Placement,
    /// Pose a glTF base by this animation clip (its name, or its index) at --time: skins,
    /// morph targets and node animation applied; the same patches, corners and tiling at every
    /// pose, so the texel stays glued to the surface.
    #[arg(long)]
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "name_or_index"
    )]
    pub animation: Option<String>,
    /// With --animation: the clip's time in seconds (default 0).
    #[arg(long, allow_hyphen_values = true)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time: Option<f64>,
    /// With --animation: wrap a time past the clip's end (else such a time is refused).
    #[arg(long = "loop")]
    #[serde(default, rename = "loop", skip_serializing_if = "is_false")]
    pub looping: bool,
}

fn is_false(b: &bool) -> bool {
    !*b
}

/// A clip named by its name or by its index (`animation = "Walk"`, `animation = 0`), kept as
/// the text `--animation` takes.
fn name_or_index<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> std::result::Result<Option<String>, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Clip {
        Index(u64),
        Name(String),
    }
    Ok(Option::<Clip>::deserialize(d)?.map(|c| match c {
        Clip::Index(i) => i.to_string(),
        Clip::Name(n) => n,
    }))
}

fn is_uv_placement(p: &crate::map::Placement) -> bool {
    *p == crate::map::Placement::Uv
}

impl MapParams {
    pub fn options(&self) -> Result<crate::patches::MapOptions> {
        let options = crate::patches::MapOptions {
            height: self.height,
            tiles: glam::DVec2::from_array(self.tiles.0),
            jitter: self.jitter,
            comb: self.comb.map(|c| glam::DVec3::from_array(c.0)),
            height_var: self.height_var,
            seed: self.seed,
            crease_degrees: self.crease,
        };
        options.check()?;
        Ok(options)
    }

    /// The pose the base is mapped in: `None` for the static mesh.
    pub fn pose(&self) -> Result<Option<crate::mesh::animation::Pose>> {
        match (&self.animation, self.time, self.looping) {
            (None, None, false) => Ok(None),
            (None, _, _) => Err(Error::usage(
                "--time and --loop pose an animation: name it with --animation NAME",
            )),
            (Some(a), time, looping) => Ok(Some(crate::mesh::animation::Pose {
                clip: Some(crate::mesh::animation::ClipRef::parse(a)),
                time: time.unwrap_or(0.0),
                past_end: if looping {
                    crate::mesh::animation::PastEnd::Wrap
                } else {
                    crate::mesh::animation::PastEnd::Refuse
                },
            })),
        }
    }
}

/// The render parameters (`vtex render`): overrides of the scene's own settings.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, clap::Args)]
#[serde(deny_unknown_fields)]
pub struct RenderParams {
    /// Override the camera's width.
    #[arg(long)]
    #[serde(default)]
    pub width: Option<u32>,
    /// Override the camera's height.
    #[arg(long)]
    #[serde(default)]
    pub height: Option<u32>,
    /// Override samples per pixel.
    #[arg(long)]
    #[serde(default)]
    pub spp: Option<u32>,
    /// Render the texels' source triangles through the same mapping (the ground truth) instead
    /// of the volume; use many samples per pixel.
    #[arg(long)]
    #[serde(default)]
    pub reference: bool,
    /// With --reference: the source triangles pushed through each shell's trilinear map (a
    /// world-straight ray follows its curved path in texture space), so that the volume's
    /// mapping and curvature errors count against it; on flat shells the same image.
    #[arg(long)]
    #[serde(default)]
    pub world: bool,
    /// Render only band K of N horizontal bands (1-based) into an .exr part whose data window
    /// is the band; `vtex merge` joins the parts into the image an unsplit render gives.
    #[arg(long)]
    #[serde(default)]
    pub tile: Option<Tile>,
    /// Render frame F: keyframed camera and light values at F, and F's own sampling seed.
    #[arg(long, allow_hyphen_values = true, conflicts_with = "frames")]
    #[serde(default)]
    pub frame: Option<i64>,
    /// Render frames A..B (inclusive) into the output pattern, whose last run of `#` is the
    /// zero-padded frame number (`out.####.exr`); each frame as `--frame F` renders it.
    #[arg(long, allow_hyphen_values = true)]
    #[serde(default)]
    pub frames: Option<FrameRange>,
    /// Shift every sample by DX,DY pixels (each in [-1, 1]): the camera moved by less than a
    /// pixel, as a temporal jitter or the shift-variance measure of `vtex bench fidelity` uses.
    #[arg(long, allow_hyphen_values = true)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pixel_offset: Option<PixelOffset>,
}

/// The comparison parameters (`vtex compare`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, clap::Args)]
#[serde(deny_unknown_fields)]
pub struct CompareParams {
    /// Gain of the difference map.
    #[arg(long, default_value_t = 4.0, allow_hyphen_values = true)]
    #[serde(default = "default_diff_scale")]
    pub diff_scale: f64,
    /// Fail (exit code 1) when the RMSE exceeds this: a build step that fails on a visual
    /// regression.
    #[arg(long)]
    #[serde(default)]
    pub max_rmse: Option<f64>,
    /// Fail (exit code 1) when the mean FLIP exceeds this.
    #[arg(long)]
    #[serde(default)]
    pub max_flip: Option<f64>,
}

impl Default for CompareParams {
    fn default() -> Self {
        CompareParams {
            diff_scale: 4.0,
            max_rmse: None,
            max_flip: None,
        }
    }
}

pub const LEAVES_EXT: &[&str] = &["vleaf"];
pub const TEXEL_EXT: &[&str] = &["vtex"];
pub const PATCHES_EXT: &[&str] = &["vpatch"];
pub const IMAGE_EXT: &[&str] = &["png", "exr"];

fn outcome(
    json: Value,
    line: String,
    warnings: Vec<String>,
    reads: Vec<PathBuf>,
    writes: &[&Path],
) -> Outcome {
    Outcome {
        json,
        line,
        warnings,
        reads,
        writes: writes.iter().map(|p| p.to_path_buf()).collect(),
    }
}

/// Voxelize a mesh into leaves.
pub fn voxelize(
    input: &Path,
    output: &Path,
    params: &VoxelParams,
    progress: &dyn Progress,
) -> Result<Outcome> {
    let start = Instant::now();
    crate::io::check_output(output, "output", LEAVES_EXT, &[input])?;
    let options = params.options()?;
    let mesh = crate::mesh::load(input)?;
    let (leaves, stats) = crate::voxelize::voxelize(&mesh, &options, progress)?;
    let bytes = crate::format::leaves::encode(&leaves)?;
    crate::io::write_atomic(output, &bytes)?;
    let seconds = start.elapsed().as_secs_f64();
    let json = json!({
        "input": input.display().to_string(),
        "output": output.display().to_string(),
        "triangles": stats.triangles,
        "voxels": stats.voxels,
        "solid_voxels": stats.solid_voxels,
        "pieces": stats.pieces,
        "area": stats.area + 0.0,
        "geometric_area": stats.geometric_area + 0.0,
        "resolution": options.resolution,
        "bounds": [leaves.bounds.0.to_array(), leaves.bounds.1.to_array()],
        "file_bytes": bytes.len(),
        "seconds": seconds,
    });
    let line = format!(
        "{}: {} triangles -> {} voxels at {}^3 (area {:.6}), {} bytes in {:.3} s",
        output.display(),
        stats.triangles,
        stats.voxels,
        options.resolution,
        stats.area + 0.0,
        bytes.len(),
        seconds
    );
    let mut warnings = mesh.warnings;
    warnings.extend(empty_warning(input, &stats));
    warnings.extend(stats.warnings);
    Ok(outcome(json, line, warnings, mesh.files, &[output]))
}

/// A warning when no triangle lies inside the box (a `--bounds` that misses the mesh).
fn empty_warning(input: &Path, stats: &crate::voxelize::VoxelizeStats) -> Option<String> {
    (stats.voxels == 0 && stats.triangles > 0).then(|| {
        format!(
            "{}: none of its {} triangles lies inside the box: the texel is empty",
            crate::text::shown(input),
            stats.triangles
        )
    })
}

/// Filter leaves into a texel, write it; `extra` keys are added to the statistics.
fn filter_and_write(
    leaves: &crate::texel::leaves::Leaves,
    params: &FilterParams,
    output: &Path,
    start: Instant,
    extra: Value,
) -> Result<(Value, String)> {
    let (options, phong) = params.options()?;
    let octree = crate::filter::build(leaves, &options)?;
    let texel = crate::texel::Texel { octree, phong };
    let bytes = crate::format::vtex::encode(&texel)?;
    crate::io::write_atomic(output, &bytes)?;
    let t = &texel.octree;
    let seconds = start.elapsed().as_secs_f64();
    let mut value = json!({
        "output": output.display().to_string(),
        "resolution": t.resolution,
        "levels": t.levels(),
        "leaves": t.leaf_count,
        "stored_nodes": t.stored_nodes(),
        "compression": t.compression(),
        "rule": t.rule.name(),
        "tolerance": t.tolerance,
        "file_bytes": bytes.len(),
        "bytes_per_node": bytes.len() as f64 / t.stored_nodes() as f64,
        "seconds": seconds,
    });
    if let (Some(v), Some(e)) = (value.as_object_mut(), extra.as_object()) {
        for (k, x) in e {
            v.insert(k.clone(), x.clone());
        }
    }
    let line = format!(
        "{}: {}^3, {} levels, {} leaves -> {} stored nodes (compression {:.2}%), {} bytes in {:.3} s",
        output.display(),
        t.resolution,
        t.levels(),
        t.leaf_count,
        t.stored_nodes(),
        100.0 * t.compression(),
        bytes.len(),
        seconds
    );
    Ok((value, line))
}

/// Filter leaves (`.vleaf`) into a texel (`.vtex`).
pub fn filter(input: &Path, output: &Path, params: &FilterParams) -> Result<Outcome> {
    let start = Instant::now();
    crate::io::check_output(output, "output", TEXEL_EXT, &[input])?;
    params.options()?;
    let bytes = crate::io::read_input(input)?;
    let leaves = crate::format::leaves::decode(input, &bytes)?;
    let extra = json!({ "input": input.display().to_string() });
    let (json, line) = filter_and_write(&leaves, params, output, start, extra)?;
    Ok(outcome(
        json,
        line,
        Vec::new(),
        vec![input.to_path_buf()],
        &[output],
    ))
}

/// Voxelize a mesh and filter it into a texel in one go.
pub fn bake(
    input: &Path,
    output: &Path,
    voxel: &VoxelParams,
    filter: &FilterParams,
    progress: &dyn Progress,
) -> Result<Outcome> {
    let start = Instant::now();
    crate::io::check_output(output, "output", TEXEL_EXT, &[input])?;
    let options = voxel.options()?;
    filter.options()?;
    let mesh = crate::mesh::load(input)?;
    let (leaves, stats) = crate::voxelize::voxelize(&mesh, &options, progress)?;
    let extra = json!({
        "input": input.display().to_string(),
        "triangles": stats.triangles,
        "voxels": stats.voxels,
        "area": stats.area + 0.0,
        "geometric_area": stats.geometric_area + 0.0,
    });
    let (json, line) = filter_and_write(&leaves, filter, output, start, extra)?;
    let mut warnings = mesh.warnings;
    warnings.extend(empty_warning(input, &stats));
    warnings.extend(stats.warnings);
    Ok(outcome(json, line, warnings, mesh.files, &[output]))
}

/// Map a base mesh to a patch set carrying `texel`.
pub fn map(input: &Path, texel: &Path, output: &Path, params: &MapParams) -> Result<Outcome> {
    let start = Instant::now();
    crate::io::check_output(output, "output", PATCHES_EXT, &[input, texel])?;
    let options = params.options()?;
    let texel_ref = crate::format::vpatch::texel_ref(texel, output)?;
    let mut mesh = match params.pose()? {
        Some(pose) => crate::mesh::load_posed(input, &pose)?,
        None => crate::mesh::load(input)?,
    };
    if params.material.is_some() || params.node.is_some() {
        let keep = mesh
            .select(params.material.as_deref(), params.node.as_deref())
            .map_err(|why| Error::input(input, None, why))?;
        mesh.retain_faces(&keep);
    }
    let (patches, stats) = crate::map::build_patches_placed(&mesh, &options, params.placement)?;
    // A base with UVs at every corner whose mapped faces share one material can tint the
    // texel later (`tint = "base"` on a `patches` table): its file, material and texture level
    // go with the patches.
    let base = match (patches.base_uvs.is_empty(), crate::load::tint_source(&mesh)) {
        (false, Ok((material, lod))) => Some(crate::format::vpatch::BaseRef {
            file: crate::format::vpatch::file_ref(input, &crate::io::read_input(input)?, output),
            material,
            lod,
        }),
        _ => None,
    };
    let set = crate::format::vpatch::PatchSet {
        patches,
        options,
        texel: texel_ref,
        base,
    };
    let bytes = crate::format::vpatch::encode(&set)?;
    // What is written must read back: a patch set vtex itself would refuse is never written.
    crate::format::vpatch::decode(output, &bytes)
        .map_err(|e| Error::usage(format!("the patch set would not be readable: {e}")))?;
    crate::io::write_atomic(output, &bytes)?;
    let seconds = start.elapsed().as_secs_f64();
    let hash: String = set.texel.hash.iter().map(|b| format!("{b:02x}")).collect();
    let json = json!({
        "input": input.display().to_string(),
        "output": output.display().to_string(),
        "texel": set.texel.path,
        "texel_blake3": hash,
        "patches": stats.patches,
        "input_faces": stats.input_faces,
        "quads": stats.quads,
        "split_faces": stats.split_faces,
        "welded_vertices": stats.welded_vertices,
        "folded": stats.folded,
        "degenerate": stats.degenerate,
        "uses_uvs": set.patches.uses_uvs,
        "base_material": set.base.as_ref().map(|b| b.material),
        "file_bytes": bytes.len(),
        "seconds": seconds,
    });
    let line = format!(
        "{}: {} faces -> {} patches ({} folded, {} degenerate), {} bytes in {:.3} s",
        output.display(),
        stats.input_faces,
        stats.patches,
        stats.folded,
        stats.degenerate,
        bytes.len(),
        seconds
    );
    let mut warnings = mesh.warnings;
    warnings.extend(stats.warnings);
    let mut reads = mesh.files;
    reads.push(texel.to_path_buf());
    Ok(outcome(json, line, warnings, reads, &[output]))
}

/// Render a loaded scene's source to `output`.
pub fn render(
    source: &crate::load::Source,
    output: &Path,
    params: &RenderParams,
    progress: &dyn Progress,
) -> Result<Outcome> {
    if params.world && !params.reference {
        return Err(Error::usage(
            "world: only with reference (the world-space reference)",
        ));
    }
    let Some(range) = params.frames else {
        let mut source = source.clone();
        source.frame = params.frame.or(source.frame);
        return render_one(&source, output, params, progress);
    };
    // A frame range: every output checked before the first frame renders.
    let frames: Vec<(i64, PathBuf)> = (range.first..=range.last)
        .map(|f| {
            frame_path(output, f).map(|p| (f, p)).ok_or_else(|| {
                Error::input(
                    output,
                    None,
                    "--frames needs an output pattern with a run of # for the frame number (out.####.exr)",
                )
            })
        })
        .collect::<Result<_>>()?;
    for (_, p) in &frames {
        crate::io::check_output(p, "output", IMAGE_EXT, &[source.origin()])?;
    }
    let start = Instant::now();
    let mut reads: Vec<PathBuf> = Vec::new();
    let mut per_frame = Vec::new();
    let mut writes = Vec::new();
    for (f, p) in &frames {
        let mut s = source.clone();
        s.frame = Some(*f);
        let o = render_one(&s, p, params, progress)?;
        for r in o.reads {
            if !reads.contains(&r) {
                reads.push(r);
            }
        }
        per_frame.push(o.json);
        writes.push(p.clone());
    }
    let seconds = start.elapsed().as_secs_f64();
    let json = json!({
        "scene": source.origin().display().to_string(),
        "output": output.display().to_string(),
        "frames": per_frame,
        "seconds": seconds,
    });
    let line = format!(
        "{}: frames {}..{} ({} images) in {seconds:.3} s",
        output.display(),
        range.first,
        range.last,
        frames.len()
    );
    let w: Vec<&Path> = writes.iter().map(|p| p.as_path()).collect();
    Ok(outcome(json, line, Vec::new(), reads, &w))
}

/// One image, one frame (or the scene as it stands), whole or one band.
fn render_one(
    source: &crate::load::Source,
    output: &Path,
    params: &RenderParams,
    progress: &dyn Progress,
) -> Result<Outcome> {
    let start = Instant::now();
    let exts: &[&str] = if params.tile.is_some() {
        &["exr"]
    } else {
        IMAGE_EXT
    };
    crate::io::check_output(output, "output", exts, &[source.origin()])?;
    let loaded = crate::load::load_source(source)?;
    let read: Vec<&Path> = loaded.files.iter().map(|f| f.as_path()).collect();
    crate::io::same_as_input(output, "output", &read)?;
    let scene = &loaded.scene;
    let load_seconds = start.elapsed().as_secs_f64();
    let full_height = params.height.unwrap_or(scene.camera.height);
    let full_width = params.width.unwrap_or(scene.camera.width);
    let rows = match params.tile {
        Some(t) if t.n > full_height => {
            return Err(Error::usage(format!(
                "--tile {}/{}: the image has only {full_height} rows",
                t.k, t.n
            )));
        }
        Some(t) => Some(t.rows(full_height)),
        None => None,
    };
    let options = crate::render::trace::RenderOptions {
        width: params.width,
        height: params.height,
        spp: params.spp,
        mode: crate::render::trace::Mode::of(params.reference, params.world),
        rows,
        offset: params.pixel_offset.map_or((0.0, 0.0), |o| (o.dx, o.dy)),
    };
    let t0 = Instant::now();
    let cpu0 = crate::limits::cpu_seconds();
    let (image, stats) = crate::render::trace::render(scene, &options, progress)?;
    let render_seconds = t0.elapsed().as_secs_f64();
    let core_seconds = crate::limits::cpu_seconds() - cpu0;
    let bytes = match rows {
        Some((y0, _)) => {
            let band = crate::render::image::Band {
                image,
                y0,
                full: (full_width, full_height),
            };
            let b = crate::render::image::encode_exr_band(&band)?;
            crate::io::write_atomic(output, &b)?;
            b.len()
        }
        None => crate::render::image::write(output, &image)?,
    };
    let seconds = start.elapsed().as_secs_f64();
    let (_, spp) = crate::render::trace::resolve(scene, &options)?;
    let json = json!({
        "scene": source.origin().display().to_string(),
        "output": output.display().to_string(),
        "mode": crate::render::trace::Mode::of(params.reference, params.world).name(),
        "width": full_width,
        "height": full_height,
        "rows": rows.map(|(a, b)| [a, b]),
        "tile": params.tile.map(|t| [t.k, t.n]),
        "frame": source.frame,
        "spp": spp,
        "seconds": seconds,
        "load_seconds": load_seconds,
        "render_seconds": render_seconds,
        "primary_rays": stats.primary_rays,
        "shadow_rays": stats.shadow_rays,
        "voxel_steps": stats.voxel_steps,
        "shadow_steps": stats.shadow_steps,
        "shadow_lookups": stats.shadow_lookups,
        "shading_points": stats.shading_points,
        "bvh_nodes": stats.bvh_nodes,
        "intervals": stats.intervals,
        "curved_tests": stats.curved_tests,
        "core_seconds": core_seconds,
        "estimated_core_seconds": crate::render::cost::core_seconds(&stats.estimate),
        "estimate_counts": stats.estimate,
        "shells": scene.patches,
        "merged_shells": scene.shells.len() - scene.lod_shells(),
        "lod_shells": scene.lod_shells(),
        "triangles": scene.triangles.len(),
        "file_bytes": bytes,
        "peak_rss_bytes": crate::limits::peak_rss_bytes(),
    });
    let what = match (rows, source.frame) {
        (Some((a, b)), _) => format!(" rows {a}..{b}"),
        (None, Some(f)) => format!(" frame {f}"),
        _ => String::new(),
    };
    let line = format!(
        "{}: {}x{}{what} at {} spp, {} primary and {} shadow rays, {} voxel steps, {:.3} s",
        output.display(),
        full_width,
        full_height,
        spp,
        stats.primary_rays,
        stats.shadow_rays,
        stats.voxel_steps,
        seconds
    );
    Ok(outcome(
        json,
        line,
        loaded.warnings,
        loaded.files,
        &[output],
    ))
}

/// Join the bands of `vtex render --tile` into one image (any order; they must cover it
/// exactly once): byte-identical to the unsplit render.
pub fn merge(parts: &[PathBuf], output: &Path) -> Result<Outcome> {
    let start = Instant::now();
    let inputs: Vec<&Path> = parts.iter().map(|p| p.as_path()).collect();
    crate::io::check_output(output, "output", IMAGE_EXT, &inputs)?;
    let mut bands = Vec::with_capacity(parts.len());
    for p in parts {
        bands.push((p.clone(), crate::render::image::read_band(p)?));
    }
    let image = crate::render::image::merge(&bands)?;
    let bytes = crate::render::image::write(output, &image)?;
    let seconds = start.elapsed().as_secs_f64();
    let json = json!({
        "output": output.display().to_string(),
        "parts": parts.len(),
        "width": image.width,
        "height": image.height,
        "file_bytes": bytes,
        "seconds": seconds,
    });
    let line = format!(
        "{}: {} parts -> {}x{}, {bytes} bytes in {seconds:.3} s",
        output.display(),
        parts.len(),
        image.width,
        image.height
    );
    Ok(outcome(json, line, Vec::new(), parts.to_vec(), &[output]))
}

/// Compare two images; with `diff`, also write the difference map.
pub fn compare(a: &Path, b: &Path, diff: Option<&Path>, params: &CompareParams) -> Result<Outcome> {
    for (flag, v) in [("max-rmse", params.max_rmse), ("max-flip", params.max_flip)] {
        if let Some(v) = v.filter(|v| !(v.is_finite() && *v >= 0.0)) {
            return Err(Error::usage(format!(
                "--{flag} {v}: expected a finite number >= 0"
            )));
        }
    }
    if let Some(d) = diff {
        crate::io::check_output(d, "--diff", IMAGE_EXT, &[a, b])?;
        if !(params.diff_scale.is_finite() && params.diff_scale > 0.0) {
            return Err(Error::usage(format!(
                "--diff-scale {}: expected a positive number",
                params.diff_scale
            )));
        }
    }
    let ia = crate::render::image::read(a)?;
    let ib = crate::render::image::read(b)?;
    let c = crate::render::image::compare(&ia, &ib)?;
    if let Some(d) = diff {
        let map = crate::render::image::difference_image(&ia, &ib, params.diff_scale)?;
        crate::render::image::write(d, &map)?;
    }
    let mut json = serde_json::to_value(c).map_err(|e| Error::failure(format!("json: {e}")))?;
    if let Some(d) = diff {
        json["diff"] = json!(d.display().to_string());
    }
    let line = format!(
        "rmse {:.6}  psnr {:.2} dB  mae {:.6}  flip {:.4}  mean {:.4?} vs {:.4?}  ({}x{})",
        c.rmse, c.psnr, c.mae, c.flip, c.mean_a, c.mean_b, c.width, c.height
    );
    // The difference map is written first: it is what one looks at when the limit fails.
    for (what, got, limit) in [
        ("rmse", c.rmse, params.max_rmse),
        ("flip", c.flip, params.max_flip),
    ] {
        if let Some(limit) = limit.filter(|l| got > *l) {
            return Err(Error::failure(format!(
                "{} vs {}: {what} {got:.6} exceeds --max-{what} {limit} ({line})",
                crate::text::shown(a),
                crate::text::shown(b)
            )));
        }
    }
    let writes: Vec<&Path> = diff.into_iter().collect();
    Ok(outcome(
        json,
        line,
        Vec::new(),
        vec![a.to_path_buf(), b.to_path_buf()],
        &writes,
    ))
}

/// The rule of Makefile depfiles (`cc -MD`): `target: dep dep ...`, spaces and `#`, `$`
/// escaped, one dependency per continued line.
pub fn depfile(target: &Path, deps: &[PathBuf]) -> String {
    fn esc(p: &Path) -> String {
        let mut out = String::new();
        for c in p.to_string_lossy().chars() {
            match c {
                ' ' | '#' | '\\' => {
                    out.push('\\');
                    out.push(c);
                }
                '$' => out.push_str("$$"),
                ':' => out.push_str("\\:"),
                _ => out.push(c),
            }
        }
        out
    }
    let mut seen = std::collections::BTreeSet::new();
    let mut text = format!("{}:", esc(target));
    for d in deps {
        if seen.insert(d.clone()) {
            text.push_str(" \\\n  ");
            text.push_str(&esc(d));
        }
    }
    text.push('\n');
    text
}

/// The checks of `preview`, before any work.
pub fn check_preview(texel: &Path, output: &Path, size: u32) -> Result<()> {
    crate::io::check_output(output, "--preview", IMAGE_EXT, &[texel])?;
    if !(16..=2048).contains(&size) {
        return Err(Error::usage(format!(
            "--preview-size {size}: expected 16..2048 pixels"
        )));
    }
    Ok(())
}

/// The texel rendered at each octree level side by side (the leaves, then every coarser level
/// down to 4^3), each panel `size` pixels square and labelled with its level, resolution and
/// stored nodes: the paper's figure 4 row, for `vtex inspect --preview`.
pub fn preview(texel: &Path, output: &Path, size: u32) -> Result<Outcome> {
    check_preview(texel, output, size)?;
    let bytes = crate::io::read_input(texel)?;
    let t = crate::format::vtex::decode(texel, &bytes)?;
    let octree = &t.octree;
    // The unit square the texel stands on, as the loader reads base meshes.
    let tmp = tempfile::tempdir().map_err(|e| Error::failure(format!("temporary folder: {e}")))?;
    let plane = tmp.path().join("plane.obj");
    std::fs::write(
        &plane,
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nf 1/1 2/2 3/3 4/4\n",
    )
    .map_err(|e| Error::failure(format!("temporary plane: {e}")))?;
    let absolute = std::path::absolute(texel).map_err(|e| Error::input(texel, None, e))?;
    let table: toml::Table = toml::toml! {
        background = [0.55, 0.7, 0.9]
        ambient = [0.12, 0.14, 0.18]
        [camera]
        eye = [0.5, -1.3, 1.1]
        target = [0.5, 0.5, 0.3]
        fov = 40.0
        [[light]]
        kind = "directional"
        direction = [-0.4, 0.6, -1.0]
        color = [1.0, 0.97, 0.9]
        intensity = 2.5
    };
    let mut table = table;
    let mut desc = toml::Table::new();
    desc.insert("mesh".into(), plane.display().to_string().into());
    desc.insert("texel".into(), absolute.display().to_string().into());
    desc.insert("height".into(), 1.0.into());
    desc.insert(
        "base_color".into(),
        toml::Value::Array(vec![0.2.into(), 0.15.into(), 0.08.into()]),
    );
    table.insert(
        "texel".into(),
        toml::Value::Array(vec![toml::Value::Table(desc)]),
    );
    let source = crate::load::Source {
        origin: texel.to_path_buf(),
        inline: Some(table),
        dir: tmp.path().to_path_buf(),
        outputs: Default::default(),
        frame: None,
    };
    let mut loaded = crate::load::load_source(&source)?;
    let depth = octree.levels() as u32 - 1;
    let options = crate::render::trace::RenderOptions {
        width: Some(size),
        height: Some(size),
        spp: Some(1),
        mode: crate::render::trace::Mode::Volume,
        rows: None,
        offset: (0.0, 0.0),
    };
    let mut panels = Vec::new();
    for level in (depth.min(2)..=depth).rev() {
        loaded.scene.settings.max_level = level as f64;
        let (mut img, _) =
            crate::render::trace::render(&loaded.scene, &options, &crate::progress::Silent)?;
        let res = 1u64 << level;
        let lines = [
            format!("L{level}"),
            format!("{res}^3"),
            octree.level_counts[level as usize].to_string(),
        ];
        crate::render::image::draw_label(&mut img, 4, 4, &lines, (size / 80).max(1));
        panels.push(img);
    }
    let image = crate::render::image::montage(&panels)?;
    let written = crate::render::image::write(output, &image)?;
    let json = json!({
        "preview": output.display().to_string(),
        "levels": panels.len(),
        "width": image.width,
        "height": image.height,
        "file_bytes": written,
    });
    let line = format!(
        "{}: {} levels side by side, {}x{}",
        output.display(),
        panels.len(),
        image.width,
        image.height
    );
    Ok(Outcome {
        json,
        line,
        warnings: Vec::new(),
        reads: vec![texel.to_path_buf()],
        writes: vec![output.to_path_buf()],
    })
}

/// What `vtex export` writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum ExportTo {
    /// One OpenVDB file (.vdb): float grids `density`, `sggx_xx` ... `sggx_yz`, vec3 `albedo`.
    Vdb,
    /// A folder: Mitsuba 3 grids `density.vol`, `albedo.vol`, `sggx.vol` and `scene.xml`.
    Mitsuba,
}

/// The export parameters (`vtex export`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, clap::Args)]
#[serde(deny_unknown_fields)]
pub struct ExportParams {
    /// The format: `vdb` (a .vdb file) or `mitsuba` (a folder of .vol grids and scene.xml).
    #[arg(long = "to", value_enum)]
    pub to: ExportTo,
    /// The octree level to export, 0 (the root, 1^3) to the leaves (the default).
    #[arg(long)]
    #[serde(default)]
    pub level: Option<usize>,
    /// Refuse a level holding more voxels than this (merged regions count every voxel).
    #[arg(long, default_value_t = crate::voxelize::DEFAULT_MAX_VOXELS)]
    #[serde(default = "default_max_voxels")]
    pub max_voxels: u64,
    /// Mitsuba: samples per pixel in the scene's sampler.
    #[arg(long, default_value_t = 64)]
    #[serde(default = "default_export_spp")]
    pub spp: u32,
    /// Mitsuba: the scene's image side in pixels.
    #[arg(long, default_value_t = 256)]
    #[serde(default = "default_export_size")]
    pub size: u32,
}

fn default_export_spp() -> u32 {
    64
}

fn default_export_size() -> u32 {
    256
}

/// The files `vtex export --to mitsuba` writes into its folder.
pub const MITSUBA_FILES: [&str; 4] = ["density.vol", "albedo.vol", "sggx.vol", "scene.xml"];

/// Export one level of a texel to OpenVDB or Mitsuba 3.
pub fn export(texel: &Path, output: &Path, params: &ExportParams) -> Result<Outcome> {
    let start = Instant::now();
    match params.to {
        ExportTo::Vdb => crate::io::check_output(output, "output", &["vdb"], &[texel])?,
        ExportTo::Mitsuba => {
            if output.exists() && !output.is_dir() {
                return Err(Error::input(
                    output,
                    None,
                    "--to mitsuba writes a folder, and this is a file",
                ));
            }
            if !crate::io::parent_dir(output).is_dir() {
                return Err(Error::input(
                    output,
                    None,
                    format!(
                        "output's folder {} does not exist",
                        crate::text::shown(crate::io::parent_dir(output))
                    ),
                ));
            }
            for f in MITSUBA_FILES {
                crate::io::same_as_input(&output.join(f), "output", &[texel])?;
            }
            if !(1..=1 << 16).contains(&params.spp) || !(1..=8192).contains(&params.size) {
                return Err(Error::usage(format!(
                    "--spp {} --size {}: expected 1..65536 samples and 1..8192 pixels",
                    params.spp, params.size
                )));
            }
        }
    }
    let bytes = crate::io::read_input(texel)?;
    let t = crate::format::vtex::decode(texel, &bytes)?;
    let level_index = params.level.unwrap_or(t.octree.levels() - 1);
    if params.to == ExportTo::Mitsuba && level_index < t.octree.levels() {
        // Dense grids: 10 floats per voxel of the level.
        let dense = 1u64 << (3 * level_index as u64);
        if let Some(why) = crate::limits::memory_exceeded("dense Mitsuba voxels", dense, 80) {
            return Err(Error::usage(format!("--level {level_index}: {why}")));
        }
    }
    let level = crate::export::level(&t, level_index, params.max_voxels)?;
    let mut files = Vec::new();
    let mut written = 0usize;
    match params.to {
        ExportTo::Vdb => {
            let out = crate::export::vdb_bytes(&level, &bytes);
            crate::io::write_atomic(output, &out)?;
            written += out.len();
            files.push(output.to_path_buf());
        }
        ExportTo::Mitsuba => {
            if !output.is_dir() {
                std::fs::create_dir(output).map_err(|e| Error::input(output, None, e))?;
            }
            for (name, data) in crate::export::mitsuba_grids(&level) {
                crate::io::write_atomic(&output.join(name), &data)?;
                written += data.len();
                files.push(output.join(name));
            }
            let xml = crate::export::mitsuba_scene(&level, params.spp, params.size);
            crate::io::write_atomic(&output.join("scene.xml"), xml.as_bytes())?;
            written += xml.len();
            files.push(output.join("scene.xml"));
        }
    }
    let seconds = start.elapsed().as_secs_f64();
    let to = match params.to {
        ExportTo::Vdb => "vdb",
        ExportTo::Mitsuba => "mitsuba",
    };
    let json = json!({
        "input": texel.display().to_string(),
        "output": output.display().to_string(),
        "to": to,
        "level": level.level,
        "resolution": level.resolution,
        "voxels": level.voxels.len(),
        "voxel_size": level.voxel_size().to_array(),
        "files": files.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "bytes": written,
        "seconds": seconds,
    });
    let line = format!(
        "{}: level {} ({}^3), {} voxels -> {to}, {written} bytes in {seconds:.3} s",
        output.display(),
        level.level,
        level.resolution,
        level.voxels.len(),
    );
    let writes: Vec<&Path> = files.iter().map(|p| p.as_path()).collect();
    Ok(outcome(
        json,
        line,
        Vec::new(),
        vec![texel.to_path_buf()],
        &writes,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_paths_and_tile_rows_follow_the_farm_conventions() {
        let p = |s: &str, f| frame_path(Path::new(s), f).map(|p| p.display().to_string());
        assert_eq!(p("out.####.exr", 7).as_deref(), Some("out.0007.exr"));
        assert_eq!(
            p("shot#/out.##.exr", 123).as_deref(),
            Some("shot#/out.123.exr")
        );
        assert_eq!(p("out.#.png", 42).as_deref(), Some("out.42.png"));
        assert_eq!(p("out.####.exr", -3).as_deref(), Some("out.-003.exr"));
        assert_eq!(p("out.exr", 1), None);
        // Bands cover every row once, at any N.
        for h in [1u32, 37, 444] {
            for n in 1..=h.min(9) {
                let mut next = 0;
                for k in 1..=n {
                    let (a, b) = Tile { k, n }.rows(h);
                    assert_eq!(a, next);
                    assert!(b > a);
                    next = b;
                }
                assert_eq!(next, h);
            }
        }
        assert!("0/3".parse::<Tile>().is_err() && "2/1".parse::<Tile>().is_err());
        assert_eq!(
            "1..240".parse::<FrameRange>(),
            Ok(FrameRange {
                first: 1,
                last: 240
            })
        );
        assert!("5..1".parse::<FrameRange>().is_err());
    }
}
