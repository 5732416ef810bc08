//! KITTI odometry: `sequences/XX/{image_0..3/NNNNNN.png, times.txt, calib.txt}` and
//! `poses/XX.txt` (sequences 00–10).
//!
//! **Frames.** KITTI's poses are those of camera 0 (left grey, rectified: x right, y down,
//! z forward) in the frame of its first pose. aftvo's body frame is camera 0 turned to x
//! forward, y left, z up (`T_body_cam0` = [`CAM_TO_BODY`], no translation), and its world frame
//! is the same turn of KITTI's world, so the ground truth starts at the identity with z up:
//! `T_world_body(t) = C · T_kitti(t) · C⁻¹`. `C` only permutes and negates axes, so this is exact
//! in floating point, and `aftvo dataset export --frame source` returns KITTI's own numbers.
//! RPE and (aligned) APE are unchanged by the turn.
//!
//! **Cameras.** Each `P_i = K [I | t_i]` of `calib.txt` (rectified, relative to camera 0) gives
//! the intrinsics `fx = P[0,0]`, `fy = P[1,1]`, `cx = P[0,2]`, `cy = P[1,2]` and the offset
//! `t_z = P[2,3]`, `t_y = (P[1,3] − c_y t_z)/f_y`, `t_x = (P[0,3] − c_x t_z)/f_x` (≈ `P[0,3]/P[0,0]`);
//! camera i's origin is at `−t_i` in camera 0's frame. Image sizes come from the PNG files.

use crate::error::{DataError, Result};
use crate::image::image_size;
use crate::write::{GroundTruth, ImportSummary, ImportedSequence, SequenceSummary};
use aftvo_core::dataset::{
    CameraMeta, Condition, Frame, Intrinsics, SequenceEntry, SequenceMeta, SourceFrames, Split,
    pose_to_array,
};
use aftvo_core::formats::{parse_kitti, parse_times};
use aftvo_core::geometry::Pose;
use aftvo_core::trajectory::Trajectory;
use nalgebra::{Matrix3, Vector3};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The rotation from camera 0's axes (x right, y down, z forward) to the body's (x forward,
/// y left, z up).
pub const CAM_TO_BODY: [[f64; 3]; 3] = [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]];

/// The cameras of KITTI odometry.
pub const CAMERAS: [&str; 4] = ["image_0", "image_1", "image_2", "image_3"];

/// What to import.
#[derive(Debug, Clone)]
pub struct KittiOptions {
    /// The dataset's folder (holding `sequences/` and, for 00–10, `poses/`).
    pub root: PathBuf,
    /// Sequence names (`00`, `05`, …).
    pub sequences: Vec<String>,
    /// Cameras (`image_2,image_3` by default: the colour pair).
    pub cameras: Vec<String>,
    /// The split every imported sequence gets.
    pub split: Split,
    /// Check that every frame's image exists.
    pub check_images: bool,
}

impl KittiOptions {
    /// Defaults for `root` and `sequences`: colour cameras, test split, images checked.
    pub fn new(root: &Path, sequences: &[String]) -> Self {
        KittiOptions {
            root: root.to_path_buf(),
            sequences: sequences.to_vec(),
            cameras: vec!["image_2".into(), "image_3".into()],
            split: Split::Test,
            check_images: true,
        }
    }
}

/// The `C` of the module docs as a pose (`T_body_cam0`).
pub fn cam0_to_body() -> Pose {
    let c = CAM_TO_BODY;
    Pose::new(
        Matrix3::new(
            c[0][0], c[0][1], c[0][2], c[1][0], c[1][1], c[1][2], c[2][0], c[2][1], c[2][2],
        ),
        Vector3::zeros(),
    )
}

/// One camera's projection matrix from `calib.txt`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection(pub [[f64; 4]; 3]);

impl Projection {
    /// Intrinsics with the given image size.
    pub fn intrinsics(&self, width: u32, height: u32) -> Intrinsics {
        let p = &self.0;
        Intrinsics {
            fx: p[0][0],
            fy: p[1][1],
            cx: p[0][2],
            cy: p[1][2],
            width,
            height,
        }
    }

    /// `T_cam0_cam`: the camera's pose in camera 0's (rectified) frame.
    pub fn t_cam0_cam(&self) -> Pose {
        let p = &self.0;
        let tz = p[2][3];
        let ty = (p[1][3] - p[1][2] * tz) / p[1][1];
        let tx = (p[0][3] - p[0][2] * tz) / p[0][0];
        Pose::new(Matrix3::identity(), -Vector3::new(tx, ty, tz))
    }
}

/// Reads `calib.txt`: lines `KEY: v1 … v12` (`P0`…`P3`, `Tr`); errors name the line.
pub fn read_calib(path: &Path) -> Result<BTreeMap<String, Projection>> {
    let text = std::fs::read_to_string(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => DataError::Missing {
            path: path.to_path_buf(),
            expected: "KITTI's calib.txt (P0: … P3: projection matrices, 12 numbers each)".into(),
        },
        _ => DataError::io(path, e),
    })?;
    let mut out = BTreeMap::new();
    for (i, line) in text.lines().enumerate() {
        let line_no = i + 1;
        let bad = |reason: String| DataError::Line {
            path: path.to_path_buf(),
            line: line_no,
            reason,
        };
        if line.trim().is_empty() {
            continue;
        }
        let Some((key, rest)) = line.split_once(':') else {
            return Err(bad(format!(
                "{line:?} has no `KEY:`; expected e.g. `P2: 12 numbers`"
            )));
        };
        let key = key.trim();
        let values: Vec<&str> = rest.split_whitespace().collect();
        if values.len() != 12 {
            return Err(bad(format!(
                "{key} has {} numbers, expected 12 (a 3×4 matrix, row-major)",
                values.len()
            )));
        }
        let mut m = [[0.0; 4]; 3];
        for (j, v) in values.iter().enumerate() {
            let x: f64 = v.parse().map_err(|_| {
                bad(format!(
                    "{key}: value {} is {v:?}, expected a number",
                    j + 1
                ))
            })?;
            if !x.is_finite() {
                return Err(bad(format!(
                    "{key}: value {} is {v:?}, expected a finite number",
                    j + 1
                )));
            }
            m[j / 4][j % 4] = x;
        }
        if key.starts_with('P') && !(m[0][0] > 0.0 && m[1][1] > 0.0) {
            return Err(bad(format!(
                "{key}: focal lengths {} and {} must be positive",
                m[0][0], m[1][1]
            )));
        }
        out.insert(key.to_string(), Projection(m));
    }
    Ok(out)
}

fn missing(path: PathBuf, expected: &str) -> DataError {
    DataError::Missing {
        path,
        expected: expected.into(),
    }
}

/// Imports the sequences; `progress` is called once per sequence.
pub fn import_kitti(
    o: &KittiOptions,
    progress: &(dyn Fn() + Sync),
) -> Result<(Vec<ImportedSequence>, ImportSummary)> {
    let start = std::time::Instant::now();
    if o.sequences.is_empty() {
        return Err(DataError::invalid(
            "sequences",
            "name at least one sequence, e.g. 00,05",
        ));
    }
    if o.cameras.is_empty() {
        return Err(DataError::invalid(
            "cameras",
            "name at least one camera, e.g. image_2,image_3",
        ));
    }
    for c in &o.cameras {
        if !CAMERAS.contains(&c.as_str()) {
            return Err(DataError::invalid(
                "cameras",
                format!(
                    "{c:?} is not a KITTI camera; expected some of {}",
                    CAMERAS.join(", ")
                ),
            ));
        }
    }
    if !o.root.join("sequences").is_dir() {
        return Err(missing(
            o.root.join("sequences"),
            "the KITTI odometry layout: ROOT/sequences/XX/{image_2, image_3, times.txt, calib.txt} and ROOT/poses/XX.txt",
        ));
    }
    let mut seqs = Vec::new();
    for name in &o.sequences {
        seqs.push(import_sequence(o, name)?);
        progress();
    }
    let mut tables = BTreeMap::new();
    tables.insert("sequences".to_string(), seqs.len());
    tables.insert(
        "poses".to_string(),
        seqs.iter().filter(|s| s.gt.is_some()).count(),
    );
    tables.insert(
        "frames".to_string(),
        seqs.iter().flat_map(|s| &s.frames).map(|f| f.1.len()).sum(),
    );
    let summary = ImportSummary {
        source: "kitti".into(),
        version: String::new(),
        root: o.root.clone(),
        tables,
        sequences: seqs
            .iter()
            .map(ImportedSequence::summary)
            .collect::<Vec<SequenceSummary>>(),
        images_checked: o.check_images,
        seconds: start.elapsed().as_secs_f64(),
    };
    Ok((seqs, summary))
}

fn import_sequence(o: &KittiOptions, name: &str) -> Result<ImportedSequence> {
    if !aftvo_core::dataset::is_folder_name(name) {
        return Err(DataError::invalid(
            "sequences",
            format!("{name:?} is not a sequence name"),
        ));
    }
    let rel = format!("sequences/{name}");
    let dir = o.root.join(&rel);
    if !dir.is_dir() {
        return Err(missing(
            dir,
            "a KITTI sequence folder (sequences/XX with times.txt, calib.txt, image_N/)",
        ));
    }
    let calib_path = dir.join("calib.txt");
    let calib = read_calib(&calib_path)?;
    let times_path = dir.join("times.txt");
    let text = std::fs::read_to_string(&times_path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => {
            missing(times_path.clone(), "KITTI's times.txt (seconds per frame)")
        }
        _ => DataError::io(&times_path, e),
    })?;
    let times = parse_times(&text, &times_path).map_err(aftvo_core::Error::from)?;
    let stamps_us: Vec<i64> = times.iter().map(|t| (t * 1e6).round() as i64).collect();
    if let Some(i) = stamps_us.windows(2).position(|w| w[1] <= w[0]) {
        return Err(DataError::Line {
            path: times_path,
            line: i + 2,
            reason: format!(
                "{} s is not after the previous frame's time at microsecond resolution; expected increasing times",
                times[i + 1]
            ),
        });
    }
    let c = cam0_to_body();
    let mut cameras = Vec::new();
    let mut frames = Vec::new();
    for (id, cam) in o.cameras.iter().enumerate() {
        let key = format!("P{}", &cam[cam.len() - 1..]);
        let p = calib.get(&key).ok_or_else(|| DataError::Line {
            path: calib_path.clone(),
            line: 0,
            reason: format!("no {key} line, which camera {cam} needs"),
        })?;
        let list: Vec<Frame> = (0..times.len())
            .map(|i| Frame {
                t: stamps_us[i],
                image: format!("{rel}/{cam}/{i:06}.png"),
                key_frame: false,
            })
            .collect();
        if o.check_images {
            for (i, f) in list.iter().enumerate() {
                let path = o.root.join(&f.image);
                if !path.is_file() {
                    return Err(DataError::Image {
                        path,
                        record: format!(
                            "sequence {name}, camera {cam}, frame {i} of {} in times.txt",
                            times.len()
                        ),
                        reason: "not found".into(),
                    });
                }
            }
        }
        let first = o.root.join(&list[0].image);
        let (w, h) = image_size(&first, &format!("sequence {name}, camera {cam}, frame 0"))?;
        let rate = if times.len() > 1 {
            (times.len() - 1) as f64 / (times[times.len() - 1] - times[0])
        } else {
            0.0
        };
        cameras.push(
            CameraMeta::new(cam, id as u16, &c.compose(&p.t_cam0_cam()), rate)
                .with_intrinsics(p.intrinsics(w, h)),
        );
        frames.push((cam.clone(), list));
    }
    let poses_path = o.root.join("poses").join(format!("{name}.txt"));
    let gt = if poses_path.exists() {
        let text =
            std::fs::read_to_string(&poses_path).map_err(|e| DataError::io(&poses_path, e))?;
        let raw = parse_kitti(&text, &poses_path).map_err(aftvo_core::Error::from)?;
        if raw.len() != times.len() {
            return Err(DataError::Line {
                path: poses_path,
                line: 0,
                reason: format!(
                    "{} poses for {} frames in {}; expected one pose per line of times.txt",
                    raw.len(),
                    times.len(),
                    times_path.display()
                ),
            });
        }
        let ci = c.inverse();
        let body: Vec<Pose> = raw
            .poses
            .iter()
            .map(|p| c.compose(p).compose(&ci))
            .collect();
        Some(GroundTruth::Kitti(Trajectory::from_stamped(
            name,
            times.clone(),
            body,
        )))
    } else {
        None
    };
    let entry = SequenceEntry {
        name: name.to_string(),
        split: o.split,
        condition: Condition::Daylight,
    };
    let meta = SequenceMeta {
        name: name.to_string(),
        cameras,
        condition: Condition::Daylight,
        seed: 0,
        preset: "kitti-import".into(),
        gt_rate_hz: 0.0,
        extra: serde_json::json!({ "kitti_sequence": name, "has_poses": gt.is_some() }),
        source_frames: Some(SourceFrames {
            source: "kitti".into(),
            t_source_world: pose_to_array(&c.inverse()),
            t_body_source: pose_to_array(&c),
            note: "KITTI: source body = camera 0 (x right, y down, z forward); aftvo body = camera 0 turned to x forward, y left, z up; aftvo world = KITTI's world turned the same way".into(),
        }),
    };
    Ok(ImportedSequence {
        entry,
        meta,
        gt,
        frames,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Sequence 00's colour projection matrices (KITTI odometry `calib.txt`).
    const CALIB_00: &str = "P0: 7.188560000000e+02 0.000000000000e+00 6.071928000000e+02 0.000000000000e+00 0.000000000000e+00 7.188560000000e+02 1.852157000000e+02 0.000000000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 0.000000000000e+00
P2: 7.188560000000e+02 0.000000000000e+00 6.071928000000e+02 4.538225000000e+01 0.000000000000e+00 7.188560000000e+02 1.852157000000e+02 -1.130887000000e-01 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 3.779761000000e-03
P3: 7.188560000000e+02 0.000000000000e+00 6.071928000000e+02 -3.372877000000e+02 0.000000000000e+00 7.188560000000e+02 1.852157000000e+02 2.369057000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 4.915215000000e-03
";

    #[test]
    fn sequence_00_colour_baseline() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("calib.txt");
        std::fs::write(&p, CALIB_00).unwrap();
        let c = read_calib(&p).unwrap();
        let (c2, c3) = (c["P2"].t_cam0_cam(), c["P3"].t_cam0_cam());
        assert!(
            (c2.translation.x + 0.0599).abs() < 1e-4,
            "{}",
            c2.translation
        );
        assert!(
            (c3.translation.x - 0.4733).abs() < 1e-4,
            "{}",
            c3.translation
        );
        let base = (c3.translation - c2.translation).norm();
        assert!((base - 0.533).abs() < 1e-3, "{base}");
        // The approximation P[0,3]/P[0,0] is within 2 mm of it.
        let approx = (c["P2"].0[0][3] - c["P3"].0[0][3]) / c["P2"].0[0][0];
        assert!((approx - base).abs() < 0.002, "{approx} vs {base}");
        let k = c["P2"].intrinsics(1241, 376);
        assert_eq!(
            (k.fx, k.cx, k.cy, k.width),
            (718.856, 607.1928, 185.2157, 1241)
        );
        // In the body frame (y left), camera 2 is 6 cm left of camera 0.
        let body = cam0_to_body();
        let b = body.compose(&c2).translation;
        assert!(
            (b.y - 0.0599).abs() < 1e-4 && b.x.abs() < 0.01,
            "camera 2 is left of camera 0: {b}"
        );
    }
}
