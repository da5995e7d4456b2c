//! Quantization on the host: the tables and parameters the int8 core consumes.

pub mod calib;
pub mod lut;
