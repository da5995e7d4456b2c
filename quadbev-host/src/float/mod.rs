//! The float reference network.

pub mod ops;
