"""The fused sweep as a native CPU kernel (``rollout.cc``), called through XLA's FFI.

XLA:CPU runs each hidden layer as a library GEMM and then its bias and tanh as
a separate elementwise pass over the whole tile; the kernel instead keeps a
block of starts (48 with AVX-512, 16 with AVX2) in vector registers and L1 for the whole sweep and applies
bias and tanh to each register block of a layer's output before storing it
(one pass, no round trip through L2). Same step, same checkpoints, float32.

The source is compiled on first use for this host (``-O3 -march=native``) with
the system C++ compiler (``$CXX``, else ``g++``/``c++``) into a cache
(``$CPGJAX_CACHE_DIR``, else ``$XDG_CACHE_HOME/cpgjax``, else ``~/.cache/cpgjax``),
keyed by the source, the compiler flags, JAX's FFI headers and the host's CPU
flags; the library is written to a temporary name and renamed into place, so a
crash or a concurrent first use never leaves a half-written one. Where no
compiler is found, ``available()`` is False and sweeps use the pure-JAX path.
"""
from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import shutil
import subprocess
import threading
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from cpgjax import files, oscillators
from cpgjax.basin import fused
from cpgjax.errors import InputError
from cpgjax.maps import mlp

SOURCE = Path(__file__).with_name("rollout.cc")
TARGET = "cpgjax_basin_rollout"
FLAGS = ("-O3", "-march=native", "-std=c++17", "-fPIC", "-shared", "-w")
MAX_D = 8  # rollout.cc's largest state dimension
MAX_W = 256
JB = 8  # hidden widths must be a multiple of rollout.cc's register block
MAX_L = 8
# The built-ins whose planar field rollout.cc carries a C twin of (its `base` switch); params as their flat scalars.
BASES = {"hopf": 0, "vanderpol": 1}
METHODS = {"euler": 0, "rk4": 1}


def cache_dir() -> Path:
    if os.environ.get("CPGJAX_CACHE_DIR"):
        return Path(os.environ["CPGJAX_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "cpgjax"


def _compiler() -> str | None:
    for c in (os.environ.get("CXX"), "g++", "c++", "clang++"):
        if c and shutil.which(c):
            return c
    return None


def _cpu_flags() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("flags"):
                    return line
    except OSError:  # pragma: no cover - not Linux
        pass
    return ""


class _CompileError(Exception):
    """The compiler's last line of complaint."""


@functools.lru_cache(maxsize=1)
def build() -> tuple[str | None, str]:
    """(path of the compiled library or None, why not)."""
    cxx = _compiler()
    if cxx is None:
        return None, "no C++ compiler found (set CXX, or install g++)"
    inc = jax.ffi.include_dir()
    key = hashlib.sha256()
    for part in (SOURCE.read_bytes(), " ".join(FLAGS).encode(), cxx.encode(), jax.__version__.encode(),
                 _cpu_flags().encode()):
        key.update(part)
    out = cache_dir() / f"rollout-{key.hexdigest()[:16]}.so"
    if out.exists():
        return str(out), ""
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        with files.atomic_path(str(out)) as tmp:  # a crash or a concurrent first use never leaves half a library
            r = subprocess.run([cxx, *FLAGS, f"-I{inc}", "-o", tmp, str(SOURCE)], capture_output=True, text=True)
            if r.returncode != 0:
                raise _CompileError((r.stderr.strip().splitlines() or ["no message"])[-1])
    except _CompileError as e:
        return None, f"compiling the native kernel failed: {e}"
    except (OSError, InputError) as e:
        return None, f"cannot write the kernel cache {out.parent}: {getattr(e, 'strerror', None) or e}"
    return str(out), ""


_LOCK = threading.Lock()  # a fit warms its sweep up in a thread while another may sweep


@functools.lru_cache(maxsize=1)
def _registered_once() -> tuple[bool, str]:
    path, why = build()
    if path is None:
        return False, why
    try:
        lib = ctypes.CDLL(path)
        jax.ffi.register_ffi_target(TARGET, jax.ffi.pycapsule(lib.CpgjaxRollout), platform="cpu")
    except (OSError, AttributeError, RuntimeError) as e:  # e.g. a cached build this host cannot load
        return False, f"cannot load the native kernel {path}: {str(e).splitlines()[0]} (delete it to rebuild)"
    return True, ""


def _registered() -> tuple[bool, str]:
    with _LOCK:
        return _registered_once()


def available() -> bool:
    """Whether the kernel is built (or can be) and registered with XLA."""
    return _registered()[0]


def unavailable_reason() -> str:
    return _registered()[1]


def supports(params) -> bool:
    """A known base, tanh MLPs with one hidden width (a multiple of 8, at most 256), D <= 8."""
    if oscillators.builtin_name(params.base) not in BASES or not (2 <= params.center.shape[-1] <= MAX_D):
        return False
    widths, depth = set(), 0
    for m in (params.forward, params.backward):
        ls = mlp.layers(m)
        widths |= {int(w.shape[1]) for w, _ in ls[:-1]}
        depth = max(depth, len(ls) - 2)
    (w, *rest) = sorted(widths)
    return not rest and w % JB == 0 and JB <= w <= MAX_W and depth <= MAX_L


def pack(params, poly, tol, dt):
    """The flat float32 parameters rollout.cc reads, and its static shape attributes."""
    fw = fused.fold(params, dt)
    parts, depth = [], []
    for layers in (fw.f1, fw.f2):
        (w0, b0), *hid, (wl, bl) = layers
        parts += [w0.ravel(), b0]
        for w, b in hid:
            parts += [w.ravel(), b]
        parts += [wl.ravel(), bl]
        depth.append(len(hid))
    base_id = BASES[params.base.name]
    base_scal = oscillators.flat_planar(params.base, params.base_params)[1]
    scal = [fw.dt_base, fw.contraction, *base_scal, tol * tol]
    parts += [jnp.stack([jnp.asarray(s, jnp.float32) for s in scal]), poly.a.ravel(), poly.ab.ravel(), poly.inv_len2]
    flat_pack = jnp.concatenate([jnp.asarray(p, jnp.float32).ravel() for p in parts])
    d = int(params.center.shape[-1])
    width = int(fw.f1[0][0].shape[1])
    attrs = dict(d=d, w=width, l1=depth[0], l2=depth[1], base=base_id, n_base=len(base_scal),
                 m=int(poly.a.shape[0]))
    return flat_pack, attrs


def host_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def chunk_fn(method: str, plan, threads: int = 1):
    """(params, poly, tol, dt, q0 [B, D]) -> (q, far, dist, phase), one kernel call per device chunk
    on ``threads`` host threads (the engine gives each CPU device its share of the cores)."""

    def run(params, poly, tol, dt, q0):
        ok, why = _registered()
        if not ok:
            raise RuntimeError(why)
        flat_pack, attrs = pack(params, poly, tol, dt)
        b, d = q0.shape
        call = jax.ffi.ffi_call(TARGET, (jax.ShapeDtypeStruct((b, d), jnp.float32),
                                         jax.ShapeDtypeStruct((b,), jnp.int32)))
        q, far = call(flat_pack, q0.astype(jnp.float32), method=np.int64(METHODS[method]),
                      n_ckpt=np.int64(plan.n_ckpt), every=np.int64(plan.every), threads=np.int64(threads),
                      **{k: np.int64(v) for k, v in attrs.items()})
        return fused.finish(poly, q, far)

    return run
