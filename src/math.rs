//! Small dense linear algebra that glam lacks: symmetric 3x3 matrices in f64 and their
//! eigen-decomposition (cyclic Jacobi), plus a deterministic hash-based random source.
//!
//! Eigenvectors come out in a canonical form (eigenvalues descending, each vector's largest
//! component positive, right-handed basis) so that equal inputs give equal bytes downstream.

use glam::{DMat3, DVec3};

/// A symmetric 3x3 matrix stored as its upper triangle `[xx, yy, zz, xy, xz, yz]`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Sym3(pub [f64; 6]);

impl Sym3 {
    pub const ZERO: Sym3 = Sym3([0.0; 6]);
    pub const IDENTITY: Sym3 = Sym3([1.0, 1.0, 1.0, 0.0, 0.0, 0.0]);

    /// The outer product `v v^T`.
    pub fn outer(v: DVec3) -> Sym3 {
        Sym3([
            v.x * v.x,
            v.y * v.y,
            v.z * v.z,
            v.x * v.y,
            v.x * v.z,
            v.y * v.z,
        ])
    }

    pub fn from_mat(m: &DMat3) -> Sym3 {
        // Average the two off-diagonal halves so a slightly asymmetric product stays symmetric.
        Sym3([
            m.x_axis.x,
            m.y_axis.y,
            m.z_axis.z,
            0.5 * (m.y_axis.x + m.x_axis.y),
            0.5 * (m.z_axis.x + m.x_axis.z),
            0.5 * (m.z_axis.y + m.y_axis.z),
        ])
    }

    pub fn to_mat(&self) -> DMat3 {
        let [xx, yy, zz, xy, xz, yz] = self.0;
        DMat3::from_cols(
            DVec3::new(xx, xy, xz),
            DVec3::new(xy, yy, yz),
            DVec3::new(xz, yz, zz),
        )
    }

    /// `R diag(d) R^T` for an orthonormal basis given by its columns.
    pub fn from_eigen(basis: &DMat3, d: DVec3) -> Sym3 {
        let r = *basis;
        Sym3::from_mat(&(r * DMat3::from_diagonal(d) * r.transpose()))
    }

    pub fn add_scaled(&mut self, other: &Sym3, s: f64) {
        for i in 0..6 {
            self.0[i] += other.0[i] * s;
        }
    }

    pub fn scale(&self, s: f64) -> Sym3 {
        let mut out = *self;
        for v in &mut out.0 {
            *v *= s;
        }
        out
    }

    pub fn trace(&self) -> f64 {
        self.0[0] + self.0[1] + self.0[2]
    }

    /// The quadratic form `v^T M v`.
    pub fn quad(&self, v: DVec3) -> f64 {
        let [xx, yy, zz, xy, xz, yz] = self.0;
        xx * v.x * v.x
            + yy * v.y * v.y
            + zz * v.z * v.z
            + 2.0 * (xy * v.x * v.y + xz * v.x * v.z + yz * v.y * v.z)
    }

    /// The adjugate `det(M) M^-1` (cofactors; defined for singular `M` too). For an
    /// ellipsoid's SGGX matrix `S = R diag((l2 l3)^2, (l1 l3)^2, (l1 l2)^2) R^T` it is
    /// `(l1 l2 l3)^2 Q^-1`: the shape's `Q^-1` up to scale, without an eigen-decomposition.
    pub fn adjugate(&self) -> Sym3 {
        let [xx, yy, zz, xy, xz, yz] = self.0;
        Sym3([
            yy * zz - yz * yz,
            xx * zz - xz * xz,
            xx * yy - xy * xy,
            xz * yz - xy * zz,
            xy * yz - xz * yy,
            xy * xz - xx * yz,
        ])
    }

    pub fn det(&self) -> f64 {
        self.to_mat().determinant()
    }

    /// The mean over the unit sphere of `sqrt(d^T M d)` (M positive semi-definite): Carlson's
    /// `R_G` of the eigenvalues.
    pub fn sphere_mean_sqrt(&self) -> f64 {
        let (l, _) = self.eigen();
        carlson_rg(l.x, l.y, l.z)
    }

    /// Eigen-decomposition `M = V diag(lambda) V^T` by cyclic Jacobi rotations.
    ///
    /// Eigenvalues come sorted in descending order; the columns of `V` are canonical (see the
    /// module comment). Accurate to a few ulps of the largest eigenvalue, also for repeated
    /// eigenvalues, where any orthonormal basis of the eigenspace is a valid answer.
    #[allow(clippy::needless_range_loop)] // index form mirrors the textbook rotation
    pub fn eigen(&self) -> (DVec3, DMat3) {
        let mut a = [[0.0f64; 3]; 3];
        let [xx, yy, zz, xy, xz, yz] = self.0;
        a[0] = [xx, xy, xz];
        a[1] = [xy, yy, yz];
        a[2] = [xz, yz, zz];
        let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0f64]];
        for _sweep in 0..50 {
            let off = a[0][1].abs() + a[0][2].abs() + a[1][2].abs();
            let diag = a[0][0].abs() + a[1][1].abs() + a[2][2].abs();
            if off <= f64::EPSILON * 1e-3 * diag || off == 0.0 {
                break;
            }
            for (p, q) in [(0usize, 1usize), (0, 2), (1, 2)] {
                let apq = a[p][q];
                if apq == 0.0 {
                    continue;
                }
                // Rotation angle that annihilates a[p][q] (Golub & Van Loan, alg. 8.4.1).
                let theta = (a[q][q] - a[p][p]) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..3 {
                    let akp = a[k][p];
                    let akq = a[k][q];
                    a[k][p] = c * akp - s * akq;
                    a[k][q] = s * akp + c * akq;
                }
                for k in 0..3 {
                    let apk = a[p][k];
                    let aqk = a[q][k];
                    a[p][k] = c * apk - s * aqk;
                    a[q][k] = s * apk + c * aqk;
                }
                for row in &mut v {
                    let vkp = row[p];
                    let vkq = row[q];
                    row[p] = c * vkp - s * vkq;
                    row[q] = s * vkp + c * vkq;
                }
            }
        }
        let mut order = [0usize, 1, 2];
        let lambda = [a[0][0], a[1][1], a[2][2]];
        order.sort_by(|&i, &j| lambda[j].total_cmp(&lambda[i]).then(i.cmp(&j)));
        let mut cols = [DVec3::ZERO; 3];
        for (c, &i) in order.iter().enumerate() {
            cols[c] = canonical_sign(DVec3::new(v[0][i], v[1][i], v[2][i]).normalize());
        }
        // Keep the basis right-handed by recomputing the last axis.
        cols[2] = cols[0].cross(cols[1]).normalize();
        (
            DVec3::new(lambda[order[0]], lambda[order[1]], lambda[order[2]]),
            DMat3::from_cols(cols[0], cols[1], cols[2]),
        )
    }
}

/// Flip `v` so that its component of largest magnitude is positive (ties: the first one).
pub fn canonical_sign(v: DVec3) -> DVec3 {
    let a = v.abs();
    let c = if a.x >= a.y && a.x >= a.z {
        v.x
    } else if a.y >= a.z {
        v.y
    } else {
        v.z
    };
    if c < 0.0 { -v } else { v }
}

/// Carlson's symmetric elliptic integral of the first kind, `R_F(x, y, z)` for `x, y, z >= 0`
/// with at most one zero (Carlson 1995, duplication theorem and a fifth-order series; relative
/// error about `tol^6`, here under 1e-15).
pub fn carlson_rf(x: f64, y: f64, z: f64) -> f64 {
    let (mut x, mut y, mut z) = (x, y, z);
    const TOL: f64 = 2.5e-3;
    loop {
        let (sx, sy, sz) = (x.sqrt(), y.sqrt(), z.sqrt());
        let lambda = sx * (sy + sz) + sy * sz;
        x = 0.25 * (x + lambda);
        y = 0.25 * (y + lambda);
        z = 0.25 * (z + lambda);
        let mean = (x + y + z) / 3.0;
        let (dx, dy, dz) = ((mean - x) / mean, (mean - y) / mean, (mean - z) / mean);
        if dx.abs().max(dy.abs()).max(dz.abs()) <= TOL || !mean.is_finite() {
            let e2 = dx * dy - dz * dz;
            let e3 = dx * dy * dz;
            return (1.0 + (e2 / 24.0 - 0.1 - 3.0 / 44.0 * e3) * e2 + e3 / 14.0) / mean.sqrt();
        }
    }
}

/// Carlson's symmetric elliptic integral of the second kind, `R_D(x, y, z) = R_J(x, y, z, z)`,
/// for `x, y >= 0` (at most one zero) and `z > 0`.
pub fn carlson_rd(x: f64, y: f64, z: f64) -> f64 {
    let (mut x, mut y, mut z) = (x, y, z);
    const TOL: f64 = 1.5e-3;
    let (mut sum, mut fac) = (0.0, 1.0);
    loop {
        let (sx, sy, sz) = (x.sqrt(), y.sqrt(), z.sqrt());
        let lambda = sx * (sy + sz) + sy * sz;
        sum += fac / (sz * (z + lambda));
        fac *= 0.25;
        x = 0.25 * (x + lambda);
        y = 0.25 * (y + lambda);
        z = 0.25 * (z + lambda);
        let mean = 0.2 * (x + y + 3.0 * z);
        let (dx, dy, dz) = ((mean - x) / mean, (mean - y) / mean, (mean - z) / mean);
        if dx.abs().max(dy.abs()).max(dz.abs()) <= TOL || !mean.is_finite() {
            let (c1, c2, c3, c4) = (3.0 / 14.0, 1.0 / 6.0, 9.0 / 22.0, 3.0 / 26.0);
            let (c5, c6) = (0.25 * c3, 1.5 * c4);
            let ea = dx * dy;
            let eb = dz * dz;
            let ec = ea - eb;
            let ed = ea - 6.0 * eb;
            let ee = ed + ec + ec;
            let series = 1.0
                + ed * (-c1 + c5 * ed - c6 * dz * ee)
                + dz * (c2 * ee + dz * (-c3 * ec + dz * c4 * ea));
            return 3.0 * sum + fac * series / (mean * mean.sqrt());
        }
    }
}

/// Carlson's `R_G(x, y, z)` for `x, y, z >= 0`: the mean over the unit sphere of
/// `sqrt(x d1^2 + y d2^2 + z d3^2)`. `2 R_G = z R_F - (x - z)(y - z) R_D / 3 + sqrt(xy / z)`,
/// with `z` the middle argument so the product term does not cancel.
pub fn carlson_rg(x: f64, y: f64, z: f64) -> f64 {
    let mut v = [x.max(0.0), y.max(0.0), z.max(0.0)];
    v.sort_by(f64::total_cmp);
    let (x, z, y) = (v[0], v[1], v[2]);
    if z == 0.0 {
        return 0.5 * y.sqrt();
    }
    0.5 * (z * carlson_rf(x, y, z) - (x - z) * (y - z) * carlson_rd(x, y, z) / 3.0
        + (x * y / z).sqrt())
}

/// Ray/triangle intersection (Möller–Trumbore, two-sided) in f64: `(t, b1, b2)`.
/// `x.floor()` without a library call: the x86-64 baseline has no rounding instruction, so
/// `f64::floor` is a call into compiler-builtins, a few percent of a render's time in the walk.
/// The same value for every input (NaN, infinities and integers beyond 2^52 as they are), but
/// for the sign of a zero result (`floor(-0.0)` is `0.0` here).
#[inline]
pub fn floor(x: f64) -> f64 {
    // (NaN fails the comparison and is returned as it is.)
    if x.abs() >= 4.0e15 || x.is_nan() {
        return x;
    }
    let t = x as i64 as f64;
    if t > x { t - 1.0 } else { t }
}

/// `x.ceil()` as `floor` does it (the sign of a zero result aside).
#[inline]
pub fn ceil(x: f64) -> f64 {
    -floor(-x)
}

#[inline]
pub fn triangle_hit(
    v: [DVec3; 3],
    o: DVec3,
    d: DVec3,
    t_min: f64,
    t_max: f64,
) -> Option<(f64, f64, f64)> {
    let e1 = v[1] - v[0];
    let e2 = v[2] - v[0];
    let p = d.cross(e2);
    let det = e1.dot(p);
    if det == 0.0 || !det.is_finite() {
        return None;
    }
    let inv = 1.0 / det;
    let s = o - v[0];
    let b1 = s.dot(p) * inv;
    if !(0.0..=1.0).contains(&b1) {
        return None;
    }
    let q = s.cross(e1);
    let b2 = d.dot(q) * inv;
    if b2 < 0.0 || b1 + b2 > 1.0 {
        return None;
    }
    let t = e2.dot(q) * inv;
    (t > t_min && t < t_max).then_some((t, b1, b2))
}

/// SplitMix64: a tiny, well-mixed generator for deterministic fixtures and per-item seeds.
#[derive(Debug, Clone)]
pub struct Rng(pub u64);

impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[0, 1)` with 53 random bits.
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next_f64()
    }

    /// A uniformly distributed unit vector.
    pub fn unit_vector(&mut self) -> DVec3 {
        let z = self.range(-1.0, 1.0);
        let phi = self.range(0.0, std::f64::consts::TAU);
        let r = (1.0 - z * z).max(0.0).sqrt();
        DVec3::new(r * phi.cos(), r * phi.sin(), z)
    }
}

/// Directions for error measurement: a spherical Fibonacci set over the upper hemisphere
/// (apparent surfaces are symmetric, `sigma(w) = sigma(-w)`).
pub fn hemisphere_directions(count: usize) -> Vec<DVec3> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..count)
        .map(|i| {
            let z = 1.0 - (i as f64 + 0.5) / count as f64;
            let r = (1.0 - z * z).sqrt();
            let phi = golden * i as f64;
            DVec3::new(r * phi.cos(), r * phi.sin(), z)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floor_and_ceil_match_the_library_ones() {
        let mut rng = Rng::new(3);
        let mut xs = vec![
            0.0,
            -0.5,
            0.5,
            -1.0,
            1.0,
            2.0 - 1e-16,
            -1e-300,
            4.0e15 - 0.5,
            -4.0e15 + 0.5,
        ];
        xs.extend([
            5e15,
            -9e18,
            1e300,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::MAX,
            f64::MIN,
        ]);
        for _ in 0..10000 {
            let e = rng.range(-20.0, 50.0);
            xs.push(rng.range(-1.0, 1.0) * e.exp2());
        }
        for x in xs {
            assert_eq!(floor(x), x.floor(), "floor {x}");
            assert_eq!(ceil(x), x.ceil(), "ceil {x}");
        }
        assert!(floor(f64::NAN).is_nan() && ceil(f64::NAN).is_nan());
    }

    #[test]
    fn carlson_integrals_match_published_values() {
        // Carlson (1995), "Numerical computation of real or complex elliptic integrals", table.
        let cases: [(f64, f64); 5] = [
            (carlson_rf(1.0, 2.0, 0.0), 1.311_028_777_146_1),
            (carlson_rf(2.0, 3.0, 4.0), 0.584_082_841_677_15),
            (carlson_rd(0.0, 2.0, 1.0), 1.797_210_352_103_4),
            (carlson_rd(2.0, 3.0, 4.0), 0.165_105_272_942_61),
            (carlson_rg(2.0, 3.0, 4.0), 1.725_503_028_069_2),
        ];
        for (got, want) in cases {
            assert!((got - want).abs() < 1e-12 * want, "{got} vs {want}");
        }
        // R_G(x, x, x) = sqrt(x), and arguments a million apart (the flattest ellipsoids).
        assert!((carlson_rg(4.0, 4.0, 4.0) - 2.0).abs() < 1e-14);
        assert!(carlson_rg(1e-6, 1.0, 1e6).is_finite());
        // Degenerate: a flat disc |d3| has mean 1/2; a needle sqrt(1 - d1^2) has mean pi/4.
        assert!((carlson_rg(0.0, 0.0, 1.0) - 0.5).abs() < 1e-15);
        assert!((carlson_rg(0.0, 1.0, 1.0) - std::f64::consts::FRAC_PI_4).abs() < 1e-14);
    }

    fn random_rotation(rng: &mut Rng) -> DMat3 {
        let a = rng.unit_vector();
        let mut b = rng.unit_vector();
        b = (b - a * a.dot(b)).normalize();
        DMat3::from_cols(a, b, a.cross(b))
    }

    fn check(m: &Sym3, tol: f64) {
        let (lambda, v) = m.eigen();
        // Orthonormal, right-handed.
        let vtv = v.transpose() * v;
        for i in 0..3 {
            for j in 0..3 {
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((vtv.col(j)[i] - want).abs() < 1e-12, "V^T V = {vtv:?}");
            }
        }
        assert!((v.determinant() - 1.0).abs() < 1e-12);
        // Reconstruction against the input, the reference being the matrix itself.
        let back = Sym3::from_eigen(&v, lambda);
        let scale = m.0.iter().fold(1e-300f64, |s, x| s.max(x.abs()));
        for i in 0..6 {
            assert!(
                (back.0[i] - m.0[i]).abs() <= tol * scale,
                "reconstruction of {m:?} gives {back:?}"
            );
        }
        assert!(lambda.x >= lambda.y && lambda.y >= lambda.z);
        // Each column is an eigenvector: M v = lambda v.
        for (i, l) in [lambda.x, lambda.y, lambda.z].into_iter().enumerate() {
            let c = v.col(i);
            let mv = m.to_mat() * c;
            assert!(
                (mv - c * l).length() <= tol * scale,
                "M v != lambda v for {m:?}"
            );
        }
    }

    #[test]
    fn eigen_random_matrices_reconstruct() {
        let mut rng = Rng::new(7);
        for _ in 0..2000 {
            let r = random_rotation(&mut rng);
            let d = DVec3::new(
                rng.range(-3.0, 3.0),
                rng.range(-3.0, 3.0),
                rng.range(-3.0, 3.0),
            );
            check(&Sym3::from_eigen(&r, d), 1e-12);
        }
    }

    #[test]
    fn eigen_degenerate_matrices() {
        let mut rng = Rng::new(11);
        check(&Sym3::ZERO, 1e-12);
        check(&Sym3::IDENTITY, 1e-12);
        for _ in 0..500 {
            let r = random_rotation(&mut rng);
            let a = rng.range(0.0, 2.0);
            // Repeated eigenvalues, rank one and rank two, and tiny spreads.
            for d in [
                DVec3::new(a, a, 0.0),
                DVec3::new(a, 0.0, 0.0),
                DVec3::new(a, a, a),
                DVec3::new(a, a * (1.0 + 1e-9), a),
                DVec3::new(1e-12, 0.0, a),
            ] {
                check(&Sym3::from_eigen(&r, d), 1e-12);
            }
        }
    }

    #[test]
    fn eigen_of_known_matrix() {
        // [[2,1,0],[1,2,0],[0,0,5]] has eigenvalues 5, 3, 1 (computed by hand).
        let m = Sym3([2.0, 2.0, 5.0, 1.0, 0.0, 0.0]);
        let (l, v) = m.eigen();
        assert!((l - DVec3::new(5.0, 3.0, 1.0)).length() < 1e-13);
        assert!((v.col(0) - DVec3::Z).length() < 1e-13);
        let s = std::f64::consts::FRAC_1_SQRT_2;
        assert!((v.col(1) - DVec3::new(s, s, 0.0)).length() < 1e-13);
    }

    #[test]
    fn rng_is_uniform_enough() {
        // Mean of U(0,1) is 1/2 with standard error 1/sqrt(12 n); 6 sigma bound.
        let mut rng = Rng::new(3);
        let n = 100_000;
        let mean = (0..n).map(|_| rng.next_f64()).sum::<f64>() / n as f64;
        assert!((mean - 0.5).abs() < 6.0 / (12.0 * n as f64).sqrt());
    }
}
