//! The `quadbev` command line: parse, call into `quadbev_host`, print.

/// `print!` to stdout that ends the program quietly when stdout is closed (`quadbev ... | head`)
/// instead of panicking; other write errors are reported on stderr with a non-zero exit.
macro_rules! out {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        if let Err(e) = write!(std::io::stdout(), $($t)*) {
            crate::stdout_failed(e);
        }
    }};
}

/// `println!` to stdout, as [`out!`].
macro_rules! outln {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        if let Err(e) = writeln!(std::io::stdout(), $($t)*) {
            crate::stdout_failed(e);
        }
    }};
}

mod int8_cmds;

/// Ends the program after a failed write to stdout: silently for a closed pipe (the reader
/// has what it wanted), with a message otherwise.
fn stdout_failed(e: std::io::Error) -> ! {
    if e.kind() == std::io::ErrorKind::BrokenPipe {
        std::process::exit(0);
    }
    eprintln!("quadbev: error: writing to stdout: {e}");
    std::process::exit(1);
}

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use clap::{Args, Parser, Subcommand};
use quadbev_host::bev::{EgoPose, PoolTables};
use quadbev_host::float::exec::{pool_tables, test_images};
use quadbev_host::float::{Executor, Sequence};
use quadbev_host::graph::{build, Graph, NetConfig};
use quadbev_host::limits::{check_sequence_frames, Footprint, MemoryBudget};
use quadbev_host::outputs::{decode, DecodeSpec, HeadViews};
use quadbev_host::rig::Rig;
use quadbev_host::scene::input::{load_camera_images, to_input_tensor};
use quadbev_host::scene::write::write_frame;
use quadbev_host::scene::{Scene, SceneConfig};
use quadbev_host::trained::WeightSource;
use quadbev_host::weights::Weights;
use quadbev_host::Result;

#[derive(Parser)]
#[command(
    name = "quadbev",
    about = "QuadBEV host tools: float reference network, INT8 quantization, host simulation of the ECU run, validation"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
    /// Memory budget: the estimated peak of the work is checked against it before anything
    /// large is allocated. Bytes with an optional K, M, G or T suffix (powers of 1024), or a
    /// percentage of the RAM; default 50%.
    #[arg(long, global = true, value_name = "BYTES")]
    max_memory: Option<String>,
}

/// The memory budget of this run (`--max-memory`), set once in [`main`].
static BUDGET: std::sync::OnceLock<MemoryBudget> = std::sync::OnceLock::new();

/// The memory budget of this run.
fn budget() -> MemoryBudget {
    *BUDGET.get_or_init(MemoryBudget::host_default)
}

/// Errors unless the work described by `need` fits the memory budget.
fn check_memory(what: &str, need: Footprint) -> Result<()> {
    budget().check(what, &need)
}

/// The footprint of the float network of `g` with its weights from `w` (the weights file's
/// size counted when one is given).
fn float_footprint(g: &Graph, keep_all: bool, weights: Option<&std::path::Path>) -> Footprint {
    let file = weights.map_or(0, |p| std::fs::metadata(p).map_or(0, |m| m.len()));
    Footprint::float_network(g, keep_all, weights.is_some()).add("weights file", Some(file))
}

#[derive(Args, Clone)]
struct Net {
    /// Preset: paper, small or tiny (default tiny; with --model: checked against the model's).
    #[arg(long)]
    preset: Option<String>,
    /// Config file (TOML or JSON) overriding the preset.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Rig file (JSON); default: the nuScenes-like rig at the network's input size. With
    /// --onnx it rebuilds the model's BEV-pool tables for this rig.
    #[arg(long)]
    rig: Option<PathBuf>,
    /// ONNX model to import (e.g. a `torch.onnx.export` of the network): its graph and
    /// weights replace the built-in network and its BEV-pool tables are the file's; --preset
    /// or --config give its sizes, and its inputs and outputs must be theirs.
    #[arg(long)]
    onnx: Option<PathBuf>,
    /// Heads interface (`heads.toml`, TOML or JSON): the ONNX model's input and output names
    /// and the decoder settings the blob's Heads section carries (docs/onnx-import.md).
    #[arg(long, value_name = "HEADS_TOML")]
    heads: Option<PathBuf>,
}

/// The network a model blob is checked against (`run`): a blob holds its rig and heads.
#[derive(Args, Clone)]
struct ModelNet {
    /// Check that the model was built for this preset.
    #[arg(long)]
    preset: Option<String>,
    /// Check that the model was built for this config file (TOML or JSON).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Check that the model was imported from this ONNX file (by its name).
    #[arg(long)]
    onnx: Option<PathBuf>,
}

impl ModelNet {
    /// The same network as [`Net`] arguments, without rig or heads file.
    fn net(&self) -> Net {
        Net {
            preset: self.preset.clone(),
            config: self.config.clone(),
            rig: None,
            onnx: self.onnx.clone(),
            heads: None,
        }
    }
}

#[derive(Args, Clone)]
struct WeightArgs {
    /// The float weights: `trained` (the committed trained weights of the preset, built into
    /// the binary; the default where the preset has them: `tiny` and `small`), `synthetic`
    /// (from --seed; the default otherwise) or a safetensors file.
    #[arg(long)]
    weights: Option<String>,
    /// Seed of the synthetic weights (default 0; implies --weights synthetic).
    #[arg(long)]
    seed: Option<u64>,
}

impl WeightArgs {
    /// Whether --weights or --seed names the weights.
    fn given(&self) -> bool {
        self.weights.is_some() || self.seed.is_some()
    }

    /// The weights these arguments name for a network of `cfg`.
    fn source(&self, cfg: &NetConfig) -> Result<WeightSource> {
        WeightSource::from_args(self.weights.as_deref(), self.seed, cfg)
    }

    /// The weights file, if --weights names one.
    fn file(&self) -> Option<&std::path::Path> {
        self.weights.as_deref().and_then(WeightSource::file_arg)
    }
}

#[derive(Subcommand)]
enum Cmd {
    /// Per stage output shape, MACs and parameters; totals; BEV-pool table statistics.
    Info {
        #[command(flatten)]
        net: Net,
        /// Print only JSON.
        #[arg(long)]
        json: bool,
        /// Also list every weight (safetensors name and shape).
        #[arg(long)]
        weights: bool,
    },
    /// Write the float graph and its weights as ONNX (opset 18, standard ops).
    ExportOnnx {
        #[command(flatten)]
        net: Net,
        #[command(flatten)]
        w: WeightArgs,
        /// Output file.
        #[arg(long)]
        out: PathBuf,
    },
    /// Run the float reference and decode its heads: per frame the time per stage and the
    /// decoded summary (boxes by class, lanes, map cells by class, occupied voxels).
    FloatRun {
        #[command(flatten)]
        net: Net,
        #[command(flatten)]
        w: WeightArgs,
        /// Frames of the sequence.
        #[arg(long, default_value_t = 1)]
        frames: usize,
        /// Render the frames from the synthetic scene of this seed (default: test patterns).
        #[arg(long, conflicts_with = "images")]
        scene: Option<u64>,
        /// Camera images (PNG/JPEG at the rig's sensor size), one per rig camera in rig order;
        /// k times as many files run k frames (frame-major), all at the same ego pose.
        #[arg(long, num_args = 1.., conflicts_with = "frames")]
        images: Vec<PathBuf>,
        /// Print only JSON.
        #[arg(long)]
        json: bool,
    },
    /// Render frames of the synthetic scene and write their camera PNGs and ground truth
    /// (`frameNNN_CAM.png`, `frameNNN_gt.json`, `frameNNN_map.npy`, `frameNNN_occ.npy`).
    Scene {
        #[command(flatten)]
        net: Net,
        /// Scene seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Frames.
        #[arg(long, default_value_t = 1)]
        frames: usize,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
    },
    /// The training set: scenes of the train / val / test seed ranges with camera images, depth
    /// maps and every ground truth on the network's grids, as .npy arrays (layout in
    /// dataset.json).
    Dataset {
        #[command(flatten)]
        net: Net,
        /// Training scenes (seeds from 100000).
        #[arg(long, default_value_t = 64)]
        train: u64,
        /// Validation scenes (seeds from 20000).
        #[arg(long, default_value_t = 8)]
        val: u64,
        /// Held-out test scenes (seeds from 30000).
        #[arg(long, default_value_t = 8)]
        test: u64,
        /// Frames per scene.
        #[arg(long, default_value_t = 4)]
        frames: usize,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
    },
    /// Calibrate the float network, quantize it to INT8, plan the arena and write the model blob.
    Quantize {
        #[command(flatten)]
        recipe: int8_cmds::RecipeArgs,
        /// Output model blob.
        #[arg(long)]
        out: PathBuf,
        /// Also write the firmware constants (arena size and alignment) as Rust source, or,
        /// for a file ending in `.h`, as a C header for the C API (`quadbev-capi`).
        #[arg(long)]
        constants: Option<PathBuf>,
    },
    /// Import an ONNX model (e.g. from `torch.onnx.export`) and quantize it to a model blob:
    /// `quantize --onnx MODEL` (calibrated on the synthetic scenes, or on --calib-images).
    Import {
        /// The ONNX model.
        onnx_model: PathBuf,
        #[command(flatten)]
        recipe: int8_cmds::RecipeArgs,
        /// Output model blob.
        #[arg(long)]
        out: PathBuf,
        /// Also write the firmware constants, as for `quantize`.
        #[arg(long)]
        constants: Option<PathBuf>,
    },
    /// Write a firmware case for a model blob: the blob, frames of a synthetic scene and the
    /// generated sizes, for `cd firmware && QUADBEV_FW_CASE=DIR cargo build --release` (the
    /// firmware then runs it under QEMU and prints one report line per frame).
    FirmwareCase {
        /// Model blob.
        #[arg(long)]
        model: PathBuf,
        /// Frames of the synthetic scene.
        #[arg(long, default_value_t = 4)]
        frames: usize,
        /// Seed of the synthetic scene.
        #[arg(long, default_value_t = 3)]
        scene: u64,
        /// Output directory (written all or nothing).
        #[arg(long)]
        out: PathBuf,
    },
    /// Host simulation of the ECU run: the core engine over the blob and an arena of the
    /// planned size, per frame the time per stage and the decoded summary.
    Run {
        /// Model blob.
        #[arg(long)]
        model: PathBuf,
        /// Check that the model was built for this preset (or config file).
        #[command(flatten)]
        net: ModelNet,
        /// Camera images (one per rig camera per frame); default: the synthetic scene.
        #[arg(long, num_args = 1..)]
        images: Vec<PathBuf>,
        /// Frames of the synthetic scene.
        #[arg(long, default_value_t = 4)]
        frames: usize,
        /// Seed of the synthetic scene.
        #[arg(long, default_value_t = 1)]
        scene: u64,
        /// Heads per frame: all, round-robin (det every frame, map/lane/occ in turn), or a list.
        #[arg(long, default_value = "all")]
        heads: String,
        /// Arena bytes to give the engine (default: the model's).
        #[arg(long)]
        arena_bytes: Option<usize>,
        /// Run the plain reference kernels.
        #[arg(long)]
        reference: bool,
        /// Worker threads each heavy op is split over (default: every core,
        /// `available_parallelism`); the outputs are the same bytes for any count.
        #[arg(long)]
        threads: Option<usize>,
        /// Print only JSON.
        #[arg(long)]
        json: bool,
    },
    /// The memory plan of a model (or of a preset): arena, lower bound, naive sum, reuse.
    Plan {
        /// Model blob; default: the preset's model.
        #[arg(long)]
        model: Option<PathBuf>,
        #[command(flatten)]
        recipe: int8_cmds::RecipeArgs,
        /// Print only JSON.
        #[arg(long)]
        json: bool,
    },
    /// What a model blob holds: sections, every op with its named parameters, quantization and
    /// the kernel it takes on this CPU, every tensor with its arena placement and lifetime,
    /// the head outputs, and the arena and scratch sizes.
    Inspect {
        /// Model blob.
        #[arg(long)]
        model: PathBuf,
        /// Print only JSON.
        #[arg(long)]
        json: bool,
    },
    /// INT8 against float: per head SQNR / cosine / max error, task agreement (detection F1,
    /// map mIoU, lane F-score, occupancy mIoU), per tensor with --per-tensor.
    Validate {
        /// Model blob; default: build the preset's model (calibrated on its own scene).
        #[arg(long)]
        model: Option<PathBuf>,
        #[command(flatten)]
        recipe: int8_cmds::RecipeArgs,
        /// Held-out frames of the synthetic scene.
        #[arg(long, default_value_t = 4)]
        frames: usize,
        /// Seed of the held-out synthetic scene.
        #[arg(long, default_value_t = 1)]
        scene: u64,
        /// Camera images instead (one per rig camera per frame).
        #[arg(long, num_args = 1..)]
        images: Vec<PathBuf>,
        /// Every tensor too (needs a keep-all model; with --preset one is built).
        #[arg(long)]
        per_tensor: bool,
        /// Print only JSON.
        #[arg(long)]
        json: bool,
    },
    /// Float and INT8 against ground truth on held-out synthetic scenes: detection mAP and
    /// NDS (nuScenes), map mIoU, lane F-score, occupancy mIoU, per class, side by side.
    Eval {
        /// Model blob; default: build the preset's model.
        #[arg(long)]
        model: Option<PathBuf>,
        #[command(flatten)]
        recipe: int8_cmds::RecipeArgs,
        /// Scene seeds `A..B` (B exclusive); default the first 8 held-out test scenes.
        #[arg(long, default_value = "30000..30008")]
        scenes: String,
        /// Frames per scene (one sequence each).
        #[arg(long, default_value_t = 4)]
        frames: usize,
        /// Print only JSON.
        #[arg(long)]
        json: bool,
    },
    /// The main job: calibrate, quantize, plan, run float and INT8 on the tiny preset with
    /// synthetic weights and scenes; summary table, report.json and pictures in --out.
    Demo {
        /// Output directory.
        #[arg(long, default_value = "quadbev-demo")]
        out: PathBuf,
        /// Held-out frames.
        #[arg(long, default_value_t = 4)]
        frames: usize,
        #[command(flatten)]
        w: WeightArgs,
    },
    /// Write the synthetic weights as safetensors.
    SaveWeights {
        #[command(flatten)]
        net: Net,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output file.
        #[arg(long)]
        out: PathBuf,
    },
}

fn load_net(net: &Net) -> Result<(Graph, PoolTables)> {
    let Loaded {
        graph, rig, tables, ..
    } = load_graph_rig(net)?;
    let t = tables_for(tables, &graph, &rig)?;
    Ok((graph, t))
}

fn load_config(net: &Net) -> Result<NetConfig> {
    let mut cfg = match &net.config {
        Some(p) => NetConfig::from_file(p, Some(net.preset.as_deref().unwrap_or("tiny")))?,
        None => NetConfig::preset(net.preset.as_deref().unwrap_or("tiny"))?,
    };
    if let Some(p) = &net.heads {
        cfg = cfg.with_heads_file(p)?;
    }
    Ok(cfg)
}

/// A float network as the float commands load it.
struct Loaded {
    /// The graph: the config's built-in one, or the imported model's.
    graph: Graph,
    /// The `--rig` file or the default rig, checked against the config.
    rig: Rig,
    /// The imported model's weights (`--onnx`).
    weights: Option<Weights>,
    /// The imported model's tables, unless `--rig` asks for its rig's.
    tables: Option<PoolTables>,
}

/// The network's config, rig (checked against it) and graph; with `--onnx` the imported
/// model (the file's size bounded), otherwise nothing large exists yet.
fn load_graph_rig(net: &Net) -> Result<Loaded> {
    let cfg = load_config(net)?;
    let rig = load_rig(net, &cfg)?;
    let (graph, weights, tables) = match &net.onnx {
        Some(p) => {
            let imp = quadbev_host::onnx::import::import_file(p, &cfg)?;
            let tables = net.rig.is_none().then_some(imp.tables);
            (imp.graph, Some(imp.weights), tables)
        }
        None => (build(&cfg)?, None, None),
    };
    Ok(Loaded {
        graph,
        rig,
        weights,
        tables,
    })
}

/// The `--rig` file (or the default rig of `cfg`), checked against `cfg`.
fn load_rig(net: &Net, cfg: &NetConfig) -> Result<Rig> {
    let rig = match &net.rig {
        Some(p) => Rig::from_file(p)?,
        None => Rig::nuscenes_like(cfg.image_w as u32, cfg.image_h as u32),
    };
    rig.check_for(cfg).map_err(|e| match &net.rig {
        Some(p) => quadbev_host::Error::invalid(format!("{}: {e}", p.display())),
        None => e,
    })?;
    Ok(rig)
}

/// The BEV-pool tables: an imported model's own (unless `--rig` asks for its rig's), else
/// the rig's, after a check of their size against the budget.
fn tables_for(imported: Option<PoolTables>, graph: &Graph, rig: &Rig) -> Result<PoolTables> {
    if let Some(t) = imported {
        return Ok(t);
    }
    check_memory(
        "building the BEV-pool tables",
        Footprint::pool_tables(&graph.config),
    )?;
    pool_tables(&graph.config, rig)
}

/// The weights: an imported model's, or the ones --weights names (trained, synthetic or a
/// file; the default [`WeightSource::default_for`]).
fn load_weights(imported: Option<Weights>, graph: &Graph, w: &WeightArgs) -> Result<Weights> {
    match imported {
        Some(_) if w.given() => Err(both_weights()),
        Some(weights) => Ok(weights),
        None => w.source(&graph.config)?.load(graph),
    }
}

/// The error for `--onnx` with `--weights`.
fn both_weights() -> quadbev_host::Error {
    quadbev_host::Error::invalid(
        "--onnx and --weights both give the weights: the ONNX model holds its own",
    )
}

/// Refuses `--onnx` for a command that makes no network.
fn no_onnx(net: &Net, cmd: &str) -> Result<()> {
    match &net.onnx {
        Some(_) => Err(quadbev_host::Error::invalid(format!(
            "{cmd} does not take --onnx (it uses the config's sizes only)"
        ))),
        None => Ok(()),
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.cmd {
        Cmd::Info { net, json, weights } => {
            let (g, t) = load_net(&net)?;
            let st = t.stats();
            let points = st.kept_points as u64;
            let stages = g.stages(points);
            if json {
                let v = serde_json::json!({
                    "name": g.config.name,
                    "config": g.config,
                    "macs_total": g.macs_total(points),
                    "params_total": g.params_total(),
                    "stages": stages.iter().map(|s| serde_json::json!({
                        "name": s.name, "macs": s.macs, "params": s.params,
                        "output_shape": s.output_shape,
                        "outputs": s.outputs.iter().map(|(n, sh)| serde_json::json!({"name": n, "shape": sh})).collect::<Vec<_>>(),
                    })).collect::<Vec<_>>(),
                    "bev_pool": {
                        "frustum_points": st.frustum_points, "kept_points": st.kept_points,
                        "intervals": st.intervals, "cells": st.cells,
                        "max_interval_len": st.max_interval_len,
                        "table_bytes": st.compact_bytes, "table_bytes_u32": st.u32_bytes,
                    },
                    "weight_bytes_f32": 4 * g.params_total(),
                    "activation_peak_elements": g.peak_live_elements(),
                    "weights": if weights {
                        g.weights.iter().map(|w| serde_json::json!({"name": w.name, "shape": w.shape})).collect::<Vec<_>>()
                    } else {
                        Vec::new()
                    },
                });
                outln!("{}", serde_json::to_string_pretty(&v).unwrap_or_default());
            } else {
                outln!("network `{}`", g.config.name);
                outln!("{:<12} {:>10} {:>10}  output", "stage", "GMAC", "Mparams");
                for s in &stages {
                    outln!(
                        "{:<12} {:>10.3} {:>10.3}  {:?}",
                        s.name,
                        s.macs as f64 / 1e9,
                        s.params as f64 / 1e6,
                        s.output_shape
                    );
                    for (n, sh) in &s.outputs {
                        outln!("{:<12} {:>10} {:>10}    -> {n} {sh:?}", "", "", "");
                    }
                }
                outln!(
                    "{:<12} {:>10.3} {:>10.3}",
                    "total",
                    g.macs_total(points) as f64 / 1e9,
                    g.params_total() as f64 / 1e6
                );
                outln!(
                    "weights {:.2} MiB f32; peak live activations {:.2} M elements (f32 executor, no reuse within a node)",
                    4.0 * g.params_total() as f64 / 1048576.0,
                    g.peak_live_elements() as f64 / 1e6
                );
                if weights {
                    for w in &g.weights {
                        outln!("weight {} {:?}", w.name, w.shape);
                    }
                }
                outln!(
                    "bev pool: {} of {} frustum points kept, {} intervals over {} cells, tables {} bytes (u32: {})",
                    st.kept_points, st.frustum_points, st.intervals, st.cells, st.compact_bytes, st.u32_bytes
                );
            }
        }
        Cmd::ExportOnnx { net, w, out } => {
            let Loaded {
                graph,
                rig,
                weights: iw,
                tables: it,
            } = load_graph_rig(&net)?;
            let (g, rig) = (&graph, &rig);
            check_memory(
                "export-onnx",
                float_footprint(g, false, w.file())
                    .add("ONNX model", g.params_total().checked_mul(8)),
            )?;
            let t = tables_for(it, g, rig)?;
            let weights = load_weights(iw, g, &w)?;
            quadbev_host::onnx::export_to_file(&out, g, &weights, &t)?;
            outln!("wrote {}", out.display());
        }
        Cmd::FloatRun {
            net,
            w,
            frames,
            scene,
            images,
            json,
        } => {
            check_sequence_frames("--frames", frames)?;
            let Loaded {
                graph,
                rig,
                weights: iw,
                tables: it,
            } = load_graph_rig(&net)?;
            let (g, rig) = (&graph, &rig);
            let batches = if images.is_empty() {
                frames.max(1)
            } else {
                images.len() / rig.cameras.len()
            };
            let sensor =
                (!images.is_empty()).then_some((rig.transform.sensor_w, rig.transform.sensor_h));
            check_memory(
                "float-run",
                float_footprint(g, false, w.file()).with(Footprint::frames(
                    &g.config,
                    if images.is_empty() { 1 } else { batches as u64 },
                    sensor,
                )),
            )?;
            let t = tables_for(it, g, rig)?;
            // Real images are read and checked before the network is set up.
            let real = if images.is_empty() {
                None
            } else {
                let cams = rig.cameras.len();
                if images.len() % cams != 0 {
                    return Err(quadbev_host::Error::invalid(format!(
                        "{} image files given, the rig has {cams} cameras: give {cams} per frame",
                        images.len()
                    )));
                }
                let mut batches = Vec::new();
                for chunk in images.chunks(cams) {
                    batches.push(to_input_tensor(&load_camera_images(chunk, rig)?)?);
                }
                Some(batches)
            };
            let weights = load_weights(iw, g, &w)?;
            let ex = Executor::new(g, &weights, &t)?;
            let spec = DecodeSpec::from_config(&g.config)?;
            let mut seq = Sequence::new();
            let frames = match &real {
                Some(b) => b.len(),
                None => frames.max(1),
            };
            let mut report = Vec::new();
            let scene = scene.map(|seed| {
                let cfg = SceneConfig {
                    frames,
                    ..SceneConfig::default()
                };
                Scene::generate(seed, &cfg)
            });
            for f in 0..frames {
                let (images, pose) = match (&real, &scene) {
                    (Some(batches), _) => (
                        batches[f].clone(),
                        EgoPose {
                            x: 0.0,
                            y: 0.0,
                            yaw: 0.0,
                        },
                    ),
                    (None, Some(sc)) => {
                        let fr = sc.frame(f, rig)?;
                        (to_input_tensor(&fr.images)?, fr.pose)
                    }
                    (None, None) => (
                        test_images(&g.config, f),
                        EgoPose {
                            x: f as f32 * 2.0,
                            y: 0.0,
                            yaw: f as f32 * 0.02,
                        },
                    ),
                };
                let t0 = Instant::now();
                let out = seq.step(&ex, images, pose)?;
                let dt = t0.elapsed().as_secs_f64();
                let t1 = Instant::now();
                let decoded = decode(&HeadViews::from_f32_outputs(g, &out.values)?, &spec)?;
                let decode_s = t1.elapsed().as_secs_f64();
                if json {
                    let mut v = decoded.summary();
                    v["frame"] = f.into();
                    v["seconds"] = dt.into();
                    v["decode_seconds"] = decode_s.into();
                    v["stage_seconds"] = out
                        .stage_seconds
                        .iter()
                        .map(|(s, secs)| serde_json::json!({"stage": s, "seconds": secs}))
                        .collect();
                    report.push(v);
                } else {
                    outln!(
                        "frame {f}: {dt:.3} s ({:.2} GMAC/s)",
                        g.macs_total(t.kept_points() as u64) as f64 / dt / 1e9
                    );
                    for (s, secs) in &out.stage_seconds {
                        outln!("  {s:<12} {secs:>8.3} s");
                    }
                    outln!(
                        "  decoded ({:.1} ms): {}",
                        decode_s * 1e3,
                        decoded.summary_line()
                    );
                }
            }
            if json {
                let v = serde_json::json!({"name": g.config.name, "frames": report});
                outln!("{}", serde_json::to_string_pretty(&v).unwrap_or_default());
            }
        }
        Cmd::Scene {
            net,
            seed,
            frames,
            out,
        } => {
            check_sequence_frames("--frames", frames)?;
            no_onnx(&net, "scene")?;
            let Loaded { graph: g, rig, .. } = load_graph_rig(&net)?;
            check_memory("scene", Footprint::frames(&g.config, 1, None))?;
            let cfg = SceneConfig {
                frames: frames.max(1),
                ..SceneConfig::default()
            };
            let scene = Scene::generate(seed, &cfg);
            // Every frame's files into a staging directory, moved into --out when all are
            // written.
            let staged = quadbev_host::StagedDir::new(&out)?;
            let mut counts = Vec::with_capacity(cfg.frames);
            for f in 0..cfg.frames {
                counts.push(write_frame(staged.path(), f, &scene.frame(f, &rig)?, &rig)?.len());
            }
            staged.commit()?;
            for (f, n) in counts.iter().enumerate() {
                outln!("frame {f}: {n} files in {}", out.display());
            }
        }
        Cmd::Dataset {
            net,
            train,
            val,
            test,
            frames,
            out,
        } => {
            check_sequence_frames("--frames", frames)?;
            no_onnx(&net, "dataset")?;
            let splits = quadbev_host::scene::dataset::first_seeds(train, val, test)?;
            let cfg = load_config(&net)?;
            let rig = load_rig(&net, &cfg)?;
            let total = train + val + test;
            let staged = quadbev_host::StagedDir::new(&out)?;
            let meta = quadbev_host::scene::dataset::dataset_json(&cfg, &rig, frames, &splits)?;
            let text = serde_json::to_string_pretty(&meta)
                .map_err(|e| quadbev_host::Error::invalid(e.to_string()))?;
            quadbev_host::write_atomically(&staged.path().join("dataset.json"), text.as_bytes())?;
            let t0 = Instant::now();
            let (mut done, mut boxes) = (0u64, 0usize);
            for sp in &splits {
                for seed in sp.seeds.clone() {
                    let dir = staged.path().join(sp.name).join(seed.to_string());
                    boxes +=
                        quadbev_host::scene::dataset::write_scene(&dir, &cfg, &rig, seed, frames)?;
                    done += 1;
                    let s = t0.elapsed().as_secs_f64();
                    eprintln!(
                        "dataset: scene {done}/{total} ({} {seed}), {s:.1} s, about {:.0} s left",
                        sp.name,
                        s / done as f64 * (total - done) as f64
                    );
                }
            }
            staged.commit()?;
            outln!(
                "{total} scenes x {frames} frames ({boxes} boxes) in {}",
                out.display()
            );
        }
        Cmd::Quantize {
            recipe,
            out,
            constants,
        } => int8_cmds::quantize(&recipe, &out, constants.as_deref())?,
        Cmd::FirmwareCase {
            model,
            frames,
            scene,
            out,
        } => {
            check_sequence_frames("--frames", frames)?;
            let m = int8_cmds::read_model(&model)?;
            check_memory(
                "firmware-case",
                Footprint::frames(m.config(), frames as u64, None),
            )?;
            let name = out
                .file_name()
                .map_or_else(|| "case".to_string(), |n| n.to_string_lossy().into_owned());
            let case = quadbev_host::firmware_case::FirmwareCase::of_model(
                &name,
                m.bytes().to_vec(),
                m.config(),
                &m.rig,
                frames.max(1),
                scene,
            )?;
            let staged = quadbev_host::StagedDir::new(&out)?;
            case.write_dir(staged.path())?;
            staged.commit()?;
            outln!(
                "wrote the firmware case `{name}` ({} frames of scene {scene}) to {}",
                frames.max(1),
                out.display()
            );
        }
        Cmd::Import {
            onnx_model,
            mut recipe,
            out,
            constants,
        } => {
            if recipe.net.onnx.is_some() {
                return Err(quadbev_host::Error::invalid(
                    "import takes the ONNX model as its argument, not also --onnx",
                ));
            }
            recipe.net.onnx = Some(onnx_model);
            int8_cmds::quantize(&recipe, &out, constants.as_deref())?
        }
        Cmd::Run {
            model,
            net,
            images,
            frames,
            scene,
            heads,
            arena_bytes,
            reference,
            threads,
            json,
        } => int8_cmds::run(&int8_cmds::RunArgs {
            model: &model,
            net: &net.net(),
            images: &images,
            frames,
            scene,
            heads: &heads,
            arena_bytes,
            reference,
            threads,
            json,
        })?,
        Cmd::Plan {
            model,
            recipe,
            json,
        } => {
            let r = int8_cmds::plans_of(model.as_deref(), &recipe)?;
            match (json, r.as_slice()) {
                (true, [one]) => {
                    outln!("{}", serde_json::to_string_pretty(one).unwrap_or_default())
                }
                (true, many) => {
                    // The first (batched) report at the top level, as with one schedule, and
                    // each other one under its schedule's name.
                    let mut v = serde_json::json!(many[0]);
                    for p in &many[1..] {
                        v[p.schedule.as_str()] = serde_json::json!(p);
                    }
                    outln!("{}", serde_json::to_string_pretty(&v).unwrap_or_default())
                }
                (false, [one]) => out!("{}", one.table()),
                (false, many) => out!(
                    "{}",
                    quadbev_host::int8::plan_report::PlanReport::side_by_side(many)
                ),
            }
        }
        Cmd::Inspect { model, json } => {
            let bytes = quadbev_host::limits::read_bounded(&model, budget().bytes())?;
            let i = quadbev_host::inspect::Inspection::of_bytes(&bytes)
                .map_err(|e| quadbev_host::Error::invalid(format!("{}: {e}", model.display())))?;
            if json {
                outln!(
                    "{}",
                    serde_json::to_string_pretty(&i.to_json()).unwrap_or_default()
                );
            } else {
                out!("{}", i.table());
            }
        }
        Cmd::Validate {
            model,
            mut recipe,
            frames,
            scene,
            images,
            per_tensor,
            json,
        } => {
            if per_tensor && model.is_none() {
                recipe.keep_all = true;
            }
            int8_cmds::validate(&int8_cmds::ValidateArgs {
                model: model.as_deref(),
                recipe: &recipe,
                frames,
                scene,
                images: &images,
                per_tensor,
                json,
            })?
        }
        Cmd::Eval {
            model,
            recipe,
            scenes,
            frames,
            json,
        } => int8_cmds::eval(&int8_cmds::EvalArgs {
            model: model.as_deref(),
            recipe: &recipe,
            scenes: quadbev_host::scene::splits::parse_seed_range(&scenes)?,
            frames,
            json,
        })?,
        Cmd::Demo { out, frames, w } => {
            check_sequence_frames("--frames", frames)?;
            let g = build(&NetConfig::tiny())?;
            check_memory(
                "demo",
                float_footprint(&g, true, w.file())
                    .with(Footprint::frames(
                        &g.config,
                        (quadbev_host::int8::build::CALIB_SCENES * 4 + frames) as u64,
                        None,
                    ))
                    .with(Footprint::int8_model(&g))
                    .with(Footprint::int8_arena(&g)),
            )?;
            let r = quadbev_host::demo::run_demo(&out, frames, w.source(&g.config)?, true)?;
            out!("{}", r.table);
            outln!(
                "\nwrote {} files to {} (report.json, model.qbev, cameras_NN.png, bev_NN.png)",
                r.files.len(),
                out.display()
            );
        }
        Cmd::SaveWeights { net, seed, out } => {
            no_onnx(&net, "save-weights")?;
            let g = load_graph_rig(&net)?.graph;
            check_memory(
                "save-weights",
                Footprint::new().add(
                    "weights, their bytes and the safetensors file",
                    g.params_total().checked_mul(12),
                ),
            )?;
            Weights::synthetic(&g, seed).save_safetensors(&out)?;
            outln!("wrote {}", out.display());
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let budget = match cli.max_memory.as_deref().map(MemoryBudget::parse) {
        None => MemoryBudget::host_default(),
        Some(Ok(b)) => b,
        Some(Err(e)) => {
            eprintln!("quadbev: error: {e}");
            return ExitCode::FAILURE;
        }
    };
    let _ = BUDGET.set(budget);
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("quadbev: error: {e}");
            ExitCode::FAILURE
        }
    }
}
