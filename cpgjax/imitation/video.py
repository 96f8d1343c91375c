"""Writing the camera's frames to mp4: a video file that appears only when complete, and filming a run."""
from __future__ import annotations

from typing import Callable

import numpy as np

from cpgjax import files
from cpgjax.errors import InputError
from cpgjax.marionette import env as menv
from cpgjax.marionette import puppet


class VideoWriter:
    """An mp4 (mp4v) written to a temporary file beside ``path`` and renamed
    into place on ``close()``, so a failed run leaves no half-written video."""

    def __init__(self, path: str, fps: float, size: tuple[int, int]):
        import cv2  # OpenCV only when a video is written

        self._file = files.atomic_path(path)  # entered here, left by close() or abort()
        self.tmp = self._file.__enter__()
        self.path, self.size = path, tuple(size)
        self._w = cv2.VideoWriter(self.tmp, cv2.VideoWriter_fourcc(*"mp4v"), float(fps), self.size)
        if not self._w.isOpened():
            self.abort()
            raise InputError("OpenCV cannot write mp4 video here (no mp4v encoder): install an OpenCV build with FFmpeg")
        self.frames = 0

    def write(self, rgb: np.ndarray):
        if rgb.shape[1::-1] != self.size:
            raise ValueError(f"frame {rgb.shape} does not match the video size {self.size}")
        self._w.write(np.ascontiguousarray(rgb[:, :, ::-1]))
        self.frames += 1

    def close(self):
        self._w.release()
        self._file.__exit__(None, None, None)

    def abort(self):
        self._w.release()
        err = RuntimeError("video aborted")
        self._file.__exit__(RuntimeError, err, None)  # removes the temporary file, leaves the target as it was

    def __enter__(self):
        return self

    def __exit__(self, exc_type, *_):
        if exc_type is None:
            self.close()
        else:
            self.abort()


def film(env: menv.Env, run: Callable, video_path: str, fps: float | None = None, frames: int | None = None, progress=None):
    """Render every frame that ``run(on_frame)`` produces into ``video_path``;
    returns what ``run`` returns. ``progress`` (a tqdm bar) is advanced per frame."""
    fps = 1.0 / env.config.control_dt if fps is None else fps
    with puppet.FrameRenderer(env.mj_model) as r, VideoWriter(video_path, fps, puppet.camera_size(env.mj_model)) as w:
        def on_frame(data):
            w.write(r.render(data))
            if progress is not None:
                progress.update(1)

        return run(on_frame)
