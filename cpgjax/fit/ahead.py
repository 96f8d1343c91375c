"""Compile ahead: what every fit runs after training, compiled on a background thread while the
maps train."""
from __future__ import annotations

import threading

import jax
from cpgjax import basin, orbit, report
from cpgjax.fit.config import FitConfig
from cpgjax.fit.tube import Problem
from cpgjax.maps import mlp


def warm_init(d: int, width: int) -> threading.Thread:
    """Compile the maps' initialisation (``mlp.init`` for a ``d`` -> ``d`` map of ``width`` units,
    ~1 s) on a thread of its own, to run beside the fit's preparation (NumPy); join it before
    training. An optimisation only: whatever fails here compiles again where it is needed."""

    def run():
        try:
            mlp.init(jax.random.PRNGKey(0), d, d, width)
        except Exception:  # noqa: BLE001
            pass

    t = threading.Thread(target=run, name="cpgjax-fit-init", daemon=True)
    t.start()
    return t


class CompileAhead:
    """Compiles, on a background thread, what every fit runs after training, for a stand-in CPG
    with the fitted one's structure (untrained maps): the period's rollout, then the recovery
    check's sweep. ``wait(piece)`` blocks only until that piece is compiled. The polish trains with
    the training's own program (``cpgjax.fit.training.TrainProgram``), so it compiles nothing. The
    refinement program is not among them: few fits need it, and compiling it beside the training
    slowed every fit by seconds on 2 cores. An optimisation only: whatever fails here compiles later,
    where it is needed. A context manager: leaving it closes it (a process must not exit while
    the thread is inside XLA)."""

    PIECES = ("period", "check")

    def __init__(self, pr: Problem, cfg: FitConfig, make_model):
        self.pr, self.cfg, self.stand_in = pr, cfg, None
        self._make_model = make_model  # (maps, omega, meta) -> Model, as the fit builds its own
        self._done = {p: threading.Event() for p in self.PIECES}
        self._cancel = threading.Event()
        self._thread = threading.Thread(target=self._run, name="cpgjax-fit-compile", daemon=True)
        self._thread.start()

    def _run(self):
        try:
            d = self.pr.tb.c.shape[1]
            self.maps = {"forward": mlp.zeros(d, d, self.cfg.width), "backward": mlp.zeros(d, d, self.cfg.width)}
            self.stand_in = self._make_model(self.maps, 1.0, {})
            orbit.warm_up(self.stand_in.params, self.stand_in.dim)
            self._done["period"].set()
            if self.cfg.refine_steps > 0 and not self._cancel.is_set():
                m = orbit.normalised(self.stand_in)
                basin.warm_up(m, self.cfg.refine_check, **report.RECOVERY_SWEEP, duration=3 * m.period)
                self._done["check"].set()
        except Exception:  # noqa: BLE001 - compiled again where it is needed
            pass
        finally:
            for e in self._done.values():
                e.set()

    def wait(self, piece: str):
        """Block until ``piece`` is compiled (or given up)."""
        self._done[piece].wait()

    def cancel(self):
        """Skip the pieces not started yet."""
        self._cancel.set()

    def alive(self) -> bool:
        """Whether the compile thread still runs."""
        return self._thread.is_alive()

    def close(self):
        """Skip the pieces not started yet and wait for the one in progress."""
        self.cancel()
        self._thread.join()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
