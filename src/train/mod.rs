//! Learners, FlexDiff, CGRPA and the training loop. Tensors stay in this module.

pub mod agent_kernel;
pub mod buffer;
pub mod cgrpa;
pub mod cgrpa_kernel;
pub mod checkpoint;
pub mod config;
pub mod durable;
pub mod fastmath;
pub mod flexdiff;
pub mod flexdiff_replay;
pub mod flexdiff_study;
pub mod fused_cgrpa;
pub mod gemm;
pub mod learner;
pub mod metrics;
pub mod nets;
pub mod optim;
pub mod progress;
pub mod runner;
pub mod schedule;
pub mod simd;
pub mod stamp;
pub mod synthetic;
pub mod telemetry;
pub mod torch_env;
pub mod trainer;
