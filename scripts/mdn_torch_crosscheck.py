#!/usr/bin/env python3
"""Numerics cross-check of aftvo's MDN-VO (burn) against the same network in PyTorch.

FlowNetS's contracting part (`nn.Conv2d`, padding (k−1)/2, LeakyReLU 0.1, optional
`nn.BatchNorm2d` in eval mode), the 1×1 reduction of conv6_1 flattened (or global average pooling), the camera code (one-hot
of the clip's camera slot and a mirrored bit) appended to that feature, a stacked `nn.LSTM` (burn's four gate
controllers packed into PyTorch's `weight_ih_l{k}` = [W_i; W_f; W_g; W_o] and the two biases),
the mixture head (log-softmax weights, means, `softplus + floor` sigmas) and the mixture NLL with
`torch.logsumexp` are built with the exported burn weights (burn stores a Linear's weight as
[in, out], PyTorch as [out, in]) and compared with burn's outputs on the exported inputs (≤ 1e-4).

    cargo run --release -p aftvo -- export-reference --mdn --config small --out /tmp/mdn-ref
    python3 scripts/mdn_torch_crosscheck.py /tmp/mdn-ref     # needs: pip install torch safetensors

Exit status 0 when both agree within the tolerance.
"""

import json
import math
import sys
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.numpy import load_file

TOL = 1e-4


def main(folder):
    folder = Path(folder)
    ref = json.loads((folder / "reference.json").read_text())
    w = {k: torch.from_numpy(np.array(v, dtype=np.float32)) for k, v in load_file(folder / "weights.safetensors").items()}
    m = ref["model"]
    sh = ref["shape"]
    b, l, h, wd = sh["batch"], sh["len"], sh["height"], sh["width"]
    x = torch.tensor(ref["pairs"], dtype=torch.float32).reshape(b * l, 6, h, wd)

    # Encoder.
    for layer in ref["channels"]:
        n, k, s = layer["name"], layer["k"], layer["s"]
        conv = torch.nn.Conv2d(layer["in"], layer["out"], k, s, (k - 1) // 2, bias=not m["batch_norm"])
        conv.weight.data = w[f"encoder.{n}.conv.weight"]
        if not m["batch_norm"]:
            conv.bias.data = w[f"encoder.{n}.conv.bias"]
        with torch.no_grad():
            x = conv(x)
            if m["batch_norm"]:
                bn = torch.nn.BatchNorm2d(layer["out"], eps=1e-5).eval()
                bn.weight.data = w[f"encoder.{n}.bn.gamma"]
                bn.bias.data = w[f"encoder.{n}.bn.beta"]
                bn.running_mean = w[f"encoder.{n}.bn.running_mean"]
                bn.running_var = w[f"encoder.{n}.bn.running_var"]
                x = bn(x)
            x = F.leaky_relu(x, 0.1)
    if m.get("reduce", 0) > 0:
        red = torch.nn.Conv2d(x.shape[1], m["reduce"], 1)
        red.weight.data = w["reduce.weight"]
        red.bias.data = w["reduce.bias"]
        with torch.no_grad():
            feats = F.leaky_relu(red(x), 0.1).flatten(1)  # channel-major, as burn's reshape
    else:
        feats = x.mean(dim=(2, 3))
    worst = {"features": (feats.flatten() - torch.tensor(ref["features"])).abs().max().item()}

    # The camera code: one-hot of the clip's camera slot, then the mirrored bit.
    seq = feats.reshape(b, l, -1)
    slots = m.get("camera_code", 0)
    if slots > 0:
        code = torch.zeros(b, l, slots + 1)
        for i, c in enumerate(ref["codes"]):
            code[i, :, c["slot"]] = 1.0
            code[i, :, slots] = 1.0 if c["mirrored"] else 0.0
        seq = torch.cat([seq, code], dim=2)

    # LSTM.
    hdim, layers = m["lstm_hidden"], m["lstm_layers"]
    lstm = torch.nn.LSTM(seq.shape[2], hdim, layers, batch_first=True)
    for i in range(layers):
        gates = ["input_gate", "forget_gate", "cell_gate", "output_gate"]  # PyTorch's order i, f, g, o
        wi = torch.cat([w[f"lstm.{i}.{g}.input_transform.weight"].T for g in gates], 0)
        wh = torch.cat([w[f"lstm.{i}.{g}.hidden_transform.weight"].T for g in gates], 0)
        bi = torch.cat([w[f"lstm.{i}.{g}.input_transform.bias"] for g in gates], 0)
        bh = torch.cat([w[f"lstm.{i}.{g}.hidden_transform.bias"] for g in gates], 0)
        getattr(lstm, f"weight_ih_l{i}").data = wi
        getattr(lstm, f"weight_hh_l{i}").data = wh
        getattr(lstm, f"bias_ih_l{i}").data = bi
        getattr(lstm, f"bias_hh_l{i}").data = bh
    with torch.no_grad():
        hs, _ = lstm(seq)
        out = hs @ w["head.weight"] + w["head.bias"]
    xc = m["components"]
    log_w = F.log_softmax(out[..., :xc], dim=-1)
    mu = out[..., xc:7 * xc].reshape(b, l, xc, 6)
    sigma = F.softplus(out[..., 7 * xc:13 * xc].reshape(b, l, xc, 6)) + m["sigma_floor"]
    # Standardisation: a row per camera slot (one row for a camera-agnostic network).
    means = torch.tensor(ref["target_mean"]).reshape(-1, 6)
    stds = torch.tensor(ref["target_std"]).reshape(-1, 6)
    rows = [c["slot"] if means.shape[0] > 1 else 0 for c in ref["codes"]]
    mean = means[rows].unsqueeze(1)
    std = stds[rows].unsqueeze(1)
    y = (torch.tensor(ref["targets"]).reshape(b, l, 6) - mean) / std
    z = (y.unsqueeze(2) - mu) / sigma
    log_comp = -0.5 * (z ** 2).sum(-1) - sigma.log().sum(-1) - 3.0 * math.log(2 * math.pi)
    nll = -torch.logsumexp(log_w + log_comp, dim=-1)
    for name, t in [("log_w", log_w), ("mu", mu), ("sigma", sigma), ("nll", nll)]:
        worst[name] = (t.flatten() - torch.tensor(ref[name])).abs().max().item()
    ok = all(v <= TOL for v in worst.values())
    for k, v in worst.items():
        print(f"{'ok  ' if v <= TOL else 'FAIL'} {k:9s} max |burn − torch| = {v:.2e}")
    print("MDN-VO burn = PyTorch" if ok else "MISMATCH")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else "/tmp/mdn-ref"))
