//! Aggregates over seeds: the paper's and pymarl's ways of summarising runs (pure:
//! plain data in, plain data out).
//!
//! - Curves of the test win rate at the fixed test level over env steps: mean with the
//!   paper's 85% confidence band (Student t over seeds) and median with 25-75%.
//! - Per run: final win rate, best, TOP-20 (mean of the 20 best evaluations, the
//!   paper's normalised win rate), env steps to reach its best and to first reach a
//!   threshold (how the learning targets are stated: "0.8 within 1M"), returns, levels.

use crate::arena::Ladder;
use clmarl_core::stats::{median, median_if_any, quantile};
use serde::Serialize;
use std::collections::BTreeMap;

/// One evaluation cycle of a run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Point {
    pub cycle: u64,
    pub env_steps: u64,
    /// Gradient updates so far (curricula can play more of them per env step).
    pub updates: u64,
    /// Greedy episodes the curriculum's own evaluation played in this cycle (0 without
    /// a curriculum): env steps that no training counter shows.
    pub curriculum_eval_episodes: u64,
    pub test_win_rate: f64,
    pub test_return: f64,
    /// Level trained during the cycle.
    pub difficulty: f64,
    /// CGRPA's |lambda| * rms(A) / |Q_tot| over the cycle's updates (None without CGRPA).
    pub cgrpa_shift_rel: Option<f64>,
    /// The KL regulariser's share of the loss (None without CGRPA).
    pub kl_share: Option<f64>,
}

/// A run: what it is and its evaluations in order.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunSeries {
    pub map: String,
    pub method: String,
    /// The sweep's grid point (`base` without one).
    pub variant: String,
    pub seed: u64,
    /// The opponent's ladder the run played (`v1` for runs written before ladders
    /// were named): level 7 is the same on every ladder, the levels above are not.
    pub ladder: Ladder,
    /// The game it played (`config::game_of_run`: SMAC or SMACv2, and its starts).
    pub game: String,
    /// The run's budget (config.toml's `t_max`; None where the config lacks it).
    pub t_max: Option<u64>,
    /// Its resolved config as `dotted.key -> value`, less the fields that do not change
    /// what it learns or that the report states on their own lines (seed, budget,
    /// threads, ladder, game): what runs pooled in one group must agree on.
    pub settings: BTreeMap<String, String>,
    pub points: Vec<Point>,
}

impl RunSeries {
    /// (env steps of its last evaluation, budget) where the run stands short of its
    /// budget (or of `cut`, the report's `--budget`, if smaller): still running, or
    /// stopped early, so a report that pools it with finished runs must say so.
    pub fn short_of_budget(&self, cut: Option<u64>) -> Option<(u64, u64)> {
        let budget = [self.t_max, cut].into_iter().flatten().min()?;
        let last = self.points.last().map_or(0, |p| p.env_steps);
        (last < budget).then_some((last, budget))
    }

    /// Whether the ladder could change the run: it trained at some level other than 7,
    /// which is the same level on every ladder (a fixed-7 run plays the same game on
    /// all of them).
    pub fn left_level_7(&self) -> bool {
        self.points.iter().any(|p| p.difficulty != 7.0)
    }

    /// What runs are grouped by: method, and the grid point where there is one.
    pub fn label(&self) -> String {
        if self.variant == "base" {
            self.method.clone()
        } else {
            format!("{} [{}]", self.method, self.variant)
        }
    }
}

/// Per-run figures.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RunFigures {
    pub final_win_rate: f64,
    pub best_win_rate: f64,
    /// Mean of the 20 best evaluations (of all of them when a run has fewer).
    pub top20: f64,
    /// Env steps of the first evaluation that reached the run's best; None for a run
    /// that never won a test episode, whose "best" is every evaluation alike (counting its
    /// first evaluation as its peak would make a run that never learned the fastest).
    pub steps_to_peak: Option<u64>,
    /// Env steps of the first evaluation at or above the report's threshold (None: never).
    pub steps_to_reach: Option<u64>,
    pub final_return: f64,
    pub mean_difficulty: f64,
    pub final_difficulty: f64,
    pub env_steps: u64,
    pub updates: u64,
    /// The curriculum evaluation's episodes over the whole run.
    pub curriculum_eval_episodes: u64,
    pub evaluations: usize,
    /// Mean over the run's cycles of CGRPA's size against the utilities, and of the KL
    /// term's share of the loss: whether CGRPA could change learning at all.
    pub cgrpa_shift_rel: Option<f64>,
    pub kl_share: Option<f64>,
}

/// The mean of the values that are there (None when none is).
fn mean_present(v: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    let present: Vec<f64> = v.flatten().collect();
    (!present.is_empty()).then(|| mean(&present))
}

pub fn run_figures(points: &[Point], reach: f64) -> Option<RunFigures> {
    let last = points.last()?;
    let best = points
        .iter()
        .map(|p| p.test_win_rate)
        .fold(f64::NEG_INFINITY, f64::max);
    let mut sorted: Vec<f64> = points.iter().map(|p| p.test_win_rate).collect();
    sorted.sort_by(|a, b| b.total_cmp(a));
    let top: Vec<f64> = sorted.into_iter().take(20).collect();
    let peak = points
        .iter()
        .find(|p| p.test_win_rate == best && best > 0.0)
        .map(|p| p.env_steps);
    Some(RunFigures {
        final_win_rate: last.test_win_rate,
        best_win_rate: best,
        top20: mean(&top),
        steps_to_peak: peak,
        steps_to_reach: points
            .iter()
            .find(|p| p.test_win_rate >= reach)
            .map(|p| p.env_steps),
        final_return: last.test_return,
        mean_difficulty: mean(&points.iter().map(|p| p.difficulty).collect::<Vec<_>>()),
        final_difficulty: last.difficulty,
        env_steps: last.env_steps,
        updates: last.updates,
        curriculum_eval_episodes: points.iter().map(|p| p.curriculum_eval_episodes).sum(),
        evaluations: points.len(),
        cgrpa_shift_rel: mean_present(points.iter().map(|p| p.cgrpa_shift_rel)),
        kl_share: mean_present(points.iter().map(|p| p.kl_share)),
    })
}

pub fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.iter().sum::<f64>() / v.len() as f64
}

/// Sample standard deviation (n - 1); 0 for a single value.
pub fn std_dev(v: &[f64]) -> f64 {
    if v.len() < 2 {
        return 0.0;
    }
    let m = mean(v);
    (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
}

/// Student's t quantile at 0.925 (a two-sided 85% interval) for `df` degrees of
/// freedom; computed numerically for df 1..=30, the normal value beyond.
pub fn t_0925(df: usize) -> f64 {
    const T: [f64; 30] = [
        4.1653, 2.2819, 1.9243, 1.7782, 1.6994, 1.6502, 1.6166, 1.5922, 1.5737, 1.5592, 1.5476,
        1.5380, 1.5299, 1.5231, 1.5172, 1.5121, 1.5077, 1.5037, 1.5002, 1.4970, 1.4942, 1.4916,
        1.4893, 1.4871, 1.4852, 1.4834, 1.4817, 1.4801, 1.4787, 1.4774,
    ];
    match df {
        0 => f64::NAN,
        1..=30 => T[df - 1],
        _ => 1.4395,
    }
}

/// The across-seed summary of one evaluation cycle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CurvePoint {
    pub cycle: u64,
    /// Mean env steps of the runs at this cycle.
    pub env_steps: f64,
    pub seeds: usize,
    pub mean: f64,
    /// Half-width of the 85% confidence interval of the mean (0 with one seed).
    pub ci85: f64,
    pub median: f64,
    pub q25: f64,
    pub q75: f64,
    pub mean_return: f64,
    pub mean_difficulty: f64,
}

/// One group of runs (map, label) summarised.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GroupSummary {
    pub map: String,
    pub label: String,
    pub method: String,
    pub variant: String,
    pub seeds: Vec<u64>,
    /// The ladders of its runs that trained at a level other than 7, sorted (more than
    /// one: runs of different games were pooled, and the report says so; none: every
    /// run trained at level 7 only, the same level on every ladder).
    pub ladders: Vec<Ladder>,
    /// The games its runs played, sorted (more than one: the report warns).
    pub games: Vec<String>,
    /// The settings its runs disagree on, each as `key a (seeds 1, 2) / b (seed 3)`
    /// (any: the group pools runs of different experiments, and the report warns).
    pub differing_settings: Vec<String>,
    pub runs: Vec<RunFigures>,
    pub curve: Vec<CurvePoint>,
}

fn stat<F: Fn(&RunFigures) -> f64>(runs: &[RunFigures], f: F) -> Vec<f64> {
    runs.iter().map(f).collect()
}

impl GroupSummary {
    pub fn median_of<F: Fn(&RunFigures) -> f64>(&self, f: F) -> f64 {
        median(&stat(&self.runs, f))
    }
    pub fn mean_of<F: Fn(&RunFigures) -> f64>(&self, f: F) -> f64 {
        mean(&stat(&self.runs, f))
    }
    /// The median over the runs that have the figure (None when none has).
    pub fn median_present<F: Fn(&RunFigures) -> Option<f64>>(&self, f: F) -> Option<f64> {
        let v: Vec<f64> = self.runs.iter().filter_map(f).collect();
        median_if_any(&v)
    }
    /// Median env steps to the threshold, a run that never got there counting as beyond
    /// the budget; None when the median is such a run.
    pub fn reach_median(&self) -> Option<f64> {
        median_beyond_budget(self.runs.iter().map(|r| r.steps_to_reach).collect())
    }
    /// Median env steps to the peak, a run that never won counting as beyond the budget;
    /// None when the median is such a run.
    pub fn peak_median(&self) -> Option<f64> {
        median_beyond_budget(self.runs.iter().map(|r| r.steps_to_peak).collect())
    }
    /// How many runs reached the threshold.
    pub fn reached(&self) -> usize {
        self.runs
            .iter()
            .filter(|r| r.steps_to_reach.is_some())
            .count()
    }
}

/// The median of env steps where None (never) sorts after every number; None when the
/// median falls on such a run.
fn median_beyond_budget(mut v: Vec<Option<u64>>) -> Option<f64> {
    v.sort_by_key(|x| x.unwrap_or(u64::MAX));
    let n = v.len();
    if n == 0 {
        return None;
    }
    // The middle one or two runs; every one of them must have got there.
    let middle: Option<Vec<f64>> = v[(n - 1) / 2..=n / 2]
        .iter()
        .map(|x| x.map(|s| s as f64))
        .collect();
    middle.map(|m| median(&m))
}

/// Curve over cycles: at each cycle, the seeds that reached it.
pub fn curve(runs: &[&RunSeries]) -> Vec<CurvePoint> {
    let max_cycle = runs
        .iter()
        .filter_map(|r| r.points.iter().map(|p| p.cycle).max())
        .max();
    let Some(max_cycle) = max_cycle else {
        return vec![];
    };
    let mut out = vec![];
    for cycle in 0..=max_cycle {
        let at: Vec<&Point> = runs
            .iter()
            .filter_map(|r| r.points.iter().find(|p| p.cycle == cycle))
            .collect();
        if at.is_empty() {
            continue;
        }
        let w: Vec<f64> = at.iter().map(|p| p.test_win_rate).collect();
        let n = w.len();
        out.push(CurvePoint {
            cycle,
            env_steps: mean(&at.iter().map(|p| p.env_steps as f64).collect::<Vec<_>>()),
            seeds: n,
            mean: mean(&w),
            ci85: if n > 1 {
                t_0925(n - 1) * std_dev(&w) / (n as f64).sqrt()
            } else {
                0.0
            },
            median: median(&w),
            q25: quantile(&w, 0.25),
            q75: quantile(&w, 0.75),
            mean_return: mean(&at.iter().map(|p| p.test_return).collect::<Vec<_>>()),
            mean_difficulty: mean(&at.iter().map(|p| p.difficulty).collect::<Vec<_>>()),
        });
    }
    out
}

/// The settings that differ among `runs` (sorted by seed), each as
/// `key a (seeds 1, 2) / b (seed 3)`, a run without the key reading `(unset)`.
pub fn differing_settings(runs: &[&RunSeries]) -> Vec<String> {
    let keys: std::collections::BTreeSet<&String> =
        runs.iter().flat_map(|r| r.settings.keys()).collect();
    let unset = "(unset)".to_string();
    keys.into_iter()
        .filter_map(|k| {
            // Each value with the seeds that ran it, in the order first met.
            let mut values: Vec<(&String, Vec<u64>)> = vec![];
            for r in runs {
                let v = r.settings.get(k).unwrap_or(&unset);
                match values.iter_mut().find(|(x, _)| *x == v) {
                    Some((_, seeds)) => seeds.push(r.seed),
                    None => values.push((v, vec![r.seed])),
                }
            }
            (values.len() > 1).then(|| {
                let each: Vec<String> = values
                    .iter()
                    .map(|(v, seeds)| {
                        let list: Vec<String> = seeds.iter().map(u64::to_string).collect();
                        let word = if seeds.len() == 1 { "seed" } else { "seeds" };
                        format!("{v} ({word} {})", list.join(", "))
                    })
                    .collect();
                format!("{k} {}", each.join(" / "))
            })
        })
        .collect()
}

/// Group runs by (map, label), in first-seen order, and summarise each group.
pub fn summarise(runs: &[RunSeries], reach: f64) -> Vec<GroupSummary> {
    let mut keys: Vec<(String, String)> = vec![];
    for r in runs {
        let k = (r.map.clone(), r.label());
        if !keys.contains(&k) {
            keys.push(k);
        }
    }
    keys.into_iter()
        .map(|(map, label)| {
            let mut members: Vec<&RunSeries> = runs
                .iter()
                .filter(|r| r.map == map && r.label() == label)
                .collect();
            members.sort_by_key(|r| r.seed);
            let mut ladders: Vec<Ladder> = members
                .iter()
                .filter(|r| r.left_level_7())
                .map(|r| r.ladder)
                .collect();
            ladders.sort();
            ladders.dedup();
            let mut games: Vec<String> = members.iter().map(|r| r.game.clone()).collect();
            games.sort();
            games.dedup();
            GroupSummary {
                ladders,
                games,
                differing_settings: differing_settings(&members),
                method: members[0].method.clone(),
                variant: members[0].variant.clone(),
                seeds: members.iter().map(|r| r.seed).collect(),
                runs: members
                    .iter()
                    .filter_map(|r| run_figures(&r.points, reach))
                    .collect(),
                curve: curve(&members),
                map,
                label,
            }
        })
        .collect()
}

/// How `a`'s median env steps to its peak compare with `b`'s on one map.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PeakSpeedup {
    /// One of the two groups is not in the report.
    NotBothPresent,
    /// The median run of one group never won a test episode: it has no peak to reach.
    NoPeak,
    /// How many times faster `a` reaches its best evaluation than `b` (the paper's
    /// "1.28x faster").
    Times(f64),
}

pub fn peak_speedup(groups: &[GroupSummary], map: &str, a: &str, b: &str) -> PeakSpeedup {
    let find = |l: &str| groups.iter().find(|g| g.map == map && g.label == l);
    let (Some(ga), Some(gb)) = (find(a), find(b)) else {
        return PeakSpeedup::NotBothPresent;
    };
    match (ga.peak_median(), gb.peak_median()) {
        (Some(sa), Some(sb)) if sa > 0.0 => PeakSpeedup::Times(sb / sa),
        _ => PeakSpeedup::NoPeak,
    }
}

/// Two-sided permutation test of the difference in means of `a` and `b`: the share of
/// the ways to split the pooled values into groups of their sizes whose difference is at
/// least as large as the observed one (every split when there are at most 100,000 of them,
/// as with 5 seeds against 5; otherwise 100,000 seeded random splits). Returns (p, splits).
pub fn permutation_p(a: &[f64], b: &[f64]) -> (f64, u64) {
    let pooled: Vec<f64> = a.iter().chain(b).copied().collect();
    let (n, k) = (pooled.len(), a.len());
    let total: f64 = pooled.iter().sum();
    let diff = |sum_a: f64| (sum_a / k as f64 - (total - sum_a) / (n - k) as f64).abs();
    let observed = diff(a.iter().sum());
    // A split as extreme as the observed one, allowing for rounding in the sums.
    let extreme = |sum_a: f64| diff(sum_a) >= observed - 1e-9 * observed.abs().max(1.0);
    let combinations = (0..k).fold(1u128, |c, i| c * (n - i) as u128 / (i + 1) as u128);
    if combinations <= 100_000 {
        let (mut hits, mut count) = (0u64, 0u64);
        let mut idx: Vec<usize> = (0..k).collect();
        loop {
            count += 1;
            if extreme(idx.iter().map(|&i| pooled[i]).sum()) {
                hits += 1;
            }
            // The next k-subset in lexicographic order.
            let Some(i) = (0..k).rev().find(|&i| idx[i] < n - k + i) else {
                break;
            };
            idx[i] += 1;
            for j in i + 1..k {
                idx[j] = idx[j - 1] + 1;
            }
        }
        return (hits as f64 / count as f64, count);
    }
    use rand::SeedableRng;
    use rand::seq::SliceRandom;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let mut shuffled = pooled.clone();
    let draws = 100_000u64;
    let mut hits = 0u64;
    for _ in 0..draws {
        shuffled.shuffle(&mut rng);
        if extreme(shuffled[..k].iter().sum()) {
            hits += 1;
        }
    }
    ((hits + 1) as f64 / (draws + 1) as f64, draws)
}

/// `a` against `b` on one map, per seed: TOP-20 and env steps to the threshold (a run
/// that never reached it counts as its whole budget), each with its permutation test.
pub fn compare_groups(
    groups: &[GroupSummary],
    map: &str,
    a: &str,
    b: &str,
    reach: f64,
) -> Option<String> {
    let find = |l: &str| groups.iter().find(|g| g.map == map && g.label == l);
    let (ga, gb) = (find(a)?, find(b)?);
    let top = |g: &GroupSummary| stat(&g.runs, |r| r.top20);
    let to_reach = |g: &GroupSummary| {
        stat(&g.runs, |r| {
            r.steps_to_reach.unwrap_or(r.env_steps) as f64 / 1000.0
        })
    };
    let (ta, tb) = (top(ga), top(gb));
    let (ra, rb) = (to_reach(ga), to_reach(gb));
    let (p_top, splits) = permutation_p(&ta, &tb);
    let (p_reach, _) = permutation_p(&ra, &rb);
    Some(format!(
        "{map}: {a} against {b}, {} seeds against {}: TOP-20 mean {:.3} vs {:.3} (permutation p = {p_top:.3}); env steps to the first >= {reach:.2}, mean {:.0}k vs {:.0}k (p = {p_reach:.3}; a run that never got there counts as its budget); {splits} splits",
        ta.len(),
        tb.len(),
        mean(&ta),
        mean(&tb),
        mean(&ra),
        mean(&rb),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_permutation_test_counts_the_splits_as_extreme_as_the_data() {
        // 20 ways to split six values into threes; only the data's own split and its
        // mirror are as far apart as {1,2,3} against {4,5,6}.
        let (p, n) = permutation_p(&[1.0, 2.0, 3.0], &[4.0, 5.0, 6.0]);
        assert_eq!((p, n), (0.1, 20));
        // Identical groups: every split is at least as extreme.
        assert_eq!(permutation_p(&[1.0, 1.0], &[1.0, 1.0]).0, 1.0);
        // Interleaved values: nothing to see.
        assert!(permutation_p(&[1.0, 4.0, 5.0], &[2.0, 3.0, 6.0]).0 > 0.5);
        // Five against five: 252 splits.
        let (p, n) = permutation_p(&[9.0, 8.0, 7.0, 6.0, 5.0], &[1.0, 2.0, 3.0, 4.0, 0.0]);
        assert_eq!(n, 252);
        assert!((p - 2.0 / 252.0).abs() < 1e-12, "{p}");
        // Too many splits: seeded random ones, the same p every time.
        let a: Vec<f64> = (0..15).map(|i| i as f64).collect();
        let b: Vec<f64> = (5..20).map(|i| i as f64).collect();
        let (p1, n1) = permutation_p(&a, &b);
        assert_eq!(n1, 100_000);
        assert_eq!(p1, permutation_p(&a, &b).0);
        assert!(p1 > 0.0 && p1 < 0.05, "{p1}");
    }

    fn run(method: &str, seed: u64, wins: &[f64]) -> RunSeries {
        RunSeries {
            ladder: Ladder::V1,
            game: "SMAC, fixed spawns".into(),
            t_max: None,
            settings: BTreeMap::new(),
            map: "3m".into(),
            method: method.into(),
            variant: "base".into(),
            seed,
            points: wins
                .iter()
                .enumerate()
                .map(|(i, &w)| Point {
                    cycle: i as u64,
                    env_steps: i as u64 * 10_000 + seed,
                    updates: i as u64 * 300,
                    curriculum_eval_episodes: if method.contains("flexdiff") { 32 } else { 0 },
                    test_win_rate: w,
                    test_return: 10.0 * w,
                    difficulty: 5.0 + i as f64,
                    cgrpa_shift_rel: method.contains("cgrpa").then_some(0.01 * i as f64),
                    kl_share: method.contains("cgrpa").then_some(0.05),
                })
                .collect(),
        }
    }

    #[test]
    fn run_figures_by_hand() {
        let r = run("qmix", 1, &[0.1, 0.5, 0.9, 0.7]);
        let f = run_figures(&r.points, 0.8).unwrap();
        assert_eq!(f.final_win_rate, 0.7);
        assert_eq!(f.best_win_rate, 0.9);
        assert_eq!(f.steps_to_peak, Some(20_001));
        assert_eq!(f.steps_to_reach, Some(20_001));
        assert_eq!(
            run_figures(&r.points, 0.5).unwrap().steps_to_reach,
            Some(10_001)
        );
        assert_eq!(run_figures(&r.points, 0.95).unwrap().steps_to_reach, None);
        // Fewer than 20 evaluations: TOP-20 is the mean of all of them.
        assert!((f.top20 - 0.55).abs() < 1e-12);
        assert_eq!(f.final_difficulty, 8.0);
        assert!((f.mean_difficulty - 6.5).abs() < 1e-12);
        // 25 evaluations: the 5 worst are left out.
        let wins: Vec<f64> = (0..25).map(|i| i as f64 / 24.0).collect();
        let f = run_figures(&run("qmix", 1, &wins).points, 0.8).unwrap();
        let want = (5..25).map(|i| i as f64 / 24.0).sum::<f64>() / 20.0;
        assert!((f.top20 - want).abs() < 1e-12);
        assert!(run_figures(&[], 0.8).is_none());
        assert_eq!((f.updates, f.curriculum_eval_episodes), (24 * 300, 0));
        let c = run_figures(&run("qmix+flexdiff", 1, &[0.1, 0.2, 0.3]).points, 0.8).unwrap();
        assert_eq!((c.updates, c.curriculum_eval_episodes), (600, 96));
        // CGRPA's figures are means over the run's cycles, absent without CGRPA.
        assert_eq!((c.cgrpa_shift_rel, c.kl_share), (None, None));
        let g = run_figures(&run("qmix+cgrpa", 1, &[0.1, 0.2, 0.3, 0.4]).points, 0.8).unwrap();
        assert!((g.cgrpa_shift_rel.unwrap() - 0.015).abs() < 1e-12);
        assert!((g.kl_share.unwrap() - 0.05).abs() < 1e-12);
    }

    #[test]
    fn curve_statistics_by_hand() {
        let runs = [
            run("qmix", 1, &[0.0, 0.2]),
            run("qmix", 2, &[0.0, 0.4]),
            run("qmix", 3, &[0.0, 0.9, 1.0]),
        ];
        let refs: Vec<&RunSeries> = runs.iter().collect();
        let c = curve(&refs);
        assert_eq!(c.len(), 3);
        let p = c[1];
        assert_eq!(p.seeds, 3);
        assert!((p.mean - 0.5).abs() < 1e-12);
        // sd of (0.2, 0.4, 0.9) = sqrt(((0.3)^2 + (0.1)^2 + (0.4)^2) / 2) = sqrt(0.13)
        let half = 2.2819 * 0.13f64.sqrt() / 3f64.sqrt();
        assert!((p.ci85 - half).abs() < 1e-9, "{}", p.ci85);
        assert!((p.median - 0.4).abs() < 1e-12);
        assert!((p.q25 - 0.3).abs() < 1e-12);
        assert!((p.q75 - 0.65).abs() < 1e-12);
        // Only seed 3 reached cycle 2.
        assert_eq!(c[2].seeds, 1);
        assert_eq!(c[2].ci85, 0.0);
        assert_eq!(c[0].env_steps, 2.0);
    }

    #[test]
    fn groups_and_the_peak_speed_up() {
        let runs = vec![
            run("cl-marl", 1, &[0.1, 0.9, 0.8]),
            run("qmix", 1, &[0.1, 0.2, 0.9]),
            run("cl-marl", 2, &[0.1, 1.0, 0.9]),
            run("qmix", 2, &[0.1, 0.3, 0.95]),
        ];
        let g = summarise(&runs, 0.8);
        assert_eq!(g.len(), 2);
        assert_eq!(g[0].label, "cl-marl");
        assert_eq!(g[0].seeds, vec![1, 2]);
        assert!((g[0].median_of(|r| r.final_win_rate) - 0.85).abs() < 1e-12);
        // cl-marl peaks at ~10k steps, qmix at ~20k: cl-marl is 2x faster to its peak.
        let PeakSpeedup::Times(s) = peak_speedup(&g, "3m", "cl-marl", "qmix") else {
            panic!("both groups peak");
        };
        assert!((s - 20_001.5 / 10_001.5).abs() < 1e-9, "{s}");
        assert_eq!(
            peak_speedup(&g, "8m", "cl-marl", "qmix"),
            PeakSpeedup::NotBothPresent
        );
        // A run that never won has no peak: with it as the median run of three, cl-marl
        // has no median peak (not the fastest one, at its first evaluation).
        let with_a_dud = [
            runs.clone(),
            vec![
                run("cl-marl", 3, &[0.0, 0.0, 0.0]),
                run("cl-marl", 4, &[0.0, 0.0, 0.0]),
            ],
        ]
        .concat();
        let g4 = summarise(&with_a_dud, 0.8);
        assert_eq!(g4[0].runs[2].steps_to_peak, None);
        assert_eq!(g4[0].peak_median(), None, "two of four never won");
        assert_eq!(
            peak_speedup(&g4, "3m", "cl-marl", "qmix"),
            PeakSpeedup::NoPeak
        );
        let one_dud = [runs.clone(), vec![run("cl-marl", 3, &[0.0, 0.0, 0.0])]].concat();
        let g3 = summarise(&one_dud, 0.8);
        assert_eq!(
            g3[0].peak_median(),
            Some(10_002.0),
            "the later of the two that won"
        );
        // Threshold 0.8: cl-marl both at cycle 1 (10_001, 10_002), qmix both at cycle 2.
        assert_eq!(g[0].reach_median(), Some(10_001.5));
        assert_eq!((g[1].reach_median(), g[1].reached()), (Some(20_001.5), 2));
        // 0.92: one qmix seed (0.95) of two; the even median needs both, so "never".
        let g = summarise(&runs, 0.92);
        assert_eq!((g[1].reach_median(), g[1].reached()), (None, 1));
        // Three seeds, one never: the median is the later of the two that got there.
        let three = vec![
            run("qmix", 1, &[0.1, 0.9]),
            run("qmix", 2, &[0.1, 0.2, 0.3, 0.85]),
            run("qmix", 3, &[0.1, 0.2]),
        ];
        let g = summarise(&three, 0.8);
        assert_eq!((g[0].reach_median(), g[0].reached()), (Some(30_002.0), 2));
        let mut v = run("cl-marl", 3, &[0.5]);
        v.variant = "cgrpa.lambda=0".into();
        assert_eq!(v.label(), "cl-marl [cgrpa.lambda=0]");
    }

    #[test]
    fn a_group_names_the_ladders_of_the_runs_that_left_level_7() {
        let fixed = |seed, ladder| RunSeries {
            ladder,
            ..run_at_7(seed)
        };
        // Two runs at level 7 only, on v1 and v4: the same game, no ladder to name.
        let g = summarise(&[fixed(1, Ladder::V1), fixed(2, Ladder::V4)], 0.8);
        assert!(g[0].ladders.is_empty(), "{:?}", g[0].ladders);
        // A run that trained at level 8 on v4 beside one on v3: both named.
        let mut climbed = fixed(3, Ladder::V4);
        climbed.points[1].difficulty = 8.0;
        assert!(climbed.left_level_7() && !fixed(1, Ladder::V1).left_level_7());
        let mut other = fixed(4, Ladder::V3);
        other.points[0].difficulty = 6.0;
        let g = summarise(&[fixed(1, Ladder::V1), climbed, other], 0.8);
        assert_eq!(g[0].ladders, vec![Ladder::V3, Ladder::V4]);
    }

    #[test]
    fn a_group_names_the_settings_its_runs_disagree_on() {
        let with = |seed, pairs: &[(&str, &str)]| RunSeries {
            settings: pairs
                .iter()
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect(),
            ..run("cl-marl", seed, &[0.2, 0.5])
        };
        let same = [("lr", "0.0005"), ("cgrpa.beta", "0.1")];
        let g = summarise(&[with(1, &same), with(2, &same)], 0.8);
        assert!(g[0].differing_settings.is_empty(), "{:?}", g[0]);
        let other = [
            ("lr", "0.0005"),
            ("cgrpa.beta", "0.0"),
            ("td_lambda", "0.4"),
        ];
        let g = summarise(&[with(3, &other), with(1, &same), with(2, &same)], 0.8);
        assert_eq!(
            g[0].differing_settings,
            vec![
                "cgrpa.beta 0.1 (seeds 1, 2) / 0.0 (seed 3)".to_string(),
                "td_lambda (unset) (seeds 1, 2) / 0.4 (seed 3)".to_string(),
            ]
        );
    }

    #[test]
    fn a_run_short_of_its_budget_is_named() {
        // Evaluations at 0, 10k and 20k env steps (+ seed).
        let mut r = run("qmix", 1, &[0.2, 0.5, 0.9]);
        assert_eq!(r.short_of_budget(None), None, "no budget known");
        r.t_max = Some(20_000);
        assert_eq!(r.short_of_budget(None), None, "finished");
        r.t_max = Some(1_000_000);
        assert_eq!(r.short_of_budget(None), Some((20_001, 1_000_000)));
        assert_eq!(
            r.short_of_budget(Some(15_000)),
            None,
            "cut at a smaller budget"
        );
        r.t_max = None;
        assert_eq!(r.short_of_budget(Some(30_000)), Some((20_001, 30_000)));
    }

    fn run_at_7(seed: u64) -> RunSeries {
        let mut r = run("qmix", seed, &[0.2, 0.5, 0.9]);
        for p in &mut r.points {
            p.difficulty = 7.0;
        }
        r
    }

    #[test]
    fn quantiles_and_t() {
        assert_eq!(quantile(&[3.0, 1.0, 2.0], 0.5), 2.0);
        assert_eq!(quantile(&[1.0, 2.0, 3.0, 4.0], 0.25), 1.75);
        assert!(quantile(&[], 0.5).is_nan());
        assert_eq!(t_0925(1), 4.1653);
        assert_eq!(t_0925(100), 1.4395);
        assert_eq!(std_dev(&[1.0]), 0.0);
    }
}
