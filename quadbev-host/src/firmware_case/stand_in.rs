//! The stand-in firmware case: a small hand-made graph of the firmware interface, for quick
//! checks ([`FirmwareCase::stand_in`]).
//!
//! An `i8` image input `1 x 16 x 16 x 3` and an `i32` warp-grid input (one history slot on an
//! 8 x 8 grid of 2 m cells, computed from the frames' poses: the ego drives about 0.9 m and
//! turns 0.04 rad a frame), a persistent history advanced by a carry, a shared extractor and
//! the 12 decoded outputs of the four heads at small sizes (detection 10 classes on 8 x 8 in
//! the six nuScenes NMS groups, map 6 classes on 10 x 10, lanes 4 classes on 16 x 16,
//! occupancy 4 height bins x 5 classes on 8 x 8), and 6 frames of deterministic data.
//! [`StandIn::with_outputs`] builds the same graph with its outputs in another order (and the
//! shared BEV tensor as an extra output that is not decoded), to check that the firmware
//! decodes by the roles of the Heads section, not by position.

use quadbev_core::bev::ego::{EgoPose, WarpGrid};
use quadbev_core::decode::det::{self, DetConfig, DetGroup, DEFAULT_TOP_K};
use quadbev_core::decode::lane::LaneConfig;
use quadbev_core::decode::occ::OccConfig;
use quadbev_core::decode::BevGrid;
use quadbev_core::exec::graph::{Elem, Head};
use quadbev_core::exec::graph::{MAX_OPS, MAX_TENSORS};
use quadbev_core::fixed_point::QuantizedMultiplier;
use quadbev_core::kernels::add::AddParams;
use quadbev_core::kernels::concat::ConcatRequant;
use quadbev_core::kernels::conv::{Conv2dParams, Padding};
use quadbev_core::kernels::resample::{GridCoord, ResampleParams};
use quadbev_core::kernels::transpose_conv::TransposeConv2dParams;
use quadbev_core::kernels::{Clamp, Nhwc};
use quadbev_core::model::SectionKind;
use quadbev_rng::{XorShift64, GOLDEN_GAMMA};

use super::{FirmwareCase, InputData, PoseWarp};
use crate::blob::graph_writer::{GraphBuilder, GridSource, TensorSpec};
use crate::outputs::{heads_section, DecodeSpec, HEAD_OUTPUTS};
use crate::{Error, Result};

/// The stand-in's graph, decoder settings and frames, before its blob is written.
#[derive(Debug, Clone)]
pub struct StandIn {
    /// The graph, outputs in the order asked.
    pub builder: GraphBuilder,
    /// The name of each output, in output order.
    pub names: Vec<&'static str>,
    /// The decoder settings its Heads section holds.
    pub decode: DecodeSpec,
    /// Per frame, the embedded image.
    pub frames: Vec<Vec<InputData>>,
    /// The poses and the warp grid.
    pub warp: PoseWarp,
}

impl FirmwareCase {
    /// The stand-in case (module doc): its outputs in [`HEAD_OUTPUTS`] order.
    pub fn stand_in() -> Result<Self> {
        StandIn::with_outputs(&HEAD_OUTPUTS)?.case()
    }
}

impl StandIn {
    /// The stand-in graph (module doc) with its outputs in `order`: names of
    /// [`HEAD_OUTPUTS`] (the decoded outputs), or `"bev"` (the shared BEV tensor, an output
    /// that is not decoded). [`FirmwareCase::stand_in`] is `HEAD_OUTPUTS` in order.
    pub fn with_outputs(order: &[&'static str]) -> Result<Self> {
        Self::build(order, 0)
    }

    /// The stand-in at the format's limits: the detection trunk followed by a chain of adds
    /// (each `x + x` on `8 x 8 x 16`) that brings the graph to [`MAX_OPS`] ops or
    /// [`MAX_TENSORS`] tensors, whichever comes first: the worst case of the load's checks
    /// (graph rules, op checks, schedule sweep, the memory plan's `O(n^2)` verification) on
    /// an ECU.
    pub fn at_load_limits() -> Result<Self> {
        let base = Self::build(&HEAD_OUTPUTS, 0)?;
        let (ops, tensors) = (base.builder.ops.len(), base.builder.tensors.len());
        let chain = MAX_OPS
            .saturating_sub(ops)
            .min(MAX_TENSORS.saturating_sub(tensors));
        Self::build(&HEAD_OUTPUTS, chain)
    }

    fn build(order: &[&'static str], chain: usize) -> Result<Self> {
        let mut r = XorShift64::new(0x5eed_f1a7_0001);
        let mut b = GraphBuilder::new();
        let img = b.tensor(Nhwc::new(1, 16, 16, 3), 1.0 / 64.0, 0);
        let grid = b.tensor_spec(TensorSpec {
            shape: Nhwc::new(1, 8, 8, 2),
            elem: Elem::I32,
            scale: 1.0,
            zero_point: 0,
            persistent: false,
            external: false,
        });
        let hist = b.history(Nhwc::new(1, 8, 8, 8), 0.05, -10);
        b.input(img).input(grid);
        let t = |b: &mut GraphBuilder, h, w, c, s: f32, zp| b.tensor(Nhwc::new(1, h, w, c), s, zp);
        let c1 = t(&mut b, 8, 8, 8, 0.05, -10);
        let cat = t(&mut b, 8, 8, 16, 0.06, -5);
        let bev = t(&mut b, 8, 8, 16, 0.06, -5);
        let dt = t(&mut b, 8, 8, 16, 0.05, -20);
        let heat = t(&mut b, 8, 8, 10, 0.06, 30);
        let reg = t(&mut b, 8, 8, 2, 0.004, -128);
        let height = t(&mut b, 8, 8, 1, 0.02, 0);
        let dim = t(&mut b, 8, 8, 3, 0.01, 0);
        let rot = t(&mut b, 8, 8, 2, 0.01, 0);
        let vel = t(&mut b, 8, 8, 2, 0.02, 0);
        let m1 = t(&mut b, 10, 10, 16, 0.06, -5);
        let map_logits = t(&mut b, 10, 10, 6, 0.05, 0);
        let l1 = t(&mut b, 16, 16, 8, 0.05, -20);
        let conf = t(&mut b, 16, 16, 1, 0.03, -20);
        let offset = t(&mut b, 16, 16, 1, 0.004, -128);
        let emb = t(&mut b, 16, 16, 2, 0.02, 0);
        let class = t(&mut b, 16, 16, 4, 0.05, 0);
        let occ_logits = t(&mut b, 8, 8, 20, 0.05, 0);
        let specs = b.tensors.clone();
        let mut conv = |b: &mut GraphBuilder, head, x, y, k, s, p, clamp| {
            conv_op(b, &mut r, head, (x, y), (k, s, p), clamp)
        };
        let q = |i: usize| (f64::from(specs[i].scale), specs[i].zero_point);
        let relu = |i: usize| Clamp {
            min: specs[i].zero_point as i8,
            max: 127,
        };
        conv(&mut b, Head::Shared, img, c1, 3, 2, 1, relu(c1))?;
        let rq = |a, o| ConcatRequant::from_scales(q(a), q(o));
        b.concat(
            Head::Shared,
            &[c1, hist],
            cat,
            &[rq(c1, cat)?, rq(hist, cat)?],
        );
        let warp = ResampleParams::from_scales(q(cat), q(bev), true)?;
        b.resample(Head::Shared, cat, GridSource::Tensor(grid), bev, &warp);
        b.carry(hist, c1);
        // Detection: a 3x3 trunk, then one 1x1 conv per output.
        conv(&mut b, Head::Det, bev, dt, 3, 1, 1, relu(dt))?;
        let mut trunk = dt;
        if chain > 0 {
            // x + x at the same scale: each link doubles the values (saturating).
            let (s, zp) = q(dt);
            let double = AddParams::from_scales((s, zp), (s, zp), (s, zp), Clamp::NONE)?;
            for _ in 0..chain {
                let y = b.tensor(Nhwc::new(1, 8, 8, 16), s as f32, zp);
                b.add(Head::Det, trunk, trunk, y, &double);
                trunk = y;
            }
        }
        for y in [heat, reg, height, dim, rot, vel] {
            conv(&mut b, Head::Det, trunk, y, 1, 1, 0, Clamp::NONE)?;
        }
        // Map: a static resample to the 10 x 10 map grid, then a 1x1 conv.
        let map_grid: Vec<[i32; 2]> = (0..100)
            .map(|k| {
                let (y, x) = ((k / 10) as f64, (k % 10) as f64);
                let g = |v: f64| GridCoord::from_num(v).to_bits();
                [g(-1.0 + x * 2.0 / 9.0), g(-1.0 + y * 2.0 / 9.0)]
            })
            .collect();
        let mapr = ResampleParams::from_scales(q(bev), q(m1), true)?;
        b.resample(Head::Map, bev, GridSource::Static(&map_grid), m1, &mapr);
        conv(&mut b, Head::Map, m1, map_logits, 1, 1, 0, Clamp::NONE)?;
        // Lanes: a x2 transposed conv, then one 1x1 conv per output.
        let (w, bias, m) = conv_weights(
            &mut XorShift64::new(0x1a2e_0002),
            q(bev).0,
            q(l1).0,
            8,
            4 * 16,
        )?;
        b.transpose_conv2d(
            Head::Lane,
            bev,
            l1,
            &TransposeConv2dParams::new(2, 2),
            &w,
            Some(&bias),
            &m,
            relu(l1),
        );
        for y in [conf, offset, emb, class] {
            conv(&mut b, Head::Lane, l1, y, 1, 1, 0, Clamp::NONE)?;
        }
        // Occupancy: one 1x1 conv to nz * classes channels.
        conv(&mut b, Head::Occ, bev, occ_logits, 1, 1, 0, Clamp::NONE)?;
        let named = [
            ("det.heatmap", heat),
            ("det.reg", reg),
            ("det.height", height),
            ("det.dim", dim),
            ("det.rot", rot),
            ("det.vel", vel),
            ("map.logits", map_logits),
            ("lane.confidence", conf),
            ("lane.offset", offset),
            ("lane.embedding", emb),
            ("lane.class", class),
            ("occ.logits", occ_logits),
            ("bev", bev),
        ];
        for name in order {
            let (_, t) = named
                .iter()
                .find(|(n, _)| n == name)
                .ok_or_else(|| Error::invalid(format!("the stand-in has no output `{name}`")))?;
            b.output(*t);
        }

        let mut frames = Vec::new();
        let mut poses = Vec::new();
        for k in 0..6u64 {
            let mut fr = XorShift64::new(0x0f7a_3e00 ^ (k + 1).wrapping_mul(GOLDEN_GAMMA));
            // A smooth image (a moving gradient plus noise) and a slow curve of poses.
            let mut pixels = Vec::with_capacity(16 * 16 * 3);
            for y in 0..16u64 {
                for x in 0..16u64 {
                    for c in 0..3u64 {
                        let v = (x * 9 + y * 5 + c * 40 + k * 13) % 256;
                        let noise = fr.next_u64() % 24;
                        pixels.push(((v + noise) % 256) as i32 - 128);
                    }
                }
            }
            let image: Vec<i8> = pixels.iter().map(|&v| v as i8).collect();
            frames.push(vec![InputData::I8(image)]);
            let t = k as f32;
            poses.push(EgoPose {
                x: 100.0 + 0.9 * t,
                y: -20.0 + 0.02 * t * t,
                yaw: 0.3 + 0.04 * t,
            });
        }

        let det_groups = det::NUSCENES_NMS_RADII
            .iter()
            .zip([(0u8, 1usize), (1, 2), (3, 2), (5, 1), (6, 2), (8, 2)])
            .map(|(&nms_radius, (first_class, classes))| DetGroup {
                first_class,
                classes,
                nms_radius,
            })
            .collect();
        let grid8 = BevGrid {
            x_min: -8.0,
            y_min: -8.0,
            cell: 2.0,
        };
        let decode = DecodeSpec {
            det_grid: grid8,
            det_size: (8, 8),
            det_groups,
            det: DetConfig::default(),
            det_top_k: DEFAULT_TOP_K,
            map_grid: BevGrid {
                x_min: -8.0,
                y_min: -8.0,
                cell: 1.6,
            },
            map_size: (10, 10),
            map_classes: 6,
            lane_grid: BevGrid { cell: 1.0, ..grid8 },
            lane_size: (16, 16),
            lane: LaneConfig {
                min_cells: 3,
                ..LaneConfig::default()
            },
            lane_classes: 4,
            occ_grid: grid8,
            occ_size: (8, 8),
            occ: OccConfig {
                nz: 4,
                classes: 5,
                free_class: 4,
            },
            occ_z: (-1.0, 1.6),
        };
        Ok(Self {
            builder: b,
            names: order.to_vec(),
            decode,
            frames,
            warp: PoseWarp {
                grid: WarpGrid {
                    x_min: -8.0,
                    y_min: -8.0,
                    cell: 2.0,
                    nx: 8,
                    ny: 8,
                },
                slots: 1,
                poses,
            },
        })
    }

    /// The graph's Heads section ([`heads_section`]: roles by output name, heads from the
    /// ops, the stand-in's decoder settings).
    pub fn heads_section(&self) -> Result<Vec<u8>> {
        heads_section(&self.builder, &self.names, &self.decode)
    }

    /// The blob of the graph with `heads` as its Heads section (`None`: without one).
    pub fn blob_with(&self, heads: Option<Vec<u8>>) -> Result<Vec<u8>> {
        let extra: Vec<(SectionKind, Vec<u8>, usize)> = heads
            .into_iter()
            .map(|h| (SectionKind::Heads, h, 4))
            .collect();
        self.builder.to_blob_with(&self.builder.plan()?, &extra)
    }

    /// The firmware case of the graph and its frames, with its Heads section.
    pub fn case(&self) -> Result<FirmwareCase> {
        Ok(FirmwareCase {
            name: "stand-in".into(),
            blob: self.blob_with(Some(self.heads_section()?))?,
            frames: self.frames.clone(),
            warp: self.warp.clone(),
        })
    }
}

/// Adds a `k x k` conv of stride `s` and padding `p` from `x` to `y` with random weights
/// whose output spreads over a good part of `y`'s range.
fn conv_op(
    b: &mut GraphBuilder,
    r: &mut XorShift64,
    head: Head,
    (x, y): (usize, usize),
    (k, s, p): (usize, usize, usize),
    clamp: Clamp,
) -> Result<()> {
    let (tx, ty) = (b.tensors[x], b.tensors[y]);
    let params = Conv2dParams {
        stride_h: s,
        stride_w: s,
        padding: Padding::same(p),
        ..Conv2dParams::square(k)
    };
    let depth = k * k * tx.shape.c;
    let (w, bias, m) = conv_weights(
        r,
        f64::from(tx.scale),
        f64::from(ty.scale),
        ty.shape.c,
        depth,
    )?;
    b.conv2d(head, x, y, &params, &w, Some(&bias), &m, clamp);
    Ok(())
}

/// Weights in `[-127, 127]`, biases in `[-400, 400]` and per-channel multipliers for a conv
/// of depth `depth` from scale `xs` to `ys` (xorshift64 from `quadbev-rng`): the weight scale
/// is chosen so that an input of a few quantization steps' spread fills a good part of the
/// output range.
fn conv_weights(
    r: &mut XorShift64,
    xs: f64,
    ys: f64,
    oc: usize,
    depth: usize,
) -> Result<(Vec<i8>, Vec<i32>, Vec<QuantizedMultiplier>)> {
    let w: Vec<i8> = (0..oc * depth).map(|_| r.weight_i8()).collect();
    let b: Vec<i32> = (0..oc).map(|_| (r.next_u64() % 801) as i32 - 400).collect();
    let mut m = Vec::with_capacity(oc);
    for _ in 0..oc {
        // Accumulator step xs * sw; about sqrt(depth) * 127 * 40 steps of spread.
        let spread = (depth as f64).sqrt() * 127.0 * 40.0;
        let sw = 90.0 * ys / (xs * spread) * (0.8 + (r.next_u64() % 400) as f64 / 1000.0);
        m.push(QuantizedMultiplier::from_real(xs * sw / ys)?);
    }
    Ok((w, b, m))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::firmware_case::{round_robin_schedule, FrameReport, POSE_BYTES};
    use quadbev_core::digest::fnv1a64;

    /// The load-limit case fills the format (ops or tensors at the core's limit), plans, loads
    /// with every check and runs its frames.
    #[test]
    fn the_load_limit_stand_in_fills_the_format_and_runs() {
        let s = StandIn::at_load_limits().unwrap();
        let (ops, tensors) = (s.builder.ops.len(), s.builder.tensors.len());
        assert!(
            ops == MAX_OPS || tensors == MAX_TENSORS,
            "{ops} ops, {tensors} tensors"
        );
        assert!(ops <= MAX_OPS && tensors <= MAX_TENSORS);
        let t = std::time::Instant::now();
        let case = s.case().unwrap();
        let reports = case.host_digests(round_robin_schedule).unwrap();
        assert_eq!(reports.len(), 6);
        eprintln!(
            "{ops} ops, {tensors} tensors, blob {} bytes, {:?}",
            case.blob.len(),
            t.elapsed()
        );
    }

    /// The stand-in decodes to something on every head (else the comparison of decoded
    /// results would compare empty sets), its reports are deterministic, and they are the
    /// ones measured before the Heads section existed (the firmware then decoded outputs by
    /// position with its own copy of the loop; the lane digests rewritten when the lane
    /// decoder went from one point per row to one per column, and the detection digests when
    /// the peak test broke ties in raster order, every output digest unchanged):
    /// FNV-1a 64 of the six report lines.
    #[test]
    fn stand_in_decodes_non_trivially_and_as_before() {
        let case = FirmwareCase::stand_in().unwrap();
        let a = case.host_digests(round_robin_schedule).unwrap();
        assert_eq!(a.len(), 6);
        let last = a.last().unwrap();
        for (name, l) in [
            ("det", last.det),
            ("map", last.map),
            ("lane", last.lane),
            ("occ", last.occ),
        ] {
            let l = l.unwrap_or_else(|| panic!("{name} never ran"));
            assert!(l.count > 0, "{name}: nothing decoded ({a:?})");
        }
        // Outputs listed are exactly the ones of the heads that ran: 6 det + map 1 / lane 4 /
        // occ 1.
        let counts: Vec<usize> = a.iter().map(|r| r.outputs.len()).collect();
        assert_eq!(counts, [7, 10, 7, 7, 10, 7]);
        // The history changes the result: frame 3 and frame 0 run the same heads on different
        // data, and their detection digests differ.
        assert_ne!(a[0].det.unwrap().digest, a[3].det.unwrap().digest);
        assert_eq!(case.host_digests(round_robin_schedule).unwrap(), a);
        let lines: Vec<String> = a.iter().map(FrameReport::line).collect();
        let text = lines.join("\n");
        assert_eq!(
            fnv1a64(text.as_bytes()),
            0xc48a_74c2_2617_9eb2,
            "stand-in reports changed:\n{text}"
        );
        assert!(lines[5].ends_with(
            "det=5:45:7190515eb23be2d8 map=3:323:7c5570604450ec23 \
             lane=4:1:cfc364b2e7e8157f occ=5:253:91d37f7b078ce76d"
        ));
    }

    /// `generated.rs` holds sizes and capacities only: no decoder settings, no output
    /// positions; the buffers are sized from the Heads section.
    #[test]
    fn generated_constants_are_sizes_only() {
        let case = FirmwareCase::stand_in().unwrap();
        let dir = std::env::temp_dir().join(format!("quadbev-fw-case-{}", std::process::id()));
        case.write_dir(&dir).unwrap();
        let gen = std::fs::read_to_string(dir.join("generated.rs")).unwrap();
        for want in [
            "pub const QUADBEV_SCRATCH_I16: usize",
            "pub const FRAMES: usize = 6;",
            "pub const HISTORY: usize = 1;",
            "pub const WARP_GRID: WarpGrid = WarpGrid {",
            "pub const DET_TOP_K: usize = 500;",
            // Six groups of at most 83 boxes; one point per lane column (16 columns).
            "pub const MAX_BOXES: usize = 498;",
            "pub const MAX_LANE_POINTS: usize = 16;",
            "pub const MAP_CELLS: usize = 100;",
            "pub const LANE_CELLS: usize = 256;",
            "pub const OCC_VOXELS: usize = 256;",
        ] {
            assert!(gen.contains(want), "{want}:\n{gen}");
        }
        for gone in [
            "DetConfig",
            "LaneConfig",
            "OccConfig",
            "BevGrid",
            "DetGroup",
            "DET_GRID",
            "DET_HEATMAP_BYTES",
            "QUADBEV_OUTPUTS",
        ] {
            assert!(!gen.contains(gone), "{gone}:\n{gen}");
        }
        // Every constant is a `usize`, but the warp grid, the input sizes, the name and the
        // blob's storage type.
        for l in gen.lines().filter(|l| l.starts_with("pub const ")) {
            assert!(
                l.contains(": usize = ")
                    || l.starts_with("pub const WARP_GRID")
                    || l.starts_with("pub const INPUT_BYTES")
                    || l.starts_with("pub const CASE_NAME"),
                "{l}"
            );
        }
        let frames = std::fs::read(dir.join("frames.bin")).unwrap();
        // Per frame the image, then the pose (three f32).
        let frame = 16 * 16 * 3 + POSE_BYTES;
        assert_eq!(frames.len(), 6 * frame);
        let p = case.warp.poses[5];
        let at = 5 * frame + 16 * 16 * 3;
        let f =
            |i: usize| f32::from_le_bytes(frames[at + 4 * i..at + 4 * i + 4].try_into().unwrap());
        assert_eq!((f(0), f(1), f(2)), (p.x, p.y, p.yaw));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// The same graph with its outputs in another order and the shared BEV tensor as an extra,
    /// undecoded output decodes to the same results: the decoder finds its inputs by role.
    /// The output digests are the same bytes under the new indices, and the shared output is
    /// digested every frame.
    #[test]
    fn another_output_order_decodes_by_role() {
        let want = FirmwareCase::stand_in()
            .unwrap()
            .host_digests(round_robin_schedule)
            .unwrap();
        let order = [
            "occ.logits",
            "lane.class",
            "det.vel",
            "bev",
            "map.logits",
            "det.heatmap",
            "lane.confidence",
            "det.dim",
            "lane.embedding",
            "det.reg",
            "det.rot",
            "lane.offset",
            "det.height",
        ];
        let s = StandIn::with_outputs(&order).unwrap();
        let got = s
            .case()
            .unwrap()
            .host_digests(round_robin_schedule)
            .unwrap();
        assert_eq!(got.len(), want.len());
        for (g, w) in got.iter().zip(&want) {
            assert_eq!((g.det, g.map, g.lane, g.occ), (w.det, w.map, w.lane, w.occ));
            assert_eq!(g.mask, w.mask);
            let mut moved: Vec<(usize, u64)> = (w.outputs.iter())
                .map(|&(k, d)| (order.iter().position(|n| *n == HEAD_OUTPUTS[k]).unwrap(), d))
                .collect();
            let bev = g
                .outputs
                .iter()
                .find(|(k, _)| *k == 3)
                .expect("bev digested");
            moved.push(*bev);
            moved.sort();
            assert_eq!(g.outputs, moved, "frame {}", w.frame);
        }
        // Undecoded outputs and the order are the Heads section's business only.
        let heads = s.heads_section().unwrap();
        let h = quadbev_core::model::Heads::parse(&heads).unwrap();
        assert_eq!(h.output(3).unwrap().role, quadbev_core::model::Role::Other);
        assert_eq!(h.output(3).unwrap().head, Head::Shared);
        assert_eq!(h.settings(), &s.decode.head_settings().unwrap());
    }
}
