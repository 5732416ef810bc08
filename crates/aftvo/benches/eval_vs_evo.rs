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
    let p = |d: &Path, f: &str| -> String { PathBuf::from(d).join(f).display().to_string() };
    let mut workloads: Vec<(&str, Vec<String>, Vec<String>)> = Vec::new();
    if shared.is_dir() {
        workloads.push((
            "KITTI 00 (4541 poses), RPE trans delta 1",
            vec![
                aftvo.clone(),
                "eval".into(),
                "rpe".into(),
                "--gt".into(),
                p(&shared, "KITTI_00_gt.txt"),
                "--est".into(),
                p(&shared, "KITTI_00_ORB.txt"),
            ],
            vec![
                "kitti".into(),
                p(&shared, "KITTI_00_gt.txt"),
                p(&shared, "KITTI_00_ORB.txt"),
                "-r".into(),
                "trans_part".into(),
            ],
        ));
        workloads.push((
            "TUM fr2/desk (20957 + 2893 poses, associated), RPE rot-deg",
            vec![
                aftvo.clone(),
                "eval".into(),
                "rpe".into(),
                "--gt".into(),
                p(&shared, "fr2_desk_groundtruth.txt"),
                "--est".into(),
                p(&shared, "fr2_desk_ORB.txt"),
                "--relation".into(),
                "rot-deg".into(),
            ],
            vec![
                "tum".into(),
                p(&shared, "fr2_desk_groundtruth.txt"),
                p(&shared, "fr2_desk_ORB.txt"),
                "-r".into(),
                "angle_deg".into(),
            ],
        ));
    } else {
        eprintln!("../shared not found: timing the generated fixtures instead");
        workloads.push((
            "synthetic KITTI (420 poses), RPE trans delta 1",
            vec![
                aftvo.clone(),
                "eval".into(),
                "rpe".into(),
                "--gt".into(),
                p(&fixtures, "synth_kitti_gt.txt"),
                "--est".into(),
                p(&fixtures, "synth_kitti_est.txt"),
            ],
            vec![
                "kitti".into(),
                p(&fixtures, "synth_kitti_gt.txt"),
                p(&fixtures, "synth_kitti_est.txt"),
                "-r".into(),
                "trans_part".into(),
            ],
        ));
    }
    let evo = evo_rpe();
    if evo.is_none() {
        eprintln!("evo_rpe not found (pip install evo, or set EVO_RPE): timing aftvo only");
    }
    println!(
        "{:<58} {:>12} {:>12} {:>8}",
        "workload (whole process, median of 10)", "aftvo ms", "evo_rpe ms", "speedup"
    );
    for (name, ours, theirs) in workloads {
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
