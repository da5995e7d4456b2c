//! The comparison scripts' summary code (`tools/bench_summary.py`, used by
//! `tools/ort_conv_compare.py` and `tools/ort_model_compare.py`) under its unit tests
//! (`tools/test_bench_summary.py`): unavailable measurements print as such instead of dividing
//! by zero (the conv script crashed at its summary on CPUs without the VNNI paths), ratios,
//! the fastest configuration, the table layout. The Python of the venv made by
//! `tools/setup-venv.sh` (or `QUADBEV_PYTHON`); the summary needs no package.

use std::path::PathBuf;
use std::process::Command;

fn python() -> PathBuf {
    match std::env::var_os("QUADBEV_PYTHON") {
        Some(p) => PathBuf::from(p),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python"),
    }
}

#[test]
fn the_summary_code_of_the_comparison_scripts_passes_its_unit_tests() {
    let tools = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tools");
    let py = python();
    let out = Command::new(&py)
        .args(["-m", "unittest", "discover", "-v", "-s"])
        .arg(&tools)
        .args(["-p", "test_*.py"])
        .current_dir(&tools)
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .output()
        .unwrap_or_else(|e| panic!("cannot run {} ({e}): run tools/setup-venv.sh", py.display()));
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "the summary's unit tests failed:\n{log}"
    );
    // unittest says how many ran: make sure the discovery found the tests (an empty discovery
    // also exits 0).
    assert!(
        log.lines()
            .any(|l| l.starts_with("Ran ") && !l.starts_with("Ran 0 ")),
        "no summary test ran:\n{log}"
    );
}
