//! When each camera fires: nominal rate and phase, rate changes, jitter, dropped frames, bursts
//! of drops and outages.

use crate::rig::CameraConfig;
use crate::rng::Rng;

/// Frame times (µs) of one camera over `[t0, t0 + seconds]`.
pub fn frame_times(cam: &CameraConfig, t0_us: i64, seconds: f64, rng: &mut Rng) -> Vec<i64> {
    let mut out = Vec::new();
    let mut t = cam.phase_ms / 1e3;
    let mut last_us = i64::MIN;
    let mut burst_left = 0usize;
    while t <= seconds {
        let rate = cam
            .rate_changes
            .iter()
            .rfind(|c| c.at_s <= t)
            .map_or(cam.rate_hz, |c| c.rate_hz);
        let jitter = cam.jitter_ms / 1e3 * rng.normal();
        let mut dropped = rng.chance(cam.drop_probability);
        // The burst draw is skipped when bursts are off, so that rigs without them keep their
        // frame times for a seed.
        if cam.burst_probability > 0.0 && burst_left == 0 && rng.chance(cam.burst_probability) {
            burst_left = cam.burst_frames;
        }
        if burst_left > 0 {
            burst_left -= 1;
            dropped = true;
        }
        let out_at = cam
            .outages
            .iter()
            .any(|o| t >= o.at_s && t < o.at_s + o.seconds);
        let stamp = t0_us + ((t + jitter).max(0.0) * 1e6).round() as i64;
        if !dropped && !out_at && stamp > last_us {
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

    #[test]
    fn the_irregular_rig_has_its_rates_bursts_a_rate_change_and_an_outage() {
        let rig = Rig::nuscenes_irregular();
        rig.validate().unwrap();
        let times =
            |i: usize, seed: u64| frame_times(&rig.cameras[i], 0, 30.0, &mut Rng::new(seed));
        // Rates 12, 10, 7.5 Hz (minus about 6 % of drops in bursts and singles).
        for (i, rate) in [(0, 12.0), (1, 10.0), (2, 7.5)] {
            let n = times(i, 3).len() as f64;
            assert!(
                n < 30.0 * rate && n > 0.85 * 30.0 * rate,
                "camera {i}: {n} frames"
            );
        }
        // CAM_BACK halves its rate at 15 s.
        let back = times(3, 4);
        let before = back.iter().filter(|&&t| t < 15_000_000).count() as f64;
        let after = back.iter().filter(|&&t| t >= 15_000_000).count() as f64;
        assert!((after / before - 0.5).abs() < 0.1, "{before} then {after}");
        // CAM_FRONT_LEFT sends nothing from 8 to 12 s (jitter aside), and then again.
        let left = times(5, 5);
        assert!(!left.iter().any(|&t| (8_020_000..11_980_000).contains(&t)));
        assert!(left.iter().any(|&t| t > 12_000_000));
        // Bursts: over many seeds some gap spans 6 periods or more (a lone drop spans 2).
        let period = 1e6 / 12.0;
        let long_gaps: usize = (0..20)
            .map(|s| {
                times(0, 100 + s)
                    .windows(2)
                    .filter(|w| (w[1] - w[0]) as f64 > 6.5 * period)
                    .count()
            })
            .sum();
        assert!(long_gaps >= 10, "{long_gaps}");
        // Without bursts nothing like it.
        let mut plain = rig.cameras[0].clone();
        plain.burst_probability = 0.0;
        let plain_gaps: usize = (0..20)
            .map(|s| {
                frame_times(&plain, 0, 30.0, &mut Rng::new(100 + s))
                    .windows(2)
                    .filter(|w| (w[1] - w[0]) as f64 > 6.5 * period)
                    .count()
            })
            .sum();
        assert_eq!(plain_gaps, 0);
    }
}
