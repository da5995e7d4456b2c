//! libFuzzer driver of [`quadbev_fuzz::targets::host_model`], with the blob-aware mutator
//! ([`quadbev_fuzz::blob_mutate`]). Build and run with `tools/fuzz.sh host_model`.
#![no_main]

use libfuzzer_sys::{fuzz_mutator, fuzz_target, fuzzer_mutate};
use quadbev_fuzz::blob_mutate::{self, ByteMutator};

fuzz_target!(|data: &[u8]| {
    let _ = quadbev_fuzz::targets::host_model::run(data);
});

/// libFuzzer's own byte mutator, for the payloads.
struct LibFuzzer;

impl ByteMutator for LibFuzzer {
    fn mutate(&mut self, data: &mut Vec<u8>, max_len: usize) {
        // libFuzzer's mutator needs room for at least one byte.
        let cap = max_len.max(data.len());
        if cap == 0 {
            return;
        }
        let size = data.len();
        data.resize(cap, 0);
        let n = fuzzer_mutate(data, size, cap);
        data.truncate(n);
    }
}

fuzz_mutator!(|data: &mut [u8], size: usize, max_size: usize, seed: u32| {
    let out = blob_mutate::mutate(&data[..size], max_size, u64::from(seed), &mut LibFuzzer);
    let n = out.len().min(max_size).min(data.len());
    data[..n].copy_from_slice(&out[..n]);
    n
});
