//! The ops that move values rather than mix channels: MaxPool, AvgPool and Upsample (output
//! quantization = input's, no requantization), GridSample (Resample over a static or an input
//! grid), Softmax (TFLite's int8 softmax), Reshape (the same bytes) and BevPool (the int8
//! BEVPoolV2 kernel over the core-layout tables).

use quadbev_core::bev::BevPoolParams;
use quadbev_core::kernels::pool::PoolParams;
use quadbev_core::kernels::resample::ResampleParams;
use quadbev_core::kernels::softmax::SoftmaxParams;

use super::{Lowering, Target};
use crate::blob::graph_writer::GridSource;
use crate::graph::{Node, UpsampleMode};
use crate::quantize::convert::grid_to_i32;
use crate::{Error, Result};

/// MaxPool (`average` false) or AvgPool (true), square window.
pub(super) fn pool(
    cx: &mut Lowering<'_>,
    n: &Node,
    kernel: usize,
    stride: usize,
    padding: usize,
    average: bool,
    to: Target,
) -> Result<()> {
    let x = cx.input(n.inputs[0])?;
    let y = cx.new_tensor(to.tensor)?;
    cx.b.pool(
        to.head,
        x,
        y,
        &PoolParams::square(kernel, stride, padding),
        average,
    );
    Ok(())
}

/// Upsample by `scale` in H and W, nearest or bilinear with aligned corners.
pub(super) fn upsample(
    cx: &mut Lowering<'_>,
    n: &Node,
    scale: usize,
    mode: UpsampleMode,
    to: Target,
) -> Result<()> {
    let x = cx.input(n.inputs[0])?;
    let y = cx.new_tensor(to.tensor)?;
    let (bilinear, ac) = match mode {
        UpsampleMode::Nearest => (false, false),
        UpsampleMode::BilinearAlignCorners => (true, true),
    };
    cx.b.upsample(to.head, x, y, (scale, scale), bilinear, ac);
    Ok(())
}

/// GridSample: Resample over the grid, stored in the blob as I16F16 when it is a constant of
/// the graph (map, occupancy), else read from its i32 graph input (`warp_grid.k`).
pub(super) fn grid_sample(
    cx: &mut Lowering<'_>,
    n: &Node,
    align_corners: bool,
    to: Target,
) -> Result<()> {
    let x = cx.input(n.inputs[0])?;
    let qi = cx.quant(n.inputs[0])?;
    let qo = cx.quant(to.tensor)?;
    let mut p = ResampleParams::from_scales(
        (qi.scale, qi.zero_point),
        (qo.scale, qo.zero_point),
        align_corners,
    )
    .map_err(|e| Error::invalid(format!("{}: {e}", n.name)))?;
    p.rounding = cx.rounding;
    let y = cx.new_tensor(to.tensor)?;
    let gt = n.inputs[1];
    if let Some(data) = cx.constants.get(&gt) {
        let raw = grid_to_i32(data)?;
        let pairs: Vec<[i32; 2]> = raw.chunks_exact(2).map(|c| [c[0], c[1]]).collect();
        cx.b.resample(to.head, x, GridSource::Static(&pairs), y, &p);
    } else {
        let gi = cx.input(gt)?;
        cx.b.resample(to.head, x, GridSource::Tensor(gi), y, &p);
    }
    Ok(())
}

/// Softmax over the channels; its output quantization is fixed
/// ([`SOFTMAX_QUANT`](crate::quantize::convert::SOFTMAX_QUANT)).
pub(super) fn softmax(cx: &mut Lowering<'_>, n: &Node, to: Target) -> Result<()> {
    let x = cx.input(n.inputs[0])?;
    let qi = cx.quant(n.inputs[0])?;
    let p = SoftmaxParams::from_scale(qi.scale, 1.0)
        .map_err(|e| Error::invalid(format!("{}: {e}", n.name)))?;
    let y = cx.new_tensor(to.tensor)?;
    cx.b.softmax(to.head, x, y, &p);
    Ok(())
}

/// Reshape: no INT8 op. NHWC with channels innermost: `[1][z][k][h][w]` from
/// `[1][z * k][h][w]` is the same bytes (channel z * k + class).
pub(super) fn reshape(cx: &mut Lowering<'_>, n: &Node) -> Result<()> {
    cx.tensor_of[n.output] = Some(cx.input(n.inputs[0])?);
    Ok(())
}

/// BevPool: depth (softmaxed) and context into the BEV grid over the core-layout tables.
pub(super) fn bev_pool(cx: &mut Lowering<'_>, n: &Node, to: Target) -> Result<()> {
    let d = cx.input(n.inputs[0])?;
    let f = cx.input(n.inputs[1])?;
    let qd = cx.quant(n.inputs[0])?;
    let qf = cx.quant(n.inputs[1])?;
    let qo = cx.quant(to.tensor)?;
    let mut p = BevPoolParams::from_scales(
        (qd.scale, qd.zero_point),
        (qf.scale, qf.zero_point),
        (qo.scale, qo.zero_point),
    )
    .map_err(|e| Error::invalid(format!("{}: {e}", n.name)))?;
    p.rounding = cx.rounding;
    let y = cx.new_tensor(to.tensor)?;
    cx.b.bev_pool(to.head, d, f, y, cx.tables, &p);
    Ok(())
}
