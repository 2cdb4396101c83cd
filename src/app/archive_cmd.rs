//! `clmarl archive`: copy the small, report-ready part of finished runs (config,
//! metrics, events; a 1M-step run is ~100 KB) to a directory that outlives the machine,
//! e.g. `results/runs/`, and optionally free the finished runs' replay buffers. "Finished"
//! is the sweep's own rule (`sweep::run_state`), so the archive, the sweep and the
//! dashboard never disagree about a run.

use crate::app::sweep::{RunState, run_state};
use crate::train::run::checkpoint;
use anyhow::{Context, Result, bail};
use clap::Args;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Debug, Args)]
pub struct ArchiveArgs {
    /// A run directory, or any directory above runs (a sweep's output).
    pub src: PathBuf,
    /// Where the runs go, at the same paths relative to SRC.
    pub dest: PathBuf,
    /// Keep each run's last checkpoint without its replay buffer (about 1 MB), so that
    /// `clmarl report DEST --levels ...` and `clmarl eval` work from the archive.
    #[arg(long)]
    pub with_policy: bool,
    /// Once a finished run is archived, delete the replay buffer of its checkpoints in
    /// SRC (0.5-1 GB for an 8m_vs_9m run). Only for a run that will not be continued to
    /// a longer budget: `clmarl train --resume RUN --set t_max=N` and `clmarl sweep
    /// --extend-from` need it.
    #[arg(long)]
    pub drop_buffers: bool,
}

/// The files every archived run keeps.
const RUN_FILES: [&str; 3] = ["config.toml", "metrics.jsonl", "events.jsonl"];

/// What happened to one run directory under SRC.
#[derive(Debug, PartialEq)]
enum Outcome {
    Archived,
    /// Archived before, with the same metrics.
    AlreadyThere,
    Unfinished,
    /// DEST holds a different run at this path: left alone.
    Conflict,
    /// A file the archive would keep cannot be read back (why): nothing was copied.
    Damaged(String),
}

pub fn archive(args: &ArchiveArgs) -> Result<ExitCode> {
    if !args.src.is_dir() {
        bail!("{} is not a directory", args.src.display());
    }
    let runs = run_dirs(&args.src)?;
    if runs.is_empty() {
        bail!(
            "{} holds no run directory (one with config.toml and metrics.jsonl)",
            args.src.display()
        );
    }
    let (mut archived, mut unfinished, mut conflicts, mut damaged, mut freed) = (0, 0, 0, 0, 0u64);
    for run in &runs {
        let rel = run.strip_prefix(&args.src).expect("found under SRC");
        let to = args.dest.join(rel);
        let outcome = archive_one(run, &to, args.with_policy)
            .with_context(|| format!("archiving {}", run.display()))?;
        match outcome {
            Outcome::Archived | Outcome::AlreadyThere => {
                archived += usize::from(outcome == Outcome::Archived);
                if args.drop_buffers {
                    freed += drop_buffers(run)?;
                }
            }
            Outcome::Unfinished => {
                eprintln!("not finished, skipped: {}", run.display());
                unfinished += 1;
            }
            Outcome::Damaged(why) => {
                eprintln!(
                    "damaged, skipped (nothing copied): {}: {why}",
                    run.display()
                );
                damaged += 1;
            }
            Outcome::Conflict => {
                eprintln!(
                    "{} holds a different run (its metrics.jsonl differs): left as it is; \
                     archive into another directory, or remove it first to replace it",
                    to.display()
                );
                conflicts += 1;
            }
        }
    }
    println!(
        "archived {archived} run(s) into {} ({unfinished} unfinished skipped)",
        args.dest.display()
    );
    if args.drop_buffers {
        println!(
            "dropped finished runs' replay buffers: {:.1} MB freed",
            freed as f64 / 1e6
        );
    }
    if damaged > 0 {
        eprintln!(
            "{damaged} damaged run(s) not archived: repair or resume them (`clmarl train --resume RUN`), then archive again"
        );
    }
    if conflicts > 0 {
        eprintln!("{conflicts} run(s) not archived: the archive holds different runs there");
    }
    if damaged + conflicts > 0 {
        return Ok(ExitCode::FAILURE);
    }
    Ok(ExitCode::SUCCESS)
}

/// Run directories at or under `root` (config.toml and metrics.jsonl), sorted; not
/// inside checkpoints, logs, or a run set aside by a restart.
fn run_dirs(root: &Path) -> Result<Vec<PathBuf>> {
    let mut out = vec![];
    let mut todo = vec![root.to_path_buf()];
    while let Some(dir) = todo.pop() {
        if dir.join("config.toml").is_file() && dir.join("metrics.jsonl").is_file() {
            out.push(dir.clone());
        }
        let entries =
            std::fs::read_dir(&dir).with_context(|| format!("cannot read {}", dir.display()))?;
        for e in entries {
            let e = e.with_context(|| format!("cannot read {}", dir.display()))?;
            let name = e.file_name().to_string_lossy().into_owned();
            let set_aside = name.contains(".incomplete-") || name.starts_with("aborted-");
            if e.file_type()?.is_dir() && !set_aside && name != "checkpoints" && name != "logs" {
                todo.push(e.path());
            }
        }
    }
    out.sort();
    Ok(out)
}

/// Why a run's files cannot be archived as they are (read before anything is copied, so
/// a damaged run leaves no part-copy in DEST): its config, its metrics, and with
/// `--with-policy` its last checkpoint.
fn damage(run: &Path, with_policy: bool) -> Option<String> {
    if let Err(e) = crate::train::config::TrainConfig::of_run(run) {
        return Some(format!("{e:#}"));
    }
    if let Err(e) = crate::train::run::metrics::read_jsonl(&run.join("metrics.jsonl")) {
        return Some(format!("{e:#}"));
    }
    if with_policy && checkpoint::has_any(run) {
        let checked = checkpoint::latest(run).and_then(|c| checkpoint::verify(&c));
        if let Err(e) = checked {
            return Some(format!("{e:#}"));
        }
    }
    None
}

fn archive_one(run: &Path, to: &Path, with_policy: bool) -> Result<Outcome> {
    // Unfinished first: a run still training may be writing a checkpoint this moment,
    // and one caught half-written is not damage.
    if run_state(run) != RunState::Finished {
        return Ok(Outcome::Unfinished);
    }
    if let Some(why) = damage(run, with_policy) {
        return Ok(Outcome::Damaged(why));
    }
    let metrics = std::fs::read(run.join("metrics.jsonl"))?;
    if to.join("metrics.jsonl").exists() {
        let there = std::fs::read(to.join("metrics.jsonl"))?;
        if there != metrics {
            return Ok(Outcome::Conflict);
        }
    }
    let fresh = !to.join("metrics.jsonl").exists();
    std::fs::create_dir_all(to).with_context(|| format!("cannot create {}", to.display()))?;
    for f in RUN_FILES {
        let (src, dst) = (run.join(f), to.join(f));
        std::fs::copy(&src, &dst)
            .with_context(|| format!("cannot copy {} to {}", src.display(), dst.display()))?;
    }
    // A run another framework trained keeps that framework's own config beside ours.
    if let Ok(cfg) = crate::train::config::TrainConfig::of_run(run)
        && let Some(host) = cfg.host
        && matches!(
            Path::new(&host.config)
                .components()
                .collect::<Vec<_>>()
                .as_slice(),
            [std::path::Component::Normal(_)]
        )
        && run.join(&host.config).is_file()
    {
        std::fs::copy(run.join(&host.config), to.join(&host.config))
            .with_context(|| format!("cannot copy {}", run.join(&host.config).display()))?;
    }
    let mut policy_added = false;
    if with_policy && checkpoint::has_any(run) {
        let from = checkpoint::latest(run)?;
        let name = from.file_name().expect("a checkpoint's name").to_owned();
        let kept = checkpoint::checkpoints_dir(to);
        if !kept.join(&name).exists() {
            checkpoint::copy_policy(&from, &kept.join(&name))?;
            std::fs::write(kept.join("latest"), name.to_string_lossy().as_bytes())?;
            policy_added = true;
        }
    }
    Ok(if fresh || policy_added {
        Outcome::Archived
    } else {
        Outcome::AlreadyThere
    })
}

/// Free the replay buffers of a finished run's checkpoints (only the newest has one).
fn drop_buffers(run: &Path) -> Result<u64> {
    let dir = checkpoint::checkpoints_dir(run);
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return Ok(0);
    };
    let mut freed = 0;
    for e in entries.filter_map(|e| e.ok()) {
        if checkpoint::has_buffer(&e.path()) {
            freed += checkpoint::drop_buffer(&e.path())?;
        }
    }
    Ok(freed)
}
