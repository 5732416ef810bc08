//! The dataset directory: what the simulator writes, `aftvo dataset assemble` builds from real VO
//! outputs, and fusion trains and runs on.
//!
//! ```text
//! DIR/dataset.json                  {"preset", "seed", "sequences": [{"name", "split", "condition"}]}
//! DIR/<sequence>/meta.json          cameras (name, id, T_body_cam row-major 4×4, rate), condition, …
//! DIR/<sequence>/gt.tum             body ground truth (T_world_body) at the query rate
//! DIR/<sequence>/measurements.jsonl every camera's Measurements, sorted by t (optional: an
//!                                   imported dataset has ground truth and frames only)
//! DIR/<sequence>/frames/<CAM>.jsonl each camera's frames {"t": µs, "image": path} (optional)
//! ```
//!
//! The ground truth may instead be `gt.kitti` with `gt_times.txt` (KITTI poses, kept as read:
//! KITTI's rounded rotation matrices are not exactly orthonormal, and a quaternion would change
//! them). Image paths are relative to `root` in `dataset.json` (see [`frames`]).

use crate::error::{Error, LineProblem, ParseError, Result};
use crate::formats::{Format, read_trajectory, write_atomic};
use crate::geometry::Pose;
use crate::measurement::{Measurement, read_measurements};
use crate::trajectory::Trajectory;
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::str::FromStr;

mod assemble;
pub mod frames;
mod stats;

pub use assemble::{assemble_sequence, identity_cameras};
pub use frames::{Frame, Intrinsics, read_frames, write_frames};
pub use stats::{CameraStats, camera_stats, frame_stats, stats_table};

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
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "daylight" | "day" => Ok(Condition::Daylight),
            "rain" => Ok(Condition::Rain),
            "night" => Ok(Condition::Night),
            o => Err(Error::UnknownName {
                what: "condition",
                found: o.to_string(),
                expected: "daylight, rain or night",
            }),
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
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "train" => Ok(Split::Train),
            "val" => Ok(Split::Val),
            "test" => Ok(Split::Test),
            o => Err(Error::UnknownName {
                what: "split",
                found: o.to_string(),
                expected: "train, val or test",
            }),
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
    /// Where frame indexes' image paths start: absolute, or relative to the dataset directory
    /// (the directory itself when absent). An imported dataset records the original dataset's
    /// folder here.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub root: Option<PathBuf>,
}

/// A pose as 16 row-major numbers (the JSON form of `T_body_cam` and friends).
pub fn pose_to_array(p: &Pose) -> [f64; 16] {
    let m = p.matrix();
    let mut v = [0.0; 16];
    for r in 0..4 {
        for c in 0..4 {
            v[r * 4 + c] = m[(r, c)];
        }
    }
    v
}

/// The pose of 16 row-major numbers (the last row is not read).
pub fn pose_from_array(v: &[f64; 16]) -> Pose {
    Pose::new(
        Matrix3::new(v[0], v[1], v[2], v[4], v[5], v[6], v[8], v[9], v[10]),
        Vector3::new(v[3], v[7], v[11]),
    )
}

/// How an imported sequence's frames relate to its source dataset's, so that trajectories can
/// be written back in the source's convention (`aftvo dataset export --frame source`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SourceFrames {
    /// The source (`kitti`, `nuscenes`).
    pub source: String,
    /// aftvo's world frame in the source's world frame, `T_sourceworld_world`, row-major.
    #[serde(rename = "T_source_world")]
    pub t_source_world: [f64; 16],
    /// The source's body frame (KITTI: camera 0) in aftvo's body frame, `T_body_source`.
    #[serde(rename = "T_body_source")]
    pub t_body_source: [f64; 16],
    /// What the frames are, in words.
    pub note: String,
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
    /// Pinhole intrinsics and image size, for cameras with images.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub intrinsics: Option<Intrinsics>,
}

impl CameraMeta {
    /// A camera entry from its extrinsics.
    pub fn new(name: &str, id: u16, t_body_cam: &Pose, rate_hz: f64) -> Self {
        CameraMeta {
            name: name.to_string(),
            id,
            t_body_cam: pose_to_array(t_body_cam),
            rate_hz,
            intrinsics: None,
        }
    }

    /// The same camera with intrinsics.
    pub fn with_intrinsics(mut self, k: Intrinsics) -> Self {
        self.intrinsics = Some(k);
        self
    }

    /// Whether the entry can be used: finite, `T_body_cam` rigid (orthonormal rotation within
    /// 1e-6, last row 0 0 0 1), a rate ≥ 0.
    pub fn check(&self) -> std::result::Result<(), String> {
        let v = &self.t_body_cam;
        if !v.iter().all(|x| x.is_finite() && x.abs() < 1e6) {
            return Err("T_body_cam holds a value that is not finite (or ≥ 1e6)".into());
        }
        let r = self.pose().rotation;
        let dev = (r * r.transpose() - Matrix3::identity()).abs().max();
        if dev > 1e-6 || r.determinant() < 0.0 || v[12..] != [0.0, 0.0, 0.0, 1.0] {
            return Err(format!(
                "T_body_cam is not a rigid transform (|R·Rᵀ − I| = {dev:.2e}, det {:.4}, last row {:?}); expected a rotation and a translation",
                r.determinant(),
                &v[12..]
            ));
        }
        if !(self.rate_hz.is_finite() && self.rate_hz >= 0.0) {
            return Err(format!("rate_hz is {}, expected ≥ 0", self.rate_hz));
        }
        if let Some(k) = &self.intrinsics {
            k.check()?;
        }
        crate::validate::name("name", &self.name).map_err(|e| e.to_string())
    }

    /// The extrinsics as a pose.
    pub fn pose(&self) -> Pose {
        pose_from_array(&self.t_body_cam)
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
    /// For an imported sequence: its frames in the source dataset's convention.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source_frames: Option<SourceFrames>,
}

impl SequenceMeta {
    /// The camera names, in id order.
    pub fn camera_names(&self) -> Vec<String> {
        self.cameras.iter().map(|c| c.name.clone()).collect()
    }

    /// The camera called `name`, or [`Error::UnknownCamera`].
    pub fn camera(&self, name: &str) -> Result<&CameraMeta> {
        self.cameras
            .iter()
            .find(|c| c.name == name)
            .ok_or_else(|| Error::UnknownCamera {
                camera: name.to_string(),
                known: self.camera_names(),
                context: self.name.clone(),
            })
    }

    /// Every camera's `T_body_cam`, by name.
    pub fn extrinsics(&self) -> HashMap<String, Pose> {
        self.cameras
            .iter()
            .map(|c| (c.name.clone(), c.pose()))
            .collect()
    }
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

impl SequenceData {
    /// The ground-truth stamps (the query times of every method), µs.
    pub fn queries_us(&self) -> Vec<i64> {
        self.gt.stamps_us().unwrap_or_default()
    }

    /// Keeps only the measurements of `cameras` (all when empty); a camera the sequence does
    /// not have is [`Error::UnknownCamera`].
    pub fn restrict_to(&mut self, cameras: &[String]) -> Result<()> {
        if cameras.is_empty() {
            return Ok(());
        }
        for c in cameras {
            self.meta.camera(c)?;
        }
        self.measurements.retain(|m| cameras.contains(&m.camera));
        Ok(())
    }

    /// Writes an estimate of this sequence as `dir/<sequence>.tum` (named after the sequence).
    pub fn write_estimate(&self, dir: &Path, estimate: &Trajectory) -> Result<PathBuf> {
        let mut t = estimate.clone();
        t.name = self.entry.name.clone();
        let path = dir.join(format!("{}.tum", self.entry.name));
        crate::formats::write_trajectory(&path, &t, Format::Tum)?;
        Ok(path)
    }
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
    let mut text = serde_json::to_string_pretty(value).map_err(|e| Error::Serialise {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })?;
    text.push('\n');
    write_atomic(path, text.as_bytes())
}

/// Whether `name` can be a sequence's folder inside a dataset: not empty, no path separator, not
/// starting with `.` (so neither `..` nor a hidden file), no control character.
pub fn is_folder_name(name: &str) -> bool {
    !name.is_empty()
        && !name.starts_with('.')
        && !name.contains(['/', '\\'])
        && !name.chars().any(char::is_control)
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
    /// Opens `dir/dataset.json` (sequence names are checked: unique, and names rather than
    /// paths, so an index never points outside its folder).
    pub fn open(dir: &Path) -> Result<Dataset> {
        let path = dir.join("dataset.json");
        let index: DatasetIndex = read_json(&path)?;
        let bad = |reason: String| {
            Error::from(crate::error::ParseError {
                path: path.clone(),
                line: 0,
                problem: crate::error::LineProblem::Other(reason),
            })
        };
        for (i, e) in index.sequences.iter().enumerate() {
            if !is_folder_name(&e.name) {
                return Err(bad(format!(
                    "sequence {:?} is not a folder name of the dataset; expected a name without path separators",
                    e.name
                )));
            }
            if index.sequences[..i].iter().any(|o| o.name == e.name) {
                return Err(bad(format!("sequence {:?} is listed twice", e.name)));
            }
        }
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

    /// Reads a sequence's `meta.json` (each camera's `T_body_cam` must be a rigid transform).
    pub fn meta(&self, name: &str) -> Result<SequenceMeta> {
        let path = self.dir.join(name).join("meta.json");
        let meta: SequenceMeta = read_json(&path)?;
        for c in &meta.cameras {
            if let Err(reason) = c.check() {
                return Err(crate::error::ParseError {
                    path: path.clone(),
                    line: 0,
                    problem: crate::error::LineProblem::Other(format!(
                        "camera {:?}: {reason}",
                        c.name
                    )),
                }
                .into());
            }
        }
        Ok(meta)
    }

    /// The cameras of the dataset (those of its first sequence), restricted to `subset` when it
    /// is not empty (in the dataset's order).
    pub fn cameras(&self, subset: &[String]) -> Result<Vec<CameraMeta>> {
        let first = self.index.sequences.first().ok_or_else(|| {
            Error::invalid(
                "dataset",
                format!("{}: the dataset has no sequence", self.dir.display()),
            )
        })?;
        let meta = self.meta(&first.name)?;
        for name in subset {
            meta.camera(name)?;
        }
        Ok(meta
            .cameras
            .into_iter()
            .filter(|c| subset.is_empty() || subset.contains(&c.name))
            .collect())
    }

    /// Loads every sequence of a split, keeping only the measurements of `cameras` (all when
    /// empty); a split without sequences is [`Error::EmptySplit`].
    pub fn load_split(&self, split: Split, cameras: &[String]) -> Result<Vec<SequenceData>> {
        let entries: Vec<&SequenceEntry> = self.entries(Some(split)).collect();
        if entries.is_empty() {
            return Err(Error::EmptySplit {
                dir: self.dir.clone(),
                split,
            });
        }
        entries
            .into_iter()
            .map(|e| {
                let mut s = self.load(e)?;
                s.restrict_to(cameras)?;
                Ok(s)
            })
            .collect()
    }

    /// Loads a whole sequence; one without `measurements.jsonl` (an imported dataset) is
    /// [`Error::NoMeasurements`].
    pub fn load(&self, entry: &SequenceEntry) -> Result<SequenceData> {
        let dir = self.dir.join(&entry.name);
        let path = dir.join("measurements.jsonl");
        if !path.exists() && dir.join("meta.json").exists() {
            return Err(Error::NoMeasurements {
                dir: self.dir.clone(),
                sequence: entry.name.clone(),
            });
        }
        Ok(SequenceData {
            entry: entry.clone(),
            meta: self.meta(&entry.name)?,
            gt: self.ground_truth(&entry.name)?,
            measurements: read_measurements(&path)?,
        })
    }

    /// A sequence's body ground truth: `gt.tum`, or `gt.kitti` with `gt_times.txt`.
    pub fn ground_truth(&self, name: &str) -> Result<Trajectory> {
        let dir = self.dir.join(name);
        let kitti = dir.join("gt.kitti");
        if !dir.join("gt.tum").exists() && kitti.exists() {
            return read_trajectory(&kitti, Some(Format::Kitti), Some(&dir.join("gt_times.txt")));
        }
        read_trajectory(&dir.join("gt.tum"), Some(Format::Tum), None)
    }

    /// The folder that frame indexes' image paths are relative to.
    pub fn image_root(&self) -> PathBuf {
        match &self.index.root {
            Some(r) if r.is_absolute() => r.clone(),
            Some(r) => self.dir.join(r),
            None => self.dir.clone(),
        }
    }

    /// The sensors of a sequence that have a frame index (`frames/<name>.jsonl`): the rig's
    /// cameras first, in id order, then any other sensor by name.
    pub fn frame_channels(&self, name: &str) -> Result<Vec<String>> {
        let dir = self.dir.join(name).join("frames");
        if !dir.exists() {
            return Ok(Vec::new());
        }
        let mut found: Vec<String> = std::fs::read_dir(&dir)
            .map_err(|e| Error::io(&dir, e))?
            .filter_map(|e| e.ok())
            .filter_map(|e| {
                let n = e.file_name().to_string_lossy().into_owned();
                n.strip_suffix(".jsonl").map(str::to_string)
            })
            .collect();
        found.sort();
        let meta = self.meta(name)?;
        let mut out: Vec<String> = meta
            .cameras
            .iter()
            .map(|c| c.name.clone())
            .filter(|c| found.contains(c))
            .collect();
        let others: Vec<String> = found.into_iter().filter(|c| !out.contains(c)).collect();
        out.extend(others);
        Ok(out)
    }

    /// A sensor's frame index in a sequence.
    pub fn frames(&self, name: &str, channel: &str) -> Result<Vec<Frame>> {
        read_frames(
            &self
                .dir
                .join(name)
                .join("frames")
                .join(format!("{channel}.jsonl")),
        )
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
