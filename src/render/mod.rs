//! `vtex render`: the compact cone tracer for texel scenes (paper §2.1, §3, §3.2).

pub mod bvh;
pub mod camera;
pub mod cost;
pub mod image;
pub mod medium;
pub mod scene;
pub mod settings;
pub mod shading;
pub mod shadow_table;
pub mod shell_tree;
pub mod texture;
pub mod trace;

#[cfg(test)]
mod tests {
    use crate::ellipsoid::Ellipsoid;
    use crate::filter::{BuildOptions, build};
    use crate::render::image::Image;
    use crate::render::trace::{Mode, RenderOptions, render};
    use crate::texel::leaves::{DensityMode, Leaf, Leaves, morton_encode};
    use crate::texel::{Phong, Texel};
    use glam::{DMat3, DVec3};
    use std::path::Path;

    /// A texel of `n^3` identical leaves (or none).
    fn uniform_texel(
        n: u32,
        rho: f32,
        ellipsoid: Ellipsoid,
        albedo: [f32; 3],
        empty: bool,
    ) -> Texel {
        let mut leaves = Vec::new();
        if !empty {
            for z in 0..n {
                for y in 0..n {
                    for x in 0..n {
                        leaves.push(Leaf {
                            key: morton_encode(x, y, z),
                            rho,
                            area: 0.0,
                            albedo,
                            ellipsoid: ellipsoid.to_stored(),
                        });
                    }
                }
            }
            leaves.sort_by_key(|l| l.key);
        }
        let l = Leaves {
            resolution: n,
            bounds: (DVec3::ZERO, DVec3::ONE),
            cyclic: true,
            solid: false,
            alpha_cut: false,
            density: DensityMode::Area,
            leaves,
            source: Vec::new(),
        };
        Texel {
            octree: build(&l, &BuildOptions::default()).expect("builds"),
            phong: Phong::default(),
        }
    }

    fn write_texel(dir: &Path, name: &str, t: &Texel) {
        std::fs::write(
            dir.join(name),
            crate::format::vtex::encode(t).expect("encodes"),
        )
        .expect("writes");
    }

    fn plane(dir: &Path) {
        std::fs::write(
            dir.join("plane.obj"),
            "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n",
        )
        .expect("writes");
    }

    fn render_scene(dir: &Path, text: &str, threads: usize) -> Image {
        render_scene_in(dir, text, threads, Mode::Volume)
    }

    fn render_scene_in(dir: &Path, text: &str, threads: usize, mode: Mode) -> Image {
        let path = dir.join("scene.toml");
        std::fs::write(&path, text).expect("writes");
        let scene = crate::load::load(&path).expect("scene loads");
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool");
        let options = RenderOptions {
            width: None,
            height: None,
            spp: None,
            mode,
            rows: None,
            offset: (0.0, 0.0),
        };
        pool.install(|| render(&scene, &options, &crate::progress::Silent))
            .expect("renders")
            .0
    }

    const CAMERA: &str = "[camera]\neye = [0.5, -0.4, 1.2]\ntarget = [0.5, 0.5, 0.0]\nfov = 30.0\nwidth = 48\nheight = 40\n";

    #[test]
    fn an_empty_texel_renders_like_no_texel() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        plane(d);
        write_texel(
            d,
            "empty.vtex",
            &uniform_texel(8, 1.0, Ellipsoid::sphere(), [0.5; 3], true),
        );
        std::fs::write(
            d.join("ground.obj"),
            "v -2 -2 -0.01\nv 3 -2 -0.01\nv 3 3 -0.01\nv -2 3 -0.01\nf 1 2 3 4\n",
        )
        .expect("writes");
        let common = format!(
            "background = [0.3, 0.4, 0.5]\nambient = [0.1, 0.1, 0.1]\n{CAMERA}\n[[light]]\nkind = \"directional\"\ndirection = [-0.3, 0.5, -1.0]\nintensity = 2.0\n[[mesh]]\npath = \"ground.obj\"\ncolor = [0.6, 0.5, 0.4]\n"
        );
        let without = render_scene(d, &common, 2);
        let with = render_scene(
            d,
            &format!(
                "{common}\n[[texel]]\nmesh = \"plane.obj\"\ntexel = \"empty.vtex\"\nheight = 0.3\nbase = false\n"
            ),
            2,
        );
        assert_eq!(with, without);
    }

    #[test]
    fn uniform_texel_on_a_flat_patch_follows_beer_lambert() {
        // Black, isotropic (sphere) medium of density rho over a white background: each pixel is
        // exp(-tau rho L_t), with L_t the path length in texture space (x, y, z / h).
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        plane(d);
        let (rho, tau, h) = (1.7f32, 0.8, 0.25);
        write_texel(
            d,
            "u.vtex",
            &uniform_texel(4, rho, Ellipsoid::sphere(), [0.0; 3], false),
        );
        let text = format!(
            "background = [1.0, 1.0, 1.0]\ntau = {tau}\n{CAMERA}\n[[texel]]\nmesh = \"plane.obj\"\ntexel = \"u.vtex\"\nheight = {h}\nbase = false\n"
        );
        let img = render_scene(d, &text, 2);
        let cam = crate::load::load(&d.join("scene.toml"))
            .expect("loads")
            .camera;
        let mut checked = 0;
        for y in 0..img.height {
            for x in 0..img.width {
                let (eye, dir) = cam.ray(x as f64 + 0.5, y as f64 + 0.5);
                // Slab intersection with [0,1] x [0,1] x [0,h].
                let (lo, hi) = (DVec3::ZERO, DVec3::new(1.0, 1.0, h));
                let t0 = (lo - eye) / dir;
                let t1 = (hi - eye) / dir;
                let (tin, tout) = (t0.min(t1).max_element(), t0.max(t1).min_element());
                if tout <= tin {
                    continue;
                }
                let (pin, pout) = (eye + dir * tin, eye + dir * tout);
                // Keep rays that enter through the top and leave through the bottom, away from sides.
                let inner = |p: DVec3| p.x > 0.03 && p.x < 0.97 && p.y > 0.03 && p.y < 0.97;
                if !(inner(pin) && inner(pout)) {
                    continue;
                }
                let delta = pout - pin;
                let lt = DVec3::new(delta.x, delta.y, delta.z / h).length();
                let want = (-(tau * rho as f64 * lt)).exp();
                let got = img.pixels[(y * img.width + x) as usize][0] as f64;
                assert!(
                    (got - want).abs() <= 0.01 * want,
                    "pixel {x},{y}: {got} vs {want}"
                );
                checked += 1;
            }
        }
        assert!(checked > 200, "{checked} pixels checked");
    }

    #[test]
    fn flat_ellipsoid_texel_lit_head_on_matches_a_lambertian_plane() {
        // Dense discs facing +z, lit and seen from straight above: the brightness of a diffuse
        // plane of the same albedo (kd = 1), within a few percent.
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        plane(d);
        let disc =
            Ellipsoid::from_axis_areas(DMat3::IDENTITY, DVec3::new(0.001, 0.001, 1.0)).normalised();
        let albedo = [0.6, 0.5, 0.4];
        write_texel(
            d,
            "discs.vtex",
            &uniform_texel(8, 200.0, disc, albedo, false),
        );
        let camera = "[camera]\neye = [0.5, 0.5, 3.0]\ntarget = [0.5, 0.5, 0.0]\nup = [0.0, 1.0, 0.0]\nfov = 10.0\nwidth = 16\nheight = 16\n";
        let light =
            "[[light]]\nkind = \"directional\"\ndirection = [0.0, 0.0, -1.0]\nintensity = 1.5\n";
        let texel = render_scene(
            d,
            &format!(
                "{camera}{light}[[texel]]\nmesh = \"plane.obj\"\ntexel = \"discs.vtex\"\nheight = 0.2\nbase = false\n"
            ),
            2,
        );
        let lambert = render_scene(
            d,
            &format!("{camera}{light}[[mesh]]\npath = \"plane.obj\"\ncolor = [0.6, 0.5, 0.4]\n"),
            2,
        );
        for (a, b) in texel.pixels.iter().zip(&lambert.pixels) {
            for k in 0..3 {
                assert!((a[k] - b[k]).abs() <= 0.03 * b[k], "{a:?} vs {b:?}");
            }
        }
        assert!(
            (lambert.pixels[0][0] - 0.9).abs() < 1e-4,
            "the plane is 0.6 x 1.5"
        );
    }

    #[test]
    fn reference_surfaces_do_not_shadow_themselves() {
        // One horizontal square in the texel, mapped onto a twisted (non-planar) patch whose
        // slope (at most 0.4) is far under the light's (2): nothing lies between any point of
        // it and the light, so every pixel that sees it is lit (brighter than ambient alone).
        // A shadow ray that started from the hit point's inverse-mapped coordinates (off by
        // the Newton tolerance) used to find the square again on 331 of 753 pixels.
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        std::fs::write(
            d.join("square.obj"),
            "v 0 0 0.5\nv 1 0 0.5\nv 1 1 0.5\nv 0 1 0.5\nf 1 2 3 4\n",
        )
        .expect("writes");
        std::fs::write(
            d.join("twist.obj"),
            "v 0 0 0\nv 2 0 0\nv 2 1 0.4\nv 0 1 0\nf 1 2 3 4\n",
        )
        .expect("writes");
        let text = format!(
            "background = [0.0, 0.0, 1.0]\nambient = [0.1, 0.1, 0.1]\n[camera]\neye = [1.0, -0.6, 0.9]\ntarget = [1.0, 0.5, 0.0]\nfov = 50.0\nwidth = 40\nheight = 30\n[[light]]\nkind = \"directional\"\ndirection = [-0.3, 0.4, -1.0]\nintensity = 2.0\n[[texel]]\nmesh = \"{}\"\nsample = \"{}\"\nresolution = 8\ncyclic = true\nbounds = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]\nheight = 0.1\ntiles = [4.0, 2.0]\nbase = false\n",
            d.join("twist.obj").display(),
            d.join("square.obj").display()
        );
        let img = render_scene_in(d, &text, 2, Mode::Reference);
        let mut seen = 0;
        let mut dark = 0;
        for p in &img.pixels {
            if p[2] == 1.0 && p[0] == 0.0 {
                continue; // background
            }
            seen += 1;
            // Ambient alone is 0.1 x albedo (0.8 by default); lit is far above it.
            if p[0] <= 0.3 {
                dark += 1;
            }
        }
        assert!(dark == 0, "{dark} of {seen} shadowed");
        assert!(seen > 600, "{seen} pixels see the square");
    }

    #[test]
    fn renders_are_identical_at_one_and_two_threads() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures");
        let text = format!(
            "background = [0.5, 0.6, 0.8]\nambient = [0.1, 0.1, 0.1]\nspp = 2\n{CAMERA}\n[[light]]\nkind = \"point\"\nposition = [0.2, -0.5, 2.0]\nintensity = 4.0\n[[texel]]\nmesh = \"{}\"\nsample = \"{}\"\nresolution = 16\ncyclic = true\nbounds = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]\nheight = 0.2\ntiles = [2.0, 2.0]\n",
            root.join("bases/plane.obj").display(),
            root.join("samples/lawn.obj").display()
        );
        assert_eq!(render_scene(d, &text, 1), render_scene(d, &text, 2));
    }
}
