//! PNG and JPEG files decoded to RGBA8 texels, through the `png` and `zune-jpeg` crates.
//!
//! The conversions are the ones every texture reader makes, with no colour management (an ICC
//! profile, `gAMA` or `cHRM` is ignored, as glTF asks): PNG palettes, `tRNS` transparency and
//! bit depths under 8 expanded to 8 bits (`png::Transformations::EXPAND`), 16-bit samples rounded
//! to 8 bits as `(v + 128) / 257`, grey replicated into red, green and blue, a missing alpha 255;
//! JPEG decoded to its own RGB or grey (CMYK and YCCK converted to RGB by the decoder), without
//! its EXIF orientation.

/// The two formats textures may have, told by their first bytes (never by the file name).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Kind {
    Png,
    Jpeg,
}

const PNG_SIGNATURE: &[u8] = b"\x89PNG\r\n\x1a\n";
const JPEG_SIGNATURE: &[u8] = &[0xff, 0xd8, 0xff];

/// The format of `bytes`, or `None` when they are neither a PNG nor a JPEG.
pub(super) fn kind(bytes: &[u8]) -> Option<Kind> {
    if bytes.starts_with(PNG_SIGNATURE) {
        Some(Kind::Png)
    } else if bytes.starts_with(JPEG_SIGNATURE) {
        Some(Kind::Jpeg)
    } else {
        None
    }
}

/// The width and height the header of `bytes` declares, read without decoding any pixel.
pub(super) fn dimensions(kind: Kind, bytes: &[u8], max_alloc: u64) -> Result<(u32, u32), String> {
    match kind {
        Kind::Png => {
            let mut decoder = png_decoder(bytes, max_alloc);
            let info = decoder.read_header_info().map_err(|e| e.to_string())?;
            Ok((info.width, info.height))
        }
        Kind::Jpeg => {
            let mut decoder = jpeg_decoder(bytes, None);
            decoder.decode_headers().map_err(|e| e.to_string())?;
            let (w, h) = decoder.dimensions().ok_or("the JPEG has no frame header")?;
            Ok((w as u32, h as u32))
        }
    }
}

/// The texels of `bytes`, row 0 at the top: `(width, height, texels)`.
pub(super) fn rgba8(
    kind: Kind,
    bytes: &[u8],
    max_alloc: u64,
) -> Result<(u32, u32, Vec<[u8; 4]>), String> {
    match kind {
        Kind::Png => png_rgba8(bytes, max_alloc),
        Kind::Jpeg => jpeg_rgba8(bytes),
    }
}

fn png_decoder(bytes: &[u8], max_alloc: u64) -> png::Decoder<std::io::Cursor<&[u8]>> {
    let limits = png::Limits {
        bytes: usize::try_from(max_alloc).unwrap_or(usize::MAX),
    };
    png::Decoder::new_with_limits(std::io::Cursor::new(bytes), limits)
}

fn png_rgba8(bytes: &[u8], max_alloc: u64) -> Result<(u32, u32, Vec<[u8; 4]>), String> {
    let mut decoder = png_decoder(bytes, max_alloc);
    decoder.set_transformations(png::Transformations::EXPAND);
    let mut reader = decoder.read_info().map_err(|e| e.to_string())?;
    let (colour, depth) = reader.output_color_type();
    let channels = match colour {
        png::ColorType::Grayscale => 1,
        png::ColorType::GrayscaleAlpha => 2,
        png::ColorType::Rgb => 3,
        png::ColorType::Rgba => 4,
        // EXPAND turns a palette into RGB or RGBA.
        png::ColorType::Indexed => return Err("an indexed image the decoder did not expand".into()),
    };
    let sample = match depth {
        png::BitDepth::Eight => 1,
        png::BitDepth::Sixteen => 2,
        _ => return Err(format!("{depth:?} bits a sample after expansion")),
    };
    let size = reader
        .output_buffer_size()
        .ok_or("the image is too large to decode")?;
    let mut buffer = Vec::new();
    buffer
        .try_reserve_exact(size)
        .map_err(|_| "not enough memory to decode the image")?;
    buffer.resize(size, 0);
    let frame = reader.next_frame(&mut buffer).map_err(|e| e.to_string())?;
    let (width, height) = (frame.width, frame.height);
    let row = frame.line_size;
    let value = |s: &[u8]| -> u8 {
        if sample == 1 {
            s[0]
        } else {
            ((u16::from_be_bytes([s[0], s[1]]) as u32 + 128) / 257) as u8
        }
    };
    let mut texels = Vec::new();
    texels
        .try_reserve_exact(width as usize * height as usize)
        .map_err(|_| "not enough memory to decode the image")?;
    let pixel = channels * sample;
    for y in 0..height as usize {
        let line = &buffer[y * row..y * row + width as usize * pixel];
        texels.extend(line.chunks_exact(pixel).map(|p| {
            let c = |k: usize| value(&p[k * sample..]);
            match channels {
                1 => [c(0), c(0), c(0), 255],
                2 => [c(0), c(0), c(0), c(1)],
                3 => [c(0), c(1), c(2), 255],
                _ => [c(0), c(1), c(2), c(3)],
            }
        }));
    }
    Ok((width, height, texels))
}

fn jpeg_decoder(
    bytes: &[u8],
    out: Option<zune_core::colorspace::ColorSpace>,
) -> zune_jpeg::JpegDecoder<zune_core::bytestream::ZCursor<&[u8]>> {
    let mut options = zune_core::options::DecoderOptions::default()
        .set_strict_mode(false)
        .set_max_width(usize::MAX)
        .set_max_height(usize::MAX);
    if let Some(out) = out {
        options = options.jpeg_set_out_colorspace(out);
    }
    zune_jpeg::JpegDecoder::new_with_options(zune_core::bytestream::ZCursor::new(bytes), options)
}

fn jpeg_rgba8(bytes: &[u8]) -> Result<(u32, u32, Vec<[u8; 4]>), String> {
    use zune_core::colorspace::ColorSpace;
    let mut header = jpeg_decoder(bytes, None);
    header.decode_headers().map_err(|e| e.to_string())?;
    let (w, h) = header.dimensions().ok_or("the JPEG has no frame header")?;
    let input = header
        .input_colorspace()
        .ok_or("the JPEG has no frame header")?;
    // Grey stays grey, RGB(A) stays; anything else (CMYK, YCCK, ...) the decoder turns into RGB.
    let out = match input {
        ColorSpace::RGB | ColorSpace::RGBA | ColorSpace::Luma | ColorSpace::LumaA => input,
        _ => ColorSpace::RGB,
    };
    let channels = out.num_components();
    let mut buffer = Vec::new();
    let size = w * h * channels;
    buffer
        .try_reserve_exact(size)
        .map_err(|_| "not enough memory to decode the image")?;
    buffer.resize(size, 0);
    jpeg_decoder(bytes, Some(out))
        .decode_into(&mut buffer)
        .map_err(|e| e.to_string())?;
    let mut texels = Vec::new();
    texels
        .try_reserve_exact(w * h)
        .map_err(|_| "not enough memory to decode the image")?;
    texels.extend(buffer.chunks_exact(channels).map(|p| match channels {
        1 => [p[0], p[0], p[0], 255],
        2 => [p[0], p[0], p[0], p[1]],
        3 => [p[0], p[1], p[2], 255],
        _ => [p[0], p[1], p[2], p[3]],
    }));
    Ok((w as u32, h as u32, texels))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A PNG of `width` x `height` in `colour` and `depth` from raw `data` (and a palette and
    /// `tRNS` chunk where given), written by the png crate's encoder.
    fn png_file(
        width: u32,
        height: u32,
        colour: png::ColorType,
        depth: png::BitDepth,
        palette: Option<&[u8]>,
        trns: Option<&[u8]>,
        data: &[u8],
    ) -> Vec<u8> {
        let mut out = Vec::new();
        {
            let mut encoder = png::Encoder::new(&mut out, width, height);
            encoder.set_color(colour);
            encoder.set_depth(depth);
            if let Some(p) = palette {
                encoder.set_palette(p.to_vec());
            }
            if let Some(t) = trns {
                encoder.set_trns(t.to_vec());
            }
            let mut writer = encoder.write_header().unwrap();
            writer.write_image_data(data).unwrap();
        }
        out
    }

    fn decode(bytes: &[u8]) -> (u32, u32, Vec<[u8; 4]>) {
        let kind = kind(bytes).expect("a PNG or JPEG");
        let (w, h) = dimensions(kind, bytes, 1 << 30).unwrap();
        let out = rgba8(kind, bytes, 1 << 30).unwrap();
        assert_eq!((out.0, out.1), (w, h), "header and frame agree");
        out
    }

    #[test]
    fn every_png_layout_becomes_the_same_rgba8() {
        use png::{BitDepth as D, ColorType as C};
        // Two pixels of every layout: what each must decode to is written out by hand.
        let grey8 = png_file(2, 1, C::Grayscale, D::Eight, None, None, &[7, 200]);
        assert_eq!(decode(&grey8).2, [[7, 7, 7, 255], [200, 200, 200, 255]]);
        let grey_alpha = png_file(2, 1, C::GrayscaleAlpha, D::Eight, None, None, &[1, 2, 3, 4]);
        assert_eq!(decode(&grey_alpha).2, [[1, 1, 1, 2], [3, 3, 3, 4]]);
        let rgb = png_file(2, 1, C::Rgb, D::Eight, None, None, &[1, 2, 3, 4, 5, 6]);
        assert_eq!(decode(&rgb).2, [[1, 2, 3, 255], [4, 5, 6, 255]]);
        let rgba = png_file(
            1,
            2,
            C::Rgba,
            D::Eight,
            None,
            None,
            &[1, 2, 3, 4, 5, 6, 7, 8],
        );
        assert_eq!(decode(&rgba).2, [[1, 2, 3, 4], [5, 6, 7, 8]]);
        // 16 bits: (v + 128) / 257, so 0x8000 (32768) is the first value that rounds to 128.
        let rgb16 = png_file(
            1,
            1,
            C::Rgb,
            D::Sixteen,
            None,
            None,
            &[0x80, 0x00, 0x7f, 0xff, 0xff, 0xff],
        );
        assert_eq!(decode(&rgb16).2, [[128, 127, 255, 255]]);
        let grey16 = png_file(1, 1, C::Grayscale, D::Sixteen, None, None, &[0x01, 0x00]);
        assert_eq!(decode(&grey16).2, [[1, 1, 1, 255]], "(256 + 128) / 257 = 1");
        // A 1-bit grey image: 0 and 1 scale to 0 and 255; rows are padded to a byte.
        let bits = png_file(
            3,
            2,
            C::Grayscale,
            D::One,
            None,
            None,
            &[0b1010_0000, 0b0100_0000],
        );
        let (w, h, t) = decode(&bits);
        assert_eq!((w, h), (3, 2));
        let grey: Vec<u8> = t.iter().map(|p| p[0]).collect();
        assert_eq!(grey, [255, 0, 255, 0, 255, 0]);
        // A palette with tRNS: the second entry half transparent, entries past tRNS opaque.
        let palette = [10, 20, 30, 40, 50, 60, 70, 80, 90];
        let indexed = png_file(
            3,
            1,
            C::Indexed,
            D::Eight,
            Some(&palette),
            Some(&[255, 128]),
            &[0, 1, 2],
        );
        assert_eq!(
            decode(&indexed).2,
            [[10, 20, 30, 255], [40, 50, 60, 128], [70, 80, 90, 255]]
        );
        // A grey tRNS colour key: that grey becomes transparent.
        let keyed = png_file(2, 1, C::Grayscale, D::Eight, None, Some(&[0, 9]), &[9, 10]);
        assert_eq!(decode(&keyed).2, [[9, 9, 9, 0], [10, 10, 10, 255]]);
    }

    /// A baseline JPEG of one 8 x 8 block of grey 128, written by hand: every quantiser 1, a DC
    /// table and an AC table of one 1-bit code each (DC difference category 0, end of block),
    /// so the scan is the two bits `00` padded with ones.
    fn grey_jpeg() -> Vec<u8> {
        let mut out = vec![0xff, 0xd8];
        let mut segment = |marker: u8, body: &[u8]| {
            out.extend([0xff, marker]);
            out.extend(((body.len() + 2) as u16).to_be_bytes());
            out.extend(body);
        };
        let mut dqt = vec![0];
        dqt.extend([1u8; 64]);
        segment(0xdb, &dqt);
        segment(0xc0, &[8, 0, 8, 0, 8, 1, 1, 0x11, 0]);
        let one_code = |class: u8| {
            let mut t = vec![class, 1];
            t.extend([0u8; 15]);
            t.push(0);
            t
        };
        segment(0xc4, &one_code(0x00));
        segment(0xc4, &one_code(0x10));
        segment(0xda, &[1, 1, 0x00, 0, 63, 0]);
        out.extend([0x3f, 0xff, 0xd9]);
        out
    }

    #[test]
    fn a_grey_jpeg_decodes_to_its_grey() {
        let (w, h, t) = decode(&grey_jpeg());
        assert_eq!((w, h), (8, 8));
        assert!(t.iter().all(|p| *p == [128, 128, 128, 255]), "{t:?}");
    }

    #[test]
    fn formats_are_told_by_content() {
        assert_eq!(kind(PNG_SIGNATURE), Some(Kind::Png));
        assert_eq!(kind(&[0xff, 0xd8, 0xff, 0xe0]), Some(Kind::Jpeg));
        assert_eq!(kind(b"GIF89a"), None);
        assert_eq!(kind(b"\x89PN"), None, "a truncated signature");
    }

    #[test]
    fn a_truncated_png_is_an_error() {
        let rgb = png_file(
            4,
            4,
            png::ColorType::Rgb,
            png::BitDepth::Eight,
            None,
            None,
            &[9; 48],
        );
        for cut in [10, 30, rgb.len() - 13] {
            let part = &rgb[..cut];
            assert!(
                dimensions(Kind::Png, part, 1 << 30)
                    .and_then(|_| rgba8(Kind::Png, part, 1 << 30))
                    .is_err(),
                "cut at {cut}"
            );
        }
    }
}
