//! Elementwise add, optimized. An int8 input has only 256 values, so the first two steps of
//! TFLite's add (`(x - zp) << 20`, then the input multiplier) are tabulated once per call
//! (two 256-entry `i32` tables, 2 KiB of stack); the per-element work is two table reads, an
//! add and the output multiply. The tables are filled by the reference's own step functions, so
//! the results are those of [`crate::kernels::add::add`] bit for bit.

use crate::error::{check_len, Result};
use crate::kernels::add::AddParams;
use crate::kernels::lut::lut_index;

use super::requant::BlockRequant;

/// Elements per block: table sums into a stack buffer, then one hoisted requantization.
const BLOCK: usize = 256;

fn tables(params: &AddParams) -> ([i32; 256], [i32; 256]) {
    let mut t1 = [0i32; 256];
    let mut t2 = [0i32; 256];
    for x in i8::MIN..=i8::MAX {
        t1[lut_index(x)] = params.scale1(x);
        t2[lut_index(x)] = params.scale2(x);
    }
    (t1, t2)
}

fn output_requant(p: &AddParams) -> BlockRequant {
    BlockRequant::new(
        p.output_multiplier,
        p.rounding,
        p.output_zero_point,
        p.clamp.min,
        p.clamp.max,
    )
}

/// Add; same contract and results as the reference [`crate::kernels::add::add`].
#[inline(always)] // so that the x86_64 AVX2 entry points compile this body with AVX2
pub fn add(a: &[i8], b: &[i8], params: &AddParams, output: &mut [i8]) -> Result<()> {
    params.check()?;
    check_len("add input 2", a.len(), b.len())?;
    check_len("add output", a.len(), output.len())?;
    let (t1, t2) = tables(params);
    let requant = output_requant(params);
    let mut acc = [0i32; BLOCK];
    for ((o, x), y) in output
        .chunks_mut(BLOCK)
        .zip(a.chunks(BLOCK))
        .zip(b.chunks(BLOCK))
    {
        for ((s, &x), &y) in acc.iter_mut().zip(x).zip(y) {
            *s = t1[lut_index(x)] + t2[lut_index(y)];
        }
        requant.run(&acc[..o.len()], o);
    }
    Ok(())
}

/// In-place add; same contract and results as [`crate::kernels::add::add_in_place`].
#[inline(always)] // so that the x86_64 AVX2 entry points compile this body with AVX2
pub fn add_in_place(a: &mut [i8], b: &[i8], params: &AddParams) -> Result<()> {
    params.check()?;
    check_len("add input 2", a.len(), b.len())?;
    let (t1, t2) = tables(params);
    let requant = output_requant(params);
    let mut acc = [0i32; BLOCK];
    for (x, y) in a.chunks_mut(BLOCK).zip(b.chunks(BLOCK)) {
        for ((s, &x), &y) in acc.iter_mut().zip(x.iter()).zip(y) {
            *s = t1[lut_index(x)] + t2[lut_index(y)];
        }
        requant.run(&acc[..x.len()], x);
    }
    Ok(())
}
