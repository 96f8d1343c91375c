"""Pinned fits: the same cycle, config and seed give bit-identical maps, fit info and rollouts.

The pins (tests/data/fit_pinned.npz, .json) were made with the fit as of commit bf37bd2, before
cpgjax/fit.py became the package cpgjax/fit/; a refactor of the fit must leave them unchanged.
Regenerated on purpose when the band's reach stopped counting shallow wiggles and the strokes
that double back were spread to 2 % (2026-12-18): the same three paths, figures moved by < 0.2 %
of the size.
The cycle is stored too (the ellipse demo's extraction, shapes.make_demo("ellipse", loops=4,
noise=0.005, seed=3) at 100 Hz), so the pins follow the fit alone, not the demo extraction.

- "open": width 16, 300 steps, no refinement (training and time scaling only);
- "refined": the same with refinement on and no retry: the open-loop cycle is 10 % of the size off
  the demo's, so the check fails and a refinement that mends the shape is kept;
- "retried": a short training that misses its check, so the maps are trained again from other
  weights; the retry misses too, so both are refined (the better first), and the retry is kept.

Until 2026-12-18 (session 16) a fit refined before it trained again. Now it trains again first and
refines only where every training misses; the pins stayed bit for bit the same, the record included
(only the refined case now says retries 0, so that it refines without training again).
Session 17 added polish (cpgjax.fit.polish) to the record: three config keys and "polish": null
(none of the three trains on: two are refined, one has no check); the maps stayed bit for bit.

Regenerate (only where a change of the fit's results is intended): python -m tests.test_fit_pinned --write
"""
from __future__ import annotations

import hashlib
import json
import os
import sys

import numpy as np
import pytest

from cpgjax import cycle as cyc
from cpgjax import demonstration, fit

DATA = os.path.join(os.path.dirname(__file__), "data", "fit_pinned")
CASES = {
    "open": (dict(width=16, steps=300, refine_steps=0), 0),
    "refined": (dict(width=16, steps=300, retries=0), 0),
    "retried": (dict(width=16, steps=150, batch=256, refine_steps=10, refine_short=5, refine_check=50,
                     refine_batch=16), 1),
}
ROLLOUT_STEPS = 200


def _cycle_fit(data) -> demonstration.CycleFit:
    c = cyc.Cycle(coef=np.asarray(data["cycle/coef"], np.float64), period=float(data["cycle/period"]))
    s = json.loads(bytes(data["cycle/stats"]).decode())
    return demonstration.CycleFit(cycle=c, loops=s["loops"], transient_s=s["transient_s"], noise=s["noise"],
                                  harmonics=s["harmonics"])


def _weights(model) -> dict[str, np.ndarray]:
    """The model file's float32 arrays (params/*, forward/*, backward/*), by name."""
    p = model.params
    out = {f"params/{n}": np.asarray(getattr(p, n), np.float32) for n in ("omega", "dt_base", "contraction", "center",
                                                                            "scale")}

    def flat(prefix, tree):
        for k in sorted(tree):
            if isinstance(tree[k], dict):
                flat(f"{prefix}/{k}", tree[k])
            else:
                out[f"{prefix}/{k}"] = np.asarray(tree[k], np.float32)

    flat("forward", p.forward)
    flat("backward", p.backward)
    return out


def _sha(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for k in sorted(arrays):
        h.update(k.encode())
        h.update(np.ascontiguousarray(arrays[k]).tobytes())
    return h.hexdigest()


def _timeless(x):
    """The fit info without its wall times (the only part of it that differs run to run)."""
    if isinstance(x, dict):
        return {k: _timeless(v) for k, v in x.items() if k != "seconds"}
    if isinstance(x, list):
        return [_timeless(v) for v in x]
    return x


def _rollouts(model) -> np.ndarray:
    """[2, 201, D]: RK4 at period / 200 from the demo cycle's phase-0 point and from it moved 5 % of the size."""
    from cpgjax.simulate import simulate

    q0 = cyc.evaluate(model.cycle, 0.0)
    q1 = q0 + 0.05 * cyc.size(model.cycle) * np.eye(model.dim)[0]
    x0 = np.stack([q0, q1]).astype(np.float32)
    dt = model.period / ROLLOUT_STEPS
    return simulate(model, x0, ROLLOUT_STEPS * dt, dt, "rk4").astype(np.float32)


def _run(case: str, cf: demonstration.CycleFit):
    overrides, seed = CASES[case]
    res = fit.fit_cycle(cf, 100.0, config=fit.default_config(**overrides), seed=seed, name="ellipse")
    return res, _weights(res.model), _rollouts(res.model)


@pytest.fixture(scope="module")
def pins():
    if not os.path.exists(DATA + ".npz"):
        pytest.skip("no pins (python -m tests.test_fit_pinned --write)")
    with np.load(DATA + ".npz") as data:
        arrays = {k: data[k] for k in data.files}
    with open(DATA + ".json") as f:
        return arrays, json.load(f)


@pytest.mark.parametrize("case", [pytest.param(c, marks=pytest.mark.slow) if c != "open" else c for c in CASES])  # "open" in the fast lane
def test_fit_is_pinned(case, pins, tmp_path):
    arrays, expected = pins
    res, weights, roll = _run(case, _cycle_fit(arrays))
    exp = expected[case]
    info = res.model.meta["info"]
    for k, w in weights.items():  # exact arrays first: a mismatch says where
        np.testing.assert_array_equal(w, arrays[f"{case}/{k}"], err_msg=k)
    assert _sha(weights) == exp["weights_sha256"]
    np.testing.assert_array_equal(roll, arrays[f"{case}/rollout"])
    assert hashlib.sha256(roll.tobytes()).hexdigest() == exp["rollout_sha256"]
    assert res.loss == exp["loss"]
    assert json.dumps(_timeless(info)) == json.dumps(exp["info"])  # same keys, same order, same values
    assert {k: v for k, v in res.model.meta.items() if k != "info"} == exp["meta"]
    if exp["saveable"]:  # the saved model's float32 weight bytes are these (and load back bit for bit)
        from cpgjax import model as model_io

        path = str(tmp_path / "m.npz")
        model_io.save(path, res.model)
        with np.load(path) as saved:
            assert _sha({k: saved[k] for k in weights}) == exp["weights_sha256"]
        assert json.dumps(_timeless(model_io.load(path).meta["info"])) == json.dumps(exp["info"])


def test_the_pinned_cycle_is_the_ellipse_demos():
    """Where this fails and the pins pass, the demo extraction changed, not the fit."""
    from cpgjax import shapes

    if not os.path.exists(DATA + ".npz"):
        pytest.skip("no pins")
    with np.load(DATA + ".npz") as data:
        cf = _cycle_fit(data)
    x = demonstration.validate(shapes.make_demo("ellipse", loops=4, noise=0.005, seed=3))
    new = demonstration.extract_cycle(x, 100.0, "ellipse")
    if new.cycle.coef.shape != cf.cycle.coef.shape:
        pytest.fail(f"harmonics {new.harmonics} != pinned {cf.harmonics}")
    np.testing.assert_allclose(new.cycle.coef, cf.cycle.coef, atol=1e-9)
    assert new.cycle.period == pytest.approx(cf.cycle.period, rel=1e-9)


def _write():
    from cpgjax import shapes

    x = demonstration.validate(shapes.make_demo("ellipse", loops=4, noise=0.005, seed=3))
    cf = demonstration.extract_cycle(x, 100.0, "ellipse")
    stats = {"loops": cf.loops, "transient_s": cf.transient_s, "noise": cf.noise, "harmonics": cf.harmonics}
    arrays = {"cycle/coef": cf.cycle.coef, "cycle/period": np.float64(cf.cycle.period),
              "cycle/stats": np.frombuffer(json.dumps(stats).encode(), np.uint8)}
    expected = {}
    for case in CASES:
        res, weights, roll = _run(case, cf)
        arrays.update({f"{case}/{k}": w for k, w in weights.items()})
        arrays[f"{case}/rollout"] = roll
        try:
            json.dumps(res.model.meta, allow_nan=False)
            saveable = True
        except ValueError:  # a check's median recovery time can be inf, which strict JSON refuses
            saveable = False
        expected[case] = {"weights_sha256": _sha(weights), "rollout_sha256": hashlib.sha256(roll.tobytes()).hexdigest(),
                          "loss": res.loss, "saveable": saveable, "info": _timeless(res.model.meta["info"]),
                          "meta": {k: v for k, v in res.model.meta.items() if k != "info"}}
        print(case, expected[case]["weights_sha256"], f"{res.seconds:.1f} s", file=sys.stderr)
    os.makedirs(os.path.dirname(DATA), exist_ok=True)
    np.savez(DATA + ".npz", **arrays)
    with open(DATA + ".json", "w") as f:
        json.dump(expected, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit("usage: python -m tests.test_fit_pinned --write")
    _write()
