//! The 256-entry table on NEON: the table sits in 16 vector registers, and 16 inputs at a
//! time are looked up with one `tbl` and three `tbx` over 64-byte quarters (`vqtbl4q_s8`,
//! `vqtbx4q_s8`): the index `x + 128` (`x ^ 0x80` as a byte) picks from quarter 0; after
//! subtracting 64 (wrapping), the lanes of quarter 1 fall in `0..64` and are filled by the
//! next `tbx`, the lanes already filled are at 192 or more and left alone (`tbx` keeps a lane
//! whose index is 64 or more); likewise quarters 2 and 3. Each lane is `table[x + 128]`, the
//! reference's byte ([`crate::kernels::lut::apply_lut`]); the last `len % 16` elements take
//! the scalar form. About 10 instructions per 16 elements against 4-5 per element scalar.

use crate::error::{check_len, Result};
use crate::kernels::lut::{lut_index, Lut};
use core::arch::aarch64::{
    vdupq_n_u8, veorq_u8, vld1q_s8, vld1q_s8_x4, vqtbl4q_s8, vqtbx4q_s8, vreinterpretq_u8_s8,
    vst1q_s8, vsubq_u8,
};

/// Looks up `n` elements (a multiple of 16) from `src` into `dst`.
///
/// # Safety
///
/// NEON must be available; `src` readable and `dst` writable for `n` bytes; the two are the
/// same pointer or do not overlap.
#[target_feature(enable = "neon")]
unsafe fn lut16(src: *const i8, dst: *mut i8, n: usize, table: &Lut) {
    // Safety (whole body): the table is 256 bytes, read as four 64-byte quarters; every
    // chunk `k..k + 16` is within `n`, so within the caller's bounds; each chunk is loaded
    // before it is stored, so `src == dst` is fine.
    unsafe {
        let t = table.as_ptr();
        let q0 = vld1q_s8_x4(t);
        let q1 = vld1q_s8_x4(t.add(64));
        let q2 = vld1q_s8_x4(t.add(128));
        let q3 = vld1q_s8_x4(t.add(192));
        let bias = vdupq_n_u8(0x80);
        let step = vdupq_n_u8(64);
        let mut k = 0;
        while k < n {
            let i0 = veorq_u8(vreinterpretq_u8_s8(vld1q_s8(src.add(k))), bias);
            let mut r = vqtbl4q_s8(q0, i0);
            let i1 = vsubq_u8(i0, step);
            r = vqtbx4q_s8(r, q1, i1);
            let i2 = vsubq_u8(i1, step);
            r = vqtbx4q_s8(r, q2, i2);
            let i3 = vsubq_u8(i2, step);
            r = vqtbx4q_s8(r, q3, i3);
            vst1q_s8(dst.add(k), r);
            k += 16;
        }
    }
}

/// `output[i] = table[lut_index(input[i])]`; the checks and bytes of the reference. The
/// kernel table calls it only where NEON is available.
pub(crate) fn apply_lut(input: &[i8], table: &Lut, output: &mut [i8]) -> Result<()> {
    check_len("lut output", input.len(), output.len())?;
    let n = input.len() / 16 * 16;
    // Safety: the table picks this kernel only where NEON is available
    // (`super::neon_available`); `input` and `output` hold `n` bytes each and are distinct
    // slices (one shared, one exclusive borrow).
    unsafe { lut16(input.as_ptr(), output.as_mut_ptr(), n, table) };
    for (o, &x) in output[n..].iter_mut().zip(&input[n..]) {
        *o = table[lut_index(x)];
    }
    Ok(())
}

/// In place: `data[i] = table[lut_index(data[i])]`; the bytes of the reference.
pub(crate) fn apply_lut_in_place(data: &mut [i8], table: &Lut) {
    let n = data.len() / 16 * 16;
    let p = data.as_mut_ptr();
    // Safety: as `apply_lut`, with source and destination the same pointer (each chunk is
    // loaded before it is stored).
    unsafe { lut16(p, p, n, table) };
    for x in data[n..].iter_mut() {
        *x = table[lut_index(*x)];
    }
}
