//! The training loop end to end: determinism, kill-and-resume, NaN handling, learning,
//! evaluation of a checkpoint, and the pinned difficulty reaching the arena.

mod common;
#[path = "common/reseal.rs"]
mod reseal;

use clmarl::arena::Difficulty;
use clmarl::train::config::TrainConfig;
use clmarl::train::run::metrics::{CycleRecord, read_jsonl};
use clmarl::train::run::telemetry::{Command, Sink};
use clmarl::train::run::trainer::{RunOptions, Trainer};
use common::{clmarl, text};
use std::path::Path;
use std::process::Command as Proc;
use std::sync::{Arc, Mutex};

fn small(method: &str, t_max: u64) -> TrainConfig {
    let mut c = TrainConfig::pymarl();
    c.apply_method(method).unwrap();
    c.map = "3m".into();
    c.seed = 11;
    c.t_max = t_max;
    c.test_interval = 500;
    c.test_nepisode = 4;
    c.batch_size = 8;
    c.buffer_size = 200;
    c.save_every_cycles = 1;
    c.target_update_interval = 20;
    c
}

fn trainer(cfg: TrainConfig, dir: &Path) -> Trainer {
    Trainer::new(
        cfg,
        RunOptions {
            run_dir: dir.to_path_buf(),
            ..Default::default()
        },
    )
    .unwrap()
}

fn run(cfg: TrainConfig, dir: &Path) -> Vec<CycleRecord> {
    let mut t = trainer(cfg, dir);
    t.run().unwrap();
    read_jsonl(&dir.join("metrics.jsonl")).unwrap()
}

/// Metrics without the wall-clock fields.
fn comparable(rs: &[CycleRecord]) -> Vec<CycleRecord> {
    rs.iter()
        .map(|r| CycleRecord {
            wall_time_s: 0.0,
            steps_per_second: 0.0,
            ..r.clone()
        })
        .collect()
}

#[test]
fn two_runs_with_one_seed_are_identical() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let ra = run(small("qmix+flexdiff", 2000), a.path());
    let rb = run(small("qmix+flexdiff", 2000), b.path());
    assert!(ra.len() >= 4);
    assert!(ra.iter().any(|r| r.loss.is_some()), "training happened");
    assert_eq!(comparable(&ra), comparable(&rb));
    assert!(
        ra[1].fd_mu_w.is_some() && ra[1].cur_win_rate.is_some(),
        "curriculum fields logged"
    );
    let csv = std::fs::read_to_string(a.path().join("metrics.csv")).unwrap();
    assert_eq!(csv.lines().count(), ra.len() + 1);
    assert!(csv.lines().next().unwrap().contains("test_win_rate"));
    let cfg = std::fs::read_to_string(a.path().join("config.toml")).unwrap();
    assert!(cfg.contains("schedule = \"flexdiff\""));
    // The run says where its wall time went, just before its end: at least its updates,
    // every phase's share named.
    let events: Vec<String> = std::fs::read_to_string(a.path().join("events.jsonl"))
        .unwrap()
        .lines()
        .map(String::from)
        .collect();
    let timing = &events[events.len() - 2];
    assert!(timing.contains("\"kind\":\"timing\""), "{timing}");
    let ratio: f64 = timing
        .split(" s of wall time, ")
        .nth(1)
        .and_then(|t| t.split("x its updates").next())
        .and_then(|r| r.parse().ok())
        .unwrap_or_else(|| panic!("no ratio in {timing}"));
    assert!(ratio >= 1.0, "{timing}");
    for phase in ["updates", "acting", "evaluation", "checkpoints", "the rest"] {
        assert!(timing.contains(&format!("{phase} ")), "{phase} in {timing}");
    }
}

#[test]
fn a_killed_run_resumes_to_the_uninterrupted_result() {
    let exe = env!("CARGO_BIN_EXE_clmarl");
    let full = tempfile::tempdir().unwrap();
    let reference = run(small("qmix", 3000), full.path());
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    let cfg_path = dir.path().join("cfg.toml");
    std::fs::write(&cfg_path, small("qmix", 3000).to_toml().unwrap()).unwrap();
    let mut child = Proc::new(exe)
        .args([
            "train",
            "--quiet",
            "--headless",
            "--config",
            cfg_path.to_str().unwrap(),
            "--method",
            "qmix",
        ])
        .args(["--run-dir", run_dir.to_str().unwrap()])
        .spawn()
        .unwrap();
    // Kill it (SIGKILL) once it has written its third checkpoint.
    let latest = run_dir.join("checkpoints/latest");
    let start = std::time::Instant::now();
    loop {
        let n = std::fs::read_to_string(&latest).unwrap_or_default();
        if n.trim() >= "cycle_000003" || start.elapsed().as_secs() > 120 {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.kill().unwrap();
    let _ = child.wait();
    let killed = read_jsonl(&run_dir.join("metrics.jsonl")).unwrap();
    assert!(
        killed.len() < reference.len(),
        "the child was killed before the end"
    );
    // Resuming on a device this machine lacks is refused and touches nothing.
    let dir_arg = run_dir.to_str().unwrap();
    if clmarl::train::learn::device::cuda_status().is_err() {
        let out = clmarl(&["train", "--quiet", "--resume", dir_arg, "--device", "cuda"]);
        assert!(!out.status.success());
        assert!(text(&out).contains("--device cpu"), "{}", text(&out));
        assert_eq!(read_jsonl(&run_dir.join("metrics.jsonl")).unwrap(), killed);
    }
    let out = clmarl(&["train", "--quiet", "--resume", dir_arg, "--device", "cpu"]);
    assert!(out.status.success(), "{}", text(&out));
    let resumed = read_jsonl(&run_dir.join("metrics.jsonl")).unwrap();
    assert_eq!(comparable(&resumed), comparable(&reference));
    let events = std::fs::read_to_string(run_dir.join("events.jsonl")).unwrap();
    assert!(events.contains("\"resume\""));
}

/// A finished run continued in the binary with `--set t_max=3000`; its events.
fn extend_to_3000(dir: &Path) -> String {
    let out = clmarl(&[
        "train",
        "--quiet",
        "--resume",
        dir.to_str().unwrap(),
        "--set",
        "t_max=3000",
    ]);
    assert!(out.status.success(), "{}", text(&out));
    std::fs::read_to_string(dir.join("events.jsonl")).unwrap()
}

/// The latest checkpoint's state.json as a build before runs kept the state before
/// their end evaluation wrote it.
fn forget_the_state_before_the_end(dir: &Path) {
    let ckpt = clmarl::train::run::checkpoint::latest(dir).unwrap();
    let path = ckpt.join("state.json");
    let mut state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let kept = state.as_object_mut().unwrap().remove("before_end_eval");
    assert!(
        kept.is_some(),
        "the run kept the state before its end evaluation"
    );
    std::fs::write(&path, serde_json::to_string(&state).unwrap()).unwrap();
    reseal::reseal(&ckpt);
}

#[test]
fn a_finished_run_continued_to_a_longer_budget_is_the_longer_run() {
    for method in ["qmix", "qmix+flexdiff"] {
        let long = run(small(method, 3000), tempfile::tempdir().unwrap().path());
        // 1700 env steps end between the evaluations due every 500: the run's end
        // evaluation is one the 3000-step run never plays.
        let dir = tempfile::tempdir().unwrap();
        let short = run(small(method, 1700), dir.path());
        let (end, before) = (&short[short.len() - 1], &short[short.len() - 2]);
        assert!(end.env_steps - before.env_steps < 500, "{method}: {end:?}");
        assert!(long.iter().all(|r| r.env_steps != end.env_steps));
        let events = extend_to_3000(dir.path());
        assert!(events.contains("never plays"), "{method}: {events}");
        let extended = read_jsonl(&dir.path().join("metrics.jsonl")).unwrap();
        assert_eq!(comparable(&extended), comparable(&long), "{method}");
    }
    // A checkpoint of an earlier build on a fixed level: the state is rebuilt from the
    // end row; every evaluation and every training figure but the next row's means the same.
    let long = run(small("qmix", 3000), tempfile::tempdir().unwrap().path());
    let dir = tempfile::tempdir().unwrap();
    let short = run(small("qmix", 1700), dir.path());
    forget_the_state_before_the_end(dir.path());
    let events = extend_to_3000(dir.path());
    assert!(events.contains("rebuilt from its row"), "{events}");
    let extended = comparable(&read_jsonl(&dir.path().join("metrics.jsonl")).unwrap());
    let long = comparable(&long);
    assert_eq!(extended.len(), long.len());
    let next = short.len() - 1;
    for (k, (a, b)) in extended.iter().zip(&long).enumerate() {
        if k != next {
            assert_eq!(a, b, "row {k}");
            continue;
        }
        let close = |x: Option<f64>, y: Option<f64>| {
            let (x, y) = (x.unwrap(), y.unwrap());
            (x - y).abs() <= 1e-9 * y.abs().max(1.0)
        };
        assert!(
            close(a.loss, b.loss) && close(a.train_return, b.train_return),
            "{a:?} {b:?}"
        );
        assert_eq!(a.train_episodes, b.train_episodes);
        let same = CycleRecord {
            loss: b.loss,
            td_loss: b.td_loss,
            grad_norm: b.grad_norm,
            td_error_abs: b.td_error_abs,
            q_taken_mean: b.q_taken_mean,
            target_mean: b.target_mean,
            train_return: b.train_return,
            train_win_rate: b.train_win_rate,
            ..a.clone()
        };
        assert_eq!(&same, b, "row {k} but for its training means");
    }
    // A curriculum's end evaluation moved FlexDiff: without the state it stays, and the
    // run says it is not the longer run.
    let dir = tempfile::tempdir().unwrap();
    run(small("qmix+flexdiff", 1700), dir.path());
    forget_the_state_before_the_end(dir.path());
    let events = extend_to_3000(dir.path());
    assert!(events.contains("it is not that run"), "{events}");
}

#[test]
fn a_non_finite_loss_stops_with_a_clear_error_and_keeps_the_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = small("qmix", 20_000);
    cfg.lr = 1e30;
    let mut t = trainer(cfg, dir.path());
    let err = t.run().unwrap_err().to_string();
    assert!(err.contains("not finite"), "{err}");
    assert!(err.contains("last good checkpoint"), "{err}");
    let latest = clmarl::train::run::checkpoint::latest(dir.path()).unwrap();
    assert!(latest.join("model.safetensors").exists());
    // The advice can be followed as given: a resume with a lower lr trains on.
    assert!(
        err.contains("--resume") && err.contains("--set lr="),
        "{err}"
    );
    drop(t);
    let at = clmarl::train::run::checkpoint::read_state_steps(&latest).unwrap();
    let sets = ["lr=0.0005".to_string(), format!("t_max={}", at + 600)];
    let opts = RunOptions::default();
    let mut resumed = Trainer::resume_with(dir.path(), opts, &sets).unwrap();
    resumed.run().unwrap();
    assert!(resumed.state.t_env >= at + 600);
}

#[derive(Clone, Default)]
struct Levels(Arc<Mutex<Vec<u8>>>);
impl Sink for Levels {
    fn on_episode(
        &mut self,
        _o: &clmarl::train::run::runner::EpisodeOutcome,
        _t: u64,
        _e: u64,
        d: u8,
        _eps: f64,
    ) {
        self.0.lock().unwrap().push(d);
    }
}

#[test]
fn pinned_difficulty_reaches_the_arena_from_the_next_episode() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = small("qmix+flexdiff", 400);
    let mut t = trainer(cfg, dir.path());
    let levels = Levels::default();
    t.add_sink(Box::new(levels.clone()));
    let (tx, rx) = crossbeam::channel::unbounded();
    t.set_commands(rx);
    assert_eq!(t.difficulty().level(), 5, "FlexDiff starts at 5");
    t.train_episode().unwrap();
    tx.send(Command::Pin(Difficulty::new(3).unwrap()).into())
        .unwrap();
    t.run().unwrap();
    let seen = levels.0.lock().unwrap().clone();
    assert_eq!(seen[0], 5);
    assert!(seen[1..].iter().all(|&d| d == 3), "{seen:?}");
    let recs = read_jsonl(&dir.path().join("metrics.jsonl")).unwrap();
    assert_eq!(recs.last().unwrap().pinned, Some(3));
    assert_eq!(recs.last().unwrap().fd_decision.as_deref(), Some("pinned"));
}

#[test]
fn qmix_learns_3m_and_eval_reads_the_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = TrainConfig::pymarl();
    cfg.apply_method("qmix").unwrap();
    cfg.seed = 3;
    cfg.t_max = 25_000;
    cfg.test_interval = 5_000;
    cfg.test_nepisode = 16;
    cfg.epsilon_anneal_time = 20_000;
    let recs = run(cfg, dir.path());
    let first = &recs[0];
    let best = recs.iter().map(|r| r.test_return).fold(0.0, f64::max);
    assert!(
        first.test_return < 3.0,
        "untrained return {}",
        first.test_return
    );
    assert!(
        best >= first.test_return + 4.0,
        "no clear improvement: {:?}",
        recs.iter().map(|r| r.test_return).collect::<Vec<_>>()
    );
    let ckpt = dir.path().to_str().unwrap();
    // `clmarl eval` of the checkpoint, 8 episodes, with more arguments, as JSON.
    let eval = |more: &[&str]| -> serde_json::Value {
        let mut args = vec!["eval", "--checkpoint", ckpt, "--episodes", "8", "--json"];
        args.extend_from_slice(more);
        let out = clmarl(&args);
        assert!(out.status.success(), "{}", text(&out));
        serde_json::from_slice(&out.stdout).unwrap()
    };
    let v = eval(&[]);
    assert_eq!(v["episodes"], 8);
    assert!(v["mean_return"].as_f64().unwrap() > first.test_return);
    // Several levels: one object per level, and level 7's the same as evaluated alone.
    let many = eval(&["--difficulty", "7,1-2"]);
    let levels: Vec<_> = many
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["difficulty"].as_u64())
        .collect();
    assert_eq!(levels, [Some(1), Some(2), Some(7)]);
    assert_eq!(many[2], v);
    assert!(
        many[0]["mean_return"] != v["mean_return"],
        "levels 1 and 7 gave the same episodes"
    );
    // Every episode's end, one line each: they add up to the summaries.
    let ends_file = dir.path().join("episodes.jsonl");
    let with_ends = eval(&[
        "--difficulty",
        "7,1-2",
        "--episodes-out",
        ends_file.to_str().unwrap(),
    ]);
    assert_eq!(with_ends, many);
    let ends: Vec<serde_json::Value> = std::fs::read_to_string(&ends_file)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(ends.len(), 24);
    for (summary, level_ends) in many.as_array().unwrap().iter().zip(ends.chunks(8)) {
        let level = summary["difficulty"].as_u64().unwrap();
        assert!(
            level_ends
                .iter()
                .all(|e| e["level"].as_u64() == Some(level))
        );
        let share = |key: &str| level_ends.iter().filter(|e| e[key] == true).count() as f64 / 8.0;
        assert_eq!(share("won"), summary["win_rate"].as_f64().unwrap());
        assert_eq!(
            share("timed_out"),
            summary["timeout_rate"].as_f64().unwrap()
        );
        let mean_return = level_ends
            .iter()
            .map(|e| e["episode_return"].as_f64().unwrap())
            .sum::<f64>()
            / 8.0;
        assert!((mean_return - summary["mean_return"].as_f64().unwrap()).abs() < 1e-9);
        for e in level_ends {
            let units = e["units"].as_array().unwrap();
            assert_eq!(units.len(), 6, "3m has 3 units a side");
            let alive = |team: &str| {
                units
                    .iter()
                    .filter(|u| u["team"] == team && u["health"].as_f64().unwrap() > 0.0)
                    .count() as u64
            };
            assert_eq!(e["allies_alive"].as_u64(), Some(alive("Ally")));
            assert_eq!(e["enemies_alive"].as_u64(), Some(alive("Enemy")));
            assert_eq!(
                e["nearest_enemy_distance"].is_null(),
                alive("Ally") == 0 || alive("Enemy") == 0
            );
        }
    }
    // With --rrd every episode is a battle of the recording, in the same order.
    let rrd = dir.path().join("eval.rrd");
    let recorded = eval(&["--difficulty", "7,1-2", "--rrd", rrd.to_str().unwrap()]);
    assert_eq!(recorded, many, "recording changes no episode");
    let out = clmarl(&["replay", rrd.to_str().unwrap(), "--list", "--json"]);
    assert!(out.status.success(), "{}", text(&out));
    let listed: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let battles = listed["battles"].as_array().unwrap();
    assert_eq!(battles.len(), ends.len());
    for (b, e) in battles.iter().zip(&ends) {
        assert_eq!(b["difficulty"], e["level"]);
        assert_eq!(b["steps"], e["steps"]);
        assert_eq!(b["outcome"] == "won", e["won"] == true, "{b} against {e}");
    }
    // A file that cannot be written is refused before any game is played.
    let out = clmarl(&[
        "eval",
        "--checkpoint",
        ckpt,
        "--episodes-out",
        "/nonexistent/dir/ends.jsonl",
    ]);
    assert!(!out.status.success());
    assert!(
        text(&out).contains("cannot write the episodes to /nonexistent/dir/ends.jsonl"),
        "{}",
        text(&out)
    );
    // Each episode of a level has a seed of its own.
    let seeds: std::collections::BTreeSet<u64> = ends[..8]
        .iter()
        .map(|e| e["env_seed"].as_u64().unwrap())
        .collect();
    assert_eq!(seeds.len(), 8);
    // The run played ladder v6 (the default); graded on v2, level 7 is the same level,
    // level 1 is not.
    let v2 = eval(&["--difficulty", "1,7", "--ladder", "v2"]);
    assert_eq!(v2[1], v);
    assert_ne!(v2[0], many[0]);
    // The same on v1; on the run's own v6, level 1 (level 7 with the agents' shots
    // landing twice on 80% of shots) deals the enemy more damage on the same seeds.
    let v1 = eval(&["--difficulty", "1,7", "--ladder", "v1"]);
    assert_eq!(v1[1], v);
    assert_ne!(v1[0], many[0]);
    assert!(
        many[0]["mean_return"].as_f64() > v["mean_return"].as_f64(),
        "{many:?} against {v}"
    );
}

#[test]
fn bad_input_is_refused_before_training() {
    let cases: &[(&[&str], &str)] = &[
        (&["train", "--map", "9x9", "--headless"], "unknown map"),
        (
            &["train", "--pin-difficulty", "11", "--headless"],
            "out of range",
        ),
        (
            &["train", "--method", "dqn", "--headless"],
            "unknown method",
        ),
        (
            &["train", "--set", "flexdiff.window=2", "--headless"],
            "at least 3",
        ),
        (
            &["train", "--set", "schedule=flexdiff:nope", "--headless"],
            "unknown FlexDiff preset",
        ),
        (
            &["eval", "--checkpoint", "/nonexistent"],
            "/nonexistent does not exist",
        ),
        (
            &[
                "eval",
                "--checkpoint",
                "/nonexistent",
                "--difficulty",
                "6-11",
            ],
            "out of range",
        ),
        (&["train", "--ui-nice", "20", "--headless"], "0..=19"),
        (
            &["train", "--device", "tpu", "--headless"],
            "unknown device 'tpu'",
        ),
        (
            &["train", "--set", "device=gpu", "--headless"],
            "unknown device 'gpu'",
        ),
        (
            &["train", "--init-from", "/nonexistent", "--headless"],
            "init_from = /nonexistent: no such checkpoint or run directory",
        ),
    ];
    for (args, needle) in cases {
        let out = clmarl(args);
        assert!(!out.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{args:?}: {err}");
    }
}

/// The state of the first step of cycle 0's recorded evaluation battles, in order.
#[derive(Clone, Default)]
struct FirstSteps(Arc<Mutex<Vec<Vec<f32>>>>);
impl Sink for FirstSteps {
    fn wants_battle(&self, cycle: u64, _kind: clmarl::train::run::telemetry::BattleKind) -> bool {
        cycle == 0
    }
    fn on_battle_step(&mut self, f: &clmarl::train::run::telemetry::StepFrame) {
        if f.label == "eval" && f.result.episode_step == 1 {
            self.0.lock().unwrap().push(f.env.state().to_vec());
        }
    }
}

/// The scheduler never decides on the test's episodes: at a curriculum level equal to
/// the test level, the curriculum evaluation plays seeds of its own (a run directory
/// from before reads as `test`, and replays the test's seeds, as it did).
#[test]
fn the_curriculum_evaluation_never_replays_the_test_episodes() {
    use clmarl::train::config::CurriculumSeeds;
    let first_battles = |seeds: CurriculumSeeds| {
        let dir = tempfile::tempdir().unwrap();
        let mut cfg = small("qmix+flexdiff", 1);
        cfg.flexdiff.d_start = 7;
        cfg.curriculum_eval_seeds = seeds;
        let mut t = trainer(cfg, dir.path());
        let seen = FirstSteps::default();
        t.add_sink(Box::new(seen.clone()));
        t.run().unwrap();
        let recs = read_jsonl(&dir.path().join("metrics.jsonl")).unwrap();
        assert_eq!((recs[0].difficulty, recs[0].test_difficulty), (7, 7));
        let s = seen.0.lock().unwrap().clone();
        assert_eq!(s.len(), 2, "the test's and the curriculum's first battle");
        s
    };
    let own = first_battles(CurriculumSeeds::Own);
    assert_ne!(own[0], own[1], "the curriculum replayed the test's episode");
    let shared = first_battles(CurriculumSeeds::Test);
    assert_eq!(shared[0], shared[1]);
    assert_eq!(own[0], shared[0], "the test's own episodes are unchanged");
}

/// CGRPA's size against the utilities and the KL term's share are logged every cycle,
/// so that a run says whether CGRPA could change learning at all.
#[test]
fn cgrpa_runs_log_how_far_they_move_the_utilities() {
    let dir = tempfile::tempdir().unwrap();
    let recs = run(small("qmix+cgrpa", 1500), dir.path());
    let trained: Vec<&CycleRecord> = recs.iter().filter(|r| r.loss.is_some()).collect();
    assert!(!trained.is_empty());
    for r in &trained {
        let (shift, kl) = (r.cgrpa_shift_rel.unwrap(), r.kl_share.unwrap());
        let want = 0.5 * (r.adv_mean.unwrap().powi(2) + r.adv_std.unwrap().powi(2)).sqrt()
            / r.q_taken_mean.unwrap().abs();
        assert!(
            (shift - want).abs() <= 1e-9 * want.max(1.0),
            "{shift} vs {want}"
        );
        // beta = 0.1 and a positive KL: the regulariser has a share, if a small one.
        assert!(shift > 0.0 && kl > 0.0 && kl < 1.0, "{shift} {kl}");
    }
    let plain = run(small("qmix", 1500), tempfile::tempdir().unwrap().path());
    assert!(
        plain
            .iter()
            .all(|r| r.cgrpa_shift_rel.is_none() && r.kl_share.is_none())
    );
}

/// The paper's method as written (policy-gradient term, target-network argmax, the
/// paper's FlexDiff rule with the zeta gate) trains end to end and says so in its config.
#[test]
fn cl_marl_paper_trains_and_its_config_names_its_rule() {
    let dir = tempfile::tempdir().unwrap();
    let recs = run(small("cl-marl-paper", 1500), dir.path());
    assert!(recs.iter().any(|r| r.loss.is_some_and(f64::is_finite)));
    assert!(
        recs.iter()
            .all(|r| r.cgrpa_shift_rel.is_some() || r.loss.is_none())
    );
    let cfg = std::fs::read_to_string(dir.path().join("config.toml")).unwrap();
    for line in [
        "method = \"cl-marl-paper\"",
        "zeta_gate = true",
        "pg_coef = 1.0",
        "target_argmax = \"target\"",
        "window = 20",
    ] {
        assert!(cfg.contains(line), "{line} not in\n{cfg}");
    }
}

/// Every tensor of a learner's agent and mixer, by name.
fn weights(t: &Trainer) -> Vec<(String, Vec<f32>)> {
    let mut out = Vec::new();
    for (prefix, vs) in [
        ("agent", &t.learner.agent_vs),
        ("mixer", &t.learner.mixer_vs),
    ] {
        for (name, v) in vs.variables() {
            let flat: Vec<f32> = Vec::try_from(v.flatten(0, -1)).unwrap();
            out.push((format!("{prefix}.{name}"), flat));
        }
    }
    out.sort_by(|a, b| a.0.cmp(&b.0));
    out
}

#[test]
fn a_run_can_start_from_another_runs_model() {
    let (a, b, c) = (
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
    );
    let mut src = trainer(small("qmix", 1_000), a.path());
    src.run().unwrap();
    let trained = weights(&src);
    drop(src);
    // A fresh run at level 8 from that run's latest checkpoint starts with its weights.
    let mut cfg = small("qmix", 1_000);
    cfg.seed = 12;
    cfg.schedule = "fixed:8".parse().unwrap();
    cfg.init_from = Some(a.path().to_path_buf());
    let t = trainer(cfg.clone(), b.path());
    assert_eq!(weights(&t), trained);
    let events = std::fs::read_to_string(b.path().join("events.jsonl")).unwrap();
    assert!(
        events.contains(r#""kind":"init""#) && events.contains("trained 10"),
        "{events}"
    );
    let saved = TrainConfig::of_run(b.path()).unwrap();
    assert_eq!(saved.init_from.as_deref(), Some(a.path()));
    drop(t);
    // A checkpoint named from inside RUN/checkpoints (a relative `cycle_N`) evaluates.
    let ckpts = a.path().join("checkpoints");
    let name = std::fs::read_to_string(ckpts.join("latest")).unwrap();
    let out = Proc::new(env!("CARGO_BIN_EXE_clmarl"))
        .args(["eval", "--episodes", "2", "--checkpoint", name.trim()])
        .current_dir(&ckpts)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    // Without init_from the same seed starts elsewhere.
    cfg.init_from = None;
    let fresh = trainer(cfg.clone(), c.path());
    assert_ne!(weights(&fresh), trained);
    drop(fresh);
    // Another map's model is refused, with the reason, and leaves no run behind.
    let d = tempfile::tempdir().unwrap();
    let mut other = cfg;
    other.map = "2s3z".into();
    other.init_from = Some(a.path().to_path_buf());
    let err = Trainer::new(
        other,
        RunOptions {
            run_dir: d.path().join("run"),
            ..Default::default()
        },
    )
    .err()
    .unwrap();
    assert!(
        format!("{err:#}").contains("carries over only to the same map"),
        "{err:#}"
    );
    assert!(!d.path().join("run").exists());
}

/// `clmarl train` for 50 env steps of QMIX on 3m into `run_dir`, with `more` arguments
/// and `env` variables: the config the run recorded, and what it said.
fn train_50_steps(run_dir: &Path, more: &[&str], env: &[(&str, &str)]) -> (TrainConfig, String) {
    let mut args = vec!["train", "--map", "3m", "--method", "qmix", "--steps", "50"];
    args.extend_from_slice(&[
        "--headless",
        "--no-rrd",
        "--run-dir",
        run_dir.to_str().unwrap(),
    ]);
    args.extend_from_slice(more);
    let out = Proc::new(env!("CARGO_BIN_EXE_clmarl"))
        .envs(env.iter().copied())
        .args(&args)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    (TrainConfig::of_run(run_dir).unwrap(), text(&out))
}

/// Where the fused kernels would run on their slow portable path, a new run trains with
/// libtorch's ops, says so, and records it; a config that names `fused_kernels` keeps it.
#[test]
fn a_cpu_without_fast_kernels_trains_with_libtorchs_ops() {
    let dir = tempfile::tempdir().unwrap();
    let portable = [("CLMARL_SIMD", "portable")];
    let run = |name: &str, more: &[&str]| {
        let (cfg, said) = train_50_steps(&dir.path().join(name), more, &portable);
        (cfg.fused_kernels, said)
    };
    let (fused, said) = run("auto", &[]);
    assert!(!fused, "{said}");
    assert!(said.contains("slower than libtorch's ops"), "{said}");
    let (fused, said) = run("asked", &["--set", "fused_kernels=true"]);
    assert!(fused, "{said}");
    assert!(!said.contains("slower than libtorch's ops"), "{said}");
}

/// `episodes_per_update` (pymarl2's `batch_size_run`): the loop trains once after every
/// that many episodes, once the buffer holds a batch, as pymarl2's parallel runner and
/// loop do; the `smacv2` preset is pymarl2's qmix.yaml as SMACv2 runs it.
#[test]
fn one_update_follows_every_episodes_per_update_episodes() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = small("qmix", 1500);
    cfg.episodes_per_update = 4;
    let rs = run(cfg.clone(), dir.path());
    for r in &rs {
        // Episodes e = batch_size..=episodes with e % 4 == 0 each made one update.
        let (from, to) = (cfg.batch_size as u64, r.episodes);
        let expected = (from..=to).filter(|e| e % 4 == 0).count() as u64;
        assert_eq!(r.updates, expected, "cycle {}: {r:?}", r.cycle);
    }
    assert!(rs.last().unwrap().updates > 0);
    let s = TrainConfig::preset("smacv2").unwrap();
    assert_eq!(
        (s.batch_size, s.episodes_per_update, s.buffer_size),
        (128, 8, 5000)
    );
    assert_eq!((s.td_lambda, s.epsilon_anneal_time), (Some(0.4), 100_000));
    assert!(
        TrainConfig::preset("smacv3")
            .unwrap_err()
            .to_string()
            .contains("smacv2")
    );
}

/// New runs play ladder v10 on the mechanics it was graded on (SC2's), and say nothing
/// about it; a run that plays another game than its ladder was graded on is told so,
/// and its config records what it played.
#[test]
fn a_run_is_told_when_its_ladder_was_graded_on_other_mechanics() {
    let dir = tempfile::tempdir().unwrap();
    let run = |name: &str, more: &[&str]| train_50_steps(&dir.path().join(name), more, &[]);
    use clmarl::arena::{Ladder, mechanics::Mechanics};
    let (cfg, said) = run("new", &[]);
    assert_eq!(
        (cfg.env.ladder, cfg.env.mechanics),
        (Ladder::V13, Mechanics::SC2)
    );
    assert!(!said.contains("was graded on"), "{said}");
    let (cfg, said) = run("first-rules", &["--set", "env.mechanics=arena"]);
    assert_eq!(cfg.env.mechanics, Mechanics::default());
    assert!(said.contains("ladder v13 was graded on SC2's mechanics (sc2), and this run plays the arena's first rules (arena)"), "{said}");
    let (cfg, said) = run(
        "v6",
        &["--set", "env.mechanics=arena", "--set", "env.ladder=v6"],
    );
    assert_eq!(
        (cfg.env.ladder, cfg.env.mechanics),
        (Ladder::V6, Mechanics::default())
    );
    assert!(!said.contains("was graded on"), "{said}");
}
