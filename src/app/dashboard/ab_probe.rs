//! What drawing the panel costs the trainer, measured inside one run (hidden
//! `--ui-ab-secs S`): after a warm-up the panel alternates between drawing as usual and not
//! drawing at all for S seconds each, and the trainer's env steps per second in each
//! stretch are compared with those of the stretches beside it. Separate headless and
//! windowed runs could not show a few percent here: this VM's speed drifts by 10-20%
//! between runs minutes apart, while over S seconds it barely moves. With the Rerun viewer
//! that the run started, the viewer is stopped (SIGSTOP) through the idle stretches too.

use std::time::{Duration, Instant};

/// The probe's clock and the marks it took at each switch.
#[derive(Debug)]
pub struct AbProbe {
    period: Duration,
    start: Instant,
    /// (seconds since `start`, env steps) at each switch between stretches.
    marks: Vec<(f64, u64)>,
    last_stretch: Option<u64>,
    /// A process group (the Rerun viewer we started) stopped with SIGSTOP through the idle
    /// stretches and continued after, so that they draw nothing at all.
    pub pause_group: Option<u32>,
}

impl AbProbe {
    pub fn new(period: Duration, warm_up: Duration) -> AbProbe {
        AbProbe {
            period,
            start: Instant::now() + warm_up,
            marks: vec![],
            last_stretch: None,
            pause_group: None,
        }
    }

    /// Called at every frame with the trainer's latest env-step count. Returns how long
    /// to stay idle when this frame falls in a not-drawing stretch (draw nothing and
    /// wake at its end), or None to draw as usual.
    pub fn frame(&mut self, now: Instant, t_env: u64) -> Option<Duration> {
        let since = now.checked_duration_since(self.start)?;
        let stretch = (since.as_secs_f64() / self.period.as_secs_f64()) as u64;
        let idle = stretch % 2 == 1;
        if self.last_stretch != Some(stretch) {
            self.last_stretch = Some(stretch);
            self.marks.push((since.as_secs_f64(), t_env));
            self.signal_group(idle);
        }
        idle.then(|| self.period * (stretch as u32 + 1) - since)
    }

    fn signal_group(&self, stop: bool) {
        #[cfg(unix)]
        if let Some(g) = self.pause_group {
            let sig = if stop { libc::SIGSTOP } else { libc::SIGCONT };
            // SAFETY: a signal to the process group of a child we started.
            unsafe { libc::kill(-(g as i32), sig) };
        }
    }

    pub fn summary(&self) -> Option<AbSummary> {
        ab_summary(&self.marks)
    }
}

/// The comparison: drawing stretches against the mean of the idle stretches on both
/// sides of each (so that a slow drift cancels).
#[derive(Debug, Clone, PartialEq)]
pub struct AbSummary {
    /// One ratio per drawing stretch with idle stretches on both sides.
    pub ratios: Vec<f64>,
    pub median: f64,
    pub mean: f64,
    pub drawing_rate: f64,
    pub idle_rate: f64,
}

/// Marks alternate drawing (even stretches) and idle (odd) from the first; a stretch's
/// rate is its env steps over its seconds.
pub fn ab_summary(marks: &[(f64, u64)]) -> Option<AbSummary> {
    let rates: Vec<f64> = marks
        .windows(2)
        .map(|w| (w[1].1 - w[0].1) as f64 / (w[1].0 - w[0].0).max(1e-9))
        .collect();
    let ratios: Vec<f64> = (2..rates.len())
        .step_by(2)
        .filter(|&i| i + 1 < rates.len())
        .map(|i| rates[i] / ((rates[i - 1] + rates[i + 1]) / 2.0))
        .collect();
    if ratios.is_empty() {
        return None;
    }
    let mean_of = |odd: bool| {
        let v: Vec<f64> = rates
            .iter()
            .enumerate()
            .filter(|(i, _)| (i % 2 == 1) == odd)
            .map(|(_, r)| *r)
            .collect();
        v.iter().sum::<f64>() / v.len() as f64
    };
    let mut sorted = ratios.clone();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len();
    let median = if n % 2 == 1 {
        sorted[n / 2]
    } else {
        (sorted[n / 2 - 1] + sorted[n / 2]) / 2.0
    };
    Some(AbSummary {
        mean: ratios.iter().sum::<f64>() / n as f64,
        median,
        ratios,
        drawing_rate: mean_of(false),
        idle_rate: mean_of(true),
    })
}

impl Drop for AbProbe {
    fn drop(&mut self) {
        // Never leave the viewer stopped.
        self.signal_group(false);
    }
}

impl std::fmt::Display for AbSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "drawing {:.0} env steps/s, not drawing {:.0}; ratio median {:.3}, mean {:.3} over {} drawing stretches [{}]",
            self.drawing_rate,
            self.idle_rate,
            self.median,
            self.mean,
            self.ratios.len(),
            self.ratios
                .iter()
                .map(|r| format!("{r:.3}"))
                .collect::<Vec<_>>()
                .join(" ")
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Marks of a trainer whose speed drifts linearly from 1000 to 1300 steps/s and
    /// loses `cost` while the panel draws.
    fn drifting(stretches: usize, cost: f64) -> Vec<(f64, u64)> {
        let mut marks = vec![(0.0, 0u64)];
        let mut t_env = 0.0;
        for k in 0..stretches {
            let (t0, t1) = (k as f64 * 10.0, (k + 1) as f64 * 10.0);
            // Integral of the drifting rate over the stretch.
            let base =
                1000.0 * 10.0 + 300.0 / (stretches as f64 * 10.0) * (t1 * t1 - t0 * t0) / 2.0;
            t_env += if k % 2 == 0 {
                base * (1.0 - cost)
            } else {
                base
            };
            marks.push((t1, t_env.round() as u64));
        }
        marks
    }

    #[test]
    fn the_ratio_recovers_the_cost_under_a_linear_drift() {
        let s = ab_summary(&drifting(21, 0.05)).unwrap();
        assert_eq!(s.ratios.len(), 9);
        assert!((s.median - 0.95).abs() < 2e-3, "{s}");
        assert!((s.mean - 0.95).abs() < 2e-3, "{s}");
        let none = ab_summary(&drifting(21, 0.0)).unwrap();
        assert!((none.median - 1.0).abs() < 2e-3, "{none}");
        // Too short for a drawing stretch with idle ones on both sides.
        assert_eq!(ab_summary(&drifting(3, 0.05)), None);
    }

    #[test]
    fn frames_alternate_between_drawing_and_idle_stretches() {
        let mut p = AbProbe::new(Duration::from_secs(10), Duration::ZERO);
        let t0 = p.start;
        assert_eq!(p.frame(t0 + Duration::from_secs(1), 100), None);
        let idle = p.frame(t0 + Duration::from_secs(13), 1300);
        assert_eq!(idle, Some(Duration::from_secs(7)));
        assert_eq!(p.frame(t0 + Duration::from_secs(20), 2000), None);
        assert_eq!(p.marks, vec![(1.0, 100), (13.0, 1300), (20.0, 2000)]);
        // Before the warm-up ends nothing is measured.
        let mut w = AbProbe::new(Duration::from_secs(10), Duration::from_secs(5));
        assert_eq!(w.frame(Instant::now(), 0), None);
        assert!(w.marks.is_empty());
    }
}
