//! `vtex bench`: throughput on standard cases, best of several runs. Benchmarks measure; tests
//! check — nothing here asserts a time. Numbers are only meaningful from a release build.

use crate::error::Result;
use crate::filter::{BuildOptions, build as build_octree, rule_error};
use crate::math::hemisphere_directions;
use crate::progress::Silent;
use crate::texel::octree::FilterRule;
use crate::voxelize::{VoxelizeOptions, voxelize as run_voxelize};
use rayon::prelude::*;
use serde_json::{Map, Value, json};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// One benchmark case: a name and named figures.
pub struct BenchResult {
    pub case: String,
    pub values: Map<String, Value>,
}

impl BenchResult {
    fn new(case: String, values: Value) -> BenchResult {
        BenchResult {
            case,
            values: values.as_object().cloned().unwrap_or_default(),
        }
    }

    pub fn line(&self) -> String {
        let mut s = format!("{:<36}", self.case);
        for (k, v) in &self.values {
            match v.as_f64() {
                Some(f) if v.is_f64() => s += &format!(" {k}={f:.4}"),
                _ => s += &format!(" {k}={v}"),
            }
        }
        s
    }

    pub fn to_json(&self) -> Value {
        let mut m = self.values.clone();
        m.insert("case".into(), Value::String(self.case.clone()));
        Value::Object(m)
    }
}

/// Where the benchmarks find their inputs: the shared assets and the committed fixtures (the
/// `--assets` and `--fixtures` flags; nothing is taken from where vtex was built).
pub struct Inputs {
    pub assets: PathBuf,
    pub fixtures: PathBuf,
    /// Bake the render benchmarks' texels with `--calibrate-chains`.
    pub calibrate_chains: bool,
}

impl Inputs {
    fn sample(&self, name: &str) -> PathBuf {
        self.fixtures.join("samples").join(name)
    }
}

fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|f| f.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// Best wall time of `f` over `repeat` runs, with the last result.
fn best_of<T>(repeat: u32, mut f: impl FnMut() -> Result<T>) -> Result<(f64, T)> {
    let mut best = f64::INFINITY;
    let mut last = None;
    for _ in 0..repeat.max(1) {
        let t = Instant::now();
        let r = f()?;
        best = best.min(t.elapsed().as_secs_f64());
        last = Some(r);
    }
    Ok((best, last.expect("repeat >= 1 runs at least once")))
}

/// Voxelize the shared assets and the fixtures at the resolutions.
pub fn voxelize(inputs: &Inputs, repeat: u32) -> Result<Vec<BenchResult>> {
    let assets = &inputs.assets;
    let cases = [
        (assets.join("GlassVaseFlowers.glb"), 256u32),
        (assets.join("spot_quadrangulated.obj"), 512),
        (inputs.sample("lawn.obj"), 128),
        (inputs.sample("bush.obj"), 256),
    ];
    let mut out = Vec::new();
    for (path, n) in cases {
        let options = VoxelizeOptions {
            resolution: n,
            ..Default::default()
        };
        let mesh = crate::mesh::load(&path)?;
        let (seconds, (leaves, stats)) =
            best_of(repeat, || run_voxelize(&mesh, &options, &Silent))?;
        let (total, bytes) = best_of(repeat, || {
            let mesh = crate::mesh::load(&path)?;
            let (leaves, _) = run_voxelize(&mesh, &options, &Silent)?;
            crate::format::leaves::encode(&leaves)
        })?;
        out.push(BenchResult::new(
            format!("voxelize {} N={n}", file_name(&path)),
            json!({
                "triangles": stats.triangles,
                "voxels": leaves.leaves.len(),
                "pieces": stats.pieces,
                "seconds": seconds,
                "mpieces_per_s": stats.pieces as f64 / seconds / 1e6,
                "total_seconds": total,
                "file_bytes": bytes.len(),
                "threads": rayon::current_num_threads(),
            }),
        ));
    }
    Ok(out)
}

/// Build octrees of the fixtures (the bush at N = 256 is the case) and measure the three
/// filter rules against the exact extinction.
pub fn filter(inputs: &Inputs, repeat: u32) -> Result<Vec<BenchResult>> {
    let unit = Some((glam::DVec3::ZERO, glam::DVec3::ONE));
    let cases = [
        ("bush.obj", 256u32, false, None),
        ("lawn.obj", 128, true, unit),
        ("hair.obj", 128, true, unit),
        ("buildings.obj", 128, false, None),
        ("aluminium.obj", 128, false, None),
    ];
    let mut out = Vec::new();
    for (name, n, cyclic, bounds) in cases {
        let mesh = crate::mesh::load(&inputs.sample(name))?;
        let options = VoxelizeOptions {
            resolution: n,
            cyclic,
            bounds,
            ..Default::default()
        };
        let (leaves, _) = run_voxelize(&mesh, &options, &Silent)?;
        let (seconds, octree) =
            best_of(repeat, || build_octree(&leaves, &BuildOptions::default()))?;
        let texel = crate::texel::Texel {
            octree,
            phong: Default::default(),
        };
        let (encode_seconds, bytes) = best_of(repeat, || crate::format::vtex::encode(&texel))?;
        let t = &texel.octree;
        let header = crate::format::vtex::open(Path::new("bench.vtex"), &bytes)?;
        let node_bytes: u64 = header
            .reader
            .sections
            .iter()
            .filter(|s| &s.id != b"SRCT")
            .map(|s| s.stored_len)
            .sum();
        out.push(BenchResult::new(
            format!("filter {name} N={n}"),
            json!({
                "leaves": t.leaf_count,
                "stored_nodes": t.stored_nodes(),
                "compression": t.compression(),
                "seconds": seconds,
                "encode_seconds": encode_seconds,
                "file_bytes": bytes.len(),
                "raw_bytes_per_node": crate::format::vtex::NODE_BYTES,
                "bytes_per_node": node_bytes as f64 / t.stored_nodes() as f64,
                "source_triangle_bytes": bytes.len() as u64 - node_bytes,
                "threads": rayon::current_num_threads(),
            }),
        ));
    }
    out.extend(calibration_and_rules(inputs)?);
    Ok(out)
}

/// Calibration (its fit per level, and the mean transmittance of 4,000 random lines across the
/// texel, the triangles' against each level's, calibrated or not) and rule accuracy (relative
/// L1 error of the parents' extinction over 64 directions) on four samples at 64^3.
fn calibration_and_rules(inputs: &Inputs) -> Result<Vec<BenchResult>> {
    let unit = Some((glam::DVec3::ZERO, glam::DVec3::ONE));
    let mut out = Vec::new();
    let dirs = hemisphere_directions(64);
    for (name, n, cyclic, bounds) in [
        ("lawn.obj", 64u32, true, unit),
        ("hair.obj", 64, true, unit),
        ("bush.obj", 64, false, None),
        ("buildings.obj", 64, false, None),
    ] {
        let mesh = crate::mesh::load(&inputs.sample(name))?;
        let options = VoxelizeOptions {
            resolution: n,
            cyclic,
            bounds,
            ..Default::default()
        };
        let (leaves, _) = run_voxelize(&mesh, &options, &Silent)?;
        // Calibration: its fit per level, and the mean transmittance of 4,000 random lines
        // across the texel, the triangles' against each level's, calibrated or not.
        // One build; calibrating its octree is what `build` does by default (these fixtures
        // are not alpha-cut), so the filtered and calibrated texels differ only in `KEXT`.
        let filtered = crate::texel::Texel {
            octree: build_octree(
                &leaves,
                &BuildOptions {
                    calibrate: false,
                    ..Default::default()
                },
            )?,
            phong: Default::default(),
        };
        let (extinction, fits) = crate::filter::calibrate::calibrate(&filtered.octree);
        let mut calibrated = filtered.clone();
        calibrated.octree.extinction = extinction;
        // And calibrated against chains of cells (`--calibrate-chains`).
        let mut chains = filtered.clone();
        chains.octree.extinction =
            crate::filter::calibrate::calibrate_with(&filtered.octree, true).0;
        let (geo, levels) = transmittance_by_level(&[&calibrated, &chains, &filtered], 4000, None);
        let mut v = Map::new();
        v.insert("T_geometry".into(), json!(geo));
        for (tag, levels) in ["calibrated", "chains", "filtered"].iter().zip(&levels) {
            for (l, t) in levels.iter().enumerate() {
                v.insert(format!("T_{tag}_L{l}"), json!(t));
            }
        }
        for f in fits.iter().filter(|f| f.nodes > 0) {
            v.insert(format!("fit_residual_L{}", f.level), json!(f.residual));
            v.insert(
                format!("filtered_error_L{}", f.level),
                json!(f.filtered_error),
            );
        }
        out.push(BenchResult::new(
            format!("calibration {name} N={n}"),
            Value::Object(v),
        ));
        for rule in FilterRule::all() {
            let errs = rule_error(&leaves, rule, &dirs);
            let mut v = Map::new();
            for e in &errs {
                v.insert(format!("L{}_mean", e.level), json!(e.mean));
                v.insert(format!("L{}_max", e.level), json!(e.max));
            }
            out.push(BenchResult::new(
                format!("rule {} {name} N={n}", rule.name()),
                Value::Object(v),
            ));
        }
    }
    Ok(out)
}

/// Map a generated 100,352-triangle grid (the case), the fixture bases and the shared
/// assets into patch sets, including encoding the `.vpatch` bytes.
pub fn map(inputs: &Inputs, repeat: u32) -> Result<Vec<BenchResult>> {
    let assets = &inputs.assets;
    use crate::format::vpatch::{PatchSet, TexelRef, encode};
    use crate::map::{build_patches, grid_mesh};
    use crate::patches::MapOptions;
    let bases = inputs.fixtures.join("bases");
    let mut cases: Vec<(String, crate::mesh::Mesh)> =
        vec![("grid 224x224x2 triangles".into(), grid_mesh(224, 224))];
    for p in [
        bases.join("hill.obj"),
        bases.join("torus.obj"),
        bases.join("cubes.obj"),
        assets.join("spot_quadrangulated.obj"),
        assets.join("GlassVaseFlowers.glb"),
    ] {
        cases.push((file_name(&p), crate::mesh::load(&p)?));
    }
    let mut out = Vec::new();
    for (name, mesh) in cases {
        let options = MapOptions {
            height: 0.01,
            ..Default::default()
        };
        let (seconds, (patches, stats)) = best_of(repeat, || build_patches(&mesh, &options))?;
        let set = PatchSet {
            patches,
            options,
            texel: TexelRef {
                path: "t.vtex".into(),
                hash: [0; 32],
            },
            base: None,
        };
        let (encode_seconds, bytes) = best_of(repeat, || encode(&set))?;
        out.push(BenchResult::new(
            format!("map {name}"),
            json!({
                "triangles": mesh.triangle_count(),
                "input_faces": stats.input_faces,
                "patches": stats.patches,
                "folded": stats.folded,
                "degenerate": stats.degenerate,
                "seconds": seconds,
                "encode_seconds": encode_seconds,
                "file_bytes": bytes.len(),
                "threads": rayon::current_num_threads(),
            }),
        ));
    }
    Ok(out)
}

const SKY: &str = "background = [0.55, 0.7, 0.9]\nambient = [0.12, 0.14, 0.18]\n";
const SUN: &str = "[[light]]\nkind = \"directional\"\ndirection = [-0.4, 0.6, -1.0]\ncolor = [1.0, 0.97, 0.9]\nintensity = 2.5\n";

fn camera(eye: [f64; 3], target: [f64; 3], fov: f64, size: u32) -> String {
    format!(
        "[camera]\neye = [{}, {}, {}]\ntarget = [{}, {}, {}]\nfov = {fov}\nwidth = {size}\nheight = {size}\n",
        eye[0], eye[1], eye[2], target[0], target[1], target[2]
    )
}

fn texel_on(
    base: &str,
    texel: &str,
    height: f64,
    tiles: (f64, f64),
    base_color: [f64; 3],
) -> String {
    format!(
        "[[texel]]\nmesh = \"{base}\"\ntexel = \"{texel}\"\nheight = {height}\ntiles = [{}, {}]\nbase_color = [{}, {}, {}]\n",
        tiles.0, tiles.1, base_color[0], base_color[1], base_color[2]
    )
}

/// The benchmark scenes: name, scene text. Files they need are written into `dir` by `prepare`.
fn bench_scenes(size: u32) -> Vec<(&'static str, String)> {
    let soil = [0.2, 0.15, 0.08];
    vec![
        // Figure 4: one 256^3 texel (the bush) on a single patch, seen whole.
        (
            "fig4-single-texel",
            format!(
                "{SKY}{}{SUN}{}",
                camera([0.5, -1.3, 1.1], [0.5, 0.5, 0.3], 40.0, size),
                texel_on("unit.obj", "bush256.vtex", 1.0, (1.0, 1.0), soil)
            ),
        ),
        // Figure 7: the 16-blade lawn (128^3) on 1404 bilinear patches.
        (
            "fig7-lawn-1404",
            format!(
                "{SKY}{}{SUN}{}",
                camera([2.6, -1.6, 1.4], [2.6, 1.4, 0.0], 45.0, size),
                texel_on("terrain1404.obj", "lawn128.vtex", 0.08, (6.0, 6.0), soil)
            ),
        ),
        // Figure 6: 50 x 500 bush texels (256^3) on a plane 5 x 50 (its UVs are its x, y, so
        // 10 tiles per unit).
        (
            "fig6-bush-50x500",
            format!(
                "{SKY}{}{SUN}{}",
                camera([2.5, -2.0, 2.0], [2.5, 12.0, 0.0], 45.0, size),
                texel_on("strip.obj", "bush256.vtex", 0.1, (10.0, 10.0), soil)
            ),
        ),
        // The same screen area with 10x larger texels: 5 x 50 bushes.
        (
            "fig6-bush-5x50",
            format!(
                "{SKY}{}{SUN}{}",
                camera([2.5, -2.0, 2.0], [2.5, 12.0, 0.0], 45.0, size),
                texel_on("strip.obj", "bush256.vtex", 1.0, (1.0, 1.0), soil)
            ),
        ),
    ]
}

/// Grid bases of the patch-count pairs: `(file, quads along x, along y, rolling)` over a 10 x
/// 100 plane, flat or rolling (`grid_obj`).
const GRIDS: [(&str, u32, u32, bool); 4] = [
    ("grid50x500.obj", 50, 500, false),
    ("grid5x50.obj", 5, 50, false),
    ("rolling50x500.obj", 50, 500, true),
    ("rolling5x50.obj", 5, 50, true),
];

/// The patch-count pairs (issue 14): lawn and bush fields on a 10 x 100 plane subdivided into
/// one patch per tile, 50 x 500 tiles against 5 x 50 (texels 10x larger, as tall as wide), at
/// 160 x 160, from three views: across the field from above the large texels' tops
/// ("grazing"), from inside the large texels' layer ("low"), and looking down ("steep"); flat,
/// and over a gently rolling field ("-rolling": curved patches, level-of-detail trees).
fn patch_count_scenes() -> Vec<(String, String)> {
    let soil = [0.2, 0.15, 0.08];
    let views = [
        ("grazing", [5.0, -2.0, 2.5], [5.0, 60.0, 0.0]),
        ("low", [5.0, -2.0, 0.5], [5.0, 40.0, 0.0]),
        ("steep", [5.0, -4.0, 10.0], [5.0, 25.0, 0.0]),
    ];
    let mut out = Vec::new();
    for (texel, file) in [("lawn", "lawn128.vtex"), ("bush", "bush256.vtex")] {
        for (view, eye, target) in views {
            for (grid, nx, _, rolling) in GRIDS {
                let height = 10.0 / nx as f64;
                let kind = if rolling { "-rolling" } else { "" };
                out.push((
                    format!("patches-{texel}-{view}{kind}-{nx}x{}", nx * 10),
                    format!(
                        "{SKY}{}{SUN}{}",
                        camera(eye, target, 40.0, 160),
                        texel_on(grid, file, height, (1.0, 1.0), soil)
                    ),
                ));
            }
        }
    }
    out
}

/// A grid of `nx` by `ny` quads over `[0, 10] x [0, 100]`, as OBJ text (no UVs: one tile per
/// patch): flat, or `rolling` over `z = 0.4 sin(0.6 x) cos(0.2 y)`.
fn grid_obj(nx: u32, ny: u32, rolling: bool) -> String {
    let z = |x: f64, y: f64| {
        if rolling {
            0.4 * (0.6 * x).sin() * (0.2 * y).cos()
        } else {
            0.0
        }
    };
    let title = format!("bench grid: {nx} x {ny} quads over [0,10] x [0,100]");
    crate::samples::height_grid(&title, (nx, ny), (10.0, 100.0), z, false)
}

/// Write the bases and bake the texels the benchmark scenes use (skipped when present).
fn prepare(inputs: &Inputs, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir)
        .map_err(|e| crate::Error::failure(format!("{}: {e}", dir.display())))?;
    // The committed bases, beside the scenes that name them.
    for (name, base) in [
        ("unit.obj", "plane.obj"),
        ("terrain1404.obj", "field.obj"),
        ("strip.obj", "strip.obj"),
    ] {
        let bytes = crate::io::read_input(&inputs.fixtures.join("bases").join(base))?;
        crate::io::write_atomic(&dir.join(name), &bytes)?;
    }
    for (name, nx, ny, rolling) in GRIDS {
        crate::io::write_atomic(&dir.join(name), grid_obj(nx, ny, rolling).as_bytes())?;
    }
    // Baked afresh every run (a second each): a texel left from an earlier vtex would measure
    // that vtex's filtering.
    let unit = Some((glam::DVec3::ZERO, glam::DVec3::ONE));
    for (name, sample, n, cyclic, bounds) in [
        ("bush256.vtex", "bush.obj", 256u32, false, None),
        ("lawn128.vtex", "lawn.obj", 128, true, unit),
    ] {
        let mesh = crate::mesh::load(&inputs.sample(sample))?;
        let options = VoxelizeOptions {
            resolution: n,
            cyclic,
            bounds,
            ..Default::default()
        };
        let build = BuildOptions {
            chains: inputs.calibrate_chains,
            ..Default::default()
        };
        let (octree, _) = crate::filter::bake(&mesh, &options, &build)?;
        let bytes = crate::format::vtex::encode(&crate::texel::Texel {
            octree,
            phong: Default::default(),
        })?;
        crate::io::write_atomic(&dir.join(name), &bytes)?;
    }
    Ok(())
}

/// Render a scene through the same library step as `vtex render` and return its JSON report.
/// The peak-memory figure is this render's own: the process's peak is reset first (Linux
/// `clear_refs`), so earlier renders of the benchmark do not count.
fn render_step(scene: &Path, out: &Path, spp: Option<u32>, reference: bool) -> Result<Value> {
    let params = crate::steps::RenderParams {
        spp,
        reference,
        ..Default::default()
    };
    render_with(scene, out, &params)
}

/// The converged truth of `scene` (and of `reseeded`, the same with its own sampling seed):
/// the mean of two `TRUTH_HALF_SPP` references written to `{tag}-a`, `{tag}-b` and `{tag}`
/// by `img`, its own noise (half the halves' RMSE difference), and the two halves' mean at
/// `TRUTH_SCALE` times the size (each half is rendered that size at `TRUTH_HALF_SPP /
/// TRUTH_SCALE^2` spp and box-averaged down: the same samples per pixel, and the fine image
/// gives the box prefilter moved by sub-pixel offsets). `world`: the world-space reference
/// (`--reference --world`).
fn converged_truth(
    scene: &Path,
    reseeded: &Path,
    img: &dyn Fn(&str) -> PathBuf,
    tag: &str,
    world: bool,
) -> Result<(
    crate::render::image::Image,
    f64,
    crate::render::image::Image,
)> {
    let mut halves = Vec::new();
    let mut fine = Vec::new();
    let scratch = img(&format!("{tag}-fine"));
    for (s, half) in [(scene, "a"), (reseeded, "b")] {
        let params = crate::steps::RenderParams {
            spp: Some(TRUTH_HALF_SPP / (TRUTH_SCALE * TRUTH_SCALE)),
            width: Some(FIDELITY_SIZE * TRUTH_SCALE),
            height: Some(FIDELITY_SIZE * TRUTH_SCALE),
            reference: true,
            world,
            ..Default::default()
        };
        render_with(s, &scratch, &params)?;
        let f = crate::render::image::read(&scratch)?;
        let h = crate::render::image::box_average(&f, TRUTH_SCALE, (0, 0))?;
        crate::render::image::write(&img(&format!("{tag}-{half}")), &h)?;
        halves.push(h);
        fine.push(f);
    }
    let _ = std::fs::remove_file(&scratch);
    let noise = crate::render::image::compare(&halves[0], &halves[1])?.rmse / 2.0;
    let truth = crate::render::image::mean(&halves)?;
    crate::render::image::write(&img(tag), &truth)?;
    Ok((truth, noise, crate::render::image::mean(&fine)?))
}

/// vtex's render of `scene` at 1 spp and `TRUTH_SCALE` times the fidelity size (written to
/// `scratch`, then removed), box-averaged down to the fidelity size as the truth is.
fn fine_box(scene: &Path, scratch: &Path) -> Result<crate::render::image::Image> {
    let params = crate::steps::RenderParams {
        spp: Some(1),
        width: Some(FIDELITY_SIZE * TRUTH_SCALE),
        height: Some(FIDELITY_SIZE * TRUTH_SCALE),
        ..Default::default()
    };
    render_with(scene, scratch, &params)?;
    let fine = crate::render::image::read(scratch)?;
    let _ = std::fs::remove_file(scratch);
    crate::render::image::box_average(&fine, TRUTH_SCALE, (0, 0))
}

fn render_with(scene: &Path, out: &Path, params: &crate::steps::RenderParams) -> Result<Value> {
    let _ = std::fs::write("/proc/self/clear_refs", "5");
    let source = crate::load::Source::file(scene);
    Ok(crate::steps::render(&source, out, params, &Silent)?.json)
}

/// The paper's render figures at 444 x 444, 1 spp (figure 6, 7 and 4 scenes), and the
/// apparent-complexity pair. Times are the render alone (scene loading reported beside).
pub fn render(inputs: &Inputs, dir: &Path, repeat: u32) -> Result<Vec<BenchResult>> {
    prepare(inputs, dir)?;
    let mut out = Vec::new();
    let mut times = std::collections::BTreeMap::new();
    let scenes = bench_scenes(444)
        .into_iter()
        .map(|(n, t)| (n.to_string(), t))
        .chain(patch_count_scenes());
    for (name, text) in scenes {
        let scene = dir.join(format!("{name}.toml"));
        crate::io::write_atomic(&scene, text.as_bytes())?;
        let mut best: Option<Value> = None;
        // The patch-count pairs take a tenth of a second each, where this machine's noise is
        // largest: three times the repeats.
        let runs = repeat.max(1) * if name.starts_with("patches-") { 3 } else { 1 };
        for _ in 0..runs {
            let v = render_step(&scene, &dir.join(format!("{name}.png")), None, false)?;
            let better = best
                .as_ref()
                .is_none_or(|b| v["render_seconds"].as_f64() < b["render_seconds"].as_f64());
            if better {
                best = Some(v);
            }
        }
        let v = best.unwrap_or_default();
        times.insert(name.clone(), v["render_seconds"].as_f64().unwrap_or(0.0));
        out.push(BenchResult::new(
            format!("render {name}"),
            json!({
                "render_seconds": v["render_seconds"],
                "load_seconds": v["load_seconds"],
                "primary_rays": v["primary_rays"],
                "shadow_rays": v["shadow_rays"],
                "voxel_steps": v["voxel_steps"],
                "shells": v["shells"],
                "merged_shells": v["merged_shells"],
                "lod_shells": v["lod_shells"],
                "shading_points": v["shading_points"],
                "peak_rss_mb": v["peak_rss_bytes"].as_f64().unwrap_or(0.0) / 1048576.0,
            }),
        ));
    }
    let (fine, coarse) = (
        times.get("fig6-bush-50x500").copied().unwrap_or(0.0),
        times.get("fig6-bush-5x50").copied().unwrap_or(0.0),
    );
    out.push(BenchResult::new(
        "apparent complexity".into(),
        json!({ "ratio_50x500_over_5x50": fine / coarse.max(1e-9) }),
    ));
    for (name, _) in patch_count_scenes() {
        let Some(pair) = name.strip_suffix("-50x500") else {
            continue;
        };
        let (fine, coarse) = (times[&name], times[&format!("{pair}-5x50")]);
        out.push(BenchResult::new(
            format!("apparent complexity {pair}"),
            json!({ "ratio_50x500_over_5x50": fine / coarse.max(1e-9) }),
        ));
    }
    Ok(out)
}

/// The cost model's fit (`render::cost`): the render benchmark's scenes at 160 x 160, each at 1
/// and 16 spp and as the 16-spp reference, their processor time (the least of `repeat` runs)
/// against their work counters. Fitted on every other scene (the training fold), reported on
/// all: per run the measured and predicted core-seconds, the full render's counts priced and
/// the pilot's estimate priced (what `--max-core-seconds` compares), and per fold the median
/// and largest relative error; last, the fitted per-unit costs, to paste into `cost::UNIT_NS`.
pub fn cost(inputs: &Inputs, dir: &Path, repeat: u32) -> Result<Vec<BenchResult>> {
    prepare(inputs, dir)?;
    // The constants being fitted must not refuse the renders that fit them.
    crate::limits::set_max_core_seconds(f64::INFINITY);
    let scenes: Vec<(String, String)> = bench_scenes(160)
        .into_iter()
        .map(|(n, t)| (n.to_string(), t))
        .chain(patch_count_scenes())
        .collect();
    let counts_of = |v: &Value, key: &str| -> [u64; 9] {
        std::array::from_fn(|k| match key {
            "" => v[crate::render::cost::COUNTERS[k]].as_u64().unwrap_or(0),
            _ => v[key][k].as_u64().unwrap_or(0),
        })
    };
    struct Run {
        name: String,
        training: bool,
        counts: [u64; 9],
        pilot: [u64; 9],
        seconds: f64,
    }
    let mut runs: Vec<Run> = Vec::new();
    for (i, (name, text)) in scenes.iter().enumerate() {
        let scene = dir.join(format!("{name}.toml"));
        crate::io::write_atomic(&scene, text.as_bytes())?;
        for (mode, spp, reference) in [
            ("1spp", 1, false),
            ("16spp", 16, false),
            ("reference", 16, true),
        ] {
            let mut best: Option<Value> = None;
            for _ in 0..repeat.max(1) {
                let v = render_step(
                    &scene,
                    &dir.join(format!("{name}.png")),
                    Some(spp),
                    reference,
                )?;
                let better = best
                    .as_ref()
                    .is_none_or(|b| v["core_seconds"].as_f64() < b["core_seconds"].as_f64());
                if better {
                    best = Some(v);
                }
            }
            let v = best.unwrap_or_default();
            runs.push(Run {
                name: format!("{name} {mode}"),
                training: i % 2 == 0,
                counts: counts_of(&v, ""),
                pilot: counts_of(&v, "estimate_counts"),
                seconds: v["core_seconds"].as_f64().unwrap_or(0.0),
            });
        }
    }
    let training: Vec<([u64; 9], f64)> = runs
        .iter()
        .filter(|r| r.training)
        .map(|r| (r.counts, r.seconds))
        .collect();
    let unit_ns = crate::render::cost::fit(&training);
    let price = |c: &[u64; 9]| {
        c.iter()
            .zip(unit_ns)
            .map(|(&n, u)| n as f64 * u)
            .sum::<f64>()
            * 1e-9
    };
    let mut out = Vec::new();
    let mut errors: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
    for Run {
        name,
        training,
        counts,
        pilot,
        seconds,
    } in &runs
    {
        let (model, estimate) = (price(counts), price(pilot));
        let fold = if *training { "training" } else { "held-out" };
        errors[usize::from(*training)].push((estimate / seconds.max(1e-9)).ln().abs());
        out.push(BenchResult::new(
            format!("cost {name}"),
            json!({
                "fold": fold,
                "core_seconds": seconds,
                "model_core_seconds": model,
                "estimated_core_seconds": estimate,
            }),
        ));
    }
    let [mut held_out, mut trained] = errors;
    for (fold, e) in [("held-out", &mut held_out), ("training", &mut trained)] {
        e.sort_by(f64::total_cmp);
        let median = e.get(e.len() / 2).copied().unwrap_or(0.0);
        let worst = e.last().copied().unwrap_or(0.0);
        out.push(BenchResult::new(
            format!("cost fold {fold}"),
            json!({
                "runs": e.len(),
                "median_factor": median.exp(),
                "worst_factor": worst.exp(),
            }),
        ));
    }
    out.push(BenchResult::new(
        "cost unit_ns".into(),
        Value::Object(
            crate::render::cost::COUNTERS
                .iter()
                .zip(unit_ns)
                .map(|(k, u)| (k.to_string(), json!(u)))
                .collect(),
        ),
    ));
    Ok(out)
}

/// Frames of the temporal-stability measure's slow camera move, and its image size.
const TEMPORAL_FRAMES: i64 = 8;
const TEMPORAL_SIZE: u32 = 160;
/// Samples per pixel of its converged truth frames (`--reference`).
const TEMPORAL_TRUTH_SPP: u32 = 256;

/// Temporal stability on a slow camera move (a sideways dolly of 2% of the view's distance over
/// `TEMPORAL_FRAMES` frames, under half a pixel a frame) over the lawn and the bush fields:
/// per view, the flicker of each sequence, the RMSE between consecutive frames averaged over
/// the move, for vtex at 1 spp (noise-free: at 1 spp a pixel's sample is its centre, so what
/// changes is the picture and its aliasing), at 16 spp with the per-frame seed and with one
/// seed for every frame (`frame_seed = false`), and for the converged truth (`--reference` at
/// `TEMPORAL_TRUTH_SPP` spp, whose own noise is reported beside: half the RMSE between two
/// seeds of the first frame, so its flicker holds about 1.4 times that on top of the motion);
/// and each sequence's temporal error, the RMS of its frame-to-frame changes minus the truth's
/// (what it flickers that the truth does not; the truth's noise is in it too).
pub fn temporal(inputs: &Inputs, dir: &Path) -> Result<Vec<BenchResult>> {
    prepare(inputs, dir)?;
    let soil = [0.2, 0.15, 0.08];
    let views: [(&str, [f64; 3], [f64; 3], String); 2] = [
        (
            "lawn-middle",
            [2.6, -0.6, 0.9],
            [2.6, 1.4, 0.0],
            texel_on("terrain1404.obj", "lawn128.vtex", 0.08, (6.0, 6.0), soil),
        ),
        (
            "bush-middle",
            [2.5, -1.0, 1.2],
            [2.5, 3.0, 0.0],
            texel_on("strip.obj", "bush256.vtex", 0.1, (10.0, 10.0), soil),
        ),
    ];
    views
        .into_iter()
        .map(|(name, eye, target, texel)| temporal_view(dir, name, eye, target, &texel))
        .collect()
}

/// One view of `temporal`: its four sequences rendered, their flicker and temporal error.
fn temporal_view(
    dir: &Path,
    name: &str,
    eye: [f64; 3],
    target: [f64; 3],
    texel: &str,
) -> Result<BenchResult> {
    let distance = (0..3)
        .map(|k| (target[k] - eye[k]).powi(2))
        .sum::<f64>()
        .sqrt();
    let end = [eye[0] + 0.02 * distance, eye[1], eye[2]];
    // `frame_seed` is a top-level key: before the first table.
    let scene_text = |seeded: bool| {
        format!(
            "frame_seed = {seeded}\n{SKY}{}{SUN}{texel}[[camera.key]]\nframe = 1\neye = [{}, {}, {}]\n[[camera.key]]\nframe = {TEMPORAL_FRAMES}\neye = [{}, {}, {}]\n",
            camera(eye, target, 40.0, TEMPORAL_SIZE),
            eye[0],
            eye[1],
            eye[2],
            end[0],
            end[1],
            end[2]
        )
    };
    let mut flicker = Vec::new();
    let mut sequences = Vec::new();
    for (what, spp, reference, seeded) in [
        ("vtex_1spp", 1, false, true),
        ("vtex_16spp", 16, false, true),
        ("vtex_16spp_fixed_seed", 16, false, false),
        ("truth", TEMPORAL_TRUTH_SPP, true, true),
    ] {
        let scene = dir.join(format!("temporal-{name}-{what}.toml"));
        crate::io::write_atomic(&scene, scene_text(seeded).as_bytes())?;
        let mut frames = Vec::new();
        for f in 1..=TEMPORAL_FRAMES {
            let img = dir.join(format!("temporal-{name}-{what}.{f}.exr"));
            let params = crate::steps::RenderParams {
                spp: Some(spp),
                reference,
                frame: Some(f),
                ..Default::default()
            };
            render_with(&scene, &img, &params)?;
            frames.push(crate::render::image::read(&img)?);
        }
        let mut sum = 0.0;
        for k in 1..frames.len() {
            sum += crate::render::image::compare(&frames[k - 1], &frames[k])?.rmse;
        }
        flicker.push((what, sum / (frames.len() - 1) as f64));
        sequences.push(frames);
    }
    // Against the truth's own changes: the RMS over pixels and frame pairs of
    // `(v[k+1] - v[k]) - (t[k+1] - t[k])`, what a sequence flickers that the truth does not.
    let truth_frames = sequences.last().cloned().unwrap_or_default();
    let temporal_error = |v: &[crate::render::image::Image]| -> f64 {
        let (mut se, mut n) = (0.0f64, 0usize);
        for k in 1..v.len() {
            let px = v[k].pixels.iter().zip(&v[k - 1].pixels);
            let tx = truth_frames[k]
                .pixels
                .iter()
                .zip(&truth_frames[k - 1].pixels);
            for ((a, b), (c, d)) in px.zip(tx) {
                for ch in 0..3 {
                    let e = f64::from(a[ch] - b[ch]) - f64::from(c[ch] - d[ch]);
                    se += e * e;
                    n += 1;
                }
            }
        }
        (se / n.max(1) as f64).sqrt()
    };
    // The truth's own noise: frame 1 under two seeds.
    let reseeded = dir.join(format!("temporal-{name}-truth-b.toml"));
    crate::io::write_atomic(
        &reseeded,
        format!("seed = 77\n{}", scene_text(true)).as_bytes(),
    )?;
    let (a, b) = (
        dir.join(format!("temporal-{name}-truth.1.exr")),
        dir.join(format!("temporal-{name}-truth-b.1.exr")),
    );
    let params = crate::steps::RenderParams {
        spp: Some(TEMPORAL_TRUTH_SPP),
        reference: true,
        frame: Some(1),
        ..Default::default()
    };
    render_with(&reseeded, &b, &params)?;
    let noise = crate::render::image::compare(
        &crate::render::image::read(&a)?,
        &crate::render::image::read(&b)?,
    )?
    .rmse
        / 2.0;
    let truth = flicker.last().map_or(0.0, |f| f.1);
    let mut values = Map::new();
    for ((what, f), frames) in flicker.iter().zip(&sequences) {
        values.insert(format!("flicker_{what}"), json!(f));
        if *what != "truth" {
            values.insert(format!("ratio_{what}"), json!(f / truth.max(1e-12)));
            values.insert(
                format!("temporal_error_{what}"),
                json!(temporal_error(frames)),
            );
        }
    }
    values.insert("truth_noise".into(), json!(noise));
    Ok(BenchResult {
        case: format!("temporal {name}"),
        values,
    })
}

/// Samples per pixel of the converged reference: two independent halves of this many each.
const TRUTH_HALF_SPP: u32 = 512;
/// Sub-pixel camera offsets of the shift-variance measure: a 4 x 4 grid over the pixel, at
/// `(k + 1/2) / SHIFTS - 1/2` pixels.
const SHIFTS: u32 = 4;
/// The converged reference is rendered this many times larger and box-averaged down: twice
/// `SHIFTS`, so that every shift is a whole number of fine pixels (`2 k + 1 - SHIFTS`).
const TRUTH_SCALE: u32 = 2 * SHIFTS;
const _: () = assert!(TRUTH_HALF_SPP.is_multiple_of(TRUTH_SCALE * TRUTH_SCALE));
/// The Gaussian widths (standard deviations in pixels) over which `bench fidelity` looks for
/// the smooth one-sample prefilter of the truth closest to its box.
const SMOOTH_SIGMAS: [f64; 7] = [0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5];
/// The fidelity views' width and height.
const FIDELITY_SIZE: u32 = 222;

/// Fidelity on far and middle views of the lawn and bush fields and on held-out views, at 222 x
/// 222, against a converged reference: `--reference` at 1024 spp, rendered as two halves of 512
/// with different seeds, each at `TRUTH_SCALE` times the size and box-averaged down (their mean
/// is the truth, half their RMSE difference its own noise);
/// where the scene has curved shells, also against the world-space reference (`--world`, the
/// same way), which counts the volume's mapping and curvature errors too.
/// Per view: vtex at 1 spp (RMSE, FLIP, mean colour), at 16 spp (the converged bias: the
/// prefilter's error without its noise), and shift variance, vtex's and the reference's, each
/// at 1 spp over 16 sub-pixel camera offsets (cones stay a pixel wide, so a prefilter scores
/// less where point sampling scores the detail's contrast), and the box prefilter's own (the
/// converged truth's pixel boxes moved by the same offsets, from its `TRUTH_SCALE`-times finer
/// image): what a perfect one-sample prefilter of the truth's pixel scores, detail as large as
/// a pixel moving with the pixel. And what a perfect smooth one-sample prefilter scores against
/// the box (the fine truth filtered by Gaussians and by the trilinear read's B-spline), and
/// vtex's error once both images are blurred by one pixel (its error above a pixel's scale).
/// And vtex's own converged image (1 spp at `TRUTH_SCALE` times the size, box-averaged down)
/// against the truth and against its 1-spp image; the 1-spp ray's level read by 64 rays a
/// pixel; and for these and the 1-spp image, their detail at a pixel's scale against the
/// truth's (RMS and correlation).
/// `only`: the views to measure by name (all when empty).
pub fn fidelity(inputs: &Inputs, dir: &Path, only: &[String]) -> Result<Vec<BenchResult>> {
    let views = fidelity_views();
    let names: Vec<&str> = views.iter().map(|v| v.0).collect();
    if let Some(bad) = only.iter().find(|n| !names.contains(&n.as_str())) {
        return Err(crate::Error::usage(format!(
            "--views: no view {bad:?}; the views are {}",
            names.join(", ")
        )));
    }
    prepare(inputs, dir)?;
    let mut out = Vec::new();
    for (name, cam, texel) in views {
        if !only.is_empty() && !only.iter().any(|n| n == name) {
            continue;
        }
        out.push(fidelity_view(dir, name, &cam, &texel)?);
    }
    Ok(out)
}

/// The views of `bench fidelity`: name, camera and texel surface (four fitted, four held out).
fn fidelity_views() -> [(&'static str, String, String); 8] {
    let soil = [0.2, 0.15, 0.08];
    [
        (
            "lawn-middle",
            camera([2.6, -0.6, 0.9], [2.6, 1.4, 0.0], 40.0, FIDELITY_SIZE),
            texel_on("terrain1404.obj", "lawn128.vtex", 0.08, (6.0, 6.0), soil),
        ),
        (
            "lawn-far",
            camera([2.6, -2.5, 2.2], [2.6, 1.6, 0.0], 35.0, FIDELITY_SIZE),
            texel_on("terrain1404.obj", "lawn128.vtex", 0.08, (6.0, 6.0), soil),
        ),
        (
            "bush-middle",
            camera([2.5, -1.0, 1.2], [2.5, 3.0, 0.0], 40.0, FIDELITY_SIZE),
            texel_on("strip.obj", "bush256.vtex", 0.1, (10.0, 10.0), soil),
        ),
        (
            "bush-far",
            camera([2.5, -3.0, 3.0], [2.5, 15.0, 0.0], 40.0, FIDELITY_SIZE),
            texel_on("strip.obj", "bush256.vtex", 0.1, (10.0, 10.0), soil),
        ),
        // Held out: no constant of the renderer or the texels was fitted on these (added after
        // every constant was set), so they show what the four above do not.
        (
            "held-out-lawn-grazing",
            camera([1.3, -0.3, 0.25], [3.9, 2.2, 0.0], 35.0, FIDELITY_SIZE),
            texel_on("terrain1404.obj", "lawn128.vtex", 0.08, (6.0, 6.0), soil),
        ),
        (
            "held-out-bush-steep",
            camera([3.1, 1.0, 2.2], [2.6, 3.5, 0.0], 30.0, FIDELITY_SIZE),
            texel_on("strip.obj", "bush256.vtex", 0.1, (10.0, 10.0), soil),
        ),
        // Two more held out, added on 2026-12-16 before any run of them: the lawn seen from
        // almost straight above, and the bush field grazed from just over the crowns.
        (
            "held-out-lawn-above",
            camera([2.2, 1.0, 1.6], [2.4, 1.3, 0.0], 40.0, FIDELITY_SIZE),
            texel_on("terrain1404.obj", "lawn128.vtex", 0.08, (6.0, 6.0), soil),
        ),
        (
            "held-out-bush-grazing",
            camera([1.5, -0.5, 0.3], [3.5, 6.0, 0.05], 35.0, FIDELITY_SIZE),
            texel_on("strip.obj", "bush256.vtex", 0.1, (10.0, 10.0), soil),
        ),
    ]
}

/// One view of `fidelity`, rendered and scored (the measures are listed there).
fn fidelity_view(dir: &Path, name: &str, cam: &str, texel: &str) -> Result<BenchResult> {
    let text = format!("{SKY}{cam}{SUN}{texel}");
    let scene = dir.join(format!("{name}.toml"));
    crate::io::write_atomic(&scene, text.as_bytes())?;
    // The second half of the truth: the same scene with its own sampling seed.
    let reseeded = dir.join(format!("{name}-seed1.toml"));
    crate::io::write_atomic(&reseeded, format!("seed = 1\n{text}").as_bytes())?;
    let img = |tag: &str| dir.join(format!("{name}-{tag}.exr"));
    let read = |tag: &str| crate::render::image::read(&img(tag));
    let vol1 = render_step(&scene, &img("vtex1"), Some(1), false)?;
    render_step(&scene, &img("vtex16"), Some(16), false)?;
    let (truth, noise, fine) = converged_truth(&scene, &reseeded, &img, "truth", false)?;
    let shift_box = box_shift_variance(&fine)?;
    let smooth = smooth_prefilters(&fine, &truth)?;
    drop(fine);
    // The world-space truth, where a shell is curved (on affine ones it is the same).
    let curved = crate::load::load_source(&crate::load::Source::file(&scene))?
        .scene
        .shells
        .iter()
        .filter(|s| s.inverse.is_none())
        .count();
    let world = if curved > 0 {
        let (truth, noise, _) = converged_truth(&scene, &reseeded, &img, "truth-world", true)?;
        Some((truth, noise))
    } else {
        None
    };
    let (shift_vtex, shift_ref) = shift_variances(&scene, dir, name)?;
    let (vtex1, vtex16) = (read("vtex1")?, read("vtex16")?);
    // vtex's own converged image: 1 spp at `TRUTH_SCALE` times the size (cones an eighth
    // of a pixel, levels three finer) box-averaged down, as the truth is. Against the truth
    // it is the volume's error at its fine levels; against vtex's 1-spp image, what the one
    // read of the pixel's level changes.
    let vtex_fine = fine_box(&scene, &img("vtex-fine"))?;
    // The level a 1-spp ray reads, read by 64 rays a pixel: the same 8 x size with
    // `lod_bias` lowered by `log2 TRUTH_SCALE`, box-averaged. Against the truth it is that
    // level's error however well it is read over the pixel.
    let pixel_level = {
        let lowered = dir.join(format!("{name}-pixel-level.toml"));
        let bias = crate::render::settings::LOD_BIAS - (TRUTH_SCALE as f64).log2();
        crate::io::write_atomic(&lowered, format!("lod_bias = {bias}\n{text}").as_bytes())?;
        fine_box(&lowered, &img("pixel-level"))?
    };
    let pixel_level_vs_truth = crate::render::image::compare(&pixel_level, &truth)?;
    let detail = |img: &crate::render::image::Image| -> Result<Value> {
        let (rms, rms_truth, corr) = crate::render::image::detail_correlation(img, &truth)?;
        Ok(json!({ "rms": rms, "rms_reference": rms_truth, "correlation": corr }))
    };
    let details = json!({
        "vtex_1spp": detail(&vtex1)?,
        "vtex_fine_box": detail(&vtex_fine)?,
        "pixel_level_64_rays": detail(&pixel_level)?,
    });
    let fine_vs_truth = crate::render::image::compare(&vtex_fine, &truth)?;
    let one_vs_fine = crate::render::image::compare(&vtex1, &vtex_fine)?;
    let one = crate::render::image::compare(&vtex1, &truth)?;
    let bias = crate::render::image::compare(&vtex16, &truth)?;
    let world_truth = world.as_ref().map_or(&truth, |w| &w.0);
    let one_world = crate::render::image::compare(&vtex1, world_truth)?;
    // The error left once both are blurred by a Gaussian of 1 pixel: vtex's bias at
    // scales larger than a pixel, without the detail as large as one.
    let blur = |img: &crate::render::image::Image| {
        crate::render::image::kernel_average(
            img,
            1,
            crate::render::image::Kernel::Gaussian { sigma: 1.0 },
        )
    };
    let one_blurred = crate::render::image::compare(&blur(&vtex1)?, &blur(&truth)?)?;
    let bias_world = crate::render::image::compare(&vtex16, world_truth)?;
    let chord_vs_world = crate::render::image::compare(&truth, world_truth)?;
    Ok(BenchResult::new(
        format!("fidelity {name}"),
        json!({
            "rmse_vs_reference": one.rmse,
            "flip_vs_reference": one.flip,
            "mae_vs_reference": one.mae,
            "rmse_vs_reference_both_blurred_1px": one_blurred.rmse,
            "mean_rgb_vtex": one.mean_a,
            "mean_rgb_reference": one.mean_b,
            "rmse_vtex_16spp_vs_reference": bias.rmse,
            "rmse_vtex_fine_box_vs_reference": fine_vs_truth.rmse,
            "flip_vtex_fine_box_vs_reference": fine_vs_truth.flip,
            "rmse_vtex_1spp_vs_vtex_fine_box": one_vs_fine.rmse,
            "rmse_pixel_level_64_rays_vs_reference": pixel_level_vs_truth.rmse,
            "detail_1px_vs_reference": details,
            "shift_variance_vtex": shift_vtex,
            "shift_variance_reference": shift_ref,
            "shift_variance_ratio": shift_vtex / shift_ref.max(1e-12),
            "shift_variance_box": shift_box,
            "shift_variance_box_ratio": shift_box / shift_ref.max(1e-12),
            "reference_noise_rmse": noise,
            "curved_shells": curved,
            "rmse_vs_world_reference": one_world.rmse,
            "flip_vs_world_reference": one_world.flip,
            "rmse_vtex_16spp_vs_world_reference": bias_world.rmse,
            "world_reference_vs_reference_rmse": chord_vs_world.rmse,
            "world_reference_noise_rmse": world.map_or(noise, |w| w.1),
            "vtex_1spp_seconds": vol1["render_seconds"],
            "smooth_prefilter_of_the_truth": smooth,
        }),
    ))
}

/// The shift variance of the box prefilter itself (the truth's pixel, moved as the shifted
/// cameras of `fidelity` move), from the truth `TRUTH_SCALE` times finer: what a perfect
/// one-sample-per-pixel prefilter scores.
fn box_shift_variance(fine: &crate::render::image::Image) -> Result<f64> {
    let shift = |k: u32| (2 * k + 1) as i64 - SHIFTS as i64;
    let boxes = (0..SHIFTS * SHIFTS)
        .map(|k| {
            crate::render::image::box_average(
                fine,
                TRUTH_SCALE,
                (shift(k % SHIFTS), shift(k / SHIFTS)),
            )
        })
        .collect::<Result<Vec<_>>>()?;
    crate::render::image::shift_variance(&boxes)
}

/// What a perfect one-sample prefilter that is smooth, not a box, scores against the box: the
/// fine truth filtered by Gaussians (the best of a range of widths, and the one of the box's own
/// variance, 1/12 px^2) and by the quadratic B-spline of a trilinear read at the derived level
/// (voxels 1/sqrt 3 px, the same variance).
fn smooth_prefilters(
    fine: &crate::render::image::Image,
    truth: &crate::render::image::Image,
) -> Result<Value> {
    let score = |kernel| -> Result<crate::render::image::Comparison> {
        let img = crate::render::image::kernel_average(fine, TRUTH_SCALE, kernel)?;
        crate::render::image::compare(&img, truth)
    };
    use crate::render::image::Kernel;
    let mut best: Option<(f64, crate::render::image::Comparison)> = None;
    let mut best_flip = f64::INFINITY;
    for sigma in SMOOTH_SIGMAS {
        let c = score(Kernel::Gaussian { sigma })?;
        best_flip = best_flip.min(c.flip);
        if best.as_ref().is_none_or(|b| c.rmse < b.1.rmse) {
            best = Some((sigma, c));
        }
    }
    let (sigma, best) = best.expect("SMOOTH_SIGMAS is not empty");
    let matched = score(Kernel::Gaussian {
        sigma: (1.0f64 / 12.0).sqrt(),
    })?;
    let quadratic = score(Kernel::Quadratic {
        v: 1.0 / 3.0f64.sqrt(),
    })?;
    Ok(json!({
        "rmse_smooth_prefilter_best": best.rmse,
        "flip_smooth_prefilter_best_rmse": best.flip,
        "sigma_smooth_prefilter_best": sigma,
        "flip_smooth_prefilter_best": best_flip,
        "rmse_smooth_prefilter_box_variance": matched.rmse,
        "flip_smooth_prefilter_box_variance": matched.flip,
        "rmse_quadratic_prefilter": quadratic.rmse,
        "flip_quadratic_prefilter": quadratic.flip,
    }))
}

/// Shift variance, vtex's and the reference's: 1 spp with the camera moved over a grid of
/// `SHIFTS x SHIFTS` sub-pixel offsets.
fn shift_variances(scene: &Path, dir: &Path, name: &str) -> Result<(f64, f64)> {
    let mut shifted = (Vec::new(), Vec::new());
    for k in 0..SHIFTS * SHIFTS {
        let offset = crate::steps::PixelOffset {
            dx: ((k % SHIFTS) as f64 + 0.5) / SHIFTS as f64 - 0.5,
            dy: ((k / SHIFTS) as f64 + 0.5) / SHIFTS as f64 - 0.5,
        };
        for (reference, images) in [(false, &mut shifted.0), (true, &mut shifted.1)] {
            let path = dir.join(format!("{name}-shift.exr"));
            let params = crate::steps::RenderParams {
                spp: Some(1),
                reference,
                pixel_offset: Some(offset),
                ..Default::default()
            };
            render_with(scene, &path, &params)?;
            images.push(crate::render::image::read(&path)?);
        }
    }
    Ok((
        crate::render::image::shift_variance(&shifted.0)?,
        crate::render::image::shift_variance(&shifted.1)?,
    ))
}

/// The figure pipelines (`fixtures/pipelines/*.toml`): each built once into a fresh folder under
/// `dir` (its first-build time and what it printed), then a no-op rebuild of all of them
/// together (best of `repeat`), which must run no step.
pub fn build(inputs: &Inputs, dir: &Path, repeat: u32) -> Result<Vec<BenchResult>> {
    let folder = inputs.fixtures.join("pipelines");
    let mut manifests: Vec<PathBuf> = std::fs::read_dir(&folder)
        .map_err(|e| crate::Error::input(&folder, None, e))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    manifests.sort();
    let mut out = Vec::new();
    let options = |m: &Path| crate::build::Options {
        out: Some(
            dir.join("pipelines")
                .join(file_name(m).trim_end_matches(".toml")),
        ),
        ..Default::default()
    };
    for m in &manifests {
        let o = options(m);
        if let Some(d) = &o.out {
            let _ = std::fs::remove_dir_all(d);
        }
        let report = crate::build::build(m, &o, &crate::build::Quiet)?;
        if report.failed() {
            return Err(crate::Error::failure(format!(
                "{}: a step failed",
                m.display()
            )));
        }
        let mut values = json!({
            "steps_run": report.count(crate::build::Status::Ran),
            "seconds": report.seconds,
        });
        for s in &report.steps {
            for key in ["compression", "patches"] {
                if let Some(v) = s.stats.get(key) {
                    values[format!("{}.{key}", s.name)] = v.clone();
                }
            }
        }
        out.push(BenchResult::new(format!("build {}", file_name(m)), values));
    }
    let (seconds, run) = best_of(repeat, || {
        let mut run = 0;
        for m in &manifests {
            let r = crate::build::build(m, &options(m), &crate::build::Quiet)?;
            run += r.count(crate::build::Status::Ran);
        }
        Ok(run)
    })?;
    out.push(BenchResult::new(
        "build no-op, all pipelines".into(),
        json!({ "pipelines": manifests.len(), "steps_run": run, "seconds": seconds }),
    ));
    Ok(out)
}

/// Mean transmittance of random lines across the unit cube (uniform directions, or `dir`,
/// through uniform points), the source triangles' (those of the first texel) against each
/// texel's medium at each level: `(geometry, per texel per level)`. The lines are the same for
/// every texel and level.
pub fn transmittance_by_level(
    texels: &[&crate::texel::Texel],
    lines: usize,
    dir: Option<glam::DVec3>,
) -> (f64, Vec<Vec<f64>>) {
    use crate::filter::calibrate::{hits, slab, triangles};
    let Some(first) = texels.first() else {
        return (1.0, Vec::new());
    };
    let tris = triangles(&first.octree);
    let mut rng = crate::math::Rng::new(0x5EED);
    let mut segs = Vec::with_capacity(lines);
    while segs.len() < lines {
        let w = dir.unwrap_or_else(|| rng.unit_vector());
        let p = glam::DVec3::new(rng.next_f64(), rng.next_f64(), rng.next_f64());
        if let Some((t0, t1)) = slab(p, w, glam::DVec3::ZERO, glam::DVec3::ONE) {
            segs.push((p, w, t0, t1));
        }
    }
    let geo: f64 = segs
        .par_iter()
        .map(|&(p, w, t0, t1)| {
            if tris.iter().any(|t| hits(t, p, w, t0, t1)) {
                0.0
            } else {
                1.0
            }
        })
        .sum::<f64>()
        / lines as f64;
    let per_texel = texels
        .iter()
        .map(|texel| {
            let medium = crate::render::medium::RenderTexel::from_texel(texel);
            (0..texel.octree.levels())
                .map(|l| {
                    segs.par_iter()
                        .map(|&(p, w, t0, t1)| {
                            // As the renderer's default view and shadow rays read a level.
                            let depth = crate::render::shadow_table::walk_depth(
                                &medium,
                                p + w * t0,
                                w,
                                t1 - t0,
                                l as f64,
                                crate::render::medium::Lookup::Trilinear,
                            );
                            (-depth).exp()
                        })
                        .sum::<f64>()
                        / lines as f64
                })
                .collect()
        })
        .collect();
    (geo, per_texel)
}
