#!/usr/bin/env python3
"""The AFT's workloads in PyTorch beside aftvo's, on the same machine, alternating in one run.

The same model as aftvo's AFT (`scripts/torch_crosscheck.py`'s `TorchAft`: PyTorch's own
`nn.TransformerEncoder` / `nn.TransformerDecoder`, post-norm, ReLU, the prior embedding and the
residual head), the same window shape (138 tokens of six cameras over 2 s, 20 decoder steps,
random values of the configuration's feature width), the same thread count:

- training step: teacher-forced forward with dropout on, the paper's loss (translation MSE +
  omega × rotation MSE), backward, Adam — windows per second at the configuration's batch size;
- fusing one window at batch 1 (encoder + every decoder step) with the decoder in one pass
  (teacher-forced inputs; aftvo's `fuse_one_pass_ms`, `feedback = "none"`, whatever the
  configuration's decoder);
- the paper's autoregressive decoder (`feedback = "outputs"`) as a PyTorch user writes it,
  `nn.TransformerDecoder` re-run over the whole prefix at every step, and a key/value-cached one
  (each layer's self-attention keys and values kept, the memory's cross-attention keys and values
  projected once per window), checked against each other; aftvo's figure is its decoder as
  `aftvo fuse` runs it (`fuse_autoregressive_host_ms`: on cpu the steps on the host, `aftvo_nn::host`),
  with burn's cache beside it.

Each round runs `aftvo bench aft --json` and then the PyTorch side; the ratios are aftvo's time
over PyTorch's (below 1: aftvo is faster).

    cargo build --release -p aftvo
    ~/.cache/aftvo/tch-venv/bin/python bench/aft_torch_reference.py --aftvo target/release/aftvo \\
        --config small --threads 2 --rounds 3        # needs torch, numpy, safetensors

`--device torch` times an aftvo built with `--features tch` (burn's LibTorch backend,
docs/performance.md); its LibTorch gets the same thread count through OMP_NUM_THREADS.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "scripts"))
from torch_crosscheck import TorchAft  # noqa: E402

TOKENS, STEPS, CAMERAS = 138, 20, 6


def window_tensors(m, feature_dim, batch, gen):
    """Random windows of aftvo's benchmark shape (crates/aftvo-nn/src/bench.rs)."""
    features = torch.randn(batch, TOKENS, feature_dim, generator=gen)
    t = 1_000_000 + torch.arange(TOKENS) * 14_500 + (torch.rand(batch, TOKENS, generator=gen) * 5_000).long()
    q = 1_000_000 + torch.arange(STEPS + 1) * 100_000
    t_min = torch.minimum(t.min(dim=1).values, q[0].expand(batch)).unsqueeze(1)
    bin_us = int(m["bin_ms"] * 1000)
    cap = m["max_positions"] - 1
    token_pos = ((t - t_min) // bin_us).clamp(0, cap)
    # Step s decodes the motion from query s to s + 1, at the position of query s + 1.
    query_pos = ((q[1:].expand(batch, STEPS) - t_min) // bin_us).clamp(0, cap)
    token_camera = F.one_hot(torch.arange(TOKENS) % CAMERAS, CAMERAS).float().expand(batch, -1, -1)
    token_pad = torch.zeros(batch, TOKENS, dtype=torch.bool)
    targets = 0.2 * torch.randn(batch, STEPS, 6, generator=gen)
    prior = 0.2 * torch.randn(batch, STEPS, 12, generator=gen)
    decoder_in = torch.cat([torch.zeros(batch, 1, 6), targets[:, :-1]], dim=1)
    return features, token_pos, token_camera, token_pad, decoder_in, query_pos, targets, prior


def one_pass(ours):
    """aftvo's one-window time with the decoder in one pass (older binaries: `fuse_ms`, which is
    the one-pass figure only for configurations without feedback)."""
    return ours.get("fuse_one_pass_ms", ours["fuse_ms"])


def autoregressive(ours):
    """aftvo's autoregressive window as `aftvo fuse` decodes it (on cpu its steps on the host;
    binaries before that had only burn's cache)."""
    return ours.get("fuse_autoregressive_host_ms", ours["fuse_autoregressive_cached_ms"])


def model(m, feature_dim, feedback=None, dropout=0.0):
    m = dict(m)
    if feedback is not None:
        m["feedback"] = feedback
    zeros, ones = [0.0] * 6, [1.0] * 6
    return TorchAft(m, feature_dim, CAMERAS, zeros, ones, zeros, ones, dropout=dropout)


def cached_decode(net, memory, prior, query_pos, token_pad):
    """Autoregressive decoding with a key/value cache: every layer keeps its self-attention keys
    and values; the memory's cross-attention keys and values are projected once."""
    b, n, d = memory.shape
    layers = net.decoder.layers
    h = layers[0].self_attn.num_heads
    hd = d // h
    heads = lambda x: x.view(b, -1, h, hd).transpose(1, 2)
    keep = (~token_pad).view(b, 1, 1, n)
    cross = []
    for layer in layers:
        w, bias = layer.multihead_attn.in_proj_weight, layer.multihead_attn.in_proj_bias
        cross.append((heads(F.linear(memory, w[d:2 * d], bias[d:2 * d])),
                      heads(F.linear(memory, w[2 * d:], bias[2 * d:]))))
    keys, values = [None] * len(layers), [None] * len(layers)
    last = torch.zeros(b, 1, 6)
    outs = []
    for s in range(query_pos.shape[1]):
        p = prior[:, s:s + 1]
        y = net.target_embed((last - net.target_mean) / net.target_std) + net.pos(query_pos[:, s:s + 1])
        if net.with_prior:
            y = y + net.prior_embed(torch.cat([(p[..., :6] - net.target_mean) / net.target_std, p[..., 6:]], -1))
        x = y
        for i, layer in enumerate(layers):
            sa = layer.self_attn
            q, k, v = F.linear(x, sa.in_proj_weight, sa.in_proj_bias).split(d, dim=-1)
            keys[i] = heads(k) if keys[i] is None else torch.cat([keys[i], heads(k)], 2)
            values[i] = heads(v) if values[i] is None else torch.cat([values[i], heads(v)], 2)
            a = F.scaled_dot_product_attention(heads(q), keys[i], values[i])
            x = layer.norm1(x + sa.out_proj(a.transpose(1, 2).reshape(b, 1, d)))
            ca = layer.multihead_attn
            qc = heads(F.linear(x, ca.in_proj_weight[:d], ca.in_proj_bias[:d]))
            a = F.scaled_dot_product_attention(qc, cross[i][0], cross[i][1], attn_mask=keep)
            x = layer.norm2(x + ca.out_proj(a.transpose(1, 2).reshape(b, 1, d)))
            x = layer.norm3(x + layer.linear2(F.relu(layer.linear1(x))))
        out = (p[..., :6] + net.output(x) * net.residual_std + net.residual_mean if net.with_prior
               else net.output(x) * net.target_std + net.target_mean)
        outs.append(out)
        last = out
    return torch.cat(outs, 1)


def rerun_decode(net, memory, prior, query_pos, token_pad):
    """The straightforward autoregressive loop: the decoder re-run over the prefix each step."""
    inputs = torch.zeros(memory.shape[0], 1, 6)
    outs = []
    for s in range(query_pos.shape[1]):
        o = net.decode_step(memory, inputs, prior[:, :s + 1], query_pos[:, :s + 1], token_pad)[:, -1:]
        outs.append(o)
        inputs = torch.cat([inputs, o], 1)
    return torch.cat(outs, 1)


def median_ms(fn, reps):
    fn()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def torch_side(m, t, feature_dim, steps, reps):
    gen = torch.Generator().manual_seed(1)
    bsz = t["batch_size"]
    net = model(m, feature_dim, dropout=m["dropout"])
    # With a prior aftvo's output layer starts at zero; random weights cost the same.
    opt = torch.optim.Adam(net.parameters(), lr=t["lr"], betas=(t["beta1"], t["beta2"]), eps=t["epsilon"])
    feats, tpos, tcam, tpad, din, qpos, targets, prior = window_tensors(m, feature_dim, bsz, gen)
    omega = t["omega"]

    def step():
        opt.zero_grad()
        memory = net.encode(feats, tpos, tcam, tpad)
        pred = net.decode_step(memory, din, prior, qpos, tpad)
        err = (pred - targets) ** 2
        loss = (err[..., :3].sum(-1) + omega * err[..., 3:].sum(-1)).mean()
        loss.backward()
        opt.step()

    net.train()
    step()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    train = steps * bsz / (time.perf_counter() - t0)

    one = window_tensors(m, feature_dim, 1, gen)
    f1, p1, c1, pad1, d1, q1, _, pr1 = one
    fused = model(m, feature_dim).eval()
    ar = model(m, feature_dim, feedback="outputs").eval()
    with torch.no_grad():
        fuse = median_ms(lambda: fused.decode_step(fused.encode(f1, p1, c1, pad1), d1, pr1, q1, pad1), reps)
        rerun = median_ms(lambda: rerun_decode(ar, ar.encode(f1, p1, c1, pad1), pr1, q1, pad1), reps)
        cached = median_ms(lambda: cached_decode(ar, ar.encode(f1, p1, c1, pad1), pr1, q1, pad1), reps)
        memory = ar.encode(f1, p1, c1, pad1)
        gap = (rerun_decode(ar, memory, pr1, q1, pad1) - cached_decode(ar, memory, pr1, q1, pad1)).abs().max()
    if gap > 1e-4:
        raise SystemExit(f"the cached decoder disagrees with the re-run one by {gap:.2e}")
    # The rate of one of the window's products, as aftvo's bench times it (5 products per repetition).
    a_mat = torch.rand(138, m["d_model"], generator=gen)
    b_mat = torch.rand(m["d_model"], m["d_ff"], generator=gen)
    with torch.no_grad():
        per = median_ms(lambda: [a_mat @ b_mat for _ in range(5)], reps) / 5
    gflop_per_s = 2 * 138 * m["d_model"] * m["d_ff"] / per / 1e6
    return {"train_windows_per_s": train, "fuse_ms": fuse, "rerun_ms": rerun, "cached_ms": cached,
            "matmul_gflop_per_s": gflop_per_s}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--aftvo", default="target/release/aftvo")
    ap.add_argument("--config", default="small", help="small, paper or a TOML file (as aftvo's --config)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=5, help="training steps timed per round")
    ap.add_argument("--reps", type=int, default=10, help="repetitions of each one-window fusion")
    ap.add_argument("--device", default="cpu", help="aftvo's --device: cpu (burn's flex) or torch (LibTorch)")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    text = subprocess.run([a.aftvo, "train", "aft", "--print-config", "--config", a.config], check=True,
                          capture_output=True, text=True).stdout
    cfg = tomllib.loads(text)
    m, t = cfg["model"], cfg["train"]
    rows = []
    for r in range(a.rounds):
        out = subprocess.run([a.aftvo, "bench", "aft", "--json", "--config", a.config, "--steps", str(a.steps),
                              "--reps", str(a.reps), "--stream-seconds", "0", "--device", a.device], check=True,
                             capture_output=True, text=True,
                             env={**os.environ, "OMP_NUM_THREADS": str(a.threads)}).stdout
        ours = json.loads(out)
        theirs = torch_side(m, t, ours["features"], a.steps, a.reps)
        rows.append((ours, theirs))
        print(f"round {r + 1}: training aftvo {ours['train_windows_per_s']:.2f} / torch "
              f"{theirs['train_windows_per_s']:.2f} windows/s; one window, one pass aftvo {one_pass(ours):.1f} / torch "
              f"{theirs['fuse_ms']:.1f} ms; autoregressive aftvo {autoregressive(ours):.1f} (burn's cache "
              f"{ours['fuse_autoregressive_cached_ms']:.1f})"
              f" / torch re-run {theirs['rerun_ms']:.1f}, cached {theirs['cached_ms']:.1f} ms", flush=True)
    med = lambda side, key: statistics.median(row[side][key] for row in rows)
    print(f"aftvo on --device {a.device}, config {a.config} (d_model {m['d_model']}, "
          f"{m['encoder_layers']} + {m['decoder_layers']} layers, batch {t['batch_size']}), "
          f"PyTorch {torch.__version__} with {a.threads} threads, medians of {a.rounds} rounds")
    tr_a, tr_t = med(0, "train_windows_per_s"), med(1, "train_windows_per_s")
    print(f"training step: aftvo {tr_a:.2f}, PyTorch {tr_t:.2f} windows/s → aftvo time / PyTorch time = "
          f"{tr_t / tr_a:.2f}")
    fa = statistics.median(one_pass(row[0]) for row in rows)
    ft = med(1, "fuse_ms")
    print(f"one window, decoder in one pass: aftvo {fa:.2f} ms, PyTorch {ft:.2f} ms → {fa / ft:.2f}")
    ca = statistics.median(autoregressive(row[0]) for row in rows)
    ba, rt, ct = med(0, "fuse_autoregressive_cached_ms"), med(1, "rerun_ms"), med(1, "cached_ms")
    print(f"one window, autoregressive decoder: aftvo {ca:.2f} ms as aftvo fuse decodes it ({ba:.2f} with "
          f"burn's cache); PyTorch re-run {rt:.2f} ms → {ca / rt:.2f}; PyTorch cached {ct:.2f} ms → {ca / ct:.2f}")
    if all("fuse_autoregressive_host_half_ms" in row[0] for row in rows):
        ha = med(0, "fuse_autoregressive_host_half_ms")
        print(f"  with aftvo fuse --half-weights (the steps' weights in half precision, PyTorch's in f32): "
              f"{ha:.2f} ms → {ha / rt:.2f} of the re-run, {ha / ct:.2f} of the cached")
    if all("fuse_autoregressive_host_fixed_point_ms" in row[0] for row in rows):
        pa = med(0, "fuse_autoregressive_host_fixed_point_ms")
        print(f"  with aftvo fuse --fixed-point (the steps in passes, {rows[0][0].get('fixed_point_passes')} with "
              f"these untrained weights; a trained model may take more): "
              f"{pa:.2f} ms → {pa / rt:.2f} of the re-run, {pa / ct:.2f} of the cached")
    if all("fuse_autoregressive_host_int8_ms" in row[0] for row in rows):
        ia = med(0, "fuse_autoregressive_host_int8_ms")
        print(f"  with aftvo fuse --int8-weights (the steps' weights in 8-bit integers, PyTorch's in f32): "
              f"{ia:.2f} ms → {ia / rt:.2f} of the re-run, {ia / ct:.2f} of the cached")
    if all("fuse_autoregressive_host_int16_ms" in row[0] for row in rows):
        wa = med(0, "fuse_autoregressive_host_int16_ms")
        print(f"  with aftvo fuse --int16-weights (the steps' weights in 16-bit integers, PyTorch's in f32): "
              f"{wa:.2f} ms → {wa / rt:.2f} of the re-run, {wa / ct:.2f} of the cached")
    ga, gt = med(0, "matmul_gflop_per_s"), med(1, "matmul_gflop_per_s")
    g = rows[0][0]["window_gflop"]
    print(f"matrix products: one window (one-pass decoder) is {g:.2f} GFLOP; a [138 × {m['d_model']}] · "
          f"[{m['d_model']} × {m['d_ff']}] product runs at {ga:.1f} GFLOP/s in aftvo, {gt:.1f} in PyTorch → "
          f"the products alone take {g / ga * 1e3:.1f} / {g / gt * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
