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
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum BenchWhat {
    Voxelize,
}

#[derive(Args)]
struct VoxelizeArgs {
    /// Input mesh: .obj, .gltf or .glb.
    input: PathBuf,
    /// Leaf resolution N (a power of two, 1 to 1024).
    #[arg(short, long, default_value_t = 64)]
    resolution: u32,
    /// Output leaves file.
    #[arg(short, long)]
    output: PathBuf,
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

fn voxelize(args: &VoxelizeArgs, common: &Common) -> Result<()> {
    let start = Instant::now();
    vtex::voxelize::check_resolution(args.resolution)?;
    let bounds = match &args.bounds {
        Some(b) => {
            let v = parse_floats::<6>("bounds", b)?;
            let lo = glam::DVec3::new(v[0], v[1], v[2]);
            let hi = glam::DVec3::new(v[3], v[4], v[5]);
            vtex::voxelize::check_bounds(lo, hi)?;
            Some((lo, hi))
        }
        None => None,
    };
    let mesh = vtex::mesh::load(&args.input)?;
    warn(common, &mesh.warnings);
    let options = vtex::voxelize::VoxelizeOptions {
        resolution: args.resolution,
        bounds,
        solid: args.solid,
        cyclic: args.cyclic,
        density: match args.density {
            DensityArg::Coverage => vtex::voxelize::DensityMode::Coverage,
            DensityArg::Area => vtex::voxelize::DensityMode::Area,
        },
        max_voxels: args.max_voxels,
    };
    let (leaves, stats) = vtex::voxelize::voxelize(&mesh, &options, &Bar::new(common))?;
    warn(common, &stats.warnings);
    let bytes = vtex::format::leaves::encode(&leaves)?;
    vtex::format::write_atomic(&args.output, &bytes)?;
    let seconds = start.elapsed().as_secs_f64();
    if common.json {
        println!(
            "{}",
            json!({
                "input": args.input.display().to_string(),
                "output": args.output.display().to_string(),
                "triangles": stats.triangles,
                "voxels": stats.voxels,
                "solid_voxels": stats.solid_voxels,
                "pieces": stats.pieces,
                "area": stats.area,
                "resolution": args.resolution,
                "bounds": [leaves.bounds.0.to_array(), leaves.bounds.1.to_array()],
                "file_bytes": bytes.len(),
                "seconds": seconds,
            })
        );
    } else if !common.quiet {
        println!(
            "{}: {} triangles -> {} voxels at {}^3 (area {:.6}), {} bytes in {:.3} s",
            args.output.display(),
            stats.triangles,
            stats.voxels,
            args.resolution,
            stats.area,
            bytes.len(),
            seconds
        );
    }
    Ok(())
}

fn run(cli: Cli) -> Result<()> {
    let common = cli.common.clone();
    match cli.command {
        Command::Voxelize(args) => voxelize(&args, &common),
        Command::Samples { output } => {
            let written = vtex::samples::write_all(&output)?;
            if common.json {
                println!(
                    "{}",
                    json!({ "files": written.iter().map(|p| p.display().to_string()).collect::<Vec<_>>() })
                );
            } else if !common.quiet {
                for p in written {
                    println!("{}", p.display());
                }
            }
            Ok(())
        }
        Command::Bench {
            what,
            assets,
            repeat,
        } => {
            let report = match what {
                BenchWhat::Voxelize => vtex::bench::voxelize(&assets, repeat.max(1))?,
            };
            if common.json {
                println!(
                    "{}",
                    serde_json::Value::Array(report.iter().map(|r| r.to_json()).collect())
                );
            } else {
                for r in &report {
                    println!("{}", r.line());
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
