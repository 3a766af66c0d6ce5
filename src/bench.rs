//! `vtex bench`: throughput on standard cases, best of several runs. Benchmarks measure; tests
//! check — nothing here asserts a time. Numbers are only meaningful from a release build.

use crate::error::Result;
use crate::progress::Silent;
use crate::voxelize::{VoxelizeOptions, voxelize as run_voxelize};
use serde_json::json;
use std::path::Path;
use std::time::Instant;

/// One benchmark case's result.
pub struct BenchResult {
    pub case: String,
    pub triangles: usize,
    pub voxels: usize,
    pub pieces: usize,
    /// Best wall time of the voxelization alone.
    pub seconds: f64,
    /// Best wall time of import + voxelization + encoding the leaves file.
    pub total_seconds: f64,
    pub file_bytes: usize,
    pub threads: usize,
}

impl BenchResult {
    pub fn line(&self) -> String {
        format!(
            "{:<34} {:>7} tris {:>9} voxels {:>9} pieces  voxelize {:>7.3} s ({:>6.2} M pieces/s)  total {:>7.3} s  {:>9} B  [{} threads]",
            self.case,
            self.triangles,
            self.voxels,
            self.pieces,
            self.seconds,
            self.pieces as f64 / self.seconds / 1e6,
            self.total_seconds,
            self.file_bytes,
            self.threads
        )
    }

    pub fn to_json(&self) -> serde_json::Value {
        json!({
            "case": self.case,
            "triangles": self.triangles,
            "voxels": self.voxels,
            "pieces": self.pieces,
            "seconds": self.seconds,
            "total_seconds": self.total_seconds,
            "file_bytes": self.file_bytes,
            "threads": self.threads,
        })
    }
}

/// Voxelize the shared assets and the fixtures at the resolutions.
pub fn voxelize(assets: &Path, repeat: u32) -> Result<Vec<BenchResult>> {
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/samples");
    let cases = [
        (assets.join("GlassVaseFlowers.glb"), 256u32),
        (assets.join("spot_quadrangulated.obj"), 512),
        (fixtures.join("lawn.obj"), 128),
        (fixtures.join("bush.obj"), 256),
    ];
    let mut out = Vec::new();
    for (path, n) in cases {
        let options = VoxelizeOptions {
            resolution: n,
            ..Default::default()
        };
        let mut best = f64::INFINITY;
        let mut best_total = f64::INFINITY;
        let mut last = None;
        for _ in 0..repeat {
            let t0 = Instant::now();
            let mesh = crate::mesh::load(&path)?;
            let t1 = Instant::now();
            let (leaves, stats) = run_voxelize(&mesh, &options, &Silent)?;
            let t2 = Instant::now();
            let bytes = crate::format::leaves::encode(&leaves)?;
            let t3 = Instant::now();
            best = best.min((t2 - t1).as_secs_f64());
            best_total = best_total.min((t3 - t0).as_secs_f64());
            last = Some((stats, bytes.len()));
        }
        if let Some((stats, file_bytes)) = last {
            out.push(BenchResult {
                case: format!(
                    "{} N={n}",
                    path.file_name()
                        .map(|f| f.to_string_lossy().into_owned())
                        .unwrap_or_default()
                ),
                triangles: stats.triangles,
                voxels: stats.voxels,
                pieces: stats.pieces,
                seconds: best,
                total_seconds: best_total,
                file_bytes,
                threads: rayon::current_num_threads(),
            });
        }
    }
    Ok(out)
}
