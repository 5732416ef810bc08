//! Adding a sequence made of real VO outputs to a dataset directory.

use super::{CameraMeta, Dataset, DatasetIndex, SequenceEntry, SequenceMeta, write_json};
use crate::error::{Error, Result};
use crate::formats::write_atomic;
use crate::measurement::Measurement;
use crate::trajectory::Trajectory;
use std::path::Path;

/// A camera entry with identity extrinsics for every camera of `measurements` (in order of
/// first appearance, at its measured mean rate): for VO outputs already in the body frame.
pub fn identity_cameras(measurements: &[Measurement]) -> Vec<CameraMeta> {
    super::camera_stats(measurements)
        .iter()
        .enumerate()
        .map(|(i, s)| {
            CameraMeta::new(
                &s.camera,
                i as u16,
                &crate::Pose::identity(),
                s.mean_rate_hz,
            )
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
    crate::validate::name("name", &entry.name)?;
    if !super::is_folder_name(&entry.name) {
        return Err(Error::invalid(
            "name",
            format!("{:?}: expected a sequence name, not a path", entry.name),
        ));
    }
    let (Some(first), Some(last)) = (
        measurements.iter().map(|m| m.t_prev).min(),
        measurements.iter().map(|m| m.t).max(),
    ) else {
        return Err(Error::invalid(
            "measurements",
            "the files hold no measurement",
        ));
    };
    let stamps = gt.stamps_s.as_deref().unwrap_or_default();
    let (g0, g1) = (
        stamps.first().copied().unwrap_or(f64::NAN),
        stamps.last().copied().unwrap_or(f64::NAN),
    );
    let (m0, m1) = (first as f64 / 1e6, last as f64 / 1e6);
    if !(g0 < m1 && m0 < g1) {
        return Err(Error::invalid(
            "gt",
            format!(
                "the ground truth spans [{g0:.3}, {g1:.3}] s and the measurements [{m0:.3}, {m1:.3}] s: they do not overlap; check that both use the same clock (seconds vs µs, epoch)"
            ),
        ));
    }
    for m in &measurements {
        if !cameras.iter().any(|c| c.name == m.camera) {
            return Err(Error::UnknownCamera {
                camera: m.camera.clone(),
                known: cameras.iter().map(|c| c.name.clone()).collect(),
                context: format!("the rig of sequence {}", entry.name),
            });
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
            source_frames: None,
        },
    )?;
    let mut index = if dir.join("dataset.json").exists() {
        Dataset::open(dir)?.index
    } else {
        DatasetIndex {
            preset: "assembled".into(),
            seed: 0,
            sequences: Vec::new(),
            root: None,
        }
    };
    index.sequences.retain(|e| e.name != entry.name);
    index.sequences.push(entry);
    Dataset::write_index(dir, &index)
}
