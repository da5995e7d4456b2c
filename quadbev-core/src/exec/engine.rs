//! The executor: runs a validated [`Model`] over a caller-provided arena, frame after frame,
//! without allocation and without panicking.

use core::ops::Range;

use super::graph::{Elem, Head, Model, TensorDesc, MAX_IO};
use super::op::{Op, OpKind};
use super::HeadMask;
use crate::error::{check_len, Error, Result};
use crate::kernels::table::KernelTable;

/// Which kernels an [`Engine`] calls.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ExecPath {
    /// The engine's kernel table ([`Engine::kernels`]; by default the fastest exact kernels of
    /// the CPU, [`KernelTable::detect`]: AVX-512 VNNI / AVX-VNNI / AVX2 on an x86-64 host, the
    /// portable optimized ones elsewhere).
    #[default]
    Dispatch,
    /// The plain reference kernels (slow, obviously correct; for tests).
    Reference,
}

/// One graph input's data for [`Engine::run_frame`].
#[derive(Debug, Clone, Copy)]
pub enum Input<'d> {
    /// Int8 (or u8 as bits) data, copied into the input tensor; for an external input (read
    /// in place, [`crate::exec::TensorDesc::external`]) read where it is during the frame,
    /// the only form such an input takes (camera pixels as their codes, `pixel - 128`).
    I8(&'d [i8]),
    /// 32-bit data (I16F16 grids as raw bits), written little endian into the input tensor.
    I32(&'d [i32]),
    /// Raw u8 pixels (interleaved channels, the input tensor's NHWC order) for an int8 input
    /// quantized with zero point -128 and scale 1: stored as `pixel - 128`.
    Pixels(&'d [u8]),
    /// Already written in place with [`Engine::input_mut`] (no copy).
    InPlace,
}

impl<'d> Input<'d> {
    /// [`Input::I8`] of int8 codes stored as bytes (a frame file, a camera buffer in flash or
    /// DMA memory): the same bits, no copy.
    pub fn codes(bytes: &'d [u8]) -> Self {
        Input::I8(bytemuck::cast_slice(bytes))
    }
}

/// An op starting or finishing, for [`Engine::run_frame_observed`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct OpEvent {
    /// Schedule position of the op.
    pub step: usize,
    /// Its kind.
    pub kind: OpKind,
    /// Its head.
    pub head: Head,
    /// `false` just before the op runs, `true` just after.
    pub done: bool,
}

/// What a frame did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct FrameStats {
    /// Ops run.
    pub ops_run: usize,
    /// Ops skipped by the head mask.
    pub ops_skipped: usize,
    /// Frames run since the history was last reset, this one included.
    pub frame: u64,
}

/// A model bound to its arena and conv scratch.
///
/// * `arena`: at least [`Model::arena_bytes`] bytes whose start is aligned to
///   [`Model::arena_align`]. It is `&mut [i8]` (the activations' type), so every tensor is a
///   plain sub-slice and no cast is needed; an argmax (u8) tensor holds its class indices as
///   the same bits.
/// * `scratch`: at least [`Model::scratch_i16`] `i16`s for the dispatch path's convolutions
///   (each conv packs its weights there for the path it runs and widens its input band; the
///   `u8 x s8` path views the same memory as bytes; see [`crate::exec`]). Any alignment.
///
/// Persistent tensors (the temporal history) hold real zero, i.e. their zero point, after
/// [`Engine::new`] and [`Engine::reset`]: the first frames rule of the float executor (a
/// history slot with no frame yet is all zeros).
#[derive(Debug)]
pub struct Engine<'m, 'a> {
    model: Model<'m>,
    arena: &'a mut [i8],
    scratch: &'a mut [i16],
    path: ExecPath,
    kernels: KernelTable,
    frames: u64,
    /// What the conv scratch holds packed (`None`: nothing known).
    packed: Option<super::op::PackKey>,
}

/// The arena split around one op's output: read-only views below and above it.
pub(crate) struct Around<'x> {
    lo: &'x [i8],
    hi: &'x [i8],
    hi_start: usize,
}

impl<'x> Around<'x> {
    fn get(&self, r: Range<usize>) -> Result<&'x [i8]> {
        let bad = Error::InvalidParameter("op input overlaps its output");
        if r.end <= self.lo.len() {
            self.lo.get(r).ok_or(bad)
        } else if r.start >= self.hi_start {
            self.hi
                .get(r.start - self.hi_start..r.end - self.hi_start)
                .ok_or(bad)
        } else {
            Err(bad)
        }
    }
}

fn split(arena: &mut [i8], out: Range<usize>) -> Result<(Around<'_>, &mut [i8])> {
    if out.start > out.end || out.end > arena.len() {
        return Err(Error::BufferLength {
            what: "arena",
            expected: out.end,
            actual: arena.len(),
        });
    }
    let (lo, rest) = arena.split_at_mut(out.start);
    let (o, hi) = rest.split_at_mut(out.end - out.start);
    Ok((
        Around {
            lo,
            hi,
            hi_start: out.end,
        },
        o,
    ))
}

/// The kernel the dispatch path runs for `op` on this CPU, by name (for reports such as
/// `quadbev inspect`): the entry of [`KernelTable::detect`] for the op's family
/// ([`super::dispatch::op_kernel_of`]).
pub fn kernel_name(m: &Model<'_>, op: &Op) -> Result<&'static str> {
    let (_, kernel) = super::dispatch::op_kernel_of(m, &KernelTable::detect(), op)?;
    Ok(kernel.name())
}

/// What an op's kernel call sees: the model, the arena split around its output, the conv
/// scratch and the kernel choice.
pub(crate) struct RunCtx<'r, 'm> {
    /// The model.
    pub model: Model<'m>,
    /// The arena below and above the output.
    pub ro: Around<'r>,
    /// The output tensor's bytes.
    pub out: &'r mut [i8],
    /// The conv scratch.
    pub scratch: &'r mut [i16],
    /// Run the reference kernels.
    pub reference: bool,
    /// Otherwise, the engine's kernel table.
    pub kernels: KernelTable,
    /// What the conv scratch holds packed; a convolution updates it.
    pub packed: &'r mut Option<super::op::PackKey>,
    /// The caller's bytes of each external graph input (by input position; empty for the
    /// others).
    pub external: &'r [&'r [i8]],
    /// The workers of a threaded run (`None`: the op runs on this thread alone).
    #[cfg(feature = "threads")]
    pub par: Option<super::threads::Par<'r>>,
}

impl<'r> RunCtx<'r, '_> {
    /// Input `k` of `op`: its record and bytes.
    pub fn input(&self, op: &Op, k: usize) -> Result<(TensorDesc, &'r [i8])> {
        let i = *op
            .input_list()
            .get(k)
            .ok_or(Error::InvalidParameter("op input index"))?;
        let t = self.model.tensor(i)?;
        if t.external {
            // Read in place from the caller's buffer (its length checked by run_frame).
            let k = self
                .model
                .input_position(i)?
                .ok_or(Error::InvalidParameter("external tensor not a graph input"))?;
            let d = self
                .external
                .get(k)
                .copied()
                .ok_or(Error::InvalidParameter("external input missing"))?;
            return Ok((t, d));
        }
        Ok((t, self.ro.get(t.range())?))
    }

    /// The output's record.
    pub fn output_desc(&self, op: &Op) -> Result<TensorDesc> {
        self.model.tensor(op.output)
    }
}

impl<'m, 'a> Engine<'m, 'a> {
    /// Binds `model` to `arena` and `scratch` (checked: too short is
    /// [`Error::BufferLength`] with the required length, a misaligned arena
    /// [`Error::Misaligned`] with the required alignment) and initializes the history.
    pub fn new(model: Model<'m>, arena: &'a mut [i8], scratch: &'a mut [i16]) -> Result<Self> {
        if arena.len() < model.arena_bytes() {
            return Err(Error::BufferLength {
                what: "arena bytes",
                expected: model.arena_bytes(),
                actual: arena.len(),
            });
        }
        let align = model.arena_align();
        if !(arena.as_ptr() as usize).is_multiple_of(align) {
            return Err(Error::Misaligned {
                what: "arena",
                required: align,
            });
        }
        if scratch.len() < model.scratch_i16() {
            return Err(Error::BufferLength {
                what: "conv scratch i16s",
                expected: model.scratch_i16(),
                actual: scratch.len(),
            });
        }
        let mut e = Self {
            model,
            arena,
            scratch,
            path: ExecPath::Dispatch,
            kernels: KernelTable::detect(),
            frames: 0,
            packed: None,
        };
        e.reset()?;
        Ok(e)
    }

    /// Starts a new sequence: every persistent tensor is set to its zero point (real 0).
    pub fn reset(&mut self) -> Result<()> {
        for i in 0..self.model.tensor_count() {
            let t = self.model.tensor(i)?;
            if t.persistent {
                let zp = t.zero_point as i8; // i8 zero points are in [-128, 127] (load rule)
                let fill = if t.elem == Elem::I8 { zp } else { 0 };
                self.arena
                    .get_mut(t.range())
                    .ok_or(Error::InvalidParameter("tensor outside the arena"))?
                    .fill(fill);
            }
        }
        self.frames = 0;
        Ok(())
    }

    /// Selects the kernels (default [`ExecPath::Dispatch`]).
    pub fn set_path(&mut self, path: ExecPath) {
        self.path = path;
    }

    /// The kernel table [`ExecPath::Dispatch`] runs ([`KernelTable::detect`] from
    /// [`Engine::new`] on).
    pub fn kernels(&self) -> &KernelTable {
        &self.kernels
    }

    /// Replaces the kernel table (e.g. [`KernelTable::portable`] to run the ECU's kernels on
    /// the host). Any table fits the model's conv scratch: its entries are paths of the compile
    /// target, all of which [`Model::scratch_i16`] counts.
    pub fn set_kernels(&mut self, kernels: KernelTable) {
        self.kernels = kernels;
        self.packed = None;
    }

    /// The model.
    pub fn model(&self) -> &Model<'m> {
        &self.model
    }

    /// Frames run since the last reset.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// The bytes of tensor `i` as they are now. After a frame: persistent tensors and the
    /// outputs of the heads that ran hold their values; another tensor holds its value if no
    /// later op reused its bytes (a keep-all plan keeps every one). A skipped op writes no byte,
    /// but a planner may give a skipped head's output the bytes of a running head's dead
    /// intermediate: read (decode) a head's outputs in the frame it ran.
    pub fn tensor(&self, i: usize) -> Result<&[i8]> {
        let t = self.model.tensor(i)?;
        self.arena
            .get(t.range())
            .ok_or(Error::InvalidParameter("tensor outside the arena"))
    }

    /// The bytes of graph input `k`, to be filled in place before [`Engine::run_frame`] with
    /// [`Input::InPlace`].
    pub fn input_mut(&mut self, k: usize) -> Result<&mut [i8]> {
        let t = self.model.tensor(self.model.input(k)?)?;
        if t.external {
            return Err(Error::InvalidParameter(
                "input read in place from the caller's buffer has no arena bytes",
            ));
        }
        self.arena
            .get_mut(t.range())
            .ok_or(Error::InvalidParameter("tensor outside the arena"))
    }

    /// The whole arena (for tests that check which bytes a frame wrote).
    pub fn arena(&self) -> &[i8] {
        self.arena
    }

    /// Runs one frame: writes `inputs` (one per graph input, in order), runs every op whose
    /// head is in `mask` (the shared extractor always runs) in schedule order, then the
    /// carries that advance the history.
    pub fn run_frame(&mut self, inputs: &[Input<'_>], mask: HeadMask) -> Result<FrameStats> {
        self.run_frame_observed(inputs, mask, &mut |_| {})
    }

    /// [`Engine::run_frame`], calling `observer` just before and just after every op that runs
    /// (per-op or per-stage timing and instruction counts; the observer sees no data).
    pub fn run_frame_observed(
        &mut self,
        inputs: &[Input<'_>],
        mask: HeadMask,
        observer: &mut dyn FnMut(OpEvent),
    ) -> Result<FrameStats> {
        self.run_frame_with(
            inputs,
            mask,
            observer,
            #[cfg(feature = "threads")]
            None,
        )
    }

    /// [`Engine::run_frame_observed`] with every heavy op split over `workers` (feature
    /// `threads`; see [`super::threads`]): the same bytes in every tensor for any thread count.
    /// `workers` must be built for this engine's model ([`super::threads::Workers::new`]).
    #[cfg(feature = "threads")]
    pub fn run_frame_threaded(
        &mut self,
        workers: &mut super::threads::Workers<'_>,
        inputs: &[Input<'_>],
        mask: HeadMask,
        observer: &mut dyn FnMut(OpEvent),
    ) -> Result<FrameStats> {
        self.run_frame_with(inputs, mask, observer, Some(workers))
    }

    fn run_frame_with(
        &mut self,
        inputs: &[Input<'_>],
        mask: HeadMask,
        observer: &mut dyn FnMut(OpEvent),
        #[cfg(feature = "threads")] mut workers: Option<&mut super::threads::Workers<'_>>,
    ) -> Result<FrameStats> {
        check_len("graph inputs", self.model.input_count(), inputs.len())?;
        let mut external: [&[i8]; MAX_IO] = [&[]; MAX_IO];
        for (k, input) in inputs.iter().enumerate() {
            let t = self.model.tensor(self.model.input(k)?)?;
            if t.external {
                let Input::I8(d) = *input else {
                    return Err(Error::InvalidParameter(
                        "an input read in place takes i8 data (pixels as pixel - 128)",
                    ));
                };
                check_len("graph input read in place", t.len, d.len())?;
                *external
                    .get_mut(k)
                    .ok_or(Error::InvalidParameter("more inputs than MAX_IO"))? = d;
                continue;
            }
            let dst = self
                .arena
                .get_mut(t.range())
                .ok_or(Error::InvalidParameter("tensor outside the arena"))?;
            match *input {
                Input::I8(d) => {
                    if t.elem == Elem::I32 {
                        return Err(Error::InvalidParameter("i8 data for an i32 input"));
                    }
                    check_len("graph input", dst.len(), d.len())?;
                    dst.copy_from_slice(d);
                }
                Input::I32(d) => {
                    if t.elem != Elem::I32 {
                        return Err(Error::InvalidParameter("i32 data for an 8-bit input"));
                    }
                    check_len("graph input bytes", dst.len(), d.len().saturating_mul(4))?;
                    for (c, v) in dst.chunks_exact_mut(4).zip(d) {
                        for (b, x) in c.iter_mut().zip(v.to_le_bytes()) {
                            *b = x as i8;
                        }
                    }
                }
                Input::Pixels(d) => {
                    if t.elem != Elem::I8 || t.zero_point != -128 {
                        return Err(Error::InvalidParameter(
                            "pixels for an input that is not i8 with zero point -128",
                        ));
                    }
                    check_len("graph input pixels", dst.len(), d.len())?;
                    for (o, &p) in dst.iter_mut().zip(d) {
                        *o = (p ^ 0x80) as i8;
                    }
                }
                Input::InPlace => {}
            }
        }
        let mut stats = FrameStats::default();
        for s in 0..self.model.op_count() {
            let op = self.model.op(s)?;
            if mask.runs(op.head) {
                let kind = op.kind();
                observer(OpEvent {
                    step: s,
                    kind,
                    head: op.head,
                    done: false,
                });
                self.run_op(
                    &op,
                    &external,
                    #[cfg(feature = "threads")]
                    workers.as_deref_mut(),
                )
                .map_err(|e| e.at_op(s, kind))?;
                observer(OpEvent {
                    step: s,
                    kind,
                    head: op.head,
                    done: true,
                });
                stats.ops_run += 1;
            } else {
                stats.ops_skipped += 1;
            }
        }
        for k in 0..self.model.carry_count() {
            let (dst, src) = self.model.carry(k)?;
            let (d, s) = (self.model.tensor(dst)?, self.model.tensor(src)?);
            let ok = d.len == s.len
                && s.range().end <= self.arena.len()
                && d.range().end <= self.arena.len();
            if !ok {
                return Err(Error::InvalidParameter("carry ranges"));
            }
            self.arena.copy_within(s.range(), d.offset);
        }
        self.frames = self.frames.saturating_add(1);
        stats.frame = self.frames;
        Ok(stats)
    }

    fn run_op(
        &mut self,
        op: &Op,
        external: &[&[i8]],
        #[cfg(feature = "threads")] workers: Option<&mut super::threads::Workers<'_>>,
    ) -> Result<()> {
        let y = self.model.tensor(op.output)?;
        let (ro, out) = split(self.arena, y.range())?;
        let mut ctx = RunCtx {
            model: self.model,
            ro,
            out,
            scratch: self.scratch,
            reference: self.path == ExecPath::Reference,
            kernels: self.kernels,
            packed: &mut self.packed,
            external,
            #[cfg(feature = "threads")]
            par: workers.map(|w| w.par()),
        };
        super::op::run(&mut ctx, op)
    }
}
