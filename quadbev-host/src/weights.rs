//! Weights of a [`Graph`]: deterministic synthetic weights from a seed, and safetensors files.
//!
//! Names and layouts are PyTorch's (see `graph::build`): a convolution's `{node}.weight` is
//! `[out][in/groups][kh][kw]` with its batch norm already folded in, `{node}.bias` is `[out]`;
//! transposed convolutions are `[in][out][kh][kw]`; `nn.Linear` weights are `[out][in]`.
//! Safetensors files hold F32 tensors under exactly these names.
//!
//! Synthetic weights (`synthetic`): each tensor from its own [`SplitMix64`] stream, seeded by
//! (seed, name), so adding a layer does not change the others. Kaiming-uniform weights
//! (variance 2 / fan_in, He-style for ReLU), then a synthetic batch norm folded in: per output channel
//! gamma in [0.9, 1.1], beta and running mean in [-0.1, 0.1], running var in [0.8, 1.2], eps 1e-5:
//! w' = w * gamma / sqrt(var + eps), b' = beta - mean * gamma / sqrt(var + eps).
//! Plain biases are uniform in [-0.05, 0.05]; CenterPoint's heatmap bias is -2.19.

use std::collections::BTreeMap;
use std::path::Path;

use quadbev_rng::{SplitMix64, GOLDEN_GAMMA};

use crate::graph::{BiasInit, Graph, Op};
use crate::{Error, Result};

/// A weight value: shape and data.
#[derive(Clone, Debug, PartialEq)]
pub struct WeightTensor {
    /// Shape.
    pub shape: Vec<usize>,
    /// Row-major f32 data.
    pub data: Vec<f32>,
}

/// Weights by name.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Weights {
    /// The tensors.
    pub tensors: BTreeMap<String, WeightTensor>,
}

/// The stream of weight tensor `name`: [`SplitMix64`] seeded with the FNV-1a 64 hash of the
/// name XOR `seed` times the golden-ratio constant, so that each tensor has its own stream.
fn stream(seed: u64, name: &str) -> SplitMix64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for b in name.bytes() {
        h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
    }
    SplitMix64::new(h ^ seed.wrapping_mul(GOLDEN_GAMMA))
}

fn kaiming(seed: u64, name: &str, len: usize, fan_in: usize) -> Vec<f32> {
    let bound = (6.0 / fan_in.max(1) as f32).sqrt();
    let mut r = stream(seed, name);
    (0..len).map(|_| r.range(-bound, bound)).collect()
}

impl Weights {
    /// Deterministic synthetic weights for every weight of `graph`.
    pub fn synthetic(graph: &Graph, seed: u64) -> Self {
        let mut tensors = BTreeMap::new();
        for node in &graph.nodes {
            let (c, transposed) = match &node.op {
                Op::Conv2d(c) => (c, false),
                Op::ConvTranspose2d(c) => (c, true),
                Op::Linear {
                    in_f,
                    out_f,
                    weight,
                    bias,
                } => {
                    let w = kaiming(seed, weight, in_f * out_f, *in_f);
                    let mut r = stream(seed, bias);
                    let b = (0..*out_f).map(|_| r.range(-0.05, 0.05)).collect();
                    tensors.insert(
                        weight.clone(),
                        WeightTensor {
                            shape: vec![*out_f, *in_f],
                            data: w,
                        },
                    );
                    tensors.insert(
                        bias.clone(),
                        WeightTensor {
                            shape: vec![*out_f],
                            data: b,
                        },
                    );
                    continue;
                }
                // No weights.
                Op::Act(_)
                | Op::MaxPool { .. }
                | Op::AvgPool { .. }
                | Op::Add
                | Op::Concat
                | Op::Upsample { .. }
                | Op::GridSample { .. }
                | Op::Softmax
                | Op::Reshape
                | Op::BevPool => continue,
            };
            let k = c.kernel[0] * c.kernel[1];
            let cog = c.out_ch / c.groups;
            let cig = c.in_ch / c.groups;
            let (shape, fan_in) = if transposed {
                // Each output sees in_ch * k / stride^2 taps on average.
                (
                    vec![c.in_ch, cog, c.kernel[0], c.kernel[1]],
                    (cig * k / (c.stride * c.stride)).max(1),
                )
            } else {
                (vec![c.out_ch, cig, c.kernel[0], c.kernel[1]], cig * k)
            };
            let mut w = kaiming(seed, &c.weight, shape.iter().product(), fan_in);
            let mut r = stream(seed, &c.bias);
            let bias: Vec<f32> = match c.bias_init {
                BiasInit::Const(v) => vec![v; c.out_ch],
                BiasInit::Plain => (0..c.out_ch).map(|_| r.range(-0.05, 0.05)).collect(),
                BiasInit::FoldedBn => {
                    let mut b = Vec::with_capacity(c.out_ch);
                    for oc in 0..c.out_ch {
                        let gamma = r.range(0.9, 1.1);
                        let beta = r.range(-0.1, 0.1);
                        let mean = r.range(-0.1, 0.1);
                        let var = r.range(0.8, 1.2);
                        let s = gamma / (var + 1e-5).sqrt();
                        if transposed {
                            for ic in 0..c.in_ch {
                                let o = oc % cog;
                                for v in &mut w[(ic * cog + o) * k..(ic * cog + o + 1) * k] {
                                    *v *= s;
                                }
                            }
                        } else {
                            for v in &mut w[oc * cig * k..(oc + 1) * cig * k] {
                                *v *= s;
                            }
                        }
                        b.push(beta - mean * s);
                    }
                    b
                }
            };
            tensors.insert(c.weight.clone(), WeightTensor { shape, data: w });
            tensors.insert(
                c.bias.clone(),
                WeightTensor {
                    shape: vec![c.out_ch],
                    data: bias,
                },
            );
        }
        Weights { tensors }
    }

    /// The tensor `name` with exactly `shape`, or an error naming it.
    pub fn get(&self, name: &str, shape: &[usize]) -> Result<&[f32]> {
        let t = self
            .tensors
            .get(name)
            .ok_or_else(|| Error::invalid(format!("weight `{name}` is missing")))?;
        if t.shape != shape {
            return Err(Error::invalid(format!(
                "weight `{name}` has shape {:?}, expected {shape:?}",
                t.shape
            )));
        }
        Ok(&t.data)
    }

    /// Checks that every weight of `graph` is present with its shape.
    pub fn check(&self, graph: &Graph) -> Result<()> {
        for w in &graph.weights {
            self.get(&w.name, &w.shape)?;
        }
        Ok(())
    }

    /// Reads a safetensors file and checks it against `graph` (every weight present, F32, with
    /// the graph's shape; the error names the tensor). Extra tensors are ignored.
    ///
    /// Every error names the file, and the tensor where one is at fault; errors of the
    /// `safetensors` reader itself (a malformed header) say so.
    pub fn load_safetensors(path: &Path, graph: &Graph) -> Result<Self> {
        let bytes = crate::limits::read_bounded(path, crate::limits::MAX_WEIGHTS_FILE_BYTES)?;
        Self::from_safetensors_bytes(&bytes, graph).map_err(|e| match e {
            Error::Invalid(m) => Error::format(path.display().to_string(), m),
            Error::Format { what, msg } => {
                Error::format(path.display().to_string(), format!("{what}: {msg}"))
            }
            other => other,
        })
    }

    /// [`Weights::load_safetensors`] from bytes.
    pub fn from_safetensors_bytes(bytes: &[u8], graph: &Graph) -> Result<Self> {
        let st = safetensors::SafeTensors::deserialize(bytes)
            .map_err(|e| Error::format("safetensors header", e))?;
        let mut tensors = BTreeMap::new();
        for w in &graph.weights {
            let view = st.tensor(&w.name).map_err(|e| match e {
                safetensors::SafeTensorError::TensorNotFound(_) => {
                    Error::invalid(format!("weight `{}` is missing", w.name))
                }
                e => Error::invalid(format!("weight `{}`: safetensors: {e}", w.name)),
            })?;
            if view.dtype() != safetensors::Dtype::F32 {
                return Err(Error::invalid(format!(
                    "weight `{}` is {:?}, expected F32",
                    w.name,
                    view.dtype()
                )));
            }
            if view.shape() != w.shape.as_slice() {
                return Err(Error::invalid(format!(
                    "weight `{}` has shape {:?}, expected {:?}",
                    w.name,
                    view.shape(),
                    w.shape
                )));
            }
            let want = w.shape.iter().product::<usize>().checked_mul(4);
            if want != Some(view.data().len()) {
                return Err(Error::invalid(format!(
                    "weight `{}` has {} data bytes, its shape {:?} needs {}",
                    w.name,
                    view.data().len(),
                    w.shape,
                    want.map_or_else(|| "more than 2^64".into(), |n| n.to_string())
                )));
            }
            let data = view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            tensors.insert(
                w.name.clone(),
                WeightTensor {
                    shape: w.shape.clone(),
                    data,
                },
            );
        }
        Ok(Weights { tensors })
    }

    /// The weights as safetensors bytes (F32, little endian).
    pub fn to_safetensors_bytes(&self) -> Result<Vec<u8>> {
        let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = self
            .tensors
            .iter()
            .map(|(n, t)| {
                (
                    n.clone(),
                    t.shape.clone(),
                    t.data.iter().flat_map(|v| v.to_le_bytes()).collect(),
                )
            })
            .collect();
        let mut views = Vec::with_capacity(bytes.len());
        for (n, s, d) in &bytes {
            let v = safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), d)
                .map_err(|e| Error::format(n.clone(), e))?;
            views.push((n.clone(), v));
        }
        safetensors::serialize(views, None).map_err(|e| Error::format("safetensors", e))
    }

    /// Writes the weights as a safetensors file (temporary file, then rename).
    pub fn save_safetensors(&self, path: &Path) -> Result<()> {
        let bytes = self.to_safetensors_bytes()?;
        crate::write_atomically(path, &bytes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::{build, NetConfig};

    #[test]
    fn synthetic_weights_are_deterministic_and_complete() {
        let g = build(&NetConfig::tiny()).unwrap();
        let a = Weights::synthetic(&g, 7);
        a.check(&g).unwrap();
        assert_eq!(a, Weights::synthetic(&g, 7));
        assert_ne!(a, Weights::synthetic(&g, 8));
        assert_eq!(a.get("det.heatmap.1.bias", &[10]).unwrap(), &[-2.19; 10]);
        // He-uniform: variance 2 / fan_in before the BN scale (0.9..1.1 / sqrt(0.8..1.2)).
        let w = a
            .get("backbone.stage2.cv3.0.weight", &[16, 16, 3, 3])
            .unwrap();
        let var = w.iter().map(|v| v * v).sum::<f32>() / w.len() as f32;
        let he = 2.0 / (16.0 * 9.0);
        assert!(var > 0.6 * he && var < 1.6 * he, "{var} vs {he}");
        let n: usize = a.tensors.values().map(|t| t.data.len()).sum();
        assert_eq!(n as u64, g.params_total());
    }

    #[test]
    fn safetensors_round_trip_and_named_errors() {
        let g = build(&NetConfig::tiny()).unwrap();
        let w = Weights::synthetic(&g, 1);
        let bytes = w.to_safetensors_bytes().unwrap();
        assert_eq!(Weights::from_safetensors_bytes(&bytes, &g).unwrap(), w);

        let mut missing = w.clone();
        missing.tensors.remove("neck.conv.1.bias");
        let e = Weights::from_safetensors_bytes(&missing.to_safetensors_bytes().unwrap(), &g)
            .unwrap_err();
        assert!(
            e.to_string().contains("`neck.conv.1.bias` is missing"),
            "{e}"
        );

        let mut bad = w.clone();
        bad.tensors.insert(
            "occ.predicter.0.weight".into(),
            WeightTensor {
                shape: vec![2, 3],
                data: vec![0.0; 6],
            },
        );
        let e =
            Weights::from_safetensors_bytes(&bad.to_safetensors_bytes().unwrap(), &g).unwrap_err();
        assert!(
            e.to_string()
                .contains("`occ.predicter.0.weight` has shape [2, 3], expected [32, 16]"),
            "{e}"
        );

        let dir = std::env::temp_dir().join(format!("qb-w-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("w.safetensors");
        w.save_safetensors(&f).unwrap();
        assert_eq!(Weights::load_safetensors(&f, &g).unwrap(), w);
        std::fs::remove_dir_all(&dir).ok();
    }
}
