//! What the training loop tells the outside world (plain data, no Rerun or egui types),
//! and the commands it accepts between episodes.

use crate::arena::{Env, StepResult};
use crate::train::metrics::CycleRecord;
use crate::train::runner::EpisodeOutcome;
use serde::{Deserialize, Serialize};

/// Dashboard commands; each takes effect at the next safe point (between episodes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Command {
    Pause,
    Resume,
    /// While paused: run one training episode, then pause again.
    StepEpisode,
    /// Run until the next evaluation cycle has finished, then pause.
    StepCycle,
    Pin(u8),
    Release,
    /// Record the next training episode as a battle.
    RecordBattle,
    Checkpoint,
    /// Checkpoint, flush and return.
    Stop,
}

/// The trainer's state right after a command took effect.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AckState {
    pub paused: bool,
    pub difficulty: u8,
    pub t_env: u64,
    pub episodes: u64,
    pub epsilon: f64,
}

/// Which evaluation battles a cycle plays.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum BattleKind {
    /// At the fixed test level.
    Test,
    /// At the current training level (curricula; a fixed schedule plays only the test).
    Current,
}

/// A difficulty switch, an override, a checkpoint, a stop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainEvent {
    pub eval_index: u64,
    pub env_steps: u64,
    pub kind: String,
    pub message: String,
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
    fn on_ack(&mut self, _cmd: &Command, _state: &AckState) {}
    /// Called while paused, about every 50 ms.
    fn on_idle(&mut self) {}
    fn flush(&mut self) {}
}
