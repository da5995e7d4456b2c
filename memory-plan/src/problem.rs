//! The planning problem (tensors, lifetimes, pools), its result (placements) and the one error
//! type of the crate.
//!
//! Steps are indices into the schedule: a tensor is *live* at every step `s` with
//! `first <= s <= last` (both inclusive), where `first` is the step that writes it and `last`
//! the last step that reads it. A persistent tensor is live at every step (and across frames).

use core::fmt;

/// Most pools a problem may have (the report keeps one [`PoolUsage`](crate::PoolUsage) per
/// pool in a fixed array, so that no allocation is needed).
pub const MAX_POOLS: usize = 8;

/// One tensor to place.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Tensor {
    /// Size in bytes (zero-size tensors are allowed; they occupy no byte).
    pub size: usize,
    /// Required alignment of the offset in bytes: a power of two.
    pub align: usize,
    /// First step at which the tensor is live (the step that writes it).
    pub first: u32,
    /// Last step at which the tensor is live (the last step that reads it), `>= first`.
    pub last: u32,
    /// Live for the whole schedule and across frames (`first`/`last` are ignored): never shares
    /// a byte with any other tensor.
    pub persistent: bool,
    /// Preferred pool: the fastest pool (lowest index) the tensor may go to. The planner may
    /// move it to a slower pool (higher index) when the preferred one is full, never to a faster.
    pub pool: usize,
    /// Benefit of a fast pool (for example the access count); with several pools the fast pool
    /// is filled in order of `weight / size`, highest first. Zero means no preference.
    pub weight: u32,
    /// `Some(i)`: this tensor is the output of an elementwise op whose step is the last use of
    /// input tensor `i`, and the op may write its output over that input (same size, element
    /// `k` written after element `k` is read). The planner may then give both the same offset.
    pub in_place_of: Option<usize>,
}

impl Tensor {
    /// A transient tensor of `size` bytes, alignment `align`, live from step `first` to step
    /// `last`, preferring pool 0, weight 0, no in-place input.
    pub const fn new(size: usize, align: usize, first: u32, last: u32) -> Self {
        Self {
            size,
            align,
            first,
            last,
            persistent: false,
            pool: 0,
            weight: 0,
            in_place_of: None,
        }
    }

    /// A persistent tensor (live for the whole schedule).
    pub const fn persistent(size: usize, align: usize) -> Self {
        let mut t = Self::new(size, align, 0, 0);
        t.persistent = true;
        t
    }

    /// The same tensor with preferred pool `pool`.
    pub const fn in_pool(mut self, pool: usize) -> Self {
        self.pool = pool;
        self
    }

    /// The same tensor with benefit weight `weight`.
    pub const fn with_weight(mut self, weight: u32) -> Self {
        self.weight = weight;
        self
    }

    /// The same tensor, declared as an in-place output over input tensor `input`.
    pub const fn overwriting(mut self, input: usize) -> Self {
        self.in_place_of = Some(input);
        self
    }

    /// First live step, `0` for a persistent tensor.
    pub const fn live_from(&self) -> u32 {
        if self.persistent {
            0
        } else {
            self.first
        }
    }

    /// Last live step, `u32::MAX` for a persistent tensor.
    pub const fn live_to(&self) -> u32 {
        if self.persistent {
            u32::MAX
        } else {
            self.last
        }
    }

    /// True when both tensors occupy bytes and are live at a common step.
    pub const fn conflicts_with(&self, other: &Tensor) -> bool {
        self.size > 0
            && other.size > 0
            && self.live_from() <= other.live_to()
            && other.live_from() <= self.live_to()
    }
}

/// A memory pool (for example fast SRAM or external RAM). Pools are listed fastest first.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Pool {
    /// Capacity in bytes. The pool's base address must be aligned to the largest tensor
    /// alignment (offsets are relative to it).
    pub capacity: usize,
}

/// Where one tensor lives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Placement {
    /// Byte offset from the pool's base.
    pub offset: usize,
    /// Index of the pool.
    pub pool: usize,
}

/// A planning problem: the tensors of one schedule and the pools they may use. Both live in
/// slices the caller owns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Problem<'a> {
    /// The tensors; a tensor's index in this slice is its name in results and errors.
    pub tensors: &'a [Tensor],
    /// The pools, fastest first (at least one, at most [`MAX_POOLS`]).
    pub pools: &'a [Pool],
}

/// Why an in-place declaration is rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum InPlaceRule {
    /// The input index is out of range or the tensor names itself.
    NoSuchInput,
    /// Output and input differ in size.
    SizeDiffers,
    /// The output's first step is not the input's last step.
    NotLastUse,
    /// One of the two is persistent (a persistent tensor is never overwritten nor shared).
    Persistent,
    /// Two outputs declare the same input.
    InputClaimedTwice,
    /// The tensor is both an in-place output and an in-place input at one single step (a
    /// tensor written and never read after its own step cannot be overwritten in place).
    ChainAtOneStep,
}

/// Everything that can go wrong: a malformed problem, storage too small, a problem that does
/// not fit its pools, or a plan that [`verify`](fn@crate::verify) rejects.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum Error {
    /// The problem has no pool.
    NoPools,
    /// More pools than [`MAX_POOLS`].
    TooManyPools {
        /// Pools given.
        pools: usize,
    },
    /// A tensor's alignment is zero or not a power of two.
    BadAlignment {
        /// The tensor.
        tensor: usize,
    },
    /// A transient tensor's `first` step is after its `last`.
    BadLifetime {
        /// The tensor.
        tensor: usize,
    },
    /// A tensor prefers a pool that does not exist.
    BadPool {
        /// The tensor.
        tensor: usize,
    },
    /// A tensor's in-place declaration breaks a rule.
    BadInPlace {
        /// The output tensor that declares it.
        tensor: usize,
        /// Which rule.
        rule: InPlaceRule,
    },
    /// The placement slice does not have one entry per tensor.
    PlacementLength {
        /// Tensors in the problem.
        expected: usize,
        /// Entries given.
        actual: usize,
    },
    /// The scratch slice is shorter than [`scratch_len`](crate::scratch_len) requires.
    ScratchTooSmall {
        /// Words required.
        needed: usize,
        /// Words given.
        actual: usize,
    },
    /// Size or offset arithmetic overflows `usize`.
    Overflow,
    /// The tensors left for a pool need more bytes than it has.
    DoesNotFit {
        /// The pool.
        pool: usize,
        /// Bytes the best plan found needs in that pool.
        needed: usize,
        /// Capacity of the pool.
        capacity: usize,
        /// `needed - capacity`: the bytes missing.
        missing: usize,
    },
    /// Two tensors live at a common step share a byte (and are not a declared in-place pair at
    /// the same offset).
    Overlap {
        /// Lower tensor index.
        a: usize,
        /// Higher tensor index.
        b: usize,
    },
    /// A tensor ends past its pool's capacity.
    OutOfPool {
        /// The tensor.
        tensor: usize,
        /// Its pool.
        pool: usize,
        /// Capacity of that pool.
        capacity: usize,
    },
    /// A tensor is placed in a pool that does not exist or is faster than its preferred pool.
    WrongPool {
        /// The tensor.
        tensor: usize,
        /// The pool it was placed in.
        pool: usize,
    },
    /// A schedule graph is malformed: bad `starts`, or an input index out of range or naming
    /// the op itself (`op` is the op count when `starts` is at fault).
    BadGraph {
        /// The op.
        op: usize,
    },
    /// An order is not a topological order of its graph (an op repeated, out of range, or
    /// before one of its inputs), or the graph has a cycle.
    BadSchedule {
        /// The step at fault.
        step: usize,
    },
    /// A tensor's offset is not a multiple of its alignment.
    Misaligned {
        /// The tensor.
        tensor: usize,
        /// Its offset.
        offset: usize,
        /// Its alignment.
        align: usize,
    },
}

/// Result with the crate's [`Error`].
pub type Result<T> = core::result::Result<T, Error>;

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Error::NoPools => write!(f, "the problem has no pool"),
            Error::TooManyPools { pools } => {
                write!(f, "{pools} pools, at most {MAX_POOLS} are supported")
            }
            Error::BadAlignment { tensor } => {
                write!(f, "tensor {tensor}: alignment is not a power of two")
            }
            Error::BadLifetime { tensor } => write!(f, "tensor {tensor}: first step after last"),
            Error::BadPool { tensor } => write!(f, "tensor {tensor}: no such pool"),
            Error::BadInPlace { tensor, rule } => {
                write!(
                    f,
                    "tensor {tensor}: invalid in-place declaration ({rule:?})"
                )
            }
            Error::PlacementLength { expected, actual } => {
                write!(f, "{actual} placements for {expected} tensors")
            }
            Error::ScratchTooSmall { needed, actual } => {
                write!(f, "scratch has {actual} words, {needed} needed")
            }
            Error::Overflow => write!(f, "size or offset arithmetic overflows"),
            Error::DoesNotFit {
                pool,
                needed,
                capacity,
                missing,
            } => write!(
                f,
                "pool {pool}: needs {needed} bytes, has {capacity}: {missing} bytes missing"
            ),
            Error::Overlap { a, b } => {
                write!(f, "tensors {a} and {b} are live together and share bytes")
            }
            Error::OutOfPool {
                tensor,
                pool,
                capacity,
            } => write!(
                f,
                "tensor {tensor} ends past pool {pool} ({capacity} bytes)"
            ),
            Error::WrongPool { tensor, pool } => {
                write!(f, "tensor {tensor} may not be placed in pool {pool}")
            }
            Error::BadGraph { op } => write!(f, "schedule graph malformed at op {op}"),
            Error::BadSchedule { step } => {
                write!(f, "order is not a topological order (step {step})")
            }
            Error::Misaligned {
                tensor,
                offset,
                align,
            } => write!(
                f,
                "tensor {tensor} at offset {offset} breaks its alignment {align}"
            ),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for Error {}

/// `value` rounded up to a multiple of `align` (a power of two), checked.
pub(crate) fn round_up(value: usize, align: usize) -> Result<usize> {
    let mask = align.checked_sub(1).ok_or(Error::Overflow)?;
    value
        .checked_add(mask)
        .map(|v| v & !mask)
        .ok_or(Error::Overflow)
}

impl Problem<'_> {
    /// Checks every rule a problem must follow; `O(n * d)` for `d` in-place declarations (each
    /// is compared with the tensors before it for [`InPlaceRule::InputClaimedTwice`]).
    pub fn validate(&self) -> Result<()> {
        self.validate_with(|i, input| {
            self.tensors[..i]
                .iter()
                .any(|other| other.in_place_of == Some(input))
        })
    }

    /// [`Problem::validate`] with the [`InPlaceRule::InputClaimedTwice`] test supplied:
    /// `claimed_before(i, input)` must say whether a tensor before `i` declares `input`. It is
    /// called in increasing `i`, once for each declaring tensor that passed every other rule,
    /// and only while all earlier tensors passed every rule; `input` is a valid tensor index.
    pub(crate) fn validate_with(
        &self,
        mut claimed_before: impl FnMut(usize, usize) -> bool,
    ) -> Result<()> {
        if self.pools.is_empty() {
            return Err(Error::NoPools);
        }
        if self.pools.len() > MAX_POOLS {
            return Err(Error::TooManyPools {
                pools: self.pools.len(),
            });
        }
        for (i, t) in self.tensors.iter().enumerate() {
            if !t.align.is_power_of_two() {
                return Err(Error::BadAlignment { tensor: i });
            }
            if !t.persistent && t.first > t.last {
                return Err(Error::BadLifetime { tensor: i });
            }
            if t.pool >= self.pools.len() {
                return Err(Error::BadPool { tensor: i });
            }
            if let Some(input) = t.in_place_of {
                let bad = |rule| Err(Error::BadInPlace { tensor: i, rule });
                let Some(src) = self.tensors.get(input).filter(|_| input != i) else {
                    return bad(InPlaceRule::NoSuchInput);
                };
                if src.size != t.size {
                    return bad(InPlaceRule::SizeDiffers);
                }
                if t.persistent || src.persistent {
                    return bad(InPlaceRule::Persistent);
                }
                if src.last != t.first {
                    return bad(InPlaceRule::NotLastUse);
                }
                if src.in_place_of.is_some() && src.first == src.last {
                    return bad(InPlaceRule::ChainAtOneStep);
                }
                if claimed_before(i, input) {
                    return bad(InPlaceRule::InputClaimedTwice);
                }
            }
        }
        Ok(())
    }

    /// Sum of all tensor sizes: the arena of a plan without any reuse.
    pub fn naive_bytes(&self) -> Result<usize> {
        self.tensors
            .iter()
            .try_fold(0usize, |acc, t| acc.checked_add(t.size))
            .ok_or(Error::Overflow)
    }

    /// True when tensors `a` and `b` are a declared in-place pair (either way round).
    pub fn in_place_pair(&self, a: usize, b: usize) -> bool {
        let declares = |out: usize, inp: usize| {
            self.tensors
                .get(out)
                .is_some_and(|t| t.in_place_of == Some(inp))
        };
        declares(a, b) || declares(b, a)
    }
}
