//! Patch geometry: a bilinear base patch with corner normals and heights, the trilinear shell
//! above it (DESIGN.md, "Mapping onto meshes"; paper §2.1), and the ray queries the renderer
//! needs. All in f64 from the f32 values stored in files, so neighbours that store the same
//! corner values compute bitwise-identical shared faces.
//!
//! Corner order is `00, 10, 11, 01` (counter-clockwise seen from the normals' side). The shell
//! maps `(u, v, w)` in the unit cube to the bilinear interpolation of `T_ij(w) = P_ij + w h_ij N_ij`.

use glam::{DMat3, DVec2, DVec3};

/// A bilinear patch `q00, q10, q11, q01` with `B(u, v) = lerp(lerp(q00, q10, u), lerp(q01, q11, u), v)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bilinear {
    pub q: [DVec3; 4],
}

/// One ray/bilinear-patch hit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    pub t: f64,
    pub u: f64,
    pub v: f64,
}

impl Bilinear {
    pub fn point(&self, u: f64, v: f64) -> DVec3 {
        let [q00, q10, q11, q01] = self.q;
        let a = q00.lerp(q10, u);
        let b = q01.lerp(q11, u);
        a.lerp(b, v)
    }

    /// Every intersection of the ray `o + t d` (t in `(t_min, t_max)`) with the patch, at most 2,
    /// after Reshetov, "Cool Patches: A Geometric Approach to Ray/Bilinear Patch Intersections"
    /// (Ray Tracing Gems, ch. 8, 2019): the ray meets the segment `u = const` of the patch where a
    /// quadratic in `u` vanishes; `v` and `t` then come from the closest points of two lines.
    ///
    /// Parameters are accepted in `[-eps, 1 + eps]` so that neighbour patches overlap by a hair
    /// instead of leaving a crack along a shared edge.
    pub fn intersect(
        &self,
        o: DVec3,
        d: DVec3,
        t_min: f64,
        t_max: f64,
        eps: f64,
    ) -> ([Hit; 2], usize) {
        let [q00, q10, q11, q01] = self.q;
        let e10 = q10 - q00;
        let e11 = q11 - q10;
        let e00 = q01 - q00;
        let qn = e10.cross(q01 - q11);
        let p00 = q00 - o;
        let p10 = q10 - o;
        let a = p00.cross(d).dot(e00);
        let c = qn.dot(d);
        let b = p10.cross(d).dot(e11) - (a + c);
        let mut hits = [Hit {
            t: 0.0,
            u: 0.0,
            v: 0.0,
        }; 2];
        let mut count = 0;
        let disc = b * b - 4.0 * a * c;
        if disc < 0.0 {
            return (hits, 0);
        }
        let sq = disc.sqrt();
        let (u1, u2) = if c.abs() <= 1e-300 {
            (-a / b, f64::NAN)
        } else {
            // The numerically stable pair of roots.
            let q = -0.5 * (b + sq.copysign(b));
            if q == 0.0 {
                (0.0, f64::NAN)
            } else {
                (q / c, a / q)
            }
        };
        for u in [u1, u2] {
            if !(u >= -eps && u <= 1.0 + eps) {
                continue;
            }
            let pa = p00.lerp(p10, u);
            let pb = e00.lerp(e11, u);
            let n = d.cross(pb);
            let det = n.dot(n);
            if det <= 0.0 {
                continue;
            }
            let n2 = n.cross(pa);
            let t = n2.dot(pb) / det;
            let v = n2.dot(d) / det;
            if v >= -eps && v <= 1.0 + eps && t > t_min && t < t_max {
                hits[count] = Hit { t, u, v };
                count += 1;
            }
        }
        if count == 2 && hits[1].t < hits[0].t {
            hits.swap(0, 1);
        }
        (hits, count)
    }
}

/// A ray crossing a shell face.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Crossing {
    pub t: f64,
    pub uvw: DVec3,
    pub entering: bool,
}

impl Crossing {
    pub const NONE: Crossing = Crossing {
        t: 0.0,
        uvw: DVec3::ZERO,
        entering: false,
    };
}

/// Pair sorted crossings into inside stretches: from an entry to the next exit. A first exit
/// with no entry before it means the ray starts inside: its stretch starts at `-inf` (the
/// returned entry has `t = -inf` and the exit's coordinates). Stray crossings (a second entry,
/// an exit with none open) are skipped, so a missed hit cannot make an interval run outside.
pub fn inside_intervals(c: &[Crossing]) -> impl Iterator<Item = (Crossing, Crossing)> + '_ {
    let mut open: Option<Crossing> = None;
    let mut first = true;
    c.iter().filter_map(move |x| {
        let was_first = first;
        first = false;
        if x.entering {
            if open.is_none() {
                open = Some(*x);
            }
            None
        } else if let Some(a) = open.take() {
            Some((a, *x))
        } else if was_first {
            Some((
                Crossing {
                    t: f64::NEG_INFINITY,
                    ..*x
                },
                *x,
            ))
        } else {
            None
        }
    })
}

/// A base patch with its shell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Patch {
    /// Base corners `00, 10, 11, 01`.
    pub p: [DVec3; 4],
    /// Unit corner normals.
    pub n: [DVec3; 4],
    /// Shell height at each corner (world units).
    pub h: [f64; 4],
    /// Texel coordinates at each corner (`s, t`; the texel repeats with period 1).
    pub st: [DVec2; 4],
}

/// A shell's six faces, built once (`Patch::faces`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShellFaces {
    pub faces: [Bilinear; 6],
    /// Whether side `k`'s face runs from corner `k + 1` to `k` (see `Patch::face`).
    pub swapped: [bool; 4],
}

/// Which face of a shell.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Face {
    Bottom,
    Top,
    /// The side over base edge `k`: corners `k` and `k + 1` (mod 4).
    Side(u8),
}

impl Face {
    /// The six faces of a shell.
    pub const ALL: [Face; 6] = [
        Face::Bottom,
        Face::Top,
        Face::Side(0),
        Face::Side(1),
        Face::Side(2),
        Face::Side(3),
    ];
}

impl Patch {
    /// Corner `i` raised to height fraction `w`.
    pub fn corner(&self, i: usize, w: f64) -> DVec3 {
        self.p[i] + self.n[i] * (w * self.h[i])
    }

    /// The trilinear shell map `(u, v, w) -> world`.
    pub fn map(&self, u: f64, v: f64, w: f64) -> DVec3 {
        let c = |i| self.corner(i, w);
        let a = c(0).lerp(c(1), u);
        let b = c(3).lerp(c(2), u);
        a.lerp(b, v)
    }

    /// Columns `dX/du, dX/dv, dX/dw` at `(u, v, w)`.
    pub fn jacobian(&self, u: f64, v: f64, w: f64) -> DMat3 {
        let c = |i| self.corner(i, w);
        let dn = |i: usize| self.n[i] * self.h[i];
        let du = (c(1) - c(0)) * (1.0 - v) + (c(2) - c(3)) * v;
        let dv = (c(3) - c(0)) * (1.0 - u) + (c(2) - c(1)) * u;
        let dw = (dn(0) * (1.0 - u) + dn(1) * u) * (1.0 - v) + (dn(3) * (1.0 - u) + dn(2) * u) * v;
        DMat3::from_cols(du, dv, dw)
    }

    /// Texel coordinates `(s, t)` at `(u, v)`: bilinear in the corner coordinates.
    pub fn texel_st(&self, u: f64, v: f64) -> DVec2 {
        let a = self.st[0].lerp(self.st[1], u);
        let b = self.st[3].lerp(self.st[2], u);
        a.lerp(b, v)
    }

    /// The inverse shell map: `(u, v, w)` with `map(u, v, w) = x`, by damped Newton from the
    /// best of a few starts (the centre, and the projection onto the base's tangent frame).
    /// `None` when no start converges (the point is far outside or the shell is degenerate).
    /// Points outside the unit cube are returned as found: the caller decides what is inside.
    pub fn inverse(&self, x: DVec3) -> Option<DVec3> {
        let mut best: Option<(f64, DVec3)> = None;
        let starts = [
            DVec3::splat(0.5),
            DVec3::new(0.5, 0.5, 0.0),
            DVec3::new(0.5, 0.5, 1.0),
            DVec3::new(0.25, 0.25, 0.5),
            DVec3::new(0.75, 0.75, 0.5),
        ];
        let scale = self.size().max(1e-300);
        for s in starts {
            let (uvw, err) = self.newton(x, s, 40);
            if err.is_finite() && best.is_none_or(|(e, _)| err < e) {
                best = Some((err, uvw));
            }
            if err <= 1e-12 * scale && (0.0..=1.0).contains(&uvw.x) && (0.0..=1.0).contains(&uvw.y)
            {
                break;
            }
        }
        best.filter(|(e, _)| *e <= 1e-9 * scale).map(|(_, uvw)| uvw)
    }

    /// Damped Newton for `map(uvw) = x` from `start`, at most `steps` steps: where it ends and
    /// its error there.
    fn newton(&self, x: DVec3, start: DVec3, steps: usize) -> (DVec3, f64) {
        let scale = self.size().max(1e-300);
        let mut uvw = start;
        for _ in 0..steps {
            let f = self.map(uvw.x, uvw.y, uvw.z) - x;
            if f.length() <= 1e-13 * scale {
                break;
            }
            let j = self.jacobian(uvw.x, uvw.y, uvw.z);
            if j.determinant().abs() < 1e-300 {
                break;
            }
            let step = j.inverse() * f;
            // Damp long steps so a start far from the root cannot run away.
            let len = step.length();
            let step = if len > 0.5 { step * (0.5 / len) } else { step };
            uvw -= step;
            if !uvw.is_finite() || uvw.abs().max_element() > 1e3 {
                break;
            }
        }
        (uvw, (self.map(uvw.x, uvw.y, uvw.z) - x).length())
    }

    /// `inverse` from a guess close to the answer (a few Newton steps; the full search when
    /// they do not converge).
    pub fn inverse_near(&self, x: DVec3, guess: DVec3) -> Option<DVec3> {
        let (uvw, err) = self.newton(x, guess, 8);
        if err <= 1e-12 * self.size().max(1e-300) {
            Some(uvw)
        } else {
            self.inverse(x)
        }
    }

    /// A length scale of the shell: the largest extent of its 8 corners.
    pub fn size(&self) -> f64 {
        let (lo, hi) = self.bounds();
        (hi - lo).max_element()
    }

    /// Axis-aligned bounds of the shell. The trilinear image of the unit cube lies in the convex
    /// hull of its 8 corners, so their box bounds it.
    pub fn bounds(&self) -> (DVec3, DVec3) {
        let mut lo = DVec3::splat(f64::INFINITY);
        let mut hi = DVec3::splat(f64::NEG_INFINITY);
        for i in 0..4 {
            for w in [0.0, 1.0] {
                let c = self.corner(i, w);
                lo = lo.min(c);
                hi = hi.max(c);
            }
        }
        (lo, hi)
    }

    /// One of the six faces of the shell as a bilinear patch. A side face is built from its base
    /// edge's endpoints in a canonical order (by their bits), so two neighbours that share the
    /// edge (same corner positions, normals and heights) build bitwise the same patch and find
    /// bitwise the same hits: no ray slips between them.
    pub fn face(&self, face: Face) -> Bilinear {
        match face {
            Face::Bottom => Bilinear {
                q: [self.p[0], self.p[1], self.p[2], self.p[3]],
            },
            Face::Top => Bilinear {
                q: [0, 1, 2, 3].map(|i| self.corner(i, 1.0)),
            },
            Face::Side(k) => {
                let (a, b) = (k as usize, (k as usize + 1) % 4);
                let key = |i: usize| {
                    let f = |v: DVec3| v.to_array().map(f64::to_bits);
                    (f(self.p[i]), f(self.n[i]), self.h[i].to_bits())
                };
                let (a, b) = if key(a) <= key(b) { (a, b) } else { (b, a) };
                Bilinear {
                    q: [
                        self.p[a],
                        self.p[b],
                        self.corner(b, 1.0),
                        self.corner(a, 1.0),
                    ],
                }
            }
        }
    }

    /// Every crossing of the ray `o + t d` with the shell's six faces, sorted by `t`; returns
    /// how many were written (at most 12). Each carries its shell coordinates, taken from the
    /// face hit itself (no inverse map needed), and whether the ray enters the shell there: the
    /// ray's direction in shell coordinates, `J^-1 d`, points inward across the face.
    pub fn crossings(&self, o: DVec3, d: DVec3, out: &mut [Crossing; 12]) -> usize {
        self.crossings_with(&self.faces(), o, d, out)
    }

    /// The six faces as bilinear patches, in `Face::ALL` order, built once (a renderer keeps
    /// them with the shell: `crossings_with`).
    pub fn faces(&self) -> ShellFaces {
        let faces = Face::ALL.map(|f| self.face(f));
        let swapped = [0usize, 1, 2, 3].map(|k| {
            let b = &faces[2 + k];
            b.q[0] != self.p[k] || b.q[1] != self.p[(k + 1) % 4]
        });
        ShellFaces { faces, swapped }
    }

    /// `crossings` with the faces built beforehand (the same bits as building them here).
    pub fn crossings_with(
        &self,
        faces: &ShellFaces,
        o: DVec3,
        d: DVec3,
        out: &mut [Crossing; 12],
    ) -> usize {
        let mut n = 0;
        for (i, face) in Face::ALL.into_iter().enumerate() {
            let b = &faces.faces[i];
            let (hits, k) = b.intersect(o, d, f64::NEG_INFINITY, f64::INFINITY, 1e-9);
            for h in &hits[..k] {
                let (a, w) = (h.u.clamp(0.0, 1.0), h.v.clamp(0.0, 1.0));
                // (shell coordinates, the axis the face is normal to, +1 if the outside is the
                // high side of that axis)
                let (uvw, axis, high) = match face {
                    Face::Bottom => (DVec3::new(a, w, 0.0), 2, false),
                    Face::Top => (DVec3::new(a, w, 1.0), 2, true),
                    Face::Side(k) => {
                        // The face runs from corner k to k + 1, unless `face` swapped them.
                        let swapped = faces.swapped[k as usize];
                        let s = if swapped { 1.0 - a } else { a };
                        match k {
                            0 => (DVec3::new(s, 0.0, w), 1, false),
                            1 => (DVec3::new(1.0, s, w), 0, true),
                            2 => (DVec3::new(1.0 - s, 1.0, w), 1, true),
                            _ => (DVec3::new(0.0, 1.0 - s, w), 0, false),
                        }
                    }
                };
                // Component `axis` of J^-1 d, by Cramer's rule: (c_b x c_c) . d / det J.
                let j = self.jacobian(uvw.x, uvw.y, uvw.z);
                let cof = j.col((axis + 1) % 3).cross(j.col((axis + 2) % 3));
                let det = j.col(axis).dot(cof);
                let along = if det.abs() > 1e-300 {
                    cof.dot(d) / det
                } else {
                    0.0
                };
                let entering = if high { along < 0.0 } else { along > 0.0 };
                if n < out.len() {
                    out[n] = Crossing {
                        t: h.t,
                        uvw,
                        entering,
                    };
                    n += 1;
                }
            }
        }
        out[..n].sort_by(|a, b| a.t.total_cmp(&b.t));
        n
    }

    /// Where the ray is inside the shell: `(t_enter, t_exit)` intervals within `(t_min, t_max)`
    /// (see `inside_intervals`). Returns the number of intervals written.
    pub fn ray_intervals(
        &self,
        o: DVec3,
        d: DVec3,
        t_min: f64,
        t_max: f64,
        out: &mut [(f64, f64); 4],
    ) -> usize {
        let mut c = [Crossing::NONE; 12];
        let n = self.crossings(o, d, &mut c);
        let mut count = 0;
        for (a, b) in inside_intervals(&c[..n]) {
            let (a, b) = (a.t.max(t_min), b.t.min(t_max));
            if b > a && count < out.len() {
                out[count] = (a, b);
                count += 1;
            }
        }
        count
    }

    /// Area of the base patch, by 4x4 midpoint quadrature of `|dP/du x dP/dv|`.
    pub fn base_area(&self) -> f64 {
        let mut a = 0.0;
        for i in 0..4 {
            for j in 0..4 {
                let (u, v) = ((i as f64 + 0.5) / 4.0, (j as f64 + 0.5) / 4.0);
                let jm = self.jacobian(u, v, 0.0);
                a += jm.x_axis.cross(jm.y_axis).length() / 16.0;
            }
        }
        a
    }

    /// Whether the shell folds: the Jacobian determinant is not positive everywhere on a 3x3x3
    /// grid of the unit cube (the height is too large for the curvature, or normals cross).
    pub fn folds(&self) -> bool {
        let scale = self.size().powi(3).max(1e-300);
        for i in 0..3 {
            for j in 0..3 {
                for k in 0..3 {
                    let det = self
                        .jacobian(i as f64 / 2.0, j as f64 / 2.0, k as f64 / 2.0)
                        .determinant();
                    if det <= 1e-12 * scale {
                        return true;
                    }
                }
            }
        }
        false
    }

    /// Whether the base patch has (almost) no area for its size.
    pub fn degenerate(&self) -> bool {
        let mut edge = 0.0f64;
        for i in 0..4 {
            edge = edge.max((self.p[(i + 1) % 4] - self.p[i]).length());
        }
        let area = self.base_area();
        area.is_nan() || area <= 1e-10 * edge * edge
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Rng;

    fn random_patch(rng: &mut Rng) -> Patch {
        // A curved quad: a jittered unit square with heights, normals tilted off the face normal.
        let base = [
            DVec3::new(0.0, 0.0, 0.0),
            DVec3::new(1.0, 0.0, 0.0),
            DVec3::new(1.0, 1.0, 0.0),
            DVec3::new(0.0, 1.0, 0.0),
        ];
        let mut p = [DVec3::ZERO; 4];
        let mut n = [DVec3::ZERO; 4];
        let mut h = [0.0; 4];
        for i in 0..4 {
            p[i] = base[i]
                + DVec3::new(
                    rng.range(-0.2, 0.2),
                    rng.range(-0.2, 0.2),
                    rng.range(-0.3, 0.3),
                );
            n[i] = (DVec3::Z + DVec3::new(rng.range(-0.3, 0.3), rng.range(-0.3, 0.3), 0.0))
                .normalize();
            h[i] = rng.range(0.1, 0.4);
        }
        Patch {
            p,
            n,
            h,
            st: [DVec2::ZERO, DVec2::X, DVec2::ONE, DVec2::Y],
        }
    }

    #[test]
    fn inverse_undoes_the_map() {
        let mut rng = Rng::new(41);
        let mut tested = 0;
        for _ in 0..300 {
            let patch = random_patch(&mut rng);
            if patch.folds() {
                continue;
            }
            for _ in 0..20 {
                let uvw = DVec3::new(rng.next_f64(), rng.next_f64(), rng.next_f64());
                let x = patch.map(uvw.x, uvw.y, uvw.z);
                let back = patch.inverse(x).expect("converges");
                assert!((back - uvw).length() < 1e-5, "{uvw} -> {back}");
                tested += 1;
            }
        }
        assert!(tested > 3000, "only {tested} points tested");
    }

    /// Brute force: Newton on `o + t d = B(u, v)` from a grid of starts, keeping distinct roots.
    fn brute_hits(b: &Bilinear, o: DVec3, d: DVec3) -> Vec<Hit> {
        let mut roots: Vec<Hit> = Vec::new();
        for i in 0..8 {
            for j in 0..8 {
                let (mut u, mut v) = ((i as f64 + 0.5) / 8.0, (j as f64 + 0.5) / 8.0);
                let mut t = (b.point(u, v) - o).dot(d) / d.dot(d);
                for _ in 0..60 {
                    let f = b.point(u, v) - (o + d * t);
                    let h = 1e-7;
                    let du = (b.point(u + h, v) - b.point(u - h, v)) / (2.0 * h);
                    let dv = (b.point(u, v + h) - b.point(u, v - h)) / (2.0 * h);
                    let j = DMat3::from_cols(du, dv, -d);
                    if j.determinant().abs() < 1e-14 {
                        break;
                    }
                    let s = j.inverse() * f;
                    u -= s.x;
                    v -= s.y;
                    t -= s.z;
                }
                let f = b.point(u, v) - (o + d * t);
                let fresh = roots.iter().all(|r| (r.t - t).abs() > 1e-7);
                if f.length() < 1e-10
                    && (0.0..=1.0).contains(&u)
                    && (0.0..=1.0).contains(&v)
                    && t > 0.0
                    && fresh
                {
                    roots.push(Hit { t, u, v });
                }
            }
        }
        roots.sort_by(|a, b| a.t.total_cmp(&b.t));
        roots
    }

    #[test]
    fn ray_patch_hits_match_brute_force() {
        let mut rng = Rng::new(42);
        let mut hits_seen = 0;
        for _ in 0..3000 {
            let patch = random_patch(&mut rng);
            // Twisted patches from the shell: bottoms, tops and sides.
            let face = [Face::Bottom, Face::Top, Face::Side(0), Face::Side(2)]
                [(rng.next_u64() % 4) as usize];
            let b = patch.face(face);
            let target = b.point(rng.range(-0.2, 1.2), rng.range(-0.2, 1.2));
            let o = target + rng.unit_vector() * rng.range(1.0, 3.0);
            let d = (target - o + rng.unit_vector() * 0.05).normalize();
            let (fast, k) = b.intersect(o, d, 0.0, f64::INFINITY, 0.0);
            let slow = brute_hits(&b, o, d);
            // Roots within 1e-7 of a patch border can fall on either side of it in either method.
            let near_border = |h: &Hit| h.u.min(h.v).min(1.0 - h.u).min(1.0 - h.v) < 1e-7;
            let fast: Vec<Hit> = fast[..k]
                .iter()
                .copied()
                .filter(|h| !near_border(h))
                .collect();
            let slow: Vec<Hit> = slow.into_iter().filter(|h| !near_border(h)).collect();
            assert_eq!(fast.len(), slow.len(), "fast {fast:?} slow {slow:?}");
            for (a, b) in fast.iter().zip(&slow) {
                assert!(
                    (a.t - b.t).abs() < 1e-8
                        && (a.u - b.u).abs() < 1e-6
                        && (a.v - b.v).abs() < 1e-6,
                    "{a:?} vs {b:?}"
                );
            }
            hits_seen += fast.len();
        }
        assert!(hits_seen > 1000, "{hits_seen}");
    }

    #[test]
    fn rays_at_shared_edges_never_slip_between_neighbour_shells() {
        // Two neighbour patches sharing edge P10-P11 of the first (P00-P01 of the second), with
        // the same corner values there. Rays aimed exactly at points of the shared base edge, and
        // at points of the shared side face, must hit the union of both.
        let mut rng = Rng::new(43);
        for _ in 0..500 {
            let a = random_patch(&mut rng);
            let mut b = random_patch(&mut rng);
            for (bi, ai) in [(0, 1), (3, 2)] {
                b.p[bi] = a.p[ai];
                b.n[bi] = a.n[ai];
                b.h[bi] = a.h[ai];
            }
            b.p[1] = a.p[1] + (a.p[1] - a.p[0]);
            b.p[2] = a.p[2] + (a.p[2] - a.p[3]);
            for _ in 0..20 {
                let s = rng.next_f64();
                let w = rng.next_f64();
                let edge_point = a.p[1].lerp(a.p[2], s);
                let side_point = a.corner(1, w).lerp(a.corner(2, w), s);
                for target in [edge_point, side_point] {
                    let o = target + (rng.unit_vector() + DVec3::Z * 1.5).normalize() * 2.0;
                    let d = (target - o).normalize();
                    let mut hit = false;
                    for p in [&a, &b] {
                        for face in Face::ALL {
                            hit |= p.face(face).intersect(o, d, 0.0, f64::INFINITY, 1e-9).1 > 0;
                        }
                    }
                    assert!(hit, "a ray at {target} slipped between the shells");
                }
            }
            // The shared side is bitwise the same face from both sides.
            assert_eq!(a.face(Face::Side(1)), b.face(Face::Side(3)));
        }
    }

    #[test]
    fn ray_intervals_bracket_the_inside() {
        let mut rng = Rng::new(44);
        for _ in 0..500 {
            let patch = random_patch(&mut rng);
            if patch.folds() {
                continue;
            }
            let inside = patch.map(
                rng.range(0.1, 0.9),
                rng.range(0.1, 0.9),
                rng.range(0.1, 0.9),
            );
            let o = inside + rng.unit_vector() * 3.0;
            let d = (inside - o).normalize();
            let mut out = [(0.0, 0.0); 4];
            let k = patch.ray_intervals(o, d, 0.0, f64::INFINITY, &mut out);
            let t_in = (inside - o).dot(d);
            assert!(
                out[..k].iter().any(|&(a, b)| a < t_in && t_in < b),
                "{:?} vs {t_in}",
                &out[..k]
            );
            // Midpoints of intervals are inside the shell (their inverse lies in the unit cube).
            for &(a, b) in &out[..k] {
                let m = patch.inverse(o + d * (0.5 * (a + b))).expect("converges");
                assert!(
                    m.min_element() > -1e-6 && m.max_element() < 1.0 + 1e-6,
                    "{m}"
                );
            }
        }
    }

    #[test]
    fn crossings_carry_the_shell_coordinates_of_the_hit() {
        let mut rng = Rng::new(45);
        for _ in 0..300 {
            let patch = random_patch(&mut rng);
            let target = patch.map(rng.next_f64(), rng.next_f64(), rng.next_f64());
            let o = target + rng.unit_vector() * 3.0;
            let d = (target - o).normalize();
            let mut c = [Crossing::NONE; 12];
            let n = patch.crossings(o, d, &mut c);
            for &Crossing { t, uvw, .. } in &c[..n] {
                let x = patch.map(uvw.x, uvw.y, uvw.z);
                assert!(
                    (x - (o + d * t)).length() < 1e-7,
                    "{uvw} maps to {x}, the ray is at {}",
                    o + d * t
                );
            }
        }
    }

    #[test]
    fn flat_unit_patch_has_unit_area_and_does_not_fold() {
        let p = Patch {
            p: [DVec3::ZERO, DVec3::X, DVec3::new(1.0, 1.0, 0.0), DVec3::Y],
            n: [DVec3::Z; 4],
            h: [0.1; 4],
            st: [DVec2::ZERO, DVec2::X, DVec2::ONE, DVec2::Y],
        };
        assert!((p.base_area() - 1.0).abs() < 1e-12);
        assert!(!p.folds() && !p.degenerate());
        let mut folded = p;
        folded.n[0] = (DVec3::X * 3.0 + DVec3::Z).normalize();
        folded.h = [2.0; 4];
        assert!(folded.folds());
        let mut flat = p;
        flat.p[2] = flat.p[1];
        flat.p[3] = flat.p[0];
        assert!(flat.degenerate());
    }
}
