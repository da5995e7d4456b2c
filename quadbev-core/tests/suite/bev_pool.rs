//! BEV pooling: the portable kernel and its AVX2 build against the reference on random valid
//! (and occasionally corrupted) tables; the int8 result against f64 pooling of the dequantized
//! inputs; and table validation against an independent oracle on random garbage.

use crate::harness::{self, check_bit_exact, table_candidates, Candidate, Impl};
use crate::strategies::{data, rounding, scale, zero_point};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
use quadbev_core::bev::pool::{self, BevPoolParams, PoolShape, PoolTablesRef, MAX_RUN};
use quadbev_core::fixed_point::{QuantizedMultiplier, Rounding};
use quadbev_core::kernels::portable;
use quadbev_core::kernels::table::Family;
use quadbev_core::Result;

/// Owned tables in the core's widths.
#[derive(Debug, Clone, Default)]
pub struct Tables {
    rd: Vec<u32>,
    rf: Vec<u16>,
    starts: Vec<u32>,
    lens: Vec<u16>,
    cells: Vec<u16>,
}

impl Tables {
    fn as_ref(&self) -> PoolTablesRef<'_> {
        PoolTablesRef {
            ranks_depth: &self.rd,
            ranks_feat: &self.rf,
            interval_starts: &self.starts,
            interval_lens: &self.lens,
            interval_cells: &self.cells,
        }
    }

    /// Valid tables from points `(pixel, bin, cell)`: stably sorted by cell, runs of equal
    /// cells as intervals.
    fn from_points(shape: &PoolShape, points: &[(usize, usize, usize)]) -> Self {
        let mut pts = points.to_vec();
        pts.sort_by_key(|p| p.2);
        let mut t = Tables::default();
        for (k, &(pix, bin, cell)) in pts.iter().enumerate() {
            t.rd.push((pix * shape.depth_bins + bin) as u32);
            t.rf.push(pix as u16);
            if t.cells.last() == Some(&(cell as u16)) {
                *t.lens.last_mut().unwrap() += 1;
            } else {
                t.starts.push(k as u32);
                t.lens.push(1);
                t.cells.push(cell as u16);
            }
        }
        t
    }
}

#[derive(Debug, Clone)]
pub struct BevCase {
    shape: PoolShape,
    channels: usize,
    tables: Tables,
    depth: Vec<i8>,
    feat: Vec<i8>,
    params: BevPoolParams,
    /// (s_p, s_f, s_out), for the float comparison.
    scales: (f64, f64, f64),
}

fn shape() -> impl Strategy<Value = PoolShape> {
    (
        1usize..=3,
        1usize..=6,
        1usize..=3,
        1usize..=4,
        1usize..=6,
        1usize..=6,
    )
        .prop_map(|(cameras, depth_bins, feat_h, feat_w, nx, ny)| PoolShape {
            cameras,
            depth_bins,
            feat_h,
            feat_w,
            nx,
            ny,
        })
}

/// Random points (pixel, bin, cell) of a shape; few cells make long runs.
fn points(s: PoolShape) -> impl Strategy<Value = Vec<(usize, usize, usize)>> {
    let pixels = s.cameras * s.feat_h * s.feat_w;
    let cells = s.nx * s.ny;
    proptest::collection::vec((0..pixels, 0..s.depth_bins, 0..cells), 0..120)
}

fn params() -> impl Strategy<Value = (BevPoolParams, (f64, f64, f64))> {
    (
        prop_oneof![3 => Just((1.0 / 256.0, -128)), 1 => (scale(), zero_point())],
        (scale(), zero_point()),
        (scale(), zero_point()),
        rounding(),
    )
        .prop_map(|(d, f, o, rounding)| {
            let p = BevPoolParams {
                depth_zero_point: d.1,
                feat_zero_point: f.1,
                // s_p s_f / s_out is in [2^-30, 2^12]: always representable.
                multiplier: QuantizedMultiplier::from_real(d.0 * f.0 / o.0).unwrap(),
                output_zero_point: o.1,
                rounding,
            };
            (p, (d.0, f.0, o.0))
        })
}

/// A case: random shape, channels (mostly small, sometimes past one channel block), tables,
/// data and quantization; with probability `corrupt` one table entry is bumped out of range.
fn case(corrupt: f64) -> impl Strategy<Value = BevCase> {
    (
        shape(),
        prop_oneof![6 => 1usize..=40, 1 => 120usize..=300],
        params(),
        prop::bool::weighted(corrupt),
    )
        .prop_flat_map(|(shape, channels, (params, scales), corrupt)| {
            let pixels = shape.cameras * shape.feat_h * shape.feat_w;
            (
                points(shape),
                data(pixels * shape.depth_bins),
                data(pixels * channels),
                any::<prop::sample::Index>(),
            )
                .prop_map(move |(pts, depth, feat, which)| {
                    let mut tables = Tables::from_points(&shape, &pts);
                    if corrupt && !tables.rd.is_empty() {
                        let k = which.index(tables.rd.len());
                        tables.rd[k] = (pixels * shape.depth_bins) as u32;
                    }
                    BevCase {
                        shape,
                        channels,
                        tables,
                        depth,
                        feat,
                        params,
                        scales,
                    }
                })
        })
}

fn out_len(c: &BevCase) -> usize {
    c.shape.nx * c.shape.ny * c.channels
}

type Kernel =
    fn(&pool::ValidPoolTables<'_>, &[i8], &[i8], usize, &BevPoolParams, &mut [i8]) -> Result<()>;

fn run_kernel(f: Kernel, c: &BevCase, o: &mut [i8]) -> Result<()> {
    let t = c.tables.as_ref().validate(c.shape)?;
    f(&t, &c.depth, &c.feat, c.channels, &c.params, o)
}

const REFERENCE: Impl<BevCase, i8> = ("reference", |c, o| run_kernel(pool::bev_pool, c, o));
/// Every implementation of the kernel table (portable, AVX2 on x86-64).
fn candidates() -> Vec<Candidate<BevCase, i8>> {
    table_candidates("bev_pool", Family::BevPool, |t, c: &BevCase, o| {
        let v = c.tables.as_ref().validate(c.shape)?;
        t.bev_pool(&v, &c.depth, &c.feat, c.channels, &c.params, o)
    })
}

fn run(cases: u32) {
    check_bit_exact(
        "bev_pool",
        case(0.03),
        cases,
        out_len,
        0x55,
        REFERENCE,
        &candidates(),
    );
}

#[test]
fn bev_pool_bit_exact() {
    run(harness::cases(harness::DEFAULT_CASES));
}

#[test]
#[ignore]
fn bev_pool_bit_exact_long() {
    run(harness::cases(harness::LONG_CASES));
}

/// The int8 pooling against f64 pooling of the dequantized inputs, quantized to the output grid
/// (half away from zero, clamped): at most 1 LSB everywhere. The accumulator is exact, so the
/// only differences come from the requantization: with single rounding (the nearest) almost
/// never; with gemmlowp's double rounding when the value lies within `2^-(right_shift + 1)` of a
/// tie (the high multiply rounds to an integer first, the divide by `2^right_shift` rounds
/// again). Measured in the default run: double rounding 447 of 410,771 outputs (0.11 %) off by
/// one, single rounding 0 of 134,964.
#[test]
fn bev_pool_within_one_lsb_of_float() {
    let config = Config {
        cases: harness::cases(harness::DEFAULT_CASES),
        failure_persistence: None,
        ..Config::default()
    };
    let mut runner =
        TestRunner::new_with_rng(config, TestRng::deterministic_rng(RngAlgorithm::ChaCha));
    // [double, single] rounding: (outputs, off by one).
    let counts = std::cell::Cell::new([(0usize, 0usize); 2]);
    runner
        .run(&case(0.0), |c| {
            let t = c.tables.as_ref().validate(c.shape).unwrap();
            let mut y = vec![0i8; out_len(&c)];
            pool::bev_pool(&t, &c.depth, &c.feat, c.channels, &c.params, &mut y).unwrap();
            let p = &c.params;
            let (sp, sf, so) = c.scales;
            let ch = c.channels;
            // The float pool of the dequantized inputs, cell by cell; uncovered cells are 0.
            let mut f = vec![0f64; y.len()];
            for j in 0..c.tables.starts.len() {
                let s = c.tables.starts[j] as usize;
                let cell = c.tables.cells[j] as usize;
                for k in s..s + c.tables.lens[j] as usize {
                    let pd =
                        sp * (c.depth[c.tables.rd[k] as usize] as i32 - p.depth_zero_point) as f64;
                    let base = c.tables.rf[k] as usize * ch;
                    for ci in 0..ch {
                        let fv = sf * (c.feat[base + ci] as i32 - p.feat_zero_point) as f64;
                        f[cell * ch + ci] += pd * fv;
                    }
                }
            }
            for (i, (&q, &fv)) in y.iter().zip(&f).enumerate() {
                let want =
                    ((fv / so).round() + p.output_zero_point as f64).clamp(-128.0, 127.0) as i32;
                let err = (q as i32 - want).abs();
                let mut n = counts.get();
                let m = &mut n[usize::from(p.rounding == Rounding::Single)];
                m.0 += 1;
                m.1 += usize::from(err != 0);
                counts.set(n);
                prop_assert!(err <= 1, "element {i}: {q} vs float {want}\n{c:?}");
            }
            Ok(())
        })
        .unwrap();
    let [(dn, doff), (sn, soff)] = counts.get();
    eprintln!(
        "bev_pool vs f64: off by one LSB: double rounding {doff} of {dn}, single {soff} of {sn}"
    );
    assert!(dn > 0 && sn > 0);
    assert!(
        doff * 200 <= dn,
        "double rounding: more than 0.5 % off by one"
    );
    assert!(
        soff * 10_000 <= sn,
        "single rounding: more than 0.01 % off by one"
    );
}

/// Independent validity rule: every point covered by exactly one interval, intervals in
/// ascending start order, lengths `1 ..= MAX_RUN`, cells strictly increasing and in range,
/// ranks in range and consistent; computed with wide integers and a coverage count.
fn oracle(s: &PoolShape, t: &Tables) -> bool {
    let dims = [s.cameras, s.depth_bins, s.feat_h, s.feat_w, s.nx, s.ny];
    if dims.contains(&0) {
        return false;
    }
    let pixels = s.cameras as u128 * s.feat_h as u128 * s.feat_w as u128;
    let depth_len = pixels * s.depth_bins as u128;
    let cells = s.nx as u128 * s.ny as u128;
    if depth_len > usize::MAX as u128 || cells > usize::MAX as u128 {
        return false;
    }
    let kept = t.rd.len();
    if t.rf.len() != kept || t.lens.len() != t.starts.len() || t.cells.len() != t.starts.len() {
        return false;
    }
    for (&rd, &rf) in t.rd.iter().zip(&t.rf) {
        if rd as u128 >= depth_len
            || rf as u128 >= pixels
            || rd as u128 / s.depth_bins as u128 != rf as u128
        {
            return false;
        }
    }
    let mut covered = vec![0u32; kept];
    for j in 0..t.starts.len() {
        let (st, len, cell) = (t.starts[j] as u64, t.lens[j] as u64, t.cells[j]);
        if len == 0 || len > MAX_RUN as u64 || cell as u128 >= cells {
            return false;
        }
        if j > 0 && (t.cells[j - 1] >= cell || t.starts[j - 1] as u64 >= st) {
            return false;
        }
        for k in st..st + len {
            match covered.get_mut(k as usize) {
                Some(c) => *c += 1,
                None => return false,
            }
        }
    }
    covered.iter().all(|&c| c == 1)
}

/// Garbage: arbitrary (small-valued, so sometimes valid) arrays for an arbitrary shape, or a
/// valid table with one mutation.
fn garbage() -> impl Strategy<Value = (PoolShape, Tables)> {
    let small_shape = (
        0usize..=3,
        0usize..=4,
        0usize..=3,
        0usize..=3,
        0usize..=4,
        0usize..=4,
    )
        .prop_map(|(cameras, depth_bins, feat_h, feat_w, nx, ny)| PoolShape {
            cameras,
            depth_bins,
            feat_h,
            feat_w,
            nx,
            ny,
        });
    let v = |hi: u32, n: usize| proptest::collection::vec(0..hi, 0..n);
    let raw = (
        small_shape,
        v(40, 12),
        v(12, 12),
        v(14, 8),
        v(6, 8).prop_map(|v| v.into_iter().map(|x| x as u16).collect::<Vec<_>>()),
        v(20, 8),
    )
        .prop_map(|(s, rd, rf, starts, lens, cells)| {
            let t = Tables {
                rd,
                rf: rf.into_iter().map(|x| x as u16).collect(),
                starts,
                lens,
                cells: cells.into_iter().map(|x| x as u16).collect(),
            };
            (s, t)
        });
    let mutated = (
        shape().prop_flat_map(|s| (Just(s), points(s))),
        0usize..12,
        any::<prop::sample::Index>(),
        any::<u32>(),
    )
        .prop_map(|((s, pts), kind, at, value)| {
            let mut t = Tables::from_points(&s, &pts);
            let n_int = t.starts.len();
            if n_int > 0 {
                let j = at.index(n_int);
                let k = at.index(t.rd.len());
                match kind {
                    0 => t.rd[k] = value % 200,
                    1 => t.rf[k] = (value % 100) as u16,
                    2 => t.starts[j] = value % 200,
                    3 => t.lens[j] = (value % 200) as u16,
                    4 => t.cells[j] = (value % 60) as u16,
                    5 => {
                        t.cells.swap(0, j);
                    }
                    6 => {
                        t.starts.remove(j);
                        t.lens.remove(j);
                        t.cells.remove(j);
                    }
                    _ => {}
                }
            }
            (s, t)
        });
    prop_oneof![raw, mutated]
}

#[test]
fn validation_matches_oracle_on_garbage() {
    let cases = harness::cases(4 * harness::DEFAULT_CASES);
    let config = Config {
        cases,
        failure_persistence: None,
        ..Config::default()
    };
    let mut runner =
        TestRunner::new_with_rng(config, TestRng::deterministic_rng(RngAlgorithm::ChaCha));
    let (valid, invalid) = (std::cell::Cell::new(0), std::cell::Cell::new(0));
    runner
        .run(&garbage(), |(s, t)| {
            let got = t.as_ref().validate(s);
            let want = oracle(&s, &t);
            prop_assert_eq!(got.is_ok(), want, "{:?} {:?}: {:?}", s, t, got);
            if let Ok(v) = got {
                valid.set(valid.get() + 1);
                // A validated table runs without fault on matching buffers.
                let p =
                    BevPoolParams::from_scales((1.0 / 256.0, -128), (0.1, 3), (0.05, -2)).unwrap();
                let px = s.cameras * s.feat_h * s.feat_w;
                let depth = vec![100i8; px * s.depth_bins];
                let feat = vec![-7i8; px * 3];
                let mut out = vec![0i8; s.nx * s.ny * 3];
                pool::bev_pool(&v, &depth, &feat, 3, &p, &mut out).unwrap();
                portable::bev_pool::bev_pool(&v, &depth, &feat, 3, &p, &mut out).unwrap();
            } else {
                invalid.set(invalid.get() + 1);
            }
            Ok(())
        })
        .unwrap();
    // Both outcomes were exercised often.
    assert!(
        valid.get() * 10 >= cases && invalid.get() * 10 >= cases,
        "{valid:?} {invalid:?}"
    );
}

/// The camera-streamed pooling: a case's points split by camera (each camera's tables with
/// `cameras = 1`, pixels re-indexed), accumulated camera after camera into one `i32`
/// accumulator by the reference `bev_pool_accumulate` and by every accumulating kernel of the
/// table, then requantized once, equals the whole pooling over the batched tables bit for
/// bit; the accumulators of every kernel equal the reference's after every camera.
#[test]
fn per_camera_accumulation_equals_the_whole_pool() {
    let mut runner = TestRunner::new_with_rng(
        Config::with_cases(harness::cases(300)),
        TestRng::from_seed(RngAlgorithm::ChaCha, &[0x15; 32]),
    );
    let kernels = table_candidates("bev_pool_accumulate", Family::BevPool, |t, c: &Acc, o| {
        let v = c.tables.as_ref().validate(c.shape)?;
        t.bev_pool_accumulate(&v, &c.depth, &c.feat, c.channels, c.zps, o)
    });
    let strategy = (shape(), 1usize..=40, params()).prop_flat_map(|(shape, channels, p)| {
        let pixels = shape.cameras * shape.feat_h * shape.feat_w;
        (
            points(shape),
            data(pixels * shape.depth_bins),
            data(pixels * channels),
        )
            .prop_map(move |(pts, depth, feat)| (shape, channels, p.0, pts, depth, feat))
    });
    runner
        .run(&strategy, |(shape, channels, params, pts, depth, feat)| {
            let whole = Tables::from_points(&shape, &pts);
            let t = whole.as_ref().validate(shape).unwrap();
            let mut want = vec![0x55i8; shape.nx * shape.ny * channels];
            pool::bev_pool(&t, &depth, &feat, channels, &params, &mut want).unwrap();
            let one = PoolShape {
                cameras: 1,
                ..shape
            };
            let hw = shape.feat_h * shape.feat_w;
            let mut acc = vec![0i32; want.len()];
            let mut accs: Vec<Vec<i32>> = vec![vec![0; want.len()]; kernels.len()];
            for cam in 0..shape.cameras {
                let mine: Vec<(usize, usize, usize)> = pts
                    .iter()
                    .filter(|p| p.0 / hw == cam)
                    .map(|&(pix, bin, cell)| (pix - cam * hw, bin, cell))
                    .collect();
                let c = Acc {
                    shape: one,
                    channels,
                    tables: Tables::from_points(&one, &mine),
                    depth: depth[cam * hw * shape.depth_bins..(cam + 1) * hw * shape.depth_bins]
                        .to_vec(),
                    feat: feat[cam * hw * channels..(cam + 1) * hw * channels].to_vec(),
                    zps: (params.depth_zero_point, params.feat_zero_point),
                };
                let v = c.tables.as_ref().validate(one).unwrap();
                pool::bev_pool_accumulate(&v, &c.depth, &c.feat, channels, c.zps, &mut acc)
                    .unwrap();
                for (k, a) in kernels.iter().zip(&mut accs) {
                    (k.run)(&c, a).unwrap();
                    prop_assert_eq!(&*a, &acc, "{} after camera {}", k.name, cam);
                }
            }
            let mut got = vec![0x33i8; want.len()];
            pool::requantize_accumulator(
                &acc,
                params.multiplier,
                params.rounding,
                params.output_zero_point,
                &mut got,
            )
            .unwrap();
            prop_assert_eq!(got, want);
            Ok(())
        })
        .unwrap();
}

/// One camera's accumulation case.
#[derive(Debug, Clone)]
struct Acc {
    shape: PoolShape,
    channels: usize,
    tables: Tables,
    depth: Vec<i8>,
    feat: Vec<i8>,
    zps: (i32, i32),
}
