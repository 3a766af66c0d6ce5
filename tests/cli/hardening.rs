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
                "map", plane, "--texel", "t.vtex", "--height", "0.1", "--tiles", "5000,1", "-o",
                "p.vpatch",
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
        if let Some(&uv) = p.base_uvs.first() {
            p.base_uvs.push(uv);
        }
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
            "vtex: error: kind.toml:5: light 0: unknown kind \"directonal\": expected \"directional\" or \"point\" (or `gltf`)",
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
