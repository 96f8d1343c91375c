"""A small stand-in model for tests, benchmarks and dry runs without a fit:
random-weight maps on a Hopf base and an elliptic demo cycle (one harmonic)."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from cpgjax import oscillators
from cpgjax.cpg import CPGParams
from cpgjax.cycle import Cycle
from cpgjax.maps import mlp
from cpgjax.model import Model


def toy_model(dim: int = 2, period: float = 1.0, *, seed: int = 0, width: int = 16, amplitude: float = 0.5,
              poison: bool = False, blowup: bool = False) -> Model:
    """``poison`` puts a NaN in f1, so the CPG's first step is NaN (stop-path tests). ``blowup``
    keeps every weight finite (a file ``model.load`` accepts) but scales f2's last layer to near
    the float32 maximum, so the first step overflows to a non-finite state."""
    base = oscillators.get("hopf")
    k1, k2 = jax.random.split(jax.random.PRNGKey(seed))
    fwd = mlp.init(k1, dim, dim, width)
    bwd = jax.tree_util.tree_map(lambda a: a * 0.3, mlp.init(k2, dim, dim, width))
    if poison:
        fwd = jax.tree_util.tree_map(lambda a: a, fwd)
        fwd["Dense_0"]["kernel"] = fwd["Dense_0"]["kernel"].at[0, 0].set(jnp.nan)
    if blowup:
        last = sorted(bwd)[-1]
        bwd[last] = {k: v * 0 + 3e38 for k, v in bwd[last].items()}
    ph = np.linspace(0.0, np.pi, dim, endpoint=False)
    coef = np.stack([np.zeros(dim), amplitude * np.cos(ph), amplitude * np.sin(ph)])
    params = CPGParams(forward=fwd, backward=bwd, base_params=base.init(), omega=jnp.float32(2 * np.pi / period),
                       dt_base=jnp.float32(0.05), contraction=jnp.float32(1.0), center=jnp.zeros(dim, jnp.float32),
                       scale=jnp.full(dim, amplitude, jnp.float32), base=base)
    margins = {k: np.zeros(8) for k in ("phase", "inner", "outer")}
    return Model(params=params, cycle=Cycle(coef=coef, period=float(period)), margins=margins,
                 meta={"base": "hopf", "rate": 100.0, "info": {"toy": True}})
