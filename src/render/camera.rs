//! The camera: a pinhole (perspective) or parallel (orthographic) projection with an orthonormal
//! frame, and the footprint of its pixels (the cone a view ray stands for).

use glam::DVec3;

/// How image points become rays.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Projection {
    /// Rays from the eye; `tan_half_fov` is the tangent of half the vertical field of view.
    Perspective { tan_half_fov: f64 },
    /// Parallel rays along `forward`; `half_height` is half the image's height in world units
    /// (glTF's `ymag`).
    Orthographic { half_height: f64 },
}

/// A camera with an orthonormal frame: `forward` the view, `up` the image's up.
#[derive(Debug, Clone, Copy)]
pub struct Camera {
    pub eye: DVec3,
    pub forward: DVec3,
    pub right: DVec3,
    pub up: DVec3,
    pub projection: Projection,
    pub width: u32,
    pub height: u32,
}

impl Camera {
    /// The ray through image point `(x, y)` in pixels (0,0 top left): its origin and unit
    /// direction.
    pub fn ray(&self, x: f64, y: f64) -> (DVec3, DVec3) {
        let aspect = self.width as f64 / self.height as f64;
        match self.projection {
            Projection::Perspective { tan_half_fov } => {
                let px = (2.0 * x / self.width as f64 - 1.0) * tan_half_fov * aspect;
                let py = (1.0 - 2.0 * y / self.height as f64) * tan_half_fov;
                (
                    self.eye,
                    (self.forward + self.right * px + self.up * py).normalize(),
                )
            }
            Projection::Orthographic { half_height } => {
                let px = (2.0 * x / self.width as f64 - 1.0) * half_height * aspect;
                let py = (1.0 - 2.0 * y / self.height as f64) * half_height;
                (self.eye + self.right * px + self.up * py, self.forward)
            }
        }
    }

    /// The cone a pixel's ray stands for, `(r0, slope)`: its radius at distance `t` along the
    /// ray is `r0 + slope t`, half a pixel (a perspective pixel's half angle at unit distance;
    /// an orthographic pixel's half height, the same at every distance).
    pub fn footprint(&self) -> (f64, f64) {
        match self.projection {
            Projection::Perspective { tan_half_fov } => (0.0, tan_half_fov / self.height as f64),
            Projection::Orthographic { half_height } => (half_height / self.height as f64, 0.0),
        }
    }
}

/// The largest image side a camera renders.
pub const MAX_SIDE: u32 = 16384;

/// An image size a camera may render: 1 to `MAX_SIDE` pixels each way (the error's text).
pub fn check_size(width: u32, height: u32) -> std::result::Result<(), String> {
    if width == 0 || height == 0 || width > MAX_SIDE || height > MAX_SIDE {
        return Err(format!("{width}x{height}: expected 1..{MAX_SIDE} each"));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera(projection: Projection) -> Camera {
        Camera {
            eye: DVec3::new(0.2, -3.0, 1.0),
            forward: DVec3::Y,
            right: DVec3::X,
            up: DVec3::Z,
            projection,
            width: 64,
            height: 48,
        }
    }

    /// The footprint is half the distance between neighbouring pixels' rays, measured at two
    /// distances along them (where a perspective cone has grown and an orthographic one not).
    #[test]
    fn the_footprint_is_half_a_pixel_at_every_distance() {
        for projection in [
            Projection::Perspective { tan_half_fov: 0.4 },
            Projection::Orthographic { half_height: 0.75 },
        ] {
            let c = camera(projection);
            let (r0, slope) = c.footprint();
            for t in [1.0, 7.0] {
                let at = |x: f64, y: f64| {
                    let (o, d) = c.ray(x, y);
                    // The point at depth t along the view (not along the ray).
                    o + d * (t / d.dot(c.forward))
                };
                let across = at(32.5, 24.0).distance(at(31.5, 24.0));
                let down = at(32.0, 24.5).distance(at(32.0, 23.5));
                for step in [across, down] {
                    assert!(
                        (step / 2.0 - (r0 + slope * t)).abs() < 1e-9,
                        "{projection:?} at {t}: {step} vs {}",
                        2.0 * (r0 + slope * t)
                    );
                }
            }
        }
    }

    #[test]
    fn orthographic_rays_are_parallel_and_span_the_view() {
        let c = camera(Projection::Orthographic { half_height: 0.75 });
        let (top_left, d0) = c.ray(0.0, 0.0);
        let (bottom_right, d1) = c.ray(64.0, 48.0);
        assert_eq!((d0, d1), (DVec3::Y, DVec3::Y));
        // Half heights 0.75 up and down; half widths 0.75 x 64 / 48 = 1 left and right.
        assert!((top_left - DVec3::new(-0.8, -3.0, 1.75)).length() < 1e-12);
        assert!((bottom_right - DVec3::new(1.2, -3.0, 0.25)).length() < 1e-12);
    }
}
