//! A training run and its I/O: the trainer's loop, acting in the arena, checkpoints
//! written so that a kill loses nothing, metrics, telemetry and progress.

pub mod buffer_file;
pub mod buffer_log;
pub mod build_id;
pub mod checkpoint;
pub mod durable;
pub mod eval_episode;
pub mod extend;
pub mod host_id;
pub mod metrics;
pub mod progress;
pub mod runner;
pub mod stamp;
pub mod state;
pub mod telemetry;
pub mod timing;
pub mod trainer;
