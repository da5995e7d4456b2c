//! The fused classifier op (`ConvArgmax`, `quadbev_core::exec::op::ConvArgmaxOp`) against the
//! pair it replaces, a 1x1 `Conv2d` writing int8 logits then an `Argmax` over channel groups:
//! the same class indices, byte for byte, on the reference and the dispatch kernels, over
//! random shapes (tiles of one row to many, rows not divisible into tiles evenly, a row above
//! the tile size), zero points, clamps that make ties frequent (ties go to the lowest class),
//! and every load rule of the op is an error that names it.

mod common;
use common::graph::run_graph;

use proptest::prelude::*;
use quadbev_core::exec::graph::{Elem, Head};
use quadbev_core::exec::op::{OpKind, OpParams};
use quadbev_core::exec::{ExecPath, Input};
use quadbev_core::fixed_point::QuantizedMultiplier;
use quadbev_core::kernels::conv::Conv2dParams;
use quadbev_core::kernels::{Clamp, Nhwc};
use quadbev_host::blob::graph_writer::{GraphBuilder, TensorSpec};
use quadbev_rng::XorShift64;

#[derive(Debug, Clone, Copy)]
struct Case {
    h: usize,
    w: usize,
    ic: usize,
    groups: usize,
    classes: usize,
    x_zp: i32,
    logit_zp: i32,
    clamp: Clamp,
    seed: u64,
}

struct Data {
    weights: Vec<i8>,
    bias: Vec<i32>,
    multipliers: Vec<QuantizedMultiplier>,
    image: Vec<i8>,
}

fn data(c: &Case) -> Data {
    let mut r = XorShift64::new(c.seed);
    let oc = c.groups * c.classes;
    Data {
        weights: (0..oc * c.ic).map(|_| r.weight_i8()).collect(),
        bias: (0..oc)
            .map(|_| (r.next_u64() % 4001) as i32 - 2000)
            .collect(),
        multipliers: (0..oc)
            .map(|_| QuantizedMultiplier::from_real(r.range_f64(0.0005, 0.02)).unwrap())
            .collect(),
        image: (0..c.h * c.w * c.ic).map(|_| r.next_u64() as i8).collect(),
    }
}

fn class_tensor(c: &Case) -> TensorSpec {
    TensorSpec {
        shape: Nhwc::new(1, c.h, c.w, c.groups),
        elem: Elem::U8,
        scale: 1.0,
        zero_point: 0,
        persistent: false,
        external: false,
    }
}

/// The unfused pair (`fused` false) or the fused op, input `x` to u8 classes.
fn graph(c: &Case, d: &Data, fused: bool) -> GraphBuilder {
    let mut b = GraphBuilder::new();
    let x = b.tensor(Nhwc::new(1, c.h, c.w, c.ic), 0.05, c.x_zp);
    b.input(x);
    let y = b.tensor_spec(class_tensor(c));
    if fused {
        b.conv_argmax(
            Head::Occ,
            x,
            y,
            &d.weights,
            Some(&d.bias),
            &d.multipliers,
            c.classes,
            c.logit_zp,
            c.clamp,
        );
    } else {
        let oc = c.groups * c.classes;
        let logits = b.tensor(Nhwc::new(1, c.h, c.w, oc), 0.1, c.logit_zp);
        let p = Conv2dParams::square(1);
        b.conv2d(
            Head::Occ,
            x,
            logits,
            &p,
            &d.weights,
            Some(&d.bias),
            &d.multipliers,
            c.clamp,
        );
        b.argmax_groups(Head::Occ, logits, y, c.classes);
    }
    b.output(y);
    b
}

/// The classes `b` computes on `path`, or the load error.
fn classes(b: &GraphBuilder, d: &Data, path: ExecPath) -> Result<Vec<u8>, String> {
    let out = run_graph(b, &[Input::I8(&d.image)], path, None)?;
    Ok(out.iter().map(|&v| v as u8).collect())
}

fn check(c: Case) {
    let d = data(&c);
    let want = classes(&graph(&c, &d, false), &d, ExecPath::Reference).unwrap();
    assert!(want.iter().all(|&k| (k as usize) < c.classes));
    for path in [ExecPath::Reference, ExecPath::Dispatch] {
        let got = classes(&graph(&c, &d, true), &d, path).unwrap();
        assert_eq!(got, want, "{c:?} {path:?}");
    }
}

#[test]
fn hand_cases_equal_conv_then_argmax() {
    let base = Case {
        h: 5,
        w: 6,
        ic: 8,
        groups: 3,
        classes: 4,
        x_zp: -3,
        logit_zp: 7,
        clamp: Clamp::NONE,
        seed: 1,
    };
    check(base);
    // Ties everywhere: a clamp of three codes, the lowest class wins each tie.
    check(Case {
        clamp: Clamp { min: -1, max: 1 },
        seed: 2,
        ..base
    });
    // One class per group (always class 0), one group of 256 classes.
    check(Case {
        classes: 1,
        groups: 5,
        seed: 3,
        ..base
    });
    check(Case {
        classes: 256,
        groups: 1,
        h: 3,
        w: 2,
        seed: 4,
        ..base
    });
    // A row of 70 x 256 codes is above the tile size: one row per tile; 7 rows (prime).
    check(Case {
        h: 7,
        w: 70,
        ic: 16,
        groups: 16,
        classes: 16,
        seed: 5,
        ..base
    });
    // The occupancy head's layout at `tiny`: 8 height bins x 18 classes.
    check(Case {
        h: 40,
        w: 40,
        ic: 32,
        groups: 8,
        classes: 18,
        seed: 6,
        ..base
    });
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]
    #[test]
    fn random_cases_equal_conv_then_argmax(
        h in 1usize..10, w in 1usize..24, ic in 1usize..24, groups in 1usize..6,
        classes in 1usize..24, x_zp in -128i32..128, logit_zp in -128i32..128,
        lo in -128i32..128, span in 0i32..256, seed in 1u64..u64::MAX,
    ) {
        let min = lo;
        let max = (lo + span).min(127);
        check(Case {
            h, w, ic, groups, classes, x_zp, logit_zp,
            clamp: Clamp { min: min as i8, max: max as i8 },
            seed,
        });
    }
}

/// Each broken rule of the op is a load error naming the op and its kind.
#[test]
fn broken_rules_are_load_errors_naming_the_op() {
    let c = Case {
        h: 2,
        w: 3,
        ic: 4,
        groups: 2,
        classes: 3,
        x_zp: 0,
        logit_zp: 0,
        clamp: Clamp::NONE,
        seed: 9,
    };
    let d = data(&c);
    let ok = graph(&c, &d, true);
    assert!(classes(&ok, &d, ExecPath::Dispatch).is_ok());
    type Break = fn(&mut GraphBuilder);
    let breaks: [(&str, Break); 6] = [
        ("classes 0", |b| {
            if let OpParams::ConvArgmax(p) = &mut b.ops[0].params {
                p.classes = 0;
            }
        }),
        ("classes not dividing the weights", |b| {
            if let OpParams::ConvArgmax(p) = &mut b.ops[0].params {
                p.classes = 2;
            }
        }),
        ("output i8", |b| b.tensors[1].elem = Elem::I8),
        ("output channels", |b| b.tensors[1].shape.c = 3),
        ("output rows", |b| b.tensors[1].shape.h = 1),
        ("no multipliers", |b| b.ops[0].quant = (0, 0)),
    ];
    for (what, f) in breaks {
        let mut b = graph(&c, &d, true);
        f(&mut b);
        let e = classes(&b, &d, ExecPath::Dispatch).unwrap_err();
        assert!(
            e.contains("op 0 (conv_argmax)") || e.contains("conv argmax"),
            "{what}: {e}"
        );
    }
    // A logit zero point outside int8 cannot even be read back.
    let mut b = graph(&c, &d, true);
    if let OpParams::ConvArgmax(p) = &mut b.ops[0].params {
        p.logit_zero_point = 200;
    }
    assert!(classes(&b, &d, ExecPath::Dispatch).is_err());
    assert_eq!(OpKind::from_u8(14), Some(OpKind::ConvArgmax));
}
