"""Which fused rollout runs a sweep's chunks: the one dispatcher over the three backends.

- ``xla``: the pure-JAX fused loop (``basin.fused``), anywhere;
- ``native``: the C++ CPU kernel through XLA's FFI (``basin.native``);
- ``pallas``: the GPU kernel (``basin.kernels``), its outputs finished by the XLA path.

It lives apart from the backends so each of them imports only what it builds on
(native and kernels reuse ``fused``'s folding), never the dispatcher.
"""
from __future__ import annotations

import jax

from cpgjax.basin import fused, kernels, native


def pallas_available() -> bool:
    try:
        from jax.experimental import pallas  # noqa: F401 - a probe: some JAX builds lack Pallas
    except Exception:  # pragma: no cover - depends on the install
        return False
    return True


def pick(backend: str, method: str) -> str:
    """'auto'/'fused' -> 'pallas' on GPU, 'native' on CPU (the engine falls back to 'xla'
    where that kernel cannot run); explicit names pass through."""
    if backend in ("xla", "pallas", "native"):
        return backend
    platform = jax.devices()[0].platform
    if platform == "gpu":
        return "pallas" if pallas_available() else "xla"
    return "native" if platform == "cpu" else "xla"


def chunk_fn(backend: str, method: str, plan, **options):
    if backend == "xla":
        return fused.xla_chunk(method, plan, **options)
    if backend == "native":
        return native.chunk_fn(method, plan, **options)
    if backend == "pallas":
        inner = kernels.chunk_fn(method, plan, **options)

        def run(params, poly, tol, dt, q0):
            q, far = inner(params, poly, tol, dt, q0)
            return fused.finish(poly, q, far)

        return run
    raise ValueError(f"unknown fused backend {backend!r}")
