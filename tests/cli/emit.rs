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
