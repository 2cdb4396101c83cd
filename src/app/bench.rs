//! `clmarl bench ...`: benchmarks that print figures (never pass/fail on speed).

use crate::arena::policy::random_actions;
use crate::arena::{Env, EnvConfig, map_by_name};
use crate::train::learn::synthetic::synthetic_buffer;
use clap::{Args, Subcommand};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::process::ExitCode;
use std::time::Instant;

#[derive(Debug, Subcommand)]
pub enum BenchWhat {
    /// Env steps per second with obs, state and available actions every step.
    Arena(BenchArenaArgs),
    /// Milliseconds per QMIX (and CGRPA) training step and acting latency.
    Learner(BenchLearnerArgs),
    /// Wall-time cost of recording one evaluation battle per cycle, and file sizes.
    Telemetry(BenchTelemetryArgs),
    /// The agent kernel's matrix products: the project's GEMM (its register-blocked
    /// AVX-512 / AVX2 path where it takes the shape) against matrixmultiply's packed sgemm
    /// and libtorch's addmm (MKL), one thread, microseconds and GFLOP/s per shape.
    Gemm(BenchGemmArgs),
    /// What watching costs a run: env steps per second plain, and with --serve while an
    /// attached dashboard and a stream reader follow it.
    Serve(super::bench_serve::BenchServeArgs),
}

#[derive(Debug, Args)]
pub struct BenchGemmArgs {
    /// Seconds of repetitions per shape and path.
    #[arg(long, default_value_t = 0.5)]
    pub seconds: f64,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct BenchTelemetryArgs {
    /// Env steps of each 3m run (MMM2 runs a fifth as many); 10 evaluation cycles each.
    #[arg(long, default_value_t = 20_000)]
    pub steps: u64,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct BenchLearnerArgs {
    /// Map shapes (default: 3m, 5m_vs_6m, MMM2).
    #[arg(long, value_delimiter = ',')]
    pub maps: Vec<String>,
    /// Methods to time on the same batches.
    #[arg(long, value_delimiter = ',', default_value = "qmix,qmix+cgrpa")]
    pub methods: Vec<String>,
    /// Timed training steps per map and method (the figure is their median).
    #[arg(long, default_value_t = 20)]
    pub steps: usize,
    /// Rounds over all maps and methods in turn; each figure keeps its fastest round.
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
    #[arg(long)]
    pub json: bool,
    /// Run every figure in this process (by default each runs in a child process, so
    /// that its peak memory is its own).
    #[arg(long)]
    pub in_process: bool,
    /// Threads of a training step (the config's `learner_threads`: 2 splits the batch).
    #[arg(long, default_value_t = 2)]
    pub learner_threads: usize,
    /// Env steps of the whole-run figure (a real training run of QMIX at level 7, with
    /// its evaluations); 0 skips it.
    #[arg(long, default_value_t = 20_000)]
    pub run_steps: u64,
    /// Time libtorch's composed ops and autograd (the reference) instead of the fused CPU
    /// kernels for the agent network and CGRPA (the config's `fused_kernels = false`).
    #[arg(long)]
    pub unfused: bool,
    /// Time libtorch's ops and the fused kernels side by side in this run (each map and
    /// method both ways), with the ratios; figures from different machines are read as
    /// such ratios.
    #[arg(long, conflicts_with = "unfused")]
    pub compare: bool,
    /// Run the fused agent kernel on the batch padded to its longest episode instead of
    /// each episode's own steps (the config's `packed_sequences = false`); with
    /// full-length episodes only the whole-run and `--played` figures change.
    #[arg(long)]
    pub padded: bool,
    /// Time the training steps on batches of episodes played in the arena (an untrained
    /// network, epsilon 1, level 7: ragged lengths, dead agents, the actions really
    /// available) instead of full-length synthetic episodes with every agent alive and
    /// every action available (the worst case for the counterfactual baseline).
    #[arg(long)]
    pub played: bool,
    /// Where the learner runs: cpu (the fused kernels), or cuda[:N] (libtorch's ops on
    /// GPU N; the figure then times the step with the GPU synchronised).
    #[arg(long, default_value = "cpu")]
    pub device: crate::train::config::device::DeviceSpec,
}

#[derive(Debug, Args)]
pub struct BenchArenaArgs {
    /// Maps to run (default: 3m, 2s3z, MMM2, 27m_vs_30m, 2c_vs_64zg).
    #[arg(long, value_delimiter = ',')]
    pub maps: Vec<String>,
    /// Seconds per map.
    #[arg(long, default_value_t = 3.0)]
    pub seconds: f64,
    #[arg(long)]
    pub json: bool,
}

/// Print each figure as a line, or all of them as JSON.
fn emit<T: Serialize>(
    figures: &[T],
    json: bool,
    line: impl Fn(&T) -> String,
) -> anyhow::Result<ExitCode> {
    if json {
        println!("{}", serde_json::to_string_pretty(figures)?);
    } else {
        for f in figures {
            println!("{}", line(f));
        }
    }
    Ok(ExitCode::SUCCESS)
}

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
    let figures = maps
        .iter()
        .map(|m| bench_map(m, args.seconds))
        .collect::<anyhow::Result<Vec<_>>>()?;
    emit(&figures, args.json, |f| {
        format!(
            "{:<12} {:>12.0} env steps/s  ({} steps, {} episodes, {:.1} s)",
            f.map, f.steps_per_second, f.steps, f.episodes, f.seconds
        )
    })
}

#[derive(Debug, Serialize, serde::Deserialize)]
struct LearnerFigure {
    map: String,
    variant: String,
    batch: usize,
    episode_len: usize,
    /// Mean length of the timed batches (each is cut to its longest episode).
    batch_len: f64,
    /// "synthetic" (full-length, all alive, all actions available) or "played".
    batches: String,
    ms_per_train_step: f64,
    acting_us_per_env_step: f64,
    /// Peak resident memory of the whole process (libtorch, buffer, networks), MB.
    peak_rss_mb: f64,
    /// Peak growth of resident memory during the training steps over what the process
    /// held before the first one: what a training step itself needs, MB.
    step_peak_mb: f64,
    learner_threads: usize,
    /// "fused" (the CPU kernels for the agent and CGRPA, on packed sequences),
    /// "fused-padded" (the same on the padded batch) or "unfused" (libtorch's ops).
    kernels: String,
    /// Where the learner ran (`cpu`, `cuda:N`).
    #[serde(default = "cpu_name")]
    device: String,
    /// The fused kernels' SIMD path (`train::kernels::simd`) and the CPU it ran on.
    #[serde(default)]
    simd: String,
    #[serde(default)]
    cpu: String,
    /// A real run of this method from scratch (acting, one training step per episode,
    /// evaluations every 10k steps): env steps per second, and the hours that rate gives
    /// for 2M env steps. Early episodes are short, so late-run rates differ.
    run_env_steps: u64,
    run_env_steps_per_s: Option<f64>,
    hours_per_2m_steps: Option<f64>,
    /// The replay buffer's heap at the end of that run (episodes at their own length), MB.
    #[serde(default)]
    run_buffer_mb: Option<f64>,
    /// The step's matrix products (`train::learn::arithmetic`) over the rows the timed
    /// batches ran, GFLOP; the project GEMM's best rate on this map's GRU products, one
    /// thread; and the time those products take at that rate on every learner thread at
    /// once: no implementation of the step runs faster here (CGRPA's own terms, which
    /// are not products, are not counted).
    #[serde(default)]
    step_gflop: f64,
    #[serde(default)]
    gemm_gflops_per_thread: f64,
    #[serde(default)]
    floor_ms: f64,
    /// One core's multiply-add peak on the kernels' SIMD path (`kernels::peak`), and the
    /// step's products at that rate on every learner thread: the hard floor.
    #[serde(default)]
    fma_peak_gflops_per_thread: f64,
    #[serde(default)]
    peak_floor_ms: f64,
}

/// (VmRSS, VmHWM) in kB from the text of `/proc/self/status`.
pub fn parse_proc_status(text: &str) -> Option<(u64, u64)> {
    let field = |name: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|rest| rest.split_whitespace().next())
            .and_then(|v| v.parse::<u64>().ok())
    };
    Some((field("VmRSS:")?, field("VmHWM:")?))
}

fn memory_kb() -> (u64, u64) {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .as_deref()
        .and_then(parse_proc_status)
        .unwrap_or((0, 0))
}

/// A buffer of episodes played in the arena at level 7 by uniformly random available
/// actions (what an untrained learner's first batches hold).
pub fn played_buffer(
    map: &str,
    episodes: usize,
) -> anyhow::Result<(
    crate::train::learn::buffer::ReplayBuffer,
    crate::arena::EnvInfo,
)> {
    use crate::train::learn::buffer::{Episode, ReplayBuffer};
    use crate::train::run::runner::RandomPlay;
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut play = RandomPlay::new(map, &mut rng)?;
    let mut buf = ReplayBuffer::new(play.dims, episodes);
    for i in 0..episodes {
        let mut e = Episode::new(&play.dims, play.info.episode_limit as usize);
        play.episode(i as u64, &mut rng, Some(&mut e))?;
        buf.insert(e);
    }
    Ok((buf, play.info))
}

/// Env steps per second of a real training run (in a scratch run directory), and the
/// heap its replay buffer holds at the end (MB, reserved room included).
fn whole_run_rate(
    cfg: &crate::train::config::TrainConfig,
    steps: u64,
) -> anyhow::Result<(f64, f64)> {
    use crate::train::run::trainer::{RunOptions, Trainer};
    let dir = std::env::temp_dir().join(format!("clmarl-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut c = cfg.clone();
    c.t_max = steps;
    let mut t = Trainer::new(
        c,
        RunOptions {
            run_dir: dir.clone(),
            ..RunOptions::default()
        },
    )?;
    let start = Instant::now();
    t.run()?;
    let rate = t.metrics().last().map_or(0, |r| r.env_steps) as f64 / start.elapsed().as_secs_f64();
    let buffer_mb = t.buffer_reserved_bytes() as f64 / (1024.0 * 1024.0);
    let _ = std::fs::remove_dir_all(&dir);
    Ok((rate, buffer_mb))
}

fn bench_learner_map(
    map: &str,
    variant: &str,
    args: &BenchLearnerArgs,
    unfused: bool,
) -> anyhow::Result<LearnerFigure> {
    use crate::train::config::TrainConfig;
    use crate::train::learn::learner::Learner;
    use crate::train::run::runner::Actor;
    let (steps, learner_threads, run_steps) = (args.steps, args.learner_threads, args.run_steps);
    let mut cfg = TrainConfig::pymarl();
    cfg.apply_method(variant)?;
    cfg.map = map.to_string();
    cfg.learner_threads = learner_threads;
    cfg.fused_kernels = !unfused;
    cfg.packed_sequences = !args.padded;
    let (buf, info) = if args.played {
        played_buffer(map, 64)?
    } else {
        synthetic_buffer(map, 64)?
    };
    cfg.device = args.device;
    let device = crate::train::learn::device::open(args.device)?;
    let mut learner = Learner::new(&cfg.learner(), buf.dims, device);
    // A GPU step is timed to its end, not to the launch of its last kernel.
    let sync = || {
        if let tch::Device::Cuda(i) = device {
            tch::Cuda::synchronize(i as i64);
        }
    };
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut batches = vec![];
    for _ in 0..steps + 2 {
        batches.push(buf.batch(&buf.sample_indices(32, &mut rng)));
    }
    let mean_len = batches.iter().map(|b| b.t as f64).sum::<f64>() / batches.len() as f64;
    let packed = cfg.fused_kernels && cfg.packed_sequences;
    let arithmetic = timed_arithmetic(&cfg, &buf.dims, &batches[2..], packed);
    // glibc keeps freed memory in the heap (torch_env's mallopt), so the high-water
    // mark after the steps minus the resident size before them is the step's peak.
    let (rss_before, _) = memory_kb();
    for b in &batches[..2] {
        learner.train(b)?;
    }
    // The median step: on a shared machine a mean is pulled by whatever else ran.
    let mut step_ms = Vec::with_capacity(steps);
    for b in &batches[2..] {
        sync();
        let start = Instant::now();
        learner.train(b)?;
        sync();
        step_ms.push(start.elapsed().as_secs_f64() * 1000.0);
    }
    let ms = clmarl_core::stats::median(&step_ms);
    let (_, hwm) = memory_kb();
    // Acting: one forward of the agent network per env step for all agents.
    let mut env = Env::new(map_by_name(map)?, EnvConfig::default());
    let mut actor = Actor::new(buf.dims, cfg.rnn_hidden_dim);
    let n = 2000;
    let start = Instant::now();
    for i in 0..n {
        if i % 50 == 0 {
            env.reset(i as u64);
            actor.reset();
        }
        actor.act(&learner.agent, &env, 0.0, i % 50 == 0, &mut rng);
    }
    let acting = start.elapsed().as_secs_f64() * 1e6 / n as f64;
    let rows_per_step = 32usize.div_ceil(learner_threads.max(1)) * buf.dims.n_agents;
    let gemm_rate = gru_gemm_rate(
        rows_per_step,
        rows_per_step * (mean_len as usize + 1),
        cfg.rnn_hidden_dim as usize,
    );
    let fma_peak = crate::train::kernels::peak::active_peak_gflops(0.3);
    let (run_rate, run_buffer_mb) = if run_steps > 0 {
        let (rate, mb) = whole_run_rate(&cfg, run_steps)?;
        (Some(rate), Some(mb))
    } else {
        (None, None)
    };
    Ok(LearnerFigure {
        map: map.to_string(),
        variant: variant.to_string(),
        batch: 32,
        episode_len: info.episode_limit as usize,
        batch_len: mean_len,
        batches: if args.played { "played" } else { "synthetic" }.to_string(),
        ms_per_train_step: ms,
        acting_us_per_env_step: acting,
        peak_rss_mb: hwm as f64 / 1024.0,
        step_peak_mb: hwm.saturating_sub(rss_before) as f64 / 1024.0,
        learner_threads,
        device: args.device.to_string(),
        kernels: match (
            cfg.fused_kernels && device == tch::Device::Cpu,
            cfg.packed_sequences,
        ) {
            (false, _) => "unfused",
            (true, true) => "fused",
            (true, false) => "fused-padded",
        }
        .to_string(),
        simd: crate::train::kernels::simd::active().to_string(),
        cpu: crate::train::kernels::simd::cpu_model(),
        run_env_steps: run_steps,
        run_env_steps_per_s: run_rate,
        hours_per_2m_steps: run_rate.map(|r| 2e6 / r / 3600.0),
        run_buffer_mb,
        step_gflop: arithmetic.gflop(),
        gemm_gflops_per_thread: gemm_rate,
        floor_ms: arithmetic.floor_ms(gemm_rate, learner_threads),
        fma_peak_gflops_per_thread: fma_peak,
        peak_floor_ms: arithmetic.floor_ms(fma_peak, learner_threads),
    })
}

/// The mean arithmetic of the timed steps: the agent network over the cells each batch
/// computes (each episode's own steps and its bootstrap step when packed, all T + 1
/// otherwise), the mixer over all B x T states.
fn timed_arithmetic(
    cfg: &crate::train::config::TrainConfig,
    dims: &crate::train::learn::buffer::Dims,
    batches: &[crate::train::learn::buffer::Batch],
    packed: bool,
) -> crate::train::learn::arithmetic::StepArithmetic {
    use crate::train::config::MixerKind;
    use crate::train::learn::arithmetic::{QmixShape, StepArithmetic, StepShape};
    use crate::train::learn::arithmetic::{agent_products, step_arithmetic};
    let n = dims.n_agents;
    let qmix = (cfg.mixer == MixerKind::Qmix).then(|| QmixShape {
        state: dims.state,
        n_agents: n,
        embed: cfg.mixing_embed_dim as usize,
        hypernet_embed: (cfg.hypernet_layers >= 2).then_some(cfg.hypernet_embed as usize),
    });
    let agent = agent_products(
        dims.agent_input(),
        cfg.rnn_hidden_dim as usize,
        dims.n_actions,
    );
    // Arithmetic is linear in the rows, so the mean step is the rows' sum over the batches.
    let (mut agent_rows, mut mixer_rows) = (0, 0);
    for b in batches {
        let cells: usize = if packed {
            b.real_steps().iter().map(|l| l + 1).sum()
        } else {
            b.b * (b.t + 1)
        };
        agent_rows += cells * n;
        mixer_rows += b.b * b.t;
    }
    let all = step_arithmetic(&StepShape {
        agent_rows,
        mixer_rows,
        agent,
        qmix,
    });
    let k = batches.len().max(1) as f64;
    StepArithmetic {
        agent_macs: all.agent_macs / k,
        mixer_macs: all.mixer_macs / k,
    }
}

/// The project GEMM's best rate (GFLOP/s, one thread) on the GRU's products at this
/// map's sizes: one step's recurrent product and the input product over all steps.
fn gru_gemm_rate(rows_per_step: usize, rows_all_steps: usize, hidden: usize) -> f64 {
    use crate::train::kernels::gemm::gemm;
    let mut best = 0f64;
    for m in [rows_per_step, rows_all_steps] {
        let (k, n) = (hidden, 3 * hidden);
        let a: Vec<f32> = (0..m * k).map(|i| ((i % 17) as f32 - 8.0) / 8.0).collect();
        let b: Vec<f32> = (0..k * n).map(|i| ((i % 13) as f32 - 6.0) / 6.0).collect();
        let mut c = vec![0f32; m * n];
        let us = time_us(0.25, || {
            gemm((m, k, n), &a, (k, 1), &b, (n, 1), 0.0, &mut c, n)
        });
        best = best.max(2.0 * (m * k * n) as f64 / us / 1e3);
    }
    best
}

pub fn learner(args: &BenchLearnerArgs) -> anyhow::Result<ExitCode> {
    let maps: Vec<String> = if args.maps.is_empty() {
        ["3m", "5m_vs_6m", "MMM2"].map(String::from).to_vec()
    } else {
        args.maps.clone()
    };
    use crate::train::kernels::simd::{self, Simd};
    if !args.json {
        let aten = std::env::var("ATEN_CPU_CAPABILITY")
            .map(|c| format!(", libtorch capped at {c} (ATEN_CPU_CAPABILITY)"))
            .unwrap_or_default();
        println!(
            "CPU {}: fused kernels on the {} path (the CPU's widest: {}){aten}; GEMM: {}",
            simd::cpu_model(),
            simd::process(),
            Simd::detected(),
            crate::train::kernels::gemm::routes(simd::process())
        );
    }
    // --compare: libtorch's ops and the fused kernels, each (map, method) both ways.
    let kernels: Vec<bool> = if args.compare {
        vec![true, false]
    } else {
        vec![args.unfused]
    };
    // Rounds over all (map, method, kernels) in turn; each figure keeps its fastest
    // round, so that a slow spell of the machine cannot land on one of them only.
    let mut figs: Vec<LearnerFigure> = vec![];
    for round in 0..args.rounds.max(1) {
        for m in &maps {
            for v in &args.methods {
                for &unfused in &kernels {
                    let fig = if args.in_process {
                        bench_learner_map(m, v, args, unfused)?
                    } else {
                        learner_in_child(m, v, args, unfused)?
                    };
                    let same = |f: &&mut LearnerFigure| {
                        &f.map == m && &f.variant == v && f.kernels == fig.kernels
                    };
                    match figs.iter_mut().find(same) {
                        Some(best) if round > 0 => {
                            if fig.ms_per_train_step < best.ms_per_train_step {
                                *best = fig;
                            }
                        }
                        _ => figs.push(fig),
                    }
                }
            }
        }
    }
    if args.in_process && !args.json {
        eprintln!("(in one process: the memory figures of later rows include earlier ones)");
    }
    emit(&figs, args.json, |f| {
        format!(
            "{:<10} {:<12} batch 32 x {:>5.1} steps ({}), {} thread(s), {} kernels: {:7.2} ms/train step ({:.2}x its products' {:.2} GFLOP at the GEMM's {:.1} GFLOP/s a thread: {:.1} ms; at the FMA peak's {:.1}: {:.1} ms), step memory {:7.1} MB (process peak {:7.1} MB), acting {:5.1} us/env step{}",
            f.map,
            f.variant,
            f.batch_len,
            f.batches,
            f.learner_threads,
            if f.device != "cpu" {
                format!("{} on {}", f.kernels, f.device)
            } else if f.kernels == "unfused" {
                f.kernels.clone()
            } else {
                format!("{} {}", f.kernels, f.simd)
            },
            f.ms_per_train_step,
            f.ms_per_train_step / f.floor_ms,
            f.step_gflop,
            f.gemm_gflops_per_thread,
            f.floor_ms,
            f.fma_peak_gflops_per_thread,
            f.peak_floor_ms,
            f.step_peak_mb,
            f.peak_rss_mb,
            f.acting_us_per_env_step,
            match (f.run_env_steps_per_s, f.hours_per_2m_steps) {
                (Some(r), Some(h)) => format!(
                    ", whole run ({} steps) {r:.0} env steps/s = {h:.2} h per 2M, replay buffer {:.1} MB",
                    f.run_env_steps,
                    f.run_buffer_mb.unwrap_or(0.0)
                ),
                _ => String::new(),
            }
        )
    })?;
    if !args.json {
        print_ratios(&figs, &maps);
    }
    Ok(ExitCode::SUCCESS)
}

/// Ratios measured in this one run: each method against the first on each map and
/// kernel kind (the "CGRPA / QMIX"), and the fused kernels against libtorch's
/// ops where both ran (`--compare`).
fn print_ratios(figs: &[LearnerFigure], maps: &[String]) {
    for m in maps {
        let on_map: Vec<&LearnerFigure> = figs.iter().filter(|f| &f.map == m).collect();
        let mut kinds: Vec<&str> = vec![];
        for f in &on_map {
            if !kinds.contains(&f.kernels.as_str()) {
                kinds.push(&f.kernels);
            }
        }
        for kind in &kinds {
            let rows: Vec<&&LearnerFigure> = on_map.iter().filter(|f| f.kernels == *kind).collect();
            if let Some((base, rest)) = rows.split_first() {
                for f in rest {
                    println!(
                        "{:<10} {} / {} ({kind}): time {:.2}x, step memory {:.2}x, process peak {:.2}x",
                        m,
                        f.variant,
                        base.variant,
                        f.ms_per_train_step / base.ms_per_train_step,
                        f.step_peak_mb / base.step_peak_mb.max(1e-9),
                        f.peak_rss_mb / base.peak_rss_mb.max(1e-9)
                    );
                }
            }
        }
        for f in on_map.iter().filter(|f| f.kernels == "fused") {
            if let Some(u) = on_map
                .iter()
                .find(|u| u.kernels == "unfused" && u.variant == f.variant)
            {
                println!(
                    "{:<10} {} fused ({}) / libtorch ops: time {:.2}x, acting {:.2}x",
                    m,
                    f.variant,
                    f.simd,
                    f.ms_per_train_step / u.ms_per_train_step,
                    f.acting_us_per_env_step / u.acting_us_per_env_step
                );
            }
        }
    }
}

fn cpu_name() -> String {
    "cpu".into()
}

/// One (map, method) figure from a fresh process of our own binary, so that its
/// memory high-water mark is its own.
fn learner_in_child(
    map: &str,
    method: &str,
    args: &BenchLearnerArgs,
    unfused: bool,
) -> anyhow::Result<LearnerFigure> {
    use anyhow::Context;
    let exe = std::env::current_exe().context("finding our own executable")?;
    let threads = crate::train::learn::torch_env::current();
    let out = std::process::Command::new(exe)
        .args(["--threads", &threads.intra_op.to_string()])
        .args(["--interop-threads", &threads.inter_op.to_string()])
        .args(["bench", "learner", "--in-process", "--json", "--maps", map])
        .args(["--methods", method, "--steps", &args.steps.to_string()])
        .args(["--learner-threads", &args.learner_threads.to_string()])
        .args(["--run-steps", &args.run_steps.to_string()])
        .args(["--rounds", "1"])
        .args(["--device", &args.device.to_string()])
        .args(unfused.then_some("--unfused"))
        .args(args.padded.then_some("--padded"))
        .args(args.played.then_some("--played"))
        .output()
        .context("running the benchmark in a child process")?;
    if !out.status.success() {
        anyhow::bail!(
            "the benchmark of {map} / {method} failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let mut figs: Vec<LearnerFigure> =
        serde_json::from_slice(&out.stdout).context("reading the child benchmark's JSON")?;
    figs.pop()
        .with_context(|| format!("the benchmark of {map} / {method} printed no figure"))
}

#[derive(Serialize)]
struct TelemetryFigure {
    map: String,
    cycles: usize,
    recorded_battles: usize,
    seconds_without: f64,
    seconds_with: f64,
    overhead_percent: f64,
    bytes_total: u64,
    bytes_per_battle: f64,
    bytes_per_cycle_curriculum: f64,
}

/// The same short training run without and with a recording of one evaluation battle per
/// cycle; the overhead is the wall-time difference. Bytes per battle are measured from a
/// battles-only file, bytes per cycle from a curriculum-only file.
fn bench_telemetry_map(map: &str, steps: u64) -> anyhow::Result<TelemetryFigure> {
    use crate::train::config::TrainConfig;
    use crate::train::run::trainer::{RunOptions, Trainer};
    use crate::viz::sink::{BattleSelection, RerunSink};
    let dir = std::env::temp_dir().join(format!("clmarl-bench-telemetry-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let cfg = || {
        let mut c = TrainConfig::pymarl();
        c.map = map.to_string();
        c.seed = 1;
        c.t_max = steps;
        c.test_interval = steps / 10;
        c.save_every_cycles = 0;
        c
    };
    let run =
        |name: &str, sink: Option<(BattleSelection, bool)>| -> anyhow::Result<(f64, usize, u64)> {
            let mut t = Trainer::new(
                cfg(),
                RunOptions {
                    run_dir: dir.join(name),
                    ..RunOptions::default()
                },
            )?;
            let path = dir.join(format!("{name}.rrd"));
            if let Some((battles, _)) = sink {
                t.add_sink(Box::new(RerunSink::new(
                    Some(&path),
                    None,
                    vec![],
                    battles,
                    0.2,
                )?));
            }
            let start = Instant::now();
            t.run()?;
            let secs = start.elapsed().as_secs_f64();
            let cycles = t.metrics().len();
            drop(t);
            let bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
            Ok((secs, cycles, bytes))
        };
    let (without, cycles, _) = run("plain", None)?;
    let (with, _, bytes) = run("recorded", Some((BattleSelection::EveryKthCycle(1), true)))?;
    let (_, _, curriculum_bytes) = run("curriculum", Some((BattleSelection::None, false)))?;
    let _ = std::fs::remove_dir_all(&dir);
    Ok(TelemetryFigure {
        map: map.to_string(),
        cycles,
        recorded_battles: cycles,
        seconds_without: without,
        seconds_with: with,
        overhead_percent: 100.0 * (with - without) / without,
        bytes_total: bytes,
        bytes_per_battle: bytes.saturating_sub(curriculum_bytes) as f64 / cycles as f64,
        bytes_per_cycle_curriculum: curriculum_bytes as f64 / cycles as f64,
    })
}

pub fn telemetry(args: &BenchTelemetryArgs) -> anyhow::Result<ExitCode> {
    let figs = [("3m", args.steps), ("MMM2", args.steps / 5)]
        .into_iter()
        .map(|(m, steps)| bench_telemetry_map(m, steps))
        .collect::<anyhow::Result<Vec<_>>>()?;
    emit(&figs, args.json, |f| {
        format!(
            "{:<6} {} cycles: {:.1} s without, {:.1} s with a battle per cycle ({:+.1}%); {:.0} bytes per battle, {:.0} bytes per cycle of curriculum",
            f.map,
            f.cycles,
            f.seconds_without,
            f.seconds_with,
            f.overhead_percent,
            f.bytes_per_battle,
            f.bytes_per_cycle_curriculum
        )
    })
}

#[derive(Serialize)]
struct GemmFigure {
    name: &'static str,
    m: usize,
    k: usize,
    n: usize,
    kernel_us: f64,
    reference_us: f64,
    /// libtorch's `addmm_` on the same operands (MKL's sgemm in the torch wheel), one
    /// thread: what the products would cost handed to libtorch instead.
    libtorch_us: f64,
    kernel_gflops: f64,
    reference_gflops: f64,
    libtorch_gflops: f64,
}

/// Median microseconds of `f` over repetitions filling about `seconds`.
fn time_us(seconds: f64, mut f: impl FnMut()) -> f64 {
    f();
    let start = Instant::now();
    let mut times = vec![];
    while start.elapsed().as_secs_f64() < seconds || times.len() < 5 {
        let t = Instant::now();
        f();
        times.push(t.elapsed().as_secs_f64() * 1e6);
    }
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

pub fn gemm(args: &BenchGemmArgs) -> anyhow::Result<ExitCode> {
    use crate::train::kernels::gemm::{gemm, gemm_reference};
    // The agent kernel's products for a 3m half-batch (16 episodes x 3 agents = 48 rows
    // per step), a full 3m batch (96) and an 8m batch (256), hidden 64; "all steps" is
    // the batched product over a 60-step sequence.
    let shapes: [(&'static str, usize, usize, usize, bool); 7] = [
        ("recurrent fwd, 48 rows", 48, 64, 192, false),
        ("recurrent fwd, 96 rows", 96, 64, 192, false),
        ("recurrent fwd, 256 rows", 256, 64, 192, false),
        ("recurrent bwd, 96 rows", 96, 192, 64, false),
        ("input proj, all steps", 5760, 64, 192, false),
        ("dW_hh, all steps", 192, 5760, 64, true),
        ("output layer, all steps", 5760, 64, 9, false),
    ];
    if !args.json {
        let path = crate::train::kernels::simd::active();
        println!(
            "CPU {}: one core's multiply-add peak on the {path} path {:.1} GFLOP/s (kernels::peak)",
            crate::train::kernels::simd::cpu_model(),
            crate::train::kernels::peak::active_peak_gflops(args.seconds.max(0.1))
        );
    }
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut figs = vec![];
    for (name, m, k, n, a_transposed) in shapes {
        use rand::Rng;
        let a: Vec<f32> = (0..m * k).map(|_| rng.random_range(-1.0..1.0)).collect();
        let b: Vec<f32> = (0..k * n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut c = vec![0f32; m * n];
        let sa = if a_transposed { (1, m) } else { (k, 1) };
        let kernel_us = time_us(args.seconds, || {
            gemm((m, k, n), &a, sa, &b, (n, 1), 1.0, &mut c, n)
        });
        let reference_us = time_us(args.seconds, || {
            gemm_reference((m, k, n), &a, sa, &b, (n, 1), 1.0, &mut c, n)
        });
        let libtorch_us = {
            let dims = |r: usize, c: usize| [r as i64, c as i64];
            let at = tch::Tensor::from_slice(&a);
            let at = if a_transposed {
                at.view(dims(k, m)).tr()
            } else {
                at.view(dims(m, k))
            };
            let bt = tch::Tensor::from_slice(&b).view(dims(k, n));
            let mut ct = tch::Tensor::zeros(dims(m, n), (tch::Kind::Float, tch::Device::Cpu));
            time_us(args.seconds, || {
                let _ = ct.addmm_(&at, &bt);
            })
        };
        let flop = 2.0 * (m * k * n) as f64;
        figs.push(GemmFigure {
            name,
            m,
            k,
            n,
            kernel_us,
            reference_us,
            libtorch_us,
            kernel_gflops: flop / kernel_us / 1e3,
            reference_gflops: flop / reference_us / 1e3,
            libtorch_gflops: flop / libtorch_us / 1e3,
        });
    }
    emit(&figs, args.json, |f| {
        format!(
            "{:<26} {:>4}x{:>4}x{:>3}: kernel {:>8.1} us ({:>5.1} GFLOP/s), matrixmultiply {:>8.1} us ({:>5.1} GFLOP/s), {:.2}x, libtorch {:>8.1} us ({:>5.1} GFLOP/s), {:.2}x",
            f.name,
            f.m,
            f.k,
            f.n,
            f.kernel_us,
            f.kernel_gflops,
            f.reference_us,
            f.reference_gflops,
            f.reference_us / f.kernel_us,
            f.libtorch_us,
            f.libtorch_gflops,
            f.libtorch_us / f.kernel_us
        )
    })
}

#[cfg(test)]
mod tests {
    use super::{parse_proc_status, played_buffer, timed_arithmetic};

    /// Played batches hold what the synthetic worst case does not: episodes of several
    /// lengths (padding) and dead agents (only no-op available) inside real steps.
    #[test]
    fn played_batches_are_ragged_and_have_dead_agents() {
        let (buf, info) = played_buffer("3m", 16).unwrap();
        let b = buf.batch(&(0..16).collect::<Vec<_>>());
        let (n, na) = (info.n_agents, info.n_actions);
        let lens = b.real_steps();
        assert!(
            lens.iter().any(|&l| l < b.t),
            "some episode is padded: {lens:?}"
        );
        let dead_in_real_steps = (0..b.b)
            .flat_map(|e| (0..lens[e]).map(move |s| (e, s)))
            .flat_map(|(e, s)| (0..n).map(move |i| ((e * (b.t + 1) + s) * n + i) * na))
            .filter(|&k| b.avail[k + 1] == 0.0 && b.avail[k] == 1.0)
            .count();
        assert!(dead_in_real_steps > 0, "random play at level 7 loses units");
    }

    /// A packed step computes each episode's own steps and its bootstrap step, a padded
    /// one all T + 1 of every episode; the mixer runs over all B x T states either way.
    #[test]
    fn timed_arithmetic_counts_the_cells_a_step_computes() {
        use crate::train::config::TrainConfig;
        use crate::train::learn::arithmetic::{StepShape, agent_products, step_arithmetic};
        let (buf, _) = played_buffer("3m", 16).unwrap();
        let batch = buf.batch(&(0..16).collect::<Vec<_>>());
        let mut cfg = TrainConfig::pymarl();
        cfg.apply_method("qmix").unwrap();
        let padded = timed_arithmetic(&cfg, &buf.dims, std::slice::from_ref(&batch), false);
        let packed = timed_arithmetic(&cfg, &buf.dims, std::slice::from_ref(&batch), true);
        let real_steps = batch.filled.iter().filter(|&&f| f != 0.0).count();
        let per_agent_row = step_arithmetic(&StepShape {
            agent_rows: 1,
            mixer_rows: 0,
            agent: agent_products(
                buf.dims.agent_input(),
                cfg.rnn_hidden_dim as usize,
                buf.dims.n_actions,
            ),
            qmix: None,
        })
        .agent_macs;
        let n = buf.dims.n_agents as f64;
        let rows = |cells: usize| cells as f64 * n * per_agent_row;
        assert_eq!(padded.agent_macs, rows(batch.b * (batch.t + 1)));
        assert_eq!(packed.agent_macs, rows(real_steps + batch.b));
        assert!(
            packed.agent_macs < padded.agent_macs,
            "some episode is padded"
        );
        assert_eq!(packed.mixer_macs, padded.mixer_macs);
        assert!(padded.mixer_macs > 0.0);
        cfg.apply_method("vdn").unwrap();
        let vdn = timed_arithmetic(&cfg, &buf.dims, std::slice::from_ref(&batch), true);
        assert_eq!(vdn.mixer_macs, 0.0);
    }

    #[test]
    fn reads_resident_and_peak_memory() {
        let text = "Name:\tclmarl\nVmPeak:\t 900 kB\nVmHWM:\t  4096 kB\nVmRSS:\t  2048 kB\n";
        assert_eq!(parse_proc_status(text), Some((2048, 4096)));
        assert_eq!(parse_proc_status("Name: x\n"), None);
    }
}
