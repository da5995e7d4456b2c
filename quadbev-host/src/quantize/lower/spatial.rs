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

/// Upsample by `scale` in H and W, nearest or bilinear (aligned corners or half-pixel).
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
        UpsampleMode::Bilinear => (true, false),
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
    let (from, to) = (
        &cx.g.tensors[n.inputs[0]].shape,
        &cx.g.tensors[n.output].shape,
    );
    match (hwc_view(from), hwc_view(to)) {
        (Some(a), Some(b)) if a == b => {}
        _ => {
            return Err(Error::invalid(format!(
                "{}: reshape {from:?} -> {to:?} changes the batch or the H x W plane; the INT8 engine's HWC tensors alias a reshape only when it regroups the channels ([N][C][H][W] <-> [N][c1][c2]..[H][W], or [N][C] <-> [N][C][1][1])",
                n.name
            )))
        }
    }
    cx.tensor_of[n.output] = Some(cx.input(n.inputs[0])?);
    Ok(())
}

/// The `[N][C][H][W]` an INT8 HWC tensor holds a float shape as: `[N][C][H][W]` itself,
/// `[N][c1]..[ck][H][W]` with `C = c1 .. ck`, or `[N][C]` as `[N][C][1][1]`.
fn hwc_view(s: &[usize]) -> Option<[usize; 4]> {
    match s {
        [n, c] => Some([*n, *c, 1, 1]),
        [n, mid @ .., h, w] if !mid.is_empty() => Some([*n, mid.iter().product(), *h, *w]),
        _ => None,
    }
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

#[cfg(test)]
mod tests {
    use super::hwc_view;

    /// A reshape aliases its INT8 input exactly when both shapes are the same HWC tensor:
    /// the channels regrouped (the occupancy head's `[1][z * k][h][w]` <-> `[1][z][k][h][w]`),
    /// or `[N][C]` <-> `[N][C][1][1]`; a flatten of a plane or a change of H x W is not.
    #[test]
    fn only_channel_regroupings_alias() {
        let same = |a: &[usize], b: &[usize]| hwc_view(a).is_some() && hwc_view(a) == hwc_view(b);
        assert!(same(&[1, 24, 8, 8], &[1, 4, 6, 8, 8]));
        assert!(same(&[2, 16], &[2, 16, 1, 1]));
        assert!(same(&[1, 16, 1, 1], &[1, 16]));
        assert!(!same(&[1, 4, 2, 2], &[1, 16]));
        assert!(!same(&[1, 4, 2, 2], &[1, 4, 4, 1]));
        assert!(!same(&[1, 4, 2, 2], &[4, 1, 2, 2]));
        assert_eq!(hwc_view(&[16]), None);
        assert_eq!(hwc_view(&[1, 4, 4]), None);
    }
}
