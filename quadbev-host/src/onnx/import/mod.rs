//! ONNX import: a model file into the float graph ([`Graph`]), its [`Weights`] and its BEV
//! pooling tables, so the float reference, calibration, quantizer, blob and validation run on
//! it as on a built-in preset.
//!
//! How: the file is parsed with the shared schema ([`super::schema`]); the default-domain
//! opset must be 13 to 18, every graph input a float tensor of fixed shape. Nodes that no graph
//! output depends on are dropped; the rest are visited in file order (ONNX requires a
//! topological order; a node reading a value not yet produced is an error). A node whose
//! inputs are all constants is folded ([`fold`]); the others are lowered onto the float
//! graph's ops ([`lower`]), the multi-node forms (the BEV pool, PyTorch's `nn.Linear` and
//! `softplus`) through [`pattern`]. Each
//! refusal names the node, its op type and the attribute or form, and says what is supported.
//!
//! The model's interface is the built-in network's for the config it is imported with: the
//! same input and output names and shapes as [`crate::graph::build`] gives for it (images,
//! history, `bev_curr` and the head outputs the decoders read; a file with other names maps
//! them in the config's heads interface, [`crate::graph::heads`]), checked after lowering, so the
//! decoders, the scene renderer and the firmware take an imported model without model-specific
//! code.
//!
//! Stages: a node that only head H's outputs depend on is in H's stage; every other node
//! takes the stage its weight's or its own name starts with (`backbone.stem.0.weight`,
//! `backbone.x` or `/backbone/x/Conv`), else the latest stage of its inputs.

pub mod channel_ops;
pub mod fold;
pub mod lower;
pub mod node;
pub mod pattern;

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::Path;

use protobuf::Message;

use super::schema::{read_tensor, static_shape, ModelProto};
use crate::bev::PoolTables;
use crate::graph::{Graph, NetConfig, Stage, Tensor, TensorId, Weight};
use crate::limits::{MAX_ONNX_FILE_BYTES, MAX_ONNX_NODES};
use crate::weights::Weights;
use crate::{Error, Result};
use fold::Const;
use node::OnnxNode;

/// The default-domain opsets the importer reads (the `torch.onnx.export` range it lowers).
pub const OPSETS: std::ops::RangeInclusive<i64> = 13..=18;

/// An imported model.
#[derive(Clone, Debug)]
pub struct Imported {
    /// The float graph (its `config` is the one it was imported with).
    pub graph: Graph,
    /// Its weights, by the ONNX initializer names (folded batch norms get new names).
    pub weights: Weights,
    /// The pooling tables, from the BEV pool's rank initializers.
    pub tables: PoolTables,
}

/// What an ONNX value is during lowering.
#[derive(Clone, Debug)]
pub enum Val {
    /// A constant.
    Const(Const),
    /// A tensor of the float graph.
    Act(TensorId),
    /// `Sigmoid(x)` read only by the `Mul(x, Sigmoid(x))` that makes it a SiLU.
    SigmoidOf(TensorId),
    /// A step of a multi-node form (see [`pattern`]).
    Pattern(Box<pattern::Pattern>),
}

/// The lowering state.
pub struct Ctx {
    /// The graph being built.
    pub graph: Graph,
    /// Its weights.
    pub weights: Weights,
    /// ONNX value name -> value.
    pub env: HashMap<String, Val>,
    /// ONNX value name -> number of live nodes reading it (graph outputs count one more).
    pub readers: HashMap<String, usize>,
    /// The pooling tables, once the BEV pool is lowered.
    pub tables: Option<PoolTables>,
}

impl Ctx {
    /// Adds a float-graph tensor.
    pub fn tensor(&mut self, name: &str, shape: Vec<usize>) -> TensorId {
        self.graph.tensors.push(Tensor {
            name: name.to_string(),
            shape,
        });
        self.graph.tensors.len() - 1
    }

    /// Shape of a float-graph tensor.
    pub fn shape(&self, t: TensorId) -> &[usize] {
        &self.graph.tensors[t].shape
    }

    /// Adds a weight tensor under `name` (an error if the name holds different values).
    pub fn weight(&mut self, name: &str, shape: Vec<usize>, data: Vec<f32>) -> Result<String> {
        use crate::weights::WeightTensor;
        match self.weights.tensors.get(name) {
            Some(w) if w.shape == shape && w.data == data => {}
            Some(_) => {
                return Err(Error::invalid(format!(
                    "ONNX: weight name `{name}` is used for two different tensors"
                )))
            }
            None => {
                self.weights
                    .tensors
                    .insert(name.to_string(), WeightTensor { shape, data });
            }
        }
        Ok(name.to_string())
    }

    /// How many live nodes read `name`.
    pub fn readers_of(&self, name: &str) -> usize {
        self.readers.get(name).copied().unwrap_or(0)
    }
}

/// Reads an ONNX file (at most [`MAX_ONNX_FILE_BYTES`]) and imports it for `config`.
pub fn import_file(path: &Path, config: &NetConfig) -> Result<Imported> {
    let bytes = crate::limits::read_bounded(path, MAX_ONNX_FILE_BYTES)?;
    import(&bytes, config).map_err(|e| match e {
        Error::Invalid(m) => Error::format(path.display().to_string(), m),
        other => other,
    })
}

/// Imports the ONNX model `bytes` for `config`: [`import_graph`], then the model must hold
/// the BEV pool and the interface of `config`'s network, within the engine's limits.
pub fn import(bytes: &[u8], config: &NetConfig) -> Result<Imported> {
    let ImportedGraph {
        mut graph,
        weights,
        tables,
    } = import_graph(bytes, config)?;
    let tables = tables.ok_or_else(|| Error::invalid("ONNX: the model has no BEV pool"))?;
    check_interface(&mut graph, config)?;
    crate::limits::check_graph(&graph)?;
    Ok(Imported {
        graph,
        weights,
        tables,
    })
}

/// A lowered ONNX graph, before the checks that make it a QuadBEV model.
#[derive(Clone, Debug)]
pub struct ImportedGraph {
    /// The float graph, inputs and outputs in the file's order.
    pub graph: Graph,
    /// Its weights.
    pub weights: Weights,
    /// The pooling tables, if the graph has a BEV pool.
    pub tables: Option<PoolTables>,
}

/// Parses, folds and lowers the ONNX model `bytes` (any interface; `config` is recorded in the
/// graph).
pub fn import_graph(bytes: &[u8], config: &NetConfig) -> Result<ImportedGraph> {
    let model = ModelProto::parse_from_bytes(bytes)
        .map_err(|e| Error::invalid(format!("not an ONNX model: {e}")))?;
    check_opsets(&model)?;
    let g = model
        .graph
        .as_ref()
        .ok_or_else(|| Error::invalid("ONNX: the model has no graph"))?;
    if g.node.len() > MAX_ONNX_NODES {
        return Err(Error::invalid(format!(
            "ONNX: {} nodes; at most {MAX_ONNX_NODES} are imported",
            g.node.len()
        )));
    }
    if !g.sparse_initializer.is_empty() {
        return Err(Error::invalid(
            "ONNX: sparse initializers are not supported",
        ));
    }
    let mut ctx = Ctx {
        graph: Graph::empty(config.clone()),
        weights: Weights::default(),
        env: HashMap::new(),
        readers: HashMap::new(),
        tables: None,
    };
    for t in &g.initializer {
        let (dims, data) = read_tensor(t).map_err(|e| Error::invalid(format!("ONNX: {e}")))?;
        ctx.env
            .insert(t.name.clone(), Val::Const(Const { dims, data }));
    }
    for v in &g.input {
        if ctx.env.contains_key(&v.name) {
            continue; // an initializer listed as an input (IR < 4)
        }
        let shape = static_shape(v).map_err(|e| Error::invalid(format!("ONNX: {e}")))?;
        let t = ctx.tensor(config.heads.input_name(&v.name), shape);
        ctx.graph.inputs.push(t);
        ctx.env.insert(v.name.clone(), Val::Act(t));
    }
    check_renames(g, config)?;
    let live = live_nodes(g)?;
    for &i in &live {
        for name in g.node[i].input.iter().filter(|s| !s.is_empty()) {
            *ctx.readers.entry(name.clone()).or_default() += 1;
        }
    }
    for o in &g.output {
        *ctx.readers.entry(o.name.clone()).or_default() += 1;
    }
    for &i in &live {
        let node = OnnxNode::new(&g.node[i]);
        visit(&mut ctx, &node, &g.node, &live)?;
    }
    for o in &g.output {
        let t = match ctx.env.get(&o.name) {
            Some(Val::Act(t)) => *t,
            Some(_) => {
                return Err(Error::invalid(format!(
                    "ONNX: graph output `{}` is a constant or an unfinished pattern, not a computed tensor",
                    o.name
                )))
            }
            None => {
                return Err(Error::invalid(format!(
                    "ONNX: graph output `{}` is not produced by any node",
                    o.name
                )))
            }
        };
        let want = static_shape(o).map_err(|e| Error::invalid(format!("ONNX: {e}")))?;
        if ctx.graph.tensors[t].shape != want {
            return Err(Error::invalid(format!(
                "ONNX: graph output `{}` is declared {want:?} but computes {:?}",
                o.name, ctx.graph.tensors[t].shape
            )));
        }
        // The output keeps its ONNX name (an Identity may have renamed it), or takes the one
        // the heads interface gives it.
        ctx.graph.tensors[t].name = config.heads.output_name(&o.name).to_string();
        ctx.graph.outputs.push(t);
    }
    let Ctx {
        mut graph,
        weights,
        tables,
        ..
    } = ctx;
    prune(&mut graph);
    assign_stages(&mut graph);
    graph.weights = node_weights(&graph, &weights)?;
    let weights = Weights {
        tensors: graph
            .weights
            .iter()
            .filter_map(|w| {
                weights
                    .tensors
                    .get(&w.name)
                    .map(|t| (w.name.clone(), t.clone()))
            })
            .collect::<BTreeMap<_, _>>(),
    };
    Ok(ImportedGraph {
        graph,
        weights,
        tables,
    })
}

/// Every name the heads interface renames is an input or output of the file (a typo is an
/// error, not a silently kept name).
fn check_renames(g: &onnx_ir::GraphProto, config: &NetConfig) -> Result<()> {
    for (table, map, names) in [
        ("inputs", &config.heads.inputs, &g.input),
        ("outputs", &config.heads.outputs, &g.output),
    ] {
        for from in map.keys() {
            if !names.iter().any(|v| &v.name == from) {
                let have: Vec<&str> = names.iter().map(|v| v.name.as_str()).collect();
                return Err(Error::invalid(format!(
                    "heads: [{table}] renames `{from}`, which is not one of the ONNX model's {table} ({})",
                    have.join(", ")
                )));
            }
        }
    }
    Ok(())
}

fn check_opsets(model: &ModelProto) -> Result<()> {
    let mut default = None;
    for op in &model.opset_import {
        match op.domain.as_str() {
            "" | "ai.onnx" => default = Some(op.version),
            _ => {}
        }
    }
    match default {
        Some(v) if OPSETS.contains(&v) => Ok(()),
        Some(v) => Err(Error::invalid(format!(
            "ONNX: opset {v} is not supported (opsets {} to {} are; torch.onnx.export(..., opset_version=17))",
            OPSETS.start(),
            OPSETS.end()
        ))),
        None => Err(Error::invalid("ONNX: the model imports no default-domain opset")),
    }
}

/// Indices of the nodes some graph output depends on, in file order; each node's output names
/// must be unique.
fn live_nodes(g: &onnx_ir::GraphProto) -> Result<Vec<usize>> {
    let mut producer: HashMap<&str, usize> = HashMap::new();
    for (i, n) in g.node.iter().enumerate() {
        for o in n.output.iter().filter(|s| !s.is_empty()) {
            if producer.insert(o.as_str(), i).is_some() {
                return Err(Error::invalid(format!(
                    "ONNX: value `{o}` is produced twice"
                )));
            }
        }
    }
    let mut live = vec![false; g.node.len()];
    let mut stack: Vec<usize> = g
        .output
        .iter()
        .filter_map(|o| producer.get(o.name.as_str()).copied())
        .collect();
    while let Some(i) = stack.pop() {
        if std::mem::replace(&mut live[i], true) {
            continue;
        }
        for name in &g.node[i].input {
            if let Some(&p) = producer.get(name.as_str()) {
                stack.push(p);
            }
        }
    }
    Ok((0..g.node.len()).filter(|&i| live[i]).collect())
}

fn visit(
    ctx: &mut Ctx,
    node: &OnnxNode<'_>,
    all: &[onnx_ir::NodeProto],
    live: &[usize],
) -> Result<()> {
    let custom = node.proto.domain == pattern::CUSTOM_DOMAIN;
    if custom && node.op() != "BevPool" {
        return Err(node.error(format!(
            "the `{}` domain has one op, BevPool",
            pattern::CUSTOM_DOMAIN
        )));
    }
    if !custom && !matches!(node.proto.domain.as_str(), "" | "ai.onnx") {
        return Err(node.error(format!(
            "domain `{}` is not supported (the standard ONNX domain is, and `{}` for BevPool)",
            node.proto.domain,
            pattern::CUSTOM_DOMAIN
        )));
    }
    let mut inputs: Vec<Option<Val>> = Vec::with_capacity(node.proto.input.len());
    for name in &node.proto.input {
        if name.is_empty() {
            inputs.push(None);
            continue;
        }
        let v = ctx.env.get(name).cloned().ok_or_else(|| {
            node.error(format!(
                "reads `{name}`, which no earlier node produces (is the graph topologically sorted?)"
            ))
        })?;
        inputs.push(Some(v));
    }
    if node.op() == "Split" && !custom && matches!(inputs.first(), Some(Some(Val::Act(_)))) {
        for (name, v) in channel_ops::split(ctx, node, &inputs)? {
            ctx.env.insert(name, v);
        }
        return Ok(());
    }
    let out = node.output()?;
    let consts: Option<Vec<Option<&Const>>> = inputs
        .iter()
        .map(|v| match v {
            None => Some(None),
            Some(Val::Const(c)) => Some(Some(c)),
            Some(_) => None,
        })
        .collect();
    if let Some(consts) = consts {
        if let Some(c) = fold::fold(node, &consts)? {
            ctx.env.insert(out.to_string(), Val::Const(c));
            return Ok(());
        }
    }
    let v = if custom {
        pattern::custom_bev_pool(ctx, node, &inputs)?
    } else {
        lower::lower(ctx, node, &inputs, |name| readers_are(all, live, name))?
    };
    ctx.env.insert(out.to_string(), v);
    Ok(())
}

/// The op types of the live nodes reading `name`, with their other inputs.
fn readers_are<'a>(
    all: &'a [onnx_ir::NodeProto],
    live: &[usize],
    name: &str,
) -> Vec<&'a onnx_ir::NodeProto> {
    live.iter()
        .map(|&i| &all[i])
        .filter(|n| n.input.iter().any(|s| s == name))
        .collect()
}

/// Drops the graph nodes no output depends on (patterns leave their helpers behind).
fn prune(g: &mut Graph) {
    let mut needed: HashSet<TensorId> = g.outputs.iter().copied().collect();
    let mut keep = vec![false; g.nodes.len()];
    for (i, n) in g.nodes.iter().enumerate().rev() {
        if needed.contains(&n.output) {
            keep[i] = true;
            needed.extend(n.inputs.iter().copied());
        }
    }
    let mut k = keep.iter();
    g.nodes.retain(|_| *k.next().unwrap_or(&false));
    g.constants.retain(|c| needed.contains(&c.tensor));
    // Tensors are renumbered so that none is left unused.
    let mut used: Vec<bool> = vec![false; g.tensors.len()];
    for &t in g.inputs.iter().chain(&g.outputs) {
        used[t] = true;
    }
    for c in &g.constants {
        used[c.tensor] = true;
    }
    for n in &g.nodes {
        used[n.output] = true;
        for &t in &n.inputs {
            used[t] = true;
        }
    }
    let mut map = vec![usize::MAX; g.tensors.len()];
    let mut tensors = Vec::new();
    for (i, t) in g.tensors.iter().enumerate() {
        if used[i] {
            map[i] = tensors.len();
            tensors.push(t.clone());
        }
    }
    g.tensors = tensors;
    for t in g.inputs.iter_mut().chain(g.outputs.iter_mut()) {
        *t = map[*t];
    }
    for c in &mut g.constants {
        c.tensor = map[c.tensor];
    }
    for n in &mut g.nodes {
        n.output = map[n.output];
        for t in &mut n.inputs {
            *t = map[*t];
        }
    }
}

/// The head an output name belongs to (`det.heatmap` -> Det), if any.
fn head_of(name: &str) -> Option<Stage> {
    [Stage::Det, Stage::Map, Stage::Lane, Stage::Occ]
        .into_iter()
        .find(|s| name.starts_with(&format!("{}.", s.name())))
}

/// The stage a node's name starts with (`backbone.stage1.cv1`, `/backbone/stage1/cv1/Conv`).
fn stage_of_name(name: &str) -> Option<Stage> {
    let first = name
        .trim_start_matches('/')
        .split(['.', '/'])
        .next()
        .unwrap_or("");
    Stage::ALL.into_iter().find(|s| s.name() == first)
}

fn assign_stages(g: &mut Graph) {
    use crate::graph::Op;
    // heads[t]: the set of heads whose outputs depend on tensor t (bit per head; bit 4: a
    // non-head output such as bev_curr).
    let mut reach = vec![0u8; g.tensors.len()];
    let bit = |s: Option<Stage>| match s {
        Some(Stage::Det) => 1,
        Some(Stage::Map) => 2,
        Some(Stage::Lane) => 4,
        Some(Stage::Occ) => 8,
        _ => 16,
    };
    for &t in &g.outputs {
        reach[t] |= bit(head_of(&g.tensors[t].name));
    }
    for n in g.nodes.iter().rev() {
        let r = reach[n.output];
        for &t in &n.inputs {
            reach[t] |= r;
        }
    }
    // The history inputs start the temporal fusion; everything else starts at the backbone.
    let mut producer_stage: HashMap<TensorId, Stage> = HashMap::new();
    for &t in &g.inputs {
        let name = &g.tensors[t].name;
        if name.starts_with("prev_bev.") || name.starts_with("warp_grid.") {
            producer_stage.insert(t, Stage::Temporal);
        }
    }
    let is_head = |s: Stage| matches!(s, Stage::Det | Stage::Map | Stage::Lane | Stage::Occ);
    for n in &mut g.nodes {
        let head = [Stage::Det, Stage::Map, Stage::Lane, Stage::Occ]
            .into_iter()
            .find(|&s| reach[n.output] == bit(Some(s)));
        let from_inputs = n
            .inputs
            .iter()
            .filter_map(|t| producer_stage.get(t).copied())
            .max()
            .unwrap_or(Stage::Backbone);
        // The weight's name says the stage best (`backbone.stem.0.weight`: PyTorch exporters
        // keep parameter names but not always module paths in node names).
        let weight = match &n.op {
            Op::Conv2d(c) | Op::ConvTranspose2d(c) => Some(&c.weight),
            Op::Linear { weight, .. } => Some(weight),
            _ => None,
        };
        let named = if n.op == Op::BevPool {
            Some(Stage::View)
        } else {
            weight
                .and_then(|w| stage_of_name(w))
                .or_else(|| stage_of_name(&n.name))
                .filter(|&s| !is_head(s))
        };
        // Never below an input's stage, so that sorting by stage keeps every input first.
        n.stage = match head {
            Some(h) => h,
            None => named
                .unwrap_or(Stage::Backbone)
                .max(from_inputs)
                .min(Stage::BevNeck),
        };
        producer_stage.insert(n.output, n.stage);
    }
    // Stages in execution order: a stable sort is a topological order, since no node's stage
    // is below its inputs' (head nodes read only shared nodes and their own head's).
    g.nodes.sort_by_key(|n| n.stage);
}

/// The weights the nodes reference, in node order, each once.
fn node_weights(g: &Graph, w: &Weights) -> Result<Vec<Weight>> {
    use crate::graph::Op;
    let mut seen = HashSet::new();
    let mut out = Vec::new();
    for n in &g.nodes {
        let names: Vec<&String> = match &n.op {
            Op::Conv2d(c) | Op::ConvTranspose2d(c) => vec![&c.weight, &c.bias],
            Op::Linear { weight, bias, .. } => vec![weight, bias],
            _ => vec![],
        };
        for name in names {
            if seen.insert(name.clone()) {
                let t = w.tensors.get(name).ok_or_else(|| {
                    Error::invalid(format!("ONNX import: weight `{name}` was not recorded"))
                })?;
                out.push(Weight {
                    name: name.clone(),
                    shape: t.shape.clone(),
                });
            }
        }
    }
    Ok(out)
}

/// The imported graph's inputs and outputs must be the built-in network's for `config`; they
/// are put in its order.
fn check_interface(g: &mut Graph, config: &NetConfig) -> Result<()> {
    let want = crate::graph::build(config)?;
    for &t in g.inputs.iter().chain(&g.outputs) {
        let name = &g.tensors[t].name;
        if g.tensor_id(name) != Some(t) {
            return Err(Error::invalid(format!(
                "ONNX: the interface name `{name}` is also the name of an inner value of the model"
            )));
        }
    }
    let sig = |g: &Graph, ids: &[TensorId]| -> Vec<(String, Vec<usize>)> {
        ids.iter()
            .map(|&t| (g.tensors[t].name.clone(), g.tensors[t].shape.clone()))
            .collect()
    };
    for (what, got, exp) in [
        ("inputs", sig(g, &g.inputs), sig(&want, &want.inputs)),
        ("outputs", sig(g, &g.outputs), sig(&want, &want.outputs)),
    ] {
        let mut got_sorted = got.clone();
        got_sorted.sort();
        let mut exp_sorted = exp.clone();
        exp_sorted.sort();
        if got_sorted != exp_sorted {
            let missing: Vec<String> = exp
                .iter()
                .filter(|e| !got.contains(e))
                .map(|(n, s)| format!("{n} {s:?}"))
                .collect();
            let extra: Vec<String> = got
                .iter()
                .filter(|e| !exp.contains(e))
                .map(|(n, s)| format!("{n} {s:?}"))
                .collect();
            return Err(Error::invalid(format!(
                "ONNX: the model's {what} are not those of config `{}`: missing {}; unexpected {} (give the config that matches the model's sizes, and name the model's {what} in the heads interface's [{what}] table)",
                config.name,
                if missing.is_empty() { "none".into() } else { missing.join(", ") },
                if extra.is_empty() { "none".into() } else { extra.join(", ") },
            )));
        }
    }
    let order = |ids: &[TensorId]| -> Vec<TensorId> {
        ids.iter()
            .filter_map(|&t| g.tensor_id(&want.tensors[t].name))
            .collect()
    };
    (g.inputs, g.outputs) = (order(&want.inputs), order(&want.outputs));
    Ok(())
}
