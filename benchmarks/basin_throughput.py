"""Basin-sweep throughput: CPG-steps per second and the fraction of fp32 peak.

Run from the repository root (the package need not be installed):

    PYTHONPATH=$PWD python benchmarks/basin_throughput.py            # this device, widths 32/64/128
    PYTHONPATH=$PWD python benchmarks/basin_throughput.py --sweep 4096  # plus a 4096^2 x 5-period sweep

Per width it times, in the same run: the plain ``jit(vmap(scan))`` rollout
(baseline), the reference sweep, the fused pure-JAX sweep (on every local
device and on one; on CPU also with jnp.tanh instead of its rational tanh), the Pallas kernel (GPU: its tanh forms, GEMM splittings and shapes, with
their error against the fp32 reference), a plain NumPy rollout and pydmps'
rhythmic DMP (skipped, with a note, when pydmps is absent). On CPU it makes
one JAX device per core first (XLA_FLAGS, before JAX starts), so the sharded
sweep can use them all. Rates are the median of 3 timed runs, [slowest-fastest].
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import sys
import time

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--widths", type=int, nargs="+", default=[32, 64, 128])
ap.add_argument("--starts", type=int, default=None, help="starts per timing (default: 2^21 GPU, 2^14 CPU)")
ap.add_argument("--steps", type=int, default=200, help="CPG steps per start per timing (default 200 = 1 period)")
ap.add_argument("--sweep", type=int, default=0, metavar="N", help="also run an N x N, 5-period basin sweep (width 64)")
ap.add_argument("--peak-gflops", type=float, default=None, help="override the device's fp32 peak (GFLOP/s)")
ap.add_argument("--cpu-devices", type=int, default=None, help="JAX CPU devices (default: one per available core)")
ap.add_argument("--with-highest", action="store_true", help="GPU: also time the kernel with IEEE fp32 (CUDA-core) GEMMs")
ap.add_argument("--all-kernels", action="store_true", help="GPU: also time the kernel's other tanh forms and GEMM splitting")
ap.add_argument("--shape-widths", type=int, nargs="*", default=[64], help="GPU: widths whose kernel shapes to explore")
ap.add_argument("--json", default=None, help="also write the figures to this JSON file")
args = ap.parse_args()

try:
    CORES = len(os.sched_getaffinity(0))
except AttributeError:
    CORES = os.cpu_count() or 1

# One XLA CPU device per core, before JAX starts: the sweep shards its starts over
# them and each device runs its tiles on one core (a GPU run ignores this).
if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                               f" --xla_force_host_platform_device_count={args.cpu_devices or CORES}").strip()

import jax  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from cpgjax import cpg, orbit  # noqa: E402
from cpgjax import cycle as cyc  # noqa: E402
from cpgjax.basin import engine, fused, reference as ref_mod  # noqa: E402
from cpgjax.basin.testing import circle_model  # noqa: E402
from cpgjax.maps import mlp  # noqa: E402

DEV = jax.devices()[0]
GPU = DEV.platform == "gpu"
N = args.starts or ((1 << 21) if GPU else (1 << 14))
S = args.steps
OUT = {"device": DEV.device_kind, "platform": DEV.platform, "devices": len(jax.devices()), "cores": CORES,
       "starts": N, "steps": S, "widths": {}}


# Baseline and reference at full fp32 (XLA's default lets GPU matmuls use TF32).
def FP32():
    return jax.default_matmul_precision("highest")


def save_json():
    if args.json:
        tmp = args.json + ".tmp"
        with open(tmp, "w") as f:
            json.dump(OUT, f, indent=2, default=float)
        os.replace(tmp, args.json)


def say(*a):
    print(*a, flush=True)


def fp32_peak_gflops():
    """fp32 FMA peak of what runs the sweep (GFLOP/s), and how it was found."""
    if args.peak_gflops:
        return args.peak_gflops, "given"
    kind = DEV.device_kind.lower()
    if GPU:
        for name, peak in (("h200", 66.9e3), ("h100 pcie", 51.2e3), ("h100", 66.9e3), ("a100", 19.5e3)):
            if name in kind:
                return peak, f"{DEV.device_kind} CUDA-core fp32 spec"
        return float("nan"), "unknown GPU (pass --peak-gflops)"
    flags = open("/proc/cpuinfo").read() if os.path.exists("/proc/cpuinfo") else ""
    lanes = 16 if " avx512f" in flags else 8
    mhz = [float(l.split(":")[1]) for l in flags.splitlines() if l.startswith("cpu MHz")]
    ghz = (max(mhz) / 1e3) if mhz else 2.5
    # /proc/cpuinfo: avx512f -> 16 fp32 lanes, "cpu MHz" as the clock; two FMA units per
    # core, 2 flops per FMA lane. (On the 2-core Xeon VM of issue 3 a register-only
    # AVX-512 FMA loop measures 133 GFLOP/s per core, this formula gives 134.)
    return CORES * ghz * lanes * 2 * 2, f"{CORES} cores x {ghz:.2f} GHz x {lanes} lanes ({'avx512f' if lanes == 16 else 'avx2'}) x 2 FMA units x 2"


PEAK, PEAK_HOW = fp32_peak_gflops()
OUT["fp32_peak_gflops"], OUT["fp32_peak_basis"] = PEAK, PEAK_HOW
say(f"device: {DEV.device_kind} ({DEV.platform}) x{len(jax.devices())}, cores {CORES}; "
    f"fp32 peak {PEAK:.0f} GFLOP/s ({PEAK_HOW}); {N} starts x {S} steps per timing")


def flops_per_step(params):
    macs = sum(w.shape[0] * w.shape[1] for m in (params.forward, params.backward) for w, _ in mlp.layers(m))
    return 2 * macs


def timed(f, reps=3):
    """Wall seconds of ``reps`` runs after a warm-up (compile) run."""
    jax.block_until_ready(f())
    out = []
    for _ in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(f())
        out.append(time.perf_counter() - t)
    return out


def row(name, seconds, starts, steps, fl, extra=""):
    """Median rate over the runs in ``seconds`` (a list, or one float), with the spread."""
    secs = sorted(seconds) if isinstance(seconds, (list, tuple)) else [seconds]
    rates = [starts * steps / t for t in secs]
    rate = float(np.median(rates))
    frac = rate * fl / 1e9 / PEAK
    spread = f"[{rates[-1] / 1e6:.2f}-{rates[0] / 1e6:.2f}]" if len(rates) > 1 else ""
    say(f"  {name:<44s} {rate / 1e6:8.2f} M steps/s {spread:<13s} {100 * frac:5.1f} % of fp32 peak  {extra}")
    return {"steps_per_s": rate, "steps_per_s_runs": rates, "peak_fraction": frac, "seconds": secs,
            "starts": starts, "steps": steps}


def numpy_rollout(params, q, steps, dt, dtype=np.float32):
    """The same Euler rollout in plain NumPy (batch-major; float32, or float64 as the exact yardstick)."""
    f1 = [(np.asarray(w, dtype), np.asarray(b, dtype)) for w, b in mlp.layers(params.forward)]
    f2 = [(np.asarray(w, dtype), np.asarray(b, dtype)) for w, b in mlp.layers(params.backward)]
    c, s = np.asarray(params.center, dtype), np.asarray(params.scale, dtype)
    om, dtb, mu, omb = float(params.omega), float(params.dt_base), params.base_params.mu, params.base_params.omega
    q = q.copy()

    def net(ls, x):
        for w, b in ls[:-1]:
            x = np.tanh(x @ w + b)
        return x @ ls[-1][0] + ls[-1][1]

    for _ in range(steps):
        p = net(f1, (q - c) / s)
        x, y = p[:, 0], p[:, 1]
        g = mu - (x * x + y * y)
        p = p + np.stack([-omb * y + x * g, omb * x + y * g], 1).astype(dtype) * dtb
        q = q + om * net(f2, p) * s * dtype(dt)
    return q


def pydmps_rate(steps):
    try:
        import pydmps
    except ImportError:
        return None, "pydmps not installed (pip install pydmps): peer skipped"
    dmp = pydmps.dmp_rhythmic.DMPs_rhythmic(n_dmps=2, n_bfs=64, dt=1.0 / 200)
    ph = np.linspace(0, 2 * np.pi, 200)
    dmp.imitate_path(y_des=np.stack([np.cos(ph), np.sin(ph)]))
    dmp.reset_state()
    t = time.perf_counter()
    for _ in range(steps):
        dmp.step()
    return steps / (time.perf_counter() - t), "pydmps DMPs_rhythmic(n_dmps=2, n_bfs=64), one rollout"


for width in args.widths:
    m = circle_model(width=width, seed=0)
    prm = orbit.as_f32(m.params)
    fl = flops_per_step(prm)
    dt = jnp.float32(m.period / 200)
    say(f"width {width}: {fl} flop per CPG step (map GEMMs)")
    res = OUT["widths"][width] = {"flops_per_step": fl}
    # Starts on an annulus around the unit cycle: near the repelling origin any
    # rounding difference picks another phase, which no accuracy figure should count.
    rng = np.random.default_rng(0)
    rad, ang = rng.uniform(0.25, 1.5, N), rng.uniform(0, 2 * np.pi, N)
    q0 = jnp.asarray(np.stack([rad * np.cos(ang), rad * np.sin(ang)], 1), jnp.float32)
    base = jax.jit(jax.vmap(lambda q: cpg.final_state(prm, q, S, dt)))
    with FP32():
        res["jit_vmap_scan"] = row("jit(vmap(scan)) baseline", timed(lambda: base(q0)), N, S, fl)

    plan = engine.make_plan(m.period, S * float(dt), float(dt), 0.5)
    poly = orbit.coarse_polyline(cyc.sample(m.cycle, 512), 0.01 * cyc.size(m.cycle))
    a = (prm, poly, jnp.float32(0.01 * cyc.size(m.cycle)), dt)
    devs = tuple(jax.local_devices())
    with FP32():
        r = engine._runner("reference", cpg.vector_field, "euler", plan, devs)
        res["reference_sweep"] = row(f"reference sweep ({len(devs)} dev)", timed(lambda: r(*a, q0)), N, S, fl)
        # The sweeps step in whole checkpoints (plan.n_ckpt * plan.every steps), so
        # they are compared with the reference sweep, not with the S-step baseline.
        q_ref = np.asarray(r(*a, q0)[0])

    # The exact yardstick: a float64 NumPy rollout of the first N64 starts, as many steps as the
    # sweeps take. The fp32 reference's own distance from it is what "float32 rounding" allows.
    n64 = min(N, 1 << 14)
    q64 = numpy_rollout(m.params, np.asarray(q0[:n64], np.float64), plan.n_ckpt * plan.every, float(dt), np.float64)
    e_ref64 = np.abs(q_ref[:n64] - q64).max(axis=1)
    res["fp32_reference_vs_float64"] = {"max": float(e_ref64.max()), "p999": float(np.quantile(e_ref64, 0.999)),
                                        "starts": n64}
    say(f"  fp32 reference vs float64 ({n64} starts): max {e_ref64.max():.1e}, 99.9 % {np.quantile(e_ref64, 0.999):.1e}")

    def agree(q):
        q = np.asarray(q)
        e = np.abs(q - q_ref).max(axis=1)
        e64 = np.abs(q[:n64] - q64).max(axis=1)
        return float(e.max()), float(np.mean(e <= 1e-3)), float(e64.max())

    # On GPU the fused XLA path is not the sweep's (auto picks the kernel there).
    variants = [] if GPU else [(nd, ()) for nd in sorted({1, len(devs)})]
    if not GPU:  # what the rational tanh buys, on the same sharding
        variants.append((len(devs), (("tanh", "xla"),)))
    for nd, opts in variants:
        r = engine._runner("xla", cpg.vector_field, "euler", plan, devs[:nd], opts)
        err, frac, err64 = agree(r(*a, q0)[0])
        how = f"{nd} dev"
        if not GPU and CORES > 1:
            how += ", 1 per core" if nd == CORES else ", intra-op threads"
        key = f"fused_xla_{nd}dev" + ("_jnp_tanh" if opts else "")
        res[key] = row(f"fused sweep ({how}{', jnp.tanh' if opts else ''})", timed(lambda: r(*a, q0)), N, S, fl,
                       f"max|dq| vs reference {err:.1e}, {100 * frac:.2f} % within 1e-3; vs float64 {err64:.1e}")
    if not GPU:
        # The native kernel (cpgjax/basin/native): the CPU sweep's default. One device using
        # every core through its own threads, and one device per core.
        from cpgjax.basin import native

        if not native.available():
            say(f"  native kernel unavailable: {native.unavailable_reason()}")
        for nd in sorted({1, len(devs)}) if native.available() else ():
            r = engine._runner("native", cpg.vector_field, "euler", plan, devs[:nd], ())
            err, frac, err64 = agree(r(*a, q0)[0])
            th = max(1, native.host_cores() // nd)
            res[f"native_{nd}dev"] = row(f"native kernel ({nd} dev x {th} threads)", timed(lambda: r(*a, q0), reps=5),
                                         N, S, fl, f"max|dq| vs reference {err:.1e}, {100 * frac:.2f} % within 1e-3; "
                                         f"vs float64 {err64:.1e}")
            res[f"native_{nd}dev"].update(max_abs_err=err, within_1e3=frac, max_abs_err_float64=err64)
    if GPU:
        # Kernel variants: (precision, starts per program or None for the default, warps, tanh).
        # First the tanh forms and GEMM splittings at the default shape, then other shapes
        # for the fastest float32-accurate one ("tf32" is one TF32 pass: a speed bound only).
        def kernel(prec, blk, warps, tanh, streams=1):
            key = f"pallas_{prec}_{tanh}" + ("" if blk is None else f"_b{blk}_w{warps}") + (f"_s{streams}" if streams > 1 else "")
            opts = (("precision", prec), ("num_warps", warps), ("tanh", tanh)) + (() if blk is None else (("block", blk),))
            opts += (("streams", streams),) if streams > 1 else ()
            try:
                r = engine._runner("pallas", cpg.vector_field, "euler", plan, devs[:1], opts)
                err, frac, err64 = agree(r(*a, q0)[0])
                res[key] = row(f"Pallas ({prec}, {tanh}, block {blk or 'default'}, {warps} warps"
                               + (f", {streams} streams)" if streams > 1 else ")"), timed(lambda: r(*a, q0)),
                               N, S, fl, f"max|dq| vs reference {err:.1e}, {100 * frac:.2f} % within 1e-3; "
                               f"vs float64 {err64:.1e}")
                res[key].update(max_abs_err=err, within_1e3=frac, max_abs_err_float64=err64, options=dict(opts))
            except Exception as e:  # report and go on: the other figures still count
                say(f"  Pallas kernel ({key}) FAILED: {type(e).__name__}: {str(e).splitlines()[0][:300]}")
                res[key] = {"error": f"{type(e).__name__}: {str(e)[:2000]}"}
            return res[key]

        # On an H100 (2026-12-13) the exp and rational tanh forms and the written-out tf32x3 were
        # 2.5-3.5x slower than libdevice's tanh at width 64 (Triton's IEEE division): --all-kernels.
        # "mufu" is the exp form as inline PTX (ex2/rcp.approx), no IEEE division; "approx" is
        # tanh.approx.f32 (TF32-like error) and, like one TF32 pass, only a speed bound.
        configs = [("tf32x3", None, 4, t) for t in ("libdevice", "mufu")]
        configs += [("f16x3", None, 4, t) for t in ("libdevice", "mufu", "approx")]
        configs += [("tf32", None, 4, "approx")]
        if args.all_kernels:
            configs += [("tf32x3", None, 4, t) for t in ("exp", "rational")] + [("tf32x3split", None, 4, "exp")]
        if args.with_highest:
            configs.append(("highest", None, 4, "libdevice"))
        for c in configs:
            kernel(*c)
        # float32-accurate: as far from the float64 rollout as the fp32 reference is (within 2x),
        # and as close to the fp32 reference as libdevice's tanhf keeps it (all but 1e-5 of the
        # starts within 1e-3 after one period; near-separatrix starts amplify any rounding).
        yard = res["fp32_reference_vs_float64"]["max"]

        def accurate(k, v):
            return (k.startswith("pallas_") and "error" not in v and v["within_1e3"] >= 1 - 1e-5
                    and v["max_abs_err_float64"] <= 2 * yard)

        ok = [v for k, v in res.items() if accurate(k, v)]
        if ok:
            best = max(ok, key=lambda v: v["steps_per_s"])["options"]
            # On an H100 (2026-12-13, benchmarks/results/kernel_shapes_h100_*) 64 starts x 4 warps
            # won at width 64; 16-32 starts or 1, 2, 8 warps ran 0.56-1.33 G/s, 128 starts 1.85-2.04.
            # Session 8: block x warps x streams (independent slices of a block stepped side by side)
            # for the fastest accurate form, at width 64 (--shape-widths); elsewhere the default shape.
            if width in args.shape_widths:
                for blk, warps, streams in ((64, 8, 1), (128, 4, 1), (128, 8, 1), (256, 8, 1), (128, 4, 2),
                                            (128, 8, 2), (256, 8, 2), (256, 8, 4)):
                    kernel(best["precision"], blk, warps, best["tanh"], streams)
            ok = [v for k, v in res.items() if accurate(k, v)]
            res["pallas_best"] = max(ok, key=lambda v: v["steps_per_s"])
            say(f"  fastest float32-accurate kernel: {res['pallas_best']['options']} "
                f"{res['pallas_best']['steps_per_s'] / 1e9:.2f} G steps/s")
    nn, ns = 4096, max(5, S // 10)
    qn = np.asarray(q0[:nn])
    t = time.perf_counter()  # (qn is float32: the rollout stays float32)
    numpy_rollout(m.params, qn, ns, float(dt))
    res["numpy"] = row("plain NumPy rollout", time.perf_counter() - t, nn, ns, fl)
    save_json()  # after every width: a run cut short still leaves its figures

rate, note = pydmps_rate(2000)
OUT["pydmps"] = {"steps_per_s": rate, "note": note}
say(f"peer: {note}" + (f": {rate / 1e6:.4f} M steps/s" if rate else ""))

if args.sweep:
    from cpgjax import basin

    m = circle_model(width=64, seed=0)
    starts = basin.grid_starts(m, args.sweep)
    # If the kernel failed above, sweep with the pure-JAX fused path rather than fail again.
    w64 = OUT["widths"].get(64, {})
    best = w64.get("pallas_best")
    be, opts = ("pallas", best["options"]) if GPU and best else ("xla" if GPU else "auto", None)
    # A first sweep of one chunk compiles what the full one runs (same chunk shape), so the
    # figure below is the sweep's own time; the compile is reported beside it.
    chunk = (1 << 20) if GPU else (1 << 14)
    t = time.perf_counter()
    basin.sweep(m, starts[:chunk], backend=be, options=opts, chunk=chunk)
    compile_s = time.perf_counter() - t
    res = basin.sweep(m, starts, progress=True, backend=be, options=opts, chunk=chunk)
    peak_mem = None
    try:
        peak_mem = DEV.memory_stats().get("peak_bytes_in_use")
    except Exception:
        pass
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    OUT["sweep"] = {"grid": args.sweep, "starts": len(starts), "steps_per_start": res.steps_per_start,
                    "seconds": res.seconds, "first_chunk_with_compile_s": compile_s, "backend": res.backend, "options": opts,
                    "devices": res.devices,
                    "steps_per_s": len(starts) * res.steps_per_start / res.seconds,
                    "device_peak_bytes": peak_mem, "host_peak_rss_bytes": rss}
    say(f"sweep {args.sweep}^2 x {res.steps_per_start} steps: {res.seconds:.1f} s (first chunk with compile: {compile_s:.1f} s) "
        f"({OUT['sweep']['steps_per_s'] / 1e9:.2f} G steps/s, {res.backend}, {res.devices} dev), "
        f"device peak {peak_mem} B, host peak RSS {rss / 2**20:.0f} MiB")

say("JSON " + json.dumps(OUT, default=float))
save_json()
