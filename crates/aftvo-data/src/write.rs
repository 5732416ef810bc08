//! Writing an imported dataset: the same directory every other command reads, with frame
//! indexes and without measurements, and `import.json` saying where it came from.

use crate::error::{DataError, Result};
use aftvo_core::dataset::{
    Dataset, DatasetIndex, Frame, SequenceEntry, SequenceMeta, write_frames, write_json,
};
use aftvo_core::formats::{Format, write_atomic, write_trajectory};
use aftvo_core::trajectory::Trajectory;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// A sequence's body ground truth, in the file format that keeps it as the source has it.
#[derive(Debug, Clone)]
pub enum GroundTruth {
    /// Written as `gt.tum` (poses from quaternions: nuScenes).
    Tum(Trajectory),
    /// Written as `gt.kitti` + `gt_times.txt`: rotation matrices kept as read (KITTI's are
    /// rounded to 7 digits and not exactly orthonormal; a quaternion would change them).
    Kitti(Trajectory),
}

impl GroundTruth {
    /// The trajectory.
    pub fn trajectory(&self) -> &Trajectory {
        match self {
            GroundTruth::Tum(t) | GroundTruth::Kitti(t) => t,
        }
    }
}

/// One imported sequence, ready to be written.
#[derive(Debug, Clone)]
pub struct ImportedSequence {
    /// Its entry in `dataset.json`.
    pub entry: SequenceEntry,
    /// Its `meta.json`.
    pub meta: SequenceMeta,
    /// Body ground truth (`None`: the source has none, e.g. KITTI 11–21).
    pub gt: Option<GroundTruth>,
    /// Frame index per sensor (cameras of the rig first).
    pub frames: Vec<(String, Vec<Frame>)>,
}

/// What an import did (`DIR/import.json`, and the importer's `--json` output).
#[derive(Debug, Clone, Serialize)]
pub struct ImportSummary {
    /// `kitti` or `nuscenes`.
    pub source: String,
    /// nuScenes' version folder (`v1.0-mini`), or empty.
    pub version: String,
    /// The dataset's folder (the image root).
    pub root: PathBuf,
    /// Records per table file read or counted (nuScenes), or files per kind (KITTI).
    pub tables: BTreeMap<String, usize>,
    /// Per sequence: frames per sensor.
    pub sequences: Vec<SequenceSummary>,
    /// Whether every frame's file was checked to exist.
    pub images_checked: bool,
    /// Seconds the import took.
    pub seconds: f64,
}

/// One sequence in an [`ImportSummary`].
#[derive(Debug, Clone, Serialize)]
pub struct SequenceSummary {
    /// Sequence name.
    pub name: String,
    /// Split assigned.
    pub split: String,
    /// Condition.
    pub condition: String,
    /// Ground-truth poses (0: none).
    pub gt_poses: usize,
    /// Frames per sensor.
    pub frames: BTreeMap<String, usize>,
}

impl ImportedSequence {
    /// The sequence's line in an [`ImportSummary`].
    pub fn summary(&self) -> SequenceSummary {
        SequenceSummary {
            name: self.entry.name.clone(),
            split: self.entry.split.name().into(),
            condition: self.entry.condition.name().into(),
            gt_poses: self.gt.as_ref().map_or(0, |g| g.trajectory().len()),
            frames: self
                .frames
                .iter()
                .map(|(c, f)| (c.clone(), f.len()))
                .collect(),
        }
    }
}

/// Writes imported sequences into `out` (created; or an earlier import of the same source and
/// root, whose sequences of the same names are replaced and others kept). Each sequence is
/// written whole before `dataset.json` names it, so an interrupted import leaves the previous
/// index valid.
pub fn write_dataset(
    out: &Path,
    root: &Path,
    preset: &str,
    sequences: &[ImportedSequence],
    summary: &ImportSummary,
) -> Result<()> {
    let mut index = if out.join("dataset.json").exists() {
        let ds = Dataset::open(out)?;
        if ds.index.preset != preset || ds.index.root.as_deref() != Some(root) {
            return Err(DataError::invalid(
                "out",
                format!(
                    "{} already holds a dataset of {} (root {}); an import adds to a dataset of the same source and root only: choose another --out",
                    out.display(),
                    ds.index.preset,
                    ds.index
                        .root
                        .as_deref()
                        .map_or("none".into(), |r| r.display().to_string())
                ),
            ));
        }
        ds.index
    } else {
        if out.is_file() || std::fs::read_dir(out).is_ok_and(|mut d| d.next().is_some()) {
            return Err(DataError::invalid(
                "out",
                format!(
                    "{} exists and is not an aftvo dataset; choose a new or empty folder",
                    out.display()
                ),
            ));
        }
        DatasetIndex {
            preset: preset.into(),
            seed: 0,
            sequences: Vec::new(),
            root: Some(root.to_path_buf()),
        }
    };
    std::fs::create_dir_all(out).map_err(|e| DataError::io(out, e))?;
    for s in sequences {
        let dir = out.join(&s.entry.name);
        if dir.exists() {
            std::fs::remove_dir_all(&dir).map_err(|e| DataError::io(&dir, e))?;
        }
        std::fs::create_dir_all(&dir).map_err(|e| DataError::io(&dir, e))?;
        for (channel, frames) in &s.frames {
            write_frames(&dir.join("frames").join(format!("{channel}.jsonl")), frames)?;
        }
        match &s.gt {
            Some(GroundTruth::Tum(t)) => write_trajectory(&dir.join("gt.tum"), t, Format::Tum)?,
            Some(GroundTruth::Kitti(t)) => {
                write_trajectory(&dir.join("gt.kitti"), t, Format::Kitti)?;
                let mut times = String::new();
                for s in t.stamps_s.as_deref().unwrap_or_default() {
                    times += &format!("{s}\n");
                }
                write_atomic(&dir.join("gt_times.txt"), times.as_bytes())?;
            }
            None => {}
        }
        write_json(&dir.join("meta.json"), &s.meta)?;
        index.sequences.retain(|e| e.name != s.entry.name);
        index.sequences.push(s.entry.clone());
    }
    write_json(&out.join("import.json"), summary)?;
    Dataset::write_index(out, &index)?;
    Ok(())
}
