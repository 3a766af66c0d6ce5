//! Entry points for fuzzing every reader vtex owns, shared by the coverage-guided targets in
//! `fuzz/` (cargo-fuzz, nightly; their builds skip the containers' checksums so mutations reach
//! the fields behind them) and by the seeded stable-toolchain run in this module's tests (which
//! reseals the checksums after each mutation instead). Each entry must return, never panic, and
//! do work bounded by its input: it reads no file but the ones an input names, and those resolve
//! into a folder that does not exist.

use std::path::{Path, PathBuf};

/// Where fuzzed inputs pretend to live: a folder that does not exist, so every file they name is
/// missing.
fn nowhere(name: &str) -> PathBuf {
    Path::new("/nonexistent-vtex-fuzz").join(name)
}

/// A `.vleaf` file.
pub fn leaves(data: &[u8]) {
    let _ = crate::format::leaves::decode(&nowhere("fuzz.vleaf"), data);
}

/// A `.vtex` file, and when it decodes, the renderer's form of it.
pub fn texel(data: &[u8]) {
    if let Ok(t) = crate::format::vtex::decode(&nowhere("fuzz.vtex"), data) {
        let _ = crate::render::medium::RenderTexel::from_texel(&t);
    }
}

/// A `.vpatch` file.
pub fn patches(data: &[u8]) {
    let _ = crate::format::vpatch::decode(&nowhere("fuzz.vpatch"), data);
}

/// A scene file's text, loaded (every file it names is missing).
pub fn scene(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(table) = text.parse::<toml::Table>() else {
        return;
    };
    let source = crate::load::Source {
        origin: nowhere("fuzz.toml"),
        inline: Some(table),
        dir: nowhere(""),
        outputs: Default::default(),
        frame: None,
    };
    let _ = crate::load::load_source(&source);
}

/// A build manifest's text, parsed and checked.
pub fn manifest(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let _ =
        crate::build::manifest::parse(text, &nowhere("vtex.toml"), &nowhere(""), &nowhere("out"));
}

/// A mesh file (OBJ when it does not look like glTF; a glTF file's cameras and lights too, and
/// its poses: the rest pose and its first clip looped at 0.3 s), and when it loads, voxelized
/// at 8^3 and mapped (bounded work whatever the mesh).
pub fn mesh(data: &[u8]) {
    let name = if data.starts_with(b"glTF") {
        "fuzz.glb"
    } else if data.first() == Some(&b'{') {
        "fuzz.gltf"
    } else {
        "fuzz.obj"
    };
    if name != "fuzz.obj" {
        // The cameras and lights a glTF scene places, read as `[camera] gltf` reads them.
        let _ = crate::mesh::gltf_scene::parse(&nowhere(name), data);
        for clip in [None, Some(crate::mesh::animation::ClipRef::Index(0))] {
            let pose = crate::mesh::animation::Pose {
                clip,
                time: 0.3,
                past_end: crate::mesh::animation::PastEnd::Wrap,
            };
            let _ = crate::mesh::from_bytes_posed(&nowhere(name), data, Some(&pose));
        }
    }
    let Ok(mesh) = crate::mesh::from_bytes(&nowhere(name), data) else {
        return;
    };
    let options = crate::voxelize::VoxelizeOptions {
        resolution: 8,
        ..Default::default()
    };
    let _ = crate::voxelize::voxelize(&mesh, &options, &crate::progress::Silent);
    if mesh.faces.len() <= 10_000 {
        let _ = crate::map::build_patches(&mesh, &Default::default());
    }
}

/// A shared cache's entry (an `ActionResult` protocol buffer from the network), and when it
/// decodes, its list of files read checked against a step's own reads (an OBJ and its library).
pub fn cache_entry(data: &[u8]) {
    let Ok(entry) = crate::build::cache::proto::decode(data) else {
        return;
    };
    let own = [nowhere("lawn.obj"), nowhere("lawn.mtl")]
        .into_iter()
        .collect();
    let _ = crate::build::entry_reads(&entry.meta, &nowhere(""), &own);
}

/// An image as vtex reads one: a texture (PNG or JPEG, by `png` and `zune-jpeg`, with its limits)
/// under a memory budget of 1 to 256 MiB left by the textures decoded before it (told by the
/// first byte), and an EXR band for `vtex merge`, merged alone when it reads.
pub fn image(data: &[u8]) {
    let left = (1 + data.first().copied().unwrap_or(0) as u64) << 20;
    let spent = crate::limits::max_memory().saturating_sub(left);
    let _ = crate::mesh::texture::Image::decode(&nowhere("fuzz.png"), None, data, spent);
    if let Ok(band) = crate::render::image::band_from_bytes(&nowhere("fuzz.exr"), data) {
        let _ = crate::render::image::merge(&[(nowhere("fuzz.exr"), band)]);
    }
}

/// A fuzz entry point.
pub type Target = fn(&[u8]);

/// Every entry point by name, for the harnesses.
pub const TARGETS: [(&str, Target); 8] = [
    ("leaves", leaves),
    ("texel", texel),
    ("patches", patches),
    ("scene", scene),
    ("manifest", manifest),
    ("mesh", mesh),
    ("cache_entry", cache_entry),
    ("image", image),
];

/// Small real files for `target`, made from the committed fixtures in `fixtures` (containers
/// stored uncompressed): the seed corpus of `fuzz/` (its `seed_corpus` program writes them) and
/// of the seeded run in the tests.
pub fn seeds(fixtures: &Path, target: &str) -> crate::Result<Vec<Vec<u8>>> {
    let read = |rel: &str| crate::io::read_input(&fixtures.join(rel));
    let raw = |bytes: Vec<u8>| crate::format::container::uncompressed(Path::new("seed"), &bytes);
    let options = crate::voxelize::VoxelizeOptions {
        resolution: 8,
        cyclic: true,
        ..Default::default()
    };
    let lawn = || crate::mesh::load(&fixtures.join("samples/lawn.obj"));
    Ok(match target {
        "leaves" => {
            let (l, _) = crate::voxelize::voxelize(&lawn()?, &options, &crate::progress::Silent)?;
            vec![raw(crate::format::leaves::encode(&l)?)?]
        }
        "texel" => {
            let (octree, _) = crate::filter::bake(&lawn()?, &options, &Default::default())?;
            let t = crate::texel::Texel {
                octree,
                phong: Default::default(),
            };
            vec![raw(crate::format::vtex::encode(&t)?)?]
        }
        "patches" => {
            let cubes = crate::mesh::load(&fixtures.join("bases/cubes.obj"))?;
            let (patches, _) = crate::map::build_patches(&cubes, &Default::default())?;
            let set = crate::format::vpatch::PatchSet {
                patches,
                options: Default::default(),
                texel: crate::format::vpatch::TexelRef {
                    path: "t.vtex".into(),
                    hash: [1; 32],
                },
                base: None,
            };
            // And a version-2 set with its base's UVs and material (the torus has UVs).
            let torus = crate::mesh::load(&fixtures.join("bases/torus.obj"))?;
            let (patches, _) = crate::map::build_patches(&torus, &Default::default())?;
            let based = crate::format::vpatch::PatchSet {
                patches,
                options: Default::default(),
                texel: set.texel.clone(),
                base: Some(crate::format::vpatch::BaseRef {
                    file: crate::format::vpatch::TexelRef {
                        path: "torus.obj".into(),
                        hash: [2; 32],
                    },
                    material: 0,
                    lod: 1.5,
                }),
            };
            vec![
                raw(crate::format::vpatch::encode(&set)?)?,
                raw(crate::format::vpatch::encode(&based)?)?,
            ]
        }
        "scene" => vec![
            read("scenes/lawn.toml")?,
            b"[camera]\neye = [0.0, -1.0, 1.0]\ntarget = [0.0, 0.0, 0.0]\n[[light]]\nkind = \"point\"\nposition = [0.0, 0.0, 2.0]\n".to_vec(),
        ],
        "manifest" => vec![read("pipelines/demo.toml")?, read("pipelines/fig4.toml")?],
        "mesh" => vec![
            read("samples/buildings.obj")?,
            // A skin with a clip, and morph targets with a clip (the shared assets).
            read("../../shared/assets/SimpleSkin.gltf")?,
            read("../../shared/assets/AnimatedMorphCube.glb")?,
            b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvn 0 0 1\nf 1/1/1 2/1/1 3/1/1\n".to_vec(),
            // One triangle in a glTF with a base64 buffer, placed twice.
            br#"{"asset":{"version":"2.0"},"scene":0,"scenes":[{"nodes":[0]}],"nodes":[{"mesh":0,"children":[1]},{"mesh":0,"scale":[2,2,2]}],"meshes":[{"primitives":[{"attributes":{"POSITION":0}}]}],"buffers":[{"byteLength":36,"uri":"data:application/octet-stream;base64,AAAAAAAAAAAAAAAAAACAPwAAAAAAAAAAAAAAAAAAgD8AAAAA"}],"bufferViews":[{"buffer":0,"byteLength":36}],"accessors":[{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[1,1,0]}]}"#.to_vec(),
        ],
        "cache_entry" => [
            serde_json::json!({"../samples/lawn.mtl": "00"}),
            serde_json::json!({"lawn.obj": "00", "lawn.mtl": "11"}),
            serde_json::json!({"lawn.mtl": "00", "/etc/hostname": "22"}),
        ]
        .into_iter()
        .map(|reads| {
            crate::build::cache::proto::encode(&crate::build::cache::Entry {
                outputs: vec![crate::build::cache::OutputFile {
                    path: "out/lawn.vtex".into(),
                    sha256: crate::build::cache::sha256_hex(b"seed"),
                    size: 4,
                }],
                meta: serde_json::json!({"line": "lawn", "stats": {}, "reads": reads}),
            })
        })
        .collect(),
        "image" => {
            let img = crate::render::image::Image {
                width: 3,
                height: 2,
                pixels: vec![[0.1, 0.5, 0.9]; 6],
            };
            let band = crate::render::image::Band {
                image: img.clone(),
                y0: 1,
                full: (3, 4),
            };
            vec![
                crate::render::image::encode_png(&img)?,
                crate::render::image::encode_exr_band(&band)?,
            ]
        }
        other => {
            return Err(crate::Error::usage(format!(
                "no fuzz target {:?}",
                crate::text::shown_str(other)
            )));
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Rng;

    /// One random mutation: flip, overwrite with an edge value, insert, delete, truncate, or
    /// splice a run of the input over another place.
    fn mutate(rng: &mut Rng, data: &mut Vec<u8>) {
        let pick = |rng: &mut Rng, n: usize| (rng.next_u64() % n.max(1) as u64) as usize;
        match rng.next_u64() % 6 {
            0 if !data.is_empty() => {
                let at = pick(rng, data.len());
                data[at] ^= 1 << (rng.next_u64() % 8);
            }
            1 if data.len() >= 4 => {
                let at = pick(rng, data.len() - 3);
                let edge = [0u32, 1, 0x7fff_ffff, 0xffff_ffff, 0x8000_0000, 512];
                let v = edge[pick(rng, edge.len())];
                data[at..at + 4].copy_from_slice(&v.to_le_bytes());
            }
            2 => {
                let at = pick(rng, data.len() + 1);
                let alphabet = b"0123456789.-e[]{}=,\"\n#@/";
                let b = alphabet[pick(rng, alphabet.len())];
                data.insert(at, b);
            }
            3 if !data.is_empty() => {
                let at = pick(rng, data.len());
                data.remove(at);
            }
            4 => {
                let at = pick(rng, data.len() + 1);
                data.truncate(at);
            }
            _ if data.len() > 8 => {
                let (from, to) = (pick(rng, data.len() - 8), pick(rng, data.len() - 8));
                let len = 1 + pick(rng, 8);
                let run: Vec<u8> = data[from..from + len].to_vec();
                data[to..to + len].copy_from_slice(&run);
            }
            _ => {}
        }
    }

    /// Structure-aware corruption of every container format: truncation at and around every
    /// section boundary, each table field forged with valid checksums, and a flipped byte in
    /// the header, the table and every payload without resealing. Each is refused with the
    /// section or header offset it concerns; none panics.
    #[test]
    fn corrupt_containers_are_refused_with_their_place() {
        use crate::format::container::{PREAMBLE_BYTES, SECTION_ENTRY_BYTES, reseal};
        let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures");
        let u32_at = |b: &[u8], at: usize| u32::from_le_bytes(b[at..at + 4].try_into().unwrap());
        let u64_at = |b: &[u8], at: usize| u64::from_le_bytes(b[at..at + 8].try_into().unwrap());
        for (name, target) in [
            ("leaves", leaves as Target),
            ("texel", texel),
            ("patches", patches),
        ] {
            let decode = |b: &[u8]| -> crate::Result<()> {
                let p = Path::new("x");
                match name {
                    "leaves" => crate::format::leaves::decode(p, b).map(|_| ()),
                    "texel" => crate::format::vtex::decode(p, b).map(|_| ()),
                    _ => crate::format::vpatch::decode(p, b).map(|_| ()),
                }
            };
            let file = seeds(&fixtures, name).expect("seeds").remove(0);
            decode(&file).expect("the seed decodes");
            let count = u32_at(&file, 20) as usize;
            let table = PREAMBLE_BYTES + u32_at(&file, 24) as usize;
            let header = u32_at(&file, 12) as usize;
            let entries: Vec<usize> = (0..count)
                .map(|i| table + i * SECTION_ENTRY_BYTES)
                .collect();
            let mut cuts = vec![8, PREAMBLE_BYTES, table, header - 16, header];
            for &e in &entries {
                let (off, len) = (
                    u64_at(&file, e + 8) as usize,
                    u64_at(&file, e + 16) as usize,
                );
                cuts.extend([e, off, off + len / 2, off + len]);
            }
            for cut in cuts {
                for at in [cut.saturating_sub(1), cut, cut + 1] {
                    if at >= file.len() {
                        continue;
                    }
                    let e = decode(&file[..at]).expect_err("a truncated file decodes");
                    assert!(
                        e.to_string().contains("offset") || e.to_string().contains("section"),
                        "{name} cut at {at}: {e}"
                    );
                    target(&file[..at]);
                }
            }
            for &e in &entries {
                let id = String::from_utf8_lossy(&file[e..e + 4])
                    .trim_end()
                    .to_string();
                // offset, stored length and raw length forged, checksums valid.
                for (field, value) in [
                    (8, 1u64 << 40),
                    (8, 1),
                    (16, 1 << 40),
                    (16, 0),
                    (24, 1 << 33),
                    (24, 3),
                ] {
                    let mut b = file.clone();
                    b[e + field..e + field + 8].copy_from_slice(&value.to_le_bytes());
                    reseal(&mut b);
                    let err = decode(&b).expect_err("a forged table decodes");
                    let msg = err.to_string();
                    assert!(
                        msg.contains(&format!("section {id}"))
                            || msg.contains("section ")
                            || msg.contains("offset"),
                        "{name} {id} field {field} = {value}: {msg}"
                    );
                    target(&b);
                }
                // A payload byte flipped, not resealed: that section's checksum.
                let off = u64_at(&file, e + 8) as usize;
                let mut b = file.clone();
                b[off] ^= 0x10;
                let msg = decode(&b)
                    .expect_err("a flipped payload decodes")
                    .to_string();
                assert!(
                    msg.contains(&format!("section {id}")) && msg.contains("checksum"),
                    "{name} {id}: {msg}"
                );
            }
            for at in [0, 9, 13, 21, 25, table + 1, header - 1] {
                let mut b = file.clone();
                b[at] ^= 0x04;
                let msg = decode(&b)
                    .expect_err("a flipped header decodes")
                    .to_string();
                assert!(
                    msg.contains("header, offset"),
                    "{name} header flip at {at}: {msg}"
                );
            }
        }
    }

    /// A short seeded run of every target on the stable toolchain: mutated seeds (1 to 4
    /// mutations each, checksums resealed) must give an answer, never a panic. The long
    /// coverage-guided runs are `fuzz/` (see the README).
    #[test]
    fn every_reader_survives_seeded_mutations() {
        let runs: usize = 2000;
        for (name, target) in TARGETS {
            let mut rng = Rng::new(0xf022 + name.len() as u64);
            let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures");
            for seed in seeds(&fixtures, name).expect("seeds") {
                target(&seed);
                for _ in 0..runs {
                    let mut data = seed.clone();
                    for _ in 0..1 + rng.next_u64() % 4 {
                        mutate(&mut rng, &mut data);
                    }
                    crate::format::container::reseal(&mut data);
                    target(&data);
                }
            }
        }
    }
}
