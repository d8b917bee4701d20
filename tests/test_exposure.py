"""Per-frame exposure: the gains against a float64 reference and their gradient against
central differences; learned on a capture whose frames differ in exposure, kept in the
checkpoint and resumed."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mi_nerf.train import checkpoint, exposure


def test_gains_are_the_normalised_exponentials(rng):
    log_gain = rng.normal(0.0, 0.3, (7, 3))
    image = rng.integers(0, 7, 50)
    got = np.array(exposure.gains(mi.TensorXf(log_gain.astype(np.float32)), mi.UInt32(image))).T
    expected = np.exp(log_gain - log_gain.mean(0))[image]
    np.testing.assert_allclose(got, expected, rtol=1e-5)
    np.testing.assert_allclose(exposure.normalised(log_gain), np.exp(log_gain - log_gain.mean(0)))
    np.testing.assert_allclose(np.prod(exposure.normalised(log_gain), axis=0), 1.0)  # mean log-gain 0


def test_gradient_matches_central_differences(rng):
    log_gain = rng.normal(0.0, 0.3, (5, 3)).astype(np.float32)
    image = mi.UInt32(rng.integers(0, 5, 40))
    weights = mi.Color3f(*(mi.Float(rng.uniform(0, 1, 40)) for _ in range(3)))

    def loss(g):
        return dr.sum(dr.sum(exposure.gains(g, image) * weights))

    g = mi.TensorXf(log_gain)
    dr.enable_grad(g)
    dr.backward(loss(g))
    grad = g.grad.numpy()
    for k in [(0, 0), (2, 1), (4, 2)]:
        values = []
        for step in (1e-3, -1e-3):
            v = log_gain.astype(np.float64).copy()
            v[k] += step
            values.append(float(loss(mi.TensorXf(v.astype(np.float32))).numpy()[0]))
        assert grad[k] == pytest.approx((values[0] - values[1]) / 2e-3, rel=2e-2, abs=1e-4)


@pytest.mark.slow
def test_exposures_are_learned_from_a_capture_and_resumed(tmp_path):
    """The capture's frames differ in exposure by up to 50%: the learned gains follow the
    true ones (as sRGB gains, e^(1/2.4)); the checkpoint keeps them and a resumed run goes on
    from them."""
    import captures
    from conftest import TINY_TRAINING
    from mi_nerf import data, train
    captures.render(tmp_path / "capture", amplitude=0.5)
    captures.write_ngp(tmp_path / "capture")
    split = data.load_split(tmp_path / "capture", "train")
    cfg = train.TrainConfig(**TINY_TRAINING, iters=70)
    train.train(tmp_path / "capture", tmp_path / "run", cfg, progress=False)
    _, arrays = checkpoint.read(tmp_path / "run" / "checkpoint.npz")
    learned = np.log(exposure.normalised(arrays["extra/exposure"]).mean(1))
    index = [int(f.name[6:10]) for f in split.files]
    truth = np.log(captures.exposures(amplitude=0.5)[index]) / 2.4
    truth -= truth.mean()
    assert np.corrcoef(learned, truth)[0, 1] > 0.8, (learned, truth)
    assert np.abs(learned - truth).mean() < 0.5 * np.abs(truth).mean(), (learned, truth)
    # Resumed: the gains and their Adam moments come back.
    trainer, step = train.Trainer.resume(train.load_config(tmp_path / "run"), split, tmp_path / "run" / "checkpoint.npz")
    assert step == 70 and trainer.exposure
    np.testing.assert_array_equal(trainer.opt[exposure.NAME].numpy(), arrays["extra/exposure"])
    t, m, _ = checkpoint.adam_moments(trainer.opt, exposure.NAME)
    np.testing.assert_array_equal(m.numpy(), arrays["adam/exposure/m"])
