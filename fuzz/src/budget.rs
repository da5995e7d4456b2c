//! What a fuzz target lets a case use: an ECU runs a model over an arena of fixed size, so a
//! blob that asks for more is refused by the integrator's check, not run. The bounds keep each
//! execution in milliseconds and far inside libFuzzer's `-rss_limit_mb`.

use quadbev_core::exec::{Model, OpKind};

/// Most arena bytes a fuzzed model may ask for.
pub const MAX_ARENA_BYTES: usize = 4 << 20;
/// Most conv scratch (`i16` elements) a fuzzed model may ask for.
pub const MAX_SCRATCH_I16: usize = 1 << 20;
/// Most work units of one frame ([`frame_work`]).
pub const MAX_FRAME_WORK: u64 = 40_000_000;

/// An upper estimate of a frame's work: per op, its output elements times the weights per
/// output channel (the multiply-accumulates of a conv), plus the bytes it reads and its table
/// length times the output channels (BEV pooling). `None` when an op or tensor does not decode (the engine refuses such a model).
pub fn frame_work(m: &Model<'_>) -> Option<u64> {
    let mut total = 0u64;
    for s in 0..m.op_count() {
        let op = m.op(s).ok()?;
        let out = m.tensor(op.output).ok()?;
        let out_elems = out.len as u64;
        let per_out = match op.kind() {
            OpKind::Conv2d | OpKind::TransposeConv2d | OpKind::ConvArgmax => {
                (op.weights.len as u64) / (out.shape.c.max(1) as u64)
            }
            _ => 1,
        };
        let mut read = 0u64;
        for &t in op.input_list() {
            read = read.saturating_add(m.tensor(t).ok()?.len as u64);
        }
        total = total
            .saturating_add(out_elems.saturating_mul(per_out.max(1)))
            .saturating_add(read)
            .saturating_add((op.aux.len as u64).saturating_mul(out.shape.c.max(1) as u64));
    }
    Some(total)
}
