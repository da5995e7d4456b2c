//! The host's error type: every failure the CLI can report, each naming what is wrong.

use std::fmt;
use std::path::PathBuf;

/// A host-side failure.
#[derive(Debug)]
pub enum Error {
    /// Reading or writing a file failed.
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A file was read but its contents are malformed (JSON, TOML, safetensors, PNG, ...).
    Format {
        /// The file (or a description of the input).
        what: String,
        /// What is wrong with it.
        msg: String,
    },
    /// A configuration, shape or argument is invalid.
    Invalid(String),
    /// The no_std core rejected something.
    Core(quadbev_core::Error),
    /// The core rejected a model blob (its bytes, not the caller): displayed once prefixed
    /// with "model blob" (the core's blob errors already start so).
    Blob(quadbev_core::Error),
}

/// Result with the host's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// An [`Error::Invalid`] from anything printable.
    pub fn invalid(msg: impl Into<String>) -> Self {
        Error::Invalid(msg.into())
    }

    /// An [`Error::Io`] for `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }

    /// An [`Error::Blob`]: `e` came from checking a model blob's bytes.
    pub fn blob(e: quadbev_core::Error) -> Self {
        Error::Blob(e)
    }

    /// An [`Error::Format`] for `what`.
    pub fn format(what: impl Into<String>, msg: impl fmt::Display) -> Self {
        Error::Format {
            what: what.into(),
            msg: msg.to_string(),
        }
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Io { path, source } => write!(f, "{}: {source}", path.display()),
            Error::Format { what, msg } => write!(f, "{what}: {msg}"),
            Error::Invalid(msg) => write!(f, "{msg}"),
            Error::Core(e) => write!(f, "{e}"),
            Error::Blob(e) => {
                let s = e.to_string();
                if s.starts_with("model blob") || s.starts_with("not a model blob") {
                    f.write_str(&s)
                } else {
                    write!(f, "model blob: {s}")
                }
            }
        }
    }
}

impl std::error::Error for Error {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Error::Io { source, .. } => Some(source),
            Error::Core(e) | Error::Blob(e) => Some(e),
            _ => None,
        }
    }
}

impl From<quadbev_core::Error> for Error {
    fn from(e: quadbev_core::Error) -> Self {
        Error::Core(e)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blob_errors_say_model_blob_once() {
        let e = Error::blob(quadbev_core::Error::BlobBadMagic).to_string();
        assert_eq!(e, "not a model blob: magic is not QBEV");
        let e = Error::blob(quadbev_core::Error::BlobTruncated { needed: 9, len: 3 }).to_string();
        assert_eq!(e, "model blob truncated: needs 9 bytes, has 3");
        let e = Error::blob(quadbev_core::Error::Tensor {
            index: 4,
            cause: quadbev_core::error::Cause::Rule("offset not aligned"),
        })
        .to_string();
        assert_eq!(e, "model blob: tensor 4: offset not aligned");
    }
}
