//! libFuzzer driver of [`quadbev_fuzz::targets::memory_plan`]. Build and run with
//! `tools/fuzz.sh memory_plan`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = quadbev_fuzz::targets::memory_plan::run(data);
});
