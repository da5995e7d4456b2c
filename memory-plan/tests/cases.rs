//! Hand-built problems with known answers.

mod common;

use common::{run, BIG};
use memory_plan::{
    lower_bound, plan, scratch_len, verify, Error, InPlaceRule, Options, Placement, Pool, Problem,
    Strategy, Tensor,
};

fn problem<'a>(tensors: &'a [Tensor], pools: &'a [Pool]) -> Problem<'a> {
    Problem { tensors, pools }
}

/// Greedy by size is not optimal here, and the planner finds the optimum.
///
/// Tensors (size, live steps): A (1, 0..=2), B (3, 3..=3), C (2, 2..=3), D (4, 1..=1).
/// Live bytes per step: 0: A = 1; 1: A + D = 5; 2: A + C = 3; 3: B + C = 5. Lower bound 5.
///
/// Greedy by size places D, B, C, A (sizes 4 > 3 > 2 > 1, so the order does not depend on any
/// tie rule), each in the only gap that holds it:
/// * D at 0 (nothing placed);
/// * B at 0 (B does not meet D in time);
/// * C meets B (at step 3) only; no gap below B, so C goes on top: 3..5;
/// * A meets D (step 1) and C (step 2); D covers 0..4 and C 3..5, so no gap holds A: 5..6.
///
/// Arena 6. The plan D 0..4, A 4..5, C 0..2, B 2..5 is valid (D and A are disjoint; A meets
/// only D and C, and lies above both; C and B are disjoint; B meets only C) and uses 5 bytes,
/// the lower bound, so it is optimal: greedy by size is 20 % above the optimum.
#[test]
fn greedy_by_size_is_not_optimal_here() {
    let ts = [
        Tensor::new(1, 1, 0, 2),
        Tensor::new(3, 1, 3, 3),
        Tensor::new(2, 1, 2, 3),
        Tensor::new(4, 1, 1, 1),
    ];
    let (base, base_report) = run(&ts, &BIG, &Options::baseline()).unwrap();
    let offsets: Vec<usize> = base.iter().map(|p| p.offset).collect();
    assert_eq!(offsets, [5, 0, 3, 0]);
    assert_eq!(base_report.arena_bytes, 6);
    assert_eq!(base_report.strategy, Strategy::GreedyBySize);

    let (out, report) = run(&ts, &BIG, &Options::default()).unwrap();
    verify(&problem(&ts, &BIG), &out).unwrap();
    assert_eq!(report.lower_bound, 5);
    assert_eq!(report.arena_bytes, 5);
    assert_eq!(report.greedy_bytes, 6);
    assert_ne!(report.strategy, Strategy::GreedyBySize);
    assert!(report.optimal);
    assert_eq!(report.naive_bytes, 10);
    assert!((report.ratio() - 1.0).abs() < 1e-6);
}

/// An elementwise chain t0 -> t1 -> t2 of 100-byte tensors, each op allowed to write over its
/// input: one buffer suffices (100 bytes), without in-place it takes two (200).
#[test]
fn in_place_chain_uses_one_buffer() {
    let ts = [
        Tensor::new(100, 4, 0, 1),
        Tensor::new(100, 4, 1, 2).overwriting(0),
        Tensor::new(100, 4, 2, 3).overwriting(1),
    ];
    let p = problem(&ts, &BIG);
    assert_eq!(lower_bound(&p).unwrap(), 100);
    let (out, report) = run(&ts, &BIG, &Options::default()).unwrap();
    verify(&p, &out).unwrap();
    assert_eq!(report.arena_bytes, 100);
    assert_eq!(report.greedy_bytes, 200);
    assert_eq!(report.pools()[0].in_place_merged, 2);
    assert!(out.iter().all(|o| o.offset == 0));

    let no_in_place = Options {
        in_place: false,
        ..Options::default()
    };
    let (_, report) = run(&ts, &BIG, &no_in_place).unwrap();
    assert_eq!(report.arena_bytes, 200);
}

/// The persistent history never shares; two transients that never meet share one buffer.
#[test]
fn persistent_tensors_never_share() {
    let ts = [
        Tensor::persistent(50, 1),
        Tensor::new(30, 1, 0, 0),
        Tensor::new(30, 1, 1, 1),
        Tensor::persistent(8, 1),
    ];
    let (out, report) = run(&ts, &BIG, &Options::default()).unwrap();
    verify(&problem(&ts, &BIG), &out).unwrap();
    assert_eq!(report.lower_bound, 88);
    assert_eq!(report.arena_bytes, 88);
    assert_eq!(out[1].offset, out[2].offset);
    // Moving a transient onto the history is caught.
    let mut bad = out.clone();
    bad[1].offset = out[0].offset;
    assert!(matches!(
        verify(&problem(&ts, &BIG), &bad),
        Err(Error::Overlap { .. })
    ));
}

/// Two 1-byte tensors aligned to 16 and live together: offsets 0 and 16, arena 17, and the
/// bound says 17 too (2 * round_up(1, 16) - 15).
#[test]
fn alignment_counts_in_plan_and_bound() {
    let ts = [Tensor::new(1, 16, 0, 0), Tensor::new(1, 16, 0, 0)];
    let (out, report) = run(&ts, &BIG, &Options::default()).unwrap();
    assert_eq!(report.lower_bound, 17);
    assert_eq!(report.arena_bytes, 17);
    let mut offs = [out[0].offset, out[1].offset];
    offs.sort();
    assert_eq!(offs, [0, 16]);
}

/// The fast pool takes the tensors with the highest weight per byte; a tensor that prefers the
/// slow pool stays there.
#[test]
fn fast_pool_filled_by_benefit_per_byte() {
    let pools = [Pool { capacity: 110 }, Pool { capacity: 1000 }];
    let ts = [
        Tensor::new(60, 1, 0, 0).with_weight(600),  // 10 per byte
        Tensor::new(50, 1, 0, 0).with_weight(1000), // 20 per byte
        Tensor::new(50, 1, 0, 0).with_weight(750),  // 15 per byte
        Tensor::new(10, 1, 0, 0).with_weight(1_000_000).in_pool(1),
    ];
    let (out, report) = run(&ts, &pools, &Options::default()).unwrap();
    verify(&problem(&ts, &pools), &out).unwrap();
    let pool_of: Vec<usize> = out.iter().map(|o| o.pool).collect();
    // 20/byte and 15/byte fill 100 of 110 bytes; the 60-byte tensor no longer fits.
    assert_eq!(pool_of, [1, 0, 0, 1]);
    assert_eq!(report.pools()[0].arena_bytes, 100);
    assert_eq!(report.pools()[1].arena_bytes, 70);
    assert_eq!(report.arena_bytes, 170);
}

/// 224 bytes live at step 0 against 64 + 128 bytes of pools: whatever the assignment, at least
/// 32 bytes are missing. The planner puts the 64-byte tensor with the best weight per byte in
/// the fast pool; the other two (64 and 96 bytes) cannot join it and go to the slow pool, which
/// then needs 160 of its 128 bytes: 32 missing, in pool 1.
#[test]
fn multi_pool_overflow_reports_missing_bytes() {
    let pools = [Pool { capacity: 64 }, Pool { capacity: 128 }];
    let ts = [
        Tensor::new(64, 8, 0, 0).with_weight(100),
        Tensor::new(64, 8, 0, 0).with_weight(10),
        Tensor::new(96, 8, 0, 0).with_weight(10),
    ];
    let err = run(&ts, &pools, &Options::default()).unwrap_err();
    assert_eq!(
        err,
        Error::DoesNotFit {
            pool: 1,
            needed: 160,
            capacity: 128,
            missing: 32
        }
    );
    // With 32 more bytes in the slow pool it fits exactly.
    let pools = [Pool { capacity: 64 }, Pool { capacity: 160 }];
    let (out, report) = run(&ts, &pools, &Options::default()).unwrap();
    verify(&problem(&ts, &pools), &out).unwrap();
    assert_eq!(report.arena_bytes, 224);
}

/// A ResNet-like block: x -> conv a -> conv b, add(b, x) in place over b. Sizes 64 each.
/// Steps: 0 writes x, 1 writes a (reads x), 2 writes b (reads a), 3 writes y = b + x over b.
/// Live: 1: x, a = 128; 2: x, a, b = 192; 3: x, b, y with y over b = 128. Bound 192.
#[test]
fn residual_block_meets_bound() {
    let ts = [
        Tensor::new(64, 16, 0, 3),
        Tensor::new(64, 16, 1, 2),
        Tensor::new(64, 16, 2, 3),
        Tensor::new(64, 16, 3, 4).overwriting(2),
    ];
    let (out, report) = run(&ts, &BIG, &Options::default()).unwrap();
    verify(&problem(&ts, &BIG), &out).unwrap();
    assert_eq!(report.lower_bound, 192);
    assert_eq!(report.arena_bytes, 192);
}

#[test]
fn malformed_problems_are_errors() {
    let ok = Tensor::new(8, 4, 0, 1);
    let check = |ts: &[Tensor], pools: &[Pool], want: Error| {
        assert_eq!(problem(ts, pools).validate(), Err(want));
        assert_eq!(run(ts, pools, &Options::default()).unwrap_err(), want);
        let out = vec![Placement::default(); ts.len()];
        assert_eq!(verify(&problem(ts, pools), &out), Err(want));
    };
    check(&[ok], &[], Error::NoPools);
    check(
        &[ok],
        &[Pool { capacity: 1 }; 9],
        Error::TooManyPools { pools: 9 },
    );
    check(
        &[ok, Tensor::new(8, 3, 0, 1)],
        &BIG,
        Error::BadAlignment { tensor: 1 },
    );
    check(
        &[Tensor::new(8, 0, 0, 1)],
        &BIG,
        Error::BadAlignment { tensor: 0 },
    );
    check(
        &[Tensor::new(8, 1, 2, 1)],
        &BIG,
        Error::BadLifetime { tensor: 0 },
    );
    check(&[ok.in_pool(1)], &BIG, Error::BadPool { tensor: 0 });
    let rule = |tensor, rule| Error::BadInPlace { tensor, rule };
    check(
        &[ok.overwriting(0)],
        &BIG,
        rule(0, InPlaceRule::NoSuchInput),
    );
    check(
        &[ok.overwriting(7)],
        &BIG,
        rule(0, InPlaceRule::NoSuchInput),
    );
    check(
        &[ok, Tensor::new(4, 4, 1, 2).overwriting(0)],
        &BIG,
        rule(1, InPlaceRule::SizeDiffers),
    );
    check(
        &[ok, Tensor::new(8, 4, 0, 2).overwriting(0)],
        &BIG,
        rule(1, InPlaceRule::NotLastUse),
    );
    check(
        &[
            Tensor::persistent(8, 4),
            Tensor::new(8, 4, 0, 2).overwriting(0),
        ],
        &BIG,
        rule(1, InPlaceRule::Persistent),
    );
    check(
        &[
            ok,
            Tensor::new(8, 4, 1, 2).overwriting(0),
            Tensor::new(8, 4, 1, 2).overwriting(0),
        ],
        &BIG,
        rule(2, InPlaceRule::InputClaimedTwice),
    );
    check(
        &[
            ok,
            Tensor::new(8, 4, 1, 1).overwriting(0),
            Tensor::new(8, 4, 1, 2).overwriting(1),
        ],
        &BIG,
        rule(2, InPlaceRule::ChainAtOneStep),
    );
    // Sizes whose sum overflows are an error value, not a wrap.
    let huge = [Tensor::new(usize::MAX, 1, 0, 0), Tensor::new(1, 1, 0, 0)];
    assert_eq!(
        run(&huge, &BIG, &Options::default()).unwrap_err(),
        Error::Overflow
    );
    assert_eq!(lower_bound(&problem(&huge, &BIG)), Err(Error::Overflow));
}

#[test]
fn caller_storage_is_checked() {
    let ts = [Tensor::new(8, 4, 0, 1), Tensor::new(8, 4, 1, 2)];
    let p = problem(&ts, &BIG);
    let mut out = [Placement::default(); 2];
    let mut scratch = vec![0usize; scratch_len(2) - 1];
    assert_eq!(
        plan(&p, &Options::default(), &mut out, &mut scratch),
        Err(Error::ScratchTooSmall {
            needed: scratch_len(2),
            actual: scratch_len(2) - 1
        })
    );
    let mut scratch = vec![0usize; scratch_len(2)];
    assert_eq!(
        plan(&p, &Options::default(), &mut out[..1], &mut scratch),
        Err(Error::PlacementLength {
            expected: 2,
            actual: 1
        })
    );
    // Empty problems are fine: zero bytes.
    let empty = problem(&[], &BIG);
    let report = plan(&empty, &Options::default(), &mut [], &mut []).unwrap();
    assert_eq!((report.arena_bytes, report.lower_bound), (0, 0));
}

/// A ResNet-50-like chain (bottleneck stages of 3, 4, 6, 3 blocks; 1x1 reduce to a quarter,
/// 3x3, 1x1 expand, add written over the expansion, ReLU in place; the first block of stages
/// 2-4 halves the bytes and projects the skip), with its plan sizes pinned so that a
/// regression shows.
///
/// With `S = 56 * 56 * 256` bytes at stage 1, the live bytes of a plain block peak at the
/// expansion step: skip `S` + 3x3 output `S/4` + expansion `S` = `2.25 S`; at the add step the
/// skip, the expansion and the sum are live, `3 S`, but the sum overwrites the expansion, so
/// `2 S`. A downsampling block (input `S`, output `O = S/2`) peaks at the projection step:
/// `S + O + O = 2 S`. So the lower bound is `2.25 S = 1_806_336` bytes, and the planner meets
/// it; the greedy baseline, which does not write in place, needs `3 S = 2_408_448`.
#[test]
fn resnet50_like_chain_is_pinned() {
    let s = 56 * 56 * 256;
    let mut ts: Vec<Tensor> = Vec::new();
    // tensor k is written at step k; `read(i, k)` extends tensor i to step k.
    let push = |ts: &mut Vec<Tensor>, size: usize| {
        let k = ts.len() as u32;
        ts.push(Tensor::new(size, 16, k, k));
        ts.len() - 1
    };
    let read = |ts: &mut Vec<Tensor>, i: usize| {
        let k = ts.len() as u32 - 1;
        ts[i].last = ts[i].last.max(k);
    };
    let mut x = push(&mut ts, s);
    let mut size = s;
    for (stage, blocks) in [3, 4, 6, 3].into_iter().enumerate() {
        for b in 0..blocks {
            let out = if stage > 0 && b == 0 { size / 2 } else { size };
            let a = push(&mut ts, out / 4);
            read(&mut ts, x);
            let m = push(&mut ts, out / 4);
            read(&mut ts, a);
            let c = push(&mut ts, out);
            read(&mut ts, m);
            let skip = if out != size {
                let p = push(&mut ts, out);
                read(&mut ts, x);
                p
            } else {
                x
            };
            let y = push(&mut ts, out);
            read(&mut ts, c);
            read(&mut ts, skip);
            ts[y] = ts[y].overwriting(c);
            let r = push(&mut ts, out);
            read(&mut ts, y);
            ts[r] = ts[r].overwriting(y);
            x = r;
            size = out;
        }
    }
    // The network output is read after the last step.
    let end = ts.len() as u32;
    ts[x].last = end;
    let (out, report) = run(&ts, &BIG, &Options::default()).unwrap();
    verify(&problem(&ts, &BIG), &out).unwrap();
    assert_eq!(ts.len(), 1 + 16 * 5 + 3);
    assert_eq!(report.lower_bound, 1_806_336);
    assert_eq!(report.arena_bytes, 1_806_336);
    assert_eq!(report.greedy_bytes, 2_408_448);
    assert!(report.optimal);
}

/// Zero-size tensors among weighted ones in a two-pool problem: the fast-pool order (benefit
/// per byte) once compared `w / 0` by cross-multiplication, which is no total order, and the
/// sort panicked (a fuzz finding: `fuzz/regressions/memory_plan/`). Now they go first, and the
/// plan is valid with every zero-size tensor in the fast pool.
#[test]
fn zero_size_tensors_among_weighted_ones_plan_in_two_pools() {
    let mut tensors = Vec::new();
    for i in 0..40u32 {
        let size = if i % 3 == 0 { 0 } else { 16 * (i as usize % 5) };
        let mut t = Tensor::new(size, 4, i % 7, i % 7 + 2);
        t.weight = [0, 5, 0, 9, 1][i as usize % 5];
        tensors.push(t);
    }
    let pools = [Pool { capacity: 64 }, Pool { capacity: 1 << 20 }];
    let p = problem(&tensors, &pools);
    let mut out = vec![Placement::default(); tensors.len()];
    let mut scratch = vec![0; scratch_len(tensors.len())];
    plan(&p, &Options::default(), &mut out, &mut scratch).unwrap();
    verify(&p, &out).unwrap();
    for (t, o) in tensors.iter().zip(&out) {
        if t.size == 0 {
            assert_eq!(o.pool, 0, "a zero-size tensor left the fast pool");
        }
    }
}
