//! Decoders from head outputs to boxes, lanes, masks and voxels; fixed-capacity outputs
//! (`heapless`), f32 math without `std` (`micromath`).
