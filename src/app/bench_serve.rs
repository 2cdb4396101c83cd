//! `clmarl bench serve`: what watching a run costs it. Two copies of the same short
//! headless training run side by side, at the same time (so that both meet the same
//! machine: runs minutes apart drift by more than the few percent measured), one plain
//! and one with `--serve` while an attached dashboard and a viewer-like stream reader
//! follow it, each a `clmarl train` process of its own; the figure is each trainer's own
//! env steps per second (its last cycle's, over its whole wall time), so process start-up
//! is outside it. Rounds alternate which of the two starts first.

use super::dashboard::attach::{Attached, attach};
use crate::viz::read::Recording;
use anyhow::{Context, Result, bail};
use clmarl_core::stats::median;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
use std::time::{Duration, Instant};

#[derive(Debug, clap::Args)]
pub struct BenchServeArgs {
    /// Map of the runs.
    #[arg(long, default_value = "3m")]
    pub map: String,
    /// Env steps per run (a test of 8 episodes every 2000, as `--demo`, so that the
    /// panel and the stream have a cycle to follow every few seconds).
    #[arg(long, default_value_t = 30_000)]
    pub steps: u64,
    /// Rounds, each a plain and a watched run side by side; the figures are medians.
    #[arg(long, default_value_t = 2)]
    pub rounds: usize,
    /// Watch with the real dashboard window (`clmarl dashboard RUN_DIR`, needs a display)
    /// instead of its follower in this process.
    #[arg(long)]
    pub window: bool,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Serialize)]
struct ServeFigure {
    map: String,
    env_steps: u64,
    plain_steps_per_second: Vec<f64>,
    watched_steps_per_second: Vec<f64>,
    /// Median watched over median plain.
    ratio: f64,
    /// Cycles the stream reader decoded in the watched runs (it must see them all).
    cycles_streamed: Vec<usize>,
    cycles_run: Vec<usize>,
    watcher: &'static str,
}

fn train(exe: &Path, args: &BenchServeArgs, dir: &Path, serve: Option<u16>) -> Result<Child> {
    let mut c = Command::new(exe);
    c.args([
        "--threads",
        "1",
        "--interop-threads",
        "1",
        "train",
        "--headless",
        "--quiet",
    ])
    .args(["--map", &args.map, "--seed", "1", "--method", "qmix"])
    .args(["--steps", &args.steps.to_string()])
    .args(["--set", "test_interval=2000", "--set", "test_nepisode=8"])
    .args(["--set", "save_every_cycles=0"])
    .arg("--run-dir")
    .arg(dir);
    if let Some(port) = serve {
        c.args(["--serve", &format!("127.0.0.1:{port}")]);
    }
    c.stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .context("starting clmarl train")
}

/// The trainer's own figure: env steps over its wall time, from its last cycle.
fn rate_of(dir: &Path) -> Result<(f64, usize)> {
    let m = crate::train::run::metrics::read_jsonl(&dir.join("metrics.jsonl"))?;
    let last = m.last().context("the run wrote no cycle")?;
    Ok((last.steps_per_second, m.len()))
}

fn finish(mut child: Child, dir: &Path) -> Result<()> {
    let out = child.wait()?;
    if !out.success() {
        let mut err = String::new();
        if let Some(mut e) = child.stderr.take() {
            use std::io::Read;
            let _ = e.read_to_string(&mut err);
        }
        bail!("the run in {} failed ({out}): {err}", dir.display());
    }
    Ok(())
}

fn until(what: &str, limit: Duration, mut cond: impl FnMut() -> bool) -> Result<()> {
    let start = Instant::now();
    while !cond() {
        if start.elapsed() > limit {
            bail!("timed out waiting for {what}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(())
}

/// One watched run (`child`, serving): followed by the dashboard (its follower here, or
/// its window) and read by a stream reader from its first cycle to its end.
fn watch(exe: &Path, args: &BenchServeArgs, dir: &Path, child: Child) -> Result<(usize, usize)> {
    until("the run to serve", Duration::from_secs(60), || {
        crate::viz::serve::served_urls(dir).is_some()
            && super::control::client::is_live(dir)
            && dir.join("metrics.jsonl").exists()
    })?;
    let url = crate::viz::serve::served_urls(dir)
        .context("serve.json")?
        .grpc;
    let reader = std::thread::spawn(move || {
        // A viewer keeps the stream open until the run ends; the server then closes it.
        Recording::from_stream(&url, Duration::from_secs(30), |_| false)
    });
    let window = if args.window {
        Some(
            Command::new(exe)
                .arg("dashboard")
                .arg(dir)
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .context("starting clmarl dashboard")?,
        )
    } else {
        None
    };
    let ended = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let follower = if args.window {
        None
    } else {
        match attach(dir)? {
            // The panel's side of the channel, drained as its frames would, until the
            // run has ended (dropping both ends lets the follower go).
            Attached::Live { rx, tx, .. } => {
                let ended = ended.clone();
                Some(std::thread::spawn(move || {
                    let _keep = tx;
                    let mut n = 0usize;
                    while !ended.load(std::sync::atomic::Ordering::SeqCst) {
                        if rx.recv_timeout(Duration::from_millis(100)).is_ok() {
                            n += 1;
                        }
                    }
                    n
                }))
            }
            Attached::Finished(_) => bail!("the run ended before it could be attached"),
        }
    };
    let result = finish(child, dir);
    ended.store(true, std::sync::atomic::Ordering::SeqCst);
    result?;
    if let Some(mut w) = window {
        let _ = w.kill();
        let _ = w.wait();
    }
    if let Some(f) = follower {
        let _ = f.join();
    }
    let rec = reader
        .join()
        .map_err(|_| anyhow::anyhow!("the stream reader panicked"))??;
    let streamed = rec
        .component_rows::<rerun::components::Scalar>(
            "/test/win_rate",
            "env_step",
            rerun::Scalars::descriptor_scalars().component,
        )
        .len();
    Ok((rate_of(dir)?.1, streamed))
}

pub fn serve(args: &BenchServeArgs) -> Result<ExitCode> {
    if args.window && !crate::viz::viewer::has_display() {
        bail!(
            "--window opens the dashboard and needs a display (DISPLAY/WAYLAND_DISPLAY unset; try xvfb-run)"
        );
    }
    let exe = std::env::current_exe()?;
    let scratch = std::env::temp_dir().join(format!("clmarl-bench-serve-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&scratch);
    let run_dir = |mode: &str, k: usize| -> PathBuf { scratch.join(format!("{mode}-{k}")) };
    let (mut plain, mut watched_rates, mut streamed, mut run_cycles) =
        (vec![], vec![], vec![], vec![]);
    for k in 0..args.rounds {
        let (plain_dir, watched_dir) = (run_dir("plain", k), run_dir("watched", k));
        let port = crate::viz::viewer::free_local_port()?;
        let (plain_run, watched_run) = if k % 2 == 0 {
            let p = train(&exe, args, &plain_dir, None)?;
            (p, train(&exe, args, &watched_dir, Some(port))?)
        } else {
            let w = train(&exe, args, &watched_dir, Some(port))?;
            (train(&exe, args, &plain_dir, None)?, w)
        };
        let watched_result = watch(&exe, args, &watched_dir, watched_run);
        finish(plain_run, &plain_dir)?;
        let (cycles, seen) = watched_result?;
        plain.push(rate_of(&plain_dir)?.0);
        let rate = rate_of(&watched_dir)?.0;
        watched_rates.push(rate);
        run_cycles.push(cycles);
        streamed.push(seen);
        if !args.json {
            eprintln!(
                "round {}: plain {:.0} env steps/s, watched {:.0} ({} of {} cycles streamed)",
                k + 1,
                plain[k],
                rate,
                seen,
                cycles
            );
        }
    }
    let _ = std::fs::remove_dir_all(&scratch);
    let fig = ServeFigure {
        map: args.map.clone(),
        env_steps: args.steps,
        ratio: median(&watched_rates) / median(&plain),
        plain_steps_per_second: plain,
        watched_steps_per_second: watched_rates,
        cycles_streamed: streamed,
        cycles_run: run_cycles,
        watcher: if args.window {
            "clmarl dashboard window + stream reader"
        } else {
            "dashboard follower + stream reader"
        },
    };
    let cpu = crate::train::kernels::simd::cpu_model();
    if args.json {
        println!("{}", serde_json::to_string_pretty(&fig)?);
    } else {
        println!(
            "{} ({cpu}): {} env steps, median {:.0} env steps/s plain, {:.0} served and watched ({}): {:.1}% of plain",
            fig.map,
            fig.env_steps,
            median(&fig.plain_steps_per_second),
            median(&fig.watched_steps_per_second),
            fig.watcher,
            100.0 * fig.ratio
        );
    }
    Ok(ExitCode::SUCCESS)
}
