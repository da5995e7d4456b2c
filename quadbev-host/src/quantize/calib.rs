//! Activation-range calibration: observe every tensor of the float network over many frames,
//! then choose one real range per tensor, from which [`quant_for_range`] makes the int8
//! asymmetric quantization (DESIGN section 3).
//!
//! # The histogram
//!
//! A [`RangeObserver`] keeps the exact minimum and maximum, the number of exact zeros and a
//! histogram of [`HIST_BINS`] bins. The bins lie on a grid anchored at 0 whose width is a power
//! of two, `w = 2^e`: bin `k` holds `[k w, (k + 1) w)` and the observer stores a window of
//! [`HIST_BINS`] consecutive `k`. `e` is always the smallest exponent (not below
//! [`MIN_BIN_EXP`]) for which the window covers `[min, max]` and every `|k| < 2^52`. When the
//! observed range grows the width doubles as often as needed; bin `k` then becomes bin
//! `k >> d`, which merges whole bins, so no count moves to a wrong bin and none is lost.
//! Consequences:
//!
//! - the histogram after any sequence of `observe` calls equals the histogram of all the values
//!   binned at once (order and batching do not matter: calibration is deterministic);
//! - at least `HIST_BINS / 2 - 1` bins span `[min, max]` (otherwise a halved width would fit);
//! - 0 is always a bin edge, so a ReLU output's bins never straddle 0;
//! - memory is `HIST_BINS` counters per tensor whatever the number of frames.
//!
//! Non-finite values (NaN, +-inf) are not binned; they are counted ([`RangeObserver::non_finite`])
//! so that a caller can refuse to calibrate on them.

use crate::quantize::lut::Quant;
use std::collections::BTreeMap;
use std::fmt;
use std::str::FromStr;

/// Bins of an observer's histogram.
pub const HIST_BINS: usize = 2048;

/// Smallest bin-width exponent (`2^-149` is the smallest positive f32).
pub const MIN_BIN_EXP: i32 = -149;

/// Default percentile of [`CalibMethod::Percentile`] when `"percentile"` has no value.
pub const DEFAULT_PERCENTILE: f64 = 99.99;

/// Smallest scale [`quant_for_range`] returns (f32's machine epsilon, as PyTorch's observers
/// use), so that a constant tensor still gets a usable positive scale.
pub const MIN_SCALE: f64 = f32::EPSILON as f64;

/// Bin indices stay below this in magnitude, so that they are exact in f64 and i64.
const MAX_BIN_INDEX: f64 = 4_503_599_627_370_496.0; // 2^52

/// Candidates per side of the MSE search's coarse pass.
const MSE_COARSE: usize = 256;

/// Largest exponent tried; every finite f32 range fits long before.
const MAX_BIN_EXP: i32 = 200;

/// How a tensor's range is chosen from what was observed.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub enum CalibMethod {
    /// The exact observed `[min, max]`.
    MinMax,
    /// Per side: `lo` is the `(100 - p)`-th and `hi` the `p`-th percentile of the values, each
    /// tail clipped at `(100 - p) %` of the count (linear within a histogram bin). `p` in
    /// `(50, 100]`; `range` clamps other values into `[50, 100]` (NaN as 100).
    Percentile(f64),
    /// The range whose int8 quantization has the least expected squared error over the
    /// histogram (see [`RangeObserver::range`]).
    Mse,
}

impl fmt::Display for CalibMethod {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CalibMethod::MinMax => write!(f, "minmax"),
            CalibMethod::Percentile(p) => write!(f, "percentile:{p}"),
            CalibMethod::Mse => write!(f, "mse"),
        }
    }
}

const METHOD_CHOICES: &str =
    "minmax, percentile (= percentile:99.99), percentile:P with P in (50, 100], mse";

impl FromStr for CalibMethod {
    type Err = crate::Error;

    /// `"minmax"`, `"percentile"` (99.99), `"percentile:P"`, `"mse"` (case-insensitive).
    fn from_str(s: &str) -> crate::Result<Self> {
        let t = s.trim().to_ascii_lowercase();
        let bad = || {
            crate::Error::invalid(format!(
                "unknown calibration method {s:?}; choices: {METHOD_CHOICES}"
            ))
        };
        match t.as_str() {
            "minmax" => return Ok(CalibMethod::MinMax),
            "mse" => return Ok(CalibMethod::Mse),
            "percentile" => return Ok(CalibMethod::Percentile(DEFAULT_PERCENTILE)),
            _ => {}
        }
        let p = t.strip_prefix("percentile:").ok_or_else(bad)?;
        let p: f64 = p.trim().parse().map_err(|_| bad())?;
        if !(p > 50.0 && p <= 100.0) {
            return Err(bad());
        }
        Ok(CalibMethod::Percentile(p))
    }
}

/// `2^e` for `e` in f64's normal exponent range.
fn pow2(e: i32) -> f64 {
    let e = e.clamp(-1022, 1023);
    f64::from_bits(((e + 1023) as u64) << 52)
}

/// Whether a window of [`HIST_BINS`] bins of width `2^e` covers `[lo, hi]` with small indices.
fn fits(lo: f32, hi: f32, e: i32) -> bool {
    let s = pow2(-e);
    let klo = (lo as f64 * s).floor();
    let khi = (hi as f64 * s).floor();
    khi - klo < HIST_BINS as f64 && klo.abs() < MAX_BIN_INDEX && khi.abs() < MAX_BIN_INDEX
}

/// Observed values of one tensor: exact min/max, a histogram on a power-of-two grid (module
/// doc), counts of values, exact zeros and non-finite values.
#[derive(Debug, Clone, Default)]
pub struct RangeObserver {
    count: u64,
    non_finite: u64,
    zeros: u64,
    min: f32,
    max: f32,
    /// Bin width exponent: `w = 2^exp`.
    exp: i32,
    /// Grid index of `bins[0]`.
    start: i64,
    /// `HIST_BINS` counts once anything finite was observed, empty before.
    bins: Vec<u64>,
}

impl RangeObserver {
    /// An observer that has seen nothing.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds `values`. NaN and infinities are counted in [`non_finite`](Self::non_finite) and
    /// otherwise left out.
    pub fn observe(&mut self, values: &[f32]) {
        let mut lo = f32::INFINITY;
        let mut hi = f32::NEG_INFINITY;
        let mut finite = 0u64;
        for &v in values {
            if v.is_finite() {
                lo = lo.min(v);
                hi = hi.max(v);
                finite += 1;
            } else {
                self.non_finite += 1;
            }
        }
        if finite == 0 {
            return;
        }
        if self.count > 0 {
            lo = lo.min(self.min);
            hi = hi.max(self.max);
        }
        let mut e = if self.count > 0 {
            self.exp
        } else {
            MIN_BIN_EXP
        };
        while e < MAX_BIN_EXP && !fits(lo, hi, e) {
            e += 1;
        }
        let start = (lo as f64 * pow2(-e)).floor() as i64;
        if self.count == 0 {
            self.bins = vec![0; HIST_BINS];
        } else if e != self.exp || start != self.start {
            self.rebin(e, start);
        }
        self.exp = e;
        self.start = start;
        self.min = lo;
        self.max = hi;
        let s = pow2(-e);
        let last = HIST_BINS - 1;
        for &v in values {
            if !v.is_finite() {
                continue;
            }
            if v == 0.0 {
                self.zeros += 1;
            }
            let k = (v as f64 * s).floor() as i64;
            // In range by construction (`fits`); the clamp only guards the invariant.
            let i = (k.saturating_sub(start)).clamp(0, last as i64) as usize;
            debug_assert_eq!(i as i64, k - start);
            self.bins[i] += 1;
        }
        self.count += finite;
    }

    /// Moves the counts to width `2^e` (`e >= self.exp`) and window start `start`.
    fn rebin(&mut self, e: i32, start: i64) {
        let d = (e - self.exp) as u32;
        let mut bins = vec![0u64; HIST_BINS];
        let last = HIST_BINS as i64 - 1;
        for (i, &c) in self.bins.iter().enumerate() {
            if c == 0 {
                continue;
            }
            let k = self.start + i as i64;
            // Arithmetic shift: floor(k / 2^d), the index of the merged bin.
            let k2 = if d >= 63 { k >> 63 } else { k >> d };
            let j = k2.saturating_sub(start);
            debug_assert!((0..=last).contains(&j));
            bins[j.clamp(0, last) as usize] += c;
        }
        self.bins = bins;
    }

    /// Non-finite values seen (NaN, +-inf).
    pub fn non_finite(&self) -> u64 {
        self.non_finite
    }

    /// Finite values seen.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// Exact zeros seen (they are exactly representable, so they carry no rounding error).
    pub fn zeros(&self) -> u64 {
        self.zeros
    }

    /// The exact `(min, max)` of the finite values; `None` if there were none.
    pub fn min_max(&self) -> Option<(f32, f32)> {
        (self.count > 0).then_some((self.min, self.max))
    }

    /// Width of one histogram bin; `None` before any finite value.
    pub fn bin_width(&self) -> Option<f64> {
        (self.count > 0).then(|| pow2(self.exp))
    }

    /// The histogram: `(left edge of the first bin, bin width, counts)`; `None` before any
    /// finite value.
    pub fn histogram(&self) -> Option<(f64, f64, &[u64])> {
        let w = self.bin_width()?;
        Some((self.start as f64 * w, w, &self.bins))
    }

    /// The range chosen by `m`; `None` if nothing finite was observed.
    ///
    /// - `MinMax` and `Percentile` give a range inside the observed `[min, max]`.
    /// - `Mse` gives the range it evaluated, which contains 0 (the quantizer widens every range
    ///   to 0, so [`quant_for_range`] gives the same result either way): the pair `(lo, hi)`,
    ///   `min(min, 0) <= lo <= 0 <= hi <= max(max, 0)`, with bin edges, `min`, `max` and 0 as
    ///   candidates for each side, minimizing the expected squared error of quantizing every
    ///   observed value with `quant_for_range(lo, hi)`: values assumed uniform within their bin
    ///   (the bin cut to `[min, max]`), values beyond the nudged representable range cost their
    ///   squared distance to it (clipping), the others `scale^2 / 12` (rounding), except exact
    ///   zeros, which cost nothing. The search is coarse to fine: every k-th candidate pair
    ///   (at most ~256 per side), then every pair within k candidates of the coarse winner.
    ///   Ties go to the wider range. A tensor that is all `>= 0` gets `lo = 0`.
    pub fn range(&self, m: CalibMethod) -> Option<(f32, f32)> {
        if self.count == 0 {
            return None;
        }
        match m {
            CalibMethod::MinMax => Some((self.min, self.max)),
            CalibMethod::Percentile(p) => {
                let p = if p.is_nan() {
                    100.0
                } else {
                    p.clamp(50.0, 100.0)
                };
                let n = self.count as f64;
                let lo = self.quantile((1.0 - p / 100.0) * n);
                let hi = self.quantile(p / 100.0 * n);
                Some((lo as f32, (hi as f32).max(lo as f32)))
            }
            CalibMethod::Mse => Some(self.mse_range()),
        }
    }

    /// Bin `i`'s interval cut to `[min, max]`.
    fn segment(&self, i: usize) -> (f64, f64) {
        let w = pow2(self.exp);
        let k = self.start + i as i64;
        let (lo, hi) = (self.min as f64, self.max as f64);
        let x0 = (k as f64 * w).clamp(lo, hi);
        let x1 = ((k + 1) as f64 * w).clamp(lo, hi);
        (x0, x1)
    }

    /// Bin `i` as `(exact zeros, other values, x0, x1)`: the exact zeros are a point mass at 0
    /// (only in the bin `[0, w)`), the other values are taken as uniform on `[x0, x1]`, the bin
    /// cut to `[min, max]`.
    fn parts(&self, i: usize) -> (f64, f64, f64, f64) {
        let c = self.bins.get(i).copied().unwrap_or(0);
        let z = if self.start + i as i64 == 0 {
            self.zeros.min(c)
        } else {
            0
        };
        let (x0, x1) = self.segment(i);
        (z as f64, (c - z) as f64, x0, x1)
    }

    /// The smallest value with at least `rank` values at or below it (linear within a bin,
    /// exact zeros at 0).
    fn quantile(&self, rank: f64) -> f64 {
        let mut cum = 0.0;
        let mut last = None;
        for (i, &c) in self.bins.iter().enumerate() {
            if c == 0 {
                continue;
            }
            let c = c as f64;
            last = Some(i);
            if cum + c >= rank {
                let (z, rest, x0, x1) = self.parts(i);
                if z > 0.0 && rank <= cum + z {
                    return 0.0;
                }
                let t = ((rank - cum - z) / rest).clamp(0.0, 1.0);
                return (x0 + (x1 - x0) * t).clamp(self.min as f64, self.max as f64);
            }
            cum += c;
        }
        // Rounding left `rank` just above the total: the top of the last bin.
        last.map_or(self.max as f64, |i| self.segment(i).1)
    }

    fn mse_range(&self) -> (f32, f32) {
        let tables = MseTables::new(self);
        let (min, max) = (self.min as f64, self.max as f64);
        let w = pow2(self.exp);
        // Candidate edges, clamped into [min, max], widest first on each side.
        let mut los: Vec<f64> = vec![min.min(0.0)];
        let mut his: Vec<f64> = vec![max.max(0.0)];
        for j in 0..=HIST_BINS {
            let x = ((self.start + j as i64) as f64 * w).clamp(min, max);
            if x < 0.0 {
                los.push(x);
            }
        }
        for j in (0..=HIST_BINS).rev() {
            let x = ((self.start + j as i64) as f64 * w).clamp(min, max);
            if x > 0.0 {
                his.push(x);
            }
        }
        los.push(0.0);
        his.push(0.0);
        los.dedup();
        his.dedup();
        // Coarse pass over every `step`-th candidate of each side (at most ~256 x 256), then
        // the full-resolution neighbourhood of the coarse winner. Fixed order and strict `<`:
        // deterministic, ties to the wider range.
        let step_lo = los.len().div_ceil(MSE_COARSE).max(1);
        let step_hi = his.len().div_ceil(MSE_COARSE).max(1);
        let mut best = (f64::INFINITY, 0usize, 0usize);
        let consider = |i: usize, j: usize, best: &mut (f64, usize, usize)| {
            let cost = tables.cost(los[i], his[j]);
            if cost < best.0 {
                *best = (cost, i, j);
            }
        };
        let last = |v: &Vec<f64>| v.len() - 1;
        let coarse = |len: usize, step: usize| (0..len).step_by(step).chain([len - 1]);
        for i in coarse(los.len(), step_lo) {
            for j in coarse(his.len(), step_hi) {
                consider(i, j, &mut best);
            }
        }
        let (_, ci, cj) = best;
        let (i0, i1) = (ci.saturating_sub(step_lo), (ci + step_lo).min(last(&los)));
        let (j0, j1) = (cj.saturating_sub(step_hi), (cj + step_hi).min(last(&his)));
        for i in i0..=i1 {
            for j in j0..=j1 {
                consider(i, j, &mut best);
            }
        }
        let best = (best.0, los[best.1], his[best.2]);
        (best.1 as f32, best.2 as f32)
    }
}

/// Prefix sums over the histogram for O(1) clipping-error queries.
struct MseTables<'a> {
    obs: &'a RangeObserver,
    /// `parts[i]`: [`RangeObserver::parts`] of bin `i`.
    parts: Vec<(f64, f64, f64, f64)>,
    /// Prefix sums (length `HIST_BINS + 1`) of count, count * mean and count * mean square.
    p0: Vec<f64>,
    p1: Vec<f64>,
    p2: Vec<f64>,
}

impl<'a> MseTables<'a> {
    fn new(obs: &'a RangeObserver) -> Self {
        let n = obs.bins.len();
        let mut parts = Vec::with_capacity(n);
        let (mut p0, mut p1, mut p2) = (vec![0.0; n + 1], vec![0.0; n + 1], vec![0.0; n + 1]);
        for i in 0..n {
            let (z, rest, x0, x1) = obs.parts(i);
            parts.push((z, rest, x0, x1));
            // The zeros add to the count only: their first and second moments are 0.
            p0[i + 1] = p0[i] + z + rest;
            p1[i + 1] = p1[i] + rest * (x0 + x1) / 2.0;
            p2[i + 1] = p2[i] + rest * (x0 * x0 + x0 * x1 + x1 * x1) / 3.0;
        }
        Self {
            obs,
            parts,
            p0,
            p1,
            p2,
        }
    }

    /// Bin index of `t` in the window, clamped to `[-1, HIST_BINS]`.
    fn bin_of(&self, t: f64) -> i64 {
        let k = (t * pow2(-self.obs.exp)).floor();
        (k - self.obs.start as f64).clamp(-1.0, HIST_BINS as f64) as i64
    }

    /// Count and squared error `sum (x - t)^2` of the values above `t`.
    fn above(&self, t: f64) -> (f64, f64) {
        let j = self.bin_of(t);
        let n = HIST_BINS;
        let first_full = (j + 1).clamp(0, n as i64) as usize;
        let s0 = self.p0[n] - self.p0[first_full];
        let s1 = self.p1[n] - self.p1[first_full];
        let s2 = self.p2[n] - self.p2[first_full];
        let mut cnt = s0;
        let mut err = (s2 - 2.0 * t * s1 + t * t * s0).max(0.0);
        if (0..n as i64).contains(&j) {
            let (z, rest, x0, x1) = self.parts[j as usize];
            if z > 0.0 && 0.0 > t {
                cnt += z;
                err += z * t * t;
            }
            if rest > 0.0 && x1 > t {
                if x1 > x0 {
                    let lo = t.max(x0);
                    let frac = (x1 - lo) / (x1 - x0);
                    cnt += rest * frac;
                    // Uniform on [lo, x1]: the mean of (x - t)^2.
                    let (u, v) = (lo - t, x1 - t);
                    err += rest * frac * (u * u + u * v + v * v) / 3.0;
                } else {
                    cnt += rest;
                    err += rest * (x0 - t) * (x0 - t);
                }
            }
        }
        (cnt, err)
    }

    /// Count and squared error `sum (t - x)^2` of the values below `t`.
    fn below(&self, t: f64) -> (f64, f64) {
        let j = self.bin_of(t);
        let n = HIST_BINS;
        let end_full = j.clamp(0, n as i64) as usize;
        let s0 = self.p0[end_full];
        let s1 = self.p1[end_full];
        let s2 = self.p2[end_full];
        let mut cnt = s0;
        let mut err = (s2 - 2.0 * t * s1 + t * t * s0).max(0.0);
        if (0..n as i64).contains(&j) {
            let (z, rest, x0, x1) = self.parts[j as usize];
            if z > 0.0 && 0.0 < t {
                cnt += z;
                err += z * t * t;
            }
            if rest > 0.0 && x0 < t {
                if x1 > x0 {
                    let hi = t.min(x1);
                    let frac = (hi - x0) / (x1 - x0);
                    cnt += rest * frac;
                    let (u, v) = (t - hi, t - x0);
                    err += rest * frac * (u * u + u * v + v * v) / 3.0;
                } else {
                    cnt += rest;
                    err += rest * (t - x0) * (t - x0);
                }
            }
        }
        (cnt, err)
    }

    /// Expected total squared error of quantizing every value with `quant_for_range(a, b)`.
    fn cost(&self, a: f64, b: f64) -> f64 {
        let q = quant_for_range(a as f32, b as f32);
        let s = q.scale;
        let qa = s * (-128 - q.zero_point) as f64;
        let qb = s * (127 - q.zero_point) as f64;
        let (n_hi, e_hi) = self.above(qb);
        let (n_lo, e_lo) = self.below(qa);
        // Exact zeros lie inside (qa <= 0 <= qb) and are represented exactly.
        let noisy = (self.obs.count as f64 - self.obs.zeros as f64 - n_hi - n_lo).max(0.0);
        e_hi + e_lo + noisy * s * s / 12.0
    }
}

/// Observers by tensor name.
#[derive(Debug, Clone, Default)]
pub struct Calibrator {
    observers: BTreeMap<String, RangeObserver>,
}

impl Calibrator {
    /// A calibrator that has seen nothing.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one frame's tensors (e.g. `RunOutput::values` of a keep-all run).
    pub fn observe_all(&mut self, values: &BTreeMap<String, Vec<f32>>) {
        for (name, v) in values {
            match self.observers.get_mut(name) {
                Some(o) => o.observe(v),
                None => {
                    let mut o = RangeObserver::new();
                    o.observe(v);
                    self.observers.insert(name.clone(), o);
                }
            }
        }
    }

    /// The observer of `name`.
    pub fn observer(&self, name: &str) -> Option<&RangeObserver> {
        self.observers.get(name)
    }

    /// Every observer, by name.
    pub fn observers(&self) -> &BTreeMap<String, RangeObserver> {
        &self.observers
    }

    /// The range of every tensor that had finite values.
    pub fn ranges(&self, m: CalibMethod) -> BTreeMap<String, (f32, f32)> {
        self.observers
            .iter()
            .filter_map(|(k, o)| o.range(m).map(|r| (k.clone(), r)))
            .collect()
    }

    /// Tensors that had non-finite values, with their counts.
    pub fn non_finite(&self) -> BTreeMap<String, u64> {
        self.observers
            .iter()
            .filter(|(_, o)| o.non_finite() > 0)
            .map(|(k, o)| (k.clone(), o.non_finite()))
            .collect()
    }
}

/// The int8 asymmetric quantization of a real range (TFLite's rule: the range is first widened
/// to include 0, so that real 0 is exactly representable; zero point nudged to an integer in
/// [-128, 127]; a degenerate range (lo == hi == 0) gets a tiny positive scale, not 0).
///
/// `scale = (hi - lo) / 255` over the widened range; the zero point is taken from whichever
/// end (`-128 - lo / scale` or `127 - hi / scale`) has the smaller rounding error, rounded half
/// away from zero and clamped. Below [`MIN_SCALE`] (including `[0, 0]`) the scale is
/// `MIN_SCALE` and the zero point the smallest that keeps `lo` representable, so `[0, 0]` and
/// tiny positive ranges get -128. `lo > hi` is swapped; NaN is read as 0 and
/// +-inf as +-`f32::MAX`.
pub fn quant_for_range(lo: f32, hi: f32) -> Quant {
    let fix = |v: f32| {
        if v.is_nan() {
            0.0
        } else {
            v.clamp(f32::MIN, f32::MAX) as f64
        }
    };
    let (a, b) = (fix(lo), fix(hi));
    let (a, b) = if a <= b { (a, b) } else { (b, a) };
    let rmin = a.min(0.0);
    let rmax = b.max(0.0);
    let (qmin, qmax) = (-128.0f64, 127.0f64);
    let raw = (rmax - rmin) / (qmax - qmin);
    if raw < MIN_SCALE {
        // The widened range is narrower than 255 minimum steps: no end can be hit exactly.
        // Take the smallest zero point that keeps `rmin` representable (-128 for an all-zero
        // or all-positive tensor); `rmax` is then within the 255 steps above it.
        let scale = MIN_SCALE;
        let zero_point = (qmin - rmin / scale).ceil().clamp(qmin, qmax) as i32;
        return Quant { scale, zero_point };
    }
    let scale = raw;
    let zp_from_min = qmin - rmin / scale;
    let zp_from_max = qmax - rmax / scale;
    let err_min = qmin.abs() + (rmin / scale).abs();
    let err_max = qmax.abs() + (rmax / scale).abs();
    let zp = if err_min < err_max {
        zp_from_min
    } else {
        zp_from_max
    };
    let zero_point = zp.round().clamp(qmin, qmax) as i32;
    Quant { scale, zero_point }
}

#[cfg(test)]
mod tests {
    use super::*;
    use quadbev_rng::SplitMix64;

    /// Test data: SplitMix64, uniform in (0, 1) by `next_f64_open`.
    struct Rng(SplitMix64);
    impl Rng {
        /// Uniform in (0, 1).
        fn uniform(&mut self) -> f64 {
            self.0.next_f64_open()
        }
        /// Standard normal (Box-Muller).
        fn gauss(&mut self) -> f64 {
            let (u, v) = (self.uniform(), self.uniform());
            (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
        }
    }

    fn measured_mse(values: &[f32], q: Quant) -> f64 {
        let s: f64 = values
            .iter()
            .map(|&v| {
                let r = q.dequantize(q.quantize(v as f64).unwrap());
                (r - v as f64).powi(2)
            })
            .sum();
        s / values.len() as f64
    }

    #[test]
    fn min_max_exact_over_calls() {
        let mut o = RangeObserver::new();
        assert_eq!(o.min_max(), None);
        assert_eq!(o.range(CalibMethod::MinMax), None);
        o.observe(&[0.5, 1.25]);
        assert_eq!(o.min_max(), Some((0.5, 1.25)));
        o.observe(&[-3.0625, 0.0]);
        o.observe(&[]);
        o.observe(&[100.5, 7.0, 0.0]);
        assert_eq!(o.min_max(), Some((-3.0625, 100.5)));
        assert_eq!(o.range(CalibMethod::MinMax), Some((-3.0625, 100.5)));
        assert_eq!(o.count(), 7);
        assert_eq!(o.zeros(), 2);
        assert_eq!(o.non_finite(), 0);
    }

    #[test]
    fn non_finite_counted_not_binned() {
        let mut o = RangeObserver::new();
        o.observe(&[f32::NAN, f32::INFINITY]);
        assert_eq!((o.count(), o.non_finite()), (0, 2));
        assert_eq!(o.min_max(), None);
        o.observe(&[1.0, f32::NEG_INFINITY, -2.0]);
        assert_eq!((o.count(), o.non_finite()), (2, 3));
        assert_eq!(o.min_max(), Some((-2.0, 1.0)));
        let total: u64 = o.histogram().unwrap().2.iter().sum();
        assert_eq!(total, 2);
    }

    #[test]
    fn percentile_of_known_distribution() {
        let mut o = RangeObserver::new();
        let v: Vec<f32> = (0..10_000).map(|i| i as f32).collect();
        o.observe(&v);
        let w = o.bin_width().unwrap();
        // Span 9999 over at most 2048 bins: the power of two is 8 (4 would need 2500 bins).
        assert_eq!(w, 8.0);
        // 99th percentile: 9900 of the 10,000 values are <= 9899; per side, the 1st is 100.
        let (lo, hi) = o.range(CalibMethod::Percentile(99.0)).unwrap();
        assert!((hi as f64 - 9899.0).abs() <= w, "{hi}");
        assert!((lo as f64 - 100.0).abs() <= w, "{lo}");
        // 100 is min/max.
        assert_eq!(o.range(CalibMethod::Percentile(100.0)), Some((0.0, 9999.0)));
        // Observing the same data in ten batches, shuffled by stride, gives the same ranges.
        let mut o2 = RangeObserver::new();
        for b in 0..10 {
            let part: Vec<f32> = (0..1000)
                .map(|i| ((i * 10 + 9 - b) % 10_000) as f32)
                .collect();
            o2.observe(&part);
        }
        assert_eq!(o2.histogram(), o.histogram());
        assert_eq!(o2.range(CalibMethod::Percentile(99.0)), Some((lo, hi)));
    }

    #[test]
    fn rebinning_keeps_counts_and_matches_one_shot() {
        let mut rng = Rng(SplitMix64::new(7));
        let mut o = RangeObserver::new();
        let mut all = Vec::new();
        // Growing ranges in both directions force several re-binnings.
        for step in 0..12 {
            let scale = 2f64.powi(step) * 0.01;
            let part: Vec<f32> = (0..500)
                .map(|_| ((rng.uniform() - 0.3) * scale) as f32)
                .collect();
            let before = o.bin_width();
            o.observe(&part);
            all.extend_from_slice(&part);
            if let Some(b) = before {
                assert!(o.bin_width().unwrap() >= b);
            }
            let (_, _, bins) = o.histogram().unwrap();
            assert_eq!(bins.iter().sum::<u64>(), all.len() as u64);
        }
        let mut one = RangeObserver::new();
        one.observe(&all);
        assert_eq!(one.histogram(), o.histogram());
        // Every value lies in its bin.
        let (left, w, bins) = o.histogram().unwrap();
        let mut want = vec![0u64; bins.len()];
        for &v in &all {
            want[((v as f64 - left) / w).floor() as usize] += 1;
        }
        assert_eq!(want, bins);
        // The width is minimal: half of it would not cover the range.
        let (lo, hi) = o.min_max().unwrap();
        assert!(((hi as f64 / w).floor() - (lo as f64 / w).floor()) < HIST_BINS as f64);
        let h = w / 2.0;
        assert!(((hi as f64 / h).floor() - (lo as f64 / h).floor()) >= HIST_BINS as f64);
    }

    #[test]
    fn constant_and_extreme_values() {
        let mut o = RangeObserver::new();
        o.observe(&[0.0; 10]);
        assert_eq!(o.range(CalibMethod::Mse), Some((0.0, 0.0)));
        assert_eq!(o.range(CalibMethod::Percentile(99.0)), Some((0.0, 0.0)));
        let mut big = RangeObserver::new();
        big.observe(&[f32::MAX, f32::MAX]);
        big.observe(&[f32::MIN]);
        assert_eq!(big.min_max(), Some((f32::MIN, f32::MAX)));
        assert_eq!(big.histogram().unwrap().2.iter().sum::<u64>(), 3);
        let mut c = RangeObserver::new();
        c.observe(&[3.0; 5]);
        // All >= 0: lo stays 0; clipping 3 would cost more than nothing.
        assert_eq!(c.range(CalibMethod::Mse), Some((0.0, 3.0)));
    }

    #[test]
    fn mse_clips_rare_outliers_and_beats_min_max() {
        let mut rng = Rng(SplitMix64::new(42));
        let n = 1_000_000;
        let mut v: Vec<f32> = (0..n).map(|_| rng.gauss() as f32).collect();
        // Two outliers at +-50. Clipping both at +-c costs 2 (50 - c)^2 in total; rounding over
        // the million Gaussian values costs n (2c / 255)^2 / 12. The minimum of the sum is at
        // c* = 2 * 50 / (2 + 4n / (255^2 12)) = 14.03, where the total is 3,600 against
        // min/max's n (100 / 255)^2 / 12 = 12,815.
        let a = 50.0;
        v.push(a as f32);
        v.push(-a as f32);
        let c_star = 2.0 * a / (2.0 + 4.0 * n as f64 / (255.0f64.powi(2) * 12.0));
        let mut o = RangeObserver::new();
        for chunk in v.chunks(100_000) {
            o.observe(chunk);
        }
        let (lo, hi) = o.range(CalibMethod::Mse).unwrap();
        assert!((hi as f64 - c_star).abs() < 1.0, "hi {hi}, c* {c_star}");
        assert!((lo as f64 + c_star).abs() < 1.0, "lo {lo}, c* {c_star}");
        let mse = measured_mse(&v, quant_for_range(lo, hi));
        let mm = measured_mse(&v, quant_for_range(-50.0, 50.0));
        assert!(mse < 0.4 * mm, "mse {mse} vs minmax {mm}");
        // No worse than hand-picked alternatives on either side of c*.
        for c in [4.0f32, 8.0, 12.0, 17.0, 25.0] {
            let alt = measured_mse(&v, quant_for_range(-c, c));
            assert!(mse <= alt * 1.01, "range +-{c}: {alt} < {mse}");
        }
    }

    #[test]
    fn mse_on_uniform_is_about_min_max() {
        let mut rng = Rng(SplitMix64::new(3));
        let v: Vec<f32> = (0..200_000)
            .map(|_| (rng.uniform() * 2.0 - 1.0) as f32)
            .collect();
        let mut o = RangeObserver::new();
        o.observe(&v);
        let (mn, mx) = o.min_max().unwrap();
        let (lo, hi) = o.range(CalibMethod::Mse).unwrap();
        assert!(
            (hi - mx).abs() < 0.02 && (lo - mn).abs() < 0.02,
            "{lo} {hi}"
        );
    }

    #[test]
    fn relu_outputs_keep_zero_lower_bound() {
        let mut rng = Rng(SplitMix64::new(11));
        // Half exact zeros, half exponential: a ReLU-like tensor.
        let v: Vec<f32> = (0..100_000)
            .map(|i| {
                if i % 2 == 0 {
                    0.0
                } else {
                    (-rng.uniform().ln()) as f32
                }
            })
            .collect();
        let mut o = RangeObserver::new();
        o.observe(&v);
        let (lo, hi) = o.range(CalibMethod::Mse).unwrap();
        assert_eq!(lo, 0.0);
        let (_, mx) = o.min_max().unwrap();
        assert!(hi > 0.0 && hi <= mx);
        let q = quant_for_range(lo, hi);
        assert_eq!(q.zero_point, -128);
        assert!(measured_mse(&v, q) <= measured_mse(&v, quant_for_range(0.0, mx)));
        let (plo, _) = o.range(CalibMethod::Percentile(99.9)).unwrap();
        assert_eq!(plo, 0.0);
    }

    #[test]
    fn quant_for_range_rules() {
        for (lo, hi) in [(-1.0f32, 1.0f32), (-0.3, 2.7), (-5.0, 0.01), (-2.5, 7.5)] {
            let q = quant_for_range(lo, hi);
            let s = q.scale;
            let z = q.zero_point as f64;
            // lo and hi land within half an LSB of -128 and 127.
            assert!(
                (lo as f64 / s + z + 128.0).abs() <= 0.5 + 1e-9,
                "{lo} {hi} {q:?}"
            );
            assert!(
                (hi as f64 / s + z - 127.0).abs() <= 0.5 + 1e-9,
                "{lo} {hi} {q:?}"
            );
            assert_eq!(q.quantize(0.0), Some(q.zero_point as i8));
            assert_eq!(q.dequantize(q.zero_point as i8), 0.0);
            assert!((s - (hi as f64 - lo as f64) / 255.0).abs() < 1e-12);
        }
        // [0, 0]: tiny positive scale, zero at -128.
        let q = quant_for_range(0.0, 0.0);
        assert_eq!((q.scale, q.zero_point), (MIN_SCALE, -128));
        // A tiny positive range stays representable (not clipped to 0 by a zero point at 127).
        let q = quant_for_range(0.0, 1e-9);
        assert_eq!(q.zero_point, -128);
        assert!(q.dequantize(127) >= 1e-9);
        let q = quant_for_range(-1e-9, 0.0);
        assert!(q.dequantize(-128) <= -1e-9 && q.dequantize(127) >= 0.0);
        assert_eq!(q.quantize(0.0), Some(q.zero_point as i8));
        // [-1, -1] widens to [-1, 0]: scale 1/255, zero at 127, -1 at -128.
        let q = quant_for_range(-1.0, -1.0);
        assert!((q.scale - 1.0 / 255.0).abs() < 1e-15);
        assert_eq!(q.zero_point, 127);
        assert_eq!(q.quantize(-1.0), Some(-128));
        // [3, 5] widens to [0, 5]: scale 5/255, zero at -128, 5 at 127.
        let q = quant_for_range(3.0, 5.0);
        assert!((q.scale - 5.0 / 255.0).abs() < 1e-15);
        assert_eq!(q.zero_point, -128);
        assert_eq!(q.quantize(5.0), Some(127));
        // 3 / (5 / 255) = 153 steps above the zero point: 153 - 128 = 25.
        assert_eq!(q.quantize(3.0), Some(25));
        // Swapped and non-finite inputs give valid parameters.
        assert_eq!(quant_for_range(1.0, -1.0), quant_for_range(-1.0, 1.0));
        for q in [
            quant_for_range(f32::NAN, 1.0),
            quant_for_range(f32::NEG_INFINITY, f32::INFINITY),
        ] {
            assert!(Quant::new(q.scale, q.zero_point).is_ok(), "{q:?}");
        }
    }

    #[test]
    fn method_parse_round_trip() {
        for m in [
            CalibMethod::MinMax,
            CalibMethod::Mse,
            CalibMethod::Percentile(99.99),
            CalibMethod::Percentile(99.9),
            CalibMethod::Percentile(100.0),
        ] {
            assert_eq!(m.to_string().parse::<CalibMethod>().unwrap(), m);
        }
        assert_eq!(
            "percentile".parse::<CalibMethod>().unwrap(),
            CalibMethod::Percentile(99.99)
        );
        assert_eq!(
            " MinMax ".parse::<CalibMethod>().unwrap(),
            CalibMethod::MinMax
        );
        for bad in [
            "",
            "entropy",
            "percentile:",
            "percentile:abc",
            "percentile:40",
            "percentile:101",
        ] {
            let e = bad.parse::<CalibMethod>().unwrap_err().to_string();
            assert!(
                e.contains("minmax") && e.contains("mse") && e.contains("percentile"),
                "{e}"
            );
        }
    }

    #[test]
    fn calibrator_by_name() {
        let mut c = Calibrator::new();
        let mut f1 = BTreeMap::new();
        f1.insert("a".to_string(), vec![1.0, 2.0]);
        f1.insert("b".to_string(), vec![f32::NAN]);
        let mut f2 = BTreeMap::new();
        f2.insert("a".to_string(), vec![-4.0]);
        c.observe_all(&f1);
        c.observe_all(&f2);
        assert_eq!(c.observer("a").unwrap().count(), 3);
        assert!(c.observer("zzz").is_none());
        let r = c.ranges(CalibMethod::MinMax);
        assert_eq!(r.len(), 1);
        assert_eq!(r["a"], (-4.0, 2.0));
        assert_eq!(c.non_finite()["b"], 1);
    }

    #[test]
    fn calibrates_the_tiny_network() {
        use crate::bev::EgoPose;
        use crate::float::exec::{pool_tables, test_images, Executor, Sequence};
        use crate::graph::{build, Activation, NetConfig, Op};
        use crate::rig::Rig;
        use crate::weights::Weights;
        let cfg = NetConfig::tiny();
        let g = build(&cfg).unwrap();
        let w = Weights::synthetic(&g, 42);
        let t = pool_tables(
            &cfg,
            &Rig::nuscenes_like(cfg.image_w as u32, cfg.image_h as u32),
        )
        .unwrap();
        let ex = Executor::new(&g, &w, &t).unwrap();
        let mut seq = Sequence::new();
        let mut cal = Calibrator::new();
        let mut frames = Vec::new();
        for f in 0..2 {
            let inp = seq.inputs(&g, test_images(&cfg, f), &EgoPose::default());
            let out = ex.run(&inp, true).unwrap();
            cal.observe_all(&out.values);
            seq.push(&g, out.values["bev_curr"].clone(), EgoPose::default());
            frames.push(out.values);
        }
        let mse = cal.ranges(CalibMethod::Mse);
        assert_eq!(mse.len(), frames[0].len());
        let (mut total_mse, mut total_mm, mut better) = (0.0, 0.0, 0);
        for (name, &(lo, hi)) in &mse {
            let o = cal.observer(name).unwrap();
            assert_eq!(o.count(), 2 * frames[0][name].len() as u64, "{name}");
            assert_eq!(o.non_finite(), 0, "{name}");
            let (mn, mx) = o.min_max().unwrap();
            assert!(
                mn.min(0.0) <= lo && lo <= 0.0 && 0.0 <= hi && hi <= mx.max(0.0),
                "{name}"
            );
            // On the calibration data itself, the MSE range is no worse than min/max beyond the
            // gap between the expected error it minimizes and the measured one (a few % on the
            // smallest tensors, 3456 values); in total and somewhere clearly better.
            let all: Vec<f32> = frames
                .iter()
                .flat_map(|f| f[name].iter().copied())
                .collect();
            let e_mse = measured_mse(&all, quant_for_range(lo, hi));
            let e_mm = measured_mse(&all, quant_for_range(mn, mx));
            assert!(e_mse <= e_mm * 1.05, "{name}: {e_mse} > {e_mm}");
            total_mse += e_mse;
            total_mm += e_mm;
            if e_mse < 0.95 * e_mm {
                better += 1;
            }
        }
        assert!(total_mse < total_mm, "{total_mse} >= {total_mm}");
        assert!(better > 0);
        // ReLU outputs keep 0 as their lower end (zero point -128).
        let mut relus = 0;
        for n in &g.nodes {
            if n.op == Op::Act(Activation::Relu) {
                let name = &g.tensors[n.output].name;
                let (lo, hi) = mse[name];
                assert_eq!(lo, 0.0, "{name}");
                assert_eq!(quant_for_range(lo, hi).zero_point, -128, "{name}");
                relus += 1;
            }
        }
        assert!(relus > 0);
    }

    proptest::proptest! {
        #[test]
        fn histogram_independent_of_batching(
            v in proptest::collection::vec(-1e4f32..1e4, 1..300),
            scale in -20i32..20,
            cut in 0usize..300,
        ) {
            let v: Vec<f32> = v.iter().map(|x| x * 2f32.powi(scale)).collect();
            let cut = cut.min(v.len());
            let mut a = RangeObserver::new();
            a.observe(&v[cut..]);
            a.observe(&v[..cut]);
            let mut b = RangeObserver::new();
            b.observe(&v);
            proptest::prop_assert_eq!(a.histogram(), b.histogram());
            proptest::prop_assert_eq!(a.range(CalibMethod::Mse), b.range(CalibMethod::Mse));
            let (_, _, bins) = a.histogram().unwrap();
            proptest::prop_assert_eq!(bins.iter().sum::<u64>(), v.len() as u64);
        }

        #[test]
        fn quant_for_range_properties(lo in -1e6f32..1e6, hi in -1e6f32..1e6) {
            let q = quant_for_range(lo, hi);
            proptest::prop_assert!(Quant::new(q.scale, q.zero_point).is_ok());
            proptest::prop_assert_eq!(q.quantize(0.0), Some(q.zero_point as i8));
            let (a, b) = (lo.min(hi).min(0.0) as f64, lo.max(hi).max(0.0) as f64);
            if q.scale > MIN_SCALE {
                let z = q.zero_point as f64;
                proptest::prop_assert!((a / q.scale + z + 128.0).abs() <= 0.5 + 1e-6);
                proptest::prop_assert!((b / q.scale + z - 127.0).abs() <= 0.5 + 1e-6);
            }
        }
    }
}
