"""Contract test over every built-in oscillator, and the invariants of each."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpgjax import oscillators
from cpgjax.oscillators import hopf, vanderpol
from tests.oscillator_sources import user_oscillator


def _rk4(f, s, dt, n):
    def body(s, _):
        k1 = f(s); k2 = f(s + 0.5 * dt * k1); k3 = f(s + 0.5 * dt * k2); k4 = f(s + dt * k3)
        s = s + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return s, s
    return jax.lax.scan(body, s, None, length=n)[1]


@pytest.mark.parametrize("name", oscillators.BUILTIN)
def test_contract(name):
    osc = oscillators.get(name)
    p = osc.init()
    v = jax.jit(osc.vector_field)(p, jnp.array([0.3, -0.2]))
    assert v.shape == (2,) and bool(jnp.all(jnp.isfinite(v)))
    # vmap over states works and matches the loop.
    states = jnp.array([[0.5, 0.1], [1.5, -0.7], [-0.2, 2.0]])
    vb = jax.vmap(lambda s: osc.vector_field(p, s))(states)
    assert np.allclose(vb[1], osc.vector_field(p, states[1]), atol=1e-6)
    T = osc.period(p)
    phase = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    c = osc.cycle(p, phase)
    assert c.shape == (64, 2)
    assert np.allclose(osc.cycle(p, np.array([0.0])), osc.cycle(p, np.array([2 * np.pi])), atol=1e-6)
    # The sampled cycle is a solution: d c / d phase * (2 pi / T) equals the vector field on it
    # (central differences, error O(h^2) ~ 1e-5 relative at h = 2 pi / 4096).
    h = 2 * np.pi / 4096
    dcdphi = (osc.cycle(p, phase + h) - osc.cycle(p, phase - h)) / (2 * h)
    f = np.asarray(jax.vmap(lambda s: osc.vector_field(p, s))(jnp.asarray(c, jnp.float32)))
    assert np.allclose(dcdphi * 2 * np.pi / T, f, atol=2e-3 * np.abs(f).max())
    # Margins straddle the cycle.
    inner, outer = oscillators.margin(osc, p, phase, -0.3), oscillators.margin(osc, p, phase, 0.3)
    r_in, r_c, r_out = (np.linalg.norm(a, axis=1) for a in (inner, c, outer))
    assert np.all(r_in < r_c) and np.all(r_c < r_out)


@pytest.mark.parametrize("mu,omega", [(1.0, 1.0), (0.25, 2.0), (4.0, 0.5)])
def test_hopf_radius_and_period(mu, omega):
    p = hopf.init(mu, omega)
    # r' = r (mu - r^2) solves to r^2 = mu / (1 + (mu / r0^2 - 1) e^{-2 mu t}): the relative error of r^2
    # falls below 1e-6 (so r within 1e-4 with margin) once t >= (ln(mu / r0^2) + ln 1e6) / (2 mu).
    starts = jnp.array([[0.05, 0.0], [3.0, 1.0], [-0.5, -2.5], [0.0, 0.2]])
    r0 = float(np.min(np.linalg.norm(np.asarray(starts), axis=1)))
    t_settle = (np.log(mu / r0**2) + np.log(1e6)) / (2 * mu)
    dt = min(0.01, 0.01 / mu, 0.01 / omega)
    f = lambda s: hopf.vector_field(p, s)
    n = int(t_settle / dt) + int(2 * 2 * np.pi / omega / dt)
    traj = np.asarray(jax.vmap(lambda s: _rk4(f, s, dt, n))(starts), float)
    r = np.linalg.norm(traj[:, int(t_settle / dt):], axis=-1)
    assert np.allclose(r, np.sqrt(mu), rtol=1e-4)
    ang = np.unwrap(np.arctan2(traj[0, :, 1], traj[0, :, 0]))
    measured = 2 * np.pi / ((ang[-1] - ang[int(t_settle / dt)]) / ((n - int(t_settle / dt) - 1) * dt))
    assert abs(measured - 2 * np.pi / omega) / (2 * np.pi / omega) < 1e-4
    assert abs(hopf.period(p) - 2 * np.pi / omega) < 1e-12


def test_vanderpol_period_mu1():
    # The classical value for mu = 1 is 6.6633 (e.g. Strogatz; computed here to 1e-4).
    assert abs(vanderpol.period(vanderpol.init(1.0)) - 6.6633) < 1e-3
    # Larger mu: relaxation oscillations are slower (period grows with mu).
    assert vanderpol.period(vanderpol.init(2.0)) > vanderpol.period(vanderpol.init(1.0))


def test_vanderpol_cycle_attracts():
    p = vanderpol.init(1.0)
    ref = vanderpol.cycle(p, np.linspace(0, 2 * np.pi, 2048, endpoint=False))
    f = lambda s: vanderpol.vector_field(p, s)
    traj = np.asarray(_rk4(f, jnp.array([0.1, 0.0]), 0.01, 4000), float)
    from cpgjax.cycle import polyline_distance

    # Floquet rate of the mu = 1 cycle is ~1 per unit time: 35 units shrink the start's offset by e^-35.
    d = polyline_distance(traj[-500:], ref)
    assert d.max() < 1e-4


def test_user_oscillator_file(tmp_path):
    src = user_oscillator("mine")
    f = tmp_path / "mine.py"
    f.write_text(src)
    osc = oscillators.get(str(f))
    assert osc.name == "mine" and abs(osc.period(osc.init(2.0)) - np.pi) < 1e-12


def test_unknown_oscillator():
    from cpgjax.errors import InputError

    with pytest.raises(InputError, match="unknown base oscillator"):
        oscillators.get("duffing")
