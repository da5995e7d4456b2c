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
//! Each row below the first is one lowering function in `quantize/lower/` (`conv.rs`:
//! Conv2d, ConvTranspose2d, Linear; `eltwise.rs`: Add, activations, Concat; `spatial.rs`: the
//! rest), chosen by an exhaustive match over [`Op`]. What the planning below needs to know
//! about an op (whether its output quantization is its own, its input's, the input's very
//! tensor or fixed; whether it takes a fused ReLU; whether it can absorb a concatenation's
//! branch gains) and the INT8 head of each [`Stage`](crate::graph::Stage) are exhaustive
//! matches there too, so a new op or stage does not compile until it says.
//!
//! Temporal history: `prev_bev.k` are persistent tensors with `bev_curr`'s quantization, and
//! carries `prev.k <- prev.k-1, ..., prev.1 <- bev_curr` advance them after every frame.
//!
//! # Shared scales at concatenations
//!
//! Requantizing an input of a concatenation rounds it a second time. When the input tensor is
//! read by nothing but the concatenation, giving its producer the concatenation's output
//! quantization directly removes that rounding and loses nothing elsewhere, so the quantizer
//! does that (walking back through MaxPool, AvgPool and Upsample, whose output quantization is
//! their input's; the walk stops at a Reshape, whose output is its input's tensor, and at a
//! Softmax, whose quantization is fixed). An input that is also read elsewhere (the ELAN `cv2` branch that also feeds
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

use quadbev_core::exec::graph::{Elem, Head};
use quadbev_core::fixed_point::Rounding;
use quadbev_core::kernels::conv::Conv2dParams;
use quadbev_core::kernels::{Clamp, Nhwc};

use super::lower::{
    lower_node, nhwc, quant_of, quantize_conv, ConcatGains, Lowering, OutputQuant, Target,
};
use super::lut::Quant;
use crate::bev::CoreTables;
use crate::blob::graph_writer::{GraphBuilder, TensorSpec};
use crate::graph::{Activation, Graph, Op, TensorId};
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
            && readers
                .iter()
                .all(|&r| g.nodes[r].op.absorbs_input_channel_gains());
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
                    match g.nodes[p].op.output_quant() {
                        OutputQuant::Input => {
                            let x = g.nodes[p].inputs[0];
                            if ctx.sole_reader(x).is_none() {
                                break false;
                            }
                            chain.push(x);
                            cur = x;
                        }
                        // Fixed output quantization, or the same bytes as the input.
                        OutputQuant::Fixed(_) | OutputQuant::Alias => break false,
                        // The op requantizes into its output (a fused ReLU's conv or add
                        // included).
                        OutputQuant::Requantized => break true,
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
        match n.op.output_quant() {
            OutputQuant::Fixed(fixed) => q[n.output] = Some(fixed),
            OutputQuant::Input | OutputQuant::Alias => q[n.output] = q[n.inputs[0]],
            OutputQuant::Requantized => {}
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
    let constants: BTreeMap<TensorId, &[f32]> = g
        .constants
        .iter()
        .map(|c| (c.tensor, c.data.as_slice()))
        .collect();
    let mut b = GraphBuilder::new();
    b.rounding = opts.rounding;
    let mut cx = Lowering {
        g,
        weights,
        tables,
        q: &q,
        concat_gains: &gains,
        channel_gains: &channel_gains,
        constants,
        rounding: opts.rounding,
        b,
        tensor_of: vec![None; g.tensors.len()],
        names: Vec::new(),
    };
    let Inputs { inputs, history } = lower_inputs(&mut cx)?;

    let mut op_stages = vec!["input".to_string(); cx.b.ops.len()];
    // Ops emitted for a node are labelled with its stage when the next node starts.
    let mut stage = "input";
    for n in &g.nodes {
        op_stages.resize(cx.b.ops.len(), stage.to_string());
        stage = n.stage.name();
        // ReLUs fused into their producer were emitted with it.
        if let Op::Act(Activation::Relu) = n.op {
            if ctx.fused_relu(n.inputs[0]).is_some()
                && ctx
                    .producer(n.inputs[0])
                    .is_some_and(|p| g.nodes[p].op.fuses_relu())
            {
                continue;
            }
        }
        // The tensor this node's INT8 op writes, and the clamp of a fused ReLU.
        let (tensor, clamp) = match (n.op.fuses_relu(), ctx.fused_relu(n.output)) {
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
        let to = Target {
            head: n.stage.head(),
            tensor,
            clamp,
        };
        lower_node(&mut cx, n, to)?;
    }

    let Lowering {
        mut b,
        tensor_of,
        names,
        ..
    } = cx;
    op_stages.resize(b.ops.len(), stage.to_string());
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

/// The INT8 graph's inputs: the raw pixels `images.u8` normalized into `images` by a
/// depthwise 1x1 conv, then per previous frame k the warp grid `warp_grid.k` (i32 I16F16) and
/// the persistent history `prev_bev.k`.
fn lower_inputs(cx: &mut Lowering<'_>) -> Result<Inputs> {
    let g = cx.g;
    let mut inputs = Vec::new();
    let mut history = Vec::new();
    let img = g
        .tensor_id("images")
        .ok_or_else(|| Error::invalid("graph has no images input"))?;
    let ishape = nhwc(&g.tensors[img].shape, "images")?;
    if ishape.c != 3 {
        return Err(Error::invalid("images must have 3 channels"));
    }
    let raw =
        cx.b.tensor(ishape, PIXEL_QUANT.scale as f32, PIXEL_QUANT.zero_point);
    cx.names.push(IMAGES_U8.into());
    cx.b.input(raw);
    inputs.push((IMAGES_U8.to_string(), raw));
    let img_q = cx.quant(img)?;
    let img8 = cx.b.tensor(ishape, img_q.scale as f32, img_q.zero_point);
    cx.names.push("images".into());
    cx.tensor_of[img] = Some(img8);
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
    cx.b.conv2d(
        Head::Shared,
        raw,
        img8,
        &p,
        &qc.weights,
        Some(&qc.bias),
        &qc.multipliers,
        Clamp::NONE,
    );
    // Warp grids (i32 inputs) and the history (persistent).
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
        let gt = cx.b.tensor_spec(TensorSpec {
            shape,
            elem: Elem::I32,
            scale: 1.0 / 65536.0,
            zero_point: 0,
            persistent: false,
            external: false,
        });
        cx.names.push(name.clone());
        cx.b.input(gt);
        inputs.push((name, gt));
        cx.tensor_of[t] = Some(gt);
        let pname = format!("prev_bev.{k}");
        let p = g
            .tensor_id(&pname)
            .ok_or_else(|| Error::invalid(format!("graph has no {pname}")))?;
        let pq = cx.quant(p)?;
        let h = cx.b.history(
            nhwc(&g.tensors[p].shape, &pname)?,
            pq.scale as f32,
            pq.zero_point,
        );
        cx.names.push(pname);
        cx.tensor_of[p] = Some(h);
        history.push(h);
    }
    Ok(Inputs { inputs, history })
}

/// What [`lower_inputs`] made.
struct Inputs {
    /// The graph inputs `(name, INT8 tensor)`, in order.
    inputs: Vec<(String, usize)>,
    /// The history tensors `prev_bev.1, ...`.
    history: Vec<usize>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_coordinates_round_to_i16f16() {
        assert_eq!(grid_to_i16f16(1.0).unwrap(), 65536);
        assert_eq!(grid_to_i16f16(-0.5).unwrap(), -32768);
        assert_eq!(grid_to_i16f16(1.0 / 131072.0).unwrap(), 1); // half rounds away from 0
        assert!(grid_to_i16f16(40000.0).is_err());
        assert!(grid_to_i16f16(f32::NAN).is_err());
    }
}
