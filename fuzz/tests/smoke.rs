//! A seeded mutation run of every target in the default test run (no libFuzzer: stable
//! `cargo test`): mutants of the seed corpora, blobs through the blob-aware mutator. The long,
//! coverage-guided runs are `tools/fuzz.sh`; this keeps the harness and the targets working
//! and catches the shallow findings in every CI run.

use std::path::Path;

use quadbev_core::model::Blob;
use quadbev_core::Error;
use quadbev_fuzz::blob_mutate::{self, ByteMutator, RawBlob, RngMutator};
use quadbev_fuzz::{Outcome, TARGETS};
use quadbev_host::blob::AlignedBlob;
use quadbev_rng::SplitMix64;

fn seeds(name: &str) -> Vec<Vec<u8>> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("corpus")
        .join(name);
    let mut v: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    v.sort();
    v.iter().map(|p| std::fs::read(p).unwrap()).collect()
}

/// Mutants per target in the default run (blob targets run a model per case).
fn cases(blob: bool) -> usize {
    if blob {
        150
    } else {
        1500
    }
}

#[test]
fn mutants_of_every_seed_corpus_run_without_a_panic() {
    for t in &TARGETS {
        let corpus = seeds(t.name);
        let mut m = RngMutator(SplitMix64::new(0x5eed));
        let mut counts = [0usize; 4];
        for k in 0..cases(t.blob) {
            let base = &corpus[k % corpus.len()];
            let input = if t.blob {
                blob_mutate::mutate(base, t.max_len, k as u64, &mut m)
            } else {
                let mut v = base.clone();
                m.mutate(&mut v, t.max_len);
                v
            };
            let o = (t.run)(&input);
            counts[o as usize] += 1;
        }
        println!(
            "{:<12} rejected {:>5}  over budget {:>4}  accepted {:>5}  ran {:>4}",
            t.name, counts[0], counts[1], counts[2], counts[3]
        );
    }
}

#[test]
fn blob_mutants_get_past_the_checksums() {
    // The point of the blob-aware mutator: its mutants fail on what they changed, not on a
    // CRC. Count the mutants whose parse stops at a checksum.
    let corpus = seeds("blob_run");
    let mut m = RngMutator(SplitMix64::new(7));
    let (mut parsed, mut checksum, n) = (0, 0, 400);
    for k in 0..n {
        let input = blob_mutate::mutate(&corpus[k % corpus.len()], 1 << 17, k as u64, &mut m);
        let aligned = AlignedBlob::from_bytes(&input);
        match Blob::parse(aligned.as_bytes()) {
            Ok(_) => parsed += 1,
            Err(Error::BlobChecksum { .. }) => checksum += 1,
            Err(_) => {}
        }
    }
    println!("{n} mutants: {parsed} parse, {checksum} stop at a checksum");
    assert_eq!(checksum, 0, "mutants stopped at a checksum");
    assert!(
        parsed * 2 > n,
        "fewer than half the mutants parse: {parsed} of {n}"
    );
}

#[test]
fn a_blob_survives_decode_and_encode_unchanged() {
    for b in seeds("blob_run") {
        let raw = RawBlob::decode(&b).expect("a seed decodes");
        assert_eq!(raw.encode().expect("and lays out again"), b);
    }
}

#[test]
fn a_plain_byte_mutation_of_a_blob_stops_at_a_checksum() {
    // Without the mutator, a flipped payload byte never reaches a parser: the reason for it.
    let b = &seeds("blob_run")[0];
    let raw = RawBlob::decode(b).unwrap();
    let mut v = b.clone();
    // The first byte of the last section's payload (its offset is table entry field 8).
    let entry = 64 + 32 * (raw.sections.len() - 1);
    let off = u32::from_le_bytes(v[entry + 8..entry + 12].try_into().unwrap()) as usize;
    v[off] ^= 1;
    let aligned = AlignedBlob::from_bytes(&v);
    assert!(matches!(
        Blob::parse(aligned.as_bytes()),
        Err(Error::BlobChecksum { .. })
    ));
    blob_mutate::fix_checksums(&mut v);
    let aligned = AlignedBlob::from_bytes(&v);
    assert!(!matches!(
        Blob::parse(aligned.as_bytes()),
        Err(Error::BlobChecksum { .. })
    ));
}

#[test]
fn outcomes_are_the_same_for_the_same_input() {
    // libFuzzer needs a deterministic target: the frame inputs derive from the blob.
    let b = &seeds("blob_run")[0];
    let t = quadbev_fuzz::targets::by_name("blob_run").unwrap();
    assert_eq!((t.run)(b), Outcome::Ran);
    assert_eq!((t.run)(b), Outcome::Ran);
}
