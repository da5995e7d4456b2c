//! Host-side blob tests: the writer's round trip through the core reader, corruption and
//! truncation of a writer-made blob, the plan section from a real plan, atomic file writes,
//! and the firmware constants.

use std::fs;
use std::path::PathBuf;

use memory_plan::{plan, scratch_len, verify, Options, Placement, Pool, Problem, Tensor};
use quadbev_core::fixed_point::Rounding;
use quadbev_core::model::{Blob, ElemType, LoadOptions, SectionKind};
use quadbev_host::blob::{
    encode_le, encode_plan, firmware_constants, write_blob_file, AlignedBlob, BlobWriter,
};

/// A fresh empty directory under the system temp dir, removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new(tag: &str) -> Self {
        let p = std::env::temp_dir().join(format!("quadbev-blob-{tag}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&p);
        fs::create_dir_all(&p).unwrap();
        Self(p)
    }
    fn entries(&self) -> Vec<String> {
        let mut v: Vec<String> = fs::read_dir(&self.0)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = fs::remove_dir_all(&self.0);
    }
}

/// A small schedule: a chain of five tensors where each lives two steps, and a persistent
/// history, planned by `memory_plan::plan`.
fn planned() -> (Vec<Tensor>, Vec<Pool>, Vec<Placement>, usize) {
    let tensors = vec![
        Tensor::new(1000, 16, 0, 1),
        Tensor::new(500, 16, 1, 2),
        Tensor::new(800, 32, 2, 3),
        Tensor::new(800, 32, 3, 4).overwriting(2),
        Tensor::new(100, 4, 4, 5),
        Tensor::persistent(256, 16),
    ];
    let pools = vec![Pool { capacity: 1 << 20 }];
    let problem = Problem {
        tensors: &tensors,
        pools: &pools,
    };
    let mut out = vec![Placement::default(); tensors.len()];
    let mut scratch = vec![0usize; scratch_len(tensors.len())];
    let report = plan(&problem, &Options::default(), &mut out, &mut scratch).unwrap();
    verify(&problem, &out).unwrap();
    (tensors, pools, out, report.arena_bytes)
}

struct Fixture {
    weights: Vec<i8>,
    biases: Vec<i32>,
    ranks: Vec<u16>,
    mults: Vec<u32>,
    meta: Vec<u8>,
    arena: usize,
    blob: Vec<u8>,
}

fn fixture() -> Fixture {
    let weights: Vec<i8> = (0..301).map(|i| ((i * 37) % 255) as i8).collect();
    let biases: Vec<i32> = (0..17).map(|i| (i - 8) * 1_000_003).collect();
    let ranks: Vec<u16> = (0..23).map(|i| (i * 2851) as u16).collect();
    let mults: Vec<u32> = (0..9).map(|i| (1u32 << 30) + i * 12345).collect();
    let meta = b"preset=tiny".to_vec();
    let (t, p, pl, arena) = planned();
    let mut w = BlobWriter::new(Rounding::Double);
    w.add(SectionKind::Meta, meta.clone(), 1)
        .add_array(SectionKind::Weights, &weights, 1)
        .add_array(SectionKind::Biases, &biases, 16)
        .add_array(SectionKind::BevPoolTables, &ranks, 2)
        .add_array(SectionKind::QuantParams, &mults, 64);
    w.add_plan(
        &Problem {
            tensors: &t,
            pools: &p,
        },
        &pl,
    )
    .unwrap();
    assert_eq!(w.len(), 6);
    let blob = w.finish().unwrap();
    Fixture {
        weights,
        biases,
        ranks,
        mults,
        meta,
        arena,
        blob,
    }
}

#[test]
fn writer_round_trip_through_the_core_reader() {
    let f = fixture();
    let a = AlignedBlob::from_bytes(&f.blob);
    assert_eq!(a.as_bytes().as_ptr() as usize % 64, 0);
    let blob = Blob::parse(a.as_bytes()).unwrap();
    assert_eq!(blob.align(), 64);
    assert_eq!(blob.rounding(), Rounding::Double);
    assert_eq!(blob.section(SectionKind::Meta), Some(&f.meta[..]));
    assert_eq!(
        blob.section(SectionKind::Weights),
        Some(&encode_le(&f.weights)[..])
    );
    let w = blob.get(SectionKind::Weights).unwrap();
    assert_eq!(w.elem(), ElemType::I8);
    assert_eq!(w.as_i8().unwrap(), &f.weights[..]);
    let b = blob.get(SectionKind::Biases).unwrap();
    assert_eq!(b.align(), 16);
    assert_eq!(b.le::<i32>().unwrap().iter().collect::<Vec<_>>(), f.biases);
    #[cfg(target_endian = "little")]
    {
        assert_eq!(b.as_i32().unwrap(), &f.biases[..]);
        let r = blob.get(SectionKind::BevPoolTables).unwrap();
        assert_eq!(r.as_u16().unwrap(), &f.ranks[..]);
        let q = blob.get(SectionKind::QuantParams).unwrap();
        assert_eq!(q.as_u32().unwrap(), &f.mults[..]);
        assert_eq!(q.bytes().as_ptr() as usize % 64, 0);
    }
    // The plan decodes to what was planned, and its arena is the planner's.
    let (t, p, pl, _) = planned();
    let mut ts = vec![Tensor::new(0, 1, 0, 0); t.len()];
    let mut ps = vec![Placement::default(); t.len()];
    let loaded = blob.memory_plan(&mut ts, &mut ps).unwrap();
    assert_eq!(loaded.problem().tensors, &t[..]);
    assert_eq!(loaded.pools(), &p[..]);
    assert_eq!(loaded.placements(), &pl[..]);
    assert_eq!(loaded.required_arena_bytes().unwrap(), f.arena);
    assert_eq!(loaded.persistent_bytes().unwrap(), 256);
    assert_eq!(loaded.required_arena_align(), 32);
}

#[test]
fn encode_le_is_little_endian() {
    assert_eq!(encode_le(&[0x0102_0304u32]), vec![4, 3, 2, 1]);
    assert_eq!(encode_le(&[-2i16, 0x0102]), vec![0xFE, 0xFF, 2, 1]);
    assert_eq!(encode_le(&[-1i8, 5]), vec![0xFF, 5]);
    assert_eq!(encode_le::<i32>(&[]), Vec::<u8>::new());
    assert_eq!(encode_le(&[i32::MIN]), vec![0, 0, 0, 0x80]);
}

#[test]
fn every_single_byte_flip_and_truncation_of_a_writer_blob_is_rejected() {
    let f = fixture();
    let len = f.blob.len();
    let mut flipped = f.blob.clone();
    for i in 0..len {
        for mask in [0x01u8, 0x02, 0x40, 0x80, 0xFF] {
            flipped[i] ^= mask;
            let a = AlignedBlob::from_bytes(&flipped);
            assert!(Blob::parse(a.as_bytes()).is_err(), "byte {i} ^ {mask:#x}");
            flipped[i] ^= mask;
        }
    }
    let a = AlignedBlob::from_bytes(&f.blob);
    for n in 0..len {
        assert!(Blob::parse(&a.as_bytes()[..n]).is_err(), "truncated to {n}");
    }
}

#[test]
fn writer_errors_are_core_errors() {
    let mut w = BlobWriter::new(Rounding::Double);
    w.add(SectionKind::Rig, vec![1, 2], 4)
        .add(SectionKind::Rig, vec![3], 4);
    let e = w.finish().unwrap_err();
    assert!(e.to_string().contains("duplicate section kind"), "{e}");
    let mut w = BlobWriter::new(Rounding::Double);
    w.add(SectionKind::Rig, vec![1], 3);
    assert!(w.finish().unwrap_err().to_string().contains("power of two"));
    // An invalid plan is refused before anything is written.
    let (t, p, mut pl, _) = planned();
    pl[1].offset = pl[0].offset;
    let e = encode_plan(
        &Problem {
            tensors: &t,
            pools: &p,
        },
        &pl,
    )
    .unwrap_err();
    assert!(e.to_string().contains("memory plan rejected"), "{e}");
}

#[test]
fn blob_file_is_written_atomically() {
    let dir = TempDir::new("atomic");
    let path = dir.0.join("m.qbev");
    let f = fixture();
    write_blob_file(&path, &f.blob).unwrap();
    assert_eq!(fs::read(&path).unwrap(), f.blob);
    assert_eq!(
        dir.entries(),
        vec!["m.qbev".to_string()],
        "no temporary left"
    );
    // Overwriting replaces the whole file.
    write_blob_file(&path, b"short").unwrap();
    assert_eq!(fs::read(&path).unwrap(), b"short");
    assert_eq!(dir.entries(), vec!["m.qbev".to_string()]);
    // A target that cannot be replaced (a non-empty directory): an error naming the path,
    // the directory untouched, no temporary left.
    let sub = dir.0.join("sub");
    fs::create_dir(&sub).unwrap();
    fs::write(sub.join("keep"), b"x").unwrap();
    let e = write_blob_file(&sub, &f.blob).unwrap_err();
    assert!(e.to_string().contains("sub"), "{e}");
    assert_eq!(fs::read(sub.join("keep")).unwrap(), b"x");
    assert_eq!(dir.entries(), vec!["m.qbev".to_string(), "sub".to_string()]);
    // A missing directory: an error, nothing created.
    let e = write_blob_file(&dir.0.join("nope").join("m.qbev"), &f.blob).unwrap_err();
    assert!(e.to_string().contains("nope"), "{e}");
    assert!(!dir.0.join("nope").exists());
}

#[test]
fn write_file_loads_the_blob_first_and_reads_back() {
    let dir = TempDir::new("writefile");
    let path = dir.0.join("m.qbev");
    let mut w = BlobWriter::new(Rounding::Single);
    w.add_array(SectionKind::Weights, &[1i8, 2, 3], 1);
    // The default load options require the memory plan: nothing is written.
    let e = w.write_file(&path, &LoadOptions::default()).unwrap_err();
    assert!(e.to_string().contains("memory-plan"), "{e}");
    assert!(dir.entries().is_empty());
    let (t, p, pl, _) = planned();
    w.add_plan(
        &Problem {
            tensors: &t,
            pools: &p,
        },
        &pl,
    )
    .unwrap();
    let n = w.write_file(&path, &LoadOptions::default()).unwrap();
    let back = AlignedBlob::read_file(&path).unwrap();
    assert_eq!(back.as_bytes().len(), n);
    let blob = Blob::parse(back.as_bytes()).unwrap();
    assert_eq!(blob.rounding(), Rounding::Single);
    assert_eq!(
        blob.get(SectionKind::Weights).unwrap().as_i8().unwrap(),
        &[1, 2, 3]
    );
    let missing = AlignedBlob::read_file(&dir.0.join("absent.qbev")).unwrap_err();
    assert!(missing.to_string().contains("absent.qbev"));
}

/// A hand plan with known numbers: two pools; pool 0 holds a (0..64) and b (64..96), pool 1
/// holds the persistent h (0..48, alignment 32) and c (64..160). Pool 0 needs 96, pool 1 160,
/// the arena 256, alignment 32, persistent 48.
fn hand_plan_blob() -> Vec<u8> {
    let tensors = [
        Tensor::new(64, 16, 0, 1),
        Tensor::new(32, 8, 1, 2),
        Tensor::persistent(48, 32).in_pool(1),
        Tensor::new(96, 16, 0, 2),
    ];
    let pools = [Pool { capacity: 128 }, Pool { capacity: 4096 }];
    let placements = [
        Placement { offset: 0, pool: 0 },
        Placement {
            offset: 64,
            pool: 0,
        },
        Placement { offset: 0, pool: 1 },
        Placement {
            offset: 64,
            pool: 1,
        },
    ];
    let mut w = BlobWriter::new(Rounding::Double);
    w.add_plan(
        &Problem {
            tensors: &tensors,
            pools: &pools,
        },
        &placements,
    )
    .unwrap();
    w.finish().unwrap()
}

#[test]
fn firmware_constants_snippet() {
    let bytes = hand_plan_blob();
    let a = AlignedBlob::from_bytes(&bytes);
    let blob = Blob::parse(a.as_bytes()).unwrap();
    let s = firmware_constants(&blob).unwrap();
    let total = bytes.len();
    for line in [
        "pub const QUADBEV_ARENA_BYTES: usize = 256;".to_string(),
        "pub const QUADBEV_ARENA_ALIGN: usize = 32;".to_string(),
        "pub const QUADBEV_PERSISTENT_BYTES: usize = 48;".to_string(),
        "pub const QUADBEV_POOL_0_BYTES: usize = 96;".to_string(),
        "pub const QUADBEV_POOL_1_BYTES: usize = 160;".to_string(),
        format!("pub const QUADBEV_BLOB_BYTES: usize = {total};"),
        "pub const QUADBEV_BLOB_ALIGN: usize = 16;".to_string(),
        "#[repr(C, align(32))]".to_string(),
        "pub struct QuadbevArena(pub [u8; QUADBEV_ARENA_BYTES]);".to_string(),
    ] {
        assert!(s.lines().any(|l| l == line), "missing {line:?} in\n{s}");
    }
    assert!(!s.contains("/work/"), "no machine paths in generated code");
    if std::env::var_os("QUADBEV_PRINT_SNIPPET").is_some() {
        println!("{s}");
    }
}

#[test]
fn firmware_constants_snippet_compiles() {
    let bytes = hand_plan_blob();
    let a = AlignedBlob::from_bytes(&bytes);
    let blob = Blob::parse(a.as_bytes()).unwrap();
    let mut src = firmware_constants(&blob).unwrap();
    // The generated items must compile as a no_std library and hold these values.
    src.insert_str(0, "#![no_std]\n");
    src.push_str(
        "const _: () = assert!(QUADBEV_ARENA_BYTES == 256);\n\
         const _: () = assert!(core::mem::align_of::<QuadbevArena>() == 32);\n\
         const _: () = assert!(core::mem::size_of::<QuadbevArena>() == 256);\n\
         pub static ARENA: QuadbevArena = QuadbevArena([0; QUADBEV_ARENA_BYTES]);\n",
    );
    let dir = TempDir::new("snippet");
    let file = dir.0.join("arena.rs");
    fs::write(&file, &src).unwrap();
    let rustc = std::env::var("RUSTC").unwrap_or_else(|_| "rustc".into());
    let out = std::process::Command::new(rustc)
        .args([
            "--edition",
            "2021",
            "--crate-type",
            "lib",
            "--emit",
            "metadata",
        ])
        .arg("--out-dir")
        .arg(&dir.0)
        .arg(&file)
        .output()
        .expect("rustc runs");
    assert!(
        out.status.success(),
        "generated snippet does not compile:\n{src}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn firmware_constants_need_a_plan() {
    let mut w = BlobWriter::new(Rounding::Double);
    w.add(SectionKind::Meta, b"x".to_vec(), 1);
    let bytes = w.finish().unwrap();
    let a = AlignedBlob::from_bytes(&bytes);
    let opts = LoadOptions {
        required: &[],
        allow_trailing: false,
    };
    let blob = Blob::parse_with(a.as_bytes(), &opts).unwrap();
    let e = firmware_constants(&blob).unwrap_err();
    assert!(e.to_string().contains("memory-plan"), "{e}");
}
