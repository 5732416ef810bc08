#!/usr/bin/env python3
"""MDN-VO trained in PyTorch on an aftvo rendered dataset: the learning behaviour's reference.

The same network as aftvo's small configuration (FlowNetS-BN ×0.25 → 1×1 reduction flattened →
camera code → 2 × LSTM 128 → mixture head; `scripts/mdn_torch_crosscheck.py` shows burn computes
the same outputs and gradients), the same data (frames resized to 80 × 45 by 2 × 2 averaging, the
camera-frame motion of each pair from the rendered dataset's `truth`), the same clips (6 pairs,
batch 8, photometric jitter, left–right mirroring) and per-camera target standardisation, Adam.
It answers "does this network learn the motion at this budget?" without burn in the loop, e.g.:

    python3 scripts/mdn_torch_train.py data/img48 --loss nll              # the paper's loss alone
    python3 scripts/mdn_torch_train.py data/img48 --loss both --lam 5     # aftvo's default
    python3 scripts/mdn_torch_train.py data/img48 --loss both --cameras CAM_FRONT

It prints, every --eval-every steps, each test camera's translation RMSE (m) beside its mean
motion and its rotation RMSE (mrad). Needs `pip install torch numpy` (and `pillow` for speed);
the dataset from
`aftvo synth --images` (PNG frames of 160 × 90, measurements with `truth`).
"""

import argparse
import json
import math
import struct
import time
import zlib
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

LAYERS = [("conv1", 6, 64, 7, 2), ("conv2", 64, 128, 5, 2), ("conv3", 128, 256, 5, 2),
          ("conv3_1", 256, 256, 3, 1), ("conv4", 256, 512, 3, 2), ("conv4_1", 512, 512, 3, 1),
          ("conv5", 512, 512, 3, 2), ("conv5_1", 512, 512, 3, 1), ("conv6", 512, 1024, 3, 2),
          ("conv6_1", 1024, 1024, 3, 1)]
FLOWNET_MEAN = torch.tensor([0.45, 0.432, 0.411])


def read_png(path):
    """PNG → uint8 [H, W, 3]: Pillow when installed, else a plain decoder of 8-bit RGB/RGBA
    non-interlaced PNGs (what aftvo's renderer writes; ~0.15 s a frame, once: frames are cached)."""
    try:
        from PIL import Image
        return np.asarray(Image.open(path).convert("RGB"))
    except ImportError:
        pass
    data = Path(path).read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path}: not a PNG"
    i, idat, w = 8, b"", None
    while i < len(data):
        n, kind = struct.unpack(">I4s", data[i:i + 8])
        body = data[i + 8:i + 8 + n]
        if kind == b"IHDR":
            w, h, depth, color, _, _, interlace = struct.unpack(">IIBBBBB", body)
            assert depth == 8 and color in (2, 6) and interlace == 0, f"{path}: unsupported PNG"
            bpp = 3 if color == 2 else 4
        elif kind == b"IDAT":
            idat += body
        i += 12 + n
    raw = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(h, 1 + w * bpp)
    out = np.zeros((h, w * bpp), np.int32)
    for y in range(h):
        f, line = raw[y, 0], raw[y, 1:].astype(np.int32)
        up = out[y - 1] if y > 0 else np.zeros(w * bpp, np.int32)
        if f == 0:
            out[y] = line
        elif f == 2:
            out[y] = (line + up) & 255
        else:  # sub, average, Paeth depend on the left neighbour: pixel by pixel
            row = out[y]
            for x in range(w * bpp):
                a = row[x - bpp] if x >= bpp else 0
                b, c = up[x], (up[x - bpp] if x >= bpp else 0)
                if f == 1:
                    p = a
                elif f == 3:
                    p = (a + b) // 2
                else:
                    pa, pb, pc = abs(b - c), abs(a - c), abs(a + b - 2 * c)
                    p = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                row[x] = (line[x] + p) & 255
    return out.reshape(h, w, bpp)[:, :, :3].astype(np.uint8)


def load(root, cache):
    """Every camera stream: frames at 80 × 45 (uint8), targets, split, camera, condition."""
    root, cache = Path(root), Path(cache)
    cache.mkdir(parents=True, exist_ok=True)
    ds = json.loads((root / "dataset.json").read_text())
    streams = []
    for s in ds["sequences"]:
        name = s["name"]
        truth = {}
        for line in open(root / name / "measurements.jsonl"):
            m = json.loads(line)
            if "truth" in m:
                truth[(m["camera"], m["t_prev"], m["t"])] = m["truth"]
        for f in sorted((root / name / "frames").glob("*.jsonl")):
            cam = f.stem
            c = cache / f"{name}_{cam}.npz"
            if not c.exists():
                fr = [json.loads(l) for l in open(f)]
                ims = np.stack([read_png(root / x["image"]).reshape(45, 2, 80, 2, 3).mean((1, 3)).round()
                                .astype(np.uint8) for x in fr])
                tg = [truth.get((cam, fr[i]["t"], fr[i + 1]["t"])) for i in range(len(fr) - 1)]
                ok = np.array([t is not None for t in tg])
                y = np.array([t if t is not None else [0.0] * 6 for t in tg], np.float32)
                np.savez_compressed(c, ims=ims, y=y, ok=ok)
            d = np.load(c)
            streams.append(dict(ims=d["ims"], y=d["y"], ok=d["ok"], camera=cam, split=s["split"]))
    return streams


def ch(c, width):
    return 6 if c == 6 else max(4, round(c * width))


class MdnVo(nn.Module):
    def __init__(self, slots=8, width=0.25, reduce=64, hidden=128, layers=2, dropout=0.1, x=3, floor=0.01):
        super().__init__()
        self.convs = nn.ModuleList()
        self.bns = nn.ModuleList()
        h, w = 45, 80
        for _, i, o, k, s in LAYERS:
            self.convs.append(nn.Conv2d(ch(i, width), ch(o, width), k, s, (k - 1) // 2, bias=False))
            self.bns.append(nn.BatchNorm2d(ch(o, width)))
            if s == 2:
                h, w = (h + 1) // 2, (w + 1) // 2
        self.red = nn.Conv2d(ch(1024, width), reduce, 1)
        self.slots, self.x, self.floor = slots, x, floor
        self.drop = nn.Dropout(dropout)
        self.lstm = nn.LSTM(reduce * h * w + slots + 1, hidden, layers, batch_first=True, dropout=dropout)
        self.head = nn.Linear(hidden, 13 * x)

    def forward(self, pairs, slots, mirrored, l):
        f = pairs
        for conv, bn in zip(self.convs, self.bns):
            f = F.leaky_relu(bn(conv(f)), 0.1)
        f = F.leaky_relu(self.red(f), 0.1).flatten(1)
        b = len(slots)
        seq = self.drop(f.reshape(b, l, -1))
        code = torch.zeros(b, l, self.slots + 1)
        for i, (s, m) in enumerate(zip(slots, mirrored)):
            code[i, :, s] = 1.0
            code[i, :, self.slots] = float(m)
        out = self.head(self.lstm(torch.cat([seq, code], 2))[0])
        x = self.x
        return (F.log_softmax(out[..., :x], -1), out[..., x:7 * x].reshape(b, l, x, 6),
                F.softplus(out[..., 7 * x:13 * x].reshape(b, l, x, 6)) + self.floor)


def nll(log_w, mu, sigma, y):
    z = (y.unsqueeze(2) - mu) / sigma
    comp = -0.5 * (z ** 2).sum(-1) - sigma.log().sum(-1) - 3.0 * math.log(2 * math.pi)
    return -torch.logsumexp(log_w + comp, -1)


def stack(ims, idx, flip=False, gain=1.0, offset=0.0):
    a = torch.from_numpy(ims[idx]).float() / 255
    b = torch.from_numpy(ims[idx + 1]).float() / 255
    x = torch.cat([(a * gain + offset).clamp(0, 1) - FLOWNET_MEAN,
                   (b * gain + offset).clamp(0, 1) - FLOWNET_MEAN], -1).permute(0, 3, 1, 2)
    return x.flip(-1) if flip else x


def evaluate(net, test, slot, mean, std):
    net.eval()
    rows = {}
    with torch.no_grad():
        for s in test:
            n, k = len(s["ok"]), slot[s["camera"]]
            idx = np.arange(n)
            pairs = torch.cat([stack(s["ims"], idx[i:i + 64]) for i in range(0, n, 64)])
            log_w, mu, _ = net(pairs, [k], [False], n)  # one stream, the state carried along it
            m = (log_w.exp().unsqueeze(-1) * mu).sum(2)[0] * std[k] + mean[k]
            y, ok = torch.from_numpy(s["y"]), torch.from_numpy(s["ok"])
            r = rows.setdefault(s["camera"], [[], [], []])
            r[0].append(((m[ok, :3] - y[ok, :3]) ** 2).sum(1))
            r[1].append(((mean[k, :3] - y[ok, :3]) ** 2).sum(1))
            r[2].append(((m[ok, 3:] - y[ok, 3:]) ** 2).sum(1))
    for cam, (t, base, r) in sorted(rows.items()):
        rms = lambda v: torch.cat(v).mean().sqrt().item()
        print(f"  {cam:16s} t {rms(t):.4f} m (mean motion {rms(base):.4f})  r {1e3 * rms(r):.2f} mrad", flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("data")
    ap.add_argument("--cache", default="/tmp/aftvo-mdn-torch-cache")
    ap.add_argument("--cameras", default="", help="comma-separated; default every camera")
    ap.add_argument("--loss", choices=["nll", "mse", "both"], default="both")
    ap.add_argument("--lam", type=float, default=5.0, help="weight of the mean's squared error with --loss both")
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--eval-every", type=int, default=300)
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    rng = np.random.default_rng(a.seed)
    streams = load(a.data, a.cache)
    if a.cameras:
        keep = a.cameras.split(",")
        streams = [s for s in streams if s["camera"] in keep]
    train = [s for s in streams if s["split"] == "train"]
    test = [s for s in streams if s["split"] == "test"]
    cams = sorted({s["camera"] for s in train})
    slot = {c: i for i, c in enumerate(cams)}
    mean, std = torch.zeros(len(cams), 6), torch.ones(len(cams), 6)
    for c in cams:
        ys = np.concatenate([s["y"][s["ok"]] for s in train if s["camera"] == c])
        mean[slot[c]] = torch.from_numpy(ys.mean(0))
        std[slot[c]] = torch.from_numpy(np.maximum(ys.std(0), 1e-6))
    l, batch = 6, 8
    starts = [(i, j) for i, s in enumerate(train) for j in range(len(s["ok"]) - l + 1) if s["ok"][j:j + l].all()]
    net = MdnVo()
    opt = torch.optim.Adam(net.parameters(), lr=a.lr, betas=(0.9, 0.999))
    mirror = torch.tensor([-1.0, 1, 1, 1, -1, -1])
    t0, avg = time.time(), None
    for step in range(1, a.steps + 1):
        net.train()
        xs, ys, slots, flips = [], [], [], []
        for _ in range(batch):
            i, j = starts[rng.integers(len(starts))]
            s, flip = train[i], bool(rng.random() < 0.5)
            xs.append(stack(s["ims"], np.arange(j, j + l), flip, rng.uniform(0.8, 1.2), rng.uniform(-0.1, 0.1)))
            y = torch.from_numpy(s["y"][j:j + l]) * (mirror if flip else 1.0)
            k = slot[s["camera"]]
            ys.append((y - mean[k]) / std[k])
            slots.append(k)
            flips.append(flip)
        log_w, mu, sigma = net(torch.cat(xs), slots, flips, l)
        y = torch.stack(ys)
        sq = ((log_w.exp().unsqueeze(-1) * mu).sum(2) - y).pow(2).sum(-1).mean()
        loss = {"nll": nll(log_w, mu, sigma, y).mean(), "mse": sq,
                "both": nll(log_w, mu, sigma, y).mean() + a.lam * sq}[a.loss]
        opt.zero_grad()
        loss.backward()
        opt.step()
        avg = loss.item() if avg is None else 0.98 * avg + 0.02 * loss.item()
        if step % a.eval_every == 0 or step == a.steps:
            print(f"step {step}: loss {avg:.3f}, {step * batch * l / (time.time() - t0):.0f} pairs/s", flush=True)
            evaluate(net, test, slot, mean, std)


if __name__ == "__main__":
    main()
