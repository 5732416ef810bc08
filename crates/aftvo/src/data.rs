//! `aftvo synth`, `aftvo dataset …` and `aftvo measurements …`: making, inspecting and
//! assembling datasets of asynchronous Measurements.

use crate::args::{
    AssembleArgs, DatasetCommand, InfoArgs, MeasurementsCommand, SynthArgs, TwoSourcesArgs,
};
use aftvo_core::dataset::{
    CameraMeta, Dataset, SequenceEntry, assemble_sequence, camera_stats, identity_cameras,
    stats_table,
};
use aftvo_core::formats::{Format, read_trajectory};
use aftvo_core::measurement::{
    FromTrajectory, measurements_from_trajectory, read_measurements, sort_measurements,
    write_measurements,
};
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
    Ok(())
}

/// `aftvo dataset …`.
pub fn dataset(c: &DatasetCommand) -> Result<()> {
    match c {
        DatasetCommand::Info(a) => info(a),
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
        print!("{}", stats_table(&stats));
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
