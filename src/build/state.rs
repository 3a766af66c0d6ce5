//! The build state: one versioned JSON file per manifest, `.vtex-build/<manifest>.json` in the
//! output folder (so several manifests can share a folder),
//! with what each step was last built from (its key, vtex version, canonical parameters, the
//! content hashes of its inputs and of every file it read) and what it wrote (output hashes).
//! A state of another format, or one that does not parse, is discarded with a notice and the
//! build starts over: it is never trusted. It is rewritten atomically after every step, so a
//! killed build loses at most the steps that were running.

use crate::error::Result;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The state file's format name; any other is discarded.
pub const FORMAT: &str = "vtex-build-state/1";
pub const DIR: &str = ".vtex-build";

/// What one step was last built from and what it wrote. Paths are absolute; hashes are BLAKE3
/// in hex.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Record {
    pub kind: String,
    pub key: String,
    pub version: String,
    pub params: serde_json::Value,
    /// Input role -> (path, hash).
    pub inputs: BTreeMap<String, (String, String)>,
    /// Every file the step read (meshes' material libraries, a scene's files) -> hash.
    pub reads: BTreeMap<String, String>,
    /// Output path -> hash.
    pub outputs: BTreeMap<String, String>,
    /// The step's statistics and summary line from the run that built it.
    pub stats: serde_json::Value,
    pub line: String,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct State {
    pub format: String,
    pub steps: BTreeMap<String, Record>,
    /// Folders the build created for outputs (removed by `--clean` when empty).
    pub dirs: Vec<String>,
}

impl State {
    pub fn dir(out: &Path) -> PathBuf {
        out.join(DIR)
    }

    /// The state file of the manifest `manifest` in `out`.
    pub fn file(out: &Path, manifest: &Path) -> PathBuf {
        let name = manifest
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "vtex.toml".into());
        Self::dir(out).join(format!("{name}.json"))
    }

    /// The lock file a build of `manifest` holds while it runs (beside its state).
    pub fn lock_file(out: &Path, manifest: &Path) -> PathBuf {
        let mut name = Self::file(out, manifest).into_os_string();
        name.push(".lock");
        PathBuf::from(name)
    }

    /// The state of `manifest` in `out`, or an empty one with the notice why the old one was
    /// discarded.
    pub fn load(out: &Path, manifest: &Path) -> (State, Option<String>) {
        let path = Self::file(out, manifest);
        let empty = State {
            format: FORMAT.into(),
            ..Default::default()
        };
        let Ok(bytes) = std::fs::read(&path) else {
            return (empty, None);
        };
        match serde_json::from_slice::<State>(&bytes) {
            Ok(s) if s.format == FORMAT => (s, None),
            Ok(s) => (
                empty,
                Some(format!(
                    "{}: build state of format {:?} is not {FORMAT:?}: discarded, everything rebuilds",
                    crate::text::shown(&path),
                    crate::text::shown_str(&s.format)
                )),
            ),
            Err(e) => (
                empty,
                Some(format!(
                    "{}: damaged build state ({e}): discarded, everything rebuilds",
                    crate::text::shown(&path)
                )),
            ),
        }
    }

    /// Write the state atomically.
    pub fn save(&self, out: &Path, manifest: &Path) -> Result<()> {
        let dir = Self::dir(out);
        std::fs::create_dir_all(&dir).map_err(|e| {
            crate::Error::failure(format!("{}: cannot create: {e}", crate::text::shown(&dir)))
        })?;
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| crate::Error::failure(format!("build state: {e}")))?;
        crate::io::write_atomic(&Self::file(out, manifest), text.as_bytes())
    }
}
