//! When each camera fires: nominal rate and phase, rate changes, jitter and dropped frames.

use crate::rig::CameraConfig;
use crate::rng::Rng;

/// Frame times (µs) of one camera over `[t0, t0 + seconds]`.
pub fn frame_times(cam: &CameraConfig, t0_us: i64, seconds: f64, rng: &mut Rng) -> Vec<i64> {
    let mut out = Vec::new();
    let mut t = cam.phase_ms / 1e3;
    let mut last_us = i64::MIN;
    while t <= seconds {
        let rate = cam
            .rate_changes
            .iter()
            .rfind(|c| c.at_s <= t)
            .map_or(cam.rate_hz, |c| c.rate_hz);
        let jitter = cam.jitter_ms / 1e3 * rng.normal();
        let dropped = rng.chance(cam.drop_probability);
        let stamp = t0_us + ((t + jitter).max(0.0) * 1e6).round() as i64;
        if !dropped && stamp > last_us {
            out.push(stamp);
            last_us = stamp;
        }
        t += 1.0 / rate;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::{RateChange, Rig};

    #[test]
    fn rate_phase_drops_and_rate_changes() {
        let mut cam = Rig::nuscenes().cameras[2].clone();
        cam.drop_probability = 0.1;
        cam.rate_changes = vec![RateChange {
            at_s: 50.0,
            rate_hz: 6.0,
        }];
        let times = frame_times(&cam, 0, 100.0, &mut Rng::new(1));
        let first: Vec<i64> = times.iter().copied().filter(|&t| t < 50_000_000).collect();
        let second: Vec<i64> = times.iter().copied().filter(|&t| t >= 50_000_000).collect();
        // 600 nominal frames before the change, 300 after, minus 10 % drops.
        assert!((first.len() as f64 - 540.0).abs() < 30.0, "{}", first.len());
        assert!(
            (second.len() as f64 - 270.0).abs() < 25.0,
            "{}",
            second.len()
        );
        // Phase: the first frame lies near the configured offset (unless dropped).
        assert!(times[0] < 100_000 + 20_000);
        // Offsets modulo the period stay near the phase (jitter 1 ms).
        let period = 1e6 / 12.0;
        let phase_us = cam.phase_ms * 1e3;
        let mean_off: f64 = first
            .iter()
            .map(|&t| {
                let d = (t as f64 - phase_us).rem_euclid(period);
                if d > period / 2.0 { d - period } else { d }
            })
            .sum::<f64>()
            / first.len() as f64;
        assert!(mean_off.abs() < 200.0, "{mean_off}");
        assert!(times.windows(2).all(|w| w[1] > w[0]));
    }
}
