//! Multi-threaded execution (feature `threads`, which implies `std`; never in a `no_std`
//! build): [`Workers`] lets [`Engine::run_frame_threaded`] split each heavy op over `threads`
//! workers, one `std::thread::scope` per op (the calling thread is worker 0).
//!
//! * **What is split**: convolutions (general, 1x1, depthwise; every x86 path), the transposed
//!   convolution, resample, add, LUT and softmax, by output rows (global rows `n * out_h +
//!   oy`, so a range may span the cameras of a batch) or, for the elementwise ops, by
//!   contiguous element ranges. Each worker writes its own disjoint bytes of the output and
//!   every kernel computes a row from the inputs alone (integer arithmetic, no shared
//!   accumulator), so the bytes are the same for any thread count (tests:
//!   `quadbev-core/tests/threads.rs`, `quadbev-host/tests/threads.rs`). The other ops (pools,
//!   concat, upsample, argmax, BEV pool) run on worker 0: together under 2 % of a `paper`
//!   frame.
//! * **Small ops are not split**: an op is cut into at most `work / min_part_work` parts
//!   ([`MIN_PART_WORK`] by default, in multiply-accumulate equivalents: about 70 us of one
//!   core), so the many small ops of `tiny` run as before.
//! * **Scratch**: worker 0 uses the engine's conv scratch; every other worker gets its own
//!   [`Model::scratch_i16`] `i16`s out of the slice given to [`Workers::new`]
//!   ([`Workers::scratch_i16`]: `(threads - 1) x Model::scratch_i16`). A convolution packs its
//!   weights once, into worker 0's scratch, and every worker reads that packing; a worker's
//!   own scratch holds its input band only (so it runs more rows per band).
//! * **Errors**: the first error in part order is returned (deterministic); a panicking
//!   worker is an error, not a panic of the caller.
//!
//! [`Engine::run_frame_threaded`]: super::Engine::run_frame_threaded
//! [`Model::scratch_i16`]: super::Model::scratch_i16

use core::ops::Range;

use super::graph::Model;
use crate::error::{check_len, Error, Result};

/// Default least work of one part of a split op, in multiply-accumulate equivalents (4 M:
/// about 70 us of one AVX2 core, several times a scoped thread's start and join).
pub const MIN_PART_WORK: u64 = 4_000_000;

/// The workers of a threaded run: how many, their conv scratch, the split threshold.
#[derive(Debug)]
pub struct Workers<'s> {
    threads: usize,
    per: usize,
    scratch: &'s mut [i16],
    min_part_work: u64,
}

impl<'s> Workers<'s> {
    /// `i16`s of scratch [`Workers::new`] needs for `threads` workers of `model`: `(threads -
    /// 1) x` [`Model::scratch_i16`] (worker 0 uses the engine's own), checked.
    pub fn scratch_i16(model: &Model<'_>, threads: usize) -> Result<usize> {
        if threads == 0 {
            return Err(Error::ZeroDimension("worker threads"));
        }
        (threads - 1)
            .checked_mul(model.scratch_i16())
            .ok_or(Error::SizeOverflow("worker scratch"))
    }

    /// `threads` workers (1 = no split: the single-threaded run) for `model` over `scratch`
    /// (at least [`Workers::scratch_i16`] `i16`s; too short is [`Error::BufferLength`]).
    pub fn new(model: &Model<'_>, threads: usize, scratch: &'s mut [i16]) -> Result<Self> {
        let need = Self::scratch_i16(model, threads)?;
        if scratch.len() < need {
            return Err(Error::BufferLength {
                what: "worker scratch i16s",
                expected: need,
                actual: scratch.len(),
            });
        }
        Ok(Self {
            threads,
            per: model.scratch_i16(),
            scratch,
            min_part_work: MIN_PART_WORK,
        })
    }

    /// Workers, the calling thread included.
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// Sets the least work of one part (0 splits every op as far as its rows allow: what the
    /// determinism tests do on small models).
    pub fn set_min_part_work(&mut self, work: u64) {
        self.min_part_work = work;
    }

    /// The splitter one op sees.
    pub(crate) fn par(&mut self) -> Par<'_> {
        Par {
            threads: self.threads,
            per: self.per,
            scratch: self.scratch,
            min_part_work: self.min_part_work,
        }
    }
}

/// What an op's run sees of the workers: [`Par::parts`] to decide, [`Par::run`] to split.
#[derive(Debug)]
pub(crate) struct Par<'p> {
    threads: usize,
    per: usize,
    scratch: &'p mut [i16],
    min_part_work: u64,
}

/// The `i`-th of `parts` balanced ranges of `0..rows` (the first `rows % parts` one longer).
pub(crate) fn part(rows: usize, parts: usize, i: usize) -> Range<usize> {
    let (q, r) = (rows / parts, rows % parts);
    let start = i * q + i.min(r);
    start..start + q + usize::from(i < r)
}

impl Par<'_> {
    /// Parts a job of `rows` independent rows and `work` units is split into: at most the
    /// workers, the rows and `work / min_part_work`; at least 1.
    pub fn parts(&self, rows: usize, work: u64) -> usize {
        let by_work = work
            .checked_div(self.min_part_work)
            .unwrap_or(u64::MAX)
            .max(1);
        let by_work = usize::try_from(by_work).unwrap_or(usize::MAX);
        self.threads.min(rows).min(by_work).max(1)
    }

    /// Runs `f(range, out, scratch)` for each of `parts` balanced ranges of `0..rows`, part 0
    /// on this thread with `first`, part `i` on a scoped thread with worker `i`'s scratch
    /// through `wrap`. `out` (`rows x row_bytes` bytes) is cut into the parts' rows. The first
    /// error in part order is the result.
    #[allow(clippy::too_many_arguments)]
    pub fn run<'x, S, W, F>(
        &'x mut self,
        parts: usize,
        rows: usize,
        row_bytes: usize,
        out: &'x mut [i8],
        first: S,
        wrap: W,
        f: F,
    ) -> Result<()>
    where
        S: Send + 'x,
        W: Fn(&'x mut [i16]) -> Result<S>,
        F: Fn(Range<usize>, &mut [i8], S) -> Result<()> + Sync,
    {
        let total = rows
            .checked_mul(row_bytes)
            .ok_or(Error::SizeOverflow("split output"))?;
        check_len("split output", total, out.len())?;
        let parts = parts.clamp(1, self.threads.max(1)).min(rows.max(1));
        let extra = (parts - 1)
            .checked_mul(self.per)
            .ok_or(Error::SizeOverflow("worker scratch"))?;
        if extra > self.scratch.len() {
            return Err(Error::BufferLength {
                what: "worker scratch i16s",
                expected: extra,
                actual: self.scratch.len(),
            });
        }
        let r0 = part(rows, parts, 0);
        let (out0, mut rest) = out.split_at_mut(r0.len() * row_bytes);
        let mut scratch = &mut self.scratch[..extra];
        let mut jobs = Vec::with_capacity(parts - 1);
        for i in 1..parts {
            let r = part(rows, parts, i);
            let (o, tail) = core::mem::take(&mut rest).split_at_mut(r.len() * row_bytes);
            rest = tail;
            let (s, stail) = core::mem::take(&mut scratch).split_at_mut(self.per);
            scratch = stail;
            jobs.push((r, o, wrap(s)?));
        }
        let f = &f;
        std::thread::scope(|sc| {
            let handles: Vec<_> = jobs
                .into_iter()
                .map(|(r, o, s)| sc.spawn(move || f(r, o, s)))
                .collect();
            let mut result = f(r0, out0, first);
            for h in handles {
                let r = h
                    .join()
                    .unwrap_or(Err(Error::InvalidParameter("worker thread panicked")));
                if result.is_ok() {
                    result = r;
                }
            }
            result
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parts_cover_the_rows_once_in_order_and_balanced() {
        for rows in 0..40 {
            for parts in 1..9 {
                let mut next = 0;
                for i in 0..parts {
                    let r = part(rows, parts, i);
                    assert_eq!(r.start, next, "rows {rows} parts {parts}");
                    assert!(r.len() == rows / parts || r.len() == rows / parts + 1);
                    next = r.end;
                }
                assert_eq!(next, rows);
            }
        }
    }

    #[test]
    fn parts_respect_workers_rows_and_work() {
        let mut s = [0i16; 0];
        let p = Par {
            threads: 4,
            per: 0,
            scratch: &mut s,
            min_part_work: 100,
        };
        assert_eq!(p.parts(10, 1_000_000), 4);
        assert_eq!(p.parts(3, 1_000_000), 3);
        assert_eq!(p.parts(10, 250), 2);
        assert_eq!(p.parts(10, 99), 1);
        assert_eq!(p.parts(0, 1_000_000), 1);
    }

    #[test]
    fn run_gives_each_part_its_rows_and_reports_the_first_error() {
        let mut s = vec![0i16; 3 * 5];
        let mut p = Par {
            threads: 4,
            per: 5,
            scratch: &mut s,
            min_part_work: 0,
        };
        let mut out = vec![0i8; 7 * 3];
        p.run(
            4,
            7,
            3,
            &mut out,
            0usize,
            |s| Ok(s.len()),
            |r, o, sl| {
                assert_eq!(o.len(), r.len() * 3);
                assert!(sl == 0 || sl == 5);
                for (k, row) in o.chunks_exact_mut(3).enumerate() {
                    row.fill((r.start + k) as i8);
                }
                Ok(())
            },
        )
        .unwrap();
        let want: Vec<i8> = (0..7).flat_map(|r| [r as i8; 3]).collect();
        assert_eq!(out, want);
        let e = p.run(
            3,
            7,
            3,
            &mut out,
            (),
            |_| Ok(()),
            |r, _, _| {
                if r.start > 0 {
                    Err(Error::InvalidParameter(if r.start < 4 {
                        "one"
                    } else {
                        "two"
                    }))
                } else {
                    Ok(())
                }
            },
        );
        assert_eq!(e, Err(Error::InvalidParameter("one")));
        // A wrong output length is an error, not a panic.
        assert!(p
            .run(2, 7, 3, &mut out[1..], (), |_| Ok(()), |_, _, _| Ok(()))
            .is_err());
    }
}
