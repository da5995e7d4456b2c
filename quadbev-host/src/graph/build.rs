//! Builds the [`Graph`] from a [`NetConfig`] (DESIGN.md section 2).
//!
//! Weight names follow the PyTorch modules they stand for, with batch norms folded into the
//! convolution's `weight` and `bias`: `backbone.stem.0.weight`, `backbone.stage2.cv3.0.bias`,
//! `depth.aspp.b1.weight`, `bev_encoder.layer1.0.conv1.weight`, `det.heatmap.1.bias`,
//! `occ.predicter.0.weight`, ... Every node's name is its weight prefix.
//!
//! Temporal fusion: the graph takes, for each previous frame k = 1 (most recent) ..
//! `frames - 1`, that frame's `bev_curr` as input `prev_bev.k` and a sample grid `warp_grid.k`
//! (from `motion_sample_grid`), warps it with GridSample (bilinear, align_corners=True, zeros) and
//! concatenates `[current, warped 1, warped 2, ...]` along channels. First frames of a sequence:
//! a history slot with no frame yet is all zeros (see `float::Sequence`).

use super::config::{BackboneAct, GridSpec, NetConfig};
use super::{
    Activation, BiasInit, Constant, Conv, Graph, Node, Op, Stage, Tensor, TensorId, UpsampleMode,
    Weight,
};
use crate::{Error, Result};

struct Builder {
    g: Graph,
    stage: Stage,
}

impl Builder {
    fn tensor(&mut self, name: &str, shape: Vec<usize>) -> TensorId {
        self.g.tensors.push(Tensor {
            name: name.to_string(),
            shape,
        });
        self.g.tensors.len() - 1
    }

    fn shape(&self, t: TensorId) -> Vec<usize> {
        self.g.tensors[t].shape.clone()
    }

    fn node(&mut self, name: &str, op: Op, inputs: Vec<TensorId>, shape: Vec<usize>) -> TensorId {
        let out = self.tensor(name, shape);
        self.g.nodes.push(Node {
            name: name.to_string(),
            stage: self.stage,
            op,
            inputs,
            output: out,
        });
        out
    }

    fn weight(&mut self, name: String, shape: Vec<usize>) -> String {
        self.g.weights.push(Weight {
            name: name.clone(),
            shape,
        });
        name
    }

    /// Convolution, "same" padding for odd kernels.
    #[allow(clippy::too_many_arguments)]
    fn conv_full(
        &mut self,
        name: &str,
        x: TensorId,
        out_ch: usize,
        k: usize,
        stride: usize,
        dilation: usize,
        bias_init: BiasInit,
    ) -> TensorId {
        let s = self.shape(x);
        let (n, in_ch, h, w) = (s[0], s[1], s[2], s[3]);
        let padding = dilation * (k - 1) / 2;
        let ho = (h + 2 * padding - dilation * (k - 1) - 1) / stride + 1;
        let wo = (w + 2 * padding - dilation * (k - 1) - 1) / stride + 1;
        let weight = self.weight(format!("{name}.weight"), vec![out_ch, in_ch, k, k]);
        let bias = self.weight(format!("{name}.bias"), vec![out_ch]);
        let conv = Conv {
            in_ch,
            out_ch,
            kernel: [k, k],
            stride,
            padding,
            dilation,
            groups: 1,
            weight,
            bias,
            bias_init,
        };
        self.node(name, Op::Conv2d(conv), vec![x], vec![n, out_ch, ho, wo])
    }

    fn conv(
        &mut self,
        name: &str,
        x: TensorId,
        out_ch: usize,
        k: usize,
        stride: usize,
    ) -> TensorId {
        self.conv_full(name, x, out_ch, k, stride, 1, BiasInit::FoldedBn)
    }

    fn act(&mut self, name: &str, x: TensorId, a: Activation) -> TensorId {
        let s = self.shape(x);
        self.node(name, Op::Act(a), vec![x], s)
    }

    /// Conv + folded BN + activation; the activation node is `{name}.act`.
    fn conv_act(
        &mut self,
        name: &str,
        x: TensorId,
        out_ch: usize,
        k: usize,
        stride: usize,
        a: Activation,
    ) -> TensorId {
        let c = self.conv(name, x, out_ch, k, stride);
        self.act(&format!("{name}.act"), c, a)
    }

    fn concat(&mut self, name: &str, xs: Vec<TensorId>) -> TensorId {
        let mut s = self.shape(xs[0]);
        s[1] = xs.iter().map(|&t| self.g.tensors[t].shape[1]).sum();
        self.node(name, Op::Concat, xs, s)
    }

    fn add(&mut self, name: &str, a: TensorId, b: TensorId) -> TensorId {
        let s = self.shape(a);
        self.node(name, Op::Add, vec![a, b], s)
    }

    fn upsample(&mut self, name: &str, x: TensorId, scale: usize, mode: UpsampleMode) -> TensorId {
        let mut s = self.shape(x);
        s[2] *= scale;
        s[3] *= scale;
        self.node(name, Op::Upsample { scale, mode }, vec![x], s)
    }

    fn grid_sample(&mut self, name: &str, x: TensorId, grid: TensorId) -> TensorId {
        let xs = self.shape(x);
        let gs = self.shape(grid);
        self.node(
            name,
            Op::GridSample {
                align_corners: true,
            },
            vec![x, grid],
            vec![xs[0], xs[1], gs[1], gs[2]],
        )
    }

    fn linear(&mut self, name: &str, x: TensorId, out_f: usize) -> TensorId {
        let mut s = self.shape(x);
        let in_f = s[1];
        let weight = self.weight(format!("{name}.weight"), vec![out_f, in_f]);
        let bias = self.weight(format!("{name}.bias"), vec![out_f]);
        s[1] = out_f;
        self.node(
            name,
            Op::Linear {
                in_f,
                out_f,
                weight,
                bias,
            },
            vec![x],
            s,
        )
    }

    /// YOLOv7 ELAN: cv1, cv2 (1x1, c -> h), a chain of `depth` 3x3 convs off cv2, concat of
    /// cv1, cv2 and every second chain output, then a 1x1 fuse to `out`.
    fn elan(
        &mut self,
        name: &str,
        x: TensorId,
        hidden: usize,
        out: usize,
        depth: usize,
        a: Activation,
    ) -> TensorId {
        let b1 = self.conv_act(&format!("{name}.cv1"), x, hidden, 1, 1, a);
        let b2 = self.conv_act(&format!("{name}.cv2"), x, hidden, 1, 1, a);
        let mut cat = vec![b1, b2];
        let mut y = b2;
        for i in 0..depth {
            y = self.conv_act(&format!("{name}.cv3.{i}"), y, hidden, 3, 1, a);
            if i % 2 == 1 {
                cat.push(y);
            }
        }
        let c = self.concat(&format!("{name}.cat"), cat);
        self.conv_act(&format!("{name}.fuse"), c, out, 1, 1, a)
    }

    /// YOLOv7 MP-1 transition: [maxpool 2 -> 1x1, 1x1 -> 3x3 s2] concatenated, c -> c.
    fn mp(&mut self, name: &str, x: TensorId, a: Activation) -> TensorId {
        let s = self.shape(x);
        let half = s[1] / 2;
        let p = self.node(
            &format!("{name}.pool"),
            Op::MaxPool {
                kernel: 2,
                stride: 2,
                padding: 0,
            },
            vec![x],
            vec![s[0], s[1], s[2] / 2, s[3] / 2],
        );
        let a1 = self.conv_act(&format!("{name}.cv1"), p, half, 1, 1, a);
        let b1 = self.conv_act(&format!("{name}.cv2"), x, half, 1, 1, a);
        let b2 = self.conv_act(&format!("{name}.cv3"), b1, half, 3, 2, a);
        self.concat(&format!("{name}.cat"), vec![a1, b2])
    }

    /// ResNet basic block (3x3, 3x3, identity or 3x3-stride downsample, add, ReLU).
    fn basic_block(&mut self, name: &str, x: TensorId, out: usize, stride: usize) -> TensorId {
        let relu = Activation::Relu;
        let in_ch = self.shape(x)[1];
        let c1 = self.conv_act(&format!("{name}.conv1"), x, out, 3, stride, relu);
        let c2 = self.conv(&format!("{name}.conv2"), c1, out, 3, 1);
        let id = if stride != 1 || in_ch != out {
            self.conv(&format!("{name}.downsample"), x, out, 3, stride)
        } else {
            x
        };
        let s = self.add(&format!("{name}.add"), c2, id);
        self.act(&format!("{name}.act"), s, relu)
    }

    fn task_encoder(&mut self, name: &str, x: TensorId, ch: usize) -> TensorId {
        let mut y = x;
        for i in 0..3 {
            y = self.conv_act(
                &format!("{name}.encoder.{i}"),
                y,
                ch,
                3,
                1,
                Activation::Relu,
            );
        }
        y
    }

    fn constant(&mut self, name: &str, shape: Vec<usize>, data: Vec<f32>) -> TensorId {
        let t = self.tensor(name, shape);
        self.g.constants.push(Constant { tensor: t, data });
        t
    }

    fn output(&mut self, t: TensorId, name: &str) {
        self.g.tensors[t].name = name.to_string();
        self.g.outputs.push(t);
    }
}

/// The sample grid `[1][ny_o][nx_o][2]` (align_corners=True) that resamples a BEV map on grid
/// `from` at the cell centres of grid `to`; points outside `from` sample zeros.
pub fn resample_grid(from: &GridSpec, to: &GridSpec) -> Vec<f32> {
    let (nxi, nyi) = (from.nx(), from.ny());
    let (nxo, nyo) = (to.nx(), to.ny());
    let mut g = Vec::with_capacity(nxo * nyo * 2);
    let norm = |world: f32, min: f32, cell: f32, n: usize| {
        let idx = (world - min) / cell - 0.5;
        idx * 2.0 / (n as f32 - 1.0) - 1.0
    };
    for j in 0..nyo {
        let y = to.y_min + (j as f32 + 0.5) * to.cell;
        for i in 0..nxo {
            let x = to.x_min + (i as f32 + 0.5) * to.cell;
            g.push(norm(x, from.x_min, from.cell, nxi));
            g.push(norm(y, from.y_min, from.cell, nyi));
        }
    }
    g
}

/// Builds the network described by `cfg` (checked by [`NetConfig::validate`] first and by
/// [`crate::limits::check_graph`] last).
pub fn build(cfg: &NetConfig) -> Result<Graph> {
    cfg.validate()?;
    let mut b = Builder {
        g: Graph::empty(cfg.clone()),
        stage: Stage::Backbone,
    };
    let n = cfg.cameras;
    let c = cfg.context_channels;
    let (nx, ny) = (cfg.bev.nx(), cfg.bev.ny());
    let img = b.tensor("images", vec![n, 3, cfg.image_h, cfg.image_w]);
    b.g.inputs.push(img);
    let mut history = Vec::new();
    for k in 1..cfg.frames {
        let prev = b.tensor(&format!("prev_bev.{k}"), vec![1, c, ny, nx]);
        let grid = b.tensor(&format!("warp_grid.{k}"), vec![1, ny, nx, 2]);
        b.g.inputs.push(prev);
        b.g.inputs.push(grid);
        history.push((prev, grid));
    }
    let act = match cfg.backbone_act {
        BackboneAct::Silu => Activation::Silu,
        BackboneAct::LeakyRelu => Activation::LeakyRelu(0.1),
        BackboneAct::Relu => Activation::Relu,
    };
    let relu = Activation::Relu;
    let ac = UpsampleMode::BilinearAlignCorners;

    // 1. Backbone: ELAN (YOLOv7), stride 16 and 32 outputs.
    b.stage = Stage::Backbone;
    let mut x = img;
    for (i, (&ch, s)) in cfg.stem.iter().zip([1, 2, 1, 2]).enumerate() {
        x = b.conv_act(&format!("backbone.stem.{i}"), x, ch, 3, s, act);
    }
    x = b.elan(
        "backbone.stage1",
        x,
        cfg.elan_hidden[0],
        cfg.elan_out[0],
        cfg.elan_depth,
        act,
    );
    let mut feats = Vec::new();
    for s in 1..4 {
        x = b.mp(&format!("backbone.down{}", s + 1), x, act);
        x = b.elan(
            &format!("backbone.stage{}", s + 1),
            x,
            cfg.elan_hidden[s],
            cfg.elan_out[s],
            cfg.elan_depth,
            act,
        );
        feats.push(x);
    }
    let (c4, c5) = (feats[1], feats[2]);

    // 2. Image neck: LSS-FPN.
    b.stage = Stage::Neck;
    let up = b.upsample("neck.up", c5, 2, ac);
    let cat = b.concat("neck.cat", vec![c4, up]);
    let y = b.conv_act("neck.conv.0", cat, cfg.neck_channels, 3, 1, relu);
    let feat = b.conv_act("neck.conv.1", y, cfg.neck_channels, 3, 1, relu);

    // 3. Depth net: BEVDepth layout, all CNN.
    b.stage = Stage::Depth;
    let r = b.conv_act("depth.reduce_conv", feat, cfg.depth_mid, 3, 1, relu);
    let ctx = b.conv_act("depth.context_conv.0", r, cfg.depth_mid, 3, 1, relu);
    let ctx = b.conv_full("depth.context_conv.1", ctx, c, 1, 1, 1, BiasInit::Plain);
    let mut d = b.basic_block("depth.depth_conv.0", r, cfg.depth_mid, 1);
    d = b.basic_block("depth.depth_conv.1", d, cfg.depth_mid, 1);
    let mut br = Vec::new();
    for (i, dil) in [1usize, 6, 12, 18].into_iter().enumerate() {
        let k = if dil == 1 { 1 } else { 3 };
        let name = format!("depth.aspp.b{i}");
        let t = b.conv_full(&name, d, cfg.depth_aspp, k, 1, dil, BiasInit::FoldedBn);
        br.push(b.act(&format!("{name}.act"), t, relu));
    }
    let cat = b.concat("depth.aspp.cat", br);
    d = b.conv_act("depth.aspp.fuse", cat, cfg.depth_mid, 1, 1, relu);
    let logits = b.conv_full(
        "depth.depth_logits",
        d,
        cfg.depth.count(),
        1,
        1,
        1,
        BiasInit::Plain,
    );
    let ds = b.shape(logits);
    let depth = b.node("depth.softmax", Op::Softmax, vec![logits], ds);

    // 4. View transformer: BEVPoolV2 over the precomputed tables.
    b.stage = Stage::View;
    let bev = b.node(
        "view.bev_pool",
        Op::BevPool,
        vec![depth, ctx],
        vec![1, c, ny, nx],
    );
    b.output(bev, "bev_curr");

    // 5. Temporal fusion: BEVDet4D, warp the history and concatenate.
    b.stage = Stage::Temporal;
    let mut cat = vec![bev];
    for (k, &(prev, grid)) in history.iter().enumerate() {
        cat.push(b.grid_sample(&format!("temporal.warp.{}", k + 1), prev, grid));
    }
    let fused = if cat.len() > 1 {
        b.concat("temporal.cat", cat)
    } else {
        bev
    };

    // 6. BEV encoder: ResNet stages with stride 2, then FPN_LSS back to the full grid.
    b.stage = Stage::BevEncoder;
    let mut x = fused;
    let mut outs = Vec::new();
    for s in 0..3 {
        for i in 0..cfg.bev_blocks[s] {
            let stride = if i == 0 { 2 } else { 1 };
            x = b.basic_block(
                &format!("bev_encoder.layer{}.{i}", s + 1),
                x,
                cfg.bev_channels[s],
                stride,
            );
        }
        outs.push(x);
    }
    b.stage = Stage::BevNeck;
    let inner = 2 * cfg.bev_neck_channels;
    let up = b.upsample("bev_neck.up1", outs[2], 4, ac);
    let cat = b.concat("bev_neck.cat", vec![outs[0], up]);
    let y = b.conv_act("bev_neck.conv.0", cat, inner, 3, 1, relu);
    let y = b.conv_act("bev_neck.conv.1", y, inner, 3, 1, relu);
    let y = b.upsample("bev_neck.up2", y, 2, ac);
    let y = b.conv_act("bev_neck.up2_conv.0", y, cfg.bev_neck_channels, 3, 1, relu);
    let shared = b.conv_full(
        "bev_neck.up2_conv.1",
        y,
        cfg.bev_neck_channels,
        1,
        1,
        1,
        BiasInit::Plain,
    );
    if b.shape(shared)[2..] != [ny, nx] {
        return Err(Error::invalid(
            "internal: BEV neck does not return to the BEV grid",
        ));
    }

    // 7a. Detection: CenterPoint separate heads on the BEV grid.
    b.stage = Stage::Det;
    let e = b.task_encoder("det", shared, cfg.det.encoder);
    for (head, out) in [
        ("heatmap", cfg.det.classes),
        ("reg", 2),
        ("height", 1),
        ("dim", 3),
        ("rot", 2),
        ("vel", 2),
    ] {
        let h = b.conv_act(&format!("det.{head}.0"), e, cfg.det.head_conv, 3, 1, relu);
        let init = if head == "heatmap" {
            BiasInit::Const(-2.19)
        } else {
            BiasInit::Plain
        };
        let o = b.conv_full(&format!("det.{head}.1"), h, out, 3, 1, 1, init);
        b.output(o, &format!("det.{head}"));
    }

    // 7b. Map: BEVFusion segmentation head at its own grid.
    b.stage = Stage::Map;
    let e = b.task_encoder("map", shared, cfg.map.encoder);
    let (mx, my) = (cfg.map.grid.nx(), cfg.map.grid.ny());
    let g = b.constant(
        "map.grid",
        vec![1, my, mx, 2],
        resample_grid(&cfg.bev, &cfg.map.grid),
    );
    let r = b.grid_sample("map.resample", e, g);
    let y = b.conv_act("map.classifier.0", r, cfg.map.channels, 3, 1, relu);
    let y = b.conv_act("map.classifier.1", y, cfg.map.channels, 3, 1, relu);
    let o = b.conv_full(
        "map.classifier.2",
        y,
        cfg.map.classes,
        1,
        1,
        1,
        BiasInit::Plain,
    );
    b.output(o, "map.logits");

    // 7c. Lane: BEVLaneDet, transposed-conv upsampling then 1x1 heads.
    b.stage = Stage::Lane;
    let e = b.task_encoder("lane", shared, cfg.lane.encoder);
    let s = cfg.lane.upsample;
    let y = if s > 1 {
        let es = b.shape(e);
        let (k, p) = (2 * s, s / 2);
        let weight = b.weight(
            "lane.deconv.weight".into(),
            vec![es[1], cfg.lane.channels, k, k],
        );
        let bias = b.weight("lane.deconv.bias".into(), vec![cfg.lane.channels]);
        let conv = Conv {
            in_ch: es[1],
            out_ch: cfg.lane.channels,
            kernel: [k, k],
            stride: s,
            padding: p,
            dilation: 1,
            groups: 1,
            weight,
            bias,
            bias_init: BiasInit::FoldedBn,
        };
        let (ho, wo) = ((es[2] - 1) * s + k - 2 * p, (es[3] - 1) * s + k - 2 * p);
        let t = b.node(
            "lane.deconv",
            Op::ConvTranspose2d(conv),
            vec![e],
            vec![1, cfg.lane.channels, ho, wo],
        );
        b.act("lane.deconv.act", t, relu)
    } else {
        b.conv_act("lane.deconv", e, cfg.lane.channels, 3, 1, relu)
    };
    let y = b.conv_act("lane.conv", y, cfg.lane.channels, 3, 1, relu);
    for (head, out) in [
        ("confidence", 1),
        ("offset", 1),
        ("embedding", 2),
        ("class", cfg.lane.classes),
    ] {
        let o = b.conv_full(&format!("lane.{head}"), y, out, 1, 1, 1, BiasInit::Plain);
        b.output(o, &format!("lane.{head}"));
    }

    // 7d. Occupancy: FlashOcc, channel-to-height.
    b.stage = Stage::Occ;
    let e = b.task_encoder("occ", shared, cfg.occ.encoder);
    let (ox, oy) = (cfg.occ.grid.nx(), cfg.occ.grid.ny());
    let g = b.constant(
        "occ.grid",
        vec![1, oy, ox, 2],
        resample_grid(&cfg.bev, &cfg.occ.grid),
    );
    let r = b.grid_sample("occ.resample", e, g);
    let y = b.conv_act("occ.final_conv", r, cfg.occ.channels, 3, 1, relu);
    let y = b.linear("occ.predicter.0", y, 2 * cfg.occ.channels);
    let y = b.act("occ.predicter.1", y, Activation::Softplus);
    let y = b.linear("occ.predicter.2", y, cfg.occ.z_bins * cfg.occ.classes);
    let o = b.node(
        "occ.to_height",
        Op::Reshape,
        vec![y],
        vec![1, cfg.occ.z_bins, cfg.occ.classes, oy, ox],
    );
    b.output(o, "occ.logits");

    crate::limits::check_graph(&b.g)?;
    Ok(b.g)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shape(g: &Graph, name: &str) -> Vec<usize> {
        g.tensors[g.tensor_id(name).unwrap()].shape.clone()
    }

    #[test]
    fn paper_shapes_per_stage() {
        let g = build(&NetConfig::paper()).unwrap();
        assert_eq!(shape(&g, "backbone.stage3.fuse.act"), vec![6, 1024, 16, 44]);
        assert_eq!(shape(&g, "backbone.stage4.fuse.act"), vec![6, 1024, 8, 22]);
        assert_eq!(shape(&g, "neck.conv.1.act"), vec![6, 256, 16, 44]);
        assert_eq!(shape(&g, "depth.softmax"), vec![6, 118, 16, 44]);
        assert_eq!(shape(&g, "depth.context_conv.1"), vec![6, 80, 16, 44]);
        assert_eq!(shape(&g, "bev_curr"), vec![1, 80, 128, 128]);
        assert_eq!(shape(&g, "temporal.cat"), vec![1, 320, 128, 128]);
        assert_eq!(shape(&g, "bev_encoder.layer3.1.act"), vec![1, 640, 16, 16]);
        assert_eq!(shape(&g, "bev_neck.up2_conv.1"), vec![1, 256, 128, 128]);
        assert_eq!(shape(&g, "det.heatmap"), vec![1, 10, 128, 128]);
        assert_eq!(shape(&g, "det.vel"), vec![1, 2, 128, 128]);
        assert_eq!(shape(&g, "map.logits"), vec![1, 6, 200, 200]);
        assert_eq!(shape(&g, "lane.class"), vec![1, 4, 256, 256]);
        assert_eq!(shape(&g, "occ.logits"), vec![1, 16, 18, 200, 200]);
        assert_eq!(g.inputs.len(), 7);
        assert_eq!(shape(&g, "warp_grid.3"), vec![1, 128, 128, 2]);
    }

    #[test]
    fn tiny_shapes_per_stage() {
        let g = build(&NetConfig::tiny()).unwrap();
        assert_eq!(shape(&g, "images"), vec![6, 3, 64, 192]);
        assert_eq!(shape(&g, "depth.softmax"), vec![6, 16, 4, 12]);
        assert_eq!(shape(&g, "bev_curr"), vec![1, 16, 32, 32]);
        assert_eq!(shape(&g, "temporal.cat"), vec![1, 64, 32, 32]);
        assert_eq!(shape(&g, "det.heatmap"), vec![1, 10, 32, 32]);
        assert_eq!(shape(&g, "map.logits"), vec![1, 6, 40, 40]);
        assert_eq!(shape(&g, "lane.embedding"), vec![1, 2, 64, 64]);
        assert_eq!(shape(&g, "occ.logits"), vec![1, 8, 18, 40, 40]);
    }

    #[test]
    fn every_stage_once_in_execution_order() {
        for cfg in [NetConfig::tiny(), NetConfig::paper()] {
            let g = build(&cfg).unwrap();
            let names: Vec<String> = g.stages(0).into_iter().map(|s| s.name).collect();
            let want: Vec<&str> = Stage::ALL.iter().map(|s| s.name()).collect();
            assert_eq!(names, want);
        }
    }

    #[test]
    fn peak_live_elements_on_a_chain() {
        // images -> stem.0 -> stem.0.act: the peak holds the inputs, stem.0 and its activation
        // at once, before stem.0 is freed.
        let g = build(&NetConfig::tiny()).unwrap();
        let peak = g.peak_live_elements();
        let inputs: usize = g.inputs.iter().map(|&t| g.tensors[t].numel()).sum();
        let consts: usize = g
            .constants
            .iter()
            .map(|c| g.tensors[c.tensor].numel())
            .sum();
        let stem = 6 * 8 * 64 * 192;
        assert!(peak >= inputs + consts + 2 * stem, "{peak}");
        let all: usize = g.tensors.iter().map(|t| t.numel()).sum();
        assert!(peak < all / 2, "tensors are freed after their last use");
    }

    #[test]
    fn conv_macs_by_hand() {
        let g = build(&NetConfig::paper()).unwrap();
        // stem.0: 3x3, 3 -> 32, stride 1 at 256 x 704, 6 cameras.
        let n = g
            .nodes
            .iter()
            .find(|n| n.name == "backbone.stem.0")
            .unwrap();
        assert_eq!(g.node_macs(n, 0), 6 * 256 * 704 * 32 * 3 * 9);
        assert_eq!(g.node_params(n), 32 * 3 * 9 + 32);
        // lane.deconv: k4 s2, 128 -> 64, input 128 x 128: every input pixel hits 64 * 16 taps.
        let n = g.nodes.iter().find(|n| n.name == "lane.deconv").unwrap();
        assert_eq!(g.node_macs(n, 0), 128 * 128 * 128 * 64 * 16);
        let n = g
            .nodes
            .iter()
            .find(|n| n.name == "occ.predicter.2")
            .unwrap();
        assert_eq!(g.node_macs(n, 0), 200 * 200 * 256 * 288);
    }

    #[test]
    fn paper_total_macs_in_the_papers_range() {
        let g = build(&NetConfig::paper()).unwrap();
        // 498,432 is the bound on kept points; the total must stay in range either way.
        for points in [0u64, 498_432] {
            let gmac = g.macs_total(points) as f64 / 1e9;
            assert!((250.0..=280.0).contains(&gmac), "paper: {gmac} GMAC");
        }
        let stages: u64 = g.stages(0).iter().map(|s| s.macs).sum();
        assert_eq!(stages, g.macs_total(0));
    }

    #[test]
    fn names_are_unique_and_weights_belong_to_nodes() {
        for cfg in [NetConfig::paper(), NetConfig::tiny()] {
            let g = build(&cfg).unwrap();
            let mut names: Vec<_> = g.tensors.iter().map(|t| &t.name).collect();
            names.sort();
            let len = names.len();
            names.dedup();
            assert_eq!(names.len(), len);
            let mut w: Vec<_> = g.weights.iter().map(|w| &w.name).collect();
            w.sort();
            w.dedup();
            assert_eq!(w.len(), g.weights.len());
        }
    }

    #[test]
    fn resample_grid_maps_cell_centres() {
        let from = GridSpec::square(4.0, 1.0, 0.0, 1.0); // 8 x 8, centres -3.5 .. 3.5
        let g = resample_grid(&from, &from);
        // Identity: first cell -> -1, last -> +1, in (x, y) order.
        assert_eq!(&g[..2], &[-1.0, -1.0]);
        assert!((g[2 * 7] - 1.0).abs() < 1e-6 && (g[1] + 1.0).abs() < 1e-6);
        let to = GridSpec::square(1.0, 1.0, 0.0, 1.0); // 2 x 2, centres -0.5, 0.5
        let g = resample_grid(&from, &to);
        // x = -0.5 is index 3 of 0..7: 3 * 2 / 7 - 1.
        assert!((g[0] - (6.0 / 7.0 - 1.0)).abs() < 1e-6);
    }
}
