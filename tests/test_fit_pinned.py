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
Session 21 added ``arc_phase`` (B's arc-length phase, for D > 2 only) to the record's config, in every
set: the pinned fits are 2-D, so their maps, losses and rollouts are unchanged (checked bit for bit here).
``narrowing`` (2-D: a shorter decay where the band narrows fast, cpgjax.fit.tube.decay_times) joined the
record's config the same way, in every set: the pinned ellipse's band never narrows faster than 1 / tau,
so its tables keep tau exactly and the maps stayed bit for bit.
``fine``, ``cut_retry``, ``fine_init``, ``decay_travel`` and ``decay_turn`` (the fine training of a D > 2
fit that every training cuts, cpgjax.fit.pipeline.fine_retried) joined the record's config the same way, in
every set, and the retries' record its "fine": null; the maps are unchanged.

Bit for bit holds on one kind of machine only: XLA compiles for the host's vector units, so the
float32 rounding of the same program differs between CPUs with and without AVX-512 (seen
2026-12-18: a 2-core AMD EPYC without AVX-512 trained the "open" maps 1e-7 to 1.4e-6 off the pins
made on an AVX-512 host; the refinements amplify that to 1.6 % of omega). So the pins are sets,
one per machine kind and jaxlib version (``numerics()``):

- a set for this kind: everything bit for bit, as above;
- none: the "open" case within float32 drift of the first set (weights and rollouts within 1e-4,
  70 x the drift measured across the two CPUs; a change of the fit's loss, sampling or steps moves
  them by more than 1e-3), and every case's record the same in what does not drift: its keys and
  its decisions (which fit was kept, how many retries and refinement attempts, their step counts).
  Add this kind's set with --write, which keeps the others.

The vendor joined the kind when a 2-core AMD EPYC with AVX-512 (2026-12-25) trained the "refined" and
"retried" maps 2e-9 off the set an Intel AVX-512 host had made, under the same kind name; the two
older sets were renamed to their vendors (the AVX-512 set was made on an Intel host, the AVX2 one on an
AMD host, 2026-12-18) and the AMD AVX-512 set added.

Regenerate (only where a change of the fit's results is intended; then every set, on its machine):
python -m tests.test_fit_pinned --write
"""
from __future__ import annotations

import hashlib
import json
import os
import platform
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
DRIFT = 1e-4  # where this machine kind has no set: the "open" case's weights and rollouts within this of the first set's


def numerics() -> str:
    """The kind of machine whose float32 rounding a set of pins holds for: CPU architecture, vendor,
    AVX-512 or not, jaxlib."""
    import jaxlib

    lines = []
    try:
        with open("/proc/cpuinfo") as f:
            lines = f.readlines()
    except OSError:
        pass
    flags = next((line for line in lines if line.startswith(("flags", "Features"))), "")
    vendor = next((line.split(":", 1)[1].strip() for line in lines if line.startswith("vendor_id")), "")
    vendor = {"GenuineIntel": "intel", "AuthenticAMD": "amd"}.get(vendor, vendor.lower() or "cpu")
    vec = "avx512" if " avx512f" in flags else ("avx2" if " avx2" in flags else "novec")
    return f"{platform.machine()}-{vendor}-{vec}-jaxlib{jaxlib.__version__}"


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


def _load():
    """(arrays, {machine kind: {case: expected}}): the shared cycle as "cycle/*", each set's arrays as "kind/case/name"."""
    with np.load(DATA + ".npz") as data:
        arrays = {k: data[k] for k in data.files}
    with open(DATA + ".json") as f:
        return arrays, json.load(f)["sets"]


@pytest.fixture(scope="module")
def pins():
    arrays, sets = _load()
    kind = numerics() if numerics() in sets else None
    return arrays, sets, kind


def _decisions(info):
    """What a fit decided, which float32 drift does not change: the record's keys, the kept fit, the
    retries and the refinement attempts with their steps."""
    def keys(x):
        return {k: keys(v) for k, v in x.items()} if isinstance(x, dict) else type(x).__name__

    def attempts(refine):
        return None if refine is None else [(a["steps"], a["lr_scale"]) for a in refine["attempts"]] + [refine["kept"]]

    retries = info["retries"]
    return (keys(_timeless({k: v for k, v in info.items() if k not in ("refine", "retries", "check")})),
            attempts(info["refine"]), info["check"] is None,
            None if retries is None else (retries["kept"], [(f["retry"], attempts(f["refine"])) for f in retries["fits"]]))


_RUNS: dict = {}


def _ran(case: str, arrays):
    """_run(case) on the pinned cycle, once per test process."""
    if case not in _RUNS:
        _RUNS[case] = _run(case, _cycle_fit(arrays))
    return _RUNS[case]


def _assert_within_drift(case: str, ref: str, arrays, sets):
    """This machine's fit of ``case`` against the ``ref`` kind's pins, where bit for bit cannot hold."""
    res, weights, roll = _ran(case, arrays)
    exp = sets[ref][case]
    assert _decisions(res.model.meta["info"]) == _decisions(exp["info"]), f"{case}: the fit decided otherwise than the {ref} pins"
    assert {k: v for k, v in res.model.meta.items() if k != "info"} == exp["meta"]
    if case == "open":
        for k, w in weights.items():
            np.testing.assert_allclose(w, arrays[f"{ref}/{case}/{k}"], rtol=0, atol=DRIFT, err_msg=k)
        np.testing.assert_allclose(roll, arrays[f"{ref}/{case}/rollout"], rtol=0, atol=DRIFT)
        assert res.loss == pytest.approx(exp["loss"], rel=DRIFT)


def test_the_open_fit_is_within_float32_drift_of_the_other_kinds_pins(pins):
    """The check a machine kind without its own set gets, run against the sets of the other kinds."""
    arrays, sets, kind = pins
    others = [k for k in sets if k != kind]
    assert others, "one set of pins only: make another machine kind's (--write on it) to test the drift check"
    for ref in others:
        _assert_within_drift("open", ref, arrays, sets)


@pytest.mark.parametrize("case", [pytest.param(c, marks=pytest.mark.slow) if c != "open" else c for c in CASES])  # "open" in the fast lane
def test_fit_is_pinned(case, pins, tmp_path):
    arrays, sets, kind = pins
    res, weights, roll = _ran(case, arrays)
    info = res.model.meta["info"]
    if kind is None:  # no set for this kind of machine: what float32 drift leaves the same (module docstring)
        _assert_within_drift(case, next(iter(sets)), arrays, sets)
        return
    exp = sets[kind][case]
    for k, w in weights.items():  # exact arrays first: a mismatch says where
        np.testing.assert_array_equal(w, arrays[f"{kind}/{case}/{k}"], err_msg=k)
    assert _sha(weights) == exp["weights_sha256"]
    np.testing.assert_array_equal(roll, arrays[f"{kind}/{case}/rollout"])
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
    kind, expected, sets = numerics(), {}, {}
    if os.path.exists(DATA + ".npz"):  # keep the other machine kinds' sets (made from this same cycle)
        old, sets = _load()
        same = old["cycle/coef"].shape == arrays["cycle/coef"].shape and np.allclose(old["cycle/coef"], arrays["cycle/coef"], rtol=0, atol=1e-9)
        if not same:
            sys.exit("the ellipse demo's cycle changed: every machine kind's pins must be made again; remove the pins first")
        arrays = {k: v for k, v in old.items() if not k.startswith(kind + "/")}  # the stored cycle: the sets share it
        cf = _cycle_fit(arrays)
    for case in CASES:
        res, weights, roll = _run(case, cf)
        arrays.update({f"{kind}/{case}/{k}": w for k, w in weights.items()})
        arrays[f"{kind}/{case}/rollout"] = roll
        try:
            json.dumps(res.model.meta, allow_nan=False)
            saveable = True
        except ValueError:  # a check's median recovery time can be inf, which strict JSON refuses
            saveable = False
        expected[case] = {"weights_sha256": _sha(weights), "rollout_sha256": hashlib.sha256(roll.tobytes()).hexdigest(),
                          "loss": res.loss, "saveable": saveable, "info": _timeless(res.model.meta["info"]),
                          "meta": {k: v for k, v in res.model.meta.items() if k != "info"}}
        print(kind, case, expected[case]["weights_sha256"], f"{res.seconds:.1f} s", file=sys.stderr)
    sets[kind] = expected
    os.makedirs(os.path.dirname(DATA), exist_ok=True)
    np.savez(DATA + ".npz", **arrays)
    with open(DATA + ".json", "w") as f:
        json.dump({"sets": sets}, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit("usage: python -m tests.test_fit_pinned --write")
    _write()
