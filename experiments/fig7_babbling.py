"""The seed's Fig. 7 on the simulated marionette: babbling trails from random
starts reach and sweep a desired visual path; one trail drawn over the camera
view, and the inverse model's reprojection error along the path.

    MUJOCO_GL=egl python experiments/fig7_babbling.py --out results/fig7
    python experiments/fig7_babbling.py --batch 4 --trials 400   # shrunken

Writes fig7.png and fig7.json (success rate, reprojection errors) to --out.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from cpgjax import files  # noqa: E402


def desired_path(shape: str, centre=(465.0, 182.0), size=60.0, n=120) -> np.ndarray:
    """A closed visual path in pixels: 'heart' (the seed's Fig. 8) or 'circle'."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    if shape == "heart":
        x = 16 * np.sin(t) ** 3
        y = -(13 * np.cos(t) - 5 * np.cos(2 * t) - 2 * np.cos(3 * t) - np.cos(4 * t))
    elif shape == "circle":
        x, y = np.cos(t), np.sin(t)
    else:
        from cpgjax.errors import InputError

        raise InputError(f"unknown path shape {shape!r}: use heart or circle")
    p = np.stack([x, y], axis=1)
    p -= (p.max(0) + p.min(0)) / 2
    return np.asarray(centre) + p * (size / np.max(p.max(0) - p.min(0)))


def get_config(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shape", default="heart", choices=["heart", "circle"])
    ap.add_argument("--size", type=float, default=60.0, help="path size (longer bounding-box side), px")
    ap.add_argument("--batch", type=int, default=16, help="random starts babbling in parallel")
    ap.add_argument("--trials", type=int, default=1000)
    ap.add_argument("--fit", type=int, default=4, help="inverse models to fit and check (first finished puppets)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--iterations", type=int, default=4, help="physics: constraint solver (and line-search) iterations")
    ap.add_argument("--integrator", default="implicitfast", help="physics: implicitfast (the asset's) or euler")
    ap.add_argument("--impl", default="jax", help="MJX implementation: jax, or warp (MuJoCo Warp; needs mujoco-mjx[warp])")
    ap.add_argument("--out", default="results/fig7")
    return ap.parse_args(argv)


def _atomic(path, write):
    with files.atomic_path(path) as tmp:
        write(tmp)


def run(cfg) -> dict:
    import jax
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cpgjax.imitation import babbling as bab
    from cpgjax.marionette import env as menv
    from cpgjax.marionette import puppet

    env = menv.make(menv.EnvConfig(iterations=cfg.iterations, ls_iterations=cfg.iterations, integrator=cfg.integrator, impl=cfg.impl))
    path = desired_path(cfg.shape, size=cfg.size)
    bcfg = bab.BabbleConfig(batch=cfg.batch, trials=cfg.trials)
    t0 = time.perf_counter()
    log = bab.babble(jax.random.PRNGKey(cfg.seed), env, path, bcfg)
    seconds = time.perf_counter() - t0  # compile included
    steps = cfg.batch * (bcfg.start_trials + bcfg.trials) * bcfg.settle_frames * env.substeps
    size = bab.path_size(log.path)
    finished = np.flatnonzero(log.done)
    errors = {}
    for b in finished[: cfg.fit]:
        inv = bab.fit_inverse(log, puppet_index=int(b))
        reached = bab.reprojection(env, inv, log.path)
        errors[int(b)] = np.linalg.norm(reached - log.path, axis=1)
    show = int(finished[0]) if len(finished) else 0

    # The camera view at the trail's last kept command, trail drawn over it.
    n_used = bcfg.start_trials + int(log.trials_used[show])
    last = log.command[show, n_used - 1]
    d = menv.mj_reset_to(env, np.asarray(env.commands(last)))
    frame = puppet.render(env.mj_model, d)
    fig, ax = plt.subplots(1, 2, figsize=(13, 5))
    ax[0].imshow(frame)
    trail = log.marker[show, bcfg.start_trials:n_used][log.accepted[show, bcfg.start_trials:n_used]]
    trail = np.vstack([log.start_marker[show][None], trail])
    ax[0].plot(*np.vstack([log.path, log.path[:1]]).T, "c-", lw=2, label="desired path")
    ax[0].plot(*trail.T, "y.-", ms=2, lw=0.7, label="babbling trail (kept moves)")
    ax[0].plot(*log.start_marker[show], "wo", ms=6, label="random start")
    lo, hi = np.minimum(trail.min(0), log.path.min(0)) - 25, np.maximum(trail.max(0), log.path.max(0)) + 25
    ax[0].set_xlim(lo[0], hi[0])
    ax[0].set_ylim(hi[1], lo[1])
    ax[0].legend(loc="lower left", fontsize=8)
    ax[0].set_title(f"puppet {show}: {int(log.trials_used[show])} trials; {len(finished)}/{cfg.batch} starts swept the path")
    for b, e in errors.items():
        ax[1].plot(e, label=f"puppet {b}: mean {e.mean():.2f}, max {e.max():.2f} px")
    ax[1].axhline(0.02 * size, color="k", ls="--", label=f"2 % of path size ({0.02 * size:.2f} px)")
    ax[1].set_xlabel("path point")
    ax[1].set_ylabel("reprojection error, px")
    ax[1].legend(fontsize=8)
    ax[1].set_title("inverse MLP: path -> servos -> simulated marker")
    os.makedirs(cfg.out, exist_ok=True)
    _atomic(os.path.join(cfg.out, "fig7.png"), lambda p: fig.savefig(p, dpi=110, bbox_inches="tight", format="png"))
    plt.close(fig)
    result = {
        "shape": cfg.shape, "path_size_px": size, "batch": cfg.batch, "trials": cfg.trials,
        "physics": {"iterations": cfg.iterations, "integrator": cfg.integrator, "impl": cfg.impl},
        "success_rate": float(np.mean(log.done)), "trials_used": log.trials_used.tolist(),
        "babbling_seconds": seconds, "puppet_steps": steps, "puppet_steps_per_s": steps / seconds, "device": str(jax.devices()[0]),
        "reprojection": {str(b): {"mean_px": float(e.mean()), "max_px": float(e.max()), "max_pct_of_size": float(100 * e.max() / size), "mean_pct_of_size": float(100 * e.mean() / size)} for b, e in errors.items()},
    }

    def dump(p):
        with open(p, "w") as f:
            json.dump(result, f, indent=1)

    _atomic(os.path.join(cfg.out, "fig7.json"), dump)
    return result


def main(argv=None):
    from cpgjax.errors import InputError

    try:
        print(json.dumps(run(get_config(argv)), indent=1))
    except InputError as e:
        print(f"fig7_babbling: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
