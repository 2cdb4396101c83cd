//! Per-cycle metrics: one flat record per evaluation cycle, written to `metrics.jsonl`
//! (one JSON object a line) and `metrics.csv` (the same columns). Field names are stable
//! and documented in `docs/training.md`.

use crate::train::curriculum::flexdiff::FlexDiffReport;
use crate::train::learn::learner::TrainStats;
use crate::train::run::durable;
use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CycleRecord {
    pub cycle: u64,
    pub env_steps: u64,
    pub episodes: u64,
    pub updates: u64,
    pub wall_time_s: f64,
    pub steps_per_second: f64,
    pub epsilon: f64,
    /// The level training played during the cycle that ended here.
    pub difficulty: u8,
    pub test_difficulty: u8,
    pub test_win_rate: f64,
    pub test_return: f64,
    /// Current-level evaluation (curricula only).
    pub cur_win_rate: Option<f64>,
    pub cur_return: Option<f64>,
    pub cur_norm_return: Option<f64>,
    pub train_episodes: u64,
    pub train_win_rate: Option<f64>,
    pub train_return: Option<f64>,
    pub loss: Option<f64>,
    pub td_loss: Option<f64>,
    pub grad_norm: Option<f64>,
    pub td_error_abs: Option<f64>,
    pub q_taken_mean: Option<f64>,
    pub target_mean: Option<f64>,
    pub adv_mean: Option<f64>,
    pub adv_std: Option<f64>,
    pub kl_mean: Option<f64>,
    pub td_fraction: Option<f64>,
    /// CGRPA's shift of the utilities against their scale: lambda * rms(A_i) over
    /// |mean Q_tot| (None without CGRPA). Near 0, CGRPA is QMIX in all but name.
    #[serde(default)]
    pub cgrpa_shift_rel: Option<f64>,
    /// The KL regulariser's share of the loss (1 - td_fraction; None without CGRPA).
    #[serde(default)]
    pub kl_share: Option<f64>,
    /// The level from the next training episode on.
    pub next_difficulty: u8,
    pub pinned: Option<u8>,
    pub fd_decision: Option<String>,
    pub fd_would: Option<String>,
    pub fd_reason: Option<String>,
    pub fd_window_len: Option<usize>,
    pub fd_mu_w: Option<f64>,
    pub fd_sigma_w: Option<f64>,
    pub fd_mu_r: Option<f64>,
    pub fd_sigma_r: Option<f64>,
    pub fd_beta_w: Option<f64>,
    pub fd_regime: Option<String>,
    pub fd_d2r: Option<f64>,
    pub fd_momentum: Option<f64>,
    pub fd_tau_h: Option<f64>,
    pub fd_tau_l: Option<f64>,
    pub fd_stable: Option<bool>,
}

impl CycleRecord {
    pub fn set_flexdiff(&mut self, r: &FlexDiffReport) {
        let name = |d: &dyn std::fmt::Debug| format!("{d:?}").to_lowercase();
        self.fd_decision = Some(name(&r.decision));
        self.fd_would = Some(name(&r.would));
        self.fd_reason = Some(r.reason.clone());
        self.fd_window_len = Some(r.window_len);
        self.fd_mu_w = Some(r.mu_w);
        self.fd_sigma_w = Some(r.sigma_w);
        self.fd_mu_r = Some(r.mu_r);
        self.fd_sigma_r = Some(r.sigma_r);
        self.fd_beta_w = Some(r.beta_w);
        self.fd_regime = Some(name(&r.regime));
        self.fd_d2r = r.d2r;
        self.fd_momentum = Some(r.momentum);
        self.fd_tau_h = Some(r.tau_h);
        self.fd_tau_l = Some(r.tau_l);
        self.fd_stable = Some(r.stable);
    }

    /// The cycle's mean training statistics; `cgrpa_lambda` is Some when CGRPA runs.
    pub fn set_train(&mut self, s: &StatsMean, cgrpa_lambda: Option<f64>) {
        if s.n == 0 {
            return;
        }
        let m = s.mean();
        if let Some(lambda) = cgrpa_lambda {
            let rms = (m.adv_mean * m.adv_mean + m.adv_std * m.adv_std).sqrt();
            self.cgrpa_shift_rel = Some(lambda.abs() * rms / m.q_taken_mean.abs().max(1e-9));
            self.kl_share = Some(1.0 - m.td_fraction);
        }
        self.loss = Some(m.loss);
        self.td_loss = Some(m.td_loss);
        self.grad_norm = Some(m.grad_norm);
        self.td_error_abs = Some(m.td_error_abs);
        self.q_taken_mean = Some(m.q_taken_mean);
        self.target_mean = Some(m.target_mean);
        self.adv_mean = Some(m.adv_mean);
        self.adv_std = Some(m.adv_std);
        self.kl_mean = Some(m.kl_mean);
        self.td_fraction = Some(m.td_fraction);
    }
}

/// Running mean of training statistics over a cycle.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StatsMean {
    pub n: u64,
    pub sum: TrainStats,
}

impl StatsMean {
    pub fn add(&mut self, s: &TrainStats) {
        self.n += 1;
        let t = &mut self.sum;
        t.loss += s.loss;
        t.td_loss += s.td_loss;
        t.grad_norm += s.grad_norm;
        t.td_error_abs += s.td_error_abs;
        t.q_taken_mean += s.q_taken_mean;
        t.target_mean += s.target_mean;
        t.adv_mean += s.adv_mean;
        t.adv_std += s.adv_std;
        t.kl_mean += s.kl_mean;
        t.td_fraction += s.td_fraction;
    }

    pub fn mean(&self) -> TrainStats {
        let n = self.n.max(1) as f64;
        let s = &self.sum;
        TrainStats {
            loss: s.loss / n,
            td_loss: s.td_loss / n,
            grad_norm: s.grad_norm / n,
            td_error_abs: s.td_error_abs / n,
            q_taken_mean: s.q_taken_mean / n,
            target_mean: s.target_mean / n,
            adv_mean: s.adv_mean / n,
            adv_std: s.adv_std / n,
            kl_mean: s.kl_mean / n,
            td_fraction: s.td_fraction / n,
        }
    }
}

/// Appends records to metrics.jsonl (flushed per line) and rewrites metrics.csv.
pub struct MetricsWriter {
    jsonl: PathBuf,
    csv: PathBuf,
    records: Vec<CycleRecord>,
}

impl MetricsWriter {
    /// A run's metrics up to `keep_until_cycle` (a resume keeps cycles 0..=it), read but
    /// not yet written back ([`MetricsWriter::commit`]), so a resume that fails later
    /// leaves the files as they were. What does not hold up is said, not hidden: a
    /// missing file, missing cycles, lines out of order (dropped).
    pub fn read(
        run_dir: &Path,
        keep_until_cycle: Option<u64>,
    ) -> Result<(MetricsWriter, Vec<String>)> {
        let jsonl = run_dir.join("metrics.jsonl");
        let csv = run_dir.join("metrics.csv");
        let mut notes = vec![];
        let exists = jsonl.exists();
        let read = if exists { read_jsonl(&jsonl)? } else { vec![] };
        let records = match keep_until_cycle {
            Some(c) if !exists => {
                notes.push(format!(
                    "metrics.jsonl was missing: the records of cycles 0-{c} are lost (the file starts again at cycle {})",
                    c + 1
                ));
                vec![]
            }
            Some(c) => {
                let (kept, kept_notes) = in_order_until(read, c);
                notes.extend(kept_notes);
                kept
            }
            None => vec![],
        };
        Ok((
            MetricsWriter {
                jsonl,
                csv,
                records,
            },
            notes,
        ))
    }

    /// Write the records held back to metrics.jsonl and metrics.csv.
    pub fn commit(&self) -> Result<()> {
        self.rewrite()
    }

    pub fn records(&self) -> &[CycleRecord] {
        &self.records
    }

    /// Append a record: one fsynced line of metrics.jsonl, then metrics.csv anew.
    pub fn append(&mut self, r: CycleRecord) -> Result<()> {
        durable::append_line(&self.jsonl, &serde_json::to_string(&r)?)?;
        self.records.push(r);
        self.write_csv()
    }

    /// Write metrics.jsonl whole (a resume drops the cycles after its checkpoint): to a
    /// temporary file renamed over the old one, so a kill at any moment leaves either
    /// every old record or the kept ones, never a truncated file.
    fn rewrite(&self) -> Result<()> {
        let mut text = String::new();
        for r in &self.records {
            text.push_str(&serde_json::to_string(r)?);
            text.push('\n');
        }
        durable::write_atomic(&self.jsonl, text.as_bytes())?;
        self.write_csv()
    }

    fn write_csv(&self) -> Result<()> {
        let mut w = csv::Writer::from_writer(vec![]);
        if self.records.is_empty() {
            w.serialize(CycleRecord::default())?;
        }
        for r in &self.records {
            w.serialize(r)?;
        }
        let mut bytes = w.into_inner().map_err(|e| anyhow::anyhow!("{e}"))?;
        if self.records.is_empty() {
            // Header only: drop the placeholder row.
            let header = bytes.iter().position(|&b| b == b'\n').map_or(0, |i| i + 1);
            bytes.truncate(header);
        }
        durable::write_atomic(&self.csv, &bytes)
    }
}

/// The records of cycles 0..=`last`, each cycle once and in order (a line that repeats
/// or goes back is dropped), and what was wrong with them, in words.
fn in_order_until(read: Vec<CycleRecord>, last: u64) -> (Vec<CycleRecord>, Vec<String>) {
    let mut notes = vec![];
    let mut kept: Vec<CycleRecord> = vec![];
    let mut dropped = 0;
    for r in read.into_iter().filter(|r| r.cycle <= last) {
        if kept.last().is_some_and(|k| r.cycle <= k.cycle) {
            dropped += 1;
        } else {
            kept.push(r);
        }
    }
    if dropped > 0 {
        notes.push(format!(
            "metrics.jsonl held {dropped} line(s) that repeat or go back to an earlier cycle: dropped"
        ));
    }
    let missing: Vec<u64> = (0..=last)
        .filter(|c| kept.binary_search_by_key(c, |r| r.cycle).is_err())
        .collect();
    if let (Some(first), Some(end)) = (missing.first(), missing.last()) {
        notes.push(format!(
            "metrics.jsonl lacks {} of cycles 0-{last} (the first {first}, the last {end}): they are lost",
            missing.len()
        ));
    }
    (kept, notes)
}

/// Read a metrics.jsonl file (a torn last line from a killed run is skipped).
pub fn read_jsonl(path: &Path) -> Result<Vec<CycleRecord>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut out = vec![];
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    for (i, line) in lines.iter().enumerate() {
        match serde_json::from_str(line) {
            Ok(r) => out.push(r),
            Err(_) if i + 1 == lines.len() => break,
            Err(e) => return Err(e).with_context(|| format!("{} line {}", path.display(), i + 1)),
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(cycle: u64) -> CycleRecord {
        CycleRecord {
            cycle,
            env_steps: cycle * 500,
            ..CycleRecord::default()
        }
    }

    #[test]
    fn a_resume_keeps_each_cycle_once_in_order_and_says_what_is_missing() {
        let (kept, notes) = in_order_until(vec![at(0), at(1), at(2), at(3)], 2);
        assert_eq!(kept, vec![at(0), at(1), at(2)]);
        assert!(notes.is_empty(), "{notes:?}");
        // A repeated older line at the end, and a gap.
        let (kept, notes) = in_order_until(vec![at(0), at(2), at(3), at(1)], 3);
        assert_eq!(kept, vec![at(0), at(2), at(3)]);
        assert!(notes[0].contains("1 line(s)"), "{notes:?}");
        assert!(notes[1].contains("lacks 1 of cycles 0-3 (the first 1, the last 1)"));
        let (kept, notes) = in_order_until(vec![], 4);
        assert!(kept.is_empty());
        assert!(notes[0].contains("lacks 5 of cycles 0-4"), "{notes:?}");
    }

    #[test]
    fn reading_for_a_resume_writes_nothing_until_committed() {
        let dir = tempfile::tempdir().unwrap();
        let (mut w, _) = MetricsWriter::read(dir.path(), None).unwrap();
        w.commit().unwrap();
        for c in 0..4 {
            w.append(at(c)).unwrap();
        }
        let before = std::fs::read(dir.path().join("metrics.jsonl")).unwrap();
        let (w, notes) = MetricsWriter::read(dir.path(), Some(1)).unwrap();
        assert!(notes.is_empty());
        assert_eq!(
            std::fs::read(dir.path().join("metrics.jsonl")).unwrap(),
            before
        );
        w.commit().unwrap();
        assert_eq!(
            read_jsonl(&dir.path().join("metrics.jsonl")).unwrap(),
            vec![at(0), at(1)]
        );
        std::fs::remove_file(dir.path().join("metrics.jsonl")).unwrap();
        let (_, notes) = MetricsWriter::read(dir.path(), Some(1)).unwrap();
        assert!(notes.iter().any(|n| n.contains("was missing")), "{notes:?}");
    }
}
