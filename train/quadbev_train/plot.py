"""Loss curves of training runs as a PNG.

    python -m quadbev_train.plot --out curves.png RUN_DIR [RUN_DIR ...]

One panel per task (det, map, lane, occ, depth) with every run's loss against the step
(a moving mean over `--smooth` steps, log scale), stage boundaries dotted.
"""
import argparse
import json
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

PANELS = ["det", "map", "lane", "occ", "depth"]


def read_log(run):
    with open(os.path.join(run, "log.jsonl")) as fh:
        return [json.loads(line) for line in fh if line.strip()]


def smooth(v, n):
    if n <= 1 or len(v) < n:
        return np.asarray(v)
    c = np.cumsum(np.insert(np.asarray(v, dtype=np.float64), 0, 0.0))
    return np.concatenate([c[1:n] / np.arange(1, n), (c[n:] - c[:-n]) / n])


def plot(runs, out, smooth_n=25, labels=None):
    fig, axes = plt.subplots(1, len(PANELS), figsize=(4 * len(PANELS), 3.4), dpi=100)
    for r, run in enumerate(runs):
        recs = read_log(run)
        label = labels[r] if labels else os.path.basename(os.path.normpath(run))
        steps = [x["step"] for x in recs]
        for ax, task in zip(axes, PANELS):
            v = [x["depth"] if task == "depth" else x["tasks"][task] for x in recs]
            ax.plot(steps, smooth(v, smooth_n), label=label, lw=1.2)
            if r == 0:
                for a, b in zip(recs, recs[1:]):
                    if a["stage"] != b["stage"]:
                        ax.axvline(b["step"], color="grey", ls=":", lw=0.8)
    for ax, task in zip(axes, PANELS):
        ax.set_title(f"{task} loss")
        ax.set_xlabel("step")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--out", required=True)
    ap.add_argument("--smooth", type=int, default=25)
    a = ap.parse_args()
    plot(a.runs, a.out, a.smooth)


if __name__ == "__main__":
    main()
