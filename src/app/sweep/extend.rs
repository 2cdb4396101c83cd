//! `clmarl sweep --extend-from SCREEN`: a longer experiment's runs start from the
//! finished runs of a shorter one (a screen) at the same place, copied, and continue as
//! the longer runs would (the trainer's `extend`), so a screen's steps are not paid
//! twice. Only a run that differs from the screen's in nothing but its budget (and how
//! it executes: threads, device, checkpoint rhythm) is continued; the screen's
//! directory is never written.

use super::execution::ExecutionKey;
use super::plan::PlannedRun;
use super::{RunState, run_state};
use crate::train::config::{TrainConfig, changes_except};
use crate::train::run::checkpoint;
use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};

/// Where a run this sweep starts begins.
#[derive(Debug, Clone, PartialEq)]
pub enum Start {
    /// From step 0 (the screen has no run at its place).
    Fresh,
    /// From a copy of the screen's finished run, continued to this run's budget.
    Extend { from: PathBuf, t_max: u64 },
}

/// Where `run` starts, given the screen's sweep directory: an error when the screen's
/// run there is unfinished or is another experiment (so that nothing starts from step
/// 0 by mistake, nor continues a run it is not).
pub fn start_of(run: &PlannedRun, screen: &Path) -> Result<Start> {
    let from = screen.join(&run.id);
    match run_state(&from) {
        RunState::Missing => return Ok(Start::Fresh),
        RunState::Finished => {}
        RunState::Resumable | RunState::Incomplete => bail!(
            "run {}: the screen's run {} has not finished: finish it first (its sweep resumes it), or leave --extend-from out to start this run from step 0",
            run.id,
            from.display()
        ),
    }
    let kept = checkpoint::latest(&from).is_ok_and(|c| checkpoint::has_buffer(&c));
    if !kept {
        bail!(
            "run {}: the screen's run {} keeps no replay buffer (dropped once it was archived, `clmarl archive --drop-buffers`), so it cannot go on as the longer run: leave --extend-from out to start this run from step 0",
            run.id,
            from.display()
        );
    }
    let ours = {
        let mut c = run.config()?;
        (c.seed, c.t_max) = (run.seed, run.steps);
        c
    };
    let text = std::fs::read_to_string(from.join("config.toml"))
        .with_context(|| format!("reading {}", from.join("config.toml").display()))?;
    let theirs = TrainConfig::from_run_toml(&text)
        .with_context(|| format!("{} does not read as a run's config", from.display()))?;
    if theirs.t_max >= ours.t_max {
        bail!(
            "run {}: the screen's run {} already has a budget of {} env steps, not less than this run's {}: nothing to extend",
            run.id,
            from.display(),
            theirs.t_max,
            ours.t_max
        );
    }
    let differ = differing(&theirs.to_toml()?, &ours.to_toml()?)?;
    if !differ.is_empty() {
        bail!(
            "run {}: the screen's run {} is not this run with a shorter budget (it differs in {}): extend from a screen of the same experiment, or leave --extend-from out",
            run.id,
            from.display(),
            differ.join(", ")
        );
    }
    Ok(Start::Extend {
        from,
        t_max: ours.t_max,
    })
}

/// The settings two configs differ in, budget and execution aside, as `key: a -> b`.
fn differing(a: &str, b: &str) -> Result<Vec<String>> {
    changes_except(a, b, |k| {
        k == "t_max" || ExecutionKey::ALL.iter().any(|e| e.name() == k)
    })
}

/// Files of a run directory that belong to the process that trained it, not the run.
fn is_process_file(name: &str) -> bool {
    name == crate::train::run::durable::LOCK_FILE
        || name == "control.sock"
        || name == clmarl_control::server::ENDPOINT_FILE
        || name == crate::viz::serve::SERVE_FILE
        || crate::train::run::durable::is_temp_name(name)
}

/// Copy the finished run directory `from` to `to` (which must not exist) as a run of
/// `t_max` env steps: into a temporary directory beside `to`, its config given the new
/// budget, renamed into place once whole, so that the copy is at every moment either
/// absent or a run that resumes to `t_max`, never one that passes for finished.
pub fn copy_run(from: &Path, to: &Path, t_max: u64) -> Result<()> {
    let name = to
        .file_name()
        .with_context(|| format!("{} has no file name", to.display()))?;
    let tmp = to.with_file_name(format!(".copy.tmp-{}", name.to_string_lossy()));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp)?;
    }
    copy_tree(from, &tmp, true)
        .with_context(|| format!("copying {} to {}", from.display(), tmp.display()))?;
    let config = tmp.join("config.toml");
    let mut cfg = TrainConfig::from_run_toml(&std::fs::read_to_string(&config)?)?;
    cfg.t_max = t_max;
    std::fs::write(&config, cfg.to_toml()?)?;
    std::fs::rename(&tmp, to)
        .with_context(|| format!("moving {} to {}", tmp.display(), to.display()))?;
    Ok(())
}

fn copy_tree(from: &Path, to: &Path, top: bool) -> Result<()> {
    std::fs::create_dir_all(to)?;
    for entry in std::fs::read_dir(from)? {
        let entry = entry?;
        let name = entry.file_name();
        if top && is_process_file(&name.to_string_lossy()) {
            continue;
        }
        let (src, dst) = (entry.path(), to.join(&name));
        if entry.file_type()?.is_dir() {
            copy_tree(&src, &dst, false)?;
        } else {
            std::fs::copy(&src, &dst).with_context(|| format!("copying {}", src.display()))?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn configs_differing_in_budget_and_execution_only_are_one_run() {
        let a =
            "seed = 1\nt_max = 1000\nlearner_threads = 2\nlr = 0.0005\n[env]\nladder = \"v13\"\n";
        let b =
            "seed = 1\nt_max = 2000\nlearner_threads = 1\nlr = 0.0005\n[env]\nladder = \"v13\"\n";
        assert!(differing(a, b).unwrap().is_empty());
        let c = "seed = 1\nt_max = 2000\nlr = 0.001\n[env]\nladder = \"v12\"\n";
        assert_eq!(
            differing(a, c).unwrap(),
            vec!["env.ladder: \"v13\" -> \"v12\"", "lr: 0.0005 -> 0.001"]
        );
    }
}
