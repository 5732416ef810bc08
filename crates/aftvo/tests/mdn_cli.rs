//! MDN-VO through the CLI: `train mdn` on rendered images, `predict mdn` into a dataset that
//! `baseline single` and `baseline ekf` read unchanged, `--stream`, `--resume`, errors for bad
//! input, and the same on the nuScenes fixture's JPEG frames (`../shared`).

mod common;

use common::{aftvo, fails, ok, s, shared_data};
use std::path::Path;

/// A tiny configuration (64×36 frames, width ×1/16) that trains in seconds.
const TINY: &str = r#"
[model]
width = 0.0625
input = [64, 36]
lstm_hidden = 16
components = 2
dropout = 0.0

[train]
epochs = 1
batch_size = 4
clip_len = 3
clips_per_epoch = 8
"#;

fn rendered(out: &Path) {
    ok(&aftvo(&[
        "synth",
        "--sequences",
        "3",
        "--seconds",
        "3",
        "--seed",
        "3",
        "--split",
        "train=0.34,val=0.33,test=0.33",
        "--conditions",
        "daylight=1",
        "--images",
        "--image-size",
        "64x36",
        "--out",
        s(out),
    ]));
}

#[test]
fn train_predict_fuse_and_stream_from_rendered_images() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("img");
    rendered(&data);
    let cfg = tmp.path().join("tiny.toml");
    std::fs::write(&cfg, TINY).unwrap();
    let run = tmp.path().join("run");
    let r = aftvo(&[
        "train",
        "mdn",
        "--data",
        s(&data),
        "--config",
        s(&cfg),
        "--out",
        s(&run),
        "--cameras",
        "CAM_FRONT,CAM_BACK",
    ]);
    ok(&r);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(
        err.contains("epoch   1") && err.contains("pairs/s"),
        "{err}"
    );
    for f in [
        "mdn.toml",
        "mdn.json",
        "best.safetensors",
        "metrics.csv",
        "last-0001.bpk",
    ] {
        assert!(run.join(f).exists(), "{f}");
    }
    // Resume to two epochs; a new run in the same folder is refused.
    ok(&aftvo(&[
        "train",
        "mdn",
        "--data",
        s(&data),
        "--config",
        s(&cfg),
        "--out",
        s(&run),
        "--resume",
        "--epochs",
        "2",
    ]));
    assert_eq!(
        std::fs::read_to_string(run.join("metrics.csv"))
            .unwrap()
            .lines()
            .count(),
        3
    );
    let e = fails(&aftvo(&[
        "train",
        "mdn",
        "--data",
        s(&data),
        "--out",
        s(&run),
    ]));
    assert!(e.contains("--resume"), "{e}");

    // Predict every sequence: a dataset directory with MDN-VO's measurements.
    let pred = tmp.path().join("pred");
    let out = ok(&aftvo(&[
        "predict",
        "mdn",
        "--run",
        s(&run),
        "--data",
        s(&data),
        "--out",
        s(&pred),
        "--json",
    ]));
    let summary: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(summary["sequences"], 3);
    assert_eq!(summary["eval_split"], "test");
    let eval = &summary["eval"];
    assert_eq!(eval["cameras"].as_array().unwrap().len(), 2);
    for row in eval["cameras"].as_array().unwrap() {
        for k in ["mdn_t", "zero_t", "mean_t", "mdn_r"] {
            assert!(row[k].as_f64().unwrap().is_finite(), "{k}: {row}");
        }
    }
    let info: serde_json::Value =
        serde_json::from_str(&ok(&aftvo(&["dataset", "info", s(&pred), "--json"]))).unwrap();
    for seq in info.as_array().unwrap() {
        let n = seq["measurements"].as_u64().unwrap();
        assert!(n > 40, "{seq}");
    }
    let ms = std::fs::read_to_string(pred.join("seq_0000/measurements.jsonl")).unwrap();
    assert!(!ms.contains("truth"));
    assert!(ms.contains("CAM_FRONT") && ms.contains("CAM_BACK") && !ms.contains("CAM_FRONT_LEFT"));
    // The fusion baselines read it unchanged.
    let fused = tmp.path().join("fused");
    ok(&aftvo(&[
        "baseline",
        "single",
        "--data",
        s(&pred),
        "--camera",
        "CAM_FRONT",
        "--out",
        s(&fused),
    ]));
    ok(&aftvo(&[
        "baseline",
        "ekf",
        "--data",
        s(&pred),
        "--out",
        s(&fused),
    ]));

    // Streaming one sequence gives the batch's measurements (same times, same means).
    let streamed = ok(&aftvo(&[
        "predict",
        "mdn",
        "--run",
        s(&run),
        "--data",
        s(&data),
        "--stream",
        "seq_0000",
        "--out",
        "-",
    ]));
    let parse = |t: &str| aftvo_core::measurement::parse_measurements(t, Path::new("x")).unwrap();
    let (mut a, mut b) = (parse(&streamed), parse(&ms));
    aftvo_core::measurement::sort_measurements(&mut a);
    aftvo_core::measurement::sort_measurements(&mut b);
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert_eq!((x.t_prev, x.t, &x.camera), (y.t_prev, y.t, &y.camera));
        assert!((x.mean()[2] - y.mean()[2]).abs() < 1e-4 * (1.0 + y.mean()[2].abs()));
    }

    // Bad input: a camera without frames, a missing image, a bad configuration.
    let e = fails(&aftvo(&[
        "train",
        "mdn",
        "--data",
        s(&data),
        "--config",
        s(&cfg),
        "--out",
        s(&tmp.path().join("r2")),
        "--cameras",
        "CAM_NOPE",
    ]));
    assert!(e.contains("CAM_NOPE") && e.contains("frame index"), "{e}");
    std::fs::write(tmp.path().join("bad.toml"), "[model]\ncomponents = 0\n").unwrap();
    let e = fails(&aftvo(&[
        "train",
        "mdn",
        "--data",
        s(&data),
        "--config",
        s(&tmp.path().join("bad.toml")),
        "--out",
        s(&tmp.path().join("r3")),
    ]));
    assert!(e.contains("model.components"), "{e}");
    let img = data.join("seq_0001/images/CAM_FRONT/000002.png");
    std::fs::write(&img, b"not an image").unwrap();
    let e = fails(&aftvo(&[
        "predict",
        "mdn",
        "--run",
        s(&run),
        "--data",
        s(&data),
        "--out",
        s(&tmp.path().join("p2")),
    ]));
    assert!(
        e.contains("000002.png") && e.contains("CAM_FRONT") && e.contains("not a PNG or JPEG"),
        "{e}"
    );
}

/// `predict mdn` with these runs (each `--run`) of `data` into `out`; its stdout.
fn predict(runs: &[&Path], data: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec!["predict", "mdn"];
    for r in runs {
        args.extend(["--run", s(r)]);
    }
    args.extend(["--data", s(data), "--out", s(out)]);
    args.extend_from_slice(extra);
    aftvo(&args)
}

/// Measurements text, parsed and in time order.
fn sorted_measurements(text: &str) -> Vec<aftvo_core::measurement::Measurement> {
    let mut m = aftvo_core::measurement::parse_measurements(text, Path::new("x")).unwrap();
    aftvo_core::measurement::sort_measurements(&mut m);
    m
}

/// The first sequence's measurements of a predicted dataset, in time order.
fn first_sequence(pred: &Path) -> Vec<aftvo_core::measurement::Measurement> {
    sorted_measurements(&std::fs::read_to_string(pred.join("seq_0000/measurements.jsonl")).unwrap())
}

#[test]
fn per_camera_networks_train_and_predict_together() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("img");
    rendered(&data);
    let cfg = tmp.path().join("tiny.toml");
    // Dropout on, so that the networks' random draws are part of the comparison below.
    let tiny = TINY.replace("dropout = 0.0", "dropout = 0.2");
    std::fs::write(&cfg, format!("{tiny}mean_weight = 5.0\n")).unwrap();
    let run = tmp.path().join("run");
    let train_in = |run: &Path, extra: &[&str]| {
        let mut args = vec![
            "train",
            "mdn",
            "--data",
            s(&data),
            "--config",
            s(&cfg),
            "--out",
            s(run),
            "--per-camera",
            "--cameras",
            "CAM_FRONT,CAM_BACK",
        ];
        args.extend_from_slice(extra);
        aftvo(&args)
    };
    let train = |extra: &[&str]| train_in(&run, extra);
    // Two networks at once, each on its own thread.
    let r = train(&["--jobs", "2"]);
    ok(&r);
    for cam in ["CAM_FRONT", "CAM_BACK"] {
        let state: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(run.join(cam).join("mdn.json")).unwrap())
                .unwrap();
        assert_eq!(state["cameras"], serde_json::json!([cam]), "{state}");
    }
    assert!(!run.join("CAM_FRONT_LEFT").exists());
    // Resuming skips the finished networks.
    let r = train(&["--resume"]);
    ok(&r);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(
        err.contains("CAM_FRONT: finished") && err.contains("CAM_BACK: finished"),
        "{err}"
    );

    // The folder stands for both networks; each camera is predicted by its own.
    let (front_run, back_run) = (run.join("CAM_FRONT"), run.join("CAM_BACK"));
    let pred = tmp.path().join("pred");
    let out = ok(&predict(&[&run], &data, &pred, &["--json"]));
    let summary: serde_json::Value = serde_json::from_str(&out).unwrap();
    let cams: Vec<&str> = summary["eval"]["cameras"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["camera"].as_str().unwrap())
        .collect();
    assert_eq!(cams, ["CAM_BACK", "CAM_FRONT"], "{summary}");
    // The same as naming the two runs, and as predicting each camera with its run alone.
    let both = first_sequence(&pred);
    let pred2 = tmp.path().join("pred2");
    ok(&predict(&[&front_run, &back_run], &data, &pred2, &[]));
    assert_eq!(both, first_sequence(&pred2));
    let front_only = tmp.path().join("pred3");
    ok(&predict(&[&front_run], &data, &front_only, &[]));
    let front = first_sequence(&front_only);
    let front_of_both: Vec<_> = both
        .iter()
        .filter(|m| m.camera == "CAM_FRONT")
        .cloned()
        .collect();
    assert!(!front.is_empty());
    assert_eq!(front, front_of_both);
    // Streaming uses each camera's network too.
    let streamed = sorted_measurements(&ok(&predict(
        &[&run],
        &data,
        Path::new("-"),
        &["--stream", "seq_0000"],
    )));
    assert_eq!(streamed.len(), both.len());
    for (x, y) in streamed.iter().zip(&both) {
        assert_eq!((x.t, &x.camera), (y.t, &y.camera));
        assert!((x.mean()[2] - y.mean()[2]).abs() < 1e-4 * (1.0 + y.mean()[2].abs()));
    }
    // Trained one after the other, the networks are the same (the random draws of one
    // training do not depend on another running beside it).
    let run1 = tmp.path().join("run1");
    ok(&train_in(&run1, &["--jobs", "1"]));
    let pred1 = tmp.path().join("pred-jobs1");
    ok(&predict(&[&run1], &data, &pred1, &[]));
    assert_eq!(both, first_sequence(&pred1));
    // A camera served by two runs is refused, naming both.
    let e = fails(&predict(
        &[&run, &front_run],
        &data,
        &tmp.path().join("p4"),
        &[],
    ));
    assert!(e.contains("CAM_FRONT") && e.contains("two runs"), "{e}");
}

#[test]
fn nuscenes_fixture_jpeg_frames_train_and_predict() {
    let Some(root) = shared_data("nuscenes-mini-fixture") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let nusc = tmp.path().join("nusc");
    ok(&aftvo(&[
        "dataset",
        "import",
        "nuscenes",
        "--root",
        s(&root),
        "--version",
        "v1.0-mini",
        "--out",
        s(&nusc),
    ]));
    let cfg = tmp.path().join("tiny.toml");
    // The fixture's frames are 160×90 JPEGs, resized to the network's 64×36.
    std::fs::write(&cfg, TINY).unwrap();
    let run = tmp.path().join("run");
    ok(&aftvo(&[
        "train",
        "mdn",
        "--data",
        s(&nusc),
        "--config",
        s(&cfg),
        "--out",
        s(&run),
    ]));
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("mdn.json")).unwrap()).unwrap();
    assert_eq!(state["cameras"].as_array().unwrap().len(), 6, "{state}");
    let pred = tmp.path().join("pred");
    let out = ok(&aftvo(&[
        "predict",
        "mdn",
        "--run",
        s(&run),
        "--data",
        s(&nusc),
        "--split",
        "train",
        "--out",
        s(&pred),
        "--json",
    ]));
    let summary: serde_json::Value = serde_json::from_str(&out).unwrap();
    // 2 scenes × 6 cameras × (49 frames − 1) pairs.
    assert_eq!(summary["measurements"], 2 * 6 * 48, "{summary}");
    assert!(summary["eval"]["nll"].as_f64().unwrap().is_finite());
}

#[test]
fn the_image_demo_trains_a_network_per_camera_and_fuses_their_outputs() {
    let tmp = tempfile::tempdir().unwrap();
    let (mdn, aft) = (tmp.path().join("mdn.toml"), tmp.path().join("aft.toml"));
    std::fs::write(&mdn, TINY).unwrap();
    std::fs::write(&aft, common::TINY_AFT).unwrap();
    let out = tmp.path().join("demo");
    let r = aftvo(&[
        "demo",
        "--images",
        "--out",
        s(&out),
        "--sequences",
        "10",
        "--seconds",
        "3",
        "--image-size",
        "64x36",
        "--mdn-config",
        s(&mdn),
        "--mdn-epochs",
        "1",
        "--config",
        s(&aft),
        "--epochs",
        "1",
        "--windows-per-epoch",
        "16",
    ]);
    ok(&r);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(err.contains("one MDN-VO network per camera"), "{err}");
    // One network per camera of the rig, each trained on its own camera only.
    let cameras = aftvo_data::nuscenes::CAMERAS;
    for cam in cameras {
        let state: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out.join("runs/mdn").join(cam).join("mdn.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(state["cameras"], serde_json::json!([cam]), "{state}");
    }
    // Every camera's Measurements come from its network, and the report has MDN-VO's own
    // figures beside the fusion's.
    let first = sorted_measurements(
        &std::fs::read_to_string(out.join("data/seq_0000/measurements.jsonl")).unwrap(),
    );
    for cam in cameras {
        assert!(first.iter().any(|m| m.camera == cam), "no {cam}");
    }
    assert!(first.iter().all(|m| m.truth.is_none()));
    let md = std::fs::read_to_string(out.join("REPORT.md")).unwrap();
    assert!(md.contains("## MDN-VO from the rendered images"), "{md}");
    for needle in ["## Table III", "EKF", "CAM_BACK_LEFT"] {
        assert!(md.contains(needle), "missing {needle}");
    }
    // Those frames were rendered without depth, which the flow configuration learns from: the
    // demo refuses it there, before any training, and says what to do.
    assert!(!out.join("images/seq_0000/depth").exists());
    let e = fails(&aftvo(&[
        "demo",
        "--images",
        "--out",
        s(&out),
        "--mdn-config",
        "flow",
    ]));
    assert!(
        e.contains("rendered depth") && e.contains("remove that folder"),
        "{e}"
    );
}

#[test]
fn bench_mdn_prints_throughput_and_names_a_backend_this_build_lacks() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("tiny.toml");
    std::fs::write(&cfg, TINY).unwrap();
    let base = [
        "bench",
        "mdn",
        "--config",
        s(&cfg),
        "--steps",
        "1",
        "--pairs",
        "4",
    ];
    // The keys bench/mdn_torch_reference.py reads.
    let out = ok(&aftvo(&[&base[..], &["--json"]].concat()));
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    // On the CPU the host predicts, beside burn's own forward pass, and times its layers.
    for key in [
        "train_pairs_per_s",
        "predict_pairs_per_s",
        "predict_burn_pairs_per_s",
        "host_copy_ms",
    ] {
        let x = v[key].as_f64().unwrap_or_else(|| panic!("{key} in {out}"));
        assert!(x.is_finite() && x > 0.0, "{key} = {x}");
    }
    for key in ["stream_frame", "stream_frame_burn"] {
        let p99 = v[key]["p99_ms"]
            .as_f64()
            .unwrap_or_else(|| panic!("{key} in {out}"));
        assert!(p99.is_finite() && p99 > 0.0, "{key}.p99_ms = {p99}");
        assert_eq!(v[key]["frames"], 100, "{key}");
    }
    let layers = v["host_layers"].as_array().expect("host_layers");
    assert_eq!(layers.len(), 10, "{out}");
    assert_eq!(layers[0]["layer"], "conv1");
    assert!(
        layers
            .iter()
            .all(|l| l["gemm_ms"].as_f64().is_some_and(|t| t > 0.0))
    );
    let train = v["train_layers"].as_array().expect("train_layers");
    assert_eq!(train.len(), 11, "{out}");
    assert_eq!(train[10]["layer"], "reduce");
    assert!(train.iter().all(|l| {
        ["forward_ms", "backward_ms", "weight_grad_ms"]
            .iter()
            .all(|k| l[k].as_f64().is_some_and(|t| t > 0.0))
    }));
    let text = ok(&aftvo(&base));
    assert!(
        text.contains("by burn's forward pass")
            && text.contains("conv6_1")
            && text.contains("the host's training passes"),
        "{text}"
    );
    // LibTorch is an opt-in feature: without it the error says how to build it.
    if cfg!(not(feature = "tch")) {
        let r = aftvo(&[&base[..], &["--device", "torch"]].concat());
        assert!(!r.status.success());
        let err = String::from_utf8_lossy(&r.stderr);
        assert!(err.contains("--features tch"), "{err}");
    }
}
