//! Experiment files and the list of runs they stand for (pure: no processes, no I/O).
//!
//! An experiment is maps x methods x grid points x seeds. Every run is one
//! `clmarl train` process with its own run directory, so the same list can be run here
//! (`clmarl sweep`), one index at a time by a batch scheduler (`--index`), or printed
//! as commands (`--list`).

use anyhow::{Context, Result, bail};
use serde::Deserialize;
use std::collections::BTreeMap;

/// An experiment file (TOML). `set` applies to every run; `grid` multiplies the runs
/// (every combination of its values; the string "default" leaves a key unset); `full`
/// holds the paper's budgets, used with `--full`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Experiment {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub maps: Vec<String>,
    pub methods: Vec<String>,
    pub seeds: Vec<u64>,
    pub steps: u64,
    /// Hyperparameter preset (`pymarl` unless given).
    #[serde(default)]
    pub preset: Option<String>,
    #[serde(default)]
    pub set: BTreeMap<String, toml::Value>,
    #[serde(default)]
    pub grid: BTreeMap<String, Vec<toml::Value>>,
    #[serde(default)]
    pub full: Option<Budget>,
    /// `--record-battles` for every run (`none` unless given: sweeps are for curves).
    #[serde(default)]
    pub record_battles: Option<String>,
}

/// A budget that replaces the experiment's steps and seeds.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Budget {
    pub steps: Option<u64>,
    pub seeds: Option<Vec<u64>>,
}

/// One run of a sweep.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlannedRun {
    /// Position in the plan: what `--index` selects (a batch scheduler's array index).
    pub index: usize,
    /// Relative run directory: MAP/METHOD/VARIANT/seedS.
    pub id: String,
    pub map: String,
    pub method: String,
    /// The grid point as `key=value,...`, or `base` without a grid.
    pub variant: String,
    pub seed: u64,
    pub steps: u64,
    pub preset: String,
    /// `--set` assignments: the experiment's `set`, then the grid point's.
    pub sets: Vec<String>,
    pub record_battles: String,
}

impl Experiment {
    pub fn parse(text: &str) -> Result<Experiment> {
        let exp: Experiment = toml::from_str(text).context("not a valid experiment file")?;
        for (what, empty) in [
            ("maps", exp.maps.is_empty()),
            ("methods", exp.methods.is_empty()),
            ("seeds", exp.seeds.is_empty()),
        ] {
            if empty {
                bail!("the experiment '{}' lists no {what}", exp.name);
            }
        }
        if exp.steps == 0 {
            bail!("the experiment '{}' has steps = 0", exp.name);
        }
        if let Some((key, _)) = exp.grid.iter().find(|(_, v)| v.is_empty()) {
            bail!("grid key '{key}' has no values");
        }
        if exp.name.is_empty() || exp.name.contains(['/', '\\']) {
            bail!("the experiment's name must be non-empty and contain no slashes");
        }
        Ok(exp)
    }
}

/// A TOML value as `--set` reads it back.
fn value_text(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        // Short and exact: 0.0005, 0.5, 1e30, 5e-5 (TOML reads each back as the same float).
        toml::Value::Float(f) if *f != 0.0 && (f.abs() >= 1e6 || f.abs() < 1e-4) => {
            format!("{f:e}")
        }
        toml::Value::Float(f) => format!("{f}"),
        other => other.to_string(),
    }
}

/// Every combination of the grid's values, in key order; `None` = leave the key unset.
fn grid_points(grid: &BTreeMap<String, Vec<toml::Value>>) -> Vec<Vec<(String, Option<String>)>> {
    let mut points: Vec<Vec<(String, Option<String>)>> = vec![vec![]];
    for (key, values) in grid {
        let mut next = vec![];
        for p in &points {
            for v in values {
                let text = value_text(v);
                let value = (text != "default").then_some(text);
                let mut q = p.clone();
                q.push((key.clone(), value));
                next.push(q);
            }
        }
        points = next;
    }
    points
}

fn no_repeats<T: PartialEq + std::fmt::Display>(list: &str, values: &[T]) -> Result<()> {
    for (i, v) in values.iter().enumerate() {
        if values[..i].contains(v) {
            bail!("{list} lists {v} twice: each run would be planned twice; give every value once");
        }
    }
    Ok(())
}

/// The runs of an experiment, in a stable order (map, method, grid point, seed).
pub fn plan(exp: &Experiment, full: bool) -> Result<Vec<PlannedRun>> {
    let (steps, seeds) = match (&exp.full, full) {
        (Some(b), true) => (
            b.steps.unwrap_or(exp.steps),
            b.seeds.clone().unwrap_or_else(|| exp.seeds.clone()),
        ),
        (None, true) => bail!("the experiment '{}' has no [full] budget", exp.name),
        (_, false) => (exp.steps, exp.seeds.clone()),
    };
    // A value given twice would plan one run twice (one directory, two lanes racing
    // for its lock): refused by name.
    no_repeats("seeds", &seeds)?;
    no_repeats("maps", &exp.maps)?;
    no_repeats("methods", &exp.methods)?;
    for (key, values) in &exp.grid {
        let texts: Vec<String> = values.iter().map(value_text).collect();
        no_repeats(&format!("grid.{key}"), &texts)?;
    }
    let fixed: Vec<String> = exp
        .set
        .iter()
        .map(|(k, v)| format!("{k}={}", value_text(v)))
        .collect();
    let mut runs = vec![];
    for map in &exp.maps {
        for method in &exp.methods {
            for point in grid_points(&exp.grid) {
                let variant = if point.is_empty() {
                    "base".to_string()
                } else {
                    point
                        .iter()
                        .map(|(k, v)| format!("{k}={}", v.as_deref().unwrap_or("default")))
                        .collect::<Vec<_>>()
                        .join(",")
                };
                let mut sets = fixed.clone();
                sets.extend(
                    point
                        .iter()
                        .filter_map(|(k, v)| v.as_ref().map(|v| format!("{k}={v}"))),
                );
                for &seed in &seeds {
                    runs.push(PlannedRun {
                        index: runs.len(),
                        id: format!("{map}/{method}/{variant}/seed{seed}"),
                        map: map.clone(),
                        method: method.clone(),
                        variant: variant.clone(),
                        seed,
                        steps,
                        preset: exp.preset.clone().unwrap_or_else(|| "pymarl".into()),
                        sets: sets.clone(),
                        record_battles: exp.record_battles.clone().unwrap_or_else(|| "none".into()),
                    });
                }
            }
        }
    }
    Ok(runs)
}

impl PlannedRun {
    /// The run's resolved and checked config, as `clmarl train` builds it from
    /// `train_args` (preset, method, map, then the `--set`s).
    pub fn config(&self) -> anyhow::Result<crate::train::config::TrainConfig> {
        let mut cfg = crate::train::config::TrainConfig::preset(&self.preset)?;
        cfg.apply_method(&self.method)?;
        cfg.map = self.map.clone();
        // As `clmarl train` resolves it (train_cmd::resolve_config).
        let named = |key: &str| {
            self.sets
                .iter()
                .any(|s| crate::app::train_cmd::sets_key(s, key))
        };
        cfg.smacv2_defaults(&named)?;
        for s in &self.sets {
            cfg.set(s)?;
        }
        cfg.smacv2_defaults(&named)?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// The `clmarl` arguments that start this run in `run_dir`.
    pub fn train_args(&self, run_dir: &str) -> Vec<String> {
        let mut a: Vec<String> = [
            "train",
            "--map",
            &self.map,
            "--method",
            &self.method,
            "--steps",
            &self.steps.to_string(),
            "--seed",
            &self.seed.to_string(),
            "--preset",
            &self.preset,
            "--run-dir",
            run_dir,
            "--headless",
            "--quiet",
            "--record-battles",
            &self.record_battles,
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        for s in &self.sets {
            a.push("--set".into());
            a.push(s.clone());
        }
        a
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const FILE: &str = r#"
name = "ablation"
maps = ["3m", "8m"]
methods = ["cl-marl"]
seeds = [1, 2]
steps = 50000
[set]
test_nepisode = 16
[grid]
"cgrpa.lambda" = [0, 0.5]
"env.episode_limit" = ["default", 250]
[full]
steps = 2000000
seeds = [1, 2, 3, 4, 5]
"#;

    #[test]
    fn expands_maps_methods_grid_and_seeds() {
        let exp = Experiment::parse(FILE).unwrap();
        let runs = plan(&exp, false).unwrap();
        assert_eq!(runs.len(), 2 * 2 * 2 * 2);
        assert!(runs.iter().enumerate().all(|(i, r)| r.index == i));
        let first = &runs[0];
        assert_eq!(
            first.id,
            "3m/cl-marl/cgrpa.lambda=0,env.episode_limit=default/seed1"
        );
        assert_eq!(first.sets, vec!["test_nepisode=16", "cgrpa.lambda=0"]);
        let r = &runs[3];
        assert_eq!(r.variant, "cgrpa.lambda=0,env.episode_limit=250");
        assert_eq!(r.seed, 2);
        assert_eq!(
            r.sets,
            vec![
                "test_nepisode=16",
                "cgrpa.lambda=0",
                "env.episode_limit=250"
            ]
        );
        let ids: std::collections::BTreeSet<_> = runs.iter().map(|r| &r.id).collect();
        assert_eq!(ids.len(), runs.len(), "every run has its own directory");
        let args = r.train_args("out/x");
        let joined = args.join(" ");
        assert!(joined.starts_with("train --map 3m --method cl-marl --steps 50000 --seed 2"));
        assert!(
            joined.ends_with(
                "--set test_nepisode=16 --set cgrpa.lambda=0 --set env.episode_limit=250"
            )
        );
    }

    #[test]
    fn the_full_budget_is_one_flag_away() {
        let exp = Experiment::parse(FILE).unwrap();
        let runs = plan(&exp, true).unwrap();
        assert_eq!(runs.len(), 2 * 4 * 5);
        assert!(runs.iter().all(|r| r.steps == 2_000_000));
        let mut no_full = exp.clone();
        no_full.full = None;
        assert!(plan(&no_full, true).is_err());
        assert_eq!(plan(&no_full, false).unwrap().len(), 16);
    }

    #[test]
    fn bad_files_are_refused_with_the_reason() {
        let err = |t: &str| Experiment::parse(t).unwrap_err().to_string();
        assert!(
            err("name = 'x'\nmaps = []\nmethods = ['qmix']\nseeds = [1]\nsteps = 10")
                .contains("no maps")
        );
        assert!(
            err(
                "name = 'x'\nmaps = ['3m']\nmethods = ['qmix']\nseeds = [1]\nsteps = 10\nbogus = 1"
            )
            .contains("valid")
        );
        assert!(err("name = 'x'\nmaps = ['3m']\nmethods = ['qmix']\nseeds = [1]\nsteps = 10\n[grid]\nlr = []").contains("no values"));
    }

    #[test]
    fn values_print_short_and_read_back_the_same() {
        for (v, want) in [
            (0.0005, "0.0005"),
            (1e30, "1e30"),
            (5e-5, "5e-5"),
            (0.5, "0.5"),
            (-1.0, "-1"),
        ] {
            let text = value_text(&toml::Value::Float(v));
            assert_eq!(text, want);
            let back: toml::Table = toml::from_str(&format!(
                "v = {}",
                if text.contains(['.', 'e']) {
                    text.clone()
                } else {
                    format!("{text}.0")
                }
            ))
            .unwrap();
            assert_eq!(back["v"].as_float(), Some(v));
        }
        assert_eq!(value_text(&toml::Value::Integer(20)), "20");
    }

    #[test]
    fn without_a_grid_the_variant_is_base() {
        let exp = Experiment::parse(
            "name = 'm'\nmaps = ['3m']\nmethods = ['qmix', 'vdn']\nseeds = [7]\nsteps = 100",
        )
        .unwrap();
        let runs = plan(&exp, false).unwrap();
        assert_eq!(
            runs.iter().map(|r| r.id.as_str()).collect::<Vec<_>>(),
            vec!["3m/qmix/base/seed7", "3m/vdn/base/seed7"]
        );
        assert!(runs[0].sets.is_empty());
        assert_eq!(runs[0].record_battles, "none");
    }
}
