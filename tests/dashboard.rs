//! The dashboard driving a real training loop, headless (egui_kittest, no GPU), and the
//! replay tab scrubbing a shipped recording.

#[path = "common/panel.rs"]
mod panel;

use clmarl::app::dashboard::channel::{command_channel, ui_channel};
use clmarl::app::dashboard::replay::ReplayTab;
use clmarl::app::dashboard::{Dashboard, RunInfo};
use clmarl::arena::policy::HeuristicPolicy;
use clmarl::arena::{Difficulty, Env, EnvConfig, map_by_name};
use clmarl::train::config::TrainConfig;
use clmarl::train::run::telemetry::{Command, Origin, TrainEvent};
use clmarl::train::run::trainer::{RunOptions, Trainer};
use egui_kittest::Harness;
use egui_kittest::kittest::Queryable;
use panel::{acked, wait};
use std::time::Duration;

#[test]
fn controls_reach_a_real_training_loop_and_are_confirmed() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = TrainConfig::pymarl();
    cfg.apply_method("qmix+flexdiff").unwrap();
    cfg.t_max = 5_000_000;
    cfg.test_interval = 100_000;
    cfg.test_nepisode = 2;
    cfg.batch_size = 4;
    cfg.save_every_cycles = 0;
    let mut trainer = Trainer::new(
        cfg,
        RunOptions {
            run_dir: dir.path().to_path_buf(),
            ..Default::default()
        },
    )
    .unwrap();
    let (sink, rx) = ui_channel();
    let finisher = sink.finisher();
    let (tx, crx) = command_channel();
    trainer.add_sink(Box::new(sink));
    trainer.set_commands(crx);
    let info = RunInfo {
        map: "3m".into(),
        method: "qmix+flexdiff".into(),
        schedule: "flexdiff".into(),
        t_max: 5_000_000,
        test_difficulty: 7,
        l_toler: 0.2,
        run_dir: dir.path().display().to_string(),
        note: None,
    };
    let handle = std::thread::spawn(move || {
        let r = trainer.run();
        finisher.finished(r.as_ref().map(|_| "done".into()).map_err(|e| e.to_string()));
        r.unwrap();
    });
    let mut h = Harness::new_ui_state(
        |ui, d: &mut Dashboard| d.ui(ui),
        Dashboard::live(info, rx, tx, false, false),
    );
    wait(&mut h, "training to start", |d| {
        d.status.is_some_and(|s| s.episodes >= 3)
    });

    h.get_by_label("Pause").click();
    wait(&mut h, "the pause to be confirmed", |d| {
        acked(d, Command::Pause) && d.paused
    });
    // Drain what was in flight, then nothing may advance.
    std::thread::sleep(Duration::from_millis(300));
    h.step();
    let frozen = h.state().status.unwrap();
    for _ in 0..30 {
        std::thread::sleep(Duration::from_millis(20));
        h.step();
    }
    assert_eq!(
        h.state().status.unwrap().t_env,
        frozen.t_env,
        "paused: no env steps"
    );
    assert!(h.query_by_label("Resume").is_some());
    // Paused, the panel says so where it would otherwise show a rate and an ETA.
    assert!(
        h.query_all_by_label("paused").count() >= 3,
        "state, steps/s and ETA all say paused"
    );
    let pause_ack = h.state().acks.last().unwrap().text.clone();
    assert_eq!(pause_ack, format!("paused at env step {}", frozen.t_env));

    h.get_by_label("Step episode").click();
    wait(&mut h, "one stepped episode", |d| {
        d.status.unwrap().episodes == frozen.episodes + 1
    });
    std::thread::sleep(Duration::from_millis(300));
    h.step();
    assert_eq!(
        h.state().status.unwrap().episodes,
        frozen.episodes + 1,
        "exactly one episode"
    );

    h.get_by_label("Pin 3").click();
    let three = clmarl::arena::Difficulty::new(3).unwrap();
    wait(&mut h, "the pin", |d| {
        acked(d, Command::Pin(three)) && d.difficulty == Some(3)
    });
    // One truth: the status, the confirmation and the minimap's line all say pinned.
    assert_eq!(h.state().level_text(), "3 (pinned)");
    assert_eq!(
        h.state().acks.last().unwrap().text,
        "pinned at 3 from the next episode"
    );
    h.step();
    assert!(h.query_by_label("3 (pinned)").is_some());
    assert!(
        h.query_by_label("confirmed: pinned at 3 from the next episode")
            .is_some()
    );
    h.get_by_label("Resume").click();
    wait(&mut h, "episodes at level 3", |d| {
        acked(d, Command::Resume)
            && d.status
                .is_some_and(|s| s.difficulty == 3 && s.episodes > frozen.episodes + 2)
    });

    h.get_by_label("Release pin").click();
    wait(&mut h, "the release", |d| acked(d, Command::Release));
    assert_eq!(
        h.state().difficulty,
        Some(5),
        "FlexDiff's own level comes back"
    );
    assert_eq!(h.state().level_text(), "5", "released: no longer pinned");

    h.get_by_label("Stop").click();
    wait(&mut h, "the run to stop", |d| d.finished.is_some());
    assert_eq!(h.state().finished, Some(Ok("done".to_string())));
    handle.join().unwrap();
    every_intervention_is_logged(dir.path(), frozen.t_env);
    assert!(
        clmarl::train::run::checkpoint::latest(dir.path()).is_ok(),
        "stop checkpoints"
    );
}

/// Every intervention of the test above is in events.jsonl, in words, with who asked
/// and the env step.
fn every_intervention_is_logged(dir: &std::path::Path, paused_at: u64) {
    let events: Vec<TrainEvent> = std::fs::read_to_string(dir.join("events.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let control: Vec<&TrainEvent> = events.iter().filter(|e| e.kind == "control").collect();
    let said = |words: &str| {
        control
            .iter()
            .find(|e| e.message.starts_with(words))
            .unwrap_or_else(|| panic!("no control event '{words}' in {control:#?}"))
    };
    assert_eq!(said("paused at env step").env_steps, paused_at);
    said("one training episode from env step");
    said("pinned at 3 from the next episode");
    said("resumed at env step");
    said("pin released: the schedule's level 5 from the next episode");
    said("stopping at env step");
    assert_eq!(control.len(), 6, "{control:#?}");
    assert!(
        control
            .iter()
            .all(|e| e.from == Some(Origin::Panel) && e.message.ends_with("(asked by the panel)")),
        "{control:#?}"
    );
}

#[test]
fn replay_tab_scrubs_to_a_known_position() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("recordings/3m_battle.rrd");
    let tab = ReplayTab::open(&path);
    assert!(tab.error.is_none(), "{:?}", tab.error);
    assert_eq!(tab.battles.len(), 1);
    let mut h = Harness::new_ui_state(
        |ui, d: &mut Dashboard| d.ui(ui),
        Dashboard::replay_only(tab),
    );
    h.step();
    for _ in 0..5 {
        h.get_by_label("Step ⏭").click();
        h.step();
    }
    let frame = h.state().replay.current().unwrap().clone();
    assert_eq!(h.state().replay.cursor, 5);
    // The recording was made by `clmarl record-samples`: heuristic agents, level 7, seed 1.
    let mut env = Env::new(map_by_name("3m").unwrap(), EnvConfig::default());
    env.set_difficulty(Difficulty::new(7).unwrap());
    env.reset(1);
    let mut p = HeuristicPolicy::new(3);
    let mut a = vec![0; 3];
    for _ in 0..6 {
        p.act(&env, &mut a);
        env.step(&a).unwrap();
    }
    let ally0 = frame
        .units
        .iter()
        .find(|u| u.team == clmarl::arena::sim::Team::Ally && u.index == 0)
        .unwrap();
    assert_eq!((ally0.x, ally0.y), (env.units()[0].x, env.units()[0].y));
    assert!(h.query_by_label_contains("episode 0").is_some());
}

/// A build without the `embedded-viewer` feature refuses the flag before training,
/// saying how to get it, and writes no run.
#[cfg(not(feature = "embedded-viewer"))]
#[test]
fn embedded_viewer_without_the_feature_is_a_clear_error() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_clmarl"))
        .args(["train", "--map", "3m", "--method", "qmix", "--steps", "100"])
        .args(["--embedded-viewer", "--run-dir", run.to_str().unwrap()])
        .env_remove("DISPLAY")
        .env_remove("WAYLAND_DISPLAY")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("--features embedded-viewer"), "{err}");
    assert!(!run.exists(), "nothing was written");
}

#[test]
fn a_finished_runs_curves_open_again_with_a_metric_picker() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = TrainConfig::pymarl();
    cfg.apply_method("qmix+flexdiff").unwrap();
    cfg.t_max = 3_000;
    cfg.test_interval = 1_000;
    cfg.test_nepisode = 2;
    cfg.batch_size = 4;
    cfg.save_every_cycles = 0;
    let mut t = Trainer::new(
        cfg,
        RunOptions {
            run_dir: dir.path().to_path_buf(),
            ..Default::default()
        },
    )
    .unwrap();
    t.run().unwrap();
    let cycles =
        clmarl::train::run::metrics::read_jsonl(&dir.path().join("metrics.jsonl")).unwrap();
    let last = cycles.last().unwrap().env_steps;
    let curves = clmarl::app::dashboard::Curves {
        name: "the run".into(),
        cycles: cycles.clone(),
        l_toler: 0.2,
    };
    // Tall enough that the learning plot (below three others) is on screen.
    let mut h = Harness::builder()
        .with_size((1200.0, 1600.0))
        .build_ui_state(
            |ui, d: &mut Dashboard| d.ui(ui),
            Dashboard::finished_run(curves, ReplayTab::default()),
        );
    h.step();
    let heading = format!(
        "the run: {} evaluation cycles, to env step {last}",
        cycles.len()
    );
    assert!(h.query_by_label(&heading).is_some(), "no '{heading}'");
    assert!(h.query_by_label("Training level d_t").is_some());
    // The picker offers every metric; choosing one changes the learning plot's metric.
    h.get_by_label("metric").click();
    h.step();
    h.get_by_label("epsilon (exploration)").click();
    h.step();
    assert_eq!(
        h.state().plot_choice.metric,
        clmarl::app::dashboard::plots::Metric::Epsilon
    );
}
