"""The fields: the classic network (architecture, gradients against finite differences) and
the hash-grid field (values, gradients, deferred shading, training)."""
import csv

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from conftest import FEATURED_HASH, SMALL, TINY_TRAINING
from mi_nerf import fields, train
from mi_nerf.fields import mlp
from mi_nerf.render import volume


def test_report_architecture_parameter_count():
    f = fields.ClassicField()
    # 63 -> 256, 4 x (256 -> 256), (256 + 63) -> 256, 2 x (256 -> 256), 256 -> 1 + 256,
    # (256 + 27) -> 128, 128 -> 3: weights plus biases.
    expected = (63 * 256 + 256) + 4 * (256 * 256 + 256) + (319 * 256 + 256) + 2 * (256 * 256 + 256) \
        + (256 * 257 + 257) + (283 * 128 + 128) + (128 * 3 + 3)
    assert f.n_params() == expected
    assert f.params["layer5.weight_input"].shape == (256, 63)
    none = fields.ClassicField(encoding="none")
    assert none.params["layer0.weight"].shape == (256, 3)
    assert none.params["view.weight_dir"].shape == (128, 3)


def test_outputs_are_valid(rng):
    f = fields.ClassicField(**SMALL)
    x = mi.Point3f(rng.uniform(-1.5, 1.5, (3, 100)).astype(np.float32))
    d = dr.normalize(mi.Vector3f(rng.normal(size=(3, 100)).astype(np.float32)))
    sigma, rgb = f(x, d)
    assert dr.width(sigma) == 100 and np.all(np.array(sigma) >= 0)
    c = np.array(rgb)
    assert np.all((c > 0) & (c < 1))


def _render_loss(f, o, d, weights):
    out = volume.render_rays(f, o, d, 2.0, 6.0, 16, mi.Color3f(1.0))
    return dr.sum(dr.dot(out.rgb, weights) + 0.3 * out.opacity + 0.01 * out.depth)


@pytest.mark.parametrize("encoding", ["frequency", "none"])
def test_gradients_match_finite_differences(rng, encoding):
    f = fields.ClassicField(encoding=encoding, width=16, depth=3, skip=0, view_width=8, pos_freqs=3,
                           dir_freqs=2, seed=7)
    # Raise the densities so that opacity and depth depend on the weights noticeably.
    f.params["sigma_feature.bias"] = mi.TensorXf(f.params["sigma_feature.bias"].numpy() + np.array(
        [[1.5]] + [[0.0]] * 16, np.float32))
    o = mi.Point3f(np.array([[0.0, 4.0, 0.3], [3.5, 1.0, 1.0], [-2.0, -3.0, 1.5]], np.float32).T)
    d = dr.normalize(-o + mi.Vector3f(0.1, -0.05, 0.0))
    weights = mi.Color3f(0.7, -0.4, 1.1)
    picks = [("layer0.weight", (2, 1)), ("layer1.bias", (3, 0)), ("sigma_feature.weight", (0, 4)),
             ("view.weight_dir", (5, 2)), ("rgb.bias", (1, 0)), ("layer2.weight", (9, 7))]
    for name in f.params:
        dr.enable_grad(f.params[name])
    dr.backward(_render_loss(f, o, d, weights))
    grads = {name: f.params[name].grad.numpy() for name, _ in picks}
    for name, idx in picks:
        base = f.params[name].numpy().astype(np.float64)
        eps = 3e-3  # small enough to stay off ReLU kinks, large for float32 round-off
        values = []
        for sign in (1, -1):
            pert = base.copy()
            pert[idx] += sign * eps
            g = fields.ClassicField(**f.config())
            g.set_params({k: mi.TensorXf(v.numpy()) for k, v in f.params.items()})
            g.set_params({name: mi.TensorXf(pert.astype(np.float32))})
            values.append(float(_render_loss(g, o, d, weights).numpy()[0]))
        fd = (values[0] - values[1]) / (2 * eps)
        ad = float(grads[name][idx])
        assert ad == pytest.approx(fd, rel=0.02, abs=3e-4), (name, idx, ad, fd)


def test_bad_field_configuration():
    with pytest.raises(ValueError, match="encoding"):
        fields.ClassicField(encoding="fourier")
    with pytest.raises(ValueError, match="unknown field 'mystery'"):
        fields.make_field("mystery")
    f = fields.ClassicField(**SMALL)
    with pytest.raises(ValueError, match="shape"):
        f.set_params({"rgb.bias": mi.TensorXf(np.zeros((4, 1), np.float32))})


# ---------------------------------------------------------------------- the hash field
def test_density_zero_outside_the_box_and_colours_valid(rng):
    f = fields.HashField(**FEATURED_HASH)
    x = mi.Point3f(np.array([[0.1, 0.2, 0.3], [1.6, 0, 0], [0, -2.0, 0], [0, 0, 1.49]], np.float32).T)
    sigma, rgb = f(x, dr.normalize(mi.Vector3f(1, 2, 3)))
    s = np.array(sigma)
    assert s[1] == 0 and s[2] == 0 and s[0] > 0 and s[3] > 0
    assert np.all((np.array(rgb) > 0) & (np.array(rgb) < 1))
    np.testing.assert_array_equal(np.array(f.density(x)), s)
    assert f.n_params() == int(np.prod(f.params["grid"].shape)) + sum(
        int(np.prod(v.shape)) for k, v in f.params.items() if k != "grid")


@pytest.mark.parametrize("shading", ["sample", "deferred"])
def test_hash_gradients_match_finite_differences(rng, shading):
    f = fields.HashField(**FEATURED_HASH, shading=shading, seed=3)
    grid = f.params["grid"].numpy().copy()
    f.set_params({"grid": mi.TensorXf(rng.normal(0, 0.5, grid.shape).astype(np.float32))})
    o = mi.Point3f(np.array([[0.0, 4.0, 0.3], [3.5, 1.0, 1.0], [-2.0, -3.0, 1.5]], np.float32).T)
    d = mi.Vector3f(dr.normalize(-o))
    w = mi.Color3f(0.7, -0.4, 1.1)

    def loss(g):
        out = volume.render_rays(g, o, d, 2.0, 6.0, 32, mi.Color3f(1.0))
        return dr.sum(dr.dot(out.rgb, w) + 0.3 * out.opacity)

    for k in f.params:
        dr.enable_grad(f.params[k])
    dr.backward(loss(f))
    # The grid entries that matter most: the ones with the largest gradient.
    g_grid = f.params["grid"].grad.numpy()
    picks = [("grid", (int(i),)) for i in np.argsort(-np.abs(g_grid))[:3]]
    picks += [("density0.weight", (1, 2)), ("density1.bias", (0, 0)), ("color0.weight_dir", (3, 1)),
              ("color2.bias", (2, 0))]
    for name, idx in picks:
        ad = float(f.params[name].grad.numpy()[idx])
        vals = []
        for sign in (1, -1):
            g = fields.HashField(**f.config())
            g.set_params({k: mi.TensorXf(v.numpy().copy()) for k, v in f.params.items()})
            pert = g.params[name].numpy().copy()
            pert[idx] += sign * 1e-2
            g.set_params({name: mi.TensorXf(pert)})
            vals.append(float(loss(g).numpy().reshape(-1)[0]))
        fd = (vals[0] - vals[1]) / 2e-2
        assert ad == pytest.approx(fd, rel=0.03, abs=5e-4), (name, idx, ad, fd)


def test_deferred_shading_is_diffuse_plus_opacity_times_a_residual(rng):
    """shade(acc, O, d) = C_d + O r(acc, d) with |r| < 1; a sample alone is shaded as an
    opaque ray (O = 1) would shade it; the channels are the density MLP's outputs 1..3+F
    through a sigmoid."""
    f = fields.HashField(**FEATURED_HASH, shading="deferred", seed=2)
    assert f.shading == "deferred" and f.n_channels == 3 + FEATURED_HASH["geo_features"]
    m = 50
    acc = tuple(mi.Float(v) for v in rng.random((f.n_channels, m)).astype(np.float32))
    d = dr.normalize(mi.Vector3f(rng.normal(size=(3, m)).astype(np.float32)))
    opacity = rng.random(m).astype(np.float32)
    diffuse = np.array([np.array(a) for a in acc[:3]])
    residual = np.array(f.shade(acc, 1.0, d)) - diffuse
    assert np.all(np.abs(residual) < 1) and np.abs(residual).max() > 1e-3
    np.testing.assert_allclose(np.array(f.shade(acc, mi.Float(opacity), d)), diffuse + opacity * residual,
                               atol=1e-6)
    x = mi.Point3f(rng.uniform(-1, 1, (3, m)).astype(np.float32))
    sigma, out = f.geometry(x)
    channels = f.channels(out)
    raw = np.array([np.array(mlp.row(out, k)) for k in range(1 + f.n_channels)])
    for k, c in enumerate(channels):
        np.testing.assert_allclose(np.array(c), 1 / (1 + np.exp(-raw[1 + k])), rtol=1e-5)
    s2, rgb = f(x, d)
    np.testing.assert_array_equal(np.array(s2), np.array(sigma))
    np.testing.assert_allclose(np.array(rgb), np.array(f.shade(channels, 1.0, d)), atol=1e-6)


@pytest.mark.parametrize("shading", ["sample", "deferred"])
def test_geometry_without_gradients_matches_the_tensor_products(rng, shading):
    """Without gradients the density MLP runs per sample (cooperative vectors); its outputs
    equal a float64 numpy evaluation of the network on the same encoding, and the tensor
    products that run when the parameters track gradients."""
    f = fields.HashField(**FEATURED_HASH, shading=shading, seed=4)
    m = 300
    x = mi.Point3f(rng.uniform(-1.4, 1.4, (3, m)).astype(np.float32))
    sigma, out = f.geometry(x)
    assert isinstance(out, list) and len(out) == 1 + f.n_channels
    u = (mi.Vector3f(x) + f.bound) * (0.5 / f.bound)
    enc = np.array([np.array(v) for v in f.grid(u)], np.float64)
    p = {k: v.numpy().astype(np.float64) for k, v in f.params.items()}
    h = np.maximum(p["density0.weight"] @ enc + p["density0.bias"], 0.0)
    ref = p["density1.weight"] @ h + p["density1.bias"]
    got = np.array([np.array(v) for v in out])
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.array(sigma), np.exp(np.minimum(ref[0], 15.0)), rtol=1e-4)
    d = dr.normalize(mi.Vector3f(rng.normal(size=(3, m)).astype(np.float32)))
    rgb = np.array(f(x, d)[1])
    for k in f.params:  # the colour network too
        dr.enable_grad(f.params[k])
    sigma_t, out_t = f.geometry(x)   # (training's evaluation: ``fused``)
    assert isinstance(out_t, list)
    np.testing.assert_allclose(np.array([np.array(v) for v in out_t]), got, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.array(sigma_t), np.array(sigma), rtol=1e-5)
    np.testing.assert_allclose(np.array(f(x, d)[1]), rgb, atol=1e-5)
    x_t = mi.Point3f(x)
    dr.enable_grad(x_t)
    sigma_t, out_t = f.geometry(x_t)   # (gradients through x: pose refinement's tensor products)
    assert isinstance(out_t, mi.TensorXf)
    np.testing.assert_allclose(out_t.numpy(), got, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.array(sigma_t), np.array(sigma), rtol=1e-5)


@pytest.mark.slow
def test_hash_beats_classic_at_the_same_step_count(tiny_dataset, tmp_path):
    common = dict(samples=32, batch=256, iters=40, checkpoint_every=40, occupancy=False)
    psnr = {}
    for kind, options in (("classic", SMALL), ("hash", FEATURED_HASH | {"levels": 8, "max_resolution": 64})):
        cfg = train.TrainConfig(field=kind, field_options=options, **common)
        train.train(tiny_dataset, tmp_path / kind, cfg, progress=False)
        with open(tmp_path / kind / "train_log.csv") as f:
            rows = list(csv.DictReader(f))
        psnr[kind] = np.mean([float(r["psnr"]) for r in rows[-10:]])
    assert psnr["hash"] > psnr["classic"] + 1.0, psnr


@pytest.mark.slow
def test_hash_training_with_occupancy(tiny_dataset, tmp_path):
    cfg = train.TrainConfig(**{**TINY_TRAINING, "samples": 32, "iters": 60, "grid_warmup": 16, "grid_every": 8,
                               "checkpoint_every": 60})
    s = train.train(tiny_dataset, tmp_path / "run", cfg, progress=False)
    assert 0.0 < s["occupied"] < 1.0 and s["samples_per_ray"] < 32
    with open(tmp_path / "run" / "train_log.csv") as f:
        rows = list(csv.DictReader(f))
    assert float(rows[-1]["loss"]) < float(rows[0]["loss"])


