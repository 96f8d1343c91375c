# What produced kernel_shapes_h100_2026-12-13.log (one H100, 2026-12-13): Pallas kernel shapes at width 64,
# 2^21 starts x 200 Euler steps, against the full-fp32 reference sweep. Kept as the record of that run.
import time, json, sys, numpy as np, jax, jax.numpy as jnp
from cpgjax import cpg, cycle as cyc
from cpgjax.basin import engine, reference as ref_mod
from cpgjax.basin.testing import circle_model
N, S = 1 << 21, 200
m = circle_model(width=64, seed=0); prm = ref_mod.as_f32(m.params); dt = jnp.float32(m.period / 200)
rng = np.random.default_rng(0); rad, ang = rng.uniform(0.25, 1.5, N), rng.uniform(0, 2 * np.pi, N)
q0 = jnp.asarray(np.stack([rad * np.cos(ang), rad * np.sin(ang)], 1), jnp.float32)
plan = engine.make_plan(m.period, S * float(dt), float(dt), 0.5)
poly = ref_mod.coarse_polyline(cyc.sample(m.cycle, 512), 0.01 * cyc.size(m.cycle))
a = (prm, poly, jnp.float32(0.01 * cyc.size(m.cycle)), dt)
devs = tuple(jax.local_devices())
with jax.default_matmul_precision("highest"):
    q_ref = np.asarray(engine._runner("reference", cpg.vector_field, "euler", plan, devs)(*a, q0)[0])
for blk, w in [(64, 4), (16, 1), (32, 1), (32, 2), (64, 2), (64, 8)]:
    opts = (("block", blk), ("num_warps", w), ("precision", "tf32x3"), ("tanh", "libdevice"))
    try:
        r = engine._runner("pallas", cpg.vector_field, "euler", plan, devs[:1], opts)
        q = np.asarray(r(*a, q0)[0]); err = float(np.abs(q - q_ref).max())
        ts = []
        for _ in range(3):
            t = time.perf_counter(); jax.block_until_ready(r(*a, q0)); ts.append(time.perf_counter() - t)
        print(json.dumps({"block": blk, "warps": w, "G_steps_per_s": N * S / min(ts) / 1e9, "max_err": err}), flush=True)
    except Exception as e:
        print(json.dumps({"block": blk, "warps": w, "error": str(e)[:200]}), flush=True)
