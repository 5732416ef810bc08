//! `aftvo synth`, `aftvo dataset …` and `aftvo measurements …`: making, inspecting and
//! assembling datasets of asynchronous Measurements.

use crate::FormatArg;
use aftvo_core::dataset::{
    CameraMeta, Condition, Dataset, SequenceEntry, Split, assemble_sequence, camera_stats,
};
use aftvo_core::formats::{Format, read_trajectory};
use aftvo_core::measurement::{
    FromTrajectory, measurements_from_trajectory, read_measurements, sort_measurements,
    write_measurements,
};
use aftvo_sim::rig::Rig;
use aftvo_sim::synth::{Preset, SimConfig, SynthOptions, generate};
use aftvo_sim::world::camera_to_body;
use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::time::Instant;

/// Built-in simulation presets.
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
pub enum PresetArg {
    /// nuScenes' six asynchronous 12 Hz cameras, realistic VO errors (biases, correlated noise, failures, over-confident sigmas)
    Nuscenes,
    /// KITTI's synchronous 10 Hz stereo pair, realistic VO errors
    Kitti,
    /// nuScenes' rig with unbiased, white, calibrated, single-component measurements (EKF near optimal)
    Ideal,
}

impl From<PresetArg> for Preset {
    fn from(p: PresetArg) -> Self {
        match p {
            PresetArg::Nuscenes => Preset::Nuscenes,
            PresetArg::Kitti => Preset::Kitti,
            PresetArg::Ideal => Preset::Ideal,
        }
    }
}

/// `aftvo synth`.
#[derive(Args, Debug)]
pub struct SynthArgs {
    /// Rig and measurement-model preset.
    #[arg(long, value_enum, default_value = "nuscenes")]
    pub preset: PresetArg,
    /// TOML file overriding preset values: [driving] and [model] keys one by one, [[camera]] the whole rig
    /// (see --print-config for every key).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Print the resolved configuration (every constant, as TOML) and exit.
    #[arg(long)]
    pub print_config: bool,
    /// Number of sequences.
    #[arg(long, default_value_t = 10)]
    pub sequences: usize,
    /// Length of each sequence, seconds.
    #[arg(long, default_value_t = 20.0)]
    pub seconds: f64,
    /// Seed: the same seed gives the same bytes.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Relative frequency of each condition.
    #[arg(long, default_value = "daylight=0.64,rain=0.12,night=0.24")]
    pub conditions: String,
    /// Fractions of the splits (assigned per condition).
    #[arg(long, default_value = "train=0.7,val=0.1,test=0.2")]
    pub split: String,
    /// Replay this real trajectory as ground truth instead of the procedural generator
    /// (KITTI poses are camera poses and are converted to the body frame; TUM is taken as body poses).
    #[arg(long, value_name = "FILE")]
    pub trajectory: Option<PathBuf>,
    /// Format of --trajectory (detected if omitted).
    #[arg(long, value_enum)]
    pub format: Option<FormatArg>,
    /// Times file (seconds per line) for a --trajectory without timestamps (KITTI).
    #[arg(long, value_name = "FILE")]
    pub times: Option<PathBuf>,
    /// Rate of the ground truth written to gt.tum (the default decoder queries), Hz.
    #[arg(long, default_value_t = 10.0)]
    pub gt_rate: f64,
    /// Output dataset directory.
    #[arg(long, value_name = "DIR", required_unless_present = "print_config")]
    pub out: Option<PathBuf>,
}

#[derive(Subcommand, Debug)]
pub enum DatasetCommand {
    /// Per sequence and camera: frames, mean rate, phase offset, gaps.
    Info(InfoArgs),
    /// Add a sequence made of real VO outputs (Measurement files) and a ground truth to a dataset
    /// directory, so that fusion can train and run on it.
    Assemble(AssembleArgs),
}

#[derive(Args, Debug)]
pub struct InfoArgs {
    /// Dataset directory.
    pub dir: PathBuf,
    /// Only this sequence.
    #[arg(long)]
    pub sequence: Option<String>,
    /// Print JSON instead of tables.
    #[arg(long)]
    pub json: bool,
}

#[derive(Args, Debug)]
pub struct AssembleArgs {
    /// Ground-truth body trajectory (needs timestamps: TUM, EuRoC, or KITTI with --gt-times).
    #[arg(long, value_name = "FILE")]
    pub gt: PathBuf,
    /// Format of --gt (detected if omitted).
    #[arg(long, value_enum)]
    pub gt_format: Option<FormatArg>,
    /// Times file for a KITTI ground truth.
    #[arg(long, value_name = "FILE")]
    pub gt_times: Option<PathBuf>,
    /// Measurement files (JSON Lines), one or more.
    #[arg(long, value_name = "FILE", required = true, num_args = 1..)]
    pub measurements: Vec<PathBuf>,
    /// Rig TOML ([[camera]] with name, position_m, yaw_deg, rate_hz, …) giving each camera's
    /// extrinsics; without it every camera gets the identity (its VO is already in the body frame).
    #[arg(long, value_name = "FILE")]
    pub rig: Option<PathBuf>,
    /// Sequence name (default: the ground truth's file stem).
    #[arg(long)]
    pub name: Option<String>,
    /// Split of the sequence.
    #[arg(long, default_value = "test")]
    pub split: String,
    /// Condition of the sequence.
    #[arg(long, default_value = "daylight")]
    pub condition: String,
    /// Dataset directory (created if needed; an existing sequence of the same name is replaced).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
}

#[derive(Subcommand, Debug)]
pub enum MeasurementsCommand {
    /// Turn any VO system's absolute trajectory (ORB-SLAM, S-PTAM, …) into measurements:
    /// the relative motion between consecutive (sub-sampled) poses, with given sigmas.
    ///
    /// Example: aftvo measurements from-trajectory --traj orb.txt --format kitti --times times.txt
    ///          --camera CAM_LEFT --every 2 --phase 1 --out left.jsonl
    FromTrajectory(FromTrajectoryArgs),
    /// Merge measurement files into one stream sorted by time.
    Merge(MergeArgs),
}

#[derive(Args, Debug)]
pub struct FromTrajectoryArgs {
    /// The VO trajectory.
    #[arg(long, value_name = "FILE")]
    pub traj: PathBuf,
    /// Its format (detected if omitted).
    #[arg(long, value_enum)]
    pub format: Option<FormatArg>,
    /// Times file (seconds per line) for a trajectory without timestamps (KITTI).
    #[arg(long, value_name = "FILE")]
    pub times: Option<PathBuf>,
    /// Camera name written into each measurement.
    #[arg(long)]
    pub camera: String,
    /// Use every N-th pose (several sources at different N / phases become asynchronous).
    #[arg(long, default_value_t = 1)]
    pub every: usize,
    /// First pose index to use (0 ≤ phase < every).
    #[arg(long, default_value_t = 0)]
    pub phase: usize,
    /// Reported translation sigma, m.
    #[arg(long, default_value_t = 0.05)]
    pub sigma_trans: f64,
    /// Reported rotation sigma, rad.
    #[arg(long, default_value_t = 0.005)]
    pub sigma_rot: f64,
    /// Keep poses at or after this time, s.
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    pub from: Option<f64>,
    /// Keep poses at or before this time, s.
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    pub to: Option<f64>,
    /// Output measurement file (.jsonl).
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
}

#[derive(Args, Debug)]
pub struct MergeArgs {
    /// Input measurement files.
    #[arg(required = true, num_args = 1..)]
    pub inputs: Vec<PathBuf>,
    /// Output measurement file.
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
}

/// Parses `a=0.5,b=0.3` into pairs.
fn parse_weights(text: &str, what: &str) -> Result<Vec<(String, f64)>> {
    text.split(',')
        .filter(|p| !p.trim().is_empty())
        .map(|p| {
            let (k, v) = p
                .split_once('=')
                .with_context(|| format!("--{what}: {p:?} is not NAME=NUMBER"))?;
            let v: f64 = v
                .trim()
                .parse()
                .with_context(|| format!("--{what}: {v:?} is not a number"))?;
            Ok((k.trim().to_string(), v))
        })
        .collect()
}

fn resolve_config(a: &SynthArgs) -> Result<SimConfig> {
    let preset: Preset = a.preset.into();
    Ok(match &a.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            SimConfig::from_toml(preset, &text)
                .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?
        }
        None => SimConfig::preset(preset),
    })
}

/// `aftvo synth`.
pub fn synth(a: &SynthArgs) -> Result<()> {
    let config = resolve_config(a)?;
    if a.print_config {
        print!("{}", config.to_toml());
        return Ok(());
    }
    let Some(out) = &a.out else {
        bail!("--out is required")
    };
    let conditions = parse_weights(&a.conditions, "conditions")?
        .into_iter()
        .map(|(k, v)| Ok((k.parse::<Condition>().map_err(anyhow::Error::msg)?, v)))
        .collect::<Result<Vec<_>>>()?;
    let mut split = [0.0; 3];
    for (k, v) in parse_weights(&a.split, "split")? {
        let s: Split = k.parse().map_err(anyhow::Error::msg)?;
        split[s as usize] = v;
    }
    let replay = match &a.trajectory {
        Some(path) => {
            let t = read_trajectory(path, a.format.map(Format::from), a.times.as_deref())?;
            if t.stamps_s.is_none() {
                bail!(
                    "{}: the replayed trajectory needs timestamps (give --times for KITTI poses)",
                    path.display()
                );
            }
            let kitti = a.format == Some(FormatArg::Kitti)
                || (a.format.is_none()
                    && Format::detect(&std::fs::read_to_string(path)?, path)? == Format::Kitti);
            Some(if kitti { camera_to_body(&t) } else { t })
        }
        None => None,
    };
    let opts = SynthOptions {
        preset: a.preset.into(),
        config,
        sequences: a.sequences,
        seconds: a.seconds,
        seed: a.seed,
        conditions,
        split,
        gt_rate_hz: a.gt_rate,
        replay,
    };
    let bar = ProgressBar::new(a.sequences as u64).with_style(
        ProgressStyle::with_template(
            "{spinner} synth [{bar:30}] {pos}/{len} sequences {elapsed} (eta {eta})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    let start = Instant::now();
    let summary = generate(&opts, out, &|| bar.inc(1))?;
    bar.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    eprintln!(
        "wrote {} sequences, {} measurements in {:.2} s ({:.0} measurements/s) to {}",
        summary.sequences,
        summary.measurements,
        secs,
        summary.measurements as f64 / secs,
        out.display()
    );
    Ok(())
}

/// `aftvo dataset …`.
pub fn dataset(c: &DatasetCommand) -> Result<()> {
    match c {
        DatasetCommand::Info(a) => info(a),
        DatasetCommand::Assemble(a) => assemble(a),
    }
}

fn info(a: &InfoArgs) -> Result<()> {
    let ds = Dataset::open(&a.dir)?;
    let entries: Vec<&SequenceEntry> = ds
        .entries(None)
        .filter(|e| a.sequence.as_ref().is_none_or(|n| &e.name == n))
        .collect();
    if entries.is_empty() {
        bail!(
            "{}: no sequence {:?}",
            a.dir.display(),
            a.sequence.as_deref().unwrap_or("")
        );
    }
    let mut json = Vec::new();
    if !a.json {
        println!(
            "dataset {} · preset {} · seed {} · {} sequences",
            a.dir.display(),
            ds.index.preset,
            ds.index.seed,
            ds.index.sequences.len()
        );
    }
    for e in entries {
        let ms = read_measurements(&ds.dir.join(&e.name).join("measurements.jsonl"))?;
        let stats = camera_stats(&ms);
        if a.json {
            json.push(serde_json::json!({
                "name": e.name, "split": e.split, "condition": e.condition,
                "measurements": ms.len(), "cameras": stats,
            }));
            continue;
        }
        println!(
            "\n{} ({}, {}): {} measurements",
            e.name,
            e.split.name(),
            e.condition.name(),
            ms.len()
        );
        println!(
            "  {:<18} {:>7} {:>9} {:>10} {:>5} {:>11}",
            "camera", "frames", "rate Hz", "offset ms", "gaps", "max gap ms"
        );
        for s in stats {
            println!(
                "  {:<18} {:>7} {:>9.2} {:>10.1} {:>5} {:>11.1}",
                s.camera, s.frames, s.mean_rate_hz, s.offset_ms, s.gaps, s.max_gap_ms
            );
        }
    }
    if a.json {
        println!("{}", serde_json::to_string(&json)?);
    }
    Ok(())
}

fn assemble(a: &AssembleArgs) -> Result<()> {
    let gt = read_trajectory(&a.gt, a.gt_format.map(Format::from), a.gt_times.as_deref())?;
    if gt.stamps_s.is_none() {
        bail!(
            "{}: the ground truth needs timestamps (give --gt-times for KITTI poses)",
            a.gt.display()
        );
    }
    let mut ms = Vec::new();
    for p in &a.measurements {
        ms.extend(read_measurements(p)?);
    }
    let cameras: Vec<CameraMeta> = match &a.rig {
        Some(path) => {
            let rig = Rig::from_toml(
                &std::fs::read_to_string(path)
                    .with_context(|| format!("reading {}", path.display()))?,
            )
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
            rig.cameras
                .iter()
                .enumerate()
                .map(|(i, c)| CameraMeta::new(&c.name, i as u16, &c.t_body_cam(), c.rate_hz))
                .collect()
        }
        None => camera_stats(&ms)
            .iter()
            .enumerate()
            .map(|(i, s)| {
                CameraMeta::new(
                    &s.camera,
                    i as u16,
                    &aftvo_core::Pose::identity(),
                    s.mean_rate_hz,
                )
            })
            .collect(),
    };
    let name = a.name.clone().unwrap_or_else(|| {
        a.gt.file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "sequence".into())
    });
    let entry = SequenceEntry {
        name: name.clone(),
        split: a.split.parse().map_err(anyhow::Error::msg)?,
        condition: a.condition.parse().map_err(anyhow::Error::msg)?,
    };
    let n = ms.len();
    assemble_sequence(&a.out, entry, cameras, &gt, ms)?;
    eprintln!(
        "added sequence {name} ({n} measurements) to {}",
        a.out.display()
    );
    Ok(())
}

/// `aftvo measurements …`.
pub fn measurements(c: &MeasurementsCommand) -> Result<()> {
    match c {
        MeasurementsCommand::FromTrajectory(a) => {
            let traj = read_trajectory(&a.traj, a.format.map(Format::from), a.times.as_deref())?;
            let ms = measurements_from_trajectory(
                &traj,
                &FromTrajectory {
                    camera: a.camera.clone(),
                    every: a.every,
                    phase: a.phase,
                    sigma_trans_m: a.sigma_trans,
                    sigma_rot_rad: a.sigma_rot,
                    from_s: a.from,
                    to_s: a.to,
                },
            )?;
            write_measurements(&a.out, &ms)?;
            eprintln!(
                "wrote {} measurements of {} to {}",
                ms.len(),
                a.camera,
                a.out.display()
            );
        }
        MeasurementsCommand::Merge(a) => {
            let mut all = Vec::new();
            for p in &a.inputs {
                all.extend(read_measurements(p)?);
            }
            sort_measurements(&mut all);
            write_measurements(&a.out, &all)?;
            eprintln!("wrote {} measurements to {}", all.len(), a.out.display());
        }
    }
    Ok(())
}
