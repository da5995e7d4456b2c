//! `quadbev-rng`: the workspace's seeded pseudo-random generators, one definition each.
//!
//! Synthetic weights, synthetic scenes, test and bench data and the arena planner's local
//! search all draw from these, so that every figure is reproducible from a seed on every
//! platform without a `rand` dependency. `no_std`, no allocation, no `unsafe`; none of them is
//! cryptographic.
//!
//! The workspace grew several classic generators and each stream of data is pinned to the
//! one it was made with (changing the algorithm would change the synthetic weights, the
//! scenes, the test cases and the plans), so this crate offers each under the name of what it
//! is:
//!
//! | generator | algorithm | used for |
//! |---|---|---|
//! | [`SplitMix64`] | Steele, Lea and Flood's SplitMix64 (Vigna's constants) | synthetic weights, scenes, host test data, calibration tests |
//! | [`XorShift64`] | Marsaglia's xorshift64 (13, 7, 17), the state is the output | firmware stand-in case, INT8 graph tests, kernel unit tests, bench data |
//! | [`XorShift64Star`] | Vigna's xorshift64* (12, 25, 27, multiplier `0x2545F4914F6CDD1D`) | the planner's local search, its report and bench, the conv kernel suite |
//! | [`XorShift32`] | Marsaglia's xorshift32 (13, 17, 5) | conv benches and the GMAC/s example |
//! | [`Lcg32`] | 32-bit linear congruential, Numerical Recipes or ANSI C constants | decoder tests and benches |
//!
//! The derived values (a uniform `f32` from the top 24 bits, an `f64` from the top 53, an
//! index by modulo, an int8 code from the low byte, an int8 weight in `[-127, 127]` by modulo
//! 255) are methods, so that every user maps the raw words the same way.
//!
//! A new use with no stream to keep should take [`SplitMix64`]: every seed, 0 included, gives
//! a full-period, well-mixed sequence. The xorshift generators have 0 as a fixed point (a zero
//! seed gives zeros forever); their users pass non-zero seeds (often `seed | 1`).
#![no_std]
#![deny(missing_docs)]
#![forbid(unsafe_code)]

/// The 64-bit golden-ratio increment of SplitMix64 (`2^64 / phi`, odd).
pub const GOLDEN_GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// Derived values of a generator whose [`next_u64`](SplitMix64::next_u64) yields 64 bits.
macro_rules! u64_helpers {
    ($t:ty) => {
        impl $t {
            /// Uniform in `[0, 1)` with the top 24 bits of the next word.
            #[inline]
            pub fn next_f32(&mut self) -> f32 {
                (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
            }

            /// Uniform in `[0, 1)` with the top 53 bits of the next word.
            #[inline]
            pub fn next_f64(&mut self) -> f64 {
                (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
            }

            /// Uniform in the open interval `(0, 1)`: the 53-bit grid of
            /// [`next_f64`](Self::next_f64) shifted by half a step, never 0 or 1 (for
            /// logarithms, e.g. Box-Muller).
            #[inline]
            pub fn next_f64_open(&mut self) -> f64 {
                ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
            }

            /// `lo + (hi - lo) * u` with `u` from [`next_f32`](Self::next_f32): uniform in
            /// `[lo, hi)`.
            #[inline]
            pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
                lo + (hi - lo) * self.next_f32()
            }

            /// `lo + (hi - lo) * u` with `u` from [`next_f64`](Self::next_f64): uniform in
            /// `[lo, hi)`.
            #[inline]
            pub fn range_f64(&mut self, lo: f64, hi: f64) -> f64 {
                lo + (hi - lo) * self.next_f64()
            }

            /// The next word modulo `n` (an index below `n`; the modulo bias is negligible for
            /// the small `n` it is used with). Panics if `n` is 0.
            #[inline]
            pub fn below(&mut self, n: usize) -> usize {
                (self.next_u64() % n as u64) as usize
            }

            /// Uniform integer in `[lo, hi)` by [`below`](Self::below) (`lo` if the range is
            /// empty, drawing nothing).
            #[inline]
            pub fn range_usize(&mut self, lo: usize, hi: usize) -> usize {
                if hi <= lo {
                    return lo;
                }
                lo + self.below(hi - lo)
            }

            /// `true` with probability `p` ([`next_f32`](Self::next_f32) `< p`).
            #[inline]
            pub fn chance(&mut self, p: f32) -> bool {
                self.next_f32() < p
            }

            /// An int8 code: the low byte of the next word.
            #[inline]
            pub fn code_i8(&mut self) -> i8 {
                self.next_u64() as u8 as i8
            }

            /// A symmetric int8 weight in `[-127, 127]`: the next word modulo 255, minus 127.
            #[inline]
            pub fn weight_i8(&mut self) -> i8 {
                ((self.next_u64() % 255) as i32 - 127) as i8
            }
        }
    };
}

/// SplitMix64: a 64-bit state advanced by [`GOLDEN_GAMMA`], output through a bijective
/// mixer (Stafford's variant 13). Every seed gives the full period 2^64.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    /// A generator seeded with `seed` (the state; the first output mixes `seed + gamma`).
    pub const fn new(seed: u64) -> Self {
        SplitMix64 { state: seed }
    }

    /// The next 64 random bits.
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(GOLDEN_GAMMA);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
}

u64_helpers!(SplitMix64);

/// Marsaglia's xorshift64 with shifts (13, 7, 17): the output is the new state. Period
/// 2^64 - 1 over the non-zero states; 0 is a fixed point.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct XorShift64 {
    state: u64,
}

impl XorShift64 {
    /// A generator with state `seed` (should be non-zero: 0 yields zeros).
    pub const fn new(seed: u64) -> Self {
        XorShift64 { state: seed }
    }

    /// The next state, which is the output.
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        let mut x = self.state;
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        self.state = x;
        x
    }
}

u64_helpers!(XorShift64);

/// Vigna's xorshift64*: xorshift64 with shifts (12, 25, 27), output multiplied by
/// `0x2545F4914F6CDD1D`. Period 2^64 - 1 over the non-zero states; 0 is a fixed point.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct XorShift64Star {
    state: u64,
}

impl XorShift64Star {
    /// The output multiplier.
    pub const MULTIPLIER: u64 = 0x2545_F491_4F6C_DD1D;

    /// A generator with state `seed` (should be non-zero: 0 yields zeros).
    pub const fn new(seed: u64) -> Self {
        XorShift64Star { state: seed }
    }

    /// The next 64 bits (the new state times [`Self::MULTIPLIER`]).
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        let mut x = self.state;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.state = x;
        x.wrapping_mul(Self::MULTIPLIER)
    }
}

u64_helpers!(XorShift64Star);

/// Marsaglia's xorshift32 with shifts (13, 17, 5): the output is the new state. Period
/// 2^32 - 1 over the non-zero states; 0 is a fixed point.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct XorShift32 {
    state: u32,
}

impl XorShift32 {
    /// A generator with state `seed` (should be non-zero: 0 yields zeros).
    pub const fn new(seed: u32) -> Self {
        XorShift32 { state: seed }
    }

    /// The next state, which is the output.
    #[inline]
    pub fn next_u32(&mut self) -> u32 {
        let mut x = self.state;
        x ^= x << 13;
        x ^= x >> 17;
        x ^= x << 5;
        self.state = x;
        x
    }

    /// An int8 code: the low byte of the next word.
    #[inline]
    pub fn code_i8(&mut self) -> i8 {
        self.next_u32() as u8 as i8
    }

    /// A symmetric int8 weight in `[-127, 127]`: the next word modulo 255, minus 127.
    #[inline]
    pub fn weight_i8(&mut self) -> i8 {
        ((self.next_u32() % 255) as i32 - 127) as i8
    }
}

/// A 32-bit linear congruential generator `x <- a x + c (mod 2^32)`; the output is the new
/// state (its low bits are weak: users take the high ones).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Lcg32 {
    state: u32,
    multiplier: u32,
    increment: u32,
}

impl Lcg32 {
    /// Numerical Recipes' constants: `a = 1664525`, `c = 1013904223`.
    pub const fn numerical_recipes(seed: u32) -> Self {
        Lcg32 {
            state: seed,
            multiplier: 1_664_525,
            increment: 1_013_904_223,
        }
    }

    /// The ANSI C example `rand()` constants: `a = 1103515245`, `c = 12345`.
    pub const fn ansi_c(seed: u32) -> Self {
        Lcg32 {
            state: seed,
            multiplier: 1_103_515_245,
            increment: 12_345,
        }
    }

    /// The next state, which is the output.
    #[inline]
    pub fn next_u32(&mut self) -> u32 {
        self.state = self
            .state
            .wrapping_mul(self.multiplier)
            .wrapping_add(self.increment);
        self.state
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // Known answers: the first outputs, computed by the textbook definitions (and by the
    // hand-written generators these replaced, which they equal bit for bit).

    #[test]
    fn splitmix64_known_answers() {
        // Vigna's reference splitmix64.c from state 0.
        let mut r = SplitMix64::new(0);
        assert_eq!(r.next_u64(), 0xE220_A839_7B1D_CDAF);
        assert_eq!(r.next_u64(), 0x6E78_9E6A_A1B9_65F4);
        assert_eq!(r.next_u64(), 0x06C4_5D18_8009_454F);
    }

    #[test]
    fn xorshift_known_answers() {
        let mut a = XorShift64::new(1);
        // 1 ^ 1 << 13 = 0x2001; ^ >> 7 = 0x2041; ^ << 17 = 0x40822041.
        assert_eq!(a.next_u64(), 0x4082_2041);
        let mut s = XorShift64Star::new(1);
        // 1 ^ 1 << 25 = 0x2000001 (the shifts right leave 1 and 0x2000001 unchanged).
        assert_eq!(
            s.next_u64(),
            0x0200_0001u64.wrapping_mul(0x2545_F491_4F6C_DD1D)
        );
        let mut t = XorShift32::new(1);
        // 1 ^ 1 << 13 = 0x2001; >> 17 leaves it; ^ << 5 = 0x42021.
        assert_eq!(t.next_u32(), 0x0004_2021);
    }

    #[test]
    fn sequences_equal_the_textbook_loops() {
        // The loops the workspace's hand-written generators ran, as they were written.
        let (mut a, mut b, mut c, mut d) = (
            0x9e37_79b9_7f4a_7c15u64,
            0x1234_5678_9ABC_DEF1u64,
            0x1234_5678u32,
            7u32,
        );
        let (mut xa, mut xb, mut xc) = (
            XorShift64::new(a),
            XorShift64Star::new(b),
            XorShift32::new(c),
        );
        let (mut la, mut lb) = (Lcg32::ansi_c(d), Lcg32::numerical_recipes(d));
        let mut e = d;
        for _ in 0..10_000 {
            a ^= a << 13;
            a ^= a >> 7;
            a ^= a << 17;
            assert_eq!(xa.next_u64(), a);
            b ^= b >> 12;
            b ^= b << 25;
            b ^= b >> 27;
            assert_eq!(xb.next_u64(), b.wrapping_mul(0x2545_F491_4F6C_DD1D));
            c ^= c << 13;
            c ^= c >> 17;
            c ^= c << 5;
            assert_eq!(xc.next_u32(), c);
            d = d.wrapping_mul(1_103_515_245).wrapping_add(12_345);
            assert_eq!(la.next_u32(), d);
            e = e.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            assert_eq!(lb.next_u32(), e);
        }
    }

    #[test]
    fn lcg32_known_answers() {
        assert_eq!(Lcg32::numerical_recipes(0).next_u32(), 1_013_904_223);
        let mut r = Lcg32::numerical_recipes(1);
        assert_eq!(r.next_u32(), 1_664_525 + 1_013_904_223);
        assert_eq!(Lcg32::ansi_c(1).next_u32(), 1_103_515_245 + 12_345);
    }

    #[test]
    fn derived_values_are_the_documented_maps() {
        let mut a = SplitMix64::new(42);
        let mut b = a.clone();
        for _ in 0..1000 {
            let w = b.next_u64();
            assert_eq!(a.next_f32(), (w >> 40) as f32 / 16_777_216.0);
            let w = b.next_u64();
            assert_eq!(a.code_i8(), w as i8);
            let w = b.next_u64();
            assert_eq!(a.weight_i8() as i64, (w % 255) as i64 - 127);
            let w = b.next_u64();
            assert_eq!(a.below(7) as u64, w % 7);
            let w = b.next_u64();
            assert_eq!(a.next_f64(), (w >> 11) as f64 / 9_007_199_254_740_992.0);
            let v = a.next_f64_open();
            assert!(v > 0.0 && v < 1.0);
            b.next_u64();
        }
        assert_eq!(a.range_usize(3, 3), 3);
        assert_eq!(a, b, "an empty range draws nothing");
    }

    #[test]
    fn deterministic_and_in_range() {
        let mut a = SplitMix64::new(42);
        let mut b = SplitMix64::new(42);
        let mut c = SplitMix64::new(43);
        let mut same = true;
        for _ in 0..8 {
            let (x, y, z) = (a.next_u64(), b.next_u64(), c.next_u64());
            assert_eq!(x, y);
            same &= x == z;
        }
        assert!(!same);
        let mut r = SplitMix64::new(1);
        let mut sum = 0.0;
        for _ in 0..10_000 {
            let v = r.range(2.0, 4.0);
            assert!((2.0..4.0).contains(&v));
            sum += v as f64;
            let k = r.range_usize(3, 7);
            assert!((3..7).contains(&k));
            let w = r.weight_i8();
            assert!((-127..=127).contains(&w));
        }
        // Mean of U(2, 4) is 3; with 10k draws the standard error is ~0.006.
        assert!((sum / 10_000.0 - 3.0).abs() < 0.03);
    }
}
