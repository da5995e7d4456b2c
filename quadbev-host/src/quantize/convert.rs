//! The quantizer: the float [`Graph`] with its [`Weights`], the pooling tables and one
//! calibrated range per tensor become an INT8 graph ([`GraphBuilder`]) that `quadbev-core`
//! runs. DESIGN.md section 3 is the contract: weights int8 symmetric per output channel,
//! activations int8 asymmetric per tensor, biases int32 at `s_in * s_w[c]`, requantization by
//! a Q31 multiplier and shift.
//!
//! # How each float op becomes INT8
//!
//! | float | INT8 |
//! |---|---|
//! | (graph input `images`, ImageNet-normalized f32) | input `images.u8`: the raw pixels as `p - 128` (scale 1, zero point -128), then a depthwise 1x1 conv `images.normalize` with weight `1 / std[c]` and bias `-mean[c] / std[c]` into the calibrated `images` quantization, so the first real conv pads with real 0 exactly as the float graph does |
//! | Conv2d (+ ReLU) | Conv2d, OIHW -> OHWI; a ReLU that is the conv's only reader becomes the clamp `[zp_out, 127]` |
//! | ConvTranspose2d (+ ReLU) | TransposeConv2d, `[in][out][kh][kw]` -> OHWI |
//! | Linear | 1x1 Conv2d |
//! | Add (+ ReLU) | Add (TFLite's int8 add) with the ReLU as clamp |
//! | SiLU, LeakyReLU, sigmoid, softplus, unfused ReLU | 256-entry table ([`super::lut`]) |
//! | MaxPool, AvgPool, Upsample, Reshape | same op, output quantization = input's (no requantization in the kernels) |
//! | Concat | Concat, one requantization per input |
//! | GridSample on a constant grid (map, occupancy) | Resample over a static I16F16 grid stored in the blob |
//! | GridSample on `warp_grid.k` | Resample whose grid is an i32 (I16F16) graph input |
//! | Softmax | TFLite's int8 softmax, output scale 1/256, zero point -128 |
//! | BevPool | the int8 BEVPoolV2 kernel over the core-layout tables |
//!
//! Temporal history: `prev_bev.k` are persistent tensors with `bev_curr`'s quantization, and
//! carries `prev.k <- prev.k-1, ..., prev.1 <- bev_curr` advance them after every frame.
//!
//! # Shared scales at concatenations
//!
//! Requantizing an input of a concatenation rounds it a second time. When the input tensor is
//! read by nothing but the concatenation, giving its producer the concatenation's output
//! quantization directly removes that rounding and loses nothing elsewhere, so the quantizer
//! does that (walking back through MaxPool, Upsample and Reshape, whose output quantization is
//! their input's). An input that is also read elsewhere (the ELAN `cv2` branch that also feeds
//! the 3x3 chain, `bev_curr` that is also the history) keeps its own, finer, scale and is
//! requantized. Adds keep TFLite's scheme (each input rescaled into a common 2^20 domain), which
//! is already exact to well below one output LSB.
//!
//! # Branch equalization at concatenations
//!
//! One scale serves every channel of a concatenation, so a branch whose values are 10x
//! smaller than the largest branch's uses a tenth of the codes (an ELAN's last 3x3 branch
//! measured 16 dB on its own in `tiny`). When every reader of the concatenation is a dense
//! convolution (or a linear layer), branch `k` is stored multiplied by a gain `a_k =
//! sqrt(M / m_k)` (at most [`QuantizeOptions::max_concat_gain`]; `m_k` its calibrated
//! magnitude, `M` the largest), through its producer's output scale or its requantization, and
//! the readers divide those input channels' weights by `a_k`: the same real function, with the
//! precision split between the activation scale and the readers' per-channel weight scales.
//! [`QuantizedGraph::channel_gains`] records the gains so that validation compares like with
//! like. Lowest head output of `tiny` on held-out scenes 1/2/3: 19.5/20.7/17.1 dB without,
//! 21.0/20.0/19.0 with (gain `M / m_k`: 20.2/19.8/17.8).
//!
//! Graph inputs, in order: `images.u8` (i8 NHWC `N x H x W x 3`), then `warp_grid.k`
//! (i32 NHWC `1 x ny x nx x 2`, I16F16) for k = 1 ... Head outputs: [`HEAD_OUTPUTS`] order.

use std::collections::BTreeMap;

use quadbev_core::bev::BevPoolParams;
use quadbev_core::exec::graph::{Elem, Head};
use quadbev_core::fixed_point::{QuantizedMultiplier, Rounding};
use quadbev_core::kernels::add::AddParams;
use quadbev_core::kernels::concat::ConcatRequant;
use quadbev_core::kernels::conv::{Conv2dParams, Padding, MAX_ABS_BIAS};
use quadbev_core::kernels::pool::PoolParams;
use quadbev_core::kernels::resample::ResampleParams;
use quadbev_core::kernels::softmax::SoftmaxParams;
use quadbev_core::kernels::transpose_conv::TransposeConv2dParams;
use quadbev_core::kernels::{Clamp, Nhwc};

use super::lut::{build_lut, sigmoid, silu, softplus, Quant};
use crate::bev::CoreTables;
use crate::blob::graph_writer::{GraphBuilder, GridSource, TensorSpec};
use crate::graph::{Activation, Graph, Op, TensorId, UpsampleMode};
use crate::outputs::HEAD_OUTPUTS;
use crate::scene::input::{IMAGENET_MEAN, IMAGENET_STD};
use crate::weights::Weights;
use crate::{Error, Result};

/// Name of the INT8 graph's raw-pixel input.
pub const IMAGES_U8: &str = "images.u8";

/// Quantization of the raw pixels: real value = pixel, stored as `pixel - 128`.
pub const PIXEL_QUANT: Quant = Quant {
    scale: 1.0,
    zero_point: -128,
};

/// Softmax output quantization (TFLite's int8 softmax).
pub const SOFTMAX_QUANT: Quant = Quant {
    scale: 1.0 / 256.0,
    zero_point: -128,
};

/// Choices of the quantizer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuantizeOptions {
    /// Requantization rounding of the whole model.
    pub rounding: Rounding,
    /// Give a concatenation's sole-reader inputs its output quantization (module doc).
    pub share_concat_scales: bool,
    /// Largest branch gain of a concatenation read only by convolutions (module doc);
    /// 1 turns the equalization off.
    pub max_concat_gain: f64,
}

impl Default for QuantizeOptions {
    fn default() -> Self {
        Self {
            rounding: Rounding::Double,
            share_concat_scales: true,
            max_concat_gain: 16.0,
        }
    }
}

/// The INT8 graph with the map from float tensors to INT8 tensors.
#[derive(Debug, Clone)]
pub struct QuantizedGraph {
    /// The INT8 graph.
    pub builder: GraphBuilder,
    /// INT8 tensor of each float tensor (`None`: not materialized, e.g. a conv output whose
    /// ReLU is fused into it; the ReLU's output is).
    pub tensor_of: Vec<Option<usize>>,
    /// Quantization of each float tensor (`None`: grids, unused tensors).
    pub quant: Vec<Option<Quant>>,
    /// Name of each INT8 tensor (the float tensor it holds, or `images.u8`).
    pub names: Vec<String>,
    /// Graph inputs `(name, INT8 tensor)`, in the INT8 graph's input order.
    pub inputs: Vec<(String, usize)>,
    /// Head outputs `(name, INT8 tensor)`, in [`HEAD_OUTPUTS`] order.
    pub outputs: Vec<(String, usize)>,
    /// The INT8 `bev_curr` tensor (the history's source).
    pub bev_curr: usize,
    /// Stage of every INT8 op (the float node's stage; `input` for the normalization).
    pub op_stages: Vec<String>,
    /// Equalized concatenations: INT8 tensor -> per-channel gain (its real values are the
    /// float tensor's times the gain).
    pub channel_gains: BTreeMap<usize, Vec<f32>>,
}

fn head_of(stage: &str) -> Head {
    match stage {
        "det" => Head::Det,
        "map" => Head::Map,
        "lane" => Head::Lane,
        "occ" => Head::Occ,
        _ => Head::Shared,
    }
}

/// NHWC shape of a float tensor: `[N][C][H][W]` -> `N x H x W x C`; `[1][Ho][Wo][2]` grids
/// keep their order.
fn nhwc(shape: &[usize], what: &str) -> Result<Nhwc> {
    match shape {
        [n, c, h, w] => Ok(Nhwc::new(*n, *h, *w, *c)),
        _ => Err(Error::invalid(format!(
            "{what}: shape {shape:?} is not [N][C][H][W]"
        ))),
    }
}

/// Per-output-channel symmetric int8 weights (OHWI, already permuted) with their int32 bias
/// and requantization multipliers.
struct QuantConv {
    weights: Vec<i8>,
    bias: Vec<i32>,
    multipliers: Vec<QuantizedMultiplier>,
}

/// Quantizes OHWI float weights `w` (`out` rows of `w.len() / out`) and bias `b` for an input
/// scale `s_in` and output scale `s_out`. The weight scale of a channel is `max|w| / 127`,
/// raised where needed so that the bias fits the core's bound `|bias| <= 2^30`.
fn quantize_conv(w: &[f32], b: &[f32], out: usize, s_in: f64, s_out: f64) -> Result<QuantConv> {
    if out == 0 || !w.len().is_multiple_of(out) || b.len() != out {
        return Err(Error::invalid(
            "conv weights do not match the output channels",
        ));
    }
    let per = w.len() / out;
    let mut weights = Vec::with_capacity(w.len());
    let mut bias = Vec::with_capacity(out);
    let mut multipliers = Vec::with_capacity(out);
    for oc in 0..out {
        let row = &w[oc * per..(oc + 1) * per];
        let max_abs = row.iter().fold(0.0f64, |m, &v| m.max((v as f64).abs()));
        let mut s_w = if max_abs > 0.0 { max_abs / 127.0 } else { 1.0 };
        let bias_floor = (b[oc] as f64).abs() / (s_in * (MAX_ABS_BIAS as f64 - 1.0));
        if s_w < bias_floor {
            s_w = bias_floor;
        }
        for &v in row {
            weights.push((v as f64 / s_w).round().clamp(-127.0, 127.0) as i8);
        }
        let q = (b[oc] as f64 / (s_in * s_w)).round();
        if !q.is_finite() || q.abs() > MAX_ABS_BIAS as f64 {
            return Err(Error::invalid(format!("bias {} does not fit", b[oc])));
        }
        bias.push(q as i32);
        multipliers.push(
            QuantizedMultiplier::from_real(s_in * s_w / s_out)
                .map_err(|e| Error::invalid(format!("conv multiplier: {e}")))?,
        );
    }
    Ok(QuantConv {
        weights,
        bias,
        multipliers,
    })
}

/// OIHW `[out][in][kh][kw]` -> OHWI.
fn oihw_to_ohwi(w: &[f32], out: usize, inp: usize, kh: usize, kw: usize) -> Vec<f32> {
    let mut o = vec![0.0; w.len()];
    for a in 0..out {
        for i in 0..inp {
            for y in 0..kh {
                for x in 0..kw {
                    o[((a * kh + y) * kw + x) * inp + i] = w[((a * inp + i) * kh + y) * kw + x];
                }
            }
        }
    }
    o
}

/// PyTorch ConvTranspose2d `[in][out][kh][kw]` -> OHWI.
fn iohw_to_ohwi(w: &[f32], inp: usize, out: usize, kh: usize, kw: usize) -> Vec<f32> {
    let mut o = vec![0.0; w.len()];
    for i in 0..inp {
        for a in 0..out {
            for y in 0..kh {
                for x in 0..kw {
                    o[((a * kh + y) * kw + x) * inp + i] = w[((i * out + a) * kh + y) * kw + x];
                }
            }
        }
    }
    o
}

/// A normalized grid value as I16F16 raw bits (round to nearest).
pub fn grid_to_i16f16(v: f32) -> Result<i32> {
    let r = (v as f64 * 65536.0).round();
    if !r.is_finite() || r < i32::MIN as f64 || r > i32::MAX as f64 {
        return Err(Error::invalid(format!(
            "grid coordinate {v} outside the I16F16 range"
        )));
    }
    Ok(r as i32)
}

/// An f32 sample grid as I16F16 raw bits.
pub fn grid_to_i32(g: &[f32]) -> Result<Vec<i32>> {
    g.iter().map(|&v| grid_to_i16f16(v)).collect()
}

struct Ctx<'g> {
    g: &'g Graph,
    readers: Vec<Vec<usize>>,
    /// The node writing each tensor (`None`: graph inputs, constants).
    producers: Vec<Option<usize>>,
    is_output: Vec<bool>,
}

impl Ctx<'_> {
    /// The single node reading `t`, if exactly one node does and `t` is no graph output.
    fn sole_reader(&self, t: TensorId) -> Option<usize> {
        match self.readers[t].as_slice() {
            [r] if !self.is_output[t] => Some(*r),
            _ => None,
        }
    }

    /// The ReLU node fused into the producer of `t`, if any.
    fn fused_relu(&self, t: TensorId) -> Option<usize> {
        let r = self.sole_reader(t)?;
        matches!(self.g.nodes[r].op, Op::Act(Activation::Relu)).then_some(r)
    }

    fn producer(&self, t: TensorId) -> Option<usize> {
        self.producers.get(t).copied().flatten()
    }
}

fn quant_of(q: &[Option<Quant>], t: TensorId, g: &Graph) -> Result<Quant> {
    q.get(t).copied().flatten().ok_or_else(|| {
        Error::invalid(format!(
            "no calibrated range for tensor `{}`",
            g.tensors.get(t).map_or("?", |x| x.name.as_str())
        ))
    })
}

/// Gain of each input of each equalized concatenation (by the concatenation's output tensor).
type ConcatGains = BTreeMap<TensorId, Vec<f64>>;

/// The branch gains of the concatenations whose every reader is a dense convolution or a
/// linear layer (so that the readers can divide their input-channel weights by the gains):
/// input `k` with calibrated magnitude `m_k` gets `sqrt(M / m_k)`, `M` the largest, at most
/// `max_gain`. The square root splits the precision between the concatenation's shared
/// activation scale (which a small branch would barely use) and the readers' per-channel
/// weight scales (which weights divided by the full `M / m_k` would barely use), as
/// cross-layer equalization does.
fn concat_gains(
    ctx: &Ctx<'_>,
    ranges: &BTreeMap<String, (f32, f32)>,
    max_gain: f64,
) -> ConcatGains {
    let g = ctx.g;
    let mut out = ConcatGains::new();
    if max_gain <= 1.0 {
        return out;
    }
    for n in &g.nodes {
        if !matches!(n.op, Op::Concat) || ctx.is_output[n.output] {
            continue;
        }
        let readers = &ctx.readers[n.output];
        let dense = !readers.is_empty()
            && readers.iter().all(|&r| match &g.nodes[r].op {
                Op::Conv2d(c) => c.groups == 1,
                Op::Linear { .. } => true,
                _ => false,
            });
        if !dense {
            continue;
        }
        let mags: Option<Vec<f64>> = n
            .inputs
            .iter()
            .map(|&t| {
                ranges
                    .get(&g.tensors[t].name)
                    .map(|&(lo, hi)| (lo.abs().max(hi.abs()) as f64).max(1e-12))
            })
            .collect();
        let Some(mags) = mags else { continue };
        let big = mags.iter().cloned().fold(0.0, f64::max);
        let gains: Vec<f64> = mags
            .iter()
            .map(|m| (big / m).sqrt().clamp(1.0, max_gain))
            .collect();
        if gains.iter().any(|&a| a > 1.0) {
            out.insert(n.output, gains);
        }
    }
    out
}

/// The quantization of every float tensor: calibrated ranges, the equalized concatenations,
/// shared concatenation scales, then the fixed ones (softmax, history) and those that must
/// equal their input's.
fn plan_quants(
    ctx: &Ctx<'_>,
    ranges: &BTreeMap<String, (f32, f32)>,
    gains: &ConcatGains,
    opts: &QuantizeOptions,
) -> Result<Vec<Option<Quant>>> {
    let g = ctx.g;
    let mut q: Vec<Option<Quant>> = g
        .tensors
        .iter()
        .map(|t| {
            ranges
                .get(&t.name)
                .map(|&(lo, hi)| super::calib::quant_for_range(lo, hi))
        })
        .collect();
    // An equalized concatenation holds gain x value: its range is the union of the scaled
    // input ranges.
    for n in &g.nodes {
        let Some(gk) = gains.get(&n.output) else {
            continue;
        };
        let (mut lo, mut hi) = (0.0f64, 0.0f64);
        for (&t, &a) in n.inputs.iter().zip(gk) {
            if let Some(&(l, h)) = ranges.get(&g.tensors[t].name) {
                lo = lo.min(a * l as f64);
                hi = hi.max(a * h as f64);
            }
        }
        q[n.output] = Some(super::calib::quant_for_range(lo as f32, hi as f32));
    }
    // Shared scales first (they only replace calibrated quantizations of requantizing
    // producers), then the forced ones in schedule order.
    if opts.share_concat_scales {
        for n in &g.nodes {
            if !matches!(n.op, Op::Concat) {
                continue;
            }
            let Some(cat_q) = q[n.output] else { continue };
            for (k, &t) in n.inputs.iter().enumerate() {
                if ctx.sole_reader(t).is_none() {
                    continue;
                }
                // The input's codes are copied as they are: its real values are the
                // concatenation's divided by the branch gain.
                let a = gains.get(&n.output).map_or(1.0, |gk| gk[k]);
                let out_q = Quant {
                    scale: cat_q.scale / a,
                    zero_point: cat_q.zero_point,
                };
                // Walk back through quantization-preserving ops with a single reader.
                let mut chain = vec![t];
                let mut cur = t;
                let ok = loop {
                    let Some(p) = ctx.producer(cur) else {
                        break false; // graph input
                    };
                    match &g.nodes[p].op {
                        Op::MaxPool { .. } | Op::AvgPool { .. } | Op::Upsample { .. } => {
                            let x = g.nodes[p].inputs[0];
                            if ctx.sole_reader(x).is_none() {
                                break false;
                            }
                            chain.push(x);
                            cur = x;
                        }
                        // Fixed output quantization, or the same bytes as the input.
                        Op::Softmax | Op::Reshape => break false,
                        // Every other op requantizes into its output (a fused ReLU's conv
                        // or add included).
                        _ => break true,
                    }
                };
                if ok {
                    for c in chain {
                        q[c] = Some(out_q);
                    }
                }
            }
        }
    }
    let bev = g
        .tensor_id("bev_curr")
        .ok_or_else(|| Error::invalid("graph has no bev_curr"))?;
    for n in &g.nodes {
        match &n.op {
            Op::Softmax => q[n.output] = Some(SOFTMAX_QUANT),
            Op::MaxPool { .. } | Op::AvgPool { .. } | Op::Upsample { .. } | Op::Reshape => {
                q[n.output] = q[n.inputs[0]];
            }
            _ => {}
        }
    }
    for k in 1..g.config.frames {
        if let Some(t) = g.tensor_id(&format!("prev_bev.{k}")) {
            q[t] = q[bev];
        }
    }
    Ok(q)
}

/// Quantizes `graph` with `weights`, BEV-pool `tables` and one calibrated `(lo, hi)` range per
/// float tensor name (every tensor an op writes, plus `images`, `bev_curr`).
pub fn quantize_graph(
    graph: &Graph,
    weights: &Weights,
    tables: &CoreTables,
    ranges: &BTreeMap<String, (f32, f32)>,
    opts: &QuantizeOptions,
) -> Result<QuantizedGraph> {
    let g = graph;
    weights.check(g)?;
    let mut readers = vec![Vec::new(); g.tensors.len()];
    for (i, n) in g.nodes.iter().enumerate() {
        for &t in &n.inputs {
            readers[t].push(i);
        }
    }
    let mut producers = vec![None; g.tensors.len()];
    for (i, n) in g.nodes.iter().enumerate() {
        producers[n.output] = Some(i);
    }
    let mut is_output = vec![false; g.tensors.len()];
    for &t in &g.outputs {
        is_output[t] = true;
    }
    let ctx = Ctx {
        g,
        readers,
        producers,
        is_output,
    };
    let gains = concat_gains(&ctx, ranges, opts.max_concat_gain);
    let q = plan_quants(&ctx, ranges, &gains, opts)?;
    // Per input channel gains of the equalized concatenations, for their readers' weights.
    let channel_gains: BTreeMap<TensorId, Vec<f64>> = g
        .nodes
        .iter()
        .filter_map(|n| {
            let gk = gains.get(&n.output)?;
            let mut per = Vec::new();
            for (&t, &a) in n.inputs.iter().zip(gk) {
                per.extend(std::iter::repeat_n(a, g.tensors[t].shape[1]));
            }
            Some((n.output, per))
        })
        .collect();
    // Divides input channel `i` of OIHW / `[out][in]` weights by the input's gain.
    let ungain = |x: TensorId, w: &[f32], out: usize| -> Vec<f32> {
        let mut w = w.to_vec();
        if let Some(gc) = channel_gains.get(&x) {
            let inp = gc.len();
            let per = w.len() / (out * inp).max(1);
            for (j, v) in w.iter_mut().enumerate() {
                *v /= gc[(j / per) % inp] as f32;
            }
        }
        w
    };
    let mut b = GraphBuilder::new();
    b.rounding = opts.rounding;
    let mut tensor_of: Vec<Option<usize>> = vec![None; g.tensors.len()];
    let mut names: Vec<String> = Vec::new();
    let mut inputs = Vec::new();

    // Inputs: raw pixels, normalized by a depthwise 1x1 conv.
    let img = g
        .tensor_id("images")
        .ok_or_else(|| Error::invalid("graph has no images input"))?;
    let ishape = nhwc(&g.tensors[img].shape, "images")?;
    if ishape.c != 3 {
        return Err(Error::invalid("images must have 3 channels"));
    }
    let raw = b.tensor(ishape, PIXEL_QUANT.scale as f32, PIXEL_QUANT.zero_point);
    names.push(IMAGES_U8.into());
    b.input(raw);
    inputs.push((IMAGES_U8.to_string(), raw));
    let img_q = quant_of(&q, img, g)?;
    let img8 = b.tensor(ishape, img_q.scale as f32, img_q.zero_point);
    names.push("images".into());
    tensor_of[img] = Some(img8);
    {
        let w: Vec<f32> = IMAGENET_STD.iter().map(|s| 1.0 / s).collect();
        let bias: Vec<f32> = IMAGENET_MEAN
            .iter()
            .zip(IMAGENET_STD)
            .map(|(m, s)| -m / s)
            .collect();
        let qc = quantize_conv(&w, &bias, 3, PIXEL_QUANT.scale, img_q.scale)?;
        let p = Conv2dParams {
            groups: 3,
            ..Conv2dParams::square(1)
        };
        b.conv2d(
            Head::Shared,
            raw,
            img8,
            &p,
            &qc.weights,
            Some(&qc.bias),
            &qc.multipliers,
            Clamp::NONE,
        );
    }
    // Warp grids (i32 inputs) and the history (persistent).
    let mut history = Vec::new();
    for k in 1..g.config.frames {
        let name = format!("warp_grid.{k}");
        let t = g
            .tensor_id(&name)
            .ok_or_else(|| Error::invalid(format!("graph has no {name}")))?;
        let s = &g.tensors[t].shape;
        let shape = match s.as_slice() {
            [n, h, w, 2] => Nhwc::new(*n, *h, *w, 2),
            _ => return Err(Error::invalid(format!("{name}: shape {s:?}"))),
        };
        let gt = b.tensor_spec(TensorSpec {
            shape,
            elem: Elem::I32,
            scale: 1.0 / 65536.0,
            zero_point: 0,
            persistent: false,
        });
        names.push(name.clone());
        b.input(gt);
        inputs.push((name, gt));
        tensor_of[t] = Some(gt);
        let pname = format!("prev_bev.{k}");
        let p = g
            .tensor_id(&pname)
            .ok_or_else(|| Error::invalid(format!("graph has no {pname}")))?;
        let pq = quant_of(&q, p, g)?;
        let h = b.history(
            nhwc(&g.tensors[p].shape, &pname)?,
            pq.scale as f32,
            pq.zero_point,
        );
        names.push(pname);
        tensor_of[p] = Some(h);
        history.push(h);
    }
    let constants: BTreeMap<TensorId, &[f32]> = g
        .constants
        .iter()
        .map(|c| (c.tensor, c.data.as_slice()))
        .collect();

    let new_tensor = |b: &mut GraphBuilder,
                      names: &mut Vec<String>,
                      tensor_of: &mut Vec<Option<usize>>,
                      t: TensorId|
     -> Result<usize> {
        let qt = quant_of(&q, t, g)?;
        let s = nhwc(&g.tensors[t].shape, &g.tensors[t].name)?;
        let i = b.tensor(s, qt.scale as f32, qt.zero_point);
        names.push(g.tensors[t].name.clone());
        tensor_of[t] = Some(i);
        Ok(i)
    };
    let input_of = |tensor_of: &[Option<usize>], t: TensorId| -> Result<usize> {
        tensor_of[t].ok_or_else(|| {
            Error::invalid(format!(
                "internal: tensor `{}` used before it is written",
                g.tensors[t].name
            ))
        })
    };

    let mut op_stages = vec!["input".to_string(); b.ops.len()];
    // Ops emitted for a node are labelled with its stage when the next node starts.
    let mut stage = String::from("input");
    for n in &g.nodes {
        op_stages.resize(b.ops.len(), stage.clone());
        stage.clone_from(&n.stage);
        let head = head_of(&n.stage);
        // ReLUs fused into their producer were emitted with it.
        if let Op::Act(Activation::Relu) = n.op {
            if ctx.fused_relu(n.inputs[0]).is_some()
                && matches!(
                    ctx.producer(n.inputs[0]).map(|p| &g.nodes[p].op),
                    Some(Op::Conv2d(_) | Op::ConvTranspose2d(_) | Op::Linear { .. } | Op::Add)
                )
            {
                continue;
            }
        }
        // The tensor this node's INT8 op writes, and the clamp of a fused ReLU.
        let fusable = matches!(
            n.op,
            Op::Conv2d(_) | Op::ConvTranspose2d(_) | Op::Linear { .. } | Op::Add
        );
        let (out_t, clamp) = match (fusable, ctx.fused_relu(n.output)) {
            (true, Some(r)) => {
                let rq = quant_of(&q, g.nodes[r].output, g)?;
                (
                    g.nodes[r].output,
                    Clamp {
                        min: rq.zero_point as i8,
                        max: 127,
                    },
                )
            }
            _ => (n.output, Clamp::NONE),
        };
        let q_out = || quant_of(&q, out_t, g);
        match &n.op {
            Op::Conv2d(c) => {
                let x = input_of(&tensor_of, n.inputs[0])?;
                let ip = c.in_ch / c.groups;
                let (kh, kw) = (c.kernel[0], c.kernel[1]);
                let w = ungain(
                    n.inputs[0],
                    weights.get(&c.weight, &[c.out_ch, ip, kh, kw])?,
                    c.out_ch,
                );
                let bias = weights.get(&c.bias, &[c.out_ch])?;
                let s_in = quant_of(&q, n.inputs[0], g)?.scale;
                let qc = quantize_conv(
                    &oihw_to_ohwi(&w, c.out_ch, ip, kh, kw),
                    bias,
                    c.out_ch,
                    s_in,
                    q_out()?.scale,
                )?;
                let y = new_tensor(&mut b, &mut names, &mut tensor_of, out_t)?;
                let p = Conv2dParams {
                    kernel_h: kh,
                    kernel_w: kw,
                    stride_h: c.stride,
                    stride_w: c.stride,
                    dilation_h: c.dilation,
                    dilation_w: c.dilation,
                    padding: Padding::same(c.padding),
                    groups: c.groups,
                    input_zero_point: 0,
                };
                b.conv2d(
                    head,
                    x,
                    y,
                    &p,
                    &qc.weights,
                    Some(&qc.bias),
                    &qc.multipliers,
                    clamp,
                );
            }
            Op::ConvTranspose2d(c) => {
                if c.groups != 1 || c.dilation != 1 {
                    return Err(Error::invalid(format!(
                        "{}: grouped or dilated transposed conv is not supported",
                        n.name
                    )));
                }
                let x = input_of(&tensor_of, n.inputs[0])?;
                let (kh, kw) = (c.kernel[0], c.kernel[1]);
                let w = weights.get(&c.weight, &[c.in_ch, c.out_ch, kh, kw])?;
                let bias = weights.get(&c.bias, &[c.out_ch])?;
                let s_in = quant_of(&q, n.inputs[0], g)?.scale;
                let qc = quantize_conv(
                    &iohw_to_ohwi(w, c.in_ch, c.out_ch, kh, kw),
                    bias,
                    c.out_ch,
                    s_in,
                    q_out()?.scale,
                )?;
                let y = new_tensor(&mut b, &mut names, &mut tensor_of, out_t)?;
                let p = TransposeConv2dParams {
                    kernel_h: kh,
                    kernel_w: kw,
                    stride_h: c.stride,
                    stride_w: c.stride,
                    padding: Padding::same(c.padding),
                    input_zero_point: 0,
                };
                b.transpose_conv2d(
                    head,
                    x,
                    y,
                    &p,
                    &qc.weights,
                    Some(&qc.bias),
                    &qc.multipliers,
                    clamp,
                );
            }
            Op::Linear {
                in_f,
                out_f,
                weight,
                bias,
            } => {
                let x = input_of(&tensor_of, n.inputs[0])?;
                let w = ungain(n.inputs[0], weights.get(weight, &[*out_f, *in_f])?, *out_f);
                let bb = weights.get(bias, &[*out_f])?;
                let s_in = quant_of(&q, n.inputs[0], g)?.scale;
                let qc = quantize_conv(&w, bb, *out_f, s_in, q_out()?.scale)?;
                let y = new_tensor(&mut b, &mut names, &mut tensor_of, out_t)?;
                b.conv2d(
                    head,
                    x,
                    y,
                    &Conv2dParams::square(1),
                    &qc.weights,
                    Some(&qc.bias),
                    &qc.multipliers,
                    clamp,
                );
            }
            Op::Add => {
                let a = input_of(&tensor_of, n.inputs[0])?;
                let c = input_of(&tensor_of, n.inputs[1])?;
                let qa = quant_of(&q, n.inputs[0], g)?;
                let qb = quant_of(&q, n.inputs[1], g)?;
                let qo = q_out()?;
                let mut p = AddParams::from_scales(
                    (qa.scale, qa.zero_point),
                    (qb.scale, qb.zero_point),
                    (qo.scale, qo.zero_point),
                    clamp,
                )
                .map_err(|e| Error::invalid(format!("{}: {e}", n.name)))?;
                p.rounding = opts.rounding;
                let y = new_tensor(&mut b, &mut names, &mut tensor_of, out_t)?;
                b.add(head, a, c, y, &p);
            }
            Op::Act(a) => {
                let x = input_of(&tensor_of, n.inputs[0])?;
                let qi = quant_of(&q, n.inputs[0], g)?;
                let qo = q_out()?;
                let table = match *a {
                    Activation::Relu => build_lut(|v| v.max(0.0), qi, qo)?,
                    Activation::Silu => build_lut(silu, qi, qo)?,
                    Activation::LeakyRelu(alpha) => {
                        build_lut(|v| if v >= 0.0 { v } else { alpha as f64 * v }, qi, qo)?
                    }
                    Activation::Sigmoid => build_lut(sigmoid, qi, qo)?,
                    Activation::Softplus => build_lut(softplus, qi, qo)?,
                };
                let y = new_tensor(&mut b, &mut names, &mut tensor_of, out_t)?;
                b.lut(head, x, y, &table);
            }
            Op::MaxPool {
                kernel,
                stride,
                padding,
            }
            | Op::AvgPool {
                kernel,
                stride,
                padding,
            } => {
                let x = input_of(&tensor_of, n.inputs[0])?;
                let y = new_tensor(&mut b, &mut names, &mut tensor_of, out_t)?;
                let avg = matches!(n.op, Op::AvgPool { .. });
                b.pool(
                    head,
                    x,
                    y,
                    &PoolParams::square(*kernel, *stride, *padding),
                    avg,
                );
            }
            Op::Concat => {
                let qo = q_out()?;
                let mut xs = Vec::new();
                let mut rq = Vec::new();
                for (k, &t) in n.inputs.iter().enumerate() {
                    xs.push(input_of(&tensor_of, t)?);
                    let qi = quant_of(&q, t, g)?;
                    let a = gains.get(&n.output).map_or(1.0, |gk| gk[k]);
                    let shared = qi.zero_point == qo.zero_point
                        && ((qi.scale * a) / qo.scale - 1.0).abs() < 1e-12;
                    rq.push(if shared {
                        ConcatRequant::IDENTITY
                    } else {
                        ConcatRequant {
                            identity: false,
                            input_zero_point: qi.zero_point,
                            multiplier: QuantizedMultiplier::from_real(a * qi.scale / qo.scale)
                                .map_err(|e| Error::invalid(format!("{}: {e}", n.name)))?,
                        }
                    });
                }
                if xs.len() > 4 {
                    return Err(Error::invalid(format!(
                        "{}: concat of {} inputs (at most 4)",
                        n.name,
                        xs.len()
                    )));
                }
                let y = new_tensor(&mut b, &mut names, &mut tensor_of, out_t)?;
                b.concat(head, &xs, y, &rq);
            }
            Op::Upsample { scale, mode } => {
                let x = input_of(&tensor_of, n.inputs[0])?;
                let y = new_tensor(&mut b, &mut names, &mut tensor_of, out_t)?;
                let (bilinear, ac) = match mode {
                    UpsampleMode::Nearest => (false, false),
                    UpsampleMode::BilinearAlignCorners => (true, true),
                };
                b.upsample(head, x, y, (*scale, *scale), bilinear, ac);
            }
            Op::GridSample { align_corners } => {
                let x = input_of(&tensor_of, n.inputs[0])?;
                let qi = quant_of(&q, n.inputs[0], g)?;
                let qo = q_out()?;
                let mut p = ResampleParams::from_scales(
                    (qi.scale, qi.zero_point),
                    (qo.scale, qo.zero_point),
                    *align_corners,
                )
                .map_err(|e| Error::invalid(format!("{}: {e}", n.name)))?;
                p.rounding = opts.rounding;
                let y = new_tensor(&mut b, &mut names, &mut tensor_of, out_t)?;
                let gt = n.inputs[1];
                if let Some(data) = constants.get(&gt) {
                    let raw = grid_to_i32(data)?;
                    let pairs: Vec<[i32; 2]> = raw.chunks_exact(2).map(|c| [c[0], c[1]]).collect();
                    b.resample(head, x, GridSource::Static(&pairs), y, &p);
                } else {
                    let gi = input_of(&tensor_of, gt)?;
                    b.resample(head, x, GridSource::Tensor(gi), y, &p);
                }
            }
            Op::Softmax => {
                let x = input_of(&tensor_of, n.inputs[0])?;
                let qi = quant_of(&q, n.inputs[0], g)?;
                let p = SoftmaxParams::from_scale(qi.scale, 1.0)
                    .map_err(|e| Error::invalid(format!("{}: {e}", n.name)))?;
                let y = new_tensor(&mut b, &mut names, &mut tensor_of, out_t)?;
                b.softmax(head, x, y, &p);
            }
            Op::Reshape => {
                // NHWC with channels innermost: `[1][z][k][h][w]` from `[1][z * k][h][w]` is
                // the same bytes (channel z * k + class).
                tensor_of[n.output] = Some(input_of(&tensor_of, n.inputs[0])?);
            }
            Op::BevPool => {
                let d = input_of(&tensor_of, n.inputs[0])?;
                let f = input_of(&tensor_of, n.inputs[1])?;
                let qd = quant_of(&q, n.inputs[0], g)?;
                let qf = quant_of(&q, n.inputs[1], g)?;
                let qo = q_out()?;
                let mut p = BevPoolParams::from_scales(
                    (qd.scale, qd.zero_point),
                    (qf.scale, qf.zero_point),
                    (qo.scale, qo.zero_point),
                )
                .map_err(|e| Error::invalid(format!("{}: {e}", n.name)))?;
                p.rounding = opts.rounding;
                let y = new_tensor(&mut b, &mut names, &mut tensor_of, out_t)?;
                b.bev_pool(head, d, f, y, tables, &p);
            }
        }
    }

    op_stages.resize(b.ops.len(), stage);
    let bev = g
        .tensor_id("bev_curr")
        .and_then(|t| tensor_of[t])
        .ok_or_else(|| Error::invalid("graph has no bev_curr"))?;
    // History: prev.k <- prev.k-1, ..., prev.1 <- bev_curr.
    for k in (1..history.len()).rev() {
        b.carry(history[k], history[k - 1]);
    }
    if let Some(&h1) = history.first() {
        b.carry(h1, bev);
    }
    let int8_gains: BTreeMap<usize, Vec<f32>> = channel_gains
        .iter()
        .filter_map(|(t, gc)| Some((tensor_of[*t]?, gc.iter().map(|&a| a as f32).collect())))
        .collect();
    let mut outputs = Vec::new();
    for name in HEAD_OUTPUTS {
        let t = g
            .tensor_id(name)
            .and_then(|t| tensor_of[t])
            .ok_or_else(|| Error::invalid(format!("graph has no output {name}")))?;
        b.output(t);
        outputs.push((name.to_string(), t));
    }
    Ok(QuantizedGraph {
        builder: b,
        tensor_of,
        quant: q,
        names,
        inputs,
        outputs,
        bev_curr: bev,
        op_stages,
        channel_gains: int8_gains,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conv_weights_per_channel_by_hand() {
        // Channel 0: max |w| = 1 -> s_w = 1/127; -0.5 * 127 = -63.5 rounds away from zero.
        // Channel 1: all zero -> s_w = 1, weights 0, bias at s_in.
        let w = [1.0, -0.5, 0.0, 0.0];
        let b = [0.25, 0.5];
        let (s_in, s_out) = (0.02, 0.1);
        let q = quantize_conv(&w, &b, 2, s_in, s_out).unwrap();
        assert_eq!(q.weights, vec![127, -64, 0, 0]);
        // 0.25 / (0.02 / 127) = 1587.5 -> 1588; 0.5 / 0.02 = 25.
        assert_eq!(q.bias, vec![1588, 25]);
        let m0 = QuantizedMultiplier::from_real(0.02 / 127.0 / 0.1).unwrap();
        assert_eq!(q.multipliers[0], m0);
        assert_eq!(
            q.multipliers[1],
            QuantizedMultiplier::from_real(0.2).unwrap()
        );
    }

    #[test]
    fn a_bias_too_large_for_the_weight_scale_raises_the_scale() {
        // 1e6 / (1e-3 * 1/127) is far above 2^30: the channel scale grows until it fits.
        let q = quantize_conv(&[1.0], &[1e6], 1, 1e-3, 1.0).unwrap();
        assert!(q.bias[0].abs() <= MAX_ABS_BIAS);
        assert!(q.weights[0] < 127 && q.weights[0] >= 0);
        assert!(quantize_conv(&[1.0, 2.0, 3.0], &[0.0], 2, 1.0, 1.0).is_err());
    }

    #[test]
    fn weight_layouts_move_each_element_where_the_core_reads_it() {
        // OIHW [2][3][2][2] value = 1000 o + 100 i + 10 y + x.
        let (o, i, kh, kw) = (2, 3, 2, 2);
        let mut w = Vec::new();
        for a in 0..o {
            for b in 0..i {
                for y in 0..kh {
                    for x in 0..kw {
                        w.push((1000 * a + 100 * b + 10 * y + x) as f32);
                    }
                }
            }
        }
        let ohwi = oihw_to_ohwi(&w, o, i, kh, kw);
        // OHWI index ((o * kh + y) * kw + x) * i + in.
        assert_eq!(ohwi[((kh + 1) * kw) * i + 2], 1210.0);
        assert_eq!(ohwi[1], 100.0);
        // PyTorch transposed weights [in][out][kh][kw] with the same values (in, out swapped).
        let mut t = Vec::new();
        for b in 0..i {
            for a in 0..o {
                for y in 0..kh {
                    for x in 0..kw {
                        t.push((1000 * a + 100 * b + 10 * y + x) as f32);
                    }
                }
            }
        }
        assert_eq!(iohw_to_ohwi(&t, i, o, kh, kw), ohwi);
    }

    #[test]
    fn grid_coordinates_round_to_i16f16() {
        assert_eq!(grid_to_i16f16(1.0).unwrap(), 65536);
        assert_eq!(grid_to_i16f16(-0.5).unwrap(), -32768);
        assert_eq!(grid_to_i16f16(1.0 / 131072.0).unwrap(), 1); // half rounds away from 0
        assert!(grid_to_i16f16(40000.0).is_err());
        assert!(grid_to_i16f16(f32::NAN).is_err());
    }
}
