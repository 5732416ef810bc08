//! Benchmark: `aftvo synth --preset nuscenes --sequences 100 --seconds 20` (the library call
//! behind it, files written to a temporary folder), on all cores and on one, side by side.
//!
//!     cargo bench -p aftvo-sim --bench synth

use aftvo_sim::synth::{Preset, SynthOptions, generate};
use std::time::Instant;

fn main() {
    let opts = SynthOptions::new(Preset::Nuscenes, 100, 20.0, 1);
    let threads = rayon::current_num_threads();
    println!(
        "{:<46} {:>9} {:>13} {:>16}",
        "nuscenes, 100 sequences × 20 s", "time s", "measurements", "measurements/s"
    );
    let mut rates = Vec::new();
    for (label, n) in [
        (format!("{threads} threads"), threads),
        ("1 thread".to_string(), 1),
    ] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .expect("thread pool");
        let mut best = f64::INFINITY;
        let mut count = 0;
        for _ in 0..3 {
            let dir = tempfile::tempdir().expect("temp dir");
            let start = Instant::now();
            let s = pool
                .install(|| generate(&opts, dir.path(), &|| {}))
                .expect("generate");
            best = best.min(start.elapsed().as_secs_f64());
            count = s.measurements;
        }
        rates.push(count as f64 / best);
        println!(
            "{label:<46} {best:>9.3} {count:>13} {:>16.0}",
            count as f64 / best
        );
    }
    println!("parallel speed-up: {:.2}×", rates[0] / rates[1]);
}
