"""A programmable CPG of adaptive-frequency Hopf oscillators: our reference implementation of
Righetti & Ijspeert 2006, written in JAX from the papers' equations.

- L. Righetti, J. Buchli, A. J. Ijspeert, "Dynamic Hebbian learning in adaptive frequency
  oscillators", Physica D 216 (2006) 269-281: the adaptive Hopf oscillator and its frequency rule.
- L. Righetti, A. J. Ijspeert, "Programmable central pattern generators: an application to biped
  locomotion control", ICRA 2006: a pool of such oscillators whose weighted sum learns a periodic
  teaching signal (frequencies, amplitudes and phases).

Per joint d a pool of N oscillators i (state x, y; learned omega, alpha, phi), for the teaching
signal P_d(t) (the joint's recording, normalised per joint as cpgjax normalises it):

    F_d     = P_d(t) - Q_d,   Q_d = alpha0_d + sum_i alpha_di x_di
    x_di'   = gamma (mu - r_di^2) x_di - omega_di y_di + eps F_d + tau sin(R_di - phi_di)
    y_di'   = gamma (mu - r_di^2) y_di + omega_di x_di
    omega'  = -eps F_d y_di / r_di
    alpha'  = eta x_di F_d
    phi'    = sin(R_di - phi_di),   R_di = (omega_di / omega_0) theta_0 - theta_di,
    theta   = sgn(x) arccos(-y / r)

with the constants of the ICRA paper (gamma = 8, mu = 1, eta = 0.5, tau = 2) but eps = 0.3 instead of 0.9:
with 0.9 the learned frequency follows each loop's own period, and a recording's loops differ (on the
suite's demos the fundamental ended 1-3 % off the mean period, differently for every learning length);
0.3 averages over loops (0.1-0.7 %).
One oscillator is the reference (theta_0, omega_0) for every oscillator of every joint (the paper
couples each oscillator to its pool's oscillator 0; one reference for all joints keeps the joints'
phase relations, which a joint-space loop needs): oscillator 0 (the fundamental) of the joint whose
fundamental is strongest in the recording. Choices of ours, stated here:

- alpha0_d, the joint's offset, is learned by the same Hebbian rule as an oscillator of frequency
  0 (x = 1): alpha0' = eta F_d;
- the pool starts at the harmonics k omega_est (k = 1..N) of cpgjax's own period estimate, the
  same information the DMP peer is given; the frequency rule then adapts every omega itself;
- no more oscillators than the recording resolves: N = min(``oscillators``, (samples a period - 1) // 2);
- each joint's teaching signal is normalised (centred on its mid-range, scaled by its half-range),
  as cpgjax normalises joints: the rules' constants assume unit amplitudes.

Learning runs over the recording and then over its post-transient whole periods repeated
(``passes`` x); the signal is linearly interpolated between samples and the system integrated by
RK4 in one ``jax.lax.scan``. Free run: the learned omega, alpha, phi, alpha0 frozen, eps = eta = 0,
the phase coupling kept. The output Q has no feedback from a joint state: a perturbation of the
output is a perturbation of the oscillators' x (spread over the pool, see ``push``). The amplitudes
relax back (gamma), but the phase coupling, a near-constant push on x' while the phases are locked,
averages out over a cycle to first order: in our runs a push leaves the oscillators' relative phases,
and so the waveform, shifted (``cpgjax bench peers`` measures it: no AFO row returns).
"""
from __future__ import annotations

import functools
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


class AFOConfig(NamedTuple):
    oscillators: int = 20  # pool size per joint (harmonics)
    gamma: float = 8.0
    mu: float = 1.0
    eps: float = 0.3  # the ICRA paper's 0.9 makes omega follow each loop's own period (see the module docstring)
    eta: float = 0.5
    tau: float = 2.0
    steps_per_period: int = 256  # RK4 steps per (estimated) period
    learn_periods: float = 300.0  # periods of teaching signal (the recording, then its whole periods repeated)


class AFOState(NamedTuple):
    x: jax.Array  # [D, N]
    y: jax.Array
    omega: jax.Array
    alpha: jax.Array
    phi: jax.Array
    offset: jax.Array  # [D]
    ref: jax.Array  # [] int: the joint whose oscillator 0 is the reference


class AFOModel(NamedTuple):
    state: AFOState  # after learning (x, y: where the pool is; omega, alpha, phi, offset: learned)
    center: np.ndarray  # [D] normalisation (demo units)
    scale: np.ndarray  # [D]
    config: AFOConfig
    dt: float  # integration step (s)
    period: float  # 2 pi / omega_0, the learned fundamental period (s)
    seconds: float  # learning wall time (compile included)


def _theta(x, y):
    r = jnp.sqrt(x * x + y * y)
    return jnp.where(x >= 0, 1.0, -1.0) * jnp.arccos(jnp.clip(-y / jnp.maximum(r, 1e-9), -1.0, 1.0))


def field(s: AFOState, p, cfg: AFOConfig, learn: bool) -> AFOState:
    """Time derivative of the pool (p: [D] teaching signal; ``learn`` False: free run)."""
    r2 = s.x * s.x + s.y * s.y
    r = jnp.sqrt(jnp.maximum(r2, 1e-12))
    th = _theta(s.x, s.y)
    th0, w0 = th[s.ref, 0], s.omega[s.ref, 0]
    R = s.omega / w0 * th0 - th
    coup = cfg.tau * jnp.sin(R - s.phi)
    coup = coup.at[s.ref, 0].set(0.0)  # the reference oscillator is not coupled to itself
    hopf = cfg.gamma * (cfg.mu - r2)
    eps = cfg.eps if learn else 0.0
    eta = cfg.eta if learn else 0.0
    q = s.offset + jnp.sum(s.alpha * s.x, axis=1)
    f = (p - q)[:, None] if learn else jnp.zeros_like(s.x)
    dx = hopf * s.x - s.omega * s.y + eps * f + coup
    dy = hopf * s.y + s.omega * s.x
    dw = -eps * f * s.y / r
    da = eta * s.x * f
    dphi = jnp.sin(R - s.phi) if learn else jnp.zeros_like(s.phi)
    dphi = dphi.at[s.ref, 0].set(0.0)
    doff = eta * f[:, 0]
    return AFOState(dx, dy, dw, da, dphi, doff, jnp.zeros_like(s.ref))


def output(s: AFOState):
    """Q [D]: the pool's output, normalised units."""
    return s.offset + jnp.sum(s.alpha * s.x, axis=-1)


def _rk4(s, p0, p1, p2, dt, cfg, learn):
    def add(a, k, h):
        return a._replace(**{f: getattr(a, f) + h * getattr(k, f) for f in _DYNAMIC})
    k1 = field(s, p0, cfg, learn)
    k2 = field(add(s, k1, 0.5 * dt), p1, cfg, learn)
    k3 = field(add(s, k2, 0.5 * dt), p1, cfg, learn)
    k4 = field(add(s, k3, dt), p2, cfg, learn)
    return s._replace(**{f: getattr(s, f) + dt / 6.0 * (getattr(k1, f) + 2 * getattr(k2, f) + 2 * getattr(k3, f) + getattr(k4, f))
                         for f in _DYNAMIC})


_DYNAMIC = ("x", "y", "omega", "alpha", "phi", "offset")


@functools.partial(jax.jit, static_argnames=("cfg",))
def _learn(s0: AFOState, signal, dt, cfg: AFOConfig):
    """signal [2M + 1, D] at half steps: M RK4 steps of learning."""
    def body(s, i):
        return _rk4(s, signal[2 * i], signal[2 * i + 1], signal[2 * i + 2], dt, cfg, True), None
    return jax.lax.scan(body, s0, jnp.arange((signal.shape[0] - 1) // 2))[0]


@functools.partial(jax.jit, static_argnames=("cfg", "n"))
def free_run(s0: AFOState, dt, cfg: AFOConfig, n: int):
    """n free-running RK4 steps: (x [n + 1, D, N], y [n + 1, D, N], outputs [n + 1, D]); row 0 = the start."""
    z = jnp.zeros(s0.offset.shape, s0.offset.dtype)

    def body(s, _):
        s1 = _rk4(s, z, z, z, dt, cfg, False)
        return s1, (s1.x, s1.y, output(s1))
    _, (xs, ys, qs) = jax.lax.scan(body, s0, None, length=n)
    cat = lambda a, b: jnp.concatenate([a[None], b], axis=0)
    return cat(s0.x, xs), cat(s0.y, ys), cat(output(s0), qs)


@functools.partial(jax.jit, static_argnames=("cfg", "n"))
def free_outputs(s0: AFOState, xs, ys, dt, cfg: AFOConfig, n: int):
    """Outputs [B, n + 1, D] of n free-running steps from B pool states (x, y [B, D, N]; the learned
    omega, alpha, phi, offset of s0)."""
    z = jnp.zeros(s0.offset.shape, s0.offset.dtype)

    def one(x, y):
        def body(s, _):
            s1 = _rk4(s, z, z, z, dt, cfg, False)
            return s1, output(s1)
        s = s0._replace(x=x, y=y)
        return jnp.concatenate([output(s)[None], jax.lax.scan(body, s, None, length=n)[1]], axis=0)
    return jax.vmap(one)(xs, ys)


def tail_loop(x: np.ndarray, t0: int, period_samples: float) -> np.ndarray:
    """The post-transient recording cut to the most whole periods it holds (a tenth of a period to spare),
    at the sample (within 0.15 period of that) where it returns best to its start (its first tenth of a
    period matched), so that repeating it leaves no seam."""
    tail = x[t0:]
    w = max(2, int(period_samples) // 10)
    m = int(np.floor((len(tail) - w) / period_samples))
    while m >= 1:
        lo = max(w + 1, int(round((m - 0.15) * period_samples)))
        hi = min(len(tail) - w, int(round((m + 0.15) * period_samples)))
        if lo <= hi:
            head = tail[:w]
            err = [float(np.sum((tail[L : L + w] - head) ** 2)) for L in range(lo, hi + 1)]
            return tail[: lo + int(np.argmin(err))]
        m -= 1
    return tail


def teaching_signal(x: np.ndarray, rate: float, t0: int, period_samples: float, total_s: float, dt: float) -> np.ndarray:
    """The recording x [T, D] from its start, then its post-transient whole periods repeated, sampled at
    half steps of dt for ``total_s`` seconds (linear interpolation)."""
    loop = tail_loop(x, t0, period_samples)
    reps = int(np.ceil(max(0.0, total_s * rate - len(x)) / len(loop))) + 1
    seq = np.concatenate([x] + [loop] * reps, axis=0)
    t = np.arange(int(np.ceil(total_s / (0.5 * dt))) | 1) * 0.5 * dt  # odd count: 2M + 1 samples
    idx = np.arange(len(seq)) / rate
    return np.stack([np.interp(t, idx, seq[:, d]) for d in range(x.shape[1])], axis=1)


def learn(x: np.ndarray, rate: float, period: float, t0: int = 0, *, config: AFOConfig | None = None,
          seed: int = 0) -> AFOModel:
    """Learn a pool on recording x [T, D] at ``rate`` Hz, from the period estimate ``period`` (s); ``t0``:
    samples of start-up transient (the repeated part starts after it)."""
    cfg = config or AFOConfig()
    t_start = time.perf_counter()
    x = np.asarray(x, float)
    tail = x[t0:]
    center = 0.5 * (tail.max(0) + tail.min(0))
    half = 0.5 * (tail.max(0) - tail.min(0))
    scale = np.maximum(half, 0.05 * half.max())
    xn = (x - center) / scale
    dt = period / cfg.steps_per_period
    sig = teaching_signal(xn, rate, t0, period * rate, cfg.learn_periods * period, dt)
    d = x.shape[1]
    n = int(max(1, min(cfg.oscillators, (int(period * rate) - 1) // 2)))
    cfg = cfg._replace(oscillators=n)
    loop = tail_loop(xn, t0, period * rate)
    k1 = np.abs(np.fft.rfft(loop - loop.mean(0), axis=0))
    cycles = len(loop) / (period * rate)  # the loop spans this many periods: the fundamental is bin ~cycles
    b = int(np.clip(round(cycles), 1, k1.shape[0] - 1))
    ref = int(np.argmax(k1[b]))
    rng = np.random.default_rng(seed)
    w = 2 * np.pi / period * np.arange(1, n + 1, dtype=float)
    ang = rng.uniform(0, 2 * np.pi, (d, n))
    f32 = lambda a: jnp.asarray(a, jnp.float32)
    s0 = AFOState(f32(np.cos(ang)), f32(np.sin(ang)), f32(np.broadcast_to(w, (d, n))), f32(np.zeros((d, n))),
                  f32(np.zeros((d, n))), f32(np.zeros(d)), jnp.asarray(ref, jnp.int32))
    s = jax.block_until_ready(_learn(s0, f32(sig), jnp.float32(dt), cfg))
    if not all(np.all(np.isfinite(np.asarray(getattr(s, f)))) for f in _DYNAMIC):
        raise FloatingPointError("the pool diverged while learning (non-finite states)")
    w0 = float(s.omega[ref, 0])
    return AFOModel(state=s, center=center, scale=scale, config=cfg, dt=dt, period=2 * np.pi / w0,
                    seconds=time.perf_counter() - t_start)


def rollout(model: AFOModel, n: int, state: AFOState | None = None):
    """Free run of n steps of model.dt from ``state`` (default: where learning left the pool):
    (x, y [n + 1, D, N], outputs [n + 1, D] in demo units)."""
    s = model.state if state is None else state
    xs, ys, q = free_run(s, jnp.float32(model.dt), model.config, int(n))
    return np.asarray(xs), np.asarray(ys), np.asarray(q, float) * model.scale + model.center


def outputs(model: AFOModel, xs: np.ndarray, ys: np.ndarray, n: int) -> np.ndarray:
    """Free-run outputs [B, n + 1, D] (demo units) from B pool states."""
    q = free_outputs(model.state, jnp.asarray(xs, jnp.float32), jnp.asarray(ys, jnp.float32),
                     jnp.float32(model.dt), model.config, int(n))
    return np.asarray(q, float) * model.scale + model.center


def push(model: AFOModel, x: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Oscillator x states [..., D, N] moved so that the output moves by ``delta`` [..., D] (demo units):
    the smallest change of the oscillators' x that does it (x_di += delta_d / scale_d * alpha_di /
    sum_i alpha_di^2). The pool has no joint state to push: this is the nearest thing."""
    a = np.asarray(model.state.alpha, float)
    dn = np.asarray(delta, float) / model.scale
    gain = a / np.maximum(np.sum(a * a, axis=1, keepdims=True), 1e-12)
    return np.asarray(x, float) + dn[..., :, None] * gain
