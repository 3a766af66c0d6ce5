//! Image files and image comparison: PNG (8-bit sRGB) and OpenEXR (linear f32) out, both in;
//! RMSE, PSNR and mean absolute error on linear values, and FLIP (Andersson et al. 2020,
//! through the `nv-flip` wrapper of NVIDIA's reference implementation) on the sRGB images.

use crate::error::{Error, Result};
use std::io::Cursor;
use std::path::Path;

/// A linear RGB image, rows top to bottom.
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<[f32; 3]>,
}

/// Linear to sRGB-encoded value in [0, 1].
pub fn linear_to_srgb(x: f32) -> f32 {
    let x = x.clamp(0.0, 1.0);
    if x <= 0.003_130_8 {
        12.92 * x
    } else {
        1.055 * x.powf(1.0 / 2.4) - 0.055
    }
}

pub fn srgb_to_linear(x: f32) -> f32 {
    if x <= 0.040_45 {
        x / 12.92
    } else {
        ((x + 0.055) / 1.055).powf(2.4)
    }
}

fn srgb8(img: &Image) -> Vec<u8> {
    img.pixels
        .iter()
        .flat_map(|p| p.map(|c| (linear_to_srgb(c) * 255.0).round() as u8))
        .collect()
}

/// The bytes of an 8-bit sRGB PNG.
pub fn encode_png(img: &Image) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, img.width, img.height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_source_srgb(png::SrgbRenderingIntent::Perceptual);
        let mut w = enc
            .write_header()
            .map_err(|e| Error::failure(format!("png: {e}")))?;
        w.write_image_data(&srgb8(img))
            .map_err(|e| Error::failure(format!("png: {e}")))?;
    }
    Ok(out)
}

/// The bytes of an animated PNG (APNG, 8-bit sRGB) of `frames` in order, each shown for
/// 100 / `fps_hundredths` seconds, looping forever. Viewers without APNG show the first frame.
/// The frames must share one size.
pub fn encode_apng(frames: &[Image], fps_hundredths: u32) -> Result<Vec<u8>> {
    let Some(first) = frames.first() else {
        return Err(Error::usage("an animation needs at least one frame"));
    };
    if let Some((k, f)) = frames
        .iter()
        .enumerate()
        .find(|(_, f)| (f.width, f.height) != (first.width, first.height))
    {
        return Err(Error::usage(format!(
            "frame {k} is {}x{}; the first is {}x{} (an animation's frames share one size)",
            f.width, f.height, first.width, first.height
        )));
    }
    let png_error = |e: png::EncodingError| Error::failure(format!("png: {e}"));
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, first.width, first.height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_source_srgb(png::SrgbRenderingIntent::Perceptual);
        enc.set_compression(png::Compression::High);
        enc.set_animated(frames.len() as u32, 0)
            .map_err(png_error)?;
        let delay = u16::try_from(fps_hundredths.max(1)).unwrap_or(u16::MAX);
        enc.set_frame_delay(100, delay).map_err(png_error)?;
        let mut w = enc.write_header().map_err(png_error)?;
        for f in frames {
            w.write_image_data(&srgb8(f)).map_err(png_error)?;
        }
        w.finish().map_err(png_error)?;
    }
    Ok(out)
}

/// The bytes of a linear f32 RGB OpenEXR (written sequentially, so byte-identical every time):
/// the band that is the whole image.
pub fn encode_exr(img: &Image) -> Result<Vec<u8>> {
    encode_exr_band(&Band {
        image: img.clone(),
        y0: 0,
        full: (img.width, img.height),
    })
}

/// A horizontal band of a larger image: rows `y0 .. y0 + band.height` of a `width x height`
/// image (`vtex render --tile`).
#[derive(Debug, Clone, PartialEq)]
pub struct Band {
    pub image: Image,
    pub y0: u32,
    /// The whole image's size (the EXR display window).
    pub full: (u32, u32),
}

/// The bytes of a band as an OpenEXR whose data window is the band and whose display window
/// is the whole image: what compositors and `vtex merge` read as a part of a frame.
pub fn encode_exr_band(band: &Band) -> Result<Vec<u8>> {
    use exr::prelude::{
        Encoding, IntegerBounds, Layer, LayerAttributes, SpecificChannels, Vec2, WritableImage,
    };
    let img = &band.image;
    let w = img.width as usize;
    let channels = SpecificChannels::rgb(|Vec2(x, y): Vec2<usize>| {
        let p = img.pixels[y * w + x];
        (p[0], p[1], p[2])
    });
    let attributes = LayerAttributes {
        layer_position: Vec2(0, band.y0 as i32),
        ..LayerAttributes::default()
    };
    let layer = Layer::new(
        (w, img.height as usize),
        attributes,
        Encoding::default(),
        channels,
    );
    let mut image = exr::image::Image::from_layer(layer);
    image.attributes.display_window =
        IntegerBounds::new((0, 0), (band.full.0 as usize, band.full.1 as usize));
    let mut cursor = Cursor::new(Vec::new());
    image
        .write()
        .non_parallel()
        .to_buffered(&mut cursor)
        .map_err(|e| Error::failure(format!("exr: {e}")))?;
    Ok(cursor.into_inner())
}

/// Read an EXR as a band: its data window's rows within its display window.
pub fn read_band(path: &Path) -> Result<Band> {
    let bytes = crate::io::read_input(path)?;
    band_from_bytes(path, &bytes)
}

/// The band an EXR's bytes hold (`path` names it in messages).
pub fn band_from_bytes(path: &Path, bytes: &[u8]) -> Result<Band> {
    let (w, h, pixels, position, display) = exr_io::read_rgb_placed(bytes)
        .map_err(|e| Error::input(path, None, format!("exr: {e}")))?;
    let bad = |why: String| Error::input(path, None, why);
    if display.0 != (0, 0) {
        return Err(bad(format!(
            "display window starts at {:?}, expected (0, 0)",
            display.0
        )));
    }
    let (fw, fh) = display.1;
    if fw as u64 > MAX_SIDE || fh as u64 > MAX_SIDE {
        return Err(bad(format!(
            "display window {fw}x{fh}: more than {MAX_SIDE} pixels a side"
        )));
    }
    if position.0 != 0 || w != fw {
        return Err(bad(format!(
            "data window {w} wide at x {}: a band spans the full width {fw}",
            position.0
        )));
    }
    if position.1 < 0 || position.1 as u64 + h as u64 > fh as u64 {
        return Err(bad(format!(
            "rows {}..{} outside the {fw}x{fh} display window",
            position.1,
            position.1 + h as i64
        )));
    }
    Ok(Band {
        image: Image {
            width: w as u32,
            height: h as u32,
            pixels,
        },
        y0: position.1 as u32,
        full: (fw as u32, fh as u32),
    })
}

/// Join bands that cover an image exactly once (any order): the whole image.
pub fn merge(parts: &[(std::path::PathBuf, Band)]) -> Result<Image> {
    let Some((first_path, first)) = parts.first() else {
        return Err(Error::usage("merge: no parts given"));
    };
    let (w, h) = first.full;
    let mut order: Vec<&(std::path::PathBuf, Band)> = parts.iter().collect();
    order.sort_by_key(|(_, b)| b.y0);
    let mut next = 0u32;
    let mut pixels = Vec::with_capacity(w as usize * h as usize);
    for (path, b) in order {
        if b.full != (w, h) {
            return Err(Error::input(
                path,
                None,
                format!(
                    "a part of a {}x{} image; {} is a part of {w}x{h}",
                    b.full.0,
                    b.full.1,
                    crate::text::shown(first_path)
                ),
            ));
        }
        if b.y0 != next {
            let why = if b.y0 < next {
                format!("rows {}.. overlap rows already given", b.y0)
            } else {
                format!("rows {next}..{} are in no part", b.y0)
            };
            return Err(Error::input(path, None, why));
        }
        pixels.extend_from_slice(&b.image.pixels);
        next += b.image.height;
    }
    if next != h {
        return Err(Error::usage(format!(
            "merge: rows {next}..{h} of the {w}x{h} image are in no part"
        )));
    }
    Ok(Image {
        width: w,
        height: h,
        pixels,
    })
}

/// Write an image to `.png` or `.exr`, chosen by extension, atomically.
pub fn write(path: &Path, img: &Image) -> Result<usize> {
    let bytes = match extension(path).as_deref() {
        Some("png") => encode_png(img)?,
        Some("exr") => encode_exr(img)?,
        other => {
            return Err(Error::usage(format!(
                "{}: unknown image extension {:?}: expected .png or .exr",
                path.display(),
                other.unwrap_or("")
            )));
        }
    };
    crate::io::write_atomic(path, &bytes)?;
    Ok(bytes.len())
}

fn extension(path: &Path) -> Option<String> {
    path.extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
}

/// 3 x 5 pixel glyphs (rows top to bottom, 3 bits each, high bit left) for labels: digits,
/// `L`, `^`, `x` and space.
fn glyph(c: char) -> [u8; 5] {
    match c {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        'L' => [4, 4, 4, 4, 7],
        '^' => [2, 5, 0, 0, 0],
        'x' => [0, 5, 2, 5, 0],
        _ => [0; 5],
    }
}

/// Write `lines` into the image from `(x, y)` (top left), white on a black outline, each glyph
/// pixel `scale` pixels wide; characters without a glyph are blanks.
pub fn draw_label(img: &mut Image, x: u32, y: u32, lines: &[String], scale: u32) {
    let (w, h) = (img.width as i64, img.height as i64);
    let mut put = |px: i64, py: i64, v: f32| {
        if (0..w).contains(&px) && (0..h).contains(&py) {
            img.pixels[(py * w + px) as usize] = [v; 3];
        }
    };
    for pass in 0..2 {
        for (row, line) in lines.iter().enumerate() {
            for (col, c) in line.chars().enumerate() {
                let g = glyph(c);
                for (gy, bits) in g.iter().enumerate() {
                    for gx in 0..3 {
                        if bits & (4 >> gx) == 0 {
                            continue;
                        }
                        let x0 = x as i64 + (col as i64 * 4 + gx) * scale as i64;
                        let y0 = y as i64 + (row as i64 * 7 + gy as i64) * scale as i64;
                        for dy in 0..scale as i64 {
                            for dx in 0..scale as i64 {
                                if pass == 0 {
                                    // The outline: the glyph's pixels spread by one.
                                    for (ox, oy) in [(-1, 0), (1, 0), (0, -1), (0, 1)] {
                                        put(x0 + dx + ox, y0 + dy + oy, 0.0);
                                    }
                                } else {
                                    put(x0 + dx, y0 + dy, 1.0);
                                }
                            }
                        }
                    }
                }
            }
        }
    }
}

/// Images side by side, left to right, on a common height (shorter ones padded with black at
/// the bottom): one picture of several renders, as the paper's figure 4 shows its levels.
pub fn montage(images: &[Image]) -> Result<Image> {
    let width: u32 = images.iter().map(|i| i.width).sum();
    let height = images.iter().map(|i| i.height).max().unwrap_or(0);
    if width == 0 || height == 0 {
        return Err(Error::usage("montage: no images"));
    }
    let mut pixels = vec![[0.0f32; 3]; width as usize * height as usize];
    let mut x0 = 0usize;
    for img in images {
        for y in 0..img.height as usize {
            let row = &img.pixels[y * img.width as usize..(y + 1) * img.width as usize];
            let at = y * width as usize + x0;
            pixels[at..at + img.width as usize].copy_from_slice(row);
        }
        x0 += img.width as usize;
    }
    Ok(Image {
        width,
        height,
        pixels,
    })
}

/// The most pixels an image read by vtex may have (2^28: a 16384 x 16384 image), and the
/// longest side.
pub const MAX_PIXELS: u64 = 1 << 28;
pub const MAX_SIDE: u64 = 16384;

/// Read a `.png` (sRGB decoded to linear) or `.exr` (linear) image.
pub fn read(path: &Path) -> Result<Image> {
    from_bytes(path, &crate::io::read_input(path)?)
}

/// The image the bytes of a `.png` or `.exr` file hold, told by `path`'s extension.
pub fn from_bytes(path: &Path, bytes: &[u8]) -> Result<Image> {
    match extension(path).as_deref() {
        Some("png") => {
            let dec = png::Decoder::new(Cursor::new(bytes));
            let mut reader = dec
                .read_info()
                .map_err(|e| Error::input(path, None, format!("png: {e}")))?;
            let info = reader.info();
            let (w, h) = (info.width, info.height);
            if (w as u64) * (h as u64) > MAX_PIXELS {
                return Err(Error::input(
                    path,
                    None,
                    format!("png of {w}x{h} is too large"),
                ));
            }
            let mut buf = vec![
                0u8;
                reader.output_buffer_size().ok_or_else(|| Error::input(
                    path,
                    None,
                    "png: size overflow"
                ))?
            ];
            let frame = reader
                .next_frame(&mut buf)
                .map_err(|e| Error::input(path, None, format!("png: {e}")))?;
            let data = &buf[..frame.buffer_size()];
            let (channels, bits) = (frame.color_type.samples(), frame.bit_depth);
            if bits != png::BitDepth::Eight {
                return Err(Error::input(
                    path,
                    None,
                    format!("png bit depth {bits:?}: expected 8"),
                ));
            }
            let pixels = data
                .chunks_exact(channels)
                .map(|c| {
                    let g = |k: usize| srgb_to_linear(c[k.min(channels - 1)] as f32 / 255.0);
                    if channels >= 3 {
                        [g(0), g(1), g(2)]
                    } else {
                        [g(0); 3]
                    }
                })
                .collect();
            Ok(Image {
                width: w,
                height: h,
                pixels,
            })
        }
        Some("exr") => {
            let (w, h, pixels) = exr_io::read_rgb(bytes)
                .map_err(|e| Error::input(path, None, format!("exr: {e}")))?;
            Ok(Image {
                width: w as u32,
                height: h as u32,
                pixels,
            })
        }
        other => Err(Error::input(
            path,
            None,
            format!(
                "unknown image extension {:?}: expected .png or .exr",
                other.unwrap_or("")
            ),
        )),
    }
}

mod exr_io {
    use exr::prelude::*;
    use std::io::Cursor;

    /// The first RGB(A) layer of an EXR as linear f32 RGB.
    pub fn read_rgb(bytes: &[u8]) -> std::result::Result<(usize, usize, Vec<[f32; 3]>), String> {
        let (w, h, pixels, _, _) = read_rgb_placed(bytes)?;
        Ok((w, h, pixels))
    }

    /// The window corners `((x0, y0), (width, height))`.
    pub type Window = ((i64, i64), (usize, usize));

    /// The first RGB(A) layer with where it sits: its data window's position and the display
    /// window.
    #[allow(clippy::type_complexity)]
    pub fn read_rgb_placed(
        bytes: &[u8],
    ) -> std::result::Result<(usize, usize, Vec<[f32; 3]>, (i64, i64), Window), String> {
        // The header first: the pixel buffer is sized from it, so a forged size is refused
        // before anything is allocated.
        let meta = exr::meta::MetaData::read_from_buffered(Cursor::new(bytes), false)
            .map_err(|e| e.to_string())?;
        for h in &meta.headers {
            let (w, ht) = (h.layer_size.width() as u64, h.layer_size.height() as u64);
            if w > super::MAX_SIDE
                || ht > super::MAX_SIDE
                || w.saturating_mul(ht) > super::MAX_PIXELS
            {
                return Err(format!(
                    "a {w}x{ht} layer: more than {} pixels",
                    super::MAX_PIXELS
                ));
            }
            if let Some(why) = crate::limits::memory_exceeded("pixels", w * ht, 12) {
                return Err(why);
            }
        }
        let image = read()
            .no_deep_data()
            .largest_resolution_level()
            .rgba_channels(
                |res, _| (res.width(), vec![[0f32; 3]; res.width() * res.height()]),
                |(w, px): &mut (usize, Vec<[f32; 3]>),
                 pos: Vec2<usize>,
                 (r, g, b, _a): (f32, f32, f32, f32)| {
                    px[pos.y() * *w + pos.x()] = [r, g, b];
                },
            )
            .first_valid_layer()
            .all_attributes()
            .from_buffered(Cursor::new(bytes))
            .map_err(|e| e.to_string())?;
        let size = image.layer_data.size;
        let p = image.layer_data.attributes.layer_position;
        let d = image.attributes.display_window;
        let (_, pixels) = image.layer_data.channel_data.pixels;
        Ok((
            size.width(),
            size.height(),
            pixels,
            (p.x() as i64, p.y() as i64),
            (
                (d.position.x() as i64, d.position.y() as i64),
                (d.size.width(), d.size.height()),
            ),
        ))
    }
}

/// Differences between two images of the same size.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Comparison {
    pub rmse: f64,
    pub psnr: f64,
    pub mae: f64,
    /// Mean FLIP error (0 identical, 1 most different), at 67 pixels per degree.
    pub flip: f64,
    /// Mean linear RGB of each image (a difference here is a bias, not noise).
    pub mean_a: [f64; 3],
    pub mean_b: [f64; 3],
    pub width: u32,
    pub height: u32,
}

/// Compare two images: RMSE, PSNR (peak 1) and MAE over linear channel values, and mean FLIP.
pub fn compare(a: &Image, b: &Image) -> Result<Comparison> {
    same_size(a, b)?;
    let n = (a.pixels.len() * 3).max(1) as f64;
    let (mut se, mut ae) = (0.0f64, 0.0f64);
    let (mut mean_a, mut mean_b) = ([0.0f64; 3], [0.0f64; 3]);
    let pixels = a.pixels.len().max(1) as f64;
    for (p, q) in a.pixels.iter().zip(&b.pixels) {
        for k in 0..3 {
            mean_a[k] += p[k] as f64 / pixels;
            mean_b[k] += q[k] as f64 / pixels;
            let d = (p[k] - q[k]) as f64;
            se += d * d;
            ae += d.abs();
        }
    }
    let rmse = (se / n).sqrt();
    let psnr = if rmse > 0.0 {
        -20.0 * rmse.log10()
    } else {
        f64::INFINITY
    };
    let fa = nv_flip::FlipImageRgb8::with_data(a.width, a.height, &srgb8(a));
    let fb = nv_flip::FlipImageRgb8::with_data(b.width, b.height, &srgb8(b));
    let map = nv_flip::flip(fa, fb, nv_flip::DEFAULT_PIXELS_PER_DEGREE);
    let values = map.to_vec();
    let flip = values.iter().map(|&v| v as f64).sum::<f64>() / values.len().max(1) as f64;
    Ok(Comparison {
        rmse,
        psnr,
        mae: ae / n,
        flip,
        mean_a,
        mean_b,
        width: a.width,
        height: a.height,
    })
}

/// A signed difference map: per pixel the mean over channels of `a - b` times `scale`, red
/// where `a` is brighter, blue where `b` is (linear values, clamped to 1 when written).
pub fn difference_image(a: &Image, b: &Image, scale: f64) -> Result<Image> {
    same_size(a, b)?;
    let pixels = a
        .pixels
        .iter()
        .zip(&b.pixels)
        .map(|(p, q)| {
            let d = (0..3).map(|k| (p[k] - q[k]) as f64).sum::<f64>() / 3.0 * scale;
            if d >= 0.0 {
                [d as f32, 0.0, 0.0]
            } else {
                [0.0, 0.0, -d as f32]
            }
        })
        .collect();
    Ok(Image {
        width: a.width,
        height: a.height,
        pixels,
    })
}

/// A separable pixel filter, as a weight over the offset `u` (in pixels) from a pixel's centre.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Kernel {
    /// The pixel's own box: weight 1 on `|u| < 1/2`.
    Box,
    /// A Gaussian of standard deviation `sigma` pixels, truncated at 3 sigma.
    Gaussian { sigma: f64 },
    /// The quadratic B-spline of knot spacing `v` pixels (a box of `v` convolved with a tent of
    /// `v` each side: what a trilinear read of voxels `v` wide does to a line), support
    /// `|u| < 3 v / 2`, variance `v^2 / 4`.
    Quadratic { v: f64 },
}

impl Kernel {
    fn weight(self, u: f64) -> f64 {
        match self {
            Kernel::Box => f64::from(u8::from(u.abs() < 0.5)),
            Kernel::Gaussian { sigma } => {
                if u.abs() <= 3.0 * sigma {
                    (-u * u / (2.0 * sigma * sigma)).exp()
                } else {
                    0.0
                }
            }
            Kernel::Quadratic { v } => {
                let t = u.abs() / v;
                if t < 0.5 {
                    0.75 - t * t
                } else if t < 1.5 {
                    0.5 * (1.5 - t) * (1.5 - t)
                } else {
                    0.0
                }
            }
        }
    }

    fn support(self) -> f64 {
        match self {
            Kernel::Box => 0.5,
            Kernel::Gaussian { sigma } => 3.0 * sigma,
            Kernel::Quadratic { v } => 1.5 * v,
        }
    }
}

/// An image `k` times finer filtered down to one value per pixel with `kernel` centred on the
/// pixel (weights taken at the fine pixels' centres and normalised; edges clamped). With
/// `Kernel::Box` it is `box_average` at offset 0; a smooth kernel of the box's variance is
/// what a perfect one-sample prefilter that is not a box would give; with `k = 1`, a blur.
pub fn kernel_average(fine: &Image, k: u32, kernel: Kernel) -> Result<Image> {
    if k == 0 || !fine.width.is_multiple_of(k) || !fine.height.is_multiple_of(k) {
        return Err(Error::usage(format!(
            "kernel_average: {}x{} is not a multiple of {k}",
            fine.width, fine.height
        )));
    }
    let kf = k as f64;
    let reach = (kernel.support() * kf).ceil() as i64 + 1;
    let half = (k / 2) as i64;
    // The weights of fine pixels `c - reach ..= c + reach` around fine pixel `c = k X + k / 2`
    // (rounded down), each at its centre's offset from the pixel's centre `k X + k / 2`
    // (the same for every pixel), normalised.
    let taps: Vec<(i64, f64)> = (-reach..=reach)
        .map(|o| {
            let u = ((half + o) as f64 + 0.5 - kf / 2.0) / kf;
            (o, kernel.weight(u))
        })
        .filter(|&(_, w)| w > 0.0)
        .collect();
    let total: f64 = taps.iter().map(|t| t.1).sum();
    let (fw, fh) = (fine.width as i64, fine.height as i64);
    let (width, height) = (fine.width / k, fine.height / k);
    // Rows first: fine rows, coarse columns.
    let rows: Vec<[f64; 3]> = (0..fh * width as i64)
        .map(|i| {
            let (x, fy) = (i % width as i64, i / width as i64);
            let centre = k as i64 * x + half;
            let mut acc = [0.0f64; 3];
            for &(o, w) in &taps {
                let p = fine.pixels[(fy * fw + (centre + o).clamp(0, fw - 1)) as usize];
                for (a, v) in acc.iter_mut().zip(p) {
                    *a += w * v as f64;
                }
            }
            acc.map(|a| a / total)
        })
        .collect();
    let pixels = (0..height as i64 * width as i64)
        .map(|i| {
            let (x, y) = (i % width as i64, i / width as i64);
            let centre = k as i64 * y + half;
            let mut acc = [0.0f64; 3];
            for &(o, w) in &taps {
                let p = rows[((centre + o).clamp(0, fh - 1) * width as i64 + x) as usize];
                for (a, v) in acc.iter_mut().zip(p) {
                    *a += w * v;
                }
            }
            acc.map(|a| (a / total) as f32)
        })
        .collect();
    Ok(Image {
        width,
        height,
        pixels,
    })
}

/// The detail at a pixel's scale of two images of one view: each image minus its blur by a
/// Gaussian of one pixel. Returns each detail's RMS over pixels and channels and their
/// correlation (1: the same detail in the same places, 0: unrelated).
pub fn detail_correlation(a: &Image, b: &Image) -> Result<(f64, f64, f64)> {
    same_size(a, b)?;
    let blur = Kernel::Gaussian { sigma: 1.0 };
    let (ba, bb) = (kernel_average(a, 1, blur)?, kernel_average(b, 1, blur)?);
    let (mut aa, mut ab, mut bb2) = (0.0f64, 0.0f64, 0.0f64);
    for (((p, q), pb), qb) in a
        .pixels
        .iter()
        .zip(&b.pixels)
        .zip(&ba.pixels)
        .zip(&bb.pixels)
    {
        for c in 0..3 {
            let (x, y) = ((p[c] - pb[c]) as f64, (q[c] - qb[c]) as f64);
            aa += x * x;
            ab += x * y;
            bb2 += y * y;
        }
    }
    let n = (a.pixels.len() * 3).max(1) as f64;
    let corr = if aa > 0.0 && bb2 > 0.0 {
        ab / (aa * bb2).sqrt()
    } else {
        0.0
    };
    Ok(((aa / n).sqrt(), (bb2 / n).sqrt(), corr))
}

fn same_size(a: &Image, b: &Image) -> Result<()> {
    if (a.width, a.height) != (b.width, b.height) {
        return Err(Error::usage(format!(
            "images differ in size: {}x{} and {}x{}",
            a.width, a.height, b.width, b.height
        )));
    }
    Ok(())
}

fn same_sizes(images: &[Image]) -> Result<(u32, u32)> {
    let first = images
        .first()
        .ok_or_else(|| Error::usage("no images given".to_string()))?;
    for b in images {
        same_size(first, b)?;
    }
    Ok((first.width, first.height))
}

/// The per-pixel mean of images of one size (independent renders averaged into one with the
/// sum of their samples).
pub fn mean(images: &[Image]) -> Result<Image> {
    let (width, height) = same_sizes(images)?;
    let n = images.len() as f64;
    let pixels = (0..images[0].pixels.len())
        .map(|i| {
            let mut acc = [0.0f64; 3];
            for img in images {
                for (a, v) in acc.iter_mut().zip(img.pixels[i]) {
                    *a += v as f64;
                }
            }
            acc.map(|a| (a / n) as f32)
        })
        .collect();
    Ok(Image {
        width,
        height,
        pixels,
    })
}

/// The image a box filter `k` fine pixels wide gives from `fine` (rendered at `k` times the
/// size): pixel `(x, y)` is the mean of fine pixels `k x + dx .. k x + dx + k` by `k y + dy ..`,
/// the box moved by `(dx, dy)` fine pixels (a camera moved by `dx / k` pixels); fine pixels past
/// the border are the nearest border pixel's. With `(0, 0)` it is the `k`-times smaller image
/// of the fine one's samples.
pub fn box_average(fine: &Image, k: u32, (dx, dy): (i64, i64)) -> Result<Image> {
    if k == 0 || !fine.width.is_multiple_of(k) || !fine.height.is_multiple_of(k) {
        return Err(Error::usage(format!(
            "box_average: {}x{} is not a multiple of {k}",
            fine.width, fine.height
        )));
    }
    let (fw, fh, k) = (fine.width as i64, fine.height as i64, k as i64);
    let (width, height) = (fine.width / k as u32, fine.height / k as u32);
    let pixels = (0..height as i64 * width as i64)
        .map(|i| {
            let (x, y) = (i % width as i64, i / width as i64);
            let mut acc = [0.0f64; 3];
            for fy in (k * y + dy)..(k * y + dy + k) {
                let row = fy.clamp(0, fh - 1) * fw;
                for fx in (k * x + dx)..(k * x + dx + k) {
                    let p = fine.pixels[(row + fx.clamp(0, fw - 1)) as usize];
                    for (a, v) in acc.iter_mut().zip(p) {
                        *a += v as f64;
                    }
                }
            }
            acc.map(|a| (a / (k * k) as f64) as f32)
        })
        .collect();
    Ok(Image {
        width,
        height,
        pixels,
    })
}

/// Shift variance of renders of one view whose cameras differ by sub-pixel offsets: the RMS
/// over pixels and channels of each value's standard deviation across the renders. A perfect
/// prefilter as wide as a pixel varies little under a sub-pixel shift; point sampling of
/// detail finer than a pixel varies as much as the detail's contrast.
pub fn shift_variance(images: &[Image]) -> Result<f64> {
    same_sizes(images)?;
    let n = images.len() as f64;
    let values = images[0].pixels.len() * 3;
    let mut sum_var = 0.0f64;
    for i in 0..images[0].pixels.len() {
        for k in 0..3 {
            let m = images
                .iter()
                .map(|img| img.pixels[i][k] as f64)
                .sum::<f64>()
                / n;
            sum_var += images
                .iter()
                .map(|img| (img.pixels[i][k] as f64 - m).powi(2))
                .sum::<f64>()
                / n;
        }
    }
    Ok((sum_var / values.max(1) as f64).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_averages_of_a_ramp_sit_at_the_boxes_centres() {
        // On a linear ramp (fine pixel centre x + 1/2 has value x) a box's mean is the ramp at
        // its centre: pixel X of a 4-wide box moved by d fine pixels is 4 X + d + 1.5, until
        // the box passes the border (there the border's value repeats).
        let fine = Image {
            width: 32,
            height: 8,
            pixels: (0..32 * 8)
                .map(|i| [(i % 32) as f32, (i / 32) as f32, 1.0])
                .collect(),
        };
        for d in [-3i64, -1, 0, 1, 3] {
            let img = box_average(&fine, 4, (d, 0)).expect("multiple of 4");
            assert_eq!((img.width, img.height), (8, 2));
            for x in 1..7 {
                let p = img.pixels[x];
                assert!(
                    (p[0] - (4 * x as i64 + d) as f32 - 1.5).abs() < 1e-5,
                    "{d} {x} {p:?}"
                );
                assert!((p[1] - 1.5).abs() < 1e-5 && p[2] == 1.0);
            }
        }
        // At the left border, moved 3 left: fine pixels -3..0 read pixel 0 (value 0).
        let left = box_average(&fine, 4, (-3, 0))
            .expect("multiple of 4")
            .pixels[0][0];
        assert!((left - 0.0).abs() < 1e-6, "{left}");
        assert!(box_average(&fine, 3, (0, 0)).is_err());
    }

    #[test]
    fn mean_and_shift_variance_of_known_images() {
        // Two images that differ by c everywhere: the mean is halfway and every value's
        // standard deviation across them is c / 2; one image alone varies by nothing.
        let a = gradient(7, 5, 1.0);
        let mut b = a.clone();
        for p in &mut b.pixels {
            p[1] += 0.3;
        }
        let m = mean(&[a.clone(), b.clone()]).expect("same size");
        for (p, q) in m.pixels.iter().zip(&a.pixels) {
            assert!((p[1] - q[1] - 0.15).abs() < 1e-6 && p[0] == q[0]);
        }
        // Only channel 1 varies: RMS over the three channels of (0, 0.15, 0).
        let sv = shift_variance(&[a.clone(), b]).expect("same size");
        assert!((sv - 0.15 / 3f64.sqrt()).abs() < 1e-6, "{sv}");
        assert_eq!(shift_variance(std::slice::from_ref(&a)).expect("one"), 0.0);
        assert!(mean(&[a, gradient(6, 5, 1.0)]).is_err());
        assert!(mean(&[]).is_err());
    }

    fn gradient(w: u32, h: u32, k: f32) -> Image {
        Image {
            width: w,
            height: h,
            pixels: (0..w * h)
                .map(|i| {
                    [
                        (i % w) as f32 / w as f32 * k,
                        0.5,
                        (i / w) as f32 / h as f32,
                    ]
                })
                .collect(),
        }
    }

    #[test]
    fn exr_round_trip_is_exact_and_png_within_quantisation() {
        let dir = tempfile::tempdir().expect("tempdir");
        let img = gradient(17, 9, 1.0);
        let exr = dir.path().join("a.exr");
        write(&exr, &img).expect("writes");
        assert_eq!(read(&exr).expect("reads"), img);
        let png = dir.path().join("a.png");
        write(&png, &img).expect("writes");
        let back = read(&png).expect("reads");
        for (p, q) in img.pixels.iter().zip(&back.pixels) {
            for k in 0..3 {
                // One 8-bit sRGB step is at most 1/255 * d(linear)/d(srgb) <= 0.013.
                assert!((p[k] - q[k]).abs() < 0.013, "{p:?} vs {q:?}");
            }
        }
        assert_eq!(
            encode_exr(&img).expect("exr"),
            encode_exr(&img).expect("exr")
        );
    }

    #[test]
    fn kernel_averages_match_the_box_and_keep_a_ramps_centre_and_the_kernels_variance() {
        // The box kernel is box_average; every symmetric kernel returns a linear ramp's value at
        // the pixel's centre (away from the edges) and keeps constants; a single bright fine
        // pixel next to a pixel's centre spreads over the coarse pixels as the kernel's weights.
        let fine = gradient(64, 48, 1.0);
        let boxed = kernel_average(&fine, 8, Kernel::Box).expect("multiple of 8");
        assert_eq!(boxed, box_average(&fine, 8, (0, 0)).expect("multiple of 8"));
        for kernel in [
            Kernel::Box,
            Kernel::Gaussian { sigma: 0.3 },
            Kernel::Quadratic { v: 0.58 },
        ] {
            let img = kernel_average(&fine, 8, kernel).expect("multiple of 8");
            assert_eq!((img.width, img.height), (8, 6));
            for y in 1..5 {
                for x in 1..7 {
                    let p = img.pixels[y * 8 + x];
                    let want = boxed.pixels[y * 8 + x];
                    assert!((p[0] - want[0]).abs() < 1e-5, "{kernel:?} {x} {y}");
                    assert!((p[1] - 0.5).abs() < 1e-6);
                }
            }
        }
        // The quadratic B-spline's continuous variance is v^2 / 4; sampled at fine pixel centres
        // 1/16 of a pixel apart, it differs by at most (1/16)^2 / 12.
        let v = 0.577;
        let (mut sum, mut var) = (0.0f64, 0.0f64);
        for i in -40..40 {
            let u = (i as f64 + 0.5) / 16.0;
            let w = Kernel::Quadratic { v }.weight(u);
            sum += w;
            var += w * u * u;
        }
        assert!((var / sum - v * v / 4.0).abs() < 1.0 / 16.0f64.powi(2) / 12.0 + 1e-9);
        assert!((sum / 16.0 - v).abs() < 1e-3, "unit area per v: {sum}");
        assert!(kernel_average(&fine, 7, Kernel::Box).is_err());
        // At k = 1 a Gaussian is a blur: a ramp stays (away from the edges), and a single bright
        // pixel spreads into the sampled Gaussian of unit sum.
        let blurred = kernel_average(&fine, 1, Kernel::Gaussian { sigma: 1.5 }).expect("k = 1");
        for y in 0..48 {
            for x in 5..59 {
                let i = y * 64 + x;
                assert!(
                    (blurred.pixels[i][0] - fine.pixels[i][0]).abs() < 1e-4,
                    "{x} {y}"
                );
            }
        }
        let mut dot = Image {
            width: 21,
            height: 21,
            pixels: vec![[0.0; 3]; 21 * 21],
        };
        dot.pixels[10 * 21 + 10] = [1.0; 3];
        let spread = kernel_average(&dot, 1, Kernel::Gaussian { sigma: 1.0 }).expect("k = 1");
        let g = |i: i64| (-(i * i) as f64 / 2.0).exp();
        let norm: f64 = (-3..=3).map(g).sum();
        let sum: f64 = spread.pixels.iter().map(|p| p[0] as f64).sum();
        assert!((sum - 1.0).abs() < 1e-5, "{sum}");
        for (dx, dy) in [(0i64, 0i64), (1, 0), (2, -1), (3, 3)] {
            let got = spread.pixels[((10 + dy) * 21 + 10 + dx) as usize][0] as f64;
            let want = g(dx) * g(dy) / (norm * norm);
            assert!((got - want).abs() < 1e-6, "{dx} {dy}: {got} vs {want}");
        }
    }

    #[test]
    fn detail_correlation_of_known_images() {
        // A checkerboard (all detail at the pixel's scale) against itself, its negative and a
        // constant: correlation 1, -1 and 0; scaling one image scales its RMS only.
        let board = Image {
            width: 16,
            height: 16,
            pixels: (0..256)
                .map(|i| [(((i % 16) + (i / 16)) % 2) as f32; 3])
                .collect(),
        };
        let mut negative = board.clone();
        let mut half = board.clone();
        for (n, h) in negative.pixels.iter_mut().zip(&mut half.pixels) {
            *n = n.map(|v| 1.0 - v);
            *h = h.map(|v| 0.5 * v);
        }
        let flat = Image {
            width: 16,
            height: 16,
            pixels: vec![[0.3; 3]; 256],
        };
        let (ra, rb, c) = detail_correlation(&board, &board).expect("same size");
        assert!(
            (c - 1.0).abs() < 1e-9 && (ra - rb).abs() < 1e-12 && ra > 0.3,
            "{ra} {c}"
        );
        let (_, _, c) = detail_correlation(&board, &negative).expect("same size");
        assert!((c + 1.0).abs() < 1e-9, "{c}");
        let (ra, rh, c) = detail_correlation(&board, &half).expect("same size");
        assert!(
            (c - 1.0).abs() < 1e-9 && (rh - 0.5 * ra).abs() < 1e-6,
            "{ra} {rh}"
        );
        let (_, rf, c) = detail_correlation(&board, &flat).expect("same size");
        assert_eq!((rf, c), (0.0, 0.0));
        assert!(detail_correlation(&board, &gradient(8, 8, 1.0)).is_err());
    }

    #[test]
    fn metrics_match_hand_computation() {
        let a = gradient(8, 8, 1.0);
        let mut b = a.clone();
        for p in &mut b.pixels {
            p[1] += 0.1;
        }
        let c = compare(&a, &b).expect("same size");
        // One channel of three off by 0.1: MSE = 0.01 / 3.
        assert!((c.rmse - (0.01f64 / 3.0).sqrt()).abs() < 1e-6);
        assert!((c.mae - 0.1 / 3.0).abs() < 1e-6);
        assert!((c.psnr - (-20.0 * c.rmse.log10())).abs() < 1e-9);
        assert!(c.flip > 0.0);
        let same = compare(&a, &a).expect("same size");
        assert_eq!((same.rmse, same.flip), (0.0, 0.0));
        assert!(compare(&a, &gradient(4, 8, 1.0)).is_err());
    }

    /// An EXR whose header claims a huge data window is refused from its header, before a
    /// pixel buffer is sized from it (the fuzzer found the allocation: 163 GB).
    #[test]
    fn a_forged_exr_size_is_refused_before_allocating() {
        let img = gradient(4, 3, 1.0);
        let mut bytes = encode_exr(&img).expect("encodes");
        let key = b"dataWindow\0box2i\0";
        let at = bytes
            .windows(key.len())
            .position(|w| w == key)
            .expect("a dataWindow attribute")
            + key.len()
            + 4;
        // xmin, ymin, xmax, ymax: make it 2^20 x 2^20.
        bytes[at + 8..at + 12].copy_from_slice(&((1i32 << 20) - 1).to_le_bytes());
        bytes[at + 12..at + 16].copy_from_slice(&((1i32 << 20) - 1).to_le_bytes());
        let e = band_from_bytes(Path::new("bomb.exr"), &bytes).expect_err("refused");
        assert!(e.to_string().contains("bomb.exr"), "{e}");
        // The untouched file still reads.
        let ok = band_from_bytes(Path::new("ok.exr"), &encode_exr(&img).unwrap()).expect("reads");
        assert_eq!(ok.image, img);
    }
}
