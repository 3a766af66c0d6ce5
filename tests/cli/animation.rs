//! Animated bases (issue 31): posed glTF meshes against the formulas, evaluated here from the
//! files' own bytes by a reader of this test's (JSON, base64 and GLB chunks, accessors), never
//! through vtex's importer.
use super::*;
use glam::{DMat4, DQuat, DVec3};
use vtex::mesh::animation::{ClipRef, PastEnd, Pose};

/// A glTF file as this test reads it: its JSON and its buffers.
struct File {
    json: Value,
    buffers: Vec<Vec<u8>>,
}

fn base64(s: &str) -> Vec<u8> {
    let digit = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        b'/' => 63,
        _ => panic!("not base64: {c}"),
    };
    let bytes: Vec<u8> = s.bytes().filter(|&c| c != b'=').map(digit).collect();
    let mut out = Vec::new();
    for chunk in bytes.chunks(4) {
        let mut n = 0u32;
        for (i, &d) in chunk.iter().enumerate() {
            n |= u32::from(d) << (18 - 6 * i);
        }
        for i in 0..chunk.len().saturating_sub(1) {
            out.push((n >> (16 - 8 * i)) as u8);
        }
    }
    out
}

fn read_gltf(name: &str) -> File {
    let path = asset(name);
    let bytes = std::fs::read(&path).unwrap_or_else(|e| {
        panic!(
            "{}: {e} (the shared assets are ../shared/assets)",
            path.display()
        )
    });
    if bytes.starts_with(b"glTF") {
        let u32_at = |i: usize| u32::from_le_bytes(bytes[i..i + 4].try_into().unwrap()) as usize;
        let json_len = u32_at(12);
        let json: Value = serde_json::from_slice(&bytes[20..20 + json_len]).expect("json");
        let bin = 20 + json_len;
        let bin_len = u32_at(bin);
        File {
            json,
            buffers: vec![bytes[bin + 8..bin + 8 + bin_len].to_vec()],
        }
    } else {
        let json: Value = serde_json::from_slice(&bytes).expect("json");
        let buffers = json["buffers"]
            .as_array()
            .unwrap()
            .iter()
            .map(|b| {
                let uri = b["uri"].as_str().unwrap();
                base64(&uri[uri.find(',').unwrap() + 1..])
            })
            .collect();
        File { json, buffers }
    }
}

impl File {
    /// Accessor `i`'s elements as f64 components (FLOAT and UNSIGNED_SHORT, as these files use).
    fn accessor(&self, i: usize) -> Vec<Vec<f64>> {
        let a = &self.json["accessors"][i];
        let view = &self.json["bufferViews"][a["bufferView"].as_u64().unwrap() as usize];
        let buffer = &self.buffers[view["buffer"].as_u64().unwrap() as usize];
        let comps = match a["type"].as_str().unwrap() {
            "SCALAR" => 1,
            "VEC2" => 2,
            "VEC3" => 3,
            "VEC4" => 4,
            "MAT4" => 16,
            t => panic!("type {t}"),
        };
        let (size, float) = match a["componentType"].as_u64().unwrap() {
            5126 => (4, true),
            5123 => (2, false),
            t => panic!("component type {t}"),
        };
        let stride = view["byteStride"]
            .as_u64()
            .map_or(comps * size, |s| s as usize);
        let start = view["byteOffset"].as_u64().unwrap_or(0) as usize
            + a["byteOffset"].as_u64().unwrap_or(0) as usize;
        (0..a["count"].as_u64().unwrap() as usize)
            .map(|e| {
                (0..comps)
                    .map(|c| {
                        let at = start + e * stride + c * size;
                        let b = &buffer[at..at + size];
                        if float {
                            f64::from(f32::from_le_bytes(b.try_into().unwrap()))
                        } else {
                            f64::from(u16::from_le_bytes(b.try_into().unwrap()))
                        }
                    })
                    .collect()
            })
            .collect()
    }

    /// A node's own matrix: `matrix`, or `T * R * S` from its values (glTF 2.0 section 3.5.3).
    fn local(&self, node: usize, trs: Option<(DVec3, DQuat, DVec3)>) -> DMat4 {
        let n = &self.json["nodes"][node];
        let v = |key: &str, default: &[f64]| -> Vec<f64> {
            n[key].as_array().map_or(default.to_vec(), |a| {
                a.iter().map(|x| x.as_f64().unwrap()).collect()
            })
        };
        if let Some((t, r, s)) = trs {
            return DMat4::from_translation(t) * DMat4::from_quat(r) * DMat4::from_scale(s);
        }
        if n.get("matrix").is_some() {
            return DMat4::from_cols_slice(&v("matrix", &[]));
        }
        let (t, r, s) = (
            v("translation", &[0.0; 3]),
            v("rotation", &[0.0, 0.0, 0.0, 1.0]),
            v("scale", &[1.0; 3]),
        );
        DMat4::from_translation(DVec3::from_slice(&t))
            * DMat4::from_quat(DQuat::from_xyzw(r[0], r[1], r[2], r[3]))
            * DMat4::from_scale(DVec3::from_slice(&s))
    }

    /// Every node's parent.
    fn parents(&self) -> Vec<Option<usize>> {
        let nodes = self.json["nodes"].as_array().unwrap();
        let mut parent = vec![None; nodes.len()];
        for (i, n) in nodes.iter().enumerate() {
            for c in n["children"].as_array().into_iter().flatten() {
                parent[c.as_u64().unwrap() as usize] = Some(i);
            }
        }
        parent
    }

    /// Node `i`'s world matrix with the locals given.
    fn world(&self, i: usize, locals: &[DMat4]) -> DMat4 {
        let parents = self.parents();
        let (mut m, mut at) = (locals[i], parents[i]);
        while let Some(p) = at {
            m = locals[p] * m;
            at = parents[p];
        }
        m
    }
}

/// Linear interpolation of keyed values at `t` (the first or last value outside the keys);
/// rotations by slerp along the shorter arc, written out: `sin((1-u) a) / sin a q0 +
/// sin(u a) / sin a q1`.
fn keyed(times: &[Vec<f64>], values: &[Vec<f64>], t: f64, rotation: bool) -> Vec<f64> {
    let n = times.len();
    if t <= times[0][0] {
        return values[0].clone();
    }
    if t >= times[n - 1][0] {
        return values[n - 1].clone();
    }
    let k = (0..n - 1).find(|&k| times[k + 1][0] > t).unwrap();
    let u = (t - times[k][0]) / (times[k + 1][0] - times[k][0]);
    let (a, b) = (values[k].clone(), values[k + 1].clone());
    if !rotation {
        return a.iter().zip(&b).map(|(x, y)| x + (y - x) * u).collect();
    }
    // Unit quaternions, as glTF requires rotations to be: this file's keys are off unit by up
    // to 2e-4 (0.383, 0.924), so they are normalised before the arc is measured.
    let unit = |q: &[f64]| -> Vec<f64> {
        let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
        q.iter().map(|x| x / norm).collect()
    };
    let (a, mut b) = (unit(&a), unit(&b));
    let mut dot: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
    if dot < 0.0 {
        b.iter_mut().for_each(|x| *x = -*x);
        dot = -dot;
    }
    let angle = dot.min(1.0).acos();
    let (wa, wb) = if angle < 1e-9 {
        (1.0 - u, u)
    } else {
        (
            ((1.0 - u) * angle).sin() / angle.sin(),
            (u * angle).sin() / angle.sin(),
        )
    };
    a.iter().zip(&b).map(|(x, y)| wa * x + wb * y).collect()
}

fn posed(name: &str, clip: Option<usize>, time: f64, looping: bool) -> vtex::mesh::Mesh {
    vtex::mesh::load_posed(
        &asset(name),
        &Pose {
            clip: clip.map(ClipRef::Index),
            time,
            past_end: if looping {
                PastEnd::Wrap
            } else {
                PastEnd::Refuse
            },
        },
    )
    .expect("poses")
}

/// The skinning formula, `v' = sum_i w_i (world(joint_i) * inverse_bind_i) v` (glTF 2.0
/// section 3.7.3: the skinned node's own transform is ignored), over node `mesh_node`'s first
/// primitive with the nodes' local matrices `locals`.
fn skin_formula(f: &File, mesh_node: usize, locals: &[DMat4]) -> Vec<DVec3> {
    let node = &f.json["nodes"][mesh_node];
    let prim = &f.json["meshes"][node["mesh"].as_u64().unwrap() as usize]["primitives"][0];
    let skin = &f.json["skins"][node["skin"].as_u64().unwrap() as usize];
    let at = |key: &str| prim["attributes"][key].as_u64().unwrap() as usize;
    let (positions, joints, weights) = (
        f.accessor(at("POSITION")),
        f.accessor(at("JOINTS_0")),
        f.accessor(at("WEIGHTS_0")),
    );
    let inverse = f.accessor(skin["inverseBindMatrices"].as_u64().unwrap() as usize);
    let joint_m: Vec<DMat4> = skin["joints"]
        .as_array()
        .unwrap()
        .iter()
        .zip(&inverse)
        .map(|(j, m)| f.world(j.as_u64().unwrap() as usize, locals) * DMat4::from_cols_slice(m))
        .collect();
    positions
        .iter()
        .enumerate()
        .map(|(v, p)| {
            let p = DVec3::from_slice(p);
            let total: f64 = weights[v].iter().sum();
            (0..4)
                .map(|c| weights[v][c] / total * joint_m[joints[v][c] as usize].transform_point3(p))
                .sum()
        })
        .collect()
}

fn locals_of(f: &File) -> Vec<DMat4> {
    (0..f.json["nodes"].as_array().unwrap().len())
        .map(|i| f.local(i, None))
        .collect()
}

/// Every vertex of `mesh` within `tol` of `want`.
fn assert_near(mesh: &vtex::mesh::Mesh, want: &[DVec3], tol: f64, what: &str) {
    assert_eq!(mesh.positions.len(), want.len(), "{what}");
    for (v, (got, want)) in mesh.positions.iter().zip(want).enumerate() {
        let got = got.as_dvec3();
        assert!(
            (got - *want).length() < tol,
            "{what}: vertex {v} at {got} but the formula gives {want}"
        );
    }
}

/// SimpleSkin's joint rotated by its clip (slerped here between the file's keys): the
/// importer's vertices are the skinning formula's. f32 storage of coordinates up to 2: 1e-6 is
/// a few units in the last place.
#[test]
fn simple_skin_posed_vertices_equal_the_skinning_formula() {
    let f = read_gltf("SimpleSkin.gltf");
    let channel = &f.json["animations"][0]["samplers"][0];
    let (times, rotations) = (
        f.accessor(channel["input"].as_u64().unwrap() as usize),
        f.accessor(channel["output"].as_u64().unwrap() as usize),
    );
    let end = times.last().unwrap()[0];
    let bind = skin_formula(&f, 0, &locals_of(&f));
    for (time, looping) in [
        (0.0, false),
        (1.0, false),
        (0.7, false),
        (2.3, false),
        (end, false),
        (end + 1.25, true),
    ] {
        let t = if time > end { time - end } else { time };
        let r = keyed(&times, &rotations, t, true);
        let mut locals = locals_of(&f);
        let n2 = &f.json["nodes"][2]["translation"];
        let translation = DVec3::new(
            n2[0].as_f64().unwrap(),
            n2[1].as_f64().unwrap(),
            n2[2].as_f64().unwrap(),
        );
        locals[2] = f.local(
            2,
            Some((
                translation,
                DQuat::from_xyzw(r[0], r[1], r[2], r[3]),
                DVec3::ONE,
            )),
        );
        let want = skin_formula(&f, 0, &locals);
        let mesh = posed("SimpleSkin.gltf", Some(0), time, looping);
        assert_near(&mesh, &want, 1e-6, &format!("t {time}"));
        if time == 2.3 {
            // The joint is really bent there: the top vertices moved off the bind pose.
            assert!((want[9] - bind[9]).length() > 0.1);
        }
    }
}

/// RiggedSimple: with no animation applied, the static import is the file's vertices under
/// their node transforms; the rest pose is the skinning formula at the nodes' own transforms;
/// and its clip bends it. (The two differ here: this file's inverse binds leave out the
/// Armature node's quarter turn about the cylinder's axis, which the skin therefore does not
/// get; glTF says the skin's joints, not the mesh node, place a skinned mesh.)
#[test]
fn rigged_simple_unposed_is_its_node_transforms_and_posed_is_the_skin_formula() {
    let f = read_gltf("RiggedSimple.glb");
    let locals = locals_of(&f);
    let raw = f.accessor(3);
    let under_nodes: Vec<DVec3> = raw
        .iter()
        .map(|p| f.world(2, &locals).transform_point3(DVec3::from_slice(p)))
        .collect();
    let plain = vtex::mesh::load(&asset("RiggedSimple.glb")).expect("loads");
    assert_near(&plain, &under_nodes, 1e-6, "static import");
    let rest = vtex::mesh::load_posed(&asset("RiggedSimple.glb"), &Pose::rest()).expect("poses");
    assert_near(&rest, &skin_formula(&f, 2, &locals), 1e-6, "rest pose");
    assert_eq!(rest.faces, plain.faces, "posing keeps the topology");
    let bent = posed("RiggedSimple.glb", Some(0), 1.0, false);
    let moved = bent
        .positions
        .iter()
        .zip(&rest.positions)
        .map(|(a, b)| (a.as_dvec3() - b.as_dvec3()).length())
        .fold(0.0, f64::max);
    assert!(moved > 0.1, "the clip bends the cylinder: {moved}");
}

/// Morph targets: `base + sum_k w_k delta_k`, the weights linear between the file's keys,
/// placed by the node's matrix.
#[test]
fn animated_morph_cube_vertices_are_base_plus_weighted_deltas() {
    let f = read_gltf("AnimatedMorphCube.glb");
    let base = f.accessor(2);
    let deltas = [f.accessor(4), f.accessor(7)];
    let (times, weights) = (f.accessor(10), f.accessor(11));
    let world = f.local(0, None);
    // Two weights per key, flattened in the output accessor.
    let per_key: Vec<Vec<f64>> = weights.chunks(2).map(|w| vec![w[0][0], w[1][0]]).collect();
    let end = times.last().unwrap()[0];
    for time in [0.0, 0.37 * end, 0.5 * end, 0.81 * end, end] {
        let w = keyed(&times, &per_key, time, false);
        assert!(w.len() == 2);
        let mesh = posed("AnimatedMorphCube.glb", Some(0), time, false);
        for (v, b) in base.iter().enumerate() {
            let mut p = DVec3::from_slice(b);
            for k in 0..2 {
                p += w[k] * DVec3::from_slice(&deltas[k][v]);
            }
            let want = world.transform_point3(p);
            let got = mesh.positions[v].as_dvec3();
            assert!(
                (got - want).length() < 1e-5,
                "t {time}: vertex {v} at {got}, base + weighted deltas {want}"
            );
        }
    }
    let w = keyed(&times, &per_key, 0.5 * end, false);
    assert!(
        w.iter().any(|&x| x > 0.1),
        "mid-clip the cube is morphed: {w:?}"
    );
}

/// Names, times and files that cannot be posed are refused by `vtex map` with their place.
#[test]
fn bad_poses_are_refused_with_their_place() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let texel = bake_lawn(d, "8", &[]);
    let skin = asset("SimpleSkin.gltf");
    let map = |extra: &[&str]| {
        let mut args = vec![
            "map",
            skin.to_str().unwrap(),
            "--texel",
            texel.to_str().unwrap(),
            "-o",
            "p.vpatch",
            "--height",
            "0.1",
        ];
        args.extend_from_slice(extra);
        vtex(d, &args)
    };
    assert_refused(
        &map(&["--animation", "Walk", "--time", "1"]),
        "animation Walk does not exist; the file has 0 (unnamed)",
    );
    assert_refused(
        &map(&["--animation", "0", "--time", "9"]),
        "past the end of the clip (5.5 s)",
    );
    assert_refused(&map(&["--animation", "0", "--time", "-1"]), "time -1");
    assert!(!d.join("p.vpatch").exists());
    let out = map(&["--animation", "0", "--time", "9", "--loop"]);
    assert!(out.status.success(), "{}", stderr(&out));
    // In a manifest, before any step runs, at the step's line.
    for (keys, needle) in [
        ("animation = \"Walk\"\n", "animation Walk does not exist"),
        ("animation = 0\ntime = 9.0\n", "past the end of the clip"),
        ("time = 1.0\n", "name it with --animation"),
    ] {
        std::fs::write(
            d.join("vtex.toml"),
            format!(
                "[bake.other]\ninput = \"{}\"\noutput = \"o.vtex\"\nresolution = 8\n\n[map.pose]\ninput = \"{}\"\ntexel = \"t.vtex\"\noutput = \"p.vpatch\"\nheight = 0.1\n{keys}",
                fixture("samples/lawn.obj").display(),
                skin.display()
            ),
        )
        .unwrap();
        let out = vtex(d, &["build"]);
        assert_refused(&out, needle);
        assert!(
            stderr(&out).contains("vtex.toml:6: step \"pose\""),
            "{}",
            stderr(&out)
        );
        assert!(
            !d.join("o.vtex").exists(),
            "a step ran before the manifest was refused"
        );
    }
}

/// A GLB of `json` with `bin` as its one buffer (chunks padded to 4 bytes as the format asks).
fn write_glb(path: &Path, json: &Value, bin: &[u8]) {
    let mut j = serde_json::to_vec(json).unwrap();
    while !j.len().is_multiple_of(4) {
        j.push(b' ');
    }
    let mut b = bin.to_vec();
    while !b.len().is_multiple_of(4) {
        b.push(0);
    }
    let mut out = Vec::new();
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&((12 + 8 + j.len() + 8 + b.len()) as u32).to_le_bytes());
    out.extend_from_slice(&(j.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&j);
    out.extend_from_slice(&(b.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&b);
    std::fs::write(path, out).unwrap();
}

/// BoxAnimated at a frame renders byte for byte as the same file with the clip's values at
/// that time written into its nodes (translation and rotation, interpolated here from the
/// file's keys and stored as the f32 a file holds) and its animation removed.
#[test]
fn box_animated_at_a_frame_renders_as_the_static_file_with_its_node_values_written_out() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let f = read_gltf("BoxAnimated.glb");
    // Frame 46 at 24 fps: 1.875 s, half-way through the lid's turn and the box's rise.
    let (frame, time) = (46, 45.0 / 24.0);
    let mut json = f.json.clone();
    for channel in f.json["animations"][0]["channels"].as_array().unwrap() {
        let sampler =
            &f.json["animations"][0]["samplers"][channel["sampler"].as_u64().unwrap() as usize];
        let (times, values) = (
            f.accessor(sampler["input"].as_u64().unwrap() as usize),
            f.accessor(sampler["output"].as_u64().unwrap() as usize),
        );
        let property = channel["target"]["path"].as_str().unwrap();
        let v = keyed(&times, &values, time, property == "rotation");
        let node = channel["target"]["node"].as_u64().unwrap() as usize;
        json["nodes"][node][property] =
            serde_json::json!(v.iter().map(|&x| x as f32).collect::<Vec<_>>());
    }
    json.as_object_mut().unwrap().remove("animations");
    write_glb(&d.join("static.glb"), &json, &f.buffers[0]);
    let scene = |mesh: &str, extra: &str| {
        format!(
            "[camera]\neye = [4.0, -5.0, 4.0]\ntarget = [0.0, 0.0, 1.0]\nup = [0.0, 0.0, 1.0]\nwidth = 64\nheight = 64\n[[light]]\nkind = \"directional\"\ndirection = [-0.4, 0.3, -1.0]\n[[mesh]]\npath = \"{mesh}\"\n{extra}"
        )
    };
    std::fs::write(
        d.join("animated.toml"),
        scene(
            &asset("BoxAnimated.glb").display().to_string(),
            "animation = 0\nfps = 24\n",
        ),
    )
    .unwrap();
    std::fs::write(d.join("static.toml"), scene("static.glb", "")).unwrap();
    let frame = frame.to_string();
    for name in ["animated", "static"] {
        let out = vtex(
            d,
            &[
                "render",
                &format!("{name}.toml"),
                "-o",
                &format!("{name}.png"),
                "--frame",
                &frame,
            ],
        );
        assert!(out.status.success(), "{name}: {}", stderr(&out));
    }
    let (a, s) = (
        std::fs::read(d.join("animated.png")).unwrap(),
        std::fs::read(d.join("static.png")).unwrap(),
    );
    assert!(a == s, "the animated frame and the written-out file differ");
    // And the frame is not the rest pose: frame 1 renders otherwise.
    let out = vtex(
        d,
        &["render", "animated.toml", "-o", "first.png", "--frame", "1"],
    );
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        std::fs::read(d.join("first.png")).unwrap() != a,
        "the clip moves the box"
    );
}

/// A scene's animation keys are checked with their place.
#[test]
fn bad_scene_motion_keys_are_refused_by_line() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let mesh = asset("BoxAnimated.glb").display().to_string();
    let base = "[camera]\neye = [4.0, -5.0, 4.0]\ntarget = [0.0, 0.0, 1.0]\n[[light]]\nkind = \"directional\"\ndirection = [0.0, 0.0, -1.0]\n";
    for (keys, needle) in [
        ("animation = \"Walk\"\n", "s.toml:7: "),
        ("animation = \"Walk\"\n", "animation Walk does not exist"),
        ("animation = 0\nfps = 0\n", "s.toml:7: mesh 0: fps = 0"),
        ("fps = 30\n", "name it with `animation`"),
        (
            "animation = 3\n",
            "animation 3 does not exist; the file has 0 (unnamed)",
        ),
    ] {
        render_refused(
            d,
            &format!("{base}[[mesh]]\npath = \"{mesh}\"\n{keys}"),
            needle,
        );
    }
    // Frames count from 1.
    std::fs::write(
        d.join("s.toml"),
        format!("{base}[[mesh]]\npath = \"{mesh}\"\nanimation = 0\n"),
    )
    .unwrap();
    assert_refused(
        &vtex(d, &["render", "s.toml", "-o", "x.png", "--frame", "0"]),
        "frames count from 1",
    );
}

/// A posed frame's patch set is the posed mesh's: each patch corner is a point of its input
/// face in the pose (a vertex, an edge's midpoint or the face's centroid, as formats/vpatch.md
/// defines the split), its normal the posed mesh's normal there (the file's vertex normals,
/// skinned; interpolated to midpoints and centroids), and its top the corner plus height times
/// that normal. RiggedSimple's cylinder bent by its clip, mapped by `vtex map --animation`.
#[test]
fn a_posed_frames_patch_corners_are_the_posed_mesh_plus_height_times_its_normal() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let texel = bake_lawn(d, "8", &[]);
    let base = asset("RiggedSimple.glb");
    let out = vtex(
        d,
        &[
            "map",
            base.to_str().unwrap(),
            "--texel",
            texel.to_str().unwrap(),
            "-o",
            "bent.vpatch",
            "--height",
            "0.25",
            "--animation",
            "0",
            "--time",
            "1.0",
        ],
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let bytes = std::fs::read(d.join("bent.vpatch")).unwrap();
    let set = vtex::format::vpatch::decode(&d.join("bent.vpatch"), &bytes).expect("decodes");
    let mesh = posed("RiggedSimple.glb", Some(0), 1.0, false);
    let rest = posed("RiggedSimple.glb", None, 0.0, false);
    let (mut vertices, mut split, mut moved) = (0, 0, 0.0f64);
    for (k, p) in set.patches.patches.iter().enumerate() {
        let face = &mesh.faces[set.patches.faces[k] as usize];
        let corners = &mesh.corners[face.first as usize..(face.first + face.count) as usize];
        let pos = |c: &vtex::mesh::Corner| mesh.positions[c.position as usize].as_dvec3();
        let nrm = |c: &vtex::mesh::Corner| mesh.normals[c.normal as usize].as_dvec3().normalize();
        let n = corners.len();
        // The candidates: vertices, edge midpoints, the centroid, each with its normal.
        let mut points: Vec<(DVec3, DVec3)> = corners.iter().map(|c| (pos(c), nrm(c))).collect();
        for i in 0..n {
            let (a, b) = (&corners[i], &corners[(i + 1) % n]);
            points.push(((pos(a) + pos(b)) * 0.5, (nrm(a) + nrm(b)).normalize()));
        }
        let centre = corners.iter().map(pos).sum::<DVec3>() / n as f64;
        let centre_n = corners.iter().map(nrm).sum::<DVec3>().normalize();
        points.push((centre, centre_n));
        for j in 0..4 {
            let (idx, &(q, m)) = points
                .iter()
                .enumerate()
                .min_by(|a, b| {
                    let d = |x: &(DVec3, DVec3)| (x.0 - p.p[j]).length();
                    d(a.1).total_cmp(&d(b.1))
                })
                .unwrap();
            assert!(
                (q - p.p[j]).length() < 1e-5,
                "patch {k} corner {j} at {} is no point of its posed face",
                p.p[j]
            );
            assert!(
                (p.n[j] - m).length() < 1e-5,
                "patch {k} corner {j}: normal {} but the posed mesh's is {m}",
                p.n[j]
            );
            assert!((p.h[j] - 0.25).abs() < 1e-6);
            let top = p.p[j] + p.h[j] * p.n[j];
            assert!((top - (q + 0.25 * m)).length() < 1e-5);
            if idx < n {
                vertices += 1;
            } else {
                split += 1;
            }
        }
        let r = &rest.faces[set.patches.faces[k] as usize];
        let c0 = rest.corners[r.first as usize].position as usize;
        moved = moved.max((rest.positions[c0].as_dvec3() - pos(&corners[0])).length());
    }
    assert!(
        vertices > 0 && split > 0,
        "{vertices} vertex and {split} split corners"
    );
    assert!(moved > 0.1, "the pose moved the base: {moved}");
}

/// Wind leans the shells per frame without re-baking: a calm wind (no strength, no gust) is
/// byte-identical to none; a wind moves the picture from frame to frame; bad values are
/// refused with the table's line.
#[test]
fn wind_sways_the_shells_per_frame_and_a_calm_one_changes_nothing() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let scene = |wind: &str| {
        format!(
            "[camera]\neye = [0.5, -0.6, 0.7]\ntarget = [0.5, 0.5, 0.0]\nwidth = 48\nheight = 48\n[[light]]\nkind = \"directional\"\ndirection = [-0.3, 0.4, -1.0]\n{}",
            on_plane(
                "lawn.obj",
                &format!("height = 0.25\ntiles = [2.0, 2.0]\n{wind}")
            )
        )
    };
    let render = |name: &str, text: &str, frame: &str| {
        std::fs::write(d.join(format!("{name}.toml")), text).unwrap();
        let out = vtex(
            d,
            &[
                "render",
                &format!("{name}.toml"),
                "-o",
                &format!("{name}.png"),
                "--frame",
                frame,
            ],
        );
        assert!(out.status.success(), "{name}: {}", stderr(&out));
        std::fs::read(d.join(format!("{name}.png"))).unwrap()
    };
    let still = render("still", &scene(""), "5");
    let calm = render(
        "calm",
        &scene("wind = { direction = [1.0, 0.0, 0.0], strength = 0.0, wavelength = 0.5 }\n"),
        "5",
    );
    assert!(still == calm, "a calm wind changed the image");
    let windy = "wind = { direction = [1.0, 0.2, 0.0], strength = 0.6, wavelength = 0.7, speed = 0.5, gust = 0.2, seed = 3 }\nfps = 12\n";
    let f1 = render("w1", &scene(windy), "1");
    let f5 = render("w5", &scene(windy), "5");
    assert!(f1 != f5, "the wind does not move from frame 1 to 5");
    assert!(f5 != still, "the wind does not lean the shells");
    for (keys, needle) in [
        (
            "wind = { direction = [0.0, 0.0, 0.0], strength = 0.5 }\n",
            "wind direction",
        ),
        (
            "wind = { direction = [1.0, 0.0, 0.0], strength = -1.0 }\n",
            "wind strength = -1",
        ),
        (
            "wind = { direction = [1.0, 0.0, 0.0], strength = 0.5, wavelength = 0.0 }\n",
            "wind wavelength = 0",
        ),
        (
            "wind = { direction = [1.0, 0.0, 0.0], strenght = 0.5 }\n",
            "unknown field",
        ),
    ] {
        render_refused(d, &scene(keys), needle);
    }
}

fn base64_encode(bytes: &[u8]) -> String {
    const A: &[u8] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::new();
    for chunk in bytes.chunks(3) {
        let n = chunk
            .iter()
            .enumerate()
            .fold(0u32, |n, (i, &b)| n | u32::from(b) << (16 - 8 * i));
        for i in 0..4 {
            if i <= chunk.len() {
                out.push(A[(n >> (18 - 6 * i) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// Cameras and lights on animated nodes follow the clip: Cameras.gltf with its perspective
/// camera's node moved linearly from (0.5, 0.5, 3) to (1.5, 0.5, 2) over a second, and a
/// point light on that node too.
#[test]
fn a_gltf_camera_and_light_on_an_animated_node_follow_the_clip() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let mut json = read_gltf("Cameras.gltf").json;
    let floats: Vec<f32> = vec![0.0, 1.0, 0.5, 0.5, 3.0, 1.5, 0.5, 2.0];
    let bytes: Vec<u8> = floats.iter().flat_map(|f| f.to_le_bytes()).collect();
    let b = json["buffers"].as_array().unwrap().len();
    let (v, a) = (
        json["bufferViews"].as_array().unwrap().len(),
        json["accessors"].as_array().unwrap().len(),
    );
    json["buffers"]
        .as_array_mut()
        .unwrap()
        .push(serde_json::json!({
            "byteLength": bytes.len(),
            "uri": format!("data:application/octet-stream;base64,{}", base64_encode(&bytes)),
        }));
    json["bufferViews"].as_array_mut().unwrap().extend([
        serde_json::json!({ "buffer": b, "byteOffset": 0, "byteLength": 8 }),
        serde_json::json!({ "buffer": b, "byteOffset": 8, "byteLength": 24 }),
    ]);
    json["accessors"].as_array_mut().unwrap().extend([
        serde_json::json!({ "bufferView": v, "componentType": 5126, "count": 2, "type": "SCALAR", "min": [0.0], "max": [1.0] }),
        serde_json::json!({ "bufferView": v + 1, "componentType": 5126, "count": 2, "type": "VEC3" }),
    ]);
    json["animations"] = serde_json::json!([{
        "name": "Dolly",
        "channels": [{ "sampler": 0, "target": { "node": 1, "path": "translation" } }],
        "samplers": [{ "input": a, "output": a + 1, "interpolation": "LINEAR" }],
    }]);
    json["extensionsUsed"] = serde_json::json!(["KHR_lights_punctual"]);
    json["extensions"] = serde_json::json!({ "KHR_lights_punctual": { "lights": [{ "type": "point", "intensity": 2.0 }] } });
    json["nodes"][1]["extensions"] = serde_json::json!({ "KHR_lights_punctual": { "light": 0 } });
    std::fs::write(d.join("dolly.gltf"), serde_json::to_vec(&json).unwrap()).unwrap();
    std::fs::write(
        d.join("s.toml"),
        "[camera]\ngltf = \"dolly.gltf\"\nindex = 0\nanimation = \"Dolly\"\nfps = 10\n[[light]]\ngltf = \"dolly.gltf\"\nanimation = 0\nfps = 10\n",
    )
    .unwrap();
    for (frame, t) in [(1, 0.0), (4, 0.3), (11, 1.0), (30, 1.0)] {
        let mut source = vtex::load::Source::file(&d.join("s.toml"));
        source.frame = Some(frame);
        let scene = vtex::load::load_source(&source).expect("loads").scene;
        let want = DVec3::new(0.5, 0.5, 3.0).lerp(DVec3::new(1.5, 0.5, 2.0), t);
        assert!(
            (scene.camera.eye - want).length() < 1e-6,
            "frame {frame}: the camera at {} should be at {want}",
            scene.camera.eye
        );
        let light = match scene.lights[0].kind {
            vtex::render::scene::LightKind::Point(p) => p,
            _ => panic!("a point light"),
        };
        assert!(
            (light - want).length() < 1e-6,
            "frame {frame}: light at {light}"
        );
    }
    // Without a `gltf` file the keys have nothing to pose.
    render_refused(
        d,
        "[camera]\neye = [0.0, -1.0, 1.0]\ntarget = [0.0, 0.0, 0.0]\nanimation = 0\n",
        "pose a `gltf` file's camera",
    );
}

/// `frame_seed = false` keeps one sampling seed for every frame: a still scene renders the same
/// bytes at every frame above 1 spp, where by default each frame has its own noise.
#[test]
fn frame_seed_false_keeps_the_noise_still_from_frame_to_frame() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let body = format!(
        "[camera]\neye = [0.5, -0.6, 0.7]\ntarget = [0.5, 0.5, 0.0]\nwidth = 24\nheight = 24\nspp = 4\n[[light]]\nkind = \"directional\"\ndirection = [-0.3, 0.4, -1.0]\n{}",
        on_plane("lawn.obj", "height = 0.25\n")
    );
    let frames = |text: &str| -> Vec<Vec<u8>> {
        std::fs::write(d.join("s.toml"), text).unwrap();
        ["2", "3"]
            .iter()
            .map(|f| {
                let out = vtex(d, &["render", "s.toml", "-o", "f.exr", "--frame", f]);
                assert!(out.status.success(), "{}", stderr(&out));
                std::fs::read(d.join("f.exr")).unwrap()
            })
            .collect()
    };
    let fixed = frames(&format!("frame_seed = false\n{body}"));
    assert!(fixed[0] == fixed[1], "one seed, one image");
    let own = frames(&body);
    assert!(own[0] != own[1], "each frame its own noise");
}

/// A map step with `frames` is one map step per frame, each posing the base at `(F - 1) / fps`:
/// byte for byte what `vtex map --animation --time` writes for that time.
#[test]
fn a_map_step_with_frames_maps_each_pose_as_vtex_map_does() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    bake_lawn(d, "8", &[]);
    let base = asset("RiggedSimple.glb");
    std::fs::write(
        d.join("vtex.toml"),
        format!(
            "[map.bent]\ninput = \"{}\"\ntexel = \"t.vtex\"\noutput = \"out/bent.##.vpatch\"\nheight = 0.2\nanimation = 0\nframes = \"1..3\"\nfps = 2\n",
            base.display()
        ),
    )
    .unwrap();
    let out = vtex(d, &["build"]);
    assert!(out.status.success(), "{}", stderr(&out));
    for f in 1..=3 {
        let time = format!("{}", (f - 1) as f64 / 2.0);
        let alone = format!("alone{f}.vpatch");
        let o = vtex(
            d,
            &[
                "map",
                base.to_str().unwrap(),
                "--texel",
                "t.vtex",
                "-o",
                &alone,
                "--height",
                "0.2",
                "--animation",
                "0",
                "--time",
                &time,
            ],
        );
        assert!(o.status.success(), "{}", stderr(&o));
        // The texel is named relative to each patch set: put both side by side.
        let built = std::fs::read(d.join(format!("out/bent.0{f}.vpatch"))).unwrap();
        let set = vtex::format::vpatch::decode(Path::new("b.vpatch"), &built).unwrap();
        let alone = vtex::format::vpatch::decode(
            Path::new("a.vpatch"),
            &std::fs::read(d.join(&alone)).unwrap(),
        )
        .unwrap();
        assert_eq!(set.patches.patches, alone.patches.patches, "frame {f}");
    }
    // Without `animation` the frames have nothing to pose.
    std::fs::write(
        d.join("vtex.toml"),
        "[map.bent]\ninput = \"t.vtex\"\ntexel = \"t.vtex\"\noutput = \"out/b.##.vpatch\"\nheight = 0.2\nframes = \"1..3\"\n",
    )
    .unwrap();
    assert_refused(&vtex(d, &["build"]), "name its clip with `animation`");
}

/// Shells a pose folds are counted and reported per frame, and the frame still renders:
/// RiggedFigure's hair at height 0.15 folds 6 of its 768 shells at the walk's first frame
/// (`vtex map --animation 0 --time 0` counts the same), none at 0.9 s.
#[test]
fn shells_a_pose_folds_are_reported_per_frame_and_the_frame_renders() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let text = format!(
        "[camera]\neye = [2.4, 1.3, 2.6]\ntarget = [0.0, 0.72, 0.0]\nup = [0.0, 1.0, 0.0]\nwidth = 24\nheight = 24\n[[light]]\nkind = \"directional\"\ndirection = [-0.4, -0.9, -0.5]\n[[texel]]\nmesh = \"{}\"\nsample = \"{}\"\nresolution = 8\nheight = 0.15\nplacement = \"patch\"\nanimation = 0\nfps = 10\n",
        asset("RiggedFigure.glb").display(),
        fixture("samples/hair.obj").display()
    );
    std::fs::write(d.join("s.toml"), text).unwrap();
    let out = vtex(d, &["render", "s.toml", "-o", "f.png", "--frame", "1"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("texel 0: 6 of 768 shells fold over themselves in frame 1's pose"),
        "{}",
        stderr(&out)
    );
    let out = vtex(d, &["render", "s.toml", "-o", "f.png", "--frame", "10"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(!stderr(&out).contains("fold"), "{}", stderr(&out));
}
