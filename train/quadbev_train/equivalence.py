"""Writes the PyTorch side of the PyTorch-against-Rust check (`tests/torch_train.rs`).

    python -m quadbev_train.equivalence --config CFG.json --reference REF.onnx --out DIR [--seed S]

The trainable network (batch norms included, random weights and random running statistics,
eval mode) runs a sequence of frames with ego motion, its history carried the way the Rust
`Sequence` carries it; DIR receives the folded weights (`weights.safetensors`, the Rust names),
each frame's images and every output as .npy, and `manifest.json` (poses, file names). The Rust
test runs its float executor on the same weights, images and poses and compares every output.
"""
import argparse
import json
import os

import numpy as np
import torch
from safetensors.torch import save_file

from .geometry import motion_sample_grid
from .net import OUTPUT_NAMES, grid_n, trainable


def randomise_batch_norms(model, gen):
    """Running statistics and affine parameters away from the identity, so folding matters."""
    with torch.no_grad():
        for name, m in model.named_modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                n = m.num_features
                m.running_mean.copy_((torch.rand(n, generator=gen) - 0.5) * 0.4)
                m.running_var.copy_(0.5 + torch.rand(n, generator=gen))
                m.weight.copy_(0.7 + 0.6 * torch.rand(n, generator=gen))
                m.bias.copy_((torch.rand(n, generator=gen) - 0.5) * 0.2)


def run(cfg, reference, out, seed, frames):
    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    model = trainable(cfg, reference)
    randomise_batch_norms(model, gen)
    model.eval()
    os.makedirs(out, exist_ok=True)
    save_file(model.folded_state(), os.path.join(out, "weights.safetensors"))
    nx, ny = grid_n(cfg["bev"])
    C = cfg["context_channels"]
    history = []  # (bev_curr, pose), most recent first
    manifest = {"frames": []}
    for f in range(frames):
        pose = {"x": 1.7 * f, "y": 0.3 * f, "yaw": 0.07 * f}
        images = (torch.rand(cfg["cameras"], 3, cfg["image_h"], cfg["image_w"], generator=gen) * 2 - 1)
        hist = []
        for k in range(1, cfg["frames"]):
            if k - 1 < len(history):
                bev, prev = history[k - 1]
                g = motion_sample_grid(cfg["bev"], prev, pose)
            else:
                bev = torch.zeros(1, C, ny, nx)
                g = motion_sample_grid(cfg["bev"], pose, pose)
            hist += [bev, torch.from_numpy(g)[None]]
        with torch.no_grad():
            outs = model(images, *hist)
        history.insert(0, (outs[0], pose))
        del history[cfg["frames"] - 1:]
        entry = {"pose": pose, "images": f"f{f}_images.npy", "outputs": {}}
        np.save(os.path.join(out, entry["images"]), images.numpy())
        for name, t in zip(OUTPUT_NAMES, outs):
            file = f"f{f}_{name}.npy"
            np.save(os.path.join(out, file), t.numpy().astype(np.float32))
            entry["outputs"][name] = file
        manifest["frames"].append(entry)
    with open(os.path.join(out, "manifest.json"), "w") as fh:
        json.dump(manifest, fh)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", required=True, help="the resolved config JSON (`quadbev info --json`'s `config`)")
    ap.add_argument("--reference", required=True, help="the Rust reference ONNX (pool tables, grids)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--frames", type=int, default=3)
    a = ap.parse_args()
    with open(a.config) as fh:
        cfg = json.load(fh)
    run(cfg, a.reference, a.out, a.seed, a.frames)


if __name__ == "__main__":
    main()
