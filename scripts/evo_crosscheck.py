#!/usr/bin/env python3
"""Differential test of `aftvo eval rpe|ape` against the evo toolkit (PyPI `evo`, 1.38).

It generates trajectory pairs with numpy (KITTI paths with six-digit rotations, TUM pairs at
different rates with jitter and a clock offset, an EuRoC ground truth with a TUM estimate), and,
when present, uses the real pairs in ../shared/data/trajectories. For every pair it runs a grid
of options (pose relations, delta units, all-pairs, alignments, association limits) through
evo's own library code exactly as `evo_rpe` / `evo_ape` chain it, and through the `aftvo` binary
with `--json`, and compares every statistic (relative error < 1e-6).

    python3 scripts/evo_crosscheck.py --aftvo target/release/aftvo
    python3 scripts/evo_crosscheck.py --aftvo target/release/aftvo --write-fixtures DIR

`--write-fixtures` also stores the generated trajectories and evo's numbers, so that
`cargo test` re-checks the same cases without evo installed
(crates/aftvo-core/tests/evo_cases.rs).

Exit status: 0 when every case agrees, 1 otherwise.
"""

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from evo.core import metrics, sync
from evo.core.metrics import PoseRelation, Unit
from evo.main_ape import ape as evo_ape
from evo.main_rpe import rpe as evo_rpe
from evo.tools import file_interface

RELATIONS = {
    "trans": PoseRelation.translation_part,
    "rot-deg": PoseRelation.rotation_angle_deg,
    "rot-rad": PoseRelation.rotation_angle_rad,
    "rot-part": PoseRelation.rotation_part,
    "full": PoseRelation.full_transformation,
    "point-distance": PoseRelation.point_distance,
    "point-distance-error-ratio": PoseRelation.point_distance_error_ratio,
}
UNITS = {"frames": Unit.frames, "m": Unit.meters, "deg": Unit.degrees, "rad": Unit.radians}
STATS = ["rmse", "mean", "median", "std", "min", "max", "sse"]


# ---- trajectory generation ---------------------------------------------------------------


def smooth_motion(t, rng, scale=1.0):
    """Positions and rotations of a smooth vehicle-like motion at times t (seconds)."""
    a = rng.uniform(0.05, 0.15, size=3)
    ph = rng.uniform(0, 2 * np.pi, size=6)
    x = scale * (8.0 * t + 20.0 * np.sin(a[0] * t + ph[0]))
    y = scale * (15.0 * np.sin(a[1] * t + ph[1]) + 0.5 * t)
    z = scale * (1.5 * np.sin(a[2] * t + ph[2]))
    yaw = 0.8 * np.sin(0.07 * t + ph[3]) + 0.02 * t
    pitch = 0.05 * np.sin(0.3 * t + ph[4])
    roll = 0.04 * np.sin(0.5 * t + ph[5])
    rot = Rotation.from_euler("zyx", np.stack([yaw, pitch, roll], axis=1))
    return np.stack([x, y, z], axis=1), rot


def drifted(xyz, rot, rng, scale=1.02, trans_noise=0.02, rot_noise=0.002):
    """An estimate: the ground truth's relative motions, scaled, with noise, re-composed."""
    mats = np.zeros((len(xyz), 4, 4))
    mats[:, :3, :3] = rot.as_matrix()
    mats[:, :3, 3] = xyz
    mats[:, 3, 3] = 1.0
    out = [np.eye(4)]
    out[0][:3, :3] = Rotation.from_rotvec(rng.normal(0, 0.01, 3)).as_matrix() @ mats[0][:3, :3]
    out[0][:3, 3] = mats[0][:3, 3] + rng.normal(0, 0.5, 3)
    for i in range(1, len(mats)):
        rel = np.linalg.inv(mats[i - 1]) @ mats[i]
        noisy = np.eye(4)
        noisy[:3, :3] = rel[:3, :3] @ Rotation.from_rotvec(rng.normal(0, rot_noise, 3)).as_matrix()
        noisy[:3, 3] = scale * rel[:3, 3] + rng.normal(0, trans_noise, 3)
        out.append(out[-1] @ noisy)
    return np.array(out)


def to_mats(xyz, rot):
    m = np.zeros((len(xyz), 4, 4))
    m[:, :3, :3] = rot.as_matrix()
    m[:, :3, 3] = xyz
    m[:, 3, 3] = 1
    return m


def write_kitti(path, mats):
    with open(path, "w") as f:
        for m in mats:
            f.write(" ".join(f"{v:.6e}" for v in m[:3, :].reshape(-1)) + "\n")


def write_tum(path, stamps, mats, header=True):
    q = Rotation.from_matrix(mats[:, :3, :3]).as_quat()  # x y z w
    with open(path, "w") as f:
        if header:
            f.write("# timestamp tx ty tz qx qy qz qw\n")
        for t, m, qq in zip(stamps, mats, q):
            p = m[:3, 3]
            f.write(f"{t:.6f} {p[0]:.6f} {p[1]:.6f} {p[2]:.6f} {qq[0]:.7f} {qq[1]:.7f} {qq[2]:.7f} {qq[3]:.7f}\n")


def write_euroc(path, stamps, mats):
    q = Rotation.from_matrix(mats[:, :3, :3]).as_quat()
    with open(path, "w") as f:
        f.write("#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z [],v_x\n")
        for t, m, qq in zip(stamps, mats, q):
            p = m[:3, 3]
            f.write(f"{int(round(t * 1e9))},{p[0]:.6f},{p[1]:.6f},{p[2]:.6f},{qq[3]:.7f},{qq[0]:.7f},{qq[1]:.7f},{qq[2]:.7f},0.0\n")


def generate(out_dir, seed=7):
    """Writes the synthetic pairs into out_dir and returns their descriptions."""
    rng = np.random.default_rng(seed)
    out_dir.mkdir(parents=True, exist_ok=True)
    pairs = []

    # 1. KITTI: 420 frames at 10 Hz (~ 400 m), rotations rounded to six digits.
    t = np.arange(420) * 0.1
    xyz, rot = smooth_motion(t, rng)
    gt = to_mats(xyz, rot)
    est = drifted(xyz, rot, rng)
    write_kitti(out_dir / "synth_kitti_gt.txt", gt)
    write_kitti(out_dir / "synth_kitti_est.txt", est)
    pairs.append(dict(name="synth_kitti", gt="synth_kitti_gt.txt", est="synth_kitti_est.txt", gt_format="kitti", est_format="kitti"))

    # 2. TUM: ground truth at 50 Hz, estimate at ~20 Hz with jitter, a start delay and a clock offset.
    t_gt = 100.0 + np.arange(1200) * 0.02
    xyz, rot = smooth_motion(t_gt - 100.0, rng, scale=0.2)
    gt = to_mats(xyz, rot)
    t_est = 100.3 + np.arange(400) * 0.05 + rng.uniform(-0.004, 0.004, 400)
    idx = np.searchsorted(t_gt, t_est).clip(0, len(t_gt) - 1)
    est = drifted(xyz[idx], Rotation.from_matrix(gt[idx, :3, :3]), rng, scale=0.97, trans_noise=0.005)
    write_tum(out_dir / "synth_tum_gt.txt", t_gt, gt)
    write_tum(out_dir / "synth_tum_est.txt", t_est, est, header=False)
    write_tum(out_dir / "synth_tum_est_offset.txt", t_est + 0.5, est)
    pairs.append(dict(name="synth_tum", gt="synth_tum_gt.txt", est="synth_tum_est.txt", gt_format="tum", est_format="tum"))
    pairs.append(dict(name="synth_tum_offset", gt="synth_tum_gt.txt", est="synth_tum_est_offset.txt", gt_format="tum", est_format="tum", offset=-0.5))

    # 3. EuRoC ground truth with a TUM estimate.
    write_euroc(out_dir / "synth_euroc_gt.csv", t_gt, gt)
    pairs.append(dict(name="synth_euroc", gt="synth_euroc_gt.csv", est="synth_tum_est.txt", gt_format="euroc", est_format="tum"))
    return pairs


def shared_pairs(shared):
    d = shared / "data" / "trajectories"
    if not d.is_dir():
        return []
    return [
        dict(name="kitti00_orb", where=str(d), gt="KITTI_00_gt.txt", est="KITTI_00_ORB.txt", gt_format="kitti", est_format="kitti"),
        dict(name="fr2desk_orb", where=str(d), gt="fr2_desk_groundtruth.txt", est="fr2_desk_ORB.txt", gt_format="tum", est_format="tum"),
    ]


# ---- option grid -------------------------------------------------------------------------


def option_grid(pair):
    """Option sets for one pair (kept small for the large real pairs)."""
    big = pair["name"].startswith(("kitti00", "fr2desk"))
    grid = []
    for rel in ["trans", "rot-deg", "rot-rad", "rot-part", "full", "point-distance", "point-distance-error-ratio"]:
        grid.append(dict(metric="rpe", relation=rel, delta=1, delta_unit="frames"))
    grid += [
        dict(metric="rpe", relation="trans", delta=5, delta_unit="frames"),
        dict(metric="rpe", relation="rot-deg", delta=3, delta_unit="frames", all_pairs=True),
        dict(metric="rpe", relation="trans", delta=10, delta_unit="m"),
        dict(metric="rpe", relation="trans", delta=20, delta_unit="m", all_pairs=not big),
        dict(metric="rpe", relation="rot-deg", delta=5, delta_unit="deg"),
        dict(metric="rpe", relation="trans", delta=0.1, delta_unit="rad"),
        dict(metric="rpe", relation="trans", delta=1, delta_unit="frames", align="sim3"),
        dict(metric="rpe", relation="full", delta=2, delta_unit="frames", align="scale", pairs_from_reference=True),
    ]
    if not big:
        grid.append(dict(metric="rpe", relation="rot-deg", delta=10, delta_unit="deg", all_pairs=True))
    for rel in ["trans", "rot-deg", "rot-rad", "rot-part", "full", "point-distance"]:
        for align in ["none", "se3", "sim3", "scale", "origin"]:
            if rel != "trans" and align in ("scale",):
                continue
            grid.append(dict(metric="ape", relation=rel, align=align))
    # KITTI 00 starts with a straight 40 m: aligning on its first 50 poses is so ill-conditioned
    # that any two SVD implementations differ by ~1e-6 there; 500 poses include the first turn.
    grid.append(dict(metric="ape", relation="trans", align="se3", n_to_align=500 if big else 50))
    if pair["gt_format"] != "kitti":
        grid.append(dict(metric="ape", relation="trans", align="se3", max_diff=0.002))
        grid.append(dict(metric="rpe", relation="trans", delta=1, delta_unit="frames", max_diff=0.03))
    return grid


def load(path, fmt):
    if fmt == "kitti":
        return file_interface.read_kitti_poses_file(str(path))
    if fmt == "tum":
        return file_interface.read_tum_trajectory_file(str(path))
    return file_interface.read_euroc_csv_trajectory(str(path))


def evo_stats(pair, base, opt):
    """evo's numbers, with the same chain as evo's CLI (load → sync → align → metric)."""
    ref = load(base / pair["gt"], pair["gt_format"])
    est = load(base / pair["est"], pair["est_format"])
    max_diff = opt.get("max_diff", 0.01)
    offset = pair.get("offset", 0.0)
    if hasattr(ref, "timestamps") and hasattr(est, "timestamps"):
        ref, est = sync.associate_trajectories(ref, est, max_diff=max_diff, offset_2=offset)
    align = opt.get("align", "none")
    kw = dict(
        align=align in ("se3", "sim3"),
        correct_scale=align in ("sim3", "scale"),
        align_origin=align == "origin",
        n_to_align=opt.get("n_to_align", -1),
    )
    rel = RELATIONS[opt["relation"]]
    if opt["metric"] == "rpe":
        res = evo_rpe(
            ref, est, rel,
            delta=opt["delta"], delta_unit=UNITS[opt["delta_unit"]],
            all_pairs=opt.get("all_pairs", False),
            pairs_from_reference=opt.get("pairs_from_reference", False),
            **kw,
        )
    else:
        res = evo_ape(ref, est, rel, **kw)
    stats = {k: float(res.stats[k]) for k in STATS}
    stats["n"] = int(len(res.np_arrays["error_array"]))
    return stats


def aftvo_args(pair, base, opt):
    a = [opt["metric"], "--gt", str(base / pair["gt"]), "--est", str(base / pair["est"]),
         "--gt-format", pair["gt_format"], "--est-format", pair["est_format"],
         "--relation", opt["relation"], "--json"]
    if opt["metric"] == "rpe":
        a += ["--delta", str(opt["delta"]), "--delta-unit", opt["delta_unit"]]
        if opt.get("all_pairs"):
            a.append("--all-pairs")
        if opt.get("pairs_from_reference"):
            a.append("--pairs-from-reference")
    a += ["--align", opt.get("align", "none")]
    if "n_to_align" in opt:
        a += ["--n-to-align", str(opt["n_to_align"])]
    if "max_diff" in opt:
        a += ["--max-diff", str(opt["max_diff"])]
    if "offset" in pair:
        a += ["--offset", str(pair["offset"])]
    return a


def rel_err(a, b, scale):
    """Relative error of a against b; values that are rounding noise next to the case's largest
    statistic (`scale`, e.g. the zero error of an origin-aligned first pose) are compared to
    1e-7 of it instead of to themselves."""
    if a == b:
        return 0.0
    if math.isnan(a) and math.isnan(b):
        return 0.0
    return abs(a - b) / max(abs(b), 1e-7 * scale, 1e-300)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--aftvo", default="target/release/aftvo", help="the aftvo binary")
    ap.add_argument("--shared", default=str(Path(__file__).resolve().parents[2] / "shared"))
    ap.add_argument("--write-fixtures", metavar="DIR", help="store generated trajectories and evo's numbers in DIR")
    ap.add_argument("--tolerance", type=float, default=1e-6)
    args = ap.parse_args()

    fixture_dir = Path(args.write_fixtures) if args.write_fixtures else None
    tmp = tempfile.TemporaryDirectory()
    gen_dir = fixture_dir or Path(tmp.name)
    pairs = generate(gen_dir)
    for p in pairs:
        p["where"] = str(gen_dir)
    shared = shared_pairs(Path(args.shared))
    if not shared:
        if os.environ.get("CI") == "true":
            print(f"FAIL: no shared trajectories under {args.shared} (CI=true needs the real pairs)")
            return 1
        print(f"note: {args.shared}/data/trajectories not found; checking the generated pairs only")
    pairs += shared

    failures, cases, fixtures = 0, 0, []
    compared = {}
    for pair in pairs:
        base = Path(pair["where"])
        compared[pair["name"]] = 0
        for opt in option_grid(pair):
            cases += 1
            label = f"{pair['name']} {json.dumps(opt, sort_keys=True)}"
            try:
                theirs = evo_stats(pair, base, opt)
            except Exception as e:  # evo refuses some inputs (e.g. is_so3 checks); then aftvo is not compared
                print(f"skip (evo raised {type(e).__name__}: {e}) {label}")
                cases -= 1
                continue
            proc = subprocess.run([args.aftvo, "eval"] + aftvo_args(pair, base, opt), capture_output=True, text=True)
            if proc.returncode != 0:
                print(f"FAIL {label}: aftvo exited {proc.returncode}: {proc.stderr.strip()}")
                failures += 1
                continue
            ours = json.loads(proc.stdout)
            scale = max(abs(theirs[k]) for k in ("max", "rmse"))
            worst = max(rel_err(ours[k], theirs[k], scale) for k in STATS)
            ok = ours["n"] == theirs["n"] and worst < args.tolerance
            compared[pair["name"]] += 1
            print(f"{'ok  ' if ok else 'FAIL'} {label}: n={ours['n']}/{theirs['n']} worst rel err {worst:.1e}")
            failures += 0 if ok else 1
            if fixture_dir is not None and not pair["name"].startswith(("kitti00", "fr2desk")):
                fixtures.append(dict(pair={k: v for k, v in pair.items() if k != "where"}, options=opt, evo=theirs))
    if fixture_dir is not None:
        import evo
        doc = dict(generated_by="scripts/evo_crosscheck.py --write-fixtures", evo_version=evo.__version__, cases=fixtures)
        (fixture_dir / "cases.json").write_text(json.dumps(doc, indent=1) + "\n")
        print(f"wrote {len(fixtures)} cases to {fixture_dir / 'cases.json'}")
    # A check that compared nothing has not checked anything.
    for name, n in compared.items():
        if n == 0:
            print(f"FAIL {name}: evo refused every option set, nothing was compared")
            failures += 1
    if cases == 0:
        print("FAIL: no case was compared")
        return 1
    print(f"{cases - failures} passed, {failures} failed ({len(compared)} pairs, {len(shared)} of them real)")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
