//! The micro-primitive of a voxel: an ellipsoid with orthonormal basis `R` and half-lengths
//! `l1, l2, l3` (DESIGN.md, "The texel model"; paper §3.1). It has no size or position; it only
//! shapes how the geometry inside a voxel blocks and reflects light.
//!
//! Forms used across vtex, all for the same ellipsoid:
//! - `A = Q^-1 = R diag(l^2) R^T` (the paper's filtering quantity, §3.3),
//! - `S = R diag((l2 l3)^2, (l1 l3)^2, (l1 l2)^2) R^T`, the SGGX matrix (Heitz et al. 2015),
//! - the apparent surface `S(w) = pi sqrt(det A) sqrt(w^T Q w) = pi sqrt(w^T S w)`.
//!
//! Ellipsoids are kept *normalised*: the mean apparent surface over the three principal axes is 1,
//! `pi (l2 l3 + l1 l3 + l1 l2) / 3 = 1`, so that `sigma(w) = S(w)` modulates a density by direction.

use crate::math::Sym3;
use glam::{DMat3, DQuat, DVec3, Quat, Vec3};
use std::f64::consts::PI;

/// The smallest projected area kept along a principal axis, relative to the largest. It bounds
/// the length ratio of a perfectly flat or perfectly thin primitive at `1 / MIN_AREA_RATIO`.
pub const MIN_AREA_RATIO: f64 = 1e-3;

/// An ellipsoid micro-primitive in double precision (for computation; files store f32).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ellipsoid {
    /// Columns are the principal axes `e1, e2, e3`.
    pub basis: DMat3,
    /// Half-lengths along `e1, e2, e3`.
    pub lengths: DVec3,
}

impl Ellipsoid {
    /// The normalised sphere: isotropic occlusion, `sigma(w) = 1` in every direction.
    pub fn sphere() -> Ellipsoid {
        Ellipsoid {
            basis: DMat3::IDENTITY,
            lengths: DVec3::splat((1.0 / PI).sqrt()),
        }
    }

    /// Scale the lengths so that `pi (l2 l3 + l1 l3 + l1 l2) / 3 = 1`.
    pub fn normalised(self) -> Ellipsoid {
        let l = self.lengths;
        let pairs = l.y * l.z + l.x * l.z + l.x * l.y;
        if !(pairs > 0.0 && pairs.is_finite()) {
            return Ellipsoid::sphere();
        }
        let k = (3.0 / (PI * pairs)).sqrt();
        Ellipsoid {
            basis: self.basis,
            lengths: l * k,
        }
    }

    /// The ellipsoid whose apparent surface along each principal axis `e_i` (the columns of
    /// `basis`) is `pi p_i`, not normalised. Areas under `MIN_AREA_RATIO * max` are raised to it,
    /// which keeps flat and needle-like primitives finite.
    ///
    /// Solves `l2 l3 = p1, l1 l3 = p2, l1 l2 = p3`: `l1 = sqrt(p2 p3 / p1)` and so on.
    pub fn from_axis_areas(basis: DMat3, p: DVec3) -> Ellipsoid {
        let max = p.max_element();
        if !(max > 0.0 && max.is_finite()) {
            return Ellipsoid::sphere();
        }
        let p = p.max(DVec3::splat(MIN_AREA_RATIO * max));
        let lengths = DVec3::new(
            (p.y * p.z / p.x).sqrt(),
            (p.x * p.z / p.y).sqrt(),
            (p.x * p.y / p.z).sqrt(),
        );
        Ellipsoid { basis, lengths }
    }

    /// The ellipsoid of an inverse quadratic form `A = Q^-1 = R L^2 R^T`, not normalised. Squared
    /// lengths under `MIN_AREA_RATIO^2` of the largest are raised to it.
    pub fn from_q_inv(a: &Sym3) -> Ellipsoid {
        let (lambda, basis) = a.eigen();
        if !(lambda.x > 0.0 && lambda.x.is_finite()) {
            return Ellipsoid::sphere();
        }
        let l2 = lambda.max(DVec3::splat(lambda.x * MIN_AREA_RATIO * MIN_AREA_RATIO));
        Ellipsoid {
            basis,
            lengths: DVec3::new(l2.x.sqrt(), l2.y.sqrt(), l2.z.sqrt()),
        }
    }

    /// The ellipsoid of an SGGX matrix `S`, not normalised. The eigenvalues of `S` are the squared
    /// apparent surfaces (over pi) along its eigenvectors.
    pub fn from_sggx(s: &Sym3) -> Ellipsoid {
        let (lambda, basis) = s.eigen();
        let p = lambda.max(DVec3::ZERO);
        Ellipsoid::from_axis_areas(basis, DVec3::new(p.x.sqrt(), p.y.sqrt(), p.z.sqrt()))
    }

    /// The apparent surfaces over pi along the principal axes, `(l2 l3, l1 l3, l1 l2)`.
    pub fn axis_areas(&self) -> DVec3 {
        let l = self.lengths;
        DVec3::new(l.y * l.z, l.x * l.z, l.x * l.y)
    }

    /// `A = Q^-1 = R diag(l^2) R^T`.
    pub fn q_inv(&self) -> Sym3 {
        Sym3::from_eigen(&self.basis, self.lengths * self.lengths)
    }

    /// The SGGX matrix `S = R diag((l2 l3)^2, (l1 l3)^2, (l1 l2)^2) R^T`.
    pub fn sggx(&self) -> Sym3 {
        let l = self.lengths;
        let d = DVec3::new(l.y * l.z, l.x * l.z, l.x * l.y);
        Sym3::from_eigen(&self.basis, d * d)
    }

    /// The apparent surface seen along unit `w`: `pi sqrt(w^T S w)`; equal to `sigma(w)` for a
    /// normalised ellipsoid.
    pub fn projected_area(&self, w: DVec3) -> f64 {
        PI * self.sggx().quad(w).max(0.0).sqrt()
    }

    /// The apparent surface averaged over all directions (a quarter of the surface area, by
    /// Cauchy's formula): `pi R_G` of the eigenvalues of `S`, since `R_G(x, y, z)` is the mean
    /// of `sqrt(x d1^2 + y d2^2 + z d3^2)` over the sphere. Unlike the normalisation's mean over
    /// the three principal axes it does not depend on how directions are chosen, so it is what
    /// filtering conserves.
    pub fn mean_projected_area(&self) -> f64 {
        let a = self.axis_areas();
        PI * crate::math::carlson_rg(a.x * a.x, a.y * a.y, a.z * a.z)
    }

    /// The paper's normal distribution (§3.3.2), `f_Q(N) = det(Q^-1) / (N^T Q^-1 N)^2`.
    pub fn ndf(&self, n: DVec3) -> f64 {
        let a = self.q_inv();
        let d = a.quad(n);
        a.det() / (d * d)
    }

    /// Length ratio longest / shortest: 1 for a sphere, large for discs and needles.
    pub fn anisotropy(&self) -> f64 {
        self.lengths.max_element() / self.lengths.min_element()
    }

    /// The stored form: a unit quaternion (w >= 0) and f32 lengths.
    pub fn to_stored(&self) -> StoredEllipsoid {
        let q = DQuat::from_mat3(&self.basis).normalize();
        let q = if q.w < 0.0 { -q } else { q };
        StoredEllipsoid {
            rotation: [q.x as f32, q.y as f32, q.z as f32, q.w as f32],
            lengths: [
                self.lengths.x as f32,
                self.lengths.y as f32,
                self.lengths.z as f32,
            ],
        }
    }
}

/// An ellipsoid as stored in files: rotation quaternion `[x, y, z, w]` and half-lengths.
#[derive(Debug, Clone, Copy, PartialEq, bincode::Encode, bincode::Decode)]
pub struct StoredEllipsoid {
    pub rotation: [f32; 4],
    pub lengths: [f32; 3],
}

impl StoredEllipsoid {
    pub fn to_ellipsoid(&self) -> Ellipsoid {
        let q = Quat::from_array(self.rotation).as_dquat().normalize();
        let l = Vec3::from_array(self.lengths).as_dvec3();
        Ellipsoid {
            basis: DMat3::from_quat(q),
            lengths: l,
        }
    }

    /// Whether the stored values are usable: finite, positive lengths and a non-zero quaternion.
    pub fn is_valid(&self) -> bool {
        let q_len2: f32 = self.rotation.iter().map(|x| x * x).sum();
        self.rotation.iter().all(|x| x.is_finite())
            && (q_len2 - 1.0).abs() < 1e-3
            && self.lengths.iter().all(|l| l.is_finite() && *l > 0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Rng;

    fn random_ellipsoid(rng: &mut Rng) -> Ellipsoid {
        let a = rng.unit_vector();
        let b = (rng.unit_vector() - a * a.dot(rng.unit_vector())).normalize();
        let b = (b - a * a.dot(b)).normalize();
        Ellipsoid {
            basis: DMat3::from_cols(a, b, a.cross(b)),
            lengths: DVec3::new(
                rng.range(0.05, 2.0),
                rng.range(0.05, 2.0),
                rng.range(0.05, 2.0),
            ),
        }
        .normalised()
    }

    /// Projected area of an ellipsoid by brute force: the area of its shadow on the plane
    /// orthogonal to `w`, from the 2x2 quadratic form of the silhouette (independent formula).
    fn shadow_area(e: &Ellipsoid, w: DVec3) -> f64 {
        // Silhouette of x^T Q x = 1 projected along w: area = pi / sqrt(det(Q_perp)) where Q_perp
        // is the Schur complement of Q in the basis (u, v, w).
        let q = e.q_inv().to_mat().inverse();
        let u = w.any_orthonormal_vector();
        let v = w.cross(u);
        let b = DMat3::from_cols(u, v, w);
        let m = b.transpose() * q * b;
        let (a, bb, c) = (m.x_axis.x, m.y_axis.x, m.y_axis.y);
        let (d, f, g) = (m.z_axis.x, m.z_axis.y, m.z_axis.z);
        let s11 = a - d * d / g;
        let s12 = bb - d * f / g;
        let s22 = c - f * f / g;
        PI / (s11 * s22 - s12 * s12).sqrt()
    }

    #[test]
    fn projected_area_matches_shadow_area() {
        let mut rng = Rng::new(1);
        for _ in 0..500 {
            let e = random_ellipsoid(&mut rng);
            let w = rng.unit_vector();
            let got = e.projected_area(w);
            let want = shadow_area(&e, w);
            assert!((got - want).abs() < 1e-9 * want, "{got} vs {want}");
        }
    }

    #[test]
    fn mean_projected_area_is_the_mean_over_the_sphere() {
        // Independent: the mean of `projected_area` over a Fibonacci sphere of 40,000 points.
        let n = 40_000;
        let dirs: Vec<DVec3> = (0..n)
            .map(|i| {
                let z = 1.0 - (2.0 * i as f64 + 1.0) / n as f64;
                let r = (1.0 - z * z).sqrt();
                let phi = i as f64 * PI * (3.0 - 5f64.sqrt());
                DVec3::new(r * phi.cos(), r * phi.sin(), z)
            })
            .collect();
        let mut rng = Rng::new(9);
        let mut cases: Vec<Ellipsoid> = (0..50).map(|_| random_ellipsoid(&mut rng)).collect();
        // The flattest disc and thinnest needle the floor allows.
        cases.push(Ellipsoid::from_axis_areas(
            DMat3::IDENTITY,
            DVec3::new(1.0, 1e-3, 1e-3),
        ));
        cases.push(Ellipsoid::from_axis_areas(
            DMat3::IDENTITY,
            DVec3::new(1.0, 1.0, 1e-3),
        ));
        for e in cases {
            let want = dirs.iter().map(|&w| e.projected_area(w)).sum::<f64>() / n as f64;
            let got = e.mean_projected_area();
            assert!((got - want).abs() < 2e-4 * want, "{got} vs {want}");
        }
        // The sphere: pi r^2 exactly; a flat disc of area A: A / 2.
        assert!((Ellipsoid::sphere().mean_projected_area() - 1.0).abs() < 1e-14);
    }

    #[test]
    fn normalisation_mean_axis_area_is_one() {
        let mut rng = Rng::new(2);
        for _ in 0..200 {
            let e = random_ellipsoid(&mut rng);
            let mean: f64 = (0..3)
                .map(|i| e.projected_area(e.basis.col(i)))
                .sum::<f64>()
                / 3.0;
            assert!((mean - 1.0).abs() < 1e-12);
        }
        let s = Ellipsoid::sphere();
        assert!((s.projected_area(DVec3::new(0.6, 0.0, 0.8)) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn round_trips_through_q_inv_and_sggx() {
        let mut rng = Rng::new(3);
        for _ in 0..300 {
            let e = random_ellipsoid(&mut rng);
            for back in [
                Ellipsoid::from_q_inv(&e.q_inv()),
                Ellipsoid::from_sggx(&e.sggx()),
            ] {
                for _ in 0..4 {
                    let w = rng.unit_vector();
                    let (a, b) = (e.projected_area(w), back.projected_area(w));
                    assert!((a - b).abs() < 1e-9, "{a} vs {b}");
                }
            }
        }
    }

    #[test]
    fn the_adjugate_of_s_is_q_inv_up_to_scale() {
        // adj(S) = (l1 l2 l3)^2 Q^-1 for S = R diag((l2 l3)^2, ...) R^T: the renderer's shading
        // blend relies on it.
        let mut rng = Rng::new(8);
        for _ in 0..300 {
            let e = random_ellipsoid(&mut rng);
            let k = (e.lengths.x * e.lengths.y * e.lengths.z).powi(2);
            let (adj, q) = (e.sggx().adjugate(), e.q_inv().scale(k));
            for i in 0..6 {
                assert!(
                    (adj.0[i] - q.0[i]).abs() < 1e-9 * (1.0 + q.0[i].abs()),
                    "{adj:?} vs {q:?}"
                );
            }
        }
    }

    #[test]
    fn axis_areas_are_reproduced() {
        let p = DVec3::new(1.0, 0.5, 0.25);
        let e = Ellipsoid::from_axis_areas(DMat3::IDENTITY, p);
        let got = DVec3::new(
            e.projected_area(DVec3::X),
            e.projected_area(DVec3::Y),
            e.projected_area(DVec3::Z),
        );
        assert!((got - p * PI).length() < 1e-12, "{got} vs {p} pi");
        assert!((e.axis_areas() - p).length() < 1e-12);
        // Normalised: proportional to p, with mean 1.
        let n = e.normalised();
        let got = DVec3::new(
            n.projected_area(DVec3::X),
            n.projected_area(DVec3::Y),
            n.projected_area(DVec3::Z),
        );
        let want = p * (3.0 / (p.x + p.y + p.z));
        assert!((got - want).length() < 1e-12, "{got} vs {want}");
    }

    #[test]
    fn sggx_ndf_matches_paper_ndf() {
        // D(m) = 1 / (pi sqrt(det S) (m^T S^-1 m)^2) must be proportional to f_Q(m).
        let mut rng = Rng::new(4);
        for _ in 0..100 {
            let e = random_ellipsoid(&mut rng);
            let s = e.sggx().to_mat();
            let s_inv = Sym3::from_mat(&s.inverse());
            let ratio = |m: DVec3| {
                let d = 1.0 / (PI * s.determinant().sqrt() * s_inv.quad(m).powi(2));
                d / e.ndf(m)
            };
            let r0 = ratio(rng.unit_vector());
            for _ in 0..5 {
                let r = ratio(rng.unit_vector());
                assert!((r - r0).abs() < 1e-8 * r0.abs());
            }
        }
    }

    #[test]
    fn stored_form_round_trips() {
        let mut rng = Rng::new(5);
        for _ in 0..200 {
            let e = random_ellipsoid(&mut rng);
            let back = e.to_stored().to_ellipsoid();
            for _ in 0..4 {
                let w = rng.unit_vector();
                let (a, b) = (e.projected_area(w), back.projected_area(w));
                // f32 storage: relative error of a few 1e-7 per component.
                assert!((a - b).abs() < 1e-5 * a.max(1e-3), "{a} vs {b}");
            }
            assert!(e.to_stored().is_valid());
        }
    }
}
