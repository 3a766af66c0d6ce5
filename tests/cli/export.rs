use super::*;

/// A `.vol` file's header and values (read by its spec, not by vtex's code).
fn read_vol(path: &Path) -> ([usize; 3], usize, [f32; 6], Vec<f32>) {
    let b = std::fs::read(path).expect("read .vol");
    assert_eq!(&b[0..4], b"VOL\x03", "{}", path.display());
    let i = |k: usize| i32::from_le_bytes(b[k..k + 4].try_into().unwrap());
    let f = |k: usize| f32::from_le_bytes(b[k..k + 4].try_into().unwrap());
    assert_eq!(i(4), 1, "float32 encoding");
    let res = [i(8) as usize, i(12) as usize, i(16) as usize];
    let channels = i(20) as usize;
    let bbox = [f(24), f(28), f(32), f(36), f(40), f(44)];
    let data: Vec<f32> = b[48..]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
        .collect();
    assert_eq!(data.len(), res[0] * res[1] * res[2] * channels);
    (res, channels, bbox, data)
}

#[test]
fn vdb_and_mitsuba_exports_read_back_and_agree() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let texel = d.join("bush.vtex");
    let out = vtex(
        d,
        &[
            "bake",
            fixture("samples/bush.obj").to_str().unwrap(),
            "-r",
            "32",
            "-o",
            "bush.vtex",
        ],
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let info = json(&vtex(d, &["inspect", "bush.vtex", "--json"]));
    let vdb = json(&vtex(
        d,
        &[
            "export",
            "bush.vtex",
            "--to",
            "vdb",
            "-o",
            "bush.vdb",
            "--level",
            "4",
            "--json",
        ],
    ));
    assert_eq!(vdb["resolution"], 16);
    let mit = json(&vtex(
        d,
        &[
            "export",
            "bush.vtex",
            "--to",
            "mitsuba",
            "-o",
            "m",
            "--level",
            "4",
            "--json",
        ],
    ));
    assert_eq!(mit["voxels"], vdb["voxels"]);

    // Mitsuba grids by their spec: resolution, channels, the texel's box.
    let bounds: Vec<f64> = info["bounds"]
        .as_array()
        .map(|b| {
            b.iter()
                .flat_map(|c| c.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()))
                .collect()
        })
        .expect("inspect reports bounds");
    let (res, ch, bbox, density) = read_vol(&d.join("m/density.vol"));
    assert_eq!((res, ch), ([16; 3], 1));
    for k in 0..6 {
        assert!(
            (bbox[k] as f64 - bounds[k]).abs() < 1e-6,
            "{bbox:?} vs {bounds:?}"
        );
    }
    let (_, ch, _, albedo) = read_vol(&d.join("m/albedo.vol"));
    assert_eq!(ch, 3);
    let (_, ch, _, sggx) = read_vol(&d.join("m/sggx.vol"));
    assert_eq!(ch, 6);
    assert!(albedo.iter().all(|a| (0.0..=1.0).contains(a)));
    // The occupied voxels are the ones the exporter counted, and each holds an SGGX matrix
    // (Mitsuba's order: xx, yy, zz, xy, xz, yz) that is positive semi-definite (its diagonal
    // and its 2 x 2 minors not negative, to f32 rounding).
    let occupied: Vec<usize> = (0..density.len()).filter(|&i| density[i] > 0.0).collect();
    assert!(density.iter().all(|x| x.is_finite() && *x >= 0.0));
    assert_eq!(occupied.len() as u64, mit["voxels"].as_u64().unwrap());
    for &i in &occupied {
        let [xx, yy, zz, xy, xz, yz]: [f32; 6] = sggx[6 * i..6 * i + 6].try_into().unwrap();
        let eps = 1e-5 * (xx + yy + zz).max(1e-30);
        assert!(
            xx >= -eps && yy >= -eps && zz >= -eps,
            "voxel {i}: {xx} {yy} {zz}"
        );
        for (a, b, c) in [(xx, yy, xy), (xx, zz, xz), (yy, zz, yz)] {
            assert!(
                a * b - c * c >= -eps * (a + b),
                "voxel {i}: minor {a} {b} {c}"
            );
        }
    }
    let scene = std::fs::read_to_string(d.join("m/scene.xml")).expect("scene");
    for needle in [
        "type=\"heterogeneous\"",
        "type=\"sggx\"",
        "density.vol",
        "albedo.vol",
        "sggx.vol",
        "name=\"S\"",
    ] {
        assert!(scene.contains(needle), "scene.xml lacks {needle}");
    }

    // The VDB's grids and values are read back by OpenVDB itself in .ci/run
    // (scripts/openvdb-check.sh compares every value with the Mitsuba grids checked above).
    let vdb_bytes = std::fs::read(d.join("bush.vdb")).expect("bush.vdb");
    assert_eq!(
        &vdb_bytes[..8],
        &0x5644_4220u64.to_le_bytes(),
        "OpenVDB's magic number, an int64 first in the file"
    );

    // The same bytes for the same texel at any thread count; bad requests refused.
    let again = vtex_in(
        d,
        &[
            "export",
            "bush.vtex",
            "--to",
            "vdb",
            "-o",
            "again.vdb",
            "--level",
            "4",
        ],
        Some(1),
    );
    assert!(again.status.success());
    assert_eq!(
        std::fs::read(d.join("bush.vdb")).unwrap(),
        std::fs::read(d.join("again.vdb")).unwrap()
    );
    assert_refused(
        &vtex(
            d,
            &[
                "export",
                "bush.vtex",
                "--to",
                "vdb",
                "-o",
                "x.vdb",
                "--level",
                "9",
            ],
        ),
        "--level 9: the texel has levels 0 to 5",
    );
    assert_refused(
        &vtex(d, &["export", "bush.vtex", "--to", "vdb", "-o", "x.png"]),
        "output must end in .vdb",
    );
    assert_refused(
        &vtex(
            d,
            &["export", "bush.vtex", "--to", "mitsuba", "-o", "bush.vdb"],
        ),
        "writes a folder, and this is a file",
    );
    assert!(!d.join("x.vdb").exists());
    let _ = texel;
}
