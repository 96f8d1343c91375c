"""A trained CPG and its one model file.

File format (``.npz``, format version 1): a NumPy zip archive holding

- ``meta.json``  (uint8 bytes of UTF-8 JSON): ``format`` = "cpgjax-model",
  ``version`` = 1, ``base`` (oscillator spec, e.g. "hopf"), ``base_params``
  (dict), ``dim``, ``period`` (seconds), ``rate`` (Hz of the demo) and ``info``
  (fit settings and statistics);
- ``params/<field>`` float32 arrays: ``omega``, ``dt_base``, ``contraction``,
  ``center`` [D], ``scale`` [D];
- ``forward/<layer>/<kernel|bias>`` and ``backward/<layer>/<kernel|bias>``:
  float32 weights of f1 and f2;
- ``cycle/coef`` float64 [2K+1, D]: the demo cycle's Fourier coefficients
  (demo units), the reference every check is measured against;
- ``margins/phase``, ``margins/inner``, ``margins/outer``: the band's
  half-widths (normalised units) along the cycle;
- ``demo/coef`` float64 [2K'+1, D], only where the fit rounded a sharp turn
  (:mod:`cpgjax.rounding`): the demo's own loop before the rounding, which
  the orbital errors are measured against (``cycle/coef`` is then the
  rounded cycle the CPG learned; ``meta.info.rounding`` says where and how much).

Writes are atomic (temporary file, then rename), so a failed save never
leaves a half-written model. A model is data: ``base`` is a built-in's name
or a user's oscillator stored by content (name, source, SHA-256), and
loading runs that source only where the user trusts it
(:func:`cpgjax.oscillators.from_spec`). Loading checks every array's shape
and finiteness, so a malformed file is one line, not a traceback. Loading restores the float32 weights exactly,
so a loaded model reproduces rollouts bit for bit.
"""
from __future__ import annotations

import json
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from cpgjax import files, oscillators
from cpgjax.cpg import CPGParams
from cpgjax.cycle import Cycle
from cpgjax.errors import InputError

FORMAT = "cpgjax-model"
VERSION = 1


class Model(NamedTuple):
    params: CPGParams  # the CPG pytree
    cycle: Cycle  # demo cycle (demo units) and its period in seconds
    margins: dict  # {"phase": [M], "inner": [M], "outer": [M]} band half-widths, normalised units
    meta: dict  # base spec, rate and fit info (JSON-able)
    demo_coef: np.ndarray | None = None  # the demo's loop before a rounding (demo units); None: the cycle is the demo's own

    @property
    def dim(self) -> int:
        return int(self.params.center.shape[0])

    @property
    def period(self) -> float:
        return float(self.cycle.period)

    @property
    def base_name(self) -> str:
        """The base oscillator's name (a user's oscillator is stored by content: see :mod:`cpgjax.oscillators`)."""
        return self.params.base.name


def _flat(prefix, tree, out):
    for k, v in tree.items():
        if isinstance(v, dict):
            _flat(f"{prefix}/{k}", v, out)
        else:
            out[f"{prefix}/{k}"] = np.asarray(v)


def _unflat(arrays, prefix):
    tree: dict = {}
    for k, v in arrays.items():
        if not k.startswith(prefix + "/"):
            continue
        parts = k[len(prefix) + 1 :].split("/")
        node = tree
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = jnp.asarray(v)
    return tree


def to_arrays(model: Model, prefix: str = "") -> dict[str, np.ndarray]:
    """The model file's arrays, ``meta.json`` included, each key under ``prefix`` (e.g. ``"unit0/"``):
    what :func:`save` writes, for embedding a model in another archive (:func:`from_arrays` reads it back)."""
    p = model.params
    meta = dict(model.meta)
    meta.update(format=FORMAT, version=VERSION, dim=model.dim, period=model.period,
                base_params={k: float(v) for k, v in p.base_params._asdict().items()})
    arrays: dict[str, np.ndarray] = {"meta.json": np.frombuffer(files.strict_json(meta).encode(), np.uint8)}
    for name in ("omega", "dt_base", "contraction", "center", "scale"):
        arrays[f"params/{name}"] = np.asarray(getattr(p, name), np.float32)
    _flat("forward", p.forward, arrays)
    _flat("backward", p.backward, arrays)
    arrays["cycle/coef"] = np.asarray(model.cycle.coef, np.float64)
    if model.demo_coef is not None:
        arrays["demo/coef"] = np.asarray(model.demo_coef, np.float64)
    for k in ("phase", "inner", "outer"):
        arrays[f"margins/{k}"] = np.asarray(model.margins[k], np.float64)
    return {prefix + k: v for k, v in arrays.items()}


def save(path: str, model: Model) -> None:
    """Write the model atomically (see :mod:`cpgjax.files`); its metadata as strict JSON (inf/nan -> null)."""
    arrays = to_arrays(model)
    with files.atomic_open(path, "wb") as f:
        np.savez(f, **arrays)


def _bad(path, what):
    return InputError(f"model file {path!r} {what}; refit it with `cpgjax fit`")


def _read(path: str) -> tuple[dict, dict]:
    """The archive's arrays and its parsed metadata, or one line saying why they are not a model."""
    hint = " (a .npy array, not a model)" if path.lower().endswith(".npy") else ""
    arrays = files.read_npz(path, "model", "cpgjax fit", hint, refit="refit it with `cpgjax fit`")
    return _parse(arrays, path)


def _parse(arrays: dict, path: str) -> tuple[dict, dict]:
    """The arrays without ``meta.json``, and that metadata parsed and checked."""
    if "meta.json" not in arrays:
        raise _bad(path, "is not a cpgjax model (no meta.json)")
    try:
        meta = json.loads(bytes(arrays.pop("meta.json")).decode())
    except (UnicodeDecodeError, json.JSONDecodeError, TypeError, ValueError):
        raise _bad(path, "has corrupt metadata") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise _bad(path, "is not a cpgjax model (its metadata is not a cpgjax-model record)")
    version = meta.get("version")
    if version != VERSION or isinstance(version, bool):
        if str(version) == str(VERSION):
            raise _bad(path, f"has a malformed version field ({version!r}, not the number {VERSION}): cpgjax did not write it")
        raise InputError(f"model file {path!r} is in format version {meta.get('version')!r}, but this cpgjax reads only "
                         f"version {VERSION}; refit it with this version of cpgjax")
    return arrays, meta


def _array(arrays, path, key, shape=None, ndim=None):
    if key not in arrays:
        raise _bad(path, f"is incomplete (no {key})")
    a = arrays[key]
    if a.dtype.kind not in "fiu" or (ndim is not None and a.ndim != ndim) or (shape is not None and a.shape != shape):
        want = f"shape {shape}" if shape is not None else f"{ndim}-D"
        raise _bad(path, f"has {key} of shape {a.shape} ({a.dtype}), expected a numeric array of {want}")
    if not np.all(np.isfinite(a)):
        raise _bad(path, f"has non-finite values in {key}")
    return a


def _maps(arrays, path, prefix, d):
    tree = _unflat(arrays, prefix)
    names = sorted(tree)
    if not names or any(not n.startswith("Dense_") or not n[6:].isdigit() or set(tree[n]) != {"kernel", "bias"} for n in names):
        raise _bad(path, f"has a malformed {prefix} map (layers {names})")
    ordered = sorted(names, key=lambda n: int(n[6:]))
    width_in = d
    for i, n in enumerate(ordered):
        k, b = _array(arrays, path, f"{prefix}/{n}/kernel", ndim=2), _array(arrays, path, f"{prefix}/{n}/bias", ndim=1)
        out = d if i == len(ordered) - 1 else k.shape[1]
        if k.shape != (width_in, out) or b.shape != (out,):
            raise _bad(path, f"has {prefix}/{n} of shapes {k.shape}/{b.shape}, which do not chain from {d}-D to {d}-D")
        width_in = out
    return tree


def load(path: str, base_file: str | None = None) -> Model:
    """Read a model file. Never runs code but a built-in or a trusted base oscillator (see :mod:`cpgjax.oscillators`).

    ``base_file``: the user's oscillator file, for a model fitted on one (checked against the stored hash).
    """
    return _build(*_read(path), path, base_file)


def from_arrays(arrays: dict, prefix: str = "", where: str = "model", base_file: str | None = None) -> Model:
    """The model whose :func:`to_arrays` arrays are the keys of ``arrays`` under ``prefix``, checked as
    :func:`load` checks a file; a malformed one is one line naming ``where`` (e.g. "net.npz unit 2")."""
    mine = {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}
    return _build(*_parse(mine, where), where, base_file)


def _build(arrays: dict, meta: dict, path: str, base_file: str | None) -> Model:
    d = meta.get("dim")
    if not isinstance(d, int) or isinstance(d, bool) or not 2 <= d <= 4096:
        raise _bad(path, f"has dim {d!r}, not a whole number >= 2")
    period = meta.get("period")
    if isinstance(period, bool) or not isinstance(period, (int, float)) or not (np.isfinite(period) and period > 0):
        raise _bad(path, f"has period {period!r}, not a positive number of seconds")
    osc = oscillators.from_spec(meta.get("base"), base_file, where=f"model file {path!r}")
    bp = meta.get("base_params", {})
    fields = osc.init()._fields if hasattr(osc.init(), "_fields") else ()
    if not isinstance(bp, dict) or any(k not in fields for k in bp) or \
            any(isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) for v in bp.values()):
        raise _bad(path, f"has base_params {bp!r} that the {osc.name!r} oscillator does not take (it takes {', '.join(fields) or 'none'})")
    scalars = {k: jnp.asarray(_array(arrays, path, f"params/{k}", shape=())) for k in ("omega", "dt_base", "contraction")}
    vectors = {k: jnp.asarray(_array(arrays, path, f"params/{k}", shape=(d,))) for k in ("center", "scale")}
    if not (float(scalars["omega"]) > 0 and float(scalars["dt_base"]) > 0 and np.all(np.asarray(vectors["scale"]) > 0)):
        raise _bad(path, "has a non-positive omega, dt_base or scale")
    coef = _array(arrays, path, "cycle/coef", ndim=2)
    if coef.shape[1] != d or coef.shape[0] % 2 != 1:
        raise _bad(path, f"has cycle/coef of shape {coef.shape}, expected [2K+1, {d}]")
    demo = _array(arrays, path, "demo/coef", ndim=2) if "demo/coef" in arrays else None
    if demo is not None and (demo.shape[1] != d or demo.shape[0] % 2 != 1):
        raise _bad(path, f"has demo/coef of shape {demo.shape}, expected [2K+1, {d}]")
    margins = {k: _array(arrays, path, f"margins/{k}", ndim=1) for k in ("phase", "inner", "outer")}
    if len({m.shape for m in margins.values()}) != 1:
        raise _bad(path, "has margins of different lengths")
    params = CPGParams(
        forward=_maps(arrays, path, "forward", d), backward=_maps(arrays, path, "backward", d),
        base_params=osc.init(**bp), base=osc, **scalars, **vectors,
    )
    if not isinstance(meta.setdefault("info", {}), dict):
        raise _bad(path, "has malformed fit information (meta.info is not a record)")
    return Model(params=params, cycle=Cycle(coef=coef, period=float(period)), margins=margins, meta=meta, demo_coef=demo)
