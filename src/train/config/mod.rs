//! Training configuration: pymarl's names where they exist, TOML on disk, every field
//! overridable with `--set key=value`, the resolved config saved in the run directory.

pub mod cgrpa;
pub mod device;

use crate::arena::sim::EnvConfig;
use crate::train::config::cgrpa::CgrpaConfig;
use crate::train::curriculum::flexdiff::FlexDiffConfig;
use crate::train::curriculum::schedule::ScheduleSpec;
use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MixerKind {
    Qmix,
    Vdn,
    /// Independent Q-learning: each agent's TD loss on its own utility.
    None,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OptimizerKind {
    Rmsprop,
    Adam,
}

/// Which episode seeds the curriculum's own evaluation plays.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CurriculumSeeds {
    /// A seed stream of its own at every level: the scheduler never sees the test's
    /// episodes, even when the curriculum stands at the test level.
    Own,
    /// The test's seeds at the same level (how runs were evaluated before `own`
    /// existed: at level 7 the scheduler then decided on the test's own 32 episodes).
    Test,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    pub map: String,
    /// The method's name (qmix, vdn, iql, qmix+flexdiff, cl-marl, ...), for the record.
    pub method: String,
    pub seed: u64,
    /// Total environment steps (pymarl's t_max).
    pub t_max: u64,
    pub mixer: MixerKind,
    pub rnn_hidden_dim: i64,
    pub mixing_embed_dim: i64,
    pub hypernet_layers: u32,
    pub hypernet_embed: i64,
    pub batch_size: usize,
    pub buffer_size: usize,
    pub lr: f64,
    pub optimizer: OptimizerKind,
    pub optim_alpha: f64,
    pub optim_eps: f64,
    pub adam_beta1: f64,
    pub adam_beta2: f64,
    pub weight_decay: f64,
    pub gamma: f64,
    pub grad_norm_clip: f64,
    pub double_q: bool,
    /// pymarl2's TD(lambda); None is one-step TD.
    pub td_lambda: Option<f64>,
    pub epsilon_start: f64,
    pub epsilon_finish: f64,
    pub epsilon_anneal_time: u64,
    /// Hard target update every this many episodes.
    pub target_update_interval: u64,
    /// Gradient steps per collected episode.
    pub train_steps_per_episode: usize,
    /// Train after every this many episodes (pymarl2's `batch_size_run`: its parallel
    /// runner collects that many episodes, then the loop trains once). 1: after each.
    pub episodes_per_update: usize,
    /// Threads of a training step: 2 splits the batch in two halves computed at once
    /// (the second core); 1 keeps it on one thread.
    pub learner_threads: usize,
    /// Where the learner's tensors live (`--device`): `cpu`, or `cuda[:N]`, where the
    /// fused kernels give way to libtorch's ops. A run records where it started; a
    /// resume may name another (`--device`), and the run's events say so.
    pub device: device::DeviceSpec,
    /// Fused CPU kernels for the agent network's sequences (`train::kernels::agent`) and
    /// CGRPA's terms (`train::kernels::cgrpa`): the same values and gradients as libtorch's
    /// composed ops at a fraction of their cost. false runs libtorch's ops and autograd
    /// throughout (the reference; always so off the CPU).
    pub fused_kernels: bool,
    /// With the fused kernels, run the agent network only on each episode's own steps
    /// (and the bootstrap step after them) instead of the whole batch padded to its
    /// longest episode: the same loss and gradients, without the work on the padding.
    /// false keeps the padded layout (to measure what packing saves).
    pub packed_sequences: bool,
    /// Evaluate every this many env steps.
    pub test_interval: u64,
    pub test_nepisode: usize,
    /// The fixed level of the headline numbers (checked where the config is read).
    pub test_difficulty: crate::arena::Difficulty,
    /// The curriculum evaluation's seeds (`own`; a run directory written before the
    /// field existed reads as `test`, which is what it ran).
    pub curriculum_eval_seeds: CurriculumSeeds,
    /// `fixed:D`, `flexdiff`, `threshold`, `linear:A..B` (`flexdiff:PRESET` in a file or
    /// `--set` becomes `flexdiff` with the preset's fields).
    pub schedule: ScheduleSpec,
    pub flexdiff: FlexDiffConfig,
    pub cgrpa: CgrpaConfig,
    /// Checkpoint every this many evaluation cycles (and at the end); 0: only at the end.
    pub save_every_cycles: u64,
    /// Checkpoint also when this many seconds of wall time passed since the last one, so
    /// that a kill never costs more than a few minutes (0: by cycles only).
    pub save_every_secs: u64,
    /// Start from the model of this checkpoint (`RUN/checkpoints/cycle_N`, or a run
    /// directory's latest) instead of fresh weights: a policy trained further, e.g. at
    /// another level. Replay buffer, optimizer and exploration start afresh; a resume
    /// continues from the run's own checkpoints.
    pub init_from: Option<std::path::PathBuf>,
    pub env: EnvConfig,
    /// Set for a run another framework's learner trained under the curriculum (the
    /// Python package's runner in pymarl or epymarl): this config then holds the
    /// curriculum, the test protocol and the arena, and the learner's fields above are
    /// not what trained it; the host's own config is the file `host.config` names.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub host: Option<HostRun>,
}

/// Who trained a run that `clmarl train` did not (`TrainConfig::host`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HostRun {
    /// The framework: pymarl, epymarl, ...
    pub name: String,
    /// The host's algorithm config (`--config=qmix`).
    pub algorithm: String,
    /// The host's runner the curriculum wrapped (episode, parallel).
    pub runner: String,
    /// The host's whole config, a JSON file in the run directory.
    pub config: String,
}

/// The ladder a run's `config.toml` says it played: a run written before ladders were
/// named (no `env.ladder`) played the first one. The report reads it through this too.
pub fn ladder_of_run(file: &toml::Table) -> Result<crate::arena::Ladder> {
    match file.get("env").and_then(|e| e.get("ladder")) {
        None => Ok(crate::arena::Ladder::V1),
        Some(v) => v
            .as_str()
            .with_context(|| format!("env.ladder = {v} is not a ladder's name"))?
            .parse()
            .map_err(anyhow::Error::msg),
    }
}

/// The SC2 fight mechanics a run's `config.toml` says it played: a run written before
/// they existed (no `env.mechanics`) played none, the arena's first rules.
pub fn mechanics_of_run(file: &toml::Table) -> Result<crate::arena::mechanics::Mechanics> {
    match file.get("env").and_then(|e| e.get("mechanics")) {
        None => Ok(Default::default()),
        Some(v) => v
            .clone()
            .try_into()
            .context("env.mechanics is not a set of fight mechanics"),
    }
}

/// The game a run's config plays, in words for a report: SMAC's observation or SMACv2's
/// (with its options where they are not its scenario configs'), and the start positions
/// (a run directory without the fields played SMAC's fixed spawns).
pub fn game_of_run(file: &toml::Table) -> Result<String> {
    use crate::arena::features_v2::{Smacv2Obs, Smacv2Setting};
    let env = file
        .get("env")
        .cloned()
        .unwrap_or(toml::Value::Table(Default::default()));
    let starts = env
        .get("start_positions")
        .and_then(|v| v.as_str())
        .unwrap_or("fixed")
        .to_string();
    let setting: Smacv2Setting = match env.get("smacv2") {
        None => Smacv2Setting::Off,
        Some(v) => v
            .clone()
            .try_into()
            .context("env.smacv2 is not a SMACv2 setting")?,
    };
    let starts = if starts == "fixed" {
        "fixed spawns".to_string()
    } else {
        format!("{starts} starts")
    };
    // The SC2 fight mechanics it played, by name (none for a run without the field).
    let mechanics = mechanics_of_run(file)?;
    let played = mechanics.switched_on();
    let starts = if played.is_empty() {
        starts
    } else {
        format!("{starts}, SC2 mechanics {}", played.join(" + "))
    };
    Ok(match setting {
        Smacv2Setting::Off => format!("SMAC, {starts}"),
        Smacv2Setting::On(o) => {
            // The options that are not SMACv2's scenario configs', by name.
            let (ours, base) = (
                serde_json::to_value(o)?,
                serde_json::to_value(Smacv2Obs::default())?,
            );
            let differs: Vec<String> = ours
                .as_object()
                .into_iter()
                .flatten()
                .filter(|(k, v)| base.get(k.as_str()) != Some(v))
                .map(|(k, v)| format!("{k} {v}"))
                .collect();
            if differs.is_empty() {
                format!("SMACv2, {starts}")
            } else {
                format!("SMACv2 ({}), {starts}", differs.join(", "))
            }
        }
    })
}

/// Fields that may be absent (None) from a config file, yet `--set` accepts.
const OPTIONAL_KEYS: [&str; 3] = ["td_lambda", "episode_limit", "init_from"];

/// Every method `apply_method` knows, as `--method` takes them.
pub const METHODS: [&str; 8] = [
    "qmix",
    "vdn",
    "iql",
    "qmix+flexdiff",
    "qmix+cgrpa",
    "cl-marl",
    "cl-marl-paper",
    "cl-marl-ref",
];

/// The policy-gradient coefficient of `cl-marl-paper`: Algorithm 2 adds the term with
/// no coefficient of its own, read as 1 (a project choice, labelled so).
pub const PAPER_PG_COEF: f64 = 1.0;

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig::pymarl()
    }
}

/// What the learner needs of a run's config: the networks' sizes, the loss, the optimiser
/// and how to compute them, nothing about the run around it (`Learner::new` takes this,
/// `TrainConfig::learner` makes it; the fields keep pymarl's names).
#[derive(Debug, Clone, PartialEq)]
pub struct LearnerConfig {
    /// Seeds the networks' initial weights.
    pub seed: u64,
    pub mixer: MixerKind,
    pub rnn_hidden_dim: i64,
    pub mixing_embed_dim: i64,
    pub hypernet_layers: u32,
    pub hypernet_embed: i64,
    pub lr: f64,
    pub optimizer: OptimizerKind,
    pub optim_alpha: f64,
    pub optim_eps: f64,
    pub adam_beta1: f64,
    pub adam_beta2: f64,
    pub weight_decay: f64,
    pub gamma: f64,
    pub grad_norm_clip: f64,
    pub double_q: bool,
    pub td_lambda: Option<f64>,
    pub cgrpa: CgrpaConfig,
    pub learner_threads: usize,
    pub fused_kernels: bool,
    pub packed_sequences: bool,
}

impl TrainConfig {
    /// The learner's part of the config.
    pub fn learner(&self) -> LearnerConfig {
        LearnerConfig {
            seed: self.seed,
            mixer: self.mixer,
            rnn_hidden_dim: self.rnn_hidden_dim,
            mixing_embed_dim: self.mixing_embed_dim,
            hypernet_layers: self.hypernet_layers,
            hypernet_embed: self.hypernet_embed,
            lr: self.lr,
            optimizer: self.optimizer,
            optim_alpha: self.optim_alpha,
            optim_eps: self.optim_eps,
            adam_beta1: self.adam_beta1,
            adam_beta2: self.adam_beta2,
            weight_decay: self.weight_decay,
            gamma: self.gamma,
            grad_norm_clip: self.grad_norm_clip,
            double_q: self.double_q,
            td_lambda: self.td_lambda,
            cgrpa: self.cgrpa.clone(),
            learner_threads: self.learner_threads,
            fused_kernels: self.fused_kernels,
            packed_sequences: self.packed_sequences,
        }
    }

    /// pymarl's QMIX defaults (the paper trains with "identical hyperparameters").
    pub fn pymarl() -> TrainConfig {
        TrainConfig {
            map: "3m".into(),
            method: "qmix".into(),
            seed: 0,
            t_max: 2_050_000,
            mixer: MixerKind::Qmix,
            rnn_hidden_dim: 64,
            mixing_embed_dim: 32,
            hypernet_layers: 2,
            hypernet_embed: 64,
            batch_size: 32,
            buffer_size: 5000,
            lr: 5e-4,
            optimizer: OptimizerKind::Rmsprop,
            optim_alpha: 0.99,
            optim_eps: 1e-5,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            weight_decay: 0.0,
            gamma: 0.99,
            grad_norm_clip: 10.0,
            double_q: true,
            td_lambda: None,
            epsilon_start: 1.0,
            epsilon_finish: 0.05,
            epsilon_anneal_time: 50_000,
            target_update_interval: 200,
            train_steps_per_episode: 1,
            episodes_per_update: 1,
            learner_threads: 2,
            device: device::DeviceSpec::Cpu,
            fused_kernels: true,
            packed_sequences: true,
            test_interval: 10_000,
            test_nepisode: 32,
            test_difficulty: crate::arena::Difficulty::TEST,
            curriculum_eval_seeds: CurriculumSeeds::Own,
            schedule: ScheduleSpec::Fixed(crate::arena::Difficulty::TEST),
            flexdiff: FlexDiffConfig::calibrated(),
            cgrpa: CgrpaConfig::default(),
            save_every_cycles: 10,
            save_every_secs: 300,
            init_from: None,
            host: None,
            env: EnvConfig::default(),
        }
    }

    /// pymarl2's fine-tuned QMIX: Adam at 1e-3, TD(lambda = 0.6), longer exploration.
    pub fn pymarl2() -> TrainConfig {
        TrainConfig {
            lr: 1e-3,
            optimizer: OptimizerKind::Adam,
            td_lambda: Some(0.6),
            epsilon_anneal_time: 100_000,
            ..TrainConfig::pymarl()
        }
    }

    /// SMACv2's QMIX as its RUNNING_EXPERIMENTS.md runs it: pymarl2's `qmix.yaml`
    /// (`batch_size_run: 8`, `batch_size: 128`, `buffer_size: 5000`, one update per
    /// 8 episodes) with td_lambda 0.4. `pymarl2` keeps one env and batches of 32.
    pub fn smacv2() -> TrainConfig {
        TrainConfig {
            batch_size: 128,
            episodes_per_update: 8,
            td_lambda: Some(0.4),
            ..TrainConfig::pymarl2()
        }
    }

    pub fn preset(name: &str) -> Result<TrainConfig> {
        match name {
            "pymarl" => Ok(TrainConfig::pymarl()),
            "pymarl2" => Ok(TrainConfig::pymarl2()),
            "smacv2" => Ok(TrainConfig::smacv2()),
            other => bail!("unknown preset '{other}': use pymarl, pymarl2 or smacv2"),
        }
    }

    /// Apply a method name: mixer, schedule and CGRPA variant.
    pub fn apply_method(&mut self, method: &str) -> Result<()> {
        use crate::train::config::cgrpa::CgrpaVariant;
        const AT_7: ScheduleSpec = ScheduleSpec::Fixed(crate::arena::Difficulty::TEST);
        let (mixer, schedule, cgrpa) = match method {
            "qmix" => (MixerKind::Qmix, AT_7, CgrpaVariant::Off),
            "vdn" => (MixerKind::Vdn, AT_7, CgrpaVariant::Off),
            "iql" => (MixerKind::None, AT_7, CgrpaVariant::Off),
            "qmix+flexdiff" => (MixerKind::Qmix, ScheduleSpec::FlexDiff, CgrpaVariant::Off),
            "qmix+cgrpa" => {
                cgrpa::CL_MARL_KL.apply(&mut self.cgrpa);
                (MixerKind::Qmix, AT_7, CgrpaVariant::Paper)
            }
            "cl-marl" => {
                cgrpa::CL_MARL_KL.apply(&mut self.cgrpa);
                (MixerKind::Qmix, ScheduleSpec::FlexDiff, CgrpaVariant::Paper)
            }
            "cl-marl-paper" => {
                // The paper as it is written: its FlexDiff rule with the zeta gate, and
                // CGRPA as Algorithm 2 has it (the policy-gradient term, the target
                // network's argmax).
                self.flexdiff = FlexDiffConfig {
                    zeta_gate: true,
                    ..FlexDiffConfig::paper()
                };
                self.cgrpa.pg_coef = PAPER_PG_COEF;
                self.cgrpa.target_argmax = crate::train::config::cgrpa::TargetArgmax::Target;
                (MixerKind::Qmix, ScheduleSpec::FlexDiff, CgrpaVariant::Paper)
            }
            "cl-marl-ref" => {
                self.flexdiff = FlexDiffConfig::reference_code();
                (
                    MixerKind::Qmix,
                    ScheduleSpec::FlexDiff,
                    CgrpaVariant::ReferenceCode,
                )
            }
            other => bail!("unknown method '{other}': use {}", METHODS.join(", ")),
        };
        self.method = method.to_string();
        self.mixer = mixer;
        self.schedule = schedule;
        self.cgrpa.variant = cgrpa;
        Ok(())
    }

    /// SMACv2's settings where the config does not name them (`named(key)`: whether the
    /// user assigned `key` itself; `env.smacv2.*` refines the defaults instead): its generated scenarios play SMACv2's
    /// observation and starts, as its scenario configs (`sc2_gen_*.yaml`) do, and a map
    /// switched to SMACv2 (`env.smacv2 = true`) gets SMACv2's starts with it
    /// (surrounded_and_reflect, p 0.5). Called before `--set` (so that `env.smacv2.*`
    /// refines the defaults) and after it (so that the switch brings the starts).
    pub fn smacv2_defaults(&mut self, named: &dyn Fn(&str) -> bool) -> Result<()> {
        use crate::arena::features_v2::{Smacv2Obs, Smacv2Setting};
        let generated = crate::arena::map_by_name(&self.map)?.generated;
        if generated && !named("env.smacv2") && self.env.smacv2 == Smacv2Setting::Off {
            self.env.smacv2 = Smacv2Setting::On(Smacv2Obs::default());
        }
        if self.env.smacv2 != Smacv2Setting::Off && !named("env.start_positions") {
            self.env.start_positions = crate::arena::sim::StartPositions::SurroundedAndReflect;
        }
        Ok(())
    }

    /// Load a TOML file over `self` (fields not in the file keep their values).
    /// A `method` in the file is applied as `--method` is (mixer, schedule and CGRPA
    /// variant), before the file's other fields, so that a file can name a method and
    /// still change any of its fields.
    pub fn merge_toml(&mut self, text: &str) -> Result<()> {
        let mut over: toml::Table = toml::from_str(text).context("malformed config file")?;
        // A host's run names its host's method ("pymarl-qmix+flexdiff"), not one of ours.
        let hosted = over.contains_key("host");
        if !hosted && let Some(m) = over.remove("method") {
            let m = m
                .as_str()
                .context("method must be a string such as \"qmix\"")?
                .to_string();
            self.apply_method(&m)?;
        }
        if let Some(rule) = over
            .get("schedule")
            .and_then(|v| v.as_str())
            .and_then(preset_of_schedule)
        {
            // The preset's fields first, so that the file's [flexdiff] fields refine it.
            self.flexdiff = rule?;
            over.insert("schedule".into(), toml::Value::String("flexdiff".into()));
        }
        let mut base = toml::Table::try_from(&*self)?;
        merge(&mut base, over);
        *self = base.try_into().context("config file")?;
        Ok(())
    }

    /// The resolved config of the run in `dir`: its `config.toml` read with
    /// `merge_run_toml`, what resume, eval and the FlexDiff replay start from.
    pub fn of_run(dir: &std::path::Path) -> Result<TrainConfig> {
        let path = dir.join("config.toml");
        let text = std::fs::read_to_string(&path).with_context(|| {
            format!(
                "{} is not a clmarl run directory (cannot read {})",
                dir.display(),
                path.display()
            )
        })?;
        TrainConfig::from_run_toml(&text)
            .with_context(|| format!("{} is not a valid run config", path.display()))
    }

    /// A run's resolved config from the text of its `config.toml` (`of_run` without the
    /// read, for a caller that holds the text already).
    pub fn from_run_toml(text: &str) -> Result<TrainConfig> {
        let mut cfg = TrainConfig::pymarl();
        cfg.merge_run_toml(text)?;
        Ok(cfg)
    }

    /// A run directory's `config.toml` (resume, eval). A resolved config lists every
    /// field, so a FlexDiff field it lacks was added after the run was written: it takes
    /// `FlexDiffConfig`'s serde default (the paper's, where later rules are off), not
    /// the calibrated preset's, so that the run goes on with its own rule (a run of the
    /// first calibrated rule has no `demote_gate` or `retry_backoff`, one of the rule
    /// before the quick revert no `revert_after`).
    pub fn merge_run_toml(&mut self, text: &str) -> Result<()> {
        self.merge_toml(text)?;
        let file: toml::Table = toml::from_str(text)?;
        // A run written while `flexdiff:PRESET` ignored the [flexdiff] section ran the
        // preset as it is, whatever the section says.
        let ran_preset = file
            .get("schedule")
            .and_then(|v| v.as_str())
            .and_then(preset_of_schedule)
            .transpose()?;
        if !file.contains_key("curriculum_eval_seeds") {
            self.curriculum_eval_seeds = CurriculumSeeds::Test;
        }
        self.env.ladder = ladder_of_run(&file)?;
        self.env.mechanics = mechanics_of_run(&file)?;
        if let Some(fd) = file.get("flexdiff") {
            self.flexdiff = fd
                .clone()
                .try_into()
                .context("the run's [flexdiff] section")?;
        }
        // Likewise a CGRPA field the run lacks was added after it: the run read it as
        // `CgrpaConfig`'s default (the living agents' mean, the softmax of Q, one joint
        // loss), whatever the method means now.
        if let Some(c) = file.get("cgrpa") {
            self.cgrpa = c.clone().try_into().context("the run's [cgrpa] section")?;
        }
        if let Some(rule) = ran_preset {
            self.flexdiff = rule;
        }
        Ok(())
    }

    /// `--set key=value`, with dotted keys into sections (`flexdiff.window=15`). The value
    /// is read as TOML (numbers, booleans, strings); a bare word is a string.
    pub fn set(&mut self, assignment: &str) -> Result<()> {
        let (key, value) = assignment
            .split_once('=')
            .with_context(|| format!("--set expects key=value, got '{assignment}'"))?;
        let (key, value) = (key.trim(), value.trim());
        if key == "method" {
            // The method is a bundle of fields, never a bare label.
            return self.apply_method(value.trim_matches('"'));
        }
        if key == "schedule"
            && let Some(rule) = preset_of_schedule(value.trim_matches('"'))
        {
            // `flexdiff:PRESET` is the preset's fields under `flexdiff`: the saved config
            // then says field by field what runs, and `flexdiff.*` overrides apply.
            self.flexdiff = rule?;
            self.schedule = ScheduleSpec::FlexDiff;
            return Ok(());
        }
        // TOML spells the special floats `nan` and `inf`; `NaN` or `Inf` mean the same
        // and go to the range check, as a number too large for an integer does.
        let special = ["nan", "inf", "+inf", "-inf"]
            .into_iter()
            .find(|s| s.eq_ignore_ascii_case(value));
        let digits = value.strip_prefix('-').unwrap_or(value);
        if special.is_none()
            && !digits.is_empty()
            && digits.bytes().all(|b| b.is_ascii_digit())
            && value.parse::<i64>().is_err()
        {
            bail!(
                "{key} = {value} is out of range: it is larger than any integer a config holds (2^63-1)"
            );
        }
        let parsed: toml::Value =
            toml::from_str::<toml::Table>(&format!("v = {}", special.unwrap_or(value)))
                .ok()
                .and_then(|mut t| t.remove("v"))
                .unwrap_or_else(|| toml::Value::String(value.to_string()));
        let mut base = toml::Table::try_from(&*self)?;
        let mut table = &mut base;
        let parts: Vec<&str> = key.split('.').collect();
        if let (["env", "smacv2", name], Some(why)) = (
            parts.as_slice(),
            parts
                .last()
                .and_then(|n| crate::arena::features_v2::refused_option(n)),
        ) {
            bail!("--set {key}: {name} is not offered: {why}");
        }
        for (i, part) in parts.iter().enumerate() {
            if i + 1 == parts.len() {
                if !table.contains_key(*part) && !OPTIONAL_KEYS.contains(part) {
                    bail!("unknown config key '{key}'");
                }
                table.insert(part.to_string(), parsed.clone());
            } else {
                table = table
                    .get_mut(*part)
                    .and_then(|v| v.as_table_mut())
                    .with_context(|| {
                        if *part == "smacv2" {
                            format!("--set {key}: SMACv2 is off for this map; switch it on first with --set env.smacv2=true")
                        } else {
                            format!("unknown config section '{part}' in '{key}'")
                        }
                    })?;
            }
        }
        *self = base
            .try_into()
            .with_context(|| format!("--set {assignment}: wrong type for '{key}'"))?;
        Ok(())
    }

    pub fn to_toml(&self) -> Result<String> {
        Ok(toml::to_string_pretty(self)?)
    }

    /// Checks that need no arena or tensors; run before anything starts. Every numeric
    /// field is checked against its range, and the message gives the range, so that no
    /// input reaches a panic or a NaN hundreds of steps later (docs/training.md lists
    /// the ranges and the values with a special meaning, such as 0 = never).
    pub fn validate(&self) -> Result<()> {
        crate::arena::map_by_name(&self.map)?;
        self.flexdiff.validate().map_err(anyhow::Error::msg)?;
        let mut r = Ranges::default();
        r.int("t_max", self.t_max, 1, MAX_STEPS as i128);
        r.int("rnn_hidden_dim", self.rnn_hidden_dim, 1, MAX_WIDTH);
        r.int("mixing_embed_dim", self.mixing_embed_dim, 1, MAX_WIDTH);
        r.int("hypernet_layers", self.hypernet_layers, 1, 2);
        r.int("hypernet_embed", self.hypernet_embed, 1, MAX_WIDTH);
        r.int("batch_size", self.batch_size, 1, 4096);
        r.int(
            "buffer_size",
            self.buffer_size,
            self.batch_size.max(1) as i128,
            1_000_000,
        );
        // Up to absurd values on purpose: a diverging lr is how the NaN guard is tested.
        r.real("lr", self.lr, Open(0.0), Closed(1e30));
        r.real("optim_alpha", self.optim_alpha, Closed(0.0), Open(1.0));
        r.real("optim_eps", self.optim_eps, Open(0.0), Closed(1.0));
        r.real("adam_beta1", self.adam_beta1, Closed(0.0), Open(1.0));
        r.real("adam_beta2", self.adam_beta2, Closed(0.0), Open(1.0));
        r.real("weight_decay", self.weight_decay, Closed(0.0), Closed(1.0));
        r.real("gamma", self.gamma, Closed(0.0), Closed(1.0));
        r.real(
            "grad_norm_clip",
            self.grad_norm_clip,
            Open(0.0),
            Closed(1e9),
        );
        if let Some(l) = self.td_lambda {
            r.real("td_lambda", l, Closed(0.0), Closed(1.0));
        }
        r.real(
            "epsilon_start",
            self.epsilon_start,
            Closed(0.0),
            Closed(1.0),
        );
        r.real(
            "epsilon_finish",
            self.epsilon_finish,
            Closed(0.0),
            Closed(1.0),
        );
        r.int(
            "epsilon_anneal_time",
            self.epsilon_anneal_time,
            0,
            MAX_STEPS as i128,
        );
        r.int(
            "target_update_interval",
            self.target_update_interval,
            1,
            MAX_STEPS as i128,
        );
        r.int(
            "train_steps_per_episode",
            self.train_steps_per_episode,
            1,
            64,
        );
        r.int("episodes_per_update", self.episodes_per_update, 1, 64);
        r.int("learner_threads", self.learner_threads, 1, 2);
        r.int("test_interval", self.test_interval, 1, MAX_STEPS as i128);
        r.int("test_nepisode", self.test_nepisode, 1, 100_000);
        r.int(
            "save_every_cycles",
            self.save_every_cycles,
            0,
            MAX_STEPS as i128,
        );
        r.int("save_every_secs", self.save_every_secs, 0, 7 * 24 * 3600);
        let f = &self.flexdiff;
        r.int("flexdiff.window", f.window, 3, 1000);
        r.real("flexdiff.gamma_m", f.gamma_m, Closed(0.0), Open(1.0));
        for (name, v) in [
            ("flexdiff.zeta", f.zeta),
            ("flexdiff.l_toler", f.l_toler),
            ("flexdiff.r_toler", f.r_toler),
            ("flexdiff.stab_w", f.stab_w),
            ("flexdiff.stab_r_frac", f.stab_r_frac),
        ] {
            r.real(name, v, Closed(0.0), Closed(1e6));
        }
        for (name, v) in [
            ("flexdiff.tau_h_anchor", f.tau_h_anchor),
            ("flexdiff.tau_l_anchor", f.tau_l_anchor),
            ("flexdiff.phi_max", f.phi_max),
            ("flexdiff.phi_min", f.phi_min),
        ] {
            r.real(name, v, Closed(0.0), Closed(1.0));
        }
        for (name, v) in [
            ("flexdiff.tau_h_scale", f.tau_h_scale),
            ("flexdiff.tau_l_scale", f.tau_l_scale),
        ] {
            r.real(name, v, Closed(-1.0), Closed(1.0));
        }
        r.int("flexdiff.retry_backoff", f.retry_backoff, 1, 8);
        r.int("flexdiff.revert_after", f.revert_after, 0, 1000);
        let c = &self.cgrpa;
        // Negative lambda is the paper's own ablation point (-1).
        r.real("cgrpa.lambda", c.lambda, Closed(-1e3), Closed(1e3));
        r.real("cgrpa.temperature", c.temperature, Open(0.0), Closed(1e6));
        r.real("cgrpa.alpha", c.alpha, Closed(0.0), Closed(1e3));
        r.real("cgrpa.beta", c.beta, Closed(0.0), Closed(1e3));
        r.real("cgrpa.pg_coef", c.pg_coef, Closed(0.0), Closed(1e3));
        r.real("cgrpa.kl_epsilon", c.kl_epsilon, Open(0.0), Open(1.0));
        let e = &self.env;
        for (name, v) in [
            ("env.reward_death_value", e.reward_death_value),
            ("env.reward_win", e.reward_win),
            ("env.reward_defeat", e.reward_defeat),
            ("env.reward_negative_scale", e.reward_negative_scale),
        ] {
            r.real(name, v as f64, Closed(-1e6), Closed(1e6));
        }
        r.real(
            "env.reward_scale_rate",
            e.reward_scale_rate as f64,
            Open(0.0),
            Closed(1e6),
        );
        if let Some(l) = e.episode_limit {
            r.int("env.episode_limit", l, 1, 100_000);
        }
        r.finish()?;
        if let Some(v2) = self.env.smacv2.options() {
            v2.check().map_err(|e| anyhow::anyhow!("env.smacv2.{e}"))?;
        }
        if self.flexdiff.phi_min > self.flexdiff.phi_max {
            bail!(
                "flexdiff.phi_min ({}) must not exceed flexdiff.phi_max ({})",
                self.flexdiff.phi_min,
                self.flexdiff.phi_max
            );
        }
        self.cgrpa.validate().map_err(anyhow::Error::msg)?;
        Ok(())
    }
}

/// A config (TOML) as one `dotted.key -> value` map, sections flattened, values as TOML
/// writes them: what two configs are compared by.
pub fn flat_settings(text: &str) -> Result<std::collections::BTreeMap<String, String>> {
    fn flatten(
        prefix: &str,
        t: &toml::Table,
        out: &mut std::collections::BTreeMap<String, String>,
    ) {
        for (k, v) in t {
            let key = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            match v {
                toml::Value::Table(inner) => flatten(&key, inner, out),
                other => {
                    out.insert(key, other.to_string());
                }
            }
        }
    }
    let mut out = Default::default();
    flatten("", &toml::from_str(text)?, &mut out);
    Ok(out)
}

/// Every key whose value differs between two configs (TOML), as `key: old -> new`.
pub fn changes(before: &str, now: &str) -> Result<Vec<String>> {
    changes_except(before, now, |_| false)
}

/// `changes`, leaving out the keys `skip` names.
pub fn changes_except(before: &str, now: &str, skip: impl Fn(&str) -> bool) -> Result<Vec<String>> {
    let (a, b) = (flat_settings(before)?, flat_settings(now)?);
    let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
    let none = "(unset)".to_string();
    Ok(keys
        .into_iter()
        .filter(|k| !skip(k))
        .filter(|k| a.get(*k) != b.get(*k))
        .map(|k| {
            format!(
                "{k}: {} -> {}",
                a.get(k).unwrap_or(&none),
                b.get(k).unwrap_or(&none)
            )
        })
        .collect())
}

/// The most env steps (and step counts) a config may name: far beyond any real run,
/// small enough that no counter derived from it overflows.
pub const MAX_STEPS: u64 = 1_000_000_000_000;
/// The widest layer a config may ask for.
const MAX_WIDTH: i128 = 65_536;

/// One end of a range of reals.
#[derive(Clone, Copy)]
enum Bound {
    Open(f64),
    Closed(f64),
}
use Bound::{Closed, Open};

/// A bound as a person writes it: 10, 0.5, 1e30.
fn short(x: f64) -> String {
    if x != 0.0 && x.abs() >= 1e5 {
        format!("{x:e}")
    } else {
        format!("{x}")
    }
}

/// Collects every out-of-range field, so one run of `validate` names all of them.
#[derive(Default)]
struct Ranges {
    errors: Vec<String>,
}

impl Ranges {
    fn int<T: TryInto<i128> + Copy + std::fmt::Display>(
        &mut self,
        name: &str,
        v: T,
        lo: i128,
        hi: i128,
    ) {
        let value = v.try_into().unwrap_or(i128::MAX);
        if !(lo..=hi).contains(&value) {
            self.errors.push(format!(
                "{name} = {v} is out of range: it must be in {lo}..={hi}"
            ));
        }
    }

    fn real(&mut self, name: &str, v: f64, lo: Bound, hi: Bound) {
        let above = match lo {
            Open(l) => v > l,
            Closed(l) => v >= l,
        };
        let below = match hi {
            Open(h) => v < h,
            Closed(h) => v <= h,
        };
        if !(v.is_finite() && above && below) {
            let (lb, l) = match lo {
                Open(l) => ('(', l),
                Closed(l) => ('[', l),
            };
            let (hb, h) = match hi {
                Open(h) => (')', h),
                Closed(h) => (']', h),
            };
            let (l, h) = (short(l), short(h));
            self.errors.push(format!(
                "{name} = {v} is out of range: it must be a finite number in {lb}{l}, {h}{hb}"
            ));
        }
    }

    fn finish(self) -> Result<()> {
        if self.errors.is_empty() {
            return Ok(());
        }
        bail!("invalid config: {}", self.errors.join("; "))
    }
}

/// The FlexDiff rule a `flexdiff:PRESET` schedule names (None for any other schedule).
pub fn preset_of_schedule(schedule: &str) -> Option<Result<FlexDiffConfig>> {
    let name = schedule.strip_prefix("flexdiff:")?;
    Some(FlexDiffConfig::preset(name).map_err(anyhow::Error::msg))
}

fn merge(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::curriculum::flexdiff::DemoteGate;

    #[test]
    fn set_overrides_fields_and_sections() {
        let mut c = TrainConfig::pymarl();
        c.set("lr=0.001").unwrap();
        c.set("flexdiff.window=15").unwrap();
        c.set("map=8m").unwrap();
        c.set("double_q=false").unwrap();
        c.set("td_lambda=0.6").unwrap();
        assert_eq!(
            (c.lr, c.flexdiff.window, c.map.as_str(), c.double_q),
            (0.001, 15, "8m", false)
        );
        assert_eq!(c.td_lambda, Some(0.6));
        assert!(
            c.set("nope=1")
                .unwrap_err()
                .to_string()
                .contains("unknown config key")
        );
        assert!(c.set("lr=fast").is_err());
        assert!(c.set("lr").is_err());
    }

    #[test]
    fn toml_round_trip_and_partial_files() {
        let c = TrainConfig::pymarl2();
        let text = c.to_toml().unwrap();
        let mut d = TrainConfig::pymarl();
        d.merge_toml(&text).unwrap();
        assert_eq!(c, d);
        let mut e = TrainConfig::pymarl();
        e.merge_toml("batch_size = 16\n[flexdiff]\nwindow = 12\n")
            .unwrap();
        assert_eq!((e.batch_size, e.flexdiff.window, e.lr), (16, 12, 5e-4));
        assert!(e.merge_toml("batch_size = [").is_err());
        assert!(e.merge_toml("unknown_field = 1").is_err());
    }

    /// A run a pymarl-family host trained under the Python package's runner: its config
    /// reads as what it is (the host's method, the curriculum it ran, who trained it),
    /// so the dashboard, the report and the FlexDiff replay open it.
    #[test]
    fn a_host_runs_config_reads_with_its_host_and_its_rule() {
        let dir = tempfile::tempdir().unwrap();
        let text = "map = \"3m\"\nmethod = \"pymarl-qmix+flexdiff\"\nseed = 4\nt_max = 3000\n\
                    test_difficulty = 7\nschedule = \"flexdiff\"\n[flexdiff]\nwindow = 3\n\
                    [env]\nladder = \"v6\"\n[host]\nname = \"pymarl\"\nalgorithm = \"qmix\"\n\
                    runner = \"EpisodeRunner\"\nconfig = \"host_config.json\"\n";
        std::fs::write(dir.path().join("config.toml"), text).unwrap();
        let cfg = TrainConfig::of_run(dir.path()).unwrap();
        assert_eq!(cfg.method, "pymarl-qmix+flexdiff");
        assert_eq!((cfg.seed, cfg.t_max, cfg.flexdiff.window), (4, 3000, 3));
        assert_eq!(
            cfg.host.as_ref().map(|h| h.algorithm.as_str()),
            Some("qmix")
        );
        // Without [host] the same method is not one of ours.
        let ours = text.split("[host]").next().unwrap();
        std::fs::write(dir.path().join("config.toml"), ours).unwrap();
        assert!(TrainConfig::of_run(dir.path()).is_err());
        // A config of ours says nothing of a host.
        assert!(!TrainConfig::pymarl().to_toml().unwrap().contains("[host]"));
    }

    /// `text` as a run written before `fields` existed would hold it: without their lines.
    fn written_before(text: &str, fields: &[&str]) -> String {
        let old: String = text
            .lines()
            .filter(|l| !fields.iter().any(|f| l.starts_with(f)))
            .map(|l| format!("{l}\n"))
            .collect();
        assert_ne!(old, text, "{fields:?} were in the config");
        old
    }

    #[test]
    fn a_run_written_before_a_field_existed_resumes_with_its_own_rule() {
        let text = TrainConfig::pymarl().to_toml().unwrap();
        let mut now = TrainConfig::pymarl();
        now.merge_run_toml(&text).unwrap();
        assert_eq!(now, TrainConfig::pymarl());
        let fd = |t: &str| {
            let mut then = TrainConfig::pymarl();
            then.merge_run_toml(t).unwrap();
            let f = then.flexdiff;
            (f.demote_gate, f.retry_backoff, f.revert_after)
        };
        assert_eq!(fd(&text), (DemoteGate::FallingOrStuck, 2, 3));
        // A run of the first calibrated rule: none of the three lines.
        let s8 = written_before(&text, &["demote_gate", "retry_backoff", "revert_after"]);
        assert_eq!(fd(&s8), (DemoteGate::Falling, 1, 0));
        // A run of the rule before the quick revert: stuck demotion and back-off.
        let s9 = written_before(&text, &["revert_after"]);
        assert_eq!(fd(&s9), (DemoteGate::FallingOrStuck, 2, 0));
        // A run from before the curriculum evaluation had seeds of its own.
        let shared = written_before(&text, &["curriculum_eval_seeds"]);
        let mut then = TrainConfig::pymarl();
        then.merge_run_toml(&shared).unwrap();
        assert_eq!(then.curriculum_eval_seeds, CurriculumSeeds::Test);
        assert_eq!(now.curriculum_eval_seeds, CurriculumSeeds::Own);
        // New runs play ladder v13 on the mechanics it was graded on (SC2's) and say so;
        // a run from before ladders were named played v1 and reads as v1, one from
        // before the mechanics existed played none of them and reads so.
        use crate::arena::mechanics::Mechanics;
        assert_eq!(now.env.ladder, crate::arena::Ladder::V13);
        assert_eq!(now.env.mechanics, Mechanics::SC2);
        assert!(text.contains("ladder = \"v13\""), "{text}");
        assert!(
            text.contains("[env.mechanics]\nshields_in_game_seconds = true"),
            "{text}"
        );
        let unnamed = written_before(&text, &["ladder"]);
        let mut then = TrainConfig::pymarl();
        then.merge_run_toml(&unnamed).unwrap();
        assert_eq!(then.env.ladder, crate::arena::Ladder::V1);
        assert_eq!(then.env.mechanics, Mechanics::SC2);
        let unswitched = written_before(
            &text,
            &[
                "[env.mechanics]",
                "shields_in_game_seconds",
                "threats_first",
                "scan_range_lotv",
            ],
        );
        let mut then = TrainConfig::pymarl();
        then.merge_run_toml(&unswitched).unwrap();
        assert_eq!(then.env.mechanics, Mechanics::default());
        assert_eq!(then.env.ladder, crate::arena::Ladder::V13);
    }

    #[test]
    fn a_flexdiff_preset_is_its_fields_and_overrides_apply() {
        let mut c = TrainConfig::pymarl();
        c.apply_method("qmix+flexdiff").unwrap();
        c.set("schedule=flexdiff:paper").unwrap();
        c.set("flexdiff.window=15").unwrap();
        assert_eq!(c.schedule, ScheduleSpec::FlexDiff);
        let paper = FlexDiffConfig {
            window: 15,
            ..FlexDiffConfig::paper()
        };
        assert_eq!(c.flexdiff, paper);
        // The saved config states that rule, and reads back as it.
        let text = c.to_toml().unwrap();
        assert!(text.contains("schedule = \"flexdiff\"") && text.contains("window = 15"));
        let mut back = TrainConfig::pymarl();
        back.merge_run_toml(&text).unwrap();
        assert_eq!(back.flexdiff, paper);
        // In a file: the preset first, then the file's own [flexdiff] fields.
        let mut f = TrainConfig::pymarl();
        f.merge_toml("schedule = \"flexdiff:reference-code\"\n[flexdiff]\nzeta = 0.05\n")
            .unwrap();
        assert_eq!(
            f.flexdiff,
            FlexDiffConfig {
                zeta: 0.05,
                ..FlexDiffConfig::reference_code()
            }
        );
        assert!(c.set("schedule=flexdiff:nope").is_err());
        // A run directory written when the preset ignored [flexdiff]: it ran the preset.
        let text = toml::to_string(&TrainConfig::pymarl())
            .unwrap()
            .replace("schedule = \"fixed:7\"", "schedule = \"flexdiff:paper\"");
        assert!(text.contains("flexdiff:paper"));
        let mut then = TrainConfig::pymarl();
        then.merge_run_toml(&text).unwrap();
        assert_eq!(
            (then.schedule, &then.flexdiff),
            (ScheduleSpec::FlexDiff, &FlexDiffConfig::paper())
        );
    }

    #[test]
    fn validation_catches_bad_input() {
        let mut c = TrainConfig::pymarl();
        c.validate().unwrap();
        c.map = "9z".into();
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("unknown map")
        );
        let mut c = TrainConfig::pymarl();
        let err = format!("{:#}", c.set("test_difficulty=11").unwrap_err());
        assert!(err.contains("out of range"), "{err}");
        assert!(c.merge_toml("test_difficulty = 0").is_err());
        let mut c = TrainConfig::pymarl();
        assert!(c.set("schedule=fixed:0").is_err());
        assert!(c.merge_toml("schedule = \"linear:1\"").is_err());
        c.flexdiff.window = 0;
        c.schedule = ScheduleSpec::FlexDiff;
        assert!(c.validate().is_err());
        let mut c = TrainConfig::pymarl();
        let err = c.apply_method("dqn").unwrap_err().to_string();
        assert!(err.contains("cl-marl-paper"), "{err}");
        c.apply_method("cl-marl-paper").unwrap();
        assert_eq!(
            c.flexdiff,
            FlexDiffConfig {
                zeta_gate: true,
                ..FlexDiffConfig::paper()
            }
        );
        assert_eq!(
            (c.cgrpa.variant, c.cgrpa.pg_coef, c.cgrpa.target_argmax),
            (
                crate::train::config::cgrpa::CgrpaVariant::Paper,
                PAPER_PG_COEF,
                crate::train::config::cgrpa::TargetArgmax::Target
            )
        );
        let mut c = TrainConfig::pymarl();
        c.apply_method("qmix+flexdiff").unwrap();
        assert_eq!(c.schedule, ScheduleSpec::FlexDiff);
    }

    /// `cl-marl` and `qmix+cgrpa` mean the frozen KL reading whatever the config held
    /// before, `--set` after the method still names another candidate, and a run written
    /// before a CGRPA field existed reads it as what it ran then.
    #[test]
    fn cl_marl_is_the_frozen_kl_reading_and_old_runs_keep_theirs() {
        use crate::train::config::cgrpa::{CL_MARL_KL, GroupPolicy, PolicySource};
        for method in ["cl-marl", "qmix+cgrpa"] {
            let mut c = TrainConfig::pymarl();
            c.cgrpa.beta = 3.0;
            c.cgrpa.group_policy = GroupPolicy::Available;
            c.cgrpa.policy = PolicySource::Network;
            c.apply_method(method).unwrap();
            assert_eq!(
                (c.cgrpa.beta, c.cgrpa.group_policy, c.cgrpa.policy),
                (CL_MARL_KL.beta, CL_MARL_KL.group_policy, CL_MARL_KL.policy),
                "{method}"
            );
        }
        let mut c = TrainConfig::pymarl();
        c.apply_method("cl-marl").unwrap();
        c.set("cgrpa.beta=0").unwrap();
        c.set("cgrpa.group_policy=available").unwrap();
        assert_eq!(
            (c.cgrpa.beta, c.cgrpa.group_policy),
            (0.0, GroupPolicy::Available)
        );

        // An old run: its resolved config without the fields added since.
        let mut file: toml::Table = toml::Table::try_from(&c).unwrap();
        let cgrpa = file.get_mut("cgrpa").unwrap().as_table_mut().unwrap();
        cgrpa.remove("group_policy");
        cgrpa.remove("policy");
        cgrpa.remove("losses");
        let text = toml::to_string(&file).unwrap();
        let mut old = TrainConfig::pymarl();
        old.merge_run_toml(&text).unwrap();
        assert_eq!(old.method, "cl-marl");
        assert_eq!(old.cgrpa.beta, 0.0);
        assert_eq!(
            (old.cgrpa.group_policy, old.cgrpa.policy),
            (GroupPolicy::LivingMean, PolicySource::SoftmaxQ)
        );
        // A run that names them keeps them.
        let mut named = TrainConfig::pymarl();
        named
            .merge_run_toml(&toml::to_string(&toml::Table::try_from(&c).unwrap()).unwrap())
            .unwrap();
        assert_eq!(named.cgrpa, c.cgrpa);
    }
}
