//! The multi-node forms: the BEV pool, PyTorch's `nn.Linear` over the channels and its
//! `softplus` threshold. Each step's value is held symbolically ([`Pattern`]) until the form
//! is complete.
//!
//! **Linear**: `Transpose(0,2,3,1) -> MatMul(W [in][out]) [-> Add(bias [out])] ->
//! Transpose(0,3,1,2)`, as `nn.Linear` applied to NHWC exports, becomes one `Linear` (weight
//! `[out][in]`, named after its bias: `x.bias` -> `x.weight`).
//!
//! **Softplus threshold**: `Where(Greater(x, t), x, Softplus(x))` (PyTorch's
//! `softplus(threshold = t)`) is the Softplus itself for t >= 15, where `ln(1 + e^x)` and `x`
//! agree to f32 rounding (their difference is below `e^-15 < 4e-7`).
//!
//! **BEV pool**, as [`crate::onnx::export`] writes it (BEVPoolV2's gather-multiply-scatter),
//! or as the PyTorch exporter writes `index_put_(accumulate=True)` (`GatherND` with `[P, 1]`
//! indices for the Gathers, a zeros initializer for `ConstantOfShape`):
//!
//! ```text
//! depth [N][D][h][w] -> Reshape [-1] -> Gather(ranks_depth) -> Unsqueeze(1) ---------.
//! context [N][C][h][w] -> Transpose(0,2,3,1) -> Reshape [N*h*w, C] -> Gather(ranks_feat) -> Mul
//! zeros [ny*nx, C] -> ScatterND(ranks_bev [P, 1], reduction = add) <----------------------'
//!   -> Reshape [1, ny, nx, C] -> Transpose(0,3,1,2) -> BEV [1][C][ny][nx]
//! ```
//!
//! PyTorch's `scatter_add(0, ranks_bev.unsqueeze(1).expand(-1, C), product)` exports the
//! scatter as `ScatterElements(zeros, indices [P, C], product, axis = 0, reduction = add)`
//! with the expanded indices folded into a constant; each of its rows must name one cell,
//! which is that point's `ranks_bev`.
//!
//! Or as one node of the custom domain [`CUSTOM_DOMAIN`]: `quadbev.BevPool(depth [N][D][h][w],
//! context [N][C][h][w], ranks_depth [P], ranks_feat [P], ranks_bev [P] or [P, 1])` with the
//! attribute `bev_shape = [ny, nx]` and output `[1][C][ny][nx]`, the ranks int64 constants (as
//! an exporter writes BEVPoolV2's CUDA op as a custom node).
//!
//! Each step's value is kept symbolically ([`Pattern`]) until the last Transpose, which emits
//! one `BevPool` node; the three rank arrays come from the constants and are checked by
//! [`PoolTables::validate`] (every index in range, `ranks_feat` the pixel of `ranks_depth`,
//! `ranks_bev` sorted, so that equal cells form the intervals the engine pools). A graph has at
//! most one BEV pool.

use super::fold::{axis, reshape_dims, Const};
use super::lower::{act, emit, konst};
use super::node::OnnxNode;
use super::{Ctx, Val};
use crate::bev::PoolTables;
use crate::graph::{Op, TensorId};
use crate::Result;

/// The domain of the custom BEV-pool node.
pub const CUSTOM_DOMAIN: &str = "quadbev";

/// The custom-domain `quadbev.BevPool` node.
pub fn custom_bev_pool(ctx: &mut Ctx, node: &OnnxNode<'_>, inputs: &[Option<Val>]) -> Result<Val> {
    node.only_attributes(&["bev_shape"])?;
    let (depth, context) = (act(node, inputs, 0)?, act(node, inputs, 1)?);
    let mut ranks = Vec::with_capacity(3);
    for (k, what) in [(2, "ranks_depth"), (3, "ranks_feat"), (4, "ranks_bev")] {
        let c = konst(node, inputs, k, what)?.ok_or_else(|| node.error(format!("no {what}")))?;
        let flat = c.dims.len() == 1 || (c.dims.len() == 2 && c.dims[1] == 1);
        if !flat {
            return Err(node.error(format!("{what} has shape {:?}, expected [P]", c.dims)));
        }
        ranks.push(c.ints(node, what)?);
    }
    let [rd, rf, rb]: [Vec<i64>; 3] = ranks
        .try_into()
        .map_err(|_| node.error("internal: three rank arrays"))?;
    if rd.len() != rf.len() || rd.len() != rb.len() {
        return Err(node.error(format!(
            "rank arrays of {}, {} and {} points",
            rd.len(),
            rf.len(),
            rb.len()
        )));
    }
    let shape = node.ints("bev_shape")?.unwrap_or_default();
    let [ny, nx] = shape[..] else {
        return Err(node.error("attribute bev_shape = [ny, nx] is required"));
    };
    let (Ok(ny), Ok(nx)) = (usize::try_from(ny), usize::try_from(nx)) else {
        return Err(node.error(format!("bev_shape {shape:?} must be positive")));
    };
    if ny == 0 || nx == 0 || ny.checked_mul(nx).is_none() {
        return Err(node.error(format!("bev_shape {shape:?} must be positive")));
    }
    let p = Points {
        depth,
        ctx: context,
        rd,
        rf,
    };
    finish(ctx, node, &p, &rb, ny, nx)
}

/// A step of a multi-node form.
#[derive(Clone, Debug)]
pub enum Pattern {
    /// An NHWC tensor through a matrix product: `w` is `[out][in]`, `bias` named.
    Linear {
        /// The NCHW tensor.
        src: TensorId,
        /// Weights `[out][in]`.
        w: Vec<f32>,
        /// Output features.
        out_f: usize,
        /// Bias name and values, once added.
        bias: Option<(String, Vec<f32>)>,
    },
    /// `x > t` for a constant `t`.
    Greater {
        /// The tensor.
        x: TensorId,
        /// The threshold.
        t: f32,
    },
    /// A 4-D tensor flattened to 1-D (the depth).
    Flat {
        /// The tensor.
        src: TensorId,
    },
    /// A 4-D tensor transposed to NHWC (the context).
    Nhwc {
        /// The tensor.
        src: TensorId,
    },
    /// The NHWC context as rows `[N*h*w][C]`.
    Rows {
        /// The tensor.
        src: TensorId,
    },
    /// The depth gathered at `idx` (`col`: as a column `[P][1]`).
    DepthAt {
        /// The depth tensor.
        depth: TensorId,
        /// ranks_depth.
        idx: Vec<i64>,
        /// Unsqueezed to `[P][1]`.
        col: bool,
    },
    /// The context rows gathered at `idx`.
    FeatAt {
        /// The context tensor.
        ctx: TensorId,
        /// ranks_feat.
        idx: Vec<i64>,
    },
    /// Their product `[P][C]`.
    Product(Points),
    /// Scattered with addition into `cells` rows at `rb`.
    Scattered(Points, Vec<i64>, usize),
    /// The scattered rows as `[1][ny][nx][C]`.
    Grid(Points, Vec<i64>, usize, usize),
}

/// The gathered points of the pool.
#[derive(Clone, Debug)]
pub struct Points {
    /// Depth tensor `[N][D][h][w]`.
    pub depth: TensorId,
    /// Context tensor `[N][C][h][w]`.
    pub ctx: TensorId,
    /// ranks_depth.
    pub rd: Vec<i64>,
    /// ranks_feat.
    pub rf: Vec<i64>,
}

fn pattern(v: Pattern) -> Val {
    Val::Pattern(Box::new(v))
}

fn pattern_in(inputs: &[Option<Val>], k: usize) -> Option<&Pattern> {
    match inputs.get(k) {
        Some(Some(Val::Pattern(p))) => Some(p),
        _ => None,
    }
}

fn not_the_pattern(node: &OnnxNode<'_>) -> crate::Error {
    node.error(
        "on computed tensors this op is supported only inside the BEV pool's standard-op form (Reshape/Gather/Unsqueeze of the depth, Transpose/Reshape/Gather of the context, Mul, ScatterND or ScatterElements with reduction add into zeros, Reshape and Transpose to [1, C, ny, nx])",
    )
}

fn indices(node: &OnnxNode<'_>, c: Option<&Const>, rank: usize) -> Result<Vec<i64>> {
    let c = c.ok_or_else(|| node.error("the indices must be a constant"))?;
    if c.dims.len() != rank || (rank == 2 && c.dims[1] != 1) {
        return Err(node.error(format!("indices of shape {:?} are not the pool's", c.dims)));
    }
    c.ints(node, "the indices")
}

/// Transpose, Gather, Unsqueeze, ScatterND and ScatterElements on computed tensors.
pub fn lower(ctx: &mut Ctx, node: &OnnxNode<'_>, inputs: &[Option<Val>]) -> Result<Val> {
    match node.op() {
        "Transpose" => {
            node.only_attributes(&["perm"])?;
            let perm = node.ints("perm")?.unwrap_or_default();
            match (pattern_in(inputs, 0), perm.as_slice()) {
                (None, [0, 2, 3, 1]) => {
                    let src = act(node, inputs, 0)?;
                    if ctx.shape(src).len() != 4 {
                        return Err(not_the_pattern(node));
                    }
                    Ok(pattern(Pattern::Nhwc { src }))
                }
                (Some(Pattern::Grid(p, rb, ny, nx)), [0, 3, 1, 2]) => {
                    finish(ctx, node, p, rb, *ny, *nx)
                }
                (
                    Some(Pattern::Linear {
                        src,
                        w,
                        out_f,
                        bias,
                    }),
                    [0, 3, 1, 2],
                ) => linear(ctx, node, *src, w, *out_f, bias.as_ref()),
                _ => Err(not_the_pattern(node)),
            }
        }
        "Gather" | "GatherND" => {
            let idx = if node.op() == "Gather" {
                node.only_attributes(&["axis"])?;
                if node.int("axis", 0)? != 0 {
                    return Err(not_the_pattern(node));
                }
                indices(node, konst(node, inputs, 1, "the indices")?, 1)?
            } else {
                node.only_attributes(&["batch_dims"])?;
                if node.int("batch_dims", 0)? != 0 {
                    return Err(not_the_pattern(node));
                }
                indices(node, konst(node, inputs, 1, "the indices")?, 2)?
            };
            match pattern_in(inputs, 0) {
                Some(Pattern::Flat { src }) => Ok(pattern(Pattern::DepthAt {
                    depth: *src,
                    idx,
                    col: false,
                })),
                Some(Pattern::Rows { src }) => Ok(pattern(Pattern::FeatAt { ctx: *src, idx })),
                _ => Err(not_the_pattern(node)),
            }
        }
        "Unsqueeze" => {
            node.only_attributes(&["axes"])?;
            let axes = match konst(node, inputs, 1, "the axes")? {
                Some(c) => c.ints(node, "axes")?,
                None => node.ints("axes")?.unwrap_or_default(),
            };
            match pattern_in(inputs, 0) {
                Some(Pattern::DepthAt {
                    depth,
                    idx,
                    col: false,
                }) if axes.len() == 1 && axis(node, axes[0], 2)? == 1 => {
                    Ok(pattern(Pattern::DepthAt {
                        depth: *depth,
                        idx: idx.clone(),
                        col: true,
                    }))
                }
                _ => Err(not_the_pattern(node)),
            }
        }
        "ScatterND" => {
            node.only_attributes(&["reduction"])?;
            if node.string("reduction", "none")? != "add" {
                return Err(
                    node.error("ScatterND is lowered as the BEV pool, with reduction add only")
                );
            }
            let rb = indices(node, konst(node, inputs, 1, "the indices")?, 2)?;
            scattered(ctx, node, inputs, rb)
        }
        "ScatterElements" => {
            node.only_attributes(&["axis", "reduction"])?;
            if node.string("reduction", "none")? != "add"
                || axis(node, node.int("axis", 0)?, 2)? != 0
            {
                return Err(node.error(
                    "ScatterElements is lowered as the BEV pool (PyTorch's scatter_add over rows): axis 0, reduction add only",
                ));
            }
            let c = konst(node, inputs, 1, "the indices")?
                .ok_or_else(|| node.error("the indices must be a constant"))?;
            let (rows, cols) = match c.dims[..] {
                [r, k] => (r, k),
                _ => {
                    return Err(node.error(format!(
                        "indices of shape {:?} are not the pool's [P, C]",
                        c.dims
                    )))
                }
            };
            let all = c.ints(node, "the indices")?;
            // scatter_add(0, ranks_bev.unsqueeze(1).expand(-1, C), ..): every row one cell.
            let mut rb = Vec::with_capacity(rows);
            for (i, row) in all.chunks_exact(cols.max(1)).enumerate().take(rows) {
                if row.iter().any(|&v| v != row[0]) {
                    return Err(node.error(format!(
                        "indices row {i} names more than one cell: each point's channels must go to one cell (ranks_bev expanded over the channels)"
                    )));
                }
                rb.push(row[0]);
            }
            let channels = ctx.shape(match pattern_in(inputs, 2) {
                Some(Pattern::Product(p)) => p.ctx,
                _ => return Err(not_the_pattern(node)),
            })[1];
            if cols != channels || rb.len() != rows {
                return Err(node.error(format!(
                    "indices of shape {:?} for {channels} context channels",
                    c.dims
                )));
            }
            scattered(ctx, node, inputs, rb)
        }
        "MatMul" => {
            node.only_attributes(&[])?;
            let (Some(Pattern::Nhwc { src }), Some(w)) =
                (pattern_in(inputs, 0), konst(node, inputs, 1, "the weight")?)
            else {
                return Err(node.error(
                    "MatMul is lowered as PyTorch's nn.Linear over the channels: an NHWC transpose times a constant [in, out] weight",
                ));
            };
            let in_f = ctx.shape(*src)[1];
            let wv = w.floats(node, "the weight")?;
            let [wi, out_f] = w.dims[..] else {
                return Err(node.error(format!("weight {:?} is not 2-D", w.dims)));
            };
            if wi != in_f {
                return Err(node.error(format!("weight {:?} for {in_f} input channels", w.dims)));
            }
            // [in][out] -> [out][in].
            let mut t = vec![0.0; wv.len()];
            for i in 0..in_f {
                for o in 0..out_f {
                    t[o * in_f + i] = wv[i * out_f + o];
                }
            }
            Ok(pattern(Pattern::Linear {
                src: *src,
                w: t,
                out_f,
                bias: None,
            }))
        }
        "Greater" => {
            node.only_attributes(&[])?;
            let x = act(node, inputs, 0)?;
            match konst(node, inputs, 1, "the threshold")? {
                Some(c) if c.numel() == 1 => {
                    let t = c.floats(node, "the threshold")?[0];
                    Ok(pattern(Pattern::Greater { x, t }))
                }
                _ => Err(node.error(
                    "Greater is lowered only in PyTorch's softplus threshold (x > constant)",
                )),
            }
        }
        "Where" => {
            node.only_attributes(&[])?;
            let sp = act(node, inputs, 2).ok();
            match (pattern_in(inputs, 0), act(node, inputs, 1).ok(), sp) {
                (Some(Pattern::Greater { x, t }), Some(a), Some(sp))
                    if *x == a && *t >= 15.0 && is_softplus_of(ctx, sp, a) =>
                {
                    Ok(Val::Act(sp))
                }
                _ => Err(node.error(
                    "Where is lowered only as PyTorch's softplus threshold: Where(x > t, x, Softplus(x)) with t >= 15",
                )),
            }
        }
        _ => Err(not_the_pattern(node)),
    }
}

/// Whether float-graph tensor `sp` is `Softplus(x)`.
fn is_softplus_of(ctx: &Ctx, sp: TensorId, x: TensorId) -> bool {
    ctx.graph.nodes.iter().any(|n| {
        n.output == sp && n.inputs == [x] && n.op == Op::Act(crate::graph::Activation::Softplus)
    })
}

/// The bias `Add` of a Linear form.
pub fn linear_bias(node: &OnnxNode<'_>, inputs: &[Option<Val>]) -> Result<Val> {
    match (pattern_in(inputs, 0), konst(node, inputs, 1, "the bias")?) {
        (
            Some(Pattern::Linear {
                src,
                w,
                out_f,
                bias: None,
            }),
            Some(b),
        ) if b.dims == [*out_f] => Ok(pattern(Pattern::Linear {
            src: *src,
            w: w.clone(),
            out_f: *out_f,
            bias: Some((
                node.input(1).unwrap_or_default().to_string(),
                b.floats(node, "the bias")?,
            )),
        })),
        _ => Err(node.error(
            "Add on a matrix product is lowered as the bias of PyTorch's nn.Linear (a constant [out])",
        )),
    }
}

fn linear(
    ctx: &mut Ctx,
    node: &OnnxNode<'_>,
    src: TensorId,
    w: &[f32],
    out_f: usize,
    bias: Option<&(String, Vec<f32>)>,
) -> Result<Val> {
    let s = ctx.shape(src).to_vec();
    let in_f = s[1];
    let (bias_name, bias) = match bias {
        Some((n, v)) => (n.clone(), v.clone()),
        None => (format!("{}.bias", node.name), vec![0.0; out_f]),
    };
    let weight_name = match bias_name.strip_suffix(".bias") {
        Some(stem) => format!("{stem}.weight"),
        None => format!("{}.weight", node.name),
    };
    let weight = ctx.weight(&weight_name, vec![out_f, in_f], w.to_vec())?;
    let bias = ctx.weight(&bias_name, vec![out_f], bias)?;
    emit(
        ctx,
        node,
        Op::Linear {
            in_f,
            out_f,
            weight,
            bias,
        },
        vec![src],
        vec![s[0], out_f, s[2], s[3]],
    )
}

/// A Reshape of a pool step (or of the context in NHWC).
pub fn reshape(ctx: &mut Ctx, node: &OnnxNode<'_>, p: &Pattern, spec: &[i64]) -> Result<Val> {
    match p {
        Pattern::Nhwc { src } => {
            let s = ctx.shape(*src).to_vec();
            let nhwc = [s[0], s[2], s[3], s[1]];
            if reshape_dims(node, &nhwc, spec)? == [s[0] * s[2] * s[3], s[1]] {
                return Ok(pattern(Pattern::Rows { src: *src }));
            }
        }
        Pattern::DepthAt {
            depth,
            idx,
            col: false,
        } if reshape_dims(node, &[idx.len()], spec)? == [idx.len(), 1] => {
            return Ok(pattern(Pattern::DepthAt {
                depth: *depth,
                idx: idx.clone(),
                col: true,
            }));
        }
        Pattern::Scattered(pts, rb, cells) => {
            let c = ctx.shape(pts.ctx)[1];
            if let [1, ny, nx, cc] = reshape_dims(node, &[*cells, c], spec)?[..] {
                if cc == c && ny * nx == *cells {
                    return Ok(pattern(Pattern::Grid(pts.clone(), rb.clone(), ny, nx)));
                }
            }
        }
        _ => {}
    }
    Err(not_the_pattern(node))
}

/// The product of the gathered context and the gathered depth column.
pub fn mul(_ctx: &mut Ctx, node: &OnnxNode<'_>, inputs: &[Option<Val>]) -> Result<Val> {
    match (pattern_in(inputs, 0), pattern_in(inputs, 1)) {
        (
            Some(Pattern::FeatAt { ctx, idx: rf }),
            Some(Pattern::DepthAt {
                depth,
                idx: rd,
                col: true,
            }),
        )
        | (
            Some(Pattern::DepthAt {
                depth,
                idx: rd,
                col: true,
            }),
            Some(Pattern::FeatAt { ctx, idx: rf }),
        ) if rf.len() == rd.len() => Ok(pattern(Pattern::Product(Points {
            depth: *depth,
            ctx: *ctx,
            rd: rd.clone(),
            rf: rf.clone(),
        }))),
        _ => Err(not_the_pattern(node)),
    }
}

/// The scatter of the pool's product (input 2) into the zeros of input 0 at the cells `rb`,
/// one per point.
fn scattered(
    ctx: &mut Ctx,
    node: &OnnxNode<'_>,
    inputs: &[Option<Val>],
    rb: Vec<i64>,
) -> Result<Val> {
    let zeros = konst(node, inputs, 0, "the data")?
        .ok_or_else(|| node.error("the data must be a constant of zeros"))?;
    let all_zero = match &zeros.data {
        super::super::schema::Data::F32(v) => v.iter().all(|&x| x == 0.0),
        super::super::schema::Data::I64(_) => false,
    };
    let Some(Pattern::Product(p)) = pattern_in(inputs, 2) else {
        return Err(not_the_pattern(node));
    };
    let c = ctx.shape(p.ctx)[1];
    if !all_zero || zeros.dims.len() != 2 || zeros.dims[1] != c {
        return Err(node.error(format!(
            "the data must be float zeros of shape [cells, {c}], not {:?}",
            zeros.dims
        )));
    }
    if rb.len() != p.rd.len() {
        return Err(node.error(format!(
            "{} scatter indices for {} points",
            rb.len(),
            p.rd.len()
        )));
    }
    Ok(pattern(Pattern::Scattered(p.clone(), rb, zeros.dims[0])))
}

fn ranks(node: &OnnxNode<'_>, v: &[i64], below: usize, what: &str) -> Result<Vec<u32>> {
    v.iter()
        .enumerate()
        .map(|(k, &r)| {
            u32::try_from(r)
                .ok()
                .filter(|&r| (r as usize) < below)
                .ok_or_else(|| node.error(format!("{what}[{k}] = {r} is outside 0..{below}")))
        })
        .collect()
}

fn finish(
    ctx: &mut Ctx,
    node: &OnnxNode<'_>,
    p: &Points,
    rb: &[i64],
    ny: usize,
    nx: usize,
) -> Result<Val> {
    if ctx.tables.is_some() {
        return Err(node.error("a second BEV pool: the engine holds one pooling table set"));
    }
    let (d, c) = (ctx.shape(p.depth).to_vec(), ctx.shape(p.ctx).to_vec());
    if d.len() != 4 || c.len() != 4 || (d[0], d[2], d[3]) != (c[0], c[2], c[3]) {
        return Err(node.error(format!(
            "depth {d:?} and context {c:?} must be [N, D, h, w] and [N, C, h, w]"
        )));
    }
    let ranks_depth = ranks(node, &p.rd, d.iter().product(), "ranks_depth")?;
    let ranks_feat = ranks(node, &p.rf, d[0] * d[2] * d[3], "ranks_feat")?;
    let ranks_bev = ranks(node, rb, ny * nx, "ranks_bev")?;
    let tables = PoolTables::from_ranks(
        [d[0], d[1], d[2], d[3]],
        [nx, ny],
        ranks_depth,
        ranks_feat,
        ranks_bev,
    )
    .map_err(|e| node.error(format!("{e} (the engine pools points sorted by BEV cell)")))?;
    ctx.tables = Some(tables);
    emit(
        ctx,
        node,
        Op::BevPool,
        vec![p.depth, p.ctx],
        vec![1, c[1], ny, nx],
    )
}
