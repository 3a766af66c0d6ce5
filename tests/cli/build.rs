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

/// A montage with `fps` writes its inputs as the frames of an animated PNG: as many frames as
/// inputs, each shown 1/fps s, the first (what a viewer without APNG shows, and what a PNG
/// reader decodes) the first input's pixels; a bad rate is refused at its line.
#[test]
fn a_montage_with_fps_is_an_animated_png_of_its_inputs() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    pipeline(d, 8);
    let text = std::fs::read_to_string(d.join("vtex.toml")).unwrap()
        + "\n[montage.flip]\ninputs = [\"@lawn_view\", \"@hair_view\", \"@lawn_view\"]\noutput = \"img/flip.png\"\nfps = 2.5\n";
    std::fs::write(d.join("vtex.toml"), &text).unwrap();
    build(d, &[]);
    let bytes = std::fs::read(d.join("img/flip.png")).unwrap();
    // The chunks: one acTL (frames, plays) and a fcTL per frame with its delay.
    let (mut at, mut frames, mut delays) = (8, None, Vec::new());
    while at + 8 <= bytes.len() {
        let n = u32::from_be_bytes(bytes[at..at + 4].try_into().unwrap()) as usize;
        let kind = &bytes[at + 4..at + 8];
        let body = &bytes[at + 8..at + 8 + n];
        if kind == b"acTL" {
            frames = Some(u32::from_be_bytes(body[0..4].try_into().unwrap()));
        }
        if kind == b"fcTL" {
            let num = u16::from_be_bytes(body[20..22].try_into().unwrap());
            let den = u16::from_be_bytes(body[22..24].try_into().unwrap());
            delays.push(num as f64 / den as f64);
        }
        at += 12 + n;
    }
    assert_eq!(frames, Some(3));
    assert_eq!(delays, vec![0.4; 3]);
    let first = vtex::render::image::read(&d.join("img/flip.png")).unwrap();
    let lawn = vtex::render::image::read(&d.join("img/lawn.png")).unwrap();
    assert_eq!(first.pixels, lawn.pixels);
    std::fs::write(d.join("vtex.toml"), text.replace("fps = 2.5", "fps = 0")).unwrap();
    let out = vtex(d, &["build"]);
    assert_refused(&out, "fps = 0: expected frames a second");
    assert!(stderr(&out).contains("vtex.toml:"), "{}", stderr(&out));
}
