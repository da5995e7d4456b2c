//! libFuzzer driver of [`quadbev_fuzz::targets::onnx_import`]. Build and run with
//! `tools/fuzz.sh onnx_import`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = quadbev_fuzz::targets::onnx_import::run(data);
});
