//! The op definitions (`quadbev_core::exec::op`): every kind's parameters survive an
//! encode / decode round trip through the record, and the decoder rejects what the encoder can
//! never write (negative sizes, unused slots set, bad flags and clamps) with the rule's name.

use proptest::prelude::*;
use quadbev_core::exec::op::{
    AddOp, ArgmaxOp, BevPoolOp, ConvOp, DataRef, Op, OpKind, OpParams, PoolOp, ResampleOp,
    TransposeConvOp, UpsampleOp, OP_RECORD_LEN, PARAMS_OFFSET,
};
use quadbev_core::exec::Head;
use quadbev_core::kernels::conv::Padding;
use quadbev_core::kernels::pool::PoolParams;
use quadbev_core::kernels::softmax::SoftmaxParams;
use quadbev_core::kernels::Clamp;

fn clamp() -> impl Strategy<Value = Clamp> {
    (any::<i8>(), any::<i8>()).prop_map(|(a, b)| Clamp {
        min: a.min(b),
        max: a.max(b),
    })
}

fn size() -> impl Strategy<Value = usize> {
    0usize..=i32::MAX as usize
}

fn padding() -> impl Strategy<Value = Padding> {
    (size(), size(), size(), size()).prop_map(|(top, bottom, left, right)| Padding {
        top,
        bottom,
        left,
        right,
    })
}

/// Any parameters of any kind.
fn params() -> impl Strategy<Value = OpParams> {
    prop_oneof![
        (
            (size(), size(), size(), size(), size(), size()),
            padding(),
            size(),
            clamp()
        )
            .prop_map(|((kh, kw, sh, sw, dh, dw), padding, groups, clamp)| {
                OpParams::Conv2d(ConvOp {
                    kernel_h: kh,
                    kernel_w: kw,
                    stride_h: sh,
                    stride_w: sw,
                    dilation_h: dh,
                    dilation_w: dw,
                    padding,
                    groups,
                    clamp,
                })
            }),
        (size(), size(), size(), size(), padding(), clamp()).prop_map(
            |(kh, kw, sh, sw, padding, clamp)| {
                OpParams::TransposeConv2d(TransposeConvOp {
                    kernel_h: kh,
                    kernel_w: kw,
                    stride_h: sh,
                    stride_w: sw,
                    padding,
                    clamp,
                })
            }
        ),
        (any::<i32>(), clamp())
            .prop_map(|(left_shift, clamp)| OpParams::Add(AddOp { left_shift, clamp })),
        Just(OpParams::Lut),
        Just(OpParams::Concat),
        (
            (size(), size(), size(), size()),
            (size(), size(), size(), size()),
            clamp(),
            any::<bool>()
        )
            .prop_map(|((kh, kw, sh, sw), (pt, pb, pl, pr), clamp, avg)| {
                let p = PoolOp(PoolParams {
                    kernel_h: kh,
                    kernel_w: kw,
                    stride_h: sh,
                    stride_w: sw,
                    pad_top: pt,
                    pad_bottom: pb,
                    pad_left: pl,
                    pad_right: pr,
                    clamp,
                });
                if avg {
                    OpParams::AvgPool(p)
                } else {
                    OpParams::MaxPool(p)
                }
            }),
        (size(), size(), any::<bool>(), any::<bool>()).prop_map(|(fh, fw, b, a)| {
            OpParams::Upsample(UpsampleOp {
                factor_h: fh,
                factor_w: fw,
                bilinear: b,
                align_corners: a,
            })
        }),
        any::<bool>().prop_map(|a| OpParams::Resample(ResampleOp { align_corners: a })),
        (any::<i32>(), any::<i32>(), any::<i32>()).prop_map(|(m, s, d)| {
            OpParams::Softmax(SoftmaxParams {
                input_beta_multiplier: m,
                input_beta_left_shift: s,
                diff_min: d,
            })
        }),
        size().prop_map(|classes| OpParams::Argmax(ArgmaxOp { classes })),
        (size(), size(), any::<bool>()).prop_map(|(kept, intervals, accumulate)| {
            OpParams::BevPool(BevPoolOp {
                kept,
                intervals,
                accumulate,
            })
        }),
        Just(OpParams::Requantize),
    ]
}

fn record(params: OpParams) -> Op {
    Op {
        params,
        head: Head::Lane,
        n_inputs: 2,
        inputs: [3, 1, 0, 0],
        output: 4,
        weights: DataRef { offset: 7, len: 9 },
        bias: DataRef::NONE,
        quant: DataRef { offset: 1, len: 2 },
        aux: DataRef::NONE,
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    /// encode -> decode is the identity on the parameters and on the whole record.
    #[test]
    fn params_round_trip(p in params()) {
        prop_assert_eq!(OpParams::decode(p.kind(), &p.encode()), Ok(p));
        let op = record(p);
        let bytes = op.encode_record().unwrap();
        prop_assert_eq!(Op::decode_record(&bytes, 5), Ok(op));
    }

    /// Any parameter slot changed: the decoder accepts it or names a rule, never panics, and
    /// what it accepts encodes back to the changed slots.
    #[test]
    fn changed_slots_decode_or_name_a_rule(p in params(), slot in 0usize..12, v in any::<i32>()) {
        let mut raw = p.encode();
        raw[slot] = v;
        match OpParams::decode(p.kind(), &raw) {
            Ok(q) => prop_assert_eq!(q.encode(), raw),
            Err(rule) => prop_assert!(!rule.is_empty()),
        }
    }
}

#[test]
fn every_kind_has_one_value_and_name() {
    for (k, kind) in OpKind::ALL.iter().enumerate() {
        assert_eq!(*kind as u8 as usize, k + 1);
        assert_eq!(OpKind::from_u8(*kind as u8), Some(*kind));
        assert!(OpKind::ALL[..k].iter().all(|o| o.name() != kind.name()));
    }
    assert_eq!(OpKind::from_u8(0), None);
    let past = OpKind::ALL.len() as u8 + 1;
    assert_eq!(OpKind::from_u8(past), None);
}

/// Hand-worked corruptions of a conv record and the rule each one names.
#[test]
fn conv_slot_corruptions_name_their_rule() {
    let conv = OpParams::Conv2d(ConvOp {
        kernel_h: 3,
        kernel_w: 3,
        stride_h: 1,
        stride_w: 1,
        dilation_h: 1,
        dilation_w: 1,
        padding: Padding::same(1),
        groups: 1,
        clamp: Clamp { min: 0, max: 127 },
    });
    let raw = conv.encode();
    assert_eq!(raw, [3, 3, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0x7F00]);
    let with = |slot: usize, v: i32| {
        let mut r = raw;
        r[slot] = v;
        OpParams::decode(OpKind::Conv2d, &r)
    };
    assert_eq!(with(6, -1), Err("negative conv parameter"));
    assert_eq!(with(11, 0x0010), Err("clamp min above max"));
    assert_eq!(with(11, 0x1_0000), Err("clamp high bits set"));
    let mut t = TransposeConvOp {
        kernel_h: 4,
        kernel_w: 4,
        stride_h: 2,
        stride_w: 2,
        padding: Padding::same(1),
        clamp: Clamp::NONE,
    };
    let mut r = OpParams::TransposeConv2d(t).encode();
    r[4] = 1;
    assert_eq!(
        OpParams::decode(OpKind::TransposeConv2d, &r),
        Err("transpose conv dilation slots not zero")
    );
    t.kernel_h = usize::MAX; // does not fit a slot: written as -1, which never decodes
    let r = OpParams::TransposeConv2d(t).encode();
    assert_eq!(r[0], -1);
    assert!(OpParams::decode(OpKind::TransposeConv2d, &r).is_err());
    let r = OpParams::Upsample(UpsampleOp {
        factor_h: 2,
        factor_w: 2,
        bilinear: true,
        align_corners: false,
    })
    .encode();
    let mut bad = r;
    bad[2] = 2;
    assert_eq!(
        OpParams::decode(OpKind::Upsample, &bad),
        Err("upsample mode not 0/1")
    );
    let mut bad = r;
    bad[7] = 1;
    assert_eq!(
        OpParams::decode(OpKind::Upsample, &bad),
        Err("unused parameter slot not zero")
    );
}

/// The record's byte layout: kind, head, input count, indices, slots at their offsets.
#[test]
fn record_layout_is_the_documented_one() {
    let op = record(OpParams::Argmax(ArgmaxOp { classes: 18 }));
    let b = op.encode_record().unwrap();
    assert_eq!(b.len(), OP_RECORD_LEN);
    assert_eq!(&b[..4], &[11, Head::Lane as u8, 2, 0]);
    assert_eq!(&b[4..8], &4u32.to_le_bytes());
    assert_eq!(&b[8..12], &3u32.to_le_bytes());
    assert_eq!(&b[16..20], &u32::MAX.to_le_bytes());
    assert_eq!(&b[PARAMS_OFFSET..PARAMS_OFFSET + 4], &18i32.to_le_bytes());
    assert_eq!(&b[72..80], &[7, 0, 0, 0, 9, 0, 0, 0]);
    let mut bad = b;
    bad[0] = 99;
    assert_eq!(Op::decode_record(&bad, 5), Err("unknown op kind"));
    let mut bad = b;
    bad[16] = 0;
    assert_eq!(
        Op::decode_record(&bad, 5),
        Err("unused input slot not 0xFFFFFFFF")
    );
    assert_eq!(Op::decode_record(&b, 4), Err("tensor index out of range"));
}
