//! Import speed and memory on a generated table set the size of nuScenes trainval: 850 scenes
//! of 20 s, six cameras at 12 Hz, the lidar at 20 Hz and five radars at 13 Hz (≈ 2.7 M
//! sample_data and ego_pose records, ≈ 1.9 GB of JSON, pretty-printed as nuScenes ships it).
//!
//!     cargo bench -p aftvo-data --bench import_nuscenes [-- --scenes 850 | --quick]
//!
//! Prints the table sizes, the import's wall time and its peak resident memory (VmHWM, reset
//! after generation), beside the size of the two large tables.

use aftvo_data::nuscenes::{NuscenesOptions, import_nuscenes};
use std::fmt::Write as _;
use std::io::Write;
use std::path::Path;
use std::time::Instant;

use aftvo_data::nuscenes::CAMERAS as CAMS;
const RADARS: [&str; 5] = [
    "RADAR_FRONT",
    "RADAR_FRONT_LEFT",
    "RADAR_FRONT_RIGHT",
    "RADAR_BACK_LEFT",
    "RADAR_BACK_RIGHT",
];

fn tok(kind: u32, a: u64) -> String {
    format!("{kind:08x}{a:024x}")
}

fn vm_hwm_mib() -> f64 {
    let s = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    s.lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

struct Writer {
    f: std::io::BufWriter<std::fs::File>,
    first: bool,
}

impl Writer {
    fn new(p: &Path) -> Writer {
        let mut f = std::io::BufWriter::with_capacity(1 << 20, std::fs::File::create(p).unwrap());
        f.write_all(b"[\n").unwrap();
        Writer { f, first: true }
    }
    fn rec(&mut self, body: &str) {
        if !self.first {
            self.f.write_all(b",\n").unwrap();
        }
        self.first = false;
        self.f.write_all(b"{\n").unwrap();
        self.f.write_all(body.as_bytes()).unwrap();
        self.f.write_all(b"\n}").unwrap();
    }
    fn end(mut self) {
        self.f.write_all(b"\n]\n").unwrap();
        self.f.flush().unwrap();
    }
}

fn generate(root: &Path, scenes: u64) {
    let v = root.join("v1.0-trainval");
    std::fs::create_dir_all(&v).unwrap();
    let channels: Vec<(&str, &str, f64)> = CAMS
        .iter()
        .map(|c| (*c, "camera", 12.0))
        .chain([("LIDAR_TOP", "lidar", 20.0)])
        .chain(RADARS.iter().map(|r| (*r, "radar", 13.0)))
        .collect();
    let mut w = Writer::new(&v.join("sensor.json"));
    for (i, (ch, m, _)) in channels.iter().enumerate() {
        w.rec(&format!(
            "\"token\": \"{}\",\n\"channel\": \"{ch}\",\n\"modality\": \"{m}\"",
            tok(1, i as u64)
        ));
    }
    w.end();
    let mut logs = Writer::new(&v.join("log.json"));
    let mut cal = Writer::new(&v.join("calibrated_sensor.json"));
    let mut sc = Writer::new(&v.join("scene.json"));
    let mut sa = Writer::new(&v.join("sample.json"));
    let mut sd = Writer::new(&v.join("sample_data.json"));
    let mut ep = Writer::new(&v.join("ego_pose.json"));
    let mut n_sd: u64 = 0;
    let mut n_sample: u64 = 0;
    for s in 0..scenes {
        let t0: i64 = 1_533_000_000_000_000 + s as i64 * 100_000_000;
        logs.rec(&format!("\"token\": \"{}\",\n\"logfile\": \"n015-log-{s}\",\n\"vehicle\": \"n015\",\n\"date_captured\": \"2018-07-24\",\n\"location\": \"singapore-onenorth\"", tok(2, s)));
        for (i, (_, m, _)) in channels.iter().enumerate() {
            let k = if *m == "camera" {
                "[[1266.4, 0.0, 816.3], [0.0, 1266.4, 491.5], [0.0, 0.0, 1.0]]"
            } else {
                "[]"
            };
            cal.rec(&format!("\"token\": \"{}\",\n\"sensor_token\": \"{}\",\n\"translation\": [1.70079118954, 0.0159456324149, 1.51095763913],\n\"rotation\": [0.4998015430569128, -0.5030316162024876, 0.4997798114386805, -0.49737083824542755],\n\"camera_intrinsic\": {k}", tok(3, s * 16 + i as u64), tok(1, i as u64)));
        }
        let n_samples = 40u64;
        let sample_tok = |j: u64| tok(4, s * 64 + j);
        sc.rec(&format!("\"token\": \"{}\",\n\"log_token\": \"{}\",\n\"nbr_samples\": {n_samples},\n\"first_sample_token\": \"{}\",\n\"last_sample_token\": \"{}\",\n\"name\": \"scene-{:04}\",\n\"description\": \"Night, rain, parking lot\"", tok(5, s), tok(2, s), sample_tok(0), sample_tok(n_samples - 1), s + 1));
        for j in 0..n_samples {
            let prev = if j == 0 {
                String::new()
            } else {
                sample_tok(j - 1)
            };
            let next = if j + 1 == n_samples {
                String::new()
            } else {
                sample_tok(j + 1)
            };
            sa.rec(&format!("\"token\": \"{}\",\n\"timestamp\": {},\n\"prev\": \"{prev}\",\n\"next\": \"{next}\",\n\"scene_token\": \"{}\"", sample_tok(j), t0 + j as i64 * 500_000, tok(5, s)));
            n_sample += 1;
        }
        for (i, (ch, m, hz)) in channels.iter().enumerate() {
            let n = (19.5 * hz) as u64 + 1;
            let id = |f: u64| tok(6, (s * 16 + i as u64) * 1024 + f);
            let mut body = String::with_capacity(600);
            for f in 0..n {
                let t = t0 + (f as f64 * 1e6 / hz) as i64 + i as i64 * 1000;
                let sample = ((t - t0) as u64 / 500_000).min(n_samples - 1);
                let key = f == 0 || (t - t0) % 500_000 < 1000;
                let (prev, next) = (
                    if f == 0 { String::new() } else { id(f - 1) },
                    if f + 1 == n { String::new() } else { id(f + 1) },
                );
                let (dir, ext, w, h) = match *m {
                    "camera" => (if key { "samples" } else { "sweeps" }, "jpg", 1600, 900),
                    "lidar" => (if key { "samples" } else { "sweeps" }, "pcd.bin", 0, 0),
                    _ => (if key { "samples" } else { "sweeps" }, "pcd", 0, 0),
                };
                body.clear();
                let _ = write!(
                    body,
                    "\"token\": \"{}\",\n\"sample_token\": \"{}\",\n\"ego_pose_token\": \"{}\",\n\"calibrated_sensor_token\": \"{}\",\n\"timestamp\": {t},\n\"fileformat\": \"{}\",\n\"is_key_frame\": {key},\n\"height\": {h},\n\"width\": {w},\n\"filename\": \"{dir}/{ch}/n015-2018-07-24-11-22-45+0800__{ch}__{t}.{ext}\",\n\"prev\": \"{prev}\",\n\"next\": \"{next}\"",
                    id(f),
                    sample_tok(sample),
                    id(f),
                    tok(3, s * 16 + i as u64),
                    ext.split('.').next().unwrap()
                );
                sd.rec(&body);
                let x = (t - t0) as f64 * 1e-5;
                body.clear();
                let _ = write!(
                    body,
                    "\"token\": \"{}\",\n\"timestamp\": {t},\n\"rotation\": [0.5720320396729045, -0.0016977771610471074, 0.011798001930183783, -0.8201446642457809],\n\"translation\": [{x}, 1216.9532, 0.0]",
                    id(f)
                );
                ep.rec(&body);
                n_sd += 1;
            }
        }
    }
    for w in [logs, cal, sc, sa, sd, ep] {
        w.end();
    }
    eprintln!(
        "generated {scenes} scenes, {n_sample} samples, {n_sd} sample_data and ego_pose records"
    );
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let mut scenes: u64 = 850;
    if args.iter().any(|a| a == "--quick") {
        scenes = 85;
    }
    if let Some(i) = args.iter().position(|a| a == "--scenes") {
        scenes = args
            .get(i + 1)
            .and_then(|v| v.parse().ok())
            .expect("--scenes N");
    }
    let tmp = std::env::temp_dir().join(format!("aftvo-bench-nuscenes-{scenes}"));
    if !tmp.join("v1.0-trainval/ego_pose.json").exists() {
        let t = Instant::now();
        generate(&tmp, scenes);
        eprintln!("generation took {:.1} s", t.elapsed().as_secs_f64());
    }
    let size = |t: &str| {
        std::fs::metadata(tmp.join("v1.0-trainval").join(t)).map_or(0, |m| m.len()) as f64
            / (1 << 20) as f64
    };
    let (sd, ep) = (size("sample_data.json"), size("ego_pose.json"));
    // Reset the peak-memory mark so it measures the import alone.
    let _ = std::fs::write("/proc/self/clear_refs", "5");
    let before = vm_hwm_mib();
    let mut o = NuscenesOptions::new(&tmp, "v1.0-trainval");
    o.check_images = false;
    let t = Instant::now();
    let (seqs, summary) = import_nuscenes(&o, &|what| {
        if what != "scene" {
            eprintln!("  {:>6.2} s  {what} done", t.elapsed().as_secs_f64());
        }
    })
    .expect("import");
    let secs = t.elapsed().as_secs_f64();
    let peak = vm_hwm_mib();
    let frames: usize = seqs.iter().flat_map(|s| &s.frames).map(|f| f.1.len()).sum();
    let out = tmp.join("out");
    let _ = std::fs::remove_dir_all(&out);
    let t = Instant::now();
    aftvo_data::write_dataset(&out, &tmp, "nuscenes-import", &seqs, &summary).expect("write");
    let write_s = t.elapsed().as_secs_f64();
    println!(
        "nuScenes import, {scenes} scenes (generated trainval-size tables in {})",
        tmp.display()
    );
    println!(
        "  sample_data.json        {sd:>9.0} MiB, {} records",
        summary.tables["sample_data"]
    );
    println!(
        "  ego_pose.json           {ep:>9.0} MiB, {} records",
        summary.tables["ego_pose"]
    );
    println!(
        "  import (read + build)   {secs:>9.2} s   ({:.0} MiB/s of the two large tables)",
        (sd + ep) / secs
    );
    println!(
        "  write dataset           {write_s:>9.2} s   ({frames} frames in {} sequences)",
        seqs.len()
    );
    println!(
        "  peak RSS during import  {peak:>9.0} MiB  (before {before:.0} MiB; {:.2} × sample_data.json, {:.2} × both tables)",
        peak / sd,
        peak / (sd + ep)
    );
    if !args.iter().any(|a| a == "--keep") {
        let _ = std::fs::remove_dir_all(&tmp);
    }
}
