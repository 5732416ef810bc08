#!/usr/bin/env python3
"""Whole-trajectory figures of estimates on a dataset's test split, per method, averaged over
sequences: APE (SE(3)-aligned, RMSE), RPE over 50 m (origin-aligned, RMSE), absolute heading
error of the last pose relative to the first (yaw, degrees) and path length / true path length.

  python3 scripts/whole_trajectory.py --aftvo target/release/aftvo --data demo-out/data \
      --traj demo-out/traj single ekf interp aft
"""
import argparse, json, math, subprocess


def yaw(qx, qy, qz, qw):
    return math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))


def read(path):
    return [[float(x) for x in l.split()] for l in open(path) if l.strip() and not l.startswith("#")]


def length(t):
    return sum(math.dist(t[i][1:4], t[i + 1][1:4]) for i in range(len(t) - 1))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--aftvo", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--traj", required=True, help="folder with <method>/<sequence>.tum")
    ap.add_argument("methods", nargs="+")
    a = ap.parse_args()

    def ev(args):
        out = subprocess.run([a.aftvo, "eval"] + args + ["--json"], capture_output=True, text=True)
        return json.loads(out.stdout) if out.returncode == 0 else None

    index = json.load(open(f"{a.data}/dataset.json"))
    test = [e["name"] for e in index["sequences"] if e["split"] == "test"]
    mean = lambda v: sum(v) / len(v) if v else float("nan")
    print("method   APE_se3_m  RPE_50m_m  heading_deg  path_ratio")
    for m in a.methods:
        ape, d50, head, ratio = [], [], [], []
        for n in test:
            gt, est = f"{a.data}/{n}/gt.tum", f"{a.traj}/{m}/{n}.tum"
            ape.append(ev(["ape", "--gt", gt, "--est", est, "--align", "se3"])["rmse"])
            r = ev(["rpe", "--gt", gt, "--est", est, "--delta", "50", "--delta-unit", "m", "--align", "origin"])
            if r:
                d50.append(r["rmse"])
            g, e = read(gt), read(est)
            by_t = {round(x[0], 4): x for x in g}
            g0, g1 = by_t.get(round(e[0][0], 4)), by_t.get(round(e[-1][0], 4))
            if g0 and g1:
                err = (yaw(*e[-1][4:8]) - yaw(*e[0][4:8])) - (yaw(*g1[4:8]) - yaw(*g0[4:8]))
                head.append(abs(math.degrees((err + math.pi) % (2 * math.pi) - math.pi)))
            span = [x for x in g if e[0][0] - 1e-6 <= x[0] <= e[-1][0] + 1e-6]
            ratio.append(length(e) / max(length(span), 1e-9))
        print(f"{m:8s} {mean(ape):9.3f}  {mean(d50):9.3f}  {mean(head):11.1f}  {mean(ratio):10.3f}")


if __name__ == "__main__":
    main()
