//! The file-system rules every step follows, in one place: what may be read (regular files only,
//! under a size limit, so `/dev/zero` or a named pipe is refused instead of read forever), what
//! may be written (an output is checked — extension, folder, not a folder itself, not one of the
//! step's inputs — before any work starts), and how (atomically: an exclusively created temporary
//! with a random name beside the target, then a rename, so a reader never sees half a file and a
//! planted symlink is never followed).
//!
//! Temporaries are named `.vtex-tmp-<name>-<random>`; `stale_temporaries` finds those a killed
//! run left, so `vtex build --clean` can remove them.

use crate::error::{Error, Result};
use crate::text::{shown, shown_str};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The largest file vtex reads (4 GiB): a bigger one is refused before it is read.
pub const MAX_INPUT_BYTES: u64 = 4 << 30;

/// The prefix of every temporary file vtex creates.
pub const TEMP_PREFIX: &str = ".vtex-tmp-";

/// Metadata of an input that must be a regular file of at most `MAX_INPUT_BYTES`.
fn check_regular(path: &Path) -> Result<u64> {
    let meta = std::fs::metadata(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => Error::input(path, None, "no such file"),
        _ => Error::input(path, None, format!("cannot read: {e}")),
    })?;
    if meta.is_dir() {
        return Err(Error::input(path, None, "is a folder, expected a file"));
    }
    if !meta.is_file() {
        return Err(Error::input(
            path,
            None,
            "not a regular file (a device, pipe or socket): refused",
        ));
    }
    if meta.len() > MAX_INPUT_BYTES {
        return Err(Error::input(
            path,
            None,
            format!(
                "{} bytes: larger than the {} bytes vtex reads",
                meta.len(),
                MAX_INPUT_BYTES
            ),
        ));
    }
    Ok(meta.len())
}

/// Read a whole input file: a regular file of at most `MAX_INPUT_BYTES`, as an input error
/// naming it when it is not one or cannot be read.
pub fn read_input(path: &Path) -> Result<Vec<u8>> {
    use std::io::Read;
    let len = check_regular(path)?;
    let file = std::fs::File::open(path).map_err(|e| Error::input(path, None, e))?;
    // The file may grow between the check and the read: never read past the checked size + 1.
    let mut bytes = Vec::with_capacity(len as usize);
    file.take(len + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| Error::input(path, None, format!("cannot read: {e}")))?;
    if bytes.len() as u64 != len {
        return Err(Error::input(path, None, "changed while it was read"));
    }
    Ok(bytes)
}

/// Read an input text file (UTF-8).
pub fn read_input_text(path: &Path) -> Result<String> {
    String::from_utf8(read_input(path)?).map_err(|e| {
        Error::input(
            path,
            None,
            format!("not UTF-8 text (byte {})", e.utf8_error().valid_up_to()),
        )
    })
}

/// The identity of an existing file: its canonical path (symlinks resolved) and, on Unix, its
/// device and inode (hard links).
fn identity(path: &Path) -> Option<(PathBuf, Option<(u64, u64)>)> {
    let canon = path.canonicalize().ok()?;
    #[cfg(unix)]
    let node = {
        use std::os::unix::fs::MetadataExt;
        std::fs::metadata(&canon).ok().map(|m| (m.dev(), m.ino()))
    };
    #[cfg(not(unix))]
    let node = None;
    Some((canon, node))
}

/// The folder an output goes into ("." for a bare file name).
pub fn parent_dir(path: &Path) -> &Path {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    }
}

/// Check an output path before any work: its extension is one of `extensions` (lower case,
/// without the dot), its folder exists, it is not a folder, and it is none of `inputs` (compared
/// by canonical path and inode, so `./a`, `a`, a symlink and a hard link are all caught).
/// `what` names the output in messages ("output", "--diff").
pub fn check_output(path: &Path, what: &str, extensions: &[&str], inputs: &[&Path]) -> Result<()> {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    if !extensions.contains(&ext.as_str()) {
        let want: Vec<String> = extensions.iter().map(|e| format!(".{e}")).collect();
        return Err(Error::input(
            path,
            None,
            format!(
                "{what} must end in {} (got {})",
                want.join(" or "),
                if ext.is_empty() {
                    "no extension".to_string()
                } else {
                    format!(".{ext}")
                }
            ),
        ));
    }
    if path.file_name().is_none() {
        return Err(Error::input(
            path,
            None,
            format!("{what} is not a file path"),
        ));
    }
    if path.is_dir() {
        return Err(Error::input(
            path,
            None,
            format!("{what} is a folder, expected a file path"),
        ));
    }
    let dir = parent_dir(path);
    if !dir.is_dir() {
        return Err(Error::input(
            path,
            None,
            format!("{what}'s folder {} does not exist", shown(dir)),
        ));
    }
    same_as_input(path, what, inputs)?;
    // A folder that takes no new file (read-only, a read-only mount, full of inodes) fails now,
    // not after the work: the atomic write needs a temporary beside the output.
    tempfile::Builder::new()
        .prefix(&format!("{TEMP_PREFIX}probe-"))
        .tempfile_in(dir)
        .map(drop)
        .map_err(|e| {
            Error::input(
                path,
                None,
                format!("{what}'s folder {} cannot be written: {e}", shown(dir)),
            )
        })
}

/// Refuse `path` when it is one of `inputs` (see `check_output`).
pub fn same_as_input(path: &Path, what: &str, inputs: &[&Path]) -> Result<()> {
    // Where the output would land: the canonical folder plus the name (the file may not exist),
    // or, where it exists, the file it resolves to.
    let landing = parent_dir(path)
        .canonicalize()
        .ok()
        .zip(path.file_name())
        .map(|(d, n)| d.join(n));
    let existing = identity(path);
    for input in inputs {
        let Some((canon, node)) = identity(input) else {
            continue;
        };
        let same_path =
            landing.as_ref() == Some(&canon) || existing.as_ref().is_some_and(|(c, _)| *c == canon);
        let same_node = node.is_some() && existing.as_ref().is_some_and(|(_, n)| *n == node);
        if same_path || same_node {
            return Err(Error::input(
                path,
                None,
                format!(
                    "{what} is the input {}: refusing to overwrite an input",
                    shown(input)
                ),
            ));
        }
    }
    Ok(())
}

/// The real path of `path`, which need not exist: its deepest existing ancestor with every link
/// resolved, and the rest of its components after it. A dangling link is an error (where it
/// points cannot be told).
pub fn real_path(path: &Path) -> std::io::Result<PathBuf> {
    let path = std::path::absolute(path)?;
    let mut existing = path.as_path();
    let mut rest = Vec::new();
    while std::fs::symlink_metadata(existing).is_err() {
        match (existing.parent(), existing.file_name()) {
            (Some(parent), Some(name)) => {
                rest.push(name);
                existing = parent;
            }
            _ => break,
        }
    }
    let mut real = existing.canonicalize()?;
    for name in rest.iter().rev() {
        real.push(name);
    }
    Ok(real)
}

/// `Err(why)` when the file `path` would not land inside the folder `root`: the real path of its
/// folder (links resolved, see `real_path`) is not inside `root`'s, so a link on the way would
/// carry a write or a removal elsewhere. (A link at `path` itself is replaced by an atomic write,
/// and never removed by `--clean`, so it is not followed here.)
pub fn check_inside(root: &Path, path: &Path) -> std::result::Result<(), String> {
    let root_real = real_path(root).map_err(|e| format!("{}: {e}", shown(root)))?;
    let folder = path.parent().unwrap_or(Path::new("."));
    let real = real_path(folder).map_err(|e| format!("{}: {e}", shown(folder)))?;
    if real.starts_with(&root_real) {
        Ok(())
    } else {
        Err(format!(
            "{} resolves to {}, outside {} (a symbolic link on the way?): refused",
            shown(path),
            shown(&real),
            shown(&root_real)
        ))
    }
}

/// The file that `name`, written inside an asset (an OBJ's `mtllib`, an MTL's `map_Kd`, a glTF
/// buffer's or image's URI), stands for: a relative path that stays inside the asset's `folder`,
/// by its real path once every link is resolved. `Err(why)` otherwise, and the same `why`
/// whether or not the place outside exists (an asset cannot probe the machine's files). A
/// missing file inside the folder is left for the read to report. `--allow-outside`
/// (`limits::allow_outside`) lifts the rule for a user's own tree.
pub fn asset_file(folder: &Path, name: &str) -> std::result::Result<PathBuf, String> {
    let rel = Path::new(name);
    if crate::limits::allow_outside() {
        return Ok(folder.join(rel));
    }
    let outside = || {
        format!(
            "{:?} leaves the asset's folder: only paths inside it are read (--allow-outside lifts this for your own files)",
            shown_str(name)
        )
    };
    let mut depth = 0i32;
    for c in rel.components() {
        match c {
            std::path::Component::Normal(_) => depth += 1,
            std::path::Component::CurDir => {}
            std::path::Component::ParentDir => {
                depth -= 1;
                if depth < 0 {
                    return Err(outside());
                }
            }
            _ => {
                return Err(format!(
                    "{:?} is an absolute path: only paths inside the asset's folder are read (--allow-outside lifts this for your own files)",
                    shown_str(name)
                ));
            }
        }
    }
    let named = folder.join(rel);
    let folder = if folder.as_os_str().is_empty() {
        Path::new(".")
    } else {
        folder
    };
    // A folder that cannot be resolved holds nothing to read: the read reports it.
    let Ok(root) = folder.canonicalize() else {
        return Ok(named);
    };
    // Down the path one component at a time: each that exists must resolve inside (a link to a
    // folder elsewhere is refused before anything below it is looked at); the first that does
    // not exist is inside, and the read reports it missing.
    let mut path = folder.to_path_buf();
    for c in rel.components() {
        path.push(c);
        if std::fs::symlink_metadata(&path).is_err() {
            break;
        }
        if !path.canonicalize().is_ok_and(|r| r.starts_with(&root)) {
            return Err(outside());
        }
    }
    Ok(named)
}

/// Write `bytes` to `path` atomically: an exclusively created temporary with a random name in the
/// same folder, synced, then renamed over the target. A failed run leaves no output and no
/// temporary; a symlink at the target is replaced, never followed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = parent_dir(path);
    let name = path
        .file_name()
        .ok_or_else(|| Error::usage(format!("{}: not a file path", shown(path))))?;
    let fail = |e: std::io::Error| Error::failure(format!("{}: cannot write: {e}", shown(path)));
    let prefix = format!("{TEMP_PREFIX}{}-", name.to_string_lossy());
    let mut builder = tempfile::Builder::new();
    builder.prefix(&prefix).rand_bytes(8);
    // An ordinary file's mode (0666 less the umask), not the temporary's private 0600.
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        builder.permissions(std::fs::Permissions::from_mode(0o666));
    }
    let mut tmp = builder.tempfile_in(dir).map_err(fail)?;
    tmp.write_all(bytes).map_err(fail)?;
    tmp.as_file().sync_all().map_err(fail)?;
    tmp.persist(path).map_err(|e| fail(e.error))?;
    Ok(())
}

/// The temporaries a killed vtex left in `dir` (`.vtex-tmp-*` regular files, never links).
pub fn stale_temporaries(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut out: Vec<PathBuf> = entries
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(TEMP_PREFIX))
        .filter(|e| e.file_type().is_ok_and(|t| t.is_file()))
        .map(|e| e.path())
        .collect();
    out.sort();
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_output_that_is_an_input_is_refused_by_any_name() {
        let dir = tempfile::tempdir().expect("tempdir");
        let a = dir.path().join("a.vtex");
        std::fs::write(&a, b"x").expect("write");
        let dotted = dir.path().join(".").join("a.vtex");
        let link = dir.path().join("l.vtex");
        std::os::unix::fs::symlink(&a, &link).expect("symlink");
        let hard = dir.path().join("h.vtex");
        std::fs::hard_link(&a, &hard).expect("hard link");
        for out in [&a, &dotted, &link, &hard] {
            let e = check_output(out, "output", &["vtex"], &[&a]).expect_err("refused");
            assert!(e.to_string().contains("refusing to overwrite"), "{e}");
            assert_eq!(e.exit_code(), 2);
        }
        let other = dir.path().join("b.vtex");
        check_output(&other, "output", &["vtex"], &[&a]).expect("a new file is fine");
    }

    #[test]
    fn outputs_are_checked_for_folder_and_extension() {
        let dir = tempfile::tempdir().expect("tempdir");
        let e = check_output(&dir.path().join("no/x.png"), "output", &["png"], &[])
            .expect_err("no dir");
        assert!(e.to_string().contains("does not exist"), "{e}");
        let sub = dir.path().join("x.png");
        std::fs::create_dir(&sub).expect("mkdir");
        let e = check_output(&sub, "output", &["png"], &[]).expect_err("a folder");
        assert!(e.to_string().contains("is a folder"), "{e}");
        let e = check_output(&dir.path().join("x.jpg"), "output", &["png", "exr"], &[])
            .expect_err("extension");
        assert!(
            e.to_string()
                .contains("must end in .png or .exr (got .jpg)"),
            "{e}"
        );
    }

    #[test]
    fn devices_pipes_and_folders_are_not_read() {
        for p in ["/dev/zero", "/dev/null", "/tmp"] {
            let e = read_input(Path::new(p)).expect_err("refused");
            assert_eq!(e.exit_code(), 2, "{e}");
        }
        let e = read_input(Path::new("/no/such/file.obj")).expect_err("missing");
        assert!(e.to_string().ends_with("no such file"), "{e}");
    }

    #[test]
    fn atomic_writes_replace_a_planted_symlink_instead_of_following_it() {
        let dir = tempfile::tempdir().expect("tempdir");
        let victim = dir.path().join("victim.txt");
        std::fs::write(&victim, b"keep").expect("write");
        let out = dir.path().join("out.png");
        std::os::unix::fs::symlink(&victim, &out).expect("symlink");
        write_atomic(&out, b"new").expect("writes");
        assert_eq!(std::fs::read(&victim).expect("read"), b"keep");
        assert_eq!(std::fs::read(&out).expect("read"), b"new");
        assert!(
            !std::fs::symlink_metadata(&out)
                .expect("meta")
                .file_type()
                .is_symlink()
        );
        assert!(stale_temporaries(dir.path()).is_empty());
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(&out).expect("meta").permissions().mode();
        assert_eq!(
            mode & 0o044,
            0o044,
            "readable by others as an ordinary file: {mode:o}"
        );
    }
}
