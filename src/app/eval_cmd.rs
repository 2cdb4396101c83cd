//! `clmarl eval`: a checkpoint's greedy episodes at one or more levels, and the
//! evaluation `report --levels` and `grade-ladder` share.

use crate::train::config::TrainConfig;
use crate::train::learn::torch_env::{self, Threads};
use crate::train::run::checkpoint;
use crate::train::run::eval_episode::EvalEpisode;
use crate::train::run::telemetry::{Sink, StepFrame};
use crate::train::run::trainer::EvalSummary;
use crate::train::run::trainer::{RunOptions, Trainer};
use crate::viz::sink::RerunSink;
use anyhow::{Context, Result};
use clap::Args;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::{Arc, Mutex};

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
    /// Also write how every episode ended to FILE, one JSON object per line (level,
    /// episode, env seed, outcome, steps, return, the units at the end and the nearest
    /// distance between the sides): what a win rate or a timeout share is made of.
    #[arg(long, value_name = "FILE")]
    pub episodes_out: Option<PathBuf>,
    /// Record every episode played to FILE (.rrd), one battle each, numbered in the
    /// order played (levels from easy to hard, as `--episodes-out` lists them), to scrub
    /// in the viewer (`clmarl replay FILE`).
    #[arg(long, value_name = "FILE")]
    pub rrd: Option<PathBuf>,
}

/// `clmarl eval --difficulty`'s levels, parsed and checked by the arena.
#[derive(Debug, Clone)]
pub struct LevelList(pub Vec<crate::arena::Difficulty>);

pub fn level_list(s: &str) -> Result<LevelList, String> {
    crate::arena::parse_levels(s).map(LevelList)
}

/// A checkpoint's greedy evaluation at `levels` (`ladder`: the run's own unless given;
/// `draft`: a draft of its lever being graded), with the run's own config.
/// Every level sees the same episode seeds.
pub fn evaluate_checkpoint(
    path: &Path,
    levels: &[crate::arena::Difficulty],
    episodes: usize,
    seed: u64,
    ladder: Option<crate::arena::Ladder>,
    draft: crate::arena::difficulty::LevelDraft,
) -> Result<(TrainConfig, PathBuf, Vec<EvalSummary>)> {
    let (cfg, ckpt, levels) =
        evaluate_checkpoint_episodes(path, levels, episodes, seed, ladder, draft, None)?;
    Ok((cfg, ckpt, levels.into_iter().map(|(s, _)| s).collect()))
}

/// One level's summary and how each of its episodes ended.
pub type LevelEpisodes = (EvalSummary, Vec<EvalEpisode>);

/// `evaluate_checkpoint`, with every episode's end beside each level's summary; with
/// `rrd`, every episode recorded there as a battle of its own.
pub fn evaluate_checkpoint_episodes(
    path: &Path,
    levels: &[crate::arena::Difficulty],
    episodes: usize,
    seed: u64,
    ladder: Option<crate::arena::Ladder>,
    draft: crate::arena::difficulty::LevelDraft,
    rrd: Option<&Path>,
) -> Result<(TrainConfig, PathBuf, Vec<LevelEpisodes>)> {
    let (run, ckpt) = checkpoint::resolve(path)?;
    let run_cfg = TrainConfig::of_run(&run)?;
    let mut cfg = run_cfg.clone();
    cfg.seed = seed;
    // The model is the checkpoint's own; the run it started from is not needed.
    cfg.init_from = None;
    // Greedy episodes act on the CPU's kernel whatever device the run trained on.
    cfg.device = crate::train::config::device::DeviceSpec::Cpu;
    if let Some(l) = ladder {
        cfg.env.ladder = l;
    }
    cfg.env.draft = draft;
    let scratch = tempfile_dir()?;
    let mut results = Vec::new();
    // One recording for every level's trainer, so that one file holds all the battles.
    let recording = rrd
        .map(|p| RerunSink::battles_only(p).map(|s| Arc::new(Mutex::new(s))))
        .transpose()?;
    for (i, level) in levels.iter().enumerate() {
        // A fresh trainer per level: every level sees the same episode seeds.
        let mut t = Trainer::new(
            cfg.clone(),
            RunOptions {
                run_dir: scratch.join(level.level().to_string()),
                ..RunOptions::default()
            },
        )?;
        checkpoint::load_model(&mut t.learner, &ckpt.join(checkpoint::MODEL_FILE), 0)?;
        if let Some(r) = &recording {
            t.add_sink(Box::new(SharedRecording(Arc::clone(r))));
        }
        let first_battle = recording.as_ref().map(|_| (i * episodes) as u64);
        results.push(t.evaluate_episodes(*level, episodes, first_battle)?);
    }
    let _ = std::fs::remove_dir_all(&scratch);
    Ok((run_cfg, ckpt, results))
}

pub fn eval(args: &EvalArgs, threads: Threads) -> Result<ExitCode> {
    torch_env::configure(threads);
    // Opened before the games, so a path that cannot be written costs none of them.
    let episodes_out = args
        .episodes_out
        .as_deref()
        .map(|path| {
            std::fs::File::create(path)
                .map(|f| (path, f))
                .with_context(|| format!("cannot write the episodes to {}", path.display()))
        })
        .transpose()?;
    let (run_cfg, ckpt, levels) = evaluate_checkpoint_episodes(
        &args.checkpoint,
        &args.difficulty.0,
        args.episodes as usize,
        args.seed,
        args.ladder,
        Default::default(),
        args.rrd.as_deref(),
    )?;
    if let Some((path, file)) = episodes_out {
        write_episodes(path, file, levels.iter().flat_map(|(_, e)| e))?;
    }
    let results: Vec<EvalSummary> = levels.into_iter().map(|(s, _)| s).collect();
    let ladder = args.ladder.unwrap_or(run_cfg.env.ladder);
    if args.json {
        let json = match results.as_slice() {
            [one] => serde_json::to_string_pretty(one)?,
            many => serde_json::to_string_pretty(many)?,
        };
        println!("{json}");
    } else {
        println!(
            "{}: {} greedy episodes per level, ladder {}, seed {}",
            ckpt.display(),
            args.episodes,
            ladder,
            args.seed
        );
        println!(
            "{:>5}  {:<12} {:>8}  {:<15} {:>11} {:>9} {:>10}",
            "level", "name", "win rate", "95% interval", "mean return", "timeouts", "mean steps"
        );
        for s in &results {
            let wins = (s.win_rate * s.episodes as f64).round() as usize;
            let (lo, hi) = crate::arena::calibrate::wilson(wins, s.episodes);
            let name = s.difficulty.profile_on(ladder).name;
            println!(
                "{:>5}  {:<12} {:>8.3}  [{lo:.2}, {hi:.2}]    {:>11.2} {:>9.3} {:>10.1}",
                s.difficulty, name, s.win_rate, s.mean_return, s.timeout_rate, s.mean_steps
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// The recording every level's trainer writes its battles to.
struct SharedRecording(Arc<Mutex<RerunSink>>);

impl Sink for SharedRecording {
    fn on_battle_step(&mut self, frame: &StepFrame) {
        self.0.lock().expect("recording lock").on_battle_step(frame);
    }
    fn flush(&mut self) {
        self.0.lock().expect("recording lock").flush();
    }
}

/// `episodes` as JSON lines in `file`, opened at `path`.
fn write_episodes<'a>(
    path: &Path,
    file: std::fs::File,
    episodes: impl Iterator<Item = &'a EvalEpisode>,
) -> Result<()> {
    use std::io::Write;
    let mut w = std::io::BufWriter::new(file);
    for e in episodes {
        serde_json::to_writer(&mut w, e)?;
        w.write_all(b"\n")?;
    }
    w.flush()
        .with_context(|| format!("cannot write the episodes to {}", path.display()))
}

fn tempfile_dir() -> Result<PathBuf> {
    let p = std::env::temp_dir().join(format!("clmarl-eval-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&p);
    Ok(p)
}
