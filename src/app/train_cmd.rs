//! `clmarl train`: its arguments, the config they resolve to, and the run they start.

use crate::train::config::TrainConfig;
use crate::train::learn::torch_env::{self, Threads};
use crate::train::run::checkpoint;
use crate::train::run::trainer::{RunOptions, Trainer};
use anyhow::{Context, Result};
use clap::Args;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Map name (`clmarl maps` lists them) [default: 3m, or the config file's].
    #[arg(long)]
    pub map: Option<String>,
    /// The method [default: cl-marl]. qmix, vdn, iql: level 7 throughout, no CGRPA.
    /// qmix+flexdiff: the curriculum alone; qmix+cgrpa: CGRPA alone. cl-marl: the
    /// project's calibrated FlexDiff rule and CGRPA without the policy-gradient term.
    /// cl-marl-paper: the paper as written (its FlexDiff rule with the zeta gate, CGRPA as
    /// Algorithm 2: the policy-gradient term and the target network's argmax), with one
    /// fix: Algorithm 2 descends on A log pi, which would make advantaged actions less
    /// likely; the term is -A log pi, the policy gradient's sign.
    /// cl-marl-ref: the authors' public FlexDiff and CGRPA on this pymarl backbone.
    #[arg(long)]
    pub method: Option<String>,
    /// Total env steps (t_max) [default: 2050000, pymarl's; 300000 with --demo].
    #[arg(long)]
    pub steps: Option<u64>,
    /// Seed of the run's networks, exploration and episodes, 0..=2^63-1 (the largest a
    /// TOML config holds) [default: 0].
    #[arg(long, value_parser = clap::value_parser!(u64).range(0..=i64::MAX as u64))]
    pub seed: Option<u64>,
    /// Hyperparameter preset: pymarl (default), pymarl2, or smacv2 (pymarl2 as SMACv2 runs
    /// it: batches of 128, one update per 8 episodes, td_lambda 0.4).
    #[arg(long, default_value = "pymarl")]
    pub preset: String,
    /// A TOML config file (pymarl's names); fields not in it keep the preset's values.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override any config field, e.g. --set lr=0.001 --set flexdiff.window=15.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Run directory (default runs/MAP/METHOD/seedS-TIMESTAMP).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Continue the run in this directory from its newest complete checkpoint. With
    /// --set, the run's config changes from here on (e.g. --set lr=0.0001 after a NaN;
    /// written to its config.toml and said in its events); map and method stay.
    #[arg(long, conflicts_with_all = ["map", "method", "steps", "seed", "config", "run_dir", "init_from"])]
    pub resume: Option<PathBuf>,
    /// Start a run that stopped before its first checkpoint again from step 0 (with
    /// --resume RUN_DIR, or --run-dir RUN_DIR and a new config); its files are kept in
    /// RUN_DIR/aborted-TIMESTAMP/.
    #[arg(long)]
    pub restart: bool,
    /// Start from the model of this checkpoint (RUN/checkpoints/cycle_N, or a run
    /// directory's latest), e.g. to train a level-7 policy further at level 8 with
    /// `--set schedule=fixed:8`; recorded in the run's config as `init_from`.
    #[arg(long)]
    pub init_from: Option<PathBuf>,
    /// Pin the training difficulty (1..10) from the start.
    #[arg(long)]
    pub pin_difficulty: Option<crate::arena::Difficulty>,
    /// Never open the dashboard.
    #[arg(long)]
    pub headless: bool,
    /// Record telemetry and battles to this .rrd file (default RUN_DIR/recording.rrd; a
    /// resumed run records to the next part, RUN_DIR/recording-001.rrd, ...). An existing
    /// file is never overwritten without --replace-rrd.
    #[arg(long)]
    pub rrd: Option<PathBuf>,
    /// Let --rrd overwrite an existing file.
    #[arg(long, requires = "rrd")]
    pub replace_rrd: bool,
    /// Do not write a recording file.
    #[arg(long, conflicts_with = "rrd")]
    pub no_rrd: bool,
    /// Start a new recording file every N evaluation cycles (N >= 1).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub rrd_rollover: Option<u64>,
    /// Which evaluation battles to record: none, every, every:K (the first test battle of
    /// every K-th cycle), current (the first battle at the current training level).
    #[arg(long, default_value = "every:5")]
    pub record_battles: crate::viz::sink::BattleSelection,
    /// Stream live to a Rerun viewer that this run starts (needs a display).
    #[arg(long)]
    pub spawn_viewer: bool,
    /// One window: the Rerun viewer in process with the dashboard beside it (needs a
    /// build with `--features embedded-viewer`).
    #[arg(long)]
    pub embedded_viewer: bool,
    /// Open the dashboard without starting a Rerun viewer beside it.
    #[arg(long)]
    pub no_viewer: bool,
    /// How many times a second the dashboard redraws on its own (input redraws at once).
    /// Default: 10 with a GPU, 2 where OpenGL is software-rendered (llvmpipe), whose
    /// drawing takes the CPU from training.
    #[arg(long)]
    pub ui_fps: Option<f64>,
    /// Nice value of the dashboard and the viewer it starts (0..=19; 0 = the trainer's
    /// priority): where drawing runs on the CPU it then takes mostly idle time.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(i32).range(0..=19))]
    pub ui_nice: i32,
    /// Measure the panel's cost: after 15 s, alternate S seconds of drawing and of not
    /// drawing, and print the trainer's speed in each at the end (scripts/dashboard-ab.sh).
    #[arg(long, hide = true)]
    pub ui_ab_secs: Option<f64>,
    /// Stream live to a running Rerun viewer at HOST:PORT (or a rerun+http:// URL).
    #[arg(long)]
    pub connect: Option<String>,
    /// Serve the run's Rerun stream with Rerun's gRPC server at HOST:PORT (default
    /// 127.0.0.1:9876): a viewer started later, `rerun rerun+http://HOST:PORT/proxy`, gets
    /// the whole history (within --serve-memory). The URL is printed and written to
    /// RUN_DIR/serve.json. Loopback by default: the stream has no password, so reach it
    /// from elsewhere through an SSH tunnel, or bind 0.0.0.0 on a trusted network.
    #[arg(long, value_name = "HOST:PORT", num_args = 0..=1, default_missing_value = "127.0.0.1:9876")]
    pub serve: Option<std::net::SocketAddr>,
    /// Also serve Rerun's web viewer on PORT (default 9090, on --serve's interface), its
    /// page already pointed at the stream; implies --serve.
    #[arg(long, value_name = "PORT", num_args = 0..=1, default_missing_value = "9090")]
    pub serve_web: Option<u16>,
    /// How much history the served stream keeps, e.g. 1GiB, 200MB or 10% (of RAM); past
    /// it the earliest data goes first, the map and the layout stay.
    #[arg(long, value_name = "LIMIT", default_value = crate::viz::serve::DEFAULT_MEMORY, value_parser = memory_limit)]
    pub serve_memory: rerun::MemoryLimit,
    /// No per-cycle lines or progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Where the learner runs: cpu (the default; the fused kernels) or cuda[:N]
    /// (libtorch's ops on GPU N; docs/training.md, "On a GPU"). With --resume, where this part of
    /// the run trains (its config keeps where it started).
    #[arg(long)]
    pub device: Option<crate::train::config::device::DeviceSpec>,
    /// Settings where the curriculum acts within minutes, for a first look (`make run`):
    /// a test every 2000 env steps with 8 episodes, a FlexDiff window of 4 cycles,
    /// 300000 env steps unless --steps; --set still overrides each.
    #[arg(long)]
    pub demo: bool,
}

fn memory_limit(s: &str) -> Result<rerun::MemoryLimit, String> {
    rerun::MemoryLimit::parse(s)
}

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
    let named =
        |key: &str| file_keys.iter().any(|k| k == key) || args.set.iter().any(|s| sets_key(s, key));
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
    // A config that cannot run is refused before any note about how it would run.
    cfg.validate()?;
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
    // Algorithm 2's split of the losses runs on libtorch's ops only (the fused kernels'
    // backward passes are joint); the config records it.
    if cfg.fused_kernels && cfg.cgrpa.losses == crate::train::config::cgrpa::CgrpaLosses::Split {
        cfg.fused_kernels = false;
        eprintln!(
            "note: cgrpa.losses = \"split\" trains on libtorch's ops (fused_kernels = false): the fused kernels train the networks jointly"
        );
    }
    // A ladder's levels other than 7 were graded on one set of mechanics; say so when
    // the run plays another (an ablation may mean to).
    if cfg.env.mechanics != cfg.env.ladder.graded_on() {
        eprintln!(
            "note: ladder {} was graded on {}, and this run plays {}: its levels other than 7 are not graded for this game (docs/arena.md, \"Ladders\")",
            cfg.env.ladder,
            cfg.env.ladder.graded_on(),
            cfg.env.mechanics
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
pub fn sets_key(assignment: &str, key: &str) -> bool {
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
    if let Some(dir) = &args.resume
        && let Ok(cfg) = TrainConfig::of_run(dir)
        && let Some(host) = &cfg.host
    {
        anyhow::bail!(
            "{} was trained by {} ({}), not by `clmarl train`: go on with it in {} (the curriculum runner starts a new run directory)",
            dir.display(),
            host.name,
            host.algorithm,
            host.name
        );
    }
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
    // Where this process's wall time went (the run's last `timing` event).
    let timing = crate::train::run::telemetry::last_event(dir, "timing")
        .map_or(String::new(), |e| format!("; {}", e.message));
    if reached >= t_max {
        println!(
            "done: {reached} env steps{test}{timing}; metrics in {}",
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
