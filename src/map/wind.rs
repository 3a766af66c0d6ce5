//! Wind: the paper's combing (§3, `N' = normalize(N + comb)`), animated. A travelling wave over
//! the base surface adds to every shell corner's normal, so grass and fur sway frame by frame
//! without re-baking or re-mapping: the texel is the same, its shells lean.
//!
//! At a corner `x` and time `t`, with `d` the unit wind direction and `l` the wavelength:
//!
//! ```text
//! w(x, t) = d (strength (1 + sin(2 pi (x.d - speed t) / l)) / 2 + gust g(x, t))
//! g(x, t) = sin(2 pi (x.e - 0.61 speed t) / (2.3 l) + a) sin(2 pi (x.d - 1.7 speed t) / (3.1 l) + b)
//! N' = normalize(N + w)
//! ```
//!
//! `e`, `a` and `b` come from `seed` (a unit vector and two phases): the gusts are a slower
//! interference pattern moving across the main wave. Corners at one point get one `w`, so
//! neighbouring shells stay joined. A wind of no strength and no gust bends nothing (the patches
//! are left as they are, byte for byte).

use crate::math::Rng;
use crate::patches::patch::Patch;
use glam::DVec3;
use std::f64::consts::TAU;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Wind {
    /// Where the wind blows (any length but zero).
    pub direction: DVec3,
    /// How far the normals lean at the wave's crest (added to a unit normal).
    pub strength: f64,
    /// The wave's length along the wind, in world units.
    pub wavelength: f64,
    /// How fast the wave travels, world units per second.
    pub speed: f64,
    /// The gusts' strength.
    pub gust: f64,
    pub seed: u64,
}

impl Wind {
    /// `Err(why)` for values that bend nothing sensible: a zero or non-finite direction, a
    /// negative strength or gust, a wavelength not above 0, a non-finite speed.
    pub fn check(&self) -> Result<(), String> {
        let d = self.direction;
        if !d.is_finite() || d.length() == 0.0 {
            return Err(format!("wind direction {d}: expected a non-zero vector"));
        }
        for (name, v) in [("strength", self.strength), ("gust", self.gust)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("wind {name} = {v}: expected a number from 0 on"));
            }
        }
        if !(self.wavelength.is_finite() && self.wavelength > 0.0) {
            return Err(format!(
                "wind wavelength = {}: expected a length above 0",
                self.wavelength
            ));
        }
        if !self.speed.is_finite() {
            return Err(format!("wind speed = {}: expected a number", self.speed));
        }
        Ok(())
    }

    /// The gusts' direction `e` and phases `a`, `b`, drawn from the seed.
    fn gusts(&self) -> (DVec3, f64, f64) {
        let mut rng = Rng::new(self.seed ^ 0x5749_4E44);
        let e = rng.unit_vector();
        (e, rng.range(0.0, TAU), rng.range(0.0, TAU))
    }

    /// The vector added to a normal at `x`, time `t`.
    pub fn at(&self, x: DVec3, t: f64) -> DVec3 {
        self.at_with(self.gusts(), x, t)
    }

    fn at_with(&self, (e, a, b): (DVec3, f64, f64), x: DVec3, t: f64) -> DVec3 {
        let d = self.direction.normalize();
        let l = self.wavelength;
        let wave = 0.5 * (1.0 + (TAU * (x.dot(d) - self.speed * t) / l).sin());
        let g = (TAU * (x.dot(e) - 0.61 * self.speed * t) / (2.3 * l) + a).sin()
            * (TAU * (x.dot(d) - 1.7 * self.speed * t) / (3.1 * l) + b).sin();
        d * (self.strength * wave + self.gust * g)
    }

    /// Lean every corner normal of `patches` by the wind at time `t`; kept exactly
    /// representable in f32, as a patch set's values are.
    pub fn bend(&self, patches: &mut [Patch], t: f64) {
        if self.strength == 0.0 && self.gust == 0.0 {
            return;
        }
        let gusts = self.gusts();
        for p in patches {
            for k in 0..4 {
                let n = p.n[k];
                let bent = (n + self.at_with(gusts, p.p[k], t)).normalize_or(n);
                p.n[k] = bent.as_vec3().as_dvec3();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wind() -> Wind {
        Wind {
            direction: DVec3::new(2.0, 0.0, 0.0),
            strength: 0.4,
            wavelength: 0.5,
            speed: 1.5,
            gust: 0.1,
            seed: 7,
        }
    }

    /// The main wave travels: what is at `x` at `t` is at `x + speed dt` along the wind at
    /// `t + dt` (without gusts, which travel at their own speeds).
    #[test]
    fn the_wave_travels_along_the_wind_at_its_speed() {
        let w = Wind {
            gust: 0.0,
            ..wind()
        };
        for (x, t, dt) in [(0.1, 0.0, 0.3), (1.7, 2.0, 0.05)] {
            let a = w.at(DVec3::new(x, 0.3, 0.0), t);
            let b = w.at(DVec3::new(x + 1.5 * dt, 0.3, 0.0), t + dt);
            assert!((a - b).length() < 1e-12, "{a} vs {b}");
        }
        // Along the wind, between 0 and the strength.
        for i in 0..50 {
            let v = w.at(DVec3::new(i as f64 * 0.037, 0.0, 0.0), 0.2);
            assert!(
                v.y == 0.0 && v.z == 0.0 && (0.0..=0.4).contains(&v.x),
                "{v}"
            );
        }
    }

    /// A calm wind leaves the patches' bytes alone.
    #[test]
    fn no_strength_and_no_gust_bends_nothing() {
        let p = Patch {
            p: [DVec3::ZERO, DVec3::X, DVec3::ONE, DVec3::Y],
            n: [DVec3::new(0.0, -0.0, 1.0); 4],
            h: [0.1; 4],
            st: [glam::DVec2::ZERO; 4],
        };
        let mut ps = [p];
        Wind {
            strength: 0.0,
            gust: 0.0,
            ..wind()
        }
        .bend(&mut ps, 3.0);
        assert_eq!(
            ps[0].n.map(|n| n.to_array().map(f64::to_bits)),
            p.n.map(|n| n.to_array().map(f64::to_bits))
        );
        assert!(wind().check().is_ok());
        assert!(
            Wind {
                direction: DVec3::ZERO,
                ..wind()
            }
            .check()
            .is_err()
        );
        assert!(
            Wind {
                wavelength: 0.0,
                ..wind()
            }
            .check()
            .is_err()
        );
    }
}
