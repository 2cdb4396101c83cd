//! The typed messages between the training thread and the UI, and the sink that sends
//! them. The training thread never waits: every send is `try_send` on a bounded channel,
//! live frames and status are throttled, and a full channel drops the message.

use crate::arena::sim::Team;
use crate::train::run::metrics::CycleRecord;
use crate::train::run::runner::EpisodeOutcome;
use crate::train::run::telemetry::{AckState, Request, Sink, StepFrame, TrainEvent};
use crossbeam::channel::{Receiver, Sender, TrySendError, bounded};
use std::time::{Duration, Instant};

/// One unit on the minimap.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MiniUnit {
    pub team: Team,
    pub x: f32,
    pub y: f32,
    pub radius: f32,
    pub health: f32,
}

#[derive(Debug, Clone, PartialEq)]
pub struct MiniFrame {
    pub map: (f32, f32),
    pub step: u32,
    pub difficulty: u8,
    pub units: Vec<MiniUnit>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Status {
    pub t_env: u64,
    pub episodes: u64,
    pub epsilon: f64,
    pub difficulty: u8,
}

#[derive(Debug, Clone, PartialEq)]
pub enum UiMsg {
    Status(Status),
    Cycle(Box<CycleRecord>),
    Event(TrainEvent),
    /// A command took effect; the state after it.
    Ack {
        req: Request,
        state: AckState,
    },
    Frame(MiniFrame),
    /// The run's state as its control endpoint reports it (an attached dashboard).
    State(AckState),
    /// A line for the events list (a command an attached dashboard could not send).
    Notice(String),
    /// The training thread ended (Err: its error message).
    Finished(Result<String, String>),
}

/// Messages dropped because the UI lagged (for the docs' throughput figures).
#[derive(Debug, Default)]
pub struct Dropped(pub std::sync::atomic::AtomicU64);

pub struct UiSink {
    tx: Sender<UiMsg>,
    last_frame: Instant,
    last_status: Instant,
    frame_every: Duration,
    status_every: Duration,
    pub dropped: std::sync::Arc<Dropped>,
}

/// A UI channel: the sink for the trainer and the receiver for the UI.
pub fn ui_channel() -> (UiSink, Receiver<UiMsg>) {
    let (tx, rx) = bounded(1024);
    let past = Instant::now() - Duration::from_secs(1);
    (
        UiSink {
            tx,
            last_frame: past,
            last_status: past,
            frame_every: Duration::from_millis(66),
            status_every: Duration::from_millis(100),
            dropped: Default::default(),
        },
        rx,
    )
}

/// Commands from the UI to the trainer (bounded; the UI drops a command it cannot send
/// and says so).
pub fn command_channel() -> (Sender<Request>, Receiver<Request>) {
    bounded(64)
}

impl UiSink {
    fn send(&self, m: UiMsg) {
        match self.tx.try_send(m) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => {
                self.dropped
                    .0
                    .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            }
            Err(TrySendError::Disconnected(_)) => {}
        }
    }

    /// A sender for the end-of-run message (the sink itself moves into the trainer).
    pub fn finisher(&self) -> Finisher {
        Finisher(self.tx.clone())
    }
}

pub struct Finisher(Sender<UiMsg>);

impl Finisher {
    pub fn finished(&self, r: Result<String, String>) {
        // The end message must arrive: wait briefly for room.
        let _ = self
            .0
            .send_timeout(UiMsg::Finished(r), Duration::from_secs(2));
    }
}

impl Sink for UiSink {
    fn on_cycle(&mut self, rec: &CycleRecord) {
        self.send(UiMsg::Cycle(Box::new(rec.clone())));
    }
    fn on_event(&mut self, ev: &TrainEvent) {
        self.send(UiMsg::Event(ev.clone()));
    }
    fn on_episode(
        &mut self,
        _out: &EpisodeOutcome,
        t_env: u64,
        episodes: u64,
        difficulty: u8,
        epsilon: f64,
    ) {
        if self.last_status.elapsed() >= self.status_every {
            self.last_status = Instant::now();
            self.send(UiMsg::Status(Status {
                t_env,
                episodes,
                epsilon,
                difficulty,
            }));
        }
    }
    fn on_ack(&mut self, req: &Request, state: &AckState) {
        self.send(UiMsg::Ack {
            req: *req,
            state: *state,
        });
    }
    fn live_frames(&self) -> bool {
        true
    }
    fn on_battle_step(&mut self, f: &StepFrame) {
        if self.last_frame.elapsed() < self.frame_every && !f.result.done() {
            return;
        }
        self.last_frame = Instant::now();
        let na = f.env.n_agents();
        let units = f
            .env
            .units()
            .iter()
            .enumerate()
            .filter(|(_, u)| u.alive())
            .map(|(i, u)| MiniUnit {
                team: if i < na { Team::Ally } else { Team::Enemy },
                x: u.x,
                y: u.y,
                radius: u.stats().radius,
                health: (u.health + u.shield) / (u.health_max + u.shield_max),
            })
            .collect();
        let m = f.env.map();
        self.send(UiMsg::Frame(MiniFrame {
            map: (m.map_x, m.map_y),
            step: f.result.episode_step,
            difficulty: f.difficulty,
            units,
        }));
    }
}
