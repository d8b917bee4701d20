"""The ``opencv`` sensor: a real camera (OpenCV's model) for Mitsuba, which has none.

Mitsuba's ``perspective`` sensor is a centred pinhole with square pixels. A capture's camera
has its own focal lengths, an off-centre principal point and lens distortion; this sensor
renders through exactly that camera (``cameras``' model), so that ``mi-nerf eval`` scores a
held-out frame on its own pixels, and scene XML can use the camera too:

    <sensor type="opencv">
        <float name="fl_x" value="1450"/> <float name="fl_y" value="1452"/>   (pixels)
        <float name="cx" value="538.2"/>  <float name="cy" value="962.7"/>    (pixels)
        <float name="k1" value="0.05"/> ... k2, k3, p1, p2                    (default 0)
        <transform name="to_world"> ... </transform>   (Mitsuba's camera frame, as for
                                                        perspective: +Z forward, +Y up)
        <film type="hdrfilm"> ... </film>              (its full size: the image's)
    </sensor>

A film position (u, v) in pixels of the film's full size, (0, 0) the top-left corner,
gives the OpenCV ray (x, y) = undistort((u - cx) / fx, (v - cy) / fy), which is the
direction (-x, -y, 1) in Mitsuba's camera frame (+X to the left of the image). Rays start
at the camera centre; the weight is 1 (a box-filtered pixel integrates its rays).
``set_view`` changes pose and intrinsics without a new kernel (they are opaque arrays).
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from ..data import cameras
from ..errors import InputError



class OpenCVSensor(mi.Sensor):
    def __init__(self, props: mi.Properties):
        super().__init__(props)
        size = self.film().size()
        values = []
        for key in cameras.INTRINSICS:
            default = {"cx": 0.5 * size[0], "cy": 0.5 * size[1]}.get(key, 0.0)
            if key in ("fl_x", "fl_y") and key not in props:
                raise InputError(f"opencv sensor: {key} (the focal length in pixels) is required")
            values.append(float(props.get(key, default)))
        self.set_view(props.get("to_world", mi.ScalarTransform4f()), values)

    def set_view(self, to_world, intrinsics) -> None:
        """Pose (a Mitsuba transform or 4x4 matrix, Mitsuba's camera frame, as
        ``cameras.mitsuba_to_world`` gives it) and ``cameras.INTRINSICS`` row."""
        intrinsics = np.asarray(intrinsics, np.float64)
        if intrinsics.shape != (9,) or not np.all(np.isfinite(intrinsics)) or not np.all(intrinsics[:2] > 0):
            raise InputError(f"opencv sensor: need finite intrinsics with positive focal lengths, got {intrinsics.tolist()}")
        self.intrinsics = intrinsics
        self.distorted = bool(np.any(intrinsics[4:]))
        self._k = [dr.opaque(mi.Float, v) for v in intrinsics]
        m = np.array(getattr(to_world, "matrix", to_world), np.float64).reshape(4, 4)
        self._rotation = [dr.opaque(mi.Float, m[i, j]) for i in range(3) for j in range(3)]
        self._origin = [dr.opaque(mi.Float, m[i, 3]) for i in range(3)]

    def sample_ray(self, time, sample1, sample2, sample3, active=True):
        size = mi.ScalarVector2f(self.film().size())
        fx, fy, cx, cy, *k = self._k
        x, y = (sample2.x * size.x - cx) / fx, (sample2.y * size.y - cy) / fy
        if self.distorted:
            x, y = cameras.undistort(x, y, k)
        local = (-x, -y, 1.0)
        r = self._rotation
        d = mi.Vector3f(*(r[3 * i] * local[0] + r[3 * i + 1] * local[1] + r[3 * i + 2] * local[2] for i in range(3)))
        # The origin as wide as the directions (integrators gather from both).
        ray = mi.Ray3f(mi.Point3f(*self._origin) + dr.zeros(mi.Vector3f, dr.width(d)), dr.normalize(d))
        ray.time = time
        return ray, mi.Color3f(1.0)

    def sample_ray_differential(self, time, sample1, sample2, sample3, active=True):
        ray, weight = self.sample_ray(time, sample1, sample2, sample3, active)
        return mi.RayDifferential3f(ray), weight

    def to_string(self):
        return f"OpenCVSensor[intrinsics={self.intrinsics.tolist()}]"


def sensor_dict(c2w, width: int, height: int, intrinsics, spp: int = 1) -> dict:
    """An ``opencv`` sensor (for ``mi.load_dict``) at an OpenGL camera-to-world pose."""
    return {"type": "opencv", **dict(zip(cameras.INTRINSICS, map(float, intrinsics))),
            "to_world": cameras.mitsuba_to_world(c2w),
            "film": {"type": "hdrfilm", "width": int(width), "height": int(height),
                     "pixel_format": "rgba", "rfilter": {"type": "box"}},
            "sampler": {"type": "independent", "sample_count": int(spp)}}


def register() -> None:
    mi.register_sensor("opencv", lambda props: OpenCVSensor(props))
