"""The preview video: every frame the camera gave, with the desired path (white),
the trail of kept markers (green), the temporary goal (yellow) and the marker
found in that frame (a red cross) drawn on it. Motion-JPEG in an AVI, written
frame by frame, so a run cut short still leaves a video FFmpeg plays."""
from __future__ import annotations

import threading

import numpy as np


QUALITY = 50  # JPEG quality of the preview's frames: ~4 MB a minute at VGA, 15 fps


class Preview:
    def __init__(self, path: str, fps: float, path_px):
        self.file, self.fps = path, float(fps)
        self.path_px = np.round(np.asarray(path_px)).astype(np.int32).reshape(-1, 1, 2)
        self.trail: list = []  # kept markers (u, v): the babbling appends, the camera thread draws
        self.goal = None
        self.writer = None
        self.lock = threading.Lock()
        self.closed = False

    def on_frame(self, frame, bgr) -> None:
        import cv2  # OpenCV only when a preview is written

        with self.lock:
            if self.closed:
                return
            if self.writer is None:
                self.writer = cv2.VideoWriter(self.file, cv2.VideoWriter_fourcc(*"MJPG"), self.fps, frame.size)
                self.writer.set(cv2.VIDEOWRITER_PROP_QUALITY, QUALITY)
            img = bgr.copy()
            cv2.polylines(img, [self.path_px], True, (255, 255, 255), 1, cv2.LINE_AA)
            trail = list(self.trail)
            if len(trail) > 1:
                cv2.polylines(img, [np.round(np.asarray(trail)).astype(np.int32).reshape(-1, 1, 2)], False, (0, 200, 0), 1, cv2.LINE_AA)
            if self.goal is not None:
                cv2.circle(img, tuple(int(round(x)) for x in self.goal), 4, (0, 220, 255), 1, cv2.LINE_AA)
            if frame.uv is not None:
                cv2.drawMarker(img, tuple(int(round(x)) for x in frame.uv), (0, 0, 255), cv2.MARKER_CROSS, 10, 1)
            self.writer.write(img)

    def close(self) -> None:
        with self.lock:
            self.closed = True
            if self.writer is not None:
                self.writer.release()
