//! Blob load and frames through the core engine, as the firmware runs them: parse, Heads
//! section, model load, engine over an arena of the planned size, two frames with inputs
//! derived from the blob, each decoded; then the same two frames on the reference kernels,
//! whose outputs must equal the dispatched kernels' (a mismatch is a finding).

use quadbev_core::decode::frame::round_robin_schedule;
use quadbev_core::exec::blob::LoadBuffers;
use quadbev_core::exec::{Engine, ExecPath, HeadMask, Input};
use quadbev_core::model::crc::crc32;
use quadbev_core::model::{Blob, Heads, SectionKind};
use quadbev_host::blob::AlignedBlob;
use quadbev_host::int8::sim::{HostArena, HostDecodeBuffers};
use quadbev_rng::SplitMix64;

use super::Outcome;
use crate::budget::{frame_work, MAX_ARENA_BYTES, MAX_FRAME_WORK, MAX_SCRATCH_I16};

/// Frames run per path.
const FRAMES: u64 = 2;

/// The target body.
pub fn run(data: &[u8]) -> Outcome {
    run_checked(data).unwrap_or(Outcome::Rejected)
}

fn run_checked(data: &[u8]) -> Result<Outcome, quadbev_core::Error> {
    let aligned = AlignedBlob::from_bytes(data);
    let blob = Blob::parse(aligned.as_bytes())?;
    let heads = match blob.get(SectionKind::Heads) {
        Some(_) => Some(Heads::from_blob(&blob)?),
        None => None,
    };
    let mut buffers = LoadBuffers::for_blob(&blob)?;
    let model = buffers.load(&blob)?;
    // Inputs read in place are the caller's buffers: they count against the arena budget.
    let mut external = 0usize;
    for k in 0..model.input_count() {
        let d = model.tensor(model.input(k)?)?;
        if d.external {
            external = external.saturating_add(d.len);
        }
    }
    if model.arena_bytes() > MAX_ARENA_BYTES
        || external > MAX_ARENA_BYTES
        || model.scratch_i16() > MAX_SCRATCH_I16
        || frame_work(&model).is_none_or(|w| w > MAX_FRAME_WORK)
    {
        return Ok(Outcome::OverBudget);
    }
    let mut decode_buffers = match &heads {
        Some(h) => match HostDecodeBuffers::new(h, &model) {
            Ok(b) => Some(b),
            Err(_) => return Ok(Outcome::Rejected),
        },
        None => None,
    };
    let mut decoder = match (&heads, decode_buffers.as_mut()) {
        (Some(h), Some(b)) => match b.decoder(h, &model) {
            Ok(d) => Some(d),
            Err(_) => return Ok(Outcome::Rejected),
        },
        _ => None,
    };
    let seed = u64::from(crc32(data));
    let mut arena = match HostArena::try_new(model.arena_bytes(), model.arena_align()) {
        Ok(a) => a,
        Err(_) => return Ok(Outcome::Rejected),
    };
    let mut scratch = vec![0i16; model.scratch_i16()];
    let mut engine = Engine::new(model, arena.bytes_mut(), &mut scratch)?;
    let mut digests = [[0u64; 2]; FRAMES as usize];
    for (p, path) in [ExecPath::Dispatch, ExecPath::Reference]
        .into_iter()
        .enumerate()
    {
        engine.reset()?;
        engine.set_path(path);
        for k in 0..FRAMES {
            let own = fill_inputs(&mut engine, seed, k)?;
            let inputs: Vec<Input<'_>> = own
                .iter()
                .map(|b| match b {
                    Some(b) => Input::I8(b),
                    None => Input::InPlace,
                })
                .collect();
            let mask = if k == 0 {
                HeadMask::ALL
            } else {
                round_robin_schedule(k)
            };
            engine.run_frame(&inputs, mask)?;
            digests[k as usize][p] = output_digest(&engine)?;
            if let (Some(d), ExecPath::Dispatch) = (decoder.as_mut(), path) {
                d.decode_frame(&engine, k, mask)?;
            }
        }
    }
    for (k, d) in digests.iter().enumerate() {
        assert_eq!(
            d[0], d[1],
            "frame {k}: the dispatched kernels' outputs differ from the reference kernels'"
        );
    }
    Ok(Outcome::Ran)
}

/// Writes every graph input of frame `k` from a generator seeded by the blob and `k`: in the
/// arena, or for an input read in place into its own buffer (returned, by input position).
fn fill_inputs(
    engine: &mut Engine<'_, '_>,
    seed: u64,
    k: u64,
) -> Result<Vec<Option<Vec<i8>>>, quadbev_core::Error> {
    let mut rng = SplitMix64::new(seed ^ k.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let mut own = Vec::new();
    for i in 0..engine.model().input_count() {
        let m = engine.model();
        let d = m.tensor(m.input(i)?)?;
        if d.external {
            own.push(Some((0..d.len).map(|_| rng.next_u64() as i8).collect()));
            continue;
        }
        for b in engine.input_mut(i)?.iter_mut() {
            *b = rng.next_u64() as i8;
        }
        own.push(None);
    }
    Ok(own)
}

/// FNV-1a over every output and carried tensor's bytes.
fn output_digest(engine: &Engine<'_, '_>) -> Result<u64, quadbev_core::Error> {
    let m = engine.model();
    let mut h = quadbev_core::digest::Fnv64::new();
    for k in 0..m.output_count() {
        h.write_i8(engine.tensor(m.output(k)?)?);
    }
    for k in 0..m.carry_count() {
        let (from, to) = m.carry(k)?;
        h.write_i8(engine.tensor(from)?);
        h.write_i8(engine.tensor(to)?);
    }
    Ok(h.finish())
}
