//! Deterministic test data for the benches.

/// `len` pseudo-random int8 codes (xorshift64 from `seed | 1`), the same on every run.
pub fn data(len: usize, seed: u64) -> Vec<i8> {
    let mut r = quadbev_rng::XorShift64::new(seed | 1);
    (0..len).map(|_| r.code_i8()).collect()
}
