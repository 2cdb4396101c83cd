//! Where a run's wall time goes: the updates (sampling, batching and gradient steps),
//! acting in the arena, evaluation, checkpoints, time paused, and the rest (metrics,
//! telemetry, the loop itself). A run logs the figures at its end (a `timing` event, and
//! the terminal's last line), so every archived run says how far its wall time stands
//! from the sum of its updates.

use std::time::{Duration, Instant};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    Updates,
    Acting,
    Evaluation,
    Checkpoints,
    Paused,
}

/// Time spent per phase since this process started the run.
#[derive(Debug, Clone)]
pub struct RunClock {
    started: Instant,
    spent: [Duration; 5],
}

impl RunClock {
    pub fn start() -> RunClock {
        RunClock {
            started: Instant::now(),
            spent: [Duration::ZERO; 5],
        }
    }

    pub fn add(&mut self, phase: Phase, d: Duration) {
        self.spent[phase as usize] += d;
    }

    pub fn spent(&self, phase: Phase) -> Duration {
        self.spent[phase as usize]
    }

    /// The figures so far, in seconds.
    pub fn shares(&self) -> TimeShares {
        let s = |p: Phase| self.spent(p).as_secs_f64();
        TimeShares {
            wall: self.started.elapsed().as_secs_f64(),
            updates: s(Phase::Updates),
            acting: s(Phase::Acting),
            evaluation: s(Phase::Evaluation),
            checkpoints: s(Phase::Checkpoints),
            paused: s(Phase::Paused),
        }
    }
}

/// A run's wall time by phase, in seconds (plain data: what the `timing` event says).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimeShares {
    pub wall: f64,
    pub updates: f64,
    pub acting: f64,
    pub evaluation: f64,
    pub checkpoints: f64,
    pub paused: f64,
}

impl TimeShares {
    /// Unpaused wall time over the sum of the update times (1.0: nothing but updates).
    pub fn over_updates(&self) -> Option<f64> {
        (self.updates > 0.0).then(|| (self.wall - self.paused) / self.updates)
    }

    /// One line: the ratio, then every phase's share of the unpaused wall time.
    pub fn line(&self) -> String {
        let busy = (self.wall - self.paused).max(1e-9);
        let pct = |v: f64| 100.0 * v / busy;
        let rest = busy - self.updates - self.acting - self.evaluation - self.checkpoints;
        let ratio = self
            .over_updates()
            .map_or("no updates yet".into(), |r| format!("{r:.2}x its updates"));
        let paused = if self.paused > 0.0 {
            format!(", and {:.0} s paused", self.paused)
        } else {
            String::new()
        };
        format!(
            "{busy:.0} s of wall time, {ratio} (updates {:.0}%, acting {:.0}%, evaluation {:.0}%, \
             checkpoints {:.0}%, the rest {:.0}%){paused}",
            pct(self.updates),
            pct(self.acting),
            pct(self.evaluation),
            pct(self.checkpoints),
            pct(rest.max(0.0)),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_line_says_the_ratio_and_every_share_of_the_unpaused_time() {
        let t = TimeShares {
            wall: 130.0,
            updates: 80.0,
            acting: 12.0,
            evaluation: 5.0,
            checkpoints: 2.0,
            paused: 30.0,
        };
        assert_eq!(t.over_updates(), Some(1.25));
        assert_eq!(
            t.line(),
            "100 s of wall time, 1.25x its updates (updates 80%, acting 12%, evaluation 5%, \
             checkpoints 2%, the rest 1%), and 30 s paused"
        );
        let none = TimeShares {
            updates: 0.0,
            paused: 0.0,
            ..t
        };
        assert_eq!(none.over_updates(), None);
        assert!(none.line().contains("no updates yet"), "{}", none.line());
    }

    #[test]
    fn the_clock_adds_by_phase() {
        let mut c = RunClock::start();
        c.add(Phase::Updates, Duration::from_millis(30));
        c.add(Phase::Updates, Duration::from_millis(20));
        c.add(Phase::Paused, Duration::from_millis(5));
        let s = c.shares();
        assert!((s.updates - 0.05).abs() < 1e-9 && (s.paused - 0.005).abs() < 1e-9);
        assert_eq!((s.acting, s.evaluation, s.checkpoints), (0.0, 0.0, 0.0));
    }
}
