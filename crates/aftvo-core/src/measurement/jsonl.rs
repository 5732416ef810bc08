//! The JSON Lines format of measurement files.

use super::Measurement;
use crate::error::{Error, LineProblem, ParseError, Result};
use std::fmt::Write;
use std::path::Path;

/// Parses a measurements file (JSON Lines); checks each record and that `t` never decreases.
pub fn parse_measurements(
    text: &str,
    path: &Path,
) -> std::result::Result<Vec<Measurement>, ParseError> {
    let mut out: Vec<Measurement> = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if line.is_empty() {
            continue;
        }
        let err = |problem| ParseError {
            path: path.to_path_buf(),
            line: i + 1,
            problem,
        };
        let m: Measurement = serde_json::from_str(line).map_err(|e| {
            err(LineProblem::Json(format!(
                "{e}; expected {{\"camera\":NAME,\"t_prev\":µs,\"t\":µs,\"mixture\":[{{\"w\",\"mu\":[6],\"sigma\":[6]}}],\"truth\"?:[6]}}"
            )))
        })?;
        m.validate().map_err(|s| err(LineProblem::Other(s)))?;
        if let Some(prev) = out.last()
            && m.t < prev.t
        {
            return Err(err(LineProblem::NonIncreasingTime {
                previous: prev.t as f64,
                this: m.t as f64,
            }));
        }
        out.push(m);
    }
    Ok(out)
}

/// Reads a measurements file.
pub fn read_measurements(path: &Path) -> Result<Vec<Measurement>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    Ok(parse_measurements(&text, path)?)
}

/// Formats measurements as JSON Lines (callers sort them by `t`).
pub fn format_measurements(ms: &[Measurement]) -> String {
    let mut out = String::with_capacity(ms.len() * 256);
    for m in ms {
        // Serialising plain numbers and strings cannot fail.
        let _ = writeln!(out, "{}", serde_json::to_string(m).unwrap_or_default());
    }
    out
}

/// Writes measurements to a file atomically.
pub fn write_measurements(path: &Path, ms: &[Measurement]) -> Result<()> {
    crate::formats::write_atomic(path, format_measurements(ms).as_bytes())
}

/// Sorts by `t`, then camera name (a stable, reproducible order for merged streams).
pub fn sort_measurements(ms: &mut [Measurement]) {
    ms.sort_by(|a, b| a.t.cmp(&b.t).then_with(|| a.camera.cmp(&b.camera)));
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::measurement::Component;

    fn m(t: i64) -> Measurement {
        Measurement {
            camera: "CAM_FRONT".into(),
            t_prev: t - 83_000,
            t,
            mixture: vec![
                Component {
                    w: 0.75,
                    mu: [1.0, 0.0, 0.0, 0.0, 0.01, 0.0],
                    sigma: [0.1; 6],
                },
                Component {
                    w: 0.25,
                    mu: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                    sigma: [0.2; 6],
                },
            ],
            truth: Some([1.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
        }
    }

    #[test]
    fn round_trip_and_moments() {
        let ms = vec![m(100_000), m(200_000)];
        let text = format_measurements(&ms);
        assert_eq!(parse_measurements(&text, Path::new("m.jsonl")).unwrap(), ms);
        assert_eq!(ms[0].mean()[0], 0.75);
        let var = ms[0].variance()[0];
        assert!((var - (0.75 * (0.01 + 1.0) + 0.25 * 0.04 - 0.5625)).abs() < 1e-12);
        let mut no_truth = m(1);
        no_truth.truth = None;
        assert!(!format_measurements(&[no_truth]).contains("truth"));
    }

    #[test]
    fn errors_name_the_line() {
        let p = Path::new("m.jsonl");
        let good = format_measurements(&[m(100_000)]);
        let e = parse_measurements(&format!("{good}{{\"camera\":\"X\"}}\n"), p).unwrap_err();
        assert_eq!(e.line, 2);
        let mut bad = m(100_000);
        bad.mixture[0].w = 0.5;
        let e = parse_measurements(&format_measurements(&[bad]), p).unwrap_err();
        assert!(e.to_string().contains("sum to"), "{e}");
        let mut bad = m(100_000);
        bad.mixture[1].sigma[2] = 0.0;
        assert!(parse_measurements(&format_measurements(&[bad]), p).is_err());
        let mut bad = m(100_000);
        bad.t_prev = bad.t;
        assert!(parse_measurements(&format_measurements(&[bad]), p).is_err());
        let e = parse_measurements(&format_measurements(&[m(200_000), m(100_000)]), p).unwrap_err();
        assert!(matches!(e.problem, LineProblem::NonIncreasingTime { .. }));
    }
}
