//! The curriculum: which level to train at next. Pure functions of the evaluations,
//! no tensors, so rules can be studied, replayed and tested on synthetic streams.

pub mod counterfactual;
pub mod flexdiff;
pub mod schedule;
pub mod study;
