"""Poses and rays against independent float64 numpy implementations and Mitsuba's sensor."""
import math

import mitsuba as mi
import numpy as np
import pytest

from mi_nerf.data import cameras

ANGLE = cameras.DEFAULT_CAMERA_ANGLE_X


def numpy_rays(c2w, focal, w, h, px, py):
    d_cam = np.stack([(px - 0.5 * w) / focal, -(py - 0.5 * h) / focal, -np.ones_like(px)], -1)
    d = d_cam @ c2w[:3, :3].T
    return np.broadcast_to(c2w[:3, 3], d.shape), d / np.linalg.norm(d, axis=-1, keepdims=True)


def test_look_at_is_orthonormal_and_looks_at_target():
    c2w = cameras.look_at((3.0, -2.0, 1.5), target=(0.2, 0.1, -0.3))
    r = c2w[:3, :3]
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)
    forward = -r[:, 2]
    to_target = np.array([0.2, 0.1, -0.3]) - c2w[:3, 3]
    np.testing.assert_allclose(forward, to_target / np.linalg.norm(to_target), atol=1e-12)
    assert r[2, 1] > 0  # image up has a positive world-z component
    with pytest.raises(ValueError, match="parallel"):
        cameras.look_at((0, 0, 4))


def test_hemisphere_and_orbit_poses(rng):
    poses = cameras.hemisphere_poses(50, 4.0, rng)
    eyes = np.array([p[:3, 3] for p in poses])
    np.testing.assert_allclose(np.linalg.norm(eyes, axis=1), 4.0)
    assert np.all(eyes[:, 2] > 0)
    orbit = cameras.orbit_poses(8, 4.0, 30.0)
    for p in orbit:
        assert math.degrees(math.asin(p[2, 3] / 4.0)) == pytest.approx(30.0)
    again = cameras.hemisphere_poses(50, 4.0, np.random.default_rng(1234))
    np.testing.assert_array_equal(np.array(poses), np.array(again))


def test_rays_match_numpy_reference(rng):
    poses = cameras.hemisphere_poses(3, 4.0, rng)
    w, h, focal = 40, 30, cameras.focal_length(40, ANGLE)
    n = 200
    img = rng.integers(0, 3, n)
    px, py = rng.uniform(0, w, n), rng.uniform(0, h, n)
    o, d = cameras.rays(cameras.flatten_poses(poses), cameras.flatten_intrinsics(cameras.pinhole(w, h, ANGLE, 3)),
                        mi.UInt32(img), mi.Point2f(mi.Float(px), mi.Float(py)))
    o, d = np.array(o).T, np.array(d).T  # (3, N) -> (N, 3)
    for k in range(n):
        ro, rd = numpy_rays(poses[img[k]], focal, w, h, px[k:k + 1], py[k:k + 1])
        np.testing.assert_allclose(o[k], ro[0], atol=1e-5)
        np.testing.assert_allclose(d[k], rd[0], atol=1e-5)


def test_rays_match_mitsuba_sensor(rng):
    """The dataset's Mitsuba sensor and the training rays are the same camera."""
    c2w = cameras.hemisphere_poses(1, 4.0, rng)[0]
    w, h, angle = 48, 32, 0.7
    sensor = mi.load_dict(cameras.perspective_sensor_dict(c2w, w, h, angle))
    px, py = rng.uniform(0, w, 64), rng.uniform(0, h, 64)
    ray, _ = sensor.sample_ray(0.0, 0.0, mi.Point2f(mi.Float(px / w), mi.Float(py / h)), mi.Point2f(0.5))
    _, d = numpy_rays(c2w, cameras.focal_length(w, angle), w, h, px, py)
    np.testing.assert_allclose(np.array(ray.d).T, d, atol=1e-5)
    # Mitsuba starts rays on the near-clip plane (1e-4 here): on the ray, at the eye.
    offset = np.array(ray.o).T - c2w[:3, 3]
    np.testing.assert_allclose(offset, np.sum(offset * d, -1, keepdims=True) * d, atol=1e-5)
    assert np.all(np.linalg.norm(offset, axis=-1) < 2e-4)


# A phone's portrait camera (9:16) with the distortion of the test captures.
PORTRAIT = dict(w=90, h=160, intrinsics=np.array([120.0, 121.0, 46.3, 78.1, 0.05, -0.08, 0.01, 1e-3, -1.2e-3]))


def opencv_project_reference(x, y, k):
    """OpenCV's distortion written out term by term (float64), as its documentation gives it."""
    k1, k2, k3, p1, p2 = k
    r2 = x ** 2 + y ** 2
    c = 1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
    return x * c + 2 * p1 * x * y + p2 * (r2 + 2 * x ** 2), y * c + p1 * (r2 + 2 * y ** 2) + 2 * p2 * x * y


def test_undistortion_inverts_the_distortion_to_the_corners():
    """Pixels on a grid out to the image's corners -> undistorted rays -> the forward model:
    back on the same pixel to <= 1e-3 px (float64; and in float32 Dr.Jit, as training runs)."""
    w, h, (fx, fy, cx, cy, *k) = PORTRAIT["w"], PORTRAIT["h"], PORTRAIT["intrinsics"]
    u, v = np.meshgrid(np.linspace(0, w, 31), np.linspace(0, h, 41))
    u, v = u.ravel(), v.ravel()
    x, y = cameras.undistort((u - cx) / fx, (v - cy) / fy, k)
    xd, yd = opencv_project_reference(x, y, k)
    assert np.max(np.hypot(fx * xd + cx - u, fy * yd + cy - v)) < 1e-3
    assert np.max(np.hypot(x - (u - cx) / fx, y - (v - cy) / fy)) * fx > 0.5   # it did undistort
    xf, yf = cameras.undistort(mi.Float((u - cx) / fx), mi.Float((v - cy) / fy), [mi.Float(c) for c in k])
    xd, yd = opencv_project_reference(np.array(xf, np.float64), np.array(yf, np.float64), k)
    assert np.max(np.hypot(fx * xd + cx - u, fy * yd + cy - v)) < 1e-3


def test_distorted_rays_project_back_onto_their_pixels(rng):
    """The Dr.Jit rays of a distorted camera, projected by the float64 forward model."""
    w, h, intr = PORTRAIT["w"], PORTRAIT["h"], PORTRAIT["intrinsics"]
    c2w = cameras.look_at((1.0, -3.0, 2.0), target=(0.1, 0.2, 0.0))
    n = 500
    u, v = rng.uniform(0, w, n), rng.uniform(0, h, n)
    u[:4], v[:4] = [0, w, 0, w], [0, 0, h, h]   # the corners
    o, d = cameras.rays(cameras.flatten_poses([c2w]), cameras.flatten_intrinsics([intr]),
                        mi.UInt32(np.zeros(n, np.uint32)), mi.Point2f(mi.Float(u), mi.Float(v)), distorted=True)
    points = np.array(o, np.float64).T + 2.5 * np.array(d, np.float64).T
    pu, pv, depth = cameras.project(intr, c2w, points)
    assert np.all(depth > 0)
    assert np.max(np.hypot(pu - u, pv - v)) < 1e-3
    # The same camera without distortion is the pinhole with an off-centre principal point.
    fx, fy, cx, cy = intr[:4]
    _, d0 = cameras.rays(cameras.flatten_poses([c2w]), cameras.flatten_intrinsics([[fx, fy, cx, cy, 0, 0, 0, 0, 0]]),
                         mi.UInt32(np.zeros(n, np.uint32)), mi.Point2f(mi.Float(u), mi.Float(v)))
    d_cam = np.stack([(u - cx) / fx, -(v - cy) / fy, -np.ones(n)], -1) @ c2w[:3, :3].T
    np.testing.assert_allclose(np.array(d0).T, d_cam / np.linalg.norm(d_cam, axis=-1, keepdims=True), atol=1e-5)


def test_projection_refuses_points_where_the_distortion_folds_back():
    """k2 < 0 (and no k3) makes the polynomial turn back beyond the image: a point 62.5
    degrees off axis would land inside the portrait image; with the image's size it is NaN,
    and points in view keep their projections."""
    w, h = PORTRAIT["w"], PORTRAIT["h"]
    intr = np.array([*PORTRAIT["intrinsics"][:4], 0.05, -0.08, 0.0, 0.0, 0.0])
    c2w = np.eye(4)
    far_out = np.array([[np.tan(np.radians(62.5)), 0.0, -1.0]])
    u, v, _ = cameras.project(intr, c2w, far_out)
    assert 0 <= u[0] <= w and 0 <= v[0] <= h          # folded back into the image
    u, v, _ = cameras.project(intr, c2w, far_out, size=(w, h))
    assert np.isnan(u[0]) and np.isnan(v[0])
    near_axis = np.array([[0.1, -0.2, -1.0], [0.3, 0.5, -1.0]])
    np.testing.assert_array_equal(cameras.project(intr, c2w, near_axis, size=(w, h))[0],
                                  cameras.project(intr, c2w, near_axis)[0])
