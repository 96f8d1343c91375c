"""The native CPU sweep kernel (cpgjax/basin/native) against the reference rollout, and its fallbacks."""
import os

import jax
import numpy as np
import pytest

from cpgjax import basin, orbit, oscillators
from cpgjax.basin import engine, native
from cpgjax.basin import reference as ref_mod
from cpgjax.basin.testing import circle_model
from cpgjax.errors import InputError
from tests.test_basin_fused import _agree, _contracting_model, _rollout64


def test_kernel_builds_here():
    # CI and this machine have g++: the CPU sweep's default must not silently fall back.
    assert native.available(), native.unavailable_reason()


def _vanderpol(m):
    osc = oscillators.get("vanderpol")
    return m._replace(params=m.params.replace(base=osc, base_params=osc.init()))


@pytest.mark.parametrize("dim,method,base", [(2, "euler", "hopf"), (3, "rk4", "hopf"), (2, "euler", "vanderpol")])
def test_native_matches_reference(dim, method, base):
    m = circle_model(dim=dim, width=16, seed=4)
    if base == "vanderpol":
        m = _vanderpol(m)
    starts = basin.box_starts(m, 150, key=dim)
    kw = dict(duration=0.25, method=method, tol=0.05)
    a = basin.sweep(m, starts, backend="reference", **kw)
    b = basin.sweep(m, starts, backend="native", chunk=64, **kw)  # 3 chunks, the last padded
    assert b.backend == "native"
    # This random-weight Van der Pol CPG's cycle is a fold whose nearest arc is ambiguous for some
    # far starts (the xla path shows the same 0.019 rad phase jump there): phases of the near ones.
    near = None if base == "hopf" else a.final_distance < 0.5
    assert near is None or near.sum() >= 10
    _agree(a, b, phase_of=near)


def test_native_within_float32_rounding_of_float64():
    """As close to an exact (float64) rollout as the float32 reference is: its tanh and FMAs
    are float32 rounding, not an approximation (a contracting CPG, so errors do not grow)."""
    m = _contracting_model()
    steps, dt = 500, m.period / 200
    starts = basin.box_starts(m, 300, key=1)
    kw = dict(duration=steps * dt, dt=dt, tol=0.05)
    ref = basin.sweep(m, starts, backend="reference", **kw)
    q64 = _rollout64(m.params, starts, steps, dt)
    yard = np.abs(ref.final_state - q64).max()
    b = basin.sweep(m, starts, backend="native", **kw)
    assert np.abs(b.final_state - q64).max() <= 3 * yard
    np.testing.assert_array_equal(b.converged, ref.converged)


def test_blocks_and_threads_do_not_change_results():
    """Each start's rollout is independent of how many starts share a call or a thread."""
    m = circle_model(width=16, seed=2)
    starts = basin.box_starts(m, 101, key=7)  # 3 blocks of 32 and a partial one
    plan = engine.make_plan(m.period, 0.3, m.period / 200, 0.5)
    prm = orbit.as_f32(m.params)
    poly = orbit.coarse_polyline(ref_mod.reference_cycle(m), 0.05)
    args = (prm, poly, np.float32(0.05), np.float32(m.period / 200))
    outs = []
    for threads, lo, hi in ((1, 0, 101), (3, 0, 101), (1, 37, 70)):
        run = jax.jit(native.chunk_fn("euler", plan, threads=threads))
        outs.append([np.asarray(o) for o in run(*args, starts[lo:hi].astype(np.float32))])
    for a, b in zip(outs[0], outs[1]):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(outs[0], outs[2]):
        np.testing.assert_array_equal(a[37:70], b)


def test_auto_takes_native_on_cpu_and_falls_back_where_it_cannot_run(monkeypatch):
    m = circle_model(width=16)
    assert engine.setup(m, 8).backend == "native"
    assert engine.setup(m, 10**6).backend == "native"
    assert engine.setup(m, 8, options={"tile": 64}).backend == "xla"  # the xla path's knobs
    odd = circle_model(width=12)  # not a multiple of the kernel's register block
    assert not native.supports(orbit.as_f32(odd.params))
    assert engine.setup(odd, 4096).backend == "xla"
    with pytest.raises(InputError, match="native sweep kernel runs"):
        engine.setup(odd, 8, backend="native")
    with pytest.raises(InputError, match="takes no options"):
        engine.setup(m, 8, backend="native", options={"tile": 64})
    monkeypatch.setattr(native, "_registered", lambda: (False, "no C++ compiler found"))
    assert engine.setup(m, 4096).backend == "xla"
    assert engine.setup(m, engine.COMPILE_BOUND).backend == "reference"  # compile-bound: as without the kernel
    with pytest.raises(InputError, match="not available: no C\\+\\+ compiler found"):
        engine.setup(m, 8, backend="native")


def test_failed_build_leaves_nothing_in_the_cache(tmp_path, monkeypatch):
    bad = tmp_path / "bad-cxx"
    bad.write_text("#!/bin/sh\necho 'bad-cxx: error: no such flag' >&2\nexit 1\n")
    bad.chmod(0o755)
    cache = tmp_path / "cache"
    monkeypatch.setenv("CXX", str(bad))
    monkeypatch.setenv("CPGJAX_CACHE_DIR", str(cache))
    native.build.cache_clear()
    try:
        path, why = native.build()
    finally:
        native.build.cache_clear()
    assert path is None and why == "compiling the native kernel failed: bad-cxx: error: no such flag"
    assert os.listdir(cache) == []
