//! Multi-threaded execution (feature `threads`, which implies `std`; never in a `no_std`
//! build): [`Workers`] lets [`Engine::run_frame_threaded`] split each heavy op over `threads`
//! workers, one `std::thread::scope` per op (the calling thread is worker 0).
//!
//! * **What is split**: convolutions (general, 1x1, depthwise; every x86 path), the transposed
//!   convolution, resample, add, LUT, softmax and concat, by output rows (global rows `n *
//!   out_h + oy`, so a range may span the cameras of a batch), pixels (softmax, concat) or,
//!   for the elementwise ops, contiguous element ranges. The other kinds (pools, upsample,
//!   argmax, BEV pool: 0.3 % of a `paper` frame on one thread) run whole on worker 0.
//! * **Chunks**: a split op is cut into up to [`CHUNKS_PER_WORKER`] chunks per worker, which
//!   the workers take from a shared queue, so a worker the OS deschedules mid-op holds up one
//!   chunk, not its half of the op.
//! * **Same bytes for any thread count**: each chunk writes its own disjoint rows of the
//!   output, and every kernel computes a row from the inputs alone (integer arithmetic, no
//!   shared accumulator; the band a scratch holds changes no byte), so which worker runs which
//!   chunk changes nothing (tests: `quadbev-core/tests/threads.rs`,
//!   `quadbev-host/tests/threads.rs`).
//! * **Small ops are not split**: an op is cut into at most `work / min_part_work` chunks
//!   ([`MIN_PART_WORK`] by default, in multiply-accumulate equivalents: about 0.5 ms of one
//!   core), so the small ops (every op of `tiny`) run as before.
//! * **Scratch**: worker 0 uses the engine's conv scratch; every other worker gets its own
//!   [`Model::scratch_i16`] `i16`s out of the slice given to [`Workers::new`]
//!   ([`Workers::scratch_i16`]: `(threads - 1) x Model::scratch_i16`). A convolution packs its
//!   weights once, into worker 0's scratch, and every worker reads that packing; a worker's
//!   own scratch holds its input band only (so it runs more rows per band).
//! * **Errors**: the error of the lowest failing chunk is returned (deterministic); a
//!   panicking worker is an error, not a panic of the caller.
//!
//! [`Engine::run_frame_threaded`]: super::Engine::run_frame_threaded
//! [`Model::scratch_i16`]: super::Model::scratch_i16

use core::ops::Range;

use super::graph::Model;
use crate::error::{check_len, Error, Result};

/// Default least work of one chunk of a split op, in multiply-accumulate equivalents (32 M:
/// about 0.5 ms of one AVX2 core). A scoped thread's start and join measured 0.2-0.3 ms on
/// the 2 shared cores this was tuned on (a standalone loop of `std::thread::scope` with one
/// spawn), and a split op waits for its last worker to be scheduled: with 4 M the `tiny`
/// frame (13 ops split) ran slower on 2 threads than on 1 there; with 32 M it splits no op of
/// `tiny` and 139 of the 186 of `paper`.
pub const MIN_PART_WORK: u64 = 32_000_000;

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

/// Chunks per worker an op is cut into at most: a worker that the OS deschedules in the
/// middle of an op holds up one small chunk, not half the op, while the others take the
/// remaining chunks (the host shares its cores with other work).
pub const CHUNKS_PER_WORKER: usize = 4;

/// One chunk of an op: its index, its rows, its output bytes.
type Chunk<'x> = (usize, Range<usize>, &'x mut [i8]);

impl Par<'_> {
    /// Chunks a job of `rows` independent rows and `work` units is cut into: at most
    /// [`CHUNKS_PER_WORKER`] per worker, the rows and `work / min_part_work`; at least 1 (1 =
    /// not split: the caller runs the whole op itself).
    pub fn parts(&self, rows: usize, work: u64) -> usize {
        if self.threads <= 1 {
            return 1;
        }
        let by_work = work
            .checked_div(self.min_part_work)
            .unwrap_or(u64::MAX)
            .max(1);
        let by_work = usize::try_from(by_work).unwrap_or(usize::MAX);
        self.threads
            .saturating_mul(CHUNKS_PER_WORKER)
            .min(rows)
            .min(by_work)
            .max(1)
    }

    /// Runs `f(range, out, scratch)` for each of `chunks` balanced ranges of `0..rows` (`out`,
    /// `rows x row_bytes` bytes, cut into the chunks' rows). Up to `threads` workers take the
    /// chunks in order from a shared queue, each with its own scratch: worker 0 (this thread)
    /// `first`, worker `i` a scoped thread with its scratch through `wrap`. Which worker runs
    /// which chunk does not change a byte (every chunk's output depends on its rows alone);
    /// the result is the error of the lowest failing chunk, so it is deterministic too.
    #[allow(clippy::too_many_arguments)]
    pub fn run<'x, S, W, F>(
        &'x mut self,
        chunks: usize,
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
        F: Fn(Range<usize>, &mut [i8], &mut S) -> Result<()> + Sync,
    {
        let total = rows
            .checked_mul(row_bytes)
            .ok_or(Error::SizeOverflow("split output"))?;
        check_len("split output", total, out.len())?;
        let chunks = chunks.clamp(1, rows.max(1));
        let workers = self.threads.clamp(1, chunks);
        let extra = (workers - 1)
            .checked_mul(self.per)
            .ok_or(Error::SizeOverflow("worker scratch"))?;
        if extra > self.scratch.len() {
            return Err(Error::BufferLength {
                what: "worker scratch i16s",
                expected: extra,
                actual: self.scratch.len(),
            });
        }
        let mut queue: Vec<Chunk<'x>> = Vec::with_capacity(chunks);
        let mut rest = out;
        for i in 0..chunks {
            let r = part(rows, chunks, i);
            let (o, tail) = core::mem::take(&mut rest).split_at_mut(r.len() * row_bytes);
            rest = tail;
            queue.push((i, r, o));
        }
        let queue = std::sync::Mutex::new(queue.into_iter());
        let mut scratch = &mut self.scratch[..extra];
        let mut own = Vec::with_capacity(workers - 1);
        for _ in 1..workers {
            let (s, tail) = core::mem::take(&mut scratch).split_at_mut(self.per);
            scratch = tail;
            own.push(wrap(s)?);
        }
        // Takes chunks until none is left; the results by chunk index.
        let work = |mut s: S| {
            let mut done = Vec::new();
            loop {
                let next = queue.lock().unwrap_or_else(|e| e.into_inner()).next();
                let Some((i, r, o)) = next else { break };
                done.push((i, f(r, o, &mut s)));
            }
            done
        };
        let work = &work;
        let mut results = std::thread::scope(|sc| {
            let handles: Vec<_> = own.into_iter().map(|s| sc.spawn(move || work(s))).collect();
            let mut all = work(first);
            for h in handles {
                match h.join() {
                    Ok(done) => all.extend(done),
                    Err(_) => all.push((0, Err(Error::InvalidParameter("worker thread panicked")))),
                }
            }
            all
        });
        results.sort_by_key(|(i, r)| (r.is_ok(), *i));
        results.into_iter().next().map_or(Ok(()), |(_, r)| r)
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
        assert_eq!(p.parts(100, 1_000_000), 4 * CHUNKS_PER_WORKER);
        assert_eq!(p.parts(3, 1_000_000), 3);
        assert_eq!(p.parts(100, 250), 2);
        assert_eq!(p.parts(100, 99), 1);
        assert_eq!(p.parts(0, 1_000_000), 1);
        let mut s = [0i16; 0];
        let one = Par {
            threads: 1,
            per: 0,
            scratch: &mut s,
            min_part_work: 0,
        };
        assert_eq!(one.parts(100, 1_000_000), 1);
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
                assert!(*sl == 0 || *sl == 5);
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
