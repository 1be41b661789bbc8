"""Golden fixture of VI-Net: an independent float64 PyTorch forward and backward.

Written from the official code (JiehongLin/VI-Net: model/layer.py, model/module.py,
model/VI_Net.py, model/loss.py, lib/sphericalmap_utils/smap_utils.py and its kernel,
utils/rotation_utils.py), not from the project's Rust code. The official CUDA operations are
replaced by plain equivalents:
  - `sphericalmap` (the map of the farthest point per cell, r <= 0.6): a loop over the points in
    order, keeping a strictly larger distance (the earlier of two equal points wins; the CUDA
    kernel races there);
  - `three_nn` / `three_interpolate`: squared distances in float64, a stable sort (the lower
    index wins ties, as the kernel's strict comparisons), the square root, inverse-distance
    weights, and a gather.
Everything else is the official formulation in torch: the spherical padding, SPA-SConv as the
maximum of the plain and the flipped pass, SPA-SMaxPool, the ResNet-18 encoders (every block
undilated, as the official `_make_layer` builds them), the fusion and the FPN with bilinear
aligned-corner upsampling, the V-branch's maxima over rows and columns, the I-branch's
convolutions and MLP, `Ortho6d2Mat`, the sigmoid focal loss and the L1 rotation loss, batch
normalisation in training mode (running statistics updated with the unbiased variance) and in
evaluation mode.

The network is VI-Net's architecture at the widths in CONFIG (a 32 x 32 grid, narrow layers, so
that the fixture stays small); the weights are drawn here with the official initialisation, and
the batch-norm parameters and running statistics perturbed so that they are tested too. The
weight gradients are taken in evaluation mode (running statistics): in training mode, the
batch normalisation over the fixture's 8 instances is ill-conditioned at random weights (a
channel that ReLU leaves nearly constant over the batch), which turns the 1e-5 float32 noise of
a backend's convolutions into 1e-3 gradient differences that say nothing about the layers.

Usage (any torch; no GPU):
    python3 scripts/make_vinet_fixture.py [--out tests/fixtures/vinet]
    python3 scripts/make_vinet_fixture.py --bench small --batch 32 [--threads 2]

With --bench, the same layers are the speed reference of `dualpose bench vinet`: the preset's
network in float32 with the official initialisation, a training step (forward, loss, backward,
Adam (0.5, 0.999), epsilon 1e-6) at --batch and a batch-1 forward in evaluation mode, medians of
--iters runs after a warm-up, printed as JSON.

Writes, under --out:
    config.json             the configuration (dualpose_model::VINetConfig's JSON)
    weights.safetensors     the weights in Burn's names and layouts (Linear weights [in, out]),
                            float32
    golden.safetensors      the points, colours and bins, the maps, the training-mode outputs,
                            losses and updated running statistics, the evaluation-mode outputs,
                            and the weight gradients of the loss in evaluation mode, float32
                            (computed in float64)
"""

import argparse
import json
import math
import os

import numpy as np
import torch
import torch.nn.functional as F
from safetensors_io import write_fixture

torch.set_default_dtype(torch.float64)

CONFIG = {
    "grid": 32,
    "dis_channels": 1,
    "rgb_channels": 3,
    "widths": [8, 16, 16, 16],
    "blocks": [2, 2, 2, 2],
    "viewpoint_embed": [16, 32],
    "classifier_hidden": [16, 8],
    "inplane_convs": [16, 16, 16, 32, 32],
    "inplane_hidden": [16, 8],
}
BATCH = 8
POINTS = 400
VIEWPOINT_WEIGHT = 100.0
MAX_RADIUS = 0.6
LAYER_STRIDES = [1, 2, 2, 1]
# The parameters whose gradients the fixture records.
GRADIENT_NAMES = [
    "backbone.distance.stem.conv.weight",
    "backbone.colour.layers.1.0.shortcut.conv.weight",
    "backbone.colour.layers.2.1.norm2.bn.gamma",
    "backbone.fuse_coarse.conv.conv.weight",
    "backbone.pyramid.output.norm.bn.beta",
    "viewpoint.embed.1.weight",
    "viewpoint.azimuth.output.weight",
    "viewpoint.colatitude.hidden.0.weight",
    "in_plane.convs.0.weight",
    "in_plane.convs.4.weight",
    "in_plane.hidden.1.weight",
    "in_plane.output.bias",
]
# Running statistics recorded after the training-mode forward.
RUNNING_NAMES = [
    "backbone.distance.stem_norm.bn",
    "in_plane.hidden_norms.0.bn",
]


# ---------------------------------------------------------------------------------------------
# Weights, in Burn's names: drawn with the official initialisation


class Weights:
    def __init__(self, rng):
        self.rng = rng
        self.values = {}

    def conv(self, name, c_in, c_out, k):
        # Every official nn.Conv2d: normal(0, sqrt(2 / (k k c_out))).
        std = math.sqrt(2.0 / (k * k * c_out))
        self.values[name + ".weight"] = self.rng.normal(0.0, std, (c_out, c_in, k, k))

    def pointwise1d(self, name, c_in, c_out, bias):
        # nn.Conv1d's default: uniform(+-1/sqrt(fan_in)).
        bound = 1.0 / math.sqrt(c_in)
        self.values[name + ".weight"] = self.rng.uniform(-bound, bound, (c_out, c_in, 1))
        if bias:
            self.values[name + ".bias"] = self.rng.uniform(-bound, bound, (c_out,))

    def linear(self, name, d_in, d_out, bias):
        # nn.Linear's default; Burn stores the weight as [in, out].
        bound = 1.0 / math.sqrt(d_in)
        self.values[name + ".weight"] = self.rng.uniform(-bound, bound, (d_in, d_out))
        if bias:
            self.values[name + ".bias"] = self.rng.uniform(-bound, bound, (d_out,))

    def norm(self, name, c):
        # Officially weight 1, bias 0, fresh statistics; perturbed so that they are tested.
        self.values[name + ".bn.gamma"] = 1.0 + 0.2 * self.rng.standard_normal(c)
        self.values[name + ".bn.beta"] = 0.2 * self.rng.standard_normal(c)
        self.values[name + ".bn.running_mean"] = 0.1 * self.rng.standard_normal(c)
        self.values[name + ".bn.running_var"] = self.rng.uniform(0.5, 1.5, c)


def draw_weights(cfg, rng):
    w = Weights(rng)
    widths, blocks = cfg["widths"], cfg["blocks"]
    for stream, c_in in (("distance", cfg["dis_channels"]), ("colour", cfg["rgb_channels"])):
        p = f"backbone.{stream}"
        w.conv(p + ".stem.conv", c_in, widths[0], 3)
        w.norm(p + ".stem_norm", widths[0])
        width = widths[0]
        for i, (out, count, stride) in enumerate(zip(widths, blocks, LAYER_STRIDES)):
            for j in range(count):
                s = stride if j == 0 else 1
                q = f"{p}.layers.{i}.{j}"
                w.conv(q + ".conv1.conv", width, out, 3)
                w.norm(q + ".norm1", out)
                w.conv(q + ".conv2.conv", out, out, 3)
                w.norm(q + ".norm2", out)
                if s != 1 or width != out:
                    w.conv(q + ".shortcut.conv", width, out, 1)
                    w.norm(q + ".shortcut.norm", out)
                width = out
    top = widths[3]
    for name, c_in, c_out in (
        ("fuse_fine", 2 * widths[0], widths[1]),
        ("fuse_middle", 2 * widths[1], widths[2]),
        ("fuse_coarse", 2 * widths[3], top),
        ("pyramid.lateral_fine", widths[1], top),
        ("pyramid.lateral_middle", widths[2], top),
        ("pyramid.output", top, top),
    ):
        w.conv(f"backbone.{name}.conv.conv", c_in, c_out, 3)
        w.norm(f"backbone.{name}.norm", c_out)
    width = top
    for i, e in enumerate(cfg["viewpoint_embed"]):
        w.conv(f"viewpoint.embed.{i}", width, e, 1)
        w.norm(f"viewpoint.embed_norms.{i}", e)
        width = e
    for head in ("azimuth", "colatitude"):
        c = width
        for i, h in enumerate(cfg["classifier_hidden"]):
            w.pointwise1d(f"viewpoint.{head}.hidden.{i}", c, h, False)
            w.norm(f"viewpoint.{head}.norms.{i}", h)
            c = h
        w.pointwise1d(f"viewpoint.{head}.output", c, 1, True)
    m = cfg["grid"] // 2
    width = top
    convs = cfg["inplane_convs"]
    for i, c in enumerate(convs):
        k = 3 if i < len(convs) - 1 else max(m // 8, 1)
        w.conv(f"in_plane.convs.{i}", width, c, k)
        w.norm(f"in_plane.conv_norms.{i}", c)
        width = c
    for i, h in enumerate(cfg["inplane_hidden"]):
        w.linear(f"in_plane.hidden.{i}", width, h, False)
        w.norm(f"in_plane.hidden_norms.{i}", h)
        width = h
    w.linear("in_plane.output", width, 6, True)
    # The float32 values both implementations start from.
    return {k: v.astype(np.float32) for k, v in w.values.items()}


# ---------------------------------------------------------------------------------------------
# The official layers, in plain torch


def get_padding_sph_map(x, m):
    n = x.size(2)
    x11 = x[:, :, 0:m, 0 : n // 2]
    x12 = x[:, :, 0:m, n // 2 : n]
    x13 = x[:, :, (n - m) : n, 0 : n // 2]
    x14 = x[:, :, (n - m) : n, n // 2 : n]
    if m > 1:
        x11, x12, x13, x14 = (t.flip(2) for t in (x11, x12, x13, x14))
    x = torch.cat([torch.cat([x12, x11], 3), x, torch.cat([x14, x13], 3)], 2)
    x21 = x[:, :, :, 0:m]
    x22 = x[:, :, :, (n - m) : n]
    return torch.cat([x22, x, x21], 3)


class Net:
    def __init__(self, params, training):
        self.p = params
        self.training = training

    def bn(self, x, name):
        p = self.p
        return F.batch_norm(
            x,
            p[name + ".bn.running_mean"],
            p[name + ".bn.running_var"],
            p[name + ".bn.gamma"],
            p[name + ".bn.beta"],
            training=self.training,
            momentum=0.1,
            eps=1e-5,
        )

    def spa_sconv(self, x, name, stride=1):
        weight = self.p[name + ".weight"]
        x = get_padding_sph_map(x, 1)
        x1 = F.conv2d(x, weight, stride=stride)
        x2 = F.conv2d(x.flip(2), weight, stride=stride).flip(2)
        return torch.stack([x1, x2]).max(0)[0]

    def spa_smaxpool(self, x):
        return F.max_pool2d(get_padding_sph_map(x, 1), 3, 2, 0)

    def basic_block(self, x, name, stride, has_shortcut):
        out = F.relu(self.bn(self.spa_sconv(x, name + ".conv1.conv", stride), name + ".norm1"))
        out = self.bn(self.spa_sconv(out, name + ".conv2.conv"), name + ".norm2")
        if has_shortcut:
            residual = self.bn(
                F.conv2d(x, self.p[name + ".shortcut.conv.weight"], stride=stride),
                name + ".shortcut.norm",
            )
        else:
            residual = x
        return F.relu(out + residual)

    def resnet(self, x, name, cfg):
        x = F.relu(self.bn(self.spa_sconv(x, name + ".stem.conv"), name + ".stem_norm"))
        x = self.spa_smaxpool(x)
        outputs = []
        width = cfg["widths"][0]
        for i, (out, count, stride) in enumerate(
            zip(cfg["widths"], cfg["blocks"], LAYER_STRIDES)
        ):
            for j in range(count):
                s = stride if j == 0 else 1
                x = self.basic_block(x, f"{name}.layers.{i}.{j}", s, s != 1 or width != out)
                width = out
            outputs.append(x)
        return outputs[0], outputs[1], outputs[3]

    def conv_bn(self, x, name):
        return self.bn(self.spa_sconv(x, name + ".conv.conv"), name + ".norm")

    def spherical_fpn(self, dis, rgb, cfg):
        y11, y21, y31 = self.resnet(dis, "backbone.distance", cfg)
        y12, y22, y32 = self.resnet(rgb, "backbone.colour", cfg)
        y1 = F.relu(self.conv_bn(torch.cat([y11, y12], 1), "backbone.fuse_fine"))
        y2 = F.relu(self.conv_bn(torch.cat([y21, y22], 1), "backbone.fuse_middle"))
        y3 = F.relu(self.conv_bn(torch.cat([y31, y32], 1), "backbone.fuse_coarse"))

        def up(t):
            return F.interpolate(t, scale_factor=2, mode="bilinear", align_corners=True)

        x2 = F.relu(self.conv_bn(y2, "backbone.pyramid.lateral_middle") + up(y3))
        x1 = F.relu(self.conv_bn(y1, "backbone.pyramid.lateral_fine") + up(x2))
        return F.relu(self.conv_bn(x1, "backbone.pyramid.output"))

    def classifier(self, x, name, cfg):
        for i in range(len(cfg["classifier_hidden"])):
            x = F.conv1d(x, self.p[f"{name}.hidden.{i}.weight"])
            x = F.relu(self.bn(x, f"{name}.norms.{i}"))
        x = F.conv1d(x, self.p[name + ".output.weight"], self.p[name + ".output.bias"])
        return x.squeeze(1)

    def v_branch(self, x, cfg):
        emb = x
        for i in range(len(cfg["viewpoint_embed"])):
            emb = F.conv2d(emb, self.p[f"viewpoint.embed.{i}.weight"])
            emb = F.relu(self.bn(emb, f"viewpoint.embed_norms.{i}"))
        rho = self.classifier(torch.max(emb, dim=2)[0], "viewpoint.azimuth", cfg)
        phi = self.classifier(torch.max(emb, dim=3)[0], "viewpoint.colatitude", cfg)
        return rho, phi

    def i_branch(self, x, vp_rot, cfg):
        emb = transformed_feature(x, vp_rot)
        convs = cfg["inplane_convs"]
        for i in range(len(convs)):
            stride, padding = (1, 1) if i == 0 else ((2, 1) if i < len(convs) - 1 else (1, 0))
            emb = F.conv2d(emb, self.p[f"in_plane.convs.{i}.weight"], stride=stride, padding=padding)
            emb = F.relu(self.bn(emb, f"in_plane.conv_norms.{i}"))
        emb = emb.squeeze(3).squeeze(2)
        for i in range(len(cfg["inplane_hidden"])):
            emb = emb @ self.p[f"in_plane.hidden.{i}.weight"]
            emb = F.relu(self.bn(emb, f"in_plane.hidden_norms.{i}"))
        r6d = emb @ self.p["in_plane.output.weight"] + self.p["in_plane.output.bias"]
        return ortho6d_to_mat(r6d[:, 0:3], r6d[:, 3:6])

    def forward(self, dis, rgb, bins, cfg):
        x = self.spherical_fpn(dis, rgb, cfg)
        rho_prob, phi_prob = self.v_branch(x, cfg)
        if bins is None:
            bins = torch.stack(
                [torch.sigmoid(rho_prob).max(1)[1], torch.sigmoid(phi_prob).max(1)[1]], 1
            )
        vp_rot = vp_rotation(bins, x.size(2)).to(x.dtype)
        ip_rot = self.i_branch(x, vp_rot, cfg)
        return {
            "features": x,
            "azimuth_logits": rho_prob,
            "colatitude_logits": phi_prob,
            "viewpoint": vp_rot,
            "in_plane": ip_rot,
            "rotation": vp_rot @ ip_rot,
            "bins": bins,
        }


def vp_rotation(bins, n):
    """The official `_get_vp_rotation` from chosen bins (azimuth, colatitude)."""
    b = bins.size(0)
    rho = (bins[:, 0].double() + 0.5) * (2 * np.pi / n)
    phi = (bins[:, 1].double() + 0.5) * (np.pi / n)
    zero, one = torch.zeros(b, 1, 1), torch.ones(b, 1, 1)
    rho, phi = rho.reshape(b, 1, 1), phi.reshape(b, 1, 1)
    m1 = torch.cat(
        [
            torch.cat([torch.cos(rho), -torch.sin(rho), zero], 2),
            torch.cat([torch.sin(rho), torch.cos(rho), zero], 2),
            torch.cat([zero, zero, one], 2),
        ],
        1,
    )
    m2 = torch.cat(
        [
            torch.cat([torch.cos(phi), zero, torch.sin(phi)], 2),
            torch.cat([zero, one, zero], 2),
            torch.cat([-torch.sin(phi), zero, torch.cos(phi)], 2),
        ],
        1,
    )
    return m1 @ m2


def transformed_feature(x, vp_rot):
    """The official `_get_transformed_feat`, with three_nn / three_interpolate in plain torch."""
    b, c, n, _ = x.size()
    grid = torch.arange(n).double() + 0.5
    grid_rho = (grid * (2 * np.pi / n)).reshape(1, n).repeat(n, 1)
    grid_phi = (grid * (np.pi / n)).reshape(n, 1).repeat(1, n)
    sph_xyz = torch.stack(
        [grid_rho.cos() * grid_phi.sin(), grid_rho.sin() * grid_phi.sin(), grid_phi.cos()]
    )
    sph_xyz = sph_xyz.reshape(1, 3, -1).repeat(b, 1, 1)
    new_sph_xyz = vp_rot.transpose(1, 2).double() @ sph_xyz
    unknown = sph_xyz.transpose(1, 2)  # [b, n^2, 3]
    known = new_sph_xyz.transpose(1, 2)
    d2 = ((unknown[:, :, None, :] - known[:, None, :, :]) ** 2).sum(-1)
    order = torch.sort(d2, dim=2, stable=True)[1][:, :, :3]
    dist = torch.gather(d2, 2, order).sqrt()
    dist_recip = 1.0 / (dist + 1e-8)
    weight = dist_recip / dist_recip.sum(2, keepdim=True)
    x = x.reshape(b, c, n * n)
    index = order.reshape(b, 1, n * n * 3).expand(b, c, n * n * 3)
    picked = torch.gather(x, 2, index).reshape(b, c, n * n, 3)
    return (picked * weight[:, None, :, :].to(x.dtype)).sum(3).reshape(b, c, n, n)


def ortho6d_to_mat(x_raw, y_raw):
    def normalize(v):
        return v / torch.clamp(v.pow(2).sum(1, keepdim=True).sqrt(), min=1e-8)

    y = normalize(y_raw)
    z = normalize(torch.cross(x_raw, y, dim=1))
    x = torch.cross(y, z, dim=1)
    return torch.stack([x, y, z], 2)


def sigmoid_focal_loss(logits, labels, gamma=2.0, alpha=0.5):
    ce = torch.clamp(logits, min=0) - logits * labels + torch.log1p(torch.exp(-torch.abs(logits)))
    p = torch.sigmoid(logits)
    p_t = labels * p + (1 - labels) * (1 - p)
    return (torch.pow(1.0 - p_t, gamma) * (labels * alpha + (1 - labels) * (1 - alpha)) * ce).mean()


def official_maps(pts, rgb, res):
    """`Feat2Smap` with the `sphericalmap` kernel run in point order (float32, as officially)."""
    pts = torch.tensor(pts, dtype=torch.float32)
    r = torch.norm(pts, dim=1)
    t = np.float32(np.pi / res)
    k = np.float32(2 * np.pi / res)
    x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
    phi = torch.round(torch.acos(torch.clamp(z / r, -1, 1)) / t).int() % res
    rho = torch.atan2(y, x)
    rho = torch.where(y >= 0, torch.round(rho / k), torch.round((rho + 2 * np.float32(np.pi)) / k))
    rho = rho.int() % res
    dis_map = np.zeros((res, res), dtype=np.float32)  # [rho, phi]
    rgb_map = np.zeros((res, res, 3), dtype=np.float32)
    for j in range(pts.shape[0]):
        d = float(r[j])
        a, b = int(rho[j]), int(phi[j])
        if d <= MAX_RADIUS and d > dis_map[a, b]:
            dis_map[a, b] = d
            rgb_map[a, b] = rgb[j]
    # permute(0, 3, 2, 1): [C, phi (rows), rho (columns)]
    return dis_map.T[None], rgb_map.transpose(2, 1, 0)


# ---------------------------------------------------------------------------------------------


def instance_points(rng):
    """Normalised points on a box-like surface seen from one side, with colours."""
    u = rng.uniform(-1, 1, (POINTS, 2))
    extent = rng.uniform(0.15, 0.3, 3)
    face = rng.integers(0, 3, POINTS)
    pts = np.zeros((POINTS, 3))
    for axis in range(3):
        sel = face == axis
        others = [a for a in range(3) if a != axis]
        pts[sel, axis] = -extent[axis]
        pts[sel, others[0]] = u[sel, 0] * extent[others[0]]
        pts[sel, others[1]] = u[sel, 1] * extent[others[1]]
    q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    pts = pts @ q.T + rng.uniform(-0.05, 0.05, 3)
    # A few beyond the map's radius, which the maps must drop.
    pts[:10] *= 3.0
    # Away from the south cap, where the official kernel wraps rows (a documented difference).
    keep = pts[:, 2] / np.linalg.norm(pts, axis=1) > -0.99
    pts = pts[keep]
    colours = rng.uniform(0, 1, (pts.shape[0], 3))
    return pts.astype(np.float32), colours.astype(np.float32)


PRESETS = {
    # dualpose_model::VINetConfig::small() and ::paper().
    "small": {
        "grid": 32,
        "dis_channels": 1,
        "rgb_channels": 3,
        "widths": [16, 32, 64, 64],
        "blocks": [2, 2, 2, 2],
        "viewpoint_embed": [64, 128],
        "classifier_hidden": [64, 32],
        "inplane_convs": [64, 64, 64, 128, 128],
        "inplane_hidden": [64, 32],
    },
    "paper": {
        "grid": 64,
        "dis_channels": 1,
        "rgb_channels": 3,
        "widths": [64, 128, 256, 256],
        "blocks": [2, 2, 2, 2],
        "viewpoint_embed": [256, 1024],
        "classifier_hidden": [512, 256],
        "inplane_convs": [256, 256, 256, 512, 1024],
        "inplane_hidden": [512, 256],
    },
}


def bench(args):
    """The speed reference: a training step and a batch-1 inference, float32."""
    import time

    torch.set_default_dtype(torch.float32)
    torch.set_num_threads(args.threads)
    cfg = PRESETS[args.bench]
    n, m = cfg["grid"], cfg["grid"] // 2
    rng = np.random.default_rng(0)
    weights = draw_weights(cfg, rng)
    params = {}
    for k, v in weights.items():
        t = torch.tensor(v, dtype=torch.float32)
        if not k.endswith(("running_mean", "running_var")):
            t.requires_grad_(True)
        params[k] = t
    trainable = [t for t in params.values() if t.requires_grad]
    optimizer = torch.optim.Adam(trainable, lr=1e-3, betas=(0.5, 0.999), eps=1e-6)

    def maps(batch):
        return torch.rand(batch, 1, n, n) * 0.6, torch.rand(batch, 3, n, n)

    b = args.batch
    dis, rgb = maps(b)
    bins = torch.tensor([[(7 * i) % m, (3 * i + 1) % m] for i in range(b)])
    labels = F.one_hot(bins, m).float()
    rotation = vp_rotation(bins, m).float()

    def median(f):
        f()
        times = []
        for _ in range(args.iters):
            start = time.perf_counter()
            f()
            times.append(time.perf_counter() - start)
        return sorted(times)[len(times) // 2]

    def step():
        optimizer.zero_grad()
        out = Net(params, training=True).forward(dis, rgb, bins, cfg)
        loss = (
            VIEWPOINT_WEIGHT
            * (
                sigmoid_focal_loss(out["azimuth_logits"], labels[:, 0])
                + sigmoid_focal_loss(out["colatitude_logits"], labels[:, 1])
            )
            + (out["rotation"] - rotation).abs().mean()
        )
        loss.backward()
        optimizer.step()

    train_step_s = median(step)
    single = maps(1)

    def infer():
        with torch.no_grad():
            Net(params, training=False).forward(single[0], single[1], None, cfg)

    infer_s = median(infer)
    print(
        json.dumps(
            {
                "reference": "pytorch",
                "torch": torch.__version__,
                "threads": torch.get_num_threads(),
                "config": args.bench,
                "params": sum(t.numel() for t in trainable),
                "batch": b,
                "train_step_s": train_step_s,
                "train_samples_per_s": b / train_step_s,
                "infer_ms_per_instance": infer_s * 1e3,
            },
            indent=2,
        )
    )


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="tests/fixtures/vinet")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--bench", choices=sorted(PRESETS), help="time the preset instead")
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--iters", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    if args.bench:
        bench(args)
        return
    os.makedirs(args.out, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    cfg = CONFIG
    n, m = cfg["grid"], cfg["grid"] // 2

    weights = draw_weights(cfg, rng)
    golden = {}
    dis, rgb = [], []
    for i in range(BATCH):
        pts, colours = instance_points(rng)
        d, c = official_maps(pts, colours, n)
        golden[f"points.{i}"] = pts
        golden[f"colours.{i}"] = colours
        dis.append(d)
        rgb.append(c)
    dis, rgb = np.stack(dis), np.stack(rgb)
    golden["maps.dis"], golden["maps.rgb"] = dis, rgb

    # Training targets: a random rotation per instance in the network's axis order and its
    # bins; the I-branch trains in given (jittered) bins.
    rotations = np.stack([np.linalg.qr(rng.standard_normal((3, 3)))[0] for _ in range(BATCH)])
    rotations *= np.sign(np.linalg.det(rotations))[:, None, None]
    target_bins = rng.integers(0, m, (BATCH, 2))
    given_bins = np.clip(target_bins + rng.integers(-3, 3, (BATCH, 2)), 0, m - 1)
    golden["target.rotation"] = rotations
    golden["target.bins"] = target_bins.astype(np.float32)
    golden["given.bins"] = given_bins.astype(np.float32)

    def params(requires_grad):
        out = {}
        for k, v in weights.items():
            t = torch.tensor(v, dtype=torch.float64)
            if requires_grad and not k.endswith(("running_mean", "running_var")):
                t.requires_grad_(True)
            out[k] = t
        return out

    dis_t = torch.tensor(dis, dtype=torch.float64)
    rgb_t = torch.tensor(rgb, dtype=torch.float64)
    one_hot = lambda idx: F.one_hot(torch.tensor(idx), m).double()  # noqa: E731

    def loss_terms(out):
        rho = sigmoid_focal_loss(out["azimuth_logits"], one_hot(target_bins[:, 0]))
        phi = sigmoid_focal_loss(out["colatitude_logits"], one_hot(target_bins[:, 1]))
        rot = (out["rotation"] - torch.tensor(rotations)).abs().mean()
        return VIEWPOINT_WEIGHT * (rho + phi) + rot, rho, phi, rot

    # Training mode: batch statistics, the given bins, the loss terms and the running statistics
    # after one forward.
    p = params(False)
    net = Net(p, training=True)
    with torch.no_grad():
        out = net.forward(dis_t, rgb_t, torch.tensor(given_bins), cfg)
        total, rho_loss, phi_loss, rot_loss = loss_terms(out)
    for key in ("features", "azimuth_logits", "colatitude_logits", "viewpoint", "in_plane", "rotation"):
        golden[f"train.{key}"] = out[key].numpy()
    for name, value in (
        ("total", total),
        ("azimuth", rho_loss),
        ("colatitude", phi_loss),
        ("rotation", rot_loss),
    ):
        golden[f"loss.{name}"] = value.numpy().reshape(1)
    for name in RUNNING_NAMES:
        golden[f"running.{name}.running_mean"] = p[name + ".running_mean"].numpy()
        golden[f"running.{name}.running_var"] = p[name + ".running_var"].numpy()

    # Evaluation mode (running statistics): the bins of the largest logits; then, in the given
    # bins, the loss and its weight gradients.
    net = Net(params(False), training=False)
    with torch.no_grad():
        out = net.forward(dis_t, rgb_t, None, cfg)
    for key in ("azimuth_logits", "colatitude_logits", "rotation"):
        golden[f"eval.{key}"] = out[key].numpy()
    golden["eval.bins"] = out["bins"].numpy().astype(np.float32)
    eval_bins = out["bins"].tolist()
    p = params(True)
    net = Net(p, training=False)
    out = net.forward(dis_t, rgb_t, torch.tensor(given_bins), cfg)
    total = loss_terms(out)[0]
    total.backward()
    golden["eval.loss"] = total.detach().numpy().reshape(1)
    for name in GRADIENT_NAMES:
        golden[f"grad.{name}"] = p[name].grad.numpy()

    write_fixture(args.out, weights, golden, cfg)
    print(f"eval bins {eval_bins}, loss {float(total.detach()):.6f}")


if __name__ == "__main__":
    main()
