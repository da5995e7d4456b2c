//! `quadbev-host`: the std side of QuadBEV: float reference network, calibration,
//! quantization, blob writer, validation and the `quadbev` CLI.
#![deny(missing_docs)]

pub mod bev;
pub mod error;
pub mod float;
pub mod graph;
pub mod npy;
pub mod onnx;
pub mod outputs;
pub mod quantize;
pub mod rig;
pub mod scene;

pub use error::{Error, Result};
pub mod weights;

/// Writes `bytes` to `path` through a temporary file in the same directory and a rename, so
/// an error never leaves a half-written file behind.
pub fn write_atomically(path: &std::path::Path, bytes: &[u8]) -> Result<()> {
    let file_name = path
        .file_name()
        .ok_or_else(|| Error::invalid(format!("{}: not a file path", path.display())))?;
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(file_name);
    tmp_name.push(format!(".tmp{}", std::process::id()));
    let tmp = path.with_file_name(tmp_name);
    if let Err(e) = std::fs::write(&tmp, bytes) {
        let _ = std::fs::remove_file(&tmp);
        return Err(Error::io(&tmp, e));
    }
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        Error::io(path, e)
    })
}
