//! What the firmware build embeds: [`FirmwareCase::write_dir`] writes `blob.qbev`,
//! `frames.bin` and `generated.rs`.
//!
//! `generated.rs` holds only sizes and capacities, no decoder settings and no output
//! positions (those are the blob's Heads section, which the firmware reads at start-up):
//!
//! * the blob's firmware constants ([`crate::blob::firmware_constants`]: arena size and
//!   alignment, pools, blob size and alignment, `QuadbevArena`), the conv scratch, the tensor
//!   count, the blob's storage type `QuadbevBlobAlign`;
//! * the frame layout: `FRAMES`, `FRAME_BYTES`, `INPUT_BYTES`, `POSE_BYTES`, `HISTORY` and the
//!   BEV grid of the warp grids `WARP_GRID` (input geometry, not a decoder setting);
//! * the decoder buffers, sized from the Heads section ([`BufferSizes::of`]): `MAP_CELLS`,
//!   `LANE_CELLS`, `OCC_VOXELS`; and the capacities: `DET_TOP_K` (the section's top-K),
//!   `MAX_BOXES` (the host's [`MAX_BOXES`], or fewer when the section's groups can keep no
//!   more: the same boxes), `LANE_CLUSTERS` and `MAX_LANES` (the host's), `MAX_LANE_POINTS`
//!   (the host's [`MAX_LANE_POINTS`], or the lane columns when fewer: a lane has one point
//!   per column, so no lane is cut either way). Each is what makes the firmware's decode the host's,
//!   bit for bit.

use std::fmt::Write as _;
use std::path::Path;

use quadbev_core::bev::ego::WarpGrid;
use quadbev_core::decode::frame::BufferSizes;
use quadbev_core::exec::scratch_i16_for;
use quadbev_core::kernels::table::Target;

use super::{FirmwareCase, Loaded, POSE_BYTES};
use crate::blob::{firmware_constants, AlignedBlob};
use crate::outputs::{LANE_CLUSTERS, MAX_BOXES, MAX_LANES, MAX_LANE_POINTS};
use crate::{Error, Result};

fn f32_lit(v: f32) -> String {
    format!("f32::from_bits({:#010x})", v.to_bits())
}

fn warp_grid_lit(g: &WarpGrid) -> String {
    format!(
        "WarpGrid {{ x_min: {}, y_min: {}, cell: {}, nx: {}, ny: {} }}",
        f32_lit(g.x_min),
        f32_lit(g.y_min),
        f32_lit(g.cell),
        g.nx,
        g.ny
    )
}

impl FirmwareCase {
    /// Writes `blob.qbev`, `frames.bin` and `generated.rs` (module doc) into `dir` (created if
    /// missing), after checking that the blob loads as the firmware loads it (its Heads
    /// section included, checked against the graph) and has the frames' inputs.
    pub fn write_dir(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let aligned = AlignedBlob::from_bytes(&self.blob);
        let loaded = Loaded::new(&aligned)?;
        let scratch_i16 = loaded.with_model(|model| {
            self.check_interface(&model)?;
            loaded.heads.check_model(&model)?;
            // The ECU's own number: its conv paths only, portable and DSP (what its
            // `Model::scratch_i16` is).
            Ok(scratch_i16_for(&model, Target::Thumbv7em)?)
        })?;
        let bufs = BufferSizes::of(loaded.heads.settings())?;
        let sizes = self.input_bytes()?;
        let mut frames = Vec::new();
        for (f, p) in self.frames.iter().zip(&self.warp.poses) {
            for d in f {
                frames.extend(d.le_bytes());
            }
            for v in [p.x, p.y, p.yaw] {
                frames.extend(v.to_le_bytes());
            }
        }
        let mut s = firmware_constants(&loaded.blob)?;
        let w = &mut s;
        let c = |w: &mut String, doc: &str, name: &str, v: usize| {
            let _ = writeln!(w, "/// {doc}\npub const {name}: usize = {v};");
        };
        let _ = writeln!(w, "\n// Firmware case `{}`.", self.name);
        let _ = writeln!(
            w,
            "/// Case name.\npub const CASE_NAME: &str = {:?};",
            self.name
        );
        c(
            w,
            "i16s of conv scratch (the ECU's conv path only).",
            "QUADBEV_SCRATCH_I16",
            scratch_i16,
        );
        c(
            w,
            "Tensors (plan scratch entries).",
            "QUADBEV_TENSORS",
            loaded.tensors,
        );
        let align = loaded.blob.align().max(4);
        let _ = writeln!(
            w,
            "/// Storage at the blob's alignment.\n#[repr(C, align({align}))]\n\
             pub struct QuadbevBlobAlign<T: ?Sized>(pub T);"
        );
        c(w, "Frames.", "FRAMES", self.frames.len());
        c(
            w,
            "Bytes of one frame: the embedded inputs, then the pose.",
            "FRAME_BYTES",
            sizes.iter().sum::<usize>() + POSE_BYTES,
        );
        let _ = writeln!(
            w,
            "/// Bytes of each embedded graph input within a frame, in input order.\n\
             pub const INPUT_BYTES: [usize; {}] = {:?};",
            sizes.len(),
            sizes
        );
        c(
            w,
            "Bytes of the pose after the inputs (x, y, yaw: little-endian f32).",
            "POSE_BYTES",
            POSE_BYTES,
        );
        c(
            w,
            "History slots: the graph inputs after the embedded ones are the warp grids 1..=HISTORY.",
            "HISTORY",
            self.warp.slots,
        );
        let _ = writeln!(
            w,
            "/// The BEV grid of the warp grids.\npub const WARP_GRID: WarpGrid = {};",
            warp_grid_lit(&self.warp.grid)
        );
        let _ = writeln!(
            w,
            "\n// Decoder buffers and capacities (from the blob's Heads section)."
        );
        c(w, "Detection top-K per group.", "DET_TOP_K", bufs.top_k);
        c(w, "Box capacity.", "MAX_BOXES", bufs.boxes.min(MAX_BOXES));
        c(w, "Lane cluster capacity.", "LANE_CLUSTERS", LANE_CLUSTERS);
        c(w, "Lane capacity.", "MAX_LANES", MAX_LANES);
        c(
            w,
            "Points per lane.",
            "MAX_LANE_POINTS",
            bufs.lane_points.min(MAX_LANE_POINTS),
        );
        c(w, "Map cells.", "MAP_CELLS", bufs.map_cells);
        c(w, "Lane cells.", "LANE_CELLS", bufs.lane_cells);
        c(w, "Occupancy voxels.", "OCC_VOXELS", bufs.occ_voxels);
        let write = |name: &str, bytes: &[u8]| crate::write_atomically(&dir.join(name), bytes);
        write("blob.qbev", &self.blob)?;
        write("frames.bin", &frames)?;
        write("generated.rs", s.as_bytes())
    }
}
