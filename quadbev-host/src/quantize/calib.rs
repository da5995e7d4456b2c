//! TEMPORARY stand-in (not committed): the helper's calib.rs replaces it.
use super::lut::Quant;
/// x
pub fn quant_for_range(lo: f32, hi: f32) -> Quant {
    let lo = (lo as f64).min(0.0);
    let mut hi = (hi as f64).max(0.0);
    if hi - lo < 1e-8 {
        hi = lo + 1e-8;
    }
    let scale = (hi - lo) / 255.0;
    let zp = (-128.0 - lo / scale).round().clamp(-128.0, 127.0) as i32;
    Quant {
        scale,
        zero_point: zp,
    }
}
/// x
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub enum CalibMethod {
    /// x
    MinMax,
    /// x
    Percentile(f64),
    /// x
    Mse,
}
impl std::str::FromStr for CalibMethod {
    type Err = crate::Error;
    fn from_str(s: &str) -> crate::Result<Self> {
        match s {
            "minmax" => Ok(Self::MinMax),
            "mse" => Ok(Self::Mse),
            _ => Ok(Self::Percentile(99.99)),
        }
    }
}
/// x
#[derive(Default)]
pub struct Calibrator {
    m: std::collections::BTreeMap<String, (f32, f32)>,
}
impl Calibrator {
    /// x
    pub fn new() -> Self {
        Self::default()
    }
    /// x
    pub fn observe_all(&mut self, values: &std::collections::BTreeMap<String, Vec<f32>>) {
        for (k, v) in values {
            let e = self.m.entry(k.clone()).or_insert((f32::MAX, f32::MIN));
            for &x in v {
                e.0 = e.0.min(x);
                e.1 = e.1.max(x);
            }
        }
    }
    /// x
    pub fn ranges(&self, _m: CalibMethod) -> std::collections::BTreeMap<String, (f32, f32)> {
        self.m.clone()
    }
}
