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
the dataset from `aftvo synth --images` (PNG frames of 160 × 90 or 80 × 45, measurements with
`truth`).

What limits translation (README "MDN-VO", item 7) is probed with:

    --train-drives N   train on the first N train drives only (the data-scaling probe)
    --context N        also evaluate each pair from its last N pairs from a zero state
    --clip N           pairs per training clip
    --flow-weight W    add W × the squared error of the optical flow predicted from conv3_1
                       (a 3 × 3 conv head, flow pooled to that map's 10 × 6 cells, in units of 4 px)
                       against the flow the rendered depth and the pair's motion give — FlowNetS's
                       own supervision; needs `aftvo synth --images --depth` at 80 × 45
    --corr             FlowNetC's correlation instead of FlowNetS's stacked input: conv1 applied to
                       each frame (shared weights), the mean product of the two feature maps at
                       every displacement of ±4 cells (81 channels) with frame 1's features,
                       then conv2 …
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


def to_80x45(im):
    """A frame at 80 × 45: as rendered, or a 160 × 90 one averaged over 2 × 2 blocks."""
    if im.shape[:2] == (45, 80):
        return im
    assert im.shape[:2] == (90, 160), f"frames of {im.shape[1]} × {im.shape[0]}: expected 80 × 45 or 160 × 90"
    return im.reshape(45, 2, 80, 2, 3).mean((1, 3)).round().astype(np.uint8)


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
                ims = np.stack([to_80x45(read_png(root / x["image"])) for x in fr])
                tg = [truth.get((cam, fr[i]["t"], fr[i + 1]["t"])) for i in range(len(fr) - 1)]
                ok = np.array([t is not None for t in tg])
                y = np.array([t if t is not None else [0.0] * 6 for t in tg], np.float32)
                np.savez_compressed(c, ims=ims, y=y, ok=ok)
            d = np.load(c)
            streams.append(dict(ims=d["ims"], y=d["y"], ok=d["ok"], camera=cam, split=s["split"], name=name))
    return streams


def rodrigues(r):
    th = float(np.linalg.norm(r))
    if th < 1e-12:
        return np.eye(3)
    k = r / th
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(th) * kx + (1 - math.cos(th)) * kx @ kx


def flow_targets(root, s, cells=(6, 10)):
    """Each pair's optical flow from frame i to i + 1 (px), from frame i's depth
    (`<seq>/depth/<CAMERA>/NNNNNN.f32`) and the pair's camera-frame motion, averaged over the
    `cells` of conv3_1's map, / 4; and which cells hold enough visible points."""
    root = Path(root)
    meta = json.loads((root / s["name"] / "meta.json").read_text())
    k = [c for c in meta["cameras"] if c["name"] == s["camera"]][0]["intrinsics"]
    fx, fy, cx, cy, w, h = k["fx"], k["fy"], k["cx"], k["cy"], k["width"], k["height"]
    assert (w, h) == (80, 45), f"{s['name']}: --flow-weight needs frames rendered at 80 × 45"
    v, u = np.mgrid[0:h, 0:w].astype(float)
    ray = np.stack([(u + 0.5 - cx) / fx, (v + 0.5 - cy) / fy, np.ones_like(u)], -1)
    ray /= np.linalg.norm(ray, axis=-1, keepdims=True)
    frames = [json.loads(l) for l in open(root / s["name"] / "frames" / f"{s['camera']}.jsonl")]
    flows, masks = [], []
    for i in range(len(frames) - 1):
        name = Path(frames[i]["image"]).with_suffix(".f32").name
        d = np.fromfile(root / s["name"] / "depth" / s["camera"] / name, np.float32).reshape(h, w)
        d = np.minimum(d.astype(float), 1e4)
        y = s["y"][i].astype(float)
        p = (ray * d[..., None] - y[:3]) @ rodrigues(y[3:])  # Rᵀ (P − t): the point in frame i + 1
        ok = p[..., 2] > 0.1
        z = np.maximum(p[..., 2], 0.1)
        f = np.stack([fx * p[..., 0] / z + cx - 0.5 - u, fy * p[..., 1] / z + cy - 0.5 - v], 0)
        flows.append(np.where(ok, f, 0.0))
        masks.append(ok)
    f = torch.tensor(np.array(flows), dtype=torch.float32)
    m = torch.tensor(np.array(masks), dtype=torch.float32)[:, None]
    cover = F.adaptive_avg_pool2d(m, cells)
    return F.adaptive_avg_pool2d(f * m, cells) / cover.clamp_min(1e-3) / 4.0, (cover > 0.5).float()


def ch(c, width):
    return 6 if c == 6 else max(4, round(c * width))


class MdnVo(nn.Module):
    def __init__(self, slots=8, width=0.25, reduce=64, hidden=128, layers=2, dropout=0.1, x=3, floor=0.01,
                 corr=False, flow_feed=False):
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
        self.flow_feed = flow_feed
        self.lstm = nn.LSTM(reduce * h * w + (120 if flow_feed else 0) + slots + 1, hidden, layers, batch_first=True, dropout=dropout)
        self.head = nn.Linear(hidden, 13 * x)

        self.flow_head = nn.Conv2d(ch(256, width), 2, 3, 1, 1)
        self.corr, self.disp = corr, 4
        if corr:
            c1 = ch(64, width)
            self.convs[0] = nn.Conv2d(3, c1, 7, 2, 3, bias=False)
            self.convs[1] = nn.Conv2d((2 * self.disp + 1) ** 2 + c1, ch(128, width), 5, 2, 2, bias=False)

    def correlation(self, a, b):
        d = self.disp
        bp = F.pad(b, (d, d, d, d))
        h, w = a.shape[-2:]
        return torch.cat([(a * bp[..., i:i + h, j:j + w]).mean(1, keepdim=True)
                          for i in range(2 * d + 1) for j in range(2 * d + 1)], 1)

    def features(self, pairs, with_flow=False):
        """CNN features of each pair (and, with_flow, the flow head's [n, 2, 6, 10] prediction)."""
        f, layers = pairs, zip(self.convs, self.bns)
        if self.corr:
            conv, bn = next(layers)
            fa = F.leaky_relu(bn(conv(pairs[:, :3])), 0.1)
            fb = F.leaky_relu(bn(conv(pairs[:, 3:])), 0.1)
            f = torch.cat([F.leaky_relu(self.correlation(fa, fb), 0.1), fa], 1)
            start = 1
        else:
            start = 0
        flow = None
        for n, (conv, bn) in enumerate(layers, start):
            f = F.leaky_relu(bn(conv(f)), 0.1)
            if n == 3:
                flow = self.flow_head(f)
        f = F.leaky_relu(self.red(f), 0.1).flatten(1)
        if self.flow_feed:
            f = torch.cat([f, flow.flatten(1)], 1)
        return (f, flow) if with_flow else f

    def forward(self, pairs, slots, mirrored, l):
        return self.recurrent(self.features(pairs).reshape(len(slots), l, -1), slots, mirrored)

    def recurrent(self, seq, slots, mirrored):
        """[b, l, feature] CNN features → the mixture of every pair, the LSTM from a zero state."""
        b, l = seq.shape[:2]
        seq = self.drop(seq)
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


def evaluate(net, test, slot, mean, std, context=0):
    """Per-camera RMSE on the test streams: the LSTM's state carried along each stream
    (`context` 0), or each pair decided from its last `context` pairs from a zero state, as the
    training clips are."""
    net.eval()
    rows = {}
    with torch.no_grad():
        for s in test:
            n, k = len(s["ok"]), slot[s["camera"]]
            idx = np.arange(n)
            feat = torch.cat([net.features(stack(s["ims"], idx[i:i + 64])) for i in range(0, n, 64)])
            if context == 0 or context >= n:
                log_w, mu, _ = net.recurrent(feat[None], [k], [False])  # one stream, the state carried
                log_w, mu = log_w[0], mu[0]
            else:
                head_w, head_mu, _ = net.recurrent(feat[None, :context - 1], [k], [False])
                win = feat.unfold(0, context, 1).permute(0, 2, 1)  # [n - context + 1, context, f]
                w, m_, _ = net.recurrent(win, [k] * len(win), [False] * len(win))
                log_w = torch.cat([head_w[0], w[:, -1]])
                mu = torch.cat([head_mu[0], m_[:, -1]])
            m = (log_w.exp().unsqueeze(-1) * mu).sum(1) * std[k] + mean[k]
            y, ok = torch.from_numpy(s["y"]), torch.from_numpy(s["ok"])
            r = rows.setdefault(s["camera"], [[], [], []])
            r[0].append(((m[ok, :3] - y[ok, :3]) ** 2).sum(1))
            r[1].append(((mean[k, :3] - y[ok, :3]) ** 2).sum(1))
            r[2].append(((m[ok, 3:] - y[ok, 3:]) ** 2).sum(1))
    for cam, (t, base, r) in sorted(rows.items()):
        rms = lambda v: torch.cat(v).mean().sqrt().item()
        how = f"context {context}" if context else "state carried"
        print(f"  {cam:16s} t {rms(t):.4f} m (mean motion {rms(base):.4f})  r {1e3 * rms(r):.2f} mrad  [{how}]",
              flush=True)


def block_flow(ims, d=4, beta=50.0, cells=(6, 10)):
    """Each pair's flow by plain block matching on the gray frames (no learning): local
    normalisation over 5 × 5, the mean product over 5 × 5 windows at every displacement of ±d px,
    a soft-argmax (temperature 1/beta), averaged over `cells`. [n − 1, 2·cells] per stream."""
    g = torch.from_numpy(ims).float().mean(-1)[:, None] / 255
    x = g - F.avg_pool2d(g, 5, 1, 2, count_include_pad=False)
    x = x / (F.avg_pool2d(x * x, 5, 1, 2, count_include_pad=False).sqrt() + 1e-2)
    a, b = x[:-1], x[1:]
    h, w = a.shape[-2:]
    bp = F.pad(b, (d, d, d, d))
    corr = torch.cat([F.avg_pool2d(a * bp[..., i:i + h, j:j + w], 5, 1, 2, count_include_pad=False)
                      for i in range(2 * d + 1) for j in range(2 * d + 1)], 1)
    p = torch.softmax(beta * corr, 1)
    dy = torch.arange(-d, d + 1).float().repeat_interleave(2 * d + 1)[None, :, None, None]
    dx = torch.arange(-d, d + 1).float().repeat(2 * d + 1)[None, :, None, None]
    f = torch.cat([(p * dx).sum(1, keepdim=True), (p * dy).sum(1, keepdim=True)], 1)
    return F.adaptive_avg_pool2d(f, cells).flatten(1)


def stack_context(x, k):
    """Each row of `x` [n, d] beside the k − 1 rows before it (the first row repeated before the
    stream's start): [n, k·d], what a causal model with k pairs of context sees."""
    parts = [x] + [torch.cat([x[:1].repeat(j, 1), x[:-j]], 0) for j in range(1, k)]
    return torch.cat(parts, 1)


def oracle(root, train, test, source="truth", context=1):
    """What a flow field alone says about the translation: least squares from each pair's cell
    flows (with `context` > 1, those of the pair and its context − 1 predecessors) to its
    camera-frame translation, fitted on train. `source` "truth": the flow of the rendered depth
    (and the covered-cell mask); "blocks": plain block matching on the frames."""
    cond = {x["name"]: x["condition"] for x in json.loads((Path(root) / "dataset.json").read_text())["sequences"]}

    def rows(streams):
        xs, ys = [], []
        for s in streams:
            if source == "truth":
                f, ok = flow_targets(root, s)
                x = torch.cat([(f * ok).flatten(1), ok.flatten(1), torch.ones(len(f), 1)], 1)
            else:
                f = block_flow(s["ims"], d=4 * max(1, s["ims"].shape[2] // 80))  # ±4 px at 80 × 45
                x = torch.cat([stack_context(f, context), torch.ones(len(f), 1)], 1)
            m = torch.from_numpy(s["ok"][:len(f)])
            xs.append(x[m])
            ys.append(torch.from_numpy(s["y"][:len(f)][s["ok"][:len(f)], :3]).float())
        return torch.cat(xs).double(), torch.cat(ys).double()
    x, y = rows(train)
    rmse = lambda p, t: ((p - t) ** 2).sum(1).mean().sqrt().item()
    w = None
    for lam in (1e-3, 1e-1, 10.0, 100.0):
        w_ = torch.linalg.solve(x.T @ x + lam * torch.eye(x.shape[1], dtype=x.dtype), x.T @ y)
        xt, yt = rows(test)
        print(f"{source} flow → translation (ridge {lam:g}): test RMSE {rmse(xt @ w_, yt):.4f} m, "
              f"train {rmse(x @ w_, y):.4f} (mean motion {rmse(y.mean(0), yt):.4f}), {len(x)} train pairs",
              flush=True)
        w = w if w is not None else w_
    for c in ("daylight", "rain", "night"):
        ss = [s for s in test if cond[s["name"]] == c]
        if ss:
            xc, yc = rows(ss)
            print(f"  {c}: {len(ss)} drives, {rmse(xc @ w, yc):.4f} m (mean motion {rmse(y.mean(0), yc):.4f})")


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
    ap.add_argument("--clip", type=int, default=6, help="pairs per training clip")
    ap.add_argument("--flow-weight", type=float, default=0.0,
                    help="weight of the auxiliary flow loss on conv3_1 (needs `synth --images --depth`; 0: none)")
    ap.add_argument("--corr", action="store_true", help="FlowNetC's correlation after a shared conv1")
    ap.add_argument("--flow-feed", action="store_true",
                    help="the flow head's prediction appended to the LSTM's input (with --flow-weight)")
    ap.add_argument("--oracle-flow", choices=["truth", "blocks"],
                    help="fit the translation by least squares on each pair's cell flows — the rendered "
                         "depth's (truth) or plain block matching's (blocks) — on the train split, report "
                         "its test RMSE per condition, and exit")
    ap.add_argument("--oracle-context", type=int, default=1,
                    help="with --oracle-flow blocks: each pair's fit also reads the cell flows of its N − 1 "
                         "predecessors (causal context, as a recurrent network has)")
    ap.add_argument("--full-res", action="store_true",
                    help="keep 160 × 90 frames as they are (default: averaged to 80 × 45; cache them apart)")
    ap.add_argument("--context", type=int, default=0,
                    help="also evaluate each pair from its last N pairs from a zero state, as trained (0: no)")
    ap.add_argument("--train-drives", type=int, default=0,
                    help="train on the first N drives of the train split only (0: all); the data-scaling probe")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    rng = np.random.default_rng(a.seed)
    if a.full_res:
        global to_80x45
        to_80x45 = lambda im: im  # noqa: E731 — the frames at their own size
    streams = load(a.data, a.cache)
    if a.cameras:
        keep = a.cameras.split(",")
        streams = [s for s in streams if s["camera"] in keep]
    train = [s for s in streams if s["split"] == "train"]
    if a.train_drives:
        names = sorted({s["name"] for s in train})[:a.train_drives]
        train = [s for s in train if s["name"] in names]
    print(f"{len({s['name'] for s in train})} train drives, {len(train)} streams", flush=True)
    test = [s for s in streams if s["split"] == "test"]
    cams = sorted({s["camera"] for s in train})
    slot = {c: i for i, c in enumerate(cams)}
    mean, std = torch.zeros(len(cams), 6), torch.ones(len(cams), 6)
    for c in cams:
        ys = np.concatenate([s["y"][s["ok"]] for s in train if s["camera"] == c])
        mean[slot[c]] = torch.from_numpy(ys.mean(0))
        std[slot[c]] = torch.from_numpy(np.maximum(ys.std(0), 1e-6))
    l, batch = a.clip, 8
    starts = [(i, j) for i, s in enumerate(train) for j in range(len(s["ok"]) - l + 1) if s["ok"][j:j + l].all()]
    if a.flow_weight:
        t0 = time.time()
        for s in train:
            s["flow"], s["flow_ok"] = flow_targets(a.data, s)
        print(f"flow targets of {len(train)} streams in {time.time() - t0:.0f} s", flush=True)
    if a.oracle_flow:
        oracle(a.data, train, test, a.oracle_flow, a.oracle_context)
        return
    net = MdnVo(corr=a.corr, flow_feed=a.flow_feed)
    opt = torch.optim.Adam(net.parameters(), lr=a.lr, betas=(0.9, 0.999))
    mirror = torch.tensor([-1.0, 1, 1, 1, -1, -1])
    t0, avg, flow_avg = time.time(), None, None
    flip_flow = torch.tensor([-1.0, 1.0])[None, :, None, None]
    for step in range(1, a.steps + 1):
        net.train()
        xs, ys, slots, flips, flows, flow_ok = [], [], [], [], [], []
        for _ in range(batch):
            i, j = starts[rng.integers(len(starts))]
            s, flip = train[i], bool(rng.random() < 0.5)
            xs.append(stack(s["ims"], np.arange(j, j + l), flip, rng.uniform(0.8, 1.2), rng.uniform(-0.1, 0.1)))
            y = torch.from_numpy(s["y"][j:j + l]) * (mirror if flip else 1.0)
            k = slot[s["camera"]]
            ys.append((y - mean[k]) / std[k])
            slots.append(k)
            flips.append(flip)
            if a.flow_weight:
                fl, ok = s["flow"][j:j + l], s["flow_ok"][j:j + l]
                flows.append(fl.flip(-1) * flip_flow if flip else fl)
                flow_ok.append(ok.flip(-1) if flip else ok)
        feat, flow = net.features(torch.cat(xs), with_flow=True)
        log_w, mu, sigma = net.recurrent(feat.reshape(batch, l, -1), slots, flips)
        y = torch.stack(ys)
        sq = ((log_w.exp().unsqueeze(-1) * mu).sum(2) - y).pow(2).sum(-1).mean()
        loss = {"nll": nll(log_w, mu, sigma, y).mean(), "mse": sq,
                "both": nll(log_w, mu, sigma, y).mean() + a.lam * sq}[a.loss]
        if a.flow_weight:
            target, ok = torch.cat(flows), torch.cat(flow_ok)
            flow_loss = (((flow - target) ** 2) * ok).sum() / ok.sum().clamp_min(1) / 2
            loss = loss + a.flow_weight * flow_loss
            flow_avg = flow_loss.item() if flow_avg is None else 0.98 * flow_avg + 0.02 * flow_loss.item()
        opt.zero_grad()
        loss.backward()
        opt.step()
        avg = loss.item() if avg is None else 0.98 * avg + 0.02 * loss.item()
        if step % a.eval_every == 0 or step == a.steps:
            fl = f", flow {flow_avg:.4f}" if a.flow_weight else ""
            print(f"step {step}: loss {avg:.3f}{fl}, {step * batch * l / (time.time() - t0):.0f} pairs/s", flush=True)
            evaluate(net, test, slot, mean, std)
            if a.context:
                evaluate(net, test, slot, mean, std, a.context)


if __name__ == "__main__":
    main()
