//! A run is never lost: each test breaks a run the way a hostile user or a flaky machine
//! does (SIGKILL at a named point, a full disk, a scribbled file, a foreign directory,
//! bad values) and asserts from the run's files that nothing was lost or overwritten.
//! The kill and disk-full hooks are `src/train/run/durable.rs`'s test-only env variables.

mod common;
#[path = "common/reseal.rs"]
mod reseal;

use clmarl::train::config::TrainConfig;
use clmarl::train::run::checkpoint;
use clmarl::train::run::metrics::{CycleRecord, read_jsonl};
use clmarl::train::run::trainer::{RunOptions, Trainer};
use common::text;
use reseal::reseal;
use std::collections::BTreeMap;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const KILL: &str = "CLMARL_FAULT_KILL_AT";
const DISK: &str = "CLMARL_FAULT_DISK_BYTES";

/// A short curriculum run whose FlexDiff acts (window 3), a checkpoint every cycle.
fn small(t_max: u64) -> TrainConfig {
    let mut c = TrainConfig::pymarl();
    c.apply_method("qmix+flexdiff").unwrap();
    c.map = "3m".into();
    c.seed = 5;
    c.t_max = t_max;
    c.test_interval = 500;
    c.test_nepisode = 4;
    c.batch_size = 8;
    c.buffer_size = 200;
    c.save_every_cycles = 1;
    c.save_every_secs = 0;
    c.target_update_interval = 20;
    c.flexdiff.window = 3;
    c
}

fn run_in_process(cfg: TrainConfig, dir: &Path) -> Vec<CycleRecord> {
    let mut t = Trainer::new(
        cfg,
        RunOptions {
            run_dir: dir.to_path_buf(),
            ..Default::default()
        },
    )
    .unwrap();
    t.run().unwrap();
    read_jsonl(&dir.join("metrics.jsonl")).unwrap()
}

fn clmarl_env(args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_clmarl"));
    c.args(args).env_remove(KILL).env_remove(DISK);
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().expect("run clmarl")
}

/// `clmarl train` on `cfg` into `run_dir` (headless, quiet).
fn start(cfg: &TrainConfig, run_dir: &Path, extra: &[&str], env: &[(&str, &str)]) -> Output {
    let cfg_path = run_dir.with_extension("toml");
    std::fs::write(&cfg_path, cfg.to_toml().unwrap()).unwrap();
    let mut args = vec![
        "train",
        "--quiet",
        "--headless",
        "--config",
        cfg_path.to_str().unwrap(),
        "--run-dir",
        run_dir.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    clmarl_env(&args, env)
}

fn resume(run_dir: &Path, extra: &[&str], env: &[(&str, &str)]) -> Output {
    let mut args = vec!["train", "--quiet", "--resume", run_dir.to_str().unwrap()];
    args.extend_from_slice(extra);
    clmarl_env(&args, env)
}

fn killed(o: &Output) -> bool {
    o.status.signal() == Some(9)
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

/// The latest checkpoint's state without its wall time and the config it records.
fn final_state(run_dir: &Path) -> serde_json::Value {
    let p = checkpoint::latest(run_dir)
        .unwrap()
        .join(checkpoint::STATE_FILE);
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap();
    // The config it trained with differs by `save_every_secs` where a test sets it; the
    // state kept from before the end evaluation holds both too.
    let o = v.as_object_mut().unwrap();
    if let Some(before) = o.get_mut("before_end_eval").and_then(|b| b.as_object_mut()) {
        before.remove("wall_time_s");
        before.remove("config");
    }
    o.remove("wall_time_s");
    o.remove("config");
    v
}

/// Every file under `dir` with its size, for "nothing changed" assertions.
fn listing(dir: &Path) -> BTreeMap<PathBuf, u64> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if p.ends_with(".lock") {
                // The run lock holds the pid of whoever opened the run last.
            } else {
                let len = std::fs::metadata(&p).unwrap().len();
                out.insert(p.strip_prefix(dir).unwrap().to_path_buf(), len);
            }
        }
    }
    out
}

#[test]
fn a_run_killed_anywhere_resumes_bit_for_bit_and_keeps_its_recording() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = small(2500);
    let reference = run_in_process(cfg.clone(), &tmp.path().join("reference"));
    assert!(reference.len() >= 6, "{}", reference.len());
    assert!(
        reference
            .iter()
            .any(|r| r.fd_momentum.is_some_and(|m| m != 0.0)),
        "FlexDiff's state (floats) is exercised"
    );
    let want_state = final_state(&tmp.path().join("reference"));
    // (where the kill lands, checkpoints by wall time every N s: 0 = by cycles only;
    // with 1 s a checkpoint can fall mid-cycle, and training must not notice).
    for (point, secs) in [
        ("after-cycle:2", 0),
        ("after-episode:45", 0),
        ("checkpoint-written:1", 0),
        ("checkpoint-written:3", 0),
        ("before-rename:9", 0),
        ("checkpoint-latest:2", 0),
        ("checkpoint-exchanged:1", 0),
        ("after-episode:60", 1),
    ] {
        let dir = tmp
            .path()
            .join(format!("{}-{secs}", point.replace(':', "-")));
        let cfg = TrainConfig {
            save_every_secs: secs,
            ..cfg.clone()
        };
        let first = start(&cfg, &dir, &[], &[(KILL, point)]);
        assert!(killed(&first), "{point}: not killed: {}", text(&first));
        let recorded = std::fs::read(dir.join("recording.rrd")).unwrap();
        let out = resume(&dir, &[], &[]);
        assert!(out.status.success(), "{point}: {}", text(&out));
        let got = read_jsonl(&dir.join("metrics.jsonl")).unwrap();
        assert_eq!(comparable(&got), comparable(&reference), "{point}");
        assert_eq!(final_state(&dir), want_state, "{point}");
        // The resume recorded to a part of its own; the first part is untouched.
        assert_eq!(
            std::fs::read(dir.join("recording.rrd")).unwrap(),
            recorded,
            "{point}"
        );
        assert!(dir.join("recording-001.rrd").exists(), "{point}");
        if point == "after-cycle:2" {
            let listed = clmarl_env(&["replay", "--list", dir.to_str().unwrap()], &[]);
            let said = text(&listed);
            assert!(listed.status.success(), "{said}");
            assert!(
                said.contains("recording.rrd:") && said.contains("recording-001.rrd:"),
                "{said}"
            );
            let rows = |p: &Path| {
                clmarl::viz::read::Recording::open(p)
                    .unwrap()
                    .row_count("/test/win_rate")
            };
            // Cycles 0-1 were logged before the kill (the second pass after a cycle);
            // the resume went on from the checkpoint after cycle 0 and logged 1 on.
            assert_eq!(rows(&dir.join("recording.rrd")), 2);
            assert_eq!(rows(&dir.join("recording-001.rrd")), reference.len() - 1);
        }
        if point == "checkpoint-written:1" {
            let events = std::fs::read_to_string(dir.join("events.jsonl")).unwrap();
            assert!(
                events.contains("adopted the complete checkpoint"),
                "{events}"
            );
        }
    }
}

#[test]
fn an_existing_rrd_is_never_overwritten_silently() {
    let tmp = tempfile::tempdir().unwrap();
    let rrd = tmp.path().join("mine.rrd");
    std::fs::write(&rrd, b"precious").unwrap();
    let run_dir = tmp.path().join("run");
    let out = start(
        &small(500),
        &run_dir,
        &["--rrd", rrd.to_str().unwrap()],
        &[],
    );
    assert!(!out.status.success());
    assert!(text(&out).contains("--replace-rrd"), "{}", text(&out));
    assert_eq!(std::fs::read(&rrd).unwrap(), b"precious");
    assert!(!run_dir.exists(), "nothing was started");
}

/// A finished run's checkpoints, to damage in the tests below.
fn finished_run(dir: &Path) -> PathBuf {
    run_in_process(small(1500), dir);
    checkpoint::latest(dir).unwrap()
}

fn resume_err(dir: &Path) -> String {
    match Trainer::resume(dir, RunOptions::default()) {
        Ok(_) => panic!("{} resumed", dir.display()),
        Err(e) => format!("{e:#}"),
    }
}

/// A resumed run reads its replay buffer when it starts running (on the thread that
/// trains, docs/training.md "Memory"); a checkpoint taken before that still holds every
/// episode it resumed with, never an empty buffer.
#[test]
fn a_checkpoint_before_a_resumed_run_runs_keeps_its_buffer() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    run_in_process(small(1500), &run);
    let resumed_from = checkpoint::resume_point(&run).unwrap().dir;
    let (before, _) = checkpoint::load_checkpoint_buffer(&resumed_from)
        .unwrap()
        .unwrap();
    assert!(before.len() >= 20, "{} episodes", before.len());
    let mut t = Trainer::resume_with(&run, RunOptions::default(), &["t_max=3000".into()]).unwrap();
    let saved = t.checkpoint().unwrap();
    let (after, _) = checkpoint::load_checkpoint_buffer(&saved).unwrap().unwrap();
    assert_eq!(after.len(), before.len());
    assert_eq!(after.inserted(), before.inserted());
    assert!(after.episodes_ref() == before.episodes_ref());
}

#[test]
fn a_damaged_checkpoint_is_an_error_naming_the_file_and_resume_falls_back() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let latest = finished_run(dir);
    let name = |p: &Path| p.file_name().unwrap().to_string_lossy().to_string();
    let model = latest.join(checkpoint::MODEL_FILE);
    let good = std::fs::read(&model).unwrap();

    // One changed byte in the model: the checksum names the file; the resume falls back
    // to the newest complete checkpoint and says what it did.
    let mut bad = good.clone();
    let mid = bad.len() / 2;
    bad[mid] ^= 0x40;
    std::fs::write(&model, &bad).unwrap();
    let err = checkpoint::verify(&latest).unwrap_err().to_string();
    assert!(
        err.contains("model.safetensors") && err.contains("damaged"),
        "{err}"
    );
    let point = checkpoint::resume_point(dir).unwrap();
    assert_ne!(point.dir, latest);
    let note = point.note.unwrap();
    assert!(
        note.contains("not usable") && note.contains("model.safetensors"),
        "{note}"
    );
    assert!(
        note.contains("no replay buffer"),
        "older checkpoints keep no buffer: {note}"
    );
    std::fs::write(&model, &good).unwrap();
    std::fs::write(dir.join("checkpoints/latest"), name(&latest).as_bytes()).unwrap();

    // Truncated state and buffer files (the buffer's index, and a segment of it).
    let index: clmarl::train::run::buffer_log::BufferIndex = serde_json::from_str(
        &std::fs::read_to_string(latest.join(checkpoint::BUFFER_INDEX)).unwrap(),
    )
    .unwrap();
    let segment = index.segments.last().unwrap().manifest_name();
    for file in [
        checkpoint::STATE_FILE,
        checkpoint::BUFFER_INDEX,
        segment.as_str(),
    ] {
        let p = latest.join(file);
        let full = std::fs::read(&p).unwrap();
        std::fs::write(&p, &full[..full.len() / 2]).unwrap();
        let err = checkpoint::verify(&latest).unwrap_err().to_string();
        assert!(err.contains(file) && err.contains("truncated"), "{err}");
        std::fs::write(&p, &full).unwrap();
    }
    checkpoint::verify(&latest).unwrap();

    // Without a manifest nothing can be checked: the checkpoint is refused by name, a
    // resume falls back to the newest checked one, eval and init_from refuse it.
    let manifest = latest.join(checkpoint::MANIFEST_FILE);
    let kept_manifest = std::fs::read(&manifest).unwrap();
    std::fs::remove_file(&manifest).unwrap();
    let err = format!("{:#}", checkpoint::verify(&latest).unwrap_err());
    assert!(
        err.contains("manifest.json") && err.contains("not used"),
        "{err}"
    );
    let point = checkpoint::resume_point(dir).unwrap();
    assert_ne!(point.dir, latest);
    assert!(point.note.unwrap().contains("manifest.json"));
    let err = format!("{:#}", checkpoint::resolve(&latest).unwrap_err());
    assert!(err.contains("manifest.json"), "{err}");
    std::fs::write(&manifest, &kept_manifest).unwrap();
    std::fs::write(dir.join("checkpoints/latest"), name(&latest).as_bytes()).unwrap();

    // NaNs in a tensor under a manifest that matches them (weights that diverged before
    // the save): not usable either, and a resume falls back past them.
    let mut nan = good.clone();
    let n = nan.len();
    for k in 0..6 {
        nan[n - 4 * (k + 1)..n - 4 * k].copy_from_slice(&f32::NAN.to_le_bytes());
    }
    std::fs::write(&model, &nan).unwrap();
    reseal(&latest);
    checkpoint::verify(&latest).unwrap();
    let point = checkpoint::resume_point(dir).unwrap();
    assert_ne!(point.dir, latest);
    let note = point.note.unwrap();
    assert!(
        note.contains("non-finite") && note.contains("model.safetensors"),
        "{note}"
    );
    std::fs::write(&model, &good).unwrap();
    std::fs::write(&manifest, kept_manifest).unwrap();
    std::fs::write(dir.join("checkpoints/latest"), name(&latest).as_bytes()).unwrap();

    // `latest` pointing at nothing (a crash between two renames of an older layout).
    std::fs::write(dir.join("checkpoints/latest"), b"cycle_999999").unwrap();
    let point = checkpoint::resume_point(dir).unwrap();
    assert_eq!(
        point.dir, latest,
        "the newest complete one, with its buffer"
    );
    assert_eq!(
        std::fs::read_to_string(dir.join("checkpoints/latest")).unwrap(),
        name(&latest)
    );

    // A complete checkpoint a crash left under its temporary name is adopted.
    let tmp_ckpt = dir.join("checkpoints/.tmp-cycle_000777");
    std::fs::create_dir(&tmp_ckpt).unwrap();
    for e in std::fs::read_dir(&latest).unwrap() {
        let p = e.unwrap().path();
        std::fs::copy(&p, tmp_ckpt.join(p.file_name().unwrap())).unwrap();
    }
    std::fs::write(dir.join("checkpoints/latest"), b"cycle_999999").unwrap();
    let point = checkpoint::resume_point(dir).unwrap();
    assert_eq!(point.dir, dir.join("checkpoints/cycle_000777"));
    assert!(point.note.unwrap().contains("adopted"));
    assert!(!tmp_ckpt.exists());
    Trainer::resume(dir, RunOptions::default()).unwrap();
}

fn events_of(dir: &Path) -> Vec<clmarl::train::run::telemetry::TrainEvent> {
    std::fs::read_to_string(dir.join("events.jsonl"))
        .unwrap()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

/// A resume says what it changed or found missing, on the terminal under --quiet too,
/// and one that fails leaves the run's files as they were.
#[test]
fn a_resume_says_what_changed_and_a_failed_one_changes_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let latest = finished_run(dir);
    let name = latest.file_name().unwrap().to_string_lossy().to_string();
    let read = |f: &str| std::fs::read(dir.join(f)).unwrap();

    // From an earlier checkpoint a resume drops the later metrics, but one that fails
    // (a network the checkpoint does not fit) has dropped nothing, nor written its config.
    std::fs::write(dir.join("checkpoints/latest"), b"cycle_000002").unwrap();
    let (metrics, config) = (read("metrics.jsonl"), read("config.toml"));
    let err = match Trainer::resume_with(dir, RunOptions::default(), &["rnn_hidden_dim=32".into()])
    {
        Ok(_) => panic!("a resume with another network"),
        Err(e) => format!("{e:#}"),
    };
    assert!(err.contains("shape"), "{err}");
    assert_eq!(
        read("metrics.jsonl"),
        metrics,
        "a failed resume kept every line"
    );
    assert_eq!(read("config.toml"), config);
    std::fs::write(dir.join("checkpoints/latest"), name.as_bytes()).unwrap();
    let err = match Trainer::resume_with(dir, RunOptions::default(), &["map=8m".into()]) {
        Ok(_) => panic!("a resume onto another map"),
        Err(e) => format!("{e:#}"),
    };
    assert!(err.contains("keeps its map"), "{err}");

    // --set on a resume: written to config.toml and said, as is a hand edit.
    drop(Trainer::resume_with(dir, RunOptions::default(), &["lr=0.0001".into()]).unwrap());
    let cfg = TrainConfig::of_run(dir).unwrap();
    assert_eq!(cfg.lr, 0.0001);
    let said = |kind: &str, what: &str| {
        events_of(dir)
            .iter()
            .any(|e| e.kind == kind && e.message.contains(what))
    };
    assert!(
        said("config", "lr: 0.0005 -> 0.0001"),
        "{:?}",
        events_of(dir)
    );
    let edited = std::fs::read_to_string(dir.join("config.toml"))
        .unwrap()
        .replace("t_max = 1500", "t_max = 2000");
    std::fs::write(dir.join("config.toml"), edited).unwrap();
    let out = resume(dir, &["--no-rrd", "--headless"], &[]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(
        said("config", "t_max: 1500 -> 2000"),
        "{:?}",
        events_of(dir)
    );
    assert!(text(&out).contains("warning: [config]"), "{}", text(&out));

    // A deleted metrics.jsonl is said, not passed over.
    std::fs::remove_file(dir.join("metrics.jsonl")).unwrap();
    drop(Trainer::resume(dir, RunOptions::default()).unwrap());
    assert!(
        said("recover", "metrics.jsonl was missing"),
        "{:?}",
        events_of(dir)
    );

    // --quiet still shows a fallback to an older checkpoint.
    let latest = checkpoint::latest(dir).unwrap();
    let model = latest.join(checkpoint::MODEL_FILE);
    let mut bytes = std::fs::read(&model).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x10;
    std::fs::write(&model, bytes).unwrap();
    let out = resume(dir, &["--no-rrd", "--headless"], &[]);
    assert!(text(&out).contains("warning: [recover]"), "{}", text(&out));

    // Checkpoints deleted from a run that had evaluations: said as that.
    std::fs::remove_dir_all(dir.join("checkpoints")).unwrap();
    let err = resume_err(dir);
    assert!(
        err.contains("deleted or moved") && !err.contains("stopped before its first one"),
        "{err}"
    );
}

/// Every part of a run logs its CPU and kernel path, and a part on another one says so
/// (under --quiet too): a resume is bit for bit only where the arithmetic rounds as
/// before, and the kernels' SIMD path is what `CLMARL_SIMD` can narrow on one machine.
#[test]
fn a_resume_on_another_kernel_path_says_so() {
    use clmarl::train::kernels::simd::{self, Simd};
    let narrower = match simd::process() {
        Simd::Avx512 => Simd::Avx2,
        Simd::Avx2 => Simd::Portable,
        Simd::Portable => {
            eprintln!("skipped: this CPU has no kernel path narrower than the portable one");
            return;
        }
    };
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    finished_run(dir);
    let of_kind = |kind: &str| -> Vec<String> {
        events_of(dir)
            .into_iter()
            .filter(|e| e.kind == kind)
            .map(|e| e.message)
            .collect()
    };
    let first = of_kind("host");
    assert_eq!(first.len(), 1, "{first:?}");
    assert!(
        first[0].contains(&format!("kernels on the {} path", simd::process())),
        "{first:?}"
    );

    let out = resume(dir, &["--no-rrd", "--headless"], &[]);
    assert!(out.status.success(), "{}", text(&out));
    assert_eq!(of_kind("host"), [first[0].clone(), first[0].clone()]);
    assert!(of_kind("rehost").is_empty(), "the same host is no change");

    let narrowed = [("CLMARL_SIMD", narrower.name())];
    let more = ["--no-rrd", "--headless", "--set", "t_max=2000"];
    let out = resume(dir, &more, &narrowed);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("warning: [rehost]"), "{}", text(&out));
    let said = of_kind("rehost");
    assert_eq!(said.len(), 1, "{said:?}");
    assert!(
        said[0].contains(&format!("{} path; now", simd::process()))
            && said[0].contains(&format!("{narrower} path)")),
        "{said:?}"
    );
    assert!(
        of_kind("host")
            .last()
            .unwrap()
            .contains(&format!("{narrower} path"))
    );
    let metrics = read_jsonl(&dir.join("metrics.jsonl")).unwrap();
    assert!(
        metrics.last().unwrap().env_steps >= 2000,
        "the part on the narrower path trained"
    );
}

#[test]
fn a_run_killed_before_its_first_checkpoint_restarts_with_one_flag() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let mut cfg = small(1500);
    cfg.save_every_cycles = 0;
    let first = start(&cfg, &dir, &[], &[(KILL, "after-cycle:2")]);
    assert!(killed(&first));
    assert!(!dir.join("checkpoints").exists());
    let out = resume(&dir, &[], &[]);
    assert!(!out.status.success());
    assert!(text(&out).contains("--restart"), "{}", text(&out));
    let again = start(&cfg, &dir, &[], &[]);
    assert!(!again.status.success());
    assert!(text(&again).contains("--restart"), "{}", text(&again));
    let out = resume(&dir, &["--restart"], &[]);
    assert!(out.status.success(), "{}", text(&out));
    let aside: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("aborted-")
        })
        .collect();
    assert_eq!(aside.len(), 1, "{aside:?}");
    assert_eq!(
        read_jsonl(&aside[0].join("metrics.jsonl")).unwrap().len(),
        2
    );
    assert_eq!(read_jsonl(&dir.join("metrics.jsonl")).unwrap().len(), 4);
    // A run with a checkpoint is never restarted (that would discard work).
    let out = resume(&dir, &["--restart"], &[]);
    assert!(!out.status.success());
    assert!(
        text(&out).contains("has a complete checkpoint"),
        "{}",
        text(&out)
    );
}

#[test]
fn wall_time_checkpoints_bound_what_a_kill_costs_and_a_stop_says_where_it_is() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let mut cfg = small(1_000_000);
    cfg.test_interval = 500_000;
    cfg.save_every_cycles = 0;
    cfg.save_every_secs = 1;
    let cfg_path = tmp.path().join("c.toml");
    std::fs::write(&cfg_path, cfg.to_toml().unwrap()).unwrap();
    let child = Command::new(env!("CARGO_BIN_EXE_clmarl"))
        .args(["train", "--quiet", "--headless", "--no-rrd", "--config"])
        .arg(&cfg_path)
        .arg("--run-dir")
        .arg(&dir)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let latest = dir.join("checkpoints/latest");
    let t0 = std::time::Instant::now();
    while !latest.exists() && t0.elapsed().as_secs() < 60 {
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    assert!(latest.exists(), "no checkpoint by wall time");
    // SIGTERM: a clean stop that says where it stopped, with its own exit status.
    Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    let out = child.wait_with_output().unwrap();
    let said = text(&out);
    assert_eq!(out.status.code(), Some(75), "{said}");
    let state = final_state(&dir);
    let t_env = state["t_env"].as_u64().unwrap();
    assert!(
        t_env > 0 && t_env < 500_000,
        "a mid-cycle checkpoint at {t_env}"
    );
    assert_eq!(state["cycle"], 1, "only the first evaluation had run");
    assert!(
        said.contains(&format!("stopped at env step {t_env} of 1000000"))
            && said.contains("--resume"),
        "{said}"
    );
    assert!(!said.contains("done:"), "{said}");
    let events = std::fs::read_to_string(dir.join("events.jsonl")).unwrap();
    assert!(
        events.contains("1 s of wall time since the last one"),
        "{events}"
    );
}

#[test]
fn a_directory_that_is_not_a_run_is_refused_untouched() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("notes");
    std::fs::create_dir(&dir).unwrap();
    std::fs::write(dir.join("thesis.tex"), b"\\section{}").unwrap();
    let out = start(&small(500), &dir, &[], &[]);
    assert!(!out.status.success());
    assert!(
        text(&out).contains("not a clmarl run directory"),
        "{}",
        text(&out)
    );
    assert_eq!(listing(&dir).len(), 1);
}

#[test]
fn refused_input_leaves_no_files_and_never_panics() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let d = dir.to_str().unwrap();
    let cases: &[(&[&str], &str)] = &[
        (&["--steps", "18446744073709551615"], "t_max"),
        (
            &["--set", "rnn_hidden_dim=0"],
            "rnn_hidden_dim = 0 is out of range",
        ),
        (&["--set", "mixing_embed_dim=-3"], "mixing_embed_dim = -3"),
        (&["--set", "hypernet_embed=0"], "hypernet_embed = 0"),
        (&["--set", "gamma=nan"], "gamma = NaN"),
        (&["--set", "gamma=-5"], "gamma = -5"),
        (&["--set", "grad_norm_clip=nan"], "grad_norm_clip = NaN"),
        (
            &["--set", "target_update_interval=0"],
            "target_update_interval = 0",
        ),
        (&["--set", "test_nepisode=0"], "test_nepisode = 0"),
        (&["--map", "4x4"], "unknown map"),
        (&["--threads", "0"], "0 is not in 1..=1024"),
        (&["--interop-threads", "0"], "0 is not in 1..=1024"),
        (&["--rrd-rollover", "0"], "--rrd-rollover"),
        (
            &["--record-battles", "bogus"],
            "every:K (K >= 1) or current",
        ),
        (
            &["--record-battles", "every:0"],
            "every:K (K >= 1) or current",
        ),
        (&["--connect", "rerun+http://[bad"], "cannot connect"),
        (&["--seed", "9223372036854775808"], "--seed"),
        (
            &["--set", "rnn_hidden_dim=99999999999999999999999"],
            "rnn_hidden_dim = 99999999999999999999999 is out of range",
        ),
        (&["--set", "gamma=NaN"], "gamma = NaN is out of range"),
    ];
    for (extra, needle) in cases {
        let mut args = vec!["train", "--headless", "--quiet", "--run-dir", d];
        args.extend_from_slice(extra);
        let out = clmarl_env(&args, &[]);
        let said = text(&out);
        assert!(!out.status.success(), "{extra:?}");
        assert!(said.contains(needle), "{extra:?}: {said}");
        assert!(!said.contains("panicked"), "{extra:?}: {said}");
        assert!(!dir.exists(), "{extra:?} left {}", dir.display());
    }
    for sub in [&["maps"][..], &["info"], &["eval", "--checkpoint", d]] {
        let mut args = sub.to_vec();
        args.extend(["--threads", "0"]);
        let out = clmarl_env(&args, &[]);
        assert!(!out.status.success(), "{args:?}");
        assert!(!text(&out).contains("panicked"), "{args:?}: {}", text(&out));
    }
    // A port that is taken is refused before the run directory exists, so the same
    // command on a free port then starts.
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port().to_string();
    let base = [
        "train",
        "--headless",
        "--quiet",
        "--no-rrd",
        "--run-dir",
        d,
        "--steps",
        "200",
    ];
    for flag in [
        vec!["--serve", &*format!("127.0.0.1:{port}")],
        vec!["--serve-web", &*port],
    ] {
        let mut args = base.to_vec();
        args.extend(flag.iter().copied());
        let out = clmarl_env(&args, &[]);
        assert!(!out.status.success(), "{args:?}");
        assert!(text(&out).contains("choose a free port"), "{}", text(&out));
        assert!(!dir.exists(), "{args:?} left {}", dir.display());
    }
    let mut args = base.to_vec();
    args.extend(["--set", "test_interval=100", "--set", "test_nepisode=1"]);
    let out = clmarl_env(&args, &[]);
    assert!(out.status.success(), "{}", text(&out));
    std::fs::remove_dir_all(&dir).unwrap();
    let out = common::clmarl(&["eval", "--checkpoint", d, "--episodes", "0"]);
    assert!(!out.status.success());
    assert!(text(&out).contains("--episodes"), "{}", text(&out));
    let empty = tmp.path().join("empty.json");
    std::fs::write(&empty, r#"{"maps":{}}"#).unwrap();
    let out = common::clmarl(&["conformance", empty.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(text(&out).contains("holds no maps"), "{}", text(&out));
    assert!(!text(&out).contains("all maps match"));
}

/// Networks too large for memory are an error naming their sizes (libtorch's allocator
/// panics), and the run directory is gone again. The child's address space is capped so
/// that the allocation fails on any machine.
#[test]
fn networks_that_do_not_fit_are_an_error_naming_their_size() {
    use std::os::unix::process::CommandExt;
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let mut c = Command::new(env!("CARGO_BIN_EXE_clmarl"));
    c.args([
        "train",
        "--headless",
        "--quiet",
        "--no-rrd",
        "--map",
        "3m",
        "--steps",
        "500",
    ])
    .args([
        "--set",
        "rnn_hidden_dim=65536",
        "--run-dir",
        dir.to_str().unwrap(),
    ])
    .env_remove(KILL)
    .env_remove(DISK);
    // SAFETY: setrlimit is async-signal-safe and touches only the child.
    unsafe {
        c.pre_exec(|| {
            let cap = libc::rlimit {
                rlim_cur: 16 << 30,
                rlim_max: 16 << 30,
            };
            if libc::setrlimit(libc::RLIMIT_AS, &cap) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let out = c.output().unwrap();
    let said = text(&out);
    assert!(!out.status.success(), "{said}");
    assert!(
        said.contains("cannot build the networks with rnn_hidden_dim = 65536"),
        "{said}"
    );
    assert!(
        !said.contains("panicked") && !said.contains("backtrace"),
        "{said}"
    );
    assert!(!dir.exists(), "left {}", dir.display());
}

/// A viewer that never answers (`--connect` to a closed port) costs the live stream,
/// never the process: the run ends and exits.
#[test]
fn an_unreachable_viewer_never_keeps_the_process_alive() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let mut child = Command::new(env!("CARGO_BIN_EXE_clmarl"))
        .args([
            "train",
            "--headless",
            "--quiet",
            "--map",
            "3m",
            "--steps",
            "300",
        ])
        .args(["--set", "test_interval=150", "--set", "test_nepisode=1"])
        .args([
            "--connect",
            "127.0.0.1:1",
            "--run-dir",
            dir.to_str().unwrap(),
        ])
        .env_remove(KILL)
        .env_remove(DISK)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let limit = std::time::Duration::from_secs(120);
    let start = std::time::Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break Some(s);
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    };
    let status = status.unwrap_or_else(|| panic!("still running after {limit:?}"));
    assert!(status.success(), "{status:?}");
    assert!(!dir.join("control.sock").exists() && !dir.join("control.json").exists());
}

#[test]
fn a_full_disk_names_the_file_and_leaves_nothing_behind() {
    let tmp = tempfile::tempdir().unwrap();
    // The first checkpoint does not fit: the error names the file being written, and no
    // half-written checkpoint directory stays.
    let dir = tmp.path().join("fresh");
    let out = start(&small(1500), &dir, &["--no-rrd"], &[(DISK, "20000")]);
    let said = text(&out);
    assert!(!out.status.success());
    assert!(said.contains("No space left on device"), "{said}");
    assert!(said.contains("model.safetensors"), "{said}");
    let left: Vec<_> = std::fs::read_dir(dir.join("checkpoints"))
        .map(|d| d.map(|e| e.unwrap().file_name()).collect())
        .unwrap_or_default();
    assert!(left.is_empty(), "{left:?}");
    let metrics = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap();
    assert!(metrics.ends_with('\n'), "whole records only");

    // A resume on a full disk changes nothing in the run directory.
    let dir = tmp.path().join("resume");
    let first = start(
        &small(1500),
        &dir,
        &["--no-rrd"],
        &[(KILL, "after-cycle:2")],
    );
    assert!(killed(&first));
    let before = listing(&dir);
    let out = resume(&dir, &["--no-rrd"], &[(DISK, "10")]);
    let said = text(&out);
    assert!(!out.status.success());
    assert!(
        said.contains("No space left on device") && said.contains("metrics"),
        "{said}"
    );
    assert_eq!(listing(&dir), before);
    let out = resume(&dir, &["--no-rrd"], &[]);
    assert!(out.status.success(), "{}", text(&out));
}

/// Every numeric field of the config, fed 0, -1, NaN, inf and a huge value: each is a
/// clean error naming the field, or accepted and then trains without a panic.
#[test]
fn every_numeric_field_is_range_checked() {
    let mut base = TrainConfig::pymarl();
    base.apply_method("cl-marl").unwrap();
    base.batch_size = 2;
    base.buffer_size = 8;
    base.t_max = 2000;
    let table = toml::Table::try_from(&base).unwrap();
    let mut keys = vec!["td_lambda".to_string(), "env.episode_limit".to_string()];
    fn numeric(prefix: &str, t: &toml::Table, out: &mut Vec<String>) {
        for (k, v) in t {
            let key = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            match v {
                toml::Value::Integer(_) | toml::Value::Float(_) => out.push(key),
                toml::Value::Table(sub) => numeric(&key, sub, out),
                _ => {}
            }
        }
    }
    numeric("", &table, &mut keys);
    assert!(keys.len() > 50, "{keys:?}");
    let tmp = tempfile::tempdir().unwrap();
    let (mut refused, mut accepted) = (0, vec![]);
    for key in &keys {
        for value in ["0", "-1", "nan", "inf", "9223372036854775807", "1e300"] {
            let mut cfg = base.clone();
            let Ok(()) = cfg.set(&format!("{key}={value}")) else {
                refused += 1; // the wrong type for the field: a clean error
                continue;
            };
            match cfg.validate() {
                Err(e) => {
                    let msg = format!("{e:#}");
                    let field = key.rsplit('.').next().unwrap();
                    assert!(msg.contains(field), "{key}={value}: {msg}");
                    refused += 1;
                }
                Ok(()) => {
                    let run_dir = tmp.path().join(format!(
                        "{}-{accepted_n}",
                        key,
                        accepted_n = accepted.len()
                    ));
                    let mut t = Trainer::new(
                        cfg,
                        RunOptions {
                            run_dir,
                            ..Default::default()
                        },
                    )
                    .unwrap_or_else(|e| panic!("{key}={value}: {e:#}"));
                    for _ in 0..3 {
                        if let Err(e) = t.train_episode() {
                            // The one documented failure: a diverging lr meets the NaN
                            // guard, which stops before the update with a clear error.
                            let msg = format!("{e:#}");
                            assert!(
                                key == "lr" && msg.contains("not finite"),
                                "{key}={value}: {msg}"
                            );
                            break;
                        }
                    }
                    t.evaluate(clmarl::arena::Difficulty::TEST, 1, false)
                        .unwrap_or_else(|e| panic!("{key}={value}: {e:#}"));
                    accepted.push(format!("{key}={value}"));
                }
            }
        }
    }
    // The accepted ones have a documented meaning (docs/training.md's table).
    for must in [
        "seed=0",
        "save_every_cycles=0",
        "save_every_secs=0",
        "epsilon_anneal_time=0",
        "gamma=0",
        "flexdiff.revert_after=0",
    ] {
        assert!(accepted.iter().any(|a| a == must), "{must} refused");
    }
    for never in [
        "gamma=nan",
        "lr=0",
        "rnn_hidden_dim=0",
        "test_interval=0",
        "t_max=0",
    ] {
        assert!(!accepted.iter().any(|a| a == never), "{never} accepted");
    }
    assert!(
        refused > 4 * accepted.len(),
        "{refused} refused, {accepted:?}"
    );
}

/// `--method`, a config file's `method` and `--set method=` all train the method they
/// name (mixer, schedule, CGRPA), the most specific source winning.
#[test]
fn the_method_is_applied_from_every_source() {
    use clap::Parser;
    use clmarl::app::cli::{Cli, Command as Cmd};
    use clmarl::train::config::MixerKind;
    use clmarl::train::config::cgrpa::CgrpaVariant;
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("vdn.toml");
    std::fs::write(&file, "method = \"vdn\"\nlr = 0.001\n").unwrap();
    let f = file.to_str().unwrap();
    let resolve = |args: &[&str]| {
        let mut all = vec!["clmarl", "train"];
        all.extend_from_slice(args);
        let Cmd::Train(t) = Cli::try_parse_from(all).unwrap().command else {
            panic!("not train")
        };
        clmarl::app::train_cmd::resolve_config(&t).unwrap()
    };
    let vdn = |c: &TrainConfig| {
        (
            c.method.as_str(),
            c.mixer,
            c.schedule.to_string().as_str(),
            c.cgrpa.variant,
        ) == ("vdn", MixerKind::Vdn, "fixed:7", CgrpaVariant::Off)
    };
    assert!(vdn(&resolve(&["--set", "method=vdn"])));
    assert!(vdn(&resolve(&["--method", "vdn"])));
    let from_file = resolve(&["--config", f]);
    assert!(vdn(&from_file));
    assert_eq!(from_file.lr, 0.001, "the file's other fields still apply");
    let cli_wins = resolve(&["--config", f, "--method", "qmix+cgrpa"]);
    assert_eq!(
        (cli_wins.mixer, cli_wins.cgrpa.variant, cli_wins.lr),
        (MixerKind::Qmix, CgrpaVariant::Paper, 0.001)
    );
    let set_wins = resolve(&[
        "--method",
        "qmix",
        "--set",
        "method=iql",
        "--set",
        "lr=0.002",
    ]);
    assert_eq!((set_wins.mixer, set_wins.lr), (MixerKind::None, 0.002));
    let default = resolve(&[]);
    assert_eq!(
        (
            default.method.as_str(),
            default.schedule.to_string().as_str()
        ),
        ("cl-marl", "flexdiff")
    );
}

#[test]
fn replay_tells_damage_from_a_missing_footer_and_repairs_both() {
    use clmarl::viz::read::Recording;
    let tmp = tempfile::tempdir().unwrap();
    let full = tmp.path().join("battle.rrd");
    clmarl::viz::sink::record_scripted_battle("MMM2", 7, 1, &full).unwrap();
    let bytes = std::fs::read(&full).unwrap();
    let rows = |p: &Path| Recording::open(p).unwrap().row_count("/battle/allies/0");

    // A killed writer: cut, no footer.
    let cut = tmp.path().join("cut.rrd");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let out = clmarl_env(
        &["replay", "--list", "--repair", cut.to_str().unwrap()],
        &[],
    );
    let said = text(&out);
    assert!(out.status.success(), "{said}");
    assert!(
        said.contains("not closed by its writer") && !said.contains("damaged"),
        "{said}"
    );
    let repaired = tmp.path().join("cut.repaired.rrd");
    assert!(said.contains("cut.repaired.rrd"), "{said}");
    let back = Recording::open(&repaired).unwrap();
    assert!(back.truncated.is_none() && back.corrupted.is_none());
    assert_eq!(rows(&repaired), rows(&cut));
    assert!(rows(&cut) > 0);
    // A second repair never overwrites the first copy (nor anything else at its name).
    std::fs::write(&repaired, "precious").unwrap();
    let again = clmarl_env(
        &["replay", "--list", "--repair", cut.to_str().unwrap()],
        &[],
    );
    assert!(!again.status.success());
    assert!(text(&again).contains("already exists"), "{}", text(&again));
    assert_eq!(std::fs::read_to_string(&repaired).unwrap(), "precious");
    std::fs::remove_file(&repaired).unwrap();
    assert!(
        clmarl_env(
            &["replay", "--list", "--repair", cut.to_str().unwrap()],
            &[]
        )
        .status
        .success()
    );
    // Rerun's own verifier accepts the repaired copy and refuses the cut one.
    let rerun = Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/rerun");
    if rerun.exists() {
        let verify = |p: &Path| {
            Command::new(&rerun)
                .args(["rrd", "verify"])
                .arg(p)
                .output()
                .unwrap()
                .status
                .success()
        };
        assert!(
            verify(&repaired),
            "rerun rrd verify refused the repaired copy"
        );
        assert!(!verify(&cut));
    } else {
        eprintln!(
            "skipping `rerun rrd verify`: {} is missing (scripts/setup.sh)",
            rerun.display()
        );
    }

    // Damage in the middle: reported as damage, not as an unclosed file. (Where 256
    // scribbled bytes hit a message's length field or the footer instead of a compressed
    // payload, the file reads as one its writer did not close; so the test scribbles at
    // several places and needs some of them to read as damage.)
    let full_chunks = Recording::open(&full).unwrap().chunks.len();
    let mut damaged_seen = 0;
    for (i, at) in [0.3, 0.4, 0.5, 0.6].into_iter().enumerate() {
        let damaged = tmp.path().join(format!("damaged{i}.rrd"));
        let mut bad = bytes.clone();
        let from = (bad.len() as f64 * at) as usize;
        for b in &mut bad[from..from + 256] {
            *b = 0xA5;
        }
        std::fs::write(&damaged, &bad).unwrap();
        let rec = Recording::open(&damaged).unwrap();
        let out = clmarl_env(
            &["replay", "--list", "--repair", damaged.to_str().unwrap()],
            &[],
        );
        let said = text(&out);
        assert!(out.status.success(), "{said}");
        if rec.corrupted.is_some() {
            damaged_seen += 1;
            // Everything before the damage (the damage may also hit the footer, after
            // every chunk).
            assert!(rec.chunks.len() <= full_chunks, "{at}");
            assert!(
                said.contains("is damaged") && !said.contains("not closed"),
                "{said}"
            );
        } else {
            assert!(said.contains("not closed by its writer"), "{said}");
        }
        let copy = Recording::open(tmp.path().join(format!("damaged{i}.repaired.rrd"))).unwrap();
        assert!(copy.truncated.is_none() && copy.corrupted.is_none(), "{at}");
        assert_eq!(copy.chunks.len(), rec.chunks.len(), "{at}");
    }
    assert!(
        damaged_seen >= 2,
        "only {damaged_seen} of 4 scribbles read as damage"
    );

    // A run directory whose metrics.jsonl has a bad line still lists its recording.
    let run = tmp.path().join("run");
    std::fs::create_dir(&run).unwrap();
    std::fs::copy(&full, run.join("recording.rrd")).unwrap();
    std::fs::write(run.join("metrics.jsonl"), "{\"cycle\":0}\n{3: 4}\n{}\n").unwrap();
    let out = clmarl_env(&["replay", "--list", run.to_str().unwrap()], &[]);
    let said = text(&out);
    assert!(out.status.success(), "{said}");
    assert!(
        said.contains("no curves") && said.contains("metrics.jsonl line 1"),
        "{said}"
    );
    assert!(said.contains("recording.rrd"), "{said}");
}

/// `--set schedule=flexdiff:PRESET` is the preset's fields, and `--set flexdiff.*`
/// refines them whichever comes first on the command line: no override is dropped.
#[test]
fn a_flexdiff_preset_and_its_overrides_apply_in_any_order() {
    use clap::Parser;
    use clmarl::app::cli::{Cli, Command as Cmd};
    use clmarl::train::curriculum::flexdiff::FlexDiffConfig;
    let resolve = |args: &[&str]| {
        let mut all = vec!["clmarl", "train", "--method", "qmix+flexdiff"];
        all.extend_from_slice(args);
        let Cmd::Train(t) = Cli::try_parse_from(all).unwrap().command else {
            panic!("not train")
        };
        clmarl::app::train_cmd::resolve_config(&t).unwrap()
    };
    let want = FlexDiffConfig {
        window: 15,
        ..FlexDiffConfig::paper()
    };
    for args in [
        [
            "--set",
            "flexdiff.window=15",
            "--set",
            "schedule=flexdiff:paper",
        ],
        [
            "--set",
            "schedule=flexdiff:paper",
            "--set",
            "flexdiff.window=15",
        ],
    ] {
        let c = resolve(&args);
        assert_eq!(
            (c.schedule.to_string().as_str(), &c.flexdiff),
            ("flexdiff", &want),
            "{args:?}"
        );
    }
}

/// Two processes never train in one run directory: the second is refused with the pid
/// of the first (a sweep lane and a hand-started resume, say), and a crash leaves no
/// stale lock behind (the kernel drops it; every kill test above resumes).
#[test]
fn one_run_directory_trains_in_one_process_at_a_time() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let mut first = Trainer::new(
        small(500),
        RunOptions {
            run_dir: dir.clone(),
            ..Default::default()
        },
    )
    .unwrap();
    first.run().unwrap();
    let err = resume_err(&dir);
    assert!(
        err.contains("in use by another clmarl process")
            && err.contains(&std::process::id().to_string()),
        "{err}"
    );
    let out = resume(&dir, &["--no-rrd"], &[]);
    assert!(!out.status.success());
    assert!(text(&out).contains("in use"), "{}", text(&out));
    // A fresh start there is told the same (not to --resume or --restart a live run).
    let fresh_start = Trainer::new(
        small(500),
        RunOptions {
            run_dir: dir.clone(),
            ..Default::default()
        },
    );
    let err = format!("{:#}", fresh_start.err().unwrap());
    assert!(
        err.contains("in use by another clmarl process")
            && err.contains(&std::process::id().to_string())
            && !err.contains("--restart"),
        "{err}"
    );
    drop(first);
    Trainer::resume(&dir, RunOptions::default()).unwrap();
    // A run starting in a directory that another process has locked but not written to
    // yet is refused, and takes nothing of the other's away.
    let fresh = tmp.path().join("fresh");
    std::fs::create_dir(&fresh).unwrap();
    let held = clmarl::train::run::durable::lock_run(&fresh).unwrap();
    let refused = Trainer::new(
        small(500),
        RunOptions {
            run_dir: fresh.clone(),
            ..Default::default()
        },
    );
    assert!(format!("{:#}", refused.err().unwrap()).contains("in use"));
    assert!(fresh.join(".lock").exists() && !fresh.join("config.toml").exists());
    drop(held);
    // What a kill in the first moments leaves (the lock and a half-written config under
    // its temporary name) takes a new run as it is.
    std::fs::write(fresh.join(".config.toml.tmp-99999"), "map = \"3").unwrap();
    Trainer::new(
        small(500),
        RunOptions {
            run_dir: fresh.clone(),
            ..Default::default()
        },
    )
    .unwrap();
    assert!(!fresh.join(".config.toml.tmp-99999").exists());
    assert!(fresh.join("config.toml").exists());
}
