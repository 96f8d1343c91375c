"""Training: f1 and f2 fitted jointly on the tube flow, in one jit-compiled loop.

f2's input is f1's *output* stepped by the base oscillator, exactly as the CPG
evaluates it, so f1's residual error cannot bend the closed loop.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from cpgjax.cpg import base_step
from cpgjax.fit.config import FitConfig
from cpgjax.fit.tube import Problem, sample
from cpgjax.maps import mlp


def _through_maps(pr: Problem, mp, x):
    """(p = f1(x), v = f2(p stepped in B)) for x [N, D]: the CPG's evaluation, in phase time."""
    p = mlp.apply(mp["forward"], x)
    return p, mlp.apply(mp["backward"], jax.vmap(lambda pi: base_step(pr.proto, pi))(p))


def batch_velocity(pr: Problem, mp, x):
    """dx/dphase [N, D] at x [N, D]: f2(f1(x) stepped in B), as the CPG evaluates it."""
    return _through_maps(pr, mp, x)[1]


def tube_loss(pr: Problem, cfg: FitConfig, mp, batch):
    """Open-loop loss: |v - v_t|^2 / v_scale + forward_weight |p - p_t|^2 / base_radius^2."""
    x, p_t, v_t = batch
    p, v = _through_maps(pr, mp, x)
    lf = jnp.mean(jnp.sum((p - p_t) ** 2, 1)) / pr.base_radius**2
    lb = jnp.mean(jnp.sum((v - v_t) ** 2, 1)) / pr.v_scale
    return lb + cfg.forward_weight * lf


def train(key, pr: Problem, cfg: FitConfig, program=None):
    """Jointly fit f1 and f2 on the tube flow. Returns (maps {"forward", "backward"}, final loss).
    ``program``: ``train_program(pr, cfg)``'s result, to train again without compiling again."""
    d = pr.tb.c.shape[1]
    k1, k2, kd = jax.random.split(key, 3)
    maps = {"forward": mlp.init(k1, d, d, cfg.width), "backward": mlp.init(k2, d, d, cfg.width)}
    run = train_program(pr, cfg) if program is None else program
    mp, loss = run(maps, kd)
    return mp, float(loss)


def polish_config(cfg: FitConfig) -> FitConfig:
    """The training settings of each half of the polish (cpgjax.fit.polish): half its steps, at its peak learning rate."""
    return cfg._replace(steps=cfg.polish_steps // 2, lr=cfg.polish_lr)


def train_program(pr: Problem, cfg: FitConfig):
    """The jit-compiled training loop: (initial maps, key[, tables]) -> (maps, mean loss of the last
    100 steps). ``tables``: the tube tables to draw from in place of ``pr.tb`` (an argument, so one
    compiled program trains on tubes moved elsewhere: cpgjax.fit.polish)."""
    tx = optax.adam(optax.warmup_cosine_decay_schedule(0.0, cfg.lr, min(200, cfg.steps // 10), cfg.steps, cfg.lr * 0.01))

    @jax.jit
    def run(mp, key, tables=None):
        tb = pr.tb if tables is None else tables

        def body(carry, k):
            mp, st = carry
            batch = sample(k, tb, cfg.batch, cfg, pr.base_radius)
            loss, g = jax.value_and_grad(lambda m: tube_loss(pr, cfg, m, batch))(mp)
            u, st = tx.update(g, st, mp)
            return (optax.apply_updates(mp, u), st), loss

        (mp, _), losses = jax.lax.scan(body, (mp, tx.init(mp)), jax.random.split(key, cfg.steps))
        return mp, jnp.mean(losses[-100:])

    return run
