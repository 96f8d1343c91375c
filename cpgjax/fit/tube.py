"""Tube data: the band tables and the margin-augmented batches (seed IV.B-C) drawn from them.

The training data is drawn afresh every step from the band table
(``cpgjax.margins``), in normalised coordinates, at phase phi and normal
offset delta = N(phi) s (s scaled by the local half-width, u = s / width):

- forward target (f1: S -> B): the base cycle at B's phase theta(phi), moved
  radially to the matching base margin, rho = rho_base * u (the inner and outer
  margins in S land on the base margins rho = -/+ rho_base); for D > 2 the
  other normal offsets land on B's extra contracting coordinates. For D > 2,
  where the tube is thinner than ``radial_floor`` of the size (a sharp turn,
  strokes that double back), u counts offsets over that floor instead of the
  half-width: B's margins thin with S's there, so f1's radial gain never
  exceeds rho_base / (radial_floor x size) (a tube at the turn floor, 0.2 %,
  asks 5 x that of 0.01). Off by default: on the hip-knee-ankle walk, whose
  Z-shaped spike stalls the learned cycle (7.2 % nRMSE, Hausdorff 53 %, the
  period 50 % off at seed 0), 0.01-0.02 took some fits to 0.4-0.8 % nRMSE
  and the right period and left others stalled (a different key, or one
  core instead of two, decides), so it does not make that fit reliable; in
  2-D it moved the star's Hausdorff 0.61 -> 1.9 % and stays off there
  (all measured with the time-uniform phase, before the arc-length phase below);
- B's phase theta(phi) (``base_phase``): in 2-D the demo's time-uniform phase, theta = phi; for
  D > 2 the arc-length phase, d theta / d phi ~ |c'(phi)| (``arc_phase`` = 1): f1's gain along the
  cycle is the same everywhere, not 1 / |c'|, so a slow part (a fold of strokes, a pause) takes
  B's angle in proportion to its length, not its duration. The CPG's time is unchanged: f2's
  targets below are the demo's velocities, and the period is theirs. On the hip-knee-ankle walk,
  whose Z-shaped spike is slow (0.07-0.35 of the size per radian against 1.26 at the fastest) and
  whose three strokes there are 1.5-2 % apart, the time phase asked f1 to turn 0.3-0.6 rad across
  those gaps and the CPG stalled at seed 0 (7.2 % nRMSE, period 50 % off); the arc-length phase
  fits it at 0.60 % / Hausdorff 1.6 %, period exact. In 2-D the time phase stays: every 2-D case
  met its targets with it, and two (heart_cusps, walk2d) trained again with the arc-length phase;
- backward target (f2: stepped B point -> dq/dphase): the velocity of the
  *tube flow* phi' = 1, s' = -s / tau, i.e.
      c'(phi) (1 - delta.c''/|c'|^2) - delta / tau.
  On the margins (|u| = 1) it crosses inward, so the band maps into itself
  (Poincare-Bendixson) and an offset decays as exp(-t / tau); on the cycle
  (u = 0) it is the demo's own velocity, so the period is the demo's. Beyond
  the margins (1 < |u| <= 2.5, within the reach) the inward speed saturates.
  That holds only where the band narrows no faster than exp(-phi / tau): ahead
  of a sharp corner it can narrow faster (gait's outer margin, 7.5 -> 0.5 % of
  the size within 0.15 rad before its heel-strike corner, against tau = 0.25
  rad), and a point on the margin would end up outside, beyond the training
  zone. There tau is shortened, per side, to 1 / (``narrowing`` x the rate
  ln(half-width) falls per rad) (``decay_times``). With it, gait's first
  training brings every displaced start back at seeds 0 and 1 (96.5 / 98 %
  before). 2-D only: for D > 2 a sample's half-width follows its own normal
  direction (below), and the band table's worst-direction half-width, the only
  one tabulated, narrowed the hip-knee-ankle walk's and the 6-D walk's tubes
  where they had room: 0.60 -> 0.94 % nRMSE (Hausdorff 1.6 -> 11 %) and
  0.29 -> 0.47 % (1.1 -> 1.9 %);
  For D > 2 the tube is as wide as each normal direction allows: a sample's
  half-width is alpha x the reach along its own normal direction (capped at
  ``band``), not the worst direction's, so a tight bend or a near pass of
  another part of the cycle narrows the tube only on that side. That half-width
  is not floored at ``turn_floor`` as the band table is: floored, the
  hip-knee-ankle walk's spike (strokes 1.5-2 % apart, a 0.28 % radius at its
  tip) fitted at 0.86 % nRMSE, Hausdorff 12 %, 94 % of displaced starts back
  (73 s), against 0.60 % / 1.6 % / 100 % (47 s) unfloored, at seed 0.
  The fine training (``cfg.fine``, D > 2: cpgjax.fit.pipeline.fine_retried) also makes an offset
  die out before the tube, or the cycle, turns away from it: a sample's decay time is at most
  ``decay_travel`` half-widths and ``decay_turn`` radii of curvature of travel along the cycle
  (``decay_limit``). That walk's out-stroke runs at twice the mean speed 1.6 % of the size past its
  slow back-stroke in a tube 0.3 % wide, and its tip turns on a 0.3 % radius; at tau alone a rollout
  that f1 can follow there (``cpgjax.maps.mlp.spread_first_layer``) still leaves the tube at the pass
  or overshoots the tip by 7 % of the size. With both limits (2 and 0.4), every training fine, its
  fits at seeds 0-3 come to 0.59 / 0.43 / 0.46 / 0.37 % nRMSE, Hausdorff 2.1 / 1.5 / 2.0 / 1.6 %,
  against 0.60 / 0.66 / 1.42 / 0.62 % and 1.6 / 11 / 11 / 10 % without (benchmarks/fit_quality.py's
  case). It is not every training's: its stiffer flow can stall beside a tight bend that the plain
  one follows (the 6-D Drums4's).
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cpgjax import cycle as cyc
from cpgjax import margins, oscillators
from cpgjax.cpg import CPGParams
from cpgjax.fit.config import FitConfig


def normalisation(coef: np.ndarray):
    """center = the cycle's mean, scale = per-joint half-range (floored at 5 % of the largest)."""
    pts = cyc.evaluate(coef, 2 * np.pi * np.arange(512) / 512)
    half = 0.5 * (pts.max(0) - pts.min(0))
    scale = np.maximum(half, 0.05 * half.max())
    return coef[0].copy(), scale


class Tables(NamedTuple):
    c: jax.Array  # [M, D] cycle samples at the table's phases
    dc: jax.Array  # [M, D] c'(phi)
    ddc: jax.Array  # [M, D] c''(phi)
    frame: jax.Array  # [M, D, D-1] unit normals
    w_in: jax.Array  # [M] inner margin half-width
    w_out: jax.Array  # [M] outer margin half-width
    u_in: jax.Array  # [M] how far (in half-widths) the inside training zone reaches
    u_out: jax.Array  # [M] the same outside
    base_rho: jax.Array  # [L] rho levels of the base table
    base_pts: jax.Array  # [M, L, 2] base margins at those levels
    size: float  # bounding-box diagonal of the cycle
    obstacles: jax.Array  # [M, D-1, K] bisector planes of the directional reach (margins.directional_obstacles)
    tau_in: jax.Array  # [M] the tube flow's decay time inside (rad of phase): tau, less where the band narrows fast (decay_times)
    tau_out: jax.Array  # [M] the same outside (D > 2: tau, in every direction)


def base_phase(band: margins.Band, power: float) -> np.ndarray:
    """B's phase at each table phase: theta(phi) = phi_0 + 2 pi int_0^phi w / int w, w = |c'|^power
    (power 1: the arc-length phase); 2-D, or power 0: theta = phi (module docstring)."""
    if power == 0 or band.c.shape[1] == 2:
        return band.phase
    w = np.linalg.norm(band.dc, axis=1) ** power
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]))])
    return band.phase[0] + 2 * np.pi * cum / (cum[-1] + 0.5 * (w[0] + w[-1]))


def decay_times(w: np.ndarray, tau: float, narrowing: float) -> np.ndarray:
    """The tube flow's decay time (rad of phase) at each table phase for a band of half-widths w [M]:
    tau, or less where the band narrows faster than an offset decays, so that a point on the margin
    stays inside: 1 / (narrowing x the rate ln w falls per rad), that rate by central difference and
    the largest of it and its two neighbours'. narrowing 0: tau everywhere."""
    if narrowing <= 0:
        return np.full(len(w), tau)
    lw = np.log(w)
    fall = np.maximum(-(np.roll(lw, -1) - np.roll(lw, 1)) * len(w) / (4 * np.pi), 0.0) * narrowing
    fall = np.maximum(fall, np.maximum(np.roll(fall, 1), np.roll(fall, -1)))
    with np.errstate(divide="ignore"):
        return np.minimum(tau, 1.0 / fall)


def decay_limit(tau, width, dc, ddc, cfg: FitConfig):
    """D > 2: the decay time [N] (rad of phase) of samples of half-width ``width`` [N] at phases with
    c' ``dc`` and c'' ``ddc`` [N, D]: ``tau``, or less so that an offset decays within
    ``cfg.decay_travel`` half-widths and ``cfg.decay_turn`` radii of curvature of travel (module
    docstring). A limit set to 0 is off."""
    speed = jnp.linalg.norm(dc, axis=1)
    if cfg.decay_travel > 0:
        tau = jnp.minimum(tau, cfg.decay_travel * width / speed)
    if cfg.decay_turn > 0:  # radius of curvature |c'|^3 / |c' x c''|, in any dimension
        cross = jnp.sqrt(jnp.maximum(jnp.sum(ddc**2, 1) * speed**2 - jnp.sum(dc * ddc, 1) ** 2, 0.0))
        tau = jnp.minimum(tau, cfg.decay_turn * speed**2 / jnp.maximum(cross, 1e-9))
    return tau


def build_tables(band: margins.Band, osc, base_params, cfg: FitConfig) -> Tables:
    rho_max = cfg.rho_base * cfg.outside
    levels = np.linspace(-rho_max, rho_max, 15)
    theta = base_phase(band, cfg.arc_phase)
    pts = np.stack([oscillators.margin(osc, base_params, theta, r) for r in levels], axis=1)
    u_in = np.clip(0.9 * band.reach_in / band.inner, 1.0, cfg.outside)
    u_out = np.clip(0.9 * band.reach_out / band.outer, 1.0, cfg.outside)
    tau = 2 * np.pi * cfg.tau
    narrowing = cfg.narrowing if band.c.shape[1] == 2 else 0.0  # 2-D only (module docstring)
    f32 = lambda a: jnp.asarray(np.asarray(a, np.float32))  # noqa: E731 - cast here: no XLA program per table shape
    return Tables(f32(band.c), f32(band.dc), f32(band.ddc), f32(band.frame), f32(band.inner), f32(band.outer),
                  f32(u_in), f32(u_out), f32(levels), f32(pts), float(np.linalg.norm(band.c.max(0) - band.c.min(0))),
                  f32(band.obstacles), f32(decay_times(band.inner, tau, narrowing)),
                  f32(decay_times(band.outer, tau, narrowing)))


def sample(key, tb: Tables, n: int, cfg: FitConfig, base_radius: float, fine=None):
    """One batch (x, forward target, backward target) from the tube flow. ``fine``: whether D > 2
    offsets decay within ``decay_limit`` (``cfg.fine`` where None); a traced boolean lets one compiled
    training loop draw both kinds of batch (cpgjax.fit.training.TrainProgram)."""
    m, d = tb.c.shape
    k_i, k_kind, k_u, k_dir, k_far = jax.random.split(key, 5)
    i = jax.random.randint(k_i, (n,), 0, m)
    kind = jax.random.uniform(k_kind, (n,))
    on_cycle, outside = kind < 0.25, kind > 0.8
    if d == 2:
        u = jax.random.uniform(k_u, (n,), minval=-1.0, maxval=1.0)
        far = jax.random.uniform(k_far, (n,))
        u_far = jnp.where(u > 0, 1.0 + far * (tb.u_out[i] - 1.0), -(1.0 + far * (tb.u_in[i] - 1.0)))
        u = jnp.where(on_cycle, 0.0, jnp.where(outside, u_far, u))
        width = jnp.where(u > 0, tb.w_out[i], tb.w_in[i])
        tau = jnp.where(u > 0, tb.tau_out[i], tb.tau_in[i])
        s = (u * width)[:, None]  # [n, 1]
        uvec = u[:, None]
        umag = jnp.abs(u)
    else:
        nu = jax.random.normal(k_dir, (n, d - 1))
        nu = nu / jnp.linalg.norm(nu, axis=1, keepdims=True)
        r = jax.random.uniform(k_u, (n,))
        if cfg.aniso:  # as the 2-D band: alpha x the reach along this normal, capped; zone within 0.9 x the reach
            reach = margins.directional_reach(tb.obstacles[i], nu, xp=jnp)
            width = jnp.minimum(cfg.band * tb.size, cfg.alpha * reach)
            zone = jnp.clip(0.9 * reach / width, 1.0, cfg.outside)
        else:
            width, zone = tb.w_out[i], tb.u_out[i]
        far = 1.0 + jax.random.uniform(k_far, (n,)) * (zone - 1.0)
        r = jnp.where(on_cycle, 0.0, jnp.where(outside, far, r))
        uvec = nu * r[:, None]
        umag = r
        fine = cfg.fine if fine is None else fine
        tau = tb.tau_out[i] if fine is False else jnp.where(fine, decay_limit(tb.tau_out[i], width, tb.dc[i], tb.ddc[i], cfg), tb.tau_out[i])
        s = uvec * width[:, None]
    delta = jnp.einsum("ndk,nk->nd", tb.frame[i], s)
    x = tb.c[i] + delta
    dc, ddc = tb.dc[i], tb.ddc[i]
    g = jnp.clip(1.0 - jnp.sum(delta * ddc, 1) / jnp.sum(dc * dc, 1), 0.25, 2.0)
    v = dc * g[:, None] - delta / (tau * jnp.maximum(1.0, umag))[:, None]
    if d > 2 and cfg.radial_floor > 0:  # B's radial coordinates: offsets over max(half-width, the floor) (module docstring)
        uvec = uvec * jnp.minimum(1.0, width / (cfg.radial_floor * tb.size))[:, None]
    rho = cfg.rho_base * uvec[:, 0]
    lv = tb.base_rho
    pos = jnp.clip((rho - lv[0]) / (lv[1] - lv[0]), 0.0, len(lv) - 1.000001)
    j = jnp.floor(pos).astype(jnp.int32)
    f = (pos - j)[:, None]
    plane = tb.base_pts[i, j] * (1 - f) + tb.base_pts[i, j + 1] * f
    extra = cfg.rho_base * base_radius * uvec[:, 1:]
    p = jnp.concatenate([plane, extra], axis=1)
    return x, p, v


def displaced(key, tb: Tables, n: int, lo: float, hi: float):
    """n starts c(phi) + N(phi) nu * a: random table phase, unit normal direction nu, a in [lo, hi] (normalised units)."""
    m, d = tb.c.shape
    k_i, k_a, k_dir = jax.random.split(key, 3)
    i = jax.random.randint(k_i, (n,), 0, m)
    a = jax.random.uniform(k_a, (n,), minval=lo, maxval=hi)
    nu = jax.random.normal(k_dir, (n, d - 1))
    nu = nu / jnp.linalg.norm(nu, axis=1, keepdims=True)
    return tb.c[i] + a[:, None] * jnp.einsum("ndk,nk->nd", tb.frame[i], nu)


class Problem(NamedTuple):
    """What the open-loop and closed-loop losses share (normalised coordinates, phase time)."""

    tb: Tables
    proto: CPGParams  # the CPG with omega = 1, unit scale; forward/backward replaced per step
    base_radius: float  # RMS radius of the base cycle: forward-loss scale
    v_scale: float  # mean |c'|^2: backward-loss scale
    size: float  # bounding-box diagonal of the cycle


def build_problem(band: margins.Band, osc, base_params, cfg: FitConfig, dt_base: float, contraction: float) -> Problem:
    d = band.c.shape[1]
    tb = build_tables(band, osc, base_params, cfg)
    base_radius = float(np.sqrt(np.mean(np.sum(np.asarray(tb.base_pts[:, len(tb.base_rho) // 2]) ** 2, -1))))
    v_scale = float(np.mean(np.sum(band.dc**2, 1)))
    proto = CPGParams(forward=None, backward=None, base_params=base_params, omega=jnp.float32(1.0),
                      dt_base=jnp.float32(dt_base), contraction=jnp.float32(contraction),
                      center=jnp.zeros(d), scale=jnp.ones(d), base=osc)
    return Problem(tb, proto, base_radius, v_scale, tb.size)
