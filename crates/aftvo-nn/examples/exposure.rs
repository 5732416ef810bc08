//! Diagnostic of a trained run on a dataset's test split: translation RMSE of the same tiling
//! windows decoded with teacher forcing (true previous poses fed back) and autoregressively (own
//! outputs fed back), the autoregressive error by step position from the window's end, and the
//! error of the sliding-window fusion (`aftvo fuse`) by query index modulo the 1 s stride.
//! It found the fusion bug where each new window started decoding mid-window (fused RMSE 0.072 m
//! against 0.041 m for whole windows; 0.043 m after the fix).
//!
//! `cargo run --release -p aftvo-nn --example exposure -- RUN DATA`
use aftvo_core::dataset::{Dataset, Split};
use aftvo_nn::batch::batch;
use aftvo_nn::data::{load_split, tiling_windows};
use aftvo_nn::run::RunDir;
use burn::tensor::Device;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() != 3 {
        eprintln!("usage: exposure RUN DATA");
        std::process::exit(2);
    }
    let dev = Device::flex();
    let run = RunDir::new(&args[1]);
    let (model, cfg, state) = run.load_best(&dev).unwrap();
    let ds = Dataset::open(std::path::Path::new(&args[2])).unwrap();
    let seqs = load_split(&ds, Split::Test, &state.cameras, &state.calibration, &cfg).unwrap();
    let windows = tiling_windows(&seqs, cfg.train.window_s, &state.norm);
    let nc = state.cameras.cameras.len();
    let (mut tf, mut ar, mut n) = (0.0, 0.0, 0.0);
    let mut from_end = [(0.0f64, 0.0f64); 25];
    for chunk in windows.chunks(16) {
        let b = batch(chunk, &cfg, nc, &dev);
        let t: Vec<f32> = b.targets.clone().into_data().try_to_vec().unwrap();
        let m: Vec<f32> = b.target_mask.clone().into_data().try_to_vec().unwrap();
        let f: Vec<f32> = model.forward(&b).into_data().try_to_vec().unwrap();
        let d: Vec<f32> = model.decode(&b, true).into_data().try_to_vec().unwrap();
        let u = m.len() / chunk.len();
        for (k, &mk) in m.iter().enumerate() {
            if mk == 0.0 {
                continue;
            }
            let (w, step) = (k / u, k % u);
            let back = (b.steps[w] - 1 - step).min(24);
            let ee = (0..3)
                .map(|i| (d[k * 6 + i] - t[k * 6 + i]).powi(2))
                .sum::<f32>() as f64;
            from_end[back].0 += ee;
            from_end[back].1 += 1.0;
            let e = |p: &[f32]| {
                (0..3)
                    .map(|i| (p[k * 6 + i] - t[k * 6 + i]).powi(2))
                    .sum::<f32>() as f64
            };
            tf += e(&f);
            ar += e(&d);
            n += 1.0;
        }
    }
    for (i, (e, c)) in from_end.iter().enumerate() {
        if *c > 0.0 {
            println!("step {i} from the end: AR RMSE {:.4} ({c})", (e / c).sqrt());
        }
    }
    // The fused (sliding-window) trajectories: error per step by position in the stride.
    let fusion = aftvo_nn::fuse::Fusion::load(&run, &dev).unwrap();
    let mut by_phase = [(0.0f64, 0.0f64); 10];
    let mut total = (0.0, 0.0);
    for e in ds.entries(Some(Split::Test)) {
        let s = ds.load(e).unwrap();
        let q = s.gt.stamps_us().unwrap();
        let t = aftvo_nn::fuse::fuse_sequence(
            &fusion,
            &s.measurements,
            aftvo_nn::fuse::Queries::Times(q.clone()),
            2.0,
        )
        .expect("fuse");
        let gt_rel = s.gt.relative_poses();
        let est_rel = t.relative_poses();
        assert_eq!(t.len(), s.gt.len());
        for (k, (g, p)) in gt_rel.iter().zip(&est_rel).enumerate() {
            let err = (g.translation - p.translation).norm_squared();
            by_phase[(k + 1) % 10].0 += err;
            by_phase[(k + 1) % 10].1 += 1.0;
            total.0 += err;
            total.1 += 1.0;
        }
    }
    for (i, (e, c)) in by_phase.iter().enumerate() {
        println!(
            "fused, query index mod 10 = {i}: RMSE {:.4} ({c})",
            (e / c).sqrt()
        );
    }
    println!(
        "fused: RMSE {:.4} over {}",
        (total.0 / total.1).sqrt(),
        total.1
    );
    println!(
        "{} windows, {n} steps: teacher-forced RMSE {:.4} m, autoregressive RMSE {:.4} m",
        windows.len(),
        (tf / n).sqrt(),
        (ar / n).sqrt()
    );
}
