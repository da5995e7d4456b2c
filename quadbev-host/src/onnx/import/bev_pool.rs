//! The BEV pool from its standard-op form, as [`crate::onnx::export`] writes it (BEVPoolV2's
//! gather-multiply-scatter):
//!
//! ```text
//! depth [N][D][h][w] -> Reshape [-1] -> Gather(ranks_depth) -> Unsqueeze(1) ---------.
//! context [N][C][h][w] -> Transpose(0,2,3,1) -> Reshape [N*h*w, C] -> Gather(ranks_feat) -> Mul
//! zeros [ny*nx, C] -> ScatterND(ranks_bev [P, 1], reduction = add) <----------------------'
//!   -> Reshape [1, ny, nx, C] -> Transpose(0,3,1,2) -> BEV [1][C][ny][nx]
//! ```
//!
//! Each step's value is kept symbolically ([`PoolVal`]) until the last Transpose, which emits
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

/// A step of the pool pattern.
#[derive(Clone, Debug)]
pub enum PoolVal {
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

fn pool(v: PoolVal) -> Val {
    Val::Pool(Box::new(v))
}

fn pool_in(inputs: &[Option<Val>], k: usize) -> Option<&PoolVal> {
    match inputs.get(k) {
        Some(Some(Val::Pool(p))) => Some(p),
        _ => None,
    }
}

fn not_the_pattern(node: &OnnxNode<'_>) -> crate::Error {
    node.error(
        "on computed tensors this op is supported only inside the BEV pool's standard-op form (Reshape/Gather/Unsqueeze of the depth, Transpose/Reshape/Gather of the context, Mul, ScatterND with reduction add into zeros, Reshape and Transpose to [1, C, ny, nx])",
    )
}

fn indices(node: &OnnxNode<'_>, c: Option<&Const>, rank: usize) -> Result<Vec<i64>> {
    let c = c.ok_or_else(|| node.error("the indices must be a constant"))?;
    if c.dims.len() != rank || (rank == 2 && c.dims[1] != 1) {
        return Err(node.error(format!("indices of shape {:?} are not the pool's", c.dims)));
    }
    c.ints(node, "the indices")
}

/// Transpose, Gather, Unsqueeze and ScatterND on computed tensors.
pub fn lower(ctx: &mut Ctx, node: &OnnxNode<'_>, inputs: &[Option<Val>]) -> Result<Val> {
    match node.op() {
        "Transpose" => {
            node.only_attributes(&["perm"])?;
            let perm = node.ints("perm")?.unwrap_or_default();
            match (pool_in(inputs, 0), perm.as_slice()) {
                (None, [0, 2, 3, 1]) => {
                    let src = act(node, inputs, 0)?;
                    if ctx.shape(src).len() != 4 {
                        return Err(not_the_pattern(node));
                    }
                    Ok(pool(PoolVal::Nhwc { src }))
                }
                (Some(PoolVal::Grid(p, rb, ny, nx)), [0, 3, 1, 2]) => {
                    finish(ctx, node, p, rb, *ny, *nx)
                }
                _ => Err(not_the_pattern(node)),
            }
        }
        "Gather" => {
            node.only_attributes(&["axis"])?;
            if node.int("axis", 0)? != 0 {
                return Err(not_the_pattern(node));
            }
            let idx = indices(node, konst(node, inputs, 1, "the indices")?, 1)?;
            match pool_in(inputs, 0) {
                Some(PoolVal::Flat { src }) => Ok(pool(PoolVal::DepthAt {
                    depth: *src,
                    idx,
                    col: false,
                })),
                Some(PoolVal::Rows { src }) => Ok(pool(PoolVal::FeatAt { ctx: *src, idx })),
                _ => Err(not_the_pattern(node)),
            }
        }
        "Unsqueeze" => {
            node.only_attributes(&["axes"])?;
            let axes = match konst(node, inputs, 1, "the axes")? {
                Some(c) => c.ints(node, "axes")?,
                None => node.ints("axes")?.unwrap_or_default(),
            };
            match pool_in(inputs, 0) {
                Some(PoolVal::DepthAt {
                    depth,
                    idx,
                    col: false,
                }) if axes.len() == 1 && axis(node, axes[0], 2)? == 1 => {
                    Ok(pool(PoolVal::DepthAt {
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
            let zeros = konst(node, inputs, 0, "the data")?
                .ok_or_else(|| node.error("the data must be a constant of zeros"))?;
            let all_zero = match &zeros.data {
                super::super::schema::Data::F32(v) => v.iter().all(|&x| x == 0.0),
                super::super::schema::Data::I64(_) => false,
            };
            let rb = indices(node, konst(node, inputs, 1, "the indices")?, 2)?;
            let Some(PoolVal::Product(p)) = pool_in(inputs, 2) else {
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
            Ok(pool(PoolVal::Scattered(p.clone(), rb, zeros.dims[0])))
        }
        _ => Err(not_the_pattern(node)),
    }
}

/// A Reshape of a pool step (or of the context in NHWC).
pub fn reshape(ctx: &mut Ctx, node: &OnnxNode<'_>, p: &PoolVal, spec: &[i64]) -> Result<Val> {
    match p {
        PoolVal::Nhwc { src } => {
            let s = ctx.shape(*src).to_vec();
            let nhwc = [s[0], s[2], s[3], s[1]];
            if reshape_dims(node, &nhwc, spec)? == [s[0] * s[2] * s[3], s[1]] {
                return Ok(pool(PoolVal::Rows { src: *src }));
            }
        }
        PoolVal::DepthAt {
            depth,
            idx,
            col: false,
        } if reshape_dims(node, &[idx.len()], spec)? == [idx.len(), 1] => {
            return Ok(pool(PoolVal::DepthAt {
                depth: *depth,
                idx: idx.clone(),
                col: true,
            }));
        }
        PoolVal::Scattered(pts, rb, cells) => {
            let c = ctx.shape(pts.ctx)[1];
            if let [1, ny, nx, cc] = reshape_dims(node, &[*cells, c], spec)?[..] {
                if cc == c && ny * nx == *cells {
                    return Ok(pool(PoolVal::Grid(pts.clone(), rb.clone(), ny, nx)));
                }
            }
        }
        _ => {}
    }
    Err(not_the_pattern(node))
}

/// The product of the gathered context and the gathered depth column.
pub fn mul(_ctx: &mut Ctx, node: &OnnxNode<'_>, inputs: &[Option<Val>]) -> Result<Val> {
    match (pool_in(inputs, 0), pool_in(inputs, 1)) {
        (
            Some(PoolVal::FeatAt { ctx, idx: rf }),
            Some(PoolVal::DepthAt {
                depth,
                idx: rd,
                col: true,
            }),
        )
        | (
            Some(PoolVal::DepthAt {
                depth,
                idx: rd,
                col: true,
            }),
            Some(PoolVal::FeatAt { ctx, idx: rf }),
        ) if rf.len() == rd.len() => Ok(pool(PoolVal::Product(Points {
            depth: *depth,
            ctx: *ctx,
            rd: rd.clone(),
            rf: rf.clone(),
        }))),
        _ => Err(not_the_pattern(node)),
    }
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
