//! Writes an INT8 graph into the executor's section payloads (the encoding is documented in
//! `quadbev_core::exec::graph`): [`GraphBuilder`] collects tensors, ops (in schedule order),
//! weights and quantization parameters, plans the arena with `memory-plan` and produces the
//! Graph, Tensors, Weights, Biases, QuantParams, Luts, Resample and MemoryPlan sections (or a
//! whole blob). Used by the tests today and by the quantizer next.

use memory_plan::{Options, Placement, Pool, Problem, Tensor};
use quadbev_core::bev::BevPoolParams;
use quadbev_core::exec::graph::{
    Elem, Head, GRAPH_MAGIC, GRAPH_VERSION, MAX_OP_INPUTS, TENSOR_RECORD_LEN,
};
use quadbev_core::exec::op::{
    AddOp, ArgmaxOp, BevPoolOp, ConvArgmaxOp, ConvOp, DataRef, Op, OpKind, OpParams, PoolOp,
    ResampleOp, TransposeConvOp, UpsampleOp,
};
use quadbev_core::fixed_point::{QuantizedMultiplier, Rounding};
use quadbev_core::kernels::add::AddParams;
use quadbev_core::kernels::concat::ConcatRequant;
use quadbev_core::kernels::conv::Conv2dParams;
use quadbev_core::kernels::pool::PoolParams;
use quadbev_core::kernels::resample::ResampleParams;
use quadbev_core::kernels::softmax::SoftmaxParams;
use quadbev_core::kernels::transpose_conv::TransposeConv2dParams;
use quadbev_core::kernels::{Clamp, Nhwc};
use quadbev_core::model::SectionKind;

use super::BlobWriter;
use crate::bev::CoreTables;
use crate::error::{Error, Result};

/// Random moves of the planner's local search over the order ([`Options::search_evaluations`],
/// default 300). The camera-streamed graphs have four times the tensors of the batched ones;
/// at 300 moves the planner ended above their lower bound (`quadbev plan`, AMD EPYC:
/// `paper --schedule streamed --occ-classes --images-in-place` 22,980,992 bytes = 1.059x,
/// `tiny --schedule streamed` 417,792 = 1.019x); at 1,000 they are 21,694,848 = 1.000x and
/// 410,624 = 1.002x, for 0.6 and 0.8 s more planning (2.15 -> 2.74 s and 0.65 -> 1.48 s for
/// the whole command). The batched plans were at the bound already and stay there.
pub const PLAN_SEARCH_EVALUATIONS: u32 = 1000;

/// The planner's options for a graph's arena.
pub fn plan_options() -> Options {
    Options {
        search_evaluations: PLAN_SEARCH_EVALUATIONS,
        ..Options::default()
    }
}

/// One tensor of a [`GraphBuilder`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TensorSpec {
    /// Shape.
    pub shape: Nhwc,
    /// Element type.
    pub elem: Elem,
    /// Scale.
    pub scale: f32,
    /// Zero point.
    pub zero_point: i32,
    /// Temporal history.
    pub persistent: bool,
    /// A graph input read in place from the caller's buffer (no arena bytes; the core's
    /// `TensorDesc::external`).
    pub external: bool,
}

impl OpSpec {
    /// The kind.
    pub fn kind(&self) -> OpKind {
        self.params.kind()
    }
}

impl TensorSpec {
    /// Bytes of the tensor.
    pub fn bytes(&self) -> usize {
        self.shape.n * self.shape.h * self.shape.w * self.shape.c * self.elem.size()
    }
}

/// One op of a [`GraphBuilder`] as it will be encoded (public so that tests can corrupt it).
/// The parameters are the core's typed definition ([`OpParams`]), encoded by the core's
/// [`Op::encode_record`]: the writer and the reader share one definition.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OpSpec {
    /// Head.
    pub head: Head,
    /// Inputs.
    pub inputs: Vec<usize>,
    /// Output.
    pub output: usize,
    /// Parameters (their variant is the kind).
    pub params: OpParams,
    /// Weights `(offset, len)`.
    pub weights: (usize, usize),
    /// Bias `(offset, len)`.
    pub bias: (usize, usize),
    /// Quant `(offset, len)`.
    pub quant: (usize, usize),
    /// Aux `(offset, len)`.
    pub aux: (usize, usize),
}

/// Where a resample takes its grid from.
#[derive(Debug, Clone, Copy)]
pub enum GridSource<'g> {
    /// A graph tensor (i32, `n x oh x ow x 2`), e.g. the per-frame ego-motion warp grid.
    Tensor(usize),
    /// A static grid stored in the Resample section: `[x, y]` I16F16 raw bits per point.
    Static(&'g [[i32; 2]]),
}

/// The section payloads of a graph.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct GraphPayloads {
    /// Graph section.
    pub graph: Vec<u8>,
    /// Tensors section.
    pub tensors: Vec<u8>,
    /// Weights.
    pub weights: Vec<i8>,
    /// Biases.
    pub biases: Vec<i32>,
    /// QuantParams.
    pub quant: Vec<i32>,
    /// Luts.
    pub luts: Vec<i8>,
    /// Resample grids.
    pub resample: Vec<i32>,
    /// BEV pooling tables (bytes, each op's tables at a multiple of 4).
    pub bev_tables: Vec<u8>,
}

impl GraphPayloads {
    /// QuantParams as little-endian bytes.
    pub fn quant_bytes(&self) -> Vec<u8> {
        super::encode_le(&self.quant)
    }

    /// Resample as little-endian bytes.
    pub fn resample_bytes(&self) -> Vec<u8> {
        super::encode_le(&self.resample)
    }
}

/// A memory plan of a graph: one pool, the placements and the planner's figures.
#[derive(Debug, Clone)]
pub struct GraphPlan {
    /// The planning problem's tensors (same indices as the graph's).
    pub tensors: Vec<Tensor>,
    /// Placements.
    pub placements: Vec<Placement>,
    /// Arena bytes of the plan.
    pub arena_bytes: usize,
    /// Lower bound (peak of live bytes).
    pub lower_bound: usize,
}

/// Collects an INT8 graph (see the module doc).
#[derive(Debug, Clone)]
pub struct GraphBuilder {
    /// Tensors.
    pub tensors: Vec<TensorSpec>,
    /// Ops in schedule order.
    pub ops: Vec<OpSpec>,
    /// Graph inputs.
    pub inputs: Vec<usize>,
    /// Head outputs.
    pub outputs: Vec<usize>,
    /// Carries `(dst, src)`.
    pub carries: Vec<(usize, usize)>,
    /// Weights.
    pub weights: Vec<i8>,
    /// Biases.
    pub biases: Vec<i32>,
    /// QuantParams.
    pub quant: Vec<i32>,
    /// Luts.
    pub luts: Vec<i8>,
    /// Resample grids.
    pub resample: Vec<i32>,
    /// BEV pooling tables.
    pub bev_tables: Vec<u8>,
    /// Rounding mode.
    pub rounding: Rounding,
    /// Conv band rows.
    pub band_rows: usize,
    /// Alignment of every tensor and of the arena.
    pub align: usize,
}

impl Default for GraphBuilder {
    fn default() -> Self {
        Self::new()
    }
}

fn u32_of(v: usize, what: &str) -> Result<u32> {
    u32::try_from(v).map_err(|_| Error::invalid(format!("{what} does not fit u32")))
}

impl GraphBuilder {
    /// An empty graph: double rounding, 4 conv band rows, 16-byte tensor alignment.
    pub fn new() -> Self {
        Self {
            tensors: Vec::new(),
            ops: Vec::new(),
            inputs: Vec::new(),
            outputs: Vec::new(),
            carries: Vec::new(),
            weights: Vec::new(),
            biases: Vec::new(),
            quant: Vec::new(),
            luts: Vec::new(),
            resample: Vec::new(),
            bev_tables: Vec::new(),
            rounding: Rounding::Double,
            band_rows: 4,
            align: 16,
        }
    }

    /// Adds an i8 activation tensor; returns its index.
    pub fn tensor(&mut self, shape: Nhwc, scale: f32, zero_point: i32) -> usize {
        self.tensor_spec(TensorSpec {
            shape,
            elem: Elem::I8,
            scale,
            zero_point,
            persistent: false,
            external: false,
        })
    }

    /// Adds any tensor; returns its index.
    pub fn tensor_spec(&mut self, spec: TensorSpec) -> usize {
        self.tensors.push(spec);
        self.tensors.len() - 1
    }

    /// Adds a persistent (history) i8 tensor.
    pub fn history(&mut self, shape: Nhwc, scale: f32, zero_point: i32) -> usize {
        self.tensor_spec(TensorSpec {
            shape,
            elem: Elem::I8,
            scale,
            zero_point,
            persistent: true,
            external: false,
        })
    }

    /// Declares `t` a graph input.
    pub fn input(&mut self, t: usize) -> &mut Self {
        self.inputs.push(t);
        self
    }

    /// Declares `t` a head output.
    pub fn output(&mut self, t: usize) -> &mut Self {
        self.outputs.push(t);
        self
    }

    /// Adds a carry `dst <- src` run at the end of each frame.
    pub fn carry(&mut self, dst: usize, src: usize) -> &mut Self {
        self.carries.push((dst, src));
        self
    }

    fn push_op(&mut self, op: OpSpec) -> usize {
        self.ops.push(op);
        self.ops.len() - 1
    }

    fn blank(params: OpParams, head: Head, inputs: &[usize], output: usize) -> OpSpec {
        OpSpec {
            head,
            inputs: inputs.to_vec(),
            output,
            params,
            weights: (0, 0),
            bias: (0, 0),
            quant: (0, 0),
            aux: (0, 0),
        }
    }

    fn add_weights(
        &mut self,
        w: &[i8],
        b: Option<&[i32]>,
        m: &[QuantizedMultiplier],
    ) -> [(usize, usize); 3] {
        let wr = (self.weights.len(), w.len());
        self.weights.extend_from_slice(w);
        let br = match b {
            Some(b) => {
                let r = (self.biases.len(), b.len());
                self.biases.extend_from_slice(b);
                r
            }
            None => (0, 0),
        };
        let qr = (self.quant.len(), 2 * m.len());
        for q in m {
            self.quant.extend_from_slice(&[q.multiplier, q.shift]);
        }
        [wr, br, qr]
    }

    /// A convolution (`params.input_zero_point` is ignored: zero points are the tensors').
    #[allow(clippy::too_many_arguments)]
    pub fn conv2d(
        &mut self,
        head: Head,
        x: usize,
        y: usize,
        params: &Conv2dParams,
        weights: &[i8],
        bias: Option<&[i32]>,
        multipliers: &[QuantizedMultiplier],
        clamp: Clamp,
    ) -> usize {
        let params = OpParams::Conv2d(ConvOp::new(params, clamp));
        let mut op = Self::blank(params, head, &[x], y);
        [op.weights, op.bias, op.quant] = self.add_weights(weights, bias, multipliers);
        self.push_op(op)
    }

    /// A transposed convolution.
    #[allow(clippy::too_many_arguments)]
    pub fn transpose_conv2d(
        &mut self,
        head: Head,
        x: usize,
        y: usize,
        params: &TransposeConv2dParams,
        weights: &[i8],
        bias: Option<&[i32]>,
        multipliers: &[QuantizedMultiplier],
        clamp: Clamp,
    ) -> usize {
        let params = OpParams::TransposeConv2d(TransposeConvOp::new(params, clamp));
        let mut op = Self::blank(params, head, &[x], y);
        [op.weights, op.bias, op.quant] = self.add_weights(weights, bias, multipliers);
        self.push_op(op)
    }

    /// An elementwise add (zero points in `params` are ignored: the tensors' are used).
    pub fn add(&mut self, head: Head, a: usize, b: usize, y: usize, params: &AddParams) -> usize {
        let add = AddOp {
            left_shift: params.left_shift,
            clamp: params.clamp,
        };
        let mut op = Self::blank(OpParams::Add(add), head, &[a, b], y);
        op.quant = (self.quant.len(), 6);
        for m in [
            params.input1_multiplier,
            params.input2_multiplier,
            params.output_multiplier,
        ] {
            self.quant.extend_from_slice(&[m.multiplier, m.shift]);
        }
        self.push_op(op)
    }

    /// A 256-entry table.
    pub fn lut(&mut self, head: Head, x: usize, y: usize, table: &[i8; 256]) -> usize {
        let mut op = Self::blank(OpParams::Lut, head, &[x], y);
        op.aux = (self.luts.len(), 256);
        self.luts.extend_from_slice(table);
        self.push_op(op)
    }

    /// A max (or, with `average`, average) pool.
    pub fn pool(&mut self, head: Head, x: usize, y: usize, p: &PoolParams, average: bool) -> usize {
        let params = if average {
            OpParams::AvgPool(PoolOp(*p))
        } else {
            OpParams::MaxPool(PoolOp(*p))
        };
        let op = Self::blank(params, head, &[x], y);
        self.push_op(op)
    }

    /// A channel concatenation with one requantization per input.
    pub fn concat(
        &mut self,
        head: Head,
        inputs: &[usize],
        y: usize,
        requants: &[ConcatRequant],
    ) -> usize {
        let mut op = Self::blank(OpParams::Concat, head, inputs, y);
        op.quant = (self.quant.len(), 4 * requants.len());
        for r in requants {
            self.quant.extend_from_slice(&[
                i32::from(r.identity),
                r.input_zero_point,
                r.multiplier.multiplier,
                r.multiplier.shift,
            ]);
        }
        self.push_op(op)
    }

    /// An integer-factor upsample.
    pub fn upsample(
        &mut self,
        head: Head,
        x: usize,
        y: usize,
        factors: (usize, usize),
        bilinear: bool,
        align_corners: bool,
    ) -> usize {
        let params = OpParams::Upsample(UpsampleOp {
            factor_h: factors.0,
            factor_w: factors.1,
            bilinear,
            align_corners,
        });
        let op = Self::blank(params, head, &[x], y);
        self.push_op(op)
    }

    /// A bilinear resample (zero points in `params` are ignored).
    pub fn resample(
        &mut self,
        head: Head,
        x: usize,
        grid: GridSource<'_>,
        y: usize,
        params: &ResampleParams,
    ) -> usize {
        let inputs: Vec<usize> = match grid {
            GridSource::Tensor(g) => vec![x, g],
            GridSource::Static(_) => vec![x],
        };
        let resample = ResampleOp {
            align_corners: params.align_corners,
        };
        let mut op = Self::blank(OpParams::Resample(resample), head, &inputs, y);
        op.quant = (self.quant.len(), 2);
        self.quant
            .extend_from_slice(&[params.multiplier.multiplier, params.multiplier.shift]);
        if let GridSource::Static(g) = grid {
            op.aux = (self.resample.len(), 2 * g.len());
            for p in g {
                self.resample.extend_from_slice(p);
            }
        }
        self.push_op(op)
    }

    /// A softmax over channels.
    pub fn softmax(&mut self, head: Head, x: usize, y: usize, p: &SoftmaxParams) -> usize {
        let op = Self::blank(OpParams::Softmax(*p), head, &[x], y);
        self.push_op(op)
    }

    /// BEV pooling of `depth` (`N x H x W x D`, the depth softmax) and `feat` into `y`
    /// (`1 x ny x nx x C`) over `tables` (zero points in `params` are ignored).
    pub fn bev_pool(
        &mut self,
        head: Head,
        depth: usize,
        feat: usize,
        y: usize,
        tables: &CoreTables,
        params: &BevPoolParams,
    ) -> usize {
        let pool = BevPoolOp {
            kept: tables.ranks_depth.len(),
            intervals: tables.interval_starts.len(),
            accumulate: false,
        };
        let mut op = Self::blank(OpParams::BevPool(pool), head, &[depth, feat], y);
        while !self.bev_tables.len().is_multiple_of(4) {
            self.bev_tables.push(0);
        }
        let bytes = tables.to_le_bytes();
        op.aux = (self.bev_tables.len(), bytes.len());
        self.bev_tables.extend_from_slice(&bytes);
        op.quant = (self.quant.len(), 2);
        self.quant
            .extend_from_slice(&[params.multiplier.multiplier, params.multiplier.shift]);
        self.push_op(op)
    }

    /// An argmax over channels into a u8 tensor.
    pub fn argmax(&mut self, head: Head, x: usize, y: usize) -> usize {
        self.argmax_groups(head, x, y, 0)
    }

    /// An argmax over each group of `classes` consecutive channels (0 = all channels): the
    /// occupancy head's channel-to-height, `16 x 18` channels to 16 class indices per cell.
    pub fn argmax_groups(&mut self, head: Head, x: usize, y: usize, classes: usize) -> usize {
        let op = Self::blank(OpParams::Argmax(ArgmaxOp { classes }), head, &[x], y);
        self.push_op(op)
    }

    /// A 1x1 convolution fused with an argmax over each group of `classes` output channels,
    /// into the u8 tensor `y` (`ConvArgmax`); `logit_zero_point` and `clamp` are those of the
    /// logit codes the unfused conv would write.
    #[allow(clippy::too_many_arguments)]
    pub fn conv_argmax(
        &mut self,
        head: Head,
        x: usize,
        y: usize,
        weights: &[i8],
        bias: Option<&[i32]>,
        multipliers: &[QuantizedMultiplier],
        classes: usize,
        logit_zero_point: i32,
        clamp: Clamp,
    ) -> usize {
        let params = OpParams::ConvArgmax(ConvArgmaxOp {
            classes,
            logit_zero_point,
            clamp,
        });
        let mut op = Self::blank(params, head, &[x], y);
        [op.weights, op.bias, op.quant] = self.add_weights(weights, bias, multipliers);
        self.push_op(op)
    }

    /// The planning problem of the schedule: step = op index; a tensor lives from the op that
    /// writes it (step 0 for graph inputs) to its last reader; head outputs and carry sources
    /// live to the last step; history tensors are persistent. Every in-place pair the core
    /// allows is offered (see [`GraphBuilder::plan`]).
    pub fn problem_tensors(&self) -> Vec<Tensor> {
        self.problem_tensors_with(true)
    }

    /// [`GraphBuilder::problem_tensors`], offering the adds' in-place pairs or not.
    fn problem_tensors_with(&self, offer_adds: bool) -> Vec<Tensor> {
        let last_step = self.ops.len().saturating_sub(1) as u32;
        let mut t: Vec<Tensor> = self
            .tensors
            .iter()
            .map(|s| {
                if s.persistent {
                    Tensor::persistent(s.bytes(), self.align)
                } else if s.external {
                    // Read in place from the caller's buffer: no arena bytes.
                    Tensor::new(0, self.align, 0, 0)
                } else {
                    Tensor::new(s.bytes(), self.align, 0, 0)
                }
            })
            .collect();
        for (k, op) in self.ops.iter().enumerate() {
            if let Some(x) = t.get_mut(op.output) {
                x.first = k as u32;
                x.last = x.last.max(k as u32);
            }
        }
        for (k, op) in self.ops.iter().enumerate() {
            for &i in &op.inputs {
                if let Some(x) = t.get_mut(i) {
                    x.last = x.last.max(k as u32);
                }
            }
        }
        // An input an op may overwrite (the core's `Op::may_overwrite`): an accumulating BEV
        // pool's previous accumulator, a LUT's input, an add's first input, else its second;
        // offered to the planner, which may give both the same bytes, when the op is the
        // input's last reader and the input is no graph input. (A tensor whose last reader
        // reads it twice, `x + x`, is offered too: the core stages it.)
        for (k, op) in self.ops.iter().enumerate() {
            let candidates: &[usize] = match (&op.params, op.inputs.as_slice()) {
                (OpParams::BevPool(p), [_, _, prev]) if p.accumulate => std::slice::from_ref(prev),
                (OpParams::Lut, [x]) => std::slice::from_ref(x),
                (OpParams::Add(_), ab @ [_, _]) if offer_adds => ab,
                _ => continue,
            };
            let ok = |prev: usize| {
                t.get(prev)
                    .is_some_and(|x| x.last == k as u32 && !x.persistent)
                    && !self.inputs.contains(&prev)
                    && t.get(prev).map(|x| x.size) == t.get(op.output).map(|x| x.size)
            };
            if let Some(prev) = candidates.iter().copied().find(|&i| ok(i)) {
                if let Some(x) = t.get_mut(op.output) {
                    *x = x.overwriting(prev);
                }
            }
        }
        for &o in self
            .outputs
            .iter()
            .chain(self.carries.iter().map(|(_, s)| s))
        {
            if let Some(x) = t.get_mut(o) {
                x.last = last_step;
            }
        }
        t
    }

    /// Plans the arena with `memory-plan` (one pool). The adds' in-place pairs lower no
    /// lower bound of the built-in networks (no add is on a peak) but change where the
    /// planner's search ends (`paper` streamed with `--occ-classes`: 22,669,696 bytes with
    /// them, 21,694,848 = the bound without): the graph is planned with and without them and
    /// the smaller arena kept (the first on a tie), under the lower bound with them.
    pub fn plan(&self) -> Result<GraphPlan> {
        let (offered, plain) = (
            self.problem_tensors_with(true),
            self.problem_tensors_with(false),
        );
        if offered == plain {
            // No add pair was offered: one problem, one plan.
            return self.plan_of(offered);
        }
        let with = self.plan_of(offered)?;
        let mut without = self.plan_of(plain)?;
        if without.arena_bytes < with.arena_bytes {
            without.lower_bound = without.lower_bound.min(with.lower_bound);
            return Ok(without);
        }
        Ok(with)
    }

    /// Plans `tensors` with `memory-plan` (one pool).
    fn plan_of(&self, tensors: Vec<Tensor>) -> Result<GraphPlan> {
        let naive: usize =
            tensors.iter().map(|t| t.size).sum::<usize>() + self.align * tensors.len();
        let pools = [Pool { capacity: naive }];
        let problem = Problem {
            tensors: &tensors,
            pools: &pools,
        };
        let mut placements = vec![Placement::default(); tensors.len()];
        let mut scratch = vec![0usize; memory_plan::scratch_len(tensors.len())];
        let report = memory_plan::plan(&problem, &plan_options(), &mut placements, &mut scratch)
            .map_err(|e| Error::invalid(format!("memory plan: {e}")))?;
        Ok(GraphPlan {
            tensors,
            placements,
            arena_bytes: report.arena_bytes,
            lower_bound: report.lower_bound,
        })
    }

    /// The section payloads with tensors at `offsets` in an arena of `arena_bytes`.
    pub fn payloads(&self, offsets: &[usize], arena_bytes: usize) -> Result<GraphPayloads> {
        if offsets.len() != self.tensors.len() {
            return Err(Error::invalid("one offset per tensor"));
        }
        let mut g = Vec::new();
        let put = |g: &mut Vec<u8>, v: u32| g.extend_from_slice(&v.to_le_bytes());
        g.extend_from_slice(&GRAPH_MAGIC);
        put(&mut g, GRAPH_VERSION);
        put(&mut g, u32_of(self.tensors.len(), "tensor count")?);
        put(&mut g, u32_of(self.ops.len(), "op count")?);
        put(&mut g, u32_of(self.inputs.len(), "input count")?);
        put(&mut g, u32_of(self.outputs.len(), "output count")?);
        put(&mut g, u32_of(self.carries.len(), "carry count")?);
        put(&mut g, u32_of(arena_bytes, "arena bytes")?);
        put(&mut g, u32_of(self.align, "align")?);
        put(&mut g, u32_of(self.band_rows, "band rows")?);
        put(&mut g, u32::from(self.rounding == Rounding::Single));
        put(&mut g, 0);
        for &i in self.inputs.iter().chain(&self.outputs) {
            put(&mut g, u32_of(i, "tensor index")?);
        }
        for &(d, s) in &self.carries {
            put(&mut g, u32_of(d, "tensor index")?);
            put(&mut g, u32_of(s, "tensor index")?);
        }
        for (k, op) in self.ops.iter().enumerate() {
            if op.inputs.is_empty() || op.inputs.len() > MAX_OP_INPUTS {
                return Err(Error::invalid(format!("op {k}: input count not in [1, 4]")));
            }
            let mut inputs = [0usize; MAX_OP_INPUTS];
            inputs[..op.inputs.len()].copy_from_slice(&op.inputs);
            let dref = |(offset, len): (usize, usize)| DataRef { offset, len };
            let record = Op {
                params: op.params,
                head: op.head,
                n_inputs: op.inputs.len(),
                inputs,
                output: op.output,
                weights: dref(op.weights),
                bias: dref(op.bias),
                quant: dref(op.quant),
                aux: dref(op.aux),
            }
            .encode_record()
            .map_err(|e| Error::invalid(format!("op {k} ({}): {e}", op.kind().name())))?;
            g.extend_from_slice(&record);
        }
        let mut t = Vec::with_capacity(4 + TENSOR_RECORD_LEN * self.tensors.len());
        put(&mut t, u32_of(self.tensors.len(), "tensor count")?);
        for (s, &off) in self.tensors.iter().zip(offsets) {
            for d in [s.shape.n, s.shape.h, s.shape.w, s.shape.c] {
                put(&mut t, u32_of(d, "dimension")?);
            }
            let flags = u8::from(s.persistent) | (u8::from(s.external) << 1);
            t.extend_from_slice(&[s.elem as u8, flags, 0, 0]);
            put(&mut t, s.scale.to_bits());
            put(&mut t, s.zero_point as u32);
            let off = if s.external { 0 } else { off };
            put(&mut t, u32_of(off, "tensor offset")?);
            put(&mut t, u32_of(s.bytes(), "tensor bytes")?);
            put(&mut t, 0);
        }
        Ok(GraphPayloads {
            graph: g,
            tensors: t,
            weights: self.weights.clone(),
            biases: self.biases.clone(),
            quant: self.quant.clone(),
            luts: self.luts.clone(),
            resample: self.resample.clone(),
            bev_tables: self.bev_tables.clone(),
        })
    }

    /// Plans the arena and returns the payloads with the plan.
    pub fn build(&self) -> Result<(GraphPayloads, GraphPlan)> {
        let plan = self.plan()?;
        let offsets: Vec<usize> = plan.placements.iter().map(|p| p.offset).collect();
        Ok((self.payloads(&offsets, plan.arena_bytes)?, plan))
    }

    /// The debug plan: every tensor in its own bytes, one after the other (no reuse), so that
    /// every tensor still holds its value after a frame (per-tensor validation).
    pub fn keep_all_plan(&self) -> Result<GraphPlan> {
        let tensors = self.problem_tensors();
        let mut placements = Vec::with_capacity(tensors.len());
        let mut end = 0usize;
        for t in &tensors {
            placements.push(Placement {
                offset: end,
                pool: 0,
            });
            end = end
                .checked_add(t.size.div_ceil(self.align) * self.align)
                .ok_or_else(|| Error::invalid("keep-all arena size overflows"))?;
        }
        let lower_bound = self.plan()?.lower_bound;
        Ok(GraphPlan {
            tensors,
            placements,
            arena_bytes: end,
            lower_bound,
        })
    }

    /// The whole model blob: every section plus the memory plan.
    pub fn to_blob(&self) -> Result<Vec<u8>> {
        self.to_blob_with(&self.plan()?, &[])
    }

    /// The whole model blob over `plan` (from [`GraphBuilder::plan`] or
    /// [`GraphBuilder::keep_all_plan`]) with `extra` sections (kind, payload bytes, alignment),
    /// e.g. the model's metadata and rig.
    pub fn to_blob_with(
        &self,
        plan: &GraphPlan,
        extra: &[(SectionKind, Vec<u8>, usize)],
    ) -> Result<Vec<u8>> {
        let offsets: Vec<usize> = plan.placements.iter().map(|p| p.offset).collect();
        let p = self.payloads(&offsets, plan.arena_bytes)?;
        let mut w = BlobWriter::new(self.rounding);
        for (kind, payload, align) in extra {
            w.add(*kind, payload.clone(), *align);
        }
        w.add(SectionKind::Graph, p.graph.clone(), 4)
            .add(SectionKind::Tensors, p.tensors.clone(), 4)
            .add_array(SectionKind::Weights, &p.weights, 16)
            .add_array(SectionKind::Biases, &p.biases, 16)
            .add_array(SectionKind::QuantParams, &p.quant, 4)
            .add_array(SectionKind::Luts, &p.luts, 4)
            .add_array(SectionKind::Resample, &p.resample, 4)
            .add(SectionKind::BevPoolTables, p.bev_tables.clone(), 4);
        let pools = [Pool {
            capacity: plan.arena_bytes,
        }];
        w.add_plan(
            &Problem {
                tensors: &plan.tensors,
                pools: &pools,
            },
            &plan.placements,
        )?;
        w.finish()
    }
}
