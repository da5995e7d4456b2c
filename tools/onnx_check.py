#!/usr/bin/env python3
"""Runs an exported QuadBEV ONNX model with onnxruntime over a frame sequence and compares
every output with the Rust float reference.

Usage: onnx_check.py MANIFEST.json

The manifest (written by tests/onnx_reference.rs) names the model, a tolerance and, per frame,
the input .npy files, the reference output .npy files and a `history` map
{"prev_bev.k": j}: that input is taken from onnxruntime's OWN `bev_curr` output of frame j (so
the temporal chain is checked end to end, not fed from Rust); inputs not in `history` are read
from their files (images, warp grids, and the all-zero history of the first frames). Names are
the ONNX file's; `history_output` (default `bev_curr`) names its history output.

Error norm, per output tensor: max |ort - ref| / max |ref| (relative infinity norm).
Prints one JSON object (per-frame, per-output errors and `max_rel_err`) on stdout; exits 1 when
any error exceeds the tolerance or an output is missing.
"""
import json
import os
import sys

import numpy as np
import onnxruntime as ort


def main() -> int:
    manifest_path = sys.argv[1]
    base = os.path.dirname(os.path.abspath(manifest_path))
    with open(manifest_path) as f:
        m = json.load(f)
    opts = ort.SessionOptions()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    sess = ort.InferenceSession(os.path.join(base, m["model"]), opts, providers=["CPUExecutionProvider"])
    names = [o.name for o in sess.get_outputs()]
    tol = float(m["tolerance"])
    bev_hist = []
    report = {"frames": [], "max_rel_err": 0.0, "tolerance": tol, "onnxruntime": ort.__version__}
    ok = True
    for fi, frame in enumerate(m["frames"]):
        feeds = {}
        for name, file in frame["inputs"].items():
            feeds[name] = np.load(os.path.join(base, file))
        for name, j in frame.get("history", {}).items():
            feeds[name] = bev_hist[j]
        outs = dict(zip(names, sess.run(None, feeds)))
        bev_hist.append(outs[m.get("history_output", "bev_curr")])
        errs = {}
        for name, file in frame["outputs"].items():
            ref = np.load(os.path.join(base, file)).astype(np.float64)
            if name not in outs:
                ok = False
                errs[name] = None
                continue
            got = outs[name].astype(np.float64).reshape(ref.shape)
            scale = max(float(np.max(np.abs(ref))), 1e-30)
            e = float(np.max(np.abs(got - ref))) / scale
            errs[name] = e
            report["max_rel_err"] = max(report["max_rel_err"], e)
            if not e <= tol:
                ok = False
        report["frames"].append({"frame": fi, "rel_err": errs})
    report["ok"] = ok
    print(json.dumps(report))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
