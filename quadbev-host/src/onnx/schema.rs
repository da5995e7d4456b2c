//! The ONNX messages both directions use, from the `onnx-ir` crate's build of `onnx.proto`
//! (rust-protobuf 3, IR version 13): builders for the exporter and checked readers for the
//! importer. Element type numbers are `TensorProto.DataType`'s.

use bytes::Bytes;
pub use onnx_ir::{
    AttributeProto, AttributeType, GraphProto, ModelProto, NodeProto, TensorProto, TypeProto,
    ValueInfoProto,
};
use protobuf::{EnumOrUnknown, Message};

use crate::{Error, Result};

/// `TensorProto.DataType.FLOAT`.
pub const FLOAT: i32 = 1;
/// `TensorProto.DataType.INT32`.
pub const INT32: i32 = 6;
/// `TensorProto.DataType.INT64`.
pub const INT64: i32 = 7;

/// The model bytes of `model`.
pub fn encode(model: &ModelProto) -> Result<Vec<u8>> {
    model
        .write_to_bytes()
        .map_err(|e| Error::invalid(format!("ONNX encoding: {e}")))
}

/// Renames the values of `graph` by `map` (old name to new name) wherever they appear: graph
/// inputs and outputs, node inputs and outputs, initializers and value infos. Errors when a
/// new name is already the name of another value (the graph would change meaning).
pub fn rename_values(
    graph: &mut GraphProto,
    map: &std::collections::BTreeMap<String, String>,
) -> Result<()> {
    let mut names: std::collections::BTreeSet<&str> = std::collections::BTreeSet::new();
    names.extend(graph.input.iter().map(|v| v.name.as_str()));
    names.extend(graph.output.iter().map(|v| v.name.as_str()));
    names.extend(graph.initializer.iter().map(|t| t.name.as_str()));
    for n in &graph.node {
        names.extend(n.input.iter().chain(&n.output).map(String::as_str));
    }
    for (from, to) in map {
        if from != to && names.contains(to.as_str()) && !map.contains_key(to) {
            return Err(Error::invalid(format!(
                "ONNX: renaming `{from}` to `{to}`, which is already a value of the graph"
            )));
        }
    }
    let re = |s: &mut String| {
        if let Some(to) = map.get(s.as_str()) {
            s.clone_from(to);
        }
    };
    for v in graph
        .input
        .iter_mut()
        .chain(graph.output.iter_mut())
        .chain(graph.value_info.iter_mut())
    {
        re(&mut v.name);
    }
    for t in &mut graph.initializer {
        re(&mut t.name);
    }
    for n in &mut graph.node {
        n.input.iter_mut().chain(n.output.iter_mut()).for_each(re);
    }
    Ok(())
}

/// A tensor `name` of `dims` with `data_type` and little-endian `raw` bytes.
fn tensor(name: &str, dims: &[usize], data_type: i32, raw: Vec<u8>) -> TensorProto {
    let mut t = TensorProto::new();
    t.name = name.to_string();
    t.dims = dims.iter().map(|&d| d as i64).collect();
    t.data_type = data_type;
    t.raw_data = Bytes::from(raw);
    t
}

/// A float tensor (raw data).
pub fn tensor_f32(name: &str, dims: &[usize], data: &[f32]) -> TensorProto {
    let raw = data.iter().flat_map(|v| v.to_le_bytes()).collect();
    tensor(name, dims, FLOAT, raw)
}

/// An int64 tensor (raw data).
pub fn tensor_i64(name: &str, dims: &[usize], data: &[i64]) -> TensorProto {
    let raw = data.iter().flat_map(|v| v.to_le_bytes()).collect();
    tensor(name, dims, INT64, raw)
}

/// A float input or output `name` of static `shape`.
pub fn value_info(name: &str, shape: &[usize]) -> ValueInfoProto {
    let mut v = ValueInfoProto::new();
    v.name = name.to_string();
    let tt = v.type_.mut_or_insert_default().mut_tensor_type();
    tt.elem_type = FLOAT;
    let s = tt.shape.mut_or_insert_default();
    for &d in shape {
        s.dim.push(Default::default());
        if let Some(dim) = s.dim.last_mut() {
            dim.set_dim_value(d as i64);
        }
    }
    v
}

/// An attribute value for [`attr`].
pub enum Attr<'a> {
    /// `INT`.
    Int(i64),
    /// `INTS`.
    Ints(Vec<i64>),
    /// `FLOAT`.
    Float(f32),
    /// `STRING`.
    Str(&'a str),
    /// `TENSOR`.
    Tensor(Box<TensorProto>),
}

/// The attribute `name` = `a`.
pub fn attr(name: &str, a: Attr<'_>) -> AttributeProto {
    let mut m = AttributeProto::new();
    m.name = name.to_string();
    let ty = match a {
        Attr::Float(v) => {
            m.f = v;
            AttributeType::FLOAT
        }
        Attr::Int(v) => {
            m.i = v;
            AttributeType::INT
        }
        Attr::Str(s) => {
            m.s = Bytes::copy_from_slice(s.as_bytes());
            AttributeType::STRING
        }
        Attr::Tensor(t) => {
            m.t = protobuf::MessageField(Some(t));
            AttributeType::TENSOR
        }
        Attr::Ints(v) => {
            m.ints = v;
            AttributeType::INTS
        }
    };
    m.type_ = EnumOrUnknown::new(ty);
    m
}

/// The values of a tensor, as the importer keeps them.
#[derive(Clone, Debug, PartialEq)]
pub enum Data {
    /// FLOAT.
    F32(Vec<f32>),
    /// INT64 or INT32 (widened).
    I64(Vec<i64>),
}

/// The shape and values of `t`, checked: dims non-negative with a product that fits, element
/// type FLOAT, INT32 or INT64, data in `raw_data` or the typed field, of exactly that many
/// elements; external data refused. Errors name the tensor.
pub fn read_tensor(t: &TensorProto) -> Result<(Vec<usize>, Data)> {
    let bad = |m: String| Err(Error::invalid(format!("tensor `{}`: {m}", t.name)));
    if !t.external_data.is_empty() {
        return bad(
            "external data is not supported (save the model with the weights inside)".into(),
        );
    }
    if t.segment.is_some() {
        return bad("segmented tensors are not supported".into());
    }
    let mut dims = Vec::with_capacity(t.dims.len());
    let mut n: usize = 1;
    for &d in &t.dims {
        let Ok(d) = usize::try_from(d) else {
            return bad(format!("negative dimension {d}"));
        };
        n = match n.checked_mul(d) {
            Some(v) if v <= crate::limits::MAX_ONNX_TENSOR_ELEMENTS => v,
            _ => {
                return bad(format!(
                    "more than {} elements",
                    crate::limits::MAX_ONNX_TENSOR_ELEMENTS
                ))
            }
        };
        dims.push(d);
    }
    // Little-endian raw bytes of `width` per element, or the typed field.
    fn values<T: Clone>(
        raw: &[u8],
        width: usize,
        typed: &[T],
        n: usize,
        from_le: impl Fn(&[u8]) -> T,
    ) -> std::result::Result<Vec<T>, String> {
        if !raw.is_empty() {
            if raw.len() != n * width {
                return Err(format!(
                    "{} raw bytes for {n} elements of {width}",
                    raw.len()
                ));
            }
            Ok(raw.chunks_exact(width).map(from_le).collect())
        } else if typed.len() == n {
            Ok(typed.to_vec())
        } else {
            Err(format!("{} values for {n} elements", typed.len()))
        }
    }
    let le4 = |c: &[u8]| [c[0], c[1], c[2], c[3]];
    let raw = &t.raw_data;
    let data = match t.data_type {
        FLOAT => values(raw, 4, &t.float_data, n, |c| f32::from_le_bytes(le4(c))).map(Data::F32),
        INT64 => values(raw, 8, &t.int64_data, n, |c| {
            i64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]])
        })
        .map(Data::I64),
        INT32 => values(raw, 4, &t.int32_data, n, |c| i32::from_le_bytes(le4(c)))
            .map(|v| Data::I64(v.into_iter().map(i64::from).collect())),
        other => Err(format!(
            "element type {other} is not supported (FLOAT, INT32 and INT64 are)"
        )),
    };
    let data = match data {
        Ok(d) => d,
        Err(m) => return bad(m),
    };
    Ok((dims, data))
}

/// The static float shape of a graph input or output, or an error naming it: a tensor type
/// of element type FLOAT with every dimension a fixed value.
pub fn static_shape(v: &ValueInfoProto) -> Result<Vec<usize>> {
    let bad = |m: &str| {
        Err(Error::invalid(format!(
            "graph input or output `{}`: {m}",
            v.name
        )))
    };
    if !v.type_.has_tensor_type() {
        return bad("not a tensor");
    }
    let tt = v.type_.tensor_type();
    if tt.elem_type != FLOAT {
        return bad(&format!(
            "element type {} is not supported (FLOAT is)",
            tt.elem_type
        ));
    }
    let Some(shape) = tt.shape.as_ref() else {
        return bad("no shape");
    };
    let mut dims = Vec::with_capacity(shape.dim.len());
    let mut n: usize = 1;
    for d in &shape.dim {
        if !d.has_dim_value() || d.dim_value() < 0 {
            return bad(
                "dynamic dimension (export with fixed input sizes: torch.onnx.export without dynamic_axes)",
            );
        }
        let v = d.dim_value() as usize;
        n = match n.checked_mul(v) {
            Some(n) if n <= crate::limits::MAX_ONNX_TENSOR_ELEMENTS => n,
            _ => {
                return bad(&format!(
                    "more than {} elements",
                    crate::limits::MAX_ONNX_TENSOR_ELEMENTS
                ))
            }
        };
        dims.push(v);
    }
    Ok(dims)
}
