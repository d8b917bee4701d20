"""The ``opencv`` sensor: the same rays as training's, and a probe rendered by Mitsuba
through it lands where OpenCV's forward model puts it."""
import mitsuba as mi
import numpy as np
import pytest

from mi_nerf.data import cameras
from mi_nerf.plugins import sensor
from mi_nerf.errors import InputError

W, H = 45, 80   # portrait, 9:16
INTRINSICS = np.array([62.0, 61.5, 24.1, 38.2, 0.05, -0.08, 0.0, 1e-3, -1.5e-3])


def test_rays_are_the_training_rays(rng):
    c2w = cameras.look_at((1.0, -3.5, 1.2), target=(0.2, 0.0, 0.1))
    cam = mi.load_dict(sensor.sensor_dict(c2w, W, H, INTRINSICS))
    u, v = rng.uniform(0, W, 300), rng.uniform(0, H, 300)
    u[:4], v[:4] = [0, W, 0, W], [0, 0, H, H]
    ray, weight = cam.sample_ray(0.0, 0.0, mi.Point2f(mi.Float(u / W), mi.Float(v / H)), mi.Point2f(0.5))
    o, d = cameras.rays(cameras.flatten_poses([c2w]), cameras.flatten_intrinsics([INTRINSICS]),
                        mi.UInt32(np.zeros(300, np.uint32)), mi.Point2f(mi.Float(u), mi.Float(v)), distorted=True)
    np.testing.assert_allclose(np.array(ray.d), np.array(d), atol=2e-6)
    np.testing.assert_allclose(np.array(ray.o), np.array(o), atol=1e-6)
    np.testing.assert_allclose(np.array(weight), 1.0)


def test_a_probe_lands_where_the_forward_model_projects_it():
    """A small bright sphere near the image's corner, rendered by Mitsuba's path tracer
    through the distorted camera: its centroid is OpenCV's projection of its centre."""
    c2w = cameras.look_at((0.0, -4.0, 0.0), target=(0.0, 0.0, 0.0))
    strong = np.array([*INTRINSICS[:4], 0.25, -0.1, 0.0, 0.01, -0.01])   # pixels move at this size
    for k, centre in enumerate([(0.9, 0.0, 1.9), (-0.8, 0.0, -1.8), (0.0, 0.0, 0.0)]):
        scene = mi.load_dict({
            "type": "scene", "integrator": {"type": "path", "hide_emitters": True},
            "light": {"type": "constant"},
            "probe": {"type": "sphere", "center": list(centre), "radius": 0.06,
                      "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.9}}},
            "sensor": sensor.sensor_dict(c2w, W, H, strong, spp=64)})
        alpha = np.array(mi.render(scene))[..., 3]
        ys, xs = np.mgrid[0:H, 0:W] + 0.5
        centroid = np.array([(xs * alpha).sum(), (ys * alpha).sum()]) / alpha.sum()
        u, v, _ = cameras.project(strong, c2w, np.array([centre]))
        pu, pv, _ = cameras.project([*strong[:4], 0, 0, 0, 0, 0], c2w, np.array([centre]))
        assert np.linalg.norm(centroid - [u[0], v[0]]) < 0.15, (centroid, u, v)
        if k < 2:   # near the corners the distortion moves it measurably
            assert np.hypot(pu[0] - u[0], pv[0] - v[0]) > 0.5


def test_missing_focal_length_is_named():
    d = sensor.sensor_dict(np.eye(4), W, H, INTRINSICS)
    del d["fl_y"]
    with pytest.raises(Exception, match="fl_y"):
        mi.load_dict(d)
    cam = mi.load_dict(sensor.sensor_dict(np.eye(4), W, H, INTRINSICS))
    with pytest.raises(InputError, match="positive focal"):
        cam.set_view(np.eye(4), [0.0, *INTRINSICS[1:]])
