"""Tests of the image augmentation (`image_aug.py`): jittered transforms stay inside what the
stored images hold, the resampling follows the rig transform's definition (`u * resize -
crop_x`), and the BEV pool with per-scene tables is the per-scene pool."""

import os
import sys
import unittest

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from quadbev_train import image_aug  # noqa: E402
from quadbev_train.net import QuadBEV, depth_count, grid_n  # noqa: E402
from test_targets_losses import TINY  # noqa: E402

torch.set_num_threads(1)
# The dataset transform of the `small` preset's nuScenes-like rig (bottom-aligned crop).
BASE = {"sensor_w": 1600, "sensor_h": 900, "resize": 0.22, "crop_x": 0, "crop_y": 70,
        "out_w": 352, "out_h": 128}


def to_sensor(t, u, v):
    """Network-input pixel coordinates -> sensor pixel coordinates (rig.rs `input_to_sensor`)."""
    return (u + t["crop_x"]) / t["resize"], (v + t["crop_y"]) / t["resize"]


def to_input(t, u, v):
    """Sensor pixel coordinates -> network-input pixel coordinates (`sensor_to_input`)."""
    return u * t["resize"] - t["crop_x"], v * t["resize"] - t["crop_y"]


class JitterTest(unittest.TestCase):
    def test_jittered_transforms_zoom_in_crop_bottom_aligned_and_stay_inside(self):
        rng = np.random.default_rng(3)
        seen_x = set()
        for _ in range(200):
            t = image_aug.jittered_transform(BASE, rng, 0.15)
            rw, rh = image_aug.resized(t, t["resize"])
            self.assertTrue(BASE["resize"] <= t["resize"] <= BASE["resize"] * 1.15 + 1e-6)
            self.assertEqual(t["crop_y"], min(rh, int(900 * t["resize"])) - t["out_h"])
            self.assertTrue(0 <= t["crop_x"] <= rw - t["out_w"])
            self.assertTrue(0 <= t["crop_y"] <= rh - t["out_h"])
            self.assertTrue(image_aug.window_inside(BASE, t), t)
            for k in ("sensor_w", "sensor_h", "out_w", "out_h"):
                self.assertEqual(t[k], BASE[k])
            seen_x.add(t["crop_x"])
        self.assertGreater(len(seen_x), 10, "the crop does not move")

    def test_a_window_outside_the_stored_image_is_recognised(self):
        wide = dict(BASE, resize=0.2, crop_y=50)  # zoomed out: more sensor than is stored
        self.assertFalse(image_aug.window_inside(BASE, dict(BASE, crop_y=69)))
        self.assertFalse(image_aug.window_inside(BASE, wide))
        self.assertTrue(image_aug.window_inside(BASE, BASE))


class WarpTest(unittest.TestCase):
    def test_each_variant_pixel_shows_the_base_pixel_of_the_same_sensor_point(self):
        # An image whose two channels hold each pixel centre's own base-input coordinates:
        # bilinear resampling of a linear ramp is exact, so every variant pixel must hold the
        # base coordinates of the sensor point under the variant pixel's centre.
        H, W = BASE["out_h"], BASE["out_w"]
        vv, uu = np.meshgrid(np.arange(H) + 0.5, np.arange(W) + 0.5, indexing="ij")
        ramp = torch.tensor(np.stack([uu, vv])[None], dtype=torch.float32)
        rng = np.random.default_rng(1)
        for _ in range(5):
            t = image_aug.jittered_transform(BASE, rng, 0.15)
            out = image_aug.warp(ramp, image_aug.input_affine(BASE, t), "bilinear")[0].numpy()
            su, sv = to_sensor(t, uu, vv)
            bu, bv = to_input(BASE, su, sv)
            inner = (bu >= 0.5) & (bu <= W - 0.5) & (bv >= 0.5) & (bv <= H - 0.5)
            self.assertGreater(inner.mean(), 0.95)
            np.testing.assert_allclose(out[0][inner], bu[inner], atol=2e-3)
            np.testing.assert_allclose(out[1][inner], bv[inner], atol=2e-3)

    def test_the_base_transform_is_the_identity_and_depth_is_sampled_nearest(self):
        theta = image_aug.input_affine(BASE, BASE)
        np.testing.assert_allclose(theta.numpy(), [[1, 0, 0], [0, 1, 0]], atol=1e-7)
        rng = np.random.default_rng(5)
        depth = rng.uniform(1, 60, (2, BASE["out_h"], BASE["out_w"])).astype(np.float32)
        depth[:, :10] = 0.0  # sky
        v = image_aug.Variants(BASE, [BASE, image_aug.jittered_transform(BASE, rng, 0.15)],
                               [None, None])
        x = torch.zeros(1)
        self.assertIs(v.images(x, 0), x)
        warped = v.depth(depth, 1)
        self.assertEqual(warped.shape, depth.shape)
        # Nearest sampling: every value is one of the source's (no blend of depths).
        self.assertTrue(np.isin(warped, depth).all())


class PoolTablesTest(unittest.TestCase):
    def test_per_scene_tables_pool_each_scene_with_its_own(self):
        torch.manual_seed(0)
        cfg = TINY
        N, D = cfg["cameras"], depth_count(cfg["depth"])
        h, w = cfg["image_h"] // 16, cfg["image_w"] // 16
        nx, ny = grid_n(cfg["bev"])
        C = cfg["context_channels"]
        gen = torch.Generator().manual_seed(2)

        def random_tables(P):
            return (torch.randint(0, N * D * h * w, (P,), generator=gen),
                    torch.randint(0, N * h * w, (P,), generator=gen),
                    torch.randint(0, nx * ny, (P,), generator=gen))

        tables = [random_tables(300), random_tables(170), random_tables(420)]
        B = len(tables)
        depth = torch.rand(B * N, D, h, w, generator=gen)
        feat = torch.randn(B * N, C, h, w, generator=gen)
        m = QuadBEV(cfg, num_points=1)
        got = m.bev_pool(depth, feat, tables)
        for k, t in enumerate(tables):
            one = QuadBEV(cfg, num_points=t[0].shape[0])
            one.ranks_depth.copy_(t[0])
            one.ranks_feat.copy_(t[1])
            one.ranks_bev.copy_(t[2])
            want = one.bev_pool(depth[k * N:(k + 1) * N], feat[k * N:(k + 1) * N])
            torch.testing.assert_close(got[k:k + 1], want, rtol=0, atol=1e-5)
        with self.assertRaises(ValueError):
            m.bev_pool(depth, feat, tables[:2])


if __name__ == "__main__":
    unittest.main()
