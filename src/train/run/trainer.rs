//! The training loop: pymarl's episode runner and learner schedule, evaluation cycles at
//! the fixed test level and the curriculum level, the difficulty schedule, checkpoints
//! and resumption, and a command channel for the dashboard.

use crate::arena::{Difficulty, Env, map_by_name};
use crate::train::config::{CurriculumSeeds, TrainConfig};
use crate::train::curriculum::schedule::Schedule;
use crate::train::learn::buffer::{Dims, Episode, ReplayBuffer};
use crate::train::learn::learner::Learner;
use crate::train::run::buffer_log::BufferLog;
use crate::train::run::checkpoint;
use crate::train::run::durable;
use crate::train::run::eval_episode::{EpisodeMilestones, EvalEpisode};
use crate::train::run::extend;
use crate::train::run::metrics::{CycleRecord, MetricsWriter, StatsMean};
use crate::train::run::progress::Progress;
use crate::train::run::runner::{Actor, EpisodeOutcome, epsilon, run_episode};
use crate::train::run::telemetry::{
    AckState, BattleKind, Command, Origin, Request, Sink, StepFrame, TrainEvent, confirmation,
};
use crate::train::run::timing::{Phase, RunClock};
use anyhow::{Context, Result, bail};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

pub use crate::train::run::state::TrainerState;

static INTERRUPTED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Ctrl-C / SIGTERM stop a run cleanly (checkpoint, flush) instead of losing it; the
/// handler only raises a flag that the training loop and the dashboard poll.
fn install_interrupt_handler() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let _ = ctrlc::set_handler(|| INTERRUPTED.store(true, std::sync::atomic::Ordering::SeqCst));
    });
}

/// Whether Ctrl-C or SIGTERM arrived since the process started a run.
pub fn interrupt_requested() -> bool {
    INTERRUPTED.load(std::sync::atomic::Ordering::SeqCst)
}

/// How a run is driven.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    pub run_dir: PathBuf,
    /// Pin the difficulty from the start (`--pin-difficulty`).
    pub pin: Option<Difficulty>,
    /// Print one line per cycle and show a progress bar on a terminal.
    pub progress: bool,
    /// The learner's device for this process, over the config's (`--device`; a resumed
    /// run may move from a GPU machine to a CPU one and back).
    pub device: Option<crate::train::config::device::DeviceSpec>,
}

/// The networks, or an error naming the sizes when they do not fit in memory (libtorch
/// panics on an allocation it cannot make).
fn build_learner(cfg: &TrainConfig, dims: Dims, device: tch::Device) -> Result<Learner> {
    crate::panics::quietly_catch(|| Learner::new(&cfg.learner(), dims, device)).map_err(|p| {
        let text = crate::panics::message(p.as_ref());
        let what = text
            .find("you tried to allocate")
            .map(|i| text[i..].lines().next().unwrap_or_default().to_string())
            .unwrap_or_else(|| text.lines().next().unwrap_or_default().to_string());
        anyhow::anyhow!(
            "cannot build the networks with rnn_hidden_dim = {}, mixing_embed_dim = {}, hypernet_embed = {} ({what}): choose smaller sizes",
            cfg.rnn_hidden_dim,
            cfg.mixing_embed_dim,
            cfg.hypernet_embed
        )
    })
}

pub fn mix_seed(seed: u64, stream: u64, index: u64) -> u64 {
    let mut z = seed
        ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ index.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Event kinds that say something went wrong or changed: on the terminal with --quiet too.
const WARNINGS: [&str; 5] = ["recover", "nan", "config", "rebuild", "rehost"];

/// Config keys a resume cannot change: they define the run (its map, its method's
/// bundle of fields, the model it started from).
const FIXED_ON_RESUME: [&str; 3] = ["map", "method", "init_from"];

/// Why a run directory without checkpoints cannot be resumed, and what to do: a run
/// stopped before its first checkpoint starts again, one whose checkpoints went missing
/// is told so.
fn no_checkpoint_message(run_dir: &Path) -> String {
    let d = run_dir.display();
    let restart = format!(
        "start it again from step 0 with `clmarl train --resume {d} --restart` (its files are kept aside in {d}/{ABORTED_PREFIX}*)"
    );
    let cycles = crate::train::run::metrics::read_jsonl(&run_dir.join("metrics.jsonl"))
        .map(|r| r.len())
        .unwrap_or(0);
    if cycles == 0 {
        return format!("{d} has no checkpoint yet (stopped before its first one): {restart}");
    }
    let dir = checkpoint::checkpoints_dir(run_dir);
    let what = if dir.exists() {
        format!("{} is empty", dir.display())
    } else {
        format!("it has no {} directory", dir.display())
    };
    format!(
        "{d} cannot be continued: {what}, though its metrics.jsonl records {cycles} evaluation cycles, so its checkpoints were deleted or moved; put them back to continue, or {restart}"
    )
}

/// A run directory's own files (removed again when a new run cannot start).
const RUN_FILES: [&str; 4] = [CONFIG_FILE, "metrics.jsonl", "metrics.csv", "events.jsonl"];
const CONFIG_FILE: &str = "config.toml";
/// Where `--restart` keeps the files of an attempt that had no checkpoint.
pub const ABORTED_PREFIX: &str = "aborted-";

fn is_aside(path: &Path) -> bool {
    path.file_name()
        .is_some_and(|n| n.to_string_lossy().starts_with(ABORTED_PREFIX))
}

/// Whether `dir` holds a run of ours (its config, metrics, events or checkpoints).
pub fn is_run_dir(dir: &Path) -> bool {
    RUN_FILES.iter().any(|f| dir.join(f).exists()) || checkpoint::has_any(dir)
}

/// A new run may only go into a new or empty directory (kept-aside attempts aside).
fn refuse_occupied(dir: &Path) -> Result<()> {
    if !dir.exists() {
        return Ok(());
    }
    if !dir.is_dir() {
        bail!(
            "{} exists and is not a directory: choose another --run-dir",
            dir.display()
        );
    }
    if let Some(pid) = durable::lock_holder(dir) {
        bail!(
            "{} is in use by another clmarl process (pid {pid}), which is training there now: choose another --run-dir, or wait for that run (`clmarl control {} status`)",
            dir.display(),
            dir.display()
        );
    }
    if is_run_dir(dir) {
        if checkpoint::resume_point(dir).is_ok() {
            bail!(
                "{} already holds a run: continue it with `clmarl train --resume {}`, or choose another --run-dir",
                dir.display(),
                dir.display()
            );
        }
        bail!(
            "{} holds a run that has no checkpoint yet (stopped before its first one): start it again from step 0 with `clmarl train --resume {} --restart` (its files are kept aside in {}/{ABORTED_PREFIX}*), or choose another --run-dir",
            dir.display(),
            dir.display(),
            dir.display()
        );
    }
    let others = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read {}", dir.display()))?
        .filter_map(|e| e.ok())
        // A killed start leaves at most the lock and a temporary file of ours.
        .filter(|e| {
            !is_aside(&e.path())
                && e.file_name() != durable::LOCK_FILE
                && !durable::is_temp_name(&e.file_name().to_string_lossy())
        })
        .count();
    if others > 0 {
        bail!(
            "{} is not empty and is not a clmarl run directory: nothing was written to it; choose a new or empty --run-dir",
            dir.display()
        );
    }
    Ok(())
}

/// Whose episodes an evaluation plays: the fixed test's (the headline numbers) or the
/// curriculum's (what the scheduler decides on). They never share seeds
/// (`CurriculumSeeds::Own`), so no decision of the scheduler is taken on test data.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EvalStream {
    Test,
    Curriculum,
}

/// Which of an evaluation's episodes go to the sinks as battles.
#[derive(Debug, Clone, Copy)]
enum Recorded {
    None,
    /// The first, numbered as the run's episode count (what runs record).
    First,
    /// Every one, numbered from this id on (`clmarl eval --rrd`).
    Every(u64),
}

impl From<bool> for Recorded {
    fn from(first: bool) -> Recorded {
        if first {
            Recorded::First
        } else {
            Recorded::None
        }
    }
}

/// The first seed-stream index of the curriculum evaluation (the test's are 1 + level).
const CURRICULUM_STREAM: u64 = 101;

/// Summary of an evaluation at one level.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct EvalSummary {
    pub difficulty: Difficulty,
    pub episodes: usize,
    pub win_rate: f64,
    pub mean_return: f64,
    pub norm_return: f64,
    /// Episodes that hit the limit with both sides standing: a policy that stalls
    /// reads apart from one that loses the fight.
    #[serde(default)]
    pub timeout_rate: f64,
    /// Mean episode length in env steps.
    #[serde(default)]
    pub mean_steps: f64,
}

pub struct Trainer {
    pub cfg: TrainConfig,
    pub opts: RunOptions,
    pub state: TrainerState,
    pub learner: Learner,
    buffer: ReplayBuffer,
    /// A resumed run's checkpoint whose replay buffer `run` reads, on the thread that
    /// trains: glibc gives each thread its own malloc arena and never lends one thread's
    /// freed memory to another's new allocations, so a buffer read on the resuming
    /// thread stayed resident beside the episodes that replaced it (a resumed
    /// 27m_vs_30m run held its 6 GB buffer twice over and was killed for memory).
    pending_buffer: Option<PathBuf>,
    /// The episode being collected, room for the episode limit reserved once: the buffer
    /// stores an exact copy of each, never an allocation cut down to its length (which
    /// left the allocator's heap full of holes no later episode fits).
    collecting: Option<Episode>,
    env: Env,
    eval_env: Env,
    actor: Actor,
    metrics: MetricsWriter,
    sinks: Vec<Box<dyn Sink>>,
    commands: Option<crossbeam::channel::Receiver<Request>>,
    paused: bool,
    step_episodes: u32,
    step_cycle: bool,
    /// The terminal's progress bar or lines, while `run` runs.
    progress: Option<Progress>,
    record_next: bool,
    stop_requested: bool,
    /// Held while this trainer owns its run directory.
    _lock: durable::RunLock,
    started: Instant,
    /// Where this process's wall time went, phase by phase (a `timing` event at the end).
    clock: RunClock,
    /// The buffer segments the last checkpoint names: the next one writes the rest.
    buffer_log: BufferLog,
    /// When the last checkpoint was written (or the run started), for `save_every_secs`.
    last_save: Instant,
    wall_offset: f64,
    reward_scale_rate: f64,
    /// What a resume found wrong with metrics.jsonl (said in a `recover` event).
    metrics_notes: Vec<String>,
}

impl Trainer {
    /// A new run in `opts.run_dir`: a new or empty directory (a run's own directory is
    /// refused with the command that continues it, any other non-empty directory is
    /// refused untouched). A run that cannot start leaves no file behind.
    pub fn new(cfg: TrainConfig, opts: RunOptions) -> Result<Trainer> {
        install_interrupt_handler();
        cfg.validate()?;
        let dir = opts.run_dir.clone();
        refuse_occupied(&dir)?;
        let created = !dir.exists();
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create run directory {}", dir.display()))?;
        // Under the lock nobody else writes here; before it, nothing here is ours to
        // clean up (another process may be starting in the same directory).
        let lock = match durable::lock_run(&dir) {
            Ok(lock) => lock,
            Err(e) => {
                if created {
                    let _ = std::fs::remove_dir(&dir); // only if it is still empty
                }
                return Err(e);
            }
        };
        if is_run_dir(&dir) {
            bail!(
                "{} was taken by another run meanwhile: choose another --run-dir",
                dir.display()
            );
        }
        durable::remove_stray_temps(&dir);
        let start = || -> Result<Trainer> {
            durable::write_atomic(&dir.join(CONFIG_FILE), cfg.to_toml()?.as_bytes())?;
            let mut t = Self::build(cfg, opts, None, lock)?;
            t.metrics.commit()?;
            t.event("build", crate::train::run::build_id::current().0)?;
            t.event("host", crate::train::run::host_id::current())?;
            if let Some(src) = t.cfg.init_from.clone() {
                t.load_initial_model(&src)?;
            }
            if let Some(pin) = t.opts.pin {
                t.apply(Command::Pin(pin).by(Origin::CommandLine))?;
            }
            Ok(t)
        };
        // A run that cannot start leaves nothing of its own behind.
        start().inspect_err(|_| {
            if created {
                let _ = std::fs::remove_dir_all(&dir);
            } else {
                // The lock file stays: a new run may take it (refuse_occupied ignores it).
                for f in RUN_FILES {
                    let _ = std::fs::remove_file(dir.join(f));
                }
            }
        })
    }

    /// Start the run in `run_dir` again from step 0 (`--restart`): only a run that was
    /// killed before its first complete checkpoint, whose files move to
    /// `run_dir/aborted-TIMESTAMP/` (nothing is deleted). `cfg` replaces the run's own
    /// config when given.
    pub fn restart(run_dir: &Path, cfg: Option<TrainConfig>, opts: RunOptions) -> Result<Trainer> {
        install_interrupt_handler();
        if !is_run_dir(run_dir) {
            // Nothing to start again: a new run, where a new one may go.
            let cfg = cfg.with_context(|| {
                format!(
                    "{} is not a clmarl run directory: --restart --resume starts a run that was killed before its first checkpoint again",
                    run_dir.display()
                )
            })?;
            let opts = RunOptions {
                run_dir: run_dir.to_path_buf(),
                ..opts
            };
            return Trainer::new(cfg, opts);
        }
        if let Ok(p) = checkpoint::resume_point(run_dir) {
            bail!(
                "{} has a complete checkpoint ({}): continue it with `clmarl train --resume {}` (without --restart)",
                run_dir.display(),
                p.dir.display(),
                run_dir.display()
            );
        }
        let cfg = match cfg {
            Some(c) => c,
            None => TrainConfig::of_run(run_dir)?,
        };
        cfg.validate()?;
        let lock = durable::lock_run(run_dir)?;
        let aside = run_dir.join(format!(
            "{ABORTED_PREFIX}{}",
            crate::train::run::stamp::now()
        ));
        std::fs::create_dir(&aside)
            .with_context(|| format!("cannot create {}", aside.display()))?;
        for entry in std::fs::read_dir(run_dir)? {
            let path = entry?.path();
            if path == aside || is_aside(&path) || path.ends_with(durable::LOCK_FILE) {
                continue;
            }
            let to = aside.join(path.file_name().unwrap_or_default());
            std::fs::rename(&path, &to)
                .with_context(|| format!("cannot move {} to {}", path.display(), to.display()))?;
        }
        drop(lock);
        let mut t = Trainer::new(
            cfg,
            RunOptions {
                run_dir: run_dir.to_path_buf(),
                ..opts
            },
        )?;
        t.event(
            "restart",
            format!(
                "started again from step 0; the files of the attempt that had no checkpoint are in {}",
                aside.display()
            ),
        )?;
        Ok(t)
    }

    /// Continue the run in `run_dir` from its newest complete checkpoint.
    pub fn resume(run_dir: &Path, opts: RunOptions) -> Result<Trainer> {
        Self::resume_with(run_dir, opts, &[])
    }

    /// Continue the run in `run_dir`, its config changed by `sets` (`KEY=VALUE`, as
    /// `--set`): a lower lr after a NaN, a longer t_max. The change is written to
    /// `config.toml` and said in a `config` event once the checkpoint has loaded; a
    /// resume that fails leaves the run directory's files as they were.
    pub fn resume_with(run_dir: &Path, mut opts: RunOptions, sets: &[String]) -> Result<Trainer> {
        install_interrupt_handler();
        let mut cfg = TrainConfig::of_run(run_dir)?;
        let budget_in_file = cfg.t_max;
        for s in sets {
            let key = s.split_once('=').map_or(s.as_str(), |(k, _)| k).trim();
            if FIXED_ON_RESUME.contains(&key) {
                bail!(
                    "--set {s}: a resumed run keeps its {key}; start a new run (with --init-from {} to carry the model over)",
                    run_dir.display()
                );
            }
            cfg.set(s)
                .with_context(|| format!("--set {s} on resuming {}", run_dir.display()))?;
        }
        cfg.validate()?;
        let lock = durable::lock_run(run_dir)?;
        durable::remove_stray_temps(run_dir);
        durable::remove_stray_temps(&checkpoint::checkpoints_dir(run_dir));
        if !checkpoint::has_any(run_dir) {
            bail!("{}", no_checkpoint_message(run_dir));
        }
        let point = checkpoint::resume_point(run_dir)?;
        let ckpt = &point.dir;
        let state_path = ckpt.join(checkpoint::STATE_FILE);
        let state: TrainerState = serde_json::from_str(
            &std::fs::read_to_string(&state_path)
                .with_context(|| format!("cannot read {}", state_path.display()))?,
        )
        .with_context(|| format!("{} is damaged", state_path.display()))?;
        let trained_with = state.config.clone();
        // The budget the run reached: its checkpoint's config says it (config.toml may
        // already name a longer one, as a sweep's copy of a screen does).
        let budget = trained_with
            .as_deref()
            .and_then(|c| TrainConfig::from_run_toml(c).ok())
            .map_or(budget_in_file, |c| c.t_max);
        // The end rows are read only where a finished run may be continued.
        let rows = if state.t_env >= budget && cfg.t_max > state.t_env {
            crate::train::run::metrics::read_jsonl(&run_dir.join("metrics.jsonl"))
                .unwrap_or_default()
        } else {
            vec![]
        };
        let (state, extension) =
            extend::continue_from(state, budget, cfg.t_max, cfg.test_interval, &rows);
        opts.run_dir = run_dir.to_path_buf();
        let new_budget = cfg.t_max;
        let mut t = Self::build(cfg, opts, Some(state), lock)?;
        checkpoint::load_model(
            &mut t.learner,
            &ckpt.join(checkpoint::MODEL_FILE),
            t.state.optimizer_steps,
        )?;
        // `resume_point` has verified the buffer's files against the manifest; `run`
        // reads them (see `pending_buffer`).
        let has_buffer = checkpoint::has_buffer(ckpt);
        let bufferless = !has_buffer && t.state.t_env < t.cfg.t_max;
        if has_buffer {
            t.pending_buffer = Some(ckpt.clone());
        }
        // Everything has loaded: from here on the run's files change.
        if !sets.is_empty() {
            durable::write_atomic(&run_dir.join(CONFIG_FILE), t.cfg.to_toml()?.as_bytes())?;
        }
        t.metrics.commit()?;
        if let Some(note) = &point.note {
            t.event("recover", note.clone())?;
        }
        for note in std::mem::take(&mut t.metrics_notes) {
            t.event("recover", note)?;
        }
        let now = t.cfg.to_toml()?;
        let changed = match &trained_with {
            Some(before) => crate::train::config::changes(before, &now)?,
            None => sets.to_vec(),
        };
        if !changed.is_empty() {
            t.event(
                "config",
                format!(
                    "this part trains with a changed config ({}); until env step {} the run trained with the one before",
                    changed.join(", "),
                    t.state.t_env
                ),
            )?;
        }
        if let Some(x) = &extension {
            let said = x.message(budget, new_budget);
            if !x.is_exact() && !t.opts.progress {
                eprintln!("warning: [extend] {said}");
            }
            t.event("extend", said)?;
        }
        if bufferless {
            t.event(
                "recover",
                format!(
                    "{} keeps no replay buffer (`clmarl archive --drop-buffers` frees a finished run's): training goes on from an empty buffer, so from env step {} the run is not the one it would have been",
                    ckpt.display(),
                    t.state.t_env
                ),
            )?;
        }
        t.event("resume", format!("resumed from {}", ckpt.display()))?;
        let (build, key) = crate::train::run::build_id::current();
        match crate::train::run::build_id::last_of_run(run_dir) {
            Some(before) if before != key => t.event(
                "rebuild",
                format!(
                    "this part runs another executable than the part before it ({before}; now {key}): if the program changed, from env step {} the run is not the experiment it started as",
                    t.state.t_env
                ),
            )?,
            _ => {}
        }
        t.event("build", build)?;
        let host = crate::train::run::host_id::current();
        let before = crate::train::run::host_id::last_of_run(run_dir);
        if let Some(said) =
            before.and_then(|b| crate::train::run::host_id::change(&b, &host, t.state.t_env))
        {
            t.event("rehost", said)?;
        }
        t.event("host", host)?;
        if let Some(d) = t.opts.device.filter(|d| *d != t.cfg.device) {
            let started = t.cfg.device;
            t.event(
                "device",
                format!("this part trains on {d} (the run started on {started})"),
            )?;
        }
        if let Some(pin) = t.opts.pin {
            t.apply(Command::Pin(pin).by(Origin::CommandLine))?;
        }
        Ok(t)
    }

    fn build(
        cfg: TrainConfig,
        opts: RunOptions,
        state: Option<TrainerState>,
        lock: durable::RunLock,
    ) -> Result<Trainer> {
        crate::train::learn::torch_env::ensure_configured();
        let map = map_by_name(&cfg.map)?;
        let env = Env::new(map.clone(), cfg.env.clone());
        let eval_env = Env::new(map, cfg.env.clone());
        let info = env.info();
        let dims = Dims::from_info(&info);
        let device_spec = opts.device.unwrap_or(cfg.device);
        let device = crate::train::learn::device::open(device_spec)?;
        let learner = build_learner(&cfg, dims, device)?;
        let cycles = cfg.t_max / cfg.test_interval + 1;
        let resumed = state.is_some();
        let state = match state {
            Some(s) => s,
            None => TrainerState {
                cycle: 0,
                t_env: 0,
                episodes: 0,
                updates: 0,
                last_target_update_episode: 0,
                last_test_t: None,
                rng: ChaCha8Rng::seed_from_u64(mix_seed(cfg.seed, 7, 0)),
                schedule: Schedule::new(cfg.schedule, &cfg.flexdiff, cycles)?,
                wall_time_s: 0.0,
                optimizer_steps: 0,
                stats: StatsMean::default(),
                cycle_episodes: 0,
                cycle_wins: 0,
                cycle_return: 0.0,
                config: None,
                before_end_eval: None,
            },
        };
        let keep = if resumed {
            state.cycle.checked_sub(1)
        } else {
            None
        };
        let (metrics, metrics_notes) = MetricsWriter::read(&opts.run_dir, keep)?;
        Ok(Trainer {
            metrics_notes,
            actor: Actor::new(dims, cfg.rnn_hidden_dim),
            buffer: ReplayBuffer::new(dims, cfg.buffer_size),
            reward_scale_rate: cfg.env.reward_scale_rate as f64,
            wall_offset: state.wall_time_s,
            cfg,
            opts,
            state,
            learner,
            env,
            eval_env,
            metrics,
            sinks: vec![],
            commands: None,
            paused: false,
            step_episodes: 0,
            step_cycle: false,
            progress: None,
            record_next: false,
            stop_requested: false,
            _lock: lock,
            started: Instant::now(),
            clock: RunClock::start(),
            buffer_log: BufferLog::default(),
            pending_buffer: None,
            collecting: None,
            last_save: Instant::now(),
        })
    }

    pub fn add_sink(&mut self, sink: Box<dyn Sink>) {
        self.sinks.push(sink);
    }

    pub fn set_commands(&mut self, rx: crossbeam::channel::Receiver<Request>) {
        self.commands = Some(rx);
    }

    pub fn metrics(&self) -> &[CycleRecord] {
        self.metrics.records()
    }

    pub fn env_info(&self) -> crate::arena::EnvInfo {
        self.env.info()
    }

    /// Exploration rate at the current env step.
    fn epsilon_now(&self) -> f64 {
        epsilon(
            self.cfg.epsilon_start,
            self.cfg.epsilon_finish,
            self.cfg.epsilon_anneal_time,
            self.state.t_env,
        )
    }

    fn wall(&self) -> f64 {
        self.wall_offset + self.started.elapsed().as_secs_f64()
    }

    /// The model a run starts from (`init_from`): only a run of the same map and network
    /// can give it; the buffer, optimizer and exploration stay fresh.
    fn load_initial_model(&mut self, src: &Path) -> Result<()> {
        let (run, ckpt) =
            checkpoint::resolve(src).with_context(|| format!("init_from = {}", src.display()))?;
        let theirs = TrainConfig::of_run(&run)?;
        let net = |c: &TrainConfig| {
            (
                c.map.clone(),
                c.mixer,
                c.rnn_hidden_dim,
                c.mixing_embed_dim,
                c.hypernet_layers,
                c.hypernet_embed,
                c.env.features,
            )
        };
        if net(&theirs) != net(&self.cfg) {
            bail!(
                "init_from = {}: that run's network ({} with the {:?} mixer, rnn {}, mixing {}) is not this run's ({} with the {:?} mixer, rnn {}, mixing {}): a model carries over only to the same map, features and network",
                src.display(),
                theirs.map,
                theirs.mixer,
                theirs.rnn_hidden_dim,
                theirs.mixing_embed_dim,
                self.cfg.map,
                self.cfg.mixer,
                self.cfg.rnn_hidden_dim,
                self.cfg.mixing_embed_dim
            );
        }
        checkpoint::load_model(&mut self.learner, &ckpt.join(checkpoint::MODEL_FILE), 0)?;
        let steps = checkpoint::read_state_steps(&ckpt)?;
        self.event(
            "init",
            format!("model from {} (trained {steps} env steps)", ckpt.display()),
        )
    }

    fn event(&mut self, kind: &str, message: String) -> Result<()> {
        self.log_event(kind, message, None)
    }

    /// Every event goes to events.jsonl (durably), the terminal and every sink.
    fn log_event(&mut self, kind: &str, message: String, from: Option<Origin>) -> Result<()> {
        let ev = TrainEvent {
            eval_index: self.state.cycle,
            env_steps: self.state.t_env,
            kind: kind.to_string(),
            message,
            from,
        };
        durable::append_line(
            &self.opts.run_dir.join("events.jsonl"),
            &serde_json::to_string(&ev)?,
        )?;
        if self.opts.progress {
            self.say(&format!("[{}] {}", ev.kind, ev.message));
        } else if WARNINGS.contains(&ev.kind.as_str()) {
            // --quiet hides progress, never what went wrong (a sweep's logs keep it).
            eprintln!("warning: [{}] {}", ev.kind, ev.message);
        }
        for s in &mut self.sinks {
            s.on_event(&ev);
        }
        Ok(())
    }

    /// Pin (Some) or release (None) the training difficulty from the next training
    /// episode, as the program (a `control` event says so).
    pub fn pin(&mut self, level: Option<Difficulty>) -> Result<()> {
        let cmd = level.map_or(Command::Release, Command::Pin);
        self.apply(cmd.into())
    }

    pub fn difficulty(&self) -> Difficulty {
        self.state.schedule.difficulty()
    }

    /// The state a command's confirmation reports (and a control endpoint starts from).
    pub fn control_state(&self) -> AckState {
        AckState {
            paused: self.paused,
            difficulty: self.state.schedule.difficulty().level(),
            pinned: self.state.schedule.pinned().is_some(),
            t_env: self.state.t_env,
            episodes: self.state.episodes,
            epsilon: self.epsilon_now(),
        }
    }

    /// The pinned level, if any.
    pub fn pinned(&self) -> Option<Difficulty> {
        self.state.schedule.pinned()
    }

    pub fn is_paused(&self) -> bool {
        self.paused
    }

    /// Carry out one intervention, log it (events.jsonl, the terminal, every sink: who
    /// asked, at which env step, what it did) and confirm it to the sinks.
    pub fn apply(&mut self, req: Request) -> Result<()> {
        let mut saved = None;
        match req.cmd {
            Command::Pause => self.paused = true,
            Command::Resume => {
                self.paused = false;
                self.step_cycle = false;
            }
            // On a running run too: one more episode, then it holds (as it says).
            Command::StepEpisode => {
                self.paused = true;
                self.step_episodes += 1;
            }
            Command::StepCycle => self.step_cycle = true,
            Command::Pin(d) => self.state.schedule.pin(Some(d)),
            Command::Release => self.state.schedule.pin(None),
            Command::RecordBattle => self.record_next = true,
            Command::Checkpoint => saved = Some(self.checkpoint()?),
            Command::Stop => self.stop_requested = true,
        }
        let ack = self.control_state();
        let mut message = format!("{} (asked by {})", confirmation(req.cmd, &ack), req.from);
        if let Some(p) = saved {
            message = format!("{message}: {}", p.display());
        }
        self.log_event("control", message, Some(req.from))?;
        for s in &mut self.sinks {
            s.on_ack(&req, &ack);
        }
        Ok(())
    }

    /// Drain the command channel; while paused, wait for commands (not busy-looping).
    fn poll_commands(&mut self) -> Result<()> {
        loop {
            let Some(rx) = self.commands.clone() else {
                return Ok(());
            };
            let msg = if self.paused
                && self.step_episodes == 0
                && !self.step_cycle
                && !self.stop_requested
            {
                match rx.recv_timeout(Duration::from_millis(50)) {
                    Ok(m) => Some(m),
                    Err(crossbeam::channel::RecvTimeoutError::Timeout) => {
                        for s in &mut self.sinks {
                            s.on_idle();
                        }
                        continue;
                    }
                    Err(crossbeam::channel::RecvTimeoutError::Disconnected) => {
                        self.stop_requested = true;
                        None
                    }
                }
            } else {
                rx.try_recv().ok()
            };
            match msg {
                Some(m) => self.apply(m)?,
                None => return Ok(()),
            }
        }
    }

    fn eval_due(&self) -> bool {
        match self.state.last_test_t {
            None => true,
            Some(t) => self.state.t_env - t >= self.cfg.test_interval,
        }
    }

    /// Run the whole schedule. Returns when t_max is reached or a Stop arrives.
    pub fn run(&mut self) -> Result<()> {
        install_interrupt_handler();
        self.load_pending_buffer()?;
        if self.opts.progress {
            self.progress = Some(Progress::start(self.state.t_env, self.cfg.t_max));
        }
        self.clock = RunClock::start();
        while self.state.t_env < self.cfg.t_max {
            let turn = Instant::now();
            self.poll_commands()?;
            if interrupt_requested() && !self.stop_requested {
                self.apply(Command::Stop.by(Origin::Signal))?;
            }
            if self.stop_requested {
                break;
            }
            if self.eval_due() {
                self.timed_evaluate_cycle()?;
                if let Some(p) = &mut self.progress {
                    p.set(self.state.t_env);
                }
                if self.step_cycle {
                    self.step_cycle = false;
                    self.paused = true;
                }
                continue;
            }
            if self.paused && self.step_episodes == 0 && !self.step_cycle {
                self.clock.add(Phase::Paused, turn.elapsed());
                continue;
            }
            self.train_episode()?;
            durable::fault_point("after-episode");
            if self.step_episodes > 0 {
                self.step_episodes -= 1;
            }
            if self.cfg.save_every_secs > 0
                && self.last_save.elapsed().as_secs() >= self.cfg.save_every_secs
            {
                let p = self.checkpoint()?;
                self.event(
                    "checkpoint",
                    format!(
                        "saved {} ({} s of wall time since the last one)",
                        p.display(),
                        self.cfg.save_every_secs
                    ),
                )?;
            }
            if let Some(p) = &mut self.progress {
                p.set(self.state.t_env);
            }
        }
        if !self.stop_requested && self.state.last_test_t != Some(self.state.t_env) {
            let before = (!self.eval_due()).then(|| self.snapshot()).transpose()?;
            self.timed_evaluate_cycle()?;
            self.state.before_end_eval = before.map(Box::new);
        }
        let p = self.checkpoint()?;
        let timing = self.clock.shares().line();
        self.event("timing", format!("this process: {timing}"))?;
        self.event(
            "end",
            format!(
                "run ended at {} env steps; checkpoint {}",
                self.state.t_env,
                p.display()
            ),
        )?;
        for s in &mut self.sinks {
            s.flush();
        }
        if let Some(p) = self.progress.take() {
            p.finish(self.state.t_env);
        }
        Ok(())
    }

    /// An evaluation cycle, its time counted as evaluation (less the checkpoint it may
    /// write, which counts as a checkpoint).
    fn timed_evaluate_cycle(&mut self) -> Result<()> {
        let (t0, saved) = (Instant::now(), self.clock.spent(Phase::Checkpoints));
        self.evaluate_cycle()?;
        let saving = self.clock.spent(Phase::Checkpoints) - saved;
        self.clock
            .add(Phase::Evaluation, t0.elapsed().saturating_sub(saving));
        Ok(())
    }

    /// A line for the terminal, above the progress bar when there is one.
    fn say(&self, line: &str) {
        match &self.progress {
            Some(p) => p.println(line),
            None => eprintln!("{line}"),
        }
    }

    /// One epsilon-greedy training episode at the schedule's level, then the gradient
    /// steps and the target update.
    pub fn train_episode(&mut self) -> Result<EpisodeOutcome> {
        let level = self.state.schedule.difficulty();
        self.env.set_difficulty(level);
        let d = level.level();
        self.env
            .reset(mix_seed(self.cfg.seed, 0, self.state.episodes));
        let eps = self.epsilon_now();
        let (dims, limit) = (self.buffer.dims, self.env.info().episode_limit as usize);
        let ep = self
            .collecting
            .get_or_insert_with(|| Episode::new(&dims, limit));
        ep.clear();
        let record = std::mem::take(&mut self.record_next);
        let sinks = &mut self.sinks;
        let (episode, t_env) = (self.state.episodes, self.state.t_env);
        let live = sinks.iter().any(|s| s.live_frames());
        let acting = Instant::now();
        let out = run_episode(
            &mut self.env,
            &self.learner.agent,
            &mut self.actor,
            eps,
            &mut self.state.rng,
            Some(&mut *ep),
            |env, r| {
                if record || live {
                    let frame = StepFrame {
                        env,
                        result: r,
                        episode,
                        env_step: t_env,
                        difficulty: d,
                        label: "train",
                    };
                    for s in sinks.iter_mut().filter(|s| record || s.live_frames()) {
                        s.on_battle_step(&frame);
                    }
                }
            },
        )?;
        self.buffer.insert(ep.clone());
        self.clock.add(Phase::Acting, acting.elapsed());
        self.state.t_env += out.steps as u64;
        self.state.episodes += 1;
        self.state.cycle_episodes += 1;
        self.state.cycle_wins += u64::from(out.won);
        self.state.cycle_return += out.episode_return;
        let updating = Instant::now();
        let update_due = self
            .state
            .episodes
            .is_multiple_of(self.cfg.episodes_per_update as u64);
        if self.buffer.len() >= self.cfg.batch_size && update_due {
            for _ in 0..self.cfg.train_steps_per_episode {
                let idx = self
                    .buffer
                    .sample_indices(self.cfg.batch_size, &mut self.state.rng);
                let batch = self.buffer.batch(&idx);
                let stats = self.learner.train(&batch).map_err(|e| {
                    let last = checkpoint::latest(&self.opts.run_dir)
                        .map(|p| p.display().to_string())
                        .unwrap_or_else(|_| "none yet".into());
                    let _ = self.event("nan", format!("{e}; the last good checkpoint is {last}"));
                    anyhow::anyhow!(
                        "{e} at env step {} (update {}); the last good checkpoint is {last}; continue from it with a lower lr or grad_norm_clip, e.g. `clmarl train --resume {} --set lr={:.0e}`",
                        self.state.t_env,
                        self.state.updates,
                        self.opts.run_dir.display(),
                        self.cfg.lr / 10.0
                    )
                })?;
                self.state.stats.add(&stats);
                self.state.updates += 1;
            }
        }
        if self.state.episodes - self.state.last_target_update_episode
            >= self.cfg.target_update_interval
        {
            self.learner.update_targets();
            self.state.last_target_update_episode = self.state.episodes;
        }
        self.clock.add(Phase::Updates, updating.elapsed());
        for s in &mut self.sinks {
            s.on_episode(&out, self.state.t_env, self.state.episodes, d, eps);
        }
        Ok(out)
    }

    /// Greedy evaluation at `level` on the test's seeds (fixed per cycle and level):
    /// the headline numbers and `clmarl eval`.
    pub fn evaluate(
        &mut self,
        level: Difficulty,
        n: usize,
        record_first: bool,
    ) -> Result<EvalSummary> {
        self.evaluate_on(EvalStream::Test, level, n, record_first)
    }

    /// Greedy evaluation at `level` on one seed stream.
    pub fn evaluate_on(
        &mut self,
        stream: EvalStream,
        difficulty: Difficulty,
        n: usize,
        record_first: bool,
    ) -> Result<EvalSummary> {
        self.evaluate_logged(stream, difficulty, n, Recorded::from(record_first), None)
    }

    /// `evaluate` on the test's seeds, with every episode's end kept (`clmarl eval
    /// --episodes-out`); with `record_from`, every episode goes to the sinks as a battle
    /// of its own, numbered from it (`clmarl eval --rrd`).
    pub fn evaluate_episodes(
        &mut self,
        difficulty: Difficulty,
        n: usize,
        record_from: Option<u64>,
    ) -> Result<(EvalSummary, Vec<EvalEpisode>)> {
        let mut ends = Vec::with_capacity(n);
        let record = record_from.map_or(Recorded::None, Recorded::Every);
        let summary =
            self.evaluate_logged(EvalStream::Test, difficulty, n, record, Some(&mut ends))?;
        Ok((summary, ends))
    }

    fn evaluate_logged(
        &mut self,
        stream: EvalStream,
        difficulty: Difficulty,
        n: usize,
        recorded: Recorded,
        mut ends: Option<&mut Vec<EvalEpisode>>,
    ) -> Result<EvalSummary> {
        self.eval_env.set_difficulty(difficulty);
        let level = difficulty.level();
        let (mut wins, mut ret) = (0usize, 0.0f64);
        let (mut timeouts, mut steps) = (0usize, 0u64);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let stream_id = match (stream, self.cfg.curriculum_eval_seeds) {
            (EvalStream::Curriculum, CurriculumSeeds::Own) => CURRICULUM_STREAM + level as u64,
            _ => 1 + level as u64,
        };
        for k in 0..n {
            let env_seed = mix_seed(self.cfg.seed, stream_id, self.state.cycle * 1000 + k as u64);
            self.eval_env.reset(env_seed);
            let (record, episode) = match recorded {
                Recorded::None => (false, self.state.episodes),
                Recorded::First => (k == 0, self.state.episodes),
                Recorded::Every(first) => (true, first + k as u64),
            };
            let sinks = &mut self.sinks;
            let t_env = self.state.t_env;
            let mut seen = EpisodeMilestones::default();
            let out = run_episode(
                &mut self.eval_env,
                &self.learner.agent,
                &mut self.actor,
                0.0,
                &mut rng,
                None,
                |env, r| {
                    seen.observe(env);
                    if record {
                        for s in sinks.iter_mut() {
                            s.on_battle_step(&StepFrame {
                                env,
                                result: r,
                                episode,
                                env_step: t_env,
                                difficulty: level,
                                label: "eval",
                            });
                        }
                    }
                },
            )?;
            if let Some(ends) = ends.as_deref_mut() {
                ends.push(EvalEpisode::at_end(
                    &self.eval_env,
                    level,
                    k,
                    env_seed,
                    &out,
                    seen,
                ));
            }
            wins += usize::from(out.won);
            timeouts += usize::from(out.timed_out());
            steps += u64::from(out.steps);
            ret += out.episode_return;
        }
        let nf = n.max(1) as f64;
        let mean_return = ret / nf;
        Ok(EvalSummary {
            difficulty,
            episodes: n,
            win_rate: wins as f64 / nf,
            mean_return,
            norm_return: (mean_return / self.reward_scale_rate).clamp(0.0, 1.0),
            timeout_rate: timeouts as f64 / nf,
            mean_steps: steps as f64 / nf,
        })
    }

    fn evaluate_cycle(&mut self) -> Result<()> {
        let k = self.cfg.test_nepisode;
        let cycle = self.state.cycle;
        let wants = |kind| self.sinks.iter().any(|s| s.wants_battle(cycle, kind));
        let curriculum = self.state.schedule.is_curriculum();
        let (record_test, record_current) = (
            wants(BattleKind::Test) || (!curriculum && wants(BattleKind::Current)),
            wants(BattleKind::Current),
        );
        let test = self.evaluate(self.cfg.test_difficulty, k, record_test)?;
        let level = self.state.schedule.difficulty();
        let current = if curriculum {
            Some(self.evaluate_on(EvalStream::Curriculum, level, k, record_current)?)
        } else {
            None
        };
        let mut rec = CycleRecord {
            cycle: self.state.cycle,
            env_steps: self.state.t_env,
            episodes: self.state.episodes,
            updates: self.state.updates,
            wall_time_s: self.wall(),
            epsilon: self.epsilon_now(),
            difficulty: level.level(),
            test_difficulty: self.cfg.test_difficulty.level(),
            test_win_rate: test.win_rate,
            test_return: test.mean_return,
            train_episodes: self.state.cycle_episodes,
            pinned: self.state.schedule.pinned().map(|d| d.level()),
            ..CycleRecord::default()
        };
        rec.steps_per_second = rec.env_steps as f64 / rec.wall_time_s.max(1e-9);
        if self.state.cycle_episodes > 0 {
            rec.train_win_rate =
                Some(self.state.cycle_wins as f64 / self.state.cycle_episodes as f64);
            rec.train_return = Some(self.state.cycle_return / self.state.cycle_episodes as f64);
        }
        let cgrpa_on = self.cfg.cgrpa.variant != crate::train::config::cgrpa::CgrpaVariant::Off;
        rec.set_train(&self.state.stats, cgrpa_on.then_some(self.cfg.cgrpa.lambda));
        if let Some(c) = current {
            rec.cur_win_rate = Some(c.win_rate);
            rec.cur_return = Some(c.mean_return);
            rec.cur_norm_return = Some(c.norm_return);
            let step = self
                .state
                .schedule
                .observe(self.state.cycle, c.win_rate, c.norm_return);
            if let Some(r) = &step.flexdiff {
                rec.set_flexdiff(r);
            }
            if step.difficulty != step.difficulty_before {
                let why = step
                    .flexdiff
                    .as_ref()
                    .map(|r| r.reason.clone())
                    .unwrap_or_default();
                self.event(
                    "switch",
                    format!(
                        "difficulty {} -> {} {why}",
                        step.difficulty_before, step.difficulty
                    ),
                )?;
            }
        }
        rec.next_difficulty = self.state.schedule.difficulty().level();
        if let Some(p) = &mut self.progress {
            p.set_rate(rec.steps_per_second);
        }
        if self.opts.progress {
            self.say(&format!(
                "cycle {:>3}  t_env {:>8}  ep {:>6}  d {:>2}  test@{} win {:.2} ret {:5.2}{}  eps {:.3}  loss {}  {:.0} steps/s",
                rec.cycle,
                rec.env_steps,
                rec.episodes,
                rec.difficulty,
                rec.test_difficulty,
                rec.test_win_rate,
                rec.test_return,
                rec.cur_win_rate
                    .map(|w| format!("  cur win {w:.2}"))
                    .unwrap_or_default(),
                rec.epsilon,
                rec.loss
                    .map(|l| format!("{l:.4}"))
                    .unwrap_or_else(|| "-".into()),
                rec.steps_per_second
            ));
        }
        for s in &mut self.sinks {
            s.on_cycle(&rec);
        }
        self.metrics.append(rec)?;
        durable::fault_point("after-cycle");
        self.state.last_test_t = Some(self.state.t_env);
        self.state.cycle += 1;
        self.state.stats = StatsMean::default();
        self.state.cycle_episodes = 0;
        self.state.cycle_wins = 0;
        self.state.cycle_return = 0.0;
        if self.cfg.save_every_cycles > 0
            && self.state.cycle.is_multiple_of(self.cfg.save_every_cycles)
        {
            self.checkpoint()?;
        }
        Ok(())
    }

    /// Bring the state's saved-only fields (wall time, optimizer steps, config) up to now.
    fn refresh_saved_fields(&mut self) -> Result<()> {
        self.state.wall_time_s = self.wall();
        self.state.optimizer_steps = self.learner.optimizer.steps;
        self.state.config = Some(self.cfg.to_toml()?);
        Ok(())
    }

    /// The state as a checkpoint taken now would hold it.
    fn snapshot(&mut self) -> Result<TrainerState> {
        self.refresh_saved_fields()?;
        Ok(TrainerState {
            before_end_eval: None,
            ..self.state.clone()
        })
    }

    /// Read a resumed run's replay buffer, once, on the calling thread (`run`'s). A read
    /// that fails leaves it pending, so no checkpoint is written without it.
    fn load_pending_buffer(&mut self) -> Result<()> {
        let Some(ckpt) = &self.pending_buffer else {
            return Ok(());
        };
        if let Some((buffer, log)) = checkpoint::load_checkpoint_buffer(ckpt)? {
            (self.buffer, self.buffer_log) = (buffer, log);
        }
        self.pending_buffer = None;
        Ok(())
    }

    /// The replay buffer's heap bytes, reserved room included (a resumed run's buffer
    /// is read when it starts running).
    pub fn buffer_reserved_bytes(&self) -> usize {
        self.buffer.reserved_bytes()
    }

    /// Save a checkpoint of everything needed to continue exactly.
    pub fn checkpoint(&mut self) -> Result<PathBuf> {
        // Never a checkpoint of a resumed run without the buffer it resumed with.
        self.load_pending_buffer()?;
        let saving = Instant::now();
        self.refresh_saved_fields()?;
        let json = serde_json::to_string(&self.state)?;
        let name = format!("cycle_{:06}", self.state.cycle);
        let p = checkpoint::save(
            &self.opts.run_dir,
            &name,
            &self.learner,
            &json,
            Some((&self.buffer, &mut self.buffer_log)),
        )?;
        self.last_save = Instant::now();
        for s in &mut self.sinks {
            s.flush();
        }
        self.clock.add(Phase::Checkpoints, saving.elapsed());
        Ok(p)
    }
}

#[cfg(test)]
mod tests {
    /// The Python package's curriculum runner mixes its evaluation seeds with the same
    /// function (`clmarl.pymarl.mix_seed`, whose test checks the same value).
    #[test]
    fn the_seed_mixer_is_the_one_the_python_runner_uses() {
        assert_eq!(super::mix_seed(1, 8, 2000), 0x67A9_538C_C1B7_4D7B);
    }
}
