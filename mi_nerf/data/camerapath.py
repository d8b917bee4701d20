"""Camera paths: nerfstudio's camera-path JSON, and the default path of a dataset's cameras.

The file is nerfstudio's (its viewer writes it, ``ns-render camera-path`` reads it)::

    {"camera_type": "perspective", "render_width": W, "render_height": H, "fps": F, "seconds": S,
     "camera_path": [{"camera_to_world": [16 numbers, a 4x4 row by row], "fov": 50.0, "aspect": 1.5}, ...],
     "keyframes": [...], ...}

``fov`` is the vertical field of view in degrees (as three.js and nerfstudio count it),
``camera_to_world`` an OpenGL camera (x right, y up, looking down -z) in the *data's*
coordinates: those of its transforms files, which are also the coordinates this project's
renders and exports come back in (nerfstudio's own files hold poses in its normalised
frame). The frames are the path's, one per entry, at ``fps`` (or len / ``seconds``); every
other key (the editor's keyframes, smoothness, crop) is kept and written back unchanged.

``default_path`` makes the path a dataset's novel views follow: an orbit for an object seen
all round, otherwise a smooth closed path fitted to the cameras themselves (nerfstudio's
interpolated path, mip-NeRF 360's fitted one), upright and looking where they look, so that
no frame looks at what no camera saw.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError, MissingFileError
from . import cameras
from .images import atomic_write_text

# Azimuth gap (degrees) under which the cameras count as all round the object.
ALL_ROUND_GAP = 90.0
# Harmonics of the smooth path fitted to the cameras (``through_cameras``).
HARMONICS = 3


@dataclass
class CameraPath:
    """N frames: ``poses`` (N, 4, 4) OpenGL camera-to-world in the data's coordinates, ``fov``
    (N,) vertical degrees, one image size, ``fps``; ``extra``: the file's other keys."""
    poses: np.ndarray
    fov: np.ndarray
    width: int
    height: int
    fps: float
    extra: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.poses)

    @property
    def seconds(self) -> float:
        return len(self) / self.fps

    def camera_angle_x(self, i: int) -> float:
        """Frame i's horizontal field of view, radians (the width's share of the vertical)."""
        return 2.0 * math.atan(math.tan(math.radians(self.fov[i]) / 2.0) * self.width / self.height)

    def resized(self, width: int | None) -> "CameraPath":
        """The same path at ``width`` pixels (the height follows the aspect; None: as it is)."""
        if width is None or width == self.width:
            return self
        height = max(1, round(self.height * width / self.width))
        return CameraPath(self.poses, self.fov, width, height, self.fps, self.extra)

    def to_json(self) -> dict:
        aspect = self.width / self.height
        frames = [{"camera_to_world": [float(v) for v in p.ravel()], "fov": float(f), "aspect": aspect}
                  for p, f in zip(self.poses, self.fov)]
        return {**self.extra, "camera_type": "perspective", "render_width": self.width,
                "render_height": self.height, "fps": self.fps, "seconds": self.seconds, "camera_path": frames}


def read(path) -> CameraPath:
    """The camera path in nerfstudio's JSON at ``path``; bad input names the file and key."""
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"camera path {path} does not exist")
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"camera path {path} is not JSON: {e}") from None
    if not isinstance(doc, dict):
        raise InputError(f"camera path {path} must hold a JSON object")
    return from_json(doc, path)


def from_json(doc: dict, source) -> CameraPath:
    """A camera path of nerfstudio's JSON object ``doc`` (read from ``source``, for errors)."""
    kind = doc.get("camera_type", "perspective")
    if kind != "perspective":
        raise InputError(f"camera path {source}: camera_type {kind!r} is not supported (only perspective)")
    frames = doc.get("camera_path")
    if not isinstance(frames, list):
        raise InputError(f"camera path {source} has no 'camera_path' list of frames")
    if not frames:
        raise InputError(f"camera path {source} has no frames ('camera_path' is empty)")
    width, height = (_positive(doc, key, source, int) for key in ("render_width", "render_height"))
    poses, fov = [], []
    for i, frame in enumerate(frames):
        m = np.asarray(frame.get("camera_to_world") if isinstance(frame, dict) else None, dtype=object)
        try:
            m = np.asarray(m, np.float64).reshape(4, 4)
        except (TypeError, ValueError):
            raise InputError(f"camera path {source}: camera_path[{i}].camera_to_world must be 16 numbers") from None
        if not np.all(np.isfinite(m)) or not np.allclose(m[3], [0, 0, 0, 1], atol=1e-6):
            raise InputError(f"camera path {source}: camera_path[{i}].camera_to_world is not a finite pose")
        f = frame.get("fov")
        if not isinstance(f, (int, float)) or not 0.0 < f < 180.0:
            raise InputError(f"camera path {source}: camera_path[{i}].fov must be a vertical field of view "
                             f"in degrees, in (0, 180), not {f!r}")
        poses.append(m)
        fov.append(float(f))
    if isinstance(doc.get("fps"), (int, float)) and doc["fps"] > 0:
        fps = float(doc["fps"])
    elif isinstance(doc.get("seconds"), (int, float)) and doc["seconds"] > 0:
        fps = len(frames) / float(doc["seconds"])
    else:
        raise InputError(f"camera path {source} needs a positive 'fps' (or 'seconds')")
    known = {"camera_type", "render_width", "render_height", "fps", "seconds", "camera_path"}
    return CameraPath(np.stack(poses), np.array(fov), width, height, fps,
                      {k: v for k, v in doc.items() if k not in known})


def _positive(doc: dict, key: str, source, kind):
    value = doc.get(key)
    if not isinstance(value, (int, float)) or isinstance(value, bool) or value <= 0 or kind(value) != value:
        raise InputError(f"camera path {source}: {key!r} must be a positive whole number, not {value!r}")
    return kind(value)


def write(path, camera_path: CameraPath) -> None:
    """Write ``camera_path`` as nerfstudio's JSON (atomically)."""
    atomic_write_text(path, json.dumps(camera_path.to_json(), indent=1))


def from_keyframes(poses, fov: float, width: int, height: int, seconds: float, fps: float) -> CameraPath:
    """A path of round(``seconds`` * ``fps``) frames through keyframe cameras (K, 4, 4), evenly
    in time: positions linear between keyframes, rotations along the shortest arc (slerp)."""
    poses = np.asarray(poses, np.float64)
    frames = max(2, round(seconds * fps))
    u = np.linspace(0.0, len(poses) - 1, frames)
    out = []
    for x in u:
        k = min(int(x), len(poses) - 2)
        a, b, f = poses[k], poses[k + 1], x - k
        m = np.eye(4)
        m[:3, :3] = _slerp(a[:3, :3], b[:3, :3], f)
        m[:3, 3] = (1 - f) * a[:3, 3] + f * b[:3, 3]
        out.append(m)
    keys = [{"matrix": k.ravel().tolist(), "fov": float(fov), "aspect": width / height} for k in poses]
    return CameraPath(np.stack(out), np.full(frames, fov), width, height, frames / seconds, {"keyframes": keys})


def keyframes_of(camera_path: CameraPath, most: int = 8) -> np.ndarray:
    """(K, 4, 4) the keyframes an editor resumes from: those ``from_keyframes`` kept (each
    ``matrix`` 16 numbers, an OpenGL camera-to-world row by row in the data's coordinates),
    else up to ``most`` of the path's frames, evenly, its first and last among them."""
    kept = camera_path.extra.get("keyframes")
    try:
        poses = np.array([np.asarray(k["matrix"], np.float64).reshape(4, 4) for k in kept])
        if len(poses) >= 2 and np.all(np.isfinite(poses)):
            return poses
    except (TypeError, KeyError, ValueError):
        pass   # another editor's keyframes (nerfstudio's are in its own coordinates)
    pick = np.unique(np.round(np.linspace(0, len(camera_path) - 1, min(most, len(camera_path)))).astype(int))
    return camera_path.poses[pick]


def _slerp(ra, rb, f: float) -> np.ndarray:
    """The rotation a fraction ``f`` of the way from ``ra`` to ``rb`` (3, 3), about their axis."""
    rel = ra.T @ rb
    angle = math.acos(float(np.clip((np.trace(rel) - 1.0) / 2.0, -1.0, 1.0)))
    if angle < 1e-9:
        return ra.copy()
    axis = np.array([rel[2, 1] - rel[1, 2], rel[0, 2] - rel[2, 0], rel[1, 0] - rel[0, 1]])
    if np.linalg.norm(axis) < 1e-9:   # a half turn: the axis from the symmetric part
        axis = np.linalg.eigh(rel + rel.T)[1][:, -1]
    axis /= np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    t = f * angle
    return ra @ (np.eye(3) + math.sin(t) * k + (1 - math.cos(t)) * k @ k)


def default_path(split, frames: int = 36, fps: float = 12.0) -> CameraPath:
    """The novel views of ``split``'s cameras (a ``split.Split``, its training views): an orbit
    (``orbit``) where they surround the field's centre (no gap in their azimuths about its up
    axis over ``ALL_ROUND_GAP`` degrees), else ``through_cameras``; at the split's image size
    and field of view, in the data's coordinates."""
    field_poses = split.field_poses
    positions = field_poses[:, :3, 3]
    if _azimuth_gap(positions) <= ALL_ROUND_GAP:
        path = orbit(frames, positions)
    else:
        path = through_cameras(field_poses, frames)
    fov = math.degrees(2.0 * math.atan(math.tan(split.camera_angle_x / 2.0) * split.height / split.width))
    return CameraPath(split.frame.poses_to_world(path), np.full(frames, fov), split.width, split.height, fps)


def _azimuth_gap(positions) -> float:
    """The largest gap, degrees, between the azimuths about +Z of ``positions`` (N, 3)."""
    az = np.sort(np.degrees(np.arctan2(positions[:, 1], positions[:, 0])))
    return float(np.max(np.diff(np.concatenate([az, az[:1] + 360.0]))))


def orbit(frames: int, positions) -> np.ndarray:
    """(frames, 4, 4) field-frame cameras on a circle about +Z at the cameras' median distance
    and elevation (between 10 and 60 degrees), looking at the centre."""
    r = np.linalg.norm(positions, axis=1)
    elevation = float(np.clip(np.degrees(np.median(np.arcsin(positions[:, 2] / r))), 10.0, 60.0))
    return np.stack(cameras.orbit_poses(frames, float(np.median(r)), elevation))


def through_cameras(field_poses, frames: int, harmonics: int = HARMONICS) -> np.ndarray:
    """(frames, 4, 4) a smooth closed path fitted to field-frame cameras (N, 4, 4): ordered by
    azimuth about +Z from their widest gap, their positions and view directions there and back
    again (a sequence of 2N, even and periodic) are fitted by least squares with ``harmonics``
    cosines (a smooth turn at both ends), sampled at ``frames`` even times over the period;
    each frame looks along the fitted direction, upright (+Z, the cameras' up)."""
    positions, forward = field_poses[:, :3, 3], -field_poses[:, :3, 2]
    az = np.degrees(np.arctan2(positions[:, 1], positions[:, 0]))
    order = np.argsort(az)
    gaps = np.diff(np.concatenate([az[order], az[order][:1] + 360.0]))
    order = np.roll(order, -(int(np.argmax(gaps)) + 1))   # start after the widest gap
    seq = np.concatenate([order, order[::-1]])
    n = len(seq)
    basis = lambda tau: np.cos(2.0 * np.pi * np.outer(tau, np.arange(harmonics + 1)))  # noqa: E731
    fit = np.linalg.lstsq(basis((np.arange(n) + 0.5) / n), np.concatenate([positions[seq], forward[seq]], 1),
                          rcond=None)[0]
    values = basis(np.arange(frames) / frames) @ fit
    return np.stack([_upright(p, d) for p, d in zip(values[:, :3], values[:, 3:])])


def _upright(eye, direction) -> np.ndarray:
    """An OpenGL camera-to-world at ``eye`` looking along ``direction``, its x axis level."""
    d = direction / np.linalg.norm(direction)
    if abs(d[2]) > 0.999:  # straight up or down: tilt it to keep an upright frame
        d = np.array([d[0] + 1e-3, d[1], 0.999 * np.sign(d[2])])
    return cameras.look_at(eye, eye + d)
