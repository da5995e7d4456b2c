//! Validation of the INT8 network against the float reference (DESIGN section 6): per-tensor
//! agreement (SQNR, cosine, max abs error) and per-task agreement of the decoded outputs
//! (detection F1, map IoU, lane F-score, occupancy mIoU), accumulated over frames.

pub mod metrics;
pub mod run;
