//! Crash safety: a training run killed with SIGKILL in the middle of an epoch resumes from its
//! last checkpoint and ends where the uninterrupted run ends; an interrupted `synth` never
//! leaves an index that names missing data.

mod common;

use common::*;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const CONFIG: &str = "[model]\nd_model = 16\nd_ff = 32\nn_heads = 2\nencoder_layers = 1\ndecoder_layers = 1\n\
                      [train]\nepochs = 3\nwindows_per_epoch = 160\nbatch_size = 8\n";

fn spawn(args: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_aftvo"))
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn aftvo")
}

/// Epochs finished according to run.json (0 without one).
fn epochs_done(run: &Path) -> usize {
    std::fs::read_to_string(run.join("run.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| v["history"].as_array().map(|h| h.len()))
        .unwrap_or(0)
}

/// (train_loss, val_loss) per epoch from metrics.csv.
fn losses(run: &Path) -> Vec<(f64, f64)> {
    std::fs::read_to_string(run.join("metrics.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
            (f[1], f[2])
        })
        .collect()
}

#[test]
fn sigkill_mid_epoch_then_resume_ends_where_the_uninterrupted_run_ends() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let data = d.join("data");
    ok(&aftvo(&[
        "synth",
        "--sequences",
        "3",
        "--seconds",
        "8",
        "--seed",
        "4",
        "--split",
        "train=0.34,val=0.33,test=0.33",
        "--out",
        s(&data),
    ]));
    let cfg = d.join("cfg.toml");
    std::fs::write(&cfg, CONFIG).unwrap();
    let train = |run: &Path, resume: bool| {
        let mut a = vec![
            "train",
            "aft",
            "--data",
            s(&data),
            "--config",
            s(&cfg),
            "--out",
            s(run),
        ];
        if resume {
            a.push("--resume");
        }
        a.iter().map(|x| x.to_string()).collect::<Vec<_>>()
    };
    let whole = d.join("whole");
    ok(&aftvo(
        &train(&whole, false)
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
    ));
    let reference = losses(&whole);
    assert_eq!(reference.len(), 3);

    // Kill the second run 40 % into its second epoch (by the first epoch's duration).
    let run = d.join("killed");
    let args = train(&run, false);
    let mut child = spawn(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let start = Instant::now();
    while epochs_done(&run) < 1 {
        assert!(
            start.elapsed() < Duration::from_secs(300),
            "no epoch in 300 s"
        );
        assert!(child.try_wait().unwrap().is_none(), "training ended early");
        std::thread::sleep(Duration::from_millis(10));
    }
    // The first epoch's duration from run.json, which the loop above read: metrics.csv is
    // written after it, so reading that here raced its write (a header without the epoch's row
    // once in CI).
    let epoch_s: f64 = std::fs::read_to_string(run.join("run.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| v["history"][0]["seconds"].as_f64())
        .expect("run.json names the first epoch's seconds");
    std::thread::sleep(Duration::from_secs_f64(epoch_s * 0.4));
    child.kill().unwrap(); // SIGKILL
    let status = child.wait().unwrap();
    assert!(!status.success());
    let done = epochs_done(&run);
    assert!(
        (1..3).contains(&done),
        "killed with {done} epochs done (epoch {epoch_s:.2} s)"
    );
    // What the run directory says is consistent: every file it names is there and loads.
    ok(&aftvo(&[
        "fuse",
        "--run",
        s(&run),
        "--data",
        s(&data),
        "--out",
        s(&d.join("fused")),
    ]));
    // Without --resume the run is not overwritten; with it, it ends as the uninterrupted one.
    let again = aftvo(
        &train(&run, false)
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
    );
    assert!(!again.status.success());
    ok(&aftvo(
        &train(&run, true)
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
    ));
    let resumed = losses(&run);
    assert_eq!(resumed.len(), 3);
    for (k, (a, b)) in reference.iter().zip(&resumed).enumerate() {
        // Same operations on the same thread count: float reductions may differ in the last bits.
        for (x, y) in [(a.0, b.0), (a.1, b.1)] {
            assert!(
                (x - y).abs() <= 1e-5 * x.abs().max(1e-9),
                "epoch {}: {x} vs {y} (killed after {done} epochs)",
                k + 1
            );
        }
    }
    let stale: Vec<String> = std::fs::read_dir(&run)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".tmp") || n.starts_with("last-0001") || n.starts_with("last-0002"))
        .collect();
    assert!(stale.is_empty(), "left behind: {stale:?}");
}

#[test]
fn an_interrupted_synth_leaves_no_index_naming_missing_sequences() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ds");
    ok(&aftvo(&[
        "synth",
        "--sequences",
        "2",
        "--seconds",
        "5",
        "--out",
        s(&out),
    ]));
    assert!(out.join("dataset.json").exists());
    // Regenerate into the same folder, bigger, and kill it early.
    let mut child = spawn(&[
        "synth",
        "--sequences",
        "400",
        "--seconds",
        "60",
        "--out",
        s(&out),
    ]);
    std::thread::sleep(Duration::from_millis(700));
    child.kill().unwrap();
    child.wait().unwrap();
    if out.join("dataset.json").exists() {
        // It finished before the kill: then everything it names is there.
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("dataset.json")).unwrap())
                .unwrap();
        for e in v["sequences"].as_array().unwrap() {
            let name = e["name"].as_str().unwrap();
            for f in ["gt.tum", "measurements.jsonl", "meta.json"] {
                assert!(out.join(name).join(f).exists(), "{name}/{f}");
            }
        }
    } else {
        // The old index went first: opening the folder says what is missing.
        let info = aftvo(&["dataset", "info", s(&out)]);
        assert!(!info.status.success());
        assert!(String::from_utf8_lossy(&info.stderr).contains("dataset.json"));
    }
    // No half-written file under a final name.
    for e in walk(&out) {
        let name = e.file_name().unwrap().to_string_lossy().into_owned();
        assert!(
            !name.ends_with(".json")
                || serde_json::from_str::<serde_json::Value>(&std::fs::read_to_string(&e).unwrap())
                    .is_ok(),
            "{name} is not whole"
        );
    }
}
