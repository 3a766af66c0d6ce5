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
