//! f32 softmax over the channel axis of `[n][c][plane]` (max-subtracted).

use crate::{Error, Result};

/// Softmax in place over `c` channels of `n` batch items of `plane` pixels.
pub fn softmax(x: &mut [f32], n: usize, c: usize, plane: usize) -> Result<()> {
    if x.len() != n * c * plane || c == 0 {
        return Err(Error::invalid("softmax: bad input size"));
    }
    let mut mx = vec![0.0f32; plane];
    let mut sum = vec![0.0f32; plane];
    for item in x.chunks_exact_mut(c * plane) {
        mx.fill(f32::NEG_INFINITY);
        sum.fill(0.0);
        for ch in item.chunks_exact(plane) {
            for (m, &v) in mx.iter_mut().zip(ch) {
                *m = m.max(v);
            }
        }
        for ch in item.chunks_exact_mut(plane) {
            for ((v, m), s) in ch.iter_mut().zip(&mx).zip(sum.iter_mut()) {
                *v = (*v - m).exp();
                *s += *v;
            }
        }
        for ch in item.chunks_exact_mut(plane) {
            for (v, s) in ch.iter_mut().zip(&sum) {
                *v /= s;
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_worked() {
        // 2 channels, 2 pixels: pixel 0 has (0, ln 3) -> (1/4, 3/4); pixel 1 equal -> 1/2 each.
        let mut x = [0.0, 1000.0, 3f32.ln(), 1000.0];
        softmax(&mut x, 1, 2, 2).unwrap();
        assert!((x[0] - 0.25).abs() < 1e-6 && (x[2] - 0.75).abs() < 1e-6);
        assert_eq!((x[1], x[3]), (0.5, 0.5), "no overflow on large logits");
    }
}
