//! Fuzzing what aftvo-nn reads (proptest): the AFT's TOML configuration, and a trained run
//! directory whose `config.toml`, `run.json` or `best.safetensors` has random byte edits or
//! was truncated. No input may panic; a run that loads must fuse (or refuse) without a panic,
//! and never write a non-finite pose.
//!
//! Cases: `AFTVO_FUZZ_CASES` (default 256; runs are loaded for a quarter of them).

use aftvo_nn::config::AftConfig;
use aftvo_nn::fuse::{Fusion, Queries, fuse_sequence};
use aftvo_nn::run::RunDir;
use aftvo_sim::synth::{Preset, SynthOptions, generate};
use burn::tensor::Device;
use proptest::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

fn cases() -> u32 {
    std::env::var("AFTVO_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(256)
}

fn config(n: u32) -> ProptestConfig {
    ProptestConfig {
        cases: n.max(1),
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

fn edits() -> impl Strategy<Value = Vec<(u8, usize, u8)>> {
    prop::collection::vec((0u8..4, any::<usize>(), any::<u8>()), 1..8)
}

/// Byte edits: 0 replace, 1 insert, 2 delete, 3 truncate; positions in the first `span` bytes.
fn mutate(seed: &[u8], ops: &[(u8, usize, u8)], span: usize) -> Vec<u8> {
    let mut v = seed.to_vec();
    for &(kind, pos, byte) in ops {
        let at = pos % (v.len().min(span) + 1);
        match kind {
            0 if at < v.len() => v[at] = byte,
            1 => v.insert(at, byte),
            2 if at < v.len() => {
                v.remove(at);
            }
            3 if at > 0 => v.truncate(at),
            _ => {}
        }
    }
    v
}

/// A dataset and a run trained on it for one short epoch (made once per test process).
struct Trained {
    _dir: tempfile::TempDir,
    data: PathBuf,
    run: PathBuf,
}

fn trained() -> &'static Trained {
    static T: OnceLock<Trained> = OnceLock::new();
    T.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let data = dir.path().join("data");
        let opts = SynthOptions {
            conditions: vec![(aftvo_core::dataset::Condition::Daylight, 1.0)],
            split: [0.5, 0.5, 0.0],
            ..SynthOptions::new(Preset::Nuscenes, 2, 5.0, 9)
        };
        generate(&opts, &data, &|| {}).unwrap();
        let mut cfg = AftConfig::small();
        cfg.model.d_model = 16;
        cfg.model.d_ff = 32;
        cfg.model.n_heads = 2;
        cfg.model.encoder_layers = 1;
        cfg.model.decoder_layers = 1;
        cfg.train.epochs = 1;
        cfg.train.windows_per_epoch = 8;
        cfg.train.batch_size = 8;
        let run = dir.path().join("run");
        aftvo_nn::train::train(
            &data,
            &cfg,
            &RunDir::new(&run),
            false,
            &Device::flex(),
            &mut |_| {},
        )
        .unwrap();
        Trained {
            _dir: dir,
            data,
            run,
        }
    })
}

fn copy_run(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
}

/// Loads a (damaged) run and, if it loads, fuses a sequence with it.
fn load_and_fuse(run: &Path) {
    let t = trained();
    let Ok(fusion) = Fusion::load(&RunDir::new(run), &Device::flex()) else {
        return;
    };
    let ds = aftvo_core::dataset::Dataset::open(&t.data).unwrap();
    let seq = ds.load(&ds.index.sequences[0]).unwrap();
    let queries = Queries::Times(seq.gt.stamps_us().unwrap());
    if let Ok(traj) = fuse_sequence(&fusion, &seq.measurements, queries, 2.0) {
        assert!(
            traj.first_non_finite().is_none(),
            "a non-finite pose was returned"
        );
    }
}

proptest! {
    #![proptest_config(config(cases()))]

    #[test]
    fn aft_configs_survive_edits(ops in edits(), raw in prop::collection::vec(any::<u8>(), 0..200)) {
        let seed = AftConfig::small().to_toml();
        let text = String::from_utf8_lossy(&mutate(seed.as_bytes(), &ops, usize::MAX)).into_owned();
        if let Ok(cfg) = AftConfig::from_toml(&text) {
            // Whatever validates builds a model.
            if cfg.model.d_model <= 64 && cfg.model.d_ff <= 1024 && cfg.model.encoder_layers <= 4 && cfg.model.decoder_layers <= 4 && cfg.model.max_positions <= 4096 {
                let _ = cfg.init(3, &Device::flex());
            }
        }
        let _ = AftConfig::from_toml_with_defaults(&String::from_utf8_lossy(&raw));
    }
}

proptest! {
    #![proptest_config(config(cases() / 4))]

    #[test]
    fn damaged_run_directories_are_refused_or_work(which in 0usize..3, ops in edits()) {
        let t = trained();
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("run");
        copy_run(&t.run, &run);
        let (file, span) = match which {
            0 => ("config.toml", usize::MAX),
            1 => ("run.json", usize::MAX),
            // The header (its length and JSON) is where a reader can go wrong.
            _ => ("best.safetensors", 4096),
        };
        let bytes = std::fs::read(run.join(file)).unwrap();
        std::fs::write(run.join(file), mutate(&bytes, &ops, span)).unwrap();
        load_and_fuse(&run);
    }
}
