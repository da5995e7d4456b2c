//! Quantization on the host: activation-range calibration ([`calib`]), the int8 tables
//! ([`lut`]) and the float graph to INT8 graph conversion ([`convert`]).

pub mod calib;
pub mod convert;
mod lower;
pub mod lut;
