"""Golden fixture of the small DualPoseNet: an independent float64 forward and backward.

Written from the official code (model/{modules,layers}.py, utils/spherical_utils.py) and
../shared/docs/network-spec.md, not from the project's Rust code. It uses the official
formulation of the spherical convolution: complex spherical harmonics (scipy's sph_harm_y) on the
Driscoll-Healy grid, the official searchsorted interpolation of the filter anchors, the real part
of the full +-m synthesis; the official area-weighted pooling, flatten order, PReLU form,
unit-quaternion `quaternion2mat`, `point_transformation` and Huber losses. JAX (float64)
differentiates it.

Usage:
    dualpose export --checkpoint runs/synthetic/checkpoints/step-00001000 --out /tmp/small.safetensors
    python3 scripts/make_golden_fixture.py --weights /tmp/small.safetensors [--out tests/fixtures/golden]

Writes, under --out:
    small_weights.safetensors   the exported weights with every bias and PReLU slope perturbed
                                (so that those parameters are tested too), float32
    small_config.json           the network configuration (from <weights>.json)
    small_golden.safetensors    the inputs and targets, every spherical block's output
                                `map.<stage>.<p|x|fusion>` as [B, lon, colat, C], the outputs,
                                the loss values and the weight gradients `grad.<name>` of the
                                Huber training loss (lambda = 10), float32 (computed in float64)
"""

import argparse
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
from safetensors_io import read_safetensors, write_safetensors
from scipy.special import sph_harm_y

jax.config.update("jax_enable_x64", True)

LEAKY_SLOPE = 0.2
LAMBDA_IMPLICIT = 10.0
BATCH = 2
# The parameters whose gradients the fixture records.
GRADIENT_NAMES = [
    "encoder.stages.0.p.weight",
    "encoder.stages.0.p.bias",
    "encoder.stages.0.p.prelu.alpha",
    "encoder.stages.3.fusion.weight",
    "encoder.stages.3.fusion.prelu.alpha",
    "encoder.aggregation.0.weight",
    "implicit.first_point.weight",
    "implicit.first_feature.weight",
    "implicit.first_feature.bias",
]


# ---------------------------------------------------------------------------------------------
# The spherical convolution, official formulation


class Sphere:
    """Complex harmonics and quadrature of the n x n Driscoll-Healy grid ([lon, colat])."""

    def __init__(self, n):
        self.n = n
        self.bandwidth = n // 2
        lon = 2 * np.pi * np.arange(n) / n
        colat = np.pi * np.arange(n) / n
        phi, theta = np.meshgrid(lon, colat, indexing="ij")  # [lon, colat]
        L = self.bandwidth
        y = np.zeros((L, L, n, n), dtype=np.complex128)  # [l, m >= 0, lon, colat]
        for l in range(L):
            for m in range(l + 1):
                y[l, m] = sph_harm_y(l, m, theta, phi)
        self.harmonics = y
        # Driscoll-Healy weights times the longitude step: the quadrature per grid point.
        b = self.bandwidth
        k = np.arange(b)
        w = np.array(
            [
                (2.0 / b) * np.sin(t) * np.sum(np.sin((2 * k + 1) * t) / (2 * k + 1))
                for t in colat
            ]
        )
        self.quadrature = w * 2 * np.pi / n  # [colat]

    def forward(self, f):
        """[B, lon, colat, C] -> coefficients [B, C, l, m] (m >= 0)."""
        weighted = f * self.quadrature[None, None, :, None]
        return jnp.einsum("bijc,lmij->bclm", weighted, np.conj(self.harmonics))

    def inverse(self, coefficients):
        """Coefficients [B, C, l, m] -> the real signal [B, lon, colat, C]: the real part of the
        sum over -l..l of a real signal, 2 Re(sum over m > 0) + the m = 0 term."""
        doubled = np.where(np.arange(self.bandwidth) == 0, 1.0, 2.0)
        full = jnp.einsum("bclm,lmij,m->bijc", coefficients, self.harmonics, doubled)
        return jnp.real(full)


def interpolated_filter(w, bandwidth):
    """Anchors W [C_in, K, C_out] -> spectral filter [C_in, L, C_out], the official loop."""
    k = min(w.shape[1], bandwidth)
    assert k == w.shape[1], "the exported anchors are the effective ones"
    xw_in = np.linspace(0, 1, k)
    xw_out = np.linspace(0, 1, bandwidth)
    ids = np.searchsorted(xw_in, xw_out)
    rows = []
    for i, x in zip(ids, xw_out):
        rows.append(
            w[:, i - 1, :]
            + (w[:, i, :] - w[:, i - 1, :]) * (x - xw_in[i - 1]) / (xw_in[i] - xw_in[i - 1])
        )
    return jnp.stack(rows, axis=1)


def sconv(params, prefix, sphere, f):
    """SCONV + bias + PReLU on [B, lon, colat, C_in] -> [B, lon, colat, C_out]."""
    w = params[prefix + ".weight"]
    h = interpolated_filter(w, sphere.bandwidth)  # [C_in, L, C_out]
    degrees = np.arange(sphere.bandwidth)
    factor = 2 * np.pi * np.sqrt(4 * np.pi / (2 * degrees + 1))  # [L]
    coefficients = sphere.forward(f)  # [B, C_in, l, m]
    mixed = jnp.einsum("bclm,clo,l->bolm", coefficients, h, factor)
    out = sphere.inverse(mixed) + params[prefix + ".bias"][None, None, None, :]
    alpha = params[prefix + ".prelu.alpha"]
    # layers.prelu: relu(x) + alpha * (x - |x|) * 0.5
    return jax.nn.relu(out) + alpha * (out - jnp.abs(out)) * 0.5


def area_pool(x):
    """area_weights(avg_pool2d(area_weights(x), 2, 2), invert=True) on [B, lon, colat, C]."""
    n = x.shape[1]
    fine = np.sin(np.pi * np.arange(n) / n + np.pi / (2 * n))
    coarse = np.sin(2 * np.pi * np.arange(n // 2) / n + np.pi / n)
    weighted = x * fine[None, None, :, None]
    b, _, _, c = x.shape
    pooled = weighted.reshape(b, n // 2, 2, n // 2, 2, c).mean(axis=(2, 4))
    return pooled / coarse[None, None, :, None]


# ---------------------------------------------------------------------------------------------
# The network (network-spec sections 2.3-2.7)


def dense(params, prefix, x, bias=True):
    y = x @ params[prefix + ".weight"]
    return y + params[prefix + ".bias"] if bias else y


def leaky(x):
    return jnp.where(x > 0, x, LEAKY_SLOPE * x)


def encoder(params, config, spheres, dis, rgb, maps):
    p, x = dis, rgb
    taps = []
    n = config["grid"]
    for i, _ in enumerate(config["channels"]):
        sphere = spheres[n]
        if i in config["fusion"]:
            fused = sconv(params, f"encoder.stages.{i}.fusion", sphere, jnp.concatenate([p, x], -1))
            maps[f"map.{i}.fusion"] = fused
            p = jnp.concatenate([p, fused], -1)
            x = jnp.concatenate([x, fused], -1)
            taps.append(fused)
            continue
        p = sconv(params, f"encoder.stages.{i}.p", sphere, p)
        x = sconv(params, f"encoder.stages.{i}.x", sphere, x)
        maps[f"map.{i}.p"] = p
        maps[f"map.{i}.x"] = x
        if config["pool"][i]:
            p, x = area_pool(p), area_pool(x)
            n //= 2
    # Multi-scale aggregation: TensorFlow NHWC flatten, FC, leaky ReLU; max; fc1, fc2.
    branches = [
        leaky(dense(params, f"encoder.aggregation.{k}", t.reshape(t.shape[0], -1)))
        for k, t in enumerate(taps)
    ]
    f = branches[0]
    for b in branches[1:]:
        f = jnp.maximum(f, b)
    for k in range(len(config["enc_fc"])):
        f = leaky(dense(params, f"encoder.fc.{k}", f))
    return f


def head(params, prefix, f, hidden):
    h = f
    for k in range(hidden):
        h = leaky(dense(params, f"{prefix}.hidden.{k}", h))
    return dense(params, f"{prefix}.output", h)


def implicit_decoder(params, config, points, f):
    """conv1d layers on [p; f] (point first): the first layer's weight is the project's
    first_point and first_feature weights stacked, point rows first."""
    b, n, _ = points.shape
    x = jnp.concatenate([points, jnp.broadcast_to(f[:, None, :], (b, n, f.shape[1]))], -1)
    w1 = jnp.concatenate(
        [params["implicit.first_point.weight"], params["implicit.first_feature.weight"]], 0
    )
    h = leaky(x @ w1 + params["implicit.first_feature.bias"])
    for k in range(len(config["implicit_hidden"]) - 1):
        h = leaky(dense(params, f"implicit.hidden.{k}", h))
    return dense(params, "implicit.output", h)


def network(params, config, spheres, inputs, maps):
    f = encoder(params, config, spheres, inputs["dis"], inputs["rgb"], maps)
    hidden = len(config["head_hidden"])
    v = head(params, "explicit.rotation", f, hidden)
    quaternion = v / (jnp.linalg.norm(v, axis=1, keepdims=True) + 1e-10)
    translation = head(params, "explicit.translation", f, hidden)
    size = head(params, "explicit.size", f, hidden)
    canonical = implicit_decoder(params, config, inputs["points"], f)
    return {
        "feature": f,
        "quaternion": quaternion,
        "translation": translation,
        "size": size,
        "canonical": canonical,
    }


# ---------------------------------------------------------------------------------------------
# Losses (model/dualposenet.py, model/layers.py)


def quaternion2mat(q):
    """layers.quaternion2mat: the transpose of transforms3d's quat2mat (unit formula)."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    r1 = jnp.stack([1 - 2 * y**2 - 2 * z**2, 2 * x * y + 2 * w * z, 2 * x * z - 2 * w * y], 1)
    r2 = jnp.stack([2 * x * y - 2 * w * z, 1 - 2 * x**2 - 2 * z**2, 2 * y * z + 2 * w * x], 1)
    r3 = jnp.stack([2 * x * z + 2 * w * y, 2 * y * z - 2 * w * x, 1 - 2 * x**2 - 2 * y**2], 1)
    return jnp.stack([r1, r2, r3], 1)


def point_transformation(pc, rotation, translation, scale):
    norm = jnp.linalg.norm(scale, axis=1) + 1e-10
    centred = (pc - translation[:, None, :]) / norm[:, None, None]
    return centred @ quaternion2mat(rotation)


def huber(prediction, target):
    """tf.losses.huber_loss, delta 1, mean over all elements."""
    a = jnp.abs(prediction - target)
    return jnp.mean(jnp.where(a <= 1.0, 0.5 * a**2, a - 0.5))


def mean_norm(prediction, target):
    """The paper's unsquared Euclidean norm, averaged over rows."""
    return jnp.mean(jnp.sqrt(jnp.sum((prediction - target) ** 2, axis=-1)))


def losses(out, inputs, targets, distance):
    explicit = (
        distance(out["quaternion"], targets["quaternion"])
        + distance(out["translation"], targets["translation"])
        + distance(out["size"], targets["size"])
    )
    gt_canonical = point_transformation(
        inputs["points"], targets["quaternion"], targets["translation"], targets["size"]
    )
    implicit = distance(out["canonical"], gt_canonical)
    implied = point_transformation(
        inputs["points"], out["quaternion"], out["translation"], out["size"]
    )
    consistency = distance(implied, out["canonical"])
    return explicit + LAMBDA_IMPLICIT * implicit, explicit, implicit, consistency


# ---------------------------------------------------------------------------------------------


def perturbed(weights, rng):
    """Every bias and PReLU slope moved away from its initial value."""
    out = dict(weights)
    for name, value in weights.items():
        if name.endswith(".prelu.alpha"):
            out[name] = (0.1 + rng.uniform(-0.08, 0.08, value.shape)).astype(np.float32)
        elif name.endswith(".bias"):
            out[name] = (value + rng.normal(0.0, 0.05, value.shape)).astype(np.float32)
    return out


def fixed_inputs(config, rng):
    n, points = config["grid"], config["n_points"]
    empty = rng.random((BATCH, n, n, 1)) < 0.3
    dis = np.where(empty, 0.0, rng.uniform(0.02, 0.25, (BATCH, n, n, 1)))
    rgb = np.where(empty, 0.0, rng.normal(0.0, 0.2, (BATCH, n, n, 3)))
    q = rng.normal(size=(BATCH, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    inputs = {
        "dis": dis.astype(np.float32),
        "rgb": rgb.astype(np.float32),
        "points": rng.uniform(-0.12, 0.12, (BATCH, points, 3)).astype(np.float32),
    }
    targets = {
        "quaternion": q.astype(np.float32),
        "translation": rng.normal(0.0, 0.02, (BATCH, 3)).astype(np.float32),
        "size": rng.uniform(0.08, 0.3, (BATCH, 3)).astype(np.float32),
    }
    return inputs, targets


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", required=True, help="a `dualpose export` safetensors file")
    parser.add_argument("--out", default="tests/fixtures/golden")
    args = parser.parse_args()
    with open(args.weights + ".json") as f:
        config = json.load(f)
    assert config["encoder"] == "two_stream" and config["reduce"] == "max" and config["implicit"]
    rng = np.random.default_rng(2021)
    weights = perturbed(read_safetensors(args.weights), rng)
    inputs, targets = fixed_inputs(config, rng)
    grids = {config["grid"] >> k for k in range(5)}
    spheres = {n: Sphere(n) for n in grids if n >= 4}

    as64 = lambda d: {k: jnp.asarray(v, dtype=jnp.float64) for k, v in d.items()}
    params, x, y = as64(weights), as64(inputs), as64(targets)
    maps = {}
    out = network(params, config, spheres, x, maps)
    huber_terms = losses(out, x, y, huber)
    l2_terms = losses(out, x, y, mean_norm)

    def training_loss(p):
        return losses(network(p, config, spheres, x, {}), x, y, huber)[0]

    grads = jax.grad(training_loss)(params)

    golden = {f"input.{k}": v for k, v in inputs.items()}
    golden.update({f"target.{k}": v for k, v in targets.items()})
    golden.update({k: np.asarray(v) for k, v in maps.items()})
    golden.update({f"output.{k}": np.asarray(v) for k, v in out.items()})
    for label, terms in (("huber", huber_terms), ("l2", l2_terms)):
        for name, value in zip(("total", "explicit", "implicit", "consistency"), terms):
            golden[f"loss.{label}.{name}"] = np.asarray(value).reshape(1)
    for name in GRADIENT_NAMES:
        golden[f"grad.{name}"] = np.asarray(grads[name])
    golden = {k: np.asarray(v, dtype=np.float32) for k, v in golden.items()}

    os.makedirs(args.out, exist_ok=True)
    write_safetensors(os.path.join(args.out, "small_weights.safetensors"), weights)
    write_safetensors(os.path.join(args.out, "small_golden.safetensors"), golden)
    with open(os.path.join(args.out, "small_config.json"), "w") as f:
        json.dump(config, f, indent=2)
        f.write("\n")
    print(f"{len(weights)} weight tensors, {len(golden)} golden tensors in {args.out}")
    for label, terms in (("huber", huber_terms), ("l2", l2_terms)):
        print(label, [float(t) for t in terms])


if __name__ == "__main__":
    main()
