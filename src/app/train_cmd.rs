//! `clmarl train` and `clmarl eval`.

use super::cli::{EvalArgs, TrainArgs};
use crate::train::config::TrainConfig;
use crate::train::learn::torch_env::{self, Threads};
use crate::train::run::checkpoint;
use crate::train::run::trainer::{RunOptions, Trainer};
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// The resolved config of `clmarl train` (preset, method, file, --set, flags).
///
/// The method is chosen once, from the most specific source (`--set method=`, then
/// `--method`, then the file's `method`, then cl-marl), and applied before every other
/// field, so a method named anywhere trains that method and any field can still be set.
pub fn resolve_config(args: &TrainArgs) -> Result<TrainConfig> {
    let mut cfg = TrainConfig::preset(&args.preset)?;
    let file = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read config {}", path.display()))?;
            let table: toml::Table = toml::from_str(&text)
                .with_context(|| format!("{} is not valid TOML", path.display()))?;
            Some((path, table))
        }
        None => None,
    };
    let is_method = |s: &&String| sets_key(s, "method");
    let set_method = args.set.iter().rfind(is_method).map(|s| {
        s.split_once('=')
            .map_or("", |(_, v)| v.trim())
            .trim_matches('"')
            .to_string()
    });
    let file_method = file
        .as_ref()
        .and_then(|(_, t)| t.get("method").and_then(|m| m.as_str()).map(String::from));
    let file_names_fused_kernels = file
        .as_ref()
        .is_some_and(|(_, t)| t.contains_key("fused_kernels"));
    let method = set_method
        .or_else(|| args.method.clone())
        .or(file_method)
        .unwrap_or_else(|| "cl-marl".into());
    cfg.apply_method(&method)?;
    let file_keys = file.as_ref().map(|(_, t)| flat_keys("", t));
    if let Some((path, mut table)) = file {
        table.remove("method");
        cfg.merge_toml(&toml::to_string(&table)?)
            .with_context(|| format!("in {}", path.display()))?;
    }
    if args.demo {
        for (key, value) in DEMO {
            cfg.set(&format!("{key}={value}"))?;
        }
    }
    if let Some(m) = &args.map {
        cfg.map = m.clone();
    }
    if let Some(s) = args.steps {
        cfg.t_max = s;
    }
    if let Some(s) = args.seed {
        cfg.seed = s;
    }
    // SMACv2's defaults for its scenarios (and its starts for a map switched to it),
    // where neither the file nor a --set names them.
    let file_keys = file_keys.unwrap_or_default();
    let named = |key: &str| {
        file_keys.iter().any(|k| k == key)
            || args
                .set
                .iter()
                .any(|s| s.split_once('=').is_some_and(|(k, _)| k.trim() == key))
    };
    cfg.smacv2_defaults(&named)?;
    // A schedule first: `flexdiff:PRESET` sets every FlexDiff field, which the other
    // `--set flexdiff.*` then refine, in whatever order they were given.
    let is_schedule = |s: &&String| sets_key(s, "schedule");
    for s in args.set.iter().filter(is_schedule) {
        cfg.set(s)?;
    }
    for s in args.set.iter().filter(|s| !is_method(s) && !is_schedule(s)) {
        cfg.set(s)?;
    }
    cfg.smacv2_defaults(&named)?;
    if let Some(p) = &args.init_from {
        cfg.init_from = Some(p.clone());
    }
    if let Some(d) = args.device {
        cfg.device = d;
    }
    // Decided once, here: where the fused kernels would be slower than libtorch's ops,
    // a new run uses libtorch's (unless its config names `fused_kernels` itself); the
    // run's config records what it uses, so a resume takes the same path.
    let chosen = args.set.iter().any(|s| sets_key(s, "fused_kernels")) || file_names_fused_kernels;
    let path = crate::train::kernels::simd::process();
    if cfg.fused_kernels && !chosen && !crate::train::kernels::simd::fused_kernels_pay(path) {
        cfg.fused_kernels = false;
        eprintln!(
            "note: this CPU runs the fused kernels only on their {path} path, slower than libtorch's ops: training with libtorch's (fused_kernels = false)"
        );
    }
    // The config records where the model came from wherever the run is later read.
    if let Some(p) = &cfg.init_from {
        let abs = p.canonicalize().with_context(|| {
            format!(
                "init_from = {}: no such checkpoint or run directory",
                p.display()
            )
        })?;
        cfg.init_from = Some(abs);
    }
    cfg.validate()?;
    Ok(cfg)
}

/// Every key of a TOML table, dotted (`env.smacv2.prob_obs_enemy`).
fn flat_keys(prefix: &str, t: &toml::Table) -> Vec<String> {
    t.iter()
        .flat_map(|(k, v)| {
            let key = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            let mut keys = vec![key.clone()];
            if let toml::Value::Table(inner) = v {
                keys.extend(flat_keys(&key, inner));
            }
            keys
        })
        .collect()
}

/// Whether a `--set KEY=VALUE` assigns `key`.
fn sets_key(assignment: &str, key: &str) -> bool {
    assignment
        .split_once('=')
        .is_some_and(|(k, _)| k.trim() == key)
}

/// `--demo`'s settings, in `--set` form (said on screen as they are).
pub const DEMO: [(&str, &str); 4] = [
    ("test_interval", "2000"),
    ("test_nepisode", "8"),
    ("flexdiff.window", "4"),
    ("t_max", "300000"),
];

/// `--demo`'s settings in words, for the terminal and the panel.
pub fn demo_note() -> String {
    let set: Vec<String> = DEMO.iter().map(|(k, v)| format!("{k}={v}")).collect();
    format!(
        "demo settings ({}): the curriculum decides every cycle once 4 cycles are in",
        set.join(", ")
    )
}

fn default_run_dir(cfg: &TrainConfig) -> PathBuf {
    let stamp = crate::train::run::stamp::now();
    PathBuf::from("runs")
        .join(&cfg.map)
        .join(cfg.method.replace('+', "_"))
        .join(format!("seed{}-{stamp}", cfg.seed))
}

/// `clmarl train`'s exit status when a run stopped before its budget (Ctrl-C, SIGTERM,
/// the dashboard's Stop) with a checkpoint to resume from: EX_TEMPFAIL, "try again".
pub const EXIT_INTERRUPTED: u8 = 75;

pub fn train(args: &TrainArgs, threads: Threads) -> Result<ExitCode> {
    torch_env::configure(threads);
    let opts = RunOptions {
        pin: args.pin_difficulty,
        progress: !args.quiet,
        device: args.device,
        ..RunOptions::default()
    };
    // Before anything is written: a flag this build cannot honour is an error, and so is
    // a recording that would overwrite another.
    let (embedded_stream, window) = embedded_window(args)?;
    if let Some(p) = &args.rrd
        && p.exists()
        && !args.replace_rrd
    {
        anyhow::bail!(
            "{} already exists: a recording is never overwritten silently; pass --replace-rrd to replace it, or choose another --rrd",
            p.display()
        );
    }
    // Every server and connection the run streams to is up before the run directory is
    // touched: a taken port or a bad address leaves nothing that blocks the retry.
    let serving = bind_servers(args)?;
    let connected = match &args.connect {
        Some(addr) => Some(crate::viz::viewer::connect(addr)?),
        None => None,
    };
    let mut trainer = match (&args.resume, args.restart) {
        (Some(dir), false) => Trainer::resume_with(dir, opts, &args.set)?,
        (Some(dir), true) if args.set.is_empty() => Trainer::restart(dir, None, opts)?,
        (Some(dir), true) => {
            let mut cfg = TrainConfig::of_run(dir)?;
            for s in &args.set {
                cfg.set(s)?;
            }
            Trainer::restart(dir, Some(cfg), opts)?
        }
        (None, restart) => {
            let cfg = resolve_config(args)?;
            match (&args.run_dir, restart) {
                (Some(dir), true) => Trainer::restart(dir, Some(cfg), opts)?,
                (None, true) => anyhow::bail!(
                    "--restart needs the run to start again: --resume RUN_DIR (its own config) or --run-dir RUN_DIR (this command's config)"
                ),
                (dir, false) => {
                    let run_dir = dir.clone().unwrap_or_else(|| default_run_dir(&cfg));
                    Trainer::new(cfg, RunOptions { run_dir, ..opts })?
                }
            }
        }
    };
    let served = match serving {
        Some(s) => Some(announce_servers(s, args, &trainer.opts.run_dir)?),
        None => None,
    };
    let viewer = attach_rerun(
        &mut trainer,
        args,
        embedded_stream.or(connected),
        served.as_ref().map(|s| &s.served),
    )?;
    // The run's commands: from its dashboard and from its control endpoint alike.
    let (cmd_tx, cmd_rx) = super::dashboard::channel::command_channel();
    trainer.set_commands(cmd_rx);
    let control = start_control(&mut trainer, cmd_tx.clone());
    if !args.quiet {
        eprintln!(
            "training {} on {} for {} env steps (schedule {}), run directory {}",
            trainer.cfg.method,
            trainer.cfg.map,
            trainer.cfg.t_max,
            trainer.cfg.schedule,
            trainer.opts.run_dir.display()
        );
        if args.demo {
            eprintln!("{}", demo_note());
        }
    }
    let dir = trainer.opts.run_dir.clone();
    let t_max = trainer.cfg.t_max;
    if use_dashboard(args) {
        let ui = super::dashboard::UiOptions {
            fps: args.ui_fps,
            nice: args.ui_nice,
            ab_secs: args.ui_ab_secs,
            viewer_pid: viewer.as_ref().map(|v| v.pid()),
            note: args.demo.then(demo_note),
        };
        super::dashboard::train_with_dashboard(trainer, cmd_tx, window, ui)?;
    } else {
        // On a thread of its own, as under the dashboard (measured faster here than
        // the main thread: glibc gives the main thread its sbrk arena).
        std::thread::Builder::new()
            .name("trainer".into())
            .spawn(move || trainer.run())?
            .join()
            .map_err(|_| anyhow::anyhow!("the training thread panicked"))??;
        drop(cmd_tx);
    }
    drop(control);
    drop(served);
    report_end(&dir, t_max)
}

/// A served run's servers and the serve.json that names them: the file goes with the
/// servers however the run ends (a finished run, an error, a panic on the way out).
struct Serving {
    served: crate::viz::serve::Served,
    file: PathBuf,
}

impl Drop for Serving {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.file);
    }
}

/// `--serve` / `--serve-web`: Rerun's servers for this run. A port that cannot be served
/// is an error before the run starts.
fn bind_servers(args: &TrainArgs) -> Result<Option<crate::viz::serve::Served>> {
    use crate::viz::serve;
    let Some(addr) = args.serve.or(args.serve_web.map(|_| serve::DEFAULT_ADDR)) else {
        return Ok(None);
    };
    serve::serve(addr, args.serve_memory, args.serve_web).map(Some)
}

/// The served URLs, printed and written to RUN_DIR/serve.json.
fn announce_servers(
    served: crate::viz::serve::Served,
    args: &TrainArgs,
    run_dir: &Path,
) -> Result<Serving> {
    let file = run_dir.join(crate::viz::serve::SERVE_FILE);
    std::fs::write(&file, serde_json::to_string_pretty(&served.urls)?)
        .with_context(|| format!("writing {}", file.display()))?;
    if !args.quiet {
        eprintln!(
            "serving the Rerun stream at {} (open it with `rerun {}`), keeping up to {} of history",
            served.urls.grpc, served.urls.grpc, args.serve_memory
        );
        if let Some(web) = &served.urls.web {
            eprintln!("serving Rerun's web viewer at {web}");
        }
    }
    Ok(Serving { served, file })
}

/// The run's control endpoint (`app::control`): `clmarl control` and `clmarl dashboard`
/// reach the run through it. A run that cannot serve one trains on without (said once).
fn start_control(
    trainer: &mut Trainer,
    commands: crossbeam::channel::Sender<crate::train::run::telemetry::Request>,
) -> Option<crate::app::control::server::ControlServer> {
    let initial = trainer.control_state();
    match crate::app::control::server::start(&trainer.opts.run_dir, commands, initial) {
        Ok((server, sink)) => {
            trainer.add_sink(Box::new(sink));
            Some(server)
        }
        Err(e) => {
            eprintln!(
                "warning: no control endpoint for this run ({e:#}); it trains on without one"
            );
            None
        }
    }
}

/// The terminal's last word on a run: where it ended, from the run's own files (the
/// same numbers as its `end` event and checkpoint), and how to go on if it stopped early.
fn report_end(dir: &Path, t_max: u64) -> Result<ExitCode> {
    let last = crate::train::run::metrics::read_jsonl(&dir.join("metrics.jsonl"))?
        .last()
        .cloned();
    let reached = checkpoint::resume_point(dir)
        .and_then(|p| checkpoint::read_state_steps(&p.dir))
        .unwrap_or(0);
    let test = last.as_ref().map_or(String::new(), |r| {
        format!(
            "; last test win rate at {} = {:.3}, return {:.2}",
            r.test_difficulty, r.test_win_rate, r.test_return
        )
    });
    if reached >= t_max {
        println!(
            "done: {reached} env steps{test}; metrics in {}",
            dir.join("metrics.jsonl").display()
        );
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "stopped at env step {reached} of {t_max}{test}; everything up to there is saved; continue with `clmarl train --resume {}`",
        dir.display()
    );
    Ok(ExitCode::from(EXIT_INTERRUPTED))
}

/// `--embedded-viewer`: the in-process stream for the viewer and the window to open.
#[cfg(feature = "embedded-viewer")]
fn embedded_window(
    args: &TrainArgs,
) -> Result<(Option<rerun::RecordingStream>, super::dashboard::Window)> {
    if !args.embedded_viewer {
        return Ok((None, super::dashboard::Window::Own));
    }
    if !use_dashboard(args) {
        anyhow::bail!(
            "--embedded-viewer needs a display and no --headless (DISPLAY/WAYLAND_DISPLAY unset?)"
        );
    }
    let (rec, rx) = super::dashboard::embedded::in_process_stream()?;
    Ok((Some(rec), super::dashboard::Window::Embedded(rx)))
}

#[cfg(not(feature = "embedded-viewer"))]
fn embedded_window(
    args: &TrainArgs,
) -> Result<(Option<rerun::RecordingStream>, super::dashboard::Window)> {
    if args.embedded_viewer {
        anyhow::bail!(
            "this build has no embedded viewer: rebuild with `cargo build --release --features embedded-viewer` (needs libudev-dev), or drop --embedded-viewer to use the separate Rerun viewer"
        );
    }
    Ok((None, super::dashboard::Window::Own))
}

/// The dashboard opens where a display exists, unless --headless.
fn use_dashboard(args: &TrainArgs) -> bool {
    !args.headless && crate::viz::viewer::has_display()
}

/// Add the Rerun sink: a file (default RUN_DIR/recording.rrd) and/or a live viewer
/// (`given`: the embedded viewer's stream or `--connect`'s, made before the run started).
/// Returns the viewer process we started, if any (it is closed when dropped).
fn attach_rerun(
    trainer: &mut Trainer,
    args: &TrainArgs,
    given: Option<rerun::RecordingStream>,
    served: Option<&crate::viz::serve::Served>,
) -> Result<Option<crate::viz::viewer::ViewerProcess>> {
    use crate::viz::sink::{BattleSelection, RerunSink};
    use crate::viz::viewer::{ViewerProcess, has_display};
    let battles: BattleSelection = args.record_battles;
    // The run's own recording goes on in its next part (a resume never overwrites what
    // was recorded before); an --rrd file was checked before the run started.
    let rrd = match (&args.rrd, args.no_rrd) {
        (_, true) => None,
        (Some(p), false) => Some((p.clone(), 0)),
        (None, false) => {
            let base = trainer.opts.run_dir.join("recording.rrd");
            let index = crate::viz::parts::next_index(&base);
            Some((base, index))
        }
    };
    let mut viewer = None;
    if !args.headless && !has_display() && !args.quiet {
        eprintln!(
            "no display found (DISPLAY/WAYLAND_DISPLAY unset): running headless; telemetry goes to the .rrd file{}",
            if args.no_rrd {
                " (disabled by --no-rrd)"
            } else {
                ""
            }
        );
    }
    let want_viewer = given.is_none()
        && !args.no_viewer
        && (args.spawn_viewer
            || (use_dashboard(args) && crate::viz::viewer::find_viewer().is_some()));
    let live = if given.is_some() {
        given
    } else if want_viewer {
        if has_display() {
            let mut v = ViewerProcess::spawn(&[], args.ui_nice)?;
            std::thread::sleep(std::time::Duration::from_millis(800));
            if v.is_running() {
                let rec = v.connect()?;
                viewer = Some(v);
                Some(rec)
            } else {
                eprintln!(
                    "{}: continuing with the dashboard and the .rrd file",
                    v.why_it_exited()
                );
                None
            }
        } else {
            eprintln!(
                "no display found (DISPLAY/WAYLAND_DISPLAY unset): not starting a viewer; recording to the .rrd file only"
            );
            None
        }
    } else {
        None
    };
    let live: Vec<rerun::RecordingStream> = live
        .into_iter()
        .chain(served.map(|s| s.stream.clone()))
        .collect();
    if rrd.is_none() && live.is_empty() {
        return Ok(None);
    }
    let l_toler = trainer.cfg.flexdiff.l_toler;
    let sink = RerunSink::new_at(
        rrd.as_ref().map(|(p, i)| (p.as_path(), *i)),
        args.rrd_rollover,
        live,
        battles,
        l_toler,
    )?;
    if let (Some(p), false) = (sink.file_path(), args.quiet) {
        eprintln!("recording to {}", p.display());
    }
    trainer.add_sink(Box::new(sink));
    Ok(viewer)
}

/// A checkpoint's greedy evaluation at `levels` (`ladder`: the run's own unless given),
/// with the run's own config. Every level sees the same episode seeds.
pub fn evaluate_checkpoint(
    path: &Path,
    levels: &[crate::arena::Difficulty],
    episodes: usize,
    seed: u64,
    ladder: Option<crate::arena::Ladder>,
) -> Result<(
    TrainConfig,
    PathBuf,
    Vec<crate::train::run::trainer::EvalSummary>,
)> {
    let (run, ckpt) = checkpoint::resolve(path)?;
    let run_cfg = TrainConfig::of_run(&run)?;
    let mut cfg = run_cfg.clone();
    cfg.seed = seed;
    // The model is the checkpoint's own; the run it started from is not needed.
    cfg.init_from = None;
    // Greedy episodes act on the CPU's kernel whatever device the run trained on.
    cfg.device = crate::train::config::device::DeviceSpec::Cpu;
    if let Some(l) = ladder {
        cfg.env.ladder = l;
    }
    let scratch = tempfile_dir()?;
    let mut results = Vec::new();
    for level in levels {
        // A fresh trainer per level: every level sees the same episode seeds.
        let mut t = Trainer::new(
            cfg.clone(),
            RunOptions {
                run_dir: scratch.join(level.level().to_string()),
                ..RunOptions::default()
            },
        )?;
        checkpoint::load_model(&mut t.learner, &ckpt.join(checkpoint::MODEL_FILE), 0)?;
        results.push(t.evaluate(*level, episodes, false)?);
    }
    let _ = std::fs::remove_dir_all(&scratch);
    Ok((run_cfg, ckpt, results))
}

pub fn eval(args: &EvalArgs, threads: Threads) -> Result<ExitCode> {
    torch_env::configure(threads);
    let (run_cfg, ckpt, results) = evaluate_checkpoint(
        &args.checkpoint,
        &args.difficulty.0,
        args.episodes as usize,
        args.seed,
        args.ladder,
    )?;
    let ladder = args.ladder.unwrap_or(run_cfg.env.ladder);
    if args.json {
        let json = match results.as_slice() {
            [one] => serde_json::to_string_pretty(one)?,
            many => serde_json::to_string_pretty(many)?,
        };
        println!("{json}");
    } else {
        println!(
            "{}: {} greedy episodes per level, ladder {}, seed {}",
            ckpt.display(),
            args.episodes,
            ladder,
            args.seed
        );
        println!(
            "{:>5}  {:<12} {:>8}  {:<15} {:>11} {:>9} {:>10}",
            "level", "name", "win rate", "95% interval", "mean return", "timeouts", "mean steps"
        );
        for s in &results {
            let wins = (s.win_rate * s.episodes as f64).round() as usize;
            let (lo, hi) = crate::arena::calibrate::wilson(wins, s.episodes);
            let name = s.difficulty.profile_on(ladder).name;
            println!(
                "{:>5}  {:<12} {:>8.3}  [{lo:.2}, {hi:.2}]    {:>11.2} {:>9.3} {:>10.1}",
                s.difficulty, name, s.win_rate, s.mean_return, s.timeout_rate, s.mean_steps
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn tempfile_dir() -> Result<PathBuf> {
    let p = std::env::temp_dir().join(format!("clmarl-eval-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&p);
    Ok(p)
}
