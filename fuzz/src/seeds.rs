//! The seed corpora (`fuzz/corpus/<target>/`, written by `cargo run -p quadbev-fuzz --bin
//! fuzz-seeds`): small valid inputs that reach every stage of their target, so mutation
//! starts deep. The model blobs are the `micro` network ([`micro_config`]: one camera, 32 x 64
//! input, every op kind of the real network at 4 to 8 channels, a frame in milliseconds)
//! and the firmware's stand-in graph.

use quadbev_host::firmware_case::stand_in::StandIn;
use quadbev_host::firmware_case::FirmwareCase;
use quadbev_host::graph::config::GridSpec;
use quadbev_host::graph::NetConfig;
use quadbev_host::int8::build::{BuildOptions, Recipe};
use quadbev_host::outputs::HEAD_OUTPUTS;
use quadbev_host::rig::Rig;
use quadbev_rng::SplitMix64;

/// The `micro` network: the `tiny` preset at the smallest sizes the config accepts.
pub fn micro_config() -> NetConfig {
    let mut c = NetConfig::tiny();
    c.name = "micro".into();
    c.cameras = 1;
    c.image_h = 32;
    c.image_w = 64;
    c.stem = [4; 4];
    c.elan_hidden = [4; 4];
    c.elan_out = [4, 8, 8, 8];
    c.elan_depth = 2;
    c.neck_channels = 8;
    c.depth_mid = 8;
    c.depth_aspp = 4;
    c.depth.min = 2.0;
    c.depth.max = 20.0;
    c.depth.step = 6.0;
    c.context_channels = 4;
    c.frames = 2;
    c.bev = GridSpec::square(12.8, 3.2, -5.0, 3.0);
    c.bev_channels = [4; 3];
    c.bev_neck_channels = 4;
    c.det.encoder = 4;
    c.det.head_conv = 4;
    c.det.classes = 3;
    c.map.encoder = 4;
    c.map.channels = 4;
    c.map.classes = 2;
    c.map.grid = GridSpec::square(12.8, 3.2, -5.0, 3.0);
    c.lane.encoder = 4;
    c.lane.channels = 4;
    c.lane.classes = 2;
    c.occ.encoder = 4;
    c.occ.channels = 4;
    c.occ.z_bins = 2;
    c.occ.classes = 3;
    c.occ.grid = GridSpec::square(12.8, 3.2, -1.0, 5.4);
    c
}

/// The rig of the `micro` network: the front camera of the nuScenes-like rig.
pub fn micro_rig() -> Rig {
    let c = micro_config();
    let mut rig = Rig::nuscenes_like(c.image_w as u32, c.image_h as u32);
    rig.cameras.truncate(1);
    rig
}

/// The recipe of the `micro` model: synthetic weights, 2 x 2 calibration frames.
pub fn micro_recipe() -> Recipe {
    let mut r = Recipe::builtin(micro_config());
    r.rig = Some(micro_rig());
    r.calib_scenes = 2;
    r.calib_frames = 2;
    r.options = BuildOptions {
        progress: false,
        ..BuildOptions::default()
    };
    r
}

/// One seed: a file name and its bytes.
pub type Seed = (String, Vec<u8>);

fn with_tag(tag: u8, text: &str) -> Vec<u8> {
    let mut v = vec![tag];
    v.extend_from_slice(text.as_bytes());
    v
}

fn random(seed: u64, first: &[u8], len: usize) -> Vec<u8> {
    let mut rng = SplitMix64::new(seed);
    let mut v: Vec<u8> = (0..len).map(|_| rng.next_u64() as u8).collect();
    v[..first.len()].copy_from_slice(first);
    v
}

/// The seeds of every target, by target name.
pub fn all() -> quadbev_host::Result<Vec<(&'static str, Vec<Seed>)>> {
    let recipe = micro_recipe();
    let net = recipe.float_net()?;
    let micro = recipe.build(&net)?.blob;
    // The camera-streamed form (accumulating BEV pool in place, requantize op).
    let mut streamed = recipe.clone();
    streamed.options.schedule = quadbev_host::quantize::stream::Schedule::Streamed;
    let micro_streamed = streamed.build(&net)?.blob;
    // The lean form: streamed, the occupancy classifier fused (ConvArgmax, occ.classes), the
    // camera images read in place (external inputs).
    let mut lean = streamed.clone();
    lean.options.occ_classes = true;
    lean.options.images_in_place = true;
    let micro_lean = lean.build(&net)?.blob;
    let stand_in = FirmwareCase::stand_in()?.blob;
    // The stand-in with its outputs reversed and an undecoded extra output.
    let mut order: Vec<&'static str> = HEAD_OUTPUTS.iter().rev().copied().collect();
    order.push("bev");
    let reordered = StandIn::with_outputs(&order)?.case()?.blob;
    let cfg = micro_config();
    let cfg_toml =
        toml::to_string(&cfg).map_err(|e| quadbev_host::Error::format("micro config", e))?;
    let cfg_json =
        serde_json::to_string(&cfg).map_err(|e| quadbev_host::Error::format("micro config", e))?;
    let tiny_json = serde_json::to_string(&NetConfig::tiny())
        .map_err(|e| quadbev_host::Error::format("tiny config", e))?;
    let rig_json = micro_rig().to_json();
    let six = Rig::nuscenes_like(192, 64).to_json();
    let decoders = (0..8u8)
        .map(|k| {
            (
                format!("case-{k}"),
                random(u64::from(k), &[k % 4, k / 4], 900),
            )
        })
        .collect();
    let plans = (0..6u64)
        .map(|k| {
            let n = [0, 1, 3, 8, 20, 48][k as usize];
            let bytes = crate::targets::memory_plan::encode_valid(100 + k, n);
            (format!("problem-{n}-tensors"), bytes)
        })
        .collect();
    Ok(vec![
        (
            "blob_run",
            vec![
                ("micro.qbev".into(), micro.clone()),
                ("micro-streamed.qbev".into(), micro_streamed.clone()),
                ("micro-lean.qbev".into(), micro_lean.clone()),
                ("stand-in.qbev".into(), stand_in),
                ("stand-in-reordered.qbev".into(), reordered),
            ],
        ),
        (
            "host_model",
            vec![
                ("micro.qbev".into(), micro),
                ("micro-streamed.qbev".into(), micro_streamed),
                ("micro-lean.qbev".into(), micro_lean),
            ],
        ),
        ("decoders", decoders),
        ("memory_plan", plans),
        (
            "config_rig",
            vec![
                ("micro-config.toml".into(), with_tag(0, &cfg_toml)),
                ("micro-config.json".into(), with_tag(1, &cfg_json)),
                ("tiny-config.json".into(), with_tag(1, &tiny_json)),
                ("micro-rig.json".into(), with_tag(2, &rig_json)),
                ("micro-rig-checked.json".into(), with_tag(3, &rig_json)),
                ("six-camera-rig.json".into(), with_tag(2, &six)),
            ],
        ),
        (
            "safetensors",
            vec![(
                "micro.safetensors".into(),
                net.weights.to_safetensors_bytes()?,
            )],
        ),
        (
            "onnx_import",
            vec![(
                "micro.onnx".into(),
                quadbev_host::onnx::export(&net.graph, &net.weights, &net.tables)?,
            )],
        ),
    ])
}
