//! libFuzzer driver of [`quadbev_fuzz::targets::decoders`]. Build and run with
//! `tools/fuzz.sh decoders`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = quadbev_fuzz::targets::decoders::run(data);
});
