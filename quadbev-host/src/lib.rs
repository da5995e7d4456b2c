//! `quadbev-host`: the std side of QuadBEV: float reference network, calibration,
//! quantization, blob writer, validation and the `quadbev` CLI.
#![deny(missing_docs)]

pub mod bev;
pub mod blob;
pub mod demo;
pub mod error;
pub mod firmware_case;
pub mod float;
pub mod frames;
pub mod graph;
pub mod inspect;
pub mod int8;
pub mod npy;
pub mod onnx;
pub mod outputs;
pub mod pictures;
pub mod quantize;
pub mod rig;
pub mod scene;
pub mod validate;
pub mod weights;

pub use error::{Error, Result};

/// Distinguishes temporary files of concurrent writes within one process.
static TEMP_COUNTER: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

/// Writes `bytes` to `path` without ever leaving a half-written file there: the bytes go to a
/// fresh temporary file in the same directory, are flushed to disk, and the temporary is
/// renamed over `path` (atomic on one file system). On any failure the temporary is removed
/// and `path` is untouched.
pub fn write_atomically(path: &std::path::Path, bytes: &[u8]) -> Result<()> {
    let name = path
        .file_name()
        .ok_or_else(|| Error::invalid(format!("{}: not a file path", path.display())))?;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => std::path::Path::new("."),
    };
    let tmp = dir.join(format!(
        ".{}.tmp-{}-{}",
        name.to_string_lossy(),
        std::process::id(),
        TEMP_COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
    ));
    let written = (|| {
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)?;
        std::io::Write::write_all(&mut f, bytes)?;
        f.sync_all()?;
        drop(f);
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(Error::io(path, e));
    }
    Ok(())
}
