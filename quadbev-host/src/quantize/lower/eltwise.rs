//! Add (TFLite's int8 add, a fused ReLU as its clamp), the activations (256-entry tables) and
//! Concat (one requantization per input, or none where the input shares the output's scale).

use quadbev_core::fixed_point::QuantizedMultiplier;
use quadbev_core::kernels::add::AddParams;
use quadbev_core::kernels::concat::ConcatRequant;

use super::{Lowering, Target};
use crate::graph::{Activation, Node};
use crate::quantize::lut::{build_lut, hard_sigmoid, hard_swish, sigmoid, silu, softplus};
use crate::{Error, Result};

/// Add: each input rescaled into a common 2^20 domain, then requantized.
pub(super) fn add(cx: &mut Lowering<'_>, n: &Node, to: Target) -> Result<()> {
    let a = cx.input(n.inputs[0])?;
    let c = cx.input(n.inputs[1])?;
    let qa = cx.quant(n.inputs[0])?;
    let qb = cx.quant(n.inputs[1])?;
    let qo = cx.quant(to.tensor)?;
    let mut p = AddParams::from_scales(
        (qa.scale, qa.zero_point),
        (qb.scale, qb.zero_point),
        (qo.scale, qo.zero_point),
        to.clamp,
    )
    .map_err(|e| Error::invalid(format!("{}: {e}", n.name)))?;
    p.rounding = cx.rounding;
    let y = cx.new_tensor(to.tensor)?;
    cx.b.add(to.head, a, c, y, &p);
    Ok(())
}

/// SiLU, LeakyReLU, sigmoid, softplus, hard sigmoid, hard swish and an unfused ReLU: a 256-entry table from the input
/// codes to the output codes.
pub(super) fn activation(cx: &mut Lowering<'_>, n: &Node, a: Activation, to: Target) -> Result<()> {
    let x = cx.input(n.inputs[0])?;
    let qi = cx.quant(n.inputs[0])?;
    let qo = cx.quant(to.tensor)?;
    let table = match a {
        Activation::Relu => build_lut(|v| v.max(0.0), qi, qo)?,
        Activation::Silu => build_lut(silu, qi, qo)?,
        Activation::LeakyRelu(alpha) => {
            build_lut(|v| if v >= 0.0 { v } else { alpha as f64 * v }, qi, qo)?
        }
        Activation::Sigmoid => build_lut(sigmoid, qi, qo)?,
        Activation::Softplus => build_lut(softplus, qi, qo)?,
        Activation::HardSigmoid { alpha, beta } => {
            build_lut(|v| hard_sigmoid(v, alpha as f64, beta as f64), qi, qo)?
        }
        Activation::HardSwish => build_lut(hard_swish, qi, qo)?,
    };
    let y = cx.new_tensor(to.tensor)?;
    cx.b.lut(to.head, x, y, &table);
    Ok(())
}

/// Concat (at most 4 inputs): input `k` requantized by `a_k * s_k / s_out` (`a_k` its branch
/// gain), or copied as it is when that is the identity.
pub(super) fn concat(cx: &mut Lowering<'_>, n: &Node, to: Target) -> Result<()> {
    let qo = cx.quant(to.tensor)?;
    let mut xs = Vec::new();
    let mut rq = Vec::new();
    for (k, &t) in n.inputs.iter().enumerate() {
        xs.push(cx.input(t)?);
        let qi = cx.quant(t)?;
        let a = cx.concat_gains.get(&n.output).map_or(1.0, |gk| gk[k]);
        let shared =
            qi.zero_point == qo.zero_point && ((qi.scale * a) / qo.scale - 1.0).abs() < 1e-12;
        rq.push(if shared {
            ConcatRequant::IDENTITY
        } else {
            ConcatRequant {
                identity: false,
                input_zero_point: qi.zero_point,
                multiplier: QuantizedMultiplier::from_real(a * qi.scale / qo.scale)
                    .map_err(|e| Error::invalid(format!("{}: {e}", n.name)))?,
            }
        });
    }
    if xs.len() > 4 {
        return Err(Error::invalid(format!(
            "{}: concat of {} inputs (at most 4)",
            n.name,
            xs.len()
        )));
    }
    let y = cx.new_tensor(to.tensor)?;
    cx.b.concat(to.head, &xs, y, &rq);
    Ok(())
}
