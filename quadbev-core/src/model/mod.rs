//! The model blob: one versioned, little-endian, sectioned and checksummed file holding
//! everything a model needs, loaded zero-copy from `&[u8]` (flash on an ECU).
//!
//! * [`format`]: the layout byte by byte (header, section table, section kinds, versions).
//! * [`crc`]: CRC-32 (IEEE 802.3).
//! * [`layout`]: writes a blob without allocation (the host's writer calls it).
//! * [`reader`]: [`Blob::parse`] checks every byte and bound, in release builds too, before
//!   anything reads a section; then [`Blob::get`] / [`Blob::section`] give typed views.
//! * [`view`]: [`LeSlice`] (safe, any endianness) and checked casts to `&[i32]`, `&[u16]`, ...
//! * [`plan`]: the memory-plan section, decoded and verified with `memory_plan::verify`.
//! * [`heads`]: the Heads section, what each graph output is for and each head's decoder
//!   settings, checked field by field and against the graph.
//!
//! ```
//! use quadbev_core::fixed_point::Rounding;
//! use quadbev_core::model::{layout, Blob, ElemType, LoadOptions, SectionKind, SectionSpec};
//! let biases: Vec<u8> = [-5i32, 7].iter().flat_map(|b| b.to_le_bytes()).collect();
//! let sections = [SectionSpec {
//!     kind: SectionKind::Biases.value(),
//!     flags: 0,
//!     elem: ElemType::I32,
//!     align: 4,
//!     payload: &biases,
//! }];
//! #[repr(C, align(16))]
//! struct Buf([u8; 256]);
//! let mut buf = Buf([0; 256]);
//! let len = layout::write_blob(&sections, Rounding::Double, &mut buf.0).unwrap();
//! let options = LoadOptions { required: &[SectionKind::Biases], allow_trailing: false };
//! let blob = Blob::parse_with(&buf.0[..len], &options).unwrap();
//! let b = blob.get(SectionKind::Biases).unwrap().le::<i32>().unwrap();
//! assert_eq!(b.get(1), Some(7));
//! ```

pub mod crc;
pub mod format;
pub mod heads;
pub mod layout;
pub mod plan;
pub mod reader;
pub mod view;

pub use format::{ElemType, SectionKind};
pub use heads::{HeadSettings, Heads, Role};
pub use layout::SectionSpec;
pub use plan::{LoadedPlan, PlanSection};
pub use reader::{Blob, LoadOptions, Section, REQUIRED_KINDS};
pub use view::{LeElem, LeSlice};

#[cfg(test)]
mod tests;
