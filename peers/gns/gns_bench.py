#!/usr/bin/env python3
"""LagrangeBench's GNS step, timed: the peer of `lf bench --gns` (crates/cli/src/bench.rs).

    .venv/bin/python gns_bench.py SCENE.safetensors [--steps 5] [--train-steps 3] [--threads 2]

SCENE (written by `lf bench --gns`) holds `position_history [n, 6, 3]` (f32, oldest frame
first), `particle_type [n]` (i32) and `loss_weights [n, 3]`, with the network's config
(radius, bounds, statistics, seed) as its `lfluids.config` metadata. The weights are the
engine's seeded ones (gns_reference.py `seeded`, bit for bit), the model LagrangeBench's
`models.GNS` at its defaults, all in float32 (LagrangeBench's own precision).

Timed, each the median after a warm-up (which also compiles):
* `median_step_ms`: one `jax.jit`-ed step as LagrangeBench's rollout makes it: the
  neighbour list's update (jax_md, `preprocess_eval`), the features, the model and the
  semi-implicit integrator;
* `train_sample_median_ms`: `jax.jit(jax.grad(loss))` with `loss = sum(acc * loss_weights)`
  on the scene's features (the neighbour list fixed), the engine's `gradients` twin.

The process is pinned to `--threads` cores (sched_setaffinity, before JAX starts), so XLA's
thread pool and the engine's lavapipe share the same cores' count.
"""

import argparse
import json
import os
import statistics
import sys
import time

ap = argparse.ArgumentParser()
ap.add_argument("scene")
ap.add_argument("--steps", type=int, default=5)
ap.add_argument("--train-steps", type=int, default=3)
ap.add_argument("--threads", type=int, default=2)
args = ap.parse_args()
cores = sorted(os.sched_getaffinity(0))[: args.threads]
os.sched_setaffinity(0, cores)

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import gns_reference as ref  # noqa: E402  (its lagrangebench import shims; it sets x64)

import jax  # noqa: E402

jax.config.update("jax_enable_x64", False)
import haiku as hk  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from safetensors import safe_open  # noqa: E402

from lagrangebench.case_setup import case_builder  # noqa: E402
from lagrangebench.models.gns import GNS  # noqa: E402


def block(tree):
    for leaf in jax.tree_util.tree_leaves(tree):
        leaf.block_until_ready()
    return tree


def timed(f, n, warm):
    times = []
    for i in range(n + warm):
        t = time.perf_counter()
        f()
        if i >= warm:
            times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times), times


def main():
    with safe_open(args.scene, "np") as f:
        cfg = json.loads(f.metadata()["lfluids.config"])
        pos = f.get_tensor("position_history").astype(np.float32)
        ptype = jnp.asarray(f.get_tensor("particle_type"))
        loss_weights = jnp.asarray(f.get_tensor("loss_weights"))
    n = len(pos)
    bounds = cfg["bounds"]
    box = tuple(float(hi - lo) for lo, hi in bounds)
    assert all(lo == 0.0 for lo, _ in bounds), "the scene's box starts at 0 (jax_md's cells)"
    metadata = {
        "bounds": bounds,
        "default_connectivity_radius": cfg["radius"],
        "periodic_boundary_conditions": [False, False, False],
        "num_particles_max": n,
        "dim": 3,
        **{k: cfg[k] for k in ("vel_mean", "vel_std", "acc_mean", "acc_std")},
    }
    case = case_builder(
        box=box,
        metadata=metadata,
        input_seq_length=cfg["history"] + 1,
        noise_std=cfg["noise_std"],
        dtype=jnp.float32,
    )
    pos = jnp.asarray(pos)
    features, neighbors = case.allocate_eval((pos, ptype))
    receivers = np.asarray(features["receivers"])
    edges, padded = int((receivers < n).sum()), len(receivers)

    def net(sample):
        return GNS(3, cfg["latent"], cfg["mlp_layers"], cfg["blocks"], cfg["embedding"])(sample)

    model = hk.without_apply_rng(hk.transform(net))
    shapes = model.init(jax.random.PRNGKey(0), (features, ptype))
    params = {
        mod: {p: jnp.asarray(ref.seeded(ref.haiku_to_ours(mod, p), v.shape, cfg["seed"])) for p, v in ps.items()}
        for mod, ps in shapes.items()
    }

    @jax.jit
    def step(params, pos, neighbors):
        feats, neighbors = case.preprocess_eval((pos, ptype), neighbors)
        out = model.apply(params, (feats, ptype))
        new = case.integrate(out, pos)
        return jnp.concatenate([pos[:, 1:], new[:, None]], 1), neighbors

    state = {"pos": pos, "nbrs": neighbors}

    def one_step():
        p, nb = block(step(params, state["pos"], state["nbrs"]))
        state["pos"], state["nbrs"] = p, nb

    t0 = time.perf_counter()
    one_step()
    compile_s = time.perf_counter() - t0
    step_ms, step_times = timed(one_step, args.steps, 1)
    overflow = bool(state["nbrs"].did_buffer_overflow)

    def loss(p):
        return jnp.sum(model.apply(p, (features, ptype))["acc"] * loss_weights)

    grad = jax.jit(jax.grad(loss))
    train_ms, train_times = timed(lambda: block(grad(params)), args.train_steps, 1)
    print(
        f"n={n} edges={edges} padded_edges={padded} overflow={overflow} cores={len(cores)} "
        f"compile_s={compile_s:.1f} jax={jax.__version__} "
        f"steps_ms={','.join(f'{t:.0f}' for t in step_times)} "
        f"train_ms={','.join(f'{t:.0f}' for t in train_times)} "
        f"median_step_ms={step_ms:.2f} train_sample_median_ms={train_ms:.2f}"
    )


if __name__ == "__main__":
    main()
