#!/usr/bin/env python3
"""Numerics cross-check of aftvo's MDN-VO (burn) against the same network in PyTorch.

FlowNetS's contracting part (`nn.Conv2d`, padding (k−1)/2, LeakyReLU 0.1, optional
`nn.BatchNorm2d` in eval mode), the 1×1 reduction of conv6_1 flattened (or global average pooling), the camera code (one-hot
of the clip's camera slot and a mirrored bit) appended to that feature, a stacked `nn.LSTM` (burn's four gate
controllers packed into PyTorch's `weight_ih_l{k}` = [W_i; W_f; W_g; W_o] and the two biases),
the mixture head (log-softmax weights, means, `softplus + floor` sigmas) and the mixture NLL with
`torch.logsumexp` — and, where the configuration has them, FlowNetC's correlation after a shared
conv1 (`model.correlation`), the flow head on conv3_1 and its prediction fed to the LSTM
(`model.flow_head`, `model.flow_feed`) with the flow loss in training — are built with the exported burn weights (burn stores a Linear's weight as
[in, out], PyTorch as [out, in]) and compared with burn's outputs on the exported inputs (≤ 1e-4).
Then the backward pass: in training mode (batch norm on the batch's statistics, no dropout) the
gradient of the mean NLL with respect to every parameter, PyTorch's autograd against burn's
(`gradients.safetensors`), relative to each parameter's largest gradient (≤ 1e-3).

    cargo run --release -p aftvo -- export-reference --mdn --config small --out /tmp/mdn-ref
    python3 scripts/mdn_torch_crosscheck.py /tmp/mdn-ref     # needs: pip install torch safetensors
    # the correlation, flow head and flow feed (configs/mdn-flow.toml):
    cargo run --release -p aftvo -- export-reference --mdn --config configs/mdn-flow.toml --out /tmp/mdn-ref-flow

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
GRAD_TOL = 1e-3


class Net(torch.nn.Module):
    """The network of `reference.json`, its parameters the exported burn weights."""

    def __init__(self, ref, w):
        super().__init__()
        m = ref["model"]
        self.m = m
        self.convs = torch.nn.ModuleList()
        self.bns = torch.nn.ModuleList()
        self.keys = {}  # PyTorch parameter name -> (burn key, how to turn burn's into PyTorch's)
        for i, layer in enumerate(ref["channels"]):
            n, k, s = layer["name"], layer["k"], layer["s"]
            conv = torch.nn.Conv2d(layer["in"], layer["out"], k, s, (k - 1) // 2, bias=not m["batch_norm"])
            conv.weight.data = w[f"encoder.{n}.conv.weight"].clone()
            self.keys[f"convs.{i}.weight"] = (f"encoder.{n}.conv.weight", None)
            if not m["batch_norm"]:
                conv.bias.data = w[f"encoder.{n}.conv.bias"].clone()
                self.keys[f"convs.{i}.bias"] = (f"encoder.{n}.conv.bias", None)
            self.convs.append(conv)
            if m["batch_norm"]:
                bn = torch.nn.BatchNorm2d(layer["out"], eps=1e-5)
                bn.weight.data = w[f"encoder.{n}.bn.gamma"].clone()
                bn.bias.data = w[f"encoder.{n}.bn.beta"].clone()
                bn.running_mean = w[f"encoder.{n}.bn.running_mean"].clone()
                bn.running_var = w[f"encoder.{n}.bn.running_var"].clone()
                self.keys[f"bns.{i}.weight"] = (f"encoder.{n}.bn.gamma", None)
                self.keys[f"bns.{i}.bias"] = (f"encoder.{n}.bn.beta", None)
                self.bns.append(bn)
        self.flow_head = None
        if m.get("flow_head"):
            self.flow_head = torch.nn.Conv2d(w["flow_head.weight"].shape[1], 2, 3, 1, 1)
            self.flow_head.weight.data = w["flow_head.weight"].clone()
            self.flow_head.bias.data = w["flow_head.bias"].clone()
            self.keys["flow_head.weight"] = ("flow_head.weight", None)
            self.keys["flow_head.bias"] = ("flow_head.bias", None)
        self.red = None
        if m.get("reduce", 0) > 0:
            self.red = torch.nn.Conv2d(w["reduce.weight"].shape[1], m["reduce"], 1)
            self.red.weight.data = w["reduce.weight"].clone()
            self.red.bias.data = w["reduce.bias"].clone()
            self.keys["red.weight"] = ("reduce.weight", None)
            self.keys["red.bias"] = ("reduce.bias", None)
        # LSTM: burn's four gate controllers packed into PyTorch's [W_i; W_f; W_g; W_o].
        hdim, layers = m["lstm_hidden"], m["lstm_layers"]
        inp = w["lstm.0.input_gate.input_transform.weight"].shape[0]
        self.lstm = torch.nn.LSTM(inp, hdim, layers, batch_first=True)
        gates = ["input_gate", "forget_gate", "cell_gate", "output_gate"]
        for i in range(layers):
            for tp, bp in [("ih", "input_transform"), ("hh", "hidden_transform")]:
                getattr(self.lstm, f"weight_{tp}_l{i}").data = torch.cat([w[f"lstm.{i}.{g}.{bp}.weight"].T for g in gates], 0)
                getattr(self.lstm, f"bias_{tp}_l{i}").data = torch.cat([w[f"lstm.{i}.{g}.{bp}.bias"] for g in gates], 0)
                self.keys[f"lstm.weight_{tp}_l{i}"] = ([f"lstm.{i}.{g}.{bp}.weight" for g in gates], "gates_T")
                self.keys[f"lstm.bias_{tp}_l{i}"] = ([f"lstm.{i}.{g}.{bp}.bias" for g in gates], "gates")
        self.head_w = torch.nn.Parameter(w["head.weight"].clone())  # burn's [in, out]
        self.head_b = torch.nn.Parameter(w["head.bias"].clone())
        self.keys["head_w"] = ("head.weight", None)
        self.keys["head_b"] = ("head.bias", None)

    def block(self, i, x):
        x = self.convs[i](x)
        if self.m["batch_norm"]:
            x = self.bns[i](x)
        return F.leaky_relu(x, 0.1)

    @staticmethod
    def correlation(a, b, d):
        """FlowNetC's correlation: per displacement (dy outer, dx inner, ±d), the channel mean
        of a(y, x)·b(y + dy, x + dx), zero beyond b's border."""
        h, w = a.shape[-2:]
        bp = F.pad(b, (d, d, d, d))
        return torch.cat([(a * bp[..., i:i + h, j:j + w]).mean(1, keepdim=True)
                          for i in range(2 * d + 1) for j in range(2 * d + 1)], 1)

    def forward(self, x, ref, b, l):
        m = self.m
        d = m.get("correlation", 0)
        if d > 0:
            fa, fb = self.block(0, x[:, :3]), self.block(0, x[:, 3:])
            x = torch.cat([F.leaky_relu(self.correlation(fa, fb, d), 0.1), fa], 1)
            start = 1
        else:
            start = 0
        flow = None
        for i in range(start, len(self.convs)):
            x = self.block(i, x)
            if i == 3 and self.flow_head is not None:  # conv3_1
                flow = self.flow_head(x)
        if self.red is not None:
            feats = F.leaky_relu(self.red(x), 0.1).flatten(1)  # channel-major, as burn's reshape
        else:
            feats = x.mean(dim=(2, 3))
        if m.get("flow_feed"):
            feats = torch.cat([feats, flow.flatten(1)], 1)
        # The camera code: one-hot of the clip's camera slot, then the mirrored bit.
        seq = feats.reshape(b, l, -1)
        slots = m.get("camera_code", 0)
        if slots > 0:
            code = torch.zeros(b, l, slots + 1)
            for i, c in enumerate(ref["codes"]):
                code[i, :, c["slot"]] = 1.0
                code[i, :, slots] = 1.0 if c["mirrored"] else 0.0
            seq = torch.cat([seq, code], dim=2)
        hs, _ = self.lstm(seq)
        out = hs @ self.head_w + self.head_b
        xc = m["components"]
        log_w = F.log_softmax(out[..., :xc], dim=-1)
        mu = out[..., xc:7 * xc].reshape(b, l, xc, 6)
        sigma = F.softplus(out[..., 7 * xc:13 * xc].reshape(b, l, xc, 6)) + m["sigma_floor"]
        # Standardisation: a row per camera slot (one row for a camera-agnostic network).
        means = torch.tensor(ref["target_mean"]).reshape(-1, 6)
        stds = torch.tensor(ref["target_std"]).reshape(-1, 6)
        rows = [c["slot"] if means.shape[0] > 1 else 0 for c in ref["codes"]]
        y = (torch.tensor(ref["targets"]).reshape(b, l, 6) - means[rows].unsqueeze(1)) / stds[rows].unsqueeze(1)
        z = (y.unsqueeze(2) - mu) / sigma
        log_comp = -0.5 * (z ** 2).sum(-1) - sigma.log().sum(-1) - 3.0 * math.log(2 * math.pi)
        nll = -torch.logsumexp(log_w + log_comp, dim=-1)
        return feats, log_w, mu, sigma, nll, flow

    def burn_grad(self, name, g):
        """Burn's gradient of the PyTorch parameter `name`, in PyTorch's layout."""
        key, how = self.keys[name]
        if how == "gates_T":
            return torch.cat([g[k].T for k in key], 0)
        if how == "gates":
            return torch.cat([g[k] for k in key], 0)
        return g[key]


def main(folder):
    folder = Path(folder)
    ref = json.loads((folder / "reference.json").read_text())
    load = lambda f: {k: torch.from_numpy(np.array(v, dtype=np.float32)) for k, v in load_file(folder / f).items()}
    w = load("weights.safetensors")
    sh = ref["shape"]
    b, l, h, wd = sh["batch"], sh["len"], sh["height"], sh["width"]
    x = torch.tensor(ref["pairs"], dtype=torch.float32).reshape(b * l, 6, h, wd)

    # Forward, inference mode (batch norm on its running statistics).
    net = Net(ref, w).eval()
    with torch.no_grad():
        feats, log_w, mu, sigma, nll, flow = net(x, ref, b, l)
    worst = {"features": (feats.flatten() - torch.tensor(ref["features"])).abs().max().item()}
    if flow is not None:
        worst["flow"] = (flow.flatten() - torch.tensor(ref["flow"])).abs().max().item()
    for name, t in [("log_w", log_w), ("mu", mu), ("sigma", sigma), ("nll", nll)]:
        worst[name] = (t.flatten() - torch.tensor(ref[name])).abs().max().item()
    ok = all(v <= TOL for v in worst.values())
    for k, v in worst.items():
        print(f"{'ok  ' if v <= TOL else 'FAIL'} {k:9s} max |burn − torch| = {v:.2e}")

    # Backward, training mode (batch norm on the batch's statistics, no dropout): the gradient
    # of the mean NLL with respect to every parameter, relative to the largest entry of each.
    gpath = folder / "gradients.safetensors"
    if gpath.exists():
        g = load("gradients.safetensors")
        net = Net(ref, w).train()
        *_, nll, flow = net(x, ref, b, l)
        loss = nll.mean()
        if flow is not None:
            fh, fw = ref["flow_cells"]
            target = torch.tensor(ref["flow_target"]).reshape(b * l, 2, fh, fw)
            mask = torch.tensor(ref["flow_mask"]).reshape(b * l, 1, fh, fw)
            loss = loss + (((flow - target) ** 2) * mask).sum() / mask.sum().clamp_min(1) / 2
        d = abs(loss.item() - ref["train_loss"])
        print(f"{'ok  ' if d <= TOL else 'FAIL'} training loss |burn − torch| = {d:.2e}")
        ok &= d <= TOL
        loss.backward()
        worst_rel, where = 0.0, ""
        for name, p in net.named_parameters():
            theirs = net.burn_grad(name, g)
            rel = ((p.grad - theirs).abs().max() / p.grad.abs().max().clamp_min(1e-12)).item()
            if rel > worst_rel:
                worst_rel, where = rel, name
        gok = worst_rel <= GRAD_TOL
        print(f"{'ok  ' if gok else 'FAIL'} gradients of {len(list(net.parameters()))} parameters: worst max|Δ|/max|g| = {worst_rel:.2e} ({where})")
        ok &= gok
    else:
        print(f"(no {gpath.name}: gradients not checked)")
    print("MDN-VO burn = PyTorch" if ok else "MISMATCH")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else "/tmp/mdn-ref"))
