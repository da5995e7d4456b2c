//! The Heads section against the graph: a section that does not fit the model it sits in is
//! rejected at load (by the frame decoder the firmware and the host share), with an error
//! naming the output or head and what is wrong; a blob without one does not load as the
//! firmware loads it. The stand-in graph (`firmware_case::stand_in`) is the model.

use quadbev_core::model::heads::{HeadsPlace, OUTPUT_RECORD_LEN};
use quadbev_core::model::Heads;
use quadbev_core::Error as CoreError;
use quadbev_host::firmware_case::stand_in::StandIn;
use quadbev_host::firmware_case::{round_robin_schedule, FirmwareCase};
use quadbev_host::outputs::{heads_section, DecodeSpec, HEAD_OUTPUTS};
use quadbev_host::Error;

fn stand_in() -> StandIn {
    StandIn::with_outputs(&HEAD_OUTPUTS).unwrap()
}

/// The stand-in's case with `heads` as its Heads section.
fn case_with(s: &StandIn, heads: Option<Vec<u8>>) -> FirmwareCase {
    let mut case = s.case().unwrap();
    case.blob = s.blob_with(heads).unwrap();
    case
}

/// The core error of running the case.
fn load_error(case: &FirmwareCase) -> CoreError {
    match case.host_digests(round_robin_schedule) {
        Err(Error::Core(e)) => e,
        other => panic!("expected a core error, got {other:?}"),
    }
}

fn heads_error(case: &FirmwareCase, at: HeadsPlace, what: &str) {
    let e = load_error(case);
    match e {
        CoreError::BlobHeads { at: a, what: w } => {
            assert_eq!(a, at, "{e}");
            assert!(w.contains(what), "{e} does not say {what:?}");
        }
        other => panic!("expected a heads error ({what}), got {other}"),
    }
}

/// Heads section bytes of the stand-in graph with its decoder settings changed by `f`.
fn with_spec(s: &StandIn, f: impl FnOnce(&mut DecodeSpec)) -> Vec<u8> {
    let mut spec = s.decode.clone();
    f(&mut spec);
    heads_section(&s.builder, &s.names, &spec).unwrap()
}

#[test]
fn the_stand_in_section_fits_its_graph() {
    let s = stand_in();
    let case = s.case().unwrap();
    assert!(case.host_digests(round_robin_schedule).is_ok());
    let h = s.heads_section().unwrap();
    assert_eq!(
        DecodeSpec::from_head_settings(Heads::parse(&h).unwrap().settings()).unwrap(),
        s.decode
    );
}

/// Every check against the graph, each broken alone.
#[test]
fn a_section_that_does_not_fit_the_graph_is_rejected() {
    let s = stand_in();
    let out = |k: u32| HeadsPlace::Output(k);
    // Channels of a role: det.reg (2) and det.dim (3) swapped by name.
    let mut names = s.names.clone();
    names.swap(1, 3);
    let swapped = heads_section(&s.builder, &names, &s.decode).unwrap();
    heads_error(
        &case_with(&s, Some(swapped)),
        out(1),
        "det.dim must have 3 channels",
    );
    // Grid of a head: one column more than the outputs have.
    let wide = with_spec(&s, |d| d.det_size.1 += 1);
    heads_error(&case_with(&s, Some(wide)), out(0), "grid differs");
    let tall = with_spec(&s, |d| d.lane_size.0 -= 1);
    heads_error(&case_with(&s, Some(tall)), out(7), "grid differs");
    // Classes: the NMS groups, the map, lane and occupancy classes.
    let nine = with_spec(&s, |d| d.det_groups.last_mut().unwrap().classes = 1);
    heads_error(&case_with(&s, Some(nine)), out(0), "NMS groups' classes");
    let map5 = with_spec(&s, |d| d.map_classes = 5);
    heads_error(&case_with(&s, Some(map5)), out(6), "map.logits channels");
    let lane3 = with_spec(&s, |d| d.lane_classes = 3);
    heads_error(&case_with(&s, Some(lane3)), out(10), "lane.class channels");
    let occ = with_spec(&s, |d| d.occ.nz = 3);
    heads_error(&case_with(&s, Some(occ)), out(11), "occ.logits channels");
    // The head of an output: the shared BEV output said to be a detection output.
    let with_bev: Vec<&'static str> = HEAD_OUTPUTS.iter().copied().chain(["bev"]).collect();
    let b = StandIn::with_outputs(&with_bev).unwrap();
    let mut bytes = b.heads_section().unwrap();
    bytes[16 + 12 * OUTPUT_RECORD_LEN + 1] = 1;
    heads_error(&case_with(&b, Some(bytes)), out(12), "head differs");
    // The output count: the section of the graph with one output more.
    let more = b.heads_section().unwrap();
    heads_error(
        &case_with(&s, Some(more)),
        HeadsPlace::Header,
        "output count differs",
    );
}

/// Malformed bytes are rejected the same way once in a blob, and a blob without a Heads
/// section does not load as the firmware loads it.
#[test]
fn malformed_or_missing_sections_do_not_load() {
    let s = stand_in();
    let mut bytes = s.heads_section().unwrap();
    bytes[16 + 2 * OUTPUT_RECORD_LEN] = 99;
    heads_error(
        &case_with(&s, Some(bytes)),
        HeadsPlace::Output(2),
        "unknown role",
    );
    let e = load_error(&case_with(&s, None));
    assert_eq!(e, CoreError::BlobMissingSection { kind: 13 }, "{e}");
    assert!(e.to_string().contains("(heads)"), "{e}");
    // A missing section is also an error when writing the firmware case.
    let dir = std::env::temp_dir().join(format!("quadbev-heads-{}", std::process::id()));
    assert!(case_with(&s, None).write_dir(&dir).is_err());
    let _ = std::fs::remove_dir_all(&dir);
}
