//! The ONNX backend node tests (`onnx/backend/test/data/node/test_*`) of the ops the importer
//! covers, run through `import_graph` and the float executor.
//!
//! Every case either imports and computes its expected outputs (max |error| <= 1e-4 *
//! max(1, max |expected|)) -- as it is, or with its graph inputs after the first frozen into
//! initializers, or (a one-node model of a folded op) through `fold::fold` -- or is refused with
//! an error (a node-level refusal names the node and its op type); a panic or a wrong result
//! fails the test, and so does a case of [`EXPECTED_PASS`] that no longer passes. The table of
//! results is printed (`--nocapture`).
//!
//! Data: `QUADBEV_ONNX_NODE_TESTS` (a directory of `test_*` case directories; it must exist
//! when set), else `<repo>/target/onnx-node-tests` (skipped with a note when absent). Both are
//! written by `bash tools/onnx_node_tests.sh [DIR]` (the onnx package's node-case generators;
//! `.ci/run` does it before the tests). See docs/onnx-import.md.

use std::collections::BTreeMap;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};

use protobuf::Message;
use quadbev_host::bev::PoolTables;
use quadbev_host::float::Executor;
use quadbev_host::graph::NetConfig;
use quadbev_host::onnx::import::fold::{fold, Const};
use quadbev_host::onnx::import::import_graph;
use quadbev_host::onnx::import::node::OnnxNode;
use quadbev_host::onnx::schema::{read_tensor, Data, ModelProto, TensorProto};

/// The cases that pass (as they are, frozen or folded) with onnx 1.23.2's node tests; any of
/// them not passing is a regression. The node tests are made at each op's latest
/// `since_version` (19 to 28 for Conv, the pools, Resize, ...) and the importer reads opsets 13
/// to 18, so most pass in their `_opset18` conversion (tools/onnx_node_tests.py).
const EXPECTED_PASS: &[&str] = &[
    "test_add",
    "test_averagepool_2d_default_opset18",
    "test_averagepool_2d_pads_opset18",
    "test_averagepool_2d_precomputed_pads_opset18",
    "test_averagepool_2d_precomputed_strides_opset18",
    "test_averagepool_2d_strides_opset18",
    "test_basic_conv_with_padding_opset18",
    "test_basic_conv_without_padding_opset18",
    "test_concat_1d_axis_0",
    "test_concat_1d_axis_negative_1",
    "test_constant",
    "test_constant_opset18",
    "test_constantofshape_float_ones",
    "test_constantofshape_int_shape_zero",
    "test_constantofshape_int_zeros",
    "test_conv_with_strides_no_padding_opset18",
    "test_conv_with_strides_padding_opset18",
    "test_convtranspose_group_2_image_3_opset18",
    "test_convtranspose_group_2_opset18",
    "test_convtranspose_opset18",
    "test_div",
    "test_div_example",
    "test_div_int32_trunc",
    "test_flatten_axis0",
    "test_flatten_axis0_opset18",
    "test_flatten_axis1",
    "test_flatten_axis1_opset18",
    "test_flatten_axis2",
    "test_flatten_axis2_opset18",
    "test_flatten_axis3",
    "test_flatten_axis3_opset18",
    "test_flatten_default_axis",
    "test_flatten_default_axis_opset18",
    "test_flatten_negative_axis1",
    "test_flatten_negative_axis1_opset18",
    "test_flatten_negative_axis2",
    "test_flatten_negative_axis2_opset18",
    "test_flatten_negative_axis3",
    "test_flatten_negative_axis3_opset18",
    "test_flatten_negative_axis4",
    "test_flatten_negative_axis4_opset18",
    "test_gather_0",
    "test_gather_1",
    "test_gather_2d_indices",
    "test_gather_negative_indices",
    "test_gemm_alpha",
    "test_gemm_beta",
    "test_gemm_default_no_bias",
    "test_gemm_default_scalar_bias",
    "test_gemm_default_single_elem_vector_bias",
    "test_gemm_default_vector_bias",
    "test_gemm_default_zero_bias",
    "test_gemm_transposeB",
    "test_globalaveragepool_opset18",
    "test_globalaveragepool_precomputed_opset18",
    "test_hardsigmoid_default_opset18",
    "test_hardsigmoid_example_opset18",
    "test_hardsigmoid_opset18",
    "test_hardswish_opset18",
    "test_identity",
    "test_identity_opset18",
    "test_leakyrelu",
    "test_leakyrelu_default",
    "test_leakyrelu_example",
    "test_matmul_2d",
    "test_maxpool_2d_default_opset18",
    "test_maxpool_2d_pads_opset18",
    "test_maxpool_2d_precomputed_pads_opset18",
    "test_maxpool_2d_precomputed_strides_opset18",
    "test_maxpool_2d_strides_opset18",
    "test_mul",
    "test_mul_example",
    "test_relu",
    "test_reshape_extended_dims",
    "test_reshape_extended_dims_opset18",
    "test_reshape_negative_dim",
    "test_reshape_negative_dim_opset18",
    "test_reshape_negative_extended_dims",
    "test_reshape_negative_extended_dims_opset18",
    "test_reshape_one_dim",
    "test_reshape_one_dim_opset18",
    "test_reshape_reduced_dims",
    "test_reshape_reduced_dims_opset18",
    "test_reshape_reordered_all_dims",
    "test_reshape_reordered_all_dims_opset18",
    "test_reshape_reordered_last_dims",
    "test_reshape_reordered_last_dims_opset18",
    "test_reshape_zero_and_negative_dim",
    "test_reshape_zero_and_negative_dim_opset18",
    "test_reshape_zero_dim",
    "test_reshape_zero_dim_opset18",
    "test_resize_upsample_scales_linear_align_corners_opset18",
    "test_resize_upsample_scales_linear_opset18",
    "test_sigmoid",
    "test_sigmoid_example",
    "test_softplus_example_opset18",
    "test_softplus_opset18",
    "test_split_2d_uneven_split_opset18",
    "test_split_equal_parts_2d",
    "test_split_equal_parts_2d_opset13",
    "test_split_variable_parts_2d_opset13",
    "test_split_variable_parts_2d_opset18",
    "test_squeeze",
    "test_squeeze_negative_axes",
    "test_squeeze_negative_axes_opset18",
    "test_squeeze_opset18",
    "test_sub",
    "test_sub_example",
    "test_transpose_all_permutations_0_opset18",
    "test_unsqueeze_axis_0",
    "test_unsqueeze_axis_0_opset18",
    "test_unsqueeze_axis_1",
    "test_unsqueeze_axis_1_opset18",
    "test_unsqueeze_axis_2",
    "test_unsqueeze_axis_2_opset18",
    "test_unsqueeze_negative_axes",
    "test_unsqueeze_negative_axes_opset18",
    "test_unsqueeze_three_axes",
    "test_unsqueeze_three_axes_opset18",
    "test_unsqueeze_two_axes",
    "test_unsqueeze_two_axes_opset18",
    "test_unsqueeze_unsorted_axes",
    "test_unsqueeze_unsorted_axes_opset18",
];

/// A refusal is an importer error: a node-level one names the node and its op type
/// (`ONNX node `n` (Op): ...`), a model-level one is about the opset or a graph input or output.
fn well_formed_refusal(m: &str) -> bool {
    let node_level = m.starts_with("ONNX node `") && m.contains("` (") && m.contains("): ");
    let model_level = [
        "ONNX: opset ",
        "ONNX: graph input or output ",
        "ONNX: graph output ",
    ]
    .iter()
    .any(|p| m.starts_with(p));
    node_level || model_level
}

enum Outcome {
    Pass,
    /// Passes with the graph inputs after the first frozen into initializers.
    PassFrozen,
    /// A one-node model of a folded op: the fold on the input files gives the outputs.
    PassFolded,
    Refused(String),
    Fail(String),
    Panic(String),
}

fn read_pb(path: &Path) -> Result<(Vec<usize>, Vec<f32>), String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let t =
        TensorProto::parse_from_bytes(&bytes).map_err(|e| format!("{}: {e}", path.display()))?;
    let (dims, data) = read_tensor(&t).map_err(|e| format!("{}: {e}", path.display()))?;
    let v = match data {
        Data::F32(v) => v,
        Data::I64(v) => v.into_iter().map(|x| x as f32).collect(),
    };
    Ok((dims, v))
}

fn data_files(dir: &Path, kind: &str) -> Vec<PathBuf> {
    (0..)
        .map(|k| dir.join(format!("{kind}_{k}.pb")))
        .take_while(|p| p.exists())
        .collect()
}

/// Runs one case: as it is, then, if the importer refuses it and it has more than one graph
/// input, with the inputs after the first frozen into initializers (the node tests feed
/// weights, shapes, scales and grids as graph inputs; the importer takes those as constants).
fn run_case(dir: &Path) -> Outcome {
    let bytes = match std::fs::read(dir.join("model.onnx")) {
        Ok(b) => b,
        Err(e) => return Outcome::Fail(format!("model.onnx: {e}")),
    };
    let model = match ModelProto::parse_from_bytes(&bytes) {
        Ok(m) => m,
        Err(e) => return Outcome::Fail(format!("model.onnx: {e}")),
    };
    let data = dir.join("test_data_set_0");
    let (ins, outs) = (data_files(&data, "input"), data_files(&data, "output"));
    let refusal = match run_model(&model, &ins, &outs) {
        Err(Outcome::Refused(m)) => m,
        Err(other) => return other,
        Ok(()) => return Outcome::Pass,
    };
    let refusal = match freeze(&model, &ins) {
        None => refusal,
        Some(frozen) => match run_model(&frozen, &ins[..1], &outs) {
            Ok(()) => return Outcome::PassFrozen,
            Err(Outcome::Refused(m)) if m == refusal => m,
            Err(Outcome::Refused(m)) => format!("{refusal}; frozen: {m}"),
            Err(Outcome::Fail(m)) => return Outcome::Fail(format!("frozen: {m}")),
            Err(other) => return other,
        },
    };
    match fold_case(&model, &ins, &outs) {
        None => Outcome::Refused(refusal),
        Some(Ok(())) => Outcome::PassFolded,
        Some(Err(Outcome::Refused(m))) => Outcome::Refused(format!("{refusal}; folded: {m}")),
        Some(Err(other)) => other,
    }
}

/// A one-node model of an op the importer folds (on constant inputs), with every input a
/// FLOAT, INT32 or INT64 tensor: the node folded on the input files, against the output file.
/// `None` when the model is not of that kind.
fn fold_case(model: &ModelProto, ins: &[PathBuf], outs: &[PathBuf]) -> Option<Result<(), Outcome>> {
    let g = model.graph.as_ref()?;
    let [n] = g.node.as_slice() else {
        return None;
    };
    if !g.initializer.is_empty() || outs.len() != 1 || n.output.len() != 1 {
        return None;
    }
    let mut consts = Vec::new();
    for (k, _) in g.input.iter().enumerate() {
        let t = TensorProto::parse_from_bytes(&std::fs::read(ins.get(k)?).ok()?).ok()?;
        let (dims, data) = read_tensor(&t).ok()?;
        consts.push(Const { dims, data });
    }
    let t = TensorProto::parse_from_bytes(&std::fs::read(&outs[0]).ok()?).ok()?;
    let (want_dims, want) = read_tensor(&t).ok()?;
    // Node inputs by name (an empty name is an absent optional input).
    let by_name: Vec<Option<&Const>> = n
        .input
        .iter()
        .map(|name| {
            g.input
                .iter()
                .position(|v| &v.name == name)
                .map(|k| &consts[k])
        })
        .collect();
    let node = OnnxNode::new(n);
    let got = match fold(&node, &by_name) {
        Ok(None) => return None,
        Ok(Some(c)) => c,
        Err(e) => return Some(Err(Outcome::Refused(e.to_string()))),
    };
    let fail = |m: String| Some(Err(Outcome::Fail(format!("folded: {m}"))));
    if got.dims != want_dims {
        return fail(format!("shape {:?}, expected {want_dims:?}", got.dims));
    }
    match (&got.data, &want) {
        (Data::I64(a), Data::I64(b)) if a == b => Some(Ok(())),
        (Data::F32(a), Data::F32(b)) => match max_error(a, b) {
            (err, scale) if err <= 1e-4 * scale => Some(Ok(())),
            (err, scale) => fail(format!("max |error| {err:e} (max |expected| {scale})")),
        },
        (a, b) => fail(format!("values {a:?}, expected {b:?}")),
    }
}

/// Largest |a - b| (a NaN against a number is infinite, NaN against NaN 0) and
/// max(1, max |b|).
fn max_error(a: &[f32], b: &[f32]) -> (f32, f32) {
    let scale = b.iter().fold(1f32, |m, x| m.max(x.abs()));
    let mut err = 0f32;
    for (x, y) in a.iter().zip(b) {
        let d = match (x.is_nan(), y.is_nan()) {
            (false, false) => (x - y).abs(),
            (true, true) => 0.0,
            _ => f32::INFINITY,
        };
        err = err.max(d);
    }
    (err, scale)
}

/// `model` with graph inputs 1.. turned into initializers holding their test data, if it has
/// more than one graph input and their files read as tensors.
fn freeze(model: &ModelProto, ins: &[PathBuf]) -> Option<ModelProto> {
    let g = model.graph.as_ref()?;
    if g.input.len() < 2 || !g.initializer.is_empty() || ins.len() != g.input.len() {
        return None;
    }
    let mut m = model.clone();
    let mg = m.graph.as_mut()?;
    for (k, v) in g.input.iter().enumerate().skip(1) {
        let bytes = std::fs::read(&ins[k]).ok()?;
        let mut t = TensorProto::parse_from_bytes(&bytes).ok()?;
        t.name = v.name.clone();
        mg.initializer.push(t);
    }
    mg.input.truncate(1);
    Some(m)
}

/// Imports `model` and runs it on `ins`, comparing with `outs`; `Err(Refused)` if the
/// importer refuses it, `Err(Fail)` for anything wrong after an import.
fn run_model(model: &ModelProto, ins: &[PathBuf], outs: &[PathBuf]) -> Result<(), Outcome> {
    let bytes = model
        .write_to_bytes()
        .map_err(|e| Outcome::Fail(format!("encode: {e}")))?;
    let imp =
        import_graph(&bytes, &NetConfig::tiny()).map_err(|e| Outcome::Refused(e.to_string()))?;
    let fail = |m: String| Outcome::Fail(m);
    let g = model.graph.as_ref().expect("the importer read a graph");
    // Graph inputs in file order, without the initializers (folded, not graph inputs).
    let inits: Vec<&str> = g.initializer.iter().map(|t| t.name.as_str()).collect();
    let onnx_inputs: Vec<&str> = g
        .input
        .iter()
        .map(|v| v.name.as_str())
        .filter(|n| !inits.contains(n))
        .collect();
    if onnx_inputs.len() != imp.graph.inputs.len() || ins.len() < onnx_inputs.len() {
        return Err(fail(format!(
            "{} ONNX inputs, {} graph inputs, {} input files",
            onnx_inputs.len(),
            imp.graph.inputs.len(),
            ins.len()
        )));
    }
    let mut feed = BTreeMap::new();
    for (k, &t) in imp.graph.inputs.iter().enumerate() {
        let (dims, v) = read_pb(&ins[k]).map_err(fail)?;
        let ten = &imp.graph.tensors[t];
        if dims != ten.shape {
            return Err(fail(format!(
                "input {k} `{}`: file shape {dims:?}, graph {:?}",
                onnx_inputs[k], ten.shape
            )));
        }
        // The tensor may carry an output's name (an Identity of an input).
        feed.insert(ten.name.clone(), v);
    }
    let tables = PoolTables::default();
    let ex = Executor::new(&imp.graph, &imp.weights, &tables)
        .map_err(|e| fail(format!("Executor::new: {e}")))?;
    let got = ex
        .run(&feed, false)
        .map_err(|e| fail(format!("run: {e}")))?;
    if outs.len() != imp.graph.outputs.len() {
        return Err(fail(format!(
            "{} output files, {} graph outputs",
            outs.len(),
            imp.graph.outputs.len()
        )));
    }
    for (k, &t) in imp.graph.outputs.iter().enumerate() {
        let (dims, want) = read_pb(&outs[k]).map_err(fail)?;
        let ten = &imp.graph.tensors[t];
        if dims != ten.shape {
            return Err(fail(format!(
                "output {k} `{}`: expected shape {dims:?}, graph {:?}",
                ten.name, ten.shape
            )));
        }
        let v = got
            .values
            .get(&ten.name)
            .ok_or_else(|| fail(format!("output `{}` not computed", ten.name)))?;
        if v.len() != want.len() {
            return Err(fail(format!(
                "output `{}`: {} values for {}",
                ten.name,
                v.len(),
                want.len()
            )));
        }
        let (err, scale) = max_error(v, &want);
        if err > 1e-4 * scale {
            return Err(fail(format!(
                "output `{}`: max |error| {err:e} (max |expected| {scale})",
                ten.name
            )));
        }
    }
    Ok(())
}

/// The op a case tests: the longest op name (lowercase, no separators) its name starts with.
fn op_of(case: &str) -> &'static str {
    const OPS: &[(&str, &str)] = &[
        ("basicconv", "Conv"),
        ("conv", "Conv"),
        ("convtranspose", "ConvTranspose"),
        ("batchnorm", "BatchNormalization"),
        ("relu", "Relu"),
        ("leakyrelu", "LeakyRelu"),
        ("sigmoid", "Sigmoid"),
        ("softplus", "Softplus"),
        ("add", "Add"),
        ("mul", "Mul"),
        ("concat", "Concat"),
        ("maxpool", "MaxPool"),
        ("averagepool", "AveragePool"),
        ("globalaveragepool", "GlobalAveragePool"),
        ("resize", "Resize"),
        ("gridsample", "GridSample"),
        ("softmax", "Softmax"),
        ("reshape", "Reshape"),
        ("identity", "Identity"),
        ("shape", "Shape"),
        ("gather", "Gather"),
        ("gathernd", "GatherND"),
        ("unsqueeze", "Unsqueeze"),
        ("squeeze", "Squeeze"),
        ("transpose", "Transpose"),
        ("cast", "Cast"),
        ("constant", "Constant"),
        ("constantofshape", "ConstantOfShape"),
        ("slice", "Slice"),
        ("flatten", "Flatten"),
        ("scatternd", "ScatterND"),
        ("matmul", "MatMul"),
        ("where", "Where"),
        ("greater", "Greater"),
        ("sub", "Sub"),
        ("div", "Div"),
        ("hardsigmoid", "HardSigmoid"),
        ("hardswish", "HardSwish"),
        ("gemm", "Gemm"),
        ("split", "Split"),
    ];
    let s = case.trim_start_matches("test_").replace('_', "");
    OPS.iter()
        .filter(|(p, _)| s.starts_with(p))
        .max_by_key(|(p, _)| p.len())
        .map_or("?", |(_, op)| op)
}

/// The data directory, and whether it was asked for (then it must exist).
fn data_dir() -> (PathBuf, bool) {
    match std::env::var_os("QUADBEV_ONNX_NODE_TESTS") {
        Some(d) => (PathBuf::from(d), true),
        None => (
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/onnx-node-tests"),
            false,
        ),
    }
}

#[test]
fn onnx_backend_node_tests() {
    let (dir, asked) = data_dir();
    let Ok(rd) = std::fs::read_dir(&dir) else {
        assert!(
            !asked,
            "QUADBEV_ONNX_NODE_TESTS={} does not exist (bash tools/onnx_node_tests.sh DIR)",
            dir.display()
        );
        println!(
            "no ONNX node tests at {}: skipped (make them: bash tools/onnx_node_tests.sh, or bash tools/onnx_node_tests.sh DIR and QUADBEV_ONNX_NODE_TESTS=DIR)",
            dir.display()
        );
        return;
    };
    let mut cases: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("model.onnx").exists())
        .collect();
    cases.sort();
    assert!(
        !cases.is_empty(),
        "no test_*/model.onnx under {}",
        dir.display()
    );
    // Panics are caught and reported; keep the default hook's message out of the table.
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let mut results: Vec<(String, Outcome)> = Vec::new();
    for c in &cases {
        let name = c.file_name().unwrap().to_string_lossy().into_owned();
        let out = catch_unwind(AssertUnwindSafe(|| run_case(c))).unwrap_or_else(|p| {
            let msg = p
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default();
            Outcome::Panic(msg)
        });
        results.push((name, out));
    }
    std::panic::set_hook(hook);

    // op -> (pass, pass frozen, pass folded, refused, fail)
    let mut per_op: BTreeMap<&str, [usize; 5]> = BTreeMap::new();
    let mut bad = Vec::new();
    println!("{:<72} result", "case");
    for (name, out) in &results {
        let slot = per_op.entry(op_of(name)).or_default();
        let line = match out {
            Outcome::Pass => {
                slot[0] += 1;
                "pass".to_string()
            }
            Outcome::PassFrozen => {
                slot[1] += 1;
                "pass (inputs 1.. frozen as initializers)".to_string()
            }
            Outcome::PassFolded => {
                slot[2] += 1;
                "pass (folded: every input a constant)".to_string()
            }
            Outcome::Refused(m) => {
                slot[3] += 1;
                if !well_formed_refusal(m) {
                    bad.push(format!(
                        "{name}: refusal names no node or model-level cause: {m}"
                    ));
                }
                format!("refused: {m}")
            }
            Outcome::Fail(m) => {
                slot[4] += 1;
                bad.push(format!("{name}: fail: {m}"));
                format!("FAIL: {m}")
            }
            Outcome::Panic(m) => {
                slot[4] += 1;
                bad.push(format!("{name}: panic: {m}"));
                format!("PANIC: {m}")
            }
        };
        println!("{name:<72} {line}");
    }
    println!(
        "\n{:<20} {:>6} {:>12} {:>12} {:>8} {:>6}",
        "op", "pass", "pass frozen", "pass folded", "refused", "fail"
    );
    let mut tot = [0usize; 5];
    for (op, s) in &per_op {
        println!(
            "{op:<20} {:>6} {:>12} {:>12} {:>8} {:>6}",
            s[0], s[1], s[2], s[3], s[4]
        );
        for (t, v) in tot.iter_mut().zip(s) {
            *t += v;
        }
    }
    println!(
        "{:<20} {:>6} {:>12} {:>12} {:>8} {:>6}",
        "total", tot[0], tot[1], tot[2], tot[3], tot[4]
    );
    let passed: Vec<&str> = results
        .iter()
        .filter(|(_, o)| matches!(o, Outcome::Pass | Outcome::PassFrozen | Outcome::PassFolded))
        .map(|(n, _)| n.as_str())
        .collect();
    println!("\npassing: {passed:?}");
    let missing: Vec<&&str> = EXPECTED_PASS
        .iter()
        .filter(|n| !passed.contains(n))
        .collect();
    assert!(
        bad.is_empty(),
        "wrong results or panics:\n{}",
        bad.join("\n")
    );
    assert!(
        missing.is_empty(),
        "expected to pass but did not: {missing:?}"
    );
}
