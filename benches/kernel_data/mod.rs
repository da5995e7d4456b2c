//! Deterministic test data for the benches.

/// `len` pseudo-random int8 values (xorshift), the same on every run.
pub fn data(len: usize, seed: u64) -> Vec<i8> {
    let mut s = seed | 1;
    (0..len)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s as u8 as i8
        })
        .collect()
}
