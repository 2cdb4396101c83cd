//! Whether a ladder grades learned policies: the checks docs/arena.md states, on win
//! rates measured at every level (pure: numbers in, verdicts out).
//!
//! A ladder a curriculum can climb must, for policies trained at level 7: fall step by
//! step from 7 to 10 for those that master 7 (the median per map; no step over
//! [`MAX_STEP_DROP`], 10 at most [`MAX_TOP_WIN`]), leave early policies clearly more to
//! win at 1-3 ([`EARLY_MARGIN`] above 7), and never make a level harder than the one
//! above it beyond binomial noise, for any policy.

use serde::{Deserialize, Serialize};

/// A policy masters level 7 from this win rate on.
pub const MASTER_WIN: f64 = 0.9;
/// The largest drop of the masters' median between adjacent levels 7-10.
pub const MAX_STEP_DROP: f64 = 0.4;
/// The masters' median at level 10 at most.
pub const MAX_TOP_WIN: f64 = 0.2;
/// An early policy wins at least this much more at each of levels 1-3 than at 7.
pub const EARLY_MARGIN: f64 = 0.3;
/// One-sided z beyond which a level's deficit against a harder one is not noise (the
/// heuristic's calibration test uses the same).
pub const NOISE_Z: f64 = 2.5;
/// Masters per map the median is taken over, at least.
pub const MIN_MASTERS: usize = 3;

/// One policy's measured win rates at levels 1..=10.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct GradedPolicy {
    pub name: String,
    pub map: String,
    /// The first checkpoint of its run whose level-7 test win rate was 0.2-0.5.
    pub early: bool,
    /// Win rate at level `i + 1`.
    pub win_rates: [f64; 10],
    pub episodes: usize,
}

impl GradedPolicy {
    pub fn masters_seven(&self) -> bool {
        !self.early && self.win_rates[6] >= MASTER_WIN
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Check {
    pub what: String,
    pub passed: bool,
    pub detail: String,
}

fn check(what: String, passed: bool, detail: String) -> Check {
    Check {
        what,
        passed,
        detail,
    }
}

/// Whether `easy` wins less than `hard` by more than binomial noise.
pub fn harder_beyond_noise(easy: f64, hard: f64, episodes: usize) -> bool {
    let p = (easy + hard) / 2.0;
    let se = (p * (1.0 - p) * 2.0 / episodes.max(1) as f64).sqrt();
    hard > easy + NOISE_Z * se.max(1e-9)
}

fn rates(r: &[f64]) -> String {
    r.iter()
        .map(|w| format!("{w:.2}"))
        .collect::<Vec<_>>()
        .join(" ")
}

/// What one map's policies say about levels 7-10: how many master 7 and, when some do,
/// their median win rate at each of 7-10 and its largest drop between neighbours (the
/// numbers the map's checks read; scripts compare drafts by them).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MapSummary {
    pub map: String,
    pub masters: usize,
    /// Policies of the map that are not early.
    pub listed: usize,
    pub median_7_to_10: Option<[f64; 4]>,
    pub largest_drop: Option<f64>,
}

/// Each map's summary, maps in name order.
pub fn map_summaries(policies: &[GradedPolicy]) -> Vec<MapSummary> {
    let mut maps: Vec<&str> = policies.iter().map(|p| p.map.as_str()).collect();
    maps.sort();
    maps.dedup();
    maps.into_iter()
        .map(|map| {
            let masters: Vec<&GradedPolicy> = policies
                .iter()
                .filter(|p| p.map == map && p.masters_seven())
                .collect();
            let median_7_to_10 = (!masters.is_empty()).then(|| {
                std::array::from_fn(|i| {
                    let at: Vec<f64> = masters.iter().map(|p| p.win_rates[6 + i]).collect();
                    crate::stats::median(&at)
                })
            });
            MapSummary {
                map: map.to_string(),
                masters: masters.len(),
                listed: policies.iter().filter(|p| p.map == map && !p.early).count(),
                largest_drop: median_7_to_10.map(|m: [f64; 4]| {
                    m.windows(2)
                        .map(|w| w[0] - w[1])
                        .fold(f64::NEG_INFINITY, f64::max)
                }),
                median_7_to_10,
            }
        })
        .collect()
}

/// The masters' median at levels 7-10 for each map, and every check.
pub fn grade(policies: &[GradedPolicy]) -> Vec<Check> {
    let mut out = Vec::new();
    for m in map_summaries(policies) {
        let map = &m.map;
        out.push(check(
            format!("{map}: at least {MIN_MASTERS} policies master level 7"),
            m.masters >= MIN_MASTERS,
            format!("{} of {} listed", m.masters, m.listed),
        ));
        let (Some(med), Some(worst)) = (m.median_7_to_10, m.largest_drop) else {
            continue;
        };
        let falls = med.windows(2).all(|w| w[1] < w[0]);
        out.push(check(
            format!("{map}: the masters' median falls step by step from 7 to 10"),
            falls,
            format!("median at 7-10: {}", rates(&med)),
        ));
        out.push(check(
            format!("{map}: no step of the masters' median drops more than {MAX_STEP_DROP}"),
            worst <= MAX_STEP_DROP + 1e-12,
            format!("largest drop {worst:.2}"),
        ));
        out.push(check(
            format!("{map}: the masters' median at level 10 is at most {MAX_TOP_WIN}"),
            med[3] <= MAX_TOP_WIN + 1e-12,
            format!("{:.2}", med[3]),
        ));
    }
    for p in policies.iter().filter(|p| p.early) {
        let w7 = p.win_rates[6];
        let low = p.win_rates[..3]
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min);
        out.push(check(
            format!(
                "{} (early): each of levels 1-3 at least {EARLY_MARGIN} above 7",
                p.name
            ),
            low >= w7 + EARLY_MARGIN - 1e-12,
            format!("1-3: {}, 7: {w7:.2}", rates(&p.win_rates[..3])),
        ));
    }
    for p in policies {
        let inverted: Vec<String> = (0..9)
            .filter(|&i| harder_beyond_noise(p.win_rates[i], p.win_rates[i + 1], p.episodes))
            .map(|i| {
                format!(
                    "{} wins {:.2}, {} wins {:.2}",
                    i + 1,
                    p.win_rates[i],
                    i + 2,
                    p.win_rates[i + 1]
                )
            })
            .collect();
        out.push(check(
            format!(
                "{}: no level harder than the one above it beyond noise",
                p.name
            ),
            inverted.is_empty(),
            if inverted.is_empty() {
                rates(&p.win_rates)
            } else {
                inverted.join("; ")
            },
        ));
    }
    out
}

/// Pairs of levels, not only neighbours, where the easier one is harder beyond noise:
/// reported beside the checks, since a slow drift over six small steps passes them.
pub fn drifts(p: &GradedPolicy) -> Vec<(u8, u8)> {
    let mut out = Vec::new();
    for i in 0..10 {
        for j in i + 1..10 {
            if harder_beyond_noise(p.win_rates[i], p.win_rates[j], p.episodes) {
                out.push((i as u8 + 1, j as u8 + 1));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn policy(map: &str, early: bool, w: [f64; 10]) -> GradedPolicy {
        GradedPolicy {
            name: format!("{map}-{}", if early { "early" } else { "late" }),
            map: map.into(),
            early,
            win_rates: w,
            episodes: 128,
        }
    }

    const GOOD: [f64; 10] = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.98, 0.8, 0.5, 0.1];

    #[test]
    fn a_graded_ladder_passes_every_check() {
        let mut ps: Vec<_> = (0..3).map(|_| policy("8m", false, GOOD)).collect();
        ps.push(policy(
            "8m",
            true,
            [0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.05, 0.0, 0.0],
        ));
        let checks = grade(&ps);
        assert!(checks.iter().all(|c| c.passed), "{checks:#?}");
        assert_eq!(checks.len(), 4 + 1 + 4);
    }

    #[test]
    fn each_failure_is_named() {
        let failed = |ps: &[GradedPolicy]| -> Vec<String> {
            grade(ps)
                .into_iter()
                .filter(|c| !c.passed)
                .map(|c| c.what)
                .collect()
        };
        // Two masters only, and a cliff from 7 to 8.
        let cliff = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.98, 0.1, 0.0, 0.0];
        let f = failed(&[policy("5m", false, cliff), policy("5m", false, cliff)]);
        assert_eq!(f.len(), 3, "{f:?}");
        assert!(f[0].contains("at least 3"));
        assert!(
            f[1].contains("falls step by step"),
            "flat at 0 from 9 to 10"
        );
        assert!(f[2].contains("drops more than"));
        // The median at 10 too high.
        let flat = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.99, 0.9, 0.7, 0.5];
        let f = failed(&vec![policy("8m", false, flat); 3]);
        assert_eq!(f, ["8m: the masters' median at level 10 is at most 0.2"]);
        // An early policy with too little to gain at level 3.
        let early = [0.9, 0.8, 0.55, 0.5, 0.4, 0.3, 0.3, 0.0, 0.0, 0.0];
        let mut ps = vec![policy("8m", false, GOOD); 3];
        ps.push(policy("8m", true, early));
        let f = failed(&ps);
        assert_eq!(
            f,
            ["8m-early (early): each of levels 1-3 at least 0.3 above 7"]
        );
        // An easier level harder than the next beyond noise (0.69 against 0.84 at 128).
        let mut w = GOOD;
        w[0] = 0.69;
        w[1] = 0.84;
        let f = failed(&[policy("x", true, w)]);
        assert!(f.iter().any(|c| c.contains("no level harder")), "{f:?}");
    }

    #[test]
    fn a_maps_summary_is_its_masters_median() {
        let mut ps = vec![
            policy("8m", false, GOOD),
            policy(
                "8m",
                false,
                [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.92, 0.6, 0.3, 0.2],
            ),
            policy(
                "8m",
                false,
                [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.95, 0.7, 0.2, 0.0],
            ),
            policy("8m", false, [1.0; 10]),
        ];
        ps[3].win_rates[6] = 0.5;
        ps.push(policy("2s3z", false, [0.5; 10]));
        let s = map_summaries(&ps);
        assert_eq!(
            s.iter().map(|m| m.map.as_str()).collect::<Vec<_>>(),
            ["2s3z", "8m"]
        );
        assert_eq!(
            (s[0].masters, s[0].listed, s[0].median_7_to_10),
            (0, 1, None)
        );
        assert_eq!((s[1].masters, s[1].listed), (3, 4));
        assert_eq!(s[1].median_7_to_10, Some([0.95, 0.7, 0.3, 0.1]));
        assert!((s[1].largest_drop.unwrap() - 0.4).abs() < 1e-12);
    }

    #[test]
    fn noise_is_binomial() {
        // 0.89 against 0.94 at 128 episodes each is noise; 0.69 against 0.84 is not.
        assert!(!harder_beyond_noise(0.89, 0.94, 128));
        assert!(harder_beyond_noise(0.69, 0.84, 128));
        assert!(!harder_beyond_noise(0.69, 0.84, 16));
        // A drift over several small steps shows among all pairs.
        let p = policy(
            "8m",
            false,
            [0.86, 0.88, 0.89, 0.89, 0.94, 0.98, 0.97, 0.97, 0.84, 0.56],
        );
        assert!(
            grade(std::slice::from_ref(&p))
                .iter()
                .any(|c| c.what.contains("no level harder") && c.passed)
        );
        assert!(drifts(&p).contains(&(1, 6)), "{:?}", drifts(&p));
    }
}
