//! What the kernel table means for a whole model: the kernel each op runs with a table
//! ([`op_kernel`], for a tool that prints `op 17 conv2d -> avx2`) and the conv scratch the
//! model needs on another compile target ([`scratch_i16_for`], for the host writing the
//! firmware's constants). The engine itself asks the table per op
//! ([`crate::kernels::table::KernelTable`]).

use super::graph::{conv_params, Model, OpKind, OpRecord};
use crate::error::Result;
use crate::kernels::conv::ConvGeometry;
use crate::kernels::table::{conv_scratch_i16_for, Family, Kernel, KernelTable, Target};

/// The geometry of conv op `op` (as the engine computes it).
fn conv_geometry(model: &Model<'_>, op: &OpRecord) -> Result<ConvGeometry> {
    let x = model.tensor(op.inputs[0])?;
    let y = model.tensor(op.output)?;
    conv_params(op, x.zero_point)?.geometry(x.shape, y.shape)
}

/// The kernel family op `op` runs (a convolution by its layout, an upsample by its mode).
pub fn op_family(model: &Model<'_>, op: &OpRecord) -> Result<Family> {
    Ok(match op.kind {
        OpKind::Conv2d => Family::conv(&conv_geometry(model, op)?),
        OpKind::TransposeConv2d => Family::TransposeConv2d,
        OpKind::Add => Family::Add,
        OpKind::Lut => Family::Lut,
        OpKind::MaxPool => Family::MaxPool,
        OpKind::AvgPool => Family::AvgPool,
        OpKind::Concat => Family::Concat,
        // Mode 0 is nearest (the engine's rule).
        OpKind::Upsample if op.params[2] == 0 => Family::UpsampleNearest,
        OpKind::Upsample => Family::UpsampleBilinear,
        OpKind::Resample => Family::Resample,
        OpKind::Softmax => Family::Softmax,
        OpKind::Argmax => Family::Argmax,
        OpKind::BevPool => Family::BevPool,
    })
}

/// The family and kernel op `step` (schedule position) of `model` runs on the dispatch path
/// with `table` (an engine's: [`crate::exec::Engine::kernels`]; [`KernelTable::detect`] for
/// this CPU). Print it as `op {step} {family.name()} -> {kernel.name()}`.
pub fn op_kernel(model: &Model<'_>, table: &KernelTable, step: usize) -> Result<(Family, Kernel)> {
    let family = op_family(model, &model.op(step)?)?;
    Ok((family, table.kernel(family)))
}

/// `i16`s of conv scratch `model` needs on `target`: [`Model::scratch_i16`] as a build for
/// `target` computes it (the maximum over the model's convolutions of
/// [`conv_scratch_i16_for`]). On the host, `scratch_i16_for(&model, Target::Portable)` is the
/// ECU's `QUADBEV_SCRATCH_I16`; `Target::current()` gives [`Model::scratch_i16`] itself.
pub fn scratch_i16_for(model: &Model<'_>, target: Target) -> Result<usize> {
    let mut need = 0usize;
    for s in 0..model.op_count() {
        let op = model.op(s)?;
        if op.kind == OpKind::Conv2d {
            let geom = conv_geometry(model, &op)?;
            need = need.max(conv_scratch_i16_for(&geom, model.conv_band_rows(), target)?);
        }
    }
    Ok(need)
}
