//! Calibration of the difficulty ladder: scripted agents against every level.

use super::difficulty::Difficulty;
use super::maps::MapSpec;
use super::policy::{HeuristicPolicy, random_actions};
use super::sim::{Env, EnvConfig};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ScriptedPolicy {
    /// SMAC's heuristic: nearest enemy, keep it, Medivacs heal the nearest hurt ally.
    Heuristic,
    Random,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LevelResult {
    pub level: u8,
    pub name: &'static str,
    pub policy: ScriptedPolicy,
    pub episodes: usize,
    pub wins: usize,
    pub win_rate: f64,
    /// Wilson 95% interval of the win rate.
    pub win_low: f64,
    pub win_high: f64,
    pub mean_return: f64,
    /// Half-width of the 95% normal interval of the mean return.
    pub return_ci: f64,
    pub mean_length: f64,
}

/// Wilson score interval at z = 1.96.
pub fn wilson(wins: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let (z, n_f) = (1.96f64, n as f64);
    let p = wins as f64 / n_f;
    let denom = 1.0 + z * z / n_f;
    let centre = (p + z * z / (2.0 * n_f)) / denom;
    let half = z * (p * (1.0 - p) / n_f + z * z / (4.0 * n_f * n_f)).sqrt() / denom;
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// Episode seeds shared by every level (common random numbers make the levels'
/// differences less noisy than independent draws would).
fn episode_seed(seed: u64, episode: usize) -> u64 {
    seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (episode as u64).wrapping_mul(0xD1B5_4A32_D192_ED03)
}

/// Play `episodes` episodes at `level` with `policy`.
pub fn run_level(
    map: &MapSpec,
    cfg: &EnvConfig,
    level: Difficulty,
    policy: ScriptedPolicy,
    episodes: usize,
    seed: u64,
) -> LevelResult {
    let mut env = Env::new(map.clone(), cfg.clone());
    env.set_difficulty(level);
    let na = env.n_agents();
    let mut heuristic = HeuristicPolicy::new(na);
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5EED);
    let mut actions = vec![0usize; na];
    let (mut wins, mut returns, mut lengths) = (0usize, Vec::with_capacity(episodes), 0u64);
    for ep in 0..episodes {
        env.reset(episode_seed(seed, ep));
        heuristic.reset();
        let mut ret = 0.0f64;
        loop {
            match policy {
                ScriptedPolicy::Heuristic => heuristic.act(&env, &mut actions),
                ScriptedPolicy::Random => random_actions(&env, &mut rng, &mut actions),
            }
            let r = env
                .step(&actions)
                .expect("scripted policies only pick available actions");
            ret += r.reward as f64;
            if r.done() {
                wins += usize::from(r.battle_won);
                lengths += r.episode_step as u64;
                break;
            }
        }
        returns.push(ret);
    }
    let n = episodes.max(1) as f64;
    let mean = returns.iter().sum::<f64>() / n;
    let var = returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    let (lo, hi) = wilson(wins, episodes);
    LevelResult {
        level: level.level(),
        name: level.name(),
        policy,
        episodes,
        wins,
        win_rate: wins as f64 / n,
        win_low: lo,
        win_high: hi,
        mean_return: mean,
        return_ci: 1.96 * (var / n).sqrt(),
        mean_length: lengths as f64 / n,
    }
}

/// Whether win rates fall with the level within binomial noise: each level may exceed
/// an earlier one by at most `z` standard errors of the difference.
pub fn non_increasing_within_noise(results: &[LevelResult], z: f64) -> Result<(), String> {
    for (i, a) in results.iter().enumerate() {
        for b in &results[i + 1..] {
            let p = (a.win_rate + b.win_rate) / 2.0;
            let se = (p * (1.0 - p) * (1.0 / a.episodes as f64 + 1.0 / b.episodes as f64)).sqrt();
            if b.win_rate > a.win_rate + z * se.max(1e-9) {
                return Err(format!(
                    "level {} wins {:.3} but the easier level {} wins only {:.3}",
                    b.level, b.win_rate, a.level, a.win_rate
                ));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_matches_hand_numbers() {
        // 8/10: centre (0.8 + 0.19208)/1.38416 = 0.71676, half 0.22400 (hand-computed).
        let (lo, hi) = wilson(8, 10);
        assert!((lo - 0.4902).abs() < 1e-3, "{lo}");
        assert!((hi - 0.9433).abs() < 1e-3, "{hi}");
        assert_eq!(wilson(0, 0), (0.0, 1.0));
    }

    fn fake(level: u8, win_rate: f64, episodes: usize) -> LevelResult {
        LevelResult {
            level,
            name: "",
            policy: ScriptedPolicy::Heuristic,
            episodes,
            wins: (win_rate * episodes as f64) as usize,
            win_rate,
            win_low: 0.0,
            win_high: 1.0,
            mean_return: 0.0,
            return_ci: 0.0,
            mean_length: 0.0,
        }
    }

    #[test]
    fn monotonicity_check_allows_noise_but_not_inversions() {
        let ok = [fake(1, 0.9, 200), fake(2, 0.92, 200), fake(3, 0.5, 200)];
        assert!(non_increasing_within_noise(&ok, 2.0).is_ok());
        let bad = [fake(1, 0.5, 200), fake(2, 0.8, 200)];
        assert!(non_increasing_within_noise(&bad, 2.0).is_err());
    }
}
