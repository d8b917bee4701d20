"""The field's frame: the similarity between a dataset's own coordinates and the field's.

A field is trained in one normalised frame whatever the data: the box [-1.5, 1.5]^3
(``BOX``), +Z up, cameras about ``RADIUS`` = 4 from the origin, rays sampled over
[``NEAR``, ``FAR``] = [2, 6]. Every tuned constant (the march's step, the grid's density
threshold, the distortion loss per unit, the hash field's resolutions) is in these units.
A dataset in its own coordinates (a Mitsuba scene at any place, scale and up axis; a
capture's poses around any centre) is mapped into it by

    x_f = s R (x_w - c)          (s > 0 a scale, R a rotation taking the data's up to +Z)

and the map is recorded in the checkpoint, so that renders, evaluation and exports come
back in the data's coordinates. Along a ray, field distances are s times world distances
(t_f = s t_w) and densities 1/s times (sigma_w = s sigma_f): optical depths agree.

A dataset records its frame as ``aabb`` (the world box that maps onto ``BOX``: a cube),
``up`` and ``near``/``far`` (world units) in its ``transforms_*.json``; a dataset without
them (NeRF-synthetic) is already in the field's frame (``Frame.identity()``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputError

BOX = 1.5                 # half size of the field's box
RADIUS = 4.0              # the cameras' distance from the box centre
NEAR, FAR = 2.0, 6.0      # the sampling range along rays, field units
AXES = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0), "+z": (0, 0, 1), "-z": (0, 0, -1)}


def rotation_to_z(up) -> np.ndarray:
    """The smallest rotation (3, 3) that takes the unit vector ``up`` to +Z."""
    u = np.asarray(up, np.float64)
    u = u / np.linalg.norm(u)
    z = np.array([0.0, 0.0, 1.0])
    c = float(u @ z)
    if c < -1.0 + 1e-12:                     # up = -Z: a half turn about X
        return np.diag([1.0, -1.0, -1.0])
    v = np.cross(u, z)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)   # Rodrigues, for unit u and z


def nearest_axis(v) -> np.ndarray:
    """The signed coordinate axis closest to ``v`` (a scene's 'up' is one of six)."""
    v = np.asarray(v, np.float64)
    k = int(np.argmax(np.abs(v)))
    axis = np.zeros(3)
    axis[k] = math.copysign(1.0, v[k])
    return axis


def parse_up(text: str) -> np.ndarray:
    """'+y', '-z', 'y' or '0,1,0' -> a unit vector; errors name ``--up``."""
    key = text.strip().lower()
    key = key if key[:1] in "+-" else "+" + key
    if key in AXES:
        return np.array(AXES[key], np.float64)
    try:
        v = np.array([float(a) for a in text.split(",")], np.float64)
    except ValueError:
        v = np.zeros(0)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) < 1e-9:
        raise InputError(f"--up must be an axis (+x, -x, +y, -y, +z, -z) or three numbers 'x,y,z', not {text!r}")
    return v / np.linalg.norm(v)


@dataclass(frozen=True)
class Frame:
    """x_f = scale * rotation @ (x_w - centre). ``rotation`` (3, 3), ``centre`` (3,) in
    world units, ``scale``: field units per world unit."""
    rotation: np.ndarray
    centre: np.ndarray
    scale: float

    @classmethod
    def identity(cls) -> "Frame":
        return cls(np.eye(3), np.zeros(3), 1.0)

    @classmethod
    def from_box(cls, lo, hi, up=(0.0, 0.0, 1.0)) -> "Frame":
        """The frame that maps the world cube [lo, hi] onto ``BOX`` with ``up`` along +Z."""
        lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        half = 0.5 * (hi - lo)
        return cls(rotation_to_z(up), 0.5 * (lo + hi), BOX / float(np.max(half)))

    @classmethod
    def from_matrix(cls, m) -> "Frame":
        """From a 4x4 world-to-field similarity."""
        m = np.asarray(m, np.float64).reshape(4, 4)
        scale = float(np.cbrt(np.linalg.det(m[:3, :3])))
        rotation = m[:3, :3] / scale
        return cls(rotation, -rotation.T @ m[:3, 3] / scale, scale)

    @property
    def is_identity(self) -> bool:
        return bool(np.allclose(self.matrix, np.eye(4), atol=1e-9))

    @property
    def matrix(self) -> np.ndarray:
        """World to field (4, 4)."""
        m = np.eye(4)
        m[:3, :3] = self.scale * self.rotation
        m[:3, 3] = -self.scale * self.rotation @ self.centre
        return m

    @property
    def inverse(self) -> np.ndarray:
        """Field to world (4, 4)."""
        m = np.eye(4)
        m[:3, :3] = self.rotation.T / self.scale
        m[:3, 3] = self.centre
        return m

    @property
    def up(self) -> np.ndarray:
        """The world direction that is +Z in the field."""
        return self.rotation.T @ np.array([0.0, 0.0, 1.0])

    def box(self) -> tuple:
        """(lo, hi): the world cube (axis-aligned where the rotation permutes axes) of ``BOX``."""
        corners = np.array([[x, y, z] for x in (-BOX, BOX) for y in (-BOX, BOX) for z in (-BOX, BOX)])
        world = self.points_to_world(corners)
        return world.min(0), world.max(0)

    def poses_to_field(self, c2w) -> np.ndarray:
        """Camera-to-world poses (..., 4, 4) in world units -> in the field's frame (a
        rigid pose: rotation R @ R_c, position s R (o - c))."""
        c2w = np.asarray(c2w, np.float64)
        out = c2w.copy()
        out[..., :3, :3] = self.rotation @ c2w[..., :3, :3]
        out[..., :3, 3] = self.scale * (c2w[..., :3, 3] - self.centre) @ self.rotation.T
        return out

    def poses_to_world(self, c2w) -> np.ndarray:
        """The inverse of ``poses_to_field``."""
        c2w = np.asarray(c2w, np.float64)
        out = c2w.copy()
        out[..., :3, :3] = self.rotation.T @ c2w[..., :3, :3]
        out[..., :3, 3] = c2w[..., :3, 3] @ self.rotation / self.scale + self.centre
        return out

    def points_to_world(self, x) -> np.ndarray:
        """Field points (..., 3) -> world points."""
        return np.asarray(x, np.float64) @ self.rotation / self.scale + self.centre

    def to_json(self) -> dict:
        return {"world_to_field": self.matrix.tolist()}

    @classmethod
    def from_json(cls, value, source) -> "Frame":
        """From ``to_json``'s dict (None: the identity); errors name ``source``."""
        if value is None:
            return cls.identity()
        try:
            m = np.asarray(value["world_to_field"], np.float64)
        except (KeyError, TypeError, ValueError):
            raise InputError(f"{source}: frame must be {{'world_to_field': 4x4 matrix}}") from None
        check_similarity(m, source)
        return cls.from_matrix(m)


def check_similarity(m, source) -> None:
    """A finite 4x4 matrix whose 3x3 block is a positive scale times a rotation."""
    m = np.asarray(m, np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)) or not np.allclose(m[3], [0, 0, 0, 1]):
        raise InputError(f"{source}: world_to_field must be a finite 4x4 affine matrix")
    a = m[:3, :3]
    det = np.linalg.det(a)
    s = np.cbrt(det) if det > 0 else 0.0
    if not s > 0 or not np.allclose(a.T @ a, s * s * np.eye(3), atol=1e-6 * max(s * s, 1e-30)):
        raise InputError(f"{source}: world_to_field is not a rotation times a positive scale")


def fit_box(lo, hi, half_fov: float, up) -> tuple:
    """The world cube and the sampling range that frame a scene's bounding box [lo, hi].

    Cameras at ``RADIUS`` (field units) see the box's bounding sphere (radius r about its
    centre) whole when RADIUS * sin(half_fov) = s r: that fixes the scale s. The cube is
    ``BOX`` / s about the centre, near/far ``NEAR``/s and ``FAR``/s (the sphere lies within:
    RADIUS +- RADIUS sin(half_fov) is inside [NEAR, FAR] for a half field of view below 30
    degrees). Returns (cube lo, cube hi, near, far), world units.
    """
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    centre = 0.5 * (lo + hi)
    r = max(0.5 * float(np.linalg.norm(hi - lo)), 1e-9)
    s = RADIUS * math.sin(half_fov) / r
    return centre - BOX / s, centre + BOX / s, NEAR / s, FAR / s
