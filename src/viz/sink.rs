//! The Rerun sink: turns the training loop's plain telemetry into entities, to `.rrd`
//! files (rolled over every N cycles if asked) and/or a live viewer.

use crate::arena::sim::Team;
use crate::train::run::metrics::CycleRecord;
use crate::train::run::telemetry::{BattleKind, Sink, StepFrame, TrainEvent};
use crate::viz::battle::{self, ENV_STEP, EPISODE, GAME_STEP};
use crate::viz::blueprint::{self, Layout};
use anyhow::{Context, Result};
use rerun::RecordingStream;
use std::path::{Path, PathBuf};

pub const APP_ID: &str = "clmarl";

/// Which evaluation battles go into the recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BattleSelection {
    /// The first test episode of every k-th evaluation cycle.
    EveryKthCycle(u64),
    /// The first episode of each cycle at the current training level.
    CurrentLevel,
    None,
}

impl std::str::FromStr for BattleSelection {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "none" => Ok(BattleSelection::None),
            "every" => Ok(BattleSelection::EveryKthCycle(1)),
            "current" => Ok(BattleSelection::CurrentLevel),
            other => other
                .strip_prefix("every:")
                .and_then(|k| k.parse().ok())
                .filter(|&k: &u64| k > 0)
                .map(BattleSelection::EveryKthCycle)
                .ok_or_else(|| {
                    format!("--record-battles takes none, every, every:K (K >= 1) or current, got '{other}'")
                }),
        }
    }
}

/// A file target: `base.rrd`, then `base-001.rrd`, ... when rolling over.
struct FileTarget {
    base: PathBuf,
    index: u32,
    rollover_cycles: Option<u64>,
}

impl FileTarget {
    fn path(&self) -> PathBuf {
        crate::viz::parts::part_path(&self.base, self.index)
    }
}

pub struct RerunSink {
    file: Option<(FileTarget, RecordingStream)>,
    /// Streams that must never stall training: a viewer, a served stream.
    live: Vec<RecordingStream>,
    battles: BattleSelection,
    /// FlexDiff's momentum gate, for the +-L_toler lines.
    l_toler: f64,
    game_step: i64,
    current: Option<(u64, &'static str)>,
    battle_return: f64,
    map_logged: bool,
    cycles_in_file: u64,
    /// The layout each file (and part) opens with.
    layout: Layout,
}

fn open_file(path: &Path, layout: Layout) -> Result<RecordingStream> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    let rec = rerun::RecordingStreamBuilder::new(APP_ID)
        .save(path)
        .with_context(|| format!("cannot write recording {}", path.display()))?;
    blueprint::send(&rec, layout)?;
    Ok(rec)
}

impl RerunSink {
    /// `rrd`: record to this file; `live`: already connected streams (a viewer, a
    /// served stream).
    pub fn new(
        rrd: Option<&Path>,
        rollover_cycles: Option<u64>,
        live: Vec<RecordingStream>,
        battles: BattleSelection,
        l_toler: f64,
    ) -> Result<RerunSink> {
        Self::new_at(rrd.map(|p| (p, 0)), rollover_cycles, live, battles, l_toler)
    }

    /// `new`, recording from part `index` of `rrd` on (a resumed run starts the part
    /// after the last one, `crate::viz::parts`).
    pub fn new_at(
        rrd: Option<(&Path, u32)>,
        rollover_cycles: Option<u64>,
        live: Vec<RecordingStream>,
        battles: BattleSelection,
        l_toler: f64,
    ) -> Result<RerunSink> {
        Self::open(
            rrd,
            rollover_cycles,
            live,
            battles,
            l_toler,
            Layout::Training,
        )
    }

    /// A file of battles alone (no curriculum or learning plots in its layout).
    pub fn battles_only(path: &Path) -> Result<RerunSink> {
        Self::open(
            Some((path, 0)),
            None,
            vec![],
            BattleSelection::EveryKthCycle(1),
            0.0,
            Layout::Battles,
        )
    }

    fn open(
        rrd: Option<(&Path, u32)>,
        rollover_cycles: Option<u64>,
        live: Vec<RecordingStream>,
        battles: BattleSelection,
        l_toler: f64,
        layout: Layout,
    ) -> Result<RerunSink> {
        let file = match rrd {
            Some((p, index)) => {
                let target = FileTarget {
                    base: p.to_path_buf(),
                    index,
                    rollover_cycles,
                };
                let rec = open_file(&target.path(), layout)?;
                Some((target, rec))
            }
            None => None,
        };
        for l in &live {
            blueprint::send(l, layout)?;
        }
        Ok(RerunSink {
            file,
            live,
            battles,
            l_toler,
            game_step: 0,
            current: None,
            battle_return: 0.0,
            map_logged: false,
            cycles_in_file: 0,
            layout,
        })
    }

    fn streams(&self) -> impl Iterator<Item = &RecordingStream> {
        self.file.iter().map(|(_, r)| r).chain(self.live.iter())
    }

    fn each(&self, f: impl Fn(&RecordingStream) -> rerun::RecordingStreamResult<()>) {
        for r in self.streams() {
            if let Err(e) = f(r) {
                log::warn!("rerun logging failed: {e}");
            }
        }
    }

    /// The current recording file (after rollovers).
    pub fn file_path(&self) -> Option<PathBuf> {
        self.file.as_ref().map(|(t, _)| t.path())
    }

    fn rollover(&mut self) -> Result<()> {
        let Some((target, rec)) = self.file.as_mut() else {
            return Ok(());
        };
        let Some(n) = target.rollover_cycles else {
            return Ok(());
        };
        if self.cycles_in_file < n {
            return Ok(());
        }
        rec.flush_blocking().ok();
        target.index += 1;
        *rec = open_file(&target.path(), self.layout)?;
        self.cycles_in_file = 0;
        self.map_logged = false;
        Ok(())
    }

    fn log_cycle(
        &self,
        rec: &RecordingStream,
        r: &CycleRecord,
    ) -> rerun::RecordingStreamResult<()> {
        rec.set_time_sequence(ENV_STEP, r.env_steps as i64);
        let s = |path: &str, v: f64| rec.log(path, &rerun::Scalars::single(v));
        let opt = |path: &str, v: Option<f64>| v.map_or(Ok(()), |v| s(path, v));
        s("curriculum/difficulty", r.difficulty as f64)?;
        s("curriculum/next_difficulty", r.next_difficulty as f64)?;
        opt("curriculum/win_rate", r.cur_win_rate)?;
        opt("curriculum/norm_return", r.cur_norm_return)?;
        if let (Some(mu), Some(sd)) = (r.fd_mu_w, r.fd_sigma_w) {
            s("curriculum/window/mu_w", mu)?;
            s("curriculum/window/upper", mu + sd)?;
            s("curriculum/window/lower", mu - sd)?;
        }
        opt("curriculum/beta_w", r.fd_beta_w)?;
        opt("curriculum/d2r", r.fd_d2r)?;
        if let Some(m) = r.fd_momentum {
            s("curriculum/momentum/m_t", m)?;
            s("curriculum/momentum/gate_up", self.l_toler)?;
            s("curriculum/momentum/gate_down", -self.l_toler)?;
        }
        opt("curriculum/tau_h", r.fd_tau_h)?;
        opt("curriculum/tau_l", r.fd_tau_l)?;
        opt(
            "curriculum/stable",
            r.fd_stable.map(|b| f64::from(u8::from(b))),
        )?;
        s("test/win_rate", r.test_win_rate)?;
        s("test/return", r.test_return)?;
        s("learning/epsilon", r.epsilon)?;
        opt("learning/loss", r.loss)?;
        opt("learning/grad_norm", r.grad_norm)?;
        opt("learning/td_error_abs", r.td_error_abs)?;
        opt("learning/q_taken_mean", r.q_taken_mean)?;
        s("learning/steps_per_second", r.steps_per_second)?;
        if r.kl_mean.is_some_and(|k| k != 0.0) || r.adv_std.is_some_and(|a| a != 0.0) {
            opt("cgrpa/adv_mean", r.adv_mean)?;
            opt("cgrpa/adv_std", r.adv_std)?;
            opt("cgrpa/kl_mean", r.kl_mean)?;
            opt("cgrpa/td_fraction", r.td_fraction)?;
            opt("cgrpa/shift_rel", r.cgrpa_shift_rel)?;
            opt("cgrpa/kl_share", r.kl_share)?;
        }
        Ok(())
    }
}

impl Sink for RerunSink {
    fn on_cycle(&mut self, r: &CycleRecord) {
        self.each(|rec| self.log_cycle(rec, r));
        self.cycles_in_file += 1;
        self.flush();
        if let Err(e) = self.rollover() {
            log::warn!("recording rollover failed: {e:#}");
        }
    }

    fn on_event(&mut self, ev: &TrainEvent) {
        self.each(|rec| {
            rec.set_time_sequence(ENV_STEP, ev.env_steps as i64);
            let level = if ev.kind == "nan" {
                rerun::TextLogLevel::ERROR
            } else {
                rerun::TextLogLevel::INFO
            };
            rec.log(
                "events",
                &rerun::TextLog::new(format!(
                    "[{}] cycle {}: {}",
                    ev.kind, ev.eval_index, ev.message
                ))
                .with_level(level),
            )
        });
    }

    fn wants_battle(&self, cycle: u64, kind: BattleKind) -> bool {
        match (self.battles, kind) {
            (BattleSelection::EveryKthCycle(k), BattleKind::Test) => cycle.is_multiple_of(k),
            (BattleSelection::CurrentLevel, BattleKind::Current) => true,
            _ => false,
        }
    }

    fn on_battle_step(&mut self, f: &StepFrame) {
        let key = (f.episode, f.label);
        let new_battle = f.result.episode_step == 1 || self.current != Some(key);
        if !self.map_logged {
            self.each(|rec| battle::log_map(rec, f.env));
            self.map_logged = true;
        }
        if new_battle {
            self.current = Some(key);
            self.battle_return = 0.0;
            self.game_step += 1;
            let gs = self.game_step;
            self.each(|rec| {
                rec.set_time_sequence(GAME_STEP, gs);
                rec.set_time_sequence(EPISODE, f.episode as i64);
                rec.set_time_sequence(ENV_STEP, f.env_step as i64);
                battle::clear_units(rec)?;
                battle::log_battle_start(rec, f.episode, f.difficulty, f.label)
            });
        }
        self.battle_return += f.result.reward as f64;
        self.game_step += 1;
        let (gs, ret) = (self.game_step, self.battle_return);
        self.each(|rec| {
            rec.set_time_sequence(GAME_STEP, gs);
            rec.set_time_sequence(EPISODE, f.episode as i64);
            rec.set_time_sequence(ENV_STEP, f.env_step as i64);
            battle::log_step(rec, f.env, f.result, ret)
        });
        if f.result.done() {
            self.current = None;
        }
    }

    fn flush(&mut self) {
        // The file must be complete up to here (a killed run keeps it); a live viewer
        // or a served stream must never stall training, so they only get a bounded flush.
        if let Some((_, r)) = &self.file
            && let Err(e) = r.flush_blocking()
        {
            log::warn!("rerun flush failed: {e}");
        }
        for r in &self.live {
            let _ = r.flush_with_timeout(std::time::Duration::from_millis(50));
        }
    }
}

/// How long a live stream may take to deliver what it holds when the sink goes away.
const LIVE_CLOSE_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(2);

impl Drop for RerunSink {
    /// A live stream that cannot deliver (a viewer that never answered, or went away)
    /// is let go without the SDK's shutdown, which would wait on it forever: the run's
    /// process must end whatever the viewer does. The file stream closes as usual.
    fn drop(&mut self) {
        for r in self.live.drain(..) {
            if let Err(e) = r.flush_with_timeout(LIVE_CLOSE_TIMEOUT) {
                log::warn!(
                    "a live Rerun stream could not deliver its last data ({e}); closing without it"
                );
                std::mem::forget(r);
            }
        }
    }
}

/// Entity path of a unit (re-exported for tests and the replay reader).
pub fn unit_entity(team: Team, index: usize) -> String {
    format!("/{}", battle::unit_path(team, index))
}

/// Record one battle of SMAC's heuristic agents against `difficulty` into `path` (the
/// sample recordings; no learner needed).
pub fn record_scripted_battle(
    map: &str,
    difficulty: u8,
    seed: u64,
    path: &Path,
) -> Result<crate::arena::StepResult> {
    use crate::arena::policy::HeuristicPolicy;
    use crate::arena::{Difficulty, Env, EnvConfig, map_by_name};
    let mut env = Env::new(map_by_name(map)?, EnvConfig::default());
    env.set_difficulty(Difficulty::new(difficulty as i64)?);
    env.reset(seed);
    let mut sink = RerunSink::battles_only(path)?;
    let mut policy = HeuristicPolicy::new(env.n_agents());
    let mut actions = vec![0; env.n_agents()];
    let mut t = 0;
    loop {
        policy.act(&env, &mut actions);
        let r = env.step(&actions)?;
        t += 1;
        sink.on_battle_step(&StepFrame {
            env: &env,
            result: &r,
            episode: 0,
            env_step: t,
            difficulty,
            label: "scripted",
        });
        if r.done() {
            sink.flush();
            return Ok(r);
        }
    }
}
