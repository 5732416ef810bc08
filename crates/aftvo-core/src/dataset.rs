//! The dataset directory: what the simulator writes, `aftvo dataset assemble` builds from real VO
//! outputs, and fusion trains and runs on.
//!
//! ```text
//! DIR/dataset.json                  {"preset", "seed", "sequences": [{"name", "split", "condition"}]}
//! DIR/<sequence>/meta.json          cameras (name, id, T_body_cam row-major 4×4, rate), condition, …
//! DIR/<sequence>/gt.tum             body ground truth (T_world_body) at the query rate
//! DIR/<sequence>/measurements.jsonl every camera's Measurements, sorted by t
//! ```

use crate::error::{Error, LineProblem, ParseError, Result};
use crate::formats::{Format, read_trajectory, write_atomic};
use crate::geometry::Pose;
use crate::measurement::{Measurement, read_measurements};
use crate::trajectory::Trajectory;
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::str::FromStr;

/// Lighting/weather condition of a sequence (the paper's Table III).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Condition {
    /// Good light.
    Daylight,
    /// Rain: blur, reflections, drops on the lens.
    Rain,
    /// Night: low light, glare.
    Night,
}

impl Condition {
    /// All conditions, in order of difficulty.
    pub const ALL: [Condition; 3] = [Condition::Daylight, Condition::Rain, Condition::Night];

    /// The lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Condition::Daylight => "daylight",
            Condition::Rain => "rain",
            Condition::Night => "night",
        }
    }
}

impl FromStr for Condition {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, Self::Err> {
        match s {
            "daylight" | "day" => Ok(Condition::Daylight),
            "rain" => Ok(Condition::Rain),
            "night" => Ok(Condition::Night),
            o => Err(format!(
                "unknown condition {o:?}; expected daylight, rain or night"
            )),
        }
    }
}

/// Which split a sequence belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// Training.
    Train,
    /// Validation (model selection).
    Val,
    /// Test (reported numbers).
    Test,
}

impl Split {
    /// The lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }
}

impl FromStr for Split {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, Self::Err> {
        match s {
            "train" => Ok(Split::Train),
            "val" => Ok(Split::Val),
            "test" => Ok(Split::Test),
            o => Err(format!("unknown split {o:?}; expected train, val or test")),
        }
    }
}

/// One entry of `dataset.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SequenceEntry {
    /// Folder name of the sequence.
    pub name: String,
    /// Its split.
    pub split: Split,
    /// Its condition.
    pub condition: Condition,
}

/// `dataset.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetIndex {
    /// How it was made (`nuscenes`, `kitti`, `ideal`, `assembled`, …).
    pub preset: String,
    /// Seed of the generator (0 for assembled data).
    pub seed: u64,
    /// The sequences.
    pub sequences: Vec<SequenceEntry>,
}

/// One camera in `meta.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraMeta {
    /// Name used in the measurements' `camera` field.
    pub name: String,
    /// Numeric id (index in the rig; the Source Encoding's one-hot position).
    pub id: u16,
    /// `T_body_cam` as 16 row-major numbers.
    #[serde(rename = "T_body_cam")]
    pub t_body_cam: [f64; 16],
    /// Nominal frame rate, Hz.
    pub rate_hz: f64,
}

impl CameraMeta {
    /// A camera entry from its extrinsics.
    pub fn new(name: &str, id: u16, t_body_cam: &Pose, rate_hz: f64) -> Self {
        let m = t_body_cam.matrix();
        let mut v = [0.0; 16];
        for r in 0..4 {
            for c in 0..4 {
                v[r * 4 + c] = m[(r, c)];
            }
        }
        CameraMeta {
            name: name.to_string(),
            id,
            t_body_cam: v,
            rate_hz,
        }
    }

    /// The extrinsics as a pose.
    pub fn pose(&self) -> Pose {
        let v = &self.t_body_cam;
        Pose::new(
            Matrix3::new(v[0], v[1], v[2], v[4], v[5], v[6], v[8], v[9], v[10]),
            Vector3::new(v[3], v[7], v[11]),
        )
    }
}

/// `meta.json` of a sequence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SequenceMeta {
    /// Sequence name.
    pub name: String,
    /// Cameras in id order.
    pub cameras: Vec<CameraMeta>,
    /// Condition.
    pub condition: Condition,
    /// Seed of this sequence's generator (0 for assembled data).
    pub seed: u64,
    /// Preset or source.
    pub preset: String,
    /// Rate of `gt.tum`, Hz (0 when it is the ground truth's own stamps).
    pub gt_rate_hz: f64,
    /// Anything else the producer wants to record (the simulator stores its whole config).
    #[serde(default, skip_serializing_if = "serde_json::Value::is_null")]
    pub extra: serde_json::Value,
}

/// A sequence loaded from a dataset directory.
#[derive(Debug, Clone)]
pub struct SequenceData {
    /// Its entry in `dataset.json`.
    pub entry: SequenceEntry,
    /// Its `meta.json`.
    pub meta: SequenceMeta,
    /// Its ground truth.
    pub gt: Trajectory,
    /// Its measurements.
    pub measurements: Vec<Measurement>,
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| {
        ParseError {
            path: path.to_path_buf(),
            line: e.line(),
            problem: LineProblem::Json(e.to_string()),
        }
        .into()
    })
}

/// Writes a value as pretty JSON, atomically.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let mut text =
        serde_json::to_string_pretty(value).map_err(|e| Error::Trajectory(e.to_string()))?;
    text.push('\n');
    write_atomic(path, text.as_bytes())
}

/// A dataset directory.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// Its folder.
    pub dir: PathBuf,
    /// Its `dataset.json`.
    pub index: DatasetIndex,
}

impl Dataset {
    /// Opens `dir/dataset.json`.
    pub fn open(dir: &Path) -> Result<Dataset> {
        let index: DatasetIndex = read_json(&dir.join("dataset.json"))?;
        Ok(Dataset {
            dir: dir.to_path_buf(),
            index,
        })
    }

    /// Writes `dir/dataset.json`.
    pub fn write_index(dir: &Path, index: &DatasetIndex) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        write_json(&dir.join("dataset.json"), index)
    }

    /// The entries of one split (all when `None`).
    pub fn entries(&self, split: Option<Split>) -> impl Iterator<Item = &SequenceEntry> {
        self.index
            .sequences
            .iter()
            .filter(move |e| split.is_none_or(|s| e.split == s))
    }

    /// Reads a sequence's `meta.json`.
    pub fn meta(&self, name: &str) -> Result<SequenceMeta> {
        read_json(&self.dir.join(name).join("meta.json"))
    }

    /// Loads a whole sequence.
    pub fn load(&self, entry: &SequenceEntry) -> Result<SequenceData> {
        let dir = self.dir.join(&entry.name);
        Ok(SequenceData {
            entry: entry.clone(),
            meta: self.meta(&entry.name)?,
            gt: read_trajectory(&dir.join("gt.tum"), Some(Format::Tum), None)?,
            measurements: read_measurements(&dir.join("measurements.jsonl"))?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::so3_exp;

    #[test]
    fn camera_meta_round_trips_extrinsics() {
        let p = Pose::new(
            so3_exp(&Vector3::new(0.1, 0.2, -1.0)),
            Vector3::new(1.7, 0.0, 1.5),
        );
        let c = CameraMeta::new("CAM_FRONT", 0, &p, 12.0);
        assert_eq!(c.pose(), p);
        assert_eq!(c.t_body_cam[15], 1.0);
        let json = serde_json::to_string(&c).unwrap();
        assert!(json.contains("\"T_body_cam\""));
    }

    #[test]
    fn open_reports_bad_json_with_line() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("dataset.json"), "{\n \"preset\": 3\n}").unwrap();
        let e = Dataset::open(dir.path()).unwrap_err().to_string();
        assert!(e.contains("dataset.json:2"), "{e}");
    }
}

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
            let intervals: Vec<i64> = frames.windows(2).map(|w| w[1] - w[0]).collect();
            let mut sorted = intervals.clone();
            sorted.sort_unstable();
            let median = sorted.get(sorted.len() / 2).copied().unwrap_or(0).max(1) as f64;
            let span_s = (frames[frames.len() - 1] - frames[0]) as f64 / 1e6;
            // The period: least-squares slope of frame time over frame number, numbering frames
            // by the median interval so that dropped frames keep their slots.
            let k: Vec<f64> = frames
                .iter()
                .map(|&t| ((t - frames[0]) as f64 / median).round())
                .collect();
            let t_rel: Vec<f64> = frames.iter().map(|&t| (t - frames[0]) as f64).collect();
            let n = k.len() as f64;
            let (mk, mt) = (k.iter().sum::<f64>() / n, t_rel.iter().sum::<f64>() / n);
            let skk: f64 = k.iter().map(|x| (x - mk).powi(2)).sum();
            let skt: f64 = k.iter().zip(&t_rel).map(|(x, y)| (x - mk) * (y - mt)).sum();
            let period = if skk > 0.0 { skt / skk } else { median };
            let (mut s, mut c) = (0.0, 0.0);
            for &t in &frames {
                let phase = ((t - t_first) as f64 / period).fract() * std::f64::consts::TAU;
                s += phase.sin();
                c += phase.cos();
            }
            let mut offset = (s.atan2(c).rem_euclid(std::f64::consts::TAU)) / std::f64::consts::TAU
                * period
                / 1e3;
            // A phase just before the reference (jitter around 0) reads as slightly negative.
            if offset > 0.95 * period / 1e3 {
                offset -= period / 1e3;
            }
            CameraStats {
                camera: name.to_string(),
                frames: frames.len(),
                measurements: ms.len(),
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
            }
        })
        .collect()
}

/// Adds (or replaces) one sequence in the dataset at `dir`, creating it if needed: writes the
/// ground truth, the merged measurements and `meta.json`, then the updated `dataset.json`.
pub fn assemble_sequence(
    dir: &Path,
    entry: SequenceEntry,
    cameras: Vec<CameraMeta>,
    gt: &Trajectory,
    mut measurements: Vec<Measurement>,
) -> Result<()> {
    for m in &measurements {
        if !cameras.iter().any(|c| c.name == m.camera) {
            return Err(Error::Trajectory(format!(
                "measurements name camera {:?}, which the rig does not have ({})",
                m.camera,
                cameras
                    .iter()
                    .map(|c| c.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            )));
        }
    }
    crate::measurement::sort_measurements(&mut measurements);
    let seq_dir = dir.join(&entry.name);
    std::fs::create_dir_all(&seq_dir).map_err(|e| Error::io(&seq_dir, e))?;
    write_atomic(
        &seq_dir.join("gt.tum"),
        crate::formats::write_tum(gt)?.as_bytes(),
    )?;
    crate::measurement::write_measurements(&seq_dir.join("measurements.jsonl"), &measurements)?;
    write_json(
        &seq_dir.join("meta.json"),
        &SequenceMeta {
            name: entry.name.clone(),
            cameras,
            condition: entry.condition,
            seed: 0,
            preset: "assembled".into(),
            gt_rate_hz: 0.0,
            extra: serde_json::Value::Null,
        },
    )?;
    let mut index = if dir.join("dataset.json").exists() {
        Dataset::open(dir)?.index
    } else {
        DatasetIndex {
            preset: "assembled".into(),
            seed: 0,
            sequences: Vec::new(),
        }
    };
    index.sequences.retain(|e| e.name != entry.name);
    index.sequences.push(entry);
    Dataset::write_index(dir, &index)
}

#[cfg(test)]
mod stats_tests {
    use super::*;
    use crate::measurement::Component;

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
        assert!(assemble_sequence(dir.path(), entry("s3"), cams, &gt, vec![m("Z", 0, 1)]).is_err());
    }
}
