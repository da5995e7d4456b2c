//! Tests of the blob container: round trips, every single-byte corruption, every truncation,
//! hand-crafted structural faults with valid CRCs, alignment, and the plan section.

use super::crc::crc32;
use super::format::*;
use super::layout::{blob_len, write_blob, SectionSpec};
use super::plan;
use super::reader::{Blob, LoadOptions};
use crate::error::Error;
use crate::fixed_point::Rounding;
use memory_plan::{Placement, Pool, Problem, Tensor};
use proptest::prelude::*;

/// A buffer whose first byte is aligned to 64.
#[repr(C, align(64))]
struct Aligned([u8; 4096]);

fn aligned() -> Box<Aligned> {
    Box::new(Aligned([0; 4096]))
}

fn spec(kind: SectionKind, elem: ElemType, align: usize, payload: &[u8]) -> SectionSpec<'_> {
    SectionSpec {
        kind: kind.value(),
        flags: 0,
        elem,
        align,
        payload,
    }
}

fn any_required() -> LoadOptions<'static> {
    LoadOptions {
        required: &[],
        allow_trailing: false,
    }
}

/// A three-tensor plan: a (64 B, steps 0-1), b (32 B, 1-2), c (32 B, 2-3, in place of b),
/// and a persistent history h (48 B) — placed by hand: a at 0, b at 64, c at 64 (in place),
/// h at 128. Arena: 176 bytes.
fn small_plan() -> ([Tensor; 4], [Pool; 1], [Placement; 4]) {
    let tensors = [
        Tensor::new(64, 16, 0, 1),
        Tensor::new(32, 16, 1, 2),
        Tensor::new(32, 16, 2, 3).overwriting(1).with_weight(9),
        Tensor::persistent(48, 16),
    ];
    let pools = [Pool { capacity: 1024 }];
    let placements = [
        Placement { offset: 0, pool: 0 },
        Placement {
            offset: 64,
            pool: 0,
        },
        Placement {
            offset: 64,
            pool: 0,
        },
        Placement {
            offset: 128,
            pool: 0,
        },
    ];
    (tensors, pools, placements)
}

fn plan_bytes() -> Vec<u8> {
    let (t, p, pl) = small_plan();
    let problem = Problem {
        tensors: &t,
        pools: &p,
    };
    let mut out = vec![0u8; plan::encoded_len(t.len(), p.len()).unwrap()];
    let n = plan::encode(&problem, &pl, &mut out).unwrap();
    assert_eq!(n, out.len());
    out
}

/// The payloads of the round-trip blob.
struct Payloads {
    weights: Vec<u8>,
    biases: Vec<u8>,
    ranks: Vec<u8>,
    luts: Vec<u8>,
    names: Vec<u8>,
    plan: Vec<u8>,
}

fn payloads() -> Payloads {
    Payloads {
        weights: (0..37).map(|i| (i * 29 + 3) as u8).collect(),
        biases: [-1_000_000i32, 0, 7, i32::MIN, i32::MAX]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect(),
        ranks: [0u16, 1, 4223, 16383, 65535, 258]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect(),
        luts: (0..=255u8).rev().collect(),
        names: Vec::new(),
        plan: plan_bytes(),
    }
}

fn sections(p: &Payloads) -> Vec<SectionSpec<'_>> {
    vec![
        spec(SectionKind::Weights, ElemType::I8, 1, &p.weights),
        spec(SectionKind::Biases, ElemType::I32, 16, &p.biases),
        spec(SectionKind::BevPoolTables, ElemType::U16, 2, &p.ranks),
        spec(SectionKind::Luts, ElemType::U8, 64, &p.luts),
        spec(SectionKind::Names, ElemType::Bytes, 1, &p.names),
        spec(
            SectionKind::MemoryPlan,
            plan::PLAN_ELEM,
            plan::PLAN_ALIGN,
            &p.plan,
        ),
    ]
}

/// Writes `sections` into a fresh aligned buffer; returns it and the blob length.
fn build(sections: &[SectionSpec<'_>], rounding: Rounding) -> (Box<Aligned>, usize) {
    let mut buf = aligned();
    let len = write_blob(sections, rounding, &mut buf.0).unwrap();
    assert_eq!(len, blob_len(sections).unwrap());
    (buf, len)
}

/// A small valid blob (weights, biases, plan) for the exhaustive corruption tests.
fn small_blob() -> (Box<Aligned>, usize) {
    let w: Vec<u8> = (0..5).map(|i| i as u8 * 50).collect();
    let b: Vec<u8> = [3i32, -4].iter().flat_map(|v| v.to_le_bytes()).collect();
    let p = plan_bytes();
    build(
        &[
            spec(SectionKind::Weights, ElemType::I8, 1, &w),
            spec(SectionKind::Biases, ElemType::I32, 16, &b),
            spec(SectionKind::MemoryPlan, ElemType::Bytes, 4, &p),
        ],
        Rounding::Double,
    )
}

/// Recomputes the table CRC and then the header CRC of a blob after a hand edit.
fn reseal(buf: &mut [u8]) {
    let h = Header::decode(buf).unwrap();
    let t0 = h.table_offset as usize;
    let t1 = t0 + (h.section_count * h.entry_len) as usize;
    let tcrc = crc32(&buf[t0..t1]);
    write_u32(buf, 40, tcrc).unwrap();
    let hl = h.header_len as usize;
    let c = header_crc(&buf[..hl]);
    write_u32(buf, 12, c).unwrap();
}

/// Writes entry `i` (format 1.0 layout right after the header) and reseals.
fn set_entry(buf: &mut [u8], i: usize, e: Entry) {
    let at = HEADER_LEN + i * ENTRY_LEN;
    e.encode(&mut buf[at..at + ENTRY_LEN]).unwrap();
    reseal(buf);
}

fn entry(buf: &[u8], i: usize) -> Entry {
    let at = HEADER_LEN + i * ENTRY_LEN;
    Entry::decode(&buf[at..at + ENTRY_LEN]).unwrap()
}

#[test]
fn round_trip_every_section_byte_identical() {
    let p = payloads();
    let specs = sections(&p);
    let (buf, len) = build(&specs, Rounding::Single);
    let blob = Blob::parse(&buf.0[..len]).unwrap();
    assert_eq!(blob.rounding(), Rounding::Single);
    assert_eq!(blob.align(), 64, "the largest section alignment (luts, 64)");
    assert_eq!(blob.header().major, VERSION_MAJOR);
    assert_eq!(blob.sections().count(), specs.len());
    for s in &specs {
        let kind = SectionKind::from_u32(s.kind).unwrap();
        let got = blob.get(kind).unwrap();
        assert_eq!(got.bytes(), s.payload, "{kind:?}");
        assert_eq!(blob.section(kind), Some(s.payload));
        assert_eq!(got.elem(), s.elem);
        assert_eq!(got.align(), s.align);
        let addr = got.bytes().as_ptr() as usize;
        assert_eq!(addr % s.align, 0, "{kind:?} address aligned");
    }
    // Typed views read the values written.
    let w = blob.get(SectionKind::Weights).unwrap().as_i8().unwrap();
    let expect_w: Vec<i8> = p.weights.iter().map(|&b| b as i8).collect();
    assert_eq!(w, &expect_w[..]);
    let bias = blob.get(SectionKind::Biases).unwrap();
    let le = bias.le::<i32>().unwrap();
    let expect_b = [-1_000_000i32, 0, 7, i32::MIN, i32::MAX];
    assert_eq!(le.iter().collect::<Vec<_>>(), expect_b);
    #[cfg(target_endian = "little")]
    assert_eq!(bias.as_i32().unwrap(), &expect_b);
    let ranks = blob.get(SectionKind::BevPoolTables).unwrap();
    let expect_r = [0u16, 1, 4223, 16383, 65535, 258];
    assert_eq!(ranks.le::<u16>().unwrap().get(3), Some(16383));
    #[cfg(target_endian = "little")]
    assert_eq!(ranks.as_u16().unwrap(), &expect_r);
    let luts = blob.get(SectionKind::Luts).unwrap().as_u8().unwrap();
    assert_eq!(luts[0], 255);
    assert_eq!(luts[255], 0);
    // Absent kinds are None.
    assert!(blob.get(SectionKind::Graph).is_none());
    assert_eq!(
        blob.require(SectionKind::Graph).unwrap_err(),
        Error::BlobMissingSection { kind: 3 }
    );
}

#[test]
fn typed_access_checks_the_element_type() {
    let p = payloads();
    let (buf, len) = build(&sections(&p), Rounding::Double);
    let blob = Blob::parse(&buf.0[..len]).unwrap();
    let bias = blob.get(SectionKind::Biases).unwrap();
    assert!(matches!(
        bias.le::<u16>(),
        Err(Error::BlobSection { kind: 6, .. })
    ));
    assert!(bias.as_i8().is_err());
    let w = blob.get(SectionKind::Weights).unwrap();
    assert!(w.as_u8().is_err());
    assert!(w.le::<i32>().is_err());
}

#[test]
fn layout_is_as_documented() {
    let p = payloads();
    let specs = sections(&p);
    let (buf, len) = build(&specs, Rounding::Double);
    let b = &buf.0[..len];
    assert_eq!(&b[..4], b"QBEV");
    assert_eq!(read_u16(b, 4), Some(1));
    assert_eq!(read_u16(b, 6), Some(0));
    assert_eq!(read_u32(b, 8), Some(64));
    assert_eq!(read_u32(b, 16), Some(0), "double rounding");
    assert_eq!(read_u32(b, 20), Some(64));
    assert_eq!(read_u32(b, 24), Some(len as u32));
    assert_eq!(read_u32(b, 28), Some(6));
    assert_eq!(read_u32(b, 32), Some(64));
    assert_eq!(read_u32(b, 36), Some(32));
    // First payload right after the table (64 + 6 * 32 = 256); the biases at the next
    // multiple of 16 after the 37 weight bytes (293 -> 304).
    assert_eq!(entry(b, 0).offset, 256);
    assert_eq!(entry(b, 0).length, 37);
    assert_eq!(entry(b, 1).offset, 304);
    assert_eq!(entry(b, 1).crc, crc32(&p.biases));
    assert_eq!(len % 16, 0);
}

#[test]
fn every_single_byte_flip_is_rejected() {
    let (buf, len) = small_blob();
    assert!(Blob::parse(&buf.0[..len]).is_ok());
    let mut work = aligned();
    let mut rejected = 0usize;
    for i in 0..len {
        for mask in [0x01u8, 0x80, 0xFF, 0x5A, 0x10] {
            work.0[..len].copy_from_slice(&buf.0[..len]);
            work.0[i] ^= mask;
            let r = Blob::parse(&work.0[..len]);
            assert!(r.is_err(), "byte {i} ^ {mask:#04x} accepted");
            // Also with a flash partition larger than the blob.
            let opts = LoadOptions {
                allow_trailing: true,
                ..LoadOptions::default()
            };
            assert!(Blob::parse_with(&work.0[..len + 16], &opts).is_err());
            rejected += 1;
        }
    }
    assert_eq!(rejected, len * 5);
}

#[test]
fn every_truncation_is_rejected() {
    let (buf, len) = small_blob();
    let trailing = LoadOptions {
        allow_trailing: true,
        ..LoadOptions::default()
    };
    for n in 0..len {
        assert!(Blob::parse(&buf.0[..n]).is_err(), "length {n}");
        assert!(
            Blob::parse_with(&buf.0[..n], &trailing).is_err(),
            "length {n}"
        );
    }
    assert_eq!(
        Blob::parse(&buf.0[..10]).unwrap_err(),
        Error::BlobTruncated {
            needed: 64,
            len: 10
        }
    );
    assert_eq!(
        Blob::parse(&buf.0[..len - 1]).unwrap_err(),
        Error::BlobTruncated {
            needed: len,
            len: len - 1
        }
    );
}

#[test]
fn trailing_bytes_only_when_allowed() {
    let (buf, len) = small_blob();
    assert_eq!(
        Blob::parse(&buf.0[..len + 16]).unwrap_err(),
        Error::BlobLayout("bytes past the declared blob length")
    );
    let opts = LoadOptions {
        allow_trailing: true,
        ..LoadOptions::default()
    };
    let blob = Blob::parse_with(&buf.0[..len + 100], &opts).unwrap();
    assert_eq!(blob.bytes().len(), len);
}

#[test]
fn wrong_magic_and_version() {
    let (mut buf, len) = small_blob();
    buf.0[0] = b'X';
    reseal(&mut buf.0);
    assert_eq!(Blob::parse(&buf.0[..len]).unwrap_err(), Error::BlobBadMagic);
    buf.0[0] = b'Q';
    buf.0[4] = 2; // major 2, CRC made valid: only the version is wrong
    reseal(&mut buf.0);
    assert_eq!(
        Blob::parse(&buf.0[..len]).unwrap_err(),
        Error::BlobVersion {
            found: 2,
            supported: 1
        }
    );
    buf.0[4] = 0;
    reseal(&mut buf.0);
    assert!(matches!(
        Blob::parse(&buf.0[..len]),
        Err(Error::BlobVersion { found: 0, .. })
    ));
    // A newer minor version of the same major is read.
    buf.0[4] = 1;
    buf.0[6] = 7;
    reseal(&mut buf.0);
    assert_eq!(Blob::parse(&buf.0[..len]).unwrap().header().minor, 7);
}

#[test]
fn header_fields_are_checked() {
    let (base, len) = small_blob();
    let cases: [(usize, u32, Error); 5] = [
        (16, 2, Error::BlobLayout("unknown rounding mode")),
        (16, 4, Error::BlobLayout("unknown header flag bits")),
        (
            20,
            24,
            Error::BlobLayout("declared alignment not a power of two in [16, 64]"),
        ),
        (
            20,
            128,
            Error::BlobLayout("declared alignment not a power of two in [16, 64]"),
        ),
        (48, 1, Error::BlobLayout("reserved header bytes not zero")),
    ];
    for (at, v, want) in cases {
        let mut buf = aligned();
        buf.0[..len].copy_from_slice(&base.0[..len]);
        write_u32(&mut buf.0, at, v).unwrap();
        reseal(&mut buf.0);
        assert_eq!(
            Blob::parse(&buf.0[..len]).unwrap_err(),
            want,
            "field {at} = {v}"
        );
    }
    // A table that runs past the end, with valid CRCs.
    let mut buf = aligned();
    buf.0[..len].copy_from_slice(&base.0[..len]);
    write_u32(&mut buf.0, 28, 200).unwrap();
    let c = header_crc(&buf.0[..64]);
    write_u32(&mut buf.0, 12, c).unwrap();
    assert_eq!(
        Blob::parse(&buf.0[..len]).unwrap_err(),
        Error::BlobLayout("section table out of bounds")
    );
    // A declared length longer than the buffer.
    let mut buf = aligned();
    buf.0[..len].copy_from_slice(&base.0[..len]);
    write_u32(&mut buf.0, 24, u32::MAX).unwrap();
    reseal(&mut buf.0);
    assert_eq!(
        Blob::parse(&buf.0[..len]).unwrap_err(),
        Error::BlobTruncated {
            needed: u32::MAX as usize,
            len
        }
    );
}

#[test]
fn crafted_structural_faults_with_valid_crcs() {
    let (base, len) = small_blob();
    let fresh = || {
        let mut b = aligned();
        b.0[..len].copy_from_slice(&base.0[..len]);
        b
    };
    let e1 = entry(&base.0, 1); // biases
    let e2 = entry(&base.0, 2); // plan
    let check = |buf: &Aligned, kind: u32, what: &str| match Blob::parse(&buf.0[..len]) {
        Err(Error::BlobSection { kind: k, what: w }) => {
            assert_eq!(k, kind);
            assert!(w.contains(what), "{w:?} does not mention {what:?}");
        }
        other => panic!("expected a section error about {what}, got {other:?}"),
    };

    // The biases section starts inside the weights section (CRC recomputed over the bytes it
    // now covers, so only the overlap is wrong).
    let mut b = fresh();
    let mut e = e1;
    e.offset = entry(&base.0, 0).offset; // same start as the weights
    e.length = 8;
    e.align = 1;
    e.elem = ElemType::Bytes as u32;
    e.crc = crc32(&b.0[e.offset as usize..e.offset as usize + 8]);
    set_entry(&mut b.0, 1, e);
    check(&b, 6, "overlaps");

    // The plan extends past the end of the blob.
    let mut b = fresh();
    let mut e = e2;
    e.length = len as u32 - e.offset + 4;
    set_entry(&mut b.0, 2, e);
    check(&b, 10, "past the end");

    // offset + length overflowing u32 arithmetic in usize is still caught.
    let mut b = fresh();
    let mut e = e2;
    e.offset = u32::MAX - 3;
    e.length = u32::MAX;
    e.align = 4;
    set_entry(&mut b.0, 2, e);
    check(&b, 10, "past the end");

    // A section inside the table.
    let mut b = fresh();
    let mut e = entry(&base.0, 0);
    e.offset = 64;
    e.length = 4;
    e.crc = crc32(&b.0[64..68]);
    set_entry(&mut b.0, 0, e);
    let r = Blob::parse(&b.0[..len]);
    assert!(
        matches!(r, Err(Error::BlobSection { kind: 5, .. })),
        "{r:?}"
    );

    // Misaligned offset for the declared alignment.
    let mut b = fresh();
    let mut e = e1;
    e.offset += 4;
    e.crc = crc32(&b.0[e.offset as usize..(e.offset + e.length) as usize]);
    set_entry(&mut b.0, 1, e);
    check(&b, 6, "multiple of its alignment");

    // Alignment not a power of two, below the element size, above the blob's.
    for (align, what) in [
        (3, "power of two"),
        (2, "below the element size"),
        (128, "power of two"),
    ] {
        let mut b = fresh();
        let mut e = e1;
        e.align = align;
        set_entry(&mut b.0, 1, e);
        check(&b, 6, what);
    }

    // Length not a multiple of the element size.
    let mut b = fresh();
    let mut e = e1;
    e.length = 6;
    e.crc = crc32(&b.0[e.offset as usize..e.offset as usize + 6]);
    set_entry(&mut b.0, 1, e);
    check(&b, 6, "multiple of the element size");

    // Duplicate kind.
    let mut b = fresh();
    let mut e = e2;
    e.kind = SectionKind::Weights.value();
    set_entry(&mut b.0, 2, e);
    check(&b, 5, "duplicate");

    // Unknown element type, non-zero reserved field, unknown flag bits, kind 0.
    for (field, v, what) in [
        (24usize, 9u32, "element type"),
        (28, 1, "reserved"),
        (4, 2, "flag bits"),
    ] {
        let mut b = fresh();
        let at = HEADER_LEN + 2 * ENTRY_LEN + field;
        write_u32(&mut b.0, at, v).unwrap();
        reseal(&mut b.0);
        check(&b, 10, what);
    }
    let mut b = fresh();
    let mut e = e2;
    e.kind = 0;
    set_entry(&mut b.0, 2, e);
    check(&b, 0, "reserved");

    // Sections out of offset order (the plan moved before the biases).
    let mut b = fresh();
    let mut e = e2;
    e.offset = e1.offset - 16;
    e.length = 4;
    e.crc = crc32(&b.0[e.offset as usize..e.offset as usize + 4]);
    set_entry(&mut b.0, 2, e);
    check(&b, 10, "overlaps");

    // Non-zero padding between sections, with every CRC valid.
    let mut b = fresh();
    let pad = (entry(&base.0, 0).offset + entry(&base.0, 0).length) as usize;
    assert!(pad < e1.offset as usize, "the fixture has padding there");
    b.0[pad] = 1;
    assert_eq!(
        Blob::parse(&b.0[..len]).unwrap_err(),
        Error::BlobLayout("padding before a section not zero")
    );
    // A corrupted payload byte is a checksum error naming the section.
    let mut b = fresh();
    b.0[e1.offset as usize] ^= 1;
    assert_eq!(
        Blob::parse(&b.0[..len]).unwrap_err(),
        Error::BlobChecksum {
            what: "section",
            section_kind: 6
        }
    );
}

#[test]
fn unknown_kinds_skipped_unless_critical() {
    let w = [1u8, 2, 3];
    let p = plan_bytes();
    let mut specs = vec![
        spec(SectionKind::Weights, ElemType::I8, 1, &w),
        SectionSpec {
            kind: 0x7000_0001,
            flags: 0,
            elem: ElemType::U8,
            align: 8,
            payload: b"future",
        },
        spec(SectionKind::MemoryPlan, ElemType::Bytes, 4, &p),
    ];
    let (buf, len) = build(&specs, Rounding::Double);
    let blob = Blob::parse(&buf.0[..len]).unwrap();
    let s = blob.get_raw(0x7000_0001).unwrap();
    assert_eq!(s.bytes(), b"future");
    assert_eq!(s.kind(), None);
    assert_eq!(s.name(), "unknown");
    specs[1].flags = SECTION_CRITICAL;
    let (buf, len) = build(&specs, Rounding::Double);
    assert!(matches!(
        Blob::parse(&buf.0[..len]),
        Err(Error::BlobSection {
            kind: 0x7000_0001,
            ..
        })
    ));
    // A known kind flagged critical is fine.
    specs[1].kind = SectionKind::Rig.value();
    let (buf, len) = build(&specs, Rounding::Double);
    assert!(Blob::parse(&buf.0[..len]).is_ok());
}

#[test]
fn required_kinds() {
    let w = [1u8];
    let (buf, len) = build(
        &[spec(SectionKind::Weights, ElemType::I8, 1, &w)],
        Rounding::Double,
    );
    assert_eq!(
        Blob::parse(&buf.0[..len]).unwrap_err(),
        Error::BlobMissingSection {
            kind: SectionKind::MemoryPlan.value()
        }
    );
    assert!(Blob::parse_with(&buf.0[..len], &any_required()).is_ok());
    let opts = LoadOptions {
        required: &[SectionKind::Weights, SectionKind::Graph],
        allow_trailing: false,
    };
    assert_eq!(
        Blob::parse_with(&buf.0[..len], &opts).unwrap_err(),
        Error::BlobMissingSection { kind: 3 }
    );
}

#[test]
fn misaligned_start_is_rejected_with_the_required_alignment() {
    let (buf, len) = small_blob();
    let mut shifted = aligned();
    for shift in [1usize, 4, 8] {
        shifted.0[shift..shift + len].copy_from_slice(&buf.0[..len]);
        assert_eq!(
            Blob::parse(&shifted.0[shift..shift + len]).unwrap_err(),
            Error::BlobMisaligned { required: 16 },
            "shift {shift}"
        );
    }
    // A blob declaring 64-byte alignment at an address that is only 16-aligned.
    let l = [7u8; 256];
    let (b64, len64) = build(
        &[spec(SectionKind::Luts, ElemType::U8, 64, &l)],
        Rounding::Double,
    );
    assert_eq!(
        Blob::parse_with(&b64.0[..len64], &any_required())
            .unwrap()
            .align(),
        64
    );
    shifted.0[16..16 + len64].copy_from_slice(&b64.0[..len64]);
    assert_eq!(
        Blob::parse_with(&shifted.0[16..16 + len64], &any_required()).unwrap_err(),
        Error::BlobMisaligned { required: 64 }
    );
}

#[test]
fn writer_rejects_bad_sections() {
    let x = [0u8; 6];
    let mut buf = aligned();
    let cases = [
        SectionSpec {
            kind: 0,
            flags: 0,
            elem: ElemType::U8,
            align: 1,
            payload: &x,
        },
        SectionSpec {
            kind: 5,
            flags: 0,
            elem: ElemType::I32,
            align: 4,
            payload: &x,
        },
        SectionSpec {
            kind: 5,
            flags: 0,
            elem: ElemType::I32,
            align: 2,
            payload: &x[..4],
        },
        SectionSpec {
            kind: 5,
            flags: 0,
            elem: ElemType::U8,
            align: 128,
            payload: &x,
        },
        SectionSpec {
            kind: 5,
            flags: 8,
            elem: ElemType::U8,
            align: 1,
            payload: &x,
        },
    ];
    for c in cases {
        assert!(
            matches!(
                write_blob(&[c], Rounding::Double, &mut buf.0),
                Err(Error::BlobSection { .. })
            ),
            "{c:?}"
        );
    }
    let dup = [spec(SectionKind::Weights, ElemType::U8, 1, &x); 2];
    assert!(write_blob(&dup, Rounding::Double, &mut buf.0).is_err());
    let mut small = [0u8; 70];
    assert_eq!(
        write_blob(&dup[..1], Rounding::Double, &mut small).unwrap_err(),
        Error::BlobTruncated {
            needed: 112,
            len: 70
        }
    );
}

#[test]
fn plan_section_round_trip() {
    let p = payloads();
    let (buf, len) = build(&sections(&p), Rounding::Double);
    let blob = Blob::parse(&buf.0[..len]).unwrap();
    let mut tensors = [Tensor::new(0, 1, 0, 0); 8];
    let mut placements = [Placement::default(); 8];
    let loaded = blob.memory_plan(&mut tensors, &mut placements).unwrap();
    let (t, pools, pl) = small_plan();
    assert_eq!(loaded.problem().tensors, &t);
    assert_eq!(loaded.pools(), &pools);
    assert_eq!(loaded.placements(), &pl);
    // Highest end: h at 128 + 48 = 176; alignment 16; persistent 48.
    assert_eq!(loaded.required_arena_bytes().unwrap(), 176);
    assert_eq!(loaded.pool_bytes(0), 176);
    assert_eq!(loaded.pool_bytes(1), 0);
    assert_eq!(loaded.required_arena_align(), 16);
    assert_eq!(loaded.persistent_bytes().unwrap(), 48);
    // Too little storage.
    let mut t3 = [Tensor::new(0, 1, 0, 0); 3];
    let mut p8 = [Placement::default(); 8];
    assert_eq!(
        blob.memory_plan(&mut t3, &mut p8).unwrap_err(),
        Error::BufferLength {
            what: "memory plan storage (tensors and placements)",
            expected: 4,
            actual: 3
        }
    );
}

/// The plan payload with one u32 field of tensor `i`'s record replaced.
fn patched_plan(i: usize, field: usize, v: u32) -> Vec<u8> {
    let mut p = plan_bytes();
    let at = 8 + 4 + i * plan::RECORD_LEN + field;
    write_u32(&mut p, at, v).unwrap();
    p
}

fn load_plan(payload: &[u8]) -> crate::Result<usize> {
    let (buf, len) = build(
        &[spec(SectionKind::MemoryPlan, ElemType::Bytes, 4, payload)],
        Rounding::Double,
    );
    let blob = Blob::parse(&buf.0[..len])?;
    let mut t = [Tensor::new(0, 1, 0, 0); 8];
    let mut p = [Placement::default(); 8];
    let loaded = blob.memory_plan(&mut t, &mut p)?;
    loaded.required_arena_bytes()
}

#[test]
fn crafted_plans_are_rejected_by_verify_on_load() {
    assert_eq!(load_plan(&plan_bytes()), Ok(176));
    // Tensor b (64..96, live 1-2) moved to offset 32: overlaps a (0..64, live 0-1).
    assert_eq!(
        load_plan(&patched_plan(1, 0, 32)),
        Err(Error::BlobPlan(memory_plan::Error::Overlap { a: 0, b: 1 }))
    );
    // History placed past the pool's 1024 bytes.
    assert_eq!(
        load_plan(&patched_plan(3, 0, 1000)),
        Err(Error::BlobPlan(memory_plan::Error::OutOfPool {
            tensor: 3,
            pool: 0,
            capacity: 1024
        }))
    );
    // Misaligned offset.
    assert_eq!(
        load_plan(&patched_plan(3, 0, 136)),
        Err(Error::BlobPlan(memory_plan::Error::Misaligned {
            tensor: 3,
            offset: 136,
            align: 16
        }))
    );
    // Lifetime reversed.
    assert_eq!(
        load_plan(&patched_plan(0, 8, 5)),
        Err(Error::BlobPlan(memory_plan::Error::BadLifetime {
            tensor: 0
        }))
    );
    // In-place input out of range.
    assert!(matches!(
        load_plan(&patched_plan(2, 16, 99)),
        Err(Error::BlobPlan(memory_plan::Error::BadInPlace {
            tensor: 2,
            ..
        }))
    ));
    // Placed in a pool that does not exist (byte 25 of the record).
    let mut p = plan_bytes();
    p[12 + 25] = 3;
    assert_eq!(
        load_plan(&p),
        Err(Error::BlobPlan(memory_plan::Error::WrongPool {
            tensor: 0,
            pool: 3
        }))
    );
    // Malformed payloads: alignment exponent, flag bits, counts, length.
    let mut p = plan_bytes();
    p[12 + 24] = 40;
    assert!(matches!(
        load_plan(&p),
        Err(Error::BlobSection { kind: 10, .. })
    ));
    let mut p = plan_bytes();
    p[12 + 27] = 2;
    assert!(matches!(
        load_plan(&p),
        Err(Error::BlobSection { kind: 10, .. })
    ));
    let mut p = plan_bytes();
    write_u32(&mut p, 0, 0).unwrap();
    assert!(matches!(
        load_plan(&p),
        Err(Error::BlobSection { kind: 10, .. })
    ));
    let mut p = plan_bytes();
    write_u32(&mut p, 4, u32::MAX).unwrap();
    assert!(matches!(
        load_plan(&p),
        Err(Error::BlobSection { kind: 10, .. })
    ));
    let mut p = plan_bytes();
    p.push(0);
    assert!(matches!(
        load_plan(&p),
        Err(Error::BlobSection { kind: 10, .. })
    ));
    assert!(matches!(
        load_plan(&[1, 0]),
        Err(Error::BlobSection { kind: 10, .. })
    ));
}

#[test]
fn plan_encode_refuses_an_invalid_plan() {
    let (t, p, mut pl) = small_plan();
    pl[1].offset = 32;
    let problem = Problem {
        tensors: &t,
        pools: &p,
    };
    let mut out = [0u8; 256];
    assert_eq!(
        plan::encode(&problem, &pl, &mut out),
        Err(Error::BlobPlan(memory_plan::Error::Overlap { a: 0, b: 1 }))
    );
}

#[test]
fn error_messages_say_what_is_wrong() {
    let cases = [
        (
            Error::BlobTruncated { needed: 64, len: 3 },
            "needs 64 bytes, has 3",
        ),
        (Error::BlobBadMagic, "QBEV"),
        (
            Error::BlobVersion {
                found: 2,
                supported: 1,
            },
            "version 2.x, this reader supports 1.x",
        ),
        (
            Error::BlobMisaligned { required: 16 },
            "aligned to 16 bytes",
        ),
        (
            Error::BlobChecksum {
                what: "section",
                section_kind: 5,
            },
            "section of kind 5 (weights): checksum mismatch",
        ),
        (
            Error::BlobChecksum {
                what: "header",
                section_kind: 0,
            },
            "header checksum mismatch",
        ),
        (
            Error::BlobSection {
                kind: 10,
                what: "duplicate section kind",
            },
            "kind 10 (memory-plan): duplicate section kind",
        ),
        (
            Error::BlobMissingSection { kind: 3 },
            "required section of kind 3 (graph)",
        ),
        (
            Error::BlobPlan(memory_plan::Error::Overlap { a: 0, b: 1 }),
            "plan rejected: tensors 0 and 1",
        ),
        (Error::BlobLayout("x"), "layout invalid: x"),
    ];
    for (e, want) in cases {
        let s = e.to_string();
        assert!(s.contains(want), "{s:?} lacks {want:?}");
    }
}

#[test]
fn kinds_have_stable_values_and_round_trip() {
    let values: Vec<u32> = SectionKind::ALL.iter().map(|k| k.value()).collect();
    assert_eq!(values, (1..=13).collect::<Vec<_>>());
    for k in SectionKind::ALL {
        assert_eq!(SectionKind::from_u32(k.value()), Some(k));
        assert_ne!(kind_name(k.value()), "unknown");
    }
    assert_eq!(SectionKind::from_u32(0), None);
    assert_eq!(SectionKind::from_u32(14), None);
    for v in 0..7 {
        assert_eq!(ElemType::from_u32(v).map(|e| e as u32), Some(v));
    }
    assert_eq!(ElemType::from_u32(7), None);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..600), magic in any::<bool>()) {
        let mut buf = aligned();
        let n = bytes.len();
        buf.0[..n].copy_from_slice(&bytes);
        if magic && n >= 4 {
            buf.0[..4].copy_from_slice(b"QBEV");
        }
        // Random bytes essentially never carry a valid header CRC.
        prop_assert!(Blob::parse(&buf.0[..n]).is_err());
        let opts = LoadOptions { required: &[], allow_trailing: true };
        let _ = Blob::parse_with(&buf.0[..n], &opts);
    }

    #[test]
    fn random_mutations_never_panic(
        edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..8),
        reseal_after in any::<bool>(),
        cut in any::<usize>(),
    ) {
        let (base, len) = small_blob();
        let mut buf = aligned();
        buf.0[..len].copy_from_slice(&base.0[..len]);
        for &(at, v) in &edits {
            buf.0[at % len] = v;
        }
        let changed = buf.0[..len] != base.0[..len];
        if reseal_after && Header::decode(&buf.0).is_ok() {
            // Make the header and table CRCs valid again where the edited header still
            // describes a table inside the buffer: the structural checks must hold alone.
            let h = Header::decode(&buf.0).unwrap();
            let t0 = h.table_offset as usize;
            let t1 = (h.section_count as usize).checked_mul(h.entry_len as usize).and_then(|t| t.checked_add(t0));
            if let Some(t1) = t1.filter(|&t1| t1 <= len && t0 <= t1) {
                let c = crc32(&buf.0[t0..t1]);
                write_u32(&mut buf.0, 40, c).unwrap();
            }
            if (h.header_len as usize) <= len && h.header_len >= 16 {
                let c = header_crc(&buf.0[..h.header_len as usize]);
                write_u32(&mut buf.0, 12, c).unwrap();
            }
        }
        let r = Blob::parse(&buf.0[..len]);
        if changed && !reseal_after {
            prop_assert!(r.is_err());
        }
        if let Ok(blob) = r {
            // Whatever loads must give in-bounds sections and a verifiable plan or an error.
            for s in blob.sections() {
                prop_assert!(s.bytes().len() <= len);
            }
            let mut t = [Tensor::new(0, 1, 0, 0); 8];
            let mut p = [Placement::default(); 8];
            let _ = blob.memory_plan(&mut t, &mut p);
        }
        let _ = Blob::parse(&buf.0[..cut % (len + 1)]);
    }
}

#[test]
fn longer_header_and_entries_of_a_newer_minor_version_are_read() {
    // Format 1.1 as a 1.0 reader must take it: an 80-byte header and 48-byte entries whose
    // extra bytes are covered by the CRCs and otherwise ignored.
    let payload = [9u8, 8, 7];
    let mut buf = aligned();
    let (header_len, entry_len, table_offset, offset, total) = (80, 48, 80, 128, 144);
    let e = Entry {
        kind: SectionKind::Weights.value(),
        flags: 0,
        offset: offset as u32,
        length: 3,
        align: 1,
        crc: crc32(&payload),
        elem: ElemType::I8 as u32,
        reserved: 0,
    };
    e.encode(&mut buf.0[table_offset..table_offset + ENTRY_LEN])
        .unwrap();
    buf.0[table_offset + ENTRY_LEN..table_offset + entry_len].fill(0xAB);
    buf.0[offset..offset + 3].copy_from_slice(&payload);
    let header = Header {
        major: 1,
        minor: 1,
        header_len: header_len as u32,
        header_crc: 0,
        flags: 0,
        blob_align: 16,
        total_len: total as u32,
        section_count: 1,
        table_offset: table_offset as u32,
        entry_len: entry_len as u32,
        table_crc: crc32(&buf.0[table_offset..table_offset + entry_len]),
    };
    header.encode(&mut buf.0).unwrap();
    buf.0[64..header_len].fill(0xCD);
    let c = header_crc(&buf.0[..header_len]);
    write_u32(&mut buf.0, 12, c).unwrap();
    let blob = Blob::parse_with(&buf.0[..total], &any_required()).unwrap();
    assert_eq!(blob.header().minor, 1);
    assert_eq!(blob.section(SectionKind::Weights), Some(&payload[..]));
    // The extension bytes are still protected.
    buf.0[70] ^= 1;
    assert_eq!(
        Blob::parse_with(&buf.0[..total], &any_required()).unwrap_err(),
        Error::BlobChecksum {
            what: "header",
            section_kind: 0
        }
    );
    buf.0[70] ^= 1;
    buf.0[table_offset + 40] ^= 1;
    assert_eq!(
        Blob::parse_with(&buf.0[..total], &any_required()).unwrap_err(),
        Error::BlobChecksum {
            what: "section table",
            section_kind: 0
        }
    );
}
