//! The measured answer to "does the paper's rule do what it claims?" (docs/flexdiff.md).

use clmarl::train::curriculum::flexdiff::{DemoteGate, FlexDiffConfig};
use clmarl::train::curriculum::study::{Stream, run, study};

/// The calibrated rule without the quick revert: stuck demotion and back-off only.
fn no_quick_revert_rule() -> FlexDiffConfig {
    FlexDiffConfig {
        revert_after: 0,
        ..FlexDiffConfig::calibrated()
    }
}

/// The first calibrated rule: demotion only on a falling momentum, no back-off, no
/// revert.
fn falling_demotion_rule() -> FlexDiffConfig {
    FlexDiffConfig {
        demote_gate: DemoteGate::Falling,
        retry_backoff: 1,
        ..no_quick_revert_rule()
    }
}

/// The rule without the quick revert, and without the retry back-off.
fn without_backoff() -> FlexDiffConfig {
    FlexDiffConfig {
        retry_backoff: 1,
        ..no_quick_revert_rule()
    }
}

#[test]
fn the_paper_preset_cannot_promote_from_the_win_rate_slope() {
    // Mastered, rising, and a learner that improves: the momentum never reaches the
    // promotion gate L_toler = 0.2, so the level never moves.
    let paper = FlexDiffConfig::paper();
    for s in [Stream::Plateau, Stream::Rise, Stream::ToyLearner] {
        let row = study("paper", &paper, s, 20);
        assert_eq!(row.promotions_mean, 0.0, "{s:?}");
        assert!(
            row.max_momentum < paper.l_toler / 2.0,
            "{s:?}: max m {}",
            row.max_momentum
        );
    }
    // The bound behind it: a stable window (sigma_w < 0.08) over x = 0..19 has
    // |beta_w| <= sigma_w / sigma_x = 0.08 / 5.77 = 0.0139, far below 0.2.
    let sigma_x = ((20.0f64 * 20.0 - 1.0) / 12.0).sqrt();
    assert!(0.08 / sigma_x < 0.014);
    // Nor does it demote after a real collapse.
    assert_eq!(
        study("paper", &paper, Stream::Collapse, 20).demotions_mean,
        0.0
    );
    let reference = FlexDiffConfig::reference_code();
    assert_eq!(
        study("reference-code", &reference, Stream::Plateau, 20).promotions_mean,
        0.0
    );
}

#[test]
fn the_calibrated_preset_promotes_demotes_and_ignores_noise() {
    let cal = FlexDiffConfig::calibrated();
    let plateau = study("calibrated", &cal, Stream::Plateau, 20);
    // First promotion once the window is full (N = 10 cycles, 0-based cycle 9).
    assert!(plateau.first_promotion_median.unwrap() <= cal.window as f64);
    let collapse = study("calibrated", &cal, Stream::Collapse, 20);
    assert!(
        collapse.demotion_delay_median.unwrap() <= 10.0,
        "{collapse:?}"
    );
    let noise = study("calibrated", &cal, Stream::Noise, 40);
    assert!(noise.switches_per_1000 <= 1.0, "{noise:?}");
    let toy = study("calibrated", &cal, Stream::ToyLearner, 20);
    assert!(
        toy.reach7_median.is_some() && toy.demotions_mean < 1.0,
        "{toy:?}"
    );
    // The learner's skill ends at 10.5: the curriculum follows it to the top levels.
    assert!(toy.final_difficulty_mean >= 9.0, "{toy:?}");
    // And it climbs gradually, not in one burst at the start.
    let t = run(&cal, Stream::ToyLearner, 3);
    let first = t.promotions[0];
    assert!(first >= cal.window - 1 && t.promotions.windows(2).all(|w| w[1] - w[0] >= cal.window));
}

#[test]
fn the_calibrated_preset_leaves_a_level_beyond_reach_and_retries_it_less_often() {
    // 0.9 up to level 7, nothing above. The first calibrated rule (demotion only on a
    // falling momentum, no back-off) promotes to 8 and stays there: the cleared window
    // fills with zeros, flat, so the momentum never falls.
    let old = falling_demotion_rule();
    let stuck = study(
        "calibrated, falling demotion only",
        &old,
        Stream::Ceiling,
        20,
    );
    assert_eq!(stuck.demotions_mean, 0.0, "{stuck:?}");
    assert!(stuck.above_ceiling_share.unwrap() > 0.9, "{stuck:?}");
    // A flat, low window demotes; without the back-off 8 is retried every 2N cycles.
    let no_backoff = without_backoff();
    let retried = study("no back-off", &no_backoff, Stream::Ceiling, 20);
    assert!(retried.above_ceiling_share.unwrap() > 0.4, "{retried:?}");
    // With it (the preset: x2 per failure) the time above the ceiling is a tenth or less.
    let cal = study(
        "calibrated",
        &FlexDiffConfig::calibrated(),
        Stream::Ceiling,
        20,
    );
    assert!(cal.above_ceiling_share.unwrap() < 0.1, "{cal:?}");
    assert!(cal.demotions_mean >= 3.0, "{cal:?}");
    assert_eq!(cal.final_difficulty_mean, 7.0, "{cal:?}");
    // Each failed visit lasts 3 cycles instead of a full window (N = 10): the rule
    // without the quick revert spends 8% of the cycles above the ceiling, this one 2.5%.
    let no_revert = no_quick_revert_rule();
    let nr = study(
        "calibrated, no quick revert",
        &no_revert,
        Stream::Ceiling,
        20,
    );
    assert_eq!(nr.demotions_mean, cal.demotions_mean, "{nr:?}");
    assert!(
        nr.above_ceiling_share.unwrap() > 2.0 * cal.above_ceiling_share.unwrap(),
        "{nr:?} vs {cal:?}"
    );
    assert!(cal.above_ceiling_share.unwrap() < 0.04, "{cal:?}");
}

#[test]
fn leaving_a_level_beyond_reach_keeps_what_a_forgetting_learner_had_learned() {
    // The ceiling again, with a learner that loses skill while it trains at a level it
    // never wins (8m cl-marl seed 3: level-7 test 1.00 -> 0.19 while stuck at 8).
    let falling_only = falling_demotion_rule();
    let stuck = study(
        "calibrated, falling demotion only",
        &falling_only,
        Stream::Forgetting,
        20,
    );
    assert_eq!(
        (stuck.demotions_mean, stuck.final_difficulty_mean),
        (0.0, 8.0),
        "{stuck:?}"
    );
    // Stuck at 8, the skill erodes to where it started: level 7 is lost.
    let lost = stuck.test7_late.unwrap();
    assert!(lost < 0.05, "{stuck:?}");
    let cal = study(
        "calibrated",
        &FlexDiffConfig::calibrated(),
        Stream::Forgetting,
        20,
    );
    assert!(cal.reach7_median.is_some(), "{cal:?}");
    assert!(cal.test7_late.unwrap() > 0.8, "{cal:?}");
    assert!(cal.above_ceiling_share.unwrap() < 0.1, "{cal:?}");
    // Without the back-off, 8 is retried every 2N cycles and each visit costs skill.
    let no_backoff = without_backoff();
    let retried = study("no back-off", &no_backoff, Stream::Forgetting, 20);
    assert!(retried.above_ceiling_share.unwrap() > 0.3, "{retried:?}");
    assert!(
        retried.test7_late.unwrap() < cal.test7_late.unwrap(),
        "{retried:?}"
    );
    // The toy's limit, stated: its learner also learns level 7 from easier levels, so the
    // paper preset, which never leaves level 5, ends as well off. The stream shows what
    // the demotion saves, not that a curriculum helps.
    let paper = study("paper", &FlexDiffConfig::paper(), Stream::Forgetting, 20);
    assert_eq!(paper.promotions_mean, 0.0);
    assert!((paper.test7_late.unwrap() - cal.test7_late.unwrap()).abs() < 0.02);
}

/// Every FlexDiff ablation in experiments/ must be able to act: its grid points, each
/// resolved as the sweep resolves it (preset, method, [set], grid), fed one synthetic
/// stream (the toy learner, seed 1), do not all move the level alike. A knob that no
/// grid value lets bind would make the sweep run identical copies that look like
/// robustness (docs/flexdiff.md, "Ablations that can act").
#[test]
fn every_flexdiff_ablation_grid_can_act() {
    use clmarl::app::sweep::plan::{Experiment, plan};
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("experiments");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("flexdiff-")
        })
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    files.sort();
    let mut ablations = 0;
    for file in &files {
        let exp = Experiment::parse(&std::fs::read_to_string(file).unwrap()).unwrap();
        if !exp.grid.keys().any(|k| k.starts_with("flexdiff.")) {
            continue;
        }
        ablations += 1;
        let runs = plan(&exp, false).unwrap();
        let (map, seed) = (runs[0].map.clone(), runs[0].seed);
        let mut traces = std::collections::BTreeMap::new();
        for r in runs.iter().filter(|r| r.map == map && r.seed == seed) {
            let cfg = r.config().unwrap();
            let trace = run(&cfg.flexdiff, Stream::ToyLearner, 1);
            eprintln!(
                "{}: {} -> {} promotions, {} demotions, final level {}",
                exp.name,
                r.variant,
                trace.promotions.len(),
                trace.demotions.len(),
                trace.difficulty.last().unwrap()
            );
            traces.insert(r.variant.clone(), trace.difficulty);
        }
        assert!(traces.len() > 1, "{}: one grid point", file.display());
        let distinct: std::collections::BTreeSet<_> = traces.values().collect();
        assert!(
            distinct.len() > 1,
            "{}: all {} grid points move the level alike",
            file.display(),
            traces.len()
        );
    }
    assert_eq!(ablations, 3, "window, zeta and band");
}
