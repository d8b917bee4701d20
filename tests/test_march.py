"""Marching the occupancy grid and compositing packed samples, against the dense path and float64."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mi_nerf.render import compositing, march, occupancy, volume
from analytic import BOUND, G, CellField, packed, random_rays


@pytest.mark.parametrize("jitter", [None, 7])
def test_full_grid_march_is_the_dense_path(rng, jitter):
    """Every cell occupied: the marched samples are the dense ones, and so is the image."""
    per_cell = rng.exponential(1.0, G ** 3)
    f = CellField(per_cell)
    grid = occupancy.OccupancyGrid(BOUND, G)  # fresh: every cell occupied
    o, d = random_rays(rng, 300)
    bg = mi.Color3f(0.9, 0.8, 1.0)
    dense = volume.render_rays(f, o, d, 2.0, 6.0, 128, bg, jitter_seed=jitter)
    marched = volume.render_rays(f, o, d, 2.0, 6.0, 128, bg, jitter_seed=jitter, grid=grid, strategy="pre-pass",
                                 stop_transmittance=0.0)
    np.testing.assert_allclose(np.array(marched.rgb), np.array(dense.rgb), atol=1e-5)
    np.testing.assert_allclose(np.array(marched.depth), np.array(dense.depth), atol=1e-4)
    # Only the samples inside the box are placed.
    assert marched.generated < dense.generated
    s = march.march(grid, o, d, 2.0, 6.0, 128, jitter)
    t = np.array(s.t)[:s.total]
    dense_t = np.array(volume.sampler.stratified(300, 128, 2.0, 6.0,
                       None if jitter is None else volume.sampler.uniform_jitter(300 * 128, jitter)).t).reshape(300, 128)
    count, offset = np.array(s.count), np.array(s.offset)
    for r in range(300):
        mine = t[offset[r]:offset[r] + count[r]]
        assert np.all(np.isin(mine, dense_t[r])) and np.all(np.diff(mine) > 0)


@pytest.mark.parametrize("jitter", [None, 3])
def test_march_keeps_exactly_the_samples_in_occupied_cells(rng, jitter):
    """A sparse grid (empty 4^3 blocks, which the march leaps over, beside single occupied
    cells): the marched samples are the dense samples whose cell is occupied, no more, no
    fewer, in order; ``advance`` a few at a time places the same ones."""
    cells = np.zeros((G, G, G), bool)  # indexed z, y, x
    cells[5:11, 6:10, 4:12] = True
    cells[rng.random((G, G, G)) < 0.01] = True
    cells[0, 0, 0] = cells[15, 15, 15] = cells[3, 12, 7] = True
    grid = occupancy.OccupancyGrid(BOUND, G)
    grid.occupied = mi.Bool(cells.reshape(-1))
    assert 0.2 < 1.0 - np.mean(np.array(grid.blocks(march.BLOCK))) < 0.9  # some empty blocks
    held, grid.occupied = grid.occupied, dr.full(mi.Bool, False, G ** 3)
    assert not np.any(np.array(grid.blocks(march.BLOCK)))  # blocks follow the cells
    grid.occupied = held
    n = 400
    o, d = random_rays(rng, n)
    seed = None if jitter is None else mi.UInt32(jitter)
    s = march.march(grid, o, d, 2.0, 6.0, 128, seed)
    dense = volume.sampler.stratified(n, 128, 2.0, 6.0,
                                      None if jitter is None else volume.sampler.uniform_jitter(n * 128, seed))
    x, _ = volume.sample_points(o, d, dense)
    keep = np.array(grid.lookup(x)).reshape(n, 128)
    dense_t = np.array(dense.t).reshape(n, 128)
    t, count, offset = np.array(s.t), np.array(s.count), np.array(s.offset)
    np.testing.assert_array_equal(count, keep.sum(1))
    assert 0 < s.total < 0.5 * np.sum(np.array(march.bins(grid, o, d, 2.0, 6.0, 128)[1] -
                                               march.bins(grid, o, d, 2.0, 6.0, 128)[0]))
    for r in range(n):
        np.testing.assert_array_equal(t[offset[r]:offset[r] + count[r]], dense_t[r][keep[r]])
    # advance: 3 kept samples at a time, from where the last call stopped.
    first, last = march.bins(grid, o, d, 2.0, 6.0, 128)
    k, got = first, [[] for _ in range(n)]
    for _ in range(200):
        w, k = march.advance(grid, o, d, dr.arange(mi.UInt32, n), k, last, 2.0, 6.0, 128, 3, seed)
        wt, wc = np.array(w.t).reshape(n, 3), np.array(w.count)
        for r in range(n):
            got[r] += list(wt[r, :wc[r]])
        if not np.any(np.array(k) < np.array(last)):
            break
    for r in range(n):
        np.testing.assert_array_equal(np.array(got[r], np.float32), dense_t[r][keep[r]])


def test_rays_that_miss_the_box_place_no_sample():
    grid = occupancy.OccupancyGrid(BOUND, G)
    o = mi.Point3f(np.array([[0, 0, 5], [5, 5, 0], [-4, 2, 2], [0, 0, 5]], np.float32).T)
    d = mi.Vector3f(np.array([[1, 0, 0], [0, 0, 1], [0, 0, 1], [0, 0, -1]], np.float32).T)
    s = march.march(grid, o, d, 0.0, 10.0, 100)
    # The last ray goes straight down through the box: z from 1.5 to -1.5 is t in [3.5, 6.5].
    assert np.array(s.count).tolist() == [0, 0, 0, 30]
    np.testing.assert_allclose(np.array(s.t)[:30], 3.55 + 0.1 * np.arange(30), atol=1e-5)


def test_bucket_sizes():
    assert march.bucket(0) == 1024 and march.bucket(1025) == 1280
    for n in (2000, 12345, 10 ** 6):
        assert n <= march.bucket(n) <= 1.25 * n


def test_truncate_keeps_what_early_termination_composites(rng):
    counts = [0, 3, 50, 200, 9]
    n = sum(counts)
    sigma = rng.exponential(20.0, n) * (rng.random(n) < 0.5)
    sigma[5:8] = 1e5  # ray 2 turns opaque at its third sample
    rgb = rng.random((n, 3))
    delta = np.full(n, 0.02)
    t = np.concatenate([2.0 + 0.02 * np.arange(c) for c in counts])
    s = packed(counts, t, delta)
    kept = march.truncate(s, mi.Float(sigma), 1e-4)
    count = np.array(kept.count)
    assert count[2] == 3 and count[0] == 0 and np.all(count <= counts)
    # The kept samples are a prefix of each ray, packed in order.
    src = np.concatenate([np.arange(o, o + c) for o, c in zip(np.array(s.offset), count)])
    np.testing.assert_array_equal(np.array(kept.t)[:kept.total], t.astype(np.float32)[src])
    assert kept.total == count.sum() and np.array(kept.offset).tolist() == np.concatenate([[0], np.cumsum(count)[:-1]]).tolist()
    bg = mi.Color3f(0.5, 0.5, 0.5)
    full = compositing.composite_packed(mi.Float(sigma), mi.Color3f(rgb.T), s, bg, stop=1e-4)
    short = compositing.composite_packed(mi.Float(sigma[src]), mi.Color3f(rgb[src].T), packed(count, t[src], delta[src]), bg)
    np.testing.assert_allclose(np.array(short.rgb), np.array(full.rgb), atol=1e-6)
    # Behind the cut, a ray's transmittance is below 1e-4: the image moves by less than that.
    plain = compositing.composite_packed(mi.Float(sigma), mi.Color3f(rgb.T), s, bg)
    np.testing.assert_allclose(np.array(short.rgb), np.array(plain.rgb), atol=1e-4)


