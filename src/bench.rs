//! `vtex bench`: throughput on standard cases, best of several runs. Benchmarks measure; tests
//! check — nothing here asserts a time. Numbers are only meaningful from a release build.

use crate::error::Result;
use crate::octree::{BuildOptions, FilterRule, build, hemisphere_directions, rule_error};
use crate::progress::Silent;
use crate::voxelize::{VoxelizeOptions, voxelize as run_voxelize};
use serde_json::{Map, Value, json};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// One benchmark case: a name and named figures.
pub struct BenchResult {
    pub case: String,
    pub values: Map<String, Value>,
}

impl BenchResult {
    fn new(case: String, values: Value) -> BenchResult {
        BenchResult {
            case,
            values: values.as_object().cloned().unwrap_or_default(),
        }
    }

    pub fn line(&self) -> String {
        let mut s = format!("{:<36}", self.case);
        for (k, v) in &self.values {
            match v.as_f64() {
                Some(f) if v.is_f64() => s += &format!(" {k}={f:.4}"),
                _ => s += &format!(" {k}={v}"),
            }
        }
        s
    }

    pub fn to_json(&self) -> Value {
        let mut m = self.values.clone();
        m.insert("case".into(), Value::String(self.case.clone()));
        Value::Object(m)
    }
}

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/samples")
        .join(name)
}

fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|f| f.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// Best wall time of `f` over `repeat` runs, with the last result.
fn best_of<T>(repeat: u32, mut f: impl FnMut() -> Result<T>) -> Result<(f64, T)> {
    let mut best = f64::INFINITY;
    let mut last = None;
    for _ in 0..repeat.max(1) {
        let t = Instant::now();
        let r = f()?;
        best = best.min(t.elapsed().as_secs_f64());
        last = Some(r);
    }
    Ok((best, last.expect("repeat >= 1 runs at least once")))
}

/// Voxelize the shared assets and the fixtures at the resolutions.
pub fn voxelize(assets: &Path, repeat: u32) -> Result<Vec<BenchResult>> {
    let cases = [
        (assets.join("GlassVaseFlowers.glb"), 256u32),
        (assets.join("spot_quadrangulated.obj"), 512),
        (fixture("lawn.obj"), 128),
        (fixture("bush.obj"), 256),
    ];
    let mut out = Vec::new();
    for (path, n) in cases {
        let options = VoxelizeOptions {
            resolution: n,
            ..Default::default()
        };
        let mesh = crate::mesh::load(&path)?;
        let (seconds, (leaves, stats)) =
            best_of(repeat, || run_voxelize(&mesh, &options, &Silent))?;
        let (total, bytes) = best_of(repeat, || {
            let mesh = crate::mesh::load(&path)?;
            let (leaves, _) = run_voxelize(&mesh, &options, &Silent)?;
            crate::format::leaves::encode(&leaves)
        })?;
        out.push(BenchResult::new(
            format!("voxelize {} N={n}", file_name(&path)),
            json!({
                "triangles": stats.triangles,
                "voxels": leaves.leaves.len(),
                "pieces": stats.pieces,
                "seconds": seconds,
                "mpieces_per_s": stats.pieces as f64 / seconds / 1e6,
                "total_seconds": total,
                "file_bytes": bytes.len(),
                "threads": rayon::current_num_threads(),
            }),
        ));
    }
    Ok(out)
}

/// Build octrees of the fixtures (the bush at N = 256 is the case) and measure the three
/// filter rules against the exact extinction.
pub fn filter(repeat: u32) -> Result<Vec<BenchResult>> {
    let unit = Some((glam::DVec3::ZERO, glam::DVec3::ONE));
    let cases = [
        ("bush.obj", 256u32, false, None),
        ("lawn.obj", 128, true, unit),
        ("hair.obj", 128, true, unit),
        ("buildings.obj", 128, false, None),
        ("aluminium.obj", 128, false, None),
    ];
    let mut out = Vec::new();
    for (name, n, cyclic, bounds) in cases {
        let mesh = crate::mesh::load(&fixture(name))?;
        let options = VoxelizeOptions {
            resolution: n,
            cyclic,
            bounds,
            ..Default::default()
        };
        let (leaves, _) = run_voxelize(&mesh, &options, &Silent)?;
        let (seconds, octree) = best_of(repeat, || build(&leaves, &BuildOptions::default()))?;
        let texel = crate::format::vtex::Texel {
            octree,
            phong: Default::default(),
        };
        let (encode_seconds, bytes) = best_of(repeat, || crate::format::vtex::encode(&texel))?;
        let t = &texel.octree;
        out.push(BenchResult::new(
            format!("filter {name} N={n}"),
            json!({
                "leaves": t.leaf_count,
                "stored_nodes": t.stored_nodes(),
                "compression": t.compression(),
                "seconds": seconds,
                "encode_seconds": encode_seconds,
                "file_bytes": bytes.len(),
                "raw_bytes_per_node": crate::format::vtex::NODE_BYTES,
                "bytes_per_node": bytes.len() as f64 / t.stored_nodes() as f64,
                "threads": rayon::current_num_threads(),
            }),
        ));
    }
    // Rule accuracy: relative L1 error of the parents' extinction over 64 directions.
    let dirs = hemisphere_directions(64);
    for (name, n, cyclic, bounds) in [
        ("lawn.obj", 64u32, true, unit),
        ("hair.obj", 64, true, unit),
        ("bush.obj", 64, false, None),
        ("buildings.obj", 64, false, None),
    ] {
        let mesh = crate::mesh::load(&fixture(name))?;
        let options = VoxelizeOptions {
            resolution: n,
            cyclic,
            bounds,
            ..Default::default()
        };
        let (leaves, _) = run_voxelize(&mesh, &options, &Silent)?;
        for rule in FilterRule::all() {
            let errs = rule_error(&leaves, rule, &dirs);
            let mut v = Map::new();
            for e in &errs {
                v.insert(format!("L{}_mean", e.level), json!(e.mean));
                v.insert(format!("L{}_max", e.level), json!(e.max));
            }
            out.push(BenchResult::new(
                format!("rule {} {name} N={n}", rule.name()),
                Value::Object(v),
            ));
        }
    }
    Ok(out)
}

/// Map a generated 100,352-triangle grid (the case), the fixture bases and the shared
/// assets into patch sets, including encoding the `.vpatch` bytes.
pub fn map(assets: &Path, repeat: u32) -> Result<Vec<BenchResult>> {
    use crate::format::vpatch::{PatchSet, TexelRef, encode};
    use crate::map::{MapOptions, build_patches, grid_mesh};
    let bases = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/bases");
    let mut cases: Vec<(String, crate::mesh::Mesh)> =
        vec![("grid 224x224x2 triangles".into(), grid_mesh(224, 224))];
    for p in [
        bases.join("hill.obj"),
        bases.join("torus.obj"),
        bases.join("cubes.obj"),
        assets.join("spot_quadrangulated.obj"),
        assets.join("GlassVaseFlowers.glb"),
    ] {
        cases.push((file_name(&p), crate::mesh::load(&p)?));
    }
    let mut out = Vec::new();
    for (name, mesh) in cases {
        let options = MapOptions {
            height: 0.01,
            ..Default::default()
        };
        let (seconds, (patches, stats)) = best_of(repeat, || build_patches(&mesh, &options))?;
        let set = PatchSet {
            patches,
            options,
            texel: TexelRef {
                path: "t.vtex".into(),
                hash: [0; 32],
            },
        };
        let (encode_seconds, bytes) = best_of(repeat, || encode(&set))?;
        out.push(BenchResult::new(
            format!("map {name}"),
            json!({
                "triangles": mesh.triangle_count(),
                "input_faces": stats.input_faces,
                "patches": stats.patches,
                "folded": stats.folded,
                "degenerate": stats.degenerate,
                "seconds": seconds,
                "encode_seconds": encode_seconds,
                "file_bytes": bytes.len(),
                "threads": rayon::current_num_threads(),
            }),
        ));
    }
    Ok(out)
}
