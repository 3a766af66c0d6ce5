//! Mitsuba's grid volume files (`.vol`, `formats/mitsuba.md`): the bytes `VOL`, version 3,
//! encoding 1 (float32), the resolution, the channel count, a bounding box, then the values
//! with x varying fastest, then y, then z, channels interleaved. All little-endian.

/// A dense grid of `res` voxels with `channels` values each, `data` in file order.
pub fn encode(res: [u32; 3], channels: u32, bbox: ([f32; 3], [f32; 3]), data: &[f32]) -> Vec<u8> {
    debug_assert_eq!(
        data.len(),
        res.iter().map(|&r| r as usize).product::<usize>() * channels as usize
    );
    let mut out = Vec::with_capacity(48 + data.len() * 4);
    out.extend_from_slice(b"VOL");
    out.push(3);
    out.extend_from_slice(&1i32.to_le_bytes());
    for r in res {
        out.extend_from_slice(&(r as i32).to_le_bytes());
    }
    out.extend_from_slice(&(channels as i32).to_le_bytes());
    for c in bbox.0.iter().chain(&bbox.1) {
        out.extend_from_slice(&c.to_le_bytes());
    }
    for v in data {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}
