"""The edge-aware depth smoothness prior: its stencils, weights and penalty (``train.smoothness``)."""
import dataclasses

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from conftest import TINY_TRAINING
from mi_nerf import train
from mi_nerf.data import cameras
from mi_nerf.errors import InputError
from mi_nerf.train import smoothness

W, H, P = 24, 20, 64
INTRINSICS = [30.0, 30.0, W / 2, H / 2, 0, 0, 0, 0, 0]


def _stencil_rays(seed=3):
    rng = mi.PCG32(size=P, initstate=mi.UInt64(dr.arange(mi.UInt32, P)), initseq=mi.UInt64(seed))
    pixel, image, pos = smoothness.draw(rng, 2, H, W)
    poses = [cameras.look_at((0.5, -3.0, 1.0)), cameras.look_at((-2.0, 2.0, 1.5))]
    c2w = cameras.flatten_poses(poses)
    o, d = cameras.rays(c2w, cameras.flatten_intrinsics([INTRINSICS] * 2), image, pos)
    return pixel, image, pos, c2w, o, d


def _reference(t, scale, weight, held=None):
    """The penalty in float64 (the module's formula); ``held``: the distances whose centres'
    z^2 factor is held (as the module detaches it), else ``t``'s."""
    z = (t * scale).reshape(5, -1)
    z0 = (t if held is None else held) * scale
    e = (1 / z[1] + 1 / z[2] + 1 / z[3] + 1 / z[4] - 4 / z[0]) * z0.reshape(5, -1)[0] ** 2
    eps = smoothness.EPSILON
    return np.mean(weight * (np.sqrt(e ** 2 + eps ** 2) - eps))


def test_stencils_are_a_pixel_and_its_four_neighbours_at_one_offset():
    pixel, image, pos, *_ = _stencil_rays()
    pixel, image = np.array(pixel, np.int64).reshape(5, P), np.array(image).reshape(5, P)
    px, py = np.array(pos.x).reshape(5, P), np.array(pos.y).reshape(5, P)
    assert (image == image[0]).all() and set(np.unique(image[0])) == {0, 1}
    for k, (dx, dy) in enumerate(smoothness.OFFSETS):
        np.testing.assert_array_equal(pixel[k], pixel[0] + dy * W + dx)
        np.testing.assert_allclose(px[k] - px[0], dx, atol=1e-5)
        np.testing.assert_allclose(py[k] - py[0], dy, atol=1e-5)
    rest = pixel[0] % (H * W)
    assert (rest % W >= 1).all() and (rest % W <= W - 2).all() and (rest // W >= 1).all() and (rest // W <= H - 2).all()
    assert np.ptp(px[0] - np.floor(px[0])) > 0.5   # the offsets are drawn, not the pixels' centres


def test_a_plane_costs_nothing_and_a_bump_its_float64_penalty():
    """Any plane in front of both cameras: the inverse z-depth is affine in the pixel, its
    Laplacian 0; with the centres pulled toward the camera by h the penalty is the float64
    formula's, about 4 h per stencil (a fronto-parallel plane: e = -4 h (z - h) / z)."""
    _, image, _, c2w, o, d = _stencil_rays()
    normal = np.array([-1.5, -1.0, 2.5]) / np.linalg.norm([-1.5, -1.0, 2.5])   # facing both cameras
    on, dn = np.array(o, np.float64).T @ normal, np.array(d, np.float64).T @ normal
    t = (0.1 - on) / dn
    assert (t > 0).all()
    scale = smoothness.forward_scale(c2w, image, d)
    ones = dr.ones(mi.Float, 5 * P)
    flat = smoothness.penalty(mi.Float(t.astype(np.float32)), ones, scale, dr.ones(mi.Float, P))
    assert float(flat[0]) < 2e-4 * smoothness.EPSILON
    h = 0.01
    bumped = t.copy()
    bumped[:P] -= h / np.array(scale, np.float64)[:P]   # the centres' z-depth less by h
    weight = np.linspace(0.2, 1.0, P)
    got = smoothness.penalty(mi.Float(bumped.astype(np.float32)), ones, scale, mi.Float(weight.astype(np.float32)))
    want = _reference(bumped, np.array(scale, np.float64), weight)
    assert float(got[0]) == pytest.approx(want, rel=2e-3)
    assert want == pytest.approx(np.mean(weight) * (4 * h), rel=0.25)


def test_the_penalty_gradient_matches_central_differences(rng):
    _, image, _, c2w, o, d = _stencil_rays(seed=5)
    scale = np.array(smoothness.forward_scale(c2w, image, d), np.float64)
    t = 3.0 + rng.normal(0, 0.02, 5 * P)
    opacity = rng.uniform(0.9, 1.0, 5 * P)
    weight = rng.uniform(0.0, 1.0, P)
    depth = mi.Float((t * opacity).astype(np.float32))
    dr.enable_grad(depth)
    value = smoothness.penalty(depth, mi.Float(opacity.astype(np.float32)), mi.Float(scale.astype(np.float32)),
                               mi.Float(weight.astype(np.float32)))
    dr.backward(value)
    grad = np.array(dr.grad(depth), np.float64)
    for i in rng.choice(5 * P, 12, replace=False):
        step = 1e-5
        up, down = t * opacity, t * opacity
        up[i] += step
        down[i] -= step
        fd = (_reference(up / opacity, scale, weight, held=t)
              - _reference(down / opacity, scale, weight, held=t)) / (2 * step)
        assert grad[i] == pytest.approx(fd, rel=0.02, abs=1e-4 * np.abs(grad).max())


def test_weights_free_the_depth_at_colour_edges_and_off_the_object():
    rng = np.random.default_rng(0)
    colors = rng.uniform(0, 1, (2, H, W, 3))
    colors[:, :, : W // 2] = 0.4                    # an even left half
    alpha = np.ones((2, H, W))
    alpha[1, 5, 5] = 0.5                            # one pixel part background
    pixel, *_ = _stencil_rays()
    got = np.array(smoothness.weights(mi.Float(colors.reshape(-1).astype(np.float32)),
                                      mi.Float(alpha.reshape(-1).astype(np.float32)), pixel, P))
    flat_c, flat_a = colors.reshape(-1, 3), alpha.reshape(-1)
    p = np.array(pixel).reshape(5, P)
    change = np.max(np.abs(flat_c[p] - flat_c[p[0]]).mean(-1), axis=0)
    want = np.where((flat_a[p] >= smoothness.MIN_ALPHA).all(0), np.exp(-change / smoothness.COLOUR_SCALE), 0.0)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-7)
    assert (got == 1.0).any() and (got < 1e-3).any()


def test_the_step_adds_the_prior_and_the_config_checks_it(tiny_dataset, monkeypatch):
    from mi_nerf import data
    seen = []
    real = smoothness.penalty

    def spy(depth, opacity, scale, weight):
        seen.append((dr.width(depth), dr.width(scale), dr.width(weight)))
        return real(depth, opacity, scale, weight)
    monkeypatch.setattr(smoothness, "penalty", spy)
    cfg = train.TrainConfig(**TINY_TRAINING, depth_smoothness=0.5)
    trainer = train.Trainer(cfg, data.load_split(tiny_dataset, "train"))
    result = trainer.step(0, 0.6)
    p = smoothness.stencils_for(result.rays)
    assert seen == [(result.rays, 5 * p, p)] and np.isfinite(result.loss)
    plain, relit = train.TrainConfig(**TINY_TRAINING), train.TrainConfig(**TINY_TRAINING, materials=True)
    assert (plain.depth_smoothness, plain.distortion) == (0.0, 0.002)
    assert (relit.depth_smoothness, relit.distortion) == (0.1, 0.01)   # config.MATERIALS_DEFAULTS
    assert train.TrainConfig(**TINY_TRAINING, materials=True, error_map=0.5).depth_smoothness == 0.0
    saved = {k: v for k, v in dataclasses.asdict(relit).items() if k != "depth_smoothness"}
    assert train.TrainConfig.from_dict(saved, "config.json").depth_smoothness == 0.0   # a run saved before it
    with pytest.raises(InputError, match="depth_smoothness needs"):
        train.TrainConfig(**dict(TINY_TRAINING, error_map=0.5), depth_smoothness=0.5).check()
    with pytest.raises(InputError, match="depth_smoothness must be"):
        train.TrainConfig(**TINY_TRAINING, depth_smoothness=-1.0).check()
