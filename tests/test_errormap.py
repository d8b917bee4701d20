"""Error-map sampling: the pixels' probabilities and loss weights against their closed form,
the weighted loss's unbiasedness, the running estimates, and the step that uses them."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from conftest import TINY_HASH
from mi_nerf import data, train
from mi_nerf.train import step
from mi_nerf.train.errormap import ErrorMap

N, H, W, TILE, SHARE = 2, 10, 13, 4, 0.6   # edge tiles 1 and 2 pixels wide or high


def tile_of_pixels():
    """(tile index, tile area) of every pixel (N, H, W), float64 reference."""
    ty, tx = np.arange(H)[:, None] // TILE, np.arange(W)[None, :] // TILE
    tiles_y, tiles_x = -(-H // TILE), -(-W // TILE)
    tile = np.arange(N)[:, None, None] * tiles_y * tiles_x + ty * tiles_x + tx
    area = np.bincount(tile.reshape(-1)).astype(np.float64)
    return tile, area


def drawn(m, count, seed=3):
    rng = mi.PCG32(size=count, initstate=mi.UInt64(dr.arange(mi.UInt32, count)), initseq=mi.UInt64(seed))
    pixel, image, pos, tile, weight = m.draw(rng)
    return (np.array(pixel, np.int64), np.array(image), np.array(pos, np.float64).T, np.array(tile),
            np.array(weight, np.float64))


def test_pixels_are_drawn_with_their_probability_and_weight():
    m = ErrorMap(N, H, W, tile=TILE, share=SHARE)
    tile, area = tile_of_pixels()
    e = np.random.default_rng(1).uniform(0.05, 3.0, m.tiles)
    e[5] = 40.0
    m.estimate = mi.Float(e.astype(np.float32))
    m.refresh()   # (nothing recorded: the estimates are kept)
    s, pixels = (e * area).sum(), N * H * W
    p_pixel = ((1 - SHARE) / pixels + SHARE * e[tile] / s).reshape(-1)   # closed form
    assert p_pixel.sum() == pytest.approx(1.0, abs=1e-12)
    assert np.allclose(np.array(m.mass(), np.float64), (1 - SHARE) * area / pixels + SHARE * e * area / s, rtol=1e-5)
    count = 1 << 20
    pixel, image, pos, t, weight = drawn(m, count)
    assert pixel.min() >= 0 and pixel.max() < pixels
    assert np.array_equal(image, pixel // (H * W)) and np.array_equal(t, tile.reshape(-1)[pixel])
    # Positions lie in their pixel (the jitter): x, y in [px, px + 1].
    py, px = (pixel % (H * W)) // W, pixel % W
    assert np.all((pos[:, 0] >= px) & (pos[:, 0] <= px + 1) & (pos[:, 1] >= py) & (pos[:, 1] <= py + 1))
    assert np.mean(np.floor(pos[:, 0]) == px) > 0.9999
    # Every pixel's frequency against its probability (chi-square, 259 degrees of freedom:
    # p < 1e-4 above 340).
    seen = np.bincount(pixel, minlength=pixels)
    assert ((seen - count * p_pixel) ** 2 / (count * p_pixel)).sum() < 340
    # The weight: 1 / (P p), at most 1 / (1 - share).
    assert np.allclose(weight, 1.0 / (pixels * p_pixel[pixel]), rtol=1e-4)
    assert weight.max() <= 1.0 / (1.0 - SHARE) * (1 + 1e-5)
    # The weighted mean of any per-pixel value estimates its mean over every pixel.
    f = np.random.default_rng(2).uniform(0.0, 1.0, pixels) ** 3
    estimate = np.mean(weight * f[pixel])
    stderr = np.std(weight * f[pixel]) / np.sqrt(count)
    assert abs(estimate - f.mean()) < 4 * stderr


def test_uniform_until_errors_are_recorded():
    """Equal estimates (the start) draw every pixel with probability 1/P, weight 1, edge tiles included."""
    m = ErrorMap(N, H, W, tile=TILE, share=SHARE)
    *_, weight = drawn(m, 4096)
    assert np.allclose(weight, 1.0, rtol=1e-5)


def test_running_estimates():
    """Residuals (roots of the squared errors) are averaged per tile and blended in at each
    ``every``-th step; tiles not drawn keep their estimate."""
    m = ErrorMap(N, H, W, tile=TILE, share=SHARE, every=2, rate=0.5)
    m.record(0, mi.UInt32([0, 0, 3]), mi.Float([4.0, 16.0, 9.0]))
    assert np.allclose(np.array(m.estimate), 1.0)                    # not yet refreshed
    m.record(1, mi.UInt32([3]), mi.Float([1.0]))
    expected = np.ones(m.tiles)
    expected[0] = 0.5 * 1.0 + 0.5 * (2.0 + 4.0) / 2                 # 2
    expected[3] = 0.5 * 1.0 + 0.5 * (3.0 + 1.0) / 2                 # 1.5
    assert np.allclose(np.array(m.estimate), expected)
    assert np.array(m.sums).sum() == 0 and np.array(m.counts).sum() == 0
    assert float(np.array(m.mass(), np.float64).sum()) == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize("bad", [dict(share=1.0), dict(share=-0.1), dict(tile=0), dict(rate=0.0), dict(every=0)])
def test_bad_settings_are_refused(bad):
    with pytest.raises(ValueError, match="error map"):
        ErrorMap(N, H, W, **bad)


def test_weighted_loss_and_its_gradient():
    """The MSE with ray weights is sum_r w_r |c_r - t_r|^2 / (3 R) (float64), its gradient
    2 w_r (c_r - t_r) / (3 R); the rays' own squared errors come back unweighted."""
    rng = np.random.default_rng(4)
    c, t, w = rng.uniform(0, 1, (3, 5)), rng.uniform(0, 1, (3, 5)), rng.uniform(0.5, 2.0, 5)
    rgb = mi.Color3f(c.astype(np.float32))
    dr.enable_grad(rgb)
    mse, errors = step._loss_backward(rgb, mi.Color3f(t.astype(np.float32)), ray_weight=mi.Float(w.astype(np.float32)))
    assert float(mse[0]) == pytest.approx((w * ((c - t) ** 2).sum(0)).sum() / 15, rel=1e-5)
    assert np.allclose(np.array(errors), ((c - t) ** 2).mean(0), rtol=1e-5)
    assert np.allclose(np.array(dr.grad(rgb)), 2 * w * (c - t) / 15, rtol=1e-4, atol=1e-7)


def test_training_draws_by_the_map(tiny_dataset, monkeypatch):
    """With ``error_map`` the step draws by the map and records its rays' errors; targets are
    the drawn pixels' colours; off (the default) and for held-out views there is no map."""
    assert train.TrainConfig().error_map == 0.0
    assert train.TrainConfig.from_dict({}, "config.json").error_map == 0.0
    with pytest.raises(ValueError, match="error_map must be in"):
        train.TrainConfig(error_map=1.0).check()
    split = data.load_split(tiny_dataset, "train")
    cfg = train.TrainConfig(field="hash", field_options=TINY_HASH, samples=32, grid_resolution=8,
                            batch_samples=1, error_map=0.5)
    assert train.Trainer(train.TrainConfig(field="hash", field_options=TINY_HASH, grid_resolution=8),
                         split).batches.error_map is None
    trainer = train.Trainer(cfg, split)
    m = trainer.batches.error_map
    assert (m.n, m.h, m.w) == split.images.shape[:3]
    batch = trainer.batches.draw(0, 256)
    rng = mi.PCG32(size=256, initstate=mi.UInt64(dr.arange(mi.UInt32, 256)), initseq=mi.UInt64(batch.seed))
    pixel = np.array(m.draw(rng)[0])
    alpha = split.alpha.reshape(-1)[pixel]
    colors = split.images.reshape(-1, 3)[pixel]
    background = np.array(batch.background).reshape(3, -1).T
    expected = colors + (1 - alpha)[:, None] * (background - np.asarray(split.background)[None, :])
    assert np.allclose(np.array(batch.target).T, expected, atol=1e-5)
    weights = []
    real = step._loss_backward

    def spy(*args, ray_weight=None, **kwargs):
        weights.append(ray_weight)
        return real(*args, ray_weight=ray_weight, **kwargs)
    monkeypatch.setattr(step, "_loss_backward", spy)
    for i in range(16):   # (``every`` = 16: the 16th step refreshes)
        trainer.step(i, i / 16)
    assert weights and all(w is not None for w in weights)   # (the traced calls)
    assert not np.allclose(np.array(m.estimate), 1.0)
