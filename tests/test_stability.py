"""Numerical stability on the cases where volume rendering usually breaks."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from conftest import SMALL, TINY_HASH, TINY_TRAINING
from mi_nerf import fields, train
from mi_nerf.data import groundtruth, scenes
from mi_nerf.render import occupancy, volume
from analytic import Slab



def _finite(*arrays):
    return all(np.all(np.isfinite(np.array(a))) for a in arrays)


def test_last_interval_ends_at_far():
    # A thin slab in the last bin only: the last sample's interval is the bin, not "to infinity".
    out = volume.render_rays(Slab(3.0, 3.99, 4.0 + 1e-3), mi.Point3f(0, 0, 0), mi.Vector3f(1, 0, 0),
                             0.0, 4.0, 400, mi.Color3f(1.0))
    assert out.opacity[0] == pytest.approx(1 - np.exp(-3.0 * 0.01), rel=1e-3)


@pytest.mark.parametrize("origin, direction", [
    ((-4.0, 1.5, 0.0), (1.0, 0.0, 0.0)),        # grazing: along a face of the box
    ((-4.0, 1.5, 1.5), (1.0, 0.0, 0.0)),        # along an edge
    ((0.0, 0.0, 0.0), (0.0, 0.0, 1.0)),         # camera inside the box
    ((3.0, 0.0, 0.0), (0.0, 1.0, 0.0)),         # misses the box, parallel to an axis
    ((1000.0, 0.0, 0.0), (-1.0, 0.0, 0.0)),     # camera 1e3 units away
])
@pytest.mark.parametrize("kind", ["classic", "hash"])
def test_hard_rays_are_finite_with_and_without_grid(origin, direction, kind):
    f = fields.ClassicField(**SMALL) if kind == "classic" else fields.HashField(**TINY_HASH)
    for k in f.params:
        dr.enable_grad(f.params[k])
    o, d = mi.Point3f(origin), mi.Vector3f(direction)
    near, far = (995.0, 1005.0) if origin[0] > 100 else (0.0, 6.0)
    grid = occupancy.OccupancyGrid(1.5, 16)
    for g in (None, grid):
        out = volume.render_rays(f, o, d, near, far, 64, mi.Color3f(1.0), grid=g)
        loss = dr.sum(out.rgb.x + out.depth + out.opacity)
        dr.backward(loss, flags=dr.ADFlag.Default | dr.ADFlag.AllowNoGrad)
        assert _finite(out.rgb, out.depth, out.opacity)
        assert all(_finite(f.params[k].grad.numpy()) for k in f.params)


def test_far_camera_matches_closed_form():
    out = volume.render_rays(Slab(2.0, -0.5, 0.5), mi.Point3f(1000.0, 0, 0), mi.Vector3f(-1.0, 0, 0),
                             999.0, 1001.0, 200, mi.Color3f(1.0))
    # The slab occupies [999.5, 1000.5) of the ray: 50 of the 200 bins of width 0.01.
    assert out.opacity[0] == pytest.approx(1 - np.exp(-2.0), rel=2e-3)


def test_hash_field_far_outside_the_box():
    f = fields.HashField(**TINY_HASH)
    x = mi.Point3f(np.array([[1e3, 0, 0], [-1e6, 1e6, 3], [np.float32(3.4e38), 0, 0]], np.float32).T)
    sigma, rgb = f(x, mi.Vector3f(0, 0, 1))
    assert np.array(sigma).tolist() == [0.0, 0.0, 0.0] and _finite(rgb)


@pytest.fixture(scope="module")
def hard_datasets(tmp_path_factory):
    root = tmp_path_factory.mktemp("hard")
    out = {}
    for name in ("thin", "glossy", "tiny", "empty", "glass"):
        spec = groundtruth.DatasetSpec(scene=str(scenes.resolve(name)), res=16, train=6, val=0, test=1, spp=4)
        groundtruth.render_dataset(name, root / name, spec, progress=False)
        out[name] = root / name
    return out


@pytest.mark.slow
@pytest.mark.parametrize("name", ["thin", "glossy", "tiny", "empty", "glass"])
def test_training_on_hard_scenes(hard_datasets, tmp_path, name):
    """What each hard scene must show after 400 small steps (16x16 images, 6 views)."""
    from mi_nerf import data
    from mi_nerf.apps import evaluate
    cfg = train.TrainConfig(**TINY_TRAINING, samples=32, iters=400)
    s = train.train(hard_datasets[name], tmp_path / name, cfg, progress=False)
    assert np.isfinite(s["loss"])
    m = evaluate.evaluate(tmp_path / name, hard_datasets[name], progress=False)
    truth = data.load_split(hard_datasets[name], "test")
    scene = evaluate.nerf_scene(tmp_path / name / "checkpoint.npz", truth.poses[0], truth.width, truth.height,
                                truth.camera_angle_x, aovs="opacity")
    opacity, alpha = np.array(mi.render(scene))[..., -1], truth.alpha[0]
    if name == "empty":
        # Nothing to learn but the background: the grid ends empty, rays evaluate nothing.
        assert s["occupied"] == 0.0 and m["samples_per_ray"] == 0.0 and m["psnr"] > 40.0
    elif name == "tiny":
        # A small object in an empty box: most of the grid is culled.
        assert s["occupied"] < 0.1 and m["psnr"] > 30.0
    elif name == "thin":
        # Wires a fraction of a pixel wide: opaque along them, clear beside them.
        assert opacity[alpha > 0.3].mean() > 0.6 and opacity[alpha < 0.01].mean() < 0.05
    else:
        # Mirrors and glass: view-dependent, but learned (a fresh field scores ~11 dB).
        assert m["psnr"] > 17.0 and opacity[alpha > 0.3].mean() > 0.6
