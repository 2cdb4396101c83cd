//! The arena: a StarCraft-free, SMAC-compatible micromanagement simulator.
//!
//! Pure and deterministic: no tensors, threads or I/O. `maps` and `units` are data,
//! `features` is SMAC's featurisation as a pure function (`features_v2` SMACv2's), `world` the units and orders
//! that `sim` (the environment) and `opponent` share, `mechanics` which of SC2's fight
//! mechanics it plays, `opponent` and `difficulty` the
//! scripted enemy and its ten levels (`ladder_grade`
//! checks a ladder against learned policies' win rates), `policy` the
//! scripted agents used for calibration.

pub mod calibrate;
pub mod conformance;
pub mod difficulty;
pub mod features;
pub mod features_v2;
pub mod ladder_grade;
pub mod maps;
pub mod mechanics;
pub mod opponent;
pub mod policy;
pub mod sim;
pub mod smacv2_options;
pub mod units;
pub mod world;

pub use difficulty::{Difficulty, Ladder, parse_levels};
pub use maps::{MapSpec, map_by_name};
pub use sim::{ActionError, Env, EnvConfig, EnvInfo, StepResult};
