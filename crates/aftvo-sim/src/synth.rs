//! Writing a whole synthetic dataset: presets, the TOML configuration, condition and split
//! assignment, parallel and byte-reproducible generation of every sequence.

pub use crate::error::SynthError;
use crate::model::{Condition, MeasurementConfig};
use crate::rig::{CameraConfig, Rig};
use crate::rng::Rng;
use crate::sequence::simulate;
use crate::world::{DrivingConfig, procedural};
use aftvo_core::Trajectory;
use aftvo_core::dataset::{
    CameraMeta, Dataset, DatasetIndex, SequenceEntry, SequenceMeta, Split, write_json,
};
use aftvo_core::formats::{write_atomic, write_tum};
use aftvo_core::measurement::format_measurements;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The built-in presets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// nuScenes' six asynchronous cameras with the realistic (biased, correlated, failing,
    /// over-confident) measurement model.
    Nuscenes,
    /// KITTI's synchronous stereo pair with the realistic model.
    Kitti,
    /// nuScenes' rig with unbiased, white, calibrated, single-component measurements.
    Ideal,
    /// nuScenes' cameras with irregular timing ([`Rig::nuscenes_irregular`]: 12 / 10 / 7.5 Hz,
    /// jitter, bursts of drops, a rate change, an outage) and the realistic model.
    #[serde(rename = "nuscenes-irregular")]
    NuscenesIrregular,
}

impl Preset {
    /// The lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Nuscenes => "nuscenes",
            Preset::Kitti => "kitti",
            Preset::Ideal => "ideal",
            Preset::NuscenesIrregular => "nuscenes-irregular",
        }
    }

    /// The preset's rig.
    pub fn rig(self) -> Rig {
        match self {
            Preset::Kitti => Rig::kitti(),
            Preset::NuscenesIrregular => Rig::nuscenes_irregular(),
            _ => Rig::nuscenes(),
        }
    }

    /// The preset's measurement model.
    pub fn model(self) -> MeasurementConfig {
        match self {
            Preset::Ideal => MeasurementConfig::ideal(),
            _ => MeasurementConfig::default(),
        }
    }
}

/// Everything that defines the simulated world, as resolved from a preset and a TOML file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimConfig {
    /// Ground-truth driving generator.
    pub driving: DrivingConfig,
    /// Measurement model.
    pub model: MeasurementConfig,
    /// Camera rig.
    #[serde(rename = "camera")]
    pub cameras: Vec<CameraConfig>,
}

impl SimConfig {
    /// The preset's configuration.
    pub fn preset(preset: Preset) -> Self {
        SimConfig {
            driving: DrivingConfig::default(),
            model: preset.model(),
            cameras: preset.rig().cameras,
        }
    }

    /// The configuration as TOML (every constant; a valid `--config` file).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    /// The preset, overridden by the TOML file at `path` when one is given (see
    /// [`SimConfig::from_toml`]); errors name the file.
    pub fn load(preset: Preset, path: Option<&Path>) -> Result<Self, SynthError> {
        let Some(path) = path else {
            return Ok(SimConfig::preset(preset));
        };
        let text = std::fs::read_to_string(path).map_err(|e| aftvo_core::Error::io(path, e))?;
        SimConfig::from_toml(preset, &text).map_err(|e| match e {
            SynthError::Toml(reason) => SynthError::Toml(format!("{}: {reason}", path.display())),
            SynthError::UnknownSection { section } => SynthError::Toml(format!(
                "{}: unknown section {section:?}; expected [driving], [model] or [[camera]]",
                path.display()
            )),
            // A field out of range: name the file too.
            other @ (SynthError::InvalidRig { .. }
            | SynthError::Core(aftvo_core::Error::InvalidOption { .. })) => {
                SynthError::Toml(format!("{}: {other}", path.display()))
            }
            other => other,
        })
    }

    /// The preset overridden by a TOML file: `[driving]` and `[model]` keys replace the preset's
    /// values one by one; `[[camera]]` tables, if any, replace the whole rig.
    pub fn from_toml(preset: Preset, text: &str) -> Result<Self, SynthError> {
        let over: toml::Table =
            toml::from_str(text).map_err(|e| SynthError::Toml(e.to_string()))?;
        let base = SimConfig::preset(preset);
        let mut merged =
            toml::Table::try_from(&base).map_err(|e| SynthError::Toml(e.to_string()))?;
        for (key, value) in over {
            match (key.as_str(), value) {
                ("driving" | "model", toml::Value::Table(t)) => {
                    let slot = merged
                        .entry(key.clone())
                        .or_insert(toml::Value::Table(toml::Table::new()));
                    if let toml::Value::Table(dst) = slot {
                        for (k, v) in t {
                            dst.insert(k, v);
                        }
                    }
                }
                ("camera", v @ toml::Value::Array(_)) => {
                    merged.insert(key, v);
                }
                (k, _) => {
                    return Err(SynthError::UnknownSection {
                        section: k.to_string(),
                    });
                }
            }
        }
        let cfg: SimConfig = toml::Value::Table(merged)
            .try_into()
            .map_err(|e: toml::de::Error| SynthError::Toml(e.to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Range-checks every field (the error names it as `section.field` with the valid range),
    /// so that a config never writes a dataset that aftvo's own readers then reject.
    pub fn validate(&self) -> Result<(), SynthError> {
        use aftvo_core::validate::{below, count, in_range, positive};
        let d = &self.driving;
        let pair = |name: &str, v: [f64; 2], max: f64| -> aftvo_core::Result<()> {
            positive(name, v[0], max)?;
            in_range(name, v[1], v[0], max)
        };
        pair("driving.cruise_speed_mps", d.cruise_speed_mps, 70.0)?;
        positive("driving.max_accel_mps2", d.max_accel_mps2, 20.0)?;
        positive("driving.max_decel_mps2", d.max_decel_mps2, 20.0)?;
        positive("driving.turn_speed_mps", d.turn_speed_mps, 70.0)?;
        positive("driving.turn_radius_m", d.turn_radius_m, 1e4)?;
        pair("driving.arc_radius_m", d.arc_radius_m, 1e5)?;
        below("driving.stop_probability", d.stop_probability, 0.0, 1.0)?;
        in_range("driving.grade_amplitude", d.grade_amplitude, 0.0, 0.5)?;
        in_range("driving.roll_amplitude_rad", d.roll_amplitude_rad, 0.0, 0.5)?;
        in_range("driving.sample_rate_hz", d.sample_rate_hz, 20.0, 2000.0)?;
        let m = &self.model;
        // Reported sigmas are products of these factors and must stay ≥ 1e-12 (the readers'
        // floor): each factor has a floor.
        in_range("model.sigma_trans_m", m.sigma_trans_m, 1e-6, 10.0)?;
        in_range("model.sigma_rot_rad", m.sigma_rot_rad, 1e-6, 1.0)?;
        in_range(
            "model.speed_factor_per_mps",
            m.speed_factor_per_mps,
            0.0,
            10.0,
        )?;
        for f in m.condition_factor {
            in_range("model.condition_factor", f, 0.01, 100.0)?;
        }
        below("model.correlation", m.correlation, 0.0, 1.0)?;
        in_range("model.scale_bias_std", m.scale_bias_std, 0.0, 0.5)?;
        in_range("model.rot_bias_std_rad", m.rot_bias_std_rad, 0.0, 0.5)?;
        for f in m.failures_per_minute {
            in_range("model.failures_per_minute", f, 0.0, 600.0)?;
        }
        in_range("model.failure_duration_s", m.failure_duration_s, 0.0, 600.0)?;
        in_range("model.failure_trans_m", m.failure_trans_m, 0.0, 100.0)?;
        in_range("model.failure_rot_rad", m.failure_rot_rad, 0.0, 3.0)?;
        in_range(
            "model.sigma_report_factor",
            m.sigma_report_factor,
            0.01,
            100.0,
        )?;
        count("model.components", m.components, 1, 16)?;
        positive("model.main_weight", m.main_weight, 1.0)?;
        in_range("model.component_spread", m.component_spread, 0.0, 100.0)?;
        Rig {
            cameras: self.cameras.clone(),
        }
        .validate()
    }
}

/// Options of `aftvo synth`.
#[derive(Debug, Clone)]
pub struct SynthOptions {
    /// Name recorded as the preset.
    pub preset: Preset,
    /// The world.
    pub config: SimConfig,
    /// Number of sequences.
    pub sequences: usize,
    /// Length of each sequence, s.
    pub seconds: f64,
    /// Seed of everything.
    pub seed: u64,
    /// Relative frequency of each condition.
    pub conditions: Vec<(Condition, f64)>,
    /// Fractions of train, val, test (per condition, so every split sees every condition).
    pub split: [f64; 3],
    /// Rate of `gt.tum`, Hz.
    pub gt_rate_hz: f64,
    /// A real body trajectory to replay instead of the procedural generator.
    pub replay: Option<Trajectory>,
    /// Render every camera's frames (PNG) and write their frame indexes.
    pub images: Option<crate::render::ImageOptions>,
    /// With `images`, also write each frame's per-pixel distances
    /// (`<seq>/depth/<CAMERA>/NNNNNN.f32`, [`crate::render::encode_depth`]).
    pub depth: bool,
}

impl SynthOptions {
    /// The preset's world with the CLI's defaults: nuScenes' condition mix (daylight 0.64, rain
    /// 0.12, night 0.24), splits 0.7 / 0.1 / 0.2, ground truth at 10 Hz, procedural driving.
    pub fn new(preset: Preset, sequences: usize, seconds: f64, seed: u64) -> Self {
        SynthOptions {
            preset,
            config: SimConfig::preset(preset),
            sequences,
            seconds,
            seed,
            conditions: vec![
                (Condition::Daylight, 0.64),
                (Condition::Rain, 0.12),
                (Condition::Night, 0.24),
            ],
            split: [0.7, 0.1, 0.2],
            gt_rate_hz: 10.0,
            replay: None,
            images: None,
            depth: false,
        }
    }
}

/// Parses `name=weight,…` pairs (`daylight=0.64,rain=0.12,night=0.24`) for the option `name`.
fn parse_weights(text: &str, name: &'static str) -> Result<Vec<(String, f64)>, SynthError> {
    text.split(',')
        .filter(|p| !p.trim().is_empty())
        .map(|p| {
            let (k, v) = p
                .split_once('=')
                .ok_or_else(|| SynthError::invalid(name, format!("{p:?} is not NAME=NUMBER")))?;
            let v: f64 = v
                .trim()
                .parse()
                .map_err(|_| SynthError::invalid(name, format!("{v:?} is not a number")))?;
            Ok((k.trim().to_string(), v))
        })
        .collect()
}

impl SynthOptions {
    /// Sets the condition mix from `daylight=0.64,rain=0.12,night=0.24`.
    pub fn with_conditions(mut self, text: &str) -> Result<Self, SynthError> {
        self.conditions = parse_weights(text, "conditions")?
            .into_iter()
            .map(|(k, v)| Ok((k.parse::<Condition>()?, v)))
            .collect::<Result<_, SynthError>>()?;
        Ok(self)
    }

    /// Sets the split fractions from `train=0.7,val=0.1,test=0.2` (missing splits get 0).
    pub fn with_split(mut self, text: &str) -> Result<Self, SynthError> {
        self.split = [0.0; 3];
        for (k, v) in parse_weights(text, "split")? {
            let s: aftvo_core::dataset::Split = k.parse()?;
            self.split[s as usize] = v;
        }
        Ok(self)
    }
}

/// Reads a real trajectory to replay as ground truth: KITTI poses are camera poses (x right,
/// y down, z forward) and are turned into body poses; TUM and EuRoC are taken as body poses.
/// It must have timestamps (a times file for KITTI).
pub fn read_replay(
    path: &Path,
    format: Option<aftvo_core::formats::Format>,
    times: Option<&Path>,
) -> Result<Trajectory, SynthError> {
    use aftvo_core::formats::{Format, read_trajectory};
    let t = read_trajectory(path, format, times)?;
    if t.stamps_s.is_none() {
        return Err(aftvo_core::Error::NoTimestamps {
            trajectory: path.display().to_string(),
            needed_for: "a replayed trajectory needs them (give --times for KITTI poses)".into(),
        }
        .into());
    }
    let kitti = match format {
        Some(f) => f == Format::Kitti,
        None => {
            let text = std::fs::read_to_string(path).map_err(|e| aftvo_core::Error::io(path, e))?;
            Format::detect(&text, path).map_err(aftvo_core::Error::from)? == Format::Kitti
        }
    };
    Ok(if kitti {
        crate::world::camera_to_body(&t)
    } else {
        t
    })
}

/// What was generated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SynthSummary {
    /// Sequences written.
    pub sequences: usize,
    /// Measurements written.
    pub measurements: usize,
    /// Images written.
    pub images: usize,
    /// Bytes of the images.
    pub image_bytes: u64,
}

/// Start time of sequence `i`, µs (nuScenes-like epoch, sequences one hour apart).
fn t0_us(i: usize) -> i64 {
    1_532_402_927_000_000 + i as i64 * 3_600_000_000
}

/// Draws conditions and assigns splits (stratified by condition, in index order).
pub fn assign(opts: &SynthOptions) -> Result<Vec<SequenceEntry>, SynthError> {
    let total: f64 = opts.conditions.iter().map(|c| c.1).sum();
    let valid = |w: f64| w.is_finite() && w >= 0.0;
    if opts.conditions.is_empty() || total <= 0.0 || !opts.conditions.iter().all(|c| valid(c.1)) {
        return Err(SynthError::invalid(
            "conditions",
            "condition weights must be ≥ 0 and not all 0",
        ));
    }
    let ssum: f64 = opts.split.iter().sum();
    if opts.split.iter().any(|f| *f < 0.0) || (ssum - 1.0).abs() > 1e-6 {
        return Err(SynthError::invalid(
            "split",
            format!("split fractions must be ≥ 0 and sum to 1 (got {ssum})"),
        ));
    }
    let conditions: Vec<Condition> = (0..opts.sequences)
        .map(|i| {
            let u = Rng::derive(opts.seed, i as u64).uniform() * total;
            let mut acc = 0.0;
            for &(c, w) in &opts.conditions {
                acc += w;
                if u < acc {
                    return c;
                }
            }
            opts.conditions[opts.conditions.len() - 1].0
        })
        .collect();
    let mut splits = vec![Split::Train; opts.sequences];
    for c in Condition::ALL {
        let ids: Vec<usize> = (0..opts.sequences)
            .filter(|&i| conditions[i] == c)
            .collect();
        let n = ids.len() as f64;
        let n_train = (opts.split[0] * n).round() as usize;
        let n_val = (opts.split[1] * n).round() as usize;
        for (k, &i) in ids.iter().enumerate() {
            splits[i] = if k < n_train {
                Split::Train
            } else if k < n_train + n_val {
                Split::Val
            } else {
                Split::Test
            };
        }
    }
    Ok((0..opts.sequences)
        .map(|i| SequenceEntry {
            name: format!("seq_{i:04}"),
            split: splits[i],
            condition: conditions[i],
        })
        .collect())
}

/// The dense ground truth of sequence `i`.
fn ground_truth(opts: &SynthOptions, i: usize, rng: &mut Rng) -> Result<Trajectory, SynthError> {
    let Some(replay) = &opts.replay else {
        return Ok(procedural(
            &opts.config.driving,
            opts.seconds,
            t0_us(i),
            rng,
        ));
    };
    let stamps = replay.stamps_s.as_deref().unwrap_or_default();
    let (first, last) = (stamps[0], stamps[stamps.len() - 1]);
    let span = last - first - opts.seconds;
    if span < 0.0 {
        return Err(SynthError::ReplayTooShort {
            lasts_s: last - first,
            seconds: opts.seconds,
        });
    }
    // Sequence i replays the window starting i·seconds in, wrapping around.
    let start = first
        + if span > 0.0 {
            (i as f64 * opts.seconds) % span
        } else {
            0.0
        };
    let rate = opts.config.driving.sample_rate_hz;
    let n = (opts.seconds * rate).floor() as usize + 1;
    let mut times = Vec::with_capacity(n);
    let mut poses = Vec::with_capacity(n);
    for k in 0..n {
        let t = start + k as f64 / rate;
        if let Some(p) = replay.pose_at(t) {
            times.push(t);
            poses.push(p);
        }
    }
    Ok(Trajectory::from_stamped("replay", times, poses))
}

/// What one sequence wrote: measurements, images and their bytes.
type Written = (usize, usize, u64);

/// Generates sequence `i` and writes its folder.
fn write_sequence(
    opts: &SynthOptions,
    entry: &SequenceEntry,
    i: usize,
    out: &Path,
) -> Result<Written, SynthError> {
    let seed = Rng::derive(opts.seed, 1_000_000 + i as u64).next_u64();
    let mut rng = Rng::new(seed);
    let truth = ground_truth(opts, i, &mut rng)?;
    let rig = Rig {
        cameras: opts.config.cameras.clone(),
    };
    let seq = simulate(truth, &rig, &opts.config.model, entry.condition, &mut rng);
    let dir = out.join(&entry.name);
    std::fs::create_dir_all(&dir).map_err(|e| aftvo_core::Error::io(&dir, e))?;
    // Ground truth at the query rate.
    let stamps = seq.truth.stamps_s.as_deref().unwrap_or_default();
    let (t_first, t_last) = (stamps[0], stamps[stamps.len() - 1]);
    let t0 = (t_first * 1e6).round() as i64;
    let step_us = (1e6 / opts.gt_rate_hz).round() as i64;
    let mut gt_t = Vec::new();
    let mut gt_p = Vec::new();
    let mut t = t0;
    while (t as f64) / 1e6 <= t_last {
        if let Some(p) = seq.truth.pose_at(t as f64 / 1e6) {
            gt_t.push(t as f64 / 1e6);
            gt_p.push(p);
        }
        t += step_us;
    }
    let gt = Trajectory::from_stamped("gt", gt_t, gt_p);
    write_atomic(&dir.join("gt.tum"), write_tum(&gt)?.as_bytes())?;
    write_atomic(
        &dir.join("measurements.jsonl"),
        format_measurements(&seq.measurements).as_bytes(),
    )?;
    let mut cameras: Vec<CameraMeta> = rig
        .cameras
        .iter()
        .enumerate()
        .map(|(id, c)| CameraMeta::new(&c.name, id as u16, &c.t_body_cam(), c.rate_hz))
        .collect();
    let (mut n_images, mut bytes) = (0, 0);
    for sub in ["images", "frames", "depth"] {
        let old = dir.join(sub);
        if old.exists() {
            std::fs::remove_dir_all(&old).map_err(|e| aftvo_core::Error::io(&old, e))?;
        }
    }
    if let Some(size) = opts.images {
        (n_images, bytes) = write_images(&seq, &rig, entry, seed, size, opts.depth, &dir)?;
        for (c, cfg) in cameras.iter_mut().zip(&rig.cameras) {
            c.intrinsics = Some(crate::render::intrinsics(
                size.width,
                size.height,
                cfg.hfov_deg,
            ));
        }
    }
    let meta = SequenceMeta {
        name: entry.name.clone(),
        cameras,
        condition: entry.condition,
        seed,
        preset: opts.preset.name().into(),
        gt_rate_hz: opts.gt_rate_hz,
        extra: serde_json::to_value(&opts.config).unwrap_or_default(),
        source_frames: None,
    };
    write_json(&dir.join("meta.json"), &meta)?;
    Ok((seq.measurements.len(), n_images, bytes))
}

/// Renders every frame of every camera of a sequence (in parallel; each frame's bytes depend
/// only on the seed and the frame) into `<seq>/images/<CAMERA>/NNNNNN.png` (with `depth`, its
/// per-pixel distances into `<seq>/depth/<CAMERA>/NNNNNN.f32`), and writes the frame indexes
/// `<seq>/frames/<CAMERA>.jsonl` (paths relative to the dataset folder).
fn write_images(
    seq: &crate::sequence::Sequence,
    rig: &Rig,
    entry: &SequenceEntry,
    seed: u64,
    size: crate::render::ImageOptions,
    depth: bool,
    dir: &Path,
) -> Result<(usize, u64), SynthError> {
    use crate::render::{Scene, encode_depth, encode_png, render_frame};
    let scene = Scene::new(&seq.truth, seed ^ 0x5ce4e);
    let jobs = crate::render::frame_jobs(seq);
    let subs: &[&str] = if depth {
        &["images", "depth"]
    } else {
        &["images"]
    };
    for c in &rig.cameras {
        for sub in subs {
            let d = dir.join(sub).join(&c.name);
            std::fs::create_dir_all(&d).map_err(|e| aftvo_core::Error::io(&d, e))?;
        }
    }
    let written: Vec<Option<(usize, aftvo_core::dataset::Frame, u64)>> = jobs
        .par_iter()
        .map(|job| {
            let Some((img, dist)) =
                render_frame(&scene, seq, rig, entry.condition, seed, size, *job)
            else {
                return Ok(None);
            };
            let png = encode_png(&img);
            let rel = format!(
                "{}/images/{}/{:06}.png",
                entry.name, rig.cameras[job.camera].name, job.index
            );
            // `<seq>/<sub>/<CAMERA>/NNNNNN.<ext>`
            let file = |sub: &str, ext: &str| {
                dir.join(sub)
                    .join(&rig.cameras[job.camera].name)
                    .join(format!("{:06}.{ext}", job.index))
            };
            write_atomic(&file("images", "png"), &png)?;
            if depth {
                write_atomic(&file("depth", "f32"), &encode_depth(&dist))?;
            }
            Ok(Some((
                job.camera,
                aftvo_core::dataset::Frame {
                    t: job.t,
                    image: rel,
                    key_frame: false,
                },
                png.len() as u64,
            )))
        })
        .collect::<Result<_, SynthError>>()?;
    let mut bytes = 0;
    let mut n = 0;
    for (ci, c) in rig.cameras.iter().enumerate() {
        let frames: Vec<aftvo_core::dataset::Frame> = written
            .iter()
            .flatten()
            .filter(|w| w.0 == ci)
            .map(|w| w.1.clone())
            .collect();
        bytes += written
            .iter()
            .flatten()
            .filter(|w| w.0 == ci)
            .map(|w| w.2)
            .sum::<u64>();
        n += frames.len();
        if !frames.is_empty() {
            aftvo_core::dataset::write_frames(
                &dir.join("frames").join(format!("{}.jsonl", c.name)),
                &frames,
            )?;
        }
    }
    Ok((n, bytes))
}

/// Writes a contact sheet of a rendered dataset: per condition (rows: daylight, rain, night,
/// those present), the middle frame of every camera (columns) of its first sequence. Returns
/// the number of rows.
pub fn write_contact_sheet(dataset: &Path, out: &Path) -> Result<usize, SynthError> {
    use crate::render::{contact_sheet, decode_png, encode_png};
    let ds = Dataset::open(dataset)?;
    let mut rows = Vec::new();
    for cond in Condition::ALL {
        let Some(e) = ds.entries(None).find(|e| e.condition == cond) else {
            continue;
        };
        let mut row = Vec::new();
        for cam in ds.meta(&e.name)?.cameras {
            let frames = ds.frames(&e.name, &cam.name)?;
            let f = &frames[frames.len() / 2];
            let path = ds.image_root().join(&f.image);
            let bytes = std::fs::read(&path).map_err(|e| aftvo_core::Error::io(&path, e))?;
            row.push(decode_png(&bytes).map_err(|reason| {
                SynthError::invalid("contact_sheet", format!("{}: {reason}", path.display()))
            })?);
        }
        rows.push(row);
    }
    write_atomic(out, &encode_png(&contact_sheet(&rows)))?;
    Ok(rows.len())
}

/// Longest sequence `generate` makes, s (two hours).
pub const MAX_SECONDS: f64 = 7200.0;
/// Most sequences in one dataset.
pub const MAX_SEQUENCES: usize = 100_000;
/// Most driving in one dataset, s (about 11 days; ~70 GB of measurements at six cameras).
pub const MAX_TOTAL_SECONDS: f64 = 1e6;

/// Generates the dataset into `out` (in parallel; the bytes depend only on the options).
/// `progress` is called once per finished sequence. `dataset.json` is written last, so an
/// interrupted run never leaves an index that names missing sequences.
pub fn generate(
    opts: &SynthOptions,
    out: &Path,
    progress: &(dyn Fn() + Sync),
) -> Result<SynthSummary, SynthError> {
    if !(opts.seconds > 1.0 && opts.seconds <= MAX_SECONDS) {
        return Err(SynthError::invalid(
            "seconds",
            format!(
                "expected a number in (1, {MAX_SECONDS}], got {}",
                opts.seconds
            ),
        ));
    }
    if !(opts.gt_rate_hz > 0.0 && opts.gt_rate_hz <= 1000.0) {
        return Err(SynthError::invalid(
            "gt_rate_hz",
            format!("expected a rate in (0, 1000] Hz, got {}", opts.gt_rate_hz),
        ));
    }
    if !(1..=MAX_SEQUENCES).contains(&opts.sequences) {
        return Err(SynthError::invalid(
            "sequences",
            format!(
                "expected an integer in 1..={MAX_SEQUENCES}, got {}",
                opts.sequences
            ),
        ));
    }
    if opts.sequences as f64 * opts.seconds > MAX_TOTAL_SECONDS {
        return Err(SynthError::invalid(
            "sequences",
            format!(
                "{} sequences × {} s is more than {MAX_TOTAL_SECONDS} s of driving in one dataset; generate fewer or shorter sequences",
                opts.sequences, opts.seconds
            ),
        ));
    }
    opts.config.validate()?;
    let entries = assign(opts)?;
    std::fs::create_dir_all(out).map_err(|e| aftvo_core::Error::io(out, e))?;
    // An index left from an earlier dataset here would name sequences that this run is
    // overwriting: it goes first, and the new one is written last.
    let index = out.join("dataset.json");
    if index.exists() {
        std::fs::remove_file(&index).map_err(|e| aftvo_core::Error::io(&index, e))?;
    }
    let counts: Vec<Written> = entries
        .par_iter()
        .enumerate()
        .map(|(i, e)| {
            let n = write_sequence(opts, e, i, out)?;
            progress();
            Ok(n)
        })
        .collect::<Result<_, SynthError>>()?;
    Dataset::write_index(
        out,
        &DatasetIndex {
            preset: opts.preset.name().into(),
            seed: opts.seed,
            sequences: entries,
            root: None,
        },
    )?;
    Ok(SynthSummary {
        sequences: counts.len(),
        measurements: counts.iter().map(|c| c.0).sum(),
        images: counts.iter().map(|c| c.1).sum(),
        image_bytes: counts.iter().map(|c| c.2).sum(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn opts(n: usize) -> SynthOptions {
        SynthOptions::new(Preset::Nuscenes, n, 8.0, 42)
    }

    fn read_all(dir: &Path) -> Vec<(String, Vec<u8>)> {
        let mut out = Vec::new();
        for e in walk(dir) {
            out.push((
                e.strip_prefix(dir).unwrap().display().to_string(),
                std::fs::read(&e).unwrap(),
            ));
        }
        out.sort();
        out
    }

    fn walk(dir: &Path) -> Vec<std::path::PathBuf> {
        let mut v = Vec::new();
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                v.extend(walk(&p));
            } else {
                v.push(p);
            }
        }
        v
    }

    #[test]
    fn same_seed_same_bytes_in_parallel_and_sequentially() {
        let a = tempfile::tempdir().unwrap();
        let b = tempfile::tempdir().unwrap();
        generate(&opts(6), a.path(), &|| {}).unwrap();
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        pool.install(|| generate(&opts(6), b.path(), &|| {}))
            .unwrap();
        let (fa, fb) = (read_all(a.path()), read_all(b.path()));
        assert_eq!(fa.len(), 6 * 3 + 1);
        assert!(fa == fb, "outputs differ");
        let ds = Dataset::open(a.path()).unwrap();
        let seq = ds.load(&ds.index.sequences[0]).unwrap();
        assert_eq!(seq.meta.cameras.len(), 6);
        assert_eq!(seq.gt.len(), 81);
        assert!(seq.measurements.len() > 500);
    }

    #[test]
    fn conditions_follow_weights_and_every_split_sees_every_condition() {
        let e = assign(&opts(400)).unwrap();
        let frac = |c| e.iter().filter(|s| s.condition == c).count() as f64 / 400.0;
        assert!((frac(Condition::Daylight) - 0.64).abs() < 0.06);
        assert!((frac(Condition::Night) - 0.24).abs() < 0.05);
        for split in [Split::Train, Split::Val, Split::Test] {
            for c in Condition::ALL {
                assert!(
                    e.iter().any(|s| s.split == split && s.condition == c),
                    "{split:?} {c:?}"
                );
            }
        }
        let test = e.iter().filter(|s| s.split == Split::Test).count() as f64;
        assert!((test / 400.0 - 0.2).abs() < 0.02);
    }

    #[test]
    fn toml_overrides_single_values() {
        let cfg = SimConfig::from_toml(
            Preset::Ideal,
            "[model]\ncorrelation = 0.3\n[driving]\nturn_radius_m = 12.0\n",
        )
        .unwrap();
        assert_eq!(cfg.model.correlation, 0.3);
        assert_eq!(cfg.model.components, 1, "other ideal values stay");
        assert_eq!(cfg.driving.turn_radius_m, 12.0);
        assert_eq!(cfg.cameras.len(), 6);
        assert!(SimConfig::from_toml(Preset::Ideal, "[modle]\nx=1\n").is_err());
        assert!(SimConfig::from_toml(Preset::Ideal, "[model]\nnot_a_field = 1\n").is_err());
    }
}
