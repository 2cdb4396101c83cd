//! `clmarl grade-ladder`: evaluate a list of checkpoints at every level of a ladder and
//! say, check by check, whether the ladder grades them (`arena::ladder_grade`).

use super::eval_cmd::evaluate_checkpoint;
use crate::arena::Difficulty;
use crate::arena::ladder_grade::{GradedPolicy, drifts, grade, map_summaries};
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
    /// 0.2-0.5) and an optional `note` (results/ladder-policies.toml). With `--rates`,
    /// win rates already measured instead.
    pub file: PathBuf,
    /// FILE holds win rates already measured (the `policies` of a `--json` grading, or
    /// ones composed from several, as `scripts/ladder-map-drafts.py` composes drafts
    /// from per-level readings): run the checks on them without playing a game.
    #[arg(long, conflicts_with_all = ["draft_below_7", "draft_above_7", "draft_focus_above_7"])]
    pub rates: bool,
    #[arg(long, default_value_t = crate::arena::Ladder::default())]
    pub ladder: crate::arena::Ladder,
    #[arg(long, default_value_t = 128, value_parser = clap::value_parser!(u32).range(1..=1_000_000))]
    pub episodes: u32,
    #[arg(long, default_value_t = 12345)]
    pub seed: u64,
    #[arg(long)]
    pub json: bool,
    /// Grade a draft of levels 1-6 instead of the ladder's: the share of the agents'
    /// shots that land twice at 1 to 6, in percent (`80,60,45,30,15,7` is v6's), on a
    /// ladder whose levels below 7 are level 7 with that one lever (v3 to v7).
    #[arg(long, value_parser = |s: &str| parse_shares::<6>(s, Trend::Falling))]
    pub draft_below_7: Option<[f32; 6]>,
    /// Grade a draft of levels 8-10 instead of the ladder's: the share of the enemy's
    /// shots that land twice at 8, 9 and 10, in percent (`20,42,68` is v6's). How a
    /// ladder's levels are set before it is named (docs/arena.md, "Ladders").
    #[arg(long, value_parser = |s: &str| parse_shares::<3>(s, Trend::Rising))]
    pub draft_above_7: Option<[f32; 3]>,
    /// Add a second lever to levels 8-10: the share of an enemy unit's steps on which it
    /// fires at the team's focus target when one is in reach, in percent at 8, 9 and 10
    /// (`0,10,50`; docs/arena.md, "v9").
    #[arg(long, value_parser = |s: &str| parse_shares::<3>(s, Trend::Rising).map(|f| f.map(|h| f64::from(h - 1.0))))]
    pub draft_focus_above_7: Option<[f64; 3]>,
}

/// Which way a draft's shares must go from its first level to its last.
#[derive(Debug, Clone, Copy)]
enum Trend {
    Falling,
    Rising,
}

/// `N` percentages of shots landing twice, as expected landings per shot.
fn parse_shares<const N: usize>(s: &str, trend: Trend) -> Result<[f32; N], String> {
    let shares: Vec<f32> = s
        .split(',')
        .map(|t| {
            t.trim()
                .parse::<f32>()
                .map_err(|_| format!("'{t}' is not a percentage (e.g. 10,25,45)"))
        })
        .collect::<Result<_, _>>()?;
    let Ok(shares) = <[f32; N]>::try_from(shares.as_slice()) else {
        return Err(format!(
            "give {N} percentages, one per level, not {}",
            shares.len()
        ));
    };
    if !shares.iter().all(|p| (0.0..=100.0).contains(p)) {
        return Err("each share is a percentage, 0 to 100".into());
    }
    let ordered = shares.windows(2).all(|w| match trend {
        Trend::Falling => w[0] >= w[1],
        Trend::Rising => w[0] <= w[1],
    });
    if !ordered {
        return Err(match trend {
            Trend::Falling => "the agents' shares must not rise from level 1 to 6".into(),
            Trend::Rising => "the enemy's shares must not fall from level 8 to 10".into(),
        });
    }
    Ok(shares.map(|p| 1.0 + p / 100.0))
}

/// A draft's shares in words, for the table's heading.
fn percentages(hits: &[f32]) -> String {
    let p: Vec<String> = hits
        .iter()
        .map(|h| format!("{:.0}%", (h - 1.0) * 100.0))
        .collect();
    p.join(" / ")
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

/// Win rates measured before (`--rates`): the `policies` of a `--json` grading.
#[derive(Debug, Deserialize)]
struct MeasuredRates {
    policies: Vec<GradedPolicy>,
}

/// The checks on the win rates in `path`, without playing.
fn grade_rates(args: &GradeLadderArgs) -> Result<ExitCode> {
    let text = std::fs::read_to_string(&args.file)
        .with_context(|| format!("cannot read {}", args.file.display()))?;
    let measured: MeasuredRates = serde_json::from_str(&text).with_context(|| {
        format!(
            "{} holds no win rates (a JSON object whose `policies` are a `grade-ladder --json` output's)",
            args.file.display()
        )
    })?;
    if measured.policies.is_empty() {
        bail!("{} lists no policy", args.file.display());
    }
    for p in &measured.policies {
        if p.episodes == 0 || !p.win_rates.iter().all(|w| (0.0..=1.0).contains(w)) {
            bail!(
                "{}: policy '{}' needs win rates from 0 to 1 and at least one episode",
                args.file.display(),
                p.name
            );
        }
    }
    let heading = format!("win rates from {}", args.file.display());
    let source = serde_json::json!({ "rates": args.file });
    report(args, &measured.policies, &heading, source)
}

pub fn grade_ladder(args: &GradeLadderArgs) -> Result<ExitCode> {
    if args.rates {
        return grade_rates(args);
    }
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
    let draft = crate::arena::difficulty::LevelDraft {
        agents_below_7: args.draft_below_7,
        enemy_above_7: args.draft_above_7,
        enemy_focus_above_7: args.draft_focus_above_7,
    };
    if draft != Default::default() && args.ladder < crate::arena::Ladder::V3 {
        bail!(
            "a draft replaces the one lever of a ladder's levels, which ladders from v3 on have; {} plays other behaviours there",
            args.ladder
        );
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
            draft,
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
        // A policy plays its own run's mechanics; grading a ladder on another game's
        // policies says nothing about the ladder, so it is said.
        if cfg.env.mechanics != args.ladder.graded_on() {
            eprintln!(
                "note: {} played {}, and ladder {} was graded on {}",
                entry.checkpoint.display(),
                cfg.env.mechanics,
                args.ladder,
                args.ladder.graded_on()
            );
        }
        graded.push(GradedPolicy {
            name,
            map: cfg.map.clone(),
            early: entry.early,
            win_rates,
            episodes: args.episodes as usize,
        });
    }
    let mut drafted = String::new();
    if let Some(a) = draft.agents_below_7 {
        drafted.push_str(&format!(
            ", a draft below 7 ({} of the agents' shots landing twice at 1-6)",
            percentages(&a)
        ));
    }
    if let Some(e) = draft.enemy_above_7 {
        drafted.push_str(&format!(
            ", a draft above 7 ({} of the enemy's shots landing twice at 8-10)",
            percentages(&e)
        ));
    }
    if let Some(f) = draft.enemy_focus_above_7 {
        let p: Vec<String> = f.iter().map(|x| format!("{:.0}%", x * 100.0)).collect();
        drafted.push_str(&format!(
            ", in-reach focus fire on {} of the enemy's steps at 8-10",
            p.join(" / ")
        ));
    }
    let heading = format!(
        "ladder {}{drafted}, {} greedy episodes per level and policy, seed {}",
        args.ladder, args.episodes, args.seed
    );
    let source = serde_json::json!({ "ladder": args.ladder.to_string(), "episodes": args.episodes,
        "seed": args.seed, "draft_below_7": draft.agents_below_7,
        "draft_above_7": draft.enemy_above_7, "draft_focus_above_7": draft.enemy_focus_above_7 });
    report(args, &graded, &heading, source)
}

/// The checks on `graded`, printed as a table and check lines (or, with `--json`, as
/// `source`'s fields with `policies`, each map's summary (`maps`) and `checks`); exit
/// status 1 when one fails.
fn report(
    args: &GradeLadderArgs,
    graded: &[GradedPolicy],
    heading: &str,
    mut source: serde_json::Value,
) -> Result<ExitCode> {
    let checks = grade(graded);
    if args.json {
        source["policies"] = serde_json::to_value(graded)?;
        source["maps"] = serde_json::to_value(map_summaries(graded))?;
        source["checks"] = serde_json::to_value(&checks)?;
        println!("{}", serde_json::to_string_pretty(&source)?);
    } else {
        println!("{heading}\n");
        println!("| policy | 1 | 2 | 3 | 4 | 5 | 6 | 7 | 8 | 9 | 10 |");
        println!("|---|---|---|---|---|---|---|---|---|---|---|");
        for p in graded {
            let row: Vec<String> = p.win_rates.iter().map(|w| format!("{w:.2}")).collect();
            println!("| {} | {} |", p.name, row.join(" | "));
        }
        println!();
        for c in &checks {
            let mark = if c.passed { "pass" } else { "FAIL" };
            println!("{mark}  {}: {}", c.what, c.detail);
        }
        for p in graded {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_draft_reads_as_percentages_of_shots_landing_twice() {
        let d = parse_shares::<3>("10, 25,45", Trend::Rising).unwrap();
        for (got, want) in d.iter().zip([1.1, 1.25, 1.45]) {
            assert!((got - want).abs() < 1e-6, "{d:?}");
        }
        assert_eq!(parse_shares::<3>("0,0,0", Trend::Rising), Ok([1.0; 3]));
        let below = parse_shares::<6>("80,60,45,30,15,7", Trend::Falling).unwrap();
        assert!((below[0] - 1.8).abs() < 1e-6 && (below[5] - 1.07).abs() < 1e-6);
        let err = |s: &str, t| parse_shares::<3>(s, t).unwrap_err();
        assert!(err("10,25", Trend::Rising).contains("give 3 percentages"));
        assert!(err("10,x,45", Trend::Rising).contains("'x'"));
        assert!(err("10,25,145", Trend::Rising).contains("0 to 100"));
        assert!(err("30,25,45", Trend::Rising).contains("must not fall"));
        assert!(err("10,25,45", Trend::Falling).contains("must not rise"));
        assert_eq!(percentages(&[1.05, 1.2]), "5% / 20%");
    }
}
