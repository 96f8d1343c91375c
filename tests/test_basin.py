import numpy as np
import jax
import jax.numpy as jnp
import pytest

from cpgjax import basin, cpg, orbit
from cpgjax.basin import reference as ref_mod
from cpgjax.errors import InputError

from cpgjax.basin.testing import circle_model, hopf_in_s
from cpgjax.basin.engine import make_plan


def test_hopf_identity_basin_is_everything_but_the_origin():
    m = circle_model()
    n = 33  # odd: the origin (the Hopf equilibrium) is a grid point
    starts = basin.grid_starts(m, n)
    res = basin.sweep(m, starts, field=hopf_in_s)
    origin = np.all(starts == 0.0, axis=1)
    assert origin.sum() == 1
    assert not res.converged[origin].any()
    assert res.converged[~origin].all()
    assert np.all(np.isfinite(res.time_to_converge[~origin]))
    assert np.isinf(res.time_to_converge[origin]).all()
    # Starts farther from the unit circle (radially) take longer to recover.
    r = np.linalg.norm(starts, axis=1)
    near, far = (np.abs(r - 1) < 0.05) & ~origin, (r < 0.2) & ~origin
    assert res.time_to_converge[near].max() < res.time_to_converge[far].min()
    # The final phase is where the start's angle went: Hopf rotates at a uniform rate.
    s = basin.summary(res, m, basin.in_band(m, starts))
    assert s["converged_fraction_band"] == 1.0
    assert s["converged_fraction"] == pytest.approx(1 - 1 / n**2)


def test_reference_cycle_of_hopf_is_the_unit_circle():
    m = circle_model(period=2.0)
    ref = basin.reference_cycle(m, 256, field=hopf_in_s)
    assert ref.shape == (256, 2)
    np.testing.assert_allclose(np.linalg.norm(ref, axis=1), 1.0, atol=1e-4)
    np.testing.assert_allclose(ref[0], [1.0, 0.0], atol=0.03)  # row 0 nearest the demo's phase 0
    assert basin.learned_period(m, 256, field=hopf_in_s) == pytest.approx(2.0, rel=1e-4)
    # Time-uniform: consecutive points are equally spaced on a circle traversed at a uniform rate.
    steps = np.linalg.norm(np.diff(ref, axis=0), axis=1)
    assert steps.std() / steps.mean() < 1e-3


def _manual(m, starts, dt, plan, tol_abs, poly, method="euler"):
    """The sweep's decision recomputed from plain cpg.step rollouts, checkpoint by checkpoint."""
    f = jax.jit(jax.vmap(lambda q: cpg.final_state(m.params, q, plan.every, dt, method)))
    dist = jax.jit(jax.vmap(lambda q: orbit.distance(poly, q)))
    q = jnp.asarray(starts, jnp.float32)
    far = np.where(np.asarray(dist(q)) <= tol_abs, -1, 0)
    for k in range(1, plan.n_ckpt + 1):
        q = f(q)
        far = np.where(np.asarray(dist(q)) <= tol_abs, far, k)
    return np.asarray(q), far


@pytest.mark.parametrize("method", ["euler", "rk4"])
def test_reference_sweep_matches_plain_rollout(method):
    m = circle_model(width=16, seed=3)
    starts = basin.box_starts(m, 40, key=1)
    res = basin.sweep(m, starts, duration=1.0, backend="reference", method=method, tol=0.05)
    plan = make_plan(m.period, 1.0, m.period / 200, 0.5)
    ref = basin.reference_cycle(m)
    poly = orbit.coarse_polyline(ref, res.tol)
    q, far = _manual(m, starts, res.dt, plan, res.tol, poly, method)
    np.testing.assert_allclose(res.final_state, q, rtol=1e-5, atol=1e-5)
    conv = far <= plan.n_ckpt - plan.hold
    np.testing.assert_array_equal(res.converged, conv)
    assert res.steps_per_start == plan.n_ckpt * plan.every == 200


def test_chunked_sweep_equals_one_chunk():
    m = circle_model(width=8, seed=1)
    starts = basin.box_starts(m, 50, key=2)
    a = basin.sweep(m, starts, duration=0.5, backend="reference")
    b = basin.sweep(m, starts, duration=0.5, backend="reference", chunk=7)  # 8 chunks, the last one padded
    for f in ("converged", "time_to_converge", "final_phase", "final_state"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))


def test_starts_and_band():
    m = circle_model(margin=0.2)
    g = basin.grid_starts(m, 5)
    assert g.shape == (25, 2)
    np.testing.assert_allclose(g[[0, 4, 20]], [[-1.5, -1.5], [1.5, -1.5], [-1.5, 1.5]])
    inside = basin.tube_starts(m, 300, key=0, radius=0.95)
    assert inside.shape == (300, 2) and basin.in_band(m, inside).all()
    r = np.linalg.norm(inside, axis=1)
    assert r.min() > 0.8 - 1e-6 and r.max() < 1.2 + 1e-6 and r.max() - r.min() > 0.3
    around = basin.tube_starts(m, 300, key=0, radius=2.0)
    assert 0.3 < basin.in_band(m, around).mean() < 0.7
    m3 = circle_model(dim=3, margin=0.2)
    t3 = basin.tube_starts(m3, 200, key=0, radius=0.95)
    assert basin.in_band(m3, t3).all()
    assert np.abs(t3[:, 2]).max() > 0.05  # the tube has thickness off the cycle's plane
    b3 = basin.box_starts(m3, 100, key=0)
    assert b3.shape == (100, 3) and np.all(np.abs(b3) <= 1.5 + 1e-6)


def test_bad_input_raises_one_line():
    m = circle_model()
    for kw, starts in [({}, np.zeros((4, 3))), ({}, np.full((2, 2), np.nan)), ({"dt": -1.0}, np.zeros((2, 2))),
                       ({"tol": 0.0}, np.zeros((2, 2))), ({"method": "heun"}, np.zeros((2, 2))),
                       ({"backend": "cuda"}, np.zeros((2, 2)))]:
        with pytest.raises(InputError) as e:
            basin.sweep(m, starts, **kw)
        assert "\n" not in str(e.value)
    with pytest.raises(InputError):
        basin.grid_starts(circle_model(dim=3), 8)
    with pytest.raises(InputError):
        basin.grid_starts(m, 8, box=(1, 0, 0, 1))


def test_padded_polyline_gives_the_same_distances():
    m = circle_model(width=16)
    ref = ref_mod.reference_cycle(m)
    a = orbit.coarse_polyline(ref, 0.05, max_points=64)
    b = orbit.coarse_polyline(ref, 0.05, max_points=64, pad_to=256)
    assert a.a.shape[0] < 256 == b.a.shape[0]
    q = jnp.asarray(np.random.default_rng(0).normal(size=(64, 2)), jnp.float32)
    last = 0.5 * (a.a[-1] + a.a[0])  # the middle of the closing edge: phase just below 2 pi
    q = jnp.concatenate([q, jnp.stack([last, 1.02 * last])])
    da, pa = jax.vmap(orbit.nearest, in_axes=(None, 0))(a, q)
    db, pb = jax.vmap(orbit.nearest, in_axes=(None, 0))(b, q)
    np.testing.assert_array_equal(np.asarray(da), np.asarray(db))
    np.testing.assert_allclose(np.asarray(pa), np.asarray(pb), atol=1e-5)


@pytest.mark.parametrize("pad", [None, 256])
def test_distance_batch_equals_the_min_over_every_edge(pad):
    """distance_batch picks the edge by an expanded product but must give the brute-force min over
    all edges, value and gradient, on a 6-D cycle with uneven edges, the closing edge included."""
    ph = np.linspace(0, 2 * np.pi, 300, endpoint=False)
    ring = np.stack([np.cos(ph), 0.5 * np.sin(2 * ph), 0.2 * np.cos(3 * ph), np.sin(ph), 0.3 * np.cos(2 * ph),
                     0.1 * np.sin(5 * ph)], 1)
    poly = orbit.coarse_polyline(ring, 0.003, max_points=256, pad_to=pad)
    rng = np.random.default_rng(1)
    q = ring[rng.integers(0, 300, 512)] + 0.05 * rng.normal(size=(512, 6))
    real = np.asarray(orbit.coarse_polyline(ring, 0.003, max_points=256).a)  # without the padding vertices
    closing = 0.5 * (real[0] + real[-1])  # on the closing edge
    q = jnp.asarray(np.concatenate([q, [closing, closing + 0.01]]), jnp.float32)

    def brute(q):
        aq = q[:, None, :] - poly.a[None]
        t = jnp.clip(jnp.sum(aq * poly.ab[None], -1) * poly.inv_len2[None], 0.0, 1.0)
        r = aq - t[..., None] * poly.ab[None]
        return jnp.sqrt(jnp.min(jnp.sum(r * r, -1), 1))

    w = jnp.asarray(rng.normal(size=q.shape[0]), jnp.float32)
    np.testing.assert_allclose(np.asarray(orbit.distance_batch(poly, q)), np.asarray(brute(q)), rtol=1e-6, atol=1e-7)
    g = jax.grad(lambda x: jnp.sum(w * orbit.distance_batch(poly, x)))(q)
    g_ref = jax.grad(lambda x: jnp.sum(w * brute(x)))(q)
    np.testing.assert_allclose(np.asarray(g), np.asarray(g_ref), atol=1e-4)


def test_warm_up_compiles_what_a_small_sweep_runs():
    """After engine.warm_up on a stand-in of the same structure, the sweep adds no compilation."""
    from cpgjax.basin import engine

    m = circle_model(width=16, seed=1)
    stand_in = circle_model(width=16, seed=2)  # other weights, same shapes
    kw = dict(duration=0.6, method="rk4", tol=0.02)
    engine.warm_up(stand_in, 50, **kw)
    st = engine.setup(m, 50, **kw)
    before = st.compiled()
    assert before >= 1
    basin.sweep(m, basin.box_starts(m, 50, key=0), **kw)
    assert st.compiled() == before
    with pytest.raises(ValueError, match="at most"):
        engine.warm_up(m, engine.SMALL_SWEEP + 1)
