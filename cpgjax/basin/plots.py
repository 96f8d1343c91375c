"""Drawing a CPG's basin (matplotlib; axes in, artists out, no figures made here).

``plot_field`` is the seed's Fig. 5 view: streamlines of the CPG's vector
field, the desired cycle, its margins and a few tracks. ``plot_basin`` maps a
sweep: each start coloured by its time to converge (fraction of the period),
non-converged starts marked.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from cpgjax import cpg, orbit
from cpgjax import cycle as cyc
from cpgjax.basin import reference as ref_mod
from cpgjax.basin import starts as st
from cpgjax.errors import InputError


def margin_curves(model, m: int = 512):
    """(inner, outer) [m, 2] margin curves in demo units (2-D models)."""
    band = st._Band(model, m)
    inner = band.center + band.scale * (band.c - band.inner[:, None] * band.normal)
    outer = band.center + band.scale * (band.c + band.outer[:, None] * band.normal)
    return inner, outer


def _tracks(model, field, params, starts, duration, dt, method):
    n = int(np.ceil(duration / dt))

    @jax.jit
    def run(q0):
        def body(q, _):
            q1 = cpg.integrate(field, params, q, dt, method)
            return q1, q1
        return jax.vmap(lambda q: jax.lax.scan(body, q, None, length=n)[1])(q0)

    return np.asarray(run(jnp.asarray(starts, jnp.float32)))


def plot_field(ax, model, *, box=None, grow: float = 0.5, density: float = 1.2, tracks=8,
               track_periods: float = 2.0, key=0, field=None, margins: bool = True, learned: bool = True,
               method: str = "rk4"):
    """Fig. 5 view on ``ax`` for a 2-D model. ``tracks`` is a count (starts spread
    around the band at twice its width) or an [K, 2] array of starts. Returns ax."""
    if model.dim != 2:
        raise InputError(f"the field view needs a 2-D model (this one is {model.dim}-D)")
    field = cpg.vector_field if field is None else field
    params = orbit.as_f32(model.params)
    b = st._box(model, grow, box)
    xs, ys = np.linspace(b[0, 0], b[1, 0], 48), np.linspace(b[0, 1], b[1, 1], 48)
    gx, gy = np.meshgrid(xs, ys)
    pts = jnp.asarray(np.stack([gx.ravel(), gy.ravel()], 1), jnp.float32)
    v = np.asarray(jax.jit(jax.vmap(lambda q: field(params, q)))(pts)).reshape(48, 48, 2)
    speed = np.linalg.norm(v, axis=-1)
    ax.streamplot(xs, ys, v[..., 0], v[..., 1], density=density, color=speed, cmap="Greys", linewidth=0.6,
                  arrowsize=0.7)
    demo = cyc.sample(model.cycle, 512)
    loop = np.vstack([demo, demo[:1]])
    if margins:
        inner, outer = margin_curves(model)
        ax.fill(np.r_[outer[:, 0], outer[:1, 0]], np.r_[outer[:, 1], outer[:1, 1]], color="tab:blue", alpha=0.12,
                lw=0, label="margins")
        ax.fill(np.r_[inner[:, 0], inner[:1, 0]], np.r_[inner[:, 1], inner[:1, 1]], color="white", lw=0)
        for c in (inner, outer):
            ax.plot(np.r_[c[:, 0], c[:1, 0]], np.r_[c[:, 1], c[:1, 1]], color="tab:blue", lw=0.8, ls="--")
    ax.plot(loop[:, 0], loop[:, 1], color="tab:blue", lw=2.0, label="desired cycle")
    if learned:
        ref = ref_mod.reference_cycle(model, field=field if field is not cpg.vector_field else None)
        ax.plot(np.r_[ref[:, 0], ref[:1, 0]], np.r_[ref[:, 1], ref[:1, 1]], color="tab:orange", lw=1.2,
                label="learned cycle")
    if tracks is not None and not (np.isscalar(tracks) and int(tracks) == 0):
        s0 = st.tube_starts(model, int(tracks), key=key, radius=2.0) if np.isscalar(tracks) else np.asarray(tracks)
        dt = model.period / 200.0
        tr = _tracks(model, field, params, s0, track_periods * model.period, dt, method)
        for k in range(len(s0)):
            ax.plot(np.r_[s0[k, 0], tr[k, :, 0]], np.r_[s0[k, 1], tr[k, :, 1]], color="tab:red", lw=0.9, alpha=0.8)
        ax.plot(s0[:, 0], s0[:, 1], "o", color="tab:red", ms=3, label="tracks")
    ax.set_xlim(b[0, 0], b[1, 0])
    ax.set_ylim(b[0, 1], b[1, 1])
    ax.set_aspect("equal", adjustable="box")
    ax.legend(loc="upper right", fontsize="small", framealpha=0.8)
    return ax


def _as_grid(starts: np.ndarray):
    """n if starts are grid_starts' n x n grid (x fastest), else None."""
    n = int(round(np.sqrt(len(starts))))
    if n < 2 or n * n != len(starts) or starts.shape[1] != 2:
        return None
    g = starts.reshape(n, n, 2)
    if np.allclose(g[:, :, 0], g[:1, :, 0]) and np.allclose(g[:, :, 1], g[:, :1, 1]) and np.all(np.diff(g[0, :, 0]) > 0):
        return n
    return None


def plot_basin(ax, result, starts, *, period: float, cmap: str = "viridis", vmax: float | None = None,
               colorbar: bool = True):
    """Basin map on ``ax``: time to converge / period per start, non-converged marked.

    Grid starts (from ``grid_starts``) draw as an image; any others as a scatter of
    their first two coordinates. Returns the colour-mapped artist.
    """
    starts = np.asarray(starts)
    if len(starts) != len(result.converged):
        raise InputError(f"{len(starts)} starts given for a sweep of {len(result.converged)}")
    t = np.where(result.converged, result.time_to_converge / period, np.nan)
    vmax = float(np.nanmax(t)) if vmax is None and np.isfinite(t).any() else (vmax or 1.0)
    import matplotlib  # the caller's axes loaded it; `import cpgjax.basin` stays free of it

    cm = matplotlib.colormaps[cmap].with_extremes(bad="0.85")
    n = _as_grid(starts)
    if n is not None:
        g = starts.reshape(n, n, 2)
        h = 0.5 * (g[0, 1, 0] - g[0, 0, 0]), 0.5 * (g[1, 0, 1] - g[0, 0, 1])
        extent = (g[0, 0, 0] - h[0], g[0, -1, 0] + h[0], g[0, 0, 1] - h[1], g[-1, 0, 1] + h[1])
        art = ax.imshow(t.reshape(n, n), origin="lower", extent=extent, cmap=cm, vmin=0, vmax=vmax,
                        interpolation="nearest", aspect="auto")
        bad = ~result.converged.reshape(n, n)
        if bad.any() and n <= 32:
            ax.plot(g[..., 0][bad], g[..., 1][bad], "x", color="k", ms=3, lw=0.5, label="not converged")
        elif bad.any():
            ax.contour(g[0, :, 0], g[:, 0, 1], bad.astype(float), levels=[0.5], colors="k", linewidths=0.6)
    else:
        ok = result.converged
        art = ax.scatter(starts[ok, 0], starts[ok, 1], c=t[ok], cmap=cm, vmin=0, vmax=vmax, s=4)
        ax.scatter(starts[~ok, 0], starts[~ok, 1], marker="x", color="k", s=8, lw=0.6, label="not converged")
    if colorbar:
        ax.figure.colorbar(art, ax=ax, label="time to converge / period")
    ax.set_aspect("equal", adjustable="box")
    return art
