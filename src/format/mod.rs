//! The bytes of every file vtex writes, one submodule per format, all on one container
//! (`container`): magic, named version, little-endian fixed header, a table of zstd-compressed
//! sections with a checksum each. The specs are in `formats/` at the repository root.
//!
//! Outputs are written atomically: to a temporary file beside the target, then renamed.

pub mod columns;
pub mod container;
pub mod leaves;
pub mod vpatch;
pub mod vtex;

use crate::error::{Error, Result};
use std::io::Write;
use std::path::Path;

/// Header flag bits shared by `.vleaf` and `.vtex`: bit 0 cyclic, bit 1 solid.
pub const FLAG_CYCLIC: u32 = 1;
pub const FLAG_SOLID: u32 = 2;

/// The shared flag word of a texel's files.
pub fn texel_flags(cyclic: bool, solid: bool) -> u32 {
    (if cyclic { FLAG_CYCLIC } else { 0 }) | (if solid { FLAG_SOLID } else { 0 })
}

/// Write `bytes` to `path` atomically (temporary file in the same folder, then rename), so a
/// reader never sees a half-written file and a failed run leaves no output.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let name = path
        .file_name()
        .ok_or_else(|| Error::usage(format!("{}: not a file path", path.display())))?;
    let tmp = dir.join(format!(
        ".{}.tmp{}",
        name.to_string_lossy(),
        std::process::id()
    ));
    let result = (|| -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(Error::failure(format!(
            "{}: cannot write: {e}",
            path.display()
        )));
    }
    Ok(())
}

/// Read a whole file, as an input error naming it when that fails.
pub fn read_file(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| Error::input(path, None, e))
}
