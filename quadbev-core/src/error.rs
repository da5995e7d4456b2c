//! The one error type of the core. Every fallible function returns it; nothing a caller or a
//! blob supplies makes the core panic.

use core::fmt;

/// What went wrong, with enough detail to find the offending parameter or buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum Error {
    /// A dimension that must be non-zero (channels, stride, kernel size, ...) is zero.
    ZeroDimension(&'static str),
    /// A slice's length does not match the shape it is declared with.
    BufferLength {
        /// Which buffer.
        what: &'static str,
        /// Length the shape requires.
        expected: usize,
        /// Length the caller gave.
        actual: usize,
    },
    /// Size or offset arithmetic overflowed.
    SizeOverflow(&'static str),
    /// A parameter is outside its valid range.
    InvalidParameter(&'static str),
    /// The shapes of two operands disagree.
    ShapeMismatch(&'static str),
    /// A real multiplier is negative, not finite, or too large for a Q31 significand with a
    /// shift in `[-31, 30]`.
    MultiplierOutOfRange,
    /// A model blob is shorter than its header or than the length it declares.
    BlobTruncated {
        /// Bytes the blob needs.
        needed: usize,
        /// Bytes given.
        len: usize,
    },
    /// The blob does not start with the magic `QBEV`.
    BlobBadMagic,
    /// The blob's major format version is not the one this reader supports.
    BlobVersion {
        /// Major version in the blob.
        found: u16,
        /// Major version this reader supports.
        supported: u16,
    },
    /// The blob's start address is not aligned as its sections require.
    BlobMisaligned {
        /// Required alignment of the blob's first byte, in bytes.
        required: usize,
    },
    /// A CRC-32 does not match: the blob is corrupted.
    BlobChecksum {
        /// Which part: `"header"`, `"section table"` or `"section"`.
        what: &'static str,
        /// The section kind (`0` for the header and the table).
        section_kind: u32,
    },
    /// A header field, the table's place or the padding is invalid.
    BlobLayout(&'static str),
    /// A section entry is invalid (bounds, alignment, overlap, duplicate, type) or its payload
    /// is malformed.
    BlobSection {
        /// The section kind.
        kind: u32,
        /// What is wrong.
        what: &'static str,
    },
    /// A section the reader requires is absent.
    BlobMissingSection {
        /// The section kind.
        kind: u32,
    },
    /// The blob's memory plan is rejected by `memory_plan::verify` (or is malformed as a
    /// planning problem).
    BlobPlan(memory_plan::Error),
    /// A buffer's start address is not aligned as required.
    Misaligned {
        /// Which buffer.
        what: &'static str,
        /// Required alignment in bytes.
        required: usize,
    },
    /// The Heads section ([`crate::model::heads`]) is malformed or does not fit the graph.
    BlobHeads {
        /// The record the error is in.
        at: crate::model::heads::HeadsPlace,
        /// What is wrong.
        what: &'static str,
    },
    /// An op of the graph breaks a load rule, or its kernel failed while running.
    Op {
        /// Schedule position of the op.
        index: usize,
        /// Its kind.
        kind: crate::exec::OpKind,
        /// What is wrong.
        cause: Cause,
    },
    /// A tensor record of the graph breaks a load rule.
    Tensor {
        /// Tensor index.
        index: usize,
        /// What is wrong.
        cause: Cause,
    },
}

/// The rule or failure behind an [`Error::Op`] or [`Error::Tensor`] (the located error's
/// leaf, without a place).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum Cause {
    /// A rule of the graph format is broken.
    Rule(&'static str),
    /// A dimension is zero.
    ZeroDimension(&'static str),
    /// A buffer's length is not the one its shape needs.
    BufferLength {
        /// Which buffer.
        what: &'static str,
        /// Length the shape requires.
        expected: usize,
        /// Length given.
        actual: usize,
    },
    /// Size arithmetic overflows.
    SizeOverflow(&'static str),
    /// A parameter is out of range.
    InvalidParameter(&'static str),
    /// Operand shapes disagree.
    ShapeMismatch(&'static str),
    /// A multiplier is outside the Q31 contract.
    MultiplierOutOfRange,
    /// A buffer is misaligned.
    Misaligned {
        /// Which buffer.
        what: &'static str,
        /// Required alignment in bytes.
        required: usize,
    },
    /// The memory-plan check failed.
    Plan(memory_plan::Error),
}

impl From<Error> for Cause {
    fn from(e: Error) -> Self {
        match e {
            Error::ZeroDimension(w) => Cause::ZeroDimension(w),
            Error::BufferLength {
                what,
                expected,
                actual,
            } => Cause::BufferLength {
                what,
                expected,
                actual,
            },
            Error::SizeOverflow(w) => Cause::SizeOverflow(w),
            Error::InvalidParameter(w) => Cause::InvalidParameter(w),
            Error::ShapeMismatch(w) => Cause::ShapeMismatch(w),
            Error::MultiplierOutOfRange => Cause::MultiplierOutOfRange,
            Error::Misaligned { what, required } => Cause::Misaligned { what, required },
            Error::BlobSection { what, .. } | Error::BlobLayout(what) => Cause::Rule(what),
            Error::Op { cause, .. } | Error::Tensor { cause, .. } => cause,
            Error::BlobPlan(e) => Cause::Plan(e),
            Error::BlobTruncated { .. } => Cause::Rule("blob truncated"),
            Error::BlobBadMagic => Cause::Rule("bad blob magic"),
            Error::BlobVersion { .. } => Cause::Rule("unsupported blob version"),
            Error::BlobMisaligned { .. } => Cause::Rule("blob misaligned"),
            Error::BlobChecksum { .. } => Cause::Rule("checksum mismatch"),
            Error::BlobMissingSection { .. } => Cause::Rule("missing section"),
            Error::BlobHeads { what, .. } => Cause::Rule(what),
        }
    }
}

impl fmt::Display for Cause {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Cause::Rule(w) => f.write_str(w),
            Cause::ZeroDimension(w) => write!(f, "{w} must not be zero"),
            Cause::BufferLength {
                what,
                expected,
                actual,
            } => write!(f, "{what}: expected length {expected}, got {actual}"),
            Cause::SizeOverflow(w) => write!(f, "size arithmetic overflows for {w}"),
            Cause::InvalidParameter(w) => write!(f, "invalid parameter: {w}"),
            Cause::ShapeMismatch(w) => write!(f, "shape mismatch: {w}"),
            Cause::MultiplierOutOfRange => f.write_str(
                "multiplier not a Q31 significand in [2^30, 2^31) (or 0) with shift in [-31, 30]",
            ),
            Cause::Misaligned { what, required } => {
                write!(f, "{what}: start address not aligned to {required} bytes")
            }
            Cause::Plan(e) => write!(f, "memory plan: {e}"),
        }
    }
}

impl Error {
    /// This error, placed at op `index` of kind `kind` (an error that already has a place
    /// keeps its cause).
    pub fn at_op(self, index: usize, kind: crate::exec::OpKind) -> Self {
        match self {
            Error::Op { .. } => self,
            e => Error::Op {
                index,
                kind,
                cause: e.into(),
            },
        }
    }

    /// This error, placed at tensor `index`.
    pub fn at_tensor(self, index: usize) -> Self {
        match self {
            Error::Op { .. } | Error::Tensor { .. } => self,
            e => Error::Tensor {
                index,
                cause: e.into(),
            },
        }
    }
}

/// Result with the core's [`Error`].
pub type Result<T> = core::result::Result<T, Error>;

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::ZeroDimension(what) => write!(f, "{what} must not be zero"),
            Error::BufferLength {
                what,
                expected,
                actual,
            } => write!(f, "{what}: expected {expected} elements, got {actual}"),
            Error::SizeOverflow(what) => write!(f, "size arithmetic overflows for {what}"),
            Error::InvalidParameter(what) => write!(f, "invalid parameter: {what}"),
            Error::ShapeMismatch(what) => write!(f, "shape mismatch: {what}"),
            Error::MultiplierOutOfRange => {
                write!(
                    f,
                    "real multiplier not representable as Q31 with shift in [-31, 30]"
                )
            }
            Error::BlobTruncated { needed, len } => {
                write!(f, "model blob truncated: needs {needed} bytes, has {len}")
            }
            Error::BlobBadMagic => write!(f, "not a model blob: magic is not QBEV"),
            Error::BlobVersion { found, supported } => write!(
                f,
                "model blob format version {found}.x, this reader supports {supported}.x"
            ),
            Error::BlobMisaligned { required } => {
                write!(f, "model blob start is not aligned to {required} bytes")
            }
            Error::BlobChecksum { what, section_kind } => {
                if *section_kind == 0 {
                    write!(f, "model blob {what} checksum mismatch (corrupted)")
                } else {
                    write!(
                        f,
                        "model blob {what} of kind {section_kind} ({}): checksum mismatch (corrupted)",
                        crate::model::format::kind_name(*section_kind)
                    )
                }
            }
            Error::BlobLayout(what) => write!(f, "model blob layout invalid: {what}"),
            Error::BlobSection { kind, what } => write!(
                f,
                "model blob section of kind {kind} ({}): {what}",
                crate::model::format::kind_name(*kind)
            ),
            Error::BlobMissingSection { kind } => write!(
                f,
                "model blob lacks required section of kind {kind} ({})",
                crate::model::format::kind_name(*kind)
            ),
            Error::BlobPlan(e) => write!(f, "model blob memory plan rejected: {e}"),
            Error::Misaligned { what, required } => {
                write!(f, "{what}: start address not aligned to {required} bytes")
            }
            Error::BlobHeads { at, what } => {
                write!(f, "model blob heads section, {at}: {what}")
            }
            Error::Op { index, kind, cause } => {
                write!(f, "op {index} ({}): {cause}", kind.name())
            }
            Error::Tensor { index, cause } => write!(f, "tensor {index}: {cause}"),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for Error {}

/// Checked product of sizes, naming what overflowed.
pub fn checked_product(dims: &[usize], what: &'static str) -> Result<usize> {
    dims.iter()
        .try_fold(1usize, |acc, &d| acc.checked_mul(d))
        .ok_or(Error::SizeOverflow(what))
}

/// Returns `Ok(())` when `actual == expected`, a [`Error::BufferLength`] otherwise.
pub fn check_len(what: &'static str, expected: usize, actual: usize) -> Result<()> {
    if expected == actual {
        Ok(())
    } else {
        Err(Error::BufferLength {
            what,
            expected,
            actual,
        })
    }
}
