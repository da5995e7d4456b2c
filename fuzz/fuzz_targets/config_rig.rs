//! libFuzzer driver of [`quadbev_fuzz::targets::config_rig`]. Build and run with
//! `tools/fuzz.sh config_rig`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = quadbev_fuzz::targets::config_rig::run(data);
});
