//! Helpers the test files share (each includes this module with `mod common;`): the CLI's
//! here, hand-made graphs' in [`graph`].
#![allow(dead_code)] // each test file uses some of them

pub mod graph;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Runs the `quadbev` binary with `args`.
pub fn quadbev(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_quadbev"))
        .args(args)
        .output()
        .unwrap()
}

/// A fresh, empty temporary directory `qb-<prefix>-<name>-<pid>`.
pub fn temp_dir(prefix: &str, name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("qb-{prefix}-{name}-{}", std::process::id()));
    std::fs::remove_dir_all(&d).ok();
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The file names in `dir`, sorted.
pub fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .collect();
    v.sort();
    v
}
