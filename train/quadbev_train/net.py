"""QuadBEV float network in PyTorch, node for node as `quadbev-host/src/graph/build.rs`.

Parameter names equal the Rust graph's weight names (`backbone.stem.0.weight`, ...): every
Conv2d / ConvTranspose2d / Linear node of build.rs is a module registered at the dotted path of
its node name (intermediate containers are plain `nn.Module`s). Linear nodes are `nn.Linear`
(weight `[out][in]`, as in the Rust weight list) applied over the channel axis via permute.

With `batch_norm=True` (training) every convolution that the Rust graph builds with a folded
batch norm (`BiasInit::FoldedBn`: all but the 1x1 context, depth-logit and shared-BEV
projections and the heads' last layers) gets a `BatchNorm2d` after it, registered as
`{node}_bn`; `folded_state()` folds them the way `quadbev-host/src/weights.rs` documents
(w' = w g / sqrt(v + eps), b' = (b - m) g / sqrt(v + eps) + beta) into exactly the Rust names.

The forward takes a batch: images `[B * N][3][H][W]` (scene-major), history `[B][C][ny][nx]`
and warp grids `[B][ny][nx][2]`; the BEV pool offsets the tables per scene.

The BEV pool is written the way BEVDet / BEVPoolV2 users write it in plain PyTorch:
gather the depth (as a column) and the context rows at the rank tables, multiply, and
accumulate into a zero `[ny*nx][C]` buffer with `index_put_(accumulate=True)`.
Rank tables and the fixed resampling grids are registered buffers, loaded from the Rust
reference ONNX (`load_reference`).
"""

import copy
import json
import math

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F


def _square(half, cell, z_min, z_max):
    return dict(x_min=-half, x_max=half, y_min=-half, y_max=half, z_min=z_min, z_max=z_max, cell=cell)


# The presets of quadbev-host/src/graph/config.rs (NetConfig::tiny / NetConfig::paper).
PRESETS = {
    "tiny": dict(
        name="tiny", cameras=6, image_h=64, image_w=192, backbone_act="silu",
        stem=[8, 16, 16, 16], elan_hidden=[8, 16, 16, 24], elan_out=[16, 32, 48, 64],
        elan_depth=4, neck_channels=32, depth_mid=32, depth_aspp=8,
        depth=dict(min=2.0, max=50.0, step=3.0), context_channels=16,
        bev=_square(51.2, 3.2, -5.0, 3.0), frames=4, bev_channels=[32, 48, 64],
        bev_blocks=[1, 1, 1], bev_neck_channels=32,
        det=dict(encoder=32, head_conv=16, classes=10),
        map=dict(encoder=16, channels=16, classes=6, grid=_square(50.0, 2.5, -5.0, 3.0)),
        lane=dict(encoder=16, channels=16, upsample=2, classes=4),
        occ=dict(encoder=16, channels=16, z_bins=8, classes=18, grid=_square(40.0, 2.0, -1.0, 5.4)),
    ),
    "paper": dict(
        name="paper", cameras=6, image_h=256, image_w=704, backbone_act="silu",
        stem=[32, 64, 64, 128], elan_hidden=[64, 128, 256, 256], elan_out=[256, 512, 1024, 1024],
        elan_depth=4, neck_channels=256, depth_mid=256, depth_aspp=96,
        depth=dict(min=1.0, max=60.0, step=0.5), context_channels=80,
        bev=_square(51.2, 0.8, -5.0, 3.0), frames=4, bev_channels=[160, 320, 640],
        bev_blocks=[2, 2, 2], bev_neck_channels=256,
        det=dict(encoder=128, head_conv=64, classes=10),
        map=dict(encoder=128, channels=128, classes=6, grid=_square(50.0, 0.5, -5.0, 3.0)),
        lane=dict(encoder=128, channels=64, upsample=2, classes=4),
        occ=dict(encoder=128, channels=128, z_bins=16, classes=18, grid=_square(40.0, 0.4, -1.0, 5.4)),
    ),
}


def _merge(base, over):
    for k, v in over.items():
        if k not in base:
            raise KeyError(f"unknown config key `{k}`")
        if isinstance(base[k], dict) and isinstance(v, dict):
            _merge(base[k], v)
        else:
            base[k] = v


def load_config(spec):
    """`tiny` / `paper`, or a TOML / JSON file that overrides a preset (like NetConfig::from_file)."""
    if spec in PRESETS:
        return copy.deepcopy(PRESETS[spec])
    with open(spec, "rb") as f:
        if spec.endswith(".toml"):
            import tomllib
            over = tomllib.load(f)
        else:
            over = json.load(f)
    base_name = over.pop("preset", "tiny")
    cfg = copy.deepcopy(PRESETS[base_name])
    over.setdefault("name", base_name)
    _merge(cfg, over)
    return cfg


def grid_n(g):
    """(nx, ny) of a GridSpec (f32 arithmetic as in config.rs)."""
    f = np.float32
    nx = int(max(round(float((f(g["x_max"]) - f(g["x_min"])) / f(g["cell"]))), 0))
    ny = int(max(round(float((f(g["y_max"]) - f(g["y_min"])) / f(g["cell"]))), 0))
    return nx, ny


def depth_count(d):
    n = (float(np.float32(d["max"])) - float(np.float32(d["min"]))) / float(np.float32(d["step"]))
    return int(math.ceil(n - 1e-6)) if n > 0 else 0


def rust_input_names(cfg):
    names = ["images"]
    for k in range(1, cfg["frames"]):
        names += [f"prev_bev.{k}", f"warp_grid.{k}"]
    return names


OUTPUT_NAMES = [
    "bev_curr", "det.heatmap", "det.reg", "det.height", "det.dim", "det.rot", "det.vel",
    "map.logits", "lane.confidence", "lane.offset", "lane.embedding", "lane.class", "occ.logits",
]


class QuadBEV(nn.Module):
    def __init__(self, cfg, num_points=None, batch_norm=False):
        super().__init__()
        self.cfg = cfg
        self.batch_norm = batch_norm
        self.pool_mode = "index_put"  # or "scatter_add"
        self._mods = {}  # node name -> module (the same objects as the registered children)
        self.C = cfg["context_channels"]
        self.nx, self.ny = grid_n(cfg["bev"])
        self.D = depth_count(cfg["depth"])
        self.frames = cfg["frames"]
        a = cfg["backbone_act"]
        self.act_kind = {"silu": "silu", "leaky_relu": "leaky", "relu": "relu"}[a]
        self._build()
        P = num_points or 1
        # BEV pool tables (int64, BEVPoolV2's ranks; ranks_bev 1-D) and the fixed grids.
        self.register_buffer("ranks_depth", torch.zeros(P, dtype=torch.int64))
        self.register_buffer("ranks_feat", torch.zeros(P, dtype=torch.int64))
        self.register_buffer("ranks_bev", torch.zeros(P, dtype=torch.int64))
        mx, my = grid_n(cfg["map"]["grid"])
        ox, oy = grid_n(cfg["occ"]["grid"])
        self.register_buffer("map_grid", torch.zeros(1, my, mx, 2))
        self.register_buffer("occ_grid", torch.zeros(1, oy, ox, 2))

    # -- registration ------------------------------------------------------------------------
    def _reg(self, name, module):
        parts = name.split(".")
        parent = self
        for p in parts[:-1]:
            if p not in parent._modules:
                parent.add_module(p, nn.Module())
            parent = parent._modules[p]
        parent.add_module(parts[-1], module)
        self._mods[name] = module

    def _conv(self, name, cin, cout, k, stride=1, dilation=1, bn=True):
        pad = dilation * (k - 1) // 2
        self._reg(name, nn.Conv2d(cin, cout, k, stride=stride, padding=pad, dilation=dilation, bias=True))
        if bn:
            self._bn(name, cout)
        return cout

    def _bn(self, name, channels):
        if self.batch_norm:
            self._reg(f"{name}_bn", nn.BatchNorm2d(channels, eps=1e-5))

    def _elan(self, name, cin, hidden, out, depth):
        self._conv(f"{name}.cv1", cin, hidden, 1)
        self._conv(f"{name}.cv2", cin, hidden, 1)
        c = hidden
        ncat = 2
        for i in range(depth):
            self._conv(f"{name}.cv3.{i}", c, hidden, 3)
            if i % 2 == 1:
                ncat += 1
        self._conv(f"{name}.fuse", hidden * ncat, out, 1)
        return out

    def _mp(self, name, cin):
        half = cin // 2
        self._conv(f"{name}.cv1", cin, half, 1)
        self._conv(f"{name}.cv2", cin, half, 1)
        self._conv(f"{name}.cv3", half, half, 3, 2)
        return 2 * half

    def _basic(self, name, cin, out, stride):
        self._conv(f"{name}.conv1", cin, out, 3, stride)
        self._conv(f"{name}.conv2", out, out, 3, 1)
        if stride != 1 or cin != out:
            self._conv(f"{name}.downsample", cin, out, 3, stride)
        return out

    def _task(self, name, cin, ch):
        c = cin
        for i in range(3):
            c = self._conv(f"{name}.encoder.{i}", c, ch, 3)
        return c

    def _build(self):
        cfg = self.cfg
        c = 3
        for i, ch in enumerate(cfg["stem"]):
            c = self._conv(f"backbone.stem.{i}", c, ch, 3, [1, 2, 1, 2][i])
        c = self._elan("backbone.stage1", c, cfg["elan_hidden"][0], cfg["elan_out"][0], cfg["elan_depth"])
        widths = []
        for s in range(1, 4):
            c = self._mp(f"backbone.down{s + 1}", c)
            c = self._elan(f"backbone.stage{s + 1}", c, cfg["elan_hidden"][s], cfg["elan_out"][s], cfg["elan_depth"])
            widths.append(c)
        nc = cfg["neck_channels"]
        self._conv("neck.conv.0", widths[1] + widths[2], nc, 3)
        self._conv("neck.conv.1", nc, nc, 3)
        dm = cfg["depth_mid"]
        self._conv("depth.reduce_conv", nc, dm, 3)
        self._conv("depth.context_conv.0", dm, dm, 3)
        self._conv("depth.context_conv.1", dm, self.C, 1, bn=False)
        self._basic("depth.depth_conv.0", dm, dm, 1)
        self._basic("depth.depth_conv.1", dm, dm, 1)
        for i, dil in enumerate([1, 6, 12, 18]):
            self._conv(f"depth.aspp.b{i}", dm, cfg["depth_aspp"], 1 if dil == 1 else 3, 1, dil)
        self._conv("depth.aspp.fuse", 4 * cfg["depth_aspp"], dm, 1)
        self._conv("depth.depth_logits", dm, self.D, 1, bn=False)
        c = self.C * self.frames
        for s in range(3):
            for i in range(cfg["bev_blocks"][s]):
                c = self._basic(f"bev_encoder.layer{s + 1}.{i}", c, cfg["bev_channels"][s], 2 if i == 0 else 1)
        inner = 2 * cfg["bev_neck_channels"]
        self._conv("bev_neck.conv.0", cfg["bev_channels"][0] + cfg["bev_channels"][2], inner, 3)
        self._conv("bev_neck.conv.1", inner, inner, 3)
        self._conv("bev_neck.up2_conv.0", inner, cfg["bev_neck_channels"], 3)
        self._conv("bev_neck.up2_conv.1", cfg["bev_neck_channels"], cfg["bev_neck_channels"], 1, bn=False)
        sh = cfg["bev_neck_channels"]
        det = cfg["det"]
        e = self._task("det", sh, det["encoder"])
        for head, out in self._det_heads():
            self._conv(f"det.{head}.0", e, det["head_conv"], 3)
            self._conv(f"det.{head}.1", det["head_conv"], out, 3, bn=False)
        mp = cfg["map"]
        e = self._task("map", sh, mp["encoder"])
        self._conv("map.classifier.0", e, mp["channels"], 3)
        self._conv("map.classifier.1", mp["channels"], mp["channels"], 3)
        self._conv("map.classifier.2", mp["channels"], mp["classes"], 1, bn=False)
        ln = cfg["lane"]
        e = self._task("lane", sh, ln["encoder"])
        s = ln["upsample"]
        if s > 1:
            self._reg("lane.deconv", nn.ConvTranspose2d(e, ln["channels"], 2 * s, stride=s, padding=s // 2, bias=True))
            self._bn("lane.deconv", ln["channels"])
        else:
            self._conv("lane.deconv", e, ln["channels"], 3)
        self._conv("lane.conv", ln["channels"], ln["channels"], 3)
        for head, out in self._lane_heads():
            self._conv(f"lane.{head}", ln["channels"], out, 1, bn=False)
        oc = cfg["occ"]
        e = self._task("occ", sh, oc["encoder"])
        self._conv("occ.final_conv", e, oc["channels"], 3)
        self._reg("occ.predicter.0", nn.Linear(oc["channels"], 2 * oc["channels"]))
        self._reg("occ.predicter.2", nn.Linear(2 * oc["channels"], oc["z_bins"] * oc["classes"]))

    def _det_heads(self):
        return [("heatmap", self.cfg["det"]["classes"]), ("reg", 2), ("height", 1), ("dim", 3), ("rot", 2), ("vel", 2)]

    def _lane_heads(self):
        return [("confidence", 1), ("offset", 1), ("embedding", 2), ("class", self.cfg["lane"]["classes"])]

    # -- forward pieces ----------------------------------------------------------------------
    def _act(self, x, kind):
        if kind == "silu":
            return F.silu(x)
        if kind == "leaky":
            return F.leaky_relu(x, 0.1)
        return F.relu(x)

    def cv(self, name, x):
        y = self._mods[name](x)
        bn = self._mods.get(f"{name}_bn")
        return y if bn is None else bn(y)

    def cva(self, name, x, kind="relu"):
        return self._act(self.cv(name, x), kind)

    def elan(self, name, x):
        a = self.act_kind
        b1 = self.cva(f"{name}.cv1", x, a)
        b2 = self.cva(f"{name}.cv2", x, a)
        cat = [b1, b2]
        y = b2
        for i in range(self.cfg["elan_depth"]):
            y = self.cva(f"{name}.cv3.{i}", y, a)
            if i % 2 == 1:
                cat.append(y)
        return self.cva(f"{name}.fuse", torch.cat(cat, 1), a)

    def mp(self, name, x):
        a = self.act_kind
        p = F.max_pool2d(x, 2, 2)
        a1 = self.cva(f"{name}.cv1", p, a)
        b2 = self.cva(f"{name}.cv3", self.cva(f"{name}.cv2", x, a), a)
        return torch.cat([a1, b2], 1)

    def basic(self, name, x):
        c1 = self.cva(f"{name}.conv1", x)
        c2 = self.cv(f"{name}.conv2", c1)
        ds = f"{name}.downsample"
        idn = self.cv(ds, x) if ds in self._mods else x
        return F.relu(c2 + idn)

    def task(self, name, x):
        for i in range(3):
            x = self.cva(f"{name}.encoder.{i}", x)
        return x

    @staticmethod
    def up(x, scale):
        h, w = x.shape[2], x.shape[3]
        return F.interpolate(x, size=(int(h) * scale, int(w) * scale), mode="bilinear", align_corners=True)

    def bev_pool(self, depth, feat, tables=None):
        """depth `[B*N][D][h][w]`, context `[B*N][C][h][w]` -> BEV `[B][C][ny][nx]`. One scene
        (B = 1) indexes the tables as they are, which is the ONNX export's graph; B > 1 offsets
        them per scene. `tables` (training only: image augmentation, `image_aug.Variants`):
        one `(ranks_depth, ranks_feat, ranks_bev)` per scene instead of the model's."""
        C = feat.shape[1]
        B = feat.shape[0] // self.cfg["cameras"]
        rd, rf, rb = self.ranks_depth, self.ranks_feat, self.ranks_bev
        per_d = depth[0].numel() * self.cfg["cameras"]
        per_f = feat.shape[2] * feat.shape[3] * self.cfg["cameras"]
        if tables is not None:
            if len(tables) != B:
                raise ValueError(f"{len(tables)} pool tables for {B} scenes")
            rd = torch.cat([t[0] + k * per_d for k, t in enumerate(tables)])
            rf = torch.cat([t[1] + k * per_f for k, t in enumerate(tables)])
            rb = torch.cat([t[2] + k * (self.ny * self.nx) for k, t in enumerate(tables)])
        elif B > 1:
            k = torch.arange(B, device=rd.device).unsqueeze(1)
            rd = (rd.unsqueeze(0) + k * per_d).reshape(-1)
            rf = (rf.unsqueeze(0) + k * per_f).reshape(-1)
            rb = (rb.unsqueeze(0) + k * (self.ny * self.nx)).reshape(-1)
        d = depth.reshape(-1)[rd].unsqueeze(1)                     # [P, 1]
        f = feat.permute(0, 2, 3, 1).reshape(-1, C)[rf]            # [P, C]
        prod = f * d
        out = torch.zeros(B * self.ny * self.nx, C, dtype=feat.dtype, device=feat.device)
        if self.pool_mode == "index_put":
            out = out.index_put_((rb,), prod, accumulate=True)
        else:  # scatter_add over rows (ScatterElements reduction=add)
            out = out.scatter_add(0, rb.unsqueeze(1).expand(-1, C), prod)
        return out.reshape(B, self.ny, self.nx, C).permute(0, 3, 1, 2)

    def linear_over_channels(self, name, x):
        return self._mods[name](x.permute(0, 2, 3, 1)).permute(0, 3, 1, 2)

    def forward(self, images, *history):
        """The ONNX interface: images, then (prev_bev.k, warp_grid.k) for k = 1..frames-1.
        Returns every output in `OUTPUT_NAMES` order."""
        bev, _ = self.extract(images)
        return self.heads(bev, history)

    def extract(self, images, tables=None):
        """Images `[B*N][3][H][W]` -> (BEV `[B][C][ny][nx]`, depth probabilities
        `[B*N][D][h][w]`); `tables`: per-scene pool tables (`bev_pool`)."""
        a = self.act_kind
        x = images
        for i in range(4):
            x = self.cva(f"backbone.stem.{i}", x, a)
        x = self.elan("backbone.stage1", x)
        feats = []
        for s in range(1, 4):
            x = self.mp(f"backbone.down{s + 1}", x)
            x = self.elan(f"backbone.stage{s + 1}", x)
            feats.append(x)
        c4, c5 = feats[1], feats[2]
        y = torch.cat([c4, self.up(c5, 2)], 1)
        y = self.cva("neck.conv.0", y)
        feat = self.cva("neck.conv.1", y)

        r = self.cva("depth.reduce_conv", feat)
        ctx = self.cv("depth.context_conv.1", self.cva("depth.context_conv.0", r))
        d = self.basic("depth.depth_conv.0", r)
        d = self.basic("depth.depth_conv.1", d)
        br = [self.cva(f"depth.aspp.b{i}", d) for i in range(4)]
        d = self.cva("depth.aspp.fuse", torch.cat(br, 1))
        depth = torch.softmax(self.cv("depth.depth_logits", d), dim=1)
        return self.bev_pool(depth, ctx, tables), depth

    def heads(self, bev, history, flips=None):
        """The current BEV and the history pairs -> `bev_curr` and the head outputs.

        `flips` (training only: BEV data augmentation), one `(flip_x, flip_y)` per sample:
        the fused BEV (current and warped history) mirrored along its columns (x) / rows (y)
        before the BEV encoder, as if the world were; `targets.flip_frame` mirrors the ground
        truth to match. `bev_curr` stays unflipped."""
        cfg = self.cfg
        cat = [bev]
        for k in range(self.frames - 1):
            prev, grid = history[2 * k], history[2 * k + 1]
            cat.append(F.grid_sample(prev, grid, mode="bilinear", padding_mode="zeros", align_corners=True))
        x = torch.cat(cat, 1) if len(cat) > 1 else bev
        if flips is not None and any(fx or fy for fx, fy in flips):
            x = torch.stack([
                xi.flip([d for d, f in ((1, fy), (2, fx)) if f]) if (fx or fy) else xi
                for xi, (fx, fy) in zip(x, flips)])

        outs = []
        for s in range(3):
            for i in range(cfg["bev_blocks"][s]):
                x = self.basic(f"bev_encoder.layer{s + 1}.{i}", x)
            outs.append(x)
        y = torch.cat([outs[0], self.up(outs[2], 4)], 1)
        y = self.cva("bev_neck.conv.0", y)
        y = self.cva("bev_neck.conv.1", y)
        y = self.up(y, 2)
        y = self.cva("bev_neck.up2_conv.0", y)
        shared = self.cv("bev_neck.up2_conv.1", y)

        results = [bev]
        e = self.task("det", shared)
        for head, _ in self._det_heads():
            results.append(self.cv(f"det.{head}.1", self.cva(f"det.{head}.0", e)))

        e = self.task("map", shared)
        r = F.grid_sample(e, self.map_grid.expand(e.shape[0], -1, -1, -1), mode="bilinear", padding_mode="zeros",
                          align_corners=True)
        y = self.cva("map.classifier.1", self.cva("map.classifier.0", r))
        results.append(self.cv("map.classifier.2", y))

        e = self.task("lane", shared)
        y = self.cva("lane.deconv", e)
        y = self.cva("lane.conv", y)
        for head, _ in self._lane_heads():
            results.append(self.cv(f"lane.{head}", y))

        oc = cfg["occ"]
        e = self.task("occ", shared)
        r = F.grid_sample(e, self.occ_grid.expand(e.shape[0], -1, -1, -1), mode="bilinear", padding_mode="zeros",
                          align_corners=True)
        y = self.cva("occ.final_conv", r)
        y = F.softplus(self.linear_over_channels("occ.predicter.0", y))
        y = self.linear_over_channels("occ.predicter.2", y)
        oy, ox = y.shape[2], y.shape[3]
        results.append(y.reshape(y.shape[0], oc["z_bins"], oc["classes"], oy, ox))
        return tuple(results)

    def folded_state(self):
        """The weights under the Rust names, every batch norm folded into its convolution
        (running statistics: what eval mode computes)."""
        out = {}
        with torch.no_grad():
            for name, m in self._mods.items():
                if name.endswith("_bn"):
                    continue
                w, b = m.weight.detach().clone(), m.bias.detach().clone()
                bn = self._mods.get(f"{name}_bn")
                if bn is not None:
                    g = bn.weight / torch.sqrt(bn.running_var + bn.eps)
                    # Conv2d: [out][in][kh][kw]; ConvTranspose2d: [in][out][kh][kw].
                    if isinstance(m, nn.ConvTranspose2d):
                        w = w * g.reshape(1, -1, 1, 1)
                    else:
                        w = w * g.reshape(-1, 1, 1, 1)
                    b = (b - bn.running_mean) * g + bn.bias
                out[f"{name}.weight"] = w.contiguous()
                out[f"{name}.bias"] = b.contiguous()
        return out


# Buffers that are not parameters: module buffer name -> initializer name in the Rust export.
BUFFER_MAP = {
    "ranks_depth": "view.bev_pool.ranks_depth",
    "ranks_feat": "view.bev_pool.ranks_feat",
    "ranks_bev": "view.bev_pool.ranks_bev",  # [P, 1] in the Rust export, 1-D here
    "map_grid": "map.grid",
    "occ_grid": "occ.grid",
}


def reference_initializers(ref_path):
    """Every initializer of a Rust reference ONNX (`quadbev export-onnx`), by name."""
    import onnx
    from onnx import numpy_helper

    m = onnx.load(ref_path)
    return {t.name: numpy_helper.to_array(t) for t in m.graph.initializer}


def load_buffers(model, inits):
    """The BEV pool tables and the fixed resampling grids, from the reference's initializers."""
    with torch.no_grad():
        for b, k in BUFFER_MAP.items():
            v = inits[k]
            if b == "ranks_bev":
                v = v.reshape(-1)
            getattr(model, b).resize_(v.shape).copy_(torch.from_numpy(v.copy()))


def trainable(cfg, ref_path):
    """A QuadBEV with batch norms for training: fresh parameters, the tables and grids of the
    Rust reference ONNX."""
    inits = reference_initializers(ref_path)
    model = QuadBEV(cfg, num_points=inits["view.bev_pool.ranks_depth"].shape[0], batch_norm=True)
    load_buffers(model, inits)
    with torch.no_grad():
        # CenterPoint's heatmap prior: sigmoid(-2.19) = 0.1 (the Rust synthetic weights' too).
        model._mods["det.heatmap.1"].bias.fill_(-2.19)
    return model


def load_reference(cfg, ref_path):
    """A QuadBEV with every parameter and buffer taken from the Rust reference ONNX."""
    inits = reference_initializers(ref_path)
    P = inits["view.bev_pool.ranks_depth"].shape[0]
    model = QuadBEV(cfg, num_points=P)
    # Every Rust weight (a `.weight` / `.bias` initializer, the `.as_conv` copies excluded).
    rust_w = {k for k in inits if (k.endswith(".weight") or k.endswith(".bias"))}
    params = dict(model.named_parameters())
    if set(params) != rust_w:
        raise ValueError(f"parameter names differ: only torch {sorted(set(params) - rust_w)[:8]}, "
                         f"only rust {sorted(rust_w - set(params))[:8]}")
    with torch.no_grad():
        for k, p in params.items():
            v = inits[k]
            if tuple(v.shape) != tuple(p.shape):
                raise ValueError(f"{k}: rust {v.shape} torch {tuple(p.shape)}")
            p.copy_(torch.from_numpy(v.copy()))
    load_buffers(model, inits)
    model.eval()
    return model
