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
    Calibrate(CalibrateArgs),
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
        what: BenchWhat,
    },
    /// Train agents (CL-MARL, QMIX, VDN, IQL).
    Train(Box<TrainArgs>),
    /// Evaluate a saved model greedily.
    Eval(EvalArgs),
    /// Evaluate listed checkpoints at every level of a ladder and check that it grades
    /// them (docs/arena.md); exit status 1 when a check fails.
    GradeLadder(GradeLadderArgs),
    /// Open a recording: list its battles, and show it in the viewer where possible.
    Replay(ReplayArgs),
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

#[derive(Debug, Args)]
pub struct CalibrateArgs {
    #[arg(long)]
    pub map: String,
    /// The ladder of levels: v6 (the default: level 7 with the agents' or the enemy's
    /// shots landing twice on a share of shots, and no stalemates below 7;
    /// docs/arena.md), v5 (v6 with bigger steps above 7), v4 (v5 with stalemates), v3
    /// (v4 with a bigger last step), v2 (a draft) or v1.
    #[arg(long, default_value_t = crate::arena::Ladder::default())]
    pub ladder: crate::arena::Ladder,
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
    /// Milliseconds per QMIX (and CGRPA) training step and acting latency.
    Learner(BenchLearnerArgs),
    /// Wall-time cost of recording one evaluation battle per cycle, and file sizes.
    Telemetry(BenchTelemetryArgs),
    /// The agent kernel's matrix products: the project's GEMM (its register-blocked
    /// AVX-512 / AVX2 path where it takes the shape) against matrixmultiply's packed sgemm
    /// and libtorch's addmm (MKL), one thread, microseconds and GFLOP/s per shape.
    Gemm(BenchGemmArgs),
    /// What watching costs a run: env steps per second plain, and with --serve while an
    /// attached dashboard and a stream reader follow it.
    Serve(super::bench_serve::BenchServeArgs),
}

#[derive(Debug, Args)]
pub struct BenchGemmArgs {
    /// Seconds of repetitions per shape and path.
    #[arg(long, default_value_t = 0.5)]
    pub seconds: f64,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct BenchTelemetryArgs {
    /// Env steps of each 3m run (MMM2 runs a fifth as many); 10 evaluation cycles each.
    #[arg(long, default_value_t = 20_000)]
    pub steps: u64,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct BenchLearnerArgs {
    /// Map shapes (default: 3m, 5m_vs_6m, MMM2).
    #[arg(long, value_delimiter = ',')]
    pub maps: Vec<String>,
    /// Methods to time on the same batches.
    #[arg(long, value_delimiter = ',', default_value = "qmix,qmix+cgrpa")]
    pub methods: Vec<String>,
    /// Timed training steps per map and method (the figure is their median).
    #[arg(long, default_value_t = 20)]
    pub steps: usize,
    /// Rounds over all maps and methods in turn; each figure keeps its fastest round.
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
    #[arg(long)]
    pub json: bool,
    /// Run every figure in this process (by default each runs in a child process, so
    /// that its peak memory is its own).
    #[arg(long)]
    pub in_process: bool,
    /// Threads of a training step (the config's `learner_threads`: 2 splits the batch).
    #[arg(long, default_value_t = 2)]
    pub learner_threads: usize,
    /// Env steps of the whole-run figure (a real training run of QMIX at level 7, with
    /// its evaluations); 0 skips it.
    #[arg(long, default_value_t = 20_000)]
    pub run_steps: u64,
    /// Time libtorch's composed ops and autograd (the reference) instead of the fused CPU
    /// kernels for the agent network and CGRPA (the config's `fused_kernels = false`).
    #[arg(long)]
    pub unfused: bool,
    /// Time libtorch's ops and the fused kernels side by side in this run (each map and
    /// method both ways), with the ratios; figures from different machines are read as
    /// such ratios.
    #[arg(long, conflicts_with = "unfused")]
    pub compare: bool,
    /// Run the fused agent kernel on the batch padded to its longest episode instead of
    /// each episode's own steps (the config's `packed_sequences = false`); with
    /// full-length episodes only the whole-run and `--played` figures change.
    #[arg(long)]
    pub padded: bool,
    /// Time the training steps on batches of episodes played in the arena (an untrained
    /// network, epsilon 1, level 7: ragged lengths, dead agents, the actions really
    /// available) instead of full-length synthetic episodes with every agent alive and
    /// every action available (the worst case for the counterfactual baseline).
    #[arg(long)]
    pub played: bool,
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
    /// Map name (`clmarl maps` lists them) [default: 3m, or the config file's].
    #[arg(long)]
    pub map: Option<String>,
    /// The method [default: cl-marl]. qmix, vdn, iql: level 7 throughout, no CGRPA.
    /// qmix+flexdiff: the curriculum alone; qmix+cgrpa: CGRPA alone. cl-marl: the
    /// project's calibrated FlexDiff rule and CGRPA without the policy-gradient term.
    /// cl-marl-paper: the paper as written (its FlexDiff rule with the zeta gate, CGRPA as
    /// Algorithm 2: the policy-gradient term and the target network's argmax).
    /// cl-marl-ref: the authors' public FlexDiff and CGRPA on this pymarl backbone.
    #[arg(long)]
    pub method: Option<String>,
    /// Total env steps (t_max) [default: 2050000, pymarl's; 300000 with --demo].
    #[arg(long)]
    pub steps: Option<u64>,
    /// Seed of the run's networks, exploration and episodes, 0..=2^63-1 (the largest a
    /// TOML config holds) [default: 0].
    #[arg(long, value_parser = clap::value_parser!(u64).range(0..=i64::MAX as u64))]
    pub seed: Option<u64>,
    /// Hyperparameter preset: pymarl (default) or pymarl2.
    #[arg(long, default_value = "pymarl")]
    pub preset: String,
    /// A TOML config file (pymarl's names); fields not in it keep the preset's values.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override any config field, e.g. --set lr=0.001 --set flexdiff.window=15.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Run directory (default runs/MAP/METHOD/seedS-TIMESTAMP).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Continue the run in this directory from its newest complete checkpoint. With
    /// --set, the run's config changes from here on (e.g. --set lr=0.0001 after a NaN;
    /// written to its config.toml and said in its events); map and method stay.
    #[arg(long, conflicts_with_all = ["map", "method", "steps", "seed", "config", "run_dir", "init_from"])]
    pub resume: Option<PathBuf>,
    /// Start a run that stopped before its first checkpoint again from step 0 (with
    /// --resume RUN_DIR, or --run-dir RUN_DIR and a new config); its files are kept in
    /// RUN_DIR/aborted-TIMESTAMP/.
    #[arg(long)]
    pub restart: bool,
    /// Start from the model of this checkpoint (RUN/checkpoints/cycle_N, or a run
    /// directory's latest), e.g. to train a level-7 policy further at level 8 with
    /// `--set schedule=fixed:8`; recorded in the run's config as `init_from`.
    #[arg(long)]
    pub init_from: Option<PathBuf>,
    /// Pin the training difficulty (1..10) from the start.
    #[arg(long)]
    pub pin_difficulty: Option<crate::arena::Difficulty>,
    /// Never open the dashboard.
    #[arg(long)]
    pub headless: bool,
    /// Record telemetry and battles to this .rrd file (default RUN_DIR/recording.rrd; a
    /// resumed run records to the next part, RUN_DIR/recording-001.rrd, ...). An existing
    /// file is never overwritten without --replace-rrd.
    #[arg(long)]
    pub rrd: Option<PathBuf>,
    /// Let --rrd overwrite an existing file.
    #[arg(long, requires = "rrd")]
    pub replace_rrd: bool,
    /// Do not write a recording file.
    #[arg(long, conflicts_with = "rrd")]
    pub no_rrd: bool,
    /// Start a new recording file every N evaluation cycles (N >= 1).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub rrd_rollover: Option<u64>,
    /// Which evaluation battles to record: none, every, every:K (the first test battle of
    /// every K-th cycle), current (the first battle at the current training level).
    #[arg(long, default_value = "every:5")]
    pub record_battles: crate::viz::sink::BattleSelection,
    /// Stream live to a Rerun viewer that this run starts (needs a display).
    #[arg(long)]
    pub spawn_viewer: bool,
    /// One window: the Rerun viewer in process with the dashboard beside it (needs a
    /// build with `--features embedded-viewer`).
    #[arg(long)]
    pub embedded_viewer: bool,
    /// Open the dashboard without starting a Rerun viewer beside it.
    #[arg(long)]
    pub no_viewer: bool,
    /// How many times a second the dashboard redraws on its own (input redraws at once).
    /// Default: 10 with a GPU, 2 where OpenGL is software-rendered (llvmpipe), whose
    /// drawing takes the CPU from training.
    #[arg(long)]
    pub ui_fps: Option<f64>,
    /// Nice value of the dashboard and the viewer it starts (0..=19; 0 = the trainer's
    /// priority): where drawing runs on the CPU it then takes mostly idle time.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(i32).range(0..=19))]
    pub ui_nice: i32,
    /// Measure the panel's cost: after 15 s, alternate S seconds of drawing and of not
    /// drawing, and print the trainer's speed in each at the end (scripts/dashboard-ab.sh).
    #[arg(long, hide = true)]
    pub ui_ab_secs: Option<f64>,
    /// Stream live to a running Rerun viewer at HOST:PORT (or a rerun+http:// URL).
    #[arg(long)]
    pub connect: Option<String>,
    /// Serve the run's Rerun stream with Rerun's gRPC server at HOST:PORT (default
    /// 127.0.0.1:9876): a viewer started later, `rerun rerun+http://HOST:PORT/proxy`, gets
    /// the whole history (within --serve-memory). The URL is printed and written to
    /// RUN_DIR/serve.json. Loopback by default: the stream has no password, so reach it
    /// from elsewhere through an SSH tunnel, or bind 0.0.0.0 on a trusted network.
    #[arg(long, value_name = "HOST:PORT", num_args = 0..=1, default_missing_value = "127.0.0.1:9876")]
    pub serve: Option<std::net::SocketAddr>,
    /// Also serve Rerun's web viewer on PORT (default 9090, on --serve's interface), its
    /// page already pointed at the stream; implies --serve.
    #[arg(long, value_name = "PORT", num_args = 0..=1, default_missing_value = "9090")]
    pub serve_web: Option<u16>,
    /// How much history the served stream keeps, e.g. 1GiB, 200MB or 10% (of RAM); past
    /// it the earliest data goes first, the map and the layout stay.
    #[arg(long, value_name = "LIMIT", default_value = crate::viz::serve::DEFAULT_MEMORY, value_parser = memory_limit)]
    pub serve_memory: rerun::MemoryLimit,
    /// No per-cycle lines or progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Where the learner runs: cpu (the default; the fused kernels) or cuda[:N]
    /// (libtorch's ops on GPU N; README, "On a GPU"). With --resume, where this part of
    /// the run trains (its config keeps where it started).
    #[arg(long)]
    pub device: Option<crate::train::config::device::DeviceSpec>,
    /// Settings where the curriculum acts within minutes, for a first look (`make run`):
    /// a test every 2000 env steps with 8 episodes, a FlexDiff window of 4 cycles,
    /// 300000 env steps unless --steps; --set still overrides each.
    #[arg(long)]
    pub demo: bool,
}

#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// A recording (.rrd), or a run directory (all parts of its recording, in order).
    pub file: PathBuf,
    /// Only list the battles; never open a window.
    #[arg(long)]
    pub list: bool,
    /// Write a closed copy (FILE.repaired.rrd, with Rerun's end-of-stream footer) of
    /// each recording that a killed writer left open or that is damaged, holding every
    /// message that decodes; the original is kept.
    #[arg(long)]
    pub repair: bool,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct GradeLadderArgs {
    /// A policies file: `[[policy]]` tables with `checkpoint` (relative to the file),
    /// `early` (true for a run's first checkpoint with a level-7 test win rate of
    /// 0.2-0.5) and an optional `note` (results/ladder-policies.toml).
    pub file: PathBuf,
    #[arg(long, default_value_t = crate::arena::Ladder::default())]
    pub ladder: crate::arena::Ladder,
    #[arg(long, default_value_t = 128, value_parser = clap::value_parser!(u32).range(1..=1_000_000))]
    pub episodes: u32,
    #[arg(long, default_value_t = 12345)]
    pub seed: u64,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// A checkpoint directory (RUN/checkpoints/cycle_N) or a run directory (its latest).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// The level or levels to evaluate at: 7, 6-8, 1,7,10 or all. Each level gets the
    /// same episode seeds, so a level's numbers do not depend on which others are listed.
    #[arg(long, default_value = "7", value_parser = level_list)]
    pub difficulty: LevelList,
    #[arg(long, default_value_t = 32, value_parser = clap::value_parser!(u32).range(1..=1_000_000))]
    pub episodes: u32,
    /// The ladder to play the levels on (default: the run's own; level 7 is the same on
    /// every ladder, so a policy trained at 7 can be graded on any).
    #[arg(long)]
    pub ladder: Option<crate::arena::Ladder>,
    #[arg(long, default_value_t = 12345)]
    pub seed: u64,
    /// One JSON object (one level) or an array of them (several).
    #[arg(long)]
    pub json: bool,
}

fn memory_limit(s: &str) -> Result<rerun::MemoryLimit, String> {
    rerun::MemoryLimit::parse(s)
}

/// `clmarl eval --difficulty`'s levels, parsed and checked by the arena.
#[derive(Debug, Clone)]
pub struct LevelList(pub Vec<crate::arena::Difficulty>);

pub fn level_list(s: &str) -> Result<LevelList, String> {
    crate::arena::parse_levels(s).map(LevelList)
}
