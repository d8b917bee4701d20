"""Rendering rays (volume.render_rays): the waves, the streamed path and their gradients
against the dense reference path."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from analytic import BOUND, G, packed, random_rays
from conftest import TINY_HASH
from mi_nerf import fields
from mi_nerf.render import march, occupancy, volume


@pytest.mark.parametrize("shading", ["sample", "deferred"])
@pytest.mark.parametrize("shift", [-1.0, 2.5])
def test_hash_field_renders_in_waves_as_the_dense_path(rng, shift, shading):
    """Waves of geometry, then colour only where it shows (per sample: weight > 1e-4;
    deferred: rays with content): within 1e-3 of the dense path."""
    f = fields.HashField(**TINY_HASH, shading=shading)
    b = f.params["density1.bias"].numpy().copy()
    b[0] += shift  # a fresh field made translucent (-1) or opaque (+2.5) along these rays
    f.set_params({"density1.bias": b})
    grid = occupancy.OccupancyGrid(BOUND, G)
    o, d = random_rays(rng, 300)
    d = np.array(d)
    d[:, 250:] *= -1  # the last 50 rays look away from the box: they show the background
    d = mi.Vector3f(d)
    bg = mi.Color3f(0.2, 0.3, 0.4)
    dense = volume.render_rays(f, o, d, 2.0, 6.0, 128, bg)
    waved = volume.render_rays(f, o, d, 2.0, 6.0, 128, bg, grid=grid, waves=4)
    np.testing.assert_allclose(np.array(waved.rgb), np.array(dense.rgb), atol=1e-3)
    np.testing.assert_allclose(np.array(waved.opacity), np.array(dense.opacity), atol=2e-4)
    np.testing.assert_array_equal(np.array(waved.rgb)[:, 250:], np.tile(np.array([[0.2], [0.3], [0.4]], np.float32), 50))
    hit = int(np.sum(np.array(dense.opacity) > 0))
    assert hit == 250
    if shift < 0:
        assert 0.5 < np.array(dense.opacity)[np.array(dense.opacity) > 0].mean() < 0.99
        assert waved.evaluated == waved.generated
        # per sample: every sample shows; deferred: one colour evaluation per ray hit
        assert waved.colored == (waved.evaluated if shading == "sample" else hit)
    else:
        assert np.array(dense.opacity)[np.array(dense.opacity) > 0].mean() > 0.99
        placed = march.march(grid, o, d, 2.0, 6.0, 128).total
        if shading == "sample":  # every sample is placed, the opaque rays' last ones not evaluated
            assert waved.evaluated < waved.generated == placed
            assert waved.colored < waved.evaluated
        else:  # streamed: the samples behind the stopping points are never placed
            assert waved.evaluated == waved.generated < placed / 2
            assert waved.colored == hit


@pytest.mark.parametrize("jittered", [False, True])
def test_streamed_rendering_is_the_waves_rendering(rng, jittered, monkeypatch):
    """Without gradients a deferred field is marched and evaluated a few samples at a time
    (the ``streamed`` strategy): the same samples, in the same order, composited by the same
    loop as the ``waves`` over the whole march (the strategy with gradients), so the same
    image, from fewer samples placed; also with a carved grid, scene surfaces cutting the
    rays (t_max), and one wave width for many waves."""
    f = fields.HashField(**TINY_HASH)
    b = f.params["density1.bias"].numpy().copy()
    b[0] += 2.5  # opaque: rays stop
    f.set_params({"density1.bias": b})
    grid = occupancy.OccupancyGrid(BOUND, G)
    cells = np.ones(G ** 3, bool)
    cells[rng.random(G ** 3) < 0.4] = False
    grid.occupied = mi.Bool(cells)
    o, d = random_rays(rng, 400)
    t_max = mi.Float(np.where(rng.random(400) < 0.3, rng.uniform(3.0, 5.0, 400), np.inf).astype(np.float32))
    bg = mi.Color3f(0.2, 0.3, 0.4)
    seed = mi.UInt32(7) if jittered else None
    args = (f, o, d, 2.0, 6.0, 128, bg, seed, 0)
    for widths in (volume.STREAM_WIDTHS, (2,)):
        monkeypatch.setattr(volume, "STREAM_WIDTHS", widths)
        streamed = volume.render_rays(*args, grid=grid, t_max=t_max, strategy="streamed")
        waved = volume.render_rays(*args, grid=grid, t_max=t_max, strategy="waves")
        for name in ("rgb", "opacity", "depth"):
            np.testing.assert_allclose(np.array(getattr(streamed, name)), np.array(getattr(waved, name)),
                                       atol=1e-6, rtol=1e-6, err_msg=name)
        assert streamed.colored == waved.colored > 0  # rays shaded
        assert streamed.generated == streamed.evaluated  # placed only where evaluated
        assert 0 < streamed.evaluated < 0.75 * waved.generated and np.mean(np.array(waved.opacity)) > 0.3
        evaluated = streamed.evaluated
    # render_rays takes this path without gradients, the waves with them.
    assert volume.choose_strategy(f, grid, o, d) == "streamed"
    out = volume.render_rays(*args, grid=grid, t_max=t_max)
    assert out.evaluated == out.generated == evaluated
    np.testing.assert_array_equal(np.array(out.rgb), np.array(streamed.rgb))


@pytest.mark.parametrize("shading", ["sample", "deferred"])
def test_gradients_through_the_waves_match_the_dense_path(rng, shading):
    """The integrator's rendering path (waves, two-part or deferred colour) differentiates
    like the dense one."""
    f = fields.HashField(**TINY_HASH, shading=shading)
    b = f.params["density1.bias"].numpy().copy()
    b[0] -= 1.0  # translucent: every sample shows, nothing is terminated or skipped
    f.set_params({"density1.bias": b})
    grid = occupancy.OccupancyGrid(BOUND, G)
    o, d = random_rays(rng, 200)
    target = mi.Color3f(0.3, 0.6, 0.2)
    grads = []
    for g in (None, grid):
        for k in f.params:
            dr.enable_grad(f.params[k])
        out = volume.render_rays(f, o, d, 2.0, 6.0, 64, mi.Color3f(1.0), grid=g, waves=4)
        dr.backward(dr.mean(dr.square(out.rgb - target), axis=None) + dr.mean(out.depth))
        grads.append({k: f.params[k].grad.numpy().copy() for k in f.params})
        for k in f.params:
            f.params[k] = dr.detach(f.params[k])
    for k in grads[0]:
        scale = np.abs(grads[0][k]).max() + 1e-12
        np.testing.assert_allclose(grads[1][k], grads[0][k], atol=2e-3 * scale, err_msg=k)
    assert np.abs(grads[0]["grid"]).max() > 0
    assert all(np.abs(g).max() > 0 for g in grads[0].values())  # every parameter takes part


def test_densities_in_waves_find_the_same_stop(rng):
    """Training's pre-pass evaluates densities of every ray's first 16 samples, and the rest
    only for rays still transparent: the truncated samples equal those found from every
    density, with fewer evaluations."""
    counts = [0, 5, 40, 100, 17, 16, 33, 200]
    n = sum(counts)
    sigma = rng.exponential(0.5, n)                       # fog: rays stay transparent
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    for r, k in ((2, 3), (3, 20), (4, 10), (6, 16), (7, 5)):      # walls inside and after the first wave
        sigma[start[r] + k] = 1e4
    t = np.concatenate([2.0 + 0.02 * np.arange(c) for c in counts])
    s = packed(counts, t, np.full(n, 0.02))
    sigma_f = mi.Float(sigma)

    class ByIndex:  # density of sample i at x = (i, 0, 0); records which samples it saw
        evaluated = set()

        def density(self, x):
            ByIndex.evaluated |= set(np.array(x.x).astype(int).tolist())
            return dr.gather(mi.Float, sigma_f, mi.UInt32(x.x))

    x = mi.Point3f(mi.Float(np.arange(n, dtype=np.float32)), 0.0, 0.0)
    waves = march.truncate(s, volume.densities_to_stop(ByIndex(), x, s, 1e-4), 1e-4)
    every = march.truncate(s, sigma_f, 1e-4)
    np.testing.assert_array_equal(np.array(waves.count), np.array(every.count))
    np.testing.assert_array_equal(np.array(waves.t), np.array(every.t))
    assert np.array(every.count)[2] == 4 and np.array(every.count)[3] == 21
    # Rays 2, 4 and 7 stop within the first wave; the others are evaluated in full.
    needed = set()
    for r, (o, c) in enumerate(zip(start, counts)):
        needed |= set(range(o, o + (min(c, 16) if r in (2, 4, 7) else c)))
    assert ByIndex.evaluated == needed and len(needed) <= n - 200


def test_strategies_are_chosen_by_name_and_checked(rng):
    """Without a grid: dense; a deferred field without gradients: streamed; with them, or a
    field composited per sample: waves. A strategy that cannot apply is refused by name."""
    f = fields.HashField(**TINY_HASH)
    grid = occupancy.OccupancyGrid(BOUND, G)
    o, d = random_rays(rng, 64)
    assert volume.choose_strategy(f, None, o, d) == "dense"
    assert volume.choose_strategy(f, grid, o, d) == "streamed"
    assert volume.choose_strategy(fields.HashField(**TINY_HASH, shading="sample"), grid, o, d) == "waves"
    dr.enable_grad(f.params["grid"])
    assert volume.choose_strategy(f, grid, o, d) == "waves"
    bg = mi.Color3f(1.0)
    for strategy, g, message in (("fast", grid, "unknown rendering strategy 'fast'"),
                                 ("dense", grid, "takes no occupancy grid"),
                                 ("waves", None, "needs an occupancy grid"),
                                 ("streamed", grid, "without gradients")):
        with pytest.raises(ValueError, match=message):
            volume.render_rays(f, o, d, 2.0, 6.0, 32, bg, grid=g, strategy=strategy)
