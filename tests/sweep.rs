//! `clmarl sweep` and `clmarl report` end to end: a local job array (one process per
//! `--index`, as a batch scheduler would launch them), skipping, resuming, a failing
//! run that does not stop the others, and the report's files.

mod common;

use common::{clmarl, text};
use std::path::{Path, PathBuf};
use std::process::Command;

// Two methods x two learning rates, one seed; lr = 1e30 passes validation and blows the
// weights up, so those runs stop on a non-finite loss: real failures.
const EXPERIMENT: &str = r#"
name = "tiny"
maps = ["3m"]
methods = ["qmix", "vdn"]
seeds = [1]
steps = 1500
[set]
test_interval = 500
test_nepisode = 4
batch_size = 4
buffer_size = 32
[grid]
lr = [0.0005, 1e30]
"#;

#[test]
fn a_local_job_array_then_a_resuming_sweep_then_a_report() {
    let sweep = Sweep::new();
    sweep.run_as_a_job_array();
    sweep.resume();
    let row = sweep.report();
    sweep.archive_skips_a_stopped_run();
    sweep.archive_drops_finished_runs_buffers();
    sweep.archive_skips_a_damaged_run();
    sweep.archive_refuses_a_different_run(&row);
}

/// The tiny experiment's sweep, phase by phase: each phase starts from what the one
/// before it left.
struct Sweep {
    tmp: tempfile::TempDir,
    exp: PathBuf,
    out: PathBuf,
    /// The run the phases interrupt, resume, evaluate and archive.
    run0: PathBuf,
}

impl Sweep {
    fn new() -> Sweep {
        let tmp = tempfile::tempdir().unwrap();
        let exp = tmp.path().join("tiny.toml");
        std::fs::write(&exp, EXPERIMENT).unwrap();
        let out = tmp.path().join("out");
        let run0 = out.join("3m/qmix/lr=0.0005/seed1");
        Sweep {
            tmp,
            exp,
            out,
            run0,
        }
    }

    fn exp_s(&self) -> &str {
        self.exp.to_str().unwrap()
    }

    fn out_s(&self) -> &str {
        self.out.to_str().unwrap()
    }

    fn archive(&self) -> PathBuf {
        self.tmp.path().join("archive")
    }

    /// run0's latest checkpoint's name.
    fn latest(&self) -> String {
        std::fs::read_to_string(self.run0.join("checkpoints/latest"))
            .unwrap()
            .trim()
            .to_string()
    }

    fn archive_with(&self, src: &Path, extra: &[&str]) -> std::process::Output {
        let archive = self.archive();
        let mut args = vec!["archive", "--with-policy"];
        args.extend_from_slice(extra);
        args.extend([src.to_str().unwrap(), archive.to_str().unwrap()]);
        clmarl(&args)
    }

    fn archive_runs(&self, src: &Path) -> String {
        let a = self.archive_with(src, &["--drop-buffers"]);
        assert!(a.status.success(), "{}", text(&a));
        text(&a)
    }

    fn run_as_a_job_array(&self) {
        let list = clmarl(&["sweep", self.exp_s(), "--out", self.out_s(), "--list"]);
        assert!(list.status.success(), "{}", text(&list));
        let lines: Vec<String> = String::from_utf8_lossy(&list.stdout)
            .lines()
            .map(String::from)
            .collect();
        assert_eq!(lines.len(), 4, "{lines:?}");
        assert!(
            lines[1].starts_with("1\t3m/qmix/lr=1e30/seed1\t"),
            "{}",
            lines[1]
        );

        // The array, as Slurm would launch it: the shipped script once per task index, each
        // in its own process, two at a time.
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/slurm-array.sh");
        let mut codes = vec![];
        for pair in [[0usize, 1], [2, 3]] {
            let children: Vec<_> = pair
                .iter()
                .map(|i| {
                    Command::new("bash")
                        .arg(&script)
                        .args([self.exp_s(), self.out_s()])
                        .env("SLURM_ARRAY_TASK_ID", i.to_string())
                        .env("CLMARL", env!("CARGO_BIN_EXE_clmarl"))
                        .stdout(std::process::Stdio::piped())
                        .stderr(std::process::Stdio::piped())
                        .spawn()
                        .expect("start")
                })
                .collect();
            for c in children {
                codes.push(c.wait_with_output().expect("wait").status.success());
            }
        }
        assert_eq!(codes, vec![true, false, true, false]);
        let status: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(self.out.join("status-1.json")).unwrap())
                .unwrap();
        assert_eq!(status[0]["status"], "failed");
        let log = std::fs::read_to_string(status[0]["log"].as_str().unwrap()).unwrap();
        assert!(
            log.contains("not finite"),
            "the failed run's log says why: {log}"
        );
    }

    fn resume(&self) {
        // An interrupted run (its end short of t_max) resumes; finished runs are skipped;
        // the failures are retried, fail again, and are reported without stopping others.
        let events = std::fs::read_to_string(self.run0.join("events.jsonl")).unwrap();
        let kept: Vec<&str> = events.lines().filter(|l| !l.contains("\"end\"")).collect();
        std::fs::write(self.run0.join("events.jsonl"), kept.join("\n") + "\n").unwrap();
        let again = clmarl(&["sweep", self.exp_s(), "--out", self.out_s(), "--jobs", "2"]);
        let t = text(&again);
        assert!(!again.status.success(), "{t}");
        assert!(
            t.contains("1 finished now, 1 finished before, 0 interrupted, 2 failed"),
            "{t}"
        );
        assert!(t.contains("FAILED 3m/vdn/lr=1e30/seed1"), "{t}");
        let events = std::fs::read_to_string(self.run0.join("events.jsonl")).unwrap();
        assert!(
            events.contains("\"resume\""),
            "the run was resumed, not restarted"
        );
    }

    /// The report, and the row of run0's levels 1 and 7 that `clmarl eval` gives.
    fn report(&self) -> String {
        let rep = self.tmp.path().join("report");
        let r = clmarl(&[
            "report",
            self.out_s(),
            "--out",
            rep.to_str().unwrap(),
            "--compare",
            "qmix [lr=0.0005],vdn [lr=0.0005]",
        ]);
        let t = text(&r);
        assert!(r.status.success(), "{t}");
        let md = std::fs::read_to_string(rep.join("report.md")).unwrap();
        assert!(md.contains("| qmix [lr=0.0005] | 1 | 2k |"), "{md}");
        assert!(md.contains("| vdn [lr=0.0005] | 1 |"), "{md}");
        assert!(md.contains("3m: qmix [lr=0.0005] "), "{md}");
        // One seed against one: the two splits are both as extreme as the data.
        assert!(
            md.contains("1 seeds against 1: TOP-20 mean") && md.contains("permutation p = 1.000"),
            "{md}"
        );
        for f in [
            "winrate_3m.png",
            "winrate_3m.svg",
            "aggregates.csv",
            "curves.csv",
        ] {
            let len = std::fs::metadata(rep.join(f)).map(|m| m.len()).unwrap_or(0);
            assert!(len > 100, "{f} was written ({len} bytes)");
        }
        // Above the test level: each run's last checkpoint at levels 1 and 7, the numbers
        // `clmarl eval` gives for it.
        let md = report_levels(&self.out, &rep);
        assert!(md.contains("## Last policies above the test level"), "{md}");
        assert!(md.contains("| method | seeds | 1 | 7 |"), "{md}");
        let ev = clmarl(&[
            "eval",
            "--checkpoint",
            self.run0.to_str().unwrap(),
            "--difficulty",
            "1,7",
            "--episodes",
            "4",
            "--json",
        ]);
        let ev: serde_json::Value = serde_json::from_slice(&ev.stdout).unwrap();
        let w = |i: usize| ev[i]["win_rate"].as_f64().unwrap();
        let row = format!(
            "| qmix [lr=0.0005] | 1 | {0:.2} [{0:.2}-{0:.2}] | {1:.2} [{1:.2}-{1:.2}] |",
            w(0),
            w(1)
        );
        assert!(md.contains(&row), "{row} in {md}");
        let csv = std::fs::read_to_string(rep.join("levels.csv")).unwrap();
        assert!(
            csv.starts_with("map,method,seed,env_steps,level,win_rate\n3m,"),
            "{csv}"
        );
        let curves = std::fs::read_to_string(rep.join("curves.csv")).unwrap();
        // Evaluations at 0, 500, 1000, 1500 env steps (about) for each of the groups.
        assert!(
            curves
                .lines()
                .filter(|l| l.starts_with("3m,vdn [lr=0.0005],"))
                .count()
                >= 3
        );
        row
    }

    fn archive_skips_a_stopped_run(&self) {
        // Archived with its last policy, a run gives the same row from the archive. A run
        // that ended short of its budget (stopped by a signal or the panel: it ends with an
        // `end` event too) is not archived as finished.
        let stopped = self.tmp.path().join("stopped/3m/qmix/lr=0.0005/seed1");
        std::fs::create_dir_all(&stopped).unwrap();
        for f in ["metrics.jsonl", "events.jsonl"] {
            std::fs::copy(self.run0.join(f), stopped.join(f)).unwrap();
        }
        let cfg = std::fs::read_to_string(self.run0.join("config.toml")).unwrap();
        let budget = cfg.lines().find(|l| l.starts_with("t_max = ")).unwrap();
        std::fs::write(
            stopped.join("config.toml"),
            cfg.replace(budget, "t_max = 1000000"),
        )
        .unwrap();
        // It also holds a checkpoint with its replay buffer (run0's latest, copied), which
        // `--drop-buffers` must leave alone: the run is not finished.
        let latest = self.latest();
        let from = self.run0.join("checkpoints").join(latest.trim());
        let to = stopped.join("checkpoints").join(latest.trim());
        std::fs::create_dir_all(&to).unwrap();
        for e in std::fs::read_dir(&from).unwrap() {
            let e = e.unwrap();
            std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
        }
        std::fs::write(stopped.join("checkpoints/latest"), latest.trim()).unwrap();
        // Its buffer's segments live beside the checkpoints (`buffer_log`).
        copy_dir(
            &self.run0.join("checkpoints/buffer"),
            &stopped.join("checkpoints/buffer"),
        );
        let segments =
            |run: &Path| std::fs::read_dir(run.join("checkpoints/buffer")).map_or(0, |d| d.count());
        assert!(to.join("buffer.json").exists() && segments(&stopped) > 0);
        let t = self.archive_runs(&self.tmp.path().join("stopped"));
        assert!(
            to.join("buffer.json").exists() && segments(&stopped) > 0,
            "an unfinished run keeps its buffer"
        );
        assert!(
            t.contains("not finished, skipped") && t.contains("archived 0 run(s)"),
            "{t}"
        );
        // Caught in the middle of a checkpoint (its newest without its buffer.json yet, as
        // an archive of a sweep in progress catches a run), it is unfinished, not damaged.
        std::fs::remove_file(to.join("buffer.json")).unwrap();
        let t = self.archive_runs(&self.tmp.path().join("stopped"));
        assert!(
            t.contains("not finished, skipped") && !t.contains("damaged"),
            "{t}"
        );
        std::fs::copy(from.join("buffer.json"), to.join("buffer.json")).unwrap();
        // A report that reads it says it stands short of its budget.
        let r = clmarl(&[
            "report",
            self.tmp.path().join("stopped").to_str().unwrap(),
            "--out",
            self.tmp.path().join("report-stopped").to_str().unwrap(),
        ]);
        let md = std::fs::read_to_string(self.tmp.path().join("report-stopped/report.md")).unwrap();
        assert!(
            md.contains("## Runs short of their budget") && md.contains("of 1000000 env steps"),
            "{md}"
        );
        assert!(
            text(&r).contains("warning: 3m qmix [lr=0.0005] seed 1: "),
            "{}",
            text(&r)
        );
    }

    fn archive_drops_finished_runs_buffers(&self) {
        let latest = self.latest();
        let t = self.archive_runs(&self.out);
        assert!(t.contains("archived 2 run(s)"), "{t}");
        // The finished runs' buffers are gone from the sweep's output, and their last
        // checkpoints still verify and evaluate.
        let source_ckpt = self.run0.join("checkpoints").join(latest.trim());
        assert!(!source_ckpt.join("buffer.json").exists(), "{t}");
        let segments =
            std::fs::read_dir(self.run0.join("checkpoints/buffer")).map_or(0, |d| d.count());
        assert_eq!(segments, 0, "no checkpoint names a segment any more: {t}");
        let ev = clmarl(&[
            "eval",
            "--checkpoint",
            self.run0.to_str().unwrap(),
            "--difficulty",
            "1",
            "--episodes",
            "2",
        ]);
        assert!(ev.status.success(), "{}", text(&ev));
        // Archiving again adds nothing; a different run at an archived path is left as it is
        // and makes the command fail, saying so.
        let t = self.archive_runs(&self.out);
        assert!(t.contains("archived 0 run(s)"), "{t}");
    }

    fn archive_skips_a_damaged_run(&self) {
        let latest = self.latest();
        // A damaged run is skipped whole (nothing of it is copied) and the runs after it
        // are archived; the command fails, naming it.
        let mixed = self.tmp.path().join("mixed");
        copy_dir(&self.run0, &mixed.join("a"));
        copy_dir(&self.run0, &mixed.join("b"));
        let model = mixed
            .join("a/checkpoints")
            .join(latest.trim())
            .join("model.safetensors");
        let mut bytes = std::fs::read(&model).unwrap();
        let mid = bytes.len() / 2;
        bytes[mid] ^= 0x55;
        std::fs::write(&model, bytes).unwrap();
        let mixed_archive = self.tmp.path().join("mixed-archive");
        let a = clmarl(&[
            "archive",
            "--with-policy",
            mixed.to_str().unwrap(),
            mixed_archive.to_str().unwrap(),
        ]);
        assert!(!a.status.success(), "{}", text(&a));
        assert!(
            text(&a).contains("damaged, skipped") && text(&a).contains("model.safetensors"),
            "{}",
            text(&a)
        );
        assert!(!mixed_archive.join("a").exists(), "{}", text(&a));
        assert!(
            mixed_archive.join("b/metrics.jsonl").exists(),
            "{}",
            text(&a)
        );
    }

    fn archive_refuses_a_different_run(&self, row: &str) {
        let archived_metrics = self.archive().join("3m/vdn/lr=0.0005/seed1/metrics.jsonl");
        let other = std::fs::read_to_string(&archived_metrics).unwrap() + "{}\n";
        std::fs::write(&archived_metrics, &other).unwrap();
        let a = self.archive_with(&self.out, &[]);
        assert!(!a.status.success());
        assert!(text(&a).contains("holds a different run"), "{}", text(&a));
        assert_eq!(std::fs::read_to_string(&archived_metrics).unwrap(), other);
        std::fs::copy(
            self.out.join("3m/vdn/lr=0.0005/seed1/metrics.jsonl"),
            &archived_metrics,
        )
        .unwrap();
        let md2 = report_levels(&self.archive(), &self.tmp.path().join("report2"));
        assert!(md2.contains(row), "{row} in {md2}");
        let kept = self.archive().join("3m/qmix/lr=0.0005/seed1/checkpoints");
        let names: Vec<_> = std::fs::read_dir(&kept)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names.len(), 2, "one checkpoint and latest: {names:?}");
        assert!(
            !kept
                .join(std::fs::read_to_string(kept.join("latest")).unwrap())
                .join("buffer.json")
                .exists()
        );
    }
}

/// A report of `runs` into `out` with each run's last checkpoint at levels 1 and 7.
fn report_levels(runs: &Path, out: &Path) -> String {
    let r = clmarl(&[
        "report",
        runs.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--levels",
        "1,7",
        "--level-episodes",
        "4",
    ]);
    assert!(r.status.success(), "{}", text(&r));
    std::fs::read_to_string(out.join("report.md")).unwrap()
}

#[test]
fn bad_experiments_are_refused_before_anything_runs() {
    let tmp = tempfile::tempdir().unwrap();
    let write = |name: &str, body: &str| {
        let p = tmp.path().join(name);
        std::fs::write(&p, body).unwrap();
        p
    };
    let base = "name = 'x'\nmethods = ['qmix']\nseeds = [1]\nsteps = 100\n";
    let cases = [
        (write("map.toml", &format!("{base}maps = ['4m']")), "4m"),
        (
            write(
                "key.toml",
                &format!("{base}maps = ['3m']\n[set]\nbogus = 1"),
            ),
            "unknown config key 'bogus'",
        ),
        (
            write(
                "lr.toml",
                &format!("{base}maps = ['3m']\n[grid]\nlr = [-1]"),
            ),
            "lr = -1 is out of range: it must be a finite number in (0, 1e30]",
        ),
        (
            write(
                "seeds.toml",
                "name = 'x'\nmethods = ['qmix']\nseeds = [1, 2, 1]\nsteps = 100\nmaps = ['3m']",
            ),
            "seeds lists 1 twice",
        ),
        (
            write(
                "grid.toml",
                &format!("{base}maps = ['3m']\n[grid]\nlr = [0.001, 0.001]"),
            ),
            "grid.lr lists 0.001 twice",
        ),
    ];
    for (path, want) in cases {
        let out = tmp.path().join("out");
        let o = clmarl(&[
            "sweep",
            path.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(!o.status.success());
        assert!(text(&o).contains(want), "{}: {}", path.display(), text(&o));
        assert!(!out.exists(), "nothing was started");
    }
    let o = clmarl(&["sweep", tmp.path().join("missing.toml").to_str().unwrap()]);
    assert!(text(&o).contains("cannot read the experiment file"));
    let ok = write("ok.toml", &format!("{base}maps = ['3m']"));
    let o = clmarl(&["sweep", ok.to_str().unwrap(), "--index", "5", "--out", "x"]);
    assert!(
        text(&o).contains("--index 5 is out of range"),
        "{}",
        text(&o)
    );
}

#[test]
fn the_shipped_experiments_are_valid_at_both_budgets() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("experiments");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "toml") {
            continue;
        }
        for full in [false, true] {
            let mut args = vec!["sweep", path.to_str().unwrap(), "--list"];
            if full {
                args.push("--full");
            }
            let o = clmarl(&args);
            assert!(o.status.success(), "{}: {}", path.display(), text(&o));
            assert!(!o.stdout.is_empty());
        }
        n += 1;
    }
    assert!(
        n >= 6,
        "the main comparison and the ablations ship ({n} files)"
    );
}

/// `--set` changes how the runs it starts execute (here the learner's threads, over the
/// experiment's own `learner_threads = 1`) and is refused for what they learn.
#[test]
fn a_sweeps_set_reaches_the_runs_it_starts_and_only_for_how_they_execute() {
    let tmp = tempfile::tempdir().unwrap();
    let exp = tmp.path().join("one.toml");
    std::fs::write(
        &exp,
        "name = 'one'\nmaps = ['3m']\nmethods = ['qmix']\nseeds = [1]\nsteps = 300\n\
         [set]\nlearner_threads = 1\ntest_interval = 300\ntest_nepisode = 2\nbatch_size = 2\nbuffer_size = 8\n",
    )
    .unwrap();
    let out = tmp.path().join("out");
    let (exp_s, out_s) = (exp.to_str().unwrap(), out.to_str().unwrap());

    let list = clmarl(&[
        "sweep",
        exp_s,
        "--out",
        out_s,
        "--list",
        "--set",
        "learner_threads=2",
    ]);
    let listed = String::from_utf8_lossy(&list.stdout).to_string();
    let at = |needle: &str| {
        listed
            .find(needle)
            .unwrap_or_else(|| panic!("{needle}: {listed}"))
    };
    assert!(
        at("--set learner_threads=2") > at("--set learner_threads=1"),
        "the sweep's --set comes after the experiment's: {listed}"
    );

    for (set, want) in [
        ("lr=0.1", "belongs in the experiment file's [set]"),
        ("learner_threads=3", "run 3m/qmix/base/seed1 is not valid"),
    ] {
        let o = clmarl(&["sweep", exp_s, "--out", out_s, "--set", set]);
        assert!(!o.status.success(), "{set}: {}", text(&o));
        assert!(text(&o).contains(want), "{set}: {}", text(&o));
        assert!(!out.exists(), "{set}: nothing was started");
    }

    let o = clmarl(&["sweep", exp_s, "--out", out_s, "--set", "learner_threads=2"]);
    assert!(o.status.success(), "{}", text(&o));
    let run = out.join("3m/qmix/base/seed1");
    let cfg: toml::Table =
        toml::from_str(&std::fs::read_to_string(run.join("config.toml")).unwrap()).unwrap();
    assert_eq!(cfg["learner_threads"].as_integer(), Some(2));
    assert_eq!(
        cfg["test_nepisode"].as_integer(),
        Some(2),
        "the experiment's [set] still holds"
    );
}

/// Copy a directory tree.
fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &to.join(e.file_name()));
        } else {
            std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
        }
    }
}

/// An experiment of one 3m QMIX run (`steps` env steps, learning rate `lr`) at `path`.
fn screen_experiment(path: &Path, name: &str, steps: u64, seeds: &str, lr: &str) {
    let text = format!(
        "name = \"{name}\"\nmaps = [\"3m\"]\nmethods = [\"qmix\"]\nseeds = [{seeds}]\nsteps = {steps}\n[set]\ntest_interval = 500\ntest_nepisode = 4\nbatch_size = 4\nbuffer_size = 32\nlr = {lr}\n"
    );
    std::fs::write(path, text).unwrap();
}

fn metrics_without_wall_time(run: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            for k in ["wall_time_s", "steps_per_second"] {
                v.as_object_mut().unwrap().remove(k);
            }
            v
        })
        .collect()
}

/// `clmarl sweep EXP --out OUT --extend-from SCREEN` with `extra` arguments.
fn sweep_extending(exp: &Path, out: &Path, screen: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec![
        "sweep",
        exp.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--extend-from",
        screen.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    clmarl(&args)
}

#[test]
fn a_longer_sweep_extends_its_screen_into_the_runs_it_would_have_trained() {
    let tmp = tempfile::tempdir().unwrap();
    let p = |s: &str| tmp.path().join(s);
    let s = |path: &Path| path.to_str().unwrap().to_string();
    screen_experiment(&p("screen.toml"), "screen", 1700, "1", "0.0005");
    screen_experiment(&p("long.toml"), "long", 3000, "1, 2", "0.0005");
    let screen = clmarl(&["sweep", &s(&p("screen.toml")), "--out", &s(&p("screen"))]);
    assert!(screen.status.success(), "{}", text(&screen));
    let screen_before = std::fs::read(p("screen/3m/qmix/base/seed1/metrics.jsonl")).unwrap();
    // The reference: the longer experiment from step 0.
    let direct = clmarl(&[
        "sweep",
        &s(&p("long.toml")),
        "--out",
        &s(&p("direct")),
        "--index",
        "0",
    ]);
    assert!(direct.status.success(), "{}", text(&direct));

    let dry = sweep_extending(&p("long.toml"), &p("long"), &p("screen"), &["--dry-run"]);
    let t = text(&dry);
    assert!(t.contains("3m/qmix/base/seed1 (extends "), "{t}");
    assert!(
        !t.contains("seed2 (extends"),
        "the screen has no seed 2: {t}"
    );
    let long = sweep_extending(&p("long.toml"), &p("long"), &p("screen"), &["--index", "0"]);
    assert!(long.status.success(), "{}", text(&long));
    let run = p("long/3m/qmix/base/seed1");
    assert_eq!(
        metrics_without_wall_time(&run),
        metrics_without_wall_time(&p("direct/3m/qmix/base/seed1")),
        "the extended screen is the longer run"
    );
    let events = std::fs::read_to_string(run.join("events.jsonl")).unwrap();
    assert!(
        events.contains("\"extend\"") && events.contains("never plays"),
        "{events}"
    );
    assert_eq!(
        std::fs::read(p("screen/3m/qmix/base/seed1/metrics.jsonl")).unwrap(),
        screen_before,
        "the screen is never written"
    );

    // A screen of another experiment (another learning rate) is refused before anything
    // starts, naming what differs.
    screen_experiment(&p("other.toml"), "other", 3000, "1", "0.001");
    let other = sweep_extending(&p("other.toml"), &p("other"), &p("screen"), &[]);
    let t = text(&other);
    assert!(!other.status.success(), "{t}");
    assert!(
        t.contains("lr: 0.0005 -> 0.001") && t.contains("not this run"),
        "{t}"
    );
    assert!(!p("other/3m").exists(), "nothing started: {t}");

    // Once the screen is archived and its buffers dropped, it cannot go on as the longer
    // run: the sweep refuses, and a resume by hand says so as it continues.
    let archived = clmarl(&[
        "archive",
        &s(&p("screen")),
        &s(&p("archive")),
        "--with-policy",
        "--drop-buffers",
    ]);
    assert!(archived.status.success(), "{}", text(&archived));
    let refused = sweep_extending(&p("long.toml"), &p("late"), &p("screen"), &[]);
    let t = text(&refused);
    assert!(
        !refused.status.success() && t.contains("keeps no replay buffer"),
        "{t}"
    );
    copy_dir(&p("screen/3m/qmix/base/seed1"), &p("by-hand"));
    let by_hand = clmarl(&[
        "train",
        "--quiet",
        "--resume",
        &s(&p("by-hand")),
        "--set",
        "t_max=3000",
    ]);
    let t = text(&by_hand);
    assert!(by_hand.status.success(), "{t}");
    assert!(
        t.contains("warning: [recover]") && t.contains("keeps no replay buffer"),
        "{t}"
    );
}
