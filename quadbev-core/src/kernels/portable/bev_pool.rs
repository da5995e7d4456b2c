//! BEV pooling, optimized: channel-inner loops LLVM vectorizes. For each interval a block of up
//! to [`CHANNEL_BLOCK`] `i32` accumulators (one per channel) is summed over the run, then
//! requantized as a vector by the hoisted block requantization.
//!
//! Per point the work is one depth read and one contiguous row of `C` feature bytes:
//! `acc[c] += p * f[c]` with `p = p_q - zp_p`, as a 16-bit product (`|p * f| <= 255 * 128 =
//! 32,640` fits `i16`) widened into the `i32` accumulator; the feature zero point is taken out
//! once per interval as `zp_f * sum(p)`. Points with `p == 0` (probability exactly the depth
//! zero point, common after a peaked softmax) add nothing and are skipped. Every intermediate
//! is bounded by `255 * 128 * MAX_RUN < 2^31` and the result is the reference's exact
//! accumulator, so the outputs are those of [`crate::bev::pool::bev_pool`] bit for bit (the
//! suite checks it).

use crate::bev::pool::{check_call, BevPoolParams, ValidPoolTables};
use crate::error::Result;

use super::requant::BlockRequant;

/// Channels accumulated at once (512 bytes of `i32` on the stack); more channels are
/// done in blocks, each walking the run again.
pub const CHANNEL_BLOCK: usize = 128;

/// BEV pooling; same contract and results as the reference [`crate::bev::pool::bev_pool`].
#[inline(always)] // so that the x86_64 AVX2 entry point compiles this body with AVX2
pub fn bev_pool(
    tables: &ValidPoolTables<'_>,
    depth: &[i8],
    feat: &[i8],
    channels: usize,
    params: &BevPoolParams,
    output: &mut [i8],
) -> Result<()> {
    check_call(tables, depth, feat, channels, params, output)?;
    output.fill(params.output_zero_point_i8());
    let requant = BlockRequant::new(
        params.multiplier,
        params.rounding,
        params.output_zero_point,
        i8::MIN,
        i8::MAX,
    );
    let t = tables.tables();
    let (zp_p, zp_f) = (params.depth_zero_point, params.feat_zero_point);
    let mut acc = [0i32; CHANNEL_BLOCK];
    let intervals = t
        .interval_starts
        .iter()
        .zip(t.interval_lens)
        .zip(t.interval_cells);
    for ((&start, &len), &cell) in intervals {
        // Validated: start + len <= kept, cell < nx * ny, every rank below its range, and the
        // buffer lengths match the shape (check_call), so every slice below is in bounds.
        let (s, e) = (start as usize, start as usize + len as usize);
        let (rd, rf) = (&t.ranks_depth[s..e], &t.ranks_feat[s..e]);
        let o = cell as usize * channels;
        let out_cell = &mut output[o..o + channels];
        for (b, out_block) in out_cell.chunks_mut(CHANNEL_BLOCK).enumerate() {
            let c0 = b * CHANNEL_BLOCK;
            let acc = &mut acc[..out_block.len()];
            acc.fill(0);
            let mut p_sum = 0i32;
            for (&d, &f) in rd.iter().zip(rf) {
                let p = depth[d as usize] as i32 - zp_p;
                if p == 0 {
                    continue;
                }
                p_sum += p;
                let base = f as usize * channels + c0;
                let row = &feat[base..base + acc.len()];
                let p16 = p as i16;
                for (a, &x) in acc.iter_mut().zip(row) {
                    *a += (p16 * x as i16) as i32;
                }
            }
            let correction = zp_f * p_sum;
            for a in acc.iter_mut() {
                *a -= correction;
            }
            requant.run(acc, out_block);
        }
    }
    Ok(())
}
