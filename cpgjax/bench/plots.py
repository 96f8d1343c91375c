"""One figure per demo: the recording, the reference loop, each method's cycle and its perturbed tracks."""
from __future__ import annotations

import numpy as np

COLORS = {"cpgjax_hopf": "tab:blue", "cpgjax_vdp": "tab:cyan", "dmp_50": "tab:olive", "dmp_100": "tab:orange",
          "dmp_200": "tab:red", "afo_10": "tab:purple",
          "afo_20": "tab:pink"}


def _projection(ref: np.ndarray):
    """2-D: the joints themselves; N-D: the reference's two principal axes."""
    if ref.shape[1] == 2:
        return (lambda a: np.asarray(a)[..., :2]), ("joint 0", "joint 1")
    c = ref.mean(0)
    _, _, vt = np.linalg.svd(ref - c, full_matrices=False)
    return (lambda a: (np.asarray(a) - c) @ vt[:2].T), ("PC 1", "PC 2")


def demo_figure(path: str, demo, plots: dict, labels: dict) -> None:
    import matplotlib  # matplotlib only when a figure is drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # matplotlib only when a figure is drawn

    from cpgjax.plots import savefig  # imports matplotlib.pyplot at its top

    base = plots["_demo"]
    proj, axes_names = _projection(base["reference"])
    keys = [k for k in labels if k in plots]
    n = 1 + len(keys)
    cols = min(4, n)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.9 * rows), squeeze=False)
    ref = proj(np.vstack([base["reference"], base["reference"][:1]]))
    rec = proj(base["x"])
    ax = axes[0, 0]
    ax.plot(rec[:, 0], rec[:, 1], ".", ms=1.5, color="0.65", label="recording")
    ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1.2, label="reference loop")
    for k in keys:
        c = proj(np.vstack([plots[k]["cycle"], plots[k]["cycle"][:1]]))
        ax.plot(c[:, 0], c[:, 1], lw=1.0, color=COLORS.get(k), label=labels[k])
    ax.set_title(f"{demo.name} ({demo.x.shape[1]}-D): cycles")
    ax.legend(fontsize=6, loc="best")
    for i, k in enumerate(keys, start=1):
        ax = axes[i // cols, i % cols]
        for tr in plots[k]["tracks"]:
            t = proj(tr)
            ax.plot(t[:, 0], t[:, 1], lw=0.5, color="0.55", alpha=0.7)
            ax.plot(t[:1, 0], t[:1, 1], "o", ms=2, color="tab:green")
        ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1.0)
        c = proj(np.vstack([plots[k]["cycle"], plots[k]["cycle"][:1]]))
        ax.plot(c[:, 0], c[:, 1], lw=1.4, color=COLORS.get(k))
        ax.set_title(f"{labels[k]}: 10 % pushes", fontsize=9)
    for i in range(n, rows * cols):
        axes[i // cols, i % cols].axis("off")
    for a in axes.ravel():
        a.set_xlabel(axes_names[0], fontsize=7)
        a.set_ylabel(axes_names[1], fontsize=7)
        a.tick_params(labelsize=6)
        a.set_aspect("equal", adjustable="datalim")
    fig.tight_layout()
    savefig(fig, path, dpi=100)
