//! The curriculum: which level to train at next. Pure functions of the evaluations,
//! no tensors, so rules can be studied, replayed and tested on synthetic streams.

pub mod counterfactual;
/// The rule itself lives in `crates/core` (with the arena), so that it builds without
/// the training stack; re-exported here, where the curriculum uses it.
pub use clmarl_core::flexdiff;
pub mod schedule;
pub mod study;
