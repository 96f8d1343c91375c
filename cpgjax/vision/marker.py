"""Marker detection by colour prototype.

Prototype: the per-channel median of sample colours of the marker seen under
different lighting (the seed takes 50). Per frame: every pixel's colour
distance to the prototype, the ``top`` (100) closest pixels (all pixels tied
with the 100th included), and their median column and row as the marker
position. Frames are RGB uint8 [H, W, 3]; video
read through OpenCV is converted from BGR.

Colours are compared by chromaticity (r, g, b)/(r + g + b) by default, so a
marker in shade still matches a prototype taken in brighter light; ``space=
"rgb"`` compares raw values.

``position="centroid"`` takes the mean column and row of every pixel within
``max_distance`` instead (the whole blob): the median of pixel indices moves
in whole or half pixels, the blob's centroid follows the marker to about a
tenth of one, which a live loop judging pixel-sized moves needs.

"Not found" (None) is our addition, needed wherever the marker can be hidden:
only candidates within ``max_distance`` of the prototype count, and fewer than
``min_pixels`` of them means the marker is not in the frame.
"""
from __future__ import annotations

import os
from typing import NamedTuple

import numpy as np

from cpgjax.errors import InputError


class Detector(NamedTuple):
    prototype: np.ndarray  # (3,) float RGB in 0..255
    top: int = 100  # candidate pixels whose median is the position
    max_distance: float = 0.12  # colour distance beyond which a pixel is no candidate
    min_pixels: int = 30  # fewer candidates than this: not found
    space: str = "chroma"  # "chroma": rgb/(r+g+b), blind to brightness; "rgb": raw, 0..255
    min_brightness: float = 60.0  # r+g+b below this is too dark to have a colour (chroma only)
    position: str = "median"  # "median" of the top candidates (the seed's); "centroid": mean of every pixel within max_distance


def _distances(img: np.ndarray, det: Detector) -> np.ndarray:
    """Every pixel's squared colour distance to the prototype, [H * W] float32 (inf where too dark to have a
    colour). Channel planes, worked in place: a sum over the 3-long last axis of [H * W, 3] and a fresh array
    for each step took 20x as long (26 ms against 1.3 ms a 640x480 frame, to the same bits)."""
    h, w, _ = img.shape
    x = np.empty((3, h * w), np.float32)
    x.reshape(3, h, w)[...] = np.moveaxis(img, -1, 0)  # whatever the frame's strides (BGR read as RGB)
    proto = np.asarray(det.prototype, np.float32)
    total = x[0] + x[1]
    total += x[2]
    if det.space == "chroma":
        np.divide(x, np.maximum(total, np.float32(1.0)), out=x)
        proto = proto / max(np.float32(proto.sum()), np.float32(1.0))
    np.subtract(x, proto[:, None], out=x)
    np.square(x, out=x)
    dist = x[0] + x[1]
    dist += x[2]
    if det.space == "chroma":
        dist[total < det.min_brightness] = np.inf
    return dist


def prototype_from_samples(samples) -> np.ndarray:
    """Per-channel median of marker colour samples [N, 3] (RGB 0..255)."""
    s = np.asarray(samples, np.float64)
    if s.ndim != 2 or s.shape[1] != 3 or len(s) == 0:
        raise InputError(f"marker colour samples have shape {s.shape}: give [N, 3] RGB values")
    if not np.all(np.isfinite(s)):
        raise InputError("marker colour samples contain NaN or inf: drop those samples")
    return np.median(s, axis=0)


def _as_detector(prototype) -> Detector:
    if isinstance(prototype, Detector):
        return prototype
    p = np.asarray(prototype, np.float64)
    if p.shape != (3,):
        raise InputError(f"marker prototype has shape {p.shape}: give one RGB colour (3 numbers)")
    return Detector(p)


def detect(frame, prototype) -> tuple[float, float] | None:
    """(u, v) pixel of the marker (column, row; pixel centres at integers), or
    None when fewer than ``min_pixels`` pixels are close to the prototype."""
    det = _as_detector(prototype)
    img = np.asarray(frame)
    if img.ndim != 3 or img.shape[2] != 3:
        raise InputError(f"frame has shape {img.shape}: expected an RGB image [H, W, 3]")
    if det.space not in ("chroma", "rgb"):
        raise InputError(f"detector colour space {det.space!r} is unknown: use 'chroma' or 'rgb'")
    if det.position not in ("median", "centroid"):
        raise InputError(f"detector position {det.position!r} is unknown: use 'median' or 'centroid'")
    dist = _distances(img, det)
    close = np.flatnonzero(dist <= det.max_distance**2)
    k = min(det.top, dist.size)
    idx = close  # fewer than k close pixels: the k-th closest lies beyond max_distance, and they all count
    if close.size >= k:
        # The k closest pixels, and every pixel tied with the k-th: picking k of them by index would favour
        # the top rows of a flat-coloured marker.
        near = dist[close]
        idx = close[near <= np.partition(near, k - 1)[k - 1]]
    if idx.size < det.min_pixels:
        return None
    if det.position == "centroid":
        idx = close
        rows, cols = np.divmod(idx, img.shape[1])
        return float(cols.mean()), float(rows.mean())
    rows, cols = np.divmod(idx, img.shape[1])
    return float(np.median(cols)), float(np.median(rows))


def track_video(path, prototype, max_frames: int | None = None) -> np.ndarray:
    """Marker track of a video file: [T, 2] (u, v) with NaN rows where the
    marker was not found."""
    import cv2  # OpenCV only when a video is read: detection on frames needs none

    if not os.path.isfile(path):
        raise InputError(f"no video file at {path}: pass the path of a recorded video")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise InputError(f"OpenCV cannot open {path}: is it a video in a format FFmpeg reads?")
    out = []
    try:
        while max_frames is None or len(out) < max_frames:
            ok, bgr = cap.read()
            if not ok:
                break
            uv = detect(bgr[:, :, ::-1], prototype)
            out.append((np.nan, np.nan) if uv is None else uv)
    finally:
        cap.release()
    if not out:
        raise InputError(f"{path} holds no readable frames: record the video again")
    return np.asarray(out, np.float64)
