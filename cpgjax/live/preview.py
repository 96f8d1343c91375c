"""The preview video: every frame the camera gave, with the desired path (white),
the trail of kept markers (green), the temporary goal (yellow) and the marker
found in that frame (a red cross) drawn on it. Motion-JPEG in an AVI, written
frame by frame, so a run cut short still leaves a video FFmpeg plays."""
from __future__ import annotations

import threading

import numpy as np


QUALITY = 50  # JPEG quality of the preview's frames: ~4 MB a minute at VGA, 15 fps


class FrameFile:
    """A Motion-JPEG AVI written frame by frame from the camera's thread, opened at the first frame's size;
    ``write`` after ``close`` does nothing (the camera may still be delivering)."""

    def __init__(self, path: str, fps: float, quality: int | None = None):
        self.file, self.fps, self.quality = path, float(fps), quality
        self.writer = None
        self.lock = threading.Lock()
        self.closed = False

    def write(self, bgr, size, draw=None) -> bool:
        """``bgr`` (through ``draw(bgr)`` first, under the lock) appended; False once closed."""
        import cv2  # OpenCV only when a video is written

        with self.lock:
            if self.closed:
                return False
            if self.writer is None:
                self.writer = cv2.VideoWriter(self.file, cv2.VideoWriter_fourcc(*"MJPG"), self.fps, tuple(size))
                if self.quality is not None:
                    self.writer.set(cv2.VIDEOWRITER_PROP_QUALITY, self.quality)
            self.writer.write(bgr if draw is None else draw(bgr))
            return True

    def close(self) -> None:
        with self.lock:
            self.closed = True
            if self.writer is not None:
                self.writer.release()


class Preview:
    def __init__(self, path: str, fps: float, path_px):
        self.out = FrameFile(path, fps, QUALITY)
        self.path_px = np.round(np.asarray(path_px)).astype(np.int32).reshape(-1, 1, 2)
        self.trail: list = []  # kept markers (u, v): the babbling appends, the camera thread draws
        self.goal = None

    def on_frame(self, frame, bgr) -> None:
        self.out.write(bgr, frame.size, lambda img: self.draw(frame, img))

    def draw(self, frame, bgr):
        """The frame with the path, the trail, the goal and the marker found drawn on it."""
        import cv2  # OpenCV only when a preview is written

        img = bgr.copy()
        cv2.polylines(img, [self.path_px], True, (255, 255, 255), 1, cv2.LINE_AA)
        trail = list(self.trail)
        if len(trail) > 1:
            cv2.polylines(img, [np.round(np.asarray(trail)).astype(np.int32).reshape(-1, 1, 2)], False, (0, 200, 0), 1, cv2.LINE_AA)
        if self.goal is not None:
            cv2.circle(img, tuple(int(round(x)) for x in self.goal), 4, (0, 220, 255), 1, cv2.LINE_AA)
        if frame.uv is not None:
            cv2.drawMarker(img, tuple(int(round(x)) for x in frame.uv), (0, 0, 255), cv2.MARKER_CROSS, 10, 1)
        return img

    def close(self) -> None:
        self.out.close()
