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
//!   A specular lobe is too narrow for 16 points (with them alone the specular term is off by
//!   20% at shininess 20 and 52% at 100, summed over the test's random cases), so with `ks > 0`
//!   it is integrated apart: the disk point whose normal is the half vector is found in closed
//!   form, the region around it where the lobe is above 1e-4 of its peak is taken as an ellipse
//!   (from the normal's Jacobian there), and that ellipse gets its own 32-point polar
//!   quadrature (Gauss-Legendre in the squared radius) while the 16 points cover the rest of
//!   the disk: 9% and 20% off. Diffuse texels (`ks = 0`, every fixture) are unchanged.

use crate::math::Sym3;
use glam::{DMat3, DVec3};

/// Phong coefficients of a surface or a texel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhongParams {
    pub kd: f64,
    pub ks: f64,
    pub shininess: f64,
}

impl PhongParams {
    /// A diffuse surface, as a scene's surfaces are where it says nothing else.
    pub const MATTE: PhongParams = PhongParams {
        kd: 1.0,
        ks: 0.0,
        shininess: 20.0,
    };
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

/// Rings and spokes of the polar quadrature over the specular region.
const LOBE_RINGS: usize = 4;
const LOBE_SPOKES: usize = 8;

/// The renderer's quadrature: 16 fixed points, and the specular lobe apart (module comment).
pub fn reflectance_fast(a: &Sym3, v: DVec3, l: DVec3, p: &PhongParams) -> f64 {
    let Some(frame) = disk_frame(a, v) else {
        return 0.0;
    };
    let diffuse = PhongParams { ks: 0.0, ..*p };
    let mut sum = 0.0;
    for &(x, y) in FAST_TABLE.iter() {
        sum +=
            phong(frame.normal(x, y), v, l, &diffuse) + phong(frame.normal(-x, -y), v, l, &diffuse);
    }
    let mut f = sum / (2 * FAST_HALF_POINTS) as f64;
    if p.ks > 0.0 {
        f += p.ks * specular_mean(&frame, a, v, l, p.shininess);
    }
    f
}

/// `(r . v)^e` where the element faces the light, else 0.
#[inline]
fn lobe(n: DVec3, v: DVec3, l: DVec3, e: f64) -> f64 {
    let nl = n.dot(l);
    if nl <= 0.0 {
        return 0.0;
    }
    let rv = (n * (2.0 * nl) - l).dot(v);
    if rv > 0.0 { rv.powf(e) } else { 0.0 }
}

/// The mean of `(r . v)^e` over the visible disk: the region around the peak (where the normal
/// is the half vector) by its own polar quadrature, the rest by the 16 fixed points.
fn specular_mean(frame: &DiskFrame, a: &Sym3, v: DVec3, l: DVec3, e: f64) -> f64 {
    let uniform = |skip: &dyn Fn(f64, f64) -> bool| -> (f64, usize) {
        let mut sum = 0.0;
        let mut kept = 0;
        for &(x, y) in FAST_TABLE.iter() {
            for (x, y) in [(x, y), (-x, -y)] {
                if !skip(x, y) {
                    sum += lobe(frame.normal(x, y), v, l, e);
                    kept += 1;
                }
            }
        }
        (sum, kept)
    };
    let everywhere = || uniform(&|_, _| false).0 / (2 * FAST_HALF_POINTS) as f64;
    let h = (v + l).normalize_or_zero();
    let Some(m) = cholesky(a) else {
        return everywhere();
    };
    // The sphere point whose normal M^-T y is along h: y along M^T h.
    let y = (m.transpose() * h).normalize_or_zero();
    let (cx, cy) = (y.dot(frame.e1), y.dot(frame.e2));
    if y == DVec3::ZERO || y.dot(frame.z) <= 0.0 {
        return everywhere();
    }
    // The normal's angular Jacobian at the peak, by central differences in disk coordinates.
    let d = 1e-4;
    let (cx, cy) = {
        let r = (cx * cx + cy * cy).sqrt();
        let keep = 1.0 - 2.0 * d;
        if r > keep {
            (cx * keep / r, cy * keep / r)
        } else {
            (cx, cy)
        }
    };
    let ja = (frame.normal(cx + d, cy) - frame.normal(cx - d, cy)) / (2.0 * d);
    let jb = (frame.normal(cx, cy + d) - frame.normal(cx, cy - d)) / (2.0 * d);
    let g = [ja.dot(ja), ja.dot(jb), jb.dot(jb)];
    // The lobe is about exp(-2 e theta^2) in the angle theta between n and h: below 1e-4 of
    // its peak past theta_max.
    let theta_max = (4.0 * 10f64.ln() / (2.0 * e.max(1.0))).sqrt();
    // The ellipse d^T G d <= theta_max^2: axes from G's eigen-decomposition.
    let (tr, det) = (g[0] + g[2], g[0] * g[2] - g[1] * g[1]);
    let disc = ((tr * tr / 4.0) - det).max(0.0).sqrt();
    let (l1, l2) = (tr / 2.0 + disc, (tr / 2.0 - disc).max(0.0));
    // Radii capped at the disk's diameter: a needle's lobe is a band across the disk.
    let radius = |l: f64| {
        if l > 0.0 {
            (theta_max / l.sqrt()).min(2.0)
        } else {
            2.0
        }
    };
    let (r1, r2) = (radius(l1), radius(l2));
    if r1 >= 2.0 && r2 >= 2.0 {
        // The lobe spreads over the whole disk: the uniform points see it.
        return everywhere();
    }
    let area = std::f64::consts::PI * r1 * r2;
    // Eigenvector of the larger eigenvalue (the short axis r1).
    let u1 = if g[1].abs() > 1e-300 {
        let (x, y) = (g[1], l1 - g[0]);
        let n = (x * x + y * y).sqrt();
        (x / n, y / n)
    } else if g[0] >= g[2] {
        (1.0, 0.0)
    } else {
        (0.0, 1.0)
    };
    let u2 = (-u1.1, u1.0);
    let inside = |x: f64, y: f64| {
        let (dx, dy) = (x - cx, y - cy);
        let (s, t) = ((dx * u1.0 + dy * u1.1) / r1, (dx * u2.0 + dy * u2.1) / r2);
        s * s + t * t <= 1.0
    };
    // Over the ellipse in polar coordinates: Gauss-Legendre in rho^2 (the lobe falls about
    // exponentially in it), evenly spaced spokes; points off the disk count 0.
    const GAUSS4: [(f64, f64); LOBE_RINGS] = [
        (0.069_431_844_202_973_7, 0.173_927_422_568_726_9),
        (0.330_009_478_207_571_9, 0.326_072_577_431_273_1),
        (0.669_990_521_792_428_1, 0.326_072_577_431_273_1),
        (0.930_568_155_797_026_3, 0.173_927_422_568_726_9),
    ];
    let mut lobe_sum = 0.0;
    let mut on_disk = 0.0;
    for (i, &(u, w)) in GAUSS4.iter().enumerate() {
        let rho = u.sqrt();
        for j in 0..LOBE_SPOKES {
            let phi =
                std::f64::consts::TAU * (j as f64 + 0.5 * (i % 2) as f64) / LOBE_SPOKES as f64;
            let (s, t) = (rho * phi.cos() * r1, rho * phi.sin() * r2);
            let (x, y) = (cx + s * u1.0 + t * u2.0, cy + s * u1.1 + t * u2.1);
            if x * x + y * y < 1.0 {
                lobe_sum += w * lobe(frame.normal(x, y), v, l, e);
                on_disk += w;
            }
        }
    }
    let in_lobe = lobe_sum / LOBE_SPOKES as f64 * area;
    // The part of the ellipse on the disk, as its points say.
    let on_disk_area = area * on_disk / LOBE_SPOKES as f64;
    let (rest_sum, rest_n) = uniform(&|x, y| inside(x, y));
    let rest_area = (std::f64::consts::PI - on_disk_area).max(0.0);
    let rest = if rest_n > 0 {
        rest_sum / rest_n as f64 * rest_area
    } else {
        0.0
    };
    (in_lobe + rest) / std::f64::consts::PI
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

    /// With a specular lobe (ks = 1, kd = 0): the fast method against the numerical one at a
    /// fine grid (grid 400; 400 against 1200 differ by 0.02% and 0.06%), over the same random
    /// shapes and directions. Measured with this seed, the summed absolute error relative to the
    /// summed reflectance: 9.3% at shininess 20 and 19.8% at 100; the 16 points alone give
    /// 20.3% and 52.0%. Not yet the accuracy of the diffuse term: where the lobe sits near the
    /// disk's rim the normal map is far from linear, and the ellipse misses part of it.
    #[test]
    fn fast_reflectance_follows_a_specular_lobe() {
        for (e, tol) in [(20.0, 0.11), (100.0, 0.22)] {
            let mut rng = Rng::new(63);
            let p = PhongParams {
                kd: 0.0,
                ks: 1.0,
                shininess: e,
            };
            let (mut slow_sum, mut diff_sum) = (0.0f64, 0.0f64);
            for _ in 0..400 {
                let a = random_shape(&mut rng);
                let v = rng.unit_vector();
                let l = rng.unit_vector();
                let slow = reflectance_numerical(&a, v, l, &p, 400);
                let fast = reflectance_fast(&a, v, l, &p);
                slow_sum += slow;
                diff_sum += (slow - fast).abs();
            }
            let rel = diff_sum / slow_sum;
            assert!(rel < tol, "shininess {e}: relative error {rel}");
        }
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
