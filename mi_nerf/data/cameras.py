"""Cameras in the NeRF-synthetic ("Blender") convention: poses, intrinsics, rays.

A pose is a 4x4 camera-to-world matrix ``c2w`` (float64 numpy) in the OpenGL convention:
the camera looks down its own -Z axis, +Y is up in the image and +X to the right.
Intrinsics are one row per view of ``INTRINSICS``: focal lengths fx, fy and principal
point cx, cy in pixels, and OpenCV's radial-tangential coefficients k1, k2, k3, p1, p2
(zero for a pinhole). A continuous pixel position (u, v), (0, 0) the top-left corner of the
image and pixel centres at half-integers (COLMAP's and nerfstudio's convention), is

    (x_d, y_d) = ((u - cx) / fx, (v - cy) / fy)          (distorted, y down: OpenCV)
    (x, y) = undistort(x_d, y_d)                         (the inverse of ``distort``)
    d_cam = (x, -y, -1)                                  (OpenGL)

and the world-space ray is o = c2w[:3, 3], d = normalize(c2w[:3, :3] @ d_cam). The
NeRF-synthetic camera is the pinhole with fx = fy = 0.5 width / tan(0.5 camera_angle_x)
and the principal point at the image centre.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from ..errors import InputError

DEFAULT_CAMERA_ANGLE_X = 0.6911112070083618  # NeRF-synthetic's value (39.6 degrees)

# Mitsuba's cameras look down +Z with +X to the left of the image; OpenGL's down -Z with
# +X to the right. Both have +Y up, so the two frames differ by a half turn about Y.
_GL_TO_MITSUBA = np.diag([-1.0, 1.0, -1.0, 1.0])


INTRINSICS = ("fl_x", "fl_y", "cx", "cy", "k1", "k2", "k3", "p1", "p2")
# Newton steps of the undistortion: from (x_d, y_d), each squares the error; 10 reach
# float64 rounding for |k1|, |k2| <= 0.3 out to the corners of a 90-degree image.
UNDISTORT_STEPS = 10


def pinhole(width: int, height: int, camera_angle_x: float, count: int = 1) -> np.ndarray:
    """(count, 9) intrinsics of the NeRF-synthetic camera: square pixels, centred, no
    distortion."""
    f = focal_length(width, camera_angle_x)
    return np.tile(np.array([f, f, 0.5 * width, 0.5 * height, 0, 0, 0, 0, 0], np.float64), (count, 1))


def distort(x, y, k):
    """OpenCV's radial-tangential model: undistorted normalised coordinates (x, y), y down,
    -> distorted ones. ``k`` = (k1, k2, k3, p1, p2); numpy arrays or Dr.Jit values alike."""
    k1, k2, k3, p1, p2 = k
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    return (x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y)


def undistort(xd, yd, k, steps: int = UNDISTORT_STEPS):
    """The inverse of ``distort`` by Newton's method from (x_d, y_d) (as Instant-NGP's
    iterative undistortion; numpy or Dr.Jit values alike: fixed steps, no branches)."""
    k1, k2, k3, p1, p2 = k
    x, y = xd, yd
    for _ in range(steps):
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        g = 2.0 * k1 + r2 * (4.0 * k2 + 6.0 * k3 * r2)   # d radial / d r2, times 2
        fx, fy = distort(x, y, k)
        fx, fy = fx - xd, fy - yd
        a = radial + g * x * x + 2.0 * p1 * y + 6.0 * p2 * x   # the Jacobian [[a, b], [c, e]]
        b = g * x * y + 2.0 * p1 * x + 2.0 * p2 * y
        e = radial + g * y * y + 6.0 * p1 * y + 2.0 * p2 * x
        det = a * e - b * b
        x, y = x - (e * fx - b * fy) / det, y - (a * fy - b * fx) / det
    return x, y


def project(intrinsics, c2w, points, size=None):
    """(u, v, depth) of world ``points`` (N, 3) in a camera (float64 numpy): the forward model,
    distortion included. ``depth`` is along the view axis (positive in front).

    With ``size`` = (width, height) and distortion, points whose undistorted radius lies
    beyond 1.05 times that of the image's farthest corner get u = v = NaN: out there the
    distortion polynomial folds back, and would put them inside the image."""
    fx, fy, cx, cy, *k = np.asarray(intrinsics, np.float64)
    c2w = np.asarray(c2w, np.float64)
    p = (np.asarray(points, np.float64) - c2w[:3, 3]) @ c2w[:3, :3]   # camera frame, -Z forward
    depth = -p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y = p[:, 0] / depth, -p[:, 1] / depth
        xd, yd = distort(x, y, k)
        u, v = fx * xd + cx, fy * yd + cy
        if size is not None and any(k):
            cu, cv = np.array([0.0, size[0], 0.0, size[0]]), np.array([0.0, 0.0, size[1], size[1]])
            corner_x, corner_y = undistort((cu - cx) / fx, (cv - cy) / fy, k)
            beyond = x * x + y * y > 1.05 ** 2 * float(np.max(corner_x ** 2 + corner_y ** 2))
            u, v = np.where(beyond, np.nan, u), np.where(beyond, np.nan, v)
    return u, v, depth


def focal_length(width: int, camera_angle_x: float) -> float:
    """Focal length in pixels for an image ``width`` pixels wide."""
    return 0.5 * width / math.tan(0.5 * camera_angle_x)


def look_at(eye, target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """OpenGL camera-to-world matrix (4, 4) of a camera at ``eye`` looking at ``target``."""
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    back = eye - target
    back /= np.linalg.norm(back)
    right = np.cross(up, back)
    if np.linalg.norm(right) < 1e-9:
        raise InputError(f"look_at: the view direction from {eye} is parallel to up={up}")
    right /= np.linalg.norm(right)
    c2w = np.eye(4)
    c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3] = right, np.cross(back, right), back, eye
    return c2w


def hemisphere_poses(count: int, radius: float, rng: np.random.Generator,
                     min_elevation_deg: float = 5.0, max_elevation_deg: float = 85.0) -> list:
    """``count`` cameras uniformly distributed (by area) on the upper hemisphere z > 0.

    Elevations are kept within [min, max] degrees so that no camera sits on the horizon
    or straight above the object, where 'up' is ill-defined.
    """
    z_lo, z_hi = (math.sin(math.radians(a)) for a in (min_elevation_deg, max_elevation_deg))
    poses = []
    for _ in range(count):
        z = rng.uniform(z_lo, z_hi)
        phi = rng.uniform(0.0, 2.0 * math.pi)
        r_xy = math.sqrt(1.0 - z * z)
        poses.append(look_at(radius * np.array([r_xy * math.cos(phi), r_xy * math.sin(phi), z])))
    return poses


def orbit_poses(count: int, radius: float, elevation_deg: float = 30.0) -> list:
    """``count`` cameras evenly spaced on a circle at ``elevation_deg`` above the horizon."""
    el = math.radians(elevation_deg)
    return [look_at(radius * np.array([math.cos(el) * math.cos(phi), math.cos(el) * math.sin(phi),
                                       math.sin(el)]))
            for phi in np.linspace(0.0, 2.0 * math.pi, count, endpoint=False)]


def mitsuba_to_world(c2w: np.ndarray) -> mi.ScalarTransform4f:
    """Mitsuba sensor ``to_world`` transform of an OpenGL camera-to-world matrix."""
    return mi.ScalarTransform4f(np.asarray(c2w, dtype=np.float64) @ _GL_TO_MITSUBA)


def perspective_sensor_dict(c2w: np.ndarray, width: int, height: int, camera_angle_x: float,
                            spp: int = 1, sampler: str = "independent") -> dict:
    """Mitsuba ``perspective`` sensor (as a dict for ``mi.load_dict``) matching a pose.

    The film is RGBA with a box filter: each pixel integrates exactly the rays that pass
    through its square, which is what a NeRF ray with jittered pixel position models.
    """
    return {
        "type": "perspective",
        "fov": math.degrees(camera_angle_x),
        "fov_axis": "x",
        "near_clip": 1e-4,
        "far_clip": 1e5,
        "to_world": mitsuba_to_world(c2w),
        "film": {"type": "hdrfilm", "width": int(width), "height": int(height),
                 "pixel_format": "rgba", "rfilter": {"type": "box"}},
        "sampler": {"type": sampler, "sample_count": int(spp)},
    }


def rays(c2w, intrinsics, image_index, pixel, distorted: bool = False):
    """World-space rays through continuous pixel positions, for a stack of cameras.

    Args:
        c2w: ``mi.Float`` of size 16 * n_cameras, each camera's 4x4 camera-to-world
            matrix flattened row-major (float32).
        intrinsics: ``mi.Float`` of size 9 * n_cameras, each camera's ``INTRINSICS`` row
            (``flatten_intrinsics``).
        image_index: ``mi.UInt32`` (N,) camera of each ray.
        pixel: ``mi.Point2f`` (N,) continuous pixel position, (0, 0) the top-left corner.
        distorted: undistort (false: every coefficient is zero, and the rays are the
            pinhole's without the Newton steps).

    Returns:
        (origin ``mi.Point3f`` (N,), unit direction ``mi.Vector3f`` (N,)).
    """
    base = image_index * 16
    m = [dr.gather(mi.Float, c2w, base + k) for k in range(12)]
    fx, fy, cx, cy, *k = [dr.gather(mi.Float, intrinsics, image_index * 9 + j) for j in range(9)]
    dx = (pixel.x - cx) / fx
    dy = (pixel.y - cy) / fy
    if distorted:
        dx, dy = undistort(dx, dy, k)
    dy = -dy
    # d_cam = (dx, dy, -1), rotated by the upper-left 3x3 block of c2w.
    d = mi.Vector3f(m[0] * dx + m[1] * dy - m[2],
                    m[4] * dx + m[5] * dy - m[6],
                    m[8] * dx + m[9] * dy - m[10])
    return mi.Point3f(m[3], m[7], m[11]), dr.normalize(d)


def flatten_poses(poses) -> "mi.Float":
    """Stack of (4, 4) camera-to-world matrices as the flat ``mi.Float`` that ``rays`` takes."""
    return mi.Float(np.asarray(poses, dtype=np.float32).reshape(-1))


def flatten_intrinsics(intrinsics) -> "mi.Float":
    """(N, 9) intrinsics as the flat ``mi.Float`` that ``rays`` takes."""
    return mi.Float(np.asarray(intrinsics, dtype=np.float32).reshape(-1))
