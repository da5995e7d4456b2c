//! The INT8 executor: the graph of a model blob ([`graph`]) and the engine that runs it over a
//! caller-provided arena ([`engine`]), with a [`HeadMask`] choosing which heads run.
//!
//! # Memory on the ECU
//!
//! * **Weights stay in flash.** The Weights section is OHWI `i8` and is read in place by every
//!   kernel; nothing is copied at load. The optimized convolution wants its weights packed
//!   for its path ([`crate::kernels::conv_dispatch::ConvWeights`]): `i16` channel pairs on
//!   the portable / AVX2 / AVX-VNNI paths (twice the `i8` bytes), `s8` channel quads plus one
//!   `i32` correction per output channel on AVX-512 VNNI `u8 x s8`. Packing the whole model on
//!   the host into the blob would multiply its flash footprint, packing it into RAM at load
//!   would cost as much RAM. Instead each convolution packs its own weights, just before it
//!   runs, into the conv scratch region: RAM cost one layer's packed weights plus its widened
//!   input band, not the model's; time cost one pass over the layer's weights per frame,
//!   `1 / (output pixels)` of the layer's multiply-accumulates (0.14 % at 16 x 44, less on the
//!   BEV grid). The reference path needs no scratch.
//! * **Conv scratch** is one `&mut [i16]` given to [`Engine::new`], of [`Model::scratch_i16`]
//!   elements. Each convolution runs the path the engine's kernel table gives its layer
//!   ([`KernelTable::conv_path`]; [`KernelTable::detect`]: `u8 x s8` for non-depthwise layers
//!   on AVX-512 VNNI, else the best `i16` path; the portable one on the ECU) and carves what
//!   that path needs out of it, in safe code (`bytemuck` views):
//!   * `i16` paths: `[packed i16 weights][i16 input band (x - zp)]`;
//!   * `u8 x s8`: the same memory as bytes, `[0..=3 bytes to align][i32 corrections][i8
//!     weights][u8 input band (x + 128)]`.
//!
//!   The band gets the rest, so a larger scratch means more output rows per band. The size is
//!   the largest, over the model's convolutions and over every path the compile target builds
//!   and the layer may take on some CPU ([`Target::conv_candidates`]: on x86-64 all `i16`
//!   paths and `u8 x s8` for non-depthwise layers, the CPU being known at run time only; on
//!   every other target, the ECU's included, the portable path alone), of that path's storage
//!   plus a band of [`Model::conv_band_rows`] rows, in `i16`s (checked arithmetic). So the ECU
//!   reserves nothing for layouts it cannot run. The host computes another target's number
//!   with [`scratch_i16_for`] (the firmware constant `QUADBEV_SCRATCH_I16` is
//!   `scratch_i16_for(&model, Target::Portable)`).
//! * **Threads** (feature `threads`, host only): `threads::Workers` adds one conv scratch of
//!   [`Model::scratch_i16`] per worker beyond the first (`(threads - 1) x scratch_i16`, worker
//!   0 keeps the engine's); a convolution's weights are packed once, into worker 0's scratch,
//!   and shared.
//! * **Activations** live in the arena (`&mut [i8]`, the activations' own type, so tensors
//!   are plain sub-slices without any cast) at the offsets of the memory plan; the history
//!   (persistent tensors) keeps its bytes across frames. The arena size and alignment are the
//!   model's ([`Model::arena_bytes`], [`Model::arena_align`]).
//! * **Stack**: a convolution decodes its per-channel multipliers into a
//!   `[QuantizedMultiplier; MAX_CHANNELS]` (1,024 channels, 8 KiB: the paper backbone has 1,024); a resample decodes one grid row
//!   (`MAX_GRID_ROW` points, 2 KiB); an argmax uses a 256-byte buffer.
//!
//! # Load and run costs
//!
//! [`Model::parse`] checks every rule of [`graph`] and of each op's kind ([`op`]) in
//! `O((ops + tensors) log tensors)`: tensor records are decoded once into caller storage
//! ([`ModelStorage`]: one [`TensorEntry`] per tensor, plus a `u16` per tensor of load
//! scratch; on a Cortex-M7 an entry is 48 bytes), producers and last readers come from one
//! pass over the ops, and the no-overwrite rule from one sweep over the schedule (see
//! `graph::schedule`). Measured in `benches/exec.rs`. A run decodes each 104-byte op record
//! from flash into its typed [`Op`] (no re-validation: the kinds' checks ran at load; a BEV
//! pool's tables and a conv's multipliers are taken as the load checked them). Errors name the
//! op or tensor: [`crate::Error::Op`] (index, kind, rule) at load and for a kernel failing
//! at run, [`crate::Error::Tensor`] for a tensor record.
//!
//! # Frames and history
//!
//! After [`Engine::new`] or [`Engine::reset`] every persistent tensor holds its zero point,
//! i.e. real 0: the float executor's first-frames rule (a history slot with no frame yet is
//! all zeros, warped by an identity grid). At the end of each frame the graph's carries copy
//! the frame's BEV into the history (`prev.k <- prev.k-1`, ..., `prev.1 <- bev_curr`).
//!
//! [`Engine::new`]: engine::Engine::new
//! [`Engine::reset`]: engine::Engine::reset
//! [`Model::parse`]: graph::Model::parse
//! [`Model::scratch_i16`]: graph::Model::scratch_i16
//! [`Model::conv_band_rows`]: graph::Model::conv_band_rows
//! [`KernelTable::conv_path`]: crate::kernels::table::KernelTable::conv_path
//! [`KernelTable::detect`]: crate::kernels::table::KernelTable::detect
//! [`Target::conv_candidates`]: crate::kernels::table::Target::conv_candidates
//! [`Model::arena_bytes`]: graph::Model::arena_bytes
//! [`Model::arena_align`]: graph::Model::arena_align

pub mod blob;
pub mod dispatch;
pub mod engine;
pub mod graph;
pub mod op;
#[cfg(feature = "threads")]
pub mod threads;

pub use dispatch::{op_kernel, scratch_i16_for};
pub use engine::{Engine, ExecPath, FrameStats, Input, OpEvent};
pub use graph::{Head, Model, ModelStorage, Sections, StorageLen, TensorDesc, TensorEntry};
pub use op::{Op, OpKind, OpParams};

/// Which heads run in a frame (the shared extractor always runs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct HeadMask(u8);

impl HeadMask {
    /// 3D detection.
    pub const DET: Self = Self(1);
    /// Map segmentation.
    pub const MAP: Self = Self(2);
    /// Lane detection.
    pub const LANE: Self = Self(4);
    /// Occupancy.
    pub const OCC: Self = Self(8);
    /// Every head.
    pub const ALL: Self = Self(15);
    /// No head: the shared extractor only.
    pub const NONE: Self = Self(0);
    /// The heads in round-robin order.
    const ORDER: [Self; 4] = [Self::DET, Self::MAP, Self::LANE, Self::OCC];

    /// The mask from its bits (bit 0 det, 1 map, 2 lane, 3 occ); other bits are dropped.
    pub const fn from_bits(bits: u8) -> Self {
        Self(bits & 15)
    }

    /// The bits.
    pub const fn bits(self) -> u8 {
        self.0
    }

    /// Both masks' heads.
    pub const fn union(self, other: Self) -> Self {
        Self(self.0 | other.0)
    }

    /// Whether an op of `head` runs under this mask.
    pub const fn runs(self, head: Head) -> bool {
        match head {
            Head::Shared => true,
            Head::Det => self.0 & 1 != 0,
            Head::Map => self.0 & 2 != 0,
            Head::Lane => self.0 & 4 != 0,
            Head::Occ => self.0 & 8 != 0,
        }
    }

    /// Heads in the mask.
    pub const fn count(self) -> u32 {
        self.0.count_ones()
    }

    /// Round robin over the heads of `enabled`: frame `k` runs the `(k mod count)`-th of them
    /// (in the order det, map, lane, occ), so each head runs every `count` frames. An empty
    /// `enabled` gives [`HeadMask::NONE`].
    pub fn round_robin(enabled: Self, k: u64) -> Self {
        let n = u64::from(enabled.count());
        if n == 0 {
            return Self::NONE;
        }
        let mut want = k % n;
        for h in Self::ORDER {
            if enabled.0 & h.0 != 0 {
                if want == 0 {
                    return h;
                }
                want -= 1;
            }
        }
        Self::NONE
    }
}
