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
    /// Checks that the weights and tables fit the graph.
    pub fn new(graph: &'a Graph, weights: &'a Weights, tables: &'a PoolTables) -> Result<Self> {
        weights.check(graph)?;
        let c = &graph.config;
        let (fh, fw) = (c.image_h / 16, c.image_w / 16);
        let want = (c.cameras, c.depth.count(), fh, fw, c.bev.nx(), c.bev.ny());
        let got = (tables.cameras, tables.depth_bins, tables.feat_h, tables.feat_w, tables.nx, tables.ny);
        if want != got {
            return Err(Error::invalid(format!(
                "pool tables (cameras, depth bins, feat h, feat w, nx, ny) = {got:?}, graph needs {want:?}"
            )));
        }
        Ok(Executor { graph, weights, tables })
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
            let v = self.eval(node, &vals).map_err(|e| Error::invalid(format!("node `{}`: {e}", node.name)))?;
            if v.len() != g.tensors[node.output].numel() {
                return Err(Error::invalid(format!("node `{}`: output size does not match its shape", node.name)));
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
                Some((s, acc)) if *s == node.stage => *acc += dt,
                _ => out.stage_seconds.push((node.stage.clone(), dt)),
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
            let t = *node.inputs.get(k).ok_or_else(|| Error::invalid("missing input"))?;
            vals.get(&t).ok_or_else(|| Error::invalid(format!("tensor `{}` not computed", g.tensors[t].name)))
        };
        let shape = |k: usize| g.tensors[node.inputs[k]].shape.clone();
        let s0 = shape(0);
        let plane = |s: &[usize]| s[2..].iter().product::<usize>();
        match &node.op {
            Op::Conv2d(c) => {
                let w = self.weights.get(&c.weight, &g.weight(&c.weight).map(|w| w.shape.clone()).unwrap_or_default())?;
                let b = self.weights.get(&c.bias, &[c.out_ch])?;
                Ok(ops::conv2d::conv2d(input(0)?, s0[0], s0[2], s0[3], c, w, b)?.0)
            }
            Op::ConvTranspose2d(c) => {
                let w = self.weights.get(&c.weight, &g.weight(&c.weight).map(|w| w.shape.clone()).unwrap_or_default())?;
                let b = self.weights.get(&c.bias, &[c.out_ch])?;
                Ok(ops::conv_transpose2d::conv_transpose2d(input(0)?, s0[0], s0[2], s0[3], c, w, b)?.0)
            }
            Op::Linear { in_f, out_f, weight, bias } => {
                let w = self.weights.get(weight, &[*out_f, *in_f])?;
                let b = self.weights.get(bias, &[*out_f])?;
                ops::linear::linear(input(0)?, s0[0], *in_f, plane(&s0), *out_f, w, b)
            }
            Op::Act(a) => {
                let mut v = input(0)?.clone();
                ops::activation::activation(*a, &mut v);
                Ok(v)
            }
            Op::MaxPool { kernel, stride, padding } => {
                Ok(ops::pool::max_pool(input(0)?, s0[0] * s0[1], s0[2], s0[3], *kernel, *stride, *padding)?.0)
            }
            Op::AvgPool { kernel, stride, padding } => {
                Ok(ops::pool::avg_pool(input(0)?, s0[0] * s0[1], s0[2], s0[3], *kernel, *stride, *padding)?.0)
            }
            Op::Add => ops::eltwise::add(input(0)?, input(1)?),
            Op::Concat => {
                let mut parts = Vec::with_capacity(node.inputs.len());
                for k in 0..node.inputs.len() {
                    parts.push((input(k)?.as_slice(), shape(k)[1]));
                }
                ops::eltwise::concat(&parts, s0[0], plane(&s0))
            }
            Op::Upsample { scale, mode } => ops::upsample::upsample(input(0)?, s0[0] * s0[1], s0[2], s0[3], *scale, *mode),
            Op::GridSample { align_corners } => {
                let gs = shape(1);
                if s0[0] != 1 || gs[0] != 1 || gs[3] != 2 {
                    return Err(Error::invalid("grid sample: batch 1 and a [1][Ho][Wo][2] grid expected"));
                }
                ops::grid_sample::grid_sample(input(0)?, s0[1], s0[2], s0[3], input(1)?, gs[1], gs[2], *align_corners)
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
        Sequence { history: VecDeque::new() }
    }

    /// The graph inputs for a frame with `images` at ego pose `pose`.
    pub fn inputs(&self, graph: &Graph, images: Vec<f32>, pose: &EgoPose) -> BTreeMap<String, Vec<f32>> {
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
    pub fn step(&mut self, exec: &Executor<'_>, images: Vec<f32>, pose: EgoPose) -> Result<RunOutput> {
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
