//! The `vtex` command line: parse flags, call one library function, print. All logic lives in
//! the library; see `vtex --help`.

use clap::{Args, Parser, Subcommand, ValueEnum};
use serde_json::json;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;
use vtex::progress::Progress;
use vtex::{Error, Result};

const AFTER_HELP: &str = "\
Exit codes: 0 success, 1 a step failed, 2 bad usage or bad input (nothing is written).

Example:
  vtex voxelize fixtures/samples/lawn.obj -r 128 --cyclic --bounds 0,0,0,1,1,1 -o lawn.vleaf";

#[derive(Parser)]
#[command(name = "vtex", version, about = "Volumetric texels: voxelize, filter, map and render repetitive geometry", after_help = AFTER_HELP)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    #[command(flatten)]
    common: Common,
}

#[derive(Args, Clone)]
struct Common {
    /// Print one JSON object of statistics on stdout.
    #[arg(long, global = true)]
    json: bool,
    /// Print no progress and no warnings.
    #[arg(long, short, global = true)]
    quiet: bool,
}

#[derive(Subcommand)]
enum Command {
    /// Sample a mesh (OBJ, glTF, GLB) into sparse density + ellipsoid leaves (.vleaf).
    #[command(
        after_help = "Example:\n  vtex voxelize fixtures/samples/bush.obj -r 256 -o bush.vleaf --json"
    )]
    Voxelize(VoxelizeArgs),
    /// Filter leaves up an octree (every level kept) into a compressed texel (.vtex).
    #[command(after_help = "Example:\n  vtex filter lawn.vleaf -o lawn.vtex --json")]
    Filter(FilterArgs),
    /// Voxelize a mesh and filter it into a texel in one go (the flags of both).
    #[command(after_help = "Example:\n  vtex bake fixtures/samples/bush.obj -r 256 -o bush.vtex")]
    Bake(BakeArgs),
    /// Turn a base mesh into bilinear patches whose shells carry a texel (.vpatch).
    #[command(
        after_help = "Example:\n  vtex map fixtures/bases/hill.obj --texel lawn.vtex --height 0.05 --tiles 8,4 -o hill.vpatch"
    )]
    Map(MapArgs),
    /// Render a scene (camera, lights, meshes, texel surfaces) with the cone tracer.
    #[command(
        after_help = "Example:\n  vtex render fixtures/scenes/lawn.toml -o lawn.png --json\n  vtex render fixtures/scenes/lawn.toml --reference --spp 256 -o truth.exr"
    )]
    Render(RenderArgs),
    /// Compare two images (PNG or EXR): RMSE, PSNR and MAE on linear values, mean FLIP.
    #[command(
        after_help = "Example:\n  vtex compare lawn.png truth.exr --json --diff lawn-diff.png"
    )]
    Compare {
        a: PathBuf,
        b: PathBuf,
        /// Also write a difference map (.png or .exr): the mean of A - B over channels times
        /// --diff-scale, red where A is brighter, blue where B is.
        #[arg(long)]
        diff: Option<PathBuf>,
        /// Gain of the difference map.
        #[arg(long, default_value_t = 4.0)]
        diff_scale: f64,
    },
    /// Statistics of a .vleaf, .vtex or .vpatch file: one summary line, and for texels a
    /// per-level table with -l.
    /// Compression is the paper's count: 1 - stored nodes / N^3 (dense leaf voxels).
    #[command(after_help = "Example:\n  vtex inspect -l lawn.vtex")]
    Inspect {
        /// A .vleaf or .vtex file.
        file: PathBuf,
        /// Add the per-level table.
        #[arg(short = 'l', long = "levels")]
        levels: bool,
    },
    /// Write the paper's sample meshes and base meshes (the committed fixtures) into a folder.
    #[command(after_help = "Example:\n  vtex samples -o fixtures")]
    Samples {
        /// Output folder; `samples/` and `bases/` are created inside it.
        #[arg(short, long)]
        output: PathBuf,
    },
    /// Measure throughput on standard cases (release builds only give meaningful numbers).
    #[command(after_help = "Example:\n  cargo run --release -- bench voxelize")]
    Bench {
        /// What to measure.
        #[arg(value_enum)]
        what: BenchWhat,
        /// The folder of shared test assets.
        #[arg(long, default_value = "../shared/assets")]
        assets: PathBuf,
        /// Repetitions per case (the best time is reported).
        #[arg(long, default_value_t = 3)]
        repeat: u32,
        /// Folder for the files the render benchmarks generate (scenes, texels, images).
        #[arg(long, default_value = "target/bench")]
        work: PathBuf,
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum BenchWhat {
    Voxelize,
    Filter,
    Map,
    /// The paper's render figures (4, 6, 7) and the apparent-complexity pair.
    Render,
    /// Fidelity against --reference, and aliasing at 1 versus 64 spp (slow: minutes).
    Fidelity,
}

#[derive(Args)]
struct VoxelizeArgs {
    /// Input mesh: .obj, .gltf or .glb.
    input: PathBuf,
    /// Output leaves file.
    #[arg(short, long)]
    output: PathBuf,
    #[command(flatten)]
    voxel: VoxelFlags,
}

#[derive(Args)]
struct VoxelFlags {
    /// Leaf resolution N (a power of two, 1 to 1024).
    #[arg(short, long, default_value_t = 64)]
    resolution: u32,
    /// Box mapped to the reference volume, `x0,y0,z0,x1,y1,z1` (default: the mesh's bounds).
    #[arg(long, allow_hyphen_values = true)]
    bounds: Option<String>,
    /// Fill the inside of closed meshes.
    #[arg(long)]
    solid: bool,
    /// Make the texel tile in u and v: geometry crossing a side wraps to the other.
    #[arg(long)]
    cyclic: bool,
    /// Density from clipped area: `coverage` (an opaque surface blocks 99% across its voxel) or
    /// `area` (microflake extinction).
    #[arg(long, value_enum, default_value_t = DensityArg::Coverage)]
    density: DensityArg,
    /// Refuse a texel that needs more voxels than this.
    #[arg(long, default_value_t = vtex::voxelize::DEFAULT_MAX_VOXELS)]
    max_voxels: u64,
}

#[derive(Args)]
struct FilterArgs {
    /// Input leaves file (from `vtex voxelize`).
    input: PathBuf,
    /// Output texel (.vtex).
    #[arg(short, long)]
    output: PathBuf,
    #[command(flatten)]
    filter: FilterFlags,
}

#[derive(Args)]
struct FilterFlags {
    /// How a parent's ellipsoid is made from its children's (see formats/vtex.md for the
    /// measured errors): `sggx-reproject` (default, the most accurate), `sggx`, `neyret` (the
    /// paper's).
    #[arg(long, value_enum, default_value_t = RuleArg::SggxReproject)]
    rule: RuleArg,
    /// Merge a subtree into one node when every leaf below stays within this bound: density
    /// within a relative T, albedo within T, apparent surface within T in every direction.
    /// 0 (default) merges only identical subtrees.
    #[arg(long, default_value_t = 0.0)]
    tolerance: f64,
    /// Diffuse Phong coefficient stored in the texel.
    #[arg(long, default_value_t = 1.0)]
    kd: f32,
    /// Specular Phong coefficient stored in the texel.
    #[arg(long, default_value_t = 0.0)]
    ks: f32,
    /// Phong exponent stored in the texel.
    #[arg(long, default_value_t = 20.0)]
    shininess: f32,
}

#[derive(Args)]
struct BakeArgs {
    /// Input mesh: .obj, .gltf or .glb.
    input: PathBuf,
    /// Output texel (.vtex).
    #[arg(short, long)]
    output: PathBuf,
    #[command(flatten)]
    voxel: VoxelFlags,
    #[command(flatten)]
    filter: FilterFlags,
}

#[derive(Args)]
struct MapArgs {
    /// Base mesh: .obj, .gltf or .glb.
    input: PathBuf,
    /// The texel the shells carry (.vtex); stored by path and content hash.
    #[arg(long)]
    texel: PathBuf,
    /// Shell height, in the base mesh's units.
    #[arg(long)]
    height: f64,
    /// Output patch set.
    #[arg(short, long)]
    output: PathBuf,
    /// Texel repeats `U,V`: per unit of UV where the mesh has texture coordinates, else per patch.
    #[arg(long, default_value = "1,1")]
    tiles: String,
    /// Perturb each vertex's normals by a random vector of this length (seeded).
    #[arg(long, default_value_t = 0.0)]
    jitter: f64,
    /// Bend the normals toward `X,Y,Z` (combed hair): N' = normalize(N + comb).
    #[arg(long, allow_hyphen_values = true)]
    comb: Option<String>,
    /// Vary the height per vertex by up to this fraction (seeded), in [0, 1).
    #[arg(long, default_value_t = 0.0)]
    height_var: f64,
    /// Seed for --jitter and --height-var.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Crease angle in degrees for computed normals: sharper edges stay hard.
    #[arg(long, default_value_t = 60.0)]
    crease: f64,
}

#[derive(Args)]
struct RenderArgs {
    /// The scene file (TOML, see formats/scene.md).
    scene: PathBuf,
    /// Output image: .png (8-bit sRGB) or .exr (linear float).
    #[arg(short, long)]
    output: PathBuf,
    /// Override the camera's width.
    #[arg(long)]
    width: Option<u32>,
    /// Override the camera's height.
    #[arg(long)]
    height: Option<u32>,
    /// Override samples per pixel.
    #[arg(long)]
    spp: Option<u32>,
    /// Render the texels' source triangles through the same mapping (the ground truth) instead
    /// of the volume; use many samples per pixel.
    #[arg(long)]
    reference: bool,
}

#[derive(Clone, Copy, ValueEnum)]
enum RuleArg {
    SggxReproject,
    Sggx,
    Neyret,
}

#[derive(Clone, Copy, ValueEnum)]
enum DensityArg {
    Coverage,
    Area,
}

/// A progress bar on stderr, drawn only when stderr is a terminal.
struct Bar {
    bar: Option<indicatif::ProgressBar>,
}

impl Bar {
    fn new(common: &Common) -> Bar {
        let draw = !common.quiet && std::io::stderr().is_terminal();
        Bar {
            bar: draw.then(indicatif::ProgressBar::hidden),
        }
    }
}

impl Progress for Bar {
    fn start(&self, what: &str, total: u64) {
        if let Some(b) = &self.bar {
            b.set_draw_target(indicatif::ProgressDrawTarget::stderr());
            b.set_style(
                indicatif::ProgressStyle::with_template("{msg:>10} [{bar:40}] {pos}/{len} {eta}")
                    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            b.set_message(what.to_string());
            b.set_length(total);
            b.set_position(0);
        }
    }
    fn advance(&self, n: u64) {
        if let Some(b) = &self.bar {
            b.inc(n);
        }
    }
    fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

/// Print a line on stdout; a closed pipe (`vtex inspect x | head`) ends the program quietly.
fn emit(line: &str) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    if writeln!(out, "{line}").and_then(|_| out.flush()).is_err() {
        std::process::exit(0);
    }
}

fn warn(common: &Common, warnings: &[String]) {
    if !common.quiet {
        for w in warnings {
            eprintln!("vtex: warning: {w}");
        }
    }
}

fn parse_floats<const K: usize>(flag: &str, text: &str) -> Result<[f64; K]> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    if parts.len() != K {
        return Err(Error::usage(format!(
            "--{flag} {text:?}: expected {K} comma-separated numbers, got {}",
            parts.len()
        )));
    }
    let mut out = [0.0; K];
    for (o, p) in out.iter_mut().zip(&parts) {
        *o = p
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| Error::usage(format!("--{flag}: {p:?} is not a finite number")))?;
    }
    Ok(out)
}

/// Validate the voxelization flags (before any file is read) and build the options.
fn voxelize_options(f: &VoxelFlags) -> Result<vtex::voxelize::VoxelizeOptions> {
    vtex::voxelize::check_resolution(f.resolution)?;
    let bounds = match &f.bounds {
        Some(b) => {
            let v = parse_floats::<6>("bounds", b)?;
            let lo = glam::DVec3::new(v[0], v[1], v[2]);
            let hi = glam::DVec3::new(v[3], v[4], v[5]);
            vtex::voxelize::check_bounds(lo, hi)?;
            Some((lo, hi))
        }
        None => None,
    };
    Ok(vtex::voxelize::VoxelizeOptions {
        resolution: f.resolution,
        bounds,
        solid: f.solid,
        cyclic: f.cyclic,
        density: match f.density {
            DensityArg::Coverage => vtex::voxelize::DensityMode::Coverage,
            DensityArg::Area => vtex::voxelize::DensityMode::Area,
        },
        max_voxels: f.max_voxels,
    })
}

/// Validate the filter flags and build the options and shading defaults.
fn filter_options(
    f: &FilterFlags,
) -> Result<(vtex::octree::BuildOptions, vtex::format::vtex::Phong)> {
    use vtex::octree::FilterRule;
    if !(f.tolerance >= 0.0 && f.tolerance.is_finite()) {
        return Err(Error::usage(format!(
            "--tolerance {}: expected a finite number >= 0",
            f.tolerance
        )));
    }
    for (name, v) in [("kd", f.kd), ("ks", f.ks), ("shininess", f.shininess)] {
        if !(v >= 0.0 && v.is_finite()) {
            return Err(Error::usage(format!(
                "--{name} {v}: expected a finite number >= 0"
            )));
        }
    }
    let rule = match f.rule {
        RuleArg::SggxReproject => FilterRule::SggxReproject,
        RuleArg::Sggx => FilterRule::Sggx,
        RuleArg::Neyret => FilterRule::Neyret,
    };
    Ok((
        vtex::octree::BuildOptions {
            rule,
            tolerance: f.tolerance,
        },
        vtex::format::vtex::Phong {
            kd: f.kd,
            ks: f.ks,
            shininess: f.shininess,
        },
    ))
}

fn print_json_or(common: &Common, value: serde_json::Value, line: impl FnOnce() -> String) {
    if common.json {
        emit(&value.to_string());
    } else if !common.quiet {
        emit(&line());
    }
}

fn voxelize(args: &VoxelizeArgs, common: &Common) -> Result<()> {
    let start = Instant::now();
    let options = voxelize_options(&args.voxel)?;
    let mesh = vtex::mesh::load(&args.input)?;
    warn(common, &mesh.warnings);
    let (leaves, stats) = vtex::voxelize::voxelize(&mesh, &options, &Bar::new(common))?;
    warn(common, &stats.warnings);
    let bytes = vtex::format::leaves::encode(&leaves)?;
    vtex::format::write_atomic(&args.output, &bytes)?;
    let seconds = start.elapsed().as_secs_f64();
    let value = json!({
        "input": args.input.display().to_string(),
        "output": args.output.display().to_string(),
        "triangles": stats.triangles,
        "voxels": stats.voxels,
        "solid_voxels": stats.solid_voxels,
        "pieces": stats.pieces,
        "area": stats.area,
        "resolution": options.resolution,
        "bounds": [leaves.bounds.0.to_array(), leaves.bounds.1.to_array()],
        "file_bytes": bytes.len(),
        "seconds": seconds,
    });
    print_json_or(common, value, || {
        format!(
            "{}: {} triangles -> {} voxels at {}^3 (area {:.6}), {} bytes in {:.3} s",
            args.output.display(),
            stats.triangles,
            stats.voxels,
            options.resolution,
            stats.area,
            bytes.len(),
            seconds
        )
    });
    Ok(())
}

/// Filter leaves into a texel, write it, and report.
fn filter_and_write(
    leaves: &vtex::voxelize::Leaves,
    flags: &FilterFlags,
    output: &std::path::Path,
    common: &Common,
    start: Instant,
    extra: serde_json::Value,
) -> Result<()> {
    let (options, phong) = filter_options(flags)?;
    let octree = vtex::octree::build(leaves, &options)?;
    let texel = vtex::format::vtex::Texel { octree, phong };
    let bytes = vtex::format::vtex::encode(&texel)?;
    vtex::format::write_atomic(output, &bytes)?;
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
    print_json_or(common, value, || {
        format!(
            "{}: {}^3, {} levels, {} leaves -> {} stored nodes (compression {:.2}%), {} bytes in {:.3} s",
            output.display(),
            t.resolution,
            t.levels(),
            t.leaf_count,
            t.stored_nodes(),
            100.0 * t.compression(),
            bytes.len(),
            seconds
        )
    });
    Ok(())
}

fn filter(args: &FilterArgs, common: &Common) -> Result<()> {
    let start = Instant::now();
    filter_options(&args.filter)?;
    let bytes = vtex::format::read_file(&args.input)?;
    let leaves = vtex::format::leaves::decode(&args.input, &bytes)?;
    let extra = json!({ "input": args.input.display().to_string() });
    filter_and_write(&leaves, &args.filter, &args.output, common, start, extra)
}

fn bake(args: &BakeArgs, common: &Common) -> Result<()> {
    let start = Instant::now();
    let options = voxelize_options(&args.voxel)?;
    filter_options(&args.filter)?;
    let mesh = vtex::mesh::load(&args.input)?;
    warn(common, &mesh.warnings);
    let (leaves, stats) = vtex::voxelize::voxelize(&mesh, &options, &Bar::new(common))?;
    warn(common, &stats.warnings);
    let extra = json!({
        "input": args.input.display().to_string(),
        "triangles": stats.triangles,
        "voxels": stats.voxels,
        "area": stats.area,
    });
    filter_and_write(&leaves, &args.filter, &args.output, common, start, extra)
}

fn map(args: &MapArgs, common: &Common) -> Result<()> {
    let start = Instant::now();
    let tiles = parse_floats::<2>("tiles", &args.tiles)?;
    let comb = match &args.comb {
        Some(c) => Some(glam::DVec3::from_array(parse_floats::<3>("comb", c)?)),
        None => None,
    };
    let options = vtex::map::MapOptions {
        height: args.height,
        tiles: glam::DVec2::from_array(tiles),
        jitter: args.jitter,
        comb,
        height_var: args.height_var,
        seed: args.seed,
        crease_degrees: args.crease,
    };
    options.check()?;
    let texel = vtex::format::vpatch::texel_ref(&args.texel, &args.output)?;
    let mesh = vtex::mesh::load(&args.input)?;
    warn(common, &mesh.warnings);
    let (patches, stats) = vtex::map::build_patches(&mesh, &options)?;
    warn(common, &stats.warnings);
    let set = vtex::format::vpatch::PatchSet {
        patches,
        options,
        texel,
    };
    let bytes = vtex::format::vpatch::encode(&set)?;
    vtex::format::write_atomic(&args.output, &bytes)?;
    let seconds = start.elapsed().as_secs_f64();
    let hash: String = set.texel.hash.iter().map(|b| format!("{b:02x}")).collect();
    let value = json!({
        "input": args.input.display().to_string(),
        "output": args.output.display().to_string(),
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
        "file_bytes": bytes.len(),
        "seconds": seconds,
    });
    print_json_or(common, value, || {
        format!(
            "{}: {} faces -> {} patches ({} folded, {} degenerate), {} bytes in {:.3} s",
            args.output.display(),
            stats.input_faces,
            stats.patches,
            stats.folded,
            stats.degenerate,
            bytes.len(),
            seconds
        )
    });
    Ok(())
}

fn render(args: &RenderArgs, common: &Common) -> Result<()> {
    let start = Instant::now();
    vtex::render::image::check_output(&args.output)?;
    let scene = vtex::render::scene::load(&args.scene)?;
    let load_seconds = start.elapsed().as_secs_f64();
    let options = vtex::render::trace::RenderOptions {
        width: args.width,
        height: args.height,
        spp: args.spp,
        mode: if args.reference {
            vtex::render::trace::Mode::Reference
        } else {
            vtex::render::trace::Mode::Volume
        },
    };
    let t0 = Instant::now();
    let (image, stats) = vtex::render::trace::render(&scene, &options, &Bar::new(common))?;
    let render_seconds = t0.elapsed().as_secs_f64();
    let bytes = vtex::render::image::write(&args.output, &image)?;
    let seconds = start.elapsed().as_secs_f64();
    let spp = options.spp.unwrap_or(scene.spp);
    let value = json!({
        "scene": args.scene.display().to_string(),
        "output": args.output.display().to_string(),
        "mode": if args.reference { "reference" } else { "volume" },
        "width": image.width,
        "height": image.height,
        "spp": spp,
        "seconds": seconds,
        "load_seconds": load_seconds,
        "render_seconds": render_seconds,
        "primary_rays": stats.primary_rays,
        "shadow_rays": stats.shadow_rays,
        "voxel_steps": stats.voxel_steps,
        "shells": scene.shells.len(),
        "triangles": scene.triangles.len(),
        "file_bytes": bytes,
        "peak_rss_bytes": vtex::bench::peak_rss_bytes(),
    });
    print_json_or(common, value, || {
        format!(
            "{}: {}x{} at {} spp, {} primary and {} shadow rays, {} voxel steps, {:.3} s",
            args.output.display(),
            image.width,
            image.height,
            spp,
            stats.primary_rays,
            stats.shadow_rays,
            stats.voxel_steps,
            seconds
        )
    });
    Ok(())
}

fn compare(
    a: &std::path::Path,
    b: &std::path::Path,
    diff: Option<&std::path::Path>,
    diff_scale: f64,
    common: &Common,
) -> Result<()> {
    if let Some(d) = diff {
        vtex::render::image::check_output(d)?;
        if !(diff_scale.is_finite() && diff_scale > 0.0) {
            return Err(Error::usage(format!(
                "--diff-scale {diff_scale}: expected a positive number"
            )));
        }
    }
    let ia = vtex::render::image::read(a)?;
    let ib = vtex::render::image::read(b)?;
    let c = vtex::render::image::compare(&ia, &ib)?;
    if let Some(d) = diff {
        let map = vtex::render::image::difference_image(&ia, &ib, diff_scale)?;
        vtex::render::image::write(d, &map)?;
    }
    let mut value = serde_json::to_value(c).map_err(|e| Error::failure(format!("json: {e}")))?;
    if let Some(d) = diff {
        value["diff"] = json!(d.display().to_string());
    }
    print_json_or(common, value, || {
        format!(
            "rmse {:.6}  psnr {:.2} dB  mae {:.6}  flip {:.4}  mean {:.4?} vs {:.4?}  ({}x{})",
            c.rmse, c.psnr, c.mae, c.flip, c.mean_a, c.mean_b, c.width, c.height
        )
    });
    Ok(())
}

fn inspect(file: &std::path::Path, levels: bool, common: &Common) -> Result<()> {
    let report = vtex::inspect::inspect(file)?;
    if common.json {
        let v = serde_json::to_value(&report).map_err(|e| Error::failure(format!("json: {e}")))?;
        emit(&v.to_string());
    } else {
        emit(&report.summary());
        let table = report.table();
        if levels && !table.is_empty() {
            emit(table.trim_end());
        }
    }
    Ok(())
}

fn run(cli: Cli) -> Result<()> {
    let common = cli.common.clone();
    match cli.command {
        Command::Voxelize(args) => voxelize(&args, &common),
        Command::Filter(args) => filter(&args, &common),
        Command::Bake(args) => bake(&args, &common),
        Command::Map(args) => map(&args, &common),
        Command::Render(args) => render(&args, &common),
        Command::Compare {
            a,
            b,
            diff,
            diff_scale,
        } => compare(&a, &b, diff.as_deref(), diff_scale, &common),
        Command::Inspect { file, levels } => inspect(&file, levels, &common),
        Command::Samples { output } => {
            let written = vtex::samples::write_all(&output)?;
            if common.json {
                emit(&json!({ "files": written.iter().map(|p| p.display().to_string()).collect::<Vec<_>>() }).to_string());
            } else if !common.quiet {
                for p in written {
                    emit(&p.display().to_string());
                }
            }
            Ok(())
        }
        Command::Bench {
            what,
            assets,
            repeat,
            work,
        } => {
            let report = match what {
                BenchWhat::Voxelize => vtex::bench::voxelize(&assets, repeat.max(1))?,
                BenchWhat::Filter => vtex::bench::filter(repeat.max(1))?,
                BenchWhat::Map => vtex::bench::map(&assets, repeat.max(1))?,
                BenchWhat::Render => vtex::bench::render(&work, repeat.max(1))?,
                BenchWhat::Fidelity => vtex::bench::fidelity(&work)?,
            };
            if common.json {
                emit(
                    &serde_json::Value::Array(report.iter().map(|r| r.to_json()).collect())
                        .to_string(),
                );
            } else {
                for r in &report {
                    emit(&r.line());
                }
            }
            Ok(())
        }
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // A panic is a bug in vtex, never an answer to bad input: report it on one line, exit 1.
    std::panic::set_hook(Box::new(|info| {
        let what = info
            .payload()
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| info.payload().downcast_ref::<String>().cloned())
            .unwrap_or_default();
        let place = info
            .location()
            .map(|l| format!(" at {l}"))
            .unwrap_or_default();
        eprintln!("vtex: error: internal error{place}: {what} (a bug: please report it)");
    }));
    match std::panic::catch_unwind(|| run(cli)) {
        Ok(Ok(())) => ExitCode::SUCCESS,
        Ok(Err(e)) => {
            eprintln!("vtex: error: {e}");
            ExitCode::from(e.exit_code() as u8)
        }
        Err(_) => ExitCode::from(1),
    }
}
