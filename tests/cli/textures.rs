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
