//! `clmarl report RUN_DIR...`: aggregate runs over seeds into a markdown table, CSVs
//! and PNG/SVG figures.

pub mod aggregate;
pub mod levels;
pub mod plots;

use crate::arena::Ladder;
use aggregate::{GroupSummary, Point, RunSeries};
use anyhow::{Context, Result, bail};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct ReportArgs {
    /// Run directories, or directories to search for them (a sweep's output).
    #[arg(required = true)]
    pub runs: Vec<PathBuf>,
    /// Where report.md, aggregates.csv, curves.csv and the figures go.
    #[arg(long, default_value = "report")]
    pub out: PathBuf,
    /// Pairs A,B (labels as in the table) whose env steps to peak are compared:
    /// "A reaches its peak Nx faster than B". Repeatable.
    #[arg(long)]
    pub compare: Vec<String>,
    /// A title for report.md.
    #[arg(long)]
    pub title: Option<String>,
    /// The test win rate whose first crossing is reported per run ("steps to 0.8"), the
    /// way the learning targets are stated.
    #[arg(long, default_value_t = 0.8, value_parser = parse_reach)]
    pub reach: f64,
    /// Cut every run where a run of this many env steps would have stopped (its
    /// evaluations before it and the first at or after it), so that runs of different
    /// lengths are compared at one budget.
    #[arg(long)]
    pub budget: Option<u64>,
    /// Also evaluate each run's last checkpoint at these levels (7-10, 1,7,10 or all;
    /// greedy, on the run's own ladder), for methods that all master the test level:
    /// a table per map and levels.csv. Runs kept without checkpoints are skipped.
    #[arg(long, value_parser = crate::app::eval_cmd::level_list)]
    pub levels: Option<crate::app::eval_cmd::LevelList>,
    /// Episodes per level of `--levels` (the same seeds for every run and level).
    #[arg(long, default_value_t = 128, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    pub level_episodes: u32,
}

/// The evaluations a run of `budget` env steps would have made: those before it and the
/// first at or after it (training stops once the budget is reached, then evaluates).
pub fn cut_at_budget(points: &mut Vec<Point>, budget: u64) {
    if let Some(i) = points.iter().position(|p| p.env_steps >= budget) {
        points.truncate(i + 1);
    }
}

fn parse_reach(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(x) if (0.0..=1.0).contains(&x) => Ok(x),
        _ => Err(format!("'{s}' is not a win rate in 0..=1")),
    }
}

/// Run directories under `path` (itself if it is one); checkpoints and logs are not
/// searched.
pub fn find_run_dirs(path: &Path) -> Vec<PathBuf> {
    if path.join("metrics.jsonl").is_file() && path.join("config.toml").is_file() {
        return vec![path.to_path_buf()];
    }
    let Ok(entries) = std::fs::read_dir(path) else {
        return vec![];
    };
    let mut dirs: Vec<PathBuf> = entries
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.is_dir())
        .filter(|p| {
            let name = p.file_name().map(|n| n.to_string_lossy().to_string());
            !matches!(name.as_deref(), Some("checkpoints" | "logs"))
                && !name.is_some_and(|n| n.contains(".incomplete-"))
        })
        .collect();
    dirs.sort();
    dirs.iter().flat_map(|d| find_run_dirs(d)).collect()
}

/// One run from its directory: map, method and seed from `config.toml`, the grid point
/// from a sweep's layout (MAP/METHOD/VARIANT/seedS), the evaluations from
/// `metrics.jsonl`.
pub fn load_run(dir: &Path) -> Result<RunSeries> {
    let cfg_path = dir.join("config.toml");
    let text = std::fs::read_to_string(&cfg_path)
        .with_context(|| format!("cannot read {}", cfg_path.display()))?;
    let cfg: toml::Table = toml::from_str(&text)
        .with_context(|| format!("{} is not valid TOML", cfg_path.display()))?;
    let field = |k: &str| {
        cfg.get(k)
            .with_context(|| format!("{} has no '{k}'", cfg_path.display()))
    };
    let map = field("map")?.as_str().unwrap_or_default().to_string();
    let method = field("method")?.as_str().unwrap_or_default().to_string();
    let seed = field("seed")?.as_integer().unwrap_or_default() as u64;
    let ladder = crate::train::config::ladder_of_run(&cfg)
        .with_context(|| format!("{}", cfg_path.display()))?;
    let game = crate::train::config::game_of_run(&cfg)
        .with_context(|| format!("{}", cfg_path.display()))?;
    let t_max = cfg
        .get("t_max")
        .and_then(|v| v.as_integer())
        .map(|t| t as u64);
    let k = cfg
        .get("test_nepisode")
        .and_then(|v| v.as_integer())
        .unwrap_or(32) as u64;
    let parts: Vec<String> = dir
        .components()
        .rev()
        .take(4)
        .map(|c| c.as_os_str().to_string_lossy().to_string())
        .collect();
    let variant = if parts.len() == 4
        && parts[0] == format!("seed{seed}")
        && parts[2] == method
        && parts[3] == map
    {
        parts[1].clone()
    } else {
        "base".to_string()
    };
    let rows = crate::train::run::metrics::read_jsonl(&dir.join("metrics.jsonl"))
        .with_context(|| format!("cannot read the metrics of {}", dir.display()))?;
    let points = rows
        .iter()
        .map(|r| Point {
            cycle: r.cycle,
            env_steps: r.env_steps,
            updates: r.updates,
            curriculum_eval_episodes: if r.cur_win_rate.is_some() { k } else { 0 },
            test_win_rate: r.test_win_rate,
            test_return: r.test_return,
            difficulty: r.difficulty as f64,
            cgrpa_shift_rel: r.cgrpa_shift_rel,
            kl_share: r.kl_share,
        })
        .collect();
    Ok(RunSeries {
        map,
        method,
        variant,
        seed,
        ladder,
        game,
        t_max,
        settings: settings_of_run(&text),
        points,
    })
}

/// Config fields a group's runs may differ in: the seed, the budget (the report's
/// short-of-budget note covers it), where and how fast the step ran (the same loss and
/// gradients), checkpoint spacing, and the ladder and game (their own lines say which
/// and warn).
const NOT_COMPARED: &[&str] = &[
    "seed",
    "t_max",
    "learner_threads",
    "device",
    "fused_kernels",
    "packed_sequences",
    "save_every_cycles",
    "save_every_secs",
    "env.ladder",
    "env.smacv2",
    "env.start_positions",
    "env.mechanics",
];

/// A run's settings as it ran them: its config text read the way resume reads it (a field
/// added after the run takes the value the run played), flattened, less `NOT_COMPARED`
/// and the sections the run never read (`[cgrpa]` with CGRPA off, `[flexdiff]` under a
/// fixed or linear schedule, the curriculum evaluation's seeds at a fixed level); the
/// file's own fields where it does not read as a config.
fn settings_of_run(text: &str) -> std::collections::BTreeMap<String, String> {
    use crate::train::config::{TrainConfig, cgrpa::CgrpaVariant, flat_settings};
    use crate::train::curriculum::schedule::ScheduleSpec;
    let resolved = TrainConfig::from_run_toml(text).and_then(|c| {
        let mut unread: Vec<&str> = vec![];
        if c.cgrpa.variant == CgrpaVariant::Off {
            unread.push("cgrpa");
        }
        if matches!(
            c.schedule,
            ScheduleSpec::Fixed(_) | ScheduleSpec::Linear(..)
        ) {
            unread.push("flexdiff");
        }
        // A fixed level plays no curriculum evaluation, so it draws no seeds for one.
        if matches!(c.schedule, ScheduleSpec::Fixed(_)) {
            unread.push("curriculum_eval_seeds");
        }
        let mut flat = flat_settings(&c.to_toml()?)?;
        flat.retain(|k, _| k == "cgrpa.variant" || !unread.iter().any(|u| in_section(k, u)));
        Ok(flat)
    });
    let mut settings = resolved
        .or_else(|_| flat_settings(text))
        .unwrap_or_default();
    settings.retain(|k, _| !NOT_COMPARED.iter().any(|n| in_section(k, n)));
    settings
}

/// Whether dotted `key` is `name` or a field under it.
fn in_section(key: &str, name: &str) -> bool {
    key.strip_prefix(name)
        .is_some_and(|rest| rest.is_empty() || rest.starts_with('.'))
}

/// One line naming the groups on `map` that pool runs of different settings, and the
/// settings; None where every group's runs agree.
fn settings_line(groups: &[GroupSummary], map: &str) -> Option<String> {
    let pooled: Vec<String> = groups
        .iter()
        .filter(|g| g.map == map && !g.differing_settings.is_empty())
        .map(|g| format!("{}: {}", g.label, g.differing_settings.join("; ")))
        .collect();
    (!pooled.is_empty()).then(|| {
        format!(
            "**Warning:** groups pool runs whose configs differ (compare them only as such, or give each setting its own group): {}.",
            pooled.join(". ")
        )
    })
}

/// One line per run whose last evaluation stands short of its budget.
fn short_of_budget(runs: &[RunSeries], cut: Option<u64>) -> Vec<String> {
    runs.iter()
        .filter_map(|r| {
            let (at, budget) = r.short_of_budget(cut)?;
            Some(format!(
                "{} {} seed {}: {at} of {budget} env steps",
                r.map,
                r.label(),
                r.seed
            ))
        })
        .collect()
}

fn slug(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "-_.".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// The markdown report: one table per map, the speed-up lines, the figures.
pub fn markdown(
    title: &str,
    reach: f64,
    groups: &[GroupSummary],
    speedups: &[String],
    figures: &[(String, String)],
) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# {title}\n");
    let _ = writeln!(
        s,
        "Test win rate at the fixed test level, over seeds. final: last evaluation (mean +- sd, median); best: median of the runs' best evaluations; TOP-20: mean of each run's 20 best evaluations (median over seeds); steps to peak: env steps of a run's first best evaluation (median, a run that never won counting as beyond the budget); first >= {reach:.2}: env steps of a run's first evaluation at or above {reach:.2} (median, a run that never got there counting as beyond the budget; in brackets the runs that got there); d: training level (mean over the run, final); updates: gradient updates (median); curriculum evals: greedy episodes the curriculum's own evaluation played (median), env steps outside the training budget; CGRPA shift / KL share: CGRPA's |lambda| * rms(A) against |Q_tot| and the KL term's share of the loss, each the mean over a run's cycles (median over runs; - without CGRPA), i.e. whether CGRPA could change learning at all.\n"
    );
    let short: Vec<String> = groups
        .iter()
        .filter(|g| g.runs.iter().any(|r| r.evaluations < 20))
        .map(|g| format!("{} on {}", g.label, g.map))
        .collect();
    if !short.is_empty() {
        let _ = writeln!(
            s,
            "**Note:** TOP-20 is the mean of all evaluations where a run has fewer than 20 (then it is close to the mean of the whole curve, not of the best 20): {}.\n",
            short.join(", ")
        );
    }
    let mut maps: Vec<&str> = vec![];
    for g in groups {
        if !maps.contains(&g.map.as_str()) {
            maps.push(&g.map);
        }
    }
    for map in maps {
        let _ = writeln!(s, "## {map}\n");
        let _ = writeln!(s, "{}\n", game_line(groups, map));
        let _ = writeln!(s, "{}\n", ladder_line(groups, map));
        if let Some(line) = settings_line(groups, map) {
            let _ = writeln!(s, "{line}\n");
        }
        let _ = writeln!(
            s,
            "| method | seeds | env steps | updates | curriculum evals | final (mean +- sd) | final (median) | best (median) | TOP-20 (median) | steps to peak (median) | first >= {reach:.2} (median) | final return (mean) | d mean / final | CGRPA shift / KL share |"
        );
        let _ = writeln!(
            s,
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
        );
        for g in groups.iter().filter(|g| g.map == map) {
            let finals: Vec<f64> = g.runs.iter().map(|r| r.final_win_rate).collect();
            let _ = writeln!(
                s,
                "| {} | {} | {:.0}k | {:.0}k | {:.0} | {:.3} +- {:.3} | {:.3} | {:.3} | {:.3} | {} | {} ({}/{}) | {:.2} | {:.1} / {:.1} | {} |",
                g.label,
                g.seeds
                    .iter()
                    .map(|x| x.to_string())
                    .collect::<Vec<_>>()
                    .join(","),
                g.median_of(|r| r.env_steps as f64) / 1000.0,
                g.median_of(|r| r.updates as f64) / 1000.0,
                g.median_of(|r| r.curriculum_eval_episodes as f64),
                aggregate::mean(&finals),
                aggregate::std_dev(&finals),
                g.median_of(|r| r.final_win_rate),
                g.median_of(|r| r.best_win_rate),
                g.median_of(|r| r.top20),
                thousands_or_never(g.peak_median()),
                thousands_or_never(g.reach_median()),
                g.reached(),
                g.runs.len(),
                g.mean_of(|r| r.final_return),
                g.mean_of(|r| r.mean_difficulty),
                g.mean_of(|r| r.final_difficulty),
                cgrpa_cell(g),
            );
        }
        for (m, file) in figures.iter().filter(|(m, _)| m == map) {
            let _ = writeln!(s, "\n![{m}]({file})");
        }
        s.push('\n');
    }
    if !speedups.is_empty() {
        let _ = writeln!(s, "## Comparisons (`--compare`)\n");
        for l in speedups {
            let _ = writeln!(s, "- {l}");
        }
    }
    s
}

/// Which game the map's runs played (SMAC or SMACv2, and the starts): one line, with a
/// warning where runs of different games meet, in one group or across the map's groups,
/// so that a fixed-spawn run and a SMACv2 run are never compared without a word.
fn game_line(groups: &[GroupSummary], map: &str) -> String {
    let on_map: Vec<&GroupSummary> = groups.iter().filter(|g| g.map == map).collect();
    let mut all: Vec<&str> = on_map
        .iter()
        .flat_map(|g| g.games.iter().map(String::as_str))
        .collect();
    all.sort();
    all.dedup();
    match all.as_slice() {
        [one] => format!("Game: {one} for every run."),
        _ => {
            let per: Vec<String> = on_map
                .iter()
                .map(|g| format!("{} {}", g.label, g.games.join(" + ")))
                .collect();
            let pooled: Vec<&str> = on_map
                .iter()
                .filter(|g| g.games.len() > 1)
                .map(|g| g.label.as_str())
                .collect();
            let mut line = format!(
                "Games: {}. **Warning:** these runs played different games; compare them only as such.",
                per.join("; ")
            );
            if !pooled.is_empty() {
                line.push_str(&format!(
                    " {} pool runs of different games.",
                    pooled.join(", ")
                ));
            }
            line
        }
    }
}

/// Which ladder the map's runs played: one line, and a warning where a group pools
/// runs of different ladders that trained away from level 7 (level 7 is the same on
/// every ladder, so runs that only trained there pool whatever their ladder).
fn ladder_line(groups: &[GroupSummary], map: &str) -> String {
    let on_map: Vec<&GroupSummary> = groups.iter().filter(|g| g.map == map).collect();
    let mut all: Vec<Ladder> = on_map
        .iter()
        .flat_map(|g| g.ladders.iter().copied())
        .collect();
    all.sort();
    all.dedup();
    let only_7 = on_map.iter().filter(|g| g.ladders.is_empty()).count();
    let mut line = match all.as_slice() {
        [] => "Opponent ladder: every run trained at level 7 only, the same level on every ladder."
            .to_string(),
        [one] if only_7 == 0 => format!("Opponent ladder: {one} for every run."),
        _ => {
            let per: Vec<String> = on_map
                .iter()
                .map(|g| match g.ladders.as_slice() {
                    [] => format!("{} level 7 only", g.label),
                    l => format!("{} {}", g.label, joined(l, "+")),
                })
                .collect();
            format!(
                "Opponent ladders (level 7 is the same on every ladder, the levels a curriculum trains away from it are not): {}.",
                per.join(", ")
            )
        }
    };
    let mixed: Vec<&str> = on_map
        .iter()
        .filter(|g| g.ladders.len() > 1)
        .map(|g| g.label.as_str())
        .collect();
    if !mixed.is_empty() {
        line.push_str(&format!(
            " **Warning:** {} pool runs of different ladders.",
            mixed.join(", ")
        ));
    }
    line
}

fn joined(ladders: &[Ladder], sep: &str) -> String {
    ladders
        .iter()
        .map(Ladder::to_string)
        .collect::<Vec<_>>()
        .join(sep)
}

/// "shift / share" as percentages, or "-" for a group without CGRPA.
fn cgrpa_cell(g: &GroupSummary) -> String {
    let pct = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{:.1}%", 100.0 * v));
    match (
        g.median_present(|r| r.cgrpa_shift_rel),
        g.median_present(|r| r.kl_share),
    ) {
        (None, None) => "-".into(),
        (a, b) => format!("{} / {}", pct(a), pct(b)),
    }
}

/// Median env steps for the markdown table, in thousands; "never" where the median run
/// did not get there.
fn thousands_or_never(steps: Option<f64>) -> String {
    steps.map_or("never".to_string(), |x| format!("{:.0}k", x / 1000.0))
}

/// Median env steps for the CSV; empty where the median run did not get there.
fn steps_or_empty(steps: Option<f64>) -> String {
    steps.map_or(String::new(), |x| format!("{x:.0}"))
}

fn write_csvs(out: &Path, groups: &[GroupSummary]) -> Result<()> {
    let mut agg = csv::Writer::from_path(out.join("aggregates.csv"))?;
    agg.write_record([
        "map",
        "label",
        "method",
        "variant",
        "seeds",
        "final_mean",
        "final_sd",
        "final_median",
        "best_median",
        "top20_mean",
        "top20_median",
        "steps_to_peak_median",
        "steps_to_reach_median",
        "reached",
        "final_return_mean",
        "mean_difficulty",
        "final_difficulty",
        "updates_median",
        "curriculum_eval_episodes_median",
        "cgrpa_shift_rel_median",
        "kl_share_median",
    ])?;
    for g in groups {
        let finals: Vec<f64> = g.runs.iter().map(|r| r.final_win_rate).collect();
        agg.write_record([
            g.map.clone(),
            g.label.clone(),
            g.method.clone(),
            g.variant.clone(),
            g.seeds.len().to_string(),
            format!("{:.4}", aggregate::mean(&finals)),
            format!("{:.4}", aggregate::std_dev(&finals)),
            format!("{:.4}", g.median_of(|r| r.final_win_rate)),
            format!("{:.4}", g.median_of(|r| r.best_win_rate)),
            format!("{:.4}", g.mean_of(|r| r.top20)),
            format!("{:.4}", g.median_of(|r| r.top20)),
            steps_or_empty(g.peak_median()),
            steps_or_empty(g.reach_median()),
            g.reached().to_string(),
            format!("{:.4}", g.mean_of(|r| r.final_return)),
            format!("{:.3}", g.mean_of(|r| r.mean_difficulty)),
            format!("{:.3}", g.mean_of(|r| r.final_difficulty)),
            format!("{:.0}", g.median_of(|r| r.updates as f64)),
            format!("{:.0}", g.median_of(|r| r.curriculum_eval_episodes as f64)),
            g.median_present(|r| r.cgrpa_shift_rel)
                .map_or(String::new(), |x| format!("{x:.5}")),
            g.median_present(|r| r.kl_share)
                .map_or(String::new(), |x| format!("{x:.5}")),
        ])?;
    }
    agg.flush()?;
    let mut cur = csv::Writer::from_path(out.join("curves.csv"))?;
    cur.write_record([
        "map",
        "label",
        "cycle",
        "env_steps",
        "seeds",
        "mean",
        "ci85",
        "median",
        "q25",
        "q75",
        "mean_return",
        "mean_difficulty",
    ])?;
    for g in groups {
        for p in &g.curve {
            cur.write_record([
                g.map.clone(),
                g.label.clone(),
                p.cycle.to_string(),
                format!("{:.0}", p.env_steps),
                p.seeds.to_string(),
                format!("{:.4}", p.mean),
                format!("{:.4}", p.ci85),
                format!("{:.4}", p.median),
                format!("{:.4}", p.q25),
                format!("{:.4}", p.q75),
                format!("{:.4}", p.mean_return),
                format!("{:.3}", p.mean_difficulty),
            ])?;
        }
    }
    cur.flush()?;
    Ok(())
}

pub fn report(args: &ReportArgs) -> Result<ExitCode> {
    let mut dirs = vec![];
    for p in &args.runs {
        if !p.exists() {
            bail!("{} does not exist", p.display());
        }
        let found = find_run_dirs(p);
        if found.is_empty() {
            bail!(
                "{} holds no run directory (a directory with config.toml and metrics.jsonl)",
                p.display()
            );
        }
        dirs.extend(found);
    }
    let mut runs = vec![];
    let mut run_dirs = vec![];
    for d in &dirs {
        match load_run(d) {
            Ok(r) if r.points.is_empty() => {
                eprintln!("skipping {}: no evaluations yet", d.display())
            }
            Ok(mut r) => {
                if let Some(b) = args.budget {
                    cut_at_budget(&mut r.points, b);
                }
                runs.push(r);
                run_dirs.push(d.clone());
            }
            Err(e) => eprintln!("skipping {}: {e:#}", d.display()),
        }
    }
    if runs.is_empty() {
        bail!(
            "none of the {} run directories has evaluations to report",
            dirs.len()
        );
    }
    let short = short_of_budget(&runs, args.budget);
    for line in &short {
        eprintln!("warning: {line}");
    }
    let groups = aggregate::summarise(&runs, args.reach);
    for g in groups.iter().filter(|g| g.ladders.len() > 1) {
        eprintln!(
            "warning: {} on {} pools runs of ladders {}: their levels other than 7 differ",
            g.label,
            g.map,
            joined(&g.ladders, " and ")
        );
    }
    for g in &groups {
        let few = g.runs.iter().filter(|r| r.evaluations < 20).count();
        if few > 0 {
            eprintln!(
                "warning: {} on {}: {few} of {} runs have fewer than 20 evaluations, so their TOP-20 is the mean of all of them",
                g.label,
                g.map,
                g.runs.len()
            );
        }
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let mut figures = vec![];
    let mut maps: Vec<String> = vec![];
    for g in &groups {
        if !maps.contains(&g.map) {
            maps.push(g.map.clone());
        }
    }
    for map in &maps {
        let members: Vec<&GroupSummary> = groups.iter().filter(|g| &g.map == map).collect();
        let stem = format!("winrate_{}", slug(map));
        plots::write_map_figure(&args.out, &stem, map, &members)?;
        figures.push((map.clone(), format!("{stem}.png")));
    }
    let mut pairs = vec![];
    for pair in &args.compare {
        let Some(ab) = pair.split_once(',') else {
            bail!("--compare expects A,B (two labels), got '{pair}'");
        };
        pairs.push(ab);
    }
    let mut speedups = vec![];
    for &(a, b) in &pairs {
        for map in &maps {
            use aggregate::PeakSpeedup;
            match aggregate::peak_speedup(&groups, map, a.trim(), b.trim()) {
                PeakSpeedup::Times(x) if x >= 1.0 => speedups.push(format!(
                    "{map}: {a} reaches its peak {x:.2}x faster than {b} (median env steps to the best evaluation)"
                )),
                PeakSpeedup::Times(x) => speedups.push(format!(
                    "{map}: {a} needs {:.2}x the env steps of {b} to reach its peak (median env steps to the best evaluation)",
                    1.0 / x
                )),
                PeakSpeedup::NoPeak => speedups.push(format!(
                    "{map}: {a} vs {b}: no speed to the peak, since the median run of one of them never won a test episode"
                )),
                PeakSpeedup::NotBothPresent => {
                    speedups.push(format!("{map}: {a} vs {b}: not both present"))
                }
            }
            if let Some(line) =
                aggregate::compare_groups(&groups, map, a.trim(), b.trim(), args.reach)
            {
                speedups.push(line);
            }
        }
    }
    let title = args.title.clone().unwrap_or_else(|| "clmarl report".into());
    let mut md = markdown(&title, args.reach, &groups, &speedups, &figures);
    if !short.is_empty() {
        md.push_str("\n## Runs short of their budget\n\nStill running or stopped early; reported as they stand:\n\n");
        for line in &short {
            let _ = writeln!(md, "- {line}");
        }
    }
    if let Some(levels) = &args.levels {
        let episodes = args.level_episodes as usize;
        let rows = levels::evaluate_runs(&run_dirs, &runs, &levels.0, episodes)?;
        md.push_str(&levels::markdown(&rows, &levels.0, episodes));
        let trimmed: Vec<(&str, &str)> = pairs.iter().map(|(a, b)| (a.trim(), b.trim())).collect();
        for line in levels::compare(&rows, &levels.0, &trimmed) {
            let _ = write!(md, "\n{line}\n");
        }
        levels::write_csv(&args.out.join("levels.csv"), &rows, &levels.0)?;
    }
    std::fs::write(args.out.join("report.md"), &md)?;
    write_csvs(&args.out, &groups)?;
    std::fs::write(
        args.out.join("summary.json"),
        serde_json::to_string_pretty(&groups)?,
    )?;
    println!("{md}");
    eprintln!(
        "report of {} runs in {} groups: {}",
        runs.len(),
        groups.len(),
        args.out.join("report.md").display()
    );
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_budget_keeps_the_evaluations_a_run_that_long_would_have_made() {
        let mut pts: Vec<Point> = [0, 9_990, 20_004, 30_010]
            .iter()
            .enumerate()
            .map(|(i, &t)| Point {
                cycle: i as u64,
                env_steps: t,
                updates: 0,
                curriculum_eval_episodes: 0,
                test_win_rate: 0.0,
                test_return: 0.0,
                difficulty: 7.0,
                cgrpa_shift_rel: None,
                kl_share: None,
            })
            .collect();
        let mut all = pts.clone();
        cut_at_budget(&mut all, 40_000);
        assert_eq!(all.len(), 4);
        cut_at_budget(&mut pts, 20_000);
        assert_eq!(
            pts.iter().map(|p| p.env_steps).collect::<Vec<_>>(),
            vec![0, 9_990, 20_004]
        );
    }

    #[test]
    fn sweep_layout_gives_the_variant_and_other_layouts_base() {
        let tmp = tempfile::tempdir().unwrap();
        let write = |dir: &Path, method: &str, seed: u64| {
            std::fs::create_dir_all(dir).unwrap();
            std::fs::write(
                dir.join("config.toml"),
                format!("map = \"3m\"\nmethod = \"{method}\"\nseed = {seed}\n"),
            )
            .unwrap();
            std::fs::write(dir.join("metrics.jsonl"), "").unwrap();
        };
        let a = tmp.path().join("sw/3m/cl-marl/cgrpa.lambda=0/seed2");
        write(&a, "cl-marl", 2);
        let b = tmp.path().join("loose/run-1");
        write(&b, "qmix", 1);
        std::fs::create_dir_all(a.join("checkpoints/cycle_000001")).unwrap();
        let found = find_run_dirs(tmp.path());
        assert_eq!(found, vec![b.clone(), a.clone()]);
        let ra = load_run(&a).unwrap();
        assert_eq!((ra.variant.as_str(), ra.seed), ("cgrpa.lambda=0", 2));
        assert_eq!(load_run(&b).unwrap().variant, "base");
        // No ladder in the config: the run played v1.
        assert_eq!(ra.ladder, Ladder::V1);
        let c = tmp.path().join("loose/run-2");
        write(&c, "qmix", 2);
        let text = std::fs::read_to_string(c.join("config.toml")).unwrap();
        std::fs::write(
            c.join("config.toml"),
            format!("{text}[env]\nladder = \"v3\"\n"),
        )
        .unwrap();
        assert_eq!(load_run(&c).unwrap().ladder, Ladder::V3);
    }

    #[test]
    fn the_report_warns_when_a_group_pools_runs_of_different_configs() {
        let tmp = tempfile::tempdir().unwrap();
        let write_as = |method: &str, seed: u64, extra: &str| {
            let dir = tmp.path().join(format!("sw/3m/{method}/base/seed{seed}"));
            std::fs::create_dir_all(&dir).unwrap();
            std::fs::write(
                dir.join("config.toml"),
                format!(
                    "map = \"3m\"\nmethod = \"{method}\"\nseed = {seed}\nlearner_threads = {seed}\n{extra}"
                ),
            )
            .unwrap();
            std::fs::write(dir.join("metrics.jsonl"), "").unwrap();
            load_run(&dir).unwrap()
        };
        let write = |seed: u64, extra: &str| write_as("cl-marl", seed, extra);
        // Seed 1 was written before `group_policy` existed: it ran the living mean, as
        // seed 2 names it; their thread counts differ, which changes nothing learned.
        let cgrpa = "[cgrpa]\nvariant = \"paper\"\nbeta = 0.1\n";
        let old = write(1, cgrpa);
        let named = write(2, &format!("{cgrpa}group_policy = \"living_mean\"\n"));
        assert_eq!(
            old.settings.get("cgrpa.group_policy").map(String::as_str),
            Some("\"living_mean\"")
        );
        assert!(!old.settings.contains_key("learner_threads"));
        let g = aggregate::summarise(&[old.clone(), named], 0.8);
        assert_eq!(settings_line(&g, "3m"), None);
        let other = write(3, &format!("{cgrpa}group_policy = \"available\"\n"));
        let g = aggregate::summarise(&[old, other], 0.8);
        let line = settings_line(&g, "3m").expect("a warning");
        assert!(
            line.ends_with(
                "cl-marl: cgrpa.group_policy \"living_mean\" (seed 1) / \"available\" (seed 3)."
            ),
            "{line}"
        );
        assert!(markdown("t", 0.8, &g, &[], &[]).contains(&line));
        // A section the runs never read: QMIX at level 7 ignores [cgrpa] and [flexdiff].
        let qmix = |seed: u64, beta: f64, window: u64| {
            let seeds = ["own", "test"][seed as usize % 2];
            let fixed = format!("schedule = \"fixed:7\"\ncurriculum_eval_seeds = \"{seeds}\"");
            write_as(
                "qmix",
                seed,
                &format!("{fixed}\n[cgrpa]\nbeta = {beta}\n[flexdiff]\nwindow = {window}\n"),
            )
        };
        let g = aggregate::summarise(&[qmix(4, 0.01, 10), qmix(5, 0.1, 15)], 0.8);
        assert_eq!(settings_line(&g, "3m"), None);
        // The curriculum evaluation's seeds differing under FlexDiff do count.
        let climbing = |seed: u64, seeds: &str| {
            let file = format!("schedule = \"flexdiff\"\ncurriculum_eval_seeds = \"{seeds}\"\n");
            write_as("qmix+flexdiff", seed, &file)
        };
        let g = aggregate::summarise(&[climbing(6, "own"), climbing(7, "test")], 0.8);
        let line = settings_line(&g, "3m").expect("a warning");
        let expected = "curriculum_eval_seeds \"own\" (seed 6) / \"test\" (seed 7)";
        assert!(line.contains(expected), "{line}");
    }

    #[test]
    fn the_report_says_which_ladder_and_warns_when_a_group_pools_two() {
        use Ladder::{V1, V3, V4};
        let group = |label: &str, ladders: &[Ladder]| GroupSummary {
            map: "8m".into(),
            label: label.into(),
            method: label.into(),
            variant: "base".into(),
            seeds: vec![1],
            ladders: ladders.to_vec(),
            games: vec!["SMAC, fixed spawns".into()],
            differing_settings: vec![],
            runs: vec![],
            curve: vec![],
        };
        let one = [group("qmix", &[V1]), group("cl-marl", &[V1])];
        assert_eq!(
            ladder_line(&one, "8m"),
            "Opponent ladder: v1 for every run."
        );
        let two = [group("qmix", &[V1]), group("cl-marl", &[V1, V3])];
        let line = ladder_line(&two, "8m");
        assert!(line.contains("qmix v1, cl-marl v1+v3"), "{line}");
        assert!(line.ends_with("**Warning:** cl-marl pool runs of different ladders."));
        // Groups that trained at level 7 only pool whatever their runs' ladders.
        let fixed = [group("qmix", &[]), group("cl-marl", &[V4])];
        let line = ladder_line(&fixed, "8m");
        assert!(line.contains("qmix level 7 only, cl-marl v4"), "{line}");
        assert!(!line.contains("Warning"), "{line}");
        assert_eq!(
            ladder_line(&[group("qmix", &[])], "8m"),
            "Opponent ladder: every run trained at level 7 only, the same level on every ladder."
        );
    }

    #[test]
    fn the_report_names_the_game_and_warns_when_runs_of_two_meet() {
        let table = |text: &str| -> toml::Table { toml::from_str(text).unwrap() };
        let smac = crate::train::config::game_of_run(&table("map = \"8m\"")).unwrap();
        assert_eq!(smac, "SMAC, fixed spawns");
        let v2 = crate::train::config::game_of_run(&table(
            "[env]\nstart_positions = \"surrounded_and_reflect\"\n[env.smacv2]\nprob_obs_enemy = 0.0",
        ))
        .unwrap();
        assert_eq!(
            v2,
            "SMACv2 (prob_obs_enemy 0.0), surrounded_and_reflect starts"
        );
        let sc2 = crate::train::config::game_of_run(&table(
            "[env]\nmechanics = { threats_first = true, scan_range_lotv = true }",
        ))
        .unwrap();
        assert_eq!(
            sc2,
            "SMAC, fixed spawns, SC2 mechanics threats_first + scan_range_lotv"
        );
        let group = |label: &str, games: &[&str]| GroupSummary {
            map: "8m".into(),
            label: label.into(),
            method: label.into(),
            variant: "base".into(),
            seeds: vec![1],
            ladders: vec![],
            games: games.iter().map(|g| g.to_string()).collect(),
            differing_settings: vec![],
            runs: vec![],
            curve: vec![],
        };
        let same = [group("qmix", &[&smac]), group("cl-marl", &[&smac])];
        assert_eq!(
            game_line(&same, "8m"),
            "Game: SMAC, fixed spawns for every run."
        );
        let apart = [group("qmix", &[&smac]), group("cl-marl", &[&v2])];
        assert!(game_line(&apart, "8m").contains("**Warning:** these runs played different games"));
        let pooled = [group("qmix", &[&smac, &v2])];
        assert!(game_line(&pooled, "8m").ends_with("qmix pool runs of different games."));
    }
}
