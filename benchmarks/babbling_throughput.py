"""Puppet-steps per second of babbling-style rollouts: C MuJoCo
(``mujoco.rollout`` over threads), MJX on whatever JAX device is present, and
marker-detection frames per second.

A "puppet-step" is one physics step (10 ms) of one marionette. The MJX
workload is the babbling inner loop: a batch of puppets, each holding servo
targets for a number of camera frames (``env.step`` = 5 substeps in scan).

    python benchmarks/babbling_throughput.py --backend c --threads 2
    python benchmarks/babbling_throughput.py --backend mjx --batches 1,16,256
    python benchmarks/babbling_throughput.py --backend detect

Runs from the repo root with ``PYTHONPATH=$PWD`` (no install needed).
Prints one JSON line per measurement.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402


def bench_c(threads: int, batch: int, frames: int, repeats: int, iterations: int = 4, solver: str = "newton", integrator: str = "implicitfast"):
    import mujoco
    from mujoco import rollout

    from cpgjax.marionette import env as menv

    env = menv.make(menv.EnvConfig(iterations=iterations, ls_iterations=iterations, solver=solver, integrator=integrator))
    m = env.mj_model
    rng = np.random.default_rng(0)
    d0 = menv.mj_reset_to(env, np.asarray(env.commands(np.array([0.06, 0.15]))))
    state0 = np.empty(mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS))
    mujoco.mj_getState(m, d0, state0, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    targets = np.tile(np.asarray(d0.ctrl), (batch, frames, 1))
    targets[:, :, :2] = rng.uniform(env.config.low, env.config.high, (batch, frames, 2))
    ctrl = np.stack([menv.setpoints(env, t, start=d0.ctrl) for t in targets])
    datas = [mujoco.MjData(m) for _ in range(threads)]
    init = np.tile(state0, (batch, 1))
    nstep = ctrl.shape[1]
    rollout.rollout(m, datas, init, ctrl[:, :10], nstep=10)  # warm up the pool
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        st, _ = rollout.rollout(m, datas, init, ctrl, nstep=nstep)
        best = min(best, time.perf_counter() - t)
    assert np.isfinite(st).all()
    return {"backend": "c-rollout", "threads": threads, "batch": batch, "steps": batch * nstep, "seconds": best,
            "steps_per_s": batch * nstep / best, "solver": solver, "iterations": iterations, "integrator": integrator}


def bench_mjx(batches, frames: int, repeats: int, iterations: int, max_seconds: float = float("inf"), solver: str = "newton",
              integrator: str = "implicitfast", impl: str = "jax"):
    import jax
    import jax.numpy as jnp

    from cpgjax.marionette import env as menv

    env = menv.make(menv.EnvConfig(iterations=iterations, ls_iterations=iterations, solver=solver, integrator=integrator, impl=impl))
    m = env.mj_model
    d0 = menv.mj_reset_to(env, np.asarray(env.commands(np.array([0.06, 0.15]))))
    # One unbatched start closed over; the vmap batches what the puppets change (MuJoCo Warp
    # keeps some Data fields per model, which must not carry a batch axis).
    start = menv.State(env.put_data(d0), jnp.asarray(d0.ctrl, jnp.float32))

    @jax.jit
    def run(targets):  # [batch, frames, 8] -> marker pixels [batch, frames, 2]
        def one(tg):
            def frame(s, a):
                s = env.step(s, a)
                return s, env.observe(s)

            return jax.lax.scan(frame, start, tg)[1]

        return jax.vmap(one)(targets)

    out = []
    t_start = time.perf_counter()
    for b in batches:
        if time.perf_counter() - t_start > max_seconds:
            print(json.dumps({"backend": "mjx", "batch": b, "skipped": f"over --max-seconds {max_seconds}"}), flush=True)
            continue
        rng = np.random.default_rng(0)
        targets = np.tile(np.asarray(d0.ctrl, np.float32), (b, frames, 1))
        targets[:, :, :2] = rng.uniform(env.config.low, env.config.high, (b, frames, 2))
        tg = jnp.asarray(targets)
        t = time.perf_counter()
        uv = jax.block_until_ready(run(tg))
        compile_s = time.perf_counter() - t
        uv = jax.block_until_ready(run(tg))  # second warm-up: committed inputs
        best = np.inf
        for _ in range(repeats):
            t = time.perf_counter()
            uv = jax.block_until_ready(run(tg))
            best = min(best, time.perf_counter() - t)
        finite = bool(np.isfinite(np.asarray(uv)).all())
        steps = b * frames * env.substeps
        out.append({"backend": "mjx", "impl": impl, "device": str(jax.devices()[0]), "batch": b, "steps": steps, "seconds": best,
                    "steps_per_s": steps / best, "compile_s": compile_s, "finite": finite, "solver": solver, "iterations": iterations,
                    "integrator": integrator, "dtype": "float32", "contacts": "off"})
        print(json.dumps(out[-1]), flush=True)
    return out


def bench_detect(frames: int):
    from cpgjax.marionette import env as menv
    from cpgjax.marionette import puppet
    from cpgjax.vision import detect, prototype_from_samples

    env = menv.make()
    m = env.mj_model
    d = menv.mj_reset_to(env, np.asarray(env.commands(np.array([0.06, 0.15]))))
    proto = prototype_from_samples(puppet.marker_colour_samples(m, d, n=50))
    imgs = []
    rng = np.random.default_rng(0)
    with puppet.FrameRenderer(m) as r:
        for _ in range(min(frames, 20)):
            menv.mj_replay(env, d, np.tile(env.commands(rng.uniform(env.config.low, env.config.high)), (4, 1)))
            imgs.append(r.render(d))
    t = time.perf_counter()
    for i in range(frames):
        detect(imgs[i % len(imgs)], proto)
    dt = time.perf_counter() - t
    return {"backend": "detect", "frames": frames, "seconds": dt, "frames_per_s": frames / dt, "size": "640x480"}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--backend", choices=["c", "mjx", "detect", "all"], default="all")
    ap.add_argument("--batches", default="1,16,256,1024,4096,16384", help="MJX batch sizes, comma-separated")
    ap.add_argument("--frames", type=int, default=20, help="camera frames per rollout (5 physics steps each)")
    ap.add_argument("--threads", type=int, default=2, help="threads for mujoco.rollout")
    ap.add_argument("--c-batch", type=int, default=64, help="puppets in the C rollout")
    ap.add_argument("--iterations", type=int, default=4, help="MJX solver (and line-search) iterations")
    ap.add_argument("--solvers", default="newton", help="MJX settings to time, comma-separated SOLVER[:ITERATIONS] "
                    "(e.g. newton:4,cg:2; ITERATIONS defaults to --iterations)")
    ap.add_argument("--integrators", default="implicitfast", help="integrators to time, comma-separated (implicitfast, euler)")
    ap.add_argument("--impls", default="jax", help="MJX implementations to time, comma-separated (jax, warp: needs mujoco-mjx[warp])")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--max-seconds", type=float, default=float("inf"), help="start no new MJX batch after this many seconds")
    a = ap.parse_args(argv)
    settings = [(solver, int(its or a.iterations)) for solver, _, its in (spec.partition(":") for spec in a.solvers.split(","))]
    integrators = a.integrators.split(",")
    if a.backend in ("c", "all"):
        for solver, its in settings:  # the same solver settings as the MJX rows, for like-for-like ratios
            for integ in integrators:
                print(json.dumps(bench_c(a.threads, a.c_batch, a.frames, a.repeats, its, solver, integ)), flush=True)
    if a.backend in ("detect", "all"):
        print(json.dumps(bench_detect(200)), flush=True)
    if a.backend in ("mjx", "all"):
        t0 = time.perf_counter()
        for impl in a.impls.split(","):
            for solver, its in settings:
                for integ in integrators:
                    left = a.max_seconds - (time.perf_counter() - t0)
                    bench_mjx([int(x) for x in a.batches.split(",")], a.frames, a.repeats, its, left, solver, integ, impl)
    return 0


if __name__ == "__main__":
    sys.exit(main())
