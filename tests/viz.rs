//! Recordings: what the Rerun sink writes, read back with Rerun's own decoder.

use clmarl::arena::policy::HeuristicPolicy;
use clmarl::arena::sim::Team;
use clmarl::arena::{Difficulty, Env, EnvConfig, map_by_name};
use clmarl::train::config::TrainConfig;
use clmarl::train::run::trainer::{RunOptions, Trainer};
use clmarl::viz::read::Recording;
use clmarl::viz::replay::battles;
use clmarl::viz::sink::{BattleSelection, RerunSink, record_scripted_battle, unit_entity};
use rerun::components::{Position2D, Scalar};
use std::process::Command;

fn tiny() -> TrainConfig {
    let mut c = TrainConfig::pymarl();
    c.apply_method("qmix+flexdiff").unwrap();
    c.seed = 2;
    c.t_max = 2500;
    c.test_interval = 500;
    c.test_nepisode = 4;
    c.batch_size = 8;
    c.save_every_cycles = 0;
    c.flexdiff.window = 3;
    c
}

/// Train `tiny()` with a Rerun sink recording `battles` to `dir/NAME.rrd`; returns the
/// file and the run's metrics.
fn recorded_run(
    dir: &std::path::Path,
    name: &str,
    battles: BattleSelection,
) -> (
    std::path::PathBuf,
    Vec<clmarl::train::run::metrics::CycleRecord>,
) {
    let path = dir.join(format!("{name}.rrd"));
    let opts = RunOptions {
        run_dir: dir.join(name),
        ..Default::default()
    };
    let mut t = Trainer::new(tiny(), opts).unwrap();
    t.add_sink(Box::new(
        RerunSink::new(Some(&path), None, vec![], battles, 0.2).unwrap(),
    ));
    t.run().unwrap();
    (path, t.metrics().to_vec())
}

#[test]
fn a_training_recording_holds_battles_and_curriculum() {
    let dir = tempfile::tempdir().unwrap();
    let (path, metrics) = recorded_run(dir.path(), "run", BattleSelection::EveryKthCycle(2));
    let rec = Recording::open(&path).unwrap();
    assert!(rec.truncated.is_none(), "{:?}", rec.truncated);
    let paths = rec.entity_paths();
    for p in [
        "/battle/allies/0",
        "/battle/enemies/2",
        "/battle/map/bounds",
        "/curriculum/difficulty",
        "/curriculum/momentum/m_t",
        "/test/win_rate",
        "/events",
        "/battle/outcome",
    ] {
        assert!(paths.contains(p), "missing {p}: {paths:?}");
    }
    for tl in ["game_step", "episode", "env_step"] {
        assert!(rec.timelines().contains(tl));
    }
    assert!(
        !rec.blueprint_chunks.is_empty(),
        "the default layout travels with the file"
    );
    // d_t per cycle matches the metrics.
    let d = rec.component_rows::<Scalar>(
        "/curriculum/difficulty",
        "env_step",
        rerun::Scalars::descriptor_scalars().component,
    );
    assert_eq!(d.len(), metrics.len());
    for (row, m) in d.iter().zip(&metrics) {
        assert_eq!(row.0, m.env_steps as i64);
        assert_eq!(row.1[0].0.0, m.difficulty as f64);
    }
    let m = rec.component_rows::<Scalar>(
        "/curriculum/momentum/m_t",
        "env_step",
        rerun::Scalars::descriptor_scalars().component,
    );
    let with_fd: Vec<_> = metrics.iter().filter_map(|r| r.fd_momentum).collect();
    assert_eq!(m.iter().map(|r| r.1[0].0.0).collect::<Vec<_>>(), with_fd);
    // Battles of cycles 0, 2, 4 (every 2nd).
    let b = battles(&rec);
    assert_eq!(b.len(), metrics.len().div_ceil(2));
    assert!(b.iter().all(|x| x.difficulty == 7 && x.won.is_some()));
}

#[test]
fn a_units_recorded_position_is_where_the_arena_put_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("b.rrd");
    let last = record_scripted_battle("3m", 7, 9, &path).unwrap();
    // Replay the same battle in a fresh env: same seed, same scripted actions.
    let mut env = Env::new(map_by_name("3m").unwrap(), EnvConfig::default());
    env.set_difficulty(Difficulty::new(7).unwrap());
    env.reset(9);
    let mut h = HeuristicPolicy::new(3);
    let mut a = vec![0; 3];
    let mut at_step5 = None;
    for s in 1..=last.episode_step {
        h.act(&env, &mut a);
        env.step(&a).unwrap();
        if s == 5 {
            at_step5 = Some((env.units()[1].x, env.units()[1].y, env.units()[4].x));
        }
    }
    let rec = Recording::open(&path).unwrap();
    // Battle start is game step 1; env step s is game step 1 + s.
    let rows = rec.component_rows::<Position2D>(
        &unit_entity(Team::Ally, 1),
        "game_step",
        rerun::Points2D::descriptor_positions().component,
    );
    let (t, p) = rows.iter().find(|(t, _)| *t == 6).unwrap();
    let (x, y, ex) = at_step5.unwrap();
    assert_eq!((*t, p[0].x(), p[0].y()), (6, x, y));
    let enemy = rec.component_rows::<Position2D>(
        &unit_entity(Team::Enemy, 1),
        "game_step",
        rerun::Points2D::descriptor_positions().component,
    );
    assert_eq!(enemy.iter().find(|r| r.0 == 6).unwrap().1[0].x(), ex);
    let b = &battles(&rec)[0];
    assert_eq!(b.frames.len(), last.episode_step as usize);
    assert_eq!(b.won, Some(last.battle_won));
}

#[test]
fn a_cut_file_decodes_its_prefix_and_foreign_files_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("b.rrd");
    record_scripted_battle("MMM2", 7, 1, &path).unwrap();
    let full = std::fs::read(&path).unwrap();
    let cut = dir.path().join("cut.rrd");
    std::fs::write(&cut, &full[..full.len() * 2 / 3]).unwrap();
    let rec = Recording::open(&cut).unwrap();
    assert!(rec.truncated.is_some());
    assert!(rec.row_count("/battle/allies/0") > 0);
    let out = Command::new(env!("CARGO_BIN_EXE_clmarl"))
        .args(["replay", "--list", cut.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).contains("not closed by its writer"));
    let junk = dir.path().join("junk.rrd");
    std::fs::write(&junk, b"PK\x03\x04 not a recording").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_clmarl"))
        .args(["replay", junk.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("not a readable Rerun recording"));
    let out = Command::new(env!("CARGO_BIN_EXE_clmarl"))
        .args(["replay", "/no/such.rrd"])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot open recording"));
}

/// Damage on a message's length field makes Rerun's decoder panic inside the reader:
/// `clmarl replay` says the file is damaged, in words, and prints no panic.
#[test]
fn a_damaged_length_field_reads_as_damage_without_a_panic_message() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/recordings/3m_battle.rrd");
    let bytes = std::fs::read(path).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut seen = 0;
    // Places of the committed battle where the decoder panicked before it was caught.
    for k in [33, 122, 130] {
        let from = bytes.len() * k / 400;
        let mut bad = bytes.clone();
        bad[from..from + 256].fill(0xA5);
        let file = dir.path().join(format!("bad{k}.rrd"));
        std::fs::write(&file, &bad).unwrap();
        let out = Command::new(env!("CARGO_BIN_EXE_clmarl"))
            .args(["replay", "--list", file.to_str().unwrap()])
            .output()
            .unwrap();
        let (stdout, stderr) = (
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr),
        );
        assert!(!stderr.contains("panicked"), "place {k}: {stderr}");
        seen += usize::from(stdout.contains("its length is damaged"));
    }
    assert!(seen > 0, "no scribble hit a length field");
}

#[test]
fn a_killed_writer_leaves_a_readable_file_and_rollover_splits_files() {
    let dir = tempfile::tempdir().unwrap();
    let cfg_path = dir.path().join("c.toml");
    let mut cfg = tiny();
    cfg.t_max = 200_000;
    std::fs::write(&cfg_path, cfg.to_toml().unwrap()).unwrap();
    let rrd = dir.path().join("live.rrd");
    let mut child = Command::new(env!("CARGO_BIN_EXE_clmarl"))
        .args([
            "train",
            "--quiet",
            "--headless",
            "--config",
            cfg_path.to_str().unwrap(),
            "--method",
            "qmix+flexdiff",
        ])
        .args([
            "--run-dir",
            dir.path().join("run").to_str().unwrap(),
            "--rrd",
            rrd.to_str().unwrap(),
        ])
        .args(["--record-battles", "every", "--rrd-rollover", "2"])
        .spawn()
        .unwrap();
    let second = dir.path().join("live-002.rrd");
    let start = std::time::Instant::now();
    while !second.exists() && start.elapsed().as_secs() < 120 {
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    std::thread::sleep(std::time::Duration::from_millis(300));
    child.kill().unwrap();
    let _ = child.wait();
    // The rolled-over files are complete: two cycles each, closed properly.
    for p in [rrd.clone(), dir.path().join("live-001.rrd")] {
        let rec = Recording::open(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        assert_eq!(
            rec.row_count("/curriculum/difficulty"),
            2,
            "{}",
            p.display()
        );
        assert!(
            rec.truncated.is_none(),
            "{}: {:?}",
            p.display(),
            rec.truncated
        );
    }
    // The file being written when the process was killed keeps what was flushed.
    match Recording::open(&second) {
        Ok(rec) => assert!(rec.truncated.is_some()),
        Err(e) => assert!(e.to_string().contains("empty"), "{e}"),
    }
}

#[test]
fn current_level_selection_records_the_training_level_battles() {
    let dir = tempfile::tempdir().unwrap();
    let (path, metrics) = recorded_run(dir.path(), "cur", BattleSelection::CurrentLevel);
    let levels: Vec<u8> = metrics.iter().map(|m| m.difficulty).collect();
    let b = battles(&Recording::open(&path).unwrap());
    assert_eq!(
        b.iter().map(|x| x.difficulty).collect::<Vec<_>>(),
        levels,
        "one battle per cycle at its training level"
    );
    assert!(
        levels.iter().all(|&d| d == 5),
        "FlexDiff starts at 5, not the test level 7"
    );
    assert!(
        "every:0".parse::<BattleSelection>().is_err()
            && "current".parse::<BattleSelection>().is_ok()
    );
}

/// The blueprint chunks as text (view classes, titles, timelines are strings in them).
fn blueprint_text(rec: &Recording) -> String {
    rec.blueprint_chunks
        .iter()
        .map(|c| format!("{c}"))
        .collect::<Vec<_>>()
        .join("\n")
}

/// The largest magnitude a series takes, or None where the file does not hold it.
fn magnitude(rec: &Recording, path: &str) -> Option<f64> {
    let rows = rec.component_rows::<Scalar>(
        path,
        "env_step",
        rerun::Scalars::descriptor_scalars().component,
    );
    rows.iter()
        .flat_map(|r| r.1.iter().map(|s| s.0.0.abs()))
        .reduce(f64::max)
}

#[test]
fn the_layout_plots_every_series_on_env_steps_one_scale_per_plot() {
    use clmarl::viz::blueprint;
    let dir = tempfile::tempdir().unwrap();
    let (path, _) = recorded_run(dir.path(), "layout", BattleSelection::EveryKthCycle(2));
    let rec = Recording::open(&path).unwrap();
    let planned: std::collections::HashSet<String> = blueprint::plots()
        .flat_map(|p| p.paths.iter().map(|s| format!("/{s}")))
        .collect();
    let logged: Vec<String> = rec
        .entity_paths()
        .into_iter()
        .filter(|p| {
            ["/curriculum/", "/test/", "/learning/", "/cgrpa/"]
                .iter()
                .any(|r| p.starts_with(r))
        })
        .filter(|p| magnitude(&rec, p).is_some())
        .collect();
    assert!(logged.len() >= 15, "{logged:?}");
    for p in &logged {
        assert!(
            planned.contains(p),
            "{p} is logged but in no plot of the layout"
        );
    }
    // A coarse check of "one scale": within a plot, no series is more than 10x larger
    // than another (magnitudes floored at 0.05, a win rate of zero beside tau_h passes;
    // a loss beside a grad norm, or a return beside a win rate, does not).
    for plot in blueprint::plots() {
        let mags: Vec<(&str, f64)> = plot
            .paths
            .iter()
            .filter_map(|p| magnitude(&rec, &format!("/{p}")).map(|m| (*p, m.max(0.05))))
            .collect();
        let (lo, hi) = mags
            .iter()
            .fold((f64::MAX, 0.0f64), |(lo, hi), m| (lo.min(m.1), hi.max(m.1)));
        assert!(hi <= 10.0 * lo, "{}: {mags:?}", plot.title);
    }
    let text = blueprint_text(&rec);
    assert!(
        text.contains("TimeSeries") && text.contains("env_step"),
        "{text}"
    );
}

#[test]
fn a_battle_only_recording_has_no_empty_plots() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("battle.rrd");
    record_scripted_battle("3m", 7, 4, &path).unwrap();
    let rec = Recording::open(&path).unwrap();
    let text = blueprint_text(&rec);
    assert!(text.contains("2D") && text.contains("game_step"), "{text}");
    assert!(
        !text.contains("TimeSeries"),
        "a battle-only layout with plots: {text}"
    );
}
