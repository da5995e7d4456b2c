//! libFuzzer driver of [`quadbev_fuzz::targets::safetensors`]. Build and run with
//! `tools/fuzz.sh safetensors`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = quadbev_fuzz::targets::safetensors::run(data);
});
