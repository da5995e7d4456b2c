//! ONNX import: the exporter's file of a preset imports back into the same float network (same
//! tables, same outputs over a sequence with history), hand-made graphs exercise the folds and
//! patterns (batch norm folding, SiLU, shape arithmetic), and every refusal names the node.

mod common;

use std::collections::BTreeMap;

use common::{quadbev, temp_dir};
use quadbev_core::model::{Blob, SectionKind};
use quadbev_host::int8::build::Recipe;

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
    let tables = quadbev_host::bev::PoolTables::default();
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

#[test]
fn forms_the_engine_would_compute_differently_are_refused() {
    // Found by the backend node conformance suite's probes (tests/onnx_conformance.rs):
    // a pool padded by the kernel size or more (the engine's pools need pads < kernel) ...
    let io: (Io<'_>, Io<'_>) = (&[("x", &[1, 2, 4, 4])], &[("y", &[1, 2, 7, 7])]);
    for op in ["MaxPool", "AveragePool"] {
        let pool = node(
            op,
            "/p",
            &["x"],
            &["y"],
            vec![
                attr("kernel_shape", Attr::Ints(vec![2, 2])),
                attr("pads", Attr::Ints(vec![2, 2, 2, 2])),
            ],
        );
        let e = refusal(&model(vec![pool], vec![], io.0, io.1, 17));
        assert!(
            e.contains(&format!("`/p` ({op})")) && e.contains("pads 2"),
            "{e}"
        );
    }
    // ... and a Resize scale that floors to an integer factor (2.2 on 4 -> 8): ONNX maps the
    // output back with 2.2, so other source pixels than a factor of 2.
    let resize = node(
        "Resize",
        "/up",
        &["x", "", "s"],
        &["y"],
        vec![
            attr("mode", Attr::Str("nearest")),
            attr("coordinate_transformation_mode", Attr::Str("asymmetric")),
            attr("nearest_mode", Attr::Str("floor")),
        ],
    );
    let e = refusal(&model(
        vec![resize],
        vec![tensor_f32("s", &[4], &[1.0, 1.0, 2.2, 2.2])],
        io.0,
        &[("y", &[1, 2, 8, 8])],
        17,
    ));
    assert!(
        e.contains("`/up` (Resize)") && e.contains("integer scales"),
        "{e}"
    );
}

/// Every section of a blob but its Meta, which names where the weights came from.
fn sections_but_meta(blob: &[u8]) -> Vec<(Option<SectionKind>, Vec<u8>)> {
    Blob::parse(blob)
        .unwrap()
        .sections()
        .filter(|s| s.kind() != Some(SectionKind::Meta))
        .map(|s| (s.kind(), s.bytes().to_vec()))
        .collect()
}

#[test]
fn the_imported_tiny_model_quantizes_to_the_same_int8_model() {
    let cfg = NetConfig::tiny();
    let dir = temp_dir("onnx-import", "int8");
    let onnx = dir.join("tiny.onnx");
    let mut r = Recipe::builtin(cfg.clone());
    r.weights = quadbev_host::trained::WeightSource::Synthetic(2);
    (r.calib_scenes, r.calib_frames) = (2, 2);
    let net = r.float_net().unwrap();
    quadbev_host::onnx::export_to_file(&onnx, &net.graph, &net.weights, &net.tables).unwrap();
    let reference = r.build(&net).unwrap();
    let mut ri = r.clone();
    ri.onnx_file = Some(onnx);
    let imported_net = ri.float_net().unwrap();
    let imported = ri.build(&imported_net).unwrap();
    assert_eq!(imported.meta.onnx.as_deref(), Some("tiny.onnx"));
    assert_eq!(reference.meta.onnx, None);
    // Graph, weights, plan, rig and heads sections: the same bytes, so the same INT8 outputs.
    let (a, b) = (
        sections_but_meta(&reference.blob),
        sections_but_meta(&imported.blob),
    );
    assert!(a.len() >= 5);
    assert_eq!(a, b);
    std::fs::remove_dir_all(&dir).ok();
}

fn ok(args: &[&str]) -> String {
    let o = quadbev(args);
    assert!(
        o.status.success(),
        "quadbev {args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

#[test]
fn import_validate_plan_and_run_through_the_cli() {
    let dir = temp_dir("onnx-import", "cli");
    let p = |n: &str| dir.join(n).to_string_lossy().into_owned();
    let (onnx, model) = (p("tiny.onnx"), p("tiny.qbev"));
    ok(&[
        "export-onnx",
        "--preset",
        "tiny",
        "--seed",
        "4",
        "--out",
        &onnx,
    ]);
    let info = ok(&["info", "--onnx", &onnx]);
    assert!(info.contains("bev pool: 3584 of"), "{info}");
    let out = ok(&[
        "import",
        &onnx,
        "--calib-scenes",
        "1",
        "--calib-frames",
        "2",
        "--out",
        &model,
    ]);
    assert!(out.contains("weights tiny.onnx"), "{out}");
    // The blob remembers the import: validate and plan --model want the file again.
    let o = quadbev(&["validate", "--model", &model, "--frames", "1"]);
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("imported from the ONNX model `tiny.onnx`: give it with --onnx"),
        "{e}"
    );
    let v = ok(&[
        "validate", "--model", &model, "--onnx", &onnx, "--frames", "1",
    ]);
    assert!(v.contains("det"), "{v}");
    ok(&["plan", "--model", &model, "--onnx", &onnx]);
    ok(&["run", "--model", &model, "--onnx", &onnx, "--frames", "1"]);
    let o = quadbev(&[
        "run",
        "--model",
        &model,
        "--preset",
        "tiny",
        "--onnx",
        &p("other.onnx"),
        "--frames",
        "1",
    ]);
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("was built from the ONNX model `tiny.onnx`")
    );
    // float-run on the imported model equals float-run on the built-in one with its seed.
    let a = ok(&["float-run", "--onnx", &onnx, "--frames", "1", "--json"]);
    let b = ok(&["float-run", "--seed", "4", "--frames", "1", "--json"]);
    let strip = |s: &str| -> serde_json::Value {
        let mut v: serde_json::Value = serde_json::from_str(s).unwrap();
        for f in v["frames"].as_array_mut().into_iter().flatten() {
            if let Some(o) = f.as_object_mut() {
                o.retain(|k, _| !k.contains("seconds"));
            }
        }
        v
    };
    assert_eq!(strip(&a), strip(&b));
    // The firmware case of the imported model: the blob, the frames and the generated sizes.
    ok(&[
        "firmware-case",
        "--model",
        &model,
        "--frames",
        "2",
        "--out",
        &p("case"),
    ]);
    assert_eq!(
        common::names(&dir.join("case")),
        ["blob.qbev", "frames.bin", "generated.rs"]
    );
    assert_eq!(
        std::fs::read(dir.join("case/blob.qbev")).unwrap(),
        std::fs::read(&model).unwrap()
    );
    let o = quadbev(&[
        "firmware-case",
        "--model",
        &p("missing.qbev"),
        "--out",
        &p("case2"),
    ]);
    assert!(!o.status.success() && !dir.join("case2").exists());
    // --onnx where no network is built, and with --weights, are refused; nothing is written.
    let o = quadbev(&["scene", "--onnx", &onnx, "--out", &p("scene")]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("scene does not take --onnx"));
    assert!(!dir.join("scene").exists());
    let o = quadbev(&[
        "quantize",
        "--onnx",
        &onnx,
        "--weights",
        &p("w.safetensors"),
        "--out",
        &p("x.qbev"),
    ]);
    assert!(!o.status.success() && !dir.join("x.qbev").exists());
    std::fs::remove_dir_all(&dir).ok();
}

/// A committed `torch.onnx.export` fixture (tools/torch/make_fixtures.sh, MODEL_CARD.md).
fn fixture(name: &str) -> std::path::PathBuf {
    std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/onnx")
        .join(name)
}

/// The config of the second fixture (tools/torch/configs/other.toml) with its heads interface
/// (other_heads.toml: the file's own input and output names, its decoder settings).
fn other_config() -> NetConfig {
    let d = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tools/torch/configs");
    NetConfig::from_file(&d.join("other.toml"), Some("tiny"))
        .and_then(|c| c.with_heads_file(&d.join("other_heads.toml")))
        .unwrap()
}

/// Imports `file` for `cfg` and runs it and the built-in network with synthetic weights of
/// `seed` over 3 frames: the largest relative error over every output.
fn torch_vs_builtin(file: &str, cfg: &NetConfig, seed: u64) -> f64 {
    let imp = quadbev_host::onnx::import::import_file(&fixture(file), cfg).unwrap();
    let g = build(cfg).unwrap();
    let w = Weights::synthetic(&g, seed);
    let t = pool_tables(
        cfg,
        &Rig::nuscenes_like(cfg.image_w as u32, cfg.image_h as u32),
    )
    .unwrap();
    assert_eq!(
        imp.tables, t,
        "{file}: the rank tables are the default rig's"
    );
    let points = t.kept_points() as u64;
    assert_eq!(imp.graph.macs_total(points), g.macs_total(points));
    assert_eq!(imp.graph.params_total(), g.params_total());
    let stages = |g: &quadbev_host::graph::Graph| -> Vec<(String, u64, u64)> {
        g.stages(points)
            .into_iter()
            .map(|s| (s.name, s.macs, s.params))
            .collect()
    };
    assert_eq!(
        stages(&imp.graph),
        stages(&g),
        "{file}: per-stage MACs and parameters"
    );
    let ex_ref = Executor::new(&g, &w, &t).unwrap();
    let ex_imp = Executor::new(&imp.graph, &imp.weights, &imp.tables).unwrap();
    let (mut s_ref, mut s_imp) = (Sequence::new(), Sequence::new());
    let mut worst = 0f64;
    for f in 0..3 {
        let pose = EgoPose {
            x: 1.2 * f as f32,
            y: 0.1 * f as f32,
            yaw: 0.04 * f as f32,
        };
        let a = s_ref.step(&ex_ref, test_images(cfg, f), pose).unwrap();
        let b = s_imp.step(&ex_imp, test_images(cfg, f), pose).unwrap();
        for (name, v) in &a.values {
            worst = worst.max(rel_err(v, &b.values[name]));
        }
    }
    worst
}

#[test]
fn a_torch_export_of_tiny_imports_to_the_builtin_network() {
    let e = torch_vs_builtin("tiny_torch.onnx", &NetConfig::tiny(), 0);
    println!("tiny_torch.onnx vs the built-in tiny network: max relative error {e:.3e}");
    assert!(e <= 1e-5, "{e:.3e}");
}

#[test]
fn a_torch_export_of_another_shape_imports_to_its_network() {
    let cfg = other_config();
    assert_eq!(cfg.frames, 1, "no temporal history");
    let e = torch_vs_builtin("other_torch.onnx", &cfg, 1);
    println!("other_torch.onnx vs the built-in network of other.toml: max relative error {e:.3e}");
    assert!(e <= 1e-5, "{e:.3e}");
    // The tiny config does not describe it: the interface check says so.
    let err =
        quadbev_host::onnx::import::import_file(&fixture("other_torch.onnx"), &NetConfig::tiny())
            .unwrap_err()
            .to_string();
    assert!(err.contains("not those of config `tiny`"), "{err}");
}

/// The firmware's report lines (decoded results and output digests, every head) of `blob`
/// over 4 frames of synthetic scene 3.
fn int8_reports(blob: &[u8], rig: &Rig) -> Vec<String> {
    let m = quadbev_host::int8::sim::HostModel::from_bytes(blob).unwrap();
    let frames = quadbev_host::frames::scene_frames(3, 4, rig).unwrap();
    let all = |_: usize| quadbev_core::exec::HeadMask::ALL;
    m.frame_reports(&frames, &all)
        .unwrap()
        .iter()
        .map(|r| r.to_string())
        .collect()
}

#[test]
fn the_torch_export_of_tiny_quantizes_to_the_safetensors_routes_int8_model() {
    let cfg = NetConfig::tiny();
    let mut r = Recipe::builtin(cfg.clone());
    // The fixture holds the synthetic weights of seed 0 (tools/torch/MODEL_CARD.md).
    r.weights = quadbev_host::trained::WeightSource::Synthetic(0);
    (r.calib_scenes, r.calib_frames) = (2, 2);
    let reference = r.build(&r.float_net().unwrap()).unwrap();
    let mut ri = r.clone();
    ri.onnx_file = Some(fixture("tiny_torch.onnx"));
    let net = ri.float_net().unwrap();
    let imported = ri.build(&net).unwrap();
    assert_eq!(imported.meta.onnx.as_deref(), Some("tiny_torch.onnx"));
    let rig = Rig::nuscenes_like(cfg.image_w as u32, cfg.image_h as u32);
    assert_eq!(
        int8_reports(&imported.blob, &rig),
        int8_reports(&reference.blob, &rig)
    );
}

/// The tiny network's export with synthetic weights of `seed`, parsed, and its import.
fn tiny_export(seed: u64) -> (ModelProto, quadbev_host::onnx::import::Imported) {
    let cfg = NetConfig::tiny();
    let g = build(&cfg).unwrap();
    let w = Weights::synthetic(&g, seed);
    let t = pool_tables(&cfg, &Rig::nuscenes_like(192, 64)).unwrap();
    let bytes = quadbev_host::onnx::export(&g, &w, &t).unwrap();
    let standard = import(&bytes, &cfg).unwrap();
    let m = <ModelProto as protobuf::Message>::parse_from_bytes(&bytes).unwrap();
    (m, standard)
}

/// The outputs of one tiny frame of an imported model.
fn first_frame(imp: &quadbev_host::onnx::import::Imported) -> BTreeMap<String, Vec<f32>> {
    let cfg = NetConfig::tiny();
    let ex = Executor::new(&imp.graph, &imp.weights, &imp.tables).unwrap();
    Sequence::new()
        .step(&ex, test_images(&cfg, 0), EgoPose::default())
        .unwrap()
        .values
}

#[test]
fn the_custom_domain_bev_pool_node_imports_as_the_standard_form_does() {
    // The tiny export with its standard-op pool (every node named `view.bev_pool...`)
    // replaced by one `quadbev.BevPool` node over the same rank initializers.
    let cfg = NetConfig::tiny();
    let (mut m, standard) = tiny_export(6);
    let graph = m.graph.mut_or_insert_default();
    let first = graph
        .node
        .iter()
        .position(|n| n.name.starts_with("view.bev_pool"))
        .unwrap();
    let depth = graph.node[first].input[0].clone();
    let ctx = graph
        .node
        .iter()
        .find(|n| n.name == "view.bev_pool/feat_nhwc")
        .unwrap()
        .input[0]
        .clone();
    graph.node.retain(|n| !n.name.starts_with("view.bev_pool"));
    let mut pool = node(
        "BevPool",
        "view.bev_pool",
        &[
            &depth,
            &ctx,
            "view.bev_pool.ranks_depth",
            "view.bev_pool.ranks_feat",
            "view.bev_pool.ranks_bev",
        ],
        &["bev_curr"],
        vec![attr("bev_shape", Attr::Ints(vec![32, 32]))],
    );
    pool.domain = "quadbev".into();
    graph.node.insert(first, pool);
    let custom = import(&encode(&m).unwrap(), &cfg).unwrap();
    assert_eq!(custom.tables, standard.tables);
    assert_eq!(custom.graph.nodes.len(), standard.graph.nodes.len());
    assert!(
        first_frame(&custom) == first_frame(&standard),
        "the same outputs"
    );
    // Its refusals: another op of the domain, a missing shape.
    let mut bad = m.clone();
    let n = &mut bad.graph.mut_or_insert_default().node[first];
    n.attribute.clear();
    let e = import(&encode(&bad).unwrap(), &cfg)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("(BevPool)") && e.contains("bev_shape = [ny, nx] is required"),
        "{e}"
    );
    bad.graph.mut_or_insert_default().node[first].op_type = "Pool".into();
    let e = import(&encode(&bad).unwrap(), &cfg)
        .unwrap_err()
        .to_string();
    assert!(e.contains("has one op, BevPool"), "{e}");
}

#[test]
fn a_rig_given_with_an_imported_model_rebuilds_its_tables() {
    // The cameras 0.4 m higher: other points fall in other cells.
    let cfg = NetConfig::tiny();
    let mut rig = Rig::nuscenes_like(cfg.image_w as u32, cfg.image_h as u32);
    for c in &mut rig.cameras {
        c.translation[2] += 0.4;
    }
    let mut r = Recipe::builtin(cfg.clone());
    r.onnx_file = Some(fixture("tiny_torch.onnx"));
    let own = r.float_net().unwrap().tables;
    r.rig = Some(rig.clone());
    let net = r.float_net().unwrap();
    assert_eq!(net.tables, pool_tables(&cfg, &rig).unwrap());
    assert_ne!(net.tables, own, "the rig moved points");
    assert_eq!(net.rig, rig, "and it is the blob's rig");
}

#[test]
fn bevdet_tables_for_a_model_trained_with_bevdet_code() {
    // `pool_convention = "bevdet"` in a config: BEVDet's frustum (linspace) and cell rule
    // (truncation); absent, the project's, and a config without it serializes as before.
    let dir = temp_dir("onnx-import", "bevdet");
    let file = dir.join("bevdet.toml");
    std::fs::write(&file, "preset = \"tiny\"\npool_convention = \"bevdet\"\n").unwrap();
    let cfg = NetConfig::from_file(&file, Some("tiny")).unwrap();
    assert!(!serde_json::to_string(&NetConfig::tiny())
        .unwrap()
        .contains("pool_convention"));
    let rig = Rig::nuscenes_like(cfg.image_w as u32, cfg.image_h as u32);
    let bevdet = pool_tables(&cfg, &rig).unwrap();
    let ours = pool_tables(&NetConfig::tiny(), &rig).unwrap();
    assert_ne!(bevdet.ranks_bev, ours.ranks_bev);
    // An imported model with that config and a rig: its tables rebuilt the BEVDet way.
    let mut r = Recipe::builtin(cfg.clone());
    r.onnx_file = Some(fixture("tiny_torch.onnx"));
    r.rig = Some(rig);
    assert_eq!(r.float_net().unwrap().tables, bevdet);
    std::fs::remove_dir_all(&dir).ok();
}

/// The decoded box count of every frame of a `run --json` report.
fn run_boxes(json: &str) -> Vec<u64> {
    let v: serde_json::Value = serde_json::from_str(json).unwrap();
    v["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["boxes"].as_u64().unwrap())
        .collect()
}

/// A model whose inputs and outputs have its trainer's names imports with a heads file that
/// maps them; the file's decoder settings are the blob's Heads section, which `run` decodes
/// with; nothing else of the blob changes; the exporter writes the same names back.
#[test]
fn a_heads_file_maps_the_models_names_and_sets_its_decoders() {
    let dir = temp_dir("onnx-import", "heads");
    let p = |n: &str| dir.join(n).to_string_lossy().into_owned();
    let heads = p("heads.toml");
    std::fs::write(
        &heads,
        "[inputs]\nimgs = \"images\"\n\
         [outputs]\nheatmap = \"det.heatmap\"\nbox_reg = \"det.reg\"\nbev_seg = \"map.logits\"\nvoxels = \"occ.logits\"\n\
         [det]\nscore_threshold = 0.2\nmax_per_task = 3\ntop_k = 50\n\
         groups = [{ classes = 4, nms_radius = 2.0 }, { classes = 6, nms_radius = 0.5 }]\n\
         [lane]\nconfidence_threshold = 0.25\ncluster_distance = 0.8\nmin_cells = 2\n\
         [occ]\nfree_class = 0\n",
    )
    .unwrap();
    let (named, plain) = (p("named.onnx"), p("plain.onnx"));
    let seed = ["--preset", "tiny", "--seed", "4"];
    ok(&[
        &["export-onnx"],
        &seed[..],
        &["--heads", &heads, "--out", &named],
    ]
    .concat());
    ok(&[&["export-onnx"], &seed[..], &["--out", &plain]].concat());
    let m = <ModelProto as protobuf::Message>::parse_from_bytes(&std::fs::read(&named).unwrap())
        .unwrap();
    let outs: Vec<&str> = m.graph.output.iter().map(|o| o.name.as_str()).collect();
    assert!(
        outs.contains(&"heatmap") && outs.contains(&"voxels"),
        "{outs:?}"
    );
    assert!(
        !outs.contains(&"det.heatmap") && outs.contains(&"det.dim"),
        "{outs:?}"
    );
    assert_eq!(m.graph.input[0].name, "imgs");

    // Without the heads file the names are not the engine's: refused, nothing written.
    let calib = ["--calib-scenes", "1", "--calib-frames", "2"];
    let o = quadbev(&[&["import", &named], &calib[..], &["--out", &p("x.qbev")]].concat());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && !dir.join("x.qbev").exists(), "{e}");
    assert!(
        e.contains("missing images [6, 3, 64, 192]") && e.contains("[inputs] table"),
        "{e}"
    );
    // A name the model does not have, or a bad setting, names the key.
    let typo = p("typo.toml");
    let refused = |text: &str| -> String {
        std::fs::write(&typo, text).unwrap();
        let args = [
            &["import", &named, "--heads", &typo],
            &calib[..],
            &["--out", &p("x.qbev")],
        ];
        let o = quadbev(&args.concat());
        assert!(!o.status.success());
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let e = refused("[outputs]\nheatmapp = \"det.heatmap\"\n");
    assert!(
        e.contains("[outputs] renames `heatmapp`, which is not one of"),
        "{e}"
    );
    let e = refused("[occ]\nfree_class = 40\n");
    assert!(
        e.contains("typo.toml") && e.contains("occ.free_class 40"),
        "{e}"
    );
    assert!(!dir.join("x.qbev").exists());

    let (mn, mp) = (p("named.qbev"), p("plain.qbev"));
    ok(&[
        &["import", &named, "--heads", &heads],
        &calib[..],
        &["--out", &mn],
    ]
    .concat());
    ok(&[&["import", &plain], &calib[..], &["--out", &mp]].concat());
    let (bn, bp) = (std::fs::read(&mn).unwrap(), std::fs::read(&mp).unwrap());
    // The Heads section holds the file's settings.
    let blob = Blob::parse(&bn).unwrap();
    let h = quadbev_core::model::heads::Heads::from_blob(&blob).unwrap();
    let s = h.settings();
    let det = s.det.as_ref().unwrap();
    assert_eq!(
        (
            det.config.score_threshold,
            det.config.max_per_task,
            det.top_k
        ),
        (0.2, 3, 50)
    );
    let groups: Vec<(u8, usize, f32)> = det
        .groups
        .iter()
        .map(|g| (g.first_class, g.classes, g.nms_radius))
        .collect();
    assert_eq!(groups, [(0, 4, 2.0), (4, 6, 0.5)]);
    let lane = s.lane.as_ref().unwrap().config;
    assert_eq!(
        (
            lane.confidence_threshold,
            lane.cluster_distance,
            lane.min_cells
        ),
        (0.25, 0.8, 2)
    );
    assert_eq!(s.occ.as_ref().unwrap().config.free_class, 0);
    // Everything but the Meta and the Heads section is the plain import's.
    let but_heads = |b: &[u8]| -> Vec<(Option<SectionKind>, Vec<u8>)> {
        sections_but_meta(b)
            .into_iter()
            .filter(|(k, _)| *k != Some(SectionKind::Heads))
            .collect()
    };
    assert_eq!(but_heads(&bn), but_heads(&bp));
    assert_ne!(sections_but_meta(&bn), sections_but_meta(&bp));

    // run decodes with them: at most 3 boxes in each of 2 groups, where the defaults keep
    // hundreds of this untrained model's boxes.
    let frames = ["--frames", "2", "--json"];
    let rn = run_boxes(&ok(&[&["run", "--model", &mn], &frames[..]].concat()));
    let rp = run_boxes(&ok(&[&["run", "--model", &mp], &frames[..]].concat()));
    assert!(rn.iter().all(|&n| (1..=6).contains(&n)), "{rn:?}");
    assert!(rp.iter().all(|&n| n > 6), "{rp:?}");
    // The blob's heads interface re-imports the file for validate and plan; a check against
    // other heads says so.
    ok(&[
        "validate", "--model", &mn, "--onnx", &named, "--frames", "1",
    ]);
    ok(&["plan", "--model", &mn, "--onnx", &named]);
    ok(&["run", "--model", &mn, "--preset", "tiny", "--frames", "1"]);
    let o = quadbev(&[
        "validate", "--model", &mn, "--onnx", &named, "--heads", &typo,
    ]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("occ.free_class 40"), "{e}");
    let other = p("other.toml");
    std::fs::write(
        &other,
        std::fs::read_to_string(&heads)
            .unwrap()
            .replace("free_class = 0", "free_class = 1"),
    )
    .unwrap();
    let o = quadbev(&["plan", "--model", &mn, "--onnx", &named, "--heads", &other]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("a different heads interface"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

/// PyTorch's `scatter_add(0, ranks_bev.unsqueeze(1).expand(-1, C), product)` form of the
/// pool (what `tools/torch/export.py --pool scatter_add` exports: `ScatterElements` with the
/// expanded indices folded into a `[P, C]` constant) imports to the same tables and outputs as
/// the `ScatterND` form; indices that send one point's channels to two cells are refused.
#[test]
fn the_scatter_add_form_of_the_bev_pool_imports_as_the_standard_form_does() {
    use quadbev_host::onnx::schema::{read_tensor, Data};
    let cfg = NetConfig::tiny();
    let (mut m, standard) = tiny_export(7);
    let graph = m.graph.mut_or_insert_default();
    let k = graph
        .node
        .iter()
        .position(|n| n.op_type == "ScatterND")
        .unwrap();
    let idx_name = graph.node[k].input[1].clone();
    let init = graph
        .initializer
        .iter()
        .find(|i| i.name == idx_name)
        .unwrap();
    let (dims, Data::I64(rb)) = read_tensor(init).unwrap() else {
        panic!("int64 ranks_bev")
    };
    assert_eq!(dims, [rb.len(), 1]);
    let c = cfg.context_channels;
    let expanded: Vec<i64> = rb.iter().flat_map(|&r| std::iter::repeat_n(r, c)).collect();
    graph
        .initializer
        .push(tensor_i64("expand", &[rb.len(), c], &expanded));
    let n = &mut graph.node[k];
    n.op_type = "ScatterElements".into();
    n.input[1] = "expand".into();
    n.attribute = vec![
        attr("reduction", Attr::Str("add")),
        attr("axis", Attr::Int(0)),
    ];
    let scatter = import(&encode(&m).unwrap(), &cfg).unwrap();
    assert_eq!(scatter.tables, standard.tables);
    assert_eq!(scatter.graph.nodes.len(), standard.graph.nodes.len());
    assert!(
        first_frame(&scatter) == first_frame(&standard),
        "the same outputs"
    );
    // A row naming two cells, another axis: refused, naming the node.
    let mut bad = m.clone();
    let gb = bad.graph.mut_or_insert_default();
    let mut two = expanded.clone();
    two[5 * c + 1] += 1;
    gb.initializer.retain(|i| i.name != "expand");
    gb.initializer
        .push(tensor_i64("expand", &[rb.len(), c], &two));
    let e = import(&encode(&bad).unwrap(), &cfg)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("(ScatterElements)") && e.contains("indices row 5 names more than one cell"),
        "{e}"
    );
    let mut bad = m.clone();
    bad.graph.mut_or_insert_default().node[k].attribute[1] = attr("axis", Attr::Int(1));
    let e = import(&encode(&bad).unwrap(), &cfg)
        .unwrap_err()
        .to_string();
    assert!(e.contains("axis 0, reduction add only"), "{e}");
}

/// The ops without a kernel of their own, against values worked out here: a tensor with a
/// per-channel or scalar constant (Mul, Sub, Div, constant - tensor) as one depthwise 1x1
/// conv each, Slice and Split on the channels as channel-picking 1x1 convs, HardSwish and
/// HardSigmoid, GlobalAveragePool -> Flatten -> Gemm (nn.Linear's transB = 1) as a Linear over
/// `[N][K][1][1]`, and Unsqueeze -> Squeeze of a tensor as Reshapes.
#[test]
fn constants_slices_splits_hard_activations_and_gemm_lower_onto_convs_and_linears() {
    let x: Vec<f32> = (0..16).map(|i| i as f32 * 0.37 - 2.5).collect(); // [1][4][2][2]
    let k = [0.5f32, -1.0, 2.0, 3.0];
    let d = [2.0f32, 4.0, -0.5, 1.0];
    let (wg, bg) = ([0.1f32, -0.2, 0.3, 0.4, 0.5, -0.6], [0.05f32, -0.25]);
    let i64s = |v: &[i64]| v.to_vec();
    let bytes = model(
        vec![
            node("Mul", "m", &["x", "k"], &["y1"], vec![]),
            node("Sub", "s", &["y1", "half"], &["y2"], vec![]),
            node("Div", "d", &["y2", "dk"], &["y3"], vec![]),
            node("Sub", "r", &["one", "y3"], &["y4"], vec![]),
            node(
                "Slice",
                "sl",
                &["y4", "st", "en", "ax", "sp"],
                &["odd"],
                vec![],
            ),
            node(
                "Split",
                "sp3",
                &["y4", "sizes"],
                &["a", "b"],
                vec![attr("axis", Attr::Int(1))],
            ),
            node("HardSwish", "hs", &["b"], &["hsw"], vec![]),
            node(
                "HardSigmoid",
                "hg",
                &["a"],
                &["hsg"],
                vec![
                    attr("alpha", Attr::Float(0.3)),
                    attr("beta", Attr::Float(0.4)),
                ],
            ),
            node("GlobalAveragePool", "gap", &["hsw"], &["pooled"], vec![]),
            node("Flatten", "fl", &["pooled"], &["flat"], vec![]),
            node(
                "Gemm",
                "fc",
                &["flat", "fc.weight", "fc.bias"],
                &["g"],
                vec![attr("transB", Attr::Int(1))],
            ),
            node("Unsqueeze", "u", &["g", "ax2"], &["gu"], vec![]),
            node("Squeeze", "q", &["gu", "ax2"], &["gq"], vec![]),
        ],
        vec![
            tensor_f32("k", &[1, 4, 1, 1], &k),
            tensor_f32("half", &[], &[0.5]),
            tensor_f32("dk", &[4, 1, 1], &d),
            tensor_f32("one", &[1], &[1.0]),
            tensor_i64("st", &[1], &i64s(&[1])),
            tensor_i64("en", &[1], &i64s(&[i64::MAX])),
            tensor_i64("ax", &[1], &i64s(&[1])),
            tensor_i64("sp", &[1], &i64s(&[2])),
            tensor_i64("sizes", &[2], &i64s(&[1, 3])),
            tensor_f32("fc.weight", &[2, 3], &wg),
            tensor_f32("fc.bias", &[2], &bg),
            tensor_i64("ax2", &[1], &i64s(&[2])),
        ],
        &[("x", &[1, 4, 2, 2])],
        &[
            ("odd", &[1, 2, 2, 2]),
            ("hsg", &[1, 1, 2, 2]),
            ("gq", &[1, 2]),
        ],
        17,
    );
    let imp = import_graph(&bytes, &NetConfig::tiny()).unwrap();
    let ops: Vec<&str> = imp
        .graph
        .nodes
        .iter()
        .map(|n| match &n.op {
            Op::Conv2d(c) if c.groups == 4 => "dw",
            Op::Conv2d(_) => "pick",
            Op::Act(_) => "act",
            Op::AvgPool { .. } => "pool",
            Op::Linear { .. } => "linear",
            Op::Reshape => "reshape",
            _ => "other",
        })
        .collect();
    assert_eq!(
        ops,
        [
            "dw", "dw", "dw", "dw", "pick", "pick", "pick", "act", "act", "pool", "reshape",
            "reshape", "linear", "reshape", "reshape", "reshape"
        ],
        "{:?}",
        imp.graph.nodes.iter().map(|n| &n.name).collect::<Vec<_>>()
    );
    // nn.Linear's names are kept: the stage rules see them.
    assert!(imp.weights.tensors.contains_key("fc.weight"));
    let tables = quadbev_host::bev::PoolTables::default();
    let ex = Executor::new(&imp.graph, &imp.weights, &tables).unwrap();
    let out = ex
        .run(&BTreeMap::from([("x".to_string(), x.clone())]), false)
        .unwrap();

    // The same by hand.
    let y4: Vec<f32> = (0..16)
        .map(|i| {
            let c = i / 4;
            1.0 - (x[i] * k[c] - 0.5) / d[c]
        })
        .collect();
    let at = |c: usize| &y4[c * 4..c * 4 + 4];
    let close = |got: &[f32], want: &[f32]| {
        assert_eq!(got.len(), want.len());
        for (g, w) in got.iter().zip(want) {
            assert!(
                (g - w).abs() <= 1e-5 * w.abs().max(1.0),
                "{got:?} vs {want:?}"
            );
        }
    };
    close(&out.values["odd"], &[at(1), at(3)].concat());
    let hsg: Vec<f32> = at(0)
        .iter()
        .map(|v| (0.3 * v + 0.4).clamp(0.0, 1.0))
        .collect();
    close(&out.values["hsg"], &hsg);
    let mean: Vec<f32> = (1..4)
        .map(|c| {
            at(c)
                .iter()
                .map(|v| v * (v / 6.0 + 0.5).clamp(0.0, 1.0))
                .sum::<f32>()
                / 4.0
        })
        .collect();
    let g: Vec<f32> = (0..2)
        .map(|o| bg[o] + (0..3).map(|i| wg[o * 3 + i] * mean[i]).sum::<f32>())
        .collect();
    close(&out.values["gq"], &g);

    // What is not this form is refused, naming the node.
    let one = |n: NodeProto, inits: Vec<onnx_ir::TensorProto>, out: &[usize]| {
        let b = model(vec![n], inits, &[("x", &[1, 4, 2, 2])], &[("y", out)], 17);
        import_graph(&b, &NetConfig::tiny())
            .unwrap_err()
            .to_string()
    };
    let e = one(
        node("Div", "kd", &["k", "x"], &["y"], vec![]),
        vec![tensor_f32("k", &[1, 4, 1, 1], &k)],
        &[1, 4, 2, 2],
    );
    assert!(
        e.contains("(Div)") && e.contains("a constant divided by a tensor"),
        "{e}"
    );
    let e = one(
        node("Mul", "kw", &["x", "k"], &["y"], vec![]),
        vec![tensor_f32("k", &[2], &[1.0, 2.0])],
        &[1, 4, 2, 2],
    );
    assert!(e.contains("one value per channel"), "{e}");
    let e = one(
        node("Slice", "sh", &["x", "st", "en", "ax"], &["y"], vec![]),
        vec![
            tensor_i64("st", &[1], &[0]),
            tensor_i64("en", &[1], &[1]),
            tensor_i64("ax", &[1], &[2]),
        ],
        &[1, 4, 1, 2],
    );
    assert!(e.contains("on the channel axis (1) only"), "{e}");
    let e = one(
        node(
            "Split",
            "sn",
            &["x"],
            &["y", "z"],
            vec![
                attr("axis", Attr::Int(1)),
                attr("num_outputs", Attr::Int(1 << 40)),
            ],
        ),
        vec![],
        &[1, 2, 2, 2],
    );
    assert!(
        e.contains("num_outputs must be the node's 2 outputs"),
        "{e}"
    );
    // A channel axis of size 0 sliced backwards: an error, not a panic.
    let b = model(
        vec![node(
            "Slice",
            "s0",
            &["x", "st", "en", "ax", "sp"],
            &["y"],
            vec![],
        )],
        vec![
            tensor_i64("st", &[1], &[-1]),
            tensor_i64("en", &[1], &[i64::MIN]),
            tensor_i64("ax", &[1], &[1]),
            tensor_i64("sp", &[1], &[-1]),
        ],
        &[("x", &[1, 0, 2, 2])],
        &[("y", &[1, 0, 2, 2])],
        17,
    );
    let e = import_graph(&b, &NetConfig::tiny())
        .unwrap_err()
        .to_string();
    assert!(e.contains("the slice is empty"), "{e}");
    let e = one(
        node(
            "Transpose",
            "t5",
            &["x"],
            &["y"],
            vec![attr("perm", Attr::Ints(vec![0, 1, 3, 2, 0]))],
        ),
        vec![],
        &[1, 4, 2, 2],
    );
    assert!(e.contains("perm of 5 axes for a tensor of rank 4"), "{e}");
    let e = one(
        node(
            "Transpose",
            "t",
            &["x"],
            &["y"],
            vec![attr("perm", Attr::Ints(vec![0, 1, 3, 2]))],
        ),
        vec![],
        &[1, 4, 2, 2],
    );
    assert!(e.contains("reorders the data"), "{e}");
}

/// PyTorch's default bilinear `interpolate(scale_factor=2, align_corners=False)` exports as
/// Resize linear with `pytorch_half_pixel` (ONNX's `half_pixel` the same at a factor >= 2):
/// the engine's half-pixel Upsample, the last pixel repeated at the edge.
#[test]
fn half_pixel_bilinear_resize_imports_as_the_half_pixel_upsample() {
    for ctm in ["half_pixel", "pytorch_half_pixel"] {
        let bytes = model(
            vec![node(
                "Resize",
                "up",
                &["x", "", "scales"],
                &["y"],
                vec![
                    attr("mode", Attr::Str("linear")),
                    attr("coordinate_transformation_mode", Attr::Str(ctm)),
                ],
            )],
            vec![tensor_f32("scales", &[4], &[1.0, 1.0, 2.0, 2.0])],
            &[("x", &[1, 1, 1, 2])],
            &[("y", &[1, 1, 2, 4])],
            17,
        );
        let (imp, y) = run1(&bytes, vec![0.0, 4.0]);
        assert!(matches!(
            imp.graph.nodes[0].op,
            Op::Upsample {
                scale: 2,
                mode: quadbev_host::graph::UpsampleMode::Bilinear
            }
        ));
        assert_eq!(y, [0.0, 1.0, 3.0, 4.0, 0.0, 1.0, 3.0, 4.0], "{ctm}");
    }
}

/// The INT8 side of the new lowerings: the tiny export with one ReLU replaced by `Split` ->
/// `HardSwish` / `HardSigmoid` -> `Concat` -> `Mul` by a per-channel constant imports (one
/// pick conv per half, two tables, one depthwise conv), quantizes and validates against its
/// float network: its worst head output SQNR stays within 6 dB of the unmodified model's
/// (measured: 24.2 dB plain, 20.3 with them, the halved activations saturating differently;
/// the HardSwish table built from the hard sigmoid instead gave 5.8).
#[test]
fn new_lowerings_quantize_and_track_their_float_outputs() {
    let cfg = NetConfig::tiny();
    let (m0, _) = tiny_export(9);
    let mut m = m0.clone();
    let g = m.graph.mut_or_insert_default();
    let k = g.node.iter().position(|n| n.op_type == "Relu").unwrap();
    let (x, y) = (g.node[k].input[0].clone(), g.node[k].output[0].clone());
    let name = g.node[k].name.clone();
    // The channels of the Relu's input, from the float graph of the plain import.
    let plain = import(&encode(&m0).unwrap(), &cfg).unwrap();
    let c = plain.graph.tensors[plain.graph.tensor_id(&y).unwrap()].shape[1];
    let half = (c / 2) as i64;
    let scale: Vec<f32> = (0..c).map(|i| 0.75 + 0.5 * (i % 3) as f32).collect();
    let t = |s: &str| format!("{name}/{s}");
    let nodes = vec![
        node(
            "Split",
            &t("split"),
            &[&x, &t("sizes")],
            &[&t("a"), &t("b")],
            vec![attr("axis", Attr::Int(1))],
        ),
        node("HardSwish", &t("hs"), &[&t("a")], &[&t("a2")], vec![]),
        node(
            "HardSigmoid",
            &t("hg"),
            &[&t("b")],
            &[&t("b2")],
            vec![attr("alpha", Attr::Float(1.0 / 6.0))],
        ),
        node(
            "Concat",
            &t("cat"),
            &[&t("a2"), &t("b2")],
            &[&t("ab")],
            vec![attr("axis", Attr::Int(1))],
        ),
        node("Mul", &t("scale"), &[&t("ab"), &t("k")], &[&y], vec![]),
    ];
    g.node.splice(k..=k, nodes);
    g.initializer
        .push(tensor_i64(&t("sizes"), &[2], &[half, c as i64 - half]));
    g.initializer
        .push(tensor_f32(&t("k"), &[1, c, 1, 1], &scale));
    let dir = temp_dir("onnx-import", "int8-new-ops");
    let sqnr = |bytes: &[u8], file: &str| -> f64 {
        let path = dir.join(file);
        std::fs::write(&path, bytes).unwrap();
        let mut r = Recipe::builtin(cfg.clone());
        r.onnx_file = Some(path);
        (r.calib_scenes, r.calib_frames) = (1, 2);
        let net = r.float_net().unwrap();
        let built = r.build(&net).unwrap();
        let model = quadbev_host::int8::sim::HostModel::from_bytes(&built.blob).unwrap();
        let frames = quadbev_host::frames::scene_frames(5, 2, &net.rig).unwrap();
        let exec = Executor::new(&net.graph, &net.weights, &net.tables).unwrap();
        quadbev_host::validate::run::validate(
            &net.graph,
            &exec,
            &model,
            &frames,
            false,
            &mut |_| Ok(()),
        )
        .unwrap()
        .min_output_sqnr_db()
    };
    let base = sqnr(&encode(&m0).unwrap(), "plain.onnx");
    let new = sqnr(&encode(&m).unwrap(), "new.onnx");
    println!("worst head output SQNR: plain {base:.1} dB, with the new lowerings {new:.1} dB");
    assert!(new.is_finite() && new >= base - 6.0, "{new} vs {base}");
    std::fs::remove_dir_all(&dir).ok();
}
