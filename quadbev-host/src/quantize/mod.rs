//! Quantization on the host: activation-range calibration ([`calib`]), the int8 tables
//! ([`lut`]), the float graph to INT8 graph conversion ([`convert`]) and the camera-streamed
//! schedule ([`stream`]).

pub mod calib;
pub mod convert;
pub mod images_in_place;
mod lower;
pub mod lut;
pub mod occ_classes;
pub mod stream;
