"""The training set `quadbev dataset` writes (layout: `quadbev-host/src/scene/dataset.rs`),
as samples for the trainer.

A sample is one frame `t` of a scene with its history frames `t-1 .. t-(frames-1)`: the images
of all of them (normalised as the float network's input), the ego poses, and the ground truth
of frame `t` only (the history frames' BEVs are only inputs). Frames before the scene's first
have no history: zeros and the identity warp, as the engine's `Sequence` starts a drive.
"""
import json
import os

import numpy as np
import torch

from . import targets as T
from .geometry import motion_sample_grid


class Split:
    """The scenes of one split (`train`, `val`, `test`) of a dataset directory."""

    def __init__(self, root, split):
        with open(os.path.join(root, "dataset.json")) as fh:
            self.meta = json.load(fh)
        self.cfg = self.meta["network"]
        norm = self.meta["input_normalization"]
        self.mean = torch.tensor(norm["mean"]).reshape(1, 3, 1, 1)
        self.std = torch.tensor(norm["std"]).reshape(1, 3, 1, 1)
        d = os.path.join(root, split)
        self.scenes = []
        for name in sorted(os.listdir(d), key=int) if os.path.isdir(d) else []:
            sd = os.path.join(d, name)
            with open(os.path.join(sd, "frames.json")) as fh:
                frames = json.load(fh)["frames"]
            self.scenes.append({
                "seed": int(name),
                "images": np.load(os.path.join(sd, "images.npy"), mmap_mode="r"),
                "depth": np.load(os.path.join(sd, "depth.npy"), mmap_mode="r"),
                "map": np.load(os.path.join(sd, "map.npy"), mmap_mode="r"),
                "occ": np.load(os.path.join(sd, "occ.npy"), mmap_mode="r"),
                "frames": frames,
            })
        self.index = [(s, t) for s, sc in enumerate(self.scenes) for t in range(len(sc["frames"]))]

    def __len__(self):
        return len(self.index)

    def images(self, s, t):
        """Frame `t` of scene `s` as the network input `[N][3][H][W]` float32."""
        px = torch.from_numpy(np.array(self.scenes[s]["images"][t], dtype=np.float32))
        return (px - self.mean) / self.std

    def sample(self, i, flip=(False, False), view=None):
        """Sample `i`: images of the frame and of each history slot (None where the drive had
        not started), the warp grids `[ny][nx][2]` of the history slots, and the targets,
        mirrored by `flip = (flip_x, flip_y)` (`targets.flip_frame`). `view = (variants, v)`:
        the images and the depth map as image-augmentation variant `v` sees them
        (`image_aug.Variants`; the BEV ground truth does not change)."""
        s, t = self.index[i]
        sc = self.scenes[s]
        fr = sc["frames"][t]
        variants, v = view if view is not None else (None, 0)

        def images(tt):
            x = self.images(s, tt)
            return x if variants is None else variants.images(x, v)

        depth = np.asarray(sc["depth"][t]) if variants is None else variants.depth(sc["depth"][t], v)
        hist, grids = [], []
        for k in range(1, self.cfg["frames"]):
            if t - k >= 0:
                hist.append(images(t - k))
                grids.append(motion_sample_grid(self.cfg["bev"], sc["frames"][t - k]["pose"], fr["pose"]))
            else:
                hist.append(None)
                grids.append(motion_sample_grid(self.cfg["bev"], fr["pose"], fr["pose"]))
        fr, map_gt, occ_gt = T.flip_frame(fr, np.asarray(sc["map"][t]), np.asarray(sc["occ"][t]), *flip)
        tg = T.frame_targets(self.cfg, fr, map_gt, occ_gt, depth)
        return {"images": images(t), "history": hist,
                "grids": [torch.from_numpy(g) for g in grids], "targets": tg}


def batch(split, indices, flips=None, variants=None, views=None):
    """The samples `indices` stacked: images `[B*N][3][H][W]`, per history slot the images of
    the samples that have it (and which those are), grids `[B][ny][nx][2]`, targets, and the
    BEV flips `(flip_x, flip_y)` per sample (`flips`, default none) that the targets have and
    the network must apply (`QuadBEV.heads(..., flips=...)`). With image augmentation
    (`variants`, an `image_aug.Variants`, and `views`, one variant index per sample) the
    samples are seen through their variants and `tables` (per sample) and each slot's
    `tables` (per sample that has the slot) are the pool tables the network must use
    (`QuadBEV.extract(..., tables)`); without, both are None (the model's own tables)."""
    flips = list(flips) if flips is not None else [(False, False)] * len(indices)
    if variants is None:
        items = [split.sample(i, f) for i, f in zip(indices, flips)]
        tables = None
    else:
        items = [split.sample(i, f, (variants, v)) for i, f, v in zip(indices, flips, views)]
        tables = [variants.tables[v] for v in views]
    slots = []
    for k in range(split.cfg["frames"] - 1):
        have = [j for j, it in enumerate(items) if it["history"][k] is not None]
        imgs = torch.cat([items[j]["history"][k] for j in have]) if have else None
        slots.append({"have": have, "images": imgs,
                      "tables": None if tables is None else [tables[j] for j in have],
                      "grid": torch.stack([it["grids"][k] for it in items])})
    return {"images": torch.cat([it["images"] for it in items]), "slots": slots,
            "targets": T.collate([it["targets"] for it in items]), "size": len(items),
            "flips": flips, "tables": tables}
