"""Where a field sits in a Mitsuba scene: camera rays in the field's own coordinates.

A field is trained in its own frame (the box [-bound, bound]^3 of the training cameras).
The integrator's ``to_world`` (any affine transform, default identity) places that frame in
the scene: a scene point x is the field point x_f = to_world^-1 x. A world ray o + t d
(unit d) is the field ray

    o_f = to_world^-1 o,   d_f = v / |v| with v = to_world^-1 d,   t_f = |v| t,

so the field is rendered in its own units, exactly as it was trained: optical depths
(sigma_f dt_f) do not change under the map, which is what "densities scale with the
field" means (a field shrunk by 0.5 has twice the density per scene unit and looks the
same, only smaller). ``scale`` = |v| converts distances: t_world = t_f / scale.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from ..errors import InputError


class Placement:
    """The map from scene (world) coordinates to field coordinates.

    Args:
        to_world: a Mitsuba transform (scalar, as XML gives it) or a 4x4 matrix; None
            for the identity.
        frame: the ``frame.Frame`` of the field's training data (None: the identity): the
            field's frame maps to the scene by to_world @ frame^-1 (field -> data -> scene).
    """

    def __init__(self, to_world=None, frame=None):
        m = np.eye(4) if to_world is None else np.array(getattr(to_world, "matrix", to_world), np.float64)
        m = m.reshape(4, 4)
        if frame is not None:
            m = m @ frame.inverse
        if not np.all(np.isfinite(m)) or not np.allclose(m[3], [0, 0, 0, 1]):
            raise InputError("nerf integrator: to_world must be a finite affine transform")
        if abs(np.linalg.det(m[:3, :3])) < 1e-12:
            raise InputError("nerf integrator: to_world is singular (a zero scale?)")
        self.identity = bool(np.allclose(m, np.eye(4)))
        self.inverse = np.linalg.inv(m)

    def rays(self, origin, direction):
        """World rays (``mi.Point3f``, unit ``mi.Vector3f``) -> (o_f, unit d_f, scale).

        ``scale`` (``mi.Float``, or the float 1.0 for the identity) is field units per
        scene unit along each ray.
        """
        if self.identity:
            return mi.Point3f(origin), mi.Vector3f(direction), 1.0
        inv = mi.Transform4f(self.inverse.astype(np.float32))
        o = inv @ mi.Point3f(origin)
        v = inv @ mi.Vector3f(direction)
        scale = dr.norm(v)
        return o, v / scale, scale

    def normals(self, n_field):
        """Unit world normals of surfaces whose normals are ``n_field`` in the field's frame
        (normals map by the transpose of to_world^-1)."""
        if self.identity:
            return dr.normalize(mi.Vector3f(n_field))
        transposed = mi.Matrix3f(self.inverse[:3, :3].T.astype(np.float32))
        return dr.normalize(mi.Vector3f(transposed @ mi.Vector3f(n_field)))


def box_steps(bound: float, dt: float) -> int:
    """Bins of width dt (field units) that cover any chord of the box [-bound, bound]^3."""
    return int(math.ceil(2.0 * math.sqrt(3.0) * bound / dt)) + 1
