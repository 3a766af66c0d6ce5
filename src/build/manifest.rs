//! The build manifest (`formats/build.md`): named steps of each kind, their inputs (files, or
//! `@NAME` for another step's output) and their parameters — the same keys, defaults and checks
//! as the subcommands' flags, because they deserialise into the same structs (`crate::steps`).
//!
//! Everything that can be refused is refused here, before any step runs: unknown kinds and keys
//! (with the line), unknown step references, cycles (printed), outputs outside the output folder
//! or claimed twice, and missing input files.

use crate::error::{Error, Result, toml_error};
use crate::steps::{CompareParams, FilterParams, MapParams, RenderParams, VoxelParams};
use serde::Deserialize;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The step kinds, in the order the manifest's tables are read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Kind {
    Voxelize,
    Filter,
    Bake,
    Map,
    Render,
    Compare,
    Montage,
    Merge,
}

impl Kind {
    pub fn name(self) -> &'static str {
        match self {
            Kind::Voxelize => "voxelize",
            Kind::Filter => "filter",
            Kind::Bake => "bake",
            Kind::Map => "map",
            Kind::Render => "render",
            Kind::Compare => "compare",
            Kind::Montage => "montage",
            Kind::Merge => "merge",
        }
    }

    /// The output's allowed extensions.
    fn extensions(self) -> &'static [&'static str] {
        match self {
            Kind::Voxelize => crate::steps::LEAVES_EXT,
            Kind::Filter | Kind::Bake => crate::steps::TEXEL_EXT,
            Kind::Map => crate::steps::PATCHES_EXT,
            Kind::Render | Kind::Montage | Kind::Merge => crate::steps::IMAGE_EXT,
            Kind::Compare => &["json"],
        }
    }

    /// The keys that name inputs or outputs rather than parameters.
    fn structural_keys(self) -> &'static [&'static str] {
        match self {
            Kind::Voxelize | Kind::Filter | Kind::Bake => &["input", "output"],
            Kind::Map => &["input", "texel", "output"],
            Kind::Render => &["scene", "output"],
            Kind::Compare => &["a", "b", "output", "diff"],
            Kind::Montage | Kind::Merge => &["inputs", "output"],
        }
    }
}

/// Where an input comes from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Input {
    /// A file outside the build (absolute, resolved from the manifest's folder).
    File(PathBuf),
    /// The output of the named step.
    Step(String),
}

/// A step's parameters, typed by kind.
#[derive(Debug, Clone, PartialEq)]
pub enum Params {
    Voxelize(VoxelParams),
    Filter(FilterParams),
    Bake(VoxelParams, FilterParams),
    Map(MapParams),
    /// The scene inline (`None`: the scene is the `scene` input file).
    Render(RenderParams, Option<toml::Table>),
    Compare(CompareParams),
    /// Images side by side, or with `fps` the frames of an animated PNG (`fps` in hundredths
    /// of a frame a second, so the parameters hash as integers).
    Montage(Option<u32>),
    /// Join render bands (`vtex merge`).
    Merge,
}

impl Params {
    /// The canonical form the step's key hashes and `--explain` compares, key by key.
    pub fn canonical(&self) -> serde_json::Value {
        use serde_json::json;
        let v = |x: &dyn erased::Ser| x.to_json();
        match self {
            Params::Voxelize(p) => v(p),
            Params::Filter(p) => v(p),
            Params::Bake(a, b) => {
                let mut m = v(a);
                if let (Some(m), serde_json::Value::Object(f)) = (m.as_object_mut(), v(b)) {
                    m.extend(f);
                }
                m
            }
            Params::Map(p) => v(p),
            Params::Render(p, scene) => {
                let mut m = v(p);
                if let (Some(m), Some(t)) = (m.as_object_mut(), scene) {
                    m.insert(
                        "scene".into(),
                        serde_json::to_value(t).unwrap_or(serde_json::Value::Null),
                    );
                }
                m
            }
            Params::Compare(p) => v(p),
            Params::Montage(None) | Params::Merge => json!({}),
            Params::Montage(Some(fps)) => json!({ "fps_hundredths": fps }),
        }
    }
}

mod erased {
    /// Serialise any parameter struct to JSON (keys in declaration order, as serde writes them).
    pub trait Ser {
        fn to_json(&self) -> serde_json::Value;
    }
    impl<T: serde::Serialize> Ser for T {
        fn to_json(&self) -> serde_json::Value {
            serde_json::to_value(self).unwrap_or(serde_json::Value::Null)
        }
    }
}

/// One declared step.
#[derive(Debug, Clone)]
pub struct Step {
    pub name: String,
    pub kind: Kind,
    /// Named inputs in a fixed order (`input`, `texel`, `scene`, `a`, `b`, `inputs.0`, ...; a
    /// render's scene references as `scene @NAME`).
    pub inputs: Vec<(String, Input)>,
    /// The main output, then any others (compare's `diff`), absolute, inside the output folder.
    pub outputs: Vec<PathBuf>,
    pub params: Params,
    /// The manifest line of the step's table header.
    pub line: usize,
}

impl Step {
    /// The steps this one needs, by name, in input order, each once.
    pub fn dependencies(&self) -> Vec<String> {
        let mut seen = BTreeSet::new();
        let mut out = Vec::new();
        let named = self.inputs.iter().filter_map(|(_, i)| match i {
            Input::Step(s) => Some(s.clone()),
            Input::File(_) => None,
        });
        for n in named {
            if seen.insert(n.clone()) {
                out.push(n);
            }
        }
        out
    }
}

/// A manifest read and checked.
#[derive(Debug, Clone)]
pub struct Manifest {
    pub path: PathBuf,
    /// The manifest's folder, absolute: relative inputs resolve from it.
    pub dir: PathBuf,
    /// Where outputs and the build state go, absolute.
    pub out: PathBuf,
    /// Steps in topological order (every step after the steps it needs).
    pub steps: Vec<Step>,
    /// The shared cache the manifest names (`cache = "http://..."`), if any.
    pub cache: Option<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawManifest {
    /// A shared build cache (`vtex build --cache` and `VTEX_CACHE` take precedence).
    #[serde(default)]
    cache: Option<String>,
    #[serde(default)]
    voxelize: BTreeMap<String, toml::Table>,
    #[serde(default)]
    filter: BTreeMap<String, toml::Table>,
    #[serde(default)]
    bake: BTreeMap<String, toml::Table>,
    #[serde(default)]
    map: BTreeMap<String, toml::Table>,
    #[serde(default)]
    render: BTreeMap<String, toml::Table>,
    #[serde(default)]
    compare: BTreeMap<String, toml::Table>,
    #[serde(default)]
    montage: BTreeMap<String, toml::Table>,
    #[serde(default)]
    merge: BTreeMap<String, toml::Table>,
}

const FILTER_KEYS: &[&str] = &[
    "rule",
    "tolerance",
    "kd",
    "ks",
    "shininess",
    "calibrate",
    "calibrate_chains",
];

/// The line of `key` inside the table `[kind.name]` (the header's line when not found).
fn line_of(text: &str, kind: &str, name: &str, key: Option<&str>) -> usize {
    let lines: Vec<&str> = text.lines().collect();
    let Some(h) =
        crate::error::toml_table_line(text, &format!("{kind}.{name}"), None).map(|line| line - 1)
    else {
        return 1;
    };
    if let Some(key) = key {
        for (i, l) in lines.iter().enumerate().skip(h + 1) {
            let t = l.trim_start();
            if t.starts_with('[') && !t.starts_with(&format!("[{kind}.{name}.")) {
                break;
            }
            if let Some(rest) = t.strip_prefix(key)
                && rest.trim_start().starts_with('=')
            {
                return i + 1;
            }
        }
    }
    h + 1
}

/// Read and check a manifest. `out`: the output folder (default: the manifest's folder).
pub fn load(path: &Path, out: Option<&Path>) -> Result<Manifest> {
    let text = crate::io::read_input_text(path)?;
    let dir = crate::io::parent_dir(path)
        .canonicalize()
        .map_err(|e| Error::input(path, None, format!("its folder: {e}")))?;
    // The output folder need not exist yet (`vtex build` makes it when it runs a step).
    let out = match out {
        Some(o) => o
            .canonicalize()
            .or_else(|_| std::path::absolute(o))
            .map_err(|e| Error::input(o, None, format!("output folder: {e}")))?,
        None => dir.clone(),
    };
    parse(&text, path, &dir, &out)
}

/// Check a manifest's text (`path` names it in messages; relative inputs resolve from `dir`,
/// outputs go under `out`, both absolute). Reads no file but the scene files render steps name.
pub fn parse(text: &str, path: &Path, dir: &Path, out: &Path) -> Result<Manifest> {
    let raw: RawManifest = toml::from_str(text).map_err(|e| toml_error(path, text, &e))?;
    let (dir, out) = (dir.to_path_buf(), out.to_path_buf());
    let tables = [
        (Kind::Voxelize, raw.voxelize),
        (Kind::Filter, raw.filter),
        (Kind::Bake, raw.bake),
        (Kind::Map, raw.map),
        (Kind::Render, raw.render),
        (Kind::Compare, raw.compare),
        (Kind::Montage, raw.montage),
        (Kind::Merge, raw.merge),
    ];
    let mut steps: Vec<Step> = Vec::new();
    let mut names: BTreeMap<String, Kind> = BTreeMap::new();
    for (declared_kind, table) in tables {
        // A render with `frames` or `tiles` becomes one step per frame and band, and a merge
        // step per frame joining its bands: each a step of its own (cached, re-run alone).
        let mut entries: Vec<(String, String, Kind, toml::Table)> = Vec::new();
        for (name, t) in table {
            if declared_kind == Kind::Render {
                let at = |key: Option<&str>, why: String| {
                    Error::input(
                        path,
                        Some(&line_of(text, "render", &name, key).to_string()),
                        format!("step {:?}: {why}", crate::text::shown_str(&name)),
                    )
                };
                for (sub, kind, t) in expand_render(&name, t, &at)? {
                    entries.push((name.clone(), sub, kind, t));
                }
            } else if declared_kind == Kind::Map && t.contains_key("frames") {
                let at = |key: Option<&str>, why: String| {
                    Error::input(
                        path,
                        Some(&line_of(text, "map", &name, key).to_string()),
                        format!("step {:?}: {why}", crate::text::shown_str(&name)),
                    )
                };
                for (sub, t) in expand_map(&name, t, &at)? {
                    entries.push((name.clone(), sub, Kind::Map, t));
                }
            } else {
                entries.push((name.clone(), name, declared_kind, t));
            }
        }
        for (declared, name, kind, t) in entries {
            let line = line_of(text, declared_kind.name(), &declared, None);
            let at = |key: Option<&str>, why: String| {
                Error::input(
                    path,
                    Some(&line_of(text, declared_kind.name(), &declared, key).to_string()),
                    format!("step {:?}: {why}", crate::text::shown_str(&name)),
                )
            };
            if name.is_empty()
                || !name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
            {
                return Err(at(
                    None,
                    "a step name is letters, digits, `_` and `-`".into(),
                ));
            }
            if let Some(k) = names.insert(name.clone(), kind) {
                return Err(at(None, format!("the name is already a {} step", k.name())));
            }
            steps.push(parse_step(&dir, &out, kind, &name, t, line, &at)?);
        }
    }

    check_references(path, &steps, &names)?;
    let steps = topological(path, steps)?;
    Ok(Manifest {
        path: path.to_path_buf(),
        dir,
        out,
        steps,
        cache: raw.cache,
    })
}

/// Every reference names a step (not its own); every output has one step; file inputs exist and
/// are no step's output (those are written `@NAME`).
fn check_references(path: &Path, steps: &[Step], names: &BTreeMap<String, Kind>) -> Result<()> {
    let mut owners: BTreeMap<PathBuf, String> = BTreeMap::new();
    for s in steps {
        let at = |why: String| {
            Error::input(
                path,
                Some(&s.line.to_string()),
                format!("step {:?}: {why}", s.name),
            )
        };
        for d in s.dependencies() {
            if !names.contains_key(&d) {
                return Err(at(format!(
                    "@{} names no step in this manifest",
                    crate::text::shown_str(&d)
                )));
            }
            if d == s.name {
                return Err(at("a step cannot use its own output".into()));
            }
        }
        for o in &s.outputs {
            if let Some(other) = owners.insert(o.clone(), s.name.clone()) {
                return Err(at(format!(
                    "output {} is also step {other:?}'s",
                    crate::text::shown(o)
                )));
            }
        }
        for (role, i) in &s.inputs {
            if let Input::File(f) = i
                && !f.is_file()
            {
                return Err(at(format!(
                    "{role} {}: no such file",
                    crate::text::shown(f)
                )));
            }
        }
    }
    for s in steps {
        for (role, i) in &s.inputs {
            if let Input::File(f) = i
                && let Some(owner) = owners.get(f)
            {
                return Err(Error::input(
                    path,
                    Some(&s.line.to_string()),
                    format!(
                        "step {:?}: {role} is step {owner:?}'s output: write it as \"@{owner}\"",
                        s.name
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// The longest file name and relative output path accepted (Linux's `NAME_MAX`, and well
/// under its `PATH_MAX` of 4096 once the output folder is joined).
const MAX_NAME_BYTES: usize = 255;
const MAX_PATH_BYTES: usize = 3072;

/// Where an error of one step's table points: its key (its line), or the table.
type At<'a> = &'a dyn Fn(Option<&str>, String) -> Error;

/// One step's table into a `Step`: its structural keys (inputs and outputs), then its
/// parameters, refused when unknown and checked as the step would check them.
fn parse_step(
    dir: &Path,
    out: &Path,
    kind: Kind,
    name: &str,
    mut t: toml::Table,
    line: usize,
    at: At,
) -> Result<Step> {
    let mut structural = BTreeMap::new();
    for key in kind.structural_keys() {
        if let Some(v) = t.remove(*key) {
            structural.insert(*key, v);
        }
    }
    let required = |key: &str| required(&structural, kind, key, at);
    let (inputs, scene_table) = step_inputs(dir, kind, &structural, at)?;
    let mut outputs = vec![output_path(
        out,
        "output",
        required("output")?,
        kind.extensions(),
        at,
    )?];
    if let Some(d) = structural.get("diff") {
        outputs.push(output_path(out, "diff", d, crate::steps::IMAGE_EXT, at)?);
    }
    let params = step_params(kind, t, scene_table, at)?;
    // The parameters' own checks, as the step makes them before its work: a bad value is
    // refused now, not when its step runs.
    let checked = match &params {
        Params::Voxelize(v) => v.options().map(drop),
        Params::Filter(f) => f.options().map(drop),
        Params::Bake(v, f) => v.options().and_then(|_| f.options()).map(drop),
        Params::Map(p) => p.options().and_then(|_| {
            // A pose of a file base is checked against the file's clips now (a clip it does
            // not have, a time past the end of one that does not loop).
            match (p.pose()?, inputs.iter().find(|(k, _)| k == "input")) {
                (Some(pose), Some((_, Input::File(base)))) => crate::mesh::check_pose(base, &pose),
                _ => Ok(()),
            }
        }),
        Params::Render(..) | Params::Compare(_) | Params::Montage(_) | Params::Merge => Ok(()),
    };
    checked.map_err(|e| at(None, e.to_string()))?;
    Ok(Step {
        name: name.to_string(),
        kind,
        inputs,
        outputs,
        params,
        line,
    })
}

/// A structural key a step of `kind` must have.
fn required<'v>(
    structural: &'v BTreeMap<&str, toml::Value>,
    kind: Kind,
    key: &str,
    at: At,
) -> Result<&'v toml::Value> {
    structural
        .get(key)
        .ok_or_else(|| at(None, format!("a {} step needs `{key}`", kind.name())))
}

/// A step's named inputs, and a render's inline scene table.
type StepInputs = (Vec<(String, Input)>, Option<toml::Table>);

/// A step's inputs in their fixed order, and a render's inline scene table.
fn step_inputs(
    dir: &Path,
    kind: Kind,
    structural: &BTreeMap<&str, toml::Value>,
    at: At,
) -> Result<StepInputs> {
    let required = |key: &str| required(structural, kind, key, at);
    let input = |key: &str, v: &toml::Value| -> Result<Input> {
        let s = v
            .as_str()
            .ok_or_else(|| at(Some(key), format!("`{key}` must be a path string")))?;
        Ok(match s.strip_prefix('@') {
            Some(n) => Input::Step(n.to_string()),
            None => Input::File(dir.join(s)),
        })
    };
    let mut inputs = Vec::new();
    let mut scene_table = None;
    match kind {
        Kind::Voxelize | Kind::Filter | Kind::Bake => {
            inputs.push(("input".to_string(), input("input", required("input")?)?));
        }
        Kind::Map => {
            inputs.push(("input".to_string(), input("input", required("input")?)?));
            inputs.push(("texel".to_string(), input("texel", required("texel")?)?));
        }
        Kind::Render => {
            let refs = match required("scene")? {
                toml::Value::Table(table) => {
                    scene_table = Some(table.clone());
                    crate::load::step_references(table)
                }
                v => {
                    let scene = input("scene", v)?;
                    // A scene file may name step outputs too: read it for its references (a
                    // file that does not parse is reported when the step runs).
                    let refs = match &scene {
                        Input::File(f) => std::fs::read_to_string(f)
                            .ok()
                            .and_then(|text| text.parse::<toml::Table>().ok())
                            .map(|t| crate::load::step_references(&t))
                            .unwrap_or_default(),
                        Input::Step(_) => Vec::new(),
                    };
                    inputs.push(("scene".to_string(), scene));
                    refs
                }
            };
            for r in refs {
                inputs.push((format!("scene @{r}"), Input::Step(r)));
            }
        }
        Kind::Compare => {
            inputs.push(("a".to_string(), input("a", required("a")?)?));
            inputs.push(("b".to_string(), input("b", required("b")?)?));
        }
        Kind::Montage | Kind::Merge => {
            let list = required("inputs")?
                .as_array()
                .filter(|a| !a.is_empty())
                .ok_or_else(|| at(Some("inputs"), "`inputs` must be a list of images".into()))?;
            for (k, v) in list.iter().enumerate() {
                inputs.push((format!("inputs.{k}"), input("inputs", v)?));
            }
        }
    }
    Ok((inputs, scene_table))
}

/// An output path of a step, inside the output folder `out`: relative, without `..`, within
/// the file system's lengths, with one of `extensions`.
fn output_path(
    out: &Path,
    key: &str,
    v: &toml::Value,
    extensions: &[&str],
    at: At,
) -> Result<PathBuf> {
    let s = v
        .as_str()
        .ok_or_else(|| at(Some(key), format!("`{key}` must be a path string")))?;
    // What the file system cannot name is refused here, not when the step writes.
    if s.contains('\0') {
        return Err(at(Some(key), format!("`{key}` holds a NUL byte")));
    }
    if s.len() > MAX_PATH_BYTES
        || Path::new(s)
            .components()
            .any(|c| c.as_os_str().len() > MAX_NAME_BYTES)
    {
        return Err(at(
            Some(key),
            format!(
                "`{key}` is longer than a file system takes ({MAX_NAME_BYTES} bytes a name, {MAX_PATH_BYTES} in all)"
            ),
        ));
    }
    let rel = Path::new(s);
    let inside = !s.is_empty()
        && rel.components().all(|c| {
            matches!(
                c,
                std::path::Component::Normal(_) | std::path::Component::CurDir
            )
        });
    if !inside {
        return Err(at(
            Some(key),
            format!(
                "{key} {:?} must be a relative path inside the output folder (no `..`, not absolute)",
                crate::text::shown_str(s)
            ),
        ));
    }
    let ext = rel
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    if !extensions.contains(&ext.as_str()) {
        return Err(at(
            Some(key),
            format!(
                "{key} {:?} must end in .{}",
                crate::text::shown_str(s),
                extensions.join(" or .")
            ),
        ));
    }
    Ok(out.join(rel))
}

/// A step's parameters (what is left of its table once the structural keys are taken), refused
/// when unknown with the line of the key at fault.
fn step_params(
    kind: Kind,
    mut t: toml::Table,
    scene_table: Option<toml::Table>,
    at: At,
) -> Result<Params> {
    // The rest are parameters, refused when unknown.
    let params_of = |table: toml::Table| -> Result<toml::Value> { Ok(toml::Value::Table(table)) };
    // The key a parameter error is about: named by serde for an unknown field, else the first
    // key whose value alone fails the same way (so the message gets that key's line).
    let all_keys: Vec<String> = t.keys().cloned().collect();
    let culprit = |msg: &str, probe: &dyn Fn(&str) -> Option<String>| -> Option<String> {
        if msg.starts_with("unknown field") {
            return msg.split('`').nth(1).map(str::to_string);
        }
        all_keys
            .iter()
            .find(|k| probe(k).as_deref() == Some(msg))
            .cloned()
    };
    let original = t.clone();
    let bad = |msg: String, probe: &dyn Fn(&str) -> Option<String>| {
        let key = culprit(&msg, probe);
        at(key.as_deref(), msg)
    };
    // Deserialise `T` from the original table's key `k` alone (the error message, if any).
    fn alone<T: serde::de::DeserializeOwned>(
        t: &toml::Table,
        k: &str,
        keep: &[&str],
    ) -> Option<String> {
        let mut one = toml::Table::new();
        for key in std::iter::once(k).chain(keep.iter().copied()) {
            if let Some(v) = t.get(key) {
                one.insert(key.to_string(), v.clone());
            }
        }
        T::deserialize(toml::Value::Table(one))
            .err()
            .map(|e| e.message().trim().to_string())
    }
    let bad_key = |e: toml::de::Error| {
        let msg = e.message().trim().to_string();
        let probe = |k: &str| -> Option<String> {
            match kind {
                Kind::Voxelize => alone::<VoxelParams>(&original, k, &[]),
                Kind::Filter => alone::<FilterParams>(&original, k, &[]),
                Kind::Bake if FILTER_KEYS.contains(&k) => alone::<FilterParams>(&original, k, &[]),
                Kind::Bake => alone::<VoxelParams>(&original, k, &[]),
                Kind::Map => alone::<MapParams>(&original, k, &["height"]),
                Kind::Render => alone::<RenderParams>(&original, k, &[]),
                Kind::Compare => alone::<CompareParams>(&original, k, &[]),
                Kind::Montage | Kind::Merge => None,
            }
        };
        bad(msg, &probe)
    };
    Ok(match kind {
        Kind::Voxelize => {
            Params::Voxelize(VoxelParams::deserialize(params_of(t)?).map_err(bad_key)?)
        }
        Kind::Filter => Params::Filter(FilterParams::deserialize(params_of(t)?).map_err(bad_key)?),
        Kind::Bake => {
            let mut f = toml::Table::new();
            for k in FILTER_KEYS {
                if let Some(v) = t.remove(*k) {
                    f.insert(k.to_string(), v);
                }
            }
            Params::Bake(
                VoxelParams::deserialize(params_of(t)?).map_err(bad_key)?,
                FilterParams::deserialize(params_of(f)?).map_err(bad_key)?,
            )
        }
        Kind::Map => Params::Map(MapParams::deserialize(params_of(t)?).map_err(bad_key)?),
        Kind::Render => {
            if let Some(table) = &scene_table {
                crate::load::check_table(table).map_err(|why| at(Some("scene"), why))?;
            }
            Params::Render(
                RenderParams::deserialize(params_of(t)?).map_err(bad_key)?,
                scene_table,
            )
        }
        Kind::Compare => {
            Params::Compare(CompareParams::deserialize(params_of(t)?).map_err(bad_key)?)
        }
        Kind::Montage | Kind::Merge => {
            let fps = image_list_params(kind, &t, at)?;
            if kind == Kind::Merge {
                Params::Merge
            } else {
                Params::Montage(fps)
            }
        }
    })
}

/// A montage's or merge's parameters: none but a montage's `fps` (in hundredths, so that it
/// hashes as an integer).
fn image_list_params(kind: Kind, t: &toml::Table, at: At) -> Result<Option<u32>> {
    let mut fps = None;
    for (k, v) in t.iter() {
        let rate = v.as_float().or_else(|| v.as_integer().map(|i| i as f64));
        match (kind, k.as_str(), rate) {
            (Kind::Montage, "fps", Some(r)) if (0.01..=600.0).contains(&r) => {
                fps = Some((r * 100.0).round() as u32);
            }
            (Kind::Montage, "fps", _) => {
                return Err(at(
                    Some(k),
                    format!("fps = {v}: expected frames a second from 0.01 to 600"),
                ));
            }
            _ => {
                let expected = if kind == Kind::Montage {
                    "`inputs`, `output` or `fps`"
                } else {
                    "`inputs` or `output`"
                };
                return Err(at(
                    Some(k),
                    format!("unknown field `{k}`, expected {expected}"),
                ));
            }
        }
    }
    Ok(fps)
}

/// The most steps one render table may expand into (frames x bands).
pub const MAX_EXPANDED_STEPS: u64 = 100_000;

/// A render table as the steps it stands for: itself, or with `frames = "A..B"` one step per
/// frame `NAME-F` (its output the `#` pattern numbered), and with `tiles = N` one step per band
/// `NAME-tileK` (or `NAME-F-tileK`; output `STEM.tileKofN.exr`) and a merge step `NAME` (or
/// `NAME-F`) writing the declared output.
fn expand_render(
    name: &str,
    mut t: toml::Table,
    at: &dyn Fn(Option<&str>, String) -> Error,
) -> Result<Vec<(String, Kind, toml::Table)>> {
    let frames = match t.remove("frames") {
        None => None,
        Some(v) => {
            let text = v
                .as_str()
                .ok_or_else(|| at(Some("frames"), "`frames` must be a string \"A..B\"".into()))?;
            Some(
                text.parse::<crate::steps::FrameRange>()
                    .map_err(|e| at(Some("frames"), format!("frames {e}")))?,
            )
        }
    };
    let tiles = match t.remove("tiles") {
        None => None,
        Some(v) => match v.as_integer() {
            Some(n) if (1..=4096).contains(&n) => Some(n as u32),
            _ => {
                return Err(at(
                    Some("tiles"),
                    "`tiles` must be a band count, 1 to 4096".into(),
                ));
            }
        },
    };
    if frames.is_none() && tiles.is_none() {
        return Ok(vec![(name.to_string(), Kind::Render, t)]);
    }
    if t.contains_key("tile") || (frames.is_some() && t.contains_key("frame")) {
        return Err(at(
            None,
            "give `frames`/`tiles` or `frame`/`tile`, not both".into(),
        ));
    }
    let output = t
        .get("output")
        .and_then(|v| v.as_str())
        .ok_or_else(|| at(None, "a render step needs `output`".into()))?
        .to_string();
    let count = frames.map_or(1, |r| (r.last - r.first + 1) as u64) * tiles.unwrap_or(1) as u64;
    if count > MAX_EXPANDED_STEPS {
        return Err(at(
            None,
            format!("{count} steps from frames x tiles, more than {MAX_EXPANDED_STEPS}"),
        ));
    }
    let list: Vec<(Option<i64>, String, String)> = match frames {
        None => vec![(None, name.to_string(), output.clone())],
        Some(r) => (r.first..=r.last)
            .map(|f| {
                let out = crate::steps::frame_path(Path::new(&output), f)
                    .ok_or_else(|| {
                        at(
                            Some("output"),
                            "with `frames`, the output needs a run of # for the frame number (out.####.exr)".into(),
                        )
                    })?
                    .display()
                    .to_string();
                Ok((Some(f), format!("{name}-{f}"), out))
            })
            .collect::<Result<_>>()?,
    };
    let mut steps = Vec::new();
    for (frame, step, out) in list {
        let mut one = t.clone();
        if let Some(f) = frame {
            one.insert("frame".into(), toml::Value::Integer(f));
        }
        match tiles {
            None => {
                one.insert("output".into(), toml::Value::String(out));
                steps.push((step, Kind::Render, one));
            }
            Some(n) => {
                let stem = Path::new(&out).with_extension("");
                let mut parts = Vec::new();
                for k in 1..=n {
                    let mut band = one.clone();
                    band.insert("tile".into(), toml::Value::String(format!("{k}/{n}")));
                    let part = format!("{}.tile{k}of{n}.exr", stem.display());
                    band.insert("output".into(), toml::Value::String(part));
                    let band_name = format!("{step}-tile{k}");
                    parts.push(toml::Value::String(format!("@{band_name}")));
                    steps.push((band_name, Kind::Render, band));
                }
                let mut merge = toml::Table::new();
                merge.insert("inputs".into(), toml::Value::Array(parts));
                merge.insert("output".into(), toml::Value::String(out));
                steps.push((step, Kind::Merge, merge));
            }
        }
    }
    Ok(steps)
}

/// A map table with `frames = "A..B"` (and `fps`, default 24) as one map step per frame,
/// `NAME-F`, posing the base at `time = (F - 1) / fps` of its `animation`, its output the `#`
/// pattern numbered.
fn expand_map(
    name: &str,
    mut t: toml::Table,
    at: &dyn Fn(Option<&str>, String) -> Error,
) -> Result<Vec<(String, toml::Table)>> {
    let range = t
        .remove("frames")
        .and_then(|v| v.as_str().map(str::to_string))
        .ok_or_else(|| at(Some("frames"), "`frames` must be a string \"A..B\"".into()))?
        .parse::<crate::steps::FrameRange>()
        .map_err(|e| at(Some("frames"), format!("frames {e}")))?;
    let fps = match t.remove("fps") {
        None => 24.0,
        Some(v) => match v.as_float().or_else(|| v.as_integer().map(|i| i as f64)) {
            Some(f) if f.is_finite() && f > 0.0 => f,
            _ => {
                return Err(at(
                    Some("fps"),
                    format!("fps = {v}: expected frames a second above 0"),
                ));
            }
        },
    };
    if !t.contains_key("animation") {
        return Err(at(
            Some("frames"),
            "`frames` poses the base per frame: name its clip with `animation`".into(),
        ));
    }
    if t.contains_key("time") {
        return Err(at(Some("time"), "give `frames` or `time`, not both".into()));
    }
    if range.first < 1 {
        return Err(at(
            Some("frames"),
            "frames count from 1 (frame 1 is time 0)".into(),
        ));
    }
    let count = (range.last - range.first + 1) as u64;
    if count > MAX_EXPANDED_STEPS {
        return Err(at(
            None,
            format!("{count} steps from frames, more than {MAX_EXPANDED_STEPS}"),
        ));
    }
    let output = t
        .get("output")
        .and_then(|v| v.as_str())
        .ok_or_else(|| at(None, "a map step needs `output`".into()))?
        .to_string();
    (range.first..=range.last)
        .map(|f| {
            let out = crate::steps::frame_path(Path::new(&output), f).ok_or_else(|| {
                at(
                    Some("output"),
                    "with `frames`, the output needs a run of # for the frame number (out.####.vpatch)".into(),
                )
            })?;
            let mut one = t.clone();
            one.insert("output".into(), toml::Value::String(out.display().to_string()));
            one.insert("time".into(), toml::Value::Float((f - 1) as f64 / fps));
            Ok((format!("{name}-{f}"), one))
        })
        .collect()
}

/// The steps ordered so that each comes after the steps it needs (ties by manifest order), or
/// the cycle, printed as `a -> b -> a`.
fn topological(path: &Path, steps: Vec<Step>) -> Result<Vec<Step>> {
    let index: BTreeMap<String, usize> = steps
        .iter()
        .enumerate()
        .map(|(i, s)| (s.name.clone(), i))
        .collect();
    let deps: Vec<Vec<usize>> = steps
        .iter()
        .map(|s| s.dependencies().iter().map(|d| index[d]).collect())
        .collect();
    // 0 unvisited, 1 on the current path, 2 done.
    let mut mark = vec![0u8; steps.len()];
    let mut order = Vec::with_capacity(steps.len());
    for start in 0..steps.len() {
        if mark[start] != 0 {
            continue;
        }
        let mut stack: Vec<(usize, usize)> = vec![(start, 0)];
        mark[start] = 1;
        while let Some(top) = stack.last_mut() {
            let node = top.0;
            if top.1 < deps[node].len() {
                let d = deps[node][top.1];
                top.1 += 1;
                match mark[d] {
                    0 => {
                        mark[d] = 1;
                        stack.push((d, 0));
                    }
                    1 => {
                        let from = stack.iter().position(|&(n, _)| n == d).unwrap_or(0);
                        let mut cycle: Vec<&str> = stack[from..]
                            .iter()
                            .map(|&(n, _)| steps[n].name.as_str())
                            .collect();
                        cycle.push(steps[d].name.as_str());
                        return Err(Error::input(
                            path,
                            Some(&steps[d].line.to_string()),
                            format!("the steps form a cycle: {}", cycle.join(" -> ")),
                        ));
                    }
                    _ => {}
                }
            } else {
                mark[node] = 2;
                order.push(node);
                stack.pop();
            }
        }
    }
    let mut slots: Vec<Option<Step>> = steps.into_iter().map(Some).collect();
    Ok(order.into_iter().filter_map(|i| slots[i].take()).collect())
}
