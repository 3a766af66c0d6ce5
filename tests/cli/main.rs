//! Integration tests: the real `vtex` binary, run in a fresh temporary folder on committed
//! fixtures and on `../shared/assets`.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

// One module per subject; the helpers below serve them all.
mod animation;
mod build;
mod build_farm;
mod emit;
mod export;
mod farm;
mod gltf_scene;
mod hardening;
mod looks;
mod map;
mod materials;
mod preview;
mod render;
mod shell;
mod texel;
mod textures;
mod trust;
mod voxelize;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A shared third-party asset; a missing one fails the test (the assets come from the
/// `shared/assets` folder beside the checkout, see the README's set-up).
fn asset(name: &str) -> PathBuf {
    let p = root().join("../shared/assets").join(name);
    assert!(
        p.is_file(),
        "missing test asset {}: the tests need the shared/assets folder beside the checkout (../shared/assets)",
        p.display()
    );
    p
}

fn fixture(rel: &str) -> PathBuf {
    root().join("fixtures").join(rel)
}

/// A scene's `[[texel]]` table: fixture sample `sample` baked on the fly at 32^3 and mapped on
/// the unit plane (`fixtures/bases/plane.obj`), then `keys` (each line ending in a newline).
fn on_plane(sample: &str, keys: &str) -> String {
    format!(
        "[[texel]]\nmesh = \"{}\"\nsample = \"{}\"\nresolution = 32\n{keys}",
        fixture("bases/plane.obj").display(),
        fixture(&format!("samples/{sample}")).display()
    )
}

fn vtex_in(dir: &Path, args: &[&str], threads: Option<usize>) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_vtex"));
    cmd.current_dir(dir).args(args);
    if let Some(t) = threads {
        cmd.env("RAYON_NUM_THREADS", t.to_string());
    }
    cmd.output().expect("vtex runs")
}

fn vtex(dir: &Path, args: &[&str]) -> Output {
    vtex_in(dir, args, None)
}

fn json(out: &Output) -> Value {
    assert!(
        out.status.success(),
        "vtex failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("stdout is one JSON object")
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// An error: exit code 2, one line `vtex: error: ...` that contains `needle`, nothing written.
fn assert_input_error(dir: &Path, out: &Output, needle: &str) {
    assert_eq!(out.status.code(), Some(2), "stderr: {}", stderr(out));
    let err = stderr(out);
    assert_eq!(err.lines().count(), 1, "one line: {err}");
    assert!(err.starts_with("vtex: error: "), "{err}");
    assert!(err.contains(needle), "{err:?} should contain {needle:?}");
    let left: Vec<_> = std::fs::read_dir(dir)
        .expect("dir")
        .flatten()
        .map(|e| e.file_name())
        .collect();
    assert!(
        left.iter()
            .all(|n| !n.to_string_lossy().ends_with(".vleaf")),
        "files left: {left:?}"
    );
}

/// Bake the lawn sample at `resolution` (and `extra` flags) into `d/t.vtex`.
fn bake_lawn(d: &Path, resolution: &str, extra: &[&str]) -> PathBuf {
    let lawn = fixture("samples/lawn.obj");
    let mut args = vec![
        "bake",
        lawn.to_str().unwrap(),
        "-r",
        resolution,
        "-o",
        "t.vtex",
    ];
    args.extend_from_slice(extra);
    let out = vtex(d, &args);
    assert!(out.status.success(), "{}", stderr(&out));
    d.join("t.vtex")
}

/// Run vtex under a 2 GiB address-space cap: a memory bomb fails instead of taking the machine.
fn vtex_capped(dir: &Path, args: &[&str]) -> Output {
    Command::new("sh")
        .current_dir(dir)
        .arg("-c")
        .arg("ulimit -v 2097152; exec \"$0\" \"$@\"")
        .arg(env!("CARGO_BIN_EXE_vtex"))
        .args(args)
        .output()
        .expect("vtex runs")
}

/// Exit code 2, one line starting `vtex: error: ` and containing `needle`.
fn assert_refused(out: &Output, needle: &str) {
    let err = stderr(out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert_eq!(err.lines().count(), 1, "one line: {err}");
    assert!(err.starts_with("vtex: error: "), "{err}");
    assert!(err.contains(needle), "{err:?} should contain {needle:?}");
}

/// Write `scene` to `d/s.toml` and render it to `d/NAME` (an EXR): the image and stderr.
fn render_exr(d: &Path, scene: &str, name: &str) -> (vtex::render::image::Image, String) {
    std::fs::write(d.join("s.toml"), scene).unwrap();
    let out = vtex(d, &["render", "s.toml", "-o", name]);
    assert!(out.status.success(), "{}", stderr(&out));
    let img = vtex::render::image::read(&d.join(name)).expect("reads");
    (img, stderr(&out))
}

/// Write `scene` to `d/s.toml`: rendering it is refused with `needle`, and writes nothing.
fn render_refused(d: &Path, scene: &str, needle: &str) {
    std::fs::write(d.join("s.toml"), scene).unwrap();
    let out = vtex(d, &["render", "s.toml", "-o", "refused.exr"]);
    assert_refused(&out, needle);
    assert!(
        !d.join("refused.exr").exists(),
        "a refused render wrote its image"
    );
}
