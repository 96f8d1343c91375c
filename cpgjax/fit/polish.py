"""Polish: a fit that passes its check but whose cycle is still off the demo's trains on, the
second half of it against the tube moved by the learned cycle's offset (iterative learning control).

A fit that passes its check can still settle on a cycle off the demo's by more than the target
(``cfg.polish_above``, 0.5 % of the size, orbital nRMSE): the 8-D Laikago hip/knee loop ends its
3000 steps 0.69 % off, the error spread along the whole cycle, not at a turn. Training on at the
same tube barely moves it (1000 more steps: 0.67 %; 3000: 0.46 / 0.58 / 0.72 % at seeds 0-2): what
is left is the maps' systematic error, the same maps on the same tube settling on the same offset.
So the polish trains ``cfg.polish_steps`` more steps from the maps in two halves, each with a
fresh Adam at ``cfg.polish_lr`` (warm-up, then cosine decay, as the training's):

1. at the same tube, what training longer gives (the whole gain of a fit that is merely short of
   steps: the tests' 16-unit ellipse, 0.53 -> 0.24 %);
2. against the offset the learned cycle then has: the offset o(phi) from the tube's centre c(phi)
   to that cycle, its normal part (the tangential part is phase, not shape) low-passed to the
   cycle's own harmonics, and the tube's centre line moved to c - o (c' - o', c'' - o'' with it;
   the normal frame and the half-widths stay). Where the maps' error is the same on the moved
   tube, the learned cycle lands on c.

The result is checked on the same displaced starts and kept only where it passes and its cycle
came closer to the demo's; where it does not, the first half's maps alone are checked and kept on the
same terms. The moved tube can leave some of the check's starts, which sit 2-5 % off the demo's cycle,
outside its training zone: the peer suite's noise draw of the 8-D Laikago loop (0.86 % after a retry)
came to 0.43 % after both halves but left starts behind, and its first half alone gives 0.60 % (all
1000 steps at the same tube: 0.55 %). Laikago8d at seeds 0 / 1 / 2: 0.69 / 0.92 / 0.75 %
open-loop; 1000 steps at the same tube 0.67 / 0.61 / 0.72 %; 1000 against the offset from the
start 0.42 / 0.57 / 0.48 % (16-unit ellipse: 0.35 %); these two halves 0.43 / 0.40 / 0.48 % (ellipse
0.17 %). Another 1000 steps against the offset after that: 0.44 / 0.41 / 0.50 %.

The check passes only where the learned cycle is within 2 % of the size of the demo's
(``acceptance.CHECK_GAP``), so the offsets are small against the tube's widths. A cycle that cuts a
sharp tip by more (the hip-knee-ankle walk's first training, 9.5 % off) fails its check and is
refined on the closed loop instead: its tube moved by that offset, its next training stalled
(94 -> 8.5 % of the starts back). That refined fit (0.60 %) is not polished: any open-loop step
from it (200 at 1e-3) cuts the tip again.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cpgjax import cycle as cyc
from cpgjax import orbit
from cpgjax.errors import InputError
from cpgjax.fit.acceptance import checked, shape_error
from cpgjax.fit.build import Fitted, rescaled
from cpgjax.fit.config import FitConfig
from cpgjax.fit.training import polish_config, train_program
from cpgjax.fit.tube import Tables

WINDOW = 8  # the learned cycle's point nearest c(phi) is looked for within 1 / WINDOW of the period of phi


class PolishRecord(NamedTuple):
    """Where a fit trained on, as meta["info"]["polish"] stores it."""

    steps: int  # the extra Adam steps, both halves
    nrmse_before: float  # orbital nRMSE of the checked fit, fraction of the size
    nrmse_after: float | None  # the same for the kept maps, or where none were kept both halves' (None: no periodic orbit)
    check: dict | None  # their check (acceptance.CheckRecord); None where they had no orbit
    kept: bool  # whether the polished maps replaced the fit's
    nrmse_half: float | None = None  # orbital nRMSE after the first half (at the same tube)
    offset: float | None = None  # RMS of the offset the second half trained against, fraction of the size
    halves: int = 0  # the kept maps': 2 (both), 1 (the first alone, where both missed the check or came no closer), 0 (none)


def learned_offset(tb: Tables, learned: np.ndarray) -> np.ndarray:
    """The normal part of the offset [M, D] from each table point c(phi) to the learned cycle [n, D]
    (normalised units; row j at time phase 2 pi j / n, row 0 nearest the demo's phase 0): its nearest
    sample within 1 / WINDOW of the period of phi, projected on the normal frame at phi."""
    c, frame = np.asarray(tb.c, np.float64), np.asarray(tb.frame, np.float64)
    lc = np.asarray(learned, np.float64)
    m, n = len(c), len(lc)
    half = n // (2 * WINDOW)
    rows = (np.round(np.arange(m) * n / m).astype(int)[:, None] + np.arange(-half, half + 1)[None]) % n  # [M, W]
    d2 = np.sum((lc[rows] - c[:, None]) ** 2, axis=2)
    e = lc[rows[np.arange(m), np.argmin(d2, axis=1)]] - c
    return np.einsum("mdk,mk->md", frame, np.einsum("mdk,md->mk", frame, e))


def moved(tb: Tables, offset: np.ndarray, harmonics: int) -> Tables:
    """The tube with its centre line moved by -offset [M, D] low-passed to ``harmonics`` (c, c' and c''
    alike; frame and half-widths kept)."""
    m = len(offset)
    spec = np.fft.rfft(offset, axis=0)
    spec[harmonics + 1:] = 0.0
    k = 1j * np.arange(spec.shape[0])[:, None]
    shift = [np.fft.irfft(spec * k**order, n=m, axis=0).astype(np.float32) for order in range(3)]
    return tb._replace(c=tb.c - jnp.asarray(shift[0]), dc=tb.dc - jnp.asarray(shift[1]), ddc=tb.ddc - jnp.asarray(shift[2]))


def _model(setup, maps, name: str):
    """(the time-scaled CPG with ``maps``, its period before scaling). Raises InputError where the maps
    diverged or give no periodic orbit."""
    if not all(np.all(np.isfinite(np.asarray(a))) for a in jax.tree_util.tree_leaves(maps)):
        raise InputError(f"{name}: polish diverged")
    return rescaled(setup.make_model(maps, 2 * np.pi / setup.cycle.period, {}), name)


def polished(fitted: Fitted, key, setup, cfg: FitConfig, name: str, program=None) -> tuple[Fitted, PolishRecord | None]:
    """``fitted`` trained ``cfg.polish_steps`` more steps in two halves (module docstring) and checked
    again, where it passed its check open-loop with its cycle over cfg.polish_above off. ``key``: the
    key its training drew from (the check's starts are the same). ``program``: the fit's training
    program (``train_program(setup.problem, cfg)``), which runs each half with ``polish_config(cfg)``
    without compiling again. Returns (the better fit, the record; None where it did not train on)."""
    if not (cfg.polish_above > 0 and cfg.polish_steps > 1 and fitted.refine is None and fitted.check is not None
            and fitted.check.passes()):
        return fitted, None
    before = shape_error(fitted.model, fitted.learned)
    if before <= cfg.polish_above:
        return fitted, None
    pr = setup.problem
    run = train_program(pr, cfg) if program is None else program
    half_cfg = polish_config(cfg)
    steps = 2 * (cfg.polish_steps // 2)
    try:
        maps, loss = run(fitted.maps, jax.random.fold_in(key, 4), pr.tb, half_cfg)
        model, t_learned = _model(setup, maps, name)
    except InputError:
        return fitted, PolishRecord(steps, before, None, None, False)
    first = Fitted(model, maps, float(loss), t_learned)  # half 1 alone: the fallback
    learned = orbit.learned_cycle(orbit.normalised(model)).points  # [512, D], normalised units
    half = shape_error(model, learned)
    shift = learned_offset(pr.tb, learned)
    offset = float(np.sqrt(np.mean(np.sum(shift**2, 1))) / pr.size)
    cands = []
    try:
        maps, loss = run(maps, jax.random.fold_in(key, 5), moved(pr.tb, shift, cyc.n_harmonics(setup.cycle.coef)), half_cfg)
        model, t_learned = _model(setup, maps, name)
        cands.append((2, Fitted(model, maps, float(loss), t_learned)))
    except InputError:
        pass
    cands.append((1, first))
    record = None
    for halves, cand in cands:
        cand = checked(cand, pr, cfg, jax.random.fold_in(key, 1))
        after = shape_error(cand.model, cand.learned)
        keep = cand.check.passes() and after < before
        if record is None or keep:
            record = PolishRecord(steps, before, after, cand.check._asdict(), bool(keep), half, offset, halves if keep else 0)
        if keep:
            return cand, record
    return fitted, record
