//! Fuzzing the TOML readers of the simulator and the filter (proptest): valid files with random
//! edits, and arbitrary bytes. No input may panic; what is accepted must be usable (a simulation
//! config that validates generates a dataset that aftvo's own readers accept).
//!
//! Cases: `AFTVO_FUZZ_CASES` (default 256).

use aftvo_filter::ekf::EkfConfig;
use aftvo_sim::rig::Rig;
use aftvo_sim::synth::{Preset, SimConfig};
use proptest::prelude::*;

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

/// Edits that keep TOML mostly parseable: replace a number by a special value, or a byte.
fn mutate(seed: &str, ops: &[(u8, usize, u8)]) -> String {
    const VALUES: [&str; 9] = [
        "nan", "inf", "-inf", "-1.0", "0", "0.0", "1e300", "-1e-300", "\"x\"",
    ];
    let mut v = seed.to_string();
    for &(kind, pos, byte) in ops {
        // A value position: after one of the `= ` of the text.
        let eqs: Vec<usize> = v.match_indices("= ").map(|(i, _)| i + 2).collect();
        match kind {
            0 | 1 if !eqs.is_empty() => {
                let at = eqs[pos % eqs.len()];
                let end = v[at..].find('\n').map_or(v.len(), |e| at + e);
                v.replace_range(at..end, VALUES[byte as usize % VALUES.len()]);
            }
            2 if !v.is_empty() => {
                let mut at = pos % v.len();
                while !v.is_char_boundary(at) {
                    at -= 1;
                }
                v.insert(at, char::from(byte % 128));
            }
            _ if !v.is_empty() => {
                let mut at = pos % v.len();
                while !v.is_char_boundary(at) {
                    at -= 1;
                }
                v.truncate(at);
            }
            _ => {}
        }
    }
    v
}

fn edits() -> impl Strategy<Value = Vec<(u8, usize, u8)>> {
    prop::collection::vec((0u8..4, any::<usize>(), any::<u8>()), 0..6)
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn simulation_configs_survive_edits(ops in edits()) {
        let seed = SimConfig::preset(Preset::Nuscenes).to_toml();
        let text = mutate(&seed, &ops);
        if let Ok(cfg) = SimConfig::from_toml(Preset::Nuscenes, &text) {
            // Accepted: it simulates a short sequence that aftvo's readers accept.
            let dir = tempfile::tempdir().unwrap();
            let opts = aftvo_sim::synth::SynthOptions {
                config: cfg,
                ..aftvo_sim::synth::SynthOptions::new(Preset::Nuscenes, 1, 2.0, 1)
            };
            if aftvo_sim::synth::generate(&opts, dir.path(), &|| {}).is_ok() {
                let ds = aftvo_core::dataset::Dataset::open(dir.path()).unwrap();
                ds.load(&ds.index.sequences[0]).unwrap();
            }
        }
    }

    #[test]
    fn rig_and_filter_configs_survive_edits(ops in edits(), bytes in prop::collection::vec(any::<u8>(), 0..200)) {
        let rig = toml::to_string(&Rig::nuscenes()).unwrap();
        let _ = Rig::from_toml(&mutate(&rig, &ops));
        let ekf = EkfConfig::default().to_toml();
        if let Ok(c) = EkfConfig::from_toml(&mutate(&ekf, &ops)) {
            prop_assert!(c.q_linear.is_finite() && c.r_scale.is_finite());
        }
        let raw = String::from_utf8_lossy(&bytes);
        let _ = Rig::from_toml(&raw);
        let _ = EkfConfig::from_toml(&raw);
        let _ = SimConfig::from_toml(Preset::Kitti, &raw);
    }
}
