//! The terminal's view of a run: a progress bar on a terminal (lines printed above it,
//! never through it), and a plain progress line every few seconds when stderr is a file
//! or a pipe (CI logs, `nohup`). One rate everywhere: the run's env steps per second of
//! wall time, the figure the per-cycle line and metrics.jsonl carry.

use std::io::IsTerminal;
use std::time::{Duration, Instant};

/// How often the plain line is printed when stderr is not a terminal.
pub const LINE_EVERY: Duration = Duration::from_secs(10);

pub struct Progress {
    bar: Option<indicatif::ProgressBar>,
    t_max: u64,
    /// The run's env steps per second, once a cycle has measured it.
    rate: Option<f64>,
    last_line: Instant,
}

/// "12000 / 60000 env steps (20%), 1450 steps/s, ETA 33 s".
pub fn progress_line(t_env: u64, t_max: u64, rate: Option<f64>) -> String {
    // The last episode may run past the budget: the share stops at 100%.
    let pct = (100.0 * t_env as f64 / t_max.max(1) as f64).min(100.0);
    let tail = match rate {
        Some(r) if r > 0.0 => format!(
            ", {r:.0} steps/s, ETA {}",
            duration_words(t_max.saturating_sub(t_env) as f64 / r)
        ),
        _ => String::new(),
    };
    format!("{t_env} / {t_max} env steps ({pct:.0}%){tail}")
}

/// Seconds as a reader takes them in: "42 s", "3 min 20 s", "2 h 05 min".
pub fn duration_words(secs: f64) -> String {
    if !secs.is_finite() || secs < 0.0 {
        return "-".into();
    }
    let s = secs.round() as u64;
    match s {
        0..=59 => format!("{s} s"),
        60..=3599 => format!("{} min {:02} s", s / 60, s % 60),
        _ => format!("{} h {:02} min", s / 3600, (s % 3600) / 60),
    }
}

impl Progress {
    /// A bar where stderr is a terminal, plain lines elsewhere.
    pub fn start(t_env: u64, t_max: u64) -> Progress {
        let bar = std::io::stderr().is_terminal().then(|| {
            let b = indicatif::ProgressBar::new(t_max);
            b.set_style(
                indicatif::ProgressStyle::with_template("{bar:30} {msg}")
                    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            b.set_position(t_env.min(t_max));
            b.set_message(progress_line(t_env, t_max, None));
            b
        });
        Progress {
            bar,
            t_max,
            rate: None,
            last_line: Instant::now(),
        }
    }

    /// The run's rate, from the newest cycle record.
    pub fn set_rate(&mut self, steps_per_second: f64) {
        self.rate = Some(steps_per_second);
    }

    pub fn set(&mut self, t_env: u64) {
        let line = progress_line(t_env, self.t_max, self.rate);
        match &self.bar {
            Some(b) => {
                b.set_position(t_env.min(self.t_max));
                b.set_message(line);
            }
            None if self.last_line.elapsed() >= LINE_EVERY => {
                self.last_line = Instant::now();
                eprintln!("progress: {line}");
            }
            None => {}
        }
    }

    /// A line above the bar (or plain, without one).
    pub fn println(&self, line: &str) {
        match &self.bar {
            Some(b) => b.println(line),
            None => eprintln!("{line}"),
        }
    }

    /// The bar ends as a plain line: at the budget when the run reached it, where it
    /// stopped otherwise.
    pub fn finish(self, t_env: u64) {
        if let Some(b) = self.bar {
            // The bar's last state as a line of its own, so what follows starts clean.
            b.finish_and_clear();
            eprintln!("{}", progress_line(t_env, self.t_max, None));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_progress_line_says_where_the_run_is_and_when_it_ends() {
        assert_eq!(
            progress_line(12_000, 60_000, Some(1450.4)),
            "12000 / 60000 env steps (20%), 1450 steps/s, ETA 33 s"
        );
        assert_eq!(progress_line(0, 60_000, None), "0 / 60000 env steps (0%)");
        assert_eq!(
            progress_line(0, 2_000_000, Some(500.0)),
            "0 / 2000000 env steps (0%), 500 steps/s, ETA 1 h 06 min"
        );
        assert_eq!(
            progress_line(4021, 4000, None),
            "4021 / 4000 env steps (100%)"
        );
        assert_eq!(duration_words(200.0), "3 min 20 s");
        assert_eq!(duration_words(f64::INFINITY), "-");
    }
}
