"""The live view's render loop: which frame to render next, at what size, and whether to show it.

A browser's camera moves continuously; a frame of this project's field takes ~0.1-1 s on a
CPU. ``LiveView`` holds the latest camera of each viewer (``request``) and ``step`` renders the
next frame for it, through ``render(camera, width, height) -> image``, on the thread that calls
``step`` (one thread owns every Mitsuba call):

- **moving** (the camera changed within ``settle`` seconds): the frame is drawn at the height
  that keeps ``fps`` frames per second at the measured rate of pixels per second (a running
  mean over frames; times ``share``, the part of the time frames may take, where the thread
  also trains), rounded down to one of ``HEIGHTS`` (a few sizes, so that Dr.Jit compiles a
  few kernels, not one per size) and at least ``min_height``;
- **at rest**: once, at full size (``max_width`` wide, capped by the viewer's own width);
- a frame whose camera moved while it rendered is **stale**: dropped, not shown.

Poses: viser's camera is OpenCV's (x right, y down, looking down +z) as a unit quaternion
(w, x, y, z) and a position; ``opencv_to_gl`` gives the OpenGL camera-to-world this project
renders (x right, y up, looking down -z), in the same (the data's) coordinates.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np

HEIGHTS = (96, 128, 192, 256, 384, 512, 768, 1024)   # the moving frame's heights


@dataclass(frozen=True)
class Camera:
    """A viewer's camera: ``c2w`` (4, 4) OpenGL, ``fov_y`` radians, ``aspect`` width / height."""
    c2w: tuple
    fov_y: float
    aspect: float

    @classmethod
    def of(cls, c2w, fov_y: float, aspect: float) -> "Camera":
        return cls(tuple(np.asarray(c2w, np.float64).ravel().round(9)), float(fov_y), float(aspect))

    @property
    def pose(self) -> np.ndarray:
        return np.array(self.c2w).reshape(4, 4)

    @property
    def fov_x(self) -> float:
        return 2.0 * float(np.arctan(np.tan(self.fov_y / 2.0) * self.aspect))


def quaternion_to_matrix(wxyz) -> np.ndarray:
    w, x, y, z = np.asarray(wxyz, np.float64) / np.linalg.norm(wxyz)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def matrix_to_quaternion(r) -> np.ndarray:
    """(w, x, y, z) of a rotation matrix (3, 3), w >= 0 (Shepperd's method)."""
    r = np.asarray(r, np.float64)
    t = np.trace(r)
    if t > 0:
        s = 2.0 * np.sqrt(1.0 + t)
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
        q = [0.0] * 4
        q[0], q[1 + i] = (r[k, j] - r[j, k]) / s, 0.25 * s
        q[1 + j], q[1 + k] = (r[j, i] + r[i, j]) / s, (r[k, i] + r[i, k]) / s
    q = np.array(q)
    return q if q[0] >= 0 else -q


_FLIP = np.diag([1.0, -1.0, -1.0])   # OpenCV camera axes <-> OpenGL's


def opencv_to_gl(wxyz, position) -> np.ndarray:
    """OpenGL camera-to-world (4, 4) of an OpenCV camera (viser's) at ``position``."""
    c2w = np.eye(4)
    c2w[:3, :3] = quaternion_to_matrix(wxyz) @ _FLIP
    c2w[:3, 3] = position
    return c2w


def gl_to_opencv(c2w) -> tuple:
    """(wxyz, position) of an OpenGL camera-to-world, as viser places cameras and frustums."""
    c2w = np.asarray(c2w, np.float64)
    return matrix_to_quaternion(c2w[:3, :3] @ _FLIP), c2w[:3, 3].copy()


class LiveView:
    """The render loop of one viewer (the module's rules). ``render(camera, width, height)``
    returns the image; ``show(image, camera, full)`` displays it; ``clock`` gives seconds."""

    def __init__(self, render, show, fps: float = 10.0, max_width: int = 512, min_height: int = 96,
                 settle: float = 0.3, clock=time.perf_counter, wake: threading.Event | None = None):
        self.render, self.show, self.clock = render, show, clock
        self.fps, self.max_width, self.min_height, self.settle = fps, max_width, min_height, settle
        self.pixels_per_second = None   # the running mean rate, measured
        self.share = 1.0                 # of the time frames may take (less while training)
        self._lock = threading.Lock()
        self._wanted = None              # (camera, the viewer's width in pixels or None)
        self._moved_at = -np.inf
        self._shown = None               # (camera, full) of the last frame shown
        self.wake = wake or threading.Event()   # set when there may be work

    def request(self, camera: Camera, viewer_width: int | None = None) -> None:
        """The viewer's camera is now ``camera`` (called from any thread)."""
        with self._lock:
            if self._wanted is None or self._wanted[0] != camera:
                self._moved_at = self.clock()
            self._wanted = (camera, viewer_width)
        self.wake.set()

    def refresh(self) -> None:
        """Render the current camera again at full size (what is shown changed: a setting)."""
        with self._lock:
            self._shown = None
        self.wake.set()

    def full_size(self, camera: Camera, viewer_width: int | None) -> tuple:
        width = min(self.max_width, viewer_width or self.max_width)
        return width, max(1, round(width / camera.aspect))

    def moving_size(self, camera: Camera, viewer_width: int | None) -> tuple:
        """The moving frame's (width, height): ``fps`` at the measured rate, on ``HEIGHTS``."""
        full_w, full_h = self.full_size(camera, viewer_width)
        if self.pixels_per_second is None:
            height = self.min_height
        else:
            fit = np.sqrt(self.share * self.pixels_per_second / self.fps / camera.aspect)
            height = max([h for h in HEIGHTS if h <= fit], default=self.min_height)
        height = min(max(height, self.min_height), full_h)
        return max(1, round(height * camera.aspect)), height

    def step(self) -> str:
        """Render what is due: "idle" (nothing), "moving", "full" or "stale" (dropped)."""
        with self._lock:
            if self._wanted is None:
                return "idle"
            camera, viewer_width = self._wanted
            moving = self.clock() - self._moved_at < self.settle
            if self._shown == (camera, not moving):   # shown already (moving: until it rests)
                return "idle"
        width, height = (self.moving_size if moving else self.full_size)(camera, viewer_width)
        t0 = self.clock()
        image = self.render(camera, width, height)
        seconds = max(self.clock() - t0, 1e-6)
        rate = width * height / seconds
        self.pixels_per_second = rate if self.pixels_per_second is None else 0.5 * (self.pixels_per_second + rate)
        with self._lock:
            if self._wanted[0] != camera and not moving:
                return "stale"
            self._shown = (camera, not moving)
        self.show(image, camera, not moving)
        return "moving" if moving else "full"

    def due_in(self) -> float:
        """Seconds until ``step`` has work (0: now; inf: until a camera arrives)."""
        with self._lock:
            if self._wanted is None or self._shown == (self._wanted[0], True):
                return np.inf
            if self._shown == (self._wanted[0], False):   # shown moving: full once it rests
                return max(0.0, self._moved_at + self.settle - self.clock())
            return 0.0
