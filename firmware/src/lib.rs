//! The firmware's runner, shared by both binaries: the embedded case (blob, frames, generated
//! sizes from `QUADBEV_FW_CASE`), the warp grids of the history computed from the frames'
//! ego poses, the round-robin schedule, the core's frame decoder (digests of the outputs of
//! the heads that ran, their decode, each head's latest result, the report line), stack
//! painting and the instruction clock (per architecture: `arch/cortex_m.rs` for the
//! Cortex-M7 of `mps2-an500`, SysTick; `arch/aarch64.rs` for a Cortex-A of QEMU's `virt`, the
//! generic timer).
//!
//! Nothing here knows the model: which output feeds which decoder and with which settings is
//! the blob's Heads section (`quadbev_core::model::heads`), read and checked against the graph
//! at start-up; `generated.rs` only sizes the buffers. Report lines are the `Display` of
//! `quadbev_core::decode::frame::FrameReport`, which `quadbev_host::firmware_case::FrameReport`
//! parses; the host computes its reports with the same decoder.
#![no_std]

use core::fmt::Write;
use core::mem::{align_of, size_of};
use core::ptr::addr_of_mut;

use memory_plan::{Placement, Tensor};
use quadbev_core::bev::ego::{motion_grid_bytes, EgoPose};
use quadbev_core::decode::det::Box3d;
use quadbev_core::decode::frame::{self, DecodeBuffers, FrameDecoder, DECODE_REQUIRED};
use quadbev_core::decode::lane::Lane;
use quadbev_core::digest;
use quadbev_core::exec::{
    Engine, HeadMask, Input, Model, ModelStorage, OpEvent, OpKind, TensorEntry,
};
use quadbev_core::kernels::conv_layout::ConvLayout;
use quadbev_core::kernels::table::Family;
use quadbev_core::model::{Blob, Heads, LoadOptions};
use quadbev_core::Error;

/// The case's generated sizes (`generated.rs` of `QUADBEV_FW_CASE`).
#[allow(missing_docs, clippy::all)]
pub mod case {
    pub use quadbev_core::bev::ego::WarpGrid;
    include!(concat!(env!("QUADBEV_FW_CASE_DIR"), "/generated.rs"));
}

use case::*;

/// The model blob, at its alignment, in flash (PSRAM when blob and frames pass 3 MiB).
#[cfg_attr(quadbev_frames_psram, link_section = ".psram_data")]
static BLOB: QuadbevBlobAlign<[u8; QUADBEV_BLOB_BYTES]> = QuadbevBlobAlign(*include_bytes!(
    concat!(env!("QUADBEV_FW_CASE_DIR"), "/blob.qbev")
));

/// The frames: per frame every embedded graph input's little-endian bytes, in input order, then
/// the ego pose (`x`, `y`, `yaw`: little-endian `f32`).
#[cfg_attr(quadbev_frames_psram, link_section = ".psram_data")]
static FRAME_DATA: [u8; FRAMES * FRAME_BYTES] =
    *include_bytes!(concat!(env!("QUADBEV_FW_CASE_DIR"), "/frames.bin"));

/// Bytes of the memory plan's load-time records of `n` tensors (one [`Tensor`] and one
/// [`Placement`] each) with the slack to align them.
const fn load_records_bytes(n: usize) -> usize {
    n * (size_of::<Tensor>() + size_of::<Placement>()) + align_of::<Tensor>() + align_of::<Placement>()
}

/// The plan's load-time records are laid over the arena when it holds them: nothing is in the
/// arena before `Engine::new`, and the model keeps nothing of them (TFLite Micro's arena
/// holds its planner's scratch during allocation likewise). Saves `load_records_bytes` of RAM
/// (`tiny` streamed: 765 tensors, 33,660 bytes).
const LOAD_IN_ARENA: bool = load_records_bytes(QUADBEV_TENSORS) <= QUADBEV_ARENA_BYTES;

/// Static load records: only when the arena is too small to hold them.
const STATIC_LOAD_RECORDS: usize = if LOAD_IN_ARENA { 0 } else { QUADBEV_TENSORS };

/// Decoder and loader buffers (in `.bss`: every field starts as zero bytes).
struct Buffers {
    plan_placements: [Placement; STATIC_LOAD_RECORDS],
    load_order: [u16; QUADBEV_TENSORS],
    scratch: [i16; QUADBEV_SCRATCH_I16],
    boxes: heapless::Vec<Box3d, MAX_BOXES>,
    map_mask: [u8; MAP_CELLS],
    labels: [u16; LANE_CELLS],
    lanes: heapless::Vec<Lane<MAX_LANE_POINTS>, MAX_LANES>,
    voxels: [u8; OCC_VOXELS],
}

/// The memory plan's tensor records at load (their initial value is not all zero: `.data`).
static mut PLAN_TENSORS: [Tensor; STATIC_LOAD_RECORDS] =
    [Tensor::new(0, 1, 0, 0); STATIC_LOAD_RECORDS];

/// The model's checked tensor records, decoded once at load (`.data`).
static mut TENSOR_ENTRIES: [TensorEntry; QUADBEV_TENSORS] = [TensorEntry::EMPTY; QUADBEV_TENSORS];

static mut BUFFERS: Buffers = Buffers {
    plan_placements: [Placement { offset: 0, pool: 0 }; STATIC_LOAD_RECORDS],
    load_order: [0; QUADBEV_TENSORS],
    scratch: [0; QUADBEV_SCRATCH_I16],
    boxes: heapless::Vec::new(),
    map_mask: [0; MAP_CELLS],
    labels: [0; LANE_CELLS],
    lanes: heapless::Vec::new(),
    voxels: [0; OCC_VOXELS],
};

/// `n` initialised plan records and placements laid over the start of `arena` (aligned), or
/// `None` when they do not fit. They borrow the arena: it is usable again once they are dropped.
fn load_records_in(arena: &mut [i8], n: usize) -> Option<(&mut [Tensor], &mut [Placement])> {
    let base = arena.as_mut_ptr();
    let t_at = base.align_offset(align_of::<Tensor>());
    let t_end = t_at.checked_add(n.checked_mul(size_of::<Tensor>())?)?;
    let p_at = t_end.checked_add(base.wrapping_add(t_end).align_offset(align_of::<Placement>()))?;
    let p_end = p_at.checked_add(n.checked_mul(size_of::<Placement>())?)?;
    if p_end > arena.len() {
        return None;
    }
    // Safety: `[t_at, t_end)` and `[p_at, p_end)` lie inside `arena` (checked above), do not
    // overlap (`p_at >= t_end`), and are aligned for their types (`align_offset`). Every element
    // is written with a valid value before the slices are made, so they hold initialised
    // `Tensor`s and `Placement`s. The slices borrow `arena` mutably for their lifetime (the
    // signature ties them to it), so nothing else reads or writes those bytes meanwhile; after
    // them the bytes are plain `i8`s again (every bit pattern is a valid `i8`).
    unsafe {
        let t = base.add(t_at).cast::<Tensor>();
        let p = base.add(p_at).cast::<Placement>();
        for k in 0..n {
            t.add(k).write(Tensor::new(0, 1, 0, 0));
            p.add(k).write(Placement { offset: 0, pool: 0 });
        }
        Some((
            core::slice::from_raw_parts_mut(t, n),
            core::slice::from_raw_parts_mut(p, n),
        ))
    }
}

/// Writes one line to the host: semihosting text, or a defmt string with the `defmt` feature.
pub fn emit(line: &str) {
    #[cfg(feature = "defmt")]
    defmt::println!("{=str}", line);
    #[cfg(not(feature = "defmt"))]
    semihosting::println!("{}", line);
}

/// Writes `v`'s `Display` as one line, streamed (no buffer): semihosting text, or a defmt
/// message with the `defmt` feature.
pub fn emit_display(v: &impl core::fmt::Display) {
    #[cfg(feature = "defmt")]
    defmt::println!("{}", defmt::Display2Format(v));
    #[cfg(not(feature = "defmt"))]
    semihosting::println!("{}", v);
}

/// Emits a formatted line (at most 1024 bytes; a longer one is cut and marked).
#[macro_export]
macro_rules! report {
    ($($t:tt)*) => {{
        let mut s: heapless::String<1024> = heapless::String::new();
        if core::fmt::Write::write_fmt(&mut s, format_args!($($t)*)).is_err() {
            s.clear();
            let _ = core::fmt::Write::write_str(&mut s, "line too long");
        }
        $crate::emit(&s);
    }};
}

/// The schedule: detection every frame, map, lane and occupancy in rotation (the core's
/// `round_robin_schedule`, which the host's comparison runs too; the report carries the mask).
/// Built with `QUADBEV_FW_HEADS=all`: every head every frame (one frame then runs every
/// stage: `tools/stage_insns.sh` on the `paper` case).
pub fn schedule(k: u64) -> HeadMask {
    if cfg!(quadbev_fw_all_heads) {
        return HeadMask::ALL;
    }
    frame::round_robin_schedule(k)
}

// ---- stack painting and the instruction clock: per architecture ----

#[cfg_attr(target_arch = "arm", path = "arch/cortex_m.rs")]
#[cfg_attr(target_arch = "aarch64", path = "arch/aarch64.rs")]
mod arch;
pub use arch::ticks;
#[cfg(target_arch = "arm")]
pub use arch::{start_clock, systick_wrapped};

const PAINT: u32 = 0x5A5A_A5A5;

/// Paints the free stack region (from its lowest address to 256 bytes below the current stack
/// pointer) with a pattern; [`stack_peak`] later finds the lowest word overwritten.
#[inline(never)]
pub fn paint_stack() {
    let (lo, _) = arch::stack_bounds();
    let sp = arch::sp();
    let mut a = (lo + 3) & !3;
    while a + 4 <= sp.saturating_sub(256) {
        // Safety: [lo, sp - 256) is the unused part of the stack region (on the M7 the RAM
        // between the end of .bss and the live stack; no heap there, the heap variant's heap
        // is a .bss static): nothing else uses it.
        unsafe { core::ptr::write_volatile(a as *mut u32, PAINT) };
        a += 4;
    }
}

/// Bytes of stack used at the deepest point since [`paint_stack`]: top of the stack minus the
/// lowest overwritten word.
pub fn stack_peak() -> usize {
    let (lo, top) = arch::stack_bounds();
    let mut a = (lo + 3) & !3;
    while a < top {
        // Safety: reads of the stack region.
        let v = unsafe { core::ptr::read_volatile(a as *const u32) };
        if v != PAINT {
            break;
        }
        a += 4;
    }
    top - a
}

/// Bytes of the stack region (the stack's room).
pub fn stack_room() -> usize {
    let (lo, top) = arch::stack_bounds();
    top - lo
}

// ---- the run ----

/// What a run measured.
#[derive(Debug, Clone, Copy)]
pub struct RunSummary {
    /// Frames run.
    pub frames: usize,
    /// The largest SysTick ticks of one frame's engine run (inference only, no decode).
    pub infer_ticks_max: u64,
    /// SysTick ticks of all frames, inference and decode.
    pub total_ticks: u64,
}

/// The pose stored at `at` in a frame: three little-endian `f32`.
fn read_pose(frame: &[u8], at: usize) -> Result<EgoPose, Error> {
    let f = |i: usize| -> Result<f32, Error> {
        let b = frame
            .get(at + 4 * i..at + 4 * i + 4)
            .ok_or(Error::InvalidParameter("frame pose"))?;
        Ok(f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    };
    Ok(EgoPose {
        x: f(0)?,
        y: f(1)?,
        yaw: f(2)?,
    })
}

/// The frame decoder at the case's capacities.
type Decoder<'b> =
    FrameDecoder<'b, DET_TOP_K, LANE_CLUSTERS, MAX_BOXES, MAX_LANES, MAX_LANE_POINTS>;

/// Loads the blob and its Heads section, binds the model to `arena` (at least
/// `QUADBEV_ARENA_BYTES` bytes at `QUADBEV_ARENA_ALIGN`), runs every frame on the round-robin
/// schedule (the embedded inputs copied, the `HISTORY` warp grids computed from the poses,
/// both in place), decodes the heads that ran with the core's frame decoder (which keeps each
/// head's latest result) and reports one line per frame. Call once.
pub fn run(arena: &'static mut [i8]) -> Result<RunSummary, Error> {
    // Safety: `run` is called once from the entry point; nothing else takes these references.
    let (buf, plan_tensors, entries): (
        &'static mut Buffers,
        &'static mut [Tensor],
        &'static mut [TensorEntry],
    ) = unsafe {
        (
            &mut *addr_of_mut!(BUFFERS),
            &mut *addr_of_mut!(PLAN_TENSORS),
            &mut *addr_of_mut!(TENSOR_ENTRIES),
        )
    };
    let opts = LoadOptions {
        required: DECODE_REQUIRED,
        allow_trailing: false,
    };
    // Load time in SysTick ticks: the blob's checks (checksums, section table), then the
    // model's (Heads section, graph rules, op checks, schedule sweep, memory plan).
    let t_load = ticks();
    let blob = Blob::parse_with(&BLOB.0, &opts)?;
    let t_blob = ticks();
    let heads = Heads::from_blob(&blob)?;
    let storage = ModelStorage {
        tensors: entries,
        order: &mut buf.load_order,
    };
    let model = if LOAD_IN_ARENA {
        let (records, placements) = load_records_in(arena, QUADBEV_TENSORS).ok_or(
            Error::InvalidParameter("the plan's load records do not fit the arena"),
        )?;
        Model::from_blob(&blob, storage, records, placements)?
    } else {
        Model::from_blob(&blob, storage, plan_tensors, &mut buf.plan_placements)?
    };
    report!(
        "load_ticks blob={} model={}",
        t_blob - t_load,
        ticks() - t_blob
    );
    let mut decoder: Decoder<'_> = FrameDecoder::new(
        &heads,
        &model,
        DecodeBuffers {
            boxes: &mut buf.boxes,
            map_mask: &mut buf.map_mask,
            lane_labels: &mut buf.labels,
            lanes: &mut buf.lanes,
            voxels: &mut buf.voxels,
        },
    )?;
    let n_in = model.input_count();
    if n_in != INPUT_BYTES.len() + HISTORY {
        return Err(Error::InvalidParameter(
            "frame inputs differ from the graph's",
        ));
    }
    report!(
        "case={} arena={} scratch_i16={} blob={} frames={}",
        CASE_NAME,
        model.arena_bytes(),
        model.scratch_i16(),
        QUADBEV_BLOB_BYTES,
        FRAMES
    );
    let mut engine = Engine::new(model, arena, &mut buf.scratch)?;
    // `QUADBEV_FW_KERNELS=portable` at build time: the portable kernels only (the figures
    // before the Cortex-M DSP path, side by side on one case).
    #[cfg(quadbev_fw_portable)]
    engine.set_kernels(quadbev_core::kernels::table::KernelTable::portable());
    // SysTick ticks per op kind over all frames (index: the kind's byte).
    let mut kind_ticks = [0u64; 16];
    let mut op_t0 = 0u64;
    let mut infer_max = 0u64;
    // The poses of the previous frames, newest first; `seen` of them are valid.
    let mut history = [EgoPose::default(); HISTORY];
    let mut seen = 0usize;
    let t_all = ticks();
    for k in 0..FRAMES {
        let frame = FRAME_DATA
            .get(k * FRAME_BYTES..(k + 1) * FRAME_BYTES)
            .ok_or(Error::InvalidParameter("frame data"))?;
        // The inputs are written in place: the frame holds each input's bytes as they sit in
        // its tensor (an i32 grid little endian). An input the model reads in place
        // (`--images-in-place`) is read from the frame data in flash, as from a camera buffer.
        let mut inputs = [Input::InPlace; INPUT_BYTES.len() + HISTORY];
        let mut at = 0usize;
        for (i, &len) in INPUT_BYTES.iter().enumerate() {
            let src = frame
                .get(at..at + len)
                .ok_or(Error::InvalidParameter("frame input"))?;
            let m = engine.model();
            if m.tensor(m.input(i)?)?.external {
                if let Some(slot) = inputs.get_mut(i) {
                    *slot = Input::codes(src);
                }
                at += len;
                continue;
            }
            let dst = engine.input_mut(i)?;
            if dst.len() != len {
                return Err(Error::InvalidParameter("frame input length"));
            }
            for (d, s) in dst.iter_mut().zip(src) {
                *d = *s as i8;
            }
            at += len;
        }
        // The warp grids of the history from the poses, written into their input tensors:
        // slot h warps from the pose h frames back (the current one while there is none).
        let pose = read_pose(frame, at)?;
        let mut grids = digest::Fnv64::new();
        for h in 1..=HISTORY {
            let prev = if h <= seen { history[h - 1] } else { pose };
            let dst = engine.input_mut(INPUT_BYTES.len() + h - 1)?;
            motion_grid_bytes(&WARP_GRID, &prev, &pose, dst)?;
            grids.write_i8(dst);
        }
        // The host checks these bits against its own (`FirmwareCase::warp_digests`).
        report!("warp_grids={} digest={:016x}", k, grids.finish());
        for i in (1..HISTORY).rev() {
            history[i] = history[i - 1];
        }
        if let Some(newest) = history.first_mut() {
            *newest = pose;
        }
        seen = (seen + 1).min(HISTORY);
        let mask = schedule(k as u64);
        let t0 = ticks();
        let _stats = engine.run_frame_observed(&inputs, mask, &mut |e: OpEvent| {
            if !e.done {
                op_t0 = ticks();
            } else if let Some(t) = kind_ticks.get_mut(e.kind as usize) {
                let d = ticks() - op_t0;
                *t += d;
                // `QUADBEV_FW_OP_TICKS=1` at build time: one line per op run
                // (`tools/stage_insns.sh` sums them per stage).
                #[cfg(quadbev_fw_op_ticks)]
                report!("op_tick frame={} step={} ticks={}", k, e.step, d);
            }
        })?;
        let infer = ticks() - t0;
        infer_max = infer_max.max(infer);
        #[cfg(feature = "defmt")]
        defmt::info!("frame {}: {} mask {}", k, _stats, mask);
        let r = decoder.decode_frame(&engine, k as u64, mask)?;
        #[cfg(feature = "defmt")]
        {
            if let Some(st) = r.stats.det {
                defmt::info!("det: {}", st);
                if let Some(b) = decoder.boxes().first() {
                    defmt::info!("best box: {}", b);
                }
            }
            if let Some(st) = r.stats.map {
                defmt::info!("map: {}", st);
            }
            if let Some(st) = r.stats.lane {
                defmt::info!("lane: {}", st);
            }
            if let Some(st) = r.stats.occ {
                defmt::info!("occ: {}", st);
            }
        }
        // Streamed, not buffered: any number of outputs.
        emit_display(&r);
        report!("frame_ticks={} infer={} total={}", k, infer, ticks() - t0);
    }
    // One line: the conv kernels that ran, then the ticks of every op kind that ran.
    let mut line: heapless::String<512> = heapless::String::new();
    let k = engine.kernels();
    let _ = write!(
        line,
        "op_ticks conv={} depthwise={}",
        k.kernel(Family::Conv2d(ConvLayout::General)).name(),
        k.kernel(Family::Conv2d(ConvLayout::Depthwise)).name()
    );
    for kind in OpKind::ALL {
        if let Some(&t) = kind_ticks.get(kind as usize).filter(|&&t| t > 0) {
            let _ = write!(line, " {}={}", kind.name(), t);
        }
    }
    emit(&line);
    Ok(RunSummary {
        frames: FRAMES,
        infer_ticks_max: infer_max,
        total_ticks: ticks() - t_all,
    })
}

/// Reports an error and exits with code 2.
pub fn fail(e: Error) -> ! {
    #[cfg(feature = "defmt")]
    defmt::error!("engine error: {}", e);
    report!("error={:?}", e);
    semihosting::process::exit(2)
}

/// Exits with `code` through semihosting (QEMU's exit code).
pub fn exit(code: i32) -> ! {
    semihosting::process::exit(code)
}
