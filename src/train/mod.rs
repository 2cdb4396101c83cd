//! Training: one folder per kind of code, each importing only the ones listed before it.
//!
//! - `curriculum`: FlexDiff, the schedules, the study and the counterfactual replay of a
//!   rule; pure, no tensors.
//! - `kernels`: the fused CPU kernels (GEMM, exp/sigmoid/tanh, the agent network, CGRPA)
//!   on plain slices; pure, no tensors.
//! - `config`: the layered training config (presets, run files, `--set`).
//! - `learn`: tensors: networks, mixers, CGRPA's terms, optimisers, the replay buffer and
//!   the learner.
//! - `run`: the training loop and its I/O: acting, checkpoints, metrics, telemetry.

pub mod config;
pub mod curriculum;
pub mod kernels;
pub mod learn;
pub mod run;
