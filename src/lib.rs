//! Support shared by the workspace-level tests (`tests/`) and criterion benches (`benches/`).
#![deny(missing_docs)]

/// Giga multiply-accumulates per second for `macs` done in `seconds`.
pub fn gmacs_per_second(macs: u64, seconds: f64) -> f64 {
    macs as f64 / seconds / 1e9
}
