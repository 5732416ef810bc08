#!/usr/bin/env python3
"""Numerics cross-check of aftvo's AFT (burn) against the same architecture in PyTorch.

PyTorch's own `nn.TransformerEncoder` / `nn.TransformerDecoder` (post-norm, ReLU, batch_first) are
built with the exported burn weights (burn stores a Linear's weight as [in, out]; PyTorch as
[out, in]; PyTorch's attention packs q, k, v into one `in_proj`), fed the exported inputs, and
compared with burn's outputs: teacher-forced and autoregressive decoding (≤ 1e-4). Poses are
modelled standardised with the training targets' mean and std (fed back standardised, read out as
`mean + std ⊙ Linear(h)`); the export uses a non-trivial standardisation so that this is checked too.

    cargo run --release -p aftvo -- export-reference --config small --out /tmp/aft-ref
    python3 scripts/torch_crosscheck.py /tmp/aft-ref          # needs: pip install torch safetensors

Exit status 0 when both agree within the tolerance.
"""

import json
import math
import sys
from pathlib import Path

import numpy as np
import torch
from safetensors.numpy import load_file

TOL = 1e-4


def sinusoid_table(positions, d):
    t = np.zeros((positions, d), dtype=np.float32)
    for p in range(positions):
        for i in range(d // 2):
            angle = p / (10000.0 ** (2.0 * i / d))
            t[p, 2 * i] = np.float32(math.sin(angle))
            t[p, 2 * i + 1] = np.float32(math.cos(angle))
    return torch.from_numpy(t)


class TorchAft(torch.nn.Module):
    def __init__(self, m, feature_dim, n_cameras, target_mean, target_std, residual_mean, residual_std,
                 dropout=0.0):
        # dropout: the configuration's rate for training (bench/aft_torch_reference.py); the
        # cross-check runs in eval mode, where it does nothing.
        super().__init__()
        self.register_buffer("target_mean", torch.tensor(target_mean, dtype=torch.float32))
        self.register_buffer("target_std", torch.tensor(target_std, dtype=torch.float32))
        self.register_buffer("residual_mean", torch.tensor(residual_mean, dtype=torch.float32))
        self.register_buffer("residual_std", torch.tensor(residual_std, dtype=torch.float32))
        self.with_prior = m.get("prior", "none") != "none"
        self.feedback = m.get("feedback", "outputs")
        d = m["d_model"]
        self.time_encoding = m["time_encoding"]
        self.source_encoding = m["source_encoding"]
        self.input = torch.nn.Linear(feature_dim, d)
        self.source = torch.nn.Linear(n_cameras, d, bias=False)
        self.target_embed = torch.nn.Linear(6, d)
        self.prior_embed = torch.nn.Linear(12, d) if self.with_prior else None
        self.output = torch.nn.Linear(d, 6)
        self.drop = torch.nn.Dropout(dropout)  # after the embeddings, as burn's model
        enc_layer = torch.nn.TransformerEncoderLayer(d, m["n_heads"], m["d_ff"], dropout=dropout, activation="relu",
                                                     layer_norm_eps=1e-5, batch_first=True, norm_first=False)
        dec_layer = torch.nn.TransformerDecoderLayer(d, m["n_heads"], m["d_ff"], dropout=dropout, activation="relu",
                                                     layer_norm_eps=1e-5, batch_first=True, norm_first=False)
        self.encoder = torch.nn.TransformerEncoder(enc_layer, m["encoder_layers"], enable_nested_tensor=False)
        self.decoder = torch.nn.TransformerDecoder(dec_layer, m["decoder_layers"])
        self.register_buffer("pe", sinusoid_table(m["max_positions"], d))

    def pos(self, idx):
        if self.time_encoding == "none":
            return 0.0
        return self.pe[idx]

    def encode(self, features, token_pos, token_camera, token_pad):
        x = self.input(features) + self.pos(token_pos)
        if self.source_encoding:
            x = x + self.source(token_camera)
        return self.encoder(self.drop(x), src_key_padding_mask=token_pad)

    def decode_step(self, memory, decoder_in, prior, query_pos, token_pad, query_pad=None):
        # Poses are modelled standardised: fed back as (y - mean) / std, read out as mean + std * out.
        if self.feedback == "outputs":
            y = self.target_embed((decoder_in - self.target_mean) / self.target_std) + self.pos(query_pos)
        else:  # nothing fed back: the step is its query's position (and prior)
            y = torch.zeros(decoder_in.shape[0], decoder_in.shape[1], self.pe.shape[1]) + self.pos(query_pos)
        if self.with_prior:
            # The step's prior: its mean standardised as the poses, its ln sigmas as given; the
            # output is the prior's mean plus a standardised correction.
            p = torch.cat([(prior[..., :6] - self.target_mean) / self.target_std, prior[..., 6:]], dim=-1)
            y = y + self.prior_embed(p)
        y = self.drop(y)
        u = y.shape[1]
        causal = torch.triu(torch.ones(u, u, dtype=torch.bool), diagonal=1)
        h = self.decoder(y, memory, tgt_mask=causal, tgt_key_padding_mask=query_pad,
                         memory_key_padding_mask=token_pad)
        if self.with_prior:
            return prior[..., :6] + self.output(h) * self.residual_std + self.residual_mean
        return self.output(h) * self.target_std + self.target_mean


def linear(mod, w, name, bias=True):
    mod.weight.data = torch.from_numpy(w[f"{name}.weight"].T.copy())
    if bias:
        mod.bias.data = torch.from_numpy(w[f"{name}.bias"].copy())


def attention(mha, w, name):
    q, k, v = (w[f"{name}.{p}.weight"].T for p in ("query", "key", "value"))
    mha.in_proj_weight.data = torch.from_numpy(np.concatenate([q, k, v], axis=0).copy())
    mha.in_proj_bias.data = torch.from_numpy(
        np.concatenate([w[f"{name}.{p}.bias"] for p in ("query", "key", "value")]).copy())
    linear(mha.out_proj, w, f"{name}.output")


def norm(ln, w, name):
    ln.weight.data = torch.from_numpy(w[f"{name}.gamma"].copy())
    ln.bias.data = torch.from_numpy(w[f"{name}.beta"].copy())


def load(model, w, m):
    linear(model.input, w, "input")
    linear(model.source, w, "source", bias=False)
    linear(model.target_embed, w, "target_embed")
    if model.with_prior:
        linear(model.prior_embed, w, "prior_embed")
    linear(model.output, w, "output")
    for i, layer in enumerate(model.encoder.layers):
        p = f"encoder.layers.{i}"
        attention(layer.self_attn, w, f"{p}.mha")
        linear(layer.linear1, w, f"{p}.pwff.linear_inner")
        linear(layer.linear2, w, f"{p}.pwff.linear_outer")
        norm(layer.norm1, w, f"{p}.norm_1")  # burn post-norm: norm_1 after attention
        norm(layer.norm2, w, f"{p}.norm_2")  # norm_2 after the feed-forward
    for i, layer in enumerate(model.decoder.layers):
        p = f"decoder.layers.{i}"
        attention(layer.self_attn, w, f"{p}.self_attn")
        attention(layer.multihead_attn, w, f"{p}.cross_attn")
        linear(layer.linear1, w, f"{p}.pwff.linear_inner")
        linear(layer.linear2, w, f"{p}.pwff.linear_outer")
        norm(layer.norm1, w, f"{p}.norm_1")
        norm(layer.norm2, w, f"{p}.norm_2")
        norm(layer.norm3, w, f"{p}.norm_3")


def main():
    if len(sys.argv) != 2:
        print(__doc__)
        return 2
    d = Path(sys.argv[1])
    ref = json.loads((d / "reference.json").read_text())
    w = load_file(str(d / "weights.safetensors"))
    m = ref["model"]
    s = ref["shape"]
    b, n, f, u = s["batch"], s["tokens"], s["features"], s["steps"]
    model = TorchAft(m, f, ref["n_cameras"], ref["target_mean"], ref["target_std"],
                     ref["residual_mean"], ref["residual_std"]).eval()
    load(model, w, m)
    t = lambda key, shape, dtype=torch.float32: torch.tensor(ref[key], dtype=dtype).reshape(shape)
    features = t("features", (b, n, f))
    token_pos = t("token_pos", (b, n), torch.long)
    token_camera = t("token_camera", (b, n, ref["n_cameras"]))
    token_pad = t("token_pad", (b, n), torch.bool)
    decoder_in = t("decoder_in", (b, u, 6))
    query_pos = t("query_pos", (b, u), torch.long)
    query_pad = t("query_pad", (b, u), torch.bool)
    prior = t("prior", (b, u, 12))
    burn_forward = np.array(ref["forward"], dtype=np.float32).reshape(b, u, 6)
    burn_decode = np.array(ref["decode"], dtype=np.float32).reshape(b, u, 6)
    with torch.no_grad():
        memory = model.encode(features, token_pos, token_camera, token_pad)
        forward = model.decode_step(memory, decoder_in, prior, query_pos, token_pad, query_pad).numpy()
        inputs = torch.zeros(b, 1, 6)
        outs = []
        for step in range(u):
            o = model.decode_step(memory, inputs, prior[:, : step + 1], query_pos[:, : step + 1],
                                  token_pad)[:, -1:, :]
            outs.append(o)
            inputs = torch.cat([inputs, o], dim=1)
        decode = torch.cat(outs, dim=1).numpy()
    worst = {}
    for name, ours, theirs in (("teacher-forced", burn_forward, forward), ("autoregressive", burn_decode, decode)):
        e = 0.0
        for i, steps in enumerate(ref["steps"]):
            e = max(e, float(np.abs(ours[i, :steps] - theirs[i, :steps]).max()))
        worst[name] = e
        print(f"{name:>15}: max |burn − torch| = {e:.2e} over {sum(ref['steps'])} steps "
              f"(output scale {np.abs(theirs).max():.3f})")
    ok = all(v <= TOL for v in worst.values())
    print("1 passed, 0 failed" if ok else "0 passed, 1 failed")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
