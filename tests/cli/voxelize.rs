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
