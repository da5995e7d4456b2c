//! Concatenation, optimized. An int8 input has only 256 values, so the requantization of an
//! input whose quantization differs from the output's is a 256-entry table, filled once per
//! call by the reference's own [`ConcatRequant::apply`]; each element is then one table read
//! instead of a fixed-point multiply. Inputs shorter than the table keep the per-element
//! form (filling it would cost more than it saves). Identical inputs are copied as in the
//! reference. The results are those of [`crate::kernels::concat::concat`] bit for bit.

use crate::error::Result;
use crate::fixed_point::Rounding;
use crate::kernels::concat::{check, ConcatInput, ConcatRequant};
use crate::kernels::lut::{lut_index, Lut};

/// Elements of an input below which it is requantized per element, not through a table.
const TABLE_MIN: usize = 256;

/// The table of `r`: entry [`lut_index`]`(x)` is `r.apply(x, ...)`.
fn table(r: &ConcatRequant, output_zero_point: i32, rounding: Rounding) -> Lut {
    let mut t = [0i8; 256];
    for x in i8::MIN..=i8::MAX {
        t[lut_index(x)] = r.apply(x, output_zero_point, rounding);
    }
    t
}

/// Concatenation along the axis of `(outer, _, inner)`; same contract and results as the
/// reference [`crate::kernels::concat::concat`].
pub fn concat(
    inputs: &[ConcatInput<'_>],
    outer: usize,
    inner: usize,
    output_zero_point: i32,
    rounding: Rounding,
    output: &mut [i8],
) -> Result<()> {
    let total_axis = check(inputs, outer, inner, output_zero_point, output.len())?;
    // Every block below is in bounds: the lengths were checked.
    let out_row = total_axis * inner;
    let mut offset = 0usize;
    for inp in inputs {
        let block = inp.axis_len * inner;
        let rows = output.chunks_exact_mut(out_row);
        let src = inp.data.chunks_exact(block);
        let r = &inp.requant;
        if r.identity {
            for (row, s) in rows.zip(src) {
                row[offset..offset + block].copy_from_slice(s);
            }
        } else if inp.data.len() >= TABLE_MIN {
            let t = table(r, output_zero_point, rounding);
            for (row, s) in rows.zip(src) {
                for (d, &x) in row[offset..offset + block].iter_mut().zip(s) {
                    *d = t[lut_index(x)];
                }
            }
        } else {
            for (row, s) in rows.zip(src) {
                for (d, &x) in row[offset..offset + block].iter_mut().zip(s) {
                    *d = r.apply(x, output_zero_point, rounding);
                }
            }
        }
        offset += block;
    }
    Ok(())
}

/// Concatenation along the channels of NHWC tensors of `pixels` pixels; same contract and
/// results as [`crate::kernels::concat::concat_channels`].
pub fn concat_channels(
    inputs: &[ConcatInput<'_>],
    pixels: usize,
    output_zero_point: i32,
    rounding: Rounding,
    output: &mut [i8],
) -> Result<()> {
    concat(inputs, pixels, 1, output_zero_point, rounding, output)
}
