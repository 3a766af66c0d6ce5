//! glTF cameras and lights in `vtex render`: checked against the same camera written in TOML,
//! and against the irradiance formulas of KHR_lights_punctual, computed here.

use super::*;
use glam::DVec3;

/// A glTF file (JSON, no buffers) whose scene places `nodes` (JSON objects) with the given
/// cameras and KHR_lights_punctual lights.
fn gltf_file(d: &Path, name: &str, nodes: &[String], cameras: &[&str], lights: &[&str]) {
    let roots: Vec<String> = (0..nodes.len()).map(|i| i.to_string()).collect();
    let json = format!(
        r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[{}]}}],"nodes":[{}],"cameras":[{}],"extensionsUsed":["KHR_lights_punctual"],"extensions":{{"KHR_lights_punctual":{{"lights":[{}]}}}}}}"#,
        roots.join(","),
        nodes.join(","),
        cameras.join(","),
        lights.join(",")
    );
    std::fs::write(d.join(name), json).unwrap();
}

/// A node `matrix` (column-major) placing a camera or light at `eye`, looking along
/// `target - eye` with `up` toward +y of the node (glTF looks down the node's -z).
fn look_at(eye: DVec3, target: DVec3, up: DVec3) -> String {
    let f = (target - eye).normalize();
    let r = f.cross(up).normalize();
    let u = r.cross(f);
    let b = -f;
    let m = [
        r.x, r.y, r.z, 0.0, u.x, u.y, u.z, 0.0, b.x, b.y, b.z, 0.0, eye.x, eye.y, eye.z, 1.0,
    ];
    let m: Vec<String> = m.iter().map(|x| format!("{x:.17e}")).collect();
    format!("[{}]", m.join(","))
}

#[test]
fn a_gltf_camera_renders_as_the_same_camera_written_in_toml() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let (eye, target, up) = (
        DVec3::new(0.5, -0.9, 0.8),
        DVec3::new(0.5, 0.5, 0.0),
        DVec3::Z,
    );
    let fov = 35.0f64;
    gltf_file(
        d,
        "cam.gltf",
        &[
            r#"{"name":"decoy","camera":1,"translation":[9,9,9]}"#.to_string(),
            format!(
                r#"{{"name":"shot","camera":0,"matrix":{}}}"#,
                look_at(eye, target, up)
            ),
        ],
        &[
            &format!(
                r#"{{"name":"main","type":"perspective","perspective":{{"yfov":{},"aspectRatio":2.0,"znear":0.01}}}}"#,
                fov.to_radians()
            ),
            r#"{"type":"orthographic","orthographic":{"xmag":1,"ymag":1,"znear":0,"zfar":10}}"#,
        ],
        &[],
    );
    let rest = format!(
        "width = 64\nheight = 48\n[[light]]\nkind = \"directional\"\ndirection = [-0.3, 0.5, -1.0]\nintensity = 2.0\n{}",
        on_plane(
            "lawn.obj",
            "cyclic = true\nbounds = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]\nheight = 0.2\ntiles = [3.0, 3.0]\n"
        )
    );
    let toml_camera = format!(
        "[camera]\neye = [{}, {}, {}]\ntarget = [{}, {}, {}]\nfov = {fov}\n{rest}",
        eye.x, eye.y, eye.z, target.x, target.y, target.z
    );
    let (want, _) = render_exr(d, &toml_camera, "toml.exr");
    for pick in ["name = \"main\"", "name = \"shot\"", "index = 0"] {
        let (got, err) = render_exr(
            d,
            &format!("[camera]\ngltf = \"cam.gltf\"\n{pick}\n{rest}"),
            "gltf.exr",
        );
        let e = vtex::render::image::compare(&got, &want)
            .expect("same size")
            .rmse;
        assert!(e < 1e-4, "{pick}: RMSE {e}");
        // The file's aspect ratio (2) loses to the image's 64 x 48, with a warning.
        assert!(
            err.contains("aspect ratio 2.0000 differs from the image's 64 x 48"),
            "{pick}: {err}"
        );
    }
    // Refusals: a camera the file lacks, keys that a glTF camera takes from the file.
    let scene = format!("[camera]\ngltf = \"cam.gltf\"\nname = \"nope\"\n{rest}");
    render_refused(d, &scene, "s.toml:1: camera: ");
    render_refused(d, &scene, "places no camera named \"nope\"");
    let scene = format!("[camera]\ngltf = \"cam.gltf\"\nfov = 20.0\n{rest}");
    render_refused(d, &scene, "`fov` with `gltf`");
}

/// An opaque white unit square at z = 0 (two triangles), seen straight down by an
/// orthographic glTF camera whose view is exactly the square: pixel (i, j) sees the point at
/// its centre, so each pixel's radiance is the light's irradiance formula there.
fn lit_square(d: &Path, light: &str) -> (Vec<[f32; 3]>, u32) {
    std::fs::write(
        d.join("square.obj"),
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n",
    )
    .unwrap();
    gltf_file(
        d,
        "lit.gltf",
        &[
            format!(
                r#"{{"camera":0,"matrix":{}}}"#,
                look_at(
                    DVec3::new(0.5, 0.5, 5.0),
                    DVec3::new(0.5, 0.5, 0.0),
                    DVec3::Y
                )
            ),
            light.to_string(),
        ],
        &[
            r#"{"type":"orthographic","orthographic":{"xmag":0.5,"ymag":0.5,"znear":0.01,"zfar":100}}"#,
        ],
        &[
            r#"{"type":"point","intensity":0.8,"color":[1,0.5,0.25]}"#,
            r#"{"type":"spot","intensity":3,"spot":{"innerConeAngle":0.2,"outerConeAngle":0.6}}"#,
            r#"{"type":"point","intensity":2,"range":0.6}"#,
            r#"{"type":"directional","intensity":1.5}"#,
        ],
    );
    let (img, _) = render_exr(
        d,
        "[camera]\ngltf = \"lit.gltf\"\nwidth = 40\nheight = 40\n[[light]]\ngltf = \"lit.gltf\"\n[[mesh]]\npath = \"square.obj\"\ncolor = [1.0, 1.0, 1.0]\n",
        "lit.exr",
    );
    (img.pixels, img.width)
}

/// Every pixel of a lit square against `want(x)` (the RGB irradiance at the surface point x).
/// The renderer shades 1e-6 scene sizes above the surface (its ray offset): that moves a light
/// half a unit away by a few 1e-6 of its irradiance, and a spot's steep cone edge by up to
/// about 2e-5 absolute, hence 2e-5 relative plus 5e-5.
fn check_lit(pixels: &[[f32; 3]], width: u32, want: impl Fn(DVec3) -> DVec3) -> usize {
    let mut lit = 0;
    for (i, p) in pixels.iter().enumerate() {
        let (px, py) = ((i as u32 % width) as f64, (i as u32 / width) as f64);
        // Image row 0 is the top: +y of the camera, which looks down with +y up.
        let x = DVec3::new(
            (px + 0.5) / width as f64,
            1.0 - (py + 0.5) / width as f64,
            0.0,
        );
        let w = want(x);
        for k in 0..3 {
            let got = p[k] as f64;
            assert!(
                (got - w[k]).abs() <= 2e-5 * w[k] + 5e-5,
                "pixel {px},{py} channel {k}: {got} vs {}",
                w[k]
            );
        }
        lit += (w.x > 1e-3) as usize;
    }
    lit
}

#[test]
fn gltf_point_spot_ranged_and_directional_lights_follow_their_formulas() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let light_node = |light: usize, pos: [f64; 3], along: DVec3| {
        let eye = DVec3::from_array(pos);
        let up = if along.cross(DVec3::Y).length() > 1e-6 {
            DVec3::Y
        } else {
            DVec3::X
        };
        format!(
            r#"{{"extensions":{{"KHR_lights_punctual":{{"light":{light}}}}},"matrix":{}}}"#,
            look_at(eye, eye + along, up)
        )
    };
    // A point light, I cos(theta) / d^2 in its colour.
    let p = DVec3::new(0.3, 0.6, 0.5);
    let (px, w) = lit_square(d, &light_node(0, p.to_array(), DVec3::NEG_Z));
    let lit = check_lit(&px, w, |x| {
        let v = p - x;
        let d2 = v.length_squared();
        DVec3::new(1.0, 0.5, 0.25) * (0.8 * (v.z / d2.sqrt()) / d2)
    });
    assert_eq!(lit, (w * w) as usize, "a point light reaches every pixel");
    // A spot pointing down and aside: the specification's smooth cone falloff.
    let axis = DVec3::new(0.3, -0.2, -1.0).normalize();
    let s = DVec3::new(0.5, 0.5, 0.7);
    let (px, w) = lit_square(d, &light_node(1, s.to_array(), axis));
    let (ci, co) = (0.2f64.cos(), 0.6f64.cos());
    let scale = 1.0 / (ci - co);
    let lit = check_lit(&px, w, |x| {
        let v = s - x;
        let dist = v.length();
        let cone = ((-v / dist).dot(axis) * scale - co * scale).clamp(0.0, 1.0);
        DVec3::splat(3.0 * cone * cone * (v.z / dist) / (dist * dist))
    });
    assert!(
        lit > 100 && lit < (w * w) as usize - 100,
        "the cone's edge crosses the square: {lit} lit"
    );
    // A point light with a range: windowed to nothing past it.
    let r = DVec3::new(0.5, 0.5, 0.3);
    let (px, w) = lit_square(d, &light_node(2, r.to_array(), DVec3::NEG_Z));
    let lit = check_lit(&px, w, |x| {
        let v = r - x;
        let dist = v.length();
        let window = (1.0 - (dist / 0.6).powi(4)).clamp(0.0, 1.0);
        DVec3::splat(2.0 * window * (v.z / dist) / (dist * dist))
    });
    assert!(
        lit < (w * w) as usize - 100,
        "the range ends inside the square"
    );
    // A directional light shining along its node's -z, tilted: lux times cos(theta).
    let along = DVec3::new(0.4, 0.1, -1.0).normalize();
    let (px, w) = lit_square(d, &light_node(3, [0.0, 0.0, 3.0], along));
    check_lit(&px, w, |_| DVec3::splat(1.5 * -along.z));
}
