#!/usr/bin/env python3
"""LagrangeBench's GNS (PyPI lagrangebench 0.2.0, JAX on the CPU) on a small seeded scene:
writes the fixtures `crates/sim`'s GNS is tested against (peers/fixtures/gns/).

    ./setup.sh                      # the venv, peers/gns/.venv
    .venv/bin/python gns_reference.py [--out ../fixtures/gns]

What runs is LagrangeBench's own code: `case_builder` (its jax_md neighbour list with the
particle itself a neighbour, `physical_feature_builder`, the dataset statistics with the
noise folded in, the semi-implicit integrator) and `models.GNS` at its defaults (latent 128,
10 message-passing steps, 2 linear layers per MLP, type embedding 16). Everything runs in
float64 (`jax_enable_x64`, LagrangeBench's own default dtype for the inputs) on float32
inputs and float32 weights, so the fixture is the exact result of those f32 numbers and a
float32 implementation is measured by its own rounding alone; the float32 run of the same
model is reported beside it.

The weights are not stored (1.2 M parameters would be 4.8 MB): every tensor is drawn from
a counter-based generator that `lf_sim::gns::seeded_tensor` reproduces bit for bit
(`seeded` below). The gradients of `L = sum(acc * loss_weights)` are stored in full for
every tensor except the processor's weight matrices, of which every 4th input row is
kept (metadata `grad_row_step`), so the two files stay under 2 MB.
"""

import argparse
import importlib.util
import json
import math
import os
import sys
import time
import types

import numpy as np

# --- import only the parts of lagrangebench that the model and its case set-up need ---
# The package's __init__ imports the trainer, data loaders and metrics (torch, wandb,
# pyvista, ott-jax, h5py): bare parent packages skip those __init__ files, and
# `lagrangebench.utils` imports torch only to seed data loaders (a stub stands in).
_spec = importlib.util.find_spec("lagrangebench")
_root = os.path.dirname(_spec.origin)
for _name in ["lagrangebench", "lagrangebench.data", "lagrangebench.train", "lagrangebench.evaluate"]:
    _m = types.ModuleType(_name)
    _m.__path__ = [os.path.join(_root, *_name.split(".")[1:])]
    sys.modules[_name] = _m
if importlib.util.find_spec("torch") is None:
    _torch = types.ModuleType("torch")
    _torch.Generator = object
    sys.modules["torch"] = _torch

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_platform_name", "cpu")
import haiku as hk  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from safetensors.numpy import save_file  # noqa: E402

from lagrangebench.case_setup import case_builder  # noqa: E402
from lagrangebench.models.gns import GNS  # noqa: E402
from lagrangebench.utils import NodeType  # noqa: E402

LATENT, BLOCKS, MLP_LAYERS, EMBED, TYPES = 128, 10, 2, 16, int(NodeType.SIZE)
SEED = 30
GRAD_ROW_STEP = 4

# --- the seeded weights: lf_sim::gns::seeded_tensor, bit for bit ---
M64 = (1 << 64) - 1


def fnv1a64(s: str) -> int:
    h = 0xCBF29CE484222325
    for b in s.encode():
        h = ((h ^ b) * 0x100000001B3) & M64
    return h


def uniform01(name: str, seed: int, n: int) -> np.ndarray:
    """u_k = (splitmix64(fnv1a64(name) ^ seed, k) >> 40) / 2^24, exact in f32."""
    base = np.uint64(fnv1a64(name) ^ seed)
    k = np.arange(1, n + 1, dtype=np.uint64)
    with np.errstate(over="ignore"):
        z = base + k * np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
    return (z >> np.uint64(40)).astype(np.float32) * np.float32(2.0**-24)


def seeded(name: str, shape, seed: int = SEED) -> np.ndarray:
    """A weight `w [in, out]`: U(-a, a), a = sqrt(6 / (in + out)) (Glorot); a bias or a
    LayerNorm offset: U(-0.1, 0.1); a LayerNorm scale: 1 + U(-0.25, 0.25); the type
    embedding: U(-1, 1). All in f32 with one rounding per operation, as in Rust."""
    n = int(np.prod(shape))
    s = np.float32(2.0) * uniform01(name, seed, n) - np.float32(1.0)  # exact
    leaf = name.rsplit(".", 1)[-1]
    if leaf == "w":
        a = np.float32(math.sqrt(6.0 / (shape[0] + shape[1])))
        v = s * a
    elif leaf in ("b", "offset"):
        v = s * np.float32(0.1)
    elif leaf == "scale":
        v = np.float32(1.0) + s * np.float32(0.25)
    elif leaf == "embedding":
        v = s
    else:
        raise ValueError(name)
    return v.astype(np.float32).reshape(shape)


def haiku_to_ours(module: str, param: str) -> str:
    """haiku's `gns/~_processor/MLP_3/~/linear_1` `w` → `processor.1.node.linear_1.w`:
    the k-th MLP (and LayerNorm) a part creates is `MLP_k` (`layer_norm_k`), the first
    without a suffix; the processor's alternate edge, node, edge, ..."""
    if module == "gns/~/embed":
        return "embedding"
    parts = module.split("/")
    part = parts[1].removeprefix("~_")
    head, _, idx = parts[2].rpartition("_") if parts[2][-1].isdigit() else (parts[2], "", "0")
    layer = "layer_norm" if head == "layer_norm" else parts[-1]
    i = int(idx)
    prefix = {
        "encoder": lambda: ["encoder.node", "encoder.edge"][i],
        "processor": lambda: f"processor.{i // 2}." + ["edge", "node"][i % 2],
        "decoder": lambda: "decoder",
    }[part]()
    return f"{prefix}.{layer}.{param}"


def scene(rng):
    """251 fluid particles in the unit box above a 7×7 wall of type SOLID_WALL at z = 0.02,
    six positions each (five frame velocities of a smooth field plus jitter); no pair of
    particles within 2e-6 of the radius (so f32 and f64 agree on the neighbour list)."""
    radius = 0.25
    n_fluid = 251
    g = (np.arange(7) + 0.5) / 7
    wall = np.stack(np.meshgrid(g, g, [0.02], indexing="ij"), -1).reshape(-1, 3)
    while True:
        fluid = rng.uniform(0.03, 0.97, (n_fluid, 3))
        x = np.concatenate([fluid, wall]).astype(np.float32)
        d2 = ((x[:, None, :].astype(np.float64) - x[None, :, :]) ** 2).sum(-1)
        if np.abs(np.sqrt(d2) - radius).min() > 2e-6:
            break
    n = len(x)
    ptype = np.concatenate([np.full(n_fluid, NodeType.FLUID), np.full(len(wall), NodeType.SOLID_WALL)]).astype(np.int32)
    # velocities per frame, oldest first: v_k = 0.006 (sin, cos, -0.5) field + jitter
    hist = [x.astype(np.float64)]
    for k in range(5):
        p = hist[-1]
        v = 0.006 * np.stack([np.sin(3 * p[:, 1] + k), np.cos(2 * p[:, 0] - k), -0.5 + 0.3 * np.sin(p[:, 2])], -1)
        v += rng.normal(0, 0.001, v.shape)
        v[ptype != NodeType.FLUID] = 0
        hist.append(p - v)  # going back in time
    pos = np.stack(hist[::-1], 1).astype(np.float32)  # [n, 6, 3], oldest first
    return radius, pos, ptype


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "..", "fixtures", "gns"))
    args = ap.parse_args()
    t0 = time.time()
    rng = np.random.default_rng(SEED)
    radius, pos, ptype = scene(rng)
    n = len(pos)
    bounds = [[0.0, 1.0], [0.0, 1.0], [0.0, 1.0]]
    stats = {
        "vel_mean": [1.0e-4, -2.0e-4, -3.0e-3],
        "vel_std": [4.0e-3, 4.5e-3, 2.0e-3],
        "acc_mean": [0.0, 1.0e-5, -1.2e-4],
        "acc_std": [2.0e-4, 2.5e-4, 3.0e-4],
    }
    noise_std = 3.0e-4
    metadata = {
        "bounds": bounds,
        "default_connectivity_radius": radius,
        "periodic_boundary_conditions": [False, False, False],
        "num_particles_max": n,
        "dim": 3,
        **stats,
    }
    case = case_builder(
        box=(1.0, 1.0, 1.0),
        metadata=metadata,
        input_seq_length=6,
        noise_std=noise_std,
        dtype=jnp.float64,
    )
    features, neighbors = case.allocate_eval((jnp.asarray(pos, jnp.float64), jnp.asarray(ptype)))
    receivers = np.asarray(features["receivers"])
    senders = np.asarray(features["senders"])
    real = receivers < n  # the list's padding points at N
    print(f"{n} particles, {real.sum()} edges ({len(receivers)} with padding), radius {radius}")

    def net(sample):
        return GNS(3, LATENT, MLP_LAYERS, BLOCKS, EMBED)(sample)

    model = hk.without_apply_rng(hk.transform(net))
    sample = (features, jnp.asarray(ptype))
    shapes = model.init(jax.random.PRNGKey(0), sample)
    names = {}
    params32 = {}
    for mod, ps in shapes.items():
        params32[mod] = {}
        for p, v in ps.items():
            ours = haiku_to_ours(mod, p)
            names[(mod, p)] = ours
            params32[mod][p] = seeded(ours, v.shape)
    params64 = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), params32)

    acc = np.asarray(model.apply(params64, sample)["acc"])
    next_pos = np.asarray(case.integrate({"acc": jnp.asarray(acc)}, jnp.asarray(pos, jnp.float64)))

    # padding edges reach no node: the same forward on the real edges alone
    feats_real = dict(features)
    for k in ("receivers", "senders", "rel_disp", "rel_dist"):
        feats_real[k] = features[k][real]
    acc_real = np.asarray(model.apply(params64, (feats_real, jnp.asarray(ptype)))["acc"])
    assert np.abs(acc_real - acc).max() <= 1e-12 * np.abs(acc).max(), "padding changed the output"

    # the same model in float32 (LagrangeBench's own precision for the network)
    feats32 = jax.tree_util.tree_map(lambda a: a.astype(jnp.float32) if a.dtype == jnp.float64 else a, feats_real)
    acc32 = np.asarray(model.apply(params32, (feats32, jnp.asarray(ptype)))["acc"])
    f32_rel = float(np.abs(acc32 - acc).max() / np.abs(acc).max())
    print(f"acc max |a| {np.abs(acc).max():.4g}; LagrangeBench in f32 vs f64: {f32_rel:.3g} relative")

    loss_weights = (np.float32(2.0) * uniform01("loss_weights", SEED, n * 3) - np.float32(1.0)).reshape(n, 3)

    def loss(p):
        a = model.apply(p, (feats_real, jnp.asarray(ptype)))["acc"]
        return jnp.sum(a * jnp.asarray(loss_weights, jnp.float64))

    grads = jax.grad(loss)(params64)

    def loss32(p):
        a = model.apply(p, (feats32, jnp.asarray(ptype)))["acc"]
        return jnp.sum(a * jnp.asarray(loss_weights))

    grads32 = jax.grad(loss32)(params32)
    worst32 = (0.0, "")
    for (mod, p), ours in names.items():
        g64 = np.asarray(grads[mod][p], np.float64)
        d = np.linalg.norm(np.asarray(grads32[mod][p], np.float64) - g64) / np.linalg.norm(g64)
        worst32 = max(worst32, (float(d), ours))
    print(f"LagrangeBench's gradients in f32 vs f64: worst relative L2 {worst32[0]:.3g} ({worst32[1]})")
    grad_tensors = {}
    for (mod, p), ours in names.items():
        g = np.asarray(grads[mod][p], np.float64)
        if ours.startswith("processor.") and p == "w":
            g = g[::GRAD_ROW_STEP]
        grad_tensors[f"grad.{ours}"] = g.astype(np.float32)

    order = np.lexsort((senders[real], receivers[real]))  # by receiver, then sender
    config = {
        "architecture": "gns",
        "convention": "lagrangebench",
        "latent": LATENT,
        "blocks": BLOCKS,
        "mlp_layers": MLP_LAYERS,
        "embedding": EMBED,
        "particle_types": TYPES,
        "history": 5,
        "radius": radius,
        "bounds": bounds,
        "noise_std": noise_std,
        "isotropic_norm": False,
        **stats,
        "dt": 1.0,
        "seed": SEED,
    }
    # One metadata entry (safetensors writes several in hash order: the bytes would
    # change from run to run): the network's config, the fixture's facts under "fixture".
    about = {
        "peer": "lagrangebench 0.2.0 models.GNS + case_setup, jax 0.4.29, float64",
        "peer_f32_relative": float(f"{f32_rel:.6g}"),
    }
    meta = {"lfluids.config": json.dumps(dict(config, fixture=about))}
    fwd = {
        "position_history": pos,
        "particle_type": ptype,
        "receivers": receivers[real][order].astype(np.int32),
        "senders": senders[real][order].astype(np.int32),
        "vel_hist": np.asarray(features["vel_hist"], np.float32),
        "bound": np.asarray(features["bound"], np.float32),
        "rel_disp": np.asarray(features["rel_disp"])[real][order].astype(np.float32),
        "rel_dist": np.asarray(features["rel_dist"])[real][order].astype(np.float32),
        "acc": acc.astype(np.float32),
        "next_position": next_pos.astype(np.float32),
    }
    os.makedirs(args.out, exist_ok=True)
    save_file(fwd, os.path.join(args.out, "gns_forward.safetensors"), metadata=meta)
    about_grads = dict(
        about,
        loss="sum(acc * loss_weights)",
        grad_row_step=GRAD_ROW_STEP,
        peer_f32_grad_worst=f"{worst32[0]:.3g} ({worst32[1]})",
    )
    gmeta = {"lfluids.config": json.dumps(dict(config, fixture=about_grads))}
    grad_tensors["loss_weights"] = loss_weights
    save_file(grad_tensors, os.path.join(args.out, "gns_grads.safetensors"), metadata=gmeta)
    for f in ("gns_forward.safetensors", "gns_grads.safetensors"):
        print(f, os.path.getsize(os.path.join(args.out, f)), "bytes")
    print(f"{len(names)} parameter tensors, {sum(v.size for v in jax.tree_util.tree_leaves(params32))} parameters; {time.time() - t0:.1f} s")


if __name__ == "__main__":
    main()
