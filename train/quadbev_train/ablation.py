"""The ablation of the paper's section IV on held-out scenes: every task trained alone, all
tasks jointly with fixed equal weights, jointly with GradNorm, and the progressive recipe, each
scored by `quadbev eval` (float and INT8 against ground truth).

    python -m quadbev_train.ablation --data DIR --reference REF.onnx --quadbev QUADBEV --out OUT
        [--steps 600] [--batch 4] [--lr-scale 10] [--scenes 30000..30016] [--threads 1]
        [--recipes single:det,single:map,single:lane,single:occ,joint,gradnorm,progressive]

Every recipe gets the same number of steps (`progressive` splits them 3:2:3 over its stages),
so the table compares recipes at one reduced schedule; it says so. OUT receives one directory
per recipe, `ablation.json`, `ablation.md` (the table) and `loss_curves.png`.
"""
import argparse
import json
import os
import subprocess
import sys

from . import plot

HEADLINE = [("det", "map", "det mAP"), ("det", "nds", "det NDS"), ("map", "miou", "map mIoU"),
            ("lane", "f_score", "lane F"), ("occ", "miou", "occ mIoU")]


def progressive_steps(total):
    s1, s2 = total * 3 // 8, total * 2 // 8
    return f"{s1},{s2},{total - s1 - s2}"


def run(args):
    os.makedirs(args.out, exist_ok=True)
    rows = []
    for recipe in args.recipes.split(","):
        out = os.path.join(args.out, recipe.replace(":", "-"))
        steps = progressive_steps(args.steps) if recipe == "progressive" else str(args.steps)
        if not os.path.exists(os.path.join(out, "summary.json")):
            subprocess.run([sys.executable, "-m", "quadbev_train.train", "--data", args.data,
                            "--reference", args.reference, "--out", out, "--recipe", recipe,
                            "--steps", steps, "--batch", str(args.batch), "--lr-scale", str(args.lr_scale),
                            "--threads", str(args.threads), "--print-every", "100"], check=True)
        ev = subprocess.run([args.quadbev, "eval", "--preset", args.preset, "--weights",
                             os.path.join(out, "weights.safetensors"), "--scenes", args.scenes, "--json"],
                            check=True, capture_output=True, text=True)
        report = json.loads(ev.stdout)
        with open(os.path.join(out, "eval.json"), "w") as fh:
            fh.write(ev.stdout)
        with open(os.path.join(out, "summary.json")) as fh:
            summary = json.load(fh)
        rows.append({"recipe": recipe, "steps": steps, "seconds": summary["seconds"],
                     "float": {k: report["float"][a][b] for a, b, k in HEADLINE},
                     "int8": {k: report["int8"][a][b] for a, b, k in HEADLINE}})
        print(json.dumps(rows[-1]), flush=True)
    with open(os.path.join(args.out, "ablation.json"), "w") as fh:
        json.dump({"steps": args.steps, "batch": args.batch, "lr_scale": args.lr_scale,
                   "scenes": args.scenes, "rows": rows}, fh, indent=1)
    with open(os.path.join(args.out, "ablation.md"), "w") as fh:
        fh.write(table(rows, args))
    plot.plot([os.path.join(args.out, r["recipe"].replace(":", "-")) for r in rows],
              os.path.join(args.out, "loss_curves.png"), labels=[r["recipe"] for r in rows])
    return rows


def fmt(v):
    return "-" if v is None else f"{v:.3f}"


def table(rows, args):
    """The Markdown table: float (INT8) per headline metric; a task trained alone has only its
    own metrics."""
    head = "| recipe | steps | minutes | " + " | ".join(k for _, _, k in HEADLINE) + " |\n"
    head += "|---" * (3 + len(HEADLINE)) + "|\n"
    for r in rows:
        own = r["recipe"][7:] if r["recipe"].startswith("single:") else None
        cells = []
        for task, _, k in HEADLINE:
            if own and task != own:
                cells.append("")
            else:
                cells.append(f"{fmt(r['float'][k])} ({fmt(r['int8'][k])})")
        head += f"| {r['recipe']} | {r['steps']} | {r['seconds'] / 60:.1f} | " + " | ".join(cells) + " |\n"
    return (f"Held-out scenes {args.scenes}, float (INT8); every recipe at the same reduced schedule of "
            f"{args.steps} steps of batch {args.batch} (lr scale {args.lr_scale}).\n\n" + head)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True)
    ap.add_argument("--reference", required=True)
    ap.add_argument("--quadbev", required=True, help="the quadbev CLI")
    ap.add_argument("--out", required=True)
    ap.add_argument("--preset", default="tiny")
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--lr-scale", type=float, default=10.0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--scenes", default="30000..30016")
    ap.add_argument("--recipes", default="single:det,single:map,single:lane,single:occ,joint,gradnorm,progressive")
    run(ap.parse_args())


if __name__ == "__main__":
    main()
