"""Poses and rays against independent float64 numpy implementations and Mitsuba's sensor."""
import math

import mitsuba as mi
import numpy as np
import pytest

from mi_nerf import cameras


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
    w, h, focal = 40, 30, cameras.focal_length(40, cameras.DEFAULT_CAMERA_ANGLE_X)
    n = 200
    img = rng.integers(0, 3, n)
    px, py = rng.uniform(0, w, n), rng.uniform(0, h, n)
    o, d = cameras.rays(cameras.flatten_poses(poses), focal, w, h, mi.UInt32(img),
                        mi.Point2f(mi.Float(px), mi.Float(py)))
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
