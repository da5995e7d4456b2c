//! The INT8 commands: `quantize`, `run`, `plan` (and the helpers `validate` and `demo` use).

use std::path::{Path, PathBuf};

use clap::Args;
use quadbev_core::exec::{ExecPath, HeadMask};
use quadbev_host::bev::EgoPose;
use quadbev_host::blob::constants_c::{firmware_constants_c, WarpConstants};
use quadbev_host::blob::firmware_constants;
use quadbev_host::frames::{scene_frames, FrameData};
use quadbev_host::graph::NetConfig;
use quadbev_host::int8::build::{uncalibrated_model, BuildOptions, BuiltModel, FloatNet, Recipe};
use quadbev_host::int8::latency::LatencySummary;
use quadbev_host::int8::plan_report::{plan_report, PlanReport};
use quadbev_host::int8::sim::warp_grid;
use quadbev_host::int8::sim::HostModel;
use quadbev_host::limits::{check_sequence_frames, Footprint};
use quadbev_host::outputs::{decode, DecodeSpec};
use quadbev_host::quantize::calib::CalibMethod;
use quadbev_host::rig::Rig;
use quadbev_host::scene::input::load_camera_images;
use quadbev_host::trained::WeightSource;
use quadbev_host::{write_atomically, write_files_atomically, Error, Result};

use crate::{Net, WeightArgs};
use quadbev_host::quantize::stream::Schedule;

/// How a model is built from the float network.
#[derive(Args, Clone)]
pub struct RecipeArgs {
    #[command(flatten)]
    pub net: Net,
    #[command(flatten)]
    pub w: WeightArgs,
    /// Calibration frames per synthetic scene.
    #[arg(long, default_value_t = 4)]
    pub calib_frames: usize,
    /// Synthetic calibration scenes (seeds --calib-seed onwards).
    #[arg(long, default_value_t = quadbev_host::int8::build::CALIB_SCENES)]
    pub calib_scenes: usize,
    /// Seed of the first synthetic calibration scene.
    #[arg(long, default_value_t = quadbev_host::int8::build::CALIB_SEED)]
    pub calib_seed: u64,
    /// Calibrate on these camera images instead (PNG/JPEG, one per rig camera per frame).
    #[arg(long, num_args = 1..)]
    pub calib_images: Vec<PathBuf>,
    /// Range method: minmax, percentile (99.99), percentile:P, mse.
    #[arg(long, default_value = "percentile")]
    pub method: String,
    /// Keep every tensor in its own bytes (debug plan for per-tensor validation).
    #[arg(long)]
    pub keep_all: bool,
    /// How the extractor runs the cameras: batched (all six as one batch) or streamed (one
    /// camera at a time into an i32 BEV accumulator: the same outputs in a smaller arena).
    /// Default batched; `plan` without it shows both side by side.
    #[arg(long)]
    pub schedule: Option<String>,
    /// Fuse the occupancy classifier with its argmax: the occupancy output becomes u8 class
    /// indices (the same voxels), its logits are never held (smaller arena; validation then
    /// compares occupancy by voxels only).
    #[arg(long)]
    pub occ_classes: bool,
    /// Read the camera images in place from the caller's buffers (as the camera DMA leaves
    /// them, passed as pixel - 128 codes) instead of copying them into the arena: a smaller
    /// arena with the streamed schedule, the same outputs.
    #[arg(long)]
    pub images_in_place: bool,
}

impl RecipeArgs {
    /// The schedule asked for with `--schedule`, if any.
    pub fn schedule(&self) -> Result<Option<Schedule>> {
        self.schedule.as_deref().map(Schedule::parse).transpose()
    }

    /// The recipe.
    pub fn recipe(&self) -> Result<Recipe> {
        let cfg = crate::load_config(&self.net)?;
        let mut r = Recipe::builtin(cfg);
        r.weights = self.w.source(&r.config)?;
        r.onnx_file = self.net.onnx.clone();
        if r.onnx_file.is_some() && self.w.given() {
            return Err(crate::both_weights());
        }
        if self.net.rig.is_some() {
            r.rig = Some(crate::load_rig(&self.net, &r.config)?);
        }
        check_sequence_frames("--calib-frames", self.calib_frames)?;
        check_sequence_frames("--calib-scenes", self.calib_scenes)?;
        let total = self.calib_frames.max(1) * self.calib_scenes.max(1);
        check_sequence_frames("--calib-scenes x --calib-frames", total)?;
        if self
            .calib_seed
            .checked_add(self.calib_scenes as u64)
            .is_none()
        {
            return Err(Error::invalid(format!(
                "--calib-seed {} + --calib-scenes {} overflows a 64-bit seed",
                self.calib_seed, self.calib_scenes
            )));
        }
        r.calib_seed = self.calib_seed;
        r.calib_frames = self.calib_frames.max(1);
        r.calib_scenes = self.calib_scenes.max(1);
        r.options = BuildOptions {
            method: self.method.parse::<CalibMethod>()?,
            keep_all: self.keep_all,
            progress: true,
            schedule: self.schedule()?.unwrap_or_default(),
            occ_classes: self.occ_classes,
            images_in_place: self.images_in_place,
            ..BuildOptions::default()
        };
        Ok(r)
    }

    /// The calibration frames of the recipe (image files or synthetic scenes).
    fn calib_frame_count(&self, r: &Recipe) -> usize {
        if self.calib_images.is_empty() {
            r.calib_frames * r.calib_scenes
        } else {
            self.calib_images.len() / r.config.cameras.max(1)
        }
    }

    /// Checks the memory budget for building the model of `r` and then running `frames`
    /// frames through it and its float network (`keep_all`: every float tensor kept).
    pub fn check_memory(&self, r: &Recipe, what: &str, extra_frames: usize) -> Result<()> {
        let g = quadbev_host::graph::build(&r.config)?;
        let sensor = (!self.calib_images.is_empty()).then(|| {
            let t = r.rig.as_ref().map_or_else(
                || Rig::nuscenes_like(r.config.image_w as u32, r.config.image_h as u32).transform,
                |rig| rig.transform,
            );
            (t.sensor_w, t.sensor_h)
        });
        let frames = (self.calib_frame_count(r) + extra_frames) as u64;
        let file = self.w.file().or(self.net.onnx.as_deref());
        let mut need = crate::float_footprint(&g, true, file)
            .with(Footprint::frames(&g.config, frames, sensor))
            .with(Footprint::int8_model(&g));
        if extra_frames > 0 {
            need = need.with(Footprint::int8_arena(&g));
        }
        crate::check_memory(what, need)
    }

    /// Builds the float network and the model (calibrating on the images if given).
    pub fn build(&self) -> Result<(Recipe, FloatNet, BuiltModel)> {
        self.build_then_run(0)
    }

    /// [`RecipeArgs::build`], the budget checked for `extra_frames` more frames held after it.
    pub fn build_then_run(&self, extra_frames: usize) -> Result<(Recipe, FloatNet, BuiltModel)> {
        let r = self.recipe()?;
        self.check_memory(&r, "building the model", extra_frames)?;
        let net = r.float_net()?;
        let m = if self.calib_images.is_empty() {
            r.build(&net)?
        } else {
            let frames = image_frames(&self.calib_images, &net.rig)?;
            r.build_with_frames(
                &net,
                &frames,
                &format!("{} camera image files", self.calib_images.len()),
            )?
        };
        Ok((r, net, m))
    }
}

/// Frames from camera image files: one per rig camera per frame, frame-major, ego pose 0.
pub fn image_frames(paths: &[PathBuf], rig: &Rig) -> Result<Vec<FrameData>> {
    let cams = rig.cameras.len();
    if paths.is_empty() || !paths.len().is_multiple_of(cams) {
        return Err(Error::invalid(format!(
            "{} image files given, the rig has {cams} cameras: give {cams} per frame",
            paths.len()
        )));
    }
    paths
        .chunks(cams)
        .map(|chunk| FrameData::from_images(&load_camera_images(chunk, rig)?, EgoPose::default()))
        .collect()
}

/// `quadbev quantize`.
pub fn quantize(args: &RecipeArgs, out: &Path, constants: Option<&Path>) -> Result<()> {
    let (r, _, m) = args.build()?;
    // Check what was built exactly as `run` will load it, before writing anything.
    let loaded = HostModel::from_bytes(&m.blob)?;
    let consts = match constants {
        Some(path) => {
            let blob = quadbev_core::model::Blob::parse(loaded.bytes()).map_err(Error::blob)?;
            // A `.h` file gets the C header (for the C API), any other the Rust source.
            if path.extension().is_some_and(|e| e == "h") {
                let warp = WarpConstants {
                    grid: warp_grid(&r.config.bev.bev_grid()),
                    slots: r.config.frames.saturating_sub(1),
                };
                Some(firmware_constants_c(&blob, Some(&warp))?)
            } else {
                Some(firmware_constants(&blob)?)
            }
        }
        None => None,
    };
    // The blob and the constants together or neither.
    match (constants, &consts) {
        (Some(p), Some(c)) => {
            write_files_atomically(&[(out, &m.blob[..]), (p, c.as_bytes())])?;
            outln!("wrote {}", p.display());
        }
        _ => write_atomically(out, &m.blob)?,
    }
    outln!(
        "wrote {}: {} bytes, network `{}`, weights {}, calibration {} over {} frames ({:.2} s), quantized in {:.2} s",
        out.display(),
        m.blob.len(),
        r.config.name,
        m.meta.weights,
        m.meta.calibration.method,
        m.meta.calibration.frames,
        m.calibration_seconds,
        m.quantize_seconds
    );
    outln!(
        "arena {} bytes (lower bound {}, naive {}), persistent {} bytes, conv scratch {} i16",
        m.plan.arena_bytes,
        m.plan.lower_bound,
        m.naive_bytes(),
        m.persistent_bytes(),
        loaded.scratch_i16()
    );
    Ok(())
}

/// The head schedule of `run`: `all`, `round-robin` (det every frame, map, lane and occ in
/// turn), or a comma list of heads.
pub fn parse_heads(s: &str) -> Result<Box<dyn Fn(usize) -> HeadMask>> {
    match s {
        "all" => Ok(Box::new(|_| HeadMask::ALL)),
        "round-robin" => Ok(Box::new(|k| {
            let rest = HeadMask::MAP.union(HeadMask::LANE).union(HeadMask::OCC);
            HeadMask::DET.union(HeadMask::round_robin(rest, k as u64))
        })),
        list => {
            let mut m = HeadMask::NONE;
            for h in list.split(',') {
                m = m.union(match h.trim() {
                    "det" => HeadMask::DET,
                    "map" => HeadMask::MAP,
                    "lane" => HeadMask::LANE,
                    "occ" => HeadMask::OCC,
                    "none" => HeadMask::NONE,
                    other => {
                        return Err(Error::invalid(format!(
                            "unknown head `{other}` in --heads (all, round-robin, or a list of det, map, lane, occ, none)"
                        )))
                    }
                });
            }
            Ok(Box::new(move |_| m))
        }
    }
}

/// Names of the heads in a mask, e.g. `det+map`.
pub fn mask_name(m: HeadMask) -> String {
    let names: Vec<&str> = [
        (HeadMask::DET, "det"),
        (HeadMask::MAP, "map"),
        (HeadMask::LANE, "lane"),
        (HeadMask::OCC, "occ"),
    ]
    .iter()
    .filter(|(h, _)| m.bits() & h.bits() != 0)
    .map(|(_, n)| *n)
    .collect();
    if names.is_empty() {
        "none".into()
    } else {
        names.join("+")
    }
}

/// Frames for a model: image files, or the synthetic scene of `seed`.
pub fn frames_for(
    cfg: &NetConfig,
    rig: &Rig,
    images: &[PathBuf],
    frames: usize,
    seed: u64,
) -> Result<Vec<FrameData>> {
    let f = if images.is_empty() {
        scene_frames(seed, frames.max(1), rig)?
    } else {
        image_frames(images, rig)?
    };
    for x in &f {
        x.check(cfg)?;
    }
    Ok(f)
}

/// Errors when the user named a network (`--preset` / `--config`, `--heads`, `--onnx`) the model
/// was not built for; without heads named the blob's own heads interface is not compared.
pub fn check_named_network(net: &Net, model: &HostModel, path: &Path) -> Result<()> {
    if let Some(onnx) = &net.onnx {
        let name = onnx.file_name().map(|n| n.to_string_lossy().into_owned());
        if model.meta.onnx != name {
            return Err(Error::invalid(format!(
                "{} was built from {}, not from {}",
                path.display(),
                model
                    .meta
                    .onnx
                    .as_deref()
                    .map_or("the built-in network".to_string(), |n| format!(
                        "the ONNX model `{n}`"
                    )),
                onnx.display()
            )));
        }
    }
    if net.preset.is_none() && net.config.is_none() && net.heads.is_none() {
        return Ok(());
    }
    let mut cfg = crate::load_config(net)?;
    if net.heads.is_none() && cfg.heads.is_default() {
        // No heads named: the sizes are checked, the blob's own heads interface stands.
        cfg.heads = model.config().heads.clone();
    }
    model
        .meta
        .check_config(&cfg)
        .map_err(|e| Error::invalid(format!("{}: {e}", path.display())))
}

/// Options of `quadbev run`.
pub struct RunArgs<'a> {
    pub model: &'a Path,
    pub net: &'a Net,
    pub images: &'a [PathBuf],
    pub frames: usize,
    pub scene: u64,
    pub heads: &'a str,
    pub arena_bytes: Option<usize>,
    pub reference: bool,
    pub threads: Option<usize>,
    pub json: bool,
}

/// Reads and checks a model blob file (its size checked against the memory budget first).
pub fn read_model(path: &Path) -> Result<HostModel> {
    let bytes = quadbev_host::limits::read_bounded(path, crate::budget().bytes())?;
    HostModel::from_bytes(&bytes).map_err(|e| Error::invalid(format!("{}: {e}", path.display())))
}

/// Checks the memory budget for running `model` over `frames` frames (`images`: from image
/// files) with an arena of `arena` bytes (default the model's), plus `more`.
fn check_run_memory(
    model: &HostModel,
    images: &[PathBuf],
    frames: usize,
    arena: Option<usize>,
    more: Footprint,
) -> Result<()> {
    let cfg = model.config();
    let t = &model.rig.transform;
    let (n, sensor) = if images.is_empty() {
        (frames.max(1), None)
    } else {
        (
            images.len() / cfg.cameras.max(1),
            Some((t.sensor_w, t.sensor_h)),
        )
    };
    let slots = cfg.frames.saturating_sub(1) as u64;
    let grids = (cfg.bev.nx() as u64)
        .checked_mul(cfg.bev.ny() as u64)
        .and_then(|c| c.checked_mul(8 * slots));
    crate::check_memory(
        "the run",
        Footprint::engine_run(
            model.bytes().len() as u64,
            arena.unwrap_or(model.arena_bytes()) as u64,
            64,
            model.run_scratch_i16()? as u64,
        )
        .add("warp grids", grids)
        .with(Footprint::frames(cfg, n as u64, sensor))
        .with(more),
    )
}

/// `quadbev run`: the host simulation.
pub fn run(a: &RunArgs<'_>) -> Result<()> {
    check_sequence_frames("--frames", a.frames)?;
    let mut model = read_model(a.model)?;
    check_named_network(a.net, &model, a.model)?;
    let threads = match a.threads {
        Some(0) => return Err(Error::invalid("--threads: at least 1")),
        Some(n) => n,
        None => std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    model.set_threads(threads)?;
    let schedule = parse_heads(a.heads)?;
    check_run_memory(&model, a.images, a.frames, a.arena_bytes, Footprint::new())?;
    let cfg = model.config().clone();
    let frames = frames_for(&cfg, &model.rig, a.images, a.frames, a.scene)?;
    let spec = DecodeSpec::from_config(&cfg)?;
    let path = if a.reference {
        ExecPath::Reference
    } else {
        ExecPath::Dispatch
    };
    let mut report = Vec::new();
    if !a.json {
        outln!(
            "model {} (`{}`): arena {} bytes, {} frames",
            a.model.display(),
            cfg.name,
            a.arena_bytes.unwrap_or(model.arena_bytes()),
            frames.len()
        );
        outln!(
            "threads {threads}: conv scratch {} i16 ({} per worker)",
            model.run_scratch_i16()?,
            model.scratch_i16()
        );
    }
    // The latest result of each head, and the frame it came from.
    let mut latest: Option<quadbev_host::outputs::Decoded> = None;
    let mut from = [None::<usize>; 4];
    // Per frame: the engine's frame plus its decode (images in, decoded result out).
    let mut latencies = Vec::with_capacity(frames.len());
    model.run(&frames, &*schedule, path, a.arena_bytes, &mut |r| {
        let t = std::time::Instant::now();
        let new = decode(&r.head_views()?, &spec)?;
        let decode_s = t.elapsed().as_secs_f64();
        latencies.push(r.seconds + decode_s);
        let ran = [HeadMask::DET, HeadMask::MAP, HeadMask::LANE, HeadMask::OCC]
            .map(|h| r.mask.bits() & h.bits() != 0);
        let d = latest.get_or_insert_with(|| new.blank(spec.occ.free_class));
        d.update(&new, ran);
        for (f, &ran) in from.iter_mut().zip(&ran) {
            if ran {
                *f = Some(r.index);
            }
        }
        let d = &*d;
        if a.json {
            let mut v = d.summary();
            v["frame"] = r.index.into();
            v["heads"] = mask_name(r.mask).into();
            v["seconds"] = r.seconds.into();
            v["decode_seconds"] = decode_s.into();
            v["ops_run"] = r.stats.ops_run.into();
            v["threads"] = threads.into();
            v["scratch_i16"] = model.run_scratch_i16()?.into();
            v["result_frames"] = serde_json::json!({
                "det": from[0], "map": from[1], "lane": from[2], "occ": from[3],
            });
            v["stage_seconds"] = r
                .stage_seconds
                .iter()
                .map(|(s, secs)| serde_json::json!({"stage": s, "seconds": secs}))
                .collect();
            report.push(v);
        } else {
            outln!(
                "frame {}: heads {}, {:.2} ms ({} ops run, {} skipped)",
                r.index,
                mask_name(r.mask),
                r.seconds * 1e3,
                r.stats.ops_run,
                r.stats.ops_skipped
            );
            for (s, secs) in &r.stage_seconds {
                outln!("  {s:<12} {:>8.3} ms", secs * 1e3);
            }
            let src: Vec<String> = ["det", "map", "lane", "occ"]
                .iter()
                .zip(&from)
                .map(|(h, f)| match f {
                    Some(k) => format!("{h} frame {k}"),
                    None => format!("{h} not run yet"),
                })
                .collect();
            outln!(
                "  decoded ({:.2} ms; latest result of each head: {}): {}",
                decode_s * 1e3,
                src.join(", "),
                d.summary_line()
            );
        }
        Ok(())
    })?;
    let summary = LatencySummary::of(&latencies);
    if a.json {
        let v = serde_json::json!({
            "network": cfg.name, "arena_bytes": model.arena_bytes(), "heads": a.heads,
            "threads": threads, "latency_seconds": summary, "frames": report,
        });
        outln!("{}", serde_json::to_string_pretty(&v).unwrap_or_default());
    } else if let Some(s) = summary {
        outln!("heads {}, {threads} threads: {}", a.heads, s.line());
    }
    Ok(())
}

/// The plan reports of `quadbev plan`: a model file's (its own schedule), or a preset's
/// uncalibrated model (same plan as a calibrated one) at `--schedule`, or at both schedules
/// (batched first) when none is given.
pub fn plans_of(model: Option<&Path>, recipe: &RecipeArgs) -> Result<Vec<PlanReport>> {
    if model.is_some() || recipe.schedule.is_some() {
        return Ok(vec![plan_of(model, recipe)?]);
    }
    let mut out = Vec::new();
    for s in [Schedule::Batched, Schedule::Streamed] {
        let mut r = recipe.clone();
        r.schedule = Some(s.name().to_string());
        out.push(plan_of(None, &r)?);
    }
    Ok(out)
}

/// The plan report of a model file, or of a preset's uncalibrated model (same plan).
pub fn plan_of(model: Option<&Path>, recipe: &RecipeArgs) -> Result<PlanReport> {
    let built = match model {
        Some(p) => {
            let m = read_model(p)?;
            check_named_network(&recipe.net, &m, p)?;
            // The builder is not in the blob: rebuild the same graph from the model's config
            // (checked against the blob's graph at load; the plan depends on shapes only) and
            // check it gives the blob's arena.
            let mut r = Recipe::builtin(m.config().clone());
            r.rig = Some(m.rig.clone());
            r.onnx_file = onnx_of(&m, recipe, p)?;
            let g = quadbev_host::graph::build(&r.config)?;
            crate::check_memory(
                "planning the model's graph",
                Footprint::float_network(&g, false, false).with(Footprint::int8_model(&g)),
            )?;
            let net = r.float_net()?;
            let b = uncalibrated_model(
                &net,
                &BuildOptions {
                    keep_all: m.meta.keep_all,
                    schedule: m.meta.schedule,
                    occ_classes: m.meta.occ_classes(),
                    images_in_place: m.images_in_place(),
                    ..BuildOptions::default()
                },
            )?;
            if b.plan.arena_bytes != m.arena_bytes() {
                return Err(Error::invalid(format!(
                    "{}: the blob's arena is {} bytes, its graph plans to {}",
                    p.display(),
                    m.arena_bytes(),
                    b.plan.arena_bytes
                )));
            }
            b
        }
        None => {
            let r = recipe.recipe()?;
            let g = quadbev_host::graph::build(&r.config)?;
            crate::check_memory(
                "planning",
                crate::float_footprint(&g, false, recipe.w.file()).with(Footprint::int8_model(&g)),
            )?;
            uncalibrated_model(&r.float_net()?, &r.options)?
        }
    };
    plan_report(
        &built.meta.config.name,
        built.meta.schedule,
        &built.graph,
        &built.plan,
    )
}

/// The ONNX file a model blob's float network is imported from again: `--onnx`, required
/// exactly when the blob's Meta says the model was imported (the name is checked by
/// [`check_named_network`]).
fn onnx_of(m: &HostModel, recipe: &RecipeArgs, path: &Path) -> Result<Option<PathBuf>> {
    match (&m.meta.onnx, &recipe.net.onnx) {
        (Some(name), None) => Err(Error::invalid(format!(
            "{} was imported from the ONNX model `{name}`: give it with --onnx",
            path.display()
        ))),
        (_, given) => Ok(given.clone()),
    }
}

/// Options of `quadbev validate`.
pub struct ValidateArgs<'a> {
    pub model: Option<&'a Path>,
    pub recipe: &'a RecipeArgs,
    pub frames: usize,
    pub scene: u64,
    pub images: &'a [PathBuf],
    pub per_tensor: bool,
    pub json: bool,
}

/// The float weights a blob was built from, by its Meta: the built-in trained weights (when
/// this build holds the same ones), the synthetic seed, or an error asking for the file.
fn weights_of_meta(
    meta: &quadbev_host::int8::meta::ModelMeta,
    cfg: &quadbev_host::graph::NetConfig,
    p: &Path,
) -> Result<WeightSource> {
    if let Some(id) = &meta.trained_weights {
        let here = quadbev_host::trained::for_config(cfg).map(|t| t.id());
        return match here {
            Some(h) if h == *id => Ok(WeightSource::Trained),
            _ => Err(Error::invalid(format!(
                "{} was built from the trained weights `{id}`; this build holds {}: give them \
                 with --weights FILE",
                p.display(),
                here.map_or_else(|| "none for its network".into(), |h| format!("`{h}`"))
            ))),
        };
    }
    match meta.weights_seed {
        Some(seed) => Ok(WeightSource::Synthetic(seed)),
        None => Err(Error::invalid(format!(
            "{} was built from the weights file `{}`: give it with --weights",
            p.display(),
            meta.weights
        ))),
    }
}

/// The INT8 model and its float network: the blob `model` (its float network rebuilt from its
/// Meta config and weights) or, without one, the recipe's model built now. `frames` frames
/// (or `images`) are held beside them; `per_tensor` keeps every float tensor.
fn model_and_net(
    model: Option<&Path>,
    recipe: &RecipeArgs,
    images: &[PathBuf],
    frames: usize,
    per_tensor: bool,
) -> Result<(HostModel, FloatNet)> {
    Ok(match model {
        Some(p) => {
            let m = read_model(p)?;
            check_named_network(&recipe.net, &m, p)?;
            let mut r = Recipe::builtin(m.config().clone());
            r.rig = Some(m.rig.clone());
            r.onnx_file = onnx_of(&m, recipe, p)?;
            if r.onnx_file.is_some() {
                if recipe.w.given() {
                    return Err(crate::both_weights());
                }
            } else if recipe.w.given() {
                r.weights = recipe.w.source(&r.config)?;
            } else {
                r.weights = weights_of_meta(&m.meta, &r.config, p)?;
            }
            // The float network is rebuilt from the Meta config, which the load checked
            // against the blob's graph; its size is checked against the budget first.
            let g = quadbev_host::graph::build(&r.config)?;
            check_run_memory(
                &m,
                images,
                frames,
                None,
                crate::float_footprint(&g, per_tensor, r.weights.file()),
            )?;
            (m, r.float_net()?)
        }
        None => {
            let held_out = if images.is_empty() {
                frames.max(1)
            } else {
                images.len()
            };
            let (_, net, built) = recipe.build_then_run(held_out)?;
            (HostModel::from_bytes(&built.blob)?, net)
        }
    })
}

/// `quadbev validate`.
pub fn validate(a: &ValidateArgs<'_>) -> Result<()> {
    check_sequence_frames("--frames", a.frames)?;
    let (model, net) = model_and_net(a.model, a.recipe, a.images, a.frames, a.per_tensor)?;
    let frames = frames_for(&net.graph.config, &net.rig, a.images, a.frames, a.scene)?;
    let exec = quadbev_host::float::Executor::new(&net.graph, &net.weights, &net.tables)?;
    let report = quadbev_host::validate::run::validate(
        &net.graph,
        &exec,
        &model,
        &frames,
        a.per_tensor,
        &mut |_| Ok(()),
    )?;
    print_report(a.json, &report.to_json(), &report.table());
    Ok(())
}

/// `json` alone on stdout when asked for, else the table.
fn print_report(json: bool, v: &serde_json::Value, table: &str) {
    if json {
        outln!("{}", serde_json::to_string_pretty(v).unwrap_or_default());
    } else {
        out!("{table}");
    }
}

/// Options of `quadbev eval`.
pub struct EvalArgs<'a> {
    pub model: Option<&'a Path>,
    pub recipe: &'a RecipeArgs,
    pub scenes: std::ops::Range<u64>,
    pub frames: usize,
    pub json: bool,
}

/// `quadbev eval`.
pub fn eval(a: &EvalArgs<'_>) -> Result<()> {
    check_sequence_frames("--frames", a.frames)?;
    quadbev_host::eval::run::check_scenes(&a.scenes)?;
    let (model, net) = model_and_net(a.model, a.recipe, &[], a.frames, false)?;
    let exec = quadbev_host::float::Executor::new(&net.graph, &net.weights, &net.tables)?;
    let started = std::time::Instant::now();
    let report = quadbev_host::eval::evaluate(
        &net.graph,
        &exec,
        &model,
        &net.rig,
        a.scenes.clone(),
        a.frames,
        &mut |done, all| {
            let s = started.elapsed().as_secs_f64();
            eprintln!(
                "eval: scene {done}/{all} ({:.1} s, about {:.0} s left)",
                s,
                s / done as f64 * (all - done) as f64
            );
        },
    )?;
    print_report(a.json, &report.to_json(), &report.table());
    Ok(())
}
