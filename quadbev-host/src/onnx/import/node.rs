//! One ONNX node as the importer reads it: its attributes by name with their types checked,
//! and the refusal that names the node, its op type and what is supported.

use super::super::schema::{read_tensor, AttributeProto, AttributeType, Data, NodeProto};
use crate::{Error, Result};

/// A node and the name it is reported under (its own, or its first output's when empty).
pub struct OnnxNode<'a> {
    /// The node.
    pub proto: &'a NodeProto,
    /// Name in errors and in the float graph.
    pub name: String,
}

impl<'a> OnnxNode<'a> {
    /// Wraps `proto`.
    pub fn new(proto: &'a NodeProto) -> Self {
        let name = if proto.name.is_empty() {
            proto.output.first().cloned().unwrap_or_default()
        } else {
            proto.name.clone()
        };
        OnnxNode { proto, name }
    }

    /// The op type.
    pub fn op(&self) -> &str {
        &self.proto.op_type
    }

    /// An error naming this node and its op type.
    pub fn error(&self, msg: impl std::fmt::Display) -> Error {
        Error::invalid(format!(
            "ONNX node `{}` ({}): {msg}",
            self.name, self.proto.op_type
        ))
    }

    fn find(&self, name: &str) -> Option<&'a AttributeProto> {
        self.proto.attribute.iter().find(|a| a.name == name)
    }

    fn typed(&self, name: &str, want: AttributeType) -> Result<Option<&'a AttributeProto>> {
        match self.find(name) {
            None => Ok(None),
            Some(a) if a.type_.enum_value() == Ok(want) => Ok(Some(a)),
            Some(a) => Err(self.error(format!(
                "attribute `{name}` has type {:?}, expected {want:?}",
                a.type_
            ))),
        }
    }

    /// Integer attribute `name`, or `default`.
    pub fn int(&self, name: &str, default: i64) -> Result<i64> {
        Ok(self
            .typed(name, AttributeType::INT)?
            .map_or(default, |a| a.i))
    }

    /// Float attribute `name`, or `default`.
    pub fn float(&self, name: &str, default: f32) -> Result<f32> {
        Ok(self
            .typed(name, AttributeType::FLOAT)?
            .map_or(default, |a| a.f))
    }

    /// Integer list attribute `name` (`None` when absent).
    pub fn ints(&self, name: &str) -> Result<Option<Vec<i64>>> {
        Ok(self
            .typed(name, AttributeType::INTS)?
            .map(|a| a.ints.clone()))
    }

    /// String attribute `name`, or `default`.
    pub fn string(&self, name: &str, default: &str) -> Result<String> {
        match self.typed(name, AttributeType::STRING)? {
            None => Ok(default.to_string()),
            Some(a) => String::from_utf8(a.s.to_vec())
                .map_err(|_| self.error(format!("attribute `{name}` is not UTF-8"))),
        }
    }

    /// Tensor attribute `name` (`None` when absent), read and checked.
    pub fn tensor(&self, name: &str) -> Result<Option<(Vec<usize>, Data)>> {
        match self.typed(name, AttributeType::TENSOR)? {
            None => Ok(None),
            Some(a) => {
                let t =
                    a.t.as_ref()
                        .ok_or_else(|| self.error(format!("attribute `{name}` has no tensor")))?;
                read_tensor(t)
                    .map(Some)
                    .map_err(|e| self.error(format!("attribute `{name}`: {e}")))
            }
        }
    }

    /// Refuses every attribute not in `known` (an attribute the importer would ignore could
    /// change the op's meaning).
    pub fn only_attributes(&self, known: &[&str]) -> Result<()> {
        match self
            .proto
            .attribute
            .iter()
            .find(|a| !known.contains(&a.name.as_str()))
        {
            None => Ok(()),
            Some(a) => Err(self.error(format!(
                "attribute `{}` is not supported (supported: {})",
                a.name,
                if known.is_empty() {
                    "none".to_string()
                } else {
                    known.join(", ")
                }
            ))),
        }
    }

    /// Input `k`'s name (`None` when absent or the empty optional name).
    pub fn input(&self, k: usize) -> Option<&'a str> {
        self.proto
            .input
            .get(k)
            .map(String::as_str)
            .filter(|s| !s.is_empty())
    }

    /// The single output's name.
    pub fn output(&self) -> Result<&'a str> {
        match self.proto.output.as_slice() {
            [o] if !o.is_empty() => Ok(o),
            _ => Err(self.error(format!(
                "{} outputs; the importer lowers nodes with one output",
                self.proto.output.len()
            ))),
        }
    }
}
