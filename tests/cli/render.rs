use super::*;

fn scene(d: &Path, extra: &str) -> PathBuf {
    let root = root().join("fixtures");
    let text = format!(
        "background = [0.5, 0.6, 0.8]\n[camera]\neye = [0.5, -0.8, 0.8]\ntarget = [0.5, 0.5, 0.0]\nwidth = 40\nheight = 30\n[[light]]\nkind = \"directional\"\ndirection = [-0.3, 0.5, -1.0]\nintensity = 2.0\n[[texel]]\nmesh = \"{}\"\nsample = \"{}\"\nresolution = 16\ncyclic = true\nbounds = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]\nheight = 0.2\ntiles = [2.0, 2.0]\n{extra}",
        root.join("bases/plane.obj").display(),
        root.join("samples/lawn.obj").display()
    );
    let p = d.join("scene.toml");
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn rays_exactly_along_a_shared_patch_edge_see_the_surface() {
    // Regression (a one-pixel seam down figure 7): the field's quads share edges at
    // x = 0.1 k; the camera looks straight down the plane x = 2.6 with an odd width, so the
    // middle column's rays lie exactly in it. They must see the shells or the base like
    // their neighbours, never the background (magenta here), in the volume and in the
    // reference.
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let root = root().join("fixtures");
    let text = format!(
        "background = [1.0, 0.0, 1.0]\n[camera]\neye = [2.6, -1.6, 1.4]\ntarget = [2.6, 1.4, 0.0]\nfov = 45\nwidth = 41\nheight = 31\n[[light]]\nkind = \"directional\"\ndirection = [-0.4, 0.6, -1.0]\nintensity = 2.0\n[[texel]]\nmesh = \"{}\"\nsample = \"{}\"\nresolution = 16\ncyclic = true\nbounds = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]\nheight = 0.08\ntiles = [6.0, 6.0]\n",
        root.join("bases/field.obj").display(),
        root.join("samples/lawn.obj").display()
    );
    std::fs::write(d.join("scene.toml"), text).unwrap();
    for mode in [None, Some("--reference")] {
        let mut args = vec!["render", "scene.toml", "-o", "seam.exr", "-q"];
        args.extend(mode);
        let out = vtex(d, &args);
        assert!(out.status.success(), "{}", stderr(&out));
        let img = vtex::render::image::read(&d.join("seam.exr")).expect("reads");
        let w = img.width as usize;
        let background = |p: [f32; 3]| p[0] > 0.9 && p[1] < 0.1 && p[2] > 0.9;
        let mut rows = 0;
        for y in 0..img.height as usize {
            let px = |x: usize| img.pixels[y * w + x];
            if background(px(w / 2 - 1)) || background(px(w / 2 + 1)) {
                continue; // beyond the far edge
            }
            rows += 1;
            assert!(
                !background(px(w / 2)),
                "{mode:?}: row {y} of the middle column sees the background"
            );
        }
        assert!(rows >= 10, "{mode:?}: only {rows} rows see the surface");
    }
}

#[test]
fn bench_views_are_checked_before_anything_is_written() {
    // `bench fidelity --views` names views; an unknown one is refused with the list, and
    // `--views` on another benchmark is refused, both before the work folder is made.
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let work = d.join("work");
    let w = work.to_str().unwrap();
    let fixtures = root().join("fixtures");
    let f = fixtures.to_str().unwrap();
    let out = vtex(
        d,
        &[
            "bench",
            "fidelity",
            "--views",
            "lawn-middle,nope",
            "--work",
            w,
            "--fixtures",
            f,
        ],
    );
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("\"nope\"") && stderr(&out).contains("bush-far"));
    let out = vtex(
        d,
        &["bench", "render", "--views", "lawn-middle", "--work", w],
    );
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(!work.exists());
}

#[test]
fn a_pixel_offset_of_one_pixel_shifts_the_image_by_one_column() {
    // At 1 spp every sample sits at its pixel's centre plus the offset, so moving the camera
    // by a whole pixel must give the neighbouring pixels' values exactly, in both modes.
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let s = scene(d, "");
    let s = s.to_str().unwrap();
    for mode in [None, Some("--reference")] {
        let mut images = Vec::new();
        for (name, offset) in [("c.exr", "0,0"), ("r.exr", "1,0"), ("u.exr", "0,-1")] {
            let mut args = vec!["render", s, "-o", name, "--pixel-offset", offset, "-q"];
            args.extend(mode);
            let out = vtex(d, &args);
            assert!(out.status.success(), "{}", stderr(&out));
            images.push(vtex::render::image::read(&d.join(name)).expect("reads"));
        }
        let (w, h) = (images[0].width as usize, images[0].height as usize);
        let px = |i: usize, x: usize, y: usize| images[i].pixels[y * w + x];
        for y in 0..h {
            for x in 0..w {
                if x + 1 < w {
                    assert_eq!(px(1, x, y), px(0, x + 1, y), "{mode:?} right at {x},{y}");
                }
                if y >= 1 {
                    assert_eq!(px(2, x, y), px(0, x, y - 1), "{mode:?} up at {x},{y}");
                }
            }
        }
    }
    let out = vtex(d, &["render", s, "-o", "x.exr", "--pixel-offset", "0.5"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(!d.join("x.exr").exists());
}

#[test]
fn every_lookup_renders_its_own_image_at_any_thread_count() {
    // The three ways of reading a level: each renders, the same bytes on 1 and 2 threads,
    // and no two give the same picture (the key is not ignored).
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let mut images = Vec::new();
    for lookup in ["trilinear", "smooth", "nearest"] {
        let s = scene(d, "");
        let text = format!(
            "lookup = \"{lookup}\"\n{}",
            std::fs::read_to_string(&s).unwrap()
        );
        std::fs::write(&s, text).unwrap();
        let mut bytes = Vec::new();
        for threads in [1, 2] {
            let out = vtex_in(
                d,
                &["render", "scene.toml", "-o", "l.exr", "-q"],
                Some(threads),
            );
            assert!(out.status.success(), "{lookup}: {}", stderr(&out));
            bytes.push(std::fs::read(d.join("l.exr")).unwrap());
        }
        assert!(
            bytes[0] == bytes[1],
            "{lookup}: thread count changes the image"
        );
        images.push(bytes.pop().unwrap());
    }
    assert!(images[0] != images[1] && images[0] != images[2] && images[1] != images[2]);
}

#[test]
fn a_subdivided_flat_plane_renders_as_the_one_shell_it_tiles() {
    // A 12 x 8 grid of quads, one tile per patch, merges into one shell: the same bytes as
    // the single quad with 12 x 8 tiles (its corners, normals and heights are the same
    // values), at any thread count; unmerged (`merge_shells = false`) it is the same picture
    // within the rounding of 96 pairs of crossings.
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let (nx, ny) = (12u32, 8u32);
    let mut obj = String::new();
    for j in 0..=ny {
        for i in 0..=nx {
            obj += &format!("v {} {} 0\n", i as f32 * 0.25, j as f32 * 0.25);
        }
    }
    for j in 0..ny {
        for i in 0..nx {
            let a = j * (nx + 1) + i + 1;
            obj += &format!("f {a} {} {} {}\n", a + 1, a + nx + 2, a + nx + 1);
        }
    }
    std::fs::write(d.join("grid.obj"), obj).unwrap();
    std::fs::write(
        d.join("quad.obj"),
        "v 0 0 0\nv 3 0 0\nv 3 2 0\nv 0 2 0\nf 1 2 3 4\n",
    )
    .unwrap();
    let lawn = root().join("fixtures/samples/lawn.obj");
    let write = |name: &str, mesh: &str, tiles: [u32; 2], extra: &str| {
        let text = format!(
            "{extra}background = [0.5, 0.6, 0.8]\n[camera]\neye = [1.5, -0.6, 0.35]\ntarget = [1.5, 2.0, 0.0]\nwidth = 48\nheight = 32\n[[light]]\nkind = \"directional\"\ndirection = [-0.3, 0.5, -1.0]\nintensity = 2.0\n[[texel]]\nmesh = \"{mesh}\"\nsample = \"{}\"\nresolution = 16\ncyclic = true\nbounds = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]\nheight = 0.1\ntiles = [{}, {}]\n",
            lawn.display(),
            tiles[0],
            tiles[1]
        );
        std::fs::write(d.join(name), text).unwrap();
    };
    write("grid.toml", "grid.obj", [1, 1], "");
    write("apart.toml", "grid.obj", [1, 1], "merge_shells = false\n");
    write("quad.toml", "quad.obj", [nx, ny], "");
    let render = |scene: &str, out: &str, threads: usize| {
        let o = vtex_in(
            d,
            &["render", scene, "-o", out, "--json", "-q"],
            Some(threads),
        );
        assert!(o.status.success(), "{scene}: {}", stderr(&o));
        (json(&o), std::fs::read(d.join(out)).unwrap())
    };
    let (g, grid) = render("grid.toml", "grid.exr", 1);
    let (_, grid2) = render("grid.toml", "grid2.exr", 2);
    let (q, quad) = render("quad.toml", "quad.exr", 2);
    let (a, _) = render("apart.toml", "apart.exr", 2);
    assert_eq!(
        (g["shells"].as_u64(), g["merged_shells"].as_u64()),
        (Some(96), Some(1))
    );
    assert_eq!(
        (a["shells"].as_u64(), a["merged_shells"].as_u64()),
        (Some(96), Some(96))
    );
    assert_eq!(q["merged_shells"].as_u64(), Some(1));
    assert!(grid == grid2, "thread count changes the merged image");
    assert!(grid == quad, "the merged grid is not the quad's image");
    let read = |f: &str| vtex::render::image::read(&d.join(f)).expect("reads").pixels;
    let (m, u) = (read("grid.exr"), read("apart.exr"));
    let mut sq = 0.0f64;
    for (p, q) in m.iter().zip(&u) {
        for c in 0..3 {
            sq += ((p[c] - q[c]) as f64).powi(2);
        }
    }
    let rmse = (sq / (3 * m.len()) as f64).sqrt();
    // Crossings of neighbour shells round differently from one crossing of the merged
    // shell: texture coordinates move by ~1e-6 of a tile, so a sample on a cell's side may
    // fall into its neighbour. A pixel or two may change; the picture does not.
    assert!(rmse < 2e-3, "merged vs unmerged RMSE {rmse}");
}

/// Render `scene` in `d` to `out` at `threads` threads: its `--json` report and the bytes.
fn render_in(d: &Path, scene: &str, out: &str, threads: usize, extra: &[&str]) -> (Value, Vec<u8>) {
    let mut args = vec!["render", scene, "-o", out, "--json", "-q"];
    args.extend(extra);
    let o = vtex_in(d, &args, Some(threads));
    assert!(o.status.success(), "{scene}: {}", stderr(&o));
    (json(&o), std::fs::read(d.join(out)).unwrap())
}

/// A scene whose value of `key` is out of range is refused: exit 2, naming the file and the
/// key, nothing written.
fn assert_key_refused(d: &Path, scene: &str, key: &str) {
    let o = vtex(d, &["render", scene, "-o", "bad.exr"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains(scene) && stderr(&o).contains(key),
        "{}",
        stderr(&o)
    );
    assert!(!d.join("bad.exr").exists());
}

#[test]
fn the_world_reference_is_the_reference_on_a_flat_plane_and_needs_reference() {
    // On the plane's flat shell the world-straight ray's texture-space path is the chord:
    // the same bytes as `--reference`. `--world` alone is a usage error, nothing written.
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    scene(d, "");
    let (c, chord) = render_in(d, "scene.toml", "chord.exr", 2, &["--reference"]);
    let (w, world) = render_in(d, "scene.toml", "world.exr", 2, &["--reference", "--world"]);
    assert_eq!(c["mode"], "reference");
    assert_eq!(w["mode"], "reference-world");
    assert!(chord == world, "a flat shell's world reference differs");
    let o = vtex(d, &["render", "scene.toml", "-o", "bad.exr", "--world"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("reference"), "{}", stderr(&o));
    assert!(!d.join("bad.exr").exists());
}

#[test]
fn light_from_the_eye_lights_every_texel_point_the_eye_sees() {
    // The hot spot's limit: with a point light at the camera, each texel point's shadow ray
    // runs back along the view ray that reached it through a gap, so nothing shadows it:
    // the picture is the unshadowed one (to rounding: the two directions agree to 1e-16).
    // Without the hot spot (`hot_spot = 0`) the volume shadows itself and is darker.
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let write = |name: &str, extra: &str| {
        let text = format!(
            "{extra}\n[camera]\neye = [0.5, -0.7, 0.6]\ntarget = [0.5, 0.6, 0.0]\nwidth = 48\nheight = 36\n[[light]]\nkind = \"point\"\nposition = [0.5, -0.7, 0.6]\nintensity = 2.0\n{}",
            on_plane(
                "bush.obj",
                "height = 0.25\ntiles = [4.0, 4.0]\nbase = false\n"
            )
        );
        std::fs::write(d.join(name), text).unwrap();
    };
    write("hot.toml", "");
    write("unshadowed.toml", "shadows = false");
    write("cold.toml", "hot_spot = 0.0");
    write("bad.toml", "hot_spot = -1.0");
    for (scene, out) in [
        ("hot.toml", "hot.exr"),
        ("unshadowed.toml", "un.exr"),
        ("cold.toml", "cold.exr"),
    ] {
        render_in(d, scene, out, 2, &[]);
    }
    let read = |f: &str| vtex::render::image::read(&d.join(f)).expect("reads").pixels;
    let (hot, un, cold) = (read("hot.exr"), read("un.exr"), read("cold.exr"));
    let mean = |img: &[[f32; 3]]| img.iter().map(|p| p[1] as f64).sum::<f64>() / img.len() as f64;
    for (a, b) in hot.iter().zip(&un) {
        for c in 0..3 {
            assert!(
                (a[c] - b[c]).abs() <= 1e-5 * b[c].max(1e-3),
                "{a:?} vs unshadowed {b:?}"
            );
        }
    }
    assert!(mean(&un) > 0.01, "the bushes are seen");
    assert!(
        mean(&cold) < 0.97 * mean(&un),
        "without the hot spot: {} against {}",
        mean(&cold),
        mean(&un)
    );
    assert_key_refused(d, "bad.toml", "hot_spot");
}

#[test]
fn light_depth_tables_stand_in_for_the_shadow_walk_past_the_hot_spot() {
    // Bushes on a flat plane (one affine shell) under a directional light: shadow rays
    // read the light-depth tables where their level has one, and the picture is the
    // walked one but for the interpolation within a cell of the shadow's level (measured
    // RMSE 0.0029, mean green 0.16% apart; the bound is 3x that). Off: no lookups. The
    // same bytes at 1 and 2 threads.
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let write = |name: &str, tables: &str| {
        let text = format!(
            "shadow_tables = {tables}\n[camera]\neye = [0.5, -0.6, 0.5]\ntarget = [0.5, 0.6, 0.0]\nwidth = 64\nheight = 48\n[[light]]\nkind = \"directional\"\ndirection = [-0.3, 0.5, -1.0]\nintensity = 2.0\n{}",
            on_plane("bush.obj", "height = 0.06\ntiles = [16.0, 16.0]\n")
        );
        std::fs::write(d.join(name), text).unwrap();
    };
    write("tables.toml", "true");
    write("walked.toml", "false");
    write("bad.toml", "\"yes\"");
    let (j1, a) = render_in(d, "tables.toml", "t1.exr", 1, &[]);
    let (_, b) = render_in(d, "tables.toml", "t2.exr", 2, &[]);
    assert!(a == b, "thread count changes the image");
    let (j0, _) = render_in(d, "walked.toml", "walked.exr", 2, &[]);
    let lookups = j1["shadow_lookups"].as_u64().unwrap();
    assert!(lookups > 0, "no shadow ray read a table: {j1}");
    assert_eq!(j0["shadow_lookups"], 0);
    assert!(j1["shadow_steps"].as_u64() < j0["shadow_steps"].as_u64());
    let read = |f: &str| vtex::render::image::read(&d.join(f)).expect("reads");
    let c = vtex::render::image::compare(&read("t1.exr"), &read("walked.exr")).expect("size");
    assert!(c.rmse < 0.009, "tables vs walk RMSE {}", c.rmse);
    let (gt, gw) = (c.mean_a[1], c.mean_b[1]);
    assert!((gt / gw - 1.0).abs() < 0.005, "mean green {gt} vs {gw}");
    assert_key_refused(d, "bad.toml", "\"yes\"");
}

#[test]
fn shadow_lookup_reads_the_grounds_shadows_and_leaves_texel_points_alone() {
    // `shadow_lookup` is how shadow rays from opaque points (the base under the lawn) read
    // a level: without a base the trilinear and nearest pictures are the same bytes (texel
    // points' shadow rays read the nearest cells either way); with it the ground's shadows
    // change, by a fraction of their light (measured mean green 0.45% apart, RMSE 0.023
    // on this close view of thin blades), and "cubic" is refused.
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let write = |name: &str, lookup: &str, base: bool| {
        let text = format!(
            "shadow_lookup = \"{lookup}\"\n[camera]\neye = [0.5, 0.3, 1.2]\ntarget = [0.5, 0.5, 0.0]\nwidth = 48\nheight = 48\n[[light]]\nkind = \"directional\"\ndirection = [-0.5, 0.3, -0.6]\nintensity = 2.0\n{}",
            on_plane(
                "lawn.obj",
                &format!(
                    "cyclic = true\nbounds = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]\nheight = 0.15\ntiles = [3.0, 3.0]\nbase = {base}\nbase_color = [0.6, 0.5, 0.4]\n"
                )
            )
        );
        std::fs::write(d.join(name), text).unwrap();
    };
    write("tri.toml", "trilinear", true);
    write("near.toml", "nearest", true);
    write("tri-bare.toml", "trilinear", false);
    write("near-bare.toml", "nearest", false);
    write("bad.toml", "cubic", true);
    let (_, a) = render_in(d, "tri-bare.toml", "a.exr", 2, &[]);
    let (_, b) = render_in(d, "near-bare.toml", "b.exr", 2, &[]);
    assert!(a == b, "texel points' shadows changed with shadow_lookup");
    let (_, t) = render_in(d, "tri.toml", "t.exr", 2, &[]);
    let (_, n) = render_in(d, "near.toml", "n.exr", 2, &[]);
    assert!(t != n, "the ground's shadows did not change");
    let read = |f: &str| vtex::render::image::read(&d.join(f)).expect("reads").pixels;
    let green = |f: &str| read(f).iter().map(|p| p[1] as f64).sum::<f64>();
    let (gt, gn) = (green("t.exr"), green("n.exr"));
    assert!((gt / gn - 1.0).abs() < 0.02, "mean green {gt} vs {gn}");
    assert_key_refused(d, "bad.toml", "cubic");
}

#[test]
fn the_grounds_shadow_rays_stand_for_the_pixels_footprint_on_the_ground() {
    // A lawn seen low, its ground in the blades' shadows: a shadow ray from the ground
    // stands for the pixel's footprint there, `pi r^2 / (n . v)`, seen from the light
    // (`shadow_footprint = "surface"`, the default), not for the view cone's disc
    // ("cone"). Against the source triangles' image (`--reference`, 64 spp: the truth of
    // the pixel's average), the surface footprint's 1-spp image must be the closer
    // (measured: RMSE 0.0668 against 0.0754); the same bytes at 1 and 2 threads; "disc"
    // refused.
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let write = |name: &str, footprint: &str| {
        let text = format!(
            "shadow_footprint = \"{footprint}\"\n[camera]\neye = [0.2, -0.4, 0.25]\ntarget = [1.6, 2.4, 0.0]\nwidth = 64\nheight = 48\n[[light]]\nkind = \"directional\"\ndirection = [-0.4, 0.6, -1.0]\nintensity = 2.5\n{}",
            on_plane(
                "lawn.obj",
                "cyclic = true\nbounds = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]\nheight = 0.06\ntiles = [12.0, 12.0]\nbase = true\nbase_color = [0.6, 0.5, 0.4]\n"
            )
        );
        std::fs::write(d.join(name), text).unwrap();
    };
    write("surface.toml", "surface");
    write("cone.toml", "cone");
    write("bad.toml", "disc");
    let (_, s1) = render_in(d, "surface.toml", "s.exr", 1, &[]);
    let (_, s2) = render_in(d, "surface.toml", "s2.exr", 2, &[]);
    assert!(s1 == s2, "thread count changed the image");
    render_in(d, "cone.toml", "c.exr", 2, &[]);
    render_in(
        d,
        "surface.toml",
        "ref.exr",
        2,
        &["--reference", "--spp", "64"],
    );
    let read = |f: &str| vtex::render::image::read(&d.join(f)).expect("reads");
    let truth = read("ref.exr");
    let err = |f: &str| {
        vtex::render::image::compare(&read(f), &truth)
            .expect("same size")
            .rmse
    };
    let (surface, cone) = (err("s.exr"), err("c.exr"));
    assert!(
        surface < cone,
        "surface footprint {surface} against the cone's {cone}"
    );
    assert_key_refused(d, "bad.toml", "disc");
}

#[test]
fn the_rays_tail_read_coarser_moves_each_pixel_by_under_a_tenth_of_its_light() {
    // Where less than `tail_lod` (0.1) of a view ray's light is left, the rest is read from
    // the nearest cells and a level coarser per decade. The walk up to there is the same, so
    // a pixel moves by at most 0.1 times the radiance of what lies behind that point, which
    // is bounded here by twice the brightest pixel (a margin for local radiance that no ray
    // sees first). Dense bushes seen low, so that rays reach it (measured: 0.033 against the
    // bound 0.12; the rule from the first step, tail_lod = 1, moves a pixel by 0.28).
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let write = |name: &str, tail: &str| {
        let text = format!(
            "tail_lod = {tail}\n[camera]\neye = [0.5, -0.6, 0.35]\ntarget = [0.5, 0.6, 0.0]\nwidth = 64\nheight = 48\n[[light]]\nkind = \"directional\"\ndirection = [-0.3, 0.5, -1.0]\nintensity = 2.0\n{}",
            on_plane("bush.obj", "height = 0.25\ntiles = [4.0, 4.0]\n")
        );
        std::fs::write(d.join(name), text).unwrap();
    };
    write("tail.toml", "0.1");
    write("exact.toml", "0");
    write("bad.toml", "1.5");
    let render = |scene: &str, out: &str, threads: usize| render_in(d, scene, out, threads, &[]).1;
    let (a, b) = (
        render("tail.toml", "t1.exr", 1),
        render("tail.toml", "t2.exr", 2),
    );
    assert!(a == b, "thread count changes the image");
    render("exact.toml", "exact.exr", 2);
    let read = |f: &str| vtex::render::image::read(&d.join(f)).expect("reads").pixels;
    let (t, e) = (read("t1.exr"), read("exact.exr"));
    let brightest = e
        .iter()
        .flat_map(|p| p.iter().take(3))
        .fold(0f32, |m, &x| m.max(x));
    let worst = (t.iter().zip(&e))
        .flat_map(|(p, q)| (0..3).map(move |c| (p[c] - q[c]).abs()))
        .fold(0f32, f32::max);
    assert!(worst > 0.0, "the tail rule never engaged");
    assert!(
        worst <= 0.1 * 2.0 * brightest,
        "a pixel moved by {worst}, the brightest is {brightest}"
    );
    assert_key_refused(d, "bad.toml", "tail_lod");
}

#[test]
fn shell_level_of_detail_keeps_the_picture_and_leaves_the_reference_alone() {
    // The hill's 578 curved patches are a grid: a tree of merged shells, used where a node
    // is within a quarter of the cone's radius of its patches. The picture stays that of
    // the patches (a shift of a fraction of a footprint where a ray crosses a node: RMSE
    // well under the 1-spp error, which is about 0.03 here), the same at any thread count;
    // the reference traces the patches whatever `shell_lod` says.
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let write = |name: &str, lod: &str| {
        let text = format!(
            "shell_lod = {lod}\nbackground = [0.5, 0.6, 0.8]\n[camera]\neye = [1.0, -1.6, 1.1]\ntarget = [1.0, 0.6, 0.1]\nwidth = 64\nheight = 48\n[[light]]\nkind = \"directional\"\ndirection = [-0.3, 0.5, -1.0]\nintensity = 2.0\n[[texel]]\nmesh = \"{}\"\nsample = \"{}\"\nresolution = 16\ncyclic = true\nbounds = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]\nheight = 0.06\ntiles = [12.0, 12.0]\n",
            fixture("bases/hill.obj").display(),
            fixture("samples/lawn.obj").display()
        );
        std::fs::write(d.join(name), text).unwrap();
    };
    write("lod.toml", "0.25");
    write("off.toml", "0");
    write("bad.toml", "-1");
    let render = |scene: &str, out: &str, threads: usize, extra: &[&str]| {
        render_in(d, scene, out, threads, extra)
    };
    let (v, a) = render("lod.toml", "lod1.exr", 1, &[]);
    let (_, b) = render("lod.toml", "lod2.exr", 2, &[]);
    let (w, _) = render("off.toml", "off.exr", 2, &[]);
    assert!(a == b, "thread count changes the image");
    assert_eq!(v["shells"].as_u64(), Some(578));
    assert!(v["lod_shells"].as_u64().unwrap() > 100, "{v}");
    assert_eq!(w["lod_shells"].as_u64(), Some(0));
    let read = |f: &str| vtex::render::image::read(&d.join(f)).expect("reads").pixels;
    let (m, u) = (read("lod1.exr"), read("off.exr"));
    let sq: f64 = m
        .iter()
        .zip(&u)
        .flat_map(|(p, q)| (0..3).map(move |c| ((p[c] - q[c]) as f64).powi(2)))
        .sum();
    let rmse = (sq / (3 * m.len()) as f64).sqrt();
    assert!(
        rmse > 0.0 && rmse < 0.01,
        "with and without the tree: RMSE {rmse}"
    );
    let (_, r1) = render("lod.toml", "r1.exr", 2, &["--reference", "--spp", "2"]);
    let (_, r2) = render("off.toml", "r2.exr", 2, &["--reference", "--spp", "2"]);
    assert!(r1 == r2, "the reference depends on shell_lod");
    assert_key_refused(d, "bad.toml", "shell_lod");
}

#[test]
fn render_reports_the_contract_keys_and_is_thread_independent() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let s = scene(d, "");
    let s = s.to_str().unwrap();
    let v = json(&vtex_in(
        d,
        &["render", s, "-o", "a.exr", "--json"],
        Some(1),
    ));
    for key in [
        "width",
        "height",
        "spp",
        "seconds",
        "primary_rays",
        "shadow_rays",
        "voxel_steps",
        "shadow_steps",
        "shading_points",
        "shells",
        "merged_shells",
        "lod_shells",
    ] {
        assert!(v.get(key).is_some(), "missing {key}");
    }
    // Shadow steps are part of all steps; a lit, shadowed texel has shading points.
    assert!(v["shadow_steps"].as_u64() <= v["voxel_steps"].as_u64());
    assert!(v["shading_points"].as_u64().unwrap() > 0);
    assert_eq!(
        (v["width"].as_u64(), v["height"].as_u64(), v["spp"].as_u64()),
        (Some(40), Some(30), Some(1))
    );
    assert_eq!(v["primary_rays"].as_u64(), Some(1200));
    assert!(
        vtex_in(d, &["render", s, "-o", "b.exr", "-q"], Some(2))
            .status
            .success()
    );
    assert!(std::fs::read(d.join("a.exr")).unwrap() == std::fs::read(d.join("b.exr")).unwrap());
    // Flags override the camera; PNG output; compare of an image with itself is exact.
    let v = json(&vtex(
        d,
        &[
            "render", s, "-o", "c.png", "--width", "20", "--height", "10", "--spp", "4", "--json",
        ],
    ));
    assert_eq!(
        (
            v["width"].as_u64(),
            v["spp"].as_u64(),
            v["primary_rays"].as_u64()
        ),
        (Some(20), Some(4), Some(800))
    );
    let c = json(&vtex(d, &["compare", "a.exr", "b.exr", "--json"]));
    for key in ["rmse", "psnr", "mae", "flip"] {
        assert!(c.get(key).is_some(), "missing {key}");
    }
    assert_eq!(c["rmse"].as_f64(), Some(0.0));
    // The reference render of the same scene runs and differs from the volume, but not wildly.
    assert!(
        vtex(
            d,
            &[
                "render",
                s,
                "-o",
                "r.exr",
                "--reference",
                "--spp",
                "4",
                "-q"
            ]
        )
        .status
        .success()
    );
    let c = json(&vtex(d, &["compare", "a.exr", "r.exr", "--json"]));
    let rmse = c["rmse"].as_f64().unwrap();
    assert!(rmse > 0.0 && rmse < 0.3, "{rmse}");
    // Sizes must match.
    let out = vtex(d, &["compare", "a.exr", "c.png"]);
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn compare_writes_a_signed_difference_map() {
    // A is brighter by 0.1 on the left half, darker by 0.05 on the right: at gain 2 the map
    // is 0.2 red on the left and 0.1 blue on the right (EXR keeps the values exactly).
    use vtex::render::image::{self, Image};
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let (w, h) = (10u32, 6u32);
    let b = Image {
        width: w,
        height: h,
        pixels: (0..w * h)
            .map(|i| [0.3, 0.4 + (i % 7) as f32 * 0.01, 0.5])
            .collect(),
    };
    let mut a = b.clone();
    for (i, p) in a.pixels.iter_mut().enumerate() {
        let delta = if (i as u32 % w) < w / 2 { 0.1 } else { -0.05 };
        p.iter_mut().for_each(|c| *c += delta);
    }
    image::write(&d.join("a.exr"), &a).unwrap();
    image::write(&d.join("b.exr"), &b).unwrap();
    let out = vtex(
        d,
        &[
            "--json",
            "compare",
            "a.exr",
            "b.exr",
            "--diff",
            "d.exr",
            "--diff-scale",
            "2",
        ],
    );
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(json(&out)["diff"], "d.exr");
    let map = image::read(&d.join("d.exr")).unwrap();
    for (i, p) in map.pixels.iter().enumerate() {
        let want = if (i as u32 % w) < w / 2 {
            [0.2, 0.0, 0.0]
        } else {
            [0.0, 0.0, 0.1]
        };
        for k in 0..3 {
            assert!((p[k] - want[k]).abs() < 1e-5, "pixel {i}: {p:?}");
        }
    }
    let bad = vtex(d, &["compare", "a.exr", "b.exr", "--diff", "d.tiff"]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(!d.join("d.tiff").exists());
}

#[test]
fn bad_scenes_are_refused_with_a_place() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let good = scene(d, "");
    let g = good.to_str().unwrap();
    std::fs::write(d.join("syntax.toml"), "[camera\neye = [0, 0, 0]\n").unwrap();
    std::fs::write(d.join("unknown.toml"), "[camera]\neye = [0.0, 0.0, 1.0]\ntarget = [0.0, 0.0, 0.0]\nup = [0.0, 1.0, 0.0]\nzoom = 3\n").unwrap();
    std::fs::write(d.join("missing.toml"), "[camera]\neye = [0.0, 0.0, 1.0]\ntarget = [0.0, 0.0, 0.0]\nup = [0.0, 1.0, 0.0]\n[[texel]]\npatches = \"nope.vpatch\"\n").unwrap();
    std::fs::write(d.join("light.toml"), "[camera]\neye = [0.0, 0.0, 1.0]\ntarget = [0.0, 0.0, 0.0]\nup = [0.0, 1.0, 0.0]\n[[light]]\nkind = \"spot\"\n").unwrap();
    std::fs::write(d.join("skip.toml"), "shadow_skip = -1.0\n[camera]\neye = [0.0, 0.0, 1.0]\ntarget = [0.0, 0.0, 0.0]\nup = [0.0, 1.0, 0.0]\n").unwrap();
    std::fs::write(d.join("lookup.toml"), "lookup = \"cubic\"\n[camera]\neye = [0.0, 0.0, 1.0]\ntarget = [0.0, 0.0, 0.0]\nup = [0.0, 1.0, 0.0]\n").unwrap();
    let cases: &[(&[&str], &str)] = &[
        (&["render", "syntax.toml", "-o", "o.png"], "syntax.toml:"),
        (&["render", "skip.toml", "-o", "o.png"], "shadow_skip -1"),
        (
            &["render", "lookup.toml", "-o", "o.png"],
            "lookup.toml:1: unknown variant `cubic`",
        ),
        (&["render", "unknown.toml", "-o", "o.png"], "zoom"),
        (&["render", "missing.toml", "-o", "o.png"], "nope.vpatch"),
        (&["render", "light.toml", "-o", "o.png"], "spot"),
        (&["render", "absent.toml", "-o", "o.png"], "absent.toml"),
        (
            &["render", g, "-o", "o.tiff"],
            "output must end in .png or .exr (got .tiff)",
        ),
        (&["render", g, "-o", "o.png", "--spp", "0"], "spp"),
    ];
    for (args, needle) in cases {
        let out = vtex(d, args);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", stderr(&out));
        let e = stderr(&out);
        assert!(
            e.starts_with("vtex: error: ") && e.contains(needle),
            "{args:?}: {e}"
        );
    }
    assert!(!d.join("o.png").exists());
}
