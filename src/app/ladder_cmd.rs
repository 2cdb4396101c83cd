//! `clmarl grade-ladder`: evaluate a list of checkpoints at every level of a ladder and
//! say, check by check, whether the ladder grades them (`arena::ladder_grade`).

use super::eval_cmd::evaluate_checkpoint;
use crate::arena::Difficulty;
use crate::arena::ladder_grade::{GradedPolicy, drifts, grade};
use crate::train::run::checkpoint;
use anyhow::{Context, Result, bail};
use clap::Args;
use serde::Deserialize;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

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

/// The policies file: one `[[policy]]` per checkpoint.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PolicyList {
    policy: Vec<PolicyEntry>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PolicyEntry {
    /// Relative to the file's directory, or absolute.
    checkpoint: PathBuf,
    /// The first checkpoint of its run whose level-7 test win rate was 0.2-0.5.
    #[serde(default)]
    early: bool,
    /// Free text shown beside the name (e.g. "tuned on" or "held out").
    #[serde(default)]
    note: String,
}

pub fn grade_ladder(args: &GradeLadderArgs) -> Result<ExitCode> {
    let text = std::fs::read_to_string(&args.file)
        .with_context(|| format!("cannot read {}", args.file.display()))?;
    let list: PolicyList = toml::from_str(&text).with_context(|| {
        format!(
            "{} is not a policies file ([[policy]] checkpoint = \"...\", early = true|false)",
            args.file.display()
        )
    })?;
    if list.policy.is_empty() {
        bail!("{} lists no policy", args.file.display());
    }
    let base = args.file.parent().unwrap_or(Path::new("."));
    let levels: Vec<Difficulty> = Difficulty::all().collect();
    let mut graded = Vec::new();
    for entry in &list.policy {
        let path = base.join(&entry.checkpoint);
        let (cfg, ckpt, results) = evaluate_checkpoint(
            &path,
            &levels,
            args.episodes as usize,
            args.seed,
            Some(args.ladder),
        )
        .with_context(|| format!("policy {}", entry.checkpoint.display()))?;
        let steps = checkpoint::read_state_steps(&ckpt)?;
        let mut win_rates = [0.0; 10];
        for r in &results {
            win_rates[r.difficulty.level() as usize - 1] = r.win_rate;
        }
        // QMIX's policies by map, seed and steps; another learner's say which it is.
        let learner = match cfg.method.as_str() {
            "qmix" => String::new(),
            other => format!(" {other}"),
        };
        let mut name = format!("{}{learner} s{} {}k", cfg.map, cfg.seed, steps / 1000);
        if entry.early {
            name.push_str(" (early)");
        }
        if !entry.note.is_empty() {
            name.push_str(&format!(" [{}]", entry.note));
        }
        graded.push(GradedPolicy {
            name,
            map: cfg.map.clone(),
            early: entry.early,
            win_rates,
            episodes: args.episodes as usize,
        });
    }
    let checks = grade(&graded);
    if args.json {
        let v = serde_json::json!({ "ladder": args.ladder.to_string(), "episodes": args.episodes,
            "seed": args.seed, "policies": graded, "checks": checks });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "ladder {}, {} greedy episodes per level and policy, seed {}\n",
            args.ladder, args.episodes, args.seed
        );
        println!("| policy | 1 | 2 | 3 | 4 | 5 | 6 | 7 | 8 | 9 | 10 |");
        println!("|---|---|---|---|---|---|---|---|---|---|---|");
        for p in &graded {
            let row: Vec<String> = p.win_rates.iter().map(|w| format!("{w:.2}")).collect();
            println!("| {} | {} |", p.name, row.join(" | "));
        }
        println!();
        for c in &checks {
            let mark = if c.passed { "pass" } else { "FAIL" };
            println!("{mark}  {}: {}", c.what, c.detail);
        }
        for p in &graded {
            let d = drifts(p);
            if !d.is_empty() {
                let pairs: Vec<String> = d.iter().map(|(a, b)| format!("{a}<{b}")).collect();
                println!(
                    "note  {}: beyond noise, an easier level wins less than a harder one that is not its neighbour: {}",
                    p.name,
                    pairs.join(" ")
                );
            }
        }
    }
    Ok(if checks.iter().all(|c| c.passed) {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
