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
