//! The camera: a pinhole with an orthonormal frame, and the footprint of its pixels (the cone a
//! view ray stands for).

use glam::DVec3;

/// A pinhole camera with an orthonormal frame.
#[derive(Debug, Clone, Copy)]
pub struct Camera {
    pub eye: DVec3,
    pub forward: DVec3,
    pub right: DVec3,
    pub up: DVec3,
    pub tan_half_fov: f64,
    pub width: u32,
    pub height: u32,
}

impl Camera {
    /// The unit direction through image point `(x, y)` in pixels (0,0 top left).
    pub fn direction(&self, x: f64, y: f64) -> DVec3 {
        let aspect = self.width as f64 / self.height as f64;
        let px = (2.0 * x / self.width as f64 - 1.0) * self.tan_half_fov * aspect;
        let py = (1.0 - 2.0 * y / self.height as f64) * self.tan_half_fov;
        (self.forward + self.right * px + self.up * py).normalize()
    }

    /// The cone's radius growth: half a pixel's width at unit distance.
    pub fn pixel_half_angle(&self) -> f64 {
        self.tan_half_fov / self.height as f64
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
