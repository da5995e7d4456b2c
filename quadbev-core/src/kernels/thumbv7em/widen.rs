//! Widening of the conv input band on Cortex-M DSP: `x - zp` as `i16`, four bytes per step.
//! One `ldr` of four input bytes, `sxtb16` twice (bytes 0 and 2, then 1 and 3, sign-extended
//! to halves), `ssub16` of the zero point from both halves (`x - zp` is in `[-255, 255]`: the
//! 16-bit difference is exact), `pkhbt` / `pkhtb` to put the halves back in byte order, two
//! `str`: 9 instructions for 4 elements (the plain loop takes about 6 an element). Unaligned
//! `ldr` / `str` are allowed on Armv7-M (the band is only 2-byte aligned).

use core::arch::asm;

/// `dst[i] = src[i] - zp` for `i < min(src.len(), dst.len())`.
pub(crate) fn widen_dsp(src: &[i8], zp: i16, dst: &mut [i16]) {
    let n = src.len().min(dst.len());
    let quads = n / 4;
    if quads > 0 {
        let zz = (zp as u16 as u32) * 0x0001_0001;
        // Safety: `quads * 4 <= n` bytes are read from `src` and `quads * 4` i16s written to
        // `dst` (both at most `n` long); register-only otherwise; the loop sets the flags.
        unsafe {
            asm!(
                "2:",
                "ldr {v}, [{s}], #4",
                "sxtb16 {e}, {v}",
                "sxtb16 {v}, {v}, ror #8",
                "ssub16 {e}, {e}, {zz}",
                "ssub16 {v}, {v}, {zz}",
                "pkhbt {t}, {e}, {v}, lsl #16",
                "pkhtb {v}, {v}, {e}, asr #16",
                "str {t}, [{d}], #4",
                "str {v}, [{d}], #4",
                "subs {n}, {n}, #1",
                "bne 2b",
                s = inout(reg) src.as_ptr() => _,
                d = inout(reg) dst.as_mut_ptr() => _,
                n = inout(reg) quads => _,
                zz = in(reg) zz,
                v = out(reg) _,
                e = out(reg) _,
                t = out(reg) _,
                options(nostack),
            );
        }
    }
    for i in quads * 4..n {
        dst[i] = src[i] as i16 - zp;
    }
}
