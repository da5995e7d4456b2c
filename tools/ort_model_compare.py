"""The whole model against onnxruntime: a preset exported to ONNX (`quadbev export-onnx`) run
by onnxruntime in f32 and in its static quantization (QDQ, per-channel int8 weights, int8
and uint8 activations, MinMax calibration), and this engine's INT8 frame (the `model_frames` example),
each at 1 thread and at all threads, in interleaved rounds (every configuration once per
round, so a shared machine's load hits them alike). Run through `tools/ort_model_compare.sh`,
which makes the venv and builds the binaries.

Prints a table of seconds per frame (best and median over every frame of every round, and the
spread of the per-round bests), the ratios of the engine against onnxruntime's fastest
configuration at each thread count, and writes the whole as JSON (`--json FILE`).

Feeds: onnxruntime gets deterministic random inputs of the model's shapes (images and history
standard normal, warp grids uniform in [-1, 1]); the calibration of its int8 model uses two
such frames. The values do not change the work of either engine (no data-dependent kernels),
so they serve timing; they are not an accuracy comparison (that is `quadbev validate`).
"""

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time

import bench_summary as bs


def cpu_name():
    """The CPU model line of /proc/cpuinfo (or the platform's processor string)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def feeds(sess, seed):
    """Deterministic random inputs for every input of `sess` (see the module doc)."""
    import numpy as np

    rng = np.random.default_rng(seed)
    out = {}
    for i in sess.get_inputs():
        shape = [d if isinstance(d, int) else 1 for d in i.shape]
        if "grid" in i.name:
            out[i.name] = rng.uniform(-1.0, 1.0, size=shape).astype(np.float32)
        else:
            out[i.name] = rng.standard_normal(shape).astype(np.float32)
    return out


def quantize_int8(src, dst, calib_frames, activations):
    """onnxruntime's static quantization of `src` into `dst`: QDQ, per-channel int8 weights,
    `activations` "s8" (int8) or "u8" (uint8: onnxruntime's x86 u8 x s8 kernels)."""
    import onnxruntime as ort
    from onnxruntime.quantization import (CalibrationDataReader, QuantFormat, QuantType,
                                          quantize_static)

    probe = ort.InferenceSession(src, providers=["CPUExecutionProvider"])

    class Reader(CalibrationDataReader):
        def __init__(self):
            self.frames = iter([feeds(probe, 100 + k) for k in range(calib_frames)])

        def get_next(self):
            return next(self.frames, None)

    quantize_static(src, dst, Reader(), quant_format=QuantFormat.QDQ, per_channel=True,
                    activation_type=QuantType.QInt8 if activations == "s8" else QuantType.QUInt8,
                    weight_type=QuantType.QInt8)


def ort_session(path, threads):
    """An onnxruntime CPU session with every graph optimisation at `threads` intra-op threads."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])


def ort_frames(sess, feed, frames):
    """Seconds of each of `frames` runs of `sess` on `feed` (after one warm-up run)."""
    sess.run(None, feed)
    out = []
    for _ in range(frames):
        t = time.perf_counter()
        sess.run(None, feed)
        out.append(time.perf_counter() - t)
    return out


def ours_frames(binary, preset, frames, threads, heads):
    """Per-frame engine seconds from the `model_frames` example (its JSON line)."""
    cmd = [binary, "--preset", preset, "--frames", str(frames), "--threads", str(threads),
           "--heads", heads]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd[1:])}: {p.stderr.strip()}")
    return json.loads(p.stdout.strip().splitlines()[-1])["seconds"]


def summarize(res, thread_counts):
    """The report of `res` = {config: {"threads": T, "rounds": [[seconds...] or None, ...]}}:
    per configuration best / median seconds per frame and the spread of the per-round bests;
    per thread count the engine against onnxruntime's fastest. Returns (text, dict)."""
    rows, out = [], {"configs": {}, "ratios": {}}
    for name, r in res.items():
        frames = [s for rnd in r["rounds"] if rnd for s in rnd]
        bests = [min(rnd) if rnd else None for rnd in r["rounds"]]
        b = bs.best(frames, higher_is_better=False)
        med = statistics.median(frames) if frames else None
        out["configs"][name] = {"threads": r["threads"], "best_s": b, "median_s": med,
                                "round_best_s": bests, "error": r.get("error")}
        rows.append([name, r["threads"], None if b is None else f"{b:.3f}",
                     None if med is None else f"{med:.3f}",
                     bs.spread(bests, higher_is_better=False, unit=" s",
                               why=r.get("error") or "not measured")])
    text = [bs.table(["configuration", "threads", "best s/frame", "median s/frame",
                      "per-round bests"], rows)]
    for t in thread_counts:
        ort_cfg = {n: out["configs"][n]["best_s"] for n in out["configs"]
                   if n.startswith("onnxruntime") and out["configs"][n]["threads"] == t}
        ours = [out["configs"][n]["best_s"] for n in out["configs"]
                if n.startswith("engine") and out["configs"][n]["threads"] == t]
        fast = bs.fastest(ort_cfg, higher_is_better=False)
        ratio = bs.ratio(ort_cfg.get(fast), ours[0] if ours else None)
        out["ratios"][str(t)] = {"onnxruntime_fastest": fast, "engine_speedup": ratio}
        text.append(f"{t} thread{'s' if t != 1 else ''}: onnxruntime's fastest "
                    f"({fast or 'none measured'}) / engine = {bs.fmt_ratio(ratio)} "
                    "(> 1: the engine is faster)")
    one = [out["configs"][n]["best_s"] for n in out["configs"]
           if n.startswith("engine") and out["configs"][n]["threads"] == 1]
    for t in thread_counts:
        if t == 1:
            continue
        many = [out["configs"][n]["best_s"] for n in out["configs"]
                if n.startswith("engine") and out["configs"][n]["threads"] == t]
        s = bs.ratio(one[0] if one else None, many[0] if many else None)
        out["ratios"][f"engine_scaling_{t}"] = s
        text.append(f"engine scaling 1 -> {t} threads: {bs.fmt_ratio(s)}")
    return "\n".join(text), out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quadbev", required=True, help="path of the built quadbev binary")
    ap.add_argument("--ours", required=True, help="path of the built model_frames example")
    ap.add_argument("--preset", default="tiny")
    ap.add_argument("--onnx", help="an ONNX file to run instead of the preset's export "
                    "(onnxruntime only: the engine runs the preset)")
    ap.add_argument("--frames", type=int, default=2, help="timed frames per configuration and round")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", default="1,all", help="thread counts, e.g. 1,2 or 1,all")
    ap.add_argument("--int8", default="s8,u8", help="onnxruntime's quantized variants: "
                    "activations s8 (int8), u8 (uint8) or both")
    ap.add_argument("--heads", default="all", help="the engine's heads: all or round-robin")
    ap.add_argument("--workdir", required=True)
    ap.add_argument("--json", help="write the report here too")
    a = ap.parse_args()
    import logging

    import onnxruntime as ort

    ort.set_default_logger_severity(3)
    logging.getLogger().setLevel(logging.ERROR)
    cores = os.cpu_count() or 1
    counts = sorted({cores if t == "all" else int(t) for t in a.threads.split(",")})
    os.makedirs(a.workdir, exist_ok=True)
    f32 = a.onnx or os.path.join(a.workdir, f"{a.preset}.onnx")
    if any(v not in ("s8", "u8") for v in a.int8.split(",")):
        sys.exit(f"--int8 {a.int8}: s8, u8 or s8,u8")
    if not a.onnx:
        print(f"exporting {a.preset} to ONNX ...", flush=True)
        subprocess.run([a.quadbev, "export-onnx", "--preset", a.preset, "--out", f32],
                       check=True, stdout=subprocess.DEVNULL)
    quantized = {}
    for act in a.int8.split(","):
        quantized[act] = os.path.splitext(f32)[0] + f".{act}.onnx"
        print(f"onnxruntime static quantization, {act} activations (QDQ, per-channel int8 "
              "weights, 2 calibration frames) ...", flush=True)
        quantize_int8(f32, quantized[act], 2, act)
    sessions = {}
    for t in counts:
        sessions[f"onnxruntime f32 @{t}"] = (ort_session(f32, t), t)
        for act, q in quantized.items():
            sessions[f"onnxruntime {act} QDQ @{t}"] = (ort_session(q, t), t)
    feed = feeds(next(iter(sessions.values()))[0], 1)
    res = {}
    for name, (_, t) in sessions.items():
        res[name] = {"threads": t, "rounds": []}
    for t in counts:
        res[f"engine int8 @{t}"] = {"threads": t, "rounds": []}
    print(f"{cpu_name()}, {cores} cores; onnxruntime {ort.__version__}; preset {a.preset}; "
          f"{a.rounds} rounds x {a.frames} frames per configuration", flush=True)
    for r in range(a.rounds):
        for name, (sess, t) in sessions.items():
            res[name]["rounds"].append(ort_frames(sess, feed, a.frames))
        for t in counts:
            name = f"engine int8 @{t}"
            try:
                res[name]["rounds"].append(ours_frames(a.ours, a.preset, a.frames, t, a.heads))
            except RuntimeError as e:
                res[name]["rounds"].append(None)
                res[name]["error"] = str(e)
        line = ", ".join(f"{n} {min(v['rounds'][-1]):.3f}" if v["rounds"][-1] else f"{n} failed"
                         for n, v in res.items())
        print(f"round {r + 1}: {line} s/frame", flush=True)
    text, report = summarize(res, counts)
    report.update({"cpu": cpu_name(), "cores": cores, "onnxruntime": ort.__version__,
                   "preset": a.preset, "frames": a.frames, "rounds": a.rounds,
                   "heads": a.heads, "onnx": a.onnx})
    print(text)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(report, f, indent=1)
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
