"""Two-hidden-layer MLPs: the forward map f1, the backward map f2 and the
inverse (hand-eye) model all use this one definition.

``params`` is the plain flax parameter dict ``{"Dense_0": {"kernel", "bias"},
...}``; ``apply(params, x)`` is a pure function of it, written for one input
(callers ``vmap``) but fine on a batch.
"""
from __future__ import annotations

import functools
from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax


class MLP(nn.Module):
    """Dense -> tanh -> Dense -> tanh -> Dense (hidden widths configurable)."""

    hidden: Sequence[int]
    out: int

    @nn.compact
    def __call__(self, x):
        for h in self.hidden:
            x = jnp.tanh(nn.Dense(h)(x))
        return nn.Dense(self.out)(x)


@functools.lru_cache(maxsize=None)
def _init_fn(d_in: int, d_out: int, width: int, depth: int):
    # Compiled once per shape: flax's eager init dispatches ~50 small ops (~0.5 s on 2 cores).
    module = MLP(hidden=(width,) * depth, out=d_out)
    return jax.jit(lambda key: module.init(key, jnp.zeros((d_in,), jnp.float32))["params"])


def init(key, d_in: int, d_out: int, width: int = 64, depth: int = 2):
    """Parameters of an MLP with ``depth`` hidden layers of ``width`` units."""
    return _init_fn(int(d_in), int(d_out), int(width), int(depth))(key)


def spread_first_layer(params, key, finest: float, reach: float = 1.5):
    """The same MLP with its first layer's units at many scales: unit j's input weights times
    ``finest ** (j / (width - 1))`` and its bias drawn uniform in +-``reach`` x |w_j|, so its tanh
    switches over 1 / |w_j| of the input, somewhere within ``reach`` of the origin along w_j.

    At ``init``'s scale every unit switches over about the input's whole range, and Adam from there
    does not find features much finer than that: a map that must tell apart two strokes of a cycle
    2 % of its size apart stays averaged over both (cpgjax.fit.training). Units down to 1 / ``finest``
    of that width give it the resolution; the rest keep the coarse ones. ``finest`` 1: unchanged."""
    if finest <= 1.0:
        return params
    kernel = params["Dense_0"]["kernel"]
    width = kernel.shape[1]
    w = kernel * finest ** (jnp.arange(width) / max(width - 1, 1))
    b = jax.random.uniform(key, (width,), minval=-reach, maxval=reach) * jnp.linalg.norm(w, axis=0)
    return {**params, "Dense_0": {"kernel": w, "bias": b.astype(kernel.dtype)}}


def zeros(d_in: int, d_out: int, width: int = 64, depth: int = 2):
    """An all-zero parameter dict of ``init``'s structure (a stand-in where only shapes matter)."""
    shapes = jax.eval_shape(_init_fn(int(d_in), int(d_out), int(width), int(depth)), jax.random.PRNGKey(0))
    return jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)


def layers(params):
    """[(kernel, bias), ...] in order: the weights a fused kernel reads."""
    names = sorted(params, key=lambda n: int(n.split("_")[-1]))
    return [(params[n]["kernel"], params[n]["bias"]) for n in names]


def apply(params, x):
    """y = W_L tanh(... tanh(W_1 x + b_1) ...) + b_L."""
    ls = layers(params)
    for w, b in ls[:-1]:
        x = jnp.tanh(x @ w + b)
    w, b = ls[-1]
    return x @ w + b


def shape_of(params):
    """(d_in, d_out, width, depth) read back from a parameter dict."""
    ls = layers(params)
    return ls[0][0].shape[0], ls[-1][0].shape[1], ls[0][0].shape[1], len(ls) - 1


def fit_regression(key, x, y, *, width: int = 64, steps: int = 2000, lr: float = 3e-3, batch: int | None = None):
    """Fit ``apply(params, x) ~ y`` by mean squared error, Adam with cosine decay,
    all steps inside one jit-compiled ``lax.scan``. Returns (params, final_loss).

    Inputs and targets are used as given: standardise them first (callers own
    their coordinates).
    """
    x = jnp.asarray(x, jnp.float32)
    y = jnp.asarray(y, jnp.float32)
    k_init, k_data = jax.random.split(key)
    params = init(k_init, x.shape[1], y.shape[1], width)
    params, loss = _fit(params, x, y, k_data, steps=int(steps), lr=float(lr), batch=batch)
    return params, float(loss)


def _fit(params, x, y, key, *, steps, lr, batch):
    tx = optax.adam(optax.cosine_decay_schedule(lr, steps, alpha=0.02))
    n = x.shape[0]
    bsz = n if batch is None or batch >= n else int(batch)

    def loss_fn(p, xb, yb):
        return jnp.mean((apply(p, xb) - yb) ** 2)

    @jax.jit
    def run(params, key):
        def body(carry, k):
            p, s = carry
            if bsz < n:
                idx = jax.random.randint(k, (bsz,), 0, n)
                xb, yb = x[idx], y[idx]
            else:
                xb, yb = x, y
            loss, g = jax.value_and_grad(loss_fn)(p, xb, yb)
            u, s = tx.update(g, s, p)
            return (optax.apply_updates(p, u), s), loss

        (p, _), losses = jax.lax.scan(body, (params, tx.init(params)), jax.random.split(key, steps))
        return p, loss_fn(p, x, y)

    return run(params, key)


def to_numpy(params):
    return jax.tree_util.tree_map(lambda a: np.asarray(a), params)
