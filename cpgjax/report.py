"""The limit-cycle report: how well a CPG's limit cycle is the demo's, and how
strongly it attracts.

- orbital error: the cycle the CPG settles on from a start on the demo cycle
  (RK4, dt = period / 200) against the demo cycle: RMS and Hausdorff distance
  as fractions of the cycle's size (bounding-box diagonal);
- period: the learned cycle's return time against the demo's;
- basin: fraction of starts that converge (2-D: a grid over the bounding box
  grown by 50 %; N-D: quasi-random starts in and around the margin tube), in
  the band and in the whole box;
- recovery: starts displaced 2-5 % of the size along the cycle's normals;
  time until they stay within 1 % of the learned cycle, as a fraction of the
  period;

basin and recovery are measured in normalised coordinates (per joint,
centred and scaled by the cycle's half-range, as the CPG is trained), so a
joint with a small range is not pushed beyond its whole range by a
"5 %" perturbation sized by the others, and degrees and radians count alike;
- Floquet multipliers: eigenvalues of the monodromy matrix (the Jacobian of
  one period of the flow, by ``jax.jacfwd`` through the rollout) without the
  trivial one; contraction rate = -ln|largest| / period.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from cpgjax import basin, cpg, orbit, rounding
from cpgjax import cycle as cyc
from cpgjax.model import Model
from cpgjax.orbit import normalised, orbital_error  # noqa: F401 - general tools (the fit's too), part of the report's API


def displaced_starts(model: Model, n: int, key, lo: float = 0.02, hi: float = 0.05) -> np.ndarray:
    """Starts on the demo cycle moved lo..hi x size along a normal (random phase, side, direction)."""
    # NumPy draws seeded by the key: three tiny jax.random draws would cost a second of compiles.
    rng = np.random.default_rng(np.asarray(jax.random.key_data(key), np.uint32).ravel().tolist())
    phase = rng.uniform(0.0, 2 * np.pi, n)
    mag = rng.uniform(lo, hi, n) * cyc.size(model.cycle)
    c = cyc.evaluate(model.cycle, phase)
    t = cyc.evaluate(model.cycle, phase, 1)
    t = t / np.linalg.norm(t, axis=1, keepdims=True)
    r = rng.standard_normal(t.shape)
    if model.dim == 2:  # both sides of a planar cycle, half each
        r = np.stack([-t[:, 1], t[:, 0]], 1) * np.where(np.arange(n) % 2 == 0, 1.0, -1.0)[:, None]
    r = r - np.sum(r * t, 1, keepdims=True) * t
    r = r / np.linalg.norm(r, axis=1, keepdims=True)
    return c + mag[:, None] * r


RECOVERY_SWEEP = {"method": "rk4", "tol": 0.01}  # the recovery sweep's settings (with 3 periods)


def recovery(model_n: Model, n: int, key) -> dict:
    """The recovery block for a normalised model: ``n`` displaced starts, 3 periods, 1 % of size."""
    disp = displaced_starts(model_n, n, key)
    rec = basin.sweep(model_n, disp, duration=3 * model_n.period, **RECOVERY_SWEEP)
    t = np.asarray(rec.time_to_converge, float) / model_n.period
    return {"starts": int(len(disp)), "displacement": [0.02, 0.05],
            "recovered_fraction": float(np.mean(rec.converged)),
            "in_band_fraction": float(np.mean(basin.in_band(model_n, disp))),
            "median": quantile(t, 0.5), "p90": quantile(t, 0.9), "max": float(np.max(t))}


def quantile(t: np.ndarray, q: float) -> float:
    """np.quantile's linear rule, but inf (a start that did not recover) between two infs stays inf, not nan."""
    s = np.sort(t)
    pos = q * (len(s) - 1)
    lo, hi = s[int(np.floor(pos))], s[int(np.ceil(pos))]
    return float(lo) if lo == hi else float(lo + (hi - lo) * (pos - np.floor(pos)))


def floquet(model: Model, q_star: np.ndarray, period: float, steps: int = 400) -> dict:
    dt = period / steps
    params = orbit.as_f32(model.params)

    def flow(q):
        return jax.lax.fori_loop(0, steps, lambda _, x: cpg.step(params, x, dt, "rk4"), q)

    mono = np.asarray(jax.jacfwd(flow)(jnp.asarray(q_star, jnp.float32)), float)
    ev = np.linalg.eigvals(mono)
    trivial = int(np.argmin(np.abs(ev - 1.0)))
    others = np.delete(ev, trivial)
    largest = float(np.max(np.abs(others)))
    return {"floquet_multipliers": [float(abs(e)) for e in sorted(others, key=abs, reverse=True)],
            "trivial_multiplier": float(abs(ev[trivial])),
            "contraction_rate": float(-np.log(max(largest, 1e-30)) / period)}


def check(model: Model, *, grid: int = 48, n_tube: int = 1024, n_recovery: int = 200, seed: int = 0) -> dict:
    """The full limit-cycle report as a JSON-able dict."""
    key = jax.random.PRNGKey(seed)
    k_tube, k_box, k_rec = jax.random.split(key, 3)
    learned, period = basin.learned_cycle(model)
    model_n = normalised(model)
    rep = {"dim": model.dim, "base": model.base_name, "demo_period": model.period, "period": period,
           "period_error": abs(period - model.period) / model.period, "size": cyc.size(model.cycle)}
    rep.update(orbital_error(model, learned))  # against the demo's loop: any rounding of a sharp turn included
    rep["rounding"] = model.meta.get("info", {}).get("rounding")
    if model.dim == 2:
        starts = basin.grid_starts(model, grid)
    else:
        starts = np.concatenate([basin.tube_starts(model, n_tube, k_tube, radius=1.0),
                                 basin.tube_starts(model, n_tube, k_box, radius=1.5)])
    starts = (starts - np.asarray(model.params.center)) / np.asarray(model.params.scale)
    band = basin.in_band(model_n, starts)
    res = basin.sweep(model_n, starts, duration=5 * model.period, method="rk4")
    s = basin.summary(res, model_n, band)
    rep["basin"] = {"starts": s["starts"], "converged_fraction": s["converged_fraction"],
                    "converged_fraction_band": s["converged_fraction_band"], "band_starts": s["band_starts"],
                    "kind": "grid" if model.dim == 2 else "tube (radius 1 and 1.5)"}
    rep["recovery"] = recovery(model_n, n_recovery, k_rec)
    rep.update(floquet(model, learned[0], period))
    return rep


def format_text(rep: dict) -> str:
    b, r = rep["basin"], rep["recovery"]
    band = "n/a" if b["converged_fraction_band"] is None else f"{b['converged_fraction_band']:.1%}"
    lines = [
        f"limit cycle ({rep['dim']}-D, base {rep['base']}), size {rep['size']:.4g}",
        f"  orbital error   nRMSE {rep['orbital_nrmse']:.3%}   Hausdorff {rep['hausdorff']:.3%}  (of size)",
        f"  period          {rep['period']:.4f} s  (demo {rep['demo_period']:.4f} s, error {rep['period_error']:.2%})",
        f"  basin           {b['converged_fraction']:.1%} of {b['starts']} {b['kind']} starts; in the band {band}",
        f"  recovery        {r['recovered_fraction']:.1%} of starts displaced 2-5 % ({r['in_band_fraction']:.0%} of them in the band) "
        f"recover within 3 periods; "
        f"median {r['median']:.3f}, p90 {r['p90']:.3f}, max {r['max']:.3f} periods",
        f"  Floquet         largest multiplier {rep['floquet_multipliers'][0]:.3g} per period, "
        f"contraction {rep['contraction_rate']:.3g} /s",
    ]
    if rep.get("rounding"):
        lines.insert(2, f"  rounding        {rounding.describe(rep['rounding'])}")
    return "\n".join(lines)
