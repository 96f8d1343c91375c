"""A model fitted on a user's oscillator plays on servos: `--base FILE.py` opens it for
`cpgjax stream` and `cpgjax calibrate`, and the host step dispatches by identity, not by
name (a user's oscillator called "hopf" gets the JAX step of *its* field)."""
import json

import jax
import numpy as np
import pytest

from cpgjax import cli, cpg, oscillators
from cpgjax import model as mdl
from cpgjax.errors import InputError
from cpgjax.hardware import cli as hcli
from cpgjax.hardware import demo
from cpgjax.hardware import step as hstep

# Named like the built-in on purpose, with another field (faster radial pull, a drift, a shear term).
USER_HOPF = '''
from typing import NamedTuple
import jax.numpy as jnp
import numpy as np
from cpgjax.oscillators.base import Oscillator
class P(NamedTuple):
    mu: float
    omega: float
def init(mu=1.0, omega=1.0):
    return P(float(mu), float(omega))
def vector_field(p, s):
    x, y = s[0], s[1]
    g = p.mu - (x * x + y * y)
    return jnp.stack([-p.omega * y + 3.0 * x * g + 20.0, p.omega * x + 3.0 * y * g - 20.0 + 4.0 * x * x])
def cycle(p, phase):
    phase = np.asarray(phase, float)
    return np.stack([np.cos(phase), np.sin(phase)], -1) * np.sqrt(p.mu)
def period(p):
    return 2 * np.pi / p.omega
OSCILLATOR = Oscillator("hopf", init, vector_field, cycle, period)
'''


@pytest.fixture()
def custom(tmp_path, monkeypatch):
    monkeypatch.setenv("CPGJAX_CONFIG_DIR", str(tmp_path / "config"))  # nothing trusted
    src = tmp_path / "my_hopf.py"
    src.write_text(USER_HOPF)
    osc = oscillators.get(str(src))
    toy = demo.toy_model(2)
    m = toy._replace(params=toy.params.replace(base=osc, base_params=osc.init()),
                     meta={**toy.meta, "base": oscillators.describe(str(src))})
    mdl.save(str(tmp_path / "custom.npz"), m)
    return {"dir": tmp_path, "base": str(src), "model": str(tmp_path / "custom.npz")}


def test_a_users_hopf_gets_the_jax_step_of_its_own_field(custom):
    m = mdl.load(custom["model"], base_file=custom["base"])
    p = m.params
    assert p.base.name == "hopf" and oscillators.builtin_name(p.base) is None
    assert not hstep.numpy_supported(p) and hstep.numpy_supported(demo.toy_model(2).params)
    dt = 0.01
    for method in ("euler", "rk4"):
        step, backend = hstep.make(p, dt, method, "auto")
        assert backend == "jax"
        ref = jax.jit(lambda q, omega, scale: cpg.step(p.replace(omega=omega, scale=scale), q, dt, method))
        builtin = hstep.numpy_step(p.replace(base=oscillators.get("hopf")), dt, method)  # what name dispatch gave
        rng = np.random.default_rng(1)
        for _ in range(10):
            q = rng.normal(size=2).astype(np.float32) * 0.5
            om, sc = np.float32(p.omega), np.asarray(p.scale, np.float32)
            want = np.asarray(ref(q, om, sc))
            np.testing.assert_allclose(step(q, om, sc), want, rtol=0, atol=1e-6)
            assert np.max(np.abs(builtin(q, om, sc) - want)) > 1e-4  # the built-in's field is another CPG
    with pytest.raises(InputError) as e:
        hstep.make(p, dt, "euler", "numpy")
    assert "\n" not in str(e.value) and "gives no planar(params, x, y) field" in str(e.value)


# The same user's field, also written as planar(params, x, y): then the NumPy step and the GPU kernel run it.
USER_PLANAR = USER_HOPF.replace("from cpgjax.oscillators.base import Oscillator",
                                "from cpgjax.oscillators.base import Oscillator, field_from_planar") + '''
def planar(p, x, y):
    g = p.mu - (x * x + y * y)
    return -p.omega * y + 3.0 * x * g + 20.0, p.omega * x + 3.0 * y * g - 20.0 + 4.0 * x * x
OSCILLATOR = Oscillator("hopf", init, field_from_planar(planar), cycle, period, planar=planar)
'''


def _user_model(tmp_path, source):
    src = tmp_path / "planar_hopf.py"
    src.write_text(source)
    osc = oscillators.get(str(src))
    toy = demo.toy_model(2)
    return toy._replace(params=toy.params.replace(base=osc, base_params=osc.init()))


def test_a_users_planar_field_runs_on_the_numpy_step_and_the_kernel(tmp_path):
    from cpgjax import basin

    m = _user_model(tmp_path, USER_PLANAR)
    p = m.params
    assert oscillators.builtin_name(p.base) is None and hstep.numpy_supported(p)
    dt = 0.01
    rng = np.random.default_rng(2)
    for method in ("euler", "rk4"):
        ref = jax.jit(lambda q, omega, scale: cpg.step(p.replace(omega=omega, scale=scale), q, dt, method))
        step = hstep.numpy_step(p, dt, method)
        for _ in range(10):
            q = rng.normal(size=2).astype(np.float32) * 0.5
            om, sc = np.float32(p.omega), np.asarray(p.scale, np.float32)
            np.testing.assert_allclose(step(q, om, sc), np.asarray(ref(q, om, sc)), rtol=0, atol=1e-6)
    # the Pallas kernel (interpret mode here) sweeps it and ends where the reference rollout does
    starts = basin.box_starts(m, 64, key=1)
    kw = dict(duration=0.1, method="euler", tol=0.05)
    a = basin.sweep(m, starts, backend="reference", **kw)
    b = basin.sweep(m, starts, backend="pallas", chunk=64, **kw)
    assert b.backend == "pallas"
    np.testing.assert_allclose(b.final_state, a.final_state, atol=2e-4)


def test_a_planar_field_that_is_not_the_vector_field_is_refused_in_one_line(tmp_path):
    wrong = USER_PLANAR.replace("+ 4.0 * x * x\nOSC", "+ 5.0 * x * x\nOSC").replace("field_from_planar(planar), cycle",
                                                                                   "vector_field, cycle")
    assert wrong != USER_PLANAR
    with pytest.raises(InputError) as e:
        _user_model(tmp_path, wrong)
    assert "\n" not in str(e.value) and "planar(params, x, y) disagrees with vector_field" in str(e.value)


def run(capsys, monkeypatch, *argv):
    monkeypatch.setattr(hcli, "open_port", lambda *a, **k: pytest.fail("a port was opened"))
    rc = cli.main([str(a) for a in argv])
    cap = capsys.readouterr()
    assert "Traceback" not in cap.err
    return rc, cap.out, cap.err


def test_calibrate_and_stream_open_a_custom_base_model_with_base(custom, capsys, monkeypatch):
    d = custom["dir"]
    cal = d / "dxl.toml"
    # without --base: refused in one line that says what to do, and nothing is written
    rc, _, err = run(capsys, monkeypatch, "calibrate", "--template", custom["model"], "--out", cal, "--kind", "dynamixel")
    assert rc == 2 and err.count("\n") == 1 and "--base FILE.py" in err and not cal.exists()
    rc, out, err = run(capsys, monkeypatch, "calibrate", "--template", custom["model"], "--out", cal, "--kind", "dynamixel",
                       "--base", custom["base"])
    assert rc == 0, err
    assert cal.exists() and f"--base {custom['base']}" in out
    stream = ["stream", custom["model"], "--device", "dynamixel:/dev/ttyUSB0", "--calibration", cal, "--dry-run",
              "--duration", "0.2"]
    rc, _, err = run(capsys, monkeypatch, *stream)
    assert rc == 2 and err.count("\n") == 1 and "custom base oscillator 'hopf'" in err and "--base FILE.py" in err
    rc, out, err = run(capsys, monkeypatch, *stream, "--base", custom["base"])
    assert rc == 0, err
    tel = json.loads(out)
    assert tel["backend"] == "jax" and tel["reason"] == "duration reached" and tel["motion_ticks"] >= 10
    # an explicit --backend numpy: one line, before any port
    rc, _, err = run(capsys, monkeypatch, *stream, "--base", custom["base"], "--backend", "numpy")
    assert rc == 2 and err.count("\n") == 1 and "so there is no NumPy step for it" in err
    # another file than the one it was fitted with: refused
    other = d / "other.py"
    other.write_text(USER_HOPF.replace("4.0 * x * x", "5.0 * x * x"))
    rc, _, err = run(capsys, monkeypatch, *stream, "--base", other)
    assert rc == 2 and err.count("\n") == 1 and "is not the oscillator" in err
