//! The trust boundaries of issue 30: what crosses from a hostile file, link or server.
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

/// A JPEG whose SOF header claims `w` x `h`: a baseline JPEG written by hand (one 8 x 8 grey
/// block: quantisers 1, one 1-bit DC and AC code each, the scan two bits padded with ones)
/// with its size fields set to the lie.
fn lying_jpeg(w: u16, h: u16) -> Vec<u8> {
    let mut out = vec![0xff, 0xd8];
    let mut segment = |marker: u8, body: &[u8]| {
        out.extend([0xff, marker]);
        out.extend(((body.len() + 2) as u16).to_be_bytes());
        out.extend(body);
    };
    segment(0xdb, &[[0u8].as_slice(), &[1; 64]].concat());
    let [h1, h0] = h.to_be_bytes();
    let [w1, w0] = w.to_be_bytes();
    segment(0xc0, &[8, h1, h0, w1, w0, 1, 1, 0x11, 0]);
    for class in [0x00, 0x10] {
        segment(0xc4, &[[class, 1].as_slice(), &[0; 15], &[0]].concat());
    }
    segment(0xda, &[1, 1, 0x00, 0, 63, 0]);
    out.extend([0x3f, 0xff, 0xd9]);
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
        let store = std::sync::Arc::new(std::sync::Mutex::new(std::collections::BTreeMap::new()));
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

/// The render of `scene` (in `d/s.toml`) at `size` x `size` and `spp` under `extra` flags.
fn render_json(d: &Path, size: u32, spp: u32, extra: &[&str]) -> Output {
    let (size, spp) = (size.to_string(), spp.to_string());
    let mut args = vec![
        "render", "s.toml", "-o", "c.png", "--json", "--width", &size, "--height", &size, "--spp",
        &spp,
    ];
    args.extend_from_slice(extra);
    vtex(d, &args)
}

/// The time-like sample budget: a render is priced before it starts by a pilot that counts its
/// work (`render::cost`), and refused when the price passes `--max-core-seconds`; before, only
/// the sample count was bounded, and 32 x 32 at 16,384 spp (16.7 M samples, within the limit)
/// ran past a minute.
#[test]
fn a_render_is_priced_by_a_pilot_and_refused_over_its_core_second_budget() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    std::fs::write(
        d.join("s.toml"),
        format!(
            "[camera]\neye = [0.5, -0.8, 0.9]\ntarget = [0.5, 0.5, 0.1]\n[[light]]\nkind = \"directional\"\ndirection = [-0.3, 0.4, -1.0]\n{}",
            on_plane("bush.obj", "height = 0.4\n")
        ),
    )
    .expect("write");
    // The counters' names are the JSON keys of `render --json`.
    let counters = vtex::render::cost::COUNTERS;
    // The pilot sees one pixel in 9 (a 32 x 32 grid of 96 x 96 at 1 spp, whose rays the render
    // then takes for those pixels and traces the other 8 in 9 itself) or one ray in 64 (128 x
    // 128 at 4 spp, a quarter of the cone); its counts scaled up estimate the render's: the
    // primary rays exactly, the others within 15% (the bush covers about a third of the
    // pilot's pixels: a sampling error of a few percent).
    let mut v = Value::Null;
    for (size, spp) in [(96, 1), (128, 4)] {
        v = json(&render_json(d, size, spp, &[]));
        assert!(
            v["voxel_steps"].as_u64() > Some(1000),
            "the bush is walked: {v}"
        );
        assert_eq!(v["estimate_counts"][0], v["primary_rays"]);
        for (k, c) in counters.iter().enumerate().skip(1) {
            let (est, got) = (
                v["estimate_counts"][k].as_f64().unwrap(),
                v[c].as_f64().unwrap(),
            );
            assert!(
                (est - got).abs() <= 0.15 * got,
                "{size}^2 at {spp} spp, {c}: the pilot estimates {est}, the render counts {got}"
            );
        }
    }
    // The gate is that estimate (of the 128 x 128 render), priced: a budget just above it lets the render run, one just
    // below refuses it before any work, with the price named, and writes nothing.
    let price = v["estimated_core_seconds"].as_f64().unwrap();
    assert!(price > 0.0, "the work is priced: {v}");
    std::fs::remove_file(d.join("c.png")).expect("rendered");
    let above = format!("{}", price * 1.01);
    assert!(
        render_json(d, 128, 4, &["--max-core-seconds", &above])
            .status
            .success()
    );
    std::fs::remove_file(d.join("c.png")).expect("rendered");
    let below = format!("{}", price * 0.99);
    let out = render_json(d, 128, 4, &["--max-core-seconds", &below]);
    assert_refused(&out, "raise it with --max-core-seconds");
    assert!(stderr(&out).contains("core-seconds"), "{}", stderr(&out));
    assert!(
        !d.join("c.png").exists(),
        "a refused render wrote its image"
    );
    // The issue's case, 16,384 spp on 32 x 32 (over a minute of work), refused under a budget
    // of a second before it starts.
    let out = render_json(d, 32, 16384, &["--max-core-seconds", "1"]);
    assert_refused(&out, "more than the limit of 1 ");
    // A budget must be a positive number of seconds.
    for bad in ["0", "-3", "nan", "soon"] {
        let out = render_json(d, 32, 1, &["--max-core-seconds", bad]);
        assert_eq!(out.status.code(), Some(2), "{bad}: {}", stderr(&out));
        assert!(!d.join("c.png").exists());
    }
}
