//! Constant folding: the ops whose inputs are all constants (initializers, `Constant` nodes,
//! the static `Shape` of an activation, and what follows from them) are evaluated at import,
//! so the shape arithmetic of a PyTorch export (`Shape -> Gather -> Unsqueeze -> Concat ->
//! Reshape`) reaches the lowering as plain constants.
//!
//! Folded: `Constant`, `Identity`, `Cast` (to FLOAT, INT32, INT64), `Gather`, `Unsqueeze`,
//! `Squeeze`, `Concat` (1-D), `Reshape` (no `allowzero` with a 0), `Flatten`, `Slice` (1-D),
//! `ConstantOfShape`, and `Add`, `Sub`, `Mul`, `Div` with equal shapes or a one-element side
//! (broadcast to the larger rank). Every folded value is bounded by
//! [`MAX_ONNX_TENSOR_ELEMENTS`](crate::limits::MAX_ONNX_TENSOR_ELEMENTS).

use super::super::schema::{Data, FLOAT, INT32, INT64};
use super::node::OnnxNode;
use crate::limits::MAX_ONNX_TENSOR_ELEMENTS;
use crate::Result;

/// A constant value: shape and data.
#[derive(Clone, Debug, PartialEq)]
pub struct Const {
    /// Shape.
    pub dims: Vec<usize>,
    /// Values, row-major.
    pub data: Data,
}

impl Const {
    /// Number of elements.
    pub fn numel(&self) -> usize {
        self.dims.iter().product()
    }

    /// The values as integers (an error for floats).
    pub fn ints(&self, node: &OnnxNode<'_>, what: &str) -> Result<Vec<i64>> {
        match &self.data {
            Data::I64(v) => Ok(v.clone()),
            Data::F32(_) => Err(node.error(format!("{what} must be an integer tensor"))),
        }
    }

    /// The values as floats (an error for integers).
    pub fn floats(&self, node: &OnnxNode<'_>, what: &str) -> Result<Vec<f32>> {
        match &self.data {
            Data::F32(v) => Ok(v.clone()),
            Data::I64(_) => Err(node.error(format!("{what} must be a float tensor"))),
        }
    }

    /// A 1-D integer constant.
    pub fn i64s(v: Vec<i64>) -> Const {
        Const {
            dims: vec![v.len()],
            data: Data::I64(v),
        }
    }
}

/// An axis in `-rank .. rank` as an index.
pub fn axis(node: &OnnxNode<'_>, a: i64, rank: usize) -> Result<usize> {
    let r = rank as i64;
    if a < -r || a >= r {
        return Err(node.error(format!("axis {a} is out of range for rank {rank}")));
    }
    Ok(if a < 0 { (a + r) as usize } else { a as usize })
}

fn bounded(node: &OnnxNode<'_>, dims: &[usize]) -> Result<usize> {
    let mut n: usize = 1;
    for &d in dims {
        n = n
            .checked_mul(d)
            .filter(|&v| v <= MAX_ONNX_TENSOR_ELEMENTS)
            .ok_or_else(|| {
                node.error(format!(
                    "a value of shape {dims:?} exceeds {MAX_ONNX_TENSOR_ELEMENTS} elements"
                ))
            })?;
    }
    Ok(n)
}

/// The target shape of a `Reshape` of `from` to `spec` (ONNX rules: `0` copies the input's
/// dimension, one `-1` is inferred; `allowzero` is refused by the caller).
pub fn reshape_dims(node: &OnnxNode<'_>, from: &[usize], spec: &[i64]) -> Result<Vec<usize>> {
    let numel: usize = from.iter().product();
    let mut out = Vec::with_capacity(spec.len());
    let mut infer = None;
    for (i, &s) in spec.iter().enumerate() {
        match s {
            -1 if infer.is_none() => {
                infer = Some(i);
                out.push(1);
            }
            0 => {
                out.push(*from.get(i).ok_or_else(|| {
                    node.error(format!("shape entry {i} is 0 past the input rank"))
                })?)
            }
            s if s > 0 => out.push(s as usize),
            s => return Err(node.error(format!("shape entry {s} is not supported"))),
        }
    }
    let known = bounded(node, &out)?;
    if let Some(i) = infer {
        if known == 0 || !numel.is_multiple_of(known) {
            return Err(node.error(format!("cannot reshape {from:?} to {spec:?}")));
        }
        out[i] = numel / known;
    }
    if out.iter().product::<usize>() != numel {
        return Err(node.error(format!("cannot reshape {from:?} to {spec:?}")));
    }
    Ok(out)
}

fn take<T: Copy>(v: &[T], idx: &[usize]) -> Vec<T> {
    idx.iter().map(|&i| v[i]).collect()
}

fn gather(node: &OnnxNode<'_>, data: &Const, indices: &Const, ax: i64) -> Result<Const> {
    let ax = axis(node, ax, data.dims.len())?;
    let idx = indices.ints(node, "Gather indices")?;
    let n = data.dims[ax] as i64;
    let mut rows = Vec::with_capacity(idx.len());
    for &i in &idx {
        if i < -n || i >= n {
            return Err(node.error(format!("index {i} is out of range for {n}")));
        }
        rows.push(if i < 0 { i + n } else { i } as usize);
    }
    let outer: usize = data.dims[..ax].iter().product();
    let inner: usize = data.dims[ax + 1..].iter().product();
    let mut dims = data.dims[..ax].to_vec();
    dims.extend_from_slice(&indices.dims);
    dims.extend_from_slice(&data.dims[ax + 1..]);
    bounded(node, &dims)?;
    let mut flat = Vec::with_capacity(outer * rows.len() * inner);
    for o in 0..outer {
        for &r in &rows {
            let base = (o * data.dims[ax] + r) * inner;
            flat.extend(base..base + inner);
        }
    }
    let data = match &data.data {
        Data::F32(v) => Data::F32(take(v, &flat)),
        Data::I64(v) => Data::I64(take(v, &flat)),
    };
    Ok(Const { dims, data })
}

fn axes_of(node: &OnnxNode<'_>, inputs: &[Option<&Const>]) -> Result<Option<Vec<i64>>> {
    match inputs.get(1).copied().flatten() {
        Some(c) => Ok(Some(c.ints(node, "axes")?)),
        None => node.ints("axes"),
    }
}

/// `Unsqueeze` of `dims` at `axes` (opset 13: axes as an input; 11: as an attribute).
pub fn unsqueeze_dims(node: &OnnxNode<'_>, dims: &[usize], axes: &[i64]) -> Result<Vec<usize>> {
    let rank = dims.len() + axes.len();
    let mut at: Vec<usize> = axes
        .iter()
        .map(|&a| axis(node, a, rank))
        .collect::<Result<_>>()?;
    at.sort_unstable();
    if at.windows(2).any(|w| w[0] == w[1]) {
        return Err(node.error("repeated axis"));
    }
    let mut out = Vec::with_capacity(rank);
    let mut src = dims.iter();
    for i in 0..rank {
        if at.binary_search(&i).is_ok() {
            out.push(1);
        } else if let Some(&d) = src.next() {
            out.push(d);
        }
    }
    Ok(out)
}

/// `Squeeze` of `dims` at `axes` (all ones when absent).
pub fn squeeze_dims(
    node: &OnnxNode<'_>,
    dims: &[usize],
    axes: Option<&[i64]>,
) -> Result<Vec<usize>> {
    match axes {
        None => Ok(dims.iter().copied().filter(|&d| d != 1).collect()),
        Some(axes) => {
            let at: Vec<usize> = axes
                .iter()
                .map(|&a| axis(node, a, dims.len()))
                .collect::<Result<_>>()?;
            if at.iter().any(|&a| dims[a] != 1) {
                return Err(node.error(format!("squeezes a dimension that is not 1 in {dims:?}")));
            }
            Ok(dims
                .iter()
                .enumerate()
                .filter(|(i, _)| !at.contains(i))
                .map(|(_, &d)| d)
                .collect())
        }
    }
}

fn binary(node: &OnnxNode<'_>, a: &Const, b: &Const) -> Result<Const> {
    // A one-element side broadcasts: the other side's shape, at the larger rank ([3] + [1, 1]
    // is [1, 3]).
    let padded = |big: &[usize], other_rank: usize| -> Vec<usize> {
        let mut d = vec![1; other_rank.saturating_sub(big.len())];
        d.extend_from_slice(big);
        d
    };
    let dims = if a.dims == b.dims {
        a.dims.clone()
    } else if b.numel() == 1 {
        padded(&a.dims, b.dims.len())
    } else if a.numel() == 1 {
        padded(&b.dims, a.dims.len())
    } else {
        return Err(node.error(format!(
            "constant operands {:?} and {:?}: only equal shapes or a one-element side fold",
            a.dims, b.dims
        )));
    };
    let n = dims.iter().product::<usize>();
    let at = |len: usize, i: usize| if len == 1 { 0 } else { i };
    let op = node.op().to_string();
    let data = match (&a.data, &b.data) {
        (Data::F32(x), Data::F32(y)) => Data::F32(
            (0..n)
                .map(|i| {
                    let (p, q) = (x[at(x.len(), i)], y[at(y.len(), i)]);
                    match op.as_str() {
                        "Add" => p + q,
                        "Sub" => p - q,
                        "Mul" => p * q,
                        _ => p / q,
                    }
                })
                .collect(),
        ),
        (Data::I64(x), Data::I64(y)) => {
            let mut v = Vec::with_capacity(n);
            for i in 0..n {
                let (p, q) = (x[at(x.len(), i)], y[at(y.len(), i)]);
                let r = match op.as_str() {
                    "Add" => p.checked_add(q),
                    "Sub" => p.checked_sub(q),
                    "Mul" => p.checked_mul(q),
                    // ONNX integer Div truncates.
                    _ => p.checked_div(q),
                };
                v.push(r.ok_or_else(|| {
                    node.error(format!("{p} {op} {q} overflows or divides by zero"))
                })?);
            }
            Data::I64(v)
        }
        _ => return Err(node.error("operands of different element types")),
    };
    Ok(Const { dims, data })
}

fn slice(node: &OnnxNode<'_>, inputs: &[Option<&Const>]) -> Result<Const> {
    let get = |k: usize, what: &str| -> Result<Option<Vec<i64>>> {
        inputs
            .get(k)
            .copied()
            .flatten()
            .map(|c| c.ints(node, what))
            .transpose()
    };
    let Some(data) = inputs.first().copied().flatten() else {
        return Err(node.error("no data"));
    };
    if data.dims.len() != 1 {
        return Err(node.error("only 1-D constants fold through Slice"));
    }
    let (Some(starts), Some(ends)) = (get(1, "starts")?, get(2, "ends")?) else {
        return Err(node.error("starts and ends must be constants"));
    };
    let axes = get(3, "axes")?.unwrap_or_else(|| vec![0]);
    let steps = get(4, "steps")?.unwrap_or_else(|| vec![1]);
    if starts.len() != 1 || ends.len() != 1 || axes.len() != 1 || steps != [1] {
        return Err(node.error("only a single-axis slice with step 1 folds"));
    }
    axis(node, axes[0], 1)?;
    let n = data.dims[0] as i64;
    let clamp = |v: i64| if v < 0 { (v + n).max(0) } else { v.min(n) } as usize;
    let (s, e) = (clamp(starts[0]), clamp(ends[0]));
    let idx: Vec<usize> = (s..e.max(s)).collect();
    let data_out = match &data.data {
        Data::F32(v) => Data::F32(take(v, &idx)),
        Data::I64(v) => Data::I64(take(v, &idx)),
    };
    Ok(Const {
        dims: vec![idx.len()],
        data: data_out,
    })
}

/// Evaluates `node` on constant `inputs` (`None`: an absent optional input). `Ok(None)` when
/// the op is not one that folds.
pub fn fold(node: &OnnxNode<'_>, inputs: &[Option<&Const>]) -> Result<Option<Const>> {
    let first = || {
        inputs
            .first()
            .copied()
            .flatten()
            .ok_or_else(|| node.error("missing input"))
    };
    let out = match node.op() {
        "Constant" => {
            let mut found = None;
            if let Some((dims, data)) = node.tensor("value")? {
                found = Some(Const { dims, data });
            } else if let Some(v) = node.ints("value_ints")? {
                found = Some(Const::i64s(v));
            } else if node.proto.attribute.iter().any(|a| a.name == "value_int") {
                found = Some(Const {
                    dims: vec![],
                    data: Data::I64(vec![node.int("value_int", 0)?]),
                });
            } else if node.proto.attribute.iter().any(|a| a.name == "value_float") {
                found = Some(Const {
                    dims: vec![],
                    data: Data::F32(vec![node.float("value_float", 0.0)?]),
                });
            }
            found.ok_or_else(|| {
                node.error("supported values: value, value_int, value_ints, value_float")
            })?
        }
        "Identity" => first()?.clone(),
        "Cast" => {
            let c = first()?;
            let data = match (node.int("to", 0)? as i32, &c.data) {
                (FLOAT, Data::F32(v)) => Data::F32(v.clone()),
                (FLOAT, Data::I64(v)) => Data::F32(v.iter().map(|&x| x as f32).collect()),
                (INT64 | INT32, Data::I64(v)) => Data::I64(v.clone()),
                (INT64 | INT32, Data::F32(v)) => Data::I64(v.iter().map(|&x| x as i64).collect()),
                (to, _) => {
                    return Err(node.error(format!(
                        "cast to element type {to} is not supported (FLOAT, INT32, INT64 are)"
                    )))
                }
            };
            Const {
                dims: c.dims.clone(),
                data,
            }
        }
        "Gather" => {
            let (Some(d), Some(i)) = (first().ok(), inputs.get(1).copied().flatten()) else {
                return Err(node.error("data and indices are required"));
            };
            gather(node, d, i, node.int("axis", 0)?)?
        }
        "Unsqueeze" => {
            let c = first()?;
            let axes = axes_of(node, inputs)?.ok_or_else(|| node.error("no axes"))?;
            Const {
                dims: unsqueeze_dims(node, &c.dims, &axes)?,
                data: c.data.clone(),
            }
        }
        "Squeeze" => {
            let c = first()?;
            let axes = axes_of(node, inputs)?;
            Const {
                dims: squeeze_dims(node, &c.dims, axes.as_deref())?,
                data: c.data.clone(),
            }
        }
        "Concat" => {
            let parts: Vec<&Const> = inputs.iter().copied().flatten().collect();
            let Some(p0) = parts.first() else {
                return Err(node.error("no inputs"));
            };
            let ax = axis(node, node.int("axis", 0)?, p0.dims.len())?;
            if ax != 0 || parts.iter().any(|p| p.dims.len() != 1) {
                return Err(node.error("only 1-D constants fold through Concat"));
            }
            match p0.data {
                Data::I64(_) => {
                    let mut v = Vec::new();
                    for p in &parts {
                        v.extend(p.ints(node, "Concat input")?);
                    }
                    Const::i64s(v)
                }
                Data::F32(_) => {
                    let mut v = Vec::new();
                    for p in &parts {
                        v.extend(p.floats(node, "Concat input")?);
                    }
                    Const {
                        dims: vec![v.len()],
                        data: Data::F32(v),
                    }
                }
            }
        }
        "Reshape" => {
            let c = first()?;
            let spec = inputs
                .get(1)
                .copied()
                .flatten()
                .ok_or_else(|| node.error("no shape"))?
                .ints(node, "shape")?;
            if node.int("allowzero", 0)? != 0 && spec.contains(&0) {
                return Err(node.error("allowzero 1 with a 0 in the shape is not supported"));
            }
            Const {
                dims: reshape_dims(node, &c.dims, &spec)?,
                data: c.data.clone(),
            }
        }
        "Flatten" => {
            let c = first()?;
            // axis in [-r, r]; a negative one counts from the rank r (not r + 1).
            let (a, r) = (node.int("axis", 1)?, c.dims.len() as i64);
            if a < -r || a > r {
                return Err(node.error(format!("axis {a} is out of range for rank {r}")));
            }
            let ax = if a < 0 { a + r } else { a } as usize;
            let outer: usize = c.dims[..ax].iter().product();
            Const {
                dims: vec![outer, c.numel() / outer.max(1)],
                data: c.data.clone(),
            }
        }
        "Slice" => slice(node, inputs)?,
        "ConstantOfShape" => {
            let dims: Vec<usize> = first()?
                .ints(node, "shape")?
                .iter()
                .map(|&d| usize::try_from(d).map_err(|_| node.error(format!("dimension {d}"))))
                .collect::<Result<_>>()?;
            let n = bounded(node, &dims)?;
            let data = match node.tensor("value")? {
                None => Data::F32(vec![0.0; n]),
                Some((_, Data::F32(v))) if v.len() == 1 => Data::F32(vec![v[0]; n]),
                Some((_, Data::I64(v))) if v.len() == 1 => Data::I64(vec![v[0]; n]),
                Some(_) => return Err(node.error("value must have one element")),
            };
            Const { dims, data }
        }
        "Add" | "Sub" | "Mul" | "Div" => {
            let (Some(a), Some(b)) = (first().ok(), inputs.get(1).copied().flatten()) else {
                return Err(node.error("two inputs are required"));
            };
            binary(node, a, b)?
        }
        _ => return Ok(None),
    };
    bounded(node, &out.dims)?;
    Ok(Some(out))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::onnx::schema::{attr, Attr, NodeProto};

    fn node(op: &str, attrs: Vec<crate::onnx::schema::AttributeProto>) -> NodeProto {
        let mut n = NodeProto::new();
        n.op_type = op.into();
        n.name = "n".into();
        n.output = vec!["y".into()];
        n.attribute = attrs;
        n
    }

    fn f32s(dims: &[usize]) -> Const {
        let n = dims.iter().product();
        Const {
            dims: dims.to_vec(),
            data: Data::F32((0..n).map(|i| i as f32).collect()),
        }
    }

    #[test]
    fn flatten_counts_a_negative_axis_from_the_rank() {
        // ONNX test_flatten_negative_axis1: [2, 3, 4, 5], axis -1 -> [24, 5].
        let x = f32s(&[2, 3, 4, 5]);
        for (a, want) in [(-1, [24, 5]), (-4, [1, 120]), (0, [1, 120]), (4, [120, 1])] {
            let n = node("Flatten", vec![attr("axis", Attr::Int(a))]);
            let c = fold(&OnnxNode::new(&n), &[Some(&x)]).unwrap().unwrap();
            assert_eq!(c.dims, want, "axis {a}");
        }
        let n = node("Flatten", vec![attr("axis", Attr::Int(-5))]);
        assert!(fold(&OnnxNode::new(&n), &[Some(&x)]).is_err());
    }

    #[test]
    fn a_one_element_operand_broadcasts_to_the_larger_rank() {
        let (a, b) = (f32s(&[3]), f32s(&[1, 1]));
        let n = node("Add", vec![]);
        for (x, y) in [(&a, &b), (&b, &a)] {
            let c = fold(&OnnxNode::new(&n), &[Some(x), Some(y)])
                .unwrap()
                .unwrap();
            assert_eq!(c.dims, [1, 3]);
            assert_eq!(c.data, Data::F32(vec![0.0, 1.0, 2.0]));
        }
    }

    #[test]
    fn reshape_with_allowzero_and_a_zero_is_refused() {
        let x = f32s(&[0, 3]);
        let shape = Const::i64s(vec![0, 3]);
        let n = node("Reshape", vec![attr("allowzero", Attr::Int(1))]);
        let e = fold(&OnnxNode::new(&n), &[Some(&x), Some(&shape)]).unwrap_err();
        assert!(e.to_string().contains("allowzero"), "{e}");
    }
}
