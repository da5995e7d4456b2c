//! Hostile input at the library level: a blob whose Meta or Rig section disagrees with its
//! graph (re-emitted with valid checksums, so only the JSON is wrong), an arena size that
//! overflows, a camera image whose header lies about a huge size, malformed safetensors and
//! absurd sequence lengths. Each is an error naming the place, before anything is sized from
//! the bad value.

use std::sync::OnceLock;

use quadbev_core::exec::{ExecPath, HeadMask};
use quadbev_core::model::SectionKind;
use quadbev_host::frames::scene_frames;
use quadbev_host::graph::NetConfig;
use quadbev_host::int8::build::{uncalibrated_model, BuildOptions, BuiltModel, Recipe};
use quadbev_host::int8::sim::HostModel;
use quadbev_host::rig::Rig;
use serde_json::{json, Value};

/// The uncalibrated tiny model (same graph as the calibrated one, built in a second).
fn tiny() -> &'static BuiltModel {
    static M: OnceLock<BuiltModel> = OnceLock::new();
    M.get_or_init(|| {
        let net = Recipe::builtin(NetConfig::tiny()).float_net().unwrap();
        uncalibrated_model(&net, &BuildOptions::default()).unwrap()
    })
}

/// The tiny blob with its Meta JSON changed by `edit` and its Rig section replaced by `rig`,
/// written by the blob writer (every checksum valid).
fn reblob(edit: &dyn Fn(&mut Value), rig: Option<Rig>) -> Vec<u8> {
    let b = tiny();
    let mut meta = serde_json::to_value(&b.meta).unwrap();
    edit(&mut meta);
    let rig = rig.unwrap_or_else(|| Rig::nuscenes_like(192, 64));
    b.graph
        .builder
        .to_blob_with(
            &b.plan,
            &[
                (SectionKind::Meta, serde_json::to_vec(&meta).unwrap(), 4),
                (SectionKind::Rig, rig.to_json().into_bytes(), 4),
                (SectionKind::Heads, heads_of(&b.blob), 4),
            ],
        )
        .unwrap()
}

/// The Heads section of `blob`, copied unchanged.
fn heads_of(blob: &[u8]) -> Vec<u8> {
    let aligned = quadbev_host::blob::AlignedBlob::from_bytes(blob);
    let b = quadbev_core::model::Blob::parse(aligned.as_bytes()).unwrap();
    b.get(SectionKind::Heads).unwrap().bytes().to_vec()
}

fn load_err(blob: &[u8]) -> String {
    match HostModel::from_bytes(blob) {
        Ok(_) => panic!("a disagreeing blob loaded"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn the_unchanged_reblob_loads() {
    HostModel::from_bytes(&reblob(&|_| {}, None)).unwrap();
}

#[test]
fn a_meta_that_disagrees_with_the_graph_is_an_error_naming_the_field() {
    type Edit = Box<dyn Fn(&mut Value)>;
    let cases: Vec<(Edit, Option<Rig>, &[&str])> = vec![
        // Out of bounds: refused before anything is sized from it (a million warp grids, an
        // 8 TB history grid, 6.6 GB of float network).
        (
            Box::new(|m| m["config"]["frames"] = json!(1_000_000)),
            None,
            &["Meta section", "frames"],
        ),
        (
            Box::new(|m| m["config"]["bev"]["cell"] = json!(0.0001)),
            None,
            &["Meta section", "bev"],
        ),
        (
            Box::new(|m| m["config"]["context_channels"] = json!(65536)),
            None,
            &["Meta section", "context_channels"],
        ),
        // In bounds, but not the graph's.
        (
            Box::new(|m| m["config"]["frames"] = json!(3)),
            None,
            &["Meta section", "`config.frames` = 3", "2 warp-grid inputs"],
        ),
        (
            Box::new(|m| m["config"]["bev"]["cell"] = json!(1.6)),
            None,
            &["Meta section", "`config.bev`", "warp_grid.1"],
        ),
        (
            Box::new(|m| m["config"]["context_channels"] = json!(32)),
            None,
            &["`config.context_channels`", "bev_curr"],
        ),
        (
            Box::new(|m| m["config"]["image_w"] = json!(384)),
            Some(Rig::nuscenes_like(384, 64)),
            &["`config.image_w`", "images.u8"],
        ),
        (
            Box::new(|m| m["config"]["det"]["classes"] = json!(3)),
            None,
            &["`config.det.classes`", "det.heatmap"],
        ),
        (
            Box::new(|m| m["config"]["map"]["grid"]["cell"] = json!(2.0)),
            None,
            &["`config.map`", "map.logits"],
        ),
        (
            Box::new(|m| m["config"]["lane"]["upsample"] = json!(4)),
            None,
            &["`config.lane.upsample`"],
        ),
        (
            Box::new(|m| {
                let o = m["outputs"].as_array_mut().unwrap();
                o.swap(0, 1);
            }),
            None,
            &["`outputs[0]`"],
        ),
        (
            Box::new(|m| m["inputs"][1]["tensor"] = json!(0)),
            None,
            &["`inputs[1]`"],
        ),
        (
            Box::new(|m| m["bev_curr"] = json!(1u64 << 40)),
            None,
            &["bev_curr"],
        ),
        (
            Box::new(|m| {
                m["tensor_names"].as_array_mut().unwrap().pop();
            }),
            None,
            &["`tensor_names`"],
        ),
        (
            Box::new(|m| m["channel_gains"] = json!({"121": [0.0, 1.0]})),
            None,
            &["`channel_gains` of tensor 121"],
        ),
    ];
    for (k, (edit, rig, want)) in cases.into_iter().enumerate() {
        let e = load_err(&reblob(&*edit, rig));
        for w in want {
            assert!(e.contains(w), "case {k}: `{e}` lacks `{w}`");
        }
        assert_eq!(e.matches("model blob").count(), 1, "case {k}: {e}");
    }
}

#[test]
fn a_rig_section_that_disagrees_is_an_error_from_the_rig_section() {
    // A transform that would render 30 GB frames (the issue's panic inside `image`).
    let mut rig = Rig::nuscenes_like(192, 64);
    rig.transform.sensor_w = 200_000;
    rig.transform.resize = 100.0;
    let e = load_err(&reblob(&|_| {}, Some(rig)));
    assert!(
        e.contains("model blob Rig section") && e.contains("sensor size"),
        "{e}"
    );
    // A valid rig for another network.
    let e = load_err(&reblob(&|_| {}, Some(Rig::nuscenes_like(704, 256))));
    assert!(
        e.contains("model blob Rig section") && e.contains("disagrees"),
        "{e}"
    );
    let mut rig = Rig::nuscenes_like(192, 64);
    rig.cameras.truncate(2);
    let e = load_err(&reblob(&|_| {}, Some(rig)));
    assert!(e.contains("2 cameras"), "{e}");
}

#[test]
fn core_blob_errors_say_model_blob_once() {
    let blob = &tiny().blob;
    for bad in [blob[..blob.len() / 2].to_vec(), b"NOPE".repeat(64), {
        let mut b = blob.clone();
        b[blob.len() / 3] ^= 1;
        b
    }] {
        let e = load_err(&bad);
        assert_eq!(e.matches("model blob").count(), 1, "{e}");
    }
}

#[test]
fn an_arena_size_that_overflows_is_an_error_not_a_panic() {
    let m = HostModel::from_bytes(&tiny().blob).unwrap();
    let net = Recipe::builtin(NetConfig::tiny()).float_net().unwrap();
    let frames = scene_frames(1, 1, &net.rig).unwrap();
    for bytes in [usize::MAX, usize::MAX - 3] {
        let e = m
            .run(
                &frames,
                &|_| HeadMask::ALL,
                ExecPath::Dispatch,
                Some(bytes),
                &mut |_| Ok(()),
            )
            .unwrap_err()
            .to_string();
        assert!(e.contains("arena") && e.contains("overflows"), "{e}");
    }
}

#[test]
fn absurd_sequence_lengths_are_refused_before_the_scene_exists() {
    let rig = Rig::nuscenes_like(192, 64);
    let t = std::time::Instant::now();
    let e = scene_frames(1, usize::MAX, &rig).unwrap_err().to_string();
    assert!(e.contains("10000"), "{e}");
    assert!(t.elapsed().as_secs() < 1);
}

/// A PNG whose header says `w x h` and whose image data is a few bytes (a tiny file that
/// claims a huge image).
fn png_header_only(w: u32, h: u32) -> Vec<u8> {
    let chunk = |kind: &[u8], data: &[u8]| {
        let mut body = kind.to_vec();
        body.extend(data);
        let mut c = (data.len() as u32).to_be_bytes().to_vec();
        c.extend(&body);
        c.extend(crc32(&body).to_be_bytes());
        c
    };
    let mut ihdr = w.to_be_bytes().to_vec();
    ihdr.extend(h.to_be_bytes());
    ihdr.extend([8, 2, 0, 0, 0]); // 8-bit RGB
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    png.extend(chunk(b"IHDR", &ihdr));
    png.extend(chunk(b"IDAT", &[0x78, 0x9c, 0x03, 0x00]));
    png.extend(chunk(b"IEND", &[]));
    png
}

fn crc32(bytes: &[u8]) -> u32 {
    let mut c = !0u32;
    for &b in bytes {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 {
                (c >> 1) ^ 0xEDB8_8320
            } else {
                c >> 1
            };
        }
    }
    !c
}

#[test]
fn camera_image_sizes_are_checked_from_the_header_before_decoding() {
    let dir = std::env::temp_dir().join(format!("qb-hostile-png-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let big = dir.join("big.png");
    std::fs::write(&big, png_header_only(16000, 9000)).unwrap();
    let rig = Rig::nuscenes_like(192, 64);
    let paths = vec![big.clone(); 6];
    let e = quadbev_host::scene::input::load_camera_images(&paths, &rig)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("big.png") && e.contains("16000x9000") && e.contains("header"),
        "{e}"
    );
    // The right size in the header but no data: a decode error naming the file.
    let lying = dir.join("lying.png");
    std::fs::write(&lying, png_header_only(1600, 900)).unwrap();
    let e = quadbev_host::scene::input::load_camera_images(&vec![lying; 6], &rig)
        .unwrap_err()
        .to_string();
    assert!(e.contains("lying.png"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn safetensors_errors_name_the_file_and_the_tensor() {
    let g = quadbev_host::graph::build(&NetConfig::tiny()).unwrap();
    let dir = std::env::temp_dir().join(format!("qb-hostile-st-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // A header that claims more bytes than the file has: the reader's own error.
    let f = dir.join("broken.safetensors");
    let header = br#"{"x":{"dtype":"F32","shape":[1000],"data_offsets":[0,4000]}}"#;
    let mut bytes = (header.len() as u64).to_le_bytes().to_vec();
    bytes.extend(header);
    bytes.extend([0u8; 16]);
    std::fs::write(&f, &bytes).unwrap();
    let e = quadbev_host::weights::Weights::load_safetensors(&f, &g)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("broken.safetensors") && e.contains("safetensors header"),
        "{e}"
    );
    // A well-formed file missing a tensor: the file and the tensor.
    let w = quadbev_host::weights::Weights::synthetic(&g, 0);
    let mut missing = w.clone();
    missing.tensors.remove("neck.conv.1.bias");
    let f = dir.join("partial.safetensors");
    missing.save_safetensors(&f).unwrap();
    let e = quadbev_host::weights::Weights::load_safetensors(&f, &g)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("partial.safetensors") && e.contains("`neck.conv.1.bias`"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
#[ignore = "paper preset: seconds and ~1 GB"]
fn the_paper_blob_passes_its_meta_checks() {
    let net = Recipe::builtin(NetConfig::paper()).float_net().unwrap();
    let b = uncalibrated_model(&net, &BuildOptions::default()).unwrap();
    let m = HostModel::from_bytes(&b.blob).unwrap();
    assert_eq!(m.config(), &NetConfig::paper());
}

#[test]
fn files_above_their_kind_limit_are_refused_before_they_are_read() {
    use quadbev_host::limits::{MAX_BLOB_FILE_BYTES, MAX_WEIGHTS_FILE_BYTES};
    let dir = std::env::temp_dir().join(format!("qb-hostile-big-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // Sparse files: the size is in the metadata, no byte is written or read.
    let sparse = |name: &str, len: u64| {
        let p = dir.join(name);
        std::fs::File::create(&p).unwrap().set_len(len).unwrap();
        p
    };
    let blob = sparse("huge.qbev", MAX_BLOB_FILE_BYTES + 1);
    let e = HostModel::read_file(&blob).unwrap_err().to_string();
    assert!(
        e.contains("huge.qbev") && e.contains("above the limit"),
        "{e}"
    );
    let e = quadbev_host::blob::AlignedBlob::read_file(&blob)
        .unwrap_err()
        .to_string();
    assert!(e.contains("above the limit"), "{e}");
    let st = sparse("huge.safetensors", MAX_WEIGHTS_FILE_BYTES + 1);
    let g = quadbev_host::graph::build(&NetConfig::tiny()).unwrap();
    let e = quadbev_host::weights::Weights::load_safetensors(&st, &g)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("huge.safetensors") && e.contains("above the limit"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
