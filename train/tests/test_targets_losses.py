"""Tests of quadbev_train.targets and quadbev_train.losses on the tiny preset."""

import json
import math
import os
import sys
import unittest

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402

from quadbev_train import losses, targets  # noqa: E402

torch.set_num_threads(1)

TINY = json.loads("""
{"backbone_act": "silu", "bev": {"cell": 3.200000047683716, "x_max": 51.20000076293945,
 "x_min": -51.20000076293945, "y_max": 51.20000076293945, "y_min": -51.20000076293945,
 "z_max": 3.0, "z_min": -5.0}, "bev_blocks": [1, 1, 1], "bev_channels": [32, 48, 64],
 "bev_neck_channels": 32, "cameras": 6, "context_channels": 16,
 "depth": {"max": 50.0, "min": 2.0, "step": 3.0}, "depth_aspp": 8, "depth_mid": 32,
 "det": {"classes": 10, "encoder": 32, "head_conv": 16}, "elan_depth": 4,
 "elan_hidden": [8, 16, 16, 24], "elan_out": [16, 32, 48, 64], "frames": 4, "image_h": 64,
 "image_w": 192, "lane": {"channels": 16, "classes": 4, "encoder": 16, "upsample": 2},
 "map": {"channels": 16, "classes": 6, "encoder": 16, "grid": {"cell": 2.5, "x_max": 50.0,
 "x_min": -50.0, "y_max": 50.0, "y_min": -50.0, "z_max": 3.0, "z_min": -5.0}},
 "name": "tiny", "neck_channels": 32, "occ": {"channels": 16, "classes": 18, "encoder": 16,
 "grid": {"cell": 2.0, "x_max": 40.0, "x_min": -40.0, "y_max": 40.0, "y_min": -40.0,
 "z_max": 5.400000095367432, "z_min": -1.0}, "z_bins": 8}, "stem": [8, 16, 16, 16]}
""")

G = targets.grids(TINY)


def box(cls, centre, size, yaw, vel=(0.0, 0.0)):
    return {"class": cls, "centre": list(centre), "size": list(size), "yaw": yaw,
            "velocity": list(vel)}


# Car at negative x, pedestrian in the last column / first row, a truck outside the grid, a bus.
BOXES = [
    box(0, (-20.3, 5.7, -1.0), (4.5, 1.9, 1.6), 0.7, (3.0, -1.0)),
    box(8, (50.9, -50.9, 0.2), (0.7, 0.6, 1.8), -2.9, (0.5, 0.2)),
    box(1, (60.0, 0.0, 0.0), (10.0, 2.5, 3.5), 0.0),
    box(3, (10.1, 20.2, 0.5), (12.0, 2.9, 3.4), math.pi / 2 + 0.1, (-4.0, 2.0)),
]
IN_GRID = [BOXES[0], BOXES[1], BOXES[3]]


def cell_of(grid, x, y):
    return math.floor((x - grid.x_min) / grid.cell), math.floor((y - grid.y_min) / grid.cell)


def all_grads_finite(case, tensors):
    for t in tensors:
        case.assertIsNotNone(t.grad)
        case.assertTrue(torch.isfinite(t.grad).all())


class GridsTest(unittest.TestCase):
    def test_tiny(self):
        self.assertEqual((G.det.nx, G.det.ny), (32, 32))
        self.assertAlmostEqual(G.det.cell, 3.2, places=6)
        self.assertEqual((G.lane.nx, G.lane.ny), (64, 64))
        self.assertAlmostEqual(G.lane.cell, 1.6, places=6)
        self.assertEqual(G.lane.x_min, G.det.x_min)
        self.assertEqual((G.map.nx, G.map.ny), (40, 40))
        self.assertEqual((G.occ.nx, G.occ.ny, G.occ.nz), (40, 40, 8))
        self.assertAlmostEqual(G.occ.cell_z, 0.8, places=6)
        self.assertEqual(G.depth, (2.0, 3.0, 16))


class DetTargetsTest(unittest.TestCase):
    def setUp(self):
        self.t = targets.det_targets(TINY, BOXES, max_objs=8)

    def test_gaussian_radius_hand_worked(self):
        # h = 10, w = 5, min_overlap = 0.1: the third quadratic has a = 0.4,
        # b = -2 * 0.1 * 15 = -3, c = (0.1 - 1) * 50 = -45, so sqrt(b^2 - 4ac) = sqrt(9 + 72) = 9
        # and r3 = (-3 + 9) / 2 = 3; r1 = (15 + sqrt(225 - 4 * 50 * 0.9 / 1.1)) / 2 ~ 11.4 and
        # r2 = (30 + sqrt(900 - 16 * 45)) / 2 ~ 21.7 are larger, so the radius is 3.
        self.assertAlmostEqual(targets.gaussian_radius((10, 5), 0.1), 3.0, places=9)
        # h = w = 2: r3 = (-0.8 + sqrt(0.64 + 4 * 0.4 * 3.6)) / 2 = (sqrt(6.4) - 0.8) / 2.
        self.assertAlmostEqual(targets.gaussian_radius((2, 2), 0.1),
                               (math.sqrt(6.4) - 0.8) / 2, places=9)

    def test_heatmap_peaks(self):
        hm = self.t["heatmap"].numpy()
        self.assertEqual(hm.shape, (10, 32, 32))
        self.assertEqual(hm.dtype, np.float32)
        for b in IN_GRID:
            col, row = cell_of(G.det, *b["centre"][:2])
            c = b["class"]
            self.assertEqual(hm[c, row, col], 1.0)
            for dr, dc in ((0, 1), (0, -1), (1, 0), (-1, 0)):
                r, cc = row + dr, col + dc
                if 0 <= r < 32 and 0 <= cc < 32:
                    # Radius 1 (the minimum): sigma = 3 / 6, value exp(-1 / (2 sigma^2)).
                    self.assertLess(hm[c, r, cc], 1.0)
                    self.assertAlmostEqual(float(hm[c, r, cc]), math.exp(-2.0), places=6)
            far = np.ones((32, 32), bool)
            far[max(row - 3, 0):row + 4, max(col - 3, 0):col + 4] = False
            self.assertTrue((hm[c][far] == 0).all())
        used = {b["class"] for b in IN_GRID}
        for c in range(10):
            if c not in used:
                self.assertTrue((hm[c] == 0).all(), f"channel {c}")
        # The outside truck draws nothing.
        self.assertTrue((hm[1] == 0).all())

    def test_radius_extent_and_max_overlap(self):
        # 33 m x 17 m at 3.2 m cells: (10.3, 5.3) cells, radius ~3.15 -> 3.
        big = box(0, (0.1, 0.1, 0.0), (33.0, 17.0, 3.0), 0.0)
        hm = targets.det_targets(TINY, [big])["heatmap"].numpy()[0]
        col, row = cell_of(G.det, 0.1, 0.1)
        self.assertGreater(hm[row, col + 3], 0.0)
        self.assertEqual(hm[row, col + 4], 0.0)
        # Two nearby boxes: the heatmap is the element-wise max of the single ones.
        a = box(0, (-20.3, 5.7, -1.0), (4.5, 1.9, 1.6), 0.0)
        b = box(0, (-17.0, 5.7, -1.0), (4.5, 1.9, 1.6), 0.0)
        both = targets.det_targets(TINY, [a, b])["heatmap"]
        one = targets.det_targets(TINY, [a])["heatmap"]
        two = targets.det_targets(TINY, [b])["heatmap"]
        self.assertTrue(torch.equal(both, torch.maximum(one, two)))

    def test_regression_decodes_boxes(self):
        t = self.t
        self.assertEqual(t["mask"].tolist(), [True] * 3 + [False] * 5)
        for k, b in enumerate(IN_GRID):
            col, row = cell_of(G.det, *b["centre"][:2])
            self.assertEqual(int(t["ind"][k]), row * G.det.nx + col)
            self.assertEqual(int(t["cls"][k]), b["class"])
            r = t["box"][k].double().numpy()
            self.assertTrue(0 <= r[0] < 1 and 0 <= r[1] < 1)
            x = (col + r[0]) * G.det.cell + G.det.x_min
            y = (row + r[1]) * G.det.cell + G.det.y_min
            np.testing.assert_allclose([x, y, r[2]], b["centre"], atol=1e-5)
            np.testing.assert_allclose(np.exp(r[3:6]), b["size"], atol=1e-5)
            yaw = math.atan2(r[6], r[7])
            self.assertLess(abs(math.remainder(yaw - b["yaw"], 2 * math.pi)), 1e-5)
            np.testing.assert_allclose(r[8:10], b["velocity"], atol=1e-5)
            np.testing.assert_allclose(t["gt_box"][k].numpy(),
                                       b["centre"] + b["size"] + [b["yaw"]], atol=1e-5)
        # The outside truck is not among the masked objects.
        self.assertFalse((t["gt_box"][t["mask"]][:, 0] > 51.2).any())

    def test_max_objs(self):
        t = targets.det_targets(TINY, BOXES, max_objs=2)
        self.assertEqual(t["mask"].tolist(), [True, True])
        self.assertEqual(t["cls"].tolist(), [0, 8])
        # The third in-grid box (bus) is still on the heatmap.
        col, row = cell_of(G.det, 10.1, 20.2)
        self.assertEqual(float(t["heatmap"][3, row, col]), 1.0)


def polyline_distance(points, p):
    """Distance from point p to the polyline `points [n][2]`."""
    a, b = points[:-1], points[1:]
    ab = b - a
    t = np.clip(((p - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0, 1)
    return np.hypot(*(a + t[:, None] * ab - p).T).min()


def dense_cells(grid, points, step=0.005):
    """Cells of the lane grid -> [metres of polyline in them, metres * in-cell x fraction],
    by fine sampling."""
    out = {}
    for a, b in zip(points[:-1], points[1:]):
        n = max(int(np.ceil(np.hypot(*(b - a)) / step)), 1)
        s = a + (np.arange(n) + 0.5)[:, None] / n * (b - a)
        col = np.floor((s[:, 0] - grid.x_min) / grid.cell).astype(int)
        row = np.floor((s[:, 1] - grid.y_min) / grid.cell).astype(int)
        seg = np.hypot(*(b - a)) / n
        frac = (s[:, 1] - grid.y_min) / grid.cell - row
        for key, f in zip(zip(row.tolist(), col.tolist()), frac.tolist()):
            acc = out.setdefault(key, [0.0, 0.0])
            acc[0] += seg
            acc[1] += seg * f
    return out


class LaneTargetsTest(unittest.TestCase):
    def setUp(self):
        straight = np.array([[-39.5 + i, 3.3] for i in range(80)], float)
        t = np.linspace(0, 1, 88)[:, None]
        diagonal = np.array([-30.0, -28.0]) + t * np.array([60.0, 63.0])
        self.polylines = [straight, diagonal]
        self.lanes = [{"class": 1, "points": straight.tolist()},
                      {"class": 2, "points": diagonal.tolist()}]
        self.t = targets.lane_targets(TINY, self.lanes)
        self.dense = [dense_cells(G.lane, p) for p in self.polylines]

    def test_cells_set(self):
        conf = self.t["conf"].numpy()
        self.assertEqual(conf.shape, (64, 64))
        # x in [-39.5, 39.5] at 1.6 m cells: columns 7..56 of row 34 (y = 3.3), no others.
        inst = self.t["instance"].numpy()
        self.assertTrue((conf[34, 7:57] == 1).all())
        self.assertEqual(set(np.nonzero(inst == 1)[0].tolist()), {34})
        self.assertTrue(set(np.nonzero(inst[34] == 1)[0].tolist()) <= set(range(7, 57)))
        for dense in self.dense:
            for (r, c), (metres, _) in dense.items():
                if metres > 0.2:
                    self.assertEqual(conf[r, c], 1.0, (r, c))
        # Every set cell touches a polyline: its centre is within half a cell diagonal.
        half_diag = G.lane.cell * math.sqrt(0.5) + 1e-6
        for r, c in zip(*np.nonzero(conf)):
            centre = np.array([(c + 0.5) * G.lane.cell + G.lane.x_min,
                               (r + 0.5) * G.lane.cell + G.lane.y_min])
            d = min(polyline_distance(p, centre) for p in self.polylines)
            self.assertLessEqual(d, half_diag, (r, c))

    def test_instances_and_classes(self):
        inst = self.t["instance"].numpy()
        cls = self.t["cls"].numpy()
        classes = [1, 2]
        shared = 0
        for k, dense in enumerate(self.dense):
            other = self.dense[1 - k]
            for (r, c), (metres, _) in dense.items():
                if metres <= 0.2:
                    continue
                if (r, c) not in other:
                    self.assertEqual(inst[r, c], k + 1)
                elif metres > other[(r, c)][0] + 0.3:
                    shared += 1
                    self.assertEqual(inst[r, c], k + 1)
        self.assertGreater(shared, 0)
        lane = inst > 0
        self.assertTrue(((cls >= 0) == lane).all())
        self.assertTrue((cls[lane] == np.array(classes)[inst[lane] - 1]).all())
        self.assertTrue((self.t["conf"].numpy() == lane).all())

    def test_offsets(self):
        # In a cell of one lane, the offset is the mean in-cell y (lateral) fraction along the
        # lane.
        off = self.t["offset"].numpy()
        checked = 0
        for k, dense in enumerate(self.dense):
            for (r, c), (metres, frac) in dense.items():
                if metres > 0.5 and (r, c) not in self.dense[1 - k]:
                    self.assertAlmostEqual(float(off[r, c]), frac / metres, delta=0.05)
                    checked += 1
        self.assertGreater(checked, 80)
        self.assertEqual(float(np.abs(off[~self.t["offset_mask"].numpy()]).max()), 0.0)

    def test_row_neighbours_point_at_the_lane(self):
        # A non-lane cell one row off a lane cell holds the lane's row coordinate minus its own.
        inst = self.t["instance"].numpy()
        off = self.t["offset"].numpy()
        om = self.t["offset_mask"].numpy()
        self.assertTrue((om[inst > 0]).all())
        checked = 0
        for r, c in zip(*np.nonzero(om & (inst == 0))):
            lanes = [rr for rr in (r - 1, r + 1) if 0 <= rr < inst.shape[0] and inst[rr, c] > 0]
            self.assertTrue(lanes, (r, c))
            rr = r - 1 if r - 1 in lanes else lanes[0]
            self.assertAlmostEqual(float(r + off[r, c]), float(rr + off[rr, c]), places=5)
            checked += 1
        self.assertGreater(checked, 50)
        # The straight lane (row 34): rows 33 and 35 point at y = 3.3 too, where no other lane
        # cell is nearer (the row above wins ties).
        for r, other in ((33, 32), (35, 34)):
            cols = np.nonzero(om[r] & (inst[r] == 0) & (inst[34] == 1)
                              & ((inst[other] == 0) | (other == 34)))[0]
            self.assertGreater(len(cols), 40)
            y = (r + off[r, cols]) * G.lane.cell + G.lane.y_min
            self.assertLess(float(np.abs(y - 3.3).max()), 1e-4)

    def test_per_column_decode(self):
        # The engine's decode (quadbev-core decode/lane.rs): per column, y = mean(row + offset).
        inst = self.t["instance"].numpy()
        off = self.t["offset"].numpy()
        for k, poly in enumerate(self.polylines):
            cols = sorted(set(np.nonzero(inst == k + 1)[1].tolist()))
            self.assertGreater(len(cols), 0)
            for c in cols:
                rows = np.nonzero(inst[:, c] == k + 1)[0]
                x = (c + 0.5) * G.lane.cell + G.lane.x_min
                y = np.mean(rows + off[rows, c]) * G.lane.cell + G.lane.y_min
                self.assertLess(polyline_distance(poly, np.array([x, y])), 0.75 * G.lane.cell,
                                (k, c))
        # The straight lane decodes to one point per column 7..56 (but where the diagonal
        # crossing takes the cell), each at y = 3.3.
        cols = np.nonzero(inst[34] == 1)[0]
        self.assertEqual(set(cols.tolist()) | set(np.nonzero(inst[34] == 2)[0].tolist()),
                         set(range(7, 57)))
        self.assertGreaterEqual(len(cols), 48)
        y = (34 + off[34, cols]) * G.lane.cell + G.lane.y_min
        self.assertLess(float(np.abs(y - 3.3).max()), 1e-4)

    def test_no_lanes(self):
        t = targets.lane_targets(TINY, [])
        self.assertEqual(float(t["conf"].sum()), 0.0)
        self.assertTrue((t["cls"] == -1).all())
        self.assertTrue((t["instance"] == 0).all())


class DenseTargetsTest(unittest.TestCase):
    def test_depth_bins(self):
        d = np.zeros((6, 64, 192), np.float32)
        d[0, 3, 4], d[0, 10, 11] = 7.1, 9.0          # patch (0, 0): min 7.1 -> bin 1
        d[0, 16:32, 0:16] = 55.0                       # patch (1, 0): too far
        d[1, 32:48, 80:96] = 50.0                      # patch (2, 5): at the end, excluded
        d[1, 32:48, 96:112] = 49.9                     # patch (2, 6): last bin 15
        d[1, 48:64, 0:16] = 1.5                        # patch (3, 0): too near
        d[1, 48:64, 16:32] = 20.0                      # patch (3, 1): nearest 1.5 -> too near
        d[1, 50, 20] = 1.5
        d[1, 48:64, 32:48] = 2.0                       # patch (3, 2): bin 0
        t = targets.depth_targets(TINY, d)
        self.assertEqual(tuple(t.shape), (6, 4, 12))
        self.assertEqual(t.dtype, torch.int64)
        self.assertEqual(int(t[0, 0, 0]), 1)
        self.assertEqual(int(t[0, 0, 1]), -1)          # sky only
        self.assertEqual(int(t[0, 1, 0]), -1)
        self.assertEqual(int(t[1, 2, 5]), -1)
        self.assertEqual(int(t[1, 2, 6]), 15)
        self.assertEqual(int(t[1, 3, 0]), -1)
        self.assertEqual(int(t[1, 3, 1]), -1)
        self.assertEqual(int(t[1, 3, 2]), 0)
        self.assertEqual(int((t >= 0).sum()), 3)

    def test_shape_errors(self):
        with self.assertRaisesRegex(ValueError, "map_gt"):
            targets.map_targets(TINY, np.zeros((6, 40, 41), np.uint8))
        with self.assertRaisesRegex(ValueError, "occ_gt"):
            targets.occ_targets(TINY, np.zeros((7, 40, 40), np.uint8))
        with self.assertRaisesRegex(ValueError, "depth"):
            targets.depth_targets(TINY, np.zeros((6, 64, 190), np.float32))
        m = targets.map_targets(TINY, np.ones((6, 40, 40), np.uint8))
        o = targets.occ_targets(TINY, np.full((8, 40, 40), 17, np.uint8))
        self.assertEqual((m.dtype, o.dtype), (torch.float32, torch.int64))
        self.assertEqual(int(o[0, 0, 0]), 17)

    def test_frame_and_collate(self):
        frame = {"frame": 0, "time": 0.0, "pose": {"x": 0, "y": 0, "yaw": 0}, "boxes": BOXES,
                 "lanes": [{"class": 0, "points": [[0, 0], [1, 0], [2, 0]]}]}
        args = (np.zeros((6, 40, 40), np.uint8), np.full((8, 40, 40), 17, np.uint8),
                np.zeros((6, 64, 192), np.float32))
        one = targets.frame_targets(TINY, frame, *args)
        keys = {"det_heatmap", "det_ind", "det_mask", "det_cls", "det_box", "det_gt_box",
                "lane_conf", "lane_offset", "lane_offset_mask", "lane_instance", "lane_cls", "map",
                "occ", "depth"}
        self.assertEqual(set(one), keys)
        batch = targets.collate([one, one])
        for key in keys:
            self.assertEqual(tuple(batch[key].shape), (2,) + tuple(one[key].shape), key)
        self.assertEqual(tuple(batch["det_box"].shape), (2, 128, 10))


def det_outputs(b, seed=0):
    gen = torch.Generator().manual_seed(seed)
    shapes = {"heatmap": 10, "reg": 2, "height": 1, "dim": 3, "rot": 2, "vel": 2}
    return {k: (0.1 * torch.randn(b, c, 32, 32, generator=gen)).requires_grad_()
            for k, c in shapes.items()}


def perfect_det_outputs(batch):
    """Outputs holding the target boxes at the object cells."""
    b = batch["det_ind"].shape[0]
    maps = torch.zeros(b, 10, 32 * 32)
    for i in range(b):
        m = batch["det_mask"][i]
        maps[i][:, batch["det_ind"][i][m]] = batch["det_box"][i][m].T
    maps = maps.reshape(b, 10, 32, 32)
    heat = torch.logit(batch["det_heatmap"].clamp(1e-4, 1 - 1e-4))
    return {"heatmap": heat, "reg": maps[:, 0:2], "height": maps[:, 2:3], "dim": maps[:, 3:6],
            "rot": maps[:, 6:8], "vel": maps[:, 8:10]}


def det_batch(frames):
    return {"det_" + k: v for k, v in targets.collate(
        [targets.det_targets(TINY, boxes) for boxes in frames]).items()}


class LossTest(unittest.TestCase):
    def test_gaussian_focal_hand_worked(self):
        logits = torch.tensor([[[[0.0, 0.0], [0.0, math.log(3.0)]]]])
        target = torch.tensor([[[[1.0, 0.5], [0.0, 0.0]]]])
        # p = 0.5, 0.5, 0.5, 0.75. Peak: -ln(0.5) (1 - 0.5)^2 = ln2 / 4.
        # target 0.5: -ln(0.5) 0.5^2 (1 - 0.5)^4 = ln2 / 64. target 0, p 0.5: ln2 / 4.
        # target 0, p 0.75: -ln(0.25) 0.75^2 = 2 ln2 * 9 / 16 = ln2 * 72 / 64.
        # Sum = ln2 (16 + 1 + 16 + 72) / 64 = ln2 * 105 / 64, one peak.
        got = losses.gaussian_focal_loss(logits, target)
        self.assertAlmostEqual(float(got), math.log(2) * 105 / 64, places=5)

    def test_focal_losses_prefer_right_logits(self):
        hm = targets.det_targets(TINY, BOXES)["heatmap"][None]
        good = torch.logit(hm.clamp(1e-4, 1 - 1e-4))
        zero = torch.zeros_like(hm)
        self.assertLess(float(losses.gaussian_focal_loss(good, hm)),
                        0.01 * float(losses.gaussian_focal_loss(zero, hm)))
        m = (torch.rand(2, 6, 40, 40, generator=torch.Generator().manual_seed(1)) > 0.7).float()
        # Hand-worked: logits 0 -> p_t = 0.5, BCE ln2; target 1: 0.25 * 0.5^2 ln2, target 0:
        # 0.75 * 0.5^2 ln2; the mean of the two is 0.125 ln2.
        self.assertAlmostEqual(float(losses.sigmoid_focal_loss(torch.zeros(2),
                                                               torch.tensor([1.0, 0.0]))),
                               0.125 * math.log(2), places=6)
        self.assertLess(float(losses.sigmoid_focal_loss((2 * m - 1) * 8, m)),
                        0.01 * float(losses.sigmoid_focal_loss(torch.zeros_like(m), m)))
        total, per_layer = losses.map_loss((2 * m - 1) * 8, m)
        self.assertEqual(tuple(per_layer.shape), (6,))
        self.assertAlmostEqual(float(total), float(losses.sigmoid_focal_loss((2 * m - 1) * 8, m)),
                               places=6)
        bad = torch.zeros_like(m)
        bad[:, 2] = (1 - 2 * m[:, 2]) * 8           # layer 2 wrong, the rest uncertain
        _, per_layer = losses.map_loss(bad, m)
        self.assertEqual(int(per_layer.argmax()), 2)

    def test_det_perfect_and_far(self):
        frames = [BOXES, [box(5, (0.5, -7.0, 0.3), (0.5, 2.0, 1.0), -1.0),
                          box(9, (30.2, 30.2, 0.0), (0.4, 0.4, 0.8), 0.3)]]
        batch = det_batch(frames)
        out = perfect_det_outputs(batch)
        got = losses.det_losses(out, batch, cfg=TINY)
        self.assertEqual(float(got["reg"]), 0.0)
        self.assertLess(float(got["iou"]), 1e-4)
        self.assertTrue(torch.isfinite(got["heatmap"]))
        far = dict(out, reg=out["reg"] + 10.0)        # 32 m off
        got = losses.det_losses(far, batch, cfg=TINY)
        self.assertGreater(float(got["iou"]), 0.999)
        # L1 of +10 on the two reg channels, weight 1, per object.
        self.assertAlmostEqual(float(got["reg"]), 20.0, places=3)
        # A wrong velocity only costs code weight 0.2.
        slow = dict(out, vel=out["vel"] + 1.0)
        self.assertAlmostEqual(float(losses.det_losses(slow, batch, cfg=TINY)["reg"]), 0.4,
                               places=5)

    def test_det_iou_partial(self):
        # A box shifted by half its length along its own axis: IoU = 0.5 / 1.5 = 1/3.
        b = box(0, (0.5, 0.5, 0.0), (4.0, 2.0, 1.5), math.pi / 2)
        batch = det_batch([[b]])
        out = perfect_det_outputs(batch)
        row, col = divmod(int(batch["det_ind"][0, 0]), G.det.nx)
        out["reg"] = out["reg"].clone()
        out["reg"][0, 1, row, col] += 2.0 / G.det.cell           # +2 m along y
        self.assertAlmostEqual(float(losses.det_losses(out, batch, cfg=TINY)["iou"]), 2 / 3,
                               places=4)

    def test_push_pull(self):
        inst = torch.zeros(1, 8, 8, dtype=torch.int64)
        inst[0, 1, 1:7] = 1
        inst[0, 5, 1:7] = 2
        emb = torch.zeros(1, 2, 8, 8)
        emb[0, 0][inst[0] == 2] = 10.0
        self.assertEqual(float(losses.embedding_loss(emb, inst)), 0.0)
        shared = torch.zeros(1, 2, 8, 8, requires_grad=True)
        loss = losses.embedding_loss(shared, inst)
        self.assertAlmostEqual(loss.item(), 36.0, places=4)   # relu(6 - 0)^2, one pair
        loss.backward()
        all_grads_finite(self, [shared])
        spread = emb.clone()
        spread[0, 1, 1, 1:7] = torch.tensor([-2.0, 2.0, -2.0, 2.0, -2.0, 2.0])
        # Lane 1: every cell 2 from its mean: (2 - 0.5)^2 = 2.25; lane 2: 0 -> mean 1.125.
        self.assertAlmostEqual(float(losses.embedding_loss(spread, inst)), 1.125, places=4)
        # Batch mean: a second image without lanes counts 0.
        two = losses.embedding_loss(torch.cat([spread, emb * 0]),
                                    torch.cat([inst, torch.zeros_like(inst)]))
        self.assertAlmostEqual(float(two), 1.125 / 2, places=4)

    def test_lane_losses(self):
        lanes = [{"class": 1, "points": [[x, 3.3] for x in range(-40, 41)]},
                 {"class": 2, "points": [[-10.0, y] for y in range(-30, 31)]}]
        t = {"lane_" + k: v for k, v in
             targets.collate([targets.lane_targets(TINY, lanes)]).items()}
        inst = t["lane_instance"]
        good = {"confidence": (t["lane_conf"][:, None] * 2 - 1) * 10,
                "offset": t["lane_offset"][:, None].clone(),
                "embedding": torch.stack([inst.float() * 10, torch.zeros_like(inst.float())], 1),
                "class": F.one_hot(t["lane_cls"].clamp(min=0), 4).permute(0, 3, 1, 2) * 20.0}
        got = losses.lane_losses(good, t)
        self.assertLess(float(got["conf"]), 1e-3)
        self.assertEqual(float(got["offset"]), 0.0)
        self.assertEqual(float(got["embed"]), 0.0)
        self.assertLess(float(got["class"]), 1e-6)
        bad = dict(good, offset=good["offset"] + 0.5,
                   confidence=torch.zeros_like(good["confidence"]))
        got = losses.lane_losses(bad, t)
        self.assertAlmostEqual(float(got["offset"]), 0.25, places=5)
        self.assertAlmostEqual(float(got["conf"]), math.log(2), places=5)

    def test_occ(self):
        gen = torch.Generator().manual_seed(2)
        logits = torch.randn(2, 8, 18, 5, 6, generator=gen)
        target = torch.randint(0, 18, (2, 8, 5, 6), generator=gen)
        counts = np.bincount(target.flatten().numpy(), minlength=18)
        w = losses.occ_class_weights(counts)
        ref = F.cross_entropy(logits.permute(0, 2, 1, 3, 4), target, weight=w)
        self.assertAlmostEqual(float(losses.occ_loss(logits, target, w)), float(ref), places=5)
        ref = F.cross_entropy(logits.permute(0, 2, 1, 3, 4), target)
        self.assertAlmostEqual(float(losses.occ_loss(logits, target)), float(ref), places=5)
        # ENet weights: frequencies 1/4, 1/4, 1/2.
        np.testing.assert_allclose(losses.occ_class_weights(torch.tensor([1, 1, 2])).numpy(),
                                   [1 / math.log(1.27), 1 / math.log(1.27), 1 / math.log(1.52)],
                                   rtol=1e-6)
        with self.assertRaises(ValueError):
            losses.occ_loss(logits, target[:, :7])

    def test_depth(self):
        target = torch.tensor([[[3, -1], [0, 15]]])
        right = torch.full((1, 16, 2, 2), 0.1 / 15)
        right.scatter_(1, target.clamp(min=0)[:, None], 0.9)
        wrong = torch.full((1, 16, 2, 2), 0.1 / 15)
        wrong.scatter_(1, ((target.clamp(min=0) + 5) % 16)[:, None], 0.9)
        self.assertLess(float(losses.depth_loss(right, target)),
                        0.2 * float(losses.depth_loss(wrong, target)))
        # Hand-worked, D = 2: one valid pixel with p = (0.8, 0.2) for bin 0:
        # -(ln 0.8 + ln(1 - 0.2)) / 2 = -ln 0.8; the invalid pixel is not counted.
        probs = torch.tensor([[[[0.8, 0.3]], [[0.2, 0.7]]]])
        self.assertAlmostEqual(float(losses.depth_loss(probs, torch.tensor([[[0, -1]]]))),
                               -math.log(0.8), places=6)
        # The invalid pixel is ignored.
        other = right.clone()
        other[0, :, 0, 1] = 0.5
        self.assertAlmostEqual(float(losses.depth_loss(other, target)),
                               float(losses.depth_loss(right, target)), places=6)

    def test_empty_finite_with_gradients(self):
        batch = det_batch([[], []])
        out = det_outputs(2)
        got = losses.det_losses(out, batch, cfg=TINY)
        self.assertEqual(got["reg"].item(), 0.0)
        self.assertEqual(got["iou"].item(), 0.0)
        sum(got.values()).backward()
        all_grads_finite(self, out.values())

        lanes = {"lane_" + k: v for k, v in
                 targets.collate([targets.lane_targets(TINY, [])] * 2).items()}
        gen = torch.Generator().manual_seed(3)
        lane_out = {k: torch.randn(2, c, 64, 64, generator=gen).requires_grad_()
                    for k, c in (("confidence", 1), ("offset", 1), ("embedding", 2), ("class", 4))}
        got = losses.lane_losses(lane_out, lanes)
        for v in got.values():
            self.assertTrue(torch.isfinite(v))
        self.assertEqual(got["embed"].item(), 0.0)
        sum(got.values()).backward()
        all_grads_finite(self, lane_out.values())

        probs = torch.softmax(torch.randn(12, 16, 4, 12, generator=gen), 1).requires_grad_()
        loss = losses.depth_loss(probs, torch.full((12, 4, 12), -1, dtype=torch.int64))
        self.assertEqual(loss.item(), 0.0)
        loss.backward()
        all_grads_finite(self, [probs])

        m = torch.randn(2, 6, 40, 40, generator=gen, requires_grad=True)
        o = torch.randn(2, 8, 18, 40, 40, generator=gen, requires_grad=True)
        total = (losses.map_loss(m, torch.zeros(2, 6, 40, 40))[0]
                 + losses.occ_loss(o, torch.full((2, 8, 40, 40), 17, dtype=torch.int64),
                                   losses.occ_class_weights(np.ones(18))))
        self.assertTrue(torch.isfinite(total))
        total.backward()
        all_grads_finite(self, [m, o])

    def test_det_gradients_with_objects(self):
        batch = det_batch([BOXES])
        out = det_outputs(1)
        # Start near the truth so the IoU term has overlap and a gradient.
        perfect = perfect_det_outputs(batch)
        out = {k: (perfect[k] + 0.05 * v.detach()).requires_grad_() for k, v in out.items()}
        got = losses.det_losses(out, batch, cfg=TINY)
        sum(got.values()).backward()
        all_grads_finite(self, out.values())
        self.assertGreater(float(out["dim"].grad.abs().sum()), 0.0)


if __name__ == "__main__":
    unittest.main()
