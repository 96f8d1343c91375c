"""The network experiments' figures (matplotlib, Agg; saved atomically through :func:`cpgjax.plots.savefig`)."""
from __future__ import annotations

import numpy as np

from cpgjax.network import dynamics as dyn
from cpgjax.network import gaits, measure
from cpgjax.plots import plt, savefig


def _joined(traces):
    t = np.concatenate([tr.t for tr in traces])
    q = np.concatenate([tr.q for tr in traces])
    th = np.concatenate([tr.theta for tr in traces])
    return t, q, th


def gait_figure(path: str, net, traces, sequence, T) -> str:
    """Joint angles, phase lags behind FR against the gaits' targets, the first transition up close, and each
    leg's orbit in the network over its own learned cycle."""
    p = net.params
    t, q, th = _joined(traces)
    fig = plt.figure(figsize=(14, 11))
    grid = fig.add_gridspec(4, 4, height_ratios=[1.2, 1.0, 1.0, 1.1])
    starts = [tr.t[0] for tr in traces]
    ax = fig.add_subplot(grid[0, :])
    for (a, b), name, col in zip(dyn.bounds(p), net.names, plt.cm.tab10.colors):
        ax.plot(t / T, q[:, a], color=col, lw=1, label=f"{name} hip")
        ax.plot(t / T, q[:, a + 1], color=col, lw=1, ls="--", label=f"{name} knee")
    for s, g in zip(starts, sequence):
        ax.axvline(s / T, color="k", lw=0.6)
        ax.text(s / T, ax.get_ylim()[1], f" {g}", va="top")
    ax.set(xlabel="time (periods)", ylabel="joint angle (rad)", title="joint angles: walk -> trot -> bound")
    ax.legend(ncol=4, fontsize="small", loc="lower right")
    ax = fig.add_subplot(grid[1, :])
    lag = np.mod(-(th - th[:, :1]) / (2 * np.pi) + 0.2, 1.0) - 0.2  # in [-0.2, 0.8): no preset's lag sits on the seam
    for i, (name, col) in enumerate(zip(net.names[1:], plt.cm.tab10.colors[1:]), start=1):
        ax.plot(t / T, lag[:, i], color=col, lw=1.2, label=f"{name} lag behind {net.names[0]}")
    for k, (s, g) in enumerate(zip(starts, sequence)):
        end = (starts[k + 1] if k + 1 < len(starts) else t[-1]) / T
        for i, col in zip(range(1, net.n), plt.cm.tab10.colors[1:]):
            ax.hlines(np.mod(gaits.LAGS[g][i] + 0.2, 1.0) - 0.2, s / T, end, color=col, ls=":", lw=1)
    ax.set(xlabel="time (periods)", ylabel="lag (cycles)", ylim=(-0.25, 0.85), title="phase lags (dotted: the gait's targets)")
    ax.legend(fontsize="small", loc="upper right")
    ax = fig.add_subplot(grid[2, :])
    if len(traces) > 1:
        s = traces[1].t[0]
        win = (t >= s - T) & (t <= s + 2.5 * T)
        for (a, b), name, col in zip(dyn.bounds(p), net.names, plt.cm.tab10.colors):
            ax.plot((t[win] - s) / T, q[win, a], color=col, lw=1.2, label=f"{name} hip")
            ax.plot((t[win] - s) / T, q[win, a + 1], color=col, lw=1.2, ls="--")
        ax.axvline(0, color="k", lw=0.6)
        ax.set(xlabel=f"time from the change to {sequence[1]} (periods)", ylabel="rad",
               title="the transition: outputs continuous, no faster than the steady cycle")
    for k, ((a, b), name, own) in enumerate(zip(dyn.bounds(p), net.names, measure.own_cycles(p))):
        ax = fig.add_subplot(grid[3, k])
        tail = t >= t[-1] - T
        ax.plot(np.r_[own[:, 0], own[:1, 0]], np.r_[own[:, 1], own[:1, 1]], color="0.6", lw=4, label="own cycle")
        ax.plot(q[tail, a], q[tail, a + 1], color="tab:red", lw=1, label="in the network")
        ax.set(title=f"{name}: hip-knee orbit", xlabel="hip", ylabel="knee")
        if k == 0:
            ax.legend(fontsize="small")
    fig.tight_layout()
    savefig(fig, path)
    return path


def entrain_figure(path: str, net, runs, reset, holds, T) -> str:
    """Frequency estimate and phase error of every entrainment run, the reset's phase shift, the held limb."""
    fig, axes = plt.subplots(2, 3, figsize=(15, 8))
    for kind, ls in zip(runs, ("-", "--")):
        for r, col in zip(runs[kind], plt.cm.viridis(np.linspace(0, 0.9, len(runs[kind])))):
            te = r.curves["T_e"]
            axes[0, 0].plot(r.t / te, r.curves["omega_ratio"], color=col, ls=ls, label=f"{kind} x{r.figures['ratio']:g}")
            axes[0, 1].semilogy(r.t / te, np.maximum(r.curves["error_deg"], 1e-3), color=col, ls=ls)
    axes[0, 0].set(xlabel="signal periods", ylabel="estimated / signal frequency", title="frequency locking")
    axes[0, 0].legend(fontsize="x-small", ncol=2)
    axes[0, 1].axhline(5, color="k", lw=0.6)
    axes[0, 1].set(xlabel="signal periods", ylabel="phase error (deg)", title="phase locking (line: 5 deg)")
    axes[0, 2].plot(reset.t / T, reset.curves["shift_deg"])
    axes[0, 2].axhline(reset.figures["jump_deg"], color="k", ls=":")
    axes[0, 2].set(xlabel="periods after the event", ylabel="FR phase shift (deg)", title="phase reset, paid without a jump")
    a, b = dyn.bounds(net.params)[0]
    for h, ax in zip(holds, axes[1, :2]):
        q, hand, grip = h.curves["q"], h.curves["hand"], h.curves["grip"]
        ax.plot(h.t / T, q[:, a], label="FR hip command")
        ax.plot(h.t / T, q[:, a + 1], label="FR knee command")
        ax.plot(h.t[1:][grip] / T, hand[grip][:, a], "k:", lw=1, label="hand")
        ax.plot(h.t[1:][grip] / T, hand[grip][:, a + 1], "k:", lw=1)
        ax.axvline(h.curves["release"] / T, color="k", lw=0.6)
        ax.set(xlabel="periods", ylabel="rad", title=f"held {h.figures['away']:.0%} off its cycle, released at the line")
        ax.legend(fontsize="x-small")
    for h in holds:
        axes[1, 2].semilogy(h.t / T, np.maximum(h.curves["distance"], 1e-5), label=f"held {h.figures['away']:.0%} off")
    axes[1, 2].axhline(0.01, color="k", lw=0.6)
    axes[1, 2].set(xlabel="periods", ylabel="FR distance to its cycle / size", title="resuming after release")
    axes[1, 2].legend(fontsize="small")
    fig.tight_layout()
    savefig(fig, path)
    return path
