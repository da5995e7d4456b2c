//! The occupancy classifier fused with its argmax: the INT8 graph rewritten so that the
//! occupancy head's last `Linear(2C, nz * classes)` (a 1x1 convolution writing the
//! `occ.logits` output) becomes one `ConvArgmax` op writing `occ.classes`, a `u8` tensor of one
//! class per voxel (`1 x ny x nx x nz`).
//!
//! The decoder keeps one class per voxel, so the logits (`nz * classes` bytes a cell: 11.5 MB
//! at `paper`, the streamed schedule's peak) never need to exist. The fused op computes each
//! tile of logits with the conv's own weights, bias, multipliers, zero point and clamp, then
//! the first maximum of every class run: the voxels are the ones `decode_occ` computes from the
//! unfused model's logits, byte for byte (`quadbev_core::exec::op::ConvArgmaxOp`;
//! checked by `tests/occ_classes.rs`). What is lost is the logits themselves: validation
//! compares the occupancy head by its voxels (mIoU against float), not by SQNR.

use quadbev_core::decode::occ::OccConfig;
use quadbev_core::exec::graph::Elem;
use quadbev_core::exec::op::{ConvArgmaxOp, OpParams};
use quadbev_core::kernels::conv::Padding;

use super::convert::QuantizedGraph;
use crate::blob::graph_writer::TensorSpec;
use crate::{Error, Result};

/// The graph output of the occupancy logits, and of the fused classifier's class indices.
pub const OCC_LOGITS: &str = "occ.logits";
/// The graph output name of the fused classifier's class indices.
pub const OCC_CLASSES: &str = "occ.classes";

/// `q` with the convolution writing `occ.logits` replaced by a `ConvArgmax` writing
/// `occ.classes` (same tensor index, now `u8` with `occ.nz` channels). Errors unless that
/// convolution is a plain 1x1 (stride 1, no padding, one group) whose output only the graph
/// reads, with `occ.nz * occ.classes` channels.
pub fn fuse_occ_classifier(q: &QuantizedGraph, occ: &OccConfig) -> Result<QuantizedGraph> {
    let mut q = q.clone();
    let k = q
        .outputs
        .iter()
        .position(|(n, _)| n == OCC_LOGITS)
        .ok_or_else(|| Error::invalid("the INT8 graph has no `occ.logits` output"))?;
    let t = q.outputs[k].1;
    let b = &mut q.builder;
    let step = b
        .ops
        .iter()
        .position(|o| o.output == t)
        .ok_or_else(|| Error::invalid("no op writes `occ.logits`"))?;
    if b.ops.iter().any(|o| o.inputs.contains(&t))
        || b.outputs.iter().filter(|&&o| o == t).count() != 1
    {
        return Err(Error::invalid(
            "`occ.logits` is read by an op or is more than one output: its classifier cannot be fused",
        ));
    }
    let op = &mut b.ops[step];
    let OpParams::Conv2d(c) = op.params else {
        return Err(Error::invalid(format!(
            "`occ.logits` is written by a {} op, not a 1x1 convolution",
            op.kind().name()
        )));
    };
    let pointwise = (c.kernel_h, c.kernel_w, c.stride_h, c.stride_w, c.groups) == (1, 1, 1, 1, 1)
        && c.padding == Padding::default();
    if !pointwise {
        return Err(Error::invalid(
            "`occ.logits` is not written by a plain 1x1 convolution (stride 1, no padding, one group)",
        ));
    }
    let logits = b.tensors[t];
    let channels = occ
        .nz
        .checked_mul(occ.classes)
        .ok_or_else(|| Error::invalid("occupancy height bins x classes overflow"))?;
    if logits.shape.c != channels || occ.nz == 0 {
        return Err(Error::invalid(format!(
            "`occ.logits` has {} channels, the occupancy head {} height bins x {} classes",
            logits.shape.c, occ.nz, occ.classes
        )));
    }
    op.params = OpParams::ConvArgmax(ConvArgmaxOp {
        classes: occ.classes,
        logit_zero_point: logits.zero_point,
        clamp: c.clamp,
    });
    b.tensors[t] = TensorSpec {
        shape: quadbev_core::kernels::Nhwc {
            c: occ.nz,
            ..logits.shape
        },
        elem: Elem::U8,
        scale: 1.0,
        zero_point: 0,
        persistent: false,
        external: false,
    };
    q.names[t] = OCC_CLASSES.into();
    q.outputs[k].0 = OCC_CLASSES.into();
    // The float logits are no longer held by any INT8 tensor.
    for slot in q.tensor_of.iter_mut() {
        if *slot == Some(t) {
            *slot = None;
        }
    }
    Ok(q)
}
