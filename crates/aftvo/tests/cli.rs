//! End-to-end tests of the `aftvo` binary: evaluation output, errors on bad input, plots.

mod common;

use common::*;

#[test]
fn rpe_json_is_one_object_with_the_documented_keys() {
    let d = fixtures();
    let out = aftvo(&[
        "eval",
        "rpe",
        "--gt",
        s(&d.join("synth_tum_gt.txt")),
        "--est",
        s(&d.join("synth_tum_est.txt")),
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    assert_eq!(text.trim().lines().count(), 1);
    let v: serde_json::Value = serde_json::from_str(text.trim()).unwrap();
    // The documented key order (serde_json::Value sorts keys, so look at the text itself).
    let keys = [
        "metric", "relation", "n", "rmse", "mean", "median", "std", "min", "max", "sse",
    ];
    let positions: Vec<usize> = keys
        .iter()
        .map(|k| text.find(&format!("\"{k}\":")).unwrap())
        .collect();
    assert!(positions.windows(2).all(|w| w[0] < w[1]), "{text}");
    assert_eq!(v.as_object().unwrap().len(), keys.len());
    assert_eq!(v["metric"], "rpe");
    assert_eq!(v["relation"], "trans");
    assert!(v["n"].as_u64().unwrap() > 300);
    assert!(v["rmse"].as_f64().unwrap() > 0.0);
}

#[test]
fn table_output_names_the_metric() {
    let d = fixtures();
    let out = aftvo(&[
        "eval",
        "ape",
        "--gt",
        s(&d.join("synth_kitti_gt.txt")),
        "--est",
        s(&d.join("synth_kitti_est.txt")),
        "--align",
        "sim3",
    ]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("APE w.r.t. translation part (m)"), "{text}");
    assert!(text.contains("Sim(3)"));
    assert!(text.contains("rmse"));
}

#[test]
fn bad_input_exits_non_zero_with_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.tum");
    std::fs::write(&bad, "0 0 0 0 0 0 0 1\n1 0 0 0 0 0 oops 1\n").unwrap();
    let d = fixtures();
    let out = aftvo(&[
        "eval",
        "rpe",
        "--gt",
        s(&bad),
        "--est",
        s(&d.join("synth_tum_est.txt")),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains("bad.tum:2:"), "{err}");
    assert!(err.contains("expected a number"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    let out = aftvo(&[
        "eval",
        "ape",
        "--gt",
        "/no/such.txt",
        "--est",
        "/no/such.txt",
    ]);
    assert!(!out.status.success());
    assert!(
        String::from_utf8(out.stderr)
            .unwrap()
            .contains("/no/such.txt")
    );
}

#[test]
fn mismatched_lengths_without_timestamps_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a.txt");
    let b = dir.path().join("b.txt");
    std::fs::write(&a, "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 1 0 1 0 0 0 0 1 0\n").unwrap();
    std::fs::write(&b, "1 0 0 0 0 1 0 0 0 0 1 0\n").unwrap();
    let out = aftvo(&["eval", "rpe", "--gt", s(&a), "--est", s(&b)]);
    assert!(!out.status.success());
    assert!(
        String::from_utf8(out.stderr)
            .unwrap()
            .contains("same number of poses")
    );
}

#[test]
fn plots_png_and_svg() {
    let d = fixtures();
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("traj.png");
    let svg = dir.path().join("err.svg");
    let out = aftvo(&[
        "plot",
        "traj",
        "--gt",
        s(&d.join("synth_tum_gt.txt")),
        "--est",
        s(&d.join("synth_tum_est.txt")),
        "--align",
        "se3",
        "--out",
        s(&png),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    let out = aftvo(&[
        "plot",
        "error",
        "--gt",
        s(&d.join("synth_tum_gt.txt")),
        "--est",
        s(&d.join("synth_tum_est.txt")),
        "--metric",
        "rpe",
        "--out",
        s(&svg),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&svg).unwrap();
    assert!(text.contains("<svg") && text.contains("RPE"));
    let out = aftvo(&[
        "plot",
        "traj",
        "--gt",
        s(&d.join("synth_tum_gt.txt")),
        "--est",
        s(&d.join("synth_tum_est.txt")),
        "--out",
        s(&dir.path().join("x.jpg")),
    ]);
    assert!(!out.status.success());
}

#[test]
fn kitti_metric_of_orb_slam2_on_sequence_00_matches_its_publication() {
    // ORB-SLAM2 (Mur-Artal & Tardós 2017, Table II, stereo): KITTI 00 t_rel 0.70 %, r_rel 0.25 deg/100 m.
    let Some(d) = shared_trajectories() else {
        return;
    };
    let out = aftvo(&[
        "eval",
        "kitti",
        "--gt",
        s(&d.join("KITTI_00_gt.txt")),
        "--est",
        s(&d.join("KITTI_00_ORB.txt")),
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let t = v["t_err_pct"].as_f64().unwrap();
    let r = v["r_err_deg_per_100m"].as_f64().unwrap();
    assert!((t - 0.70).abs() < 0.005, "t_err {t}");
    assert!((r - 0.25).abs() < 0.005, "r_err {r}");
    assert_eq!(v["segments"].as_array().unwrap().len(), 8);
}

#[test]
fn help_teaches() {
    let out = aftvo(&["eval", "rpe", "--help"]);
    let text = String::from_utf8(out.stdout).unwrap();
    for needle in [
        "--delta-unit",
        "--all-pairs",
        "--align",
        "ossible values",
        "--max-diff",
    ] {
        assert!(text.contains(needle), "missing {needle} in:\n{text}");
    }
}
