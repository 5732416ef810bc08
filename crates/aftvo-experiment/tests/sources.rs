//! Learning whom to trust from a few thousand frames: KITTI 00's ORB-SLAM2 trajectory and a
//! second, worse source of the same drive report the same sigmas; the AFT trained on frames
//! 0–2999 must fuse frames 3000–4540 better than the better source alone.
//!
//! Needs `../shared/data/trajectories`: skips with a message without it, fails when `CI=true`.

use aftvo_core::dataset::{Dataset, Split};
use aftvo_core::eval::{EvalOptions, evaluate_rpe, whole_trajectory};
use aftvo_core::formats::{Format, read_trajectory};
use aftvo_core::metrics::RpeOptions;
use aftvo_experiment::methods::Estimator;
use aftvo_experiment::sources::{TwoSources, build};
use aftvo_filter::ekf::EkfConfig;
use aftvo_nn::config::AftConfig;
use aftvo_nn::fuse::Fusion;
use aftvo_nn::run::RunDir;
use std::path::{Path, PathBuf};

fn shared_trajectories() -> Option<PathBuf> {
    let root = std::env::var("AFTVO_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|_| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared"));
    let d = root.join("data/trajectories");
    if d.join("KITTI_00_ORB.txt").is_file() {
        return Some(d);
    }
    if std::env::var("CI").is_ok_and(|v| v == "true") {
        panic!("../shared is missing but CI=true: the real-source test must run in CI");
    }
    eprintln!("skipping: ../shared not found (set AFTVO_SHARED to run the real-source test)");
    None
}

#[test]
fn the_aft_learns_which_of_two_equally_confident_sources_to_trust() {
    let Some(d) = shared_trajectories() else {
        return;
    };
    let times = d.join("KITTI_00_gt_times.txt");
    let gt = read_trajectory(
        &d.join("KITTI_00_gt.txt"),
        Some(Format::Kitti),
        Some(&times),
    )
    .unwrap();
    let vo = read_trajectory(
        &d.join("KITTI_00_ORB.txt"),
        Some(Format::Kitti),
        Some(&times),
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let o = TwoSources::default();
    let built = build(&gt, &vo, &o, &data).unwrap();
    assert!(
        built.a_error.0 > 0.0 && built.a_error.0 < 0.2,
        "{:?}",
        built.a_error
    );

    // A small AFT and a short training (CI-sized).
    let mut cfg = AftConfig::small();
    cfg.model.d_model = 32;
    cfg.model.d_ff = 64;
    cfg.model.n_heads = 2;
    cfg.model.encoder_layers = 1;
    cfg.model.decoder_layers = 1;
    cfg.train.epochs = 3;
    cfg.train.windows_per_epoch = 256;
    cfg.train.batch_size = 16;
    cfg.train.seed = 1;
    let device = aftvo_nn::device::DeviceKind::Cpu.device().unwrap();
    let run = RunDir::new(dir.path().join("run"));
    aftvo_nn::train::train(&data, &cfg, &run, false, &device, &mut |_| {}).unwrap();
    let fusion = Fusion::load(&run, &device).unwrap();

    let ds = Dataset::open(&data).unwrap();
    let test = ds.load_split(Split::Test, &[]).unwrap();
    let s = &test[0];
    let ekf = EkfConfig::default();
    let methods: Vec<(&str, Estimator)> = vec![
        (o.name_a.as_str(), Estimator::Single { camera: &o.name_a }),
        (o.name_b.as_str(), Estimator::Single { camera: &o.name_b }),
        ("EKF", Estimator::Ekf(&ekf)),
        ("interpolation", Estimator::Interpolation),
        ("smoother, 1 s lag", Estimator::Smoother(&ekf, 1.0)),
        (
            "AFT",
            Estimator::Aft {
                fusion: &fusion,
                window_s: cfg.train.window_s,
                stride_s: cfg.train.window_s / 2.0,
            },
        ),
    ];
    let mut rpe = std::collections::HashMap::new();
    eprintln!("method              RPE/frame (m)  APE (m)  heading (°)  path err (%)");
    for (name, e) in &methods {
        let t = e.estimate(s).unwrap().unwrap();
        let (_, r) =
            evaluate_rpe(&s.gt, &t, &EvalOptions::default(), &RpeOptions::default()).unwrap();
        let w = whole_trajectory(&s.gt, &t).unwrap();
        eprintln!(
            "{name:<20}{:>12.4}{:>10.3}{:>12.2}{:>12.2}",
            r.stats.rmse,
            w.ape_m,
            w.heading_deg,
            100.0 * (w.path_ratio - 1.0).abs()
        );
        rpe.insert(*name, r.stats.rmse);
    }
    let (a, b, aft) = (rpe[o.name_a.as_str()], rpe[o.name_b.as_str()], rpe["AFT"]);
    assert!(b > a, "B is the worse source: {b} vs {a}");
    assert!(
        aft < a,
        "the AFT ({aft}) must beat the better source alone ({a})"
    );
    // The reported sigmas are equal: the EKF weighs B like A, so it does not get below A here.
    assert!(rpe["EKF"] > aft, "EKF {} vs AFT {aft}", rpe["EKF"]);
}
