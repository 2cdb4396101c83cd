//! What the training loop tells the outside world (plain data, no Rerun or egui types),
//! and the commands it accepts between episodes.

use crate::arena::{Difficulty, Env, StepResult};
use crate::train::run::metrics::CycleRecord;
use crate::train::run::runner::EpisodeOutcome;
use serde::{Deserialize, Serialize};

/// Interventions in a run; each takes effect at the next safe point (between episodes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Command {
    Pause,
    Resume,
    /// Run one training episode, then pause (a running run pauses after it).
    StepEpisode,
    /// Run until the next evaluation cycle has finished, then pause.
    StepCycle,
    Pin(Difficulty),
    Release,
    /// Record the next training episode as a battle.
    RecordBattle,
    Checkpoint,
    /// Checkpoint, flush and return.
    Stop,
}

/// Who asked for an intervention: the run's events say it beside what was done.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Origin {
    /// The dashboard's buttons.
    Panel,
    /// Ctrl-C or SIGTERM.
    Signal,
    /// A flag of `clmarl train` (`--pin-difficulty`).
    CommandLine,
    /// The run's control endpoint (`clmarl control`, an attached dashboard).
    Socket,
    /// Code driving the trainer's channel directly (tests, a library user).
    Program,
}

impl std::fmt::Display for Origin {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Origin::Panel => "the panel",
            Origin::Signal => "a signal (Ctrl-C or SIGTERM)",
            Origin::CommandLine => "the command line",
            Origin::Socket => "the control socket",
            Origin::Program => "the program",
        })
    }
}

/// A command and who sent it: what travels on the trainer's command channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Request {
    pub cmd: Command,
    pub from: Origin,
}

impl Command {
    pub fn by(self, from: Origin) -> Request {
        Request { cmd: self, from }
    }
}

impl From<Command> for Request {
    fn from(cmd: Command) -> Request {
        cmd.by(Origin::Program)
    }
}

/// The trainer's state right after a command took effect.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AckState {
    pub paused: bool,
    /// The level training plays from the next episode.
    pub difficulty: u8,
    /// Whether that level is pinned (it then stays until a release).
    pub pinned: bool,
    pub t_env: u64,
    pub episodes: u64,
    pub epsilon: f64,
}

/// What a command did, in words, for the events log and the panel's confirmation line
/// ("pinned at 3 from the next episode").
pub fn confirmation(cmd: Command, state: &AckState) -> String {
    let t = state.t_env;
    match cmd {
        Command::Pause => format!("paused at env step {t}"),
        Command::Resume => format!("resumed at env step {t}"),
        Command::StepEpisode => format!("one training episode from env step {t}, then paused"),
        Command::StepCycle => {
            "training on to the end of the next evaluation cycle, then paused".into()
        }
        Command::Pin(d) => format!("pinned at {d} from the next episode"),
        Command::Release => format!(
            "pin released: the schedule's level {} from the next episode",
            state.difficulty
        ),
        Command::RecordBattle => "the next training episode goes to the recording".into(),
        Command::Checkpoint => format!("checkpoint at env step {t}"),
        Command::Stop => format!("stopping at env step {t}: checkpoint, flush, end"),
    }
}

/// Which evaluation battles a cycle plays.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum BattleKind {
    /// At the fixed test level.
    Test,
    /// At the current training level (curricula; a fixed schedule plays only the test).
    Current,
}

/// A difficulty switch, an intervention (`control`), a checkpoint, a stop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainEvent {
    pub eval_index: u64,
    pub env_steps: u64,
    pub kind: String,
    pub message: String,
    /// Who asked, for interventions.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub from: Option<Origin>,
}

/// The last event of `kind` in a run directory's events.jsonl (None without one, or
/// without the file; torn lines are skipped as every reader skips them).
pub fn last_event(run_dir: &std::path::Path, kind: &str) -> Option<TrainEvent> {
    let text = std::fs::read_to_string(run_dir.join("events.jsonl")).ok()?;
    text.lines()
        .rev()
        .filter_map(|l| serde_json::from_str::<TrainEvent>(l).ok())
        .find(|e| e.kind == kind)
}

/// One env step of a recorded battle.
pub struct StepFrame<'a> {
    pub env: &'a Env,
    pub result: &'a StepResult,
    pub episode: u64,
    pub env_step: u64,
    pub difficulty: u8,
    /// "train" or "eval".
    pub label: &'static str,
}

/// Receives telemetry from the training thread. Implementations must not block.
pub trait Sink: Send {
    fn on_cycle(&mut self, _rec: &CycleRecord) {}
    fn on_event(&mut self, _ev: &TrainEvent) {}
    fn on_episode(
        &mut self,
        _out: &EpisodeOutcome,
        _t_env: u64,
        _episodes: u64,
        _difficulty: u8,
        _epsilon: f64,
    ) {
    }
    /// Whether to record the first battle of kind `kind` in evaluation cycle `cycle`.
    fn wants_battle(&self, _cycle: u64, _kind: BattleKind) -> bool {
        false
    }
    fn on_battle_step(&mut self, _frame: &StepFrame) {}
    /// Whether this sink wants every training step (a live minimap), not only recorded
    /// battles.
    fn live_frames(&self) -> bool {
        false
    }
    /// A command was applied; the state after it.
    fn on_ack(&mut self, _req: &Request, _state: &AckState) {}
    /// Called while paused, about every 50 ms.
    fn on_idle(&mut self) {}
    fn flush(&mut self) {}
}
