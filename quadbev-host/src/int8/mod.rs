//! The INT8 side on the host: building a model blob from the float network (calibration,
//! quantization, memory plan, metadata: [`build`]), the blob's metadata sections ([`meta`]),
//! and the host simulation of the ECU run — exactly the core engine over the blob and an
//! arena as firmware has them ([`sim`]), and its latency summary ([`latency`]).

pub mod build;
pub mod latency;
pub mod meta;
pub mod plan_report;
pub mod sim;
