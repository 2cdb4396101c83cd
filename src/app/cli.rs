//! The command line (clap): the global flags and the subcommands, each of whose
//! arguments lives with its command's code (`train_cmd::TrainArgs`, ...); this file only
//! names them.

use clap::{Parser, Subcommand};
use std::path::PathBuf;

#[derive(Debug, Parser)]
#[command(
    name = "clmarl",
    version,
    about = "CL-MARL: curriculum QMIX agents in a SMAC-compatible arena"
)]
pub struct Cli {
    /// libtorch intra-op threads, 1..=1024 (1 is fastest for QMIX-sized networks on 2 cores).
    #[arg(long, global = true, default_value_t = 1, value_parser = clap::value_parser!(i32).range(1..=1024))]
    pub threads: i32,
    /// libtorch inter-op threads, 1..=1024.
    #[arg(long, global = true, default_value_t = 1, value_parser = clap::value_parser!(i32).range(1..=1024))]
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
    Calibrate(crate::app::arena_cmds::CalibrateArgs),
    /// Featurise SMAC ground-truth vectors with the arena and compare.
    Conformance {
        /// A file in the format of tests/data/smac_featurisation.json (SMAC's own outputs).
        file: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Benchmarks (they print figures; they never fail on speed).
    Bench {
        #[command(subcommand)]
        what: crate::app::bench::BenchWhat,
    },
    /// Train agents (CL-MARL, QMIX, VDN, IQL).
    Train(Box<crate::app::train_cmd::TrainArgs>),
    /// Evaluate a saved model greedily.
    Eval(crate::app::eval_cmd::EvalArgs),
    /// Evaluate listed checkpoints at every level of a ladder and check that it grades
    /// them (docs/arena.md); exit status 1 when a check fails.
    GradeLadder(crate::app::ladder_cmd::GradeLadderArgs),
    /// Open a recording: list its battles, and show it in the viewer where possible.
    Replay(crate::app::replay_cmd::ReplayArgs),
    /// Feed FlexDiff's presets synthetic evaluation streams and tabulate what they do.
    FlexdiffStudy {
        #[arg(long, default_value_t = 20)]
        seeds: usize,
        #[arg(long)]
        json: bool,
    },
    /// Another FlexDiff rule on a run's recorded evaluations: where would it first have
    /// moved the level differently? (`flexdiff-replay` is its old name.)
    #[command(alias = "flexdiff-replay")]
    FlexdiffCounterfactual(crate::app::flexdiff_cmds::CounterfactualArgs),
    /// Run an experiment file: maps x methods x grid x seeds as independent processes.
    Sweep(crate::app::sweep::SweepArgs),
    /// Copy finished runs' config, metrics and events (with --with-policy their last
    /// checkpoint without its replay buffer) to an archive such as results/runs/.
    Archive(crate::app::archive_cmd::ArchiveArgs),
    /// Aggregate run directories over seeds: markdown table, CSVs, PNG and SVG figures.
    Report(crate::app::report::ReportArgs),
    /// Send a command to a running run through its control endpoint: pause, resume,
    /// step-episode, step-cycle, pin LEVEL, release, record, checkpoint, stop, status.
    Control {
        /// The run's directory (where `clmarl train` wrote control.json).
        run_dir: PathBuf,
        /// The command and its argument, e.g. `pin 3`.
        #[arg(required = true, num_args = 1..)]
        command: Vec<String>,
        #[arg(long)]
        json: bool,
    },
    /// Open the dashboard on a run another process trains (its commands go through the
    /// run's control endpoint; closing the window leaves the run going), on a finished
    /// run (read-only), or on a sweep's output directory (every run's state, one opened
    /// on a click).
    Dashboard {
        /// A run directory, or a `clmarl sweep` output directory.
        run_dir: PathBuf,
    },
    /// Regenerate the sample recordings in recordings/.
    RecordSamples {
        #[arg(long, default_value = "recordings")]
        out: PathBuf,
    },
}
