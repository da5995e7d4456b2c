//! ONNX ops the engine has no kernel of, lowered onto the 1x1 convolutions and linear layers
//! it has (exact in f32 up to rounding; in INT8 one more requantized layer):
//!
//! * `Add`, `Sub`, `Mul`, `Div` of a tensor and a constant (a scalar or one value per
//!   channel): `x * scale + shift` as a depthwise 1x1 Conv2d (`tensor / k` as `tensor *
//!   (1 / k)`; `k / tensor` is refused);
//! * `Slice` and `Split` on the channel axis: a 1x1 Conv2d whose weights pick the channels
//!   (one 1 per output channel), at the cost of `C_in x C_out` MACs per pixel where a copy
//!   would do;
//! * `Gemm` (`transA` 0) and `MatMul` of a `[N][K]` tensor and a constant: a Linear over the
//!   tensor viewed as `[N][K][1][1]`.
//!
//! Tensors are `[N][C][H][W]`, or `[N][C]` (through a `[N][C][1][1]` Reshape and back).
//! Generated weights are named after the ONNX output (`<output>.affine.weight`, ..) unless an
//! initializer can keep its own name (a Gemm's `B` with `transB` 1 and `alpha` 1, as
//! `nn.Linear` exports it), so the stage rules of [`super`] see the model's names.

use super::fold::{axis, Const};
use super::lower::{act, emit_as, konst};
use super::node::OnnxNode;
use super::{Ctx, Val};
use crate::graph::{BiasInit, Conv, Op, TensorId};
use crate::Result;

/// `x` as `[N][C][H][W]`: itself (4-D), or a `[N][C][1][1]` Reshape of a `[N][C]` tensor
/// (then also the 2-D shape to return to).
fn as_nchw(
    ctx: &mut Ctx,
    node: &OnnxNode<'_>,
    out: &str,
    x: TensorId,
) -> Result<(TensorId, [usize; 4], bool)> {
    match *ctx.shape(x) {
        [n, c, h, w] => Ok((x, [n, c, h, w], false)),
        [n, c] => {
            let t = emit_as(
                ctx,
                node,
                &format!("{out}.nchw"),
                Op::Reshape,
                vec![x],
                vec![n, c, 1, 1],
            )?;
            Ok((t, [n, c, 1, 1], true))
        }
        ref s => Err(node.error(format!(
            "is lowered on [N][C][H][W] or [N][C] tensors, not {s:?}"
        ))),
    }
}

/// Writes `out` as `op` (which maps `x4`'s channels to `out_ch`) over the 4-D view of `x`.
fn over_channels(
    ctx: &mut Ctx,
    node: &OnnxNode<'_>,
    out: &str,
    x: TensorId,
    out_ch: usize,
    op: impl FnOnce(&mut Ctx, usize) -> Result<Op>,
) -> Result<Val> {
    let (x4, [n, c, h, w], flat) = as_nchw(ctx, node, out, x)?;
    let op = op(ctx, c)?;
    if !flat {
        return emit_as(ctx, node, out, op, vec![x4], vec![n, out_ch, h, w]).map(Val::Act);
    }
    let y4 = emit_as(
        ctx,
        node,
        &format!("{out}.conv"),
        op,
        vec![x4],
        vec![n, out_ch, 1, 1],
    )?;
    emit_as(ctx, node, out, Op::Reshape, vec![y4], vec![n, out_ch]).map(Val::Act)
}

/// A 1x1 Conv2d of `groups` with weights `w` (`[out_ch][c / groups]`) and bias `b`, named
/// `<out>.<tag>.weight` / `.bias`.
fn conv_1x1(
    ctx: &mut Ctx,
    node: &OnnxNode<'_>,
    out: &str,
    x: TensorId,
    (groups, out_ch): (usize, usize),
    (w, b): (Vec<f32>, Vec<f32>),
    tag: &str,
) -> Result<Val> {
    if w.iter().chain(&b).any(|v| !v.is_finite()) {
        return Err(node.error("the constant makes a weight that is not finite"));
    }
    over_channels(ctx, node, out, x, out_ch, |ctx, c| {
        let weight = ctx.weight(
            &format!("{out}.{tag}.weight"),
            vec![out_ch, c / groups, 1, 1],
            w,
        )?;
        let bias = ctx.weight(&format!("{out}.{tag}.bias"), vec![out_ch], b)?;
        Ok(Op::Conv2d(Conv {
            in_ch: c,
            out_ch,
            kernel: [1, 1],
            stride: 1,
            padding: 0,
            dilation: 1,
            groups,
            weight,
            bias,
            bias_init: BiasInit::Plain,
        }))
    })
}

/// One value per channel (axis 1) of the constant `k` broadcast against `shape`: a scalar, or
/// a shape that is 1 on every axis but the channels' (`[C][1][1]`, `[1][C][1][1]`, `[C]` for
/// `[N][C]`).
fn per_channel(node: &OnnxNode<'_>, k: &Const, shape: &[usize]) -> Result<Vec<f32>> {
    let v = k.floats(node, "the constant")?;
    let c = shape.get(1).copied().unwrap_or(0);
    if k.numel() == 1 {
        return Ok(vec![v[0]; c]);
    }
    let bad = || {
        node.error(format!(
            "a constant of shape {:?} with a tensor of shape {shape:?}: only a scalar or one value per channel (axis 1) is supported",
            k.dims
        ))
    };
    let off = shape.len().checked_sub(k.dims.len()).ok_or_else(bad)?;
    for (i, &d) in k.dims.iter().enumerate() {
        if d != if off + i == 1 { c } else { 1 } {
            return Err(bad());
        }
    }
    if off > 1 {
        return Err(bad());
    }
    Ok(v)
}

/// `Add`, `Sub`, `Mul` or `Div` of a tensor and a constant as a depthwise 1x1 Conv2d;
/// `None` when neither input is a constant beside a tensor.
pub fn with_constant(
    ctx: &mut Ctx,
    node: &OnnxNode<'_>,
    inputs: &[Option<Val>],
) -> Result<Option<Val>> {
    let (x, k, tensor_first) = match (inputs.first(), inputs.get(1)) {
        (Some(Some(Val::Act(x))), Some(Some(Val::Const(k)))) => (*x, k, true),
        (Some(Some(Val::Const(k))), Some(Some(Val::Act(x)))) => (*x, k, false),
        _ => return Ok(None),
    };
    node.only_attributes(&[])?;
    let shape = ctx.shape(x).to_vec();
    let k = per_channel(node, k, &shape)?;
    let c = k.len();
    let (scale, shift) = match (node.op(), tensor_first) {
        ("Mul", _) => (k, vec![0.0; c]),
        ("Add", _) => (vec![1.0; c], k),
        ("Sub", true) => (vec![1.0; c], k.iter().map(|v| -v).collect()),
        ("Sub", false) => (vec![-1.0; c], k),
        ("Div", true) => {
            if k.contains(&0.0) {
                return Err(node.error("division by a constant with a zero"));
            }
            (k.iter().map(|v| 1.0 / v).collect(), vec![0.0; c])
        }
        ("Div", false) => return Err(node.error(
            "a constant divided by a tensor is not supported (a tensor divided by a constant is)",
        )),
        _ => return Ok(None),
    };
    let out = node.output()?;
    conv_1x1(ctx, node, out, x, (c, c), (scale, shift), "affine").map(Some)
}

/// The 1x1 Conv2d writing input channel `pick[o]` to output channel `o` of `out`.
fn pick_channels(
    ctx: &mut Ctx,
    node: &OnnxNode<'_>,
    out: &str,
    x: TensorId,
    pick: &[usize],
) -> Result<Val> {
    let c = ctx.shape(x)[1];
    let len = pick
        .len()
        .checked_mul(c)
        .filter(|&n| n <= crate::limits::MAX_ONNX_TENSOR_ELEMENTS)
        .ok_or_else(|| {
            node.error(format!(
                "picking {} of {c} channels needs a weight of more than {} elements",
                pick.len(),
                crate::limits::MAX_ONNX_TENSOR_ELEMENTS
            ))
        })?;
    let mut w = vec![0.0; len];
    for (o, &i) in pick.iter().enumerate() {
        w[o * c + i] = 1.0;
    }
    conv_1x1(
        ctx,
        node,
        out,
        x,
        (1, pick.len()),
        (w, vec![0.0; pick.len()]),
        "slice",
    )
}

/// The indices ONNX `Slice` takes from an axis of `dim` with `start`, `end`, `step`.
fn slice_indices(
    node: &OnnxNode<'_>,
    dim: usize,
    start: i64,
    end: i64,
    step: i64,
) -> Result<Vec<usize>> {
    let n = i64::try_from(dim).map_err(|_| node.error(format!("axis of {dim} elements")))?;
    let norm = |v: i64| if v < 0 { v.saturating_add(n) } else { v };
    let mut out = Vec::new();
    if step == 0 {
        return Err(node.error("step 0"));
    }
    if n == 0 {
        return Ok(out);
    }
    if step > 0 {
        let (s, e) = (norm(start).clamp(0, n), norm(end).clamp(0, n));
        let mut i = s;
        while i < e {
            out.push(i as usize);
            i = i.saturating_add(step);
        }
    } else if step < 0 {
        let (s, e) = (norm(start).clamp(0, n - 1), norm(end).clamp(-1, n - 1));
        let mut i = s;
        while i > e {
            out.push(i as usize);
            i = i.saturating_add(step);
        }
    }
    Ok(out)
}

/// `Slice` of a tensor: the channel axis any range and step (the other axes whole).
pub fn slice(ctx: &mut Ctx, node: &OnnxNode<'_>, inputs: &[Option<Val>]) -> Result<Val> {
    node.only_attributes(&[])?;
    let x = act(node, inputs, 0)?;
    let shape = ctx.shape(x).to_vec();
    let ints = |k: usize, what: &str| -> Result<Option<Vec<i64>>> {
        konst(node, inputs, k, what)?
            .map(|c| c.ints(node, what))
            .transpose()
    };
    let (Some(starts), Some(ends)) = (ints(1, "starts")?, ints(2, "ends")?) else {
        return Err(node.error("starts and ends must be constants"));
    };
    let axes = ints(3, "axes")?.unwrap_or_else(|| (0..starts.len() as i64).collect());
    let steps = ints(4, "steps")?.unwrap_or_else(|| vec![1; starts.len()]);
    if [ends.len(), axes.len(), steps.len()] != [starts.len(); 3] {
        return Err(node.error("starts, ends, axes and steps differ in length"));
    }
    let mut pick: Vec<usize> = (0..shape.get(1).copied().unwrap_or(0)).collect();
    for k in 0..starts.len() {
        let a = axis(node, axes[k], shape.len())?;
        let idx = slice_indices(node, shape[a], starts[k], ends[k], steps[k])?;
        if a == 1 {
            pick = idx;
        } else if idx != (0..shape[a]).collect::<Vec<_>>() {
            return Err(node.error(format!(
                "slices axis {a}: Slice is lowered on the channel axis (1) only"
            )));
        }
    }
    if pick.is_empty() {
        return Err(node.error("the slice is empty"));
    }
    let out = node.output()?;
    pick_channels(ctx, node, out, x, &pick)
}

/// `Split` of a tensor on the channel axis: each output its channels (ONNX output name and
/// value).
pub fn split(
    ctx: &mut Ctx,
    node: &OnnxNode<'_>,
    inputs: &[Option<Val>],
) -> Result<Vec<(String, Val)>> {
    node.only_attributes(&["axis", "num_outputs"])?;
    let x = act(node, inputs, 0)?;
    let shape = ctx.shape(x).to_vec();
    if axis(node, node.int("axis", 0)?, shape.len())? != 1 {
        return Err(node.error("Split is lowered on the channel axis (1) only"));
    }
    let c = shape[1];
    let outs = &node.proto.output;
    let n = outs.len();
    let sizes: Vec<usize> = match konst(node, inputs, 1, "split")? {
        Some(s) => s
            .ints(node, "split")?
            .iter()
            .map(|&v| usize::try_from(v).map_err(|_| node.error(format!("split size {v}"))))
            .collect::<Result<_>>()?,
        None => {
            let parts = usize::try_from(node.int("num_outputs", n as i64)?)
                .ok()
                .filter(|&p| p == n && p > 0)
                .ok_or_else(|| node.error(format!("num_outputs must be the node's {n} outputs")))?;
            // Opset 18: chunks of ceil(C / parts), the last one smaller.
            let chunk = c.div_ceil(parts);
            (0..parts)
                .map(|i| c.saturating_sub(i * chunk).min(chunk))
                .collect()
        }
    };
    if sizes.len() != n || sizes.iter().sum::<usize>() != c || sizes.contains(&0) {
        return Err(node.error(format!(
            "split sizes {sizes:?} for {n} outputs do not tile {c} channels"
        )));
    }
    let mut first = 0;
    let mut vals = Vec::with_capacity(n);
    for (out, &len) in outs.iter().zip(&sizes) {
        let pick: Vec<usize> = (first..first + len).collect();
        first += len;
        if out.is_empty() {
            continue;
        }
        vals.push((out.clone(), pick_channels(ctx, node, out, x, &pick)?));
    }
    Ok(vals)
}

/// `Gemm(A, B, C)` with `A` a `[N][K]` tensor and `B`, `C` constants.
pub fn gemm(ctx: &mut Ctx, node: &OnnxNode<'_>, inputs: &[Option<Val>]) -> Result<Val> {
    node.only_attributes(&["alpha", "beta", "transA", "transB"])?;
    if node.int("transA", 0)? != 0 {
        return Err(node.error("transA 1 is not supported"));
    }
    let b = konst(node, inputs, 1, "B")?.ok_or_else(|| node.error("no B"))?;
    let c = konst(node, inputs, 2, "C")?;
    let trans_b = node.int("transB", 0)? != 0;
    let (alpha, beta) = (node.float("alpha", 1.0)?, node.float("beta", 1.0)?);
    linear_2d(ctx, node, inputs, b, trans_b, alpha, c.map(|c| (c, beta)))
}

/// `MatMul(A, B)` with `A` a `[N][K]` tensor and `B` a constant `[K][M]`.
pub fn matmul(ctx: &mut Ctx, node: &OnnxNode<'_>, inputs: &[Option<Val>]) -> Result<Val> {
    node.only_attributes(&[])?;
    let b = konst(node, inputs, 1, "the weight")?
        .ok_or_else(|| node.error("the weight must be a constant"))?;
    linear_2d(ctx, node, inputs, b, false, 1.0, None)
}

/// `alpha * A B' + beta * C` as a Linear (`B'` is `B`, or its transpose with `trans_b`).
fn linear_2d(
    ctx: &mut Ctx,
    node: &OnnxNode<'_>,
    inputs: &[Option<Val>],
    b: &Const,
    trans_b: bool,
    alpha: f32,
    bias: Option<(&Const, f32)>,
) -> Result<Val> {
    let x = act(node, inputs, 0)?;
    let [_, k] = *ctx.shape(x) else {
        return Err(node.error(format!(
            "input of shape {:?}: lowered on [N][K] tensors only (a 4-D MatMul is PyTorch's nn.Linear over NHWC)",
            ctx.shape(x)
        )));
    };
    let bv = b.floats(node, "the weight")?;
    let (bk, m) = match (&b.dims[..], trans_b) {
        (&[r, c], false) => (r, c),
        (&[r, c], true) => (c, r),
        _ => return Err(node.error(format!("weight {:?} is not 2-D", b.dims))),
    };
    if bk != k {
        return Err(node.error(format!("weight {:?} for {k} inputs", b.dims)));
    }
    // [out][in].
    let mut w = vec![0.0; m * k];
    for o in 0..m {
        for i in 0..k {
            w[o * k + i] = alpha
                * if trans_b {
                    bv[o * k + i]
                } else {
                    bv[i * m + o]
                };
        }
    }
    let bias_v = match bias {
        None => vec![0.0; m],
        Some((c, beta)) => {
            let v = c.floats(node, "C")?;
            let per: Vec<f32> = match c.dims[..] {
                _ if c.numel() == 1 => vec![v[0]; m],
                [d] | [1, d] if d == m => v,
                _ => {
                    return Err(node.error(format!(
                        "C of shape {:?}: a scalar or [{m}] is supported",
                        c.dims
                    )))
                }
            };
            per.iter().map(|x| beta * x).collect()
        }
    };
    if w.iter().chain(&bias_v).any(|v| !v.is_finite()) {
        return Err(node.error("a weight or bias is not finite"));
    }
    let out = node.output()?;
    // nn.Linear's export (transB 1, alpha 1, beta 1) keeps the initializer names.
    let keep = trans_b && alpha == 1.0;
    let wname = match node.input(1) {
        Some(n) if keep => n.to_string(),
        _ => format!("{out}.weight"),
    };
    let bname = match (bias, node.input(2)) {
        (Some((c, 1.0)), Some(n)) if c.dims == [m] => n.to_string(),
        _ => format!("{out}.bias"),
    };
    over_channels(ctx, node, out, x, m, |ctx, _| {
        let weight = ctx.weight(&wname, vec![m, k], w)?;
        let bias = ctx.weight(&bname, vec![m], bias_v)?;
        Ok(Op::Linear {
            in_f: k,
            out_f: m,
            weight,
            bias,
        })
    })
}
