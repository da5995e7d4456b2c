//! The memory-plan section: the arena plan of a model in a compact encoding, and its decoder
//! into `memory_plan` types, verified with [`memory_plan::verify`] on load, in caller-provided
//! storage (no allocation).
//!
//! # Payload (element type [`ElemType::Bytes`], alignment 4, little endian)
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 4 | pool_count, u32, in `[1, MAX_POOLS]` |
//! | 4 | 4 | tensor_count, u32 |
//! | 8 | 4 * pool_count | each pool's capacity, u32 |
//! | 8 + 4 * pool_count | 28 * tensor_count | one record per tensor |
//!
//! Tensor record (28 bytes):
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0  | 4 | offset in its pool, u32 |
//! | 4  | 4 | size in bytes, u32 |
//! | 8  | 4 | first step, u32 |
//! | 12 | 4 | last step, u32 |
//! | 16 | 4 | in-place input tensor index, u32 (`0xFFFF_FFFF` = none) |
//! | 20 | 4 | weight, u32 |
//! | 24 | 1 | log2 of the alignment, `< 32` |
//! | 25 | 1 | pool the tensor is placed in |
//! | 26 | 1 | preferred pool |
//! | 27 | 1 | flags: bit 0 persistent; other bits zero |
//!
//! The payload length must be exactly `8 + 4 * pool_count + 28 * tensor_count`. Everything
//! else (lifetimes, pools, alignment, in-place rules, overlaps, capacities) is the business of
//! [`memory_plan::verify`], which [`PlanSection::decode`] runs.

use memory_plan::{verify, Placement, Pool, Problem, Tensor, MAX_POOLS};

use super::format::{read_u32, write_u32, ElemType, SectionKind};
use crate::error::{Error, Result};

/// Bytes of one tensor record.
pub const RECORD_LEN: usize = 28;
/// Bytes before the pool capacities.
const PREFIX_LEN: usize = 8;
/// The in-place field's "none".
const NO_INPUT: u32 = u32::MAX;
/// Flag bit: persistent.
const FLAG_PERSISTENT: u8 = 1;

/// The element type the plan section is written with.
pub const PLAN_ELEM: ElemType = ElemType::Bytes;
/// The alignment the plan section is written with.
pub const PLAN_ALIGN: usize = 4;

const KIND: u32 = SectionKind::MemoryPlan as u32;

fn malformed(what: &'static str) -> Error {
    Error::BlobSection { kind: KIND, what }
}

/// Bytes of the payload for `tensors` tensors and `pools` pools.
pub fn encoded_len(tensors: usize, pools: usize) -> Result<usize> {
    let overflow = Error::SizeOverflow("memory plan section");
    tensors
        .checked_mul(RECORD_LEN)
        .and_then(|t| pools.checked_mul(4).and_then(|p| p.checked_add(t)))
        .and_then(|n| n.checked_add(PREFIX_LEN))
        .ok_or(overflow)
}

/// Encodes a plan into `out` (at least [`encoded_len`] bytes) after checking it with
/// [`memory_plan::verify`] (an invalid plan is never written); returns the length.
pub fn encode(problem: &Problem<'_>, placements: &[Placement], out: &mut [u8]) -> Result<usize> {
    verify(problem, placements).map_err(Error::BlobPlan)?;
    let len = encoded_len(problem.tensors.len(), problem.pools.len())?;
    let out_len = out.len();
    let out = out.get_mut(..len).ok_or(Error::BufferLength {
        what: "memory plan section",
        expected: len,
        actual: out_len,
    })?;
    let fit = |v: usize, what| u32::try_from(v).map_err(|_| Error::SizeOverflow(what));
    let short = Error::SizeOverflow("memory plan section");
    write_u32(out, 0, fit(problem.pools.len(), "pool count")?).ok_or(short)?;
    write_u32(out, 4, fit(problem.tensors.len(), "tensor count")?).ok_or(short)?;
    for (p, pool) in problem.pools.iter().enumerate() {
        write_u32(
            out,
            PREFIX_LEN + 4 * p,
            fit(pool.capacity, "pool capacity")?,
        )
        .ok_or(short)?;
    }
    let records = PREFIX_LEN + 4 * problem.pools.len();
    for (i, (t, pl)) in problem.tensors.iter().zip(placements).enumerate() {
        let at = records + i * RECORD_LEN;
        let r = &mut out[at..at + RECORD_LEN];
        let in_place = match t.in_place_of {
            Some(j) => fit(j, "in-place index")?,
            None => NO_INPUT,
        };
        let words = [
            fit(pl.offset, "tensor offset")?,
            fit(t.size, "tensor size")?,
            t.first,
            t.last,
            in_place,
            t.weight,
        ];
        for (k, w) in words.iter().enumerate() {
            write_u32(r, 4 * k, *w).ok_or(short)?;
        }
        // verify checked: align is a power of two (log2 < usize::BITS), pools < MAX_POOLS.
        r[24] = t.align.trailing_zeros() as u8;
        r[25] = u8::try_from(pl.pool).map_err(|_| short)?;
        r[26] = u8::try_from(t.pool).map_err(|_| short)?;
        r[27] = if t.persistent { FLAG_PERSISTENT } else { 0 };
    }
    Ok(len)
}

/// A memory-plan payload whose counts and length are checked.
#[derive(Debug, Clone, Copy)]
pub struct PlanSection<'a> {
    bytes: &'a [u8],
    pools: usize,
    tensors: usize,
}

/// A decoded plan that [`memory_plan::verify`] accepted.
#[derive(Debug, Clone, Copy)]
pub struct LoadedPlan<'s> {
    pools: [Pool; MAX_POOLS],
    pool_count: usize,
    tensors: &'s [Tensor],
    placements: &'s [Placement],
}

impl<'a> PlanSection<'a> {
    /// Checks the counts and the exact length of a payload.
    pub fn parse(bytes: &'a [u8]) -> Result<Self> {
        let pools = read_u32(bytes, 0).ok_or(malformed("plan shorter than its counts"))?;
        let tensors = read_u32(bytes, 4).ok_or(malformed("plan shorter than its counts"))?;
        let pools = usize::try_from(pools).map_err(|_| malformed("pool count"))?;
        let tensors = usize::try_from(tensors).map_err(|_| malformed("tensor count"))?;
        if pools == 0 || pools > MAX_POOLS {
            return Err(malformed("pool count not in [1, 8]"));
        }
        if encoded_len(tensors, pools)? != bytes.len() {
            return Err(malformed("plan length does not match its counts"));
        }
        Ok(Self {
            bytes,
            pools,
            tensors,
        })
    }

    /// Tensors in the plan (the storage [`PlanSection::decode`] needs).
    pub fn tensor_count(&self) -> usize {
        self.tensors
    }

    /// Pools in the plan.
    pub fn pool_count(&self) -> usize {
        self.pools
    }

    /// Decodes into the first [`PlanSection::tensor_count`] entries of `tensors` and
    /// `placements`, then runs [`memory_plan::verify`]. Storage too short is
    /// [`Error::BufferLength`]; a rejected plan [`Error::BlobPlan`].
    pub fn decode<'s>(
        &self,
        tensors: &'s mut [Tensor],
        placements: &'s mut [Placement],
    ) -> Result<LoadedPlan<'s>> {
        let n = self.tensors;
        let storage = tensors.len().min(placements.len());
        if storage < n {
            return Err(Error::BufferLength {
                what: "memory plan storage (tensors and placements)",
                expected: n,
                actual: storage,
            });
        }
        let mut pools = [Pool { capacity: 0 }; MAX_POOLS];
        for (p, pool) in pools.iter_mut().enumerate().take(self.pools) {
            let cap = read_u32(self.bytes, PREFIX_LEN + 4 * p).ok_or(malformed("pools"))?;
            pool.capacity = usize::try_from(cap).map_err(|_| malformed("pool capacity"))?;
        }
        let records = PREFIX_LEN + 4 * self.pools;
        let tensors = &mut tensors[..n];
        let placements = &mut placements[..n];
        for (i, (t, pl)) in tensors.iter_mut().zip(placements.iter_mut()).enumerate() {
            let at = records + i * RECORD_LEN;
            let r = self
                .bytes
                .get(at..at + RECORD_LEN)
                .ok_or(malformed("tensor record"))?;
            let w = |k: usize| read_u32(r, 4 * k).ok_or(malformed("tensor record"));
            let us = |v: u32| usize::try_from(v).map_err(|_| malformed("field exceeds usize"));
            let log2 = u32::from(r[24]);
            if log2 >= usize::BITS.min(32) {
                return Err(malformed("alignment exponent too large"));
            }
            if r[27] & !FLAG_PERSISTENT != 0 {
                return Err(malformed("unknown tensor flag bits"));
            }
            let in_place = w(4)?;
            *t = Tensor {
                size: us(w(1)?)?,
                align: 1usize << log2,
                first: w(2)?,
                last: w(3)?,
                persistent: r[27] & FLAG_PERSISTENT != 0,
                pool: usize::from(r[26]),
                weight: w(5)?,
                in_place_of: if in_place == NO_INPUT {
                    None
                } else {
                    Some(us(in_place)?)
                },
            };
            *pl = Placement {
                offset: us(w(0)?)?,
                pool: usize::from(r[25]),
            };
        }
        let tensors: &'s [Tensor] = tensors;
        let placements: &'s [Placement] = placements;
        let problem = Problem {
            tensors,
            pools: &pools[..self.pools],
        };
        verify(&problem, placements).map_err(Error::BlobPlan)?;
        Ok(LoadedPlan {
            pools,
            pool_count: self.pools,
            tensors,
            placements,
        })
    }
}

impl<'s> LoadedPlan<'s> {
    /// The planning problem (tensors and pools).
    pub fn problem(&self) -> Problem<'_> {
        Problem {
            tensors: self.tensors,
            pools: &self.pools[..self.pool_count],
        }
    }

    /// Where each tensor lives.
    pub fn placements(&self) -> &'s [Placement] {
        self.placements
    }

    /// The pools as planned.
    pub fn pools(&self) -> &[Pool] {
        &self.pools[..self.pool_count]
    }

    /// Bytes pool `p` must provide: the highest end of a tensor placed in it (0 for an empty
    /// or absent pool). Never above the pool's capacity (verified on load).
    pub fn pool_bytes(&self, p: usize) -> usize {
        self.tensors
            .iter()
            .zip(self.placements)
            .filter(|(_, pl)| pl.pool == p)
            // offset + size <= capacity was verified, so the sum does not overflow.
            .map(|(t, pl)| pl.offset.saturating_add(t.size))
            .max()
            .unwrap_or(0)
    }

    /// Alignment the base of pool `p` must have: the largest alignment of a tensor placed in
    /// it (1 for an empty pool).
    pub fn pool_align(&self, p: usize) -> usize {
        self.tensors
            .iter()
            .zip(self.placements)
            .filter(|(_, pl)| pl.pool == p)
            .map(|(t, _)| t.align)
            .max()
            .unwrap_or(1)
    }

    /// Bytes the whole arena needs: the sum over pools of [`LoadedPlan::pool_bytes`]
    /// (`memory_plan`'s `arena_bytes`), checked.
    pub fn required_arena_bytes(&self) -> Result<usize> {
        (0..self.pool_count).try_fold(0usize, |acc, p| {
            acc.checked_add(self.pool_bytes(p))
                .ok_or(Error::SizeOverflow("arena bytes"))
        })
    }

    /// Largest alignment any pool base needs.
    pub fn required_arena_align(&self) -> usize {
        (0..self.pool_count)
            .map(|p| self.pool_align(p))
            .max()
            .unwrap_or(1)
    }

    /// Bytes of the persistent tensors (the temporal history kept across frames).
    pub fn persistent_bytes(&self) -> Result<usize> {
        self.tensors
            .iter()
            .filter(|t| t.persistent)
            .try_fold(0usize, |acc, t| acc.checked_add(t.size))
            .ok_or(Error::SizeOverflow("persistent bytes"))
    }
}

impl<'a> super::Blob<'a> {
    /// Decodes and verifies the blob's memory plan into caller storage (see
    /// [`PlanSection::decode`]); [`Error::BlobMissingSection`] when the blob has none.
    pub fn memory_plan<'s>(
        &self,
        tensors: &'s mut [Tensor],
        placements: &'s mut [Placement],
    ) -> Result<LoadedPlan<'s>> {
        let section = self.require(SectionKind::MemoryPlan)?;
        if section.elem() != PLAN_ELEM {
            return Err(malformed("element type is not bytes"));
        }
        PlanSection::parse(section.bytes())?.decode(tensors, placements)
    }
}
