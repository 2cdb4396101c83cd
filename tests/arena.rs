//! The arena's contract: SMAC's shapes, reward, episode ends, determinism, errors, and a
//! difficulty ladder that really gets harder.

use clmarl::arena::Ladder;
use clmarl::arena::calibrate::{ScriptedPolicy, non_increasing_within_noise, run_level};
use clmarl::arena::policy::{HeuristicPolicy, random_actions};
use clmarl::arena::sim::{Event, StartPositions};
use clmarl::arena::{ActionError, Difficulty, Env, EnvConfig, map_by_name};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn env(name: &str) -> Env {
    Env::new(map_by_name(name).unwrap(), EnvConfig::default())
}

#[test]
fn env_info_has_smac_shapes() {
    let table = [
        ("3m", 30, 48, 9),
        ("8m", 80, 168, 14),
        ("2s3z", 80, 120, 11),
        ("5m_vs_6m", 55, 98, 12),
        ("MMM2", 176, 322, 18),
        ("3s5z_vs_3s6z", 136, 230, 15),
        ("27m_vs_30m", 285, 1170, 36),
    ];
    for (name, obs, state, nact) in table {
        let e = env(name);
        let i = e.info();
        assert_eq!(
            (i.obs_shape, i.state_shape, i.n_actions),
            (obs, state, nact),
            "{name}"
        );
        assert_eq!(e.obs().len(), i.n_agents * obs);
        assert_eq!(e.state().len(), state);
        assert_eq!(e.avail_actions().len(), i.n_agents * nact);
    }
}

/// Play one episode with the heuristic; return (rewards, final step result).
fn play(e: &mut Env, seed: u64) -> (Vec<f32>, clmarl::arena::StepResult, Vec<f32>) {
    e.reset(seed);
    let mut h = HeuristicPolicy::new(e.n_agents());
    let mut actions = vec![0; e.n_agents()];
    let mut rewards = vec![];
    let mut trace = vec![];
    loop {
        h.act(e, &mut actions);
        let r = e.step(&actions).unwrap();
        rewards.push(r.reward);
        trace.extend_from_slice(e.state());
        trace.extend_from_slice(e.obs());
        if r.done() {
            return (rewards, r, trace);
        }
    }
}

#[test]
fn same_seed_same_actions_give_identical_trajectories() {
    for name in ["3m", "MMM2", "2s3z", "protoss_5_vs_5"] {
        let (mut a, mut b) = (env(name), env(name));
        let (ra, _, ta) = play(&mut a, 42);
        let (rb, _, tb) = play(&mut b, 42);
        assert_eq!(ra, rb, "{name}");
        assert!(
            ta.iter().zip(&tb).all(|(x, y)| x.to_bits() == y.to_bits()),
            "{name}"
        );
        let (rc, _, _) = play(&mut a, 43);
        assert_ne!(ra, rc, "different seeds should differ on {name}");
    }
}

#[test]
fn a_won_episode_returns_twenty_and_terminates() {
    let mut e = env("3m");
    e.set_difficulty(Difficulty::new(1).unwrap());
    let mut won = 0;
    for seed in 0..20 {
        let (rewards, last, _) = play(&mut e, seed);
        let total: f32 = rewards.iter().sum();
        if last.battle_won {
            won += 1;
            assert!(last.terminated && !last.truncated);
            // Every enemy hit point, 10 per kill and 200 for the win, scaled to 20.
            assert!((total - 20.0).abs() < 1e-3, "won with return {total}");
        } else {
            assert!(total < 20.0);
        }
        assert!(rewards.iter().all(|&r| r >= 0.0), "reward_only_positive");
    }
    assert!(
        won >= 15,
        "the heuristic should beat level 1 on 3m, won {won}/20"
    );
}

#[test]
fn the_episode_limit_truncates_without_terminating() {
    let cfg = EnvConfig {
        episode_limit: Some(3),
        ..EnvConfig::default()
    };
    let mut e = Env::new(map_by_name("3m").unwrap(), cfg);
    let stop = vec![1; 3];
    for step in 1..=3 {
        let r = e.step(&stop).unwrap();
        assert_eq!(r.episode_step, step);
        assert_eq!(r.truncated, step == 3);
        assert!(!r.terminated && !r.battle_won);
    }
    assert_eq!(
        e.step(&stop).unwrap_err(),
        ActionError::EpisodeOver { step: 3 }
    );
}

#[test]
fn unavailable_actions_are_errors_naming_agent_action_step() {
    let mut e = env("3m");
    // At the start every enemy is 14 units away: attacking enemy 0 is unavailable.
    let err = e.step(&[1, 6, 1]).unwrap_err();
    assert_eq!(
        err,
        ActionError::Unavailable {
            agent: 1,
            action: 6,
            step: 0
        }
    );
    let text = err.to_string();
    assert!(text.contains("agent 1") && text.contains("action 6") && text.contains("step 0"));
    // No-op is only for the dead.
    assert!(matches!(
        e.step(&[0, 1, 1]),
        Err(ActionError::Unavailable { action: 0, .. })
    ));
    assert!(matches!(
        e.step(&[1, 1]),
        Err(ActionError::WrongCount {
            expected: 3,
            got: 2
        })
    ));
}

#[test]
fn dead_agents_can_only_noop_and_observe_zeros() {
    let mut e = env("3m");
    e.set_difficulty(Difficulty::MAX);
    e.reset(3);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut actions = vec![0; 3];
    let mut saw_dead = false;
    loop {
        random_actions(&e, &mut rng, &mut actions);
        let r = e.step(&actions).unwrap();
        for a in 0..3 {
            if !e.units()[a].alive() {
                saw_dead = true;
                assert_eq!(e.agent_avail(a), &[1, 0, 0, 0, 0, 0, 0, 0, 0]);
                assert!(e.agent_obs(a).iter().all(|&v| v == 0.0));
            }
        }
        if r.done() {
            break;
        }
    }
    assert!(saw_dead, "random agents die against level 10");
}

#[test]
fn stat_bonuses_apply_at_nine_and_ten_of_v1() {
    let map = map_by_name("3m").unwrap();
    for (ladder, bonus) in [
        (Ladder::V1, [1.0, 1.1, 1.25]),
        (Ladder::V3, [1.0; 3]),
        (Ladder::V4, [1.0; 3]),
        (Ladder::V5, [1.0; 3]),
        (Ladder::V6, [1.0; 3]),
        (Ladder::V7, [1.0; 3]),
        (Ladder::V8, [1.0; 3]),
        (Ladder::V10, [1.0; 3]),
        (Ladder::V13, [1.0; 3]),
    ] {
        let cfg = EnvConfig {
            ladder,
            ..EnvConfig::default()
        };
        let mut e = Env::new(map.clone(), cfg);
        for (level, b) in [7, 9, 10].into_iter().zip(bonus) {
            e.set_difficulty(Difficulty::new(level).unwrap());
            e.reset(0);
            let enemy = &e.units()[3];
            assert!(
                (enemy.health_max - 45.0 * b).abs() < 1e-4,
                "{ladder} {level}"
            );
            assert_eq!(e.units()[0].health_max, 45.0, "agents are never buffed");
        }
    }
}

#[test]
fn medivacs_heal_and_splash_happens() {
    let mut e = env("MMM2");
    e.set_difficulty(Difficulty::new(1).unwrap());
    let mut heals = 0;
    e.reset(1);
    let mut h = HeuristicPolicy::new(e.n_agents());
    let mut actions = vec![0; e.n_agents()];
    loop {
        h.act(&e, &mut actions);
        let r = e.step(&actions).unwrap();
        heals += e
            .events()
            .iter()
            .filter(|ev| matches!(ev, Event::Heal { from: 9, .. }))
            .count();
        if r.done() {
            break;
        }
    }
    assert!(heals > 0, "the agents' Medivac (agent 9) heals");
    let mut e = env("2c_vs_64zg");
    e.reset(0);
    let mut h = HeuristicPolicy::new(2);
    let mut actions = vec![0; 2];
    let mut splashes = 0;
    for _ in 0..60 {
        h.act(&e, &mut actions);
        let r = e.step(&actions).unwrap();
        splashes += e
            .events()
            .iter()
            .filter(|ev| matches!(ev, Event::Splash { .. }))
            .count();
        if r.done() {
            break;
        }
    }
    assert!(splashes > 0, "colossi splash");
}

#[test]
fn smacv2_generated_teams_and_random_starts() {
    let cfg = EnvConfig {
        start_positions: StartPositions::SurroundedAndReflect,
        ..EnvConfig::default()
    };
    let mut e = Env::new(map_by_name("protoss_10_vs_11").unwrap(), cfg);
    let mut teams = std::collections::BTreeSet::new();
    let mut starts = std::collections::BTreeSet::new();
    for seed in 0..30 {
        e.reset(seed);
        let info = e.info();
        assert_eq!(
            (info.n_agents, info.n_enemies, info.n_actions),
            (10, 11, 17)
        );
        teams.insert(format!("{:?}", info.ally_types));
        starts.insert((e.units()[0].x * 10.0) as i32);
        // The enemy team copies the allies' types (plus one extra draw).
        for kind in &info.ally_types {
            let count =
                |v: &[clmarl::arena::units::UnitKind]| v.iter().filter(|k| *k == kind).count();
            assert!(count(&info.enemy_types) >= count(&info.ally_types));
        }
    }
    assert!(teams.len() > 5, "unit types are drawn per episode");
    assert!(starts.len() > 10, "start positions are random");
}

#[test]
fn difficulty_ladder_is_monotone_on_two_maps() {
    for (name, ladder) in [
        ("3m", Ladder::V1),
        ("2s3z", Ladder::V1),
        ("3m", Ladder::V2),
        ("2s3z", Ladder::V2),
        ("3m", Ladder::V3),
        ("2s3z", Ladder::V3),
        ("3m", Ladder::V4),
        ("2s3z", Ladder::V4),
        ("3m", Ladder::V5),
        ("2s3z", Ladder::V5),
        ("3m", Ladder::V6),
        ("2s3z", Ladder::V6),
        ("3m", Ladder::V7),
        ("2s3z", Ladder::V7),
        ("3m", Ladder::V8),
        ("2s3z", Ladder::V8),
        ("2s3z", Ladder::V10),
        ("2s3z", Ladder::V13),
        ("3m", Ladder::V13),
    ] {
        let map = map_by_name(name).unwrap();
        // Each ladder on the mechanics it was graded on.
        let cfg = EnvConfig {
            ladder,
            mechanics: ladder.graded_on(),
            ..EnvConfig::default()
        };
        let results: Vec<_> = Difficulty::all()
            .map(|d| run_level(&map, &cfg, d, ScriptedPolicy::Heuristic, 400, 7))
            .collect();
        let rates: Vec<f64> = results.iter().map(|r| r.win_rate).collect();
        non_increasing_within_noise(&results, 2.5)
            .unwrap_or_else(|e| panic!("{name} {ladder}: {e} {rates:?}"));
        assert!(
            rates[0] >= 0.8,
            "{name} {ladder}: level 1 win rate {}",
            rates[0]
        );
        assert!(
            rates[9] <= 0.2,
            "{name} {ladder}: level 10 win rate {}",
            rates[9]
        );
        // A real spread, not noise around one value.
        assert!(rates[0] - rates[9] >= 0.6, "{name} {ladder}: {rates:?}");
        let random = run_level(&map, &cfg, Difficulty::TEST, ScriptedPolicy::Random, 100, 7);
        assert!(random.win_rate < results[6].win_rate.max(0.01));
    }
}

/// SMACv2 as SMACv2 runs it: its scenarios default to its observation and starts, a
/// classic map takes both with one switch, and every SMACv2 option refines them.
#[test]
fn smacv2_settings_from_the_command_line() {
    use clap::Parser;
    use clmarl::app::cli::{Cli, Command as Cmd};
    use clmarl::arena::features_v2::{Smacv2Obs, Smacv2Setting};
    let resolve = |args: &[&str]| {
        let mut all = vec!["clmarl", "train", "--method", "qmix"];
        all.extend_from_slice(args);
        let Cmd::Train(t) = Cli::try_parse_from(all).unwrap().command else {
            panic!("not train")
        };
        clmarl::app::train_cmd::resolve_config(&t).map(|c| (c.env.smacv2, c.env.start_positions))
    };
    let on = Smacv2Setting::On(Smacv2Obs::default());
    let sr = StartPositions::SurroundedAndReflect;
    assert_eq!(resolve(&["--map", "terran_5_vs_5"]).unwrap(), (on, sr));
    assert_eq!(
        resolve(&["--map", "terran_5_vs_5", "--set", "env.smacv2=false"]).unwrap(),
        (Smacv2Setting::Off, StartPositions::Fixed)
    );
    let (v2, _) = resolve(&[
        "--map",
        "zerg_5_vs_5",
        "--set",
        "env.smacv2.prob_obs_enemy=0",
    ])
    .unwrap();
    assert_eq!(v2.options().unwrap().prob_obs_enemy, 0.0);
    assert_eq!(
        resolve(&["--map", "8m_vs_9m"]).unwrap(),
        (Smacv2Setting::Off, StartPositions::Fixed)
    );
    assert_eq!(
        resolve(&["--map", "8m_vs_9m", "--set", "env.smacv2=true"]).unwrap(),
        (on, sr)
    );
    assert_eq!(
        resolve(&[
            "--map",
            "8m_vs_9m",
            "--set",
            "env.smacv2=true",
            "--set",
            "env.start_positions=fixed"
        ])
        .unwrap(),
        (on, StartPositions::Fixed)
    );
    let err = format!(
        "{:#}",
        resolve(&[
            "--map",
            "terran_5_vs_5",
            "--set",
            "env.smacv2.prob_obs_enemy=2"
        ])
        .unwrap_err()
    );
    assert!(err.contains("env.smacv2.prob_obs_enemy = 2"), "{err}");
    let (v2, _) = resolve(&[
        "--map",
        "terran_5_vs_5",
        "--set",
        "env.smacv2.conic_fov=true",
    ])
    .unwrap();
    assert!(v2.options().unwrap().conic_fov);
    let err = format!(
        "{:#}",
        resolve(&["--map", "terran_5_vs_5", "--set", "env.smacv2.attack=true"]).unwrap_err()
    );
    assert!(
        err.contains("attack is not offered: the arena has no stochastic attack"),
        "{err}"
    );
}

/// SMACv2's shapes, its agents numbered by unit type, its field of view and its
/// spotting draws, each as SMACv2 gives them.
#[test]
fn smacv2_shapes_field_of_view_and_spotting() {
    use clmarl::arena::features_v2::{Smacv2Obs, Smacv2Setting, unit_id_rank};
    // SMACv2's get_env_info: protoss_5_vs_5 92/130/11, terran_10_vs_11 170/306/17.
    let cfg = EnvConfig {
        smacv2: Smacv2Setting::On(Smacv2Obs::default()),
        start_positions: StartPositions::SurroundedAndReflect,
        ..EnvConfig::default()
    };
    for (name, obs, state, nact) in [
        ("protoss_5_vs_5", 92, 130, 11),
        ("terran_10_vs_11", 170, 306, 17),
    ] {
        let mut e = Env::new(map_by_name(name).unwrap(), cfg.clone());
        let i = e.info();
        assert_eq!(
            (i.obs_shape, i.state_shape, i.n_actions),
            (obs, state, nact),
            "{name}"
        );
        for seed in 0..20 {
            e.reset(seed);
            let ranks: Vec<usize> = e.units()[..i.n_agents]
                .iter()
                .map(|u| unit_id_rank(u.kind))
                .collect();
            assert!(
                ranks.windows(2).all(|w| w[0] <= w[1]),
                "{name}: agents by unit id {ranks:?}"
            );
        }
    }
    // SMACv2's field of view: 12 turning actions before the attacks; one turns agent 0's
    // cone to north, which its own features then read (before its 3 type bits).
    let cone = EnvConfig {
        smacv2: Smacv2Setting::On(Smacv2Obs {
            conic_fov: true,
            ..Smacv2Obs::default()
        }),
        ..cfg.clone()
    };
    let mut e = Env::new(map_by_name("terran_5_vs_5").unwrap(), cone);
    e.reset(1);
    assert_eq!((e.info().n_actions, e.info().obs_shape), (23, 84));
    assert!(e.agent_avail(0)[6..18].iter().all(|&a| a == 1));
    let mut turn = vec![1; 5];
    turn[0] = 6 + 3;
    e.step(&turn).unwrap();
    let o = e.agent_obs(0);
    let fov = &o[o.len() - 5..o.len() - 3];
    assert!(
        fov[0].abs() < 1e-6 && (fov[1] - 1.0).abs() < 1e-6,
        "{fov:?}"
    );
    // The same seed gives the same observations, spotting draws included.
    let zerg = EnvConfig {
        smacv2: Smacv2Setting::On(Smacv2Obs {
            prob_obs_enemy: 0.5,
            ..Smacv2Obs::default()
        }),
        ..cfg
    };
    let run = || {
        let mut e = Env::new(map_by_name("zerg_5_vs_5").unwrap(), zerg.clone());
        e.reset(3);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut seen = vec![];
        let mut a = vec![0; 5];
        for _ in 0..30 {
            random_actions(&e, &mut rng, &mut a);
            let r = e.step(&a).unwrap();
            seen.extend_from_slice(e.obs());
            if r.done() {
                break;
            }
        }
        seen
    };
    assert_eq!(run(), run());
}

/// The arena's SMACv2 teams and starts have the statistics of SMACv2's own generators
/// (tests/data/smacv2_distributions.json, from its distributions.py): unit-type
/// frequencies, the exception rule (no team, nor an extra-enemy team, of exception types
/// only), the start modes, where the units start, and enemies filling SMACv2's groups in
/// order (consecutive enemies share a quadrant as often as SMACv2's multinomial groups).
#[test]
fn smacv2_teams_and_starts_match_smacv2s_generators() {
    use clmarl::arena::features_v2::{Smacv2Obs, Smacv2Setting};
    let text = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/data/smacv2_distributions.json"),
    )
    .unwrap();
    let file: serde_json::Value = serde_json::from_str(&text).unwrap();
    let cfg = EnvConfig {
        smacv2: Smacv2Setting::On(Smacv2Obs::default()),
        start_positions: StartPositions::SurroundedAndReflect,
        ..EnvConfig::default()
    };
    let draws = 3000;
    for (name, want) in file["scenarios"].as_object().unwrap() {
        let mut e = Env::new(map_by_name(name).unwrap(), cfg.clone());
        let (n, m) = (e.info().n_agents, e.info().n_enemies);
        let mut ally_types = std::collections::BTreeMap::<String, f64>::new();
        let mut extra_types = std::collections::BTreeMap::<String, f64>::new();
        let (mut surrounded, mut dist, mut quads, mut same, mut pairs) =
            (0.0, vec![], [0.0; 4], 0.0, 0.0);
        let (mut ax, mut ay, mut ex) = (vec![], vec![], vec![]);
        for seed in 0..draws {
            e.reset(seed);
            let units = e.units();
            let kind = |u: &clmarl::arena::world::Unit| format!("{:?}", u.kind).to_lowercase();
            for u in &units[..n] {
                *ally_types.entry(kind(u)).or_default() += 1.0 / (draws * n as u64) as f64;
            }
            for u in &units[n + n.min(m)..] {
                *extra_types.entry(kind(u)).or_default() += 1.0 / (draws * (m - n) as u64) as f64;
            }
            let is_surrounded = units[..n].iter().all(|u| (12.0..=20.0).contains(&u.x));
            if is_surrounded {
                surrounded += 1.0 / draws as f64;
                let q: Vec<usize> = units[n..]
                    .iter()
                    .map(|u| usize::from(u.x >= 16.0) * 2 + usize::from(u.y >= 16.0))
                    .collect();
                for (u, &qi) in units[n..].iter().zip(&q) {
                    dist.push(((u.x - 16.0).hypot(u.y - 16.0)) as f64);
                    quads[qi] += 1.0;
                }
                same += q.windows(2).filter(|w| w[0] == w[1]).count() as f64;
                pairs += (m - 1) as f64;
            } else {
                ax.extend(units[..n].iter().map(|u| u.x as f64));
                ay.extend(units[..n].iter().map(|u| u.y as f64));
                ex.extend(units[n..n + n.min(m)].iter().map(|u| u.x as f64));
            }
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let std = |v: &[f64]| {
            let mu = mean(v);
            (v.iter().map(|x| (x - mu).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
        };
        let close = |what: &str, got: f64, tol: f64| {
            let w = want[what].as_f64().unwrap();
            assert!(
                (got - w).abs() <= tol,
                "{name} {what}: arena {got:.4}, SMACv2 {w:.4}"
            );
        };
        for (k, w) in want["ally_type_freq"].as_object().unwrap() {
            let got = ally_types.get(k).copied().unwrap_or(0.0);
            assert!(
                (got - w.as_f64().unwrap()).abs() < 0.02,
                "{name} ally {k}: {got}"
            );
        }
        if let Some(extra) = want["extra_enemy_type_freq"].as_object() {
            for (k, w) in extra {
                let (got, w) = (
                    extra_types.get(k).copied().unwrap_or(0.0),
                    w.as_f64().unwrap(),
                );
                assert!(
                    (got - w).abs() < 0.035,
                    "{name} extra enemy {k}: {got} vs {w}"
                );
                if w == 0.0 {
                    assert_eq!(
                        got, 0.0,
                        "{name}: a lone extra enemy is never an exception type"
                    );
                }
            }
        }
        close("surrounded_freq", surrounded, 0.035);
        close("surrounded_enemy_centre_distance_mean", mean(&dist), 0.6);
        close("surrounded_enemy_centre_distance_std", std(&dist), 0.6);
        let total: f64 = quads.iter().sum();
        for (q, w) in want["surrounded_enemy_quadrant_freq"]
            .as_array()
            .unwrap()
            .iter()
            .enumerate()
        {
            assert!(
                (quads[q] / total - w.as_f64().unwrap()).abs() < 0.03,
                "{name} quadrant {q}"
            );
        }
        close("surrounded_consecutive_same_quadrant", same / pairs, 0.04);
        close("reflect_ally_x_mean", mean(&ax), 0.3);
        close("reflect_ally_x_std", std(&ax), 0.3);
        close("reflect_ally_y_mean", mean(&ay), 0.4);
        close("reflect_ally_y_std", std(&ay), 0.4);
        close("reflect_enemy_x_mean", mean(&ex), 0.3);
    }
}
