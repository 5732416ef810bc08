//! nuScenes (v1.0 JSON tables): one sequence per scene with every frame of the six cameras
//! (key frames and sweeps) and the ego pose of every camera and lidar frame as ground truth.
//!
//! Each sensor's chain is followed through `prev`/`next` from the scene's first sample's key
//! frame (a sample_data's channel comes through `calibrated_sensor → sensor`), so dropped frames
//! and rate changes are kept as recorded. `T_body_cam` and intrinsics come from
//! `calibrated_sensor` (quaternions w, x, y, z); the body is nuScenes' ego frame (x forward,
//! y left, z up) and the world is the map frame, so trajectories need no conversion. The
//! condition is read from the scene description by whole words ("Night" → night, "rain" →
//! rain; "train" or "drain" are not rain).
//!
//! The large tables (`sample_data`, `ego_pose`; hundreds of MB in trainval) are read record by
//! record and only the records of the chosen scenes and sensors are kept, as numbers.

pub mod splits;
pub mod tables;

use crate::error::{DataError, Result};
use crate::image::image_size;
use crate::write::{GroundTruth, ImportSummary, ImportedSequence};
use aftvo_core::dataset::{
    CameraMeta, Condition, Frame, Intrinsics, SequenceEntry, SequenceMeta, Split,
};
use aftvo_core::geometry::Pose;
use aftvo_core::trajectory::Trajectory;
use nalgebra::Vector3;
use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::{Path, PathBuf};
use tables::{
    CalibRec, EgoPoseRec, LogRec, SampleDataRec, SampleRec, SceneRec, SensorRec, Token,
    count_records, for_each_record, read_table,
};

/// nuScenes' cameras in the order of the rig (aftvo's nuScenes preset uses the same).
pub const CAMERAS: [&str; 6] = [
    "CAM_FRONT",
    "CAM_FRONT_RIGHT",
    "CAM_BACK_RIGHT",
    "CAM_BACK",
    "CAM_BACK_LEFT",
    "CAM_FRONT_LEFT",
];

/// The lidar whose frames add ego poses to the ground truth.
pub const LIDAR: &str = "LIDAR_TOP";

/// An official split list.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OfficialSplit {
    /// `mini_train` (8 scenes of v1.0-mini).
    MiniTrain,
    /// `mini_val` (2 scenes of v1.0-mini).
    MiniVal,
    /// `train` (700 scenes of v1.0-trainval).
    Train,
    /// `val` (150 scenes of v1.0-trainval).
    Val,
    /// `test` (150 scenes of v1.0-test).
    Test,
}

impl OfficialSplit {
    /// All, with their names.
    pub const ALL: [(OfficialSplit, &'static str); 5] = [
        (OfficialSplit::MiniTrain, "mini_train"),
        (OfficialSplit::MiniVal, "mini_val"),
        (OfficialSplit::Train, "train"),
        (OfficialSplit::Val, "val"),
        (OfficialSplit::Test, "test"),
    ];

    /// The list's name.
    pub fn name(self) -> &'static str {
        Self::ALL
            .iter()
            .find(|(s, _)| *s == self)
            .map_or("", |p| p.1)
    }

    /// From its name.
    pub fn parse(s: &str) -> Result<Self> {
        Self::ALL
            .iter()
            .find(|(_, n)| *n == s)
            .map(|p| p.0)
            .ok_or_else(|| {
                DataError::invalid(
                    "split",
                    format!("unknown nuScenes split {s:?}; expected mini_train, mini_val, train, val or test"),
                )
            })
    }

    /// The scene names of the list.
    pub fn scenes(self) -> Vec<String> {
        let nums: &[u16] = match self {
            OfficialSplit::MiniTrain => &splits::MINI_TRAIN,
            OfficialSplit::MiniVal => &splits::MINI_VAL,
            OfficialSplit::Train => &splits::TRAIN,
            OfficialSplit::Val => &splits::VAL,
            OfficialSplit::Test => &splits::TEST,
        };
        nums.iter().map(|n| format!("scene-{n:04}")).collect()
    }

    /// The aftvo split of a scene of this list: train lists train; val lists are what a paper
    /// reports on, so test; nuScenes' test is test.
    pub fn aftvo_split(self) -> Split {
        match self {
            OfficialSplit::MiniTrain | OfficialSplit::Train => Split::Train,
            _ => Split::Test,
        }
    }
}

/// The official list a scene is on (`None` if on none).
pub fn official_split_of(scene: &str) -> Option<OfficialSplit> {
    let n: u16 = scene.strip_prefix("scene-")?.parse().ok()?;
    [
        (OfficialSplit::MiniTrain, &splits::MINI_TRAIN[..]),
        (OfficialSplit::MiniVal, &splits::MINI_VAL[..]),
        (OfficialSplit::Train, &splits::TRAIN[..]),
        (OfficialSplit::Val, &splits::VAL[..]),
        (OfficialSplit::Test, &splits::TEST[..]),
    ]
    .into_iter()
    .find(|(_, l)| l.contains(&n))
    .map(|p| p.0)
}

/// The condition of a scene description, by whole words (case-insensitive): "night" → night,
/// else "rain" → rain, else daylight.
pub fn condition_of(description: &str) -> Condition {
    let lower = description.to_lowercase();
    let words: Vec<&str> = lower.split(|c: char| !c.is_alphanumeric()).collect();
    if words.contains(&"night") {
        Condition::Night
    } else if words.contains(&"rain") {
        Condition::Rain
    } else {
        Condition::Daylight
    }
}

/// Which scenes to import.
#[derive(Debug, Clone, PartialEq)]
pub enum SceneSelection {
    /// Every scene of the version.
    All,
    /// These scene names.
    Names(Vec<String>),
    /// The scenes of an official list that the version has.
    Split(OfficialSplit),
}

/// What to import.
#[derive(Debug, Clone)]
pub struct NuscenesOptions {
    /// The dataset's folder (holding `<version>/`, `samples/`, `sweeps/`).
    pub root: PathBuf,
    /// The version folder, e.g. `v1.0-mini`, `v1.0-trainval`.
    pub version: String,
    /// The scenes.
    pub scenes: SceneSelection,
    /// Cameras (all six when empty).
    pub cameras: Vec<String>,
    /// The aftvo split of every sequence (`None`: from the official lists, see
    /// [`OfficialSplit::aftvo_split`]; scenes on no list are test).
    pub as_split: Option<Split>,
    /// Check that every frame's file exists (and the first image's size).
    pub check_images: bool,
}

impl NuscenesOptions {
    /// Every scene of `version` under `root`, all cameras, images checked.
    pub fn new(root: &Path, version: &str) -> Self {
        NuscenesOptions {
            root: root.to_path_buf(),
            version: version.into(),
            scenes: SceneSelection::All,
            cameras: Vec::new(),
            as_split: None,
            check_images: true,
        }
    }
}

/// A kept `sample_data` record: a frame of a chosen scene and sensor.
struct Kept {
    token: Token,
    prev: Token,
    next: Token,
    ego_pose: Token,
    calib: Token,
    timestamp: i64,
    key: bool,
    width: u32,
    height: u32,
    filename: String,
    scene: u32,
    channel: u16,
}

/// Tables read whole (they are small): scene, log, sensor, calibrated_sensor, sample.
const SMALL: [&str; 5] = ["scene", "log", "sensor", "calibrated_sensor", "sample"];

/// Imports the scenes; `progress(done, total)` is called as tables and scenes are done.
pub fn import_nuscenes(
    o: &NuscenesOptions,
    progress: &(dyn Fn(&str) + Sync),
) -> Result<(Vec<ImportedSequence>, ImportSummary)> {
    let start = std::time::Instant::now();
    let vdir = o.root.join(&o.version);
    if !vdir.is_dir() {
        return Err(DataError::Missing {
            path: vdir,
            expected: format!(
                "nuScenes' table folder ROOT/{} (give --version, e.g. v1.0-mini or v1.0-trainval)",
                o.version
            ),
        });
    }
    let table = |name: &str| vdir.join(format!("{name}.json"));
    for name in SMALL.iter().chain(&["sample_data", "ego_pose"]) {
        if !table(name).is_file() {
            return Err(DataError::Missing {
                path: table(name),
                expected: format!("the nuScenes table {name}.json of {}", o.version),
            });
        }
    }
    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    let scenes: Vec<SceneRec> = read_table(&table("scene"))?;
    let logs: Vec<LogRec> = read_table(&table("log"))?;
    let sensors: Vec<SensorRec> = read_table(&table("sensor"))?;
    let calibs: Vec<CalibRec> = read_table(&table("calibrated_sensor"))?;
    let samples: Vec<SampleRec> = read_table(&table("sample"))?;
    for (n, c) in SMALL.iter().zip([
        scenes.len(),
        logs.len(),
        sensors.len(),
        calibs.len(),
        samples.len(),
    ]) {
        counts.insert(n.to_string(), c);
    }
    progress("small tables");

    // Channels: the chosen cameras in rig order, then the lidar.
    let available: Vec<&str> = sensors
        .iter()
        .filter(|s| s.modality == "camera")
        .map(|s| s.channel.as_str())
        .collect();
    let mut cams: Vec<String> = if o.cameras.is_empty() {
        let mut v: Vec<String> = CAMERAS
            .iter()
            .filter(|c| available.contains(c))
            .map(|c| c.to_string())
            .collect();
        let mut other: Vec<String> = available
            .iter()
            .filter(|c| !CAMERAS.contains(c))
            .map(|c| c.to_string())
            .collect();
        other.sort();
        v.extend(other);
        v
    } else {
        o.cameras.clone()
    };
    for c in &cams {
        if !available.contains(&c.as_str()) {
            return Err(DataError::invalid(
                "cameras",
                format!(
                    "{c:?} is not a camera of {}; it has {}",
                    o.version,
                    available.join(", ")
                ),
            ));
        }
    }
    if cams.is_empty() {
        return Err(DataError::invalid(
            "cameras",
            format!("{} has no camera sensor", o.version),
        ));
    }
    let has_lidar = sensors.iter().any(|s| s.channel == LIDAR);
    let n_cams = cams.len();
    if has_lidar {
        cams.push(LIDAR.into());
    }
    let channels = cams;
    let sensor_channel: HashMap<Token, Option<u16>> = sensors
        .iter()
        .map(|s| {
            (
                s.token,
                channels
                    .iter()
                    .position(|c| *c == s.channel)
                    .map(|i| i as u16),
            )
        })
        .collect();
    let calib_by_token: HashMap<Token, &CalibRec> = calibs.iter().map(|c| (c.token, c)).collect();
    let mut calib_channel: HashMap<Token, Option<u16>> = HashMap::new();
    for c in &calibs {
        let ch = sensor_channel
            .get(&c.sensor_token)
            .ok_or_else(|| DataError::Record {
                table: "calibrated_sensor",
                token: c.token.to_string(),
                reason: format!("sensor_token {} not found in sensor.json", c.sensor_token),
            })?;
        calib_channel.insert(c.token, *ch);
    }

    // Scenes.
    let chosen: Vec<usize> = match &o.scenes {
        SceneSelection::All => (0..scenes.len()).collect(),
        SceneSelection::Names(names) => names
            .iter()
            .map(|n| {
                scenes.iter().position(|s| &s.name == n).ok_or_else(|| {
                    let mut known: Vec<&str> = scenes.iter().map(|s| s.name.as_str()).collect();
                    known.sort();
                    let shown = known
                        .iter()
                        .take(12)
                        .copied()
                        .collect::<Vec<_>>()
                        .join(", ");
                    DataError::invalid(
                        "scenes",
                        format!(
                            "no scene {n:?} in {} (it has {} scenes: {shown}{})",
                            o.version,
                            known.len(),
                            if known.len() > 12 { ", …" } else { "" }
                        ),
                    )
                })
            })
            .collect::<Result<_>>()?,
        SceneSelection::Split(s) => {
            let names = s.scenes();
            let v: Vec<usize> = (0..scenes.len())
                .filter(|&i| names.contains(&scenes[i].name))
                .collect();
            if v.is_empty() {
                return Err(DataError::invalid(
                    "split",
                    format!(
                        "{} has no scene of the official {} list ({} scenes); v1.0-mini has mini_train and mini_val, v1.0-trainval train and val",
                        o.version,
                        s.name(),
                        names.len()
                    ),
                ));
            }
            v
        }
    };
    let mut scene_index: HashMap<Token, u32> = HashMap::new();
    for (k, &i) in chosen.iter().enumerate() {
        scene_index.insert(scenes[i].token, k as u32);
    }
    let sample_by_token: HashMap<Token, &SampleRec> =
        samples.iter().map(|s| (s.token, s)).collect();
    let scene_tokens: HashSet<Token> = scenes.iter().map(|sc| sc.token).collect();
    for s in &samples {
        if !scene_tokens.contains(&s.scene_token) {
            return Err(DataError::Record {
                table: "sample",
                token: s.token.to_string(),
                reason: format!("scene_token {} not found in scene.json", s.scene_token),
            });
        }
    }
    let mut first_sample: HashMap<Token, u32> = HashMap::new();
    for (k, &i) in chosen.iter().enumerate() {
        let sc = &scenes[i];
        if !sample_by_token.contains_key(&sc.first_sample_token) {
            return Err(DataError::Record {
                table: "scene",
                token: sc.token.to_string(),
                reason: format!(
                    "{}: first_sample_token {} not found in sample.json",
                    sc.name, sc.first_sample_token
                ),
            });
        }
        first_sample.insert(sc.first_sample_token, k as u32);
    }

    // sample_data: keep the chosen scenes' frames of the chosen channels.
    let mut kept: Vec<Kept> = Vec::new();
    let mut all_tokens: HashSet<Token> = HashSet::new();
    // (scene, channel) → the first sample's key frame.
    let mut start_frame: HashMap<(u32, u16), usize> = HashMap::new();
    let n_sd = for_each_record(&table("sample_data"), |r: SampleDataRec| {
        all_tokens.insert(r.token);
        let channel = *calib_channel
            .get(&r.calibrated_sensor_token)
            .ok_or_else(|| DataError::Record {
                table: "sample_data",
                token: r.token.to_string(),
                reason: format!(
                    "calibrated_sensor_token {} not found in calibrated_sensor.json",
                    r.calibrated_sensor_token
                ),
            })?;
        let sample = sample_by_token
            .get(&r.sample_token)
            .ok_or_else(|| DataError::Record {
                table: "sample_data",
                token: r.token.to_string(),
                reason: format!("sample_token {} not found in sample.json", r.sample_token),
            })?;
        let (Some(channel), Some(&scene)) = (channel, scene_index.get(&sample.scene_token)) else {
            return Ok(());
        };
        if r.is_key_frame && first_sample.get(&r.sample_token) == Some(&scene) {
            start_frame.insert((scene, channel), kept.len());
        }
        kept.push(Kept {
            token: r.token,
            prev: r.prev,
            next: r.next,
            ego_pose: r.ego_pose_token,
            calib: r.calibrated_sensor_token,
            timestamp: r.timestamp,
            key: r.is_key_frame,
            width: r.width,
            height: r.height,
            filename: r.filename,
            scene,
            channel,
        });
        Ok(())
    })?;
    counts.insert("sample_data".into(), n_sd);
    progress("sample_data");

    // ego_pose: only the poses of kept frames.
    // ego_pose: only the poses of kept frames, with their own timestamps.
    let mut needed: HashMap<Token, Option<(i64, Pose)>> =
        kept.iter().map(|k| (k.ego_pose, None)).collect();
    let n_ego = for_each_record(&table("ego_pose"), |r: EgoPoseRec| {
        if let Some(slot) = needed.get_mut(&r.token) {
            let q = r.rotation;
            let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
            if !(q.iter().chain(&r.translation).all(|v| v.is_finite()) && (norm - 1.0).abs() < 1e-3)
            {
                return Err(DataError::Record {
                    table: "ego_pose",
                    token: r.token.to_string(),
                    reason: format!(
                        "rotation {q:?} (norm {norm:.6}) or translation {:?} is not a pose; expected a unit quaternion w, x, y, z and metres",
                        r.translation
                    ),
                });
            }
            *slot = Some((
                r.timestamp,
                Pose::from_quaternion_wxyz(q, Vector3::from(r.translation)),
            ));
        }
        Ok(())
    })?;
    counts.insert("ego_pose".into(), n_ego);
    progress("ego_pose");
    for name in list_tables(&vdir)? {
        if !counts.contains_key(&name) {
            counts.insert(name.clone(), count_records(&table(&name))?);
        }
    }

    let by_token: HashMap<Token, usize> =
        kept.iter().enumerate().map(|(i, k)| (k.token, i)).collect();
    let log_by_token: HashMap<Token, &LogRec> = logs.iter().map(|l| (l.token, l)).collect();
    let mut out = Vec::new();
    for (k, &si) in chosen.iter().enumerate() {
        let sc = &scenes[si];
        let k = k as u32;
        let mut cameras = Vec::new();
        let mut frames = Vec::new();
        let mut gt_pts: Vec<(i64, Pose)> = Vec::new();
        for (ch, name) in channels.iter().enumerate() {
            let ch = ch as u16;
            let Some(&first) = start_frame.get(&(k, ch)) else {
                return Err(DataError::Record {
                    table: "scene",
                    token: sc.token.to_string(),
                    reason: format!(
                        "{}: no {name} key frame in sample_data.json for its first sample {}",
                        sc.name, sc.first_sample_token
                    ),
                });
            };
            let chain = follow_chain(&kept, &by_token, &all_tokens, first)?;
            let mut list = Vec::with_capacity(chain.len());
            for (j, &i) in chain.iter().enumerate() {
                let f = &kept[i];
                let (ego_t, pose) =
                    needed.get(&f.ego_pose).copied().flatten().ok_or_else(|| {
                        DataError::Record {
                            table: "sample_data",
                            token: f.token.to_string(),
                            reason: format!(
                                "ego_pose_token {} not found in ego_pose.json",
                                f.ego_pose
                            ),
                        }
                    })?;
                if j > 0 && f.timestamp <= kept[chain[j - 1]].timestamp {
                    return Err(DataError::Record {
                        table: "sample_data",
                        token: f.token.to_string(),
                        reason: format!(
                            "timestamp {} is not after its prev's ({}); expected a chain in time order",
                            f.timestamp,
                            kept[chain[j - 1]].timestamp
                        ),
                    });
                }
                if f.calib != kept[first].calib {
                    return Err(DataError::Record {
                        table: "sample_data",
                        token: f.token.to_string(),
                        reason: format!(
                            "calibrated_sensor_token {} differs from the one of its scene's first {name} frame ({}); expected one calibration per sensor and scene",
                            f.calib, kept[first].calib
                        ),
                    });
                }
                if !aftvo_core::dataset::frames::is_relative_path(&f.filename) {
                    return Err(DataError::Record {
                        table: "sample_data",
                        token: f.token.to_string(),
                        reason: format!(
                            "filename {:?} is not a path relative to the dataset folder",
                            f.filename
                        ),
                    });
                }
                if o.check_images && !o.root.join(&f.filename).is_file() {
                    return Err(DataError::Image {
                        path: o.root.join(&f.filename),
                        record: format!(
                            "sample_data {}, {} frame {j} of {}",
                            f.token, name, sc.name
                        ),
                        reason: "not found".into(),
                    });
                }
                gt_pts.push((ego_t, pose));
                list.push(Frame {
                    t: f.timestamp,
                    image: f.filename.clone(),
                    key_frame: f.key,
                });
            }
            if (ch as usize) < n_cams {
                let f0 = &kept[first];
                let cal = calib_by_token[&f0.calib];
                cameras.push(camera_meta(name, ch, cal, f0, &list, o, &sc.name)?);
            }
            frames.push((name.clone(), list));
        }
        gt_pts.sort_by_key(|p| p.0);
        gt_pts.dedup_by_key(|p| p.0);
        let gt = Trajectory::from_stamped(
            sc.name.clone(),
            gt_pts.iter().map(|p| p.0 as f64 / 1e6).collect(),
            gt_pts.iter().map(|p| p.1).collect(),
        );
        let condition = condition_of(&sc.description);
        let split = o.as_split.unwrap_or_else(|| {
            official_split_of(&sc.name).map_or(Split::Test, OfficialSplit::aftvo_split)
        });
        let log = log_by_token.get(&sc.log_token);
        let first_ts = sample_by_token
            .get(&sc.first_sample_token)
            .map(|s| s.timestamp);
        let last_ts = sample_by_token
            .get(&sc.last_sample_token)
            .map(|s| s.timestamp);
        let meta = SequenceMeta {
            name: sc.name.clone(),
            cameras,
            condition,
            seed: 0,
            preset: "nuscenes-import".into(),
            gt_rate_hz: 0.0,
            extra: serde_json::json!({
                "scene_token": sc.token.to_string(),
                "description": sc.description,
                "log_location": log.map(|l| l.location.clone()),
                "logfile": log.map(|l| l.logfile.clone()),
                "nbr_samples": sc.nbr_samples,
                "first_sample_timestamp": first_ts,
                "last_sample_timestamp": last_ts,
                "official_split": official_split_of(&sc.name).map(OfficialSplit::name),
                "version": o.version,
            }),
            source_frames: None,
        };
        out.push(ImportedSequence {
            entry: SequenceEntry {
                name: sc.name.clone(),
                split,
                condition,
            },
            meta,
            gt: Some(GroundTruth::Tum(gt)),
            frames,
        });
        progress("scene");
    }
    let summary = ImportSummary {
        source: "nuscenes".into(),
        version: o.version.clone(),
        root: o.root.clone(),
        tables: counts,
        sequences: out.iter().map(ImportedSequence::summary).collect(),
        images_checked: o.check_images,
        seconds: start.elapsed().as_secs_f64(),
    };
    Ok((out, summary))
}

/// The `*.json` tables of a version folder, by name.
fn list_tables(vdir: &Path) -> Result<Vec<String>> {
    let mut v: Vec<String> = std::fs::read_dir(vdir)
        .map_err(|e| DataError::io(vdir, e))?
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            e.file_name()
                .to_string_lossy()
                .strip_suffix(".json")
                .map(str::to_string)
        })
        .collect();
    v.sort();
    Ok(v)
}

/// The chain of frames through `first`: back along `prev`, then on along `next`, while the
/// frames are of the same scene and sensor. A token that no sample_data has is an error; a
/// loop is an error.
fn follow_chain(
    kept: &[Kept],
    by_token: &HashMap<Token, usize>,
    all: &HashSet<Token>,
    first: usize,
) -> Result<Vec<usize>> {
    let same =
        |i: usize| kept[i].scene == kept[first].scene && kept[i].channel == kept[first].channel;
    let step = |i: usize, t: Token, field: &str| -> Result<Option<usize>> {
        if t.is_none() {
            return Ok(None);
        }
        match by_token.get(&t) {
            Some(&j) if same(j) => Ok(Some(j)),
            Some(_) => Ok(None),
            None if all.contains(&t) => Ok(None),
            None => Err(DataError::Record {
                table: "sample_data",
                token: kept[i].token.to_string(),
                reason: format!("{field} {t} not found in sample_data.json"),
            }),
        }
    };
    let mut seen: HashSet<usize> = HashSet::from([first]);
    let mut back = Vec::new();
    let mut i = first;
    while let Some(j) = step(i, kept[i].prev, "prev")? {
        if !seen.insert(j) {
            return Err(loop_error(&kept[j]));
        }
        back.push(j);
        i = j;
    }
    back.reverse();
    back.push(first);
    let mut i = first;
    while let Some(j) = step(i, kept[i].next, "next")? {
        if !seen.insert(j) {
            return Err(loop_error(&kept[j]));
        }
        back.push(j);
        i = j;
    }
    Ok(back)
}

fn loop_error(k: &Kept) -> DataError {
    DataError::Record {
        table: "sample_data",
        token: k.token.to_string(),
        reason: "its prev/next chain loops back to it; expected a chain in time order".into(),
    }
}

fn camera_meta(
    name: &str,
    id: u16,
    cal: &CalibRec,
    f0: &Kept,
    frames: &[Frame],
    o: &NuscenesOptions,
    scene: &str,
) -> Result<CameraMeta> {
    let bad = |reason: String| DataError::Record {
        table: "calibrated_sensor",
        token: cal.token.to_string(),
        reason,
    };
    let k = &cal.camera_intrinsic;
    if k.len() != 3 || k.iter().any(|r| r.len() != 3) {
        return Err(bad(format!(
            "camera_intrinsic of {name} is {k:?}; expected a 3×3 matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]"
        )));
    }
    let q = cal.rotation;
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !((norm - 1.0).abs() < 1e-3 && q.iter().chain(&cal.translation).all(|v| v.is_finite())) {
        return Err(bad(format!(
            "rotation {q:?} has norm {norm:.6}; expected a unit quaternion w, x, y, z"
        )));
    }
    let (mut w, mut h) = (f0.width, f0.height);
    if o.check_images {
        let path = o.root.join(&f0.filename);
        let (fw, fh) = image_size(
            &path,
            &format!("sample_data {}, {name} of {scene}", f0.token),
        )?;
        if (w, h) != (fw, fh) && (w, h) != (0, 0) {
            return Err(DataError::Image {
                path,
                record: format!("sample_data {}", f0.token),
                reason: format!("image is {fw}×{fh} but sample_data says {w}×{h}"),
            });
        }
        (w, h) = (fw, fh);
    }
    let intr = Intrinsics {
        fx: k[0][0],
        fy: k[1][1],
        cx: k[0][2],
        cy: k[1][2],
        width: w,
        height: h,
    };
    intr.check().map_err(|e| bad(format!("{name}: {e}")))?;
    let span = (frames[frames.len() - 1].t - frames[0].t) as f64 / 1e6;
    let rate = if span > 0.0 {
        (frames.len() - 1) as f64 / span
    } else {
        0.0
    };
    let t_body_cam = Pose::from_quaternion_wxyz(q, Vector3::from(cal.translation));
    Ok(CameraMeta::new(name, id, &t_body_cam, rate).with_intrinsics(intr))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conditions_by_whole_words() {
        assert_eq!(condition_of("Night, rain, lane change"), Condition::Night);
        assert_eq!(condition_of("Rain, parked cars"), Condition::Rain);
        assert_eq!(condition_of("heavy RAIN"), Condition::Rain);
        assert_eq!(
            condition_of("Wait at intersection, train crossing"),
            Condition::Daylight
        );
        assert_eq!(
            condition_of("drain on the road, nightly"),
            Condition::Daylight
        );
        assert_eq!(condition_of(""), Condition::Daylight);
    }

    #[test]
    fn official_splits() {
        assert_eq!(OfficialSplit::MiniTrain.scenes().len(), 8);
        assert_eq!(OfficialSplit::MiniVal.scenes().len(), 2);
        assert_eq!(OfficialSplit::Train.scenes().len(), 700);
        assert_eq!(OfficialSplit::Val.scenes().len(), 150);
        assert_eq!(
            official_split_of("scene-0553"),
            Some(OfficialSplit::MiniTrain)
        );
        assert_eq!(
            official_split_of("scene-0103"),
            Some(OfficialSplit::MiniVal)
        );
        assert_eq!(
            OfficialSplit::MiniVal.scenes(),
            ["scene-0103", "scene-0916"]
        );
        let train = OfficialSplit::Train.scenes();
        assert!(
            OfficialSplit::Val
                .scenes()
                .iter()
                .all(|s| !train.contains(s))
        );
        assert!(OfficialSplit::parse("minival").is_err());
    }
}
