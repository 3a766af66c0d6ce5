use super::*;

#[test]
fn inspect_preview_shows_every_level_down_to_4_cubed_labelled() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    bake_lawn(d, "32", &["--cyclic"]);
    let o = vtex(
        d,
        &[
            "inspect",
            "t.vtex",
            "--preview",
            "levels.png",
            "--preview-size",
            "64",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let o = vtex(d, &["compare", "levels.png", "levels.png", "--json"]);
    let v = json(&o);
    // 32^3: levels 5, 4, 3, 2 (32^3 down to 4^3), 64 pixels each.
    assert_eq!(
        (v["width"].as_u64(), v["height"].as_u64()),
        (Some(4 * 64), Some(64))
    );
    assert_refused(
        &vtex(d, &["inspect", "t.vtex", "--preview", "t.vtex"]),
        "must end in .png or .exr",
    );
    assert_refused(
        &vtex(
            d,
            &[
                "inspect",
                "t.vtex",
                "--preview",
                "x.png",
                "--preview-size",
                "4",
            ],
        ),
        "--preview-size 4",
    );
}
