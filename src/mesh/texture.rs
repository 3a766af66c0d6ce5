//! Textures as the voxelizer samples them: a decoded RGBA8 image (`decode`, from bytes the
//! importer read itself), its wrap modes and its UV transform, looked up bilinearly in
//! linear space (colour channels through the sRGB curve when the image is sRGB, alpha linear).

use super::decode;
use crate::error::{Error, Result};
use glam::Vec2;
use std::path::Path;
use std::sync::OnceLock;

/// Largest side of an image accepted, and the most bytes its decoding may allocate.
pub const MAX_IMAGE_SIDE: u32 = 16384;
pub const MAX_IMAGE_BYTES: u64 = 1 << 30;
/// Peak bytes per pixel while one image decodes: the decoder's own buffer (up to 8 for 16-bit
/// RGBA) and the RGBA8 copy, or that copy and the texels made from it (4 + 4).
pub const DECODE_BYTES_PER_PIXEL: u64 = 12;
/// The most pixels one byte of a PNG or JPEG can stand for: deflate expands at most 1032 times
/// and a 1-bit PNG packs 8 pixels a byte (8256); a JPEG spends at least one bit on each 8 x 8
/// block (512). Above it a header lies about its size.
pub const MAX_PIXELS_PER_BYTE: u64 = 8300;
/// Images up to this many pixels (1024 x 1024) are never refused as lies.
const MIN_PIXELS_CHECKED: u64 = 1 << 20;

/// How a coordinate outside `[0, 1]` is brought back (glTF samplers; OBJ's `-clamp`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wrap {
    Repeat,
    Clamp,
    Mirror,
}

impl Wrap {
    /// A texel index wrapped into `0..n`.
    fn index(self, i: i64, n: u32) -> usize {
        let n = n as i64;
        (match self {
            Wrap::Repeat => i.rem_euclid(n),
            Wrap::Clamp => i.clamp(0, n - 1),
            Wrap::Mirror => {
                let k = i.rem_euclid(2 * n);
                if k < n { k } else { 2 * n - 1 - k }
            }
        }) as usize
    }
}

/// A decoded image: RGBA8, row 0 at the top.
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    pub texels: Vec<[u8; 4]>,
    /// Every texel has alpha 255 (the file has no alpha channel, or does not use it).
    pub opaque: bool,
}

/// How a material looks an image up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Texture {
    /// Index into `Mesh::images`.
    pub image: u32,
    /// Whether the colour channels are sRGB-encoded (base colour maps are; data maps are not).
    pub srgb: bool,
    pub wrap: [Wrap; 2],
    /// Affine map applied to a corner's UV before lookup: `(a, b, c, d, e, f)` gives
    /// `u' = a u + b v + c`, `v' = d u + e v + f` (glTF `KHR_texture_transform`).
    pub transform: [f32; 6],
    /// OBJ's `v` runs upwards (row 0 is `v = 1`); glTF's runs down the image.
    pub v_up: bool,
}

pub const IDENTITY: [f32; 6] = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0];

impl Texture {
    /// A texture of `image` with glTF's defaults: sRGB, repeat, no transform, `v` down.
    pub fn of(image: u32) -> Texture {
        Texture {
            image,
            srgb: true,
            wrap: [Wrap::Repeat; 2],
            transform: IDENTITY,
            v_up: false,
        }
    }

    /// Bilinear lookup of `image` at `uv`: linear RGB and alpha.
    pub fn sample(&self, image: &Image, uv: Vec2) -> [f32; 4] {
        let t = &self.transform;
        let u = t[0] * uv.x + t[1] * uv.y + t[2];
        let mut v = t[3] * uv.x + t[4] * uv.y + t[5];
        if self.v_up {
            v = 1.0 - v;
        }
        // Texel centres at half-integers.
        let x = u as f64 * image.width as f64 - 0.5;
        let y = v as f64 * image.height as f64 - 0.5;
        if !x.is_finite() || !y.is_finite() {
            return self.texel(image, 0, 0);
        }
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = ((x - x0) as f32, (y - y0) as f32);
        let (x0, y0) = (x0 as i64, y0 as i64);
        let mut out = [0.0f32; 4];
        for (dx, dy, w) in [
            (0, 0, (1.0 - fx) * (1.0 - fy)),
            (1, 0, fx * (1.0 - fy)),
            (0, 1, (1.0 - fx) * fy),
            (1, 1, fx * fy),
        ] {
            if w == 0.0 {
                continue;
            }
            let c = self.texel(
                image,
                self.wrap[0].index(x0 + dx, image.width),
                self.wrap[1].index(y0 + dy, image.height),
            );
            for k in 0..4 {
                out[k] += w * c[k];
            }
        }
        out
    }

    fn texel(&self, image: &Image, x: usize, y: usize) -> [f32; 4] {
        let p = image.texels[y * image.width as usize + x];
        let lut = srgb_table();
        let colour = |c: u8| {
            if self.srgb {
                lut[c as usize]
            } else {
                c as f32 / 255.0
            }
        };
        [
            colour(p[0]),
            colour(p[1]),
            colour(p[2]),
            p[3] as f32 / 255.0,
        ]
    }
}

impl Image {
    /// Decode `bytes` (PNG or JPEG, told by content) read from `file`; `place` names the image
    /// inside it for errors. `spent` is what the mesh's images decoded so far hold: this one's
    /// peak cost (`DECODE_BYTES_PER_PIXEL`, from the size its header declares) is counted with
    /// it against `--max-memory` before anything is allocated, and a header that claims more
    /// pixels than its bytes could hold (`MAX_PIXELS_PER_BYTE`) is refused as a lie.
    pub fn decode(file: &Path, place: Option<&str>, bytes: &[u8], spent: u64) -> Result<Image> {
        let bad = |why: String| Error::input(file, place, why);
        let kind = decode::kind(bytes).ok_or_else(|| bad("not a PNG or JPEG image".into()))?;
        let (w, h) = decode::dimensions(kind, bytes, MAX_IMAGE_BYTES)
            .map_err(|e| bad(format!("cannot decode the image: {e}")))?;
        if w > MAX_IMAGE_SIDE || h > MAX_IMAGE_SIDE {
            return Err(bad(format!(
                "the image is {w} x {h}, more than {MAX_IMAGE_SIDE} a side"
            )));
        }
        let pixels = w as u64 * h as u64;
        if pixels > MIN_PIXELS_CHECKED && pixels > bytes.len() as u64 * MAX_PIXELS_PER_BYTE {
            return Err(bad(format!(
                "its header claims {w} x {h} pixels, more than {} bytes can encode",
                bytes.len()
            )));
        }
        let need = pixels * DECODE_BYTES_PER_PIXEL;
        let limit = crate::limits::max_memory();
        if need.saturating_add(spent) > limit {
            let before = if spent > 0 {
                format!(
                    " with the {} MiB of textures decoded before it",
                    spent >> 20
                )
            } else {
                String::new()
            };
            return Err(bad(format!(
                "a {w} x {h} image needs about {} MiB to decode{before}, more than the limit of {} MiB (raise it with --max-memory MIB)",
                need >> 20,
                limit >> 20
            )));
        }
        let (width, height, texels) = decode::rgba8(kind, bytes, MAX_IMAGE_BYTES)
            .map_err(|e| bad(format!("cannot decode the image: {e}")))?;
        if width == 0 || height == 0 {
            return Err(bad("the image is empty".into()));
        }
        if (width, height) != (w, h) {
            return Err(bad(format!(
                "its header says {w} x {h} but its frame is {width} x {height}"
            )));
        }
        let opaque = texels.iter().all(|p| p[3] == 255);
        Ok(Image {
            width,
            height,
            texels,
            opaque,
        })
    }

    /// The bytes the decoded image holds.
    pub fn bytes(&self) -> u64 {
        self.texels.len() as u64 * 4
    }
}

/// sRGB 8-bit code to linear, by the IEC 61966-2-1 curve.
fn srgb_table() -> &'static [f32; 256] {
    static TABLE: OnceLock<[f32; 256]> = OnceLock::new();
    TABLE.get_or_init(|| {
        std::array::from_fn(|i| {
            let c = i as f64 / 255.0;
            (if c <= 0.04045 {
                c / 12.92
            } else {
                ((c + 0.055) / 1.055).powf(2.4)
            }) as f32
        })
    })
}

/// The glTF `KHR_texture_transform` matrix `T * R * S` as the affine `(a, b, c, d, e, f)`.
pub fn transform_from(offset: [f32; 2], rotation: f32, scale: [f32; 2]) -> [f32; 6] {
    let (s, c) = rotation.sin_cos();
    [
        c * scale[0],
        s * scale[1],
        offset[0],
        -s * scale[0],
        c * scale[1],
        offset[1],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp() -> (Texture, Image) {
        // 4x1: alpha 0, 85, 170, 255; colour white.
        let image = Image {
            width: 4,
            height: 1,
            texels: (0..4).map(|i| [255, 255, 255, (i * 85) as u8]).collect(),
            opaque: false,
        };
        let mut t = Texture::of(0);
        t.wrap = [Wrap::Clamp; 2];
        (t, image)
    }

    #[test]
    fn bilinear_lookup_hits_texel_centres_and_interpolates_between() {
        let (t, im) = ramp();
        for i in 0..4 {
            let a = t.sample(&im, Vec2::new((i as f32 + 0.5) / 4.0, 0.5))[3];
            assert!((a - i as f32 / 3.0).abs() < 1e-6, "{i}: {a}");
        }
        let mid = t.sample(&im, Vec2::new(0.25, 0.5))[3]; // halfway between texels 0 and 1
        assert!((mid - 1.0 / 6.0).abs() < 1e-6);
        assert!((t.sample(&im, Vec2::new(0.5, 0.5))[0] - 1.0).abs() < 1e-6);
    }

    #[test]
    fn wrap_modes_fold_indices() {
        assert_eq!(Wrap::Repeat.index(-1, 4), 3);
        assert_eq!(Wrap::Repeat.index(5, 4), 1);
        assert_eq!(Wrap::Clamp.index(-3, 4), 0);
        assert_eq!(Wrap::Clamp.index(9, 4), 3);
        assert_eq!(Wrap::Mirror.index(4, 4), 3);
        assert_eq!(Wrap::Mirror.index(-1, 4), 0);
        assert_eq!(Wrap::Mirror.index(8, 4), 0);
    }

    #[test]
    fn srgb_curve_end_points_and_mid_grey() {
        let lut = srgb_table();
        assert_eq!(lut[0], 0.0);
        assert!((lut[255] - 1.0).abs() < 1e-6);
        // sRGB 188 is linear 0.5 to two decimals (the familiar mid grey).
        assert!((lut[188] - 0.5).abs() < 0.005, "{}", lut[188]);
    }

    #[test]
    fn texture_transform_matches_the_extension_order() {
        // Scale 2 then rotate 90 degrees then offset (1, 0): (1, 0) -> (2, 0) -> (0, -2) -> (1, -2).
        let m = transform_from([1.0, 0.0], std::f32::consts::FRAC_PI_2, [2.0, 2.0]);
        let u = m[0] * 1.0 + m[2];
        let v = m[3] * 1.0 + m[5];
        assert!((u - 1.0).abs() < 1e-6 && (v + 2.0).abs() < 1e-6, "{u} {v}");
    }
}
