//! Rendering throughput: frames per second of the procedural world at the default 160 × 90
//! (and 320 × 180), per condition, on one thread and on all, and the PNG bytes per frame.
//!
//!     cargo bench -p aftvo-sim --bench render [-- --quick]

use aftvo_sim::model::{Condition, MeasurementConfig};
use aftvo_sim::render::{FrameJob, ImageOptions, Scene, encode_png, frame_jobs, render_frame};
use aftvo_sim::rig::Rig;
use aftvo_sim::rng::Rng;
use aftvo_sim::sequence::simulate;
use aftvo_sim::world::{DrivingConfig, procedural};
use rayon::prelude::*;
use std::time::Instant;

/// Multiply-accumulates of the FlowNetS encoder (conv1 … conv6_1, padding (k−1)/2) on two
/// stacked `w × h` RGB frames, at a width multiplier.
fn flownets_macs(w: usize, h: usize, width: f64) -> f64 {
    // (out channels, kernel, stride) after the 6-channel input.
    let layers = [
        (64, 7, 2),
        (128, 5, 2),
        (256, 5, 2),
        (256, 3, 1),
        (512, 3, 2),
        (512, 3, 1),
        (512, 3, 2),
        (512, 3, 1),
        (1024, 3, 2),
        (1024, 3, 1),
    ];
    let (mut cin, mut w, mut h) = (6.0, w, h);
    let mut macs = 0.0;
    for (c, k, s) in layers {
        let cout = (c as f64 * width).round().max(1.0);
        w = w.div_ceil(s);
        h = h.div_ceil(s);
        macs += (w * h * k * k) as f64 * cin * cout;
        cin = cout;
    }
    macs
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    for (w, h) in [(160, 90), (320, 180)] {
        let row: Vec<String> = [1.0, 0.5, 0.25]
            .iter()
            .map(|m| format!("×{m}: {:.2} GFLOP", 2.0 * flownets_macs(w, h, *m) / 1e9))
            .collect();
        println!(
            "FlowNetS encoder per frame pair at {w}x{h}: {}",
            row.join(", ")
        );
    }
    let rig = Rig::nuscenes();
    let seconds = if quick { 3.0 } else { 10.0 };
    println!("rendering a {seconds} s nuScenes-rig sequence (6 cameras, ~12 Hz), best of 3");
    println!(
        "{:>9} {:>9} {:>8} {:>12} {:>12} {:>10} {:>11}",
        "size", "condition", "frames", "1 thread/s", "all/s", "speed-up", "KiB/frame"
    );
    for size in [
        ImageOptions::default(),
        ImageOptions {
            width: 320,
            height: 180,
        },
    ] {
        for cond in Condition::ALL {
            let mut rng = Rng::new(11);
            let truth = procedural(
                &DrivingConfig::default(),
                seconds,
                1_532_402_927_000_000,
                &mut rng,
            );
            let seq = simulate(truth, &rig, &MeasurementConfig::default(), cond, &mut rng);
            let scene = Scene::new(&seq.truth, 5);
            let jobs = frame_jobs(&seq);
            let run = |par: bool| {
                let f = |j: &FrameJob| {
                    render_frame(&scene, &seq, &rig, cond, 3, size, *j)
                        .map(|(i, _)| encode_png(&i).len())
                        .unwrap_or(0)
                };
                let t = Instant::now();
                let bytes: usize = if par {
                    jobs.par_iter().map(f).sum()
                } else {
                    jobs.iter().map(f).sum()
                };
                (t.elapsed().as_secs_f64(), bytes)
            };
            let best = |par| {
                (0..3)
                    .map(|_| run(par))
                    .fold((f64::INFINITY, 0), |a, b| if b.0 < a.0 { b } else { a })
            };
            let (one, bytes) = best(false);
            let (all, _) = best(true);
            let n = jobs.len() as f64;
            println!(
                "{:>9} {:>9} {:>8} {:>12.0} {:>12.0} {:>9.2}× {:>11.1}",
                size.to_string(),
                cond.name(),
                jobs.len(),
                n / one,
                n / all,
                one / all,
                bytes as f64 / n / 1024.0
            );
        }
        if quick {
            break;
        }
    }
}
