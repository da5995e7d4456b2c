//! The executor: runs a validated [`Model`] over a caller-provided arena, frame after frame,
//! without allocation and without panicking.

use core::ops::Range;

use super::graph::{Elem, Head, Model, TensorDesc};
use super::op::{Op, OpKind};
use super::HeadMask;
use crate::error::{check_len, Error, Result};
use crate::kernels::conv::ConvGeometry;
use crate::kernels::portable::conv::{
    conv_scratch_len, ConvLayout, ConvPackedLen, ConvPath, ConvScratch, ConvStorage, ConvWeights,
};

/// The optimized kernels of this target for the ops other than the convolution.
#[cfg(not(target_arch = "x86_64"))]
pub(crate) use crate::kernels::portable as fast;
/// The optimized kernels of this target for the ops other than the convolution.
#[cfg(target_arch = "x86_64")]
pub(crate) use crate::kernels::x86_64 as fast;

/// Which kernels an [`Engine`] calls.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ExecPath {
    /// The dispatch entry points (the fastest exact kernels of the CPU: AVX-512 VNNI / AVX-VNNI
    /// / AVX2 on an x86-64 host, the portable optimized ones elsewhere).
    #[default]
    Dispatch,
    /// The plain reference kernels (slow, obviously correct; for tests).
    Reference,
}

/// One graph input's data for [`Engine::run_frame`].
#[derive(Debug, Clone, Copy)]
pub enum Input<'d> {
    /// Int8 (or u8 as bits) data, copied into the input tensor.
    I8(&'d [i8]),
    /// 32-bit data (I16F16 grids as raw bits), written little endian into the input tensor.
    I32(&'d [i32]),
    /// Raw u8 pixels (interleaved channels, the input tensor's NHWC order) for an int8 input
    /// quantized with zero point -128 and scale 1: stored as `pixel - 128`.
    Pixels(&'d [u8]),
    /// Already written in place with [`Engine::input_mut`] (no copy).
    InPlace,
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
    frames: u64,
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

/// Bytes the `u8 x s8` carve may skip at the start of the scratch to align its `i32`s (the
/// scratch is `i16`-aligned, so at most 2 are skipped; 3 is the general bound).
const I32_ALIGN_SLACK: usize = 3;

/// The paths [`ConvPath::best_for`] may pick for `geom` on some CPU: every `i16` path, and
/// `u8 x s8` for a non-depthwise layer (it never runs depthwise ones).
pub(crate) fn dispatch_candidates(geom: &ConvGeometry) -> impl Iterator<Item = ConvPath> {
    let general = ConvLayout::of(geom) == ConvLayout::General;
    ConvPath::ALL
        .into_iter()
        .filter(move |p| p.packs_i16() || general)
}

/// `i16`s of engine scratch a conv of `geom` needs on `path` with `band_rows` output rows per
/// band: on an `i16` path its packed weights then its widened input band; on `u8 x s8` the
/// same bytes viewed as `u8`: up to [`I32_ALIGN_SLACK`] bytes to align, the `i32`
/// corrections, the `i8` weights, the `u8` band (rounded up to whole `i16`s). The same on
/// every target.
pub(crate) fn conv_scratch_i16s(
    geom: &ConvGeometry,
    path: ConvPath,
    band_rows: usize,
) -> Result<usize> {
    let over = Error::SizeOverflow("conv scratch");
    let packed = ConvWeights::packed_len(geom, path)?;
    let band = conv_scratch_len(geom, path, band_rows)?;
    if path.packs_i16() {
        return packed.i16s.checked_add(band.i16s).ok_or(over);
    }
    let bytes = packed
        .i32s
        .checked_mul(4)
        .and_then(|v| v.checked_add(I32_ALIGN_SLACK))
        .and_then(|v| v.checked_add(packed.i8s))
        .and_then(|v| v.checked_add(band.u8s))
        .ok_or(over)?;
    Ok(bytes.div_ceil(2))
}

/// Cuts the packing storage and the band scratch of a conv on `path` out of the engine's `i16`
/// scratch (layout of [`conv_scratch_i16s`]; the band gets every element left, so the kernel
/// runs as many rows per band as fit). Safe code: `bytemuck` views the `i16`s as bytes and
/// the 4-aligned part of them as `i32`s.
pub(crate) fn carve(
    scratch: &mut [i16],
    path: ConvPath,
    need: ConvPackedLen,
) -> Result<(ConvStorage<'_>, ConvScratch<'_>)> {
    let short = |expected: usize, actual: usize| Error::BufferLength {
        what: "conv scratch",
        expected,
        actual,
    };
    if path.packs_i16() {
        if need.i16s > scratch.len() {
            return Err(short(need.i16s, scratch.len()));
        }
        let (w, band) = scratch.split_at_mut(need.i16s);
        return Ok((
            ConvStorage {
                i16s: w,
                i8s: &mut [],
                i32s: &mut [],
            },
            ConvScratch {
                i16s: band,
                u8s: &mut [],
            },
        ));
    }
    let cast = |_| Error::InvalidParameter("conv scratch byte view");
    let bytes: &mut [u8] = bytemuck::try_cast_slice_mut(scratch).map_err(cast)?;
    let skip = (4 - (bytes.as_ptr() as usize) % 4) % 4;
    let corr_end = need
        .i32s
        .checked_mul(4)
        .and_then(|v| v.checked_add(skip))
        .ok_or(Error::SizeOverflow("conv scratch"))?;
    let w_end = corr_end
        .checked_add(need.i8s)
        .ok_or(Error::SizeOverflow("conv scratch"))?;
    if w_end > bytes.len() {
        return Err(short(w_end, bytes.len()));
    }
    let (head, rest) = bytes.split_at_mut(corr_end);
    let i32s: &mut [i32] =
        bytemuck::try_cast_slice_mut(&mut head[skip..]).map_err(|_| Error::Misaligned {
            what: "conv scratch i32s",
            required: 4,
        })?;
    let (w, band) = rest.split_at_mut(need.i8s);
    let i8s: &mut [i8] = bytemuck::try_cast_slice_mut(w).map_err(cast)?;
    Ok((
        ConvStorage {
            i16s: &mut [],
            i8s,
            i32s,
        },
        ConvScratch {
            i16s: &mut [],
            u8s: band,
        },
    ))
}

/// The kernel the dispatch path runs for `op` on this CPU, by name (for reports such as
/// `quadbev inspect`).
pub fn kernel_name(m: &Model<'_>, op: &Op) -> Result<&'static str> {
    use super::op::OpParams;
    let non_conv = if cfg!(target_arch = "x86_64") {
        "x86_64 dispatch"
    } else {
        "portable"
    };
    Ok(match &op.params {
        OpParams::Conv2d(c) => {
            let x = m.tensor(op.inputs[0])?;
            let y = m.tensor(op.output)?;
            let geom = c.kernel(x.zero_point).geometry(x.shape, y.shape)?;
            match ConvPath::best_for(&geom) {
                ConvPath::Portable => "conv portable",
                ConvPath::Avx2 => "conv avx2",
                ConvPath::AvxVnni => "conv avx-vnni",
                ConvPath::Avx512VnniU8S8 => "conv avx512-vnni u8s8",
            }
        }
        OpParams::TransposeConv2d(_) => non_conv,
        OpParams::Lut | OpParams::Concat | OpParams::AvgPool(_) | OpParams::Argmax(_) => "portable",
        OpParams::Upsample(u) if !u.bilinear => "portable",
        OpParams::Add(_)
        | OpParams::MaxPool(_)
        | OpParams::Upsample(_)
        | OpParams::Resample(_)
        | OpParams::Softmax(_)
        | OpParams::BevPool(_) => non_conv,
    })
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
}

impl<'r> RunCtx<'r, '_> {
    /// Input `k` of `op`: its record and bytes.
    pub fn input(&self, op: &Op, k: usize) -> Result<(TensorDesc, &'r [i8])> {
        let i = *op
            .input_list()
            .get(k)
            .ok_or(Error::InvalidParameter("op input index"))?;
        let t = self.model.tensor(i)?;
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
            frames: 0,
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
        check_len("graph inputs", self.model.input_count(), inputs.len())?;
        for (k, input) in inputs.iter().enumerate() {
            let t = self.model.tensor(self.model.input(k)?)?;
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
                self.run_op(&op).map_err(|e| e.at_op(s, kind))?;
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

    fn run_op(&mut self, op: &Op) -> Result<()> {
        let y = self.model.tensor(op.output)?;
        let (ro, out) = split(self.arena, y.range())?;
        let mut ctx = RunCtx {
            model: self.model,
            ro,
            out,
            scratch: self.scratch,
            reference: self.path == ExecPath::Reference,
        };
        super::op::run(&mut ctx, op)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixed_point::QuantizedMultiplier;
    use crate::fixed_point::Rounding;
    use crate::kernels::conv::{conv2d_reference, Conv2dParams, Padding};
    use crate::kernels::{portable, Clamp, Nhwc, Requant};

    /// A general (3 -> 20, 3x3, stride 2, padded) and a depthwise (5 channels) geometry with
    /// data, bias and requantization.
    fn cases() -> Vec<(Conv2dParams, Nhwc, usize)> {
        let general = Conv2dParams {
            stride_h: 2,
            stride_w: 2,
            padding: Padding {
                top: 1,
                bottom: 0,
                left: 2,
                right: 1,
            },
            input_zero_point: -3,
            ..Conv2dParams::square(3)
        };
        let depthwise = Conv2dParams {
            groups: 5,
            padding: Padding {
                top: 1,
                bottom: 1,
                left: 1,
                right: 1,
            },
            input_zero_point: 7,
            ..Conv2dParams::square(3)
        };
        vec![
            (general, Nhwc::new(1, 7, 6, 3), 20),
            (depthwise, Nhwc::new(1, 5, 4, 5), 5),
        ]
    }

    #[test]
    fn depthwise_layers_never_count_the_u8s8_path() {
        for (p, is, oc) in cases() {
            let os = p.output_shape(is, oc).unwrap();
            let g = p.geometry(is, os).unwrap();
            let got: Vec<_> = dispatch_candidates(&g).collect();
            let general = ConvLayout::of(&g) == ConvLayout::General;
            assert_eq!(got.contains(&ConvPath::Avx512VnniU8S8), general);
            assert_eq!(got.iter().filter(|p| p.packs_i16()).count(), 3);
            // What the dispatch picks on this CPU is always one of them.
            assert!(got.contains(&ConvPath::best_for(&g)));
        }
    }

    #[test]
    fn u8s8_can_need_more_scratch_than_the_i16_paths() {
        // 4 groups of 2 channels in and out: the i16 packing pads each group's 2 output
        // channels to a block of 8, the s8 one to 16 (plus one i32 correction per channel), so
        // the s8 storage is the larger one and the model's scratch must count it.
        let p = Conv2dParams {
            groups: 4,
            ..Conv2dParams::square(3)
        };
        let is = Nhwc::new(1, 6, 6, 8);
        let g = p.geometry(is, p.output_shape(is, 8).unwrap()).unwrap();
        assert_eq!(ConvLayout::of(&g), ConvLayout::General);
        let i16s = conv_scratch_i16s(&g, ConvPath::Portable, 1).unwrap();
        let u8s8 = conv_scratch_i16s(&g, ConvPath::Avx512VnniU8S8, 1).unwrap();
        // i16: 4 groups x 1 block x 9 taps x 1 pair x 16 = 576 weights, band 3 rows x 6 cols x
        // 8 channels = 144. u8s8: 4 x 1 x 9 x 1 quad x 64 = 2,304 bytes of weights, 4 x 16
        // corrections (256 bytes), band 3 x 6 x 4 x 4 = 288 bytes, 3 slack: 2,851 bytes.
        assert_eq!(i16s, 576 + 144);
        assert_eq!(u8s8, 2851usize.div_ceil(2));
        assert!(dispatch_candidates(&g).any(|p| p == ConvPath::Avx512VnniU8S8));
    }

    #[test]
    fn carved_scratch_runs_every_path_bit_exact_at_any_alignment() {
        for (p, is, oc) in cases() {
            let os = p.output_shape(is, oc).unwrap();
            let g = p.geometry(is, os).unwrap();
            let x: Vec<i8> = (0..g.input_len).map(|i| (i * 37 % 255) as i8).collect();
            let w: Vec<i8> = (0..g.weights_len)
                .map(|i| ((i * 53 % 255) as i32 - 127) as i8)
                .collect();
            let bias: Vec<i32> = (0..oc as i32).map(|i| i * 100 - 1000).collect();
            let m: Vec<_> = (0..oc)
                .map(|i| QuantizedMultiplier::from_real(0.001 * (i + 1) as f64).unwrap())
                .collect();
            let r = Requant {
                multipliers: &m,
                output_zero_point: 5,
                clamp: Clamp { min: -100, max: 90 },
                rounding: Rounding::Double,
            };
            let mut want = vec![0i8; g.output_len];
            conv2d_reference(&p, is, &x, &w, Some(&bias), &r, os, &mut want).unwrap();
            for path in dispatch_candidates(&g) {
                let need = ConvWeights::packed_len(&g, path).unwrap();
                let n = conv_scratch_i16s(&g, path, 1).unwrap();
                let mut buf = vec![0i16; n + 1];
                // Offsets 0 and 1 start the view at both residues mod 4 of an i16 address.
                for off in [0, 1] {
                    let s = &mut buf[off..off + n];
                    let (storage, band) = carve(s, path, need).unwrap();
                    assert_eq!(storage.i16s.len(), need.i16s, "{path:?}");
                    assert_eq!(storage.i8s.len(), need.i8s, "{path:?}");
                    assert_eq!(storage.i32s.len(), need.i32s, "{path:?}");
                    let sl = conv_scratch_len(&g, path, 1).unwrap();
                    assert!(band.i16s.len() >= sl.i16s && band.u8s.len() >= sl.u8s);
                    if !path.available() {
                        continue;
                    }
                    let wts = ConvWeights::pack(&g, path, &w, storage).unwrap();
                    let mut got = vec![0i8; g.output_len];
                    portable::conv::conv2d(is, &x, &wts, Some(&bias), &r, os, &mut got, band)
                        .unwrap();
                    assert_eq!(got, want, "{path:?} offset {off}");
                }
                // The storage alone, without room for the band, still carves (the conv then
                // errors); one element less than the storage does not.
                let store_i16s = if path.packs_i16() {
                    need.i16s
                } else {
                    (need.i32s * 4 + need.i8s + I32_ALIGN_SLACK).div_ceil(2)
                };
                assert!(carve(&mut buf[..store_i16s], path, need).is_ok());
                if path.packs_i16() {
                    assert!(matches!(
                        carve(&mut buf[..store_i16s - 1], path, need),
                        Err(Error::BufferLength { .. })
                    ));
                } else {
                    // Exactly the i32s and i8s, at a 4-aligned start and at a 2 mod 4 one
                    // (which needs 2 bytes more).
                    let exact = (need.i32s * 4 + need.i8s).div_ceil(2);
                    let aligned = (buf.as_ptr() as usize).is_multiple_of(4) as usize;
                    let (a, b) = (1 - aligned, aligned);
                    assert!(carve(&mut buf[a..a + exact], path, need).is_ok());
                    assert!(matches!(
                        carve(&mut buf[b..b + exact], path, need),
                        Err(Error::BufferLength { .. })
                    ));
                }
            }
        }
    }
}
