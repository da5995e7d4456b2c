//! The scenes' generator: [`SplitMix64`] from the workspace's `quadbev-rng` (one definition
//! for scenes, synthetic weights and test data), reproducible from a seed on every platform.
//! Kept as a path of its own so that `scene::rng::SplitMix64` keeps naming the scenes' stream.

pub use quadbev_rng::SplitMix64;
