//! Texels bound to materials and nodes: `vtex map --material/--node`, `[[texel]] material`,
//! and the rest of the mesh rendered opaque. Checked against the faces written here.

use super::*;

/// A grid square `(i, j)`: x from i to i + 1, y from j to j + 1.
type Square = (u32, u32);

/// A 4 x 4 grid of unit quads at z = 0 (UVs = positions / 4): "Grass" on the squares where
/// `i + j` is even, "Rock" elsewhere; object "left" holds columns 0 and 1, "right" 2 and 3.
/// Returns the squares of each material, as `(i, j)`.
fn grid(d: &Path) -> (Vec<Square>, Vec<Square>) {
    std::fs::write(
        d.join("grid.mtl"),
        "newmtl Grass\nKd 0.1 0.6 0.1\nnewmtl Rock\nKd 0.5 0.4 0.3\n",
    )
    .unwrap();
    let mut obj = String::from("mtllib grid.mtl\n");
    for j in 0..5 {
        for i in 0..5 {
            obj.push_str(&format!(
                "v {i} {j} 0\nvt {} {}\n",
                i as f64 / 4.0,
                j as f64 / 4.0
            ));
        }
    }
    let (mut grass, mut rock) = (Vec::new(), Vec::new());
    for (name, columns) in [("left", 0..2), ("right", 2..4)] {
        obj.push_str(&format!("o {name}\n"));
        for i in columns {
            for j in 0..4u32 {
                let v = |a: u32, b: u32| (b * 5 + a + 1).to_string();
                let m = if (i + j) % 2 == 0 { "Grass" } else { "Rock" };
                obj.push_str(&format!("usemtl {m}\n"));
                let c = [v(i, j), v(i + 1, j), v(i + 1, j + 1), v(i, j + 1)];
                obj.push_str(&format!(
                    "f {}\n",
                    c.iter()
                        .map(|k| format!("{k}/{k}"))
                        .collect::<Vec<_>>()
                        .join(" ")
                ));
                if m == "Grass" {
                    grass.push((i, j));
                } else {
                    rock.push((i, j));
                }
            }
        }
    }
    std::fs::write(d.join("grid.obj"), obj).unwrap();
    (grass, rock)
}

/// The total base area of a patch set's patches (each a planar unit square here: two
/// triangles).
fn patch_area(path: &Path) -> f64 {
    let set = vtex::format::vpatch::decode(path, &std::fs::read(path).unwrap()).expect("reads");
    set.patches
        .patches
        .iter()
        .map(|p| {
            let [a, b, c, e] = p.p;
            0.5 * ((b - a).cross(c - a).length() + (c - a).cross(e - a).length())
        })
        .sum()
}

#[test]
fn map_takes_exactly_the_faces_of_a_material_or_a_node() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let (grass, _) = grid(d);
    bake_lawn(d, "16", &[]);
    let map = |extra: &[&str], out: &str| {
        let mut args = vec![
            "map", "grid.obj", "--texel", "t.vtex", "--height", "0.1", "-o", out, "--json",
        ];
        args.extend_from_slice(extra);
        vtex(d, &args)
    };
    let all = json(&map(&[], "all.vpatch"));
    assert_eq!(all["input_faces"], 16);
    let g = json(&map(&["--material", "Grass"], "grass.vpatch"));
    assert_eq!(g["input_faces"].as_u64(), Some(grass.len() as u64));
    assert_eq!(g["patches"].as_u64(), Some(grass.len() as u64));
    assert!((patch_area(&d.join("grass.vpatch")) - grass.len() as f64).abs() < 1e-9);
    let left = grass.iter().filter(|(i, _)| *i < 2).count();
    let gl = json(&map(
        &["--material", "Grass", "--node", "left"],
        "gl.vpatch",
    ));
    assert_eq!(gl["input_faces"].as_u64(), Some(left as u64));
    assert!((patch_area(&d.join("gl.vpatch")) - left as f64).abs() < 1e-9);
    let right = json(&map(&["--node", "right"], "right.vpatch"));
    assert_eq!(right["input_faces"], 8);
    // A name the mesh does not have: refused with the names it has, nothing written.
    let out = map(&["--material", "Moss"], "moss.vpatch");
    assert_refused(&out, "no material named \"Moss\"");
    assert_refused(&out, "\"Grass\", \"Rock\"");
    assert!(!d.join("moss.vpatch").exists());
    let out = map(&["--node", "middle"], "mid.vpatch");
    assert_refused(&out, "no node or object named \"middle\"");
}

#[test]
fn a_texel_on_one_material_leaves_the_rest_of_the_mesh_opaque() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let (grass, rock) = grid(d);
    bake_lawn(d, "16", &[]);
    // Seen straight down, lit straight down with intensity 1: a Rock square's centre is its Kd
    // exactly (Phong kd 1, cos 1), and no grass shell stands between it and light or eye.
    let head = "[camera]\neye = [2.0, 2.0, 10.0]\ntarget = [2.0, 2.0, 0.0]\nup = [0.0, 1.0, 0.0]\nfov = 22.619864948040426\nwidth = 64\nheight = 64\n[[light]]\nkind = \"directional\"\ndirection = [0.0, 0.0, -1.0]\n";
    let texel = "[[texel]]\nmesh = \"grid.obj\"\ntexel = \"t.vtex\"\nheight = 0.1\ntiles = [4.0, 4.0]\nmaterial = \"Grass\"\nbase = false\n";
    let (img, _) = render_exr(d, &format!("{head}{texel}"), "auto.exr");
    // Pixel 16 i + 8 looks at x = i + 0.53 (and rows from the top at y = 4 - j - 0.53).
    let at = |(i, j): (u32, u32)| img.pixels[((16 * (3 - j) + 8) * 64 + 16 * i + 8) as usize];
    for &sq in &rock {
        let p = at(sq);
        for (k, want) in [0.5, 0.4, 0.3].into_iter().enumerate() {
            assert!((p[k] - want).abs() < 1e-5, "rock square {sq:?}: {p:?}");
        }
    }
    for &sq in &grass {
        let p = at(sq);
        let off = (p[0] - 0.5).abs() + (p[1] - 0.4).abs() + (p[2] - 0.3).abs();
        assert!(
            off > 0.05,
            "grass square {sq:?} shows the rock's colour: {p:?}"
        );
    }
    // The same as the rest named by hand under [[mesh]].
    let named = format!("{head}[[mesh]]\npath = \"grid.obj\"\nmaterial = \"Rock\"\n{texel}");
    let (named, _) = render_exr(d, &named, "named.exr");
    let worst = img
        .pixels
        .iter()
        .zip(&named.pixels)
        .flat_map(|(a, b)| (0..3).map(move |k| (a[k] - b[k]).abs()))
        .fold(0f32, f32::max);
    assert!(worst < 1e-5, "auto rest vs named rest: {worst}");
    // A material the mesh lacks is refused at the table's line.
    let moss = format!("{head}{}", texel.replace("Grass", "Moss"));
    render_refused(d, &moss, "s.toml:11: texel 0: no material named \"Moss\"");
    // A tint needs one material under the texel: the whole grid has two.
    let whole = texel.replace("material = \"Grass\"\n", "tint = \"base\"\n");
    render_refused(
        d,
        &format!("{head}{whole}"),
        "they use 2 (\"Grass\", \"Rock\"): pick one with `material`",
    );
}
