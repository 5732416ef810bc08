//! Throughput of the baselines on a simulated six-camera nuScenes-preset sequence:
//! `cargo bench -p aftvo-filter --bench filter`. Prints measurements per second for the EKF in
//! stamp order, the EKF with every block of 7 arrivals reversed (replays), and interpolation
//! fusion, best of five, side by side.

use aftvo_core::Trajectory;
use aftvo_core::measurement::Measurement;
use aftvo_core::rng::Rng;
use aftvo_filter::ekf::{EkfConfig, run_ekf};
use aftvo_filter::interp::interpolation_fusion;
use aftvo_sim::model::{Condition, MeasurementConfig};
use aftvo_sim::rig::Rig;
use aftvo_sim::sequence::simulate;
use aftvo_sim::world::{DrivingConfig, procedural};
use std::time::Instant;

fn best_of(n: usize, mut f: impl FnMut() -> Trajectory) -> f64 {
    (0..n)
        .map(|_| {
            let t = Instant::now();
            std::hint::black_box(f());
            t.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min)
}

fn main() {
    let seconds = 300.0;
    let mut rng = Rng::new(1);
    let truth = procedural(&DrivingConfig::default(), seconds, 1_000_000_000, &mut rng);
    let rig = Rig::nuscenes();
    let s = simulate(
        truth,
        &rig,
        &MeasurementConfig::default(),
        Condition::Rain,
        &mut rng,
    );
    let ex = rig
        .cameras
        .iter()
        .map(|c| (c.name.clone(), c.t_body_cam()))
        .collect();
    let t0 = s.truth.stamps_s.as_ref().unwrap()[0];
    let queries: Vec<i64> = (0..(seconds * 10.0) as i64)
        .map(|k| (t0 * 1e6) as i64 + k * 100_000)
        .collect();
    let mut shuffled: Vec<Measurement> = s.measurements.clone();
    for b in shuffled.chunks_mut(7) {
        b.reverse();
    }
    let cfg = EkfConfig::default();
    let n = s.measurements.len() as f64;
    let sorted = best_of(5, || {
        run_ekf(&s.measurements, &ex, &queries, &cfg).unwrap().0
    });
    let late = best_of(5, || run_ekf(&shuffled, &ex, &queries, &cfg).unwrap().0);
    let interp = best_of(5, || {
        interpolation_fusion(&s.measurements, &ex, &queries).unwrap()
    });
    println!(
        "{} measurements ({seconds} s, 6 cameras), {} queries; best of 5",
        s.measurements.len(),
        queries.len()
    );
    for (name, t) in [
        ("EKF, stamp order", sorted),
        ("EKF, blocks of 7 reversed", late),
        ("interpolation fusion", interp),
    ] {
        println!(
            "{name:<28} {:>8.1} ms  {:>10.0} measurements/s  ({:.2}× the sorted EKF's time)",
            t * 1e3,
            n / t,
            t / sorted
        );
    }
}
