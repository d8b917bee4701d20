"""Pose refinement (``mi_nerf.poses``): the correction's closed forms, its gradient against
central differences, alignment, and recovery of perturbed poses against a known field."""
import dataclasses
import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from conftest import TINY_TRAINING
from mi_nerf.data import cameras
from mi_nerf import data, fields, train
from mi_nerf.train import poses
from mi_nerf.render import volume
from mi_nerf.train.config import TrainConfig
from mi_nerf.train import schedule, step


def _random_rotation(rng, degrees):
    axis = rng.normal(size=3)
    return poses.rotation_matrix(axis / np.linalg.norm(axis) * math.radians(degrees))


@pytest.mark.parametrize("angle", [0.0, 1e-6, 1e-3, 0.05, 0.7, 2.5])
def test_rotate_is_rodrigues(rng, angle):
    axis = rng.normal(size=3)
    omega = axis / np.linalg.norm(axis) * angle
    v = rng.normal(size=(5, 3))
    got = poses.rotate(mi.Vector3f(*[mi.Float(np.full(5, w, np.float32)) for w in omega]),
                       mi.Vector3f(*[mi.Float(v[:, k].astype(np.float32)) for k in range(3)]))
    want = v @ poses.rotation_matrix(omega).T
    np.testing.assert_allclose(np.array(got).T if np.array(got).shape == (3, 5) else np.array(got), want,
                               atol=2e-6)
    # The closed form against scipy-free float64: a rotation keeps lengths and has det +1.
    r = poses.rotation_matrix(omega)
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert abs(np.linalg.det(r) - 1) < 1e-12


def test_rotate_gradient_at_zero_is_the_cross_product():
    """d/d omega of exp([omega]x) v at omega = 0 is -[v]x: finite, through the series branch."""
    omega = mi.Vector3f(0.0, 0.0, 0.0)
    dr.enable_grad(omega)
    v = mi.Vector3f(0.3, -0.5, 0.8)
    out = poses.rotate(omega, v)
    dr.backward(out.x + 2 * out.y + 3 * out.z)
    # d/domega (c . (omega x v)) = v x c
    want = np.cross([0.3, -0.5, 0.8], [1.0, 2.0, 3.0])
    np.testing.assert_allclose(np.array(dr.grad(omega)).ravel(), want, atol=1e-6)


def test_penalty_is_the_mean_norms_and_its_gradient_is_finite_at_zero(rng):
    """nerfstudio's regulariser: w_r mean |omega| + w_t mean |tau| (a float64 reference), with
    the gradient v / |v| away from zero and 0 (not NaN) for a view still at zero."""
    c = rng.normal(size=(4, 6)) * 0.01
    c[2] = 0.0                               # a view not corrected yet
    correction = mi.TensorXf(c.astype(np.float32))
    dr.enable_grad(correction)
    value = poses.penalty(correction, 0.3, 0.02)
    eps = poses._NORM_EPS                    # |v| smoothed at zero: sqrt(|v|^2 + eps^2) - eps

    def norm(v):
        return np.sqrt((v * v).sum(1) + eps * eps) - eps

    want = (0.3 * norm(c[:, :3]) + 0.02 * norm(c[:, 3:])).mean()
    assert abs(float(value.numpy()[0]) - want) < 2e-6 * want
    dr.backward(value)
    grad = dr.grad(correction).numpy().astype(np.float64)
    assert np.all(np.isfinite(grad))
    np.testing.assert_array_equal(grad[2], 0.0)
    for k in (0, 1, 3):
        np.testing.assert_allclose(grad[k, :3], 0.3 / 4 * c[k, :3] / np.linalg.norm(c[k, :3]), rtol=1e-4)
        np.testing.assert_allclose(grad[k, 3:], 0.02 / 4 * c[k, 3:] / np.linalg.norm(c[k, 3:]), rtol=1e-4)


def test_corrected_rays_are_those_of_the_corrected_poses(rng):
    """``correct`` on a view's rays = the rays of ``apply``'s pose, for pivots in front of and
    behind the cameras."""
    c2w = np.stack([cameras.look_at([0.3, -3.8, 1.2]), cameras.look_at([2.0, 1.0, 3.0], target=[0.5, 0.2, 0.0]),
                    cameras.look_at([1.0, 1.0, 0.5], target=[3.0, 3.0, 1.0])])   # the last looks away
    correction = np.concatenate([rng.normal(size=(3, 3)) * 0.05, rng.normal(size=(3, 3)) * 0.1], 1)
    intr = cameras.pinhole(16, 12, 0.7, 3)
    n = 40
    image = mi.UInt32(np.repeat(np.arange(3), n // 2 + 1)[:n].astype(np.uint32))
    pixel = mi.Point2f(mi.Float(rng.uniform(0, 16, n).astype(np.float32)),
                       mi.Float(rng.uniform(0, 12, n).astype(np.float32)))
    o, d = cameras.rays(cameras.flatten_poses(c2w), cameras.flatten_intrinsics(intr), image, pixel)
    pivots = mi.Float(poses.pivots(c2w).astype(np.float32).ravel())
    o2, d2 = poses.correct(mi.TensorXf(correction.astype(np.float32)), pivots, o, d, image)
    o3, d3 = cameras.rays(cameras.flatten_poses(poses.apply(c2w, correction)), cameras.flatten_intrinsics(intr),
                          image, pixel)
    np.testing.assert_allclose(np.array(o2), np.array(o3), atol=2e-5)
    np.testing.assert_allclose(np.array(d2), np.array(d3), atol=2e-6)
    # The pivot of a camera looking at a point off its axis' foot is on its axis; behind: its centre.
    p = poses.pivots(c2w)
    np.testing.assert_allclose(p[0], [0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(p[2], c2w[2, :3, 3], atol=1e-12)


def test_align_recovers_a_similarity_and_errors_are_exact(rng):
    src = np.stack(cameras.hemisphere_poses(12, 4.0, rng))
    m = np.eye(4)
    m[:3, :3] = 0.7 * _random_rotation(rng, 40.0)
    m[:3, 3] = [1.0, -2.0, 0.5]
    dst = poses.transform(m, src)
    np.testing.assert_allclose(poses.align(src, dst), m, atol=1e-10)
    back = poses.transform(poses.align(dst, src), dst)
    r, t = poses.errors(back, src)
    assert r.max() < 1e-6 and t.max() < 1e-10
    # A known perturbation: exactly its angle and its share of each camera's distance.
    noisy = poses.perturb(src, 2.0, 0.02, rng)
    r, t = poses.errors(noisy, src)
    np.testing.assert_allclose(r, 2.0, atol=1e-9)
    np.testing.assert_allclose(t, 0.02 * 4.0, atol=1e-9)
    assert poses.errors(noisy[:1], _small_turn(noisy[:1], 1e-4))[0][0] == pytest.approx(1e-4, rel=1e-6)


def _small_turn(c2w, degrees):
    out = c2w.copy()
    out[:, :3, :3] = poses.rotation_matrix([0.0, 0.0, math.radians(degrees)]) @ out[:, :3, :3]
    return out


class Blob(fields.Field):
    """A smooth field: a Gaussian density, colour varying smoothly with position."""
    kind = "blob"

    def __call__(self, x, d):
        x = mi.Vector3f(x)
        sigma = 8.0 * dr.exp(-dr.squared_norm(x - mi.Vector3f(0.1, -0.2, 0.0)) * (1.0 / (2 * 0.5 ** 2)))
        rgb = mi.Color3f(0.5 + 0.4 * dr.sin(2.0 * x.x), 0.5 + 0.4 * dr.cos(1.5 * x.y), 0.5 + 0.3 * dr.sin(x.z + x.x))
        return sigma, rgb


def test_gradient_of_a_views_correction_matches_central_differences():
    """d loss / d correction through ray generation, sample placement and compositing."""
    c2w = np.stack([cameras.look_at([0.5, -3.9, 1.0]), cameras.look_at([3.0, 2.0, 1.5])])
    intr = cameras.pinhole(8, 8, 0.6, 2)
    u, v = np.meshgrid(np.arange(8) + 0.5, np.arange(8) + 0.5)
    image = mi.UInt32(np.repeat([0, 1], 64).astype(np.uint32))
    pixel = mi.Point2f(mi.Float(np.tile(u.ravel(), 2).astype(np.float32)),
                       mi.Float(np.tile(v.ravel(), 2).astype(np.float32)))
    o, d = cameras.rays(cameras.flatten_poses(c2w), cameras.flatten_intrinsics(intr), image, pixel)
    pivots = mi.Float(poses.pivots(c2w).astype(np.float32).ravel())
    weights = mi.Color3f(*[mi.Float(np.random.default_rng(k).uniform(-1, 1, 128).astype(np.float32))
                           for k in range(3)])
    blob = Blob()

    def loss(correction):
        oc, dc = poses.correct(correction, pivots, o, d, image)
        out = volume.render_rays(blob, oc, dc, 2.0, 6.0, 96, mi.Color3f(1.0, 1.0, 1.0))
        return dr.sum(out.rgb * weights, axis=None) * (1.0 / 384)

    base = np.array([[0.01, -0.02, 0.015, 0.03, -0.01, 0.02], [0.0] * 6], np.float64)
    c = mi.TensorXf(base.astype(np.float32))
    dr.enable_grad(c)
    dr.backward(loss(c))
    grad = np.array(dr.grad(c)).reshape(2, 6)
    eps = 5e-3
    for view in (0, 1):
        for k in range(6):
            plus, minus = base.copy(), base.copy()
            plus[view, k] += eps
            minus[view, k] -= eps
            fd = (loss(mi.TensorXf(plus.astype(np.float32)))[0] - loss(mi.TensorXf(minus.astype(np.float32)))[0]) / (2 * eps)
            assert grad[view, k] == pytest.approx(float(fd), rel=0.03, abs=0.02 * float(np.abs(grad).max())), (view, k)
    assert np.abs(grad).max() > 1e-3   # the views see the blob


@pytest.fixture(scope="module")
def frozen_run(tiny_dataset, tmp_path_factory):
    """A tiny trained run, and views rendered from its own field: known truth for the poses."""
    run = tmp_path_factory.mktemp("poses") / "run"
    # (No penalty on the corrections' size: the known-field test below was measured on this
    # field; trained with the defaults' weights, which hold its exact poses in place, the same
    # test-time recovery ended at 0.25 degrees and 0.4% in the mean, on this one seed.)
    config = TrainConfig(**TINY_TRAINING, iters=150, refine_poses=True, pose_rotation_penalty=0.0,
                         pose_translation_penalty=0.0)
    train.train(tiny_dataset, run, config, progress=False)
    return run


# Exact poses stay within this (measured 0.06-0.25 degrees in the mean at 48x48, lr-independent: a jittered
# ray against a pixel's mean is fitted best where the pixel varies least, a fraction of a pixel
# of 1.3 degrees here; a sign or a frame wrong in the gradient sends them degrees away).
STILL_DEGREES = 0.4


@pytest.mark.slow
def test_held_out_poses_are_recovered_against_a_known_field(frozen_run, tiny_dataset):
    """Views rendered by the run's own field from known poses, given 1 degree and 1% off:
    test-time refinement (``step.refine_views``) brings them back."""
    from mi_nerf.apps.evaluate import nerf_scene, render_views
    from mi_nerf.train import rundir
    ckpt = rundir.checkpoint_path(frozen_run)
    test = data.load_split(tiny_dataset, "test")
    rng = np.random.default_rng(3)
    exact = np.stack(cameras.hemisphere_poses(3, 4.0, rng))
    size, f = 48, 4   # (rendered at 4x and box-filtered: pixels that integrate their area, as training's)
    scene = nerf_scene(ckpt, exact[0], size * f, size * f, test.camera_angle_x)
    rendered = np.stack([np.clip(img[..., :3], 0, 1) for _, img, _, _ in render_views(scene, exact, progress=False)])
    rendered = rendered.reshape(3, size, f, size, f, 3).mean(axis=(2, 4))
    split = dataclasses.replace(test, images=rendered, alpha=np.ones(rendered.shape[:3], np.float32),
                                poses=poses.perturb(exact, 1.0, 0.01, rng), files=[None] * 3, intrinsics=None,
                                source=None)
    before = poses.errors(split.poses, exact)
    config = dataclasses.replace(train.load_config(frozen_run), random_background=False)
    # At the true poses the gradient averages to nothing: they stay.
    still = step.refine_views(ckpt, dataclasses.replace(split, poses=exact), config, steps=30, rays=512)
    r, t = poses.errors(still, exact)
    assert r.mean() < STILL_DEGREES, r
    refined = step.refine_views(ckpt, split, config, steps=120, rays=512)
    r, t = poses.errors(refined, exact)
    assert before[0].mean() == pytest.approx(1.0) and before[1].mean() == pytest.approx(0.04)
    # (measured: 0.11-0.16 degrees and 0.2-0.3% of the distance in the mean, 0.18-0.24 at most
    # with 512 rays a step (0.13 with 1 024, at twice the time); a 48-pixel
    # view of a 150-step field is soft, and turning about the object shows only as parallax)
    assert r.max() < 0.45 and r.mean() < 0.25 and t.mean() < 0.004 * 4.0, (r, t)


@pytest.mark.slow
def test_refined_run_writes_and_scores_its_poses(frozen_run, tiny_dataset):
    """The run holds the refined poses in the data's layout; eval scores the training views on
    them and the held-out ones after test-time refinement, and says which."""
    from mi_nerf.train import checkpoint, rundir
    from mi_nerf.apps.evaluate import evaluate
    meta, arrays = checkpoint.read(rundir.checkpoint_path(frozen_run))
    correction = arrays["extra/poses"]
    assert correction.shape == (8, 6) and np.abs(correction).max() > 0
    written = data.load_split(frozen_run, "train")       # absolute image paths: reads from the run
    given = data.load_split(tiny_dataset, "train")
    frame = checkpoint.frame_of(meta, rundir.checkpoint_path(frozen_run))
    want = frame.poses_to_world(poses.apply(given.field_poses, correction))
    np.testing.assert_allclose(written.poses, want, atol=1e-6)
    np.testing.assert_allclose(written.images, given.images)
    m = evaluate(frozen_run, tiny_dataset, split="train", views=2, progress=False)
    assert m["poses"] == "refined in training"
    m = evaluate(frozen_run, tiny_dataset, split="test", views=1, progress=False, pose_steps=5)
    assert "5 steps of test-time refinement" in m["poses"]
    m0 = evaluate(frozen_run, tiny_dataset, split="test", views=1, progress=False, pose_steps=0)
    assert m0["poses"].startswith("given, aligned")


def test_pose_schedule_and_bad_settings(tiny_dataset, tmp_path):
    """The poses wait for ``pose_from``, then decay from pose_lr to pose_lr * pose_lr_end, and
    their penalty rises; bad settings are refused before anything is written, naming the setting."""
    c = TrainConfig(refine_poses=True)
    assert schedule.pose_learning_rate(c, 0.05) == 0.0
    assert schedule.pose_learning_rate(c, 0.1) == pytest.approx(c.pose_lr * c.pose_lr_end ** 0.1)
    assert schedule.pose_learning_rate(c, 1.0) == pytest.approx(c.pose_lr * c.pose_lr_end)
    # The penalty's share rises from 0 where the poses start to 1 at the end.
    assert [schedule.pose_penalty_share(c, p) for p in (0.0, 0.1, 0.55, 1.0, 1.2)] == pytest.approx([0, 0, 0.5, 1, 1])
    for bad, match in ((dict(pose_lr=0.0), "pose_lr must be positive"),
                       (dict(pose_from=1.0), r"pose_from must be in \[0, 1\)"),
                       (dict(pose_lr_end=2.0), r"pose_lr_end must be in \(0, 1\]"),
                       (dict(pose_rotation_penalty=-1.0), "pose_rotation_penalty must be >= 0")):
        with pytest.raises(ValueError, match=match):
            train.train(tiny_dataset, tmp_path / "r", TrainConfig(refine_poses=True, **bad), progress=False)
    assert not (tmp_path / "r").exists()
    from mi_nerf.apps import cli
    args = cli.build_parser().parse_args(["train", "d", "r", "--refine-poses", "--pose-lr", "0.002"])
    assert args.refine_poses is True and args.pose_lr == 0.002


@pytest.mark.slow
def test_a_refined_run_resumes_with_its_corrections(frozen_run, tiny_dataset, tmp_path):
    """--resume goes on from the saved corrections and their Adam moments, not from zero."""
    import shutil
    from mi_nerf.train import checkpoint, rundir
    run = tmp_path / "run"
    shutil.copytree(frozen_run, run)
    before = checkpoint.read(rundir.checkpoint_path(run))[1]
    train.train(tiny_dataset, run, TrainConfig(iters=155), resume=True, progress=False)
    after = checkpoint.read(rundir.checkpoint_path(run))[1]
    a, b = before["extra/poses"], after["extra/poses"]
    assert int(after["adam/poses/t"]) == int(before["adam/poses/t"]) + 5
    assert 0 < np.abs(b - a).max() < 0.1 * np.abs(a).max()
