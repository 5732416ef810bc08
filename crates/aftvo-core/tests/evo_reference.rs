//! Reproduces every case of `../shared/data/trajectories/evo_reference.json` (evo 1.38's own
//! numbers on real KITTI 00 and TUM fr2/desk trajectories) to a relative error below 1e-6.
//!
//! Without `../shared` (a user's clone) the test skips with a message; with `CI=true` it fails.

use aftvo_core::align::Alignment;
use aftvo_core::eval::{EvalOptions, evaluate_ape, evaluate_rpe};
use aftvo_core::formats::{Format, read_trajectory};
use aftvo_core::metrics::{DeltaUnit, PoseRelation, RpeOptions, Statistics};
use aftvo_core::sync::SyncOptions;
use serde_json::Value;
use std::path::{Path, PathBuf};

fn shared_dir() -> Option<PathBuf> {
    if let Ok(p) = std::env::var("AFTVO_SHARED") {
        return Some(PathBuf::from(p));
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared");
    if root.is_dir() {
        return Some(root);
    }
    if std::env::var("CI").is_ok_and(|v| v == "true") {
        panic!("../shared is missing but CI=true: the evo cross-check must run in CI");
    }
    eprintln!("skipping: ../shared not found (set AFTVO_SHARED to run the evo cross-check)");
    None
}

fn rel_err(a: f64, b: f64) -> f64 {
    if a == b {
        0.0
    } else {
        (a - b).abs() / b.abs().max(1e-300)
    }
}

#[test]
fn reproduces_every_evo_reference_case() {
    let Some(shared) = shared_dir() else { return };
    let dir = shared.join("data/trajectories");
    let text = std::fs::read_to_string(dir.join("evo_reference.json")).expect("evo_reference.json");
    let cases: Vec<Value> = serde_json::from_str(&text).expect("valid JSON");
    assert!(!cases.is_empty());
    for case in &cases {
        let name = case["name"].as_str().unwrap_or("?");
        let s = |k: &str| case.get(k).and_then(Value::as_str);
        let f = |k: &str| case.get(k).and_then(Value::as_f64);
        let fmt = |k: &str| s(k).map(|v| v.parse::<Format>().expect("format"));
        let times = |k: &str| s(k).map(|v| dir.join(v));
        let gt = read_trajectory(
            &dir.join(s("gt").unwrap()),
            fmt("gt_format"),
            times("gt_times").as_deref(),
        )
        .unwrap_or_else(|e| panic!("{name}: {e}"));
        let est = read_trajectory(
            &dir.join(s("est").unwrap()),
            fmt("est_format"),
            times("est_times").as_deref(),
        )
        .unwrap_or_else(|e| panic!("{name}: {e}"));
        let relation: PoseRelation = s("relation").unwrap_or("trans").parse().unwrap();
        let opts = EvalOptions {
            sync: SyncOptions {
                max_diff_s: f("max_diff").unwrap_or(0.01),
                offset_s: f("offset").unwrap_or(0.0),
            },
            alignment: s("align").unwrap_or("none").parse::<Alignment>().unwrap(),
            n_to_align: None,
        };
        let stats: Statistics = match s("metric").unwrap() {
            "rpe" => {
                let rpe_opts = RpeOptions {
                    relation,
                    delta: f("delta").unwrap_or(1.0),
                    delta_unit: s("delta_unit")
                        .unwrap_or("frames")
                        .parse::<DeltaUnit>()
                        .unwrap(),
                    all_pairs: case
                        .get("all_pairs")
                        .and_then(Value::as_bool)
                        .unwrap_or(false),
                    ..Default::default()
                };
                evaluate_rpe(&gt, &est, &opts, &rpe_opts).unwrap().1.stats
            }
            "ape" => evaluate_ape(&gt, &est, &opts, relation).unwrap().1.stats,
            m => panic!("{name}: unknown metric {m}"),
        };
        let expected = &case["stats"];
        assert_eq!(stats.n as u64, case["n"].as_u64().unwrap(), "{name}: n");
        for (key, ours) in stats.named() {
            let theirs = expected[key].as_f64().unwrap();
            let e = rel_err(ours, theirs);
            assert!(
                e < 1e-6,
                "{name}: {key} = {ours}, evo {theirs} (relative error {e:.2e})"
            );
            eprintln!("{name:>24} {key:>6}: aftvo {ours:.15e} evo {theirs:.15e} rel {e:.1e}");
        }
    }
}
