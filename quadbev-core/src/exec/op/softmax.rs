//! [`OpKind::Softmax`](super::OpKind::Softmax): softmax over channels (TFLite's int8 softmax;
//! output zero point -128).

use super::{slots_zero, Op, RawParams, Refs, SlotResult};
use crate::error::{Error, Result};
use crate::exec::engine::RunCtx;
use crate::exec::graph::{rule, Model};
use crate::kernels;
use crate::kernels::axis::AxisLayout;
use crate::kernels::softmax::{SoftmaxParams, MAX_AXIS, OUTPUT_ZERO_POINT};

/// Slots: beta multiplier, left shift, diff_min.
pub(super) fn encode(p: &SoftmaxParams) -> RawParams {
    let mut r = [0; 12];
    r[0] = p.input_beta_multiplier;
    r[1] = p.input_beta_left_shift;
    r[2] = p.diff_min;
    r
}

pub(super) fn decode(p: &RawParams) -> SlotResult<SoftmaxParams> {
    slots_zero(p, 3, 12)?;
    Ok(SoftmaxParams {
        input_beta_multiplier: p[0],
        input_beta_left_shift: p[1],
        diff_min: p[2],
    })
}

pub(super) fn check(p: &SoftmaxParams, m: &Model<'_>, op: &Op) -> Result<usize> {
    op.want_inputs(1, 1).map_err(rule)?;
    op.want_refs(Refs::NONE).map_err(rule)?;
    let x = m.i8_tensor(op.inputs[0])?;
    let y = m.i8_tensor(op.output)?;
    p.check()?;
    if x.shape != y.shape || x.shape.c > MAX_AXIS {
        return Err(Error::ShapeMismatch("softmax shape"));
    }
    if y.zero_point != OUTPUT_ZERO_POINT {
        return Err(rule("softmax output zero point is not -128"));
    }
    AxisLayout::nhwc_channels(x.shape)?;
    Ok(0)
}

pub(super) fn run(p: &SoftmaxParams, r: &mut RunCtx<'_, '_>, op: &Op) -> Result<()> {
    let (x, xin) = r.input(op, 0)?;
    let layout = AxisLayout::nhwc_channels(x.shape)?;
    if r.reference {
        return kernels::softmax::softmax(xin, layout, p, r.out);
    }
    let k = r.kernels;
    #[cfg(feature = "threads")]
    if let Some(par) = r.par.as_mut() {
        // Split by pixels (each a softmax over its channels; an exp table look-up and a
        // division an element).
        let (pixels, c) = (layout.outer, layout.axis);
        let work = (r.out.len() as u64).saturating_mul(64);
        let parts = par.parts(pixels, work);
        if parts > 1 {
            crate::error::check_len("softmax input", r.out.len(), xin.len())?;
            return par.run(
                parts,
                pixels,
                c,
                r.out,
                (),
                |_| Ok(()),
                |px, out, _| {
                    let sub = AxisLayout::new(px.len(), c, 1);
                    k.softmax(&xin[px.start * c..px.end * c], sub, p, out)
                },
            );
        }
    }
    k.softmax(xin, layout, p, r.out)
}
