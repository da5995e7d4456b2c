//! Camera images read in place: the INT8 graph's image inputs (its `i8` graph inputs) marked
//! external, so the engine reads each one from the caller's buffer (where the camera's DMA
//! left it) instead of a copy in the arena (`quadbev_core::exec::TensorDesc::external`).
//!
//! The bytes the ops read are the same, so every output is the same; what changes is the
//! arena, which no longer holds the images, and the caller's contract: each image is passed
//! as its codes (`pixel - 128`, `Input::I8`) and stays valid for the frame. Worth it with the
//! camera-streamed schedule, whose extractor peak holds the images of the cameras not yet
//! processed (`tiny`: 5 x 36,864 bytes at camera 0's stem).

use quadbev_core::exec::graph::Elem;

use super::convert::QuantizedGraph;

/// `q` with its `i8` graph inputs (the camera images; the warp grids are `i32`) read in
/// place. Returns how many inputs it marked.
pub fn read_images_in_place(q: &mut QuantizedGraph) -> usize {
    let b = &mut q.builder;
    let mut n = 0;
    for &i in &b.inputs {
        if let Some(t) = b.tensors.get_mut(i) {
            if t.elem == Elem::I8 && !t.persistent {
                t.external = true;
                n += 1;
            }
        }
    }
    n
}
