//! `clmarl flexdiff-counterfactual` on archived runs (results/runs): the run's own rule
//! reproduces every recorded decision, and the calibrated preset (with the quick revert)
//! reverts the failed promotion of 8m cl-marl seed 3 seven cycles before the rule the run
//! played (without it) would.

mod common;

use common::{clmarl, text};

const SEED3: &str = "results/runs/curriculum-1m/8m/cl-marl/base/seed3";

#[test]
fn a_run_replayed_through_its_own_rule_agrees_on_every_cycle() {
    let o = clmarl(&["flexdiff-counterfactual", SEED3]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(t.contains("agrees with the run on all 101 cycles"), "{t}");
    assert!(t.contains("its 3 switches included"), "{t}");
}

#[test]
fn the_quick_revert_leaves_a_level_that_wins_nothing_after_three_cycles() {
    // Promoted 7 -> 8 at cycle 90, then no win at 8: the calibrated preset reverts at 93.
    let o = clmarl(&[
        "flexdiff-counterfactual",
        SEED3,
        "--preset",
        "calibrated",
        "--json",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let d = &v["divergence"];
    assert_eq!(v["agreed"], 93);
    assert_eq!(v["switches_agreed"], 3);
    assert_eq!(
        (d["cycle"].as_u64(), d["difficulty"].as_u64()),
        (Some(93), Some(8))
    );
    assert_eq!(
        (d["recorded_next"].as_u64(), d["replayed_next"].as_u64()),
        (Some(8), Some(7))
    );
    assert!(
        d["reason"].as_str().unwrap().contains("promotion failed"),
        "{d}"
    );
    // Without it (the rule the run played) the full window decides, at the last cycle.
    let o = clmarl(&[
        "flexdiff-counterfactual",
        SEED3,
        "--preset",
        "calibrated",
        "--set",
        "revert_after=0",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["divergence"]["cycle"], 100);
    assert!(
        v["divergence"]["reason"]
            .as_str()
            .unwrap()
            .contains("full window"),
        "{v}"
    );
}

#[test]
fn bad_input_is_refused_with_what_to_do() {
    let fixed = clmarl(&[
        "flexdiff-counterfactual",
        "results/runs/baselines-1m/8m/qmix/base/seed3",
    ]);
    assert!(!fixed.status.success());
    assert!(
        text(&fixed).contains("pick a qmix+flexdiff or cl-marl run"),
        "{}",
        text(&fixed)
    );
    let key = clmarl(&["flexdiff-counterfactual", SEED3, "--set", "nope=1"]);
    assert!(!key.status.success());
    assert!(
        text(&key).contains("unknown config key 'flexdiff.nope'"),
        "{}",
        text(&key)
    );
    // The old name still runs it.
    let missing = clmarl(&["flexdiff-replay", "no/such/run"]);
    assert!(
        text(&missing).contains("no/such/run is not a clmarl run directory"),
        "{}",
        text(&missing)
    );
    let bad = clmarl(&["flexdiff-counterfactual", SEED3, "--set", "window=2"]);
    assert!(text(&bad).contains("at least 3"), "{}", text(&bad));
}
