//! Opaque meshes rendered with their textures: the colour where the texture says, the mean of
//! what a pixel covers where the texture is finer than the pixels (the mip pyramid), and alpha
//! cut-outs seen through and shadowing as they are.

use super::*;

/// An 8-bit RGBA PNG of `w` x `h` from `f(x, y)`.
fn png(path: &Path, w: u32, h: u32, f: impl Fn(u32, u32) -> [u8; 4]) {
    let file = std::fs::File::create(path).unwrap();
    let mut e = png::Encoder::new(std::io::BufWriter::new(file), w, h);
    e.set_color(png::ColorType::Rgba);
    e.set_depth(png::BitDepth::Eight);
    let mut wr = e.write_header().unwrap();
    let mut data = Vec::new();
    for y in 0..h {
        for x in 0..w {
            data.extend(f(x, y));
        }
    }
    wr.write_image_data(&data).unwrap();
}

/// `halves.png`, 64 x 64: its left half red, its right half blue (sRGB 255: linear 1).
fn halves(d: &Path) {
    png(&d.join("halves.png"), 64, 64, |x, _| {
        if x < 32 {
            [255, 0, 0, 255]
        } else {
            [0, 0, 255, 255]
        }
    });
}

/// A square from (x0, y0) to (x0 + s, y0 + s) at height z with UVs 0..1 (OBJ: v up), its
/// material `m` from `m.mtl`.
fn square(d: &Path, name: &str, (x0, y0, s, z): (f64, f64, f64, f64), m: &str) {
    std::fs::write(
        d.join(name),
        format!(
            "mtllib m.mtl\nv {x0} {y0} {z}\nv {} {y0} {z}\nv {} {} {z}\nv {x0} {} {z}\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nusemtl {m}\nf 1/1 2/2 3/3 4/4\n",
            x0 + s,
            x0 + s,
            y0 + s,
            y0 + s
        ),
    )
    .unwrap();
}

/// Seen straight down from `height` over (0.5, 0.5), lit straight down with intensity 1 (a
/// lit point of albedo c is c), `size` pixels, the field of view just holding the unit square.
fn top_down(height: f64, size: u32) -> String {
    let fov = 2.0 * (0.5 / height).atan().to_degrees();
    format!(
        "[camera]\neye = [0.5, 0.5, {height}]\ntarget = [0.5, 0.5, 0.0]\nup = [0.0, 1.0, 0.0]\nfov = {fov}\nwidth = {size}\nheight = {size}\n[[light]]\nkind = \"directional\"\ndirection = [0.0, 0.0, -1.0]\n"
    )
}

fn render(d: &Path, scene: &str) -> vtex::render::image::Image {
    render_exr(d, scene, "out.exr").0
}

#[test]
fn an_opaque_mesh_shows_its_texture_and_its_mean_where_the_texture_is_finer_than_a_pixel() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    // The halves, and a 1-texel black and white checker.
    halves(d);
    png(&d.join("checker.png"), 256, 256, |x, y| {
        let v = if (x + y) % 2 == 0 { 255 } else { 0 };
        [v, v, v, 255]
    });
    std::fs::write(
        d.join("m.mtl"),
        "newmtl halves\nKd 1 1 1\nmap_Kd halves.png\nnewmtl checker\nKd 1 1 1\nmap_Kd checker.png\n",
    )
    .unwrap();
    square(d, "halves.obj", (0.0, 0.0, 1.0, 0.0), "halves");
    square(d, "checker.obj", (0.0, 0.0, 1.0, 0.0), "checker");
    let img = render(
        d,
        &format!("{}[[mesh]]\npath = \"halves.obj\"\n", top_down(4.0, 32)),
    );
    for y in 2..30 {
        for (x, want) in [(4, [1.0, 0.0, 0.0]), (27, [0.0, 0.0, 1.0])] {
            let p = img.pixels[(y * 32 + x) as usize];
            for k in 0..3 {
                assert!((p[k] - want[k]).abs() < 1e-4, "pixel {x},{y}: {p:?}");
            }
        }
    }
    // 30 pixels over 256 texels: each pixel covers 8.5 x 8.5 of the checker, whose linear
    // mean is 0.5; read bilinearly at the finest level, pixels fall anywhere in 0..1 (each
    // pixel centre lands at another fraction of a texel), as the level-0 image shows.
    let img = render(
        d,
        &format!("{}[[mesh]]\npath = \"checker.obj\"\n", top_down(4.0, 30)),
    );
    let worst = (2..28)
        .flat_map(|y| (2..28).map(move |x| (x, y)))
        .map(|(x, y)| (img.pixels[y * 30 + x][0] - 0.5).abs())
        .fold(0f32, f32::max);
    assert!(worst < 0.03, "the pyramid's mean: worst {worst}");
    // What a bilinear read of the finest level alone would give at those pixel centres: far
    // from the mean, so the check above tells the pyramid from no pyramid.
    let checker = |x: i64, y: i64| ((x + y).rem_euclid(2) == 0) as u8 as f64;
    let naive = |px: usize, py: usize| {
        let (tx, ty) = (
            (px as f64 + 0.5) / 30.0 * 256.0 - 0.5,
            (py as f64 + 0.5) / 30.0 * 256.0 - 0.5,
        );
        let (x0, y0) = (tx.floor(), ty.floor());
        let (fx, fy) = (tx - x0, ty - y0);
        let (x0, y0) = (x0 as i64, y0 as i64);
        checker(x0, y0) * (1.0 - fx) * (1.0 - fy)
            + checker(x0 + 1, y0) * fx * (1.0 - fy)
            + checker(x0, y0 + 1) * (1.0 - fx) * fy
            + checker(x0 + 1, y0 + 1) * fx * fy
    };
    let naive_worst = (2..28)
        .flat_map(|y| (2..28).map(move |x| (x, y)))
        .map(|(x, y)| (naive(x, y) - 0.5).abs())
        .fold(0f64, f64::max);
    assert!(naive_worst > 0.3, "{naive_worst}");
    // A colour written in the scene replaces the file's material, texture and all.
    let img = render(
        d,
        &format!(
            "{}[[mesh]]\npath = \"halves.obj\"\ncolor = [0.2, 0.3, 0.4]\n",
            top_down(4.0, 32)
        ),
    );
    let p = img.pixels[16 * 32 + 4];
    assert!(
        (p[0] - 0.2).abs() < 1e-4 && (p[2] - 0.4).abs() < 1e-4,
        "{p:?}"
    );
}

#[test]
fn alpha_cut_outs_are_seen_through_and_cast_the_shadow_they_have() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    // A leaf card whose left half is cut out (map_d alpha 0), above a white ground.
    png(&d.join("card.png"), 16, 16, |x, _| {
        [0, 255, 0, if x < 8 { 0 } else { 255 }]
    });
    std::fs::write(
        d.join("m.mtl"),
        "newmtl card\nKd 1 1 1\nmap_Kd card.png\nmap_d card.png\nnewmtl white\nKd 1 1 1\n",
    )
    .unwrap();
    square(d, "card.obj", (0.25, 0.25, 0.5, 0.2), "card");
    square(d, "ground.obj", (-1.0, -1.0, 3.0, 0.0), "white");
    let head = top_down(4.0, 32);
    let img = render(
        d,
        &format!("{head}[[mesh]]\npath = \"card.obj\"\n[[mesh]]\npath = \"ground.obj\"\n"),
    );
    // Pixels 10..14 see the card's left (cut out: the ground, white, lit), 18..22 its right
    // (green); rows over the card's middle. The light is straight down: the ground under the
    // cut-out is lit, under the card's right half it is in shadow.
    for y in 12..20 {
        for x in 10..14 {
            let p = img.pixels[(y * 32 + x) as usize];
            assert!(
                (p[0] - 1.0).abs() < 1e-4 && (p[1] - 1.0).abs() < 1e-4,
                "cut out {x},{y}: {p:?}"
            );
        }
        for x in 18..22 {
            let p = img.pixels[(y * 32 + x) as usize];
            assert!(
                p[0].abs() < 1e-4 && (p[1] - 1.0).abs() < 1e-4,
                "card {x},{y}: {p:?}"
            );
        }
    }
    // A light travelling toward -x at 45 degrees: the card's opaque right half (x 0.5..0.75,
    // z 0.2) shadows the ground at x 0.3..0.55, seen through the cut-out; the cut-out half
    // shadows nothing (ground x 0.11: its shadow ray crosses the card at x 0.31, cut out).
    let tilted = head.replace(
        "direction = [0.0, 0.0, -1.0]",
        "direction = [-1.0, 0.0, -1.0]",
    );
    let img = render(
        d,
        &format!("{tilted}[[mesh]]\npath = \"ground.obj\"\n[[mesh]]\npath = \"card.obj\"\n"),
    );
    let cos = std::f32::consts::FRAC_1_SQRT_2;
    // Pixel column px looks at ground x = (px + 0.5) / 32.
    for y in 12..20 {
        let shadowed = img.pixels[y * 32 + 12];
        assert!(
            shadowed[0].abs() < 1e-4,
            "ground x 0.39 through the cut-out: {shadowed:?}"
        );
        let lit = img.pixels[y * 32 + 3];
        assert!((lit[0] - cos).abs() < 1e-4, "ground x 0.11: {lit:?}");
        let card = img.pixels[y * 32 + 20];
        assert!(
            card[0].abs() < 1e-4 && (card[1] - cos).abs() < 1e-4,
            "card: {card:?}"
        );
    }
}

#[test]
fn a_texel_tinted_by_its_base_takes_the_base_texture_at_every_level() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    halves(d);
    std::fs::write(
        d.join("m.mtl"),
        "newmtl base\nKd 1 1 1\nmap_Kd halves.png\n",
    )
    .unwrap();
    square(d, "base.obj", (0.0, 0.0, 1.0, 0.0), "base");
    bake_lawn(d, "16", &["--cyclic", "--bounds", "0,0,0,1,1,1"]);
    let head = top_down(3.0, 48).replace(
        "direction = [0.0, 0.0, -1.0]\n",
        "direction = [-0.3, 0.2, -1.0]\nintensity = 2.0\n",
    );
    let texel = |tint: &str, base: &str| {
        format!(
            "{head}ambient = [0.1, 0.1, 0.1]\n[[texel]]\nmesh = \"base.obj\"\ntexel = \"t.vtex\"\nheight = 0.1\ntiles = [4.0, 4.0]\n{tint}{base}"
        )
        .replace("ambient = [0.1, 0.1, 0.1]\n", "")
        .replacen("[camera]", "ambient = [0.1, 0.1, 0.1]\n[camera]", 1)
    };
    // Every octree level: the tinted image is the untinted one times the base's colour under
    // each pixel, red on the left half and blue on the right (columns by the seam and by the
    // sides excepted, where the footprint's mip level mixes the two: the texture repeats, so
    // its left side borders blue).
    for level in 0..=4 {
        let max = format!("max_level = {level}.0\n");
        let plain = render(d, &format!("{max}{}", texel("", "base = false\n")));
        let tinted = render(
            d,
            &format!("{max}{}", texel("tint = \"base\"\n", "base = false\n")),
        );
        let mut lit = 0;
        for y in 0..48 {
            for x in (3..20).chain(28..45) {
                let (a, b) = (plain.pixels[y * 48 + x], tinted.pixels[y * 48 + x]);
                let want = if x < 24 {
                    [a[0], 0.0, 0.0]
                } else {
                    [0.0, 0.0, a[2]]
                };
                for k in 0..3 {
                    assert!(
                        (b[k] - want[k]).abs() <= 1e-5 * a[k].max(1.0),
                        "level {level} pixel {x},{y}: {b:?} vs {a:?}"
                    );
                }
                lit += (a[0] > 0.01) as usize;
            }
        }
        assert!(lit > 500, "level {level}: the texel is seen ({lit} pixels)");
    }
    // The base under a tinted texel shows the base's own colours (a transparent medium,
    // tau = 0, lets every ray reach it).
    let img = render(d, &format!("tau = 0.0\n{}", texel("tint = \"base\"\n", "")));
    for y in 4..44 {
        let (red, blue) = (img.pixels[y * 48 + 8], img.pixels[y * 48 + 40]);
        assert!(red[0] > 0.1 && red[1] == 0.0 && red[2] == 0.0, "{red:?}");
        assert!(
            blue[2] > 0.1 && blue[0] == 0.0 && blue[1] == 0.0,
            "{blue:?}"
        );
    }
    // A base whose UVs are an atlas (the whole square reads u 0.05..0.2 of the texture, all
    // red) with the texel placed by whole tiles per patch: red everywhere, and the map says it
    // did not place by UVs.
    std::fs::write(
        d.join("atlas.obj"),
        "mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0.05 0.05\nvt 0.2 0.05\nvt 0.2 0.2\nvt 0.05 0.2\nusemtl base\nf 1/1 2/2 3/3 4/4\n",
    )
    .unwrap();
    let atlas = |tint: &str| {
        texel(tint, "base = false\n")
            .replace("base.obj", "atlas.obj")
            .replace(
                "tiles = [4.0, 4.0]\n",
                "tiles = [4.0, 4.0]\nplacement = \"patch\"\n",
            )
    };
    let plain = render(d, &atlas(""));
    let tinted = render(d, &atlas("tint = \"base\"\n"));
    let mut lit = 0;
    for (a, b) in plain.pixels.iter().zip(&tinted.pixels) {
        assert!((b[0] - a[0]).abs() <= 1e-5 * a[0].max(1.0) && b[1] == 0.0 && b[2] == 0.0);
        lit += (a[0] > 0.01) as usize;
    }
    assert!(lit > 500, "{lit}");
    let out = json(&vtex(
        d,
        &[
            "map",
            "atlas.obj",
            "--texel",
            "t.vtex",
            "--height",
            "0.1",
            "--tiles",
            "4,4",
            "--placement",
            "patch",
            "-o",
            "a.vpatch",
            "--json",
        ],
    ));
    assert_eq!(out["uses_uvs"], false);
    // A patch set carries its base's material (`.vpatch` version 2): it tints too.
    let out = vtex(
        d,
        &[
            "map", "base.obj", "--texel", "t.vtex", "--height", "0.1", "-o", "b.vpatch",
        ],
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let (tinted, _) = render_exr(
        d,
        &format!("{head}[[texel]]\npatches = \"b.vpatch\"\ntint = \"base\"\n"),
        "b-tinted.exr",
    );
    let (plain, _) = render_exr(
        d,
        &format!("{head}[[texel]]\npatches = \"b.vpatch\"\n"),
        "b-plain.exr",
    );
    assert_ne!(tinted.pixels, plain.pixels);
}

/// A patch set carries its base's UVs and material (`.vpatch` version 2), so a `patches`
/// table tints as the same base mapped in the scene does: the fox's fur, byte for byte; a set
/// whose base cannot tint is refused, with why.
#[test]
fn a_tinted_patch_set_renders_as_the_base_mapped_in_the_scene() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let texel = bake_lawn(d, "16", &[]);
    let fox = asset("animal-fox.obj");
    let out = vtex(
        d,
        &[
            "map",
            fox.to_str().unwrap(),
            "--texel",
            texel.to_str().unwrap(),
            "-o",
            "fox.vpatch",
            "--height",
            "0.07",
            "--tiles",
            "2,2",
            "--placement",
            "patch",
            "--json",
        ],
    );
    let v = json(&out);
    assert!(v["base_material"].is_u64(), "{v}");
    let view = "[camera]\neye = [3.5, 1.9, 1.9]\ntarget = [0.0, 0.6, -0.35]\nup = [0.0, 1.0, 0.0]\nfov = 38.0\nwidth = 40\nheight = 40\n[[light]]\nkind = \"directional\"\ndirection = [-0.5, -0.8, -0.4]\n";
    let (mapped, _) = render_exr(
        d,
        &format!(
            "{view}[[texel]]\nmesh = \"{}\"\ntexel = \"t.vtex\"\nheight = 0.07\ntiles = [2.0, 2.0]\nplacement = \"patch\"\ntint = \"base\"\n",
            fox.display()
        ),
        "mapped.exr",
    );
    let (set, _) = render_exr(
        d,
        &format!("{view}[[texel]]\npatches = \"fox.vpatch\"\ntint = \"base\"\n"),
        "set.exr",
    );
    assert_eq!(mapped.pixels, set.pixels, "the patch set tints otherwise");
    let (plain, _) = render_exr(
        d,
        &format!("{view}[[texel]]\npatches = \"fox.vpatch\"\n"),
        "plain.exr",
    );
    assert_ne!(plain.pixels, set.pixels, "the tint changes the picture");
    // Cubes without UVs carry no base to tint by.
    let out = vtex(
        d,
        &[
            "map",
            fixture("bases/cubes.obj").to_str().unwrap(),
            "--texel",
            "t.vtex",
            "-o",
            "cubes.vpatch",
            "--height",
            "0.1",
        ],
    );
    assert!(out.status.success(), "{}", stderr(&out));
    render_refused(
        d,
        &format!("{view}[[texel]]\npatches = \"cubes.vpatch\"\ntint = \"base\"\n"),
        "does not carry",
    );
}
