//! The rendered world: byte-identical frames for a seed (sequential or parallel, run twice),
//! conditions that change the pixels by stated measures, glare tied to the measurement model's
//! failure bursts, and frame indexes that follow each camera's timing model.

use aftvo_core::dataset::Dataset;
use aftvo_sim::model::{Condition, MeasurementConfig};
use aftvo_sim::render::{FrameJob, Image, ImageOptions, Scene, decode_png, render_frame};
use aftvo_sim::rig::{RateChange, Rig};
use aftvo_sim::rng::Rng;
use aftvo_sim::sequence::{Sequence, simulate};
use aftvo_sim::synth::{Preset, SynthOptions, generate};
use aftvo_sim::world::{DrivingConfig, procedural};
use rayon::prelude::*;

fn sequence(
    cond: Condition,
    seed: u64,
    seconds: f64,
    model: &MeasurementConfig,
) -> (Sequence, Rig) {
    let rig = Rig::nuscenes();
    let mut rng = Rng::new(seed);
    let truth = procedural(
        &DrivingConfig::default(),
        seconds,
        1_532_402_927_000_000,
        &mut rng,
    );
    (simulate(truth, &rig, model, cond, &mut rng), rig)
}

fn jobs(seq: &Sequence) -> Vec<FrameJob> {
    aftvo_sim::render::frame_jobs(seq)
}

/// Mean luma (0–255) of an image.
fn luma(img: &Image) -> f64 {
    img.rgb
        .chunks(3)
        .map(|p| 0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64)
        .sum::<f64>()
        / (img.rgb.len() / 3) as f64
}

/// Mean absolute difference between horizontally adjacent pixels (0–255): texture plus noise.
fn roughness(img: &Image) -> f64 {
    let w = img.width as usize;
    let mut s = 0.0;
    let mut n = 0.0;
    for row in img.rgb.chunks(w * 3) {
        for x in 1..w {
            for c in 0..3 {
                s += (row[x * 3 + c] as f64 - row[(x - 1) * 3 + c] as f64).abs();
                n += 1.0;
            }
        }
    }
    s / n
}

fn walk(d: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut v = Vec::new();
    for e in std::fs::read_dir(d).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            v.extend(walk(&p));
        } else {
            v.push(p);
        }
    }
    v
}

#[test]
fn same_seed_same_bytes_in_parallel_and_in_sequence() {
    let (seq, rig) = sequence(Condition::Rain, 3, 2.0, &MeasurementConfig::default());
    let scene = Scene::new(&seq.truth, 9);
    let size = ImageOptions::default();
    let js = jobs(&seq);
    let render = |j: &FrameJob, scene: &Scene| {
        render_frame(scene, &seq, &rig, Condition::Rain, 4, size, *j)
            .map(|(img, _)| img)
            .unwrap()
            .rgb
    };
    let one: Vec<Vec<u8>> = js.iter().map(|j| render(j, &scene)).collect();
    let par: Vec<Vec<u8>> = js.par_iter().map(|j| render(j, &scene)).collect();
    assert!(one == par, "parallel rendering changed bytes");
    // A scene built again from the same seed is the same world; another seed another one.
    assert_eq!(render(&js[7], &Scene::new(&seq.truth, 9)), one[7]);
    assert_ne!(render(&js[7], &Scene::new(&seq.truth, 10)), one[7]);

    // Whole datasets: two runs give identical files.
    let dirs = [tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap()];
    for d in &dirs {
        let mut o = SynthOptions::new(Preset::Nuscenes, 2, 2.0, 5);
        o.images = Some(size);
        let s = generate(&o, d.path(), &|| {}).unwrap();
        assert!(s.images > 100, "{}", s.images);
    }
    let files = |d: &std::path::Path| {
        let mut v: Vec<(String, Vec<u8>)> = walk(d)
            .into_iter()
            .map(|p| {
                (
                    p.strip_prefix(d).unwrap().display().to_string(),
                    std::fs::read(&p).unwrap(),
                )
            })
            .collect();
        v.sort();
        v
    };
    let (a, b) = (files(dirs[0].path()), files(dirs[1].path()));
    assert!(a.iter().filter(|f| f.0.ends_with(".png")).count() > 100);
    assert!(a == b, "two runs with the same seed differ");
}

#[test]
fn night_is_darker_and_noisier_rain_is_flatter() {
    // The same drive and poses under each condition, no failure bursts.
    let model = MeasurementConfig {
        failures_per_minute: [0.0; 3],
        ..MeasurementConfig::default()
    };
    let (seq, rig) = sequence(Condition::Daylight, 8, 3.0, &model);
    let scene = Scene::new(&seq.truth, 2);
    let size = ImageOptions::default();
    let picks: Vec<FrameJob> = jobs(&seq).into_iter().step_by(17).collect();
    let mut stats = Vec::new();
    for cond in Condition::ALL {
        let (mut l, mut r, mut noise) = (0.0, 0.0, 0.0);
        for j in &picks {
            let (a, _) = render_frame(&scene, &seq, &rig, cond, 1, size, *j).unwrap();
            // The same frame with another seed of the frame's randomness: sensor noise (and rain
            // streaks) differ, the world does not.
            let (b, _) = render_frame(&scene, &seq, &rig, cond, 2, size, *j).unwrap();
            l += luma(&a);
            r += roughness(&a);
            let d2: f64 = a
                .rgb
                .iter()
                .zip(&b.rgb)
                .map(|(x, y)| (*x as f64 - *y as f64).powi(2))
                .sum::<f64>()
                / a.rgb.len() as f64;
            noise += (d2 / 2.0).sqrt();
        }
        let n = picks.len() as f64;
        stats.push((cond, l / n, r / n, noise / n));
    }
    for s in &stats {
        eprintln!(
            "{:>8}: mean luma {:6.1}, roughness {:5.2}, frame-to-frame noise σ {:5.2} (of 255)",
            s.0.name(),
            s.1,
            s.2,
            s.3
        );
    }
    let (day, rain, night) = (stats[0], stats[1], stats[2]);
    assert!(
        night.1 < 0.35 * day.1,
        "night is darker: {} vs {}",
        night.1,
        day.1
    );
    assert!(
        night.3 > 3.0 * day.3 && night.3 > 4.0,
        "night is noisier: σ {} vs {}",
        night.3,
        day.3
    );
    assert!(
        rain.2 < day.2,
        "rain is blurred and flatter: {} vs {}",
        rain.2,
        day.2
    );
}

#[test]
fn glare_bursts_follow_the_measurement_models_failures() {
    let model = MeasurementConfig {
        failures_per_minute: [40.0; 3],
        failure_duration_s: 0.5,
        ..MeasurementConfig::default()
    };
    let (seq, rig) = sequence(Condition::Daylight, 21, 8.0, &model);
    let scene = Scene::new(&seq.truth, 4);
    let size = ImageOptions::default();
    let (mut inside, mut outside) = (Vec::new(), Vec::new());
    for j in jobs(&seq).into_iter().step_by(3) {
        let c = &seq.cameras[j.camera];
        let burst = c.failures.iter().any(|&(a, b)| (a..=b).contains(&j.t));
        let l = luma(
            &render_frame(&scene, &seq, &rig, Condition::Daylight, 1, size, j)
                .unwrap()
                .0,
        );
        if burst {
            inside.push(l)
        } else {
            outside.push(l)
        }
    }
    assert!(!inside.is_empty() && !outside.is_empty());
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    assert!(
        mean(&inside) > 1.3 * mean(&outside),
        "glare frames {} vs others {}",
        mean(&inside),
        mean(&outside)
    );
}

#[test]
fn frame_indexes_follow_each_cameras_timing_model() {
    let dir = tempfile::tempdir().unwrap();
    let mut o = SynthOptions::new(Preset::Nuscenes, 1, 4.0, 12);
    o.images = Some(ImageOptions {
        width: 64,
        height: 36,
    });
    o.config.cameras[1].drop_probability = 0.3;
    o.config.cameras[2].rate_changes = vec![RateChange {
        at_s: 2.0,
        rate_hz: 6.0,
    }];
    o.depth = true;
    generate(&o, dir.path(), &|| {}).unwrap();
    let ds = Dataset::open(dir.path()).unwrap();
    let meta = ds.meta("seq_0000").unwrap();
    let ms =
        aftvo_core::measurement::read_measurements(&dir.path().join("seq_0000/measurements.jsonl"))
            .unwrap();
    for (ci, cam) in meta.cameras.iter().enumerate() {
        let frames = ds.frames("seq_0000", &cam.name).unwrap();
        let k = cam.intrinsics.expect("intrinsics");
        assert_eq!((k.width, k.height), (64, 36));
        let t: Vec<i64> = frames.iter().map(|f| f.t).collect();
        // Every measurement's frames are frames of the index: one timing model for both.
        let mine: Vec<_> = ms.iter().filter(|m| m.camera == cam.name).collect();
        assert_eq!(mine.len() + 1, t.len(), "{}", cam.name);
        for m in mine {
            assert!(t.binary_search(&m.t_prev).is_ok() && t.binary_search(&m.t).is_ok());
        }
        for f in &frames {
            let png = ds.image_root().join(&f.image);
            let img = decode_png(&std::fs::read(&png).unwrap()).unwrap();
            assert_eq!((img.width, img.height), (64, 36));
            // --depth: the frame's distances beside it, finite below the horizon.
            let number = png.file_stem().unwrap().to_str().unwrap();
            let d = std::fs::read(
                dir.path()
                    .join("seq_0000/depth")
                    .join(&cam.name)
                    .join(format!("{number}.f32")),
            )
            .unwrap();
            assert_eq!(d.len(), 64 * 36 * 4);
            let bottom = f32::from_le_bytes(d[d.len() - 4..].try_into().unwrap());
            assert!(
                bottom.is_finite() && bottom > 0.5 && bottom < 20.0,
                "{bottom}"
            );
        }
        let gaps: Vec<i64> = t.windows(2).map(|w| w[1] - w[0]).collect();
        match ci {
            1 => assert!(gaps.iter().any(|&g| g > 150_000), "drops leave gaps"),
            2 => {
                let (before, after): (Vec<&[i64]>, Vec<&[i64]>) =
                    t.windows(2).partition(|w| (w[0] - t[0]) < 1_900_000);
                let mean = |v: &[&[i64]]| {
                    v.iter().map(|w| (w[1] - w[0]) as f64).sum::<f64>() / v.len() as f64
                };
                assert!(
                    (mean(&before) - 83_333.0).abs() < 5_000.0
                        && (mean(&after) - 166_667.0).abs() < 10_000.0,
                    "{} {}",
                    mean(&before),
                    mean(&after)
                );
            }
            _ => {}
        }
    }
}
