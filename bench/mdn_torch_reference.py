#!/usr/bin/env python3
"""MDN-VO throughput in PyTorch beside aftvo's, on the same machine, alternating in one run.

The same network as aftvo's MDN-VO (FlowNetS contracting part at the configuration's width,
optional batch norm, the 1×1 reduction flattened or global pooling, a stacked LSTM, the mixture
head and NLL), written as a PyTorch user would: `nn.Conv2d`/`nn.LSTM`, Adam, dropout on in
training; same shapes (batch × clip pairs at the input size), same thread count. Each round
runs `aftvo bench mdn --json` and then the PyTorch side; the ratios are aftvo's time over
PyTorch's (below 1: aftvo is faster). The side that runs first alternates from round to round
(aftvo first in odd rounds), so that a machine slowing down or speeding up within a run favours
neither. The summary gives each workload's ratio of the two sides' medians over the rounds, and
the median and range of the rounds' own ratios (each round's two sides ran seconds apart: on a
noisy machine the round's ratio is the steadier figure). Three workloads: a training step, the prediction of a
stream's pairs (encoder in chunks of 32, then the LSTM), and one camera streamed frame by frame
(each frame's pair encoded, one LSTM step from the carried state, the head: the median time
per frame). `--layers` first times each encoder layer on its own beside aftvo's.

    cargo build --release -p aftvo
    ~/.cache/aftvo/torch-venv/bin/python bench/mdn_torch_reference.py --aftvo target/release/aftvo --threads 2

`--device torch` times an aftvo built with `--features tch` on LibTorch's CPU kernels
(docs/performance.md); its LibTorch gets the same thread count through OMP_NUM_THREADS.
"""

import argparse
import json
import math
import os
import statistics
import subprocess
import time
import tomllib

import torch
import torch.nn as nn
import torch.nn.functional as F

LAYERS = [("conv1", 6, 64, 7, 2), ("conv2", 64, 128, 5, 2), ("conv3", 128, 256, 5, 2),
          ("conv3_1", 256, 256, 3, 1), ("conv4", 256, 512, 3, 2), ("conv4_1", 512, 512, 3, 1),
          ("conv5", 512, 512, 3, 2), ("conv5_1", 512, 512, 3, 1), ("conv6", 512, 1024, 3, 2),
          ("conv6_1", 1024, 1024, 3, 1)]


class MdnVo(nn.Module):
    def __init__(self, m):
        super().__init__()
        ch = lambda c: 6 if c == 6 else max(4, round(c * m["width"]))
        layers = []
        for _, cin, cout, k, s in LAYERS:
            layers.append(nn.Conv2d(ch(cin), ch(cout), k, s, (k - 1) // 2, bias=not m["batch_norm"]))
            if m["batch_norm"]:
                layers.append(nn.BatchNorm2d(ch(cout)))
            layers.append(nn.LeakyReLU(0.1))
        self.encoder = nn.Sequential(*layers)
        w, h = m["input"]
        for _, _, _, _, s in LAYERS:
            if s == 2:
                w, h = math.ceil(w / 2), math.ceil(h / 2)
        self.reduce = nn.Conv2d(ch(1024), m["reduce"], 1) if m["reduce"] > 0 else None
        feat = m["reduce"] * w * h if m["reduce"] > 0 else ch(1024)
        self.drop = nn.Dropout(m["dropout"])
        self.lstm = nn.LSTM(feat, m["lstm_hidden"], m["lstm_layers"], batch_first=True, dropout=m["dropout"])
        self.x = m["components"]
        self.floor = m["sigma_floor"]
        self.head = nn.Linear(m["lstm_hidden"], 13 * self.x)

    def features(self, pairs):
        f = self.encoder(pairs)
        if self.reduce is not None:
            return F.leaky_relu(self.reduce(f), 0.1).flatten(1)
        return f.mean(dim=(2, 3))

    def forward(self, pairs, b, l):
        h, _ = self.lstm(self.drop(self.features(pairs).reshape(b, l, -1)))
        out = self.head(h)
        x = self.x
        log_w = F.log_softmax(out[..., :x], -1)
        mu = out[..., x:7 * x].reshape(b, l, x, 6)
        sigma = F.softplus(out[..., 7 * x:]).reshape(b, l, x, 6) + self.floor
        return log_w, mu, sigma


def nll(log_w, mu, sigma, y):
    z = (y.unsqueeze(2) - mu) / sigma
    lc = -0.5 * (z ** 2).sum(-1) - sigma.log().sum(-1) - 3 * math.log(2 * math.pi)
    return -torch.logsumexp(log_w + lc, -1)


def torch_side(cfg, steps, pairs):
    m, t = cfg["model"], cfg["train"]
    b, l = t["batch_size"], t["clip_len"]
    w, h = m["input"]
    net = MdnVo(m)
    opt = torch.optim.Adam(net.parameters(), lr=t["lr"])
    x = torch.rand(b * l, 6, h, w) - 0.45
    y = torch.rand(b, l, 6) - 0.45

    def step():
        opt.zero_grad()
        log_w, mu, sigma = net(x, b, l)
        loss = nll(log_w, mu, sigma, y).mean()
        if t.get("mean_weight", 0.0) > 0:  # the training objective: NLL + λ ‖E[y] − y‖²
            mean = (log_w.exp().unsqueeze(-1) * mu).sum(2)
            loss = loss + t["mean_weight"] * ((mean - y) ** 2).sum(-1).mean()
        loss.backward()
        opt.step()

    net.train()
    step()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    train = steps * b * l / (time.perf_counter() - t0)
    net.eval()
    frames = torch.rand(32, 6, h, w) - 0.45
    t0 = time.perf_counter()
    with torch.no_grad():
        feats, done = [], 0
        while done < pairs:
            n = min(32, pairs - done)
            feats.append(net.features(frames[:n]))
            done += n
        f = torch.cat(feats).unsqueeze(0)
        net.head(net.lstm(f)[0])
    predict = pairs / (time.perf_counter() - t0)
    # Streaming one camera: each arriving frame stacked with the previous one, its feature, one
    # LSTM step from the carried state, the head (aftvo's `MdnStream::push`; the camera code's
    # few inputs left out).
    times, state = [], None
    prev = torch.rand(3, h, w) - 0.45
    with torch.no_grad():
        for _ in range(101):
            frame = torch.rand(3, h, w) - 0.45
            t0 = time.perf_counter()
            f = net.features(torch.cat([prev, frame]).unsqueeze(0)).unsqueeze(0)
            out, state = net.lstm(f, state)
            net.head(out)
            times.append((time.perf_counter() - t0) * 1e3)
            prev = frame
    times = sorted(times[1:])
    return train, predict, times[len(times) // 2]


def layers_side_by_side(a, cfg, rounds=3):
    """Each encoder layer (convolution, batch norm, LeakyReLU) in eval mode on 32 random pairs,
    one thread, best of five, beside the time of the kernel aftvo's host uses for it (its
    `host_layers`, measured the same way); the two sides alternate for `rounds` rounds and each
    layer's least time on each side is kept."""
    m = cfg["model"]
    w, h = m["input"]
    threads = torch.get_num_threads()
    net = MdnVo(m).eval()
    mods = list(net.encoder)
    per = 3 if m["batch_norm"] else 2
    best_t, best_a, used, shapes = {}, {}, {}, {}
    for _ in range(rounds):
        out = subprocess.run([a.aftvo, "bench", "mdn", "--json", "--config", a.config, "--steps", "1",
                              "--pairs", "32"], check=True, capture_output=True, text=True).stdout
        for l in json.loads(out)["host_layers"]:
            key = {"taps": "taps_ms", "winograd": "winograd_ms", "direct": "direct_ms"}.get(l["used"], "gemm_ms")
            best_a[l["layer"]] = min(best_a.get(l["layer"], float("inf")), l[key])
            used[l["layer"]] = l["used"]
        torch.set_num_threads(1)
        x = torch.rand(32, 6, h, w) - 0.45
        with torch.no_grad():
            for i, (name, *_rest) in enumerate(LAYERS):
                block = nn.Sequential(*mods[i * per:(i + 1) * per])
                for _ in range(2):
                    y = block(x)
                for _ in range(5):
                    t0 = time.perf_counter()
                    y = block(x)
                    best_t[name] = min(best_t.get(name, float("inf")), (time.perf_counter() - t0) * 1e3)
                shapes[name] = tuple(y.shape[2:])
                x = y
        torch.set_num_threads(threads)
    for name, *_rest in LAYERS:
        print(f"layer {name:8s} {shapes[name]}: PyTorch {best_t[name]:7.3f} ms, aftvo {best_a[name]:7.3f} ms "
              f"({used[name]}) → {best_a[name] / best_t[name]:.2f}")
    tt, ta = sum(best_t.values()), sum(best_a.values())
    print(f"layers: PyTorch {tt:.1f} ms, aftvo {ta:.1f} ms → {ta / tt:.2f} (32 pairs, one thread each, "
          f"least of {rounds} alternated rounds)")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--aftvo", default="target/release/aftvo")
    ap.add_argument("--config", default="small")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--pairs", type=int, default=256)
    ap.add_argument("--device", default="cpu", help="aftvo's --device: cpu (burn's flex) or torch (LibTorch)")
    ap.add_argument("--layers", action="store_true",
                    help="also each encoder layer at inference, 32 pairs on one thread, best of five, beside "
                         "`aftvo bench mdn`'s per-layer times (the kernel its host uses)")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    text = subprocess.run([a.aftvo, "train", "mdn", "--print-config", "--config", a.config], check=True,
                          capture_output=True, text=True).stdout
    cfg = tomllib.loads(text)
    if a.layers:
        layers_side_by_side(a, cfg)
    rows = []

    def aftvo_side():
        out = subprocess.run([a.aftvo, "bench", "mdn", "--json", "--config", a.config, "--steps", str(a.steps),
                              "--pairs", str(a.pairs), "--device", a.device], check=True, capture_output=True,
                             text=True, env={**os.environ, "OMP_NUM_THREADS": str(a.threads)}).stdout
        return json.loads(out)

    for r in range(a.rounds):
        if r % 2 == 0:
            ours = aftvo_side()
            tt, tp, ts = torch_side(cfg, a.steps, a.pairs)
        else:
            tt, tp, ts = torch_side(cfg, a.steps, a.pairs)
            ours = aftvo_side()
        rows.append((ours["train_pairs_per_s"], tt, ours["predict_pairs_per_s"], tp,
                     ours["stream_frame"]["p50_ms"], ts))
        print(f"round {r + 1}: training aftvo {rows[-1][0]:.1f} / torch {tt:.1f} pairs/s; "
              f"prediction aftvo {rows[-1][2]:.1f} / torch {tp:.1f} pairs/s; "
              f"streaming p50 aftvo {rows[-1][4]:.2f} / torch {ts:.2f} ms per frame "
              f"({'aftvo' if r % 2 == 0 else 'torch'} first)")
    if not rows:
        return
    med = lambda i: sorted(x[i] for x in rows)[len(rows) // 2]
    print(f"aftvo on --device {a.device}, {a.rounds} rounds")
    print(f"median: training aftvo {med(0):.1f}, PyTorch {torch.__version__} {med(1):.1f} pairs/s "
          f"→ aftvo time / PyTorch time = {med(1) / med(0):.2f}")
    print(f"median: prediction aftvo {med(2):.1f}, PyTorch {med(3):.1f} pairs/s "
          f"→ aftvo time / PyTorch time = {med(3) / med(2):.2f}")
    print(f"median: streaming p50 aftvo {med(4):.2f}, PyTorch {med(5):.2f} ms per frame "
          f"→ aftvo time / PyTorch time = {med(4) / med(5):.2f}")
    # Each round's own ratios (aftvo's time over PyTorch's): throughputs invert, latencies not.
    per_round = {
        "training": [x[1] / x[0] for x in rows],
        "prediction": [x[3] / x[2] for x in rows],
        "streaming p50": [x[4] / x[5] for x in rows],
    }
    for name, q in per_round.items():
        q = sorted(q)
        print(f"rounds: {name} aftvo time / PyTorch time median {statistics.median(q):.2f}, "
              f"range {q[0]:.2f}–{q[-1]:.2f}, {sum(v <= 1.0 for v in q)} of {len(q)} rounds ≤ 1.0")


if __name__ == "__main__":
    main()
