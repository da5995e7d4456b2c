"""Training targets of the QuadBEV heads, built per frame from the dataset's ground truth.

Every target encodes exactly what the Rust engine decodes (`quadbev-core/src/decode/`):

* detection: CenterPoint heatmap (one channel per class) plus per-object regression targets
  gathered at the object's centre cell, `(reg_x, reg_y, z, log l, log w, log h, sin yaw,
  cos yaw, vx, vy)`; the engine decodes `x = (col + reg_x) * cell + x_min`, `size = exp(dim)`,
  `yaw = atan2(sin, cos)`.
* lanes (on the lane grid, the BEV grid upsampled by `lane.upsample`): confidence, lateral
  offset in cells, instance ids for the embedding loss and per-cell classes.
* map / occupancy: the dataset's arrays as tensors.
* depth: BEVDepth-style bin index of the nearest point per 16 x 16 image patch.

Grid convention: ego frame x forward, y left, z up; a BEV tensor is `[C][ny][nx]` (row = y
index, column = x index); cell `(ix, iy)` covers `[x_min + ix * cell, x_min + (ix + 1) * cell)`.
Grid sizes and depth bins are the network's own (`net.grid_n`, `net.depth_count`).
"""

import math
from collections import namedtuple

import numpy as np
import torch

from .net import depth_count, grid_n

# Image pixels per depth-feature pixel (the backbone's stride at the depth head).
DEPTH_STRIDE = 16

Grid = namedtuple("Grid", "x_min y_min cell nx ny")
OccGrid = namedtuple("OccGrid", "x_min y_min cell nx ny nz z_min cell_z")
DepthBins = namedtuple("DepthBins", "min step D")
Grids = namedtuple("Grids", "det lane map occ depth")


def _grid(spec):
    nx, ny = grid_n(spec)
    return Grid(
        x_min=float(np.float32(spec["x_min"])),
        y_min=float(np.float32(spec["y_min"])),
        cell=float(np.float32(spec["cell"])),
        nx=nx,
        ny=ny,
    )


def grids(cfg):
    """The grids of all heads: `Grids(det, lane, map, occ, depth)`.

    `det`, `lane`, `map` are `Grid(x_min, y_min, cell, nx, ny)`; the lane grid has the BEV
    origin and `cell / lane.upsample`; `occ` adds `nz, z_min, cell_z`; `depth` is
    `DepthBins(min, step, D)` with `D = ceil((max - min) / step - 1e-6)`.
    """
    det = _grid(cfg["bev"])
    s = max(int(cfg["lane"]["upsample"]), 1)
    lane = Grid(det.x_min, det.y_min, float(np.float32(det.cell) / np.float32(s)),
                det.nx * s, det.ny * s)
    m = _grid(cfg["map"]["grid"])
    og = cfg["occ"]["grid"]
    o = _grid(og)
    nz = max(int(cfg["occ"]["z_bins"]), 1)
    cell_z = float((np.float32(og["z_max"]) - np.float32(og["z_min"])) / np.float32(nz))
    occ = OccGrid(*o, nz=nz, z_min=float(np.float32(og["z_min"])), cell_z=cell_z)
    d = cfg["depth"]
    bins = DepthBins(float(np.float32(d["min"])), float(np.float32(d["step"])), depth_count(d))
    return Grids(det, lane, m, occ, bins)


# ----------------------------------------------------------------------------- detection


def gaussian_radius(det_size, min_overlap=0.7):
    """CenterNet's gaussian radius for a box of `det_size = (h, w)` cells.

    The smallest of the three radii (from three quadratics: both corners shifted inward,
    outward, or one of each) at which a shifted box still has IoU `min_overlap` with the
    ground truth. Kept with CenterNet's `(b + sqrt(b^2 - 4ac)) / 2` form, as CenterPoint uses it.
    """
    h, w = det_size
    b1 = h + w
    c1 = w * h * (1 - min_overlap) / (1 + min_overlap)
    r1 = (b1 + math.sqrt(b1 * b1 - 4 * c1)) / 2
    a2 = 4
    b2 = 2 * (h + w)
    c2 = (1 - min_overlap) * w * h
    r2 = (b2 + math.sqrt(b2 * b2 - 4 * a2 * c2)) / 2
    a3 = 4 * min_overlap
    b3 = -2 * min_overlap * (h + w)
    c3 = (min_overlap - 1) * w * h
    r3 = (b3 + math.sqrt(b3 * b3 - 4 * a3 * c3)) / 2
    return min(r1, r2, r3)


def draw_gaussian(heatmap, col, row, radius):
    """Draws a `(2r + 1)^2` gaussian (sigma = (2r + 1) / 6, peak 1) at `(col, row)` into the
    2-D `heatmap` in place, keeping the maximum where gaussians overlap."""
    d = np.arange(-radius, radius + 1, dtype=np.float64)
    sigma = (2 * radius + 1) / 6.0
    g = np.exp(-(d[None, :] ** 2 + d[:, None] ** 2) / (2 * sigma * sigma))
    g[g < np.finfo(np.float64).eps * g.max()] = 0
    ny, nx = heatmap.shape
    left, right = min(col, radius), min(nx - col, radius + 1)
    top, bottom = min(row, radius), min(ny - row, radius + 1)
    window = heatmap[row - top:row + bottom, col - left:col + right]
    patch = g[radius - top:radius + bottom, radius - left:radius + right]
    np.maximum(window, patch.astype(heatmap.dtype), out=window)


def det_targets(cfg, boxes, max_objs=128):
    """CenterPoint targets of one frame's `boxes` (frames.json form), as torch tensors.

    Returns `heatmap [classes][ny][nx]` f32 and, for the first `max_objs` boxes whose centre is
    in the grid (in order): `ind [max_objs]` i64 (`row * nx + col`), `mask` bool, `cls` i64,
    `box [max_objs][10]` f32 `(reg_x, reg_y, z, log l, log w, log h, sin yaw, cos yaw, vx, vy)`
    and `gt_box [max_objs][7]` f32 `(x, y, z, l, w, h, yaw)`. Boxes outside the grid are
    skipped; every in-grid box is drawn on the heatmap, even past `max_objs`.
    """
    g = grids(cfg).det
    classes = int(cfg["det"]["classes"])
    heatmap = np.zeros((classes, g.ny, g.nx), np.float32)
    ind = np.zeros(max_objs, np.int64)
    mask = np.zeros(max_objs, bool)
    cls = np.zeros(max_objs, np.int64)
    box = np.zeros((max_objs, 10), np.float32)
    gt_box = np.zeros((max_objs, 7), np.float32)
    k = 0
    for b in boxes:
        c = int(b["class"])
        x, y, z = (float(v) for v in b["centre"])
        length, width, height = (float(v) for v in b["size"])
        yaw = float(b["yaw"])
        vx, vy = (float(v) for v in b["velocity"])
        u = (x - g.x_min) / g.cell
        v = (y - g.y_min) / g.cell
        col, row = math.floor(u), math.floor(v)
        if not (0 <= col < g.nx and 0 <= row < g.ny):
            continue
        # CenterPoint uses a minimum radius of 2 at its 0.8 m output cells (0.1 m voxels,
        # stride 8); our cells are several times coarser, so the minimum is 1 cell.
        radius = max(int(gaussian_radius((length / g.cell, width / g.cell), 0.1)), 1)
        draw_gaussian(heatmap[c], col, row, radius)
        if k < max_objs:
            ind[k] = row * g.nx + col
            mask[k] = True
            cls[k] = c
            box[k] = (u - col, v - row, z, math.log(length), math.log(width), math.log(height),
                      math.sin(yaw), math.cos(yaw), vx, vy)
            gt_box[k] = (x, y, z, length, width, height, yaw)
            k += 1
    return {
        "heatmap": torch.from_numpy(heatmap),
        "ind": torch.from_numpy(ind),
        "mask": torch.from_numpy(mask),
        "cls": torch.from_numpy(cls),
        "box": torch.from_numpy(box),
        "gt_box": torch.from_numpy(gt_box),
    }


# ----------------------------------------------------------------------------- lanes


def _densify(points, step):
    """Points every at most `step` metres along the polyline `points [n][2]` (ends included)."""
    p = np.asarray(points, np.float64).reshape(-1, 2)
    if len(p) < 2:
        return p
    seg = p[1:] - p[:-1]
    n = np.maximum(np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / step), 1).astype(np.int64)
    start = np.repeat(np.arange(len(seg)), n)
    # t = i / n_s for i = 0 .. n_s - 1 within each segment s.
    first = np.cumsum(n) - n
    t = (np.arange(n.sum()) - np.repeat(first, n)) / np.repeat(n, n)
    samples = p[start] + t[:, None] * seg[start]
    return np.concatenate([samples, p[-1:]], axis=0)


def lane_targets(cfg, lanes):
    """Lane-head targets of one frame's `lanes` (frames.json form) on the lane grid.

    Each polyline is sampled every `0.1 * cell` and the samples binned into cells. Returns
    `conf [ly][lx]` f32 (1 where a lane passes), `offset` f32 (in a lane cell: the mean of
    `(y - y_min) / cell - row` over the owning lane's samples there: the lateral offset, which
    the engine's decoder adds to the row and averages per column), `instance` i64 (0 none,
    `k + 1` for lane `k`; a cell crossed by several lanes goes to the one with most samples in
    it, the first on ties), `cls` i64 (-1 none, else the owning lane's class) and
    `offset_mask` bool: the cells whose offset is supervised, every lane cell and the cells
    one row either side of one (not lane cells themselves), whose `offset` is the lane's row
    coordinate minus their own row (in `[-1, 2)`). The decoder averages `row + offset` over
    every confident cell of a lane in a column; a confidence a row wider than the lane then
    still decodes to the lane, where an unsupervised offset would pull the point anywhere.
    """
    g = grids(cfg).lane
    n_cells = g.ny * g.nx
    best = np.zeros(n_cells, np.int64)        # samples of the owning lane
    instance = np.zeros(n_cells, np.int64)
    offset = np.zeros(n_cells, np.float64)
    cls = np.full(n_cells, -1, np.int64)
    for k, lane in enumerate(lanes):
        s = _densify(lane["points"], 0.1 * g.cell)
        if len(s) == 0:
            continue
        u = (s[:, 0] - g.x_min) / g.cell
        v = (s[:, 1] - g.y_min) / g.cell
        col, row = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
        keep = (col >= 0) & (col < g.nx) & (row >= 0) & (row < g.ny)
        idx = row[keep] * g.nx + col[keep]
        count = np.bincount(idx, minlength=n_cells)
        frac = np.bincount(idx, weights=v[keep] - row[keep], minlength=n_cells)
        win = count > best
        best[win] = count[win]
        instance[win] = k + 1
        offset[win] = frac[win] / count[win]
        cls[win] = int(lane["class"])
    shape = (g.ny, g.nx)
    mask = instance.reshape(shape) > 0
    off = offset.reshape(shape)
    near = np.zeros(shape, bool)
    # A non-lane cell `dr` rows past a lane cell gets the lane's row coordinate (row_lane +
    # offset) minus its own row (row_lane + dr); the lane cell above (dr = 1) wins ties.
    for dr, lane_rows, cells in ((1, np.s_[:-1], np.s_[1:]), (-1, np.s_[1:], np.s_[:-1])):
        take = np.zeros(shape, bool)
        take[cells] = mask[lane_rows]
        take &= ~mask & ~near
        shifted = np.zeros(shape)
        shifted[cells] = off[lane_rows]
        off = np.where(take, shifted - dr, off)
        near |= take
    return {
        "conf": torch.from_numpy((instance > 0).astype(np.float32).reshape(shape)),
        "offset": torch.from_numpy(off.astype(np.float32)),
        "offset_mask": torch.from_numpy((mask | near).reshape(shape)),
        "instance": torch.from_numpy(instance.reshape(shape)),
        "cls": torch.from_numpy(cls.reshape(shape)),
    }


# ----------------------------------------------------------------------------- dense


def _check_shape(name, array, shape):
    if tuple(array.shape) != tuple(shape):
        raise ValueError(f"{name} has shape {tuple(array.shape)}, expected {tuple(shape)}")


def map_targets(cfg, map_gt):
    """The map ground truth `u8 [classes][my][mx]` (0/1 per layer) as a float32 tensor."""
    g = grids(cfg).map
    a = np.asarray(map_gt)
    _check_shape("map_gt", a, (int(cfg["map"]["classes"]), g.ny, g.nx))
    return torch.from_numpy(a.astype(np.float32))


def occ_targets(cfg, occ_gt):
    """The occupancy ground truth `u8 [nz][oy][ox]` (class per voxel) as an int64 tensor."""
    g = grids(cfg).occ
    a = np.asarray(occ_gt)
    _check_shape("occ_gt", a, (g.nz, g.ny, g.nx))
    return torch.from_numpy(a.astype(np.int64))


def depth_targets(cfg, depth):
    """BEVDepth depth-bin targets: `depth f32 [N][H][W]` (metres, 0 for sky) to `i64 [N][h][w]`,
    `h = H // 16`, `w = W // 16`.

    Per 16 x 16 patch the minimum positive depth picks the bin `floor((d - min) / step)`; -1
    where the patch has no positive depth or it is outside `[min, min + D * step)`.
    """
    bins = grids(cfg).depth
    d = np.asarray(depth, np.float32)
    _check_shape("depth", d, (int(cfg["cameras"]), int(cfg["image_h"]), int(cfg["image_w"])))
    n, h, w = d.shape[0], d.shape[1] // DEPTH_STRIDE, d.shape[2] // DEPTH_STRIDE
    d = d[:, :h * DEPTH_STRIDE, :w * DEPTH_STRIDE].astype(np.float64)
    d = np.where(np.isfinite(d) & (d > 0), d, np.inf)
    nearest = d.reshape(n, h, DEPTH_STRIDE, w, DEPTH_STRIDE).min(axis=(2, 4))
    valid = (nearest >= bins.min) & (nearest < bins.min + bins.D * bins.step)
    k = np.floor((np.where(valid, nearest, bins.min) - bins.min) / bins.step).astype(np.int64)
    k = np.where(valid, np.minimum(k, bins.D - 1), -1)
    return torch.from_numpy(k)


# ----------------------------------------------------------------------------- BEV flips


def _symmetric(name, spec):
    nx, ny = grid_n(spec)
    x_min, y_min, cell = (float(np.float32(spec[k])) for k in ("x_min", "y_min", "cell"))
    for lo, n in ((x_min, nx), (y_min, ny)):
        if abs(lo + n * cell / 2) > 1e-4 * max(cell, 1.0):
            raise ValueError(f"BEV flips need grids centred on the ego: the {name} grid is not")


def check_flippable(cfg):
    """Raises unless every head grid is centred on the ego, so that mirroring a grid's rows
    (columns) is mirroring y (x) in the ego frame."""
    _symmetric("BEV", cfg["bev"])
    _symmetric("map", cfg["map"]["grid"])
    _symmetric("occupancy", cfg["occ"]["grid"])


def flip_frame(frame_json, map_gt, occ_gt, flip_x, flip_y):
    """BEVDet's BEV data augmentation (BDA), flips only: the frame's ground truth mirrored in
    the ego frame, `x -> -x` (`flip_x`) and/or `y -> -y` (`flip_y`), consistently with the
    BEV features mirrored along their columns / rows (`QuadBEV.heads(..., flips=...)`).

    Boxes: centre, velocity and heading (`yaw -> pi - yaw` for x, `-yaw` for y); lanes: their
    points; the map `[classes][my][mx]` and occupancy `[nz][oy][ox]` arrays: their columns /
    rows reversed. Returns `(frame_json, map_gt, occ_gt)` copies; the grids must be centred
    (`check_flippable`). Rotations are not offered: on the fixed grids they would resample.
    """
    if not (flip_x or flip_y):
        return frame_json, map_gt, occ_gt
    sx, sy = (-1.0 if flip_x else 1.0), (-1.0 if flip_y else 1.0)

    def yaw(a):
        a = -a if flip_y else a
        return math.pi - a if flip_x else a

    out = dict(frame_json)
    out["boxes"] = [dict(b, centre=[sx * b["centre"][0], sy * b["centre"][1], b["centre"][2]],
                         velocity=[sx * b["velocity"][0], sy * b["velocity"][1]],
                         yaw=yaw(float(b["yaw"])))
                    for b in frame_json.get("boxes", [])]
    out["lanes"] = [dict(l, points=[[sx * p[0], sy * p[1]] for p in l["points"]])
                    for l in frame_json.get("lanes", [])]
    axes = tuple(a for a, f in ((1, flip_y), (2, flip_x)) if f)
    return out, np.flip(np.asarray(map_gt), axes).copy(), np.flip(np.asarray(occ_gt), axes).copy()


# ----------------------------------------------------------------------------- frames


def frame_targets(cfg, frame_json, map_gt, occ_gt, depth):
    """All targets of one frame (a frames.json entry plus its arrays), as one dict of tensors:
    det_heatmap, det_ind, det_mask, det_cls, det_box, det_gt_box, lane_conf, lane_offset,
    lane_instance, lane_cls, map, occ, depth."""
    out = {}
    for key, value in det_targets(cfg, frame_json.get("boxes", [])).items():
        out["det_" + key] = value
    for key, value in lane_targets(cfg, frame_json.get("lanes", [])).items():
        out["lane_" + key] = value
    out["map"] = map_targets(cfg, map_gt)
    out["occ"] = occ_targets(cfg, occ_gt)
    out["depth"] = depth_targets(cfg, depth)
    return out


def collate(targets):
    """Stacks a list of `frame_targets` dicts key by key along a new batch dimension 0."""
    return {key: torch.stack([t[key] for t in targets]) for key in targets[0]}
