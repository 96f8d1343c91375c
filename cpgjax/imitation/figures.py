"""The run's pictures: the seed's Fig. 8 (mentor and imitator shots, the
palm loops, the motor action in the CPG), the babbling figure and the
side-by-side video."""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from cpgjax import basin
from cpgjax import cycle as cyc
from cpgjax.imitation.video import VideoWriter
from cpgjax.marionette import env as menv
from cpgjax.marionette import puppet

_SERVO_LABELS = {"lelbow": "left elbow", "lhand": "left hand", "relbow": "right elbow", "rhand": "right hand"}


def _read_frames(video: str, indices) -> list:
    import cv2  # OpenCV only when a video is read

    want = set(int(i) for i in indices)
    cap = cv2.VideoCapture(video)
    out, i = {}, 0
    while want - set(out):
        ok, bgr = cap.read()
        if not ok:
            break
        if i in want:
            out[i] = bgr[:, :, ::-1].copy()
        i += 1
    cap.release()
    return [out[i] for i in sorted(want) if i in out]


def _montage(frames, box, cols: int):
    (u0, v0), (u1, v1) = box
    tiles = [f[v0:v1, u0:u1] for f in frames]
    rows = int(np.ceil(len(tiles) / cols))
    h, w = tiles[0].shape[:2]
    img = np.full((rows * h + (rows - 1) * 3, cols * w + (cols - 1) * 3, 3), 255, np.uint8)
    for k, t in enumerate(tiles):
        r, c = divmod(k, cols)
        img[r * (h + 3): r * (h + 3) + h, c * (w + 3): c * (w + 3) + w] = t
    return img


def shot_box(points: np.ndarray, size_wh) -> tuple:
    """The crop ((u0, v0), (u1, v1)) of every shot: the palm points [N, 2]
    with room for the arm above and left, inside the image."""
    box_lo = np.floor(points.min(0) - 70).astype(int)
    box_hi = np.ceil(points.max(0) + 50).astype(int)
    return tuple(np.clip(box_lo, 0, None)), (min(int(box_hi[0]), size_wh[0]), min(int(box_hi[1]), size_wh[1]))


class Fig8Inputs(NamedTuple):
    """What Fig. 8 shows (n limbs, the CPG D = 2n dimensional)."""

    mentor_video: str
    imitator_video: str
    mentor_start: int  # mentor frame of the first shot
    imitator_start: int  # imitator frame of the first shot
    period: float  # s, the loop the shots cover
    rate: float  # camera frames per s
    every: float  # s between shots
    box: tuple  # ((u0, v0), (u1, v1)) crop of every shot, px
    model: object  # the fitted CPG (``model.Model``)
    q_play: np.ndarray  # [T, D] servo commands played from the random start
    mentor_uv: np.ndarray  # [M, 2n] the mentor's averaged visual loop
    imitator_uv: np.ndarray  # [T', 2n] the imitator's steady tracked path
    names: tuple = ("left",)  # the limbs
    servos: tuple = ((0, 1),)  # per limb its actuator indices (for the labels)
    start: str = "the random start"  # where ``q_play`` begins (the labels say it)


def _shots(fig, cell, f: Fig8Inputs, frames, title: str, cols: int):
    ax = fig.add_subplot(cell)
    if frames:
        ax.imshow(_montage(frames, f.box, cols))
    ax.set_title(f"{title}: shots every {f.every:g} s", fontsize="medium")
    ax.axis("off")


def _palm_panel(ax, ref, imitated, title: str):
    ax.plot(*np.vstack([ref, ref[:1]]).T, color="tab:blue", lw=2, label="mentor (averaged loop)")
    ax.plot(*imitated.T, color="tab:red", lw=0.8, label="imitator (tracked, steady)")
    ax.invert_yaxis()
    ax.set_aspect("equal")
    ax.set_xlabel("u, px")
    ax.set_ylabel("v, px")
    ax.legend(fontsize="small")
    ax.set_title(title)


def _servo_panel(ax, q_play, rate: float, labels, start: str):
    t = np.arange(len(q_play)) / rate
    for i, lab in enumerate([f"{lab} servo" for limb in labels for lab in limb][: q_play.shape[1]]):
        ax.plot(t, 100 * q_play[:, i], label=lab)
    ax.set_xlabel(f"time from {start}, s")
    ax.set_ylabel("string reeled in, cm")
    ax.legend(fontsize="small")
    ax.set_title("motor action played by the CPG")


def _cpg_panel(ax, demo, ref, q_play, a: int, b: int, labels, title: str, start: str):
    """The motor path, the CPG's limit cycle and the run from the random
    start in the plane of CPG coordinates a, b (cm)."""
    ax.plot(100 * np.r_[demo[:, a], demo[:1, a]], 100 * np.r_[demo[:, b], demo[:1, b]], color="tab:blue", lw=2, label="motor path (inverse model)")
    ax.plot(100 * ref[:, a], 100 * ref[:, b], color="tab:orange", lw=1.2, label="CPG limit cycle")
    ax.plot(100 * q_play[:, a], 100 * q_play[:, b], color="tab:red", lw=0.7, alpha=0.8, label=f"from {start}")
    ax.plot(100 * q_play[0, a], 100 * q_play[0, b], "o", color="tab:red", ms=4)
    ax.set_xlabel(f"{labels[0]}, cm")
    ax.set_ylabel(f"{labels[1]}, cm")
    ax.legend(fontsize="small")
    ax.set_title(title)


def fig8(path_png: str, f: Fig8Inputs):
    """The seed's Fig. 8: mentor and imitator shots every ``f.every`` s over
    one period, side by side; below, per limb the palm's loops in the image,
    the motor action played, and per limb the motor action embedded in the
    CPG (its two servos' plane of the CPG's space)."""
    import matplotlib.pyplot as plt  # matplotlib only when a figure is drawn

    from cpgjax import plots  # imports matplotlib.pyplot at its top

    n, model = len(f.names), f.model
    many = n > 1
    n_shots = max(2, int(round(f.period / f.every)))
    step = f.every * f.rate
    m_frames = _read_frames(f.mentor_video, [f.mentor_start + round(k * step) for k in range(n_shots)])
    i_frames = _read_frames(f.imitator_video, [f.imitator_start + round(k * step) for k in range(n_shots)])
    cols = int(np.ceil(n_shots / (2 * n)))  # more limbs: wider shots, so more rows of them
    width = 2 * (2 * n + 1)  # grid columns: two per bottom panel
    fig = plt.figure(figsize=(14 * (2 * n + 1) / 3, 9.5))
    gs = fig.add_gridspec(2, width, height_ratios=[1.15, 1])
    for j, (frames, title) in enumerate(((m_frames, "mentor (scripted puppeteer)"), (i_frames, "imitator (CPG on the servos)"))):
        _shots(fig, gs[0, j * width // 2: (j + 1) * width // 2], f, frames, title, cols)
    labels = [[_SERVO_LABELS.get(puppet.SERVOS[i], puppet.SERVOS[i]) for i in limb] for limb in f.servos]
    for k, name in enumerate(f.names):
        _palm_panel(fig.add_subplot(gs[1, 2 * k: 2 * k + 2]), f.mentor_uv[:, 2 * k: 2 * k + 2], f.imitator_uv[:, 2 * k: 2 * k + 2],
                    f"{name} palm in the camera image" if many else "palm in the camera image")
    _servo_panel(fig.add_subplot(gs[1, 2 * n: 2 * n + 2]), f.q_play, f.rate, labels, f.start)
    demo = cyc.sample(model.cycle, 512)
    ref = basin.reference_cycle(model)
    for k, name in enumerate(f.names):
        _cpg_panel(fig.add_subplot(gs[1, 2 * (n + 1 + k): 2 * (n + 2 + k)]), demo, ref, f.q_play, 2 * k, 2 * k + 1, labels[k],
                   f"{name} arm's motor action in the {model.dim}-D CPG" if many else "motor action embedded in the CPG", f.start)
    fig.suptitle("cpgjax imitation (seed Fig. 8 analog)" + (f": {' and '.join(f.names)} palms" if many else ""))
    fig.tight_layout()
    plots.savefig(fig, path_png)


def babbling_figure(path_png, runs):
    """Per arm (a row each): the babbling trails over the puppet's picture,
    and the chosen inverse models' reprojection errors along the path.
    ``runs``: (name, env, log, chosen, errors) per arm."""
    import matplotlib.pyplot as plt  # matplotlib only when a figure is drawn

    from cpgjax import plots  # imports matplotlib.pyplot at its top

    many = len(runs) > 1
    fig, axes = plt.subplots(len(runs), 2, figsize=(13, 5 * len(runs)), squeeze=False)
    for ax, (name, env, log, chosen, errors) in zip(axes, runs):
        cfg = log.config
        n_used = cfg.start_trials + int(log.trials_used[chosen])
        last = log.command[chosen, n_used - 1]
        d = menv.mj_reset_to(env, np.asarray(env.commands(last), np.float64))
        frame = puppet.render(env.mj_model, d)
        ax[0].imshow(frame)
        ax[0].plot(*np.vstack([log.path, log.path[:1]]).T, "c-", lw=2, label="desired visual path")
        for b in range(log.command.shape[0]):
            n_b = cfg.start_trials + int(log.trials_used[b])
            keep = log.accepted[b, cfg.start_trials:n_b]
            trail = np.vstack([log.start_marker[b][None], log.marker[b, cfg.start_trials:n_b][keep]])
            ax[0].plot(*trail.T, "-", lw=1.2 if b == chosen else 0.5, color="y" if b == chosen else ("w" if log.done[b] else "0.5"),
                       label="chosen trail" if b == chosen else None)
            ax[0].plot(*log.start_marker[b], "o", ms=3, color="w")
        allpts = np.vstack([log.path, log.start_marker])
        lo, hi = allpts.min(0) - 30, allpts.max(0) + 30
        ax[0].set_xlim(lo[0], hi[0])
        ax[0].set_ylim(hi[1], lo[1])
        ax[0].legend(loc="lower left", fontsize=8)
        ax[0].set_title(f"{f'{name} arm ' if many else ''}babbling: {int(log.done.sum())}/{len(log.done)} random starts swept the path "
                        f"(chosen: puppet {chosen}, {int(log.trials_used[chosen])} trials)", fontsize="medium")
        for b, e in errors.items():
            ax[1].plot(e, label=f"puppet {b}: mean {e.mean():.2f}, max {e.max():.2f} px")
        ax[1].set_xlabel("path point")
        ax[1].set_ylabel("reprojection error, px")
        ax[1].legend(fontsize=8)
        ax[1].set_title(f"{name} arm's inverse model: path -> servos -> simulated palm" if many else "inverse model: path -> servos -> simulated palm")
    fig.tight_layout()
    plots.savefig(fig, path_png)


def side_by_side(out_path: str, left: str, right: str, labels=("mentor", "imitator")):
    """Both videos frame by frame next to each other (as long as the shorter)."""
    import cv2  # OpenCV only when a video is written

    a, b = cv2.VideoCapture(left), cv2.VideoCapture(right)
    fps = a.get(cv2.CAP_PROP_FPS) or 20.0
    writer = None
    try:
        while True:
            oa, fa = a.read()
            ob, fb = b.read()
            if not (oa and ob):
                break
            frame = np.hstack([fa, fb])[:, :, ::-1]
            frame = np.ascontiguousarray(frame)
            for k, lab in enumerate(labels):
                cv2.putText(frame, lab, (10 + k * fa.shape[1], 28), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2)
            if writer is None:
                writer = VideoWriter(out_path, fps, (frame.shape[1], frame.shape[0]))
            writer.write(frame)
    except BaseException:
        if writer is not None:
            writer.abort()
        raise
    finally:
        a.release()
        b.release()
    if writer is not None:
        writer.close()
