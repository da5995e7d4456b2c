"""Tests of the BEV flip augmentation: `targets.flip_frame` mirrors the ground truth so that
its targets are the mirrored targets, and `QuadBEV.heads(..., flips=...)` mirrors the fused
BEV (current and warped history) on the same axes (columns = x, rows = y)."""

import math
import os
import sys
import unittest

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from quadbev_train import targets  # noqa: E402
from quadbev_train.net import QuadBEV, grid_n  # noqa: E402
from test_targets_losses import IN_GRID, TINY  # noqa: E402

torch.set_num_threads(1)
G = targets.grids(TINY)
FLIPS = [(True, False), (False, True), (True, True)]


def axes(flip_x, flip_y, row_axis):
    return tuple(a for a, f in ((row_axis, flip_y), (row_axis + 1, flip_x)) if f)


def frame():
    straight = [[-39.5 + i, 3.3] for i in range(80)]
    curve = [[-30.0 + 0.7 * i, -20.0 + 0.004 * i * i] for i in range(80)]
    return {"boxes": IN_GRID, "lanes": [{"class": 1, "points": straight},
                                        {"class": 2, "points": curve}]}


class FlipTargetsTest(unittest.TestCase):
    def test_the_tiny_grids_are_centred_and_others_refused(self):
        targets.check_flippable(TINY)
        off = dict(TINY, bev=dict(TINY["bev"], x_min=-40.0))
        with self.assertRaises(ValueError):
            targets.check_flippable(off)

    def test_no_flip_is_the_identity(self):
        f, m, o = frame(), np.zeros((6, 40, 40), np.uint8), np.zeros((8, 40, 40), np.uint8)
        self.assertIs(targets.flip_frame(f, m, o, False, False)[0], f)

    def test_detection_targets_are_mirrored(self):
        base = targets.det_targets(TINY, frame()["boxes"])
        for fx, fy in FLIPS:
            fr, _, _ = targets.flip_frame(frame(), np.zeros((6, 40, 40)), np.zeros((8, 40, 40)), fx, fy)
            t = targets.det_targets(TINY, fr["boxes"])
            want = np.flip(base["heatmap"].numpy(), axes(fx, fy, 1))
            np.testing.assert_array_equal(t["heatmap"].numpy(), want)
            n = int(base["mask"].sum())
            self.assertEqual(int(t["mask"].sum()), n)
            for k in range(n):
                row, col = divmod(int(base["ind"][k]), G.det.nx)
                r2, c2 = divmod(int(t["ind"][k]), G.det.nx)
                self.assertEqual((r2, c2), (G.det.ny - 1 - row if fy else row,
                                            G.det.nx - 1 - col if fx else col))
                b, b2 = base["box"][k].numpy(), t["box"][k].numpy()
                # Decoded centres are the mirrored ones; heading and velocity mirrored.
                x = (col + b[0]) * G.det.cell + G.det.x_min
                y = (row + b[1]) * G.det.cell + G.det.y_min
                x2 = (c2 + b2[0]) * G.det.cell + G.det.x_min
                y2 = (r2 + b2[1]) * G.det.cell + G.det.y_min
                self.assertAlmostEqual(x2, -x if fx else x, places=4)
                self.assertAlmostEqual(y2, -y if fy else y, places=4)
                yaw, yaw2 = math.atan2(b[6], b[7]), math.atan2(b2[6], b2[7])
                d = (-yaw if fy else yaw)
                d = math.pi - d if fx else d
                self.assertAlmostEqual(math.cos(yaw2 - d), 1.0, places=5)
                self.assertAlmostEqual(float(b2[8]), float(-b[8] if fx else b[8]), places=5)
                self.assertAlmostEqual(float(b2[9]), float(-b[9] if fy else b[9]), places=5)

    def test_lane_targets_are_mirrored(self):
        base = targets.lane_targets(TINY, frame()["lanes"])
        for fx, fy in FLIPS:
            fr, _, _ = targets.flip_frame(frame(), np.zeros((6, 40, 40)), np.zeros((8, 40, 40)), fx, fy)
            t = targets.lane_targets(TINY, fr["lanes"])
            ax = axes(fx, fy, 0)
            conf = np.flip(base["conf"].numpy(), ax)
            # Samples exactly on a cell edge may bin the other way: at most a few cells differ.
            differ = int((t["conf"].numpy() != conf).sum())
            self.assertLessEqual(differ, 4, (fx, fy))
            both = (t["conf"].numpy() == 1) & (conf == 1)
            off = np.flip(base["offset"].numpy(), ax)
            want = 1.0 - off if fy else off
            # The lateral (row) offset mirrors to 1 - offset under y flips.
            close = np.abs(t["offset"].numpy()[both] - want[both]) < 1e-3
            self.assertGreater(close.mean(), 0.95, (fx, fy))

    def test_dense_targets_are_mirrored(self):
        my, mx = G.map.ny, G.map.nx
        oy, ox = G.occ.ny, G.occ.nx
        m = np.zeros((6, my, mx), np.uint8)
        m[2, 3, 5] = 1
        o = np.full((8, oy, ox), 17, np.uint8)
        o[1, 4, 6] = 3
        for fx, fy in FLIPS:
            _, m2, o2 = targets.flip_frame(frame(), m, o, fx, fy)
            self.assertEqual(m2[2, my - 1 - 3 if fy else 3, mx - 1 - 5 if fx else 5], 1)
            self.assertEqual(int(m2.sum()), 1)
            self.assertEqual(o2[1, oy - 1 - 4 if fy else 4, ox - 1 - 6 if fx else 6], 3)
            self.assertEqual(int((o2 != 17).sum()), 1)
        self.assertEqual(int(m.sum()), 1, "the input is not modified")


class FlipHeadsTest(unittest.TestCase):
    def test_heads_mirror_the_fused_bev(self):
        torch.manual_seed(0)
        model = QuadBEV(TINY).eval()
        nx, ny = grid_n(TINY["bev"])
        c = TINY["context_channels"]
        bev = torch.randn(2, c, ny, nx)
        # Identity warp grids (align_corners): the warped history is the history itself.
        xs = torch.linspace(-1, 1, nx)
        ys = torch.linspace(-1, 1, ny)
        ident = torch.stack(torch.meshgrid(xs, ys, indexing="xy"), -1).expand(2, ny, nx, 2)
        prev = [torch.randn(2, c, ny, nx) for _ in range(TINY["frames"] - 1)]
        hist = [v for p in prev for v in (p, ident)]
        flips = [(True, False), (False, True)]
        with torch.no_grad():
            got = model.heads(bev, hist, flips)

            def mirrored(t):
                return torch.stack([t[0].flip([2]), t[1].flip([1])])
            want = model.heads(mirrored(bev), [v for p in prev for v in (mirrored(p), ident)])
        torch.testing.assert_close(got[0], bev, rtol=0, atol=0)
        for g, w in zip(got[1:], want[1:]):
            torch.testing.assert_close(g, w, rtol=1e-5, atol=1e-5)
        plain = model.heads(bev, hist)
        self.assertFalse(torch.allclose(plain[1], got[1]), "the flip changes the outputs")


if __name__ == "__main__":
    unittest.main()
