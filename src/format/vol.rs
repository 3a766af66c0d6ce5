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

/// The header of a `.vol` file: resolution, channels, bounding box; `None` when the bytes are
/// not a float32 version-3 grid of the size they declare.
pub fn header(bytes: &[u8]) -> Option<([u32; 3], u32, [f32; 6])> {
    if bytes.len() < 48 || &bytes[0..3] != b"VOL" || bytes[3] != 3 {
        return None;
    }
    let i = |k: usize| i32::from_le_bytes(bytes[k..k + 4].try_into().unwrap());
    let f = |k: usize| f32::from_le_bytes(bytes[k..k + 4].try_into().unwrap());
    if i(4) != 1 || (8..24).step_by(4).any(|k| i(k) <= 0) {
        return None;
    }
    let res = [i(8) as u32, i(12) as u32, i(16) as u32];
    let channels = i(20) as u32;
    let bbox = [f(24), f(28), f(32), f(36), f(40), f(44)];
    let n = res.iter().map(|&r| r as u64).product::<u64>() * channels as u64;
    (bytes.len() as u64 == 48 + 4 * n).then_some((res, channels, bbox))
}
