//! End-to-end: `aftvo baseline ekf|interp|single`, `aftvo experiment paper`, `aftvo demo`.

mod common;

use common::*;
use std::path::Path;

fn synth(dir: &Path, sequences: &str, seconds: &str) -> std::path::PathBuf {
    let data = dir.join("data");
    ok(&aftvo(&[
        "synth",
        "--sequences",
        sequences,
        "--seconds",
        seconds,
        "--seed",
        "4",
        "--split",
        "train=0.5,val=0.2,test=0.3",
        "--out",
        s(&data),
    ]));
    data
}

fn tum_files(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tum"))
        .collect();
    v.sort();
    v
}

#[test]
fn baselines_write_trajectories_and_the_ekf_saves_its_tuning() {
    let dir = tempfile::tempdir().unwrap();
    let data = synth(dir.path(), "10", "6");
    let ekf = dir.path().join("ekf");
    let out = aftvo(&["baseline", "ekf", "--data", s(&data), "--out", s(&ekf)]);
    ok(&out);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("best of 98"), "{err}");
    let toml = std::fs::read_to_string(ekf.join("ekf.toml")).unwrap();
    assert!(
        toml.contains("q_linear") && toml.contains("q_angular"),
        "{toml}"
    );
    let csv = std::fs::read_to_string(ekf.join("tuning.csv")).unwrap();
    assert_eq!(csv.lines().count(), 99);
    let files = tum_files(&ekf);
    assert!(!files.is_empty());
    // The saved choice reproduces the run exactly.
    let again = dir.path().join("ekf2");
    ok(&aftvo(&[
        "baseline",
        "ekf",
        "--data",
        s(&data),
        "--config",
        s(&ekf.join("ekf.toml")),
        "--out",
        s(&again),
    ]));
    for f in &files {
        assert_eq!(
            std::fs::read(ekf.join(f)).unwrap(),
            std::fs::read(again.join(f)).unwrap()
        );
    }
    let interp = dir.path().join("interp");
    ok(&aftvo(&[
        "baseline",
        "interp",
        "--data",
        s(&data),
        "--out",
        s(&interp),
    ]));
    let single = dir.path().join("single");
    ok(&aftvo(&[
        "baseline",
        "single",
        "--data",
        s(&data),
        "--camera",
        "CAM_BACK",
        "--out",
        s(&single),
    ]));
    let smoother = dir.path().join("smoother");
    ok(&aftvo(&[
        "baseline",
        "smoother",
        "--data",
        s(&data),
        "--config",
        s(&ekf.join("ekf.toml")),
        "--lag",
        "0.5",
        "--out",
        s(&smoother),
    ]));
    assert_eq!(tum_files(&interp), files);
    assert_eq!(tum_files(&single), files);
    assert_eq!(tum_files(&smoother), files);
    let bad = aftvo(&[
        "baseline",
        "smoother",
        "--data",
        s(&data),
        "--lag",
        "-1",
        "--out",
        s(&smoother),
    ]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("lag"));
    // Every output evaluates against its ground truth.
    let seq = files[0].trim_end_matches(".tum");
    let gt = data.join(seq).join("gt.tum");
    for d in [&ekf, &interp, &single, &smoother] {
        let j = ok(&aftvo(&[
            "eval",
            "rpe",
            "--gt",
            s(&gt),
            "--est",
            s(&d.join(&files[0])),
            "--json",
        ]));
        let v: serde_json::Value = serde_json::from_str(&j).unwrap();
        assert!(v["rmse"].as_f64().unwrap() < 0.5, "{j}");
    }
    // Errors say what was wrong.
    let bad = aftvo(&[
        "baseline",
        "ekf",
        "--data",
        s(&data),
        "--cameras",
        "CAM_NOPE",
        "--out",
        s(&ekf),
    ]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("CAM_NOPE"));
    let cfg = dir.path().join("bad.toml");
    std::fs::write(&cfg, "q_linear = \"fast\"\n").unwrap();
    let bad = aftvo(&[
        "baseline",
        "ekf",
        "--data",
        s(&data),
        "--config",
        s(&cfg),
        "--out",
        s(&ekf),
    ]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("bad.toml"));
}

#[test]
fn experiment_paper_writes_every_table_and_reuses_its_runs() {
    let dir = tempfile::tempdir().unwrap();
    let data = synth(dir.path(), "10", "6");
    let cfg = dir.path().join("tiny.toml");
    std::fs::write(&cfg, TINY_AFT).unwrap();
    let rep = dir.path().join("report");
    let args = [
        "experiment",
        "paper",
        "--data",
        s(&data),
        "--config",
        s(&cfg),
        "--out",
        s(&rep),
    ];
    ok(&aftvo(&args));
    let md = std::fs::read_to_string(rep.join("REPORT.md")).unwrap();
    for section in [
        "## Table I",
        "## Table II",
        "## Table III",
        "cameras lost at test time",
        "the `ideal` preset",
        "## Training runs",
        "| F+FR+FL+B |",
        "| −D-Equi |",
        "| EKF |",
    ] {
        assert!(md.contains(section), "missing {section:?} in\n{md}");
    }
    for f in [
        "results.csv",
        "results.json",
        "traj_daylight.png",
        "degradation.png",
        "ekf/ekf.toml",
        "runs/all/best.safetensors",
        "runs/ideal-all/best.safetensors",
        "runs/d-none/best.safetensors",
    ] {
        assert!(rep.join(f).exists(), "missing {f}");
    }
    let csv = std::fs::read_to_string(rep.join("results.csv")).unwrap();
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(rep.join("results.json")).unwrap()).unwrap();
    let rows = json["rows"].as_array().unwrap();
    assert_eq!(rows.len() + 1, csv.lines().count());
    assert_eq!(json["runs"].as_array().unwrap().len(), 10);
    for r in rows {
        let rmse = r["rmse"].as_f64().unwrap();
        assert!(rmse.is_finite() && rmse > 0.0, "{r}");
    }
    // A row of the report is what `aftvo eval rpe` says about the written trajectory.
    let index: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(data.join("dataset.json")).unwrap()).unwrap();
    let test: Vec<String> = index["sequences"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["split"] == "test")
        .map(|e| e["name"].as_str().unwrap().to_string())
        .collect();
    let (mut sse, mut n) = (0.0, 0.0);
    for name in &test {
        let j = ok(&aftvo(&[
            "eval",
            "rpe",
            "--gt",
            s(&data.join(name).join("gt.tum")),
            "--est",
            s(&rep.join("traj/ekf").join(format!("{name}.tum"))),
            "--json",
        ]));
        let v: serde_json::Value = serde_json::from_str(&j).unwrap();
        sse += v["sse"].as_f64().unwrap();
        n += v["n"].as_f64().unwrap();
    }
    let ekf_row = rows
        .iter()
        .find(|r| r["table"] == "III" && r["method"] == "EKF" && r["condition"] == "all")
        .unwrap();
    let rmse = ekf_row["rmse"].as_f64().unwrap();
    assert!(((sse / n).sqrt() - rmse).abs() < 1e-9 * rmse, "{rmse}");
    // A second run trains nothing and reproduces the numbers.
    let out = aftvo(&args);
    ok(&out);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("training AFT"), "{err}");
    assert!(err.contains("reusing"), "{err}");
    assert_eq!(
        std::fs::read_to_string(rep.join("results.csv")).unwrap(),
        csv
    );
    // With seeds: the first seed's runs (the configuration's seed, 0) are reused, the second's
    // trained; the AFT's rows average both and carry their spread, the EKF's train nothing.
    let mut seeded = args.to_vec();
    seeded.extend([
        "--seeds",
        "0,7",
        "--tables",
        "2",
        "--no-ideal",
        "--no-degradation",
    ]);
    let out = aftvo(&seeded);
    ok(&out);
    let err = String::from_utf8_lossy(&out.stderr);
    for trained in ["all-seed7", "d-equi-seed7", "d-none-seed7", "no-se-seed7"] {
        assert!(err.contains(&format!("training AFT {trained} ")), "{err}");
    }
    assert!(!err.contains("training AFT all "), "{err}");
    let cfg7 = std::fs::read_to_string(rep.join("runs/no-se-seed7/config.toml")).unwrap();
    assert!(cfg7.contains("seed = 7") && cfg7.contains("source_encoding = false"));
    let csv = std::fs::read_to_string(rep.join("results.csv")).unwrap();
    let head: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let col = |name: &str| head.iter().position(|h| *h == name).unwrap();
    for line in csv.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        assert!(line.starts_with("II,"), "{line}");
        assert_eq!(f[col("seeds")], "2", "{line}");
        assert!(f[col("rmse_sd_m")].parse::<f64>().unwrap() >= 0.0, "{line}");
    }
    let md = std::fs::read_to_string(rep.join("REPORT.md")).unwrap();
    assert!(md.contains("seeds 0, 7: every AFT variant"), "{md}");
    assert!(
        ["**holds**", "**does not hold**", "**within the spread**"]
            .iter()
            .any(|v| md.contains(&format!("−D-None beats −D-Equi — {v}"))),
        "{md}"
    );
    // --seeds and --seed contradict each other; a seed twice is refused.
    let mut both = seeded.clone();
    both.extend(["--seed", "3"]);
    let bad = aftvo(&both);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--seed"));
    let mut twice = args.to_vec();
    twice.extend(["--seeds", "7,7", "--tables", "2"]);
    let bad = aftvo(&twice);
    assert!(!bad.status.success());
    let e = String::from_utf8_lossy(&bad.stderr);
    assert!(e.contains("seed 7 is given twice"), "{e}");
}

#[test]
fn demo_runs_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("tiny.toml");
    std::fs::write(&cfg, TINY_AFT).unwrap();
    let out_dir = dir.path().join("demo-out");
    let out = aftvo(&[
        "demo",
        "--out",
        s(&out_dir),
        "--sequences",
        "10",
        "--seconds",
        "5",
        "--epochs",
        "1",
        "--windows-per-epoch",
        "16",
        "--config",
        s(&cfg),
    ]);
    ok(&out);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("AFT-VO") && err.contains("EKF") && err.contains("REPORT.md"),
        "{err}"
    );
    // It ends with the whole-trajectory figures beside the per-step one, at equal look-ahead.
    for needle in [
        "APE",
        "RPE/50 m",
        "heading",
        "path err",
        "AFT-VO, causal",
        "RTS smoother",
    ] {
        assert!(err.contains(needle), "missing {needle} in:\n{err}");
    }
    let md = std::fs::read_to_string(out_dir.join("REPORT.md")).unwrap();
    assert!(md.contains("## Table III"));
    assert!(!md.contains("## Table I "));
    assert!(out_dir.join("data/dataset.json").exists());
    assert!(out_dir.join("traj_daylight.png").exists());
}
