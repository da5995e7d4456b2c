//! ONNX export of the float graph (`quadbev export-onnx`), with standard ops only (opset 18), so an independent runtime
//! (onnxruntime) can check the Rust reference. Graph inputs and outputs take the ONNX names of
//! the config's heads interface ([`crate::graph::heads`]) where it gives them, so an exported
//! model imports back with the same `--heads`.
//!
//! Mapping: Conv2d -> Conv; ConvTranspose2d -> ConvTranspose; Linear -> 1x1 Conv (weight
//! `[out][in]` reshaped to `[out][in][1][1]`); SiLU -> Sigmoid + Mul; Upsample -> Resize
//! (`linear` + `align_corners`, or `nearest` + `asymmetric` + `floor`); GridSample (bilinear,
//! zeros, align_corners = 1); Softmax axis 1; Reshape; AvgPool -> AveragePool
//! (count_include_pad = 0). BevPool: depth flattened and Gathered at `ranks_depth`, context
//! transposed to `[N*h*w][C]` and Gathered at `ranks_feat`, multiplied, and ScatterND with
//! `reduction = add` at `ranks_bev` into zeros `[ny*nx][C]`, then reshaped and transposed to
//! `[1][C][ny][nx]`. The tables are int64 initializers `<node>.ranks_depth`, `.ranks_feat`,
//! `.ranks_bev`.

use super::schema::{
    attr, encode, rename_values, tensor_f32, tensor_i64, value_info, Attr, GraphProto, ModelProto,
    NodeProto,
};
use crate::bev::PoolTables;
use crate::graph::{Activation, Graph, Op, UpsampleMode};
use crate::weights::Weights;
use crate::{Error, Result};

/// The IR version the exporter writes (ONNX 1.10; onnxruntime reads 3 and later).
pub const IR_VERSION: i64 = 8;
/// The default-domain opset the exporter writes.
pub const OPSET: i64 = 18;

struct Out {
    graph: GraphProto,
}

impl Out {
    fn node(
        &mut self,
        op: &str,
        name: &str,
        inputs: &[&str],
        outputs: &[&str],
        attrs: Vec<onnx_ir::AttributeProto>,
    ) {
        let mut m = NodeProto::new();
        m.input = inputs.iter().map(|s| s.to_string()).collect();
        m.output = outputs.iter().map(|s| s.to_string()).collect();
        m.name = name.to_string();
        m.op_type = op.to_string();
        m.attribute = attrs;
        self.graph.node.push(m);
    }
    fn init(&mut self, t: onnx_ir::TensorProto) {
        self.graph.initializer.push(t);
    }
}

/// The ONNX model bytes of `graph` with `weights` and the pooling `tables`.
pub fn export(graph: &Graph, weights: &Weights, tables: &PoolTables) -> Result<Vec<u8>> {
    weights.check(graph)?;
    tables.validate()?;
    let mut o = Out {
        graph: GraphProto::new(),
    };
    o.graph.name = format!("quadbev_{}", graph.config.name);
    let tn = |t: usize| graph.tensors[t].name.as_str();
    for w in &graph.weights {
        let data = weights.get(&w.name, &w.shape)?;
        o.init(tensor_f32(&w.name, &w.shape, data));
    }
    for c in &graph.constants {
        let t = &graph.tensors[c.tensor];
        o.init(tensor_f32(&t.name, &t.shape, &c.data));
    }
    for node in &graph.nodes {
        let name = node.name.as_str();
        let x = tn(node.inputs[0]);
        let y = tn(node.output);
        let in_shape = &graph.tensors[node.inputs[0]].shape;
        let out_shape = &graph.tensors[node.output].shape;
        match &node.op {
            Op::Conv2d(c) | Op::ConvTranspose2d(c) => {
                let p = c.padding as i64;
                let attrs = vec![
                    attr(
                        "kernel_shape",
                        Attr::Ints(c.kernel.iter().map(|&k| k as i64).collect()),
                    ),
                    attr("strides", Attr::Ints(vec![c.stride as i64; 2])),
                    attr("pads", Attr::Ints(vec![p; 4])),
                    attr("dilations", Attr::Ints(vec![c.dilation as i64; 2])),
                    attr("group", Attr::Int(c.groups as i64)),
                ];
                let op = if matches!(node.op, Op::Conv2d(_)) {
                    "Conv"
                } else {
                    "ConvTranspose"
                };
                o.node(op, name, &[x, &c.weight, &c.bias], &[y], attrs);
            }
            Op::Linear {
                in_f,
                out_f,
                weight,
                bias,
            } => {
                // Same data under a 4-D name: [out][in] == [out][in][1][1].
                let w4 = format!("{weight}.as_conv");
                o.init(tensor_f32(
                    &w4,
                    &[*out_f, *in_f, 1, 1],
                    weights.get(weight, &[*out_f, *in_f])?,
                ));
                o.node(
                    "Conv",
                    name,
                    &[x, &w4, bias],
                    &[y],
                    vec![attr("kernel_shape", Attr::Ints(vec![1, 1]))],
                );
            }
            Op::Act(a) => match a {
                Activation::Relu => o.node("Relu", name, &[x], &[y], vec![]),
                Activation::Sigmoid => o.node("Sigmoid", name, &[x], &[y], vec![]),
                Activation::Softplus => o.node("Softplus", name, &[x], &[y], vec![]),
                Activation::HardSigmoid { alpha, beta } => o.node(
                    "HardSigmoid",
                    name,
                    &[x],
                    &[y],
                    vec![
                        attr("alpha", Attr::Float(*alpha)),
                        attr("beta", Attr::Float(*beta)),
                    ],
                ),
                Activation::HardSwish => o.node("HardSwish", name, &[x], &[y], vec![]),
                Activation::LeakyRelu(al) => o.node(
                    "LeakyRelu",
                    name,
                    &[x],
                    &[y],
                    vec![attr("alpha", Attr::Float(*al))],
                ),
                Activation::Silu => {
                    let s = format!("{name}/sigmoid");
                    o.node("Sigmoid", &s, &[x], &[&s], vec![]);
                    o.node("Mul", name, &[x, &s], &[y], vec![]);
                }
            },
            Op::MaxPool {
                kernel,
                stride,
                padding,
            }
            | Op::AvgPool {
                kernel,
                stride,
                padding,
            } => {
                let mut attrs = vec![
                    attr("kernel_shape", Attr::Ints(vec![*kernel as i64; 2])),
                    attr("strides", Attr::Ints(vec![*stride as i64; 2])),
                    attr("pads", Attr::Ints(vec![*padding as i64; 4])),
                ];
                let op = if matches!(node.op, Op::MaxPool { .. }) {
                    "MaxPool"
                } else {
                    attrs.push(attr("count_include_pad", Attr::Int(0)));
                    "AveragePool"
                };
                o.node(op, name, &[x], &[y], attrs);
            }
            Op::Add => o.node("Add", name, &[x, tn(node.inputs[1])], &[y], vec![]),
            Op::Concat => {
                let ins: Vec<&str> = node.inputs.iter().map(|&t| tn(t)).collect();
                o.node("Concat", name, &ins, &[y], vec![attr("axis", Attr::Int(1))]);
            }
            Op::Upsample { mode, .. } => {
                let sizes = format!("{name}/sizes");
                let dims: Vec<i64> = out_shape.iter().map(|&d| d as i64).collect();
                o.init(tensor_i64(&sizes, &[4], &dims));
                let attrs = match mode {
                    UpsampleMode::BilinearAlignCorners => vec![
                        attr("mode", Attr::Str("linear")),
                        attr("coordinate_transformation_mode", Attr::Str("align_corners")),
                    ],
                    UpsampleMode::Bilinear => vec![
                        attr("mode", Attr::Str("linear")),
                        attr(
                            "coordinate_transformation_mode",
                            Attr::Str("pytorch_half_pixel"),
                        ),
                    ],
                    UpsampleMode::Nearest => vec![
                        attr("mode", Attr::Str("nearest")),
                        attr("coordinate_transformation_mode", Attr::Str("asymmetric")),
                        attr("nearest_mode", Attr::Str("floor")),
                    ],
                };
                o.node("Resize", name, &[x, "", "", &sizes], &[y], attrs);
            }
            Op::GridSample { align_corners } => {
                let attrs = vec![
                    attr("mode", Attr::Str("bilinear")),
                    attr("padding_mode", Attr::Str("zeros")),
                    attr("align_corners", Attr::Int(*align_corners as i64)),
                ];
                o.node("GridSample", name, &[x, tn(node.inputs[1])], &[y], attrs);
            }
            Op::Softmax => o.node(
                "Softmax",
                name,
                &[x],
                &[y],
                vec![attr("axis", Attr::Int(1))],
            ),
            Op::Reshape => {
                let s = format!("{name}/shape");
                let dims: Vec<i64> = out_shape.iter().map(|&d| d as i64).collect();
                o.init(tensor_i64(&s, &[dims.len()], &dims));
                o.node("Reshape", name, &[x, &s], &[y], vec![]);
            }
            Op::BevPool => {
                let ctx = tn(node.inputs[1]);
                let cs = &graph.tensors[node.inputs[1]].shape;
                let (n, c, h, w) = (cs[0], cs[1], cs[2], cs[3]);
                let (ny, nx) = (out_shape[2], out_shape[3]);
                if in_shape[0] != n || in_shape[2] != h || in_shape[3] != w {
                    return Err(Error::invalid(format!(
                        "{name}: depth and context disagree"
                    )));
                }
                let p = tables.kept_points();
                let rd = format!("{name}.ranks_depth");
                let rf = format!("{name}.ranks_feat");
                let rb = format!("{name}.ranks_bev");
                let to64 = |v: &[u32]| v.iter().map(|&x| x as i64).collect::<Vec<_>>();
                o.init(tensor_i64(&rd, &[p], &to64(&tables.ranks_depth)));
                o.init(tensor_i64(&rf, &[p], &to64(&tables.ranks_feat)));
                o.init(tensor_i64(&rb, &[p, 1], &to64(&tables.ranks_bev)));
                let nm = |s: &str| format!("{name}/{s}");
                let (flat_s, ff_s, zs_s, r_s, ax_s) = (
                    nm("flat_shape"),
                    nm("feat_shape"),
                    nm("zeros_shape"),
                    nm("bev_shape"),
                    nm("axes"),
                );
                o.init(tensor_i64(&flat_s, &[1], &[-1]));
                o.init(tensor_i64(&ff_s, &[2], &[(n * h * w) as i64, c as i64]));
                o.init(tensor_i64(&zs_s, &[2], &[(ny * nx) as i64, c as i64]));
                o.init(tensor_i64(&r_s, &[4], &[1, ny as i64, nx as i64, c as i64]));
                o.init(tensor_i64(&ax_s, &[1], &[1]));
                let (df, dg, du, ft, fr, fg, pr, z, sc, rs) = (
                    nm("depth_flat"),
                    nm("depth_gather"),
                    nm("depth_col"),
                    nm("feat_nhwc"),
                    nm("feat_rows"),
                    nm("feat_gather"),
                    nm("product"),
                    nm("zeros"),
                    nm("scatter"),
                    nm("bev_nhwc"),
                );
                o.node("Reshape", &df, &[x, &flat_s], &[&df], vec![]);
                o.node(
                    "Gather",
                    &dg,
                    &[&df, &rd],
                    &[&dg],
                    vec![attr("axis", Attr::Int(0))],
                );
                o.node("Unsqueeze", &du, &[&dg, &ax_s], &[&du], vec![]);
                o.node(
                    "Transpose",
                    &ft,
                    &[ctx],
                    &[&ft],
                    vec![attr("perm", Attr::Ints(vec![0, 2, 3, 1]))],
                );
                o.node("Reshape", &fr, &[&ft, &ff_s], &[&fr], vec![]);
                o.node(
                    "Gather",
                    &fg,
                    &[&fr, &rf],
                    &[&fg],
                    vec![attr("axis", Attr::Int(0))],
                );
                o.node("Mul", &pr, &[&fg, &du], &[&pr], vec![]);
                o.node(
                    "ConstantOfShape",
                    &z,
                    &[&zs_s],
                    &[&z],
                    vec![attr(
                        "value",
                        Attr::Tensor(Box::new(tensor_f32("", &[1], &[0.0]))),
                    )],
                );
                o.node(
                    "ScatterND",
                    &sc,
                    &[&z, &rb, &pr],
                    &[&sc],
                    vec![attr("reduction", Attr::Str("add"))],
                );
                o.node("Reshape", &rs, &[&sc, &r_s], &[&rs], vec![]);
                o.node(
                    "Transpose",
                    name,
                    &[&rs],
                    &[y],
                    vec![attr("perm", Attr::Ints(vec![0, 3, 1, 2]))],
                );
            }
        }
    }
    for &t in &graph.inputs {
        o.graph
            .input
            .push(value_info(tn(t), &graph.tensors[t].shape));
    }
    for &t in &graph.outputs {
        o.graph
            .output
            .push(value_info(tn(t), &graph.tensors[t].shape));
    }
    // The names of the config's heads interface: the file reads as the model it describes.
    rename_values(&mut o.graph, &graph.config.heads.onnx_names())?;
    let mut model = ModelProto::new();
    model.ir_version = IR_VERSION;
    model.producer_name = "quadbev".into();
    model.producer_version = env!("CARGO_PKG_VERSION").into();
    model.graph = protobuf::MessageField::some(o.graph);
    model.opset_import.push(Default::default());
    if let Some(op) = model.opset_import.last_mut() {
        op.domain = String::new();
        op.version = OPSET;
    }
    encode(&model)
}

/// Exports to `path` (temporary file, then rename).
pub fn export_to_file(
    path: &std::path::Path,
    graph: &Graph,
    weights: &Weights,
    tables: &PoolTables,
) -> Result<()> {
    let bytes = export(graph, weights, tables)?;
    crate::write_atomically(path, &bytes)
}
