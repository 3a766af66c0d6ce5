//! `vtex build`: the steps of a manifest run as a graph, each only when it is stale.
//!
//! A step's key is a BLAKE3 hash of the vtex version, the step kind, its canonical parameters
//! and the content hashes of its inputs (never their times). A step runs when it was never built,
//! when its key changed, when an output is missing or altered, or when a file it read last time
//! (a material library, a scene's patch set) changed; every one of those decisions is made in
//! `decide`, which also says why (`--explain`). An output rebuilt to the same bytes leaves its
//! dependants' keys as they were, so they do not run (early cut-off). Independent steps run in
//! parallel; each step is the same library function the subcommand calls (`crate::steps`), whose
//! outputs are written atomically; the state is saved after every step.
//!
//! `-n` runs the same planner with nothing executed; `--clean` removes what the state says the
//! build wrote, and the state.

pub mod cache;
pub mod manifest;
pub mod state;

use crate::error::{Error, Result};
use crate::steps::Outcome;
use manifest::{Input, Manifest, Params, Step};
use serde_json::{Value, json};
use state::{Record, State};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::{Condvar, Mutex};
use std::time::Instant;

use crate::version::VERSION;

#[derive(Debug, Clone, Default)]
pub struct Options {
    /// Steps run at once (0: the number of cores).
    pub jobs: usize,
    /// Plan only: nothing runs or is written.
    pub dry_run: bool,
    /// Where outputs and state go (default: the manifest's folder).
    pub out: Option<PathBuf>,
    /// A shared cache URL (over the manifest's `cache`); `Some("")` turns the cache off.
    pub cache: Option<String>,
    /// Build only these steps and the steps they need (empty: every step).
    pub targets: Vec<String>,
    /// The total deadline of one cache request (`None`: `cache::DEFAULT_TIMEOUT`).
    pub cache_timeout: Option<std::time::Duration>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    Ran,
    UpToDate,
    Failed,
    /// A step it needs failed.
    NotRun,
    /// `--dry-run`: it would run.
    WouldRun,
    /// Its outputs came from the shared cache.
    Cached,
}

impl Status {
    pub fn name(self) -> &'static str {
        match self {
            Status::Ran => "ran",
            Status::UpToDate => "up-to-date",
            Status::Failed => "failed",
            Status::NotRun => "not-run",
            Status::WouldRun => "would-run",
            Status::Cached => "cached",
        }
    }
}

/// What happened to one step.
#[derive(Debug, Clone)]
pub struct StepReport {
    pub name: String,
    pub kind: &'static str,
    pub status: Status,
    /// Why it ran or did not (`--explain`).
    pub reason: String,
    pub seconds: f64,
    /// The step's summary line (from this run or the run that built it).
    pub line: String,
    pub stats: Value,
    pub warnings: Vec<String>,
    pub error: Option<String>,
}

impl StepReport {
    /// The report of a step that did not run (`status`: not-run or would-run).
    fn unrun(step: &Step, status: Status, reason: String) -> StepReport {
        StepReport {
            name: step.name.clone(),
            kind: step.kind.name(),
            status,
            reason,
            seconds: 0.0,
            line: String::new(),
            stats: Value::Null,
            warnings: Vec::new(),
            error: None,
        }
    }
}

/// What a build did.
#[derive(Debug, Clone)]
pub struct Report {
    pub manifest: PathBuf,
    pub out: PathBuf,
    pub steps: Vec<StepReport>,
    pub seconds: f64,
    /// Why the old state was discarded, if it was.
    pub notice: Option<String>,
    /// The shared cache used, and its hits, uploads and errors.
    pub cache: Option<(String, u64, u64, u64)>,
}

impl Report {
    pub fn count(&self, s: Status) -> usize {
        self.steps.iter().filter(|r| r.status == s).count()
    }

    pub fn failed(&self) -> bool {
        self.count(Status::Failed) > 0
    }

    pub fn to_json(&self) -> Value {
        json!({
            "manifest": self.manifest.display().to_string(),
            "out": self.out.display().to_string(),
            "steps_run": self.count(Status::Ran),
            "steps_skipped": self.count(Status::UpToDate),
            "steps_failed": self.count(Status::Failed),
            "steps_not_run": self.count(Status::NotRun),
            "steps_would_run": self.count(Status::WouldRun),
            "cache": self.cache.as_ref().map(|c| c.0.clone()),
            "cache_hits": self.cache.as_ref().map_or(0, |c| c.1),
            "cache_uploads": self.cache.as_ref().map_or(0, |c| c.2),
            "cache_errors": self.cache.as_ref().map_or(0, |c| c.3),
            "seconds": self.seconds,
            "steps": self.steps.iter().map(|r| json!({
                "name": r.name,
                "kind": r.kind,
                "status": r.status.name(),
                "reason": r.reason,
                "seconds": r.seconds,
                "stats": r.stats,
                "error": r.error,
            })).collect::<Vec<_>>(),
        })
    }
}

/// Told when steps start and end (the command line draws a line per running step).
pub trait Observer: Sync {
    fn started(&self, _step: &str, _kind: &str) {}
    fn finished(&self, _report: &StepReport) {}
    /// Another build of the same manifest and output folder holds the state's lock: this one
    /// waits for it (`--explain` says so).
    fn waiting(&self, _why: &str) {}
}

/// Observes nothing.
pub struct Quiet;
impl Observer for Quiet {}

fn hex(h: &blake3::Hash) -> String {
    h.to_hex().to_string()
}

/// Content hashes of files, each file read once per build (outputs are re-hashed when a step
/// writes them).
#[derive(Default)]
struct Hashes(Mutex<HashMap<PathBuf, Option<String>>>);

impl Hashes {
    fn get(&self, path: &Path) -> Option<String> {
        if let Some(h) = self.0.lock().ok()?.get(path) {
            return h.clone();
        }
        let h = hash_file(path);
        if let Ok(mut m) = self.0.lock() {
            m.insert(path.to_path_buf(), h.clone());
        }
        h
    }

    fn forget(&self, path: &Path) {
        if let Ok(mut m) = self.0.lock() {
            m.remove(path);
        }
    }
}

/// The BLAKE3 of a regular file, streamed; `None` when it cannot be read.
fn hash_file(path: &Path) -> Option<String> {
    let meta = std::fs::metadata(path).ok()?;
    if !meta.is_file() {
        return None;
    }
    let mut h = blake3::Hasher::new();
    h.update_reader(std::fs::File::open(path).ok()?).ok()?;
    Some(hex(&h.finalize()))
}

/// A step's key: vtex's version, the kind, the canonical parameters, the inputs' content
/// hashes and the outputs' paths relative to the output folder (a `.vpatch` records its
/// texel's path relative to itself, so where a step writes is part of what it makes).
fn key_of(
    m: &Manifest,
    step: &Step,
    params: &Value,
    inputs: &BTreeMap<String, (String, String)>,
) -> String {
    let hashes: BTreeMap<&String, &String> = inputs.iter().map(|(k, (_, h))| (k, h)).collect();
    let outputs: Vec<String> = step.outputs.iter().map(|o| relative(&m.out, o)).collect();
    let text = json!({
        "vtex": VERSION,
        "kind": step.kind.name(),
        "params": params,
        "inputs": hashes,
        "outputs": outputs,
    })
    .to_string();
    hex(&blake3::hash(text.as_bytes()))
}

/// Every "is this step stale?" decision, with its reason. `inputs` are the current input
/// hashes, `key` the current key.
fn decide(
    step: &Step,
    rec: Option<&Record>,
    key: &str,
    params: &Value,
    inputs: &BTreeMap<String, (String, String)>,
    hashes: &Hashes,
) -> Option<String> {
    let Some(rec) = rec else {
        return Some("never built".into());
    };
    if rec.kind != step.kind.name() {
        return Some(format!("was a {} step", rec.kind));
    }
    if rec.version != VERSION {
        return Some(format!("new vtex version ({} -> {VERSION})", rec.version));
    }
    if rec.key != key {
        let mut changed = Vec::new();
        if let (Some(a), Some(b)) = (rec.params.as_object(), params.as_object()) {
            for k in a.keys().chain(b.keys().filter(|k| !a.contains_key(*k))) {
                if a.get(k) != b.get(k) {
                    changed.push(format!("changed parameter {k}"));
                }
            }
        }
        for (role, (path, h)) in inputs {
            match rec.inputs.get(role) {
                Some((_, old)) if old == h => {}
                _ => changed.push(format!("changed input {role} ({path})")),
            }
        }
        if changed.is_empty() {
            changed.push("changed key".into());
        }
        return Some(changed.join(", "));
    }
    for (o, h) in &rec.outputs {
        match hashes.get(Path::new(o)) {
            None => return Some(format!("missing output {o}")),
            Some(now) if now != *h => {
                return Some(format!("output {o} altered since it was built"));
            }
            _ => {}
        }
    }
    for o in &step.outputs {
        if !rec.outputs.contains_key(&o.display().to_string()) {
            return Some(format!("new output {}", o.display()));
        }
    }
    for (f, h) in &rec.reads {
        if hashes.get(Path::new(f)).as_deref() != Some(h) {
            return Some(format!("changed file {f} (read last time)"));
        }
    }
    None
}

/// A step's key, canonical parameters, and inputs (role -> (path, hash)).
type Keyed = (String, Value, BTreeMap<String, (String, String)>);

/// The state's record of a step just built (here or from the cache): its key, parameters and
/// inputs, the files it read, its outputs as they are now, its statistics and line.
fn record_of(
    step: &Step,
    hashes: &Hashes,
    (key, params, inputs): Keyed,
    reads: BTreeMap<String, String>,
    stats: Value,
    line: String,
) -> Record {
    let outputs = step
        .outputs
        .iter()
        .map(|o| (o.display().to_string(), hashes.get(o).unwrap_or_default()))
        .collect();
    Record {
        kind: step.kind.name().into(),
        key,
        version: VERSION.into(),
        params,
        inputs,
        reads,
        outputs,
        stats,
        line,
    }
}

/// The path an input resolves to.
fn resolve(m: &Manifest, index: &BTreeMap<&str, &Step>, i: &Input) -> PathBuf {
    match i {
        Input::File(f) => f.clone(),
        Input::Step(n) => index
            .get(n.as_str())
            .map(|s| s.outputs[0].clone())
            .unwrap_or_else(|| m.out.join(n)),
    }
}

/// `path` relative to the folder `base`, `/`-separated, with `..` where it lies outside it.
fn relative(base: &Path, path: &Path) -> String {
    let (b, p): (Vec<_>, Vec<_>) = (base.components().collect(), path.components().collect());
    let common = b.iter().zip(&p).take_while(|(x, y)| x == y).count();
    let mut parts: Vec<String> = vec!["..".to_string(); b.len() - common];
    parts.extend(
        p[common..]
            .iter()
            .map(|c| c.as_os_str().to_string_lossy().into_owned()),
    );
    parts.join("/")
}

/// The cache's record of a step: its line, statistics and the files it read (relative to the
/// manifest's folder) with their hashes.
fn cache_meta(m: &Manifest, record: &Record) -> Value {
    let reads: BTreeMap<String, &String> = record
        .reads
        .iter()
        .map(|(p, h)| (relative(&m.dir, Path::new(p)), h))
        .collect();
    json!({ "line": record.line, "stats": record.stats, "reads": reads })
}

/// A cache hit: the stats and line of the run that built it, and the files it read (absolute)
/// with their hashes here.
type CacheHit = (Value, String, BTreeMap<String, String>);

/// A step's outputs from the cache, checked and installed: the record's stats, line and reads
/// (absolute) on a hit; `Ok(None)` on a miss or a stale entry; `Err` for a cache that failed.
fn from_cache(
    c: &cache::Cache,
    m: &Manifest,
    index: &BTreeMap<&str, &Step>,
    step: &Step,
    key: &str,
    hashes: &Hashes,
) -> std::result::Result<Option<CacheHit>, String> {
    let Some(entry) = c.lookup(key)? else {
        return Ok(None);
    };
    let mut want: Vec<String> = step.outputs.iter().map(|o| relative(&m.out, o)).collect();
    let mut named: Vec<String> = entry.outputs.iter().map(|f| f.path.clone()).collect();
    want.sort();
    named.sort();
    if want != named {
        return Err(format!(
            "cache entry ac/{key} names outputs {named:?}, the step writes {want:?}; ignored"
        ));
    }
    // What it read beyond its inputs must be what is here now; and only files this step would
    // read itself are looked at (a list naming any other file is a miss: a hostile entry must
    // not make vtex hash /proc/self/pagemap, or learn a file's contents from hit or miss).
    let mut reads = BTreeMap::new();
    if entry.meta["reads"].is_object() {
        let own = own_reads(m, index, step).map_err(|e| {
            format!("cache entry ac/{key}: the step's own reads cannot be told ({e}); ignored")
        })?;
        for (p, h) in entry_reads(&entry.meta, &m.dir, &own)
            .map_err(|e| format!("cache entry ac/{key} {e}; ignored"))?
        {
            let here = hashes.get(&p);
            if here.is_none() || here != h {
                return Ok(None);
            }
            reads.insert(p.display().to_string(), here.unwrap_or_default());
        }
    }
    let mut blobs = Vec::with_capacity(entry.outputs.len());
    for f in &entry.outputs {
        let path = m.out.join(&f.path);
        let bytes = c.fetch(f)?;
        check_blob(m, index, step, hashes, &path, &bytes)
            .map_err(|e| format!("cache blob cas/{} for {}: {e}; ignored", f.sha256, f.path))?;
        blobs.push((path, bytes));
    }
    for (p, b) in &blobs {
        crate::io::write_atomic(p, b).map_err(|e| format!("installing a cached output: {e}"))?;
        hashes.forget(p);
    }
    c.hits.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let line = entry.meta["line"].as_str().unwrap_or_default().to_string();
    Ok(Some((entry.meta["stats"].clone(), line, reads)))
}

/// Check a cached output's bytes as its reader will: the format's magic, version and checksums
/// for leaves, texels and patch sets (a patch set's texel must be the step's texel input, by
/// path and content hash), a decodable image, a JSON document. A blob whose digest matches but
/// that is not a file this step could have made is never installed.
fn check_blob(
    m: &Manifest,
    index: &BTreeMap<&str, &Step>,
    step: &Step,
    hashes: &Hashes,
    path: &Path,
    bytes: &[u8],
) -> Result<()> {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    let bad = |why: String| Error::input(path, None, why);
    match ext.as_str() {
        e if crate::steps::LEAVES_EXT.contains(&e) => {
            crate::format::leaves::decode(path, bytes)?;
        }
        e if crate::steps::TEXEL_EXT.contains(&e) => {
            crate::format::vtex::decode(path, bytes)?;
        }
        e if crate::steps::PATCHES_EXT.contains(&e) => {
            let set = crate::format::vpatch::decode(path, bytes)?;
            let texel = step
                .inputs
                .iter()
                .find(|(r, _)| r == "texel")
                .map(|(_, i)| resolve(m, index, i))
                .ok_or_else(|| bad("a patch set from a step without a texel".into()))?;
            let named = crate::io::parent_dir(path).join(&set.texel.path);
            // By real path: the stored path may climb (`../t.vtex`) where the input does not.
            let real = |p: &Path| crate::io::real_path(p).unwrap_or_else(|_| p.to_path_buf());
            if real(&named) != real(&texel) {
                return Err(bad(format!(
                    "names texel {}, the step maps {}",
                    crate::text::shown(&named),
                    crate::text::shown(&texel)
                )));
            }
            // The build has hashed the texel input already (BLAKE3, as the patch set stores it).
            let stored = hex(&blake3::Hash::from_bytes(set.texel.hash));
            if hashes.get(&texel).as_deref() != Some(stored.as_str()) {
                return Err(bad(format!(
                    "was mapped from other bytes than {}",
                    crate::text::shown(&texel)
                )));
            }
        }
        "png" | "exr" => {
            crate::render::image::from_bytes(path, bytes)?;
        }
        "json" => {
            serde_json::from_slice::<Value>(bytes).map_err(|e| bad(format!("json: {e}")))?;
        }
        other => return Err(bad(format!("no check for a .{other} output"))),
    }
    Ok(())
}

/// A render step's scene: its inline table (paths from the manifest's folder) or its `scene`
/// file, with every step's output to resolve `@NAME`.
fn scene_source(
    m: &Manifest,
    index: &BTreeMap<&str, &Step>,
    inline: Option<&toml::Table>,
    file: &Path,
) -> crate::load::Source {
    let outputs = index
        .iter()
        .map(|(n, s)| (n.to_string(), s.outputs[0].clone()))
        .collect();
    match inline {
        Some(table) => crate::load::Source {
            origin: m.path.clone(),
            inline: Some(table.clone()),
            dir: m.dir.clone(),
            outputs,
            frame: None,
        },
        None => {
            let mut s = crate::load::Source::file(file);
            s.outputs = outputs;
            s
        }
    }
}

/// The files a cache entry's `reads` names (relative to the manifest's folder `dir`, made
/// absolute) with the hashes it records for them, when each is one of the step's `own` reads;
/// `Err` names the first that is not. Nothing is read here: the caller hashes what this returns.
pub fn entry_reads(
    meta: &Value,
    dir: &Path,
    own: &std::collections::BTreeSet<PathBuf>,
) -> std::result::Result<Vec<(PathBuf, Option<String>)>, String> {
    let Some(r) = meta["reads"].as_object() else {
        return Ok(Vec::new());
    };
    r.iter()
        .map(|(rel, h)| {
            let p = dir.join(rel);
            let p = std::path::absolute(&p).unwrap_or(p);
            if !own.contains(&p) {
                return Err(format!(
                    "lists {} among the files read, which the step does not read",
                    crate::text::shown(&p)
                ));
            }
            Ok((p, h.as_str().map(str::to_string)))
        })
        .collect()
}

/// Every file `step` reads when it runs (absolute), told from its inputs without running it:
/// its inputs, and the files they name as the step resolves them (a mesh's material libraries,
/// textures and buffers; a scene's meshes, patch sets and texels). A cache hit hashes these
/// and nothing else.
fn own_reads(
    m: &Manifest,
    index: &BTreeMap<&str, &Step>,
    step: &Step,
) -> Result<std::collections::BTreeSet<PathBuf>> {
    let mut files: Vec<PathBuf> = step
        .inputs
        .iter()
        .map(|(_, i)| resolve(m, index, i))
        .collect();
    let input = |role: &str| {
        step.inputs
            .iter()
            .find(|(r, _)| r == role)
            .map(|(_, i)| resolve(m, index, i))
    };
    match &step.params {
        Params::Voxelize(_) | Params::Bake(..) | Params::Map(_) => {
            if let Some(mesh) = input("input") {
                files.extend(crate::mesh::load(&mesh)?.files);
            }
        }
        Params::Render(_, inline) => {
            let source = scene_source(
                m,
                index,
                inline.as_ref(),
                &input("scene").unwrap_or_default(),
            );
            files.extend(crate::load::named_files(&source)?);
        }
        Params::Filter(_) | Params::Compare(_) | Params::Montage(_) | Params::Merge => {}
    }
    Ok(files
        .into_iter()
        .map(|p| std::path::absolute(&p).unwrap_or(p))
        .collect())
}

/// Run one step through the library function of its subcommand.
fn execute(m: &Manifest, index: &BTreeMap<&str, &Step>, step: &Step) -> Result<Outcome> {
    let input = |role: &str| -> PathBuf {
        step.inputs
            .iter()
            .find(|(r, _)| r == role)
            .map(|(_, i)| resolve(m, index, i))
            .unwrap_or_default()
    };
    let out = &step.outputs[0];
    let silent = &crate::progress::Silent;
    match &step.params {
        Params::Voxelize(p) => crate::steps::voxelize(&input("input"), out, p, silent),
        Params::Filter(p) => crate::steps::filter(&input("input"), out, p),
        Params::Bake(v, f) => crate::steps::bake(&input("input"), out, v, f, silent),
        Params::Map(p) => crate::steps::map(&input("input"), &input("texel"), out, p),
        Params::Render(p, inline) => {
            let source = scene_source(m, index, inline.as_ref(), &input("scene"));
            crate::steps::render(&source, out, p, silent)
        }
        Params::Compare(p) => {
            let (a, b) = (input("a"), input("b"));
            crate::io::check_output(out, "output", &["json"], &[&a, &b])?;
            let mut o = crate::steps::compare(&a, &b, step.outputs.get(1).map(|p| p.as_path()), p)?;
            let text = serde_json::to_string_pretty(&o.json)
                .map_err(|e| Error::failure(format!("json: {e}")))?;
            crate::io::write_atomic(out, format!("{text}\n").as_bytes())?;
            o.writes.push(out.clone());
            Ok(o)
        }
        Params::Merge => {
            let paths: Vec<PathBuf> = step
                .inputs
                .iter()
                .map(|(_, i)| resolve(m, index, i))
                .collect();
            crate::steps::merge(&paths, out)
        }
        Params::Montage(fps) => {
            let paths: Vec<PathBuf> = step
                .inputs
                .iter()
                .map(|(_, i)| resolve(m, index, i))
                .collect();
            let refs: Vec<&Path> = paths.iter().map(|p| p.as_path()).collect();
            let extensions: &[&str] = if fps.is_some() {
                &["png"]
            } else {
                crate::steps::IMAGE_EXT
            };
            crate::io::check_output(out, "output", extensions, &refs)?;
            let images = paths
                .iter()
                .map(|p| crate::render::image::read(p))
                .collect::<Result<Vec<_>>>()?;
            let (json, line) = match fps {
                // An animated PNG of the images in order.
                Some(fps) => {
                    let bytes = crate::render::image::encode_apng(&images, *fps)?;
                    crate::io::write_atomic(out, &bytes)?;
                    let (w, h, rate) = (images[0].width, images[0].height, *fps as f64 / 100.0);
                    (
                        json!({
                            "output": out.display().to_string(),
                            "frames": paths.len(),
                            "fps": rate,
                            "width": w,
                            "height": h,
                            "file_bytes": bytes.len(),
                        }),
                        format!(
                            "{}: {} frames at {rate} fps, {w}x{h}",
                            out.display(),
                            paths.len()
                        ),
                    )
                }
                None => {
                    let image = crate::render::image::montage(&images)?;
                    let bytes = crate::render::image::write(out, &image)?;
                    (
                        json!({
                            "output": out.display().to_string(),
                            "images": paths.len(),
                            "width": image.width,
                            "height": image.height,
                            "file_bytes": bytes,
                        }),
                        format!(
                            "{}: {} images side by side, {}x{}",
                            out.display(),
                            paths.len(),
                            image.width,
                            image.height
                        ),
                    )
                }
            };
            Ok(Outcome {
                json,
                line,
                warnings: Vec::new(),
                reads: paths,
                writes: vec![out.clone()],
            })
        }
    }
}

/// Shared by the workers: each step's report once it is decided, the state, and which steps
/// are taken.
struct Sched {
    reports: Vec<Option<StepReport>>,
    taken: Vec<bool>,
    state: State,
    save_error: Option<String>,
}

/// The steps `targets` name and every step they need, in build order.
fn needed(m: &Manifest, targets: &[String]) -> Result<Vec<Step>> {
    let index: BTreeMap<&str, &Step> = m.steps.iter().map(|s| (s.name.as_str(), s)).collect();
    let mut keep = std::collections::BTreeSet::new();
    let mut todo: Vec<String> = Vec::new();
    for t in targets {
        if !index.contains_key(t.as_str()) {
            return Err(Error::usage(format!(
                "--target {}: {} has no such step",
                crate::text::shown_str(t),
                crate::text::shown(&m.path)
            )));
        }
        todo.push(t.clone());
    }
    while let Some(n) = todo.pop() {
        if keep.insert(n.clone()) {
            todo.extend(index[n.as_str()].dependencies());
        }
    }
    Ok(m.steps
        .iter()
        .filter(|s| keep.contains(&s.name))
        .cloned()
        .collect())
}

/// Refuse a manifest whose outputs or state would land outside its output folder by their real
/// paths: a folder on the way that is a symbolic link to elsewhere would carry the build's writes
/// (and `--clean`'s removals) there. A user who wants outputs on another disk names it with
/// `--out`, which becomes the root.
fn fence(m: &Manifest) -> Result<()> {
    for s in &m.steps {
        for o in &s.outputs {
            crate::io::check_inside(&m.out, o).map_err(|why| {
                Error::input(
                    &m.path,
                    Some(&s.line.to_string()),
                    format!("step {:?}: output {why}", s.name),
                )
            })?;
        }
    }
    fence_state(m)
}

/// Refuse a build state that would land outside the output folder by its real path.
fn fence_state(m: &Manifest) -> Result<()> {
    crate::io::check_inside(&m.out, &State::file(&m.out, &m.path))
        .map_err(|why| Error::input(&m.path, None, format!("build state: {why}")))
}

/// Hold the lock on the manifest's build state (`.vtex-build/<manifest>.lock`) until the
/// returned file is dropped, waiting for another build that holds it (told to `observer`), so
/// two builds of one manifest never do the same work at once.
fn lock_state(m: &Manifest, observer: &dyn Observer) -> Result<std::fs::File> {
    let dir = State::dir(&m.out);
    let fail = |e: std::io::Error| {
        Error::failure(format!(
            "{}: build state lock: {e}",
            crate::text::shown(&dir)
        ))
    };
    std::fs::create_dir_all(&dir).map_err(fail)?;
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(State::lock_file(&m.out, &m.path))
        .map_err(fail)?;
    match file.try_lock() {
        Ok(()) => {}
        Err(std::fs::TryLockError::WouldBlock) => {
            observer.waiting(&format!(
                "another build of {} holds {}: waiting for it",
                crate::text::shown(&m.path),
                crate::text::shown(&State::lock_file(&m.out, &m.path))
            ));
            file.lock().map_err(fail)?;
        }
        Err(std::fs::TryLockError::Error(e)) => return Err(fail(e)),
    }
    Ok(file)
}

/// Build the manifest's steps that are stale.
pub fn build(manifest_path: &Path, options: &Options, observer: &dyn Observer) -> Result<Report> {
    let start = Instant::now();
    let mut m = manifest::load(manifest_path, options.out.as_deref())?;
    if !options.targets.is_empty() {
        m.steps = needed(&m, &options.targets)?;
    }
    let cache = match options.cache.clone().or(m.cache.clone()) {
        Some(url) if !url.is_empty() => {
            let deadline = options.cache_timeout.unwrap_or(cache::DEFAULT_TIMEOUT);
            Some(cache::Cache::new(&url, deadline).map_err(|e| Error::input(&m.path, None, e))?)
        }
        _ => None,
    };
    fence(&m)?;
    // The state is read under its lock: a build that waited sees what the other one built.
    let _lock = if options.dry_run {
        None
    } else {
        std::fs::create_dir_all(&m.out).map_err(|e| {
            Error::input(
                &m.out,
                None,
                format!("cannot create the output folder: {e}"),
            )
        })?;
        Some(lock_state(&m, observer)?)
    };
    let (state, notice) = State::load(&m.out, &m.path);
    let n = m.steps.len();
    let run = Run {
        m: &m,
        index: m.steps.iter().map(|s| (s.name.as_str(), s)).collect(),
        deps: dependencies(&m),
        options,
        observer,
        cache,
        hashes: Hashes::default(),
        sched: Mutex::new(Sched {
            reports: vec![None; n],
            taken: vec![false; n],
            state,
            save_error: None,
        }),
        wake: Condvar::new(),
    };
    let steps = if options.dry_run {
        run.dry_run()
    } else {
        run.in_parallel()?
    };
    Ok(Report {
        manifest: m.path.clone(),
        out: m.out.clone(),
        steps,
        seconds: start.elapsed().as_secs_f64(),
        notice,
        cache: run.cache.as_ref().map(|c| {
            use std::sync::atomic::Ordering::Relaxed;
            (
                c.url().to_string(),
                c.hits.load(Relaxed),
                c.uploads.load(Relaxed),
                c.errors.load(Relaxed),
            )
        }),
    })
}

/// Each step's dependencies, as indices into the manifest's steps.
fn dependencies(m: &Manifest) -> Vec<Vec<usize>> {
    let pos: BTreeMap<&str, usize> = m
        .steps
        .iter()
        .enumerate()
        .map(|(i, s)| (s.name.as_str(), i))
        .collect();
    m.steps
        .iter()
        .map(|s| s.dependencies().iter().map(|d| pos[d.as_str()]).collect())
        .collect()
}

/// One build under way: the manifest, its steps by name and their dependencies, the cache,
/// the input hashes, and the scheduler's shared state.
struct Run<'a> {
    m: &'a Manifest,
    index: BTreeMap<&'a str, &'a Step>,
    deps: Vec<Vec<usize>>,
    options: &'a Options,
    observer: &'a dyn Observer,
    cache: Option<cache::Cache>,
    hashes: Hashes,
    sched: Mutex<Sched>,
    wake: Condvar,
}

impl Run<'_> {
    /// The same planner, in order, with nothing run: a step after one that would run would see
    /// new inputs.
    fn dry_run(&self) -> Vec<StepReport> {
        let mut reports: Vec<StepReport> = Vec::with_capacity(self.m.steps.len());
        for (i, needs) in self.deps.iter().enumerate() {
            let upstream = needs
                .iter()
                .find(|&&d| reports[d].status == Status::WouldRun)
                .map(|&d| self.m.steps[d].name.clone());
            let r = match upstream {
                Some(d) => StepReport::unrun(
                    &self.m.steps[i],
                    Status::WouldRun,
                    format!("input @{d} would be rebuilt"),
                ),
                None => self.process(i),
            };
            reports.push(r);
        }
        reports
    }

    /// Every step on `--jobs` workers, each claiming the first step whose dependencies are done;
    /// the reports in manifest order.
    fn in_parallel(&self) -> Result<Vec<StepReport>> {
        let n = self.m.steps.len();
        let jobs = if self.options.jobs == 0 {
            std::thread::available_parallelism().map_or(1, |n| n.get())
        } else {
            self.options.jobs
        }
        .clamp(1, n.max(1));
        std::thread::scope(|scope| {
            for _ in 0..jobs {
                scope.spawn(|| {
                    while let Some(i) = self.claim() {
                        let r = self.process(i);
                        self.observer.finished(&r);
                        if let Ok(mut s) = self.sched.lock() {
                            s.reports[i] = Some(r);
                        }
                        self.wake.notify_all();
                    }
                    self.wake.notify_all();
                });
            }
        });
        let mut s = self
            .sched
            .lock()
            .map_err(|_| Error::failure("build: a worker panicked"))?;
        if let Some(e) = s.save_error.take() {
            return Err(Error::failure(format!("build state not saved: {e}")));
        }
        Ok(std::mem::take(&mut s.reports)
            .into_iter()
            .flatten()
            .collect())
    }

    /// The next step to run: the first not taken whose dependencies are done, waiting while
    /// others run; steps below a failure are marked as not run. `None` once every step has its
    /// report.
    fn claim(&self) -> Option<usize> {
        let mut s = self.sched.lock().ok()?;
        loop {
            if s.reports.iter().all(|r| r.is_some()) {
                return None;
            }
            let mut found = None;
            for (i, needs) in self.deps.iter().enumerate() {
                if s.taken[i] {
                    continue;
                }
                let states: Vec<Option<Status>> = needs
                    .iter()
                    .map(|&d| s.reports[d].as_ref().map(|r| r.status))
                    .collect();
                if let Some(pos) = states
                    .iter()
                    .position(|st| matches!(st, Some(Status::Failed | Status::NotRun)))
                {
                    let d = &self.m.steps[needs[pos]].name;
                    s.taken[i] = true;
                    let r = StepReport::unrun(
                        &self.m.steps[i],
                        Status::NotRun,
                        format!("needs @{d}, which failed"),
                    );
                    self.observer.finished(&r);
                    s.reports[i] = Some(r);
                    self.wake.notify_all();
                    continue;
                }
                if states.iter().all(|st| st.is_some()) {
                    found = Some(i);
                    break;
                }
            }
            match found {
                Some(i) => {
                    s.taken[i] = true;
                    return Some(i);
                }
                None => {
                    if s.reports.iter().all(|r| r.is_some()) {
                        return None;
                    }
                    s = self.wake.wait(s).ok()?;
                }
            }
        }
    }

    /// One step from claim to report (outside the lock but for the state's bookkeeping): its
    /// key, the dirty check, then the cache or the step itself.
    fn process(&self, i: usize) -> StepReport {
        let (m, step) = (self.m, &self.m.steps[i]);
        let t0 = Instant::now();
        let params = step.params.canonical();
        let inputs: BTreeMap<String, (String, String)> = step
            .inputs
            .iter()
            .map(|(role, inp)| {
                let p = resolve(m, &self.index, inp);
                let h = self.hashes.get(&p).unwrap_or_default();
                (role.clone(), (p.display().to_string(), h))
            })
            .collect();
        let key = key_of(m, step, &params, &inputs);
        let rec = self
            .sched
            .lock()
            .ok()
            .and_then(|s| s.state.steps.get(&step.name).cloned());
        let reason = decide(step, rec.as_ref(), &key, &params, &inputs, &self.hashes);
        let base = |status: Status, reason: String| StepReport {
            name: step.name.clone(),
            kind: step.kind.name(),
            status,
            reason,
            seconds: 0.0,
            line: rec.as_ref().map(|r| r.line.clone()).unwrap_or_default(),
            stats: rec.as_ref().map(|r| r.stats.clone()).unwrap_or(Value::Null),
            warnings: Vec::new(),
            error: None,
        };
        let Some(reason) = reason else {
            return base(Status::UpToDate, "up to date".into());
        };
        if self.options.dry_run {
            return base(Status::WouldRun, reason);
        }
        self.observer.started(&step.name, step.kind.name());
        let made = match self.make_folders(step) {
            Ok(made) => made,
            Err(e) => {
                let mut r = base(Status::Failed, reason);
                r.error = Some(e);
                return r;
            }
        };
        for o in &step.outputs {
            self.hashes.forget(o);
        }
        let mut cache_warnings = Vec::new();
        if let Some(c) = self.cache.as_ref().filter(|c| !c.is_down()) {
            match from_cache(c, m, &self.index, step, &key, &self.hashes) {
                Ok(Some((stats, line, reads))) => {
                    let record = record_of(
                        step,
                        &self.hashes,
                        (key, params, inputs),
                        reads,
                        stats.clone(),
                        line.clone(),
                    );
                    let mut r = base(Status::Cached, format!("{reason}; from the cache"));
                    r.seconds = t0.elapsed().as_secs_f64();
                    r.line = line;
                    r.stats = stats;
                    self.keep(step, record, made);
                    return r;
                }
                Ok(None) => {}
                Err(w) => cache_warnings.push(w),
            }
        }
        let mut report = base(Status::Ran, reason);
        let ran = self.run_step(step, (key, params, inputs), &mut cache_warnings);
        // The step's own time, as before: not the state's save below.
        report.seconds = t0.elapsed().as_secs_f64();
        match ran {
            Ok((record, outcome)) => {
                report.line = outcome.line;
                report.stats = outcome.json;
                report.warnings = outcome.warnings;
                self.keep(step, record, made);
            }
            Err(e) => {
                report.status = Status::Failed;
                report.error = Some(e.to_string());
            }
        }
        report.warnings.extend(cache_warnings);
        report
    }

    /// Create the folders of a step's outputs; the ones made, for the state (so --clean can
    /// remove them when empty).
    fn make_folders(&self, step: &Step) -> std::result::Result<Vec<PathBuf>, String> {
        let mut made = Vec::new();
        for o in &step.outputs {
            let mut missing = Vec::new();
            let mut d = crate::io::parent_dir(o).to_path_buf();
            while !d.exists() && d.starts_with(&self.m.out) {
                missing.push(d.clone());
                if !d.pop() {
                    break;
                }
            }
            std::fs::create_dir_all(crate::io::parent_dir(o))
                .map_err(|e| format!("{}: cannot create: {e}", crate::text::shown(o)))?;
            made.extend(missing);
        }
        Ok(made)
    }

    /// Run a step here, and its record (its reads hashed as they are now), uploaded to the
    /// cache if there is one. A panic in a step is a bug in vtex: that step fails (the hook has
    /// printed where), and the rest of the build goes on.
    fn run_step(
        &self,
        step: &Step,
        keyed: Keyed,
        cache_warnings: &mut Vec<String>,
    ) -> Result<(Record, Outcome)> {
        let m = self.m;
        let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            execute(m, &self.index, step)
        }))
        .unwrap_or_else(|_| Err(Error::failure("internal error (a bug: please report it)")))?;
        let reads: BTreeMap<String, String> = outcome
            .reads
            .iter()
            .map(|p| {
                let abs = std::path::absolute(p).unwrap_or_else(|_| p.clone());
                let h = self.hashes.get(&abs).unwrap_or_default();
                (abs.display().to_string(), h)
            })
            .collect();
        let record = record_of(
            step,
            &self.hashes,
            keyed,
            reads,
            outcome.json.clone(),
            outcome.line.clone(),
        );
        if let Some(c) = self.cache.as_ref().filter(|c| !c.is_down()) {
            let files: std::io::Result<Vec<(String, Vec<u8>)>> = step
                .outputs
                .iter()
                .map(|o| Ok((relative(&m.out, o), std::fs::read(o)?)))
                .collect();
            let stored = files
                .map_err(|e| format!("cache upload: {e}"))
                .and_then(|f| c.store(&record.key, &f, cache_meta(m, &record)));
            if let Err(w) = stored {
                cache_warnings.push(w);
            }
        }
        Ok((record, outcome))
    }

    /// Record a built step, and the folders made for it, and save the state.
    fn keep(&self, step: &Step, record: Record, made: Vec<PathBuf>) {
        if let Ok(mut s) = self.sched.lock() {
            s.state.steps.insert(step.name.clone(), record);
            for d in made {
                let d = d.display().to_string();
                if !s.state.dirs.contains(&d) {
                    s.state.dirs.push(d);
                }
            }
            if let Err(e) = s.state.save(&self.m.out, &self.m.path) {
                s.save_error = Some(e.to_string());
            }
        }
    }
}

/// What `--clean` removed, and what it kept with the reason.
#[derive(Debug, Clone, Default)]
pub struct Cleaned {
    pub files: Vec<PathBuf>,
    pub dirs: Vec<PathBuf>,
    pub kept: Vec<(PathBuf, String)>,
}

/// Remove the outputs the state records whose bytes are still the ones it recorded (and
/// temporaries a killed build left beside them), the folders the build created when they are
/// empty, and the state. Nothing else is touched: a file edited since, or one whose folder
/// resolves outside the output folder, is kept and reported.
pub fn clean(manifest_path: &Path, out: Option<&Path>) -> Result<Cleaned> {
    let m = manifest::load(manifest_path, out)?;
    fence_state(&m)?;
    let held = if State::dir(&m.out).is_dir() {
        Some(lock_state(&m, &Quiet)?)
    } else {
        None
    };
    let (state, _) = State::load(&m.out, &m.path);
    let mut cleaned = Cleaned::default();
    let mut folders = std::collections::BTreeSet::new();
    let inside = |p: &Path| p.starts_with(&m.out) && crate::io::check_inside(&m.out, p).is_ok();
    for rec in state.steps.values() {
        for (o, recorded) in &rec.outputs {
            let p = PathBuf::from(o);
            // Only inside the output folder, whatever a state file says.
            if !inside(&p) {
                if std::fs::symlink_metadata(&p).is_ok() {
                    cleaned
                        .kept
                        .push((p, "outside the output folder by its real path".into()));
                }
                continue;
            }
            folders.insert(crate::io::parent_dir(&p).to_path_buf());
            if !std::fs::symlink_metadata(&p).is_ok_and(|md| md.is_file()) {
                continue;
            }
            if hash_file(&p).as_ref() != Some(recorded) {
                cleaned
                    .kept
                    .push((p, "changed since the build wrote it".into()));
                continue;
            }
            if std::fs::remove_file(&p).is_ok() {
                cleaned.files.push(p);
            }
        }
    }
    for s in &m.steps {
        for o in &s.outputs {
            if inside(o) {
                folders.insert(crate::io::parent_dir(o).to_path_buf());
            }
        }
    }
    for f in folders {
        for t in crate::io::stale_temporaries(&f) {
            if std::fs::remove_file(&t).is_ok() {
                cleaned.files.push(t);
            }
        }
    }
    let file = State::file(&m.out, &m.path);
    if std::fs::remove_file(&file).is_ok() {
        cleaned.files.push(file);
    }
    drop(held);
    let lock = State::lock_file(&m.out, &m.path);
    if std::fs::remove_file(&lock).is_ok() {
        cleaned.files.push(lock);
    }
    let dir = State::dir(&m.out);
    if std::fs::remove_dir(&dir).is_ok() {
        cleaned.dirs.push(dir);
    }
    let mut dirs: Vec<PathBuf> = state.dirs.iter().map(PathBuf::from).collect();
    // Deepest first, so nested created folders go too.
    dirs.sort_by_key(|d| std::cmp::Reverse(d.components().count()));
    for d in dirs {
        // `inside` of a name in `d`: `d` itself resolves inside (`remove_dir` of a link fails).
        if d.starts_with(&m.out) && inside(&d.join("x")) && std::fs::remove_dir(&d).is_ok() {
            cleaned.dirs.push(d);
        }
    }
    Ok(cleaned)
}

/// Run one step of a manifest by itself: no build state, no staleness check, its inputs taken
/// as they are (`vtex step`, what the edges of `--emit ninja` run). `depfile`: also write, in
/// Makefile syntax, every file the step read.
pub fn run_step(
    manifest_path: &Path,
    out: Option<&Path>,
    name: &str,
    depfile: Option<&Path>,
) -> Result<Outcome> {
    let m = manifest::load(manifest_path, out)?;
    fence(&m)?;
    let index: BTreeMap<&str, &Step> = m.steps.iter().map(|s| (s.name.as_str(), s)).collect();
    let step = index.get(name).ok_or_else(|| {
        Error::usage(format!(
            "{}: no step {:?} (steps: {})",
            crate::text::shown(manifest_path),
            crate::text::shown_str(name),
            m.steps
                .iter()
                .map(|s| s.name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        ))
    })?;
    if let Some(d) = depfile {
        crate::io::check_output(d, "--depfile", &["d", "dep"], &[manifest_path])?;
    }
    for o in &step.outputs {
        std::fs::create_dir_all(crate::io::parent_dir(o))
            .map_err(|e| Error::input(o, None, format!("cannot create its folder: {e}")))?;
    }
    let outcome = execute(&m, &index, step)?;
    if let Some(d) = depfile {
        crate::io::write_atomic(
            d,
            crate::steps::depfile(&step.outputs[0], &outcome.reads).as_bytes(),
        )?;
    }
    Ok(outcome)
}

/// Text as ninja reads it back, in a build line's paths and in a variable's value alike: `$`,
/// space and `:` escaped (`$$`, `$ `, `$:`), and `|` (which no escape carries in a path) through
/// the file's `pipe` variable. A newline, carriage return or NUL cannot be carried: `Err` names
/// it (a name holding one would write raw lines into `build.ninja`).
fn ninja_text(s: &str) -> std::result::Result<String, String> {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '$' => out.push_str("$$"),
            ' ' => out.push_str("$ "),
            ':' => out.push_str("$:"),
            '|' => out.push_str("${pipe}"),
            '\n' | '\r' | '\0' => {
                return Err(format!(
                    "{:?} holds a {}, which ninja cannot carry",
                    crate::text::shown_str(s),
                    match c {
                        '\n' => "newline",
                        '\r' => "carriage return",
                        _ => "NUL byte",
                    }
                ));
            }
            c => out.push(c),
        }
    }
    Ok(out)
}

/// Whether ninja's depfile reader (`deps = gcc`) reads `c` back from the escaped depfile that
/// `steps::depfile` writes: measured on ninja 1.11 for every printable ASCII character.
fn depfile_char(c: char) -> bool {
    c.is_ascii_alphanumeric() || "+,/_:.~(){}[]@=!-%#$ ".contains(c) || !c.is_ascii()
}

/// The manifest's graph as a `build.ninja` (written beside the manifest): one edge per step
/// running `vtex step MANIFEST NAME`, its inputs (files and other steps' outputs) as the edge's
/// inputs, the files it reads at run time through a depfile, and an edge that writes the
/// file again when the manifest changes. `vtex` is the path of the running binary. Every name
/// is escaped for ninja (`ninja_text`); inside `command` it is also quoted for the shell, and
/// the depfile ninja reads is the bare path (ninja does not run it through a shell).
pub fn emit_ninja(
    manifest_path: &Path,
    out: Option<&Path>,
    vtex: &Path,
) -> Result<(PathBuf, usize)> {
    let m = manifest::load(manifest_path, out)?;
    let index: BTreeMap<&str, &Step> = m.steps.iter().map(|s| (s.name.as_str(), s)).collect();
    let refuse = |why: String| Error::input(&m.path, None, format!("--emit ninja: {why}"));
    let text_of = |s: &str| ninja_text(s).map_err(refuse);
    // A step's inputs and outputs also reach ninja through the depfiles, whose reader carries
    // fewer characters than build lines do.
    let rel = |p: &Path| {
        let r = relative(&m.dir, p);
        if let Some(c) = r.chars().find(|&c| !depfile_char(c)) {
            return Err(refuse(format!(
                "{:?} holds {c:?}, which ninja's depfile reader cannot carry: rename it",
                crate::text::shown_str(&r)
            )));
        }
        text_of(&r)
    };
    let manifest_name = m
        .path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let mut out_flag = match out {
        Some(_) => format!(
            " --out {}",
            text_of(&shell_quote(&m.out.display().to_string()))?
        ),
        None => String::new(),
    };
    // The edges read what this build would: an asset rule lifted here is lifted there.
    if crate::limits::allow_outside() {
        out_flag.push_str(" --allow-outside");
    }
    let mut text = format!(
        "# Written by `vtex build --emit ninja` ({VERSION}); it rewrites itself when the\n\
         # manifest changes. Run `ninja` in this folder.\n\
         ninja_required_version = 1.5\n\
         pipe = |\n\
         vtex = {}\n\
         manifest = {}\n\n\
         rule step\n  command = $vtex -q step $manifest $name{out_flag} --depfile $dep_sh\n  description = vtex $kind $name\n  depfile = $dep\n  deps = gcc\n\n\
         rule emit\n  command = $vtex -q build $manifest{out_flag} --emit ninja\n  description = vtex build --emit ninja\n  generator = 1\n\n\
         build build.ninja: emit {}\n\n",
        text_of(&shell_quote(&vtex.display().to_string()))?,
        text_of(&shell_quote(&manifest_name))?,
        text_of(&manifest_name)?,
    );
    let mut defaults = Vec::new();
    for s in &m.steps {
        let outs = s
            .outputs
            .iter()
            .map(|o| rel(o))
            .collect::<Result<Vec<String>>>()?;
        let ins = s
            .inputs
            .iter()
            .map(|(_, i)| rel(&resolve(&m, &index, i)))
            .collect::<Result<Vec<String>>>()?;
        // Every file a step reads beyond its declared inputs (material libraries, a scene's
        // meshes) reaches ninja through the step's depfile.
        let dep = format!("{}.d", relative(&m.dir, &s.outputs[0]));
        text.push_str(&format!(
            "build {}: step {}\n  name = {}\n  kind = {}\n  dep = {}\n  dep_sh = {}\n\n",
            outs.join(" "),
            ins.join(" "),
            s.name,
            s.kind.name(),
            text_of(&dep)?,
            text_of(&shell_quote(&dep))?,
        ));
        defaults.extend(outs);
    }
    text.push_str(&format!("default {}\n", defaults.join(" ")));
    let file = m.dir.join("build.ninja");
    let mut inputs: Vec<&Path> = vec![&m.path];
    for s in &m.steps {
        inputs.extend(s.outputs.iter().map(|o| o.as_path()));
    }
    crate::io::same_as_input(&file, "build.ninja", &inputs)?;
    crate::io::write_atomic(&file, text.as_bytes())?;
    Ok((file, m.steps.len()))
}

/// A word for the shell (single-quoted when it needs to be).
fn shell_quote(s: &str) -> String {
    if !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "/._-+=,@%".contains(c))
    {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A manifest of one bake step of `d/in.obj`, and that step's key parts as `build` computes
    /// them from the files as they are now.
    fn one_step(d: &Path, resolution: u32) -> (Manifest, Step, Keyed) {
        std::fs::write(
            d.join("m.toml"),
            format!(
                "[bake.b]\ninput = \"in.obj\"\noutput = \"out/b.vtex\"\nresolution = {resolution}\n"
            ),
        )
        .expect("manifest");
        let m = manifest::load(&d.join("m.toml"), None).expect("loads");
        let step = m.steps[0].clone();
        let index: BTreeMap<&str, &Step> = m.steps.iter().map(|s| (s.name.as_str(), s)).collect();
        let params = step.params.canonical();
        let inputs: BTreeMap<String, (String, String)> = step
            .inputs
            .iter()
            .map(|(role, inp)| {
                let p = resolve(&m, &index, inp);
                (
                    role.clone(),
                    (p.display().to_string(), hash_file(&p).unwrap_or_default()),
                )
            })
            .collect();
        let key = key_of(&m, &step, &params, &inputs);
        (m, step, (key, params, inputs))
    }

    #[test]
    fn the_dirty_check_names_what_changed() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        std::fs::write(d.join("in.obj"), "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").expect("obj");
        let (_, step, (key, params, inputs)) = one_step(d, 8);
        let decide_now = |rec: Option<&Record>| {
            let (_, step, (key, params, inputs)) = one_step(d, 8);
            decide(&step, rec, &key, &params, &inputs, &Hashes::default())
        };
        assert_eq!(decide_now(None).as_deref(), Some("never built"));
        // Built: the output exists with the hash recorded, and a file it read.
        std::fs::create_dir_all(d.join("out")).expect("out");
        std::fs::write(&step.outputs[0], b"texel").expect("output");
        std::fs::write(d.join("lib.mtl"), b"newmtl a\n").expect("mtl");
        let reads = BTreeMap::from([(
            d.join("lib.mtl").display().to_string(),
            hash_file(&d.join("lib.mtl")).expect("hash"),
        )]);
        let rec = record_of(
            &step,
            &Hashes::default(),
            (key, params, inputs),
            reads,
            Value::Null,
            String::new(),
        );
        assert_eq!(decide_now(Some(&rec)), None, "just built is up to date");
        // Each change is named.
        let (_, step16, (key16, params16, inputs16)) = one_step(d, 16);
        assert_eq!(
            decide(
                &step16,
                Some(&rec),
                &key16,
                &params16,
                &inputs16,
                &Hashes::default()
            )
            .as_deref(),
            Some("changed parameter resolution")
        );
        std::fs::write(d.join("in.obj"), "v 0 0 0\nv 2 0 0\nv 0 1 0\nf 1 2 3\n").expect("obj");
        let (_, step2, (key2, params2, inputs2)) = one_step(d, 8);
        let why = decide(
            &step2,
            Some(&rec),
            &key2,
            &params2,
            &inputs2,
            &Hashes::default(),
        )
        .expect("stale");
        assert!(why.starts_with("changed input input ("), "{why}");
        let mut old = rec.clone();
        old.version = "vtex 0.0.0 old".into();
        assert!(
            decide_now(Some(&old))
                .expect("stale")
                .starts_with("new vtex version (vtex 0.0.0 old -> ")
        );
        let mut other = rec.clone();
        other.kind = "render".into();
        assert_eq!(
            decide_now(Some(&other)).as_deref(),
            Some("was a render step")
        );
        // The input back as it was: the key matches again; then outputs and reads.
        std::fs::write(d.join("in.obj"), "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").expect("obj");
        assert_eq!(decide_now(Some(&rec)), None);
        std::fs::write(d.join("lib.mtl"), b"newmtl b\n").expect("mtl");
        assert_eq!(
            decide_now(Some(&rec)),
            Some(format!(
                "changed file {} (read last time)",
                d.join("lib.mtl").display()
            ))
        );
        std::fs::write(d.join("lib.mtl"), b"newmtl a\n").expect("mtl");
        std::fs::write(&step.outputs[0], b"edited").expect("output");
        assert_eq!(
            decide_now(Some(&rec)),
            Some(format!(
                "output {} altered since it was built",
                step.outputs[0].display()
            ))
        );
        std::fs::remove_file(&step.outputs[0]).expect("rm");
        assert_eq!(
            decide_now(Some(&rec)),
            Some(format!("missing output {}", step.outputs[0].display()))
        );
    }
}
