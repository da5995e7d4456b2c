//! [`OpKind::Resample`](super::OpKind::Resample): bilinear resampling of an int8 image over
//! an I16F16 grid, static (the Resample section) or a graph tensor (the per-frame ego-motion
//! warp grid).

use super::{slot_flag, slots_zero, Op, RawParams, Refs, SlotResult};
use crate::error::{checked_product, Error, Result};
use crate::exec::engine::RunCtx;
use crate::exec::graph::{le_i32, rule, Elem, Model};
use crate::kernels::resample::GridCoord;
use crate::kernels::{self, Nhwc};

/// Longest output row a resample may have (its grid row is decoded into a stack buffer of
/// this many points, 2 KiB).
pub const MAX_GRID_ROW: usize = 256;

/// Resample parameters as stored (slot: align_corners; the multiplier is the op's quant
/// reference).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ResampleOp {
    /// Grid coordinates map -1/1 to the corner pixels' centres.
    pub align_corners: bool,
}

impl ResampleOp {
    pub(super) fn encode(&self) -> RawParams {
        let mut p = [0; 12];
        p[0] = i32::from(self.align_corners);
        p
    }

    pub(super) fn decode(p: &RawParams) -> SlotResult<Self> {
        slots_zero(p, 1, 12)?;
        Ok(Self {
            align_corners: slot_flag(p, 0, "resample align_corners not 0/1")?,
        })
    }

    pub(super) fn check(&self, m: &Model<'_>, op: &Op) -> Result<usize> {
        op.want_inputs(1, 2).map_err(rule)?;
        let x = m.i8_tensor(op.inputs[0])?;
        let y = m.i8_tensor(op.output)?;
        let params = m.resample_params(op, self, x.zero_point, y.zero_point)?;
        params.check()?;
        if x.shape.n != y.shape.n || x.shape.c != y.shape.c {
            return Err(Error::ShapeMismatch("resample batch or channels"));
        }
        if x.shape.h > i32::MAX as usize || x.shape.w > i32::MAX as usize {
            return Err(Error::SizeOverflow("resample input extent"));
        }
        let points = checked_product(&[y.shape.n, y.shape.h, y.shape.w], "grid")?;
        if y.shape.w > MAX_GRID_ROW {
            return Err(rule("resample output row longer than MAX_GRID_ROW"));
        }
        if op.n_inputs == 2 {
            op.want_refs(Refs::QUANT).map_err(rule)?;
            let g = m.tensor(op.inputs[1])?;
            if g.elem != Elem::I32 || g.shape != Nhwc::new(y.shape.n, y.shape.h, y.shape.w, 2) {
                return Err(Error::ShapeMismatch("resample grid tensor"));
            }
        } else {
            op.want_refs(Refs::QUANT_AUX).map_err(rule)?;
            let want = points.checked_mul(2).ok_or(Error::SizeOverflow("grid"))?;
            if op.aux.len != want {
                return Err(rule("resample grid length"));
            }
            let end = op
                .aux
                .offset
                .checked_add(want)
                .and_then(|e| e.checked_mul(4));
            if !matches!(end, Some(e) if e <= m.sections().resample.len()) {
                return Err(rule("resample grid reference out of bounds"));
            }
        }
        Ok(0)
    }

    pub(super) fn run(&self, r: &mut RunCtx<'_, '_>, op: &Op) -> Result<()> {
        let m = r.model;
        let (x, xin) = r.input(op, 0)?;
        let y = r.output_desc(op)?;
        let p = m.resample_params(op, self, x.zero_point, y.zero_point)?;
        let grid_in = if op.n_inputs == 2 {
            Some(r.input(op, 1)?.1)
        } else {
            None
        };
        let (oh, ow, c) = (y.shape.h, y.shape.w, y.shape.c);
        if ow > MAX_GRID_ROW {
            return Err(Error::InvalidParameter("resample row too long"));
        }
        let image = x.shape.h * x.shape.w * c; // bounded by x.len (load)
        let in_shape = Nhwc::new(1, x.shape.h, x.shape.w, c);
        let (reference, table) = (r.reference, r.kernels);
        // Output rows `rows` (global: `n * oh + oy`) into `out`, which holds exactly them.
        let body = |rows: core::ops::Range<usize>, out: &mut [i8]| -> Result<()> {
            let mut grid = [[GridCoord::ZERO; 2]; MAX_GRID_ROW];
            for row in rows.clone() {
                let n = row / oh;
                let img = xin
                    .get(n * image..(n + 1) * image)
                    .ok_or(Error::InvalidParameter("resample input"))?;
                for (j, g) in grid.iter_mut().enumerate().take(ow) {
                    let i = 2 * (row * ow + j);
                    let (gx, gy) = match grid_in {
                        Some(b) => (le_i32_at(b, i)?, le_i32_at(b, i + 1)?),
                        None => (m.grid_raw(op, i)?, m.grid_raw(op, i + 1)?),
                    };
                    *g = [GridCoord::from_bits(gx), GridCoord::from_bits(gy)];
                }
                let k = row - rows.start;
                let o = out
                    .get_mut(k * ow * c..(k + 1) * ow * c)
                    .ok_or(Error::InvalidParameter("resample output"))?;
                let g = &grid[..ow];
                if reference {
                    kernels::resample::resample_bilinear(img, in_shape, g, 1, ow, &p, o)?;
                } else {
                    table.resample_bilinear(img, in_shape, g, 1, ow, &p, o)?;
                }
            }
            Ok(())
        };
        let rows = y.shape.n * oh;
        #[cfg(feature = "threads")]
        if let Some(par) = r.par.as_mut() {
            // Four taps and a requantization an output element.
            let work = (r.out.len() as u64).saturating_mul(64);
            let parts = par.parts(rows, work);
            if parts > 1 {
                return par.run(
                    parts,
                    rows,
                    ow * c,
                    r.out,
                    (),
                    |_| Ok(()),
                    |rs, out, _| body(rs, out),
                );
            }
        }
        body(0..rows, r.out)
    }
}

/// Little-endian i32 element `i` of a grid tensor's bytes.
fn le_i32_at(bytes: &[i8], i: usize) -> Result<i32> {
    let b: &[u8] = bytemuck::cast_slice(bytes);
    le_i32(b, i).ok_or(Error::InvalidParameter("grid index"))
}
