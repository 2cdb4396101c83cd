//! The arena's featurisation equals SMAC's own on the ground-truth vectors (tests/data).

use clmarl::arena::conformance::{check, parse};
use std::path::PathBuf;
use std::process::Command;

fn vectors() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/smac_featurisation.json")
}

#[test]
fn every_map_in_the_shared_vectors_matches_exactly() {
    let text =
        std::fs::read_to_string(vectors()).expect("tests/data holds the ground-truth vectors");
    let file = parse(&text).unwrap();
    let reports = check(&file).unwrap();
    let maps: Vec<_> = reports.iter().map(|r| r.map.as_str()).collect();
    assert_eq!(maps, ["2s3z", "3m", "3s_vs_5z", "8m", "MMM2"]);
    for r in &reports {
        assert_eq!(r.cases, 12);
        assert!(r.passed(), "{}: {:?}", r.map, r.first_mismatch);
        assert!(r.max_obs_diff < 1e-5 && r.max_state_diff < 1e-5);
        assert_eq!(r.avail_mismatches, 0);
    }
}

#[test]
fn the_cli_exits_nonzero_on_a_mismatch_and_names_it() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(vectors()).unwrap();
    let mut json: serde_json::Value = serde_json::from_str(&text).unwrap();
    // Corrupt one feature: 3m, case 0, agent 1, obs index 18 = 4 + 2 * 5 + 4 (enemy 2's
    // health, 0.134444 in the file).
    json["maps"]["3m"]["cases"][0]["obs"][1][18] = serde_json::json!(0.5);
    let path = dir.path().join("bad.json");
    std::fs::write(&path, serde_json::to_string(&json).unwrap()).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_clmarl"))
        .args(["conformance", path.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("enemy 2 health"), "{stdout}");
    let ok = Command::new(env!("CARGO_BIN_EXE_clmarl"))
        .args(["conformance", vectors().to_str().unwrap()])
        .output()
        .unwrap();
    assert!(ok.status.success());
    std::fs::write(dir.path().join("m.json"), "{").unwrap();
    let bad = Command::new(env!("CARGO_BIN_EXE_clmarl"))
        .args(["conformance", dir.path().join("m.json").to_str().unwrap()])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&bad.stderr).contains("malformed conformance file"));
}

fn smacv2_vectors() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/smacv2_featurisation.json")
}

/// SMACv2's own featurisation (scripts/smacv2-vectors.py ran its code on these units):
/// the generated scenarios at its scenario options and variants, and classic maps where
/// SMACv2's code runs; where it raises, the file says what and the map is not compared.
#[test]
fn every_smacv2_map_matches_smacv2s_own_code() {
    let text =
        std::fs::read_to_string(smacv2_vectors()).expect("tests/data holds SMACv2's vectors");
    let reports = check(&parse(&text).unwrap()).unwrap();
    let compared: Vec<_> = reports
        .iter()
        .filter(|r| r.skipped.is_none())
        .map(|r| r.map.as_str())
        .collect();
    assert_eq!(
        compared,
        [
            "3m",
            "3s_vs_5z",
            "8m_vs_9m",
            "protoss_5_vs_5",
            "protoss_5_vs_5+conic_fov",
            "protoss_5_vs_5+unobserved_types",
            "terran_10_vs_11",
            "terran_10_vs_11+conic_fov",
            "terran_5_vs_5",
            "terran_5_vs_5+fully_observable",
            "zerg_5_vs_5",
            "zerg_5_vs_5+enemy_mask",
            "zerg_5_vs_5+prob_obs_enemy_0",
        ]
    );
    for r in &reports {
        match &r.skipped {
            Some(why) => assert!(
                (r.map == "2s3z" && why.starts_with("IndexError"))
                    || (r.map == "8m_vs_9m+unit_ranges" && why.starts_with("KeyError")),
                "{}: {why}",
                r.map
            ),
            None => {
                assert_eq!(r.cases, 12, "{}", r.map);
                assert!(r.passed(), "{}: {:?}", r.map, r.first_mismatch);
            }
        }
    }
    // The spotting state is compared too: a changed spotter is named.
    let mut json: serde_json::Value = serde_json::from_str(&text).unwrap();
    let case = &mut json["maps"]["zerg_5_vs_5"]["cases"][1];
    let tags = case["enemy_tags_after"].as_array_mut().unwrap();
    tags[0] = match tags[0].as_u64() {
        Some(a) => serde_json::json!((a + 1) % 5),
        None => serde_json::json!(0),
    };
    let reports = check(&parse(&json.to_string()).unwrap()).unwrap();
    let zerg = reports.iter().find(|r| r.map == "zerg_5_vs_5").unwrap();
    let m = zerg
        .first_mismatch
        .as_ref()
        .expect("a changed spotter is a mismatch");
    assert_eq!((m.case, m.what.as_str(), m.index), (1, "spotting", 0));
}
