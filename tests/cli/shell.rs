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
