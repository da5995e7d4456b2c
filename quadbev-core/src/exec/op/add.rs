//! [`OpKind::Add`](super::OpKind::Add): elementwise add of two int8 tensors of one shape
//! (TFLite's int8 add: two input multipliers, a headroom shift, an output multiplier).

use super::{decode_clamp, encode_clamp, slots_zero, Op, RawParams, Refs, SlotResult};
use crate::error::{Error, Result};
use crate::exec::engine::RunCtx;
use crate::exec::graph::{rule, Model};
use crate::kernels::{self, Clamp};

/// Add parameters as stored (slots: left shift, 0 x 10, clamp; the multipliers are the
/// op's quant reference).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct AddOp {
    /// Headroom shift of the differences.
    pub left_shift: i32,
    /// Fused activation.
    pub clamp: Clamp,
}

impl AddOp {
    pub(super) fn encode(&self) -> RawParams {
        let mut p = [0; 12];
        p[0] = self.left_shift;
        p[11] = encode_clamp(self.clamp);
        p
    }

    pub(super) fn decode(p: &RawParams) -> SlotResult<Self> {
        slots_zero(p, 1, 11)?;
        Ok(Self {
            left_shift: p[0],
            clamp: decode_clamp(p[11])?,
        })
    }

    pub(super) fn check(&self, m: &Model<'_>, op: &Op) -> Result<usize> {
        op.want_inputs(2, 2).map_err(rule)?;
        op.want_refs(Refs::QUANT).map_err(rule)?;
        let a = m.i8_tensor(op.inputs[0])?;
        let b = m.i8_tensor(op.inputs[1])?;
        let y = m.i8_tensor(op.output)?;
        if a.shape != b.shape || a.shape != y.shape {
            return Err(Error::ShapeMismatch("add operands differ in shape"));
        }
        m.add_params(op, self, a.zero_point, b.zero_point, y.zero_point)?
            .check()?;
        Ok(0)
    }

    pub(super) fn run(&self, r: &mut RunCtx<'_, '_>, op: &Op) -> Result<()> {
        let (a, ain) = r.input(op, 0)?;
        let (b, bin) = r.input(op, 1)?;
        let y = r.output_desc(op)?;
        let p = r
            .model
            .add_params(op, self, a.zero_point, b.zero_point, y.zero_point)?;
        if r.reference {
            return kernels::add::add(ain, bin, &p, r.out);
        }
        let k = r.kernels;
        #[cfg(feature = "threads")]
        if let Some(par) = r.par.as_mut() {
            // Elementwise: split by element ranges (two requantizations an element).
            let n = r.out.len();
            let parts = par.parts(n, (n as u64).saturating_mul(32));
            if parts > 1 {
                crate::error::check_len("add input", n, ain.len())?;
                crate::error::check_len("add input", n, bin.len())?;
                return par.run(
                    parts,
                    n,
                    1,
                    r.out,
                    (),
                    |_| Ok(()),
                    |e, out, _| k.add(&ain[e.clone()], &bin[e], &p, out),
                );
            }
        }
        k.add(ain, bin, &p, r.out)
    }
}
