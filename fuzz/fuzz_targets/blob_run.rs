//! libFuzzer driver of [`quadbev_fuzz::targets::blob_run`], with the blob-aware mutator
//! ([`quadbev_fuzz::blob_mutate`]). Build and run with `tools/fuzz.sh blob_run`.
#![no_main]

use libfuzzer_sys::{fuzz_mutator, fuzz_target};

fuzz_target!(|data: &[u8]| {
    let _ = quadbev_fuzz::targets::blob_run::run(data);
});

fuzz_mutator!(|data: &mut [u8], size: usize, max_size: usize, seed: u32| {
    quadbev_fuzz::blob_mutate::libfuzzer_mutate(data, size, max_size, seed)
});
