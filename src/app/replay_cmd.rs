//! `clmarl replay` and `clmarl record-samples`.

use super::cli::ReplayArgs;
use crate::viz::read::Recording;
use crate::viz::replay::battles;
use anyhow::Result;
use std::path::Path;
use std::process::ExitCode;

pub fn replay(args: &ReplayArgs) -> Result<ExitCode> {
    let rec = Recording::open(&args.file)?;
    let list = battles(&rec);
    if args.json {
        let rows: Vec<_> = list
            .iter()
            .map(|b| {
                serde_json::json!({
                    "episode": b.episode, "difficulty": b.difficulty, "outcome": b.outcome(),
                    "return": b.episode_return, "steps": b.frames.len(),
                })
            })
            .collect();
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "file": args.file, "truncated": rec.truncated, "entities": rec.entity_paths().len(), "battles": rows
            }))?
        );
    } else {
        println!(
            "{}: {} entities, timelines {:?}, {} battles",
            args.file.display(),
            rec.entity_paths().len(),
            rec.timelines(),
            list.len()
        );
        if let Some(cut) = &rec.truncated {
            println!(
                "note: the recording was not closed by its writer (killed or still running): showing everything it flushed ({cut})"
            );
        }
        for (i, b) in list.iter().enumerate() {
            println!(
                "  battle {i}: episode {}, difficulty {}, {}, return {}, {} steps",
                b.episode,
                b.difficulty,
                b.outcome(),
                b.episode_return
                    .map_or("-".to_string(), |r| format!("{r:.2}")),
                b.frames.len()
            );
        }
    }
    if args.list || args.json {
        return Ok(ExitCode::SUCCESS);
    }
    if !crate::viz::viewer::has_display() {
        println!(
            "no display (DISPLAY/WAYLAND_DISPLAY unset): listing only; open the file where a display exists"
        );
        return Ok(ExitCode::SUCCESS);
    }
    super::dashboard::replay_window(&args.file, list)?;
    Ok(ExitCode::SUCCESS)
}

pub fn record_samples(out: &Path) -> Result<ExitCode> {
    use crate::train::config::TrainConfig;
    use crate::train::trainer::{RunOptions, Trainer};
    use crate::viz::sink::{BattleSelection, RerunSink, record_scripted_battle};
    std::fs::create_dir_all(out)?;
    for (map, file) in [("3m", "3m_battle.rrd"), ("MMM2", "MMM2_battle.rrd")] {
        let r = record_scripted_battle(map, 7, 1, &out.join(file))?;
        println!(
            "{}: heuristic agents vs level 7, won {}, {} steps",
            file, r.battle_won, r.episode_step
        );
    }
    let mut cfg = TrainConfig::pymarl();
    cfg.apply_method("qmix+flexdiff")?;
    cfg.seed = 1;
    cfg.t_max = 12_000;
    cfg.test_interval = 1_000;
    cfg.test_nepisode = 8;
    cfg.save_every_cycles = 0;
    cfg.flexdiff.window = 3;
    let dir = std::env::temp_dir().join(format!("clmarl-samples-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut t = Trainer::new(
        cfg,
        RunOptions {
            run_dir: dir.clone(),
            ..RunOptions::default()
        },
    )?;
    let path = out.join("curriculum_3m.rrd");
    let l_toler = t.cfg.flexdiff.l_toler;
    t.add_sink(Box::new(RerunSink::new(
        Some(&path),
        None,
        None,
        BattleSelection::EveryKthCycle(4),
        l_toler,
    )?));
    t.run()?;
    let _ = std::fs::remove_dir_all(&dir);
    println!("curriculum_3m.rrd: qmix+flexdiff on 3m, 12k env steps, a battle every 4th cycle");
    Ok(ExitCode::SUCCESS)
}
