"""Frozen functions: replayed recordings give what tracing gives, recorded once a width recurs."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from conftest import FEATURED_HASH
from mi_nerf import fields, train
from mi_nerf.fields import frozen
from mi_nerf import data


def test_frozen_density_equals_the_traced_one(rng, monkeypatch):
    """``density`` replays one recording per width: the same values as tracing, at widths met
    before and new ones, and after the parameters change."""
    monkeypatch.setattr(frozen.FrozenFunction, "RECORD_AFTER", 0)  # record at once
    f = fields.HashField(**FEATURED_HASH, seed=5)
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


@pytest.mark.slow
@pytest.mark.parametrize("shading", ["sample", "deferred"])
def test_frozen_training_steps_equal_traced_ones(tiny_dataset, monkeypatch, shading):
    """A training step replays a recording of the field, compositing and backward pass
    (without and then with the distortion loss): losses and parameters after several steps
    (of changing sample counts) match a run that traces every step."""
    monkeypatch.setattr(frozen.FrozenFunction, "RECORD_AFTER", 0)
    cfg = train.TrainConfig(field="hash", field_options=FEATURED_HASH | {"shading": shading}, samples=32, batch=256, batch_samples=2048,
                            grid_resolution=16, grid_warmup=2, grid_every=2)
    split = data.load_split(tiny_dataset, "train")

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
    # Adam scales each entry's step to ~lr whatever its gradient's size, so a hash entry whose
    # few gradient terms nearly cancel moves by lr times their rounding, which the summation
    # order of the scatter-adds sets (a recording's and a trace's kernels differ in it; CI saw
    # 2.7e-5 on 4 of 17 536 entries). A replay of wrong values moves entries by ~lr.
    for k in params_a:
        np.testing.assert_allclose(params_b[k], params_a[k], rtol=1e-4, atol=1e-2 * cfg.lr, err_msg=k)
