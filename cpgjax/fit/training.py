"""Training: f1 and f2 fitted jointly on the tube flow, in one jit-compiled loop that the polish
runs too (``TrainProgram``).

f2's input is f1's *output* stepped by the base oscillator, exactly as the CPG
evaluates it, so f1's residual error cannot bend the closed loop.
"""
from __future__ import annotations

import functools
import math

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
    forward = mlp.init(k1, d, d, cfg.width)
    if d > 2 and cfg.fine:  # f1 must resolve strokes that pass close (the hip-knee-ankle walk's spike): units at many scales
        forward = mlp.spread_first_layer(forward, jax.random.fold_in(k1, 7), cfg.fine_init)
    maps = {"forward": forward, "backward": mlp.init(k2, d, d, cfg.width)}
    run = train_program(pr, cfg) if program is None else program
    mp, loss = run(maps, kd, cfg=cfg)
    return mp, float(loss)


def polish_config(cfg: FitConfig) -> FitConfig:
    """The training settings of each half of the polish (cpgjax.fit.polish): half its steps, at its peak learning rate."""
    return cfg._replace(steps=cfg.polish_steps // 2, lr=cfg.polish_lr)


def schedule(cfg: FitConfig) -> jax.Array:
    """The learning rate of each of ``cfg.steps`` steps: a linear warm-up over min(200, steps / 10)
    steps to ``cfg.lr``, then a cosine decay to 1 % of it. Evaluated one step at a time in a compiled
    loop, as a loop that counts its own steps would, so that the rates are the same to the bit."""
    return _schedule(cfg.steps, cfg.lr)


@functools.partial(jax.jit, static_argnums=(0, 1))
def _schedule(steps: int, lr: float):
    sched = optax.warmup_cosine_decay_schedule(0.0, lr, min(200, steps // 10), steps, lr * 0.01)
    return jax.lax.scan(lambda c, t: (c, sched(t)), 0, jnp.arange(steps))[1]


MIN_CHUNK = 100  # the shortest stretch of steps the training loop compiles for (below it, per-call costs show)


def chunk_length(cfg: FitConfig) -> int:
    """Steps per call of the compiled loop: a stretch that both the training's steps and each polish
    half's divide, so that one program runs both (``train_program``); the training's own steps where
    no such stretch is at least MIN_CHUNK long or the fit does not polish."""
    half = cfg.polish_steps // 2
    both = math.gcd(cfg.steps, half) if cfg.polish_above > 0 and half > 0 else 0
    return both if both >= MIN_CHUNK else cfg.steps


class TrainProgram:
    """The jit-compiled training loop, compiled once for a stretch of ``chunk`` steps and called
    once per stretch: ``program(maps, key[, tables][, cfg])`` -> (maps, mean loss of the last 100
    steps) trains ``cfg.steps`` steps (by default the fit's; the polish passes ``polish_config``:
    only the steps, the learning rate and ``fine`` may differ from the program's own) at
    ``schedule(cfg)``, drawing each step's batch from ``jax.random.split(key, steps)``. ``fine`` is an
    argument of the compiled loop (cpgjax.fit.tube.sample), so the fine retry
    (cpgjax.fit.pipeline.fine_retried) trains with the fit's own program, compiling nothing.
    ``tables``: the fit's tube tables with their centre line (c, c', c'') moved elsewhere
    (cpgjax.fit.polish.moved): the centre line is an argument of the compiled loop, the rest of
    the tables its constants.

    Within a stretch, step t trains on its batch while step t + 1's is drawn: the draw does not
    depend on the maps, so XLA runs it beside the gradient (on CPU, on the other core; at 8-D the
    draw is 40 % of a step). The batches are the same as drawing each in its own step; each
    stretch draws one more, not used."""

    def __init__(self, pr: Problem, cfg: FitConfig, chunk: int | None = None):
        self.pr, self.cfg, self.chunk = pr, cfg, chunk or chunk_length(cfg)
        self.adam = optax.scale_by_adam()
        self._stretch = jax.jit(self._run_stretch)
        self._others = {}  # step count -> TrainProgram, for lengths the stretch does not divide

    def _run_stretch(self, mp, st, keys, lrs, centre, fine):
        pr, cfg = self.pr, self.cfg
        tb = pr.tb._replace(**centre)
        draw = lambda k: sample(k, tb, cfg.batch, cfg, pr.base_radius, fine)  # noqa: E731

        def body(carry, xs):
            mp, st, batch = carry
            k_next, lr = xs
            nxt = draw(k_next)
            loss, g = jax.value_and_grad(lambda m: tube_loss(pr, cfg, m, batch))(mp)
            d, st = self.adam.update(g, st, mp)
            u = jax.tree_util.tree_map(lambda x: jnp.array(-1 * lr, x.dtype) * x, d)  # optax.adam's step
            return (optax.apply_updates(mp, u), st, nxt), loss

        ahead = jnp.concatenate([keys[1:], keys[:1]])
        (mp, st, _), losses = jax.lax.scan(body, (mp, st, draw(keys[0])), (ahead, lrs))
        return mp, st, losses

    def __call__(self, mp, key, tables=None, cfg: FitConfig | None = None):
        cfg = self.cfg if cfg is None else cfg
        tb = self.pr.tb if tables is None else tables
        if any(getattr(tb, f) is not getattr(self.pr.tb, f) for f in tb._fields if f not in CENTRE):
            raise ValueError("a TrainProgram trains on its own tube: only the centre line (c, dc, ddc) may move")
        if cfg._replace(steps=self.cfg.steps, lr=self.cfg.lr, fine=self.cfg.fine) != self.cfg:
            raise ValueError("a TrainProgram trains with its own settings: only the steps, the learning rate and fine may differ")
        if cfg.steps % self.chunk:  # a stretch of its own, compiled once per length
            if cfg.steps not in self._others:
                self._others[cfg.steps] = TrainProgram(self.pr, self.cfg, cfg.steps)
            return self._others[cfg.steps](mp, key, tables, cfg)
        keys, lrs = jax.random.split(key, cfg.steps), schedule(cfg)
        centre, fine = {f: getattr(tb, f) for f in CENTRE}, jnp.asarray(bool(cfg.fine))
        st, losses = self.adam.init(mp), []
        for lo in range(0, cfg.steps, self.chunk):
            mp, st, ls = self._stretch(mp, st, keys[lo:lo + self.chunk], lrs[lo:lo + self.chunk], centre, fine)
            losses.append(ls)
        return mp, jnp.mean(jnp.concatenate(losses)[-100:])


CENTRE = ("c", "dc", "ddc")  # the tube tables a TrainProgram takes as arguments


def train_program(pr: Problem, cfg: FitConfig) -> TrainProgram:
    """The training loop for the fit's tube and settings (``TrainProgram``), not yet compiled."""
    return TrainProgram(pr, cfg)
