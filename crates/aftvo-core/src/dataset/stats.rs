//! Timing statistics of a measurement stream (`aftvo dataset info`).

use crate::measurement::Measurement;
use serde::Serialize;

/// Timing statistics of one camera's measurements in a sequence (`aftvo dataset info`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CameraStats {
    /// Camera name.
    pub camera: String,
    /// Frames (distinct frame times).
    pub frames: usize,
    /// Measurements.
    pub measurements: usize,
    /// Frames per second over the camera's time span.
    pub mean_rate_hz: f64,
    /// Circular mean of the frame times modulo the camera's fitted frame period, relative to the
    /// sequence's earliest frame, ms: the camera's phase (in [−5 %, 95 %) of the period).
    pub offset_ms: f64,
    /// Intervals longer than 1.5 median intervals (dropped frames).
    pub gaps: usize,
    /// Longest interval, ms.
    pub max_gap_ms: f64,
    /// First frame time, µs.
    pub first_t_us: i64,
    /// Last frame time, µs.
    pub last_t_us: i64,
    /// Key frames (frame indexes that mark them, e.g. nuScenes' samples).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub key_frames: Option<usize>,
}

/// The statistics as a table (`aftvo dataset info`): one line per camera, indented.
pub fn stats_table(stats: &[CameraStats]) -> String {
    let keys = stats.iter().any(|s| s.key_frames.is_some());
    let mut out = format!(
        "  {:<18} {:>7} {:>9} {:>10} {:>5} {:>11}{}\n",
        "camera",
        "frames",
        "rate Hz",
        "offset ms",
        "gaps",
        "max gap ms",
        if keys { "  key frames" } else { "" }
    );
    for s in stats {
        let key = match (keys, s.key_frames) {
            (true, Some(k)) => format!(" {k:>12}"),
            (true, None) => format!(" {:>12}", "-"),
            _ => String::new(),
        };
        out += &format!(
            "  {:<18} {:>7} {:>9.2} {:>10.1} {:>5} {:>11.1}{key}\n",
            s.camera, s.frames, s.mean_rate_hz, s.offset_ms, s.gaps, s.max_gap_ms
        );
    }
    out
}

/// Per-camera timing statistics of a measurement stream, in order of first appearance.
pub fn camera_stats(measurements: &[Measurement]) -> Vec<CameraStats> {
    let t_first = measurements.iter().map(|m| m.t_prev).min().unwrap_or(0);
    let mut names: Vec<&str> = Vec::new();
    for m in measurements {
        if !names.contains(&m.camera.as_str()) {
            names.push(&m.camera);
        }
    }
    names
        .into_iter()
        .map(|name| {
            let ms: Vec<&Measurement> = measurements.iter().filter(|m| m.camera == name).collect();
            let mut frames: Vec<i64> = ms.iter().flat_map(|m| [m.t_prev, m.t]).collect();
            frames.sort_unstable();
            frames.dedup();
            CameraStats {
                measurements: ms.len(),
                ..frame_stats(name, &frames, t_first)
            }
        })
        .collect()
}

/// Timing statistics of one sensor's frame times (sorted, distinct, not empty), the phase
/// measured from `t_first` (the sequence's earliest frame), µs. `measurements` is 0 and
/// `key_frames` `None`: the caller fills them in.
pub fn frame_stats(name: &str, frames: &[i64], t_first: i64) -> CameraStats {
    let intervals: Vec<i64> = frames.windows(2).map(|w| w[1] - w[0]).collect();
    let mut sorted = intervals.clone();
    sorted.sort_unstable();
    let median = sorted.get(sorted.len() / 2).copied().unwrap_or(0).max(1) as f64;
    let (first, last) = (frames[0], frames[frames.len() - 1]);
    let span_s = (last - first) as f64 / 1e6;
    // The period: least-squares slope of frame time over frame number, numbering frames by the
    // median interval so that dropped frames keep their slots.
    let k: Vec<f64> = frames
        .iter()
        .map(|&t| ((t - first) as f64 / median).round())
        .collect();
    let t_rel: Vec<f64> = frames.iter().map(|&t| (t - first) as f64).collect();
    let n = k.len() as f64;
    let (mk, mt) = (k.iter().sum::<f64>() / n, t_rel.iter().sum::<f64>() / n);
    let skk: f64 = k.iter().map(|x| (x - mk).powi(2)).sum();
    let skt: f64 = k.iter().zip(&t_rel).map(|(x, y)| (x - mk) * (y - mt)).sum();
    let period = if skk > 0.0 { skt / skk } else { median };
    let (mut s, mut c) = (0.0, 0.0);
    for &t in frames {
        let phase = ((t - t_first) as f64 / period).fract() * std::f64::consts::TAU;
        s += phase.sin();
        c += phase.cos();
    }
    let mut offset =
        (s.atan2(c).rem_euclid(std::f64::consts::TAU)) / std::f64::consts::TAU * period / 1e3;
    // A phase just before the reference (jitter around 0) reads as slightly negative.
    if offset > 0.95 * period / 1e3 {
        offset -= period / 1e3;
    }
    CameraStats {
        camera: name.to_string(),
        frames: frames.len(),
        measurements: 0,
        mean_rate_hz: if span_s > 0.0 {
            (frames.len() - 1) as f64 / span_s
        } else {
            0.0
        },
        offset_ms: offset,
        gaps: intervals
            .iter()
            .filter(|&&d| d as f64 > 1.5 * median)
            .count(),
        max_gap_ms: intervals.iter().copied().max().unwrap_or(0) as f64 / 1e3,
        first_t_us: first,
        last_t_us: last,
        key_frames: None,
    }
}

#[cfg(test)]
mod stats_tests {
    use super::*;
    use crate::dataset::{CameraMeta, Condition, Dataset, SequenceEntry, Split, assemble_sequence};
    use crate::measurement::Component;
    use crate::{Error, Pose, Trajectory};

    fn m(cam: &str, a: i64, b: i64) -> Measurement {
        Measurement {
            camera: cam.into(),
            t_prev: a,
            t: b,
            mixture: vec![Component {
                w: 1.0,
                mu: [0.0; 6],
                sigma: [1.0; 6],
            }],
            truth: None,
        }
    }

    #[test]
    fn rates_offsets_and_gaps() {
        let mut ms = Vec::new();
        for k in 0..99 {
            let p = 100_000;
            // Camera A drops the frame at 5.1 s: one measurement spans two intervals.
            match k {
                50 => ms.push(m("A", k * p, (k + 2) * p)),
                51 => {}
                _ => ms.push(m("A", k * p, (k + 1) * p)),
            }
            ms.push(m("B", 30_000 + k * p, 30_000 + (k + 1) * p));
        }
        let s = camera_stats(&ms);
        assert_eq!(s[0].camera, "A");
        assert_eq!(s[0].gaps, 1);
        assert!((s[0].max_gap_ms - 200.0).abs() < 1e-9);
        assert!((s[1].mean_rate_hz - 10.0).abs() < 1e-9);
        assert!(s[0].offset_ms.abs() < 1e-6 || (s[0].offset_ms - 100.0).abs() < 1e-6);
        assert!((s[1].offset_ms - 30.0).abs() < 1e-6, "{}", s[1].offset_ms);
    }

    #[test]
    fn assemble_creates_and_updates_an_index() {
        let dir = tempfile::tempdir().unwrap();
        let gt = Trajectory::from_stamped("gt", vec![0.0, 0.2], vec![Pose::identity(); 2]);
        let cams = vec![CameraMeta::new("A", 0, &Pose::identity(), 10.0)];
        let entry = |n: &str| SequenceEntry {
            name: n.into(),
            split: Split::Test,
            condition: Condition::Night,
        };
        assemble_sequence(
            dir.path(),
            entry("s1"),
            cams.clone(),
            &gt,
            vec![m("A", 0, 100_000)],
        )
        .unwrap();
        assemble_sequence(
            dir.path(),
            entry("s2"),
            cams.clone(),
            &gt,
            vec![m("A", 0, 100_000)],
        )
        .unwrap();
        assemble_sequence(
            dir.path(),
            entry("s1"),
            cams.clone(),
            &gt,
            vec![m("A", 0, 100_000)],
        )
        .unwrap();
        let ds = Dataset::open(dir.path()).unwrap();
        assert_eq!(ds.index.sequences.len(), 2);
        let s = ds.load(&ds.index.sequences[0]).unwrap();
        assert_eq!(s.measurements.len(), 1);
        let e = assemble_sequence(dir.path(), entry("s3"), cams, &gt, vec![m("Z", 0, 1)]);
        assert!(matches!(e, Err(Error::UnknownCamera { ref camera, .. }) if camera == "Z"));
        // The dataset's operations: splits (the empty one named), cameras, estimates.
        let test = ds.load_split(Split::Test, &[]).unwrap();
        assert_eq!(test.len(), 2);
        assert_eq!(test[0].queries_us(), vec![0, 200_000]);
        let e = ds.load_split(Split::Train, &[]).unwrap_err();
        assert!(
            matches!(
                e,
                Error::EmptySplit {
                    split: Split::Train,
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().ends_with("no train sequence"), "{e}");
        let e = ds.load_split(Split::Test, &["B".into()]).unwrap_err();
        assert_eq!(e.to_string(), "s2: no camera \"B\" (it has A)");
        assert_eq!(ds.cameras(&[]).unwrap().len(), 1);
        assert!(ds.cameras(&["B".into()]).is_err());
        assert!(test[0].meta.extrinsics().contains_key("A"));
        let path = test[0].write_estimate(dir.path(), &gt).unwrap();
        assert!(path.ends_with("s2.tum") && path.exists());
        assert!(matches!(
            "dusk".parse::<Condition>(),
            Err(Error::UnknownName {
                what: "condition",
                ..
            })
        ));
    }
}
