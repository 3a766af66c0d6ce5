//! Integration tests: the real `vtex` binary, run in a fresh temporary folder on committed
//! fixtures and on `../shared/assets`.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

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

mod voxelize {
    use super::*;

    #[test]
    fn json_reports_the_contract_keys() {
        let dir = tempfile::tempdir().expect("tempdir");
        let lawn = fixture("samples/lawn.obj");
        let out = vtex(
            dir.path(),
            &[
                "voxelize",
                lawn.to_str().unwrap(),
                "-r",
                "64",
                "--cyclic",
                "--bounds",
                "0,0,0,1,1,1",
                "-o",
                "lawn.vleaf",
                "--json",
            ],
        );
        let v = json(&out);
        for key in ["triangles", "voxels", "area", "resolution", "seconds"] {
            assert!(v.get(key).is_some(), "missing {key} in {v}");
        }
        assert_eq!(v["resolution"], 64);
        assert_eq!(v["triangles"], 352);
        assert!(v["voxels"].as_u64().unwrap() > 0);
        assert!(dir.path().join("lawn.vleaf").exists());
        assert!(
            out.stderr.is_empty(),
            "nothing on stderr off a terminal: {}",
            stderr(&out)
        );
    }

    #[test]
    fn output_is_byte_identical_at_one_and_two_threads() {
        let dir = tempfile::tempdir().expect("tempdir");
        let bush = fixture("samples/bush.obj");
        let b = bush.to_str().unwrap();
        for (t, name) in [(1, "a.vleaf"), (2, "b.vleaf")] {
            let out = vtex_in(
                dir.path(),
                &["voxelize", b, "-r", "64", "-o", name, "-q"],
                Some(t),
            );
            assert!(out.status.success(), "{}", stderr(&out));
        }
        let a = std::fs::read(dir.path().join("a.vleaf")).unwrap();
        let b = std::fs::read(dir.path().join("b.vleaf")).unwrap();
        assert!(a == b, "outputs differ between 1 and 2 threads");
    }

    #[test]
    fn every_shared_asset_voxelizes() {
        let dir = tempfile::tempdir().expect("tempdir");
        for name in [
            "spot_quadrangulated.obj",
            "animal-fox.obj",
            "craft_miner.obj",
            "GlassVaseFlowers.glb",
            "OrientationTest.gltf",
            "Box.gltf",
        ] {
            let p = asset(name);
            let v = json(&vtex(
                dir.path(),
                &[
                    "voxelize",
                    p.to_str().unwrap(),
                    "-r",
                    "32",
                    "-o",
                    "x.vleaf",
                    "--json",
                ],
            ));
            assert!(v["voxels"].as_u64().unwrap() > 0, "{name}");
        }
    }

    /// Regression: faces lying on the far side of the box (the cube's own bounds) were dropped.
    #[test]
    fn closed_box_keeps_faces_on_its_bounds() {
        let p = asset("Box.gltf");
        let dir = tempfile::tempdir().expect("tempdir");
        let v = json(&vtex(
            dir.path(),
            &[
                "voxelize",
                p.to_str().unwrap(),
                "-r",
                "16",
                "-o",
                "b.vleaf",
                "--json",
            ],
        ));
        let area = v["area"].as_f64().unwrap();
        assert!((area - 6.0).abs() < 1e-5, "area {area}, the cube's is 6");
        // Solid: every voxel of the 16^3 grid is inside or on the surface.
        let v = json(&vtex(
            dir.path(),
            &[
                "voxelize",
                p.to_str().unwrap(),
                "-r",
                "16",
                "--solid",
                "-o",
                "b.vleaf",
                "--json",
            ],
        ));
        assert_eq!(v["voxels"], 16 * 16 * 16);
    }

    #[test]
    fn bad_inputs_give_one_line_errors_and_exit_2() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let write = |name: &str, bytes: &[u8]| std::fs::write(d.join(name), bytes).unwrap();
        write("parse.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 x\nf 1 2 3\n");
        write("index.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 7\n");
        write("nan.obj", b"v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n");
        write("empty.obj", b"# nothing\n");
        write("binary.obj", b"\xff\xfe\x00\x01\n");
        write("short.glb", b"glTF\x02\x00");
        write("mesh.stl", b"solid\n");
        {
            let bytes = std::fs::read(asset("GlassVaseFlowers.glb")).unwrap();
            write("truncated.glb", &bytes[..100_000]);
            let mut flipped = bytes.clone();
            flipped[20] ^= 0xff; // inside the JSON chunk
            write("flipped.glb", &flipped);
        }
        std::fs::copy(
            asset("OrientationTest.gltf"),
            d.join("OrientationTest.gltf"),
        )
        .unwrap();
        write("OrientationTest.bin", &[0u8; 1000]);
        let cases: &[(&[&str], &str)] = &[
            (&["voxelize", "parse.obj", "-o", "o.vleaf"], "parse.obj:3"),
            (&["voxelize", "index.obj", "-o", "o.vleaf"], "index.obj:4"),
            (&["voxelize", "nan.obj", "-o", "o.vleaf"], "non-finite"),
            (&["voxelize", "empty.obj", "-o", "o.vleaf"], "no faces"),
            (&["voxelize", "binary.obj", "-o", "o.vleaf"], "binary.obj"),
            (&["voxelize", "short.glb", "-o", "o.vleaf"], "short.glb"),
            (
                &["voxelize", "mesh.stl", "-o", "o.vleaf"],
                "unknown mesh extension",
            ),
            (
                &["voxelize", "missing.obj", "-o", "o.vleaf"],
                "missing.obj: no such file",
            ),
            (
                &["voxelize", "parse.obj", "-r", "100", "-o", "o.vleaf"],
                "power of two",
            ),
            (
                &[
                    "voxelize",
                    "index.obj",
                    "--bounds",
                    "0,0,0,1,1",
                    "-o",
                    "o.vleaf",
                ],
                "expected 6",
            ),
            (
                &[
                    "voxelize",
                    "index.obj",
                    "--bounds",
                    "0,0,0,-1,1,1",
                    "-o",
                    "o.vleaf",
                ],
                "not a box",
            ),
        ];
        for (args, needle) in cases {
            assert_input_error(d, &vtex(d, args), needle);
        }
        if d.join("truncated.glb").exists() {
            assert_input_error(
                d,
                &vtex(d, &["voxelize", "truncated.glb", "-o", "o.vleaf"]),
                "offset 0x8",
            );
            assert_input_error(
                d,
                &vtex(d, &["voxelize", "flipped.glb", "-o", "o.vleaf"]),
                "flipped.glb",
            );
        }
        if d.join("OrientationTest.gltf").exists() {
            assert_input_error(
                d,
                &vtex(d, &["voxelize", "OrientationTest.gltf", "-o", "o.vleaf"]),
                "buffer",
            );
        }
        // A usage error from the flag parser also exits 2.
        assert_eq!(vtex(d, &["voxelize"]).status.code(), Some(2));
    }

    #[test]
    fn help_has_an_example() {
        let dir = tempfile::tempdir().expect("tempdir");
        let out = vtex(dir.path(), &["voxelize", "--help"]);
        assert!(out.status.success());
        assert!(String::from_utf8_lossy(&out.stdout).contains("Example:"));
    }
}

mod texel {
    use super::*;

    fn lawn_args<'a>(lawn: &'a str, out: &'a str) -> Vec<&'a str> {
        vec![
            lawn,
            "-r",
            "128",
            "--cyclic",
            "--bounds",
            "0,0,0,1,1,1",
            "-o",
            out,
        ]
    }

    #[test]
    fn bake_equals_voxelize_then_filter_and_inspect_reports_it() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let lawn = fixture("samples/lawn.obj");
        let l = lawn.to_str().unwrap();
        let mut bake = vec!["bake"];
        bake.extend(lawn_args(l, "baked.vtex"));
        bake.push("--json");
        let baked = json(&vtex(d, &bake));
        let mut vox = vec!["voxelize"];
        vox.extend(lawn_args(l, "lawn.vleaf"));
        assert!(vtex(d, &vox).status.success());
        let filtered = json(&vtex(
            d,
            &["filter", "lawn.vleaf", "-o", "filtered.vtex", "--json"],
        ));
        let a = std::fs::read(d.join("baked.vtex")).unwrap();
        let b = std::fs::read(d.join("filtered.vtex")).unwrap();
        assert!(a == b, "bake and voxelize + filter differ");
        assert_eq!(baked["stored_nodes"], filtered["stored_nodes"]);

        let report = json(&vtex(d, &["inspect", "baked.vtex", "--json"]));
        for key in [
            "resolution",
            "levels",
            "stored_nodes",
            "compression",
            "file_bytes",
        ] {
            assert!(report.get(key).is_some(), "missing {key}");
        }
        assert_eq!(report["resolution"], 128);
        assert_eq!(report["file_bytes"].as_u64().unwrap(), a.len() as u64);
        // Coarse nodes are calibrated by default; `--no-calibrate` keeps the filtered ones.
        assert!(report["calibrated_nodes"].as_u64().unwrap() > 100);
        let mut plain = vec!["bake"];
        plain.extend(lawn_args(l, "plain.vtex"));
        plain.push("--no-calibrate");
        assert!(vtex(d, &plain).status.success());
        let plain = json(&vtex(d, &["inspect", "plain.vtex", "--json"]));
        assert_eq!(plain["calibrated_nodes"], 0);
        assert_eq!(plain["stored_nodes"], report["stored_nodes"]);
        let levels = report["levels"].as_array().unwrap();
        assert_eq!(levels.len(), 8);
        // Level counts add up to the stored nodes; each level's resolution is 2^level.
        let sum: u64 = levels.iter().map(|l| l["nodes"].as_u64().unwrap()).sum();
        assert_eq!(sum, report["stored_nodes"].as_u64().unwrap());
        for l in levels {
            assert_eq!(
                l["resolution"].as_u64().unwrap(),
                1 << l["level"].as_u64().unwrap()
            );
        }
        // Compression as the paper counts it; figure 7's lawn reaches at least 91%.
        let c = report["compression"].as_f64().unwrap();
        let want = 1.0 - sum as f64 / 128f64.powi(3);
        assert!((c - want).abs() < 1e-12);
        assert!(c >= 0.91, "compression {c}");

        // The leaves file inspects too; -l prints one row per level after the summary.
        let leaf_report = json(&vtex(d, &["inspect", "lawn.vleaf", "--json"]));
        assert_eq!(leaf_report["levels"].as_array().unwrap().len(), 1);
        let out = vtex(d, &["inspect", "-l", "baked.vtex"]);
        assert!(out.status.success());
        assert_eq!(
            String::from_utf8_lossy(&out.stdout).lines().count(),
            1 + 1 + 8
        );
    }

    #[test]
    fn filter_is_byte_identical_at_one_and_two_threads() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let bush = fixture("samples/bush.obj");
        // Calibrated per cell (the default) and against chains of cells.
        for (t, name, extra) in [
            (1, "a.vtex", None),
            (2, "b.vtex", None),
            (1, "c.vtex", Some("--calibrate-chains")),
            (2, "d.vtex", Some("--calibrate-chains")),
        ] {
            let mut args = vec!["bake", bush.to_str().unwrap(), "-r", "64", "-o", name, "-q"];
            args.extend(extra);
            let out = vtex_in(d, &args, Some(t));
            assert!(out.status.success(), "{}", stderr(&out));
        }
        let read = |name: &str| std::fs::read(d.join(name)).unwrap();
        assert!(read("a.vtex") == read("b.vtex"));
        assert!(read("c.vtex") == read("d.vtex"));
        // The chains change the calibrated extinction, not which nodes are calibrated.
        assert!(read("a.vtex") != read("c.vtex"));
        let (a, c) = (
            json(&vtex(d, &["inspect", "a.vtex", "--json"])),
            json(&vtex(d, &["inspect", "c.vtex", "--json"])),
        );
        assert_eq!(a["calibrated_nodes"], c["calibrated_nodes"]);
        assert_eq!(a["stored_nodes"], c["stored_nodes"]);
    }

    #[test]
    fn corrupt_texels_are_refused_with_a_place() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let lawn = fixture("samples/lawn.obj");
        let mut bake = vec!["bake"];
        bake.extend(lawn_args(lawn.to_str().unwrap(), "ok.vtex"));
        assert!(vtex(d, &bake).status.success());
        let bytes = std::fs::read(d.join("ok.vtex")).unwrap();
        std::fs::write(d.join("short.vtex"), &bytes[..bytes.len() / 2]).unwrap();
        let mut flipped = bytes.clone();
        let at = bytes.len() - 10;
        flipped[at] ^= 1;
        std::fs::write(d.join("flipped.vtex"), &flipped).unwrap();
        std::fs::write(d.join("text.vtex"), b"hello, world").unwrap();
        for (name, needle) in [
            ("short.vtex", "outside the file"),
            ("flipped.vtex", "checksum mismatch"),
            ("text.vtex", "not a vtex file"),
        ] {
            let out = vtex(d, &["inspect", name]);
            assert_eq!(out.status.code(), Some(2), "{name}: {}", stderr(&out));
            assert!(
                stderr(&out).contains(needle) && stderr(&out).contains("offset"),
                "{name}: {}",
                stderr(&out)
            );
            // Filtering a texel instead of leaves is refused too.
            assert_eq!(
                vtex(d, &["filter", name, "-o", "x.vtex"]).status.code(),
                Some(2)
            );
        }
        assert!(!d.join("x.vtex").exists());
        let out = vtex(d, &["filter", "ok.vtex", "-o", "x.vtex"]);
        assert!(stderr(&out).contains("expected magic"), "{}", stderr(&out));
        assert_eq!(
            vtex(
                d,
                &["filter", "ok.vtex", "--tolerance", "-1", "-o", "x.vtex"]
            )
            .status
            .code(),
            Some(2)
        );
    }
}

mod map {
    use super::*;

    fn texel(d: &Path) -> PathBuf {
        let lawn = fixture("samples/lawn.obj");
        let out = vtex(
            d,
            &[
                "bake",
                lawn.to_str().unwrap(),
                "-r",
                "16",
                "--cyclic",
                "--bounds",
                "0,0,0,1,1,1",
                "-o",
                "t.vtex",
                "-q",
            ],
        );
        assert!(out.status.success(), "{}", stderr(&out));
        d.join("t.vtex")
    }

    #[test]
    fn bases_and_shared_assets_map_and_report_the_contract_keys() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        texel(d);
        let mut cases: Vec<(PathBuf, Option<u64>)> = vec![
            (fixture("bases/hill.obj"), Some(578)),
            (fixture("bases/torus.obj"), Some(240)),
            (fixture("bases/cubes.obj"), Some(81)),
            (fixture("bases/plane.obj"), Some(1)),
        ];
        for (name, tris) in [
            ("spot_quadrangulated.obj", None),
            ("animal-fox.obj", Some(568)),
            ("craft_miner.obj", Some(384)),
            ("GlassVaseFlowers.glb", Some(14036)),
            ("OrientationTest.gltf", Some(524)),
            ("Box.gltf", Some(12)),
        ] {
            // Triangle meshes give 3 patches per triangle; spot is all quads (2928).
            cases.push((asset(name), Some(tris.map(|t| 3 * t).unwrap_or(2928))));
        }
        for (mesh, want) in cases {
            let v = json(&vtex(
                d,
                &[
                    "map",
                    mesh.to_str().unwrap(),
                    "--texel",
                    "t.vtex",
                    "--height",
                    "0.02",
                    "-o",
                    "m.vpatch",
                    "--json",
                    "-q",
                ],
            ));
            for key in ["patches", "input_faces", "folded", "degenerate"] {
                assert!(v.get(key).is_some(), "{}: missing {key}", mesh.display());
            }
            if let Some(w) = want {
                assert_eq!(v["patches"].as_u64(), Some(w), "{}", mesh.display());
            }
            assert_eq!(v["texel"], "t.vtex");
        }
    }

    #[test]
    fn map_is_deterministic_and_warns_about_folds() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        texel(d);
        let torus = fixture("bases/torus.obj");
        let t = torus.to_str().unwrap();
        let args = |out: &'static str| {
            vec![
                "map",
                t,
                "--texel",
                "t.vtex",
                "--height",
                "0.05",
                "--jitter",
                "0.2",
                "--height-var",
                "0.3",
                "--seed",
                "5",
                "--comb",
                "0,0,1",
                "-o",
                out,
            ]
        };
        for (threads, out) in [(1, "a.vpatch"), (2, "b.vpatch")] {
            assert!(vtex_in(d, &args(out), Some(threads)).status.success());
        }
        assert!(
            std::fs::read(d.join("a.vpatch")).unwrap()
                == std::fs::read(d.join("b.vpatch")).unwrap()
        );
        // inspect reads patch sets too.
        let report = json(&vtex(d, &["inspect", "a.vpatch", "--json"]));
        assert_eq!(
            (report["kind"].as_str(), report["patches"].as_u64()),
            (Some("patches"), Some(240))
        );
        assert_eq!(report["texel"], "t.vtex");
        // The torus' inner radius is 0.65: a shell of height 1 folds on the inside.
        let out = vtex(
            d,
            &[
                "map", t, "--texel", "t.vtex", "--height", "1", "-o", "f.vpatch", "--json",
            ],
        );
        let v = json(&out);
        assert!(v["folded"].as_u64().unwrap() > 0);
        assert!(stderr(&out).contains("fold"), "{}", stderr(&out));
    }

    #[test]
    fn bad_texels_and_flags_are_refused() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        texel(d);
        let hill = fixture("bases/hill.obj");
        let h = hill.to_str().unwrap();
        std::fs::write(d.join("junk.vtex"), b"junk").unwrap();
        let cases: &[(&[&str], &str)] = &[
            (
                &[
                    "map",
                    h,
                    "--texel",
                    "missing.vtex",
                    "--height",
                    "0.1",
                    "-o",
                    "o.vpatch",
                ],
                "missing.vtex",
            ),
            (
                &[
                    "map",
                    h,
                    "--texel",
                    "junk.vtex",
                    "--height",
                    "0.1",
                    "-o",
                    "o.vpatch",
                ],
                "expected magic",
            ),
            (
                &[
                    "map", h, "--texel", "t.vtex", "--height", "0", "-o", "o.vpatch",
                ],
                "--height",
            ),
            (
                &[
                    "map", h, "--texel", "t.vtex", "--height", "0.1", "--tiles", "1", "-o",
                    "o.vpatch",
                ],
                "--tiles",
            ),
            (
                &[
                    "map",
                    h,
                    "--texel",
                    "t.vtex",
                    "--height",
                    "0.1",
                    "--height-var",
                    "1.5",
                    "-o",
                    "o.vpatch",
                ],
                "--height-var",
            ),
        ];
        for (args, needle) in cases {
            let out = vtex(d, args);
            assert_eq!(out.status.code(), Some(2), "{args:?}: {}", stderr(&out));
            assert!(stderr(&out).contains(needle), "{}", stderr(&out));
        }
        assert!(!d.join("o.vpatch").exists());
    }
}

mod render {
    use super::*;

    fn scene(d: &Path, extra: &str) -> PathBuf {
        let root = root().join("fixtures");
        let text = format!(
            "background = [0.5, 0.6, 0.8]\n[camera]\neye = [0.5, -0.8, 0.8]\ntarget = [0.5, 0.5, 0.0]\nwidth = 40\nheight = 30\n[[light]]\nkind = \"directional\"\ndirection = [-0.3, 0.5, -1.0]\nintensity = 2.0\n[[texel]]\nmesh = \"{}\"\nsample = \"{}\"\nresolution = 16\ncyclic = true\nbounds = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]\nheight = 0.2\ntiles = [2.0, 2.0]\n{extra}",
            root.join("bases/plane.obj").display(),
            root.join("samples/lawn.obj").display()
        );
        let p = d.join("scene.toml");
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn rays_exactly_along_a_shared_patch_edge_see_the_surface() {
        // Regression (a one-pixel seam down figure 7): the field's quads share edges at
        // x = 0.1 k; the camera looks straight down the plane x = 2.6 with an odd width, so the
        // middle column's rays lie exactly in it. They must see the shells or the base like
        // their neighbours, never the background (magenta here), in the volume and in the
        // reference.
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let root = root().join("fixtures");
        let text = format!(
            "background = [1.0, 0.0, 1.0]\n[camera]\neye = [2.6, -1.6, 1.4]\ntarget = [2.6, 1.4, 0.0]\nfov = 45\nwidth = 41\nheight = 31\n[[light]]\nkind = \"directional\"\ndirection = [-0.4, 0.6, -1.0]\nintensity = 2.0\n[[texel]]\nmesh = \"{}\"\nsample = \"{}\"\nresolution = 16\ncyclic = true\nbounds = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]\nheight = 0.08\ntiles = [6.0, 6.0]\n",
            root.join("bases/field.obj").display(),
            root.join("samples/lawn.obj").display()
        );
        std::fs::write(d.join("scene.toml"), text).unwrap();
        for mode in [None, Some("--reference")] {
            let mut args = vec!["render", "scene.toml", "-o", "seam.exr", "-q"];
            args.extend(mode);
            let out = vtex(d, &args);
            assert!(out.status.success(), "{}", stderr(&out));
            let img = vtex::render::image::read(&d.join("seam.exr")).expect("reads");
            let w = img.width as usize;
            let background = |p: [f32; 3]| p[0] > 0.9 && p[1] < 0.1 && p[2] > 0.9;
            let mut rows = 0;
            for y in 0..img.height as usize {
                let px = |x: usize| img.pixels[y * w + x];
                if background(px(w / 2 - 1)) || background(px(w / 2 + 1)) {
                    continue; // beyond the far edge
                }
                rows += 1;
                assert!(
                    !background(px(w / 2)),
                    "{mode:?}: row {y} of the middle column sees the background"
                );
            }
            assert!(rows >= 10, "{mode:?}: only {rows} rows see the surface");
        }
    }

    #[test]
    fn bench_views_are_checked_before_anything_is_written() {
        // `bench fidelity --views` names views; an unknown one is refused with the list, and
        // `--views` on another benchmark is refused, both before the work folder is made.
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let work = d.join("work");
        let w = work.to_str().unwrap();
        let fixtures = root().join("fixtures");
        let f = fixtures.to_str().unwrap();
        let out = vtex(
            d,
            &[
                "bench",
                "fidelity",
                "--views",
                "lawn-middle,nope",
                "--work",
                w,
                "--fixtures",
                f,
            ],
        );
        assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
        assert!(stderr(&out).contains("\"nope\"") && stderr(&out).contains("bush-far"));
        let out = vtex(
            d,
            &["bench", "render", "--views", "lawn-middle", "--work", w],
        );
        assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
        assert!(!work.exists());
    }

    #[test]
    fn a_pixel_offset_of_one_pixel_shifts_the_image_by_one_column() {
        // At 1 spp every sample sits at its pixel's centre plus the offset, so moving the camera
        // by a whole pixel must give the neighbouring pixels' values exactly, in both modes.
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let s = scene(d, "");
        let s = s.to_str().unwrap();
        for mode in [None, Some("--reference")] {
            let mut images = Vec::new();
            for (name, offset) in [("c.exr", "0,0"), ("r.exr", "1,0"), ("u.exr", "0,-1")] {
                let mut args = vec!["render", s, "-o", name, "--pixel-offset", offset, "-q"];
                args.extend(mode);
                let out = vtex(d, &args);
                assert!(out.status.success(), "{}", stderr(&out));
                images.push(vtex::render::image::read(&d.join(name)).expect("reads"));
            }
            let (w, h) = (images[0].width as usize, images[0].height as usize);
            let px = |i: usize, x: usize, y: usize| images[i].pixels[y * w + x];
            for y in 0..h {
                for x in 0..w {
                    if x + 1 < w {
                        assert_eq!(px(1, x, y), px(0, x + 1, y), "{mode:?} right at {x},{y}");
                    }
                    if y >= 1 {
                        assert_eq!(px(2, x, y), px(0, x, y - 1), "{mode:?} up at {x},{y}");
                    }
                }
            }
        }
        let out = vtex(d, &["render", s, "-o", "x.exr", "--pixel-offset", "0.5"]);
        assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
        assert!(!d.join("x.exr").exists());
    }

    #[test]
    fn every_lookup_renders_its_own_image_at_any_thread_count() {
        // The three ways of reading a level: each renders, the same bytes on 1 and 2 threads,
        // and no two give the same picture (the key is not ignored).
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let mut images = Vec::new();
        for lookup in ["trilinear", "smooth", "nearest"] {
            let s = scene(d, "");
            let text = format!(
                "lookup = \"{lookup}\"\n{}",
                std::fs::read_to_string(&s).unwrap()
            );
            std::fs::write(&s, text).unwrap();
            let mut bytes = Vec::new();
            for threads in [1, 2] {
                let out = vtex_in(
                    d,
                    &["render", "scene.toml", "-o", "l.exr", "-q"],
                    Some(threads),
                );
                assert!(out.status.success(), "{lookup}: {}", stderr(&out));
                bytes.push(std::fs::read(d.join("l.exr")).unwrap());
            }
            assert!(
                bytes[0] == bytes[1],
                "{lookup}: thread count changes the image"
            );
            images.push(bytes.pop().unwrap());
        }
        assert!(images[0] != images[1] && images[0] != images[2] && images[1] != images[2]);
    }

    #[test]
    fn a_subdivided_flat_plane_renders_as_the_one_shell_it_tiles() {
        // A 12 x 8 grid of quads, one tile per patch, merges into one shell: the same bytes as
        // the single quad with 12 x 8 tiles (its corners, normals and heights are the same
        // values), at any thread count; unmerged (`merge_shells = false`) it is the same picture
        // within the rounding of 96 pairs of crossings.
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let (nx, ny) = (12u32, 8u32);
        let mut obj = String::new();
        for j in 0..=ny {
            for i in 0..=nx {
                obj += &format!("v {} {} 0\n", i as f32 * 0.25, j as f32 * 0.25);
            }
        }
        for j in 0..ny {
            for i in 0..nx {
                let a = j * (nx + 1) + i + 1;
                obj += &format!("f {a} {} {} {}\n", a + 1, a + nx + 2, a + nx + 1);
            }
        }
        std::fs::write(d.join("grid.obj"), obj).unwrap();
        std::fs::write(
            d.join("quad.obj"),
            "v 0 0 0\nv 3 0 0\nv 3 2 0\nv 0 2 0\nf 1 2 3 4\n",
        )
        .unwrap();
        let lawn = root().join("fixtures/samples/lawn.obj");
        let write = |name: &str, mesh: &str, tiles: [u32; 2], extra: &str| {
            let text = format!(
                "{extra}background = [0.5, 0.6, 0.8]\n[camera]\neye = [1.5, -0.6, 0.35]\ntarget = [1.5, 2.0, 0.0]\nwidth = 48\nheight = 32\n[[light]]\nkind = \"directional\"\ndirection = [-0.3, 0.5, -1.0]\nintensity = 2.0\n[[texel]]\nmesh = \"{mesh}\"\nsample = \"{}\"\nresolution = 16\ncyclic = true\nbounds = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]\nheight = 0.1\ntiles = [{}, {}]\n",
                lawn.display(),
                tiles[0],
                tiles[1]
            );
            std::fs::write(d.join(name), text).unwrap();
        };
        write("grid.toml", "grid.obj", [1, 1], "");
        write("apart.toml", "grid.obj", [1, 1], "merge_shells = false\n");
        write("quad.toml", "quad.obj", [nx, ny], "");
        let render = |scene: &str, out: &str, threads: usize| {
            let o = vtex_in(
                d,
                &["render", scene, "-o", out, "--json", "-q"],
                Some(threads),
            );
            assert!(o.status.success(), "{scene}: {}", stderr(&o));
            (json(&o), std::fs::read(d.join(out)).unwrap())
        };
        let (g, grid) = render("grid.toml", "grid.exr", 1);
        let (_, grid2) = render("grid.toml", "grid2.exr", 2);
        let (q, quad) = render("quad.toml", "quad.exr", 2);
        let (a, _) = render("apart.toml", "apart.exr", 2);
        assert_eq!(
            (g["shells"].as_u64(), g["merged_shells"].as_u64()),
            (Some(96), Some(1))
        );
        assert_eq!(
            (a["shells"].as_u64(), a["merged_shells"].as_u64()),
            (Some(96), Some(96))
        );
        assert_eq!(q["merged_shells"].as_u64(), Some(1));
        assert!(grid == grid2, "thread count changes the merged image");
        assert!(grid == quad, "the merged grid is not the quad's image");
        let read = |f: &str| vtex::render::image::read(&d.join(f)).expect("reads").pixels;
        let (m, u) = (read("grid.exr"), read("apart.exr"));
        let mut sq = 0.0f64;
        for (p, q) in m.iter().zip(&u) {
            for c in 0..3 {
                sq += ((p[c] - q[c]) as f64).powi(2);
            }
        }
        let rmse = (sq / (3 * m.len()) as f64).sqrt();
        // Crossings of neighbour shells round differently from one crossing of the merged
        // shell: texture coordinates move by ~1e-6 of a tile, so a sample on a cell's side may
        // fall into its neighbour. A pixel or two may change; the picture does not.
        assert!(rmse < 2e-3, "merged vs unmerged RMSE {rmse}");
    }

    /// Render `scene` in `d` to `out` at `threads` threads: its `--json` report and the bytes.
    fn render_in(
        d: &Path,
        scene: &str,
        out: &str,
        threads: usize,
        extra: &[&str],
    ) -> (Value, Vec<u8>) {
        let mut args = vec!["render", scene, "-o", out, "--json", "-q"];
        args.extend(extra);
        let o = vtex_in(d, &args, Some(threads));
        assert!(o.status.success(), "{scene}: {}", stderr(&o));
        (json(&o), std::fs::read(d.join(out)).unwrap())
    }

    /// A scene whose value of `key` is out of range is refused: exit 2, naming the file and the
    /// key, nothing written.
    fn assert_key_refused(d: &Path, scene: &str, key: &str) {
        let o = vtex(d, &["render", scene, "-o", "bad.exr"]);
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        assert!(
            stderr(&o).contains(scene) && stderr(&o).contains(key),
            "{}",
            stderr(&o)
        );
        assert!(!d.join("bad.exr").exists());
    }

    #[test]
    fn the_world_reference_is_the_reference_on_a_flat_plane_and_needs_reference() {
        // On the plane's flat shell the world-straight ray's texture-space path is the chord:
        // the same bytes as `--reference`. `--world` alone is a usage error, nothing written.
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        scene(d, "");
        let (c, chord) = render_in(d, "scene.toml", "chord.exr", 2, &["--reference"]);
        let (w, world) = render_in(d, "scene.toml", "world.exr", 2, &["--reference", "--world"]);
        assert_eq!(c["mode"], "reference");
        assert_eq!(w["mode"], "reference-world");
        assert!(chord == world, "a flat shell's world reference differs");
        let o = vtex(d, &["render", "scene.toml", "-o", "bad.exr", "--world"]);
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        assert!(stderr(&o).contains("reference"), "{}", stderr(&o));
        assert!(!d.join("bad.exr").exists());
    }

    #[test]
    fn light_from_the_eye_lights_every_texel_point_the_eye_sees() {
        // The hot spot's limit: with a point light at the camera, each texel point's shadow ray
        // runs back along the view ray that reached it through a gap, so nothing shadows it:
        // the picture is the unshadowed one (to rounding: the two directions agree to 1e-16).
        // Without the hot spot (`hot_spot = 0`) the volume shadows itself and is darker.
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let write = |name: &str, extra: &str| {
            let text = format!(
                "{extra}\n[camera]\neye = [0.5, -0.7, 0.6]\ntarget = [0.5, 0.6, 0.0]\nwidth = 48\nheight = 36\n[[light]]\nkind = \"point\"\nposition = [0.5, -0.7, 0.6]\nintensity = 2.0\n{}",
                on_plane(
                    "bush.obj",
                    "height = 0.25\ntiles = [4.0, 4.0]\nbase = false\n"
                )
            );
            std::fs::write(d.join(name), text).unwrap();
        };
        write("hot.toml", "");
        write("unshadowed.toml", "shadows = false");
        write("cold.toml", "hot_spot = 0.0");
        write("bad.toml", "hot_spot = -1.0");
        for (scene, out) in [
            ("hot.toml", "hot.exr"),
            ("unshadowed.toml", "un.exr"),
            ("cold.toml", "cold.exr"),
        ] {
            render_in(d, scene, out, 2, &[]);
        }
        let read = |f: &str| vtex::render::image::read(&d.join(f)).expect("reads").pixels;
        let (hot, un, cold) = (read("hot.exr"), read("un.exr"), read("cold.exr"));
        let mean =
            |img: &[[f32; 3]]| img.iter().map(|p| p[1] as f64).sum::<f64>() / img.len() as f64;
        for (a, b) in hot.iter().zip(&un) {
            for c in 0..3 {
                assert!(
                    (a[c] - b[c]).abs() <= 1e-5 * b[c].max(1e-3),
                    "{a:?} vs unshadowed {b:?}"
                );
            }
        }
        assert!(mean(&un) > 0.01, "the bushes are seen");
        assert!(
            mean(&cold) < 0.97 * mean(&un),
            "without the hot spot: {} against {}",
            mean(&cold),
            mean(&un)
        );
        assert_key_refused(d, "bad.toml", "hot_spot");
    }

    #[test]
    fn light_depth_tables_stand_in_for_the_shadow_walk_past_the_hot_spot() {
        // Bushes on a flat plane (one affine shell) under a directional light: shadow rays
        // read the light-depth tables where their level has one, and the picture is the
        // walked one but for the interpolation within a cell of the shadow's level (measured
        // RMSE 0.0029, mean green 0.16% apart; the bound is 3x that). Off: no lookups. The
        // same bytes at 1 and 2 threads.
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let write = |name: &str, tables: &str| {
            let text = format!(
                "shadow_tables = {tables}\n[camera]\neye = [0.5, -0.6, 0.5]\ntarget = [0.5, 0.6, 0.0]\nwidth = 64\nheight = 48\n[[light]]\nkind = \"directional\"\ndirection = [-0.3, 0.5, -1.0]\nintensity = 2.0\n{}",
                on_plane("bush.obj", "height = 0.06\ntiles = [16.0, 16.0]\n")
            );
            std::fs::write(d.join(name), text).unwrap();
        };
        write("tables.toml", "true");
        write("walked.toml", "false");
        write("bad.toml", "\"yes\"");
        let (j1, a) = render_in(d, "tables.toml", "t1.exr", 1, &[]);
        let (_, b) = render_in(d, "tables.toml", "t2.exr", 2, &[]);
        assert!(a == b, "thread count changes the image");
        let (j0, _) = render_in(d, "walked.toml", "walked.exr", 2, &[]);
        let lookups = j1["shadow_lookups"].as_u64().unwrap();
        assert!(lookups > 0, "no shadow ray read a table: {j1}");
        assert_eq!(j0["shadow_lookups"], 0);
        assert!(j1["shadow_steps"].as_u64() < j0["shadow_steps"].as_u64());
        let read = |f: &str| vtex::render::image::read(&d.join(f)).expect("reads");
        let c = vtex::render::image::compare(&read("t1.exr"), &read("walked.exr")).expect("size");
        assert!(c.rmse < 0.009, "tables vs walk RMSE {}", c.rmse);
        let (gt, gw) = (c.mean_a[1], c.mean_b[1]);
        assert!((gt / gw - 1.0).abs() < 0.005, "mean green {gt} vs {gw}");
        assert_key_refused(d, "bad.toml", "\"yes\"");
    }

    #[test]
    fn shadow_lookup_reads_the_grounds_shadows_and_leaves_texel_points_alone() {
        // `shadow_lookup` is how shadow rays from opaque points (the base under the lawn) read
        // a level: without a base the trilinear and nearest pictures are the same bytes (texel
        // points' shadow rays read the nearest cells either way); with it the ground's shadows
        // change, by a fraction of their light (measured mean green 0.45% apart, RMSE 0.023
        // on this close view of thin blades), and "cubic" is refused.
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let write = |name: &str, lookup: &str, base: bool| {
            let text = format!(
                "shadow_lookup = \"{lookup}\"\n[camera]\neye = [0.5, 0.3, 1.2]\ntarget = [0.5, 0.5, 0.0]\nwidth = 48\nheight = 48\n[[light]]\nkind = \"directional\"\ndirection = [-0.5, 0.3, -0.6]\nintensity = 2.0\n{}",
                on_plane(
                    "lawn.obj",
                    &format!(
                        "cyclic = true\nbounds = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]\nheight = 0.15\ntiles = [3.0, 3.0]\nbase = {base}\nbase_color = [0.6, 0.5, 0.4]\n"
                    )
                )
            );
            std::fs::write(d.join(name), text).unwrap();
        };
        write("tri.toml", "trilinear", true);
        write("near.toml", "nearest", true);
        write("tri-bare.toml", "trilinear", false);
        write("near-bare.toml", "nearest", false);
        write("bad.toml", "cubic", true);
        let (_, a) = render_in(d, "tri-bare.toml", "a.exr", 2, &[]);
        let (_, b) = render_in(d, "near-bare.toml", "b.exr", 2, &[]);
        assert!(a == b, "texel points' shadows changed with shadow_lookup");
        let (_, t) = render_in(d, "tri.toml", "t.exr", 2, &[]);
        let (_, n) = render_in(d, "near.toml", "n.exr", 2, &[]);
        assert!(t != n, "the ground's shadows did not change");
        let read = |f: &str| vtex::render::image::read(&d.join(f)).expect("reads").pixels;
        let green = |f: &str| read(f).iter().map(|p| p[1] as f64).sum::<f64>();
        let (gt, gn) = (green("t.exr"), green("n.exr"));
        assert!((gt / gn - 1.0).abs() < 0.02, "mean green {gt} vs {gn}");
        assert_key_refused(d, "bad.toml", "cubic");
    }

    #[test]
    fn the_grounds_shadow_rays_stand_for_the_pixels_footprint_on_the_ground() {
        // A lawn seen low, its ground in the blades' shadows: a shadow ray from the ground
        // stands for the pixel's footprint there, `pi r^2 / (n . v)`, seen from the light
        // (`shadow_footprint = "surface"`, the default), not for the view cone's disc
        // ("cone"). Against the source triangles' image (`--reference`, 64 spp: the truth of
        // the pixel's average), the surface footprint's 1-spp image must be the closer
        // (measured: RMSE 0.0668 against 0.0754); the same bytes at 1 and 2 threads; "disc"
        // refused.
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let write = |name: &str, footprint: &str| {
            let text = format!(
                "shadow_footprint = \"{footprint}\"\n[camera]\neye = [0.2, -0.4, 0.25]\ntarget = [1.6, 2.4, 0.0]\nwidth = 64\nheight = 48\n[[light]]\nkind = \"directional\"\ndirection = [-0.4, 0.6, -1.0]\nintensity = 2.5\n{}",
                on_plane(
                    "lawn.obj",
                    "cyclic = true\nbounds = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]\nheight = 0.06\ntiles = [12.0, 12.0]\nbase = true\nbase_color = [0.6, 0.5, 0.4]\n"
                )
            );
            std::fs::write(d.join(name), text).unwrap();
        };
        write("surface.toml", "surface");
        write("cone.toml", "cone");
        write("bad.toml", "disc");
        let (_, s1) = render_in(d, "surface.toml", "s.exr", 1, &[]);
        let (_, s2) = render_in(d, "surface.toml", "s2.exr", 2, &[]);
        assert!(s1 == s2, "thread count changed the image");
        render_in(d, "cone.toml", "c.exr", 2, &[]);
        render_in(
            d,
            "surface.toml",
            "ref.exr",
            2,
            &["--reference", "--spp", "64"],
        );
        let read = |f: &str| vtex::render::image::read(&d.join(f)).expect("reads");
        let truth = read("ref.exr");
        let err = |f: &str| {
            vtex::render::image::compare(&read(f), &truth)
                .expect("same size")
                .rmse
        };
        let (surface, cone) = (err("s.exr"), err("c.exr"));
        assert!(
            surface < cone,
            "surface footprint {surface} against the cone's {cone}"
        );
        assert_key_refused(d, "bad.toml", "disc");
    }

    #[test]
    fn the_rays_tail_read_coarser_moves_each_pixel_by_under_a_tenth_of_its_light() {
        // Where less than `tail_lod` (0.1) of a view ray's light is left, the rest is read from
        // the nearest cells and a level coarser per decade. The walk up to there is the same, so
        // a pixel moves by at most 0.1 times the radiance of what lies behind that point, which
        // is bounded here by twice the brightest pixel (a margin for local radiance that no ray
        // sees first). Dense bushes seen low, so that rays reach it (measured: 0.033 against the
        // bound 0.12; the rule from the first step, tail_lod = 1, moves a pixel by 0.28).
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let write = |name: &str, tail: &str| {
            let text = format!(
                "tail_lod = {tail}\n[camera]\neye = [0.5, -0.6, 0.35]\ntarget = [0.5, 0.6, 0.0]\nwidth = 64\nheight = 48\n[[light]]\nkind = \"directional\"\ndirection = [-0.3, 0.5, -1.0]\nintensity = 2.0\n{}",
                on_plane("bush.obj", "height = 0.25\ntiles = [4.0, 4.0]\n")
            );
            std::fs::write(d.join(name), text).unwrap();
        };
        write("tail.toml", "0.1");
        write("exact.toml", "0");
        write("bad.toml", "1.5");
        let render =
            |scene: &str, out: &str, threads: usize| render_in(d, scene, out, threads, &[]).1;
        let (a, b) = (
            render("tail.toml", "t1.exr", 1),
            render("tail.toml", "t2.exr", 2),
        );
        assert!(a == b, "thread count changes the image");
        render("exact.toml", "exact.exr", 2);
        let read = |f: &str| vtex::render::image::read(&d.join(f)).expect("reads").pixels;
        let (t, e) = (read("t1.exr"), read("exact.exr"));
        let brightest = e
            .iter()
            .flat_map(|p| p.iter().take(3))
            .fold(0f32, |m, &x| m.max(x));
        let worst = (t.iter().zip(&e))
            .flat_map(|(p, q)| (0..3).map(move |c| (p[c] - q[c]).abs()))
            .fold(0f32, f32::max);
        assert!(worst > 0.0, "the tail rule never engaged");
        assert!(
            worst <= 0.1 * 2.0 * brightest,
            "a pixel moved by {worst}, the brightest is {brightest}"
        );
        assert_key_refused(d, "bad.toml", "tail_lod");
    }

    #[test]
    fn shell_level_of_detail_keeps_the_picture_and_leaves_the_reference_alone() {
        // The hill's 578 curved patches are a grid: a tree of merged shells, used where a node
        // is within a quarter of the cone's radius of its patches. The picture stays that of
        // the patches (a shift of a fraction of a footprint where a ray crosses a node: RMSE
        // well under the 1-spp error, which is about 0.03 here), the same at any thread count;
        // the reference traces the patches whatever `shell_lod` says.
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let write = |name: &str, lod: &str| {
            let text = format!(
                "shell_lod = {lod}\nbackground = [0.5, 0.6, 0.8]\n[camera]\neye = [1.0, -1.6, 1.1]\ntarget = [1.0, 0.6, 0.1]\nwidth = 64\nheight = 48\n[[light]]\nkind = \"directional\"\ndirection = [-0.3, 0.5, -1.0]\nintensity = 2.0\n[[texel]]\nmesh = \"{}\"\nsample = \"{}\"\nresolution = 16\ncyclic = true\nbounds = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]\nheight = 0.06\ntiles = [12.0, 12.0]\n",
                fixture("bases/hill.obj").display(),
                fixture("samples/lawn.obj").display()
            );
            std::fs::write(d.join(name), text).unwrap();
        };
        write("lod.toml", "0.25");
        write("off.toml", "0");
        write("bad.toml", "-1");
        let render = |scene: &str, out: &str, threads: usize, extra: &[&str]| {
            render_in(d, scene, out, threads, extra)
        };
        let (v, a) = render("lod.toml", "lod1.exr", 1, &[]);
        let (_, b) = render("lod.toml", "lod2.exr", 2, &[]);
        let (w, _) = render("off.toml", "off.exr", 2, &[]);
        assert!(a == b, "thread count changes the image");
        assert_eq!(v["shells"].as_u64(), Some(578));
        assert!(v["lod_shells"].as_u64().unwrap() > 100, "{v}");
        assert_eq!(w["lod_shells"].as_u64(), Some(0));
        let read = |f: &str| vtex::render::image::read(&d.join(f)).expect("reads").pixels;
        let (m, u) = (read("lod1.exr"), read("off.exr"));
        let sq: f64 = m
            .iter()
            .zip(&u)
            .flat_map(|(p, q)| (0..3).map(move |c| ((p[c] - q[c]) as f64).powi(2)))
            .sum();
        let rmse = (sq / (3 * m.len()) as f64).sqrt();
        assert!(
            rmse > 0.0 && rmse < 0.01,
            "with and without the tree: RMSE {rmse}"
        );
        let (_, r1) = render("lod.toml", "r1.exr", 2, &["--reference", "--spp", "2"]);
        let (_, r2) = render("off.toml", "r2.exr", 2, &["--reference", "--spp", "2"]);
        assert!(r1 == r2, "the reference depends on shell_lod");
        assert_key_refused(d, "bad.toml", "shell_lod");
    }

    #[test]
    fn render_reports_the_contract_keys_and_is_thread_independent() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let s = scene(d, "");
        let s = s.to_str().unwrap();
        let v = json(&vtex_in(
            d,
            &["render", s, "-o", "a.exr", "--json"],
            Some(1),
        ));
        for key in [
            "width",
            "height",
            "spp",
            "seconds",
            "primary_rays",
            "shadow_rays",
            "voxel_steps",
            "shadow_steps",
            "shading_points",
            "shells",
            "merged_shells",
            "lod_shells",
        ] {
            assert!(v.get(key).is_some(), "missing {key}");
        }
        // Shadow steps are part of all steps; a lit, shadowed texel has shading points.
        assert!(v["shadow_steps"].as_u64() <= v["voxel_steps"].as_u64());
        assert!(v["shading_points"].as_u64().unwrap() > 0);
        assert_eq!(
            (v["width"].as_u64(), v["height"].as_u64(), v["spp"].as_u64()),
            (Some(40), Some(30), Some(1))
        );
        assert_eq!(v["primary_rays"].as_u64(), Some(1200));
        assert!(
            vtex_in(d, &["render", s, "-o", "b.exr", "-q"], Some(2))
                .status
                .success()
        );
        assert!(std::fs::read(d.join("a.exr")).unwrap() == std::fs::read(d.join("b.exr")).unwrap());
        // Flags override the camera; PNG output; compare of an image with itself is exact.
        let v = json(&vtex(
            d,
            &[
                "render", s, "-o", "c.png", "--width", "20", "--height", "10", "--spp", "4",
                "--json",
            ],
        ));
        assert_eq!(
            (
                v["width"].as_u64(),
                v["spp"].as_u64(),
                v["primary_rays"].as_u64()
            ),
            (Some(20), Some(4), Some(800))
        );
        let c = json(&vtex(d, &["compare", "a.exr", "b.exr", "--json"]));
        for key in ["rmse", "psnr", "mae", "flip"] {
            assert!(c.get(key).is_some(), "missing {key}");
        }
        assert_eq!(c["rmse"].as_f64(), Some(0.0));
        // The reference render of the same scene runs and differs from the volume, but not wildly.
        assert!(
            vtex(
                d,
                &[
                    "render",
                    s,
                    "-o",
                    "r.exr",
                    "--reference",
                    "--spp",
                    "4",
                    "-q"
                ]
            )
            .status
            .success()
        );
        let c = json(&vtex(d, &["compare", "a.exr", "r.exr", "--json"]));
        let rmse = c["rmse"].as_f64().unwrap();
        assert!(rmse > 0.0 && rmse < 0.3, "{rmse}");
        // Sizes must match.
        let out = vtex(d, &["compare", "a.exr", "c.png"]);
        assert_eq!(out.status.code(), Some(2));
    }

    #[test]
    fn compare_writes_a_signed_difference_map() {
        // A is brighter by 0.1 on the left half, darker by 0.05 on the right: at gain 2 the map
        // is 0.2 red on the left and 0.1 blue on the right (EXR keeps the values exactly).
        use vtex::render::{image, trace::Image};
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let (w, h) = (10u32, 6u32);
        let b = Image {
            width: w,
            height: h,
            pixels: (0..w * h)
                .map(|i| [0.3, 0.4 + (i % 7) as f32 * 0.01, 0.5])
                .collect(),
        };
        let mut a = b.clone();
        for (i, p) in a.pixels.iter_mut().enumerate() {
            let delta = if (i as u32 % w) < w / 2 { 0.1 } else { -0.05 };
            p.iter_mut().for_each(|c| *c += delta);
        }
        image::write(&d.join("a.exr"), &a).unwrap();
        image::write(&d.join("b.exr"), &b).unwrap();
        let out = vtex(
            d,
            &[
                "--json",
                "compare",
                "a.exr",
                "b.exr",
                "--diff",
                "d.exr",
                "--diff-scale",
                "2",
            ],
        );
        assert!(out.status.success(), "{}", stderr(&out));
        assert_eq!(json(&out)["diff"], "d.exr");
        let map = image::read(&d.join("d.exr")).unwrap();
        for (i, p) in map.pixels.iter().enumerate() {
            let want = if (i as u32 % w) < w / 2 {
                [0.2, 0.0, 0.0]
            } else {
                [0.0, 0.0, 0.1]
            };
            for k in 0..3 {
                assert!((p[k] - want[k]).abs() < 1e-5, "pixel {i}: {p:?}");
            }
        }
        let bad = vtex(d, &["compare", "a.exr", "b.exr", "--diff", "d.tiff"]);
        assert_eq!(bad.status.code(), Some(2));
        assert!(!d.join("d.tiff").exists());
    }

    #[test]
    fn bad_scenes_are_refused_with_a_place() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let good = scene(d, "");
        let g = good.to_str().unwrap();
        std::fs::write(d.join("syntax.toml"), "[camera\neye = [0, 0, 0]\n").unwrap();
        std::fs::write(d.join("unknown.toml"), "[camera]\neye = [0.0, 0.0, 1.0]\ntarget = [0.0, 0.0, 0.0]\nup = [0.0, 1.0, 0.0]\nzoom = 3\n").unwrap();
        std::fs::write(d.join("missing.toml"), "[camera]\neye = [0.0, 0.0, 1.0]\ntarget = [0.0, 0.0, 0.0]\nup = [0.0, 1.0, 0.0]\n[[texel]]\npatches = \"nope.vpatch\"\n").unwrap();
        std::fs::write(d.join("light.toml"), "[camera]\neye = [0.0, 0.0, 1.0]\ntarget = [0.0, 0.0, 0.0]\nup = [0.0, 1.0, 0.0]\n[[light]]\nkind = \"spot\"\n").unwrap();
        std::fs::write(d.join("skip.toml"), "shadow_skip = -1.0\n[camera]\neye = [0.0, 0.0, 1.0]\ntarget = [0.0, 0.0, 0.0]\nup = [0.0, 1.0, 0.0]\n").unwrap();
        std::fs::write(d.join("lookup.toml"), "lookup = \"cubic\"\n[camera]\neye = [0.0, 0.0, 1.0]\ntarget = [0.0, 0.0, 0.0]\nup = [0.0, 1.0, 0.0]\n").unwrap();
        let cases: &[(&[&str], &str)] = &[
            (&["render", "syntax.toml", "-o", "o.png"], "syntax.toml:"),
            (&["render", "skip.toml", "-o", "o.png"], "shadow_skip -1"),
            (
                &["render", "lookup.toml", "-o", "o.png"],
                "lookup.toml:1: unknown variant `cubic`",
            ),
            (&["render", "unknown.toml", "-o", "o.png"], "zoom"),
            (&["render", "missing.toml", "-o", "o.png"], "nope.vpatch"),
            (&["render", "light.toml", "-o", "o.png"], "spot"),
            (&["render", "absent.toml", "-o", "o.png"], "absent.toml"),
            (
                &["render", g, "-o", "o.tiff"],
                "output must end in .png or .exr (got .tiff)",
            ),
            (&["render", g, "-o", "o.png", "--spp", "0"], "spp"),
        ];
        for (args, needle) in cases {
            let out = vtex(d, args);
            assert_eq!(out.status.code(), Some(2), "{args:?}: {}", stderr(&out));
            let e = stderr(&out);
            assert!(
                e.starts_with("vtex: error: ") && e.contains(needle),
                "{args:?}: {e}"
            );
        }
        assert!(!d.join("o.png").exists());
    }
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

mod hardening {
    use super::*;

    fn lawn_texel(d: &Path) -> PathBuf {
        bake_lawn(d, "16", &["--cyclic"])
    }

    #[test]
    fn an_output_naming_an_input_is_refused_and_the_input_kept() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        std::fs::copy(fixture("samples/lawn.obj"), d.join("same.obj")).expect("copy");
        std::fs::copy(fixture("bases/hill.obj"), d.join("hill.obj")).expect("copy");
        let obj = std::fs::read(d.join("same.obj")).expect("read");
        std::os::unix::fs::symlink(d.join("same.obj"), d.join("alias.vleaf")).expect("link");
        lawn_texel(d);
        let vtex_bytes = std::fs::read(d.join("t.vtex")).expect("read");
        let out = vtex(d, &["voxelize", "same.obj", "-r", "16", "-o", "t.vleaf"]);
        assert!(out.status.success(), "{}", stderr(&out));
        let leaves = std::fs::read(d.join("t.vleaf")).expect("read");
        // Images to compare.
        let scene = d.join("s.toml");
        std::fs::write(&scene, "[camera]\neye = [0.0, -3.0, 1.0]\ntarget = [0.0, 0.0, 0.0]\nwidth = 8\nheight = 8\n[[mesh]]\npath = \"hill.obj\"\n[[light]]\nkind = \"directional\"\ndirection = [0.0, 0.0, -1.0]\n").expect("write");
        for name in ["a.png", "b.png"] {
            let out = vtex(d, &["render", "s.toml", "-o", name]);
            assert!(out.status.success(), "{}", stderr(&out));
        }
        let png = std::fs::read(d.join("a.png")).expect("read");
        let cases: &[(&[&str], &str)] = &[
            (
                &["voxelize", "same.obj", "-o", "same.obj"],
                "must end in .vleaf",
            ),
            (
                &["voxelize", "same.obj", "-o", "alias.vleaf"],
                "refusing to overwrite an input",
            ),
            (
                &["voxelize", "./same.obj", "-o", "./alias.vleaf"],
                "refusing to overwrite an input",
            ),
            (&["filter", "t.vleaf", "-o", "t.vleaf"], "must end in .vtex"),
            (&["bake", "same.obj", "-o", "same.obj"], "must end in .vtex"),
            (
                &[
                    "map", "hill.obj", "--texel", "t.vtex", "--height", "0.1", "-o", "t.vtex",
                ],
                "must end in .vpatch",
            ),
            (
                &["compare", "a.png", "b.png", "--diff", "./a.png"],
                "refusing to overwrite an input",
            ),
            (
                &["compare", "a.png", "b.png", "--diff", "b.png"],
                "refusing to overwrite an input",
            ),
            (
                &["render", "s.toml", "-o", "s.toml"],
                "must end in .png or .exr",
            ),
        ];
        for (args, needle) in cases {
            assert_refused(&vtex_capped(d, args), needle);
        }
        assert_eq!(std::fs::read(d.join("same.obj")).expect("read"), obj);
        assert_eq!(std::fs::read(d.join("t.vtex")).expect("read"), vtex_bytes);
        assert_eq!(std::fs::read(d.join("t.vleaf")).expect("read"), leaves);
        assert_eq!(std::fs::read(d.join("a.png")).expect("read"), png);
    }

    #[test]
    fn outputs_are_checked_before_any_work() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        std::fs::create_dir(d.join("folder.vleaf")).expect("mkdir");
        let lawn = fixture("samples/lawn.obj");
        let lawn = lawn.to_str().unwrap();
        let scene = fixture("scenes/lawn.toml");
        let scene = scene.to_str().unwrap();
        let cases: &[(&[&str], &str)] = &[
            // A reference render at 256 spp would take minutes: refused at once.
            (
                &[
                    "render",
                    scene,
                    "--reference",
                    "--spp",
                    "256",
                    "-o",
                    "nodir/x.exr",
                ],
                "folder nodir does not exist",
            ),
            (&["voxelize", lawn, "-o", "folder.vleaf"], "is a folder"),
            (&["voxelize", lawn, "-o", "nodir/x.vleaf"], "does not exist"),
            (&["bake", lawn, "-o", "x.vleaf"], "must end in .vtex"),
            (
                &["render", scene, "-o", "x.png", "--depfile", "nodir/x.d"],
                "does not exist",
            ),
        ];
        for (args, needle) in cases {
            assert_refused(&vtex_capped(d, args), needle);
        }
        let left: Vec<_> = std::fs::read_dir(d)
            .expect("dir")
            .flatten()
            .map(|e| e.file_name())
            .collect();
        assert_eq!(left.len(), 1, "nothing written: {left:?}");
    }

    #[test]
    fn a_corrupt_texel_is_refused_by_map_and_inspect_reports_its_state() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let texel = lawn_texel(d);
        let hill = fixture("bases/hill.obj");
        let hill = hill.to_str().unwrap();
        let mut bytes = std::fs::read(&texel).expect("read");
        let mut bad = bytes.clone();
        let at = bad.len() - 10;
        bad[at] ^= 0x40;
        std::fs::write(d.join("bad.vtex"), &bad).expect("write");
        assert_refused(
            &vtex(
                d,
                &[
                    "map", hill, "--texel", "bad.vtex", "--height", "0.1", "-o", "h.vpatch",
                ],
            ),
            "checksum mismatch",
        );
        assert!(!d.join("h.vpatch").exists());
        let out = vtex(
            d,
            &[
                "map", hill, "--texel", "t.vtex", "--height", "0.1", "-o", "h.vpatch",
            ],
        );
        assert!(out.status.success(), "{}", stderr(&out));
        let status =
            |d: &Path| json(&vtex(d, &["inspect", "h.vpatch", "--json"]))["texel_status"].clone();
        assert_eq!(status(d), "ok");
        bytes.push(0);
        std::fs::write(&texel, &bytes).expect("write");
        assert_eq!(status(d), "changed");
        std::fs::remove_file(&texel).expect("rm");
        assert_eq!(status(d), "missing");
        // Rendering names the patch set whose texel is gone.
        std::fs::write(d.join("s.toml"), "[camera]\neye = [0.0, -3.0, 1.0]\ntarget = [0.0, 0.0, 0.0]\n[[texel]]\npatches = \"h.vpatch\"\n").expect("write");
        assert_refused(
            &vtex_capped(d, &["render", "s.toml", "-o", "x.png"]),
            "h.vpatch:section TEXL: its texel",
        );
    }

    #[test]
    fn devices_and_pipes_are_not_read() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        std::os::unix::fs::symlink("/dev/zero", d.join("zero.obj")).expect("link");
        std::os::unix::fs::symlink("/dev/zero", d.join("zero.toml")).expect("link");
        let fifo = d.join("pipe.obj");
        let made = Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .expect("mkfifo runs");
        assert!(made.success());
        assert_refused(
            &vtex_capped(d, &["voxelize", "zero.obj", "-o", "x.vleaf"]),
            "not a regular file",
        );
        assert_refused(
            &vtex_capped(d, &["voxelize", "pipe.obj", "-o", "x.vleaf"]),
            "not a regular file",
        );
        assert_refused(
            &vtex_capped(d, &["render", "zero.toml", "-o", "x.png"]),
            "not a regular file",
        );
        // A patch set whose texel path names a device.
        let plane = fixture("bases/plane.obj");
        bake_lawn(d, "8", &[]);
        assert!(
            vtex(
                d,
                &[
                    "map",
                    plane.to_str().unwrap(),
                    "--texel",
                    "t.vtex",
                    "--height",
                    "0.1",
                    "-o",
                    "p.vpatch"
                ]
            )
            .status
            .success()
        );
        let mut set = vtex::format::vpatch::decode(
            Path::new("p"),
            &std::fs::read(d.join("p.vpatch")).expect("read"),
        )
        .expect("decodes");
        set.texel.path = "/dev/zero".into();
        std::fs::write(
            d.join("p.vpatch"),
            vtex::format::vpatch::encode(&set).expect("encodes"),
        )
        .expect("write");
        std::fs::write(d.join("s.toml"), "[camera]\neye = [0.5, -1.0, 1.0]\ntarget = [0.5, 0.5, 0.0]\n[[texel]]\npatches = \"p.vpatch\"\n").expect("write");
        assert_refused(
            &vtex_capped(d, &["render", "s.toml", "-o", "x.png"]),
            "p.vpatch:section TEXL: its texel: /dev/zero: not a regular file",
        );
        // An OBJ whose material library is a link to a device: outside the asset's folder, so
        // refused; with --allow-outside, a warning, the default colours, no hang.
        std::fs::write(
            d.join("m.obj"),
            "mtllib zero.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
        )
        .expect("write");
        std::os::unix::fs::symlink("/dev/zero", d.join("zero.mtl")).expect("link");
        assert_refused(
            &vtex_capped(d, &["voxelize", "m.obj", "-r", "4", "-o", "m.vleaf"]),
            "mtllib \"zero.mtl\" leaves the asset's folder",
        );
        let out = vtex_capped(
            d,
            &[
                "voxelize",
                "m.obj",
                "-r",
                "4",
                "-o",
                "m.vleaf",
                "--allow-outside",
            ],
        );
        assert!(out.status.success(), "{}", stderr(&out));
        assert!(
            stderr(&out).contains("not a regular file"),
            "{}",
            stderr(&out)
        );
    }

    /// A glTF with one triangle in a base64 buffer and the given nodes and buffer URI.
    fn gltf(nodes: &str, scene_nodes: &str, uri: &str, position: u32) -> String {
        format!(
            r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":{scene_nodes}}}],"nodes":{nodes},
"meshes":[{{"primitives":[{{"attributes":{{"POSITION":{position}}}}}]}}],
"buffers":[{{"byteLength":36,"uri":"{uri}"}}],
"bufferViews":[{{"buffer":0,"byteLength":36}}],
"accessors":[{{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[1,1,0]}}]}}"#
        )
    }

    const TRIANGLE: &str =
        "data:application/octet-stream;base64,AAAAAAAAAAAAAAAAAACAPwAAAAAAAAAAAAAAAAAAgD8AAAAA";

    #[test]
    fn hostile_gltf_files_are_refused_without_panics_or_bombs() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        std::fs::write(
            d.join("ok.gltf"),
            gltf(r#"[{"mesh":0}]"#, "[0]", TRIANGLE, 0),
        )
        .expect("write");
        let out = vtex_capped(d, &["voxelize", "ok.gltf", "-r", "4", "-o", "ok.vleaf"]);
        assert!(
            out.status.success(),
            "the control file loads: {}",
            stderr(&out)
        );
        // 41 levels, each listing its child twice: 2^40 placed triangles.
        let mut nodes: Vec<String> = (0..40)
            .map(|k| format!(r#"{{"children":[{},{}]}}"#, k + 1, k + 1))
            .collect();
        nodes.push(r#"{"mesh":0}"#.into());
        let bomb = format!("[{}]", nodes.join(","));
        std::fs::write(d.join("bomb.gltf"), gltf(&bomb, "[0]", TRIANGLE, 0)).expect("write");
        // 3000 children of one node, each with the same 3000 children: 9 M placed nodes.
        let wide = |to: usize| format!("[{}]", vec![to.to_string(); 3000].join(","));
        let nodes = format!(
            r#"[{{"children":{}}},{{"children":{}}},{{"mesh":0}}]"#,
            wide(1),
            wide(2)
        );
        std::fs::write(d.join("wide.gltf"), gltf(&nodes, "[0]", TRIANGLE, 0)).expect("write");
        std::fs::write(
            d.join("index.gltf"),
            gltf(r#"[{"mesh":0}]"#, "[0]", TRIANGLE, 7),
        )
        .expect("write");
        std::fs::write(
            d.join("percent.gltf"),
            gltf(r#"[{"mesh":0}]"#, "[0]", "a%zzb.bin", 0),
        )
        .expect("write");
        std::fs::write(
            d.join("absolute.gltf"),
            gltf(r#"[{"mesh":0}]"#, "[0]", "/etc/passwd", 0),
        )
        .expect("write");
        std::fs::write(
            d.join("escape.gltf"),
            gltf(r#"[{"mesh":0}]"#, "[0]", "../x.bin", 0),
        )
        .expect("write");
        std::fs::write(
            d.join("device.gltf"),
            gltf(r#"[{"mesh":0}]"#, "[0]", "zero.bin", 0),
        )
        .expect("write");
        std::os::unix::fs::symlink("/dev/zero", d.join("zero.bin")).expect("link");
        std::fs::write(
            d.join("missing.gltf"),
            gltf(r#"[{"mesh":0}]"#, "[0]", "gone.bin", 0),
        )
        .expect("write");
        let cases: &[(&str, &str)] = &[
            ("bomb.gltf", "more than the limits"),
            ("wide.gltf", "places 9003001 nodes"),
            (
                "index.gltf",
                "mesh 0 primitive 0: POSITION accessor 7 does not exist",
            ),
            ("percent.gltf", "invalid percent-encoding"),
            ("absolute.gltf", "absolute path"),
            ("escape.gltf", "leaves the asset's folder"),
            ("device.gltf", "\"zero.bin\" leaves the asset's folder"),
            ("missing.gltf", "gone.bin: no such file"),
        ];
        for (file, needle) in cases {
            assert_refused(
                &vtex_capped(d, &["voxelize", file, "-o", "x.vleaf"]),
                needle,
            );
        }
        // Allowed outside, the device is still no regular file.
        assert_refused(
            &vtex_capped(
                d,
                &[
                    "voxelize",
                    "device.gltf",
                    "-o",
                    "x.vleaf",
                    "--allow-outside",
                ],
            ),
            "not a regular file",
        );
        assert!(!d.join("x.vleaf").exists());
    }

    #[test]
    fn forged_counts_and_decompression_bombs_are_refused_before_allocating() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let lawn = fixture("samples/lawn.obj");
        let out = vtex(
            d,
            &[
                "voxelize",
                lawn.to_str().unwrap(),
                "-r",
                "16",
                "-o",
                "l.vleaf",
            ],
        );
        assert!(out.status.success(), "{}", stderr(&out));
        bake_lawn(d, "16", &[]);
        let leaves = std::fs::read(d.join("l.vleaf")).expect("read");
        let texel = std::fs::read(d.join("t.vtex")).expect("read");
        // A checksum-valid 512^3 leaves file claiming every voxel (134 M leaves, ~15 GiB).
        let mut forged = leaves.clone();
        forged[28..32].copy_from_slice(&512u32.to_le_bytes());
        forged[32..40].copy_from_slice(&(512u64 * 512 * 512).to_le_bytes());
        vtex::format::container::reseal(&mut forged);
        std::fs::write(d.join("full.vleaf"), &forged).expect("write");
        // A checksum-valid 512^3 texel claiming a full octree.
        let mut forged = texel.clone();
        forged[28..32].copy_from_slice(&512u32.to_le_bytes());
        forged[32..36].copy_from_slice(&10u32.to_le_bytes());
        forged[36..44].copy_from_slice(&(512u64 * 512 * 512).to_le_bytes());
        vtex::format::container::reseal(&mut forged);
        std::fs::write(d.join("full.vtex"), &forged).expect("write");
        // A zstd bomb: 256 MiB of zeros (a few KiB stored) as the key section of 10 leaves.
        let zeros = vec![0u8; 256 << 20];
        let fixed = {
            let mut f = leaves[28..28 + vtex::format::leaves::FIXED_BYTES].to_vec();
            f[4..12].copy_from_slice(&10u64.to_le_bytes());
            f
        };
        let bomb = vtex::format::container::Writer {
            magic: vtex::format::leaves::MAGIC,
            version: vtex::format::leaves::VERSION,
            flags: 0,
            fixed,
            sections: vec![(*b"KEYS", &zeros)],
        }
        .to_bytes()
        .expect("encodes");
        assert!(
            bomb.len() < 1 << 20,
            "the bomb is small: {} bytes",
            bomb.len()
        );
        std::fs::write(d.join("bomb.vleaf"), &bomb).expect("write");
        let cases: &[(&[&str], &str)] = &[
            (
                &["filter", "full.vleaf", "-o", "x.vtex"],
                "raise it with --max-memory",
            ),
            (&["inspect", "full.vleaf"], "raise it with --max-memory"),
            (&["inspect", "full.vtex"], "raise it with --max-memory"),
            (
                &["filter", "bomb.vleaf", "-o", "x.vtex"],
                "section KEYS, offset",
            ),
            (
                &["filter", "bomb.vleaf", "-o", "x.vtex"],
                "declares 268435456 bytes; the header allows at most 50",
            ),
        ];
        for (args, needle) in cases {
            assert_refused(&vtex_capped(d, args), needle);
        }
        assert!(!d.join("x.vtex").exists());
    }

    #[test]
    fn cpu_bombs_are_refused() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let plane = fixture("bases/plane.obj");
        let plane = plane.to_str().unwrap();
        bake_lawn(d, "8", &[]);
        let cases: &[(&[&str], &str)] = &[
            (
                &[
                    "map", plane, "--texel", "t.vtex", "--height", "1e39", "-o", "p.vpatch",
                ],
                "--height 1e39: at most",
            ),
            (
                &[
                    "map",
                    plane,
                    "--texel",
                    "t.vtex",
                    "--height",
                    "0.1",
                    "--tiles",
                    "1e39,1e39",
                    "-o",
                    "p.vpatch",
                ],
                "at most 1e6 per unit",
            ),
            (
                &[
                    "map", plane, "--texel", "t.vtex", "--height", "0.1", "--tiles", "5000,1",
                    "-o", "p.vpatch",
                ],
                "span more than 4096 tiles",
            ),
        ];
        for (args, needle) in cases {
            assert_refused(&vtex_capped(d, args), needle);
        }
        assert!(!d.join("p.vpatch").exists());
        // A patch set whose texture coordinates were forged to 3.4e38 (valid checksums).
        let out = vtex(
            d,
            &[
                "map", plane, "--texel", "t.vtex", "--height", "0.1", "-o", "p.vpatch",
            ],
        );
        assert!(out.status.success(), "{}", stderr(&out));
        let set = vtex::format::vpatch::decode(
            Path::new("p.vpatch"),
            &std::fs::read(d.join("p.vpatch")).expect("read"),
        )
        .expect("decodes");
        let mut forged = set.clone();
        forged.patches.patches[0].st[2] = glam::DVec2::splat(3.4e38);
        let bytes = vtex::format::vpatch::encode(&forged).expect("encodes");
        std::fs::write(d.join("p.vpatch"), bytes).expect("write");
        std::fs::write(d.join("s.toml"), "[camera]\neye = [0.5, -1.0, 1.0]\ntarget = [0.5, 0.5, 0.0]\nwidth = 24\nheight = 24\n[[texel]]\npatches = \"p.vpatch\"\n").expect("write");
        assert_refused(
            &vtex_capped(d, &["render", "s.toml", "-o", "x.png"]),
            "section TEXC",
        );
        // 8100 coincident copies of one shell.
        let mut forged = set.clone();
        let p = &mut forged.patches;
        for _ in 0..8100 {
            p.patches.push(p.patches[0]);
            p.faces.push(p.faces[0]);
            p.flags.push(p.flags[0]);
        }
        let bytes = vtex::format::vpatch::encode(&forged).expect("encodes");
        std::fs::write(d.join("p.vpatch"), bytes).expect("write");
        assert_refused(
            &vtex_capped(d, &["render", "s.toml", "-o", "x.png"]),
            "patches have the same corners",
        );
        // 16384 x 16384 at 65536 spp would never finish: refused, unless the limit is raised.
        std::fs::write(
            d.join("e.toml"),
            "[camera]\neye = [0.5, -1.0, 1.0]\ntarget = [0.5, 0.5, 0.0]\n",
        )
        .expect("write");
        assert_refused(
            &vtex(
                d,
                &[
                    "render", "e.toml", "-o", "x.png", "--width", "16384", "--height", "16384",
                    "--spp", "65536",
                ],
            ),
            "raise it with --max-samples",
        );
        let out = vtex(
            d,
            &[
                "render",
                "e.toml",
                "-o",
                "x.png",
                "--width",
                "64",
                "--height",
                "64",
                "--spp",
                "4",
                "--max-samples",
                "16384",
            ],
        );
        assert!(out.status.success(), "{}", stderr(&out));
        assert_refused(
            &vtex(
                d,
                &[
                    "render",
                    "e.toml",
                    "-o",
                    "y.png",
                    "--width",
                    "64",
                    "--height",
                    "64",
                    "--spp",
                    "5",
                    "--max-samples",
                    "16384",
                ],
            ),
            "more than the limit of 16384",
        );
    }

    /// The exact first (and only) line of stderr and the exit code, for one bad input of each
    /// class: what a build script sees.
    #[test]
    fn every_error_class_gives_its_exact_line() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let write = |name: &str, text: &str| std::fs::write(d.join(name), text).expect("write");
        std::fs::copy(fixture("bases/plane.obj"), d.join("p.obj")).expect("copy");
        std::fs::create_dir(d.join("dir.obj")).expect("mkdir");
        write("syn.toml", "[camera\neye = 1\n");
        write(
            "kind.toml",
            "[camera]\neye = [0.0, -1.0, 1.0]\ntarget = [0.0, 0.0, 0.0]\n\n[[light]]\nkind = \"directonal\"\ndirection = [0.0, 0.0, -1.0]\n",
        );
        write(
            "nodir.toml",
            "[camera]\neye = [0.0, -1.0, 1.0]\ntarget = [0.0, 0.0, 0.0]\n[[light]]\nkind = \"directional\"\n",
        );
        write(
            "cam.toml",
            "[camera]\neye = [0.0, 0.0, 1.0]\ntarget = [0.0, 0.0, 1.0]\n",
        );
        write(
            "res.toml",
            "[camera]\neye = [0.0, -1.0, 1.0]\ntarget = [0.0, 0.0, 0.0]\n[[texel]]\nmesh = \"p.obj\"\nsample = \"p.obj\"\nresolution = 3\nheight = 0.1\n",
        );
        write("esc.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n");
        write(
            "m.toml",
            "[bake.a]\ninput = \"p.obj\"\noutput = \"a.vtex\"\nrule = \"best\"\n",
        );
        let cases: &[(&[&str], &str)] = &[
            (
                &["render", "syn.toml", "-o", "x.png"],
                "vtex: error: syn.toml:1: invalid table header: expected `.`, `]`",
            ),
            (
                &["render", "kind.toml", "-o", "x.png"],
                "vtex: error: kind.toml:5: light 0: unknown kind \"directonal\": expected \"directional\" or \"point\"",
            ),
            (
                &["render", "nodir.toml", "-o", "x.png"],
                "vtex: error: nodir.toml:4: light 0: a directional light needs `direction`",
            ),
            (
                &["render", "cam.toml", "-o", "x.png"],
                "vtex: error: cam.toml:1: camera: eye equals target, or up is parallel to the view",
            ),
            (
                &["render", "res.toml", "-o", "x.png"],
                "vtex: error: res.toml:4: texel 0: resolution 3 is not a power of two from 1 to 1024",
            ),
            (
                &["render", "gone.toml", "-o", "x.png"],
                "vtex: error: gone.toml: no such file",
            ),
            (
                &["voxelize", "p.obj", "-r", "3", "-o", "x.vleaf"],
                "vtex: error: --resolution 3 is not a power of two from 1 to 1024",
            ),
            (
                &["voxelize", "dir.obj", "-o", "x.vleaf"],
                "vtex: error: dir.obj: is a folder, expected a file",
            ),
            (
                &["voxelize", "gone.obj", "-o", "x.vleaf"],
                "vtex: error: gone.obj: no such file",
            ),
            (
                &["voxelize", "esc.obj", "-o", "x.vleaf"],
                "vtex: error: esc.obj:4: face vertex index out of bounds",
            ),
            (
                &["voxelize", "p.obj", "-o", "x.vtex"],
                "vtex: error: x.vtex: output must end in .vleaf (got .vtex)",
            ),
            (
                &["filter", "gone.vleaf", "-o", "x.vtex"],
                "vtex: error: gone.vleaf: no such file",
            ),
            (
                &[
                    "map",
                    "p.obj",
                    "--texel",
                    "gone.vtex",
                    "--height",
                    "0.1",
                    "-o",
                    "x.vpatch",
                ],
                "vtex: error: gone.vtex: no such file",
            ),
            (
                &[
                    "map",
                    "p.obj",
                    "--texel",
                    "gone.vtex",
                    "--height",
                    "-1",
                    "-o",
                    "x.vpatch",
                ],
                "vtex: error: --height -1: expected a finite number > 0",
            ),
            (
                &["compare", "gone.png", "gone.exr"],
                "vtex: error: gone.png: no such file",
            ),
            (
                &["build", "m.toml"],
                "vtex: error: m.toml:4: step \"a\": unknown variant `best`, expected one of `sggx-reproject`, `sggx`, `neyret`",
            ),
            (
                &["build", "gone.toml"],
                "vtex: error: gone.toml: no such file",
            ),
            (
                &["voxelize", "p.obj", "-o", "x.vleaf", "--frobnicate"],
                "vtex: error: unexpected argument '--frobnicate' found (see vtex --help)",
            ),
        ];
        for (args, want) in cases {
            let out = vtex_capped(d, args);
            assert_eq!(out.status.code(), Some(2), "{args:?}: {}", stderr(&out));
            assert_eq!(stderr(&out), format!("{want}\n"), "{args:?}");
        }
        // A path from a file with a terminal escape and 1 MiB long: escaped, and shortened.
        let long = format!("\u{1b}[31m{}.vpatch", "x".repeat(1 << 20));
        write(
            "long.toml",
            &format!(
                "[camera]\neye = [0.0, -1.0, 1.0]\ntarget = [0.0, 0.0, 0.0]\n[[texel]]\npatches = \"{}\"\n",
                long.replace('\u{1b}', "\\u001b")
            ),
        );
        let out = vtex_capped(d, &["render", "long.toml", "-o", "x.png"]);
        assert_eq!(out.status.code(), Some(2));
        let err = stderr(&out);
        assert_eq!(err.lines().count(), 1);
        assert!(err.len() < 600, "{} bytes", err.len());
        assert!(
            !err.contains('\u{1b}') && err.contains("\\u{1b}[31m"),
            "{err}"
        );
        // A box that misses the mesh: a warning, and a zero area printed as 0, not -0.
        let out = vtex(
            d,
            &[
                "voxelize",
                "p.obj",
                "-r",
                "8",
                "--bounds",
                "5,5,5,6,6,6",
                "-o",
                "e.vleaf",
                "--json",
            ],
        );
        assert_eq!(
            stderr(&out),
            "vtex: warning: p.obj: none of its 2 triangles lies inside the box: the texel is empty\n"
        );
        assert_eq!(
            json(&out)["area"].as_f64().map(f64::is_sign_negative),
            Some(false)
        );
        // --quiet: nothing but errors, in every subcommand.
        for args in [
            &[
                "voxelize",
                "p.obj",
                "-r",
                "8",
                "--bounds",
                "5,5,5,6,6,6",
                "-o",
                "q.vleaf",
                "-q",
            ][..],
            &["inspect", "q.vleaf", "-q"][..],
        ] {
            let out = vtex(d, args);
            assert!(out.status.success(), "{}", stderr(&out));
            assert!(
                out.stdout.is_empty() && out.stderr.is_empty(),
                "{args:?} printed"
            );
        }
    }

    #[test]
    fn usage_errors_are_one_line() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        assert_refused(&vtex_capped(d, &["voxelize"]), "required");
        assert_refused(&vtex_capped(d, &["frobnicate"]), "frobnicate");
        assert_refused(
            &vtex(
                d,
                &["voxelize", "x.obj", "-o", "x.vleaf", "--bounds", "1,2"],
            ),
            "expected 6 comma-separated numbers, got 2",
        );
        let help = vtex(d, &["--help"]);
        assert_eq!(help.status.code(), Some(0));
    }
}

mod build {
    use super::*;

    /// A manifest over two texels (lawn, hair), each baked, mapped on the plane and rendered, and
    /// a montage of both renders; inputs are copied into the folder so tests can edit them.
    fn pipeline(d: &Path, lawn_resolution: u32) {
        for (from, to) in [
            ("samples/lawn.obj", "lawn.obj"),
            ("samples/lawn.mtl", "lawn.mtl"),
            ("samples/hair.obj", "hair.obj"),
            ("samples/hair.mtl", "hair.mtl"),
            ("bases/plane.obj", "plane.obj"),
        ] {
            if !d.join(to).exists() {
                std::fs::copy(fixture(from), d.join(to)).expect("copy");
            }
        }
        let scene = |patches: &str| {
            format!(
                "camera = {{ eye = [0.5, -1.0, 1.2], target = [0.5, 0.5, 0.0], width = 24, height = 24 }}\n\
                 light = [{{ kind = \"directional\", direction = [-0.3, 0.5, -1.0] }}]\n\
                 texel = [{{ patches = \"@{patches}\" }}]\n"
            )
        };
        let text = format!(
            "[bake.lawn]\ninput = \"lawn.obj\"\noutput = \"out/lawn.vtex\"\nresolution = {lawn_resolution}\ncyclic = true\nbounds = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]\n\n\
             [bake.hair]\ninput = \"hair.obj\"\noutput = \"out/hair.vtex\"\nresolution = 16\ncyclic = true\n\n\
             [map.lawn_plane]\ninput = \"plane.obj\"\ntexel = \"@lawn\"\noutput = \"out/lawn.vpatch\"\nheight = 0.2\ntiles = [2.0, 2.0]\n\n\
             [map.hair_plane]\ninput = \"plane.obj\"\ntexel = \"@hair\"\noutput = \"out/hair.vpatch\"\nheight = 0.2\n\n\
             [render.lawn_view]\noutput = \"img/lawn.png\"\n[render.lawn_view.scene]\n{}\n\
             [render.hair_view]\noutput = \"img/hair.png\"\n[render.hair_view.scene]\n{}\n\
             [montage.both]\ninputs = [\"@lawn_view\", \"@hair_view\"]\noutput = \"img/both.png\"\n",
            scene("lawn_plane"),
            scene("hair_plane")
        );
        std::fs::write(d.join("vtex.toml"), text).expect("write");
    }

    /// Run `vtex build --json` in `d`; the report, and which steps ran.
    fn build(d: &Path, extra: &[&str]) -> (Value, Vec<String>) {
        let mut args = vec!["build", "--json"];
        args.extend_from_slice(extra);
        let v = json(&vtex(d, &args));
        let ran = v["steps"]
            .as_array()
            .expect("steps")
            .iter()
            .filter(|s| s["status"] == "ran")
            .map(|s| s["name"].as_str().unwrap_or("").to_string())
            .collect();
        (v, ran)
    }

    const OUTPUTS: [&str; 7] = [
        "out/lawn.vtex",
        "out/hair.vtex",
        "out/lawn.vpatch",
        "out/hair.vpatch",
        "img/lawn.png",
        "img/hair.png",
        "img/both.png",
    ];

    fn outputs(d: &Path) -> Vec<Vec<u8>> {
        OUTPUTS
            .iter()
            .map(|o| std::fs::read(d.join(o)).unwrap_or_else(|e| panic!("{o}: {e}")))
            .collect()
    }

    fn sorted(mut v: Vec<String>) -> Vec<String> {
        v.sort();
        v
    }

    #[test]
    fn rebuilds_only_what_changed_and_nothing_stale() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        pipeline(d, 16);
        let (v, ran) = build(d, &[]);
        assert_eq!(ran.len(), 7, "{v}");
        let first = outputs(d);
        // A second build runs nothing.
        let (v, ran) = build(d, &[]);
        assert!(ran.is_empty(), "{ran:?}");
        assert_eq!(v["steps_skipped"], 7);
        // One texel's parameter: that texel and its dependants, nothing else.
        pipeline(d, 32);
        let (_, ran) = build(d, &[]);
        assert_eq!(sorted(ran), ["both", "lawn", "lawn_plane", "lawn_view"]);
        assert_ne!(outputs(d)[0], first[0]);
        // Restored: rebuilt (nothing stale reused) to the very bytes of the first build.
        pipeline(d, 16);
        let (_, ran) = build(d, &[]);
        assert_eq!(sorted(ran), ["both", "lawn", "lawn_plane", "lawn_view"]);
        assert_eq!(outputs(d), first);
        // An output edited by hand is rebuilt; rebuilt to the same bytes, its dependants stay.
        std::fs::write(d.join("out/hair.vpatch"), b"edited").expect("write");
        let (v, ran) = build(d, &["--explain"]);
        assert_eq!(ran, ["hair_plane"], "{v}");
        assert_eq!(outputs(d), first);
        // The same input bytes rewritten (touch): nothing runs.
        let bytes = std::fs::read(d.join("hair.obj")).expect("read");
        std::fs::write(d.join("hair.obj"), &bytes).expect("write");
        assert!(build(d, &[]).1.is_empty());
        // A comment added to the mesh: the bake runs, gives the same texel, and stops there.
        let mut edited = bytes.clone();
        edited.extend_from_slice(b"# a comment\n");
        std::fs::write(d.join("hair.obj"), &edited).expect("write");
        let (_, ran) = build(d, &[]);
        assert_eq!(ran, ["hair"]);
        // A material library the bake read: found through the recorded reads.
        let mut mtl = std::fs::read(d.join("lawn.mtl")).expect("read");
        mtl.extend_from_slice(b"# changed\n");
        std::fs::write(d.join("lawn.mtl"), &mtl).expect("write");
        let out = vtex(d, &["build", "--explain", "-j", "1"]);
        assert!(out.status.success(), "{}", stderr(&out));
        assert!(
            stderr(&out).contains("lawn: runs: changed file"),
            "{}",
            stderr(&out)
        );
        assert_eq!(outputs(d), first);
    }

    #[test]
    fn dry_run_plans_without_running_and_clean_removes_only_outputs() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        pipeline(d, 16);
        let (v, ran) = build(d, &["-n"]);
        assert!(ran.is_empty());
        assert_eq!(v["steps_would_run"], 7, "{v}");
        assert!(!d.join("out").exists() && !d.join(".vtex-build").exists());
        let (_, ran) = build(d, &["-n", "--out", "elsewhere"]);
        assert!(ran.is_empty());
        assert!(
            !d.join("elsewhere").exists(),
            "a dry run makes no output folder"
        );
        build(d, &[]);
        pipeline(d, 32);
        let (v, _) = build(d, &["--dry-run"]);
        let plan: Vec<(String, String)> = v["steps"]
            .as_array()
            .expect("steps")
            .iter()
            .map(|s| {
                (
                    s["name"].as_str().unwrap_or("").into(),
                    s["status"].as_str().unwrap_or("").into(),
                )
            })
            .collect();
        let would: Vec<&str> = plan
            .iter()
            .filter(|p| p.1 == "would-run")
            .map(|p| p.0.as_str())
            .collect();
        assert_eq!(
            sorted(would.iter().map(|s| s.to_string()).collect()),
            ["both", "lawn", "lawn_plane", "lawn_view"]
        );
        // A stale temporary from a killed run goes too; the inputs stay.
        std::fs::write(d.join("out/.vtex-tmp-lawn.vtex-abcdefgh"), b"half").expect("write");
        std::fs::write(d.join("out/mine.txt"), b"not the build's").expect("write");
        let out = vtex(d, &["build", "--clean"]);
        assert!(out.status.success(), "{}", stderr(&out));
        for o in OUTPUTS {
            assert!(!d.join(o).exists(), "{o} removed");
        }
        assert!(!d.join(".vtex-build").exists());
        assert!(
            !d.join("img").exists(),
            "a folder the build made, now empty"
        );
        assert!(
            d.join("out/mine.txt").exists(),
            "a file the build did not write stays"
        );
        assert!(!d.join("out/.vtex-tmp-lawn.vtex-abcdefgh").exists());
        for i in ["lawn.obj", "hair.obj", "plane.obj", "vtex.toml"] {
            assert!(d.join(i).exists(), "{i} kept");
        }
    }

    #[test]
    fn bad_manifests_are_refused_before_any_step_runs() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        std::fs::copy(fixture("samples/lawn.obj"), d.join("lawn.obj")).expect("copy");
        let ok = "[bake.a]\ninput = \"lawn.obj\"\noutput = \"a.vtex\"\nresolution = 8\n\n";
        let cases: &[(&str, &str)] = &[
            (
                "[map.x]\ninput = \"lawn.obj\"\ntexel = \"@y\"\noutput = \"x.vpatch\"\nheight = 0.1\n[map.y]\ninput = \"lawn.obj\"\ntexel = \"@x\"\noutput = \"y.vpatch\"\nheight = 0.1\n",
                "cycle: x -> y -> x",
            ),
            (
                "[bake.b]\ninput = \"lawn.obj\"\noutput = \"b.vtex\"\nresoluton = 8\n",
                "m.toml:9: step \"b\": unknown field `resoluton`",
            ),
            (
                "[bake.b]\ninput = \"lawn.obj\"\noutput = \"../b.vtex\"\n",
                "inside the output folder",
            ),
            (
                "[bake.b]\ninput = \"lawn.obj\"\noutput = \"/tmp/b.vtex\"\n",
                "inside the output folder",
            ),
            (
                "[bake.b]\ninput = \"gone.obj\"\noutput = \"b.vtex\"\n",
                "gone.obj: no such file",
            ),
            (
                "[map.b]\ninput = \"lawn.obj\"\ntexel = \"@nobody\"\noutput = \"b.vpatch\"\nheight = 0.1\n",
                "@nobody names no step",
            ),
            (
                "[frobnicate.b]\ninput = \"lawn.obj\"\n",
                "m.toml:6: unknown field `frobnicate`",
            ),
            (
                "[bake.b]\ninput = \"lawn.obj\"\noutput = \"a.vtex\"\n",
                "also step \"a\"'s",
            ),
            (
                "[bake.b]\ninput = \"lawn.obj\"\noutput = \"b.png\"\n",
                "must end in .vtex",
            ),
            // Checked when the manifest is read, not when the step runs (issue 30).
            (
                "[map.b]\ninput = \"lawn.obj\"\ntexel = \"@a\"\noutput = \"b.vpatch\"\nheight = inf\n",
                "m.toml:6: ",
            ),
            (
                "[bake.b]\ninput = \"lawn.obj\"\noutput = \"b.vtex\"\nresolution = 12\n",
                "not a power of two",
            ),
            (
                "[render.b]\noutput = \"b.png\"\n[render.b.scene]\ncamera = { eye = [0.0, -1.0, 1.0], target = [0.0, 0.0, 0.0] }\nlamp = 3\n",
                "unknown field `lamp`",
            ),
            (
                "[bake.b]\ninput = \"lawn.obj\"\noutput = \"b\\u0000.vtex\"\n",
                "holds a NUL byte",
            ),
            (
                &format!(
                    "[bake.b]\ninput = \"lawn.obj\"\noutput = \"{}.vtex\"\n",
                    "x".repeat(300)
                ),
                "longer than a file system takes",
            ),
        ];
        for (extra, needle) in cases {
            std::fs::write(d.join("m.toml"), format!("{ok}{extra}")).expect("write");
            assert_refused(&vtex(d, &["build", "m.toml"]), needle);
            assert!(!d.join("a.vtex").exists(), "{needle}: a step ran");
            assert!(!d.join(".vtex-build").exists());
        }
    }

    #[test]
    fn a_failing_step_stops_its_dependants_only() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        std::fs::copy(fixture("samples/lawn.obj"), d.join("lawn.obj")).expect("copy");
        std::fs::copy(fixture("bases/plane.obj"), d.join("plane.obj")).expect("copy");
        std::fs::write(d.join("bad.obj"), "v 0 0 0\nf 1 2 3\n").expect("write");
        std::fs::write(
            d.join("vtex.toml"),
            "[bake.bad]\ninput = \"bad.obj\"\noutput = \"bad.vtex\"\n\
             [map.after_bad]\ninput = \"plane.obj\"\ntexel = \"@bad\"\noutput = \"p.vpatch\"\nheight = 0.1\n\
             [bake.good]\ninput = \"lawn.obj\"\noutput = \"good.vtex\"\nresolution = 8\n",
        )
        .expect("write");
        let out = vtex(d, &["build", "--json", "-j", "1"]);
        assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
        assert!(
            stderr(&out).contains("step bad (bake) failed: "),
            "{}",
            stderr(&out)
        );
        let v: Value = serde_json::from_slice(&out.stdout).expect("json");
        let status = |n: &str| {
            v["steps"]
                .as_array()
                .expect("steps")
                .iter()
                .find(|s| s["name"] == n)
                .expect(n)["status"]
                .clone()
        };
        assert_eq!(status("bad"), "failed");
        assert_eq!(status("after_bad"), "not-run");
        assert_eq!(status("good"), "ran");
        assert!(d.join("good.vtex").exists() && !d.join("p.vpatch").exists());
    }

    #[test]
    fn a_build_killed_anywhere_recovers_to_the_clean_bytes() {
        let clean = tempfile::tempdir().expect("tempdir");
        pipeline(clean.path(), 16);
        build(clean.path(), &[]);
        let want = outputs(clean.path());
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        pipeline(d, 16);
        // Kill points spread over a build's length (seeded, so the test is repeatable).
        let mut rng = 0x9e37_79b9_7f4a_7c15u64;
        for _ in 0..6 {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            let wait = std::time::Duration::from_millis(rng % 400);
            let mut child = Command::new(env!("CARGO_BIN_EXE_vtex"))
                .current_dir(d)
                .args(["build", "-q"])
                .spawn()
                .expect("spawn");
            std::thread::sleep(wait);
            let _ = child.kill(); // SIGKILL
            let _ = child.wait();
        }
        let out = vtex(d, &["build", "-q"]);
        assert!(out.status.success(), "{}", stderr(&out));
        assert_eq!(outputs(d), want);
        assert!(build(d, &[]).1.is_empty());
    }

    #[test]
    fn a_damaged_state_is_discarded_with_a_notice() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        pipeline(d, 16);
        build(d, &[]);
        std::fs::write(d.join(".vtex-build/vtex.toml.json"), b"{ not json").expect("write");
        let out = vtex(d, &["build"]);
        assert!(out.status.success(), "{}", stderr(&out));
        assert!(
            stderr(&out).contains("damaged build state"),
            "{}",
            stderr(&out)
        );
        assert!(String::from_utf8_lossy(&out.stdout).contains("build: 7 run"));
    }

    #[test]
    fn render_depfile_lists_every_file_read_and_nothing_else() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        for (from, to) in [
            ("samples/lawn.obj", "lawn.obj"),
            ("samples/lawn.mtl", "lawn.mtl"),
            ("bases/plane.obj", "plane.obj"),
            ("bases/hill.obj", "hill.obj"),
        ] {
            std::fs::copy(fixture(from), d.join(to)).expect("copy");
        }
        let out = vtex(d, &["bake", "lawn.obj", "-r", "8", "-o", "t.vtex"]);
        assert!(out.status.success());
        let out = vtex(
            d,
            &[
                "map",
                "plane.obj",
                "--texel",
                "t.vtex",
                "--height",
                "0.1",
                "-o",
                "p.vpatch",
            ],
        );
        assert!(out.status.success());
        std::fs::write(
            d.join("s.toml"),
            "[camera]\neye = [0.5, -1.0, 1.0]\ntarget = [0.5, 0.5, 0.0]\nwidth = 8\nheight = 8\n\
             [[mesh]]\npath = \"hill.obj\"\n\
             [[texel]]\npatches = \"p.vpatch\"\n\
             [[texel]]\nmesh = \"plane.obj\"\nsample = \"lawn.obj\"\nresolution = 8\nheight = 0.1\n",
        )
        .expect("write");
        std::fs::write(d.join("unrelated.obj"), "v 0 0 0\n").expect("write");
        let out = vtex(d, &["render", "s.toml", "-o", "x.png", "--depfile", "x.d"]);
        assert!(out.status.success(), "{}", stderr(&out));
        let dep = std::fs::read_to_string(d.join("x.d")).expect("depfile");
        let (target, deps) = dep.split_once(':').expect("make rule");
        assert_eq!(target, "x.png");
        let mut got: Vec<String> = deps
            .split_whitespace()
            .filter(|t| *t != "\\")
            .map(|t| {
                Path::new(t)
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default()
            })
            .collect();
        got.sort();
        got.dedup();
        assert_eq!(
            got,
            [
                "hill.obj",
                "lawn.mtl",
                "lawn.obj",
                "p.vpatch",
                "plane.obj",
                "s.toml",
                "t.vtex"
            ]
        );
    }
}

mod shell {
    use super::*;

    fn scene(d: &Path) {
        std::fs::copy(fixture("bases/hill.obj"), d.join("hill.obj")).expect("copy");
        std::fs::write(
            d.join("s.toml"),
            "[camera]\neye = [1.0, -1.2, 0.9]\ntarget = [1.0, 0.5, 0.1]\nwidth = 32\nheight = 32\n\
             [[light]]\nkind = \"directional\"\ndirection = [-0.3, 0.5, -1.0]\n\
             [[mesh]]\npath = \"hill.obj\"\n",
        )
        .expect("write");
    }

    #[test]
    fn compare_fails_a_build_step_on_a_visual_regression() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        scene(d);
        for (out, spp) in [("a.png", "1"), ("b.png", "16")] {
            let o = vtex(d, &["render", "s.toml", "-o", out, "--spp", spp]);
            assert!(o.status.success(), "{}", stderr(&o));
        }
        let rmse = json(&vtex(d, &["compare", "a.png", "b.png", "--json"]))["rmse"]
            .as_f64()
            .expect("rmse");
        assert!(rmse > 0.0, "1 and 16 spp differ on the hill's silhouette");
        let above = format!("{}", rmse * 1.01);
        let below = format!("{}", rmse * 0.99);
        let o = vtex(d, &["compare", "a.png", "b.png", "--max-rmse", &above]);
        assert!(o.status.success(), "{}", stderr(&o));
        let o = vtex(
            d,
            &[
                "compare",
                "a.png",
                "b.png",
                "--max-rmse",
                &below,
                "--diff",
                "d.png",
            ],
        );
        assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
        assert!(stderr(&o).contains("exceeds --max-rmse"), "{}", stderr(&o));
        assert!(
            d.join("d.png").exists(),
            "the difference map is written to look at"
        );
        let o = vtex(d, &["compare", "a.png", "a.png", "--max-flip", "0"]);
        assert!(o.status.success(), "an image equals itself: {}", stderr(&o));
        // The same limit in a manifest fails the build.
        std::fs::write(
            d.join("vtex.toml"),
            format!("[compare.check]\na = \"a.png\"\nb = \"b.png\"\noutput = \"check.json\"\nmax_rmse = {below}\n"),
        )
        .expect("write");
        let o = vtex(d, &["build"]);
        assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
        assert!(
            stderr(&o).contains("step check (compare) failed"),
            "{}",
            stderr(&o)
        );
    }

    #[test]
    fn completions_and_man_pages_come_from_the_flags() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        for shell in ["bash", "zsh", "fish"] {
            let o = vtex(d, &["completions", shell]);
            assert!(o.status.success(), "{}", stderr(&o));
            let text = String::from_utf8_lossy(&o.stdout);
            assert!(
                text.contains("max-samples") && text.contains("build"),
                "{shell}"
            );
        }
        let o = vtex(d, &["man", "-o", "."]);
        assert!(o.status.success(), "{}", stderr(&o));
        for page in ["vtex.1", "vtex-build.1", "vtex-render.1"] {
            let text = std::fs::read_to_string(d.join(page)).expect(page);
            assert!(text.contains(".TH"), "{page} is roff");
        }
        let build = std::fs::read_to_string(d.join("vtex-build.1")).expect("page");
        assert!(
            build.contains("dry\\-run"),
            "the build page documents its flags"
        );
    }

    #[test]
    fn threads_flag_gives_the_same_bytes() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        scene(d);
        for (out, n) in [("1.png", "1"), ("2.png", "2")] {
            let o = vtex(
                d,
                &["render", "s.toml", "-o", out, "--threads", n, "--spp", "4"],
            );
            assert!(o.status.success(), "{}", stderr(&o));
        }
        assert_eq!(
            std::fs::read(d.join("1.png")).expect("read"),
            std::fs::read(d.join("2.png")).expect("read")
        );
        assert_refused(
            &vtex(d, &["render", "s.toml", "-o", "0.png", "--threads", "0"]),
            "--threads 0",
        );
    }
}

mod preview {
    use super::*;

    #[test]
    fn inspect_preview_shows_every_level_down_to_4_cubed_labelled() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        bake_lawn(d, "32", &["--cyclic"]);
        let o = vtex(
            d,
            &[
                "inspect",
                "t.vtex",
                "--preview",
                "levels.png",
                "--preview-size",
                "64",
            ],
        );
        assert!(o.status.success(), "{}", stderr(&o));
        let o = vtex(d, &["compare", "levels.png", "levels.png", "--json"]);
        let v = json(&o);
        // 32^3: levels 5, 4, 3, 2 (32^3 down to 4^3), 64 pixels each.
        assert_eq!(
            (v["width"].as_u64(), v["height"].as_u64()),
            (Some(4 * 64), Some(64))
        );
        assert_refused(
            &vtex(d, &["inspect", "t.vtex", "--preview", "t.vtex"]),
            "must end in .png or .exr",
        );
        assert_refused(
            &vtex(
                d,
                &[
                    "inspect",
                    "t.vtex",
                    "--preview",
                    "x.png",
                    "--preview-size",
                    "4",
                ],
            ),
            "--preview-size 4",
        );
    }
}

mod textures {
    use super::*;

    /// The fox with its texture folder copied beside it, and the MTL rewritten by `mtl`.
    fn fox(d: &Path, mtl: &str) -> PathBuf {
        std::fs::copy(asset("animal-fox.obj"), d.join("fox.obj")).expect("copy");
        std::fs::create_dir_all(d.join("Textures")).expect("mkdir");
        std::fs::copy(
            asset("Textures/colormap.png"),
            d.join("Textures/colormap.png"),
        )
        .expect("copy");
        std::fs::write(d.join("animal-fox.mtl"), mtl).expect("write");
        d.join("fox.obj")
    }

    #[test]
    fn textures_and_alpha_reach_the_voxels_and_the_json() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let shared = std::fs::read_to_string(asset("animal-fox.mtl")).expect("read");
        fox(d, &shared);
        let textured = json(&vtex(
            d,
            &["voxelize", "fox.obj", "-r", "16", "-o", "a.vleaf", "--json"],
        ));
        // Opaque: the covered area is the geometric area (to the f32 sums of the leaves).
        let close = |v: &Value| {
            let (a, g) = (
                v["area"].as_f64().unwrap(),
                v["geometric_area"].as_f64().unwrap(),
            );
            (a - g).abs() < 1e-6 * g
        };
        assert!(close(&textured), "{textured}");
        // d 0.25 blends: a quarter of the area is covered.
        fox(d, &format!("{shared}\nd 0.25\n"));
        let blended = json(&vtex(
            d,
            &["voxelize", "fox.obj", "-r", "16", "-o", "b.vleaf", "--json"],
        ));
        let ratio = blended["area"].as_f64().unwrap() / blended["geometric_area"].as_f64().unwrap();
        assert!((ratio - 0.25).abs() < 1e-4, "{ratio}");
        let ignored = json(&vtex(
            d,
            &[
                "voxelize",
                "fox.obj",
                "-r",
                "16",
                "-o",
                "c.vleaf",
                "--json",
                "--ignore-alpha",
            ],
        ));
        assert!(close(&ignored), "{ignored}");
        // Calibration casts rays at the source triangles, which alpha does not cut: a texel that
        // alpha cut keeps its filtered extinction (the flag travels in the .vleaf).
        for (leaves, calibrated) in [("a", true), ("b", false), ("c", true)] {
            let out = format!("{leaves}.vtex");
            assert!(
                vtex(d, &["filter", &format!("{leaves}.vleaf"), "-o", &out])
                    .status
                    .success()
            );
            let report = json(&vtex(d, &["inspect", &out, "--json"]));
            let n = report["calibrated_nodes"].as_u64().unwrap();
            assert_eq!(n > 0, calibrated, "{leaves}: {n} calibrated nodes");
        }
        // The leaves differ from an untextured bake of the same mesh (the texture's colours).
        fox(d, &shared.replace("map_Kd Textures/colormap.png", ""));
        vtex(d, &["voxelize", "fox.obj", "-r", "16", "-o", "plain.vleaf"]);
        let a = std::fs::read(d.join("a.vleaf")).expect("read");
        let plain = std::fs::read(d.join("plain.vleaf")).expect("read");
        assert_ne!(a, plain);
    }

    #[test]
    fn missing_and_broken_images_are_refused_naming_the_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let shared = std::fs::read_to_string(asset("animal-fox.mtl")).expect("read");
        fox(d, &shared.replace("colormap.png", "gone.png"));
        let out = vtex(d, &["voxelize", "fox.obj", "-o", "a.vleaf"]);
        assert_input_error(
            d,
            &out,
            "animal-fox.mtl:material colormap: texture: Textures/gone.png: no such file",
        );
        fox(d, &shared);
        std::fs::write(
            d.join("Textures/colormap.png"),
            b"\x89PNG\r\n\x1a\nnot really",
        )
        .expect("write");
        let out = vtex(d, &["voxelize", "fox.obj", "-o", "a.vleaf"]);
        assert_input_error(d, &out, "colormap.png: cannot decode the image");
        fox(d, &shared.replace("map_Kd ", "map_Kd -zz 1 "));
        let out = vtex(d, &["voxelize", "fox.obj", "-o", "a.vleaf"]);
        assert_input_error(d, &out, "unknown texture option -zz");
        // A glTF image whose buffer view runs past its buffer.
        let glb = std::fs::read(asset("AlphaBlendModeTest.glb")).expect("read");
        let len = u32::from_le_bytes(glb[12..16].try_into().unwrap()) as usize;
        let text = std::str::from_utf8(&glb[20..20 + len]).expect("utf-8");
        let mut v: Value = serde_json::from_str(text).expect("json");
        let view = v["images"][3]["bufferView"].as_u64().unwrap() as usize;
        v["bufferViews"][view]["byteLength"] = serde_json::json!(1u64 << 40);
        let mut json_text = serde_json::to_string(&v).unwrap();
        while !json_text.len().is_multiple_of(4) {
            json_text.push(' ');
        }
        let bin = &glb[20 + len..];
        let mut out_glb = Vec::new();
        out_glb.extend_from_slice(b"glTF");
        out_glb.extend_from_slice(&2u32.to_le_bytes());
        out_glb.extend_from_slice(&((12 + 8 + json_text.len() + bin.len()) as u32).to_le_bytes());
        out_glb.extend_from_slice(&(json_text.len() as u32).to_le_bytes());
        out_glb.extend_from_slice(b"JSON");
        out_glb.extend_from_slice(json_text.as_bytes());
        out_glb.extend_from_slice(bin);
        std::fs::write(d.join("bad.glb"), out_glb).expect("write");
        let out = vtex(d, &["voxelize", "bad.glb", "-o", "a.vleaf"]);
        assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
        assert_eq!(stderr(&out).lines().count(), 1, "{}", stderr(&out));
        assert!(stderr(&out).contains("bad.glb"), "{}", stderr(&out));
    }
}

mod export {
    use super::*;

    /// A `.vol` file's header and values (read by its spec, not by vtex's code).
    fn read_vol(path: &Path) -> ([usize; 3], usize, [f32; 6], Vec<f32>) {
        let b = std::fs::read(path).expect("read .vol");
        assert_eq!(&b[0..4], b"VOL\x03", "{}", path.display());
        let i = |k: usize| i32::from_le_bytes(b[k..k + 4].try_into().unwrap());
        let f = |k: usize| f32::from_le_bytes(b[k..k + 4].try_into().unwrap());
        assert_eq!(i(4), 1, "float32 encoding");
        let res = [i(8) as usize, i(12) as usize, i(16) as usize];
        let channels = i(20) as usize;
        let bbox = [f(24), f(28), f(32), f(36), f(40), f(44)];
        let data: Vec<f32> = b[48..]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect();
        assert_eq!(data.len(), res[0] * res[1] * res[2] * channels);
        (res, channels, bbox, data)
    }

    #[test]
    fn vdb_and_mitsuba_exports_read_back_and_agree() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let texel = d.join("bush.vtex");
        let out = vtex(
            d,
            &[
                "bake",
                fixture("samples/bush.obj").to_str().unwrap(),
                "-r",
                "32",
                "-o",
                "bush.vtex",
            ],
        );
        assert!(out.status.success(), "{}", stderr(&out));
        let info = json(&vtex(d, &["inspect", "bush.vtex", "--json"]));
        let vdb = json(&vtex(
            d,
            &[
                "export",
                "bush.vtex",
                "--to",
                "vdb",
                "-o",
                "bush.vdb",
                "--level",
                "4",
                "--json",
            ],
        ));
        assert_eq!(vdb["resolution"], 16);
        let mit = json(&vtex(
            d,
            &[
                "export",
                "bush.vtex",
                "--to",
                "mitsuba",
                "-o",
                "m",
                "--level",
                "4",
                "--json",
            ],
        ));
        assert_eq!(mit["voxels"], vdb["voxels"]);

        // Mitsuba grids by their spec: resolution, channels, the texel's box.
        let bounds: Vec<f64> = info["bounds"]
            .as_array()
            .map(|b| {
                b.iter()
                    .flat_map(|c| c.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()))
                    .collect()
            })
            .expect("inspect reports bounds");
        let (res, ch, bbox, density) = read_vol(&d.join("m/density.vol"));
        assert_eq!((res, ch), ([16; 3], 1));
        for k in 0..6 {
            assert!(
                (bbox[k] as f64 - bounds[k]).abs() < 1e-6,
                "{bbox:?} vs {bounds:?}"
            );
        }
        let (_, ch, _, albedo) = read_vol(&d.join("m/albedo.vol"));
        assert_eq!(ch, 3);
        let (_, ch, _, sggx) = read_vol(&d.join("m/sggx.vol"));
        assert_eq!(ch, 6);
        assert!(albedo.iter().all(|a| (0.0..=1.0).contains(a)));
        let scene = std::fs::read_to_string(d.join("m/scene.xml")).expect("scene");
        for needle in [
            "type=\"heterogeneous\"",
            "type=\"sggx\"",
            "density.vol",
            "albedo.vol",
            "sggx.vol",
            "name=\"S\"",
        ] {
            assert!(scene.contains(needle), "scene.xml lacks {needle}");
        }

        // The VDB through vdb-rs: every float grid, its voxels where the dense grids say.
        let file = std::fs::File::open(d.join("bush.vdb")).expect("open");
        let mut reader =
            vdb_rs::VdbReader::new(std::io::BufReader::new(file)).expect("vdb-rs reads the file");
        let mut names = reader.available_grids();
        names.sort();
        assert_eq!(
            names,
            [
                "albedo", "density", "sggx_xx", "sggx_xy", "sggx_xz", "sggx_yy", "sggx_yz",
                "sggx_zz"
            ]
        );
        let index = |c: [f32; 3]| ((c[2] as usize * 16) + c[1] as usize) * 16 + c[0] as usize;
        let grid = reader.read_grid::<f32>("density").expect("density grid");
        let mut count = 0;
        for (c, v, _) in grid.iter() {
            assert_eq!(v, density[index(c.to_array())], "density at {c}");
            count += 1;
        }
        assert_eq!(count, vdb["voxels"].as_u64().unwrap() as usize);
        assert_eq!(count, density.iter().filter(|&&x| x > 0.0).count());
        match grid.transform {
            vdb_rs::Map::ScaleTranslateMap {
                translation,
                voxel_size,
                ..
            } => {
                for k in 0..3 {
                    let vs = (bounds[3 + k] - bounds[k]) / 16.0;
                    assert!((voxel_size[k] - vs).abs() < 1e-9);
                    assert!((translation[k] - (bounds[k] + 0.5 * vs)).abs() < 1e-9);
                }
            }
            other => panic!("unexpected transform {other:?}"),
        }
        for (k, name) in [
            "sggx_xx", "sggx_yy", "sggx_zz", "sggx_xy", "sggx_xz", "sggx_yz",
        ]
        .iter()
        .enumerate()
        {
            let g = reader.read_grid::<f32>(name).expect("sggx grid");
            for (c, v, _) in g.iter() {
                assert_eq!(v, sggx[6 * index(c.to_array()) + k], "{name} at {c}");
            }
        }

        // vdb-rs 0.6 reads a root's background as 4 bytes whatever the value type, so it
        // cannot read vec3 grids; `albedo` is read back by OpenVDB itself in .ci/run
        // (scripts/openvdb-check.sh).

        // The same bytes for the same texel at any thread count; bad requests refused.
        let again = vtex_in(
            d,
            &[
                "export",
                "bush.vtex",
                "--to",
                "vdb",
                "-o",
                "again.vdb",
                "--level",
                "4",
            ],
            Some(1),
        );
        assert!(again.status.success());
        assert_eq!(
            std::fs::read(d.join("bush.vdb")).unwrap(),
            std::fs::read(d.join("again.vdb")).unwrap()
        );
        assert_refused(
            &vtex(
                d,
                &[
                    "export",
                    "bush.vtex",
                    "--to",
                    "vdb",
                    "-o",
                    "x.vdb",
                    "--level",
                    "9",
                ],
            ),
            "--level 9: the texel has levels 0 to 5",
        );
        assert_refused(
            &vtex(d, &["export", "bush.vtex", "--to", "vdb", "-o", "x.png"]),
            "output must end in .vdb",
        );
        assert_refused(
            &vtex(
                d,
                &["export", "bush.vtex", "--to", "mitsuba", "-o", "bush.vdb"],
            ),
            "writes a folder, and this is a file",
        );
        assert!(!d.join("x.vdb").exists());
        let _ = texel;
    }
}

mod farm {
    use super::*;

    fn scene() -> String {
        fixture("scenes/orbit.toml").display().to_string()
    }

    #[test]
    fn merged_tiles_equal_the_unsplit_render_at_any_split() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let s = scene();
        // An odd size, so that bands differ in height.
        let size = ["--width", "61", "--height", "37", "--frame", "20"];
        let mut whole = vec!["render", s.as_str(), "-o", "whole.exr"];
        whole.extend(size);
        assert!(vtex(d, &whole).status.success());
        let mut png = vec!["render", s.as_str(), "-o", "whole.png"];
        png.extend(size);
        assert!(vtex(d, &png).status.success());
        for n in [1u32, 3, 7] {
            let mut parts = Vec::new();
            // Rendered in reverse order, merged from a shuffled list: order must not matter.
            for k in (1..=n).rev() {
                let part = format!("p{n}-{k}.exr");
                let tile = format!("{k}/{n}");
                let mut args = vec![
                    "render",
                    s.as_str(),
                    "--tile",
                    tile.as_str(),
                    "-o",
                    part.as_str(),
                ];
                args.extend(size);
                let out = vtex_in(d, &args, Some(1 + (k as usize % 2)));
                assert!(out.status.success(), "{}", stderr(&out));
                parts.push(part);
            }
            for (ext, want) in [("exr", "whole.exr"), ("png", "whole.png")] {
                let merged = format!("m{n}.{ext}");
                let mut args = vec!["merge"];
                args.extend(parts.iter().map(|p| p.as_str()));
                args.extend(["-o", merged.as_str()]);
                let out = vtex(d, &args);
                assert!(out.status.success(), "{}", stderr(&out));
                assert_eq!(
                    std::fs::read(d.join(&merged)).unwrap(),
                    std::fs::read(d.join(want)).unwrap(),
                    "N = {n}: merged {ext} differs from the unsplit render"
                );
            }
        }
        // Parts that leave a gap, overlap or belong to another image are refused.
        assert_refused(
            &vtex(d, &["merge", "p3-1.exr", "p3-3.exr", "-o", "x.exr"]),
            "are in no part",
        );
        assert_refused(
            &vtex(
                d,
                &[
                    "merge", "p3-1.exr", "p3-1.exr", "p3-2.exr", "p3-3.exr", "-o", "x.exr",
                ],
            ),
            "overlap",
        );
        assert_refused(
            &vtex(d, &["merge", "p3-1.exr", "whole.png", "-o", "x.exr"]),
            "exr",
        );
        assert_refused(
            &vtex(d, &["render", s.as_str(), "--tile", "4/3", "-o", "x.exr"]),
            "expected 1 <= K <= N",
        );
        assert_refused(
            &vtex(d, &["render", s.as_str(), "--tile", "1/3", "-o", "x.png"]),
            "output must end in .exr",
        );
        assert!(!d.join("x.exr").exists() && !d.join("x.png").exists());
    }

    #[test]
    fn a_frame_range_gives_the_frames_rendered_one_by_one() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let s = scene();
        let small = ["--width", "40", "--height", "30"];
        let mut range = vec![
            "render",
            s.as_str(),
            "--frames",
            "3..6",
            "-o",
            "f.####.exr",
            "--json",
        ];
        range.extend(small);
        let v = json(&vtex(d, &range));
        assert_eq!(v["frames"].as_array().unwrap().len(), 4);
        for f in 3..=6 {
            let one = format!("one{f}.exr");
            let frame = f.to_string();
            let mut args = vec![
                "render",
                s.as_str(),
                "--frame",
                frame.as_str(),
                "-o",
                one.as_str(),
            ];
            args.extend(small);
            let out = vtex_in(d, &args, Some(1));
            assert!(out.status.success(), "{}", stderr(&out));
            assert_eq!(
                std::fs::read(d.join(&one)).unwrap(),
                std::fs::read(d.join(format!("f.{f:04}.exr"))).unwrap(),
                "frame {f}"
            );
        }
        // The camera moves: frames differ.
        assert_ne!(
            std::fs::read(d.join("f.0003.exr")).unwrap(),
            std::fs::read(d.join("f.0006.exr")).unwrap()
        );
        assert_refused(
            &vtex(
                d,
                &["render", s.as_str(), "--frames", "1..3", "-o", "f.exr"],
            ),
            "a run of # for the frame number",
        );
        assert_refused(
            &vtex(
                d,
                &["render", s.as_str(), "--frames", "5..3", "-o", "f.#.exr"],
            ),
            "comes before the first",
        );
        // Keys out of order are refused at their table's line.
        let text = std::fs::read_to_string(fixture("scenes/orbit.toml"))
            .unwrap()
            .replace("frame = 24", "frame = 60");
        std::fs::create_dir_all(d.join("scenes")).unwrap();
        std::fs::write(d.join("scenes/bad.toml"), text).unwrap();
        for sub in ["bases", "samples"] {
            std::os::unix::fs::symlink(fixture(sub), d.join(sub)).unwrap();
        }
        assert_refused(
            &vtex(
                d,
                &["render", "scenes/bad.toml", "--frame", "2", "-o", "b.exr"],
            ),
            "camera key 2: frame 48 does not follow frame 60",
        );
    }
}

mod build_farm {
    use super::*;

    /// A render step with `frames` and `tiles` becomes a step per frame and band plus a merge
    /// per frame; each frame equals `vtex render --frame F` of the same scene, and touching one
    /// band re-runs that band and its merge only.
    #[test]
    fn frames_and_tiles_are_steps_of_their_own() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let scene = std::fs::read_to_string(fixture("scenes/orbit.toml"))
            .unwrap()
            .replace("../bases/", "")
            .replace("../samples/", "");
        std::fs::write(d.join("orbit.toml"), scene).unwrap();
        for f in ["bases/hill.obj", "samples/lawn.obj", "samples/lawn.mtl"] {
            std::fs::copy(fixture(f), d.join(Path::new(f).file_name().unwrap())).unwrap();
        }
        std::fs::write(
            d.join("vtex.toml"),
            "[render.shot]\nscene = \"orbit.toml\"\noutput = \"out/shot.###.exr\"\nframes = \"9..11\"\ntiles = 3\nwidth = 30\nheight = 20\n",
        )
        .unwrap();
        let v = json(&vtex(d, &["build", "--json"]));
        let mut names: Vec<String> = v["steps"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s["name"].as_str().unwrap().to_string())
            .collect();
        names.sort();
        let mut want: Vec<String> = Vec::new();
        for f in 9..=11 {
            want.push(format!("shot-{f}"));
            for k in 1..=3 {
                want.push(format!("shot-{f}-tile{k}"));
            }
        }
        want.sort();
        assert_eq!(names, want);
        for f in 9..=11 {
            let frame = f.to_string();
            let one = format!("one{f}.exr");
            let out = vtex(
                d,
                &[
                    "render",
                    "orbit.toml",
                    "--frame",
                    frame.as_str(),
                    "--width",
                    "30",
                    "--height",
                    "20",
                    "-o",
                    one.as_str(),
                ],
            );
            assert!(out.status.success(), "{}", stderr(&out));
            assert_eq!(
                std::fs::read(d.join(&one)).unwrap(),
                std::fs::read(d.join(format!("out/shot.{f:03}.exr"))).unwrap(),
                "frame {f}"
            );
        }
        // A damaged band: that band re-renders, to the same bytes, so its merge is still up to
        // date (early cut-off) and nothing else runs.
        std::fs::write(d.join("out/shot.010.tile2of3.exr"), b"damaged").unwrap();
        let v = json(&vtex(d, &["build", "--json"]));
        let mut ran: Vec<&str> = v["steps"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|s| s["status"] == "ran")
            .map(|s| s["name"].as_str().unwrap())
            .collect();
        ran.sort();
        assert_eq!(ran, ["shot-10-tile2"]);
        // Frames need a # pattern; tiles a count.
        std::fs::write(
            d.join("vtex.toml"),
            "[render.shot]\nscene = \"orbit.toml\"\noutput = \"out/shot.exr\"\nframes = \"1..2\"\n",
        )
        .unwrap();
        assert_refused(
            &vtex(d, &["build"]),
            "vtex.toml:3: step \"shot\": with `frames`, the output needs a run of #",
        );
        std::fs::write(
            d.join("vtex.toml"),
            "[render.shot]\nscene = \"orbit.toml\"\noutput = \"out/shot.exr\"\ntiles = 0\n",
        )
        .unwrap();
        assert_refused(
            &vtex(d, &["build"]),
            "vtex.toml:4: step \"shot\": `tiles` must be a band count",
        );
    }
}

mod emit {
    use super::*;

    /// `--emit ninja` writes build.ninja beside the manifest: edges for every step, and never
    /// over the manifest itself.
    #[test]
    fn emit_ninja_writes_the_graph_and_never_over_an_input() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        for f in ["samples/lawn.obj", "samples/lawn.mtl", "bases/hill.obj"] {
            std::fs::create_dir_all(d.join(Path::new(f).parent().unwrap())).unwrap();
            std::fs::copy(fixture(f), d.join(f)).unwrap();
        }
        std::fs::create_dir_all(d.join("p")).unwrap();
        let text = std::fs::read_to_string(fixture("pipelines/demo.toml")).unwrap();
        std::fs::write(d.join("p/demo.toml"), &text).unwrap();
        let v = json(&vtex(
            &d.join("p"),
            &["build", "demo.toml", "--emit", "ninja", "--json"],
        ));
        assert_eq!(v["steps"], 3);
        let ninja = std::fs::read_to_string(d.join("p/build.ninja")).unwrap();
        for edge in [
            "build out/lawn.vtex: step ../samples/lawn.obj",
            "build out/hill.vpatch: step ../bases/hill.obj out/lawn.vtex",
            "build images/demo.png: step out/hill.vpatch",
            "build build.ninja: emit demo.toml",
        ] {
            assert!(ninja.contains(edge), "{edge:?} missing from:\n{ninja}");
        }
        assert!(!d.join("p/out").exists(), "emitting builds nothing");
        std::fs::write(d.join("p/build.ninja"), &text).unwrap();
        let out = vtex(&d.join("p"), &["build", "build.ninja", "--emit", "ninja"]);
        assert_refused(&out, "refusing to overwrite an input");
        assert_eq!(
            std::fs::read_to_string(d.join("p/build.ninja")).unwrap(),
            text
        );
    }
}

/// The trust boundaries of issue 30: what crosses from a hostile file, link or server.
mod trust {
    use super::*;

    /// A one-step manifest in `d`: the lawn baked at 8^3 into `out/lawn.vtex`.
    fn one_bake(d: &Path) {
        for f in ["lawn.obj", "lawn.mtl"] {
            std::fs::copy(fixture(&format!("samples/{f}")), d.join(f)).expect("copy");
        }
        std::fs::write(
            d.join("vtex.toml"),
            "[bake.lawn]\ninput = \"lawn.obj\"\noutput = \"out/lawn.vtex\"\nresolution = 8\n",
        )
        .expect("write");
    }

    #[test]
    fn a_symlinked_output_or_state_folder_is_refused_and_the_far_end_untouched() {
        let dir = tempfile::tempdir().expect("tempdir");
        let far = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        one_bake(d);
        std::fs::write(far.path().join("lawn.vtex"), b"precious").expect("write");
        std::os::unix::fs::symlink(far.path(), d.join("out")).expect("symlink");
        assert_refused(&vtex(d, &["build"]), "outside");
        assert_eq!(
            std::fs::read(far.path().join("lawn.vtex")).expect("read"),
            b"precious"
        );
        assert_refused(&vtex(d, &["step", "vtex.toml", "lawn"]), "outside");
        assert_eq!(
            std::fs::read(far.path().join("lawn.vtex")).expect("read"),
            b"precious"
        );
        // The state folder through a link: refused before it is written.
        std::fs::remove_file(d.join("out")).expect("rm");
        std::os::unix::fs::symlink(far.path(), d.join(".vtex-build")).expect("symlink");
        assert_refused(&vtex(d, &["build"]), "build state");
        assert!(!d.join("out/lawn.vtex").exists(), "nothing ran");
        assert_eq!(std::fs::read_dir(far.path()).expect("ls").count(), 1);
        // `--out` names another root explicitly, even through a link: that is the user's choice.
        std::fs::remove_file(d.join(".vtex-build")).expect("rm");
        std::os::unix::fs::symlink(far.path(), d.join("there")).expect("symlink");
        let out = vtex(d, &["build", "--out", "there"]);
        assert!(out.status.success(), "{}", stderr(&out));
        assert!(far.path().join("out/lawn.vtex").is_file());
    }

    #[test]
    fn clean_removes_only_what_the_build_wrote_and_never_through_a_link() {
        let dir = tempfile::tempdir().expect("tempdir");
        let far = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        one_bake(d);
        std::fs::write(
            d.join("vtex.toml"),
            "[bake.lawn]\ninput = \"lawn.obj\"\noutput = \"out/lawn.vtex\"\nresolution = 8\n\
             [bake.lawn2]\ninput = \"lawn.obj\"\noutput = \"out/lawn2.vtex\"\nresolution = 4\n\
             [bake.top]\ninput = \"lawn.obj\"\noutput = \"top.vtex\"\nresolution = 4\n",
        )
        .expect("write");
        let out = vtex(d, &["build", "-q"]);
        assert!(out.status.success(), "{}", stderr(&out));
        // An output edited by hand since the build is the user's now: kept, and said so.
        std::fs::write(d.join("top.vtex"), b"my edits").expect("write");
        // The folder swapped for a link to elsewhere holding files of the same names.
        std::fs::rename(d.join("out"), far.path().join("out")).expect("mv");
        std::os::unix::fs::symlink(far.path().join("out"), d.join("out")).expect("symlink");
        let out = vtex(d, &["build", "--clean", "--json"]);
        let v = json(&out);
        assert!(far.path().join("out/lawn.vtex").is_file(), "{v}");
        assert!(far.path().join("out/lawn2.vtex").is_file(), "{v}");
        assert_eq!(
            std::fs::read(d.join("top.vtex")).expect("kept"),
            b"my edits"
        );
        let kept: Vec<String> = v["kept_files"]
            .as_array()
            .expect("kept_files")
            .iter()
            .map(|k| k["why"].as_str().unwrap_or("").to_string())
            .collect();
        assert_eq!(kept.len(), 3, "{v}");
        assert!(kept.iter().any(|w| w.contains("changed since")), "{v}");
        assert!(
            stderr(&out).contains("vtex: warning: kept "),
            "{}",
            stderr(&out)
        );
        assert!(d.join("out").is_symlink(), "the link itself stays");
        assert!(!d.join(".vtex-build").exists());
    }

    #[test]
    fn a_second_build_of_one_manifest_waits_for_the_lock_and_does_no_work() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        one_bake(d);
        std::fs::create_dir_all(d.join(".vtex-build")).expect("mkdir");
        let lock = std::fs::File::create(d.join(".vtex-build/vtex.toml.json.lock")).expect("lock");
        lock.lock().expect("lock");
        let child = Command::new(env!("CARGO_BIN_EXE_vtex"))
            .current_dir(d)
            .args(["build", "--explain", "--json"])
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("spawn");
        // The child waits while the lock is held elsewhere.
        std::thread::sleep(std::time::Duration::from_millis(700));
        assert!(!d.join("out/lawn.vtex").exists(), "the waiting build ran");
        lock.unlock().expect("unlock");
        let out = child.wait_with_output().expect("wait");
        assert!(
            stderr(&out).contains("explain: another build of vtex.toml holds"),
            "{}",
            stderr(&out)
        );
        assert_eq!(json(&out)["steps_run"], 1);
        // Two builds at once: the lock makes one of them find everything built.
        std::fs::write(
            d.join("vtex.toml"),
            "[bake.lawn]\ninput = \"lawn.obj\"\noutput = \"out/lawn.vtex\"\nresolution = 16\n",
        )
        .expect("write");
        let spawn = || {
            Command::new(env!("CARGO_BIN_EXE_vtex"))
                .current_dir(d)
                .args(["build", "--json"])
                .stdout(std::process::Stdio::piped())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .expect("spawn")
        };
        let (a, b) = (spawn(), spawn());
        let ran: u64 = [a, b]
            .into_iter()
            .map(|c| {
                json(&c.wait_with_output().expect("wait"))["steps_run"]
                    .as_u64()
                    .unwrap()
            })
            .sum();
        assert_eq!(ran, 1, "the step ran once across both builds");
    }

    #[test]
    fn names_from_files_reach_stdout_escaped() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let name = "t\u{1b}[2J.vtex";
        let out = vtex(
            d,
            &[
                "bake",
                fixture("samples/lawn.obj").to_str().unwrap(),
                "-r",
                "4",
                "-o",
                name,
            ],
        );
        assert!(out.status.success(), "{}", stderr(&out));
        let plane = fixture("bases/plane.obj");
        let out = vtex(
            d,
            &[
                "map",
                plane.to_str().unwrap(),
                "--texel",
                name,
                "--height",
                "0.1",
                "-o",
                "p.vpatch",
            ],
        );
        assert!(out.status.success(), "{}", stderr(&out));
        let out = vtex(d, &["inspect", "p.vpatch"]);
        assert!(out.status.success(), "{}", stderr(&out));
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(!text.contains('\u{1b}'), "{text}");
        assert!(text.contains("\\u{1b}[2J"), "{text}");
        // A build's step lines name the outputs the manifest gives, escaped as well.
        std::fs::copy(fixture("samples/lawn.obj"), d.join("lawn.obj")).expect("copy");
        std::fs::write(
            d.join("vtex.toml"),
            "[bake.lawn]\ninput = \"lawn.obj\"\noutput = \"o\\u001b[2J.vtex\"\nresolution = 4\n",
        )
        .expect("write");
        let out = vtex(d, &["build", "--explain"]);
        assert!(out.status.success(), "{}", stderr(&out));
        for s in [&out.stdout, &out.stderr] {
            assert!(!s.contains(&0x1b), "{}", String::from_utf8_lossy(s));
        }
    }

    /// An asset folder `d/asset` holding `m.obj` (one triangle, `mtllib {lib}`) and, when `mtl`
    /// is given, `lib.mtl` with that text; `d/outside` holds files an asset should not reach.
    fn asset_folder(d: &Path, lib: &str, mtl: Option<&str>) -> PathBuf {
        let a = d.join("asset");
        std::fs::create_dir_all(&a).expect("mkdir");
        std::fs::create_dir_all(d.join("outside")).expect("mkdir");
        std::fs::write(d.join("outside/secret.mtl"), "newmtl m\nKd 1 0 0\n").expect("write");
        std::fs::copy(
            fixture("pipelines/images/demo.png"),
            d.join("outside/tex.png"),
        )
        .expect("copy");
        std::fs::write(
            a.join("m.obj"),
            format!("mtllib {lib}\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nusemtl m\nf 1/1 2/2 3/3\n"),
        )
        .expect("write");
        if let Some(text) = mtl {
            std::fs::write(a.join("lib.mtl"), text).expect("write");
        }
        a
    }

    #[test]
    fn obj_and_mtl_reads_stay_inside_the_asset_folder_by_real_path() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let outside = d.join("outside");
        let voxelize = |a: &Path, extra: &[&str]| {
            let mut args = vec!["voxelize", "m.obj", "-r", "4", "-o", "m.vleaf"];
            args.extend_from_slice(extra);
            let out = vtex(a, &args);
            (out, a.join("m.vleaf").exists())
        };
        let abs = format!("{}/secret.mtl", outside.display());
        for (lib, needle) in [
            (abs.as_str(), "is an absolute path"),
            ("../outside/secret.mtl", "leaves the asset's folder"),
            ("link.mtl", "leaves the asset's folder"),
            ("sub/secret.mtl", "leaves the asset's folder"),
        ] {
            let a = asset_folder(d, lib, None);
            let _ = std::fs::remove_file(a.join("link.mtl"));
            let _ = std::fs::remove_file(a.join("sub"));
            std::os::unix::fs::symlink(outside.join("secret.mtl"), a.join("link.mtl")).unwrap();
            std::os::unix::fs::symlink(&outside, a.join("sub")).unwrap();
            let (out, wrote) = voxelize(&a, &[]);
            assert_refused(&out, needle);
            assert!(stderr(&out).contains("m.obj:1: mtllib"), "{}", stderr(&out));
            assert!(!wrote, "{lib}: nothing written");
            // A user's own tree: the flag lifts the rule.
            let (out, wrote) = voxelize(&a, &["--allow-outside"]);
            assert!(out.status.success() && wrote, "{lib}: {}", stderr(&out));
            std::fs::remove_file(a.join("m.vleaf")).unwrap();
        }
        // Textures: the same rule, and the same answer whether or not the far file exists (no
        // oracle of the machine's files: "not a PNG or JPEG image" would say /etc/hostname is).
        let a = asset_folder(d, "lib.mtl", None);
        std::os::unix::fs::symlink("/etc/hostname", a.join("host.png")).unwrap();
        std::os::unix::fs::symlink("/nonexistent/x.png", a.join("none.png")).unwrap();
        let mut answers = Vec::new();
        for tex in [
            "/etc/hostname",
            "../../../../../../etc/hostname",
            "../outside/tex.png",
            "host.png",
            "none.png",
            "sub/tex.png",
            "sub/gone.png",
        ] {
            std::fs::write(a.join("lib.mtl"), format!("newmtl m\nmap_Kd {tex}\n")).unwrap();
            let (out, wrote) = voxelize(&a, &[]);
            assert_eq!(out.status.code(), Some(2), "{tex}: {}", stderr(&out));
            assert!(!wrote);
            let err = stderr(&out);
            assert!(
                err.contains("lib.mtl:material m: texture ")
                    && (err.contains("leaves the asset's folder") || err.contains("absolute path")),
                "{tex}: {err}"
            );
            assert!(!err.contains("PNG or JPEG"), "{err}");
            answers.push(err.replace(tex, "X"));
        }
        assert_eq!(answers[3], answers[4], "a link's far end is not probed");
        assert_eq!(answers[5], answers[6], "nor a file behind a linked folder");
        std::fs::write(a.join("lib.mtl"), "newmtl m\nmap_Kd ../outside/tex.png\n").unwrap();
        let (out, wrote) = voxelize(&a, &["--allow-outside"]);
        assert!(out.status.success() && wrote, "{}", stderr(&out));
        // A link that stays inside the folder is fine.
        std::fs::copy(outside.join("tex.png"), a.join("real.png")).unwrap();
        std::os::unix::fs::symlink("real.png", a.join("alias.png")).unwrap();
        std::fs::write(a.join("lib.mtl"), "newmtl m\nmap_Kd alias.png\n").unwrap();
        std::fs::remove_file(a.join("m.vleaf")).unwrap();
        let (out, wrote) = voxelize(&a, &[]);
        assert!(out.status.success() && wrote, "{}", stderr(&out));
    }

    #[test]
    fn gltf_buffers_behind_links_that_leave_the_folder_are_refused() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let a = d.join("asset");
        std::fs::create_dir_all(&a).unwrap();
        std::fs::create_dir_all(d.join("outside")).unwrap();
        // One triangle: three float VEC3 positions.
        let mut bin = Vec::new();
        for v in [0f32, 0., 0., 1., 0., 0., 0., 1., 0.] {
            bin.extend_from_slice(&v.to_le_bytes());
        }
        std::fs::write(d.join("outside/tri.bin"), &bin).unwrap();
        let gltf = |uri: &str| {
            format!(
                r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],"nodes":[{{"mesh":0}}],
"meshes":[{{"primitives":[{{"attributes":{{"POSITION":0}}}}]}}],
"buffers":[{{"byteLength":36,"uri":"{uri}"}}],
"bufferViews":[{{"buffer":0,"byteLength":36}}],
"accessors":[{{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[1,1,0]}}]}}"#
            )
        };
        std::os::unix::fs::symlink(d.join("outside/tri.bin"), a.join("link.bin")).unwrap();
        std::os::unix::fs::symlink(d.join("outside"), a.join("sub")).unwrap();
        for uri in ["link.bin", "sub/tri.bin"] {
            std::fs::write(a.join("m.gltf"), gltf(uri)).unwrap();
            let out = vtex(&a, &["voxelize", "m.gltf", "-r", "4", "-o", "m.vleaf"]);
            assert_refused(&out, "buffer 0: URI ");
            assert!(
                stderr(&out).contains("leaves the asset's folder"),
                "{}",
                stderr(&out)
            );
            assert!(!a.join("m.vleaf").exists());
            let out = vtex(
                &a,
                &[
                    "voxelize",
                    "m.gltf",
                    "-r",
                    "4",
                    "-o",
                    "m.vleaf",
                    "--allow-outside",
                ],
            );
            assert!(out.status.success(), "{}", stderr(&out));
            std::fs::remove_file(a.join("m.vleaf")).unwrap();
        }
        // The same bytes inside the folder load.
        std::fs::copy(d.join("outside/tri.bin"), a.join("tri.bin")).unwrap();
        std::fs::write(a.join("m.gltf"), gltf("tri.bin")).unwrap();
        let out = vtex(&a, &["voxelize", "m.gltf", "-r", "4", "-o", "m.vleaf"]);
        assert!(out.status.success(), "{}", stderr(&out));
    }

    /// A PNG of `w` x `h` black 8-bit grey pixels (a few hundred KB that unpack to `w h` bytes).
    fn black_png(w: u32, h: u32) -> Vec<u8> {
        let mut out = Vec::new();
        let mut enc = png::Encoder::new(&mut out, w, h);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_compression(png::Compression::Fast);
        let mut writer = enc.write_header().expect("header");
        let mut stream = writer.stream_writer().expect("stream");
        let row = vec![0u8; w as usize];
        for _ in 0..h {
            std::io::Write::write_all(&mut stream, &row).expect("row");
        }
        stream.finish().expect("finish");
        drop(writer);
        out
    }

    /// A JPEG whose SOF header claims `w` x `h`: an 8 x 8 one with its size fields rewritten.
    fn lying_jpeg(w: u16, h: u16) -> Vec<u8> {
        let mut out = Vec::new();
        image::codecs::jpeg::JpegEncoder::new(&mut out)
            .encode(&[128u8; 64], 8, 8, image::ExtendedColorType::L8)
            .expect("jpeg");
        let sof = out
            .windows(2)
            .position(|m| m == [0xff, 0xc0])
            .expect("SOF0");
        out[sof + 5..sof + 7].copy_from_slice(&h.to_be_bytes());
        out[sof + 7..sof + 9].copy_from_slice(&w.to_be_bytes());
        out
    }

    #[test]
    fn texture_bombs_are_refused_before_decoding_under_a_2_gib_cap() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let obj = |maps: &[&str]| {
            let mut mtl = String::new();
            let mut faces = String::new();
            for (i, m) in maps.iter().enumerate() {
                mtl.push_str(&format!("newmtl m{i}\nmap_Kd {m}\n"));
                faces.push_str(&format!("usemtl m{i}\nf 1/1 2/2 3/3\n"));
            }
            std::fs::write(d.join("m.mtl"), mtl).unwrap();
            std::fs::write(
                d.join("m.obj"),
                format!("mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\n{faces}"),
            )
            .unwrap();
        };
        // 144 M pixels from about 150 KB: 1.7 GB to decode, over a 1 GiB budget.
        let bomb = black_png(12_000, 12_000);
        assert!(bomb.len() < 1 << 20, "{} bytes", bomb.len());
        std::fs::write(d.join("bomb.png"), &bomb).unwrap();
        obj(&["bomb.png"]);
        let args = [
            "voxelize",
            "m.obj",
            "-r",
            "4",
            "-o",
            "m.vleaf",
            "--max-memory",
            "1024",
        ];
        let out = vtex_capped(d, &args);
        assert_refused(&out, "bomb.png: a 12000 x 12000 image needs about 1647 MiB");
        assert!(stderr(&out).contains("--max-memory"), "{}", stderr(&out));
        assert!(!d.join("m.vleaf").exists());
        // Four images of 25 M pixels: each alone fits 400 MiB, together they do not.
        std::fs::write(d.join("big.png"), black_png(5_000, 5_000)).unwrap();
        obj(&["big.png"]);
        let args = [
            "voxelize",
            "m.obj",
            "-r",
            "4",
            "-o",
            "m.vleaf",
            "--max-memory",
            "400",
        ];
        let out = vtex_capped(d, &args);
        assert!(out.status.success(), "one fits: {}", stderr(&out));
        std::fs::remove_file(d.join("m.vleaf")).unwrap();
        obj(&["big.png", "big.png", "big.png", "big.png"]);
        assert_refused(
            &vtex_capped(d, &args),
            "with the 190 MiB of textures decoded before it",
        );
        assert!(!d.join("m.vleaf").exists());
        // A 600-byte JPEG claiming 16000 x 16000, alone and four times, at the default budget.
        let liar = lying_jpeg(16_000, 16_000);
        assert!(liar.len() < 1000, "{} bytes", liar.len());
        std::fs::write(d.join("liar.jpg"), &liar).unwrap();
        for maps in [&["liar.jpg"][..], &["liar.jpg"; 4][..]] {
            obj(maps);
            let out = vtex_capped(d, &["voxelize", "m.obj", "-r", "4", "-o", "m.vleaf"]);
            assert_refused(&out, "claims 16000 x 16000 pixels");
            assert!(!d.join("m.vleaf").exists());
        }
    }

    /// A glTF of one triangle whose primitive's JSON is `prim`, over accessors 0 (the positions,
    /// float VEC3), 1 (three u16 indices), 2 (a float SCALAR), 3 (a u16 VEC2), in one buffer.
    fn accessor_gltf(prim: &str, glb: bool) -> Vec<u8> {
        let mut bin = Vec::new();
        for v in [0f32, 0., 0., 1., 0., 0., 0., 1., 0.] {
            bin.extend_from_slice(&v.to_le_bytes());
        }
        for i in [0u16, 1, 2, 0] {
            bin.extend_from_slice(&i.to_le_bytes());
        }
        for v in [0.5f32; 3] {
            bin.extend_from_slice(&v.to_le_bytes());
        }
        for i in [0u16; 6] {
            bin.extend_from_slice(&i.to_le_bytes());
        }
        let uri = if glb {
            String::new()
        } else {
            format!(
                r#","uri":"data:application/octet-stream;base64,{}""#,
                base64::encode(&bin)
            )
        };
        let json = format!(
            r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],"nodes":[{{"mesh":0}}],
"meshes":[{{"primitives":[{prim}]}}],
"buffers":[{{"byteLength":{len}{uri}}}],
"bufferViews":[{{"buffer":0,"byteOffset":0,"byteLength":36}},{{"buffer":0,"byteOffset":36,"byteLength":8}},{{"buffer":0,"byteOffset":44,"byteLength":12}},{{"buffer":0,"byteOffset":56,"byteLength":12}}],
"accessors":[{{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[1,1,0]}},
{{"bufferView":1,"componentType":5123,"count":3,"type":"SCALAR"}},
{{"bufferView":2,"componentType":5126,"count":3,"type":"SCALAR"}},
{{"bufferView":3,"componentType":5123,"count":3,"type":"VEC2"}}]}}"#,
            len = bin.len()
        );
        if !glb {
            return json.into_bytes();
        }
        let mut json = json.into_bytes();
        while json.len() % 4 != 0 {
            json.push(b' ');
        }
        let total = 12 + 8 + json.len() + 8 + bin.len();
        let mut out = Vec::new();
        out.extend_from_slice(b"glTF");
        out.extend_from_slice(&2u32.to_le_bytes());
        out.extend_from_slice(&(total as u32).to_le_bytes());
        out.extend_from_slice(&(json.len() as u32).to_le_bytes());
        out.extend_from_slice(b"JSON");
        out.extend_from_slice(&json);
        out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
        out.extend_from_slice(b"BIN\0");
        out.extend_from_slice(&bin);
        out
    }

    #[test]
    fn accessors_of_the_wrong_kind_are_refused_not_panicked_on() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let ok = r#"{"attributes":{"POSITION":0},"indices":1}"#;
        for glb in [false, true] {
            let name = if glb { "ok.glb" } else { "ok.gltf" };
            std::fs::write(d.join(name), accessor_gltf(ok, glb)).unwrap();
            let out = vtex(d, &["voxelize", name, "-r", "4", "-o", "ok.vleaf"]);
            assert!(out.status.success(), "the control loads: {}", stderr(&out));
        }
        for (i, (prim, glb, needle)) in [
            (
                r#"{"attributes":{"POSITION":0},"indices":0}"#,
                false,
                "accessor 0: indices accessor is Vec3 of F32",
            ),
            (
                r#"{"attributes":{"POSITION":0},"indices":3}"#,
                false,
                "accessor 3: indices accessor is Vec2 of U16",
            ),
            (
                r#"{"attributes":{"POSITION":0,"COLOR_0":2},"indices":1}"#,
                false,
                "accessor 2: COLOR_0 accessor is Scalar of F32",
            ),
            (
                r#"{"attributes":{"POSITION":0,"NORMAL":1},"indices":1}"#,
                true,
                "accessor 1: NORMAL accessor is Scalar of U16",
            ),
            (
                r#"{"attributes":{"POSITION":0},"indices":2}"#,
                true,
                "accessor 2: indices accessor is Scalar of F32",
            ),
            (
                r#"{"attributes":{"POSITION":0,"TEXCOORD_0":2},"indices":1}"#,
                true,
                "accessor 2: TEXCOORD accessor is Scalar of F32",
            ),
        ]
        .into_iter()
        .enumerate()
        {
            let name = format!("bad{i}.{}", if glb { "glb" } else { "gltf" });
            std::fs::write(d.join(&name), accessor_gltf(prim, glb)).unwrap();
            let out = vtex(d, &["voxelize", &name, "-r", "4", "-o", "bad.vleaf"]);
            assert_refused(&out, needle);
            assert!(!d.join("bad.vleaf").exists());
        }
    }

    /// A cache server on loopback speaking just enough HTTP/1.1 for vtex's cache client: `GET`
    /// and `PUT` of whole resources, one request per connection. `slow: Some(n)`: every `GET`
    /// answers a `Content-Length` of `n` and then one byte each 200 ms (a slowloris).
    struct MiniCache {
        port: u16,
        store: std::sync::Arc<std::sync::Mutex<std::collections::BTreeMap<String, Vec<u8>>>>,
        requests: std::sync::Arc<std::sync::atomic::AtomicUsize>,
    }

    impl MiniCache {
        fn start(slow: Option<u64>) -> MiniCache {
            use std::io::{BufRead, Read, Write};
            let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
            let port = listener.local_addr().expect("addr").port();
            let store =
                std::sync::Arc::new(std::sync::Mutex::new(std::collections::BTreeMap::new()));
            let requests = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
            let (st, rq) = (store.clone(), requests.clone());
            std::thread::spawn(move || {
                for conn in listener.incoming().flatten() {
                    let (st, rq) = (st.clone(), rq.clone());
                    std::thread::spawn(move || {
                        let mut r = std::io::BufReader::new(conn.try_clone().expect("clone"));
                        let mut w = conn;
                        let mut line = String::new();
                        if r.read_line(&mut line).is_err() {
                            return;
                        }
                        rq.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                        let mut parts = line.split_whitespace();
                        let (method, path) = (
                            parts.next().unwrap_or("").to_string(),
                            parts.next().unwrap_or("").to_string(),
                        );
                        let mut length = 0usize;
                        loop {
                            let mut h = String::new();
                            if r.read_line(&mut h).unwrap_or(0) == 0 || h.trim().is_empty() {
                                break;
                            }
                            if let Some((k, v)) = h.split_once(':')
                                && k.eq_ignore_ascii_case("content-length")
                            {
                                length = v.trim().parse().unwrap_or(0);
                            }
                        }
                        if method == "PUT" {
                            let mut body = vec![0u8; length];
                            if r.read_exact(&mut body).is_ok() {
                                st.lock().unwrap().insert(path, body);
                            }
                            let _ = w.write_all(b"HTTP/1.1 201 Created\r\nContent-Length: 0\r\nConnection: close\r\n\r\n");
                        } else if let Some(n) = slow {
                            let _ = w.write_all(format!("HTTP/1.1 200 OK\r\nContent-Length: {n}\r\nConnection: close\r\n\r\n").as_bytes());
                            for _ in 0..600 {
                                std::thread::sleep(std::time::Duration::from_millis(200));
                                if w.write_all(b"x").and_then(|_| w.flush()).is_err() {
                                    break;
                                }
                            }
                        } else {
                            let body = st.lock().unwrap().get(&path).cloned();
                            let _ = match body {
                                Some(b) => w
                                    .write_all(format!("HTTP/1.1 200 OK\r\nContent-Length: {}\r\nConnection: close\r\n\r\n", b.len()).as_bytes())
                                    .and_then(|_| w.write_all(&b)),
                                None => w.write_all(b"HTTP/1.1 404 Not Found\r\nContent-Length: 0\r\nConnection: close\r\n\r\n"),
                            };
                        }
                    });
                }
            });
            MiniCache {
                port,
                store,
                requests,
            }
        }

        fn url(&self) -> String {
            format!("http://127.0.0.1:{}", self.port)
        }

        /// Rewrite every stored entry with `edit`.
        fn edit_entries(&self, edit: impl Fn(&mut vtex::build::cache::Entry)) {
            let mut st = self.store.lock().unwrap();
            for (k, v) in st.iter_mut() {
                if k.starts_with("/ac/") {
                    let mut e = vtex::build::cache::proto::decode(v).expect("entry");
                    edit(&mut e);
                    *v = vtex::build::cache::proto::encode(&e);
                }
            }
        }
    }

    #[test]
    fn a_slow_cache_is_cut_off_by_its_deadline_and_turned_off() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        one_bake(d);
        std::fs::write(
            d.join("vtex.toml"),
            "[bake.lawn]\ninput = \"lawn.obj\"\noutput = \"out/lawn.vtex\"\nresolution = 8\n\
             [bake.other]\ninput = \"lawn.obj\"\noutput = \"out/other.vtex\"\nresolution = 4\n",
        )
        .expect("write");
        // A 2 GB answer is refused on its header (at the default deadline); a 1,000-byte one
        // dripping a byte each 200 ms (200 s in all) by a 1 s deadline.
        for (announced, needle, deadline) in [
            (2_000_000_000u64, "announces 2000000000 bytes", None),
            (1000, "cache GET ac/", Some("1")),
        ] {
            let server = MiniCache::start(Some(announced));
            let url = server.url();
            let _ = std::fs::remove_dir_all(d.join(".vtex-build"));
            let started = std::time::Instant::now();
            let mut args = vec!["build", "--json", "-j", "1", "--cache", &url];
            if let Some(s) = deadline {
                args.extend(["--cache-timeout", s]);
            }
            let out = vtex(d, &args);
            let v = json(&out);
            assert_eq!(v["steps_run"], 2, "{v}");
            assert!(v["cache_errors"].as_u64().unwrap() >= 1, "{v}");
            let err = stderr(&out);
            assert!(
                err.contains(needle) && err.contains("not used for the rest of this build"),
                "{err}"
            );
            // One stalled request, then the cache is off: no second lookup, no upload.
            assert_eq!(server.requests.load(std::sync::atomic::Ordering::SeqCst), 1);
            eprintln!(
                "a build against a {announced}-byte slowloris: {:?}",
                started.elapsed()
            );
        }
        let out = vtex(
            d,
            &[
                "build",
                "--cache",
                "http://127.0.0.1:9",
                "--cache-timeout",
                "0",
            ],
        );
        assert_refused(&out, "--cache-timeout 0");
    }

    #[test]
    fn a_cache_entry_is_trusted_with_nothing_it_cannot_prove() {
        let server = MiniCache::start(None);
        let url = server.url();
        let setup = |d: &Path| {
            one_bake(d);
            std::fs::copy(fixture("bases/plane.obj"), d.join("plane.obj")).expect("copy");
            std::fs::write(
                d.join("vtex.toml"),
                "[bake.lawn]\ninput = \"lawn.obj\"\noutput = \"out/lawn.vtex\"\nresolution = 8\n\
                 [map.plane]\ninput = \"plane.obj\"\ntexel = \"@lawn\"\noutput = \"out/p.vpatch\"\nheight = 0.1\n",
            )
            .expect("write");
        };
        let a = tempfile::tempdir().expect("tempdir");
        setup(a.path());
        let v = json(&vtex(a.path(), &["build", "--json", "--cache", &url]));
        assert_eq!(v["cache_uploads"], 2, "{v}");
        let want = std::fs::read(a.path().join("out/lawn.vtex")).expect("read");
        let fresh = || {
            let b = tempfile::tempdir().expect("tempdir");
            setup(b.path());
            b
        };
        let ran = |v: &Value| -> Vec<String> {
            v["steps"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|s| s["status"] == "ran")
                .map(|s| s["name"].as_str().unwrap().to_string())
                .collect()
        };
        // The control: a fresh folder builds from the cache alone, the bake's reads (its
        // material library) hashed as the step would read them.
        let b = fresh();
        let v = json(&vtex(b.path(), &["build", "--json", "--cache", &url]));
        assert_eq!(v["cache_hits"], 2, "{v}");
        // A read list naming files the step does not read: a miss, reported, whether or not the
        // entry guessed the file's hash (no oracle), and /proc/self/pagemap is never hashed.
        let hostname = std::fs::read("/etc/hostname").unwrap_or_default();
        let guessed = blake3::hash(&hostname).to_hex().to_string();
        for (forged, hash) in [
            ("/etc/hostname", guessed.as_str()),
            ("/proc/self/pagemap", "00"),
        ] {
            server.edit_entries(|e| {
                if e.outputs.iter().any(|o| o.path.ends_with("lawn.vtex")) {
                    e.meta["reads"][forged] = Value::String(hash.to_string());
                }
            });
            let b = fresh();
            let out = vtex(b.path(), &["build", "--json", "--cache", &url]);
            let v = json(&out);
            assert_eq!(ran(&v), ["lawn"], "{v}");
            assert!(
                stderr(&out).contains(&format!(
                    "lists {forged} among the files read, which the step does not read"
                )),
                "{}",
                stderr(&out)
            );
            assert_eq!(std::fs::read(b.path().join("out/lawn.vtex")).unwrap(), want);
            server.edit_entries(|e| {
                if let Some(r) = e.meta["reads"].as_object_mut() {
                    r.remove(forged);
                }
            });
        }
        // A poisoned entry: the bake's output named with the digest of another blob the cache
        // holds (the patch set), which matches its digest but is no texel. Never installed.
        let patch = std::fs::read(a.path().join("out/p.vpatch")).expect("read");
        let sha = vtex::build::cache::sha256_hex(&patch);
        server.edit_entries(|e| {
            for o in &mut e.outputs {
                if o.path.ends_with("lawn.vtex") {
                    o.sha256 = sha.clone();
                    o.size = patch.len() as u64;
                }
            }
        });
        let b = fresh();
        let out = vtex(b.path(), &["build", "--json", "--cache", &url]);
        let v = json(&out);
        assert_eq!(ran(&v), ["lawn"], "{v}");
        assert!(stderr(&out).contains("ignored"), "{}", stderr(&out));
        assert_eq!(std::fs::read(b.path().join("out/lawn.vtex")).unwrap(), want);
        // ...and the patch set's entry pointed at a patch set mapped from another texel.
        let c = tempfile::tempdir().expect("tempdir");
        setup(c.path());
        let text = std::fs::read_to_string(c.path().join("vtex.toml")).unwrap();
        std::fs::write(
            c.path().join("vtex.toml"),
            text.replace("resolution = 8", "resolution = 4"),
        )
        .unwrap();
        json(&vtex(c.path(), &["build", "--json", "--no-cache"]));
        let other = std::fs::read(c.path().join("out/p.vpatch")).expect("read");
        assert_ne!(other, patch);
        let sha = vtex::build::cache::sha256_hex(&other);
        server
            .store
            .lock()
            .unwrap()
            .insert(format!("/cas/{sha}"), other.clone());
        server.edit_entries(|e| {
            for o in &mut e.outputs {
                if o.path.ends_with("p.vpatch") {
                    o.sha256 = sha.clone();
                    o.size = other.len() as u64;
                }
            }
        });
        let b = fresh();
        let out = vtex(b.path(), &["build", "--json", "--cache", &url]);
        let v = json(&out);
        assert!(ran(&v).contains(&"plane".to_string()), "{v}");
        assert!(
            stderr(&out).contains("was mapped from other bytes than"),
            "{}",
            stderr(&out)
        );
        assert_eq!(std::fs::read(b.path().join("out/p.vpatch")).unwrap(), patch);
    }

    /// A folder that refuses new files: chmod 555, or (as root, whom a mode does not stop) a
    /// read-only bind mount, undone on drop.
    struct ReadOnly {
        path: PathBuf,
        mounted: bool,
    }

    impl ReadOnly {
        fn new(path: &Path) -> ReadOnly {
            use std::os::unix::fs::PermissionsExt;
            std::fs::create_dir_all(path).expect("mkdir");
            std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o555)).expect("chmod");
            let probe = path.join("probe");
            if std::fs::write(&probe, b"x").is_err() {
                return ReadOnly {
                    path: path.to_path_buf(),
                    mounted: false,
                };
            }
            std::fs::remove_file(&probe).expect("rm");
            let p = path.to_str().expect("utf-8 path");
            for args in [vec!["--bind", p, p], vec!["-o", "remount,ro,bind", p]] {
                let st = Command::new("mount")
                    .args(&args)
                    .status()
                    .expect("running as root, the test needs mount(8) for a read-only bind mount");
                assert!(
                    st.success(),
                    "mount {args:?} failed: the test needs a read-only mount as root"
                );
            }
            assert!(
                std::fs::write(&probe, b"x").is_err(),
                "the mount is read-only"
            );
            ReadOnly {
                path: path.to_path_buf(),
                mounted: true,
            }
        }
    }

    impl Drop for ReadOnly {
        fn drop(&mut self) {
            use std::os::unix::fs::PermissionsExt;
            if self.mounted {
                let _ = Command::new("umount").arg(&self.path).status();
            }
            let _ = std::fs::set_permissions(&self.path, std::fs::Permissions::from_mode(0o755));
        }
    }

    #[test]
    fn a_folder_that_cannot_be_written_fails_before_the_work() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let ro = ReadOnly::new(&d.join("ro"));
        std::fs::write(
            d.join("s.toml"),
            format!(
                "[camera]\neye = [0.5, -1.0, 1.2]\ntarget = [0.5, 0.5, 0.0]\nwidth = 64\nheight = 64\n{}",
                on_plane("lawn.obj", "height = 0.2\n")
            ),
        )
        .expect("write");
        let out = vtex(d, &["render", "s.toml", "-o", "ro/x.png", "--json"]);
        assert_refused(&out, "cannot be written");
        assert!(
            out.stdout.is_empty(),
            "no render report: nothing was rendered"
        );
        let lawn = fixture("samples/lawn.obj");
        let out = vtex(
            d,
            &["bake", lawn.to_str().unwrap(), "-r", "8", "-o", "ro/t.vtex"],
        );
        assert_refused(&out, "cannot be written");
        drop(ro);
        assert_eq!(std::fs::read_dir(d.join("ro")).expect("ls").count(), 0);
    }
}
