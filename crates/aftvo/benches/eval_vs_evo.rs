//! Benchmark: `aftvo eval rpe` against `evo_rpe` on the same files, whole process, side by side.
//!
//!     cargo bench -p aftvo --bench eval_vs_evo            # evo_rpe from PATH, or EVO_RPE=/path
//!
//! Both commands run interleaved (aftvo, evo, aftvo, evo, …) so that machine noise hits both; the
//! figure that matters is the ratio of the medians. Without evo installed only aftvo is timed.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

const RUNS: usize = 10;

fn time(cmd: &[String]) -> Option<f64> {
    let start = Instant::now();
    let status = Command::new(&cmd[0])
        .args(&cmd[1..])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .ok()?;
    status.success().then(|| start.elapsed().as_secs_f64())
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn evo_rpe() -> Option<String> {
    if let Ok(p) = std::env::var("EVO_RPE") {
        return Some(p);
    }
    let ok = Command::new("evo_rpe")
        .arg("-h")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status();
    ok.ok()
        .filter(|s| s.success())
        .map(|_| "evo_rpe".to_string())
}

fn main() {
    let aftvo = env!("CARGO_BIN_EXE_aftvo").to_string();
    let shared = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/trajectories");
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("../aftvo-core/tests/data/evo_cases");
    // One workload: the same pair evaluated by both tools (gt, est, aftvo extras, evo mode + extras).
    struct Workload {
        name: &'static str,
        dir: PathBuf,
        gt: &'static str,
        est: &'static str,
        aftvo_extra: &'static [&'static str],
        evo_mode: &'static str,
        evo_extra: &'static [&'static str],
    }
    let workloads = if shared.is_dir() {
        vec![
            Workload {
                name: "KITTI 00 (4541 poses), RPE trans delta 1",
                dir: shared.clone(),
                gt: "KITTI_00_gt.txt",
                est: "KITTI_00_ORB.txt",
                aftvo_extra: &[],
                evo_mode: "kitti",
                evo_extra: &["-r", "trans_part"],
            },
            Workload {
                name: "TUM fr2/desk (20957 + 2893 poses, associated), RPE rot-deg",
                dir: shared.clone(),
                gt: "fr2_desk_groundtruth.txt",
                est: "fr2_desk_ORB.txt",
                aftvo_extra: &["--relation", "rot-deg"],
                evo_mode: "tum",
                evo_extra: &["-r", "angle_deg"],
            },
        ]
    } else {
        eprintln!("../shared not found: timing the generated fixtures instead");
        vec![Workload {
            name: "synthetic KITTI (420 poses), RPE trans delta 1",
            dir: fixtures,
            gt: "synth_kitti_gt.txt",
            est: "synth_kitti_est.txt",
            aftvo_extra: &[],
            evo_mode: "kitti",
            evo_extra: &["-r", "trans_part"],
        }]
    };
    let evo = evo_rpe();
    if evo.is_none() {
        eprintln!("evo_rpe not found (pip install evo, or set EVO_RPE): timing aftvo only");
    }
    println!(
        "{:<58} {:>12} {:>12} {:>8}",
        "workload (whole process, median of 10)", "aftvo ms", "evo_rpe ms", "speedup"
    );
    for w in workloads {
        let gt = w.dir.join(w.gt).display().to_string();
        let est = w.dir.join(w.est).display().to_string();
        let mut ours: Vec<String> = [aftvo.as_str(), "eval", "rpe", "--gt", &gt, "--est", &est]
            .iter()
            .map(|s| s.to_string())
            .collect();
        ours.extend(w.aftvo_extra.iter().map(|s| s.to_string()));
        let mut theirs: Vec<String> = vec![w.evo_mode.into(), gt.clone(), est.clone()];
        theirs.extend(w.evo_extra.iter().map(|s| s.to_string()));
        let name = w.name;
        let mut t_ours = Vec::new();
        let mut t_evo = Vec::new();
        for _ in 0..RUNS {
            t_ours.push(time(&ours).expect("aftvo failed on the benchmark input"));
            if let Some(e) = &evo {
                let mut cmd = vec![e.clone()];
                cmd.extend(theirs.iter().cloned());
                if let Some(t) = time(&cmd) {
                    t_evo.push(t);
                }
            }
        }
        let a = median(t_ours) * 1e3;
        if t_evo.is_empty() {
            println!("{name:<58} {a:>12.1} {:>12} {:>8}", "-", "-");
        } else {
            let e = median(t_evo) * 1e3;
            println!("{name:<58} {a:>12.1} {e:>12.1} {:>7.1}×", e / a);
        }
    }
}
