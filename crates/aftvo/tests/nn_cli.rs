//! End-to-end: `aftvo train aft`, `aftvo fuse` (dataset, file, stream) and `aftvo baseline single`.

mod common;

use common::*;
use std::io::Write;
use std::path::Path;
use std::process::{Command, Stdio};

#[test]
fn train_fuse_stream_and_single_camera_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    ok(&aftvo(&[
        "synth",
        "--sequences",
        "4",
        "--seconds",
        "8",
        "--seed",
        "2",
        "--split",
        "train=0.5,val=0.25,test=0.25",
        "--conditions",
        "daylight=1",
        "--out",
        s(&data),
    ]));
    let cfg = dir.path().join("tiny.toml");
    std::fs::write(&cfg, TINY_AFT).unwrap();
    let run = dir.path().join("run");
    // `aftvo train aft` of the tiny configuration on `data` into `out`, with `extra` flags.
    let train = |out: &Path, extra: &[&str]| {
        let base = [
            "train",
            "aft",
            "--data",
            s(&data),
            "--config",
            s(&cfg),
            "--out",
            s(out),
        ];
        aftvo(&[&base[..], extra].concat())
    };
    ok(&train(&run, &[]));
    for f in [
        "config.toml",
        "run.json",
        "best.safetensors",
        "last-0002.bpk",
        "optimizer-0002.bpk",
        "metrics.csv",
        "loss.png",
    ] {
        assert!(run.join(f).exists(), "missing {f}");
    }
    let csv = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    assert_eq!(csv.lines().count(), 3, "{csv}");
    // An existing run is not overwritten; --resume with more epochs continues it.
    assert!(!train(&run, &[]).status.success());
    ok(&train(&run, &["--resume", "--epochs", "3"]));
    assert_eq!(
        std::fs::read_to_string(run.join("metrics.csv"))
            .unwrap()
            .lines()
            .count(),
        4
    );
    // --devices: a list that cannot be used is refused before anything is written.
    let run2 = dir.path().join("run2");
    for (list, says) in [
        ("cpu,gpu", "unknown device `gpu`"),
        ("cpu,cpu", "names the device of `cpu` twice"),
    ] {
        let r = train(&run2, &["--devices", list]);
        assert!(!r.status.success(), "--devices {list} was accepted");
        let err = String::from_utf8_lossy(&r.stderr);
        assert!(err.contains(says), "--devices {list}: {err}");
        assert!(!run2.exists(), "--devices {list} left {}", run2.display());
    }

    // Fuse the test split at the ground-truth stamps: one TUM file per sequence, one pose per stamp.
    let fused = dir.path().join("fused");
    ok(&aftvo(&[
        "fuse",
        "--run",
        s(&run),
        "--data",
        s(&data),
        "--split",
        "test",
        "--out",
        s(&fused),
    ]));
    // bench aft --run streams through the trained run (the tiny model's one-pass decoder, which
    // --fixed-point leaves as it is); a folder that is not a run is refused by name.
    let (out, v) = bench_aft_json(&cfg, &["--run", s(&run)]);
    assert_eq!(v["stream_run"].as_str(), Some(s(&run)), "{out}");
    for mode in [
        "stream_causal",
        "stream_causal_dense_feed_forward",
        "stream_causal_fixed_point",
    ] {
        let deciding = v[mode]["deciding"]
            .as_u64()
            .unwrap_or_else(|| panic!("{mode}: {out}"));
        assert!(deciding > 0, "{mode}: {out}");
    }

    let err = fails(&aftvo(&[
        "bench",
        "aft",
        "--config",
        s(&cfg),
        "--quick",
        "--run",
        s(&data),
    ]));
    assert!(err.contains("loading the run"), "{err}");
    let index: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(data.join("dataset.json")).unwrap()).unwrap();
    let test = index["sequences"]
        .as_array()
        .unwrap()
        .iter()
        .find(|e| e["split"] == "test")
        .unwrap();
    let name = test["name"].as_str().unwrap();
    let gt = data.join(name).join("gt.tum");
    let est = fused.join(format!("{name}.tum"));
    let count = |p: &Path| {
        std::fs::read_to_string(p)
            .unwrap()
            .lines()
            .filter(|l| !l.starts_with('#'))
            .count()
    };
    assert_eq!(count(&est), count(&gt));
    let rpe: serde_json::Value = serde_json::from_str(&ok(&aftvo(&[
        "eval",
        "rpe",
        "--gt",
        s(&gt),
        "--est",
        s(&est),
        "--json",
    ])))
    .unwrap();
    assert_eq!(rpe["n"].as_u64().unwrap() as usize, count(&gt) - 1);

    stream_matches_file(
        dir.path(),
        &run,
        &data.join(name).join("measurements.jsonl"),
    );
    single_camera_baseline(dir.path(), &data, name);
}

/// `aftvo fuse` of a measurement file at 5 Hz (with `extra` flags): the TUM lines written.
fn fuse_file(run: &Path, ms: &Path, out: &Path, extra: &[&str]) -> Vec<String> {
    let mut args = vec![
        "fuse",
        "--run",
        s(run),
        "--measurements",
        s(ms),
        "--queries",
        "5hz",
    ];
    args.extend_from_slice(extra);
    args.extend(["--out", s(out)]);
    ok(&aftvo(&args));
    std::fs::read_to_string(out)
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(String::from)
        .collect()
}

/// `aftvo fuse --stream` of the same file fed to stdin (with `extra` flags): the lines printed.
fn fuse_stream(run: &Path, ms: &Path, extra: &[&str]) -> Vec<String> {
    let mut args = vec!["fuse", "--run", s(run), "--stream", "--queries", "5hz"];
    args.extend_from_slice(extra);
    args.extend(["--out", "-"]);
    let mut child = Command::new(env!("CARGO_BIN_EXE_aftvo"))
        .args(&args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(&std::fs::read(ms).unwrap())
        .unwrap();
    let streamed = child.wait_with_output().unwrap();
    assert!(streamed.status.success());
    String::from_utf8(streamed.stdout)
        .unwrap()
        .lines()
        .map(String::from)
        .collect()
}

/// `aftvo bench aft --config CFG --quick --json` with `extra` flags: its stdout and the JSON.
fn bench_aft_json(cfg: &Path, extra: &[&str]) -> (String, serde_json::Value) {
    let mut args = vec!["bench", "aft", "--config", s(cfg), "--quick", "--json"];
    args.extend_from_slice(extra);
    let out = ok(&aftvo(&args));
    let v = serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("{e}: {out}"));
    (out, v)
}

/// Asserts that the TUM lines `got` have `want`'s stamps and every value within `bound` of
/// `want`'s (relative, or absolute below 1); returns the largest difference.
fn moved_within(got: &[String], want: &[String], bound: f64) -> f64 {
    assert_eq!(got.len(), want.len());
    let values =
        |l: &String| -> Vec<f64> { l.split_whitespace().map(|v| v.parse().unwrap()).collect() };
    let mut moved = 0.0f64;
    for (g, w) in got.iter().zip(want) {
        let (g, w) = (values(g), values(w));
        assert_eq!(g[0], w[0], "stamps");
        for (a, b) in g.iter().zip(&w).skip(1) {
            assert!(
                (a - b).abs() <= bound * b.abs().max(1.0),
                "{g:?} against {w:?}"
            );
            moved = moved.max((a - b).abs());
        }
    }
    moved
}

/// The same measurements fused from a file and as a stream at 5 Hz give the same poses.
fn stream_matches_file(dir: &Path, run: &Path, ms: &Path) {
    let from_file = fuse_file(run, ms, &dir.join("f.tum"), &[]);
    assert_eq!(
        fuse_stream(run, ms, &[]),
        from_file,
        "streaming and offline fusion differ"
    );
    assert!(
        from_file.len() >= 35,
        "about 5 Hz over 8 s: {}",
        from_file.len()
    );
    // Causal fusion (a window ending at every query) streams the same poses as offline too.
    let causal = fuse_file(run, ms, &dir.join("c.tum"), &["--lag", "0"]);
    assert_eq!(fuse_stream(run, ms, &["--lag", "0"]), causal);
    // The same 5 Hz queries up to the last measurement (the default's last window, ending after
    // it, may decide one more).
    let stamp = |l: &String| l.split_whitespace().next().unwrap_or_default().to_string();
    assert!(
        causal.len() + 1 >= from_file.len() && causal.len() <= from_file.len(),
        "{} vs {}",
        causal.len(),
        from_file.len()
    );
    assert!(
        causal
            .iter()
            .zip(&from_file)
            .all(|(a, b)| stamp(a) == stamp(b)),
        "every query is decided at the same stamps"
    );
    assert_ne!(
        causal, from_file,
        "a causal fusion sees less than the default"
    );
    // --half-weights: the same stamps, every value within the weights' rounding.
    let half = fuse_file(
        run,
        ms,
        &dir.join("h.tum"),
        &["--lag", "0", "--half-weights"],
    );
    moved_within(&half, &causal, 1e-3);
    // --fixed-point: the same stamps, every value within its tolerance's reach (1e-4 standard
    // deviations per step, composed over the trajectory), and the same poses streamed.
    let fixed = fuse_file(
        run,
        ms,
        &dir.join("p.tum"),
        &["--lag", "0", "--fixed-point"],
    );
    moved_within(&fixed, &causal, 1e-3);
    assert_eq!(
        fuse_stream(run, ms, &["--lag", "0", "--fixed-point"]),
        fixed
    );
    // --int8-weights: the same stamps, the values within the coarser rounding and moved by
    // it (the tiny model decodes autoregressively: its steps read the integers); not beside
    // --half-weights.
    let int8 = fuse_file(
        run,
        ms,
        &dir.join("i.tum"),
        &["--lag", "0", "--int8-weights"],
    );
    let moved = moved_within(&int8, &causal, 5e-2);
    eprintln!("--int8-weights moved the poses by up to {moved:e}");
    assert!(moved > 0.0, "--int8-weights changed nothing");
    // --int16-weights: the same stamps, moved by less than the 8-bit weights move them.
    let int16 = fuse_file(
        run,
        ms,
        &dir.join("w.tum"),
        &["--lag", "0", "--int16-weights"],
    );
    let moved16 = moved_within(&int16, &causal, 5e-3);
    eprintln!("--int16-weights moved the poses by up to {moved16:e}");
    assert!(moved16 > 0.0, "--int16-weights changed nothing");
    assert!(
        moved16 < moved,
        "--int16-weights moved them as far as --int8-weights"
    );
    // Two kinds of step weights at once are refused, naming both.
    for (one, other) in [
        ("--half-weights", "--int8-weights"),
        ("--int16-weights", "--int8-weights"),
        ("--half-weights", "--int16-weights"),
    ] {
        let err = fails(&aftvo(&[
            "fuse",
            "--run",
            s(run),
            "--measurements",
            s(ms),
            "--out",
            s(&dir.join("both.tum")),
            one,
            other,
        ]));
        assert!(err.contains(one) && err.contains(other), "{err}");
    }
    // --poses: the run's choice is one of the candidates; steps and latest differ causally and
    // stream as they fuse offline; a time constant that is not positive is refused by name.
    let steps = fuse_file(
        run,
        ms,
        &dir.join("s.tum"),
        &["--lag", "0", "--poses", "steps"],
    );
    let latest = fuse_file(
        run,
        ms,
        &dir.join("l.tum"),
        &["--lag", "0", "--poses", "latest"],
    );
    assert_ne!(steps, latest, "later windows revise the recent steps");
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("run.json")).unwrap()).unwrap();
    let chosen = &state["causal_poses"];
    assert!(
        chosen["candidates"]
            .as_array()
            .is_some_and(|c| c.len() == 5),
        "{chosen}"
    );
    match chosen["correction_s"].as_f64() {
        None => assert_eq!(causal, steps, "the run chose the steps"),
        Some(tau) => {
            let tau = tau.to_string();
            let corrected = fuse_file(
                run,
                ms,
                &dir.join("k.tum"),
                &[
                    "--lag",
                    "0",
                    "--poses",
                    "corrected",
                    "--correction-time",
                    &tau,
                ],
            );
            assert_eq!(causal, corrected, "the run chose τ {tau} s");
        }
    }
    assert_eq!(
        fuse_stream(run, ms, &["--lag", "0", "--poses", "latest"]),
        latest
    );
    let refused = aftvo(&[
        "fuse",
        "--run",
        s(run),
        "--measurements",
        s(ms),
        "--poses",
        "corrected",
        "--correction-time",
        "0",
        "--out",
        s(&dir.join("x.tum")),
    ]);
    assert!(!refused.status.success());
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(
        err.contains("--correction-time") && err.contains("(0, 60]"),
        "{err}"
    );
}

/// The single-camera baseline writes one trajectory per test sequence; an unknown camera is named.
fn single_camera_baseline(dir: &Path, data: &Path, name: &str) {
    // Single-camera baseline at the ground-truth stamps.
    let single = dir.join("single");
    ok(&aftvo(&[
        "baseline",
        "single",
        "--data",
        s(data),
        "--camera",
        "CAM_BACK",
        "--out",
        s(&single),
    ]));
    assert!(single.join(format!("{name}.tum")).exists());
    let bad = aftvo(&[
        "baseline",
        "single",
        "--data",
        s(data),
        "--camera",
        "CAM_NOPE",
        "--out",
        s(&single),
    ]);
    assert!(String::from_utf8_lossy(&bad.stderr).contains("no camera"));
}

#[test]
fn bench_aft_prints_every_workload_and_refuses_a_stream_shorter_than_two_windows() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("tiny.toml");
    // The paper's decoder, so that the stream decodes its steps one at a time.
    let paper_decoder = TINY_AFT.replacen("[model]\n", "[model]\nfeedback = \"outputs\"\n", 1);
    std::fs::write(&cfg, paper_decoder).unwrap();
    // The keys bench/aft_torch_reference.py reads, and the streaming figures.
    let (out, v) = bench_aft_json(&cfg, &[]);
    for key in [
        "train_windows_per_s",
        "fuse_ms",
        "fuse_one_pass_ms",
        "fuse_one_pass_burn_ms",
        "one_pass_host_decoder_ms",
        "fuse_autoregressive_host_ms",
        "fuse_autoregressive_host_fixed_point_ms",
        "fuse_autoregressive_host_dense_ms",
        "fuse_autoregressive_host_half_ms",
        "fuse_autoregressive_host_int8_ms",
        "fuse_autoregressive_host_int16_ms",
        "fuse_autoregressive_cached_ms",
        "fuse_autoregressive_uncached_ms",
        "encode_ms",
        "decoder_step_mb",
    ] {
        let x = v[key].as_f64().unwrap_or_else(|| panic!("{key} in {out}"));
        assert!(x.is_finite() && x > 0.0, "{key} = {x}");
    }
    // Encoding is a part of fusing a window with its 20 decoder steps.
    assert!(
        v["encode_ms"].as_f64() < v["fuse_autoregressive_cached_ms"].as_f64(),
        "{out}"
    );
    assert_eq!(v["features"], 39, "{out}");
    assert_eq!(
        (v["tokens"].as_u64(), v["steps"].as_u64()),
        (Some(138), Some(20))
    );
    // The autoregressive steps read only the rows of the ReLU's nonzero outputs (about half,
    // untrained), in the window and in the stream, unless told to read them all.
    let density = |v: &serde_json::Value| v["feed_forward_density"].as_f64().unwrap_or(f64::NAN);
    for d in [density(&v), density(&v["stream_causal"])] {
        assert!(d > 0.0 && d < 1.0, "{d}: {out}");
    }
    assert_eq!(
        density(&v["stream_causal_dense_feed_forward"]),
        1.0,
        "{out}"
    );
    // This machine's limits, and the window's bounds from them: the steps' weights in 4, 2
    // and 1 bytes each, and the bounds from the steps' density.
    for key in ["peak_gflop_per_s", "memory_gb_per_s"] {
        let x = v["machine"][key].as_f64().unwrap_or(f64::NAN);
        assert!(x.is_finite() && x > 0.0, "{key} = {x}: {out}");
    }
    let bound = |k: &str| v["bounds"][k].as_f64().unwrap_or(f64::NAN);
    for k in [
        "one_pass_ms",
        "autoregressive_ms",
        "autoregressive_half_ms",
        "autoregressive_int8_ms",
    ] {
        assert!(bound(k).is_finite() && bound(k) > 0.0, "{k}: {out}");
    }
    let mb: Vec<f64> = (0..3)
        .map(|i| v["bounds"]["step_mb"][i].as_f64().unwrap_or(f64::NAN))
        .collect();
    assert!(
        mb[2] > 0.0 && mb[0] == 4.0 * mb[2] && mb[1] == 2.0 * mb[2],
        "{out}"
    );
    assert_eq!(bound("feed_forward_density"), density(&v), "{out}");
    for mode in [
        "stream_causal",
        "stream_causal_dense_feed_forward",
        "stream_causal_fixed_point",
        "stream_causal_half",
        "stream_causal_int8",
        "stream_causal_int16",
        "stream_strided",
    ] {
        let l = &v[mode];
        let pushes = l["pushes"]
            .as_u64()
            .unwrap_or_else(|| panic!("{mode} in {out}"));
        let deciding = l["deciding"].as_u64().unwrap();
        // Five seconds of six cameras at ~12 Hz; some pushes run windows, most do not.
        assert!((300..=420).contains(&pushes), "{mode}: {pushes} pushes");
        assert!(
            deciding > 0 && deciding < pushes,
            "{mode}: {deciding} of {pushes}"
        );
        let (p50, p99, max) = (
            l["p50_ms"].as_f64().unwrap(),
            l["p99_ms"].as_f64().unwrap(),
            l["max_ms"].as_f64().unwrap(),
        );
        assert!(p50 <= p99 && p99 <= max && max > 0.0, "{mode}: {l}");
    }
    // The half-precision weights and the fixed point change the cost, not which
    // pushes decide.
    for other in ["stream_causal_half", "stream_causal_fixed_point"] {
        assert_eq!(
            v["stream_causal"]["deciding"], v[other]["deciding"],
            "{out}"
        );
    }
    // On the host (cpu) the paper's decoder with --fixed-point took passes: at least one,
    // fewer than its 20 steps.
    let passes = v["fixed_point_passes"]
        .as_u64()
        .unwrap_or_else(|| panic!("{out}"));
    assert!((1..20).contains(&passes), "{passes} passes: {out}");
    // Causal fusion decides a query (10 Hz) at a time; half-window strides decide several.
    assert!(
        v["stream_causal"]["deciding"].as_u64() > v["stream_strided"]["deciding"].as_u64(),
        "{out}"
    );
    let text = ok(&aftvo(&["bench", "aft", "--config", s(&cfg), "--quick"]));
    assert!(
        text.contains("windows/s")
            && text.contains("p99")
            && text.contains("encoding one window")
            && text.contains("% of the feed-forward's second weights"),
        "{text}"
    );
    let err = fails(&aftvo(&[
        "bench",
        "aft",
        "--config",
        s(&cfg),
        "--stream-seconds",
        "3",
    ]));
    assert!(err.contains("--stream-seconds 3"), "{err}");
}
