//! The convolution family: conv2d (standard, depthwise, grouped, 1x1, strided, dilated,
//! asymmetric padding), transposed conv and fully connected, optimized paths bit-exact with
//! their references; quantized-against-float bounds; bad parameters.

use super::harness::{self, check_bit_exact, skipped, table_candidates, Candidate};
use proptest::prelude::*;
use quadbev_core::fixed_point::{QuantizedMultiplier, Rounding};
use quadbev_core::kernels::conv::{conv2d_reference, Conv2dParams, Padding};
use quadbev_core::kernels::conv_dispatch::{
    conv2d, conv_scratch_len, ConvPath, ConvScratch, ConvScratchLen, ConvStorage, ConvWeights,
};
use quadbev_core::kernels::conv_layout::{scratch_len, ConvLayout, PackedConvWeights};
use quadbev_core::kernels::fully_connected::{fully_connected_reference, FcShape};
use quadbev_core::kernels::portable::conv::conv2d_portable;
use quadbev_core::kernels::table::{Family, KernelTable, Target};
use quadbev_core::kernels::transpose_conv::{transpose_conv2d_reference, TransposeConv2dParams};
use quadbev_core::kernels::transpose_conv_phases::{transpose_conv2d_phases, PackedPhases, Phases};
use quadbev_core::kernels::{Clamp, Nhwc, Requant};
use quadbev_core::{Error, Result};
use quadbev_rng::XorShift64Star;

/// xorshift64* ([`XorShift64Star`]), for filling tensors from one proptest-drawn seed.
struct Rng(XorShift64Star);
impl Rng {
    fn new(seed: u64) -> Self {
        Rng(XorShift64Star::new(seed))
    }
    fn next(&mut self) -> u64 {
        self.0.next_u64()
    }
    fn i8s(&mut self, n: usize) -> Vec<i8> {
        (0..n).map(|_| self.0.code_i8()).collect()
    }
    fn weights(&mut self, n: usize) -> Vec<i8> {
        (0..n).map(|_| self.0.weight_i8()).collect()
    }
    /// Uniform in `lo ..= hi`.
    fn range(&mut self, lo: i64, hi: i64) -> i64 {
        lo + (self.next() % (hi - lo + 1) as u64) as i64
    }
    fn unit(&mut self) -> f64 {
        self.0.next_f64()
    }
}

/// Requantization of a random case.
#[derive(Debug, Clone)]
struct Rq {
    multipliers: Vec<QuantizedMultiplier>,
    output_zero_point: i32,
    clamp: Clamp,
    rounding: Rounding,
}

impl Rq {
    fn random(r: &mut Rng, channels: usize) -> Self {
        let multipliers = (0..channels)
            .map(|_| QuantizedMultiplier::from_real(10f64.powf(-9.7 + 10.3 * r.unit())).unwrap())
            .collect();
        let a = r.range(-128, 127) as i8;
        let b = r.range(-128, 127) as i8;
        let clamp = if r.next().is_multiple_of(3) {
            Clamp::NONE
        } else {
            Clamp {
                min: a.min(b),
                max: a.max(b),
            }
        };
        Self {
            multipliers,
            output_zero_point: r.range(-128, 127) as i32,
            clamp,
            rounding: if r.next().is_multiple_of(2) {
                Rounding::Double
            } else {
                Rounding::Single
            },
        }
    }
    fn get(&self) -> Requant<'_> {
        Requant {
            multipliers: &self.multipliers,
            output_zero_point: self.output_zero_point,
            clamp: self.clamp,
            rounding: self.rounding,
        }
    }
}

fn random_bias(r: &mut Rng, channels: usize) -> Option<Vec<i32>> {
    (!r.next().is_multiple_of(4)).then(|| {
        (0..channels)
            .map(|_| r.range(-200_000, 200_000) as i32)
            .collect()
    })
}

#[derive(Debug, Clone)]
struct ConvCase {
    params: Conv2dParams,
    is: Nhwc,
    os: Nhwc,
    x: Vec<i8>,
    w: Vec<i8>,
    bias: Option<Vec<i32>>,
    rq: Rq,
    band_rows: usize,
}

/// Kinds of convolution the strategy draws.
#[derive(Debug, Clone, Copy)]
enum Kind {
    Standard,
    Depthwise,
    Grouped,
    Pointwise,
    /// 1x1 depthwise without padding (the input normalisation), which the Cortex-M DSP and
    /// NEON paths run as a table per channel.
    DepthwiseAffine,
}

fn conv_case() -> impl Strategy<Value = ConvCase> {
    (
        prop_oneof![
            Just(Kind::Standard),
            Just(Kind::Depthwise),
            Just(Kind::Grouped),
            Just(Kind::Pointwise),
            Just(Kind::DepthwiseAffine)
        ],
        any::<u64>(),
    )
        .prop_map(|(kind, seed)| {
            let mut r = Rng::new(seed | 1);
            let mut pick = |lo: i64, hi: i64| r.range(lo, hi) as usize;
            let (kh, kw) = match kind {
                Kind::Pointwise | Kind::DepthwiseAffine => (1, 1),
                _ => (pick(1, 4), pick(1, 4)),
            };
            let (groups, cin_g, cout_g) = match kind {
                Kind::Standard => (1, pick(1, 12), pick(1, 24)),
                Kind::Depthwise | Kind::DepthwiseAffine => (pick(1, 40), 1, 1),
                Kind::Grouped => (pick(2, 4), pick(1, 6), pick(1, 12)),
                Kind::Pointwise => (pick(1, 2), pick(1, 40), pick(1, 40)),
            };
            let stride_h = pick(1, 3);
            let stride_w = pick(1, 3);
            let dilation_h = pick(1, 2);
            let dilation_w = pick(1, 2);
            let padding = match kind {
                Kind::DepthwiseAffine => Padding::NONE,
                _ => Padding {
                    top: pick(0, 2),
                    bottom: pick(0, 2),
                    left: pick(0, 2),
                    right: pick(0, 2),
                },
            };
            let span_h = (kh - 1) * dilation_h + 1;
            let span_w = (kw - 1) * dilation_w + 1;
            let h = span_h.saturating_sub(padding.top + padding.bottom).max(1) + pick(0, 6);
            let w = span_w.saturating_sub(padding.left + padding.right).max(1) + pick(0, 8);
            let n = pick(1, 2);
            let params = Conv2dParams {
                kernel_h: kh,
                kernel_w: kw,
                stride_h,
                stride_w,
                dilation_h,
                dilation_w,
                padding,
                groups,
                input_zero_point: r.range(-128, 127) as i32,
            };
            let is = Nhwc::new(n, h, w, groups * cin_g);
            let os = params
                .output_shape(is, groups * cout_g)
                .expect("strategy builds valid shapes");
            let x = r.i8s(is.len().unwrap());
            let w = r.weights(groups * cout_g * kh * kw * cin_g);
            let bias = random_bias(&mut r, os.c);
            let rq = Rq::random(&mut r, os.c);
            let band_rows = r.range(1, os.h as i64 + 1) as usize;
            ConvCase {
                params,
                is,
                os,
                x,
                w,
                bias,
                rq,
                band_rows,
            }
        })
}

fn conv_len(c: &ConvCase) -> usize {
    c.os.len().unwrap()
}

fn conv_ref(c: &ConvCase, out: &mut [i8]) -> Result<()> {
    conv2d_reference(
        &c.params,
        c.is,
        &c.x,
        &c.w,
        c.bias.as_deref(),
        &c.rq.get(),
        c.os,
        out,
    )
}

type OptConv = fn(
    Nhwc,
    &[i8],
    &PackedConvWeights<'_>,
    Option<&[i32]>,
    &Requant<'_>,
    Nhwc,
    &mut [i8],
    &mut [i16],
) -> Result<()>;

/// Packs the case's weights and runs an optimized entry point with a scratch of the case's band.
fn conv_opt(c: &ConvCase, out: &mut [i8], f: OptConv) -> Result<()> {
    let g = c.params.geometry(c.is, c.os)?;
    let mut storage = vec![0i16; PackedConvWeights::packed_len(&g)?];
    let packed = PackedConvWeights::pack(&g, &c.w, &mut storage)?;
    let mut scratch = vec![0i16; scratch_len(&g, c.band_rows)?];
    f(
        c.is,
        &c.x,
        &packed,
        c.bias.as_deref(),
        &c.rq.get(),
        c.os,
        out,
        &mut scratch,
    )
}

fn conv_portable(c: &ConvCase, out: &mut [i8]) -> Result<()> {
    conv_opt(c, out, conv2d_portable)
}

/// Packs the case's weights for `path` and runs the dispatch entry point [`conv2d`] with a
/// scratch of the case's band.
fn conv_via_dispatch(c: &ConvCase, out: &mut [i8], path: ConvPath) -> Result<()> {
    let g = c.params.geometry(c.is, c.os)?;
    let len = ConvWeights::packed_len(&g, path)?;
    let (mut s16, mut s8, mut s32) = (
        vec![0i16; len.i16s],
        vec![0i8; len.i8s],
        vec![0i32; len.i32s],
    );
    let storage = ConvStorage {
        i16s: &mut s16,
        i8s: &mut s8,
        i32s: &mut s32,
    };
    let weights = ConvWeights::pack(&g, path, &c.w, storage)?;
    let sl = conv_scratch_len(&g, path, c.band_rows)?;
    let (mut a, mut b) = (vec![0i16; sl.i16s], vec![0u8; sl.u8s]);
    conv2d(
        c.is,
        &c.x,
        &weights,
        c.bias.as_deref(),
        &c.rq.get(),
        c.os,
        out,
        ConvScratch {
            i16s: &mut a,
            u8s: &mut b,
        },
    )
}

/// Every conv path of the compile target through the dispatch entry point, each forced on
/// every case (`path/<name>`; `u8 x s8` on depthwise layers too, where it is exact but never
/// chosen), the ones this CPU lacks reported as skipped; then `detect/<name>`, the path the
/// detected kernel table picks per layer (what the engine runs). `to_conv` turns a case into
/// a conv case.
fn path_candidates<C: 'static>(kernel: &str, to_conv: fn(&C) -> ConvCase) -> Vec<Candidate<C, i8>> {
    let mut v = Vec::new();
    for &path in Target::current().conv_paths() {
        let name = format!("path/{}", path.name());
        if !path.available() {
            skipped(kernel, &name, path.kernel());
            continue;
        }
        v.push(Candidate {
            name,
            run: Box::new(move |c: &C, o: &mut [i8]| conv_via_dispatch(&to_conv(c), o, path)),
        });
    }
    let table = KernelTable::detect();
    let general = table.kernel(Family::Conv2d(ConvLayout::General)).name();
    let depthwise = table.kernel(Family::Conv2d(ConvLayout::Depthwise)).name();
    v.push(Candidate {
        name: format!("detect/{general}+dw:{depthwise}"),
        run: Box::new(move |c: &C, o: &mut [i8]| {
            let c = to_conv(c);
            let path = table.conv_path(&c.params.geometry(c.is, c.os)?);
            conv_via_dispatch(&c, o, path)
        }),
    });
    v
}

/// Every optimized conv this target builds: the portable entry point called directly, then
/// [`path_candidates`].
fn conv_candidates() -> Vec<Candidate<ConvCase, i8>> {
    let mut v: Vec<Candidate<ConvCase, i8>> = vec![(
        "portable_direct",
        conv_portable as fn(&ConvCase, &mut [i8]) -> Result<()>,
    )
        .into()];
    v.extend(path_candidates("conv2d", ConvCase::clone));
    v
}

#[test]
fn detected_table_picks_an_available_path_per_layout() {
    let dw = Conv2dParams {
        groups: 8,
        padding: Padding::same(1),
        ..Conv2dParams::square(3)
    };
    let std3 = Conv2dParams {
        padding: Padding::same(1),
        ..Conv2dParams::square(3)
    };
    let pw = Conv2dParams::square(1);
    let strided = Conv2dParams {
        stride_h: 2,
        stride_w: 2,
        ..std3
    };
    let is = Nhwc::new(1, 8, 8, 8);
    // The best i16 path (depthwise layers) and the quad path taking the other layers when the
    // CPU has it, per target.
    let fastest_i16 = [
        ConvPath::AvxVnni,
        ConvPath::Avx2,
        ConvPath::Aarch64Neon,
        ConvPath::Portable,
    ]
    .into_iter()
    .find(|p| p.available())
    .unwrap();
    let quad = [ConvPath::Avx512VnniU8S8, ConvPath::Aarch64Dotprod]
        .into_iter()
        .find(|p| p.available());
    let table = KernelTable::detect();
    for (params, oc) in [(dw, 8), (std3, 16), (pw, 24), (strided, 16)] {
        let os = params.output_shape(is, oc).unwrap();
        let g = params.geometry(is, os).unwrap();
        let path = table.conv_path(&g);
        assert!(path.available(), "{path:?}");
        let want = match quad {
            Some(q) if ConvLayout::of(&g) == ConvLayout::General => q,
            _ => fastest_i16,
        };
        assert_eq!(path, want, "{params:?}");
        // Storage: only the path's own types are asked for.
        let len = ConvWeights::packed_len(&g, path).unwrap();
        let sl = conv_scratch_len(&g, path, 1).unwrap();
        if path.packs_i16() {
            assert!(len.i16s > 0 && len.i8s == 0 && len.i32s == 0 && sl.u8s == 0);
        } else {
            assert!(len.i16s == 0 && len.i8s > 0 && len.i32s > 0 && sl.i16s == 0);
        }
    }
    let g = dw.geometry(is, dw.output_shape(is, 8).unwrap()).unwrap();
    assert_eq!(ConvLayout::of(&g), ConvLayout::Depthwise);
    assert_ne!(table.conv_path(&g), ConvPath::Avx512VnniU8S8);
}

#[test]
fn conv2d_bit_exact() {
    check_bit_exact(
        "conv2d",
        conv_case(),
        harness::cases(harness::DEFAULT_CASES),
        conv_len,
        0x55,
        ("reference", conv_ref),
        &conv_candidates(),
    );
}

#[test]
#[ignore]
fn conv2d_bit_exact_long() {
    check_bit_exact(
        "conv2d long",
        conv_case(),
        harness::cases(harness::LONG_CASES),
        conv_len,
        0x55,
        ("reference", conv_ref),
        &conv_candidates(),
    );
}

#[derive(Debug, Clone)]
struct TconvCase {
    params: TransposeConv2dParams,
    is: Nhwc,
    os: Nhwc,
    x: Vec<i8>,
    w: Vec<i8>,
    bias: Option<Vec<i32>>,
    rq: Rq,
}

fn tconv_case() -> impl Strategy<Value = TconvCase> {
    any::<u64>().prop_map(|seed| {
        let mut r = Rng::new(seed | 1);
        let stride_h = r.range(1, 4) as usize;
        let stride_w = r.range(1, 4) as usize;
        let kh = r.range(1, 5) as usize;
        let kw = r.range(1, 5) as usize;
        let is = Nhwc::new(
            r.range(1, 2) as usize,
            r.range(1, 5) as usize,
            r.range(1, 5) as usize,
            r.range(1, 12) as usize,
        );
        let full_h = (is.h - 1) * stride_h + kh;
        let full_w = (is.w - 1) * stride_w + kw;
        let mut crop = |full: usize| {
            let a = r.range(0, ((full - 1) / 2).min(2) as i64) as usize;
            let b = r.range(0, ((full - 1) / 2).min(2) as i64) as usize;
            (a, b)
        };
        let (top, bottom) = crop(full_h);
        let (left, right) = crop(full_w);
        let params = TransposeConv2dParams {
            kernel_h: kh,
            kernel_w: kw,
            stride_h,
            stride_w,
            padding: Padding {
                top,
                bottom,
                left,
                right,
            },
            input_zero_point: r.range(-128, 127) as i32,
        };
        let oc = r.range(1, 12) as usize;
        let os = params.output_shape(is, oc).expect("valid transposed shape");
        TconvCase {
            params,
            is,
            os,
            x: r.i8s(is.len().unwrap()),
            w: r.weights(oc * kh * kw * is.c),
            bias: random_bias(&mut r, oc),
            rq: Rq::random(&mut r, oc),
        }
    })
}

fn tconv_ref(c: &TconvCase, out: &mut [i8]) -> Result<()> {
    transpose_conv2d_reference(
        &c.params,
        c.is,
        &c.x,
        &c.w,
        c.bias.as_deref(),
        &c.rq.get(),
        c.os,
        out,
    )
}

/// The phase convolutions of `c` on `path` (`band_rows` phase rows a band), or `None` when
/// the layer has no decomposition (the engine then runs the plain kernel).
fn tconv_phases(
    c: &TconvCase,
    o: &mut [i8],
    path: ConvPath,
    band_rows: usize,
) -> Option<Result<()>> {
    let phases = match Phases::of(&c.params, c.is, c.os) {
        Ok(Some(p)) => p,
        Ok(None) => return None,
        Err(e) => return Some(Err(e)),
    };
    let mut scratch = vec![0i16; phases.scratch_i16s(path, band_rows).ok()?];
    Some(transpose_conv2d_phases(
        &c.params,
        c.is,
        &c.x,
        &c.w,
        c.bias.as_deref(),
        &c.rq.get(),
        c.os,
        o,
        path,
        band_rows,
        &mut scratch,
    ))
}

/// Every transposed conv of the kernel table (portable, AVX2 on x86-64), then the phase
/// convolutions on every conv path of the target that runs row ranges (`phases/<path>`, 1 and
/// 3 phase rows a band; a layer without a decomposition takes the plain kernel, as in the
/// engine).
fn tconv_candidates() -> Vec<Candidate<TconvCase, i8>> {
    let mut v = table_candidates(
        "transpose_conv2d",
        Family::TransposeConv2d,
        |t, c: &TconvCase, o| {
            t.transpose_conv2d(
                &c.params,
                c.is,
                &c.x,
                &c.w,
                c.bias.as_deref(),
                &c.rq.get(),
                c.os,
                o,
            )
        },
    );
    for &path in Target::current().conv_paths() {
        if path == ConvPath::Thumbv7emDsp {
            continue; // runs whole layers only: the engine keeps the plain kernel there
        }
        for band_rows in [1usize, 3] {
            let name = format!("phases/{}/band{band_rows}", path.name());
            if !path.available() {
                skipped("transpose_conv2d", &name, path.kernel());
                continue;
            }
            v.push(Candidate {
                name,
                run: Box::new(move |c: &TconvCase, o: &mut [i8]| {
                    tconv_phases(c, o, path, band_rows).unwrap_or_else(|| tconv_ref(c, o))
                }),
            });
        }
    }
    v
}

/// Hand-picked layers that decompose (the lane head's x2 with a 4 x 4 kernel and padding 1,
/// its x4 with 8 x 8 and padding 2 is 16 phases: none; 3 x 3 stride 2 with output padding;
/// 2 x 2 stride 2; stride 1 x 2; batches of 2), every available path, row ranges split
/// anywhere: the reference's bytes.
#[test]
fn transpose_conv2d_phases_equal_the_reference_on_decomposable_layers() {
    let mut r = Rng::new(0x7c0f);
    let mut tried = 0;
    for (k, s, pad, is, oc) in [
        ((4, 4), (2, 2), Padding::same(1), Nhwc::new(1, 7, 9, 16), 8),
        ((4, 4), (2, 2), Padding::same(1), Nhwc::new(2, 5, 4, 3), 5),
        (
            (3, 3),
            (2, 2),
            Padding {
                top: 1,
                bottom: 0,
                left: 1,
                right: 0,
            },
            Nhwc::new(1, 6, 5, 8),
            4,
        ),
        ((2, 2), (2, 2), Padding::NONE, Nhwc::new(1, 4, 4, 12), 12),
        (
            (3, 4),
            (1, 2),
            Padding {
                top: 1,
                bottom: 1,
                left: 1,
                right: 1,
            },
            Nhwc::new(2, 3, 6, 7),
            9,
        ),
    ] {
        let params = TransposeConv2dParams {
            kernel_h: k.0,
            kernel_w: k.1,
            stride_h: s.0,
            stride_w: s.1,
            padding: pad,
            input_zero_point: r.range(-128, 127) as i32,
        };
        let os = params.output_shape(is, oc).unwrap();
        let c = TconvCase {
            params,
            is,
            os,
            x: r.i8s(is.len().unwrap()),
            w: r.weights(oc * k.0 * k.1 * is.c),
            bias: random_bias(&mut r, oc),
            rq: Rq::random(&mut r, oc),
        };
        let phases = Phases::of(&params, is, os).unwrap().expect("decomposes");
        assert_eq!(phases.iter().count(), s.0 * s.1);
        let mut want = vec![0i8; os.len().unwrap()];
        tconv_ref(&c, &mut want).unwrap();
        for &path in Target::current().conv_paths() {
            if path == ConvPath::Thumbv7emDsp || !path.available() {
                continue;
            }
            for band in [1, 2, 5] {
                let mut got = vec![0x55i8; want.len()];
                tconv_phases(&c, &mut got, path, band).unwrap().unwrap();
                assert_eq!(got, want, "{params:?} {is:?} {} band {band}", path.name());
                // Every split of the rows into two calls.
                let mut scratch = vec![0i16; phases.scratch_i16s(path, band).unwrap()];
                let (packed, room) =
                    PackedPhases::pack(&phases, path, &c.w, band, &mut scratch).unwrap();
                let rows = os.n * os.h;
                let row_bytes = os.w * os.c;
                for cut in 0..=rows {
                    let mut got = vec![0x55i8; want.len()];
                    let (a, b) = got.split_at_mut(cut * row_bytes);
                    let rq = c.rq.get();
                    packed
                        .run_rows(is, &c.x, c.bias.as_deref(), &rq, 0..cut, a, room)
                        .unwrap();
                    packed
                        .run_rows(is, &c.x, c.bias.as_deref(), &rq, cut..rows, b, room)
                        .unwrap();
                    assert_eq!(got, want, "{} cut {cut}", path.name());
                }
                tried += 1;
            }
        }
    }
    assert!(tried >= 15, "{tried} runs");
    // No decomposition: the lane head's x4 (16 phases), a kernel smaller than its stride.
    let x4 = TransposeConv2dParams {
        padding: Padding::same(2),
        ..TransposeConv2dParams::new(8, 4)
    };
    let is = Nhwc::new(1, 3, 3, 4);
    assert_eq!(
        Phases::of(&x4, is, x4.output_shape(is, 4).unwrap()),
        Ok(None)
    );
    let small = TransposeConv2dParams::new(1, 2);
    assert_eq!(
        Phases::of(&small, is, small.output_shape(is, 4).unwrap()),
        Ok(None)
    );
}

fn tconv_check(name: &str, cases: u32) {
    check_bit_exact(
        name,
        tconv_case(),
        cases,
        |c: &TconvCase| c.os.len().unwrap(),
        0x33,
        ("reference", tconv_ref),
        &tconv_candidates(),
    );
}

#[test]
fn transpose_conv2d_bit_exact() {
    tconv_check("transpose_conv2d", harness::cases(harness::DEFAULT_CASES));
}

#[test]
#[ignore]
fn transpose_conv2d_bit_exact_long() {
    tconv_check("transpose_conv2d long", harness::cases(harness::LONG_CASES));
}

#[derive(Debug, Clone)]
struct FcCase {
    shape: FcShape,
    zp: i32,
    x: Vec<i8>,
    w: Vec<i8>,
    bias: Option<Vec<i32>>,
    rq: Rq,
    band_rows: usize,
}

fn fc_case() -> impl Strategy<Value = FcCase> {
    any::<u64>().prop_map(|seed| {
        let mut r = Rng::new(seed | 1);
        let shape = FcShape {
            rows: r.range(1, 12) as usize,
            in_features: r.range(1, 70) as usize,
            out_features: r.range(1, 40) as usize,
        };
        FcCase {
            shape,
            zp: r.range(-128, 127) as i32,
            x: r.i8s(shape.rows * shape.in_features),
            w: r.weights(shape.out_features * shape.in_features),
            bias: random_bias(&mut r, shape.out_features),
            rq: Rq::random(&mut r, shape.out_features),
            band_rows: 1,
        }
    })
}

fn fc_ref(c: &FcCase, out: &mut [i8]) -> Result<()> {
    fully_connected_reference(
        &c.shape,
        &c.x,
        c.zp,
        &c.w,
        c.bias.as_deref(),
        &c.rq.get(),
        out,
    )
}

/// A fully connected layer as a 1x1 convolution case.
fn fc_as_conv(c: &FcCase) -> ConvCase {
    let (params, is, os) = c.shape.as_conv(c.zp);
    ConvCase {
        params,
        is,
        os,
        x: c.x.clone(),
        w: c.w.clone(),
        bias: c.bias.clone(),
        rq: c.rq.clone(),
        band_rows: c.band_rows,
    }
}

/// Every conv path of this target on the 1x1 convolution of a fully connected layer.
fn fc_candidates() -> Vec<Candidate<FcCase, i8>> {
    let mut v: Vec<Candidate<FcCase, i8>> = vec![(
        "portable_direct",
        (|c, o| conv_portable(&fc_as_conv(c), o)) as fn(&FcCase, &mut [i8]) -> Result<()>,
    )
        .into()];
    v.extend(path_candidates("fully_connected", fc_as_conv));
    v
}

fn fc_check(name: &str, cases: u32) {
    check_bit_exact(
        name,
        fc_case(),
        cases,
        |c: &FcCase| c.shape.rows * c.shape.out_features,
        0x11,
        ("reference", fc_ref),
        &fc_candidates(),
    );
}

#[test]
fn fully_connected_bit_exact() {
    fc_check("fully_connected", harness::cases(harness::DEFAULT_CASES));
}

#[test]
#[ignore]
fn fully_connected_bit_exact_long() {
    fc_check("fully_connected long", harness::cases(harness::LONG_CASES));
}

// ---------------------------------------------------------------------------------------------
// Quantized against float.

/// Float quantization of a random layer: input scale and zero point, per-channel weight scales,
/// a real bias, output scale and zero point.
struct FloatQuant {
    s_in: f64,
    zp_in: i32,
    s_w: Vec<f64>,
    bias_q: Vec<i32>,
    s_out: f64,
    zp_out: i32,
}

impl FloatQuant {
    fn random(r: &mut Rng, channels: usize, depth: usize) -> Self {
        let s_in = 10f64.powf(-3.0 + 2.0 * r.unit());
        let s_w: Vec<f64> = (0..channels)
            .map(|_| 10f64.powf(-3.0 + 2.0 * r.unit()))
            .collect();
        // Output scale near the accumulator's spread so outputs cover the int8 range.
        let spread = s_in * s_w[0] * 127.0 * 64.0 * (depth as f64).sqrt();
        let s_out = spread / 127.0 * (0.3 + r.unit());
        let bias_q = s_w
            .iter()
            .map(|&sw| {
                let b_real = (r.unit() - 0.5) * 2.0 * s_out * 20.0;
                (b_real / (s_in * sw)).round() as i32
            })
            .collect();
        Self {
            s_in,
            zp_in: r.range(-128, 127) as i32,
            s_w,
            bias_q,
            s_out,
            zp_out: r.range(-128, 127) as i32,
        }
    }

    fn multipliers(&self) -> Vec<QuantizedMultiplier> {
        self.s_w
            .iter()
            .map(|&sw| QuantizedMultiplier::from_real(self.s_in * sw / self.s_out).unwrap())
            .collect()
    }

    /// The float output (already computed on dequantized operands) on the output grid.
    fn quantize(&self, y: f64) -> i32 {
        ((y / self.s_out).round() as i64 + self.zp_out as i64).clamp(-128, 127) as i32
    }
}

#[test]
fn conv2d_quantized_against_float() {
    let mut runner = proptest::test_runner::TestRunner::new(ProptestConfig::with_cases(300));
    runner
        .run(&(conv_case(), any::<u64>()), |(c, seed)| {
            let mut r = Rng::new(seed | 1);
            let g = c.params.geometry(c.is, c.os).unwrap();
            let q = FloatQuant::random(&mut r, c.os.c, g.depth);
            let params = Conv2dParams {
                input_zero_point: q.zp_in,
                ..c.params
            };
            let g = params.geometry(c.is, c.os).unwrap();
            let m = q.multipliers();
            let mut out = vec![0i8; g.output_len];
            // Through the dispatch entry point, on the path the detected table picks.
            let case = ConvCase {
                params,
                bias: Some(q.bias_q.clone()),
                rq: Rq {
                    multipliers: m.clone(),
                    output_zero_point: q.zp_out,
                    clamp: Clamp::NONE,
                    rounding: Rounding::Double,
                },
                band_rows: c.os.h,
                ..c.clone()
            };
            let path = KernelTable::detect().conv_path(&g);
            conv_via_dispatch(&case, &mut out, path).unwrap();
            // Float convolution on the dequantized operands, written independently of the
            // kernels: signed padded coordinates.
            let p = &params;
            let (cin, cout) = (g.in_per_group, g.out_per_group);
            let mut i = 0;
            for n in 0..c.os.n {
                for oy in 0..c.os.h {
                    for ox in 0..c.os.w {
                        for oc in 0..c.os.c {
                            let grp = oc / cout;
                            let mut y = q.bias_q[oc] as f64 * q.s_in * q.s_w[oc];
                            for ky in 0..p.kernel_h {
                                for kx in 0..p.kernel_w {
                                    let iy = (oy * p.stride_h + ky * p.dilation_h) as i64
                                        - p.padding.top as i64;
                                    let ix = (ox * p.stride_w + kx * p.dilation_w) as i64
                                        - p.padding.left as i64;
                                    if iy < 0
                                        || ix < 0
                                        || iy >= c.is.h as i64
                                        || ix >= c.is.w as i64
                                    {
                                        continue; // padding is real 0
                                    }
                                    for ci in 0..cin {
                                        let xi = c.x[((n * c.is.h + iy as usize) * c.is.w
                                            + ix as usize)
                                            * c.is.c
                                            + grp * cin
                                            + ci];
                                        let wi = c.w
                                            [((oc * p.kernel_h + ky) * p.kernel_w + kx) * cin + ci];
                                        y += (xi as i32 - q.zp_in) as f64
                                            * q.s_in
                                            * (wi as f64 * q.s_w[oc]);
                                    }
                                }
                            }
                            let want = q.quantize(y);
                            let d = (out[i] as i32 - want).abs();
                            prop_assert!(d <= 1, "element {i}: {} vs float {want}", out[i]);
                            i += 1;
                        }
                    }
                }
            }
            Ok(())
        })
        .unwrap();
}

#[test]
fn fully_connected_quantized_against_float() {
    let mut runner = proptest::test_runner::TestRunner::new(ProptestConfig::with_cases(500));
    runner
        .run(&(fc_case(), any::<u64>()), |(c, seed)| {
            let mut r = Rng::new(seed | 1);
            let s = c.shape;
            let q = FloatQuant::random(&mut r, s.out_features, s.in_features);
            let m = q.multipliers();
            let rq = Requant {
                multipliers: &m,
                output_zero_point: q.zp_out,
                clamp: Clamp::NONE,
                rounding: Rounding::Double,
            };
            let mut out = vec![0i8; s.rows * s.out_features];
            fully_connected_reference(&s, &c.x, q.zp_in, &c.w, Some(&q.bias_q), &rq, &mut out)
                .unwrap();
            for row in 0..s.rows {
                for o in 0..s.out_features {
                    let mut y = q.bias_q[o] as f64 * q.s_in * q.s_w[o];
                    for i in 0..s.in_features {
                        y += (c.x[row * s.in_features + i] as i32 - q.zp_in) as f64
                            * q.s_in
                            * (c.w[o * s.in_features + i] as f64 * q.s_w[o]);
                    }
                    let want = q.quantize(y);
                    let got = out[row * s.out_features + o] as i32;
                    prop_assert!((got - want).abs() <= 1, "{row} {o}: {got} vs float {want}");
                }
            }
            Ok(())
        })
        .unwrap();
}

// ---------------------------------------------------------------------------------------------
// Bad parameters on the optimized paths.

#[test]
fn optimized_conv_rejects_bad_operands() {
    let params = Conv2dParams {
        padding: Padding::same(1),
        ..Conv2dParams::square(3)
    };
    let is = Nhwc::new(1, 5, 5, 4);
    let os = Nhwc::new(1, 5, 5, 6);
    let g = params.geometry(is, os).unwrap();
    let x = vec![1i8; g.input_len];
    let w = vec![1i8; g.weights_len];
    let m = vec![QuantizedMultiplier::from_real(0.01).unwrap(); 6];
    let rq = Requant {
        multipliers: &m,
        output_zero_point: 0,
        clamp: Clamp::NONE,
        rounding: Rounding::Double,
    };
    let plen = PackedConvWeights::packed_len(&g).unwrap();
    let mut storage = vec![0i16; plen];
    let packed = PackedConvWeights::pack(&g, &w, &mut storage).unwrap();
    let slen = scratch_len(&g, 1).unwrap();
    let mut scratch = vec![0i16; slen];
    let mut out = vec![0i8; g.output_len];
    let fs: Vec<(&str, OptConv)> = {
        let mut v: Vec<(&str, OptConv)> = vec![("portable", conv2d_portable)];
        #[cfg(target_arch = "x86_64")]
        if quadbev_core::kernels::x86_64::avx2_available() {
            v.push(("avx2", quadbev_core::kernels::x86_64::conv::conv2d_avx2));
        }
        #[cfg(target_arch = "x86_64")]
        if quadbev_core::kernels::x86_64::avx_vnni_available() {
            v.push((
                "avx_vnni",
                quadbev_core::kernels::x86_64::conv::conv2d_avx_vnni,
            ));
        }
        #[cfg(target_arch = "aarch64")]
        if quadbev_core::kernels::aarch64::neon_available() {
            v.push((
                "aarch64_neon",
                quadbev_core::kernels::aarch64::conv::conv2d_neon,
            ));
        }
        v
    };
    for (name, f) in fs {
        assert!(
            f(is, &x, &packed, None, &rq, os, &mut out, &mut scratch).is_ok(),
            "{name}"
        );
        let mut bad_out = vec![0i8; g.output_len + 1];
        let mut small = vec![0i16; slen - 1];
        let other = Nhwc::new(1, 5, 5, 5);
        let results = [
            f(is, &x[1..], &packed, None, &rq, os, &mut out, &mut scratch),
            f(is, &x, &packed, None, &rq, os, &mut bad_out, &mut scratch),
            f(is, &x, &packed, None, &rq, os, &mut out, &mut small),
            f(
                is,
                &x,
                &packed,
                Some(&[0; 5]),
                &rq,
                os,
                &mut out,
                &mut scratch,
            ),
            f(
                is,
                &x,
                &packed,
                Some(&[i32::MAX; 6]),
                &rq,
                os,
                &mut out,
                &mut scratch,
            ),
            f(
                is,
                &x,
                &packed,
                None,
                &Requant {
                    multipliers: &m[..5],
                    ..rq
                },
                os,
                &mut out,
                &mut scratch,
            ),
            f(other, &x, &packed, None, &rq, os, &mut out, &mut scratch),
        ];
        for (i, r) in results.iter().enumerate() {
            assert!(r.is_err(), "{name} case {i}");
        }
    }
    // The dispatch entry point on every available path: the same bad operands, plus storage
    // and scratch of the wrong length.
    for path in Target::current()
        .conv_paths()
        .iter()
        .copied()
        .filter(|p| p.available())
    {
        let len = ConvWeights::packed_len(&g, path).unwrap();
        let (mut s16, mut s8, mut s32) = (
            vec![0i16; len.i16s],
            vec![0i8; len.i8s],
            vec![0i32; len.i32s],
        );
        let weights = ConvWeights::pack(
            &g,
            path,
            &w,
            ConvStorage {
                i16s: &mut s16,
                i8s: &mut s8,
                i32s: &mut s32,
            },
        )
        .unwrap();
        assert_eq!(weights.geometry(), &g);
        let sl = conv_scratch_len(&g, path, 1).unwrap();
        let run = |x: &[i8],
                   bias: Option<&[i32]>,
                   rq: &Requant<'_>,
                   is: Nhwc,
                   out: &mut [i8],
                   scratch: ConvScratchLen| {
            let (mut a, mut b) = (vec![0i16; scratch.i16s], vec![0u8; scratch.u8s]);
            conv2d(
                is,
                x,
                &weights,
                bias,
                rq,
                os,
                out,
                ConvScratch {
                    i16s: &mut a,
                    u8s: &mut b,
                },
            )
        };
        let short = ConvScratchLen {
            i16s: sl.i16s.saturating_sub(1),
            u8s: sl.u8s.saturating_sub(1),
        };
        assert!(run(&x, None, &rq, is, &mut out, sl).is_ok(), "{path:?}");
        let mut bad_out = vec![0i8; g.output_len + 1];
        let short_rq = Requant {
            multipliers: &m[..5],
            ..rq
        };
        let results = [
            run(&x[1..], None, &rq, is, &mut out, sl),
            run(&x, None, &rq, is, &mut bad_out, sl),
            run(&x, None, &rq, is, &mut out, short),
            run(&x, Some(&[0; 5]), &rq, is, &mut out, sl),
            run(&x, Some(&[i32::MAX; 6]), &rq, is, &mut out, sl),
            run(&x, None, &short_rq, is, &mut out, sl),
            run(&x, None, &rq, Nhwc::new(1, 5, 5, 5), &mut out, sl),
        ];
        for (i, r) in results.iter().enumerate() {
            assert!(r.is_err(), "dispatch {path:?} case {i}");
        }
        let (mut b16, mut b8, mut b32) = (
            vec![0i16; len.i16s + 1],
            vec![0i8; len.i8s + 1],
            vec![0i32; len.i32s + 1],
        );
        let storage = ConvStorage {
            i16s: if len.i16s > 0 { &mut b16 } else { &mut s16 },
            i8s: if len.i8s > 0 { &mut b8 } else { &mut s8 },
            i32s: &mut b32[..len.i32s],
        };
        assert!(
            ConvWeights::pack(&g, path, &w, storage).is_err(),
            "{path:?}"
        );
    }
    // Packing: wrong storage length, wrong weights length, a -128 weight.
    let mut short = vec![0i16; plen - 1];
    assert!(PackedConvWeights::pack(&g, &w, &mut short).is_err());
    let mut st = vec![0i16; plen];
    assert!(PackedConvWeights::pack(&g, &w[1..], &mut st).is_err());
    let mut w128 = w.clone();
    w128[7] = -128;
    assert!(matches!(
        PackedConvWeights::pack(&g, &w128, &mut st),
        Err(Error::InvalidParameter(_))
    ));
    // Overflowing sizes are errors, not panics.
    let huge = Nhwc::new(1, usize::MAX / 2, 4, 4);
    assert!(params.output_shape(huge, 4).is_err());
    let deep = Conv2dParams::square(3);
    let wide = Nhwc::new(1, 3, 3, 4000);
    assert!(deep.geometry(wide, Nhwc::new(1, 1, 1, 1)).is_err());
}
