//! `clmarl train --serve-web`: Rerun's web viewer, served by the training process, opened
//! in a real headless browser (Debian's Chromium, driven by playwright-core, both
//! installed by scripts/setup.sh), reads the run's served stream.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// playwright-core as scripts/setup.sh installs it.
fn playwright_modules() -> Option<PathBuf> {
    let cache = std::env::var_os("CLMARL_CACHE")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache/clmarl")))?;
    let modules = cache.join("node/node_modules");
    modules
        .join("playwright-core/package.json")
        .exists()
        .then_some(modules)
}

fn until(what: &str, mut cond: impl FnMut() -> bool) {
    let start = Instant::now();
    while !cond() {
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "timed out waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn clmarl() -> Command {
    Command::new(env!("CARGO_BIN_EXE_clmarl"))
}

#[test]
fn the_served_web_viewer_reads_the_run_in_a_headless_browser() {
    let chromium = Path::new("/usr/bin/chromium");
    let node = Command::new("node").arg("--version").output().is_ok();
    let Some(modules) = playwright_modules().filter(|_| chromium.exists() && node) else {
        eprintln!(
            "note: no Chromium, node or playwright-core (scripts/setup.sh installs them): the web viewer is not tested here"
        );
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let free_port = || clmarl::viz::viewer::free_local_port().unwrap();
    let (grpc, web) = (free_port(), free_port());
    let mut train = clmarl()
        .args([
            "--threads",
            "1",
            "train",
            "--headless",
            "--quiet",
            "--map",
            "3m",
        ])
        .args([
            "--method",
            "qmix+flexdiff",
            "--steps",
            "5000000",
            "--seed",
            "1",
        ])
        .args(["--set", "test_interval=1000", "--set", "test_nepisode=4"])
        .args(["--serve", &format!("127.0.0.1:{grpc}")])
        .args(["--serve-web", &web.to_string()])
        .arg("--run-dir")
        .arg(&run)
        .stdin(Stdio::null())
        .spawn()
        .unwrap();
    until("serve.json", || run.join("serve.json").exists());
    let urls: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("serve.json")).unwrap()).unwrap();
    let page = urls["web"].as_str().unwrap().to_string();
    assert!(
        page.starts_with(&format!("http://127.0.0.1:{web}")),
        "{page}"
    );
    assert!(page.contains(&grpc.to_string()), "{page}");
    until("a few cycles", || {
        std::fs::read_to_string(run.join("metrics.jsonl")).is_ok_and(|t| t.lines().count() >= 3)
    });
    let shot = dir.path().join("web.png");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/web-viewer-check.js");
    let out = Command::new("node")
        .arg(&script)
        .arg(&page)
        .arg(&shot)
        .arg("90")
        .env("NODE_PATH", &modules)
        .env("SHOT_AFTER_MS", "2000")
        .output()
        .unwrap();
    let stop = clmarl()
        .arg("control")
        .arg(&run)
        .arg("stop")
        .output()
        .unwrap();
    let ended = train.wait().unwrap();
    assert!(
        out.status.success(),
        "the browser check failed: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        std::fs::metadata(&shot).unwrap().len() > 10_000,
        "no screenshot"
    );
    assert!(stop.status.success(), "{stop:?}");
    // Stopped by the command: EX_TEMPFAIL (resumable), and serve.json gone with the run.
    assert_eq!(ended.code(), Some(75));
    assert!(!run.join("serve.json").exists());
}
