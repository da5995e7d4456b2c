"""Trains QuadBEV on a `quadbev dataset` directory with the paper's recipe (section III-B, IV).

    python -m quadbev_train.train --data DIR --reference REF.onnx --out OUT
        [--recipe progressive|joint|gradnorm|single:det|single:map|single:lane|single:occ]
        [--steps 1200,1200,1200] [--batch 4] [--lr-scale 10] [--threads 2] [--bda]
        [--image-aug DIR]

Recipes (each stage switchable by giving it 0 steps):
- `progressive` (the paper): stage 1 trains the extractor end to end with the map head only
  (AdamW, lr 1e-4, weight decay 1e-2); stage 2 freezes backbone, neck, depth net and BEV
  encoder and trains all four heads, the primary head at 2e-4 and the others at 2e-5, the
  primary rotating det -> map -> lane -> occ over equal intervals; stage 3 trains end to end at
  1e-4 with the backbone at 1e-5, GradNorm (Chen et al. 2018, alpha 1.5, on the last shared
  layer `bev_neck.up2_conv.1`) balancing the four task weights from equal values.
- `joint`: one end-to-end stage, all tasks, fixed equal weights, lr 1e-4.
- `gradnorm`: `joint` with GradNorm.
- `single:TASK`: one end-to-end stage with that task alone.
Augmentation (BEVDet's): `--bda` mirrors the BEV and its ground truth (`targets.flip_frame`);
`--image-aug DIR` sees each sample through one of the jittered resize / crop rigs of DIR or the
dataset's own (`image_aug.py`: images and depth resampled, pooled with that rig's tables).
`--lr-scale` multiplies every rate (the paper's are for a pretrained backbone at batch 8; the
scale and the step counts used are written to the summary). The depth BCE (BEVDepth) is added
with weight 1 wherever the depth net trains.

OUT receives `weights.safetensors` (batch norms folded, the Rust names), `log.jsonl` (one line
per step: stage, losses, task weights, seconds) and `summary.json`.
"""
import argparse
import json
import math
import os
import time

import numpy as np
import torch
from safetensors.torch import save_file

from . import losses as L
from . import image_aug
from . import targets as T
from .data import Split, batch
from .net import OUTPUT_NAMES, trainable

TASKS = ["det", "map", "lane", "occ"]
EXTRACTOR = ("backbone.", "neck.", "depth.")
BEV_ENCODER = ("bev_encoder.", "bev_neck.")
SHARED_LAYER = "bev_neck.up2_conv.1"
PAPER_LR = {"stage1": 1e-4, "stage2_primary": 2e-4, "stage2_aux": 2e-5, "stage3": 1e-4, "stage3_backbone": 1e-5}
WEIGHT_DECAY = 1e-2
GRADNORM_ALPHA = 1.5
DET_REG_WEIGHT = 0.25


def forward(model, b):
    """The head outputs of a batch (history BEVs from the same extractor, detached, as
    BEVDet4D) and the depth probabilities of the current frames."""
    bev, depth = model.extract(b["images"], b.get("tables"))
    hist = []
    with torch.no_grad():
        for slot in b["slots"]:
            prev = torch.zeros_like(bev)
            if slot["have"]:
                pb, _ = model.extract(slot["images"], slot.get("tables"))
                prev[slot["have"]] = pb
            hist += [prev, slot["grid"]]
    outs = dict(zip(OUTPUT_NAMES, model.heads(bev, hist, b.get("flips"))))
    return outs, depth


def task_losses(cfg, outs, depth, tg, occ_weights):
    """Each task's loss (the sum of its parts) and the parts, for logging."""
    det = L.det_losses({k: outs[f"det.{k}"] for k in ["heatmap", "reg", "height", "dim", "rot", "vel"]}, tg, cfg=cfg)
    lane = L.lane_losses({k: outs[f"lane.{k}"] for k in ["confidence", "offset", "embedding", "class"]}, tg)
    mp, _ = L.map_loss(outs["map.logits"], tg["map"])
    occ = L.occ_loss(outs["occ.logits"], tg["occ"], occ_weights)
    dep = L.depth_loss(depth, tg["depth"].reshape(-1, *tg["depth"].shape[2:]))
    parts = {f"det.{k}": v for k, v in det.items()}
    parts.update({f"lane.{k}": v for k, v in lane.items()})
    parts.update({"map": mp, "occ": occ, "depth": dep})
    # CenterPoint weighs the box regression 0.25 against the heatmap.
    tasks = {"det": det["heatmap"] + DET_REG_WEIGHT * det["reg"] + det["iou"], "map": mp,
             "lane": sum(lane.values()), "occ": occ}
    return tasks, dep, parts


def param_groups(model, spec):
    """AdamW groups from `spec`: a list of (predicate(name) -> bool, lr); a parameter takes the
    first matching entry, lr None = frozen."""
    groups = {}
    for name, p in model.named_parameters():
        for i, (pred, lr) in enumerate(spec):
            if pred(name):
                if lr is None:
                    p.requires_grad_(False)
                else:
                    p.requires_grad_(True)
                    groups.setdefault(i, {"params": [], "lr": lr, "weight_decay": WEIGHT_DECAY})["params"].append(p)
                break
        else:
            p.requires_grad_(False)
    return [groups[i] for i in sorted(groups)]


def starts(prefixes):
    return lambda n: n.startswith(prefixes)


def stages(recipe, steps, scale):
    """The stages of a recipe: (name, steps, param spec (None: by the primary head), tasks, use
    depth loss, gradnorm, primary-head schedule or None)."""
    s = scale
    everything = lambda n: True  # noqa: E731
    if recipe == "progressive":
        s1, s2, s3 = (steps + [0, 0, 0])[:3]
        return [
            ("stage1", s1, [(starts(("det.", "lane.", "occ.")), None), (everything, PAPER_LR["stage1"] * s)],
             ["map"], True, False, None),
            # Stage 2's groups change with its primary head (`stage2_spec`).
            ("stage2", s2, None, TASKS, False, False, TASKS),
            ("stage3", s3, [(starts(("backbone.",)), PAPER_LR["stage3_backbone"] * s), (everything, PAPER_LR["stage3"] * s)],
             TASKS, True, True, None),
        ]
    total = sum(steps)
    if recipe in ("joint", "gradnorm"):
        return [(recipe, total, [(everything, PAPER_LR["stage3"] * s)], TASKS, True, recipe == "gradnorm", None)]
    if recipe.startswith("single:") and recipe[7:] in TASKS:
        task = recipe[7:]
        others = tuple(f"{t}." for t in TASKS if t != task)
        return [(recipe, total, [(starts(others), None), (everything, PAPER_LR["stage3"] * s)], [task], True, False, None)]
    raise SystemExit(f"unknown recipe `{recipe}`")


def stage2_spec(primary, scale):
    """Stage 2's groups with `primary` the primary head."""
    return [(starts(EXTRACTOR + BEV_ENCODER), None),
            (starts((f"{primary}.",)), PAPER_LR["stage2_primary"] * scale),
            (starts(tuple(f"{t}." for t in TASKS)), PAPER_LR["stage2_aux"] * scale),
            (lambda n: True, None)]


def occ_weights_of(split):
    counts = np.zeros(split.cfg["occ"]["classes"], dtype=np.int64)
    for sc in split.scenes:
        counts += np.bincount(np.asarray(sc["occ"]).reshape(-1), minlength=len(counts))[:len(counts)]
    return torch.as_tensor(L.occ_class_weights(counts), dtype=torch.float32)


def save_weights(model, out):
    """`weights.safetensors` (folded, the Rust names) and `state.pt` (to continue from)."""
    was_training = model.training
    model.eval()
    save_file(model.folded_state(), os.path.join(out, "weights.safetensors"))
    torch.save(model.state_dict(), os.path.join(out, "state.pt"))
    model.train(was_training)


def train(args):
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    split = Split(args.data, "train")
    if len(split) == 0:
        raise SystemExit(f"{args.data}: no training scenes")
    cfg = split.cfg
    if args.bda:
        T.check_flippable(cfg)
    model = trainable(cfg, args.reference)
    variants = None
    if args.image_aug:
        variants = image_aug.Variants.load(args.image_aug, split.meta["rig"], args.reference)
    if args.init:
        model.load_state_dict(torch.load(args.init))
    model.train()
    occ_w = occ_weights_of(split)
    rng = np.random.default_rng(args.seed)
    os.makedirs(args.out, exist_ok=True)
    log = open(os.path.join(args.out, "log.jsonl"), "w")
    t0 = time.time()
    step_total = 0
    plan = stages(args.recipe, [int(x) for x in args.steps.split(",")], args.lr_scale)
    for name, n_steps, spec, tasks, use_depth, gradnorm, rotation in plan:
        if n_steps <= 0:
            continue
        weights = torch.ones(len(tasks), requires_grad=gradnorm)
        w_opt = torch.optim.Adam([weights], lr=0.025) if gradnorm else None
        first = None
        opt, primary = None, None
        for i in range(n_steps):
            if rotation is not None:
                p = rotation[min(i * len(rotation) // n_steps, len(rotation) - 1)]
                if p != primary:
                    primary = p
                    opt = torch.optim.AdamW(param_groups(model, stage2_spec(p, args.lr_scale)))
            elif opt is None:
                opt = torch.optim.AdamW(param_groups(model, spec))
            idx = rng.choice(len(split), size=min(args.batch, len(split)), replace=False)
            # BDA flips: each axis mirrored with probability 1/2 (BEVDet's flip_dx / flip_dy).
            flips = [tuple(bool(v) for v in rng.random(2) < 0.5) for _ in idx] if args.bda else None
            # Image augmentation: each sample seen through a variant, the dataset's own included.
            views = [int(v) for v in rng.integers(0, len(variants), len(idx))] if variants else None
            b = batch(split, idx, flips, variants, views)
            outs, depth = forward(model, b)
            tl, dep, parts = task_losses(cfg, outs, depth, b["targets"], occ_w)
            losses = torch.stack([tl[t] for t in tasks])
            # The model sees the weights as constants; GradNorm moves them below.
            total = (weights.detach() * losses).sum()
            if use_depth:
                total = total + dep
            opt.zero_grad()
            if gradnorm:
                # GradNorm: |w_i grad_W L_i| towards the mean norm times the relative inverse
                # training rate ((L_i / L_i(0)) / mean) ^ alpha; then weights renormalised.
                W = dict(model.named_parameters())[f"{SHARED_LAYER}.weight"]
                norms = torch.stack([torch.autograd.grad(losses[k], W, retain_graph=True)[0].norm()
                                     for k in range(len(tasks))])
                if first is None:
                    first = losses.detach().clamp_min(1e-8)
                ratio = losses.detach() / first
                target = (norms * weights.detach()).mean() * (ratio / ratio.mean()) ** GRADNORM_ALPHA
                gn = (weights * norms - target).abs().sum()
                w_opt.zero_grad()
                weights.grad = torch.autograd.grad(gn, weights, retain_graph=True)[0]
            total.backward()
            torch.nn.utils.clip_grad_norm_([p for g in opt.param_groups for p in g["params"]], 35.0)
            opt.step()
            if gradnorm:
                w_opt.step()
                with torch.no_grad():
                    weights.clamp_(min=0.05)
                    weights.mul_(len(tasks) / weights.sum())
            step_total += 1
            rec = {"step": step_total, "stage": name, "primary": primary, "total": float(total.detach()),
                   "tasks": {t: float(tl[t].detach()) for t in TASKS}, "depth": float(dep.detach()),
                   "weights": dict(zip(tasks, [float(w) for w in weights.detach()])),
                   "parts": {k: float(v.detach()) for k, v in parts.items()}, "seconds": time.time() - t0}
            log.write(json.dumps(rec) + "\n")
            if step_total % args.print_every == 0:
                log.flush()
                print(f"{name} step {i + 1}/{n_steps}: total {rec['total']:.3f} "
                      + " ".join(f"{t} {rec['tasks'][t]:.3f}" for t in TASKS)
                      + f" depth {rec['depth']:.3f} ({rec['seconds']:.0f} s)", flush=True)
            if args.save_every and step_total % args.save_every == 0:
                save_weights(model, args.out)
            if not all(math.isfinite(v) for v in rec["tasks"].values()):
                raise SystemExit(f"non-finite loss at step {step_total}: {rec['tasks']}")
    log.close()
    save_weights(model, args.out)
    summary = {"recipe": args.recipe, "steps": args.steps, "batch": args.batch, "lr_scale": args.lr_scale,
               "seed": args.seed, "threads": args.threads, "bda": bool(args.bda),
               "image_aug": None if variants is None else variants.transforms,
               "train_scenes": len(split.scenes),
               "samples": len(split), "seconds": time.time() - t0, "total_steps": step_total}
    with open(os.path.join(args.out, "summary.json"), "w") as fh:
        json.dump(summary, fh, indent=1)
    return summary


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--reference", required=True, help="`quadbev export-onnx` of the network (pool tables, grids)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--recipe", default="progressive")
    ap.add_argument("--steps", default="1200,1200,1200", help="steps per stage (progressive) or their sum")
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--lr-scale", type=float, default=1.0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--init", default=None, help="a state.pt to start from")
    ap.add_argument("--print-every", type=int, default=20)
    ap.add_argument("--save-every", type=int, default=0, help="also write the weights every this many steps")
    ap.add_argument("--bda", action="store_true",
                    help="BEV data augmentation: mirror x and y each with probability 1/2 (targets.flip_frame)")
    ap.add_argument("--image-aug", default=None, metavar="DIR",
                    help="image augmentation: the jittered resize / crop variants of the rig in DIR "
                         "(rig_V.json + ref_V.onnx, image_aug.py), each sample seen through one of them "
                         "or the dataset's own")
    print(json.dumps(train(ap.parse_args(argv))))


if __name__ == "__main__":
    main()
