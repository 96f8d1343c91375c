"""Fused sweeps (pure-JAX batch-major and the Pallas kernel) against the reference rollout."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpgjax import basin, orbit
from cpgjax import cycle as cyc
from cpgjax.basin import backends, engine, fused, kernels
from cpgjax.basin.testing import circle_model


@pytest.fixture(autouse=True)
def _float32_products():
    """The reference's products in full float32: on a GPU, XLA's default runs float32 matmuls as
    TF32 (10-bit mantissas), 5e-4 off after 60 steps on an H200, 250x these tests' rounding-level
    bounds (measured 2026-12-24; with "highest" all of this file passed there). The CPU is unchanged."""
    with jax.default_matmul_precision("highest"):
        yield


def _agree(a, b, phase_of=None):
    """``phase_of``: the starts whose final phases to compare (default all); far from the cycle
    the nearest point can jump between two arcs at rounding-level moves of the state."""
    # Folding centre/scale and dt into the layers reorders float32 products: rounding-level differences only.
    scale = 1.0 + np.abs(a.final_state).max()
    assert np.abs(a.final_state - b.final_state).max() <= 2e-6 * scale * a.steps_per_start ** 0.5
    # A start sitting exactly on the tolerance can flip; none do for these seeds.
    np.testing.assert_array_equal(a.converged, b.converged)
    np.testing.assert_array_equal(a.time_to_converge, b.time_to_converge)
    dph = np.angle(np.exp(1j * (a.final_phase.astype(float) - b.final_phase)))
    assert np.abs(dph if phase_of is None else dph[phase_of]).max() < 1e-3


@pytest.mark.parametrize("dim,method", [(2, "euler"), (3, "euler"), (2, "rk4")])
def test_fused_matches_reference(dim, method):
    m = circle_model(dim=dim, width=16, seed=4)
    starts = basin.box_starts(m, 150, key=dim)
    kw = dict(duration=0.25, method=method, tol=0.05)
    a = basin.sweep(m, starts, backend="reference", **kw)
    for backend in ("xla", "pallas"):  # pallas runs in interpret mode here
        b = basin.sweep(m, starts, backend=backend, chunk=64, **kw)  # 3 chunks, the last padded
        assert b.backend == backend
        _agree(a, b)


def test_auto_backend_and_custom_field(monkeypatch):
    m = circle_model(width=16)
    s = basin.box_starts(m, 8, key=0)
    # On the CPU "auto" runs the native kernel at any size (tests/test_basin_native.py); where it
    # cannot run, small sweeps are compile-bound: the reference there, the fused XLA loop above.
    fast = "native" if jax.devices()[0].platform == "cpu" else "pallas"
    assert basin.sweep(m, s, duration=0.05).backend == fast
    monkeypatch.setattr(backends, "pick", lambda backend, method: "xla")  # as where neither kernel runs
    assert basin.sweep(m, s, duration=0.05).backend == "reference"
    big = basin.box_starts(m, engine.COMPILE_BOUND + 1, key=0)
    assert basin.sweep(m, big, duration=0.05).backend == "xla"
    from cpgjax.basin.testing import hopf_in_s

    assert basin.sweep(m, s, duration=0.05, field=hopf_in_s).backend == "reference"


@pytest.mark.parametrize("precision,method,tanh", [("tf32x3", "euler", "libdevice"), ("highest", "rk4", "rational"),
                                                  ("tf32x3split", "euler", "exp"), ("tf32x3", "euler", "mufu"),
                                                  ("tf32", "euler", "approx"), ("f16x3", "euler", "mufu"),
                                                  ("f16x3", "rk4", "libdevice")])
def test_kernel_lowers_to_triton(precision, method, tanh):
    """The GPU kernel's Triton lowering runs here (no GPU needed); compiling it to PTX needs the GPU."""
    m = circle_model(width=64)
    plan = engine.make_plan(1.0, 1.0, 1 / 200, 0.5)
    poly = orbit.coarse_polyline(cyc.sample(m.cycle, 512), 0.03)
    run = kernels.chunk_fn(method, plan, precision=precision, interpret=False, platform="gpu", tanh=tanh)
    exp = jax.export.export(jax.jit(run), platforms=["cuda"],
                            disabled_checks=[jax.export.DisabledSafetyCheck.custom_call("__gpu$xla.gpu.triton")])
    out = exp(orbit.as_f32(m.params), poly, jnp.float32(0.03), jnp.float32(0.005), jnp.zeros((1024, 2), jnp.float32))
    assert "xla.gpu.triton" in out.mlir_module()


@pytest.mark.parametrize("precision,tanh", [("tf32x3split", "exp"), ("tf32x3", "rational"), ("tf32x3", "mufu"),
                                           ("f16x3", "mufu")])
def test_kernel_variants_agree_in_interpret_mode(precision, tanh):
    """The kernel's tanh forms and its written-out tf32x3 give the reference's states (interpret mode)."""
    m = circle_model(width=16)
    kw = dict(duration=0.3, tol=0.05)
    starts = basin.box_starts(m, 48, key=3)
    a = basin.sweep(m, starts, backend="reference", **kw)
    b = basin.sweep(m, starts, backend="pallas", chunk=64, options={"precision": precision, "tanh": tanh}, **kw)
    _agree(a, b)


def test_f16_split_keeps_float32_accuracy():
    """f16x3's operands: W*s = hi + lo/2^11 to ~2^-22 of max|W*s| (fp16 alone keeps 2^-11), s a power of two."""
    rng = np.random.default_rng(0)
    for scale in (1e-3, 0.3, 40.0):
        w = jnp.asarray(rng.normal(size=(64, 64)) * scale, jnp.float32)
        hi, lo, inv = kernels.f16_split(w)
        assert hi.dtype == lo.dtype == jnp.float16
        assert np.log2(float(inv)) == np.round(np.log2(float(inv)))  # exact rescaling
        back = (np.asarray(hi, np.float64) + np.asarray(lo, np.float64) / kernels.F16_LO) * float(inv)
        err = np.abs(back - np.asarray(w, np.float64)).max() / np.abs(np.asarray(w)).max()
        assert err < 2.0 ** -22, (scale, err)
        assert np.abs(np.asarray(hi, np.float64) * float(inv) - np.asarray(w)).max() / np.abs(np.asarray(w)).max() > 2.0 ** -16
    hi, lo, inv = kernels.f16_split(jnp.zeros((4, 4), jnp.float32))  # all-zero kernel: no NaN scale
    assert float(inv) == 2.0 ** -kernels.F16_TOP and not np.asarray(hi, np.float32).any()
    h = jnp.tanh(jnp.asarray(rng.normal(size=(64, 64)) * 3, jnp.float32))
    a, b = kernels.f16_parts(h)
    assert np.abs(np.asarray(a, np.float64) + np.asarray(b, np.float64) / kernels.F16_LO - np.asarray(h)).max() <= 2.0 ** -24


def test_kernel_streams_agree_in_interpret_mode():
    """Two slices of each program's block stepped side by side give the same states as one."""
    m = circle_model(width=16)
    kw = dict(duration=0.3, tol=0.05)
    starts = basin.box_starts(m, 100, key=5)
    a = basin.sweep(m, starts, backend="pallas", chunk=128, options={"block": 64}, **kw)
    b = basin.sweep(m, starts, backend="pallas", chunk=128, options={"block": 64, "streams": 2}, **kw)
    np.testing.assert_array_equal(a.final_state, b.final_state)
    np.testing.assert_array_equal(a.time_to_converge, b.time_to_converge)
    with pytest.raises(ValueError, match="streams"):
        basin.sweep(m, starts[:8], backend="pallas", duration=0.05, options={"streams": 3})


def test_kernel_rejects_unknown_options():
    m = circle_model(width=16)
    with pytest.raises(ValueError, match="tanh"):
        basin.sweep(m, basin.box_starts(m, 8, key=0), backend="pallas", duration=0.05, options={"tanh": "fast"})


# --- CPU fast path: rational tanh and the column-layout rollout ------------------------------------

from cpgjax.maps import mlp  # noqa: E402


def test_rational_tanh_is_float32_accurate():
    x = np.concatenate([np.linspace(-10, 10, 400_001), np.geomspace(1e-8, 1, 20_000)]).astype(np.float32)
    exact = np.tanh(x.astype(np.float64))
    mine = np.asarray(jax.jit(fused.tanh_f32)(x)).astype(np.float64)
    xla = np.asarray(jax.jit(jnp.tanh)(x)).astype(np.float64)
    err, err_xla = np.abs(mine - exact), np.abs(xla - exact)
    # A few float32 ulps of 1 near saturation, like XLA's own tanh; relative accuracy kept near 0.
    assert err.max() <= 4e-7 and err.max() <= 1.3 * err_xla.max()
    small = (np.abs(x) < 1e-3) & (x != 0)
    assert np.max(err[small] / np.abs(exact[small])) <= 3e-7
    np.testing.assert_array_equal(np.asarray(fused.tanh_f32(-x)), -np.asarray(fused.tanh_f32(x)))
    sat = np.asarray(fused.tanh_f32(jnp.array([9.5, 50.0, np.inf, -np.inf], jnp.float32)))
    # Beyond the clamp the value is constant, within one float32 ulp below 1, and never above 1.
    assert np.all(np.abs(sat) >= 1 - 2.0 ** -24) and np.all(np.abs(mine) <= 1.0)
    # A diverged start must stay NaN, so its checkpoint test says "far".
    assert np.isnan(np.asarray(fused.tanh_f32(jnp.float32(np.nan))))


def _contracting_model(width=64, seed=3, gain=0.15):
    """circle_model with last layers retargeted so f1 ~ identity and f2 ~ -gain near 0:
    the CPG then contracts, and float32 rounding differences do not grow along the rollout."""
    m = circle_model(width=width, seed=seed)

    def retarget(net, g):
        ls = [(np.asarray(w, np.float64), np.asarray(b, np.float64)) for w, b in mlp.layers(net)]
        h, jac = np.zeros(ls[0][0].shape[0]), np.eye(ls[0][0].shape[0])
        for w, b in ls[:-1]:  # hidden stack and its Jacobian [d, W] at x = 0
            h = np.tanh(h @ w + b)
            jac = (jac @ w) * (1 - h * h)
        wl = g * np.linalg.pinv(jac)
        last = sorted(net, key=lambda n: int(n.split("_")[-1]))[-1]
        return {**net, last: {"kernel": jnp.asarray(wl, jnp.float32), "bias": jnp.asarray(-h @ wl, jnp.float32)}}

    p = m.params
    return m._replace(params=p.replace(forward=retarget(p.forward, 1.0), backward=retarget(p.backward, -gain)))


def _rollout64(params, q, steps, dt):
    """The Euler rollout in NumPy float64: the yardstick for float32 rounding."""
    f1 = [(np.asarray(w, np.float64), np.asarray(b, np.float64)) for w, b in mlp.layers(params.forward)]
    f2 = [(np.asarray(w, np.float64), np.asarray(b, np.float64)) for w, b in mlp.layers(params.backward)]
    c, s = np.asarray(params.center, np.float64), np.asarray(params.scale, np.float64)
    bp = params.base_params

    def net(ls, x):
        for w, b in ls[:-1]:
            x = np.tanh(x @ w + b)
        return x @ ls[-1][0] + ls[-1][1]

    q = q.astype(np.float64)
    for _ in range(steps):
        p = net(f1, (q - c) / s)
        x, y = p[:, 0], p[:, 1]
        g = bp.mu - (x * x + y * y)
        p = p + np.stack([-bp.omega * y + x * g, bp.omega * x + y * g], 1) * float(params.dt_base)
        q = q + float(params.omega) * net(f2, p) * s * dt
    return q


def test_fused_rollout_within_float32_rounding_of_reference():
    m = _contracting_model()
    steps, dt = 500, m.period / 200
    starts = basin.box_starts(m, 300, key=1)
    kw = dict(duration=steps * dt, dt=dt, tol=0.05)
    ref = basin.sweep(m, starts, backend="reference", **kw)
    assert ref.steps_per_start == steps
    q64 = _rollout64(m.params, starts, steps, dt)
    yard = np.abs(ref.final_state - q64).max()  # jnp.tanh float32 reference vs exact arithmetic
    assert 1e-9 < yard < 1e-5, yard  # contracting: rounding-level, not amplified
    spread = np.abs(q64).max(axis=0)
    assert np.all(spread > 0.05), spread  # ...and the states have not collapsed onto a point
    for opts in ({}, {"tanh": "xla"}):
        b = basin.sweep(m, starts, backend="xla", options=opts, **kw)
        assert np.abs(b.final_state - ref.final_state).max() <= 3 * yard, opts
        assert np.abs(b.final_state - q64).max() <= 3 * yard, opts
        np.testing.assert_array_equal(b.converged, ref.converged)


def test_kernel_falls_back_where_its_weights_overflow_shared_memory(monkeypatch):
    """Width 128 at tf32x3 keeps 256 KiB of weights resident (an H100 has 227): 'auto' takes the XLA path."""
    wide, narrow = circle_model(width=128), circle_model(width=64)
    assert not kernels.supports(orbit.as_f32(wide.params), {"precision": "tf32x3"})
    assert kernels.supports(orbit.as_f32(wide.params), {"precision": "tf32"})
    assert kernels.supports(orbit.as_f32(narrow.params), {"precision": "tf32x3"})
    assert kernels.supports(orbit.as_f32(wide.params), {"precision": "f16x3"})  # fp16 halves: 128 KiB
    assert kernels.supports(orbit.as_f32(wide.params))  # ... the default
    monkeypatch.setattr(backends, "pick", lambda backend, method: "pallas")  # as on a GPU
    assert engine.setup(wide, 64, options={"precision": "tf32x3"}).backend == "xla"
    assert engine.setup(narrow, 64, options={"precision": "tf32x3"}).backend == "pallas"
