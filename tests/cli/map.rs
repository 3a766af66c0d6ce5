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
        std::fs::read(d.join("a.vpatch")).unwrap() == std::fs::read(d.join("b.vpatch")).unwrap()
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
                "map", h, "--texel", "t.vtex", "--height", "0.1", "--tiles", "1", "-o", "o.vpatch",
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
