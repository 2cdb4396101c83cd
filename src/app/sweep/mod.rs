//! `clmarl sweep EXPERIMENT.toml`: the runs of an experiment as independent
//! `clmarl train` processes, `--jobs` at a time, each in its own run directory.
//!
//! Finished runs (an `end` event in their `events.jsonl`) are skipped, interrupted
//! ones resume from their latest checkpoint, and a failed run is reported with its log
//! without stopping the others. `--list` prints the plan as commands and `--index I`
//! runs one entry, which is all a batch scheduler's job array needs (docs/results.md).

pub mod execution;
pub mod extend;
pub mod plan;

use anyhow::{Context, Result, bail};
use plan::{Experiment, PlannedRun};
use serde::Serialize;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

#[derive(Debug, clap::Args)]
pub struct SweepArgs {
    /// The experiment file (see experiments/).
    pub file: PathBuf,
    /// Where the run directories go (default sweeps/NAME, or sweeps/NAME-full).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Runs at a time, 1 or more (default: one per core).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=4096))]
    pub jobs: Option<u64>,
    /// Use the experiment's [full] budget (the paper's steps and seeds).
    #[arg(long)]
    pub full: bool,
    /// Print the plan, one `INDEX RUN_ID COMMAND` line per run, and exit.
    #[arg(long)]
    pub list: bool,
    /// Run only this entry of the plan (for a batch scheduler's job array).
    #[arg(long)]
    pub index: Option<usize>,
    /// Show what would be run, skipped or resumed, and exit.
    #[arg(long)]
    pub dry_run: bool,
    /// Serve each run's Rerun stream (`clmarl train --serve`): run INDEX of the plan on
    /// PORT + INDEX of HOST, so that a job array's element always serves on the same
    /// port; each run's URL is in its RUN_DIR/serve.json.
    #[arg(long, value_name = "HOST:PORT")]
    pub serve: Option<std::net::SocketAddr>,
    /// How the runs this invocation starts execute on this machine, after the
    /// experiment's [set]: learner_threads, device, fused_kernels, packed_sequences,
    /// save_every_cycles or save_every_secs (e.g. `--set learner_threads=2` where one run
    /// has the machine to itself). Each run's config.toml records it; a run that resumes
    /// keeps its own.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<execution::ExecutionSet>,
    /// Start each run from the finished run at the same place in SCREEN (another
    /// sweep's output, of a shorter budget) instead of from step 0, where the two differ
    /// in nothing but t_max and how they execute: the screen's run is copied and goes on
    /// as a run given this budget from the start would (its `extend` event says how);
    /// SCREEN is never written. Runs SCREEN lacks start from step 0.
    #[arg(long, value_name = "SCREEN")]
    pub extend_from: Option<PathBuf>,
}

/// One run this invocation may start: where it serves and where it begins.
#[derive(Debug, Clone)]
struct Job {
    run: PlannedRun,
    serve: Option<std::net::SocketAddr>,
    start: extend::Start,
}

/// Where run `index` of a sweep served from `base` serves: the port `index` above.
fn served_at(base: std::net::SocketAddr, index: usize) -> Result<std::net::SocketAddr> {
    let port = u16::try_from(usize::from(base.port()) + index)
        .ok()
        .filter(|&p| p != 0)
        .with_context(|| {
            format!("--serve {base}: run {index} would need a port above 65535; choose a lower first port")
        })?;
    Ok(std::net::SocketAddr::new(base.ip(), port))
}

/// Where a run directory stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum RunState {
    Missing,
    Finished,
    /// Has a checkpoint to resume from.
    Resumable,
    /// Started but holds no checkpoint yet.
    Incomplete,
}

/// Read a run directory's state from its files. A run is finished when an `end` event
/// reached its `t_max` (an interrupted run also writes `end`, at fewer steps; one whose
/// `end` line was cut resumes, reaches `t_max` at once and writes it again).
pub fn run_state(dir: &Path) -> RunState {
    if !dir.exists() {
        return RunState::Missing;
    }
    let t_max = std::fs::read_to_string(dir.join("config.toml"))
        .ok()
        .and_then(|t| toml::from_str::<toml::Table>(&t).ok())
        .and_then(|c| c.get("t_max").and_then(|v| v.as_integer()))
        .map(|v| v as u64);
    let ended = std::fs::read_to_string(dir.join("events.jsonl"))
        .map(|text| {
            text.lines().any(|l| {
                serde_json::from_str::<serde_json::Value>(l).is_ok_and(|v| {
                    v["kind"] == "end"
                        && t_max.is_some_and(|t| v["env_steps"].as_u64().is_some_and(|s| s >= t))
                })
            })
        })
        .unwrap_or(false);
    if ended {
        RunState::Finished
    } else if dir.join("checkpoints").join("latest").exists() {
        RunState::Resumable
    } else {
        RunState::Incomplete
    }
}

/// What happened to one run in this invocation.
#[derive(Debug, Clone, Serialize)]
pub struct Outcome {
    pub index: usize,
    pub id: String,
    /// finished, skipped (finished before), failed or interrupted.
    pub status: &'static str,
    pub exit_code: Option<i32>,
    pub seconds: f64,
    pub log: PathBuf,
}

/// Check every run's config before anything starts: an unknown map, method or key, or a
/// bad value, is an error that names the run.
fn validate(runs: &[PlannedRun]) -> Result<()> {
    let mut seen = std::collections::BTreeSet::new();
    for r in runs {
        let key = (&r.map, &r.method, &r.preset, &r.sets);
        if !seen.insert(key) {
            continue;
        }
        r.config()
            .with_context(|| format!("run {} is not valid", r.id))?;
    }
    Ok(())
}

fn log_path(out: &Path, run: &PlannedRun) -> PathBuf {
    out.join("logs")
        .join(format!("{}.log", run.id.replace('/', "__")))
}

/// The command line (after our own executable) that starts or resumes a run; with
/// `serve`, the run serves its stream there.
fn command_for(
    run: &PlannedRun,
    dir: &Path,
    state: RunState,
    serve: Option<std::net::SocketAddr>,
) -> Vec<String> {
    let mut a = vec![
        "--threads".into(),
        "1".into(),
        "--interop-threads".into(),
        "1".into(),
    ];
    if state == RunState::Resumable {
        a.extend(
            [
                "train",
                "--resume",
                &dir.to_string_lossy(),
                "--headless",
                "--quiet",
            ]
            .map(String::from),
        );
    } else {
        a.extend(run.train_args(&dir.to_string_lossy()));
    }
    if let Some(addr) = serve {
        a.extend(["--serve".to_string(), addr.to_string()]);
    }
    a
}

/// Runs that share the machine train with one learner thread each, unless the
/// experiment or `--set` names `learner_threads`: on two cores two runs of one thread
/// finish as many env steps an hour as one run of two (docs/training.md), and two runs
/// of two threads would contend for the cores.
fn one_learner_thread_each(mut runs: Vec<PlannedRun>, jobs: usize) -> Vec<PlannedRun> {
    let named = |r: &PlannedRun| {
        r.sets
            .iter()
            .any(|s| crate::app::train_cmd::sets_key(s, "learner_threads"))
    };
    if jobs < 2 || runs.len() < 2 {
        return runs;
    }
    let mut set = 0;
    for r in runs.iter_mut().filter(|r| !named(r)) {
        r.sets.push("learner_threads=1".into());
        set += 1;
    }
    if set > 0 {
        eprintln!(
            "note: {jobs} runs at a time, so {set} run(s) train with one learner thread each (learner_threads = 1; an experiment's [set] or --set chooses otherwise)"
        );
    }
    runs
}

fn tail(path: &Path, lines: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

pub fn sweep(args: &SweepArgs) -> Result<ExitCode> {
    let text = std::fs::read_to_string(&args.file)
        .with_context(|| format!("cannot read the experiment file {}", args.file.display()))?;
    let exp = Experiment::parse(&text).with_context(|| format!("in {}", args.file.display()))?;
    let mut runs = plan::plan(&exp, args.full)?;
    for r in &mut runs {
        r.sets.extend(args.set.iter().map(ToString::to_string));
    }
    validate(&runs)?;
    let out = args.out.clone().unwrap_or_else(|| {
        PathBuf::from("sweeps").join(if args.full {
            format!("{}-full", exp.name)
        } else {
            exp.name.clone()
        })
    });
    let exe = std::env::current_exe().context("finding our own executable")?;
    if args.list {
        for r in &runs {
            let dir = out.join(&r.id);
            let serve = args.serve.map(|b| served_at(b, r.index)).transpose()?;
            let cmd = command_for(r, &dir, RunState::Missing, serve);
            println!(
                "{}\t{}\t{} {}",
                r.index,
                r.id,
                exe.display(),
                shell_words(&cmd)
            );
        }
        return Ok(ExitCode::SUCCESS);
    }
    let selected: Vec<PlannedRun> = match args.index {
        Some(i) if i >= runs.len() => bail!(
            "--index {i} is out of range: the plan of '{}' has {} runs (0..={})",
            exp.name,
            runs.len(),
            runs.len() - 1
        ),
        Some(i) => vec![runs[i].clone()],
        None => runs.clone(),
    };
    // Where each run begins, every screen run checked before anything starts.
    let starts: Vec<extend::Start> = selected
        .iter()
        .map(|r| match &args.extend_from {
            Some(screen) if run_state(&out.join(&r.id)) == RunState::Missing => {
                extend::start_of(r, screen)
            }
            _ => Ok(extend::Start::Fresh),
        })
        .collect::<Result<_>>()?;
    if args.dry_run {
        for (r, start) in selected.iter().zip(&starts) {
            let from = match start {
                extend::Start::Extend { from, .. } => format!(" (extends {})", from.display()),
                extend::Start::Fresh => String::new(),
            };
            println!(
                "{:>4} {:<11?} {}{from}",
                r.index,
                run_state(&out.join(&r.id)),
                r.id
            );
        }
        return Ok(ExitCode::SUCCESS);
    }
    let jobs = args
        .jobs
        .map(|j| j as usize)
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1);
    let selected = one_learner_thread_each(selected, jobs);
    if !args.set.is_empty() {
        let resuming = selected
            .iter()
            .filter(|r| run_state(&out.join(&r.id)) == RunState::Resumable)
            .count();
        if resuming > 0 {
            eprintln!(
                "note: {resuming} run(s) resume with their own config.toml; --set applies to the runs this sweep starts"
            );
        }
    }
    // Every port is checked to exist before any run starts.
    let serve: Vec<Option<std::net::SocketAddr>> = selected
        .iter()
        .map(|r| args.serve.map(|b| served_at(b, r.index)).transpose())
        .collect::<Result<_>>()?;
    let selected: Vec<Job> = selected
        .into_iter()
        .zip(serve)
        .zip(starts)
        .map(|((run, serve), start)| Job { run, serve, start })
        .collect();
    std::fs::create_dir_all(out.join("logs"))
        .with_context(|| format!("cannot create {}", out.display()))?;
    std::fs::write(out.join("experiment.toml"), &text)?;
    eprintln!(
        "sweep '{}': {} runs ({} selected), {} at a time, in {}",
        exp.name,
        runs.len(),
        selected.len(),
        jobs,
        out.display()
    );
    let outcomes = execute(&exe, &out, selected, jobs)?;
    let status_path = out.join(match args.index {
        Some(i) => format!("status-{i}.json"),
        None => "status.json".into(),
    });
    std::fs::write(&status_path, serde_json::to_string_pretty(&outcomes)?)?;
    let count = |s: &str| outcomes.iter().filter(|o| o.status == s).count();
    eprintln!(
        "sweep '{}': {} finished now, {} finished before, {} interrupted, {} failed; status in {}",
        exp.name,
        count("finished"),
        count("skipped"),
        count("interrupted"),
        count("failed"),
        status_path.display()
    );
    for o in outcomes.iter().filter(|o| o.status == "failed") {
        eprintln!(
            "  failed: {} (exit {:?}), log {}",
            o.id,
            o.exit_code,
            o.log.display()
        );
    }
    if count("interrupted") > 0 {
        eprintln!("  run the same command again to resume the interrupted runs");
    }
    Ok(if count("failed") > 0 || count("interrupted") > 0 {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    })
}

fn shell_words(args: &[String]) -> String {
    args.iter()
        .map(|a| {
            if a.chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_./=:+,".contains(c))
            {
                a.clone()
            } else {
                format!("'{}'", a.replace('\'', "'\\''"))
            }
        })
        .collect::<Vec<_>>()
        .join(" ")
}

/// Run the selected runs on `jobs` worker threads, each waiting on one child process.
/// Ctrl-C / SIGTERM stops launching and forwards SIGTERM to the children, which
/// checkpoint and exit; the next invocation resumes them.
fn execute(exe: &Path, out: &Path, selected: Vec<Job>, jobs: usize) -> Result<Vec<Outcome>> {
    let stop = Arc::new(AtomicBool::new(false));
    let children: Arc<Mutex<Vec<u32>>> = Arc::default();
    {
        let (stop, children) = (stop.clone(), children.clone());
        let _ = ctrlc::set_handler(move || {
            stop.store(true, Ordering::SeqCst);
            for &pid in children.lock().expect("child list").iter() {
                // SAFETY: kill(2) with a pid we started; at worst the process is gone.
                unsafe {
                    libc::kill(pid as i32, libc::SIGTERM);
                }
            }
            eprintln!("sweep: stopping; the runs in progress checkpoint and exit");
        });
    }
    let total = selected.len();
    let (tx, rx) = crossbeam::channel::unbounded::<Job>();
    for r in selected {
        tx.send(r).expect("queue");
    }
    drop(tx);
    let (done_tx, done_rx) = crossbeam::channel::unbounded::<Outcome>();
    let mut outcomes = vec![];
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            let (rx, done_tx, stop, children) =
                (rx.clone(), done_tx.clone(), stop.clone(), children.clone());
            scope.spawn(move || {
                while let Ok(job) = rx.recv() {
                    if stop.load(Ordering::SeqCst) {
                        let log = log_path(out, &job.run);
                        let _ = done_tx.send(Outcome {
                            index: job.run.index,
                            id: job.run.id.clone(),
                            status: "interrupted",
                            exit_code: None,
                            seconds: 0.0,
                            log,
                        });
                        continue;
                    }
                    let _ = done_tx.send(run_one(exe, out, &job, &children));
                }
            });
        }
        drop(done_tx);
        for (k, o) in done_rx.iter().enumerate() {
            match o.status {
                "failed" => eprintln!(
                    "[{}/{total}] FAILED {} (exit {:?}) after {:.0} s; log {}:\n{}",
                    k + 1,
                    o.id,
                    o.exit_code,
                    o.seconds,
                    o.log.display(),
                    tail(&o.log, 12)
                ),
                s => eprintln!("[{}/{total}] {s} {} ({:.0} s)", k + 1, o.id, o.seconds),
            }
            outcomes.push(o);
        }
    });
    outcomes.sort_by_key(|o| o.index);
    Ok(outcomes)
}

fn run_one(exe: &Path, out: &Path, job: &Job, children: &Mutex<Vec<u32>>) -> Outcome {
    let (run, serve) = (&job.run, job.serve);
    let dir = out.join(&run.id);
    let log = log_path(out, run);
    let started = Instant::now();
    let outcome = |status, exit_code| Outcome {
        index: run.index,
        id: run.id.clone(),
        status,
        exit_code,
        seconds: started.elapsed().as_secs_f64(),
        log: log.clone(),
    };
    let mut state = run_state(&dir);
    if state == RunState::Finished {
        return outcome("skipped", None);
    }
    if state == RunState::Incomplete {
        // Started but never checkpointed: keep what it wrote, start again beside it.
        let stamp = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        let aside = dir.with_file_name(format!(
            "{}.incomplete-{stamp}",
            dir.file_name()
                .map_or("run".into(), |n| n.to_string_lossy())
        ));
        if std::fs::rename(&dir, &aside).is_err() {
            return outcome("failed", None);
        }
        state = RunState::Missing;
    }
    if let (RunState::Missing, extend::Start::Extend { from, t_max }) = (state, &job.start) {
        let copied = dir
            .parent()
            .map_or(Ok(()), std::fs::create_dir_all)
            .map_err(anyhow::Error::from)
            .and_then(|()| extend::copy_run(from, &dir, *t_max));
        if let Err(e) = copied {
            let _ = std::fs::write(&log, format!("could not copy the screen's run: {e:#}\n"));
            return outcome("failed", None);
        }
        state = RunState::Resumable;
    }
    let spawn = || -> std::io::Result<std::process::Child> {
        if let Some(parent) = dir.parent() {
            std::fs::create_dir_all(parent)?;
        }
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log)?;
        Command::new(exe)
            .args(command_for(run, &dir, state, serve))
            .stdin(Stdio::null())
            .stdout(file.try_clone()?)
            .stderr(file)
            .spawn()
    };
    let mut child = match spawn() {
        Ok(c) => c,
        Err(e) => {
            let _ = std::fs::write(&log, format!("could not start the run: {e}\n"));
            return outcome("failed", None);
        }
    };
    children.lock().expect("child list").push(child.id());
    let status = child.wait();
    children
        .lock()
        .expect("child list")
        .retain(|&p| p != child.id());
    let code = status.as_ref().ok().and_then(|s| s.code());
    if let Some(signal) = status.as_ref().ok().and_then(|s| s.signal()) {
        // The run could write nothing itself: its log says what ended it.
        let line = format!("{}\n", signal_words(signal));
        let _ = std::fs::OpenOptions::new()
            .append(true)
            .open(&log)
            .and_then(|mut f| std::io::Write::write_all(&mut f, line.as_bytes()));
    }
    let interrupted = code == Some(i32::from(crate::app::train_cmd::EXIT_INTERRUPTED));
    match (status.map(|s| s.success()), run_state(&dir)) {
        (Ok(true), RunState::Finished) => outcome("finished", code),
        (Ok(true), _) => outcome("interrupted", code),
        _ if interrupted => outcome("interrupted", code),
        _ => outcome("failed", code),
    }
}

/// A run a signal ended, in words for its log: SIGKILL is what the kernel's
/// out-of-memory killer sends, and it leaves the run no moment to say so.
fn signal_words(signal: i32) -> String {
    let name = match signal {
        libc::SIGKILL => "SIGKILL",
        libc::SIGTERM => "SIGTERM",
        libc::SIGINT => "SIGINT",
        libc::SIGSEGV => "SIGSEGV",
        libc::SIGABRT => "SIGABRT",
        libc::SIGBUS => "SIGBUS",
        _ => "a signal",
    };
    let why = if signal == libc::SIGKILL {
        ": the kernel's out-of-memory killer sends it when the machine's memory runs out (`dmesg | grep -i oom` says whether it did); the run resumes from its last checkpoint when the sweep runs again, best with fewer runs beside it (a run's replay buffer grows to its full `buffer_size` of episodes)"
    } else {
        ""
    };
    format!("the run was ended by signal {signal} ({name}){why}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_ended_by_a_signal_is_said_in_words() {
        use std::os::unix::process::ExitStatusExt;
        let killed = Command::new("sh")
            .args(["-c", "kill -9 $$"])
            .status()
            .unwrap();
        let said = signal_words(killed.signal().unwrap());
        assert!(
            said.starts_with("the run was ended by signal 9 (SIGKILL)"),
            "{said}"
        );
        assert!(said.contains("out-of-memory"), "{said}");
        assert_eq!(
            signal_words(libc::SIGSEGV),
            "the run was ended by signal 11 (SIGSEGV)"
        );
    }

    #[test]
    fn run_state_reads_the_run_directory() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("run");
        assert_eq!(run_state(&dir), RunState::Missing);
        std::fs::create_dir_all(dir.join("checkpoints")).unwrap();
        std::fs::write(dir.join("config.toml"), "map = \"3m\"\nt_max = 1000\n").unwrap();
        std::fs::write(dir.join("events.jsonl"), "{\"kind\":\"resume\"}\n").unwrap();
        assert_eq!(run_state(&dir), RunState::Incomplete);
        std::fs::write(dir.join("checkpoints/latest"), "cycle_000010").unwrap();
        assert_eq!(run_state(&dir), RunState::Resumable);
        // Interrupted: the run ends short of t_max.
        let stopped =
            "{\"kind\":\"stop\",\"env_steps\":400}\n{\"kind\":\"end\",\"env_steps\":400}\n";
        std::fs::write(dir.join("events.jsonl"), stopped).unwrap();
        assert_eq!(run_state(&dir), RunState::Resumable);
        let done =
            format!("{stopped}{{\"kind\":\"resume\"}}\n{{\"kind\":\"end\",\"env_steps\":1003}}\n");
        std::fs::write(dir.join("events.jsonl"), done).unwrap();
        assert_eq!(run_state(&dir), RunState::Finished);
    }

    #[test]
    fn a_served_sweep_gives_each_run_its_own_port() {
        let base: std::net::SocketAddr = "127.0.0.1:9876".parse().unwrap();
        assert_eq!(served_at(base, 0).unwrap(), base);
        assert_eq!(served_at(base, 7).unwrap().port(), 9883);
        let high: std::net::SocketAddr = "127.0.0.1:65530".parse().unwrap();
        let err = served_at(high, 9).unwrap_err().to_string();
        assert!(err.contains("above 65535"), "{err}");
    }

    #[test]
    fn runs_sharing_the_machine_get_one_learner_thread_unless_named() {
        let exp = Experiment::parse(
            "name = \"t\"\nmaps = [\"3m\"]\nmethods = [\"qmix\", \"vdn\"]\nseeds = [1]\nsteps = 1000\n",
        )
        .unwrap();
        let threads = |runs: &[PlannedRun]| -> Vec<Vec<String>> {
            runs.iter()
                .map(|r| {
                    r.sets
                        .iter()
                        .filter(|s| s.starts_with("learner_threads"))
                        .cloned()
                        .collect()
                })
                .collect()
        };
        let runs = plan::plan(&exp, false).unwrap();
        let one = vec!["learner_threads=1".to_string()];
        let none: Vec<String> = vec![];
        assert_eq!(
            threads(&one_learner_thread_each(runs.clone(), 2)),
            [one.clone(), one]
        );
        // One at a time, or one run: the machine is its own.
        assert_eq!(
            threads(&one_learner_thread_each(runs.clone(), 1)),
            [none.clone(), none.clone()]
        );
        assert_eq!(
            threads(&one_learner_thread_each(runs[..1].to_vec(), 2)),
            [none]
        );
        // Named (in the experiment's [set] or by --set): kept as it is.
        let mut named = runs;
        named[0].sets.push("learner_threads=2".into());
        let got = threads(&one_learner_thread_each(named, 2));
        assert_eq!(got[0], ["learner_threads=2"]);
        assert_eq!(got[1], ["learner_threads=1"]);
    }

    #[test]
    fn commands_quote_what_a_shell_would_split() {
        let words = ["train", "--set", "a b", "it's"].map(String::from);
        assert_eq!(shell_words(&words), "train --set 'a b' 'it'\\''s'");
    }
}
