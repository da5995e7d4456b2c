//! `quadbev inspect`: what a model blob holds, for a person (a table) and for a machine
//! (JSON): its sections, every op with its named parameters, quantization and the kernel path
//! it takes on this CPU, every tensor with its arena placement, the head outputs, and the
//! sizes an ECU must reserve.
//!
//! Everything is read back through the core's loader (the same checks as the firmware's), so
//! what is shown is what the engine runs.

use serde_json::{json, Value};

use quadbev_core::exec::blob::LoadBuffers;
use quadbev_core::exec::graph::Elem;
use quadbev_core::exec::op::{Op, OpParams};
use quadbev_core::exec::{Model, TensorDesc};
use quadbev_core::kernels::conv::Padding;
use quadbev_core::kernels::Clamp;
use quadbev_core::model::heads::{HeadGrid, HeadSettings};
use quadbev_core::model::{format, Blob, Heads, SectionKind};

use crate::blob::AlignedBlob;
use crate::int8::meta::ModelMeta;
use crate::{Error, Result};

/// One op of the schedule.
#[derive(Debug, Clone)]
pub struct OpInfo {
    /// Schedule index.
    pub index: usize,
    /// Kind name (`conv2d`, ...).
    pub kind: &'static str,
    /// Head name (`shared`, `det`, ...).
    pub head: &'static str,
    /// Stage of the float network it came from (the Meta section), if known.
    pub stage: Option<String>,
    /// Named parameters.
    pub params: Value,
    /// The parameters in one short line.
    pub short: String,
    /// Input tensor indices.
    pub inputs: Vec<usize>,
    /// Output tensor indices (one).
    pub outputs: Vec<usize>,
    /// Quantization: the op's multipliers and the zero points it reads and writes.
    pub quant: Value,
    /// Kernel the engine calls for it on this CPU.
    pub kernel: String,
    /// Weight bytes (i8) it reads from flash.
    pub weight_bytes: usize,
}

/// One tensor.
#[derive(Debug, Clone)]
pub struct TensorInfo {
    /// Index.
    pub index: usize,
    /// Name in the float graph (the Meta section), if known.
    pub name: Option<String>,
    /// The checked record.
    pub desc: TensorDesc,
    /// Op that writes it.
    pub producer: Option<usize>,
    /// Last step that reads it.
    pub last_use: Option<usize>,
    /// A graph input.
    pub input: bool,
}

/// One head output.
#[derive(Debug, Clone)]
pub struct HeadInfo {
    /// Output name (the Meta section's, else the role's).
    pub name: String,
    /// Its role in the Heads section: the decoder input it is (`det.heatmap`, ...) or
    /// `other` (digested, not decoded); `none` without a Heads section.
    pub role: String,
    /// The head it runs with.
    pub head: &'static str,
    /// Tensor index.
    pub output: usize,
}

/// What a blob holds.
#[derive(Debug, Clone)]
pub struct Inspection {
    /// Blob bytes.
    pub blob_bytes: usize,
    /// Sections: name, payload bytes.
    pub sections: Vec<(String, usize)>,
    /// Network name (Meta), if the blob has one.
    pub network: Option<String>,
    /// Ops in schedule order.
    pub ops: Vec<OpInfo>,
    /// Tensors.
    pub tensors: Vec<TensorInfo>,
    /// Head outputs.
    pub heads: Vec<HeadInfo>,
    /// The decoder settings of the Heads section, per decoded head.
    pub decoders: Value,
    /// Arena bytes.
    pub arena_bytes: usize,
    /// Arena alignment.
    pub arena_align: usize,
    /// Conv scratch bytes (`2 x` the `i16`s).
    pub scratch_bytes: usize,
}

fn clamp_json(c: &Clamp) -> Value {
    json!({"min": c.min, "max": c.max})
}

fn padding_json(p: &Padding) -> Value {
    json!({"top": p.top, "bottom": p.bottom, "left": p.left, "right": p.right})
}

/// The named parameters of an op (every kind; a new kind is a compile error here).
pub fn params_json(p: &OpParams) -> Value {
    match p {
        OpParams::Conv2d(c) => json!({
            "kernel": [c.kernel_h, c.kernel_w], "stride": [c.stride_h, c.stride_w],
            "dilation": [c.dilation_h, c.dilation_w], "padding": padding_json(&c.padding),
            "groups": c.groups, "clamp": clamp_json(&c.clamp),
        }),
        OpParams::TransposeConv2d(c) => json!({
            "kernel": [c.kernel_h, c.kernel_w], "stride": [c.stride_h, c.stride_w],
            "padding": padding_json(&c.padding), "clamp": clamp_json(&c.clamp),
        }),
        OpParams::Add(a) => json!({"left_shift": a.left_shift, "clamp": clamp_json(&a.clamp)}),
        OpParams::Lut | OpParams::Concat => json!({}),
        OpParams::MaxPool(p) | OpParams::AvgPool(p) => {
            let p = &p.0;
            json!({
                "kernel": [p.kernel_h, p.kernel_w], "stride": [p.stride_h, p.stride_w],
                "padding": {"top": p.pad_top, "bottom": p.pad_bottom, "left": p.pad_left,
                            "right": p.pad_right},
                "clamp": clamp_json(&p.clamp),
            })
        }
        OpParams::Upsample(u) => json!({
            "factor": [u.factor_h, u.factor_w],
            "mode": if u.bilinear { "bilinear" } else { "nearest" },
            "align_corners": u.align_corners,
        }),
        OpParams::Resample(r) => json!({"align_corners": r.align_corners}),
        OpParams::Softmax(s) => json!({
            "input_beta_multiplier": s.input_beta_multiplier,
            "input_beta_left_shift": s.input_beta_left_shift, "diff_min": s.diff_min,
        }),
        OpParams::Argmax(a) => json!({"classes_per_group": a.classes}),
        OpParams::BevPool(b) => json!({
            "kept_points": b.kept, "intervals": b.intervals, "accumulate": b.accumulate,
        }),
        OpParams::Requantize => json!({}),
        OpParams::ConvArgmax(c) => json!({
            "kernel": [1, 1], "classes_per_group": c.classes,
            "logit_zero_point": c.logit_zero_point, "clamp": clamp_json(&c.clamp),
        }),
    }
}

fn grid_json(g: &HeadGrid) -> Value {
    json!({"x_min": g.grid.x_min, "y_min": g.grid.y_min, "cell": g.grid.cell,
           "rows": g.rows, "cols": g.cols})
}

/// The Heads section's decoder settings, per decoded head.
fn decoders_json(h: &HeadSettings) -> Value {
    let mut v = serde_json::Map::new();
    if let Some(d) = &h.det {
        let groups: Vec<Value> = d
            .groups
            .iter()
            .map(|g| {
                json!({"first_class": g.first_class, "classes": g.classes,
                            "nms_radius": g.nms_radius})
            })
            .collect();
        v.insert(
            "det".into(),
            json!({
                "grid": grid_json(&d.grid), "score_threshold": d.config.score_threshold,
                "max_per_group": d.config.max_per_task, "top_k": d.top_k, "groups": groups,
            }),
        );
    }
    if let Some(m) = &h.map {
        v.insert(
            "map".into(),
            json!({"grid": grid_json(&m.grid), "classes": m.classes}),
        );
    }
    if let Some(l) = &h.lane {
        v.insert(
            "lane".into(),
            json!({
                "grid": grid_json(&l.grid), "confidence_threshold": l.config.confidence_threshold,
                "cluster_distance": l.config.cluster_distance, "min_cells": l.config.min_cells,
                "classes": l.classes,
            }),
        );
    }
    if let Some(o) = &h.occ {
        v.insert(
            "occ".into(),
            json!({
                "grid": grid_json(&o.grid), "height_bins": o.config.nz, "classes": o.config.classes,
                "free_class": o.config.free_class, "z_min": o.z_min, "z_step": o.z_step,
            }),
        );
    }
    Value::Object(v)
}

/// A short one-line form of the parameters for the table.
fn params_short(p: &OpParams) -> String {
    let pad = |p: &Padding| format!("{},{},{},{}", p.top, p.bottom, p.left, p.right);
    let clamp = |c: &Clamp| {
        if *c == Clamp::NONE {
            String::new()
        } else {
            format!(" clamp [{}, {}]", c.min, c.max)
        }
    };
    match p {
        OpParams::Conv2d(c) => format!(
            "{}x{}/{}{} pad {}{}{}{}",
            c.kernel_h,
            c.kernel_w,
            c.stride_h,
            if c.stride_w != c.stride_h {
                format!("x{}", c.stride_w)
            } else {
                String::new()
            },
            pad(&c.padding),
            if c.dilation_h * c.dilation_w != 1 {
                format!(" dil {}x{}", c.dilation_h, c.dilation_w)
            } else {
                String::new()
            },
            if c.groups != 1 {
                format!(" groups {}", c.groups)
            } else {
                String::new()
            },
            clamp(&c.clamp)
        ),
        OpParams::TransposeConv2d(c) => format!(
            "{}x{}/{} pad {}{}",
            c.kernel_h,
            c.kernel_w,
            c.stride_h,
            pad(&c.padding),
            clamp(&c.clamp)
        ),
        OpParams::Add(a) => format!("shift {}{}", a.left_shift, clamp(&a.clamp)),
        OpParams::Lut => "256-entry table".into(),
        OpParams::Concat => "channels".into(),
        OpParams::MaxPool(p) | OpParams::AvgPool(p) => {
            let p = &p.0;
            format!(
                "{}x{}/{}{}",
                p.kernel_h,
                p.kernel_w,
                p.stride_h,
                clamp(&p.clamp)
            )
        }
        OpParams::Upsample(u) => format!(
            "x{}x{} {}{}",
            u.factor_h,
            u.factor_w,
            if u.bilinear { "bilinear" } else { "nearest" },
            if u.align_corners { " aligned" } else { "" }
        ),
        OpParams::Resample(r) => {
            format!("bilinear{}", if r.align_corners { " aligned" } else { "" })
        }
        OpParams::Softmax(_) => "channels".into(),
        OpParams::Argmax(a) => format!("groups of {}", a.classes),
        OpParams::BevPool(b) => format!(
            "{} points, {} cells{}",
            b.kept,
            b.intervals,
            if b.accumulate { ", accumulate i32" } else { "" }
        ),
        OpParams::Requantize => "i32 -> i8".to_string(),
        OpParams::ConvArgmax(c) => format!(
            "1x1, argmax of groups of {} (logit zp {}){}",
            c.classes,
            c.logit_zero_point,
            clamp(&c.clamp)
        ),
    }
}

/// The kernel the engine calls for `op` on this CPU.
fn kernel_of(m: &Model<'_>, op: &Op) -> Result<String> {
    quadbev_core::exec::engine::kernel_name(m, op)
        .map(str::to_string)
        .map_err(|e| Error::invalid(format!("op kernel: {e}")))
}

fn quant_json(m: &Model<'_>, op: &Op) -> Result<Value> {
    let t = |i: usize| {
        m.tensor(i)
            .map_err(|e| Error::invalid(format!("tensor {i}: {e}")))
    };
    let zps: Vec<i32> = op
        .input_list()
        .iter()
        .map(|&i| t(i).map(|d| d.zero_point))
        .collect::<Result<_>>()?;
    let y = t(op.output)?;
    let multipliers = match op.params {
        OpParams::Conv2d(_) | OpParams::TransposeConv2d(_) | OpParams::ConvArgmax(_) => {
            op.quant.len / 2
        }
        OpParams::Add(_) => 3,
        OpParams::Concat => op.quant.len / 4,
        OpParams::Resample(_) | OpParams::Requantize => 1,
        OpParams::BevPool(b) => usize::from(!b.accumulate),
        OpParams::Lut
        | OpParams::MaxPool(_)
        | OpParams::AvgPool(_)
        | OpParams::Upsample(_)
        | OpParams::Softmax(_)
        | OpParams::Argmax(_) => 0,
    };
    Ok(json!({
        "multipliers": multipliers,
        "input_zero_points": zps,
        "output_scale": y.scale,
        "output_zero_point": y.zero_point,
    }))
}

impl Inspection {
    /// Reads and checks `bytes` and describes them.
    pub fn of_bytes(bytes: &[u8]) -> Result<Self> {
        let aligned = AlignedBlob::from_bytes(bytes);
        let err = |what: &str| {
            let what = what.to_string();
            move |e: quadbev_core::Error| Error::invalid(format!("{what}: {e}"))
        };
        let blob = Blob::parse(aligned.as_bytes()).map_err(Error::blob)?;
        let meta = ModelMeta::from_blob(&blob).ok().map(|(m, _)| m);
        let sections = blob
            .sections()
            .map(|s| (format::kind_name(s.kind_raw()).to_string(), s.bytes().len()))
            .collect();
        let mut lb = LoadBuffers::for_blob(&blob).map_err(Error::blob)?;
        let m = lb.load(&blob).map_err(Error::blob)?;
        let mut ops = Vec::with_capacity(m.op_count());
        for k in 0..m.op_count() {
            let op = m.op(k).map_err(err("op"))?;
            ops.push(OpInfo {
                index: k,
                kind: op.kind().name(),
                head: op.head.name(),
                stage: meta.as_ref().and_then(|mm| mm.op_stages.get(k).cloned()),
                params: params_json(&op.params),
                short: params_short(&op.params),
                inputs: op.input_list().to_vec(),
                outputs: vec![op.output],
                quant: quant_json(&m, &op)?,
                kernel: kernel_of(&m, &op)?,
                weight_bytes: op.weights.len,
            });
        }
        let mut tensors = Vec::with_capacity(m.tensor_count());
        for i in 0..m.tensor_count() {
            tensors.push(TensorInfo {
                index: i,
                name: meta.as_ref().and_then(|mm| mm.tensor_names.get(i).cloned()),
                desc: m.tensor(i).map_err(err("tensor"))?,
                producer: m.producer(i).map_err(err("tensor"))?,
                last_use: m.last_use(i).map_err(err("tensor"))?,
                input: m.is_input(i).map_err(err("tensor"))?,
            });
        }
        let section = match blob.get(SectionKind::Heads) {
            Some(_) => Some(Heads::from_blob(&blob).map_err(Error::blob)?),
            None => None,
        };
        if let Some(h) = &section {
            h.check_model(&m).map_err(Error::blob)?;
        }
        let mut heads = Vec::with_capacity(m.output_count());
        for k in 0..m.output_count() {
            let t = m.output(k).map_err(err("output"))?;
            let role = match &section {
                Some(h) => h.output(k).map_err(err("heads"))?.role.name(),
                None => "none",
            };
            let name = meta
                .as_ref()
                .and_then(|mm| mm.outputs.get(k).map(|o| o.name.clone()))
                .unwrap_or_else(|| role.to_string());
            heads.push(HeadInfo {
                name,
                role: role.to_string(),
                head: m.head_of(t).map_err(err("output"))?.name(),
                output: t,
            });
        }
        let decoders = section
            .as_ref()
            .map_or(Value::Null, |h| decoders_json(h.settings()));
        Ok(Self {
            blob_bytes: bytes.len(),
            sections,
            network: meta.map(|mm| mm.config.name),
            ops,
            tensors,
            heads,
            decoders,
            arena_bytes: m.arena_bytes(),
            arena_align: m.arena_align(),
            scratch_bytes: 2 * m.scratch_i16(),
        })
    }

    /// The JSON report (keys: `ops[{index,kind,params,inputs,outputs,...}]`,
    /// `heads[{name,role,output}]`, `tensors`, `arena_bytes`, `scratch_bytes`, ...).
    pub fn to_json(&self) -> Value {
        let ops: Vec<Value> = self
            .ops
            .iter()
            .map(|o| {
                json!({
                    "index": o.index, "kind": o.kind, "head": o.head, "stage": o.stage,
                    "params": o.params, "inputs": o.inputs, "outputs": o.outputs,
                    "quant": o.quant, "kernel": o.kernel, "weight_bytes": o.weight_bytes,
                })
            })
            .collect();
        let tensors: Vec<Value> = self
            .tensors
            .iter()
            .map(|t| {
                let d = &t.desc;
                json!({
                    "index": t.index, "name": t.name,
                    "shape": [d.shape.n, d.shape.h, d.shape.w, d.shape.c],
                    "elem": d.elem.name(), "scale": d.scale, "zero_point": d.zero_point,
                    "offset": d.offset, "bytes": d.len, "persistent": d.persistent,
                    "input": t.input, "producer": t.producer, "last_use": t.last_use,
                })
            })
            .collect();
        let heads: Vec<Value> = self
            .heads
            .iter()
            .map(|h| json!({"name": h.name, "role": h.role, "head": h.head, "output": h.output}))
            .collect();
        let sections: Vec<Value> = self
            .sections
            .iter()
            .map(|(n, b)| json!({"name": n, "bytes": b}))
            .collect();
        json!({
            "network": self.network, "blob_bytes": self.blob_bytes, "sections": sections,
            "arena_bytes": self.arena_bytes, "arena_align": self.arena_align,
            "scratch_bytes": self.scratch_bytes, "ops": ops, "tensors": tensors, "heads": heads,
            "decoders": self.decoders,
        })
    }

    /// The report as text tables.
    pub fn table(&self) -> String {
        use std::fmt::Write as _;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "model: {}, {} bytes; arena {} bytes (align {}), conv scratch {} bytes",
            self.network.as_deref().unwrap_or("(no Meta section)"),
            self.blob_bytes,
            self.arena_bytes,
            self.arena_align,
            self.scratch_bytes
        );
        let _ = writeln!(s, "\nsections:");
        for (n, b) in &self.sections {
            let _ = writeln!(s, "  {n:<16} {b:>12} bytes");
        }
        let _ = writeln!(
            s,
            "\n{:>4}  {:<16} {:<6} {:<14} {:<30} {:<14} {:>8}  kernel",
            "op", "kind", "head", "stage", "params", "in -> out", "weights"
        );
        for o in &self.ops {
            let io = format!(
                "{} -> {}",
                o.inputs
                    .iter()
                    .map(|i| i.to_string())
                    .collect::<Vec<_>>()
                    .join(","),
                o.outputs[0]
            );
            let _ = writeln!(
                s,
                "{:>4}  {:<16} {:<6} {:<14} {:<30} {:<14} {:>8}  {}",
                o.index,
                o.kind,
                o.head,
                o.stage.as_deref().unwrap_or("-"),
                o.short.as_str(),
                io,
                o.weight_bytes,
                o.kernel
            );
        }
        let _ = writeln!(
            s,
            "\n{:>4}  {:<28} {:<20} {:<4} {:>11} {:>4}  {:>10} {:>9}  lifetime",
            "t", "name", "shape (NHWC)", "type", "scale", "zp", "offset", "bytes"
        );
        for t in &self.tensors {
            let d = &t.desc;
            let life = if d.persistent {
                "history".to_string()
            } else if t.input {
                format!(
                    "input .. {}",
                    t.last_use.map_or("-".into(), |l| l.to_string())
                )
            } else {
                format!(
                    "{} .. {}",
                    t.producer.map_or("-".into(), |p| p.to_string()),
                    t.last_use.map_or("-".into(), |l| l.to_string())
                )
            };
            let _ = writeln!(
                s,
                "{:>4}  {:<28} {:<20} {:<4} {:>11.4e} {:>4}  {:>10} {:>9}  {}",
                t.index,
                t.name.as_deref().unwrap_or("-"),
                format!("{}x{}x{}x{}", d.shape.n, d.shape.h, d.shape.w, d.shape.c),
                d.elem.name(),
                d.scale,
                if d.elem == Elem::I8 {
                    d.zero_point.to_string()
                } else {
                    "-".into()
                },
                d.offset,
                d.len,
                life
            );
        }
        let _ = writeln!(s, "\nheads (output, role, head, tensor):");
        for h in &self.heads {
            let _ = writeln!(
                s,
                "  {:<20} {:<16} {:<5} tensor {}",
                h.name, h.role, h.head, h.output
            );
        }
        if let Some(d) = self.decoders.as_object() {
            let _ = writeln!(s, "\ndecoders (Heads section):");
            for (head, v) in d {
                let _ = writeln!(s, "  {head:<5} {v}");
            }
        }
        s
    }
}
