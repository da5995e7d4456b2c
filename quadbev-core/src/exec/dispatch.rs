//! What the kernel table means for a whole model: the kernel each op runs with a table
//! ([`op_kernel`], for a tool that prints `op 17 conv2d -> avx2`; `quadbev inspect` through
//! [`super::engine::kernel_name`]) and the conv scratch the model needs on another compile
//! target ([`scratch_i16_for`], for the host writing the firmware's constants). The engine
//! itself asks its table per op ([`crate::kernels::table::KernelTable`]).

use super::graph::Model;
use super::op::{ConvOp, Op, OpParams};
use crate::error::Result;
use crate::kernels::conv::ConvGeometry;
use crate::kernels::table::{conv_scratch_i16_for, Family, Kernel, KernelTable, Target};

/// The geometry of conv op `op` (as the engine computes it).
fn conv_geometry(model: &Model<'_>, c: &ConvOp, op: &Op) -> Result<ConvGeometry> {
    let x = model.tensor(op.inputs[0])?;
    let y = model.tensor(op.output)?;
    c.kernel(x.zero_point).geometry(x.shape, y.shape)
}

/// The kernel family op `op` of `model` runs (a convolution by its layout, an upsample by its
/// mode).
pub fn op_family(model: &Model<'_>, op: &Op) -> Result<Family> {
    Ok(match &op.params {
        OpParams::Conv2d(c) => Family::conv(&conv_geometry(model, c, op)?),
        OpParams::TransposeConv2d(_) => Family::TransposeConv2d,
        OpParams::Add(_) => Family::Add,
        OpParams::Lut => Family::Lut,
        OpParams::MaxPool(_) => Family::MaxPool,
        OpParams::AvgPool(_) => Family::AvgPool,
        OpParams::Concat => Family::Concat,
        OpParams::Upsample(u) if u.bilinear => Family::UpsampleBilinear,
        OpParams::Upsample(_) => Family::UpsampleNearest,
        OpParams::Resample(_) => Family::Resample,
        OpParams::Softmax(_) => Family::Softmax,
        OpParams::Argmax(_) => Family::Argmax,
        OpParams::BevPool(_) => Family::BevPool,
        OpParams::Requantize => Family::Requantize,
        OpParams::ConvArgmax(c) => Family::conv(&c.tiling(model, op)?.geom),
    })
}

/// The family and kernel op `op` of `model` runs on the dispatch path with `table`.
pub fn op_kernel_of(model: &Model<'_>, table: &KernelTable, op: &Op) -> Result<(Family, Kernel)> {
    let family = op_family(model, op)?;
    Ok((family, table.kernel(family)))
}

/// The family and kernel op `step` (schedule position) of `model` runs on the dispatch path
/// with `table` (an engine's: [`crate::exec::Engine::kernels`]; [`KernelTable::detect`] for
/// this CPU). Print it as `op {step} {family.name()} -> {kernel.name()}`.
pub fn op_kernel(model: &Model<'_>, table: &KernelTable, step: usize) -> Result<(Family, Kernel)> {
    op_kernel_of(model, table, &model.op(step)?)
}

/// `i16`s of conv scratch `model` needs on `target`: [`Model::scratch_i16`] as a build for
/// `target` computes it (the maximum over the model's convolutions of
/// [`conv_scratch_i16_for`]). On the host, `scratch_i16_for(&model, Target::Portable)` is the
/// ECU's `QUADBEV_SCRATCH_I16`; `Target::current()` gives [`Model::scratch_i16`] itself.
pub fn scratch_i16_for(model: &Model<'_>, target: Target) -> Result<usize> {
    let mut need = 0usize;
    for s in 0..model.op_count() {
        let op = model.op(s)?;
        match &op.params {
            OpParams::Conv2d(c) => {
                let geom = conv_geometry(model, c, &op)?;
                need = need.max(conv_scratch_i16_for(&geom, model.conv_band_rows(), target)?);
            }
            OpParams::ConvArgmax(c) => need = need.max(c.scratch_for(model, &op, target)?),
            OpParams::TransposeConv2d(t) => need = need.max(t.scratch_for(model, &op, target)?),
            _ => {}
        }
    }
    Ok(need)
}
