//! What a render costs, priced from the work it counts: a linear model of core-seconds in the
//! tracer's work counters (rays, octree steps, shading points, bounding-volume nodes, shell
//! intervals), whose per-unit costs `vtex bench cost` fits on this project's machine. The
//! renderer prices a pilot (`trace::render` traces a sparse grid of pixels first and scales its
//! counts to the whole render) and refuses a render whose price passes `--max-core-seconds`
//! before it starts: a budget in time that is still deterministic, because it is computed from
//! counts, never from a clock.
//!
//! The fit itself lives here too (non-negative least squares on relative error), so that the
//! benchmark and the constants it prints cannot drift apart.

/// The work counters, in the order of `UNIT_NS` (`RenderStats::counts` gives them).
pub const COUNTERS: [&str; 9] = [
    "primary_rays",
    "shadow_rays",
    "voxel_steps",
    "shadow_steps",
    "shadow_lookups",
    "shading_points",
    "bvh_nodes",
    "intervals",
    "curved_tests",
];

/// Nanoseconds of one core per unit of each counter: fitted by `vtex bench cost --repeat 3`
/// (release build, this project's 2-core x86-64 VM, 2026-12-21) on 42 of its 84 runs; on the
/// other 42 the pilot's estimate is within 1.10x of the measured time at the median and 1.31x
/// at worst (docs/trust.md). A counter at 0 costs nothing the others do not already pay for
/// (a primary ray's own work is its walk's and its shading's).
pub const UNIT_NS: [f64; 9] = [
    0.0,   // primary_rays
    0.0,   // shadow_rays
    29.04, // voxel_steps
    78.44, // shadow_steps
    289.7, // shadow_lookups
    445.6, // shading_points
    26.60, // bvh_nodes
    0.0,   // intervals
    269.2, // curved_tests
];

/// The price in core-seconds of work counted as `counts` (in the order of `COUNTERS`).
pub fn core_seconds(counts: &[u64; 9]) -> f64 {
    counts
        .iter()
        .zip(UNIT_NS)
        .map(|(&n, ns)| n as f64 * ns)
        .sum::<f64>()
        * 1e-9
}

/// Per-unit costs (nanoseconds, each >= 0) that best explain `runs` of `(counts, core
/// seconds)` in relative error: minimises `sum ((price - seconds) / seconds)^2` by cyclic
/// coordinate descent on the normal equations with each cost clamped at zero (the problem is
/// convex; 9 unknowns, so a few thousand sweeps reach the optimum to many digits). Counters
/// that no run exercises get 0.
pub fn fit(runs: &[([u64; 9], f64)]) -> [f64; 9] {
    const N: usize = 9;
    // Rows scaled by 1 / seconds; columns scaled to unit size for conditioning.
    let rows: Vec<[f64; N]> = runs
        .iter()
        .filter(|(_, s)| *s > 0.0)
        .map(|(c, s)| std::array::from_fn(|k| c[k] as f64 / s))
        .collect();
    let mut scale = [0.0f64; N];
    for r in &rows {
        for k in 0..N {
            scale[k] = scale[k].max(r[k]);
        }
    }
    // Normal equations of the scaled problem: (A^T A) x = A^T 1.
    let mut ata = [[0.0f64; N]; N];
    let mut atb = [0.0f64; N];
    for r in &rows {
        let a: [f64; N] =
            std::array::from_fn(|k| if scale[k] > 0.0 { r[k] / scale[k] } else { 0.0 });
        for i in 0..N {
            atb[i] += a[i];
            for j in 0..N {
                ata[i][j] += a[i] * a[j];
            }
        }
    }
    let mut x = [0.0f64; N];
    for _ in 0..20_000 {
        let mut moved = 0.0f64;
        for i in 0..N {
            if ata[i][i] <= 0.0 {
                continue;
            }
            let rest: f64 = (0..N).filter(|&j| j != i).map(|j| ata[i][j] * x[j]).sum();
            let xi = ((atb[i] - rest) / ata[i][i]).max(0.0);
            moved = moved.max((xi - x[i]).abs());
            x[i] = xi;
        }
        if moved < 1e-15 {
            break;
        }
    }
    std::array::from_fn(|k| {
        if scale[k] > 0.0 {
            x[k] / scale[k] * 1e9
        } else {
            0.0
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic stream of runs priced by known costs: the fit gives them back.
    #[test]
    fn the_fit_recovers_known_unit_costs() {
        let truth = [120.0, 45.0, 9.0, 0.0, 30.0, 200.0, 4.0, 15.0, 60.0];
        let mut h: u64 = 0x9E37_79B9_7F4A_7C15;
        let mut next = || {
            h ^= h << 13;
            h ^= h >> 7;
            h ^= h << 17;
            h % 1_000_000
        };
        let runs: Vec<([u64; 9], f64)> = (0..40)
            .map(|_| {
                let c: [u64; 9] = std::array::from_fn(|_| next() * 10);
                let s = c.iter().zip(truth).map(|(&n, t)| n as f64 * t).sum::<f64>() * 1e-9;
                (c, s)
            })
            .collect();
        let got = fit(&runs);
        for k in 0..9 {
            assert!(
                (got[k] - truth[k]).abs() < 1e-6 * truth.iter().cloned().fold(0.0, f64::max),
                "counter {}: {} vs {}",
                COUNTERS[k],
                got[k],
                truth[k]
            );
        }
    }

    /// Where the unconstrained optimum wants a negative cost, the fit keeps it at zero and
    /// still explains what it can.
    #[test]
    fn the_fit_never_prices_work_below_zero() {
        // Seconds fall as counter 1 grows: a negative cost would fit better.
        let runs: Vec<([u64; 9], f64)> = (1..20u64)
            .map(|i| {
                let mut c = [0u64; 9];
                c[0] = 1000 * i;
                c[1] = 500 * (20 - i);
                (c, 1e-6 * i as f64)
            })
            .collect();
        let got = fit(&runs);
        assert!(got.iter().all(|&x| x >= 0.0), "{got:?}");
        assert!((got[0] - 1.0).abs() < 0.05, "{got:?}");
    }
}
