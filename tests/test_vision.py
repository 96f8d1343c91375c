"""Marker detection: synthetic images with known answers, a real video file,
and rendered MuJoCo frames against the exact projection."""
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2
import numpy as np
import pytest

from cpgjax.errors import InputError
from cpgjax.vision import Detector, detect, prototype_from_samples, track_video

RED = np.array([220.0, 20.0, 25.0])


# A disc of ~130 px: the 100 candidates cover most of it, so their median is
# its centre (a much larger disc adds sampling noise of its own).
def _scene(rng, centre, radius=6.5, shape=(480, 640), marker=True):
    img = rng.integers(40, 140, size=shape + (3,)).astype(np.uint8)  # textured background
    if marker:
        yy, xx = np.mgrid[: shape[0], : shape[1]]
        inside = (xx - centre[0]) ** 2 + (yy - centre[1]) ** 2 <= radius**2
        img[inside] = np.clip(RED + rng.normal(0, 6, (inside.sum(), 3)), 0, 255).astype(np.uint8)
    return img


def test_prototype_is_the_median_of_samples():
    rng = np.random.default_rng(0)
    light = rng.uniform(0.7, 1.3, (50, 1))
    samples = RED * light
    proto = prototype_from_samples(samples)
    assert np.allclose(proto, np.median(samples, axis=0))
    with pytest.raises(InputError):
        prototype_from_samples(np.zeros((4, 2)))


def test_detect_synthetic_known_centres():
    rng = np.random.default_rng(1)
    errs = []
    for _ in range(40):
        c = rng.uniform([30, 30], [610, 450])
        uv = detect(_scene(rng, c), RED)
        assert uv is not None
        errs.append(np.hypot(uv[0] - c[0], uv[1] - c[1]))
    assert max(errs) < 1.5 and np.mean(errs) < 0.7  # medians of whole pixels


def test_detect_reports_not_found_when_hidden():
    rng = np.random.default_rng(2)
    for _ in range(10):
        assert detect(_scene(rng, (0, 0), marker=False), RED) is None
    # A sliver of marker (fewer pixels than min_pixels) is not a detection either.
    assert detect(_scene(rng, (200, 200), radius=2.0), RED) is None


def _rule(img, det):
    """The module docstring's rule, written plainly over [H * W, 3] pixels (the oracle for the fast planes)."""
    flat = img.reshape(-1, 3).astype(np.float32)
    colour = (lambda x: x) if det.space == "rgb" else (lambda x: x / np.maximum(x.sum(1, keepdims=True), 1.0))
    dist = np.sum((colour(flat) - colour(np.float32(det.prototype)[None])) ** 2, axis=1)
    if det.space == "chroma":
        dist[flat.sum(1) < det.min_brightness] = np.inf
    kth = np.sort(dist)[min(det.top, dist.size) - 1]
    if np.count_nonzero(dist <= min(kth, det.max_distance**2)) < det.min_pixels:
        return None
    idx = np.flatnonzero(dist <= (det.max_distance**2 if det.position == "centroid" else min(kth, det.max_distance**2)))
    rows, cols = np.divmod(idx, img.shape[1])
    return (cols.mean(), rows.mean()) if det.position == "centroid" else (np.median(cols), np.median(rows))


def test_detect_follows_its_rule_on_ties_shade_dark_pixels_and_slivers():
    """Flat-coloured markers (every pixel tied with the 100th), a marker half in shade, dark pixels, slivers
    just under and over ``min_pixels``, strided (BGR-reversed) frames: the same answer as the rule."""
    rng = np.random.default_rng(7)
    dets = [Detector(RED), Detector(RED, position="centroid"), Detector(RED, space="rgb", max_distance=40.0),
            Detector(RED, top=20, position="centroid"), Detector(RED, min_brightness=200.0)]
    found = 0
    for i in range(30):
        centre = rng.uniform([20, 20], [300, 220])
        img = _scene(rng, centre, radius=[1.5, 3.0, 6.5, 12.0][i % 4], shape=(240, 320))
        if i % 3 == 0:
            img[img[..., 0] > 150] = RED.astype(np.uint8)  # flat: ties at the k-th candidate
        if i % 5 == 1:
            img[: int(centre[1])] //= 3  # shade (and dark pixels) down to the marker's middle
        frame = img[:, :, ::-1][:, :, ::-1] if i % 2 else img  # a strided view too
        for det in dets:
            want, got = _rule(frame, det), detect(frame, det)
            assert (want is None) == (got is None), (i, det)
            if want is not None:
                found += 1
                assert got == pytest.approx(want, abs=1e-9), (i, det)
    assert 0.3 * 30 * len(dets) < found < 30 * len(dets)  # both answers were met


def test_detect_rejects_bad_frames():
    with pytest.raises(InputError):
        detect(np.zeros((10, 10)), RED)
    with pytest.raises(InputError):
        detect(np.zeros((10, 10, 3), np.uint8), [1, 2])


def test_track_video_file(tmp_path):
    rng = np.random.default_rng(3)
    path = str(tmp_path / "palm.avi")
    w = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), 20, (640, 480))
    assert w.isOpened()
    truth = []
    for t in range(20):
        c = (320 + 100 * np.cos(t / 3), 240 + 80 * np.sin(t / 3))
        hidden = t in (5, 6)
        truth.append((np.nan, np.nan) if hidden else c)
        w.write(_scene(rng, c, marker=not hidden)[:, :, ::-1].copy())
    w.release()
    track = track_video(path, Detector(RED))
    truth = np.array(truth)
    assert track.shape == (20, 2)
    assert np.array_equal(np.isnan(track[:, 0]), np.isnan(truth[:, 0]))
    ok = ~np.isnan(truth[:, 0])
    assert np.abs(track[ok] - truth[ok]).max() < 1.5  # JPEG blurs the rim a little
    with pytest.raises(InputError):
        track_video(str(tmp_path / "missing.avi"), RED)


@pytest.mark.slow
def test_detect_rendered_frames_against_projection():
    from cpgjax.marionette import env as menv
    from cpgjax.vision.accuracy import rendered_detection

    r = rendered_detection(menv.make(), 60, seed=4)
    assert r["visible"] >= 20 and r["hidden"] >= 3
    assert r["within_tol"] >= 0.99 and r["tol_px"] == 2.0
    assert r["hidden_reported"] == 0
