//! f32 Add and channel Concat.

use crate::{Error, Result};

/// `a + b`, same shapes.
pub fn add(a: &[f32], b: &[f32]) -> Result<Vec<f32>> {
    if a.len() != b.len() {
        return Err(Error::invalid("add: operands differ in size"));
    }
    Ok(a.iter().zip(b).map(|(x, y)| x + y).collect())
}

/// Concatenation along axis 1 of `[n][c_i][plane]` tensors: `parts` are (data, c_i).
pub fn concat(parts: &[(&[f32], usize)], n: usize, plane: usize) -> Result<Vec<f32>> {
    let total: usize = parts.iter().map(|p| p.1).sum();
    if parts.iter().any(|(d, c)| d.len() != n * c * plane) {
        return Err(Error::invalid(
            "concat: an input does not match its channel count",
        ));
    }
    let mut out = Vec::with_capacity(n * total * plane);
    for b in 0..n {
        for (d, c) in parts {
            out.extend_from_slice(&d[b * c * plane..(b + 1) * c * plane]);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_worked() {
        assert_eq!(add(&[1.0, 2.0], &[10.0, 20.0]).unwrap(), vec![11.0, 22.0]);
        assert!(add(&[1.0], &[1.0, 2.0]).is_err());
        // batch 2, plane 1: a has 1 channel, b has 2.
        let y = concat(&[(&[1.0, 2.0], 1), (&[10.0, 11.0, 20.0, 21.0], 2)], 2, 1).unwrap();
        assert_eq!(y, vec![1.0, 10.0, 11.0, 2.0, 20.0, 21.0]);
    }
}
