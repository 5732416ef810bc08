//! TUM RGB-D format: `timestamp tx ty tz qx qy qz qw` (seconds, metres, Hamilton quaternion with
//! w last), `#` comments.

use super::{Fields, check_increasing, label, pose_from_quaternion, records};
use crate::error::{Error, ParseError, Result};
use crate::geometry::matrix_to_quaternion_wxyz;
use crate::trajectory::Trajectory;
use std::fmt::Write;
use std::path::Path;

const NAMES: [&str; 8] = ["t", "tx", "ty", "tz", "qx", "qy", "qz", "qw"];

/// Parses TUM text; `path` labels errors.
pub fn parse_tum(text: &str, path: &Path) -> std::result::Result<Trajectory, ParseError> {
    let recs = records(text, path, false, Fields::Exactly(8), &NAMES)?;
    let stamps: Vec<(usize, f64)> = recs.iter().map(|r| (r.line, r.values[0])).collect();
    check_increasing(path, &stamps)?;
    let mut poses = Vec::with_capacity(recs.len());
    for r in &recs {
        let v = &r.values;
        poses.push(pose_from_quaternion(
            path,
            r.line,
            [v[7], v[4], v[5], v[6]],
            [v[1], v[2], v[3]],
        )?);
    }
    Ok(Trajectory::from_stamped(
        label(path),
        stamps.into_iter().map(|s| s.1).collect(),
        poses,
    ))
}

/// Formats a stamped trajectory as TUM text (shortest round-trip decimals).
pub fn write_tum(traj: &Trajectory) -> Result<String> {
    let stamps = traj.stamps_s.as_ref().ok_or_else(|| Error::NoTimestamps {
        trajectory: traj.name.clone(),
        needed_for: "TUM needs them (give a times file)".into(),
    })?;
    if let Some(detail) = traj.first_non_finite() {
        return Err(Error::NonFinite {
            what: format!("TUM output of trajectory {:?}", traj.name),
            detail,
        });
    }
    let mut out = String::from("# timestamp tx ty tz qx qy qz qw\n");
    for (t, p) in stamps.iter().zip(&traj.poses) {
        let [w, x, y, z] = matrix_to_quaternion_wxyz(&p.rotation);
        let tr = p.translation;
        let _ = writeln!(out, "{t} {} {} {} {x} {y} {z} {w}", tr.x, tr.y, tr.z);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::LineProblem;

    fn parse(s: &str) -> std::result::Result<Trajectory, ParseError> {
        parse_tum(s, Path::new("f.tum"))
    }

    #[test]
    fn reads_and_round_trips() {
        let text =
            "# c\n1.5 1 2 3 0 0 0.7071067811865476 0.7071067811865476\n\n2.0 0 0 0 0 0 0 1\n";
        let t = parse(text).unwrap();
        assert_eq!(t.len(), 2);
        assert_eq!(t.stamps_s.as_deref(), Some(&[1.5, 2.0][..]));
        assert!((t.poses[0].angle() - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        let back = parse(&write_tum(&t).unwrap()).unwrap();
        for (a, b) in t.poses.iter().zip(&back.poses) {
            assert!((a.matrix() - b.matrix()).abs().max() < 1e-15);
        }
    }

    #[test]
    fn wrong_field_count_names_line() {
        let e = parse("0 0 0 0 0 0 0 1\n1 0 0 0 0 0 1\n").unwrap_err();
        assert_eq!(e.line, 2);
        assert!(matches!(
            e.problem,
            LineProblem::FieldCount { found: 7, .. }
        ));
        assert!(
            e.to_string()
                .starts_with("f.tum:2: found 7 fields, expected 8"),
            "{e}"
        );
    }

    #[test]
    fn non_number_and_non_finite() {
        let e = parse("0 0 x 0 0 0 0 1\n").unwrap_err();
        assert!(
            matches!(e.problem, LineProblem::NotANumber { field: 3, .. }),
            "{e}"
        );
        let e = parse("0 0 0 NaN 0 0 0 1\n").unwrap_err();
        assert!(
            matches!(e.problem, LineProblem::NotFinite { field: 4, .. }),
            "{e}"
        );
        let e = parse("0 0 0 0 0 0 0 inf\n").unwrap_err();
        assert!(
            matches!(e.problem, LineProblem::NotFinite { field: 8, .. }),
            "{e}"
        );
    }

    #[test]
    fn non_unit_quaternion() {
        let e = parse("0 0 0 0 0 0 0 2\n").unwrap_err();
        assert!(
            matches!(e.problem, LineProblem::NonUnitQuaternion { .. }),
            "{e}"
        );
        let e = parse("0 0 0 0 0 0 0 0\n").unwrap_err();
        assert!(
            matches!(e.problem, LineProblem::NonUnitQuaternion { .. }),
            "{e}"
        );
    }

    #[test]
    fn non_increasing_timestamps() {
        let e = parse("1 0 0 0 0 0 0 1\n0.5 0 0 0 0 0 0 1\n").unwrap_err();
        assert_eq!(e.line, 2);
        assert!(matches!(e.problem, LineProblem::NonIncreasingTime { .. }));
        // Equal stamps occur in real ground truth and are accepted.
        assert_eq!(
            parse("1 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n").unwrap().len(),
            2
        );
        let e = parse("2 0 0 0 0 0 0 1\n# x\n1 0 0 0 0 0 0 1\n").unwrap_err();
        assert_eq!(e.line, 3);
    }

    #[test]
    fn empty_file() {
        let e = parse("# nothing\n").unwrap_err();
        assert_eq!(e.line, 0);
    }

    #[test]
    fn writing_without_stamps_is_an_error() {
        let t = Trajectory::from_poses("p", vec![crate::geometry::Pose::identity()]);
        assert!(write_tum(&t).is_err());
    }
}
