//! Fuzzing every reader of aftvo-core with proptest: arbitrary bytes, and valid files with
//! random byte edits (insertions, deletions, replacements, truncation), which reach far deeper
//! into a parser than random bytes do. No input may panic; every error must name the file.
//!
//! Cases per reader: `AFTVO_FUZZ_CASES` (default 256; CI runs the default, `docs/reliability.md`
//! gives a longer run).

use aftvo_core::dataset::Dataset;
use aftvo_core::formats::{Format, parse_euroc, parse_kitti, parse_times, parse_tum};
use aftvo_core::measurement::{Reorder, parse_measurements};
use proptest::prelude::*;
use std::path::Path;

fn cases() -> u32 {
    std::env::var("AFTVO_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(256)
}

fn config() -> ProptestConfig {
    ProptestConfig {
        cases: cases(),
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

/// One edit of a byte string: (kind, position, byte).
fn edits() -> impl Strategy<Value = Vec<(u8, usize, u8)>> {
    prop::collection::vec((0u8..5, any::<usize>(), any::<u8>()), 0..12)
}

/// Applies edits: 0 replace, 1 insert, 2 delete, 3 truncate, 4 insert a "special" token.
fn mutate(seed: &[u8], ops: &[(u8, usize, u8)]) -> Vec<u8> {
    const TOKENS: [&[u8]; 10] = [
        b"nan",
        b"inf",
        b"-1e308",
        b"1e999",
        b"\n",
        b",",
        b"\"",
        b"}",
        b"9223372036854775807",
        b"-0",
    ];
    let mut v = seed.to_vec();
    for &(kind, pos, byte) in ops {
        let at = if v.is_empty() { 0 } else { pos % (v.len() + 1) };
        match kind {
            0 if at < v.len() => v[at] = byte,
            1 => v.insert(at, byte),
            2 if at < v.len() => {
                v.remove(at);
            }
            3 => v.truncate(at),
            _ => {
                let t = TOKENS[byte as usize % TOKENS.len()];
                v.splice(at..at, t.iter().copied());
            }
        }
    }
    v
}

fn fixture(name: &str) -> Vec<u8> {
    std::fs::read(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/data/evo_cases")
            .join(name),
    )
    .expect("fixture")
}

const MEASUREMENTS: &str = concat!(
    "{\"camera\":\"CAM_FRONT\",\"t_prev\":0,\"t\":83333,\"mixture\":[{\"w\":0.7,\"mu\":[0.5,0.01,0,0,0.001,0],\"sigma\":[0.02,0.02,0.02,0.002,0.002,0.002]},{\"w\":0.3,\"mu\":[0.52,0,0,0,0,0],\"sigma\":[0.03,0.03,0.03,0.003,0.003,0.003]}],\"truth\":[0.5,0,0,0,0.001,0]}\n",
    "{\"camera\":\"CAM_BACK\",\"t_prev\":20000,\"t\":103333,\"mixture\":[{\"w\":1,\"mu\":[-0.5,0,0,0,0,0],\"sigma\":[0.02,0.02,0.02,0.002,0.002,0.002]}]}\n",
);

/// Every trajectory reader on one text: may fail, must not panic, errors name the file.
fn read_all_formats(text: &str) {
    let p = Path::new("fuzz.txt");
    for r in [
        parse_tum(text, p).err(),
        parse_kitti(text, p).err(),
        parse_euroc(text, p).err(),
        Format::detect(text, p).err(),
    ]
    .into_iter()
    .flatten()
    {
        assert!(r.to_string().starts_with("fuzz.txt"), "{r}");
    }
    if let Err(e) = parse_times(text, p) {
        assert!(e.to_string().starts_with("fuzz.txt"), "{e}");
    }
    if let Ok(t) = parse_tum(text, p) {
        // What a reader accepts, every writer handles.
        let _ = aftvo_core::formats::write_tum(&t);
        let _ = aftvo_core::formats::write_kitti(&t);
        let _ = t.first_non_finite();
    }
}

fn read_measurements_text(text: &str) {
    let p = Path::new("fuzz.jsonl");
    match parse_measurements(text, p) {
        Err(e) => assert!(e.to_string().starts_with("fuzz.jsonl"), "{e}"),
        Ok(ms) => {
            // Accepted measurements are usable by every consumer in this crate.
            let mut r = Reorder::new(0.1);
            for m in ms.iter().cloned() {
                let _ = r.push(m);
            }
            let _ = r.finish();
            for m in &ms {
                assert!(m.variance().iter().all(|v| v.is_finite()));
                let _ = m.to_body(&aftvo_core::Pose::identity());
            }
            let _ = aftvo_core::dataset::camera_stats(&ms);
        }
    }
}

/// A dataset directory whose `dataset.json` and `meta.json` are the given bytes.
fn open_dataset(index: &[u8], meta: &[u8]) {
    let dir = tempfile::tempdir().expect("tempdir");
    std::fs::write(dir.path().join("dataset.json"), index).expect("write");
    std::fs::create_dir_all(dir.path().join("s0")).expect("mkdir");
    std::fs::write(dir.path().join("s0/meta.json"), meta).expect("write");
    std::fs::write(
        dir.path().join("s0/gt.tum"),
        "0 0 0 0 0 0 0 1\n1 1 0 0 0 0 0 1\n",
    )
    .expect("write");
    std::fs::write(dir.path().join("s0/measurements.jsonl"), MEASUREMENTS).expect("write");
    if let Ok(ds) = Dataset::open(dir.path()) {
        for e in ds.entries(None) {
            let _ = ds.load(e);
            let _ = ds.cameras(&[]);
        }
        let _ = ds.meta("s0").map(|m| m.extrinsics());
    }
}

const INDEX: &str = "{\"preset\":\"nuscenes\",\"seed\":1,\"sequences\":[{\"name\":\"s0\",\"split\":\"test\",\"condition\":\"night\"}]}";
const META: &str = "{\"name\":\"s0\",\"cameras\":[{\"name\":\"CAM_FRONT\",\"id\":0,\"T_body_cam\":[0,0,1,1.7,-1,0,0,0,0,-1,0,1.5,0,0,0,1],\"rate_hz\":12}],\"condition\":\"night\",\"seed\":3,\"preset\":\"nuscenes\",\"gt_rate_hz\":10}";

proptest! {
    #![proptest_config(config())]

    #[test]
    fn trajectory_readers_survive_arbitrary_bytes(bytes in prop::collection::vec(any::<u8>(), 0..400)) {
        read_all_formats(&String::from_utf8_lossy(&bytes));
    }

    #[test]
    fn trajectory_readers_survive_edited_files(which in 0usize..4, ops in edits()) {
        let seed = match which {
            0 => fixture("synth_tum_gt.txt"),
            1 => fixture("synth_kitti_gt.txt"),
            2 => fixture("synth_euroc_gt.csv"),
            _ => b"0.0\n0.1\n0.2\n".to_vec(),
        };
        // The first 3 kB keep each case fast; edits land anywhere in them.
        let seed = &seed[..seed.len().min(3000)];
        read_all_formats(&String::from_utf8_lossy(&mutate(seed, &ops)));
    }

    #[test]
    fn measurement_reader_survives_arbitrary_bytes(bytes in prop::collection::vec(any::<u8>(), 0..400)) {
        read_measurements_text(&String::from_utf8_lossy(&bytes));
    }

    #[test]
    fn measurement_reader_survives_edited_files(ops in edits()) {
        read_measurements_text(&String::from_utf8_lossy(&mutate(MEASUREMENTS.as_bytes(), &ops)));
    }

    #[test]
    fn dataset_index_and_meta_survive_edits(a in edits(), b in edits(), raw in prop::collection::vec(any::<u8>(), 0..64)) {
        open_dataset(&mutate(INDEX.as_bytes(), &a), &mutate(META.as_bytes(), &b));
        open_dataset(&raw, META.as_bytes());
    }
}
