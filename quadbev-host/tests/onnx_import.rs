//! ONNX import: the exporter's file of a preset imports back into the same float network (same
//! tables, same outputs over a sequence with history), hand-made graphs exercise the folds and
//! patterns (batch norm folding, SiLU, shape arithmetic), and every refusal names the node.

use std::collections::BTreeMap;

use quadbev_host::bev::EgoPose;
use quadbev_host::float::exec::{pool_tables, test_images};
use quadbev_host::float::{Executor, Sequence};
use quadbev_host::graph::{build, Activation, NetConfig, Op};
use quadbev_host::onnx::import::{import, import_graph};
use quadbev_host::onnx::schema::{
    attr, encode, tensor_f32, tensor_i64, value_info, Attr, GraphProto, ModelProto, NodeProto,
};
use quadbev_host::rig::Rig;
use quadbev_host::weights::Weights;

/// Largest |a - b| / max |a| over one tensor.
fn rel_err(a: &[f32], b: &[f32]) -> f64 {
    assert_eq!(a.len(), b.len());
    let scale = a
        .iter()
        .fold(0f64, |m, &x| m.max(x.abs() as f64))
        .max(1e-30);
    a.iter()
        .zip(b)
        .fold(0f64, |m, (&x, &y)| m.max((x as f64 - y as f64).abs()))
        / scale
}

#[test]
fn the_exported_tiny_model_imports_back_into_the_same_network() {
    let cfg = NetConfig::tiny();
    let g = build(&cfg).unwrap();
    let w = Weights::synthetic(&g, 5);
    let rig = Rig::nuscenes_like(cfg.image_w as u32, cfg.image_h as u32);
    let t = pool_tables(&cfg, &rig).unwrap();
    let bytes = quadbev_host::onnx::export(&g, &w, &t).unwrap();
    let imp = import(&bytes, &cfg).unwrap();

    assert_eq!(imp.tables, t, "the pool tables are the exported ones");
    let names = |g: &quadbev_host::graph::Graph, ids: &[usize]| -> Vec<(String, Vec<usize>)> {
        ids.iter()
            .map(|&i| (g.tensors[i].name.clone(), g.tensors[i].shape.clone()))
            .collect()
    };
    assert_eq!(names(&imp.graph, &imp.graph.inputs), names(&g, &g.inputs));
    assert_eq!(names(&imp.graph, &imp.graph.outputs), names(&g, &g.outputs));
    // Every op of the built-in graph comes back (Linear as its 1x1 Conv2d), and so do the MACs
    // and parameters of every stage.
    assert_eq!(imp.graph.nodes.len(), g.nodes.len());
    for (a, b) in imp.graph.nodes.iter().zip(&g.nodes) {
        assert_eq!(a.stage, b.stage, "{}", b.name);
        let same_kind = std::mem::discriminant(&a.op) == std::mem::discriminant(&b.op)
            || matches!((&a.op, &b.op), (Op::Conv2d(_), Op::Linear { .. }));
        assert!(same_kind, "{}: {:?} for {:?}", b.name, a.op, b.op);
    }
    let points = t.kept_points() as u64;
    assert_eq!(imp.graph.stages(points), g.stages(points));

    let ex_ref = Executor::new(&g, &w, &t).unwrap();
    let ex_imp = Executor::new(&imp.graph, &imp.weights, &imp.tables).unwrap();
    let (mut s_ref, mut s_imp) = (Sequence::new(), Sequence::new());
    for f in 0..3 {
        let pose = EgoPose {
            x: 1.5 * f as f32,
            y: 0.2 * f as f32,
            yaw: 0.05 * f as f32,
        };
        let a = s_ref.step(&ex_ref, test_images(&cfg, f), pose).unwrap();
        let b = s_imp.step(&ex_imp, test_images(&cfg, f), pose).unwrap();
        assert_eq!(a.values.len(), g.outputs.len());
        // The same ops on the same weights in the same order: the same bits, not just close.
        for (name, v) in &a.values {
            let e = rel_err(v, &b.values[name]);
            assert!(
                v == &b.values[name],
                "frame {f} `{name}`: relative error {e:.3e}"
            );
        }
    }
}

/// Graph inputs or outputs: names and static shapes.
type Io<'a> = &'a [(&'a str, &'a [usize])];

/// A one-graph model: `nodes`, `inits`, float inputs and outputs of static shapes.
fn model(
    nodes: Vec<NodeProto>,
    inits: Vec<onnx_ir::TensorProto>,
    inputs: Io<'_>,
    outputs: Io<'_>,
    opset: i64,
) -> Vec<u8> {
    let mut g = GraphProto::new();
    g.name = "test".into();
    g.node = nodes;
    g.initializer = inits;
    g.input = inputs.iter().map(|(n, s)| value_info(n, s)).collect();
    g.output = outputs.iter().map(|(n, s)| value_info(n, s)).collect();
    let mut m = ModelProto::new();
    m.ir_version = 8;
    m.graph = protobuf::MessageField::some(g);
    m.opset_import.push(Default::default());
    if let Some(op) = m.opset_import.last_mut() {
        op.version = opset;
    }
    encode(&m).unwrap()
}

fn node(
    op: &str,
    name: &str,
    inputs: &[&str],
    outputs: &[&str],
    attrs: Vec<onnx_ir::AttributeProto>,
) -> NodeProto {
    let mut n = NodeProto::new();
    n.op_type = op.into();
    n.name = name.into();
    n.input = inputs.iter().map(|s| s.to_string()).collect();
    n.output = outputs.iter().map(|s| s.to_string()).collect();
    n.attribute = attrs;
    n
}

fn run1(bytes: &[u8], x: Vec<f32>) -> (quadbev_host::onnx::import::ImportedGraph, Vec<f32>) {
    let imp = import_graph(bytes, &NetConfig::tiny()).unwrap();
    let tables = quadbev_host::bev::PoolTables {
        cameras: 0,
        depth_bins: 0,
        feat_h: 0,
        feat_w: 0,
        nx: 0,
        ny: 0,
        ranks_depth: vec![],
        ranks_feat: vec![],
        ranks_bev: vec![],
        intervals: vec![],
    };
    let ex = Executor::new(&imp.graph, &imp.weights, &tables).unwrap();
    let name = imp.graph.tensors[imp.graph.inputs[0]].name.clone();
    let out = ex.run(&BTreeMap::from([(name, x)]), false).unwrap();
    let o = imp.graph.tensors[imp.graph.outputs[0]].name.clone();
    let v = out.values[&o].clone();
    (imp, v)
}

#[test]
fn batch_norm_folds_into_the_conv_and_silu_is_one_activation() {
    // x [1, 2, 3, 3] -> Conv 3x3 pad 1 (2 -> 2, no bias) -> BN -> Sigmoid/Mul (SiLU).
    let wv: Vec<f32> = (0..36).map(|i| (i as f32 - 17.0) * 0.05).collect();
    let (gamma, beta, mean, var) = ([1.5f32, 0.5], [0.1f32, -0.2], [0.3f32, -0.1], [0.8f32, 2.0]);
    let nodes = vec![
        node(
            "Conv",
            "/backbone/conv/Conv",
            &["x", "w"],
            &["c"],
            vec![
                attr("kernel_shape", Attr::Ints(vec![3, 3])),
                attr("pads", Attr::Ints(vec![1, 1, 1, 1])),
            ],
        ),
        node(
            "BatchNormalization",
            "/backbone/bn/BatchNormalization",
            &["c", "gamma", "beta", "mean", "var"],
            &["b"],
            vec![attr("epsilon", Attr::Float(1e-3))],
        ),
        node("Sigmoid", "/backbone/act/Sigmoid", &["b"], &["s"], vec![]),
        node("Mul", "/backbone/act/Mul", &["b", "s"], &["y"], vec![]),
    ];
    let inits = vec![
        tensor_f32("w", &[2, 2, 3, 3], &wv),
        tensor_f32("gamma", &[2], &gamma),
        tensor_f32("beta", &[2], &beta),
        tensor_f32("mean", &[2], &mean),
        tensor_f32("var", &[2], &var),
    ];
    let bytes = model(
        nodes,
        inits,
        &[("x", &[1, 2, 3, 3])],
        &[("y", &[1, 2, 3, 3])],
        17,
    );
    let x: Vec<f32> = (0..18).map(|i| ((i * 7) % 11) as f32 * 0.1 - 0.5).collect();
    let (imp, y) = run1(&bytes, x.clone());
    let ops: Vec<&Op> = imp.graph.nodes.iter().map(|n| &n.op).collect();
    assert!(
        matches!(ops[..], [Op::Conv2d(_), Op::Act(Activation::Silu)]),
        "{ops:?}"
    );
    // By hand: conv, then (c - mean) / sqrt(var + eps) * gamma + beta, then x * sigmoid(x).
    for o in 0..2 {
        for yy in 0..3i32 {
            for xx in 0..3i32 {
                let mut acc = 0f64;
                for i in 0..2 {
                    for ky in 0..3i32 {
                        for kx in 0..3i32 {
                            let (sy, sx) = (yy + ky - 1, xx + kx - 1);
                            if (0..3).contains(&sy) && (0..3).contains(&sx) {
                                let xv = x[(i * 9) as usize + (sy * 3 + sx) as usize] as f64;
                                let wk =
                                    wv[((o * 2 + i) * 9) as usize + (ky * 3 + kx) as usize] as f64;
                                acc += xv * wk;
                            }
                        }
                    }
                }
                let o = o as usize;
                let b = (acc - mean[o] as f64) / (var[o] as f64 + 1e-3).sqrt() * gamma[o] as f64
                    + beta[o] as f64;
                let want = b / (1.0 + (-b).exp());
                let got = y[o * 9 + (yy * 3 + xx) as usize] as f64;
                assert!((got - want).abs() < 1e-5, "{o},{yy},{xx}: {got} vs {want}");
            }
        }
    }
}

#[test]
fn shape_arithmetic_folds_into_a_reshape() {
    // PyTorch's x.view(x.size(0), -1, h, w) : Shape -> Gather -> Unsqueeze -> Concat -> Reshape.
    let nodes = vec![
        node("Shape", "shape", &["x"], &["s"], vec![]),
        node(
            "Gather",
            "g0",
            &["s", "zero"],
            &["n"],
            vec![attr("axis", Attr::Int(0))],
        ),
        node("Unsqueeze", "u0", &["n", "axes"], &["n1"], vec![]),
        node(
            "Concat",
            "cat",
            &["n1", "rest"],
            &["spec"],
            vec![attr("axis", Attr::Int(0))],
        ),
        node("Reshape", "view", &["x", "spec"], &["r"], vec![]),
        node("Relu", "relu", &["r"], &["y"], vec![]),
    ];
    let inits = vec![
        tensor_i64("zero", &[], &[0]),
        tensor_i64("axes", &[1], &[0]),
        tensor_i64("rest", &[3], &[-1, 2, 2]),
    ];
    let bytes = model(
        nodes,
        inits,
        &[("x", &[1, 8, 1, 1])],
        &[("y", &[1, 2, 2, 2])],
        13,
    );
    let x: Vec<f32> = (0..8).map(|i| i as f32 - 4.0).collect();
    let (imp, y) = run1(&bytes, x.clone());
    assert_eq!(
        imp.graph.nodes.len(),
        2,
        "Shape, Gather, Unsqueeze and Concat fold away"
    );
    assert_eq!(y, x.iter().map(|v| v.max(0.0)).collect::<Vec<_>>());
}

fn refusal(bytes: &[u8]) -> String {
    import_graph(bytes, &NetConfig::tiny())
        .unwrap_err()
        .to_string()
}

#[test]
fn refusals_name_the_node_the_op_and_what_is_supported() {
    let relu = |op: &str, attrs| node(op, "/head/act", &["x"], &["y"], attrs);
    let io: (Io<'_>, Io<'_>) = (&[("x", &[1, 2, 4, 4])], &[("y", &[1, 2, 4, 4])]);
    // An op the importer does not lower.
    let e = refusal(&model(vec![relu("Erf", vec![])], vec![], io.0, io.1, 17));
    assert!(
        e.contains("`/head/act` (Erf)") && e.contains("supported: Conv"),
        "{e}"
    );
    // An attribute it would otherwise ignore.
    let e = refusal(&model(
        vec![relu("Relu", vec![attr("alpha", Attr::Float(0.1))])],
        vec![],
        io.0,
        io.1,
        17,
    ));
    assert!(
        e.contains("(Relu)") && e.contains("attribute `alpha`"),
        "{e}"
    );
    // Per-axis strides the engine's convolution cannot take.
    let conv = node(
        "Conv",
        "/backbone/c",
        &["x", "w"],
        &["y"],
        vec![attr("strides", Attr::Ints(vec![1, 2]))],
    );
    let e = refusal(&model(
        vec![conv],
        vec![tensor_f32("w", &[2, 2, 1, 1], &[1.0; 4])],
        io.0,
        &[("y", &[1, 2, 4, 2])],
        17,
    ));
    assert!(
        e.contains("`/backbone/c` (Conv)") && e.contains("strides [1, 2]"),
        "{e}"
    );
    // Opset and dynamic shapes.
    let e = refusal(&model(vec![relu("Relu", vec![])], vec![], io.0, io.1, 11));
    assert!(e.contains("opset 11 is not supported"), "{e}");
    let mut bytes_dyn = model(vec![relu("Relu", vec![])], vec![], io.0, io.1, 17);
    let mut m = <ModelProto as protobuf::Message>::parse_from_bytes(&bytes_dyn).unwrap();
    if let Some(d) = m.graph.mut_or_insert_default().input[0]
        .type_
        .mut_or_insert_default()
        .mut_tensor_type()
        .shape
        .mut_or_insert_default()
        .dim
        .first_mut()
    {
        d.set_dim_param("batch".into());
    }
    bytes_dyn = encode(&m).unwrap();
    let e = refusal(&bytes_dyn);
    assert!(e.contains("`x`") && e.contains("dynamic dimension"), "{e}");
    // Not a model at all, and a model cut short: errors, not panics.
    assert!(refusal(b"not a model").contains("not an ONNX model"));
    let cfg = NetConfig::tiny();
    let g = build(&cfg).unwrap();
    let w = Weights::synthetic(&g, 1);
    let t = pool_tables(&cfg, &Rig::nuscenes_like(192, 64)).unwrap();
    let full = quadbev_host::onnx::export(&g, &w, &t).unwrap();
    for cut in [10, full.len() / 3, full.len() - 1] {
        assert!(import(&full[..cut], &cfg).is_err(), "cut at {cut}");
    }
    // The exported model against a config of other sizes: the interface says what differs.
    let mut other = NetConfig::tiny();
    other.det.classes = 3;
    let e = import(&full, &other).unwrap_err().to_string();
    assert!(
        e.contains("outputs are not those of config") && e.contains("det.heatmap"),
        "{e}"
    );
}
