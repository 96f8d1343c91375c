"""The rig's video stream: MJPEG over HTTP on 127.0.0.1, as a network camera
serves it, so ``cv2.VideoCapture("http://127.0.0.1:PORT/stream.mjpg")``
opens it through OpenCV's FFmpeg backend (its ``mpjpeg`` demuxer).

``GET /stream.mjpg`` answers ``multipart/x-mixed-replace; boundary=...``
with one part per frame (``Content-Type: image/jpeg`` and its
``Content-Length``); each client gets the newest frame as soon as it is
rendered, so a slow client skips frames rather than falling behind (its
socket's send buffer is kept small for the same reason). ``GET /frame.jpg``
answers the newest frame alone. Anything else is 404.

``drop()`` is a camera loss: the listening socket is closed (a new connection
is refused) and every open stream is cut (its reader sees the end).
"""
from __future__ import annotations

import socket
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

from cpgjax.errors import InputError
from cpgjax.rig.config import FRAME_PATH, HOST, STREAM_PATH

BOUNDARY = "cpgjaxframe"
SEND_BUFFER = 64 * 1024  # bytes (the kernel doubles it): a few VGA JPEGs at most wait in a slow client's socket


class FrameHub:
    """The newest JPEG frame and its ``FrameInfo``; writers publish, readers wait for the next."""

    def __init__(self):
        self._cond = threading.Condition()
        self.seq = 0
        self.jpeg: bytes | None = None
        self.info = None
        self.closed = False
        self.served = 0  # frames written to clients, all clients together

    def publish(self, jpeg: bytes, info) -> None:
        with self._cond:
            self.seq += 1
            self.jpeg, self.info = jpeg, info
            self._cond.notify_all()

    def next(self, after: int, timeout: float = 0.5):
        """(seq, jpeg) of a frame newer than ``after``; None when closed or none came within ``timeout``."""
        with self._cond:
            self._cond.wait_for(lambda: self.closed or (self.seq > after and self.jpeg is not None), timeout)
            if self.closed or self.seq <= after or self.jpeg is None:
                return None
            return self.seq, self.jpeg

    def close(self) -> None:
        with self._cond:
            self.closed = True
            self._cond.notify_all()


class _Handler(BaseHTTPRequestHandler):
    server_version = "cpgjax-rig"
    protocol_version = "HTTP/1.0"

    def log_message(self, *args):  # no access log on stderr: the rig's own lines are what the user reads
        pass

    def do_GET(self):
        path = self.path.split("?", 1)[0]
        hub: FrameHub = self.server.hub
        if path == STREAM_PATH:
            self._stream(hub)
        elif path == FRAME_PATH:
            frame = hub.next(0, timeout=2.0)
            if frame is None:
                self.send_error(503, "no frame yet")
                return
            self._headers("image/jpeg", len(frame[1]))
            self.wfile.write(frame[1])
        else:
            self.send_error(404, f"the rig serves {STREAM_PATH} and {FRAME_PATH}")

    def _headers(self, kind: str, length: int | None = None) -> None:
        self.send_response(200)
        self.send_header("Content-Type", kind)
        self.send_header("Cache-Control", "no-cache, no-store")
        self.send_header("Pragma", "no-cache")
        if length is not None:
            self.send_header("Content-Length", str(length))
        self.end_headers()

    def _stream(self, hub: FrameHub) -> None:
        self.connection.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER)
        self._headers(f"multipart/x-mixed-replace; boundary={BOUNDARY}")
        seq = 0
        while not hub.closed:
            frame = hub.next(seq)
            if frame is None:
                continue
            seq, jpeg = frame
            head = f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n\r\n".encode()
            try:
                self.wfile.write(head + jpeg + b"\r\n")
                self.wfile.flush()
            except OSError:  # the client went away, or the stream was dropped
                return
            hub.served += 1


class MjpegServer(ThreadingHTTPServer):
    """One thread per client; ``server_close`` joins them (each stops when the hub closes)."""

    daemon_threads = False
    block_on_close = True
    allow_reuse_address = True

    def __init__(self, hub: FrameHub, port: int):
        self.hub = hub
        self._conns: set = set()
        self._conns_lock = threading.Lock()
        try:
            super().__init__((HOST, port), _Handler)
        except OSError as e:
            raise InputError(f"cannot serve the camera on {HOST}:{port} ({e.strerror or e}); give another --port, or 0 for any free one") from None
        self._thread = threading.Thread(target=self.serve_forever, kwargs={"poll_interval": 0.05}, name="rig-http", daemon=True)
        self.dropped = False

    @property
    def url(self) -> str:
        return f"http://{HOST}:{self.server_address[1]}{STREAM_PATH}"

    def process_request(self, request, client_address):
        with self._conns_lock:
            self._conns.add(request)
        super().process_request(request, client_address)

    def shutdown_request(self, request):
        with self._conns_lock:
            self._conns.discard(request)
        super().shutdown_request(request)

    def start(self) -> None:
        self._thread.start()

    def drop(self) -> None:
        """Refuse new connections and cut the open ones (idempotent)."""
        if self.dropped:
            return
        self.dropped = True
        if self._thread.ident is not None:  # shutdown() waits for serve_forever: only once it has run
            self.shutdown()
        self.socket.close()
        self.hub.close()
        with self._conns_lock:
            conns = list(self._conns)
        for c in conns:
            try:
                c.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        super().server_close()  # joins the client threads

    def close(self) -> None:
        self.drop()
