//! The camera-streamed schedule: the INT8 graph of the batched schedule rewritten so that the
//! shared extractor (everything before the BEV pool that works on the `N` cameras as one
//! batch) runs one camera at a time and pools each camera's points into the BEV as soon as its
//! depth and context exist.
//!
//! # What the rewrite does
//!
//! * Every batched tensor (a graph input or an extractor op's output with batch `N`, read or
//!   written by the extractor) becomes `N` tensors of batch 1 with the same quantization; the
//!   image input becomes `N` graph inputs `images.u8.cam{k}` (one per camera buffer, in
//!   camera order), the grids keep their places after them.
//! * The extractor's ops are emitted `N` times, camera after camera, each copy reading and
//!   writing its camera's tensors and sharing the weights, biases, multipliers and tables of
//!   the batched op (no byte of the Weights section is duplicated).
//! * The batched BEV pool becomes one accumulating pool per camera over that camera's points
//!   (the batched tables split by `ranks_feat / (H * W)`, re-indexed to the camera, intervals
//!   rebuilt as runs of equal cell) into an `i32` accumulator, each in place over the previous
//!   one, then one `Requantize` into the int8 BEV with the batched pool's multiplier.
//! * Everything after the pool is unchanged.
//!
//! # Why the outputs are identical
//!
//! Every extractor op computes each image of a batch on its own (convolutions, pools,
//! upsamples, activations, concatenations and the depth softmax never mix images), so camera
//! `k`'s tensors hold the bytes of image `k` of the batched ones. The batched pool sums, per
//! cell and channel, the exact products of its points in `i32` and requantizes once; the
//! streamed pools sum the same products camera by camera into the same `i32` and requantize
//! once: integer addition does not care about order, and no partial sum can leave `i32` when
//! the whole cell's sum does not (the batched tables' `MAX_RUN` bound). So the int8 BEV and
//! every head output are the batched schedule's, byte for byte (`tests/streamed.rs`).
//!
//! # Why it needs less memory
//!
//! Only one camera's extractor activations are live at a time, plus the accumulator
//! (`ny x nx x C` `i32`s) and the camera inputs not yet consumed. The camera images are graph
//! inputs in the arena, copied there by the engine from the caller's buffers (one per camera);
//! each camera's image dies once its normalization has run.

use std::collections::BTreeMap;

use quadbev_core::bev::PoolShape;
use quadbev_core::exec::graph::{Elem, Head};
use quadbev_core::exec::op::{BevPoolOp, OpKind, OpParams};
use quadbev_core::kernels::Nhwc;
use serde::{Deserialize, Serialize};

use super::convert::QuantizedGraph;
use crate::bev::CoreTables;
use crate::blob::graph_writer::{GraphBuilder, OpSpec, TensorSpec};
use crate::{Error, Result};

/// How the shared extractor runs the cameras.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Schedule {
    /// All cameras as one batch through every extractor op, then one BEV pool.
    #[default]
    Batched,
    /// One camera at a time through the extractor, each pooled into an `i32` BEV
    /// accumulator (module doc).
    Streamed,
}

impl Schedule {
    /// The name the CLI and the Meta section use: `batched`, `streamed`.
    pub fn name(self) -> &'static str {
        match self {
            Schedule::Batched => "batched",
            Schedule::Streamed => "streamed",
        }
    }

    /// The schedule named `s`.
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "batched" => Ok(Schedule::Batched),
            "streamed" => Ok(Schedule::Streamed),
            _ => Err(Error::invalid(format!(
                "schedule `{s}`: expected `batched` or `streamed`"
            ))),
        }
    }
}

/// Name of camera `k`'s image input in the streamed graph.
pub fn camera_input_name(k: usize) -> String {
    format!("images.u8.cam{k}")
}

/// `tables` (batched, `cameras = N`) split into one table set per camera (`cameras = 1`, ranks
/// relative to the camera), each sorted by cell as the batched ones are.
pub fn split_tables_by_camera(tables: &CoreTables) -> Result<Vec<CoreTables>> {
    let s = tables.shape;
    let hw = s.feat_h * s.feat_w;
    let hwd = hw * s.depth_bins;
    let one = PoolShape { cameras: 1, ..s };
    let mut out: Vec<CoreTables> = (0..s.cameras)
        .map(|_| CoreTables {
            shape: one,
            ranks_depth: Vec::new(),
            ranks_feat: Vec::new(),
            interval_starts: Vec::new(),
            interval_lens: Vec::new(),
            interval_cells: Vec::new(),
        })
        .collect();
    let intervals = tables
        .interval_starts
        .iter()
        .zip(&tables.interval_lens)
        .zip(&tables.interval_cells);
    for ((&start, &len), &cell) in intervals {
        let (a, b) = (start as usize, start as usize + len as usize);
        let (Some(rd), Some(rf)) = (tables.ranks_depth.get(a..b), tables.ranks_feat.get(a..b))
        else {
            return Err(Error::invalid("pool tables: interval past the points"));
        };
        for (&d, &f) in rd.iter().zip(rf) {
            let cam = f as usize / hw;
            let t = out
                .get_mut(cam)
                .ok_or_else(|| Error::invalid("pool tables: ranks_feat past the cameras"))?;
            let kept = t.ranks_depth.len();
            let new_run = t.interval_cells.last() != Some(&cell);
            let full_run = t.interval_lens.last() == Some(&u16::MAX);
            if new_run || full_run {
                if !new_run {
                    return Err(Error::invalid("pool tables: interval too long to split"));
                }
                let start = u32::try_from(kept)
                    .map_err(|_| Error::invalid("pool tables: too many points"))?;
                t.interval_starts.push(start);
                t.interval_lens.push(0);
                t.interval_cells.push(cell);
            }
            if let Some(l) = t.interval_lens.last_mut() {
                *l += 1;
            }
            t.ranks_depth.push(d - (cam * hwd) as u32);
            t.ranks_feat.push(f - (cam * hw) as u16);
        }
    }
    Ok(out)
}

/// The streamed form of the batched INT8 graph `q` (module doc). `tables` are the batched
/// pool's tables in the core layout (the ones `q`'s BEV pool was built from).
///
/// The extractor's first ops run camera after camera (camera-major), where six cameras'
/// activations would be the peak; its last ops, on small feature maps with large weights,
/// run layer after layer, each layer's six per-camera copies back to back (layer-major), so
/// the engine packs their weights once ([`quadbev_core::kernels::conv_dispatch::ConvWeights::packed_before`])
/// as the batched schedule does. The split is the earliest op from which layer-major order
/// does not raise the schedule's lower bound (peak of live bytes) above the all
/// camera-major one: a binary search over [`stream_cameras_split`].
pub fn stream_cameras(q: &QuantizedGraph, tables: &CoreTables) -> Result<QuantizedGraph> {
    let pool = bev_pool_index(q)?;
    let bound = |g: &QuantizedGraph| -> Result<usize> {
        let tensors = g.builder.problem_tensors();
        let pools = [memory_plan::Pool {
            capacity: usize::MAX,
        }];
        memory_plan::lower_bound(&memory_plan::Problem {
            tensors: &tensors,
            pools: &pools,
        })
        .map_err(|e| Error::invalid(format!("streamed schedule: lower bound: {e}")))
    };
    // The search looks at shapes and lifetimes only: candidates are built from the graph
    // without its data sections (no copy of the weights per candidate).
    let b = &q.builder;
    let shapes = QuantizedGraph {
        builder: GraphBuilder {
            tensors: b.tensors.clone(),
            ops: b.ops.clone(),
            inputs: b.inputs.clone(),
            outputs: b.outputs.clone(),
            carries: b.carries.clone(),
            ..settings_of(b)
        },
        tensor_of: q.tensor_of.clone(),
        quant: q.quant.clone(),
        names: q.names.clone(),
        inputs: q.inputs.clone(),
        outputs: q.outputs.clone(),
        bev_curr: q.bev_curr,
        op_stages: q.op_stages.clone(),
        channel_gains: q.channel_gains.clone(),
    };
    let want = bound(&stream_cameras_split(&shapes, tables, pool)?)?;
    // Smallest split whose bound is the all camera-major one (more layer-major ops can only
    // keep more cameras' tensors live at once, so the bound grows as the split moves down).
    let (mut lo, mut hi, mut best) = (0usize, pool, pool);
    while lo < hi {
        let mid = lo + (hi - lo) / 2;
        if bound(&stream_cameras_split(&shapes, tables, mid)?)? <= want {
            (best, hi) = (mid, mid);
        } else {
            lo = mid + 1;
        }
    }
    stream_cameras_split(q, tables, best)
}

/// `b`'s settings (rounding, band rows, alignment), with no graph and no data.
fn settings_of(b: &GraphBuilder) -> GraphBuilder {
    GraphBuilder {
        rounding: b.rounding,
        band_rows: b.band_rows,
        align: b.align,
        ..GraphBuilder::new()
    }
}

/// `b`'s data sections and settings, with an empty graph.
fn data_of(b: &GraphBuilder) -> GraphBuilder {
    GraphBuilder {
        weights: b.weights.clone(),
        biases: b.biases.clone(),
        quant: b.quant.clone(),
        luts: b.luts.clone(),
        resample: b.resample.clone(),
        ..settings_of(b)
    }
}

/// The index of the graph's one BEV pool.
fn bev_pool_index(q: &QuantizedGraph) -> Result<usize> {
    let b = &q.builder;
    let pools: Vec<usize> = (0..b.ops.len())
        .filter(|&k| b.ops[k].kind() == OpKind::BevPool)
        .collect();
    match pools.as_slice() {
        &[pool] => Ok(pool),
        _ => Err(Error::invalid(
            "streamed schedule: the graph needs exactly one BEV pool",
        )),
    }
}

/// [`stream_cameras`] with the extractor's ops before `split` camera-major (each camera's
/// BEV pool right after its last op when `split` is the whole extractor) and the rest
/// layer-major (then the cameras' pools after the last extractor op).
pub fn stream_cameras_split(
    q: &QuantizedGraph,
    tables: &CoreTables,
    split: usize,
) -> Result<QuantizedGraph> {
    let b = &q.builder;
    let bad = |what: &str| Error::invalid(format!("streamed schedule: {what}"));
    let pool = bev_pool_index(q)?;
    let split = split.min(pool);
    let pool_op = b.ops[pool].clone();
    let (depth, feat) = match pool_op.inputs.as_slice() {
        [d, f] => (*d, *f),
        _ => return Err(bad("the BEV pool needs two inputs")),
    };
    let cams = b.tensors[depth].shape.n;
    if cams != tables.shape.cameras || cams == 0 {
        return Err(bad(
            "the BEV pool's depth batch differs from its tables' cameras",
        ));
    }
    // The extractor: every op before the pool; each must work on the N-camera batch.
    let mut batched = vec![false; b.tensors.len()];
    for (k, op) in b.ops[..pool].iter().enumerate() {
        let all = op.inputs.iter().chain([&op.output]);
        if op.head != Head::Shared || all.clone().any(|&t| b.tensors[t].shape.n != cams) {
            return Err(bad(&format!(
                "op {k} ({}) before the BEV pool is not a per-camera op on the {cams}-camera batch",
                op.kind().name()
            )));
        }
        for &t in all {
            if b.tensors[t].persistent {
                return Err(bad(&format!(
                    "op {k} touches the history before the BEV pool"
                )));
            }
            batched[t] = true;
        }
    }
    if !batched[depth] || !batched[feat] {
        return Err(bad(
            "the BEV pool's inputs are not written by the extractor",
        ));
    }
    for (k, op) in b.ops[pool + 1..].iter().enumerate() {
        if op.inputs.iter().any(|&t| batched[t]) {
            return Err(bad(&format!(
                "op {} after the BEV pool reads a camera-batched tensor",
                pool + 1 + k
            )));
        }
    }
    if b.outputs.iter().any(|&t| batched[t]) || b.carries.iter().any(|&(_, s)| batched[s]) {
        return Err(bad("a head output or carry source is camera-batched"));
    }

    // Tensors: each batched one becomes N of batch 1, in place of the original.
    // The data sections carry over (every op keeps its references); the graph is rebuilt.
    let mut nb = GraphBuilder {
        tensors: Vec::new(),
        ops: Vec::new(),
        inputs: Vec::new(),
        outputs: Vec::new(),
        carries: Vec::new(),
        bev_tables: Vec::new(),
        ..data_of(b)
    };
    let mut names = Vec::new();
    let mut plain: Vec<usize> = vec![usize::MAX; b.tensors.len()];
    let mut per_cam: Vec<Vec<usize>> = vec![Vec::new(); b.tensors.len()];
    for (i, s) in b.tensors.iter().enumerate() {
        let name = q.names.get(i).cloned().unwrap_or_else(|| format!("t{i}"));
        if batched[i] {
            for cam in 0..cams {
                per_cam[i].push(nb.tensor_spec(TensorSpec {
                    shape: Nhwc { n: 1, ..s.shape },
                    ..*s
                }));
                names.push(format!("{name}.cam{cam}"));
            }
        } else {
            plain[i] = nb.tensor_spec(*s);
            names.push(name);
        }
    }
    let map = |i: usize, cam: Option<usize>| -> usize {
        match cam {
            Some(c) if batched[i] => per_cam[i][c],
            _ => plain[i],
        }
    };
    // The accumulators: i32 at the depth scale times the feature scale, zero point 0.
    let y = &b.tensors[pool_op.output];
    let acc_spec = TensorSpec {
        shape: y.shape,
        elem: Elem::I32,
        scale: b.tensors[depth].scale * b.tensors[feat].scale,
        zero_point: 0,
        persistent: false,
        external: false,
    };
    let accs: Vec<usize> = (0..cams)
        .map(|cam| {
            names.push(format!("bev_pool.acc.cam{cam}"));
            nb.tensor_spec(acc_spec)
        })
        .collect();

    // Inputs: a batched one becomes one input per camera.
    let mut inputs = Vec::new();
    for (k, &i) in b.inputs.iter().enumerate() {
        if batched[i] {
            for cam in 0..cams {
                let t = map(i, Some(cam));
                nb.input(t);
                inputs.push((camera_input_name(cam), t));
            }
        } else {
            let name = q.inputs.get(k).map_or("input", |(n, _)| n.as_str());
            nb.input(plain[i]);
            inputs.push((name.to_string(), plain[i]));
        }
    }

    // Ops: the extractor per camera, each camera's pool right after it, the requantization,
    // then the rest.
    let per_camera = split_tables_by_camera(tables)?;
    let mut stages = Vec::new();
    let stage = |k: usize| q.op_stages.get(k).cloned().unwrap_or_default();
    let emit = |nb: &mut GraphBuilder, stages: &mut Vec<String>, k: usize, cam: usize| {
        let op = &b.ops[k];
        nb.ops.push(OpSpec {
            inputs: op.inputs.iter().map(|&i| map(i, Some(cam))).collect(),
            output: map(op.output, Some(cam)),
            ..op.clone()
        });
        stages.push(stage(k));
    };
    // Camera `cam`'s accumulating pool over its share of the tables, in place over the
    // previous camera's accumulator.
    let push_pool = |nb: &mut GraphBuilder, stages: &mut Vec<String>, cam: usize| -> Result<()> {
        let t = per_camera
            .get(cam)
            .ok_or_else(|| bad("no tables for a camera"))?;
        while !nb.bev_tables.len().is_multiple_of(4) {
            nb.bev_tables.push(0);
        }
        let bytes = t.to_le_bytes();
        let aux = (nb.bev_tables.len(), bytes.len());
        nb.bev_tables.extend_from_slice(&bytes);
        let mut pool_inputs = vec![map(depth, Some(cam)), map(feat, Some(cam))];
        if cam > 0 {
            pool_inputs.push(accs[cam - 1]);
        }
        nb.ops.push(OpSpec {
            head: pool_op.head,
            inputs: pool_inputs,
            output: accs[cam],
            params: OpParams::BevPool(BevPoolOp {
                kept: t.ranks_depth.len(),
                intervals: t.interval_starts.len(),
                accumulate: true,
            }),
            weights: (0, 0),
            bias: (0, 0),
            quant: (0, 0),
            aux,
        });
        stages.push(stage(pool));
        Ok(())
    };
    let layer_major = split < pool;
    for cam in 0..cams {
        for k in 0..split {
            emit(&mut nb, &mut stages, k, cam);
        }
        if !layer_major {
            push_pool(&mut nb, &mut stages, cam)?;
        }
    }
    if layer_major {
        for k in split..pool {
            for cam in 0..cams {
                emit(&mut nb, &mut stages, k, cam);
            }
        }
        for cam in 0..cams {
            push_pool(&mut nb, &mut stages, cam)?;
        }
    }
    nb.ops.push(OpSpec {
        head: pool_op.head,
        inputs: vec![accs[cams - 1]],
        output: map(pool_op.output, None),
        params: OpParams::Requantize,
        weights: (0, 0),
        bias: (0, 0),
        quant: pool_op.quant,
        aux: (0, 0),
    });
    stages.push(stage(pool));
    for (k, op) in b.ops.iter().enumerate().skip(pool + 1) {
        nb.ops.push(OpSpec {
            inputs: op.inputs.iter().map(|&i| map(i, None)).collect(),
            output: map(op.output, None),
            ..op.clone()
        });
        stages.push(stage(k));
    }
    for &o in &b.outputs {
        nb.output(plain[o]);
    }
    for &(d, s) in &b.carries {
        nb.carry(plain[d], plain[s]);
    }

    let remap_list = |v: &[(String, usize)]| -> Vec<(String, usize)> {
        v.iter().map(|(n, t)| (n.clone(), plain[*t])).collect()
    };
    let mut gains = BTreeMap::new();
    for (t, g) in &q.channel_gains {
        if batched[*t] {
            for &c in &per_cam[*t] {
                gains.insert(c, g.clone());
            }
        } else {
            gains.insert(plain[*t], g.clone());
        }
    }
    Ok(QuantizedGraph {
        builder: nb,
        tensor_of: q
            .tensor_of
            .iter()
            .map(|t| t.filter(|&t| !batched[t]).map(|t| plain[t]))
            .collect(),
        quant: q.quant.clone(),
        names,
        inputs,
        outputs: remap_list(&q.outputs),
        bev_curr: plain[q.bev_curr],
        op_stages: stages,
        channel_gains: gains,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two cameras, 1 x 2 feature pixels each, 2 depth bins, 2 x 2 cells. Points (camera,
    /// pixel, bin -> cell), sorted by cell: cell 0: (1, 0, 1); cell 3: (0, 1, 0), (1, 1, 1),
    /// (0, 0, 1).
    fn two_camera_tables() -> CoreTables {
        let shape = PoolShape {
            cameras: 2,
            depth_bins: 2,
            feat_h: 1,
            feat_w: 2,
            nx: 2,
            ny: 2,
        };
        // ranks_feat = cam * 2 + pixel; ranks_depth = ranks_feat * 2 + bin.
        CoreTables {
            shape,
            ranks_depth: vec![5, 2, 7, 1],
            ranks_feat: vec![2, 1, 3, 0],
            interval_starts: vec![0, 1],
            interval_lens: vec![1, 3],
            interval_cells: vec![0, 3],
        }
    }

    #[test]
    fn tables_split_by_camera_keep_every_point_once_relative_to_its_camera() {
        let t = two_camera_tables();
        let s = split_tables_by_camera(&t).unwrap();
        assert_eq!(s.len(), 2);
        // Camera 0: cell 3 gets (pixel 1, bin 0) and (pixel 0, bin 1).
        assert_eq!(s[0].ranks_depth, vec![2, 1]);
        assert_eq!(s[0].ranks_feat, vec![1, 0]);
        assert_eq!(
            (s[0].interval_starts.clone(), s[0].interval_lens.clone()),
            (vec![0], vec![2])
        );
        assert_eq!(s[0].interval_cells, vec![3]);
        // Camera 1: cell 0 gets (pixel 0, bin 1), cell 3 (pixel 1, bin 1).
        assert_eq!(s[1].ranks_depth, vec![1, 3]);
        assert_eq!(s[1].ranks_feat, vec![0, 1]);
        assert_eq!(s[1].interval_starts, vec![0, 1]);
        assert_eq!(s[1].interval_lens, vec![1, 1]);
        assert_eq!(s[1].interval_cells, vec![0, 3]);
        for c in &s {
            assert_eq!(c.shape.cameras, 1);
            c.as_ref().validate(c.shape).unwrap();
        }
    }

    #[test]
    fn schedule_names_round_trip() {
        for s in [Schedule::Batched, Schedule::Streamed] {
            assert_eq!(Schedule::parse(s.name()).unwrap(), s);
        }
        assert!(Schedule::parse("camera").is_err());
    }
}
