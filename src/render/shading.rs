//! Local reflectance: Phong on opaque surfaces, and on the ellipsoid micro-primitive integrated
//! over its apparent surface seen from the eye, divided by that surface (paper §3.2).
//!
//! The ellipsoid `x^T A^-1 x = 1` is the image of the unit sphere under `M` with `M M^T = A`
//! (Cholesky). Seen along `v`, uniform points of the projected ellipse are, by affinity, uniform
//! points of the unit disk facing `v' = M^-1 v` in sphere space; each lifts to the visible
//! hemisphere point `y` and the surface normal there is `n = normalize(M^-T y)`. Self-shadowing
//! ("phases of the moon") drops the points with `n . l <= 0`.
//!
//! Two quadratures of that integral:
//! - `reflectance_numerical`: the paper's method — a uniform grid over the bounding square of
//!   the projected disk, the points inside, half of them, each with its symmetric point;
//! - `reflectance_fast` (used by the renderer): a fixed table of 16 points (8 on a golden-angle
//!   spiral of equal-area radii in one half of the disk, plus their symmetric points); against
//!   the numerical method it differs by 0.005 on average and 0.053 at worst (diffuse, kd = 1).

use crate::math::Sym3;
use glam::{DMat3, DVec3};

/// Phong coefficients of a surface or a texel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhongParams {
    pub kd: f64,
    pub ks: f64,
    pub shininess: f64,
}

/// Phong on one surface element with unit normal `n`, unit directions to the viewer `v` and to
/// the light `l`: `kd (n.l) + ks (r.v)^e`, zero when the light is behind the element.
#[inline]
pub fn phong(n: DVec3, v: DVec3, l: DVec3, p: &PhongParams) -> f64 {
    let nl = n.dot(l);
    if nl <= 0.0 {
        return 0.0;
    }
    let mut f = p.kd * nl;
    if p.ks > 0.0 {
        let r = n * (2.0 * nl) - l;
        let rv = r.dot(v);
        if rv > 0.0 {
            f += p.ks * rv.powf(p.shininess);
        }
    }
    f
}

/// Lower-triangular `M` with `M M^T = A` (A symmetric positive definite), or `None`.
pub fn cholesky(a: &Sym3) -> Option<DMat3> {
    let [xx, yy, zz, xy, xz, yz] = a.0;
    let positive = |x: f64| x > 0.0 && x.is_finite();
    let l00 = xx.sqrt();
    if !positive(l00) {
        return None;
    }
    let l10 = xy / l00;
    let l20 = xz / l00;
    let d1 = yy - l10 * l10;
    if !positive(d1) {
        return None;
    }
    let l11 = d1.sqrt();
    let l21 = (yz - l20 * l10) / l11;
    let d2 = zz - l20 * l20 - l21 * l21;
    if !positive(d2) {
        return None;
    }
    let l22 = d2.sqrt();
    // Columns of the lower-triangular matrix.
    Some(DMat3::from_cols(
        DVec3::new(l00, l10, l20),
        DVec3::new(0.0, l11, l21),
        DVec3::new(0.0, 0.0, l22),
    ))
}

/// The frame of the visible disk: `M`, `M^-T`, and an orthonormal basis `(e1, e2, z)` of sphere
/// space with `z` toward the viewer.
struct DiskFrame {
    m_inv_t: DMat3,
    e1: DVec3,
    e2: DVec3,
    z: DVec3,
}

fn disk_frame(a: &Sym3, v: DVec3) -> Option<DiskFrame> {
    let m = cholesky(a)?;
    let m_inv = m.inverse();
    let z = (m_inv * v).normalize_or_zero();
    if z == DVec3::ZERO {
        return None;
    }
    let e1 = z.any_orthonormal_vector();
    let e2 = z.cross(e1);
    Some(DiskFrame {
        m_inv_t: m_inv.transpose(),
        e1,
        e2,
        z,
    })
}

impl DiskFrame {
    #[inline]
    fn normal(&self, a: f64, b: f64) -> DVec3 {
        let c = (1.0 - a * a - b * b).max(0.0).sqrt();
        (self.m_inv_t * (self.e1 * a + self.e2 * b + self.z * c)).normalize()
    }
}

/// The paper's quadrature with a `grid x grid` lattice over the bounding square of the disk
/// (only the half `a >= 0` is enumerated; the symmetric point `(-a, -b)` comes with each).
/// `a` is the ellipsoid's `Q^-1` in the frame of `v` and `l` (any scale).
pub fn reflectance_numerical(a: &Sym3, v: DVec3, l: DVec3, p: &PhongParams, grid: usize) -> f64 {
    let Some(frame) = disk_frame(a, v) else {
        return 0.0;
    };
    let mut sum = 0.0;
    let mut count = 0usize;
    let h = 2.0 / grid as f64;
    for i in 0..grid / 2 {
        let x = (i as f64 + 0.5) * h;
        for j in 0..grid {
            let y = -1.0 + (j as f64 + 0.5) * h;
            if x * x + y * y >= 1.0 {
                continue;
            }
            sum += phong(frame.normal(x, y), v, l, p) + phong(frame.normal(-x, -y), v, l, p);
            count += 2;
        }
    }
    if count == 0 { 0.0 } else { sum / count as f64 }
}

/// Number of points the fast quadrature enumerates in the half disk `a >= 0`.
pub const FAST_HALF_POINTS: usize = 8;

/// The fast quadrature's half-disk points: equal-area radii `sqrt((k + 1/2) / 8)` at
/// golden-ratio angles folded into `[-pi/2, pi/2]` (a low-discrepancy set); the symmetric points
/// complete the disk.
static FAST_TABLE: std::sync::LazyLock<[(f64, f64); FAST_HALF_POINTS]> =
    std::sync::LazyLock::new(|| {
        let golden = (5f64.sqrt() - 1.0) / 2.0;
        let mut t = [(0.0, 0.0); FAST_HALF_POINTS];
        for (k, p) in t.iter_mut().enumerate() {
            let r = ((k as f64 + 0.5) / FAST_HALF_POINTS as f64).sqrt();
            let theta = std::f64::consts::PI * ((k as f64 * golden).fract() - 0.5);
            *p = (r * theta.cos(), r * theta.sin());
        }
        t
    });

/// The renderer's quadrature: 16 fixed points (see the module comment).
pub fn reflectance_fast(a: &Sym3, v: DVec3, l: DVec3, p: &PhongParams) -> f64 {
    let Some(frame) = disk_frame(a, v) else {
        return 0.0;
    };
    let mut sum = 0.0;
    for &(x, y) in FAST_TABLE.iter() {
        sum += phong(frame.normal(x, y), v, l, p) + phong(frame.normal(-x, -y), v, l, p);
    }
    sum / (2 * FAST_HALF_POINTS) as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ellipsoid::Ellipsoid;
    use crate::math::Rng;
    use std::f64::consts::PI;

    fn random_shape(rng: &mut Rng) -> Sym3 {
        let a = rng.unit_vector();
        let b = rng.unit_vector().cross(a).normalize();
        let basis = DMat3::from_cols(a, b, a.cross(b));
        let p = match rng.next_u64() % 3 {
            0 => DVec3::new(1.0, 0.02, 0.02),
            1 => DVec3::new(1.0, 1.0, 0.02),
            _ => DVec3::new(
                rng.range(0.05, 1.0),
                rng.range(0.05, 1.0),
                rng.range(0.05, 1.0),
            ),
        };
        Ellipsoid::from_axis_areas(basis, p).normalised().q_inv()
    }

    #[test]
    fn sphere_reflectance_matches_the_lambert_sphere() {
        // A diffuse sphere seen along v and lit along l (phase angle g): the mean of (n.l)+
        // over the visible hemisphere weighted by n.v is 2 (sin g + (pi - g) cos g) / (3 pi),
        // the Lambert sphere's phase law (2/3 at full phase, g = 0).
        let p = PhongParams {
            kd: 1.0,
            ks: 0.0,
            shininess: 1.0,
        };
        for g in [0.0f64, 0.5, 1.0, 2.0, 3.0] {
            let v = DVec3::Z;
            let l = DVec3::new(g.sin(), 0.0, g.cos());
            let want = 2.0 * (g.sin() + (PI - g) * g.cos()) / (3.0 * PI);
            let got = reflectance_numerical(&Sym3::IDENTITY, v, l, &p, 400);
            assert!((got - want).abs() < 2e-3, "phase {g}: {got} vs {want}");
        }
    }

    #[test]
    fn flat_disk_lit_head_on_reflects_kd() {
        let p = PhongParams {
            kd: 0.8,
            ks: 0.0,
            shininess: 1.0,
        };
        let disk = Ellipsoid::from_axis_areas(DMat3::IDENTITY, DVec3::new(0.001, 0.001, 1.0))
            .normalised()
            .q_inv();
        for f in [
            reflectance_numerical(&disk, DVec3::Z, DVec3::Z, &p, 200),
            reflectance_fast(&disk, DVec3::Z, DVec3::Z, &p),
        ] {
            assert!((f - 0.8).abs() < 0.01, "{f}");
        }
    }

    /// The stated agreement of the fast method with the paper's numerical method (grid 128):
    /// diffuse, mean absolute difference under 0.01 and worst under 0.06 (of kd = 1), over
    /// random ellipsoids (a third flat discs, a third needles) and directions. Measured with
    /// this seed: mean 0.0048, worst 0.053 (a needle lit nearly along its axis).
    #[test]
    fn fast_reflectance_matches_the_numerical_method() {
        let mut rng = Rng::new(61);
        let p = PhongParams {
            kd: 1.0,
            ks: 0.0,
            shininess: 1.0,
        };
        let (mut sum, mut worst, mut n) = (0.0f64, 0.0f64, 0);
        for _ in 0..3000 {
            let a = random_shape(&mut rng);
            let v = rng.unit_vector();
            let l = rng.unit_vector();
            let slow = reflectance_numerical(&a, v, l, &p, 128);
            let fast = reflectance_fast(&a, v, l, &p);
            let d = (slow - fast).abs();
            sum += d;
            worst = worst.max(d);
            n += 1;
        }
        let mean = sum / n as f64;
        assert!(mean < 0.01 && worst < 0.06, "mean {mean}, worst {worst}");
    }

    #[test]
    fn cholesky_reconstructs() {
        let mut rng = Rng::new(62);
        for _ in 0..100 {
            let a = random_shape(&mut rng);
            let m = cholesky(&a).expect("positive definite");
            let back = Sym3::from_mat(&(m * m.transpose()));
            for i in 0..6 {
                assert!((back.0[i] - a.0[i]).abs() < 1e-10 * a.trace());
            }
        }
        assert!(cholesky(&Sym3::ZERO).is_none());
    }
}
