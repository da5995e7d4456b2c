//! [`OpKind::Concat`](super::OpKind::Concat): channel concatenation of 1-4 inputs, each
//! copied or requantized into the output's quantization.

use super::{Op, Refs, MAX_OP_INPUTS};
use crate::error::{Error, Result};
use crate::exec::engine::RunCtx;
use crate::exec::graph::{rule, Model};
use crate::fixed_point::Rounding;
use crate::kernels::concat::{concat_channels, ConcatInput, ConcatRequant};
use crate::kernels::table::KernelTable;

pub(super) fn check(m: &Model<'_>, op: &Op) -> Result<usize> {
    op.want_refs(Refs::QUANT).map_err(rule)?;
    let y = m.i8_tensor(op.output)?;
    if op.quant.len != 4 * op.n_inputs {
        return Err(rule("concat quant length is not 4 per input"));
    }
    let mut total = 0usize;
    for (k, &i) in op.input_list().iter().enumerate() {
        let t = m.i8_tensor(i)?;
        let o = t.shape;
        if (o.n, o.h, o.w) != (y.shape.n, y.shape.h, y.shape.w) {
            return Err(Error::ShapeMismatch("concat input pixels differ"));
        }
        let r = m.concat_requant(op, k)?;
        if !r.identity && r.input_zero_point != t.zero_point {
            return Err(rule("concat input zero point differs from its tensor's"));
        }
        total = total
            .checked_add(o.c)
            .ok_or(Error::SizeOverflow("concat channels"))?;
    }
    if total != y.shape.c {
        return Err(Error::ShapeMismatch("concat channels do not add up"));
    }
    Ok(0)
}

pub(super) fn run(r: &mut RunCtx<'_, '_>, op: &Op) -> Result<()> {
    let mut parts = [ConcatInput {
        data: &[],
        axis_len: 1,
        requant: ConcatRequant::IDENTITY,
    }; MAX_OP_INPUTS];
    let n = op.n_inputs.min(parts.len());
    for (k, part) in parts.iter_mut().enumerate().take(n) {
        let (t, data) = r.input(op, k)?;
        *part = ConcatInput {
            data,
            axis_len: t.shape.c,
            requant: r.model.concat_requant(op, k)?,
        };
    }
    let y = r.output_desc(op)?;
    let pixels = y.shape.n * y.shape.h * y.shape.w; // bounded by y.len (load)
    #[cfg(feature = "threads")]
    if let Some(par) = r.par.as_mut() {
        // Split by pixels: each chunk concatenates its pixels of every input (a copy or a
        // requantization an element).
        let chunks = par.parts(pixels, (r.out.len() as u64).saturating_mul(32));
        if chunks > 1 {
            let (zp, rounding, k, reference) =
                (y.zero_point, r.model.rounding(), r.kernels, r.reference);
            return par.run(
                chunks,
                pixels,
                y.shape.c,
                r.out,
                (),
                |_| Ok(()),
                |px, out, _| {
                    let mut sub = parts;
                    for s in sub.iter_mut().take(n) {
                        s.data = s
                            .data
                            .get(px.start * s.axis_len..px.end * s.axis_len)
                            .ok_or(Error::InvalidParameter("concat input"))?;
                    }
                    concat_with(reference, &k, &sub[..n], px.len(), zp, rounding, out)
                },
            );
        }
    }
    let rounding = r.model.rounding();
    concat_with(
        r.reference,
        &r.kernels,
        &parts[..n],
        pixels,
        y.zero_point,
        rounding,
        r.out,
    )
}

/// The reference concat on the reference path, else the kernel table's.
fn concat_with(
    reference: bool,
    k: &KernelTable,
    inputs: &[ConcatInput<'_>],
    pixels: usize,
    zero_point: i32,
    rounding: Rounding,
    out: &mut [i8],
) -> Result<()> {
    if reference {
        concat_channels(inputs, pixels, zero_point, rounding, out)
    } else {
        k.concat_channels(inputs, pixels, zero_point, rounding, out)
    }
}
