//! Ladder v3 graded on the archived checkpoints of real training runs
//! (results/ladder-policies.toml, docs/arena.md "Ladders"): the checks that hold
//! for it stay held. Which policies fail which check is in docs/arena.md.

mod common;

use common::{clmarl, text};

#[test]
fn ladder_v3_grades_the_archived_policies() {
    let file = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/results/ladder-policies.toml"
    );
    let out = clmarl(&["grade-ladder", file, "--ladder", "v3", "--json"]);
    // Exit status 1 is a failed check, and some do fail (see below); anything else is
    // an error.
    assert!(matches!(out.status.code(), Some(0 | 1)), "{}", text(&out));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let checks = v["checks"].as_array().unwrap();
    let policies = v["policies"].as_array().unwrap();
    assert!(policies.len() >= 20, "{} policies", policies.len());
    let passed = |c: &serde_json::Value| c["passed"].as_bool().unwrap();
    let what = |c: &serde_json::Value| c["what"].as_str().unwrap().to_string();
    // Per map: the masters' median falls step by step from 7 to 10, no step drops more
    // than 0.4, 10 is at most 0.2; three maps, three checks each.
    let medians: Vec<_> = checks
        .iter()
        .filter(|c| what(c).contains("masters' median"))
        .collect();
    assert_eq!(medians.len(), 9, "{medians:?}");
    for c in &medians {
        assert!(passed(c), "{c}");
    }
    // Early policies win at least 0.3 more at each of levels 1-3 than at 7.
    let early: Vec<_> = checks
        .iter()
        .filter(|c| what(c).contains("(early): each of levels 1-3"))
        .collect();
    assert!(early.len() >= 6, "{early:?}");
    for c in &early {
        assert!(passed(c), "{c}");
    }
    // No policy that masters 7 finds a level harder than the one above it.
    let masters: Vec<String> = policies
        .iter()
        .filter(|p| !p["early"].as_bool().unwrap() && p["win_rates"][6].as_f64().unwrap() >= 0.9)
        .map(|p| p["name"].as_str().unwrap().to_string())
        .collect();
    assert!(masters.len() >= 8, "{masters:?}");
    for m in &masters {
        let c = checks
            .iter()
            .find(|c| what(c) == format!("{m}: no level harder than the one above it beyond noise"))
            .unwrap();
        assert!(passed(c), "{c}");
    }
}
