//! The experiment pipeline called as a library on a tiny generated dataset (no binary spawned):
//! the methods, Table III with its plots and the camera-loss study, the files a report writes,
//! rows that agree with the metric on the written trajectories, and a rerun that trains nothing.

use aftvo_core::dataset::{Dataset, Split};
use aftvo_core::eval::{EvalOptions, evaluate_rpe};
use aftvo_core::formats::{Format, read_trajectory};
use aftvo_core::metrics::RpeOptions;
use aftvo_experiment::methods::{Estimator, Method, default_single_camera, tune_ekf};
use aftvo_experiment::paper::{self, Parts, Plan};
use aftvo_experiment::results::{RpeErrors, Table};
use aftvo_experiment::{ExperimentError, tables};
use aftvo_filter::tune::Grid;
use aftvo_sim::synth::Preset;
use std::path::Path;

const TINY: &str = "[model]\nd_model = 16\nd_ff = 32\nn_heads = 2\nencoder_layers = 1\ndecoder_layers = 1\n[train]\nepochs = 1\nwindows_per_epoch = 16\nbatch_size = 8\n";

fn dataset(dir: &Path) -> std::path::PathBuf {
    let data = dir.join("data");
    paper::synthesise(Preset::Nuscenes, 10, 6.0, 5, &data).unwrap();
    data
}

/// The tiny dataset, its report folder and a plan of Table III alone with the tiny AFT.
fn table3_plan(dir: &Path) -> (std::path::PathBuf, std::path::PathBuf, Plan) {
    let data = dataset(dir);
    let cfg = dir.join("tiny.toml");
    std::fs::write(&cfg, TINY).unwrap();
    let out = dir.join("report");
    let mut plan = Plan::new(&data, &out, cfg.to_str().unwrap()).unwrap();
    plan.parts = Parts::tables(&[3], false, false).unwrap();
    (data, out, plan)
}

#[test]
fn the_fusion_baselines_beat_one_camera_and_the_ekf_tunes() {
    let dir = tempfile::tempdir().unwrap();
    let ds = Dataset::open(&dataset(dir.path())).unwrap();
    let train = ds.load_split(Split::Train, &[]).unwrap();
    let test = ds.load_split(Split::Test, &[]).unwrap();
    let (cfg, points) = tune_ekf(&train, &Grid::default(), &dir.path().join("ekf")).unwrap();
    assert_eq!(points.len(), 98);
    assert!(
        points.windows(2).all(|w| w[0].rmse <= w[1].rmse),
        "best first"
    );
    assert!(dir.path().join("ekf/ekf.toml").exists());
    let camera = default_single_camera(&test[0].meta.camera_names());
    assert_eq!(camera, "CAM_FRONT");
    let rmse = |e: Estimator<'_>| {
        let t = e.run_all(&test, None, "test").unwrap();
        RpeErrors::of(&test, &t).unwrap().rmse(None)
    };
    let single = rmse(Estimator::Single { camera: &camera });
    let ekf = rmse(Estimator::Ekf(&cfg));
    let interp = rmse(Estimator::Interpolation);
    eprintln!("test RPE: single {single:.4}, EKF {ekf:.4}, interpolation {interp:.4}");
    assert!(ekf < single && interp < single, "{ekf} {interp} {single}");
    // A camera the rig does not have is named, with the ones it has.
    let e = Estimator::Single { camera: "CAM_NOPE" }
        .estimate(&test[0])
        .unwrap_err()
        .to_string();
    assert!(e.contains("CAM_NOPE") && e.contains("CAM_BACK_LEFT"), "{e}");
}

#[test]
fn a_report_writes_its_rows_and_a_rerun_trains_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let (data, out, mut plan) = table3_plan(dir.path());
    plan.parts = Parts::tables(&[3], true, false).unwrap();
    let o = paper::run(&plan).unwrap();
    // Table III: 9 methods × (conditions + all); degradation: AFT and EKF per camera count.
    let t3: Vec<_> = o.rows.iter().filter(|r| r.table == Table::III).collect();
    let ds = Dataset::open(&data).unwrap();
    let test = ds.load_split(Split::Test, &[]).unwrap();
    let mut conditions: Vec<_> = test.iter().map(|s| s.entry.condition).collect();
    conditions.sort();
    conditions.dedup();
    assert_eq!(t3.len(), 9 * (conditions.len() + 1));
    // Whole trajectories beside the per-step metric, and no drift: the AFT (a correction on top
    // of the smoother, here barely trained) keeps heading and path length within bounds of the
    // EKF's, and the causal AFT too.
    let all = |m: Method| {
        t3.iter()
            .find(|r| r.method == m && r.condition.is_none())
            .copied()
            .unwrap()
    };
    let ekf_row = all(Method::Ekf);
    for m in [
        Method::Aft,
        Method::AftCausal,
        Method::AftCausalSteps,
        Method::AftLag,
    ] {
        let r = all(m);
        assert!(r.ape_m.is_finite() && r.heading_deg.is_finite(), "{r:?}");
        assert!(
            r.heading_deg <= 1.5 * ekf_row.heading_deg + 0.5,
            "{m:?} heading drift {:.2}° vs the EKF's {:.2}°",
            r.heading_deg,
            ekf_row.heading_deg
        );
        assert!(
            r.path_err_pct <= ekf_row.path_err_pct + 1.0,
            "{m:?} path-length error {:.2} % vs the EKF's {:.2} %",
            r.path_err_pct,
            ekf_row.path_err_pct
        );
    }
    let deg = o
        .rows
        .iter()
        .filter(|r| r.table == Table::Degradation)
        .count();
    assert_eq!(deg, 2 * 5, "6, 5, 4, 2 and 1 cameras");
    for r in &o.rows {
        assert!(r.rmse.is_finite() && r.rmse > 0.0 && r.n > 0, "{r:?}");
    }
    // The EKF's row is the metric of the trajectories it wrote.
    let (mut sse, mut n) = (0.0, 0usize);
    for s in &test {
        let est = out.join("traj/ekf").join(format!("{}.tum", s.entry.name));
        let est = read_trajectory(&est, Some(Format::Tum), None).unwrap();
        let (_, r) =
            evaluate_rpe(&s.gt, &est, &EvalOptions::default(), &RpeOptions::default()).unwrap();
        sse += r.stats.sse;
        n += r.stats.n;
    }
    let ekf = o.rmse(Table::III, Method::Ekf);
    assert!(((sse / n as f64).sqrt() - ekf).abs() < 1e-9, "{ekf}");
    let figure = |m: Method| o.rmse(Table::III, m);
    eprintln!(
        "regression figures: EKF {:.6}, smoother {:.6}, AFT {:.6}, AFT causal {:.6}, AFT causal steps {:.6}, AFT lag {:.6}, AFT APE {:.6}",
        figure(Method::Ekf),
        figure(Method::Smoother),
        figure(Method::Aft),
        figure(Method::AftCausal),
        figure(Method::AftCausalSteps),
        figure(Method::AftLag),
        all(Method::Aft).ape_m
    );
    // Fusion-accuracy regression: this fixed data and training give these figures (measured
    // when they were set; rerun with --nocapture to see them). The filters are f64 and
    // deterministic: 1e-6. The AFT is trained on threads whose float reductions may round
    // differently: 3 %. A change to features, priors, training or fusion that moves them must
    // update them knowingly.
    for (m, expected, tol) in [
        (Method::Ekf, 0.031744, 1e-4),
        (Method::Smoother, 0.024011, 1e-4),
        (Method::Aft, 0.019822, 0.03),
        (Method::AftCausalSteps, 0.030392, 0.03),
        (Method::AftLag, 0.018915, 0.03),
    ] {
        let got = figure(m);
        assert!(
            (got / expected - 1.0).abs() <= tol,
            "{m:?}: RPE {got:.6}, expected {expected:.6} ± {:.1} %",
            tol * 100.0
        );
    }
    // The causal row reads the windows as the run chose on its validation split (here the
    // steps corrected with τ 0.25–2 s; 0.031169 when set): a discrete choice that rounding could
    // flip between close candidates, so either that figure or the steps'.
    let causal = figure(Method::AftCausal);
    assert!(
        [0.031169, 0.030392]
            .iter()
            .any(|e| (causal / e - 1.0).abs() <= 0.03),
        "AFT causal: RPE {causal:.6}"
    );
    for f in [
        "REPORT.md",
        "results.csv",
        "results.json",
        "degradation.png",
        "runs/all/best.safetensors",
    ] {
        assert!(out.join(f).exists(), "missing {f}");
    }
    let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
    assert_eq!(csv.lines().count(), o.rows.len() + 1);
    assert!(
        csv.contains(",\"AFT-VO, causal\","),
        "labels with commas are quoted"
    );
    let md = std::fs::read_to_string(&o.report).unwrap();
    assert!(md.contains("## Table III") && md.contains("cameras lost at test time"));
    assert!(!md.contains("## Table I "));
    // A rerun reuses the finished run and reproduces every number.
    let again = paper::run(&plan).unwrap();
    assert_eq!(
        std::fs::read_to_string(out.join("results.csv")).unwrap(),
        csv
    );
    assert_eq!(again.rows.len(), o.rows.len());

    // A camera set whose measurements end before the sequence does (a burst of dropped frames
    // at its end): the experiment's AFT fuses every query, as the filters do, up to one window
    // past the span, and refuses beyond.
    let dev = aftvo_nn::DeviceKind::Cpu.device().unwrap();
    let fusion =
        aftvo_nn::fuse::Fusion::load(&aftvo_nn::RunDir::new(out.join("runs/all")), &dev).unwrap();
    let aft = Estimator::Aft {
        fusion: &fusion,
        window_s: 2.0,
        stride_s: 1.0,
    };
    let mut s = test[0].clone();
    let end = *s.queries_us().last().unwrap();
    s.measurements.retain(|m| m.t <= end - 800_000);
    let t = aft.estimate(&s).unwrap().unwrap();
    assert_eq!(t.len(), s.queries_us().len());
    s.measurements.retain(|m| m.t <= end - 2_500_000);
    // (Here the last window holds no measurement: motion is not invented across a gap.)
    let e = format!("{:?}", aft.estimate(&s).unwrap_err());
    assert!(
        e.contains("Gap") || e.contains("extrapolation limit"),
        "{e}"
    );
}

#[test]
fn with_seeds_a_row_is_the_mean_of_its_seeds_with_their_spread() {
    let dir = tempfile::tempdir().unwrap();
    let (data, out, mut plan) = table3_plan(dir.path());
    plan.seeds = vec![5, 6];
    let o = paper::run(&plan).unwrap();
    let ds = Dataset::open(&data).unwrap();
    let test = ds.load_split(Split::Test, &[]).unwrap();
    // Each seed's pooled RPE, from the trajectories it wrote.
    let rmse_of = |folder: &str| {
        let (mut sse, mut n) = (0.0, 0usize);
        for s in &test {
            let est = out
                .join("traj")
                .join(folder)
                .join(format!("{}.tum", s.entry.name));
            let est = read_trajectory(&est, Some(Format::Tum), None).unwrap();
            let (_, r) =
                evaluate_rpe(&s.gt, &est, &EvalOptions::default(), &RpeOptions::default()).unwrap();
            sse += r.stats.sse;
            n += r.stats.n;
        }
        (sse / n as f64).sqrt()
    };
    let row = |m: Method| {
        o.rows
            .iter()
            .find(|r| r.table == Table::III && r.method == m && r.condition.is_none())
            .unwrap()
    };
    for (m, folder) in [
        (Method::Aft, "aft"),
        (Method::AftCausal, "aft-causal"),
        (Method::AftLag, "aft-lag"),
    ] {
        let (a, b) = (rmse_of(folder), rmse_of(&format!("{folder}-seed6")));
        assert_ne!(a, b, "{m:?}: two seeds, two models");
        let r = row(m);
        assert_eq!(r.seeds, 2);
        assert!(
            (r.rmse - (a + b) / 2.0).abs() < 1e-12,
            "{m:?} {} vs {a} {b}",
            r.rmse
        );
        // The sample std of two values is their distance over √2.
        let sd = (a - b).abs() / 2f64.sqrt();
        assert!(
            (r.spread.rmse - sd).abs() < 1e-12,
            "{m:?} {:?} vs {sd}",
            r.spread
        );
    }
    let ekf = row(Method::Ekf);
    assert_eq!((ekf.seeds, ekf.spread.rmse), (1, 0.0));
    let seed6 = std::fs::read_to_string(out.join("runs/all-seed6/config.toml")).unwrap();
    assert!(seed6.contains("seed = 6"), "{seed6}");
    let md = std::fs::read_to_string(&o.report).unwrap();
    assert!(md.contains("seeds 5, 6"), "{md}");
    assert!(md.contains("all-seed6 (seed 6): causal poses"), "{md}");
    let e = paper::training_seeds(&[1, 2, 1], 0).unwrap_err();
    assert!(e.to_string().contains("seed 1 is given twice"), "{e}");
    assert_eq!(paper::training_seeds(&[], 4).unwrap(), vec![4]);
}

#[test]
fn options_and_camera_sets_are_checked() {
    assert!(matches!(
        Parts::tables(&[1, 4], true, true),
        Err(ExperimentError::InvalidOption { name: "tables", .. })
    ));
    assert_eq!(tables::cameras_of("F+B"), vec!["CAM_FRONT", "CAM_BACK"]);
    assert!(tables::cameras_of("All").is_empty());
    assert_eq!(tables::short_of("CAM_BACK_LEFT"), "BL");
    assert_eq!(tables::short_of("CAM_X"), "CAM_X");
    let e = aftvo_experiment::runs::named_config("/no/such.toml").unwrap_err();
    assert!(e.to_string().contains("/no/such.toml"), "{e}");
}
