//! The dataset importers end to end: nuScenes (the miniature fixture in `../shared`, checked
//! against every fact of its `expected.json`), KITTI (a tree the test writes, and sequence 00's
//! real ground truth), and broken datasets refused with messages that name the record.

mod common;

use aftvo_core::Pose;
use aftvo_core::formats::{Format, read_trajectory};
use common::{aftvo, fails, ok, s, shared_data};
use nalgebra::{Matrix4, Vector3};
use serde_json::Value;
use std::path::{Path, PathBuf};

fn json(text: &str) -> Value {
    serde_json::from_str(text).unwrap_or_else(|e| panic!("{e}: {text}"))
}

fn matrix(v: &Value) -> Matrix4<f64> {
    let mut m = Matrix4::zeros();
    for r in 0..4 {
        for c in 0..4 {
            m[(r, c)] = v[r][c].as_f64().unwrap();
        }
    }
    m
}

fn import_fixture(root: &Path, out: &Path) -> Value {
    json(&ok(&aftvo(&[
        "dataset",
        "import",
        "nuscenes",
        "--root",
        s(root),
        "--version",
        "v1.0-mini",
        "--out",
        s(out),
        "--json",
    ])))
}

/// The pose of `traj` at stamp `t_us` exactly (the export holds every frame's pose).
fn pose_at_us(path: &Path, t_us: i64) -> Pose {
    let t = read_trajectory(path, Some(Format::Tum), None).unwrap();
    let stamps = t.stamps_us().unwrap();
    let i = stamps
        .iter()
        .position(|&s| s == t_us)
        .unwrap_or_else(|| panic!("no pose at {t_us} in {}", path.display()));
    t.poses[i]
}

#[test]
fn nuscenes_fixture_reproduces_expected_json() {
    let Some(root) = shared_data("nuscenes-mini-fixture") else {
        return;
    };
    let expected = json(&std::fs::read_to_string(root.join("expected.json")).unwrap());
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("nusc");
    let summary = import_fixture(&root, &out);

    // Table counts, and the import summary written beside the dataset.
    for (table, n) in expected["table_counts"].as_object().unwrap() {
        assert_eq!(summary["tables"][table], *n, "records in {table}");
    }
    assert_eq!(summary["tables"]["sample"], expected["total_samples"]);
    assert_eq!(
        summary["tables"]["sample_data"],
        expected["total_sample_data"]
    );
    assert_eq!(
        json(&std::fs::read_to_string(out.join("import.json")).unwrap())["tables"],
        summary["tables"]
    );

    let info = json(&ok(&aftvo(&["dataset", "info", s(&out), "--json"])));
    let seqs = info.as_array().unwrap();
    let scenes = expected["scenes"].as_array().unwrap();
    assert_eq!(seqs.len(), scenes.len());
    for sc in scenes {
        let name = sc["name"].as_str().unwrap();
        let seq = seqs
            .iter()
            .find(|q| q["name"] == name)
            .unwrap_or_else(|| panic!("no {name}"));
        let src = &seq["source"];
        assert_eq!(src["description"], sc["description"]);
        assert_eq!(expected["scene_descriptions"][name], sc["description"]);
        assert_eq!(src["scene_token"], sc["token"]);
        assert_eq!(src["log_location"], sc["log_location"]);
        assert_eq!(src["logfile"], sc["logfile"]);
        assert_eq!(src["nbr_samples"], sc["nbr_samples"]);
        assert_eq!(src["first_sample_timestamp"], sc["first_sample_timestamp"]);
        assert_eq!(src["last_sample_timestamp"], sc["last_sample_timestamp"]);
        let desc = sc["description"].as_str().unwrap();
        let want = if desc.starts_with("Night") {
            "night"
        } else if desc.contains("rain") {
            "rain"
        } else {
            "daylight"
        };
        assert_eq!(seq["condition"], want, "{name}: {desc}");
        // Both fixture scenes are on the official mini_train list.
        assert_eq!(seq["split"], "train");
        assert_eq!(seq["measurements"], 0);
        let frames = seq["frames"].as_array().unwrap();
        let channels = sc["channels"].as_object().unwrap();
        assert_eq!(
            frames.len(),
            channels.len(),
            "{name}: sensors with a frame index"
        );
        let mut gt_frames = 0;
        for (ch, facts) in channels {
            let f = frames
                .iter()
                .find(|f| f["camera"] == ch.as_str())
                .unwrap_or_else(|| panic!("{name}: no frames of {ch}"));
            assert_eq!(f["frames"], facts["frames"], "{name} {ch} frames");
            assert_eq!(
                f["key_frames"], facts["keyframes"],
                "{name} {ch} key frames"
            );
            assert_eq!(
                f["first_t_us"], facts["first_timestamp"],
                "{name} {ch} first"
            );
            assert_eq!(f["last_t_us"], facts["last_timestamp"], "{name} {ch} last");
            // The fixture's quirks: no dropped frame, no rate change.
            assert!(
                expected["quirks"]["dropped_frames"]
                    .as_array()
                    .unwrap()
                    .is_empty()
            );
            assert!(expected["quirks"]["rate_change"].is_null());
            assert_eq!(f["gaps"], 0, "{name} {ch}: no frame is dropped");
            let rate = f["mean_rate_hz"].as_f64().unwrap();
            let nominal = if ch == "LIDAR_TOP" { 20.0 } else { 12.0 };
            assert!((rate - nominal).abs() < 0.05, "{name} {ch}: {rate} Hz");
            gt_frames += facts["frames"].as_u64().unwrap();
            if ch.starts_with("CAM") {
                let k = &seq["intrinsics"][ch];
                assert_eq!(k["width"], expected["image_width"]);
                assert_eq!(k["height"], expected["image_height"]);
            }
        }
        // The ground truth: the ego pose of every camera and lidar frame (no two share a time).
        assert_eq!(seq["gt_poses"], gt_frames, "{name}");
    }

    // Relative poses: of a camera (body ground truth composed with T_body_cam) and of the ego.
    for pick in expected["camera_relative_poses"].as_array().unwrap() {
        let (scene, cam) = (
            pick["scene"].as_str().unwrap(),
            pick["camera"].as_str().unwrap(),
        );
        let file = tmp.path().join(format!("{scene}-{cam}.tum"));
        ok(&aftvo(&[
            "dataset",
            "export",
            "--data",
            s(&out),
            "--sequence",
            scene,
            "--camera",
            cam,
            "--out",
            s(&file),
        ]));
        let t = read_trajectory(&file, Some(Format::Tum), None).unwrap();
        let stamps = t.stamps_us().unwrap();
        let (i, j) = (
            pick["prev_frame_index"].as_u64().unwrap() as usize,
            pick["frame_index"].as_u64().unwrap() as usize,
        );
        assert_eq!(stamps[i], pick["prev_timestamp"].as_i64().unwrap());
        assert_eq!(stamps[j], pick["cur_timestamp"].as_i64().unwrap());
        let rel = t.poses[i].relative_to(&t.poses[j]).matrix();
        let diff = (rel - matrix(&pick["T_prev_cur"])).abs().max();
        assert!(diff < 1e-9, "{scene} {cam} {i}→{j}: differs by {diff:e}");
        let frames: Vec<Value> =
            std::fs::read_to_string(out.join(scene).join("frames").join(format!("{cam}.jsonl")))
                .unwrap()
                .lines()
                .map(json)
                .collect();
        assert_eq!(frames.len(), stamps.len());
        assert!(
            frames[j]["image"]
                .as_str()
                .unwrap()
                .contains(&pick["cur_timestamp"].to_string())
        );
        assert!(root.join(frames[j]["image"].as_str().unwrap()).is_file());
    }
    let e = &expected["ego_relative_pose"];
    let body = tmp.path().join("body.tum");
    ok(&aftvo(&[
        "dataset",
        "export",
        "--data",
        s(&out),
        "--sequence",
        e["scene"].as_str().unwrap(),
        "--out",
        s(&body),
    ]));
    let a = pose_at_us(&body, e["prev_timestamp"].as_i64().unwrap());
    let b = pose_at_us(&body, e["cur_timestamp"].as_i64().unwrap());
    let diff = (a.relative_to(&b).matrix() - matrix(&e["T_prev_cur"]))
        .abs()
        .max();
    assert!(diff < 1e-9, "ego relative pose differs by {diff:e}");

    // The text view shows the frames too.
    let text = ok(&aftvo(&["dataset", "info", s(&out)]));
    assert!(
        text.contains("key frames") && text.contains("LIDAR_TOP"),
        "{text}"
    );
}

#[test]
fn nuscenes_selection_splits_and_merging() {
    let Some(root) = shared_data("nuscenes-mini-fixture") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("n");
    let run = |extra: &[&str]| {
        let mut args = vec![
            "dataset",
            "import",
            "nuscenes",
            "--root",
            s(&root),
            "--out",
            s(&out),
        ];
        args.extend(extra);
        aftvo(&args)
    };
    ok(&run(&[
        "--scenes",
        "scene-0757",
        "--cameras",
        "CAM_FRONT,CAM_BACK",
        "--as-split",
        "val",
    ]));
    ok(&run(&["--scenes", "scene-0553"]));
    let info = json(&ok(&aftvo(&["dataset", "info", s(&out), "--json"])));
    let names: Vec<&str> = info
        .as_array()
        .unwrap()
        .iter()
        .map(|q| q["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["scene-0757", "scene-0553"]);
    assert_eq!(info[0]["split"], "val");
    let cams: Vec<&str> = info[0]["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["camera"].as_str().unwrap())
        .collect();
    assert_eq!(cams, ["CAM_FRONT", "CAM_BACK", "LIDAR_TOP"]);
    let meta = json(&std::fs::read_to_string(out.join("scene-0757/meta.json")).unwrap());
    assert_eq!(meta["cameras"][1]["name"], "CAM_BACK");
    assert_eq!(meta["cameras"][1]["id"], 1);
    // The official lists: mini_val has no scene of the fixture.
    let e = fails(&run(&["--split", "mini_val"]));
    assert!(e.contains("no scene of the official mini_val list"), "{e}");
    let e = fails(&run(&["--split", "minival"]));
    assert!(e.contains("--split") && e.contains("mini_train"), "{e}");
    ok(&run(&["--split", "mini_train"]));
    let e = fails(&run(&["--scenes", "scene-9999"]));
    assert!(e.contains("--scenes") && e.contains("scene-0553"), "{e}");
    let e = fails(&run(&["--cameras", "CAM_TOP"]));
    assert!(e.contains("CAM_TOP") && e.contains("CAM_FRONT"), "{e}");
    // A fused method on an imported dataset says what is missing.
    let e = fails(&aftvo(&[
        "baseline",
        "interp",
        "--data",
        s(&out),
        "--split",
        "train",
        "--out",
        s(&tmp.path().join("o")),
    ]));
    assert!(e.contains("no measurements.jsonl"), "{e}");
    // Importing into a folder of something else is refused.
    let other = tmp.path().join("other");
    std::fs::create_dir_all(&other).unwrap();
    std::fs::write(other.join("notes.txt"), "mine").unwrap();
    let e = fails(&aftvo(&[
        "dataset",
        "import",
        "nuscenes",
        "--root",
        s(&root),
        "--out",
        s(&other),
    ]));
    assert!(e.contains("not an aftvo dataset"), "{e}");
}

/// Edits one table of a copy of the fixture.
fn edit_table(root: &Path, table: &str, f: impl FnOnce(&mut Vec<Value>)) {
    let p = root.join("v1.0-mini").join(format!("{table}.json"));
    let mut v: Vec<Value> = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(&p, serde_json::to_string_pretty(&v).unwrap()).unwrap();
}

fn fixture_copy(tmp: &Path, name: &str) -> Option<PathBuf> {
    let root = shared_data("nuscenes-mini-fixture")?;
    let dst = tmp.join(name);
    common::copy_dir(&root, &dst);
    // The shared files are read-only; the copies must be writable.
    for p in common::walk(&dst) {
        let mut perm = std::fs::metadata(&p).unwrap().permissions();
        #[allow(clippy::permissions_set_readonly_false)]
        perm.set_readonly(false);
        std::fs::set_permissions(&p, perm).unwrap();
    }
    Some(dst)
}

fn import_err(root: &Path, tmp: &Path) -> String {
    fails(&aftvo(&[
        "dataset",
        "import",
        "nuscenes",
        "--root",
        s(root),
        "--out",
        s(&tmp.join(format!(
            "out-{}",
            root.file_name().unwrap().to_string_lossy()
        ))),
    ]))
}

#[test]
fn broken_nuscenes_is_refused_naming_the_record() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let Some(r) = fixture_copy(t, "no-table") else {
        return;
    };
    std::fs::remove_file(r.join("v1.0-mini/ego_pose.json")).unwrap();
    let e = import_err(&r, t);
    assert!(e.contains("ego_pose.json: not found"), "{e}");

    let r = fixture_copy(t, "dangling-ego").unwrap();
    let mut token = String::new();
    edit_table(&r, "sample_data", |v| {
        let rec = v
            .iter_mut()
            .find(|x| x["filename"].as_str().unwrap().contains("CAM_FRONT"))
            .unwrap();
        token = rec["token"].as_str().unwrap().to_string();
        rec["ego_pose_token"] = "ffffffffffffffffffffffffffffffff".into();
    });
    let e = import_err(&r, t);
    assert!(e.contains(&format!("sample_data {token}: ego_pose_token ffffffffffffffffffffffffffffffff not found in ego_pose.json")), "{e}");

    let r = fixture_copy(t, "dangling-next").unwrap();
    edit_table(&r, "sample_data", |v| {
        let rec = v
            .iter_mut()
            .find(|x| {
                x["is_key_frame"] == true
                    && x["next"] != ""
                    && x["filename"].as_str().unwrap().contains("CAM_BACK")
            })
            .unwrap();
        token = rec["token"].as_str().unwrap().to_string();
        rec["next"] = "0123456789abcdef0123456789abcdef".into();
    });
    let e = import_err(&r, t);
    assert!(
        e.contains(&format!(
            "sample_data {token}: next 0123456789abcdef0123456789abcdef not found"
        )),
        "{e}"
    );

    let r = fixture_copy(t, "dangling-calib").unwrap();
    edit_table(&r, "sample_data", |v| {
        token = v[3]["token"].as_str().unwrap().to_string();
        v[3]["calibrated_sensor_token"] = "00000000000000000000000000000abc".into();
    });
    let e = import_err(&r, t);
    assert!(e.contains(&format!("sample_data {token}: calibrated_sensor_token 00000000000000000000000000000abc not found in calibrated_sensor.json")), "{e}");

    let r = fixture_copy(t, "bad-json").unwrap();
    let p = r.join("v1.0-mini/sample.json");
    let text = std::fs::read_to_string(&p).unwrap();
    std::fs::write(&p, &text[..text.len() / 2]).unwrap();
    let e = import_err(&r, t);
    assert!(e.contains("sample.json") && e.contains("line"), "{e}");

    let r = fixture_copy(t, "no-image").unwrap();
    let sweeps = r.join("sweeps/CAM_FRONT_LEFT");
    let victim = std::fs::read_dir(&sweeps)
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    std::fs::remove_file(&victim).unwrap();
    let e = import_err(&r, t);
    let name = victim.file_name().unwrap().to_string_lossy().into_owned();
    assert!(
        e.contains(&name)
            && e.contains("not found")
            && e.contains("sample_data")
            && e.contains("CAM_FRONT_LEFT"),
        "{e}"
    );
    // Without the check, the same copy imports (for a copy with the tables only).
    ok(&aftvo(&[
        "dataset",
        "import",
        "nuscenes",
        "--root",
        s(&r),
        "--no-image-check",
        "--out",
        s(&t.join("unchecked")),
    ]));
}

// ---- KITTI -----------------------------------------------------------------------------------

const FX: f64 = 718.856;
const CX: f64 = 607.1928;
const CY: f64 = 185.2157;

/// A projection matrix `K [I | t]` as calib.txt writes it.
fn p_line(key: &str, t: [f64; 3]) -> String {
    let k = [[FX, 0.0, CX], [0.0, FX, CY], [0.0, 0.0, 1.0]];
    let mut v = Vec::new();
    for row in k {
        v.extend(row);
        v.push(row[0] * t[0] + row[1] * t[1] + row[2] * t[2]);
    }
    let m = [
        v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8], v[9], v[10], v[11],
    ];
    format!("{key}: {}", m.map(|x| format!("{x:e}")).join(" "))
}

/// sequences/<seq>/{image_2,image_3}/*.png (all, or only the first), times.txt, calib.txt and
/// (optionally) poses/<seq>.txt.
fn kitti_tree(
    root: &Path,
    seq: &str,
    times: &str,
    poses: Option<&str>,
    all_images: bool,
) -> [[f64; 3]; 2] {
    let dir = root.join("sequences").join(seq);
    let n = times.lines().filter(|l| !l.trim().is_empty()).count();
    let t2 = [0.06, -0.001, 0.002];
    let t3 = [-0.47, 0.003, 0.005];
    for cam in ["image_2", "image_3"] {
        std::fs::create_dir_all(dir.join(cam)).unwrap();
        for i in 0..if all_images { n } else { 1 } {
            std::fs::write(
                dir.join(cam).join(format!("{i:06}.png")),
                aftvo_data::image::tiny_png(124, 37),
            )
            .unwrap();
        }
    }
    std::fs::write(dir.join("times.txt"), times).unwrap();
    let calib = [
        p_line("P0", [0.0; 3]),
        p_line("P1", [-0.54, 0.0, 0.0]),
        p_line("P2", t2),
        p_line("P3", t3),
        "Tr: 1 0 0 0 0 1 0 0 0 0 1 0".into(),
    ];
    std::fs::write(dir.join("calib.txt"), calib.join("\n") + "\n").unwrap();
    if let Some(p) = poses {
        std::fs::create_dir_all(root.join("poses")).unwrap();
        std::fs::write(root.join("poses").join(format!("{seq}.txt")), p).unwrap();
    }
    [t2, t3]
}

#[test]
fn kitti_tree_imports_exactly() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("kitti");
    let times = "0.000000e+00\n1.037359e-01\n2.073381e-01\n3.110096e-01\n";
    let poses = "1 0 0 0 0 1 0 0 0 0 1 0\n\
                 9.999978e-01 5.272628e-04 -2.066935e-03 -4.690294e-02 -5.296506e-04 9.999992e-01 -1.154865e-03 -2.839928e-02 2.066324e-03 1.155958e-03 9.999971e-01 8.586941e-01\n\
                 9.999910e-01 1.048972e-03 -4.131348e-03 -9.374345e-02 -1.058514e-03 9.999968e-01 -2.308104e-03 -5.676064e-02 4.128913e-03 2.312456e-03 9.999887e-01 1.716275e+00\n\
                 9.999796e-01 1.566466e-03 -6.198571e-03 -1.406429e-01 -1.587952e-03 9.999927e-01 -3.462706e-03 -8.515762e-02 6.193102e-03 3.472479e-03 9.999747e-01 2.574964e+00\n";
    let ts = kitti_tree(&root, "04", times, Some(poses), true);
    kitti_tree(&root, "13", times, None, true);
    let out = tmp.path().join("ds");
    let summary = json(&ok(&aftvo(&[
        "dataset",
        "import",
        "kitti",
        "--root",
        s(&root),
        "--sequences",
        "04,13",
        "--out",
        s(&out),
        "--json",
    ])));
    assert_eq!(summary["tables"]["poses"], 1);
    let meta = json(&std::fs::read_to_string(out.join("04/meta.json")).unwrap());
    let c = aftvo_data::kitti::cam0_to_body();
    for (k, cam) in ["image_2", "image_3"].iter().enumerate() {
        let m = &meta["cameras"][k];
        assert_eq!(m["name"], *cam);
        let t = ts[k];
        // Camera origin in camera 0's frame is −t; in the body (x fwd, y left, z up): (−t_z, t_x, t_y).
        let want = c.compose(&Pose::new(nalgebra::Matrix3::identity(), -Vector3::from(t)));
        let got: Vec<f64> = m["T_body_cam"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        let wm = want.matrix();
        for r in 0..4 {
            for col in 0..4 {
                assert!(
                    (got[r * 4 + col] - wm[(r, col)]).abs() < 1e-12,
                    "{cam} T_body_cam[{r}][{col}]: {} vs {}",
                    got[r * 4 + col],
                    wm[(r, col)]
                );
            }
        }
        assert!(
            (got[3] + t[2]).abs() < 1e-12
                && (got[7] - t[0]).abs() < 1e-12
                && (got[11] - t[1]).abs() < 1e-12
        );
        let k = &m["intrinsics"];
        assert_eq!(
            (
                k["fx"].as_f64(),
                k["fy"].as_f64(),
                k["cx"].as_f64(),
                k["cy"].as_f64()
            ),
            (Some(FX), Some(FX), Some(CX), Some(CY))
        );
        assert_eq!(
            (k["width"].as_u64(), k["height"].as_u64()),
            (Some(124), Some(37))
        );
    }
    // Baseline between the colour cameras.
    let base = (ts[0][0] - ts[1][0]).abs();
    assert!((base - 0.53).abs() < 1e-12);
    // Frame times in µs, image paths relative to the root.
    let frames: Vec<Value> = std::fs::read_to_string(out.join("04/frames/image_3.jsonl"))
        .unwrap()
        .lines()
        .map(json)
        .collect();
    let t_us: Vec<i64> = frames.iter().map(|f| f["t"].as_i64().unwrap()).collect();
    assert_eq!(t_us, [0, 103736, 207338, 311010]);
    assert_eq!(frames[2]["image"], "sequences/04/image_3/000002.png");
    // The ground truth: body frame = camera 0 turned to x forward, y left, z up, exactly.
    let gt = read_trajectory(
        &out.join("04/gt.kitti"),
        Some(Format::Kitti),
        Some(&out.join("04/gt_times.txt")),
    )
    .unwrap();
    let raw = aftvo_core::formats::parse_kitti(poses, Path::new("poses")).unwrap();
    for (g, r) in gt.poses.iter().zip(&raw.poses) {
        assert_eq!(
            g.translation,
            Vector3::new(r.translation.z, -r.translation.x, -r.translation.y)
        );
        assert_eq!(*g, c.compose(r).compose(&c.inverse()));
    }
    // Exported in KITTI's frames it is the input, digit for digit.
    let back = tmp.path().join("back.txt");
    ok(&aftvo(&[
        "dataset",
        "export",
        "--data",
        s(&out),
        "--sequence",
        "04",
        "--frame",
        "source",
        "--out",
        s(&back),
    ]));
    let b =
        aftvo_core::formats::parse_kitti(&std::fs::read_to_string(&back).unwrap(), &back).unwrap();
    assert_eq!(b.poses, raw.poses);
    // A camera's trajectory in KITTI's world: camera 0's pose composed with T_cam0_cam.
    let cam2 = tmp.path().join("cam2.tum");
    ok(&aftvo(&[
        "dataset",
        "export",
        "--data",
        s(&out),
        "--sequence",
        "04",
        "--camera",
        "image_2",
        "--frame",
        "source",
        "--out",
        s(&cam2),
    ]));
    let c2 = read_trajectory(&cam2, Some(Format::Tum), None).unwrap();
    for (p, r) in c2.poses.iter().zip(&raw.poses) {
        let want = r.translation + r.rotation * -Vector3::from(ts[0]);
        assert!((p.translation - want).norm() < 1e-9);
    }
    // Sequence 13 has no poses: frames, no ground truth.
    assert!(!out.join("13/gt.kitti").exists() && out.join("13/frames/image_2.jsonl").exists());
    let info = json(&ok(&aftvo(&["dataset", "info", s(&out), "--json"])));
    assert_eq!(info[0]["gt_poses"], 4);
    assert_eq!(info[1]["gt_poses"], 0);
    assert_eq!(info[0]["frames"][0]["frames"], 4);
    assert_eq!(info[0]["split"], "test");
}

#[test]
fn kitti_broken_trees_are_refused_naming_the_record() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("kitti");
    let times = "0\n0.1\n0.2\n";
    kitti_tree(
        &root,
        "00",
        times,
        Some("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 1\n1 0 0 0 0 1 0 0 0 0 1 2\n"),
        true,
    );
    let out = tmp.path().join("ds");
    let import = |extra: &[&str]| {
        let mut a = vec![
            "dataset",
            "import",
            "kitti",
            "--root",
            s(&root),
            "--sequences",
            "00",
            "--out",
            s(&out),
        ];
        a.extend(extra);
        aftvo(&a)
    };
    ok(&import(&[]));
    let calib = root.join("sequences/00/calib.txt");
    let good = std::fs::read_to_string(&calib).unwrap();
    // A truncated P3 line (line 4).
    let lines: Vec<&str> = good.lines().collect();
    let cut = lines[3].rsplit_once(' ').unwrap().0.to_string();
    std::fs::write(
        &calib,
        [lines[0], lines[1], lines[2], &cut, lines[4]].join("\n"),
    )
    .unwrap();
    let e = fails(&import(&[]));
    assert!(
        e.contains("calib.txt:4") && e.contains("P3 has 11 numbers, expected 12"),
        "{e}"
    );
    std::fs::write(&calib, [lines[0], lines[1], lines[2]].join("\n")).unwrap();
    let e = fails(&import(&[]));
    assert!(e.contains("calib.txt") && e.contains("no P3 line"), "{e}");
    std::fs::write(&calib, &good).unwrap();
    // A missing image names the sequence, camera and frame.
    std::fs::remove_file(root.join("sequences/00/image_3/000001.png")).unwrap();
    let e = fails(&import(&[]));
    assert!(
        e.contains("image_3/000001.png: not found") && e.contains("frame 1"),
        "{e}"
    );
    ok(&import(&["--no-image-check"]));
    // Poses and times that disagree; a missing sequence; an unknown camera.
    std::fs::write(root.join("sequences/00/times.txt"), "0\n0.1\n").unwrap();
    let e = fails(&import(&["--no-image-check"]));
    assert!(
        e.contains("poses/00.txt") && e.contains("3 poses for 2 frames"),
        "{e}"
    );
    let e = fails(&aftvo(&[
        "dataset",
        "import",
        "kitti",
        "--root",
        s(&root),
        "--sequences",
        "07",
        "--out",
        s(&out),
    ]));
    assert!(e.contains("sequences/07: not found"), "{e}");
    let e = fails(&import(&["--cameras", "image_9"]));
    assert!(e.contains("--cameras") && e.contains("image_0"), "{e}");
    let e = fails(&aftvo(&[
        "dataset",
        "import",
        "kitti",
        "--root",
        s(&tmp.path().join("nowhere")),
        "--sequences",
        "00",
        "--out",
        s(&out),
    ]));
    assert!(e.contains("nowhere"), "{e}");
}

#[test]
fn kitti_00_real_ground_truth_round_trips_and_evaluates_like_evo() {
    let Some(tr) = shared_data("trajectories") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("kitti");
    let gt_text = std::fs::read_to_string(tr.join("KITTI_00_gt.txt")).unwrap();
    let times = std::fs::read_to_string(tr.join("KITTI_00_gt_times.txt")).unwrap();
    kitti_tree(&root, "00", &times, Some(&gt_text), false);
    let out = tmp.path().join("ds");
    ok(&aftvo(&[
        "dataset",
        "import",
        "kitti",
        "--root",
        s(&root),
        "--sequences",
        "00",
        "--no-image-check",
        "--out",
        s(&out),
    ]));
    let back = tmp.path().join("00.txt");
    ok(&aftvo(&[
        "dataset",
        "export",
        "--data",
        s(&out),
        "--sequence",
        "00",
        "--frame",
        "source",
        "--out",
        s(&back),
    ]));
    let input = aftvo_core::formats::parse_kitti(&gt_text, Path::new("in")).unwrap();
    let output =
        aftvo_core::formats::parse_kitti(&std::fs::read_to_string(&back).unwrap(), &back).unwrap();
    assert_eq!(input.len(), 4541);
    let worst = input
        .poses
        .iter()
        .zip(&output.poses)
        .map(|(a, b)| (a.matrix() - b.matrix()).abs().max())
        .fold(0.0, f64::max);
    assert!(
        worst <= 1e-9,
        "exported ground truth differs from the input by {worst:e}"
    );
    // aftvo eval on the export = evo on the original poses (evo_reference.json).
    let reference: Vec<Value> =
        serde_json::from_str(&std::fs::read_to_string(tr.join("evo_reference.json")).unwrap())
            .unwrap();
    let case = reference
        .iter()
        .find(|c| c["name"] == "kitti00_orb_rpe1")
        .unwrap();
    let r = json(&ok(&aftvo(&[
        "eval",
        "rpe",
        "--gt",
        s(&back),
        "--est",
        s(&tr.join("KITTI_00_ORB.txt")),
        "--format",
        "kitti",
        "--json",
    ])));
    let (got, want) = (
        r["rmse"].as_f64().unwrap(),
        case["stats"]["rmse"].as_f64().unwrap(),
    );
    assert!((got - want).abs() <= 1e-9 * want, "RPE {got} vs evo {want}");
    // The body-frame ground truth (gt.kitti) has the same per-step motion sizes.
    let body = read_trajectory(
        &out.join("00/gt.kitti"),
        Some(Format::Kitti),
        Some(&out.join("00/gt_times.txt")),
    )
    .unwrap();
    let (rb, ri) = (body.relative_poses(), input.relative_poses());
    let worst = rb
        .iter()
        .zip(&ri)
        .map(|(a, b)| (a.translation.norm() - b.translation.norm()).abs())
        .fold(0.0, f64::max);
    assert!(worst < 1e-12, "{worst:e}");
    // An external VO's output becomes the imported sequence's measurements, and the baselines
    // run on it: ORB-SLAM2 (camera 0's poses) as camera image_2, dead-reckoned, evaluated in the
    // body frame, is within 2 % of ORB-SLAM2's own RPE (image_2 sits 6 cm beside camera 0).
    let ms = out.join("00/measurements.jsonl");
    ok(&aftvo(&[
        "measurements",
        "from-trajectory",
        "--traj",
        s(&tr.join("KITTI_00_ORB.txt")),
        "--format",
        "kitti",
        "--times",
        s(&tr.join("KITTI_00_gt_times.txt")),
        "--camera",
        "image_2",
        "--out",
        s(&ms),
    ]));
    let est = tmp.path().join("single");
    ok(&aftvo(&[
        "baseline",
        "single",
        "--data",
        s(&out),
        "--split",
        "test",
        "--camera",
        "image_2",
        "--out",
        s(&est),
    ]));
    let r = json(&ok(&aftvo(&[
        "eval",
        "rpe",
        "--gt",
        s(&out.join("00/gt.kitti")),
        "--gt-times",
        s(&out.join("00/gt_times.txt")),
        "--gt-format",
        "kitti",
        "--est",
        s(&est.join("00.tum")),
        "--json",
    ])));
    let single = r["rmse"].as_f64().unwrap();
    assert!(
        (single / want - 1.0).abs() < 0.02,
        "single camera on the import: {single} vs ORB-SLAM2 {want}"
    );
    // The camera's export at its frame times, in KITTI's world, is camera 0's pose moved by T_cam0_cam2.
    // Body frame: z up, so the drive is in the x-y plane (KITTI's y is down).
    let z_span = body
        .poses
        .iter()
        .map(|p| p.translation.z.abs())
        .fold(0.0, f64::max);
    let xy_span = body
        .poses
        .iter()
        .map(|p| p.translation.xy().norm())
        .fold(0.0, f64::max);
    assert!(z_span < 0.1 * xy_span, "z {z_span} vs xy {xy_span}");
}

#[test]
fn export_of_a_simulated_dataset_uses_the_measurement_times() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("sim");
    ok(&aftvo(&[
        "synth",
        "--preset",
        "nuscenes",
        "--sequences",
        "1",
        "--seconds",
        "4",
        "--seed",
        "3",
        "--out",
        s(&out),
    ]));
    let file = tmp.path().join("front.tum");
    ok(&aftvo(&[
        "dataset",
        "export",
        "--data",
        s(&out),
        "--sequence",
        "seq_0000",
        "--camera",
        "CAM_BACK",
        "--out",
        s(&file),
    ]));
    let cam = read_trajectory(&file, Some(Format::Tum), None).unwrap();
    let ms = aftvo_core::measurement::read_measurements(&out.join("seq_0000/measurements.jsonl"))
        .unwrap();
    let mut t: Vec<i64> = ms
        .iter()
        .filter(|m| m.camera == "CAM_BACK")
        .flat_map(|m| [m.t_prev, m.t])
        .collect();
    t.sort_unstable();
    t.dedup();
    assert_eq!(cam.stamps_us().unwrap(), t);
    let ds = aftvo_core::dataset::Dataset::open(&out).unwrap();
    let gt = ds.ground_truth("seq_0000").unwrap();
    let tbc = ds
        .meta("seq_0000")
        .unwrap()
        .camera("CAM_BACK")
        .unwrap()
        .pose();
    for (k, p) in cam.poses.iter().enumerate() {
        let want = gt
            .pose_at(cam.stamps_s.as_ref().unwrap()[k])
            .unwrap()
            .compose(&tbc);
        assert!((p.matrix() - want.matrix()).abs().max() < 1e-9);
    }
    // The rear camera looks backwards: its z axis is the body's −x.
    let r = tbc.rotation;
    assert!(r[(0, 2)] < -0.9, "{r}");
    let e = fails(&aftvo(&[
        "dataset",
        "export",
        "--data",
        s(&out),
        "--sequence",
        "seq_0000",
        "--camera",
        "CAM_UP",
        "--out",
        s(&file),
    ]));
    assert!(e.contains("no camera \"CAM_UP\""), "{e}");
    let e = fails(&aftvo(&[
        "dataset",
        "export",
        "--data",
        s(&out),
        "--sequence",
        "nope",
        "--out",
        s(&file),
    ]));
    assert!(e.contains("nope"), "{e}");
}
