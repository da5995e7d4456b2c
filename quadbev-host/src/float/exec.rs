//! The f32 executor: runs a [`Graph`] node by node over a map of tensor values, timing each
//! stage; optionally keeps every intermediate tensor (the keep-all debug plan of DESIGN.md 6).
//!
//! [`Sequence`] drives a frame sequence: it keeps the previous frames' `bev_curr` with their ego
//! poses and makes the `prev_bev.k` / `warp_grid.k` inputs. First frames rule: a history slot
//! that has no frame yet is all zeros (with an identity grid, so it stays zeros). This keeps the
//! graph a pure function of its inputs and matches the ECU, whose persistent history buffer
//! starts at zero; BEVDet4D instead repeats the current frame at test time, which a
//! network trained with zero-history frames does not need.

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::time::Instant;

use super::ops;
use crate::bev::{bev_pool, motion_sample_grid, EgoPose, PoolTables};
use crate::graph::{Graph, Op};
use crate::weights::Weights;
use crate::{Error, Result};

/// The result of one run.
#[derive(Clone, Debug, Default)]
pub struct RunOutput {
    /// Graph outputs by name (and every tensor when `keep_all`).
    pub values: BTreeMap<String, Vec<f32>>,
    /// Seconds per stage, in execution order.
    pub stage_seconds: Vec<(String, f64)>,
}

/// A graph bound to its weights and pooling tables.
pub struct Executor<'a> {
    graph: &'a Graph,
    weights: &'a Weights,
    tables: &'a PoolTables,
}

impl<'a> Executor<'a> {
    /// The graph it runs.
    pub fn graph(&self) -> &'a Graph {
        self.graph
    }

    /// Checks that the weights and tables fit the graph.
    pub fn new(graph: &'a Graph, weights: &'a Weights, tables: &'a PoolTables) -> Result<Self> {
        weights.check(graph)?;
        for node in graph.nodes.iter().filter(|n| n.op == Op::BevPool) {
            let d = &graph.tensors[node.inputs[0]].shape;
            let o = &graph.tensors[node.output].shape;
            let want = (d[0], d[1], d[2], d[3], o[3], o[2]);
            let got = (
                tables.cameras,
                tables.depth_bins,
                tables.feat_h,
                tables.feat_w,
                tables.nx,
                tables.ny,
            );
            if want != got {
                return Err(Error::invalid(format!(
                    "pool tables (cameras, depth bins, feat h, feat w, nx, ny) = {got:?}, `{}` needs {want:?}",
                    node.name
                )));
            }
        }
        Ok(Executor {
            graph,
            weights,
            tables,
        })
    }

    /// Runs the graph on `inputs` (every graph input by name, exact sizes).
    pub fn run(&self, inputs: &BTreeMap<String, Vec<f32>>, keep_all: bool) -> Result<RunOutput> {
        let g = self.graph;
        let mut vals: HashMap<usize, Vec<f32>> = HashMap::new();
        for &t in &g.inputs {
            let ten = &g.tensors[t];
            let v = inputs
                .get(&ten.name)
                .ok_or_else(|| Error::invalid(format!("input `{}` is missing", ten.name)))?;
            if v.len() != ten.numel() {
                return Err(Error::invalid(format!(
                    "input `{}` has {} values, shape {:?} needs {}",
                    ten.name,
                    v.len(),
                    ten.shape,
                    ten.numel()
                )));
            }
            vals.insert(t, v.clone());
        }
        for c in &g.constants {
            vals.insert(c.tensor, c.data.clone());
        }
        let last = g.last_use();
        let mut out = RunOutput::default();
        for (i, node) in g.nodes.iter().enumerate() {
            let t0 = Instant::now();
            let v = self
                .eval(node, &vals)
                .map_err(|e| Error::invalid(format!("node `{}`: {e}", node.name)))?;
            if v.len() != g.tensors[node.output].numel() {
                return Err(Error::invalid(format!(
                    "node `{}`: output size does not match its shape",
                    node.name
                )));
            }
            vals.insert(node.output, v);
            if !keep_all {
                for &t in &node.inputs {
                    if last[t] == Some(i) && !g.outputs.contains(&t) {
                        vals.remove(&t);
                    }
                }
            }
            let dt = t0.elapsed().as_secs_f64();
            match out.stage_seconds.last_mut() {
                Some((s, acc)) if *s == node.stage.name() => *acc += dt,
                _ => out.stage_seconds.push((node.stage.name().to_string(), dt)),
            }
        }
        for (t, v) in vals {
            if keep_all || g.outputs.contains(&t) {
                out.values.insert(g.tensors[t].name.clone(), v);
            }
        }
        Ok(out)
    }

    fn eval(&self, node: &crate::graph::Node, vals: &HashMap<usize, Vec<f32>>) -> Result<Vec<f32>> {
        let g = self.graph;
        let input = |k: usize| -> Result<&Vec<f32>> {
            let t = *node
                .inputs
                .get(k)
                .ok_or_else(|| Error::invalid("missing input"))?;
            vals.get(&t).ok_or_else(|| {
                Error::invalid(format!("tensor `{}` not computed", g.tensors[t].name))
            })
        };
        let shape = |k: usize| g.tensors[node.inputs[k]].shape.clone();
        let s0 = shape(0);
        let plane = |s: &[usize]| s[2..].iter().product::<usize>();
        match &node.op {
            Op::Conv2d(c) => {
                let w = self.weights.get(
                    &c.weight,
                    &g.weight(&c.weight)
                        .map(|w| w.shape.clone())
                        .unwrap_or_default(),
                )?;
                let b = self.weights.get(&c.bias, &[c.out_ch])?;
                Ok(ops::conv2d::conv2d(input(0)?, s0[0], s0[2], s0[3], c, w, b)?.0)
            }
            Op::ConvTranspose2d(c) => {
                let w = self.weights.get(
                    &c.weight,
                    &g.weight(&c.weight)
                        .map(|w| w.shape.clone())
                        .unwrap_or_default(),
                )?;
                let b = self.weights.get(&c.bias, &[c.out_ch])?;
                Ok(ops::conv_transpose2d::conv_transpose2d(
                    input(0)?,
                    s0[0],
                    s0[2],
                    s0[3],
                    c,
                    w,
                    b,
                )?
                .0)
            }
            Op::Linear {
                in_f,
                out_f,
                weight,
                bias,
            } => {
                let w = self.weights.get(weight, &[*out_f, *in_f])?;
                let b = self.weights.get(bias, &[*out_f])?;
                ops::linear::linear(input(0)?, s0[0], *in_f, plane(&s0), *out_f, w, b)
            }
            Op::Act(a) => {
                let mut v = input(0)?.clone();
                ops::activation::activation(*a, &mut v);
                Ok(v)
            }
            Op::MaxPool {
                kernel,
                stride,
                padding,
            } => Ok(ops::pool::max_pool(
                input(0)?,
                s0[0] * s0[1],
                s0[2],
                s0[3],
                *kernel,
                *stride,
                *padding,
            )?
            .0),
            Op::AvgPool {
                kernel,
                stride,
                padding,
            } => Ok(ops::pool::avg_pool(
                input(0)?,
                s0[0] * s0[1],
                s0[2],
                s0[3],
                *kernel,
                *stride,
                *padding,
            )?
            .0),
            Op::Add => ops::eltwise::add(input(0)?, input(1)?),
            Op::Concat => {
                let mut parts = Vec::with_capacity(node.inputs.len());
                for k in 0..node.inputs.len() {
                    parts.push((input(k)?.as_slice(), shape(k)[1]));
                }
                ops::eltwise::concat(&parts, s0[0], plane(&s0))
            }
            Op::Upsample { scale, mode } => {
                ops::upsample::upsample(input(0)?, s0[0] * s0[1], s0[2], s0[3], *scale, *mode)
            }
            Op::GridSample { align_corners } => {
                let gs = shape(1);
                if s0[0] != 1 || gs[0] != 1 || gs[3] != 2 {
                    return Err(Error::invalid(
                        "grid sample: batch 1 and a [1][Ho][Wo][2] grid expected",
                    ));
                }
                ops::grid_sample::grid_sample(
                    input(0)?,
                    s0[1],
                    s0[2],
                    s0[3],
                    input(1)?,
                    gs[1],
                    gs[2],
                    *align_corners,
                )
            }
            Op::Softmax => {
                let mut v = input(0)?.clone();
                ops::softmax::softmax(&mut v, s0[0], s0[1], plane(&s0))?;
                Ok(v)
            }
            Op::Reshape => Ok(input(0)?.clone()),
            Op::BevPool => {
                let c = shape(1)[1];
                bev_pool(self.tables, input(0)?, input(1)?, c)
            }
        }
    }
}

/// A frame sequence: the history of `bev_curr` outputs with their ego poses.
pub struct Sequence {
    history: VecDeque<(Vec<f32>, EgoPose)>,
}

impl Default for Sequence {
    fn default() -> Self {
        Self::new()
    }
}

impl Sequence {
    /// An empty history (the start of a sequence).
    pub fn new() -> Self {
        Sequence {
            history: VecDeque::new(),
        }
    }

    /// The graph inputs for a frame with `images` at ego pose `pose`.
    pub fn inputs(
        &self,
        graph: &Graph,
        images: Vec<f32>,
        pose: &EgoPose,
    ) -> BTreeMap<String, Vec<f32>> {
        let cfg = &graph.config;
        let grid = cfg.bev.bev_grid();
        let bev_len = cfg.context_channels * cfg.bev.nx() * cfg.bev.ny();
        let mut m = BTreeMap::new();
        m.insert("images".to_string(), images);
        for k in 1..cfg.frames {
            let (bev, g) = match self.history.get(k - 1) {
                Some((bev, prev)) => (bev.clone(), motion_sample_grid(&grid, prev, pose)),
                None => (vec![0.0; bev_len], motion_sample_grid(&grid, pose, pose)),
            };
            m.insert(format!("prev_bev.{k}"), bev);
            m.insert(format!("warp_grid.{k}"), g);
        }
        m
    }

    /// Records a frame's `bev_curr` (keeps the `frames - 1` most recent).
    pub fn push(&mut self, graph: &Graph, bev_curr: Vec<f32>, pose: EgoPose) {
        self.history.push_front((bev_curr, pose));
        self.history.truncate(graph.config.frames.saturating_sub(1));
    }

    /// Runs one frame and records its history.
    pub fn step(
        &mut self,
        exec: &Executor<'_>,
        images: Vec<f32>,
        pose: EgoPose,
    ) -> Result<RunOutput> {
        let inputs = self.inputs(exec.graph, images, &pose);
        let out = exec.run(&inputs, false)?;
        let bev = out
            .values
            .get("bev_curr")
            .cloned()
            .ok_or_else(|| Error::invalid("graph has no `bev_curr` output"))?;
        self.push(exec.graph, bev, pose);
        Ok(out)
    }
}

/// The pooling tables of `cfg` for `rig` (feature stride 16, the config's convention).
pub fn pool_tables(cfg: &crate::graph::NetConfig, rig: &crate::rig::Rig) -> Result<PoolTables> {
    let (sampling, rule) = cfg.pool_convention.rules();
    crate::bev::tables::build_pool_tables_sampled(
        rig,
        &cfg.depth.bins(),
        &cfg.bev.bev_grid(),
        [cfg.image_h / 16, cfg.image_w / 16],
        sampling,
        rule,
    )
}

/// A deterministic test image batch `[N][3][H][W]` in [-1, 1] (a smooth pattern that differs
/// per camera, channel and `frame`).
pub fn test_images(cfg: &crate::graph::NetConfig, frame: usize) -> Vec<f32> {
    let (n, h, w) = (cfg.cameras, cfg.image_h, cfg.image_w);
    let mut v = Vec::with_capacity(n * 3 * h * w);
    for cam in 0..n {
        for ch in 0..3 {
            for y in 0..h {
                for x in 0..w {
                    let t = (x as f32 * 0.11 + cam as f32) * (1.0 + ch as f32 * 0.3)
                        + (y as f32 * 0.07) * (2.0 - ch as f32 * 0.4)
                        + frame as f32 * 0.5;
                    v.push(t.sin() * (y as f32 * 0.05 + frame as f32).cos());
                }
            }
        }
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bev::Interval;
    use crate::graph::{build, NetConfig, Node, Tensor};
    use crate::rig::Rig;

    fn tiny() -> (Graph, Weights, PoolTables) {
        let cfg = NetConfig::tiny();
        let g = build(&cfg).unwrap();
        let w = Weights::synthetic(&g, 42);
        let t = pool_tables(
            &cfg,
            &Rig::nuscenes_like(cfg.image_w as u32, cfg.image_h as u32),
        )
        .unwrap();
        (g, w, t)
    }

    #[test]
    fn bev_pool_node_on_hand_made_tables() {
        // depth [1][2][1][2], context [1][1][1][2] -> BEV [1][1][1][2]. Cell 0 receives
        // depth[0] * feat[0] + depth[3] * feat[1]; cell 1 is covered by no interval.
        let mut g = build(&NetConfig::tiny()).unwrap();
        g.tensors = vec![
            Tensor {
                name: "d".into(),
                shape: vec![1, 2, 1, 2],
            },
            Tensor {
                name: "f".into(),
                shape: vec![1, 1, 1, 2],
            },
            Tensor {
                name: "bev".into(),
                shape: vec![1, 1, 1, 2],
            },
        ];
        g.nodes = vec![Node {
            name: "pool".into(),
            stage: crate::graph::Stage::View,
            op: Op::BevPool,
            inputs: vec![0, 1],
            output: 2,
        }];
        g.weights.clear();
        g.constants.clear();
        g.inputs = vec![0, 1];
        g.outputs = vec![2];
        let t = PoolTables {
            cameras: 1,
            depth_bins: 2,
            feat_h: 1,
            feat_w: 2,
            nx: 2,
            ny: 1,
            ranks_depth: vec![0, 3],
            ranks_feat: vec![0, 1],
            ranks_bev: vec![0, 0],
            intervals: vec![Interval {
                start: 0,
                len: 2,
                cell: 0,
            }],
        };
        let w = Weights::default();
        let ex = Executor::new(&g, &w, &t).unwrap();
        let mut inp = BTreeMap::new();
        inp.insert("d".to_string(), vec![0.5, 0.25, 0.5, 0.75]);
        inp.insert("f".to_string(), vec![2.0, 4.0]);
        let out = ex.run(&inp, false).unwrap();
        assert_eq!(out.values["bev"], vec![0.5 * 2.0 + 0.75 * 4.0, 0.0]);
        let mut bad = t.clone();
        bad.nx = 3;
        assert!(Executor::new(&g, &w, &bad).is_err());
    }

    #[test]
    fn tiny_runs_deterministically_with_every_output() {
        let (g, w, t) = tiny();
        let ex = Executor::new(&g, &w, &t).unwrap();
        let seq = Sequence::new();
        let inp = seq.inputs(&g, test_images(&g.config, 0), &EgoPose::default());
        let a = ex.run(&inp, false).unwrap();
        let b = ex.run(&inp, true).unwrap();
        for &o in &g.outputs {
            let name = &g.tensors[o].name;
            let v = &a.values[name];
            assert_eq!(v.len(), g.tensors[o].numel(), "{name}");
            assert!(v.iter().all(|x| x.is_finite()), "{name}");
            assert_eq!(v, &b.values[name], "{name}: two runs differ");
            // The synthetic weights carry the input through to every head (a constant output
            // would make the ONNX comparison vacuous).
            let (lo, hi) = v
                .iter()
                .fold((f32::MAX, f32::MIN), |(l, h), &x| (l.min(x), h.max(x)));
            let mean = v.iter().map(|x| *x as f64).sum::<f64>() / v.len() as f64;
            let sd =
                (v.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / v.len() as f64).sqrt();
            assert!(
                sd > 1e-3 * (lo.abs().max(hi.abs()) as f64),
                "{name} is nearly constant"
            );
        }
        assert!(a.values["bev_curr"].iter().any(|&x| x != 0.0));
        assert!(
            b.values.len() > g.outputs.len() + 50,
            "keep_all keeps intermediates"
        );
        assert!(b.values.contains_key("depth.softmax"));
        let stages: Vec<&str> = a.stage_seconds.iter().map(|s| s.0.as_str()).collect();
        assert_eq!(stages[0], "backbone");
        assert_eq!(*stages.last().unwrap(), "occ");
        // Missing input is an error naming it.
        let mut missing = inp.clone();
        missing.remove("warp_grid.2");
        let e = ex.run(&missing, false).unwrap_err().to_string();
        assert!(e.contains("warp_grid.2"), "{e}");
    }

    #[test]
    fn sequence_fills_missing_history_with_zeros_then_keeps_frames() {
        let (g, w, t) = tiny();
        let ex = Executor::new(&g, &w, &t).unwrap();
        let mut seq = Sequence::new();
        let first = seq.inputs(&g, test_images(&g.config, 0), &EgoPose::default());
        for k in 1..4 {
            assert!(first[&format!("prev_bev.{k}")].iter().all(|&v| v == 0.0));
        }
        let o0 = seq
            .step(&ex, test_images(&g.config, 0), EgoPose::default())
            .unwrap();
        let o1 = seq
            .step(&ex, test_images(&g.config, 1), EgoPose::default())
            .unwrap();
        let inp = seq.inputs(&g, test_images(&g.config, 2), &EgoPose::default());
        assert_eq!(inp["prev_bev.1"], o1.values["bev_curr"]);
        assert_eq!(inp["prev_bev.2"], o0.values["bev_curr"]);
        assert!(inp["prev_bev.3"].iter().all(|&v| v == 0.0));
        // Standing still: the warp is the identity.
        let all = ex.run(&inp, true).unwrap();
        for (a, b) in all.values["temporal.warp.1"].iter().zip(&inp["prev_bev.1"]) {
            assert!((a - b).abs() <= 1e-5 * (1.0 + b.abs()), "{a} vs {b}");
        }
    }
}
