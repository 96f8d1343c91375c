"""Sharded sweeps on several host devices agree with one device.

Host devices must be configured before JAX starts, so the check runs in a
fresh interpreter with XLA_FLAGS=--xla_force_host_platform_device_count=4.
"""
import json
import os
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent("""
    import json, jax, numpy as np
    from cpgjax import basin
    from cpgjax.basin.testing import circle_model, hopf_in_s
    assert len(jax.devices()) == 4, jax.devices()
    m = circle_model(width=16, seed=5)
    starts = basin.box_starts(m, 203, key=3)   # not a multiple of 4: the last shard is padded
    out = {}
    for backend in ("reference", "xla", "native"):
        one = basin.sweep(m, starts, duration=0.5, backend=backend, devices=jax.devices()[:1])
        four = basin.sweep(m, starts, duration=0.5, backend=backend, chunk=64)
        assert four.devices == 4 and one.devices == 1
        out[backend] = {f: bool(np.array_equal(getattr(one, f), getattr(four, f))) for f in ("converged", "time_to_converge")}
        # Different per-device batch shapes may vectorise the last few starts differently: float32 rounding only.
        out[backend]["state"] = bool(np.allclose(one.final_state, four.final_state, rtol=1e-5, atol=1e-6))
        out[backend]["max_state_diff"] = float(np.abs(one.final_state - four.final_state).max())
    h = circle_model()
    g = basin.grid_starts(h, 21)
    res = basin.sweep(h, g, field=hopf_in_s)
    out["hopf_converged"] = int(res.converged.sum())
    print("RESULT" + json.dumps(out))
""")


@pytest.mark.slow  # a subprocess with 4 forced devices compiles the sweep afresh
def test_sharded_sweep_matches_single_device():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    p = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    out = json.loads(p.stdout.split("RESULT", 1)[1])
    for backend in ("reference", "xla", "native"):
        assert all(v for k, v in out[backend].items() if k != "max_state_diff"), out
    assert out["hopf_converged"] == 21 * 21 - 1
