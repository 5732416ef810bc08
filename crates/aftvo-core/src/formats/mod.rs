//! Trajectory file formats at the edge of the system: TUM, KITTI poses (+ times) and EuRoC CSV.
//!
//! Readers never panic on bad input: every problem is a [`ParseError`] naming the file, the line
//! and what was expected. Lines starting with `#` and blank lines are skipped.

mod euroc;
mod kitti;
mod tum;

pub use euroc::{parse_euroc, write_euroc};
pub use kitti::{parse_kitti, parse_times, write_kitti};
pub use tum::{parse_tum, write_tum};

use crate::error::{Error, LineProblem, ParseError, Result};
use crate::geometry::{ORTHONORMAL_TOLERANCE, Pose, QUATERNION_NORM_TOLERANCE};
use crate::trajectory::Trajectory;
use nalgebra::{Matrix3, Vector3};
use std::path::Path;
use std::str::FromStr;

/// A trajectory file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// `t tx ty tz qx qy qz qw` per line, seconds and metres.
    Tum,
    /// 12 numbers per line: the row-major 3×4 matrix `[R | t]`; no timestamps (see
    /// [`parse_times`] for KITTI's separate `times.txt`).
    Kitti,
    /// EuRoC ground-truth CSV: `t[ns], x, y, z, qw, qx, qy, qz, …` (extra columns ignored).
    Euroc,
}

impl FromStr for Format {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "tum" => Ok(Format::Tum),
            "kitti" => Ok(Format::Kitti),
            "euroc" => Ok(Format::Euroc),
            other => Err(Error::UnknownName {
                what: "format",
                found: other.to_string(),
                expected: "tum, kitti or euroc",
            }),
        }
    }
}

impl std::fmt::Display for Format {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Format::Tum => "tum",
            Format::Kitti => "kitti",
            Format::Euroc => "euroc",
        })
    }
}

impl Format {
    /// Guesses the format from the first data line: comma-separated with ≥ 8 fields → EuRoC,
    /// 8 fields → TUM, 12 fields → KITTI.
    pub fn detect(text: &str, path: &Path) -> std::result::Result<Format, ParseError> {
        for (i, raw) in text.lines().enumerate() {
            let line = raw.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let comma = line.split(',').count();
            if comma >= 8 {
                return Ok(Format::Euroc);
            }
            return match line.split_whitespace().count() {
                8 => Ok(Format::Tum),
                12 => Ok(Format::Kitti),
                n => Err(ParseError {
                    path: path.to_path_buf(),
                    line: i + 1,
                    problem: LineProblem::Other(format!(
                        "cannot tell the format from a line of {n} fields; expected 8 (TUM), 12 (KITTI) or ≥ 8 comma-separated (EuRoC) — name it with --format"
                    )),
                }),
            };
        }
        Err(empty(path))
    }
}

/// Reads a file to a string, with the path in the error.
pub fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|e| Error::io(path, e))
}

/// Reads a trajectory file; `format: None` detects it from the content. `times` is an optional
/// KITTI-style times file (one stamp in seconds per line) that stamps the poses.
pub fn read_trajectory(
    path: &Path,
    format: Option<Format>,
    times: Option<&Path>,
) -> Result<Trajectory> {
    let text = read_text(path)?;
    let format = match format {
        Some(f) => f,
        None => Format::detect(&text, path)?,
    };
    let mut traj = match format {
        Format::Tum => parse_tum(&text, path)?,
        Format::Kitti => parse_kitti(&text, path)?,
        Format::Euroc => parse_euroc(&text, path)?,
    };
    if let Some(times_path) = times {
        let stamps = parse_times(&read_text(times_path)?, times_path)?;
        if stamps.len() != traj.len() {
            return Err(ParseError {
                path: times_path.to_path_buf(),
                line: 0,
                problem: LineProblem::Other(format!(
                    "has {} timestamps but {} has {} poses; expected one timestamp per pose",
                    stamps.len(),
                    path.display(),
                    traj.len()
                )),
            }
            .into());
        }
        traj.stamps_s = Some(stamps);
    }
    Ok(traj)
}

/// Writes a trajectory in the given format (TUM and EuRoC need timestamps). A trajectory with
/// a NaN or infinite value is refused ([`Error::NonFinite`], naming the file and the pose).
pub fn write_trajectory(path: &Path, traj: &Trajectory, format: Format) -> Result<()> {
    if let Some(detail) = traj.first_non_finite() {
        return Err(Error::NonFinite {
            what: format!("{} (trajectory {:?})", path.display(), traj.name),
            detail,
        });
    }
    let text = match format {
        Format::Tum => write_tum(traj)?,
        Format::Kitti => write_kitti(traj),
        Format::Euroc => write_euroc(traj)?,
    };
    write_atomic(path, text.as_bytes())
}

/// Writes a file atomically (temporary file in the same folder, then rename), so that a crash
/// never leaves a half-written result.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp{}", std::process::id()));
    std::fs::write(&tmp, bytes).map_err(|e| Error::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
}

// ---- shared line parsing -------------------------------------------------------------------

/// One data line: its 1-based number and its numeric fields.
pub(crate) struct Record {
    pub line: usize,
    pub values: Vec<f64>,
}

/// How many fields a line must have.
pub(crate) enum Fields {
    Exactly(usize),
    AtLeast(usize),
}

pub(crate) fn empty(path: &Path) -> ParseError {
    ParseError {
        path: path.to_path_buf(),
        line: 0,
        problem: LineProblem::Other("contains no poses; expected at least one data line".into()),
    }
}

pub(crate) fn at(path: &Path, line: usize, problem: LineProblem) -> ParseError {
    ParseError {
        path: path.to_path_buf(),
        line,
        problem,
    }
}

/// Splits the data lines of `text` into numbers. `names` describe the fields (for messages and
/// the expected count); `comma` selects comma- instead of whitespace-separated fields.
pub(crate) fn records(
    text: &str,
    path: &Path,
    comma: bool,
    fields: Fields,
    names: &[&str],
) -> std::result::Result<Vec<Record>, ParseError> {
    let mut out = Vec::new();
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    for (i, raw) in text.lines().enumerate() {
        let line_no = i + 1;
        let line = raw.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let parts: Vec<&str> = if comma {
            line.split(',').map(str::trim).collect()
        } else {
            line.split_whitespace().collect()
        };
        let ok = match fields {
            Fields::Exactly(n) => parts.len() == n,
            Fields::AtLeast(n) => parts.len() >= n,
        };
        if !ok {
            let expected = match fields {
                Fields::Exactly(n) => format!("{n} ({})", names.join(" ")),
                Fields::AtLeast(n) => format!("at least {n} ({}, …)", names.join(", ")),
            };
            return Err(at(
                path,
                line_no,
                LineProblem::FieldCount {
                    found: parts.len(),
                    expected,
                },
            ));
        }
        let mut values = Vec::with_capacity(parts.len());
        for (k, p) in parts.iter().enumerate() {
            let name = names.get(k).copied().unwrap_or("extra column").to_string();
            let v: f64 = p.parse().map_err(|_| {
                at(
                    path,
                    line_no,
                    LineProblem::NotANumber {
                        field: k + 1,
                        name: name.clone(),
                        text: p.to_string(),
                    },
                )
            })?;
            // Extra EuRoC columns are not used: only the named ones must be finite.
            if !v.is_finite() && k < names.len() {
                return Err(at(
                    path,
                    line_no,
                    LineProblem::NotFinite {
                        field: k + 1,
                        name,
                        text: p.to_string(),
                    },
                ));
            }
            values.push(v);
        }
        out.push(Record {
            line: line_no,
            values,
        });
    }
    if out.is_empty() {
        return Err(empty(path));
    }
    Ok(out)
}

/// Checks that stamps never decrease. Equal consecutive stamps are accepted because real ground
/// truth has them (TUM fr2/desk has one) and evo accepts them; association then takes the later.
pub(crate) fn check_increasing(
    path: &Path,
    stamps: &[(usize, f64)],
) -> std::result::Result<(), ParseError> {
    for w in stamps.windows(2) {
        if w[1].1 < w[0].1 {
            return Err(at(
                path,
                w[1].0,
                LineProblem::NonIncreasingTime {
                    previous: w[0].1,
                    this: w[1].1,
                },
            ));
        }
    }
    Ok(())
}

/// A pose from a quaternion `w, x, y, z` and a position, checking the quaternion's norm.
pub(crate) fn pose_from_quaternion(
    path: &Path,
    line: usize,
    q_wxyz: [f64; 4],
    xyz: [f64; 3],
) -> std::result::Result<Pose, ParseError> {
    let norm = q_wxyz.iter().map(|v| v * v).sum::<f64>().sqrt();
    if (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
        return Err(at(
            path,
            line,
            LineProblem::NonUnitQuaternion {
                norm,
                tolerance: QUATERNION_NORM_TOLERANCE,
            },
        ));
    }
    Ok(Pose::from_quaternion_wxyz(q_wxyz, Vector3::from(xyz)))
}

/// A pose from a rotation matrix and a position, checking orthonormality.
pub(crate) fn pose_from_matrix(
    path: &Path,
    line: usize,
    r: Matrix3<f64>,
    t: Vector3<f64>,
) -> std::result::Result<Pose, ParseError> {
    let pose = Pose::new(r, t);
    let deviation = pose.orthonormality_error();
    let det = r.determinant();
    if deviation > ORTHONORMAL_TOLERANCE || det <= 0.0 {
        return Err(at(
            path,
            line,
            LineProblem::NonOrthonormal {
                deviation,
                det,
                tolerance: ORTHONORMAL_TOLERANCE,
            },
        ));
    }
    Ok(pose)
}

/// The display label of a path (its file name, or the whole path).
pub(crate) fn label(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.display().to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detects_formats() {
        let p = Path::new("x");
        assert_eq!(
            Format::detect("# c\n1 0 0 0 0 0 0 1\n", p).unwrap(),
            Format::Tum
        );
        assert_eq!(
            Format::detect("1 0 0 0 0 1 0 0 0 0 1 0\n", p).unwrap(),
            Format::Kitti
        );
        assert_eq!(
            Format::detect("#h\n1,0,0,0,1,0,0,0,5\n", p).unwrap(),
            Format::Euroc
        );
        let e = Format::detect("1 2 3\n", p).unwrap_err();
        assert_eq!(e.line, 1);
        assert!(Format::detect("# only\n\n", p).is_err());
    }

    #[test]
    fn times_file_must_match_pose_count() {
        let dir = tempfile::tempdir().unwrap();
        let poses = dir.path().join("p.txt");
        let times = dir.path().join("t.txt");
        std::fs::write(&poses, "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 1 0 1 0 0 0 0 1 0\n").unwrap();
        std::fs::write(&times, "0.0\n").unwrap();
        let e = read_trajectory(&poses, Some(Format::Kitti), Some(&times)).unwrap_err();
        assert!(e.to_string().contains("1 timestamps but"), "{e}");
        std::fs::write(&times, "0.0\n0.1\n").unwrap();
        let t = read_trajectory(&poses, None, Some(&times)).unwrap();
        assert_eq!(t.stamps_s.unwrap(), vec![0.0, 0.1]);
    }

    #[test]
    fn missing_file_names_the_path() {
        let e = read_trajectory(Path::new("/no/such/file.txt"), None, None).unwrap_err();
        assert!(e.to_string().starts_with("/no/such/file.txt"), "{e}");
    }

    #[test]
    fn atomic_write_replaces_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("out.txt");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "two");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }
}
