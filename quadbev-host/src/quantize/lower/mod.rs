//! One lowering function per float op: each turns a node of the float [`Graph`] into INT8 ops
//! of the [`GraphBuilder`] (what each becomes is the table of the [`convert`](super::convert)
//! module doc), and [`lower_node`] picks it with an exhaustive match.
//!
//! The properties the quantizer plans with are exhaustive matches over [`Op`] here too
//! ([`Op::output_quant`], [`Op::fuses_relu`], [`Op::absorbs_input_channel_gains`]), as is the
//! head of each [`Stage`] ([`Stage::head`]): adding an op means its definition
//! ([`crate::graph::Op`]), its float kernel ([`crate::float`]) and its lowering here, and the
//! compiler names every other place that has to say something about it (ONNX export, synthetic
//! weights, MACs and parameters, these properties).
//!
//! * [`conv`]: Conv2d, ConvTranspose2d, Linear (and the per-channel weight quantization).
//! * [`eltwise`]: Add, activations (256-entry tables), Concat.
//! * [`spatial`]: MaxPool, AvgPool, Upsample, GridSample, Softmax, Reshape, BevPool.

mod conv;
mod eltwise;
mod spatial;

use std::collections::BTreeMap;

use quadbev_core::exec::graph::Head;
use quadbev_core::fixed_point::Rounding;
use quadbev_core::kernels::{Clamp, Nhwc};

pub(crate) use conv::quantize_conv;

use super::convert::SOFTMAX_QUANT;
use super::lut::Quant;
use crate::bev::CoreTables;
use crate::blob::graph_writer::GraphBuilder;
use crate::graph::{Graph, Node, Op, Stage, TensorId};
use crate::weights::Weights;
use crate::{Error, Result};

/// How an op's INT8 output quantization follows from its inputs'.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum OutputQuant {
    /// Its own (calibrated, or a concatenation's shared one): the INT8 op requantizes into it.
    Requantized,
    /// The input's: the INT8 kernel moves, picks or averages codes without requantizing.
    Input,
    /// The input's INT8 tensor itself: no INT8 op, the output is the same bytes.
    Alias,
    /// A fixed quantization, whatever the calibration says.
    Fixed(Quant),
}

impl Op {
    /// How the INT8 output quantization of this op is chosen.
    pub(crate) fn output_quant(&self) -> OutputQuant {
        match self {
            Op::Conv2d(_)
            | Op::ConvTranspose2d(_)
            | Op::Linear { .. }
            | Op::Add
            | Op::Act(_)
            | Op::Concat
            | Op::GridSample { .. }
            | Op::BevPool => OutputQuant::Requantized,
            Op::MaxPool { .. } | Op::AvgPool { .. } | Op::Upsample { .. } => OutputQuant::Input,
            Op::Reshape => OutputQuant::Alias,
            // TFLite's int8 softmax.
            Op::Softmax => OutputQuant::Fixed(SOFTMAX_QUANT),
        }
    }

    /// A ReLU that is this op's only reader becomes the clamp `[zp_out, 127]` of its INT8 op
    /// (the ops whose kernels take a clamp and requantize into the ReLU's quantization).
    pub(crate) fn fuses_relu(&self) -> bool {
        match self {
            Op::Conv2d(_) | Op::ConvTranspose2d(_) | Op::Linear { .. } | Op::Add => true,
            Op::Act(_)
            | Op::MaxPool { .. }
            | Op::AvgPool { .. }
            | Op::Concat
            | Op::Upsample { .. }
            | Op::GridSample { .. }
            | Op::Softmax
            | Op::Reshape
            | Op::BevPool => false,
        }
    }

    /// Every output of this op reads every input channel through a weight of its own, and its
    /// lowering divides input channel `i`'s weights by the input's gain `a_i`: a reader that
    /// lets a concatenation store its branches times a gain (branch equalization, see
    /// [`convert`](super::convert)). Dense convolutions and linear layers; a transposed
    /// convolution would qualify, but its lowering does not divide (no graph needs it).
    pub(crate) fn absorbs_input_channel_gains(&self) -> bool {
        match self {
            Op::Conv2d(c) => c.groups == 1,
            Op::Linear { .. } => true,
            Op::ConvTranspose2d(_)
            | Op::Act(_)
            | Op::MaxPool { .. }
            | Op::AvgPool { .. }
            | Op::Add
            | Op::Concat
            | Op::Upsample { .. }
            | Op::GridSample { .. }
            | Op::Softmax
            | Op::Reshape
            | Op::BevPool => false,
        }
    }
}

impl Stage {
    /// The INT8 head its ops run in (the executor's head mask).
    pub(crate) fn head(self) -> Head {
        match self {
            Stage::Backbone
            | Stage::Neck
            | Stage::Depth
            | Stage::View
            | Stage::Temporal
            | Stage::BevEncoder
            | Stage::BevNeck => Head::Shared,
            Stage::Det => Head::Det,
            Stage::Map => Head::Map,
            Stage::Lane => Head::Lane,
            Stage::Occ => Head::Occ,
        }
    }
}

/// Gain of each input of each equalized concatenation (by the concatenation's output tensor).
pub(crate) type ConcatGains = BTreeMap<TensorId, Vec<f64>>;

/// Everything a lowering function reads, and the INT8 graph it writes into.
pub(crate) struct Lowering<'a> {
    /// The float graph.
    pub g: &'a Graph,
    /// Its weights.
    pub weights: &'a Weights,
    /// The BEV-pool tables in the core's layout.
    pub tables: &'a CoreTables,
    /// The quantization of every float tensor.
    pub q: &'a [Option<Quant>],
    /// The branch gains of the equalized concatenations.
    pub concat_gains: &'a ConcatGains,
    /// The same gains per channel of each equalized concatenation's output.
    pub channel_gains: &'a BTreeMap<TensorId, Vec<f64>>,
    /// The graph's constant tensors (the fixed sample grids).
    pub constants: BTreeMap<TensorId, &'a [f32]>,
    /// Requantization rounding of the model.
    pub rounding: Rounding,
    /// The INT8 graph.
    pub b: GraphBuilder,
    /// INT8 tensor of each float tensor, once written.
    pub tensor_of: Vec<Option<usize>>,
    /// Name of each INT8 tensor.
    pub names: Vec<String>,
}

/// Where the INT8 op of a node writes: its head, the float tensor whose INT8 tensor is its
/// output (the node's, or the fused ReLU's) and the clamp (a fused ReLU's, or none).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Target {
    /// Head of the op.
    pub head: Head,
    /// Float tensor written.
    pub tensor: TensorId,
    /// Output clamp.
    pub clamp: Clamp,
}

impl Lowering<'_> {
    /// The quantization of float tensor `t`.
    pub fn quant(&self, t: TensorId) -> Result<Quant> {
        quant_of(self.q, t, self.g)
    }

    /// The INT8 tensor holding float tensor `t` (written by an earlier node).
    pub fn input(&self, t: TensorId) -> Result<usize> {
        self.tensor_of[t].ok_or_else(|| {
            Error::invalid(format!(
                "internal: tensor `{}` used before it is written",
                self.g.tensors[t].name
            ))
        })
    }

    /// A new INT8 tensor for float tensor `t`, with its quantization.
    pub fn new_tensor(&mut self, t: TensorId) -> Result<usize> {
        let qt = self.quant(t)?;
        let s = nhwc(&self.g.tensors[t].shape, &self.g.tensors[t].name)?;
        let i = self.b.tensor(s, qt.scale as f32, qt.zero_point);
        self.names.push(self.g.tensors[t].name.clone());
        self.tensor_of[t] = Some(i);
        Ok(i)
    }

    /// OIHW / `[out][in]` weights `w` with input channel `i` divided by the gain of input
    /// `x`'s channel `i` (unchanged when `x` is no equalized concatenation).
    pub fn ungain(&self, x: TensorId, w: &[f32], out: usize) -> Vec<f32> {
        let mut w = w.to_vec();
        if let Some(gc) = self.channel_gains.get(&x) {
            let inp = gc.len();
            let per = w.len() / (out * inp).max(1);
            for (j, v) in w.iter_mut().enumerate() {
                *v /= gc[(j / per) % inp] as f32;
            }
        }
        w
    }
}

/// The calibrated (or planned) quantization of float tensor `t`.
pub(crate) fn quant_of(q: &[Option<Quant>], t: TensorId, g: &Graph) -> Result<Quant> {
    q.get(t).copied().flatten().ok_or_else(|| {
        Error::invalid(format!(
            "no calibrated range for tensor `{}`",
            g.tensors.get(t).map_or("?", |x| x.name.as_str())
        ))
    })
}

/// NHWC shape of a float tensor: `[N][C][H][W]` -> `N x H x W x C`.
pub(crate) fn nhwc(shape: &[usize], what: &str) -> Result<Nhwc> {
    match shape {
        [n, c, h, w] => Ok(Nhwc::new(*n, *h, *w, *c)),
        _ => Err(Error::invalid(format!(
            "{what}: shape {shape:?} is not [N][C][H][W]"
        ))),
    }
}

/// Lowers node `n` into `to`: one function per op kind.
pub(crate) fn lower_node(cx: &mut Lowering<'_>, n: &Node, to: Target) -> Result<()> {
    match &n.op {
        Op::Conv2d(c) => conv::conv2d(cx, n, c, to),
        Op::ConvTranspose2d(c) => conv::conv_transpose2d(cx, n, c, to),
        Op::Linear {
            in_f,
            out_f,
            weight,
            bias,
        } => conv::linear(cx, n, *in_f, *out_f, weight, bias, to),
        Op::Add => eltwise::add(cx, n, to),
        Op::Act(a) => eltwise::activation(cx, n, *a, to),
        Op::Concat => eltwise::concat(cx, n, to),
        Op::MaxPool {
            kernel,
            stride,
            padding,
        } => spatial::pool(cx, n, *kernel, *stride, *padding, false, to),
        Op::AvgPool {
            kernel,
            stride,
            padding,
        } => spatial::pool(cx, n, *kernel, *stride, *padding, true, to),
        Op::Upsample { scale, mode } => spatial::upsample(cx, n, *scale, *mode, to),
        Op::GridSample { align_corners } => spatial::grid_sample(cx, n, *align_corners, to),
        Op::Softmax => spatial::softmax(cx, n, to),
        Op::Reshape => spatial::reshape(cx, n),
        Op::BevPool => spatial::bev_pool(cx, n, to),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::{build, NetConfig};

    #[test]
    fn op_properties_agree_with_each_other() {
        for cfg in [NetConfig::tiny(), NetConfig::paper()] {
            let g = build(&cfg).unwrap();
            for n in &g.nodes {
                let oq = n.op.output_quant();
                // A fused ReLU's clamp and the division by branch gains happen in a
                // requantization: only ops that requantize can take them.
                if n.op.fuses_relu() || n.op.absorbs_input_channel_gains() {
                    assert_eq!(oq, OutputQuant::Requantized, "{}", n.name);
                }
                // Output quantization = input's needs exactly one data input.
                if matches!(oq, OutputQuant::Input | OutputQuant::Alias) {
                    assert_eq!(n.inputs.len(), 1, "{}", n.name);
                }
            }
        }
    }
}
