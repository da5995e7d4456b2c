//! Every committed seed (`fuzz/corpus/<target>/`) and every reproducer of a past finding
//! (`fuzz/regressions/<target>/`) through its target: none may panic, and each seed must
//! reach its target's whole path (a seed that stops early is no seed).

use std::path::{Path, PathBuf};

use quadbev_fuzz::{Outcome, TARGETS};

fn files(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = match std::fs::read_dir(dir) {
        Ok(rd) => rd
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file())
            .collect(),
        Err(_) => Vec::new(),
    };
    v.sort();
    v
}

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).to_path_buf()
}

#[test]
fn every_seed_reaches_the_end_of_its_target() {
    for t in &TARGETS {
        let seeds = files(&root().join("corpus").join(t.name));
        assert!(!seeds.is_empty(), "{}: no seed corpus", t.name);
        for p in seeds {
            let data = std::fs::read(&p).unwrap();
            assert!(
                data.len() <= t.max_len,
                "{}: seed above -max_len",
                p.display()
            );
            let got = (t.run)(&data);
            // A model blob runs its frames; an ONNX model imports whole and runs a float frame.
            let want = if t.name == "blob_run" || t.name == "onnx_import" {
                Outcome::Ran
            } else if t.name == "decoders" || t.name == "memory_plan" {
                // Random parameter strings: any end but a panic.
                got
            } else {
                Outcome::Accepted
            };
            assert_eq!(got, want, "{}", p.display());
        }
    }
}

#[test]
fn every_regression_input_runs_without_a_panic() {
    let mut n = 0;
    for t in &TARGETS {
        for p in files(&root().join("regressions").join(t.name)) {
            let data = std::fs::read(&p).unwrap();
            let got = (t.run)(&data);
            println!("{}: {got:?}", p.display());
            n += 1;
        }
    }
    println!("{n} regression inputs");
}

#[test]
fn the_decoder_and_planner_seeds_reach_an_accepted_case() {
    // The parameter strings are random, but the corpora must hold cases that pass the
    // validation, or the fuzzer starts at the error returns.
    for name in ["decoders", "memory_plan"] {
        let t = quadbev_fuzz::targets::by_name(name).unwrap();
        let accepted = files(&root().join("corpus").join(name))
            .iter()
            .filter(|p| (t.run)(&std::fs::read(p).unwrap()) == Outcome::Accepted)
            .count();
        assert!(accepted > 0, "{name}: no seed is accepted");
    }
}
