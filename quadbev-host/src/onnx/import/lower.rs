//! Lowering of the ONNX ops on activations onto the float graph's [`Op`]s.
//!
//! | ONNX | float graph | accepted |
//! |---|---|---|
//! | Conv | Conv2d | 2-D, one stride, pad and dilation for both axes (symmetric pads), any groups, `auto_pad` NOTSET or VALID |
//! | ConvTranspose | ConvTranspose2d | 2-D, one stride and pad, dilation 1, no `output_padding` or `output_shape` |
//! | BatchNormalization | folded into the Conv or ConvTranspose before it | inference mode; the conv's output read only by it |
//! | Relu, Sigmoid, LeakyRelu, Softplus | Act | |
//! | Sigmoid + Mul(x, Sigmoid(x)) | Act(SiLU) | the Sigmoid read only by the Mul |
//! | Add | Add | two tensors of one shape |
//! | Concat | Concat | axis 1 of 4-D tensors |
//! | MaxPool | MaxPool | square kernel, one stride and pad (smaller than the kernel), dilation 1, `ceil_mode` 0 |
//! | AveragePool | AvgPool | as MaxPool; padding not counted (`count_include_pad` 0, or no padding) |
//! | GlobalAveragePool | AvgPool | square inputs |
//! | Resize | Upsample | one integer factor on H and W (integer `scales`, or `sizes`); `nearest` with `asymmetric` + `floor`, or `half_pixel` / `pytorch_half_pixel` with a `round_prefer_*` mode (the same source pixels at an integer factor); `linear` with `align_corners`, `half_pixel` or `pytorch_half_pixel` (PyTorch align_corners=True / False) |
//! | GridSample | GridSample | bilinear, zeros padding; the grid a tensor or a constant |
//! | Softmax | Softmax | axis 1 of a 4-D tensor |
//! | Reshape | Reshape | `allowzero` 0, or 1 with no 0 in the shape (the same) |
//! | HardSigmoid, HardSwish | Act | any finite `alpha`, `beta` (HardSigmoid) |
//! | Add, Sub, Mul, Div with a constant | Conv2d (depthwise 1x1) | the constant a scalar or one value per channel; `constant / tensor` refused ([`super::channel_ops`]) |
//! | Slice, Split | Conv2d (1x1 picking channels) | on axis 1 only (any start, end, step; `split` sizes or `num_outputs`) |
//! | Gemm, MatMul | Linear over `[N][K][1][1]` | `[N][K]` input, constant `B` (`transA` 0; `transB`, `alpha`, `beta`; `C` a scalar or `[M]`) |
//! | Flatten, Squeeze, Unsqueeze, Transpose | Reshape | Transpose only when it moves axes of size 1; in INT8 a reshape must keep the batch and the H x W plane (channel regroupings) |
//! | Identity | (the same tensor) | |
//! | Shape | (a constant: shapes are static) | |
//! | Reshape, Transpose, Gather or GatherND, Unsqueeze, Mul, ScatterND or ScatterElements | BevPool | the pool's standard-op form ([`super::pattern`]; ScatterElements as PyTorch's `scatter_add` over rows exports it) |
//! | Transpose(0,2,3,1), MatMul, Add, Transpose(0,3,1,2) | Linear | PyTorch's `nn.Linear` over the channels ([`super::pattern`]) |
//! | Softplus, Greater, Where | Act(Softplus) | PyTorch's `softplus` threshold (>= 15; the two agree to f32 rounding above it) |

use super::super::schema::NodeProto;
use super::channel_ops;
use super::fold::{axis, reshape_dims, squeeze_dims, unsqueeze_dims, Const};
use super::node::OnnxNode;
use super::pattern;
use super::{Ctx, Val};
use crate::float::ops::conv2d::out_size;
use crate::graph::{Activation, BiasInit, Constant, Conv, Node, Op, Stage, TensorId, UpsampleMode};
use crate::Result;

/// The ops the importer lowers or folds, for refusals.
pub const SUPPORTED: &str = "Conv, ConvTranspose, BatchNormalization, Relu, LeakyRelu, Sigmoid, Softplus, HardSigmoid, HardSwish, SiLU (Sigmoid + Mul), Add, Add / Sub / Mul / Div with a constant (a scalar or per channel), Concat, Slice and Split on the channels, MaxPool, AveragePool, GlobalAveragePool, Resize, GridSample, Softmax, Gemm and MatMul of [N][K] with constant weights, Reshape, Flatten, Squeeze, Unsqueeze, Transpose of axes of size 1, Identity, Shape, the BEV pool (Gather, Unsqueeze, Transpose, Mul, ScatterND or ScatterElements), PyTorch's nn.Linear over NHWC, and on constants Constant, Cast, Gather, Unsqueeze, Squeeze, Concat, Reshape, Flatten, Slice, ConstantOfShape, Add, Sub, Mul, Div";

/// The float-graph tensor of input `k`, or an error naming it.
pub fn act(node: &OnnxNode<'_>, inputs: &[Option<Val>], k: usize) -> Result<TensorId> {
    match inputs.get(k) {
        Some(Some(Val::Act(t))) => Ok(*t),
        Some(Some(Val::Const(_))) => Err(node.error(format!(
            "input {k} is a constant; the importer lowers this op on computed tensors only"
        ))),
        Some(Some(Val::SigmoidOf(_))) => Err(node.error(format!("input {k}: internal: a deferred Sigmoid"))),
        Some(Some(Val::Pattern(_))) => Err(node.error(format!(
            "input {k} is a partial BEV pool (Gather / Transpose / ScatterND of activations are supported only in the pool's standard-op form)"
        ))),
        Some(None) | None => Err(node.error(format!("input {k} is missing"))),
    }
}

/// The constant input `k` (`None`: absent or empty), or an error if it is computed.
pub fn konst<'v>(
    node: &OnnxNode<'_>,
    inputs: &'v [Option<Val>],
    k: usize,
    what: &str,
) -> Result<Option<&'v Const>> {
    match inputs.get(k) {
        Some(Some(Val::Const(c))) => Ok(Some(c)),
        Some(Some(_)) => Err(node.error(format!(
            "{what} (input {k}) must be a constant (an initializer or folded)"
        ))),
        Some(None) | None => Ok(None),
    }
}

/// Appends a float-graph node writing a new tensor named after the ONNX output.
pub fn emit(
    ctx: &mut Ctx,
    node: &OnnxNode<'_>,
    op: Op,
    inputs: Vec<TensorId>,
    shape: Vec<usize>,
) -> Result<Val> {
    let out = node.output()?;
    emit_as(ctx, node, out, op, inputs, shape).map(Val::Act)
}

/// Appends a float-graph node for `node` writing a new tensor named `out` (an ONNX output,
/// or an inner value of a node lowered to several).
pub fn emit_as(
    ctx: &mut Ctx,
    node: &OnnxNode<'_>,
    out: &str,
    op: Op,
    inputs: Vec<TensorId>,
    shape: Vec<usize>,
) -> Result<TensorId> {
    let n = shape.iter().try_fold(1usize, |n, &d| n.checked_mul(d));
    if n.is_none_or(|n| n > crate::limits::MAX_ONNX_TENSOR_ELEMENTS) {
        return Err(node.error(format!(
            "output shape {shape:?} exceeds {} elements",
            crate::limits::MAX_ONNX_TENSOR_ELEMENTS
        )));
    }
    let t = ctx.tensor(out, shape);
    let mut name = node.name.clone();
    if ctx.graph.nodes.iter().any(|n| n.name == name) {
        name = format!("{name}:{out}");
    }
    ctx.graph.nodes.push(Node {
        name,
        stage: Stage::Backbone,
        op,
        inputs,
        output: t,
    });
    Ok(t)
}

fn rank4(ctx: &Ctx, node: &OnnxNode<'_>, t: TensorId) -> Result<[usize; 4]> {
    match *ctx.shape(t) {
        [n, c, h, w] => Ok([n, c, h, w]),
        ref s => Err(node.error(format!(
            "input shape {s:?}: the op is lowered on 4-D NCHW tensors"
        ))),
    }
}

/// Largest kernel, stride, pad or dilation an attribute may give (the limits' grids are at
/// most 2,048 pixels a side).
const MAX_WINDOW: i64 = 1 << 12;

/// One value for both spatial axes of a 2-D attribute (`default` when absent).
fn pair(node: &OnnxNode<'_>, name: &str, default: i64, len: usize) -> Result<usize> {
    let v = node.ints(name)?.unwrap_or_else(|| vec![default; len]);
    if v.len() != len || v.iter().any(|&x| x != v[0]) || !(0..=MAX_WINDOW).contains(&v[0]) {
        return Err(node.error(format!(
            "{name} {v:?}: the engine takes one value in 0..=4096 for both axes (and both sides)"
        )));
    }
    Ok(v[0] as usize)
}

fn auto_pad_none(node: &OnnxNode<'_>) -> Result<bool> {
    match node.string("auto_pad", "NOTSET")?.as_str() {
        "NOTSET" => Ok(false),
        "VALID" => Ok(true),
        other => Err(node.error(format!(
            "auto_pad {other} is not supported (NOTSET with explicit pads, or VALID)"
        ))),
    }
}

fn weight_data(node: &OnnxNode<'_>, c: &Const, what: &str, dims: usize) -> Result<Vec<f32>> {
    if c.dims.len() != dims {
        return Err(node.error(format!("{what} has shape {:?}, expected {dims}-D", c.dims)));
    }
    c.floats(node, what)
}

fn conv(
    ctx: &mut Ctx,
    node: &OnnxNode<'_>,
    inputs: &[Option<Val>],
    transposed: bool,
) -> Result<Val> {
    let mut known = vec![
        "auto_pad",
        "dilations",
        "group",
        "kernel_shape",
        "pads",
        "strides",
    ];
    if transposed {
        known.push("output_padding");
    }
    node.only_attributes(&known)?;
    let x = act(node, inputs, 0)?;
    let [n, c, h, w] = rank4(ctx, node, x)?;
    let wc = konst(node, inputs, 1, "the weight")?.ok_or_else(|| node.error("no weight"))?;
    let wdata = weight_data(node, wc, "the weight", 4)?;
    let wd = wc.dims.clone();
    let g = usize::try_from(node.int("group", 1)?)
        .ok()
        .filter(|&g| g > 0)
        .ok_or_else(|| node.error("group must be positive"))?;
    let (out_ch, in_per_group) = if transposed {
        (wd[1] * g, wd[0])
    } else {
        (wd[0], wd[1] * g)
    };
    if in_per_group != c || c % g != 0 || out_ch % g != 0 {
        return Err(node.error(format!(
            "weight {wd:?} with group {g} does not fit {c} input channels"
        )));
    }
    let kernel = [wd[2], wd[3]];
    if let Some(ks) = node.ints("kernel_shape")? {
        if ks != [wd[2] as i64, wd[3] as i64] {
            return Err(node.error(format!(
                "kernel_shape {ks:?} disagrees with the weight {wd:?}"
            )));
        }
    }
    let valid = auto_pad_none(node)?;
    let stride = pair(node, "strides", 1, 2)?;
    let dilation = pair(node, "dilations", 1, 2)?;
    let padding = if valid { 0 } else { pair(node, "pads", 0, 4)? };
    if stride == 0 || dilation == 0 {
        return Err(node.error("strides and dilations must be positive"));
    }
    let bias = match konst(node, inputs, 2, "the bias")? {
        Some(b) => {
            let v = weight_data(node, b, "the bias", 1)?;
            if v.len() != out_ch {
                return Err(
                    node.error(format!("bias has {} values for {out_ch} channels", v.len()))
                );
            }
            (node.input(2).unwrap_or_default().to_string(), v)
        }
        None => (format!("{}.bias", node.name), vec![0.0; out_ch]),
    };
    let (ho, wo) = if transposed {
        if dilation != 1 {
            return Err(node.error("dilations other than 1 are not supported"));
        }
        if node
            .ints("output_padding")?
            .is_some_and(|p| p.iter().any(|&v| v != 0))
        {
            return Err(node.error("output_padding is not supported"));
        }
        let o = |len: usize, k: usize| {
            (len.checked_sub(1)?.checked_mul(stride)?.checked_add(k))?.checked_sub(2 * padding)
        };
        (o(h, kernel[0]), o(w, kernel[1]))
    } else {
        (
            out_size(h, kernel[0], stride, padding, dilation),
            out_size(w, kernel[1], stride, padding, dilation),
        )
    };
    let (Some(ho), Some(wo)) = (ho, wo) else {
        return Err(node.error(format!(
            "kernel {kernel:?} does not fit the input {h} x {w}"
        )));
    };
    let wname = node.input(1).unwrap_or_default().to_string();
    let weight = ctx.weight(&wname, wd, wdata)?;
    let bias_name = ctx.weight(&bias.0, vec![out_ch], bias.1)?;
    let p = Conv {
        in_ch: c,
        out_ch,
        kernel,
        stride,
        padding,
        dilation,
        groups: g,
        weight,
        bias: bias_name,
        bias_init: BiasInit::Plain,
    };
    let op = if transposed {
        Op::ConvTranspose2d(p)
    } else {
        Op::Conv2d(p)
    };
    emit(ctx, node, op, vec![x], vec![n, out_ch, ho, wo])
}

fn batch_norm(ctx: &mut Ctx, node: &OnnxNode<'_>, inputs: &[Option<Val>]) -> Result<Val> {
    node.only_attributes(&["epsilon", "momentum", "training_mode", "spatial"])?;
    if node.int("training_mode", 0)? != 0 {
        return Err(node.error("training_mode 1 is not supported (export in eval mode)"));
    }
    let eps = node.float("epsilon", 1e-5)?;
    let x = act(node, inputs, 0)?;
    let x_name = node.input(0).unwrap_or_default();
    let producer = ctx.graph.nodes.iter().position(|n| n.output == x);
    let conv_idx = producer.filter(|&i| {
        matches!(
            ctx.graph.nodes[i].op,
            Op::Conv2d(_) | Op::ConvTranspose2d(_)
        ) && ctx.readers_of(x_name) == 1
    });
    let Some(ci) = conv_idx else {
        return Err(node.error(format!(
            "BatchNormalization is folded into the Conv before it; its input `{x_name}` is not a Conv output read only by it"
        )));
    };
    let c = ctx.shape(x)[1];
    let mut per = Vec::with_capacity(4);
    for (k, what) in [(1, "scale"), (2, "B"), (3, "mean"), (4, "var")] {
        let v = konst(node, inputs, k, what)?.ok_or_else(|| node.error(format!("no {what}")))?;
        let v = weight_data(node, v, what, 1)?;
        if v.len() != c {
            return Err(node.error(format!("{what} has {} values for {c} channels", v.len())));
        }
        per.push(v);
    }
    let scale: Vec<f32> = (0..c)
        .map(|o| per[0][o] / (per[3][o] + eps).sqrt())
        .collect();
    let (Op::Conv2d(p) | Op::ConvTranspose2d(p)) = &ctx.graph.nodes[ci].op else {
        return Err(node.error("internal: not a conv"));
    };
    let transposed = matches!(ctx.graph.nodes[ci].op, Op::ConvTranspose2d(_));
    let mut p = p.clone();
    let wt = ctx
        .weights
        .tensors
        .get(&p.weight)
        .cloned()
        .ok_or_else(|| node.error("internal: conv weight"))?;
    let bt = ctx
        .weights
        .tensors
        .get(&p.bias)
        .cloned()
        .ok_or_else(|| node.error("internal: conv bias"))?;
    let mut wd = wt.data;
    let per_out: usize = wt.shape[2] * wt.shape[3];
    if transposed {
        let (ins, opg) = (wt.shape[0], wt.shape[1]);
        let ipg = ins / p.groups;
        for i in 0..ins {
            for oc in 0..opg {
                let o = (i / ipg) * opg + oc;
                for v in &mut wd[(i * opg + oc) * per_out..(i * opg + oc + 1) * per_out] {
                    *v *= scale[o];
                }
            }
        }
    } else {
        let len = wd.len() / c;
        for (o, chunk) in wd.chunks_mut(len).enumerate() {
            for v in chunk {
                *v *= scale[o];
            }
        }
    }
    let bd: Vec<f32> = (0..c)
        .map(|o| (bt.data[o] - per[2][o]) * scale[o] + per[1][o])
        .collect();
    p.weight = ctx.weight(&format!("{}+{}", p.weight, node.name), wt.shape, wd)?;
    p.bias = ctx.weight(&format!("{}+{}", p.bias, node.name), vec![c], bd)?;
    ctx.graph.nodes[ci].op = if transposed {
        Op::ConvTranspose2d(p)
    } else {
        Op::Conv2d(p)
    };
    Ok(Val::Act(x))
}

fn activation<'a>(
    ctx: &mut Ctx,
    node: &OnnxNode<'_>,
    inputs: &[Option<Val>],
    readers: &dyn Fn(&str) -> Vec<&'a NodeProto>,
) -> Result<Val> {
    let x = act(node, inputs, 0)?;
    let a = match node.op() {
        "Relu" => {
            node.only_attributes(&[])?;
            Activation::Relu
        }
        "Softplus" => {
            node.only_attributes(&[])?;
            Activation::Softplus
        }
        "LeakyRelu" => {
            node.only_attributes(&["alpha"])?;
            Activation::LeakyRelu(node.float("alpha", 0.01)?)
        }
        "HardSigmoid" => {
            node.only_attributes(&["alpha", "beta"])?;
            let (alpha, beta) = (node.float("alpha", 0.2)?, node.float("beta", 0.5)?);
            if !(alpha.is_finite() && beta.is_finite()) {
                return Err(node.error("alpha and beta must be finite"));
            }
            Activation::HardSigmoid { alpha, beta }
        }
        "HardSwish" => {
            node.only_attributes(&[])?;
            Activation::HardSwish
        }
        _ => {
            node.only_attributes(&[])?;
            let out = node.output()?;
            let x_name = node.input(0).unwrap_or_default();
            if let [m] = readers(out).as_slice() {
                let silu = m.op_type == "Mul"
                    && m.input.len() == 2
                    && m.input.iter().any(|s| s == out)
                    && m.input.iter().any(|s| s == x_name);
                if silu && ctx.readers_of(out) == 1 {
                    return Ok(Val::SigmoidOf(x));
                }
            }
            Activation::Sigmoid
        }
    };
    let shape = ctx.shape(x).to_vec();
    emit(ctx, node, Op::Act(a), vec![x], shape)
}

fn mul(ctx: &mut Ctx, node: &OnnxNode<'_>, inputs: &[Option<Val>]) -> Result<Val> {
    match (inputs.first(), inputs.get(1)) {
        (Some(Some(Val::SigmoidOf(s))), Some(Some(Val::Act(x))))
        | (Some(Some(Val::Act(x))), Some(Some(Val::SigmoidOf(s))))
            if s == x =>
        {
            let shape = ctx.shape(*x).to_vec();
            emit(ctx, node, Op::Act(Activation::Silu), vec![*x], shape)
        }
        (Some(Some(Val::Pattern(_))), _) | (_, Some(Some(Val::Pattern(_)))) => pattern::mul(ctx, node, inputs),
        _ => channel_ops::with_constant(ctx, node, inputs)?.ok_or_else(|| node.error(
            "Mul is lowered as SiLU (x * Sigmoid(x)), inside the BEV pool, and with a constant (a scalar or one value per channel); a product of two other tensors is not supported",
        )),
    }
}

fn add(ctx: &mut Ctx, node: &OnnxNode<'_>, inputs: &[Option<Val>]) -> Result<Val> {
    if let Some(Some(Val::Pattern(_))) = inputs.first() {
        return pattern::linear_bias(node, inputs);
    }
    if let Some(v) = channel_ops::with_constant(ctx, node, inputs)? {
        return Ok(v);
    }
    let (a, b) = (act(node, inputs, 0)?, act(node, inputs, 1)?);
    if ctx.shape(a) != ctx.shape(b) {
        return Err(node.error(format!(
            "shapes {:?} and {:?}: Add is lowered on two tensors of one shape (no broadcasting)",
            ctx.shape(a),
            ctx.shape(b)
        )));
    }
    let shape = ctx.shape(a).to_vec();
    emit(ctx, node, Op::Add, vec![a, b], shape)
}

fn concat(ctx: &mut Ctx, node: &OnnxNode<'_>, inputs: &[Option<Val>]) -> Result<Val> {
    node.only_attributes(&["axis"])?;
    let ids: Vec<TensorId> = (0..inputs.len())
        .map(|k| act(node, inputs, k))
        .collect::<Result<_>>()?;
    let first = rank4(
        ctx,
        node,
        *ids.first().ok_or_else(|| node.error("no inputs"))?,
    )?;
    if axis(node, node.int("axis", 0)?, 4)? != 1 {
        return Err(node.error("Concat is lowered on the channel axis (1) only"));
    }
    let mut c = 0usize;
    for &t in &ids {
        let s = rank4(ctx, node, t)?;
        if (s[0], s[2], s[3]) != (first[0], first[2], first[3]) {
            return Err(node.error(format!(
                "inputs {first:?} and {s:?} differ outside the channel axis"
            )));
        }
        c += s[1];
    }
    emit(
        ctx,
        node,
        Op::Concat,
        ids,
        vec![first[0], c, first[2], first[3]],
    )
}

fn pool(ctx: &mut Ctx, node: &OnnxNode<'_>, inputs: &[Option<Val>]) -> Result<Val> {
    let x = act(node, inputs, 0)?;
    let [n, c, h, w] = rank4(ctx, node, x)?;
    if node.op() == "GlobalAveragePool" {
        node.only_attributes(&[])?;
        if h != w {
            return Err(node.error(format!(
                "a {h} x {w} input: GlobalAveragePool is lowered on square inputs"
            )));
        }
        return emit(
            ctx,
            node,
            Op::AvgPool {
                kernel: h,
                stride: h,
                padding: 0,
            },
            vec![x],
            vec![n, c, 1, 1],
        );
    }
    let max = node.op() == "MaxPool";
    let mut known = vec![
        "auto_pad",
        "ceil_mode",
        "kernel_shape",
        "pads",
        "strides",
        "dilations",
    ];
    known.push(if max {
        "storage_order"
    } else {
        "count_include_pad"
    });
    node.only_attributes(&known)?;
    let kernel = pair(node, "kernel_shape", 0, 2)?;
    let stride = pair(node, "strides", 1, 2)?;
    let valid = auto_pad_none(node)?;
    let padding = if valid { 0 } else { pair(node, "pads", 0, 4)? };
    if pair(node, "dilations", 1, 2)? != 1
        || node.int("ceil_mode", 0)? != 0
        || node.int("storage_order", 0)? != 0
    {
        return Err(node.error(
            "dilations, ceil_mode and storage_order other than the defaults are not supported",
        ));
    }
    if !max && padding > 0 && node.int("count_include_pad", 0)? != 0 {
        return Err(node.error("count_include_pad 1 with padding is not supported (the engine's average excludes the padding)"));
    }
    let (Some(ho), Some(wo)) = (
        out_size(h, kernel, stride, padding, 1),
        out_size(w, kernel, stride, padding, 1),
    ) else {
        return Err(node.error(format!("kernel {kernel} does not fit the input {h} x {w}")));
    };
    if kernel == 0 || stride == 0 {
        return Err(node.error("kernel and strides must be positive"));
    }
    if padding >= kernel {
        return Err(node.error(format!(
            "pads {padding} with kernel {kernel}: the engine's pools take pads smaller than the kernel"
        )));
    }
    let op = if max {
        Op::MaxPool {
            kernel,
            stride,
            padding,
        }
    } else {
        Op::AvgPool {
            kernel,
            stride,
            padding,
        }
    };
    emit(ctx, node, op, vec![x], vec![n, c, ho, wo])
}

fn resize(ctx: &mut Ctx, node: &OnnxNode<'_>, inputs: &[Option<Val>]) -> Result<Val> {
    node.only_attributes(&[
        "mode",
        "coordinate_transformation_mode",
        "nearest_mode",
        "cubic_coeff_a",
        "exclude_outside",
        "extrapolation_value",
        "antialias",
        "keep_aspect_ratio_policy",
    ])?;
    let x = act(node, inputs, 0)?;
    let [n, c, h, w] = rank4(ctx, node, x)?;
    if node.int("exclude_outside", 0)? != 0 || node.int("antialias", 0)? != 0 {
        return Err(node.error("exclude_outside and antialias are not supported"));
    }
    let out: Vec<usize> = match (
        konst(node, inputs, 2, "scales")?,
        konst(node, inputs, 3, "sizes")?,
    ) {
        (_, Some(s)) if s.numel() > 0 => s
            .ints(node, "sizes")?
            .iter()
            .map(|&v| v.max(0) as usize)
            .collect(),
        (Some(s), _) if s.numel() > 0 => {
            let f = s.floats(node, "scales")?;
            if f.len() != 4 {
                return Err(node.error("scales must have 4 values"));
            }
            // ONNX maps output pixels back with the given scale, not out / in: a scale that
            // floors to an integer multiple (2.2 on 4 -> 8) samples other pixels.
            if f.iter().any(|&v| v.fract() != 0.0) {
                return Err(node.error(format!(
                    "scales {f:?}: Resize is lowered with integer scales only"
                )));
            }
            [n, c, h, w]
                .iter()
                .zip(&f)
                .map(|(&d, &s)| (d as f32 * s).floor().max(0.0) as usize)
                .collect()
        }
        _ => return Err(node.error("neither scales nor sizes is a constant")),
    };
    if out.len() != 4
        || out[0] != n
        || out[1] != c
        || h == 0
        || w == 0
        || !out[2].is_multiple_of(h)
        || out[2] / h != out[3] / w.max(1)
        || !out[3].is_multiple_of(w)
    {
        return Err(node.error(format!(
            "{h} x {w} -> {out:?}: Resize is lowered as one integer factor on H and W"
        )));
    }
    let scale = out[2] / h;
    if scale == 0 {
        return Err(node.error("the factor must be at least 1"));
    }
    let mode = node.string("mode", "nearest")?;
    let ctm = node.string("coordinate_transformation_mode", "half_pixel")?;
    let nearest = node.string("nearest_mode", "round_prefer_floor")?;
    let m = match (mode.as_str(), ctm.as_str(), nearest.as_str()) {
        ("nearest", "asymmetric", "floor") => UpsampleMode::Nearest,
        ("nearest", "half_pixel" | "pytorch_half_pixel", "round_prefer_floor" | "round_prefer_ceil") => UpsampleMode::Nearest,
        ("linear", "align_corners", _) => UpsampleMode::BilinearAlignCorners,
        ("linear", "half_pixel" | "pytorch_half_pixel", _) => UpsampleMode::Bilinear,
        _ => {
            return Err(node.error(format!(
                "mode {mode} with coordinate_transformation_mode {ctm} (nearest_mode {nearest}) is not supported: nearest (asymmetric + floor, or half_pixel + round_prefer_*), or linear with align_corners (PyTorch align_corners=True) or half_pixel / pytorch_half_pixel (align_corners=False)"
            )))
        }
    };
    emit(
        ctx,
        node,
        Op::Upsample { scale, mode: m },
        vec![x],
        vec![n, c, out[2], out[3]],
    )
}

fn grid_sample(ctx: &mut Ctx, node: &OnnxNode<'_>, inputs: &[Option<Val>]) -> Result<Val> {
    node.only_attributes(&["align_corners", "mode", "padding_mode"])?;
    let x = act(node, inputs, 0)?;
    let [n, c, _, _] = rank4(ctx, node, x)?;
    let (mode, pad) = (
        node.string("mode", "bilinear")?,
        node.string("padding_mode", "zeros")?,
    );
    if mode != "bilinear" || pad != "zeros" {
        return Err(node.error(format!(
            "mode {mode}, padding_mode {pad}: bilinear with zeros is supported"
        )));
    }
    let grid = match inputs.get(1) {
        Some(Some(Val::Const(k))) => {
            let data = k.floats(node, "the grid")?;
            let name = node.input(1).unwrap_or_default().to_string();
            let t = match ctx
                .graph
                .constants
                .iter()
                .find(|cst| ctx.graph.tensors[cst.tensor].name == name)
            {
                Some(cst) => cst.tensor,
                None => {
                    let t = ctx.tensor(&name, k.dims.clone());
                    ctx.graph.constants.push(Constant { tensor: t, data });
                    t
                }
            };
            t
        }
        _ => act(node, inputs, 1)?,
    };
    let gs = ctx.shape(grid).to_vec();
    if n != 1 || gs.len() != 4 || gs[0] != 1 || gs[3] != 2 {
        return Err(node.error(format!(
            "input [{n}, ..] and grid {gs:?}: batch 1 and a [1, Ho, Wo, 2] grid are supported"
        )));
    }
    let align = node.int("align_corners", 0)? != 0;
    emit(
        ctx,
        node,
        Op::GridSample {
            align_corners: align,
        },
        vec![x, grid],
        vec![1, c, gs[1], gs[2]],
    )
}

fn softmax(ctx: &mut Ctx, node: &OnnxNode<'_>, inputs: &[Option<Val>]) -> Result<Val> {
    node.only_attributes(&["axis"])?;
    let x = act(node, inputs, 0)?;
    let s = rank4(ctx, node, x)?;
    if axis(node, node.int("axis", -1)?, 4)? != 1 {
        return Err(node.error("Softmax is lowered on the channel axis (1) of a 4-D tensor"));
    }
    emit(ctx, node, Op::Softmax, vec![x], s.to_vec())
}

fn reshape(ctx: &mut Ctx, node: &OnnxNode<'_>, inputs: &[Option<Val>]) -> Result<Val> {
    node.only_attributes(&["allowzero"])?;
    let spec = konst(node, inputs, 1, "the shape")?
        .ok_or_else(|| node.error("no shape"))?
        .ints(node, "shape")?;
    if node.int("allowzero", 0)? != 0 && spec.contains(&0) {
        return Err(node.error("allowzero 1 with a 0 in the shape is not supported"));
    }
    if let Some(Some(Val::Pattern(p))) = inputs.first() {
        return pattern::reshape(ctx, node, p, &spec);
    }
    let x = act(node, inputs, 0)?;
    let from = ctx.shape(x).to_vec();
    let dims = reshape_dims(node, &from, &spec)?;
    if dims.len() == 1 && from.len() == 4 {
        return Ok(Val::Pattern(Box::new(pattern::Pattern::Flat { src: x })));
    }
    emit(ctx, node, Op::Reshape, vec![x], dims)
}

/// Flatten, Squeeze, Unsqueeze, and a Transpose that moves only axes of size 1, on a tensor:
/// a Reshape (the same elements in the same order).
fn layout(ctx: &mut Ctx, node: &OnnxNode<'_>, inputs: &[Option<Val>]) -> Result<Val> {
    let x = act(node, inputs, 0)?;
    let from = ctx.shape(x).to_vec();
    let axes = || -> Result<Option<Vec<i64>>> {
        match konst(node, inputs, 1, "the axes")? {
            Some(c) => c.ints(node, "axes").map(Some),
            None => node.ints("axes"),
        }
    };
    let dims = match node.op() {
        "Flatten" => {
            node.only_attributes(&["axis"])?;
            let (a, r) = (node.int("axis", 1)?, from.len() as i64);
            if a < -r || a > r {
                return Err(node.error(format!("axis {a} is out of range for rank {r}")));
            }
            let ax = if a < 0 { a + r } else { a } as usize;
            vec![from[..ax].iter().product(), from[ax..].iter().product()]
        }
        "Squeeze" => {
            node.only_attributes(&["axes"])?;
            squeeze_dims(node, &from, axes()?.as_deref())?
        }
        "Unsqueeze" => {
            node.only_attributes(&["axes"])?;
            let a = axes()?.ok_or_else(|| node.error("no axes"))?;
            unsqueeze_dims(node, &from, &a)?
        }
        _ => {
            node.only_attributes(&["perm"])?;
            let r = from.len();
            let perm: Vec<usize> = match node.ints("perm")? {
                Some(p) if p.len() != r => {
                    return Err(
                        node.error(format!("perm of {} axes for a tensor of rank {r}", p.len()))
                    )
                }
                Some(p) => p.iter().map(|&a| axis(node, a, r)).collect::<Result<_>>()?,
                None => (0..r).rev().collect(),
            };
            let mut seen = perm.clone();
            seen.sort_unstable();
            if seen != (0..r).collect::<Vec<_>>() {
                return Err(node.error(format!("perm {perm:?} is not a permutation of {r} axes")));
            }
            let moved: Vec<usize> = perm.iter().copied().filter(|&a| from[a] != 1).collect();
            if moved.windows(2).any(|w| w[0] > w[1]) {
                return Err(node.error(format!(
                    "perm {perm:?} of {from:?} reorders the data: Transpose is lowered only inside PyTorch's nn.Linear and the BEV pool forms, or moving axes of size 1"
                )));
            }
            perm.iter().map(|&a| from[a]).collect()
        }
    };
    emit(ctx, node, Op::Reshape, vec![x], dims)
}

fn shape_of(ctx: &Ctx, node: &OnnxNode<'_>, inputs: &[Option<Val>]) -> Result<Val> {
    node.only_attributes(&["start", "end"])?;
    let x = act(node, inputs, 0)?;
    let s: Vec<i64> = ctx.shape(x).iter().map(|&d| d as i64).collect();
    let r = s.len() as i64;
    let clamp = |v: i64| (if v < 0 { v + r } else { v }).clamp(0, r) as usize;
    let (a, b) = (clamp(node.int("start", 0)?), clamp(node.int("end", r)?));
    Ok(Val::Const(Const::i64s(s[a..b.max(a)].to_vec())))
}

/// Lowers `node` (whose inputs are not all constants). `readers(name)` lists the live nodes
/// reading a value (for the SiLU pattern).
pub fn lower<'a>(
    ctx: &mut Ctx,
    node: &OnnxNode<'_>,
    inputs: &[Option<Val>],
    readers: impl Fn(&str) -> Vec<&'a NodeProto>,
) -> Result<Val> {
    match node.op() {
        "Identity" => inputs
            .first()
            .cloned()
            .flatten()
            .ok_or_else(|| node.error("no input")),
        "Shape" => shape_of(ctx, node, inputs),
        "Conv" => conv(ctx, node, inputs, false),
        "ConvTranspose" => conv(ctx, node, inputs, true),
        "BatchNormalization" => batch_norm(ctx, node, inputs),
        "Relu" | "Sigmoid" | "LeakyRelu" | "Softplus" | "HardSigmoid" | "HardSwish" => {
            activation(ctx, node, inputs, &readers)
        }
        "Mul" => mul(ctx, node, inputs),
        "Add" => add(ctx, node, inputs),
        "Concat" => concat(ctx, node, inputs),
        "MaxPool" | "AveragePool" | "GlobalAveragePool" => pool(ctx, node, inputs),
        "Resize" => resize(ctx, node, inputs),
        "GridSample" => grid_sample(ctx, node, inputs),
        "Softmax" => softmax(ctx, node, inputs),
        "Reshape" => reshape(ctx, node, inputs),
        "Sub" | "Div" => channel_ops::with_constant(ctx, node, inputs)?.ok_or_else(|| {
            node.error(format!(
                "{} is lowered with one input a constant (a scalar or one value per channel)",
                node.op()
            ))
        }),
        "Slice" => channel_ops::slice(ctx, node, inputs),
        "Gemm" => channel_ops::gemm(ctx, node, inputs),
        "MatMul" if matches!(inputs.first(), Some(Some(Val::Act(_)))) => {
            channel_ops::matmul(ctx, node, inputs)
        }
        "Flatten" | "Squeeze" => layout(ctx, node, inputs),
        "Unsqueeze" | "Transpose" if matches!(inputs.first(), Some(Some(Val::Act(_)))) => {
            match (node.op(), node.ints("perm")?.as_deref()) {
                // The NHWC view PyTorch's nn.Linear and the BEV pool start with.
                ("Transpose", Some([0, 2, 3, 1])) => pattern::lower(ctx, node, inputs),
                _ => layout(ctx, node, inputs),
            }
        }
        "Transpose" | "Gather" | "GatherND" | "Unsqueeze" | "ScatterND" | "ScatterElements"
        | "MatMul" | "Greater" | "Where" => pattern::lower(ctx, node, inputs),
        other => Err(node.error(format!(
            "op {other} is not supported on computed tensors (supported: {SUPPORTED})"
        ))),
    }
}
