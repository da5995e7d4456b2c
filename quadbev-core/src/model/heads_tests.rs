//! Tests of the Heads section on its own: round trips, every field rejected with its error,
//! roles and records that do not fit together, and no panic on any byte. The checks against a
//! graph are tested on the host (`quadbev-host/tests/heads.rs`), which builds graphs.

use super::*;
use crate::decode::det::DetGroup;
use proptest::prelude::*;

fn grid(rows: usize, cols: usize, cell: f32) -> HeadGrid {
    HeadGrid {
        grid: BevGrid {
            x_min: -8.0,
            y_min: -6.5,
            cell,
        },
        rows,
        cols,
    }
}

/// Every head decoded: detection in three groups, map 6 classes, lanes 4, occupancy 4 x 5.
fn settings() -> HeadSettings {
    let mut groups = Vec::new();
    for (first_class, classes, nms_radius) in [(0u8, 1usize, 4.0f32), (1, 2, 12.0), (3, 7, 0.175)] {
        groups
            .push(DetGroup {
                first_class,
                classes,
                nms_radius,
            })
            .unwrap();
    }
    HeadSettings {
        det: Some(DetHead {
            grid: grid(8, 9, 2.0),
            config: DetConfig {
                score_threshold: 0.1,
                max_per_task: 83,
            },
            top_k: 500,
            groups,
        }),
        map: Some(MapHead {
            grid: grid(10, 10, 1.6),
            classes: 6,
        }),
        lane: Some(LaneHead {
            grid: grid(16, 18, 1.0),
            config: LaneConfig {
                confidence_threshold: -0.7,
                cluster_distance: 6.0,
                min_cells: 3,
            },
            classes: 4,
        }),
        occ: Some(OccHead {
            grid: grid(8, 8, 2.0),
            config: OccConfig {
                nz: 4,
                classes: 5,
                free_class: 4,
            },
            z_min: -1.0,
            z_step: 1.6,
        }),
    }
}

/// The 12 decoded roles of a model with occupancy logits (not `occ.classes`, its
/// alternative) in a shuffled order with two undecoded outputs among them.
fn outputs() -> std::vec::Vec<OutputRole> {
    let decoded = |role: Role| OutputRole {
        role,
        head: role.head().unwrap(),
    };
    let mut v: std::vec::Vec<OutputRole> = Role::DECODED
        .iter()
        .rev()
        .filter(|&&r| r != Role::OccClasses)
        .map(|&r| decoded(r))
        .collect();
    v.swap(0, 7);
    v.insert(
        3,
        OutputRole {
            role: Role::Other,
            head: Head::Shared,
        },
    );
    v.push(OutputRole {
        role: Role::Other,
        head: Head::Lane,
    });
    v
}

fn encoded(outputs: &[OutputRole], settings: &HeadSettings) -> std::vec::Vec<u8> {
    let mut out = vec![0u8; encoded_len(outputs.len(), settings).unwrap()];
    let n = encode(outputs, settings, &mut out).unwrap();
    assert_eq!(n, out.len());
    out
}

/// Offset of head record `j` for `n` outputs.
fn record(n: usize, j: usize) -> usize {
    HEADS_HEADER_LEN + n * OUTPUT_RECORD_LEN + j * HEAD_RECORD_LEN
}

#[test]
fn round_trip_keeps_every_field() {
    let (o, s) = (outputs(), settings());
    let bytes = encoded(&o, &s);
    assert_eq!(bytes.len(), 16 + 4 * o.len() + 112 * 4);
    assert_eq!(&bytes[..4], b"QHDS");
    let h = Heads::parse(&bytes).unwrap();
    assert_eq!(h.output_count(), o.len());
    assert_eq!(h.settings(), &s);
    for (k, want) in o.iter().enumerate() {
        assert_eq!(h.output(k).unwrap(), *want);
    }
    assert!(h.output(o.len()).is_err());
    for role in Role::DECODED {
        match h.output_of(role).unwrap() {
            Some(k) => assert_eq!(o[k].role, role),
            None => assert_eq!(role, Role::OccClasses, "only the alternative is absent"),
        }
    }
    assert_eq!(h.output_of(Role::Other).unwrap(), None);
    // Re-encoding the parsed section gives the same bytes.
    let again: std::vec::Vec<OutputRole> = (0..o.len()).map(|k| h.output(k).unwrap()).collect();
    assert_eq!(encoded(&again, h.settings()), bytes);
    // Byte by byte where the module doc says: head records in head order, the det groups.
    let det = record(o.len(), 0);
    assert_eq!(bytes[det], Head::Det as u8);
    assert_eq!(read_u32(&bytes, det + 16), Some(8));
    assert_eq!(read_u32(&bytes, det + 20), Some(9));
    assert_eq!(read_u32(&bytes, det + 36), Some(3));
    assert_eq!(read_u16(&bytes, det + 40 + 2 * 8), Some(3));
    assert_eq!(read_u16(&bytes, det + 40 + 2 * 8 + 2), Some(7));
    assert_eq!(bytes[record(o.len(), 3)], Head::Occ as u8);
    // The role byte and head byte of each output record.
    assert_eq!(bytes[16 + 3 * 4], Role::Other.code());
    assert_eq!(bytes[16 + 4 * (o.len() - 1) + 1], Head::Lane as u8);
}

/// Heads without a record are not decoded: their roles must be absent; zero records and zero
/// outputs is a valid (empty) section.
#[test]
fn heads_without_records_round_trip() {
    let mut s = settings();
    s.map = None;
    s.lane = None;
    let o: std::vec::Vec<OutputRole> = outputs()
        .into_iter()
        .filter(|r| !matches!(r.role.head(), Some(Head::Map | Head::Lane)))
        .collect();
    let bytes = encoded(&o, &s);
    let h = Heads::parse(&bytes).unwrap();
    assert_eq!(h.settings(), &s);
    assert_eq!(h.settings().count(), 2);
    let empty = encoded(&[], &HeadSettings::default());
    assert_eq!(empty.len(), 16);
    let h = Heads::parse(&empty).unwrap();
    assert_eq!((h.output_count(), h.settings().count()), (0, 0));
}

fn rejects(bytes: &[u8], at: HeadsPlace, what: &str) {
    match Heads::parse(bytes) {
        Err(Error::BlobHeads { at: a, what: w }) => {
            assert_eq!(a, at, "{what}: place");
            assert!(w.contains(what), "{w:?} does not say {what:?}");
            let text = Error::BlobHeads { at: a, what: w }.to_string();
            assert!(text.starts_with("model blob heads section, "), "{text}");
        }
        other => panic!("{what}: {other:?}"),
    }
}

/// Every field of the header, the output records and each head record, corrupted alone (the
/// rest valid), is an error naming its record and what is wrong.
#[test]
fn every_corrupted_field_is_rejected_with_its_error() {
    let (o, s) = (outputs(), settings());
    let good = encoded(&o, &s);
    let n = o.len();
    let put = |b: &mut [u8], at: usize, v: u32| b[at..at + 4].copy_from_slice(&v.to_le_bytes());
    let f = |v: f32| v.to_bits();
    let h = HeadsPlace::Header;
    let det = HeadsPlace::Head(Head::Det);
    let map = HeadsPlace::Head(Head::Map);
    let lane = HeadsPlace::Head(Head::Lane);
    let occ = HeadsPlace::Head(Head::Occ);
    let (rd, rm, rl, ro) = (record(n, 0), record(n, 1), record(n, 2), record(n, 3));
    let out = |k: usize| 16 + 4 * k;
    let at_out = |k: usize| HeadsPlace::Output(k as u32);
    // (offset, u32 written there, where, what)
    let cases: &[(usize, u32, HeadsPlace, &str)] = &[
        (0, u32::from_le_bytes(*b"QHDX"), h, "magic"),
        (4, 2, h, "version"),
        (8, 65, h, "more than 64 outputs"),
        (8, n as u32 + 1, h, "length"),
        (12, 5, h, "more than 4 head records"),
        (12, 3, h, "length"),
        // Head records: head byte, order, reserved, grid.
        (rd, 0, HeadsPlace::Record(0), "not det, map, lane or occ"),
        (rd, 7, HeadsPlace::Record(0), "not det, map, lane or occ"),
        (rm, u32::from(Head::Det as u8), det, "increasing head order"),
        (rd, 1 | 1 << 8, det, "reserved"),
        (rd + 4, f(f32::NAN), det, "origin"),
        (rm + 8, f(f32::INFINITY), map, "origin"),
        (rl + 12, f(0.0), lane, "cell"),
        (ro + 12, f(-1.0), occ, "cell"),
        (rd + 12, f(f32::NAN), det, "cell"),
        (rd + 16, 0, det, "rows zero"),
        (rm + 20, 0, map, "columns zero"),
        // Detection settings.
        (rd + 24, f(f32::NAN), det, "score threshold"),
        (rd + 24, f(f32::NEG_INFINITY), det, "score threshold"),
        (rd + 28, 0, det, "kept per group zero"),
        (rd + 32, 0, det, "top-K zero"),
        (rd + 36, 0, det, "group count"),
        (rd + 36, 9, det, "group count"),
        (rd + 36, 2, det, "unused NMS group slot"),
        (rd + 36, 4, det, "tile"),
        (rd + 40, 1 | 1 << 16, det, "tile"),
        (rd + 40, 0, det, "without classes"),
        (rd + 40 + 16, 3 | 300 << 16, det, "more than 256 classes"),
        (rd + 44, f(-0.5), det, "radius"),
        (rd + 44 + 8, f(f32::NAN), det, "radius"),
        (rd + 40 + 8 * 7, 1, det, "unused NMS group slot"),
        (rd + 104, 1, det, "past the head's settings"),
        (rd + 108, 1, det, "past the head's settings"),
        // Map settings.
        (rm + 24, 0, map, "map classes"),
        (rm + 24, 9, map, "map classes"),
        (rm + 28, 1, map, "past the head's settings"),
        (rm + 108, 1, map, "past the head's settings"),
        // Lane settings.
        (rl + 24, f(f32::NAN), lane, "confidence threshold"),
        (rl + 28, f(0.0), lane, "cluster distance"),
        (rl + 28, f(f32::INFINITY), lane, "cluster distance"),
        (rl + 36, 0, lane, "lane classes"),
        (rl + 36, 17, lane, "lane classes"),
        (rl + 40, 1, lane, "past the head's settings"),
        // Occupancy settings.
        (ro + 24, 0, occ, "height bins zero"),
        (ro + 28, 0, occ, "occupancy classes"),
        (ro + 28, 257, occ, "occupancy classes"),
        (ro + 32, 5, occ, "free class"),
        (ro + 32, 256, occ, "free class"),
        (ro + 36, f(f32::NAN), occ, "lowest z"),
        (ro + 40, f(0.0), occ, "bin height"),
        (ro + 40, f(f32::NAN), occ, "bin height"),
        (ro + 44, 1, occ, "past the head's settings"),
        // Output records: role, head, reserved, role of another head.
        (out(2), 14, at_out(2), "unknown role"),
        (out(2), 0xFF, at_out(2), "unknown role"),
        (out(3), 5 << 8, at_out(3), "unknown head"),
        (out(3), 1 << 16, at_out(3), "reserved"),
        (out(3), 1 << 24, at_out(3), "reserved"),
        (
            out(1),
            u32::from(Role::DetReg.code()) | (Head::Map as u32) << 8,
            at_out(1),
            "another head",
        ),
        (
            out(1),
            u32::from(Role::DetReg.code()) | (Head::Shared as u32) << 8,
            at_out(1),
            "another head",
        ),
    ];
    for &(at, v, place, what) in cases {
        let mut b = good.clone();
        put(&mut b, at, v);
        rejects(&b, place, what);
    }
    // Length: truncated or longer than the counts say; shorter than the header.
    rejects(&good[..good.len() - 1], h, "length");
    let mut long = good.clone();
    long.push(0);
    rejects(&long, h, "length");
    rejects(&good[..15], h, "shorter than its 16-byte header");
    // Head records out of order (map before det, both valid records).
    let mut b = good.clone();
    let (d, m) = (good[rd..rd + 112].to_vec(), good[rm..rm + 112].to_vec());
    b[rd..rd + 112].copy_from_slice(&m);
    b[rm..rm + 112].copy_from_slice(&d);
    rejects(&b, det, "increasing head order");
}

/// Roles and records must fit together: a role twice, a head's role missing, a decoded role
/// of a head without a record.
#[test]
fn roles_and_records_fit_together() {
    let (o, s) = (outputs(), settings());
    let k_reg = o.iter().position(|r| r.role == Role::DetReg).unwrap();
    let k_dim = o.iter().position(|r| r.role == Role::DetDim).unwrap();
    let mut twice = o.clone();
    twice[k_dim].role = Role::DetReg;
    let mut b = vec![0u8; encoded_len(twice.len(), &s).unwrap()];
    let later = k_reg.max(k_dim) as u32;
    match encode(&twice, &s, &mut b) {
        Err(Error::BlobHeads { at, what }) => {
            assert_eq!(at, HeadsPlace::Output(later));
            assert!(what.contains("already given"), "{what}");
        }
        other => panic!("{other:?}"),
    }
    for role in Role::DECODED.into_iter().filter(|&r| r != Role::OccClasses) {
        let mut missing = o.clone();
        let k = missing.iter().position(|r| r.role == role).unwrap();
        missing[k].role = Role::Other;
        let mut b = vec![0u8; encoded_len(missing.len(), &s).unwrap()];
        let e = encode(&missing, &s, &mut b).unwrap_err();
        assert_eq!(
            e,
            Error::BlobHeads {
                at: HeadsPlace::Head(role.head().unwrap()),
                what: role.missing(),
            }
        );
        assert!(e.to_string().contains(role.name()), "{e}");
    }
    let mut no_lane = s.clone();
    no_lane.lane = None;
    let mut b = vec![0u8; encoded_len(o.len(), &no_lane).unwrap()];
    let first_lane = o
        .iter()
        .position(|r| r.role.head() == Some(Head::Lane))
        .unwrap();
    assert_eq!(
        encode(&o, &no_lane, &mut b).unwrap_err(),
        Error::BlobHeads {
            at: HeadsPlace::Output(first_lane as u32),
            what: "decoded role of a head without a head record",
        }
    );
    // A buffer too small for the section.
    let mut small = vec![0u8; 20];
    assert!(matches!(
        encode(&o, &s, &mut small),
        Err(Error::BufferLength { .. })
    ));
}

#[test]
fn roles_have_stable_codes_names_and_heads() {
    for (i, r) in Role::DECODED.iter().enumerate() {
        assert_eq!(usize::from(r.code()), i + 1);
        assert_eq!(Role::from_code(r.code()), Some(*r));
        assert_eq!(Role::from_name(r.name()), *r);
        assert_eq!(r.decoded_index(), Some(i));
    }
    assert_eq!(Role::from_code(0), Some(Role::Other));
    assert_eq!(Role::from_code(14), None);
    assert_eq!(Role::from_name("bev_curr"), Role::Other);
    assert_eq!(Role::Other.head(), None);
    let heads: std::vec::Vec<Head> = Role::DECODED.iter().map(|r| r.head().unwrap()).collect();
    assert_eq!(heads[..6], [Head::Det; 6]);
    assert_eq!(heads[6], Head::Map);
    assert_eq!(heads[7..11], [Head::Lane; 4]);
    assert_eq!(heads[11..], [Head::Occ; 2]);
    assert_eq!(Role::OccLogits.alternative(), Some(Role::OccClasses));
    assert_eq!(Role::OccClasses.alternative(), Some(Role::OccLogits));
    assert_eq!(Role::DetHeatmap.alternative(), None);
    assert_eq!(Role::OccClasses.elem(), Elem::U8);
    assert_eq!(Role::OccLogits.elem(), Elem::I8);
    let s = settings();
    assert_eq!(s.channels(Role::DetHeatmap), Some(10));
    assert_eq!(s.channels(Role::OccLogits), Some(20));
    assert_eq!(s.channels(Role::OccClasses), Some(4));
    assert_eq!(s.channels(Role::Other), None);
    assert_eq!(s.det.as_ref().unwrap().max_boxes(), 3 * 83);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 3000, failure_persistence: None, ..ProptestConfig::default() })]

    /// Any byte of a valid section set to any value: parsing never panics, and a section that
    /// still parses re-encodes to the same bytes (nothing is silently dropped).
    #[test]
    fn any_byte_changed_never_panics(at in 0usize..(16 + 4 * 14 + 112 * 4), v in any::<u8>()) {
        let good = encoded(&outputs(), &settings());
        let mut b = good.clone();
        b[at] = v;
        if let Ok(h) = Heads::parse(&b) {
            let o: std::vec::Vec<OutputRole> = (0..h.output_count()).map(|k| h.output(k).unwrap()).collect();
            prop_assert_eq!(encoded(&o, h.settings()), b);
        }
    }

    /// Random bytes (with the magic and version often right) never panic.
    #[test]
    fn random_bytes_never_panic(mut bytes in proptest::collection::vec(any::<u8>(), 0..700), magic in any::<bool>()) {
        if magic && bytes.len() >= 16 {
            bytes[..4].copy_from_slice(b"QHDS");
            bytes[4..8].copy_from_slice(&1u32.to_le_bytes());
            let outputs = (bytes.len().saturating_sub(16) / 4 % 65) as u32;
            let heads = u32::from(bytes[12]) % 5;
            bytes[8..12].copy_from_slice(&outputs.to_le_bytes());
            bytes[12..16].copy_from_slice(&heads.to_le_bytes());
        }
        let _ = Heads::parse(&bytes);
    }
}

#[test]
fn occupancy_takes_logits_or_classes_but_not_both_or_neither() {
    let (o, s) = (outputs(), settings());
    let k = o.iter().position(|r| r.role == Role::OccLogits).unwrap();
    // Class indices instead of logits: a valid section, the role on the same output.
    let mut classes = o.clone();
    classes[k].role = Role::OccClasses;
    let bytes = encoded(&classes, &s);
    let h = Heads::parse(&bytes).unwrap();
    assert_eq!(h.output_of(Role::OccClasses).unwrap(), Some(k));
    assert_eq!(h.output_of(Role::OccLogits).unwrap(), None);
    // Both: an error at the occupancy record.
    let mut both = o.clone();
    both.push(OutputRole {
        role: Role::OccClasses,
        head: Head::Occ,
    });
    let mut b = vec![0u8; encoded_len(both.len(), &s).unwrap()];
    assert_eq!(
        encode(&both, &s, &mut b).unwrap_err(),
        Error::BlobHeads {
            at: HeadsPlace::Head(Head::Occ),
            what: "both occ.logits and occ.classes are given",
        }
    );
    // Neither: the missing-role error names both.
    let mut neither = o.clone();
    neither[k].role = Role::Other;
    let mut b = vec![0u8; encoded_len(neither.len(), &s).unwrap()];
    let e = encode(&neither, &s, &mut b).unwrap_err().to_string();
    assert!(e.contains("occ.logits") && e.contains("occ.classes"), "{e}");
}
