"""Detection accuracy on rendered puppet frames against the exact projection.

Poses are kinematic: the left arm's three hinges drawn uniformly over (and a
little beyond) their ranges, so the hand also passes behind the torso and
turns the sticker away from the camera. Each frame is classified by
``puppet.marker_visibility`` (visible / partly hidden / hidden) before
detection, so the figures are: the fraction of visible frames detected within
``tol_px`` of the projection, and the number of hidden frames where a marker
was (wrongly) reported.
"""
from __future__ import annotations

import mujoco
import numpy as np

from cpgjax.marionette import env as menv
from cpgjax.marionette import puppet
from cpgjax.vision.marker import detect, prototype_from_samples

ARM_JOINTS = ("l_shoulder_flex", "l_shoulder_abd", "l_elbow")
ARM_RANGE_DEG = ((-90.0, -100.0, -30.0), (90.0, 125.0, 160.0))


def rendered_detection(env, n: int, seed: int = 0, tol_px: float = 2.0) -> dict:
    """Render ``n`` random arm poses of ``env``'s puppet and detect the marker in each."""
    m = env.mj_model
    d = menv.mj_reset_to(env, np.asarray(env.commands(0.5 * (np.asarray(env.config.low) + np.asarray(env.config.high)))))
    proto = prototype_from_samples(puppet.marker_colour_samples(m, d, n=50, seed=seed))
    rng = np.random.default_rng(seed)
    adr = [m.joint(j).qposadr[0] for j in ARM_JOINTS]
    errors, hidden_found, n_hidden, n_partial = [], 0, 0, 0
    with puppet.FrameRenderer(m) as r:
        for _ in range(int(n)):
            d.qpos[adr] = np.deg2rad(rng.uniform(*ARM_RANGE_DEG))
            mujoco.mj_forward(m, d)
            vis = puppet.marker_visibility(m, d)
            uv = detect(r.render(d), proto)
            if vis == "visible":
                errors.append(np.inf if uv is None else float(np.hypot(*(np.asarray(uv) - puppet.project_marker(m, d)))))
            elif vis == "hidden":
                n_hidden += 1
                hidden_found += uv is not None
            else:
                n_partial += 1
    e = np.asarray(errors)
    return {"frames": int(n), "visible": int(len(e)), "partly_hidden": int(n_partial), "hidden": int(n_hidden),
            "within_tol": float(np.mean(e < tol_px)) if len(e) else float("nan"), "tol_px": float(tol_px),
            "median_error_px": float(np.median(e)) if len(e) else float("nan"),
            "p99_error_px": float(np.percentile(e[np.isfinite(e)], 99)) if np.isfinite(e).any() else float("nan"),
            "missed_visible": int(np.sum(~np.isfinite(e))), "hidden_reported": int(hidden_found), "errors": e}
