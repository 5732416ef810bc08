//! The bad-input corpus (docs/reliability.md): absurd options, broken files and inputs that
//! used to hang, panic, abort or make up a trajectory. Each case runs the binary with a time
//! limit and must end within it, without a panic or a signal, either refusing (non-zero exit,
//! `error:` and a message naming the input) or succeeding with what it says.

mod common;

use common::*;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// How long any case may take.
const LIMIT: Duration = Duration::from_secs(60);

/// What a case must do.
enum Expect {
    /// Exit non-zero with `error:` and these texts in stderr.
    Refuse(&'static [&'static str]),
    /// Exit 0 with these texts in stderr (warnings, notes).
    Succeed(&'static [&'static str]),
}

struct Case {
    name: &'static str,
    args: Vec<String>,
    stdin: Option<Vec<u8>>,
    expect: Expect,
}

fn case(name: &'static str, args: &[&str], expect: Expect) -> Case {
    Case {
        name,
        args: args.iter().map(|a| a.to_string()).collect(),
        stdin: None,
        expect,
    }
}

/// Runs one case: its row of the corpus table (docs/reliability.md) and a failure description,
/// or None when it behaved.
fn run_case(c: &Case) -> (String, Option<String>) {
    let start = Instant::now();
    let (first_line, failure) = run_inner(c);
    let row = format!(
        "| {} | {} | {:.2} s |",
        c.name,
        first_line.replace('|', "\\|"),
        start.elapsed().as_secs_f64()
    );
    (row, failure)
}

/// The first message line (error or warning) and the failure, if any.
fn run_inner(c: &Case) -> (String, Option<String>) {
    let (stderr, failure) = run_child(c);
    let first = stderr
        .lines()
        .find(|l| l.starts_with("error:"))
        .or_else(|| {
            stderr
                .lines()
                .find(|l| l.starts_with("warning:") || l.starts_with("note:"))
        })
        .or_else(|| stderr.lines().last())
        .unwrap_or("")
        .to_string();
    let first = if first.chars().count() > 160 {
        format!("{}…", first.chars().take(160).collect::<String>())
    } else {
        first
    };
    (format!("`{first}`"), failure)
}

/// Runs the binary: stderr and a failure description, or None when it behaved.
fn run_child(c: &Case) -> (String, Option<String>) {
    let start = Instant::now();
    let mut child = Command::new(env!("CARGO_BIN_EXE_aftvo"))
        .args(&c.args)
        .stdin(if c.stdin.is_some() {
            Stdio::piped()
        } else {
            Stdio::null()
        })
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn aftvo");
    if let Some(input) = &c.stdin {
        let mut stdin = child.stdin.take().expect("stdin");
        let input = input.clone();
        std::thread::spawn(move || {
            let _ = stdin.write_all(&input);
        });
    }
    // Drain the pipes on threads so that a chatty case cannot block.
    let mut out = child.stdout.take().expect("stdout");
    let mut err = child.stderr.take().expect("stderr");
    let out_t = std::thread::spawn(move || {
        let mut v = Vec::new();
        let _ = std::io::Read::read_to_end(&mut out, &mut v);
        v
    });
    let err_t = std::thread::spawn(move || {
        let mut v = Vec::new();
        let _ = std::io::Read::read_to_end(&mut err, &mut v);
        v
    });
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        if start.elapsed() > LIMIT {
            let _ = child.kill();
            let _ = child.wait();
            return (
                String::new(),
                Some(format!(
                    "{}: still running after {LIMIT:?} (a hang)",
                    c.name
                )),
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let _ = out_t.join();
    let stderr = String::from_utf8_lossy(&err_t.join().unwrap_or_default()).into_owned();
    let fail = |msg: String| (stderr.clone(), Some(msg));
    if stderr.contains("panicked") || status.code() == Some(101) {
        return fail(format!("{}: panicked: {stderr}", c.name));
    }
    let Some(code) = status.code() else {
        return fail(format!(
            "{}: killed by a signal ({status}): {stderr}",
            c.name
        ));
    };
    let (want_ok, texts) = match &c.expect {
        Expect::Refuse(t) => (false, *t),
        Expect::Succeed(t) => (true, *t),
    };
    if want_ok != (code == 0) {
        return fail(format!(
            "{}: exit code {code}, expected {}: {stderr}",
            c.name,
            if want_ok { "success" } else { "a refusal" }
        ));
    }
    if !want_ok && !stderr.contains("error:") {
        return fail(format!("{}: no `error:` line: {stderr}", c.name));
    }
    for t in texts {
        if !stderr.contains(t) {
            return fail(format!("{}: stderr lacks {t:?}: {stderr}", c.name));
        }
    }
    (stderr, None)
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).expect("write");
    p
}

/// A TUM line of a pose at `t` moving along x.
fn tum_line(t: f64, x: f64) -> String {
    format!("{t} {x} 0 0 0 0 0 1\n")
}

/// Overwrites every tensor of a safetensors file with NaN (a run whose weights diverged).
fn poison_safetensors(path: &Path) {
    let bytes = std::fs::read(path).expect("read safetensors");
    let n = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes")) as usize;
    let mut out = bytes[..8 + n].to_vec();
    let data = &bytes[8 + n..];
    for chunk in data.chunks(4) {
        if chunk.len() == 4 {
            out.extend_from_slice(&f32::NAN.to_le_bytes());
        } else {
            out.extend_from_slice(chunk);
        }
    }
    std::fs::write(path, out).expect("write safetensors");
}

#[test]
fn every_bad_input_ends_quickly_with_a_message_and_no_panic() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let data = d.join("data");
    ok(&aftvo(&[
        "synth",
        "--sequences",
        "3",
        "--seconds",
        "6",
        "--seed",
        "3",
        "--split",
        "train=0.34,val=0.33,test=0.33",
        "--conditions",
        "daylight=1",
        "--out",
        s(&data),
    ]));
    let tiny = write(
        d,
        "tiny.toml",
        "[model]\nd_model = 16\nd_ff = 32\nn_heads = 2\nencoder_layers = 1\ndecoder_layers = 1\n\
         [train]\nepochs = 1\nwindows_per_epoch = 8\nbatch_size = 8\n",
    );
    let run = d.join("run");
    ok(&aftvo(&[
        "train",
        "aft",
        "--data",
        s(&data),
        "--config",
        s(&tiny),
        "--out",
        s(&run),
    ]));
    let nan_run = d.join("nan-run");
    copy_dir(&run, &nan_run);
    poison_safetensors(&nan_run.join("best.safetensors"));
    let broken_run = d.join("broken-run");
    copy_dir(&run, &broken_run);
    std::fs::write(broken_run.join("run.json"), "{\"cameras\": [").unwrap();
    let truncated_run = d.join("truncated-run");
    copy_dir(&run, &truncated_run);
    let st = std::fs::read(run.join("best.safetensors")).unwrap();
    std::fs::write(truncated_run.join("best.safetensors"), &st[..st.len() / 2]).unwrap();

    let index: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(data.join("dataset.json")).unwrap()).unwrap();
    let seq = index["sequences"][0]["name"].as_str().unwrap().to_string();
    let ms = data.join(&seq).join("measurements.jsonl");
    let ms_text = std::fs::read_to_string(&ms).unwrap();
    let lines: Vec<&str> = ms_text.lines().collect();
    let t_of = |l: &str| -> i64 {
        serde_json::from_str::<serde_json::Value>(l).unwrap()["t"]
            .as_i64()
            .unwrap()
    };
    let (t0, t1) = (t_of(lines[0]), t_of(lines[lines.len() - 1]));

    // Measurements with 39 cameras the run does not know, beside the known ones.
    let mut unknown = ms_text.clone();
    for (k, line) in lines.iter().enumerate().take(39) {
        let l = line.replace("CAM_", &format!("XCAM{k}_"));
        unknown = format!("{l}\n{unknown}");
    }
    let mut sorted: Vec<&str> = unknown.lines().collect();
    sorted.sort_by_key(|l| t_of(l));
    let unknown = write(d, "unknown.jsonl", &(sorted.join("\n") + "\n"));
    // A gap of 5 s with no measurement in the middle of the stream.
    let gap: Vec<&str> = lines
        .iter()
        .copied()
        .filter(|l| {
            let t = t_of(l);
            t < t0 + 1_000_000 || t > t0 + 6_000_000 - 200_000
        })
        .collect();
    let gap_ms = write(d, "gap.jsonl", &(gap.join("\n") + "\n"));
    // Query files: reaching 20 s beyond the measurements, and one inside them.
    let mut beyond = String::new();
    let mut inside = String::new();
    for k in 0..=((t1 - t0) / 100_000 + 200) {
        let t = (t0 + k * 100_000) as f64 / 1e6;
        beyond.push_str(&tum_line(t, 0.0));
        if t0 + k * 100_000 <= t1 {
            inside.push_str(&tum_line(t, 0.0));
        }
    }
    let beyond = write(d, "beyond.tum", &beyond);
    let before: String = (0..100)
        .map(|k| tum_line((t0 - 20_000_000 + k * 100_000) as f64 / 1e6, 0.0))
        .collect::<String>()
        + &inside;
    let inside = write(d, "inside.tum", &inside);
    let before = write(d, "before.tum", &before);
    // A dataset whose ground truth is 1000 s away from its measurements.
    let far_gt: String = (0..60)
        .map(|k| tum_line((t0 as f64) / 1e6 + 1000.0 + k as f64 * 0.1, k as f64))
        .collect();
    let far_gt = write(d, "far_gt.tum", &far_gt);
    let huge = write(
        d,
        "huge.tum",
        &(tum_line(0.0, 0.0) + &tum_line(1.0, 1e308) + &tum_line(2.0, -1e308)),
    );
    let one_pose = write(d, "one.tum", &tum_line(0.0, 0.0));
    let line = write(
        d,
        "line.tum",
        &(0..20)
            .map(|k| tum_line(k as f64, k as f64))
            .collect::<String>(),
    );
    let cfg = |name: &str, text: &str| write(d, name, text);
    let window0 = cfg("window0.toml", "[train]\nwindow_s = 0.0\n");
    let heads = cfg("heads.toml", "[model]\nd_model = 100\nn_heads = 3\n");
    let heads0 = cfg("heads0.toml", "[model]\nn_heads = 0\n");
    let positions0 = cfg("positions0.toml", "[model]\nmax_positions = 0\n");
    let lr = cfg("lr.toml", "[train]\nlr = -1.0\n");
    let partial = cfg("partial.toml", "[model]\nd_model = 64\n");
    let unknown_key = cfg("unknown_key.toml", "[model]\nd_modle = 64\n");
    let sim_sigma = cfg("sim_sigma.toml", "[model]\nsigma_trans_m = -0.1\n");
    let sim_section = cfg("sim_section.toml", "[drivng]\nx = 1\n");
    let rig_twice = cfg(
        "rig.toml",
        "[[camera]]\nname = 'A'\nposition_m = [0, 0, 0]\nyaw_deg = 0\nrate_hz = 10\n\
         [[camera]]\nname = 'A'\nposition_m = [0, 0, 0]\nyaw_deg = 90\nrate_hz = 10\n",
    );
    let garbage = write(d, "garbage.jsonl", &format!("{}\nnot json\n", lines[0]));
    let empty = write(d, "empty.jsonl", "");
    let inf_ms = write(
        d,
        "inf.jsonl",
        "{\"camera\":\"CAM_FRONT\",\"t_prev\":0,\"t\":100000,\"mixture\":[{\"w\":1,\"mu\":[1e999,0,0,0,0,0],\"sigma\":[1,1,1,1,1,1]}]}\n",
    );
    let bad_meta_data = d.join("bad-meta");
    copy_dir(&data, &bad_meta_data);
    for e in index["sequences"].as_array().unwrap() {
        let meta_path = bad_meta_data
            .join(e["name"].as_str().unwrap())
            .join("meta.json");
        let meta = std::fs::read_to_string(&meta_path).unwrap();
        let mut v: serde_json::Value = serde_json::from_str(&meta).unwrap();
        v["cameras"][0]["T_body_cam"][0] = serde_json::json!(7.0);
        std::fs::write(&meta_path, serde_json::to_string(&v).unwrap()).unwrap();
    }
    let escaping_data = d.join("escaping");
    std::fs::create_dir_all(&escaping_data).unwrap();
    std::fs::write(
        escaping_data.join("dataset.json"),
        "{\"preset\":\"x\",\"seed\":0,\"sequences\":[{\"name\":\"../data\",\"split\":\"test\",\"condition\":\"daylight\"}]}",
    )
    .unwrap();
    let out_tum = d.join("out.tum");
    let fuse = |extra: &[&str]| -> Vec<String> {
        let mut a = vec!["fuse", "--run", s(&run)];
        a.extend_from_slice(extra);
        a.iter().map(|x| x.to_string()).collect()
    };
    let with_out = |mut a: Vec<String>| {
        a.extend(["--out".to_string(), s(&out_tum).to_string()]);
        a
    };
    let mut shuffled: Vec<String> = lines.iter().map(|l| l.to_string()).collect();
    // Swap neighbours (≤ ~0.1 s apart: within the default reordering bound) and repeat some.
    for k in (0..shuffled.len() - 1).step_by(7) {
        shuffled.swap(k, k + 1);
    }
    for k in (0..shuffled.len()).step_by(50).rev() {
        let dup = shuffled[k].clone();
        shuffled.insert(k, dup);
    }
    // Every measurement but the first, then the first: 6 s later than the stream.
    let very_late = format!("{}\n{}\n", lines[1..].join("\n"), lines[0]);

    let mut cases = vec![
        // Options that used to hang.
        Case {
            args: with_out(fuse(&["--measurements", s(&ms), "--queries", "1e9hz"])),
            ..case(
                "fuse --queries 1e9hz",
                &[],
                Expect::Refuse(&["--queries", "(0, 1000] Hz"]),
            )
        },
        Case {
            args: with_out(fuse(&[
                "--measurements",
                s(&ms),
                "--window-seconds",
                "1e30",
            ])),
            ..case(
                "fuse --window-seconds 1e30",
                &[],
                Expect::Refuse(&["--window-seconds"]),
            )
        },
        Case {
            args: with_out(fuse(&["--measurements", s(&ms), "--window-seconds", "0"])),
            ..case(
                "fuse --window-seconds 0",
                &[],
                Expect::Refuse(&["--window-seconds"]),
            )
        },
        Case {
            args: with_out(fuse(&["--measurements", s(&ms), "--window-seconds", "30"])),
            ..case(
                "fuse --window-seconds beyond the model's positions",
                &[],
                Expect::Refuse(&["positions"]),
            )
        },
        Case {
            args: with_out(fuse(&["--measurements", s(&ms), "--lag", "-1"])),
            ..case("fuse --lag -1", &[], Expect::Refuse(&["--lag"]))
        },
        Case {
            args: with_out(fuse(&["--measurements", s(&ms), "--lag", "1e9"])),
            ..case("fuse --lag 1e9", &[], Expect::Refuse(&["--lag"]))
        },
        case(
            "train: window_s = 0",
            &[
                "train",
                "aft",
                "--data",
                s(&data),
                "--config",
                s(&window0),
                "--out",
                s(&d.join("r1")),
            ],
            Expect::Refuse(&["train.window_s", "window0.toml"]),
        ),
        // Configurations that used to panic.
        case(
            "train: d_model not divisible by n_heads",
            &[
                "train",
                "aft",
                "--data",
                s(&data),
                "--config",
                s(&heads),
                "--out",
                s(&d.join("r2")),
            ],
            Expect::Refuse(&["model.d_model", "not divisible"]),
        ),
        case(
            "train: n_heads = 0",
            &[
                "train",
                "aft",
                "--data",
                s(&data),
                "--config",
                s(&heads0),
                "--out",
                s(&d.join("r3")),
            ],
            Expect::Refuse(&["model.n_heads"]),
        ),
        case(
            "train: max_positions = 0",
            &[
                "train",
                "aft",
                "--data",
                s(&data),
                "--config",
                s(&positions0),
                "--out",
                s(&d.join("r4")),
            ],
            Expect::Refuse(&["model.max_positions"]),
        ),
        case(
            "train: lr = -1",
            &[
                "train",
                "aft",
                "--data",
                s(&data),
                "--config",
                s(&lr),
                "--out",
                s(&d.join("r5")),
            ],
            Expect::Refuse(&["train.lr"]),
        ),
        case(
            "train: --epochs 0",
            &[
                "train",
                "aft",
                "--data",
                s(&data),
                "--config",
                s(&tiny),
                "--epochs",
                "0",
                "--out",
                s(&d.join("r6")),
            ],
            Expect::Refuse(&["train.epochs"]),
        ),
        case(
            "train mdn --devices cpu,gpu",
            &[
                "train",
                "mdn",
                "--data",
                s(&data),
                "--devices",
                "cpu,gpu",
                "--out",
                s(&d.join("m1")),
            ],
            Expect::Refuse(&["unknown device `gpu`"]),
        ),
        case(
            "train mdn --devices with --device",
            &[
                "train",
                "mdn",
                "--data",
                s(&data),
                "--device",
                "cpu",
                "--devices",
                "cpu",
                "--out",
                s(&d.join("m2")),
            ],
            Expect::Refuse(&["--devices", "cannot be used with"]),
        ),
        case(
            "train: unknown key",
            &[
                "train",
                "aft",
                "--config",
                s(&unknown_key),
                "--print-config",
            ],
            Expect::Refuse(&["d_modle", "unknown_key.toml"]),
        ),
        case(
            "train: partial config says which defaults it took",
            &["train", "aft", "--config", s(&partial), "--print-config"],
            Expect::Succeed(&["does not set", "model.n_heads = 4", "train.lr = 0.0005"]),
        ),
        case(
            "synth --seconds 1e12",
            &[
                "synth",
                "--sequences",
                "1",
                "--seconds",
                "1e12",
                "--out",
                s(&d.join("s1")),
            ],
            Expect::Refuse(&["--seconds"]),
        ),
        case(
            "synth --sequences 0",
            &["synth", "--sequences", "0", "--out", s(&d.join("s2"))],
            Expect::Refuse(&["--sequences"]),
        ),
        case(
            "synth: 1e6 sequences × 30 s",
            &["synth", "--sequences", "1000000", "--out", s(&d.join("s3"))],
            Expect::Refuse(&["--sequences"]),
        ),
        case(
            "synth --gt-rate 0",
            &[
                "synth",
                "--sequences",
                "1",
                "--gt-rate",
                "0",
                "--out",
                s(&d.join("s4")),
            ],
            Expect::Refuse(&["--gt-rate"]),
        ),
        case(
            "synth: negative sigma in the config",
            &[
                "synth",
                "--sequences",
                "1",
                "--config",
                s(&sim_sigma),
                "--out",
                s(&d.join("s5")),
            ],
            Expect::Refuse(&["model.sigma_trans_m"]),
        ),
        case(
            "synth: unknown section",
            &[
                "synth",
                "--sequences",
                "1",
                "--config",
                s(&sim_section),
                "--out",
                s(&d.join("s6")),
            ],
            Expect::Refuse(&["drivng"]),
        ),
        case(
            "plot traj: coordinates of 1e308",
            &[
                "plot",
                "traj",
                "--gt",
                s(&huge),
                "--est",
                s(&huge),
                "--out",
                s(&d.join("p.png")),
            ],
            Expect::Refuse(&["cannot be drawn"]),
        ),
        case(
            "measurements from-trajectory --sigma-rot inf",
            &[
                "measurements",
                "from-trajectory",
                "--traj",
                s(&line),
                "--camera",
                "A",
                "--sigma-rot",
                "inf",
                "--out",
                s(&d.join("m1.jsonl")),
            ],
            Expect::Refuse(&["--sigma-rot"]),
        ),
        case(
            "measurements from-trajectory --camera ''",
            &[
                "measurements",
                "from-trajectory",
                "--traj",
                s(&line),
                "--camera",
                "",
                "--out",
                s(&d.join("m2.jsonl")),
            ],
            Expect::Refuse(&["--camera"]),
        ),
        case(
            "measurements from-trajectory --every 0",
            &[
                "measurements",
                "from-trajectory",
                "--traj",
                s(&line),
                "--camera",
                "A",
                "--every",
                "0",
                "--out",
                s(&d.join("m3.jsonl")),
            ],
            Expect::Refuse(&["--every"]),
        ),
        // Results that used to be non-finite.
        case(
            "eval rpe --json of one pose",
            &[
                "eval",
                "rpe",
                "--gt",
                s(&one_pose),
                "--est",
                s(&one_pose),
                "--json",
            ],
            Expect::Refuse(&["no pose pair"]),
        ),
        case(
            "eval ape --json of 1e308 coordinates",
            &[
                "eval",
                "ape",
                "--gt",
                s(&huge),
                "--est",
                s(&line),
                "--json",
                "--max-diff",
                "10",
            ],
            Expect::Refuse(&["not finite"]),
        ),
        Case {
            args: vec![
                "fuse",
                "--run",
                s(&nan_run),
                "--measurements",
                s(&ms),
                "--out",
                s(&out_tum),
            ]
            .into_iter()
            .map(String::from)
            .collect(),
            ..case(
                "fuse with NaN weights",
                &[],
                Expect::Refuse(&["not finite", "nothing was written"]),
            )
        },
        // Trajectories that used to be made up.
        Case {
            args: with_out(fuse(&["--measurements", s(&ms), "--queries", s(&beyond)])),
            ..case(
                "fuse: queries 20 s after the measurements",
                &[],
                Expect::Refuse(&["after the measurements' span", "--extrapolate"]),
            )
        },
        Case {
            args: with_out(fuse(&["--measurements", s(&ms), "--queries", s(&before)])),
            ..case(
                "fuse: queries 20 s before the measurements",
                &[],
                Expect::Refuse(&["100 query times before", "--extrapolate"]),
            )
        },
        Case {
            args: with_out(fuse(&["--measurements", s(&ms), "--queries", s(&inside)])),
            ..case(
                "fuse: queries inside the measurements",
                &[],
                Expect::Succeed(&["fused poses"]),
            )
        },
        Case {
            args: with_out(fuse(&["--measurements", s(&gap_ms), "--queries", "10hz"])),
            ..case(
                "fuse: a 5 s gap in the measurements",
                &[],
                Expect::Refuse(&["gap", "--window-seconds"]),
            )
        },
        case(
            "dataset assemble: ground truth 1000 s away",
            &[
                "dataset",
                "assemble",
                "--gt",
                s(&far_gt),
                "--measurements",
                s(&ms),
                "--out",
                s(&d.join("asm")),
            ],
            Expect::Refuse(&["do not overlap"]),
        ),
        Case {
            args: with_out(fuse(&["--measurements", s(&unknown), "--queries", "10hz"])),
            ..case(
                "fuse: 39 unknown cameras",
                &[],
                Expect::Succeed(&["39 cameras the run was not trained with", "XCAM0_"]),
            )
        },
        // Streams.
        Case {
            args: fuse(&[
                "--stream",
                "--queries",
                "10hz",
                "--out",
                s(&d.join("shuffled.tum")),
            ]),
            stdin: Some((shuffled.join("\n") + "\n").into_bytes()),
            ..case(
                "fuse --stream: reordered and repeated measurements",
                &[],
                Expect::Succeed(&["repeated measurements ignored"]),
            )
        },
        Case {
            args: fuse(&["--stream", "--queries", "10hz", "--out", "-"]),
            stdin: Some(very_late.into_bytes()),
            ..case(
                "fuse --stream: a measurement 6 s late",
                &[],
                Expect::Succeed(&["dropped"]),
            )
        },
        Case {
            args: fuse(&["--stream", "--out", "-"]),
            stdin: Some(std::fs::read(&garbage).unwrap()),
            ..case(
                "fuse --stream: a line that is not JSON",
                &[],
                Expect::Refuse(&["<stdin>:2:"]),
            )
        },
        Case {
            args: fuse(&["--stream", "--out", "-"]),
            stdin: Some(ms_text.replace("\"CAM_", "\"OTHER_").into_bytes()),
            ..case(
                "fuse --stream: only unknown cameras",
                &[],
                Expect::Refuse(&["none of its cameras"]),
            )
        },
        Case {
            args: with_out(fuse(&["--measurements", s(&empty)])),
            ..case(
                "fuse: an empty measurement file",
                &[],
                Expect::Refuse(&["holds no measurement"]),
            )
        },
        // Broken files and run directories.
        Case {
            args: with_out(fuse(&["--measurements", s(&inf_ms)])),
            ..case(
                "fuse: measurement with 1e999",
                &[],
                Expect::Refuse(&["inf.jsonl:1:"]),
            )
        },
        Case {
            args: with_out(fuse(&["--measurements", s(&garbage)])),
            ..case(
                "fuse: measurement file with a broken line",
                &[],
                Expect::Refuse(&["garbage.jsonl:2:"]),
            )
        },
        case(
            "fuse: run directory that does not exist",
            &[
                "fuse",
                "--run",
                s(&d.join("nope")),
                "--measurements",
                s(&ms),
                "--out",
                s(&out_tum),
            ],
            Expect::Refuse(&["nope"]),
        ),
        case(
            "fuse: broken run.json",
            &[
                "fuse",
                "--run",
                s(&broken_run),
                "--measurements",
                s(&ms),
                "--out",
                s(&out_tum),
            ],
            Expect::Refuse(&["run.json"]),
        ),
        case(
            "fuse: truncated best.safetensors",
            &[
                "fuse",
                "--run",
                s(&truncated_run),
                "--measurements",
                s(&ms),
                "--out",
                s(&out_tum),
            ],
            Expect::Refuse(&["best.safetensors"]),
        ),
        case(
            "fuse --data with --out -",
            &["fuse", "--run", s(&run), "--data", s(&data), "--out", "-"],
            Expect::Refuse(&["output folder"]),
        ),
        case(
            "fuse: a camera's T_body_cam is not a rotation",
            &[
                "fuse",
                "--run",
                s(&run),
                "--data",
                s(&bad_meta_data),
                "--split",
                "train",
                "--out",
                s(&d.join("f1")),
            ],
            Expect::Refuse(&["meta.json", "rigid"]),
        ),
        case(
            "dataset info: an index naming ../",
            &["dataset", "info", s(&escaping_data)],
            Expect::Refuse(&["dataset.json", "path separators"]),
        ),
        case(
            "dataset assemble: a rig with two cameras of one name",
            &[
                "dataset",
                "assemble",
                "--gt",
                s(&line),
                "--measurements",
                s(&ms),
                "--rig",
                s(&rig_twice),
                "--out",
                s(&d.join("asm2")),
            ],
            Expect::Refuse(&["two cameras"]),
        ),
        case(
            "baseline smoother --lag -1",
            &[
                "baseline",
                "smoother",
                "--data",
                s(&data),
                "--lag",
                "-1",
                "--out",
                s(&d.join("b1")),
            ],
            Expect::Refuse(&["--lag"]),
        ),
        case(
            "eval rpe --max-diff -1",
            &[
                "eval",
                "rpe",
                "--gt",
                s(&line),
                "--est",
                s(&line),
                "--max-diff",
                "-1",
            ],
            Expect::Refuse(&["--max-diff"]),
        ),
        case(
            "eval rpe --delta-tol -1",
            &[
                "eval",
                "rpe",
                "--gt",
                s(&line),
                "--est",
                s(&line),
                "--delta",
                "2",
                "--delta-unit",
                "m",
                "--all-pairs",
                "--delta-tol",
                "-1",
            ],
            Expect::Refuse(&["--delta-tol", "[0, 1]"]),
        ),
        case(
            "dataset two-sources --noise-factor -1",
            &[
                "dataset",
                "two-sources",
                "--gt",
                s(&line),
                "--vo",
                s(&line),
                "--val-from",
                "3",
                "--test-from",
                "6",
                "--noise-factor",
                "-1",
                "--out",
                s(&d.join("two")),
            ],
            Expect::Refuse(&["--noise-factor", "[0, 100]"]),
        ),
        case(
            "eval rpe --delta 0",
            &[
                "eval",
                "rpe",
                "--gt",
                s(&line),
                "--est",
                s(&line),
                "--delta",
                "0",
            ],
            Expect::Refuse(&["delta"]),
        ),
    ];
    // `--out` is honoured by --stream: the poses land in the file.
    let stream_file = d.join("stream.tum");
    cases.push(Case {
        args: fuse(&["--stream", "--queries", "10hz", "--out", s(&stream_file)]),
        stdin: Some(ms_text.clone().into_bytes()),
        ..case(
            "fuse --stream --out FILE",
            &[],
            Expect::Succeed(&["fused", "stream.tum"]),
        )
    });

    let results: Vec<(String, Option<String>)> = cases.iter().map(run_case).collect();
    // The corpus as a table (`cargo test --workspace -- every_bad_input --nocapture`).
    eprintln!("| case | first message | time |\n|---|---|---|");
    for (row, _) in &results {
        eprintln!("{row}");
    }
    let failures: Vec<String> = results.into_iter().filter_map(|r| r.1).collect();
    assert!(
        failures.is_empty(),
        "{} of {} cases misbehaved:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n\n")
    );
    let streamed = std::fs::read_to_string(&stream_file).unwrap();
    assert!(streamed.lines().count() >= 50, "{streamed}");
    // What the stream wrote is what the file fusion writes.
    let file_out = d.join("file.tum");
    ok(&aftvo(&[
        "fuse",
        "--run",
        s(&run),
        "--measurements",
        s(&ms),
        "--queries",
        "10hz",
        "--out",
        s(&file_out),
    ]));
    let body = |t: &str| -> Vec<String> {
        t.lines()
            .filter(|l| !l.starts_with('#'))
            .map(String::from)
            .collect()
    };
    let from_file = body(&std::fs::read_to_string(&file_out).unwrap());
    assert_eq!(body(&streamed), from_file);
    // Reordered within the bound and repeated: the same poses.
    let reordered = std::fs::read_to_string(d.join("shuffled.tum")).unwrap();
    assert_eq!(
        body(&reordered),
        from_file,
        "the reordering buffer put them back"
    );
}
