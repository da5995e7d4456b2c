//! Minimal `.npy` (format 1.0) writer (f32 and u8) and reader (f32): how the ONNX check hands
//! inputs and reference outputs to `tools/onnx_check.py`, and the training data's arrays.

use crate::{Error, Result};

/// The `.npy` bytes of an f32 array of `shape`.
pub fn to_npy(shape: &[usize], data: &[f32]) -> Vec<u8> {
    let mut out = npy_header("<f4", shape);
    for v in data {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

/// The `.npy` bytes of a u8 array of `shape`.
pub fn to_npy_u8(shape: &[usize], data: &[u8]) -> Vec<u8> {
    let mut out = npy_header("|u1", shape);
    out.extend_from_slice(data);
    out
}

/// The magic, version and header of an array of `descr` and `shape`.
fn npy_header(descr: &str, shape: &[usize]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape_txt = if dims.len() == 1 {
        format!("({},)", dims[0])
    } else {
        format!("({})", dims.join(", "))
    };
    let mut header =
        format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_txt}, }}");
    // Magic (6) + version (2) + length (2) + header, padded with spaces and '\n' to 64 bytes.
    let total = (10 + header.len() + 1).div_ceil(64) * 64;
    while 10 + header.len() + 1 < total {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out
}

/// Reads the data of an f32 `.npy` written by [`to_npy`] (or numpy, C order, `<f4`).
pub fn from_npy(bytes: &[u8]) -> Result<Vec<f32>> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" || bytes[6] != 1 {
        return Err(Error::format("npy", "not a version 1 .npy file"));
    }
    let hl = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    let header = std::str::from_utf8(bytes.get(10..10 + hl).unwrap_or_default())
        .map_err(|e| Error::format("npy", e))?;
    if !header.contains("'<f4'") || header.contains("'fortran_order': True") {
        return Err(Error::format(
            "npy",
            "only C-order little-endian f32 is supported",
        ));
    }
    let body = &bytes[10 + hl..];
    if !body.len().is_multiple_of(4) {
        return Err(Error::format("npy", "data is not a whole number of f32"));
    }
    Ok(body
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_aligned_header() {
        let b = to_npy(&[2, 3], &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        assert_eq!((10 + u16::from_le_bytes([b[8], b[9]]) as usize) % 64, 0);
        assert_eq!(from_npy(&b).unwrap(), vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        assert!(std::str::from_utf8(&b[10..74])
            .unwrap()
            .contains("'shape': (2, 3)"));
        assert!(from_npy(b"junk").is_err());
    }
}
