"""Tracking the palm markers in a video (seed, Section III-A): a colour
prototype per marker from renders of the imitator's own marker, the marker's
pixel in every frame, and linear interpolation over the frames it was missed."""
from __future__ import annotations

import os

import numpy as np

from cpgjax.errors import InputError
from cpgjax.imitation import progress
from cpgjax.vision import marker

# The option that sets each limb's marker colour (named in the errors of a marker that is not found).
_RGB_OPTION = {"left": "--marker-rgb", "right": "--marker-rgb-right"}


def _size_error(video: str, wh, expect_size, camera: str = "the imitator's camera") -> InputError:
    return InputError(f"{video} is {wh[0]}x{wh[1]} but {camera} is "
                      f"{expect_size[0]}x{expect_size[1]}: film the mentor with the same camera at the same size")


def check_video(video: str, expect_size, camera: str = "the imitator's camera") -> int:
    """Fail fast on a video the pipeline cannot use; returns its frame count."""
    import cv2  # OpenCV only when a video is read

    if not os.path.isfile(video):
        raise InputError(f"no video file at {video}: pass the path of a recorded video")
    cap = cv2.VideoCapture(str(video))
    try:
        ok, bgr = cap.read() if cap.isOpened() else (False, None)
        if not ok:
            raise InputError(f"OpenCV cannot read a frame of {video}: is it a video in a format FFmpeg reads?")
        if bgr.shape[1::-1] != tuple(expect_size):
            raise _size_error(video, bgr.shape[1::-1], expect_size, camera)
        return int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        cap.release()


def prototypes_of(env, samples: int, seed: int = 0) -> list:
    """One colour prototype per marker the env observes, each from ``samples``
    renders of the imitator's own marker under random lighting (the servos
    at mid-range)."""
    from cpgjax.marionette import env as menv  # MuJoCo only to render the marker: tracking a video needs none
    from cpgjax.marionette import puppet  # MuJoCo only to render the marker: tracking a video needs none

    lo, hi = np.asarray(env.config.low), np.asarray(env.config.high)
    d = menv.mj_reset_to(env, np.asarray(env.commands(0.5 * (lo + hi)), np.float64))
    return [marker.prototype_from_samples(puppet.marker_colour_samples(env.mj_model, d, n=samples, seed=seed, site=s))
            for s in env.config.markers]


def track(video: str, prototypes, expect_size, desc: str = "tracking", show_progress: bool = True,
          camera: str = "the imitator's camera") -> np.ndarray:
    """Track [T, 2n] of n markers in a video, one colour prototype each
    ((u, v) per marker, side by side), NaN pairs where one was not found."""
    import cv2  # OpenCV only when a video is read

    if not os.path.isfile(video):
        raise InputError(f"no video file at {video}: pass the path of a recorded video")
    cap = cv2.VideoCapture(str(video))
    if not cap.isOpened():
        raise InputError(f"OpenCV cannot open {video}: is it a video in a format FFmpeg reads?")
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) or None
    out = []
    bar = progress.bar(desc, n, show_progress)
    try:
        while True:
            ok, bgr = cap.read()
            if not ok:
                break
            if bgr.shape[1::-1] != tuple(expect_size):
                raise _size_error(video, bgr.shape[1::-1], expect_size, camera)
            rgb = bgr[:, :, ::-1]
            row = []
            for proto in prototypes:
                uv = marker.detect(rgb, proto)
                row.extend((np.nan, np.nan) if uv is None else uv)
            out.append(row)
            bar.update(1)
    finally:
        bar.close()
        cap.release()
    if not out:
        raise InputError(f"{video} holds no readable frames: is it a video file? record it again")
    return np.asarray(out, np.float64)


def fill_gaps(uv: np.ndarray, video: str, max_missing: float, names=("left",)) -> np.ndarray:
    """Linear interpolation over the frames where a marker was not found
    (marker k: columns 2k, 2k + 1; ``names`` the limbs in that order)."""
    t = np.arange(len(uv))
    out = np.empty((len(uv), 2 * len(names)))
    for k, name in enumerate(names):
        pair = uv[:, 2 * k: 2 * k + 2]
        bad = ~np.all(np.isfinite(pair), axis=1)
        what = "palm marker" if len(names) == 1 else f"{name} palm marker"
        if bad.all():
            hint = "" if len(names) == 1 else " (a video of one palm: imitate it with --limbs left)"
            raise InputError(f"no {what} found in any of the {len(uv)} frames of {video}: "
                             f"check {_RGB_OPTION.get(name, '--marker-rgb')} matches the marker's colour{hint}")
        if bad.mean() > max_missing:
            raise InputError(f"the {what} is missing from {bad.mean():.0%} of the frames of {video} (at most {max_missing:.0%} allowed): film it in view")
        good = ~bad
        out[:, 2 * k: 2 * k + 2] = np.stack([np.interp(t, t[good], pair[good, i]) for i in range(2)], 1)
    return out


def track_filled(video: str, prototypes, expect_size, max_missing: float, names, desc: str, show_progress: bool = True,
                 camera: str = "the imitator's camera") -> np.ndarray:
    """``track`` then ``fill_gaps``: the markers' pixels [T, 2n] in every frame."""
    return fill_gaps(track(video, prototypes, expect_size, desc, show_progress, camera), video, max_missing, names)
