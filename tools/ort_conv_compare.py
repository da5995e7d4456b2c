"""Conv 3x3 64->64, padding 1, on 1x64x128x128: onnxruntime (one thread, sequential) in f32,
int8 QDQ and uint8 QDQ (int8 / uint8 activations in and out, per-channel int8 weights, int32
bias) against our int8 conv's dispatch entry point (the `conv_gmacs` example). Run through
`tools/ort_conv_compare.sh`, which makes the venv.

Prints, per round and overall: our dispatch GMAC/s (and each forced path), ORT int8 QDQ, ORT
uint8 QDQ (fused to QLinearConv on x86) and ORT f32 GMAC/s, the ratios of the dispatch against
each, and which operators ORT's optimized graphs run.
"""

import argparse
import json
import os
import subprocess
import time

import numpy as np
import onnx
import bench_summary as bs
import onnxruntime as ort
from onnx import TensorProto, helper, numpy_helper

N, C, H, W, K = 1, 64, 128, 128, 3
MACS = N * C * H * W * C * K * K


def f32_model():
    rng = np.random.default_rng(1)
    w = rng.standard_normal((C, C, K, K)).astype(np.float32) * 0.05
    b = rng.standard_normal(C).astype(np.float32) * 0.1
    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, [N, C, H, W])
    y = helper.make_tensor_value_info("y", TensorProto.FLOAT, [N, C, H, W])
    conv = helper.make_node("Conv", ["x", "w", "b"], ["y"], pads=[1, 1, 1, 1], kernel_shape=[K, K])
    g = helper.make_graph([conv], "conv_f32", [x], [y],
                          [numpy_helper.from_array(w, "w"), numpy_helper.from_array(b, "b")])
    return helper.make_model(g, opset_imports=[helper.make_opsetid("", 13)])


def qdq_model(act_type):
    """int8 (or uint8) activations in and out; DQ -> Conv -> Q, per-channel int8 weights."""
    rng = np.random.default_rng(2)
    np_act = np.int8 if act_type == TensorProto.INT8 else np.uint8
    x_scale, x_zp = 0.02, (-7 if np_act == np.int8 else 121)
    y_scale, y_zp = 0.05, (3 if np_act == np.int8 else 131)
    w_scale = (rng.random(C).astype(np.float32) * 0.004 + 0.001).astype(np.float32)
    w_q = rng.integers(-127, 128, size=(C, C, K, K), dtype=np.int8)
    b_q = rng.integers(-10000, 10001, size=C, dtype=np.int32)
    inits = [
        numpy_helper.from_array(np.array(x_scale, np.float32), "x_scale"),
        numpy_helper.from_array(np.array(x_zp, np_act), "x_zp"),
        numpy_helper.from_array(np.array(y_scale, np.float32), "y_scale"),
        numpy_helper.from_array(np.array(y_zp, np_act), "y_zp"),
        numpy_helper.from_array(w_q, "w_q"),
        numpy_helper.from_array(w_scale, "w_scale"),
        numpy_helper.from_array(np.zeros(C, np.int8), "w_zp"),
        numpy_helper.from_array(b_q, "b_q"),
        numpy_helper.from_array((w_scale * x_scale).astype(np.float32), "b_scale"),
        numpy_helper.from_array(np.zeros(C, np.int32), "b_zp"),
    ]
    nodes = [
        helper.make_node("DequantizeLinear", ["xq", "x_scale", "x_zp"], ["xf"]),
        helper.make_node("DequantizeLinear", ["w_q", "w_scale", "w_zp"], ["wf"], axis=0),
        helper.make_node("DequantizeLinear", ["b_q", "b_scale", "b_zp"], ["bf"], axis=0),
        helper.make_node("Conv", ["xf", "wf", "bf"], ["yf"], pads=[1, 1, 1, 1], kernel_shape=[K, K]),
        helper.make_node("QuantizeLinear", ["yf", "y_scale", "y_zp"], ["yq"]),
    ]
    xi = helper.make_tensor_value_info("xq", act_type, [N, C, H, W])
    yo = helper.make_tensor_value_info("yq", act_type, [N, C, H, W])
    g = helper.make_graph(nodes, "conv_qdq", [xi], [yo], inits)
    return helper.make_model(g, opset_imports=[helper.make_opsetid("", 13)])


def session(model, path, optimized_path):
    onnx.save(model, path)
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.optimized_model_filepath = optimized_path
    s = ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
    ops = [n.op_type for n in onnx.load(optimized_path).graph.node]
    return s, ops


def best_gmacs(sess, feed, repeats):
    name = sess.get_outputs()[0].name
    sess.run([name], feed)
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        sess.run([name], feed)
        best = min(best, time.perf_counter() - t)
    return MACS / best / 1e9


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--ours", required=True, help="path of the built conv_gmacs example")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--workdir", required=True)
    a = ap.parse_args()
    os.makedirs(a.workdir, exist_ok=True)
    p = lambda n: os.path.join(a.workdir, n)
    s_f32, ops_f32 = session(f32_model(), p("conv_f32.onnx"), p("conv_f32.opt.onnx"))
    s_s8, ops_s8 = session(qdq_model(TensorProto.INT8), p("conv_qdq_s8.onnx"), p("conv_qdq_s8.opt.onnx"))
    s_u8, ops_u8 = session(qdq_model(TensorProto.UINT8), p("conv_qdq_u8.onnx"), p("conv_qdq_u8.opt.onnx"))
    rng = np.random.default_rng(3)
    feed_f32 = {"x": rng.standard_normal((N, C, H, W)).astype(np.float32)}
    feed_s8 = {"xq": rng.integers(-128, 128, size=(N, C, H, W), dtype=np.int8)}
    feed_u8 = {"xq": rng.integers(0, 256, size=(N, C, H, W), dtype=np.uint8)}
    print(f"onnxruntime {ort.__version__}, one thread; layer conv 3x3 {C}->{C} on {N}x{C}x{H}x{W}, "
          f"{MACS / 1e9:.3f} GMAC")
    print(f"ORT optimized graph, f32:        {ops_f32}")
    print(f"ORT optimized graph, int8 QDQ:   {ops_s8}")
    print(f"ORT optimized graph, uint8 QDQ:  {ops_u8}")
    fused = "QLinearConv" in ops_s8 and "Conv" not in ops_s8
    print(f"int8 QDQ fused into an int8 conv: {'yes' if fused else 'NO'}")
    res = {"ours": [], "ours_portable": [], "ours_avx2": [], "ours_avx_vnni": [], "ours_u8s8": [],
           "s8": [], "u8": [], "f32": []}
    path = None
    for r in range(a.rounds):
        out = subprocess.run([a.ours, "--skip-reference", "--repeats", str(a.repeats)],
                             check=True, capture_output=True, text=True).stdout
        j = json.loads(out.strip().splitlines()[-1])
        # The dispatch entry point (what the executor calls), on the path its rule picks.
        path = j["dispatch_path"]
        res["ours"].append(j["dispatch_gmacs"])
        res["ours_portable"].append(j["portable_gmacs"])
        # A forced path this CPU lacks is null in the example's JSON: kept as None, it prints
        # as "not available" (it used to be 0 and divided by zero in the summary).
        res["ours_avx2"].append(j["avx2_gmacs"])
        res["ours_avx_vnni"].append(j["avx_vnni_gmacs"])
        res["ours_u8s8"].append(j["avx512_vnni_u8s8_gmacs"])
        res["s8"].append(best_gmacs(s_s8, feed_s8, a.repeats))
        res["u8"].append(best_gmacs(s_u8, feed_u8, a.repeats))
        res["f32"].append(best_gmacs(s_f32, feed_f32, a.repeats))
        g = lambda k: "n/a" if res[k][-1] is None else f"{res[k][-1]:.2f}"
        print(f"round {r + 1}: ours dispatch {res['ours'][-1]:6.2f} ({path}; forced: u8s8 "
              f"{g('ours_u8s8')}, AVX-VNNI {g('ours_avx_vnni')}, AVX2 "
              f"{g('ours_avx2')}, portable {j['portable_gmacs']:5.2f})  "
              f"ORT int8 QDQ {res['s8'][-1]:6.2f}  ORT uint8 QLinearConv {res['u8'][-1]:6.2f}  "
              f"ORT f32 {res['f32'][-1]:6.2f} GMAC/s")
    print("GMAC/s over rounds (best of each round's best-of-repeats):")
    for k, label in [("ours", f"ours dispatch ({path})"), ("ours_u8s8", "ours forced u8s8"),
                     ("ours_avx_vnni", "ours forced AVX-VNNI"), ("ours_avx2", "ours forced AVX2"),
                     ("ours_portable", "ours forced portable"), ("s8", "ORT int8 QDQ"),
                     ("u8", "ORT uint8 QLinearConv"), ("f32", "ORT f32")]:
        print(f"  {label:34s} {bs.spread(res[k])}")
    b = {k: bs.best(v) for k, v in res.items()}
    names = {"s8": "ORT int8 QDQ", "u8": "ORT uint8 QLinearConv", "f32": "ORT f32"}
    fastest = bs.fastest({"u8": b["u8"], "s8": b["s8"]})
    for k in ("s8", "u8", "f32"):
        print(f"ratio ours dispatch / {names[k]:22s} {bs.fmt_ratio(bs.ratio(b['ours'], b[k]))}")
    # Per round too (ours and ORT measured back to back), to show the spread of the ratio.
    per_round = [bs.ratio(o, bs.best([s, u])) for o, s, u in zip(res["ours"], res["s8"], res["u8"])]
    print(f"ratio dispatch / ORT fastest int8 per round: "
          f"{', '.join(bs.fmt_ratio(v) for v in per_round)}")
    ratio = bs.ratio(b["ours"], b[fastest]) if fastest else None
    verdict = "n/a" if ratio is None else ("MET" if ratio >= 1.0 else "NOT MET")
    print(f"bar: ours dispatch >= 1.0x ORT's fastest int8 path ({names.get(fastest, 'none')}): "
          f"{bs.fmt_ratio(ratio)} -> {verdict}")
    print(json.dumps({k: (None if v is None else round(v, 3)) for k, v in b.items()}))


if __name__ == "__main__":
    main()
