//! `clmarl sweep --set KEY=VALUE`: how a sweep's runs execute on the machine at hand
//! (threads, device, checkpoint rhythm), never what they learn.
//!
//! Why only these keys: every run of an experiment shares its file's `[set]`, which is
//! what makes its runs comparable; a learning setting given on one machine's command
//! line would make seeds of the same plan differ without the experiment file saying so.
//! The keys here change neither the loss nor the data (two learner threads sum the same
//! batch in two halves, equal up to float rounding); each run's config.toml records the
//! value it ran with.

use std::fmt;
use std::str::FromStr;

/// The config keys a sweep may set for the runs it starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum ExecutionKey {
    LearnerThreads,
    Device,
    FusedKernels,
    PackedSequences,
    SaveEveryCycles,
    SaveEverySecs,
}

impl ExecutionKey {
    pub const ALL: [ExecutionKey; 6] = [
        ExecutionKey::LearnerThreads,
        ExecutionKey::Device,
        ExecutionKey::FusedKernels,
        ExecutionKey::PackedSequences,
        ExecutionKey::SaveEveryCycles,
        ExecutionKey::SaveEverySecs,
    ];

    /// The key's name in a config file and in `clmarl train --set`.
    pub fn name(self) -> &'static str {
        match self {
            ExecutionKey::LearnerThreads => "learner_threads",
            ExecutionKey::Device => "device",
            ExecutionKey::FusedKernels => "fused_kernels",
            ExecutionKey::PackedSequences => "packed_sequences",
            ExecutionKey::SaveEveryCycles => "save_every_cycles",
            ExecutionKey::SaveEverySecs => "save_every_secs",
        }
    }
}

/// One `--set KEY=VALUE` of `clmarl sweep`; its value is checked with each run's config
/// before any run starts.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ExecutionSet {
    pub key: ExecutionKey,
    pub value: String,
}

impl FromStr for ExecutionSet {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let (key, value) = s
            .split_once('=')
            .ok_or_else(|| format!("expected KEY=VALUE, got '{s}'"))?;
        let (key, value) = (key.trim(), value.trim());
        let names = || ExecutionKey::ALL.map(ExecutionKey::name).join(", ");
        let key = ExecutionKey::ALL
            .into_iter()
            .find(|k| k.name() == key)
            .ok_or_else(|| {
                format!(
                    "'{key}' is not a setting of how runs execute ({}); a setting of what the runs learn belongs in the experiment file's [set], where every run of the plan shares it",
                    names()
                )
            })?;
        if value.is_empty() {
            return Err(format!("{} has no value", key.name()));
        }
        Ok(ExecutionSet {
            key,
            value: value.to_string(),
        })
    }
}

impl fmt::Display for ExecutionSet {
    /// As `clmarl train --set` reads it.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}={}", self.key.name(), self.value)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn execution_settings_parse_and_learning_settings_are_refused() {
        let s: ExecutionSet = "learner_threads = 2".parse().unwrap();
        assert_eq!(s.key, ExecutionKey::LearnerThreads);
        assert_eq!(s.to_string(), "learner_threads=2");
        for key in ExecutionKey::ALL {
            let parsed: ExecutionSet = format!("{}=1", key.name()).parse().unwrap();
            assert_eq!(parsed.key, key);
        }
        let err = "lr=0.001".parse::<ExecutionSet>().unwrap_err();
        assert!(err.contains("experiment file's [set]"), "{err}");
        assert!(err.contains("learner_threads"), "{err}");
        assert!("learner_threads".parse::<ExecutionSet>().is_err());
        assert!("device=".parse::<ExecutionSet>().is_err());
    }
}
