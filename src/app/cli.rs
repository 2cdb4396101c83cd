//! Command-line interface (clap).

use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;

#[derive(Debug, Parser)]
#[command(
    name = "clmarl",
    version,
    about = "CL-MARL: curriculum QMIX agents in a SMAC-compatible arena"
)]
pub struct Cli {
    /// libtorch intra-op threads (1 is fastest for QMIX-sized networks on 2 cores).
    #[arg(long, global = true, default_value_t = 1)]
    pub threads: i32,
    /// libtorch inter-op threads.
    #[arg(long, global = true, default_value_t = 1)]
    pub interop_threads: i32,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Versions, thread settings and devices of this build.
    Info {
        #[arg(long)]
        json: bool,
    },
    /// List the arena's maps with their SMAC shapes.
    Maps {
        #[arg(long)]
        json: bool,
    },
    /// Play scripted agents against every difficulty level and print win rates.
    Calibrate(CalibrateArgs),
    /// Featurise SMAC ground-truth vectors with the arena and compare.
    Conformance {
        /// A file in the format of shared/vectors/smac_featurisation.json.
        file: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Benchmarks (they print figures; they never fail on speed).
    Bench {
        #[command(subcommand)]
        what: BenchWhat,
    },
    /// Train agents (CL-MARL, QMIX, VDN, IQL).
    Train(TrainArgs),
}

#[derive(Debug, Args)]
pub struct CalibrateArgs {
    #[arg(long)]
    pub map: String,
    /// Episodes per level and policy.
    #[arg(long, default_value_t = 200)]
    pub episodes: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Subcommand)]
pub enum BenchWhat {
    /// Env steps per second with obs, state and available actions every step.
    Arena(BenchArenaArgs),
}

#[derive(Debug, Args)]
pub struct BenchArenaArgs {
    /// Maps to run (default: 3m, 2s3z, MMM2, 27m_vs_30m, 2c_vs_64zg).
    #[arg(long, value_delimiter = ',')]
    pub maps: Vec<String>,
    /// Seconds per map.
    #[arg(long, default_value_t = 3.0)]
    pub seconds: f64,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct TrainArgs {
    #[arg(long, default_value = "3m")]
    pub map: String,
    #[arg(long, default_value = "cl-marl")]
    pub method: String,
    #[arg(long)]
    pub steps: Option<u64>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long)]
    pub headless: bool,
}
