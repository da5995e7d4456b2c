//! 256-entry lookup tables for int8 -> int8 unary functions (sigmoid, softplus, SiLU, ...).
//!
//! With int8 input and int8 output every unary function is exactly a table of 256 bytes; the
//! host builds it from the function and the input and output quantization
//! (`quadbev_host::quantize::lut`), which makes the op exact (no approximation on the target).
//! Entry `lut_index(x) = x + 128` holds the output for input `x`, so the table reads in input
//! order from -128 to 127.

use crate::error::{check_len, Result};

/// A 256-entry int8 -> int8 table, indexed by [`lut_index`].
pub type Lut = [i8; 256];

/// The table index of input `x`: `x + 128`.
#[inline]
pub const fn lut_index(x: i8) -> usize {
    (x as i32 + 128) as usize
}

/// `output[i] = table[lut_index(input[i])]`.
pub fn apply_lut(input: &[i8], table: &Lut, output: &mut [i8]) -> Result<()> {
    check_len("lut output", input.len(), output.len())?;
    for (o, &x) in output.iter_mut().zip(input) {
        *o = table[lut_index(x)];
    }
    Ok(())
}

/// In place: `data[i] = table[lut_index(data[i])]`.
pub fn apply_lut_in_place(data: &mut [i8], table: &Lut) {
    for x in data.iter_mut() {
        *x = table[lut_index(*x)];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn applies_table_in_input_order() {
        // Table: negation, saturating -(-128) to 127.
        let mut t = [0i8; 256];
        for (i, e) in t.iter_mut().enumerate() {
            *e = (-(i as i32 - 128)).min(127) as i8;
        }
        assert_eq!(lut_index(-128), 0);
        assert_eq!(lut_index(127), 255);
        let x = [-128i8, -1, 0, 1, 127];
        let mut y = [0i8; 5];
        apply_lut(&x, &t, &mut y).unwrap();
        assert_eq!(y, [127, 1, 0, -1, -127]);
        let mut z = x;
        apply_lut_in_place(&mut z, &t);
        assert_eq!(z, y);
        assert!(apply_lut(&x, &t, &mut y[..4]).is_err());
    }
}
