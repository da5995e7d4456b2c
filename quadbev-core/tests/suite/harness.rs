//! Runs a reference kernel and its optimized versions on the same random cases and demands
//! identical results: the same `Ok`/`Err`, the same output bytes, and no write past the output.
//!
//! The optimized versions come from the kernel table: [`table_candidates`] gives one per
//! implementation of a family that the compile target builds ([`Target::kernels`]), run
//! through a [`KernelTable`] with that entry, and reports the ones this CPU cannot run as
//! skipped (`skipped: CPU lacks AVX-512 VNNI`) instead of leaving them out silently.

use proptest::strategy::{Strategy, ValueTree};
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
use quadbev_core::kernels::table::{Family, Kernel, KernelTable, Target};
use quadbev_core::Result;
use std::fmt::Debug;
use std::io::Write;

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

/// What a [`Candidate`] runs: writes its output for a case.
pub type RunFn<C, T> = dyn Fn(&C, &mut [T]) -> Result<()>;

/// A candidate made at run time (e.g. one per kernel-table entry): a name and a closure
/// writing its output.
pub struct Candidate<C, T> {
    /// Printed in failures: `<kernel>/<name>`.
    pub name: String,
    /// Runs the candidate on a case.
    pub run: Box<RunFn<C, T>>,
}

impl<C: 'static, T: 'static> From<Impl<C, T>> for Candidate<C, T> {
    fn from((name, f): Impl<C, T>) -> Self {
        Self {
            name: name.to_string(),
            run: Box::new(f),
        }
    }
}

/// Why this build cannot run `k` here: the CPU lacks its features, or (the CPU has them)
/// quadbev-core was built without `std` and so without run-time detection.
pub fn unavailable_reason(k: Kernel) -> String {
    let feature = k.requires().unwrap_or("a feature");
    if cpu_has(k) {
        format!(
            "quadbev-core built without `std` (no run-time detection of {feature}; use \
             --features quadbev-core/std)"
        )
    } else {
        format!("CPU lacks {feature}")
    }
}

/// Whether the CPU itself has `k`'s features (the test's own detection, `std` on).
fn cpu_has(k: Kernel) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        match k {
            Kernel::Generic | Kernel::Portable => true,
            Kernel::Avx2 => std::is_x86_feature_detected!("avx2"),
            Kernel::AvxVnni => {
                std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("avxvnni")
            }
            Kernel::Avx512VnniU8S8 => {
                std::is_x86_feature_detected!("avx2")
                    && std::is_x86_feature_detected!("avx512f")
                    && std::is_x86_feature_detected!("avx512vnni")
            }
            // An Arm kernel; its suite runs on the target (tests/kernels_qemu.rs,
            // tools/aarch64_suite.sh).
            Kernel::Thumbv7emDsp | Kernel::Aarch64Neon | Kernel::Aarch64Dotprod => false,
        }
    }
    #[cfg(target_arch = "aarch64")]
    {
        match k {
            Kernel::Aarch64Neon => std::arch::is_aarch64_feature_detected!("neon"),
            Kernel::Aarch64Dotprod => {
                std::arch::is_aarch64_feature_detected!("neon")
                    && std::arch::is_aarch64_feature_detected!("dotprod")
            }
            _ => k.requires().is_none(),
        }
    }
    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    {
        k.requires().is_none()
    }
}

/// Reports that `kernel/name` is not checked here and why, on the test's stderr directly (so
/// that it shows in a plain `cargo test`, whose capture only takes `print!`/`eprint!`).
pub fn skipped(kernel: &str, name: &str, k: Kernel) {
    // One write per line, so that lines of parallel tests do not interleave.
    let line = format!("{kernel}/{name}: skipped: {}\n", unavailable_reason(k));
    let _ = std::io::stderr().write_all(line.as_bytes());
}

/// One candidate per implementation of `family` the compile target builds
/// (`table/<kernel>`, run as `run(&table, case, out)` with a portable table whose `family`
/// entry is that kernel), then `detect/<kernel>`, the table [`KernelTable::detect`] gives
/// (what the engine runs). The kernels this CPU cannot run are reported with [`skipped`].
pub fn table_candidates<C: 'static, T: 'static>(
    kernel: &str,
    family: Family,
    run: fn(&KernelTable, &C, &mut [T]) -> Result<()>,
) -> Vec<Candidate<C, T>> {
    let mut v = Vec::new();
    for &k in Target::current().kernels(family) {
        let name = format!("table/{}", k.name());
        if !k.available() {
            skipped(kernel, &name, k);
            continue;
        }
        let table = KernelTable::portable()
            .with(family, k)
            .expect("an available kernel of the family");
        v.push(Candidate {
            name,
            run: Box::new(move |c: &C, o: &mut [T]| run(&table, c, o)),
        });
    }
    let detected = KernelTable::detect();
    v.push(Candidate {
        name: format!("detect/{}", detected.kernel(family).name()),
        run: Box::new(move |c: &C, o: &mut [T]| run(&detected, c, o)),
    });
    v
}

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
    candidates: &[Candidate<C, T>],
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
        let run = |f: &dyn Fn(&C, &mut [T]) -> Result<()>| {
            let mut buf = vec![fill; len + GUARD];
            let r = f(&case, &mut buf[..len]);
            (r, buf)
        };
        let (want_r, want) = run(&reference.1);
        for cand in candidates {
            let name = &cand.name;
            let (got_r, got) = run(&*cand.run);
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
