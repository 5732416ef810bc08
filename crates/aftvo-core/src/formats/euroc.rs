//! EuRoC MAV ground-truth CSV: `timestamp [ns], p_x, p_y, p_z, q_w, q_x, q_y, q_z, …` (extra
//! columns such as velocities and biases are ignored), `#` header.

use super::{Fields, check_increasing, label, pose_from_quaternion, records};
use crate::error::{Error, ParseError, Result};
use crate::geometry::matrix_to_quaternion_wxyz;
use crate::trajectory::Trajectory;
use std::fmt::Write;
use std::path::Path;

const NAMES: [&str; 8] = ["t_ns", "p_x", "p_y", "p_z", "q_w", "q_x", "q_y", "q_z"];

/// Parses EuRoC CSV text; timestamps become seconds (`ns / 1e9`, as evo).
pub fn parse_euroc(text: &str, path: &Path) -> std::result::Result<Trajectory, ParseError> {
    let recs = records(text, path, true, Fields::AtLeast(8), &NAMES)?;
    let stamps: Vec<(usize, f64)> = recs.iter().map(|r| (r.line, r.values[0] / 1e9)).collect();
    check_increasing(path, &stamps)?;
    let mut poses = Vec::with_capacity(recs.len());
    for r in &recs {
        let v = &r.values;
        poses.push(pose_from_quaternion(
            path,
            r.line,
            [v[4], v[5], v[6], v[7]],
            [v[1], v[2], v[3]],
        )?);
    }
    Ok(Trajectory::from_stamped(
        label(path),
        stamps.into_iter().map(|s| s.1).collect(),
        poses,
    ))
}

/// Formats a stamped trajectory as EuRoC CSV (nanosecond integer stamps).
pub fn write_euroc(traj: &Trajectory) -> Result<String> {
    let stamps = traj.stamps_s.as_ref().ok_or_else(|| Error::NoTimestamps {
        trajectory: traj.name.clone(),
        needed_for: "EuRoC needs them".into(),
    })?;
    let mut out = String::from(
        "#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []\n",
    );
    for (t, p) in stamps.iter().zip(&traj.poses) {
        let [w, x, y, z] = matrix_to_quaternion_wxyz(&p.rotation);
        let tr = p.translation;
        let ns = (t * 1e9).round() as i64;
        let _ = writeln!(out, "{ns},{},{},{},{w},{x},{y},{z}", tr.x, tr.y, tr.z);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::LineProblem;

    const SAMPLE: &str = "#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], v_RS_R_x [m s^-1]\n\
1403636579758555392,4.688319,-1.786938,0.783338,0.534108,-0.153029,-0.827383,-0.082152,-0.027876\n\
1403636579763555584,4.688177,-1.786770,0.787923,0.534849,-0.152810,-0.826618,-0.082757,-0.029272\n";

    #[test]
    fn reads_quaternion_w_first_and_ns_stamps() {
        let t = parse_euroc(SAMPLE, Path::new("gt.csv")).unwrap();
        assert_eq!(t.len(), 2);
        assert_eq!(t.stamps_s.as_ref().unwrap()[0], 1403636579758555392.0 / 1e9);
        let q = t.poses[0].unit_quaternion();
        let n =
            (0.534108f64.powi(2) + 0.153029f64.powi(2) + 0.827383f64.powi(2) + 0.082152f64.powi(2))
                .sqrt();
        assert!((q.w - 0.534108 / n).abs() < 1e-9);
        let back = parse_euroc(&write_euroc(&t).unwrap(), Path::new("b.csv")).unwrap();
        for (a, b) in t.poses.iter().zip(&back.poses) {
            assert!((a.matrix() - b.matrix()).abs().max() < 1e-12);
        }
    }

    #[test]
    fn errors() {
        let p = Path::new("gt.csv");
        let e = parse_euroc("1,2,3\n", p).unwrap_err();
        assert!(
            matches!(e.problem, LineProblem::FieldCount { found: 3, .. }),
            "{e}"
        );
        let e = parse_euroc("1,0,0,0,1,0,0,0\n2,0,0,0,1,0,0,x\n", p).unwrap_err();
        assert_eq!(e.line, 2);
        let e = parse_euroc("2,0,0,0,1,0,0,0\n1,0,0,0,1,0,0,0\n", p).unwrap_err();
        assert!(matches!(e.problem, LineProblem::NonIncreasingTime { .. }));
        let e = parse_euroc("1,0,0,0,3,0,0,0\n", p).unwrap_err();
        assert!(matches!(e.problem, LineProblem::NonUnitQuaternion { .. }));
    }
}
