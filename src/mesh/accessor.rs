//! glTF accessors checked and read byte by byte: an accessor's elements inside its view and
//! the view inside its buffer, then every component decoded by its type (floats as they are,
//! normalized integers mapped as glTF 2.0 section 3.11 says). The gltf crate's own readers
//! index slices with unchecked arithmetic on counts from the file; what vtex reads through
//! them is checked here first, and the animation and skin data is read here instead.

use crate::error::{Error, Result};
use std::path::Path;

/// Check that an accessor's elements lie inside its view and the view inside its buffer.
pub(super) fn check_accessor(
    path: &Path,
    place: &str,
    a: &gltf::Accessor,
    buffers: &[Vec<u8>],
) -> Result<()> {
    let bad =
        |why: String| Error::input(path, Some(&format!("{place}, accessor {}", a.index())), why);
    if a.sparse().is_some() {
        return Err(bad("sparse accessors are not supported".into()));
    }
    let Some(view) = a.view() else {
        return Err(bad("accessor has no buffer view".into()));
    };
    if a.count() == 0 {
        return Err(bad("accessor has count 0".into()));
    }
    let size = a.size();
    let stride = view.stride().unwrap_or(size);
    if stride < size {
        return Err(bad(format!(
            "byteStride {stride} is smaller than the element size {size}"
        )));
    }
    let end = (a.count() - 1)
        .checked_mul(stride)
        .and_then(|x| x.checked_add(size))
        .and_then(|x| x.checked_add(a.offset()));
    let buffer_len = buffers
        .get(view.buffer().index())
        .map(|b| b.len())
        .unwrap_or(0);
    let view_end = view.offset().checked_add(view.length());
    match (end, view_end) {
        (Some(end), Some(view_end)) if end <= view.length() && view_end <= buffer_len => Ok(()),
        _ => Err(bad(format!(
            "{} elements of {size} bytes (stride {stride}) at offset {} overrun buffer view {} ({} bytes)",
            a.count(),
            a.offset(),
            view.index(),
            view.length()
        ))),
    }
}

/// The components of every element of accessor `a`, checked (bounds, finiteness) and decoded:
/// floats as they are, normalized integers to `[0, 1]` or `[-1, 1]` as glTF 2.0 section 3.11
/// maps them, other integers as their values.
pub(super) fn read_accessor(
    path: &Path,
    place: &str,
    a: &gltf::Accessor,
    buffers: &[Vec<u8>],
) -> Result<Vec<f64>> {
    use gltf::accessor::DataType as T;
    check_accessor(path, place, a, buffers)?;
    let view = a
        .view()
        .expect("check_accessor refuses an accessor without a view");
    let buffer = &buffers[view.buffer().index()];
    let size = a.size();
    let stride = view.stride().unwrap_or(size);
    let start = view.offset() + a.offset();
    let comps = a.dimensions().multiplicity();
    let bytes = a.data_type().size();
    let normalized = a.normalized();
    let mut out = Vec::with_capacity(a.count() * comps);
    for i in 0..a.count() {
        let e = start + i * stride;
        for c in 0..comps {
            let b = &buffer[e + c * bytes..e + (c + 1) * bytes];
            let v = match a.data_type() {
                T::F32 => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
                T::U8 if normalized => f64::from(b[0]) / 255.0,
                T::U8 => f64::from(b[0]),
                T::I8 if normalized => (f64::from(b[0] as i8) / 127.0).max(-1.0),
                T::I8 => f64::from(b[0] as i8),
                T::U16 if normalized => f64::from(u16::from_le_bytes([b[0], b[1]])) / 65535.0,
                T::U16 => f64::from(u16::from_le_bytes([b[0], b[1]])),
                T::I16 if normalized => {
                    (f64::from(i16::from_le_bytes([b[0], b[1]])) / 32767.0).max(-1.0)
                }
                T::I16 => f64::from(i16::from_le_bytes([b[0], b[1]])),
                T::U32 => f64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            };
            if !v.is_finite() {
                return Err(Error::input(
                    path,
                    Some(&format!("{place}, accessor {}", a.index())),
                    format!("element {i} is not finite"),
                ));
            }
            out.push(v);
        }
    }
    Ok(out)
}
