//! [`OpKind::Lut`](super::OpKind::Lut): a 256-entry table (the activations: SiLU, sigmoid,
//! ...), indexed by the input byte.

use super::{Op, Refs};
use crate::error::{Error, Result};
use crate::exec::engine::RunCtx;
use crate::exec::graph::{rule, Model};
use crate::kernels;

pub(super) fn check(m: &Model<'_>, op: &Op) -> Result<usize> {
    op.want_inputs(1, 1).map_err(rule)?;
    op.want_refs(Refs::AUX).map_err(rule)?;
    let x = m.i8_tensor(op.inputs[0])?;
    let y = m.i8_tensor(op.output)?;
    if x.shape != y.shape {
        return Err(Error::ShapeMismatch("lut input and output differ"));
    }
    m.lut(op)?;
    Ok(0)
}

pub(super) fn run(r: &mut RunCtx<'_, '_>, op: &Op) -> Result<()> {
    let (_, xin) = r.input(op, 0)?;
    kernels::lut::apply_lut(xin, r.model.lut(op)?, r.out)
}
