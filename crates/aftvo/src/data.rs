//! `aftvo synth`, `aftvo dataset …` and `aftvo measurements …`: making, inspecting and
//! assembling datasets of asynchronous Measurements.

use crate::args::{
    AssembleArgs, DatasetCommand, ExportFrame, ExportGtArgs, ImportCommand, ImportKittiArgs,
    ImportNuscenesArgs, InfoArgs, MeasurementsCommand, SynthArgs, TwoSourcesArgs,
};
use aftvo_core::dataset::{
    CameraMeta, CameraStats, Dataset, SequenceEntry, assemble_sequence, camera_stats, frame_stats,
    identity_cameras, pose_from_array, stats_table,
};
use aftvo_core::formats::{Format, read_trajectory};
use aftvo_core::measurement::{
    FromTrajectory, measurements_from_trajectory, read_measurements, sort_measurements,
    write_measurements,
};
use aftvo_data::nuscenes::{NuscenesOptions, OfficialSplit, SceneSelection};
use aftvo_data::{ImportSummary, ImportedSequence};
use aftvo_experiment::progress::bar;
use aftvo_sim::rig::Rig;
use aftvo_sim::synth::{SimConfig, SynthOptions, generate, read_replay};
use anyhow::{Context, Result, bail};
use std::time::Instant;

/// `aftvo synth`.
pub fn synth(a: &SynthArgs) -> Result<()> {
    let config = SimConfig::load(a.preset.into(), a.config.as_deref())?;
    if a.print_config {
        print!("{}", config.to_toml());
        return Ok(());
    }
    let Some(out) = &a.out else {
        bail!("--out is required")
    };
    let replay = match &a.trajectory {
        Some(path) => Some(read_replay(
            path,
            a.format.map(Format::from),
            a.times.as_deref(),
        )?),
        None => None,
    };
    let opts = SynthOptions {
        config,
        gt_rate_hz: a.gt_rate,
        replay,
        images: a.images.then_some(a.image_size),
        depth: a.depth,
        ..SynthOptions::new(a.preset.into(), a.sequences, a.seconds, a.seed)
    }
    .with_conditions(&a.conditions)?
    .with_split(&a.split)?;
    let b = bar(a.sequences, "synth");
    let start = Instant::now();
    let summary = generate(&opts, out, &|| b.inc(1))?;
    b.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    eprintln!(
        "wrote {} sequences, {} measurements in {:.2} s ({:.0} measurements/s) to {}",
        summary.sequences,
        summary.measurements,
        secs,
        summary.measurements as f64 / secs,
        out.display()
    );
    if a.images {
        eprintln!(
            "rendered {} images of {} ({:.1} KiB per frame, {:.0} frames/s with measurements and writing)",
            summary.images,
            a.image_size,
            summary.image_bytes as f64 / summary.images.max(1) as f64 / 1024.0,
            summary.images as f64 / secs
        );
    }
    if let Some(sheet) = &a.contact_sheet {
        let n = aftvo_sim::synth::write_contact_sheet(out, sheet)?;
        eprintln!("wrote {} ({n} conditions × every camera)", sheet.display());
    }
    Ok(())
}

/// `aftvo dataset …`.
pub fn dataset(c: &DatasetCommand) -> Result<()> {
    match c {
        DatasetCommand::Info(a) => info(a),
        DatasetCommand::Import(ImportCommand::Kitti(a)) => import_kitti(a),
        DatasetCommand::Import(ImportCommand::Nuscenes(a)) => import_nuscenes(a),
        DatasetCommand::Export(a) => export(a),
        DatasetCommand::Assemble(a) => assemble(a),
        DatasetCommand::TwoSources(a) => two_sources(a),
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
        let mpath = ds.dir.join(&e.name).join("measurements.jsonl");
        let ms = if mpath.exists() {
            read_measurements(&mpath)?
        } else {
            Vec::new()
        };
        let stats = camera_stats(&ms);
        let frames = frames_stats(&ds, &e.name)?;
        if a.json {
            let meta = ds.meta(&e.name)?;
            json.push(serde_json::json!({
                "name": e.name, "split": e.split, "condition": e.condition,
                "measurements": ms.len(), "cameras": stats, "frames": frames,
                "gt_poses": ds.ground_truth(&e.name).map(|g| g.len()).unwrap_or(0),
                "source": meta.extra,
                "intrinsics": meta.cameras.iter()
                    .map(|c| (c.name.clone(), serde_json::json!(c.intrinsics)))
                    .collect::<serde_json::Map<_, _>>(),
            }));
            continue;
        }
        let gt = match ds.ground_truth(&e.name) {
            Ok(g) => format!("{} ground-truth poses", g.len()),
            Err(_) => "no ground truth".into(),
        };
        println!(
            "\n{} ({}, {}): {} measurements, {gt}",
            e.name,
            e.split.name(),
            e.condition.name(),
            ms.len()
        );
        if !stats.is_empty() {
            print!("{}", stats_table(&stats));
        }
        if !frames.is_empty() {
            println!("  frames:");
            print!("{}", stats_table(&frames));
        }
    }
    if a.json {
        println!("{}", serde_json::to_string(&json)?);
    }
    Ok(())
}

/// Timing statistics of each frame index of a sequence (cameras, then other sensors).
fn frames_stats(ds: &Dataset, name: &str) -> Result<Vec<CameraStats>> {
    let mut all = Vec::new();
    for channel in ds.frame_channels(name)? {
        let frames = ds.frames(name, &channel)?;
        all.push((channel, frames));
    }
    let t_first = all
        .iter()
        .filter_map(|(_, f)| f.first().map(|f| f.t))
        .min()
        .unwrap_or(0);
    Ok(all
        .into_iter()
        .map(|(channel, frames)| {
            let t: Vec<i64> = frames.iter().map(|f| f.t).collect();
            let keys = frames.iter().filter(|f| f.key_frame).count();
            CameraStats {
                key_frames: (keys > 0).then_some(keys),
                ..frame_stats(&channel, &t, t_first)
            }
        })
        .collect())
}

/// Writes an import, reports it.
fn finish_import(
    out: &std::path::Path,
    preset: &str,
    seqs: &[ImportedSequence],
    summary: &ImportSummary,
    json: bool,
) -> Result<()> {
    aftvo_data::write_dataset(out, &summary.root, preset, seqs, summary)?;
    if json {
        println!("{}", serde_json::to_string_pretty(summary)?);
    }
    let frames: usize = summary
        .sequences
        .iter()
        .flat_map(|s| s.frames.values())
        .sum();
    eprintln!(
        "imported {} sequences ({} frames{}) from {} in {:.2} s to {} (images referenced, not copied)",
        seqs.len(),
        frames,
        if summary.images_checked {
            ", every file checked"
        } else {
            ", files not checked"
        },
        summary.root.display(),
        summary.seconds,
        out.display()
    );
    Ok(())
}

fn canonical_root(root: &std::path::Path) -> Result<std::path::PathBuf> {
    std::fs::canonicalize(root)
        .with_context(|| format!("{}: the dataset folder (--root)", root.display()))
}

fn import_kitti(a: &ImportKittiArgs) -> Result<()> {
    let o = aftvo_data::kitti::KittiOptions {
        cameras: a.cameras.clone(),
        split: a.split,
        check_images: !a.no_image_check,
        ..aftvo_data::kitti::KittiOptions::new(&canonical_root(&a.root)?, &a.sequences)
    };
    let b = bar(a.sequences.len(), "import");
    let (seqs, summary) = aftvo_data::kitti::import_kitti(&o, &|| b.inc(1))?;
    b.finish_and_clear();
    finish_import(&a.out, "kitti-import", &seqs, &summary, a.json)
}

fn import_nuscenes(a: &ImportNuscenesArgs) -> Result<()> {
    let scenes = match (&a.split, a.scenes.is_empty()) {
        (Some(s), _) => SceneSelection::Split(OfficialSplit::parse(s)?),
        (None, false) => SceneSelection::Names(a.scenes.clone()),
        (None, true) => SceneSelection::All,
    };
    let o = NuscenesOptions {
        scenes,
        cameras: a.cameras.clone(),
        as_split: a.as_split,
        check_images: !a.no_image_check,
        ..NuscenesOptions::new(&canonical_root(&a.root)?, &a.version)
    };
    let b = indicatif::ProgressBar::new_spinner();
    b.set_message("reading tables");
    let (seqs, summary) = aftvo_data::nuscenes::import_nuscenes(&o, &|what| {
        b.set_message(format!("read {what}"));
        b.tick();
    })?;
    b.finish_and_clear();
    finish_import(&a.out, "nuscenes-import", &seqs, &summary, a.json)
}

/// `aftvo dataset export`.
fn export(a: &ExportGtArgs) -> Result<()> {
    use aftvo_core::Trajectory;
    let ds = Dataset::open(&a.data)?;
    let meta = ds.meta(&a.sequence)?;
    let gt = ds.ground_truth(&a.sequence)?;
    let source = match a.frame {
        ExportFrame::Body => None,
        ExportFrame::Source => Some(match &meta.source_frames {
            Some(s) => (
                pose_from_array(&s.t_source_world),
                pose_from_array(&s.t_body_source),
            ),
            None => (aftvo_core::Pose::identity(), aftvo_core::Pose::identity()),
        }),
    };
    let mut out = match &a.camera {
        None => {
            let mut t = gt.clone();
            if let Some((w, b)) = &source {
                t.poses = t.poses.iter().map(|p| w.compose(p).compose(b)).collect();
            }
            t
        }
        Some(cam) => {
            let c = meta.camera(cam)?.pose();
            let index = ds
                .dir
                .join(&a.sequence)
                .join("frames")
                .join(format!("{cam}.jsonl"));
            let frames: Vec<aftvo_core::dataset::Frame> = if index.exists() {
                ds.frames(&a.sequence, cam)?
            } else {
                // No images (a simulated or assembled dataset): the camera's frame times are
                // those of its measurements.
                let mut t: Vec<i64> =
                    read_measurements(&ds.dir.join(&a.sequence).join("measurements.jsonl"))?
                        .iter()
                        .filter(|m| &m.camera == cam)
                        .flat_map(|m| [m.t_prev, m.t])
                        .collect();
                t.sort_unstable();
                t.dedup();
                t.into_iter()
                    .map(|t| aftvo_core::dataset::Frame {
                        t,
                        image: String::new(),
                        key_frame: false,
                    })
                    .collect()
            };
            let (mut stamps, mut poses) = (Vec::new(), Vec::new());
            let mut outside = 0;
            // A frame at a ground-truth stamp (to the µs) takes that pose as it is; others are
            // interpolated.
            let gt_us = gt.stamps_us().unwrap_or_default();
            for f in &frames {
                let t = f.t as f64 / 1e6;
                let exact = gt_us.binary_search(&f.t).ok().map(|i| gt.poses[i]);
                match exact.or_else(|| gt.pose_at(t)) {
                    Some(p) => {
                        let p = p.compose(&c);
                        poses.push(source.as_ref().map_or(p, |(w, _)| w.compose(&p)));
                        stamps.push(t);
                    }
                    None => outside += 1,
                }
            }
            if outside > 0 {
                eprintln!(
                    "warning: {outside} of {} {cam} frames are outside the ground truth's time span and were left out",
                    frames.len()
                );
            }
            Trajectory::from_stamped(format!("{}/{cam}", a.sequence), stamps, poses)
        }
    };
    out.name = a.sequence.clone();
    let format = match a.format {
        Some(f) => Format::from(f),
        None => match a.out.extension().and_then(|e| e.to_str()) {
            Some("txt" | "kitti") => Format::Kitti,
            Some("csv") => Format::Euroc,
            _ => Format::Tum,
        },
    };
    if a.out.as_os_str() == "-" {
        let text = match format {
            Format::Tum => aftvo_core::formats::write_tum(&out)?,
            Format::Kitti => aftvo_core::formats::write_kitti(&out),
            Format::Euroc => aftvo_core::formats::write_euroc(&out)?,
        };
        print!("{text}");
    } else {
        aftvo_core::formats::write_trajectory(&a.out, &out, format)?;
        eprintln!(
            "wrote {} poses ({format}) to {}",
            out.len(),
            a.out.display()
        );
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
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            Rig::from_toml(&text)
                .with_context(|| path.display().to_string())?
                .camera_metas()
        }
        None => identity_cameras(&ms),
    };
    let name = a.name.clone().unwrap_or_else(|| {
        a.gt.file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "sequence".into())
    });
    let entry = SequenceEntry {
        name: name.clone(),
        split: a.split,
        condition: a.condition,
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

/// `aftvo dataset two-sources`.
fn two_sources(a: &TwoSourcesArgs) -> Result<()> {
    use aftvo_experiment::sources::{TwoSources, build};
    let gt = read_trajectory(&a.gt, None, a.times.as_deref())?;
    let vo = read_trajectory(&a.vo, None, a.times.as_deref())?;
    let o = TwoSources {
        noise_factor: a.noise_factor,
        offset_s: a.offset,
        val_from: a.val_from,
        test_from: a.test_from,
        seed: a.seed,
        ..TwoSources::default()
    };
    let built = build(&gt, &vo, &o, &a.out)?;
    eprintln!(
        "wrote {} (sequences train, val, test): {} = the VO (per-frame error {:.4} m, {:.5} rad on the \
         training part), {} = the ground truth {} s later with {}× that noise; both report {} m / {} rad",
        a.out.display(),
        o.name_a,
        built.a_error.0,
        built.a_error.1,
        o.name_b,
        o.offset_s,
        o.noise_factor,
        o.sigma_trans_m,
        o.sigma_rot_rad
    );
    Ok(())
}
