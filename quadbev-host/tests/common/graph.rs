//! Helpers for tests on hand-made graphs (`GraphBuilder`): a blob of given payloads and plan,
//! and one frame of a graph through the core engine.

use quadbev_core::exec::blob::{LoadBuffers, EXEC_REQUIRED};
use quadbev_core::exec::{Engine, ExecPath, HeadMask, Input};
use quadbev_core::fixed_point::Rounding;
use quadbev_core::model::{Blob, LoadOptions};
use quadbev_host::blob::graph_writer::{GraphBuilder, GraphPayloads, GraphPlan};
use quadbev_host::blob::AlignedBlob;
use quadbev_host::int8::sim::HostArena;

/// A blob (valid checksums) of payloads `p` with the memory plan `plan`, whatever the
/// payloads hold.
pub fn blob_of(p: &GraphPayloads, plan: &GraphPlan) -> AlignedBlob {
    let mut w = quadbev_host::blob::BlobWriter::new(Rounding::Double);
    use quadbev_core::model::SectionKind as K;
    w.add(K::Graph, p.graph.clone(), 4)
        .add(K::Tensors, p.tensors.clone(), 4)
        .add_array(K::Weights, &p.weights, 16)
        .add_array(K::Biases, &p.biases, 16)
        .add_array(K::QuantParams, &p.quant, 4)
        .add_array(K::Luts, &p.luts, 4)
        .add_array(K::Resample, &p.resample, 4);
    let pools = [memory_plan::Pool {
        capacity: plan.arena_bytes,
    }];
    w.add_plan(
        &memory_plan::Problem {
            tensors: &plan.tensors,
            pools: &pools,
        },
        &plan.placements,
    )
    .unwrap();
    AlignedBlob::from_bytes(&w.finish().unwrap())
}

/// The bytes of graph output 0 after one frame of `b` on `path` with `inputs` (`prefill`
/// first written into input 0 with `input_mut`), or the first error of the load or the run.
pub fn run_graph(
    b: &GraphBuilder,
    inputs: &[Input<'_>],
    path: ExecPath,
    prefill: Option<&[i8]>,
) -> Result<Vec<i8>, String> {
    let bytes = b.to_blob().map_err(|e| e.to_string())?;
    let aligned = AlignedBlob::from_bytes(&bytes);
    let opts = LoadOptions {
        required: EXEC_REQUIRED,
        allow_trailing: false,
    };
    let blob = Blob::parse_with(aligned.as_bytes(), &opts).map_err(|e| e.to_string())?;
    let mut lb = LoadBuffers::for_blob(&blob).map_err(|e| e.to_string())?;
    let model = lb.load(&blob).map_err(|e| e.to_string())?;
    let mut arena = HostArena::new(model.arena_bytes(), model.arena_align());
    let mut scratch = vec![0i16; model.scratch_i16()];
    let mut e = Engine::new(model, arena.bytes_mut(), &mut scratch).map_err(|e| e.to_string())?;
    e.set_path(path);
    if let Some(p) = prefill {
        e.input_mut(0)
            .map_err(|e| e.to_string())?
            .copy_from_slice(p);
    }
    e.run_frame(inputs, HeadMask::ALL)
        .map_err(|e| e.to_string())?;
    let out = model.output(0).map_err(|e| e.to_string())?;
    Ok(e.tensor(out).map_err(|e| e.to_string())?.to_vec())
}
