//! Column codecs for section payloads: f32 columns byte-shuffled (all first bytes, then all
//! second bytes, ...), which lets zstd find the repetition in exponents and signs; u32 keys
//! as LEB128 deltas of a sorted sequence.

/// Little-endian f32 values, byte-shuffled.
pub fn put_f32(values: &[f32]) -> Vec<u8> {
    let n = values.len();
    let mut out = vec![0u8; n * 4];
    for (i, v) in values.iter().enumerate() {
        let b = v.to_le_bytes();
        for k in 0..4 {
            out[k * n + i] = b[k];
        }
    }
    out
}

/// The inverse of `put_f32`; `None` unless the length is a multiple of 4.
pub fn get_f32(bytes: &[u8]) -> Option<Vec<f32>> {
    if !bytes.len().is_multiple_of(4) {
        return None;
    }
    let n = bytes.len() / 4;
    Some(
        (0..n)
            .map(|i| {
                f32::from_le_bytes([bytes[i], bytes[n + i], bytes[2 * n + i], bytes[3 * n + i]])
            })
            .collect(),
    )
}

/// A strictly increasing u32 sequence as LEB128 deltas (the first from 0).
pub fn put_sorted_u32(values: &[u32]) -> Vec<u8> {
    let mut out = Vec::with_capacity(values.len() * 2);
    let mut prev = 0u32;
    for (i, &v) in values.iter().enumerate() {
        let mut d = if i == 0 { v } else { v - prev };
        prev = v;
        loop {
            let byte = (d & 0x7f) as u8;
            d >>= 7;
            if d == 0 {
                out.push(byte);
                break;
            }
            out.push(byte | 0x80);
        }
    }
    out
}

/// The inverse of `put_sorted_u32`, expecting exactly `count` values. `Err` gives the byte
/// offset of the problem: truncation, an over-long varint, overflow, or a non-increasing key.
pub fn get_sorted_u32(bytes: &[u8], count: usize) -> Result<Vec<u32>, (usize, String)> {
    let mut out = Vec::with_capacity(count.min(bytes.len()));
    let mut at = 0usize;
    let mut prev: u64 = 0;
    for i in 0..count {
        let start = at;
        let mut d: u64 = 0;
        let mut shift = 0;
        loop {
            let Some(&b) = bytes.get(at) else {
                return Err((at, format!("truncated: {i} of {count} keys")));
            };
            at += 1;
            d |= ((b & 0x7f) as u64) << shift;
            if b & 0x80 == 0 {
                break;
            }
            shift += 7;
            if shift > 28 {
                return Err((start, "over-long key delta".into()));
            }
        }
        if i > 0 && d == 0 {
            return Err((start, "keys are not strictly increasing".into()));
        }
        let v = if i == 0 { d } else { prev + d };
        if v > u32::MAX as u64 {
            return Err((start, "key overflows 32 bits".into()));
        }
        prev = v;
        out.push(v as u32);
    }
    if at != bytes.len() {
        return Err((at, format!("{} bytes after the last key", bytes.len() - at)));
    }
    Ok(out)
}

/// Little-endian u32 values.
pub fn put_u32(values: &[u32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// The inverse of `put_u32`; `None` unless the length is a multiple of 4.
pub fn get_u32(bytes: &[u8]) -> Option<Vec<u32>> {
    if !bytes.len().is_multiple_of(4) {
        return None;
    }
    Some(
        bytes
            .chunks_exact(4)
            .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect(),
    )
}

/// Source triangles as 12 f32 each (3 vertices, then the albedo), byte-shuffled.
pub fn put_triangles(tris: &[crate::texel::leaves::SourceTriangle]) -> Vec<u8> {
    let flat: Vec<f32> = tris
        .iter()
        .flat_map(|t| t.v.iter().flatten().copied().chain(t.albedo))
        .collect();
    put_f32(&flat)
}

/// The inverse of `put_triangles`: `None` if the length is not whole triangles or a value is not
/// finite.
pub fn get_triangles(bytes: &[u8]) -> Option<Vec<crate::texel::leaves::SourceTriangle>> {
    let v = get_f32(bytes)?;
    if v.len() % 12 != 0 || v.iter().any(|x| !x.is_finite()) {
        return None;
    }
    Some(
        v.chunks_exact(12)
            .map(|c| crate::texel::leaves::SourceTriangle {
                v: [[c[0], c[1], c[2]], [c[3], c[4], c[5]], [c[6], c[7], c[8]]],
                albedo: [c[9], c[10], c[11]],
            })
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f32_round_trip_is_bit_exact() {
        let v = vec![0.0, -0.0, 1.5, f32::MIN_POSITIVE, 3.1e7, -2.25];
        let back = get_f32(&put_f32(&v)).expect("length is a multiple of 4");
        assert_eq!(
            v.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
            back.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
        );
        assert!(get_f32(&[1, 2, 3]).is_none());
    }

    #[test]
    fn sorted_keys_round_trip_and_reject_corruption() {
        let v = vec![0, 1, 2, 200, 70000, u32::MAX];
        let b = put_sorted_u32(&v);
        assert_eq!(get_sorted_u32(&b, v.len()), Ok(v.clone()));
        assert!(get_sorted_u32(&b[..b.len() - 1], v.len()).is_err());
        assert!(get_sorted_u32(&b, v.len() - 1).is_err());
        assert!(get_sorted_u32(&[5, 0], 2).is_err());
        assert!(get_sorted_u32(&[0xff, 0xff, 0xff, 0xff, 0xff, 0x01], 1).is_err());
    }
}
