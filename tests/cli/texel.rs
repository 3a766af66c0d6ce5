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
        let mut args = vec!["bake", bush.to_str().unwrap(), "-r", "32", "-o", name, "-q"];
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
