//! clmarl's pure parts, in a crate of their own so that they build without the training
//! stack (tch, rerun, eframe): the Python package (`python/`) uses them, and the main
//! crate re-exports them (`clmarl::arena`, `clmarl::train::curriculum::flexdiff`).
//!
//! - [`arena`]: the simulator (pure, no tensors, threads or I/O).
//! - [`flexdiff`]: the FlexDiff rule, a pure function of the evaluations.
//! - [`stats`]: medians and quantiles.

pub mod arena;
pub mod flexdiff;
pub mod stats;
