"""Marching the occupancy grid and compositing packed samples, against the dense path and float64."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mi_nerf import compositing, march, occupancy, volume
from test_compositing import numpy_composite
from test_occupancy import BOUND, G, CellField, random_rays


def packed(counts, t, delta):
    """PackedSamples of rays with ``counts`` samples at (flat) t and delta."""
    counts = np.asarray(counts, np.uint32)
    n = int(counts.sum())
    offset = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.uint32)
    return march.PackedSamples(t=mi.Float(t), delta=mi.Float(delta), ray=mi.UInt32(np.repeat(np.arange(len(counts)), counts)),
                               valid=dr.full(mi.Bool, True, n), offset=mi.UInt32(offset),
                               count=mi.UInt32(counts), total=n)


def reference(counts, sigma, rgb, t, delta, bg):
    """Float64 composite of ragged rays (numpy_composite per ray): rgb (R, 3), depth, opacity."""
    out, start = [], 0
    for c in counts:
        sl = slice(start, start + c)
        out.append(numpy_composite(sigma[None, sl], rgb[None, sl], t[None, sl], delta[None, sl], bg))
        start += c
    return (np.concatenate([o[0] for o in out]), np.concatenate([o[1] for o in out]),
            np.concatenate([o[2] for o in out]))


@pytest.mark.parametrize("case", ["random", "wall", "long", "extreme", "single"])
def test_packed_composite_matches_float64(rng, case):
    counts = {"random": [0, 1, 7, 64, 200, 3], "wall": [64, 64], "long": [4096], "extreme": [40] * 6,
              "single": [1, 1, 1]}[case]
    n = sum(counts)
    sigma = rng.exponential(3.0, n) * (rng.random(n) < 0.4)
    if case == "wall":
        sigma[:] = 0.0
        sigma[20] = sigma[64 + 5] = 1e6
    if case == "extreme":
        sigma = np.repeat([0.0, 1e-3, 1.0, 1e3, 1e12, 1e30], 40)
    if case == "long":
        sigma *= 0.01  # 4096 samples that stay translucent far along the ray
    rgb = rng.random((n, 3))
    delta = rng.uniform(0.001, 0.03, n)
    t = np.concatenate([2.0 + np.cumsum(delta[s:s + c]) for s, c in zip(np.cumsum([0] + counts[:-1]), counts)])
    bg = np.array([0.3, 0.6, 0.9])
    s = packed(counts, t, delta)
    out = compositing.composite_packed(mi.Float(sigma), mi.Color3f(rgb.T), s, mi.Color3f(bg))
    # 1e30 is clamped to MAX_DENSITY (1e12): both give exp(-tau) = 0 for these intervals.
    ref = reference(counts, np.minimum(sigma, compositing.MAX_DENSITY), rgb, t, delta, bg)
    np.testing.assert_allclose(np.array(out.rgb).T, ref[0], atol=1e-5)
    np.testing.assert_allclose(np.array(out.opacity), ref[2], atol=1e-5)
    np.testing.assert_allclose(np.array(out.depth), ref[1], rtol=1e-5, atol=1e-5 * t.max())
    if case == "wall":
        np.testing.assert_array_equal(np.array(out.opacity), [1.0, 1.0])  # T exactly 0 behind a wall


@pytest.mark.parametrize("k", [0, 1, 7])
def test_accumulated_channels_match_float64_and_finite_differences(rng, k):
    """K channels composited at once (deferred shading) equal each composited alone in
    float64, and their gradients equal central differences of that reference."""
    counts = [6, 0, 11, 1]
    n = sum(counts)
    sigma = rng.exponential(4.0, n)
    values = rng.random((k, n))
    delta = np.full(n, 0.05)
    t = np.concatenate([2.0 + 0.05 * np.arange(c) for c in counts])
    g_acc, g_o = rng.normal(size=(k, len(counts))), rng.normal(size=len(counts))
    zero = np.zeros(3)

    def reference64(sig, vals):
        opacity = reference(counts, sig, np.zeros((n, 3)), t, delta, zero)[2]
        acc = [reference(counts, sig, np.repeat(v[:, None], 3, 1), t, delta, zero)[0][:, 0] for v in vals]
        return np.array(acc).reshape(k, len(counts)), opacity

    def loss64(sig, vals):
        acc, o = reference64(sig, vals)
        return np.sum(acc * g_acc) + np.sum(o * g_o)

    s_dr, v_dr = mi.Float(sigma), tuple(mi.Float(v) for v in values)
    dr.enable_grad(s_dr, *v_dr)
    acc, depth, opacity = compositing.accumulate_packed(s_dr, v_dr, packed(counts, t, delta))
    ref_acc, ref_o = reference64(sigma, values)
    assert len(acc) == k
    for a, r in zip(acc, ref_acc):
        np.testing.assert_allclose(np.array(a), r, atol=1e-5)
    np.testing.assert_allclose(np.array(opacity), ref_o, atol=1e-5)
    loss = dr.sum(opacity * mi.Float(g_o))
    for a, g in zip(acc, g_acc):
        loss += dr.sum(a * mi.Float(g))
    dr.backward(loss)
    eps = 1e-6
    fd_sigma = [(loss64(sigma + eps * e, values) - loss64(sigma - eps * e, values)) / (2 * eps) for e in np.eye(n)]
    np.testing.assert_allclose(np.array(dr.grad(s_dr)), fd_sigma, rtol=1e-3, atol=1e-4)
    for c in range(k):
        fd = []
        for e in np.eye(n):
            up, down = values.copy(), values.copy()
            up[c] += eps * e
            down[c] -= eps * e
            fd.append((loss64(sigma, up) - loss64(sigma, down)) / (2 * eps))
        np.testing.assert_allclose(np.array(dr.grad(v_dr[c])), fd, rtol=1e-3, atol=1e-4)


def numpy_distortion(counts, sigma, t, delta):
    """Float64 Mip-NeRF 360 distortion per ray, by its definition (the double sum)."""
    out, start = [], 0
    for c in counts:
        sl = slice(start, start + c)
        tau = sigma[sl] * delta[sl]
        w = np.exp(-np.concatenate([[0.0], np.cumsum(tau)[:-1]])) * (1 - np.exp(-tau))
        ts = t[sl]
        out.append(np.sum(w[:, None] * w[None, :] * np.abs(ts[:, None] - ts[None, :]))
                   + np.sum(w ** 2 * delta[sl]) / 3.0)
        start += c
    return np.array(out)


@pytest.mark.parametrize("stop", [0.0, 1e-2])
def test_distortion_matches_float64_and_finite_differences(rng, stop):
    """Each ray's distortion equals the double sum in float64, and the gradient of a loss
    mixing it with the composited outputs equals central differences (also where rays
    stop early: what lies behind the stop counts for neither)."""
    counts = [7, 0, 12, 1, 30]
    n = sum(counts)
    sigma = rng.exponential(6.0, n)
    delta = rng.uniform(0.02, 0.08, n)
    t = np.concatenate([2.0 + np.cumsum(delta[sum(counts[:r]):sum(counts[:r + 1])]) for r in range(len(counts))])
    values = rng.random((2, n))
    g_acc, g_d, g_o, g_dist = (rng.normal(size=(2, len(counts))), rng.normal(size=len(counts)),
                               rng.normal(size=len(counts)), rng.uniform(0.5, 2.0, len(counts)))

    def kept(sig):  # how many samples of each ray the loop visits before T <= stop
        out, start = [], 0
        for c in counts:
            tau = np.cumsum(np.concatenate([[0.0], sig[start:start + c] * delta[start:start + c]]))[:-1]
            out.append(int(np.sum(np.exp(-tau) > stop)) if stop > 0 else c)
            start += c
        return out

    k = kept(sigma)
    sel = np.concatenate([np.arange(sum(counts[:r]), sum(counts[:r]) + k[r]) for r in range(len(counts))]).astype(int)

    def loss64(sig):
        sub = (k, sig[sel], t[sel], delta[sel])
        acc = np.array([reference(k, sig[sel], np.repeat(v[sel][:, None], 3, 1), t[sel], delta[sel],
                                  np.zeros(3))[0][:, 0] for v in values])
        _, depth, opacity = reference(*sub[:2], np.zeros((len(sel), 3)), *sub[2:], np.zeros(3))
        return (np.sum(acc * g_acc) + np.sum(depth * g_d) + np.sum(opacity * g_o)
                + np.sum(numpy_distortion(*sub) * g_dist))

    s_dr = mi.Float(sigma)
    dr.enable_grad(s_dr)
    acc, depth, opacity, dist = compositing.accumulate_packed(s_dr, tuple(mi.Float(v) for v in values),
                                                              packed(counts, t, delta), stop, distortion=True)
    np.testing.assert_allclose(np.array(dist), numpy_distortion(k, sigma[sel], t[sel], delta[sel]), rtol=1e-5, atol=1e-6)
    one = sum(counts[:3])  # ray 3 has one sample: w^2 delta / 3; ray 1 none
    w = 1 - np.exp(-sigma[one] * delta[one])
    assert np.array(dist)[1] == 0.0 and np.array(dist)[3] == pytest.approx(w * w * delta[one] / 3, rel=1e-5)
    assert (sum(k) < n) == (stop > 0)  # the stop cuts the long rays
    loss = dr.sum(depth * mi.Float(g_d)) + dr.sum(opacity * mi.Float(g_o)) + dr.sum(dist * mi.Float(g_dist))
    for a, g in zip(acc, g_acc):
        loss += dr.sum(a * mi.Float(g))
    dr.backward(loss)
    eps = 1e-6
    fd = [(loss64(sigma + eps * e) - loss64(sigma - eps * e)) / (2 * eps) for e in np.eye(n)]
    np.testing.assert_allclose(np.array(dr.grad(s_dr)), fd, rtol=1e-3, atol=1e-4)
    # Without distortion the op returns the three outputs, as before.
    assert len(compositing.accumulate_packed(mi.Float(sigma), (), packed(counts, t, delta))) == 3


def test_packed_gradients_match_finite_differences(rng):
    counts = [5, 0, 12, 1]
    n = sum(counts)
    sigma = rng.exponential(4.0, n)
    rgb = rng.random((n, 3))
    delta = np.full(n, 0.05)
    t = np.concatenate([2.0 + 0.05 * np.arange(c) for c in counts])
    bg = np.array([0.2, 0.4, 0.1])
    g_rgb, g_d, g_o = rng.normal(size=(len(counts), 3)), rng.normal(size=len(counts)), rng.normal(size=len(counts))

    def loss64(sig, col):
        c, d, o = reference(counts, sig, col, t, delta, bg)
        return np.sum(c * g_rgb) + np.sum(d * g_d) + np.sum(o * g_o)

    s_dr, c_dr = mi.Float(sigma), mi.Color3f(rgb.T)
    dr.enable_grad(s_dr, c_dr)
    out = compositing.composite_packed(s_dr, c_dr, packed(counts, t, delta), mi.Color3f(bg))
    loss = dr.sum(dr.dot(out.rgb, mi.Color3f(g_rgb.T)) + out.depth * mi.Float(g_d) + out.opacity * mi.Float(g_o))
    dr.backward(loss)
    eps = 1e-6
    fd_sigma = [(loss64(sigma + eps * np.eye(n)[i], rgb) - loss64(sigma - eps * np.eye(n)[i], rgb)) / (2 * eps)
                for i in range(n)]
    np.testing.assert_allclose(np.array(dr.grad(s_dr)), fd_sigma, rtol=1e-3, atol=1e-5)
    e = np.zeros((n, 3))
    fd_rgb = np.zeros((n, 3))
    for i in range(n):
        for k in range(3):
            e[:] = 0
            e[i, k] = eps
            fd_rgb[i, k] = (loss64(sigma, rgb + e) - loss64(sigma, rgb - e)) / (2 * eps)
    np.testing.assert_allclose(np.array(dr.grad(c_dr)).T, fd_rgb, rtol=1e-3, atol=1e-5)


@pytest.mark.parametrize("jitter", [None, 7])
def test_full_grid_march_is_the_dense_path(rng, jitter):
    """Every cell occupied: the marched samples are the dense ones, and so is the image."""
    per_cell = rng.exponential(1.0, G ** 3)
    f = CellField(per_cell)
    grid = occupancy.OccupancyGrid(BOUND, G)  # fresh: every cell occupied
    o, d = random_rays(rng, 300)
    bg = mi.Color3f(0.9, 0.8, 1.0)
    dense = volume.render_rays(f, o, d, 2.0, 6.0, 128, bg, jitter_seed=jitter)
    marched = volume.render_rays(f, o, d, 2.0, 6.0, 128, bg, jitter_seed=jitter, grid=grid, waves=1,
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


@pytest.mark.parametrize("shading", ["sample", "deferred"])
@pytest.mark.parametrize("shift", [-1.0, 2.5])
def test_hash_field_renders_in_waves_as_the_dense_path(rng, shift, shading):
    """Waves of geometry, then colour only where it shows (per sample: weight > 1e-4;
    deferred: rays with content): within 1e-3 of the dense path."""
    from conftest import TINY_HASH
    from mi_nerf import field
    f = field.HashField(**TINY_HASH, shading=shading)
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
    (``volume._deferred_streamed``): the same samples, in the same order, composited by the
    same loop as the waves over the whole march (``volume._deferred_in_waves``, the path
    with gradients), so the same image, from fewer samples placed; also with a carved grid,
    scene surfaces cutting the rays (t_max), and one wave width for many waves."""
    from conftest import TINY_HASH
    from mi_nerf import field
    f = field.HashField(**TINY_HASH)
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
        streamed, evaluated, shaded = volume._deferred_streamed(f, grid, o, d, 2.0, 6.0, 128, bg, seed, 0, 1e-4, t_max)
        s = march.march(grid, o, d, 2.0, 6.0, 128, seed, 0, t_max)
        x, _ = volume.sample_points(o, d, s)
        waved, evaluated_waves, shaded_waves = volume._deferred_in_waves(f, x, d, s, 4, 1e-4, bg)
        for name in ("rgb", "opacity", "depth"):
            np.testing.assert_allclose(np.array(getattr(streamed, name)), np.array(getattr(waved, name)),
                                       atol=1e-6, rtol=1e-6, err_msg=name)
        assert shaded == shaded_waves > 0
        assert 0 < evaluated < 0.75 * s.total and np.mean(np.array(waved.opacity)) > 0.3
    # render_rays takes this path without gradients, the waves with them.
    out = volume.render_rays(*args, grid=grid, t_max=t_max)
    assert out.evaluated == out.generated == evaluated
    np.testing.assert_array_equal(np.array(out.rgb), np.array(streamed.rgb))


@pytest.mark.parametrize("shading", ["sample", "deferred"])
def test_gradients_through_the_waves_match_the_dense_path(rng, shading):
    """The integrator's rendering path (waves, two-part or deferred colour) differentiates
    like the dense one."""
    from conftest import TINY_HASH
    from mi_nerf import field
    f = field.HashField(**TINY_HASH, shading=shading)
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
    waves = march.truncate(s, volume._densities_to_stop(ByIndex(), x, s, 1e-4), 1e-4)
    every = march.truncate(s, sigma_f, 1e-4)
    np.testing.assert_array_equal(np.array(waves.count), np.array(every.count))
    np.testing.assert_array_equal(np.array(waves.t), np.array(every.t))
    assert np.array(every.count)[2] == 4 and np.array(every.count)[3] == 21
    # Rays 2, 4 and 7 stop within the first wave; the others are evaluated in full.
    needed = set()
    for r, (o, c) in enumerate(zip(start, counts)):
        needed |= set(range(o, o + (min(c, 16) if r in (2, 4, 7) else c)))
    assert ByIndex.evaluated == needed and len(needed) <= n - 200
