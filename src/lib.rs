//! clmarl: CL-MARL (FlexDiff curriculum + CGRPA on QMIX) in a SMAC-compatible arena,
//! with Rerun telemetry and an egui dashboard.
//!
//! - [`arena`]: the simulator (pure, no tensors/threads/I/O; from `crates/core`).
//! - [`train`]: learners, FlexDiff, CGRPA, the training loop (tensors live here).
//! - [`viz`]: Rerun logging and recordings (Rerun calls live here).
//! - [`app`]: the CLI front and the dashboard (egui lives here).

pub mod app;
pub use clmarl_core::arena;
pub mod panics;
pub mod train;
pub mod viz;
