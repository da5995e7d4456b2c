//! `memory-plan`: a `no_std`, allocation-free static arena planner.
//!
//! Given every tensor of a schedule (size, alignment, first and last step, persistent or not,
//! preferred pool, benefit weight, optional in-place input), [`plan`] gives each tensor an
//! offset in a pool before the first frame, so the arena size is known ahead of time, and
//! reports the plan against the lower bound of the schedule ([`lower_bound`]: the peak of live
//! bytes over steps), the greedy-by-size baseline and the naive sum of all sizes.
//!
//! * [`problem`]: tensors, lifetimes, pools, placements, the error type.
//! * [`greedy`]: greedy placement in a given order (the greedy-by-size baseline of Pisarchyk &
//!   Lee, and the lowest-offset rule the searches use).
//! * [`search`]: local search over the placement order and an exact branch and bound for small
//!   problems, with the proof that searching orders reaches the optimum.
//! * [`bound`]: the lower bound.
//! * [`verify`](mod@verify): the check a device runs on a loaded plan ([`verify()`], the
//!   `O(n^2)` reference, or [`verify_with_scratch`], `O(n log n)` in [`verify_scratch_len`]
//!   words of scratch, same result).
//! * [`schedule`]: reorders independent ops to lower the peak, and turns a graph and an order
//!   into the tensors of a problem.
//!
//! The problem, the result and the scratch are slices the caller owns ([`scratch_len`] says
//! how much scratch a problem needs); nothing allocates, nothing panics on any input, and the
//! same problem always gives the same plan.
//!
//! ```
//! use memory_plan::{plan, verify, scratch_len, Options, Placement, Pool, Problem, Tensor};
//! // A chain a -> b -> c where c may overwrite b (an elementwise op).
//! let tensors = [
//!     Tensor::new(64, 16, 0, 1),
//!     Tensor::new(32, 16, 1, 2),
//!     Tensor::new(32, 16, 2, 3).overwriting(1),
//! ];
//! let pools = [Pool { capacity: 1024 }];
//! let problem = Problem { tensors: &tensors, pools: &pools };
//! let mut out = [Placement::default(); 3];
//! let mut scratch = [0usize; scratch_len(3)];
//! let report = plan(&problem, &Options::default(), &mut out, &mut scratch).unwrap();
//! verify(&problem, &out).unwrap();
//! assert_eq!(report.arena_bytes, 96);
//! assert_eq!(report.lower_bound, 96);
//! assert_eq!(report.naive_bytes, 128);
//! ```
#![cfg_attr(not(any(test, feature = "std")), no_std)]
#![deny(missing_docs)]

pub mod bound;
pub mod greedy;
mod planner;
pub mod problem;
pub mod schedule;
pub mod search;
pub mod verify;
mod verify_sweep;

pub use bound::lower_bound;
pub use greedy::{GapRule, Order};
pub use planner::{plan, scratch_len, Options, PlanReport, PoolUsage, Strategy};
pub use problem::{Error, InPlaceRule, Placement, Pool, Problem, Result, Tensor, MAX_POOLS};
pub use verify::verify;
pub use verify_sweep::{verify_scratch_len, verify_with_scratch};
