#!/usr/bin/env python3
"""RPE of several methods' trajectories on the sequences of a dataset split, via `aftvo eval rpe`.

    python3 scripts/compare_rpe.py --aftvo target/release/aftvo --data DIR --split test \\
        AFT=fused/ CAM_FRONT=single_front/ ...

Each METHOD=FOLDER holds <sequence>.tum files (as `aftvo fuse` and `aftvo baseline single` write
them). For every sequence the RPE (translation, delta 1 query, evo's definition) against the
sequence's gt.tum is computed; the table shows the pooled RMSE over all pairs of the split
(sqrt(Σ sse / Σ n)), the mean of the per-sequence RMSEs, the max, and mean ± std of the errors —
and beside them the whole-trajectory figures of `aftvo eval whole`, averaged over sequences: APE
after SE(3) alignment, RPE over 50 m, heading drift (°) and path-length error (%).
Only the standard library is needed.
"""

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--aftvo", default="target/release/aftvo")
    ap.add_argument("--data", required=True)
    ap.add_argument("--split", default="test")
    ap.add_argument("--relation", default="trans")
    ap.add_argument("--json", action="store_true", help="print the table as JSON")
    ap.add_argument("methods", nargs="+", metavar="METHOD=FOLDER")
    a = ap.parse_args()
    data = Path(a.data)
    index = json.loads((data / "dataset.json").read_text())
    seqs = [s["name"] for s in index["sequences"] if s["split"] == a.split]
    rows = []
    for spec in a.methods:
        name, _, folder = spec.partition("=")
        n = sse = 0
        rmses, maxes, sums, whole = [], [], 0.0, []
        for s in seqs:
            est = Path(folder) / f"{s}.tum"
            if not est.exists():
                print(f"{name}: missing {est}", file=sys.stderr)
                return 1
            out = subprocess.run([a.aftvo, "eval", "rpe", "--gt", str(data / s / "gt.tum"), "--est", str(est),
                                  "--relation", a.relation, "--json"], capture_output=True, text=True)
            if out.returncode != 0:
                print(f"{name} {s}: {out.stderr.strip()}", file=sys.stderr)
                return 1
            r = json.loads(out.stdout)
            w = subprocess.run([a.aftvo, "eval", "whole", "--gt", str(data / s / "gt.tum"), "--est", str(est),
                                "--json"], capture_output=True, text=True)
            if w.returncode != 0:
                print(f"{name} {s}: {w.stderr.strip()}", file=sys.stderr)
                return 1
            whole.append(json.loads(w.stdout))
            n += r["n"]
            sse += r["sse"]
            sums += r["mean"] * r["n"]
            rmses.append(r["rmse"])
            maxes.append(r["max"])
        mean = sums / n
        var = sse / n - mean * mean
        avg = lambda k: sum(x[k] for x in whole if x[k] is not None) / max(1, sum(x[k] is not None for x in whole))
        rows.append(dict(method=name, sequences=len(seqs), pairs=n, rmse=math.sqrt(sse / n),
                         mean_seq_rmse=sum(rmses) / len(rmses), max=max(maxes), mean=mean, std=math.sqrt(max(var, 0.0)),
                         ape_m=avg("ape_m"), rpe_50m_m=avg("rpe_50m_m"), heading_deg=avg("heading_deg"),
                         path_err_pct=100 * sum(abs(x["path_ratio"] - 1) for x in whole) / len(whole)))
    if a.json:
        print(json.dumps(rows, indent=1))
        return 0
    print(f"RPE ({a.relation}, delta 1 query) on {len(seqs)} {a.split} sequences of {data}")
    print(f"{'method':<18} {'RMSE':>9} {'seq RMSE':>9} {'max':>9} {'mean ± std':>20} {'pairs':>7}"
          f" {'APE':>8} {'RPE/50m':>8} {'heading':>8} {'path err':>9}")
    for r in sorted(rows, key=lambda r: r["rmse"]):
        print(f"{r['method']:<18} {r['rmse']:>9.5f} {r['mean_seq_rmse']:>9.5f} {r['max']:>9.5f} "
              f"{r['mean']:>9.5f} ± {r['std']:<8.5f} {r['pairs']:>7}"
              f" {r['ape_m']:>8.3f} {r['rpe_50m_m']:>8.3f} {r['heading_deg']:>7.2f}° {r['path_err_pct']:>8.2f}%")
    return 0


if __name__ == "__main__":
    sys.exit(main())
