//! End-to-end tests of `aftvo synth`, `aftvo dataset` and `aftvo measurements`.

mod common;

use common::*;
use std::path::Path;

#[test]
fn synth_then_info_shows_six_cameras_at_twelve_hertz_with_distinct_offsets() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("nusc");
    ok(&aftvo(&[
        "synth",
        "--preset",
        "nuscenes",
        "--sequences",
        "3",
        "--seconds",
        "20",
        "--seed",
        "7",
        "--out",
        s(&out),
    ]));
    let text = ok(&aftvo(&["dataset", "info", s(&out), "--json"]));
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let seqs = v.as_array().unwrap();
    assert_eq!(seqs.len(), 3);
    for seq in seqs {
        let cams = seq["cameras"].as_array().unwrap();
        assert_eq!(cams.len(), 6);
        let raw: Vec<f64> = cams
            .iter()
            .map(|c| {
                let rate = c["mean_rate_hz"].as_f64().unwrap();
                assert!((rate - 12.0).abs() < 0.4, "{c}");
                c["offset_ms"].as_f64().unwrap()
            })
            .collect();
        // Phases relative to the front camera, modulo the 83.3 ms period (the earliest frame of a
        // sequence may belong to any camera when the front camera's first frame is dropped).
        let period = 1000.0 / 12.0;
        let mut offsets: Vec<f64> = raw
            .iter()
            .map(|o| (o - raw[0]).rem_euclid(period))
            .collect();
        offsets.iter_mut().for_each(|o| {
            if *o > period - 2.0 {
                *o -= period
            }
        });
        offsets.sort_by(f64::total_cmp);
        // Staggered inside 50 ms, about 8.3 ms apart.
        for w in offsets.windows(2) {
            assert!(w[1] - w[0] > 5.0, "offsets {offsets:?}");
        }
        assert!(offsets[5] < 50.0, "offsets {offsets:?} (raw {raw:?})");
    }
    // The same seed gives the same bytes; a table is printed without --json.
    let again = dir.path().join("again");
    ok(&aftvo(&[
        "synth",
        "--preset",
        "nuscenes",
        "--sequences",
        "3",
        "--seconds",
        "20",
        "--seed",
        "7",
        "--out",
        s(&again),
    ]));
    for f in [
        "dataset.json",
        "seq_0002/measurements.jsonl",
        "seq_0002/gt.tum",
        "seq_0002/meta.json",
    ] {
        assert_eq!(
            std::fs::read(out.join(f)).unwrap(),
            std::fs::read(again.join(f)).unwrap(),
            "{f}"
        );
    }
    assert!(ok(&aftvo(&["dataset", "info", s(&out)])).contains("CAM_BACK_LEFT"));
}

#[test]
fn synth_rejects_bad_options_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let out = aftvo(&["synth", "--conditions", "sunny=1", "--out", s(dir.path())]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown condition"));
    // The library names the option by its field; the CLI shows the flag.
    for (args, flag) in [
        (
            ["--seconds", "0.5"],
            "--seconds: expected a number in (1, 7200]",
        ),
        (
            ["--gt-rate", "0"],
            "--gt-rate: expected a rate in (0, 1000] Hz",
        ),
        (["--split", "train=2"], "--split: split fractions"),
    ] {
        let out = aftvo(&["synth", args[0], args[1], "--out", s(dir.path())]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(flag), "{err}");
    }
    let cfg = dir.path().join("sim.toml");
    std::fs::write(&cfg, "[model]\nsigma_trans = 1\n").unwrap();
    let out = aftvo(&["synth", "--config", s(&cfg), "--out", s(dir.path())]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("sim.toml") && err.contains("sigma_trans"),
        "{err}"
    );
}

#[test]
fn print_config_is_a_valid_config() {
    let dir = tempfile::tempdir().unwrap();
    let text = ok(&aftvo(&["synth", "--preset", "ideal", "--print-config"]));
    assert!(text.contains("sigma_report_factor = 1.0"));
    let cfg = dir.path().join("c.toml");
    std::fs::write(&cfg, text).unwrap();
    ok(&aftvo(&[
        "synth",
        "--config",
        s(&cfg),
        "--sequences",
        "1",
        "--seconds",
        "5",
        "--out",
        s(&dir.path().join("d")),
    ]));
    // The irregular preset's rig prints with its bursts and outage, and that file makes the same
    // measurements as the preset.
    let text = ok(&aftvo(&[
        "synth",
        "--preset",
        "nuscenes-irregular",
        "--print-config",
    ]));
    assert!(
        text.contains("burst_frames = 6") && text.contains("[[camera.outages]]"),
        "{text}"
    );
    let cfg = dir.path().join("irregular.toml");
    std::fs::write(&cfg, text).unwrap();
    let synth = |extra: &[&str], out: &str| {
        let mut args = vec![
            "synth",
            "--sequences",
            "1",
            "--seconds",
            "20",
            "--seed",
            "3",
        ];
        args.extend_from_slice(extra);
        let out = dir.path().join(out);
        args.extend(["--out", s(&out)]);
        ok(&aftvo(&args));
        std::fs::read(out.join("seq_0000/measurements.jsonl")).unwrap()
    };
    let preset = synth(&["--preset", "nuscenes-irregular"], "p");
    assert_eq!(synth(&["--config", s(&cfg)], "c"), preset);
    assert_ne!(
        synth(&[], "n"),
        preset,
        "the nuscenes preset times its frames differently"
    );
}

#[test]
fn external_vo_outputs_become_a_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("../aftvo-core/tests/data/evo_cases");
    let gt = fixtures.join("synth_tum_gt.txt");
    let est = fixtures.join("synth_tum_est.txt");
    let a = dir.path().join("a.jsonl");
    let b = dir.path().join("b.jsonl");
    let ab = dir.path().join("ab.jsonl");
    ok(&aftvo(&[
        "measurements",
        "from-trajectory",
        "--traj",
        s(&est),
        "--camera",
        "CAM_A",
        "--every",
        "2",
        "--out",
        s(&a),
    ]));
    ok(&aftvo(&[
        "measurements",
        "from-trajectory",
        "--traj",
        s(&est),
        "--camera",
        "CAM_B",
        "--every",
        "2",
        "--phase",
        "1",
        "--out",
        s(&b),
    ]));
    ok(&aftvo(&[
        "measurements",
        "merge",
        s(&a),
        s(&b),
        "--out",
        s(&ab),
    ]));
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(&ab)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 199 + 199);
    assert!(
        lines
            .windows(2)
            .all(|w| w[0]["t"].as_i64() <= w[1]["t"].as_i64())
    );
    let data = dir.path().join("real");
    ok(&aftvo(&[
        "dataset",
        "assemble",
        "--gt",
        s(&gt),
        "--measurements",
        s(&ab),
        "--name",
        "run1",
        "--split",
        "test",
        "--condition",
        "rain",
        "--out",
        s(&data),
    ]));
    let info: serde_json::Value =
        serde_json::from_str(&ok(&aftvo(&["dataset", "info", s(&data), "--json"]))).unwrap();
    assert_eq!(info[0]["name"], "run1");
    assert_eq!(info[0]["condition"], "rain");
    assert_eq!(info[0]["cameras"].as_array().unwrap().len(), 2);
    // A measurement file with a broken line is reported with its line.
    std::fs::write(&a, "{\"camera\":\"X\",\"t_prev\":0}\n").unwrap();
    let out = aftvo(&["measurements", "merge", s(&a), "--out", s(&ab)]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("a.jsonl:1:"));
}

#[test]
fn replays_a_real_trajectory_with_the_kitti_preset() {
    let Some(d) = shared_trajectories() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("kitti");
    ok(&aftvo(&[
        "synth",
        "--preset",
        "kitti",
        "--sequences",
        "2",
        "--seconds",
        "30",
        "--trajectory",
        s(&d.join("KITTI_00_gt.txt")),
        "--times",
        s(&d.join("KITTI_00_gt_times.txt")),
        "--out",
        s(&out),
    ]));
    let info: serde_json::Value =
        serde_json::from_str(&ok(&aftvo(&["dataset", "info", s(&out), "--json"]))).unwrap();
    for cam in info[0]["cameras"].as_array().unwrap() {
        assert!((cam["mean_rate_hz"].as_f64().unwrap() - 10.0).abs() < 1e-6);
        assert!(
            cam["offset_ms"].as_f64().unwrap().abs() < 1e-6,
            "synchronous stereo"
        );
    }
    // The replayed ground truth moves like KITTI 00 (about 300 m in 30 s around its start).
    let gt = std::fs::read_to_string(out.join("seq_0000/gt.tum")).unwrap();
    assert_eq!(gt.lines().filter(|l| !l.starts_with('#')).count(), 301);
}

#[test]
fn synth_images_writes_frames_intrinsics_and_a_contact_sheet() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("img");
    let sheet = dir.path().join("sheet.png");
    let run = aftvo(&[
        "synth",
        "--preset",
        "kitti",
        "--sequences",
        "4",
        "--seconds",
        "2",
        "--seed",
        "1",
        "--conditions",
        "daylight=1,rain=1,night=1",
        "--images",
        "--image-size",
        "96x32",
        "--contact-sheet",
        s(&sheet),
        "--out",
        s(&out),
    ]);
    ok(&run);
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains("rendered") && err.contains("96x32"), "{err}");
    let info: serde_json::Value =
        serde_json::from_str(&ok(&aftvo(&["dataset", "info", s(&out), "--json"]))).unwrap();
    let mut conditions: Vec<String> = info
        .as_array()
        .unwrap()
        .iter()
        .map(|q| q["condition"].as_str().unwrap().to_string())
        .collect();
    conditions.sort();
    conditions.dedup();
    assert_eq!(conditions.len(), 3, "{conditions:?}");
    for seq in info.as_array().unwrap() {
        let frames = seq["frames"].as_array().unwrap();
        assert_eq!(frames.len(), 2, "both KITTI-rig cameras have frames");
        assert!((frames[0]["mean_rate_hz"].as_f64().unwrap() - 10.0).abs() < 0.1);
        assert_eq!(seq["intrinsics"]["CAM_LEFT"]["width"], 96);
        assert_eq!(seq["intrinsics"]["CAM_LEFT"]["height"], 32);
    }
    // The sheet: 3 rows (conditions) × 2 columns (cameras) of 96 × 32 with 2-pixel gaps.
    let png = std::fs::read(&sheet).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let w = u32::from_be_bytes(png[16..20].try_into().unwrap());
    let h = u32::from_be_bytes(png[20..24].try_into().unwrap());
    assert_eq!((w, h), (2 * 98 + 2, 3 * 34 + 2));
    // A camera's export uses its frame index.
    let cam = dir.path().join("left.tum");
    ok(&aftvo(&[
        "dataset",
        "export",
        "--data",
        s(&out),
        "--sequence",
        "seq_0000",
        "--camera",
        "CAM_LEFT",
        "--out",
        s(&cam),
    ]));
    assert_eq!(
        std::fs::read_to_string(&cam).unwrap().lines().count(),
        1 + 20
    );
    let e = aftvo(&["synth", "--image-size", "7x7", "--images", "--out", s(&out)]);
    assert!(!e.status.success());
    assert!(String::from_utf8_lossy(&e.stderr).contains("outside [16, 4096]"));
}
