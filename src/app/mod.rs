//! The CLI front and the dashboard. egui stays in this module.

mod arena_cmds;
mod bench;
pub mod dashboard;
/// Helpers the tests and benchmarks share (synthetic batches).
pub mod bench_support {
    pub use super::bench::{synthetic_buffer, synthetic_buffer_with_lengths};
}
pub mod cli;
mod info;
pub mod priority;
mod replay_cmd;
pub mod report;
pub mod sweep;
mod train_cmd;

use clap::Parser;
use cli::{BenchWhat, Cli, Command};
use std::process::ExitCode;

/// Entry point of the `clmarl` binary.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("warn")).init();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    let threads = crate::train::torch_env::Threads {
        intra_op: cli.threads,
        inter_op: cli.interop_threads,
    };
    crate::train::torch_env::configure(threads);
    match cli.command {
        Command::Info { json } => info::run(threads, json),
        Command::Maps { json } => arena_cmds::maps(json),
        Command::Calibrate(args) => arena_cmds::calibrate(&args),
        Command::Conformance { file, json } => arena_cmds::conformance(&file, json),
        Command::Bench { what } => match what {
            BenchWhat::Arena(args) => bench::arena(&args),
            BenchWhat::Learner(args) => bench::learner(&args),
            BenchWhat::Telemetry(args) => bench::telemetry(&args),
            BenchWhat::Gemm(args) => bench::gemm(&args),
        },
        Command::Train(args) => train_cmd::train(&args, threads),
        Command::Eval(args) => train_cmd::eval(&args, threads),
        Command::Replay(args) => replay_cmd::replay(&args),
        Command::RecordSamples { out } => replay_cmd::record_samples(&out),
        Command::Sweep(args) => sweep::sweep(&args),
        Command::Report(args) => report::report(&args),
        Command::FlexdiffStudy { seeds, json } => {
            let rows = crate::train::flexdiff_study::table(seeds);
            if json {
                println!("{}", serde_json::to_string_pretty(&rows)?);
            } else {
                print_study(&rows);
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn print_study(rows: &[crate::train::flexdiff_study::StudyRow]) {
    let o = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.0}"));
    let two = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.2}"));
    println!(
        "| preset | stream | cycles | promotions | demotions | first promotion (median cycle) | demotion delay after collapse | switches / 1000 cycles | max m_t | final d | reaches 7 at | share above the ceiling | level-7 test, last 100 cycles |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for r in rows {
        println!(
            "| {} | {:?} | {} | {:.2} | {:.2} | {} | {} | {:.2} | {:.3} | {:.1} | {} | {} | {} |",
            r.preset,
            r.stream,
            r.cycles,
            r.promotions_mean,
            r.demotions_mean,
            o(r.first_promotion_median),
            o(r.demotion_delay_median),
            r.switches_per_1000,
            r.max_momentum,
            r.final_difficulty_mean,
            o(r.reach7_median),
            two(r.above_ceiling_share),
            two(r.test7_late),
        );
    }
}
