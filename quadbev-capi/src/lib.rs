//! `quadbev-capi`: the QuadBEV engine behind a C ABI, for ECU software in C and C++.
//!
//! A `no_std` static library (no allocation, no OS) with the header `include/quadbev.h`,
//! generated from this crate by cbindgen (`tests/header.rs` keeps it in step). Every function
//! has the prefix `qb_` and returns a `QbStatus` (`QB_OK` = 0); `qb_error_message` names
//! every code.
//!
//! # The calls
//!
//! 1. `qb_model_storage_size` then `qb_model_load`: the blob checked in place (every
//!    checksum and load rule of `quadbev-core`, in release builds too) over caller storage;
//!    the weights are read from the blob, never copied.
//! 2. `qb_model_requirements`: arena bytes and alignment, conv scratch bytes, engine-state
//!    bytes; then `qb_engine_init` over the caller's arena, scratch and state.
//! 3. Per frame: `qb_engine_set_pixels` / `qb_engine_set_input` and
//!    `qb_engine_set_ego_pose`; `qb_engine_run` with a head mask; `qb_engine_decode`
//!    (the frame report), then `qb_engine_boxes`, `qb_engine_lanes`,
//!    `qb_engine_map_cells`, `qb_engine_voxels` or `qb_engine_output` (raw head
//!    outputs by role).
//!
//! # No undefined behaviour from bad arguments
//!
//! Every pointer is checked for NULL and alignment, every length against what the model
//! needs, every region against the others for overlap, every index, role, head and mask
//! against the model, before any becomes a Rust reference. Handles point into caller
//! storage and carry a magic, an ABI version and their own address: storage that was never
//! initialised (a zeroed static or stale bytes), a released handle, a moved or copied state,
//! or a model handle passed as an engine is `QB_ERR_BAD_HANDLE`, not undefined
//! behaviour. What cannot be checked is the caller's contract, stated per function: a
//! non-NULL pointer points to the memory it claims, which stays valid while a handle uses it.
//!
//! # No panic across the boundary
//!
//! `no_std` has no `catch_unwind`, and a staticlib cannot impose `panic = "abort"` on its
//! user; so nothing in the call path may panic, by design: the core returns every failure as
//! an `Error` value (its house rule: no panics, index-out-of-bounds or overflow on any
//! input), and this crate denies `clippy::indexing_slicing`, `clippy::arithmetic_side_effects`,
//! `unwrap`, `expect` and `panic!`. Should a panic still happen, it does not unwind into C: on
//! a hosted target an `extern "C"` function that panics aborts the process (Rust >= 1.81); on
//! bare metal the handler below executes a permanently undefined instruction (`udf`), which
//! the integrator's HardFault handler (Cortex-M) or synchronous exception vector (AArch64)
//! sees.
//!
//! # Memory
//!
//! Caller memory only (`layout` gives the formulas): the blob (flash, read in place), model
//! storage, arena, conv scratch and engine state. Stack: the core's (a convolution's
//! multipliers, 8 KiB) plus the decoder's top-K candidates of `QB_MAX_TOP_K` entries.
//!
//! # Thread safety
//!
//! No global state. A handle is used by one thread at a time; engines over one model may
//! run on different threads (the model is read-only while engines use it); binding and
//! releasing engines of a model must not race with each other. Each function says which.
#![no_std]
#![deny(missing_docs)]
#![deny(unsafe_op_in_unsafe_fn)]
#![deny(clippy::undocumented_unsafe_blocks)]
#![deny(clippy::indexing_slicing)]
#![deny(clippy::arithmetic_side_effects)]
#![deny(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

// On a hosted target the library links Rust's std for its panic runtime only; no std API
// is called.
#[cfg(not(target_os = "none"))]
extern crate std;

pub mod decode;
pub mod engine;
pub mod error;
pub mod layout;
pub mod model;
mod ptr;

pub use decode::*;
pub use engine::*;
pub use error::{qb_error_message, QbStatus};
pub use layout::*;
pub use model::*;

/// Version of this ABI: structs, handles and codes (part of every handle).
pub const QB_ABI_VERSION: u32 = 1;

/// `QB_ABI_VERSION` of the linked library (compare with the header's).
///
/// Thread safety: reentrant.
#[no_mangle]
pub extern "C" fn qb_abi_version() -> u32 {
    QB_ABI_VERSION
}

/// Bare metal: a panic (which the design rules out) traps on an undefined instruction.
#[cfg(all(target_os = "none", not(test)))]
#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    loop {
        #[cfg(any(target_arch = "arm", target_arch = "aarch64"))]
        // Safety: `udf` only raises the undefined-instruction exception; it touches no
        // memory.
        unsafe {
            core::arch::asm!("udf #0", options(nomem, nostack));
        }
        core::hint::spin_loop();
    }
}
