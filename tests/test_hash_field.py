"""The hash-grid field: values, gradients against finite differences, and training."""
import csv

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from conftest import SMALL
import conftest
from mi_nerf import field, frozen, mlp, train, volume

TINY_HASH = dict(conftest.TINY_HASH, geo_features=7, sh_degree=2)


def test_density_zero_outside_the_box_and_colours_valid(rng):
    f = field.HashField(**TINY_HASH)
    x = mi.Point3f(np.array([[0.1, 0.2, 0.3], [1.6, 0, 0], [0, -2.0, 0], [0, 0, 1.49]], np.float32).T)
    sigma, rgb = f(x, dr.normalize(mi.Vector3f(1, 2, 3)))
    s = np.array(sigma)
    assert s[1] == 0 and s[2] == 0 and s[0] > 0 and s[3] > 0
    assert np.all((np.array(rgb) > 0) & (np.array(rgb) < 1))
    np.testing.assert_array_equal(np.array(f.density(x)), s)
    assert f.n_params() == int(np.prod(f.params["grid"].shape)) + sum(
        int(np.prod(v.shape)) for k, v in f.params.items() if k != "grid")


@pytest.mark.parametrize("shading", ["sample", "deferred"])
def test_gradients_match_finite_differences(rng, shading):
    f = field.HashField(**TINY_HASH, shading=shading, seed=3)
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
            g = field.HashField(**f.config())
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
    f = field.HashField(**TINY_HASH, shading="deferred", seed=2)
    assert f.deferred and not f.two_part and f.n_channels == 3 + TINY_HASH["geo_features"]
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
    f = field.HashField(**TINY_HASH, shading=shading, seed=4)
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
    sigma_t, out_t = f.geometry(x)
    assert isinstance(out_t, mi.TensorXf)
    np.testing.assert_allclose(out_t.numpy(), got, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.array(sigma_t), np.array(sigma), rtol=1e-5)
    np.testing.assert_allclose(np.array(f(x, d)[1]), rgb, atol=1e-5)


def test_per_sample_layers_match_numpy(rng):
    """``mlp.per_sample``: layers with a ReLU between them, against float64 numpy."""
    sizes = [5, 9, 7, 3]
    params, ref = {}, rng.normal(size=(sizes[0], 40))
    x = [mi.Float(v) for v in ref.astype(np.float32)]
    for i, (a, b) in enumerate(zip(sizes, sizes[1:])):
        w, bias = rng.normal(size=(b, a)), rng.normal(size=(b, 1))
        params[f"l{i}.weight"], params[f"l{i}.bias"] = mi.TensorXf(w.astype(np.float32)), mi.TensorXf(
            bias.astype(np.float32))
        ref = (np.maximum(ref, 0.0) if i else ref)
        ref = w @ ref + bias
    out = mlp.per_sample(params, ["l0", "l1", "l2"], x)
    np.testing.assert_allclose(np.array([np.array(v) for v in out]), ref, rtol=1e-4, atol=1e-4)


def test_checkpoints_from_before_deferred_shading_load_as_per_sample(tmp_path):
    """A checkpoint written before the ``shading`` option existed has per-sample shading."""
    import json
    from mi_nerf import checkpoint
    f = field.HashField(**TINY_HASH, shading="sample")
    checkpoint.save(tmp_path / "c.npz", f)
    meta, arrays = checkpoint.read(tmp_path / "c.npz")
    del meta["config"]["shading"]
    arrays["meta"] = np.array(json.dumps(meta))
    np.savez(tmp_path / "old.npz", **arrays)
    g, _, _ = checkpoint.load(tmp_path / "old.npz")
    assert g.config()["shading"] == "sample" and not g.deferred
    x = mi.Point3f(0.1, 0.2, 0.3)
    d = mi.Vector3f(0, 0, 1)
    np.testing.assert_array_equal(np.array(g(x, d)[1]), np.array(f(x, d)[1]))


def test_hash_beats_classic_at_the_same_step_count(tiny_dataset, tmp_path):
    common = dict(samples=32, batch=256, iters=80, checkpoint_every=80, occupancy=False)
    psnr = {}
    for kind, options in (("classic", SMALL), ("hash", TINY_HASH | {"levels": 8, "max_resolution": 64})):
        cfg = train.TrainConfig(field=kind, field_options=options, **common)
        train.train(tiny_dataset, tmp_path / kind, cfg, progress=False)
        with open(tmp_path / kind / "train_log.csv") as f:
            rows = list(csv.DictReader(f))
        psnr[kind] = np.mean([float(r["psnr"]) for r in rows[-20:]])
    assert psnr["hash"] > psnr["classic"] + 1.0, psnr


def test_hash_training_with_occupancy(tiny_dataset, tmp_path):
    cfg = train.TrainConfig(field="hash", field_options=TINY_HASH, samples=32, batch=256, iters=60,
                            grid_resolution=16, grid_warmup=16, grid_every=8, checkpoint_every=60)
    s = train.train(tiny_dataset, tmp_path / "run", cfg, progress=False)
    assert 0.0 < s["occupied"] < 1.0 and s["samples_per_ray"] < 32
    with open(tmp_path / "run" / "train_log.csv") as f:
        rows = list(csv.DictReader(f))
    assert float(rows[-1]["loss"]) < float(rows[0]["loss"])


def test_frozen_density_equals_the_traced_one(rng, monkeypatch):
    """``density`` replays one recording per width: the same values as tracing, at widths met
    before and new ones, and after the parameters change."""
    monkeypatch.setattr(frozen.FrozenFunction, "RECORD_AFTER", 0)  # record at once
    f = field.HashField(**TINY_HASH, seed=5)
    for m in (1024, 1280, 1024, 3000, 1280):
        x = mi.Point3f(rng.uniform(-1.6, 1.6, (3, m)).astype(np.float32))
        np.testing.assert_array_equal(np.array(f.density(x)), np.array(f._density(f.params, x)))
    f.set_params({"grid": f.params["grid"] * 3.0 + 0.01})
    x = mi.Point3f(rng.uniform(-1.0, 1.0, (3, 1024)).astype(np.float32))
    np.testing.assert_array_equal(np.array(f.density(x)), np.array(f._density(f.params, x)))
    assert f._frozen_fns["density"].frozen.n_recordings == 3  # widths 1024, 1280, 3000


def test_frozen_records_a_width_once_it_recurs(monkeypatch):
    class Log:  # (a plain object: a list in the closure would be an input whose length changes)
        widths = []

    fn = frozen.FrozenFunction(lambda params, x: Log.widths.append(dr.width(x)) or x + params["a"])
    p = {"a": dr.opaque(mi.Float, 1.0)}
    for m in (3, 3, 4, 3, 3, 3):
        x = dr.arange(mi.Float, m)
        dr.eval(x)
        np.testing.assert_array_equal(np.array(fn(p, x)), np.arange(m) + 1.0)
    # Traced for the first RECORD_AFTER = 2 calls of a width, recorded at the third, replayed after.
    assert Log.widths == [3, 3, 4, 3] and fn.frozen.n_recordings == 1


@pytest.mark.parametrize("shading", ["sample", "deferred"])
def test_frozen_training_steps_equal_traced_ones(tiny_dataset, monkeypatch, shading):
    """A training step replays a recording of the field, compositing and backward pass
    (without and then with the distortion loss): losses and parameters after several steps
    (of changing sample counts) match a run that traces every step."""
    monkeypatch.setattr(frozen.FrozenFunction, "RECORD_AFTER", 0)
    cfg = train.TrainConfig(field="hash", field_options=TINY_HASH | {"shading": shading}, samples=32, batch=256, batch_samples=2048,
                            grid_resolution=16, grid_warmup=2, grid_every=2)
    split = train.data.load_split(tiny_dataset, "train")

    def run(traced):
        t = train.Trainer(cfg, split)
        if traced:
            t._packed_loss = {0.0: t._plain_loss_fn, cfg.distortion: t._distorted_loss_fn}
        rows = [t.step(k, k / 12) for k in range(12)]  # the distortion loss from step 6
        assert traced or all(f.frozen.n_recordings >= 2 for f in t._packed_loss.values())
        return [r.loss for r in rows], [r.evaluated for r in rows], {k: t.opt[k].numpy() for k in t.field.params}

    loss_a, evaluated, params_a = run(traced=True)
    loss_b, evaluated_b, params_b = run(traced=False)
    assert evaluated == evaluated_b and len(set(evaluated)) > 2  # the sizes changed
    np.testing.assert_allclose(loss_b, loss_a, rtol=1e-5)
    for k in params_a:
        np.testing.assert_allclose(params_b[k], params_a[k], rtol=1e-4, atol=1e-6, err_msg=k)
