"""Golden fixture of VI-Net's translation-and-size network: an independent PyTorch forward and
backward (float64 layers, float32 neighbourhoods).

Written from the official code (JiehongLin/VI-Net: model/PN2.py, PointNet2MSG in
model/module.py) and the semantics of the PointNet++ library it builds on (PointnetSAModuleMSG
with use_xyz, PointnetFPModule, SharedMLP: 1x1 convolutions without bias, batch norm, ReLU), not
from the project's Rust code. The library's CUDA operations are replaced by plain equivalents:
  - `furthest_point_sample`: the first point, then the largest float32 squared distance to the
    chosen set (the earlier point on ties), no test on the points' norm;
  - `ball_query`: the first `nsample` points in index order strictly inside the radius, the
    first repeated to fill;
  - `three_nn`: float32 squared distances, a stable sort (the earlier point on ties), then
    `three_interpolate` with weights 1 / (sqrt(d) + 1e-8), normalised.
Everything else is torch in float64: grouping with the offsets before the features, the shared
MLPs, the maximum over each ball, the two scales concatenated, feature propagation (the
interpolated features before the level's own), the heads (1x1 convolutions with bias, batch
norm, ReLU, the output convolution; dropout 0 here so that training mode is deterministic), the
translation as the mean of point plus offset, the size of the instance's category, and the L1
losses. Batch norm runs in training mode (running statistics updated with the unbiased variance)
and in evaluation mode; the weight gradients are taken in evaluation mode.

Usage (any torch; no GPU):
    python3 scripts/make_vinet_ts_fixture.py [--out tests/fixtures/vinet-ts]

Writes, under --out: config.json (dualpose_model::vinet::pointnet::TsNetConfig's JSON),
weights.safetensors (Burn's names and layouts, Linear weights [in, out], float32) and
golden.safetensors (the points, colours, classes and targets, neighbourhood indices, the
training-mode point features, outputs, losses and running statistics, the evaluation-mode
outputs and loss, and weight gradients, float32).
"""

import argparse
import math
import os

import numpy as np
import torch
import torch.nn.functional as F
from safetensors_io import write_fixture

torch.set_default_dtype(torch.float64)

CONFIG = {
    "classes": 6,
    "centres": [64, 32, 16, 8],
    "radii": [[0.02, 0.04], [0.04, 0.08], [0.08, 0.12], [0.12, 0.2]],
    "samples": [8, 16],
    "abstraction": [[8, 8, 16], [8, 8, 16], [16, 16, 32], [16, 16, 32]],
    "propagation": [[32, 32], [32, 24], [24, 24], [32, 32]],
    "head_hidden": [24, 16],
    "dropout": 0.0,
}
BATCH = 4
POINTS = 256
INPUT_CHANNELS = 6
GRADIENT_NAMES = [
    "abstraction.0.scales.0.layers.0.linear.weight",
    "abstraction.3.scales.1.layers.2.linear.weight",
    "propagation.0.mlp.layers.1.linear.weight",
    "propagation.3.mlp.layers.0.norm.bn.gamma",
    "translation.hidden.0.weight",
    "translation.output.bias",
    "size.norms.1.bn.beta",
    "size.output.weight",
]
RUNNING_NAMES = [
    "abstraction.0.scales.1.layers.0.norm",
    "propagation.0.mlp.layers.1.norm",
    "size.norms.0",
]


# ---------------------------------------------------------------------------------------------
# The library's CUDA operations, plainly


def fps(xyz, count):
    xyz = xyz.astype(np.float32)
    nearest = np.full(len(xyz), 1e10, dtype=np.float32)
    chosen, last = [], 0
    for _ in range(count):
        chosen.append(last)
        d = xyz - xyz[last]
        d = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2]
        nearest = np.minimum(nearest, d)
        last = int(np.argmax(nearest))  # the first maximum
    return np.array(chosen)


def ball_query(xyz, centres, radius, nsample):
    xyz, centres = xyz.astype(np.float32), centres.astype(np.float32)
    out = np.zeros((len(centres), nsample), dtype=np.int64)
    r2 = np.float32(radius) * np.float32(radius)
    for j, c in enumerate(centres):
        d = xyz - c
        d = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2]
        inside = np.nonzero(d < r2)[0][:nsample]
        if len(inside):
            out[j, :] = inside[0]
            out[j, : len(inside)] = inside
    return out


def three_nn(unknown, known):
    unknown, known = unknown.astype(np.float32), known.astype(np.float32)
    d = unknown[:, None, :] - known[None, :, :]
    d = d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2]
    idx = np.argsort(d, axis=1, kind="stable")[:, :3]
    dist = np.sqrt(np.take_along_axis(d, idx, 1).astype(np.float64))
    recip = 1.0 / (dist + 1e-8)
    return idx, recip / recip.sum(1, keepdims=True)


# ---------------------------------------------------------------------------------------------
# Weights, in Burn's names, with the official initialisation (batch norm perturbed)


def draw_weights(cfg, rng):
    w = {}

    def norm(name, c):
        w[name + ".bn.gamma"] = 1.0 + 0.2 * rng.standard_normal(c)
        w[name + ".bn.beta"] = 0.2 * rng.standard_normal(c)
        w[name + ".bn.running_mean"] = 0.1 * rng.standard_normal(c)
        w[name + ".bn.running_var"] = rng.uniform(0.5, 1.5, c)

    def shared_mlp(name, c_in, widths):
        for i, c_out in enumerate(widths):
            # kaiming_normal_ (fan in) of the library's 1x1 convolutions, no bias.
            w[f"{name}.layers.{i}.linear.weight"] = rng.normal(0.0, math.sqrt(2.0 / c_in), (c_in, c_out))
            norm(f"{name}.layers.{i}.norm", c_out)
            c_in = c_out

    channels = [INPUT_CHANNELS] + [2 * a[-1] for a in cfg["abstraction"]]
    for l, widths in enumerate(cfg["abstraction"]):
        for s in range(2):
            shared_mlp(f"abstraction.{l}.scales.{s}", channels[l] + 3, widths)
    above = channels[-1]
    for l in reversed(range(len(cfg["centres"]))):
        shared_mlp(f"propagation.{l}.mlp", above + channels[l], cfg["propagation"][l])
        above = cfg["propagation"][l][-1]

    def head(name, c_in, c_out):
        widths = cfg["head_hidden"] + [c_out]
        for i, d_out in enumerate(widths):
            # nn.Conv1d's default, uniform(+-1/sqrt(fan_in)) for weight and bias.
            bound = 1.0 / math.sqrt(c_in)
            key = f"{name}.output" if i == len(widths) - 1 else f"{name}.hidden.{i}"
            w[key + ".weight"] = rng.uniform(-bound, bound, (c_in, d_out))
            w[key + ".bias"] = rng.uniform(-bound, bound, (d_out,))
            if i < len(widths) - 1:
                norm(f"{name}.norms.{i}", d_out)
            c_in = d_out

    head("translation", cfg["propagation"][0][-1], 3)
    head("size", cfg["propagation"][0][-1], 3 * cfg["classes"])
    return w


# ---------------------------------------------------------------------------------------------
# The network


class Net:
    def __init__(self, params, training):
        self.p = params
        self.training = training

    def bn(self, x, name):
        p = self.p
        return F.batch_norm(
            x, p[name + ".bn.running_mean"], p[name + ".bn.running_var"],
            p[name + ".bn.gamma"], p[name + ".bn.beta"],
            training=self.training, momentum=0.1, eps=1e-5,
        )

    def shared_mlp(self, x, name):
        # x: [B, C, P, S]
        i = 0
        while f"{name}.layers.{i}.linear.weight" in self.p:
            weight = self.p[f"{name}.layers.{i}.linear.weight"].t()[:, :, None, None]
            x = F.relu(self.bn(F.conv2d(x, weight), f"{name}.layers.{i}.norm"))
            i += 1
        return x

    def head(self, x, name):
        # x: [B, C, N]
        i = 0
        while f"{name}.hidden.{i}.weight" in self.p:
            weight = self.p[f"{name}.hidden.{i}.weight"].t()[:, :, None]
            x = F.conv1d(x, weight, self.p[f"{name}.hidden.{i}.bias"])
            x = F.relu(self.bn(x, f"{name}.norms.{i}"))
            i += 1
        weight = self.p[f"{name}.output.weight"].t()[:, :, None]
        return F.conv1d(x, weight, self.p[f"{name}.output.bias"])

    def forward(self, plan, pts, rgb, classes, cfg):
        b, n, _ = pts.shape
        xyz = [torch.tensor(plan["xyz"][0])]
        feats = [torch.cat([pts, rgb], 2).transpose(1, 2)]  # [B, 6, N]
        for l in range(len(cfg["centres"])):
            centres = torch.tensor(plan["xyz"][l + 1])
            pooled = []
            for s in range(2):
                idx = torch.tensor(plan["balls"][l][s])  # [B, P, S]
                batch = torch.arange(b)[:, None, None]
                grouped_xyz = xyz[l][batch, idx] - centres[:, :, None, :]  # [B, P, S, 3]
                grouped = feats[l].transpose(1, 2)[batch, idx]  # [B, P, S, C]
                x = torch.cat([grouped_xyz, grouped], 3).permute(0, 3, 1, 2)
                x = self.shared_mlp(x, f"abstraction.{l}.scales.{s}")
                pooled.append(x.max(3)[0])
            xyz.append(centres)
            feats.append(torch.cat(pooled, 1))
        above = feats[-1]
        for l in reversed(range(len(cfg["centres"]))):
            idx, weight = plan["nn"][l]
            idx, weight = torch.tensor(idx), torch.tensor(weight)  # [B, N_l, 3]
            batch = torch.arange(b)[:, None, None]
            picked = above.transpose(1, 2)[batch, idx]  # [B, N_l, 3, C]
            interp = (picked * weight[..., None]).sum(2).transpose(1, 2)
            x = torch.cat([interp, feats[l]], 1)[:, :, :, None]
            above = self.shared_mlp(x, f"propagation.{l}.mlp")[:, :, :, 0]
        features = above  # [B, C, N]
        t = (self.head(features, "translation") + pts.transpose(1, 2)).mean(2)
        k = cfg["classes"]
        s = self.head(features, "size").reshape(b, k, 3, n).mean(3)
        s = s[torch.arange(b), torch.tensor(classes)]
        return {"features": features.transpose(1, 2).reshape(b * n, -1), "translation": t, "size": s}


def make_plan(points, cfg):
    plan = {"xyz": [np.stack(points)], "balls": [], "nn": []}
    for l, count in enumerate(cfg["centres"]):
        below = plan["xyz"][l]
        centres = np.stack([p[fps(p, count)] for p in below])
        plan["balls"].append([
            np.stack([ball_query(p, c, cfg["radii"][l][s], cfg["samples"][s]) for p, c in zip(below, centres)])
            for s in range(2)
        ])
        plan["xyz"].append(centres)
    for l in range(len(cfg["centres"])):
        pairs = [three_nn(u, k) for u, k in zip(plan["xyz"][l], plan["xyz"][l + 1])]
        plan["nn"].append((np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs])))
    return plan


def instance(rng):
    # A box's visible faces, turned, with noise; centred by its mean as the official ts mode.
    extents = rng.uniform(0.05, 0.2, 3)
    uv = rng.uniform(-0.5, 0.5, (POINTS, 3)) * extents
    face = rng.integers(0, 3, POINTS)
    uv[np.arange(POINTS), face] = -0.5 * extents[face]
    q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    pts = uv @ q.T + rng.normal(0.0, 0.002, (POINTS, 3))
    pts = (pts - pts.mean(0)).astype(np.float32)
    return pts, rng.uniform(0.0, 1.0, (POINTS, 3)).astype(np.float32)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="tests/fixtures/vinet-ts")
    parser.add_argument("--seed", type=int, default=11)
    args = parser.parse_args()
    os.makedirs(args.out, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    cfg = CONFIG
    weights = draw_weights(cfg, rng)
    points, colours = zip(*(instance(rng) for _ in range(BATCH)))
    classes = rng.integers(0, cfg["classes"], BATCH)
    target_t = rng.normal(0.0, 0.02, (BATCH, 3))
    target_s = rng.uniform(0.05, 0.3, (BATCH, 3))
    plan = make_plan(points, cfg)
    golden = {f"points.{i}": p for i, p in enumerate(points)}
    golden.update({f"colours.{i}": c for i, c in enumerate(colours)})
    golden["classes"] = classes.astype(np.float32)
    golden["target.translation"], golden["target.size"] = target_t, target_s
    golden["plan.centres.0"] = np.stack([fps(p, cfg["centres"][0]) for p in points]).astype(np.float32)
    golden["plan.ball.0.1"] = plan["balls"][0][1].astype(np.float32)
    golden["plan.ball.2.0"] = plan["balls"][2][0].astype(np.float32)
    golden["plan.nn.0"] = plan["nn"][0][0].astype(np.float32)
    golden["plan.weights.0"] = plan["nn"][0][1]

    def params(requires_grad):
        out = {}
        for k, v in weights.items():
            t = torch.tensor(v)
            if requires_grad and not k.endswith(("running_mean", "running_var")):
                t.requires_grad_(True)
            out[k] = t
        return out

    pts = torch.tensor(np.stack(points), dtype=torch.float64)
    rgb = torch.tensor(np.stack(colours), dtype=torch.float64)

    def losses(out):
        lt = (out["translation"] - torch.tensor(target_t)).abs().mean()
        ls = (out["size"] - torch.tensor(target_s)).abs().mean()
        return lt + ls, lt, ls

    p = params(False)
    with torch.no_grad():
        out = Net(p, training=True).forward(plan, pts, rgb, classes, cfg)
        total, lt, ls = losses(out)
    for key in ("features", "translation", "size"):
        golden[f"train.{key}"] = out[key].numpy()
    golden["loss.total"], golden["loss.translation"], golden["loss.size"] = (
        v.numpy().reshape(1) for v in (total, lt, ls)
    )
    for name in RUNNING_NAMES:
        golden[f"running.{name}.running_mean"] = p[name + ".bn.running_mean"].numpy()
        golden[f"running.{name}.running_var"] = p[name + ".bn.running_var"].numpy()

    p = params(True)
    out = Net(p, training=False).forward(plan, pts, rgb, classes, cfg)
    total = losses(out)[0]
    total.backward()
    golden["eval.translation"] = out["translation"].detach().numpy()
    golden["eval.size"] = out["size"].detach().numpy()
    golden["eval.loss"] = total.detach().numpy().reshape(1)
    for name in GRADIENT_NAMES:
        golden[f"grad.{name}"] = p[name].grad.numpy()

    weights = {k: np.asarray(v, dtype=np.float32) for k, v in weights.items()}
    golden = write_fixture(args.out, weights, golden, cfg)
    print(f"train loss {float(golden['loss.total'][0]):.6f}, eval loss {float(total.detach()):.6f}")


if __name__ == "__main__":
    main()
