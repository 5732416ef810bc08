//! The EKF on simulated sequences: consistency on the `ideal` preset (NEES near the state
//! dimension), independence from arrival order, exactness without noise; interpolation fusion and
//! the single-camera baseline.

use aftvo_core::measurement::Measurement;
use aftvo_core::rng::Rng;
use aftvo_core::{Pose, Trajectory};
use aftvo_filter::ekf::{AsyncEkf, EkfConfig, Stamp, run_ekf, twist_observation};
use aftvo_filter::interp::interpolation_fusion;
use aftvo_filter::single::single_camera;
use aftvo_filter::tune::{Grid, TuneSequence, grid_search, rpe_sse};
use aftvo_sim::model::{Condition, MeasurementConfig};
use aftvo_sim::rig::Rig;
use aftvo_sim::sequence::simulate;
use aftvo_sim::world::{DrivingConfig, procedural};
use nalgebra::{Matrix6, Vector6};

struct Sim {
    truth: Trajectory,
    seq: TuneSequence,
}

fn sim(seed: u64, seconds: f64, model: &MeasurementConfig) -> Sim {
    let mut rng = Rng::new(seed);
    let truth = procedural(&DrivingConfig::default(), seconds, 1_000_000_000, &mut rng);
    let rig = Rig::nuscenes();
    let s = simulate(truth, &rig, model, Condition::Daylight, &mut rng);
    let extrinsics = rig
        .cameras
        .iter()
        .map(|c| (c.name.clone(), c.t_body_cam()))
        .collect();
    let t0 = s.truth.stamps_s.as_ref().unwrap()[0];
    let stamps: Vec<f64> = (0..(seconds * 10.0) as usize)
        .map(|k| t0 + 0.1 * k as f64)
        .collect();
    let poses = stamps
        .iter()
        .map(|&t| s.truth.pose_at(t).unwrap())
        .collect();
    Sim {
        truth: s.truth,
        seq: TuneSequence {
            measurements: s.measurements,
            extrinsics,
            gt: Trajectory::from_stamped("gt", stamps, poses),
        },
    }
}

fn quadratic(e: &Vector6<f64>, p: Matrix6<f64>) -> f64 {
    (e.transpose() * p.try_inverse().unwrap() * e)[(0, 0)]
}

/// Mean NEES of the twist (6), of the pose (6) and of both (12) at every update after the first
/// second, against the true twist (central difference of the dense truth) and the true motion
/// since the filter's first stamp.
fn nees(sims: &[Sim], cfg: &EkfConfig) -> (f64, f64, f64) {
    let (mut twist, mut pose, mut joint, mut n) = (0.0, 0.0, 0.0, 0usize);
    for s in sims {
        let mut f = AsyncEkf::new(*cfg, s.seq.extrinsics.clone()).unwrap();
        for m in &s.seq.measurements {
            f.push(m).unwrap();
        }
        let ups: Vec<_> = f.updates().map(|(_, st, _)| st.clone()).collect();
        let p0 = s.truth.pose_at(ups[0].t_us as f64 / 1e6).unwrap();
        for st in ups.iter().filter(|st| st.t_us > ups[0].t_us + 1_000_000) {
            let t = st.t_us as f64 / 1e6;
            let h = 0.005;
            let (Some(a), Some(b), Some(c)) = (
                s.truth.pose_at(t - h),
                s.truth.pose_at(t + h),
                s.truth.pose_at(t),
            ) else {
                continue;
            };
            let e_twist = a.inverse().compose(&b).to_vec6() / (2.0 * h) - st.twist;
            let e_pose = st
                .pose
                .inverse()
                .compose(&p0.inverse().compose(&c))
                .to_vec6();
            let e = nalgebra::SVector::<f64, 12>::from_iterator(
                e_pose.iter().chain(e_twist.iter()).copied(),
            );
            twist += quadratic(&e_twist, st.cov.fixed_view::<6, 6>(6, 6).into());
            pose += quadratic(&e_pose, st.cov.fixed_view::<6, 6>(0, 0).into());
            joint += (e.transpose() * st.cov.try_inverse().unwrap() * e)[(0, 0)];
            n += 1;
        }
    }
    let n = n as f64;
    (twist / n, pose / n, joint / n)
}

#[test]
fn tuned_ekf_on_the_ideal_preset_is_consistent() {
    let model = MeasurementConfig::ideal();
    let train: Vec<Sim> = (0..3).map(|k| sim(100 + k, 30.0, &model)).collect();
    let test: Vec<Sim> = (0..3).map(|k| sim(200 + k, 30.0, &model)).collect();
    let tune: Vec<TuneSequence> = train.iter().map(|s| s.seq.clone()).collect();
    let grid = Grid {
        gate: vec![0.0],
        ..Grid::default()
    };
    let best = grid_search(&tune, &grid, &EkfConfig::default(), &|| {}).unwrap()[0];
    let (twist, pose, joint) = nees(&test, &best.config);
    eprintln!(
        "tuned {:?}: train RPE {:.4} m; test NEES twist {twist:.2} pose {pose:.2} joint {joint:.2}",
        best.config, best.rmse
    );
    // χ² means: 6, 6 and 12 for a consistent filter. The motion is not a random walk and the
    // measurement an average over its interval, so allow a factor of two either way.
    assert!((3.0..12.0).contains(&twist), "twist NEES {twist}");
    assert!((3.0..12.0).contains(&pose), "pose NEES {pose}");
    assert!((6.0..24.0).contains(&joint), "joint NEES {joint}");
    // A filter that trusts its motion model 10⁴× too much is over-confident, and the check sees it.
    let stiff = EkfConfig {
        q_linear: best.config.q_linear * 1e-4,
        q_angular: best.config.q_angular * 1e-4,
        ..best.config
    };
    let (_, _, joint_stiff) = nees(&test, &stiff);
    eprintln!("over-confident filter: joint NEES {joint_stiff:.1}");
    assert!(joint_stiff > 24.0, "joint NEES {joint_stiff}");
}

#[test]
fn arrival_order_does_not_change_the_result() {
    let s = sim(7, 20.0, &MeasurementConfig::default());
    let queries = s.seq.gt.stamps_us().unwrap();
    let cfg = EkfConfig::default();
    let (sorted, stats) = run_ekf(&s.seq.measurements, &s.seq.extrinsics, &queries, &cfg).unwrap();
    // Mid-interval stamps already arrive out of stamp order: the replay handles it.
    assert!(stats.late > 0 && stats.replayed > 0, "{stats:?}");
    // CAM_BACK's measurements arrive 0.5 s late, and every block of 7 arrivals is reversed.
    let mut arrivals: Vec<(i64, &Measurement)> = s
        .seq
        .measurements
        .iter()
        .map(|m| (m.t + if m.camera == "CAM_BACK" { 500_000 } else { 0 }, m))
        .collect();
    arrivals.sort_by_key(|a| a.0);
    let mut shuffled: Vec<Measurement> = arrivals.iter().map(|a| a.1.clone()).collect();
    for block in shuffled.chunks_mut(7) {
        block.reverse();
    }
    assert_ne!(shuffled, s.seq.measurements);
    let (late, late_stats) = run_ekf(&shuffled, &s.seq.extrinsics, &queries, &cfg).unwrap();
    assert!(late_stats.late > stats.late);
    assert_eq!(late.len(), sorted.len());
    for (a, b) in late.poses.iter().zip(&sorted.poses) {
        assert!((a.matrix() - b.matrix()).abs().max() < 1e-9);
    }
    // …whereas applying the same measurements in arrival order (what a filter without replay
    // does) gives a different trajectory.
    let mut f = AsyncEkf::new(cfg, s.seq.extrinsics.clone()).unwrap();
    let mut naive = Vec::new();
    let mut prev: Option<aftvo_filter::ekf::State> = None;
    for m in &shuffled {
        let obs = twist_observation(m, &s.seq.extrinsics[&m.camera], cfg.stamp);
        let st = match &prev {
            None => aftvo_filter::ekf::State::start(&obs, &cfg),
            Some(p) => aftvo_filter::ekf::update(p, &obs, &cfg).0,
        };
        naive.push(st.clone());
        prev = Some(st);
        f.push(m).unwrap();
    }
    let last = f.state_at(naive.last().unwrap().t_us).unwrap();
    assert!(
        (last.pose.matrix() - naive.last().unwrap().pose.matrix())
            .abs()
            .max()
            > 1e-6
    );
}

#[test]
fn without_noise_every_method_follows_the_truth() {
    let model = MeasurementConfig {
        noise: false,
        ..MeasurementConfig::default()
    };
    let s = sim(3, 20.0, &model);
    let queries = s.seq.gt.stamps_us().unwrap();
    // The EKF's constant-velocity prediction between updates is the only error left. Bounds:
    // 1.5× what the code achieves (measured 5.3e-4 m at mid-interval stamps, 6.6e-3 m at the
    // end, where the stamp lags the motion by half a frame; interpolation 6.9e-4 m, CAM_FRONT
    // alone 1.3e-3 m).
    for (stamp, bound) in [(Stamp::Mid, 8e-4), (Stamp::End, 1e-2)] {
        let cfg = EkfConfig {
            q_linear: 1e3,
            q_angular: 10.0,
            stamp,
            ..EkfConfig::default()
        };
        let (est, stats) = run_ekf(&s.seq.measurements, &s.seq.extrinsics, &queries, &cfg).unwrap();
        let (sse, n) = rpe_sse(&s.seq.gt, &est).unwrap();
        let rmse = (sse / n as f64).sqrt();
        eprintln!(
            "noise-free EKF ({}): RPE {rmse:.2e} m, {stats:?}",
            stamp.name()
        );
        assert!(
            rmse < bound,
            "{} stamps: {rmse} (bound {bound})",
            stamp.name()
        );
    }
    // Interpolating a camera between its frames is the other methods' only error.
    let interp = interpolation_fusion(&s.seq.measurements, &s.seq.extrinsics, &queries).unwrap();
    let (sse, n) = rpe_sse(&s.seq.gt, &interp).unwrap();
    let rmse = (sse / n as f64).sqrt();
    eprintln!("noise-free interpolation: RPE {rmse:.2e} m");
    assert!(rmse < 1e-3, "{rmse}");
    let front = single_camera(
        &s.seq.measurements,
        "CAM_FRONT",
        &s.seq.extrinsics["CAM_FRONT"],
        &queries,
    )
    .unwrap();
    let (sse, n) = rpe_sse(&s.seq.gt, &front).unwrap();
    let rmse = (sse / n as f64).sqrt();
    eprintln!("noise-free CAM_FRONT: RPE {rmse:.2e} m");
    assert!(rmse < 2e-3, "{rmse}");
}

#[test]
fn fusion_beats_one_camera_on_the_ideal_preset() {
    let model = MeasurementConfig::ideal();
    let seqs: Vec<Sim> = (0..3).map(|k| sim(300 + k, 30.0, &model)).collect();
    let pooled = |f: &dyn Fn(&Sim) -> Trajectory| {
        let (mut sse, mut n) = (0.0, 0);
        for s in &seqs {
            let (e, k) = rpe_sse(&s.seq.gt, &f(s)).unwrap();
            sse += e;
            n += k;
        }
        (sse / n as f64).sqrt()
    };
    let q = |s: &Sim| s.seq.gt.stamps_us().unwrap();
    let cfg = EkfConfig {
        q_linear: 0.1,
        q_angular: 0.1,
        ..EkfConfig::default()
    };
    let ekf = pooled(&|s| {
        run_ekf(&s.seq.measurements, &s.seq.extrinsics, &q(s), &cfg)
            .unwrap()
            .0
    });
    let interp =
        pooled(&|s| interpolation_fusion(&s.seq.measurements, &s.seq.extrinsics, &q(s)).unwrap());
    let single = pooled(&|s| {
        single_camera(
            &s.seq.measurements,
            "CAM_FRONT",
            &s.seq.extrinsics["CAM_FRONT"],
            &q(s),
        )
        .unwrap()
    });
    eprintln!("ideal preset RPE: EKF {ekf:.4}, interpolation {interp:.4}, CAM_FRONT {single:.4}");
    // Six cameras with independent errors: fusing them should cut the error by well over √2.
    assert!(ekf < single / 1.5, "EKF {ekf} vs single {single}");
    assert!(interp < single / 1.5, "interp {interp} vs single {single}");
}

#[test]
fn unknown_cameras_and_bad_configs_are_reported() {
    let s = sim(1, 5.0, &MeasurementConfig::default());
    let mut f = AsyncEkf::new(EkfConfig::default(), Default::default()).unwrap();
    let e = f.push(&s.seq.measurements[0]).unwrap_err().to_string();
    assert!(e.contains("CAM_"), "{e}");
    assert!(
        AsyncEkf::new(
            EkfConfig {
                q_linear: -1.0,
                ..EkfConfig::default()
            },
            Default::default()
        )
        .is_err()
    );
    let c = EkfConfig::from_toml("q_linear = 2.5\nstamp = \"end\"\n").unwrap();
    assert_eq!(c.q_linear, 2.5);
    assert_eq!(c.stamp, Stamp::End);
    assert_eq!(EkfConfig::from_toml(&c.to_toml()).unwrap(), c);
    assert!(EkfConfig::from_toml("q_lin = 1").is_err());
    let _ = Pose::identity();
}

#[test]
fn a_gate_that_keeps_rejecting_does_not_lock_the_filter_out() {
    // One camera at night: failure bursts with small reported sigmas. A gate without patience
    // rejects everything once the motion has changed during a burst, and the filter coasts.
    let model = MeasurementConfig {
        failures_per_minute: [6.0; 3],
        ..MeasurementConfig::default()
    };
    let (mut locked, mut guarded, mut single) = ((0.0, 0), (0.0, 0), (0.0, 0));
    for seed in 0..4 {
        let mut s = sim(500 + seed, 30.0, &model);
        s.seq.measurements.retain(|m| m.camera == "CAM_FRONT");
        let q = s.seq.gt.stamps_us().unwrap();
        let add = |acc: &mut (f64, usize), t: &Trajectory| {
            let (e, n) = rpe_sse(&s.seq.gt, t).unwrap();
            acc.0 += e;
            acc.1 += n;
        };
        for (patience, acc) in [(0, &mut locked), (3, &mut guarded)] {
            let cfg = EkfConfig {
                q_linear: 0.1,
                q_angular: 1.0,
                gate: 22.5,
                gate_patience: patience,
                ..EkfConfig::default()
            };
            let (t, _) = run_ekf(&s.seq.measurements, &s.seq.extrinsics, &q, &cfg).unwrap();
            add(acc, &t);
        }
        let front = single_camera(
            &s.seq.measurements,
            "CAM_FRONT",
            &s.seq.extrinsics["CAM_FRONT"],
            &q,
        )
        .unwrap();
        add(&mut single, &front);
    }
    let rmse = |a: (f64, usize)| (a.0 / a.1 as f64).sqrt();
    let (locked, guarded, single) = (rmse(locked), rmse(guarded), rmse(single));
    eprintln!(
        "one camera: gate without patience {locked:.4}, with patience 3 {guarded:.4}, dead reckoning {single:.4}"
    );
    // The gate still costs a lone camera something against plain dead reckoning (the grid search
    // turns it off there), but it no longer ends the filter.
    assert!(guarded < locked / 2.0, "{guarded} vs {locked}");
    assert!(guarded < 1.5 * single, "{guarded} vs {single}");
}
