"""Image-space data augmentation (BEVDet's resize and crop jitter), consistent with the view
transform.

BEVDet jitters each training sample's image transform (sensor image -> network input: resize,
then crop) and feeds the changed transform to its view transform, so that the BEV stays where
it is while the image moves. Here the view transform is the BEV pool's index tables, which the
Rust side builds from a rig (`quadbev-host/src/bev/tables.rs`, rig transform in
`quadbev-host/src/rig.rs`: a sensor pixel `u` is `u * resize - crop_x` in the network input).
So augmentation is a fixed set of *variants*: rigs whose transform is the dataset's with a
jittered resize and crop, each with the pool tables `quadbev export-onnx --rig` writes for it.
A sample drawn with variant `k` has its images (and its history frames' images) resampled from
the dataset's network input to variant `k`'s, its depth map likewise (nearest), and is pooled
with variant `k`'s tables; the BEV ground truth is unchanged, as in BEVDet.

Jitter (BEVDet's nuScenes ranges, restricted to what the stored images hold): resize
`r' = r * U(1, 1 + max_zoom)` (zoom in only: the dataset's transform already uses the whole
sensor width, so a smaller resize would show pixels the stored image does not have), crop
bottom-aligned as BEVDet's (`crop_y = floor(sensor_h r') - out_h`), `crop_x` uniform over the
resized width. Every variant's window lies inside the dataset's, so resampling never reads
outside the stored image. Not offered: BEVDet's image rotation and image flip (the rig's
transform is resize and crop only).
"""
import copy
import json
import os
import argparse

import numpy as np
import torch
import torch.nn.functional as F

from .net import reference_initializers

# BEVDet's nuScenes resize range is (0.38, 0.55) around 0.44 (+25 %); zoom-in only here.
DEFAULT_MAX_ZOOM = 0.15


def resized(t, r):
    """`(round(sensor_w r), round(sensor_h r))`, as `ImageTransform::resized_w/h` rounds."""
    return int(round(t["sensor_w"] * r)), int(round(t["sensor_h"] * r))


def jittered_transform(t, rng, max_zoom=DEFAULT_MAX_ZOOM):
    """A jittered copy of the rig transform `t` (the `transform` object of a rig JSON)."""
    for _ in range(100):
        r = float(np.float32(t["resize"] * (1.0 + rng.uniform(0.0, max_zoom))))
        rw, rh = resized(t, r)
        if rw >= t["out_w"] and rh >= t["out_h"]:
            break
    else:
        raise ValueError(f"no resize in [1, {1 + max_zoom}] x {t['resize']} fits the output")
    # Bottom-aligned within the sensor: the rounded resized image can reach half a pixel past
    # it, which the stored image does not hold.
    bottom = min(rh, int(np.floor(t["sensor_h"] * r)))
    right = min(rw, int(np.floor(t["sensor_w"] * r)))
    return dict(t, resize=r, crop_y=bottom - t["out_h"],
                crop_x=int(rng.integers(0, right - t["out_w"] + 1)))


def input_affine(base, var):
    """The `affine_grid` matrix `[2][3]` (align_corners=False) that samples, for every pixel of
    variant transform `var`'s network input, the dataset transform `base`'s network input.

    A variant input pixel `u'` is sensor pixel `(u' + crop_x') / r'`, which is base input pixel
    `u = (u' + crop_x') s - crop_x` with `s = r / r'`; in the normalised coordinates
    `x = 2 u / W - 1` of `grid_sample` that is `x = s x' + s - 1 + 2 (crop_x' s - crop_x) / W`.
    """
    s = base["resize"] / var["resize"]
    W, H = base["out_w"], base["out_h"]
    tx = s - 1.0 + 2.0 * (var["crop_x"] * s - base["crop_x"]) / W
    ty = s - 1.0 + 2.0 * (var["crop_y"] * s - base["crop_y"]) / H
    return torch.tensor([[s, 0.0, tx], [0.0, s, ty]], dtype=torch.float32)


def sensor_window(t):
    """The sensor-pixel window `(x0, x1, y0, y1)` a transform's network input shows."""
    r = t["resize"]
    return (t["crop_x"] / r, (t["crop_x"] + t["out_w"]) / r,
            t["crop_y"] / r, (t["crop_y"] + t["out_h"]) / r)


def window_inside(base, var):
    """Whether variant `var`'s input window lies inside `base`'s, in sensor pixels, to within
    half a pixel of `base`'s input (integer crops of rounded sizes allow no better)."""
    x0, x1, y0, y1 = sensor_window(var)
    bx0, bx1, by0, by1 = sensor_window(base)
    eps = 0.5 / base["resize"]
    return x0 >= bx0 - eps and x1 <= bx1 + eps and y0 >= by0 - eps and y1 <= by1 + eps


def warp(x, theta, mode):
    """`x [M][C][H][W]` resampled through `theta [2][3]` (`input_affine`), same size; the edge
    pixels extend past the border (a variant's window may overhang by half a pixel)."""
    grid = F.affine_grid(theta.expand(x.shape[0], 2, 3), list(x.shape), align_corners=False)
    return F.grid_sample(x, grid, mode=mode, padding_mode="border", align_corners=False)


class Variants:
    """The augmentation variants of a dataset: variant 0 is the dataset's own transform (the
    reference tables), variants `1..k` jittered ones. `tables[v]` is `(ranks_depth,
    ranks_feat, ranks_bev)` int64, `thetas[v]` the image resampling of `input_affine`."""

    def __init__(self, base_transform, transforms, tables):
        self.transforms = transforms
        self.tables = tables
        self.thetas = [input_affine(base_transform, t) for t in transforms]

    def __len__(self):
        return len(self.transforms)

    @staticmethod
    def load(directory, rig, reference):
        """Variant 0 from the dataset's `rig` and the `reference` ONNX (its tables), variants
        `1..k` from `directory`'s `rig_{v}.json` (`write_rigs`) and `ref_{v}.onnx` (their
        `quadbev export-onnx --rig` files). Each rig must be the dataset's but for its
        transform's resize and crop, with its window inside the dataset's."""
        base = rig["transform"]
        transforms, tables = [base], [_tables(reference_initializers(reference))]
        v = 1
        while os.path.exists(os.path.join(directory, f"rig_{v}.json")):
            with open(os.path.join(directory, f"rig_{v}.json")) as fh:
                r = json.load(fh)
            t = r["transform"]
            same = {k: x for k, x in r.items() if k != "transform"} == \
                {k: x for k, x in rig.items() if k != "transform"}
            fixed = all(t[k] == base[k] for k in ("sensor_w", "sensor_h", "out_w", "out_h"))
            if not (same and fixed and window_inside(base, t)):
                raise ValueError(f"{directory}/rig_{v}.json is not a resize / crop variant of the dataset's rig")
            transforms.append(t)
            tables.append(_tables(reference_initializers(os.path.join(directory, f"ref_{v}.onnx"))))
            v += 1
        if v == 1:
            raise ValueError(f"{directory}: no rig_1.json (python -m quadbev_train.image_aug)")
        return Variants(base, transforms, tables)

    def images(self, images, v):
        """Images `[N][3][H][W]` (normalised network input) of the base transform as variant
        `v` sees them (bilinear)."""
        return images if v == 0 else warp(images, self.thetas[v], "bilinear")

    def depth(self, depth, v):
        """Depth maps `[N][H][W]` (metres, 0 = none) as variant `v` sees them (nearest)."""
        if v == 0:
            return np.asarray(depth)
        d = torch.from_numpy(np.array(depth, np.float32))[:, None]
        return warp(d, self.thetas[v], "nearest")[:, 0].numpy()


def write_rigs(rig, k, out_dir, seed=0, max_zoom=DEFAULT_MAX_ZOOM):
    """`out_dir/rig_{1..k}.json`: the dataset's `rig` with `k` jittered transforms."""
    rng = np.random.default_rng(seed)
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for v in range(1, k + 1):
        r = copy.deepcopy(rig)
        r["transform"] = jittered_transform(rig["transform"], rng, max_zoom)
        path = os.path.join(out_dir, f"rig_{v}.json")
        with open(path, "w") as fh:
            json.dump(r, fh, indent=1)
        paths.append(path)
    return paths


def _tables(inits):
    return tuple(torch.from_numpy(inits[f"view.bev_pool.{k}"].reshape(-1).astype(np.int64))
                 for k in ("ranks_depth", "ranks_feat", "ranks_bev"))


def main(argv=None):
    ap = argparse.ArgumentParser(description="Writes the jittered rigs of image augmentation "
                                 "(rig_1.json ..); export each with `quadbev export-onnx --rig "
                                 "rig_V.json --out ref_V.onnx` into the same folder, then train "
                                 "with --image-aug DIR.")
    ap.add_argument("--data", required=True, help="a `quadbev dataset` directory")
    ap.add_argument("--variants", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-zoom", type=float, default=DEFAULT_MAX_ZOOM)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    with open(os.path.join(args.data, "dataset.json")) as fh:
        rig = json.load(fh)["rig"]
    for p in write_rigs(rig, args.variants, args.out, args.seed, args.max_zoom):
        print(p)


if __name__ == "__main__":
    main()
