//! wayguard-eval: everything that judges the pipeline: episode rollouts and their summaries,
//! interval statistics (Wilson, exact Poisson, normal means), and throughput benchmarks.
//!
//! It may depend on every stage crate (today only `wayguard-sim`); no stage depends on it.

pub mod bench;
pub mod rollout;
pub mod stats;
