//! Runs a reference kernel and its optimized versions on the same random cases and demands
//! identical results: the same `Ok`/`Err`, the same output bytes, and no write past the output.

use proptest::strategy::{Strategy, ValueTree};
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
use quadbev_core::Result;
use std::fmt::Debug;

/// Cases per kernel in the default test run.
pub const DEFAULT_CASES: u32 = 1000;
/// Cases per kernel in the ignored long run.
pub const LONG_CASES: u32 = 20_000;

/// Elements past the output slice that must stay untouched.
const GUARD: usize = 64;

/// `QUADBEV_SUITE_CASES` if set, else `default`.
pub fn cases(default: u32) -> u32 {
    std::env::var("QUADBEV_SUITE_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// One implementation of a kernel: a name and a function writing its output.
pub type Impl<C, T> = (&'static str, fn(&C, &mut [T]) -> Result<()>);

/// Checks every candidate against `reference` on `n_cases` cases drawn from `strategy`
/// (deterministic seed per kernel name, so a failure reproduces). `out_len` gives the output
/// length of a case; `fill` the value the output buffer starts with (the same for every
/// implementation, so elements a kernel must leave alone are compared too).
pub fn check_bit_exact<C, T, S>(
    kernel: &str,
    strategy: S,
    n_cases: u32,
    out_len: fn(&C) -> usize,
    fill: T,
    reference: Impl<C, T>,
    candidates: &[Impl<C, T>],
) where
    C: Debug,
    T: Copy + PartialEq + Debug,
    S: Strategy<Value = C>,
{
    let mut seed = [0u8; 32];
    for (i, b) in kernel.bytes().enumerate() {
        seed[i % 32] ^= b.wrapping_mul(31).wrapping_add(i as u8);
    }
    let config = Config {
        cases: n_cases,
        failure_persistence: None,
        ..Config::default()
    };
    let mut runner =
        TestRunner::new_with_rng(config, TestRng::from_seed(RngAlgorithm::ChaCha, &seed));
    for case_index in 0..n_cases {
        let tree = strategy
            .new_tree(&mut runner)
            .unwrap_or_else(|e| panic!("{kernel}: strategy failed: {e}"));
        let case = tree.current();
        let len = out_len(&case);
        let run = |f: fn(&C, &mut [T]) -> Result<()>| {
            let mut buf = vec![fill; len + GUARD];
            let r = f(&case, &mut buf[..len]);
            (r, buf)
        };
        let (want_r, want) = run(reference.1);
        for &(name, f) in candidates {
            let (got_r, got) = run(f);
            assert_eq!(
                got_r.is_ok(),
                want_r.is_ok(),
                "{kernel}/{name} case {case_index}: result {got_r:?} vs reference {want_r:?}\n{case:?}"
            );
            assert!(
                got[len..].iter().all(|v| *v == fill),
                "{kernel}/{name} case {case_index}: wrote past the output\n{case:?}"
            );
            if let Some(i) = (0..len).find(|&i| got[i] != want[i]) {
                panic!(
                    "{kernel}/{name} case {case_index}: element {i}: {:?} vs reference {:?}\n{case:?}",
                    got[i], want[i]
                );
            }
        }
    }
}
