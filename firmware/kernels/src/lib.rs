//! Shared parts of the kernel firmware (`kernel-bench`, `kernel-suite`): the four conv shapes
//! of issue 13 (per-channel requantization, double rounding, input zero point != 0), seeded
//! operands, one conv call on a chosen path, semihosting output and exit.
#![no_std]
#![deny(missing_docs)]

use quadbev_core::fixed_point::{QuantizedMultiplier, Rounding};
use quadbev_core::kernels::conv::{Conv2dParams, ConvGeometry, Padding};
use quadbev_core::kernels::conv_dispatch::{
    conv2d, conv_scratch_len, ConvPath, ConvScratch, ConvStorage, ConvWeights,
};
use quadbev_core::kernels::{Clamp, Nhwc, Requant};
use quadbev_core::Result;
use quadbev_rng::SplitMix64;

/// Largest input or output of a shape, bytes.
pub const MAX_ACT: usize = 32 * 96 * 32;
/// Largest OHWI weight count of a shape.
pub const MAX_WEIGHTS: usize = 32 * 9 * 16;
/// Largest packed weight count (`i16`) of a shape on any `i16` path.
pub const MAX_PACKED: usize = 8192;
/// Conv scratch (`i16`) for 4 output rows per band (the engine's band) of every shape.
pub const MAX_SCRATCH: usize = 32768;
/// Largest output channel count of a shape.
pub const MAX_OC: usize = 32;
/// Output rows per band, as the engine runs a conv.
pub const BAND_ROWS: usize = 4;

/// One benchmark shape.
#[derive(Debug, Clone, Copy)]
pub struct Shape {
    /// Its letter and description, as in issue 13.
    pub name: &'static str,
    /// Convolution parameters (the input zero point included).
    pub params: Conv2dParams,
    /// Input shape.
    pub input: Nhwc,
    /// Output channels.
    pub out_c: usize,
    /// Fused activation.
    pub clamp: Clamp,
}

const fn pad1() -> Padding {
    Padding {
        top: 1,
        bottom: 1,
        left: 1,
        right: 1,
    }
}

/// The four shapes of issue 13: a 3x3 s1 p1 16->16 at 32x96; b 1x1 32->32 at 16x48 with a
/// clamp; c depthwise 3x3 32 channels at 32x96; d 3x3 s2 p1 16->32 at 32x96 (input sizes).
pub const SHAPES: [Shape; 4] = [
    Shape {
        name: "a_conv3x3_s1_16x16_32x96",
        params: Conv2dParams {
            padding: pad1(),
            input_zero_point: -7,
            ..Conv2dParams::square(3)
        },
        input: Nhwc::new(1, 32, 96, 16),
        out_c: 16,
        clamp: Clamp::NONE,
    },
    Shape {
        name: "b_conv1x1_32x32_16x48_clamp",
        params: Conv2dParams {
            input_zero_point: 11,
            ..Conv2dParams::square(1)
        },
        input: Nhwc::new(1, 16, 48, 32),
        out_c: 32,
        clamp: Clamp { min: 3, max: 127 },
    },
    Shape {
        name: "c_depthwise3x3_32ch_32x96",
        params: Conv2dParams {
            padding: pad1(),
            groups: 32,
            input_zero_point: -13,
            ..Conv2dParams::square(3)
        },
        input: Nhwc::new(1, 32, 96, 32),
        out_c: 32,
        clamp: Clamp::NONE,
    },
    Shape {
        name: "d_conv3x3_s2_16x32_32x96",
        params: Conv2dParams {
            stride_h: 2,
            stride_w: 2,
            padding: pad1(),
            input_zero_point: 5,
            ..Conv2dParams::square(3)
        },
        input: Nhwc::new(1, 32, 96, 16),
        out_c: 32,
        clamp: Clamp::NONE,
    },
];

/// Caller buffers for one shape (statics of the firmware).
pub struct Buffers {
    /// Input activations.
    pub input: [i8; MAX_ACT],
    /// Output activations.
    pub output: [i8; MAX_ACT],
    /// OHWI weights.
    pub weights: [i8; MAX_WEIGHTS],
    /// Packed weights.
    pub packed: [i16; MAX_PACKED],
    /// Conv scratch.
    pub scratch: [i16; MAX_SCRATCH],
    /// Bias.
    pub bias: [i32; MAX_OC],
    /// Per-channel multipliers.
    pub mult: [QuantizedMultiplier; MAX_OC],
}

impl Buffers {
    /// All zero.
    pub const ZERO: Self = Self {
        input: [0; MAX_ACT],
        output: [0; MAX_ACT],
        weights: [0; MAX_WEIGHTS],
        packed: [0; MAX_PACKED],
        scratch: [0; MAX_SCRATCH],
        bias: [0; MAX_OC],
        mult: [QuantizedMultiplier::ZERO; MAX_OC],
    };
}

/// Output zero point of every shape.
pub const OUTPUT_ZERO_POINT: i32 = 3;

/// The geometry of a shape.
pub fn geometry(s: &Shape) -> Result<ConvGeometry> {
    let os = s.params.output_shape(s.input, s.out_c)?;
    s.params.geometry(s.input, os)
}

/// Multiply-accumulates of one call: output elements x kernel depth.
pub fn macs(g: &ConvGeometry) -> usize {
    g.output_len * g.depth
}

/// Fills input, weights, bias and multipliers of `g` from `seed` (multipliers `1e-4..2e-2`:
/// negative shifts, per channel).
pub fn fill(g: &ConvGeometry, b: &mut Buffers, seed: u64) {
    let mut r = SplitMix64::new(seed);
    for v in b.input[..g.input_len].iter_mut() {
        *v = r.code_i8();
    }
    for v in b.weights[..g.weights_len].iter_mut() {
        *v = r.weight_i8();
    }
    for c in 0..g.output.c {
        b.bias[c] = (r.next_u64() % 20001) as i32 - 10000;
        let real = 1e-4 + r.next_f64() * 2e-2;
        b.mult[c] = QuantizedMultiplier::from_real(real).unwrap_or(QuantizedMultiplier::ZERO);
    }
}

/// Packs `g`'s weights for `path` into `b.packed`, then runs `calls` convolutions on it with
/// the engine's band of [`BAND_ROWS`] rows; returns an FNV-1a 64 digest of the output.
pub fn run(
    s: &Shape,
    g: &ConvGeometry,
    path: ConvPath,
    b: &mut Buffers,
    calls: u32,
) -> Result<u64> {
    let len = ConvWeights::packed_len(g, path)?;
    let packed = b
        .packed
        .get_mut(..len.i16s)
        .ok_or(quadbev_core::Error::InvalidParameter(
            "bench packed buffer too small",
        ))?;
    let weights = ConvWeights::pack(
        g,
        path,
        &b.weights[..g.weights_len],
        ConvStorage {
            i16s: packed,
            i8s: &mut [],
            i32s: &mut [],
        },
    )?;
    let sl = conv_scratch_len(g, path, BAND_ROWS)?;
    let scratch = b
        .scratch
        .get_mut(..sl.i16s)
        .ok_or(quadbev_core::Error::InvalidParameter(
            "bench scratch too small",
        ))?;
    let requant = Requant {
        multipliers: &b.mult[..g.output.c],
        output_zero_point: OUTPUT_ZERO_POINT,
        clamp: s.clamp,
        rounding: Rounding::Double,
    };
    let out = &mut b.output[..g.output_len];
    for _ in 0..calls {
        conv2d(
            g.input,
            &b.input[..g.input_len],
            &weights,
            Some(&b.bias[..g.output.c]),
            &requant,
            g.output,
            out,
            ConvScratch {
                i16s: scratch,
                u8s: &mut [],
            },
        )?;
    }
    Ok(fnv1a(out))
}

/// FNV-1a 64 of bytes.
pub fn fnv1a(bytes: &[i8]) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for &b in bytes {
        h ^= b as u8 as u64;
        h = h.wrapping_mul(0x100_0000_01b3);
    }
    h
}

/// Exits QEMU with `code` through semihosting.
pub fn exit(code: i32) -> ! {
    semihosting::process::exit(code)
}
