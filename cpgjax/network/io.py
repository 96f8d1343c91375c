"""A network's one file: its units' models and its params. Data, checked as strictly as a model file.

File format (``.npz``, format version 1):

- ``meta.json`` (uint8 bytes of UTF-8 JSON): ``format`` = "cpgjax-network", ``version`` = 1,
  ``names`` (one per unit), ``dims``, ``phase`` (each unit's phase method, "angle" or "nearest");
- ``unit<i>/...``: unit i's model file arrays (:func:`cpgjax.model.to_arrays` under that prefix);
- ``network/<field>`` float32: ``weights`` [N, N], ``biases`` [N, N], ``omega`` [N], ``amplitude`` [N],
  ``offset`` [sum D], ``origin`` [N], ``tau``, ``tau_gait``, ``slowest``, ``reset_rate`` [];
- ``entrain/<field>`` float32: ``on``, ``band``, ``gamma``, ``dc`` [], ``gain``, ``lead`` [N].

The units' phase and speed tables are not stored: loading rebuilds them from the models
(:func:`cpgjax.network.units.make_unit`), so they can never disagree with the maps. Writes are
atomic; a malformed file is one line naming what is wrong.
"""
from __future__ import annotations

import json

import jax.numpy as jnp
import numpy as np

from cpgjax import files
from cpgjax import model as model_io
from cpgjax.errors import InputError
from cpgjax.network import gaits
from cpgjax.network import units as un
from cpgjax.network.build import Network
from cpgjax.network.dynamics import Entrain, NetParams

FORMAT = "cpgjax-network"
VERSION = 1
SCALARS = ("tau", "tau_gait", "slowest", "reset_rate")
ENTRAIN_SCALARS = ("on", "band", "gamma", "dc")


def save(path: str, net: Network) -> None:
    """Write the network atomically."""
    p = net.params
    meta = {"format": FORMAT, "version": VERSION, "names": list(net.names), "dims": list(net.dims),
            "phase": [phase_method(u) for u in p.units]}
    arrays = {"meta.json": np.frombuffer(files.strict_json(meta).encode(), np.uint8)}
    for i, m in enumerate(net.models):
        arrays.update(model_io.to_arrays(m, prefix=f"unit{i}/"))
    for k in ("weights", "biases", "omega", "amplitude", "offset", "origin") + SCALARS:
        arrays[f"network/{k}"] = np.asarray(getattr(p, k), np.float32)
    for k in ENTRAIN_SCALARS + ("gain", "lead"):
        arrays[f"entrain/{k}"] = np.asarray(getattr(p.entrain, k), np.float32)
    with files.atomic_open(path, "wb") as f:
        np.savez(f, **arrays)


def units_in(path: str) -> int | None:
    """How many units the network file at ``path`` has, or None where it is not a network file (a model, say).
    Reads only the archive's metadata; a malformed network is reported by :func:`load`."""
    try:
        with np.load(path, allow_pickle=False) as z:
            if "meta.json" not in z.files:
                return None
            meta = json.loads(bytes(z["meta.json"]).decode())
    except Exception:  # noqa: BLE001 - not an archive we can read: not a network; the model reader says why
        return None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        return None
    names = meta.get("names")
    return len(names) if isinstance(names, list) else 0


def phase_method(unit) -> str:
    """How a unit measures its phase: "angle" (f1's, through its table) or "nearest" (its cycle's nearest point)."""
    return "angle" if unit.angle.shape[0] else "nearest"


def _bad(path, what):
    return InputError(f"network file {path!r} {what}; rebuild it with `cpgjax couple`")


def _read(path: str) -> tuple[dict, dict]:
    arrays = files.read_npz(path, "network", "cpgjax couple", refit="rebuild it with `cpgjax couple`")
    try:
        meta = json.loads(bytes(arrays.pop("meta.json")).decode())
    except KeyError:
        raise _bad(path, "is not a cpgjax network (no meta.json)") from None
    except (UnicodeDecodeError, json.JSONDecodeError, TypeError, ValueError):
        raise _bad(path, "has corrupt metadata") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        hint = " (a single model: open it with `cpgjax simulate`, or couple it)" if isinstance(meta, dict) and \
            meta.get("format") == model_io.FORMAT else ""
        raise InputError(f"{path!r} is not a cpgjax network file{hint}")
    if meta.get("version") != VERSION or isinstance(meta.get("version"), bool):
        raise InputError(f"network file {path!r} is in format version {meta.get('version')!r}; this cpgjax reads only "
                         f"version {VERSION}")
    return arrays, meta


def _array(arrays, path, key, shape):
    a = arrays.get(key)
    if a is None:
        raise _bad(path, f"is incomplete (no {key})")
    if a.dtype.kind not in "fiu" or a.shape != shape:
        raise _bad(path, f"has {key} of shape {a.shape} ({a.dtype}), expected a numeric array of shape {shape}")
    if not np.all(np.isfinite(a)):
        raise _bad(path, f"has non-finite values in {key}")
    return a.astype(np.float64)


def _names(meta, path) -> list[str]:
    names = meta.get("names")
    if not isinstance(names, list) or not names or not all(isinstance(s, str) and s for s in names) \
            or len(set(names)) != len(names) or len(names) > 4096:
        raise _bad(path, f"has malformed unit names {names!r}")
    return names


def load(path: str, base_files=None) -> Network:
    """Read a network file (``base_files``: a user's oscillator file per unit fitted on one, or None)."""
    arrays, meta = _read(path)
    names = _names(meta, path)
    n = len(names)
    bases = list(base_files) if base_files is not None else [None] * n
    models = tuple(model_io.from_arrays(arrays, f"unit{i}/", f"{path} unit {i} ({names[i]})", bases[i]) for i in range(n))
    dims = [m.dim for m in models]
    if meta.get("dims") != dims:
        raise _bad(path, f"lists unit dims {meta.get('dims')!r} but its models have {dims}")
    get = lambda k, shape: _array(arrays, path, k, shape)  # noqa: E731
    weights, biases = get("network/weights", (n, n)), get("network/biases", (n, n))
    if np.any(weights < 0):
        raise _bad(path, "has negative coupling weights")
    try:
        gaits.biases(biases, n)  # checked, but kept as stored (a re-wrap of float32 pi would flip its sign)
    except InputError as e:
        raise _bad(path, f"has an unusable bias matrix ({e})") from None
    vec = {k: get(f"network/{k}", (n,)) for k in ("omega", "amplitude", "origin")}
    if np.any(vec["omega"] <= 0) or np.any(vec["amplitude"] <= 0):
        raise _bad(path, "has a non-positive omega or amplitude")
    sc = {k: get(f"network/{k}", ()) for k in SCALARS}
    if not (sc["tau"] > 0 and sc["tau_gait"] > 0 and 0 < sc["slowest"] <= 1 and sc["reset_rate"] >= 0):
        raise _bad(path, f"has out-of-range settings {({k: float(v) for k, v in sc.items()})}")
    ent = {k: get(f"entrain/{k}", ()) for k in ENTRAIN_SCALARS}
    ent.update(gain=get("entrain/gain", (n,)), lead=get("entrain/lead", (n,)))
    if ent["on"] not in (0.0, 1.0) or np.any(ent["gain"] < 0) or not (ent["band"] > 0 and ent["gamma"] >= 0 and ent["dc"] >= 0):
        raise _bad(path, "has out-of-range entrainment settings")
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    methods = meta.get("phase", ["auto"] * n)
    if not isinstance(methods, list) or len(methods) != n or any(m not in ("angle", "nearest", "auto") for m in methods):
        raise _bad(path, f"has malformed phase methods {methods!r}")
    units = tuple(un.make_unit(m, nm, phase=ph) for m, nm, ph in zip(models, names, methods))
    params = NetParams(units=units, weights=f32(weights), biases=f32(biases), offset=f32(get("network/offset", (sum(dims),))),
                       **{k: f32(v) for k, v in vec.items()}, **{k: f32(v) for k, v in sc.items()},
                       entrain=Entrain(**{k: f32(v) for k, v in ent.items()}))
    return Network(params=params, models=models, names=tuple(names))
