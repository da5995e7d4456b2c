"""Losses of the QuadBEV heads, vectorised torch; every loss is a finite scalar, also with no
positives (no objects, no lanes, no valid depth).

Targets are the batch dicts of `targets.collate` (keys `det_*`, `lane_*`, `map`, `occ`,
`depth`); outputs are the head tensors, batch first.
"""

import numpy as np
import torch
import torch.nn.functional as F

from .targets import grids


def gaussian_focal_loss(logits, target, alpha=2.0, beta=4.0):
    """CenterNet's penalty-reduced focal loss of `sigmoid(logits)` against a gaussian heatmap.

    Peaks (`target == 1`) count `-(1 - p)^alpha log p`, all other cells
    `-(1 - target)^beta p^alpha log(1 - p)`; the sum is divided by the number of peaks (at
    least 1). Probabilities are clamped to `[1e-4, 1 - 1e-4]`.
    """
    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = target.eq(1)
    pos_loss = -torch.log(p) * (1 - p).pow(alpha)
    neg_loss = -torch.log(1 - p) * p.pow(alpha) * (1 - target).pow(beta)
    loss = torch.where(pos, pos_loss, neg_loss).sum()
    return loss / pos.sum().clamp(min=1)


def _gather(maps, ind):
    """`maps [B][C][ny][nx]` at flat cells `ind [B][M]` -> `[B][M][C]`."""
    b, c = maps.shape[:2]
    flat = maps.reshape(b, c, -1)
    return flat.gather(2, ind[:, None, :].expand(b, c, ind.shape[1])).transpose(1, 2)


def _overlap(c1, s1, c2, s2):
    """Length of the overlap of intervals centred at c1, c2 with lengths s1, s2."""
    lo = torch.maximum(c1 - s1 / 2, c2 - s2 / 2)
    hi = torch.minimum(c1 + s1 / 2, c2 + s2 / 2)
    return (hi - lo).clamp(min=0)


def box_iou_aligned(pred, gt):
    """Differentiable approximate 3-D IoU of boxes `(x, y, z, l, w, h)` `pred [..][6]` and
    `(x, y, z, l, w, h, yaw)` `gt [..][7]`: the predicted box is taken axis-aligned in the GT
    box's frame (the yaw difference is ignored), so the BEV overlap is a product of two
    interval overlaps, times the height overlap."""
    dx, dy = pred[..., 0] - gt[..., 0], pred[..., 1] - gt[..., 1]
    c, s = torch.cos(gt[..., 6]), torch.sin(gt[..., 6])
    along = c * dx + s * dy          # predicted centre in the GT box's frame
    across = -s * dx + c * dy
    zero = torch.zeros_like(along)
    inter = (_overlap(along, pred[..., 3], zero, gt[..., 3])
             * _overlap(across, pred[..., 4], zero, gt[..., 4])
             * _overlap(pred[..., 2], pred[..., 5], gt[..., 2], gt[..., 5]))
    vol_p = pred[..., 3] * pred[..., 4] * pred[..., 5]
    vol_g = gt[..., 3] * gt[..., 4] * gt[..., 5]
    return inter / (vol_p + vol_g - inter).clamp(min=1e-6)


def det_losses(out, tgt, code_weights=(1, 1, 1, 1, 1, 1, 1, 1, 0.2, 0.2), *, cfg):
    """CenterPoint detection losses: {"heatmap", "reg", "iou"}.

    `out`: heatmap, reg, height, dim, rot, vel `[B][C][ny][nx]`; `tgt`: det_heatmap, det_ind,
    det_mask, det_box, det_gt_box. `cfg` gives the BEV grid to decode the boxes.

    * heatmap: `gaussian_focal_loss`.
    * reg: the 10 regression channels (reg, height, dim, rot, vel) gathered at each object's
      cell, L1 against `det_box` times `code_weights`, summed over channels and masked
      objects, divided by the number of objects (at least 1).
    * iou: `1 - IoU` of each masked object's decoded box (`x = (col + reg_x) * cell + x_min`,
      ..., `size = exp(dim)`) against `det_gt_box`, with the approximation of
      `box_iou_aligned`: the prediction is axis-aligned in the GT box's frame, i.e. the yaw
      difference is ignored (orientation is trained by the L1 on sin / cos), BEV overlap times
      height overlap. Mean over objects (at least 1).
    """
    g = grids(cfg).det
    mask = tgt["det_mask"]
    ind = tgt["det_ind"]
    n = mask.sum().clamp(min=1)
    heat = gaussian_focal_loss(out["heatmap"], tgt["det_heatmap"])

    maps = torch.cat([out["reg"], out["height"], out["dim"], out["rot"], out["vel"]], dim=1)
    pred = _gather(maps, ind)                                        # [B][M][10]
    w = torch.as_tensor(code_weights, dtype=pred.dtype, device=pred.device)
    l1 = (pred - tgt["det_box"]).abs() * w
    reg = torch.where(mask[..., None], l1, torch.zeros_like(l1)).sum() / n

    nx = out["heatmap"].shape[-1]
    col, row = (ind % nx).to(pred.dtype), (ind // nx).to(pred.dtype)
    x = (col + pred[..., 0]) * g.cell + g.x_min
    y = (row + pred[..., 1]) * g.cell + g.y_min
    size = pred[..., 3:6].clamp(-10, 10).exp()
    boxes = torch.cat([x[..., None], y[..., None], pred[..., 2:3], size], dim=-1)
    iou = box_iou_aligned(boxes, tgt["det_gt_box"].to(pred.dtype))
    iou_loss = torch.where(mask, 1 - iou, torch.zeros_like(iou)).sum() / n
    return {"heatmap": heat, "reg": reg, "iou": iou_loss}


def _sigmoid_focal(logits, target, alpha, gamma):
    """Element-wise sigmoid focal loss `alpha_t (1 - p_t)^gamma BCE(logits, target)`."""
    target = target.to(logits.dtype)
    p = torch.sigmoid(logits)
    ce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    p_t = p * target + (1 - p) * (1 - target)
    alpha_t = alpha * target + (1 - alpha) * (1 - target)
    return alpha_t * (1 - p_t).pow(gamma) * ce


def sigmoid_focal_loss(logits, target, alpha=0.25, gamma=2.0):
    """RetinaNet's sigmoid focal loss (as BEVFusion's map head uses), mean over all elements:
    `alpha_t (1 - p_t)^gamma BCE(logits, target)`."""
    return _sigmoid_focal(logits, target, alpha, gamma).mean()


def map_loss(logits, target, alpha=0.25, gamma=2.0):
    """Map loss of `logits [B][C][my][mx]` against the 0/1 `target` of the same shape:
    `(mean over layers, per-layer values [C])` of the sigmoid focal loss."""
    per_layer = _sigmoid_focal(logits, target, alpha, gamma).mean(dim=(0, 2, 3))
    return per_layer.mean(), per_layer


def _norm(v):
    """Euclidean norm over the last axis, with a finite gradient at 0."""
    return v.pow(2).sum(-1).clamp(min=1e-12).sqrt()


def embedding_loss(embedding, instance, delta_v=0.5, delta_d=3.0):
    """Discriminative push-pull loss (De Brabandere et al. 2017, as BEV-LaneDet uses) of
    `embedding [B][2][ly][lx]` for the lane ids `instance [B][ly][lx]` (0 = no lane).

    Per image: pull = mean over instances of the mean over its cells of
    `relu(||e - mu_k|| - delta_v)^2`; push = mean over instance pairs of
    `relu(2 delta_d - ||mu_a - mu_b||)^2` (0 with fewer than 2 instances). Returns the mean over
    the batch of pull + push (images without lanes count 0).
    """
    b, e = embedding.shape[:2]
    k = int(instance.max().item()) + 1 if instance.numel() else 1
    emb = embedding.permute(0, 2, 3, 1).reshape(b, -1, e)            # [B][P][E]
    inst = instance.reshape(b, -1)
    flat = (inst + k * torch.arange(b, device=inst.device)[:, None]).reshape(-1)
    count = torch.zeros(b * k, dtype=emb.dtype, device=emb.device)
    count.index_add_(0, flat, torch.ones_like(flat, dtype=emb.dtype))
    total = torch.zeros(b * k, e, dtype=emb.dtype, device=emb.device)
    total.index_add_(0, flat, emb.reshape(-1, e))
    mu = total / count.clamp(min=1)[:, None]                         # [B*K][E]

    lane = (inst > 0).reshape(-1).to(emb.dtype)
    pull_cell = (_norm(emb.reshape(-1, e) - mu[flat]) - delta_v).clamp(min=0).pow(2) * lane
    pull_sum = torch.zeros(b * k, dtype=emb.dtype, device=emb.device)
    pull_sum.index_add_(0, flat, pull_cell)
    present = (count > 0).reshape(b, k)
    present[:, 0] = False
    n_inst = present.sum(1)
    pull_inst = (pull_sum / count.clamp(min=1)).reshape(b, k) * present
    pull = pull_inst.sum(1) / n_inst.clamp(min=1)

    mu = mu.reshape(b, k, e)
    dist = _norm(mu[:, :, None, :] - mu[:, None, :, :])              # [B][K][K]
    upper = torch.ones(k, k, dtype=torch.bool, device=mu.device).triu(1)
    pairs = present[:, :, None] & present[:, None, :] & upper
    hinge = (2 * delta_d - dist).clamp(min=0).pow(2) * pairs
    push = hinge.sum((1, 2)) / pairs.sum((1, 2)).clamp(min=1)
    return (pull + push).mean()


def lane_losses(out, tgt, delta_v=0.5, delta_d=3.0):
    """Lane losses: {"conf", "offset", "embed", "class"}.

    `out`: confidence `[B][1][ly][lx]`, offset `[B][1]`, embedding `[B][2]`, class `[B][K]`;
    `tgt`: lane_conf, lane_offset, lane_instance, lane_cls. conf: BCE with logits over all
    cells; offset: MSE over `lane_offset_mask` (lane cells and their row neighbours; lane
    cells where the target has no mask); embed: `embedding_loss`; class: cross entropy over lane
    cells (cls -1 ignored). Offset and class are divided by their cell count (at least 1).
    """
    conf = F.binary_cross_entropy_with_logits(out["confidence"][:, 0],
                                              tgt["lane_conf"].to(out["confidence"].dtype))
    lane = tgt["lane_instance"] > 0
    sq = (out["offset"][:, 0] - tgt["lane_offset"]).pow(2)
    om = tgt.get("lane_offset_mask", lane)
    offset = torch.where(om, sq, torch.zeros_like(sq)).sum() / om.sum().clamp(min=1)
    embed = embedding_loss(out["embedding"], tgt["lane_instance"], delta_v, delta_d)
    cls = tgt["lane_cls"]
    ce = F.cross_entropy(out["class"], cls, ignore_index=-1, reduction="sum")
    return {"conf": conf, "offset": offset, "embed": embed,
            "class": ce / (cls >= 0).sum().clamp(min=1)}


def occ_loss(logits, target, class_weights=None):
    """Occupancy cross entropy over classes per voxel: `logits [B][nz][classes][oy][ox]`
    (z first, then class), `target [B][nz][oy][ox]` class indices, optional `class_weights
    [classes]`; the weighted mean as `F.cross_entropy` takes it (divided by the sum of the
    target voxels' weights)."""
    if logits.shape[:2] + logits.shape[3:] != target.shape:
        raise ValueError(f"occ logits {tuple(logits.shape)} do not fit target "
                         f"{tuple(target.shape)}")
    nll = -F.log_softmax(logits, dim=2).gather(2, target.unsqueeze(2)).squeeze(2)
    if class_weights is None:
        return nll.mean()
    w = torch.as_tensor(class_weights, dtype=logits.dtype, device=logits.device)[target]
    return (nll * w).sum() / w.sum().clamp(min=1e-12)


def occ_class_weights(counts):
    """ENet-style class weights `1 / ln(1.02 + freq)` from per-class voxel counts (numpy or
    torch vector), as FlashOcc-style class balancing; a float32 tensor."""
    c = torch.as_tensor(np.asarray(counts, dtype=np.float64))
    freq = c / c.sum().clamp(min=1)
    return (1.0 / torch.log(1.02 + freq)).to(torch.float32)


def depth_loss(probs, target):
    """BEVDepth depth loss: BCE of the depth probabilities `[B*N][D][h][w]` against the one-hot
    bins `target [B*N][h][w]`, over pixels with `target >= 0`; mean over valid pixels and bins
    (0 if none). Probabilities are clamped to `[1e-6, 1 - 1e-6]`."""
    d = probs.shape[1]
    valid = target >= 0
    onehot = F.one_hot(target.clamp(min=0), d).permute(0, 3, 1, 2).to(probs.dtype)
    p = probs.clamp(1e-6, 1 - 1e-6)
    bce = -(onehot * torch.log(p) + (1 - onehot) * torch.log(1 - p))
    bce = torch.where(valid[:, None], bce, torch.zeros_like(bce))
    return bce.sum() / (valid.sum() * d).clamp(min=1)
