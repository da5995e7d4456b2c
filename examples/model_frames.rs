//! Times the INT8 engine on a preset's whole frame, for the model comparison with onnxruntime
//! (`tools/ort_model_compare.sh`), and prints one JSON object: per-frame engine seconds of a
//! sequence (history carried), the frame's GMAC, the time to build the model.
//!
//! `cargo run --release --example model_frames -- [--preset tiny|paper] [--frames N]
//! [--heads all|round-robin] [--threads N] [--schedule batched|streamed] [--occ-classes]`
//!
//! `--threads N`: the engine's workers (`HostModel::set_threads`; default 1; the outputs are
//! the same bytes for any count). `--schedule`: how the extractor runs the cameras
//! (`quantize::stream`; default batched; the outputs are the same bytes). `--occ-classes`: the
//! occupancy classifier fused with its argmax (`quantize::occ_classes`; the same voxels).
//!
//! The model is the preset's uncalibrated INT8 model (`int8::build::uncalibrated_model`: the
//! same graph, plan and kernels as a calibrated one, as `benches/e2e.rs` uses for `paper`,
//! whose float network is too slow to calibrate in a benchmark), the frames the synthetic
//! scene of seed 1. `--heads round-robin` runs detection every frame and map, lane and
//! occupancy in turn (`decode::frame::round_robin_schedule`).

use quadbev_core::decode::frame::round_robin_schedule;
use quadbev_core::exec::{ExecPath, HeadMask};
use quadbev_host::frames::scene_frames;
use quadbev_host::graph::NetConfig;
use quadbev_host::int8::build::{uncalibrated_model, BuildOptions, Recipe};
use quadbev_host::int8::sim::HostModel;
use quadbev_host::quantize::stream::Schedule;
use std::time::Instant;

fn main() {
    if let Err(e) = run() {
        eprintln!("model_frames: {e}");
        std::process::exit(1);
    }
}

fn run() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut preset = "tiny".to_string();
    let mut frames = 4usize;
    let mut heads = "all".to_string();
    let mut threads = 1usize;
    let mut sched = Schedule::Batched;
    let mut occ_classes = false;
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let mut value = |name: &str| it.next().cloned().ok_or(format!("{name} needs a value"));
        match a.as_str() {
            "--preset" => preset = value("--preset")?,
            "--frames" => {
                frames = value("--frames")?
                    .parse()
                    .map_err(|e| format!("--frames: {e}"))?
            }
            "--heads" => heads = value("--heads")?,
            "--threads" => {
                threads = value("--threads")?
                    .parse()
                    .map_err(|e| format!("--threads: {e}"))?
            }
            "--schedule" => {
                sched = Schedule::parse(&value("--schedule")?).map_err(|e| e.to_string())?
            }
            "--occ-classes" => occ_classes = true,
            other => return Err(format!("unknown argument `{other}`")),
        }
    }
    if !(1..=64).contains(&frames) {
        return Err(format!("--frames {frames}: between 1 and 64"));
    }
    let schedule: fn(usize) -> HeadMask = match heads.as_str() {
        "all" => |_| HeadMask::ALL,
        "round-robin" => |k| round_robin_schedule(k as u64),
        other => return Err(format!("--heads {other}: all or round-robin")),
    };
    let cfg = NetConfig::preset(&preset).map_err(|e| e.to_string())?;
    let t = Instant::now();
    let net = Recipe::builtin(cfg)
        .float_net()
        .map_err(|e| e.to_string())?;
    let opts = BuildOptions {
        schedule: sched,
        occ_classes,
        ..BuildOptions::default()
    };
    let built = uncalibrated_model(&net, &opts).map_err(|e| e.to_string())?;
    let mut model = HostModel::from_bytes(&built.blob).map_err(|e| e.to_string())?;
    model.set_threads(threads).map_err(|e| e.to_string())?;
    let build_seconds = t.elapsed().as_secs_f64();
    let seq = scene_frames(1, frames, &net.rig).map_err(|e| e.to_string())?;
    let gmac = net.graph.macs_total(net.tables.kept_points() as u64) as f64 / 1e9;
    let mut seconds = Vec::with_capacity(frames);
    model
        .run(&seq, &schedule, ExecPath::Dispatch, None, &mut |r| {
            seconds.push(r.seconds);
            Ok(())
        })
        .map_err(|e| e.to_string())?;
    let list: Vec<String> = seconds.iter().map(|s| format!("{s:.6}")).collect();
    println!(
        "{{\"preset\": \"{preset}\", \"schedule\": \"{}\", \"occ_classes\": {occ_classes}, \"heads\": \"{heads}\", \"threads\": {threads}, \
         \"gmac\": {gmac:.4}, \"arena_bytes\": {}, \"build_seconds\": {build_seconds:.3}, \"seconds\": [{}]}}",
        sched.name(),
        built.plan.arena_bytes,
        list.join(", ")
    );
    Ok(())
}
