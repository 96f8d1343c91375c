"""The imitator's inverse models (seed, Section III-B): per arm, learned
from babbling along its palm's visual path; together, they map the mentor's
visual loop to the motor loop the CPG is fitted on; saved and loaded as .npz."""
from __future__ import annotations

import os
from typing import NamedTuple

import numpy as np

from cpgjax import cycle as cyc
from cpgjax import files
from cpgjax.errors import InputError
from cpgjax.imitation import babbling as bab
from cpgjax.imitation import progress


class ArmRun(NamedTuple):
    """One arm's babbling and the inverse model chosen from it."""

    log: bab.BabbleLog
    finished: np.ndarray  # puppets that swept the path
    chosen: int  # the puppet whose inverse model reprojects best
    errors: dict  # puppet -> reprojection error along the path [P], px
    inverse: bab.InverseModel


def learn_arm(key, env, visual, babble: bab.BabbleConfig, candidates: int, width: int, steps: int,
              name: str | None = None, show_progress: bool = True) -> ArmRun:
    """Babble along the palm's visual path [M, 2] on ``env`` (that arm's
    servos active, its marker observed) and train the inverse models (MLP
    ``width`` wide, ``steps`` steps) of the ``candidates`` fastest finished
    trails; the best reprojection wins."""
    arm = f", {name} arm" if name else ""
    with progress.step(f"babbling{arm} ({babble.batch} puppets x {babble.trials} trials, MJX)", show_progress):
        log = bab.babble(key, env, visual, babble)
    finished = np.flatnonzero(log.done)
    if len(finished) == 0:
        raise InputError(f"babbling{f' of the {name} arm' if name else ''} swept the path from none of {babble.batch} random starts "
                         f"within {babble.trials} trials: raise --babble-trials or --babble-batch")
    cand = finished[np.argsort(log.trials_used[finished], kind="stable")][: max(1, candidates)]
    bar = progress.bar(f"inverse model{arm} (fit + reprojection)", len(cand), show_progress)
    models, errors = {}, {}
    for b in cand:
        inv = bab.fit_inverse(log, puppet_index=int(b), width=width, steps=steps)
        errors[int(b)] = np.linalg.norm(bab.reprojection(env, inv, log.path, log.config.settle_frames) - log.path, axis=1)
        models[int(b)] = inv
        bar.update(1)
    bar.close()
    chosen = min(errors, key=lambda b: errors[b].mean())
    return ArmRun(log, finished, chosen, errors, models[chosen])


def motor_loop(visual: cyc.Cycle, inverse_models, lows, highs, n_loop: int, harmonics: int) -> np.ndarray:
    """One period of the motor path [n_loop, 2n], time-uniform: each arm's
    inverse model on its palm's part of the visual loop, clipped to the arm's
    servo range, then low-passed to ``harmonics`` Fourier harmonics."""
    phase = 2 * np.pi * np.arange(n_loop) / n_loop
    uv = cyc.evaluate(visual, phase)
    motor = np.hstack([np.clip(bab.predict(inv, uv[:, 2 * k: 2 * k + 2]), lo, hi)
                       for k, (inv, lo, hi) in enumerate(zip(inverse_models, lows, highs))])
    # The MLP can put a small kink where the visual loop turns sharply (the
    # heart's notch): a few harmonics keep the motor loop smooth and its band open.
    coef, _ = cyc.fit_fourier(phase, motor, max_harmonics=harmonics)
    return cyc.evaluate(coef, phase)


def inverse_file(k: int, name: str) -> str:
    """The first limb's inverse model is ``inverse.npz``, the others' ``inverse_<limb>.npz``."""
    return "inverse.npz" if k == 0 else f"inverse_{name}.npz"


def save_inverse(path: str, inv: bab.InverseModel):
    """The inverse model as .npz: standardisation and the MLP's float32 layers."""
    arrays = {k: np.asarray(getattr(inv, k), np.float64) for k in ("x_mean", "x_std", "y_mean", "y_std")}
    for layer, p in inv.params.items():
        for name, a in p.items():
            arrays[f"params/{layer}/{name}"] = np.asarray(a, np.float32)
    with files.atomic_open(path, "wb") as f:
        np.savez(f, **arrays)


def load_inverse(path: str) -> bab.InverseModel:
    if not os.path.isfile(path):
        raise InputError(f"inverse model file {path!r} does not exist")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        params: dict = {}
        for k, v in arrays.items():
            if k.startswith("params/"):
                _, layer, name = k.split("/")
                params.setdefault(layer, {})[name] = v
        return bab.InverseModel(params, arrays["x_mean"], arrays["x_std"], arrays["y_mean"], arrays["y_std"])
    except Exception as e:
        raise InputError(f"inverse model file {path!r} is unreadable or incomplete ({type(e).__name__}): run the pipeline again") from None
