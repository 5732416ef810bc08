//! Fuzzing the importers' readers with proptest: the streamed JSON table reader (arbitrary
//! bytes, and valid tables with random edits, read in blocks as small as one byte so that
//! records, strings and escapes cross block boundaries) against serde_json's whole-file parse,
//! `calib.txt`, and the frame index. No input may panic; every error names the file.
//!
//! Cases per property: `AFTVO_FUZZ_CASES` (default 256).

use aftvo_data::kitti::read_calib;
use aftvo_data::nuscenes::tables::{LogRec, for_each_record_in_blocks};
use proptest::prelude::*;
use std::path::Path;

fn config() -> ProptestConfig {
    ProptestConfig {
        cases: std::env::var("AFTVO_FUZZ_CASES")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(256),
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

const TABLE: &str = r#"[
{
"token": "9ba3b7d48b3a4a3b8e1e9c0f5d5b6a7c",
"logfile": "n015-2018-07-24-11-22-45+0800 \"quoted\" {brace} [list] \\ back",
"vehicle": "n015",
"location": "singapore-onenorth",
"nested": {"a": [1, {"b": "}"}], "c": "\u00e9"}
},
{"token": "", "logfile": "", "location": "boston-seaport"},
{"token": "x\ty", "logfile": "esc \\\" end", "location": "ü"}
]
"#;

fn mutate(seed: &[u8], ops: &[(u8, usize, u8)]) -> Vec<u8> {
    const TOKENS: [&[u8]; 9] = [b"{", b"}", b"[", b"]", b"\"", b"\\", b",", b"\n", b"null"];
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

/// Reads `bytes` as a log table with our reader (in blocks of `block`) and with serde_json's
/// whole-file parse; both must agree on success and on the records.
fn agree(bytes: &[u8], block: usize) -> Result<(), TestCaseError> {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("log.json");
    std::fs::write(&p, bytes).unwrap();
    let mut ours = Vec::new();
    let r = for_each_record_in_blocks(&p, block, |l: LogRec| {
        ours.push((l.token, l.logfile, l.location));
        Ok(())
    });
    let theirs: Result<Vec<LogRec>, _> = serde_json::from_slice(bytes);
    match (&r, theirs) {
        (Ok(n), Ok(v)) => {
            prop_assert_eq!(*n, v.len());
            let v: Vec<_> = v
                .into_iter()
                .map(|l| (l.token, l.logfile, l.location))
                .collect();
            prop_assert_eq!(&ours, &v);
        }
        (Err(e), Err(_)) => {
            let text = e.to_string();
            prop_assert!(text.contains("log.json"), "{}", text);
        }
        (Ok(_), Err(e)) => prop_assert!(false, "we accepted what serde rejects: {e}"),
        (Err(e), Ok(_)) => prop_assert!(false, "we rejected what serde accepts: {e}"),
    }
    Ok(())
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn table_reader_agrees_with_serde_on_edited_tables(
        ops in prop::collection::vec((0u8..5, any::<usize>(), any::<u8>()), 0..8),
        block in 1usize..48,
    ) {
        agree(&mutate(TABLE.as_bytes(), &ops), block)?;
    }

    #[test]
    fn table_reader_never_panics_on_bytes(bytes in prop::collection::vec(any::<u8>(), 0..300), block in 1usize..64) {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.json");
        std::fs::write(&p, &bytes).unwrap();
        let _ = for_each_record_in_blocks(&p, block, |_: serde_json::Value| Ok(()));
    }

    #[test]
    fn calib_reader_names_the_file(ops in prop::collection::vec((0u8..5, any::<usize>(), any::<u8>()), 0..8)) {
        let seed = "P0: 7.1e+02 0 6.0e+02 0 0 7.1e+02 1.8e+02 0 0 0 1 0\nP2: 7.1e+02 0 6.0e+02 4.5e+01 0 7.1e+02 1.8e+02 -1.1e-01 0 0 1 3.7e-03\n";
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("calib.txt");
        std::fs::write(&p, mutate(seed.as_bytes(), &ops)).unwrap();
        if let Err(e) = read_calib(&p) {
            prop_assert!(e.to_string().contains("calib.txt"), "{}", e);
        }
    }

    #[test]
    fn frame_index_reader_names_the_file(ops in prop::collection::vec((0u8..5, any::<usize>(), any::<u8>()), 0..8)) {
        let seed = "{\"t\":1534456644865467,\"image\":\"samples/CAM_FRONT/a.jpg\",\"key_frame\":true}\n{\"t\":1534456644965467,\"image\":\"sweeps/CAM_FRONT/b.jpg\"}\n";
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("CAM_FRONT.jsonl");
        std::fs::write(&p, mutate(seed.as_bytes(), &ops)).unwrap();
        match aftvo_core::dataset::read_frames(&p) {
            Ok(f) => {
                prop_assert!(f.windows(2).all(|w| w[0].t < w[1].t));
                prop_assert!(f.iter().all(|f| aftvo_core::dataset::frames::is_relative_path(&f.image)));
            }
            Err(e) => prop_assert!(e.to_string().contains("CAM_FRONT.jsonl"), "{}", e),
        }
    }
}

#[test]
fn the_seed_table_reads_in_every_block_size() {
    for block in 1..=TABLE.len() + 1 {
        agree(TABLE.as_bytes(), block).unwrap();
    }
    let _ = Path::new("");
}
