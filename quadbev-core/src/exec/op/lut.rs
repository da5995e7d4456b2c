//! [`OpKind::Lut`](super::OpKind::Lut): a 256-entry table (the activations: SiLU, sigmoid,
//! ...), indexed by the input byte. It may run in place: its output the very bytes of its
//! input when it is the input's last reader ([`super::Op::may_overwrite`]).

use super::{Op, Refs};
use crate::error::{Error, Result};
use crate::exec::engine::RunCtx;
use crate::exec::graph::{rule, Model};
use crate::kernels::table::KernelTable;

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
    let lut = r.model.lut(op)?;
    let (x, y) = (r.model.tensor(op.inputs[0])?, r.output_desc(op)?);
    // The reference path runs the generic kernel, else the kernel table's.
    let k = if r.reference {
        KernelTable::portable()
    } else {
        r.kernels
    };
    if !x.external && x.offset == y.offset && x.len == y.len {
        // In place (`Op::may_overwrite`, proven at load: this op is the input's last
        // reader): each byte is read before it is written, by the same iteration.
        #[cfg(feature = "threads")]
        {
            let f = |_, out: &mut [i8]| {
                k.lut_in_place(out, lut);
                Ok(())
            };
            if let Some(done) = super::split_elementwise(r, f) {
                return done;
            }
        }
        k.lut_in_place(r.out, lut);
        return Ok(());
    }
    let (_, xin) = r.input(op, 0)?;
    #[cfg(feature = "threads")]
    {
        crate::error::check_len("lut input", r.out.len(), xin.len())?;
        let f = |e: core::ops::Range<usize>, out: &mut [i8]| k.lut(&xin[e], lut, out);
        if let Some(done) = super::split_elementwise(r, f) {
            return done;
        }
    }
    k.lut(xin, lut, r.out)
}
