//! The kernel suite on the target: every conv path of this build
//! (`Target::current().conv_paths()`, the portable one and the Cortex-M DSP one on
//! thumbv7em) and the kernel table's pick against `conv2d_reference`, bit for bit, on seeded
//! random cases (shapes, strides, dilations, padding, groups, depthwise, zero points,
//! per-channel multipliers with left and right shifts, single and double rounding, clamps,
//! biases up to the format's bound, extreme operands), at two band sizes and as two row
//! ranges, with guard bytes past the output; random transposed convolutions through their
//! phase convolutions on every path; then the DSP requantization against
//! `fixed_point::requantize` on hand-worked corners. Prints one `suite ...` line; exits 0, 1 on a mismatch, 2 on an error,
//! 3 on a HardFault, 101 on a panic. Run by `tests/kernels_qemu.rs`.
#![no_std]
#![no_main]

use core::ptr::addr_of_mut;

use cortex_m as _;
use cortex_m_rt::{entry, exception, ExceptionFrame};
use quadbev_core::fixed_point::{requantize, QuantizedMultiplier, Rounding};
use quadbev_core::kernels::conv::{
    conv2d_reference, Conv2dParams, ConvGeometry, Padding, MAX_ABS_BIAS, MAX_KERNEL_DEPTH,
};
use quadbev_core::kernels::conv_dispatch::{
    conv2d, conv2d_rows, conv_scratch_len, ConvPath, ConvScratch, ConvStorage, ConvWeights,
};
use quadbev_core::kernels::transpose_conv::{transpose_conv2d_reference, TransposeConv2dParams};
use quadbev_core::kernels::transpose_conv_phases::{transpose_conv2d_phases, Phases};
use quadbev_core::kernels::table::{KernelTable, Target};
use quadbev_core::kernels::{Clamp, Nhwc, Requant};
use quadbev_fw_kernels::exit;
use quadbev_rng::SplitMix64;

/// Random conv cases (about 10 s under QEMU here).
const CASES: u32 = 2000;
/// Random transposed convolutions that decompose into phase convolutions.
const TCONV_CASES: u32 = 300;
/// Bytes past each output that must stay untouched.
const GUARD: usize = 32;
const MAX_ACT: usize = 8192;
const MAX_OUT: usize = 16384;
const MAX_W: usize = 16384;
const MAX_PACKED: usize = 40000;
const MAX_SCRATCH: usize = 40000;
const MAX_OC: usize = 48;

struct Bufs {
    x: [i8; MAX_ACT],
    w: [i8; MAX_W],
    want: [i8; MAX_OUT + GUARD],
    got: [i8; MAX_OUT + GUARD],
    packed: [i16; MAX_PACKED],
    scratch: [i16; MAX_SCRATCH],
    bias: [i32; MAX_OC],
    mult: [QuantizedMultiplier; MAX_OC],
}

static mut BUFS: Bufs = Bufs {
    x: [0; MAX_ACT],
    w: [0; MAX_W],
    want: [0; MAX_OUT + GUARD],
    got: [0; MAX_OUT + GUARD],
    packed: [0; MAX_PACKED],
    scratch: [0; MAX_SCRATCH],
    bias: [0; MAX_OC],
    mult: [QuantizedMultiplier::ZERO; MAX_OC],
};

fn pick(r: &mut SplitMix64, lo: usize, hi: usize) -> usize {
    r.range_usize(lo, hi + 1)
}

/// A random multiplier: mostly small (negative shifts), sometimes above 1 (left shifts),
/// in [0.5, 1) (shift 0), tiny (shift -31) or zero.
fn multiplier(r: &mut SplitMix64) -> QuantizedMultiplier {
    let real = match r.below(10) {
        0 => 1.0 + r.next_f64() * 40.0,
        1 => 0.5 + r.next_f64() * 0.5,
        2 => 2.4e-10 + r.next_f64() * 1e-9,
        3 => 0.0,
        4 => 1e-7 + r.next_f64() * 1e-6,
        _ => 1e-4 + r.next_f64() * 5e-2,
    };
    QuantizedMultiplier::from_real(real).unwrap_or(QuantizedMultiplier::ZERO)
}

struct Case {
    params: Conv2dParams,
    is: Nhwc,
    os: Nhwc,
    g: ConvGeometry,
    requant_zp: i32,
    clamp: Clamp,
    rounding: Rounding,
    with_bias: bool,
}

/// A random valid case, its operands written into `b`.
fn case(r: &mut SplitMix64, b: &mut Bufs) -> Case {
    loop {
        let kind = r.below(4); // 0 dense, 1 depthwise, 2 grouped, 3 depthwise multiplier 2
        let (groups, cin_g, cout_g) = match kind {
            0 => (1, pick(r, 1, 20), pick(r, 1, 24)),
            1 => {
                let c = pick(r, 1, 40);
                (c, 1, 1)
            }
            2 => (pick(r, 2, 3), pick(r, 1, 6), pick(r, 1, 10)),
            _ => (pick(r, 1, 8), 1, 2),
        };
        let (kh, kw) = match r.below(5) {
            0 => (1, 1),
            1 => (pick(r, 1, 5), pick(r, 1, 5)),
            _ => (3, 3),
        };
        // 1x1 kernels are unpadded half the time (the DSP path's per-channel tables).
        let padding = if (kh, kw) == (1, 1) && r.below(2) == 0 {
            Padding::NONE
        } else {
            Padding {
                top: pick(r, 0, 2),
                bottom: pick(r, 0, 2),
                left: pick(r, 0, 2),
                right: pick(r, 0, 2),
            }
        };
        let params = Conv2dParams {
            kernel_h: kh,
            kernel_w: kw,
            stride_h: pick(r, 1, 2),
            stride_w: pick(r, 1, 2),
            dilation_h: if r.below(5) == 0 { 2 } else { 1 },
            dilation_w: if r.below(5) == 0 { 2 } else { 1 },
            padding,
            groups,
            input_zero_point: r.range_usize(0, 256) as i32 - 128,
        };
        let is = Nhwc::new(
            pick(r, 1, 2),
            pick(r, 1, 10),
            pick(r, 1, 12),
            groups * cin_g,
        );
        let Ok(os) = params.output_shape(is, groups * cout_g) else {
            continue;
        };
        let Ok(g) = params.geometry(is, os) else {
            continue;
        };
        if g.input_len > MAX_ACT || g.output_len > MAX_OUT || g.weights_len > MAX_W || os.c > MAX_OC
        {
            continue;
        }
        // Operands: random, or at the extremes (|x - zp| = 255, |w| = 127) for the largest
        // accumulators of the shape.
        let extreme = r.below(6) == 0;
        let (xv, zp) = if r.below(2) == 0 {
            (-128i8, 127)
        } else {
            (127i8, -128)
        };
        let mut params = params;
        if extreme {
            params.input_zero_point = zp;
        }
        let sign = if r.below(2) == 0 { 127 } else { -127 };
        for v in b.x[..g.input_len].iter_mut() {
            *v = if extreme { xv } else { r.code_i8() };
        }
        for v in b.w[..g.weights_len].iter_mut() {
            *v = if extreme { sign } else { r.weight_i8() };
        }
        for c in 0..os.c {
            b.bias[c] = match r.below(8) {
                0 => 0,
                1 => MAX_ABS_BIAS,
                2 => -MAX_ABS_BIAS,
                3 => (r.next_u64() % (2 * MAX_ABS_BIAS as u64 + 1)) as i32 - MAX_ABS_BIAS,
                _ => (r.next_u64() % 200_001) as i32 - 100_000,
            };
            b.mult[c] = multiplier(r);
        }
        let requant_zp = r.range_usize(0, 256) as i32 - 128;
        let clamp = match r.below(3) {
            0 => Clamp::NONE,
            1 => Clamp {
                min: requant_zp as i8,
                max: 127,
            },
            _ => {
                let a = r.code_i8();
                let c = r.code_i8();
                Clamp {
                    min: a.min(c),
                    max: a.max(c),
                }
            }
        };
        let rounding = if r.below(4) == 0 {
            Rounding::Single
        } else {
            Rounding::Double
        };
        let g = params.geometry(is, os).unwrap_or(g);
        return Case {
            params,
            is,
            os,
            g,
            requant_zp,
            clamp,
            rounding,
            with_bias: r.below(8) != 0,
        };
    }
}

/// Runs `path` on the case with `band` rows per band into `b.got`, the whole layer, then
/// (`cut = Some(k)`) as the two row ranges `0..k` and `k..` (what the transposed
/// convolution's phases run); `Ok(true)` when it equals `b.want` and the guard is intact.
fn check_path(
    c: &Case,
    b: &mut Bufs,
    path: ConvPath,
    band: usize,
    cut: Option<usize>,
) -> quadbev_core::Result<bool> {
    let g = &c.g;
    let len = ConvWeights::packed_len(g, path)?;
    let packed = b
        .packed
        .get_mut(..len.i16s)
        .ok_or(quadbev_core::Error::InvalidParameter("suite packed buffer"))?;
    let weights = ConvWeights::pack(
        g,
        path,
        &b.w[..g.weights_len],
        ConvStorage {
            i16s: packed,
            i8s: &mut [],
            i32s: &mut [],
        },
    )?;
    let sl = conv_scratch_len(g, path, band)?;
    let scratch = b
        .scratch
        .get_mut(..sl.i16s)
        .ok_or(quadbev_core::Error::InvalidParameter("suite scratch"))?;
    let requant = Requant {
        multipliers: &b.mult[..g.output.c],
        output_zero_point: c.requant_zp,
        clamp: c.clamp,
        rounding: c.rounding,
    };
    b.got.fill(0x5a);
    let bias = if c.with_bias {
        Some(&b.bias[..g.output.c])
    } else {
        None
    };
    match cut {
        None => conv2d(
            c.is,
            &b.x[..g.input_len],
            &weights,
            bias,
            &requant,
            c.os,
            &mut b.got[..g.output_len],
            ConvScratch {
                i16s: scratch,
                u8s: &mut [],
            },
        )?,
        Some(k) => {
            let rows = c.os.n * c.os.h;
            let k = k.min(rows);
            let (lo, hi) = b.got[..g.output_len].split_at_mut(k * c.os.w * c.os.c);
            for (range, out) in [(0..k, lo), (k..rows, hi)] {
                conv2d_rows(
                    c.is,
                    &b.x[..g.input_len],
                    &weights,
                    bias,
                    &requant,
                    c.os,
                    range,
                    out,
                    ConvScratch {
                        i16s: &mut *scratch,
                        u8s: &mut [],
                    },
                )?;
            }
        }
    }
    let n = g.output_len;
    Ok(b.got[..n] == b.want[..n] && b.got[n..n + GUARD].iter().all(|&v| v == 0x5a))
}

/// The DSP requantization against `requantize` on hand-worked corners; returns the number of
/// values checked, or the first mismatch.
#[cfg(target_arch = "arm")]
fn requant_corners() -> Result<u32, (i32, i32, QuantizedMultiplier, i32, Rounding)> {
    use quadbev_core::kernels::thumbv7em::requant::{requant_column, ChannelQ, OutQ};
    const N: usize = 48;
    let mut checked = 0u32;
    let shifts = [0, -1, -2, -7, -15, -22, -23, -31, 1, 5, 30];
    let mults = [0, 1 << 30, (1 << 30) + 1, 3 << 29, i32::MAX];
    let zps = [-128, -5, 0, 127];
    let clamps = [(-128i8, 127i8), (0, 127), (-20, 90)];
    let depths = [144usize, MAX_KERNEL_DEPTH];
    let mut accs = [[0i32; 2]; N];
    let mut sums = [[0i32; 2]; N];
    let mut out = [0i8; 3 * N + 3];
    for &depth in &depths {
        let max_sum = (depth * 255 * 127) as i32;
        let fast_edge = (1 << 30) - max_sum - 1;
        let biases = [
            0,
            1,
            -1,
            12345,
            -12345,
            fast_edge,
            -fast_edge,
            fast_edge + 1,
            MAX_ABS_BIAS,
            -MAX_ABS_BIAS,
        ];
        for &shift in &shifts {
            for &m in &mults {
                let Ok(qm) = QuantizedMultiplier::from_parts(m, shift) else {
                    continue;
                };
                for &bias in &biases {
                    for &zp in &zps {
                        for &(lo, hi) in &clamps {
                            for rounding in [Rounding::Double, Rounding::Single] {
                                let o = OutQ {
                                    zero_point: zp,
                                    lo: lo as i32,
                                    hi: hi as i32,
                                    rounding,
                                };
                                let q = ChannelQ::new(qm, bias, depth, &o);
                                // Sums: the extremes, ties of both roundings around 0 and at
                                // the right shift's half step, and a spread.
                                let e = (-shift).clamp(0, 31) as u32;
                                let half = 1i64 << e.min(30);
                                for i in 0..N {
                                    let s: i64 = match i {
                                        0 => max_sum as i64,
                                        1 => -(max_sum as i64),
                                        2..=17 => (i as i64 - 10) * half - bias as i64,
                                        18..=33 => (i as i64 - 26) - bias as i64,
                                        _ => (i as i64 - 40) * 7919 * (1 + e as i64),
                                    };
                                    let s = s.clamp(-(max_sum as i64), max_sum as i64) as i32;
                                    sums[i] = [s, s];
                                    accs[i] =
                                        [q.init.wrapping_add(2 * s), q.init.wrapping_add(2 * s)];
                                }
                                for k in 0..2 {
                                    out.fill(0x5a);
                                    requant_column(&accs, k, &q, &o, &mut out, k, 3);
                                    for i in 0..N {
                                        let x = sums[i][k] + bias;
                                        let want = requantize(x, qm, rounding, zp, lo, hi);
                                        let got = out[k + 3 * i];
                                        let one = q.one(accs[i][k], &o);
                                        if got != want || one != want {
                                            return Err((x, bias, qm, zp, rounding));
                                        }
                                        checked += 1;
                                    }
                                    // Nothing written between the strided outputs.
                                    for (j, v) in out.iter().enumerate() {
                                        if j % 3 != k && *v != 0x5a {
                                            return Err((-1, bias, qm, zp, rounding));
                                        }
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
    }
    // The one saturating case of the doubling high multiply, i32::MIN * i32::MIN, needs a
    // negative significand, which the multiplier contract rejects: the DSP path never sees it.
    if QuantizedMultiplier::from_parts(i32::MIN, 0).is_ok() {
        return Err((i32::MIN, 0, QuantizedMultiplier::ZERO, 0, Rounding::Double));
    }
    Ok(checked)
}

#[cfg(not(target_arch = "arm"))]
fn requant_corners() -> Result<u32, (i32, i32, QuantizedMultiplier, i32, Rounding)> {
    Ok(0)
}

/// Random transposed convolutions that decompose into phases (kernels 1-4, strides 1-2,
/// crops below the kernel): `transpose_conv2d_phases` on every conv path of the build at two
/// band sizes against `transpose_conv2d_reference`, guard bytes past the output. Returns the
/// runs, or the exit code (1 mismatch, 2 error) after printing the case.
fn tconv_phases(r: &mut SplitMix64, b: &mut Bufs, paths: &[ConvPath]) -> Result<u32, i32> {
    let mut runs = 0u32;
    let mut i = 0u32;
    while i < TCONV_CASES {
        let (kh, kw) = (pick(r, 1, 4), pick(r, 1, 4));
        let (sh, sw) = (pick(r, 1, 2), pick(r, 1, 2));
        let params = TransposeConv2dParams {
            kernel_h: kh,
            kernel_w: kw,
            stride_h: sh,
            stride_w: sw,
            padding: Padding {
                top: pick(r, 0, kh - 1),
                bottom: pick(r, 0, kh - 1),
                left: pick(r, 0, kw - 1),
                right: pick(r, 0, kw - 1),
            },
            input_zero_point: r.range_usize(0, 256) as i32 - 128,
        };
        let is = Nhwc::new(pick(r, 1, 2), pick(r, 1, 8), pick(r, 1, 9), pick(r, 1, 20));
        let oc = pick(r, 1, 24);
        let Ok(os) = params.output_shape(is, oc) else {
            continue;
        };
        let (Ok(in_len), Ok(out_len)) = (is.len(), os.len()) else {
            continue;
        };
        let w_len = oc * kh * kw * is.c;
        if in_len > MAX_ACT || out_len > MAX_OUT || w_len > MAX_W || oc > MAX_OC {
            continue;
        }
        let Ok(Some(phases)) = Phases::of(&params, is, os) else {
            continue;
        };
        for v in b.x[..in_len].iter_mut() {
            *v = r.code_i8();
        }
        for v in b.w[..w_len].iter_mut() {
            *v = r.weight_i8();
        }
        for c in 0..oc {
            b.bias[c] = (r.next_u64() % 200_001) as i32 - 100_000;
            b.mult[c] = multiplier(r);
        }
        let zp = r.range_usize(0, 256) as i32 - 128;
        let requant = Requant {
            multipliers: &b.mult[..oc],
            output_zero_point: zp,
            clamp: Clamp::NONE,
            rounding: if r.below(4) == 0 {
                Rounding::Single
            } else {
                Rounding::Double
            },
        };
        let bias = Some(&b.bias[..oc]);
        let x = &b.x[..in_len];
        let w = &b.w[..w_len];
        if let Err(e) = transpose_conv2d_reference(
            &params,
            is,
            x,
            w,
            bias,
            &requant,
            os,
            &mut b.want[..out_len],
        ) {
            semihosting::println!("tconv case {i}: reference error {e:?}");
            return Err(2);
        }
        for &path in paths {
            for band in [1, 3] {
                let Ok(need) = phases.scratch_i16s(path, band) else {
                    return Err(2);
                };
                let Some(scratch) = b.scratch.get_mut(..need) else {
                    continue; // larger than the suite's buffer
                };
                b.got.fill(0x5a);
                let got = transpose_conv2d_phases(
                    &params,
                    is,
                    x,
                    w,
                    bias,
                    &requant,
                    os,
                    &mut b.got[..out_len],
                    path,
                    band,
                    scratch,
                );
                if let Err(e) = got {
                    semihosting::println!("tconv case {i} path {}: error {e:?}", path.name());
                    return Err(2);
                }
                if b.got[..out_len] != b.want[..out_len]
                    || b.got[out_len..out_len + GUARD].iter().any(|&v| v != 0x5a)
                {
                    semihosting::println!(
                        "MISMATCH tconv case {i} path {} band {band}: {params:?} in {is:?} out {os:?}",
                        path.name()
                    );
                    return Err(1);
                }
                runs += 1;
            }
        }
        i += 1;
    }
    Ok(runs)
}

#[entry]
fn main() -> ! {
    // Safety: the entry point runs once and is the only user of BUFS.
    let b = unsafe { &mut *addr_of_mut!(BUFS) };
    let mut r = SplitMix64::new(0x13_d5e5);
    let paths = Target::current().conv_paths();
    let detected = KernelTable::detect();
    let mut convs = 0u32;
    let mut dsp_convs = 0u32;
    let mut pointwise_dw = 0u32;
    let mut row_runs = 0u32;
    for i in 0..CASES {
        let c = case(&mut r, b);
        let g = c.g;
        let requant = Requant {
            multipliers: &b.mult[..g.output.c],
            output_zero_point: c.requant_zp,
            clamp: c.clamp,
            rounding: c.rounding,
        };
        let bias = if c.with_bias {
            Some(&b.bias[..g.output.c])
        } else {
            None
        };
        if let Err(e) = conv2d_reference(
            &c.params,
            c.is,
            &b.x[..g.input_len],
            &b.w[..g.weights_len],
            bias,
            &requant,
            c.os,
            &mut b.want[..g.output_len],
        ) {
            semihosting::println!("case {i}: reference error {e:?}");
            exit(2)
        }
        let picked = detected.conv_path(&g);
        let p = &c.params;
        pointwise_dw += u32::from(
            g.in_per_group == 1
                && g.out_per_group == 1
                && (p.kernel_h, p.kernel_w) == (1, 1)
                && p.padding == Padding::NONE,
        );
        for &path in paths.iter().chain(core::iter::once(&picked)) {
            if !path.fits(&g) {
                continue;
            }
            let cut = r.range_usize(0, c.os.n * c.os.h + 1);
            for (band, cut) in [(1, None), (c.os.h, None), (2, Some(cut))] {
                match check_path(&c, b, path, band, cut) {
                    Ok(true) => {
                        convs += 1;
                        dsp_convs += u32::from(path == ConvPath::Thumbv7emDsp);
                        row_runs += u32::from(cut.is_some());
                    }
                    Ok(false) => {
                        semihosting::println!(
                            "MISMATCH case {i} path {} band {band} cut {cut:?}: {:?} in {:?} out {:?} rounding {:?} clamp {:?} zp {} bias {}",
                            path.name(), c.params, c.is, c.os, c.rounding, c.clamp, c.requant_zp, c.with_bias
                        );
                        exit(1)
                    }
                    Err(e) => {
                        semihosting::println!("case {i} path {}: error {e:?}", path.name());
                        exit(2)
                    }
                }
            }
        }
    }
    let tconv_runs = match tconv_phases(&mut r, b, paths) {
        Ok(n) => n,
        Err(code) => exit(code),
    };
    let requant = match requant_corners() {
        Ok(n) => n,
        Err((x, bias, qm, zp, rounding)) => {
            semihosting::println!(
                "MISMATCH requant x={x} bias={bias} m={} shift={} zp={zp} {rounding:?}",
                qm.multiplier,
                qm.shift
            );
            exit(1)
        }
    };
    semihosting::println!(
        "suite ok target={} paths={} cases={CASES} pointwise_depthwise={pointwise_dw} conv_runs={convs} dsp_runs={dsp_convs} row_runs={row_runs} tconv_phase_runs={tconv_runs} requant_values={requant} detect_general={}",
        Target::current().name(),
        paths.len(),
        detected.kernel(quadbev_core::kernels::table::Family::Conv2d(
            quadbev_core::kernels::conv_layout::ConvLayout::General
        )).name()
    );
    exit(0)
}

#[exception]
unsafe fn HardFault(_ef: &ExceptionFrame) -> ! {
    exit(3)
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    semihosting::println!("panic: {info}");
    exit(101)
}
