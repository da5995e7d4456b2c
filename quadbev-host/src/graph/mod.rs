//! The one description of the QuadBEV network: tensors with names and shapes, ops with their
//! parameters, and named weights. The float executor ([`crate::float`]), the synthetic weights
//! ([`crate::weights`]), the ONNX exporter ([`crate::onnx`]) and the quantizer
//! ([`crate::quantize`], whose INT8 graph the blob writer serializes) all walk this same plain
//! data.
//!
//! Adding an [`Op`]: its definition here, its float kernel (`float::exec` and `float::ops`),
//! its INT8 lowering (`quantize/lower/`); every other match over `Op` (ONNX export, synthetic
//! weights, [`Graph::node_macs`], [`Graph::node_params`], the quantizer's per-op properties) is
//! exhaustive, so the compiler names each place that has to say something about it. The same
//! holds for a new [`Stage`] (its name and its INT8 head).
//!
//! Layouts: camera stages are NCHW with the cameras as the batch (`[N][C][H][W]`); BEV tensors are
//! `[1][C][ny][nx]` (row = y index, column = x index); sample grids are `[1][Ho][Wo][2]` holding
//! normalized (x, y). Every op reads its inputs in the order of [`Node::inputs`] and writes one
//! output tensor.
//!
//! Outputs: `bev_curr` `[1][C][ny][nx]` (the frame's pooled BEV, to keep as history), and the
//! raw head outputs (logits and regressions; sigmoid, exp, atan2 and argmax belong to the
//! decoders): `det.heatmap` `[1][classes][ny][nx]`, `det.reg` (2), `det.height` (1), `det.dim`
//! (3, log), `det.rot` (2, sin cos), `det.vel` (2) on the BEV grid; `map.logits`
//! `[1][classes][my][mx]` on the map grid; `lane.confidence` (1), `lane.offset` (1),
//! `lane.embedding` (2), `lane.class` (K) on the BEV grid upsampled by `lane.upsample`;
//! `occ.logits` `[1][z_bins][classes][oy][ox]` on the occupancy grid (FlashOcc's
//! channel-to-height: channel `z * classes + k` of the last Linear is voxel height z, class k).
//!
//! MACs count the multiply-accumulates of Conv2d, ConvTranspose2d and Linear, and of BevPool
//! (kept points x channels) when the pooling tables are known; element-wise ops, pooling,
//! resampling and softmax count 0.

pub mod build;
pub mod config;
pub mod heads;

pub use build::build;
pub use config::NetConfig;

/// Index of a tensor in [`Graph::tensors`].
pub type TensorId = usize;

/// A tensor: a name and a shape (f32 on the host).
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    /// Unique name (graph inputs and outputs keep it in ONNX).
    pub name: String,
    /// Shape, outermost first.
    pub shape: Vec<usize>,
}

impl Tensor {
    /// Number of elements.
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }
}

/// How a bias is initialised by the synthetic weights.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum BiasInit {
    /// A batch norm folded into the convolution (random gamma, beta, mean, var).
    FoldedBn,
    /// A plain bias, small uniform values.
    Plain,
    /// Every element the same value (CenterPoint's heatmap bias -2.19).
    Const(f32),
}

/// A named weight tensor (PyTorch-style name, PyTorch layout).
#[derive(Clone, Debug, PartialEq)]
pub struct Weight {
    /// e.g. `backbone.stage1.cv1.weight`.
    pub name: String,
    /// e.g. `[out, in / groups, kh, kw]` for a convolution.
    pub shape: Vec<usize>,
}

/// A 2-D convolution (weights `[out][in/groups][kh][kw]`, bias `[out]`; batch norm folded).
#[derive(Clone, Debug, PartialEq)]
pub struct Conv {
    /// Input channels.
    pub in_ch: usize,
    /// Output channels.
    pub out_ch: usize,
    /// Kernel height and width.
    pub kernel: [usize; 2],
    /// Stride (both dimensions).
    pub stride: usize,
    /// Zero padding (both dimensions, both sides).
    pub padding: usize,
    /// Dilation (both dimensions).
    pub dilation: usize,
    /// Groups.
    pub groups: usize,
    /// Weight name.
    pub weight: String,
    /// Bias name (always present: batch norms are folded into it).
    pub bias: String,
    /// Bias initialisation of the synthetic weights.
    pub bias_init: BiasInit,
}

/// Upsampling mode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum UpsampleMode {
    /// Nearest, source index floor(o / scale).
    Nearest,
    /// Bilinear with align_corners=True (FPN_LSS).
    BilinearAlignCorners,
    /// Bilinear with align_corners=False (PyTorch's default, ONNX `half_pixel` /
    /// `pytorch_half_pixel`): source `max(0, (o + 0.5) / s - 0.5)`, the last pixel repeated.
    Bilinear,
}

/// Element-wise activation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Activation {
    /// max(x, 0).
    Relu,
    /// x * sigmoid(x).
    Silu,
    /// x if x >= 0 else alpha * x.
    LeakyRelu(f32),
    /// 1 / (1 + exp(-x)).
    Sigmoid,
    /// ln(1 + exp(x)).
    Softplus,
    /// max(0, min(1, alpha * x + beta)) (ONNX HardSigmoid; PyTorch's `hardsigmoid` is
    /// alpha = 1/6, beta = 0.5).
    HardSigmoid {
        /// Slope.
        alpha: f32,
        /// Offset.
        beta: f32,
    },
    /// x * max(0, min(1, x / 6 + 0.5)) (ONNX HardSwish, PyTorch's `hardswish`).
    HardSwish,
}

/// An operation with its parameters.
#[derive(Clone, Debug, PartialEq)]
pub enum Op {
    /// Convolution; input `[N][in][H][W]`.
    Conv2d(Conv),
    /// Transposed convolution; weight layout `[in][out/groups][kh][kw]` (PyTorch);
    /// output size (H - 1) * stride - 2 * padding + kh.
    ConvTranspose2d(Conv),
    /// Element-wise activation.
    Act(Activation),
    /// Max pooling, padding with -inf.
    MaxPool {
        /// Window.
        kernel: usize,
        /// Stride.
        stride: usize,
        /// Padding.
        padding: usize,
    },
    /// Average pooling, padding not counted (ONNX count_include_pad = 0).
    AvgPool {
        /// Window.
        kernel: usize,
        /// Stride.
        stride: usize,
        /// Padding.
        padding: usize,
    },
    /// Element-wise sum of two tensors of the same shape.
    Add,
    /// Concatenation along the channel axis (axis 1).
    Concat,
    /// Upsampling of H and W by an integer factor.
    Upsample {
        /// Factor.
        scale: usize,
        /// Mode.
        mode: UpsampleMode,
    },
    /// Bilinear sampling of input 0 (`[1][C][H][W]`) at grid input 1 (`[1][Ho][Wo][2]`),
    /// zero padding.
    GridSample {
        /// Normalized -1/1 are the centres of the corner pixels.
        align_corners: bool,
    },
    /// Softmax over the channel axis (axis 1).
    Softmax,
    /// Per-pixel linear map over the channel axis of `[N][in][H][W]`: weight `[out][in]`
    /// (PyTorch `nn.Linear`), bias `[out]`.
    Linear {
        /// Input features.
        in_f: usize,
        /// Output features.
        out_f: usize,
        /// Weight name.
        weight: String,
        /// Bias name.
        bias: String,
    },
    /// Same data, new shape (the output tensor's).
    Reshape,
    /// Lift-splat pooling over the precomputed tables (BEVPoolV2): input 0 depth
    /// `[N][D][h][w]` (softmaxed), input 1 context `[N][C][h][w]`; output `[1][C][ny][nx]`.
    BevPool,
}

/// The stage of the network a node belongs to, in execution order: the shared extractor
/// (backbone to BEV neck), then the four heads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Stage {
    /// The image backbone (ELAN, YOLOv7), stride 16 and 32 outputs.
    Backbone,
    /// The image neck (LSS-FPN).
    Neck,
    /// The depth net (BEVDepth layout): depth distribution and context.
    Depth,
    /// The view transformer (BEVPoolV2 over the precomputed tables).
    View,
    /// Temporal fusion (BEVDet4D: the warped history concatenated with the current BEV).
    Temporal,
    /// The BEV encoder (ResNet stages with stride 2).
    BevEncoder,
    /// The BEV neck (FPN_LSS back to the full grid).
    BevNeck,
    /// The detection head (CenterPoint).
    Det,
    /// The map segmentation head (BEVFusion).
    Map,
    /// The lane head (BEVLaneDet).
    Lane,
    /// The occupancy head (FlashOcc).
    Occ,
}

impl Stage {
    /// Every stage, in execution order.
    pub const ALL: [Stage; 11] = [
        Stage::Backbone,
        Stage::Neck,
        Stage::Depth,
        Stage::View,
        Stage::Temporal,
        Stage::BevEncoder,
        Stage::BevNeck,
        Stage::Det,
        Stage::Map,
        Stage::Lane,
        Stage::Occ,
    ];

    /// The name in reports and timings (and the first component of its nodes' names), e.g.
    /// `bev_encoder`.
    pub const fn name(self) -> &'static str {
        match self {
            Stage::Backbone => "backbone",
            Stage::Neck => "neck",
            Stage::Depth => "depth",
            Stage::View => "view",
            Stage::Temporal => "temporal",
            Stage::BevEncoder => "bev_encoder",
            Stage::BevNeck => "bev_neck",
            Stage::Det => "det",
            Stage::Map => "map",
            Stage::Lane => "lane",
            Stage::Occ => "occ",
        }
    }
}

impl std::fmt::Display for Stage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// One node: an op, its inputs and its output.
#[derive(Clone, Debug, PartialEq)]
pub struct Node {
    /// Unique name, e.g. `backbone.stage1.cv1`.
    pub name: String,
    /// Stage it belongs to (reporting, timing, and the head of its INT8 ops).
    pub stage: Stage,
    /// The op.
    pub op: Op,
    /// Input tensors.
    pub inputs: Vec<TensorId>,
    /// Output tensor.
    pub output: TensorId,
}

/// A constant tensor computed when the graph is built (the fixed resampling grids).
#[derive(Clone, Debug, PartialEq)]
pub struct Constant {
    /// The tensor.
    pub tensor: TensorId,
    /// Its values.
    pub data: Vec<f32>,
}

/// The network.
#[derive(Clone, Debug, PartialEq)]
pub struct Graph {
    /// The sizes it was built from.
    pub config: NetConfig,
    /// Every tensor.
    pub tensors: Vec<Tensor>,
    /// Ops in execution order (topological).
    pub nodes: Vec<Node>,
    /// Every weight, in node order.
    pub weights: Vec<Weight>,
    /// Constants.
    pub constants: Vec<Constant>,
    /// Graph inputs: `images`, then per previous frame k = 1.. `prev_bev.k` and `warp_grid.k`.
    pub inputs: Vec<TensorId>,
    /// Graph outputs: `bev_curr` (the history to keep) and the head outputs.
    pub outputs: Vec<TensorId>,
}

/// MACs, parameters and output of one stage.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct StageInfo {
    /// Stage name.
    pub name: String,
    /// Multiply-accumulates.
    pub macs: u64,
    /// Parameters (weights and biases).
    pub params: u64,
    /// Shape of the stage's last node's output.
    pub output_shape: Vec<usize>,
    /// Graph outputs produced in this stage.
    pub outputs: Vec<(String, Vec<usize>)>,
}

impl Graph {
    /// A graph of `config` with nothing in it yet.
    pub fn empty(config: NetConfig) -> Self {
        Graph {
            config,
            tensors: Vec::new(),
            nodes: Vec::new(),
            weights: Vec::new(),
            constants: Vec::new(),
            inputs: Vec::new(),
            outputs: Vec::new(),
        }
    }

    /// Tensor id by name.
    pub fn tensor_id(&self, name: &str) -> Option<TensorId> {
        self.tensors.iter().position(|t| t.name == name)
    }

    /// Weight shape by name.
    pub fn weight(&self, name: &str) -> Option<&Weight> {
        self.weights.iter().find(|w| w.name == name)
    }

    /// Multiply-accumulates of one node; `bev_points` is the number of kept frustum points
    /// (BevPool counts points x channels).
    pub fn node_macs(&self, node: &Node, bev_points: u64) -> u64 {
        let out = &self.tensors[node.output];
        match &node.op {
            Op::Conv2d(c) => {
                out.numel() as u64
                    * (c.in_ch / c.groups) as u64
                    * (c.kernel[0] * c.kernel[1]) as u64
            }
            Op::ConvTranspose2d(c) => {
                self.tensors[node.inputs[0]].numel() as u64
                    * (c.out_ch / c.groups) as u64
                    * (c.kernel[0] * c.kernel[1]) as u64
            }
            Op::Linear { in_f, .. } => out.numel() as u64 * *in_f as u64,
            Op::BevPool => bev_points * out.shape[1] as u64,
            Op::Act(_)
            | Op::MaxPool { .. }
            | Op::AvgPool { .. }
            | Op::Add
            | Op::Concat
            | Op::Upsample { .. }
            | Op::GridSample { .. }
            | Op::Softmax
            | Op::Reshape => 0,
        }
    }

    /// Parameters of one node.
    pub fn node_params(&self, node: &Node) -> u64 {
        let n = |name: &str| {
            self.weight(name)
                .map_or(0, |w| w.shape.iter().product::<usize>()) as u64
        };
        match &node.op {
            Op::Conv2d(c) | Op::ConvTranspose2d(c) => n(&c.weight) + n(&c.bias),
            Op::Linear { weight, bias, .. } => n(weight) + n(bias),
            Op::Act(_)
            | Op::MaxPool { .. }
            | Op::AvgPool { .. }
            | Op::Add
            | Op::Concat
            | Op::Upsample { .. }
            | Op::GridSample { .. }
            | Op::Softmax
            | Op::Reshape
            | Op::BevPool => 0,
        }
    }

    /// Per-stage MACs, parameters and outputs, in execution order.
    pub fn stages(&self, bev_points: u64) -> Vec<StageInfo> {
        let mut out: Vec<StageInfo> = Vec::new();
        for node in &self.nodes {
            if out.last().is_none_or(|s| s.name != node.stage.name()) {
                out.push(StageInfo {
                    name: node.stage.name().to_string(),
                    macs: 0,
                    params: 0,
                    output_shape: Vec::new(),
                    outputs: Vec::new(),
                });
            }
            let Some(s) = out.last_mut() else { continue };
            s.macs += self.node_macs(node, bev_points);
            s.params += self.node_params(node);
            let t = &self.tensors[node.output];
            s.output_shape = t.shape.clone();
            if self.outputs.contains(&node.output) {
                s.outputs.push((t.name.clone(), t.shape.clone()));
            }
        }
        out
    }

    /// Total MACs.
    pub fn macs_total(&self, bev_points: u64) -> u64 {
        self.nodes
            .iter()
            .map(|n| self.node_macs(n, bev_points))
            .sum()
    }

    /// Total parameters.
    pub fn params_total(&self) -> u64 {
        self.weights
            .iter()
            .map(|w| w.shape.iter().product::<usize>() as u64)
            .sum()
    }

    /// Peak number of live tensor elements over the schedule when every tensor is freed after
    /// its last reader (graph inputs, constants and outputs stay live): the executor's
    /// footprint, and a rough (no in-place, no fragmentation) bound for the arena planner.
    pub fn peak_live_elements(&self) -> usize {
        let last = self.last_use();
        let mut live: usize = self
            .inputs
            .iter()
            .map(|&t| self.tensors[t].numel())
            .sum::<usize>()
            + self
                .constants
                .iter()
                .map(|c| self.tensors[c.tensor].numel())
                .sum::<usize>();
        let mut peak = live;
        for (i, n) in self.nodes.iter().enumerate() {
            live += self.tensors[n.output].numel();
            peak = peak.max(live);
            for &t in &n.inputs {
                let transient = !self.inputs.contains(&t)
                    && !self.outputs.contains(&t)
                    && !self.constants.iter().any(|c| c.tensor == t);
                if transient && last[t] == Some(i) {
                    live -= self.tensors[t].numel();
                }
            }
        }
        peak
    }

    /// For each tensor, the index of the last node reading it (`None`: never read).
    pub fn last_use(&self) -> Vec<Option<usize>> {
        let mut last = vec![None; self.tensors.len()];
        for (i, n) in self.nodes.iter().enumerate() {
            for &t in &n.inputs {
                last[t] = Some(i);
            }
        }
        last
    }
}
