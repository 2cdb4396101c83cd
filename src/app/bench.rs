//! `clmarl bench ...`: benchmarks that print figures (never pass/fail on speed).

use super::cli::BenchArenaArgs;
use crate::arena::policy::random_actions;
use crate::arena::{Env, EnvConfig, map_by_name};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::process::ExitCode;
use std::time::Instant;

#[derive(Serialize)]
struct ArenaFigure {
    map: String,
    steps: u64,
    episodes: u64,
    seconds: f64,
    steps_per_second: f64,
}

/// Random valid actions; obs, state and available actions are computed every step (the
/// environment does it in `step`), single-threaded.
fn bench_map(name: &str, seconds: f64) -> anyhow::Result<ArenaFigure> {
    let mut env = Env::new(map_by_name(name)?, EnvConfig::default());
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut actions = vec![0usize; env.n_agents()];
    let (mut steps, mut episodes, mut checksum) = (0u64, 0u64, 0.0f32);
    let start = Instant::now();
    while start.elapsed().as_secs_f64() < seconds {
        for _ in 0..256 {
            random_actions(&env, &mut rng, &mut actions);
            let r = env.step(&actions)?;
            checksum += env.obs()[0] + env.state()[0];
            steps += 1;
            if r.done() {
                episodes += 1;
                env.reset(episodes);
            }
        }
    }
    std::hint::black_box(checksum);
    let secs = start.elapsed().as_secs_f64();
    Ok(ArenaFigure {
        map: name.to_string(),
        steps,
        episodes,
        seconds: secs,
        steps_per_second: steps as f64 / secs,
    })
}

pub fn arena(args: &BenchArenaArgs) -> anyhow::Result<ExitCode> {
    let maps: Vec<String> = if args.maps.is_empty() {
        ["3m", "2s3z", "MMM2", "27m_vs_30m", "2c_vs_64zg"]
            .map(String::from)
            .to_vec()
    } else {
        args.maps.clone()
    };
    let mut figures = vec![];
    for m in &maps {
        let f = bench_map(m, args.seconds)?;
        if !args.json {
            println!(
                "{:<12} {:>12.0} env steps/s  ({} steps, {} episodes, {:.1} s)",
                f.map, f.steps_per_second, f.steps, f.episodes, f.seconds
            );
        }
        figures.push(f);
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&figures)?);
    }
    Ok(ExitCode::SUCCESS)
}
