//! KITTI odometry poses: 12 numbers per line, the row-major 3×4 matrix `[R | t]` of
//! `T_world_cam0`; timestamps (if any) in a separate file of seconds, one per line.

use super::{Fields, at, check_increasing, label, pose_from_matrix, records};
use crate::error::{LineProblem, ParseError};
use crate::trajectory::Trajectory;
use nalgebra::{Matrix3, Vector3};
use std::fmt::Write;
use std::path::Path;

const NAMES: [&str; 12] = [
    "r00", "r01", "r02", "tx", "r10", "r11", "r12", "ty", "r20", "r21", "r22", "tz",
];

/// Parses KITTI pose text (a path without timestamps); `path` labels errors.
pub fn parse_kitti(text: &str, path: &Path) -> std::result::Result<Trajectory, ParseError> {
    let recs = records(text, path, false, Fields::Exactly(12), &NAMES)?;
    let mut poses = Vec::with_capacity(recs.len());
    for r in &recs {
        let v = &r.values;
        let rot = Matrix3::new(v[0], v[1], v[2], v[4], v[5], v[6], v[8], v[9], v[10]);
        poses.push(pose_from_matrix(
            path,
            r.line,
            rot,
            Vector3::new(v[3], v[7], v[11]),
        )?);
    }
    Ok(Trajectory::from_poses(label(path), poses))
}

/// Parses a times file: one timestamp in seconds per line, in increasing order.
pub fn parse_times(text: &str, path: &Path) -> std::result::Result<Vec<f64>, ParseError> {
    let recs = records(text, path, false, Fields::Exactly(1), &["t"])?;
    let stamps: Vec<(usize, f64)> = recs.iter().map(|r| (r.line, r.values[0])).collect();
    check_increasing(path, &stamps)?;
    if stamps.is_empty() {
        return Err(at(
            path,
            0,
            LineProblem::Other("contains no timestamps".into()),
        ));
    }
    Ok(stamps.into_iter().map(|s| s.1).collect())
}

/// Formats a trajectory as KITTI pose text (timestamps, if any, are not written).
pub fn write_kitti(traj: &Trajectory) -> String {
    let mut out = String::new();
    for p in &traj.poses {
        let r = &p.rotation;
        let t = &p.translation;
        let _ = writeln!(
            out,
            "{} {} {} {} {} {} {} {} {} {} {} {}",
            r[(0, 0)],
            r[(0, 1)],
            r[(0, 2)],
            t.x,
            r[(1, 0)],
            r[(1, 1)],
            r[(1, 2)],
            t.y,
            r[(2, 0)],
            r[(2, 1)],
            r[(2, 2)],
            t.z
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> std::result::Result<Trajectory, ParseError> {
        parse_kitti(s, Path::new("poses.txt"))
    }

    #[test]
    fn reads_row_major_and_round_trips_exactly() {
        let text = "1 0 0 1.5 0 0 -1 2.5 0 1 0 3.5\n";
        let t = parse(text).unwrap();
        assert_eq!(t.poses[0].translation, Vector3::new(1.5, 2.5, 3.5));
        assert_eq!(t.poses[0].rotation[(1, 2)], -1.0);
        assert_eq!(t.poses[0].rotation[(2, 1)], 1.0);
        assert!(t.stamps_s.is_none());
        assert_eq!(parse(&write_kitti(&t)).unwrap(), t);
    }

    #[test]
    fn keeps_rounded_rotations_as_read() {
        let text = "9.999978e-01 5.272628e-04 -2.066935e-03 -4.690294e-02 -5.296506e-04 9.999992e-01 -1.154865e-03 -2.839928e-02 2.066324e-03 1.155958e-03 9.999971e-01 8.586941e-01\n";
        let t = parse(text).unwrap();
        assert_eq!(t.poses[0].rotation[(0, 0)], 9.999978e-01);
    }

    #[test]
    fn errors() {
        let e = parse("1 0 0 0 0 1 0 0 0 0 1\n").unwrap_err();
        assert!(
            matches!(e.problem, LineProblem::FieldCount { found: 11, .. }),
            "{e}"
        );
        let e = parse("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 zz\n").unwrap_err();
        assert_eq!(e.line, 2);
        assert!(
            matches!(e.problem, LineProblem::NotANumber { field: 12, .. }),
            "{e}"
        );
        let e = parse("2 0 0 0 0 1 0 0 0 0 1 0\n").unwrap_err();
        assert!(
            matches!(e.problem, LineProblem::NonOrthonormal { .. }),
            "{e}"
        );
        // A reflection is orthonormal but not a rotation.
        let e = parse("-1 0 0 0 0 1 0 0 0 0 1 0\n").unwrap_err();
        assert!(
            matches!(e.problem, LineProblem::NonOrthonormal { .. }),
            "{e}"
        );
        let e = parse("1 0 0 0 0 1 0 nan 0 0 1 0\n").unwrap_err();
        assert!(
            matches!(e.problem, LineProblem::NotFinite { field: 8, .. }),
            "{e}"
        );
    }

    #[test]
    fn times() {
        let p = Path::new("times.txt");
        assert_eq!(parse_times("0\n1.0e-1\n", p).unwrap(), vec![0.0, 0.1]);
        let e = parse_times("0\n-1\n", p).unwrap_err();
        assert!(matches!(e.problem, LineProblem::NonIncreasingTime { .. }));
        let e = parse_times("0 1\n", p).unwrap_err();
        assert!(matches!(e.problem, LineProblem::FieldCount { .. }));
    }
}
