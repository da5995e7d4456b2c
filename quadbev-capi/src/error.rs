//! Status codes: every `qb_` function returns a `QbStatus`; `qb_error_message` names each.
//!
//! The core's `Error` is mapped to a code by what the integrator can do about it (fix a
//! pointer, give more memory, ship another blob); the detail of a core error is dropped at the
//! boundary (a static message per code, no formatting, no allocation).

use core::ffi::c_char;

use quadbev_core::Error;

/// Result of every `qb_` call (`QB_OK` is 0; every other value is an error).
#[repr(i32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QbStatus {
    /// Success.
    QbOk = 0,
    /// A required pointer argument is NULL.
    QbErrNullPointer = 1,
    /// A pointer is not aligned as the call requires (the state, arena or scratch alignment).
    QbErrMisaligned = 2,
    /// A caller buffer or storage is smaller than required (the call's doc says which).
    QbErrBufferTooSmall = 3,
    /// The handle is not an initialised, live object of the expected kind (never
    /// initialised, released, moved or copied, or another kind's storage).
    QbErrBadHandle = 4,
    /// Two caller regions that must be distinct overlap (blob, storage, state, arena, scratch).
    QbErrOverlap = 5,
    /// The blob is truncated, has a bad magic, a bad checksum or a bad layout (corrupted).
    QbErrBlobCorrupt = 6,
    /// The blob's major format version is not the one this library reads.
    QbErrBlobVersion = 7,
    /// The blob's start address is not aligned as its sections require.
    QbErrBlobMisaligned = 8,
    /// The blob is intact but its model breaks a rule (graph, op, tensor, memory plan,
    /// Heads section, a missing section).
    QbErrModelInvalid = 9,
    /// An argument is out of range (index, role, head, mask bits, pose, warp config).
    QbErrInvalidArgument = 10,
    /// The model needs more than this library's fixed capacities (boxes, lanes, top-K).
    QbErrCapacity = 11,
    /// No frame has run since the engine was initialised or reset.
    QbErrNoFrame = 12,
    /// The output's head did not run in the last frame (its bytes are not valid).
    QbErrHeadNotRun = 13,
    /// The model still has engines bound to it.
    QbErrBusy = 14,
    /// The engine failed while running a frame (an input of the wrong length or kind, or a
    /// kernel error); the engine stays usable.
    QbErrRun = 15,
    /// `qb_engine_set_ego_pose` on an engine initialised without a warp configuration.
    QbErrNoWarp = 16,
    /// Size arithmetic overflowed (a size does not fit `size_t`).
    QbErrSizeOverflow = 17,
}

/// Every code, in value order (the header test and the message table walk it).
pub const ALL_STATUS: [QbStatus; 18] = [
    QbStatus::QbOk,
    QbStatus::QbErrNullPointer,
    QbStatus::QbErrMisaligned,
    QbStatus::QbErrBufferTooSmall,
    QbStatus::QbErrBadHandle,
    QbStatus::QbErrOverlap,
    QbStatus::QbErrBlobCorrupt,
    QbStatus::QbErrBlobVersion,
    QbStatus::QbErrBlobMisaligned,
    QbStatus::QbErrModelInvalid,
    QbStatus::QbErrInvalidArgument,
    QbStatus::QbErrCapacity,
    QbStatus::QbErrNoFrame,
    QbStatus::QbErrHeadNotRun,
    QbStatus::QbErrBusy,
    QbStatus::QbErrRun,
    QbStatus::QbErrNoWarp,
    QbStatus::QbErrSizeOverflow,
];

impl QbStatus {
    /// The code's message, NUL-terminated (a `'static` C string).
    pub const fn message(self) -> &'static core::ffi::CStr {
        match self {
            QbStatus::QbOk => c"ok",
            QbStatus::QbErrNullPointer => c"a required pointer argument is NULL",
            QbStatus::QbErrMisaligned => c"a pointer is not aligned as required",
            QbStatus::QbErrBufferTooSmall => c"a buffer or storage is smaller than required",
            QbStatus::QbErrBadHandle => {
                c"the handle is not an initialised, live object of the expected kind"
            }
            QbStatus::QbErrOverlap => c"two caller memory regions overlap",
            QbStatus::QbErrBlobCorrupt => {
                c"the model blob is corrupted (truncated, bad magic, checksum or layout)"
            }
            QbStatus::QbErrBlobVersion => c"the model blob's format version is not supported",
            QbStatus::QbErrBlobMisaligned => c"the model blob's start address is misaligned",
            QbStatus::QbErrModelInvalid => c"the model in the blob breaks a load rule",
            QbStatus::QbErrInvalidArgument => c"an argument is out of range",
            QbStatus::QbErrCapacity => {
                c"the model needs more than the library's fixed decoder capacities"
            }
            QbStatus::QbErrNoFrame => c"no frame has run since init or reset",
            QbStatus::QbErrHeadNotRun => c"the output's head did not run in the last frame",
            QbStatus::QbErrBusy => c"the model still has engines bound to it",
            QbStatus::QbErrRun => c"running the frame failed",
            QbStatus::QbErrNoWarp => c"the engine has no warp configuration for ego poses",
            QbStatus::QbErrSizeOverflow => c"a size does not fit size_t",
        }
    }
}

/// The message of an unknown code.
const UNKNOWN: &core::ffi::CStr = c"unknown status code";

/// A static, NUL-terminated English message for `code` (any value: an unknown code gets
/// "unknown status code"). Never NULL; the string must not be freed or written.
///
/// Thread safety: reentrant (reads constant data only).
#[no_mangle]
pub extern "C" fn qb_error_message(code: i32) -> *const c_char {
    let msg = ALL_STATUS
        .iter()
        .find(|s| **s as i32 == code)
        .map_or(UNKNOWN, |s| s.message());
    msg.as_ptr()
}

/// The status of a core error met while loading or checking a blob.
pub(crate) fn load_status(e: Error) -> QbStatus {
    match e {
        Error::BlobTruncated { .. }
        | Error::BlobBadMagic
        | Error::BlobChecksum { .. }
        | Error::BlobLayout(_) => QbStatus::QbErrBlobCorrupt,
        Error::BlobVersion { .. } => QbStatus::QbErrBlobVersion,
        Error::BlobMisaligned { .. } => QbStatus::QbErrBlobMisaligned,
        Error::SizeOverflow(_) => QbStatus::QbErrSizeOverflow,
        _ => QbStatus::QbErrModelInvalid,
    }
}

/// The status of a core error met while binding or running an engine.
pub(crate) fn run_status(e: Error) -> QbStatus {
    match e {
        Error::BufferLength { .. } => QbStatus::QbErrBufferTooSmall,
        Error::Misaligned { .. } => QbStatus::QbErrMisaligned,
        Error::SizeOverflow(_) => QbStatus::QbErrSizeOverflow,
        _ => QbStatus::QbErrRun,
    }
}

/// `Ok` or the status, for `?` inside the `qb_` functions.
pub(crate) type QbResult<T> = Result<T, QbStatus>;

/// The status of a finished call.
pub(crate) fn status(r: QbResult<()>) -> QbStatus {
    match r {
        Ok(()) => QbStatus::QbOk,
        Err(s) => s,
    }
}
