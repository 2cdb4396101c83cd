//! The CLI front and the dashboard. egui stays in this module.

mod archive_cmd;
pub mod arena_cmds;
pub mod bench;
pub mod bench_serve;
pub mod cli;
pub mod control;
pub mod dashboard;
pub mod eval_cmd;
mod flexdiff_cmds;
mod info;
pub mod ladder_cmd;
pub mod priority;
pub mod replay_cmd;
pub mod report;
pub mod sweep;
pub mod train_cmd;

use bench::BenchWhat;
use clap::Parser;
use cli::{Cli, Command};
use std::process::ExitCode;

/// Entry point of the `clmarl` binary.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    if !matches!(cli.command, Command::Train(_) | Command::Sweep(_)) {
        quiet_on_closed_pipe();
    }
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("warn")).init();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// `clmarl replay RUN --list | head` ends quietly, as Unix tools do, instead of panicking
/// on the closed pipe. Training keeps Rust's default: a closed pipe must not kill a run.
fn quiet_on_closed_pipe() {
    #[cfg(unix)]
    // SAFETY: restores the default disposition of one signal before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    let threads = crate::train::learn::torch_env::Threads {
        intra_op: cli.threads,
        inter_op: cli.interop_threads,
    };
    crate::train::learn::torch_env::configure(threads);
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
            BenchWhat::Serve(args) => bench_serve::serve(&args),
        },
        Command::Train(args) => train_cmd::train(&args, threads),
        Command::Eval(args) => eval_cmd::eval(&args, threads),
        Command::GradeLadder(args) => ladder_cmd::grade_ladder(&args),
        Command::Replay(args) => replay_cmd::replay(&args),
        Command::RecordSamples { out } => replay_cmd::record_samples(&out),
        Command::Control {
            run_dir,
            command,
            json,
        } => control_cmd(&run_dir, &command, json),
        Command::Dashboard { run_dir } => {
            if !crate::viz::viewer::has_display() {
                anyhow::bail!(
                    "no display (DISPLAY/WAYLAND_DISPLAY unset): the dashboard needs one; `clmarl control {} status` reports the run's state without",
                    run_dir.display()
                );
            }
            dashboard::attach_window(&run_dir)?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Sweep(args) => sweep::sweep(&args),
        Command::Report(args) => report::report(&args),
        Command::Archive(args) => archive_cmd::archive(&args),
        Command::FlexdiffStudy { seeds, json } => flexdiff_cmds::study(seeds, json),
        Command::FlexdiffCounterfactual(args) => flexdiff_cmds::counterfactual(&args),
    }
}

/// `clmarl control RUN_DIR COMMAND...`: one request, the reply in words (or JSON).
fn control_cmd(
    run_dir: &std::path::Path,
    words: &[String],
    json: bool,
) -> anyhow::Result<ExitCode> {
    let ask = control::protocol::from_words(words).map_err(anyhow::Error::msg)?;
    let reply = control::client::ask(run_dir, ask)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&reply)?);
    } else if let (true, Some(s)) = (reply.message == "status", &reply.state) {
        println!(
            "{}: env step {}, episode {}, difficulty {}{}, epsilon {:.3}",
            if s.paused { "paused" } else { "training" },
            s.t_env,
            s.episodes,
            s.difficulty,
            if s.pinned { " (pinned)" } else { "" },
            s.epsilon
        );
    } else {
        println!("{}", reply.message);
    }
    Ok(if reply.ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}
