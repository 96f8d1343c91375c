"""One model file: round trip bit for bit, and every way a file can be wrong."""
import json
import zipfile

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpgjax import cpg
from cpgjax import cycle as cyc
from cpgjax import model as model_io
from cpgjax.errors import InputError


def test_round_trip_bit_for_bit(small_model_2d, tmp_path):
    path = str(tmp_path / "m.npz")
    model_io.save(path, small_model_2d)
    loaded = model_io.load(path)
    q0 = jnp.asarray(cyc.sample(small_model_2d.cycle, 4), jnp.float32)
    run = lambda p: np.asarray(jax.jit(jax.vmap(lambda q: cpg.rollout(p, q, 300, 0.01, "euler")))(q0))
    assert np.array_equal(run(small_model_2d.params), run(loaded.params))
    assert loaded.dim == 2 and loaded.period == small_model_2d.period
    assert np.array_equal(loaded.cycle.coef, small_model_2d.cycle.coef)
    assert loaded.meta["base"] == "hopf" and loaded.meta["version"] == model_io.VERSION


def _rewrite_meta(src, dst, **changes):
    with np.load(src) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(bytes(arrays["meta.json"]).decode())
    meta.update(changes)
    arrays["meta.json"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    np.savez(dst, **arrays)


def test_wrong_version(small_model_2d, tmp_path):
    good = str(tmp_path / "m.npz")
    model_io.save(good, small_model_2d)
    bad = str(tmp_path / "v.npz")
    _rewrite_meta(good, bad, version=99)
    with pytest.raises(InputError, match="format version 99"):
        model_io.load(bad)


@pytest.mark.parametrize("kind", ["truncated", "garbage", "not_model", "missing"])
def test_corrupt(small_model_2d, tmp_path, kind):
    path = str(tmp_path / "m.npz")
    if kind == "truncated":
        model_io.save(path, small_model_2d)
        data = open(path, "rb").read()
        open(path, "wb").write(data[: len(data) // 2])
    elif kind == "garbage":
        open(path, "wb").write(b"not a zip file at all")
    elif kind == "not_model":
        np.savez(path, a=np.zeros(3))
    else:
        path = str(tmp_path / "nothing.npz")
    with pytest.raises(InputError) as e:
        model_io.load(path)
    assert "\n" not in str(e.value)


def test_save_is_atomic(small_model_2d, tmp_path, monkeypatch):
    path = tmp_path / "m.npz"
    model_io.save(str(path), small_model_2d)
    before = path.read_bytes()

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(np, "savez", boom)
    with pytest.raises(RuntimeError):
        model_io.save(str(path), small_model_2d)
    assert path.read_bytes() == before  # the old model survives a failed save
    assert [p.name for p in tmp_path.iterdir()] == ["m.npz"]  # no temporary left behind


def test_non_finite_fit_info_saves_as_null(tmp_path):
    """A fit whose check left starts behind records an infinite recovery median: the model still saves
    (strict JSON, null) and loads."""
    from cpgjax.basin.testing import circle_model

    m = circle_model(2, width=16)
    m = m._replace(meta={**m.meta, "info": {"check": {"median": float("inf"), "recovered": 0.46, "gap": float("nan")}}})
    model_io.save(str(tmp_path / "m.npz"), m)
    back = model_io.load(str(tmp_path / "m.npz"))
    assert back.meta["info"]["check"] == {"median": None, "recovered": 0.46, "gap": None}
