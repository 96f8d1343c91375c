"""How fast a CPG network steps: N coupled units (one fitted ellipse CPG, width --width, repeated), one network
and a vmapped batch of networks' states, jitted RK4 rollouts.

    python benchmarks/network_throughput.py [--units 2 4 8 16] [--batch 64] [--steps 2000] [--width 64]

Prints, per N: compile seconds, network steps per second (one network) and unit-steps per second (batch x N).
"""
import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from cpgjax import fit, shapes
from cpgjax import network
from cpgjax.orbit import as_f32


def bench(model, n_units: int, batch: int, steps: int) -> dict:
    net = network.couple([model] * n_units)
    p = as_f32(net.params)
    dt = jnp.float32(net.period / 200)
    s0 = network.init(p, np.linspace(0, 2 * np.pi, n_units, endpoint=False) * 0.37)
    one = jax.jit(lambda s: network.rollout(p, s, steps, dt)[0].x)
    many = jax.jit(jax.vmap(lambda s: network.rollout(p, s, steps, dt)[0].x))
    states = jax.tree_util.tree_map(lambda a: jnp.stack([a] * batch), s0)
    out = {"units": n_units, "batch": batch, "steps": steps}
    for name, fn, arg, count in (("single", one, s0, steps), ("batch", many, states, steps * batch)):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(arg))
        out[f"{name}_compile_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        jax.block_until_ready(fn(arg))
        dt_run = time.perf_counter() - t0
        out[f"{name}_network_steps_per_s"] = count / dt_run
        out[f"{name}_unit_steps_per_s"] = count * n_units / dt_run
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--units", type=int, nargs="+", default=[2, 4, 8, 16])
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--width", type=int, default=64)
    ap.add_argument("--fit-steps", type=int, default=600)
    a = ap.parse_args()
    demo = shapes.make_demo("ellipse", loops=4, noise=0.005, seed=3)
    model = fit.fit(demo, 100.0, config=fit.default_config(width=a.width, steps=a.fit_steps)).model
    print(f"device: {jax.devices()[0].device_kind}")
    rows = [bench(model, n, a.batch, a.steps) for n in a.units]
    for r in rows:
        print(f"N={r['units']:>3}: compile {r['single_compile_s']:.1f} s; one network {r['single_network_steps_per_s']:,.0f} "
              f"steps/s; batch of {r['batch']}: {r['batch_network_steps_per_s']:,.0f} network steps/s "
              f"({r['batch_unit_steps_per_s']:,.0f} unit steps/s)")
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
