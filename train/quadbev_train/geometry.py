"""Ego-motion geometry shared with the Rust side (`quadbev-host/src/bev/warp.rs`).

Poses are `{"x", "y", "yaw"}` of the ego in the world (metres, radians). A BEV grid is the
config's GridSpec dict; cell (ix, iy) has centre (x_min + (ix + 0.5) cell, y_min + (iy + 0.5) cell).
"""
import numpy as np

from .net import grid_n


def _pose(pose):
    """`(sin yaw, cos yaw, x, y)` of a pose, its values rounded to f32 first as the Rust
    `EgoPose` holds them."""
    yaw, x, y = (np.float64(np.float32(pose[k])) for k in ("yaw", "x", "y"))
    return np.sin(yaw), np.cos(yaw), x, y


def ego_to_world(pose, x, y):
    s, c, px, py = _pose(pose)
    return c * x - s * y + px, s * x + c * y + py


def world_to_ego(pose, x, y):
    s, c, px, py = _pose(pose)
    dx, dy = x - px, y - py
    return c * dx + s * dy, -s * dx + c * dy


def motion_sample_grid(grid, prev, curr):
    """`[ny][nx][2]` float32: where each current cell centre lies in the previous frame's BEV,
    normalised for `grid_sample(align_corners=True)` (the Rust `motion_sample_grid`)."""
    nx, ny = grid_n(grid)
    cell = np.float64(np.float32(grid["cell"]))
    x0, y0 = np.float64(np.float32(grid["x_min"])), np.float64(np.float32(grid["y_min"]))
    ix, iy = np.meshgrid(np.arange(nx, dtype=np.float64), np.arange(ny, dtype=np.float64), indexing="xy")
    cx, cy = x0 + (ix + 0.5) * cell, y0 + (iy + 0.5) * cell
    px, py = world_to_ego(prev, *ego_to_world(curr, cx, cy))

    def norm(p, lo, n):
        idx = (p - lo) / cell - 0.5
        if n > 1:
            return 2.0 * idx / (n - 1) - 1.0
        return np.where(np.abs(idx) < 1e-9, 0.0, np.sign(idx) * 4.0)

    return np.stack([norm(px, x0, nx), norm(py, y0, ny)], -1).astype(np.float32)
