//! The `vtex` command line: parse flags, call one library function, print. All logic lives in
//! the library; see `vtex --help`.

use clap::{Args, Parser, Subcommand, ValueEnum};
use serde_json::json;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;
use vtex::progress::Progress;
use vtex::steps::{
    self, CompareParams, FilterParams, MapParams, Outcome, RenderParams, VoxelParams,
};
use vtex::{Error, Result};

const AFTER_HELP: &str = "\
Exit codes: 0 success, 1 a step failed, 2 bad usage or bad input (nothing is written).

Example:
  vtex voxelize fixtures/samples/lawn.obj -r 128 --cyclic --bounds 0,0,0,1,1,1 -o lawn.vleaf";

#[derive(Parser)]
#[command(name = "vtex", version = concat!(env!("CARGO_PKG_VERSION"), " ", env!("VTEX_COMMIT")), about = "Volumetric texels: voxelize, filter, map and render repetitive geometry", after_help = AFTER_HELP)]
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
    /// Print nothing but errors: no summary, progress or warnings (`--json` still prints its
    /// object).
    #[arg(long, short, global = true)]
    quiet: bool,
    /// The most memory, in MiB, that decoding one file may take (texels, leaves, patch sets);
    /// a bigger file is refused before it is decoded.
    #[arg(long, global = true, default_value_t = vtex::limits::DEFAULT_MAX_MEMORY >> 20)]
    max_memory: u64,
    /// Worker threads for the parallel stages (default: the cores, or RAYON_NUM_THREADS).
    /// Outputs are byte-identical at any count. (`vtex build -j` is the steps run at once.)
    #[arg(long, global = true)]
    threads: Option<usize>,
    /// Read files that an asset names (material libraries, textures, glTF buffers and images)
    /// even where they lie outside the asset's folder or links lead out of it: for your own
    /// tree only, never for assets from elsewhere (see the README's trust section).
    #[arg(long, global = true)]
    allow_outside: bool,
}

/// The limit of the subcommands that render (render, build, step, inspect's preview, bench).
#[derive(Args, Clone, Copy)]
struct SampleLimit {
    /// The most samples (width x height x spp) one render may take.
    #[arg(long, default_value_t = vtex::limits::DEFAULT_MAX_SAMPLES)]
    max_samples: u64,
    /// The most core-seconds one render may be estimated to take: a pilot of up to 32 x 32
    /// rays counts the render's work before it starts, priced by per-unit costs fitted on this
    /// project's machine (`vtex bench cost`; deterministic, not a clock).
    #[arg(long, default_value_t = vtex::limits::DEFAULT_MAX_CORE_SECONDS, value_parser = positive_seconds)]
    max_core_seconds: f64,
}

fn positive_seconds(s: &str) -> std::result::Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v > 0.0 && !v.is_nan() => Ok(v),
        _ => Err(format!("expected a number of seconds above 0, got {s:?}")),
    }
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
        #[command(flatten)]
        params: CompareParams,
    },
    /// Run a build manifest's steps (formats/build.md): only those whose inputs, parameters or
    /// outputs changed, independent ones in parallel.
    #[command(
        after_help = "Exit codes: 0 built, 1 a step failed (the others still finish), 2 a bad manifest (nothing runs).\n\nExample:\n  vtex build fixtures/pipelines/demo.toml --explain\n  vtex build fixtures/pipelines/demo.toml --clean"
    )]
    Build(BuildArgs),
    /// Run one step of a build manifest by itself, with no build state and no staleness check:
    /// what the edges of `vtex build --emit ninja` run.
    #[command(after_help = "Example:\n  vtex step fixtures/pipelines/demo.toml hill")]
    Step {
        /// The manifest (TOML).
        manifest: PathBuf,
        /// The step's name.
        name: String,
        /// Folder for outputs (as `vtex build --out`).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Also write, in Makefile syntax, every file the step read.
        #[arg(long)]
        depfile: Option<PathBuf>,
        #[command(flatten)]
        limit: SampleLimit,
    },
    /// Statistics of a .vleaf, .vtex or .vpatch file: one summary line, and for texels a
    /// per-level table with -l.
    /// Compression is the paper's count: 1 - stored nodes / N^3 (dense leaf voxels).
    #[command(after_help = "Example:\n  vtex inspect -l lawn.vtex")]
    Inspect {
        /// A .vleaf, .vtex or .vpatch file.
        file: PathBuf,
        #[command(flatten)]
        limit: SampleLimit,
        /// Add the per-level table.
        #[arg(short = 'l', long = "levels")]
        levels: bool,
        /// For a texel: also write this image (.png or .exr) of the texel rendered at each
        /// octree level side by side, labelled with level, resolution and stored nodes.
        #[arg(long)]
        preview: Option<PathBuf>,
        /// The side of each preview panel, in pixels.
        #[arg(long, default_value_t = 160)]
        preview_size: u32,
    },
    /// Join the bands of `vtex render --tile K/N` (EXR parts, any order) into one image,
    /// byte-identical to the unsplit render.
    #[command(
        after_help = "Example:\n  for k in 1 2 3; do vtex render scene.toml --tile $k/3 -o part.$k.exr; done\n  vtex merge part.*.exr -o full.exr"
    )]
    Merge {
        /// The parts (.exr), each a band of the same image.
        #[arg(required = true)]
        parts: Vec<PathBuf>,
        /// The whole image (.exr or .png).
        #[arg(short, long)]
        output: PathBuf,
    },
    /// Export one octree level of a texel for other renderers: an OpenVDB file (density, the
    /// six SGGX components, albedo) or a Mitsuba 3 folder (.vol grids and a scene.xml that
    /// renders them). See formats/vdb.md and formats/mitsuba.md.
    #[command(
        after_help = "Example:\n  vtex export bush.vtex --to vdb -o bush.vdb --level 6\n  vtex export bush.vtex --to mitsuba -o bush-mitsuba --level 6 && mitsuba bush-mitsuba/scene.xml"
    )]
    Export(ExportArgs),
    /// Print a shell completion script (bash, zsh, fish, elvish, powershell) on stdout.
    #[command(
        after_help = "Example:\n  vtex completions bash > /etc/bash_completion.d/vtex\n  vtex completions zsh > ~/.zfunc/_vtex"
    )]
    Completions {
        #[arg(value_enum)]
        shell: clap_complete::Shell,
    },
    /// Print the man page (roff) on stdout, or write one page per subcommand into a folder.
    #[command(
        after_help = "Example:\n  vtex man | man -l -\n  vtex man -o /usr/local/share/man/man1"
    )]
    Man {
        /// Write `vtex.1` and `vtex-SUBCOMMAND.1` into this folder instead.
        #[arg(short, long)]
        output: Option<PathBuf>,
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
        #[command(flatten)]
        limit: SampleLimit,
        /// The folder of the committed fixtures (samples/, bases/).
        #[arg(long, default_value = "fixtures")]
        fixtures: PathBuf,
        /// Repetitions per case (the best time is reported).
        #[arg(long, default_value_t = 3)]
        repeat: u32,
        /// Folder for the files the render benchmarks generate (scenes, texels, images).
        #[arg(long, default_value = "target/bench")]
        work: PathBuf,
        /// `fidelity` only: measure just these views (comma-separated names, e.g.
        /// `lawn-middle,bush-far`); an unknown name is an error that lists the views.
        #[arg(long, value_delimiter = ',')]
        views: Vec<String>,
        /// `render` and `fidelity` only: bake their texels with `--calibrate-chains`.
        #[arg(long)]
        calibrate_chains: bool,
    },
}

#[derive(Clone, Copy, PartialEq, ValueEnum)]
enum BenchWhat {
    Voxelize,
    Filter,
    Map,
    /// The paper's render figures (4, 6, 7), the apparent-complexity pair and the patch-count pairs.
    Render,
    /// Fidelity against a converged (1024-spp) --reference, and shift variance over 16 sub-pixel camera offsets (slow: about 28 minutes on 2 cores).
    Fidelity,
    /// The figure pipelines: a first build of each, then a no-op rebuild of all.
    Build,
    /// The render cost model behind --max-core-seconds: per-unit costs fitted on half the render scenes, the error of the pilot's estimate on the other half (about 10 minutes on 2 cores at --repeat 1).
    Cost,
    /// Temporal stability: frame-to-frame flicker of vtex's frames (1 and 16 spp, per-frame and fixed seed) against the converged truth's, on a slow camera move over the lawn and bush fields.
    Temporal,
}

#[derive(Args)]
struct VoxelizeArgs {
    /// Input mesh: .obj, .gltf or .glb.
    input: PathBuf,
    /// Output leaves file (.vleaf).
    #[arg(short, long)]
    output: PathBuf,
    #[command(flatten)]
    voxel: VoxelParams,
}

#[derive(Args)]
struct FilterArgs {
    /// Input leaves file (from `vtex voxelize`).
    input: PathBuf,
    /// Output texel (.vtex).
    #[arg(short, long)]
    output: PathBuf,
    #[command(flatten)]
    filter: FilterParams,
}

#[derive(Args)]
struct BakeArgs {
    /// Input mesh: .obj, .gltf or .glb.
    input: PathBuf,
    /// Output texel (.vtex).
    #[arg(short, long)]
    output: PathBuf,
    #[command(flatten)]
    voxel: VoxelParams,
    #[command(flatten)]
    filter: FilterParams,
}

#[derive(Args)]
struct MapArgs {
    /// Base mesh: .obj, .gltf or .glb.
    input: PathBuf,
    /// The texel the shells carry (.vtex); stored by path and content hash.
    #[arg(long)]
    texel: PathBuf,
    /// Output patch set (.vpatch).
    #[arg(short, long)]
    output: PathBuf,
    #[command(flatten)]
    map: MapParams,
}

#[derive(Args)]
struct ExportArgs {
    /// The texel (.vtex).
    texel: PathBuf,
    /// Output: a .vdb file (--to vdb) or a folder (--to mitsuba).
    #[arg(short, long)]
    output: PathBuf,
    #[command(flatten)]
    export: steps::ExportParams,
}

#[derive(Args)]
struct BuildArgs {
    /// The manifest (TOML).
    #[arg(default_value = "vtex.toml")]
    manifest: PathBuf,
    #[command(flatten)]
    limit: SampleLimit,
    /// Steps run at once (default: the number of cores).
    #[arg(short = 'j', long = "jobs", default_value_t = 0)]
    jobs: usize,
    /// Print the plan (what would run and why) without running anything.
    #[arg(short = 'n', long)]
    dry_run: bool,
    /// Say for every step why it runs or why it is skipped.
    #[arg(long)]
    explain: bool,
    /// Remove the outputs and the state this manifest's builds created, and nothing else.
    #[arg(long)]
    clean: bool,
    /// Folder for outputs and build state (default: the manifest's folder).
    #[arg(long)]
    out: Option<PathBuf>,
    /// A shared cache speaking Bazel's HTTP remote-cache protocol (bazel-remote, nginx with
    /// WebDAV): steps found there are downloaded (every blob checked), steps run here are
    /// uploaded. Overrides VTEX_CACHE and the manifest's `cache`.
    #[arg(long, value_name = "URL", conflicts_with = "no_cache")]
    cache: Option<String>,
    /// Use no shared cache, whatever VTEX_CACHE or the manifest say.
    #[arg(long)]
    no_cache: bool,
    /// The longest one cache request may take, connection to last byte, in seconds; a request
    /// that runs past it turns the cache off for the rest of the build.
    #[arg(long, value_name = "SECONDS", default_value_t = 10.0)]
    cache_timeout: f64,
    /// Build only this step and the steps it needs (repeatable; default: every step). A farm
    /// task builds its frame or band this way, the rest coming from the shared cache.
    #[arg(long = "target", value_name = "STEP")]
    targets: Vec<String>,
    /// Write the build graph for another build tool instead of building: `ninja` writes
    /// build.ninja beside the manifest (each edge runs `vtex step`).
    #[arg(long, value_enum, value_name = "TOOL")]
    emit: Option<EmitTool>,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum EmitTool {
    Ninja,
}

#[derive(Args)]
struct RenderArgs {
    /// The scene file (TOML, see formats/scene.md).
    scene: PathBuf,
    #[command(flatten)]
    limit: SampleLimit,
    /// Output image: .png (8-bit sRGB) or .exr (linear float).
    #[arg(short, long)]
    output: PathBuf,
    /// Also write, in Makefile syntax (as `cc -MD`), every file the render read.
    #[arg(long)]
    depfile: Option<PathBuf>,
    #[command(flatten)]
    render: RenderParams,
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

/// Print lines on stdout, each with its control characters escaped as `shown` does (a path or
/// name from a file never reaches the terminal raw: no escape sequence injection); a closed
/// pipe (`vtex inspect x | head`) ends the program quietly.
fn emit(text: &str) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    let mut written = Ok(());
    for line in text.split('\n') {
        written = written.and_then(|_| writeln!(out, "{}", vtex::text::escaped(line)));
    }
    if written.and_then(|_| out.flush()).is_err() {
        std::process::exit(0);
    }
}

fn warn(common: &Common, warnings: &[String]) {
    if !common.quiet {
        for w in warnings {
            eprintln!("vtex: warning: {}", vtex::text::escaped(w));
        }
    }
}

fn print_json_or(common: &Common, value: serde_json::Value, line: impl FnOnce() -> String) {
    if common.json {
        emit(&value.to_string());
    } else if !common.quiet {
        emit(&line());
    }
}

/// Print a step's warnings and its JSON object or summary line.
fn report(common: &Common, o: &Outcome) {
    warn(common, &o.warnings);
    print_json_or(common, o.json.clone(), || o.line.clone());
}

/// One spinner line per running step, on a terminal only.
struct BuildLines {
    multi: Option<indicatif::MultiProgress>,
    bars: std::sync::Mutex<Vec<(String, indicatif::ProgressBar)>>,
    common: Common,
    explain: bool,
}

impl vtex::build::Observer for BuildLines {
    fn waiting(&self, why: &str) {
        if self.explain {
            eprintln!("vtex: explain: {why}");
        }
    }

    fn started(&self, step: &str, kind: &str) {
        if let Some(m) = &self.multi {
            let bar = m.add(indicatif::ProgressBar::new_spinner());
            bar.set_message(format!("{step} ({kind})"));
            bar.enable_steady_tick(std::time::Duration::from_millis(120));
            if let Ok(mut b) = self.bars.lock() {
                b.push((step.to_string(), bar));
            }
        }
    }

    fn finished(&self, r: &vtex::build::StepReport) {
        if let Ok(mut b) = self.bars.lock()
            && let Some(i) = b.iter().position(|(n, _)| *n == r.name)
        {
            let (_, bar) = b.remove(i);
            bar.finish_and_clear();
        }
        use vtex::build::Status;
        // Lines go above the spinners: stderr for diagnostics, stdout for the step lines.
        let say = |line: String| match &self.multi {
            Some(m) => m.suspend(|| eprintln!("{}", vtex::text::escaped(&line))),
            None => eprintln!("{}", vtex::text::escaped(&line)),
        };
        if self.explain {
            let verb = match r.status {
                Status::UpToDate => "skipped",
                Status::NotRun => "not run",
                Status::Cached => "from the cache",
                _ => "runs",
            };
            say(format!("vtex: explain: {}: {verb}: {}", r.name, r.reason));
        }
        if !self.common.quiet {
            for w in &r.warnings {
                say(format!("vtex: warning: {}: {w}", r.name));
            }
        }
        if let Some(e) = &r.error {
            say(format!(
                "vtex: error: step {} ({}) failed: {e}",
                r.name, r.kind
            ));
        }
        if !self.common.json && !self.common.quiet {
            let text = match r.status {
                Status::Ran => format!("{}: ran in {:.2} s: {}", r.name, r.seconds, r.line),
                Status::UpToDate => format!("{}: up to date: {}", r.name, r.line),
                Status::Cached => format!("{}: from the cache: {}", r.name, r.line),
                Status::WouldRun => format!("{}: would run: {}", r.name, r.reason),
                Status::Failed | Status::NotRun => return,
            };
            match &self.multi {
                Some(m) => m.suspend(|| emit(&text)),
                None => emit(&text),
            }
        }
    }
}

fn build(args: &BuildArgs, common: &Common) -> Result<()> {
    if let Some(EmitTool::Ninja) = args.emit {
        let exe = std::env::current_exe()
            .map_err(|e| Error::failure(format!("the vtex binary's path: {e}")))?;
        let (file, steps) = vtex::build::emit_ninja(&args.manifest, args.out.as_deref(), &exe)?;
        print_json_or(
            common,
            json!({ "ninja": file.display().to_string(), "steps": steps }),
            || format!("build: wrote {} ({steps} steps)", file.display()),
        );
        return Ok(());
    }
    if args.clean {
        let c = vtex::build::clean(&args.manifest, args.out.as_deref())?;
        let kept: Vec<String> = c
            .kept
            .iter()
            .map(|(p, why)| format!("kept {}: {why}", vtex::text::shown(p)))
            .collect();
        warn(common, &kept);
        print_json_or(
            common,
            json!({
                "removed_files": c.files.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
                "removed_dirs": c.dirs.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
                "kept_files": c.kept.iter().map(|(p, why)| json!({"path": p.display().to_string(), "why": why})).collect::<Vec<_>>(),
            }),
            || {
                format!(
                    "build: removed {} files and {} folders",
                    c.files.len(),
                    c.dirs.len()
                )
            },
        );
        return Ok(());
    }
    let cache = if args.no_cache {
        Some(String::new())
    } else {
        args.cache
            .clone()
            .or_else(|| std::env::var("VTEX_CACHE").ok().filter(|u| !u.is_empty()))
    };
    let options = vtex::build::Options {
        jobs: args.jobs,
        dry_run: args.dry_run,
        out: args.out.clone(),
        cache,
        targets: args.targets.clone(),
        cache_timeout: Some(
            std::time::Duration::try_from_secs_f64(args.cache_timeout)
                .ok()
                .filter(|d| !d.is_zero())
                .ok_or_else(|| {
                    Error::usage(format!(
                        "--cache-timeout {}: expected a positive number of seconds",
                        args.cache_timeout
                    ))
                })?,
        ),
    };
    let lines = BuildLines {
        multi: (!common.quiet && std::io::stderr().is_terminal())
            .then(indicatif::MultiProgress::new),
        bars: Default::default(),
        common: common.clone(),
        explain: args.explain,
    };
    let report = vtex::build::build(&args.manifest, &options, &lines)?;
    if let Some(n) = &report.notice {
        warn(common, std::slice::from_ref(n));
    }
    use vtex::build::Status;
    print_json_or(common, report.to_json(), || {
        format!(
            "build: {} run, {} up to date, {} failed, {} not run{}{} in {:.3} s",
            report.count(Status::Ran),
            report.count(Status::UpToDate),
            report.count(Status::Failed),
            report.count(Status::NotRun),
            if args.dry_run {
                format!(", {} would run", report.count(Status::WouldRun))
            } else {
                String::new()
            },
            match &report.cache {
                Some((_, hits, uploads, errors)) => {
                    format!(", cache: {hits} hits, {uploads} uploads, {errors} errors")
                }
                None => String::new(),
            },
            report.seconds
        )
    });
    if report.failed() {
        return Err(Error::failure(format!(
            "build: {} step(s) failed",
            report.count(Status::Failed)
        )));
    }
    Ok(())
}

/// The man pages, generated from the same clap definitions as `--help`.
fn man(output: Option<&std::path::Path>) -> Result<()> {
    let cmd = <Cli as clap::CommandFactory>::command();
    let page = |c: &clap::Command| -> Result<Vec<u8>> {
        let mut out = Vec::new();
        clap_mangen::Man::new(c.clone())
            .render(&mut out)
            .map_err(|e| Error::failure(format!("man page: {e}")))?;
        Ok(out)
    };
    let Some(dir) = output else {
        emit(String::from_utf8_lossy(&page(&cmd)?).trim_end());
        return Ok(());
    };
    if !dir.is_dir() {
        return Err(Error::input(dir, None, "is not a folder"));
    }
    vtex::io::write_atomic(&dir.join("vtex.1"), &page(&cmd)?)?;
    for sub in cmd.get_subcommands() {
        let name = format!("vtex-{}", sub.get_name());
        let sub = sub.clone().name(name.clone());
        vtex::io::write_atomic(&dir.join(format!("{name}.1")), &page(&sub)?)?;
    }
    Ok(())
}

fn render(args: &RenderArgs, common: &Common) -> Result<()> {
    if let Some(d) = &args.depfile {
        vtex::io::check_output(d, "--depfile", &["d", "dep"], &[&args.scene, &args.output])?;
    }
    let source = vtex::load::Source::file(&args.scene);
    let o = steps::render(&source, &args.output, &args.render, &Bar::new(common))?;
    if let Some(d) = &args.depfile {
        vtex::io::write_atomic(d, steps::depfile(&args.output, &o.reads).as_bytes())?;
    }
    report(common, &o);
    Ok(())
}

fn inspect(file: &std::path::Path, levels: bool, common: &Common) -> Result<()> {
    let report = vtex::inspect::inspect(file)?;
    if common.json {
        let v = serde_json::to_value(&report).map_err(|e| Error::failure(format!("json: {e}")))?;
        emit(&v.to_string());
    } else if !common.quiet {
        emit(&report.summary());
        let table = report.table();
        if levels && !table.is_empty() {
            emit(table.trim_end());
        }
    }
    Ok(())
}

impl Command {
    /// `--max-samples` and `--max-core-seconds` of a subcommand that renders; the defaults
    /// elsewhere (nothing renders).
    fn sample_limit(&self) -> (u64, f64) {
        match self {
            Command::Render(RenderArgs { limit, .. })
            | Command::Build(BuildArgs { limit, .. })
            | Command::Step { limit, .. }
            | Command::Inspect { limit, .. }
            | Command::Bench { limit, .. } => (limit.max_samples, limit.max_core_seconds),
            _ => (
                vtex::limits::DEFAULT_MAX_SAMPLES,
                vtex::limits::DEFAULT_MAX_CORE_SECONDS,
            ),
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    let common = cli.common.clone();
    vtex::limits::set_max_memory(common.max_memory.saturating_mul(1 << 20));
    let (max_samples, max_core_seconds) = cli.command.sample_limit();
    vtex::limits::set_max_samples(max_samples);
    vtex::limits::set_max_core_seconds(max_core_seconds);
    vtex::limits::set_allow_outside(common.allow_outside);
    if let Some(n) = common.threads {
        if n == 0 {
            return Err(Error::usage("--threads 0: expected at least 1"));
        }
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .map_err(|e| Error::failure(format!("--threads {n}: {e}")))?;
    }
    match cli.command {
        Command::Voxelize(a) => {
            let o = steps::voxelize(&a.input, &a.output, &a.voxel, &Bar::new(&common))?;
            report(&common, &o);
            Ok(())
        }
        Command::Filter(a) => {
            report(&common, &steps::filter(&a.input, &a.output, &a.filter)?);
            Ok(())
        }
        Command::Bake(a) => {
            let o = steps::bake(&a.input, &a.output, &a.voxel, &a.filter, &Bar::new(&common))?;
            report(&common, &o);
            Ok(())
        }
        Command::Map(a) => {
            report(&common, &steps::map(&a.input, &a.texel, &a.output, &a.map)?);
            Ok(())
        }
        Command::Render(args) => render(&args, &common),
        Command::Merge { parts, output } => {
            report(&common, &steps::merge(&parts, &output)?);
            Ok(())
        }
        Command::Export(a) => {
            report(&common, &steps::export(&a.texel, &a.output, &a.export)?);
            Ok(())
        }
        Command::Build(args) => build(&args, &common),
        Command::Step {
            manifest,
            name,
            out,
            depfile,
            ..
        } => {
            let o = vtex::build::run_step(&manifest, out.as_deref(), &name, depfile.as_deref())?;
            report(&common, &o);
            Ok(())
        }
        Command::Completions { shell } => {
            let mut cmd = <Cli as clap::CommandFactory>::command();
            let mut out = Vec::new();
            clap_complete::generate(shell, &mut cmd, "vtex", &mut out);
            emit(String::from_utf8_lossy(&out).trim_end());
            Ok(())
        }
        Command::Man { output } => man(output.as_deref()),
        Command::Compare { a, b, diff, params } => {
            report(&common, &steps::compare(&a, &b, diff.as_deref(), &params)?);
            Ok(())
        }
        Command::Inspect {
            file,
            levels,
            preview,
            preview_size,
            ..
        } => {
            if let Some(p) = &preview {
                steps::check_preview(&file, p, preview_size)?;
            }
            inspect(&file, levels, &common)?;
            if let Some(p) = &preview {
                let o = steps::preview(&file, p, preview_size)?;
                if !common.quiet && !common.json {
                    emit(&o.line);
                }
            }
            Ok(())
        }
        Command::Samples { output } => samples(&output, &common),
        Command::Bench {
            what,
            assets,
            fixtures,
            repeat,
            work,
            views,
            calibrate_chains,
            ..
        } => {
            let inputs = vtex::bench::Inputs {
                assets,
                fixtures,
                calibrate_chains,
            };
            bench(what, &inputs, repeat, &work, &views, &common)
        }
    }
}

/// `vtex samples OUTPUT`: write the sample geometry and list what was written.
fn samples(output: &std::path::Path, common: &Common) -> Result<()> {
    let written = vtex::samples::write_all(output)?;
    if common.json {
        emit(&json!({ "files": written.iter().map(|p| p.display().to_string()).collect::<Vec<_>>() }).to_string());
    } else if !common.quiet {
        for p in written {
            emit(&p.display().to_string());
        }
    }
    Ok(())
}

/// `vtex bench WHAT`: run the measure and print its results.
fn bench(
    what: BenchWhat,
    inputs: &vtex::bench::Inputs,
    repeat: u32,
    work: &std::path::Path,
    views: &[String],
    common: &Common,
) -> Result<()> {
    if !views.is_empty() && what != BenchWhat::Fidelity {
        return Err(vtex::Error::usage(
            "--views: only `bench fidelity` has views",
        ));
    }
    if inputs.calibrate_chains && !matches!(what, BenchWhat::Render | BenchWhat::Fidelity) {
        return Err(vtex::Error::usage(
            "--calibrate-chains: only `bench render` and `bench fidelity` bake texels",
        ));
    }
    let repeat = repeat.max(1);
    let report = match what {
        BenchWhat::Voxelize => vtex::bench::voxelize(inputs, repeat)?,
        BenchWhat::Filter => vtex::bench::filter(inputs, repeat)?,
        BenchWhat::Map => vtex::bench::map(inputs, repeat)?,
        BenchWhat::Render => vtex::bench::render(inputs, work, repeat)?,
        BenchWhat::Fidelity => vtex::bench::fidelity(inputs, work, views)?,
        BenchWhat::Build => vtex::bench::build(inputs, work, repeat)?,
        BenchWhat::Cost => vtex::bench::cost(inputs, work, repeat)?,
        BenchWhat::Temporal => vtex::bench::temporal(inputs, work)?,
    };
    if common.json {
        emit(&serde_json::Value::Array(report.iter().map(|r| r.to_json()).collect()).to_string());
    } else if !common.quiet {
        for r in &report {
            emit(&r.line());
        }
    }
    Ok(())
}

/// Parse the command line; a usage error is one line `vtex: error: ...`, exit code 2 (help and
/// `--version` print as clap formats them, exit code 0).
fn parse() -> std::result::Result<Cli, ExitCode> {
    use clap::error::ErrorKind;
    match Cli::try_parse() {
        Ok(cli) => Ok(cli),
        Err(e)
            if matches!(
                e.kind(),
                ErrorKind::DisplayHelp
                    | ErrorKind::DisplayVersion
                    | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
            ) =>
        {
            let _ = e.print();
            Err(ExitCode::from(
                if e.kind() == ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand {
                    2
                } else {
                    0
                },
            ))
        }
        Err(e) => {
            let text = e.to_string();
            let first = text.lines().next().unwrap_or("bad usage");
            let first = first.strip_prefix("error: ").unwrap_or(first);
            eprintln!(
                "vtex: error: {} (see vtex --help)",
                vtex::text::shown_str(first)
            );
            Err(ExitCode::from(2))
        }
    }
}

fn main() -> ExitCode {
    let cli = match parse() {
        Ok(cli) => cli,
        Err(code) => return code,
    };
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
