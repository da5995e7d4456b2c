"""Builds the PyTorch QuadBEV from a config, loads its weights from the Rust reference ONNX,
checks it against onnxruntime running that reference, exports it with torch.onnx.export and
checks the export the same way.

    python export.py --reference REF.onnx --config tiny|FILE.toml [--heads HEADS.toml] --out OUT.onnx
"""
import argparse
import collections
import os
import subprocess
import sys
import tempfile
import warnings

import numpy as np
import onnx
import torch

# The network definition lives in the training package (train/quadbev_train/net.py).
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "train"))
from quadbev_train.net import OUTPUT_NAMES, grid_n, load_config, load_reference, rust_input_names  # noqa: E402

TOL = 1e-5


def _keyword_safe_fx():
    """torch.fx writes `self.lane.class` for the submodule `lane.class` (the Rust weight name
    `lane.class.weight`), a SyntaxError: its `_format_target` checks `isidentifier()` but not
    `keyword.iskeyword()`. Patched so a keyword component is also written as getattr(...), which
    keeps the exported initializer names equal to the Rust weight names."""
    import keyword
    import torch.fx.graph as fxg

    def _format_target(base, target):
        r = base
        for e in target.split("."):
            if not e.isidentifier() or keyword.iskeyword(e):
                r = f'getattr({r}, "{e}")'
            else:
                r = f"{r}.{e}"
        return r

    fxg._format_target = _format_target


def make_inputs(cfg, seed, random_grids):
    rng = np.random.default_rng(seed)
    nx, ny = grid_n(cfg["bev"])
    C = cfg["context_channels"]
    feeds = {"images": rng.uniform(-1, 1, (cfg["cameras"], 3, cfg["image_h"], cfg["image_w"])).astype(np.float32)}
    gx = np.linspace(-1, 1, nx, dtype=np.float32)
    gy = np.linspace(-1, 1, ny, dtype=np.float32)
    ident = np.stack(np.meshgrid(gx, gy, indexing="xy"), -1)[None].astype(np.float32)  # [1,ny,nx,2] (x,y)
    for k in range(1, cfg["frames"]):
        feeds[f"prev_bev.{k}"] = rng.standard_normal((1, C, ny, nx)).astype(np.float32)
        if random_grids:
            feeds[f"warp_grid.{k}"] = rng.uniform(-1, 1, (1, ny, nx, 2)).astype(np.float32)
        else:
            feeds[f"warp_grid.{k}"] = ident.copy()
    return feeds


def rel_errors(a, b, names):
    out = {}
    for n in names:
        x, y = a[n].astype(np.float64), b[n].astype(np.float64)
        if x.shape != y.shape:
            raise ValueError(f"{n}: shape {x.shape} vs {y.shape}")
        out[n] = float(np.abs(x - y).max() / max(np.abs(y).max(), 1e-30))
    return out


def ort(py, model, inp, outp):
    here = os.path.dirname(os.path.abspath(__file__))
    subprocess.run([py, os.path.join(here, "ort_run.py"), model, inp, outp], check=True)
    return dict(np.load(outp))


def report(tag, errs):
    worst = max(errs.values())
    print(f"{tag}: max rel err {worst:.3e} ({max(errs, key=errs.get)})")
    for n, e in errs.items():
        print(f"    {n:18s} {e:.3e}")
    if worst > TOL:
        raise SystemExit(f"{tag}: {worst:.3e} > {TOL}")
    return worst


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--reference", required=True)
    ap.add_argument("--config", default="tiny")
    ap.add_argument("--out", required=True)
    ap.add_argument("--ort-python", default=os.environ.get(
        "ORT_PYTHON", os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", ".venv", "bin", "python")))
    ap.add_argument("--workdir", default=None)
    ap.add_argument("--exporter", choices=["dynamo", "torchscript"], default="dynamo",
                    help="dynamo: torch.onnx.export(dynamo=True), the default exporter (index_put_ accumulate "
                         "-> ScatterND reduction=add); torchscript: dynamo=False (its index_put_ accumulate "
                         "lowering is ScatterND without reduction + Add, wrong for repeated cells, so it "
                         "needs --pool scatter_add)")
    ap.add_argument("--pool", choices=["index_put", "scatter_add"], default="index_put")
    ap.add_argument("--heads", default=None,
                    help="a heads.toml: export the inputs and outputs under its ONNX names (its [inputs] and "
                         "[outputs] tables map ONNX name -> engine name)")
    args = ap.parse_args()
    to_onnx = {}  # engine name -> ONNX name
    if args.heads:
        import tomllib
        with open(args.heads, "rb") as f:
            h = tomllib.load(f)
        for table in ("inputs", "outputs"):
            for onnx_name, engine in h.get(table, {}).items():
                to_onnx[engine] = onnx_name

    torch.manual_seed(0)
    cfg = load_config(args.config)
    model = load_reference(cfg, args.reference)
    model.pool_mode = args.pool
    in_names = rust_input_names(cfg)
    ref_m = onnx.load(args.reference)
    ref_in = [i.name for i in ref_m.graph.input]
    ref_out = [o.name for o in ref_m.graph.output]
    assert ref_in == in_names, (ref_in, in_names)
    assert ref_out == OUTPUT_NAMES, ref_out
    print(f"config {cfg['name']}: {sum(p.numel() for p in model.parameters())} params, "
          f"{model.ranks_depth.numel()} pool points, inputs {in_names}")

    work = args.workdir or tempfile.mkdtemp(prefix="qb-torch-")
    os.makedirs(work, exist_ok=True)
    sets = [("identity grids", 0, False), ("random grids", 1, True)] if cfg["frames"] > 1 else [("inputs", 0, False), ("inputs seed 1", 1, False)]
    feeds_all, ref_outs, worst = [], [], {"torch_vs_ref": 0.0, "export_vs_ref": 0.0, "export_vs_torch": 0.0}
    for tag, seed, rg in sets:
        feeds = make_inputs(cfg, seed, rg)
        inp = os.path.join(work, f"in{seed}.npz")
        np.savez(inp, **feeds)
        ref = ort(args.ort_python, args.reference, inp, os.path.join(work, f"ref{seed}.npz"))
        with torch.no_grad():
            t = model(*[torch.from_numpy(feeds[n]) for n in in_names])
        tout = {n: v.numpy() for n, v in zip(OUTPUT_NAMES, t)}
        worst["torch_vs_ref"] = max(worst["torch_vs_ref"], report(f"torch vs ort(REF), {tag}", rel_errors(tout, ref, OUTPUT_NAMES)))
        feeds_all.append((tag, seed, inp, tout))
        ref_outs.append(ref)

    # Export.
    tag0, seed0, _, _ = feeds_all[0]
    ex_args = tuple(torch.from_numpy(v) for v in make_inputs(cfg, seed0, sets[0][2]).values())
    dynamo = args.exporter == "dynamo"
    if dynamo:
        _keyword_safe_fx()
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        kw = dict(opset_version=17, input_names=[to_onnx.get(n, n) for n in in_names],
                  output_names=[to_onnx.get(n, n) for n in OUTPUT_NAMES],
                  do_constant_folding=True, dynamo=dynamo)
        if dynamo:
            kw.update(external_data=False, optimize=True, verify=False)
        torch.onnx.export(model, ex_args, args.out, **kw)
    print(f"torch {torch.__version__} onnx {onnx.__version__}: exported {args.out} "
          f"(dynamo={dynamo}, pool={args.pool}, opset_version=17)")
    for x in w:
        print(f"  warning: {x.category.__name__}: {str(x.message)[:300]}")
    onnx.checker.check_model(args.out, full_check=True)

    from_onnx = {v: k for k, v in to_onnx.items()}
    for (tag, seed, inp, tout), ref in zip(feeds_all, ref_outs):
        named = os.path.join(work, f"in{seed}_named.npz")
        np.savez(named, **{to_onnx.get(k, k): v for k, v in np.load(inp).items()})
        got = ort(args.ort_python, args.out, named, os.path.join(work, f"out{seed}.npz"))
        got = {from_onnx.get(k, k): v for k, v in got.items()}
        worst["export_vs_ref"] = max(worst["export_vs_ref"], report(f"ort(OUT) vs ort(REF), {tag}", rel_errors(got, ref, OUTPUT_NAMES)))
        worst["export_vs_torch"] = max(worst["export_vs_torch"], max(rel_errors(got, tout, OUTPUT_NAMES).values()))

    m = onnx.load(args.out)
    hist = collections.Counter(n.op_type for n in m.graph.node)
    print(f"{args.out}: ir_version {m.ir_version}, opset {[(o.domain or 'ai.onnx', o.version) for o in m.opset_import]}, "
          f"producer {m.producer_name} {m.producer_version}, {os.path.getsize(args.out)} bytes, "
          f"{len(m.graph.node)} nodes, {len(m.graph.initializer)} initializers")
    print("inputs:", [(i.name, [d.dim_value for d in i.type.tensor_type.shape.dim]) for i in m.graph.input])
    print("outputs:", [o.name for o in m.graph.output])
    print("op histogram:")
    for op, n in sorted(hist.items(), key=lambda kv: (-kv[1], kv[0])):
        print(f"    {op:18s} {n}")
    print(f"SUMMARY {cfg['name']}: torch_vs_ref {worst['torch_vs_ref']:.3e} export_vs_ref {worst['export_vs_ref']:.3e} "
          f"export_vs_torch {worst['export_vs_torch']:.3e}")


if __name__ == "__main__":
    main()
