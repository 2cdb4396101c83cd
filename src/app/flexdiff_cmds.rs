//! `clmarl flexdiff-study` and `clmarl flexdiff-counterfactual`: FlexDiff's rules on synthetic
//! streams and on recorded runs (the pure parts live in `train::curriculum::study` and
//! `train::curriculum::counterfactual`; this file reads runs and prints).

use crate::train::config::TrainConfig;
use crate::train::curriculum::counterfactual::{Observed, replay as replay_rule};
use crate::train::curriculum::flexdiff::FlexDiffConfig;
use crate::train::curriculum::schedule::ScheduleSpec;
use anyhow::{Context, Result, bail};
use std::path::PathBuf;
use std::process::ExitCode;

pub fn study(seeds: usize, json: bool) -> Result<ExitCode> {
    let rows = crate::train::curriculum::study::table(seeds);
    if json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
    } else {
        print_study(&rows);
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(Debug, clap::Args)]
pub struct CounterfactualArgs {
    /// A curriculum run's directory (config.toml and metrics.jsonl).
    pub run: PathBuf,
    /// Replay this preset (paper, reference-code, calibrated) instead of the run's own
    /// rule; the run's starting level is kept.
    #[arg(long)]
    pub preset: Option<String>,
    /// Change one field of the replayed rule, e.g. `revert_after=0`. Repeatable.
    #[arg(long = "set")]
    pub sets: Vec<String>,
    #[arg(long)]
    pub json: bool,
}

/// The rule a run used: its [flexdiff] section (a run whose schedule named a preset
/// reads back with the preset's fields there).
fn run_rule(cfg: &TrainConfig) -> Result<FlexDiffConfig> {
    match cfg.schedule {
        ScheduleSpec::FlexDiff => Ok(cfg.flexdiff.clone()),
        _ => bail!(
            "the run did not use FlexDiff (schedule '{}'), so it has no evaluations at a training level to replay: pick a qmix+flexdiff or cl-marl run",
            cfg.schedule
        ),
    }
}

pub fn counterfactual(args: &CounterfactualArgs) -> Result<ExitCode> {
    let mut cfg = TrainConfig::of_run(&args.run)?;
    let own = run_rule(&cfg)?;
    let mut rule = match &args.preset {
        Some(p) => FlexDiffConfig {
            d_start: own.d_start,
            ..FlexDiffConfig::preset(p).map_err(anyhow::Error::msg)?
        },
        None => own,
    };
    if !args.sets.is_empty() {
        cfg.flexdiff = rule;
        for s in &args.sets {
            let s = if s.starts_with("flexdiff.") {
                s.clone()
            } else {
                format!("flexdiff.{s}")
            };
            cfg.set(&s)?;
        }
        rule = cfg.flexdiff.clone();
    }
    rule.validate().map_err(anyhow::Error::msg)?;
    let rows = crate::train::run::metrics::read_jsonl(&args.run.join("metrics.jsonl"))
        .with_context(|| format!("cannot read the metrics of {}", args.run.display()))?;
    let cycles: Vec<Observed> = rows
        .iter()
        .filter_map(|r| {
            Some(Observed {
                cycle: r.cycle,
                env_steps: r.env_steps,
                difficulty: r.difficulty,
                win_rate: r.cur_win_rate?,
                norm_return: r.cur_norm_return?,
                next_difficulty: r.next_difficulty,
                pinned: r.pinned,
            })
        })
        .collect();
    if cycles.is_empty() {
        bail!(
            "{} records no evaluation at the training level yet",
            args.run.display()
        );
    }
    let out = replay_rule(&rule, &cycles);
    if args.json {
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(ExitCode::SUCCESS);
    }
    let last = cycles.last().map_or(0, |c| c.cycle);
    match &out.divergence {
        None => println!(
            "the replayed rule agrees with the run on all {} cycles (to cycle {last}), its {} switches included",
            out.agreed, out.switches_agreed
        ),
        Some(d) => {
            println!(
                "agrees with the run for {} cycles ({} switches); at cycle {} ({} env steps), training at level {}, it would go on at level {} where the run went on at {}:",
                out.agreed,
                out.switches_agreed,
                d.cycle,
                d.env_steps,
                d.difficulty,
                d.replayed_next,
                d.recorded_next
            );
            println!("  {:?}: {}", d.decision, d.reason);
            println!(
                "after that the run trained where the replayed rule would not have, so its record cannot say more"
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn print_study(rows: &[crate::train::curriculum::study::StudyRow]) {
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
