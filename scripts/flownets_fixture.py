#!/usr/bin/env python3
"""Writes small PyTorch FlowNetS checkpoints in the layout of ClementPinard's FlowNetPytorch
(`torch.save({"epoch", "arch", "div_flow", "state_dict"}, path)`; keys `convX.0.weight`,
`convX.0.bias` — or, with batch norm, `convX.0.weight` and `convX.1.{weight,bias,running_mean,
running_var,num_batches_tracked}` — plus decoder keys that aftvo ignores), at a reduced width,
with the encoder's output (conv6_1's map) on a fixed input, for
`crates/aftvo-nn/tests/mdn.rs` (the `--init flownets.pth` import).

    ~/.cache/aftvo/torch-venv/bin/python scripts/flownets_fixture.py crates/aftvo-nn/tests/data

Needs torch. Each checkpoint is ~100 KB (width 1/32).
"""

import json
import sys
from pathlib import Path

import torch
import torch.nn as nn

LAYERS = [("conv1", 6, 64, 7, 2), ("conv2", 64, 128, 5, 2), ("conv3", 128, 256, 5, 2),
          ("conv3_1", 256, 256, 3, 1), ("conv4", 256, 512, 3, 2), ("conv4_1", 512, 512, 3, 1),
          ("conv5", 512, 512, 3, 2), ("conv5_1", 512, 512, 3, 1), ("conv6", 512, 1024, 3, 2),
          ("conv6_1", 1024, 1024, 3, 1)]


def channels(full, width):
    return 6 if full == 6 else max(4, round(full * width))


def conv(bn, cin, cout, k, s):
    # As FlowNetPytorch's models/util.py `conv`.
    if bn:
        return nn.Sequential(nn.Conv2d(cin, cout, k, s, (k - 1) // 2, bias=False), nn.BatchNorm2d(cout),
                             nn.LeakyReLU(0.1, inplace=True))
    return nn.Sequential(nn.Conv2d(cin, cout, k, s, (k - 1) // 2, bias=True), nn.LeakyReLU(0.1, inplace=True))


class FlowNetS(nn.Module):
    def __init__(self, width, bn):
        super().__init__()
        for name, cin, cout, k, s in LAYERS:
            setattr(self, name, conv(bn, channels(cin, width), channels(cout, width), k, s))
        c6 = channels(1024, width)
        # Decoder layers of FlowNetS (aftvo ignores them).
        self.deconv5 = nn.Sequential(nn.ConvTranspose2d(c6, 8, 4, 2, 1, bias=False), nn.LeakyReLU(0.1))
        self.predict_flow6 = nn.Conv2d(c6, 2, 3, 1, 1, bias=False)
        self.upsampled_flow6_to_5 = nn.ConvTranspose2d(2, 2, 4, 2, 1, bias=False)

    def encode(self, x):
        for name, *_ in LAYERS:
            x = getattr(self, name)(x)
        return x


def main(out):
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(7)
    width = 1.0 / 32.0
    h, w = 40, 56
    x = torch.arange(6 * h * w, dtype=torch.float32).reshape(1, 6, h, w)
    x = torch.sin(x * 0.37) * 0.5
    doc = {"width": width, "input": [w, h], "input_formula": "sin(0.37 * i) * 0.5, i = 0 .. 6*H*W in NCHW order"}
    for bn in [False, True]:
        net = FlowNetS(width, bn)
        if bn:
            # Non-trivial running statistics, as a trained network has.
            for m in net.modules():
                if isinstance(m, nn.BatchNorm2d):
                    m.running_mean.uniform_(-0.2, 0.2)
                    m.running_var.uniform_(0.5, 1.5)
                    m.weight.data.uniform_(0.5, 1.5)
                    m.bias.data.uniform_(-0.1, 0.1)
        net.eval()
        with torch.no_grad():
            y = net.encode(x)
        name = "flownets_bn_tiny.pth.tar" if bn else "flownets_tiny.pth.tar"
        torch.save({"epoch": 1, "arch": "flownets_bn" if bn else "flownets", "div_flow": 20,
                    "state_dict": net.state_dict()}, out / name)
        doc[name] = {"batch_norm": bn, "shape": list(y.shape), "output": y.flatten().tolist()}
    (out / "flownets_tiny.json").write_text(json.dumps(doc))
    print(f"wrote {out}/flownets_tiny.pth.tar, flownets_bn_tiny.pth.tar, flownets_tiny.json")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "crates/aftvo-nn/tests/data")
