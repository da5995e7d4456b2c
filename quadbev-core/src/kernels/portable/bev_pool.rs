//! BEV pooling, optimized: channel-inner loops LLVM vectorizes. For each interval a block of up
//! to [`CHANNEL_BLOCK`] `i32` accumulators (one per channel) is summed over the run, then
//! requantized as a vector by the hoisted block requantization.
//!
//! Per point the work is one depth read and one contiguous row of `C` feature bytes:
//! `acc[c] += p * f[c]` with `p = p_q - zp_p`, as a 16-bit product (`|p * f| <= 255 * 128 =
//! 32,640` fits `i16`) widened into the `i32` accumulator; the feature zero point is taken out
//! once per interval as `zp_f * sum(p)`. Points with `p == 0` (probability exactly the depth
//! zero point, common after a peaked softmax) add nothing and are skipped; the others are
//! gathered in batches of 32 and added four rows per pass over the accumulators (A/B at paper
//! size, 3 alternating rounds on a loaded machine: one row per pass 13.3-14.0 ms, four rows
//! 8.6-9.2 ms on baseline x86-64; with AVX2 5.3-6.9 vs 5.6-5.7 ms, no clear difference). Every intermediate
//! is bounded by `255 * 128 * MAX_RUN < 2^31` and the result is the reference's exact
//! accumulator, so the outputs are those of [`crate::bev::pool::bev_pool`] bit for bit (the
//! suite checks it).

use crate::bev::pool::{check_accumulate, check_call, BevPoolParams, ValidPoolTables};
use crate::error::Result;

use super::requant::BlockRequant;

/// Channels accumulated at once (512 bytes of `i32` on the stack); more channels are
/// done in blocks, each walking the run again.
pub const CHANNEL_BLOCK: usize = 128;

/// Points gathered before they are added to the accumulators.
const BATCH: usize = 32;

/// `acc[c] += sum_i p[i] * feat[base[i] + c]`, four points per pass over `acc`. Every
/// `base[i] + acc.len()` is within `feat` (the caller's validated tables).
#[inline(always)]
fn add_batch(acc: &mut [i32], feat: &[i8], p: &[i16], base: &[usize]) {
    let w = acc.len();
    let mut quads = p.chunks_exact(4).zip(base.chunks_exact(4));
    for (p4, b4) in &mut quads {
        let (r0, r1) = (&feat[b4[0]..b4[0] + w], &feat[b4[1]..b4[1] + w]);
        let (r2, r3) = (&feat[b4[2]..b4[2] + w], &feat[b4[3]..b4[3] + w]);
        for (c, a) in acc.iter_mut().enumerate() {
            *a += (p4[0] * r0[c] as i16) as i32
                + (p4[1] * r1[c] as i16) as i32
                + (p4[2] * r2[c] as i16) as i32
                + (p4[3] * r3[c] as i16) as i32;
        }
    }
    let rest = p.len() / 4 * 4;
    for (&p, &b) in p[rest..].iter().zip(&base[rest..]) {
        for (a, &x) in acc.iter_mut().zip(&feat[b..b + w]) {
            *a += (p * x as i16) as i32;
        }
    }
}

/// The exact per-cell sums of a pooling: for each interval and each block of up to
/// [`CHANNEL_BLOCK`] channels, `sink(cell * channels + c0, sums)` with `sums[c] = sum over the
/// run of (p_q - zp_p) * (f_q - zp_f)` for channels `c0 ..`. The caller checked the buffer
/// lengths against the validated tables.
#[inline(always)]
fn cell_sums(
    tables: &ValidPoolTables<'_>,
    depth: &[i8],
    feat: &[i8],
    channels: usize,
    (zp_p, zp_f): (i32, i32),
    mut sink: impl FnMut(usize, &[i32]),
) {
    let t = tables.tables();
    let mut acc = [0i32; CHANNEL_BLOCK];
    let mut batch_p = [0i16; BATCH];
    let mut batch_base = [0usize; BATCH];
    let intervals = t
        .interval_starts
        .iter()
        .zip(t.interval_lens)
        .zip(t.interval_cells);
    for ((&start, &len), &cell) in intervals {
        // Validated: start + len <= kept, cell < nx * ny, every rank below its range, and the
        // buffer lengths match the shape (the callers' checks), so every slice below is in
        // bounds.
        let (s, e) = (start as usize, start as usize + len as usize);
        let (rd, rf) = (&t.ranks_depth[s..e], &t.ranks_feat[s..e]);
        let o = cell as usize * channels;
        for c0 in (0..channels).step_by(CHANNEL_BLOCK) {
            let acc = &mut acc[..CHANNEL_BLOCK.min(channels - c0)];
            acc.fill(0);
            let mut p_sum = 0i32;
            // Non-zero points gathered into a small batch, then added four at a time, so the
            // accumulators are loaded and stored once per four points.
            let mut n = 0usize;
            for (&d, &f) in rd.iter().zip(rf) {
                let p = depth[d as usize] as i32 - zp_p;
                if p == 0 {
                    continue;
                }
                p_sum += p;
                batch_p[n] = p as i16;
                batch_base[n] = f as usize * channels + c0;
                n += 1;
                if n == BATCH {
                    add_batch(acc, feat, &batch_p, &batch_base);
                    n = 0;
                }
            }
            add_batch(acc, feat, &batch_p[..n], &batch_base[..n]);
            let correction = zp_f * p_sum;
            for a in acc.iter_mut() {
                *a -= correction;
            }
            sink(o + c0, acc);
        }
    }
}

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
    let zps = (params.depth_zero_point, params.feat_zero_point);
    cell_sums(tables, depth, feat, channels, zps, |at, sums| {
        requant.run(sums, &mut output[at..at + sums.len()]);
    });
    Ok(())
}

/// BEV pooling into an `i32` accumulator; same contract and results as the reference
/// [`crate::bev::pool::bev_pool_accumulate`].
#[inline(always)] // so that the x86_64 AVX2 entry point compiles this body with AVX2
pub fn bev_pool_accumulate(
    tables: &ValidPoolTables<'_>,
    depth: &[i8],
    feat: &[i8],
    channels: usize,
    zero_points: (i32, i32),
    acc: &mut [i32],
) -> Result<()> {
    check_accumulate(tables, depth, feat, channels, acc)?;
    cell_sums(tables, depth, feat, channels, zero_points, |at, sums| {
        for (a, &s) in acc[at..at + sums.len()].iter_mut().zip(sums) {
            *a = a.wrapping_add(s);
        }
    });
    Ok(())
}
