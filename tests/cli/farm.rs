use super::*;

fn scene() -> String {
    fixture("scenes/orbit.toml").display().to_string()
}

#[test]
fn merged_tiles_equal_the_unsplit_render_at_any_split() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let s = scene();
    // An odd size, so that bands differ in height.
    let size = ["--width", "61", "--height", "37", "--frame", "20"];
    let mut whole = vec!["render", s.as_str(), "-o", "whole.exr"];
    whole.extend(size);
    assert!(vtex(d, &whole).status.success());
    let mut png = vec!["render", s.as_str(), "-o", "whole.png"];
    png.extend(size);
    assert!(vtex(d, &png).status.success());
    for n in [1u32, 3, 7] {
        let mut parts = Vec::new();
        // Rendered in reverse order, merged from a shuffled list: order must not matter.
        for k in (1..=n).rev() {
            let part = format!("p{n}-{k}.exr");
            let tile = format!("{k}/{n}");
            let mut args = vec![
                "render",
                s.as_str(),
                "--tile",
                tile.as_str(),
                "-o",
                part.as_str(),
            ];
            args.extend(size);
            let out = vtex_in(d, &args, Some(1 + (k as usize % 2)));
            assert!(out.status.success(), "{}", stderr(&out));
            parts.push(part);
        }
        for (ext, want) in [("exr", "whole.exr"), ("png", "whole.png")] {
            let merged = format!("m{n}.{ext}");
            let mut args = vec!["merge"];
            args.extend(parts.iter().map(|p| p.as_str()));
            args.extend(["-o", merged.as_str()]);
            let out = vtex(d, &args);
            assert!(out.status.success(), "{}", stderr(&out));
            assert_eq!(
                std::fs::read(d.join(&merged)).unwrap(),
                std::fs::read(d.join(want)).unwrap(),
                "N = {n}: merged {ext} differs from the unsplit render"
            );
        }
    }
    // Parts that leave a gap, overlap or belong to another image are refused.
    assert_refused(
        &vtex(d, &["merge", "p3-1.exr", "p3-3.exr", "-o", "x.exr"]),
        "are in no part",
    );
    assert_refused(
        &vtex(
            d,
            &[
                "merge", "p3-1.exr", "p3-1.exr", "p3-2.exr", "p3-3.exr", "-o", "x.exr",
            ],
        ),
        "overlap",
    );
    assert_refused(
        &vtex(d, &["merge", "p3-1.exr", "whole.png", "-o", "x.exr"]),
        "exr",
    );
    assert_refused(
        &vtex(d, &["render", s.as_str(), "--tile", "4/3", "-o", "x.exr"]),
        "expected 1 <= K <= N",
    );
    assert_refused(
        &vtex(d, &["render", s.as_str(), "--tile", "1/3", "-o", "x.png"]),
        "output must end in .exr",
    );
    assert!(!d.join("x.exr").exists() && !d.join("x.png").exists());
}

#[test]
fn a_frame_range_gives_the_frames_rendered_one_by_one() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let s = scene();
    let small = ["--width", "40", "--height", "30"];
    let mut range = vec![
        "render",
        s.as_str(),
        "--frames",
        "3..6",
        "-o",
        "f.####.exr",
        "--json",
    ];
    range.extend(small);
    let v = json(&vtex(d, &range));
    assert_eq!(v["frames"].as_array().unwrap().len(), 4);
    for f in 3..=6 {
        let one = format!("one{f}.exr");
        let frame = f.to_string();
        let mut args = vec![
            "render",
            s.as_str(),
            "--frame",
            frame.as_str(),
            "-o",
            one.as_str(),
        ];
        args.extend(small);
        let out = vtex_in(d, &args, Some(1));
        assert!(out.status.success(), "{}", stderr(&out));
        assert_eq!(
            std::fs::read(d.join(&one)).unwrap(),
            std::fs::read(d.join(format!("f.{f:04}.exr"))).unwrap(),
            "frame {f}"
        );
    }
    // The camera moves: frames differ.
    assert_ne!(
        std::fs::read(d.join("f.0003.exr")).unwrap(),
        std::fs::read(d.join("f.0006.exr")).unwrap()
    );
    assert_refused(
        &vtex(
            d,
            &["render", s.as_str(), "--frames", "1..3", "-o", "f.exr"],
        ),
        "a run of # for the frame number",
    );
    assert_refused(
        &vtex(
            d,
            &["render", s.as_str(), "--frames", "5..3", "-o", "f.#.exr"],
        ),
        "comes before the first",
    );
    // Keys out of order are refused at their table's line.
    let text = std::fs::read_to_string(fixture("scenes/orbit.toml"))
        .unwrap()
        .replace("frame = 24", "frame = 60");
    std::fs::create_dir_all(d.join("scenes")).unwrap();
    std::fs::write(d.join("scenes/bad.toml"), text).unwrap();
    for sub in ["bases", "samples"] {
        std::os::unix::fs::symlink(fixture(sub), d.join(sub)).unwrap();
    }
    assert_refused(
        &vtex(
            d,
            &["render", "scenes/bad.toml", "--frame", "2", "-o", "b.exr"],
        ),
        "camera key 2: frame 48 does not follow frame 60",
    );
}
