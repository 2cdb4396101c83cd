//! Ladder v6 graded on the archived checkpoints of real training runs
//! (results/ladder-policies.toml, docs/arena.md "Ladders"): every check passes but the
//! ones docs/arena.md reports as failing, and those are named here, so that a change to
//! the arena that breaks another shows at once.

mod common;

use common::{clmarl, text};

/// `clmarl grade-ladder FILE --ladder LADDER --json` on a file of `results/`.
fn grade(file: &str, ladder: &str) -> serde_json::Value {
    let path = format!("{}/results/{file}", env!("CARGO_MANIFEST_DIR"));
    let out = clmarl(&["grade-ladder", &path, "--ladder", ladder, "--json"]);
    // Exit status 1 is a failed check; anything else is an error.
    assert!(matches!(out.status.code(), Some(0 | 1)), "{}", text(&out));
    serde_json::from_slice(&out.stdout).unwrap()
}

/// The checks a grading failed, by name.
fn failed(graded: &serde_json::Value) -> Vec<String> {
    graded["checks"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|c| c["passed"] == false)
        .map(|c| c["what"].as_str().unwrap().to_string())
        .collect()
}

/// The checks v6 fails on these policies, as docs/arena.md reports them (v5's one,
/// 5m_vs_6m's 0.44 step from 7 to 8, is what v6 changed).
const KNOWN_FAILURES: [&str; 0] = [];

#[test]
fn ladder_v6_grades_the_archived_policies() {
    let file = concat!(env!("CARGO_MANIFEST_DIR"), "/results/ladder-policies.toml");
    let out = clmarl(&["grade-ladder", file, "--ladder", "v6", "--json"]);
    // Exit status 1 is a failed check; anything else is an error.
    assert!(matches!(out.status.code(), Some(0 | 1)), "{}", text(&out));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let checks = v["checks"].as_array().unwrap();
    let policies = v["policies"].as_array().unwrap();
    assert!(policies.len() >= 69, "{} policies", policies.len());
    let what = |c: &serde_json::Value| c["what"].as_str().unwrap().to_string();
    let failed: Vec<String> = checks
        .iter()
        .filter(|c| !c["passed"].as_bool().unwrap())
        .map(what)
        .collect();
    for f in &failed {
        assert!(KNOWN_FAILURES.contains(&f.as_str()), "a new failure: {f}");
    }
    // Every kind of check was made: per map (masters, median steps, level 10), for the
    // early policies, and for every policy.
    for map in ["8m", "5m_vs_6m", "2s3z"] {
        let of_map = checks
            .iter()
            .filter(|c| what(c).starts_with(&format!("{map}: ")))
            .count();
        assert_eq!(of_map, 4, "{map}");
    }
    let early = checks
        .iter()
        .filter(|c| what(c).contains("(early): each of levels 1-3"))
        .count();
    assert!(early >= 7, "{early} early policies");
    let monotone = checks
        .iter()
        .filter(|c| what(c).ends_with("no level harder than the one above it beyond noise"))
        .count();
    assert_eq!(monotone, policies.len());
}

/// The checks ladder v7 fails on its policies, as docs/arena.md ("v7") reports them: one
/// 5m_vs_6m policy of seven trained on SC2's mechanics masters level 7 at 128 greedy
/// episodes (QMIX at 1-2M env steps wins 0.63-0.91 there), and the 8m masters, all held out
/// (seed 1 never mastered 7), keep 0.35 in median at level 10.
const KNOWN_V7_FAILURES: [&str; 2] = [
    "5m_vs_6m: at least 3 policies master level 7",
    "8m: the masters' median at level 10 is at most 0.2",
];

#[test]
fn ladder_v7_grades_its_policies_on_sc2s_mechanics() {
    let file = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/results/ladder-v7-policies.toml"
    );
    let out = clmarl(&["grade-ladder", file, "--ladder", "v7", "--json"]);
    assert!(matches!(out.status.code(), Some(0 | 1)), "{}", text(&out));
    // Every policy played the mechanics v7 was graded on: nothing to say about it.
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(!said.contains("was graded on"), "{said}");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let checks = v["checks"].as_array().unwrap();
    let policies = v["policies"].as_array().unwrap();
    let held_out = policies
        .iter()
        .filter(|p| p["name"].as_str().unwrap().contains("held out for v7"))
        .count();
    assert!(
        policies.len() >= 20 && held_out >= 9,
        "{} policies, {held_out} held out",
        policies.len()
    );
    let failed: Vec<&str> = checks
        .iter()
        .filter(|c| !c["passed"].as_bool().unwrap())
        .map(|c| c["what"].as_str().unwrap())
        .collect();
    assert_eq!(
        failed, KNOWN_V7_FAILURES,
        "the failures docs/arena.md reports changed"
    );
    // The same policies on v6's table, which v7 replaced: the step from 7 to 8 is a cliff.
    let out = clmarl(&["grade-ladder", file, "--ladder", "v6", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let cliff = v["checks"].as_array().unwrap().iter().any(|c| {
        c["what"] == "2s3z: no step of the masters' median drops more than 0.4"
            && c["passed"] == false
    });
    assert!(
        cliff,
        "v6 on SC2's mechanics no longer drops 2s3z's masters by more than 0.4"
    );
}

/// The checks ladder v8 fails on its policies (docs/arena.md, "v8"): v7's 26 and 20 held-out
/// policies trained after v8's rule. With three 2M-step 5m_vs_6m seeds among them, 5m_vs_6m
/// has masters enough, and its masters, like 8m's, beat level 10 more often than 0.2; one
/// 5m_vs_6m policy loses to timeouts at level 1. v7 fails the same checks on them, so v8 fails
/// none that v7 passes, the rule by which it became the default.
const KNOWN_V8_FAILURES: [&str; 3] = [
    "5m_vs_6m: the masters' median at level 10 is at most 0.2",
    "8m: the masters' median at level 10 is at most 0.2",
    "5m_vs_6m s6 992k [held out for v8]: no level harder than the one above it beyond noise",
];

#[test]
fn ladder_v8_grades_its_held_out_policies_as_v7_does_and_no_worse() {
    let failed_on = |ladder: &str| -> (Vec<String>, usize) {
        let v = grade("ladder-v8-policies.toml", ladder);
        let held_out = v["policies"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|p| p["name"].as_str().unwrap().contains("held out for v8"))
            .count();
        (failed(&v), held_out)
    };
    let (v8, held_out) = failed_on("v8");
    assert!(held_out >= 15, "{held_out} held out");
    assert_eq!(
        v8, KNOWN_V8_FAILURES,
        "the failures docs/arena.md reports changed"
    );
    let (v7, _) = failed_on("v7");
    assert_eq!(v7, v8, "v8 fails a check v7 passes, or the reverse");
}

/// The one check ladder v10 fails on its policies (docs/arena.md, "v10"): the 46 of v8's
/// list it was set on and 11 held-out policies trained after its rule. Its levels 1-7 are
/// v8's, so the 5m_vs_6m policy that loses to timeouts at level 1 fails as on v8; every
/// map's checks pass. On the same 57 v8 fails that check and three more, so v10 fails
/// none that v8 passes and fewer, the rule by which it became the default.
const KNOWN_V10_FAILURES: [&str; 1] =
    ["5m_vs_6m s6 992k [tuned on for v10]: no level harder than the one above it beyond noise"];

const KNOWN_V8_FAILURES_ON_V10S_POLICIES: [&str; 4] = [
    "5m_vs_6m: the masters' median at level 10 is at most 0.2",
    "8m: no step of the masters' median drops more than 0.4",
    "8m: the masters' median at level 10 is at most 0.2",
    "5m_vs_6m s6 992k [tuned on for v10]: no level harder than the one above it beyond noise",
];

#[test]
fn ladder_v10_grades_its_held_out_policies_and_fails_fewer_checks_than_v8() {
    let graded = |ladder: &str| grade("ladder-v10-policies.toml", ladder);
    let v10 = graded("v10");
    let policies = v10["policies"].as_array().unwrap();
    let held_out = policies
        .iter()
        .filter(|p| p["name"].as_str().unwrap().contains("held out for v10"))
        .count();
    assert_eq!((policies.len(), held_out), (57, 11));
    assert_eq!(
        failed(&v10),
        KNOWN_V10_FAILURES,
        "the failures docs/arena.md reports changed"
    );
    let v8 = failed(&graded("v8"));
    assert_eq!(v8, KNOWN_V8_FAILURES_ON_V10S_POLICIES);
    assert!(failed(&v10).iter().all(|f| v8.contains(f)));
}

/// The march of levels 1-6 re-set on v10's 57 policies by three candidates, each rule
/// written before its grading (docs/arena.md, "v11" to "v13"). Counted out of the enemy's
/// scan range (v11) or in steps nothing landed (v12), the march starts as a fight begins
/// and 5m_vs_6m seed 6's 390k policy loses levels 5-6; v13 marches where v10 does and on
/// a fight that stopped, fails no check, and ends the stalemates the 992k policy lost
/// level 1 to (0.89 on v10). Levels 7-10 are v10's on all three, to the episode.
#[test]
fn ladder_v13_passes_every_check_on_v10s_policies_where_v11_and_v12_march_on_fights() {
    let graded = |ladder: &str| grade("ladder-v10-policies.toml", ladder);
    let marched_on =
        "5m_vs_6m s6 390k [tuned on for v10]: no level harder than the one above it beyond noise";
    let (v10, v11, v12, v13) = (graded("v10"), graded("v11"), graded("v12"), graded("v13"));
    assert_eq!(failed(&v11), [marched_on]);
    assert_eq!(failed(&v12), [marched_on]);
    assert_eq!(failed(&v13), Vec::<String>::new());
    // Per policy: levels 7-10 the same as v10's on every candidate, and v13 wins at
    // least as often as v10 at 1-6 (its march only ends games that stopped).
    let win_rates = |v: &serde_json::Value| -> Vec<(String, Vec<f64>)> {
        v["policies"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| {
                let rates = p["win_rates"].as_array().unwrap();
                (
                    p["name"].as_str().unwrap().to_string(),
                    rates.iter().map(|r| r.as_f64().unwrap()).collect(),
                )
            })
            .collect()
    };
    let base = win_rates(&v10);
    for candidate in [&v11, &v12, &v13] {
        for ((name, a), (_, b)) in base.iter().zip(win_rates(candidate)) {
            assert_eq!(a[6..], b[6..], "{name}: levels 7-10 differ from v10's");
        }
    }
    let mut gained = 0;
    for ((name, a), (_, b)) in base.iter().zip(win_rates(&v13)) {
        for level in 0..6 {
            assert!(
                b[level] >= a[level] - 0.02,
                "{name} level {}: {} on v13, {} on v10",
                level + 1,
                b[level],
                a[level]
            );
        }
        gained += usize::from(b[..6].iter().zip(&a[..6]).any(|(x, y)| x > y));
        if name.starts_with("5m_vs_6m s6 992k") {
            assert!(
                a[0] < 0.9 && b[0] > 0.95,
                "{name}: {} on v10, {} on v13",
                a[0],
                b[0]
            );
        }
    }
    assert!(gained >= 10, "v13 changed {gained} policies' levels 1-6");
    // Held out: the CL-MARL screen's last policies, named before their grading. No
    // master among them, so the map's mastery check fails on both; v13 fails nothing more.
    let graded_held_out =
        |ladder: &str| failed(&grade("ladder-v13-held-out-policies.toml", ladder));
    let no_masters = ["5m_vs_6m: at least 3 policies master level 7"];
    assert_eq!(graded_held_out("v10"), no_masters);
    assert_eq!(graded_held_out("v13"), no_masters);
}

/// `grade-ladder --rates` runs the checks on win rates measured before (or composed from
/// per-level readings, as `scripts/ladder-map-drafts.py` composes drafts), without a game.
#[test]
fn grade_ladder_checks_win_rates_it_is_given() {
    let dir = tempfile::tempdir().unwrap();
    let policy = |name: &str, early: bool, rates: [f64; 10]| serde_json::json!({"name": name, "map": "8m", "early": early, "win_rates": rates, "episodes": 128});
    let graded = |top: f64| -> (Option<i32>, serde_json::Value) {
        let rates = serde_json::json!({ "policies": [
            policy("a", false, [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.95, 0.7, 0.45, top]),
            policy("b", false, [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.97, 0.75, 0.5, top]),
            policy("c", false, [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.92, 0.6, 0.4, top]),
            policy("d", true, [1.0, 0.95, 0.9, 0.8, 0.6, 0.4, 0.3, 0.1, 0.0, 0.0]),
        ]});
        let file = dir.path().join(format!("rates-{top}.json"));
        std::fs::write(&file, rates.to_string()).unwrap();
        let out = clmarl(&["grade-ladder", file.to_str().unwrap(), "--rates", "--json"]);
        (
            out.status.code(),
            serde_json::from_slice(&out.stdout).unwrap(),
        )
    };
    let (code, v) = graded(0.1);
    assert_eq!((code, failed(&v)), (Some(0), vec![]));
    assert_eq!(v["policies"].as_array().unwrap().len(), 4);
    assert_eq!(v["maps"][0]["masters"], 3);
    assert_eq!(
        v["maps"][0]["median_7_to_10"],
        serde_json::json!([0.95, 0.7, 0.45, 0.1])
    );
    let (code, v) = graded(0.3);
    assert_eq!(code, Some(1));
    assert_eq!(
        failed(&v),
        ["8m: the masters' median at level 10 is at most 0.2"]
    );
    // Bad input says what it wants.
    let bad = dir.path().join("bad.json");
    std::fs::write(&bad, r#"{"policies": [{"name": "x", "map": "8m", "early": false, "win_rates": [2,0,0,0,0,0,0,0,0,0], "episodes": 8}]}"#).unwrap();
    let out = clmarl(&["grade-ladder", bad.to_str().unwrap(), "--rates"]);
    assert!(!out.status.success());
    assert!(
        text(&out).contains("win rates from 0 to 1"),
        "{}",
        text(&out)
    );
    std::fs::write(&bad, "{}").unwrap();
    let out = clmarl(&["grade-ladder", bad.to_str().unwrap(), "--rates"]);
    assert!(text(&out).contains("holds no win rates"), "{}", text(&out));
}
