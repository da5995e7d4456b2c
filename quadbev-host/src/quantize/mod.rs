//! Quantization on the host: calibration ([`calib`]), the tables ([`lut`]) and the float graph
//! to INT8 graph conversion ([`convert`]).

pub mod calib;
pub mod convert;
pub mod lut;
